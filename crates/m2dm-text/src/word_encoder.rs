//! The built-in word-level text encoder: word embeddings, learned positions and a small pre-norm transformer.

use burn::config::Config;
use burn::module::{Initializer, Module, Param};
use burn::nn::transformer::{TransformerEncoder, TransformerEncoderConfig};
use burn::nn::{Dropout, DropoutConfig, Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig};
use burn::tensor::{Bool, Int, Tensor, TensorData, backend::Backend};

use super::{PAD_ID, TextEncoder, TextFeatures, Vocabulary};
use crate::{Error, Result};

/// Standard deviation of the initial word and position embeddings (BERT's and VQ-Diffusion's 0.02).
const EMBEDDING_STD: f64 = 0.02;

/// Configuration of the built-in [`WordEncoder`].
///
/// The defaults make a small encoder (2 layers, 4 heads, width 256) that trains jointly with the denoiser on the
/// synthetic data in minutes; the feed-forward width is `4 · dim`. Make one with
/// `WordEncoderConfig::new(vocabulary.len())` and build it with [`init`](Self::init) or
/// [`try_init`](Self::try_init).
#[derive(Config, Debug, PartialEq)]
pub struct WordEncoderConfig {
    /// Number of word ids, the two special words included: the [`Vocabulary::len`] of the vocabulary it is built
    /// with.
    pub vocab_size: usize,
    /// Width `D` of the word features (and of the pooled vector).
    #[config(default = 256)]
    pub dim: usize,
    /// Transformer encoder layers (0 gives embeddings plus positions, normalised).
    #[config(default = 2)]
    pub layers: usize,
    /// Attention heads; must divide `dim`.
    #[config(default = 4)]
    pub heads: usize,
    /// Longest caption in words; longer captions are truncated to their first `max_words` words.
    #[config(default = 32)]
    pub max_words: usize,
    /// Dropout in the transformer and on the input embeddings (active only on autodiff backends).
    #[config(default = 0.1)]
    pub dropout: f64,
}

impl WordEncoderConfig {
    /// Checks the fields: `vocab_size ≥ 2` (the two special words), `dim`, `heads` and `max_words` at least 1,
    /// `heads` dividing `dim`, `dropout` in `[0, 1)`.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Invalid`] naming the field at fault.
    pub fn validate(&self) -> Result<()> {
        let invalid = |field: &str, problem: String| Err(Error::invalid(format!("word encoder `{field}`"), problem));
        if self.vocab_size < 2 {
            return invalid("vocab_size", format!("must be at least 2 (<pad> and <unk>), got {}", self.vocab_size));
        }
        if self.vocab_size > i32::MAX as usize {
            return invalid("vocab_size", format!("must be below {}, got {}", i32::MAX, self.vocab_size));
        }
        for (field, value) in [("dim", self.dim), ("heads", self.heads), ("max_words", self.max_words)] {
            if value == 0 {
                return invalid(field, "must be at least 1, got 0".into());
            }
        }
        if !self.dim.is_multiple_of(self.heads) {
            return invalid("heads", format!("({}) must divide dim ({})", self.heads, self.dim));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return invalid("dropout", format!("must be in [0, 1), got {}", self.dropout));
        }
        Ok(())
    }

    /// Builds the encoder with fresh weights for `vocabulary`.
    ///
    /// # Errors
    ///
    /// What [`validate`](Self::validate) reports, and [`m2dm_core::Error::Invalid`] when `vocabulary.len()` is not
    /// `vocab_size`.
    pub fn try_init<B: Backend>(&self, vocabulary: Vocabulary, device: &B::Device) -> Result<WordEncoder<B>> {
        self.validate()?;
        if vocabulary.len() != self.vocab_size {
            return Err(Error::invalid(
                "word encoder vocabulary",
                format!("has {} words but the config's vocab_size is {}", vocabulary.len(), self.vocab_size),
            ));
        }
        let normal = Initializer::Normal { mean: 0.0, std: EMBEDDING_STD };
        Ok(WordEncoder {
            embedding: EmbeddingConfig::new(self.vocab_size, self.dim).with_initializer(normal.clone()).init(device),
            position: normal.init([self.max_words, self.dim], device),
            dropout: DropoutConfig::new(self.dropout).init(),
            transformer: TransformerEncoderConfig::new(self.dim, 4 * self.dim, self.heads, self.layers)
                .with_dropout(self.dropout)
                .with_norm_first(true)
                .init(device),
            norm: LayerNormConfig::new(self.dim).init(device),
            dim: self.dim,
            max_words: self.max_words,
            vocabulary,
        })
    }

    /// Builds the encoder with fresh weights for `vocabulary`: [`try_init`](Self::try_init) for a config and a
    /// vocabulary known to fit.
    ///
    /// Parameters are lazy in burn (drawn on first use). To restore a trained encoder, build it with the saved
    /// vocabulary and load the record with [`Module::load_record`].
    ///
    /// # Panics
    ///
    /// If [`try_init`](Self::try_init) fails (an invalid config, or a vocabulary of another size).
    pub fn init<B: Backend>(&self, vocabulary: Vocabulary, device: &B::Device) -> WordEncoder<B> {
        self.try_init(vocabulary, device).unwrap_or_else(|e| panic!("cannot build the word encoder: {e}"))
    }
}

/// The built-in word-level text encoder.
///
/// A caption becomes its word ids ([`Vocabulary::ids`], unknown words as `<unk>`, truncated to `max_words`);
/// then word embedding + learned positional embedding → dropout → a pre-norm burn [`TransformerEncoder`]
/// (feed-forward `4 · dim`) with the batch's padding mask → LayerNorm. Token features at padding positions are
/// set to zero, and the pooled vector is the mean of the features over each caption's own (unpadded) tokens, so
/// neither depends on what else is in the batch.
///
/// It holds its [`Vocabulary`], but the vocabulary is not part of the module's record (burn records hold tensors
/// only): a run directory saves it beside the record ([`Vocabulary::save`]) and restores the encoder with
/// `config.init(Vocabulary::load(path)?, device).load_record(record)`.
#[derive(Module, Debug)]
pub struct WordEncoder<B: Backend> {
    embedding: Embedding<B>,
    /// Learned positional embedding, `[max_words, dim]`.
    position: Param<Tensor<B, 2>>,
    dropout: Dropout,
    transformer: TransformerEncoder<B>,
    norm: LayerNorm<B>,
    dim: usize,
    max_words: usize,
    #[module(skip)]
    vocabulary: Vocabulary,
}

impl<B: Backend> WordEncoder<B> {
    /// The vocabulary the encoder reads captions with.
    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocabulary
    }

    /// Longest caption in words; longer ones are truncated.
    pub fn max_words(&self) -> usize {
        self.max_words
    }

    /// The word embedding (`[vocab_size, dim]`), for inspection and tests.
    pub fn embedding(&self) -> &Embedding<B> {
        &self.embedding
    }

    /// The word ids of each caption, truncated to `max_words`.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Invalid`] for an empty batch, [`Error::EmptyCaption`] for the first caption without words.
    pub fn ids(&self, texts: &[&str]) -> Result<Vec<Vec<u32>>> {
        if texts.is_empty() {
            return Err(Error::invalid("captions", "no caption to encode (the batch is empty)"));
        }
        texts
            .iter()
            .enumerate()
            .map(|(index, text)| {
                let mut ids = self.vocabulary.ids(text);
                if ids.is_empty() {
                    return Err(Error::EmptyCaption { index });
                }
                ids.truncate(self.max_words);
                Ok(ids)
            })
            .collect()
    }

    /// Encodes word ids with their padding mask.
    ///
    /// # Shapes
    ///
    /// - `ids`: `[batch, L]`, ids below `vocab_size`, `L ≤ max_words`
    /// - `padding`: `[batch, L]`, `true` at padding; every row needs at least one unpadded position
    /// - output: tokens `[batch, L, dim]` (zero at padding), padding as given, pooled `[batch, dim]`
    ///
    /// # Panics
    ///
    /// If `L` exceeds `max_words` or the shapes disagree.
    pub fn forward(&self, ids: Tensor<B, 2, Int>, padding: Tensor<B, 2, Bool>) -> TextFeatures<B> {
        let [batch, len] = ids.dims();
        assert!(len <= self.max_words, "word encoder: {len} words exceed max_words {}", self.max_words);
        assert_eq!(padding.dims(), [batch, len], "word encoder: padding mask shape differs from the ids' shape");
        let position = self.position.val().narrow(0, 0, len).unsqueeze::<3>(); // [1, L, dim]
        let x = self.dropout.forward(self.embedding.forward(ids) + position); // [batch, L, dim]
        let x = m2dm_core::nn::transformer_encoder(&self.transformer, x, Some(padding.clone()));
        let pad3 = padding.clone().unsqueeze_dim::<3>(2).expand([batch, len, self.dim]);
        // A fill, not a product: nothing from padding positions reaches the tokens or the pooled vector.
        let tokens = self.norm.forward(x).mask_fill(pad3, 0.0); // [batch, L, dim]
        let counts = padding.clone().bool_not().float().sum_dim(1); // [batch, 1]
        let pooled = tokens.clone().sum_dim(1).squeeze_dim::<2>(1) / counts; // [batch, dim]
        TextFeatures { tokens, padding, pooled }
    }
}

impl<B: Backend> TextEncoder<B> for WordEncoder<B> {
    fn dim(&self) -> usize {
        self.dim
    }

    /// Captions longer than `max_words` words are truncated; `L` is the longest (truncated) caption's word count.
    fn encode(&self, texts: &[&str], device: &B::Device) -> Result<TextFeatures<B>> {
        let rows = self.ids(texts)?;
        let len = rows.iter().map(Vec::len).max().unwrap_or(0);
        let mut ids = Vec::with_capacity(rows.len() * len);
        let mut padding = Vec::with_capacity(rows.len() * len);
        for row in &rows {
            ids.extend(row.iter().map(|&id| i64::from(id)));
            ids.extend(std::iter::repeat_n(i64::from(PAD_ID), len - row.len()));
            padding.extend((0..len).map(|i| i >= row.len()));
        }
        let shape = [rows.len(), len];
        let ids = Tensor::<B, 2, Int>::from_data(TensorData::new(ids, shape), device);
        let padding = Tensor::<B, 2, Bool>::from_data(TensorData::new(padding, shape), device);
        Ok(self.forward(ids, padding))
    }
}

#[cfg(test)]
mod tests {
    use burn::backend::{Autodiff, NdArray};
    use burn::record::{BinBytesRecorder, FullPrecisionSettings, Recorder};
    use burn::tensor::Tolerance;

    use super::*;
    use crate::UNK_ID;

    type TestBackend = NdArray<f32>;
    type TestAutodiffBackend = Autodiff<TestBackend>;

    const CAPTIONS: [&str; 3] =
        ["a person walks forward", "a person runs in a circle then stops", "someone waves the left hand"];

    fn vocabulary() -> Vocabulary {
        Vocabulary::build(CAPTIONS, 1)
    }

    fn config(vocabulary: &Vocabulary) -> WordEncoderConfig {
        WordEncoderConfig::new(vocabulary.len()).with_dim(16).with_heads(2).with_max_words(8)
    }

    fn encoder<B: Backend>(device: &B::Device) -> WordEncoder<B> {
        let vocabulary = vocabulary();
        config(&vocabulary).init(vocabulary, device)
    }

    fn floats<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
        t.into_data().iter::<f32>().collect()
    }

    fn bools<B: Backend>(t: Tensor<B, 2, Bool>) -> Vec<bool> {
        t.into_data().iter::<bool>().collect()
    }

    #[test]
    fn shapes_and_padding_mask() {
        let device = Default::default();
        let encoder = encoder::<TestBackend>(&device);
        assert_eq!(TextEncoder::<TestBackend>::dim(&encoder), 16);
        let features = encoder.encode(&["a person walks", "someone waves the left hand", "stops"], &device).unwrap();
        assert_eq!(features.tokens.dims(), [3, 5, 16]);
        assert_eq!(features.pooled.dims(), [3, 16]);
        #[rustfmt::skip]
        let expected = [
            false, false, false, true, true,
            false, false, false, false, false,
            false, true, true, true, true,
        ];
        assert_eq!(bools(features.padding), expected);
        // Features are zero at padding and not at real words.
        let tokens = floats(features.tokens);
        for (position, &pad) in expected.iter().enumerate() {
            let row = &tokens[position * 16..(position + 1) * 16];
            assert_eq!(row.iter().all(|&v| v == 0.0), pad, "position {position}: {row:?}");
        }
    }

    #[test]
    fn long_captions_are_truncated_to_max_words() {
        let device = Default::default();
        let encoder = encoder::<TestBackend>(&device);
        let long = "a person walks forward then runs in a circle then stops and waves";
        assert_eq!(encoder.ids(&[long]).unwrap()[0].len(), 8);
        assert_eq!(
            encoder.ids(&[long]).unwrap()[0],
            encoder.ids(&["a person walks forward then runs in a"]).unwrap()[0]
        );
        let features = encoder.encode(&[long, "a person"], &device).unwrap();
        assert_eq!(features.tokens.dims(), [2, 8, 16]);
        let truncated = encoder.encode(&["a person walks forward then runs in a"], &device).unwrap();
        let row = features.tokens.narrow(0, 0, 1);
        row.into_data().assert_approx_eq::<f32>(&truncated.tokens.into_data(), Tolerance::absolute(1e-5));
    }

    #[test]
    fn unknown_words_encode_as_unk() {
        let device = Default::default();
        let encoder = encoder::<TestBackend>(&device);
        assert_eq!(encoder.ids(&["cartwheels backflips"]).unwrap(), [vec![UNK_ID, UNK_ID]]);
        let features = encoder.encode(&["cartwheels backflips", "somersaults twice"], &device).unwrap();
        assert_eq!(features.tokens.dims(), [2, 2, 16]);
        assert!(floats(features.pooled).iter().all(|v| v.is_finite()));
        // Two captions of two unknown words each are the same input.
        let a = encoder.encode(&["cartwheels backflips"], &device).unwrap();
        let b = encoder.encode(&["somersaults twice"], &device).unwrap();
        a.pooled.into_data().assert_approx_eq::<f32>(&b.pooled.into_data(), Tolerance::absolute(1e-6));
    }

    #[test]
    fn empty_captions_are_errors_that_name_their_index() {
        let device = Default::default();
        let encoder = encoder::<TestBackend>(&device);
        for (texts, index) in
            [(vec!["a person walks", "   "], 1), (vec!["", "walks"], 0), (vec!["walks", "x", "?!"], 2)]
        {
            match encoder.encode(&texts, &device) {
                Err(Error::EmptyCaption { index: i }) => assert_eq!(i, index, "{texts:?}"),
                other => panic!("{texts:?}: expected EmptyCaption, got {other:?}"),
            }
        }
        let err = encoder.encode(&[], &device).expect_err("an empty batch");
        assert!(matches!(err, Error::Core(m2dm_core::Error::Invalid { .. })), "{err:?}");
        assert_eq!(
            Error::EmptyCaption { index: 3 }.to_string(),
            "caption 3 is empty: it has no words (letters or digits)"
        );
    }

    /// The pooled vector is the mean over unpadded tokens, and padding changes nothing: a caption alone equals the
    /// same caption in a batch with a longer one (inference, so dropout is off).
    #[test]
    fn pooled_is_the_masked_mean_and_padding_changes_nothing() {
        let device = Default::default();
        let encoder = encoder::<TestBackend>(&device);
        let short = "a person walks";
        let batch = encoder.encode(&["someone waves the left hand then stops", short], &device).unwrap();
        let alone = encoder.encode(&[short], &device).unwrap();
        assert_eq!(alone.tokens.dims(), [1, 3, 16]);
        let tol = Tolerance::absolute(1e-5);
        let in_batch = batch.tokens.clone().slice([1..2, 0..3]);
        in_batch.into_data().assert_approx_eq::<f32>(&alone.tokens.clone().into_data(), tol);
        let pooled = batch.pooled.clone().narrow(0, 1, 1);
        pooled.into_data().assert_approx_eq::<f32>(&alone.pooled.clone().into_data(), tol);
        // Masked mean by hand.
        let tokens = floats(alone.tokens);
        let mean: Vec<f32> = (0..16).map(|c| (0..3).map(|p| tokens[p * 16 + c]).sum::<f32>() / 3.0).collect();
        let pooled = floats(alone.pooled);
        for (a, b) in mean.iter().zip(&pooled) {
            assert!((a - b).abs() < 1e-6, "{mean:?} vs {pooled:?}");
        }
        // A batch's first row (no padding) is its full mean too, and differs from the short caption's.
        let long = floats(batch.pooled);
        assert!(long[..16].iter().zip(&long[16..]).any(|(a, b)| (a - b).abs() > 1e-3));
    }

    /// The encoding depends on the words and their order (positions are learned).
    #[test]
    fn encoding_depends_on_words_and_order() {
        let device = Default::default();
        let encoder = encoder::<TestBackend>(&device);
        let f = |text: &str| floats(encoder.encode(&[text], &device).unwrap().tokens);
        let base = f("a person walks");
        let max_diff = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(max_diff(&base, &f("a person runs")) > 1e-3);
        assert!(max_diff(&base, &f("walks person a")) > 1e-3);
    }

    #[test]
    fn gradients_reach_the_embedding_and_positions() {
        let device = Default::default();
        let encoder = encoder::<TestAutodiffBackend>(&device);
        let features = encoder.encode(&["a person walks forward", "someone waves"], &device).unwrap();
        let loss = (features.pooled.powi_scalar(2).sum() + features.tokens.sin().sum()).mul_scalar(1.0);
        let grads = loss.backward();
        let embedding = floats(encoder.embedding.weight.grad(&grads).expect("embedding gradient"));
        let vocab = encoder.vocabulary();
        let row = |word: &str| &embedding[vocab.id(word) as usize * 16..][..16];
        assert!(row("walks").iter().any(|g| g.abs() > 0.0), "a used word gets a gradient");
        assert!(row("circle").iter().all(|&g| g == 0.0), "an unused word gets none");
        assert!(row(crate::PAD).iter().all(|&g| g == 0.0), "padding gets none");
        let position = floats(encoder.position.grad(&grads).expect("position gradient"));
        assert!(position[..4 * 16].iter().any(|g| g.abs() > 0.0));
        assert!(position[4 * 16..].iter().all(|&g| g == 0.0), "positions past the longest caption get none");
    }

    /// Rebuilt from its config and vocabulary, with the record loaded, the encoder gives the same features.
    #[test]
    fn record_round_trip_with_the_vocabulary_saved_beside_it() {
        let device = Default::default();
        let original = encoder::<TestBackend>(&device);
        let texts = ["a person walks forward", "someone waves"];
        let expected = original.encode(&texts, &device).unwrap();
        let recorder = BinBytesRecorder::<FullPrecisionSettings>::default();
        let bytes = recorder.record(original.clone().into_record(), ()).unwrap();
        let json = serde_json::to_string(original.vocabulary()).unwrap();
        let vocabulary: Vocabulary = serde_json::from_str(&json).unwrap();
        let record = Recorder::<TestBackend>::load(&recorder, bytes, &device).unwrap();
        let restored = config(&vocabulary).init::<TestBackend>(vocabulary, &device).load_record(record);
        let got = restored.encode(&texts, &device).unwrap();
        got.tokens.into_data().assert_approx_eq::<f32>(&expected.tokens.into_data(), Tolerance::absolute(0.0));
        got.pooled.into_data().assert_approx_eq::<f32>(&expected.pooled.into_data(), Tolerance::absolute(0.0));
    }

    #[test]
    fn bad_configs_are_errors_that_name_the_field() {
        let device = Default::default();
        let vocabulary = vocabulary();
        let good = config(&vocabulary);
        assert!(good.validate().is_ok());
        for (config, field) in [
            (WordEncoderConfig { vocab_size: 1, ..good.clone() }, "vocab_size"),
            (good.clone().with_heads(3), "heads"),
            (good.clone().with_dim(0), "dim"),
            (good.clone().with_max_words(0), "max_words"),
            (good.clone().with_dropout(1.0), "dropout"),
        ] {
            let err = config.validate().expect_err("invalid");
            assert!(err.to_string().contains(&format!("`{field}`")), "{err}");
        }
        let err = WordEncoderConfig { vocab_size: 99, ..good }
            .try_init::<TestBackend>(vocabulary, &device)
            .expect_err("size mismatch");
        assert!(err.to_string().contains("vocab_size is 99"), "{err}");
    }
}
