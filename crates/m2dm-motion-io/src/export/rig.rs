//! The t2m target skeleton as a joint hierarchy that animation formats can carry (BVH, glTF), and each frame's
//! local joint rotations: what [`bvh`](super::bvh) and [`gltf`](super::gltf) write.
//!
//! Offsets are the t2m target skeleton's ([`Skeleton::target_offsets`]). HumanML3D's rotation "of a joint" `q[c]`
//! turns the bone from the joint's parent to the joint, while a joint of a BVH or glTF hierarchy turns its
//! children's offsets, so the node at `p` carries the rotation of the bone `p → c`. At the two branching joints,
//! pelvis (children hips and spine1) and spine3 (neck and both collars), HumanML3D's bones turn independently,
//! which one rotation cannot express; as in the CMU motion-capture BVH files, each such bone gets its own node of
//! zero offset at the branch (`Pelvis_L_Hip`, `Pelvis_R_Hip`, `Pelvis_Spine1`, `Spine3_L_Collar`,
//! `Spine3_R_Collar`). The root `Pelvis` carries the position and the heading (the yaw that turns +Z to the
//! facing direction of hips and shoulders). The leaves (toes, head, wrists) are end sites of their parents.
//!
//! Each bone's rotation is the shortest arc from its rest direction to its direction in the frame, measured in
//! the frame of its parent node (see the [`bvh`](super::bvh) module docs for why not in world axes).

use m2dm_core::quat::{self, Quat, Vec3};
use m2dm_core::{Joints, Skeleton};

use super::names::RigNames;
use super::{Error, Result, t2m_skeleton_of};

/// The hierarchy of the t2m target skeleton and a motion's local rotations on it.
#[derive(Clone, Debug)]
pub(crate) struct Rig {
    /// The skeleton.
    pub(crate) skeleton: Skeleton,
    /// The nodes in depth-first order (the root first).
    pub(crate) nodes: Vec<Node>,
}

impl Rig {
    /// The rig of a t2m motion with joints called by `names`, for `exporter` ("BVH export") to name in errors.
    ///
    /// # Errors
    /// [`Error::Skeleton`] unless the joints have the 22 joints of the t2m skeleton (KIT-ML motions are refused:
    /// KIT has no target skeleton here); [`m2dm_core::Error::Invalid`] for an empty motion or a non-finite
    /// position.
    pub(crate) fn for_motion(joints: &Joints, exporter: &'static str, names: RigNames) -> Result<Rig> {
        let skeleton = t2m_skeleton_of(joints, exporter)?;
        let offsets =
            skeleton.target_offsets().ok_or_else(|| Error::invalid("t2m skeleton", "has no target offsets"))?;
        let nodes = plan(&skeleton, &offsets, names);
        Ok(Rig { skeleton, nodes })
    }

    /// Each frame's local rotations of every node, in node order (the heading kept from the last frame where
    /// the body's facing is defined).
    pub(crate) fn local_rotations(&self, joints: &Joints) -> Vec<Vec<Quat>> {
        let mut yaw = 0.0;
        joints
            .to_frames_f64()
            .iter()
            .map(|frame| {
                yaw = heading(&self.skeleton, frame).unwrap_or(yaw);
                local_rotations(&self.skeleton, &self.nodes, frame, yaw)
            })
            .collect()
    }
}

/// Where a BVH joint's global rotation comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Rot {
    /// The root's heading (yaw).
    Heading,
    /// The rotation of the bone ending at this t2m joint.
    Bone(usize),
}

/// One joint of the BVH hierarchy.
#[derive(Clone, Debug)]
pub(crate) struct Node {
    /// The joint's name (`Pelvis`, `L_Hip`, `Pelvis_L_Hip`, ...).
    pub(crate) name: String,
    /// The parent node, `None` for the root.
    pub(crate) parent: Option<usize>,
    /// Offset from the parent, metres.
    pub(crate) offset: Vec3,
    /// Where its rotation comes from.
    pub(crate) rot: Rot,
    /// Offset of the end site, metres, for a joint whose child is a leaf.
    pub(crate) end_site: Option<Vec3>,
    /// The t2m joint at the end site, if any.
    pub(crate) end_joint: Option<usize>,
}

/// The BVH hierarchy of a skeleton with target offsets, in file (depth-first) order.
pub(crate) fn plan(skel: &Skeleton, offsets: &[Vec3], names: RigNames) -> Vec<Node> {
    let children: Vec<Vec<usize>> =
        (0..skel.len()).map(|j| (0..skel.len()).filter(|&c| skel.parents[c] == Some(j)).collect()).collect();
    // The child that continues `j`'s own chain (spine3 → neck), as opposed to chains that start at `j`.
    let continues = |j: usize, c: usize| skel.chains.iter().any(|ch| ch.windows(2).skip(1).any(|w| w == [j, c]));
    let mut nodes = Vec::new();
    add_joint(skel, names, offsets, &children, &continues, 0, None, [0.0; 3], &mut nodes);
    nodes
}

#[allow(clippy::too_many_arguments)]
fn add_joint(
    skel: &Skeleton,
    names: RigNames,
    offsets: &[Vec3],
    children: &[Vec<usize>],
    continues: &dyn Fn(usize, usize) -> bool,
    j: usize,
    parent: Option<usize>,
    offset: Vec3,
    nodes: &mut Vec<Node>,
) {
    let kids = &children[j];
    let main = match (parent, kids.as_slice()) {
        (None, _) => None,
        (_, [only]) => Some(*only),
        _ => kids.iter().copied().find(|&c| continues(j, c)),
    };
    let rot = main.map_or(Rot::Heading, Rot::Bone);
    let me = nodes.len();
    nodes.push(Node { name: names.joint(skel, j), parent, offset, rot, end_site: None, end_joint: None });
    for &c in kids {
        let holder = if Some(c) == main {
            me
        } else {
            let name = names.helper(skel, j, c);
            nodes.push(Node {
                name,
                parent: Some(me),
                offset: [0.0; 3],
                rot: Rot::Bone(c),
                end_site: None,
                end_joint: None,
            });
            nodes.len() - 1
        };
        if children[c].is_empty() {
            nodes[holder].end_site = Some(offsets[c]);
            nodes[holder].end_joint = Some(c);
        } else {
            add_joint(skel, names, offsets, children, continues, c, Some(holder), offsets[c], nodes);
        }
    }
}

/// The shortest rotation taking unit `u` to unit `d`, also when they are opposite (where
/// HumanML3D's `qbetween` returns the identity).
pub(crate) fn between(u: Vec3, d: Vec3) -> Quat {
    let q = quat::qbetween(u, d);
    if quat::norm(quat::sub(quat::qrot(q, u), d)) < 1e-6 {
        return q;
    }
    let helper = if u[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    quat::from_axis_angle(quat::normalize(quat::cross(u, helper)), std::f64::consts::PI)
}

/// The heading angle (about Y, radians) that turns +Z to the facing direction of hips and
/// shoulders; `None` when the body lies so that the direction is undefined.
pub(crate) fn heading(skel: &Skeleton, frame: &[Vec3]) -> Option<f64> {
    let [r_hip, l_hip, r_sdr, l_sdr] = skel.face_joints;
    let across = quat::add(quat::sub(frame[l_hip], frame[r_hip]), quat::sub(frame[l_sdr], frame[r_sdr]));
    // forward = across × up, on the floor plane.
    let (fx, fz) = (-across[2], across[0]);
    (fx.hypot(fz) > 1e-9).then(|| fx.atan2(fz))
}

/// Local rotations of every BVH joint in one frame (file order).
pub(crate) fn local_rotations(skel: &Skeleton, nodes: &[Node], frame: &[Vec3], yaw: f64) -> Vec<Quat> {
    let mut global = vec![quat::IDENTITY; nodes.len()];
    let mut local = vec![quat::IDENTITY; nodes.len()];
    for (i, node) in nodes.iter().enumerate() {
        let parent = node.parent.map_or(quat::IDENTITY, |p| global[p]);
        local[i] = match node.rot {
            Rot::Heading => quat::from_axis_angle([0.0, 1.0, 0.0], yaw),
            Rot::Bone(c) => {
                let p = skel.parents[c].unwrap_or(0);
                let bone = quat::sub(frame[c], frame[p]);
                if quat::norm(bone) < 1e-12 {
                    quat::IDENTITY
                } else {
                    between(skel.raw_offsets[c], quat::normalize(quat::qrot(quat::qinv(parent), bone)))
                }
            }
        };
        global[i] = quat::qmul(parent, local[i]);
    }
    local
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hierarchy_has_helpers_only_at_the_branches() {
        let skel = Skeleton::t2m();
        let nodes = plan(&skel, &skel.target_offsets().unwrap(), RigNames::T2m);
        let names: Vec<&str> = nodes.iter().map(|n| n.name.as_str()).collect();
        let zero: Vec<&str> = nodes.iter().filter(|n| n.offset == [0.0; 3]).map(|n| n.name.as_str()).collect();
        assert_eq!(
            zero,
            ["Pelvis", "Pelvis_L_Hip", "Pelvis_R_Hip", "Pelvis_Spine1", "Spine3_L_Collar", "Spine3_R_Collar"]
        );
        assert_eq!(nodes.len(), 17 + 5);
        assert_eq!(nodes.iter().filter(|n| n.end_site.is_some()).count(), 5);
        for leaf in ["L_Foot", "R_Foot", "Head", "L_Wrist", "R_Wrist"] {
            assert!(!names.contains(&leaf), "{leaf} is an end site");
        }
        let spine3 = names.iter().position(|n| *n == "Spine3").unwrap();
        assert_eq!(nodes[spine3].rot, Rot::Bone(12), "spine3 turns the neck");
    }

    /// FK over the hierarchy reproduces a target-length pose exactly, also with bones opposite
    /// to their rest direction (an arm straight up) that HumanML3D's `qbetween` cannot turn.
    #[test]
    fn hierarchy_fk_reproduces_target_length_poses() {
        let skel = Skeleton::t2m();
        let offsets = skel.target_offsets().unwrap();
        let mut q = vec![quat::IDENTITY; 22];
        q[0] = quat::from_axis_angle([0.0, 1.0, 0.0], 2.5);
        q[1] = quat::from_axis_angle([0.0, 0.0, 1.0], -0.3);
        q[3] = quat::from_axis_angle([1.0, 0.0, 0.0], 0.25);
        q[4] = quat::from_axis_angle([1.0, 0.0, 0.0], 0.9);
        q[13] = quat::from_axis_angle([0.0, 1.0, 0.0], 0.2);
        q[17] = quat::from_axis_angle([0.0, 0.0, 1.0], std::f64::consts::PI);
        let frame = m2dm_core::kinematics::forward_kinematics(&skel, &[q], &[[0.3, 0.95, -1.0]], &offsets).remove(0);
        let nodes = plan(&skel, &offsets, RigNames::T2m);
        let local = local_rotations(&skel, &nodes, &frame, heading(&skel, &frame).unwrap());
        let mut global = vec![quat::IDENTITY; nodes.len()];
        let mut pos = vec![frame[0]; nodes.len()];
        let mut got = vec![frame[0]];
        for (i, n) in nodes.iter().enumerate() {
            if let Some(p) = n.parent {
                pos[i] = quat::add(pos[p], quat::qrot(global[p], n.offset));
                global[i] = quat::qmul(global[p], local[i]);
                if n.offset != [0.0; 3] {
                    got.push(pos[i]);
                }
            } else {
                global[i] = local[i];
            }
            if let Some(e) = n.end_site {
                got.push(quat::add(pos[i], quat::qrot(global[i], e)));
            }
        }
        assert_eq!(got.len(), 22);
        for p in &frame {
            let nearest = got.iter().map(|g| quat::norm(quat::sub(*g, *p))).fold(f64::INFINITY, f64::min);
            assert!(nearest < 1e-9, "{p:?} not reproduced ({nearest})");
        }
    }
}
