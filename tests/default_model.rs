//! The shipped default model (`models/default`) loads and generates what is asked of it. CI never retrains it.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::process::Command;

use common::cli::{s, stderr};
use m2dm_core::npy;

fn generate(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_m2dm")).arg("generate").args(args).env_remove("M2DM_MODEL").output().unwrap()
}

#[test]
fn the_shipped_model_generates_a_motion_of_the_requested_length() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("walk");
    let o = generate(&["--text", "a person walks forward", "--length", "40", "--steps", "10", "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(npy::read_f32(&out.join("features.npy")).unwrap().shape, vec![40, 263]);
    let joints = npy::read_f32(&out.join("joints.npy")).unwrap();
    assert_eq!(joints.shape, vec![40, 22, 3]);
    assert!(joints.data.iter().all(|v| v.is_finite()));
    assert!(out.join("motion.bvh").is_file() && out.join("motion.glb").is_file() && out.join("motion.gif").is_file());
    let params: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("params.json")).unwrap()).unwrap();
    assert!(params["model"].as_str().unwrap().ends_with("models/default"), "{}", params["model"]);
    assert_eq!(params["schedule"], "per-code", "the shipped model is the demo's static-priority run");

    // Mixamo's joint names on request, in the BVH and the GLB.
    let mixamo = tmp.path().join("mixamo");
    let o = generate(&["--text", "a person jumps", "--steps", "5", "--rig", "mixamo", "--out", s(&mixamo)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read_to_string(mixamo.join("motion.bvh")).unwrap().contains("ROOT mixamorig:Hips"));
    let glb = std::fs::read(mixamo.join("motion.glb")).unwrap();
    assert!(String::from_utf8_lossy(&glb).contains("\"name\":\"mixamorig:LeftUpLeg\""), "no Mixamo node in the GLB");

    // A free length is the model's choice, within the 196-frame window.
    let free = tmp.path().join("free");
    let o = generate(&["--text", "a person waves his right hand", "--steps", "10", "--no-render", "--out", s(&free)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let frames = npy::read_f32(&free.join("features.npy")).unwrap().shape[0];
    assert!((4..=196).contains(&frames) && frames.is_multiple_of(4), "{frames}");

    // A missing model directory named by the user is an error naming it.
    let o = generate(&["--model", s(&tmp.path().join("nope")), "--text", "a walk", "--out", s(&free)]);
    assert!(!o.status.success() && stderr(&o).contains("nope"), "{}", stderr(&o));
}
