//! `m2dm train evaluator`: Guo et al.'s text–motion evaluator, trained contrastively on a dataset directory
//! (m2dm-eval's `evaluator::train`). Its embeddings score `m2dm eval`; numbers comparable with the literature
//! need the published weights instead (`--evaluator` pointed at their directory).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, ValueEnum};
use m2dm_core::DatasetKind;
use m2dm_eval::evaluator::train::{EvaluatorTrainConfig, WordVectors, train};
use m2dm_pipeline::training::RunInputs;

use crate::backend::{self, TrainBackend};
use crate::cli::loading::training_splits;
use crate::cli::runs::{RunArgs, open_run, print_summary};
use crate::progress::Bar;

/// Evaluator sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum EvaluatorPreset {
    /// Width 128 everywhere: trains on a CPU in minutes (the synthetic data).
    Small,
    /// Guo et al.'s published sizes (512-d embeddings, 1024-wide motion GRU); for a GPU.
    Paper,
}

/// Arguments of `m2dm train evaluator`.
#[derive(Debug, Args)]
pub struct TrainEvaluatorArgs {
    /// Dataset directory in the HumanML3D layout (train and val splits are used).
    #[arg(long)]
    pub data: PathBuf,
    /// Evaluator directory: config.json, words.json, Mean.npy/Std.npy, log.jsonl, checkpoints, model.mpk.
    #[arg(long)]
    pub out: PathBuf,
    /// Preset used when no --config is given.
    #[arg(long, value_enum, default_value = "small", conflicts_with = "resume")]
    pub preset: EvaluatorPreset,
    /// Dataset convention (with --preset).
    #[arg(long, default_value = "humanml3d", conflicts_with = "resume")]
    pub kind: DatasetKind,
    /// GloVe directory (our_vab_data.npy, our_vab_idx.pkl): fixed word vectors instead of learned ones;
    /// sets the word width to theirs.
    #[arg(long, conflicts_with = "resume")]
    pub glove: Option<PathBuf>,
    /// The flags of every training run.
    #[command(flatten)]
    pub run: RunArgs,
}

fn config(args: &TrainEvaluatorArgs) -> anyhow::Result<EvaluatorTrainConfig> {
    let mut config = args.run.config(|| match args.preset {
        EvaluatorPreset::Small => EvaluatorTrainConfig::small(args.kind),
        EvaluatorPreset::Paper => EvaluatorTrainConfig::paper(args.kind),
    })?;
    if let Some(dir) = &args.glove {
        let (_, _, width) =
            m2dm_eval::evaluator::import::read_glove(&dir.join("our_vab_data.npy"), &dir.join("our_vab_idx.pkl"))
                .context("cannot read the GloVe files")?;
        config.model.dim_word = width;
        config.word_vectors = WordVectors::Glove { dir: dir.clone() };
    }
    config.validate().context("invalid evaluator training config")?;
    Ok(config)
}

/// Run `m2dm train evaluator`.
pub fn run(args: TrainEvaluatorArgs) -> anyhow::Result<ExitCode> {
    Ok(print_summary(train_evaluator_run(&args)?))
}

/// `m2dm train evaluator` without the printing: the summary as JSON (`null` after `--print-config`).
pub(crate) fn train_evaluator_run(args: &TrainEvaluatorArgs) -> anyhow::Result<serde_json::Value> {
    let inputs = || Ok(RunInputs::new("evaluator", "an evaluator run", &args.data, None)?);
    let opened = open_run::<EvaluatorTrainConfig>(&args.out, &args.run, inputs, || config(args))?;
    let Some((config, run)) = opened else { return Ok(serde_json::Value::Null) };
    let (train_data, val_data) = training_splits(&args.data, config.dataset, "the evaluator", &args.out)?;
    let device = backend::device();
    let summary = train::<TrainBackend>(&config, &run, &train_data, &val_data, &device, &mut Bar::new(), None)?;
    let v = summary.validation;
    eprintln!(
        "done: {} steps ({} new) in {:.0} s; validation R-precision {:.3} / {:.3} / {:.3} (chance 1/32 = 0.031), \
         MM-Dist {:.3} on {} pairs",
        summary.steps,
        summary.new_steps,
        summary.seconds,
        v.r_precision[0],
        v.r_precision[1],
        v.r_precision[2],
        v.mm_dist,
        v.pairs
    );
    Ok(serde_json::to_value(summary)?)
}
