//! The output flags of `m2dm generate` and `m2dm compose`; the folder they write is
//! [`m2dm_pipeline::folder`]'s.

use std::path::{Path, PathBuf};

use clap::Args;
use m2dm_pipeline::{Generator, Motion, folder};
use serde::Serialize;

use crate::backend::Backend;

/// The output flags of `generate` and `compose`.
#[derive(Debug, Args)]
pub struct OutputArgs {
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Do not write motion.bvh and motion.gif.
    #[arg(long)]
    pub no_render: bool,
    /// Width and height of motion.gif, pixels.
    #[arg(long, default_value_t = 480)]
    pub gif_size: u32,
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
        let gif_size = (!self.no_render).then_some(self.gif_size);
        Ok(folder::write_motion(generator, motion, params, titles, dir, gif_size)?)
    }
}
