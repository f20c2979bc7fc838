//! BVH export of t2m (HumanML3D) motions, for Blender, MotionBuilder and other animation tools.
//!
//! # What the file holds
//!
//! - **The target skeleton.** Offsets are the t2m target skeleton's
//!   ([`Skeleton::target_offsets`](m2dm_core::Skeleton::target_offsets)): HumanML3D's rest directions scaled by its bone lengths. Every
//!   frame is posed on that one skeleton, so input joints whose bone lengths differ from the target
//!   (noisy or generated motion) come back with the target's bone lengths and their own bone
//!   directions; input with exact target lengths (every HumanML3D clip, the synthetic dataset)
//!   comes back exactly (to the file's 6 decimals).
//! - **Units and axes.** Metres by default (centimetres on request, [`Units`]), Y up, the body
//!   facing +Z in the rest pose with its left side at +X, as in HumanML3D. BVH has no comment
//!   syntax and many parsers reject one, so the units are stated here and in the CLI help, not in
//!   the file.
//! - **Channels.** The root has `Xposition Yposition Zposition Zrotation Xrotation Yrotation`
//!   (its rotation is a pure yaw, which ZXY never locks); every other joint has
//!   `Zrotation Yrotation Xrotation`, in degrees. The local rotation matrix is the product in the
//!   order listed (`Rz·Ry·Rx`). ZYX locks only when Y, the twist of the bones that hang along Y at
//!   rest, reaches ±90°, which minimal-twist bones never do, whereas ZXY would lock at every
//!   90° hip flexion (sitting). Angles are unwrapped frame to frame (they may leave ±180° so that
//!   curves never jump) and at gimbal lock the free angle keeps its last value.
//!
//! # Hierarchy
//!
//! Joints are named after [`Skeleton::names`](m2dm_core::Skeleton::names) (`Pelvis`, `L_Hip`, `R_Knee`, `Spine3`, `L_Elbow`,
//! ...). The leaves (toes `L_Foot`/`R_Foot`, `Head`, wrists) are `End Site`s of their parents.
//!
//! HumanML3D's rotation "of a joint" `q[c]` turns the bone from the joint's parent to the joint
//! (it rotates `c`'s offset), while a BVH joint's channels turn its children's offsets. So the BVH
//! joint at `p` carries the rotation of the bone `p → c`.
//!
//! At the two branching joints, pelvis (children hips and spine1) and spine3 (neck and both
//! collars), HumanML3D's bones turn independently (its forward kinematics starts the arm chains
//! again from the root rotation, and the hip and spine bones each have their own), which one BVH
//! rotation cannot express. As in the CMU motion-capture BVH files (`LHipJoint`, `LowerBack`),
//! each such bone gets its own joint of zero offset at the branch: `Pelvis_L_Hip`,
//! `Pelvis_R_Hip`, `Pelvis_Spine1`, `Spine3_L_Collar`, `Spine3_R_Collar` (spine3's own rotation
//! turns the neck). In Blender these are the bones from the pelvis to each hip and from spine3 to
//! each collar. The root `Pelvis` carries the position and the heading: the yaw that turns +Z to
//! the facing direction of hips and shoulders.
//!
//! # Rotations
//!
//! Each bone's rotation is the shortest arc from its rest direction to its direction in the
//! frame, as in HumanML3D's inverse kinematics ([`m2dm_core::kinematics::inverse_kinematics`]),
//! but measured in the frame of its BVH parent rather than in world axes: HumanML3D's world-frame
//! arcs swing the bones' twist around whenever the body turns away from +Z (on HumanML3D clip
//! 012314, which turns around, its local rotations jump by up to 147° between frames), while
//! arcs in the parent's frame follow the body. Both reproduce every bone direction, so the
//! positions are the same.
//!
//! # Opening it in Blender
//!
//! File > Import > Motion Capture (.bvh) with the importer's defaults: Scale 1.0 (for metres; 0.01
//! for a centimetre file), Forward −Z, Up Y, Rotation "Native" (the file's Euler orders); tick
//! "Scene FPS" to play at the file's rate. The figure stands on the floor with Blender's Z up and
//! faces the front view (−Y).

use std::fmt::Write as _;
use std::path::Path;

use m2dm_core::Joints;
use m2dm_core::quat::{self, Vec3};

use super::names::RigNames;
use super::rig::{Node, Rig};
use super::{Result, check_fps};

/// Axis indices of the root's rotation channels, in the order written (ZXY).
pub const ROOT_ORDER: [usize; 3] = [2, 0, 1];
/// Axis indices of every other joint's rotation channels, in the order written (ZYX).
pub const JOINT_ORDER: [usize; 3] = [2, 1, 0];

/// Length unit of a BVH file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Units {
    /// Metres, as the joints arrays (Blender: import scale 1.0).
    #[default]
    Metres,
    /// Centimetres, as many motion-capture tools expect (Blender: import scale 0.01).
    Centimetres,
}

impl Units {
    /// File units per metre.
    pub fn per_metre(self) -> f64 {
        match self {
            Units::Metres => 1.0,
            Units::Centimetres => 100.0,
        }
    }
}

/// Options of the BVH writer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BvhOptions {
    /// Frames per second of the motion (HumanML3D: 20); the file's `Frame Time` is `1 / fps`.
    pub fps: f64,
    /// Length unit of offsets and root positions.
    pub units: Units,
    /// The joints' names: t2m's or Mixamo's.
    pub names: RigNames,
}

impl Default for BvhOptions {
    /// 20 fps (HumanML3D's rate), metres, t2m names.
    fn default() -> BvhOptions {
        BvhOptions { fps: 20.0, units: Units::Metres, names: RigNames::T2m }
    }
}

/// The BVH name of a t2m joint: `pelvis` → `Pelvis`, `left_hip` → `L_Hip`, `spine1` → `Spine1`.
pub fn bvh_joint_name(name: &str) -> String {
    name.split('_')
        .map(|part| match part {
            "left" => "L".to_owned(),
            "right" => "R".to_owned(),
            _ => {
                let mut c = part.chars();
                c.next().map(|f| f.to_ascii_uppercase().to_string() + c.as_str()).unwrap_or_default()
            }
        })
        .collect::<Vec<_>>()
        .join("_")
}

/// The rotation matrix of `angle` radians about axis `axis` (0 = X, 1 = Y, 2 = Z), row-major.
pub(crate) fn axis_matrix(axis: usize, angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let (p, q) = ((axis + 1) % 3, (axis + 2) % 3);
    let mut m = [[0.0; 3]; 3];
    m[axis][axis] = 1.0;
    m[p][p] = c;
    m[q][q] = c;
    m[q][p] = s;
    m[p][q] = -s;
    m
}

fn matmul(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    m
}

fn transpose(a: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = a;
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = a[c][r];
        }
    }
    m
}

/// `a` moved by a multiple of 2π to lie within π of `near`.
fn unwrap_near(a: f64, near: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    a + tau * ((near - a) / tau).round()
}

/// Tait–Bryan angles `[α, β, γ]` (radians) of the rotation matrix `m = R_i(α)·R_j(β)·R_k(γ)`
/// (row-major) for the axes `order = [i, j, k]`. Of the two solutions the one nearest `prev` is
/// returned, each angle unwrapped towards `prev`; without `prev`, the one with β in [−90°, 90°]
/// and the others in (−180°, 180°]. At gimbal lock (β = ±90°) only a sum or difference of α and
/// γ is defined, and γ keeps its previous value.
pub fn euler(m: [[f64; 3]; 3], order: [usize; 3], prev: Option<[f64; 3]>) -> [f64; 3] {
    use std::f64::consts::PI;
    let [i, j, k] = order;
    // +1 for a cyclic order (XYZ, YZX, ZXY), −1 otherwise.
    let s = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let sb = (s * m[i][k]).clamp(-1.0, 1.0);
    let cb = m[i][i].hypot(m[i][j]);
    let beta = sb.atan2(cb);
    let candidates: Vec<[f64; 3]> = if cb > 1e-9 {
        let alpha = (-s * m[j][k]).atan2(m[k][k]);
        let gamma = (-s * m[i][j]).atan2(m[i][i]);
        vec![[alpha, beta, gamma], [alpha + PI, PI - beta, gamma + PI]]
    } else {
        // R_i(α) = m · R_k(γ)ᵀ · R_j(β)ᵀ with γ held.
        let gamma = prev.map_or(0.0, |p| p[2]);
        let a = matmul(matmul(m, transpose(axis_matrix(k, gamma))), transpose(axis_matrix(j, beta)));
        let (p, q) = ((i + 1) % 3, (i + 2) % 3);
        vec![[a[q][p].atan2(a[p][p]), beta, gamma]]
    };
    match prev {
        None => {
            let c = candidates[0];
            [unwrap_near(c[0], 0.0), c[1], unwrap_near(c[2], 0.0)]
        }
        Some(p) => candidates
            .into_iter()
            .map(|c| [unwrap_near(c[0], p[0]), unwrap_near(c[1], p[1]), unwrap_near(c[2], p[2])])
            .min_by(|a, b| {
                let d = |c: &[f64; 3]| (0..3).map(|n| (c[n] - p[n]).powi(2)).sum::<f64>();
                d(a).total_cmp(&d(b))
            })
            .unwrap_or([0.0; 3]),
    }
}

/// The channel names of a rotation order, e.g. `Zrotation Yrotation Xrotation`.
fn rotation_channels(order: [usize; 3]) -> String {
    order.map(|a| ["Xrotation", "Yrotation", "Zrotation"][a]).join(" ")
}

/// A number for the file: fixed decimals, no negative zero.
fn num(s: &mut String, v: f64, decimals: usize) {
    let v = if v == 0.0 { 0.0 } else { v };
    let _ = write!(s, "{v:.decimals$}");
}

/// The BVH text of a t2m motion (see the [module documentation](self) for the conventions).
///
/// # Errors
/// [`Error::Skeleton`](crate::Error::Skeleton) unless the joints have the 22 joints of the t2m skeleton (KIT-ML motions
/// are refused: KIT has no target skeleton here); [`m2dm_core::Error::Invalid`] for an empty motion, a
/// non-finite position or a frame rate that is not positive.
pub fn to_bvh_string(joints: &Joints, options: &BvhOptions) -> Result<String> {
    let rig = Rig::for_motion(joints, "BVH export", options.names)?;
    check_fps(options.fps)?;
    let nodes = &rig.nodes;
    let scale = options.units.per_metre();
    let decimals = match options.units {
        Units::Metres => 6,
        Units::Centimetres => 4,
    };

    let mut s = String::with_capacity(1024 + joints.frames() * nodes.len() * 36);
    s.push_str("HIERARCHY\n");
    write_node(&mut s, nodes, 0, 0, scale, decimals);
    let _ = write!(s, "MOTION\nFrames: {}\nFrame Time: {:.7}\n", joints.frames(), 1.0 / options.fps);

    let mut prev: Vec<Option<[f64; 3]>> = vec![None; nodes.len()];
    for (frame, local) in joints.to_frames_f64().iter().zip(rig.local_rotations(joints)) {
        for (k, v) in frame[0].iter().enumerate() {
            if k > 0 {
                s.push(' ');
            }
            num(&mut s, v * scale, decimals);
        }
        for (i, node) in nodes.iter().enumerate() {
            let order = if node.parent.is_none() { ROOT_ORDER } else { JOINT_ORDER };
            let angles = euler(quat::to_matrix(local[i]), order, prev[i]);
            prev[i] = Some(angles);
            for a in angles {
                s.push(' ');
                num(&mut s, a.to_degrees(), 6);
            }
        }
        s.push('\n');
    }
    Ok(s)
}

fn write_node(s: &mut String, nodes: &[Node], i: usize, depth: usize, scale: f64, decimals: usize) {
    let node = &nodes[i];
    let ind = "\t".repeat(depth);
    let vec = |s: &mut String, v: Vec3| {
        for x in v {
            s.push(' ');
            num(s, x * scale, decimals);
        }
    };
    let _ = writeln!(s, "{ind}{} {}", if node.parent.is_none() { "ROOT" } else { "JOINT" }, node.name);
    let _ = write!(s, "{ind}{{\n{ind}\tOFFSET");
    vec(s, node.offset);
    let channels = match node.parent {
        None => format!("6 Xposition Yposition Zposition {}", rotation_channels(ROOT_ORDER)),
        Some(_) => format!("3 {}", rotation_channels(JOINT_ORDER)),
    };
    let _ = writeln!(s, "\n{ind}\tCHANNELS {channels}");
    for c in (0..nodes.len()).filter(|&c| nodes[c].parent == Some(i)) {
        write_node(s, nodes, c, depth + 1, scale, decimals);
    }
    if let Some(end) = node.end_site {
        let _ = write!(s, "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET");
        vec(s, end);
        let _ = writeln!(s, "\n{ind}\t}}");
    }
    let _ = writeln!(s, "{ind}}}");
}

/// Write a t2m motion as a BVH file, atomically (see [`to_bvh_string`] for the errors; a failed
/// write names the file).
pub fn write_bvh(path: &Path, joints: &Joints, options: &BvhOptions) -> Result<()> {
    let text = to_bvh_string(joints, options)?;
    m2dm_core::npy::write_atomic(path, text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mat_close(a: [[f64; 3]; 3], b: [[f64; 3]; 3], tol: f64) -> bool {
        a.iter().flatten().zip(b.iter().flatten()).all(|(x, y)| (x - y).abs() <= tol)
    }

    fn compose(order: [usize; 3], e: [f64; 3]) -> [[f64; 3]; 3] {
        matmul(matmul(axis_matrix(order[0], e[0]), axis_matrix(order[1], e[1])), axis_matrix(order[2], e[2]))
    }

    #[test]
    fn names_are_readable() {
        assert_eq!(bvh_joint_name("pelvis"), "Pelvis");
        assert_eq!(bvh_joint_name("left_hip"), "L_Hip");
        assert_eq!(bvh_joint_name("right_wrist"), "R_Wrist");
        assert_eq!(bvh_joint_name("spine3"), "Spine3");
        assert_eq!(rotation_channels(JOINT_ORDER), "Zrotation Yrotation Xrotation");
    }

    #[test]
    fn axis_matrices_agree_with_quaternions() {
        for axis in 0..3 {
            let mut a = [0.0; 3];
            a[axis] = 1.0;
            assert!(mat_close(axis_matrix(axis, 0.7), quat::to_matrix(quat::from_axis_angle(a, 0.7)), 1e-12));
        }
    }

    #[test]
    fn euler_round_trips_in_every_order_including_gimbal_lock() {
        let orders = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
        for order in orders {
            for q in [[0.3, -0.5, 0.7, 0.2], [0.9, 0.1, -0.2, 0.35], [-0.2, 0.6, 0.1, -0.7]] {
                let m = quat::to_matrix(quat::qnormalize(q));
                let e = euler(m, order, None);
                assert!(mat_close(compose(order, e), m, 1e-12), "{order:?}");
                assert!(e[1].abs() <= std::f64::consts::FRAC_PI_2 + 1e-12);
            }
            for beta in [90.0f64, -90.0] {
                let m = compose(order, [0.4, beta.to_radians(), -0.3]);
                let e = euler(m, order, Some([0.0, 1.5, -0.3]));
                assert!(mat_close(compose(order, e), m, 1e-9), "{order:?} {e:?}");
                assert!((e[2] + 0.3).abs() < 1e-12, "the free angle keeps its value: {e:?}");
            }
        }
    }

    #[test]
    fn euler_stays_continuous_through_two_full_turns() {
        let mut prev = None;
        for k in 0..=72 {
            let yaw = (k as f64 * 10.0).to_radians();
            let q =
                quat::qmul(quat::from_axis_angle([0.0, 1.0, 0.0], yaw), quat::from_axis_angle([1.0, 0.0, 0.0], 0.2));
            let e = euler(quat::to_matrix(q), ROOT_ORDER, prev);
            if let Some(p) = prev {
                let jump = (0..3).map(|i| (e[i] - p[i]).abs()).fold(0.0, f64::max);
                assert!(jump < 0.2, "step {k}: {p:?} -> {e:?}");
            }
            prev = Some(e);
        }
        let last = prev.unwrap();
        assert!((last[2] - std::f64::consts::TAU * 2.0).abs() < 1e-9, "two turns unwrap to 720°: {last:?}");
    }
}
