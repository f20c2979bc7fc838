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
use m2dm_vq::VqVaeConfig;
use m2dm_vq::bench::{synthetic_dataset, tokenize_throughput, train_step, untrained};
use m2dm_vq::train::load_run;
use serde_json::json;

use crate::backend::{self, Backend, TrainBackend};
use crate::cli::train::load_split;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The VQ-VAE: the training step (forward, loss, backward, Adam update) on a random batch,
    /// and tokenising throughput (what `m2dm tokenize` runs) on a dataset or an in-memory
    /// synthetic set.
    Vq(BenchVqArgs),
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

/// Run a `bench` command.
pub fn run(cmd: BenchCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCommand::Vq(args) => bench_vq(args),
    }
}

/// Peak resident memory of this process so far, in MiB (`VmHWM` of `/proc/self/status`; Linux only).
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.trim_start_matches("VmHWM:").trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kib / 1024.0)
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
