//! The data a pipeline stage reads: a split of a dataset directory, and the token files of a VQ-VAE run
//! (`RUN/tokens/SPLIT.jsonl`), written on first use.

use std::path::Path;

use burn::tensor::backend::Backend;
use m2dm_core::DatasetKind;
use m2dm_core::dataset::{MotionDataset, Split};
use m2dm_core::tokens::{TokenFile, token_path};
use m2dm_diffusion::data::TokenDataset;

use crate::error::{Error, Result};

/// One split of the dataset in `dir`. What the loader skipped is in the dataset's
/// [`report`](MotionDataset::report).
///
/// # Errors
/// [`Error::Split`] when the split cannot be loaded, [`Error::EmptySplit`] when it has no usable clip.
pub fn load_split(dir: &Path, kind: DatasetKind, split: Split) -> Result<MotionDataset> {
    let data = MotionDataset::load(dir, kind, split).map_err(|source| Error::Split {
        dir: dir.to_path_buf(),
        split,
        source,
    })?;
    if data.is_empty() {
        return Err(Error::EmptySplit { dir: dir.to_path_buf(), split });
    }
    Ok(data)
}

/// The warning for the clips the loader skipped in `data` (a `split` of a dataset), or `None` when it kept them all.
pub fn skipped_warning(data: &MotionDataset, split: Split) -> Option<String> {
    let skipped = data.report().skipped.len();
    (skipped > 0).then(|| {
        format!("warning: skipped {skipped} bad clip(s) of the {split} split (run `m2dm data check` for details)")
    })
}

/// The token file of `split`, and whether it was written now.
#[derive(Debug)]
pub struct SplitTokens {
    /// The tokens.
    pub file: TokenFile,
    /// Whether the file was missing, so that the dataset was tokenised with the VQ-VAE now.
    pub tokenised: bool,
}

/// The tokens of `split` of the VQ-VAE run `vq_run`, tokenising the dataset in `data` with it first (on `device`)
/// when the file is missing.
///
/// # Errors
/// A run or dataset that does not load, a token file that cannot be read or written.
pub fn split_tokens<B: Backend>(vq_run: &Path, data: &Path, split: Split, device: &B::Device) -> Result<SplitTokens> {
    let path = token_path(vq_run, split.name());
    let tokenised = !path.is_file();
    if tokenised {
        let vq = m2dm_vq::train::load_run::<B>(vq_run, device)?;
        let dataset = load_split(data, vq.config.dataset, split)?;
        let file = m2dm_vq::train::tokenize(
            &vq,
            &dataset,
            split.name(),
            &vq_run.display().to_string(),
            m2dm_vq::train::TOKENIZE_BATCH,
            device,
        )?;
        file.write(&path)?;
    }
    Ok(SplitTokens { file: TokenFile::read(&path)?, tokenised })
}

/// The captioned token sequences of a token file, for a codebook of `codebook_size` codes, with how many items
/// were left out for having no caption.
///
/// # Errors
/// [`Error::TokenCodebook`] when the file comes from another codebook; a bad item.
pub fn token_dataset(file: &TokenFile, codebook_size: usize) -> Result<(TokenDataset, usize)> {
    check_codebook(file, codebook_size)?;
    Ok(TokenDataset::from_token_file(file)?)
}

/// Checks that a token file comes from a codebook of `codebook_size` codes.
///
/// # Errors
/// [`Error::TokenCodebook`] when it does not.
pub(crate) fn check_codebook(file: &TokenFile, codebook_size: usize) -> Result<()> {
    if file.header.codebook_size != codebook_size {
        return Err(Error::TokenCodebook {
            split: file.header.split.clone(),
            expected: codebook_size,
            found: file.header.codebook_size,
        });
    }
    Ok(())
}
