//! The joint names of the rigs the exporters write ([`RigNames`]): t2m's own (`Pelvis`, `L_Hip`, ..., as the BVH
//! export has always named them) or Mixamo's (`mixamorig:Hips`, `mixamorig:LeftUpLeg`, ...), so that Unity's
//! humanoid avatar setup and Blender's Mixamo workflows map the skeleton without hand edits. The skeleton, its
//! rest pose (a T-pose, arms along ±X, facing +Z, as Mixamo's) and the motion are the same under both names.
//!
//! The zero-offset helper nodes at the two branches (see the [BVH export](super::bvh)) are named `PARENT_CHILD` from the
//! two joints' names without a prefix repeated (`Pelvis_L_Hip`, `mixamorig:Hips_LeftUpLeg`); Unity and Blender
//! accept such in-between nodes.

use m2dm_core::Skeleton;

use super::bvh::bvh_joint_name;

/// Mixamo's names of the 22 t2m joints, in t2m order (`pelvis`, `left_hip`, `right_hip`, `spine1`, ...).
pub const MIXAMO: [&str; 22] = [
    "mixamorig:Hips",
    "mixamorig:LeftUpLeg",
    "mixamorig:RightUpLeg",
    "mixamorig:Spine",
    "mixamorig:LeftLeg",
    "mixamorig:RightLeg",
    "mixamorig:Spine1",
    "mixamorig:LeftFoot",
    "mixamorig:RightFoot",
    "mixamorig:Spine2",
    "mixamorig:LeftToeBase",
    "mixamorig:RightToeBase",
    "mixamorig:Neck",
    "mixamorig:LeftShoulder",
    "mixamorig:RightShoulder",
    "mixamorig:Head",
    "mixamorig:LeftArm",
    "mixamorig:RightArm",
    "mixamorig:LeftForeArm",
    "mixamorig:RightForeArm",
    "mixamorig:LeftHand",
    "mixamorig:RightHand",
];

/// Which names the exported joints get.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RigNames {
    /// t2m's (`Pelvis`, `L_Hip`, `Spine1`, ...): [`bvh_joint_name`] of the skeleton's names.
    #[default]
    T2m,
    /// Mixamo's (`mixamorig:Hips`, `mixamorig:LeftUpLeg`, ...): [`MIXAMO`].
    Mixamo,
}

impl RigNames {
    /// The name of t2m joint `j` of `skel`.
    ///
    /// # Panics
    /// If `j` is not a joint of the 22-joint t2m skeleton under Mixamo names.
    pub fn joint(self, skel: &Skeleton, j: usize) -> String {
        match self {
            RigNames::T2m => bvh_joint_name(skel.names[j]),
            RigNames::Mixamo => MIXAMO[j].to_owned(),
        }
    }

    /// The name of the helper node at joint `parent` that carries the bone to `child`.
    pub fn helper(self, skel: &Skeleton, parent: usize, child: usize) -> String {
        let child = self.joint(skel, child);
        let child = child.strip_prefix("mixamorig:").unwrap_or(&child);
        format!("{}_{child}", self.joint(skel, parent))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_t2m_joint_has_its_own_name_in_both_rigs() {
        let skel = Skeleton::t2m();
        for names in [RigNames::T2m, RigNames::Mixamo] {
            let all: std::collections::HashSet<String> = (0..skel.len()).map(|j| names.joint(&skel, j)).collect();
            assert_eq!(all.len(), 22, "{names:?}");
        }
        let mixamo = |name: &str| RigNames::Mixamo.joint(&skel, skel.names.iter().position(|n| *n == name).unwrap());
        assert_eq!(mixamo("pelvis"), "mixamorig:Hips");
        assert_eq!(mixamo("left_hip"), "mixamorig:LeftUpLeg");
        assert_eq!(mixamo("right_knee"), "mixamorig:RightLeg");
        assert_eq!(mixamo("spine3"), "mixamorig:Spine2");
        assert_eq!(mixamo("left_collar"), "mixamorig:LeftShoulder");
        assert_eq!(mixamo("left_shoulder"), "mixamorig:LeftArm");
        assert_eq!(mixamo("right_wrist"), "mixamorig:RightHand");
        assert_eq!(mixamo("left_foot"), "mixamorig:LeftToeBase");
        assert_eq!(RigNames::Mixamo.helper(&skel, 0, 1), "mixamorig:Hips_LeftUpLeg");
        assert_eq!(RigNames::T2m.helper(&skel, 9, 13), "Spine3_L_Collar");
    }
}
