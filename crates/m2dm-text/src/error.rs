//! The error type of the text encoders: tokenisers, pretrained checkpoints, captions; file and value errors are
//! m2dm-core's.

use std::path::PathBuf;

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of the text encoders.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A caption given to a text encoder has no words (it is empty after trimming, or only punctuation).
    #[error("caption {index} is empty: it has no words (letters or digits)")]
    EmptyCaption {
        /// 0-based index of the caption in the batch.
        index: usize,
    },
    /// A tokenizer could not be loaded, or could not tokenise a caption.
    #[error("tokenizer {}: {problem}", path.display())]
    Tokenizer {
        /// The tokenizer's file (`tokenizer.json` or the BPE vocabulary).
        path: PathBuf,
        /// What went wrong.
        problem: String,
        /// The tokenizers library's error, when it reported one.
        #[source]
        source: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
    /// A weight checkpoint (`model.safetensors`) could not be read.
    #[error("cannot read the weights in {}", path.display())]
    Checkpoint {
        /// The checkpoint.
        path: PathBuf,
        /// burn-store's error.
        #[source]
        source: burn_store::SafetensorsStoreError,
    },
    /// A checkpoint's tensors do not fit the model: keys missing, or tensors of the wrong shape.
    #[error("{}: the checkpoint does not fit the {model}: {}", path.display(), checkpoint_mismatch(.missing, .misshapen))]
    CheckpointMismatch {
        /// The checkpoint.
        path: PathBuf,
        /// The model it was loaded into (for example "CLIP text model (width 512, 12 layers)").
        model: String,
        /// Checkpoint keys the model needs that the file lacks.
        missing: Vec<String>,
        /// Tensors present with another shape than the model's.
        misshapen: Vec<MisshapenTensor>,
    },
    /// A file could not be read or written, or a value is out of range (the error names the file or value).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
}

/// A checkpoint tensor whose shape differs from the model's, in the checkpoint's own layout.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MisshapenTensor {
    /// The checkpoint key.
    pub key: String,
    /// The shape the model needs.
    pub expected: Vec<usize>,
    /// The shape in the file.
    pub found: Vec<usize>,
}

/// The message of [`Error::CheckpointMismatch`]: the first few keys of each kind, and how many there are.
fn checkpoint_mismatch(missing: &[String], misshapen: &[MisshapenTensor]) -> String {
    const SHOWN: usize = 8;
    let more = |n: usize| if n > SHOWN { format!(" and {} more", n - SHOWN) } else { String::new() };
    let mut parts = Vec::new();
    if !missing.is_empty() {
        let keys: Vec<&str> = missing.iter().take(SHOWN).map(String::as_str).collect();
        parts.push(format!("{} missing key(s): {}{}", missing.len(), keys.join(", "), more(missing.len())));
    }
    if !misshapen.is_empty() {
        let keys: Vec<String> = misshapen
            .iter()
            .take(SHOWN)
            .map(|t| format!("{} (expected {:?}, found {:?})", t.key, t.expected, t.found))
            .collect();
        parts.push(format!("{} misshapen tensor(s): {}{}", misshapen.len(), keys.join(", "), more(misshapen.len())));
    }
    parts.join("; ")
}

impl Error {
    /// Shorthand for m2dm-core's [`m2dm_core::Error::Invalid`].
    pub fn invalid(what: impl Into<String>, problem: impl Into<String>) -> Error {
        Error::Core(m2dm_core::Error::invalid(what, problem))
    }
}
