//! Retargeting a t2m motion onto a user's skeleton: the hierarchy, offsets and rest pose of a BVH file receive
//! the motion, through the joint map that `from-bvh` reads (built-in maps, or a map file).
//!
//! # How
//!
//! Every BVH joint that the map names for a t2m joint with mapped t2m children is turned so that the rest
//! vectors from it to those children's joints point along the motion's bones: one child by the shortest arc,
//! measured in the frame of its parent (as the BVH export does, so that bones do not swing their twist around
//! when the body turns); several (the pelvis to the hips and the spine, the chest to the neck and collars) by
//! the shortest arc for the longest, then the twist about it that best brings the second-longest into line.
//! A child reached through a joint of its own (a joint between the two that no other child hangs below, as the
//! zero-offset branch joints of m2dm's BVH export, or CMU's `LHipJoint`) is turned by that joint instead, so
//! skeletons with such joints follow every bone. Other joints between two mapped ones, and every joint the map
//! leaves out (fingers, a head-top end), keep their rest rotation, so a chain between mapped joints turns as
//! one.
//!
//! The root moves with the motion's pelvis, scaled by the ratio of the two skeletons' leg lengths (hip to knee
//! to ankle), so that the feet stay at the floor's height in proportion. Legs of other proportions (a longer
//! shin, wider hips) would still make a planted foot slide, so over the frames where the motion has a foot down
//! (HumanML3D's contacts, [`foot_contacts`]) the root also shifts on the floor until the target's ankle moves as
//! the source's does, scaled, and where both feet are down and one shift cannot serve both, each leg is bent at
//! its hip and knee (two-bone IK) to put its ankle there: retargeting adds no foot sliding ([`foot_sliding`]
//! measures it), at the price of leg directions that differ from the source's on those frames. Positions are
//! written in the target file's units and axes (the map's, or guessed as `from-bvh` does).
//!
//! Bones keep the target's lengths; directions are the motion's. A target whose proportions differ from t2m's
//! (longer arms, a shorter spine) therefore puts hands and feet elsewhere than the source's, as any direction
//! retarget does.

use m2dm_core::quat::{self, Quat, Vec3};
use m2dm_core::{Joints, Skeleton};

use m2dm_core::features::{FOOT_CONTACT_THRESHOLD, foot_contacts as contacts};

use crate::export::bvh::euler;
use crate::export::{check_fps, rig, t2m_skeleton_of};
use crate::import::bvh::{Bvh, Channel};
use crate::import::map::{Conversion, JointMap};
use crate::{Error, Result};

/// Bends the leg `[hip, knee, ankle]` (target joints) of the pose `local` (with `translations`) so that the ankle
/// reaches `goal` (file axes), keeping the knee in the leg's current plane: the hip turns the thigh to the knee's
/// new place, the knee the shin to the goal. A goal out of reach is reached as far as the leg goes.
fn two_bone_ik(target: &Bvh, local: &mut [Quat], translations: &[Vec3], [hip, knee, ankle]: [usize; 3], goal: Vec3) {
    let pose = target.forward(local, translations);
    let (h, k, a) = (pose.positions[hip], pose.positions[knee], pose.positions[ankle]);
    let (l1, l2) = (quat::norm(quat::sub(k, h)), quat::norm(quat::sub(a, k)));
    let to_goal = quat::sub(goal, h);
    let reach = quat::norm(to_goal);
    if l1 < 1e-9 || l2 < 1e-9 || reach < 1e-9 {
        return;
    }
    let d = quat::normalize(to_goal);
    let reach = reach.clamp((l1 - l2).abs() + 1e-6, l1 + l2 - 1e-6);
    // The knee's new place: on the circle of the two lengths, on the side the knee bends to now.
    let along = (l1 * l1 - l2 * l2 + reach * reach) / (2.0 * reach);
    let up = (l1 * l1 - along * along).max(0.0).sqrt();
    let bend = quat::sub(quat::sub(k, h), quat::scale(d, quat::dot(quat::sub(k, h), d)));
    let bend = if quat::norm(bend) > 1e-9 { quat::normalize(bend) } else { return };
    let knee_at = quat::add(h, quat::add(quat::scale(d, along), quat::scale(bend, up)));
    let goal_at = quat::add(h, quat::scale(d, reach));
    // A world rotation `q` applied at joint `j`: its local becomes inv(parent global)·q·global.
    let turn = |local: &mut [Quat], j: usize, q: Quat| {
        let pose = target.forward(local, translations);
        let parent = target.joints[j].parent.map_or(quat::IDENTITY, |p| pose.rotations[p]);
        local[j] = quat::qnormalize(quat::qmul(quat::qinv(parent), quat::qmul(q, pose.rotations[j])));
    };
    turn(local, hip, between(quat::sub(k, h), quat::sub(knee_at, h)));
    let pose = target.forward(local, translations);
    let (k, a) = (pose.positions[knee], pose.positions[ankle]);
    turn(local, knee, between(quat::sub(a, k), quat::sub(goal_at, k)));
}

/// A retargeted motion: the target's hierarchy with new frames, and how it was scaled.
#[derive(Clone, Debug)]
pub struct Retargeted {
    /// The target file's hierarchy and the retargeted frames (file units, axes and channel orders).
    pub bvh: Bvh,
    /// The target's leg length over the t2m target skeleton's.
    pub scale: f64,
    /// The map used.
    pub map: String,
    /// The target file's units and axes, to metres with Y up.
    pub conversion: Conversion,
}

/// The shortest rotation taking `u` to `d` (both non-zero, any length), also when they are opposite: the
/// export rig's arc on the unit vectors.
fn between(u: Vec3, d: Vec3) -> Quat {
    rig::between(quat::normalize(u), quat::normalize(d))
}

/// The twist about unit `axis` that turns the part of `from` perpendicular to it onto that of `to`.
fn twist(axis: Vec3, from: Vec3, to: Vec3) -> Quat {
    let flat = |v: Vec3| quat::sub(v, quat::scale(axis, quat::dot(axis, v)));
    let (f, t) = (flat(from), flat(to));
    if quat::norm(f) < 1e-9 || quat::norm(t) < 1e-9 {
        return quat::IDENTITY;
    }
    let angle = quat::dot(axis, quat::cross(f, t)).atan2(quat::dot(f, t));
    quat::from_axis_angle(axis, angle)
}

/// The length of the leg from hip to knee to ankle.
fn leg(at: impl Fn(usize) -> Vec3) -> f64 {
    let skel = Skeleton::t2m();
    let [hip, knee, ankle] = [skel.chains[0][1], skel.chains[0][2], skel.chains[0][3]];
    quat::norm(quat::sub(at(knee), at(hip))) + quat::norm(quat::sub(at(ankle), at(knee)))
}

/// What turns one target joint: its mapped children's joints (target indices) and the t2m bones they follow.
struct Driver {
    joint: usize,
    /// `(target joint of the child, t2m parent, t2m child)`, longest rest vector first.
    children: Vec<(usize, usize, usize)>,
}

/// Retarget the t2m motion `joints` (metres, Y up) onto `target`'s skeleton with `map`, at `fps` frames per
/// second.
///
/// # Errors
/// [`Error::Skeleton`] unless `joints` has the 22 t2m joints; the map's errors ([`JointMap::resolve`]);
/// [`m2dm_core::Error::Invalid`] for a target whose root has no position channels or a frame rate that is not
/// positive.
pub fn retarget(joints: &Joints, target: &Bvh, map: &JointMap, fps: f64) -> Result<Retargeted> {
    let skel = t2m_skeleton_of(joints, "retargeting")?;
    check_fps(fps)?;
    let root = &target.joints[0];
    if !root.channels.iter().any(|c| matches!(c, Channel::Position(_))) {
        return Err(Error::invalid(
            target.path.display().to_string(),
            format!("its root `{}` has no position channels, so it cannot move", root.name),
        ));
    }
    let sources = map.resolve(target)?;
    let conversion = Conversion::new(map, target, &sources);
    let rest = target.rest_pose().positions;
    let n = target.joints.len();
    let is_ancestor = |a: usize, mut d: usize| {
        while let Some(p) = target.joints[d].parent {
            if p == a {
                return true;
            }
            d = p;
        }
        false
    };

    // Which target joints turn, and towards what. A mapped child reached through a joint of its own (a joint
    // strictly between the two that no other mapped child hangs below, as the zero-offset branch joints of
    // m2dm's export or CMU's LHipJoint) is turned by that joint, exactly; the others by the mapped parent.
    let mut drivers: Vec<Driver> = Vec::new();
    let mut branch_of: Vec<Option<(usize, usize, usize)>> = vec![None; n];
    for a in 0..skel.len() {
        let Some(ja) = sources[a] else { continue };
        let children: Vec<(usize, usize, usize)> = (0..skel.len())
            .filter(|&b| skel.parents[b] == Some(a))
            .filter_map(|b| sources[b].filter(|&jb| jb != ja && is_ancestor(ja, jb)).map(|jb| (jb, a, b)))
            .filter(|&(jb, _, _)| quat::norm(quat::sub(rest[jb], rest[ja])) > 1e-9)
            .collect();
        let mut own = Vec::new();
        for &(jb, a, b) in &children {
            // The highest joint below `ja` on the way to `jb` that is an ancestor of no other child.
            let mut path = Vec::new();
            let mut k = jb;
            while let Some(p) = target.joints[k].parent {
                if p == ja {
                    break;
                }
                path.push(p);
                k = p;
            }
            let exclusive =
                path.iter().rev().copied().find(|&h| {
                    children.iter().all(|&(other, _, _)| other == jb || !(is_ancestor(h, other) || h == other))
                });
            match exclusive.filter(|&h| quat::norm(quat::sub(rest[jb], rest[h])) > 1e-9) {
                Some(h) => branch_of[h] = Some((jb, a, b)),
                None => own.push((jb, a, b)),
            }
        }
        // The parent aligns the children it turns itself, longest first; with none, the longest of the others
        // (their own joints then correct them).
        let mut turned = if own.is_empty() { children.clone() } else { own };
        let length = |c: &(usize, usize, usize)| quat::norm(quat::sub(rest[c.0], rest[ja]));
        turned.sort_by(|x, y| length(y).total_cmp(&length(x)));
        if !turned.is_empty() {
            drivers.push(Driver { joint: ja, children: turned });
        }
    }
    let driver_of: Vec<Option<usize>> = (0..n).map(|j| drivers.iter().position(|d| d.joint == j)).collect();

    // Scale: the target's leg over t2m's.
    let offsets = skel.target_offsets().ok_or_else(|| Error::invalid("t2m skeleton", "has no target offsets"))?;
    let mut t2m_rest = vec![[0.0; 3]; skel.len()];
    for j in 1..skel.len() {
        t2m_rest[j] = quat::add(t2m_rest[skel.parents[j].unwrap_or(0)], offsets[j]);
    }
    let target_leg = leg(|j| sources[j].map_or([0.0; 3], |i| conversion.position(rest[i])));
    let scale = target_leg / leg(|j| t2m_rest[j]);
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::invalid(target.path.display().to_string(), "its mapped legs have no length"));
    }
    let pelvis = sources[0].unwrap_or(0);
    let to_file = |p: Vec3| quat::scale(conversion.unrotate(p), 1.0 / conversion.scale);

    // First pass: each frame's local rotations and root position, and where the target's ankles land.
    let frames = joints.to_frames_f64();
    let ankles = [skel.left_foot[0], skel.right_foot[0]];
    let mut poses: Vec<(Vec<Quat>, Vec3)> = Vec::with_capacity(frames.len());
    let mut target_ankles: Vec<[Option<Vec3>; 2]> = Vec::with_capacity(frames.len());
    for frame in &frames {
        // Global rotations, parents first (file order).
        let mut global = vec![quat::IDENTITY; n];
        let mut local = vec![quat::IDENTITY; n];
        for j in 0..n {
            let parent = target.joints[j].parent.map_or(quat::IDENTITY, |p| global[p]);
            if let Some(d) = driver_of[j] {
                let d = &drivers[d];
                let want = |&(_, a, b): &(usize, usize, usize)| {
                    quat::qrot(quat::qinv(parent), conversion.unrotate(quat::sub(frame[b], frame[a])))
                };
                let rest_of = |&(jb, _, _): &(usize, usize, usize)| quat::sub(rest[jb], rest[j]);
                let first = &d.children[0];
                let mut q = between(rest_of(first), want(first));
                if let Some(second) = d.children.get(1) {
                    let axis = quat::normalize(want(first));
                    q = quat::qmul(twist(axis, quat::qrot(q, rest_of(second)), want(second)), q);
                }
                local[j] = quat::qnormalize(q);
            } else if let Some((jb, a, b)) = branch_of[j] {
                let want = quat::qrot(quat::qinv(parent), conversion.unrotate(quat::sub(frame[b], frame[a])));
                local[j] = quat::qnormalize(between(quat::sub(rest[jb], rest[j]), want));
            }
            global[j] = quat::qmul(parent, local[j]);
        }
        // The root: where the pelvis must be, less the rest offsets from the root to it (unturned in between).
        let pelvis_at = to_file(quat::scale(frame[0], scale));
        let root_at = quat::sub(pelvis_at, quat::sub(rest[pelvis], rest[0]));
        let mut translations: Vec<Vec3> = target.joints.iter().map(|j| j.offset).collect();
        translations[0] = root_at;
        let posed = target.forward(&local, &translations).positions;
        target_ankles.push(ankles.map(|a| sources[a].map(|i| conversion.position(posed[i]))));
        poses.push((local, root_at));
    }

    // Feet the motion plants move as the motion's do, at the target's scale: over the frames a foot is down
    // (HumanML3D's contacts), the root shifts on the floor so that the target's ankle moves as `scale` times the
    // source's ankle. With both feet down, the stiller one (in the source) counts the more (weights 1 / (its
    // displacement + 5 mm)), so that the planted foot of a step's start or end stays put. The shift carries over
    // between contacts.
    let contacts = foot_contacts(joints);
    let mut shift = [0.0f64; 3];
    let mut shifts = vec![[0.0f64; 3]; frames.len()];
    for t in 1..frames.len() {
        let (mut sum, mut weights) = ([0.0f64; 3], 0.0f64);
        for (f, &a) in ankles.iter().enumerate() {
            let (Some(now), Some(before)) = (target_ankles[t][f], target_ankles[t - 1][f]) else { continue };
            if !(contacts[t][f] && contacts[t - 1][f]) {
                continue;
            }
            let moved = quat::sub(frames[t][a], frames[t - 1][a]);
            let weight = 1.0 / (moved[0].hypot(moved[2]) + 0.005);
            let want = quat::scale(moved, scale);
            sum = quat::add(sum, quat::scale(quat::sub(want, quat::sub(now, before)), weight));
            weights += weight;
        }
        if weights > 0.0 {
            shift = quat::add(shift, quat::scale([sum[0], 0.0, sum[2]], 1.0 / weights));
        }
        shifts[t] = shift;
    }

    // Last, a leg whose foot stays down is bent (two-bone IK at its mapped hip and knee) so that its ankle lands
    // exactly where the last frame's ankle was, moved as the source's ankle moved, scaled: the one thing a
    // shift of the root cannot do with both feet down on legs of other proportions.
    let legs: Vec<(usize, [usize; 3])> = [(0, [1, 4, 7]), (1, [2, 5, 8])]
        .into_iter()
        .filter_map(|(f, [h, k, a])| Some((f, [sources[h]?, sources[k]?, sources[a]?])))
        .collect();
    let mut placed: Vec<[Option<Vec3>; 2]> = Vec::with_capacity(frames.len());
    let mut values = Vec::with_capacity(joints.frames() * target.channels);
    let mut prev: Vec<Option<[f64; 3]>> = vec![None; n];
    for (t, ((local, root_at), shift)) in poses.iter().zip(&shifts).enumerate() {
        let root_at = quat::add(*root_at, to_file(*shift));
        let mut local = local.clone();
        let mut translations: Vec<Vec3> = target.joints.iter().map(|j| j.offset).collect();
        translations[0] = root_at;
        for &(f, [hip, knee, ankle]) in &legs {
            let Some(before) = placed.last().and_then(|p: &[Option<Vec3>; 2]| p[f]) else { continue };
            if t == 0 || !(contacts[t][f] && contacts[t - 1][f]) {
                continue;
            }
            let a = ankles[f];
            let goal = to_file(quat::add(before, quat::scale(quat::sub(frames[t][a], frames[t - 1][a]), scale)));
            two_bone_ik(target, &mut local, &translations, [hip, knee, ankle], goal);
        }
        let posed = target.forward(&local, &translations).positions;
        let mut here = [None, None];
        for &(f, [_, _, ankle]) in &legs {
            here[f] = Some(quat::scale(conversion.rotate(posed[ankle]), conversion.scale));
        }
        placed.push(here);
        for (j, joint) in target.joints.iter().enumerate() {
            let order: Vec<usize> = joint
                .channels
                .iter()
                .filter_map(|c| if let Channel::Rotation(a) = c { Some(*a) } else { None })
                .collect();
            let angles = if order.len() == 3 {
                let e = euler(quat::to_matrix(local[j]), [order[0], order[1], order[2]], prev[j]);
                prev[j] = Some(e);
                e
            } else {
                [0.0; 3]
            };
            let mut rotation = angles.into_iter();
            for c in &joint.channels {
                values.push(match *c {
                    Channel::Position(a) if j == 0 => root_at[a],
                    Channel::Position(a) => joint.offset[a],
                    Channel::Rotation(_) => rotation.next().map_or(0.0, f64::to_degrees),
                });
            }
        }
    }
    let bvh = Bvh {
        path: target.path.clone(),
        joints: target.joints.clone(),
        frame_time: 1.0 / fps,
        channels: target.channels,
        values,
    };
    Ok(Retargeted { bvh, scale, map: map.name.clone(), conversion })
}

/// The `.glb` of a retargeted motion: the target's skeleton (its joints as nodes, end sites as leaf nodes named
/// `PARENT_end`) in metres with Y up, its skin, the motion as one animation, and the stick figure, as
/// [`export::gltf`](crate::export::gltf) writes the t2m skeleton. Only the root's position channels move it.
///
/// # Errors
/// [`m2dm_core::Error::Invalid`] for a motion without frames.
pub fn to_glb(r: &Retargeted) -> Result<Vec<u8>> {
    use crate::export::gltf::{Animated, Joint, encode};
    let (bvh, c) = (&r.bvh, &r.conversion);
    let metric = |v: Vec3| quat::scale(c.rotate(v), c.scale);
    // A rotation in the file's axes, in metric axes: the same angle about the rotated axis.
    let turn = |q: Quat| {
        let v = c.rotate([q[1], q[2], q[3]]);
        [q[0], v[0], v[1], v[2]]
    };
    let nodes: Vec<Joint> = bvh
        .joints
        .iter()
        .map(|j| Joint {
            name: if j.end_site { j.name.replace(".end", "_end") } else { j.name.clone() },
            parent: j.parent,
            offset: metric(j.offset),
            rig: None,
        })
        .collect();
    let mut rotations = Vec::with_capacity(bvh.frames());
    let mut root = Vec::with_capacity(bvh.frames());
    for t in 0..bvh.frames() {
        let (local, translations) = bvh.local(t);
        rotations.push(bvh.joints.iter().zip(local).map(|(j, q)| (!j.end_site).then(|| turn(q))).collect());
        root.push(metric(translations[0]));
    }
    let fps = 1.0 / bvh.frame_time;
    encode(&Animated { nodes, rotations, root, skin: "retargeted".into() }, fps)
}

/// The BVH text of a hierarchy with its frames (a [`Bvh`] as parsed or retargeted): joints, offsets, channels
/// and end sites as they are, 6 decimals.
pub fn bvh_text(bvh: &Bvh) -> String {
    use std::fmt::Write as _;
    fn node(s: &mut String, bvh: &Bvh, j: usize, depth: usize) {
        let joint = &bvh.joints[j];
        let ind = "\t".repeat(depth);
        let [x, y, z] = joint.offset;
        if joint.end_site {
            let _ = writeln!(s, "{ind}End Site\n{ind}{{\n{ind}\tOFFSET {x:.6} {y:.6} {z:.6}\n{ind}}}");
            return;
        }
        let keyword = if joint.parent.is_none() { "ROOT" } else { "JOINT" };
        let channels: Vec<String> = joint.channels.iter().map(|c| c.name()).collect();
        let _ = writeln!(s, "{ind}{keyword} {}\n{ind}{{\n{ind}\tOFFSET {x:.6} {y:.6} {z:.6}", joint.name);
        let _ = writeln!(s, "{ind}\tCHANNELS {} {}", channels.len(), channels.join(" "));
        for c in (0..bvh.joints.len()).filter(|&c| bvh.joints[c].parent == Some(j)) {
            node(s, bvh, c, depth + 1);
        }
        let _ = writeln!(s, "{ind}}}");
    }
    let mut s = String::from("HIERARCHY\n");
    node(&mut s, bvh, 0, 0);
    let _ = write!(s, "MOTION\nFrames: {}\nFrame Time: {:.7}\n", bvh.frames(), bvh.frame_time);
    for t in 0..bvh.frames() {
        let line: Vec<String> = bvh.frame(t).iter().map(|v| format!("{v:.6}")).collect();
        s.push_str(&line.join(" "));
        s.push('\n');
    }
    s
}

/// Foot sliding: the mean horizontal speed (m/s) of `feet` (per frame, per foot, metres, Y up) over the frames
/// `contact` marks for each foot, at `fps`.
pub fn foot_sliding(feet: &[Vec<Vec3>], contact: &[Vec<bool>], fps: f64) -> f64 {
    let (mut sum, mut count) = (0.0, 0usize);
    for t in 1..feet.len() {
        for f in 0..feet[t].len() {
            if contact[t][f] && contact[t - 1][f] {
                let d = quat::sub(feet[t][f], feet[t - 1][f]);
                sum += d[0].hypot(d[2]) * fps;
                count += 1;
            }
        }
    }
    if count == 0 { 0.0 } else { sum / count as f64 }
}

/// HumanML3D's foot contacts of a t2m motion: a foot (ankle and toe) is down in frame `t` when each of its two
/// joints moved less than √0.002 m since frame `t − 1` (`process_file`'s rule,
/// [`m2dm_core::features::foot_contacts`]); never in frame 0. Per frame: `[left, right]`.
pub fn foot_contacts(joints: &Joints) -> Vec<Vec<bool>> {
    let skel = Skeleton::t2m();
    let frames = joints.to_frames_f64();
    let per_foot = [skel.left_foot, skel.right_foot].map(|feet| contacts(&frames, feet, FOOT_CONTACT_THRESHOLD));
    (0..frames.len()).map(|t| per_foot.iter().map(|c| t > 0 && c[t - 1] == [true, true]).collect()).collect()
}
