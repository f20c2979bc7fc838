//! `m2dm compose`: one motion from a timeline of prompts, of any total length ([`m2dm_pipeline::edit`] says how
//! segments and transitions are made). It writes what `m2dm generate` writes (the GIF captioned with the current
//! prompt), and `timeline.json`: `{"segments": [{"text", "start", "end"}]}`, frames of the output.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use m2dm_pipeline::bundle::model_dir;
use m2dm_pipeline::folder::{self, GENERATORS};
use m2dm_pipeline::{Composed, Generator, Segment, TimelineSegment, parse_segment, read_timeline};
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::output::{OutputArgs, SampledBy, SampledWith};
use crate::cli::sampling::SamplingArgs;

/// Arguments of `m2dm compose`.
#[derive(Debug, Args)]
pub struct ComposeArgs {
    /// The diffusion run (from `m2dm train diffusion`). Default: $M2DM_MODEL, else the shipped model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The segments in order, each "PROMPT:LENGTH" with LENGTH in seconds (4s, 2.5s: rounded to whole tokens) or
    /// frames (80, 80f: a multiple of 4).
    #[arg(value_name = "PROMPT:LENGTH", required_unless_present = "timeline", conflicts_with = "timeline")]
    pub segments: Vec<String>,
    /// The segments from a TOML file: `[[segments]]` tables with `text` and `length` ("4s", or frames).
    #[arg(long)]
    pub timeline: Option<PathBuf>,
    /// How to sample.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the motion goes.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// `params.json` of a composed motion.
#[derive(Serialize)]
struct Params<'a> {
    generator: &'static str,
    segments: &'a [TimelineSegment],
    #[serde(flatten)]
    sampled_with: SampledWith,
    frames: usize,
    #[serde(flatten)]
    sampled_by: SampledBy,
}

/// Run `m2dm compose`.
pub fn run(args: ComposeArgs) -> anyhow::Result<ExitCode> {
    let command = GENERATORS[1];
    let out = &args.output.out;
    args.output.check(command)?;
    let started = Instant::now();
    let generator = Generator::<Backend>::load(&model_dir(args.model.as_deref())?, &backend::device())?;
    let (fps, rate) = (generator.layout().fps, generator.rate());
    let segments: Vec<Segment> = match &args.timeline {
        Some(path) => read_timeline(path, fps, rate)?,
        None => args
            .segments
            .iter()
            .enumerate()
            .map(|(i, s)| parse_segment(s, fps, rate).map_err(|e| anyhow::anyhow!("segment {}: {e}", i + 1)))
            .collect::<anyhow::Result<_>>()?,
    };
    let config = args.sampling.config(args.seed);
    let diffusion_steps = generator.diffusion_steps();
    config.validate(diffusion_steps)?;
    let t = Instant::now();
    let Composed { motion, segments } = generator.compose(&segments, &config).context("cannot compose the timeline")?;
    let sampled_in = t.elapsed().as_secs_f64();
    let params = Params {
        generator: command,
        segments: &segments,
        sampled_with: SampledWith::new(&config, diffusion_steps),
        frames: motion.frames(),
        sampled_by: SampledBy::new(&generator),
    };
    let titles = segments.iter().map(|s| (s.start, s.text.clone())).collect();
    let (tokens, frames) = (motion.sampled.tokens.len(), motion.frames());
    args.output.write(&generator, motion, &params, titles, out)?;
    folder::write_timeline(out, &segments)?;
    eprintln!(
        "{} segments, {tokens} tokens, {frames} frames ({:.1} s) -> {}; sampled in {sampled_in:.1} s, total {:.1} s \
         ({} backend)",
        segments.len(),
        frames as f32 / fps,
        out.display(),
        started.elapsed().as_secs_f64(),
        backend::NAME
    );
    Ok(ExitCode::SUCCESS)
}
