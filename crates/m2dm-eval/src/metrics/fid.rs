//! FID: the Fréchet distance between Gaussians fitted to two sets of embeddings (Guo et al. 2022
//! `calculate_activation_statistics` and `calculate_frechet_distance`, after Heusel et al. 2017).
//!
//! `FID = |μ₁ − μ₂|² + Tr(Σ₁ + Σ₂ − 2 (Σ₁Σ₂)^½)`, with sample covariances (`N − 1`, as `np.cov`), in `f64`.
//!
//! The method, and how it relates to the reference's `scipy.linalg.sqrtm`, is documented at [`frechet_distance`].

use super::symmetric::{Matrix, eigen, eigenvalues, scatter};
use crate::{Embeddings, Error};

/// Mean and sample covariance (`N − 1` normalisation) of a set of embeddings, in `f64`.
#[derive(Debug, Clone)]
pub struct GaussianStats {
    mean: Vec<f64>,
    /// `dim × dim`, exactly symmetric.
    covariance: Matrix,
}

impl GaussianStats {
    /// Fits the statistics to `embeddings` (Guo et al.'s `calculate_activation_statistics`: `np.mean` and
    /// `np.cov(rowvar=False)`).
    ///
    /// # Errors
    ///
    /// [`Error::TooFewRows`] with fewer than 2 rows (the sample covariance needs two).
    pub fn from_embeddings(embeddings: &Embeddings<'_>) -> Result<Self, Error> {
        let (rows, dim) = (embeddings.rows(), embeddings.dim());
        if rows < 2 {
            return Err(Error::TooFewRows { metric: "FID (sample covariance)", rows, needed: 2 });
        }
        let mut mean = vec![0.0; dim];
        for i in 0..rows {
            for (m, &x) in mean.iter_mut().zip(embeddings.row(i)) {
                *m += f64::from(x);
            }
        }
        for m in &mut mean {
            *m /= rows as f64;
        }
        // [rows, dim]
        let centred: Vec<f64> =
            (0..rows).flat_map(|i| embeddings.row(i).iter().zip(&mean).map(|(&x, m)| f64::from(x) - m)).collect();
        // [dim, dim]
        let scatter = scatter(&centred, dim);
        let scale = 1.0 / (rows - 1) as f64;
        let covariance = Matrix::from_fn(dim, |i, j| scatter.at(i, j) * scale);
        Ok(Self { mean, covariance })
    }

    /// Embedding width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The mean, `dim` values.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// The covariance, row-major `dim × dim`.
    pub fn covariance(&self) -> Vec<f64> {
        self.covariance.clone().into_vec()
    }
}

/// Sum of the eigenvalues of a symmetric matrix, each clamped at 0 and square-rooted.
fn trace_sqrt_psd(matrix: &Matrix, what: &'static str) -> Result<f64, Error> {
    let values = eigenvalues(matrix).map_err(|()| Error::NoConvergence { what })?;
    Ok(values.iter().map(|&l| l.max(0.0).sqrt()).sum())
}

/// The Fréchet distance `|μ₁ − μ₂|² + Tr(Σ₁ + Σ₂ − 2 (Σ₁Σ₂)^½)` between two Gaussians, by symmetric
/// eigendecompositions.
///
/// # How the trace of the square root is computed
///
/// The reference takes `scipy.linalg.sqrtm(Σ₁Σ₂)` (a Schur method on a non-symmetric matrix), keeps its real part
/// and, if that is not finite, retries with `1e-6` added to both diagonals. Only the trace is needed, and
/// `Tr((Σ₁Σ₂)^½) = Σᵢ √λᵢ` over the eigenvalues `λᵢ` of `Σ₁Σ₂`. With `S₁ = Σ₁^½` (symmetric), `Σ₁Σ₂ = S₁(S₁Σ₂)` has
/// the eigenvalues of `S₁Σ₂S₁`, which is symmetric positive semi-definite, so two symmetric eigendecompositions
/// (stable, with real eigenvalues) give the trace:
///
/// 1. `Σ₁ = U diag(s) Uᵀ`, `W = U diag(√max(s, 0))` (so `S₁ = W Uᵀ`);
/// 2. `λ = eig(Wᵀ Σ₂ W)` (`Wᵀ Σ₂ W = Uᵀ (S₁Σ₂S₁) U`, orthogonally similar to `S₁Σ₂S₁`);
/// 3. `Tr((Σ₁Σ₂)^½) = Σ √max(λᵢ, 0)`.
///
/// Eigenvalues that rounding pushes below zero are clamped, which is what taking the real part of scipy's
/// complex square root does (`Re √(−δ) = 0`). No eps offset is ever needed, so near-singular and rank-deficient
/// covariances (fewer rows than dimensions) give a finite value without it; where scipy falls back to the offset
/// (it did not on any fixture), the two differ by the offset's effect. On the fixtures the two agree to 1e-12
/// relative for well-conditioned and near-singular (eigenvalues down to 1e-8) covariances and to 1e-8 for exactly
/// rank-deficient ones, where both are limited by `√ε`-sized errors of the zero eigenvalues; on 4384 random
/// 512-dimensional embeddings per set (HumanML3D's test-set size and Guo's width) to 1e-13.
///
/// The distance is never negative: rounding can take the value for two identical sets a little below zero (about
/// −1e-14), and it is clamped at 0.
///
/// # Errors
///
/// [`Error::WidthMismatch`] if the dimensions differ, [`Error::NoConvergence`] if an eigendecomposition fails
/// (it does not on finite input in practice).
pub fn frechet_distance(first: &GaussianStats, second: &GaussianStats) -> Result<f64, Error> {
    Ok(unclamped(first, second)?.max(0.0))
}

/// [`frechet_distance`] before the clamp at 0.
fn unclamped(first: &GaussianStats, second: &GaussianStats) -> Result<f64, Error> {
    let dim = first.dim();
    if second.dim() != dim {
        return Err(Error::WidthMismatch { left: dim, right: second.dim() });
    }
    let mean_term: f64 = first.mean.iter().zip(&second.mean).map(|(a, b)| (a - b) * (a - b)).sum();
    let traces = first.covariance.trace() + second.covariance.trace();

    let (s, u) = eigen(&first.covariance).map_err(|()| Error::NoConvergence { what: "the first covariance" })?;
    // [dim, dim]: U diag(√s), so that Σ₁^½ = W Uᵀ.
    let w = Matrix::from_fn(dim, |i, j| u.at(i, j) * s[j].max(0.0).sqrt());
    let inner = w.transpose_mul(&second.covariance.mul(&w)).symmetrised();
    let trace_sqrt = trace_sqrt_psd(&inner, "Σ₁^½ Σ₂ Σ₁^½")?;
    Ok(mean_term + traces - 2.0 * trace_sqrt)
}

/// FID between two sets of embeddings (for example generated and real motions): [`frechet_distance`] of their
/// [`GaussianStats`].
///
/// # Errors
///
/// [`Error::WidthMismatch`], [`Error::TooFewRows`] if a set has fewer than 2 rows, [`Error::NoConvergence`].
pub fn fid(first: &Embeddings<'_>, second: &Embeddings<'_>) -> Result<f64, Error> {
    if first.dim() != second.dim() {
        return Err(Error::WidthMismatch { left: first.dim(), right: second.dim() });
    }
    frechet_distance(&GaussianStats::from_embeddings(first)?, &GaussianStats::from_embeddings(second)?)
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::*;
    use crate::metric_rng;

    fn embeddings(data: &[f32], dim: usize) -> Embeddings<'_> {
        Embeddings::new(data, dim).expect("valid")
    }

    fn random_rows(rows: usize, dim: usize, seed: u64) -> Vec<f32> {
        let mut rng = metric_rng(seed);
        (0..rows * dim).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    #[test]
    fn statistics_are_the_mean_and_the_n_minus_1_covariance() {
        // Rows (0, 0), (2, 2), (4, −2): mean (2, 0); deviations (−2, 0), (0, 2), (2, −2).
        // Σ = [[8, −4], [−4, 8]] / 2.
        let data = [0.0, 0.0, 2.0, 2.0, 4.0, -2.0];
        let stats = GaussianStats::from_embeddings(&embeddings(&data, 2)).expect("3 rows");
        assert_eq!(stats.mean(), &[2.0, 0.0]);
        assert_eq!(stats.covariance(), vec![4.0, -2.0, -2.0, 4.0]);
        assert!(matches!(
            GaussianStats::from_embeddings(&embeddings(&data[..2], 2)),
            Err(Error::TooFewRows { rows: 1, needed: 2, .. })
        ));
    }

    #[test]
    fn identical_sets_are_at_distance_zero() {
        let data = random_rows(300, 24, 11);
        let e = embeddings(&data, 24);
        let value = fid(&e, &e).expect("valid");
        assert!(value.abs() < 1e-12, "{value}");
    }

    #[test]
    fn one_dimensional_closed_form() {
        // 1-D: (μ₁ − μ₂)² + (σ₁ − σ₂)². {0, 2}: μ 1, σ² 2; {10, 16}: μ 13, σ² 18. 144 + (√2 − 3√2)² = 152.
        let value = fid(&embeddings(&[0.0, 2.0], 1), &embeddings(&[10.0, 16.0], 1)).expect("valid");
        assert!((value - 152.0).abs() < 1e-12, "{value}");
    }

    #[test]
    fn diagonal_closed_form() {
        // {(±a, 0), (0, ±b)} has mean 0 and covariance diag(2a²/3, 2b²/3). Against the same shape with (c, d),
        // shifted by (1, −2): FID = 5 + (2/3)((a − c)² + (b − d)²).
        let set = |a: f32, b: f32, shift: [f32; 2]| -> Vec<f32> {
            [[a, 0.0], [-a, 0.0], [0.0, b], [0.0, -b]].iter().flat_map(|p| [p[0] + shift[0], p[1] + shift[1]]).collect()
        };
        let (a, b, c, d) = (3.0, 0.5, 1.0, 2.0);
        let first = set(a, b, [0.0, 0.0]);
        let second = set(c, d, [1.0, -2.0]);
        let value = fid(&embeddings(&first, 2), &embeddings(&second, 2)).expect("valid");
        let want = 5.0 + 2.0 / 3.0 * f64::from((a - c) * (a - c) + (b - d) * (b - d));
        assert!((value - want).abs() < 1e-12, "{value} vs {want}");
    }

    #[test]
    fn symmetric_and_positive_for_different_sets() {
        let a = random_rows(200, 12, 1);
        let mut b = random_rows(150, 12, 2);
        // Correlate b's coordinates so that the covariances do not commute.
        for row in b.chunks_exact_mut(12) {
            for j in 1..12 {
                row[j] += 0.7 * row[j - 1];
            }
        }
        let (a, b) = (embeddings(&a, 12), embeddings(&b, 12));
        let ab = fid(&a, &b).expect("valid");
        let ba = fid(&b, &a).expect("valid");
        assert!(ab > 0.1, "{ab}");
        assert!((ab - ba).abs() <= 1e-12 * ab, "{ab} vs {ba}");
    }

    #[test]
    fn rank_deficient_covariances_stay_finite() {
        // 5 rows in 16 dimensions: rank-4 covariances, both sides.
        let a = random_rows(5, 16, 3);
        let b = random_rows(5, 16, 4);
        let (a, b) = (embeddings(&a, 16), embeddings(&b, 16));
        let value = fid(&a, &b).expect("valid");
        assert!(value.is_finite() && value > 0.0, "{value}");
        assert!(fid(&a, &a).expect("valid").abs() < 1e-6);
    }

    #[test]
    fn the_distance_of_a_set_to_itself_is_never_negative() {
        // Rounding alone leaves about ±1e-14 for identical sets; unclamped, some of these seeds come out negative.
        let mut negative_before_clamp = 0;
        for seed in 0..20 {
            let a = random_rows(64, 8, seed);
            let e = embeddings(&a, 8);
            let stats = GaussianStats::from_embeddings(&e).expect("valid");
            let value = frechet_distance(&stats, &stats).expect("valid");
            assert!((0.0..1e-9).contains(&value), "seed {seed}: {value}");
            negative_before_clamp += usize::from(unclamped(&stats, &stats).expect("valid") < 0.0);
        }
        assert!(negative_before_clamp > 0, "the test data no longer exercises the clamp");
    }

    #[test]
    fn width_mismatch() {
        let a = random_rows(4, 2, 0);
        let b = random_rows(4, 4, 0);
        assert!(matches!(fid(&embeddings(&a, 2), &embeddings(&b, 4)), Err(Error::WidthMismatch { left: 2, right: 4 })));
    }
}
