//! `m2dm generate`: motion from text with a trained diffusion run.
//!
//! For each sample it writes, into OUTDIR (or OUTDIR/000, 001, ... with `--count` > 1):
//! `features.npy` (de-normalised, T×263), `joints.npy` (T×22×3), `tokens.json`, `params.json`, and unless
//! `--no-render`, `motion.bvh` and `motion.gif`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use m2dm_core::npy;
use m2dm_pipeline::bundle::model_dir;
use m2dm_pipeline::{Generator, Motion, SampleConfig};
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::sampling::SamplingArgs;
use m2dm_motion_io::export::{bvh, render};

/// Arguments of `m2dm generate`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// The diffusion run (from `m2dm train diffusion`). Default: $M2DM_MODEL, else the shipped model
    /// (`models/default` of the source tree).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// What the motion should show, for example "a person walks forward".
    #[arg(long)]
    pub text: String,
    /// Length in frames (a multiple of the VQ-VAE's rate, 4); without it the model chooses.
    #[arg(long)]
    pub length: Option<usize>,
    /// How to sample.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Seed; sample i of --count uses seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of motions; with more than one, they go to numbered sub-folders.
    #[arg(long, default_value_t = 1)]
    pub count: usize,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Do not write motion.bvh and motion.gif.
    #[arg(long)]
    pub no_render: bool,
    /// Write into --out even when it holds files that are not an earlier `m2dm generate` output (files of the
    /// same names are replaced).
    #[arg(long)]
    pub force: bool,
}

/// `params.json`'s `generator`: what marks a folder as a generation output, which a later `generate` may replace.
const GENERATOR: &str = "m2dm generate";

/// The files a generation writes into its folder.
const OUTPUT_FILES: [&str; 6] =
    ["features.npy", "joints.npy", "tokens.json", "params.json", "motion.bvh", "motion.gif"];

/// `params.json`: what produced a sample.
#[derive(Clone, Copy, Serialize)]
struct Params<'a> {
    generator: &'static str,
    text: &'a str,
    seed: u64,
    steps: usize,
    diffusion_steps: usize,
    guidance: f32,
    truncation: f32,
    temperature: f32,
    length_frames: Option<usize>,
    frames: usize,
    schedule: &'static str,
    /// The text encoder the model conditions on (`builtin`, `clip:DIR`, `minilm:DIR`).
    text_encoder: &'a str,
    model: &'a str,
    backend: &'static str,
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

/// Whether `dir` holds what an earlier `m2dm generate` wrote: a `params.json` marked as ours and otherwise only
/// the files a generation writes, or only numbered sample folders that are each such an output.
fn is_generation_output(dir: &Path) -> bool {
    let Ok(entries) = std::fs::read_dir(dir) else { return false };
    let names: Vec<String> = entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    let marked = std::fs::read_to_string(dir.join("params.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v["generator"] == GENERATOR);
    if marked {
        return names.iter().all(|n| OUTPUT_FILES.contains(&n.as_str()));
    }
    !names.is_empty()
        && names
            .iter()
            .all(|n| n.len() == 3 && n.bytes().all(|b| b.is_ascii_digit()) && is_generation_output(&dir.join(n)))
}

/// Refuse an `--out` that holds files of the user's: it must not exist, be empty, or be an earlier generation
/// output, unless `force`.
fn check_output_dir(out: &Path, force: bool) -> anyhow::Result<()> {
    if !out.exists() || force {
        return Ok(());
    }
    if !out.is_dir() {
        bail!("--out {} exists and is not a directory", out.display());
    }
    let empty = std::fs::read_dir(out).with_context(|| format!("cannot read {}", out.display()))?.next().is_none();
    if !empty && !is_generation_output(out) {
        bail!(
            "--out {} holds files that `m2dm generate` did not write; choose a new or empty directory, or pass --force \
             to write into it (files named {} are replaced)",
            out.display(),
            OUTPUT_FILES.join(", ")
        );
    }
    Ok(())
}

/// Write one sample's files into `dir`.
fn write_sample(
    generator: &Generator<Backend>,
    motion: Motion,
    params: &Params<'_>,
    dir: &Path,
    render_files: bool,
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
    if render_files {
        let fps = f64::from(generator.layout().fps);
        bvh::write_bvh(&dir.join("motion.bvh"), &joints, &bvh::BvhOptions { fps, units: bvh::Units::Metres })?;
        let options = render::RenderOptions { fps, title: Some(params.text.to_owned()), ..Default::default() };
        render::render_gif(&dir.join("motion.gif"), &joints, &options)?;
    }
    Ok(())
}

/// Run `m2dm generate`.
pub fn run(args: GenerateArgs) -> anyhow::Result<ExitCode> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    check_output_dir(&args.out, args.force)?;
    let started = Instant::now();
    let generator = Generator::<Backend>::load(&model_dir(args.model.as_deref())?, &backend::device())?;
    let sampled_in = write_samples(&generator, &args)?;
    eprintln!(
        "sampled {} motion(s) in {sampled_in:.1} s, total {:.1} s ({} backend, {})",
        args.count,
        started.elapsed().as_secs_f64(),
        backend::NAME,
        <Backend as burn::tensor::backend::Backend>::name(&backend::device())
    );
    Ok(ExitCode::SUCCESS)
}

/// Generates `args.count` motions with a loaded `generator` (`args.model` is not read) and writes them into
/// `args.out` (its checks are the caller's), each as soon as it is drawn, so an interrupt keeps what is done.
/// Returns the seconds spent sampling.
pub(crate) fn write_samples(generator: &Generator<Backend>, args: &GenerateArgs) -> anyhow::Result<f64> {
    let config = args.sampling.config(args.seed);
    let diffusion_steps = generator.diffusion_steps();
    config.validate(diffusion_steps)?;
    let model = generator.dir().display().to_string();
    let text_encoder = generator.text_encoder();
    let mut sampled_in = 0.0;
    for i in 0..args.count {
        let t = Instant::now();
        let config = SampleConfig { seed: args.seed + i as u64, ..config.clone() };
        let motion = generator.generate(&args.text, args.length, &config)?;
        sampled_in += t.elapsed().as_secs_f64();
        let dir = if args.count == 1 { args.out.clone() } else { args.out.join(format!("{i:03}")) };
        let params = Params {
            generator: GENERATOR,
            text: &args.text,
            seed: config.seed,
            steps: config.steps.unwrap_or(diffusion_steps),
            diffusion_steps,
            guidance: args.sampling.guidance,
            truncation: args.sampling.truncation,
            temperature: args.sampling.temperature,
            length_frames: args.length,
            frames: motion.frames(),
            schedule: generator.schedule_name(),
            text_encoder: &text_encoder,
            model: &model,
            backend: backend::NAME,
        };
        let (tokens, frames) = (motion.sampled.tokens.len(), motion.frames());
        write_sample(generator, motion, &params, &dir, !args.no_render)?;
        eprintln!("{i}: {tokens} tokens, {frames} frames -> {}", dir.display());
    }
    Ok(sampled_in)
}
