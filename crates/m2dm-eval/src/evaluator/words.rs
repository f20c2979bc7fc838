//! Captions as the evaluator's text encoder reads them: one word-vector row and one part-of-speech
//! one-hot per token, as Guo et al.'s `WordVectorizer` (`utils/word_vectorizer.py`) makes them.
//!
//! A token `word/POS` maps to the row of `word` in the vocabulary and to the one-hot of its tag among the
//! 15 classes of [`POS_CLASSES`]. Words of the five "VIP" lists (locations, body parts, objects, actions,
//! descriptions) get their list's class instead of their tag. A word outside the vocabulary gets the
//! `unk` row and the class `OTHER`. Captions are framed by `sos/OTHER` and `eos/OTHER` and padded with
//! `unk/OTHER` ([`Caption::evaluator_tokens`]).

use std::collections::HashMap;
use std::path::Path;

use m2dm_core::dataset::Caption;
use serde::{Deserialize, Serialize};

use crate::evaluator::EvaluatorError;

/// The part-of-speech classes of the one-hot, in Guo et al.'s order (`POS_enumerator`).
pub const POS_CLASSES: [&str; 15] = [
    "VERB", "NOUN", "DET", "ADP", "NUM", "AUX", "PRON", "ADJ", "ADV", "Loc_VIP", "Body_VIP", "Obj_VIP", "Act_VIP",
    "Desc_VIP", "OTHER",
];
/// Index of `OTHER` in [`POS_CLASSES`].
pub const POS_OTHER: usize = 14;

/// The VIP word lists and their classes, in Guo et al.'s lookup order.
const VIP: [(usize, &[&str]); 5] = [
    (
        9,
        &[
            "left",
            "right",
            "clockwise",
            "counterclockwise",
            "anticlockwise",
            "forward",
            "back",
            "backward",
            "up",
            "down",
            "straight",
            "curve",
        ],
    ),
    (10, &["arm", "chin", "foot", "feet", "face", "hand", "mouth", "leg", "waist", "eye", "knee", "shoulder", "thigh"]),
    (11, &["stair", "dumbbell", "chair", "window", "floor", "car", "ball", "handrail", "baseball", "basketball"]),
    (
        12,
        &[
            "walk", "run", "swing", "pick", "bring", "kick", "put", "squat", "throw", "hop", "dance", "jump", "turn",
            "stumble", "dance", "stop", "sit", "lift", "lower", "raise", "wash", "stand", "kneel", "stroll", "rub",
            "bend", "balance", "flap", "jog", "shuffle", "lean", "rotate", "spin", "spread", "climb",
        ],
    ),
    (
        13,
        &[
            "slowly",
            "carefully",
            "fast",
            "careful",
            "slow",
            "quickly",
            "happy",
            "angry",
            "sad",
            "happily",
            "angrily",
            "sadly",
        ],
    ),
];

/// The vocabulary word of out-of-vocabulary tokens (and of the padding).
pub const UNK_WORD: &str = "unk";

/// The class of a tag in [`POS_CLASSES`] (`OTHER` for unknown tags).
pub fn pos_class(pos: &str) -> usize {
    POS_CLASSES.iter().position(|&c| c == pos).unwrap_or(POS_OTHER)
}

/// The words of the word-vector table, one per row; `unk` must be one of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<String>", into = "Vec<String>")]
pub struct WordVocabulary {
    words: Vec<String>,
    index: HashMap<String, usize>,
    unk: usize,
}

impl TryFrom<Vec<String>> for WordVocabulary {
    type Error = EvaluatorError;

    fn try_from(words: Vec<String>) -> Result<Self, EvaluatorError> {
        WordVocabulary::new(words)
    }
}

impl From<WordVocabulary> for Vec<String> {
    fn from(v: WordVocabulary) -> Vec<String> {
        v.words
    }
}

impl WordVocabulary {
    /// A vocabulary with row `i` for `words[i]`; the first occurrence of a repeated word wins.
    ///
    /// # Errors
    /// [`EvaluatorError::Vocabulary`] without an `unk` word.
    pub fn new(words: Vec<String>) -> Result<Self, EvaluatorError> {
        let mut index = HashMap::with_capacity(words.len());
        for (i, w) in words.iter().enumerate() {
            index.entry(w.clone()).or_insert(i);
        }
        let unk = *index.get(UNK_WORD).ok_or_else(|| EvaluatorError::Vocabulary {
            reason: format!("the vocabulary has no `{UNK_WORD}` word ({} words)", words.len()),
        })?;
        Ok(WordVocabulary { words, index, unk })
    }

    /// The words of the training captions' tokens that occur at least `min_count` times, in order of first
    /// appearance, after `sos`, `eos` and `unk`.
    pub fn from_captions<'a>(captions: impl IntoIterator<Item = &'a Caption>, min_count: usize) -> Self {
        let mut counts: HashMap<&str, usize> = HashMap::new();
        let mut order = Vec::new();
        for c in captions {
            for t in &c.tokens {
                let n = counts.entry(t.word.as_str()).or_insert(0);
                if *n == 0 {
                    order.push(t.word.as_str());
                }
                *n += 1;
            }
        }
        let mut words: Vec<String> = ["sos", "eos", UNK_WORD].map(String::from).to_vec();
        words.extend(order.into_iter().filter(|w| counts[w] >= min_count.max(1)).map(str::to_owned));
        // `unk` is present, so this cannot fail.
        WordVocabulary::new(words).unwrap_or_else(|_| unreachable!("unk is in the vocabulary"))
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.words.len()
    }

    /// Whether there are no words (never: `unk` is one).
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// The words, by row.
    pub fn words(&self) -> &[String] {
        &self.words
    }

    /// Row of a word, if it is in the vocabulary.
    pub fn get(&self, word: &str) -> Option<usize> {
        self.index.get(word).copied()
    }

    /// The row of a `word/POS` token and its part-of-speech class, by Guo et al.'s rules (module docs).
    pub fn token(&self, token: &str) -> (usize, usize) {
        let (word, pos) = token.rsplit_once('/').unwrap_or((token, "OTHER"));
        match self.get(word) {
            Some(row) => {
                let class = VIP.iter().find(|(_, list)| list.contains(&word)).map_or_else(|| pos_class(pos), |v| v.0);
                (row, class)
            }
            None => (self.unk, POS_OTHER),
        }
    }

    /// Save as a JSON list of words.
    ///
    /// # Errors
    /// [`EvaluatorError::Core`] if the file cannot be written.
    pub fn save(&self, path: &Path) -> Result<(), EvaluatorError> {
        let json =
            serde_json::to_string(&self.words).map_err(|e| EvaluatorError::Vocabulary { reason: e.to_string() })?;
        m2dm_core::npy::write_atomic(path, json.as_bytes())?;
        Ok(())
    }

    /// Load a vocabulary written by [`WordVocabulary::save`].
    ///
    /// # Errors
    /// [`EvaluatorError::Core`] naming the file when it cannot be read or parsed.
    pub fn load(path: &Path) -> Result<Self, EvaluatorError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
        serde_json::from_str(&text).map_err(|e| {
            EvaluatorError::Core(m2dm_core::Error::Parse {
                path: path.to_path_buf(),
                line: e.line(),
                problem: e.to_string(),
            })
        })
    }
}

/// A batch of captions as the text encoder takes them.
#[derive(Clone, Debug, PartialEq)]
pub struct TextBatch {
    /// Word rows, `[batch, max_text_len + 2]` row-major.
    pub words: Vec<usize>,
    /// Part-of-speech classes, same shape.
    pub pos: Vec<usize>,
    /// Tokens per caption, `sos` and `eos` included.
    pub lengths: Vec<usize>,
    /// Positions per caption (`max_text_len + 2`).
    pub positions: usize,
}

impl TextBatch {
    /// The captions' tokens, cropped to `max_text_len` words (Guo et al.: 20).
    pub fn new(vocabulary: &WordVocabulary, captions: &[&Caption], max_text_len: usize) -> Self {
        let positions = max_text_len + 2;
        let mut batch = TextBatch {
            words: Vec::with_capacity(captions.len() * positions),
            pos: Vec::with_capacity(captions.len() * positions),
            lengths: Vec::with_capacity(captions.len()),
            positions,
        };
        for c in captions {
            let (tokens, len) = c.evaluator_tokens(max_text_len);
            for t in &tokens {
                let (w, p) = vocabulary.token(t);
                batch.words.push(w);
                batch.pos.push(p);
            }
            batch.lengths.push(len);
        }
        batch
    }

    /// Number of captions.
    pub fn len(&self) -> usize {
        self.lengths.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.lengths.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_follow_the_word_vectorizer_rules() {
        let vocab =
            WordVocabulary::new(["sos", "eos", "unk", "a", "man", "kick", "left"].map(String::from).to_vec()).unwrap();
        // A VIP word takes its list's class, whatever its tag.
        assert_eq!(vocab.token("kick/VERB"), (5, 12));
        assert_eq!(vocab.token("left/ADJ"), (6, 9));
        // Others keep their tag; unknown tags are OTHER.
        assert_eq!(vocab.token("man/NOUN"), (4, 1));
        assert_eq!(vocab.token("a/XYZ"), (3, POS_OTHER));
        // Out of vocabulary: unk and OTHER, even for a VIP word.
        assert_eq!(vocab.token("leg/NOUN"), (2, POS_OTHER));
        assert_eq!(vocab.token("sos/OTHER"), (0, POS_OTHER));
        let caption = Caption::parse("a man kicks.#a/DET man/NOUN kick/VERB#0.0#0.0").unwrap();
        let batch = TextBatch::new(&vocab, &[&caption], 4);
        assert_eq!(batch.words, vec![0, 3, 4, 5, 1, 2]);
        assert_eq!(batch.pos, vec![14, 2, 1, 12, 14, 14]);
        assert_eq!(batch.lengths, vec![5]);
        assert!(WordVocabulary::new(vec!["a".into()]).is_err());
        let json = serde_json::to_string(&vocab).unwrap();
        assert_eq!(serde_json::from_str::<WordVocabulary>(&json).unwrap(), vocab);
    }

    #[test]
    fn vocabulary_from_captions_counts_words() {
        let a = Caption::parse("x#a/DET man/NOUN walk/VERB#0.0#0.0").unwrap();
        let b = Caption::parse("x#a/DET woman/NOUN walk/VERB#0.0#0.0").unwrap();
        let v = WordVocabulary::from_captions([&a, &b], 2);
        assert_eq!(v.words(), &["sos", "eos", "unk", "a", "walk"]);
        assert_eq!(WordVocabulary::from_captions([&a, &b], 1).len(), 7);
    }
}
