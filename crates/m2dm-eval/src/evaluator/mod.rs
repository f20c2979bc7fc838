//! The text–motion evaluator of Guo et al., "Generating Diverse and Natural 3D Human Motions from Text"
//! (CVPR 2022), code `text-to-motion` (`networks/modules.py`, `networks/evaluator_wrapper.py`): the embeddings
//! that R-Precision, FID, MM-Dist, Diversity and MModality are computed on (M2DM §4.1).
//!
//! - [`networks`]: the text encoder (BiGRU over word vectors plus a part-of-speech one-hot), the movement
//!   encoder (convolutions over the features without foot contacts, one latent per 4 frames) and the motion
//!   encoder (BiGRU over the latents), each ending in a 512-d embedding at the published sizes.
//! - [`words`]: captions to word rows and part-of-speech classes, as Guo et al.'s `WordVectorizer`.
//! - [`train`](mod@train): contrastive training on any dataset in the HumanML3D layout.
//! - [`import`]: the published `finest.tar` and its GloVe files. Numbers are comparable with the literature
//!   only with those weights; an evaluator trained here ranks models against each other on its own scale.
//!
//! An evaluator directory is either one written by [`train::train`] (`config.json`, `model.mpk`,
//! `words.json`, `Mean.npy`, `Std.npy`) or the published files ([`import`]); [`Evaluator::load`] reads both.

mod gru;
pub mod import;
pub mod networks;
pub mod pickle;
pub mod train;
pub mod words;

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use m2dm_core::dataset::Caption;
use m2dm_core::normalize::MeanStd;

pub use gru::final_states;
pub use networks::{EvaluatorConfig, EvaluatorNets};
pub use words::{TextBatch, WordVocabulary};

/// What can go wrong building, training, loading or running the evaluator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvaluatorError {
    /// Data, run-directory or file errors from `m2dm-core` (they name the file).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
    /// A metric failed.
    #[error(transparent)]
    Metrics(#[from] crate::Error),
    /// A configuration field is out of range.
    #[error("evaluator config: `{field}` {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The word vocabulary is unusable.
    #[error("word vocabulary: {reason}")]
    Vocabulary {
        /// What is wrong.
        reason: String,
    },
    /// A PyTorch file could not be read.
    #[error("cannot read the PyTorch file {path}")]
    Pytorch {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: burn_store::pytorch::PytorchError,
    },
    /// A file of the published evaluator lacks something or has the wrong shape.
    #[error("{path}: {reason}")]
    Import {
        /// The file.
        path: PathBuf,
        /// What is wrong (the key, the shape).
        reason: String,
    },
    /// An input motion does not fit the evaluator.
    #[error("motion {index}: {reason}")]
    Motion {
        /// Its position in the input.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// There is nothing to work on.
    #[error("{0}")]
    Empty(&'static str),
}

/// Where an evaluator's weights came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EvaluatorSource {
    /// Trained by `m2dm train evaluator` (its directory).
    Trained(PathBuf),
    /// Imported from Guo et al.'s `finest.tar` (its path).
    Published(PathBuf),
}

/// A ready evaluator: the networks, their word vocabulary and the motion normalisation they expect.
#[derive(Debug)]
pub struct Evaluator<B: Backend> {
    /// The sizes.
    pub config: EvaluatorConfig,
    /// The networks.
    pub nets: EvaluatorNets<B>,
    /// The words of the word-vector table.
    pub vocabulary: WordVocabulary,
    /// Mean/Std that motions are normalised with before the movement encoder.
    pub stats: MeanStd,
    /// Where it came from.
    pub source: EvaluatorSource,
}

impl<B: Backend> Evaluator<B> {
    /// Load an evaluator directory: a trained one, or the published files ([`import::PublishedFiles`]).
    /// `fallback_stats` normalise motions for a published evaluator whose directory has no `meta/mean.npy`
    /// and `meta/std.npy` (pass the dataset's Mean/Std, which for HumanML3D are the evaluator's).
    ///
    /// # Errors
    /// When the directory is neither, or a file is missing, corrupt or of the wrong shape.
    pub fn load(dir: &Path, fallback_stats: Option<&MeanStd>, device: &B::Device) -> Result<Self, EvaluatorError> {
        if let Some(files) = import::PublishedFiles::find(dir) {
            return import::load_published(&files, fallback_stats, device);
        }
        train::load_trained(dir, device)
    }

    /// Width of the embeddings.
    pub fn dim(&self) -> usize {
        self.config.dim_coemb_hidden
    }

    /// Text embeddings, row-major `captions.len() × dim()`, `batch_size` captions at a time.
    ///
    /// # Errors
    /// [`EvaluatorError::InvalidConfig`] for a zero batch size.
    pub fn embed_captions(
        &self,
        captions: &[&Caption],
        batch_size: usize,
        device: &B::Device,
    ) -> Result<Vec<f32>, EvaluatorError> {
        if batch_size == 0 {
            return Err(EvaluatorError::InvalidConfig { field: "batch_size", reason: "must be positive".into() });
        }
        let mut out = Vec::with_capacity(captions.len() * self.dim());
        for chunk in captions.chunks(batch_size) {
            let text = TextBatch::new(&self.vocabulary, chunk, self.config.max_text_len);
            out.extend(self.nets.embed_text(&text, device).into_data().iter::<f32>());
        }
        Ok(out)
    }

    /// Motion embeddings of de-normalised features (each `frames × dim_pose`, row-major), `batch_size`
    /// motions at a time, row-major `motions.len() × dim()`.
    ///
    /// Each motion is cut to a multiple of 4 frames from its start, normalised with [`Evaluator::stats`],
    /// stripped of its foot contacts and zero-padded, giving the latents of Guo et al.'s padding to 196 frames
    /// ([`EvaluatorConfig::max_motion_length`]).
    ///
    /// # Errors
    /// [`EvaluatorError::Motion`] for a motion of the wrong width or shorter than 4 frames.
    pub fn embed_motions(
        &self,
        motions: &[&[f32]],
        batch_size: usize,
        device: &B::Device,
    ) -> Result<Vec<f32>, EvaluatorError> {
        if batch_size == 0 {
            return Err(EvaluatorError::InvalidConfig { field: "batch_size", reason: "must be positive".into() });
        }
        let (dim, unit) = (self.config.dim_pose, self.config.unit_length);
        for (index, m) in motions.iter().enumerate() {
            if !m.len().is_multiple_of(dim) {
                return Err(EvaluatorError::Motion {
                    index,
                    reason: format!("{} values are not frames of {dim} features", m.len()),
                });
            }
            if m.len() / dim < unit {
                return Err(EvaluatorError::Motion {
                    index,
                    reason: format!("{} frames; the evaluator needs at least {unit}", m.len() / dim),
                });
            }
        }
        let mut out = Vec::with_capacity(motions.len() * self.dim());
        for chunk in motions.chunks(batch_size) {
            let (x, lengths) = self.motion_batch(chunk, device);
            out.extend(self.nets.embed_motion(x, &lengths, unit).into_data().iter::<f32>());
        }
        Ok(out)
    }

    /// `[batch, frames, movement_input]` normalised, cut and padded; with the lengths in frames.
    fn motion_batch(&self, motions: &[&[f32]], device: &B::Device) -> (Tensor<B, 3>, Vec<usize>) {
        motion_tensor(&self.config, &self.stats, motions, true, device)
    }
}

/// Motions as the movement encoder takes them: `normalize` them with `stats` (or take them as normalised),
/// cut to a multiple of the unit length, drop the foot contacts, pad with zeros. Motions must be at least
/// one unit long and of width `dim_pose`.
pub(crate) fn motion_tensor<B: Backend>(
    config: &EvaluatorConfig,
    stats: &MeanStd,
    motions: &[&[f32]],
    normalize: bool,
    device: &B::Device,
) -> (Tensor<B, 3>, Vec<usize>) {
    let (dim, unit, input) = (config.dim_pose, config.unit_length, config.movement_input());
    let lengths: Vec<usize> = motions.iter().map(|m| m.len() / dim / unit * unit).collect();
    let longest = lengths.iter().copied().max().unwrap_or(unit).max(unit);
    let frames = (longest + unit).min(config.max_motion_length.max(longest));
    let mut data = vec![0f32; motions.len() * frames * input];
    for (b, (m, &n)) in motions.iter().zip(&lengths).enumerate() {
        let mut values = m[..n * dim].to_vec();
        if normalize {
            stats.normalize(&mut values);
        }
        for t in 0..n {
            let dst = (b * frames + t) * input;
            data[dst..dst + input].copy_from_slice(&values[t * dim..t * dim + input]);
        }
    }
    (Tensor::from_data(TensorData::new(data, [motions.len(), frames, input]), device), lengths)
}

/// Number of parameters of the networks.
pub fn num_params<B: Backend>(nets: &EvaluatorNets<B>) -> usize {
    nets.num_params()
}
