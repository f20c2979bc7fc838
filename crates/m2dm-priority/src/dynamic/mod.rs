//! Dynamic priority assessment (M2DM §3.3, DESIGN.md §6): an agent learns, per token sequence, an order in which to
//! mask its tokens one at a time so that the VQ decoder's reconstruction error of the partly masked sequence stays
//! low for as long as possible. Codes it masks late are important.
//!
//! - [`env`](mod@env): the environment (the error of a partly masked sequence, [`VqErrorModel`]), episodes and their
//!   cumulative error, the random and greedy baselines, cutting sequences into episodes ([`chunk_sequences`]).
//! - [`policy`]: the small transformer policy ([`MaskingPolicy`]).
//! - [`train`](mod@train): REINFORCE with a leave-one-out baseline, generic over `B: AutodiffBackend`, with a JSONL
//!   log, atomic checkpoints and resumption; the evaluation against the baselines; and the priorities
//!   ([`masking_step_priorities`]): `F_k` is the normalised mean masking step of code `k`, mean 1.
//!
//! Episodes are short, at most [`MaskingPolicyConfig::max_tokens`] tokens (16 by default, 64 frames): longer token
//! sequences are cut into consecutive pieces of nearly equal length, so that training runs on a CPU and every token
//! of the training set is in exactly one episode when the priorities are computed.

pub mod env;
pub mod policy;
pub mod train;

pub use env::{
    Episode, ErrorModel, MaskGroup, VqErrorModel, chunk_sequences, cumulative_error, greedy_orders,
    normalised_cumulative_error, order_errors, random_order,
};
pub use policy::{MaskingPolicy, MaskingPolicyConfig, PolicyInput, UNAVAILABLE_LOGIT};
pub use train::{
    Baselines, DynamicConfig, DynamicSummary, Evaluation, OrderScore, TrainedAgent, agent_orders, baselines, evaluate,
    load_run, masking_step_priorities, train,
};
