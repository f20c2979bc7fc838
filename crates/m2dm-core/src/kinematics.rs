//! Kinematics on plain arrays: recovering joint positions from features (`recover_from_ric`), and
//! HumanML3D's inverse and forward kinematics.
//!
//! These follow HumanML3D's `motion_representation.ipynb` and `common/skeleton.py` closely,
//! quirks included, because the released features were computed with them:
//! - inverse kinematics forces the root rotation of frame 0 to the identity;
//! - chains that start at a non-root joint (the arms, from spine3) start from the root rotation,
//!   not from their parent's global rotation, in both IK and FK;
//! - IK's facing direction unpacks the face joints as `l_hip, r_hip, sdr_r, sdr_l` from a list
//!   ordered `[r_hip, l_hip, sdr_r, sdr_l]`, so its hip vector points the other way from
//!   `process_file`'s. Reproducing the published features needs the same.
//!
//! Everything is computed in `f64`.

use crate::array::{Features, Joints};
use crate::error::{Error, Result};
use crate::layout::MotionLayout;
use crate::quat::{self, Quat, Vec3};
use crate::skeleton::Skeleton;

/// Root rotations (about Y) and root positions recovered from features (`recover_root_rot_pos`).
///
/// Returns one quaternion and one position per feature frame.
pub fn recover_root(features: &Features, layout: &MotionLayout) -> (Vec<Quat>, Vec<Vec3>) {
    let t_len = features.frames();
    let (rv, lv, h) = (layout.root_rot_vel().start, layout.root_lin_vel().start, layout.root_height().start);
    let mut rots = Vec::with_capacity(t_len);
    let mut pos = Vec::with_capacity(t_len);
    let mut angle = 0.0f64;
    let mut acc = [0.0f64; 3];
    for t in 0..t_len {
        if t > 0 {
            angle += features.row(t - 1)[rv] as f64;
        }
        let q = [angle.cos(), 0.0, angle.sin(), 0.0];
        if t > 0 {
            let prev = features.row(t - 1);
            let step = quat::qrot(quat::qinv(q), [prev[lv] as f64, 0.0, prev[lv + 1] as f64]);
            acc = quat::add(acc, step);
        }
        rots.push(q);
        pos.push([acc[0], features.row(t)[h] as f64, acc[2]]);
    }
    (rots, pos)
}

/// Joint positions `(T, J, 3)` from features `(T, D)`: HumanML3D's `recover_from_ric`.
///
/// Works for both layouts; the joint count and slices come from `layout`.
pub fn recover_from_ric(features: &Features, layout: &MotionLayout) -> Result<Joints> {
    if features.dim != layout.dim() {
        return Err(Error::Shape {
            what: format!("{} features", layout.kind),
            expected: format!("(T, {})", layout.dim()),
            found: vec![features.frames(), features.dim],
        });
    }
    let (rots, root) = recover_root(features, layout);
    let ric = layout.ric();
    let mut positions = Vec::with_capacity(features.frames() * layout.joints);
    for (t, (q, r)) in rots.iter().zip(&root).enumerate() {
        let inv = quat::qinv(*q);
        let row = &features.row(t)[ric.clone()];
        positions.push([r[0] as f32, r[1] as f32, r[2] as f32]);
        for c in row.chunks_exact(3) {
            let p = quat::qrot(inv, [c[0] as f64, c[1] as f64, c[2] as f64]);
            positions.push([(p[0] + r[0]) as f32, p[1] as f32, (p[2] + r[2]) as f32]);
        }
    }
    if let Some(i) = positions.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        let (t, j) = (i / layout.joints, i % layout.joints);
        return Err(Error::invalid(
            "features",
            format!(
                "joint {j} of frame {t} comes out at {:?}: the features are too large to be a motion (values of the \
                 root velocity or ric positions near f32's limit)",
                positions[i]
            ),
        ));
    }
    Joints::new(layout.joints, positions)
}

/// SciPy's `gaussian_filter1d(x, sigma, axis=0, mode="nearest")` (truncate 4.0) on 3-vectors.
pub fn gaussian_filter_nearest(xs: &[Vec3], sigma: f64) -> Vec<Vec3> {
    let radius = (4.0 * sigma + 0.5) as i64;
    let mut weights: Vec<f64> = (-radius..=radius).map(|x| (-0.5 / (sigma * sigma) * (x * x) as f64).exp()).collect();
    let sum: f64 = weights.iter().sum();
    weights.iter_mut().for_each(|w| *w /= sum);
    let n = xs.len() as i64;
    (0..n)
        .map(|i| {
            let mut acc = [0.0; 3];
            for (k, w) in (-radius..=radius).zip(&weights) {
                let j = (i + k).clamp(0, n - 1) as usize;
                acc = quat::add(acc, quat::scale(xs[j], *w));
            }
            acc
        })
        .collect()
}

/// The facing direction of each frame, on the XZ plane, as HumanML3D's IK computes it.
fn ik_forward(skel: &Skeleton, frames: &[Vec<Vec3>], smooth: bool) -> Vec<Vec3> {
    // HumanML3D's IK unpacks `[r_hip, l_hip, sdr_r, sdr_l]` as `l_hip, r_hip, sdr_r, sdr_l`.
    let [l_hip, r_hip, sdr_r, sdr_l] = skel.face_joints;
    let forward: Vec<Vec3> = frames
        .iter()
        .map(|f| {
            let across = quat::normalize(quat::add(quat::sub(f[r_hip], f[l_hip]), quat::sub(f[sdr_r], f[sdr_l])));
            quat::cross([0.0, 1.0, 0.0], across)
        })
        .collect();
    let forward = if smooth { gaussian_filter_nearest(&forward, 20.0) } else { forward };
    forward.into_iter().map(quat::normalize).collect()
}

/// Local joint rotations `(T, J)` from positions: HumanML3D's `inverse_kinematics_np`.
///
/// With `smooth_forward`, the facing direction is smoothed over time with a Gaussian of σ = 20
/// frames before the root rotation is taken from it.
pub fn inverse_kinematics(skel: &Skeleton, frames: &[Vec<Vec3>], smooth_forward: bool) -> Vec<Vec<Quat>> {
    let forward = ik_forward(skel, frames, smooth_forward);
    frames
        .iter()
        .zip(&forward)
        .enumerate()
        .map(|(t, (f, fwd))| {
            let root = if t == 0 { quat::IDENTITY } else { quat::qbetween(*fwd, [0.0, 0.0, 1.0]) };
            let mut q = vec![quat::IDENTITY; skel.len()];
            q[0] = root;
            for chain in skel.chains {
                let mut r = root;
                for pair in chain.windows(2) {
                    let u = skel.raw_offsets[pair[1]];
                    let v = quat::normalize(quat::sub(f[pair[1]], f[pair[0]]));
                    let local = quat::qmul(quat::qinv(r), quat::qbetween(u, v));
                    q[pair[1]] = local;
                    r = quat::qmul(r, local);
                }
            }
            q
        })
        .collect()
}

/// Joint positions from local rotations, root positions and bone offsets:
/// HumanML3D's `forward_kinematics_np` (root rotation applied).
pub fn forward_kinematics(skel: &Skeleton, rotations: &[Vec<Quat>], root: &[Vec3], offsets: &[Vec3]) -> Vec<Vec<Vec3>> {
    rotations
        .iter()
        .zip(root)
        .map(|(q, r)| {
            let mut p = vec![[0.0; 3]; skel.len()];
            p[0] = *r;
            for chain in skel.chains {
                let mut rot = q[0];
                for pair in chain.windows(2) {
                    rot = quat::qmul(rot, q[pair[1]]);
                    p[pair[1]] = quat::add(quat::qrot(rot, offsets[pair[1]]), p[pair[0]]);
                }
            }
            p
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_filter_keeps_constants_and_matches_scipy() {
        let xs = vec![[1.0, -2.0, 0.5]; 7];
        for y in gaussian_filter_nearest(&xs, 20.0) {
            assert!(quat::norm(quat::sub(y, [1.0, -2.0, 0.5])) < 1e-12);
        }
        // scipy.ndimage.gaussian_filter1d([0, 0, 1, 0, 0], 1, mode="nearest")
        let impulse: Vec<Vec3> = [0.0, 0.0, 1.0, 0.0, 0.0].iter().map(|&v| [v, 0.0, 0.0]).collect();
        let got: Vec<f64> = gaussian_filter_nearest(&impulse, 1.0).iter().map(|v| v[0]).collect();
        let want = [0.05399113, 0.24197145, 0.39894347, 0.24197145, 0.05399113];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-7, "{got:?}");
        }
    }

    #[test]
    fn fk_of_ik_reproduces_positions() {
        let skel = Skeleton::t2m();
        let offsets = skel.target_offsets().unwrap();
        // A bent pose: rest pose with rotations on a few joints, placed and turned.
        let mut q = vec![quat::IDENTITY; 22];
        q[0] = quat::from_axis_angle([0.0, 1.0, 0.0], 0.4);
        q[4] = quat::from_axis_angle([1.0, 0.0, 0.0], 0.9);
        q[16] = quat::from_axis_angle([0.0, 0.0, 1.0], -1.2);
        q[19] = quat::from_axis_angle([0.3, 1.0, 0.0], 0.5);
        let frames = forward_kinematics(&skel, &[q.clone(), q], &[[0.1, 0.9, -0.3], [0.2, 0.9, -0.3]], &offsets);
        let ik = inverse_kinematics(&skel, &frames, false);
        let root: Vec<Vec3> = frames.iter().map(|f| f[0]).collect();
        let back = forward_kinematics(&skel, &ik, &root, &offsets);
        for (a, b) in frames.iter().flatten().zip(back.iter().flatten()) {
            assert!(quat::norm(quat::sub(*a, *b)) < 1e-9, "{a:?} vs {b:?}");
        }
    }
}
