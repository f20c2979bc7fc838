//! The replicated evaluation protocol's arithmetic (M2DM §4.1, Guo et al.'s `final_evaluations.py`): the
//! metrics of one replication of one row (real, reconstructed or generated motions), and their summary over
//! the replications as mean ± 1.96·std/√R (`get_metric_statistics`: `np.std`, no Bessel correction).
//! The text-length buckets of M2DM's Table 3 split the pairs by the number of words of their caption.

use rand::Rng;
use serde::Serialize;

use crate::{Embeddings, Error, R_PRECISION_BATCH, diversity, fid, matching_scores};

/// A metric over replications: the mean and the half-width of its 95% interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Interval {
    /// Mean over replications.
    pub mean: f64,
    /// `1.96 · std / √R` (population std, as Guo et al.).
    pub conf: f64,
}

impl Interval {
    /// The interval of `values` (one per replication); `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Interval> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        Some(Interval { mean, conf: 1.96 * var.sqrt() / n.sqrt() })
    }
}

/// The metrics of one replication of one row. A metric is `None` when there are too few pairs for it (fewer
/// than 32 for R-Precision and MM-Dist, fewer than 2 for FID and Diversity) or, for MModality, not measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ReplicationScores {
    /// Pairs scored.
    pub pairs: usize,
    /// R-Precision top-1/2/3.
    pub r_precision: Option<[f64; 3]>,
    /// FID against the real motions.
    pub fid: Option<f64>,
    /// MM-Dist.
    pub mm_dist: Option<f64>,
    /// Diversity.
    pub diversity: Option<f64>,
    /// MModality.
    pub mmodality: Option<f64>,
}

impl ReplicationScores {
    /// Scores paired `text` and `motion` embeddings against the `real` motion embeddings: R-Precision and MM-Dist
    /// in batches of 32, FID, and Diversity over `min(diversity_times, rows)` pairs.
    ///
    /// # Errors
    /// Mismatched widths or rows ([`Error`]).
    pub fn score<R: Rng + ?Sized>(
        text: &Embeddings<'_>,
        motion: &Embeddings<'_>,
        real: &Embeddings<'_>,
        diversity_times: usize,
        rng: &mut R,
    ) -> Result<ReplicationScores, Error> {
        if text.rows() != motion.rows() {
            return Err(Error::RowMismatch { text: text.rows(), motion: motion.rows() });
        }
        let pairs = motion.rows();
        let (r_precision, mm_dist) = if pairs >= R_PRECISION_BATCH {
            let m = matching_scores(text, motion, R_PRECISION_BATCH)?;
            (Some(m.r_precision), Some(m.mm_dist))
        } else {
            (None, None)
        };
        let fid = if pairs >= 2 && real.rows() >= 2 { Some(fid(motion, real)?) } else { None };
        let times = diversity_times.min(pairs);
        let diversity = if times >= 1 && pairs >= 2 { Some(diversity(motion, times, rng)?) } else { None };
        Ok(ReplicationScores { pairs, r_precision, fid, mm_dist, diversity, mmodality: None })
    }
}

/// A row of the results table: each metric over the replications.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RowSummary {
    /// Replications summarised.
    pub replications: usize,
    /// Pairs per replication (mean).
    pub pairs: f64,
    /// R-Precision top-1, top-2, top-3.
    pub r_precision: Option<[Interval; 3]>,
    /// FID.
    pub fid: Option<Interval>,
    /// MM-Dist.
    pub mm_dist: Option<Interval>,
    /// Diversity.
    pub diversity: Option<Interval>,
    /// MModality.
    pub mmodality: Option<Interval>,
}

impl RowSummary {
    /// The summary of one row's replications; a metric missing from any replication is missing.
    pub fn of(replications: &[ReplicationScores]) -> RowSummary {
        fn all<T: Copy>(r: &[ReplicationScores], f: impl Fn(&ReplicationScores) -> Option<T>) -> Option<Vec<T>> {
            if r.is_empty() { None } else { r.iter().map(f).collect() }
        }
        let interval =
            |f: &dyn Fn(&ReplicationScores) -> Option<f64>| all(replications, f).and_then(|v| Interval::of(&v));
        let r_precision = all(replications, |r| r.r_precision).and_then(|v| {
            let [a, b, c] = [0, 1, 2].map(|k| Interval::of(&v.iter().map(|x| x[k]).collect::<Vec<_>>()));
            Some([a?, b?, c?])
        });
        RowSummary {
            replications: replications.len(),
            pairs: replications.iter().map(|r| r.pairs as f64).sum::<f64>() / replications.len().max(1) as f64,
            r_precision,
            fid: interval(&|r| r.fid),
            mm_dist: interval(&|r| r.mm_dist),
            diversity: interval(&|r| r.diversity),
            mmodality: interval(&|r| r.mmodality),
        }
    }
}

/// The caption-length buckets of M2DM's Table 3.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LengthBucket {
    /// Fewer than 15 words.
    Short,
    /// 15 to 30 words.
    Medium,
    /// More than 30 words.
    Long,
}

impl LengthBucket {
    /// The three buckets in order.
    pub const ALL: [LengthBucket; 3] = [LengthBucket::Short, LengthBucket::Medium, LengthBucket::Long];

    /// The bucket of a caption of `words` words.
    pub fn of(words: usize) -> LengthBucket {
        match words {
            0..15 => LengthBucket::Short,
            15..=30 => LengthBucket::Medium,
            _ => LengthBucket::Long,
        }
    }

    /// The words of a caption as the buckets count them: whitespace-separated, punctuation-only pieces left out.
    pub fn words(caption: &str) -> usize {
        caption.split_whitespace().filter(|w| w.chars().any(char::is_alphanumeric)).count()
    }

    /// A label for tables: `< 15`, `15–30`, `> 30`.
    pub fn label(self) -> &'static str {
        match self {
            LengthBucket::Short => "< 15 words",
            LengthBucket::Medium => "15–30 words",
            LengthBucket::Long => "> 30 words",
        }
    }
}

/// `k` distinct indices of `0..n` drawn without replacement (`k ≤ n`), for picking the MModality texts.
pub fn sample_indices<R: Rng + ?Sized>(rng: &mut R, n: usize, k: usize) -> Vec<usize> {
    rand::seq::index::sample(rng, n, k.min(n)).into_vec()
}

/// One index of `0..n` (`n > 0`), uniformly.
pub fn random_index<R: Rng + ?Sized>(rng: &mut R, n: usize) -> usize {
    rng.random_range(0..n.max(1))
}

/// The rows of `embeddings` (width `dim`) at `indices`, as a new row-major buffer.
pub fn select_rows(embeddings: &[f32], dim: usize, indices: &[usize]) -> Vec<f32> {
    indices.iter().flat_map(|&i| embeddings[i * dim..(i + 1) * dim].iter().copied()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_use_the_population_std() {
        let i = Interval::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((i.mean - 2.5).abs() < 1e-12);
        // np.std([1, 2, 3, 4]) = sqrt(1.25)
        assert!((i.conf - 1.96 * 1.25f64.sqrt() / 2.0).abs() < 1e-12);
        assert_eq!(Interval::of(&[]), None);
        assert_eq!(Interval::of(&[5.0]).unwrap(), Interval { mean: 5.0, conf: 0.0 });
    }

    #[test]
    fn buckets_follow_table_3() {
        assert_eq!(LengthBucket::of(14), LengthBucket::Short);
        assert_eq!(LengthBucket::of(15), LengthBucket::Medium);
        assert_eq!(LengthBucket::of(30), LengthBucket::Medium);
        assert_eq!(LengthBucket::of(31), LengthBucket::Long);
        assert_eq!(LengthBucket::words("a person walks , then  turns left ."), 6);
    }

    #[test]
    fn scores_and_summaries() {
        // 32 pairs where text i sits on motion i: R@1 = 1 and MM-Dist = 0.
        let motion: Vec<f32> = (0..64).map(|i| (i * 7 % 13) as f32 + (i / 2) as f32).collect();
        let m = Embeddings::new(&motion, 2).unwrap();
        let mut rng = crate::metric_rng(0);
        let s = ReplicationScores::score(&m, &m, &m, 300, &mut rng).unwrap();
        assert_eq!(s.r_precision, Some([1.0, 1.0, 1.0]));
        assert_eq!(s.mm_dist, Some(0.0));
        assert!(s.fid.unwrap().abs() < 1e-9);
        assert!(s.diversity.unwrap() > 0.0);
        // Too few pairs for R-Precision: missing, not an error.
        let few = Embeddings::new(&motion[..20], 2).unwrap();
        let s2 = ReplicationScores::score(&few, &few, &m, 300, &mut rng).unwrap();
        assert_eq!((s2.pairs, s2.r_precision, s2.mm_dist), (10, None, None));
        let summary = RowSummary::of(&[s, s]);
        assert_eq!(summary.replications, 2);
        assert_eq!(summary.r_precision.unwrap()[0], Interval { mean: 1.0, conf: 0.0 });
        assert_eq!(summary.mmodality, None);
        assert_eq!(RowSummary::of(&[s, s2]).r_precision, None);
        assert_eq!(select_rows(&motion, 2, &[3, 0]), vec![motion[6], motion[7], motion[0], motion[1]]);
    }
}
