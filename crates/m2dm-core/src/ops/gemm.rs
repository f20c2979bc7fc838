//! A matrix product against a right operand packed once: `x · W + b` for a constant weight `W`, the inference
//! path of a linear layer ([`super::frozen_weights`]).
//!
//! matrixmultiply, behind ndarray's `general_mat_mul`, packs both operands on every call: for the products of
//! sampling (49 token rows against a `512 × 2048` weight) packing the weight costs a fifth of the product, on one
//! thread while the others wait, and its 8 × 8 kernel computes the 49th row as a full tile of 8. Here the weight is
//! packed once into panels of [`NR`] columns ([`PackedWeight`]), the rows of `x` are read where they are, and the
//! tiles are [`MR`] rows (or fewer, at the edge) by [`NR`] columns, the bias added as the tile is written.
//!
//! Each output element is a sum over `k` in order, `((x_0 w_0 + x_1 w_1) + x_2 w_2) + …`, in slices of [`DEPTH`]
//! added one after another, with fused multiply-adds where the CPU has them: the result of a row does not depend on
//! the other rows or the number of threads.

use std::mem::MaybeUninit;

use ndarray::parallel::prelude::*;
use ndarray::{Array2, ArrayView2, ArrayViewMut2, Axis};
use rayon::prelude::ParallelSliceMut;

/// Rows of a tile.
pub(crate) const MR: usize = 6;
/// Columns of a tile and of a packed panel: two AVX registers of f32.
pub(crate) const NR: usize = 16;
/// Rows of `x` in one block of the product (16 tiles).
const ROW_BLOCK: usize = 96;

/// A `[k, n]` matrix in panels of [`NR`] columns: panel `p` holds, for each `k`, the columns `p·NR..(p+1)·NR`
/// (zero past `n`), one panel after another.
#[derive(Debug)]
pub(crate) struct PackedWeight {
    k: usize,
    n: usize,
    panels: Vec<f32>,
}

impl PackedWeight {
    /// `w` `[k, n]`, with any strides, packed.
    pub(crate) fn new(w: &ArrayView2<'_, f32>) -> Self {
        let (k, n) = w.dim();
        let count = n.div_ceil(NR);
        let mut panels = vec![0.0f32; count * k * NR];
        if k == 0 {
            return Self { k, n, panels };
        }
        // A row-major weight (a layer's, as burn stores it) copies slices of its rows; any other layout goes
        // element by element.
        let row_major = w.as_slice();
        panels.par_chunks_mut(k * NR).enumerate().for_each(|(p, panel)| {
            let (start, end) = (p * NR, ((p + 1) * NR).min(n));
            if let Some(data) = row_major {
                for (row, out) in data.chunks_exact(n).zip(panel.chunks_exact_mut(NR)) {
                    out[..end - start].copy_from_slice(&row[start..end]);
                }
            } else {
                for (row, out) in w.rows().into_iter().zip(panel.chunks_exact_mut(NR)) {
                    for (o, &v) in out.iter_mut().zip(row.slice(ndarray::s![start..end]).iter()) {
                        *o = v;
                    }
                }
            }
        });
        Self { k, n, panels }
    }

    fn panel(&self, p: usize) -> &[f32] {
        &self.panels[p * self.k * NR..(p + 1) * self.k * NR]
    }
}

/// `x · w + bias` for `x` `[m, k]` whose rows are contiguous (any row stride), `[m, n]`; `bias` has `n` values.
/// Blocks of [`ROW_BLOCK`] rows by chunks of whole panels run in parallel; each goes through `k` in steps of
/// [`DEPTH`], so that its rows' slice of `x` stays in the core's cache and one panel's slice in the nearest.
///
/// # Panics
///
/// If the inner dimensions or the bias length differ, or a row of `x` is not contiguous.
pub(crate) fn product(x: &ArrayView2<'_, f32>, w: &PackedWeight, bias: Option<&[f32]>) -> Array2<f32> {
    let (m, k) = x.dim();
    assert_eq!(k, w.k, "packed product: x has {k} columns, the weight {} rows", w.k);
    if let Some(bias) = bias {
        assert_eq!(bias.len(), w.n, "packed product: {} bias values for {} columns", bias.len(), w.n);
    }
    assert!(k == 0 || m == 0 || x.ncols() == 1 || x.strides()[1] == 1, "packed product: rows of x are not contiguous");
    let rows: Vec<&[f32]> = x.rows().into_iter().map(|r| r.to_slice().expect("contiguous rows")).collect();
    if m == 0 || w.n == 0 {
        return Array2::zeros((m, w.n));
    }
    // Not cleared first: clearing is a serial pass over the output (1.6 MB for the denoiser's logits) while the
    // other threads wait, and `block` writes every element before it adds to it.
    let mut out = Array2::<f32>::uninit((m, w.n));
    let panels = w.n.div_ceil(NR);
    let row_blocks = m.div_ceil(ROW_BLOCK);
    // Enough pieces for the threads to share (four each), and none wider than MAX_PANELS panels.
    let chunks = (rayon::current_num_threads() * 4).div_ceil(row_blocks).max(panels.div_ceil(MAX_PANELS)).min(panels);
    let chunk_panels = panels.div_ceil(chunks);
    let rows = &rows;
    out.axis_chunks_iter_mut(Axis(0), ROW_BLOCK).into_par_iter().enumerate().for_each(|(r, mut row_block)| {
        let block_rows = &rows[r * ROW_BLOCK..r * ROW_BLOCK + row_block.nrows()];
        row_block.axis_chunks_iter_mut(Axis(1), chunk_panels * NR).into_par_iter().enumerate().for_each(
            |(c, mut piece)| {
                let first = c * chunk_panels;
                let count = piece.ncols().div_ceil(NR);
                block(block_rows, w, first..first + count, bias, &mut piece);
            },
        );
    });
    #[allow(unsafe_code)]
    // SAFETY: the row blocks cover the rows of `out` and their pieces its columns, and `block` writes each element
    // of its piece in its first slice of `k` (for `k = 0`, the one slice, with an empty panel: zeros or the bias).
    unsafe {
        out.assume_init()
    }
}

/// Depth of `k` a block goes through at a time: a panel's slice is `DEPTH × NR` floats (16 KiB).
const DEPTH: usize = 256;
/// Panels in one piece at most: `DEPTH` of them span 256 KiB of the weight.
const MAX_PANELS: usize = 16;

/// The product of `rows` and the panels `panels`, into `out` (those rows and columns).
fn block(
    rows: &[&[f32]],
    w: &PackedWeight,
    panels: std::ops::Range<usize>,
    bias: Option<&[f32]>,
    out: &mut ArrayViewMut2<'_, MaybeUninit<f32>>,
) {
    let first = panels.start;
    for k0 in (0..w.k.max(1)).step_by(DEPTH) {
        let k1 = (k0 + DEPTH).min(w.k);
        for p in panels.clone() {
            let panel = &w.panel(p)[k0 * NR..k1 * NR];
            let (col0, width) = ((p - first) * NR, NR.min(w.n - p * NR));
            let bias = bias.map(|b| &b[p * NR..p * NR + width]);
            for (tile, r) in rows.chunks(MR).zip((0..).step_by(MR)) {
                let mut slices: [&[f32]; MR] = [&[]; MR];
                for (slice, row) in slices.iter_mut().zip(tile) {
                    *slice = &row[k0..k1];
                }
                let acc = tile_product(&slices[..tile.len()], panel);
                for (i, values) in acc.iter().enumerate().take(tile.len()) {
                    let mut row = out.row_mut(r + i);
                    let dest = &mut row.as_slice_mut().expect("a row of a row-major block")[col0..col0 + width];
                    // The first slice of k writes (with the bias), each later one adds to what is there.
                    if k0 > 0 {
                        #[allow(unsafe_code)]
                        // SAFETY: the slice at k0 = 0 wrote this tile's elements, and only this call writes them.
                        dest.iter_mut().zip(values).for_each(|(d, v)| unsafe { *d.assume_init_mut() += v });
                    } else if let Some(b) = bias {
                        dest.iter_mut().zip(values).zip(b).for_each(|((d, v), b)| {
                            d.write(v + b);
                        });
                    } else {
                        dest.iter_mut().zip(values).for_each(|(d, &v)| {
                            d.write(v);
                        });
                    }
                }
            }
        }
    }
}

/// One tile: the rows `rows` (at most [`MR`]) times one packed panel, `[MR][NR]` (rows past `rows.len()` zero).
fn tile_product(rows: &[&[f32]], panel: &[f32]) -> [[f32; NR]; MR] {
    #[cfg(target_arch = "x86_64")]
    if fma() {
        #[allow(unsafe_code)]
        // SAFETY: `tile_fma` only needs the CPU to have AVX2 and FMA, which `fma()` has just detected.
        return unsafe { tile_fma(rows, panel) };
    }
    tile_portable(rows, panel)
}

/// Whether the CPU has AVX2 and FMA (detected once; `is_x86_feature_detected!` caches it).
#[cfg(target_arch = "x86_64")]
fn fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn tile_fma(rows: &[&[f32]], panel: &[f32]) -> [[f32; NR]; MR] {
    dispatch::<true>(rows, panel)
}

fn tile_portable(rows: &[&[f32]], panel: &[f32]) -> [[f32; NR]; MR] {
    // aarch64 has fused multiply-adds in its base instruction set.
    dispatch::<{ cfg!(target_arch = "aarch64") }>(rows, panel)
}

#[inline(always)]
fn dispatch<const FMA: bool>(rows: &[&[f32]], panel: &[f32]) -> [[f32; NR]; MR] {
    let mut out = [[0.0f32; NR]; MR];
    match rows.len() {
        6 => out = tile::<6, FMA>(rows, panel),
        5 => out[..5].copy_from_slice(&tile::<5, FMA>(rows, panel)),
        4 => out[..4].copy_from_slice(&tile::<4, FMA>(rows, panel)),
        3 => out[..3].copy_from_slice(&tile::<3, FMA>(rows, panel)),
        2 => out[..2].copy_from_slice(&tile::<2, FMA>(rows, panel)),
        1 => out[..1].copy_from_slice(&tile::<1, FMA>(rows, panel)),
        n => unreachable!("a tile has 1 to {MR} rows, not {n}"),
    }
    out
}

/// `R` rows times a panel: for each `k`, each row's `x[k]` times the panel's `NR` values at `k`, summed in order.
#[inline(always)]
fn tile<const R: usize, const FMA: bool>(rows: &[&[f32]], panel: &[f32]) -> [[f32; NR]; R] {
    let k = panel.len() / NR;
    let rows: [&[f32]; R] = std::array::from_fn(|i| &rows[i][..k]);
    let mut acc = [[0.0f32; NR]; R];
    for (kk, b) in panel.chunks_exact(NR).enumerate() {
        for i in 0..R {
            let x = rows[i][kk];
            for j in 0..NR {
                acc[i][j] = if FMA { x.mul_add(b[j], acc[i][j]) } else { acc[i][j] + x * b[j] };
            }
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, ShapeBuilder};

    fn matrix(rows: usize, cols: usize, seed: u32) -> Array2<f32> {
        let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        Array2::from_shape_fn((rows, cols), |_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state % 2001) as f32 / 1000.0 - 1.0
        })
    }

    /// The product in f64, as a reference.
    fn reference(x: &Array2<f32>, w: &Array2<f32>, bias: Option<&[f32]>) -> Array2<f64> {
        let (m, n) = (x.nrows(), w.ncols());
        Array2::from_shape_fn((m, n), |(i, j)| {
            let dot: f64 = (0..x.ncols()).map(|l| f64::from(x[[i, l]]) * f64::from(w[[l, j]])).sum();
            dot + bias.map_or(0.0, |b| f64::from(b[j]))
        })
    }

    fn assert_close(ours: &Array2<f32>, expected: &Array2<f64>, k: usize) {
        assert_eq!(ours.dim(), expected.dim());
        let tolerance = 1e-6 * (k as f64).max(1.0) * 4.0;
        for ((i, j), &v) in ours.indexed_iter() {
            let e = expected[[i, j]];
            assert!((f64::from(v) - e).abs() <= tolerance, "element ({i}, {j}): {v} vs {e}");
        }
    }

    /// Every edge: rows not a multiple of the tile's, columns not a multiple of a panel's, one row, one column, no
    /// depth, several row blocks, slices of `k` and pieces of panels, with and without a bias.
    #[test]
    fn products_of_every_shape_match_the_reference() {
        for &(m, k, n) in &[
            (1, 1, 1),
            (1, 7, 3),
            (3, 5, 16),
            (5, 9, 17),
            (49, 64, 33),
            (130, 40, 70),
            (7, 300, 1),
            (2, 0, 5),
            (200, 600, 290),
        ] {
            let x = matrix(m, k, 1);
            let w = matrix(k, n, 2);
            let bias: Vec<f32> = (0..n).map(|j| j as f32 * 0.25 - 1.0).collect();
            let packed = PackedWeight::new(&w.view());
            assert_eq!((packed.k, packed.n, packed.panels.len()), (k, n, n.div_ceil(NR) * k * NR));
            assert_close(&product(&x.view(), &packed, None), &reference(&x, &w, None), k);
            assert_close(&product(&x.view(), &packed, Some(&bias)), &reference(&x, &w, Some(&bias)), k);
        }
    }

    /// A weight in column-major order (a transposed view) packs to the same panels, and rows of `x` with a row
    /// stride longer than their length (a column slice) are read in place.
    #[test]
    fn strided_operands_give_the_same_product() {
        let w = matrix(20, 21, 3);
        let w_cols = Array2::from_shape_vec((20, 21).f(), w.t().iter().copied().collect()).expect("420 values");
        assert_eq!(w_cols, w);
        let (a, b) = (PackedWeight::new(&w.view()), PackedWeight::new(&w_cols.view()));
        assert_eq!(a.panels, b.panels);
        let w_wide = matrix(40, 21, 9);
        let mut w_wide = w_wide.clone();
        w_wide.slice_mut(ndarray::s![..;2, ..]).assign(&w);
        let every_other = w_wide.slice(ndarray::s![..;2, ..]); // neither row- nor column-major
        assert!(every_other.as_slice().is_none() && every_other.t().as_slice().is_none());
        assert_eq!(PackedWeight::new(&every_other).panels, a.panels);
        let wide = matrix(9, 30, 4);
        let x = wide.slice(ndarray::s![.., 5..25]);
        let expected = reference(&x.to_owned(), &w, None);
        assert_close(&product(&x, &a, None), &expected, 20);
    }

    /// A row's values are the same whatever rows it is computed with (the sampler's requests do not see each
    /// other's batch).
    #[test]
    fn a_rows_result_does_not_depend_on_the_other_rows() {
        let (x, w) = (matrix(70, 50, 5), matrix(50, 40, 6));
        let packed = PackedWeight::new(&w.view());
        let all = product(&x.view(), &packed, None);
        for i in [0, 3, 4, 63, 64, 69] {
            let alone = product(&x.slice(ndarray::s![i..i + 1, ..]), &packed, None);
            assert_eq!(alone.row(0), all.row(i), "row {i}");
        }
    }

    #[test]
    #[should_panic(expected = "x has 3 columns, the weight 4 rows")]
    fn mismatched_operands_panic() {
        let packed = PackedWeight::new(&matrix(4, 2, 7).view());
        let _ = product(&matrix(2, 3, 8).view(), &packed, None);
    }
}
