//! `m2dm tokenize`: the token ids of every clip and sub-clip, for the priority and diffusion stages.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use m2dm_core::dataset::Split;
use m2dm_core::tokens::token_path;
use m2dm_vq::train::{load_run, tokenize};

use crate::backend::{self, Backend};
use crate::cli::loading::load_split;

/// Arguments of `m2dm tokenize`.
#[derive(Debug, Args)]
pub struct TokenizeArgs {
    /// The VQ-VAE run directory; tokens go to RUN/tokens/SPLIT.jsonl.
    #[arg(long)]
    pub vq: PathBuf,
    /// The dataset directory.
    #[arg(long)]
    pub data: PathBuf,
    /// Clips encoded at a time.
    #[arg(long, default_value_t = m2dm_vq::train::TOKENIZE_BATCH)]
    pub batch: usize,
}

/// Run `m2dm tokenize`.
pub fn run(args: TokenizeArgs) -> anyhow::Result<ExitCode> {
    let device = backend::device();
    let vq = load_run::<Backend>(&args.vq, &device)?;
    for split in Split::ALL {
        let data = load_split(&args.data, vq.config.dataset, split)?;
        let file = tokenize(&vq, &data, split.name(), &args.vq.display().to_string(), args.batch, &device)?;
        let path = token_path(&args.vq, split.name());
        file.write(&path)?;
        let tokens: usize = file.items.iter().map(|i| i.tokens.len()).sum();
        eprintln!("{split}: {} items, {tokens} tokens -> {}", file.items.len(), path.display());
    }
    Ok(ExitCode::SUCCESS)
}
