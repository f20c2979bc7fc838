//! The data the commands read, through [`m2dm_pipeline::data`], saying on stderr what was skipped or written on
//! the way: a split of a dataset directory, a VQ-VAE run's token files.

use std::path::Path;

use m2dm_core::DatasetKind;
use m2dm_core::dataset::{MotionDataset, Split};
use m2dm_core::tokens::{TokenFile, token_path};
use m2dm_diffusion::data::TokenDataset;

use crate::backend::{self, Backend};

/// Load one split, saying on stderr what the loader skipped.
pub fn load_split(dir: &Path, kind: DatasetKind, split: Split) -> anyhow::Result<MotionDataset> {
    let data = m2dm_pipeline::data::load_split(dir, kind, split)?;
    if let Some(warning) = m2dm_pipeline::data::skipped_warning(&data, split) {
        eprintln!("{warning}");
    }
    Ok(data)
}

/// The train and validation splits of the dataset in `dir` for training `what` ("the VQ-VAE") into the run `out`,
/// saying on stderr what it trains on.
pub(crate) fn training_splits(
    dir: &Path,
    kind: DatasetKind,
    what: &str,
    out: &Path,
) -> anyhow::Result<(MotionDataset, MotionDataset)> {
    let train = load_split(dir, kind, Split::Train)?;
    let val = load_split(dir, kind, Split::Val)?;
    eprintln!(
        "training {what} on {} items ({} validation) with the {} backend; run: {}",
        train.len(),
        val.len(),
        backend::NAME,
        out.display()
    );
    Ok((train, val))
}

/// The tokens of `split`, tokenising the dataset with the VQ-VAE first when the file is missing.
pub(crate) fn split_tokens(vq_run: &Path, data: &Path, split: Split) -> anyhow::Result<TokenFile> {
    let tokens = m2dm_pipeline::data::split_tokens::<Backend>(vq_run, data, split, &backend::device())?;
    if tokens.tokenised {
        eprintln!(
            "tokenised the {split} split: {} items -> {}",
            tokens.file.items.len(),
            token_path(vq_run, split.name()).display()
        );
    }
    Ok(tokens.file)
}

/// The captioned sequences of a token file for a codebook of `codebook_size` codes, saying on stderr how many
/// were left out for having no caption.
pub(crate) fn token_dataset(file: &TokenFile, codebook_size: usize) -> anyhow::Result<TokenDataset> {
    let (data, skipped) = m2dm_pipeline::data::token_dataset(file, codebook_size)?;
    if skipped > 0 {
        eprintln!("warning: {skipped} {} item(s) without a caption are left out", file.header.split);
    }
    Ok(data)
}
