//! Tokenisers of the pretrained text encoders: a thin wrapper over HuggingFace's `tokenizers` crate.
//!
//! - [`TextTokenizer::from_file`] loads any HF `tokenizer.json` (CLIP's byte-level BPE, BERT's WordPiece, ...),
//!   with the special tokens its post-processor adds and truncation to a context length that keeps them: CLIP's
//!   `<|startoftext|> … <|endoftext|>` within 77 ids, BERT's `[CLS] … [SEP]` within `max_seq_length`. Padding
//!   configured in the file is turned off; [`TokenBatch`] pads.
//! - [`TextTokenizer::clip_from_bpe`] builds CLIP's tokeniser from OpenAI's `bpe_simple_vocab_16e6.txt.gz` (the
//!   file that ships with OpenAI's `clip` and with `open_clip`), the way HF's `CLIPTokenizer` does: NFC, runs of
//!   whitespace to one space, lower-casing, CLIP's split regex
//!   (`<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+`), byte-level
//!   BPE with the end-of-word suffix `</w>`, 49406 `<|startoftext|>` and 49407 `<|endoftext|>`. It gives the ids
//!   of HF's tokenizer and of `open_clip.tokenize` (ftfy and HTML unescaping aside, which leave ordinary captions
//!   unchanged); the tests check that on a few hundred captions.

use std::io::Read as _;
use std::path::{Path, PathBuf};

use burn::tensor::{Bool, Int, Tensor, TensorData, backend::Backend};
use tokenizers::decoders::byte_level::ByteLevel as ByteLevelDecoder;
use tokenizers::models::bpe::{BPE, Merges, Vocab};
use tokenizers::normalizers::{Lowercase, NFC, Replace, Sequence as NormalizerSequence};
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::pre_tokenizers::sequence::Sequence as PreTokenizerSequence;
use tokenizers::pre_tokenizers::split::{Split, SplitPattern};
use tokenizers::processors::roberta::RobertaProcessing;
use tokenizers::{AddedToken, SplitDelimiterBehavior, Tokenizer, TruncationDirection, TruncationParams};

use crate::{Error, Result};

/// CLIP's context length: 77 ids, the start and end tokens included.
pub const CLIP_CONTEXT: usize = 77;
/// CLIP's `<|startoftext|>` id in OpenAI's vocabulary.
pub const CLIP_START_ID: u32 = 49406;
/// CLIP's `<|endoftext|>` id in OpenAI's vocabulary (the largest id: CLIP pools at the argmax of the ids).
pub const CLIP_END_ID: u32 = 49407;
/// The id CLIP pads with (OpenAI's `clip.tokenize` pads with zeros; padding never reaches a real token through
/// the causal mask).
pub const CLIP_PAD_ID: u32 = 0;

/// CLIP's pre-tokeniser split regex (HF's `CLIPTokenizer`; OpenAI's, without the case-insensitivity that the
/// lower-casing makes moot).
const CLIP_SPLIT: &str = r"<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+";
/// Merges OpenAI's CLIP uses from `bpe_simple_vocab_16e6.txt.gz`: `49152 - 256 - 2`, after the version line.
const CLIP_MERGES: usize = 49152 - 256 - 2;

/// A tokeniser with its context length and padding id.
#[derive(Clone)]
pub struct TextTokenizer {
    inner: Tokenizer,
    max_len: usize,
    pad_id: u32,
    path: PathBuf,
}

impl std::fmt::Debug for TextTokenizer {
    /// The file and the settings, not the whole vocabulary.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TextTokenizer")
            .field("path", &self.path)
            .field("vocab_size", &self.vocab_size())
            .field("max_len", &self.max_len)
            .field("pad_id", &self.pad_id)
            .finish_non_exhaustive()
    }
}

/// Token ids of a batch of captions, each with its special tokens, truncated to the context length.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TokenBatch {
    /// The ids of each caption, unpadded.
    pub ids: Vec<Vec<u32>>,
    /// The id [`tensors`](Self::tensors) pads with.
    pub pad_id: u32,
}

impl TokenBatch {
    /// The longest caption's id count: the `L` of [`tensors`](Self::tensors).
    pub fn len(&self) -> usize {
        self.ids.iter().map(Vec::len).max().unwrap_or(0)
    }

    /// Whether the batch has no ids at all.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The ids padded to the longest caption with [`pad_id`](Self::pad_id), and the padding mask.
    ///
    /// # Shapes
    ///
    /// - output: ids `[batch, L]`, padding `[batch, L]` (`true` at padding, burn's `mask_pad` convention)
    pub fn tensors<B: Backend>(&self, device: &B::Device) -> (Tensor<B, 2, Int>, Tensor<B, 2, Bool>) {
        let len = self.len();
        let mut ids = Vec::with_capacity(self.ids.len() * len);
        let mut padding = Vec::with_capacity(self.ids.len() * len);
        for row in &self.ids {
            ids.extend(row.iter().map(|&id| i64::from(id)));
            ids.extend(std::iter::repeat_n(i64::from(self.pad_id), len - row.len()));
            padding.extend((0..len).map(|i| i >= row.len()));
        }
        let shape = [self.ids.len(), len];
        (
            Tensor::from_data(TensorData::new(ids, shape), device),
            Tensor::from_data(TensorData::new(padding, shape), device),
        )
    }
}

impl TextTokenizer {
    /// Loads a HF `tokenizer.json`, truncating to `max_len` ids (special tokens included and kept) and padding
    /// with `pad_id`.
    ///
    /// For CLIP use `from_file(path, CLIP_CONTEXT, CLIP_PAD_ID)`; for all-MiniLM-L6-v2 `from_file(path, 256, 0)`
    /// (sentence-transformers' `max_seq_length`, which overrides the 128 written in its `tokenizer.json`).
    ///
    /// # Errors
    ///
    /// [`Error::Tokenizer`] naming the file when it cannot be read or parsed, when `max_len` cannot hold the special
    /// tokens, or when `pad_id` is not in the vocabulary.
    pub fn from_file(path: impl AsRef<Path>, max_len: usize, pad_id: u32) -> Result<TextTokenizer> {
        let path = path.as_ref();
        let inner = Tokenizer::from_file(path).map_err(|source| Error::Tokenizer {
            path: path.to_path_buf(),
            problem: "not a readable tokenizer.json".into(),
            source: Some(source),
        })?;
        TextTokenizer::new(inner, max_len, pad_id, path)
    }

    /// Builds CLIP's tokeniser from OpenAI's `bpe_simple_vocab_16e6.txt.gz` (see the module documentation), with
    /// the context of 77 ids and padding with 0.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Read`] if the file cannot be read, [`Error::Tokenizer`] if it is not a gzip file of at least
    /// 48 894 merges.
    pub fn clip_from_bpe(path: impl AsRef<Path>) -> Result<TextTokenizer> {
        let path = path.as_ref();
        let bad = |problem: String| Error::Tokenizer { path: path.to_path_buf(), problem, source: None };
        let file =
            std::fs::File::open(path).map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(file)
            .read_to_string(&mut text)
            .map_err(|e| bad(format!("not a gzip-compressed UTF-8 BPE merges file: {e}")))?;
        let mut merges: Merges = Vec::with_capacity(CLIP_MERGES);
        for (index, line) in text.split('\n').skip(1).take(CLIP_MERGES).enumerate() {
            let mut parts = line.split(' ');
            match (parts.next(), parts.next(), parts.next()) {
                (Some(a), Some(b), None) if !a.is_empty() && !b.is_empty() => merges.push((a.into(), b.into())),
                _ => return Err(bad(format!("line {}: expected a merge `A B`, found {line:?}", index + 2))),
            }
        }
        if merges.len() != CLIP_MERGES {
            return Err(bad(format!("has {} merges, CLIP needs {CLIP_MERGES}", merges.len())));
        }
        // OpenAI's vocabulary: the 256 byte symbols, the same with `</w>`, one token per merge, the two specials.
        let bytes = byte_symbols();
        let tokens = bytes
            .iter()
            .map(|c| c.to_string())
            .chain(bytes.iter().map(|c| format!("{c}</w>")))
            .chain(merges.iter().map(|(a, b)| format!("{a}{b}")))
            .chain(["<|startoftext|>".to_owned(), "<|endoftext|>".to_owned()]);
        let vocab: Vocab = tokens.enumerate().map(|(i, token)| (token, i as u32)).collect();
        if vocab.len() != CLIP_END_ID as usize + 1 {
            return Err(bad(format!("gives {} distinct tokens, CLIP has {}", vocab.len(), CLIP_END_ID + 1)));
        }
        let library = |what: &str, source| Error::Tokenizer {
            path: path.to_path_buf(),
            problem: format!("cannot build CLIP's {what}"),
            source: Some(source),
        };
        let model = BPE::builder()
            .vocab_and_merges(vocab, merges)
            .continuing_subword_prefix(String::new())
            .end_of_word_suffix("</w>".into())
            .unk_token("<|endoftext|>".into())
            .fuse_unk(false)
            .build()
            .map_err(|e| library("BPE model", e))?;
        let whitespace = Replace::new(tokenizers::normalizers::replace::ReplacePattern::Regex(r"\s+".into()), " ")
            .map_err(|e| library("normaliser", e))?;
        let split = Split::new(SplitPattern::Regex(CLIP_SPLIT.into()), SplitDelimiterBehavior::Removed, true)
            .map_err(|e| library("pre-tokeniser", e))?;
        let mut inner = Tokenizer::new(model);
        inner
            .with_normalizer(Some(NormalizerSequence::new(vec![NFC.into(), whitespace.into(), Lowercase.into()])))
            .with_pre_tokenizer(Some(PreTokenizerSequence::new(vec![
                split.into(),
                ByteLevel::new(false, true, true).into(),
            ])))
            .with_post_processor(Some(
                RobertaProcessing::new(
                    ("<|endoftext|>".into(), CLIP_END_ID),
                    ("<|startoftext|>".into(), CLIP_START_ID),
                )
                .trim_offsets(false)
                .add_prefix_space(false),
            ))
            .with_decoder(Some(ByteLevelDecoder::default()));
        inner.add_special_tokens(&[
            AddedToken::from("<|startoftext|>", true).normalized(false),
            AddedToken::from("<|endoftext|>", true).normalized(false),
        ]);
        TextTokenizer::new(inner, CLIP_CONTEXT, CLIP_PAD_ID, path)
    }

    fn new(mut inner: Tokenizer, max_len: usize, pad_id: u32, path: &Path) -> Result<TextTokenizer> {
        let bad = |problem: String, source| Error::Tokenizer { path: path.to_path_buf(), problem, source };
        let specials = inner.get_post_processor().map_or(0, |p| tokenizers::PostProcessor::added_tokens(p, false));
        if max_len <= specials {
            return Err(bad(format!("a context of {max_len} ids cannot hold the {specials} special tokens"), None));
        }
        if pad_id as usize >= inner.get_vocab_size(true) {
            return Err(bad(
                format!("padding id {pad_id} is not in the vocabulary ({})", inner.get_vocab_size(true)),
                None,
            ));
        }
        let truncation =
            TruncationParams { max_length: max_len, direction: TruncationDirection::Right, ..Default::default() };
        inner.with_truncation(Some(truncation)).map_err(|e| bad("cannot set truncation".into(), Some(e)))?;
        inner.with_padding(None);
        Ok(TextTokenizer { inner, max_len, pad_id, path: path.to_path_buf() })
    }

    /// The longest id sequence it yields, special tokens included.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// The id [`TokenBatch::tensors`] pads with.
    pub fn pad_id(&self) -> u32 {
        self.pad_id
    }

    /// The number of ids, added (special) tokens included: every id it yields is below it.
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// The id of `token` (for example `"<|endoftext|>"` or `"[CLS]"`), if it is in the vocabulary.
    pub fn token_to_id(&self, token: &str) -> Option<u32> {
        self.inner.token_to_id(token)
    }

    /// The wrapped `tokenizers` tokeniser.
    pub fn inner(&self) -> &Tokenizer {
        &self.inner
    }

    /// The ids of each caption, special tokens included, truncated to [`max_len`](Self::max_len) (the special
    /// tokens are kept: a long CLIP caption keeps its `<|endoftext|>`).
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Invalid`] for an empty batch, [`Error::EmptyCaption`] for the first caption that is empty
    /// after
    /// trimming, [`Error::Tokenizer`] if the library fails.
    pub fn encode(&self, texts: &[&str]) -> Result<TokenBatch> {
        if texts.is_empty() {
            return Err(Error::invalid("captions", "no caption to encode (the batch is empty)"));
        }
        if let Some(index) = texts.iter().position(|t| t.trim().is_empty()) {
            return Err(Error::EmptyCaption { index });
        }
        let encodings = self.inner.encode_batch(texts.to_vec(), true).map_err(|source| Error::Tokenizer {
            path: self.path.clone(),
            problem: "cannot tokenise the captions".into(),
            source: Some(source),
        })?;
        let ids = encodings.iter().map(|e| e.get_ids().to_vec()).collect();
        Ok(TokenBatch { ids, pad_id: self.pad_id })
    }
}

/// GPT-2's / CLIP's `bytes_to_unicode`: the printable stand-in of each byte, in the order the vocabulary lists
/// them (the printable bytes `!`..=`~`, `¡`..=`¬`, `®`..=`ÿ` as themselves, then the rest mapped from U+0100 on).
fn byte_symbols() -> Vec<char> {
    let mut bytes: Vec<u32> = (u32::from(b'!')..=u32::from(b'~')).chain(0xA1..=0xAC).chain(0xAE..=0xFF).collect();
    let mut symbols: Vec<u32> = bytes.clone();
    let mut next = 0;
    for b in 0..256 {
        if !bytes.contains(&b) {
            bytes.push(b);
            symbols.push(256 + next);
            next += 1;
        }
    }
    symbols.into_iter().filter_map(char::from_u32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_symbols_are_256_distinct_printables_in_openai_order() {
        let symbols = byte_symbols();
        assert_eq!(symbols.len(), 256);
        let distinct: std::collections::HashSet<char> = symbols.iter().copied().collect();
        assert_eq!(distinct.len(), 256);
        assert_eq!(symbols[0], '!');
        assert_eq!(symbols[93], '~');
        // The space byte is the first unprintable one after 0..=32: it maps to U+0100 + 32 = 'Ġ'.
        assert_eq!(symbols[188 + 32], 'Ġ');
        assert!(symbols.iter().all(|c| !c.is_whitespace() && !c.is_control()));
    }

    #[test]
    fn token_batch_pads_and_masks() {
        type B = burn::backend::NdArray<f32>;
        let batch = TokenBatch { ids: vec![vec![5, 6, 7], vec![8]], pad_id: 0 };
        assert_eq!(batch.len(), 3);
        let (ids, padding) = batch.tensors::<B>(&Default::default());
        assert_eq!(ids.into_data().iter::<i64>().collect::<Vec<_>>(), [5, 6, 7, 8, 0, 0]);
        assert_eq!(padding.into_data().iter::<bool>().collect::<Vec<_>>(), [false, false, false, false, true, true]);
    }
}
