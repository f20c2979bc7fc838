//! The text-to-token models: a text encoder and the denoiser.
//!
//! [`TextToTokens`] pairs the built-in word encoder ([`WordEncoder`]) with the [`Denoiser`], trained together.
//! [`FrozenTextToTokens`] conditions the denoiser on a frozen pretrained encoder (CLIP, MiniLM) through a
//! per-caption cache ([`FrozenTextEncoder`]): only the denoiser is trained and saved. [`DiffusionModel`] is either,
//! as a run loads it. The sampler and the training loop see them through [`Denoise`], so a test oracle can stand
//! in too.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::backend::Backend;
use burn::tensor::{Bool, Int, Tensor};
use m2dm_text::{FrozenTextEncoder, TextEncoder, TextFeatures, Vocabulary, WordEncoder, WordEncoderConfig};

use crate::Error;
use crate::denoiser::{Denoiser, DenoiserConfig, DenoiserContext, TimeConditioning};

/// What the sampler and the training loop need of a model: text features, and `log p(x0 | x_t, text)`.
///
/// The text's part of the model is split out ([`context`](Self::context)) so that the sampler prepares it once per
/// call and reuses it at every reverse step ([`log_x0_with_context`](Self::log_x0_with_context)), and so is the
/// timestep's part ([`time`](Self::time)), which the sampler computes for all the steps it visits at once and reads
/// a row of at each ([`time_row`](Self::time_row)); [`log_x0`](Self::log_x0) is the three in one, for training.
pub trait Denoise<B: Backend> {
    /// The text conditioning as the model reads it at every step (for [`TextToTokens`], the projected text tokens
    /// and their padding mask, [`DenoiserContext`]).
    type Context;
    /// The timestep conditioning of steps as the model reads it (for [`TextToTokens`], every AdaLN's scale and
    /// shift, [`TimeConditioning`]), one row per step.
    type Time;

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
    /// The step-independent part of [`log_x0`](Self::log_x0) for a batch of text features: rows with `drop_text`
    /// set get the unconditional model's conditioning (classifier-free guidance).
    fn context(&self, text: &TextFeatures<B>, drop_text: Tensor<B, 1, Bool>) -> Self::Context;
    /// The step-dependent part of [`log_x0`](Self::log_x0) for the steps `t` `[rows]`, all at once.
    fn time(&self, t: Tensor<B, 1, Int>) -> Self::Time;
    /// Row `index` of `time`: one step's conditioning, for every row of a batch.
    fn time_row(&self, time: &Self::Time, index: usize) -> Self::Time;
    /// `log p(x0 | x_t, text)` `[B, N, K + 1]` with the text's part done by [`context`](Self::context) and the
    /// timestep's by [`time`](Self::time): `B` rows of it (one step per row), or one
    /// ([`time_row`](Self::time_row), the same step for all).
    fn log_x0_with_context(&self, x_t: Tensor<B, 2, Int>, time: &Self::Time, context: &Self::Context) -> Tensor<B, 3>;
    /// `log p(x0 | x_t, text)` over the `K + 1` codes and `[PAD]`, `[B, N, K + 1]`, for token ids `x_t` `[B, N]`
    /// at steps `t` `[B]`. Rows with `drop_text` set ignore the text (the unconditional model of classifier-free
    /// guidance).
    fn log_x0(
        &self,
        x_t: Tensor<B, 2, Int>,
        t: Tensor<B, 1, Int>,
        text: &TextFeatures<B>,
        drop_text: Tensor<B, 1, Bool>,
    ) -> Tensor<B, 3> {
        self.log_x0_with_context(x_t, &self.time(t), &self.context(text, drop_text))
    }
}

/// A [`Denoiser`] with a text encoder in front: the models of this module, which differ only in how they encode
/// text. Implementing it gives [`Denoise`], with everything but the text features
/// ([`text_features`](Self::text_features)) done by the denoiser.
pub trait DenoiserWithText<B: Backend> {
    /// The denoiser.
    fn denoiser(&self) -> &Denoiser<B>;
    /// Text features of a batch of captions: what [`Denoise::encode_text`] gives.
    ///
    /// # Errors
    ///
    /// What the text encoder reports (an empty caption, for one).
    fn text_features(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>, Error>;
}

impl<B: Backend, M: DenoiserWithText<B>> Denoise<B> for M {
    type Context = DenoiserContext<B>;
    type Time = TimeConditioning<B>;

    fn num_codes(&self) -> usize {
        self.denoiser().num_codes()
    }

    fn max_tokens(&self) -> usize {
        self.denoiser().max_tokens()
    }

    fn encode_text(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>, Error> {
        self.text_features(texts, device)
    }

    fn context(&self, text: &TextFeatures<B>, drop_text: Tensor<B, 1, Bool>) -> DenoiserContext<B> {
        self.denoiser().context(text, drop_text)
    }

    fn time(&self, t: Tensor<B, 1, Int>) -> TimeConditioning<B> {
        self.denoiser().time(t)
    }

    fn time_row(&self, time: &TimeConditioning<B>, index: usize) -> TimeConditioning<B> {
        time.row(index)
    }

    fn log_x0_with_context(
        &self,
        x_t: Tensor<B, 2, Int>,
        time: &TimeConditioning<B>,
        context: &DenoiserContext<B>,
    ) -> Tensor<B, 3> {
        self.denoiser().forward_at(x_t, time, context)
    }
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

impl<B: Backend> DenoiserWithText<B> for TextToTokens<B> {
    fn denoiser(&self) -> &Denoiser<B> {
        &self.denoiser
    }

    fn text_features(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>, Error> {
        Ok(self.text.encode(texts, device)?)
    }
}

/// The denoiser conditioned on a frozen pretrained text encoder: only the denoiser has parameters (its record is
/// the [`Denoiser`]'s, under `denoiser`); the encoder's features come from a per-caption cache.
#[derive(Module, Debug)]
pub struct FrozenTextToTokens<B: Backend> {
    /// The denoiser.
    pub denoiser: Denoiser<B>,
    /// The frozen encoder and its cache (not a parameter, not saved).
    #[module(skip)]
    pub text: FrozenTextEncoder,
}

impl<B: Backend> FrozenTextToTokens<B> {
    /// A model with a fresh denoiser conditioned on `text`.
    ///
    /// # Errors
    ///
    /// What [`DenoiserConfig::validate`] reports, and [`Error::Model`] when the denoiser's `text_dim` is not the
    /// encoder's width.
    pub fn new(
        denoiser: &DenoiserConfig,
        text: FrozenTextEncoder,
        device: &B::Device,
    ) -> Result<FrozenTextToTokens<B>, Error> {
        let dim = TextEncoder::<B>::dim(&text);
        if denoiser.text_dim != dim {
            return Err(Error::Model(format!(
                "the denoiser's text_dim ({}) differs from the width of {} ({dim})",
                denoiser.text_dim,
                text.name()
            )));
        }
        Ok(FrozenTextToTokens { denoiser: denoiser.try_init(device)?, text })
    }
}

impl<B: Backend> DenoiserWithText<B> for FrozenTextToTokens<B> {
    fn denoiser(&self) -> &Denoiser<B> {
        &self.denoiser
    }

    fn text_features(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>, Error> {
        Ok(self.text.encode(texts, device)?)
    }
}

/// A trained text-to-token model of either kind, as [`load_run`](crate::train::load_run) gives it.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // One per loaded run; boxing would buy nothing.
pub enum DiffusionModel<B: Backend> {
    /// The built-in word encoder and the denoiser.
    Words(TextToTokens<B>),
    /// A frozen pretrained encoder and the denoiser.
    Frozen(FrozenTextToTokens<B>),
}

impl<B: Backend> DenoiserWithText<B> for DiffusionModel<B> {
    fn denoiser(&self) -> &Denoiser<B> {
        match self {
            DiffusionModel::Words(m) => &m.denoiser,
            DiffusionModel::Frozen(m) => &m.denoiser,
        }
    }

    fn text_features(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>, Error> {
        match self {
            DiffusionModel::Words(m) => m.text_features(texts, device),
            DiffusionModel::Frozen(m) => m.text_features(texts, device),
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::backend::NdArray;
    use burn::tensor::TensorData;

    use super::*;

    type TestBackend = NdArray<f32>;

    #[test]
    fn one_context_and_one_time_conditioning_serve_every_step() {
        let device = Default::default();
        let captions = ["a person walks forward", "someone jumps"];
        let vocabulary = Vocabulary::build(captions, 1);
        let text = WordEncoderConfig::new(vocabulary.len()).with_dim(16).with_layers(1).with_heads(2);
        let denoiser = DenoiserConfig::tiny(5, 16).with_dim(16).with_heads(2).with_layers(1).with_max_tokens(6);
        let model = TextToTokensConfig::new(text, denoiser).init::<TestBackend>(vocabulary, &device).unwrap();
        let features = model.encode_text(&captions, &device).unwrap();
        let drop = Tensor::<TestBackend, 1, Bool>::from_data(TensorData::new(vec![false, true], [2]), &device);
        let context = model.context(&features, drop.clone());
        let x_t = Tensor::<TestBackend, 2, Int>::from_data(
            TensorData::new(vec![0i64, 6, 6, 2, 5, 6, 6, 6, 1, 4, 6, 3], [2, 6]),
            &device,
        );
        let steps = [100i64, 37, 1];
        // The steps' conditioning computed once for all three, as the sampler does; each step reads its row.
        let time = model.time(Tensor::from_data(TensorData::new(steps.to_vec(), [3]), &device));
        for (index, t) in steps.into_iter().enumerate() {
            let t = Tensor::<TestBackend, 1, Int>::from_data(TensorData::new(vec![t, t], [2]), &device);
            let once = model.log_x0(x_t.clone(), t.clone(), &features, drop.clone()).into_data();
            let reused = model.log_x0_with_context(x_t.clone(), &model.time(t), &context).into_data();
            assert_eq!(once, reused);
            let row = model.log_x0_with_context(x_t.clone(), &model.time_row(&time, index), &context).into_data();
            assert_eq!(once, row, "step {index}");
        }
    }
}
