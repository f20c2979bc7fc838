//! Motion features from joint positions: HumanML3D's `process_file`.
//!
//! The steps, in the order of HumanML3D's `motion_representation.ipynb`:
//! 1. retarget to the target skeleton: scale the root trajectory by the ratio of leg lengths,
//!    take local rotations by inverse kinematics, and rebuild positions by forward kinematics with
//!    the target bone offsets;
//! 2. put the lowest joint of the clip on the floor (Y = 0);
//! 3. move the root of frame 0 to the XZ origin;
//! 4. rotate about Y so that frame 0 faces Z+;
//! 5. detect foot contacts: a foot joint is in contact when its squared displacement to the next
//!    frame is below the threshold (0.002 m²);
//! 6. build the root data, ric positions, continuous-6D rotations (IK with a smoothed facing
//!    direction), root-frame velocities and contacts.
//!
//! The result has one row fewer than the input (velocities need two frames).
//! The quirks of HumanML3D's kinematics are documented in [`crate::kinematics`].

use crate::array::{Features, Joints};
use crate::error::{Error, Result};
use crate::kinematics::{forward_kinematics, inverse_kinematics};
use crate::layout::MotionLayout;
use crate::quat::{self, Quat, Vec3};
use crate::skeleton::Skeleton;

/// HumanML3D's foot-contact threshold on the squared per-frame displacement, in m².
pub const FOOT_CONTACT_THRESHOLD: f64 = 0.002;

/// Retarget `frames` to `target` offsets (HumanML3D's `uniform_skeleton`).
pub fn uniform_skeleton(skel: &Skeleton, frames: &[Vec<Vec3>], target: &[Vec3]) -> Vec<Vec<Vec3>> {
    let src = skel.offsets_from_frame(&frames[0]);
    let leg =
        |o: &[Vec3]| skel.leg_joints.iter().map(|&j| o[j].iter().fold(0.0f64, |m, v| m.max(v.abs()))).sum::<f64>();
    let ratio = leg(target) / leg(&src);
    let root: Vec<Vec3> = frames.iter().map(|f| quat::scale(f[0], ratio)).collect();
    let rotations = inverse_kinematics(skel, frames, false);
    forward_kinematics(skel, &rotations, &root, target)
}

/// Contacts of two foot joints per frame transition (HumanML3D's rule): `true` where the squared displacement
/// from frame `t` to `t + 1` is below `threshold` ([`FOOT_CONTACT_THRESHOLD`] in HumanML3D).
pub fn foot_contacts(frames: &[Vec<Vec3>], feet: [usize; 2], threshold: f64) -> Vec<[bool; 2]> {
    frames
        .windows(2)
        .map(|w| {
            feet.map(|j| {
                let d = quat::sub(w[1][j], w[0][j]);
                quat::dot(d, d) < threshold
            })
        })
        .collect()
}

/// HumanML3D features `(T − 1, D)` from joint positions `(T, J, 3)` on `skeleton`.
///
/// The skeleton must define target bone lengths (the t2m skeleton does; KIT's target skeleton is
/// not shipped, so KIT joints are rejected). Needs at least two frames.
pub fn features_from_joints(joints: &Joints, skeleton: &Skeleton) -> Result<Features> {
    features_from_joints_with(joints, skeleton, FOOT_CONTACT_THRESHOLD)
}

/// [`features_from_joints`] with an explicit foot-contact threshold (m²).
pub fn features_from_joints_with(joints: &Joints, skeleton: &Skeleton, feet_threshold: f64) -> Result<Features> {
    let layout: MotionLayout = skeleton.kind.layout();
    if joints.joints != layout.joints {
        return Err(Error::Shape {
            what: format!("joints for the {} skeleton", skeleton.kind),
            expected: format!("(T, {}, 3)", layout.joints),
            found: vec![joints.frames(), joints.joints, 3],
        });
    }
    if joints.frames() < 2 {
        return Err(Error::invalid("joints", format!("{} frame(s); features need at least 2", joints.frames())));
    }
    if let Some(p) = joints.positions.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(Error::invalid(
            "joints",
            format!("non-finite position at frame {}, joint {}", p / joints.joints, p % joints.joints),
        ));
    }
    let target = skeleton.target_offsets().ok_or_else(|| {
        Error::invalid(format!("{} skeleton", skeleton.kind), "no target bone lengths to retarget to")
    })?;

    let frames = joints.to_frames_f64();
    check_not_degenerate(skeleton, &frames[0])?;

    // 1. Retarget.
    let mut pos = uniform_skeleton(skeleton, &frames, &target);
    // 2. Floor.
    let floor = pos.iter().flatten().fold(f64::INFINITY, |m, p| m.min(p[1]));
    pos.iter_mut().flatten().for_each(|p| p[1] -= floor);
    // 3. XZ of the first root at the origin.
    let init = pos[0].clone();
    let origin = [init[0][0], 0.0, init[0][2]];
    pos.iter_mut().flatten().for_each(|p| *p = quat::sub(*p, origin));
    // 4. Face Z+ (process_file's own facing: (r_hip − l_hip) + (r_shoulder − l_shoulder)).
    let [r_hip, l_hip, sdr_r, sdr_l] = skeleton.face_joints;
    let across = quat::normalize(quat::add(quat::sub(init[r_hip], init[l_hip]), quat::sub(init[sdr_r], init[sdr_l])));
    let forward = quat::normalize(quat::cross([0.0, 1.0, 0.0], across));
    let face = quat::qbetween(forward, [0.0, 0.0, 1.0]);
    pos.iter_mut().flatten().for_each(|p| *p = quat::qrot(face, *p));
    let global = pos;

    // 5. Foot contacts.
    let feet_l = foot_contacts(&global, skeleton.left_foot, feet_threshold);
    let feet_r = foot_contacts(&global, skeleton.right_foot, feet_threshold);

    // 6. Rotations with a smoothed facing direction; root rotation per frame.
    let rotations = inverse_kinematics(skeleton, &global, true);
    let r_rot: Vec<Quat> = rotations.iter().map(|q| q[0]).collect();

    let t_out = global.len() - 1;
    let dim = layout.dim();
    let mut data = vec![0.0f32; t_out * dim];
    for t in 0..t_out {
        let row = &mut data[t * dim..(t + 1) * dim];
        // Root angular velocity: asin of the Y component of r_rot[t+1] · r_rot[t]⁻¹.
        let r_vel = quat::qmul(r_rot[t + 1], quat::qinv(r_rot[t]));
        row[layout.root_rot_vel().start] = r_vel[2].clamp(-1.0, 1.0).asin() as f32;
        // Root linear velocity, in the root frame of t+1.
        let v = quat::qrot(r_rot[t + 1], quat::sub(global[t + 1][0], global[t][0]));
        let lv = layout.root_lin_vel().start;
        row[lv] = v[0] as f32;
        row[lv + 1] = v[2] as f32;
        row[layout.root_height().start] = global[t][0][1] as f32;
        // ric: positions relative to the root on XZ, rotated into the root frame.
        let root = global[t][0];
        for (j, c) in layout.ric().step_by(3).enumerate() {
            let p = global[t][j + 1];
            let local = quat::qrot(r_rot[t], [p[0] - root[0], p[1], p[2] - root[2]]);
            row[c..c + 3].copy_from_slice(&local.map(|x| x as f32));
        }
        for (j, c) in layout.rot6d().step_by(6).enumerate() {
            row[c..c + 6].copy_from_slice(&quat::to_cont6d(rotations[t][j + 1]).map(|x| x as f32));
        }
        for (j, c) in layout.local_vel().step_by(3).enumerate() {
            let vel = quat::qrot(r_rot[t], quat::sub(global[t + 1][j], global[t][j]));
            row[c..c + 3].copy_from_slice(&vel.map(|x| x as f32));
        }
        let fc = layout.foot_contact().start;
        let as_f32 = |c: [bool; 2]| c.map(|down| if down { 1.0f32 } else { 0.0 });
        row[fc..fc + 2].copy_from_slice(&as_f32(feet_l[t]));
        row[fc + 2..fc + 4].copy_from_slice(&as_f32(feet_r[t]));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            "joints",
            format!(
                "the features of frame {} are not finite (dim {}): the joints of frames {}..={} are degenerate or too \
                 large",
                i / dim,
                i % dim,
                i / dim,
                i / dim + 1
            ),
        ));
    }
    Features::new(dim, data)
}

/// Frame 0 must define a body: legs of some length (the retargeting scale is their ratio) and a facing
/// direction (hips or shoulders apart).
fn check_not_degenerate(skeleton: &Skeleton, frame0: &[Vec3]) -> Result<()> {
    let src = skeleton.offsets_from_frame(frame0);
    let leg: f64 = skeleton.leg_joints.iter().map(|&j| src[j].iter().fold(0.0f64, |m, v| m.max(v.abs()))).sum();
    let [r_hip, l_hip, sdr_r, sdr_l] = skeleton.face_joints;
    let across = quat::add(quat::sub(frame0[r_hip], frame0[l_hip]), quat::sub(frame0[sdr_r], frame0[sdr_l]));
    let name = |j: usize| skeleton.names[j];
    if leg.is_nan() || leg <= 1e-9 {
        let [a, b] = skeleton.leg_joints;
        return Err(Error::invalid(
            "joints",
            format!(
                "frame 0: the leg bones ending at `{}` and `{}` have zero length, so the skeleton cannot be scaled \
                 (are all joints at one point?)",
                name(a),
                name(b)
            ),
        ));
    }
    let apart = quat::norm([across[0], 0.0, across[2]]);
    if apart.is_nan() || apart <= 1e-9 {
        return Err(Error::invalid(
            "joints",
            format!(
                "frame 0: `{}`/`{}` and `{}`/`{}` are not apart across the body, so it has no facing direction",
                name(r_hip),
                name(l_hip),
                name(sdr_r),
                name(sdr_l)
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::recover_from_ric;

    #[test]
    fn rejects_bad_input() {
        let t2m = Skeleton::t2m();
        let one = Joints::new(22, vec![[0.0; 3]; 22]).unwrap();
        assert!(features_from_joints(&one, &t2m).is_err());
        let wrong = Joints::new(21, vec![[0.0; 3]; 42]).unwrap();
        assert!(matches!(features_from_joints(&wrong, &t2m), Err(Error::Shape { .. })));
        let kit = Joints::new(21, vec![[0.0; 3]; 42]).unwrap();
        assert!(features_from_joints(&kit, &Skeleton::kit()).is_err());
        let mut nan = vec![[0.0; 3]; 44];
        nan[30][1] = f32::NAN;
        let e = features_from_joints(&Joints::new(22, nan).unwrap(), &t2m).unwrap_err();
        assert!(e.to_string().contains("frame 1, joint 8"), "{e}");
    }

    #[test]
    fn degenerate_or_huge_joints_are_an_error_not_nan() {
        let t2m = Skeleton::t2m();
        let zeros = Joints::new(22, vec![[0.0; 3]; 22 * 5]).unwrap();
        let e = features_from_joints(&zeros, &t2m).unwrap_err().to_string();
        assert!(e.contains("frame 0") && e.contains("zero length"), "{e}");
        // A body standing straight up with every joint on one vertical line: no facing direction.
        let line: Vec<[f32; 3]> = (0..22 * 3).map(|i| [0.0, (i % 22) as f32 * 0.1, 0.0]).collect();
        let e = features_from_joints(&Joints::new(22, line).unwrap(), &t2m).unwrap_err().to_string();
        assert!(e.contains("frame 0") && (e.contains("facing") || e.contains("zero length")), "{e}");
        // Finite but astronomically large positions overflow f32 in the features.
        let offsets = t2m.target_offsets().unwrap();
        let rest = forward_kinematics(&t2m, &[vec![quat::IDENTITY; 22]], &[[0.0, 1.0, 0.0]], &offsets).remove(0);
        let mut frames = vec![rest.clone(), rest.clone(), rest];
        frames[1].iter_mut().for_each(|p| p[0] -= 3e38);
        frames[2].iter_mut().for_each(|p| p[0] += 3e38);
        let e = features_from_joints(&Joints::from_frames_f64(&frames), &t2m).unwrap_err().to_string();
        assert!(e.contains("not finite") && e.contains("frame 1"), "{e}");
    }

    #[test]
    fn features_of_a_rest_pose_walk_recover_the_walk() {
        // A rest pose sliding along X and turning: recover_from_ric of the features must give the
        // (grounded, origin-centred, Z+-facing) positions back.
        let skel = Skeleton::t2m();
        let offsets = skel.target_offsets().unwrap();
        let frames: Vec<Vec<Vec3>> = (0..30)
            .map(|t| {
                let mut q = vec![quat::IDENTITY; 22];
                q[0] = quat::from_axis_angle([0.0, 1.0, 0.0], 0.3 + 0.01 * t as f64);
                forward_kinematics(&skel, &[q], &[[0.5 + 0.02 * t as f64, 1.0, 0.1]], &offsets).remove(0)
            })
            .collect();
        let f = features_from_joints(&Joints::from_frames_f64(&frames), &skel).unwrap();
        assert_eq!(f.frames(), 29);
        let j = recover_from_ric(&f, &MotionLayout::HUMANML3D).unwrap();
        // Pairwise distances are rigid-motion invariant: compare frame 10's.
        let a = &frames[10];
        let b = j.frame(10);
        for (x, y) in [(0, 15), (10, 21), (7, 20)] {
            let da = quat::norm(quat::sub(a[x], a[y]));
            let db = quat::norm(quat::sub(b[x].map(f64::from), b[y].map(f64::from)));
            assert!((da - db).abs() < 1e-5, "{da} vs {db}");
        }
        // Grounded: the lowest joint over the clip is on the floor.
        let min_y = j.positions.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
        assert!(min_y.abs() < 1e-5, "{min_y}");
    }
}
