//! The two layers written here: the adaptive layer norm and the transformer block of the denoiser
//! (VQ-Diffusion's `AdaLayerNorm` and `Block` with `attn_type = "selfcross"`, `transformer_utils.py`).
//!
//! The attention layers are burn's [`MultiHeadAttention`] (their records: `query`, `key`, `value`, `output`),
//! applied by [`attend`] rather than their own `forward`: the same function, with the projections as one GEMM
//! each over the flattened batch ([`linear`]), and the cross-attention's key and value heads of the text taken
//! from the [`DenoiserContext`], where [`DenoiserBlock::cross_keys`] computed them once per text. Both functions
//! are in [`m2dm_core::nn`], which the VQ-VAE's and the text encoder's transformers use too.

use burn::module::{Initializer, Module};
use burn::nn::attention::{MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{Dropout, DropoutConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Tensor, backend::Backend};
use m2dm_core::nn::{attend, attention_heads as heads, gelu, linear};
use m2dm_core::ops;

use super::{DenoiserConfig, DenoiserContext};

/// Epsilon of every layer norm (PyTorch's and burn's default).
const EPSILON: f64 = 1e-5;

/// Adaptive layer norm: `LN(x) · (1 + scale) + shift`, where `LN` has no affine parameters and `scale`, `shift`
/// (one vector each per batch item) come from the timestep embedding through one linear layer, as in
/// VQ-Diffusion's `AdaLayerNorm`.
#[derive(Module, Debug)]
pub struct AdaLayerNorm<B: Backend> {
    /// `dim → 2 · dim`: `[scale, shift]`.
    pub(crate) modulation: Linear<B>,
}

/// What an [`AdaLayerNorm`] makes of timestep embeddings: `1 + scale` and `shift`, `[rows, dim]` each.
#[derive(Clone, Debug)]
pub struct Modulation<B: Backend> {
    /// `1 + scale`.
    pub scale: Tensor<B, 2>,
    /// `shift`.
    pub shift: Tensor<B, 2>,
}

impl<B: Backend> Modulation<B> {
    /// Row `index` alone, `[1, dim]` each.
    fn row(&self, index: usize) -> Self {
        Self { scale: self.scale.clone().narrow(0, index, 1), shift: self.shift.clone().narrow(0, index, 1) }
    }
}

impl<B: Backend> AdaLayerNorm<B> {
    fn new(dim: usize, initializer: &Initializer, device: &B::Device) -> Self {
        Self { modulation: LinearConfig::new(dim, 2 * dim).with_initializer(initializer.clone()).init(device) }
    }

    /// The scale and shift of the activated timestep embeddings `time` `[rows, dim]` (SiLU already applied).
    pub fn modulation(&self, time: Tensor<B, 2>) -> Modulation<B> {
        let mut parts = linear(&self.modulation, time).chunk(2, 1); // 2 × [rows, dim]
        let shift = parts.pop().expect("two chunks");
        let scale = parts.pop().expect("two chunks");
        Modulation { scale: scale.add_scalar(1.0), shift }
    }

    /// # Shapes
    ///
    /// - `x`: `[batch, tokens, dim]`
    /// - `modulation`: [`modulation`](Self::modulation) of `[batch, dim]` embeddings (one per batch item), or of
    ///   `[1, dim]` (the same for every item)
    /// - output: `[batch, tokens, dim]`
    pub fn forward(&self, x: Tensor<B, 3>, modulation: &Modulation<B>) -> Tensor<B, 3> {
        ops::normalize(x, modulation.scale.clone(), Some(modulation.shift.clone()), EPSILON)
    }
}

/// One block's timestep conditioning: its two [`AdaLayerNorm`]s' [`Modulation`]s.
#[derive(Clone, Debug)]
pub struct BlockTime<B: Backend> {
    /// Before the self-attention.
    pub self_attention: Modulation<B>,
    /// Before the cross-attention.
    pub cross_attention: Modulation<B>,
}

impl<B: Backend> BlockTime<B> {
    /// Row `index` alone.
    pub(crate) fn row(&self, index: usize) -> Self {
        Self { self_attention: self.self_attention.row(index), cross_attention: self.cross_attention.row(index) }
    }
}

/// `layer` (built with [`EPSILON`]) applied to `x` `[batch, tokens, dim]`: on the CPU backend through
/// [`ops::normalize`]'s one pass per row, elsewhere the layer's own `forward` (burn's fused `layer_norm`).
pub(crate) fn layer_norm<B: Backend>(layer: &LayerNorm<B>, x: Tensor<B, 3>) -> Tensor<B, 3> {
    if !ops::on_cpu::<B>() {
        return layer.forward(x);
    }
    let gamma = layer.gamma.val().unsqueeze::<2>();
    ops::normalize(x, gamma, layer.beta.as_ref().map(|b| b.val().unsqueeze::<2>()), EPSILON)
}

/// One pre-norm block of the denoiser, with residuals around each part:
/// AdaLN → self-attention over the tokens (no mask: `[PAD]` is a real category) → AdaLN → cross-attention to the
/// text context (with its padding mask) → LayerNorm → MLP (GELU). Dropout on each residual branch.
#[derive(Module, Debug)]
pub struct DenoiserBlock<B: Backend> {
    pub(crate) norm_self: AdaLayerNorm<B>,
    self_attention: MultiHeadAttention<B>,
    pub(crate) norm_cross: AdaLayerNorm<B>,
    cross_attention: MultiHeadAttention<B>,
    norm_mlp: LayerNorm<B>,
    mlp_in: Linear<B>,
    mlp_out: Linear<B>,
    dropout: Dropout,
}

impl<B: Backend> DenoiserBlock<B> {
    pub(crate) fn new(config: &DenoiserConfig, initializer: &Initializer, device: &B::Device) -> Self {
        let attention = || {
            MultiHeadAttentionConfig::new(config.dim, config.heads)
                .with_dropout(config.dropout)
                .with_initializer(initializer.clone())
                .init(device)
        };
        let linear = |i, o| LinearConfig::new(i, o).with_initializer(initializer.clone()).init(device);
        Self {
            norm_self: AdaLayerNorm::new(config.dim, initializer, device),
            self_attention: attention(),
            norm_cross: AdaLayerNorm::new(config.dim, initializer, device),
            cross_attention: attention(),
            norm_mlp: LayerNormConfig::new(config.dim).with_epsilon(EPSILON).init(device),
            mlp_in: linear(config.dim, config.ff_dim),
            mlp_out: linear(config.ff_dim, config.dim),
            dropout: DropoutConfig::new(config.dropout).init(),
        }
    }

    /// This block's conditioning on the activated timestep embeddings `time` `[rows, dim]`.
    pub fn time(&self, time: Tensor<B, 2>) -> BlockTime<B> {
        BlockTime {
            self_attention: self.norm_self.modulation(time.clone()),
            cross_attention: self.norm_cross.modulation(time),
        }
    }

    /// The cross-attention's key and value heads of the text context `tokens` `[batch, L, dim]`: what
    /// [`forward`](Self::forward) attends to, the same at every step of a sampling run.
    pub fn cross_keys(&self, tokens: Tensor<B, 3>) -> CrossKeys<B> {
        let attention = &self.cross_attention;
        CrossKeys {
            key: heads(attention, &attention.key, tokens.clone()),
            value: heads(attention, &attention.value, tokens),
        }
    }

    /// # Shapes
    ///
    /// - `x`: `[batch, tokens, dim]`
    /// - `time`: this block's [`time`](Self::time) conditioning, of `[batch, dim]` or `[1, dim]` embeddings
    /// - `context`: the text context, padding `[batch, L]`
    /// - `cross`: this block's [`cross_keys`](Self::cross_keys) of the context's tokens, `[batch, heads, L, d_k]`
    /// - output: `[batch, tokens, dim]`
    pub fn forward(
        &self,
        x: Tensor<B, 3>,
        time: &BlockTime<B>,
        context: &DenoiserContext<B>,
        cross: &CrossKeys<B>,
    ) -> Tensor<B, 3> {
        let h = self.norm_self.forward(x.clone(), &time.self_attention);
        let attention = &self.self_attention;
        let (key, value) = (heads(attention, &attention.key, h.clone()), heads(attention, &attention.value, h.clone()));
        let x = x + self.dropout.forward(attend(attention, h, key, value, None));
        let h = self.norm_cross.forward(x.clone(), &time.cross_attention);
        let mask = Some(context.padding.clone());
        let x =
            x + self.dropout.forward(attend(&self.cross_attention, h, cross.key.clone(), cross.value.clone(), mask));
        let h = linear(&self.mlp_out, gelu(linear(&self.mlp_in, layer_norm(&self.norm_mlp, x.clone()))));
        x + self.dropout.forward(h)
    }
}

/// One block's cross-attention key and value heads of a text context, `[batch, heads, L, d_k]` each
/// ([`DenoiserBlock::cross_keys`]).
#[derive(Clone, Debug)]
pub struct CrossKeys<B: Backend> {
    /// The key heads.
    pub key: Tensor<B, 4>,
    /// The value heads.
    pub value: Tensor<B, 4>,
}
