//! Static priority assessment from code frequencies (M2DM §3.3, eq. 12; DESIGN.md §6).
//!
//! `p(k)` is the frequency of code `k` over the tokenised training set. A code's informativeness is its
//! self-information `−ln p(k)` by default: rare motions are the salient ones, as with words. Eq. 12's entropy term
//! `−p(k) ln p(k)` is the selectable alternative. Raw scores are then normalised to mean 1 over the token
//! occurrences, so the base of the logarithm does not matter.
//!
//! # Normalisation
//!
//! [`Normalisation::Code`] (the default, DESIGN.md §5) divides each code's raw score by the occurrence-weighted
//! mean over the whole training set. [`Normalisation::Sequence`] is eq. 11's per-sequence form,
//! `F(xᵢ) = N·H(xᵢ) / Σⱼ H(xⱼ)` over the `N` code tokens of one sequence, made a per-code table (which the
//! per-code schedule and its exact posterior need) by averaging it over each code's occurrences
//! ([`static_priorities_by_sequence`]). A code then scores high where it stands out within its own sequences,
//! not only in the training set as a whole. Since each sequence's tokens average 1, the occurrence-weighted mean
//! of the table is 1 too.
//!
//! # `[PAD]` and unseen codes
//!
//! - `[PAD]` carries no motion content, and its frequency measures clip lengths, not salience. It is left out of
//!   `p(k)` and of the normalisation and gets the fixed score 1, i.e. the base schedule. Since the codes average 1
//!   over code occurrences, the mean over all token occurrences, `[PAD]` included, is 1 as well.
//! - A code that never occurs has no frequency. Under self-information it counts as the rarest code seen, so it
//!   gets the largest score seen (`−ln p → ∞` as `p → 0`). Under the entropy term it gets the limit of the
//!   formula, `−p ln p → 0`: the lowest score possible.
//! - If a single code accounts for every occurrence, both measures give it 0 and nothing can be normalised; there
//!   is then nothing to prioritise, and every score is 1 (the base schedule).

use serde::{Deserialize, Serialize};

use crate::{Error, Priorities};

/// What a priority score measures: the informativeness of a code from its frequency `p` (the static assessment),
/// or how late the dynamic agent masks it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Measure {
    /// Self-information `−ln p`: rare codes are important (the default, DESIGN.md §6).
    #[default]
    SelfInformation,
    /// Eq. 12's entropy term `−p ln p`: a code's contribution to the entropy of the token distribution.
    EntropyTerm,
    /// The dynamic assessment's normalised mean masking step (see [`crate::dynamic`]): codes the agent masks late
    /// are important.
    MeanMaskingStep,
}

impl Measure {
    /// The raw (unnormalised) score of a code of frequency `p ∈ (0, 1]`; `None` for a measure that is not a
    /// function of the frequency ([`MeanMaskingStep`](Self::MeanMaskingStep)).
    pub fn raw_score(self, p: f64) -> Option<f64> {
        match self {
            Self::SelfInformation => Some(-p.ln()),
            Self::EntropyTerm => Some(-p * p.ln()),
            Self::MeanMaskingStep => None,
        }
    }

    /// The assessment a measure belongs to.
    pub fn method(self) -> Method {
        match self {
            Self::SelfInformation | Self::EntropyTerm => Method::Static,
            Self::MeanMaskingStep => Method::Dynamic,
        }
    }
}

/// How the priorities were assessed (paper §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Method {
    /// From the code frequencies of the tokenised training set ([`static_priorities`]).
    Static,
    /// From the masking order a reinforcement-learning agent learns against the VQ decoder ([`crate::dynamic`]).
    Dynamic,
}

/// How often each code and `[PAD]` occur in a set of token sequences.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CodeFrequencies {
    counts: Vec<u64>,
    pad_count: u64,
    code_total: u64,
}

impl CodeFrequencies {
    /// Counts the tokens of `sequences` for a codebook of `codebook_size` codes (`K`): ids `0..K` are codes, `K`
    /// is `[PAD]`.
    ///
    /// # Errors
    ///
    /// [`Error::EmptyCodebook`] if `K = 0`, [`Error::IdOutOfRange`] for an id above `K` (naming the sequence and
    /// position), [`Error::NoCodeTokens`] if no code token occurs (empty input, or only `[PAD]`).
    pub fn from_sequences<I, S>(sequences: I, codebook_size: usize) -> Result<Self, Error>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<[usize]>,
    {
        if codebook_size == 0 {
            return Err(Error::EmptyCodebook);
        }
        let mut counts = vec![0u64; codebook_size];
        let mut pad_count = 0u64;
        for (sequence, tokens) in sequences.into_iter().enumerate() {
            for (position, &id) in tokens.as_ref().iter().enumerate() {
                match counts.get_mut(id) {
                    Some(count) => *count += 1,
                    None if id == codebook_size => pad_count += 1,
                    None => return Err(Error::IdOutOfRange { sequence, position, id, codebook_size }),
                }
            }
        }
        let code_total = counts.iter().sum();
        if code_total == 0 {
            return Err(Error::NoCodeTokens { pad_tokens: pad_count });
        }
        Ok(Self { counts, pad_count, code_total })
    }

    /// Number of codes `K`.
    pub fn codebook_size(&self) -> usize {
        self.counts.len()
    }

    /// Occurrences of each code `0..K`.
    pub fn counts(&self) -> &[u64] {
        &self.counts
    }

    /// Occurrences of `[PAD]`.
    pub fn pad_count(&self) -> u64 {
        self.pad_count
    }

    /// Occurrences of all codes, `[PAD]` excluded (positive).
    pub fn code_total(&self) -> u64 {
        self.code_total
    }

    /// `p(k)`: the frequency of code `k` among code tokens (`[PAD]` excluded).
    ///
    /// # Panics
    ///
    /// If `k ≥ K`.
    pub fn probability(&self, k: usize) -> f64 {
        self.counts[k] as f64 / self.code_total as f64
    }
}

/// Static priorities of the codes of `frequencies` under `measure`: raw scores normalised so that
/// `Σ_k count_k F_k / Σ_k count_k = 1`, with `[PAD]` and unseen codes scored as the [module docs](self) say.
///
/// # Errors
///
/// [`Error::NotStatic`] for a measure that is not a function of the frequency.
pub fn static_priorities(frequencies: &CodeFrequencies, measure: Measure) -> Result<Priorities, Error> {
    if measure.method() != Method::Static {
        return Err(Error::NotStatic { measure });
    }
    let codebook_size = frequencies.codebook_size();
    let raw: Vec<Option<f64>> = (0..codebook_size)
        .map(|k| if frequencies.counts()[k] > 0 { measure.raw_score(frequencies.probability(k)) } else { None })
        .collect();
    let unseen = match measure {
        Measure::SelfInformation => raw.iter().flatten().copied().fold(0.0, f64::max),
        _ => 0.0,
    };
    // Occurrence-weighted mean over code tokens: Σ_k p(k)·raw_k (unseen codes have weight 0).
    let mean: f64 = raw.iter().enumerate().filter_map(|(k, r)| r.map(|r| frequencies.probability(k) * r)).sum();
    let mut scores: Vec<f32> = if mean > 0.0 {
        raw.iter().map(|r| (r.unwrap_or(unseen) / mean) as f32).collect()
    } else {
        vec![1.0; codebook_size]
    };
    scores.push(PAD_SCORE);
    Ok(Priorities {
        scores,
        method: Method::Static,
        measure,
        normalisation: Normalisation::Code,
        codebook_size,
        vq_run: None,
        counts: Some(frequencies.counts().to_vec()),
    })
}

/// How raw scores are brought to mean 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// Over the code occurrences of the whole training set (the default).
    #[default]
    Code,
    /// Within each sequence, as eq. 11 (`N·H(xᵢ)/Σⱼ H(xⱼ)`), then averaged over each code's occurrences.
    Sequence,
}

/// Static priorities under `measure` with eq. 11's per-sequence normalisation: each code token `xᵢ` of a
/// sequence of `N` code tokens (`[PAD]` skipped) scores `N·raw(xᵢ)/Σⱼ raw(xⱼ)`, where `raw` is the measure of the
/// code's training-set frequency in `frequencies` (a sequence whose raw scores sum to 0, one code throughout,
/// scores 1); code `k`'s score is the mean over its occurrences. Unseen codes and `[PAD]` are scored as the
/// [module docs](self) say (the largest score seen under self-information, 0 under the entropy term; `[PAD]` 1).
///
/// # Errors
///
/// [`Error::NotStatic`] for a measure that is not a function of the frequency, [`Error::IdOutOfRange`] for an id
/// above `K` (the codebook of `frequencies`), [`Error::NoCodeTokens`] when no code token occurs.
pub fn static_priorities_by_sequence<I, S>(
    sequences: I,
    frequencies: &CodeFrequencies,
    measure: Measure,
) -> Result<Priorities, Error>
where
    I: IntoIterator<Item = S>,
    S: AsRef<[usize]>,
{
    if measure.method() != Method::Static {
        return Err(Error::NotStatic { measure });
    }
    let codebook_size = frequencies.codebook_size();
    let raw: Vec<f64> = (0..codebook_size)
        .map(|k| if frequencies.counts()[k] > 0 { measure.raw_score(frequencies.probability(k)) } else { None })
        .map(|r| r.unwrap_or(0.0))
        .collect();
    let (mut sums, mut counts) = (vec![0.0f64; codebook_size], vec![0u64; codebook_size]);
    let mut codes = Vec::new();
    for (sequence, tokens) in sequences.into_iter().enumerate() {
        codes.clear();
        for (position, &id) in tokens.as_ref().iter().enumerate() {
            match id {
                id if id < codebook_size => codes.push(id),
                id if id == codebook_size => {}
                id => return Err(Error::IdOutOfRange { sequence, position, id, codebook_size }),
            }
        }
        let total: f64 = codes.iter().map(|&k| raw[k]).sum();
        for &k in &codes {
            sums[k] += if total > 0.0 { codes.len() as f64 * raw[k] / total } else { 1.0 };
            counts[k] += 1;
        }
    }
    if counts.iter().all(|&c| c == 0) {
        return Err(Error::NoCodeTokens { pad_tokens: 0 });
    }
    let seen: Vec<Option<f64>> =
        sums.iter().zip(&counts).map(|(&s, &c)| if c > 0 { Some(s / c as f64) } else { None }).collect();
    let unseen = match measure {
        Measure::SelfInformation => seen.iter().flatten().copied().fold(0.0, f64::max),
        _ => 0.0,
    };
    let mut scores: Vec<f32> = seen.iter().map(|s| s.unwrap_or(unseen) as f32).collect();
    scores.push(PAD_SCORE);
    Ok(Priorities {
        scores,
        method: Method::Static,
        measure,
        normalisation: Normalisation::Sequence,
        codebook_size,
        vq_run: None,
        counts: Some(counts),
    })
}

/// The fixed score of `[PAD]`: the base schedule.
pub(crate) const PAD_SCORE: f32 = 1.0;

#[cfg(test)]
mod tests {
    use super::*;

    const K: usize = 4;
    const PAD: usize = K;

    /// Code counts (6, 3, 1, 0) and 5 [PAD]s: p = (0.6, 0.3, 0.1), code 3 unseen.
    fn sequences() -> Vec<Vec<usize>> {
        vec![vec![0, 0, 1, 0, PAD, PAD], vec![2, 1, 0, PAD], vec![0, 1, 0, PAD, PAD]]
    }

    fn frequencies() -> CodeFrequencies {
        CodeFrequencies::from_sequences(sequences(), K).expect("valid ids")
    }

    fn assert_scores(actual: &[f32], expected: &[f64]) {
        assert_eq!(actual.len(), expected.len());
        for (k, (&a, &e)) in actual.iter().zip(expected).enumerate() {
            assert!((f64::from(a) - e).abs() < 1e-6, "score {k}: {a} vs {e}");
        }
    }

    fn weighted_mean(priorities: &Priorities, counts: &[u64], pad_count: u64) -> f64 {
        let weighted: f64 = counts.iter().zip(&priorities.scores).map(|(&c, &f)| c as f64 * f64::from(f)).sum();
        let pad = pad_count as f64 * f64::from(priorities.scores[PAD]);
        let total = counts.iter().sum::<u64>() + pad_count;
        (weighted + pad) / total as f64
    }

    #[test]
    fn counts_codes_and_pad_separately() {
        let frequencies = frequencies();
        assert_eq!(frequencies.counts(), &[6, 3, 1, 0]);
        assert_eq!(frequencies.pad_count(), 5);
        assert_eq!(frequencies.code_total(), 10);
        assert!((frequencies.probability(0) - 0.6).abs() < 1e-15);
    }

    #[test]
    fn self_information_matches_hand_computed_scores() {
        // −ln p = (0.5108, 1.2040, 2.3026), mean Σ p·(−ln p) = H = 0.897946; the unseen code takes the largest.
        let priorities = static_priorities(&frequencies(), Measure::SelfInformation).expect("static");
        assert_eq!(priorities.measure, Measure::SelfInformation);
        assert_eq!(priorities.codebook_size, K);
        assert_eq!(priorities.counts.as_deref(), Some(&[6, 3, 1, 0][..]));
        let rarest = 2.564_280_923_951_503_4;
        assert_scores(&priorities.scores, &[0.568_882_516_643_716_1, 1.340_807_992_062_067, rarest, rarest, 1.0]);
    }

    #[test]
    fn entropy_term_matches_hand_computed_scores() {
        // −p ln p = (0.30649, 0.36119, 0.23026), mean Σ p·(−p ln p) = 0.315281; the unseen code takes the limit 0.
        let priorities = static_priorities(&frequencies(), Measure::EntropyTerm).expect("static");
        assert_eq!(priorities.measure, Measure::EntropyTerm);
        assert_scores(
            &priorities.scores,
            &[0.972_135_130_297_573_7, 1.145_620_153_487_347_8, 0.730_328_757_752_514_8, 0.0, 1.0],
        );
    }

    #[test]
    fn occurrence_weighted_mean_is_one_with_and_without_pad() {
        let frequencies = frequencies();
        for measure in [Measure::SelfInformation, Measure::EntropyTerm] {
            let priorities = static_priorities(&frequencies, measure).expect("static");
            let codes_only = weighted_mean(&priorities, frequencies.counts(), 0);
            let with_pad = weighted_mean(&priorities, frequencies.counts(), frequencies.pad_count());
            assert!((codes_only - 1.0).abs() < 1e-6, "{measure:?}: {codes_only}");
            assert!((with_pad - 1.0).abs() < 1e-6, "{measure:?}: {with_pad}");
        }
    }

    #[test]
    fn pad_is_fixed_at_one_and_does_not_change_code_scores() {
        let with_pad = static_priorities(&frequencies(), Measure::SelfInformation).expect("static");
        let stripped: Vec<Vec<usize>> =
            sequences().into_iter().map(|s| s.into_iter().filter(|&id| id != PAD).collect()).collect();
        let without_pad =
            static_priorities(&CodeFrequencies::from_sequences(stripped, K).expect("valid"), Measure::SelfInformation)
                .expect("static");
        assert_eq!(with_pad.pad_score(), Some(1.0));
        assert_eq!(with_pad, without_pad);
    }

    #[test]
    fn uniform_usage_scores_every_code_one() {
        let sequences = [vec![0, 1, 2], vec![2, 1, 0]];
        for measure in [Measure::SelfInformation, Measure::EntropyTerm] {
            let priorities =
                static_priorities(&CodeFrequencies::from_sequences(sequences.iter(), 3).expect("ok"), measure)
                    .expect("static");
            assert_scores(&priorities.scores, &[1.0, 1.0, 1.0, 1.0]);
        }
    }

    #[test]
    fn a_single_used_code_gives_the_base_schedule() {
        let frequencies = CodeFrequencies::from_sequences([[1usize, 1, 1, 3]], 3).expect("valid");
        for measure in [Measure::SelfInformation, Measure::EntropyTerm] {
            assert_eq!(static_priorities(&frequencies, measure).expect("static").scores, vec![1.0; 4], "{measure:?}");
        }
    }

    /// Eq. 11 by hand on [`sequences`] under self-information, raw = (0.5108, 1.2040, 2.3026) for codes 0, 1, 2:
    /// - [0 0 1 0]: Σ = 3·0.5108 + 1.2040 = 2.7365, N = 4: code 0 → 0.74667, code 1 → 1.75999;
    /// - [2 1 0]: Σ = 4.0174, N = 3: code 2 → 1.71945, code 1 → 0.89909, code 0 → 0.38146;
    /// - [0 1 0]: Σ = 2.2257, N = 3: code 0 → 0.68851, code 1 → 1.62298.
    ///
    /// Code 0: (3·0.74667 + 0.38146 + 2·0.68851)/6 = 0.66637; code 1: (1.75999 + 0.89909 + 1.62298)/3 = 1.42735;
    /// code 2: 1.71945; code 3 (unseen) the largest, 1.71945.
    #[test]
    fn per_sequence_normalisation_matches_eq_11_by_hand() {
        let priorities =
            static_priorities_by_sequence(sequences(), &frequencies(), Measure::SelfInformation).expect("static");
        assert_eq!(priorities.normalisation, Normalisation::Sequence);
        let (l0, l1, l2) = (0.6f64.ln(), 0.3f64.ln(), 0.1f64.ln());
        let s1 = -(3.0 * l0 + l1);
        let s2 = -(l2 + l1 + l0);
        let s3 = -(2.0 * l0 + l1);
        let f0 = (3.0 * 4.0 * -l0 / s1 + 3.0 * -l0 / s2 + 2.0 * 3.0 * -l0 / s3) / 6.0;
        let f1 = (4.0 * -l1 / s1 + 3.0 * -l1 / s2 + 3.0 * -l1 / s3) / 3.0;
        let f2 = 3.0 * -l2 / s2;
        assert!((f0 - 0.666_37).abs() < 1e-4 && (f1 - 1.427_35).abs() < 1e-4 && (f2 - 1.719_45).abs() < 1e-4);
        assert_scores(&priorities.scores, &[f0, f1, f2, f2, 1.0]);
        // Each sequence's tokens average 1, so the table does over the occurrences.
        assert!((weighted_mean(&priorities, frequencies().counts(), 0) - 1.0).abs() < 1e-6);
        // It differs from the whole-set normalisation (code 1 is rarer within its sequences than overall).
        let by_code = static_priorities(&frequencies(), Measure::SelfInformation).expect("static");
        assert!((by_code.scores[1] - priorities.scores[1]).abs() > 0.05);
    }

    #[test]
    fn per_sequence_normalisation_of_one_code_or_a_uniform_set_is_the_base_schedule() {
        let one = [[1usize, 1, 1, 3]];
        let frequencies = CodeFrequencies::from_sequences(one, 3).expect("valid");
        for measure in [Measure::SelfInformation, Measure::EntropyTerm] {
            let p = static_priorities_by_sequence(one, &frequencies, measure).expect("static");
            assert_eq!(p.scores[1], 1.0, "{measure:?}");
        }
        let uniform = [vec![0usize, 1, 2], vec![2, 1, 0]];
        let frequencies = CodeFrequencies::from_sequences(uniform.iter(), 3).expect("valid");
        let p = static_priorities_by_sequence(uniform.iter(), &frequencies, Measure::EntropyTerm).expect("static");
        assert_scores(&p.scores, &[1.0, 1.0, 1.0, 1.0]);
        assert!(matches!(
            static_priorities_by_sequence([[0usize, 7]], &frequencies, Measure::SelfInformation),
            Err(Error::IdOutOfRange { sequence: 0, position: 1, id: 7, codebook_size: 3 })
        ));
        assert!(matches!(
            static_priorities_by_sequence(uniform.iter(), &frequencies, Measure::MeanMaskingStep),
            Err(Error::NotStatic { .. })
        ));
    }

    #[test]
    fn bad_input_is_an_error() {
        let err = CodeFrequencies::from_sequences([vec![0, 1], vec![2, 5]], K);
        assert!(matches!(err, Err(Error::IdOutOfRange { sequence: 1, position: 1, id: 5, codebook_size: K })));
        assert!(matches!(
            CodeFrequencies::from_sequences(Vec::<Vec<usize>>::new(), K),
            Err(Error::NoCodeTokens { .. })
        ));
        assert!(matches!(CodeFrequencies::from_sequences([[PAD, PAD]], K), Err(Error::NoCodeTokens { pad_tokens: 2 })));
        assert!(matches!(CodeFrequencies::from_sequences([[0usize]], 0), Err(Error::EmptyCodebook)));
        assert!(matches!(
            static_priorities(&frequencies(), Measure::MeanMaskingStep),
            Err(Error::NotStatic { measure: Measure::MeanMaskingStep })
        ));
    }

    #[test]
    fn priorities_round_trip_through_json_with_snake_case_measures() {
        let priorities = static_priorities(&frequencies(), Measure::EntropyTerm).expect("static");
        let json = serde_json::to_string(&priorities).expect("serialisable");
        assert!(json.contains("\"measure\":\"entropy_term\""), "{json}");
        assert!(json.contains("\"method\":\"static\""), "{json}");
        assert_eq!(serde_json::from_str::<Priorities>(&json).expect("deserialisable"), priorities);
        let measure = serde_json::to_string(&Measure::default()).expect("serialisable");
        assert_eq!(measure, "\"self_information\"");
    }
}
