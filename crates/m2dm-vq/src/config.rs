//! Configuration of the VQ-VAE: [`VqVaeConfig`], its presets and its validation.
//!
//! The defaults are the paper's model (M2DM §3.1 and §4.1: 4 transformer layers, 8 heads, width 512, a codebook of
//! 8192 codes, temporal downsampling by 4). Where the paper gives no value (code width, loss weights, the
//! reconstruction loss, dropout) the default is ours, and its field says where it comes from.

use burn::config::Config;
use burn::tensor::backend::Backend;
use m2dm_core::MotionLayout;
use serde::{Deserialize, Serialize};

use crate::{Error, VqVae};

/// Element-wise reconstruction loss between the decoded and the input features (the first term of eq. 4).
///
/// It is averaged over the valid (unpadded) frames and the feature dimensions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReconstructionLoss {
    /// Smooth L1 (Huber with β = 1, PyTorch's `SmoothL1Loss`): `0.5·x²` for `|x| < 1`, `|x| − 0.5` beyond. T2M-GPT's
    /// choice for the same normalised features; it is quadratic near zero but does not let the few large values of
    /// normalised velocities and foot contacts dominate. The default.
    SmoothL1,
    /// Mean squared error.
    Mse,
    /// Mean absolute error.
    L1,
}

/// Configuration of the transformer VQ-VAE ([`VqVae`]) of M2DM §3.1.
///
/// Make one with a preset ([`humanml3d`](Self::humanml3d), [`kit`](Self::kit), [`paper`](Self::paper),
/// [`tiny`](Self::tiny)) or [`new`](Self::new) (the feature width is the only required field; every other field has
/// the paper's value as default), adjust it with the `with_*` setters, and build the model with
/// [`init`](Self::init), which [`validate`](Self::validate)s it first. It is serialised as JSON by burn's
/// [`Config`] (`save`/`load`, or serde directly).
///
/// The two switches of the paper's ablation (Table 1, rows 1–4) are [`l2_normalize`](Self::l2_normalize) and
/// [`orthogonal_regularizer`](Self::orthogonal_regularizer).
#[derive(Config, Debug, PartialEq)]
pub struct VqVaeConfig {
    /// Width `D` of a feature frame: 263 for HumanML3D, 251 for KIT-ML.
    pub feature_dim: usize,
    /// Width of the encoder and decoder (transformer `d_model` and the convolution channels). Paper: 512.
    #[config(default = 512)]
    pub width: usize,
    /// Transformer layers of the encoder. Paper: 4.
    #[config(default = 4)]
    pub encoder_layers: usize,
    /// Transformer layers of the decoder. Paper: 4.
    #[config(default = 4)]
    pub decoder_layers: usize,
    /// Attention heads; must divide [`width`](Self::width). Paper: 8.
    #[config(default = 8)]
    pub heads: usize,
    /// Hidden width of the transformers' feed-forward blocks. Not in the paper; 4 × width, as in "Attention Is All
    /// You Need".
    #[config(default = 2048)]
    pub ff_dim: usize,
    /// Temporal downsampling rate: frames per token. Paper: 4 (64 frames give 16 tokens, 196 give 49). Any
    /// positive integer; see the crate documentation for how each factor is realised.
    #[config(default = 4)]
    pub down_rate: usize,
    /// Number of codes `K`. Paper: 8192.
    #[config(default = 8192)]
    pub codebook_size: usize,
    /// Width `d` of a code (and of the encoder output it is compared with). Not in the paper; 512, the width of the
    /// model and T2M-GPT's code width.
    #[config(default = 512)]
    pub code_dim: usize,
    /// Dropout of the transformer layers (active only while training on an autodiff backend). Not in the paper;
    /// burn's and PyTorch's transformer default.
    #[config(default = 0.1)]
    pub dropout: f64,
    /// Compare latents and codes on the unit sphere (eq. 1): both are l2-normalised before the lookup, and the
    /// decoder receives the normalised code. `false` is the paper's ablation: plain Euclidean nearest code, raw
    /// codes to the decoder.
    #[config(default = true)]
    pub l2_normalize: bool,
    /// Add the orthogonal regulariser `δ·L_orth` (eq. 3) to the loss. `false` is the paper's ablation.
    #[config(default = true)]
    pub orthogonal_regularizer: bool,
    /// Weight η of the commitment loss (eq. 2 and 4). Not in the paper; 0.02, T2M-GPT's value for the same features
    /// and the same per-element mean. With the VQ-VAE paper's 0.25 (or 1) the tiny model's codebook collapsed to a
    /// single code within 20 steps of our overfitting test, and stayed there.
    #[config(default = 0.02)]
    pub commitment_weight: f64,
    /// Weight δ of the orthogonal regulariser. The loss it multiplies is `L_orth / K²` (the mean over the `K × K`
    /// Gram entries, less a constant, see [`VqLosses::orthogonal`](crate::VqLosses::orthogonal)), so that δ does
    /// not depend on `K`. Not in the paper; 10, the weight Shin et al. (2023) recommend for this regulariser in this
    /// normalisation (as vector-quantize-pytorch uses it).
    #[config(default = 10.0)]
    pub orthogonal_weight: f64,
    /// Reconstruction loss. The paper's is L2 ([`ReconstructionLoss::Mse`], which the paper presets use); the
    /// default, smooth L1, is ours, as T2M-GPT's (see [`ReconstructionLoss::SmoothL1`]). All feature dimensions
    /// weigh the same.
    #[config(default = "ReconstructionLoss::SmoothL1")]
    pub reconstruction_loss: ReconstructionLoss,
}

impl VqVaeConfig {
    /// The paper's model for features of width `feature_dim`: every field at its default, except the
    /// reconstruction loss, the paper's L2 ([`ReconstructionLoss::Mse`]) instead of our smooth L1.
    pub fn paper(feature_dim: usize) -> Self {
        Self::new(feature_dim).with_reconstruction_loss(ReconstructionLoss::Mse)
    }

    /// The paper's model for HumanML3D (263-dim features).
    pub fn humanml3d() -> Self {
        Self::paper(MotionLayout::HUMANML3D.dim())
    }

    /// The paper's model for KIT-ML (251-dim features).
    pub fn kit() -> Self {
        Self::paper(MotionLayout::KIT.dim())
    }

    /// The paper's model for a dataset layout.
    pub fn for_layout(layout: &MotionLayout) -> Self {
        Self::paper(layout.dim())
    }

    /// A small model for tests and the demo: width 64, 2 + 2 layers, 4 heads, feed-forward 128, 256 codes of width
    /// 8, no dropout; the paper's rate, losses and switches.
    ///
    /// The code width is 8, not 32, because of codebook collapse. On the unit sphere of 32 dimensions, 256 codes
    /// that L_orth spreads out sit far from wherever the encoder's latents lie, and a code that no latent picks
    /// gets no codebook gradient and never returns. On the 2000-clip synthetic set a width of 32 kept 8–16 codes in
    /// use. On the sphere of 8 dimensions, 256 spread codes cover it densely (a latent is some 30° from its nearest
    /// code), and usage grew with training. The low-dimensional lookup is ViT-VQGAN's (Yu et al., 2022), which is
    /// also where the paper's l2-normalised codebook comes from. README has the measured runs.
    pub fn tiny(feature_dim: usize) -> Self {
        Self::new(feature_dim)
            .with_width(64)
            .with_encoder_layers(2)
            .with_decoder_layers(2)
            .with_heads(4)
            .with_ff_dim(128)
            .with_codebook_size(256)
            .with_code_dim(8)
            .with_dropout(0.0)
    }

    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first field at fault: a zero width, dimension, rate or codebook size,
    /// heads that do not divide the width, a codebook too large for 32-bit token ids, a dropout outside `[0, 1)`,
    /// or a negative or non-finite loss weight.
    pub fn validate(&self) -> Result<(), Error> {
        let invalid = |field: &'static str, reason: String| Err(Error::InvalidConfig { field, reason });
        for (field, value) in [
            ("feature_dim", self.feature_dim),
            ("width", self.width),
            ("heads", self.heads),
            ("ff_dim", self.ff_dim),
            ("down_rate", self.down_rate),
            ("codebook_size", self.codebook_size),
            ("code_dim", self.code_dim),
        ] {
            if value == 0 {
                return invalid(field, "must be at least 1, got 0".into());
            }
        }
        if !self.width.is_multiple_of(self.heads) {
            return invalid("heads", format!("({}) must divide the width {}", self.heads, self.width));
        }
        // Token ids (and the padding id `K`) must fit the 32-bit ints of GPU backends.
        if self.codebook_size >= i32::MAX as usize {
            return invalid("codebook_size", format!("must be below {}, got {}", i32::MAX, self.codebook_size));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return invalid("dropout", format!("must be in [0, 1), got {}", self.dropout));
        }
        for (field, value) in
            [("commitment_weight", self.commitment_weight), ("orthogonal_weight", self.orthogonal_weight)]
        {
            if !value.is_finite() || value < 0.0 {
                return invalid(field, format!("must be finite and non-negative, got {value}"));
            }
        }
        Ok(())
    }

    /// Validates the config and builds the model with freshly initialised weights on `device`.
    ///
    /// Parameters are lazy in burn: they are drawn on first use. Load a record with
    /// [`Module::load_record`](burn::module::Module::load_record) to restore a trained model.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] from [`validate`](Self::validate).
    pub fn init<B: Backend>(&self, device: &B::Device) -> Result<VqVae<B>, Error> {
        self.validate()?;
        Ok(VqVae::new(self, device))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_have_the_paper_values() {
        let config = VqVaeConfig::humanml3d();
        assert_eq!(config.feature_dim, 263);
        assert_eq!((config.width, config.encoder_layers, config.decoder_layers, config.heads), (512, 4, 4, 8));
        assert_eq!((config.codebook_size, config.down_rate), (8192, 4));
        assert!(config.l2_normalize && config.orthogonal_regularizer);
        assert_eq!(config.reconstruction_loss, ReconstructionLoss::Mse, "the paper's L2");
        assert_eq!(VqVaeConfig::tiny(263).reconstruction_loss, ReconstructionLoss::SmoothL1);
        assert_eq!(VqVaeConfig::kit().feature_dim, 251);
        for config in [VqVaeConfig::humanml3d(), VqVaeConfig::kit(), VqVaeConfig::tiny(263)] {
            config.validate().expect("presets are valid");
        }
    }

    #[test]
    fn config_round_trips_through_json() {
        let config = VqVaeConfig::tiny(24)
            .with_down_rate(6)
            .with_l2_normalize(false)
            .with_reconstruction_loss(ReconstructionLoss::Mse);
        let json = serde_json::to_string(&config).expect("serialisable");
        assert!(json.contains("\"reconstruction_loss\":\"mse\""), "{json}");
        let back: VqVaeConfig = serde_json::from_str(&json).expect("deserialisable");
        assert_eq!(back, config);
    }

    #[test]
    fn validation_names_the_field_at_fault() {
        let cases = [
            (VqVaeConfig::tiny(0), "feature_dim"),
            (VqVaeConfig::tiny(8).with_down_rate(0), "down_rate"),
            (VqVaeConfig::tiny(8).with_codebook_size(0), "codebook_size"),
            (VqVaeConfig::tiny(8).with_code_dim(0), "code_dim"),
            (VqVaeConfig::tiny(8).with_heads(3), "heads"),
            (VqVaeConfig::tiny(8).with_dropout(1.0), "dropout"),
            (VqVaeConfig::tiny(8).with_commitment_weight(-1.0), "commitment_weight"),
            (VqVaeConfig::tiny(8).with_orthogonal_weight(f64::NAN), "orthogonal_weight"),
            (VqVaeConfig::tiny(8).with_codebook_size(i32::MAX as usize), "codebook_size"),
        ];
        for (config, field) in cases {
            match config.validate() {
                Err(Error::InvalidConfig { field: f, reason }) => {
                    assert_eq!(f, field, "{reason}");
                    assert!(!reason.is_empty());
                }
                other => panic!("{field}: expected InvalidConfig, got {other:?}"),
            }
        }
        let err = VqVaeConfig::tiny(8).with_heads(3).init::<burn::backend::NdArray<f32>>(&Default::default());
        assert!(matches!(err, Err(Error::InvalidConfig { field: "heads", .. })));
    }
}
