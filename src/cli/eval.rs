//! `m2dm eval`: the evaluation protocol of M2DM §4.1 ([`m2dm_pipeline::protocol`], where the rows, the draws and
//! the metrics are described) over one or more diffusion runs. JSON on stdout, a markdown table on stderr.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use clap::{Args, ValueEnum};
use m2dm_pipeline::protocol::{EvalOptions, Lengths, evaluate, read_paraphrases};

use crate::backend::{self, Backend};
use crate::cli::sampling::SamplingArgs;
use crate::cli::values::positive;
use crate::progress::Bar;

/// Arguments of `m2dm eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A diffusion run (from `m2dm train diffusion`; its VQ-VAE is in RUN/vq). Repeat it to score several runs
    /// side by side, one row each (named by `--name`, or by the run's directory name).
    #[arg(long, required = true)]
    pub model: Vec<PathBuf>,
    /// Row names for the `--model` runs, in order (default: `generated` for one run, else directory names).
    #[arg(long)]
    pub name: Vec<String>,
    /// The evaluator: a directory from `m2dm train evaluator`, or Guo et al.'s published files (finest.tar and
    /// the GloVe our_vab_* files; the only way to numbers comparable with the literature).
    #[arg(long)]
    pub evaluator: PathBuf,
    /// Dataset directory in the HumanML3D layout; its test split is scored.
    #[arg(long)]
    pub data: PathBuf,
    /// Replications (the paper: 20).
    #[arg(long, default_value_t = 20, value_parser = positive)]
    pub replications: usize,
    /// Texts for MModality per replication (the paper: 100; 0 skips MModality).
    #[arg(long, default_value_t = 100)]
    pub mm_texts: usize,
    /// Generations per MModality text (the paper: 30).
    #[arg(long, default_value_t = 30, value_parser = positive)]
    pub mm_repeats: usize,
    /// Pairs per text for MModality (the paper: 10).
    #[arg(long, default_value_t = 10, value_parser = positive)]
    pub mm_times: usize,
    /// Pairs for Diversity (the paper: 300; fewer when the split has fewer items).
    #[arg(long, default_value_t = 300, value_parser = positive)]
    pub diversity_times: usize,
    /// Score at most this many test items per replication (whole batches of 32), for quick CPU runs.
    #[arg(long)]
    pub max_items: Option<usize>,
    /// How to sample the generated rows.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Score only the real and reconstruction rows (and `random_tokens` with --random-tokens).
    #[arg(long)]
    pub no_generated: bool,
    /// Also score motions decoded from uniformly random tokens (row `random_tokens`).
    #[arg(long)]
    pub random_tokens: bool,
    /// Also score each run as segments of composed timelines (3 consecutive test items per `m2dm compose`
    /// timeline, each item scored on its own segment): row `NAME composed`, beside the single-prompt row.
    #[arg(long, conflicts_with = "no_generated")]
    pub composed: bool,
    /// A JSON object mapping test captions to paraphrases: the generated rows are sampled from the paraphrase of
    /// each drawn caption and scored against the caption itself. Every drawn caption needs one.
    #[arg(long, value_name = "FILE")]
    pub paraphrases: Option<PathBuf>,
    /// Lengths of the generated rows and MModality: `free` (the model ends each motion with `[PAD]`, M2DM's setting
    /// in the paper) or `gt` (the test motion's length, as MDM and MotionDiffuse are evaluated). Composed rows use
    /// the test motions' lengths either way.
    #[arg(long, value_enum, default_value = "free")]
    pub lengths: LengthsArg,
    /// Turn off Guo et al.'s random crop (each drawn test motion one 4-frame unit shorter with probability 1/3).
    #[arg(long)]
    pub no_random_crop: bool,
    /// Seed of the crops, captions, sampling and metric draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `--lengths`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LengthsArg {
    /// The model's own length.
    Free,
    /// The test motion's length.
    Gt,
}

/// Row names for the runs of `m2dm eval`: the given ones, else `generated` for one run and directory names for
/// several.
fn row_names(models: &[PathBuf], names: &[String]) -> anyhow::Result<Vec<String>> {
    if !names.is_empty() {
        if names.len() != models.len() {
            bail!("--name was given {} times for {} --model runs; give one name per run", names.len(), models.len());
        }
        return Ok(names.to_vec());
    }
    if models.len() == 1 {
        return Ok(vec!["generated".to_owned()]);
    }
    Ok(models
        .iter()
        .map(|m| m.file_name().map_or_else(|| m.display().to_string(), |n| n.to_string_lossy().into_owned()))
        .collect())
}

/// Run `m2dm eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let names = row_names(&args.model, &args.name)?;
    let runs: Vec<(String, PathBuf)> = names.into_iter().zip(args.model.iter().cloned()).collect();
    let options = EvalOptions {
        replications: args.replications,
        mm_texts: args.mm_texts,
        mm_repeats: args.mm_repeats,
        mm_times: args.mm_times,
        diversity_times: args.diversity_times,
        max_items: args.max_items,
        steps: args.sampling.steps,
        guidance: args.sampling.guidance,
        truncation: args.sampling.truncation,
        temperature: args.sampling.temperature,
        generated: !args.no_generated,
        random_tokens: args.random_tokens,
        composed: args.composed,
        paraphrases: args.paraphrases.as_deref().map(read_paraphrases).transpose()?,
        lengths: match args.lengths {
            LengthsArg::Free => Lengths::Free,
            LengthsArg::Gt => Lengths::GroundTruth,
        },
        random_crop: !args.no_random_crop,
        seed: args.seed,
    };
    let report =
        evaluate::<Backend>(&runs, &args.evaluator, &args.data, &options, &backend::device(), &mut Bar::new())?;
    eprintln!("{}", report.markdown());
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}
