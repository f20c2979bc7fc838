//! The denoising transformer: `log p_θ(x0 | x_t, t, text)` for every position of a token sequence (M2DM §3.2,
//! §4.1: 12 layers, 8 heads, width 512).
//!
//! The architecture is VQ-Diffusion's text-to-image transformer (Gu et al., CVPR 2022; `Text2ImageTransformer` and
//! `Block` in `image_synthesis/modeling/transformers/transformer_utils.py` of microsoft/VQ-Diffusion), over a 1-D
//! token sequence:
//!
//! 1. token embedding over the `K + 2` categories (codes, `[PAD]`, `[MASK]`) plus a learned positional embedding;
//! 2. the timestep `t` as a sinusoidal embedding → MLP (Linear, SiLU, Linear) → SiLU, shared by all blocks; each
//!    block's adaptive layer norms turn it into a scale and a shift ([`AdaLayerNorm`]);
//! 3. the text token features projected `text_dim → dim` once (the *context*, [`DenoiserContext`]), cross-attended
//!    by every block with the text's padding mask ([`DenoiserBlock`]);
//! 4. a final LayerNorm → Linear(`dim`, `K + 1`) → log-softmax over the codes and `[PAD]` (never `[MASK]`).
//!
//! Where we differ from VQ-Diffusion, and why:
//! - VQ-Diffusion feeds each AdaLN the raw sinusoid through SiLU and its own Linear; we put a shared two-layer MLP
//!   in front (as DiT does), which gives the timestep a learned embedding at the cost of two `dim × dim` layers.
//! - VQ-Diffusion rescales `t` by `4000 / T` before the sinusoid; we use `t` as is (the sinusoid of "Attention Is
//!   All You Need" with base 10000, as DDPM), which keeps the sinusoid's arguments small (at most `T`) and so its
//!   float32 values accurate and equal across backends, and makes the denoiser independent of `T`.
//! - The null context of classifier-free guidance is one learned vector in the projected space followed by padding
//!   (VQ-Diffusion learns a full-length null sequence of text features).
//!
//! Weights are initialised as VQ-Diffusion's `_init_weights`: linear layers and embeddings from N(0, 0.02) (burn's
//! linear layers draw their biases from the same initializer, where VQ-Diffusion zeroes them), layer norms at
//! identity.
//!
//! # Precomputing the text
//!
//! Sampling calls the denoiser 25–100 times with the same text. [`Denoiser::context`] does the text's part once
//! (projection, null context, padding, and each block's cross-attention key and value heads) and
//! [`Denoiser::forward_with_context`] the rest; [`Denoiser::forward`] is the two in one.
//!
//! # Precomputing the steps
//!
//! The timestep's part (the sinusoid, the MLP and every AdaLN's scale and shift) depends on `t` alone.
//! [`Denoiser::time`] computes it for a set of steps at once, one product per layer for all of them: a sampling
//! run asks for the steps it visits before the first, and [`Denoiser::forward_at`] reads a step's row. Computed a
//! step at a time, each of the 24 AdaLN layers was a product of one row by a `dim × 2·dim` weight at every step: on
//! the CPU about 4% of a paper-sized step, memory-bound (50 MB of weights read for 12.6 M multiply-adds).

mod block;
#[cfg(test)]
mod tests;

use burn::config::Config;
use burn::module::{Initializer, Module, Param};
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::backend::Backend;
use burn::tensor::{Bool, Int, Tensor, TensorData};
use m2dm_core::nn::linear;
use m2dm_core::ops;
use m2dm_text::TextFeatures;

pub use block::{AdaLayerNorm, BlockTime, CrossKeys, DenoiserBlock, Modulation};

use crate::Error;

/// Standard deviation of the initial weights (VQ-Diffusion's `_init_weights`).
const INIT_STD: f64 = 0.02;

/// Configuration of the [`Denoiser`] (M2DM §4.1: 12 layers, 8 heads, width 512).
///
/// The codebook size and the text width are required ([`new`](Self::new)); the other fields default to the
/// paper's model. [`humanml3d`](Self::humanml3d) is the paper's preset and [`tiny`](Self::tiny) a small one for
/// tests and the demo.
#[derive(Config, Debug, PartialEq)]
pub struct DenoiserConfig {
    /// Codebook size `K`. The model reads `K + 2` categories (codes `0..K`, `[PAD]` = `K`, `[MASK]` = `K + 1`) and
    /// predicts `K + 1` (codes and `[PAD]`).
    pub num_codes: usize,
    /// Width of the text token features the model is conditioned on (the text encoder's `dim`).
    pub text_dim: usize,
    /// Longest token sequence `N`: 49 tokens for 196 frames at the VQ-VAE's downsampling of 4.
    #[config(default = 49)]
    pub max_tokens: usize,
    /// Transformer width. Paper: 512. Must be even and at least 4 (the timestep sinusoid has `dim / 2` frequencies).
    #[config(default = 512)]
    pub dim: usize,
    /// Transformer blocks. Paper: 12.
    #[config(default = 12)]
    pub layers: usize,
    /// Attention heads; must divide `dim`. Paper: 8.
    #[config(default = 8)]
    pub heads: usize,
    /// Hidden width of each block's MLP (4 · 512, VQ-Diffusion's `mlp_hidden_times = 4`).
    #[config(default = 2048)]
    pub ff_dim: usize,
    /// Dropout on attention scores and on every residual branch, active only on autodiff backends. 0 by default:
    /// VQ-Diffusion's text-to-image transformer trains without dropout (`attn_pdrop = resid_pdrop = 0`), and the
    /// text dropout of classifier-free guidance already regularises the conditioning.
    #[config(default = 0.0)]
    pub dropout: f64,
}

impl DenoiserConfig {
    /// The paper's denoiser for HumanML3D (and KIT-ML): 12 layers, 8 heads, width 512, MLP 2048, 49 tokens.
    pub fn humanml3d(num_codes: usize, text_dim: usize) -> Self {
        Self::new(num_codes, text_dim)
    }

    /// A small denoiser for tests and the demo: 2 layers, 4 heads, width 64, MLP 128, 49 tokens.
    pub fn tiny(num_codes: usize, text_dim: usize) -> Self {
        Self::new(num_codes, text_dim).with_dim(64).with_layers(2).with_heads(4).with_ff_dim(128)
    }

    /// Checks the fields: `num_codes`, `text_dim`, `max_tokens`, `heads`, `ff_dim` at least 1; `dim` even and at
    /// least 4; `heads` dividing `dim`; `dropout` in `[0, 1)`; `num_codes + 2` ids fitting the 32-bit ints of GPU
    /// backends.
    ///
    /// # Errors
    ///
    /// [`Error::Model`] naming the field at fault.
    pub fn validate(&self) -> Result<(), Error> {
        let invalid = |field: &str, problem: String| Err(Error::Model(format!("denoiser `{field}` {problem}")));
        for (field, value) in [
            ("num_codes", self.num_codes),
            ("text_dim", self.text_dim),
            ("max_tokens", self.max_tokens),
            ("heads", self.heads),
            ("ff_dim", self.ff_dim),
        ] {
            if value == 0 {
                return invalid(field, "must be at least 1, got 0".into());
            }
        }
        if self.dim < 4 || !self.dim.is_multiple_of(2) {
            return invalid("dim", format!("must be even and at least 4, got {}", self.dim));
        }
        if !self.dim.is_multiple_of(self.heads) {
            return invalid("heads", format!("({}) must divide dim ({})", self.heads, self.dim));
        }
        if self.num_codes >= i32::MAX as usize - 2 {
            return invalid("num_codes", format!("must be below {}, got {}", i32::MAX - 2, self.num_codes));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return invalid("dropout", format!("must be in [0, 1), got {}", self.dropout));
        }
        Ok(())
    }

    /// Validates the config and builds the denoiser with fresh weights on `device`.
    ///
    /// Parameters are lazy in burn (drawn on first use): load a trained model's record with
    /// [`Module::load_record`].
    ///
    /// # Errors
    ///
    /// What [`validate`](Self::validate) reports.
    pub fn try_init<B: Backend>(&self, device: &B::Device) -> Result<Denoiser<B>, Error> {
        self.validate()?;
        let normal = Initializer::Normal { mean: 0.0, std: INIT_STD };
        let linear = |i, o| LinearConfig::new(i, o).with_initializer(normal.clone()).init(device);
        let dim = self.dim;
        Ok(Denoiser {
            token_embedding: EmbeddingConfig::new(self.num_codes + 2, dim)
                .with_initializer(normal.clone())
                .init(device),
            position: normal.init([self.max_tokens, dim], device),
            time_in: linear(dim, dim),
            time_out: linear(dim, dim),
            text_projection: linear(self.text_dim, dim),
            null_text: normal.init([dim], device),
            blocks: (0..self.layers).map(|_| DenoiserBlock::new(self, &normal, device)).collect(),
            norm: LayerNormConfig::new(dim).init(device),
            logits: linear(dim, self.num_codes + 1),
            num_codes: self.num_codes,
            max_tokens: self.max_tokens,
            text_dim: self.text_dim,
            dim,
        })
    }

    /// [`try_init`](Self::try_init) for a config known to be valid.
    ///
    /// # Panics
    ///
    /// If the config is invalid ([`validate`](Self::validate) it first when it comes from a user).
    pub fn init<B: Backend>(&self, device: &B::Device) -> Denoiser<B> {
        self.try_init(device).unwrap_or_else(|e| panic!("cannot build the denoiser: {e}"))
    }
}

/// The text conditioning of a batch as the blocks read it: the projected text tokens (or the null context for
/// rows whose text is dropped), their padding mask, and each block's cross-attention key and value heads of them.
/// Made by [`Denoiser::context`]; reuse it across the steps of a sampling run.
#[derive(Clone, Debug)]
pub struct DenoiserContext<B: Backend> {
    /// `[batch, L, dim]`.
    pub tokens: Tensor<B, 3>,
    /// `[batch, L]`, `true` at padding.
    pub padding: Tensor<B, 2, Bool>,
    /// One per block, in order: [`DenoiserBlock::cross_keys`] of `tokens`.
    pub cross: Vec<CrossKeys<B>>,
}

/// The timestep conditioning of a set of steps as the blocks read it: each block's [`BlockTime`], one row per step
/// (or per batch item). Made by [`Denoiser::time`].
#[derive(Clone, Debug)]
pub struct TimeConditioning<B: Backend> {
    /// One per block, in order.
    pub blocks: Vec<BlockTime<B>>,
    rows: usize,
}

impl<B: Backend> TimeConditioning<B> {
    /// The steps (or batch items) it holds.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Row `index` alone: the conditioning of one step for every item of a batch.
    ///
    /// # Panics
    ///
    /// If `index` is not below [`rows`](Self::rows).
    pub fn row(&self, index: usize) -> Self {
        assert!(index < self.rows, "denoiser: step {index} of a time conditioning of {} steps", self.rows);
        Self { blocks: self.blocks.iter().map(|b| b.row(index)).collect(), rows: 1 }
    }
}

/// The denoising transformer of M2DM: `log p_θ(x0 | x_t, t, text)`. See the [module documentation](self).
#[derive(Module, Debug)]
pub struct Denoiser<B: Backend> {
    /// `K + 2 → dim`.
    pub(crate) token_embedding: Embedding<B>,
    /// Learned positional embedding, `[max_tokens, dim]`.
    position: Param<Tensor<B, 2>>,
    /// The timestep MLP: sinusoid → `time_in` → SiLU → `time_out`.
    time_in: Linear<B>,
    time_out: Linear<B>,
    /// `text_dim → dim`.
    pub(crate) text_projection: Linear<B>,
    /// The null context's one token, `[dim]`.
    pub(crate) null_text: Param<Tensor<B, 1>>,
    pub(crate) blocks: Vec<DenoiserBlock<B>>,
    norm: LayerNorm<B>,
    /// `dim → K + 1`.
    logits: Linear<B>,
    num_codes: usize,
    max_tokens: usize,
    text_dim: usize,
    dim: usize,
}

impl<B: Backend> Denoiser<B> {
    /// Codebook size `K`.
    pub fn num_codes(&self) -> usize {
        self.num_codes
    }

    /// Longest token sequence `N` the model takes.
    pub fn max_tokens(&self) -> usize {
        self.max_tokens
    }

    /// Width of the text token features it expects.
    pub fn text_dim(&self) -> usize {
        self.text_dim
    }

    /// `log p_θ(x0 | x_t, t, text)` over the `K + 1` regular categories (codes, then `[PAD]`).
    ///
    /// Rows with `drop_text` set ignore their text entirely: it is replaced by the learned null context (the
    /// unconditional model of classifier-free guidance, for the training drop and the unconditional pass).
    ///
    /// # Shapes
    ///
    /// - `x_t`: `[batch, N]`, ids in `0..K + 2` (`K` is `[PAD]`, `K + 1` `[MASK]`), `1 ≤ N ≤ max_tokens`
    /// - `t`: `[batch]`, diffusion steps (`1..=T`)
    /// - `text`: tokens `[batch, L, text_dim]`, padding `[batch, L]` (from a
    ///   [`TextEncoder`](m2dm_text::TextEncoder)); the pooled vector is not used
    /// - `drop_text`: `[batch]`
    /// - output: `[batch, N, K + 1]`, log-probabilities (log-softmax over the last dimension)
    ///
    /// # Panics
    ///
    /// If the shapes disagree, as burn's own modules do. Ids outside `0..K + 2` are not checked (that would need a
    /// read back): ndarray panics on them, GPU backends read undefined rows.
    pub fn forward(
        &self,
        x_t: Tensor<B, 2, Int>,
        t: Tensor<B, 1, Int>,
        text: &TextFeatures<B>,
        drop_text: Tensor<B, 1, Bool>,
    ) -> Tensor<B, 3> {
        let context = self.context(text, drop_text);
        self.forward_with_context(x_t, t, &context)
    }

    /// The text's part of [`forward`](Self::forward): project the text tokens to the model width, give rows with
    /// `drop_text` set the null context (the learned null token, then padding) instead, and compute each block's
    /// cross-attention key and value heads of the result.
    ///
    /// # Shapes
    ///
    /// - `text`: tokens `[batch, L, text_dim]`, padding `[batch, L]`
    /// - `drop_text`: `[batch]`
    /// - output: tokens `[batch, max(L, 1), dim]`, padding `[batch, max(L, 1)]`
    ///
    /// # Panics
    ///
    /// If the shapes disagree.
    pub fn context(&self, text: &TextFeatures<B>, drop_text: Tensor<B, 1, Bool>) -> DenoiserContext<B> {
        let [batch, len, width] = text.tokens.dims();
        assert_eq!(
            width, self.text_dim,
            "denoiser: text features are {width} wide, the model expects {}",
            self.text_dim
        );
        assert_eq!(text.padding.dims(), [batch, len], "denoiser: text padding mask shape differs from the tokens'");
        assert_eq!(drop_text.dims(), [batch], "denoiser: drop_text must hold one flag per batch item");
        let device = text.tokens.device();
        let (mut tokens, mut padding) = (text.tokens.clone(), text.padding.clone());
        if len == 0 {
            // No token to put the null context in: one padded position.
            tokens = Tensor::zeros([batch, 1, width], &device);
            padding = Tensor::from_data(TensorData::new(vec![true; batch], [batch, 1]), &device);
        }
        let len = len.max(1);
        let projected = linear(&self.text_projection, tokens); // [batch, L, dim]
        let null = self.null_text.val().reshape([1, 1, self.dim]);
        let null =
            if len > 1 { Tensor::cat(vec![null, Tensor::zeros([1, len - 1, self.dim], &device)], 1) } else { null };
        let drop3 = drop_text.clone().reshape([batch, 1, 1]).expand([batch, len, self.dim]);
        let tokens = projected.mask_where(drop3, null.expand([batch, len, self.dim])); // [batch, L, dim]
        let null_padding: Vec<bool> = (0..len).map(|i| i > 0).collect();
        let null_padding = Tensor::<B, 2, Bool>::from_data(TensorData::new(null_padding, [1, len]), &device);
        let drop2 = drop_text.reshape([batch, 1]).expand([batch, len]);
        // [batch, L]: the text's own mask where kept, the null context's where dropped.
        let padding =
            padding.bool_and(drop2.clone().bool_not()).bool_or(drop2.bool_and(null_padding.expand([batch, len])));
        let cross = self.blocks.iter().map(|block| block.cross_keys(tokens.clone())).collect();
        DenoiserContext { tokens, padding, cross }
    }

    /// The timestep's part of [`forward`](Self::forward) for the steps `t` `[rows]` (`0..=T`): the sinusoid, the
    /// timestep MLP and every block's AdaLN scale and shift, one product per layer for all rows.
    pub fn time(&self, t: Tensor<B, 1, Int>) -> TimeConditioning<B> {
        let rows = t.dims()[0];
        let time = linear(&self.time_in, timestep_sinusoid(t, self.dim)); // [rows, dim]
        let time = silu(linear(&self.time_out, silu(time))); // what every AdaLN reads
        TimeConditioning { blocks: self.blocks.iter().map(|block| block.time(time.clone())).collect(), rows }
    }

    /// [`forward`](Self::forward) with the text's part done by [`context`](Self::context).
    ///
    /// # Shapes
    ///
    /// - `x_t`: `[batch, N]`, `t`: `[batch]`, `context`: as [`context`](Self::context) makes it
    /// - output: `[batch, N, K + 1]`
    ///
    /// # Panics
    ///
    /// If the shapes disagree or `N` is 0 or exceeds `max_tokens`.
    pub fn forward_with_context(
        &self,
        x_t: Tensor<B, 2, Int>,
        t: Tensor<B, 1, Int>,
        context: &DenoiserContext<B>,
    ) -> Tensor<B, 3> {
        let [batch, _] = x_t.dims();
        assert_eq!(t.dims(), [batch], "denoiser: t must hold one step per batch item");
        self.forward_at(x_t, &self.time(t), context)
    }

    /// [`forward`](Self::forward) with the text's part done by [`context`](Self::context) and the timestep's by
    /// [`time`](Self::time): of one step per batch item, or of one step for the whole batch (a
    /// [`row`](TimeConditioning::row) of the steps of a sampling run).
    ///
    /// # Shapes
    ///
    /// - `x_t`: `[batch, N]`, `time`: `batch` rows or 1, `context`: as [`context`](Self::context) makes it
    /// - output: `[batch, N, K + 1]`
    ///
    /// # Panics
    ///
    /// If the shapes disagree or `N` is 0 or exceeds `max_tokens`.
    pub fn forward_at(
        &self,
        x_t: Tensor<B, 2, Int>,
        time: &TimeConditioning<B>,
        context: &DenoiserContext<B>,
    ) -> Tensor<B, 3> {
        let [batch, n] = x_t.dims();
        assert!(
            (1..=self.max_tokens).contains(&n),
            "denoiser: {n} tokens, the model takes 1 to {} (max_tokens)",
            self.max_tokens
        );
        assert!(
            time.rows == batch || time.rows == 1,
            "denoiser: a time conditioning of {} rows for {batch} sequences",
            time.rows
        );
        let [context_batch, _, context_dim] = context.tokens.dims();
        assert_eq!(context_batch, batch, "denoiser: the text context has {context_batch} rows for {batch} sequences");
        assert_eq!(context_dim, self.dim, "denoiser: the text context is {context_dim} wide, the model {}", self.dim);
        assert_eq!(context.cross.len(), self.blocks.len(), "denoiser: the text context is for another model");
        assert_eq!(time.blocks.len(), self.blocks.len(), "denoiser: the time conditioning is for another model");

        let position = self.position.val().narrow(0, 0, n).unsqueeze::<3>(); // [1, N, dim]
        let mut x = self.token_embedding.forward(x_t) + position; // [batch, N, dim]
        for ((block, cross), time) in self.blocks.iter().zip(&context.cross).zip(&time.blocks) {
            x = block.forward(x, time, context, cross);
        }
        ops::log_softmax(linear(&self.logits, block::layer_norm(&self.norm, x))) // [batch, N, K + 1]
    }
}

/// Sinusoidal embedding of the steps, `[batch, dim]`: `sin(t·ω_i)` in the first half, `cos(t·ω_i)` in the
/// second, `ω_i = 10000^(−i / (dim/2 − 1))` for `i = 0..dim/2` (VQ-Diffusion's `SinusoidalPosEmb` layout,
/// without its rescaling of `t`).
fn timestep_sinusoid<B: Backend>(t: Tensor<B, 1, Int>, dim: usize) -> Tensor<B, 2> {
    let half = dim / 2;
    let device = t.device();
    let frequencies: Vec<f32> =
        (0..half).map(|i| (-(10000f64.ln()) * i as f64 / (half - 1) as f64).exp() as f32).collect();
    let frequencies = Tensor::<B, 1>::from_data(TensorData::new(frequencies, [half]), &device);
    let frequencies = frequencies.unsqueeze::<2>(); // [1, half]
    let angles = t.float().unsqueeze_dim::<2>(1) * frequencies; // [batch, half]
    Tensor::cat(vec![angles.clone().sin(), angles.cos()], 1)
}
