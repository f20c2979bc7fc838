//! Blender imports what we export (Debian's `blender`, headless): our BVH and our glTF binary of the HumanML3D
//! clip and of a synthetic clip, with t2m's and with Mixamo's joint names, posed by Blender at every tenth frame
//! (scripts/blender_positions.py), put the root within 1 mm of `joints.npy` and every bone of the t2m skeleton
//! within 0.5° of its direction there.
//!
//! Without Blender the test prints a `SKIPPED` line and checks nothing; `M2DM_REQUIRE_BLENDER=1` (set by CI,
//! which installs it) makes that a failure.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::collections::HashMap;
use std::io::Write as _;
use std::path::Path;
use std::process::Command;

use common::cli::{fixture, m2dm, s, stderr};
use m2dm_core::synth::{Action, generate_actions};
use m2dm_core::{Joints, Skeleton, npy};
use m2dm_motion_io::export::names::RigNames;

/// Set to 1, a missing Blender fails the test instead of skipping it.
const REQUIRE_ENV: &str = "M2DM_REQUIRE_BLENDER";

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: V3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn angle_degrees(a: V3, b: V3) -> f64 {
    let cos = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (norm(a) * norm(b));
    cos.clamp(-1.0, 1.0).acos().to_degrees()
}

/// Blender's bone positions of `file` at every tenth frame: frame → bone (or `BONE/tail`) → position (Y up).
fn blender_positions(file: &Path, out: &Path) -> HashMap<usize, HashMap<String, V3>> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/blender_positions.py");
    let o = Command::new("blender")
        .args(["-b", "--factory-startup", "--python"])
        .arg(&script)
        .arg("--")
        .arg(file)
        .arg(out)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && out.is_file(), "Blender failed on {}:\n{log}", file.display());
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
    v["frames"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, bones)| {
            let bones = bones
                .as_object()
                .unwrap()
                .iter()
                .map(|(name, p)| {
                    let p: Vec<f64> = p.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
                    (name.clone(), [p[0], p[1], p[2]])
                })
                .collect();
            (k.parse().unwrap(), bones)
        })
        .collect()
}

/// The worst root distance (m) and bone-direction angle (degrees) between Blender's pose and `joints`. A t2m
/// joint is the head of the bone `rig` names after it, or (a BVH end site) the tail of its parent's bone.
fn compare(frames: &HashMap<usize, HashMap<String, V3>>, joints: &Joints, rig: RigNames) -> (f64, f64) {
    let skel = Skeleton::t2m();
    let want = joints.to_frames_f64();
    let (mut root, mut angle) = (0.0f64, 0.0f64);
    assert!(frames.len() >= want.len() / 10, "{} frames sampled of {}", frames.len(), want.len());
    for (&k, bones) in frames {
        let at = |j: usize| -> V3 {
            let name = rig.joint(&skel, j);
            bones.get(&name).copied().unwrap_or_else(|| {
                let parent = rig.joint(&skel, skel.parents[j].unwrap());
                bones.get(&format!("{parent}/tail")).copied().unwrap_or_else(|| panic!("no bone for {name}"))
            })
        };
        root = root.max(norm(sub(at(0), want[k][0])));
        for c in 1..skel.len() {
            let p = skel.parents[c].unwrap();
            angle = angle.max(angle_degrees(sub(at(c), at(p)), sub(want[k][c], want[k][p])));
        }
    }
    (root, angle)
}

#[test]
fn blender_imports_our_bvh_and_glb_as_the_motion() {
    if !Command::new("blender").arg("--version").output().is_ok_and(|o| o.status.success()) {
        let why = "SKIPPED: Blender was not found (Debian: apt-get install blender python3-numpy; .ci/run does)";
        assert!(std::env::var(REQUIRE_ENV).as_deref() != Ok("1"), "{why}, and {REQUIRE_ENV}=1");
        let _ = writeln!(std::io::stderr(), "{why}");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let synth = tmp.path().join("synth.npy");
    let clip = generate_actions(&[Action::Walk, Action::WaveLeftHand], 6).unwrap().joints;
    let shape = [clip.frames(), 22, 3];
    npy::write_f32(&synth, &shape, &clip.positions.iter().flatten().copied().collect::<Vec<f32>>()).unwrap();
    for joints_file in [fixture("012314_joints.npy"), synth] {
        let joints = npy::read_joints(&joints_file, 22).unwrap();
        for (format, rig) in ["bvh", "gltf"].into_iter().flat_map(|f| [(f, RigNames::T2m), (f, RigNames::Mixamo)]) {
            let file = tmp.path().join(format!("m.{}", if format == "bvh" { "bvh" } else { "glb" }));
            let name = if rig == RigNames::Mixamo { "mixamo" } else { "t2m" };
            let o = m2dm(&["motion", format, "--joints", s(&joints_file), "--out", s(&file), "--rig", name]);
            assert!(o.status.success(), "{}", stderr(&o));
            let frames = blender_positions(&file, &tmp.path().join("positions.json"));
            let (root, angle) = compare(&frames, &joints, rig);
            let clip = joints_file.display();
            eprintln!("{clip} as {format}, {name} rig: root within {root:.1e} m, bones within {angle:.1e}°");
            assert!(root < 1e-3, "{format}: the root is {root} m off");
            assert!(angle < 0.5, "{format}: a bone is {angle}° off");
        }
    }
}
