//! Motion export: BVH files for animation tools ([`bvh`]), glTF binaries for game engines and viewers ([`gltf`]),
//! and animated GIF previews ([`render`]).
//!
//! Both take joint positions ([`Joints`], `(T, J, 3)`, metres, Y up) as `m2dm motion joints`
//! writes them or as `recover_from_ric` returns them, so `m2dm motion bvh|render`, `m2dm generate`
//! and `m2dm demo` share one implementation.

use m2dm_core::{DatasetKind, Joints, Skeleton};

pub mod bvh;
pub mod gltf;
pub mod names;
pub mod render;
pub(crate) mod rig;

pub use crate::error::{Error, Result};

/// The skeleton of a joints array, from its joint count: 22 is t2m (HumanML3D), 21 is KIT-ML.
pub fn skeleton_of(joints: &Joints) -> Option<Skeleton> {
    [DatasetKind::HumanMl3d, DatasetKind::Kit]
        .into_iter()
        .find(|k| k.layout().joints == joints.joints)
        .map(Skeleton::for_kind)
}

/// The t2m skeleton of a motion that an `exporter` ("BVH export") writes on it, after checking the motion.
///
/// # Errors
/// [`Error::Skeleton`] unless the joints have the 22 joints of the t2m skeleton (KIT-ML motions are refused:
/// KIT has no target skeleton here); [`m2dm_core::Error::Invalid`] for an empty motion or a non-finite position.
pub(crate) fn t2m_skeleton_of(joints: &Joints, exporter: &'static str) -> Result<Skeleton> {
    let skeleton = Skeleton::t2m();
    if joints.joints != skeleton.len() {
        return Err(Error::Skeleton {
            exporter,
            expected: "the 22-joint HumanML3D (t2m) skeleton",
            found: joints.joints,
            hint: if joints.joints == Skeleton::kit().len() {
                " (a KIT-ML motion: export supports HumanML3D's t2m skeleton only, KIT has no target skeleton)"
            } else {
                ""
            },
        });
    }
    check_motion(joints)?;
    Ok(skeleton)
}

/// Checks that a frame rate is a positive, finite number.
pub(crate) fn check_fps(fps: f64) -> Result<()> {
    if fps.is_finite() && fps > 0.0 {
        Ok(())
    } else {
        Err(Error::invalid("fps", format!("must be a positive number of frames per second, got {fps}")))
    }
}

/// Checks that a motion has frames and only finite positions.
fn check_motion(joints: &Joints) -> Result<()> {
    if joints.joints == 0 || joints.frames() == 0 {
        return Err(Error::invalid("motion", "has no frames"));
    }
    if let Some(i) = joints.positions.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(Error::invalid(
            "motion",
            format!(
                "joint {} of frame {} is not finite: {:?}",
                i % joints.joints,
                i / joints.joints,
                joints.positions[i]
            ),
        ));
    }
    Ok(())
}
