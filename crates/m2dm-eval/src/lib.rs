//! Evaluation of text-to-motion generation: M2DM §4.1 ("Priority-Centric Human Motion Generation in Discrete
//! Latent Space", Kong et al., ICCV 2023, arXiv 2308.14480), which follows the protocol of Guo et al.,
//! "Generating Diverse and Natural 3D Human Motions from Text" (CVPR 2022) and its released `text-to-motion` code.
//!
//! So far this crate holds the embedding-space metrics ([`metrics`]): R-Precision, FID, MM-Dist, Diversity and
//! MModality, computed on plain row-major `f32` embeddings ([`Embeddings`]) whoever produced them; the evaluator
//! that produces the embeddings ([`evaluator`]: Guo et al.'s networks, their training, the import of the published
//! weights); and the replicated protocol's aggregation ([`protocol`]).

pub mod embeddings;
pub mod error;
pub mod evaluator;
pub mod metrics;
pub mod protocol;

pub use embeddings::Embeddings;
pub use error::Error;
pub use evaluator::{Evaluator, EvaluatorConfig, EvaluatorError};
pub use metrics::{
    DIVERSITY_TIMES, GaussianStats, MMODALITY_TIMES, MatchingScores, MetricRng, MetricsReport, R_PRECISION_BATCH,
    diversity, euclidean_distance_matrix, fid, frechet_distance, matching_scores, mean_pair_distance, metric_rng,
    metric_rng_stream, multimodality, multimodality_of_pairs,
};
