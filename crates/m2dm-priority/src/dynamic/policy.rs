//! The masking policy: a small transformer that reads a token sequence and the mask so far and gives a
//! distribution over the positions still unmasked.
//!
//! ```text
//! code embedding (K + 1: codes, then the padding id K) + state embedding (unmasked | masked) + position embedding
//!   └ pre-norm TransformerEncoder (padding mask) ─ LayerNorm ─ Linear d→1 ─ logits [batch, tokens]
//!     (masked and padded positions get UNAVAILABLE_LOGIT)
//! ```
//!
//! The decoded motion of the partly masked sequence, which the issue lists as part of the state, is a
//! deterministic function of the tokens and the mask (the VQ decoder is fixed), so the policy reads those.

use burn::config::Config;
use burn::module::Module;
use burn::nn::transformer::{TransformerEncoder, TransformerEncoderConfig};
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::backend::Backend;
use burn::tensor::{Bool, Int, Tensor, TensorData};

use crate::Error;

/// The logit of a position that cannot be chosen (already masked, or padding): its probability is 0 in f32.
pub const UNAVAILABLE_LOGIT: f32 = -1.0e9;

/// Configuration of a [`MaskingPolicy`].
#[derive(Config, Debug, PartialEq)]
pub struct MaskingPolicyConfig {
    /// Number of codes `K` of the codebook (set from the VQ-VAE).
    pub codebook_size: usize,
    /// Longest sequence (episode) the policy reads; longer token sequences are cut into pieces of at most this
    /// many tokens (`16` tokens = 64 frames, 3.2 s at 20 fps: episodes short enough to train on a CPU).
    #[config(default = 16)]
    pub max_tokens: usize,
    /// Width of the transformer.
    #[config(default = 64)]
    pub d_model: usize,
    /// Transformer layers.
    #[config(default = 2)]
    pub layers: usize,
    /// Attention heads.
    #[config(default = 4)]
    pub heads: usize,
    /// Width of the feed-forward layers.
    #[config(default = 128)]
    pub ff_dim: usize,
    /// Dropout of the transformer.
    #[config(default = 0.0)]
    pub dropout: f64,
}

impl MaskingPolicyConfig {
    /// Checks the fields.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field: &'static str, reason: String| Err(Error::InvalidConfig { field, reason });
        for (field, v) in [
            ("policy.codebook_size", self.codebook_size),
            ("policy.max_tokens", self.max_tokens),
            ("policy.d_model", self.d_model),
            ("policy.layers", self.layers),
            ("policy.heads", self.heads),
            ("policy.ff_dim", self.ff_dim),
        ] {
            if v == 0 {
                return bad(field, "= 0 must be at least 1".into());
            }
        }
        if !self.d_model.is_multiple_of(self.heads) {
            return bad(
                "policy.d_model",
                format!("= {} must be a multiple of policy.heads ({})", self.d_model, self.heads),
            );
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad("policy.dropout", format!("= {} must be in [0, 1)", self.dropout));
        }
        Ok(())
    }

    /// Builds the policy.
    ///
    /// # Errors
    ///
    /// As [`validate`](Self::validate).
    pub fn init<B: Backend>(&self, device: &B::Device) -> Result<MaskingPolicy<B>, Error> {
        self.validate()?;
        Ok(MaskingPolicy {
            codes: EmbeddingConfig::new(self.codebook_size + 1, self.d_model).init(device),
            states: EmbeddingConfig::new(2, self.d_model).init(device),
            positions: EmbeddingConfig::new(self.max_tokens, self.d_model).init(device),
            encoder: TransformerEncoderConfig::new(self.d_model, self.ff_dim, self.heads, self.layers)
                .with_dropout(self.dropout)
                .with_norm_first(true)
                .init(device),
            norm: LayerNormConfig::new(self.d_model).init(device),
            head: LinearConfig::new(self.d_model, 1).init(device),
            codebook_size: self.codebook_size,
            max_tokens: self.max_tokens,
        })
    }
}

/// The masking policy (see the [module docs](self)).
#[derive(Module, Debug)]
pub struct MaskingPolicy<B: Backend> {
    codes: Embedding<B>,
    states: Embedding<B>,
    positions: Embedding<B>,
    encoder: TransformerEncoder<B>,
    norm: LayerNorm<B>,
    head: Linear<B>,
    #[module(skip)]
    codebook_size: usize,
    #[module(skip)]
    max_tokens: usize,
}

/// A batch of policy inputs: sequences with their masks, padded to the longest.
#[derive(Debug, Clone)]
pub struct PolicyInput<B: Backend> {
    /// Code ids `[batch, tokens]`; `K` at padded positions.
    pub ids: Tensor<B, 2, Int>,
    /// Masked positions `[batch, tokens]`.
    pub masked: Tensor<B, 2, Bool>,
    /// Padded positions `[batch, tokens]`.
    pub padding: Tensor<B, 2, Bool>,
}

impl<B: Backend> MaskingPolicy<B> {
    /// Number of codes `K`.
    pub fn codebook_size(&self) -> usize {
        self.codebook_size
    }

    /// Longest sequence the policy reads.
    pub fn max_tokens(&self) -> usize {
        self.max_tokens
    }

    /// The inputs of `rows` (a sequence and its mask each), padded to the longest, on `device`.
    ///
    /// # Errors
    ///
    /// [`Error::Episode`] for no rows, an empty or too long sequence, a mask of the wrong length;
    /// [`Error::IdOutOfRange`] for an id that is not a code.
    pub fn input(&self, rows: &[(&[usize], &[bool])], device: &B::Device) -> Result<PolicyInput<B>, Error> {
        let width = rows.iter().map(|(t, _)| t.len()).max().unwrap_or(0);
        if rows.is_empty() || width == 0 {
            return Err(Error::Episode("no sequence to read".into()));
        }
        if width > self.max_tokens {
            return Err(Error::Episode(format!(
                "a sequence of {width} tokens is longer than the policy's max_tokens ({})",
                self.max_tokens
            )));
        }
        let k = self.codebook_size;
        let mut ids = vec![k as i64; rows.len() * width];
        let mut masked = vec![false; rows.len() * width];
        let mut padding = vec![true; rows.len() * width];
        for (r, (tokens, mask)) in rows.iter().enumerate() {
            if tokens.is_empty() || mask.len() != tokens.len() {
                return Err(Error::Episode(format!(
                    "row {r}: a mask of {} entries for {} tokens",
                    mask.len(),
                    tokens.len()
                )));
            }
            for (p, (&id, &m)) in tokens.iter().zip(mask.iter()).enumerate() {
                if id >= k {
                    return Err(Error::IdOutOfRange { sequence: r, position: p, id, codebook_size: k });
                }
                ids[r * width + p] = id as i64;
                masked[r * width + p] = m;
                padding[r * width + p] = false;
            }
        }
        let shape = [rows.len(), width];
        Ok(PolicyInput {
            ids: Tensor::from_data(TensorData::new(ids, shape), device),
            masked: Tensor::from_data(TensorData::new(masked, shape), device),
            padding: Tensor::from_data(TensorData::new(padding, shape), device),
        })
    }

    /// Logits over positions; masked and padded positions hold [`UNAVAILABLE_LOGIT`].
    ///
    /// # Shapes
    ///
    /// - `input`: `[batch, tokens]` each, `tokens ≤ max_tokens`
    /// - output: `[batch, tokens]`
    pub fn forward(&self, input: PolicyInput<B>) -> Tensor<B, 2> {
        let PolicyInput { ids, masked, padding } = input;
        let [batch, tokens] = ids.dims();
        let device = ids.device();
        let state = masked.clone().int();
        let positions =
            Tensor::<B, 1, Int>::arange(0..tokens as i64, &device).reshape([1, tokens]).repeat_dim(0, batch);
        let x = self.codes.forward(ids) + self.states.forward(state) + self.positions.forward(positions); // [b, n, d]
        let x = m2dm_core::nn::transformer_encoder(&self.encoder, x, Some(padding.clone()));
        let logits = self.head.forward(self.norm.forward(x)).squeeze_dim::<2>(2); // [batch, tokens]
        logits.mask_fill(masked.bool_or(padding), UNAVAILABLE_LOGIT)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;

    type TestBackend = NdArray<f32>;

    #[test]
    fn unavailable_positions_get_no_probability_and_padding_changes_nothing() {
        let device = Default::default();
        let policy = MaskingPolicyConfig::new(10).with_max_tokens(6).init::<TestBackend>(&device).unwrap();
        let (a, b) = ([1usize, 2, 3, 4], [5usize, 6]);
        let (ma, mb) = ([false, true, false, false], [false, false]);
        let input = policy.input(&[(&a, &ma), (&b, &mb)], &device).unwrap();
        let logits: Vec<f32> = policy.forward(input).into_data().iter::<f32>().collect();
        assert_eq!(logits[1], UNAVAILABLE_LOGIT, "masked");
        assert_eq!(&logits[6..8], &[UNAVAILABLE_LOGIT; 2], "padding");
        assert!(logits[0] > -100.0 && logits[4] > -100.0);
        // Row b alone (no padding) gives the same logits as in the padded batch.
        let alone: Vec<f32> =
            policy.forward(policy.input(&[(&b, &mb)], &device).unwrap()).into_data().iter::<f32>().collect();
        for (x, y) in alone.iter().zip(&logits[4..6]) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let device = Default::default();
        let policy = MaskingPolicyConfig::new(4).with_max_tokens(3).init::<TestBackend>(&device).unwrap();
        let long = [0usize; 4];
        assert!(policy.input(&[(&long, &[false; 4])], &device).is_err());
        assert!(matches!(policy.input(&[(&[4], &[false])], &device), Err(Error::IdOutOfRange { id: 4, .. })));
        assert!(policy.input(&[(&[1, 2], &[false])], &device).is_err());
        assert!(matches!(
            MaskingPolicyConfig::new(4).with_heads(3).init::<TestBackend>(&device),
            Err(Error::InvalidConfig { field: "policy.d_model", .. })
        ));
    }
}
