//! The word vocabulary of the built-in text encoder, built from the training captions.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The padding word, id [`PAD_ID`].
pub const PAD: &str = "<pad>";
/// The unknown word, id [`UNK_ID`]: every word not in the vocabulary maps to it.
pub const UNK: &str = "<unk>";
/// Id of [`PAD`].
pub const PAD_ID: u32 = 0;
/// Id of [`UNK`].
pub const UNK_ID: u32 = 1;

/// Splits a caption into words: lower-cased runs of letters and digits (Unicode `is_alphanumeric`); everything
/// else separates words. An apostrophe (`'` or `’`, stored as `'`) between two letters or digits stays inside the
/// word, so "person's" and "don't" are one word each, while quotes around a word are dropped.
///
/// ```
/// use m2dm_text::split_words;
/// assert_eq!(split_words("A person's arms, raised 'high'!"), ["a", "person's", "arms", "raised", "high"]);
/// ```
pub fn split_words(text: &str) -> Vec<String> {
    let chars: Vec<char> = text.chars().map(|c| if c == '\u{2019}' { '\'' } else { c }).collect();
    let mut words = Vec::new();
    let mut current = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if c.is_alphanumeric() {
            current.extend(c.to_lowercase());
        } else if c == '\'' && !current.is_empty() && chars.get(i + 1).is_some_and(|n| n.is_alphanumeric()) {
            current.push('\'');
        } else if !current.is_empty() {
            words.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        words.push(current);
    }
    words
}

/// A word vocabulary built from training captions.
///
/// Words come from [`split_words`]. Ids: `0` is [`PAD`], `1` is [`UNK`], then the words whose count over the
/// captions is at least `min_count`, by descending count and, among equal counts, alphabetically (so the same
/// captions in any order give the same vocabulary). Words outside it map to [`UNK_ID`].
///
/// It is serialised (serde, JSON in [`save`](Self::save)) as `{"min_count": n, "words": ["<pad>", "<unk>", ...]}`,
/// the words in id order; loading checks that the two special words come first and that no word repeats.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "VocabularyFile", into = "VocabularyFile")]
pub struct Vocabulary {
    min_count: usize,
    /// Words in id order, the two special words first.
    words: Vec<String>,
    index: HashMap<String, u32>,
}

/// The serialised form of a [`Vocabulary`].
#[derive(Serialize, Deserialize)]
struct VocabularyFile {
    min_count: usize,
    words: Vec<String>,
}

impl From<Vocabulary> for VocabularyFile {
    fn from(v: Vocabulary) -> Self {
        VocabularyFile { min_count: v.min_count, words: v.words }
    }
}

impl TryFrom<VocabularyFile> for Vocabulary {
    type Error = String;

    fn try_from(file: VocabularyFile) -> std::result::Result<Self, String> {
        if file.words.first().map(String::as_str) != Some(PAD) || file.words.get(1).map(String::as_str) != Some(UNK) {
            return Err(format!("a vocabulary must start with \"{PAD}\" and \"{UNK}\" (ids 0 and 1)"));
        }
        if file.words.len() > u32::MAX as usize {
            return Err(format!("too many words ({})", file.words.len()));
        }
        let mut index = HashMap::with_capacity(file.words.len());
        for (id, word) in file.words.iter().enumerate() {
            if word.is_empty() {
                return Err(format!("word {id} is empty"));
            }
            if index.insert(word.clone(), id as u32).is_some() {
                return Err(format!("word \"{word}\" appears twice (again at id {id})"));
            }
        }
        Ok(Vocabulary { min_count: file.min_count, words: file.words, index })
    }
}

impl Vocabulary {
    /// Builds the vocabulary of `captions`: every word that occurs at least `min_count` times (a `min_count` of 0
    /// counts as 1).
    pub fn build<'a>(captions: impl IntoIterator<Item = &'a str>, min_count: usize) -> Self {
        let min_count = min_count.max(1);
        let mut counts: HashMap<String, usize> = HashMap::new();
        for caption in captions {
            for word in split_words(caption) {
                *counts.entry(word).or_default() += 1;
            }
        }
        let mut kept: Vec<(String, usize)> = counts.into_iter().filter(|&(_, n)| n >= min_count).collect();
        kept.sort_by(|(a, na), (b, nb)| nb.cmp(na).then_with(|| a.cmp(b)));
        let words: Vec<String> =
            [PAD.to_owned(), UNK.to_owned()].into_iter().chain(kept.into_iter().map(|(w, _)| w)).collect();
        let index = words.iter().enumerate().map(|(id, w)| (w.clone(), id as u32)).collect();
        Vocabulary { min_count, words, index }
    }

    /// Number of ids, the two special words included (at least 2).
    pub fn len(&self) -> usize {
        self.words.len()
    }

    /// Always `false`: a vocabulary holds at least [`PAD`] and [`UNK`].
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// The `min_count` the vocabulary was built with.
    pub fn min_count(&self) -> usize {
        self.min_count
    }

    /// The words of `text` ([`split_words`]).
    pub fn words(&self, text: &str) -> Vec<String> {
        split_words(text)
    }

    /// The id of one word ([`UNK_ID`] if it is not in the vocabulary). The word is looked up as given: pass a word
    /// from [`words`](Self::words).
    pub fn id(&self, word: &str) -> u32 {
        self.index.get(word).copied().unwrap_or(UNK_ID)
    }

    /// The ids of the words of `text`, unknown words as [`UNK_ID`]; empty if `text` has no words.
    pub fn ids(&self, text: &str) -> Vec<u32> {
        split_words(text).iter().map(|w| self.id(w)).collect()
    }

    /// The word of an id, `None` past the end.
    pub fn word(&self, id: u32) -> Option<&str> {
        self.words.get(id as usize).map(String::as_str)
    }

    /// Writes the vocabulary as JSON to `path`, atomically.
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Write`] naming the file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_string_pretty(self).map_err(|e| Error::invalid("vocabulary", e.to_string()))?;
        Ok(m2dm_core::npy::write_atomic(path, json.as_bytes())?)
    }

    /// Reads a vocabulary written by [`save`](Self::save).
    ///
    /// # Errors
    ///
    /// [`m2dm_core::Error::Read`] if the file cannot be read, [`m2dm_core::Error::Parse`] (with the line) if it is not
    /// a valid
    /// vocabulary.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
        Ok(serde_json::from_str(&text).map_err(|e| m2dm_core::Error::Parse {
            path: path.to_path_buf(),
            line: e.line(),
            problem: e.to_string(),
        })?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAPTIONS: [&str; 4] = [
        "A person walks forward.",
        "a person runs forward, then walks",
        "Someone waves with the left hand",
        "the person jumps",
    ];

    #[test]
    fn words_are_lower_case_alphanumeric_runs_with_inner_apostrophes() {
        assert_eq!(
            split_words("  A man WALKS\tforward;  then-turns  "),
            ["a", "man", "walks", "forward", "then", "turns"]
        );
        assert_eq!(
            split_words("the person's arm, don’t 'stop' rock'n'roll'"),
            ["the", "person's", "arm", "don't", "stop", "rock'n'roll"]
        );
        assert_eq!(split_words("turns 90 degrees x2"), ["turns", "90", "degrees", "x2"]);
        assert_eq!(split_words("Ünïcode ÉTÉ"), ["ünïcode", "été"]);
        assert!(split_words(" .,;!? ' ").is_empty());
        assert!(split_words("").is_empty());
    }

    /// Ids by descending count, then alphabetically; the same for any caption order.
    #[test]
    fn ids_are_ordered_by_count_then_alphabetically_and_deterministic() {
        let vocab = Vocabulary::build(CAPTIONS, 1);
        // person 3, a 2, forward 2, the 2, walks 2, then the singletons alphabetically.
        let expected = [
            PAD, UNK, "person", "a", "forward", "the", "walks", "hand", "jumps", "left", "runs", "someone", "then",
            "waves", "with",
        ];
        let words: Vec<&str> = (0..vocab.len() as u32).map(|id| vocab.word(id).expect("an id in range")).collect();
        assert_eq!(words, expected);
        assert_eq!(vocab.word(vocab.len() as u32), None);
        let mut reversed = CAPTIONS;
        reversed.reverse();
        assert_eq!(Vocabulary::build(reversed, 1), vocab);
        assert_eq!(Vocabulary::build(CAPTIONS, 0), vocab, "min_count 0 counts as 1");
        assert!(!vocab.is_empty());
    }

    #[test]
    fn min_count_drops_rare_words() {
        let vocab = Vocabulary::build(CAPTIONS, 2);
        assert_eq!(vocab.len(), 7);
        assert_eq!(vocab.min_count(), 2);
        assert_eq!(vocab.ids("the person walks forward"), [5, 2, 6, 4]);
        assert_eq!(vocab.ids("someone jumps"), [UNK_ID, UNK_ID]);
        let empty = Vocabulary::build([], 1);
        assert_eq!(empty.len(), 2);
        assert_eq!(empty.ids("anything at all"), [UNK_ID; 3]);
    }

    #[test]
    fn unknown_words_map_to_unk() {
        let vocab = Vocabulary::build(CAPTIONS, 1);
        assert_eq!(vocab.ids("A PERSON cartwheels!"), [3, 2, UNK_ID]);
        assert_eq!(vocab.id("cartwheels"), UNK_ID);
        assert_eq!(vocab.id(PAD), PAD_ID);
        assert_eq!(vocab.id(UNK), UNK_ID);
        assert!(vocab.ids("?!").is_empty());
        assert_eq!(vocab.words("Walks, then RUNS"), ["walks", "then", "runs"]);
    }

    #[test]
    fn json_round_trip_and_file_round_trip() {
        let vocab = Vocabulary::build(CAPTIONS, 1);
        let json = serde_json::to_string(&vocab).expect("serialisable");
        assert!(json.starts_with(r#"{"min_count":1,"words":["<pad>","<unk>","person","a""#), "{json}");
        let back: Vocabulary = serde_json::from_str(&json).expect("valid JSON");
        assert_eq!(back, vocab);
        assert_eq!(back.ids("the person waves"), vocab.ids("the person waves"));

        let dir = std::env::temp_dir().join(format!("m2dm-vocab-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("vocabulary.json");
        vocab.save(&path).expect("written");
        assert_eq!(Vocabulary::load(&path).expect("read back"), vocab);
        std::fs::write(&path, "{\"min_count\": 1,\n \"words\": [\"<unk>\", \"<pad>\"]}").expect("written");
        match Vocabulary::load(&path) {
            Err(Error::Core(m2dm_core::Error::Parse { path: p, problem, .. })) => {
                assert_eq!(p, path);
                assert!(problem.contains("must start with"), "{problem}");
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
        assert!(matches!(Vocabulary::load(&dir.join("missing.json")), Err(Error::Core(m2dm_core::Error::Read { .. }))));
        std::fs::remove_dir_all(&dir).expect("cleaned up");
    }

    #[test]
    fn bad_vocabulary_files_are_rejected() {
        for (json, problem) in [
            (r#"{"min_count":1,"words":["<pad>"]}"#, "must start with"),
            (r#"{"min_count":1,"words":["<pad>","<unk>","walk","walk"]}"#, "appears twice"),
            (r#"{"min_count":1,"words":["<pad>","<unk>",""]}"#, "is empty"),
        ] {
            let err = serde_json::from_str::<Vocabulary>(json).expect_err("invalid");
            assert!(err.to_string().contains(problem), "{json}: {err}");
        }
    }
}
