//! Errors of the diffusion crate.

/// What can go wrong in the diffusion crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A field of a [`ScheduleConfig`](crate::ScheduleConfig) is out of its valid range.
    #[error("invalid schedule config: `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// Name of the offending field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What the valid range is.
        reason: &'static str,
    },
    /// A schedule needs at least two diffusion steps (the linear schedule interpolates over `t = 1..=T`).
    #[error("a schedule needs at least 2 diffusion steps, got {steps}")]
    TooFewSteps {
        /// The configured number of steps `T`.
        steps: usize,
    },
    /// The codebook has no codes (`K = 0`).
    #[error("the codebook has no codes (K = 0)")]
    NoCodes,
    /// The priority slice must hold one score per code plus one for `[PAD]`, so at least two.
    #[error("expected one priority per code plus one for [PAD] (at least 2), got {len}")]
    TooFewPriorities {
        /// Length of the slice given.
        len: usize,
    },
    /// A priority score is NaN or infinite.
    #[error("priority of category {index} is not finite: {value}")]
    NonFinitePriority {
        /// Category id (`K` is `[PAD]`).
        index: usize,
        /// The score.
        value: f32,
    },
    /// The warp strength λ is NaN or infinite.
    #[error("the warp strength lambda is not finite: {value}")]
    NonFiniteLambda {
        /// The value given.
        value: f64,
    },
    /// An error of the core crate (files, run directories).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
    /// A text encoder failed (its tokeniser, its checkpoint, a caption).
    #[error(transparent)]
    Text(#[from] m2dm_text::Error),
    /// The parts of a model do not fit together (widths, vocabulary or codebook sizes).
    #[error("model mismatch: {0}")]
    Model(String),
    /// A sampling request or setting is out of range.
    #[error("cannot sample: {0}")]
    Sampling(String),
    /// A field of a training configuration is out of its valid range.
    #[error("invalid diffusion training config: `{field}` {reason}")]
    InvalidTrainConfig {
        /// Name of the offending field.
        field: &'static str,
        /// The value and what is wrong with it.
        reason: String,
    },
    /// Training data that cannot be used (no items, no captions, ids out of range).
    #[error("{0}")]
    Data(String),
    /// The backend failed to finish queued work (on [`Backend::sync`](burn::tensor::backend::Backend::sync)).
    #[error("the backend failed to finish its work")]
    Backend(#[from] burn::tensor::backend::ExecutionError),
}
