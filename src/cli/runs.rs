//! What every training command shares: the flags of a run (`--config --steps --seed --resume --print-config`,
//! [`RunArgs`]), its config (a JSON file or a preset, then the overrides), the inputs whose fingerprints `--resume`
//! checks ([`RunInputs`]), and opening the run directory, new or resumed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use m2dm_core::run::RunDir;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// The flags of every training command, flattened into its arguments.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// A JSON training config (print a complete one with --print-config); fields it leaves out take the preset's
    /// values.
    #[arg(long, conflicts_with = "resume")]
    pub config: Option<PathBuf>,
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

/// A training config the common flags read and override.
pub(crate) trait TrainConfig: Serialize + DeserializeOwned {
    /// What it is, in words, for "FILE is not a valid ...".
    const WHAT: &'static str;
    /// Sets the number of optimisation steps.
    fn set_steps(&mut self, steps: u64);
    /// Sets the seed.
    fn set_seed(&mut self, seed: u64);
}

macro_rules! train_config {
    ($($config:ty => $what:literal),* $(,)?) => {$(
        impl TrainConfig for $config {
            const WHAT: &'static str = $what;
            fn set_steps(&mut self, steps: u64) {
                self.steps = steps;
            }
            fn set_seed(&mut self, seed: u64) {
                self.seed = seed;
            }
        }
    )*};
}

train_config! {
    m2dm_vq::train::VqTrainConfig => "VQ training config",
    m2dm_diffusion::train::DiffusionTrainConfig => "diffusion training config",
    m2dm_eval::evaluator::train::EvaluatorTrainConfig => "evaluator training config",
    m2dm_priority::dynamic::DynamicConfig => "dynamic priority config",
}

impl RunArgs {
    /// The config of a new run: `--config`'s file, else `preset()`, then `--steps` and `--seed`.
    pub(crate) fn config<C: TrainConfig>(&self, preset: impl FnOnce() -> C) -> anyhow::Result<C> {
        let mut config = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
                serde_json::from_str(&text).with_context(|| format!("{} is not a valid {}", path.display(), C::WHAT))?
            }
            None => preset(),
        };
        if let Some(steps) = self.steps {
            config.set_steps(steps);
        }
        if let Some(seed) = self.seed {
            config.set_seed(seed);
        }
        Ok(config)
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

/// The config and run directory of a training command. With `--resume`, `out` is reopened with the config saved in
/// it (see [`resume_run`]); otherwise `make` builds the config, which `--print-config` prints (then `None`:
/// nothing to train), and a new run directory is created with it.
pub(crate) fn open_run<C: Serialize + DeserializeOwned>(
    out: &Path,
    args: &RunArgs,
    inputs: impl FnOnce() -> anyhow::Result<RunInputs>,
    make: impl FnOnce() -> anyhow::Result<C>,
) -> anyhow::Result<Option<(C, RunDir)>> {
    if args.resume {
        let run = resume_run(out, &inputs()?)?;
        let config: C = run.config()?;
        return Ok(Some((config, run)));
    }
    let config = make()?;
    if args.print_config {
        println!("{}", serde_json::to_string_pretty(&config)?);
        return Ok(None);
    }
    let run = start_run(out, &serde_json::to_string_pretty(&config)?, &inputs()?)?;
    Ok(Some((config, run)))
}
