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
use m2dm_core::Features;
use m2dm_core::kinematics::recover_from_ric;
use m2dm_core::npy;
use m2dm_core::run::RunDir;
use m2dm_diffusion::sample::{SampleConfig, SampleRequest, Sampled, sample};
use m2dm_diffusion::train::{TrainedDiffusion, load_run};
use m2dm_vq::train::TrainedVq;
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::train_diffusion::VQ_DIR;
use crate::export::{bvh, render};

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
    /// Reverse diffusion steps (1..=T; fewer is faster). Default: all T.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Classifier-free guidance scale (1: none).
    #[arg(long, default_value_t = 1.0)]
    pub guidance: f32,
    /// Keep the top-r probability mass of each prediction (1: all).
    #[arg(long, default_value_t = 1.0)]
    pub truncation: f32,
    /// Sampling temperature.
    #[arg(long, default_value_t = 1.0)]
    pub temperature: f32,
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

/// The shipped default model: `models/default` in the source tree this binary was built from.
pub const DEFAULT_MODEL_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/default");

/// The model directory to use: `--model`, else `$M2DM_MODEL`, else the shipped default model.
pub fn model_dir(given: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(dir) = given {
        return Ok(dir.to_path_buf());
    }
    if let Some(dir) = std::env::var_os("M2DM_MODEL") {
        return Ok(PathBuf::from(dir));
    }
    let shipped = PathBuf::from(DEFAULT_MODEL_DIR);
    if !shipped.join("config.json").is_file() {
        bail!(
            "no --model given, and the shipped default model is missing at {} (set --model RUN or M2DM_MODEL)",
            shipped.display()
        );
    }
    Ok(shipped)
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

/// A loaded diffusion run with its VQ-VAE: everything generation needs.
pub struct Generator {
    pub(crate) diffusion: TrainedDiffusion<Backend>,
    pub(crate) vq: TrainedVq<Backend>,
    model_dir: PathBuf,
}

impl Generator {
    /// Load a diffusion run and the VQ-VAE copied into it.
    pub fn load(model_dir: &Path) -> anyhow::Result<Generator> {
        refuse_vq_run(model_dir)?;
        let device = backend::device();
        let diffusion = load_run::<Backend>(model_dir, &device)
            .with_context(|| format!("cannot load the diffusion run {}", model_dir.display()))?;
        let vq_dir = model_dir.join(VQ_DIR);
        RunDir::open(model_dir)?.verify_files(&format!("{VQ_DIR}/"))?;
        let vq = m2dm_vq::train::load_run::<Backend>(&vq_dir, &device)
            .with_context(|| format!("cannot load the VQ-VAE of {} from {}", model_dir.display(), vq_dir.display()))?;
        if vq.model.codebook_size() != diffusion.config.model.denoiser.num_codes {
            bail!(
                "{}: the diffusion model is for {} codes but its VQ-VAE has {}",
                model_dir.display(),
                diffusion.config.model.denoiser.num_codes,
                vq.model.codebook_size()
            );
        }
        Ok(Generator { diffusion, vq, model_dir: model_dir.to_path_buf() })
    }

    /// Frames per token.
    pub fn rate(&self) -> usize {
        self.vq.model.rate()
    }

    /// Longest motion, frames.
    pub fn max_frames(&self) -> usize {
        self.diffusion.config.model.denoiser.max_tokens * self.rate()
    }

    /// Checks a requested length in frames and turns it into tokens.
    pub fn length_tokens(&self, frames: usize) -> anyhow::Result<usize> {
        let rate = self.rate();
        if frames == 0 || frames > self.max_frames() || !frames.is_multiple_of(rate) {
            bail!("--length {frames}: a length must be a multiple of {rate} frames in {rate}..={}", self.max_frames());
        }
        Ok(frames / rate)
    }

    /// Samples token sequences, one per seed.
    pub fn sample(
        &self,
        text: &str,
        length_frames: Option<usize>,
        config: &SampleConfig,
        count: usize,
    ) -> anyhow::Result<Vec<Sampled>> {
        if text.trim().is_empty() {
            bail!("the text is empty; say what the motion should show, for example --text \"a person walks forward\"");
        }
        let length = length_frames.map(|f| self.length_tokens(f)).transpose()?;
        let device = backend::device();
        let schedule = self.diffusion.log_schedule(&device);
        let request = SampleRequest { text: text.to_owned(), length, known: Vec::new() };
        // One call per sample, each with its own seed, so sample i does not depend on --count.
        (0..count)
            .map(|i| {
                let config = SampleConfig { seed: config.seed + i as u64, ..config.clone() };
                let mut out =
                    sample(&self.diffusion.model, &schedule, std::slice::from_ref(&request), &config, &device)?;
                Ok(out.remove(0))
            })
            .collect()
    }

    /// De-normalised features of a token sequence.
    pub fn decode(&self, tokens: &[u32]) -> anyhow::Result<Features> {
        if tokens.is_empty() {
            bail!("the sampled motion has no token");
        }
        let ids: Vec<usize> = tokens.iter().map(|&t| t as usize).collect();
        Ok(self.vq.decode_motions(&[ids], &backend::device())?.remove(0))
    }

    /// Which schedule the model was trained with.
    pub fn schedule_name(&self) -> &'static str {
        if self.diffusion.priorities.is_some() { "per-code" } else { "uniform" }
    }
}

/// A VQ-VAE run given as `--model` gets a message that says what to pass (a diffusion run), before loading it as
/// one fails on a missing field. Runs with a manifest say their kind; older ones are told by their config.
fn refuse_vq_run(model_dir: &Path) -> anyhow::Result<()> {
    let Ok(run) = RunDir::open(model_dir) else { return Ok(()) };
    let is_vq = match run.kind() {
        Some(kind) => kind == "vq",
        None => !model_dir.join("vocabulary.json").exists() && run.config::<m2dm_vq::train::VqTrainConfig>().is_ok(),
    };
    if is_vq {
        bail!(
            "{} is a VQ-VAE run (from `m2dm train vq`); --model takes a diffusion run (from `m2dm train diffusion \
             --vq {}`), which holds its VQ-VAE in vq/",
            model_dir.display(),
            model_dir.display()
        );
    }
    Ok(())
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
    generator: &Generator,
    sampled: &Sampled,
    params: &Params<'_>,
    dir: &Path,
    render_files: bool,
) -> anyhow::Result<usize> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let features = generator.decode(&sampled.tokens)?;
    let layout = generator.vq.config.dataset.layout();
    let joints = recover_from_ric(&features, &layout)?;
    let frames = features.frames();
    let a = features.into_array();
    npy::write_f32(&dir.join("features.npy"), &a.shape, &a.data)?;
    let j = joints.clone().into_array();
    npy::write_f32(&dir.join("joints.npy"), &j.shape, &j.data)?;
    let tokens = Tokens {
        codebook_size: generator.vq.model.codebook_size(),
        pad_id: generator.vq.model.codebook_size(),
        tokens: &sampled.tokens,
        ids: &sampled.ids,
    };
    npy::write_atomic(&dir.join("tokens.json"), serde_json::to_string_pretty(&tokens)?.as_bytes())?;
    let params = Params { frames, ..*params };
    npy::write_atomic(&dir.join("params.json"), serde_json::to_string_pretty(&params)?.as_bytes())?;
    if render_files {
        let fps = f64::from(layout.fps);
        bvh::write_bvh(&dir.join("motion.bvh"), &joints, &bvh::BvhOptions { fps, units: bvh::Units::Metres })?;
        let options = render::RenderOptions { fps, title: Some(params.text.to_owned()), ..Default::default() };
        render::render_gif(&dir.join("motion.gif"), &joints, &options)?;
    }
    Ok(frames)
}

/// Run `m2dm generate`.
pub fn run(args: GenerateArgs) -> anyhow::Result<ExitCode> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    check_output_dir(&args.out, args.force)?;
    let started = Instant::now();
    let generator = Generator::load(&model_dir(args.model.as_deref())?)?;
    let config = SampleConfig {
        steps: args.steps,
        guidance: args.guidance,
        truncation: args.truncation,
        temperature: args.temperature,
        seed: args.seed,
    };
    let diffusion_steps = generator.diffusion.schedule.steps();
    config.validate(diffusion_steps)?;
    let model = generator.model_dir.display().to_string();
    let text_encoder = generator.diffusion.config.text_encoder.to_string();
    // Each sample is written and reported as soon as it is drawn, so an interrupt keeps what is done.
    let mut sampled_in = 0.0;
    for i in 0..args.count {
        let t = Instant::now();
        let config = SampleConfig { seed: args.seed + i as u64, ..config.clone() };
        let sampled = generator.sample(&args.text, args.length, &config, 1)?.remove(0);
        sampled_in += t.elapsed().as_secs_f64();
        let dir = if args.count == 1 { args.out.clone() } else { args.out.join(format!("{i:03}")) };
        let params = Params {
            generator: GENERATOR,
            text: &args.text,
            seed: config.seed,
            steps: config.steps.unwrap_or(diffusion_steps),
            diffusion_steps,
            guidance: args.guidance,
            truncation: args.truncation,
            temperature: args.temperature,
            length_frames: args.length,
            frames: 0,
            schedule: generator.schedule_name(),
            text_encoder: &text_encoder,
            model: &model,
            backend: backend::NAME,
        };
        let frames = write_sample(&generator, &sampled, &params, &dir, !args.no_render)?;
        eprintln!("{}: {} tokens, {frames} frames -> {}", i, sampled.tokens.len(), dir.display());
    }
    eprintln!(
        "sampled {} motion(s) in {sampled_in:.1} s, total {:.1} s ({} backend, {})",
        args.count,
        started.elapsed().as_secs_f64(),
        backend::NAME,
        <Backend as burn::tensor::backend::Backend>::name(&backend::device())
    );
    Ok(ExitCode::SUCCESS)
}
