//! Mask-and-replace discrete diffusion over motion tokens: M2DM §3.2–3.3 ("Priority-Centric Human Motion
//! Generation in Discrete Latent Space", Kong et al., ICCV 2023, arXiv 2308.14480), following the conventions of
//! VQ-Diffusion (Gu et al., CVPR 2022) where the paper is silent.
//!
//! So far this crate holds the noise schedules as plain data ([`schedule`]): the base linear schedule of eq. 5
//! and the per-code time-warped schedules built from priority scores (§3.3, as interpreted in DESIGN.md §5). The
//! forward process, posterior, losses, denoiser and sampler build on them.
//!
//! # Categories
//!
//! For a codebook of `K` codes a token takes one of `K + 2` values: the codes `0..K`, `[PAD]` with id `K`, and the
//! absorbing `[MASK]` with id `K + 1`. The `K' = K + 1` *regular* categories (codes and `[PAD]`) are the ones a
//! token can be kept as or replaced with; `[MASK]` is never replaced to uniformly and never left once reached.
//!
//! This crate knows nothing of motion (it diffuses token ids) and does not depend on `m2dm-priority`: it takes
//! priority scores as a plain slice.

pub mod bench;
pub mod data;
pub mod denoiser;
pub mod error;
mod host_step;
pub mod loss;
pub mod model;
pub mod process;
pub mod sample;
pub mod schedule;
pub mod train;

pub use denoiser::{Denoiser, DenoiserConfig, DenoiserContext, TimeConditioning};
pub use error::Error;
pub use loss::{DiffusionLoss, diffusion_loss, prior_kl};
pub use process::{LOG_ZERO, LogSchedule, Transition, log_one_hot, posterior, q_sample, sample_categorical};
pub use schedule::{Coefficients, DEFAULT_WARP_LAMBDA, PerCodeSchedule, Schedule, ScheduleConfig};
