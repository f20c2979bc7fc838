//! `m2dm bench ...`: timings of the models on this machine, as JSON on stdout.
//!
//! Build with `--release`: generic burn code is compiled into the binary, and a debug build times
//! unoptimised code.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use m2dm_core::DatasetKind;
use m2dm_core::dataset::{MotionDataset, Split};
use m2dm_core::timing::{Timing, peak_rss_mib, reset_peak_rss};
use m2dm_diffusion::bench::{ParamCount, bench_config, captions, sample_latency, untrained as untrained_diffusion};
use m2dm_diffusion::sample::{SampleConfig, SampleRequest};
use m2dm_diffusion::train::DiffusionTrainConfig;
use m2dm_vq::VqVaeConfig;
use m2dm_vq::bench::{synthetic_dataset, tokenize_throughput, train_step, untrained};
use m2dm_vq::train::load_run;
use serde_json::json;

use crate::backend::{self, Backend, TrainBackend};
use crate::cli::loading::load_split;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The VQ-VAE: the training step (forward, loss, backward, Adam update) on a random batch,
    /// and tokenising throughput (what `m2dm tokenize` runs) on a dataset or an in-memory
    /// synthetic set.
    Vq(BenchVqArgs),
    /// The diffusion model: sampling latency (what `m2dm generate` runs) for a batch and a number of
    /// reverse steps, and the training step (forward noise, text encoder and denoiser, VLB + aux loss,
    /// backward, Adam update) on random token batches. Fresh weights: the speed does not depend on them.
    Diffusion(BenchDiffusionArgs),
}

/// Model sizes to time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BenchPreset {
    /// The tiny model (width 64, 2 + 2 layers, 256 codes).
    Tiny,
    /// The paper's model for HumanML3D (4 + 4 layers, width 512, 8192 codes).
    #[value(alias = "paper")]
    Humanml3d,
}

/// Arguments of `m2dm bench vq`.
#[derive(Debug, Args)]
pub struct BenchVqArgs {
    /// Model sizes.
    #[arg(long, value_enum, default_value = "tiny")]
    pub preset: BenchPreset,
    /// Crops per training batch.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Frames per crop (a multiple of 4).
    #[arg(long, default_value_t = 64)]
    pub frames: usize,
    /// Timed training steps.
    #[arg(long, default_value_t = 10)]
    pub iters: usize,
    /// Untimed training steps first (the first also draws the lazy parameters).
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Tokenise every split of this dataset directory [default: an in-memory synthetic set].
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Clips of the in-memory synthetic set (without --data).
    #[arg(long, default_value_t = 200)]
    pub clips: usize,
    /// Tokenise with this trained VQ-VAE run instead of the preset's untrained weights (the speed
    /// does not depend on them; the run's sizes replace the preset's for tokenising).
    #[arg(long)]
    pub vq: Option<PathBuf>,
    /// Items encoded at a time when tokenising (as `m2dm tokenize --batch`).
    #[arg(long, default_value_t = 64)]
    pub tokenize_batch: usize,
    /// Time the training step only.
    #[arg(long)]
    pub no_tokenize: bool,
    /// Seed of the weights and of the random batch.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Diffusion model sizes to time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DiffusionPreset {
    /// The tiny model (denoiser width 64, 2 layers; word encoder width 64), 256 codes by default.
    Tiny,
    /// The paper's model (denoiser 12 layers, 8 heads, width 512; word encoder width 512), 8192 codes by
    /// default.
    #[value(alias = "humanml3d")]
    Paper,
}

/// Arguments of `m2dm bench diffusion`.
#[derive(Debug, Args)]
pub struct BenchDiffusionArgs {
    /// Model sizes.
    #[arg(long, value_enum, default_value = "tiny")]
    pub preset: DiffusionPreset,
    /// Codebook size K [default: 256 for tiny, 8192 for paper].
    #[arg(long)]
    pub codes: Option<usize>,
    /// Motions sampled per call.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Reverse diffusion steps S per call (1..=T, T = 100).
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Classifier-free guidance scale when sampling (1: none; otherwise two denoiser passes per step).
    #[arg(long, default_value_t = 1.0)]
    pub guidance: f32,
    /// Timed sampling calls, and timed training steps.
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Untimed calls and steps first (the first also draws the lazy parameters).
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Sequences per training batch.
    #[arg(long, default_value_t = 32)]
    pub train_batch: usize,
    /// Time sampling only.
    #[arg(long)]
    pub no_train: bool,
    /// Time the training step only.
    #[arg(long)]
    pub no_sample: bool,
    /// Seed of the weights, the batches and the sampler.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Run a `bench` command.
pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCommand::Vq(args) => bench_vq(args),
        BenchCommand::Diffusion(args) => bench_diffusion(args),
    }
}

fn bench_vq(args: BenchVqArgs) -> anyhow::Result<ExitCode> {
    if args.batch == 0 || args.frames == 0 || args.iters == 0 {
        bail!("--batch, --frames and --iters must be at least 1");
    }
    if args.tokenize_batch == 0 {
        bail!("--tokenize-batch must be at least 1");
    }
    let (model, preset) = match args.preset {
        BenchPreset::Tiny => (VqVaeConfig::tiny(DatasetKind::HumanMl3d.layout().dim()), "tiny"),
        BenchPreset::Humanml3d => (VqVaeConfig::humanml3d(), "humanml3d"),
    };
    if !args.frames.is_multiple_of(model.down_rate) {
        bail!("--frames {} is not a multiple of the downsampling rate {}", args.frames, model.down_rate);
    }
    let device = backend::device();
    eprintln!(
        "timing the {preset} VQ-VAE training step at [{}, {}, {}] on {}: {} warm-up + {} timed steps",
        args.batch,
        args.frames,
        model.feature_dim,
        backend::NAME,
        args.warmup,
        args.iters
    );
    let step = train_step::<TrainBackend>(&model, args.batch, args.frames, args.warmup, args.iters, args.seed, &device)
        .context("training-step benchmark failed")?;
    let peak_after_step = peak_rss_mib();
    eprintln!(
        "train step: median {:.4} s, {:.2} steps/s ({} parameters)",
        step.step.median_s, step.step.per_second, step.params
    );
    let tokenize = if args.no_tokenize { None } else { Some(bench_tokenize(&args, &model, &device)?) };
    let report = json!({
        "bench": "vq",
        "backend": backend::NAME,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "preset": preset,
        "train_step": {
            "batch": step.batch,
            "frames": step.frames,
            "params": step.params,
            "warmup": step.warmup,
            "iters": step.step.iters,
            "median_s": step.step.median_s,
            "mean_s": step.step.mean_s,
            "min_s": step.step.min_s,
            "max_s": step.step.max_s,
            "steps_per_s": step.step.per_second,
            "last_loss": step.last_loss,
            "peak_rss_mib": peak_after_step,
        },
        "tokenize": tokenize,
        "peak_rss_mib": peak_rss_mib(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

fn bench_tokenize(
    args: &BenchVqArgs,
    model: &VqVaeConfig,
    device: &burn::tensor::Device<Backend>,
) -> anyhow::Result<serde_json::Value> {
    let trained = args.vq.as_ref().map(|run| load_run::<Backend>(run, device)).transpose()?;
    let kind = trained.as_ref().map_or(DatasetKind::HumanMl3d, |vq| vq.config.dataset);
    let (source, splits): (String, Vec<(&str, MotionDataset)>) = match &args.data {
        Some(dir) => {
            let mut splits = Vec::new();
            for split in Split::ALL {
                splits.push((split.name(), load_split(dir, kind, split)?));
            }
            (dir.display().to_string(), splits)
        }
        None => {
            if kind != DatasetKind::HumanMl3d {
                bail!("the synthetic set is in the HumanML3D layout; give a {kind} dataset with --data");
            }
            if args.clips == 0 {
                bail!("--clips must be at least 1");
            }
            let data = synthetic_dataset(args.clips, args.seed).context("cannot generate the synthetic set")?;
            (format!("synthetic ({} clips in memory)", args.clips), vec![("all", data)])
        }
    };
    let vq = match trained {
        Some(vq) => vq,
        None => untrained::<Backend>(model, splits[0].1.stats().clone(), device)?,
    };
    let refs: Vec<(&str, &MotionDataset)> = splits.iter().map(|(name, data)| (*name, data)).collect();
    eprintln!("tokenising {} items from {source}", refs.iter().map(|(_, d)| d.len()).sum::<usize>());
    let bench = tokenize_throughput(&vq, &refs, args.tokenize_batch, device).context("tokenising benchmark failed")?;
    eprintln!(
        "tokenise: {} items ({} clips) in {:.2} s, {:.1} clips/s, {:.0} tokens/s",
        bench.items, bench.clips, bench.seconds, bench.clips_per_s, bench.tokens_per_s
    );
    let mut value = serde_json::to_value(&bench)?;
    if let Some(obj) = value.as_object_mut() {
        obj.insert("source".into(), source.into());
        obj.insert("vq_run".into(), args.vq.as_ref().map(|p| p.display().to_string()).into());
        obj.insert("peak_rss_mib".into(), peak_rss_mib().into());
    }
    Ok(value)
}

/// A timing as JSON, with its rate under the name `rate`.
fn timing_json(t: &Timing, rate: &str) -> serde_json::Value {
    json!({
        "iters": t.iters,
        "median_s": t.median_s,
        "mean_s": t.mean_s,
        "min_s": t.min_s,
        "max_s": t.max_s,
        rate: t.per_second,
    })
}

fn bench_diffusion(args: BenchDiffusionArgs) -> anyhow::Result<ExitCode> {
    if args.batch == 0 || args.train_batch == 0 || args.iters == 0 {
        bail!("--batch, --train-batch and --iters must be at least 1");
    }
    if args.no_sample && args.no_train {
        bail!("--no-sample and --no-train leave nothing to time");
    }
    let (mut config, preset, default_codes) = match args.preset {
        DiffusionPreset::Tiny => (DiffusionTrainConfig::tiny(), "tiny", 256),
        DiffusionPreset::Paper => (DiffusionTrainConfig::paper(), "paper", 8192),
    };
    config.seed = args.seed;
    let codes = args.codes.unwrap_or(default_codes);
    if codes == 0 {
        bail!("--codes must be at least 1");
    }
    let diffusion_steps = config.schedule.steps;
    if !(1..=diffusion_steps).contains(&args.steps) {
        bail!("--steps {} is outside 1..={diffusion_steps} (the schedule's T)", args.steps);
    }
    if !(args.guidance.is_finite() && args.guidance >= 0.0) {
        bail!("--guidance {} must be finite and at least 0", args.guidance);
    }
    let (config, vocabulary) = bench_config(config, codes).context("bad benchmark model")?;
    let device = backend::device();
    let max_tokens = config.model.denoiser.max_tokens;
    let params = ParamCount::of(&config.model.init::<Backend>(vocabulary.clone(), &device)?);
    eprintln!(
        "the {preset} diffusion model on {}: {codes} codes, {max_tokens} tokens, T = {diffusion_steps}, {} parameters",
        backend::NAME,
        params.total
    );
    let mut peaks = vec![peak_rss_mib()];

    let sample = if args.no_sample {
        None
    } else {
        let peak_reset = reset_peak_rss();
        let trained = untrained_diffusion::<Backend>(config.clone(), codes, &device)?;
        let schedule = trained.log_schedule(&device);
        let requests: Vec<SampleRequest> = captions(args.batch).into_iter().map(SampleRequest::new).collect();
        let sample_config = SampleConfig {
            steps: Some(args.steps),
            guidance: args.guidance,
            seed: args.seed,
            ..SampleConfig::default()
        };
        eprintln!(
            "sampling {} motions with {} of {diffusion_steps} steps, guidance {}: {} warm-up + {} timed calls",
            args.batch, args.steps, args.guidance, args.warmup, args.iters
        );
        let bench =
            sample_latency(&trained.model, &schedule, &requests, &sample_config, args.warmup, args.iters, &device)
                .context("sampling benchmark failed")?;
        let peak = peak_rss_mib();
        peaks.push(peak);
        eprintln!(
            "sample: median {:.4} s per call, {:.4} s per motion ({:.2} motions/s); the first call (packing the weights) {:.4} s",
            bench.per_call.median_s, bench.per_motion.median_s, bench.per_motion.per_second, bench.first_call_s
        );
        Some(json!({
            "batch": bench.batch,
            "steps": bench.steps,
            "guidance": bench.guidance,
            "warmup": bench.warmup,
            "iters": bench.per_call.iters,
            "first_call_s": bench.first_call_s,
            "per_call": timing_json(&bench.per_call, "calls_per_s"),
            "per_motion": timing_json(&bench.per_motion, "motions_per_s"),
            "mean_tokens": bench.mean_tokens,
            "peak_rss_mib": peak,
            "peak_rss_of_this_part_only": peak_reset,
        }))
    };

    let train = if args.no_train {
        None
    } else {
        let peak_reset = reset_peak_rss();
        eprintln!(
            "timing the training step at batch {} × {max_tokens} tokens: {} warm-up + {} timed steps",
            args.train_batch, args.warmup, args.iters
        );
        let bench = m2dm_diffusion::bench::train_step::<TrainBackend>(
            &config,
            &vocabulary,
            args.train_batch,
            args.warmup,
            args.iters,
            &device,
        )
        .context("training-step benchmark failed")?;
        let peak = peak_rss_mib();
        peaks.push(peak);
        eprintln!("train step: median {:.4} s, {:.3} steps/s", bench.step.median_s, bench.step.per_second);
        Some(json!({
            "batch": bench.batch,
            "tokens": bench.tokens,
            "warmup": bench.warmup,
            "iters": bench.step.iters,
            "median_s": bench.step.median_s,
            "mean_s": bench.step.mean_s,
            "min_s": bench.step.min_s,
            "max_s": bench.step.max_s,
            "steps_per_s": bench.step.per_second,
            "last_loss": bench.last_loss,
            "peak_rss_mib": peak,
            "peak_rss_of_this_part_only": peak_reset,
        }))
    };
    let peak = peaks.into_iter().flatten().fold(None, |acc: Option<f64>, p| Some(acc.map_or(p, |a| a.max(p))));
    let report = json!({
        "bench": "diffusion",
        "backend": backend::NAME,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "preset": preset,
        "codes": codes,
        "max_tokens": max_tokens,
        "diffusion_steps": diffusion_steps,
        "params": params,
        "sample": sample,
        "train_step": train,
        "peak_rss_mib": peak,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}
