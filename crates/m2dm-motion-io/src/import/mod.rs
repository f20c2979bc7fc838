//! Motion import: BVH files of any skeleton to HumanML3D features (`m2dm motion from-bvh`), and a
//! dataset in the HumanML3D layout from a folder of BVH files (`m2dm data from-bvh`).
//!
//! # The pipeline
//!
//! 1. **Parse** the file ([`bvh`]): any channel order, position channels on any joint, end sites,
//!    `\r\n` line endings; malformed files are errors naming the file and line.
//! 2. **Map** its joints to the 22 t2m joints ([`map`]): a built-in map chosen by the joint
//!    names (m2dm's own BVH export, the CMU/Poser skeleton of cgspeed's conversions, Mocapbank's
//!    skeleton) or a map file (`--map MAP.toml`). Spine, neck and collar joints the source lacks
//!    are placed along their chain; toes without a joint or end site are put at a fixed offset
//!    from the ankle, turned with it.
//! 3. **Resample** to 20 fps: the frames at `k / 20` s up to the last source frame, each joint's
//!    local rotation slerped and its translation interpolated linearly between the two nearest
//!    source frames, then forward kinematics, so bone lengths stay exact.
//! 4. **Convert** to metres, Y up, the rest pose facing +Z ([`map::Conversion`]).
//! 5. **Features** by [`features_from_joints`] (HumanML3D's `process_file`: retarget to the t2m
//!    skeleton, put the lowest joint on the floor, move frame 0 to the origin facing +Z), `T − 1`
//!    rows of 263 values; the output joints are `recover_from_ric` of them, as HumanML3D's
//!    `new_joints/` are.

pub mod bvh;
pub mod dataset;
pub mod map;

use std::path::Path;

use m2dm_core::features::features_from_joints;
use m2dm_core::kinematics::recover_from_ric;
use m2dm_core::{Features, Joints, MotionLayout, Skeleton};

pub use crate::error::{Error, Result};
use bvh::{Bvh, resampled_frames};
use map::{JointMap, Mapper};

/// The frame rate of HumanML3D motions.
pub const FPS: f64 = 20.0;

/// An imported motion.
#[derive(Clone, Debug)]
pub struct Imported {
    /// The joint map used.
    pub map: String,
    /// Frames and frame rate of the source file.
    pub source_frames: usize,
    /// Frames per second of the source file.
    pub source_fps: f64,
    /// t2m joints that were filled in rather than mapped (names as in [`Skeleton::t2m`]).
    pub filled_in: Vec<&'static str>,
    /// The 22 t2m joints on the source skeleton, resampled to 20 fps, metres, Y up, the rest pose
    /// facing +Z: `(T, 22, 3)`.
    pub mapped: Joints,
    /// HumanML3D features, `(T − 1, 263)`.
    pub features: Features,
    /// `recover_from_ric` of the features: `(T − 1, 22, 3)` on the t2m skeleton, grounded, frame 0
    /// at the origin facing +Z (what HumanML3D's `new_joints/` hold).
    pub joints: Joints,
}

/// Import a parsed BVH file with `map`, or the built-in map its joint names select.
///
/// # Errors
/// [`Error::UnknownSkeleton`] without a map when no built-in one fits, [`Error::Map`] when the map
/// does not fit the file, [`m2dm_core::Error::Invalid`] for a clip shorter than two frames at 20 fps.
pub fn import(bvh: &Bvh, map: Option<&JointMap>) -> Result<Imported> {
    let detected;
    let map = match map {
        Some(m) => m,
        None => {
            detected = JointMap::detect(bvh)?;
            &detected
        }
    };
    let mapper = Mapper::new(map, bvh)?;
    let frames = resampled_frames(bvh.frames(), bvh.frame_time, FPS);
    if frames < 2 {
        return Err(m2dm_core::Error::Invalid {
            what: bvh.path.display().to_string(),
            problem: format!(
                "{} frame(s) at {:.3} fps last {:.3} s; features need at least 2 frames at 20 fps (0.05 s)",
                bvh.frames(),
                bvh.fps(),
                bvh.duration()
            ),
        }
        .into());
    }
    let mapped: Vec<_> = bvh.resample(FPS).iter().map(|pose| mapper.frame(pose)).collect();
    check_positions(bvh, &mapped)?;
    let mapped = Joints::from_frames_f64(&mapped);
    let features = features_from_joints(&mapped, &Skeleton::t2m())
        .map_err(|e| m2dm_core::Error::Invalid { what: bvh.path.display().to_string(), problem: format!("{e}") })?;
    let joints = recover_from_ric(&features, &MotionLayout::HUMANML3D)?;
    let names = Skeleton::t2m().names;
    Ok(Imported {
        map: map.name.clone(),
        source_frames: bvh.frames(),
        source_fps: bvh.fps(),
        filled_in: mapper.filled_in().into_iter().map(|j| names[j]).collect(),
        mapped,
        features,
        joints,
    })
}

/// Largest joint coordinate, in metres, an imported clip may reach (a clip spans metres, not kilometres).
pub const MAX_COORDINATE_M: f64 = 1e5;

/// The mapped joints (metres) must be finite and within [`MAX_COORDINATE_M`]: values near `f32::MAX` in a file
/// would otherwise turn into infinities and NaN in the features.
fn check_positions(bvh: &Bvh, frames: &[Vec<m2dm_core::quat::Vec3>]) -> Result<()> {
    let names = Skeleton::t2m().names;
    for (k, frame) in frames.iter().enumerate() {
        if let Some((j, p)) =
            frame.iter().enumerate().find(|(_, p)| p.iter().any(|v| v.is_nan() || v.abs() > MAX_COORDINATE_M))
        {
            return Err(m2dm_core::Error::Invalid {
                what: bvh.path.display().to_string(),
                problem: format!(
                    "at {:.2} s (frame {k} at 20 fps) joint {} is at {p:?} m, beyond {MAX_COORDINATE_M:e} m: the file's \
                     values are too large (wrong units?)",
                    k as f64 / FPS,
                    names[j]
                ),
            }.into());
        }
    }
    Ok(())
}

/// Read and import a BVH file (see [`import`]).
///
/// # Errors
/// Those of [`Bvh::read`] and [`import`].
pub fn import_file(path: &Path, map: Option<&JointMap>) -> Result<Imported> {
    import(&Bvh::read(path)?, map)
}
