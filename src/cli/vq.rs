//! `m2dm vq ...`: using a trained VQ-VAE: reconstruction and codebook statistics.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Subcommand;
use m2dm_core::dataset::Split;
use m2dm_core::npy;
use m2dm_vq::CodebookUsage;
use m2dm_vq::train::{load_run, reconstruct, tokenize};
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::loading::load_split;
use m2dm_motion_io::plot::usage_histogram_png;

/// VQ-VAE commands.
#[derive(Debug, Subcommand)]
pub enum VqCommand {
    /// Encode and decode a motion: how much the tokenizer keeps. The output is de-normalised
    /// features (T', D), with T' cut to a multiple of the downsampling rate.
    Reconstruct {
        /// The VQ-VAE run directory.
        #[arg(long)]
        vq: PathBuf,
        /// Features, float32 `.npy` (T, D) in the run's dataset layout.
        #[arg(long)]
        features: PathBuf,
        /// Output features `.npy`.
        #[arg(long)]
        out: PathBuf,
    },
    /// Codebook usage on a dataset split (the paper's Fig. 6): `usage.json` (counts per code,
    /// codes used, perplexity) and `usage.png` (the histogram) in --out.
    Stats {
        /// The VQ-VAE run directory.
        #[arg(long)]
        vq: PathBuf,
        /// The dataset directory.
        #[arg(long)]
        data: PathBuf,
        /// The split to tokenise.
        #[arg(long, default_value = "test")]
        split: Split,
        /// Output directory [default: RUN/stats].
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// What `m2dm vq stats` writes to `usage.json`.
#[derive(Debug, Serialize)]
struct UsageReport<'a> {
    split: &'a str,
    vq_run: String,
    codebook_size: usize,
    tokens: u64,
    codes_used: usize,
    perplexity: f64,
    entropy_nats: f64,
    counts: &'a [u64],
}

/// Run a `vq` command.
pub fn run(cmd: VqCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        VqCommand::Reconstruct { vq, features, out } => {
            crate::cli::paths::check_distinct(&[("--features", &features)], &[("--out", &out)])?;
            let device = backend::device();
            let trained = load_run::<Backend>(&vq, &device)?;
            let input = npy::read_features(&features, trained.model.feature_dim())?;
            let rec = reconstruct(&trained, &input, &device)?;
            let frames = rec.frames();
            let a = rec.into_array();
            npy::write_f32(&out, &a.shape, &a.data)?;
            eprintln!("wrote {} ({frames} frames)", out.display());
        }
        VqCommand::Stats { vq, data, split, out } => {
            let device = backend::device();
            let trained = load_run::<Backend>(&vq, &device)?;
            let dataset = load_split(&data, trained.config.dataset, split)?;
            let tokens = tokenize(
                &trained,
                &dataset,
                split.name(),
                &vq.display().to_string(),
                m2dm_vq::train::TOKENIZE_BATCH,
                &device,
            )?;
            let ids = tokens.items.iter().flat_map(|i| i.tokens.iter().map(|&t| t as usize));
            let usage = CodebookUsage::from_ids(ids, trained.model.codebook_size())?;
            let out = out.unwrap_or_else(|| vq.join("stats"));
            std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
            let report = UsageReport {
                split: split.name(),
                vq_run: vq.display().to_string(),
                codebook_size: usage.codebook_size(),
                tokens: usage.total(),
                codes_used: usage.codes_used(),
                perplexity: usage.perplexity(),
                entropy_nats: usage.entropy(),
                counts: usage.counts(),
            };
            npy::write_atomic(&out.join("usage.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
            npy::write_atomic(&out.join("usage.png"), &usage_histogram_png(usage.counts(), 800, 300)?)?;
            eprintln!(
                "{split}: {} tokens, {}/{} codes used, perplexity {:.1} -> {}",
                usage.total(),
                usage.codes_used(),
                usage.codebook_size(),
                usage.perplexity(),
                out.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
