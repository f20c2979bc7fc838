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
use m2dm_core::run::RunDir;
use m2dm_core::tokens::TokenFile;
use m2dm_diffusion::{DEFAULT_WARP_LAMBDA, PerCodeSchedule, ScheduleConfig};
use m2dm_priority::dynamic::{self, DynamicConfig, VqErrorModel, agent_orders, chunk_sequences};
use m2dm_priority::{CodeFrequencies, Measure, Priorities, static_priorities};
use m2dm_vq::train::VqTrainConfig;
use serde::Serialize;

use crate::backend::{self, Backend, TrainBackend};
use crate::cli::loading::split_tokens;
use crate::cli::runs::{RunArgs, RunInputs, data_inputs, resume_run, start_run, vq_run_inputs};
use crate::progress::Bar;
use m2dm_motion_io::plot::{Curve, curves_png, histogram_png};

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

fn codebook_size(vq: &Path) -> anyhow::Result<usize> {
    let config: VqTrainConfig =
        RunDir::open(vq).and_then(|r| r.config()).with_context(|| format!("{} is not a VQ-VAE run", vq.display()))?;
    Ok(config.model.codebook_size)
}

/// The token sequences of `split`, checked against the VQ-VAE's codebook size.
fn sequences(vq: &Path, data: &Path, split: Split, codebook_size: usize) -> anyhow::Result<Vec<Vec<usize>>> {
    let file: TokenFile = split_tokens(vq, data, split)?;
    if file.header.codebook_size != codebook_size {
        bail!(
            "the {} tokens come from a codebook of {} codes, but the VQ-VAE has {codebook_size}; run `m2dm tokenize` again",
            file.header.split,
            file.header.codebook_size
        );
    }
    let sequences: Vec<Vec<usize>> = file
        .sequences()
        .map(|s| s.iter().map(|&t| t as usize).collect())
        .filter(|s: &Vec<usize>| !s.is_empty())
        .collect();
    if sequences.is_empty() {
        bail!("the {split} tokens of {} hold no sequence", vq.display());
    }
    Ok(sequences)
}

fn refuse_existing(out: &Path, force: bool) -> anyhow::Result<()> {
    if out.exists() && !force {
        bail!("{} exists; pass --force to overwrite it", out.display());
    }
    Ok(())
}

/// What `priority static` and `priority dynamic` print on stdout besides writing the file.
#[derive(Serialize)]
pub(crate) struct ScoreSummary {
    out: String,
    method: m2dm_priority::Method,
    measure: Measure,
    codebook_size: usize,
    pub(crate) codes_seen: usize,
    pub(crate) min: f32,
    pub(crate) max: f32,
    /// Occurrence-weighted mean over the training tokens (1 by construction).
    weighted_mean: f64,
}

fn summary(out: &Path, priorities: &Priorities, frequencies: &CodeFrequencies) -> ScoreSummary {
    let codes = priorities.code_scores();
    let seen: Vec<f32> = codes.iter().zip(frequencies.counts()).filter(|(_, c)| **c > 0).map(|(s, _)| *s).collect();
    let weighted: f64 = codes.iter().zip(frequencies.counts()).map(|(&s, &c)| f64::from(s) * c as f64).sum();
    ScoreSummary {
        out: out.display().to_string(),
        method: priorities.method,
        measure: priorities.measure,
        codebook_size: priorities.codebook_size,
        codes_seen: seen.len(),
        min: seen.iter().copied().fold(f32::INFINITY, f32::min),
        max: seen.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        weighted_mean: weighted / frequencies.code_total() as f64,
    }
}

fn run_static(args: StaticArgs) -> anyhow::Result<ExitCode> {
    let summary = static_priority_file(&args)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(ExitCode::SUCCESS)
}

/// `m2dm priority static` without the printing: writes `args.out` and returns its summary.
pub(crate) fn static_priority_file(args: &StaticArgs) -> anyhow::Result<ScoreSummary> {
    refuse_existing(&args.out, args.force)?;
    let k = codebook_size(&args.vq)?;
    let train = sequences(&args.vq, &args.data, Split::Train, k)?;
    let frequencies = CodeFrequencies::from_sequences(&train, k)?;
    let priorities = static_priorities(&frequencies, args.measure.into())?.with_vq_run(args.vq.display().to_string());
    priorities.save(&args.out)?;
    let s = summary(&args.out, &priorities, &frequencies);
    eprintln!(
        "static priorities ({:?}) of {} codes ({} seen in {} training tokens): {:.3}..{:.3} -> {}",
        priorities.measure,
        k,
        s.codes_seen,
        frequencies.code_total(),
        s.min,
        s.max,
        args.out.display()
    );
    Ok(s)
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
    scores: ScoreSummary,
    run: String,
    training: dynamic::DynamicSummary,
}

fn run_dynamic(args: DynamicArgs) -> anyhow::Result<ExitCode> {
    let k = codebook_size(&args.vq)?;
    let run_dir = args.run.clone().unwrap_or_else(|| default_run_dir(&args.out));
    let mut inputs = data_inputs(&args.data)?;
    inputs.extend(vq_run_inputs(&args.vq)?);
    let inputs = RunInputs { kind: "priority-dynamic", what: "a masking-agent run", inputs };
    let (config, run) = if args.training.resume {
        let run = resume_run(&run_dir, &inputs)?;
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
        let run = start_run(&run_dir, &serde_json::to_string_pretty(&config)?, &inputs)?;
        (config, run)
    };
    let train = sequences(&args.vq, &args.data, Split::Train, k)?;
    let held_out = sequences(&args.vq, &args.data, Split::Val, k)?;
    let frequencies = CodeFrequencies::from_sequences(&train, k)?;
    let train_pieces = chunk_sequences(&train, config.policy.max_tokens);
    let held_out_pieces = chunk_sequences(&held_out, config.policy.max_tokens);

    let device = backend::device();
    let vq = m2dm_vq::train::load_run::<Backend>(&args.vq, &device)?;
    let model = VqErrorModel::new(vq.model, Some(frequencies.counts()), &device)?;
    eprintln!(
        "training the masking agent on {} episodes of at most {} tokens ({} held out, {} evaluated), {} codes, \
         with the {} backend; run: {}",
        train_pieces.len(),
        config.policy.max_tokens,
        held_out_pieces.len(),
        if config.eval_sequences == 0 {
            held_out_pieces.len()
        } else {
            config.eval_sequences.min(held_out_pieces.len())
        },
        k,
        backend::NAME,
        run_dir.display()
    );
    let training = dynamic::train::<TrainBackend, _>(
        &config,
        &run,
        &model,
        &train_pieces,
        &held_out_pieces,
        &device,
        &mut Bar::new(),
        None,
    )?;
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
    let agent = dynamic::load_run::<Backend>(&run_dir, &device)?;
    let orders = agent_orders(&agent.policy, &train_pieces, &device)?;
    let priorities =
        dynamic::masking_step_priorities(&train_pieces, &orders, k)?.with_vq_run(args.vq.display().to_string());
    priorities.save(&args.out)?;
    let scores = summary(&args.out, &priorities, &frequencies);
    eprintln!(
        "dynamic priorities of {k} codes ({} seen): {:.3}..{:.3} -> {}",
        scores.codes_seen,
        scores.min,
        scores.max,
        args.out.display()
    );
    let report = DynamicReport { scores, run: run_dir.display().to_string(), training };
    println!("{}", serde_json::to_string(&report)?);
    Ok(ExitCode::SUCCESS)
}

/// The codes drawn in the schedule plot: `n` of the lowest, middle and highest scores among `candidates`
/// (distinct codes; fewer when there are few candidates), each with its group name.
fn plotted_codes(scores: &[f32], candidates: &[usize], n: usize) -> Vec<(usize, &'static str)> {
    let mut order: Vec<usize> = candidates.to_vec();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
    if order.is_empty() {
        return Vec::new();
    }
    let n = n.min(order.len() / 3).max(1).min(order.len());
    let mid = order.len() / 2 - (n / 2).min(order.len() / 2);
    let mut picked: Vec<(usize, &'static str)> = Vec::new();
    for (range, group) in
        [(0..n, "low"), (mid..(mid + n).min(order.len()), "middle"), (order.len() - n..order.len(), "high")]
    {
        for i in range {
            if !picked.iter().any(|(k, _)| *k == order[i]) {
                picked.push((order[i], group));
            }
        }
    }
    picked
}

fn group_color(group: &str, i: usize) -> [u8; 3] {
    let shade = (i as u8).saturating_mul(50);
    match group {
        "low" => [20, 60u8.saturating_add(shade), 200],
        "middle" => [90u8.saturating_add(shade / 2), 90u8.saturating_add(shade / 2), 90u8.saturating_add(shade / 2)],
        _ => [210, 30u8.saturating_add(shade), 20],
    }
}

/// What `priority plot` writes next to the images.
#[derive(Serialize)]
struct PlotReport {
    priority: String,
    lambda: f64,
    codes: Vec<PlottedCode>,
    files: Vec<String>,
}

#[derive(Serialize)]
struct PlottedCode {
    code: usize,
    group: &'static str,
    score: f32,
    color: [u8; 3],
}

fn run_plot(args: PlotArgs) -> anyhow::Result<ExitCode> {
    let priorities = Priorities::load(&args.priority)?;
    if !args.lambda.is_finite() {
        bail!("--lambda {} is not a number", args.lambda);
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let codes = priorities.code_scores();
    // Codes that never occur in the assessed tokens have conventional scores: leave them out when the file says
    // which they are.
    let candidates: Vec<usize> = match &priorities.counts {
        Some(counts) => (0..codes.len()).filter(|&k| counts[k] > 0).collect(),
        None => (0..codes.len()).collect(),
    };
    if candidates.is_empty() {
        bail!("{}: no code occurs in the assessed tokens", args.priority.display());
    }
    let shown: Vec<f32> = candidates.iter().map(|&k| codes[k]).collect();
    let title = format!("{:?} priorities of {} codes", priorities.measure, shown.len());
    let histogram = histogram_png(&shown, 40, &title, 640, 320)?;
    let schedule = PerCodeSchedule::from_priorities(&ScheduleConfig::new(), &priorities.scores, args.lambda)?;
    let picked = plotted_codes(codes, &candidates, args.codes);
    let mut counts = std::collections::HashMap::new();
    let mut plotted = Vec::new();
    let (mut alpha, mut gamma) = (Vec::new(), Vec::new());
    for &(k, group) in &picked {
        let i = counts.entry(group).or_insert(0usize);
        let color = group_color(group, *i);
        *i += 1;
        let label = format!("{group:6} code {k:5}  F = {:.3}", codes[k]);
        let values = |f: fn(m2dm_diffusion::Coefficients) -> f64| -> Vec<f64> {
            (0..=schedule.steps()).map(|t| f(schedule.cumulative(k, t))).collect()
        };
        alpha.push(Curve { label: label.clone(), color, values: values(|c| c.alpha) });
        gamma.push(Curve { label, color, values: values(|c| c.gamma) });
        plotted.push(PlottedCode { code: k, group, score: codes[k], color });
    }
    let curves = curves_png(&[("alpha_bar_t (keep)", alpha), ("gamma_bar_t (mask)", gamma)], 800, 420)?;
    let mut files = Vec::new();
    for (name, bytes) in [("histogram.png", histogram), ("schedules.png", curves)] {
        let path = args.out.join(name);
        m2dm_core::npy::write_atomic(&path, &bytes)?;
        files.push(path.display().to_string());
    }
    let report =
        PlotReport { priority: args.priority.display().to_string(), lambda: args.lambda, codes: plotted, files };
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
    fn plotted_codes_come_from_both_ends_and_the_middle() {
        let scores = [0.5f32, 3.0, 1.0, 0.1, 2.0, 1.1, 0.9];
        let all: Vec<usize> = (0..scores.len()).collect();
        let picked = plotted_codes(&scores, &all, 2);
        // Sorted: 3 (0.1), 0 (0.5), 6 (0.9), 2 (1.0), 5 (1.1), 4 (2.0), 1 (3.0).
        assert_eq!(picked, vec![(3, "low"), (0, "low"), (6, "middle"), (2, "middle"), (4, "high"), (1, "high")]);
        let few = plotted_codes(&[1.0, 2.0], &[0, 1], 3);
        assert_eq!(few, vec![(0, "low"), (1, "middle")]);
        // Only the candidates (codes that occur) are drawn.
        assert_eq!(plotted_codes(&scores, &[1, 2, 3], 1), vec![(3, "low"), (2, "middle"), (1, "high")]);
        assert!(plotted_codes(&scores, &[], 1).is_empty());
    }

    #[test]
    fn the_agent_run_sits_next_to_the_output() {
        assert_eq!(default_run_dir(Path::new("out/PRIORITY.json")), PathBuf::from("out/PRIORITY-agent"));
        assert_eq!(default_run_dir(Path::new("p.json")), PathBuf::from("p-agent"));
    }
}
