//! Command-line arguments and dispatch. Raw arguments are parsed by clap into the structs here and
//! handed to one function per command.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub mod ablation;
pub mod bench;
pub mod compose;
pub mod data;
pub mod demo;
pub mod eval;
pub mod generate;
pub mod loading;
pub mod metrics;
pub mod motion;
pub mod output;
pub mod paths;
pub mod priority;
pub mod runs;
pub mod sampling;
pub mod serve;
pub mod side_by_side;
pub mod tokenize;
pub mod train;
pub mod values;
pub mod vq;

/// m2dm: text to human motion with priority-centric discrete diffusion (M2DM, ICCV 2023).
#[derive(Debug, Parser)]
#[command(name = "m2dm", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Top-level commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Datasets: write the synthetic dataset, validate a dataset directory.
    #[command(subcommand)]
    Data(data::DataCommand),
    /// Motion conversions and export: features and joints, BVH, animated GIF.
    #[command(subcommand)]
    Motion(motion::MotionCommand),
    /// Metrics of precomputed embeddings: R-Precision, FID, MM-Dist, Diversity, MModality (JSON on stdout).
    Metrics(metrics::MetricsArgs),
    /// Training: the VQ-VAE tokenizer, the diffusion model.
    #[command(subcommand)]
    Train(train::TrainCommand),
    /// Token ids of every clip and sub-clip of a dataset, with a trained VQ-VAE.
    Tokenize(tokenize::TokenizeArgs),
    /// Using a trained VQ-VAE: reconstruct a motion through its tokens, codebook usage.
    #[command(subcommand)]
    Vq(vq::VqCommand),
    /// Benchmarks on this machine, JSON on stdout: the VQ-VAE training step and tokenising, diffusion sampling
    /// and training.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Generate motion from text with a trained diffusion model: features, joints, tokens, BVH and GIF; or edit a
    /// motion (--edit SRC --span START:END) or continue one (--prefix SRC --length L).
    Generate(generate::GenerateArgs),
    /// One motion from a timeline of prompts ("a person walks:4s" "a person jumps:2s" ...), of any length, with
    /// each transition inpainted between its neighbours; writes what generate writes and timeline.json.
    Compose(compose::ComposeArgs),
    /// The evaluation protocol (paper §4.1): real, VQ-reconstructed and generated test motions through the
    /// evaluator, replicated, with 95% intervals (JSON on stdout, a markdown table on stderr).
    Eval(eval::EvalArgs),
    /// Per-code priorities (paper §3.3): static from token frequencies, dynamic from a masking agent; plots.
    #[command(subcommand)]
    Priority(priority::PriorityCommand),
    /// m2dm studio: a web page and a JSON API to generate, edit, continue, compose, watch and download motion
    /// (http://127.0.0.1:8080/ by default).
    Serve(serve::ServeArgs),
    /// The whole pipeline on the built-in synthetic data: data, VQ-VAE, priorities, two denoisers, evaluator,
    /// evaluation and example prompts, with REPORT.md and report.json (about 15 minutes on 2 cores; --quick: 3).
    Demo(demo::DemoArgs),
}

/// Run a parsed command line. `Ok(code)` is the process exit code (a check that found problems
/// exits non-zero without being an error of the tool).
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Data(cmd) => data::run(cmd),
        Command::Motion(cmd) => motion::run(cmd),
        Command::Metrics(args) => metrics::run(args),
        Command::Train(cmd) => train::run(cmd),
        Command::Tokenize(args) => tokenize::run(args),
        Command::Vq(cmd) => vq::run(cmd),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Generate(args) => generate::run(args),
        Command::Compose(args) => compose::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Priority(cmd) => priority::run(cmd),
        Command::Demo(args) => demo::run(args),
        Command::Serve(args) => serve::run(args),
    }
}
