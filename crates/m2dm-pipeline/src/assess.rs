//! Priority assessment (paper §3.3) of a VQ-VAE run's codes, from its token files: static priorities from the
//! code frequencies of the training split, dynamic ones from the order a masking agent learns to mask them in,
//! and the plots of a priority table (the score histogram, and the per-code schedules of Fig. 4).

use std::collections::HashMap;
use std::path::Path;

use burn::tensor::backend::AutodiffBackend;
use m2dm_core::run::{Progress, RunDir};
use m2dm_core::tokens::TokenFile;
use m2dm_diffusion::{Coefficients, PerCodeSchedule, ScheduleConfig};
use m2dm_motion_io::plot::{Curve, curves_png, histogram_png};
use m2dm_priority::dynamic::{self, DynamicConfig, DynamicSummary, VqErrorModel, agent_orders, chunk_sequences};
use m2dm_priority::{
    CodeFrequencies, Measure, Normalisation, Priorities, static_priorities, static_priorities_by_sequence,
};
use serde::Serialize;

use crate::error::{Error, Result};

/// The codebook size `K` of the VQ-VAE run `vq` (from its config).
///
/// # Errors
/// [`Error::Load`] when `vq` is not a VQ-VAE run.
pub fn codebook_size(vq: &Path) -> Result<usize> {
    Ok(crate::training::vq_config(vq)?.model.codebook_size)
}

/// The non-empty token sequences of a token file, as code ids, for a codebook of `codebook_size` codes.
///
/// # Errors
/// [`Error::TokenCodebook`] when the file comes from another codebook, [`Error::NoSequences`] when it holds no
/// non-empty sequence.
pub fn token_sequences(file: &TokenFile, codebook_size: usize) -> Result<Vec<Vec<usize>>> {
    crate::data::check_codebook(file, codebook_size)?;
    let sequences: Vec<Vec<usize>> = file
        .sequences()
        .map(|s| s.iter().map(|&t| t as usize).collect())
        .filter(|s: &Vec<usize>| !s.is_empty())
        .collect();
    if sequences.is_empty() {
        return Err(Error::NoSequences { split: file.header.split.clone(), vq_run: file.header.vq_run.clone() });
    }
    Ok(sequences)
}

/// A priority table with the code frequencies of the tokens it was assessed on.
#[derive(Debug, Clone)]
pub struct Assessed {
    /// The table, recording the VQ-VAE run.
    pub priorities: Priorities,
    /// The code frequencies of the training tokens.
    pub frequencies: CodeFrequencies,
}

/// Static priorities by `measure` from the training `tokens` of the VQ-VAE run `vq_run` (`K` codes), normalised
/// over the whole set or within each sequence (eq. 11).
///
/// # Errors
/// A token file of another codebook or without sequences, and the priority crate's errors.
pub fn static_assessment(
    tokens: &TokenFile,
    codebook_size: usize,
    measure: Measure,
    normalisation: Normalisation,
    vq_run: &Path,
) -> Result<Assessed> {
    let train = token_sequences(tokens, codebook_size)?;
    let frequencies = CodeFrequencies::from_sequences(&train, codebook_size)?;
    let priorities = match normalisation {
        Normalisation::Code => static_priorities(&frequencies, measure)?,
        Normalisation::Sequence => static_priorities_by_sequence(&train, &frequencies, measure)?,
    };
    let priorities = priorities.with_vq_run(vq_run.display().to_string());
    Ok(Assessed { priorities, frequencies })
}

/// The episodes of a masking agent: the training and held-out token sequences cut into pieces of at most the
/// policy's `max_tokens`, with the code frequencies of the training tokens.
#[derive(Debug, Clone)]
pub struct Episodes {
    /// Training episodes.
    pub train: Vec<Vec<usize>>,
    /// Held-out episodes.
    pub held_out: Vec<Vec<usize>>,
    /// Code frequencies of the training tokens (whole sequences).
    pub frequencies: CodeFrequencies,
}

impl Episodes {
    /// The episodes of `train` and `held_out` (token files of a `K`-code VQ-VAE) for `config`'s agent.
    ///
    /// # Errors
    /// A token file of another codebook or without sequences.
    pub fn new(train: &TokenFile, held_out: &TokenFile, config: &DynamicConfig) -> Result<Episodes> {
        let k = config.policy.codebook_size;
        let (train, held_out) = (token_sequences(train, k)?, token_sequences(held_out, k)?);
        let frequencies = CodeFrequencies::from_sequences(&train, k)?;
        let max = config.policy.max_tokens;
        Ok(Episodes { train: chunk_sequences(&train, max), held_out: chunk_sequences(&held_out, max), frequencies })
    }

    /// How many held-out episodes the agent's evaluation scores (`eval_sequences`, 0: all).
    pub fn evaluated(&self, config: &DynamicConfig) -> usize {
        match config.eval_sequences {
            0 => self.held_out.len(),
            n => n.min(self.held_out.len()),
        }
    }
}

/// Dynamic priorities: trains (or resumes) the masking agent of `config` in `run` against the decoder of the
/// VQ-VAE run `vq_run` on `episodes`, then scores each code by the mean step the trained agent masks it at.
///
/// # Errors
/// A VQ-VAE run or agent that does not load, and the training's errors.
pub fn dynamic_assessment<B: AutodiffBackend>(
    config: &DynamicConfig,
    run: &RunDir,
    vq_run: &Path,
    episodes: &Episodes,
    device: &B::Device,
    progress: &mut dyn Progress,
) -> Result<(Assessed, DynamicSummary)> {
    let vq = m2dm_vq::train::load_run::<B::InnerBackend>(vq_run, device)?;
    let model = VqErrorModel::new(vq.model, Some(episodes.frequencies.counts()), device)?;
    let training =
        dynamic::train::<B, _>(config, run, &model, &episodes.train, &episodes.held_out, device, progress, None)?;
    let agent = dynamic::load_run::<B::InnerBackend>(run.path(), device)?;
    let orders = agent_orders(&agent.policy, &episodes.train, device)?;
    let priorities = dynamic::masking_step_priorities(&episodes.train, &orders, config.policy.codebook_size)?
        .with_vq_run(vq_run.display().to_string());
    Ok((Assessed { priorities, frequencies: episodes.frequencies.clone() }, training))
}

/// A code drawn in the schedule plot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlottedCode {
    /// The code.
    pub code: usize,
    /// `low`, `middle` or `high`: where its score is in the priority order.
    pub group: &'static str,
    /// Its score.
    pub score: f32,
    /// Its curves' colour, RGB.
    pub color: [u8; 3],
}

/// The plots of a priority table, as PNG.
#[derive(Debug, Clone)]
pub struct PriorityPlots {
    /// The histogram of the scores of the codes that occur.
    pub histogram: Vec<u8>,
    /// The per-code ᾱ_t and γ̄_t of a few low, middle and high priority codes (Fig. 4).
    pub schedules: Vec<u8>,
    /// The codes in the schedule plot.
    pub codes: Vec<PlottedCode>,
}

/// Plots `priorities`: the histogram of the scores and the schedules of `codes` codes from each of the low, middle
/// and high ends of the priority order, warped with strength `lambda` (as `warp_lambda` of the diffusion training
/// config). Codes that never occur in the assessed tokens are left out when the table says which they are.
///
/// # Errors
/// [`Error::Plot`] for a `lambda` that is not a number or a table where no code occurs; the schedule's and the
/// drawing's errors.
pub fn plot_priorities(priorities: &Priorities, lambda: f64, codes: usize) -> Result<PriorityPlots> {
    if !lambda.is_finite() {
        return Err(Error::Plot(format!("the warp strength {lambda} is not a number")));
    }
    let scores = priorities.code_scores();
    let candidates: Vec<usize> = match &priorities.counts {
        Some(counts) => (0..scores.len()).filter(|&k| counts[k] > 0).collect(),
        None => (0..scores.len()).collect(),
    };
    if candidates.is_empty() {
        return Err(Error::Plot("no code occurs in the assessed tokens".to_owned()));
    }
    let shown: Vec<f32> = candidates.iter().map(|&k| scores[k]).collect();
    let title = format!("{:?} priorities of {} codes", priorities.measure, shown.len());
    let histogram = histogram_png(&shown, 40, &title, 640, 320)?;
    let schedule = PerCodeSchedule::from_priorities(&ScheduleConfig::new(), &priorities.scores, lambda)?;
    let mut in_group: HashMap<&str, usize> = HashMap::new();
    let (mut plotted, mut alpha, mut gamma) = (Vec::new(), Vec::new(), Vec::new());
    for (k, group) in plotted_codes(scores, &candidates, codes) {
        let i = in_group.entry(group).or_insert(0);
        let color = group_color(group, *i);
        *i += 1;
        let label = format!("{group:6} code {k:5}  F = {:.3}", scores[k]);
        let values = |f: fn(Coefficients) -> f64| -> Vec<f64> {
            (0..=schedule.steps()).map(|t| f(schedule.cumulative(k, t))).collect()
        };
        alpha.push(Curve { label: label.clone(), color, values: values(|c| c.alpha) });
        gamma.push(Curve { label, color, values: values(|c| c.gamma) });
        plotted.push(PlottedCode { code: k, group, score: scores[k], color });
    }
    let schedules = curves_png(&[("alpha_bar_t (keep)", alpha), ("gamma_bar_t (mask)", gamma)], 800, 420)?;
    Ok(PriorityPlots { histogram, schedules, codes: plotted })
}

/// The codes drawn in the schedule plot: `n` of the lowest, middle and highest scores among `candidates`
/// (distinct codes; fewer when there are few candidates), each with its group name.
fn plotted_codes(scores: &[f32], candidates: &[usize], n: usize) -> Vec<(usize, &'static str)> {
    let mut order: Vec<usize> = candidates.to_vec();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
    if order.is_empty() {
        return Vec::new();
    }
    let n = n.min(order.len() / 3).max(1).min(order.len());
    let mid = order.len() / 2 - (n / 2).min(order.len() / 2);
    let mut picked: Vec<(usize, &'static str)> = Vec::new();
    for (range, group) in
        [(0..n, "low"), (mid..(mid + n).min(order.len()), "middle"), (order.len() - n..order.len(), "high")]
    {
        for i in range {
            if !picked.iter().any(|(k, _)| *k == order[i]) {
                picked.push((order[i], group));
            }
        }
    }
    picked
}

/// Blues for low priorities, greys for the middle, reds for high; lighter for each further code of a group.
fn group_color(group: &str, i: usize) -> [u8; 3] {
    let shade = (i as u8).saturating_mul(50);
    match group {
        "low" => [20, 60u8.saturating_add(shade), 200],
        "middle" => [90u8.saturating_add(shade / 2), 90u8.saturating_add(shade / 2), 90u8.saturating_add(shade / 2)],
        _ => [210, 30u8.saturating_add(shade), 20],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plotted_codes_come_from_both_ends_and_the_middle() {
        let scores = [0.5f32, 3.0, 1.0, 0.1, 2.0, 1.1, 0.9];
        let all: Vec<usize> = (0..scores.len()).collect();
        let picked = plotted_codes(&scores, &all, 2);
        // Sorted: 3 (0.1), 0 (0.5), 6 (0.9), 2 (1.0), 5 (1.1), 4 (2.0), 1 (3.0).
        assert_eq!(picked, vec![(3, "low"), (0, "low"), (6, "middle"), (2, "middle"), (4, "high"), (1, "high")]);
        let few = plotted_codes(&[1.0, 2.0], &[0, 1], 3);
        assert_eq!(few, vec![(0, "low"), (1, "middle")]);
        // Only the candidates (codes that occur) are drawn.
        assert_eq!(plotted_codes(&scores, &[1, 2, 3], 1), vec![(3, "low"), (2, "middle"), (1, "high")]);
        assert!(plotted_codes(&scores, &[], 1).is_empty());
    }
}
