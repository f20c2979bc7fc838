//! glTF export checked by an independent reader (gltf-rs) and forward kinematics written here from the glTF 2.0
//! specification (a node's local transform is translation · rotation · scale, its world transform the product
//! down the node hierarchy; a skinned vertex is Σ weight · world(joint) · inverse bind matrix · vertex): the posed
//! skeleton must put every t2m joint where the input joints are, and the stick figure must move with it.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{fixture, m2dm, s, stderr};
use common::gltf_pose::{V3, add, dist, load, qrot};
use m2dm_core::synth::{Action, generate_actions};
use m2dm_core::{Joints, Skeleton, npy};
use m2dm_motion_io::export::gltf::{GltfOptions, to_glb};
use m2dm_motion_io::export::names::RigNames;

fn has_target_lengths(joints: &Joints) -> bool {
    let skel = Skeleton::t2m();
    let offsets = skel.target_offsets().unwrap();
    joints.to_frames_f64().iter().all(|f| {
        (1..22).all(|c| {
            let p = skel.parents[c].unwrap();
            (dist(f[c], f[p]) - offsets[c].iter().map(|x| x * x).sum::<f64>().sqrt()).abs() < 1e-4
        })
    })
}

/// The real HumanML3D clip (it turns around) and synthetic clips, which have the target's bone lengths: the
/// posed skeleton reproduces them to float precision, keyframes are at i / fps, and the rest pose is the bind pose.
#[test]
fn the_posed_skeleton_is_the_motion() {
    let real = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    let synth = generate_actions(&[Action::Walk, Action::Jump, Action::SitDown], 4).unwrap().joints;
    for (what, joints) in [("HumanML3D 012314", real), ("synthetic", synth)] {
        assert!(has_target_lengths(&joints), "{what}: the check needs target lengths");
        for rig in [RigNames::T2m, RigNames::Mixamo] {
            let mixamo = load(&to_glb(&joints, &GltfOptions { names: rig, ..GltfOptions::default() }).unwrap());
            let err = mixamo.max_error(&joints, rig);
            assert!(err < 1e-4, "{what}, {rig:?} names: posed joints are {err} m off");
        }
        let loaded = load(&to_glb(&joints, &GltfOptions::default()).unwrap());
        for (k, &t) in loaded.times.iter().enumerate() {
            assert!((f64::from(t) - k as f64 / 20.0).abs() < 1e-5);
        }
        // Every skeleton node is a skin joint, and each inverse bind matrix undoes its node's rest transform.
        assert_eq!(loaded.skin_joints.len(), loaded.names.len() - 1, "all but the mesh node");
        let mut rest_world = vec![[0.0; 3]; loaded.names.len()];
        for i in 0..loaded.names.len() {
            rest_world[i] = loaded.parents[i].map_or(loaded.rest[i].0, |p| add(rest_world[p], loaded.rest[i].0));
        }
        for (&j, m) in loaded.skin_joints.iter().zip(&loaded.inverse_bind) {
            let moved = [0, 1, 2].map(|r| f64::from(m[3][r]) + rest_world[j][r]);
            assert!(moved.iter().all(|v| v.abs() < 1e-5), "joint {j}: {m:?}");
        }
    }
}

/// The stick figure moves with the skeleton: at every tenth frame, each bone's box, skinned as the spec says, is
/// centred on the midpoint of its joint and one of that joint's children.
#[test]
fn the_skinned_stick_figure_follows_the_joints() {
    let joints = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    let loaded = load(&to_glb(&joints, &GltfOptions::default()).unwrap());
    assert_eq!(loaded.vertices.len() % 8, 0);
    let boxes = loaded.vertices.len() / 8;
    assert_eq!(boxes, 21, "a box per bone of the t2m skeleton (the helpers at the branches have no length)");
    for k in (0..loaded.times.len()).step_by(10) {
        let pose = loaded.pose(k);
        for b in loaded.vertices.chunks(8) {
            let joint = loaded.skin_joints[b[0].1];
            let m = loaded.inverse_bind[b[0].1];
            let (wt, wr) = pose[joint];
            let skinned: Vec<V3> = b
                .iter()
                .map(|(v, _)| {
                    let bind = [0, 1, 2].map(|r| v[r] + f64::from(m[3][r]));
                    add(wt, qrot(wr, bind))
                })
                .collect();
            let centroid = skinned.iter().fold([0.0; 3], |a, v| add(a, v.map(|x| x / 8.0)));
            let children: Vec<usize> =
                (0..loaded.parents.len()).filter(|&c| loaded.parents[c] == Some(joint)).collect();
            let on_a_bone = children.iter().any(|&c| dist(centroid, add(wt, pose[c].0).map(|x| x / 2.0)) < 1e-4);
            assert!(on_a_bone, "frame {k}: the box of {} is not on one of its bones", loaded.names[joint]);
        }
    }
}

#[test]
fn cli_writes_glb_from_features_and_joints_and_refuses_kit() {
    let tmp = tempfile::tempdir().unwrap();
    let want = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    for (flag, file) in [("--features", "012314_features.npy"), ("--joints", "012314_joints.npy")] {
        let out = tmp.path().join("m.glb");
        let o = m2dm(&["motion", "gltf", flag, s(&fixture(file)), "--out", s(&out)]);
        assert!(o.status.success(), "{}", stderr(&o));
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(&bytes[..4], b"glTF");
        let err = load(&bytes).max_error(&want, RigNames::T2m);
        assert!(err < 1e-3, "{flag}: {err} m");
    }
    let kit = tmp.path().join("kit_joints.npy");
    npy::write_f32(&kit, &[4, 21, 3], &[0.1; 4 * 21 * 3]).unwrap();
    let out = tmp.path().join("kit.glb");
    let o = m2dm(&["motion", "gltf", "--joints", s(&kit), "--out", s(&out)]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("KIT") && e.contains("kit_joints.npy"), "{e}");
    assert!(!out.exists(), "no output on error");
    let o = m2dm(&["motion", "gltf", "--joints", s(&fixture("012314_joints.npy")), "--out", s(&out), "--fps", "0"]);
    assert!(!o.status.success() && stderr(&o).contains("fps"), "{}", stderr(&o));
}

/// Environment variable naming the `node_modules` directory that holds npm's `gltf-validator` (default:
/// `$HOME/.cache/m2dm-npm/node_modules`, where `.ci/run` installs it).
const VALIDATOR_ENV: &str = "M2DM_GLTF_VALIDATOR";
/// Set to 1 (CI does), a missing validator fails the test instead of skipping it.
const REQUIRE_VALIDATOR_ENV: &str = "M2DM_REQUIRE_GLTF_VALIDATOR";

/// The Khronos glTF-Validator reports zero errors and zero warnings on what we write: the real clip, a synthetic
/// one, a single frame, the real clip with Mixamo's names, a motion retargeted onto another skeleton (what
/// `generate` writes is the same writer).
#[test]
fn the_khronos_validator_finds_no_error_and_no_warning() {
    use std::io::Write as _;
    let modules = std::env::var_os(VALIDATOR_ENV)
        .map(std::path::PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".cache/m2dm-npm/node_modules")));
    let modules = modules.filter(|m| m.join("gltf-validator").is_dir());
    let node_works = std::process::Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    let (Some(modules), true) = (modules, node_works) else {
        let why = "SKIPPED: the Khronos glTF-Validator was not found (node, and npm's gltf-validator in \
                   $M2DM_GLTF_VALIDATOR or $HOME/.cache/m2dm-npm/node_modules; .ci/run installs both)";
        assert!(std::env::var(REQUIRE_VALIDATOR_ENV).as_deref() != Ok("1"), "{why}, and {REQUIRE_VALIDATOR_ENV}=1");
        let _ = writeln!(std::io::stderr(), "{why}");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let real = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    let synth = generate_actions(&[Action::WaveLeftHand, Action::Walk], 2).unwrap().joints;
    let one = Joints { positions: real.positions[..22].to_vec(), joints: 22 };
    let mut files = Vec::new();
    let mixamo = GltfOptions { names: RigNames::Mixamo, ..GltfOptions::default() };
    let t2m = GltfOptions::default();
    for (name, joints, options) in
        [("real", &real, t2m), ("synth", &synth, t2m), ("one_frame", &one, t2m), ("mixamo", &real, mixamo)]
    {
        let path = tmp.path().join(format!("{name}.glb"));
        std::fs::write(&path, to_glb(joints, &options).unwrap()).unwrap();
        files.push(path);
    }
    // A motion retargeted onto Mocapbank's skeleton (another hierarchy, centimetres converted to metres).
    let rig = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bvh/mocapbank.bvh");
    let rig = m2dm_motion_io::import::bvh::Bvh::read(&rig).unwrap();
    let map = m2dm_motion_io::import::map::JointMap::detect(&rig).unwrap();
    let r = m2dm_motion_io::retarget::retarget(&synth, &rig, &map, 20.0).unwrap();
    let path = tmp.path().join("retargeted.glb");
    std::fs::write(&path, m2dm_motion_io::retarget::to_glb(&r).unwrap()).unwrap();
    files.push(path);
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/validate_gltf.mjs");
    let o = std::process::Command::new("node").arg(&script).args(&files).env("NODE_PATH", &modules).output().unwrap();
    let report = String::from_utf8_lossy(&o.stdout);
    eprintln!("{report}");
    assert!(o.status.success(), "the validator found problems:\n{report}{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(report.matches(": 0 errors, 0 warnings").count(), 5, "{report}");
}
