//! `m2dm train ...`: the training commands, one module per model. What they share (the run flags, opening the
//! run directory) is in [`crate::cli::runs`].

use std::process::ExitCode;

use clap::{Subcommand, ValueEnum};

pub mod diffusion;
pub mod evaluator;
pub mod vq;

/// Training commands.
#[derive(Debug, Subcommand)]
pub enum TrainCommand {
    /// Train the VQ-VAE motion tokenizer (paper §3.1) on a dataset directory.
    Vq(vq::TrainVqArgs),
    /// Train the text-conditioned discrete diffusion model (paper §3.2) on the tokens of a VQ-VAE run.
    Diffusion(diffusion::TrainDiffusionArgs),
    /// Train Guo et al.'s text–motion evaluator (the embeddings of `m2dm eval`) contrastively on a dataset.
    Evaluator(evaluator::TrainEvaluatorArgs),
}

/// Model and optimiser presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// A small model that trains on a CPU in minutes (tests, the demo).
    Tiny,
    /// The paper's settings (§4.1: its model sizes, batches, learning rates and schedules, each cited in the
    /// preset's documentation); for a GPU (`--features wgpu`).
    Paper,
}

/// Run a `train` command.
pub fn run(cmd: TrainCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        TrainCommand::Vq(args) => vq::run(args),
        TrainCommand::Diffusion(args) => diffusion::run(args),
        TrainCommand::Evaluator(args) => evaluator::run(args),
    }
}
