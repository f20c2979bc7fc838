//! Priority assessment of motion codes: M2DM §3.3 ("Priority-Centric Human Motion Generation in Discrete Latent
//! Space", Kong et al., ICCV 2023, arXiv 2308.14480), as specified in DESIGN.md §6.
//!
//! A priority score `F_k` is given to every code `k` of the VQ codebook, plus one to `[PAD]`; the diffusion
//! crate warps each code's noise schedule by it (important codes are corrupted later, so restored first).
//!
//! - [`priorities`]: the score table ([`Priorities`]), what `PRIORITY.json` holds.
//! - [`static_priority`]: the static assessment from token frequencies.
//! - [`dynamic`]: the dynamic assessment, an RL masking agent against the VQ decoder; it produces the same
//!   [`Priorities`].
//!
//! # Token ids
//!
//! Token sequences hold code ids `0..K` and the padding id `K` (`[PAD]`, filling a sequence after the motion
//! ends), as in `m2dm-diffusion`.

pub mod dynamic;
pub mod error;
pub mod priorities;
pub mod static_priority;

pub use error::Error;
pub use priorities::{Priorities, ScoreSummary, validate_scores};
pub use static_priority::{
    CodeFrequencies, Measure, Method, Normalisation, static_priorities, static_priorities_by_sequence,
};
