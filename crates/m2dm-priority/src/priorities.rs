//! The table of priority scores, one per code and one for `[PAD]` (M2DM §3.3).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{CodeFrequencies, Error, Measure, Method, Normalisation};

/// Priority scores `F_k` of the `K` codes of a codebook, then of `[PAD]`.
///
/// Scores are normalised to mean 1 over the token occurrences of the training set, so `F_k = 1` means "average
/// importance" and gives code `k` the base noise schedule; `F_k > 1` delays its corruption. The `[PAD]` score is
/// the last entry (id `K`). This is what `PRIORITY.json` stores and what the diffusion crate's per-code schedule
/// reads (as a plain slice, [`scores`](Self::scores)).
///
/// # `PRIORITY.json`
///
/// ```json
/// {"scores": [0.91, 1.73, ..., 1.0], "method": "static", "measure": "self_information", "normalisation": "code",
///  "codebook_size": 256, "vq_run": "runs/vq", "counts": [120, 3, ...]}
/// ```
///
/// `method` is `static` or `dynamic`; `measure` is `self_information`, `entropy_term` (static) or
/// `mean_masking_step` (dynamic); `normalisation` is `code` or `sequence` (eq. 11, static only); `vq_run` is the
/// VQ-VAE run whose tokens were assessed and `counts` the occurrences of each code in them (both absent when
/// unknown).
/// `m2dm train diffusion --priority` refuses a file whose `codebook_size` is not the VQ-VAE's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Priorities {
    /// `K + 1` scores: codes `0..K`, then `[PAD]`.
    pub scores: Vec<f32>,
    /// The assessment that produced the scores.
    pub method: Method,
    /// What the scores measure.
    pub measure: Measure,
    /// How the static scores were brought to mean 1 (`code` for dynamic tables; files written before the
    /// choice existed read as `code`).
    #[serde(default)]
    pub normalisation: Normalisation,
    /// Number of codes `K`.
    pub codebook_size: usize,
    /// The VQ-VAE run whose tokens were assessed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vq_run: Option<String>,
    /// Occurrences of each code `0..K` in the assessed training tokens, when known (plots use them to leave out
    /// codes that never occur, whose scores are a convention, not a measurement).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counts: Option<Vec<u64>>,
}

impl Priorities {
    /// Id of `[PAD]`: `K`.
    pub fn pad_id(&self) -> usize {
        self.codebook_size
    }

    /// The scores of the codes `0..K`, without `[PAD]`.
    ///
    /// # Panics
    ///
    /// If the table is shorter than `K` (see [`validate`](Self::validate)).
    pub fn code_scores(&self) -> &[f32] {
        &self.scores[..self.codebook_size]
    }

    /// The score of `[PAD]`, if the table has one.
    pub fn pad_score(&self) -> Option<f32> {
        self.scores.get(self.codebook_size).copied()
    }

    /// The same table, recording the VQ-VAE run it came from.
    pub fn with_vq_run(mut self, vq_run: impl Into<String>) -> Self {
        self.vq_run = Some(vq_run.into());
        self
    }

    /// The range of the scores of the codes that occur in `frequencies` (the tokens the table was assessed on),
    /// and their occurrence-weighted mean (1 by construction).
    ///
    /// # Panics
    ///
    /// If `frequencies` counts another number of codes than the table has.
    pub fn summary(&self, frequencies: &CodeFrequencies) -> ScoreSummary {
        assert_eq!(frequencies.codebook_size(), self.codebook_size, "frequencies of another codebook");
        let codes = self.code_scores();
        let seen: Vec<f32> = codes.iter().zip(frequencies.counts()).filter(|(_, c)| **c > 0).map(|(s, _)| *s).collect();
        let weighted: f64 = codes.iter().zip(frequencies.counts()).map(|(&s, &c)| f64::from(s) * c as f64).sum();
        ScoreSummary {
            method: self.method,
            measure: self.measure,
            normalisation: self.normalisation,
            codebook_size: self.codebook_size,
            codes_seen: seen.len(),
            min: seen.iter().copied().fold(f32::INFINITY, f32::min),
            max: seen.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            weighted_mean: weighted / frequencies.code_total() as f64,
        }
    }

    /// Checks a table read from elsewhere (a `PRIORITY.json`): `K + 1` scores, all finite and non-negative and not
    /// all zero ([`validate_scores`]), and `K` counts if any.
    ///
    /// # Errors
    ///
    /// [`Error::EmptyCodebook`], [`Error::ScoreCount`], [`Error::CountLength`], [`Error::NonFiniteScore`] naming
    /// the first bad entry, or [`Error::AllZero`].
    pub fn validate(&self) -> Result<(), Error> {
        if self.codebook_size == 0 {
            return Err(Error::EmptyCodebook);
        }
        let expected = self.codebook_size.saturating_add(1);
        if self.scores.len() != expected {
            return Err(Error::ScoreCount { expected, found: self.scores.len() });
        }
        if let Some(counts) = &self.counts
            && counts.len() != self.codebook_size
        {
            return Err(Error::CountLength { expected: self.codebook_size, found: counts.len() });
        }
        validate_scores(&self.scores, self.codebook_size)
    }

    /// Read and check a PRIORITY.json ([`Priorities::validate`]); errors name the file.
    pub fn load(path: &Path) -> Result<Priorities, Error> {
        let priorities: Priorities = read_json(path)?;
        priorities.validate().map_err(|e| invalid(path, &e))?;
        Ok(priorities)
    }

    /// Check the table and write it to `path` as pretty JSON, atomically (creating the parent directory).
    ///
    /// # Errors
    ///
    /// What [`validate`](Self::validate) reports, or the write failing (naming the file).
    pub fn save(&self, path: &Path) -> Result<(), Error> {
        self.validate()?;
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|source| m2dm_core::Error::Write { path: parent.to_path_buf(), source })?;
        }
        let json = serde_json::to_string_pretty(self).map_err(|e| invalid(path, &e))?;
        m2dm_core::npy::write_atomic(path, json.as_bytes())?;
        Ok(())
    }

    /// The scores of a PRIORITY.json for a model of `codebook_size` codes: all that a schedule needs, so a file
    /// written by hand may hold only `scores` and `codebook_size`. Checked with [`validate_scores`].
    ///
    /// # Errors
    ///
    /// The file cannot be read or parsed, is for another codebook size ([`Error::CodebookMismatch`]), or holds
    /// invalid scores (naming the file).
    pub fn load_scores(path: &Path, codebook_size: usize) -> Result<Vec<f32>, Error> {
        /// The fields of a PRIORITY.json that a schedule needs.
        #[derive(Deserialize)]
        struct Scores {
            scores: Vec<f32>,
            codebook_size: usize,
        }
        let file: Scores = read_json(path)?;
        if file.codebook_size != codebook_size {
            return Err(Error::CodebookMismatch {
                path: path.to_path_buf(),
                expected: codebook_size,
                found: file.codebook_size,
            });
        }
        validate_scores(&file.scores, codebook_size).map_err(|e| invalid(path, &e))?;
        Ok(file.scores)
    }
}

/// A priority file parsed as `T`; errors name the file (and the line of a parse error).
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, Error> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| Error::Core(m2dm_core::Error::Read { path: path.to_path_buf(), source }))?;
    serde_json::from_str(&text).map_err(|e| {
        Error::Core(m2dm_core::Error::Parse {
            path: path.to_path_buf(),
            line: e.line(),
            problem: format!("not a priority file: {e}"),
        })
    })
}

/// `problem` as an error naming `path`.
fn invalid(path: &Path, problem: &dyn std::fmt::Display) -> Error {
    Error::Core(m2dm_core::Error::invalid(path.display().to_string(), problem.to_string()))
}

/// What a priority table says about the codes that occur: [`Priorities::summary`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScoreSummary {
    /// The assessment.
    pub method: Method,
    /// What the scores measure.
    pub measure: Measure,
    /// How the scores were brought to mean 1.
    pub normalisation: Normalisation,
    /// Number of codes `K`.
    pub codebook_size: usize,
    /// Codes that occur at least once.
    pub codes_seen: usize,
    /// The lowest score of a code that occurs.
    pub min: f32,
    /// The highest score of a code that occurs.
    pub max: f32,
    /// Occurrence-weighted mean over the assessed tokens (1 by construction).
    pub weighted_mean: f64,
}

/// Checks a score table for a codebook of `codebook_size` codes: `K + 1` scores, all finite and non-negative, not
/// all zero over the codes. This is all a schedule needs of a priority file, so files that hold only `scores` and
/// `codebook_size` are checked with it too.
pub fn validate_scores(scores: &[f32], codebook_size: usize) -> Result<(), Error> {
    if codebook_size == 0 {
        return Err(Error::EmptyCodebook);
    }
    // A hostile `codebook_size` (usize::MAX) must not overflow: no table that large exists anyway.
    let expected = codebook_size.saturating_add(1);
    if scores.len() != expected {
        return Err(Error::ScoreCount { expected, found: scores.len() });
    }
    if let Some((index, &value)) = scores.iter().enumerate().find(|(_, s)| !s.is_finite() || **s < 0.0) {
        return Err(Error::NonFiniteScore { index, value });
    }
    if scores[..codebook_size].iter().all(|s| *s == 0.0) {
        return Err(Error::AllZero);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accessors_split_codes_and_pad() {
        let priorities = Priorities {
            scores: vec![0.5, 1.5, 1.0],
            method: Method::Static,
            measure: Measure::SelfInformation,
            normalisation: Normalisation::Code,
            codebook_size: 2,
            vq_run: None,
            counts: None,
        };
        assert!(priorities.validate().is_ok());
        assert_eq!(priorities.pad_id(), 2);
        assert_eq!(priorities.code_scores(), &[0.5, 1.5]);
        assert_eq!(priorities.pad_score(), Some(1.0));
    }

    #[test]
    fn the_summary_covers_only_the_codes_that_occur() {
        // Code 2 never occurs: its score (9.0) is neither the maximum nor in the mean.
        let frequencies = CodeFrequencies::from_sequences([vec![0usize, 0, 1], vec![1, 1, 3]], 4).unwrap();
        let priorities = Priorities {
            scores: vec![0.5, 1.25, 9.0, 1.0, 1.0],
            method: Method::Static,
            measure: Measure::SelfInformation,
            normalisation: Normalisation::Code,
            codebook_size: 4,
            vq_run: None,
            counts: None,
        };
        let s = priorities.summary(&frequencies);
        assert_eq!((s.codes_seen, s.min, s.max), (3, 0.5, 1.25));
        // (2 * 0.5 + 3 * 1.25 + 1 * 1.0) / 6.
        assert!((s.weighted_mean - 5.75 / 6.0).abs() < 1e-12, "{}", s.weighted_mean);
    }

    #[test]
    fn validate_rejects_bad_tables() {
        let table = |scores: Vec<f32>, codebook_size| Priorities {
            scores,
            method: Method::Static,
            measure: Measure::EntropyTerm,
            normalisation: Normalisation::Code,
            codebook_size,
            vq_run: None,
            counts: None,
        };
        assert!(matches!(table(vec![1.0], 0).validate(), Err(Error::EmptyCodebook)));
        assert!(matches!(table(vec![1.0, 1.0], 2).validate(), Err(Error::ScoreCount { expected: 3, found: 2 })));
        assert!(matches!(
            table(vec![1.0, f32::INFINITY, 1.0], 2).validate(),
            Err(Error::NonFiniteScore { index: 1, .. })
        ));
        assert!(matches!(table(vec![1.0, -0.5, 1.0], 2).validate(), Err(Error::NonFiniteScore { index: 1, .. })));
        let counted = Priorities { counts: Some(vec![4]), ..table(vec![1.0, 1.0, 1.0], 2) };
        assert!(matches!(counted.validate(), Err(Error::CountLength { expected: 2, found: 1 })));
    }

    #[test]
    fn the_file_names_method_measure_and_vq_run() {
        let priorities = Priorities {
            scores: vec![0.5, 1.5, 1.0],
            method: Method::Dynamic,
            measure: Measure::MeanMaskingStep,
            normalisation: Normalisation::Code,
            codebook_size: 2,
            vq_run: None,
            counts: None,
        }
        .with_vq_run("runs/vq");
        let json: serde_json::Value = serde_json::to_value(&priorities).expect("serialisable");
        assert_eq!(json["method"], "dynamic");
        assert_eq!(json["measure"], "mean_masking_step");
        assert_eq!(json["vq_run"], "runs/vq");
        assert_eq!(json["codebook_size"], 2);
        assert_eq!(serde_json::from_value::<Priorities>(json).expect("deserialisable"), priorities);
    }

    #[test]
    fn save_load_and_load_scores_round_trip_and_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nested/PRIORITY.json");
        let priorities = Priorities {
            scores: vec![0.5, 1.5, 1.0],
            method: Method::Static,
            measure: Measure::SelfInformation,
            normalisation: Normalisation::Code,
            codebook_size: 2,
            vq_run: Some("runs/vq".into()),
            counts: Some(vec![3, 1]),
        };
        priorities.save(&path).unwrap();
        assert_eq!(Priorities::load(&path).unwrap(), priorities);
        assert_eq!(Priorities::load_scores(&path, 2).unwrap(), priorities.scores);

        // Another codebook size is named with both sizes; a hand-written file of only the two fields loads.
        let e = Priorities::load_scores(&path, 3).unwrap_err();
        assert!(matches!(e, Error::CodebookMismatch { expected: 3, found: 2, .. }), "{e}");
        assert!(e.to_string().contains("PRIORITY.json"), "{e}");
        let minimal = dir.path().join("minimal.json");
        std::fs::write(&minimal, r#"{"scores": [1, 2, 0], "codebook_size": 2}"#).unwrap();
        assert_eq!(Priorities::load_scores(&minimal, 2).unwrap(), [1.0, 2.0, 0.0]);
        assert!(Priorities::load(&minimal).is_err(), "a full table needs its method and measure");

        // Bad scores are refused with the file named, and an invalid table is never written.
        std::fs::write(&minimal, r#"{"scores": [0, 0, 1], "codebook_size": 2}"#).unwrap();
        let e = Priorities::load_scores(&minimal, 2).unwrap_err();
        assert!(e.to_string().contains("minimal.json") && e.to_string().contains("is 0"), "{e}");
        let bad = Priorities { scores: vec![1.0, f32::NAN, 1.0], ..priorities };
        let target = dir.path().join("bad.json");
        assert!(matches!(bad.save(&target).unwrap_err(), Error::NonFiniteScore { index: 1, .. }));
        assert!(!target.exists());
    }
}
