//! Frozen pretrained text encoders behind a per-caption cache, and the choice of encoder a model records.
//!
//! A frozen encoder (CLIP, MiniLM) gives the same features for a caption at every training step, so training
//! computes them once per distinct caption ([`FrozenTextEncoder::precompute`]) and reads them from host memory
//! afterwards. The cache holds plain `f32`s, not tensors, so one [`FrozenTextEncoder`] serves every backend: the
//! autodiff backend of training reads the features the inner backend computed, and the denoiser that owns it stays
//! a burn module with no parameter of the encoder's (the encoder is not trained and not saved with the model).
//!
//! [`TextEncoderChoice`] is what a diffusion run records (`"builtin"`, `"clip:PATH"`, `"minilm:PATH"`), so that
//! generation loads the encoder the model was trained with.
//!
//! Memory: a caption costs `L · D · 4` bytes (`L` its token count). HumanML3D's ~44k training captions with CLIP
//! ViT-B/32 (`D` = 512, `L` ≈ 15 after dropping padding) take about 1.4 GB.

use std::collections::HashMap;
use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::{Arc, Mutex, PoisonError, RwLock};

use burn::tensor::backend::Backend;
use burn::tensor::{Bool, Tensor, TensorData};

use crate::{BertTextEncoder, ClipTextEncoder, TextEncoder, TextFeatures};
use crate::{Error, Result};
use m2dm_core::run::Progress;

/// Which text encoder a diffusion model is conditioned on, as the command line (`--text-encoder`) and a run's
/// `config.json` spell it: `builtin`, `clip:PATH` or `minilm:PATH`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum TextEncoderChoice {
    /// The built-in word encoder, trained jointly with the denoiser (its vocabulary is saved in the run).
    #[default]
    Builtin,
    /// A frozen pretrained encoder loaded from a directory.
    Pretrained {
        /// The architecture.
        kind: PretrainedText,
        /// The directory of its HuggingFace-format files.
        path: PathBuf,
    },
}

/// The pretrained text encoders m2dm can load.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PretrainedText {
    /// CLIP's text tower ([`ClipTextEncoder::from_pretrained`]), as M2DM conditions on (§4.1).
    Clip,
    /// A sentence-transformers BERT with mean pooling, such as all-MiniLM-L6-v2
    /// ([`BertTextEncoder::from_pretrained`]).
    MiniLm,
}

impl PretrainedText {
    /// The prefix of the choice's spelling (`clip`, `minilm`).
    pub fn name(self) -> &'static str {
        match self {
            PretrainedText::Clip => "clip",
            PretrainedText::MiniLm => "minilm",
        }
    }
}

impl TextEncoderChoice {
    /// The pretrained encoder's directory, made absolute (so a recorded choice does not depend on the directory
    /// the command ran in); the built-in choice as is.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Read`] naming the directory when it does not exist.
    pub fn canonicalize(&self) -> Result<TextEncoderChoice> {
        match self {
            TextEncoderChoice::Builtin => Ok(TextEncoderChoice::Builtin),
            TextEncoderChoice::Pretrained { kind, path } => {
                let absolute =
                    path.canonicalize().map_err(|source| m2dm_core::Error::Read { path: path.clone(), source })?;
                Ok(TextEncoderChoice::Pretrained { kind: *kind, path: absolute })
            }
        }
    }

    /// Loads the pretrained encoder on `device` behind an empty cache; `None` for the built-in choice.
    ///
    /// # Errors
    ///
    /// What the encoder's `from_pretrained` reports (missing or misshapen files, named).
    pub fn load<B: Backend>(&self, device: &B::Device) -> Result<Option<FrozenTextEncoder>> {
        let TextEncoderChoice::Pretrained { kind, path } = self else { return Ok(None) };
        let encoder = match kind {
            PretrainedText::Clip => {
                FrozenTextEncoder::new(ClipTextEncoder::<B>::from_pretrained(path, device)?, device)
            }
            PretrainedText::MiniLm => {
                FrozenTextEncoder::new(BertTextEncoder::<B>::from_pretrained(path, device)?, device)
            }
        };
        Ok(Some(encoder.with_name(self.to_string())))
    }
}

impl fmt::Display for TextEncoderChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TextEncoderChoice::Builtin => f.write_str("builtin"),
            TextEncoderChoice::Pretrained { kind, path } => write!(f, "{}:{}", kind.name(), path.display()),
        }
    }
}

impl FromStr for TextEncoderChoice {
    type Err = Error;

    fn from_str(s: &str) -> Result<TextEncoderChoice> {
        let bad = |problem: &str| Error::invalid(format!("text encoder `{s}`"), problem);
        if s == "builtin" {
            return Ok(TextEncoderChoice::Builtin);
        }
        let (prefix, path) = s.split_once(':').ok_or_else(|| bad("expected builtin, clip:PATH or minilm:PATH"))?;
        let kind = match prefix {
            "clip" => PretrainedText::Clip,
            "minilm" => PretrainedText::MiniLm,
            _ => return Err(bad("the encoder must be builtin, clip:PATH or minilm:PATH")),
        };
        if path.is_empty() {
            return Err(bad("the path of the encoder's directory is empty"));
        }
        Ok(TextEncoderChoice::Pretrained { kind, path: PathBuf::from(path) })
    }
}

impl serde::Serialize for TextEncoderChoice {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for TextEncoderChoice {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// One caption's features on the host: `len` token vectors of `dim` floats, row-major, and the pooled vector.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptionFeatures {
    /// `[len, dim]`, without padding.
    pub tokens: Vec<f32>,
    /// The token count `L` (special tokens included).
    pub len: usize,
    /// `[dim]`.
    pub pooled: Vec<f32>,
}

/// A frozen encoder that can compute features on demand: a [`TextEncoder`] on its own backend and device,
/// returning host floats.
trait HostEncoder: Send {
    fn encode_host(&self, texts: &[&str]) -> Result<Vec<CaptionFeatures>>;
}

struct OnDevice<B: Backend, E> {
    encoder: E,
    device: B::Device,
}

impl<B: Backend, E: TextEncoder<B> + Send> HostEncoder for OnDevice<B, E> {
    fn encode_host(&self, texts: &[&str]) -> Result<Vec<CaptionFeatures>> {
        let features = self.encoder.encode(texts, &self.device)?;
        let [batch, len, dim] = features.tokens.dims();
        let tokens: Vec<f32> = features.tokens.into_data().iter::<f32>().collect();
        let padding: Vec<bool> = features.padding.into_data().iter::<bool>().collect();
        let pooled: Vec<f32> = features.pooled.into_data().iter::<f32>().collect();
        Ok((0..batch)
            .map(|b| {
                let kept = padding[b * len..(b + 1) * len].iter().take_while(|pad| !**pad).count();
                CaptionFeatures {
                    tokens: tokens[b * len * dim..(b * len + kept) * dim].to_vec(),
                    len: kept,
                    pooled: pooled[b * dim..(b + 1) * dim].to_vec(),
                }
            })
            .collect())
    }
}

/// A frozen text encoder whose features are cached per caption on the host; a [`TextEncoder`] for every backend.
///
/// Built from a live encoder ([`new`](Self::new)), it encodes captions it has not seen and keeps them; built from
/// features alone ([`from_features`](Self::from_features)), it knows only those. Clones share the cache.
#[derive(Clone)]
pub struct FrozenTextEncoder {
    name: String,
    dim: usize,
    cache: Arc<RwLock<HashMap<String, Arc<CaptionFeatures>>>>,
    live: Option<Arc<Mutex<dyn HostEncoder>>>,
}

impl fmt::Debug for FrozenTextEncoder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FrozenTextEncoder")
            .field("name", &self.name)
            .field("dim", &self.dim)
            .field("cached", &self.cached())
            .field("live", &self.live.is_some())
            .finish()
    }
}

impl FrozenTextEncoder {
    /// Wraps a live encoder running on `device`, with an empty cache.
    pub fn new<B: Backend, E: TextEncoder<B> + Send + 'static>(encoder: E, device: &B::Device) -> FrozenTextEncoder {
        let dim = encoder.dim();
        FrozenTextEncoder {
            name: "frozen text encoder".into(),
            dim,
            cache: Arc::default(),
            live: Some(Arc::new(Mutex::new(OnDevice::<B, E> { encoder, device: device.clone() }))),
        }
    }

    /// An encoder that knows only `features` (each `dim` wide), and fails on other captions.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Invalid`] when a caption's vectors are not `dim` wide.
    pub fn from_features(
        dim: usize,
        features: impl IntoIterator<Item = (String, CaptionFeatures)>,
    ) -> Result<FrozenTextEncoder> {
        let mut cache = HashMap::new();
        for (caption, f) in features {
            if f.tokens.len() != f.len * dim || f.pooled.len() != dim || f.len == 0 {
                return Err(Error::invalid(
                    format!("features of caption \"{caption}\""),
                    format!(
                        "expected {} token floats and {dim} pooled floats, got {} and {}",
                        f.len * dim,
                        f.tokens.len(),
                        f.pooled.len()
                    ),
                ));
            }
            cache.insert(caption, Arc::new(f));
        }
        Ok(FrozenTextEncoder {
            name: "cached text features".into(),
            dim,
            cache: Arc::new(RwLock::new(cache)),
            live: None,
        })
    }

    /// The same encoder, named `name` in error messages (a [`TextEncoderChoice`]'s spelling).
    pub fn with_name(mut self, name: impl Into<String>) -> FrozenTextEncoder {
        self.name = name.into();
        self
    }

    /// Its name in error messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Distinct captions in the cache.
    pub fn cached(&self) -> usize {
        self.cache.read().unwrap_or_else(PoisonError::into_inner).len()
    }

    /// The cached features of `caption`, if any.
    pub fn get(&self, caption: &str) -> Option<Arc<CaptionFeatures>> {
        self.cache.read().unwrap_or_else(PoisonError::into_inner).get(caption).cloned()
    }

    /// Encodes every distinct caption of `captions` that is not cached yet, `batch` at a time, reporting to
    /// `progress`; returns how many were encoded.
    ///
    /// # Errors
    ///
    /// [`Error::EmptyCaption`] (with the caption's index in `captions`) for an empty caption, and what
    /// [`encode`](TextEncoder::encode) reports.
    pub fn precompute<'a>(
        &self,
        captions: impl IntoIterator<Item = &'a str>,
        batch: usize,
        progress: &mut dyn Progress,
    ) -> Result<usize> {
        let mut missing: Vec<&str> = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for (index, caption) in captions.into_iter().enumerate() {
            if caption.trim().is_empty() {
                return Err(Error::EmptyCaption { index });
            }
            if seen.insert(caption) && self.get(caption).is_none() {
                missing.push(caption);
            }
        }
        if missing.is_empty() {
            return Ok(0);
        }
        // Similar lengths together: less padding to run through the encoder.
        missing.sort_by_key(|c| (c.len(), *c));
        progress.start(&format!("encoding captions with {}", self.name), 0, missing.len() as u64);
        let mut done = 0;
        for chunk in missing.chunks(batch.max(1)) {
            self.encode_missing(chunk)?;
            done += chunk.len();
            progress.step(done as u64, "");
        }
        progress.finish();
        Ok(missing.len())
    }

    fn encode_missing(&self, captions: &[&str]) -> Result<()> {
        let Some(live) = &self.live else {
            return Err(Error::invalid(
                format!("caption \"{}\"", captions[0]),
                format!("{} has no features for it and no encoder to compute them", self.name),
            ));
        };
        let features = live.lock().unwrap_or_else(PoisonError::into_inner).encode_host(captions)?;
        let mut cache = self.cache.write().unwrap_or_else(PoisonError::into_inner);
        for (caption, f) in captions.iter().zip(features) {
            cache.insert((*caption).to_owned(), Arc::new(f));
        }
        Ok(())
    }
}

impl<B: Backend> TextEncoder<B> for FrozenTextEncoder {
    fn dim(&self) -> usize {
        self.dim
    }

    /// The cached features, padded to the batch's longest caption; captions not cached are encoded first (or
    /// fail, without a live encoder).
    fn encode(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>> {
        if texts.is_empty() {
            return Err(Error::invalid("captions", "no caption to encode (the batch is empty)"));
        }
        if let Some(index) = texts.iter().position(|t| t.trim().is_empty()) {
            return Err(Error::EmptyCaption { index });
        }
        let mut missing: Vec<&str> = texts.iter().copied().filter(|t| self.get(t).is_none()).collect();
        missing.sort_unstable();
        missing.dedup();
        if !missing.is_empty() {
            self.encode_missing(&missing)?;
        }
        let rows: Vec<Arc<CaptionFeatures>> = texts
            .iter()
            .map(|t| self.get(t).ok_or_else(|| Error::invalid(*t, "not in the cache")))
            .collect::<Result<_>>()?;
        let (batch, dim) = (rows.len(), self.dim);
        let len = rows.iter().map(|r| r.len).max().unwrap_or(0);
        let mut tokens = vec![0.0f32; batch * len * dim];
        let mut padding = vec![true; batch * len];
        let mut pooled = Vec::with_capacity(batch * dim);
        for (b, row) in rows.iter().enumerate() {
            tokens[b * len * dim..(b * len + row.len) * dim].copy_from_slice(&row.tokens);
            padding[b * len..b * len + row.len].fill(false);
            pooled.extend_from_slice(&row.pooled);
        }
        Ok(TextFeatures {
            tokens: Tensor::from_data(TensorData::new(tokens, [batch, len, dim]), device),
            padding: Tensor::<B, 2, Bool>::from_data(TensorData::new(padding, [batch, len]), device),
            pooled: Tensor::from_data(TensorData::new(pooled, [batch, dim]), device),
        })
    }
}

#[cfg(test)]
mod tests {
    use burn::backend::NdArray;

    use super::*;
    use crate::{Vocabulary, WordEncoderConfig};
    use m2dm_core::run::Silent;

    type TestBackend = NdArray<f32>;

    fn pretrained(kind: PretrainedText, path: &str) -> TextEncoderChoice {
        TextEncoderChoice::Pretrained { kind, path: PathBuf::from(path) }
    }

    const CAPTIONS: [&str; 3] = ["a person walks forward", "someone jumps", "a person waves the left hand twice"];

    fn word_encoder() -> crate::WordEncoder<TestBackend> {
        let vocabulary = Vocabulary::build(CAPTIONS, 1);
        WordEncoderConfig::new(vocabulary.len())
            .with_dim(8)
            .with_layers(1)
            .with_heads(2)
            .init(vocabulary, &Default::default())
    }

    fn floats<const D: usize>(t: Tensor<TestBackend, D>) -> Vec<f32> {
        t.into_data().iter::<f32>().collect()
    }

    #[test]
    fn choices_parse_print_and_round_trip_through_json() {
        assert_eq!("builtin".parse::<TextEncoderChoice>().unwrap(), TextEncoderChoice::Builtin);
        let clip: TextEncoderChoice = "clip:/models/clip-vit-base-patch32".parse().unwrap();
        assert_eq!(clip, pretrained(PretrainedText::Clip, "/models/clip-vit-base-patch32"));
        assert_eq!(clip.to_string(), "clip:/models/clip-vit-base-patch32");
        let minilm: TextEncoderChoice = "minilm:rel/dir:with:colons".parse().unwrap();
        assert_eq!(minilm, pretrained(PretrainedText::MiniLm, "rel/dir:with:colons"));
        let json = serde_json::to_string(&minilm).unwrap();
        assert_eq!(json, "\"minilm:rel/dir:with:colons\"");
        assert_eq!(serde_json::from_str::<TextEncoderChoice>(&json).unwrap(), minilm);
        for bad in ["", "clip", "clip:", "bert:/x", "Builtin"] {
            let err = bad.parse::<TextEncoderChoice>().unwrap_err().to_string();
            assert!(err.contains(&format!("`{bad}`")), "{bad}: {err}");
        }
        assert!(serde_json::from_str::<TextEncoderChoice>("\"gpt:/x\"").is_err());
    }

    #[test]
    fn canonicalize_names_a_missing_directory() {
        let err = pretrained(PretrainedText::MiniLm, "/no/such/minilm").canonicalize().unwrap_err();
        assert!(err.to_string().contains("/no/such/minilm"), "{err}");
        assert_eq!(TextEncoderChoice::Builtin.canonicalize().unwrap(), TextEncoderChoice::Builtin);
    }

    #[test]
    fn cached_features_equal_the_live_encoders_and_are_computed_once_per_caption() {
        let device = Default::default();
        let live = word_encoder();
        let direct = live.encode(&CAPTIONS, &device).unwrap();
        let frozen = FrozenTextEncoder::new(live, &device);
        let repeated = [CAPTIONS[0], CAPTIONS[1], CAPTIONS[0], CAPTIONS[2]];
        assert_eq!(frozen.precompute(repeated, 2, &mut Silent).unwrap(), 3);
        assert_eq!(frozen.precompute(repeated, 2, &mut Silent).unwrap(), 0, "all cached");
        assert_eq!(frozen.cached(), 3);
        let cached = TextEncoder::<TestBackend>::encode(&frozen, &CAPTIONS, &device).unwrap();
        assert_eq!(cached.tokens.dims(), direct.tokens.dims());
        cached.tokens.into_data().assert_approx_eq::<f32>(&direct.tokens.into_data(), Default::default());
        cached.pooled.into_data().assert_approx_eq::<f32>(&direct.pooled.into_data(), Default::default());
        assert_eq!(cached.padding.into_data(), direct.padding.into_data());
    }

    #[test]
    fn a_caption_batch_pads_to_its_longest_caption_with_zeros() {
        let dim = 2;
        let features = [
            ("short".to_string(), CaptionFeatures { tokens: vec![1.0, 2.0], len: 1, pooled: vec![0.5, 0.5] }),
            (
                "longer one".to_string(),
                CaptionFeatures { tokens: vec![3.0, 4.0, 5.0, 6.0, 7.0, 8.0], len: 3, pooled: vec![1.0, -1.0] },
            ),
        ];
        let frozen = FrozenTextEncoder::from_features(dim, features).unwrap();
        let out = TextEncoder::<TestBackend>::encode(&frozen, &["short", "longer one"], &Default::default()).unwrap();
        assert_eq!(out.tokens.dims(), [2, 3, 2]);
        assert_eq!(floats(out.tokens), [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!(
            out.padding.into_data().iter::<bool>().collect::<Vec<_>>(),
            [false, true, true, false, false, false]
        );
        assert_eq!(floats(out.pooled), [0.5, 0.5, 1.0, -1.0]);
    }

    #[test]
    fn unknown_empty_and_misshapen_captions_are_errors() {
        let device = Default::default();
        let f = CaptionFeatures { tokens: vec![1.0, 2.0], len: 1, pooled: vec![0.0, 0.0] };
        let frozen = FrozenTextEncoder::from_features(2, [("known".to_string(), f.clone())]).unwrap();
        let err = TextEncoder::<TestBackend>::encode(&frozen, &["known", "unknown"], &device).unwrap_err();
        assert!(err.to_string().contains("\"unknown\""), "{err}");
        let err = TextEncoder::<TestBackend>::encode(&frozen, &["known", "  "], &device).unwrap_err();
        assert!(matches!(err, Error::EmptyCaption { index: 1 }), "{err}");
        assert!(matches!(frozen.precompute(["known", ""], 4, &mut Silent), Err(Error::EmptyCaption { index: 1 })));
        let err = FrozenTextEncoder::from_features(3, [("known".to_string(), f)]).unwrap_err();
        assert!(err.to_string().contains("known"), "{err}");
    }
}
