//! `m2dm train ...`: the training commands.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use m2dm_core::DatasetKind;
use m2dm_core::dataset::{LoadReport, MotionDataset, Split};
use m2dm_core::run::RunDir;
use m2dm_vq::train::{VqTrainConfig, train};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::backend::{self, TrainBackend};
use crate::progress::Bar;

/// Training commands.
#[derive(Debug, Subcommand)]
pub enum TrainCommand {
    /// Train the VQ-VAE motion tokenizer (paper §3.1) on a dataset directory.
    Vq(TrainVqArgs),
    /// Train the text-conditioned discrete diffusion model (paper §3.2) on the tokens of a VQ-VAE run.
    Diffusion(crate::cli::train_diffusion::TrainDiffusionArgs),
    /// Train Guo et al.'s text–motion evaluator (the embeddings of `m2dm eval`) contrastively on a dataset.
    Evaluator(crate::cli::train_evaluator::TrainEvaluatorArgs),
}

/// Model and optimiser presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// A small model that trains on a CPU in minutes (tests, the demo).
    Tiny,
    /// The paper's sizes (4 layers, width 512, 8192 codes); for a GPU (`--features wgpu`).
    Paper,
}

/// Arguments of `m2dm train vq`.
#[derive(Debug, Args)]
pub struct TrainVqArgs {
    /// Dataset directory in the HumanML3D layout (train and val splits are used).
    #[arg(long)]
    pub data: PathBuf,
    /// Run directory: config.json, log.jsonl, checkpoints, the final model.mpk.
    #[arg(long)]
    pub out: PathBuf,
    /// A JSON training config (print a complete one with --print-config). Missing fields take
    /// the tiny preset's values, except `model`, which must be complete.
    #[arg(long, conflicts_with = "resume")]
    pub config: Option<PathBuf>,
    /// Preset used when no --config is given.
    #[arg(long, value_enum, default_value = "tiny", conflicts_with = "resume")]
    pub preset: Preset,
    /// Dataset convention (with --preset).
    #[arg(long, default_value = "humanml3d", conflicts_with = "resume")]
    pub kind: DatasetKind,
    /// Override the number of optimisation steps.
    #[arg(long, conflicts_with = "resume")]
    pub steps: Option<u64>,
    /// Override the seed.
    #[arg(long, conflicts_with = "resume")]
    pub seed: Option<u64>,
    /// Continue the run in --out from its last checkpoint, with its saved config.
    #[arg(long)]
    pub resume: bool,
    /// Print the config this command would use, as JSON, and exit.
    #[arg(long)]
    pub print_config: bool,
}

/// Run a `train` command.
pub fn run(cmd: TrainCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        TrainCommand::Vq(args) => train_vq(args),
        TrainCommand::Diffusion(args) => crate::cli::train_diffusion::run(args),
        TrainCommand::Evaluator(args) => crate::cli::train_evaluator::run(args),
    }
}

fn vq_config(args: &TrainVqArgs) -> anyhow::Result<VqTrainConfig> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{} is not a valid VQ training config", path.display()))?
        }
        None => match args.preset {
            Preset::Tiny => VqTrainConfig {
                model: m2dm_vq::VqVaeConfig::tiny(args.kind.layout().dim()),
                dataset: args.kind,
                ..VqTrainConfig::tiny()
            },
            Preset::Paper => VqTrainConfig::paper(args.kind),
        },
    };
    if let Some(steps) = args.steps {
        config.steps = steps;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    config.validate().context("invalid VQ training config")?;
    Ok(config)
}

/// Load one split, saying on stderr what the loader skipped.
pub fn load_split(dir: &Path, kind: DatasetKind, split: Split) -> anyhow::Result<MotionDataset> {
    let data = m2dm_pipeline::data::load_split(dir, kind, split)?;
    warn_skipped(split, data.report());
    Ok(data)
}

fn warn_skipped(split: Split, report: &LoadReport) {
    if !report.skipped.is_empty() {
        eprintln!(
            "warning: skipped {} bad clip(s) of the {split} split (run `m2dm data check` for details)",
            report.skipped.len()
        );
    }
}

/// Prints a training command's JSON summary on stdout (nothing for `null`: `--print-config` printed the config).
pub(crate) fn print_summary(summary: serde_json::Value) -> ExitCode {
    if !summary.is_null() {
        println!("{summary}");
    }
    ExitCode::SUCCESS
}

/// What a training command's run is: its kind in the manifest, and the fingerprints of its inputs, which
/// `--resume` must find unchanged.
pub(crate) struct RunInputs {
    /// The manifest's kind (`vq`, `diffusion`, `evaluator`, `priority-dynamic`).
    pub kind: &'static str,
    /// The kind in words, for "is a ... run, not {what}".
    pub what: &'static str,
    /// Fingerprints by name (`data/Mean.npy`, `vq-run/model.mpk`, ...).
    pub inputs: BTreeMap<String, String>,
}

/// The fingerprints of what a run takes from the dataset in `data` (statistics and splits).
pub(crate) fn data_inputs(data: &Path) -> anyhow::Result<BTreeMap<String, String>> {
    m2dm_core::dataset::fingerprints(data).with_context(|| format!("cannot read the dataset {}", data.display()))
}

/// The fingerprints of what a run takes from the VQ-VAE run `vq`, under `vq-run/NAME`: its config, model and
/// statistics, and the token files of the splits, when they exist.
pub(crate) fn vq_run_inputs(vq: &Path) -> anyhow::Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    for name in ["config.json", "model.mpk", "Mean.npy", "Std.npy", "tokens/train.jsonl", "tokens/val.jsonl"] {
        let path = vq.join(name);
        if path.is_file() {
            out.insert(format!("vq-run/{name}"), m2dm_core::fingerprint::of_file(&path)?);
        }
    }
    Ok(out)
}

/// Start a run of `inputs.kind` in `out` with `config_json` (a new or empty directory only).
pub(crate) fn start_run(out: &Path, config_json: &str, inputs: &RunInputs) -> anyhow::Result<RunDir> {
    Ok(RunDir::start(out, inputs.kind, config_json, inputs.inputs.clone())?)
}

/// Reopen the run in `out` for `--resume`: it must be of `inputs.kind`, and its config and inputs must be those it
/// was started with.
pub(crate) fn resume_run(out: &Path, inputs: &RunInputs) -> anyhow::Result<RunDir> {
    let run = RunDir::resume(out)?;
    run.expect_kind(inputs.kind, inputs.what)?;
    run.verify_inputs(&inputs.inputs, "pass the --data (and --vq) the run was started with, or start a new run")?;
    Ok(run)
}

/// The config and run directory of a training command. With `resume`, `out` is reopened with the config saved in
/// it (see [`resume_run`]); otherwise `make` builds the config, which `print_config` prints (then `None`:
/// nothing to train), and a new run directory is created with it.
pub(crate) fn open_run<C: Serialize + DeserializeOwned>(
    out: &Path,
    resume: bool,
    print_config: bool,
    inputs: impl FnOnce() -> anyhow::Result<RunInputs>,
    make: impl FnOnce() -> anyhow::Result<C>,
) -> anyhow::Result<Option<(C, RunDir)>> {
    if resume {
        let run = resume_run(out, &inputs()?)?;
        let config: C = run.config()?;
        return Ok(Some((config, run)));
    }
    let config = make()?;
    if print_config {
        println!("{}", serde_json::to_string_pretty(&config)?);
        return Ok(None);
    }
    let run = start_run(out, &serde_json::to_string_pretty(&config)?, &inputs()?)?;
    Ok(Some((config, run)))
}

fn train_vq(args: TrainVqArgs) -> anyhow::Result<ExitCode> {
    Ok(print_summary(train_vq_run(&args)?))
}

/// `m2dm train vq` without the printing: the summary as JSON (`null` after `--print-config`).
pub(crate) fn train_vq_run(args: &TrainVqArgs) -> anyhow::Result<serde_json::Value> {
    let inputs = || Ok(RunInputs { kind: "vq", what: "a VQ-VAE run", inputs: data_inputs(&args.data)? });
    let Some((config, run)) =
        open_run::<VqTrainConfig>(&args.out, args.resume, args.print_config, inputs, || vq_config(args))?
    else {
        return Ok(serde_json::Value::Null);
    };
    let train_data = load_split(&args.data, config.dataset, Split::Train)?;
    let val_data = load_split(&args.data, config.dataset, Split::Val)?;
    eprintln!(
        "training the VQ-VAE on {} items ({} validation) with the {} backend; run: {}",
        train_data.len(),
        val_data.len(),
        backend::NAME,
        args.out.display()
    );
    let device = backend::device();
    let summary = train::<TrainBackend>(&config, &run, &train_data, &val_data, &device, &mut Bar::new(), None)?;
    let v = summary.validation;
    eprintln!(
        "done: {} steps ({} new) in {:.0} s; validation MPJPE {:.1} mm, reconstruction {:.4}, codes used {}/{}, perplexity {:.1}",
        summary.steps,
        summary.new_steps,
        summary.seconds,
        v.mpjpe_mm,
        v.reconstruction,
        v.codes_used,
        config.model.codebook_size,
        v.perplexity
    );
    Ok(serde_json::to_value(&summary)?)
}
