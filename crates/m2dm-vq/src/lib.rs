//! The transformer VQ-VAE motion tokenizer of M2DM, paper §3.1 ("Priority-Centric Human Motion Generation in
//! Discrete Latent Space", Kong et al., ICCV 2023, arXiv 2308.14480).
//!
//! - [`config`]: [`VqVaeConfig`] with the paper's values as defaults, the presets and validation.
//! - [`model`]: [`VqVae`] (forward with the loss of eq. 4, [`encode`](VqVae::encode), [`decode`](VqVae::decode)).
//! - [`encoder`]: the encoder and decoder networks.
//! - [`quantizer`]: the lookup on the unit sphere (eq. 1) and the orthogonal regulariser (eq. 3).
//! - [`loss`]: the loss terms ([`VqLosses`]).
//! - [`usage`]: codebook usage statistics (Fig. 6).
//! - [`train`]: the training loop, tokenising, reconstruction; [`bench`](mod@bench): timing them.
//!
//! Everything that touches tensors is generic over a burn [`Backend`](burn::tensor::backend::Backend); this crate
//! enables no backend.
//!
//! # Architecture
//!
//! The paper specifies a transformer encoder and decoder (4 layers, 8 heads, width 512), a temporal
//! downsampling by 4 and a codebook of 8192 codes, but not how the downsampling is done. We use strided
//! convolutions before the encoder's transformer and their mirror image after the decoder's:
//!
//! ```text
//! features [B, T, D]
//!   └ Linear D→W ─ per stage s: conv W→W (kernel 2s, stride s, zero padding ⌊s/2⌋ | ⌈s/2⌉) + GELU
//!   └ + sinusoidal positions ─ pre-norm TransformerEncoder (padding mask) ─ LayerNorm ─ Linear W→d
//! latents z [B, T/r, d] ─ l2 ─ nearest code (eq. 1) ─ straight-through ẑ + sg[ĉ − ẑ]
//!   └ ·√d (l2 on) ─ Linear d→W ─ + positions ─ pre-norm TransformerEncoder (padding mask) ─ LayerNorm
//!   └ per stage s (reversed): repeat each position s times ─ conv W→W (kernel 3, padding 1) + GELU ─ Linear W→D
//! reconstruction [B, T, D]
//! ```
//!
//! The rate `r` ([`VqVaeConfig::down_rate`]) is any positive integer; it is split into stages of 2 and at most
//! one odd stage (`4 = 2·2`, the paper's rate: two stride-2 convolutions of kernel 4 and padding 1, as T2M-GPT;
//! `6 = 2·3`; `5 = 5`), so 64 frames give 16 tokens and 196 give 49. The convolutions are
//! [`TemporalConv`](encoder::TemporalConv)s: a Conv1d computed as one Linear over unfolded windows, because burn's
//! ndarray Conv1d is unusably slow in unoptimised builds (see there). Attention is global within a sequence,
//! which is the point of the paper's transformer VQ-VAE.
//!
//! # Quantiser and loss
//!
//! With [`l2_normalize`](VqVaeConfig::l2_normalize) (the default) latents and codes are compared on the unit
//! sphere and the decoder receives the normalised code; the ablation uses the plain Euclidean lookup of the
//! original VQ-VAE. The codebook is a trainable [`Param`](burn::module::Param) `[K, d]` learnt by the codebook
//! loss (no EMA). The loss (eq. 4) is reconstruction + codebook + η·commitment + δ·`(L_orth − L_min)/K²`
//! (see [`VqLosses`] for the exact means; [`orthogonal_regularizer`](VqVaeConfig::orthogonal_regularizer)
//! switches the last term off). `L_orth` uses the `d × d` Gram product, never the `K × K` one.
//!
//! # Padding
//!
//! Batches are padded; every method takes per-item lengths. Padded frames and tokens are zeroed (by a fill, so
//! even NaN there is harmless) after every layer that mixes positions, the attention of both transformers
//! masks padded tokens, the reconstruction loss averages over valid frames, and the codebook and commitment
//! losses over valid tokens. So valid outputs, losses and gradients do not depend on what the padding holds.
//! Token ids at padded positions are [`VqVae::pad_id`] (`K`).
//!
//! Dead-code restart (beyond the paper) is not automatic: [`VqVae::restart_codes`] replaces chosen codes with
//! chosen latents, for a training loop that wants it.

pub mod bench;
pub mod config;
pub mod encoder;
pub mod error;
mod latent_pool;
pub mod loss;
pub mod model;
pub mod quantizer;
mod sequence;
#[cfg(test)]
mod tests;
pub mod train;
pub mod usage;

pub use config::{ReconstructionLoss, VqVaeConfig};
pub use encoder::{MotionDecoder, MotionEncoder};
pub use error::Error;
pub use loss::{VqLossValues, VqLosses};
pub use model::{VqOutput, VqVae, ids_from_tensor, ids_to_tensor};
pub use quantizer::{L2_EPSILON, l2_normalize, nearest_codes, nearest_codes_euclidean, orthogonal_loss};
pub use usage::CodebookUsage;
