//! `m2dm metrics`: the evaluation metrics (M2DM §4.1, Guo et al. 2022) of embeddings computed elsewhere.
//!
//! Prints JSON with the keys of [`MetricsReport`] on stdout and a short table on stderr.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use m2dm_core::npy;
use m2dm_eval::{
    DIVERSITY_TIMES, Embeddings, MMODALITY_TIMES, MetricsReport, R_PRECISION_BATCH, diversity, fid, matching_scores,
    metric_rng_stream, multimodality,
};

use crate::cli::values::positive;

/// Random streams of `--seed`, one per sampled metric, so that each depends only on the seed and its own input.
const STREAM_DIVERSITY: u64 = 0;
const STREAM_DIVERSITY_GT: u64 = 1;
const STREAM_MMODALITY: u64 = 2;

/// Arguments of `m2dm metrics`.
///
/// R-Precision and MM-Dist score consecutive batches of `--batch` (text i, motion i) pairs in file order and drop
/// an incomplete last batch. FID (against `--gt`) and Diversity use all rows of `--motion`; to reproduce Guo et
/// al.'s pipeline exactly, whose loaders drop the incomplete batch before all metrics, give N a multiple of the
/// batch size.
#[derive(Debug, Args)]
pub struct MetricsArgs {
    /// Text embeddings, float32 `.npy` (N, D); row i is paired with row i of `--motion`.
    #[arg(long)]
    pub text: PathBuf,
    /// Generated-motion embeddings, float32 `.npy` (N, D). R-Precision and MM-Dist score the full batches of
    /// `--batch` rows; FID and Diversity use all N rows.
    #[arg(long)]
    pub motion: PathBuf,
    /// Real-motion embeddings, float32 `.npy` (N', D), for FID and `diversity_gt`.
    #[arg(long)]
    pub gt: PathBuf,
    /// Embeddings of R generations for each of S texts, float32 `.npy` (S, R, D), for MModality.
    #[arg(long)]
    pub mm: Option<PathBuf>,
    /// Pairs per R-Precision batch.
    #[arg(long, default_value_t = R_PRECISION_BATCH, value_parser = positive)]
    pub batch: usize,
    /// Random pairs for Diversity (at most N and N').
    #[arg(long, default_value_t = DIVERSITY_TIMES, value_parser = positive)]
    pub diversity_times: usize,
    /// Random pairs per text for MModality (at most R).
    #[arg(long, default_value_t = MMODALITY_TIMES, value_parser = positive)]
    pub mm_times: usize,
    /// Seed of the pair sampling (ChaCha8; Diversity, Diversity of `--gt` and MModality draw from streams 0, 1, 2).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// A finite float32 array of rank `rank` and non-zero width read from `path`; `arg` names the option and `shape`
/// the expected shape in errors.
fn read_array(arg: &str, path: &Path, rank: usize, shape: &str) -> anyhow::Result<(Vec<f32>, Vec<usize>)> {
    let a = npy::read_f32_finite(path).with_context(|| format!("reading {arg}"))?;
    if a.shape.len() != rank || a.shape.last() == Some(&0) {
        bail!("{arg} {}: expected embeddings of shape {shape}, found {:?}", path.display(), a.shape);
    }
    Ok((a.data, a.shape))
}

/// Run `m2dm metrics`.
pub fn run(args: MetricsArgs) -> anyhow::Result<ExitCode> {
    let (text, text_shape) = read_array("--text", &args.text, 2, "(N, D)")?;
    let (motion, motion_shape) = read_array("--motion", &args.motion, 2, "(N, D)")?;
    let (gt, gt_shape) = read_array("--gt", &args.gt, 2, "(N', D)")?;
    let mm = match &args.mm {
        Some(path) => Some((path, read_array("--mm", path, 3, "(S, R, D)")?)),
        None => None,
    };
    let dim = text_shape[1];
    let mut widths = vec![("--motion", &args.motion, &motion_shape), ("--gt", &args.gt, &gt_shape)];
    if let Some((path, (_, shape))) = &mm {
        widths.push(("--mm", path, shape));
    }
    for (arg, path, shape) in widths {
        let width = shape[shape.len() - 1];
        if width != dim {
            bail!(
                "{arg} {} has embeddings of width {width}, but --text {} has width {dim}",
                path.display(),
                args.text.display()
            );
        }
    }
    let embeddings = |data, what: &str| Embeddings::new(data, dim).with_context(|| what.to_owned());
    let text = embeddings(&text, "--text")?;
    let motion = embeddings(&motion, "--motion")?;
    let gt = embeddings(&gt, "--gt")?;
    let (t, m, g) = (args.text.display(), args.motion.display(), args.gt.display());

    if args.batch <= 3 {
        eprintln!(
            "warning: --batch {}: R@k for k >= {} is 1 by construction (a batch has {} candidate(s)); published \
             R-Precision uses batches of 32",
            args.batch, args.batch, args.batch
        );
    }
    let scores = matching_scores(&text, &motion, args.batch)
        .with_context(|| format!("R-Precision and MM-Dist of --text {t} and --motion {m} (--batch {})", args.batch))?;
    let fid = fid(&motion, &gt).with_context(|| format!("FID of --motion {m} against --gt {g}"))?;
    let times = args.diversity_times;
    let diversity_of = |e: &Embeddings<'_>, stream, what: String| {
        diversity(e, times, &mut metric_rng_stream(args.seed, stream))
            .with_context(|| format!("Diversity of {what} (--diversity-times {times})"))
    };
    let diversity = diversity_of(&motion, STREAM_DIVERSITY, format!("--motion {m}"))?;
    let diversity_gt = diversity_of(&gt, STREAM_DIVERSITY_GT, format!("--gt {g}"))?;
    let mmodality = match &mm {
        Some((path, (data, shape))) => {
            let e = embeddings(data, "--mm")?;
            let value = multimodality(&e, shape[1], args.mm_times, &mut metric_rng_stream(args.seed, STREAM_MMODALITY))
                .with_context(|| format!("MModality of --mm {} (--mm-times {})", path.display(), args.mm_times))?;
            Some(value)
        }
        None => None,
    };

    let report = MetricsReport {
        r_precision: scores.r_precision,
        fid,
        mm_dist: scores.mm_dist,
        diversity,
        diversity_gt,
        mmodality,
    };
    let [top1, top2, top3] = report.r_precision;
    eprintln!(
        "R-Precision  top-1 {top1:.4}  top-2 {top2:.4}  top-3 {top3:.4}  ({} batches of {})",
        scores.batches, args.batch
    );
    eprintln!("FID          {:.4}", report.fid);
    eprintln!("MM-Dist      {:.4}", report.mm_dist);
    eprintln!("Diversity    {:.4}  (real: {:.4})", report.diversity, report.diversity_gt);
    match report.mmodality {
        Some(v) => eprintln!("MModality    {v:.4}"),
        None => eprintln!("MModality    - (no --mm)"),
    }
    println!("{}", serde_json::to_string_pretty(&report).context("serialising the metrics")?);
    Ok(ExitCode::SUCCESS)
}
