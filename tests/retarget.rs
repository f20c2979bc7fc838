//! Retargeting onto a user's skeleton, checked by posing the written file with the BVH parser's forward
//! kinematics: onto the t2m skeleton itself the motion comes back exactly; onto another skeleton (Mocapbank's,
//! with its own proportions and axes) every bone the map drives points along the motion's (legs bent by the IK
//! that plants their feet excepted), the root follows the pelvis's height at the skeletons' scale, and planted
//! feet stay planted (foot sliding measured against the source's).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::path::{Path, PathBuf};

use common::cli::{fixture, m2dm, s, stderr};
use m2dm_core::quat::{self, Vec3};
use m2dm_core::synth::{Action, generate_actions};
use m2dm_core::{Joints, Skeleton, npy};
use m2dm_motion_io::export::bvh::{BvhOptions, to_bvh_string};
use m2dm_motion_io::import::bvh::Bvh;
use m2dm_motion_io::import::map::{Conversion, JointMap};
use m2dm_motion_io::retarget::{bvh_text, foot_contacts, foot_sliding, retarget};

fn mocapbank() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bvh/mocapbank.bvh")
}

fn angle_degrees(a: Vec3, b: Vec3) -> f64 {
    (quat::dot(a, b) / (quat::norm(a) * quat::norm(b))).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The retargeted file, parsed back from its text, with its t2m joints' positions (metres, Y up) per frame.
fn retargeted(joints: &Joints, target: &Bvh, map: &JointMap) -> (Bvh, Vec<Vec<Option<Vec3>>>, f64) {
    let r = retarget(joints, target, map, 20.0).unwrap();
    let parsed = Bvh::parse(&bvh_text(&r.bvh), Path::new("retargeted.bvh")).unwrap();
    let sources = map.resolve(&parsed).unwrap();
    let conversion = Conversion::new(map, &parsed, &sources);
    let frames = (0..parsed.frames())
        .map(|t| {
            let pose = parsed.pose(t);
            sources.iter().map(|s| s.map(|i| conversion.position(pose.positions[i]))).collect()
        })
        .collect();
    (parsed, frames, r.scale)
}

#[test]
fn onto_the_t2m_skeleton_itself_the_motion_comes_back() {
    let joints = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    let own = Bvh::parse(&to_bvh_string(&joints, &BvhOptions::default()).unwrap(), Path::new("own.bvh")).unwrap();
    let map = JointMap::detect(&own).unwrap();
    let (parsed, frames, scale) = retargeted(&joints, &own, &map);
    assert!((scale - 1.0).abs() < 1e-5, "{scale} (the file keeps 6 decimals)");
    assert_eq!(parsed.frames(), joints.frames());
    let want = joints.to_frames_f64();
    let worst = frames
        .iter()
        .zip(&want)
        .flat_map(|(got, want)| got.iter().zip(want).filter_map(|(g, w)| g.map(|g| quat::norm(quat::sub(g, *w)))))
        .fold(0.0, f64::max);
    assert!(worst < 1e-4, "joints come back {worst} m off");
}

#[test]
fn onto_another_skeleton_bones_follow_the_motion_and_feet_stay_planted() {
    let target = Bvh::read(&mocapbank()).unwrap();
    let map = JointMap::detect(&target).unwrap();
    assert_eq!(map.name, "mocapbank");
    let joints = generate_actions(&[Action::Walk, Action::TurnLeft, Action::Walk], 3).unwrap().joints;
    let (parsed, frames, scale) = retargeted(&joints, &target, &map);
    assert_eq!(parsed.joints.len(), target.joints.len(), "the target's hierarchy, unchanged");
    eprintln!("leg ratio (scale) {scale:.3}");
    assert!((0.7..1.5).contains(&scale), "leg ratio {scale}");
    let skel = Skeleton::t2m();
    let want = joints.to_frames_f64();
    // Limb bones (each the only mapped child of its joint): directions as the motion's; on frames where a leg's
    // foot is down the IK that keeps it planted bends that leg (reported, bounded).
    let contacts = foot_contacts(&joints);
    let (arms, legs) = ([(16, 18), (18, 20), (17, 19), (19, 21)], [(1, 4, 0), (4, 7, 0), (2, 5, 1), (5, 8, 1)]);
    let (mut arm, mut free_leg, mut planted_leg) = (0.0f64, 0.0f64, 0.0f64);
    for (t, (got, want)) in frames.iter().zip(&want).enumerate() {
        let angle = |a: usize, b: usize| {
            let (Some(ga), Some(gb)) = (got[a], got[b]) else {
                panic!("{} or {} unmapped", skel.names[a], skel.names[b])
            };
            angle_degrees(quat::sub(gb, ga), quat::sub(want[b], want[a]))
        };
        for &(a, b) in &arms {
            arm = arm.max(angle(a, b));
        }
        for &(a, b, foot) in &legs {
            let down = t > 0 && contacts[t][foot] && contacts[t - 1][foot];
            let slot = if down { &mut planted_leg } else { &mut free_leg };
            *slot = slot.max(angle(a, b));
        }
    }
    eprintln!(
        "bone directions: arms within {arm:.1e}°, legs within {free_leg:.1e}° (foot up), {planted_leg:.1}° (foot down, IK)"
    );
    assert!(arm < 0.1 && free_leg < 0.1, "a limb is off the motion's direction: arms {arm}°, legs {free_leg}°");
    assert!(planted_leg < 15.0, "the IK bends a planted leg by {planted_leg}°");
    // The pelvis follows the motion's height at the skeletons' scale (its path on the floor also carries the
    // shift that keeps planted feet planted).
    let pelvis = frames.iter().zip(&want).map(|(g, w)| (g[0].unwrap()[1] - scale * w[0][1]).abs()).fold(0.0, f64::max);
    assert!(pelvis < 1e-4, "the pelvis is {pelvis} m off the scaled motion's height");
    // Planted feet stay planted: the ankles' horizontal speed over the source's contact frames, at the source's
    // scale, is the source's (the walk's own sliding), not more.
    assert!(contacts.iter().flatten().filter(|c| **c).count() > 20, "the walk has planted feet");
    let ankles = |f: &[Option<Vec3>]| vec![f[7].unwrap(), f[8].unwrap()];
    let source: Vec<Vec<Vec3>> = want.iter().map(|f| vec![f[7], f[8]]).collect();
    let moved: Vec<Vec<Vec3>> =
        frames.iter().map(|f| ankles(f).into_iter().map(|p| quat::scale(p, 1.0 / scale)).collect()).collect();
    let (before, after) = (foot_sliding(&source, &contacts, 20.0), foot_sliding(&moved, &contacts, 20.0));
    eprintln!(
        "foot sliding over contact frames: source {before:.4} m/s, retargeted (at the source's scale) {after:.4} m/s"
    );
    assert!(after <= before + 1e-3, "retargeting added sliding: {before} -> {after} m/s");
}

#[test]
fn cli_retargets_onto_a_bvh_and_names_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("on_mocapbank.bvh");
    let o = m2dm(&[
        "motion",
        "retarget",
        "--features",
        s(&fixture("012314_features.npy")),
        "--to",
        s(&mocapbank()),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let parsed = Bvh::read(&out).unwrap();
    assert_eq!(parsed.joint_names(), Bvh::read(&mocapbank()).unwrap().joint_names());
    assert_eq!(parsed.frames(), npy::read_f32(&fixture("012314_features.npy")).unwrap().shape[0]);
    let o = m2dm(&[
        "motion",
        "retarget",
        "--joints",
        s(&fixture("012314_joints.npy")),
        "--to",
        s(&tmp.path().join("none.bvh")),
        "--out",
        s(&out),
    ]);
    assert!(!o.status.success() && stderr(&o).contains("none.bvh"), "{}", stderr(&o));
}

/// The GLB of a retargeted motion poses (by the glTF spec, through gltf-rs) where the BVH does: every joint of
/// the target, in metres with Y up, at every frame.
#[test]
fn the_retargeted_glb_poses_as_the_retargeted_bvh() {
    let target = Bvh::read(&mocapbank()).unwrap();
    let map = JointMap::detect(&target).unwrap();
    let joints = generate_actions(&[Action::Walk, Action::Jump], 5).unwrap().joints;
    let r = retarget(&joints, &target, &map, 20.0).unwrap();
    let loaded = common::gltf_pose::load(&m2dm_motion_io::retarget::to_glb(&r).unwrap());
    assert_eq!(loaded.times.len(), joints.frames());
    let mut worst = 0.0f64;
    for t in 0..r.bvh.frames() {
        let bvh_pose = r.bvh.pose(t);
        let glb_pose = loaded.pose(t);
        for (j, joint) in r.bvh.joints.iter().enumerate().filter(|(_, j)| !j.end_site) {
            let node = loaded.names.iter().position(|n| *n == joint.name).unwrap();
            let want = r.conversion.position(bvh_pose.positions[j]);
            worst = worst.max(quat::norm(quat::sub(glb_pose[node].0, want)));
        }
    }
    assert!(worst < 1e-4, "the GLB's joints are {worst} m off the BVH's");
}
