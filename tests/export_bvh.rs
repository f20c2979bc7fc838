//! BVH export checked by an independent parser (`bvh_anim`) and forward kinematics written here
//! from the BVH specification: the positions of the file must be the input joints, within 1 mm,
//! for joints with the t2m target bone lengths (the real HumanML3D clip and synthetic clips).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{fixture, m2dm, s, stderr};

use bvh_anim::ChannelType;
use m2dm_core::synth::{Action, generate_actions};
use m2dm_core::{Joints, Skeleton, npy};
use m2dm_motion_io::export::bvh::{BvhOptions, Units, bvh_joint_name, to_bvh_string};

type Mat = [[f64; 3]; 3];

fn rot(axis: usize, degrees: f64) -> Mat {
    let (sn, c) = degrees.to_radians().sin_cos();
    match axis {
        0 => [[1.0, 0.0, 0.0], [0.0, c, -sn], [0.0, sn, c]],
        1 => [[c, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, c]],
        _ => [[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]],
    }
}

fn mul(a: &Mat, b: &Mat) -> Mat {
    let mut m = [[0.0; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            m[r][c] = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

fn apply(m: &Mat, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| (0..3).map(|k| m[r][k] * v[k]).sum())
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// A parsed file: joint names in file order, and per frame the position of every joint and of
/// every end site (keyed `NAME/end`), by BVH forward kinematics: a joint's local transform is the
/// translation of its offset (plus position channels) then the rotation channels multiplied in the
/// order listed.
struct Parsed {
    names: Vec<String>,
    offsets: Vec<[f64; 3]>,
    frames: Vec<Vec<(String, [f64; 3])>>,
    frame_time: f64,
    /// Rotation channel values per frame, degrees, with the channel's joint.
    rotations: Vec<Vec<(String, f64)>>,
}

fn parse(text: &str) -> Parsed {
    let bvh = bvh_anim::from_str(text).unwrap();
    let joints: Vec<_> = bvh.joints().map(|j| j.data().clone()).collect();
    let names: Vec<String> = joints.iter().map(|j| j.name().to_string()).collect();
    let offsets = joints
        .iter()
        .map(|j| {
            let o = j.offset();
            [o.x as f64, o.y as f64, o.z as f64]
        })
        .collect();
    let mut frames = Vec::new();
    let mut rotations = Vec::new();
    for frame in bvh.frames() {
        let mut global: Vec<Mat> = Vec::new();
        let mut pos: Vec<[f64; 3]> = Vec::new();
        let mut out = Vec::new();
        let mut rots = Vec::new();
        for (i, j) in joints.iter().enumerate() {
            let o = j.offset();
            let mut translation = [o.x as f64, o.y as f64, o.z as f64];
            let mut local = rot(0, 0.0);
            for ch in j.channels() {
                let v = *frame.get(ch).unwrap() as f64;
                match ch.channel_type() {
                    ChannelType::PositionX => translation[0] += v,
                    ChannelType::PositionY => translation[1] += v,
                    ChannelType::PositionZ => translation[2] += v,
                    ChannelType::RotationX => local = mul(&local, &rot(0, v)),
                    ChannelType::RotationY => local = mul(&local, &rot(1, v)),
                    ChannelType::RotationZ => local = mul(&local, &rot(2, v)),
                }
                if ch.channel_type().is_rotation() {
                    rots.push((names[i].clone(), v));
                }
            }
            let (p, g) = match j.parent_index() {
                None => (translation, local),
                Some(parent) => (add(pos[parent], apply(&global[parent], translation)), mul(&global[parent], &local)),
            };
            out.push((names[i].clone(), p));
            if let Some(e) = j.end_site() {
                out.push((format!("{}/end", names[i]), add(p, apply(&g, [e.x as f64, e.y as f64, e.z as f64]))));
            }
            pos.push(p);
            global.push(g);
        }
        frames.push(out);
        rotations.push(rots);
    }
    Parsed { names, offsets, frames, frame_time: bvh.frame_time().as_secs_f64(), rotations }
}

/// Positions of the 22 t2m joints per frame, from a parsed file: a leaf joint is the end site of
/// its parent's BVH joint.
fn t2m_positions(parsed: &Parsed) -> Vec<Vec<[f64; 3]>> {
    let skel = Skeleton::t2m();
    let is_leaf = |j: usize| !skel.parents.contains(&Some(j));
    let keys: Vec<String> = (0..skel.len())
        .map(|j| match skel.parents[j] {
            Some(p) if is_leaf(j) => format!("{}/end", bvh_joint_name(skel.names[p])),
            _ => bvh_joint_name(skel.names[j]),
        })
        .collect();
    parsed
        .frames
        .iter()
        .map(|f| keys.iter().map(|k| f.iter().find(|(n, _)| n == k).unwrap_or_else(|| panic!("no {k}")).1).collect())
        .collect()
}

fn max_error(parsed: &Parsed, joints: &Joints, per_metre: f64) -> f64 {
    let got = t2m_positions(parsed);
    assert_eq!(got.len(), joints.frames());
    let mut worst: f64 = 0.0;
    for (t, frame) in got.iter().enumerate() {
        for (p, want) in frame.iter().zip(joints.frame(t)) {
            let want = [0, 1, 2].map(|k| want[k] as f64 * per_metre);
            worst = worst.max(dist(*p, want) / per_metre);
        }
    }
    worst
}

fn has_target_lengths(joints: &Joints) -> bool {
    let skel = Skeleton::t2m();
    let lengths = skel.bone_lengths.unwrap();
    (0..joints.frames()).all(|t| {
        let f = joints.frame(t);
        (1..skel.len()).all(|j| {
            let p = skel.parents[j].unwrap();
            let d = dist(f[j].map(f64::from), f[p].map(f64::from));
            (d - lengths[j]).abs() < 1e-4
        })
    })
}

#[test]
fn the_real_clip_comes_back_from_an_independent_parser() {
    let joints = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    assert!(has_target_lengths(&joints), "the fixture is on the target skeleton");
    let text = to_bvh_string(&joints, &BvhOptions::default()).unwrap();
    let parsed = parse(&text);
    assert_eq!(parsed.frames.len(), 170);
    assert!((parsed.frame_time - 0.05).abs() < 1e-9, "{}", parsed.frame_time);
    let err = max_error(&parsed, &joints, 1.0);
    assert!(err < 1e-3, "max position error {err} m");

    // Readable names, the target skeleton's offsets, and the root first with 6 channels.
    assert_eq!(parsed.names[0], "Pelvis");
    assert!(
        text.contains(
            "ROOT Pelvis\n{\n\tOFFSET 0.000000 0.000000 0.000000\n\tCHANNELS 6 Xposition Yposition Zposition"
        )
    );
    let skel = Skeleton::t2m();
    let target = skel.target_offsets().unwrap();
    for (j, name) in skel.names.iter().enumerate().skip(1) {
        if let Some(i) = parsed.names.iter().position(|n| *n == bvh_joint_name(name)) {
            assert!(dist(parsed.offsets[i], target[j]) < 1e-6, "{name}: {:?} vs {:?}", parsed.offsets[i], target[j]);
        }
    }
    for name in ["L_Hip", "R_Knee", "Spine3", "Neck", "L_Collar", "R_Shoulder", "L_Elbow", "Pelvis_L_Hip"] {
        assert!(parsed.names.iter().any(|n| n == name), "{name} in {:?}", parsed.names);
    }

    // Rotation curves are continuous: no channel moves more than the body can in 1/20 s (the
    // fastest bone of this clip turns 66° in a frame; world-frame arcs jumped by 147°).
    let mut jump: f64 = 0.0;
    for pair in parsed.rotations.windows(2) {
        for (a, b) in pair[0].iter().zip(&pair[1]) {
            jump = jump.max((a.1 - b.1).abs());
        }
    }
    assert!(jump < 60.0, "a rotation channel jumps {jump}° in one frame");
}

#[test]
fn synthetic_clips_come_back_within_a_millimetre() {
    let clips: [&[Action]; 4] = [
        &[Action::Walk, Action::TurnLeft, Action::RaiseArms],
        &[Action::SitDown, Action::StandUp, Action::Bow],
        &[Action::Jump, Action::Kick, Action::WaveRightHand],
        &[Action::Run, Action::TurnRight, Action::Clap],
    ];
    for (seed, actions) in clips.iter().enumerate() {
        let clip = generate_actions(actions, seed as u64).unwrap();
        assert!(has_target_lengths(&clip.joints), "{actions:?}");
        let parsed = parse(&to_bvh_string(&clip.joints, &BvhOptions::default()).unwrap());
        let err = max_error(&parsed, &clip.joints, 1.0);
        assert!(err < 1e-3, "{actions:?}: max position error {err} m");
    }
}

#[test]
fn centimetres_scale_offsets_and_positions_and_fps_sets_the_frame_time() {
    let clip = generate_actions(&[Action::Walk], 3).unwrap();
    let options = BvhOptions { fps: 30.0, units: Units::Centimetres, ..BvhOptions::default() };
    let parsed = parse(&to_bvh_string(&clip.joints, &options).unwrap());
    assert!((parsed.frame_time - 1.0 / 30.0).abs() < 1e-6);
    let err = max_error(&parsed, &clip.joints, 100.0);
    assert!(err < 1e-3, "{err} m");
    let i = parsed.names.iter().position(|n| n == "L_Knee").unwrap();
    let want = Skeleton::t2m().target_offsets().unwrap()[4].map(|v| v * 100.0);
    assert!(dist(parsed.offsets[i], want) < 1e-3, "{:?}", parsed.offsets[i]);
}

/// Joints whose bone lengths are not the target's come back on the target skeleton: every bone
/// has the target length and the input's direction, so positions differ.
#[test]
fn noisy_joints_come_back_on_the_target_skeleton() {
    let mut joints = generate_actions(&[Action::Walk, Action::WaveLeftHand], 5).unwrap().joints;
    let mut state = 12345u64;
    for p in &mut joints.positions {
        for v in p.iter_mut() {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            *v += ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.04;
        }
    }
    let parsed = parse(&to_bvh_string(&joints, &BvhOptions::default()).unwrap());
    let got = t2m_positions(&parsed);
    let skel = Skeleton::t2m();
    let lengths = skel.bone_lengths.unwrap();
    for (t, frame) in got.iter().enumerate() {
        let input = joints.frame(t);
        assert!(dist(frame[0], input[0].map(f64::from)) < 1e-5, "the root is where the input puts it");
        for j in 1..skel.len() {
            let p = skel.parents[j].unwrap();
            let bone = [0, 1, 2].map(|k| frame[j][k] - frame[p][k]);
            let len = dist(frame[j], frame[p]);
            assert!((len - lengths[j]).abs() < 1e-4, "frame {t} joint {j}: length {len}");
            let want = [0, 1, 2].map(|k| (input[j][k] - input[p][k]) as f64);
            let cos = (0..3).map(|k| bone[k] * want[k]).sum::<f64>() / (len * dist(want, [0.0; 3]));
            assert!(cos > 1.0 - 1e-6, "frame {t} joint {j}: direction off by {}", cos.acos());
        }
    }
    assert!(max_error(&parsed, &joints, 1.0) > 0.005, "noisy bone lengths cannot be kept");
}

#[test]
fn cli_writes_bvh_from_features_and_joints() {
    let tmp = tempfile::tempdir().unwrap();
    let want = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    for (flag, file) in [("--features", "012314_features.npy"), ("--joints", "012314_joints.npy")] {
        let out = tmp.path().join("m.bvh");
        let o = m2dm(&["motion", "bvh", flag, s(&fixture(file)), "--out", s(&out)]);
        assert!(o.status.success(), "{}", stderr(&o));
        let parsed = parse(&std::fs::read_to_string(&out).unwrap());
        let err = max_error(&parsed, &want, 1.0);
        assert!(err < 1e-3, "{flag}: {err} m");
    }
    let out = tmp.path().join("cm.bvh");
    let o = m2dm(&["motion", "bvh", "--joints", s(&fixture("012314_joints.npy")), "--out", s(&out), "--units", "cm"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(max_error(&parse(&std::fs::read_to_string(&out).unwrap()), &want, 100.0) < 1e-3);
}

#[test]
fn cli_refuses_bad_input_with_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.bvh");
    let run = |args: &[&str]| {
        let mut all = vec!["motion", "bvh"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--out", s(&out)]);
        let o = m2dm(&all);
        assert!(!o.status.success(), "{args:?} must fail");
        assert!(!out.exists(), "no output on error");
        stderr(&o)
    };

    let kit_joints = tmp.path().join("kit_joints.npy");
    npy::write_f32(&kit_joints, &[4, 21, 3], &[0.1; 4 * 21 * 3]).unwrap();
    let e = run(&["--joints", s(&kit_joints)]);
    assert!(e.contains("kit_joints.npy") && e.contains("KIT") && e.contains("t2m"), "{e}");

    let kit_features = tmp.path().join("kit_features.npy");
    npy::write_f32(&kit_features, &[4, 251], &[0.0; 4 * 251]).unwrap();
    let e = run(&["--features", s(&kit_features)]);
    assert!(e.contains("kit_features.npy") && e.contains("KIT"), "{e}");

    let bad = tmp.path().join("bad.npy");
    npy::write_f32(&bad, &[4, 10], &[0.0; 40]).unwrap();
    let e = run(&["--joints", s(&bad)]);
    assert!(e.contains("bad.npy") && e.contains("[4, 10]") && e.contains("(T, 22, 3)"), "{e}");
    let e = run(&["--features", s(&bad)]);
    assert!(e.contains("bad.npy") && e.contains("(T, 263)"), "{e}");

    let nan = tmp.path().join("nan.npy");
    let mut data = vec![0.5; 3 * 22 * 3];
    data[7] = f32::NAN;
    // Written raw: m2dm itself never writes a NaN.
    std::fs::write(&nan, npy::to_bytes(&[3, 22, 3], &data).unwrap()).unwrap();
    let e = run(&["--joints", s(&nan)]);
    assert!(e.contains("nan.npy") && e.contains("not finite"), "{e}");

    let e = run(&["--joints", s(&fixture("012314_joints.npy")), "--fps", "0"]);
    assert!(e.contains("fps") && e.contains("positive"), "{e}");

    let e = run(&[]);
    assert!(e.contains("--joints") && e.contains("--features"), "{e}");
    let e = run(&["--joints", s(&fixture("012314_joints.npy")), "--features", s(&fixture("012314_features.npy"))]);
    assert!(e.contains("cannot be used with"), "{e}");
}
