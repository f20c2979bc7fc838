//! CLIP's text tower (Radford et al. 2021, "Learning Transferable Visual Models From Natural Language
//! Supervision"), the text encoder M2DM conditions on (§4.1). It follows HF transformers'
//! `CLIPTextModelWithProjection` (`models/clip/modeling_clip.py`), whose checkpoints it loads.
//!
//! Token + learned position embeddings → pre-LN transformer layers (causal self-attention, then a quick-GELU MLP,
//! each with a residual) → final LayerNorm (eps 1e-5). The pooled output is the final hidden state at the
//! end-of-text token, found as the position of the largest id (HF's convention for OpenAI's vocabulary, where
//! `<|endoftext|>` = 49407 is the largest id; the first such position if it repeats), and the text embedding is
//! its projection (no bias).

use std::path::Path;

use burn::config::Config;
use burn::module::Module;
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig, generate_autoregressive_mask};
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{gelu, sigmoid};
use burn::tensor::{Bool, Int, Tensor, backend::Backend};

use super::hf::{self, KeyMap, Kind, ModuleEntry};
use super::tokenizer::{CLIP_CONTEXT, CLIP_PAD_ID, TextTokenizer};
use super::{TextEncoder, TextFeatures};
use crate::{Error, Result};

/// The activation of CLIP's MLP.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ClipActivation {
    /// `x · σ(1.702 x)`, OpenAI's (HF `quick_gelu`).
    QuickGelu,
    /// The exact (erf) GELU (HF `gelu`), used by some OpenCLIP models.
    Gelu,
}

/// Configuration of the CLIP text tower, with HF `CLIPTextConfig`'s field names. The defaults are OpenAI's
/// ViT-B/32 (and ViT-B/16) text tower.
#[derive(Config, Debug, PartialEq)]
pub struct ClipTextConfig {
    /// Number of token ids (OpenAI's BPE: 49 408, the two special tokens included).
    #[config(default = 49408)]
    pub vocab_size: usize,
    /// Width of the hidden states.
    #[config(default = 512)]
    pub hidden_size: usize,
    /// Width of the MLP.
    #[config(default = 2048)]
    pub intermediate_size: usize,
    /// Transformer layers.
    #[config(default = 12)]
    pub num_hidden_layers: usize,
    /// Attention heads; must divide `hidden_size`.
    #[config(default = 8)]
    pub num_attention_heads: usize,
    /// Context length (learned positions).
    #[config(default = 77)]
    pub max_position_embeddings: usize,
    /// LayerNorm epsilon.
    #[config(default = 1e-5)]
    pub layer_norm_eps: f64,
    /// Width of the text embedding (the projection of the pooled state).
    #[config(default = 512)]
    pub projection_dim: usize,
    /// The MLP's activation.
    #[config(default = "ClipActivation::QuickGelu")]
    pub hidden_act: ClipActivation,
}

/// HF's `config.json` of a CLIP model (`text_config` and the top-level `projection_dim`) or of a text model.
#[derive(serde::Deserialize)]
struct HfConfig {
    text_config: Option<HfTextConfig>,
    projection_dim: Option<usize>,
    #[serde(flatten)]
    root: HfTextConfig,
}

#[derive(serde::Deserialize)]
struct HfTextConfig {
    vocab_size: Option<usize>,
    hidden_size: Option<usize>,
    intermediate_size: Option<usize>,
    num_hidden_layers: Option<usize>,
    num_attention_heads: Option<usize>,
    max_position_embeddings: Option<usize>,
    layer_norm_eps: Option<f64>,
    projection_dim: Option<usize>,
    hidden_act: Option<String>,
}

impl ClipTextConfig {
    /// OpenAI's ViT-B/32 text tower (HF `openai/clip-vit-base-patch32`): width 512, 12 layers, 8 heads,
    /// projection 512.
    pub fn vit_b32() -> ClipTextConfig {
        ClipTextConfig::new()
    }

    /// OpenAI's ViT-B/16 text tower: the same as ViT-B/32's.
    pub fn vit_b16() -> ClipTextConfig {
        ClipTextConfig::new()
    }

    /// OpenAI's ViT-L/14 (and ViT-L/14@336px) text tower: width 768, 12 layers, 12 heads, projection 768.
    pub fn vit_l14() -> ClipTextConfig {
        ClipTextConfig::new()
            .with_hidden_size(768)
            .with_intermediate_size(3072)
            .with_num_attention_heads(12)
            .with_projection_dim(768)
    }

    /// A tiny tower for tests: OpenAI's vocabulary and context, width 16, 2 layers, 2 heads.
    pub fn tiny() -> ClipTextConfig {
        ClipTextConfig::new()
            .with_hidden_size(16)
            .with_intermediate_size(32)
            .with_num_hidden_layers(2)
            .with_num_attention_heads(2)
            .with_projection_dim(16)
    }

    /// Reads HF's `config.json`: a `CLIPConfig` (its `text_config`, and `projection_dim` from the top level) or a
    /// `CLIPTextConfig`. Absent fields take HF's defaults, which are these defaults.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Read`] / [`m2dm_core::Error::Parse`] for the file, [`m2dm_core::Error::Invalid`] for an
    /// unknown `hidden_act` or a
    /// config [`validate`](Self::validate) rejects.
    pub fn from_hf_config(path: &Path) -> Result<ClipTextConfig> {
        let json: HfConfig = hf::read_json(path)?;
        let text = json.text_config.as_ref().unwrap_or(&json.root);
        let d = ClipTextConfig::new();
        let hidden_act = match text.hidden_act.as_deref() {
            None | Some("quick_gelu") => ClipActivation::QuickGelu,
            Some("gelu") => ClipActivation::Gelu,
            Some(other) => {
                return Err(Error::invalid(
                    format!("{}: hidden_act", path.display()),
                    format!("`{other}` is not supported (quick_gelu or gelu)"),
                ));
            }
        };
        let config = ClipTextConfig {
            vocab_size: text.vocab_size.unwrap_or(d.vocab_size),
            hidden_size: text.hidden_size.unwrap_or(d.hidden_size),
            intermediate_size: text.intermediate_size.unwrap_or(d.intermediate_size),
            num_hidden_layers: text.num_hidden_layers.unwrap_or(d.num_hidden_layers),
            num_attention_heads: text.num_attention_heads.unwrap_or(d.num_attention_heads),
            max_position_embeddings: text.max_position_embeddings.unwrap_or(d.max_position_embeddings),
            layer_norm_eps: text.layer_norm_eps.unwrap_or(d.layer_norm_eps),
            projection_dim: json.projection_dim.or(text.projection_dim).unwrap_or(d.projection_dim),
            hidden_act,
        };
        config.validate().map_err(|e| hf::in_config_file(path, e))?;
        Ok(config)
    }

    /// Checks that every size is at least 1 and that the heads divide the width.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Invalid`] naming the field at fault.
    pub fn validate(&self) -> Result<()> {
        let sizes = [
            ("vocab_size", self.vocab_size),
            ("hidden_size", self.hidden_size),
            ("intermediate_size", self.intermediate_size),
            ("num_attention_heads", self.num_attention_heads),
            ("max_position_embeddings", self.max_position_embeddings),
            ("projection_dim", self.projection_dim),
        ];
        hf::check_transformer_config(
            "CLIP text config",
            &sizes,
            self.hidden_size,
            self.num_attention_heads,
            self.layer_norm_eps,
        )
    }

    /// Builds the tower with fresh weights (lazy, drawn on first use); [`ClipTextModel::load_safetensors`] loads
    /// pretrained ones.
    ///
    /// # Panics
    ///
    /// If [`validate`](Self::validate) fails.
    pub fn init<B: Backend>(&self, device: &B::Device) -> ClipTextModel<B> {
        if let Err(e) = self.validate() {
            panic!("cannot build the CLIP text model: {e}");
        }
        let d = self.hidden_size;
        let layer = || ClipEncoderLayer {
            self_attn: MultiHeadAttentionConfig::new(d, self.num_attention_heads).with_dropout(0.0).init(device),
            layer_norm1: LayerNormConfig::new(d).with_epsilon(self.layer_norm_eps).init(device),
            mlp: ClipMlp {
                fc1: LinearConfig::new(d, self.intermediate_size).init(device),
                fc2: LinearConfig::new(self.intermediate_size, d).init(device),
            },
            layer_norm2: LayerNormConfig::new(d).with_epsilon(self.layer_norm_eps).init(device),
        };
        ClipTextModel {
            token_embedding: EmbeddingConfig::new(self.vocab_size, d).init(device),
            position_embedding: EmbeddingConfig::new(self.max_position_embeddings, d).init(device),
            layers: (0..self.num_hidden_layers).map(|_| layer()).collect(),
            final_layer_norm: LayerNormConfig::new(d).with_epsilon(self.layer_norm_eps).init(device),
            text_projection: LinearConfig::new(d, self.projection_dim).with_bias(false).init(device),
            activation: self.hidden_act,
            hidden_size: d,
            projection_dim: self.projection_dim,
            max_positions: self.max_position_embeddings,
        }
    }
}

/// The MLP of a CLIP layer.
#[derive(Module, Debug)]
pub struct ClipMlp<B: Backend> {
    fc1: Linear<B>,
    fc2: Linear<B>,
}

/// One pre-LN CLIP transformer layer.
#[derive(Module, Debug)]
pub struct ClipEncoderLayer<B: Backend> {
    self_attn: MultiHeadAttention<B>,
    layer_norm1: LayerNorm<B>,
    mlp: ClipMlp<B>,
    layer_norm2: LayerNorm<B>,
}

/// What the CLIP text tower computes.
#[derive(Clone, Debug)]
pub struct ClipTextOutput<B: Backend> {
    /// Final hidden states (after the final LayerNorm), `[batch, L, hidden_size]` (HF `last_hidden_state`).
    pub hidden: Tensor<B, 3>,
    /// The hidden state at the end-of-text token, `[batch, hidden_size]` (HF `pooler_output`).
    pub pooled: Tensor<B, 2>,
    /// Its projection, `[batch, projection_dim]` (HF `text_embeds`, OpenAI's `encode_text`).
    pub embeds: Tensor<B, 2>,
}

/// CLIP's text tower (see the module documentation). Built by [`ClipTextConfig::init`].
#[derive(Module, Debug)]
pub struct ClipTextModel<B: Backend> {
    token_embedding: Embedding<B>,
    position_embedding: Embedding<B>,
    layers: Vec<ClipEncoderLayer<B>>,
    final_layer_norm: LayerNorm<B>,
    text_projection: Linear<B>,
    #[module(skip)]
    activation: ClipActivation,
    hidden_size: usize,
    projection_dim: usize,
    max_positions: usize,
}

/// The HF checkpoint modules of the text tower and their burn paths (see [`ClipTextModel::load_safetensors`]).
const GLOBAL_KEYS: &[ModuleEntry] = &[
    ("text_model.embeddings.token_embedding", "token_embedding", Kind::Embedding),
    ("text_model.embeddings.position_embedding", "position_embedding", Kind::Embedding),
    ("text_model.final_layer_norm", "final_layer_norm", Kind::LayerNorm),
    ("text_projection", "text_projection", Kind::LinearNoBias),
];
const LAYER_KEYS: &[ModuleEntry] = &[
    ("text_model.encoder.layers.{i}.self_attn.q_proj", "layers.{i}.self_attn.query", Kind::Linear),
    ("text_model.encoder.layers.{i}.self_attn.k_proj", "layers.{i}.self_attn.key", Kind::Linear),
    ("text_model.encoder.layers.{i}.self_attn.v_proj", "layers.{i}.self_attn.value", Kind::Linear),
    ("text_model.encoder.layers.{i}.self_attn.out_proj", "layers.{i}.self_attn.output", Kind::Linear),
    ("text_model.encoder.layers.{i}.layer_norm1", "layers.{i}.layer_norm1", Kind::LayerNorm),
    ("text_model.encoder.layers.{i}.mlp.fc1", "layers.{i}.mlp.fc1", Kind::Linear),
    ("text_model.encoder.layers.{i}.mlp.fc2", "layers.{i}.mlp.fc2", Kind::Linear),
    ("text_model.encoder.layers.{i}.layer_norm2", "layers.{i}.layer_norm2", Kind::LayerNorm),
];

impl<B: Backend> ClipTextModel<B> {
    /// Width of the hidden states.
    pub fn hidden_size(&self) -> usize {
        self.hidden_size
    }

    /// Width of the text embedding.
    pub fn projection_dim(&self) -> usize {
        self.projection_dim
    }

    /// Context length.
    pub fn max_positions(&self) -> usize {
        self.max_positions
    }

    /// Number of token ids.
    pub fn vocab_size(&self) -> usize {
        self.token_embedding.weight.dims()[0]
    }

    /// `(checkpoint key, burn parameter path)` of every parameter: the key map of
    /// [`load_safetensors`](Self::load_safetensors).
    pub fn key_map(&self) -> Vec<(String, String)> {
        self.key_table().parameters().into_iter().map(|(hf, burn, _)| (hf, burn)).collect()
    }

    fn key_table(&self) -> KeyMap {
        KeyMap::new(GLOBAL_KEYS, LAYER_KEYS, self.layers.len())
    }

    /// Loads the text tower of a HF CLIP checkpoint (`model.safetensors` of `CLIPModel`, e.g.
    /// `openai/clip-vit-base-patch32`, or of `CLIPTextModelWithProjection`) into this model, built with the
    /// checkpoint's config. Other keys (the vision tower, `logit_scale`, `position_ids`) are ignored.
    ///
    /// The key map (`{i}` = layer index; LayerNorm `weight`/`bias` become burn's `gamma`/`beta`, and Linear
    /// weights, `[out, in]` in the file, are transposed to burn's `[in, out]` by burn-store's PyTorch adapter):
    ///
    /// | checkpoint key | burn parameter |
    /// |---|---|
    /// | `text_model.embeddings.token_embedding.weight` `[vocab, d]` | `token_embedding.weight` |
    /// | `text_model.embeddings.position_embedding.weight` `[77, d]` | `position_embedding.weight` |
    /// | `text_model.encoder.layers.{i}.self_attn.q_proj.{weight,bias}` | `layers.{i}.self_attn.query.{weight,bias}` |
    /// | `text_model.encoder.layers.{i}.self_attn.k_proj.{weight,bias}` | `layers.{i}.self_attn.key.{weight,bias}` |
    /// | `text_model.encoder.layers.{i}.self_attn.v_proj.{weight,bias}` | `layers.{i}.self_attn.value.{weight,bias}` |
    /// | `text_model.encoder.layers.{i}.self_attn.out_proj.{weight,bias}` | `layers.{i}.self_attn.output.{weight,bias}` |
    /// | `text_model.encoder.layers.{i}.layer_norm1.{weight,bias}` | `layers.{i}.layer_norm1.{gamma,beta}` |
    /// | `text_model.encoder.layers.{i}.mlp.fc1.{weight,bias}` | `layers.{i}.mlp.fc1.{weight,bias}` |
    /// | `text_model.encoder.layers.{i}.mlp.fc2.{weight,bias}` | `layers.{i}.mlp.fc2.{weight,bias}` |
    /// | `text_model.encoder.layers.{i}.layer_norm2.{weight,bias}` | `layers.{i}.layer_norm2.{gamma,beta}` |
    /// | `text_model.final_layer_norm.{weight,bias}` | `final_layer_norm.{gamma,beta}` |
    /// | `text_projection.weight` `[projection, d]` | `text_projection.weight` (no bias) |
    ///
    /// Half-precision checkpoints are cast to the backend's float type.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Read`] / [`Error::Checkpoint`] for an unreadable file, [`Error::CheckpointMismatch`] naming
    /// the
    /// checkpoint keys that are missing or misshapen.
    pub fn load_safetensors(self, path: &Path) -> Result<ClipTextModel<B>> {
        let map = self.key_table();
        let model = format!("CLIP text model (width {}, {} layers)", self.hidden_size, self.layers.len());
        hf::load_safetensors(self, path, &map, &model)
    }

    /// Runs the tower on token ids.
    ///
    /// Attention is causal only, as in CLIP: no padding mask is needed when the padding follows the end-of-text
    /// token (real tokens never attend to later positions). The pooled state is taken at the largest id of each
    /// row (see the module documentation).
    ///
    /// # Shapes
    ///
    /// - `ids`: `[batch, L]`, `L ≤ max_positions`, ids below `vocab_size`
    /// - output: hidden `[batch, L, hidden_size]`, pooled `[batch, hidden_size]`, embeds `[batch, projection_dim]`
    ///
    /// # Panics
    ///
    /// If `L` exceeds the context length.
    pub fn forward(&self, ids: Tensor<B, 2, Int>) -> ClipTextOutput<B> {
        let [batch, len] = ids.dims();
        assert!(len <= self.max_positions, "CLIP text model: {len} ids exceed the context of {}", self.max_positions);
        let device = ids.device();
        let positions = self.position_embedding.weight.val().narrow(0, 0, len).unsqueeze::<3>(); // [1, L, d]
        let mut x = self.token_embedding.forward(ids.clone()) + positions; // [batch, L, d]
        let causal = generate_autoregressive_mask::<B>(batch, len, &device); // [batch, L, L]
        for layer in &self.layers {
            x = layer.forward(x, causal.clone(), self.activation);
        }
        let hidden = self.final_layer_norm.forward(x); // [batch, L, d]
        let eot = ids.argmax(1).unsqueeze_dim::<3>(2).expand([batch, 1, self.hidden_size]); // [batch, 1, d]
        let pooled = hidden.clone().gather(1, eot).squeeze_dim::<2>(1); // [batch, d]
        let embeds = self.text_projection.forward(pooled.clone()); // [batch, projection]
        ClipTextOutput { hidden, pooled, embeds }
    }
}

impl<B: Backend> ClipEncoderLayer<B> {
    fn forward(&self, x: Tensor<B, 3>, causal: Tensor<B, 3, Bool>, activation: ClipActivation) -> Tensor<B, 3> {
        let h = self.layer_norm1.forward(x.clone());
        let x = x + self.self_attn.forward(MhaInput::self_attn(h).mask_attn(causal)).context;
        let h = self.mlp.fc1.forward(self.layer_norm2.forward(x.clone()));
        let h = match activation {
            ClipActivation::QuickGelu => h.clone() * sigmoid(h.mul_scalar(1.702)),
            ClipActivation::Gelu => gelu(h),
        };
        x + self.mlp.fc2.forward(h)
    }
}

/// CLIP as a [`TextEncoder`]: its tokeniser and text tower. Token features are the final hidden states (zero at
/// padding), the pooled vector the text embedding (the projected end-of-text state, CLIP's sentence embedding).
#[derive(Debug)]
pub struct ClipTextEncoder<B: Backend> {
    model: ClipTextModel<B>,
    tokenizer: TextTokenizer,
}

impl<B: Backend> ClipTextEncoder<B> {
    /// Pairs a tower with its tokeniser.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Invalid`] when the tokeniser yields ids the model has no embedding for, or more ids than its
    /// context, or when the projection width differs from the hidden width (a [`TextEncoder`] has one width for
    /// tokens and pooled vector; every OpenAI ViT text tower has them equal).
    pub fn new(model: ClipTextModel<B>, tokenizer: TextTokenizer) -> Result<ClipTextEncoder<B>> {
        if tokenizer.vocab_size() > model.vocab_size() {
            return Err(Error::invalid(
                "CLIP text encoder",
                format!("the tokenizer has {} ids but the model embeds {}", tokenizer.vocab_size(), model.vocab_size()),
            ));
        }
        if tokenizer.max_len() > model.max_positions() {
            return Err(Error::invalid(
                "CLIP text encoder",
                format!(
                    "the tokenizer's context {} exceeds the model's {}",
                    tokenizer.max_len(),
                    model.max_positions()
                ),
            ));
        }
        if model.projection_dim() != model.hidden_size() {
            return Err(Error::invalid(
                "CLIP text encoder",
                format!(
                    "projection_dim {} differs from hidden_size {}: token features and the pooled embedding need one width",
                    model.projection_dim(),
                    model.hidden_size()
                ),
            ));
        }
        Ok(ClipTextEncoder { model, tokenizer })
    }

    /// Loads a HF CLIP directory: `config.json` (ViT-B/32's when absent), `model.safetensors`, and `tokenizer.json`
    /// or else OpenAI's `bpe_simple_vocab_16e6.txt.gz`.
    ///
    /// # Errors
    ///
    /// What [`ClipTextConfig::from_hf_config`], [`ClipTextModel::load_safetensors`], the tokeniser loaders and
    /// [`new`](Self::new) report; [`m2dm_core::Error::Read`] naming `tokenizer.json` when neither tokeniser file
    /// exists.
    pub fn from_pretrained(dir: &Path, device: &B::Device) -> Result<ClipTextEncoder<B>> {
        let config_path = dir.join("config.json");
        let config = if config_path.is_file() {
            ClipTextConfig::from_hf_config(&config_path)?
        } else {
            ClipTextConfig::vit_b32()
        };
        let model = config.init::<B>(device).load_safetensors(&dir.join("model.safetensors"))?;
        let (json, bpe) = (dir.join("tokenizer.json"), dir.join("bpe_simple_vocab_16e6.txt.gz"));
        let tokenizer = if json.is_file() {
            TextTokenizer::from_file(&json, CLIP_CONTEXT.min(config.max_position_embeddings), CLIP_PAD_ID)?
        } else if bpe.is_file() {
            TextTokenizer::clip_from_bpe(&bpe)?
        } else {
            let source =
                std::io::Error::new(std::io::ErrorKind::NotFound, "no tokenizer.json nor bpe_simple_vocab_16e6.txt.gz");
            return Err(m2dm_core::Error::Read { path: json, source }.into());
        };
        ClipTextEncoder::new(model, tokenizer)
    }

    /// The text tower.
    pub fn model(&self) -> &ClipTextModel<B> {
        &self.model
    }

    /// The tokeniser.
    pub fn tokenizer(&self) -> &TextTokenizer {
        &self.tokenizer
    }
}

impl<B: Backend> TextEncoder<B> for ClipTextEncoder<B> {
    fn dim(&self) -> usize {
        self.model.hidden_size()
    }

    /// `L` counts the start and end tokens; captions beyond 77 ids are truncated, keeping `<|endoftext|>`.
    fn encode(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>> {
        let batch = self.tokenizer.encode(texts)?;
        let (ids, padding) = batch.tensors::<B>(device);
        let out = self.model.forward(ids);
        let [b, len, d] = out.hidden.dims();
        let pad3 = padding.clone().unsqueeze_dim::<3>(2).expand([b, len, d]);
        Ok(TextFeatures { tokens: out.hidden.mask_fill(pad3, 0.0), padding, pooled: out.embeds })
    }
}
