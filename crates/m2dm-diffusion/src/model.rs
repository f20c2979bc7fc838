//! The text-to-token model: a text encoder and the denoiser, trained together.
//!
//! [`TextToTokens`] pairs the built-in word encoder ([`WordEncoder`]) with the [`Denoiser`]. The sampler and the
//! training loop see it through [`Denoise`], so a model with a frozen pretrained text encoder (CLIP, issue 8), or
//! a test oracle, can stand in.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::backend::Backend;
use burn::tensor::{Bool, Int, Tensor};
use m2dm_core::text::{TextEncoder, TextFeatures, Vocabulary, WordEncoder, WordEncoderConfig};

use crate::Error;
use crate::denoiser::{Denoiser, DenoiserConfig};

/// What the sampler and the training loop need of a model: text features, and `log p(x0 | x_t, text)`.
pub trait Denoise<B: Backend> {
    /// Codebook size `K`.
    fn num_codes(&self) -> usize;
    /// Longest token sequence `N` the model takes.
    fn max_tokens(&self) -> usize;
    /// Text features of a batch of captions.
    ///
    /// # Errors
    ///
    /// What the text encoder reports (an empty caption, for one).
    fn encode_text(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>, Error>;
    /// `log p(x0 | x_t, text)` over the `K + 1` codes and `[PAD]`, `[B, N, K + 1]`, for token ids `x_t` `[B, N]`
    /// at steps `t` `[B]`. Rows with `drop_text` set ignore the text (the unconditional model of classifier-free
    /// guidance).
    fn log_x0(
        &self,
        x_t: Tensor<B, 2, Int>,
        t: Tensor<B, 1, Int>,
        text: &TextFeatures<B>,
        drop_text: Tensor<B, 1, Bool>,
    ) -> Tensor<B, 3>;
}

/// Architecture of a [`TextToTokens`] model.
#[derive(Config, Debug, PartialEq)]
pub struct TextToTokensConfig {
    /// The word-level text encoder.
    pub text: WordEncoderConfig,
    /// The denoiser. Its `text_dim` must equal the text encoder's `dim`.
    pub denoiser: DenoiserConfig,
}

impl TextToTokensConfig {
    /// Checks that the parts fit together.
    ///
    /// # Errors
    ///
    /// [`Error::Model`] when the denoiser's text width is not the text encoder's width.
    pub fn validate(&self) -> Result<(), Error> {
        if self.denoiser.text_dim != self.text.dim {
            return Err(Error::Model(format!(
                "the denoiser's text_dim ({}) differs from the text encoder's dim ({})",
                self.denoiser.text_dim, self.text.dim
            )));
        }
        Ok(())
    }

    /// A model with fresh weights and the given vocabulary (its size must be `text.vocab_size`).
    ///
    /// # Errors
    ///
    /// What [`validate`](Self::validate) reports, and [`Error::Model`] when the vocabulary's size is not the
    /// configured one.
    pub fn init<B: Backend>(&self, vocabulary: Vocabulary, device: &B::Device) -> Result<TextToTokens<B>, Error> {
        self.validate()?;
        if vocabulary.len() != self.text.vocab_size {
            return Err(Error::Model(format!(
                "the vocabulary has {} words but the text encoder is configured for {}",
                vocabulary.len(),
                self.text.vocab_size
            )));
        }
        Ok(TextToTokens { text: self.text.try_init(vocabulary, device)?, denoiser: self.denoiser.try_init(device)? })
    }
}

/// The built-in text-to-token model: [`WordEncoder`] + [`Denoiser`], trained jointly.
#[derive(Module, Debug)]
pub struct TextToTokens<B: Backend> {
    /// The text encoder.
    pub text: WordEncoder<B>,
    /// The denoiser.
    pub denoiser: Denoiser<B>,
}

impl<B: Backend> Denoise<B> for TextToTokens<B> {
    fn num_codes(&self) -> usize {
        self.denoiser.num_codes()
    }

    fn max_tokens(&self) -> usize {
        self.denoiser.max_tokens()
    }

    fn encode_text(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>, Error> {
        Ok(self.text.encode(texts, device)?)
    }

    fn log_x0(
        &self,
        x_t: Tensor<B, 2, Int>,
        t: Tensor<B, 1, Int>,
        text: &TextFeatures<B>,
        drop_text: Tensor<B, 1, Bool>,
    ) -> Tensor<B, 3> {
        self.denoiser.forward(x_t, t, text, drop_text)
    }
}
