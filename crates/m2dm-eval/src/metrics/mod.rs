//! The embedding-space metrics of Guo et al. 2022 (`text-to-motion`'s `utils/metrics.py` and
//! `final_evaluations.py`), as M2DM §4.1 reports them.
//!
//! - [`matching_scores`]: R-Precision top-1/2/3 and MM-Dist, in batches of [`R_PRECISION_BATCH`] pairs.
//! - [`fid`]: the Fréchet distance between Gaussians fitted to two sets ([`GaussianStats`], [`frechet_distance`]).
//! - [`diversity`]: mean distance of [`DIVERSITY_TIMES`] random pairs of motions.
//! - [`multimodality`]: mean distance of [`MMODALITY_TIMES`] random pairs among the generations for each text.
//!
//! Distances are Euclidean, accumulated in `f64` from the `f32` inputs as `sqrt(Σ (a − b)²)`. The reference code
//! uses float32 and the expansion `sqrt(|a|² + |b|² − 2 a·b)`; the two agree to float32 rounding.

mod distance;
mod fid;
mod matching;
mod report;
mod sampling;
mod symmetric;

pub use distance::euclidean_distance_matrix;
pub use fid::{GaussianStats, fid, frechet_distance};
pub use matching::{MatchingScores, R_PRECISION_BATCH, matching_scores};
pub use report::MetricsReport;
pub use sampling::{
    DIVERSITY_TIMES, MMODALITY_TIMES, MetricRng, diversity, mean_pair_distance, metric_rng, metric_rng_stream,
    multimodality, multimodality_of_pairs,
};
