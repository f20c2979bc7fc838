//! Errors of the VQ-VAE crate.

/// What can go wrong in the VQ-VAE crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The latent vectors and the codebook entries have different widths.
    #[error("latent width {latent} does not match codebook width {codebook}")]
    WidthMismatch {
        /// Width `d` of the latent vectors (`z` is `[N, d]`).
        latent: usize,
        /// Width `d` of the codebook entries (the codebook is `[K, d]`).
        codebook: usize,
    },
    /// The codebook has no entries (`K = 0`).
    #[error("the codebook is empty (K = 0)")]
    EmptyCodebook,
    /// A token id is not a code of the codebook.
    #[error("token id {id} at position {position} is out of range for a codebook of {codebook_size} codes")]
    IdOutOfRange {
        /// The offending id.
        id: usize,
        /// Its position in the input.
        position: usize,
        /// Number of codes `K`; valid ids are `0..K`.
        codebook_size: usize,
    },
    /// Usage statistics were asked of an empty list of ids.
    #[error("no token ids to compute codebook usage from")]
    NoTokens,
    /// A field of a [`VqVaeConfig`](crate::VqVaeConfig) has a value the model cannot be built with.
    #[error("invalid VQ-VAE config: `{field}` {reason}")]
    InvalidConfig {
        /// The config field at fault.
        field: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// A tensor handed to the model has the wrong shape.
    #[error("{what}: expected shape {expected}, got {got:?}")]
    Shape {
        /// Which input (`"features"`, `"ids"`, ...).
        what: &'static str,
        /// The expected shape, in words (e.g. `[batch, frames, 263]`).
        expected: String,
        /// The shape received.
        got: Vec<usize>,
    },
    /// The number of frames of a batch is not a multiple of the temporal downsampling rate.
    #[error("{frames} frames is not a multiple of the downsampling rate {rate}")]
    FramesNotMultipleOfRate {
        /// Frames per item of the batch (`T`).
        frames: usize,
        /// The downsampling rate.
        rate: usize,
    },
    /// A per-item length list does not match the batch size.
    #[error("{what}: {count} lengths for a batch of {batch}")]
    LengthCount {
        /// Which lengths (`"frame lengths"`, `"token lengths"`).
        what: &'static str,
        /// Number of lengths given.
        count: usize,
        /// Batch size.
        batch: usize,
    },
    /// An item's length is zero or longer than the padded sequence.
    #[error("{what} of item {item} is {length}, but must be in 1..={max}")]
    LengthOutOfRange {
        /// Which length (`"frame length"`, `"token length"`).
        what: &'static str,
        /// The batch item.
        item: usize,
        /// Its length.
        length: usize,
        /// The padded length of the batch.
        max: usize,
    },
    /// An empty batch (no items, or an item of no tokens in a list of id sequences).
    #[error("empty input: {0}")]
    Empty(&'static str),
    /// A token id of a batch to decode is not a code of the codebook.
    #[error("token id {id} of item {item} at token {position} is not a code (valid ids: 0..{codebook_size})")]
    InvalidId {
        /// The offending id.
        id: i64,
        /// The batch item.
        item: usize,
        /// The token position within the item.
        position: usize,
        /// Number of codes `K`.
        codebook_size: usize,
    },
    /// A token id read back from a tensor is negative.
    #[error("token id {id} of item {item} at token {position} is negative")]
    NegativeId {
        /// The offending id.
        id: i64,
        /// The batch item.
        item: usize,
        /// The token position within the item.
        position: usize,
    },
    /// A dataset, run-directory or file error from m2dm-core (it names the file).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
    /// The backend failed to finish queued work (on [`Backend::sync`](burn::tensor::backend::Backend::sync)).
    #[error("the backend failed to finish its work")]
    Backend(#[from] burn::tensor::backend::ExecutionError),
}

impl From<m2dm_core::run::BadField> for Error {
    fn from(bad: m2dm_core::run::BadField) -> Self {
        Error::InvalidConfig { field: bad.field, reason: bad.reason }
    }
}
