//! Dense symmetric matrices in `f64` and their eigendecomposition, which is all FID needs of linear algebra.
//!
//! The eigensolver is the classic pair: Householder reduction to tridiagonal form, then the implicit QL
//! algorithm with Wilkinson-type shifts (Wilkinson & Reinsch's `tred2` and `tql2`, as in Golub & Van Loan
//! §8.3). Both are backward stable: the computed eigenvalues are those of a matrix within a few units of
//! rounding of the input, which is what LAPACK's `dsyev` (scipy's `eigh`) guarantees too. At FID's sizes
//! (512 × 512) a decomposition with vectors takes a fraction of a second.

/// A dense `n × n` matrix, row-major.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Matrix {
    n: usize,
    data: Vec<f64>,
}

impl Matrix {
    /// The `n × n` matrix with entry `(i, j)` = `f(i, j)`.
    pub(crate) fn from_fn(n: usize, f: impl Fn(usize, usize) -> f64) -> Matrix {
        Matrix { n, data: (0..n * n).map(|k| f(k / n, k % n)).collect() }
    }

    /// Entry `(i, j)`.
    pub(crate) fn at(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.n + j]
    }

    /// Row `i`.
    fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.n..(i + 1) * self.n]
    }

    /// The sum of the diagonal.
    pub(crate) fn trace(&self) -> f64 {
        (0..self.n).map(|i| self.at(i, i)).sum()
    }

    /// The row-major entries.
    pub(crate) fn into_vec(self) -> Vec<f64> {
        self.data
    }

    /// `selfᵀ · other`.
    pub(crate) fn transpose_mul(&self, other: &Matrix) -> Matrix {
        let n = self.n;
        let mut out = vec![0.0; n * n];
        // out[i, :] = Σ_k self[k, i] · other[k, :], a row of `other` at a time.
        for k in 0..n {
            let (a, b) = (self.row(k), other.row(k));
            for (i, &aki) in a.iter().enumerate() {
                for (o, &bkj) in out[i * n..(i + 1) * n].iter_mut().zip(b) {
                    *o += aki * bkj;
                }
            }
        }
        Matrix { n, data: out }
    }

    /// `self · other`.
    pub(crate) fn mul(&self, other: &Matrix) -> Matrix {
        let n = self.n;
        let mut out = vec![0.0; n * n];
        for i in 0..n {
            let row = &mut out[i * n..(i + 1) * n];
            for (k, &aik) in self.row(i).iter().enumerate() {
                for (o, &bkj) in row.iter_mut().zip(other.row(k)) {
                    *o += aik * bkj;
                }
            }
        }
        Matrix { n, data: out }
    }

    /// `(self + selfᵀ) / 2`: exactly symmetric.
    pub(crate) fn symmetrised(&self) -> Matrix {
        Matrix::from_fn(self.n, |i, j| 0.5 * (self.at(i, j) + self.at(j, i)))
    }
}

/// The sample scatter `Σ_r x_r x_rᵀ` of `rows` vectors of width `n` (row-major), exactly symmetric.
pub(crate) fn scatter(rows: &[f64], n: usize) -> Matrix {
    let mut out = vec![0.0; n * n];
    for x in rows.chunks_exact(n) {
        for (i, &xi) in x.iter().enumerate() {
            // The upper triangle, row i from column i.
            for (o, &xj) in out[i * n + i..(i + 1) * n].iter_mut().zip(&x[i..]) {
                *o += xi * xj;
            }
        }
    }
    for i in 0..n {
        for j in 0..i {
            out[i * n + j] = out[j * n + i];
        }
    }
    Matrix { n, data: out }
}

/// Eigenvalues (ascending) of a symmetric matrix and its orthonormal eigenvectors: column `j` of the matrix belongs
/// to eigenvalue `j`. Only the lower triangle of `a` is read.
///
/// # Errors
/// `Err(())` when the QL iteration does not converge (30 iterations per eigenvalue, as EISPACK; it does not
/// happen on finite input in practice).
pub(crate) fn eigen(a: &Matrix) -> Result<(Vec<f64>, Matrix), ()> {
    let n = a.n;
    let (d, z) = decompose(a, true)?;
    let order = ascending(&d);
    let vectors = Matrix::from_fn(n, |i, j| z[i * n + order[j]]);
    Ok((order.iter().map(|&k| d[k]).collect(), vectors))
}

/// Eigenvalues (ascending) of a symmetric matrix, without its vectors (cheaper). Only the lower triangle of `a` is
/// read.
///
/// # Errors
/// As [`eigen`].
pub(crate) fn eigenvalues(a: &Matrix) -> Result<Vec<f64>, ()> {
    let (d, _) = decompose(a, false)?;
    Ok(ascending(&d).iter().map(|&k| d[k]).collect())
}

/// The eigenvalues in the QL algorithm's order and, with `vectors`, the eigenvectors in the columns of the
/// row-major `n × n` result (otherwise its content is meaningless).
fn decompose(a: &Matrix, vectors: bool) -> Result<(Vec<f64>, Vec<f64>), ()> {
    let n = a.n;
    if n == 0 {
        return Ok((Vec::new(), Vec::new()));
    }
    // Working copy; `z[i][j]` at `z[i * n + j]`.
    let mut z = Matrix::from_fn(n, |i, j| if j <= i { a.at(i, j) } else { a.at(j, i) }).data;
    let (mut d, mut e) = (vec![0.0; n], vec![0.0; n]);
    tridiagonalise(&mut z, n, &mut d, &mut e, vectors);
    ql_implicit(&mut z, n, &mut d, &mut e, vectors)?;
    Ok((d, z))
}

/// The indices of `values` in ascending order of value.
fn ascending(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&p, &q| values[p].total_cmp(&values[q]));
    order
}

/// Householder reduction of the symmetric `z` to tridiagonal form: diagonal `d`, sub-diagonal `e[1..]` (`e[0] = 0`);
/// with `vectors`, `z` becomes the orthogonal transformation (tred2).
#[allow(clippy::many_single_char_names)]
fn tridiagonalise(z: &mut [f64], n: usize, d: &mut [f64], e: &mut [f64], vectors: bool) {
    for i in (1..n).rev() {
        let l = i - 1;
        let mut h = 0.0;
        if l > 0 {
            let scale: f64 = (0..=l).map(|k| z[i * n + k].abs()).sum();
            if scale == 0.0 {
                e[i] = z[i * n + l];
            } else {
                for k in 0..=l {
                    z[i * n + k] /= scale;
                    h += z[i * n + k] * z[i * n + k];
                }
                let f = z[i * n + l];
                let g = if f >= 0.0 { -h.sqrt() } else { h.sqrt() };
                e[i] = scale * g;
                h -= f * g;
                z[i * n + l] = f - g;
                let mut f = 0.0;
                for j in 0..=l {
                    if vectors {
                        z[j * n + i] = z[i * n + j] / h;
                    }
                    let mut g = 0.0;
                    for k in 0..=j {
                        g += z[j * n + k] * z[i * n + k];
                    }
                    for k in j + 1..=l {
                        g += z[k * n + j] * z[i * n + k];
                    }
                    e[j] = g / h;
                    f += e[j] * z[i * n + j];
                }
                let hh = f / (h + h);
                for j in 0..=l {
                    let f = z[i * n + j];
                    let g = e[j] - hh * f;
                    e[j] = g;
                    for k in 0..=j {
                        z[j * n + k] -= f * e[k] + g * z[i * n + k];
                    }
                }
            }
        } else {
            e[i] = z[i * n + l];
        }
        d[i] = h;
    }
    d[0] = 0.0;
    e[0] = 0.0;
    for i in 0..n {
        if vectors {
            if d[i] != 0.0 {
                for j in 0..i {
                    let g: f64 = (0..i).map(|k| z[i * n + k] * z[k * n + j]).sum();
                    for k in 0..i {
                        z[k * n + j] -= g * z[k * n + i];
                    }
                }
            }
            d[i] = z[i * n + i];
            z[i * n + i] = 1.0;
            for j in 0..i {
                z[j * n + i] = 0.0;
                z[i * n + j] = 0.0;
            }
        } else {
            d[i] = z[i * n + i];
        }
    }
}

/// Eigenvalues of the tridiagonal matrix (`d`, `e`) into `d` by the implicit QL method; with `vectors`, the
/// rotations are applied to the columns of `z` (tqli).
#[allow(clippy::many_single_char_names)]
fn ql_implicit(z: &mut [f64], n: usize, d: &mut [f64], e: &mut [f64], vectors: bool) -> Result<(), ()> {
    const MAX_ITERATIONS: usize = 30;
    for i in 1..n {
        e[i - 1] = e[i];
    }
    e[n - 1] = 0.0;
    for l in 0..n {
        let mut iterations = 0;
        loop {
            // The first negligible sub-diagonal entry from l on.
            let mut m = l;
            while m + 1 < n {
                let dd = d[m].abs() + d[m + 1].abs();
                if e[m].abs() <= f64::EPSILON * dd {
                    break;
                }
                m += 1;
            }
            if m == l {
                break;
            }
            iterations += 1;
            if iterations > MAX_ITERATIONS {
                return Err(());
            }
            let mut g = (d[l + 1] - d[l]) / (2.0 * e[l]);
            let mut r = g.hypot(1.0);
            g = d[m] - d[l] + e[l] / (g + r.copysign(g));
            let (mut s, mut c, mut p) = (1.0, 1.0, 0.0);
            let mut underflow = false;
            for i in (l..m).rev() {
                let f = s * e[i];
                let b = c * e[i];
                r = f.hypot(g);
                e[i + 1] = r;
                if r == 0.0 {
                    d[i + 1] -= p;
                    e[m] = 0.0;
                    underflow = true;
                    break;
                }
                s = f / r;
                c = g / r;
                g = d[i + 1] - p;
                r = (d[i] - g) * s + 2.0 * c * b;
                p = s * r;
                d[i + 1] = g + p;
                g = c * r - b;
                if vectors {
                    for k in 0..n {
                        let f = z[k * n + i + 1];
                        z[k * n + i + 1] = s * z[k * n + i] + c * f;
                        z[k * n + i] = c * z[k * n + i] - s * f;
                    }
                }
            }
            if underflow {
                continue;
            }
            d[l] -= p;
            e[l] = g;
            e[m] = 0.0;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::*;
    use crate::metric_rng;

    fn random_symmetric(n: usize, seed: u64) -> Matrix {
        let mut rng = metric_rng(seed);
        let a: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        Matrix::from_fn(n, |i, j| a[i * n + j] + a[j * n + i])
    }

    #[test]
    fn a_decomposition_rebuilds_its_matrix_with_orthonormal_vectors() {
        for (n, seed) in [(1, 0), (2, 1), (3, 2), (17, 3), (64, 4)] {
            let a = random_symmetric(n, seed);
            let (values, v) = eigen(&a).unwrap();
            assert!(values.windows(2).all(|w| w[0] <= w[1]), "ascending");
            // Vᵀ V = I and V diag(λ) Vᵀ = A.
            let vtv = v.transpose_mul(&v);
            let scaled = Matrix::from_fn(n, |i, j| v.at(i, j) * values[j]);
            let rebuilt = scaled.mul(&Matrix::from_fn(n, |i, j| v.at(j, i)));
            for i in 0..n {
                for j in 0..n {
                    let id = if i == j { 1.0 } else { 0.0 };
                    assert!((vtv.at(i, j) - id).abs() < 1e-12, "n {n}: VᵀV[{i},{j}] = {}", vtv.at(i, j));
                    assert!((rebuilt.at(i, j) - a.at(i, j)).abs() < 1e-12, "n {n}: A[{i},{j}]");
                }
            }
            let alone = eigenvalues(&a).unwrap();
            for (x, y) in alone.iter().zip(&values) {
                assert!((x - y).abs() < 1e-12 * (1.0 + y.abs()), "n {n}: {x} vs {y} without vectors");
            }
            assert!((values.iter().sum::<f64>() - a.trace()).abs() < 1e-10, "n {n}: the trace is kept");
        }
    }

    #[test]
    fn known_spectra() {
        // [[2, 1], [1, 2]]: 1 and 3. A diagonal matrix: its diagonal, sorted. Zero: zeros.
        let close = |got: Vec<f64>, want: &[f64]| {
            assert_eq!(got.len(), want.len());
            assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-14), "{got:?} vs {want:?}");
        };
        close(eigenvalues(&Matrix::from_fn(2, |i, j| if i == j { 2.0 } else { 1.0 })).unwrap(), &[1.0, 3.0]);
        let diagonal = Matrix::from_fn(4, |i, j| if i == j { [3.0, -1.0, 7.0, 0.5][i] } else { 0.0 });
        assert_eq!(eigenvalues(&diagonal).unwrap(), [-1.0, 0.5, 3.0, 7.0]);
        assert_eq!(eigen(&Matrix::from_fn(3, |_, _| 0.0)).unwrap().0, [0.0; 3]);
        // The path graph's Laplacian on 5 nodes: 2 − 2 cos(kπ/5), k = 0..4.
        let path = Matrix::from_fn(5, |i, j| match (i, j) {
            _ if i == j => [1.0, 2.0, 2.0, 2.0, 1.0][i],
            _ if i.abs_diff(j) == 1 => -1.0,
            _ => 0.0,
        });
        let values = eigenvalues(&path).unwrap();
        for (k, v) in values.iter().enumerate() {
            let want = 2.0 - 2.0 * (k as f64 * std::f64::consts::PI / 5.0).cos();
            assert!((v - want).abs() < 1e-14, "{k}: {v} vs {want}");
        }
    }

    #[test]
    fn products_and_the_scatter_agree_with_their_definitions() {
        let (a, b) = (random_symmetric(5, 7), Matrix::from_fn(5, |i, j| (i * 5 + j) as f64 - 3.0));
        let ab = a.mul(&b);
        let atb = a.transpose_mul(&b);
        for i in 0..5 {
            for j in 0..5 {
                let want: f64 = (0..5).map(|k| a.at(i, k) * b.at(k, j)).sum();
                assert!((ab.at(i, j) - want).abs() < 1e-12);
                let want: f64 = (0..5).map(|k| a.at(k, i) * b.at(k, j)).sum();
                assert!((atb.at(i, j) - want).abs() < 1e-12);
            }
        }
        let rows = [1.0, 2.0, 0.0, -1.0, 3.0, 4.0];
        let s = scatter(&rows, 2);
        assert_eq!(s.into_vec(), [1.0 + 0.0 + 9.0, 2.0 + 0.0 + 12.0, 2.0 + 0.0 + 12.0, 4.0 + 1.0 + 16.0]);
    }
}
