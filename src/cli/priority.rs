//! `m2dm priority ...`: per-code priority scores (paper §3.3) written as PRIORITY.json, and their plots.
//!
//! - `static`: from the code frequencies of the tokenised training split (self-information or eq. 12's entropy
//!   term).
//! - `dynamic`: from the order a masking agent learns against the VQ decoder (REINFORCE); the agent's run
//!   directory (config, log, checkpoints, policy, `evaluation.json`) sits next to the output unless `--run` says
//!   otherwise.
//! - `plot`: the histogram of the scores and the per-code ᾱ/γ̄ curves of a few low, middle and high priority codes
//!   (the paper's Fig. 4), as PNG.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use m2dm_core::dataset::Split;
use m2dm_diffusion::DEFAULT_WARP_LAMBDA;
use m2dm_pipeline::assess::{self, Episodes, PlottedCode};
use m2dm_pipeline::training::RunInputs;
use m2dm_priority::dynamic::{self, DynamicConfig};
use m2dm_priority::{Measure, Normalisation, Priorities, ScoreSummary};
use serde::Serialize;

use crate::backend::{self, TrainBackend};
use crate::cli::loading::split_tokens;
use crate::cli::runs::RunArgs;
use crate::progress::Bar;

/// Priority commands.
#[derive(Debug, Subcommand)]
pub enum PriorityCommand {
    /// Static priorities from the code frequencies of the training tokens (tokenising first if needed).
    Static(StaticArgs),
    /// Dynamic priorities: train a masking agent against the VQ decoder, score codes by how late it masks them.
    Dynamic(DynamicArgs),
    /// Plot a PRIORITY.json: histogram.png (the scores of the codes that occur) and schedules.png (per-code ᾱ_t
    /// and γ̄_t of a few low, middle and high priority codes, Fig. 4), with plot.json naming the codes drawn.
    Plot(PlotArgs),
}

/// The static measures, as command-line values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum StaticMeasure {
    /// −ln p(k): rare codes are important (the default).
    SelfInformation,
    /// −p(k) ln p(k), eq. 12's entropy term.
    EntropyTerm,
}

impl From<StaticMeasure> for Measure {
    fn from(m: StaticMeasure) -> Measure {
        match m {
            StaticMeasure::SelfInformation => Measure::SelfInformation,
            StaticMeasure::EntropyTerm => Measure::EntropyTerm,
        }
    }
}

/// `--normalise`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum NormaliseArg {
    /// Over the code occurrences of the training set.
    Code,
    /// Within each sequence (eq. 11).
    Sequence,
}

impl From<NormaliseArg> for Normalisation {
    fn from(n: NormaliseArg) -> Normalisation {
        match n {
            NormaliseArg::Code => Normalisation::Code,
            NormaliseArg::Sequence => Normalisation::Sequence,
        }
    }
}

/// Arguments of `m2dm priority static`.
#[derive(Debug, Args)]
pub struct StaticArgs {
    /// The VQ-VAE run whose training tokens to count (RUN/tokens/train.jsonl; written first if missing).
    #[arg(long)]
    pub vq: PathBuf,
    /// The dataset directory the VQ-VAE run tokenises (used when its token files are missing).
    #[arg(long)]
    pub data: PathBuf,
    /// How a code's informativeness is measured from its frequency.
    #[arg(long, value_enum, default_value = "self-information")]
    pub measure: StaticMeasure,
    /// How the scores are brought to mean 1: over the whole training set (`code`), or within each sequence as
    /// the paper's eq. 11 (`N·H(x_i)/Σ_j H(x_j)`, `sequence`), then averaged over each code's occurrences.
    #[arg(long, value_enum, default_value = "code")]
    pub normalise: NormaliseArg,
    /// The output PRIORITY.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
}

/// Arguments of `m2dm priority dynamic`.
#[derive(Debug, Args)]
pub struct DynamicArgs {
    /// The VQ-VAE run: its decoder scores the masking, its tokens (train: training, val: held-out) are the episodes.
    #[arg(long)]
    pub vq: PathBuf,
    /// The dataset directory the VQ-VAE run tokenises (used when its token files are missing).
    #[arg(long)]
    pub data: PathBuf,
    /// The output PRIORITY.json.
    #[arg(long)]
    pub out: PathBuf,
    /// The agent's run directory [default: OUT's stem + "-agent", next to OUT].
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
    /// The flags of every training run (--config: the agent's; `policy` must be complete when given).
    #[command(flatten)]
    pub training: RunArgs,
}

/// Arguments of `m2dm priority plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// The PRIORITY.json to plot.
    pub priority: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Codes drawn from each of the low, middle and high ends of the priority order.
    #[arg(long, default_value_t = 2)]
    pub codes: usize,
    /// Warp strength λ of the per-code schedules (as `warp_lambda` of the diffusion training config).
    #[arg(long, default_value_t = DEFAULT_WARP_LAMBDA)]
    pub lambda: f64,
}

/// Run a `priority` command.
pub fn run(cmd: PriorityCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        PriorityCommand::Static(args) => run_static(args),
        PriorityCommand::Dynamic(args) => run_dynamic(args),
        PriorityCommand::Plot(args) => run_plot(args),
    }
}

fn refuse_existing(out: &Path, force: bool) -> anyhow::Result<()> {
    if out.exists() && !force {
        bail!("{} exists; pass --force to overwrite it", out.display());
    }
    Ok(())
}

/// What `priority static` and `priority dynamic` print on stdout besides writing the file.
#[derive(Serialize)]
pub(crate) struct Written {
    out: String,
    #[serde(flatten)]
    summary: ScoreSummary,
}

fn run_static(args: StaticArgs) -> anyhow::Result<ExitCode> {
    let written = static_priority_file(&args)?;
    println!("{}", serde_json::to_string(&written)?);
    Ok(ExitCode::SUCCESS)
}

/// `m2dm priority static` without the printing: writes `args.out` and returns its summary.
pub(crate) fn static_priority_file(args: &StaticArgs) -> anyhow::Result<Written> {
    refuse_existing(&args.out, args.force)?;
    let k = assess::codebook_size(&args.vq)?;
    let tokens = split_tokens(&args.vq, &args.data, Split::Train)?;
    let assessed = assess::static_assessment(&tokens, k, args.measure.into(), args.normalise.into(), &args.vq)?;
    assessed.priorities.save(&args.out)?;
    let summary = assessed.priorities.summary(&assessed.frequencies);
    eprintln!(
        "static priorities ({:?}, {:?} normalisation) of {k} codes ({} seen in {} training tokens): {:.3}..{:.3} -> {}",
        summary.measure,
        summary.normalisation,
        summary.codes_seen,
        assessed.frequencies.code_total(),
        summary.min,
        summary.max,
        args.out.display()
    );
    Ok(Written { out: args.out.display().to_string(), summary })
}

fn default_run_dir(out: &Path) -> PathBuf {
    let stem = out.file_stem().map_or_else(|| "PRIORITY".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}-agent"))
}

fn dynamic_config(args: &DynamicArgs, codebook_size: usize) -> anyhow::Result<DynamicConfig> {
    let config = args.training.config(DynamicConfig::tiny)?.for_codebook(codebook_size);
    config.validate().context("invalid dynamic priority config")?;
    Ok(config)
}

/// What `priority dynamic` prints on stdout.
#[derive(Serialize)]
struct DynamicReport {
    #[serde(flatten)]
    written: Written,
    run: String,
    training: dynamic::DynamicSummary,
}

fn run_dynamic(args: DynamicArgs) -> anyhow::Result<ExitCode> {
    let k = assess::codebook_size(&args.vq)?;
    let run_dir = args.run.clone().unwrap_or_else(|| default_run_dir(&args.out));
    let inputs = RunInputs::new("priority-dynamic", "a masking-agent run", &args.data, Some(&args.vq))?;
    let (config, run) = if args.training.resume {
        let run = inputs.resume(&run_dir)?;
        let config: DynamicConfig =
            run.config().with_context(|| format!("{} is not a dynamic priority run", run_dir.display()))?;
        if config.policy.codebook_size != k {
            bail!(
                "the agent in {} was trained for a codebook of {} codes, but the VQ-VAE has {k}",
                run_dir.display(),
                config.policy.codebook_size
            );
        }
        (config, run)
    } else {
        let config = dynamic_config(&args, k)?;
        if args.training.print_config {
            println!("{}", serde_json::to_string_pretty(&config)?);
            return Ok(ExitCode::SUCCESS);
        }
        refuse_existing(&args.out, args.force)?;
        let run = inputs.start(&run_dir, &serde_json::to_string_pretty(&config)?)?;
        (config, run)
    };
    let train = split_tokens(&args.vq, &args.data, Split::Train)?;
    let held_out = split_tokens(&args.vq, &args.data, Split::Val)?;
    let episodes = Episodes::new(&train, &held_out, &config)?;
    eprintln!(
        "training the masking agent on {} episodes of at most {} tokens ({} held out, {} evaluated), {k} codes, \
         with the {} backend; run: {}",
        episodes.train.len(),
        config.policy.max_tokens,
        episodes.held_out.len(),
        episodes.evaluated(&config),
        backend::NAME,
        run_dir.display()
    );
    let device = backend::device();
    let (assessed, training) =
        assess::dynamic_assessment::<TrainBackend>(&config, &run, &args.vq, &episodes, &device, &mut Bar::new())?;
    let e = training.evaluation;
    eprintln!(
        "held-out mean cumulative error over {} episodes: agent {:.5}, random {:.5}, greedy {:.5} \
         (agent/greedy {:.3}, agent/random {:.3})",
        e.sequences,
        e.agent.cumulative,
        e.random.cumulative,
        e.greedy.cumulative,
        e.agent_over_greedy,
        e.agent_over_random
    );
    assessed.priorities.save(&args.out)?;
    let summary = assessed.priorities.summary(&assessed.frequencies);
    eprintln!(
        "dynamic priorities of {k} codes ({} seen): {:.3}..{:.3} -> {}",
        summary.codes_seen,
        summary.min,
        summary.max,
        args.out.display()
    );
    let written = Written { out: args.out.display().to_string(), summary };
    let report = DynamicReport { written, run: run_dir.display().to_string(), training };
    println!("{}", serde_json::to_string(&report)?);
    Ok(ExitCode::SUCCESS)
}

/// What `priority plot` writes next to the images.
#[derive(Serialize)]
struct PlotReport {
    priority: String,
    lambda: f64,
    codes: Vec<PlottedCode>,
    files: Vec<String>,
}

fn run_plot(args: PlotArgs) -> anyhow::Result<ExitCode> {
    let priorities = Priorities::load(&args.priority)?;
    let plots = assess::plot_priorities(&priorities, args.lambda, args.codes)
        .with_context(|| format!("{} (--lambda {})", args.priority.display(), args.lambda))?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut files = Vec::new();
    for (name, bytes) in [("histogram.png", plots.histogram), ("schedules.png", plots.schedules)] {
        let path = args.out.join(name);
        m2dm_core::npy::write_atomic(&path, &bytes)?;
        files.push(path.display().to_string());
    }
    let report =
        PlotReport { priority: args.priority.display().to_string(), lambda: args.lambda, codes: plots.codes, files };
    let json = serde_json::to_string_pretty(&report)?;
    m2dm_core::npy::write_atomic(&args.out.join("plot.json"), json.as_bytes())?;
    eprintln!("wrote {}", report.files.join(", "));
    println!("{json}");
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_agent_run_sits_next_to_the_output() {
        assert_eq!(default_run_dir(Path::new("out/PRIORITY.json")), PathBuf::from("out/PRIORITY-agent"));
        assert_eq!(default_run_dir(Path::new("p.json")), PathBuf::from("p-agent"));
    }
}
