//! What every training command shares: the flags of a run (`--config --steps --seed --resume --print-config`,
//! [`RunArgs`]) and opening its run directory, new or resumed, through [`m2dm_pipeline::training`].

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;
use m2dm_core::run::RunDir;
use m2dm_pipeline::training::{RunInputs, TrainConfig, config_of};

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

impl RunArgs {
    /// The config of a new run: `--config`'s file, else `preset()`, then `--steps` and `--seed`.
    pub(crate) fn config<C: TrainConfig>(&self, preset: impl FnOnce() -> C) -> anyhow::Result<C> {
        Ok(config_of(self.config.as_deref(), preset, self.steps, self.seed)?)
    }
}

/// `--devices` of the trainers that train data-parallel (`train vq`, `train diffusion`).
#[derive(Debug, Args)]
pub struct DeviceArgs {
    /// Train data-parallel: a count N (N workers on the backend's default device: the CPU, or the default GPU with
    /// wgpu, where two workers check the path on one GPU) or, with wgpu, a comma list of GPU indices (0,1,2,3: one
    /// worker per GPU). Each worker takes an equal share of every batch (the batch size must split evenly), and
    /// the model is the one a single worker trains, to float rounding; worker 0 writes the run. Needs a build with
    /// `--features collective`.
    #[arg(long, value_name = "N|GPU,GPU,...", default_value = "1")]
    pub devices: crate::backend::DeviceSpec,
}

impl DeviceArgs {
    /// That this build can train on the workers, and that a batch of `batch` items splits evenly over them:
    /// checked before a new run is created.
    pub(crate) fn check(&self, batch: usize) -> anyhow::Result<()> {
        m2dm_core::run::parallel::check_available(self.devices.workers())?;
        let bad = m2dm_core::run::Shard::new(0, self.devices.workers())?.check_batch("batch_size", batch);
        bad.map_err(|bad| anyhow::anyhow!("`{}` {} (--devices)", bad.field, bad.reason))
    }

    /// The devices of the workers, and a note when dropout makes several workers in one process irreproducible.
    pub(crate) fn devices(&self, dropouts: &[(&str, f64)]) -> Vec<crate::backend::Device> {
        let devices = self.devices.devices();
        if devices.len() > 1 {
            for (field, p) in dropouts.iter().filter(|(_, p)| *p > 0.0) {
                eprintln!(
                    "note: {field} = {p} with {} workers in one process: they share the backend's random generator, \
                     so the dropout masks, and the model, vary from run to run",
                    devices.len()
                );
            }
        }
        devices
    }
}

/// Prints a training command's JSON summary on stdout (nothing for `null`: `--print-config` printed the config).
pub(crate) fn print_summary(summary: serde_json::Value) -> ExitCode {
    if !summary.is_null() {
        println!("{summary}");
    }
    ExitCode::SUCCESS
}

/// The config and run directory of a training command. With `--resume`, `out` is reopened with the config saved in
/// it (see [`RunInputs::resume`]); otherwise `make` builds the config, which `--print-config` prints (then `None`:
/// nothing to train), and a new run directory is created with it.
pub(crate) fn open_run<C: TrainConfig>(
    out: &Path,
    args: &RunArgs,
    inputs: impl FnOnce() -> anyhow::Result<RunInputs>,
    make: impl FnOnce() -> anyhow::Result<C>,
) -> anyhow::Result<Option<(C, RunDir)>> {
    if args.resume {
        let run = inputs()?.resume(out)?;
        let config: C = run.config()?;
        return Ok(Some((config, run)));
    }
    let config = make()?;
    if args.print_config {
        println!("{}", serde_json::to_string_pretty(&config)?);
        return Ok(None);
    }
    let run = inputs()?.start(out, &serde_json::to_string_pretty(&config)?)?;
    Ok(Some((config, run)))
}
