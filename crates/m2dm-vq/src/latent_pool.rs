//! A pool of distinct encoder latents that new code vectors are drawn from: the codebook's data
//! initialisation ([`CodebookInit::Data`](crate::train::CodebookInit::Data)) and dead-code restarts.
//!
//! Codes drawn with repetition start as exact duplicates, and duplicates stay identical under the codebook
//! and commitment losses and under `L_orth` (only the nearest code of a tie gets a gradient), so they split
//! off at most one per step. The pool therefore keeps each latent once (by its bits) and draws without
//! replacement; only when it holds fewer distinct latents than codes asked for are the rest copies of pool
//! latents with a small uniform jitter, so that every drawn row is still distinct.

use std::collections::HashSet;

use burn::tensor::backend::Backend;
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::{Error, VqOutput};

/// Relative size of the jitter added to copies when the pool is short: this fraction of the latents' root
/// mean square, so copies sit near a real latent but are never equal to one.
const JITTER: f32 = 1e-2;

/// Distinct latent rows of width `dim`, in the order first seen.
#[derive(Debug)]
pub(crate) struct LatentPool {
    dim: usize,
    rows: Vec<f32>,
    seen: HashSet<Vec<u32>>,
}

impl LatentPool {
    pub(crate) fn new(dim: usize) -> Self {
        LatentPool { dim, rows: Vec::new(), seen: HashSet::new() }
    }

    /// Distinct rows held.
    pub(crate) fn len(&self) -> usize {
        self.rows.len() / self.dim.max(1)
    }

    /// Adds the latents of the valid tokens of `out` not already held.
    pub(crate) fn add<B: Backend>(&mut self, out: &VqOutput<B>) {
        let [_, tokens, d] = out.latents.dims();
        debug_assert_eq!(d, self.dim);
        let values: Vec<f32> = out.latents.clone().into_data().iter::<f32>().collect();
        self.add_values(&values, tokens, &out.token_lengths);
    }

    /// Adds the valid latents of `[batch, tokens, dim]` row-major `values`, `token_lengths[b]` of item `b`.
    pub(crate) fn add_values(&mut self, values: &[f32], tokens: usize, token_lengths: &[usize]) {
        let d = self.dim;
        for (b, &len) in token_lengths.iter().enumerate() {
            for t in 0..len.min(tokens) {
                self.add_row(&values[(b * tokens + t) * d..][..d]);
            }
        }
    }

    fn add_row(&mut self, row: &[f32]) {
        // -0.0 and 0.0 are the same latent; NaN rows are never code vectors.
        if row.iter().any(|v| !v.is_finite()) {
            return;
        }
        let key: Vec<u32> = row.iter().map(|&v| if v == 0.0 { 0 } else { v.to_bits() }).collect();
        if self.seen.insert(key) {
            self.rows.extend_from_slice(row);
        }
    }

    /// `n` distinct rows, `[n, dim]` row-major: a random choice without replacement from the pool, then (when
    /// the pool holds fewer than `n`) jittered copies of random pool rows.
    ///
    /// # Errors
    ///
    /// [`Error::Empty`] when the pool is empty.
    pub(crate) fn draw(&self, n: usize, rng: &mut ChaCha8Rng) -> Result<Vec<f32>, Error> {
        let (d, have) = (self.dim, self.len());
        if have == 0 {
            return Err(Error::Empty("no valid token to take code vectors from"));
        }
        let mut order: Vec<usize> = (0..have).collect();
        order.shuffle(rng);
        let mut out = Vec::with_capacity(n * d);
        for &i in order.iter().take(n) {
            out.extend_from_slice(&self.rows[i * d..][..d]);
        }
        if n > have {
            let rms = (self.rows.iter().map(|v| v * v).sum::<f32>() / self.rows.len() as f32).sqrt();
            let scale = (JITTER * rms).max(1e-6);
            for _ in have..n {
                let i = rng.random_range(0..have);
                out.extend(self.rows[i * d..][..d].iter().map(|&v| v + rng.random_range(-scale..scale)));
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    fn distinct(rows: &[f32], d: usize) -> usize {
        rows.chunks(d).map(|r| r.iter().map(|v| v.to_bits()).collect::<Vec<_>>()).collect::<HashSet<_>>().len()
    }

    #[test]
    fn keeps_each_latent_once_and_draws_without_replacement() {
        let mut pool = LatentPool::new(2);
        for row in [[1.0, 2.0], [1.0, 2.0], [3.0, 4.0], [0.0, 1.0], [-0.0, 1.0], [f32::NAN, 1.0], [5.0, 6.0]] {
            pool.add_row(&row);
        }
        assert_eq!(pool.len(), 4, "duplicates, a signed zero and a NaN row are not new latents");
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let drawn = pool.draw(4, &mut rng).unwrap();
        assert_eq!(distinct(&drawn, 2), 4);
        let mut sorted: Vec<[u32; 2]> = drawn.chunks(2).map(|r| [r[0].to_bits(), r[1].to_bits()]).collect();
        sorted.sort_unstable();
        let mut pool_rows: Vec<[u32; 2]> = pool.rows.chunks(2).map(|r| [r[0].to_bits(), r[1].to_bits()]).collect();
        pool_rows.sort_unstable();
        assert_eq!(sorted, pool_rows, "all four pool rows, each once");
    }

    #[test]
    fn a_short_pool_gives_jittered_distinct_copies_near_its_rows() {
        let mut pool = LatentPool::new(3);
        pool.add_row(&[1.0, 0.0, 0.0]);
        pool.add_row(&[0.0, 1.0, 0.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let drawn = pool.draw(50, &mut rng).unwrap();
        assert_eq!(drawn.len(), 150);
        assert_eq!(distinct(&drawn, 3), 50);
        for row in drawn.chunks(3) {
            let near = pool.rows.chunks(3).any(|p| p.iter().zip(row).all(|(a, b)| (a - b).abs() < 0.1));
            assert!(near, "{row:?} is not a small jitter of a pool row");
        }
        assert!(matches!(LatentPool::new(3).draw(1, &mut rng), Err(Error::Empty(_))));
    }
}
