//! The folder a generated motion goes to (`m2dm generate`, `m2dm compose`): its files, the check that it holds
//! nothing of the user's before anything is written, and writing one motion into it.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use m2dm_core::npy;
use m2dm_motion_io::export::{bvh, render};
use m2dm_pipeline::{Generator, Motion};
use serde::Serialize;

use crate::backend::Backend;

/// `params.json`'s `generator` of each command that writes such a folder: what marks a folder as a generation
/// output, which a later command may replace.
pub const GENERATORS: [&str; 2] = ["m2dm generate", "m2dm compose"];

/// The files a generation writes into its folder.
pub const OUTPUT_FILES: [&str; 7] =
    ["features.npy", "joints.npy", "tokens.json", "params.json", "motion.bvh", "motion.gif", "timeline.json"];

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

/// `tokens.json`: the sampled ids.
#[derive(Serialize)]
struct Tokens<'a> {
    codebook_size: usize,
    pad_id: usize,
    /// The motion's tokens (before the first `[PAD]`).
    tokens: &'a [u32],
    /// All positions, `[PAD]` included.
    ids: &'a [u32],
}

/// Whether `dir` holds what an earlier `m2dm generate` or `compose` wrote: a `params.json` marked as ours and
/// otherwise only the files a generation writes, or only numbered sample folders that are each such an output.
fn is_generation_output(dir: &Path) -> bool {
    let Ok(entries) = std::fs::read_dir(dir) else { return false };
    let names: Vec<String> = entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    let marked = std::fs::read_to_string(dir.join("params.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| GENERATORS.iter().any(|g| v["generator"] == *g));
    if marked {
        return names.iter().all(|n| OUTPUT_FILES.contains(&n.as_str()));
    }
    !names.is_empty()
        && names
            .iter()
            .all(|n| n.len() == 3 && n.bytes().all(|b| b.is_ascii_digit()) && is_generation_output(&dir.join(n)))
}

/// Refuse an `--out` that holds files of the user's: it must not exist, be empty, or be an earlier generation
/// output, unless `force`. `command` names the command in the message (`m2dm generate`).
pub fn check_output_dir(out: &Path, force: bool, command: &str) -> anyhow::Result<()> {
    if !out.exists() || force {
        return Ok(());
    }
    if !out.is_dir() {
        bail!("--out {} exists and is not a directory", out.display());
    }
    let empty = std::fs::read_dir(out).with_context(|| format!("cannot read {}", out.display()))?.next().is_none();
    if !empty && !is_generation_output(out) {
        bail!(
            "--out {} holds files that `{command}` did not write; choose a new or empty directory, or pass --force \
             to write into it (files named {} are replaced)",
            out.display(),
            OUTPUT_FILES.join(", ")
        );
    }
    Ok(())
}

/// Write one motion's files into `dir`: features, joints, tokens, `params`, and unless `output.no_render` the BVH
/// and the GIF, captioned with `titles` (`(first frame, caption)`).
pub fn write_motion(
    generator: &Generator<Backend>,
    motion: Motion,
    params: &impl Serialize,
    titles: Vec<(usize, String)>,
    dir: &Path,
    output: &OutputArgs,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let Motion { sampled, features, joints } = motion;
    let a = features.into_array();
    npy::write_f32(&dir.join("features.npy"), &a.shape, &a.data)?;
    let j = joints.clone().into_array();
    npy::write_f32(&dir.join("joints.npy"), &j.shape, &j.data)?;
    let tokens = Tokens {
        codebook_size: generator.codebook_size(),
        pad_id: generator.codebook_size(),
        tokens: &sampled.tokens,
        ids: &sampled.ids,
    };
    npy::write_atomic(&dir.join("tokens.json"), serde_json::to_string_pretty(&tokens)?.as_bytes())?;
    npy::write_atomic(&dir.join("params.json"), serde_json::to_string_pretty(params)?.as_bytes())?;
    if !output.no_render {
        let fps = f64::from(generator.layout().fps);
        bvh::write_bvh(&dir.join("motion.bvh"), &joints, &bvh::BvhOptions { fps, units: bvh::Units::Metres })?;
        let options = render::RenderOptions { fps, titles, size: output.gif_size, ..Default::default() };
        render::render_gif(&dir.join("motion.gif"), &joints, &options)?;
    }
    Ok(())
}
