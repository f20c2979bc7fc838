//! `m2dm train vq`: the VQ-VAE motion tokenizer (paper §3.1) on a dataset directory.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use m2dm_core::DatasetKind;
use m2dm_pipeline::training::RunInputs;
use m2dm_vq::train::{VqTrainConfig, train_parallel};

use super::Preset;
use crate::backend::TrainBackend;
use crate::cli::loading::training_splits;
use crate::cli::runs::{DeviceArgs, RunArgs, open_run, print_summary};
use crate::progress::Bar;

/// Arguments of `m2dm train vq`. A `--config` must give the `model` whole; other fields it leaves out take the
/// tiny preset's values.
#[derive(Debug, Args)]
pub struct TrainVqArgs {
    /// Dataset directory in the HumanML3D layout (train and val splits are used).
    #[arg(long)]
    pub data: PathBuf,
    /// Run directory: config.json, log.jsonl, checkpoints, the final model.mpk.
    #[arg(long)]
    pub out: PathBuf,
    /// Preset used when no --config is given.
    #[arg(long, value_enum, default_value = "tiny", conflicts_with = "resume")]
    pub preset: Preset,
    /// Dataset convention (with --preset).
    #[arg(long, default_value = "humanml3d", conflicts_with = "resume")]
    pub kind: DatasetKind,
    /// The flags of every training run.
    #[command(flatten)]
    pub run: RunArgs,
    /// Data-parallel workers.
    #[command(flatten)]
    pub devices: DeviceArgs,
}

fn vq_config(args: &TrainVqArgs) -> anyhow::Result<VqTrainConfig> {
    let config = args.run.config(|| match args.preset {
        Preset::Tiny => VqTrainConfig {
            model: m2dm_vq::VqVaeConfig::tiny(args.kind.layout().dim()),
            dataset: args.kind,
            ..VqTrainConfig::tiny()
        },
        Preset::Paper => VqTrainConfig::paper(args.kind),
    })?;
    config.validate().context("invalid VQ training config")?;
    args.devices.check(config.batch_size)?;
    Ok(config)
}

/// Run `m2dm train vq`.
pub fn run(args: TrainVqArgs) -> anyhow::Result<ExitCode> {
    Ok(print_summary(train_vq_run(&args)?))
}

/// `m2dm train vq` without the printing: the summary as JSON (`null` after `--print-config`).
pub(crate) fn train_vq_run(args: &TrainVqArgs) -> anyhow::Result<serde_json::Value> {
    let inputs = || Ok(RunInputs::new("vq", "a VQ-VAE run", &args.data, None)?);
    let Some((config, run)) = open_run::<VqTrainConfig>(&args.out, &args.run, inputs, || vq_config(args))? else {
        return Ok(serde_json::Value::Null);
    };
    let (train_data, val_data) = training_splits(&args.data, config.dataset, "the VQ-VAE", &args.out)?;
    let devices = args.devices.devices(&[("model.dropout", config.model.dropout)]);
    let summary =
        train_parallel::<TrainBackend>(&config, &run, &train_data, &val_data, &devices, &mut Bar::new(), None)?;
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
    Ok(serde_json::to_value(summary)?)
}
