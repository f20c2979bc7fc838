//! The l2-normalised codebook of M2DM §3.1: nearest-code lookup on the unit sphere (eq. 1) and the orthogonal
//! regulariser of the codebook (eq. 3).
//!
//! Both latent vectors and codebook entries are projected onto the unit sphere with [`l2_normalize`] before they
//! are compared, so the lookup picks the code of largest cosine similarity, and [`orthogonal_loss`] pushes the
//! normalised codes apart.

use burn::tensor::{Int, Tensor, backend::Backend};
use m2dm_core::ops;

use crate::Error;

/// Lower bound on the squared norm in [`l2_normalize`].
///
/// A row `x` is divided by `sqrt(max(||x||², L2_EPSILON))`, so a zero row stays zero (instead of becoming NaN) and
/// its gradient stays finite. Rows with a norm above `1e-6` are normalised exactly.
pub const L2_EPSILON: f32 = 1e-12;

/// Projects every vector along the last dimension onto the unit sphere: `x / sqrt(max(||x||², ε))`, with
/// `ε =` [`L2_EPSILON`].
///
/// Zero vectors map to zero vectors, with finite gradients.
///
/// # Shapes
///
/// - `x`: `[..., d]`
/// - output: `[..., d]`
pub fn l2_normalize<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    let norm = x.clone().square().sum_dim(D - 1).clamp_min(L2_EPSILON).sqrt(); // [..., 1]
    x / norm
}

/// The code of each latent vector: `argmin_k || l2(z_n) − l2(c_k) ||²` (eq. 1).
///
/// Computed as `argmax_k 2·l2(z_n)·l2(c_k) − ||l2(c_k)||²`, which drops only the term `||l2(z_n)||²` that does not
/// depend on `k`. For codebooks without zero rows this is the code of largest cosine similarity; a zero row (whose
/// normalisation is zero, see [`l2_normalize`]) is treated as the point at the origin, exactly as eq. 1 reads.
/// Ties go to whichever index the backend's `argmax` returns.
///
/// # Shapes
///
/// - `z`: `[N, d]`, the latent vectors
/// - `codebook`: `[K, d]`, one code per row
/// - output: `[N]`, code ids in `0..K`
///
/// # Errors
///
/// [`Error::WidthMismatch`] if the widths `d` differ, [`Error::EmptyCodebook`] if `K = 0`.
pub fn nearest_codes<B: Backend>(z: Tensor<B, 2>, codebook: Tensor<B, 2>) -> Result<Tensor<B, 1, Int>, Error> {
    check_lookup(&z, &codebook)?;
    nearest_codes_euclidean(l2_normalize(z), l2_normalize(codebook))
}

/// The code of each latent vector by plain Euclidean distance, `argmin_k || z_n − c_k ||²`, without normalisation:
/// the lookup of the paper's ablation without l2 normalisation (Table 1) and of the original VQ-VAE.
///
/// Computed as `argmax_k 2·z_n·c_k − ||c_k||²`. Ties go to whichever index the backend's `argmax` returns.
///
/// # Shapes
///
/// - `z`: `[N, d]`, the latent vectors
/// - `codebook`: `[K, d]`, one code per row
/// - output: `[N]`, code ids in `0..K`
///
/// # Errors
///
/// [`Error::WidthMismatch`] if the widths `d` differ, [`Error::EmptyCodebook`] if `K = 0`.
pub fn nearest_codes_euclidean<B: Backend>(
    z: Tensor<B, 2>,
    codebook: Tensor<B, 2>,
) -> Result<Tensor<B, 1, Int>, Error> {
    check_lookup(&z, &codebook)?;
    let code_sq_norms = codebook.clone().square().sum_dim(1).transpose(); // [1, K]
    let score = ops::matmul(z, codebook.transpose()).mul_scalar(2.0) - code_sq_norms; // [N, K]
    Ok(score.argmax(1).squeeze_dim(1))
}

fn check_lookup<B: Backend>(z: &Tensor<B, 2>, codebook: &Tensor<B, 2>) -> Result<(), Error> {
    let [_, latent] = z.dims();
    let [codes, width] = codebook.dims();
    if latent != width {
        return Err(Error::WidthMismatch { latent, codebook: width });
    }
    if codes == 0 {
        return Err(Error::EmptyCodebook);
    }
    Ok(())
}

/// The orthogonal regulariser `L_orth(Z) = || Ẑ Ẑᵀ − I_K ||²_F` of eq. 3, with `Ẑ = l2(Z)` the row-normalised
/// codebook.
///
/// The `K × K` Gram matrix is never built (`K` is 8192 by default). Since `||Ẑ Ẑᵀ||_F = ||Ẑᵀ Ẑ||_F` and
/// `tr(Ẑ Ẑᵀ) = Σ_k ||ẑ_k||²`,
///
/// ```text
/// || Ẑ Ẑᵀ − I_K ||²_F = || Ẑᵀ Ẑ ||²_F − 2 Σ_k ||ẑ_k||² + K,
/// ```
///
/// which uses the `d × d` product only and equals `|| Ẑᵀ Ẑ ||²_F − K` (DESIGN §4) when every row is a unit vector.
/// The general form also stays exact for zero rows. The loss is the plain squared Frobenius norm, not divided by
/// `K²`: its weight δ in the VQ-VAE loss (eq. 4) sets the scale.
///
/// # Shapes
///
/// - `codebook`: `[K, d]`
/// - output: `[1]`
pub fn orthogonal_loss<B: Backend>(codebook: Tensor<B, 2>) -> Tensor<B, 1> {
    let [codes, _] = codebook.dims();
    let normalized = l2_normalize(codebook); // [K, d]
    let trace = normalized.clone().square().sum(); // [1]
    let gram = ops::matmul(normalized.clone().transpose(), normalized); // [d, d]
    gram.square().sum() - trace.mul_scalar(2.0) + codes as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::tensor::{TensorData, Tolerance};

    use crate::tests::pseudo_random;

    type TestBackend = NdArray<f32>;
    type TestAutodiffBackend = Autodiff<TestBackend>;

    fn matrix<B: Backend>(values: Vec<f32>, rows: usize, cols: usize) -> Tensor<B, 2> {
        Tensor::from_data(TensorData::new(values, [rows, cols]), &Default::default())
    }

    fn normalize_rows(values: &[f32], cols: usize) -> Vec<Vec<f64>> {
        values
            .chunks(cols)
            .map(|row| {
                let norm = row.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>().max(1e-12).sqrt();
                row.iter().map(|&x| f64::from(x) / norm).collect()
            })
            .collect()
    }

    fn brute_force_nearest(z: &[f32], codebook: &[f32], d: usize) -> Vec<i64> {
        let codes = normalize_rows(codebook, d);
        normalize_rows(z, d)
            .iter()
            .map(|zn| {
                let dist = |c: &Vec<f64>| zn.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
                let mut best = 0;
                for (k, c) in codes.iter().enumerate() {
                    if dist(c) < dist(&codes[best]) {
                        best = k;
                    }
                }
                best as i64
            })
            .collect()
    }

    /// `|| Ẑ Ẑᵀ − I ||²_F` with the explicit `K × K` matrix.
    fn explicit_orthogonal_loss(codebook: &[f32], d: usize) -> f64 {
        let rows = normalize_rows(codebook, d);
        let mut loss = 0.0;
        for (i, a) in rows.iter().enumerate() {
            for (j, b) in rows.iter().enumerate() {
                let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                let target = if i == j { 1.0 } else { 0.0 };
                loss += (dot - target) * (dot - target);
            }
        }
        loss
    }

    fn scalar<B: Backend>(t: Tensor<B, 1>) -> f32 {
        t.into_data().to_vec::<f32>().expect("f32 data")[0]
    }

    #[test]
    fn l2_normalize_gives_unit_rows_and_keeps_zero_rows() {
        let x = matrix::<TestBackend>(vec![3.0, 4.0, 0.0, 0.0, 0.0, -2.0], 3, 2);
        l2_normalize(x).into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![0.6f32, 0.8, 0.0, 0.0, 0.0, -1.0], [3, 2]),
            Tolerance::default(),
        );
    }

    #[test]
    fn lookup_matches_brute_force_on_random_data() {
        for (n, k, d, seed) in [(50, 16, 8, 1), (33, 64, 3, 2), (10, 5, 32, 3)] {
            let z = pseudo_random(n * d, seed);
            let mut codebook = pseudo_random(k * d, seed + 100);
            // Unnormalised codes of very different norms: only their directions may matter.
            for (i, x) in codebook.iter_mut().enumerate() {
                *x *= 1.0 + (i / d) as f32;
            }
            let expected = brute_force_nearest(&z, &codebook, d);
            let ids = nearest_codes(matrix::<TestBackend>(z, n, d), matrix(codebook, k, d)).expect("same widths");
            assert_eq!(ids.into_data().to_vec::<i64>().expect("int data"), expected, "N={n} K={k} d={d}");
        }
    }

    #[test]
    fn euclidean_lookup_matches_brute_force_and_differs_from_the_sphere() {
        let (n, k, d) = (40, 12, 4);
        let z = pseudo_random(n * d, 5);
        let mut codebook = pseudo_random(k * d, 6);
        for (i, x) in codebook.iter_mut().enumerate() {
            *x *= 0.2 + (i / d) as f32 * 0.3;
        }
        let expected: Vec<i64> = z
            .chunks(d)
            .map(|zn| {
                let dist = |c: &[f32]| zn.iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum::<f32>();
                (0..k).min_by(|&a, &b| dist(&codebook[a * d..][..d]).total_cmp(&dist(&codebook[b * d..][..d]))).unwrap()
                    as i64
            })
            .collect();
        let plain = nearest_codes_euclidean(matrix::<TestBackend>(z.clone(), n, d), matrix(codebook.clone(), k, d))
            .expect("same widths");
        assert_eq!(plain.into_data().to_vec::<i64>().expect("int data"), expected);
        // Codes of very different norms: the sphere lookup disagrees on some latents.
        let sphere = nearest_codes(matrix::<TestBackend>(z, n, d), matrix(codebook, k, d)).expect("same widths");
        assert_ne!(sphere.into_data().to_vec::<i64>().expect("int data"), expected);
    }

    #[test]
    fn lookup_treats_a_zero_code_as_the_origin() {
        // z is closer to the origin (distance 1) than to the opposite unit code (distance 2).
        let z = matrix::<TestBackend>(vec![1.0, 0.0], 1, 2);
        let codebook = matrix(vec![-1.0, 0.0, 0.0, 0.0], 2, 2);
        let ids = nearest_codes(z, codebook).expect("same widths");
        assert_eq!(ids.into_data().to_vec::<i64>().expect("int data"), vec![1]);
    }

    #[test]
    fn lookup_rejects_mismatched_widths_and_empty_codebooks() {
        let z = matrix::<TestBackend>(vec![0.0; 6], 2, 3);
        let err = nearest_codes(z.clone(), matrix(vec![0.0; 8], 2, 4));
        assert!(matches!(err, Err(Error::WidthMismatch { latent: 3, codebook: 4 })));
        let err = nearest_codes(z, matrix(vec![], 0, 3));
        assert!(matches!(err, Err(Error::EmptyCodebook)));
    }

    #[test]
    fn orthogonal_loss_equals_explicit_gram_formula() {
        for (k, d, seed) in [(7, 4, 11), (3, 8, 12), (1, 5, 13), (20, 6, 14)] {
            let codebook = pseudo_random(k * d, seed);
            let expected = explicit_orthogonal_loss(&codebook, d) as f32;
            let loss = scalar(orthogonal_loss(matrix::<TestBackend>(codebook, k, d)));
            assert!((loss - expected).abs() <= 1e-4 * expected.max(1.0), "K={k} d={d}: {loss} vs {expected}");
        }
    }

    #[test]
    fn orthogonal_loss_is_exact_with_a_zero_row() {
        let codebook = vec![1.0, 2.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.5, 3.0];
        let expected = explicit_orthogonal_loss(&codebook, 3) as f32;
        let loss = scalar(orthogonal_loss(matrix::<TestBackend>(codebook, 3, 3)));
        assert!((loss - expected).abs() < 1e-5, "{loss} vs {expected}");
    }

    #[test]
    fn orthogonal_loss_vanishes_on_orthogonal_codes() {
        // Orthogonal rows of different norms: normalised they are orthonormal.
        let codebook = vec![2.0, 0.0, 0.0, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 7.0];
        let loss = scalar(orthogonal_loss(matrix::<TestBackend>(codebook, 3, 4)));
        assert!(loss.abs() < 1e-6, "{loss}");
    }

    #[test]
    fn orthogonal_loss_gradient_flows_and_matches_finite_differences() {
        let (k, d) = (5, 3);
        let values = pseudo_random(k * d, 21);
        let codebook = matrix::<TestAutodiffBackend>(values.clone(), k, d).require_grad();
        let loss = orthogonal_loss(codebook.clone());
        let grads = loss.backward();
        let grad = codebook.grad(&grads).expect("the codebook requires a gradient");
        let grad = grad.into_data().to_vec::<f32>().expect("f32 data");
        assert!(grad.iter().all(|g| g.is_finite()));
        assert!(grad.iter().any(|g| g.abs() > 1e-3), "gradient is zero: {grad:?}");

        // Central differences on the explicit K×K formula, in f64.
        let h = 1e-3;
        for index in [0, 4, 7, 14] {
            let mut plus = values.clone();
            let mut minus = values.clone();
            plus[index] += h;
            minus[index] -= h;
            let numeric =
                (explicit_orthogonal_loss(&plus, d) - explicit_orthogonal_loss(&minus, d)) / (2.0 * f64::from(h));
            let analytic = f64::from(grad[index]);
            assert!((analytic - numeric).abs() < 1e-2 * numeric.abs().max(1.0), "{index}: {analytic} vs {numeric}");
        }
    }

    #[test]
    fn orthogonal_loss_gradient_is_finite_with_a_zero_row() {
        let codebook = matrix::<TestAutodiffBackend>(vec![1.0, 2.0, 0.0, 0.0, 3.0, -1.0], 3, 2).require_grad();
        let grads = orthogonal_loss(codebook.clone()).backward();
        let grad = codebook.grad(&grads).expect("gradient").into_data().to_vec::<f32>().expect("f32 data");
        assert!(grad.iter().all(|g| g.is_finite()), "{grad:?}");
    }
}
