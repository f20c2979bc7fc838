//! The `m2dm` command line end to end: conversions on the real HumanML3D clip, the synthetic
//! dataset passing `data check`, a corrupted copy failing it with the bad files named, and clear
//! errors for bad input.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{fixture, m2dm, s, stderr, stdout};
use std::path::Path;

use m2dm_core::npy;

#[test]
fn motion_joints_and_features_convert_the_real_clip() {
    let tmp = tempfile::tempdir().unwrap();
    let joints = tmp.path().join("j.npy");
    let o = m2dm(&["motion", "joints", "--features", s(&fixture("012314_features.npy")), "--out", s(&joints)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let ours = npy::read_f32(&joints).unwrap();
    let want = npy::read_f32(&fixture("012314_joints.npy")).unwrap();
    assert_eq!(ours.shape, vec![170, 22, 3]);
    let err = ours.data.iter().zip(&want.data).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(err <= 1e-5, "{err}");

    let features = tmp.path().join("f.npy");
    let o = m2dm(&["motion", "features", "--joints", s(&joints), "--out", s(&features)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(npy::read_f32(&features).unwrap().shape, vec![169, 263]);
}

#[test]
fn bad_input_gets_one_clear_line_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("j.npy");
    let missing = tmp.path().join("nope.npy");
    let o = m2dm(&["motion", "joints", "--features", s(&missing), "--out", s(&out)]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.starts_with("error: cannot read ") && e.contains("nope.npy"), "{e}");
    assert!(e.contains("caused by:"), "the cause chain is printed: {e}");

    // Joints given where features are expected: the shape error names the file and both shapes.
    let o = m2dm(&["motion", "joints", "--features", s(&fixture("012314_joints.npy")), "--out", s(&out)]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("012314_joints.npy") && e.contains("(T, 263)") && e.contains("[170, 22, 3]"), "{e}");

    // A truncated file.
    let bytes = std::fs::read(fixture("012314_features.npy")).unwrap();
    let cut = tmp.path().join("cut.npy");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = m2dm(&["motion", "joints", "--features", s(&cut), "--out", s(&out)]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("cut.npy: file is truncated"), "{}", stderr(&o));
    assert!(!out.exists(), "no output is written on error");
}

#[test]
fn synthetic_dataset_passes_check_and_a_corrupted_copy_fails_naming_the_files() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("synth");
    let o = m2dm(&["data", "synth", "--out", s(&dir), "--clips", "24", "--seed", "7"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = m2dm(&["data", "check", s(&dir)]);
    assert!(o.status.success(), "synthetic data must pass its own check:\n{}{}", stdout(&o), stderr(&o));

    // Writing over an existing dataset is refused without --force, and nothing is touched.
    let before = std::fs::read(dir.join("Mean.npy")).unwrap();
    let o = m2dm(&["data", "synth", "--out", s(&dir), "--clips", "5", "--seed", "8"]);
    assert!(!o.status.success() && stderr(&o).contains("--force"), "{}", stderr(&o));
    assert_eq!(std::fs::read(dir.join("Mean.npy")).unwrap(), before);

    // Corrupt three clips in three ways, and a split.
    let ids: Vec<String> = std::fs::read_to_string(dir.join("train.txt")).unwrap().lines().map(str::to_owned).collect();
    let feat = |id: &str| dir.join("new_joint_vecs").join(format!("{id}.npy"));
    let bytes = std::fs::read(feat(&ids[0])).unwrap();
    std::fs::write(feat(&ids[0]), &bytes[..bytes.len() - 100]).unwrap();
    let a = npy::read_f32(&feat(&ids[1])).unwrap();
    let mut data = a.data.clone();
    data[5] = f32::NAN;
    // Written raw: m2dm itself never writes a NaN.
    std::fs::write(feat(&ids[1]), npy::to_bytes(&a.shape, &data).unwrap()).unwrap();
    std::fs::remove_file(dir.join("texts").join(format!("{}.txt", ids[2]))).unwrap();
    std::fs::write(dir.join("val.txt"), "").unwrap();

    let o = m2dm(&["data", "check", s(&dir), "--all"]);
    assert!(!o.status.success(), "a corrupted dataset must fail the check");
    let report = stdout(&o) + &stderr(&o);
    for name in [format!("{}.npy", ids[0]), format!("{}.npy", ids[1]), format!("{}.txt", ids[2]), "val.txt".into()] {
        assert!(report.contains(&name), "report should name {name}:\n{report}");
    }
    assert!(report.contains("truncated"), "{report}");
}

#[test]
fn synth_force_replaces_a_dataset_without_stale_clips() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("synth");
    let count = |d: &Path| std::fs::read_dir(d.join("new_joint_vecs")).unwrap().count();
    assert!(m2dm(&["data", "synth", "--out", s(&dir), "--clips", "12"]).status.success());
    assert_eq!(count(&dir), 12);
    let o = m2dm(&["data", "synth", "--out", s(&dir), "--clips", "6", "--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(count(&dir), 6, "clips of the old dataset must not survive");
    assert!(m2dm(&["data", "check", s(&dir)]).status.success());
}

#[test]
fn synth_is_deterministic_for_a_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    for (d, seed) in [(&a, "3"), (&b, "3"), (&c, "4")] {
        assert!(m2dm(&["data", "synth", "--out", s(d), "--clips", "6", "--seed", seed]).status.success());
    }
    let read = |d: &Path| std::fs::read(d.join("new_joint_vecs/000002.npy")).unwrap();
    assert_eq!(read(&a), read(&b));
    assert_ne!(read(&a), read(&c));
}
