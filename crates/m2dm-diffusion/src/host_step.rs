//! The end of a reverse step on the host: from the model's `log p(x0)` to the next ids, one pass per position.
//!
//! Between the model and the next step the sampler adds the constraints' bias to `log p(x0)`, renormalises it,
//! takes the [`posterior`](crate::process::posterior) and draws from it ([`sample_categorical`]): as tensor
//! operations that is two dozen passes over `[B, N, K']`, and on the CPU backend each runs on one thread, while the
//! other cores wait. At the paper's sizes (`K' = 8193`) it was a fifth of a sampling step. Here the same arithmetic
//! is one function per position, the positions in parallel, each reading `log p(x0)` twice and writing one buffer of
//! `C` floats that stays in cache, with one exponential per category. The sampler uses it on the CPU backend
//! ([`m2dm_core::ops::on_cpu`]); elsewhere it keeps the tensor operations, which stay on the device.
//!
//! The arithmetic is [`posterior_parts`](crate::process::posterior_parts)' in probability space, with two
//! simplifications that change the draws only by float rounding:
//! - the posterior is linear in `p(x0)` and normalised at the end, so `p(x0)` need not be normalised first:
//!   `w_k = exp(z_k − max z − ln q_t(i | k))` with `z = log p(x0) + bias` is the tensor path's `w_k` times one
//!   factor per position (between 1 and `K'`), which the draw does not see;
//! - the draw reads the unnormalised posterior `p_j` directly (the tensor path takes its log, then `exp` of the log
//!   relative to the maximum), with the same rule for impossible categories: below `e^-35` of the most likely one
//!   (so the clamp of the logs at [`LOG_ZERO`](crate::LOG_ZERO) never matters).
//!
//! The tests check the distributions against the tensor path's to 1e-5 and the draws equal for the same uniforms.

use rayon::prelude::*;

use crate::process::{NEGLIGIBLE_LOG_PROB, TransitionLogs};

/// The per-category constants of one jump `s ← t`, for every position of a step: what
/// [`posterior_parts`](crate::process::posterior_parts) computes from the transition's logs, in the same f32
/// arithmetic.
#[derive(Debug, Clone)]
pub(crate) struct StepConstants {
    /// `ln q_t(i | k)` for a regular `x_t = i` at `k ≠ i`: `ln β̄^k_t`.
    log_q_regular: Vec<f32>,
    /// `ln q_t(i | i)` for a regular `x_t = i`: `ln β̄^i_t + (ln(ᾱ^i_t + β̄^i_t) − ln β̄^i_t)`, as the tensor path's
    /// scatter-add forms it.
    log_q_own: Vec<f32>,
    /// `ln q_t([MASK] | k)`: `ln γ̄^k_t`.
    log_q_mask: Vec<f32>,
    /// Per category, the four weights of the candidates' sums: `e^(α + β̄_s)`, `e^(β + β̄_s)`, `e^(γ + β̄_s)`,
    /// `e^(γ̄_s)`.
    sums: Vec<[f32; 4]>,
    /// `e^(ᾱ_s + β)` and `e^(ᾱ_s + γ)`: the own-candidate factor for a regular and a `[MASK]` `x_t`.
    own_regular: Vec<f32>,
    own_mask: Vec<f32>,
    /// `e^(ᾱ_s + α)`: the extra weight of staying at `i`.
    spike: Vec<f32>,
}

impl StepConstants {
    /// The constants of a jump from its logs.
    pub(crate) fn new(tr: &TransitionLogs) -> Self {
        let (at_t, at_s, step) = (&tr.at_t, &tr.at_s, &tr.step);
        let regular = at_t.beta.len();
        let exp_sum = |a: &[f32], b: &[f32]| -> Vec<f32> { a.par_iter().zip(b).map(|(a, b)| (a + b).exp()).collect() };
        Self {
            log_q_regular: at_t.beta.clone(),
            log_q_own: at_t.beta.iter().zip(&at_t.keep).map(|(&beta, &keep)| beta + (keep - beta)).collect(),
            log_q_mask: at_t.gamma.clone(),
            sums: (0..regular)
                .into_par_iter()
                .map(|k| {
                    [
                        (step.alpha[k] + at_s.beta[k]).exp(),
                        (step.beta[k] + at_s.beta[k]).exp(),
                        (step.gamma[k] + at_s.beta[k]).exp(),
                        at_s.gamma[k].exp(),
                    ]
                })
                .collect(),
            own_regular: exp_sum(&at_s.alpha, &step.beta),
            own_mask: exp_sum(&at_s.alpha, &step.gamma),
            spike: exp_sum(&at_s.alpha, &step.alpha),
        }
    }

    fn regular(&self) -> usize {
        self.log_q_regular.len()
    }
}

/// One reverse step's inputs at every position, on the host, all row-major over `[B, N]` positions.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StepInputs<'a> {
    /// `log p(x0)` `[B, N, K']`, not necessarily normalised.
    pub(crate) log_x0: &'a [f32],
    /// Added to `log_x0` (the constraints: `LOG_ZERO` on barred categories), `[B, N, K']`.
    pub(crate) bias: &'a [f32],
    /// The current ids `x_t` `[B, N]`, in `0..=K'` (`K'` is `[MASK]`).
    pub(crate) x_t: &'a [u32],
    /// One uniform number in `[0, 1)` per position `[B, N]`.
    pub(crate) uniforms: &'a [f32],
    /// Positions held at an id whatever is drawn (inpainting, fixed lengths), `[B, N]`.
    pub(crate) held: &'a [Option<u32>],
}

/// The ids of the next step: `x_s` drawn from `p(x_s | x_t)` for the jump `step`, or `x0` drawn from `p(x0)` itself
/// when `step` is `None` (the last step, `s = 0`), with the held positions at their ids.
///
/// # Panics
///
/// When the inputs' lengths disagree.
pub(crate) fn next_ids(inputs: StepInputs<'_>, regular: usize, step: Option<&StepConstants>) -> Vec<u32> {
    let positions = inputs.x_t.len();
    assert_eq!(inputs.log_x0.len(), positions * regular, "log p(x0) is not [positions, K']");
    assert_eq!(inputs.bias.len(), inputs.log_x0.len(), "the bias is not [positions, K']");
    assert_eq!(inputs.uniforms.len(), positions, "one uniform number per position");
    assert_eq!(inputs.held.len(), positions, "one held flag per position");
    if let Some(step) = step {
        assert_eq!(step.regular(), regular, "the jump is for another number of categories");
    }
    (0..positions)
        .into_par_iter()
        .map_init(
            || vec![0.0f32; regular + 1],
            |probs, p| match inputs.held[p] {
                Some(id) => id,
                None => {
                    let row = p * regular..(p + 1) * regular;
                    let (log_x0, bias) = (&inputs.log_x0[row.clone()], &inputs.bias[row]);
                    distribution(log_x0, bias, inputs.x_t[p], step, probs);
                    draw(probs, inputs.uniforms[p])
                }
            },
        )
        .collect()
}

/// The unnormalised distribution of the next id at one position, over the `C = K' + 1` categories (`[MASK]` last),
/// into `probs`: `p(x_s | x_t = x_t)` for a jump, `p(x0)` (with no `[MASK]`) for the last step. Zero where the
/// tensor path's [`sample_categorical`](crate::process::sample_categorical) would count a category impossible.
pub(crate) fn distribution(log_x0: &[f32], bias: &[f32], x_t: u32, step: Option<&StepConstants>, probs: &mut [f32]) {
    let regular = log_x0.len();
    let max = log_x0.iter().zip(bias).map(|(l, b)| l + b).fold(f32::NEG_INFINITY, f32::max);
    let (regular_probs, mask_prob) = probs.split_at_mut(regular);
    let Some(step) = step else {
        for ((p, l), b) in regular_probs.iter_mut().zip(log_x0).zip(bias) {
            *p = (l + b - max).exp();
        }
        mask_prob[0] = 0.0;
        return without_negligible(probs);
    };
    let i = x_t as usize;
    let from_mask = i == regular;
    // w_k = p(x0 = k) / q_t(i | k), up to one factor for the position; then the four sums over the candidates.
    let log_q = if from_mask { &step.log_q_mask } else { &step.log_q_regular };
    let mut sums = [0.0f32; 4];
    for (k, ((p, l), b)) in regular_probs.iter_mut().zip(log_x0).zip(bias).enumerate() {
        let log_q_k = if k == i { step.log_q_own[k] } else { log_q[k] };
        let w = (l + b - max - log_q_k).exp();
        *p = w;
        for (sum, c) in sums.iter_mut().zip(&step.sums[k]) {
            *sum += w * c;
        }
    }
    let [sum_alpha, sum_beta, sum_gamma, sum_mask] = sums;
    // p_j = w_j A_j (b_j or g_j) + the shared sum, plus the spike at j = i from a regular x_t; [MASK] only from [MASK].
    let (own, shared) = if from_mask { (&step.own_mask, sum_gamma) } else { (&step.own_regular, sum_beta) };
    let w_i = if from_mask { 0.0 } else { regular_probs[i] };
    for (p, own) in regular_probs.iter_mut().zip(own) {
        *p = *p * own + shared;
    }
    if !from_mask {
        regular_probs[i] += w_i * step.spike[i] + sum_alpha;
    }
    mask_prob[0] = if from_mask { sum_mask } else { 0.0 };
    without_negligible(probs);
}

/// Zeroes the categories below `e^NEGLIGIBLE_LOG_PROB` of the most likely one, as `sample_categorical` does.
fn without_negligible(probs: &mut [f32]) {
    let max = probs.iter().copied().fold(0.0f32, f32::max);
    let floor = max * NEGLIGIBLE_LOG_PROB.exp();
    for p in probs.iter_mut() {
        if *p < floor {
            *p = 0.0;
        }
    }
}

/// The category the uniform number `u` picks from unnormalised probabilities by inverse CDF, as
/// [`sample_categorical`](crate::process::sample_categorical): the number of cumulative sums at or below `u` times the
/// total (kept below the total).
pub(crate) fn draw(probs: &[f32], u: f32) -> u32 {
    let total: f32 = probs.iter().fold(0.0, |sum, p| sum + p);
    let threshold = (u * total).min(total * (1.0 - f32::EPSILON));
    let mut cdf = 0.0f32;
    for (j, p) in probs.iter().enumerate() {
        cdf += p;
        if cdf > threshold {
            return j as u32;
        }
    }
    (probs.len() - 1) as u32
}

#[cfg(test)]
mod tests {
    use burn::backend::NdArray;
    use burn::tensor::activation::log_softmax;
    use burn::tensor::{Int, Tensor, TensorData};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::process::{LogSchedule, posterior, sample_categorical};
    use crate::schedule::{PerCodeSchedule, ScheduleConfig};
    use crate::{DEFAULT_WARP_LAMBDA, LOG_ZERO};

    type Cpu = NdArray<f32>;

    /// One step's inputs at `positions` positions over `codes` codes: peaked random `log p(x0)`, `x_t` half
    /// `[MASK]`, `[PAD]` barred at every third position, uniforms including 0 and values near 1.
    struct Case {
        regular: usize,
        log_x0: Vec<f32>,
        bias: Vec<f32>,
        x_t: Vec<u32>,
        uniforms: Vec<f32>,
    }

    impl Case {
        fn new(codes: usize, positions: usize, seed: u64) -> Self {
            let regular = codes + 1;
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let log_x0 = (0..positions * regular).map(|_| 6.0 * rng.random::<f32>().powi(3) - 3.0).collect();
            let mut bias = vec![0.0; positions * regular];
            for p in (0..positions).step_by(3) {
                bias[p * regular + codes] = LOG_ZERO;
            }
            let x_t = (0..positions)
                .map(|p| if p % 2 == 0 { regular as u32 } else { rng.random_range(0..regular as u32) })
                .collect();
            let mut uniforms: Vec<f32> = (0..positions).map(|_| rng.random()).collect();
            uniforms[0] = 0.0;
            uniforms[1] = 1.0 - f32::EPSILON;
            Self { regular, log_x0, bias, x_t, uniforms }
        }

        fn positions(&self) -> usize {
            self.x_t.len()
        }

        fn inputs<'a>(&'a self, held: &'a [Option<u32>]) -> StepInputs<'a> {
            StepInputs { log_x0: &self.log_x0, bias: &self.bias, x_t: &self.x_t, uniforms: &self.uniforms, held }
        }

        /// The tensor path: the distribution of the next id `[positions, C]` (normalised) and the ids drawn.
        fn tensor_step(&self, schedule: &LogSchedule<Cpu>, t: usize, s: usize) -> (Vec<f32>, Vec<u32>) {
            let device = Default::default();
            let shape = [1, self.positions(), self.regular];
            let log_x0 = Tensor::<Cpu, 3>::from_data(TensorData::new(self.log_x0.clone(), shape), &device);
            let bias = Tensor::<Cpu, 3>::from_data(TensorData::new(self.bias.clone(), shape), &device);
            let log_x0 = log_softmax(log_x0 + bias, 2);
            let ids: Vec<i64> = self.x_t.iter().map(|&id| i64::from(id)).collect();
            let x_t = Tensor::<Cpu, 2, Int>::from_data(TensorData::new(ids, [1, self.positions()]), &device);
            let log_next = if s == 0 {
                Tensor::cat(vec![log_x0, Tensor::full([1, self.positions(), 1], LOG_ZERO, &device)], 2)
            } else {
                posterior(log_x0, x_t, &schedule.jump(t, s))
            };
            let uniforms =
                Tensor::<Cpu, 2>::from_data(TensorData::new(self.uniforms.clone(), [1, self.positions()]), &device);
            let drawn = sample_categorical(log_next.clone(), uniforms).into_data().convert::<i64>();
            let drawn = drawn.iter::<i64>().map(|id| id as u32).collect();
            (log_next.exp().into_data().to_vec::<f32>().expect("f32"), drawn)
        }
    }

    /// A schedule whose codes have different priorities, so that every category has coefficients of its own.
    fn schedule(codes: usize) -> LogSchedule<Cpu> {
        let priorities: Vec<f32> = (0..=codes).map(|k| ((k * 7919) % 101) as f32 / 100.0).collect();
        let schedule =
            PerCodeSchedule::from_priorities(&ScheduleConfig::new(), &priorities, DEFAULT_WARP_LAMBDA).expect("valid");
        LogSchedule::new(&schedule, &Default::default())
    }

    const JUMPS: [(usize, usize); 5] = [(100, 96), (100, 0), (57, 56), (20, 1), (3, 0)];

    #[test]
    fn the_distributions_are_the_tensor_paths() {
        let codes = 300;
        let schedule = schedule(codes);
        let case = Case::new(codes, 24, 1);
        let classes = case.regular + 1;
        for (t, s) in JUMPS {
            let (expected, _) = case.tensor_step(&schedule, t, s);
            let step = (s > 0).then(|| StepConstants::new(&schedule.jump_logs(t, s)));
            let mut probs = vec![0.0; classes];
            for p in 0..case.positions() {
                let row = p * case.regular..(p + 1) * case.regular;
                distribution(&case.log_x0[row.clone()], &case.bias[row], case.x_t[p], step.as_ref(), &mut probs);
                let total: f32 = probs.iter().sum();
                let want = &expected[p * classes..(p + 1) * classes];
                for (j, (ours, want)) in probs.iter().map(|q| q / total).zip(want).enumerate() {
                    assert!(
                        (ours - want).abs() <= 1e-5 + 1e-4 * want,
                        "jump {t} -> {s}, position {p}, category {j}: {ours} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_draws_are_the_tensor_paths_and_held_positions_keep_their_ids() {
        let codes = 200;
        let schedule = schedule(codes);
        for seed in 0..4 {
            let case = Case::new(codes, 96, seed);
            let free = vec![None; case.positions()];
            for (t, s) in JUMPS {
                let (_, expected) = case.tensor_step(&schedule, t, s);
                let step = (s > 0).then(|| StepConstants::new(&schedule.jump_logs(t, s)));
                let ids = next_ids(case.inputs(&free), case.regular, step.as_ref());
                assert_eq!(ids, expected, "seed {seed}, jump {t} -> {s}");
                // [PAD] (id `codes`) is barred at every third position.
                assert!(ids.iter().step_by(3).all(|&id| id as usize != codes));
                let mut held = free.clone();
                held[5] = Some(7);
                held[6] = Some(codes as u32);
                let with_held = next_ids(case.inputs(&held), case.regular, step.as_ref());
                assert_eq!((with_held[5], with_held[6]), (7, codes as u32));
                assert_eq!(with_held[..5], ids[..5]);
                assert_eq!(with_held[7..], ids[7..]);
            }
        }
    }

    #[test]
    fn a_draw_never_picks_an_impossible_category() {
        // Category 0 has e^-40 of the mass of the others: not even u = 0 draws it; u near 1 draws the last
        // possible category, not [MASK] behind it.
        let probs = [(-40.0f32).exp(), 0.5, 0.25, 0.25, 0.0];
        let mut cleaned = probs;
        without_negligible(&mut cleaned);
        assert_eq!(cleaned[0], 0.0);
        assert_eq!(draw(&cleaned, 0.0), 1);
        assert_eq!(draw(&cleaned, 0.6), 2);
        assert_eq!(draw(&cleaned, 1.0 - f32::EPSILON), 3);
        assert_eq!(draw(&cleaned, 1.0), 3);
    }
}
