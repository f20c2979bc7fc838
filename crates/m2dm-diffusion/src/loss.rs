//! Training losses of the discrete diffusion (M2DM eq. 10): the variational bound and VQ-Diffusion's auxiliary
//! `x_0` loss, following VQ-Diffusion's `_train_loss` (`image_synthesis/modeling/transformers/
//! diffusion_transformer.py`) with 1-based steps `t = 1..=T` (VQ-Diffusion's `t` is ours minus one).
//!
//! The network predicts `p_θ(x_0 | x_t)`; the model's reverse step is the [`posterior`] of that prediction, and the
//! target is the true posterior `q(x_{t−1} | x_t, x_0)` (the [`posterior`] of a one-hot `x_0`, computed here in
//! closed form: it takes at most three distinct values per position, so the KL needs of the model's posterior only
//! its sum of logs and two gathers). Importance sampling of `t` (VQ-Diffusion's `Lt_history`) is the trainer's
//! business: [`DiffusionLoss::vlb_per_row`] gives it the per-row terms.
//!
//! [`posterior`]: crate::process::posterior

use burn::prelude::*;

use crate::process::{LOG_ZERO, LogSchedule, Transition, posterior_parts};

/// The loss of one batch, each a one-element tensor `[1]` (nats per token) except the per-row terms.
#[derive(Debug, Clone)]
pub struct DiffusionLoss<B: Backend> {
    /// `vlb + aux_weight · aux`: what to minimise.
    pub total: Tensor<B, 1>,
    /// The bound's terms at the sampled steps, averaged over positions and batch: the KL of the true posterior
    /// from the model's for `t > 1`, the decoder NLL `−ln p_θ(x_0 | x_1)` for `t = 1`.
    pub vlb: Tensor<B, 1>,
    /// The auxiliary `x_0` loss `−ln p_θ(x_0 = true | x_t)` with VQ-Diffusion's adaptive weight `(1 − t/T) + 1`,
    /// averaged over positions and batch.
    pub aux: Tensor<B, 1>,
    /// The `vlb` terms of each row, averaged over its positions, `[B]` (for importance sampling of `t`).
    pub vlb_per_row: Tensor<B, 1>,
}

/// The VLB and auxiliary losses for true ids `x0` `[B, N]` (regular ids only), their noised version `x_t` `[B, N]`
/// at per-row steps `t` `[B]` (values in `1..=T`), and the network's `ln p_θ(x_0 | x_t)` `log_x0_pred` `[B, N, K']`
/// (a log-softmax over the `K'` regular categories).
///
/// Per position:
/// - `t > 1`: `KL(q(x_{t−1} | x_t, x_0) ‖ p_θ(x_{t−1} | x_t))`, summed over the `C` categories;
/// - `t = 1`: the decoder NLL `−ln p_θ(x_0 | x_1)`, read from the model's posterior at `s = 0` (which is
///   `p_θ(x_0 | x_1)` itself). It equals the KL above at `t = 1`, the true posterior being a delta at `x_0`; it is
///   kept separate as in VQ-Diffusion;
/// - aux: `KL(onehot(x_0) ‖ p_θ(x_0 | x_t)) = −ln p_θ(x_0 = true | x_t)`, weighted by `(1 − t/T) + 1` per row
///   (VQ-Diffusion's `adaptive_auxiliary_loss`; with its 0-based `t` its weight is `1/T` higher).
///
/// `vlb` and `aux` are the means over positions and batch, `total = vlb + aux_weight · aux`. The prior term at `T`
/// does not depend on θ; [`prior_kl`] reports it. Neither ids nor steps are checked here (they stay on the device).
///
/// # Shapes
///
/// - `x0`, `x_t`: `[batch, tokens]`
/// - `t`: `[batch]`
/// - `log_x0_pred`: `[batch, tokens, K']`
pub fn diffusion_loss<B: Backend>(
    schedule: &LogSchedule<B>,
    x0: Tensor<B, 2, Int>,
    x_t: Tensor<B, 2, Int>,
    t: Tensor<B, 1, Int>,
    log_x0_pred: Tensor<B, 3>,
    aux_weight: f32,
) -> DiffusionLoss<B> {
    let [batch, tokens] = x0.dims();
    let transition = schedule.transition(t.clone());
    let truth = OneHotPosterior::new(x0.clone(), x_t.clone(), &transition);
    let model = posterior_parts(log_x0_pred.clone(), x_t.clone(), &transition);

    // KL(q ‖ p_θ) = Σ_j q_j (ln q_j − ln p_j) over the at most three distinct values of q (see OneHotPosterior):
    // the background categories share one value, so their part needs only Σ_j ln p_j.
    let x0_index = x0.unsqueeze_dim::<3>(2);
    let xt_index = x_t.clamp_max(schedule.num_regular() as i64 - 1).unsqueeze_dim::<3>(2); // unused for [MASK]
    let log_sum = model.regular.clone().sum_dim(2); // [batch, tokens, 1]
    let at_x0 = model.regular.clone().gather(2, x0_index.clone());
    let at_xt = model.regular.gather(2, xt_index);
    let q = |log: &Tensor<B, 3>| log.clone().exp();
    let background = log_sum - at_x0.clone() - at_xt.clone() * truth.distinct_xt.clone();
    let kl = (truth.at_x0.clone() - at_x0.clone()) * q(&truth.at_x0)
        + (truth.at_xt.clone() - at_xt) * (q(&truth.at_xt) * truth.distinct_xt.clone())
        + (truth.at_mask.clone() - model.mask) * q(&truth.at_mask)
        + (truth.background.clone() * truth.count.clone() - background) * q(&truth.background); // [batch, tokens, 1]
    let decoder_nll = at_x0.neg();
    let first = t.clone().equal_elem(1).reshape([batch, 1, 1]).expand([batch, tokens, 1]);
    let terms = kl.mask_where(first, decoder_nll); // [batch, tokens, 1]
    let vlb_per_row = terms.clone().mean_dim(1).reshape([batch]);
    let vlb = terms.mean();

    let weight = t.float().div_scalar(schedule.steps() as f32).neg().add_scalar(2.0).reshape([batch, 1, 1]);
    let aux = (log_x0_pred.gather(2, x0_index).neg() * weight).mean();
    let total = vlb.clone() + aux.clone().mul_scalar(aux_weight);
    DiffusionLoss { total, vlb, aux, vlb_per_row }
}

/// The true posterior `q(x_s | x_t, x_0)` of a one-hot `x_0 = k` in closed form ([`posterior`] of
/// [`log_one_hot`] without the sums over candidates), as logs `[B, N, 1]` of its at most three distinct values.
/// With `a, b, g` the step's coefficients of category `k` and `A, B, G` its cumulative ones at `s` (module docs
/// of [`process`](crate::process)), unnormalised:
///
/// ```text
/// x_t = k:         j = k: (a + b)(A + B),   other regular j: b B
/// x_t = i ≠ k:     j = k: b (A + B),   j = i: (a + b) B,   other regular j: b B
/// x_t = [MASK]:    j = k: g (A + B),   other regular j: g B,   [MASK]: G
/// ```
///
/// normalised by their sum and clamped to `[LOG_ZERO, 0]` as [`posterior`] is.
///
/// [`posterior`]: crate::process::posterior
/// [`log_one_hot`]: crate::process::log_one_hot
#[derive(Debug, Clone)]
struct OneHotPosterior<B: Backend> {
    /// `ln q(x_s = j)` for each of the `count` regular `j` other than `x_0` and `x_t`.
    background: Tensor<B, 3>,
    /// How many regular categories share `background`: `K' − 1`, or `K' − 2` for a regular `x_t ≠ x_0`.
    count: Tensor<B, 3>,
    /// `ln q(x_s = x_0)`.
    at_x0: Tensor<B, 3>,
    /// `ln q(x_s = x_t)` where `x_t` is regular and not `x_0` (`distinct_xt` 1); meaningless elsewhere.
    at_xt: Tensor<B, 3>,
    /// 1 where `x_t` is regular and not `x_0`, 0 elsewhere.
    distinct_xt: Tensor<B, 3>,
    /// `ln q(x_s = [MASK])`: `LOG_ZERO` for a regular `x_t`.
    at_mask: Tensor<B, 3>,
}

impl<B: Backend> OneHotPosterior<B> {
    /// For true ids `x0` `[B, N]` (regular), `x_t` `[B, N]` (any category) and the transition `tr` of
    /// [`LogSchedule::transition`] or [`LogSchedule::jump`].
    fn new(x0: Tensor<B, 2, Int>, x_t: Tensor<B, 2, Int>, tr: &Transition<B>) -> Self {
        let [batch, tokens] = x0.dims();
        let regular = tr.step.alpha.dims()[2];
        let (step, at_s) = (tr.step.pick(x0.clone()), tr.at_s.pick(x0.clone())); // [batch, tokens, 1] each
        let is_mask = x_t.clone().equal_elem(regular as i64).unsqueeze_dim::<3>(2);
        let same = x_t.clone().equal(x0).unsqueeze_dim::<3>(2);
        let distinct = is_mask.clone().bool_or(same.clone()).bool_not();

        let background =
            (step.beta.clone() + at_s.beta.clone()).mask_where(is_mask.clone(), step.gamma.clone() + at_s.beta.clone());
        let at_x0 = (step.beta + at_s.keep.clone())
            .mask_where(same, step.keep.clone() + at_s.keep.clone())
            .mask_where(is_mask.clone(), step.gamma + at_s.keep);
        let at_xt = step.keep + at_s.beta;
        let at_mask = at_s.gamma;
        let count = Tensor::full([batch, tokens, 1], (regular - 1) as f32, &x_t.device())
            .mask_fill(distinct.clone(), (regular - 2) as f32);

        // The normaliser, stably: the terms that are present, less their maximum.
        let absent = -1.0e4;
        let terms = [
            background.clone() + count.clone().log(),
            at_x0.clone(),
            at_xt.clone().mask_fill(distinct.clone().bool_not(), absent),
            at_mask.clone().mask_fill(is_mask.clone().bool_not(), absent),
        ];
        let max = terms.iter().skip(1).fold(terms[0].clone(), |m, x| m.max_pair(x.clone()));
        let total = terms.into_iter().map(|x| (x - max.clone()).exp()).reduce(|a, b| a + b).expect("four terms");
        let log_z = max + total.log();
        let normalised = |x: Tensor<B, 3>| (x - log_z.clone()).clamp(LOG_ZERO, 0.0);
        Self {
            background: normalised(background),
            count,
            at_x0: normalised(at_x0),
            at_xt: normalised(at_xt),
            distinct_xt: distinct.float(),
            at_mask: normalised(at_mask).mask_fill(is_mask.bool_not(), LOG_ZERO),
        }
    }
}

/// The prior term of the bound, `KL(q(x_T | x_0) ‖ q(x_T))` summed over categories and averaged over the positions
/// of `x0` `[B, N]` (regular ids only), `[1]` in nats per token, with [`LogSchedule::log_prior`] as `q(x_T)`. It does
/// not depend on the network; it is small when `ᾱ_T` is.
pub fn prior_kl<B: Backend>(schedule: &LogSchedule<B>, x0: Tensor<B, 2, Int>) -> Tensor<B, 1> {
    let [batch, tokens] = x0.dims();
    let t = Tensor::<B, 1, Int>::full([batch], schedule.steps() as i64, schedule.device());
    let marginal = schedule.q_xt_given_x0(x0, t);
    let prior = schedule.log_prior().expand([batch, tokens, schedule.num_classes()]);
    (marginal.clone().exp() * (marginal - prior)).sum_dim(2).mean()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::process::{log_one_hot, posterior};
    use crate::{PerCodeSchedule, ScheduleConfig};
    use burn::backend::{Autodiff, NdArray};
    use burn::tensor::activation::log_softmax;

    type TestBackend = NdArray<f32>;
    type TestAutodiffBackend = Autodiff<TestBackend>;

    const PRIORITIES: [f32; 6] = [0.3, 0.8, 1.0, 1.5, 2.2, 1.2];
    const STEPS: usize = 20;

    fn schedule<B: Backend>() -> LogSchedule<B> {
        let config = ScheduleConfig::new().with_steps(STEPS);
        let schedule = PerCodeSchedule::from_priorities(&config, &PRIORITIES, 0.5).expect("valid");
        LogSchedule::new(&schedule, &Default::default())
    }

    fn ints<B: Backend, const D: usize>(values: &[i64], shape: [usize; D]) -> Tensor<B, D, Int> {
        Tensor::from_data(TensorData::new(values.to_vec(), shape), &Default::default())
    }

    fn scalar<B: Backend>(x: Tensor<B, 1>) -> f32 {
        x.into_scalar().elem()
    }

    /// Pseudo-random logits in [-2, 2).
    fn logits(count: usize, seed: u64) -> Vec<f32> {
        (0..count as u64)
            .map(|i| ((i.wrapping_mul(2654435761).wrapping_add(seed * 97)) % 1000) as f32 / 250.0 - 2.0)
            .collect()
    }

    /// A batch: rows at t = 1 (decoder NLL), 2, 11 and T; x_t mixes kept, replaced and masked tokens.
    fn batch<B: Backend>() -> (Tensor<B, 2, Int>, Tensor<B, 2, Int>, Tensor<B, 1, Int>) {
        let x0 = [0, 1, 2, 3, 4, 5, 5, 2];
        let xt = [0, 1, 6, 3, 0, 5, 6, 6];
        let rows = 4;
        let tile = |v: &[i64]| v.repeat(rows);
        (ints(&tile(&x0), [rows, 8]), ints(&tile(&xt), [rows, 8]), ints(&[1, 2, 11, STEPS as i64], [rows]))
    }

    #[test]
    fn a_perfect_prediction_has_zero_vlb_and_a_wrong_one_does_not() {
        let schedule = schedule::<TestBackend>();
        let (x0, xt, t) = batch::<TestBackend>();
        let perfect = log_one_hot(x0.clone(), 6);
        let loss = diffusion_loss(&schedule, x0.clone(), xt.clone(), t.clone(), perfect, 1.0);
        let (vlb, aux, total) = (scalar(loss.vlb), scalar(loss.aux), scalar(loss.total));
        assert!(vlb.abs() < 1e-5 && aux.abs() < 1e-5 && total.abs() < 1e-5, "{vlb} {aux} {total}");

        let soft = log_softmax(
            Tensor::<TestBackend, 3>::from_data(TensorData::new(logits(4 * 8 * 6, 1), [4, 8, 6]), &Default::default()),
            2,
        );
        let loss = diffusion_loss(&schedule, x0, xt, t, soft.clone(), 0.5);
        let per_row: Vec<f32> = loss.vlb_per_row.clone().into_data().to_vec().expect("f32");
        let (vlb, aux, total) = (scalar(loss.vlb), scalar(loss.aux), scalar(loss.total));
        assert!(per_row.iter().all(|&v| v > 1e-3), "{per_row:?}");
        assert!((per_row.iter().sum::<f32>() / 4.0 - vlb).abs() < 1e-5);
        assert!((total - (vlb + 0.5 * aux)).abs() < 1e-5);

        // aux by hand: −ln p(x0) per position, weighted 2 − t/T per row.
        let soft: Vec<f32> = soft.into_data().to_vec().expect("f32");
        let x0 = [0usize, 1, 2, 3, 4, 5, 5, 2];
        let mut expected = 0.0;
        for (row, t) in [1.0f32, 2.0, 11.0, STEPS as f32].into_iter().enumerate() {
            let weight = 2.0 - t / STEPS as f32;
            for (n, &k) in x0.iter().enumerate() {
                expected -= weight * soft[(row * 8 + n) * 6 + k];
            }
        }
        assert!((aux - expected / 32.0).abs() < 1e-5, "{aux} vs {}", expected / 32.0);
    }

    fn floats<B: Backend, const D: usize>(x: Tensor<B, D>) -> Vec<f32> {
        x.into_data().to_vec().expect("f32")
    }

    /// Every (x0, x_t) pair of the 6 regular categories and [MASK], at steps 1, 2, 11 and T.
    fn all_pairs() -> (Tensor<TestBackend, 2, Int>, Tensor<TestBackend, 2, Int>, Tensor<TestBackend, 1, Int>) {
        let pairs: Vec<(i64, i64)> = (0..6).flat_map(|k| (0..7).map(move |i| (k, i))).collect();
        let (x0, xt): (Vec<i64>, Vec<i64>) = pairs.into_iter().unzip();
        let rows = 4;
        let n = x0.len();
        (ints(&x0.repeat(rows), [rows, n]), ints(&xt.repeat(rows), [rows, n]), ints(&[1, 2, 11, STEPS as i64], [rows]))
    }

    #[test]
    fn the_closed_form_true_posterior_is_the_posterior_of_a_one_hot_x0() {
        let schedule = schedule::<TestBackend>();
        let (x0, xt, t) = all_pairs();
        let [rows, n] = x0.dims();
        let mut transitions = vec![(schedule.transition(t), rows)];
        transitions.extend([(100, 0), (20, 13), (5, 4)].map(|(t, s)| (schedule.jump(t.min(STEPS), s), 1)));
        for (transition, used_rows) in transitions {
            let (x0, xt) = (x0.clone().narrow(0, 0, used_rows), xt.clone().narrow(0, 0, used_rows));
            let generic = floats(posterior(log_one_hot(x0.clone(), 6), xt.clone(), &transition));
            let truth = OneHotPosterior::new(x0.clone(), xt.clone(), &transition);
            let [background, count, at_x0, at_xt, distinct, at_mask] =
                [truth.background, truth.count, truth.at_x0, truth.at_xt, truth.distinct_xt, truth.at_mask].map(floats);
            let (x0, xt) = (floats(x0.float()), floats(xt.float()));
            for p in 0..used_rows * n {
                let (k, i) = (x0[p] as usize, xt[p] as usize);
                let row = &generic[p * 7..(p + 1) * 7];
                let mut dense = [background[p]; 7];
                dense[6] = at_mask[p];
                if distinct[p] == 1.0 {
                    dense[i] = at_xt[p];
                }
                dense[k] = at_x0[p];
                let expected_count = if i != k && i < 6 { 4.0 } else { 5.0 };
                assert_eq!((count[p], distinct[p] == 1.0), (expected_count, i != k && i < 6), "position {p}");
                for j in 0..7 {
                    let (ours, theirs) = (f64::from(dense[j]).exp(), f64::from(row[j]).exp());
                    assert!(
                        (ours - theirs).abs() <= 1e-5 * theirs.max(1e-2),
                        "x0={k} x_t={i} j={j}: {dense:?} vs {row:?}"
                    );
                }
                let total: f64 = (0..7).map(|j| f64::from(dense[j]).exp()).sum();
                assert!((total - 1.0).abs() < 1e-5, "x0={k} x_t={i}: {total}");
            }
        }
    }

    #[test]
    fn the_vlb_equals_the_kl_of_the_generic_posteriors() {
        let schedule = schedule::<TestBackend>();
        let (x0, xt, t) = all_pairs();
        let [rows, n] = x0.dims();
        for seed in [1, 4] {
            let raw = Tensor::<TestBackend, 3>::from_data(
                TensorData::new(logits(rows * n * 6, seed).iter().map(|l| 3.0 * l).collect(), [rows, n, 6]),
                &Default::default(),
            );
            let pred = log_softmax(raw, 2);
            let loss = diffusion_loss(&schedule, x0.clone(), xt.clone(), t.clone(), pred.clone(), 1.0);
            let transition = schedule.transition(t.clone());
            let truth = posterior(log_one_hot(x0.clone(), 6), xt.clone(), &transition);
            let model = posterior(pred, xt.clone(), &transition);
            let kl = (truth.clone().exp() * (truth - model)).sum_dim(2).mean_dim(1).reshape([rows]);
            let (ours, generic) = (floats(loss.vlb_per_row), floats(kl));
            // Row 0 is t = 1, the decoder NLL; the others are KLs.
            for row in 1..rows {
                assert!(generic[row] > 1e-3, "{generic:?}");
                assert!((ours[row] - generic[row]).abs() <= 1e-5 * generic[row].max(1.0), "{ours:?} vs {generic:?}");
            }
        }
    }

    #[test]
    fn the_first_step_is_the_decoder_nll() {
        let schedule = schedule::<TestBackend>();
        let x0 = ints::<TestBackend, 2>(&[3, 1], [1, 2]);
        let xt = ints::<TestBackend, 2>(&[3, 6], [1, 2]);
        let probs = [[0.1f32, 0.1, 0.1, 0.5, 0.1, 0.1], [0.05, 0.6, 0.05, 0.1, 0.1, 0.1]];
        let log_probs: Vec<f32> = probs.iter().flatten().map(|p| p.ln()).collect();
        let pred = Tensor::<TestBackend, 3>::from_data(TensorData::new(log_probs, [1, 2, 6]), &Default::default());
        let loss = diffusion_loss(&schedule, x0, xt, ints(&[1], [1]), pred, 0.0);
        let expected = -(0.5f32.ln() + 0.6f32.ln()) / 2.0;
        assert!((scalar(loss.vlb) - expected).abs() < 1e-5);
        assert!((scalar(loss.aux) - expected * (2.0 - 1.0 / STEPS as f32)).abs() < 1e-5);
    }

    #[test]
    fn gradients_flow_to_the_prediction() {
        let device = Default::default();
        let schedule = schedule::<TestAutodiffBackend>();
        let (x0, xt, t) = batch::<TestAutodiffBackend>();
        let raw =
            Tensor::<TestAutodiffBackend, 3>::from_data(TensorData::new(logits(4 * 8 * 6, 3), [4, 8, 6]), &device)
                .require_grad();
        let pred = log_softmax(raw.clone(), 2);

        // The aux loss alone has the analytic gradient weight · (softmax − onehot) / (B·N).
        let loss = diffusion_loss(&schedule, x0.clone(), xt.clone(), t.clone(), pred.clone(), 1.0);
        let grads = (loss.aux.clone()).backward();
        let grad: Vec<f32> = raw.grad(&grads).expect("aux gradient").into_data().to_vec().expect("f32");
        let probs: Vec<f32> = pred.clone().exp().into_data().to_vec().expect("f32");
        let x0_ids = [0usize, 1, 2, 3, 4, 5, 5, 2];
        for (row, t) in [1.0f32, 2.0, 11.0, STEPS as f32].into_iter().enumerate() {
            for (n, &k) in x0_ids.iter().enumerate() {
                for c in 0..6 {
                    let i = (row * 8 + n) * 6 + c;
                    let expected = (2.0 - t / STEPS as f32) * (probs[i] - f32::from(c == k)) / 32.0;
                    assert!((grad[i] - expected).abs() < 1e-6, "row {row} n {n} c {c}: {} vs {expected}", grad[i]);
                }
            }
        }

        // The bound reaches every row's prediction, and only through finite numbers.
        // A backward pass consumes the graph: a fresh forward for the bound.
        let loss = diffusion_loss(&schedule, x0, xt, t, log_softmax(raw.clone(), 2), 1.0);
        let grads = loss.vlb.backward();
        let grad = raw.grad(&grads).expect("vlb gradient");
        let per_row: Vec<f32> =
            grad.clone().abs().sum_dim(2).sum_dim(1).reshape([4]).into_data().to_vec().expect("f32");
        let all: Vec<f32> = grad.into_data().to_vec().expect("f32");
        assert!(all.iter().all(|g| g.is_finite()));
        assert!(per_row.iter().all(|&g| g > 1e-4), "{per_row:?}");
    }

    #[test]
    fn the_vlb_gradient_matches_finite_differences() {
        let device = Default::default();
        let schedule = schedule::<TestAutodiffBackend>();
        let (x0, xt, t) = batch::<TestAutodiffBackend>();
        let values = logits(4 * 8 * 6, 5);
        let vlb_at = |values: Vec<f32>| {
            let raw = Tensor::<TestAutodiffBackend, 3>::from_data(TensorData::new(values, [4, 8, 6]), &device);
            let loss = diffusion_loss(&schedule, x0.clone(), xt.clone(), t.clone(), log_softmax(raw, 2), 0.0);
            f64::from(scalar(loss.vlb))
        };
        let raw = Tensor::<TestAutodiffBackend, 3>::from_data(TensorData::new(values.clone(), [4, 8, 6]), &device)
            .require_grad();
        let loss = diffusion_loss(&schedule, x0.clone(), xt.clone(), t.clone(), log_softmax(raw.clone(), 2), 0.0);
        let grads = loss.vlb.backward();
        let grad: Vec<f32> = raw.grad(&grads).expect("gradient").into_data().to_vec().expect("f32");
        // Entries of rows t = 2 (kept, replaced and masked x_t) and t = 11.
        for i in [48, 53, 61, 70, 95, 100, 130, 140] {
            let h = 1e-2;
            let (mut plus, mut minus) = (values.clone(), values.clone());
            plus[i] += h;
            minus[i] -= h;
            let numeric = (vlb_at(plus) - vlb_at(minus)) / (2.0 * f64::from(h));
            assert!(
                (f64::from(grad[i]) - numeric).abs() < 2e-4 + 0.02 * numeric.abs(),
                "{i}: {} vs {numeric}",
                grad[i]
            );
        }
    }

    #[test]
    fn the_prior_kl_matches_the_formula() {
        let kl_of = |config: &ScheduleConfig| {
            let per_code = PerCodeSchedule::from_priorities(config, &PRIORITIES, 0.5).expect("valid");
            let schedule = LogSchedule::<TestBackend>::new(&per_code, &Default::default());
            let kl = f64::from(scalar(prior_kl(&schedule, ints(&[0, 3, 5], [1, 3]))));
            // q(x_T | x0) = (ᾱ + β̄, β̄ ×5, γ̄), prior = ((1 − γ̄)/6 ×6, γ̄).
            let last = per_code.base().cumulative(config.steps);
            let prior = (1.0 - last.gamma) / 6.0;
            let keep = last.alpha + last.beta;
            (kl, keep * (keep / prior).ln() + 5.0 * last.beta * (last.beta / prior).ln())
        };
        // A schedule that keeps 30% at T: a clearly positive prior term.
        let (kl, expected) =
            kl_of(&ScheduleConfig::new().with_steps(STEPS).with_alpha_bar_end(0.3).with_gamma_bar_end(0.5));
        assert!(expected > 0.1 && (kl - expected).abs() < 1e-5, "{kl} vs {expected}");
        // The default schedule: ᾱ_T = 9e-6 makes it negligible.
        let (kl, expected) = kl_of(&ScheduleConfig::new().with_steps(STEPS));
        assert!((0.0..1e-6).contains(&kl.abs()) && expected < 1e-6, "{kl} vs {expected}");
    }
}
