//! Text conditioning: the [`TextEncoder`] trait the diffusion model is conditioned through, and the built-in
//! word-level encoder ([`WordEncoder`] over a [`Vocabulary`] built from the training captions).
//!
//! The trait yields what a cross-attending denoiser needs ([`TextFeatures`]: one feature vector per token, a
//! padding mask, and a pooled vector), so that a frozen pretrained encoder (CLIP, as M2DM uses, §4.1) can stand in
//! for the built-in one later. The built-in encoder works offline: it is the default for the embedded synthetic
//! data, is trained jointly with the denoiser, and its vocabulary is saved with the model.
//!
//! Pretrained, frozen encoders loaded from HuggingFace checkpoints: CLIP's text tower ([`clip`],
//! [`ClipTextEncoder`]) and BERT with sentence-transformers' mean pooling, as all-MiniLM-L6-v2 ([`bert`],
//! [`BertTextEncoder`]), with their tokenisers ([`tokenizer`]). A diffusion model conditions on them through
//! [`FrozenTextEncoder`], which computes each caption's features once ([`frozen`]).

pub mod bert;
pub mod clip;
pub mod error;
pub mod frozen;
mod hf;
pub mod tokenizer;
mod vocabulary;
mod word_encoder;

use burn::tensor::{Bool, Tensor, backend::Backend};

pub use bert::{BertConfig, BertModel, BertTextEncoder};
pub use clip::{ClipTextConfig, ClipTextEncoder, ClipTextModel};
pub use frozen::{CaptionFeatures, FrozenTextEncoder, PretrainedText, TextEncoderChoice};
pub use tokenizer::{TextTokenizer, TokenBatch};
pub use vocabulary::{PAD, PAD_ID, UNK, UNK_ID, Vocabulary, split_words};
pub use word_encoder::{WordEncoder, WordEncoderConfig};

pub use error::{Error, MisshapenTensor, Result};

/// Features of a batch of captions, as a [`TextEncoder`] yields them.
///
/// Padded positions carry no information: consumers mask them (burn's `mask_pad` convention), and the built-in
/// encoder also sets their features to zero.
#[derive(Clone, Debug)]
pub struct TextFeatures<B: Backend> {
    /// One feature vector per token, `[batch, tokens, dim]`.
    pub tokens: Tensor<B, 3>,
    /// `[batch, tokens]`, `true` at padding positions (burn's `mask_pad` convention).
    pub padding: Tensor<B, 2, Bool>,
    /// One vector per caption, `[batch, dim]` (the built-in encoder: the mean over its unpadded tokens).
    pub pooled: Tensor<B, 2>,
}

/// A text encoder: captions in, [`TextFeatures`] out.
pub trait TextEncoder<B: Backend> {
    /// Width `D` of the token features and of the pooled vector.
    fn dim(&self) -> usize;

    /// Encodes a batch of captions on `device`.
    ///
    /// # Shapes
    ///
    /// - `texts`: `batch` captions
    /// - output: tokens `[batch, L, D]`, padding `[batch, L]`, pooled `[batch, D]`, where `L` is the longest
    ///   caption's token count (after any truncation the encoder applies)
    ///
    /// # Errors
    ///
    /// [`Error::EmptyCaption`] naming the first caption that is empty after trimming (or has no words), and
    /// [`m2dm_core::Error::Invalid`] (as [`Error::Core`]) for an empty batch.
    fn encode(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>>;
}
