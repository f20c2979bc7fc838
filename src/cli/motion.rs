//! `m2dm motion ...`: conversions between feature and joint files, BVH import, and export to BVH, glTF and GIF.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use m2dm_core::features::features_from_joints;
use m2dm_core::kinematics::recover_from_ric;
use m2dm_core::{DatasetKind, Joints, Skeleton, npy};

use crate::cli::paths::check_distinct;
use m2dm_motion_io::export::{bvh, gltf, names, render};
use m2dm_motion_io::{arrays, import};

/// Motion conversions and export.
#[derive(Debug, Subcommand)]
pub enum MotionCommand {
    /// Joint positions (T, J, 3) from features (T, D) with `recover_from_ric`.
    Joints {
        /// Features, float32 `.npy` of shape (T, 263) or (T, 251) for KIT.
        #[arg(long)]
        features: PathBuf,
        /// Output joints `.npy`, float32 (T, J, 3), metres, Y up.
        #[arg(long)]
        out: PathBuf,
        /// Dataset convention of the features.
        #[arg(long, default_value = "humanml3d")]
        kind: DatasetKind,
    },
    /// HumanML3D features (T−1, 263) from t2m joint positions (T, 22, 3), as HumanML3D's
    /// `process_file` computes them (retargeted to the t2m skeleton, grounded, facing Z+).
    Features {
        /// Joints, float32 `.npy` of shape (T, 22, 3), metres, Y up.
        #[arg(long)]
        joints: PathBuf,
        /// Output features `.npy`, float32 (T−1, 263).
        #[arg(long)]
        out: PathBuf,
    },
    /// HumanML3D features (T−1, 263) from a BVH file of any skeleton, through a joint map.
    ///
    /// The file's joints are mapped to the 22 t2m joints: by a built-in map chosen from the joint
    /// names (m2dm's own BVH export; the CMU/Poser skeleton of cgspeed's conversions: hip, abdomen,
    /// chest, rThigh, ...; Mocapbank's: Hips, Chest, Chest2, LeftHip, ...), or by `--map MAP.toml`.
    /// t2m spine, neck and collar joints the source lacks are placed on the line between their
    /// mapped chain neighbours at the t2m bone-length fraction; toes without a joint (or end site,
    /// named PARENT.end) are the ankle plus 0.13 m forward and 0.06 m down, turned with the ankle.
    /// The motion is resampled to 20 fps (local rotations slerped), converted to metres, Y up,
    /// facing +Z, and goes through HumanML3D's process_file (retarget to the t2m skeleton, floor,
    /// face +Z).
    ///
    /// Map file (TOML): optional `units = "m"|"cm"|"inch"` (default: metres if the rest-pose leg
    /// is shorter than 5 units, else centimetres), `up = "y"|"z"` (default y), `forward = "z"|"-z"|"x"|...`
    /// (default z; -y when Z is up), and a `[joints]` table of t2m joint = BVH joint, e.g.
    /// `pelvis = "hip"`, `L_Hip = "lThigh"`, `left_foot = "lFoot.end"`. Required: pelvis, hips,
    /// knees, ankles, shoulders, elbows, wrists and head.
    FromBvh {
        /// The BVH file.
        #[arg(long)]
        bvh: PathBuf,
        /// Output features `.npy`, float32 (T−1, 263), 20 fps.
        #[arg(long)]
        out: PathBuf,
        /// Also write the joints `.npy`, float32 (T−1, 22, 3): `recover_from_ric` of the features
        /// (t2m skeleton, grounded, frame 0 at the origin facing +Z), as HumanML3D's new_joints/.
        #[arg(long)]
        joints_out: Option<PathBuf>,
        /// A joint map file (TOML) for skeletons without a built-in map.
        #[arg(long)]
        map: Option<PathBuf>,
    },
    /// A BVH file for animation tools, on the t2m target skeleton (HumanML3D only).
    ///
    /// Lengths are in metres (or centimetres with `--units cm`), Y up, the body facing +Z at rest.
    /// Rotations are Euler angles in degrees (ZYX, the root ZXY). Every frame is posed on the t2m
    /// target skeleton: joints with other bone lengths keep their bone directions, not their
    /// lengths. In Blender: File > Import > Motion Capture (.bvh) with Scale 1.0 (0.01 for
    /// centimetres), Forward -Z, Up Y, Rotation Native.
    Bvh {
        /// The motion.
        #[command(flatten)]
        input: MotionInput,
        /// Output `.bvh` file.
        #[arg(long)]
        out: PathBuf,
        /// Frames per second of the motion.
        #[arg(long, default_value_t = 20.0)]
        fps: f64,
        /// Length unit of the file.
        #[arg(long, value_enum, default_value_t = UnitsArg::M)]
        units: UnitsArg,
        /// Joint names: t2m's (Pelvis, L_Hip, ...) or Mixamo's (mixamorig:Hips, mixamorig:LeftUpLeg, ...).
        #[arg(long, value_enum, default_value_t = RigArg::T2m)]
        rig: RigArg,
    },
    /// A glTF 2.0 binary (.glb) for game engines and viewers, on the t2m target skeleton (HumanML3D only).
    ///
    /// A node per joint (named as in the BVH export, with the same helper nodes at the branches), a skin, one
    /// animation (`motion`: a rotation channel per joint, a translation channel for `Pelvis`, sampled at the
    /// motion's fps) and a stick-figure mesh skinned to the skeleton. Metres, Y up, facing +Z at rest (a T-pose).
    Gltf {
        /// The motion.
        #[command(flatten)]
        input: MotionInput,
        /// Output `.glb` file.
        #[arg(long)]
        out: PathBuf,
        /// Frames per second of the motion.
        #[arg(long, default_value_t = 20.0)]
        fps: f64,
        /// Joint names: t2m's (Pelvis, L_Hip, ...) or Mixamo's (mixamorig:Hips, mixamorig:LeftUpLeg, ...).
        #[arg(long, value_enum, default_value_t = RigArg::T2m)]
        rig: RigArg,
    },
    /// The motion on your own skeleton: the hierarchy, offsets and rest pose of a BVH file receive it (BVH or GLB
    /// out).
    ///
    /// The joints are matched with the joint map `from-bvh` uses (a built-in one chosen from the names, or
    /// `--map MAP.toml`). Mapped bones point along the motion's bones; joints the map leaves out keep their rest
    /// rotation. The root follows the pelvis scaled by the ratio of the two skeletons' leg lengths, so planted
    /// feet stay planted. The output has the target file's joints, channels, units and axes.
    Retarget {
        /// The motion (HumanML3D).
        #[command(flatten)]
        input: MotionInput,
        /// The BVH file whose skeleton receives the motion (its own motion is not used).
        #[arg(long)]
        to: PathBuf,
        /// A joint map file (TOML) for skeletons without a built-in map.
        #[arg(long)]
        map: Option<PathBuf>,
        /// Output `.bvh` file (the target's units, axes and channels) or `.glb` (metres, Y up).
        #[arg(long)]
        out: PathBuf,
        /// Frames per second of the motion.
        #[arg(long, default_value_t = 20.0)]
        fps: f64,
    },
    /// An animated GIF of the skeleton from a three-quarter view, with the floor and the root
    /// trajectory; the chains coloured as in HumanML3D's plots (right red, left blue, spine black).
    Render {
        /// The motion (HumanML3D or KIT-ML).
        #[command(flatten)]
        input: MotionInput,
        /// Output `.gif` file.
        #[arg(long)]
        out: PathBuf,
        /// Frames per second of the motion and of playback [default: 20 for HumanML3D, 12.5 for KIT-ML].
        #[arg(long)]
        fps: Option<f64>,
        /// Width and height of the image, pixels.
        #[arg(long, default_value_t = 480)]
        size: u32,
        /// A caption drawn above the figure.
        #[arg(long)]
        title: Option<String>,
        /// Camera: follow the root, or fixed on the whole trajectory.
        #[arg(long, value_enum, default_value_t = CameraArg::Follow)]
        camera: CameraArg,
    },
}

/// The motion to export: exactly one of `--joints` or `--features`.
#[derive(Debug, Args)]
#[group(required = true, multiple = false)]
pub struct MotionInput {
    /// Joints `.npy`, float32 (T, 22, 3) (HumanML3D) or (T, 21, 3) (KIT-ML), metres, Y up.
    #[arg(long)]
    pub joints: Option<PathBuf>,
    /// Features `.npy`, float32 (T, 263) (HumanML3D) or (T, 251) (KIT-ML); joints come from
    /// `recover_from_ric`.
    #[arg(long)]
    pub features: Option<PathBuf>,
}

/// The joint names of an exported rig, on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RigArg {
    /// t2m's names, as HumanML3D's skeleton (Pelvis, L_Hip, Spine1, ...).
    T2m,
    /// Mixamo's names (mixamorig:Hips, mixamorig:LeftUpLeg, ...), for Unity's humanoid setup and Mixamo tools.
    Mixamo,
}

impl From<RigArg> for names::RigNames {
    fn from(r: RigArg) -> names::RigNames {
        match r {
            RigArg::T2m => names::RigNames::T2m,
            RigArg::Mixamo => names::RigNames::Mixamo,
        }
    }
}

/// BVH length unit on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum UnitsArg {
    /// Metres.
    M,
    /// Centimetres.
    Cm,
}

/// Camera mode on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum CameraArg {
    /// Follow the root; the floor moves under the figure.
    Follow,
    /// A fixed camera that frames the whole motion.
    Fixed,
}

impl MotionInput {
    /// The input file with its flag, for [`check_distinct`].
    fn flags(&self) -> Vec<(&'static str, &Path)> {
        let joints = self.joints.as_deref().map(|p| ("--joints", p));
        let features = self.features.as_deref().map(|p| ("--features", p));
        joints.into_iter().chain(features).collect()
    }
}

/// Reads `--joints` or `--features` as joints, with the dataset their shape belongs to.
fn load_motion(input: &MotionInput) -> anyhow::Result<(Joints, DatasetKind, &Path)> {
    let (motion, path) = match (&input.joints, &input.features) {
        (Some(path), _) => (arrays::read_joints_any(path)?, path),
        (None, Some(path)) => (arrays::read_features_as_joints(path)?, path),
        (None, None) => anyhow::bail!("give --joints or --features"),
    };
    Ok((motion.0, motion.1, path))
}

/// Run a `motion` command.
pub fn run(cmd: MotionCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        MotionCommand::Joints { features, out, kind } => {
            check_distinct(&[("--features", &features)], &[("--out", &out)])?;
            let layout = kind.layout();
            let f = npy::read_features(&features, layout.dim())?;
            let j = recover_from_ric(&f, &layout)?;
            let frames = j.frames();
            let a = j.into_array();
            npy::write_f32(&out, &a.shape, &a.data)?;
            eprintln!("wrote {} ({frames} frames, {} joints)", out.display(), layout.joints);
        }
        MotionCommand::Features { joints, out } => {
            check_distinct(&[("--joints", &joints)], &[("--out", &out)])?;
            let skeleton = Skeleton::t2m();
            let j = npy::read_joints(&joints, skeleton.len())?;
            let f = features_from_joints(&j, &skeleton)
                .with_context(|| format!("cannot compute features from {}", joints.display()))?;
            let frames = f.frames();
            let a = f.into_array();
            npy::write_f32(&out, &a.shape, &a.data)?;
            eprintln!("wrote {} ({frames} frames, {} dims)", out.display(), a.shape[1]);
        }
        MotionCommand::Retarget { input, to, map, out, fps } => {
            let mut inputs = input.flags();
            inputs.push(("--to", to.as_path()));
            inputs.extend(map.as_deref().map(|p| ("--map", p)));
            check_distinct(&inputs, &[("--out", &out)])?;
            let ext = out.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
            let glb = match ext.as_deref() {
                Some("bvh") => false,
                Some("glb") => true,
                _ => anyhow::bail!("--out {}: retarget writes a BVH (.bvh) or a glTF binary (.glb)", out.display()),
            };
            let (joints, _, source) = load_motion(&input)?;
            let target = import::bvh::Bvh::read(&to)?;
            let map = match map.as_deref() {
                Some(path) => import::map::JointMap::read(path)?,
                None => import::map::JointMap::detect(&target)?,
            };
            let r = m2dm_motion_io::retarget::retarget(&joints, &target, &map, fps)
                .with_context(|| format!("cannot retarget {} onto {}", source.display(), to.display()))?;
            let bytes = if glb {
                m2dm_motion_io::retarget::to_glb(&r)?
            } else {
                m2dm_motion_io::retarget::bvh_text(&r.bvh).into_bytes()
            };
            m2dm_core::npy::write_atomic(&out, &bytes)?;
            eprintln!(
                "wrote {} ({} frames on the {} joints of {}, joint map {}, scale {:.3})",
                out.display(),
                joints.frames(),
                target.joints.iter().filter(|j| !j.end_site).count(),
                to.display(),
                r.map,
                r.scale
            );
        }
        MotionCommand::FromBvh { bvh, out, joints_out, map } => {
            let mut outputs = vec![("--out", out.as_path())];
            outputs.extend(joints_out.as_deref().map(|p| ("--joints-out", p)));
            let mut inputs = vec![("--bvh", bvh.as_path())];
            inputs.extend(map.as_deref().map(|p| ("--map", p)));
            check_distinct(&inputs, &outputs)?;
            let map = map.as_deref().map(import::map::JointMap::read).transpose()?;
            let m =
                import::import_file(&bvh, map.as_ref()).with_context(|| format!("cannot import {}", bvh.display()))?;
            let frames = m.features.frames();
            let f = m.features.into_array();
            npy::write_f32(&out, &f.shape, &f.data)?;
            if let Some(path) = &joints_out {
                let j = m.joints.into_array();
                npy::write_f32(path, &j.shape, &j.data)?;
            }
            let filled = if m.filled_in.is_empty() { "none".to_owned() } else { m.filled_in.join(", ") };
            eprintln!(
                "{}: {} frames at {:.2} fps, joint map {}, filled in: {filled}",
                bvh.display(),
                m.source_frames,
                m.source_fps,
                m.map
            );
            eprintln!("wrote {} ({frames} frames at 20 fps, {} dims)", out.display(), f.shape[1]);
            if let Some(path) = &joints_out {
                eprintln!("wrote {} ({frames} frames, 22 joints)", path.display());
            }
        }
        MotionCommand::Bvh { input, out, fps, units, rig } => {
            check_distinct(&input.flags(), &[("--out", &out)])?;
            let (joints, _, source) = load_motion(&input)?;
            let units = match units {
                UnitsArg::M => bvh::Units::Metres,
                UnitsArg::Cm => bvh::Units::Centimetres,
            };
            bvh::write_bvh(&out, &joints, &bvh::BvhOptions { fps, units, names: rig.into() })
                .with_context(|| format!("cannot export {} to {}", source.display(), out.display()))?;
            eprintln!("wrote {} ({} frames at {fps} fps, {units:?})", out.display(), joints.frames());
        }
        MotionCommand::Gltf { input, out, fps, rig } => {
            check_distinct(&input.flags(), &[("--out", &out)])?;
            let (joints, _, source) = load_motion(&input)?;
            gltf::write_glb(&out, &joints, &gltf::GltfOptions { fps, names: rig.into() })
                .with_context(|| format!("cannot export {} to {}", source.display(), out.display()))?;
            eprintln!("wrote {} ({} frames at {fps} fps)", out.display(), joints.frames());
        }
        MotionCommand::Render { input, out, fps, size, title, camera } => {
            check_distinct(&input.flags(), &[("--out", &out)])?;
            let (joints, kind, source) = load_motion(&input)?;
            let options = render::RenderOptions {
                fps: fps.unwrap_or(f64::from(kind.layout().fps)),
                size,
                title,
                camera: match camera {
                    CameraArg::Follow => render::CameraMode::Follow,
                    CameraArg::Fixed => render::CameraMode::Fixed,
                },
                ..render::RenderOptions::default()
            };
            let start = Instant::now();
            render::render_gif(&out, &joints, &options)
                .with_context(|| format!("cannot render {} to {}", source.display(), out.display()))?;
            let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
            eprintln!(
                "wrote {} ({} frames, {size}x{size} px, {:.1} MB) in {:.1} s",
                out.display(),
                joints.frames(),
                bytes as f64 / 1e6,
                start.elapsed().as_secs_f64()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
