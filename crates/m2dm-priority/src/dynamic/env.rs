//! The masking environment of the dynamic assessment: a token sequence, the positions masked so far, and the
//! reconstruction error of the partly masked sequence under the VQ decoder.
//!
//! # Reconstruction error
//!
//! For a sequence `x` of `L` codes and a mask `m` (true = masked), the decoder receives the code vector of every
//! unmasked position and the *neutral latent* `n` at every masked one ([`VqErrorModel`]: the mean of the code
//! vectors the decoder receives, weighted by code usage on the training set; uniform over the codebook when no
//! usage is given). The error `E(m)` is the mean squared difference, over the `L·r` frames and `D` features
//! (normalised feature space), between that decoding and the decoding of the unmasked sequence. So `E(∅) = 0`,
//! and `E(all)` is the same whatever the order.
//!
//! # Episodes and the cumulative error
//!
//! An episode masks the `L` positions one at a time, in some order; `E_t` is the error after `t` positions are
//! masked. The reward of step `t` is `−(E_t − E_{t−1})`, minus the increase of error. The objective is a low
//! **cumulative error** `Σ_{t=1..L} E_t` over the episode, the area under the error curve: since every increase
//! persists until the end, it is `Σ_t (L − t + 1)·(E_t − E_{t−1})`, each reward counted once per step it lasts (the
//! plain sum of rewards telescopes to `−E_L`, which does not depend on the order at all).
//!
//! The baselines: a random order ([`random_order`]) and the greedy one-step lookahead ([`greedy_orders`]), which
//! masks whichever remaining position raises the error least (ties: the lowest position).

use burn::tensor::backend::Backend;
use burn::tensor::{Int, Tensor, TensorData};
use m2dm_vq::VqVae;
use rand::Rng;
use rand::seq::SliceRandom;

use crate::Error;

/// Masks of one token sequence whose reconstruction errors are wanted.
#[derive(Debug, Clone)]
pub struct MaskGroup<'a> {
    /// The code ids of the sequence (`0..K`).
    pub tokens: &'a [usize],
    /// Masks of the sequence, each of `tokens.len()` entries (true = masked).
    pub masks: Vec<Vec<bool>>,
}

/// Something that scores partly masked token sequences: the VQ decoder ([`VqErrorModel`]), or a toy in tests.
pub trait ErrorModel {
    /// The reconstruction error `E(m)` of every mask of every group (same nesting as the input).
    ///
    /// # Errors
    ///
    /// [`Error::Episode`] for a mask whose length is not its sequence's, and what decoding reports.
    fn errors(&self, groups: &[MaskGroup<'_>]) -> Result<Vec<Vec<f64>>, Error>;
}

fn check_groups(groups: &[MaskGroup<'_>]) -> Result<(), Error> {
    for (g, group) in groups.iter().enumerate() {
        if group.tokens.is_empty() {
            return Err(Error::Episode(format!("sequence {g} has no tokens")));
        }
        if let Some((i, m)) = group.masks.iter().enumerate().find(|(_, m)| m.len() != group.tokens.len()) {
            return Err(Error::Episode(format!(
                "mask {i} of sequence {g} has {} entries for {} tokens",
                m.len(),
                group.tokens.len()
            )));
        }
    }
    Ok(())
}

/// The VQ decoder as an [`ErrorModel`] (see the [module docs](self) for the error and the neutral latent).
#[derive(Debug)]
pub struct VqErrorModel<B: Backend> {
    model: VqVae<B>,
    /// `[K, d]` row-major: what the decoder receives for each code.
    codes: Vec<f32>,
    neutral: Vec<f32>,
    device: B::Device,
    max_rows: usize,
}

impl<B: Backend> VqErrorModel<B> {
    /// The decoder of `model`, with the neutral latent weighted by `usage` (occurrences of each code in the
    /// training tokens; `None` or all zero: the plain mean of the codebook).
    ///
    /// # Errors
    ///
    /// [`Error::Episode`] when `usage` does not hold one count per code.
    pub fn new(model: VqVae<B>, usage: Option<&[u64]>, device: &B::Device) -> Result<Self, Error> {
        let (k, d) = (model.codebook_size(), model.code_dim());
        let codes: Vec<f32> = model.code_vectors().into_data().iter::<f32>().collect();
        let weights: Vec<f64> = match usage {
            Some(u) if u.len() != k => {
                return Err(Error::Episode(format!("{} usage counts for a codebook of {k} codes", u.len())));
            }
            Some(u) if u.iter().any(|&c| c > 0) => u.iter().map(|&c| c as f64).collect(),
            _ => vec![1.0; k],
        };
        let total: f64 = weights.iter().sum();
        let mut neutral = vec![0.0f64; d];
        for (row, &w) in codes.chunks(d).zip(&weights) {
            for (n, &c) in neutral.iter_mut().zip(row) {
                *n += w * f64::from(c) / total;
            }
        }
        let neutral = neutral.into_iter().map(|v| v as f32).collect();
        Ok(Self { model, codes, neutral, device: device.clone(), max_rows: 256 })
    }

    /// The neutral latent the decoder receives at masked positions, `d` values.
    pub fn neutral(&self) -> &[f32] {
        &self.neutral
    }

    /// The decoder decodes at most this many sequences at once (default 256).
    pub fn with_max_rows(mut self, max_rows: usize) -> Self {
        self.max_rows = max_rows.max(1);
        self
    }

    /// Errors of a chunk of whole groups, decoded as one batch.
    fn chunk_errors(&self, groups: &[MaskGroup<'_>]) -> Result<Vec<Vec<f64>>, Error> {
        let (k, d) = (self.model.codebook_size(), self.model.code_dim());
        let width = groups.iter().map(|g| g.tokens.len()).max().unwrap_or(0);
        let rows: usize = groups.iter().map(|g| g.masks.len() + 1).sum();
        let mut values = vec![0.0f32; rows * width * d];
        let mut lengths = Vec::with_capacity(rows);
        let mut reference = Vec::with_capacity(rows);
        let mut row = 0;
        for (g, group) in groups.iter().enumerate() {
            if let Some((position, &id)) = group.tokens.iter().enumerate().find(|&(_, &id)| id >= k) {
                return Err(Error::IdOutOfRange { sequence: g, position, id, codebook_size: k });
            }
            let first = row;
            let unmasked = vec![false; group.tokens.len()];
            for mask in std::iter::once(&unmasked).chain(&group.masks) {
                for (p, (&id, &masked)) in group.tokens.iter().zip(mask).enumerate() {
                    let at = (row * width + p) * d;
                    let source = if masked { &self.neutral[..] } else { &self.codes[id * d..(id + 1) * d] };
                    values[at..at + d].copy_from_slice(source);
                }
                lengths.push(group.tokens.len());
                reference.push(first as i64);
                row += 1;
            }
        }
        let codes = Tensor::<B, 3>::from_data(TensorData::new(values, [rows, width, d]), &self.device);
        let decoded = self.model.decode_codes(codes, &lengths)?; // [rows, width·r, D], zero past each length
        let index = Tensor::<B, 1, Int>::from_data(TensorData::new(reference, [rows]), &self.device);
        let diff = decoded.clone() - decoded.select(0, index);
        let sums: Vec<f32> = diff.square().sum_dim(2).sum_dim(1).into_data().iter::<f32>().collect(); // [rows]
        let per_frame = (self.model.rate() * self.model.feature_dim()) as f64;
        let mut out = Vec::with_capacity(groups.len());
        let mut row = 0;
        for group in groups {
            row += 1; // the reference
            let n = group.tokens.len() as f64 * per_frame;
            out.push((0..group.masks.len()).map(|i| f64::from(sums[row + i]) / n).collect());
            row += group.masks.len();
        }
        Ok(out)
    }
}

impl<B: Backend> ErrorModel for VqErrorModel<B> {
    fn errors(&self, groups: &[MaskGroup<'_>]) -> Result<Vec<Vec<f64>>, Error> {
        check_groups(groups)?;
        let mut out = Vec::with_capacity(groups.len());
        let mut start = 0;
        while start < groups.len() {
            let mut end = start;
            let mut rows = 0;
            while end < groups.len() && (end == start || rows + groups[end].masks.len() < self.max_rows) {
                rows += groups[end].masks.len() + 1;
                end += 1;
            }
            out.extend(self.chunk_errors(&groups[start..end])?);
            start = end;
        }
        Ok(out)
    }
}

/// Checks that `order` is a permutation of `0..len`.
///
/// # Errors
///
/// [`Error::Episode`] naming the problem.
pub fn check_order(order: &[usize], len: usize) -> Result<(), Error> {
    if order.len() != len {
        return Err(Error::Episode(format!("an order of {} positions for {len} tokens", order.len())));
    }
    let mut seen = vec![false; len];
    for &p in order {
        match seen.get_mut(p) {
            Some(s) if !*s => *s = true,
            _ => return Err(Error::Episode(format!("position {p} is out of range or masked twice"))),
        }
    }
    Ok(())
}

/// The errors `E_1..E_L` of masking each sequence in its order (`orders[i]` a permutation of the positions of
/// `sequences[i]`), one decoding batch for all.
///
/// # Errors
///
/// [`Error::Episode`] for an order that is not a permutation, and what the model reports.
pub fn order_errors<E: ErrorModel + ?Sized>(
    model: &E,
    sequences: &[&[usize]],
    orders: &[Vec<usize>],
) -> Result<Vec<Vec<f64>>, Error> {
    if sequences.len() != orders.len() {
        return Err(Error::Episode(format!("{} orders for {} sequences", orders.len(), sequences.len())));
    }
    let mut groups = Vec::with_capacity(sequences.len());
    for (&tokens, order) in sequences.iter().zip(orders) {
        check_order(order, tokens.len())?;
        let mut mask = vec![false; tokens.len()];
        let masks = order
            .iter()
            .map(|&p| {
                mask[p] = true;
                mask.clone()
            })
            .collect();
        groups.push(MaskGroup { tokens, masks });
    }
    model.errors(&groups)
}

/// The cumulative error `Σ_t E_t` of an episode's errors.
pub fn cumulative_error(errors: &[f64]) -> f64 {
    errors.iter().sum()
}

/// The cumulative error divided by `L · E_L`, the error of a whole episode with the final error reached at once
/// (so that sequences of different lengths and scales weigh the same); 0 when the final error is 0.
pub fn normalised_cumulative_error(errors: &[f64]) -> f64 {
    match errors.last() {
        Some(&last) if last > 0.0 => cumulative_error(errors) / (errors.len() as f64 * last),
        _ => 0.0,
    }
}

/// A uniformly random order of `len` positions.
pub fn random_order(len: usize, rng: &mut impl Rng) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    order.shuffle(rng);
    order
}

/// A masking order and the errors `E_1..E_L` along it.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The positions, in the order they are masked.
    pub order: Vec<usize>,
    /// The error after each step.
    pub errors: Vec<f64>,
}

/// The greedy one-step-lookahead order of each sequence, with its errors `E_1..E_L`: at every step, the remaining
/// position whose masking gives the lowest error (ties: the lowest position). All sequences advance together, one
/// decoding batch per step.
///
/// # Errors
///
/// What the model reports.
pub fn greedy_orders<E: ErrorModel + ?Sized>(model: &E, sequences: &[&[usize]]) -> Result<Vec<Episode>, Error> {
    let mut masks: Vec<Vec<bool>> = sequences.iter().map(|s| vec![false; s.len()]).collect();
    let mut out: Vec<Episode> = sequences.iter().map(|_| Episode { order: Vec::new(), errors: Vec::new() }).collect();
    let longest = sequences.iter().map(|s| s.len()).max().unwrap_or(0);
    for t in 0..longest {
        let active: Vec<usize> = (0..sequences.len()).filter(|&i| sequences[i].len() > t).collect();
        let mut candidates = Vec::with_capacity(active.len());
        let mut groups = Vec::with_capacity(active.len());
        for &i in &active {
            let remaining: Vec<usize> = (0..sequences[i].len()).filter(|&p| !masks[i][p]).collect();
            let group_masks = remaining
                .iter()
                .map(|&p| {
                    let mut m = masks[i].clone();
                    m[p] = true;
                    m
                })
                .collect();
            groups.push(MaskGroup { tokens: sequences[i], masks: group_masks });
            candidates.push(remaining);
        }
        let errors = model.errors(&groups)?;
        for ((&i, remaining), errors) in active.iter().zip(&candidates).zip(errors) {
            let mut best = 0;
            for (c, &e) in errors.iter().enumerate() {
                if e < errors[best] {
                    best = c;
                }
            }
            let p = remaining[best];
            masks[i][p] = true;
            out[i].order.push(p);
            out[i].errors.push(errors[best]);
        }
    }
    Ok(out)
}

/// Cuts sequences into pieces of at most `max_tokens` tokens, each sequence into `⌈n / max_tokens⌉` consecutive
/// pieces of nearly equal length (a sequence of 20 tokens with `max_tokens = 16` gives two of 10), so that every
/// token of the set is in exactly one piece. Empty sequences give nothing.
pub fn chunk_sequences<S: AsRef<[usize]>>(sequences: &[S], max_tokens: usize) -> Vec<Vec<usize>> {
    let max_tokens = max_tokens.max(1);
    let mut out = Vec::new();
    for seq in sequences {
        let seq = seq.as_ref();
        let pieces = seq.len().div_ceil(max_tokens);
        let mut start = 0;
        for i in 0..pieces {
            let end = seq.len() * (i + 1) / pieces;
            out.push(seq[start..end].to_vec());
            start = end;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A toy with interactions: the error of a mask is an arbitrary (seeded) table over the masks of one sequence
    /// of 4 tokens, 0 for the empty mask.
    struct Table(Vec<f64>);

    impl Table {
        fn index(mask: &[bool]) -> usize {
            mask.iter().enumerate().filter(|(_, m)| **m).map(|(p, _)| 1 << p).sum()
        }
    }

    impl ErrorModel for Table {
        fn errors(&self, groups: &[MaskGroup<'_>]) -> Result<Vec<Vec<f64>>, Error> {
            Ok(groups.iter().map(|g| g.masks.iter().map(|m| self.0[Self::index(m)]).collect()).collect())
        }
    }

    fn table(seed: u64) -> Table {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut values: Vec<f64> = (0..16).map(|_| rng.random::<f64>()).collect();
        values[0] = 0.0;
        Table(values)
    }

    #[test]
    fn greedy_takes_the_lowest_error_at_every_step() {
        for seed in 0..20 {
            let model = table(seed);
            let tokens = [0usize, 1, 2, 3];
            let Episode { order, errors } = greedy_orders(&model, &[&tokens]).unwrap().remove(0);
            // By hand: from the masks so far, try every remaining position.
            let mut mask = [false; 4];
            let mut expected = Vec::new();
            for _ in 0..4 {
                let (p, e) = (0..4)
                    .filter(|&p| !mask[p])
                    .map(|p| {
                        let mut m = mask;
                        m[p] = true;
                        (p, model.0[Table::index(&m)])
                    })
                    .fold((usize::MAX, f64::INFINITY), |best, c| if c.1 < best.1 { c } else { best });
                mask[p] = true;
                expected.push((p, e));
            }
            assert_eq!(order, expected.iter().map(|c| c.0).collect::<Vec<_>>(), "seed {seed}");
            assert_eq!(errors, expected.iter().map(|c| c.1).collect::<Vec<_>>(), "seed {seed}");
            // The errors of the greedy order, replayed, are the same.
            assert_eq!(order_errors(&model, &[&tokens], std::slice::from_ref(&order)).unwrap()[0], errors);
        }
    }

    #[test]
    fn greedy_breaks_ties_by_position_and_handles_sequences_of_different_lengths() {
        struct Count;
        impl ErrorModel for Count {
            fn errors(&self, groups: &[MaskGroup<'_>]) -> Result<Vec<Vec<f64>>, Error> {
                Ok(groups
                    .iter()
                    .map(|g| g.masks.iter().map(|m| m.iter().filter(|x| **x).count() as f64).collect())
                    .collect())
            }
        }
        let (a, b) = ([5usize, 5, 5], [7usize]);
        let out = greedy_orders(&Count, &[&a, &b]).unwrap();
        assert_eq!(out[0], Episode { order: vec![0, 1, 2], errors: vec![1.0, 2.0, 3.0] });
        assert_eq!(out[1], Episode { order: vec![0], errors: vec![1.0] });
    }

    #[test]
    fn cumulative_errors_and_orders() {
        assert_eq!(cumulative_error(&[1.0, 2.0, 4.0]), 7.0);
        assert!((normalised_cumulative_error(&[1.0, 2.0, 4.0]) - 7.0 / 12.0).abs() < 1e-12);
        assert_eq!(normalised_cumulative_error(&[0.0, 0.0]), 0.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let order = random_order(10, &mut rng);
        assert!(check_order(&order, 10).is_ok());
        assert!(check_order(&[0, 0], 2).is_err() && check_order(&[0, 2], 2).is_err() && check_order(&[0], 2).is_err());
    }

    #[test]
    fn chunks_cover_every_token_once_with_balanced_lengths() {
        let seqs = vec![(0..20).collect::<Vec<usize>>(), (0..16).collect(), vec![], (0..33).collect()];
        let chunks = chunk_sequences(&seqs, 16);
        let lengths: Vec<usize> = chunks.iter().map(Vec::len).collect();
        assert_eq!(lengths, vec![10, 10, 16, 11, 11, 11]);
        assert_eq!(chunks[0], (0..10).collect::<Vec<_>>());
        assert_eq!(chunks[1], (10..20).collect::<Vec<_>>());
    }
}
