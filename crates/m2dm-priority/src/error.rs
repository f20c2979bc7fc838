//! Errors of the priority crate.

/// What can go wrong in the priority crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The codebook has no codes (`K = 0`).
    #[error("the codebook has no codes (K = 0)")]
    EmptyCodebook,
    /// A token id is neither a code (`0..K`) nor `[PAD]` (`K`).
    #[error(
        "token id {id} at position {position} of sequence {sequence} is out of range: \
         codes are 0..{codebook_size} and [PAD] is {codebook_size}"
    )]
    IdOutOfRange {
        /// Index of the sequence in the input.
        sequence: usize,
        /// Position of the token in that sequence.
        position: usize,
        /// The offending id.
        id: usize,
        /// Number of codes `K`.
        codebook_size: usize,
    },
    /// The input holds no code tokens (it is empty, or all `[PAD]`), so code frequencies are undefined.
    #[error("no code tokens to compute frequencies from ({pad_tokens} [PAD] tokens)")]
    NoCodeTokens {
        /// Number of `[PAD]` tokens seen.
        pad_tokens: u64,
    },
    /// A score table does not hold one score per code plus one for `[PAD]`.
    #[error("expected {expected} priority scores (K + 1), found {found}")]
    ScoreCount {
        /// `K + 1`.
        expected: usize,
        /// Length of the table.
        found: usize,
    },
    /// The code counts of a score table are not one per code.
    #[error("expected {expected} code counts (K), found {found}")]
    CountLength {
        /// `K`.
        expected: usize,
        /// Length of the counts.
        found: usize,
    },
    /// A priority score is NaN, infinite or negative.
    #[error("priority score of category {index} is not a finite non-negative number: {value}")]
    NonFiniteScore {
        /// Category id (`K` is `[PAD]`).
        index: usize,
        /// The score.
        value: f32,
    },
    /// Every code's priority score is 0, so the scores order nothing (and cannot be normalised).
    #[error("every code's priority score is 0")]
    AllZero,
    /// A priority file is for a codebook of another size than the model's.
    #[error("{} holds priorities for a codebook of {found} codes, but the VQ-VAE has {expected}", path.display())]
    CodebookMismatch {
        /// The priority file.
        path: std::path::PathBuf,
        /// The model's codebook size.
        expected: usize,
        /// The file's `codebook_size`.
        found: usize,
    },
    /// A measure that is not a function of code frequencies was asked of the static assessment.
    #[error("{measure:?} is not a static measure (use self_information or entropy_term)")]
    NotStatic {
        /// The measure asked for.
        measure: crate::Measure,
    },
    /// A configuration field holds a bad value.
    #[error("invalid config: {field} {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// There is nothing to work on.
    #[error("{0}")]
    Empty(&'static str),
    /// A masking episode or batch is malformed (lengths, masks, actions).
    #[error("bad masking episode: {0}")]
    Episode(String),
    /// A run directory, checkpoint or file error from m2dm-core (it names the file).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
    /// An error of the VQ-VAE (decoding).
    #[error(transparent)]
    Vq(#[from] m2dm_vq::Error),
}

impl From<m2dm_core::run::BadField> for Error {
    fn from(bad: m2dm_core::run::BadField) -> Self {
        Error::InvalidConfig { field: bad.field, reason: bad.reason }
    }
}
