//! `m2dm generate`: motion from text with a trained diffusion run.
//!
//! For each sample it writes, into OUTDIR (or OUTDIR/000, 001, ... with `--count` > 1):
//! `features.npy` (de-normalised, T×263), `joints.npy` (T×22×3), `tokens.json`, `params.json`, and unless
//! `--no-render`, `motion.bvh`, `motion.glb` and `motion.gif`. With `--edit SRC --span START:END` it regenerates a
//! span of SRC, with `--prefix SRC --length L` it continues SRC ([`m2dm_pipeline::edit`] says how).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use m2dm_core::Features;
use m2dm_pipeline::bundle::model_dir;
use m2dm_pipeline::folder::{GENERATORS, read_source, source_caption};
use m2dm_pipeline::{Generator, SampleConfig, Span, continued_captions, edited_captions};
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::output::{OutputArgs, SampledBy, SampledWith};
use crate::cli::sampling::SamplingArgs;
use crate::cli::values::span;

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
    /// Length in frames (a multiple of the VQ-VAE's rate, 4); without it the model chooses. With --prefix: the
    /// length of the whole continued motion, which may be longer than the model's longest.
    #[arg(long)]
    pub length: Option<usize>,
    /// Edit this motion: regenerate the frames of --span from --text and keep the others exactly. A generation
    /// output folder, a features .npy (T × 263, as `m2dm motion features` or `from-bvh` write) or a BVH file.
    #[arg(long, requires = "span", conflicts_with_all = ["prefix", "length"])]
    pub edit: Option<PathBuf>,
    /// The frames of --edit to regenerate, START:END (multiples of 4, END exclusive), for example 40:80.
    #[arg(long, requires = "edit", value_parser = span)]
    pub span: Option<Span>,
    /// Continue this motion (as --edit takes) to --length frames with motion from --text; its frames are kept.
    #[arg(long, requires = "length")]
    pub prefix: Option<PathBuf>,
    /// How to sample.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Seed; sample i of --count uses seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of motions; with more than one, they go to numbered sub-folders.
    #[arg(long, default_value_t = 1)]
    pub count: usize,
    /// Where the motion goes.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// `params.json`'s `generator` of this command.
const GENERATOR: &str = GENERATORS[0];

/// `params.json`: what produced a sample.
#[derive(Serialize)]
struct Params<'a> {
    generator: &'static str,
    text: &'a str,
    #[serde(flatten)]
    sampled_with: SampledWith,
    length_frames: Option<usize>,
    frames: usize,
    #[serde(flatten)]
    sampled_by: &'a SampledBy,
    /// The motion edited (`--edit`) or continued (`--prefix`).
    #[serde(skip_serializing_if = "Option::is_none")]
    source: Option<String>,
    /// The regenerated frames of an edit, `START:END`.
    #[serde(skip_serializing_if = "Option::is_none")]
    span: Option<String>,
    /// The frames of a continuation kept from its prefix.
    #[serde(skip_serializing_if = "Option::is_none")]
    prefix_frames: Option<usize>,
}

/// What a sample is made from.
enum Mode {
    /// A new motion.
    New,
    /// The source with a span regenerated.
    Edit { source: Features, span: Span },
    /// The source continued to `--length` frames.
    Continue { prefix: Features },
}

/// Run `m2dm generate`.
pub fn run(args: GenerateArgs) -> anyhow::Result<ExitCode> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    args.output.check(GENERATOR)?;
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
    let sampled_by = SampledBy::new(generator);
    let dim = generator.layout().dim();
    let (mode, source) = match (&args.edit, args.span, &args.prefix) {
        (Some(path), Some(span), _) => (Mode::Edit { source: read_source(path, "--edit", dim)?, span }, Some(path)),
        (_, _, Some(path)) => (Mode::Continue { prefix: read_source(path, "--prefix", dim)? }, Some(path)),
        _ => (Mode::New, None),
    };
    // What every sample shares: the source as params.json names it, the frames a continuation keeps, and the
    // GIF's captions, which follow the motion (the source's text where its frames are kept).
    let shown = source.map(|p| p.display().to_string());
    let shown_source = shown.as_deref().unwrap_or("");
    let prefix_frames = match &mode {
        Mode::Continue { prefix } => Some(prefix.frames() / generator.rate() * generator.rate()),
        _ => None,
    };
    let titles = match (&mode, source, prefix_frames) {
        (Mode::Edit { span, source: features }, Some(path), _) => {
            edited_captions(&[(0, source_caption(path))], *span, &args.text, features.frames())
        }
        (Mode::Continue { .. }, Some(path), Some(kept)) => {
            continued_captions(&[(0, source_caption(path))], kept, &args.text)
        }
        _ => vec![(0, args.text.clone())],
    };
    let mut sampled_in = 0.0;
    for i in 0..args.count {
        let t = Instant::now();
        let config = SampleConfig { seed: args.seed + i as u64, ..config.clone() };
        let motion = match &mode {
            Mode::New => generator.generate(&args.text, args.length, &config)?,
            Mode::Edit { source: features, span } => generator
                .edit(features, *span, &args.text, &config)
                .with_context(|| format!("cannot edit --edit {shown_source} at --span {span}"))?,
            Mode::Continue { prefix } => {
                let frames = args.length.unwrap_or(0);
                generator
                    .extend(prefix, frames, &args.text, &config)
                    .with_context(|| format!("cannot continue --prefix {shown_source} to --length {frames}"))?
            }
        };
        sampled_in += t.elapsed().as_secs_f64();
        let out = &args.output.out;
        let dir = if args.count == 1 { out.clone() } else { out.join(format!("{i:03}")) };
        let params = Params {
            generator: GENERATOR,
            text: &args.text,
            sampled_with: SampledWith::new(&config, diffusion_steps),
            length_frames: args.length,
            frames: motion.frames(),
            sampled_by: &sampled_by,
            source: shown.clone(),
            span: args.span.map(|s| s.to_string()),
            prefix_frames,
        };
        let (tokens, frames) = (motion.sampled.tokens.len(), motion.frames());
        args.output.write(generator, motion, &params, titles.clone(), &dir)?;
        eprintln!("{i}: {tokens} tokens, {frames} frames -> {}", dir.display());
    }
    Ok(sampled_in)
}
