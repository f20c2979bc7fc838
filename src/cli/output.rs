//! The output flags of `m2dm generate` and `m2dm compose`; the folder they write is
//! [`m2dm_pipeline::folder`]'s.

use std::path::{Path, PathBuf};

use clap::Args;
use m2dm_pipeline::{Generator, Motion, SampleConfig, folder};
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::motion::RigArg;

/// The output flags of `generate` and `compose`.
#[derive(Debug, Args)]
pub struct OutputArgs {
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Do not write motion.bvh, motion.glb and motion.gif.
    #[arg(long)]
    pub no_render: bool,
    /// Width and height of motion.gif, pixels.
    #[arg(long, default_value_t = 480)]
    pub gif_size: u32,
    /// Joint names of motion.bvh and motion.glb: t2m's (Pelvis, L_Hip, ...) or Mixamo's (mixamorig:Hips, ...).
    #[arg(long, value_enum, default_value_t = RigArg::T2m)]
    pub rig: RigArg,
    /// Write into --out even when it holds files that are not an earlier generation output (files of the same
    /// names are replaced).
    #[arg(long)]
    pub force: bool,
}

impl OutputArgs {
    /// Refuses an `--out` that holds files of the user's (unless `--force`); `command` names the command.
    pub fn check(&self, command: &str) -> anyhow::Result<()> {
        Ok(folder::check_output_dir(&self.out, self.force, command)?)
    }

    /// Writes one motion into `dir` with `params.json` and the GIF's `titles`, rendering unless `--no-render`.
    pub fn write(
        &self,
        generator: &Generator<Backend>,
        motion: Motion,
        params: &impl Serialize,
        titles: Vec<(usize, String)>,
        dir: &Path,
    ) -> anyhow::Result<()> {
        let exports = (!self.no_render).then_some(folder::Exports { gif_size: self.gif_size, rig: self.rig.into() });
        Ok(folder::write_motion(generator, motion, params, titles, dir, exports)?)
    }
}

/// What every `params.json` records of how a motion was sampled (flattened into each command's own).
#[derive(Clone, Serialize)]
pub struct SampledWith {
    seed: u64,
    steps: usize,
    diffusion_steps: usize,
    guidance: f32,
    truncation: f32,
    temperature: f32,
}

impl SampledWith {
    /// The settings of `config` for a model of `diffusion_steps` steps.
    pub fn new(config: &SampleConfig, diffusion_steps: usize) -> SampledWith {
        SampledWith {
            seed: config.seed,
            steps: config.steps.unwrap_or(diffusion_steps),
            diffusion_steps,
            guidance: config.guidance,
            truncation: config.truncation,
            temperature: config.temperature,
        }
    }
}

/// What every `params.json` records of the model that sampled a motion (flattened into each command's own).
#[derive(Serialize)]
pub struct SampledBy {
    schedule: &'static str,
    /// The text encoder the model conditions on (`builtin`, `clip:DIR`, `minilm:DIR`).
    text_encoder: String,
    model: String,
    backend: &'static str,
}

impl SampledBy {
    /// `generator`'s schedule, text encoder and run directory, and the backend.
    pub fn new(generator: &Generator<Backend>) -> SampledBy {
        SampledBy {
            schedule: generator.schedule_name(),
            text_encoder: generator.text_encoder(),
            model: generator.dir().display().to_string(),
            backend: backend::NAME,
        }
    }
}
