//! A BERT encoder (Devlin et al. 2019) with sentence-transformers' mean pooling: the pipeline of
//! `sentence-transformers/all-MiniLM-L6-v2` (Wang et al. 2020, MiniLM; its `modules.json`: Transformer → Pooling
//! (mean over unpadded tokens) → Normalize). It follows HF transformers' `BertModel`
//! (`models/bert/modeling_bert.py`), whose checkpoints it loads.
//!
//! Word + position + token-type (all 0) embeddings → LayerNorm → post-LN layers (self-attention with the padding
//! mask, residual, LayerNorm; erf-GELU feed-forward, residual, LayerNorm), LayerNorm eps 1e-12. The sentence
//! embedding is the mean of the last hidden states over the unpadded tokens (`[CLS]` and `[SEP]` included),
//! L2-normalised when the config says so.

use std::path::Path;

use burn::config::Config;
use burn::module::Module;
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::gelu;
use burn::tensor::{Bool, Int, Tensor, backend::Backend};

use super::hf::{self, KeyMap, Kind, ModuleEntry};
use super::tokenizer::TextTokenizer;
use super::{TextEncoder, TextFeatures};
use crate::{Error, Result};

/// The value padded attention scores are filled with (HF uses the float minimum; both give weights of exactly 0
/// in f32).
const MASKED_SCORE: f64 = -1.0e9;

/// Configuration of the BERT encoder and its pooling, with HF `BertConfig`'s field names. The defaults are
/// all-MiniLM-L6-v2's.
#[derive(Config, Debug, PartialEq)]
pub struct BertConfig {
    /// Number of token ids (BERT's uncased WordPiece vocabulary: 30 522).
    #[config(default = 30522)]
    pub vocab_size: usize,
    /// Width of the hidden states.
    #[config(default = 384)]
    pub hidden_size: usize,
    /// Transformer layers.
    #[config(default = 6)]
    pub num_hidden_layers: usize,
    /// Attention heads; must divide `hidden_size`.
    #[config(default = 12)]
    pub num_attention_heads: usize,
    /// Width of the feed-forward layer.
    #[config(default = 1536)]
    pub intermediate_size: usize,
    /// Learned positions.
    #[config(default = 512)]
    pub max_position_embeddings: usize,
    /// Token types (segments); only type 0 is used.
    #[config(default = 2)]
    pub type_vocab_size: usize,
    /// LayerNorm epsilon.
    #[config(default = 1e-12)]
    pub layer_norm_eps: f64,
    /// Whether the pooled sentence embedding is L2-normalised (sentence-transformers' `Normalize` module).
    #[config(default = true)]
    pub normalize: bool,
}

#[derive(serde::Deserialize)]
struct HfBertConfig {
    vocab_size: usize,
    hidden_size: usize,
    num_hidden_layers: usize,
    num_attention_heads: usize,
    intermediate_size: usize,
    max_position_embeddings: usize,
    #[serde(default = "two")]
    type_vocab_size: usize,
    #[serde(default = "bert_eps")]
    layer_norm_eps: f64,
    #[serde(default = "gelu_name")]
    hidden_act: String,
    #[serde(default = "absolute")]
    position_embedding_type: String,
}

fn two() -> usize {
    2
}
fn bert_eps() -> f64 {
    1e-12
}
fn gelu_name() -> String {
    "gelu".into()
}
fn absolute() -> String {
    "absolute".into()
}

/// One entry of sentence-transformers' `modules.json`.
#[derive(serde::Deserialize)]
struct SentenceModule {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    path: String,
}

#[derive(serde::Deserialize)]
struct PoolingConfig {
    #[serde(default)]
    pooling_mode_mean_tokens: bool,
    #[serde(default)]
    pooling_mode_cls_token: bool,
    #[serde(default)]
    pooling_mode_max_tokens: bool,
    #[serde(default)]
    pooling_mode_mean_sqrt_len_tokens: bool,
}

impl BertConfig {
    /// all-MiniLM-L6-v2: width 384, 6 layers, 12 heads, feed-forward 1536, normalised mean pooling.
    pub fn minilm_l6() -> BertConfig {
        BertConfig::new()
    }

    /// A tiny encoder for tests: BERT's vocabulary, width 16, 2 layers, 2 heads, 64 positions.
    pub fn tiny() -> BertConfig {
        BertConfig::new()
            .with_hidden_size(16)
            .with_num_hidden_layers(2)
            .with_num_attention_heads(2)
            .with_intermediate_size(32)
            .with_max_position_embeddings(64)
    }

    /// Reads HF's `config.json` of a BERT model; `normalize` stays at its default (true), see
    /// [`BertTextEncoder::from_pretrained`] for reading it from `modules.json`.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Read`] / [`m2dm_core::Error::Parse`] for the file, [`m2dm_core::Error::Invalid`] for an
    /// activation other than `gelu`, a
    /// relative position embedding, or a config [`validate`](Self::validate) rejects.
    pub fn from_hf_config(path: &Path) -> Result<BertConfig> {
        let json: HfBertConfig = hf::read_json(path)?;
        let what = |field: &str| format!("{}: {field}", path.display());
        if json.hidden_act != "gelu" {
            return Err(Error::invalid(what("hidden_act"), format!("`{}` is not supported (gelu)", json.hidden_act)));
        }
        if json.position_embedding_type != "absolute" {
            return Err(Error::invalid(
                what("position_embedding_type"),
                format!("`{}` is not supported (absolute)", json.position_embedding_type),
            ));
        }
        let config = BertConfig {
            vocab_size: json.vocab_size,
            hidden_size: json.hidden_size,
            num_hidden_layers: json.num_hidden_layers,
            num_attention_heads: json.num_attention_heads,
            intermediate_size: json.intermediate_size,
            max_position_embeddings: json.max_position_embeddings,
            type_vocab_size: json.type_vocab_size,
            layer_norm_eps: json.layer_norm_eps,
            normalize: true,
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
            ("num_attention_heads", self.num_attention_heads),
            ("intermediate_size", self.intermediate_size),
            ("max_position_embeddings", self.max_position_embeddings),
            ("type_vocab_size", self.type_vocab_size),
        ];
        hf::check_transformer_config(
            "BERT config",
            &sizes,
            self.hidden_size,
            self.num_attention_heads,
            self.layer_norm_eps,
        )
    }

    /// Builds the encoder with fresh weights (lazy, drawn on first use); [`BertModel::load_safetensors`] loads
    /// pretrained ones.
    ///
    /// # Panics
    ///
    /// If [`validate`](Self::validate) fails.
    pub fn init<B: Backend>(&self, device: &B::Device) -> BertModel<B> {
        if let Err(e) = self.validate() {
            panic!("cannot build the BERT model: {e}");
        }
        let d = self.hidden_size;
        let norm = || LayerNormConfig::new(d).with_epsilon(self.layer_norm_eps).init(device);
        let layer = || BertLayer {
            attention: MultiHeadAttentionConfig::new(d, self.num_attention_heads)
                .with_dropout(0.0)
                .with_min_float(MASKED_SCORE)
                .init(device),
            attention_norm: norm(),
            intermediate: LinearConfig::new(d, self.intermediate_size).init(device),
            output: LinearConfig::new(self.intermediate_size, d).init(device),
            output_norm: norm(),
        };
        BertModel {
            word_embeddings: EmbeddingConfig::new(self.vocab_size, d).init(device),
            position_embeddings: EmbeddingConfig::new(self.max_position_embeddings, d).init(device),
            token_type_embeddings: EmbeddingConfig::new(self.type_vocab_size, d).init(device),
            embeddings_norm: norm(),
            layers: (0..self.num_hidden_layers).map(|_| layer()).collect(),
            hidden_size: d,
            max_positions: self.max_position_embeddings,
            normalize: self.normalize,
        }
    }
}

/// One post-LN BERT layer.
#[derive(Module, Debug)]
pub struct BertLayer<B: Backend> {
    attention: MultiHeadAttention<B>,
    attention_norm: LayerNorm<B>,
    intermediate: Linear<B>,
    output: Linear<B>,
    output_norm: LayerNorm<B>,
}

/// What the BERT encoder computes.
#[derive(Clone, Debug)]
pub struct BertOutput<B: Backend> {
    /// Last hidden states, `[batch, L, hidden_size]` (HF `last_hidden_state`; padding positions as computed).
    pub hidden: Tensor<B, 3>,
    /// The sentence embedding, `[batch, hidden_size]`: the mean over unpadded tokens, L2-normalised if configured.
    pub pooled: Tensor<B, 2>,
}

/// The BERT encoder with mean pooling (see the module documentation). Built by [`BertConfig::init`].
#[derive(Module, Debug)]
pub struct BertModel<B: Backend> {
    word_embeddings: Embedding<B>,
    position_embeddings: Embedding<B>,
    token_type_embeddings: Embedding<B>,
    embeddings_norm: LayerNorm<B>,
    layers: Vec<BertLayer<B>>,
    hidden_size: usize,
    max_positions: usize,
    normalize: bool,
}

const GLOBAL_KEYS: &[ModuleEntry] = &[
    ("embeddings.word_embeddings", "word_embeddings", Kind::Embedding),
    ("embeddings.position_embeddings", "position_embeddings", Kind::Embedding),
    ("embeddings.token_type_embeddings", "token_type_embeddings", Kind::Embedding),
    ("embeddings.LayerNorm", "embeddings_norm", Kind::LayerNorm),
];
const LAYER_KEYS: &[ModuleEntry] = &[
    ("encoder.layer.{i}.attention.self.query", "layers.{i}.attention.query", Kind::Linear),
    ("encoder.layer.{i}.attention.self.key", "layers.{i}.attention.key", Kind::Linear),
    ("encoder.layer.{i}.attention.self.value", "layers.{i}.attention.value", Kind::Linear),
    ("encoder.layer.{i}.attention.output.dense", "layers.{i}.attention.output", Kind::Linear),
    ("encoder.layer.{i}.attention.output.LayerNorm", "layers.{i}.attention_norm", Kind::LayerNorm),
    ("encoder.layer.{i}.intermediate.dense", "layers.{i}.intermediate", Kind::Linear),
    ("encoder.layer.{i}.output.dense", "layers.{i}.output", Kind::Linear),
    ("encoder.layer.{i}.output.LayerNorm", "layers.{i}.output_norm", Kind::LayerNorm),
];

impl<B: Backend> BertModel<B> {
    /// Width of the hidden states and of the sentence embedding.
    pub fn hidden_size(&self) -> usize {
        self.hidden_size
    }

    /// Longest input in ids.
    pub fn max_positions(&self) -> usize {
        self.max_positions
    }

    /// Number of token ids.
    pub fn vocab_size(&self) -> usize {
        self.word_embeddings.weight.dims()[0]
    }

    /// Whether the sentence embedding is L2-normalised.
    pub fn normalize(&self) -> bool {
        self.normalize
    }

    /// `(checkpoint key, burn parameter path)` of every parameter: the key map of
    /// [`load_safetensors`](Self::load_safetensors).
    pub fn key_map(&self) -> Vec<(String, String)> {
        self.key_table().parameters().into_iter().map(|(hf, burn, _)| (hf, burn)).collect()
    }

    fn key_table(&self) -> KeyMap {
        KeyMap::new(GLOBAL_KEYS, LAYER_KEYS, self.layers.len()).with_optional_prefix("bert.")
    }

    /// Loads a HF BERT checkpoint (`model.safetensors` of `BertModel`, as all-MiniLM-L6-v2 ships it, or of a task
    /// model whose keys start with `bert.`, which is stripped) into this model, built with the checkpoint's config.
    /// Other keys (`pooler.*`, `embeddings.position_ids`, task heads) are ignored.
    ///
    /// The key map (`{i}` = layer index; LayerNorm `weight`/`bias` become burn's `gamma`/`beta`, and Linear
    /// weights, `[out, in]` in the file, are transposed to burn's `[in, out]` by burn-store's PyTorch adapter):
    ///
    /// | checkpoint key | burn parameter |
    /// |---|---|
    /// | `embeddings.word_embeddings.weight` `[vocab, d]` | `word_embeddings.weight` |
    /// | `embeddings.position_embeddings.weight` `[512, d]` | `position_embeddings.weight` |
    /// | `embeddings.token_type_embeddings.weight` `[2, d]` | `token_type_embeddings.weight` |
    /// | `embeddings.LayerNorm.{weight,bias}` | `embeddings_norm.{gamma,beta}` |
    /// | `encoder.layer.{i}.attention.self.query.{weight,bias}` | `layers.{i}.attention.query.{weight,bias}` |
    /// | `encoder.layer.{i}.attention.self.key.{weight,bias}` | `layers.{i}.attention.key.{weight,bias}` |
    /// | `encoder.layer.{i}.attention.self.value.{weight,bias}` | `layers.{i}.attention.value.{weight,bias}` |
    /// | `encoder.layer.{i}.attention.output.dense.{weight,bias}` | `layers.{i}.attention.output.{weight,bias}` |
    /// | `encoder.layer.{i}.attention.output.LayerNorm.{weight,bias}` | `layers.{i}.attention_norm.{gamma,beta}` |
    /// | `encoder.layer.{i}.intermediate.dense.{weight,bias}` | `layers.{i}.intermediate.{weight,bias}` |
    /// | `encoder.layer.{i}.output.dense.{weight,bias}` | `layers.{i}.output.{weight,bias}` |
    /// | `encoder.layer.{i}.output.LayerNorm.{weight,bias}` | `layers.{i}.output_norm.{gamma,beta}` |
    ///
    /// Half-precision checkpoints are cast to the backend's float type.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Read`] / [`Error::Checkpoint`] for an unreadable file, [`Error::CheckpointMismatch`] naming
    /// the
    /// checkpoint keys that are missing or misshapen.
    pub fn load_safetensors(self, path: &Path) -> Result<BertModel<B>> {
        let map = self.key_table();
        let model = format!("BERT model (width {}, {} layers)", self.hidden_size, self.layers.len());
        hf::load_safetensors(self, path, &map, &model)
    }

    /// Runs the encoder on token ids with their padding mask (token types all 0, positions from 0).
    ///
    /// # Shapes
    ///
    /// - `ids`: `[batch, L]`, `L ≤ max_positions`, ids below `vocab_size`
    /// - `padding`: `[batch, L]`, `true` at padding; every row needs an unpadded position
    /// - output: hidden `[batch, L, hidden_size]`, pooled `[batch, hidden_size]`
    ///
    /// # Panics
    ///
    /// If `L` exceeds `max_positions` or the shapes disagree.
    pub fn forward(&self, ids: Tensor<B, 2, Int>, padding: Tensor<B, 2, Bool>) -> BertOutput<B> {
        let [batch, len] = ids.dims();
        assert!(len <= self.max_positions, "BERT model: {len} ids exceed the {} positions", self.max_positions);
        assert_eq!(padding.dims(), [batch, len], "BERT model: padding mask shape differs from the ids' shape");
        let positions = self.position_embeddings.weight.val().narrow(0, 0, len).unsqueeze::<3>(); // [1, L, d]
        let token_type = self.token_type_embeddings.weight.val().narrow(0, 0, 1).unsqueeze::<3>(); // [1, 1, d]
        let x = self.word_embeddings.forward(ids) + positions + token_type; // [batch, L, d]
        let mut x = self.embeddings_norm.forward(x);
        for layer in &self.layers {
            x = layer.forward(x, padding.clone());
        }
        // sentence-transformers' mean pooling: Σ h·m / max(Σ m, 1e-9), then F.normalize (eps 1e-12).
        let keep = padding.bool_not().float().unsqueeze_dim::<3>(2); // [batch, L, 1]
        let counts = keep.clone().sum_dim(1).clamp_min(1e-9).squeeze_dim::<2>(1); // [batch, 1]
        let mut pooled = (x.clone() * keep).sum_dim(1).squeeze_dim::<2>(1) / counts; // [batch, d]
        if self.normalize {
            let norm = pooled.clone().powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-12); // [batch, 1]
            pooled = pooled / norm;
        }
        BertOutput { hidden: x, pooled }
    }
}

impl<B: Backend> BertLayer<B> {
    fn forward(&self, x: Tensor<B, 3>, padding: Tensor<B, 2, Bool>) -> Tensor<B, 3> {
        let attended = self.attention.forward(MhaInput::self_attn(x.clone()).mask_pad(padding)).context;
        let x = self.attention_norm.forward(x + attended);
        let h = self.output.forward(gelu(self.intermediate.forward(x.clone())));
        self.output_norm.forward(x + h)
    }
}

/// A BERT sentence encoder (all-MiniLM-L6-v2) as a [`TextEncoder`]: its WordPiece tokeniser and the encoder. Token
/// features are the last hidden states (zero at padding), the pooled vector the (normalised) mean.
#[derive(Debug)]
pub struct BertTextEncoder<B: Backend> {
    model: BertModel<B>,
    tokenizer: TextTokenizer,
}

impl<B: Backend> BertTextEncoder<B> {
    /// Pairs an encoder with its tokeniser.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Invalid`] when the tokeniser yields ids the model has no embedding for, or more ids than its
    /// positions.
    pub fn new(model: BertModel<B>, tokenizer: TextTokenizer) -> Result<BertTextEncoder<B>> {
        if tokenizer.vocab_size() > model.vocab_size() {
            return Err(Error::invalid(
                "BERT text encoder",
                format!("the tokenizer has {} ids but the model embeds {}", tokenizer.vocab_size(), model.vocab_size()),
            ));
        }
        if tokenizer.max_len() > model.max_positions() {
            return Err(Error::invalid(
                "BERT text encoder",
                format!(
                    "the tokenizer's context {} exceeds the model's {}",
                    tokenizer.max_len(),
                    model.max_positions()
                ),
            ));
        }
        Ok(BertTextEncoder { model, tokenizer })
    }

    /// Loads a sentence-transformers directory (all-MiniLM-L6-v2's layout): `config.json`, `model.safetensors`,
    /// `tokenizer.json`; `sentence_bert_config.json`'s `max_seq_length` (else the model's positions) bounds the
    /// ids, and `modules.json` (when present) must pool by mean (`1_Pooling/config.json`) and decides the
    /// normalisation (a `Normalize` module); without it the embedding is normalised, as all-MiniLM-L6-v2's is.
    ///
    /// # Errors
    ///
    /// What the config, weight and tokeniser loaders and [`new`](Self::new) report; [`m2dm_core::Error::Invalid`] for a
    /// pooling mode other than the mean.
    pub fn from_pretrained(dir: &Path, device: &B::Device) -> Result<BertTextEncoder<B>> {
        let mut config = BertConfig::from_hf_config(&dir.join("config.json"))?;
        let modules_path = dir.join("modules.json");
        if modules_path.is_file() {
            let modules: Vec<SentenceModule> = hf::read_json(&modules_path)?;
            config.normalize = modules.iter().any(|m| m.kind.ends_with(".Normalize"));
            if let Some(pooling) = modules.iter().find(|m| m.kind.ends_with(".Pooling")) {
                let path = dir.join(&pooling.path).join("config.json");
                let p: PoolingConfig = hf::read_json(&path)?;
                if !p.pooling_mode_mean_tokens
                    || p.pooling_mode_cls_token
                    || p.pooling_mode_max_tokens
                    || p.pooling_mode_mean_sqrt_len_tokens
                {
                    return Err(Error::invalid(
                        path.display().to_string(),
                        "only mean pooling (pooling_mode_mean_tokens alone) is supported",
                    ));
                }
            }
        }
        #[derive(serde::Deserialize)]
        struct SentenceBertConfig {
            max_seq_length: usize,
        }
        let sbert = dir.join("sentence_bert_config.json");
        let max_len = if sbert.is_file() {
            hf::read_json::<SentenceBertConfig>(&sbert)?.max_seq_length.min(config.max_position_embeddings)
        } else {
            config.max_position_embeddings
        };
        let model = config.init::<B>(device).load_safetensors(&dir.join("model.safetensors"))?;
        let tokenizer = TextTokenizer::from_file(dir.join("tokenizer.json"), max_len, 0)?;
        BertTextEncoder::new(model, tokenizer)
    }

    /// The encoder.
    pub fn model(&self) -> &BertModel<B> {
        &self.model
    }

    /// The tokeniser.
    pub fn tokenizer(&self) -> &TextTokenizer {
        &self.tokenizer
    }
}

impl<B: Backend> TextEncoder<B> for BertTextEncoder<B> {
    fn dim(&self) -> usize {
        self.model.hidden_size()
    }

    /// `L` counts `[CLS]` and `[SEP]`; captions beyond the context are truncated, keeping `[SEP]`.
    fn encode(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>> {
        let batch = self.tokenizer.encode(texts)?;
        let (ids, padding) = batch.tensors::<B>(device);
        let out = self.model.forward(ids, padding.clone());
        let [b, len, d] = out.hidden.dims();
        let pad3 = padding.clone().unsqueeze_dim::<3>(2).expand([b, len, d]);
        Ok(TextFeatures { tokens: out.hidden.mask_fill(pad3, 0.0), padding, pooled: out.pooled })
    }
}
