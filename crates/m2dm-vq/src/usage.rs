//! Codebook usage statistics (M2DM §3.1 and Fig. 6): how many codes a tokenisation uses, and how evenly.

use serde::Serialize;

use crate::Error;

/// Usage histogram of a codebook over a set of token ids, with the summaries the VQ-VAE reports.
///
/// The perplexity `exp(H)`, with `H = −Σ_k p_k ln p_k` the entropy (in nats) of the empirical code distribution
/// `p_k = count_k / total`, is the "effective number of codes": `K` when every code is used equally often, 1 when a
/// single code is used.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CodebookUsage {
    counts: Vec<u64>,
    total: u64,
}

impl CodebookUsage {
    /// Counts the ids of a tokenisation, for a codebook of `codebook_size` codes (`K`); valid ids are `0..K`.
    ///
    /// # Errors
    ///
    /// [`Error::IdOutOfRange`] for an id `≥ K` (naming its position), [`Error::NoTokens`] if `ids` is empty.
    pub fn from_ids<I>(ids: I, codebook_size: usize) -> Result<Self, Error>
    where
        I: IntoIterator<Item = usize>,
    {
        let mut counts = vec![0u64; codebook_size];
        let mut total = 0u64;
        for (position, id) in ids.into_iter().enumerate() {
            let count = counts.get_mut(id).ok_or(Error::IdOutOfRange { id, position, codebook_size })?;
            *count += 1;
            total += 1;
        }
        if total == 0 {
            return Err(Error::NoTokens);
        }
        Ok(Self { counts, total })
    }

    /// The usage of a histogram, indexed by code id (length `K`): the sum of the histograms of parts of a
    /// tokenisation (data-parallel workers) is the histogram of the whole.
    ///
    /// # Errors
    ///
    /// [`Error::NoTokens`] if every count is 0.
    pub fn from_counts(counts: Vec<u64>) -> Result<Self, Error> {
        let total = counts.iter().sum();
        if total == 0 {
            return Err(Error::NoTokens);
        }
        Ok(Self { counts, total })
    }

    /// The usage histogram: how often each code occurs, indexed by code id (length `K`).
    pub fn counts(&self) -> &[u64] {
        &self.counts
    }

    /// Number of codes `K` of the codebook.
    pub fn codebook_size(&self) -> usize {
        self.counts.len()
    }

    /// Number of token ids counted.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Number of codes that occur at least once.
    pub fn codes_used(&self) -> usize {
        self.counts.iter().filter(|&&c| c > 0).count()
    }

    /// Entropy `H = −Σ_k p_k ln p_k` of the code distribution, in nats.
    pub fn entropy(&self) -> f64 {
        let total = self.total as f64;
        self.counts
            .iter()
            .filter(|&&c| c > 0)
            .map(|&c| {
                let p = c as f64 / total;
                -p * p.ln()
            })
            .sum()
    }

    /// Perplexity `exp(H)`: the effective number of codes used, between 1 and [`codes_used`](Self::codes_used).
    pub fn perplexity(&self) -> f64 {
        self.entropy().exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_usage_has_perplexity_k() {
        let k = 16;
        let usage = CodebookUsage::from_ids((0..k * 5).map(|i| i % k), k).expect("valid ids");
        assert_eq!(usage.codes_used(), k);
        assert_eq!(usage.total(), 80);
        assert!((usage.perplexity() - k as f64).abs() < 1e-9, "{}", usage.perplexity());
    }

    #[test]
    fn single_code_has_perplexity_one() {
        let usage = CodebookUsage::from_ids([3usize; 10], 8).expect("valid ids");
        assert_eq!(usage.codes_used(), 1);
        assert_eq!(usage.counts(), &[0, 0, 0, 10, 0, 0, 0, 0]);
        assert_eq!(usage.perplexity(), 1.0);
    }

    #[test]
    fn skewed_usage_matches_hand_computed_entropy() {
        // p = (1/2, 1/4, 1/4): H = 1.5 ln 2, perplexity 2^1.5.
        let usage = CodebookUsage::from_ids([0usize, 0, 1, 2], 4).expect("valid ids");
        assert_eq!(usage.codes_used(), 3);
        assert!((usage.entropy() - 1.5 * 2f64.ln()).abs() < 1e-12);
        assert!((usage.perplexity() - 2f64.powf(1.5)).abs() < 1e-12);
    }

    #[test]
    fn out_of_range_and_empty_ids_are_errors() {
        let err = CodebookUsage::from_ids([0usize, 1, 4], 4);
        assert!(matches!(err, Err(Error::IdOutOfRange { id: 4, position: 2, codebook_size: 4 })));
        assert!(matches!(CodebookUsage::from_ids([], 4), Err(Error::NoTokens)));
    }
}
