//! The mask-and-replace diffusion process on tensors (M2DM §3.2–3.3): the forward marginal `q(x_t | x_0)`, the
//! posterior `p(x_s | x_t) = Σ_k q(x_s | x_t, x_0 = k) · p(x_0 = k)`, forward sampling and categorical sampling.
//!
//! Distributions are log-probabilities with logs of zero clamped to [`LOG_ZERO`], as in VQ-Diffusion
//! (`image_synthesis/modeling/transformers/diffusion_transformer.py`: `q_pred`, `q_pred_one_timestep`,
//! `q_posterior`), but with one schedule per regular category (DESIGN.md §5): given a candidate `x_0 = k` the chain
//! runs on category `k`'s coefficients, so the posterior stays a sum over `K'` candidates, O(K') per position. No
//! `K' × K'` transition matrix is ever built. The posterior's sums over candidates are taken in probability space
//! (one exponential and one logarithm per entry; see [`posterior_parts`] for why that neither overflows nor loses
//! the small entries), and the forward sample is drawn in closed form ([`q_sample`]).
//!
//! # Layout
//!
//! - Token ids `Tensor<B, 2, Int>` `[B, N]`: codes `0..K`, `[PAD] = K`, `[MASK] = K + 1` (see the
//!   [crate docs](crate#categories)); `K' = K + 1` regular categories, `C = K + 2` categories.
//! - Log-probabilities are channels-last: `[B, N, C]` for distributions of `x_t`, `x_s`, and `[B, N, K']` for
//!   `p(x_0)` (the network's output, a log-softmax over `K'`).
//! - Steps `t` are `Tensor<B, 1, Int>` `[B]` with values in `1..=T` for training; sampling jumps between plain
//!   `usize` steps ([`LogSchedule::jump`]).
//!
//! # The posterior
//!
//! Per position with `x_t = i`, and per candidate `k` with `a_k, b_k, g_k` the coefficients of the step (or jump)
//! `s → t`, `A_k, B_k, G_k` the cumulative ones at `s`, and `q_t(i | k)` the cumulative marginal at `t`:
//!
//! ```text
//! w_k = p(x_0 = k) / q_t(i | k),    q_t(i | k) = ᾱ^k_t·[i = k] + β̄^k_t (regular i),  γ̄^k_t (i = [MASK])
//! regular i:  p(x_s = j)      = [j = i]·(w_i a_i A_i + Σ_k w_k a_k B_k) + w_j b_j A_j + Σ_k w_k b_k B_k
//!             p(x_s = [MASK]) = 0
//! i = [MASK]: p(x_s = j)      = w_j g_j A_j + Σ_k w_k g_k B_k
//!             p(x_s = [MASK]) = Σ_k w_k G_k
//! ```
//!
//! (regular `j`), from `q(x_t = i | x_s = j, x_0 = k) = a_k·[i = j] + b_k` for regular `i, j`, `0` for regular `i`
//! and `j = [MASK]`, `g_k` for `i = [MASK]` and regular `j`, `1` from `[MASK]` to `[MASK]`. With a one-hot `p(x_0)`
//! this is the true posterior `q(x_s | x_t, x_0)`; at `s = 0` it is `p(x_0)` itself.

use burn::prelude::*;
use burn::tensor::IndexingUpdateOp;
use m2dm_core::ops;
use rayon::prelude::*;

use crate::{Coefficients, PerCodeSchedule};

/// Log of zero: logs of probabilities are clamped from below to this value, as in VQ-Diffusion (`-70`, so
/// `exp(LOG_ZERO) ≈ 4e-31`, far below any probability the schedules produce and far above f32's smallest normal).
pub const LOG_ZERO: f32 = -70.0;

/// Relative log-probability below which [`sample_categorical`] treats a category as impossible (`exp(-35) ≈ 6e-16`,
/// below what an f32 cumulative sum near 1 can resolve). This keeps clamped zeros ([`LOG_ZERO`]) from ever being
/// drawn, even for a uniform number of exactly 0.
pub(crate) const NEGLIGIBLE_LOG_PROB: f32 = LOG_ZERO / 2.0;

/// `ln x` clamped from below to [`LOG_ZERO`] (`LOG_ZERO` for `x ≤ 0`), computed in f64.
fn clamped_ln(x: f64) -> f32 {
    if x > 0.0 { x.ln().max(f64::from(LOG_ZERO)) as f32 } else { LOG_ZERO }
}

/// `ln(eᵃ + eᵇ)` element-wise, computed stably as `max(a, b) + ln(1 + e^{−|a − b|})`.
pub fn log_add_exp<B: Backend, const D: usize>(a: Tensor<B, D>, b: Tensor<B, D>) -> Tensor<B, D> {
    let max = a.clone().max_pair(b.clone());
    max + (a - b).abs().neg().exp().log1p()
}

/// `ln Σ exp(x)` over `dim`, kept as a dimension of size 1, computed stably by subtracting the maximum.
pub fn log_sum_exp<B: Backend, const D: usize>(x: Tensor<B, D>, dim: usize) -> Tensor<B, D> {
    let max = x.clone().max_dim(dim);
    max.clone() + (x - max).exp().sum_dim(dim).log()
}

/// Boolean one-hot `[B, N, classes]` of `ids` `[B, N]`: `true` where the category equals the id (all `false` for an
/// id `≥ classes`, e.g. `[MASK]` against the `K'` regular categories).
fn id_mask<B: Backend>(ids: Tensor<B, 2, Int>, classes: usize) -> Tensor<B, 3, Bool> {
    let [batch, tokens] = ids.dims();
    let shape = [batch, tokens, classes];
    let categories = Tensor::<B, 1, Int>::arange(0..classes as i64, &ids.device()).reshape([1, 1, classes]);
    categories.expand(shape).equal(ids.unsqueeze_dim::<3>(2).expand(shape))
}

/// Log one-hot `[B, N, classes]` of token ids `[B, N]`: `0` at the id, [`LOG_ZERO`] elsewhere (all `LOG_ZERO` for
/// an id `≥ classes`).
///
/// # Shapes
///
/// - `ids`: `[batch, tokens]`, integer ids
/// - output: `[batch, tokens, classes]`
pub fn log_one_hot<B: Backend>(ids: Tensor<B, 2, Int>, classes: usize) -> Tensor<B, 3> {
    let [batch, tokens] = ids.dims();
    let device = ids.device();
    let hit = id_mask(ids, classes);
    Tensor::full([batch, tokens, classes], LOG_ZERO, &device).mask_fill(hit, 0.0)
}

/// Logs of the coefficients of one mask-and-replace transition per regular category `k`, each broadcastable to
/// `[B, N, K']` (shaped `[B, 1, K']` or `[1, 1, K']`), clamped to [`LOG_ZERO`].
///
/// For a cumulative transition these are `ln ᾱ^k_t`, `ln β̄^k_t`, `ln γ̄^k_t`; for one step (or a jump) `ln α^k`,
/// `ln β^k`, `ln γ^k`. See [`Coefficients`].
#[derive(Debug, Clone)]
pub struct LogCoefficients<B: Backend> {
    /// `ln α`: the keep coefficient beyond the uniform part.
    pub alpha: Tensor<B, 3>,
    /// `ln β`: the probability of each regular category under uniform replacement.
    pub beta: Tensor<B, 3>,
    /// `ln γ`: the probability of `[MASK]`.
    pub gamma: Tensor<B, 3>,
    /// `ln(α + β)`: the probability of staying the same regular category (computed in f64, not from the f32 logs).
    pub keep: Tensor<B, 3>,
}

/// The values of [`LogCoefficients`] on the host: one f32 log per regular category, as the tensors hold them.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CoefficientLogs {
    pub(crate) alpha: Vec<f32>,
    pub(crate) beta: Vec<f32>,
    pub(crate) gamma: Vec<f32>,
    pub(crate) keep: Vec<f32>,
}

impl CoefficientLogs {
    /// The logs of one set of coefficients per regular category, each computed in f64 and rounded once (in
    /// parallel: the sampler's host step asks for 12 · K' of them at every step).
    fn new(coefficients: &[Coefficients]) -> Self {
        let logs =
            |f: &(dyn Fn(&Coefficients) -> f64 + Sync)| coefficients.par_iter().map(|c| clamped_ln(f(c))).collect();
        Self {
            alpha: logs(&|c| c.alpha),
            beta: logs(&|c| c.beta),
            gamma: logs(&|c| c.gamma),
            keep: logs(&|c| c.alpha + c.beta),
        }
    }

    /// Uploads the logs as `[1, 1, K']` tensors.
    fn upload<B: Backend>(&self, device: &B::Device) -> LogCoefficients<B> {
        let upload = |values: &[f32]| Tensor::from_data(TensorData::new(values.to_vec(), [1, 1, values.len()]), device);
        LogCoefficients {
            alpha: upload(&self.alpha),
            beta: upload(&self.beta),
            gamma: upload(&self.gamma),
            keep: upload(&self.keep),
        }
    }
}

/// A [`Transition`] for the whole batch on the host ([`LogSchedule::jump_logs`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TransitionLogs {
    pub(crate) at_t: CoefficientLogs,
    pub(crate) at_s: CoefficientLogs,
    pub(crate) step: CoefficientLogs,
}

impl<B: Backend> LogCoefficients<B> {
    /// The coefficients of category `ids[b, n]` at each position, `[B, N, 1]` each: a gather from the `[B or 1, 1,
    /// K']` coefficients (row `b`, or the one row), for formulas that need a position's own category only.
    ///
    /// # Shapes
    ///
    /// - `ids`: `[batch, tokens]`, regular ids (`< K'`; not checked)
    /// - output: `[batch, tokens, 1]` each
    pub fn pick(&self, ids: Tensor<B, 2, Int>) -> Self {
        let pick = |x: &Tensor<B, 3>| pick(x, ids.clone());
        Self { alpha: pick(&self.alpha), beta: pick(&self.beta), gamma: pick(&self.gamma), keep: pick(&self.keep) }
    }
}

/// `x[b or 0, 0, ids[b, n]]` `[B, N, 1]` of coefficients `x` `[B or 1, 1, K']` (see [`LogCoefficients::pick`]).
fn pick<B: Backend>(x: &Tensor<B, 3>, ids: Tensor<B, 2, Int>) -> Tensor<B, 3> {
    let [batch, tokens] = ids.dims();
    let [rows, _, regular] = x.dims();
    let index = if rows == 1 {
        ids
    } else {
        let row_start = Tensor::<B, 1, Int>::arange(0..rows as i64, &ids.device()).mul_scalar(regular as i64);
        row_start.reshape([rows, 1]).expand([batch, tokens]) + ids
    };
    x.clone().reshape([rows * regular]).select(0, index.reshape([batch * tokens])).reshape([batch, tokens, 1])
}

/// Everything the posterior needs for one transition `s ← t` (`s < t`), per regular category `k` and broadcastable
/// to `[B, N, K']`: the logs of the cumulative coefficients at `t` and at `s`, and of the coefficients of the step
/// (or jump) from `s` to `t`, `q(x_t | x_s, x_0 = k)`.
///
/// Made by [`LogSchedule::transition`] (one step per batch row) or [`LogSchedule::jump`] (any `s < t`, one for the
/// whole batch).
#[derive(Debug, Clone)]
pub struct Transition<B: Backend> {
    /// `ln ᾱ^k_t`, `ln β̄^k_t`, `ln γ̄^k_t`: the marginal `q(x_t | x_0 = k)`.
    pub at_t: LogCoefficients<B>,
    /// `ln ᾱ^k_s`, `ln β̄^k_s`, `ln γ̄^k_s`: the marginal `q(x_s | x_0 = k)`.
    pub at_s: LogCoefficients<B>,
    /// The coefficients of `q(x_t | x_s, x_0 = k)`: one step α^k_t, β^k_t, γ^k_t for `s = t − 1`, or the jump of
    /// [`PerCodeSchedule::jump`].
    pub step: LogCoefficients<B>,
}

/// Tables `[T + 1, K']` of logs of coefficients, row `t`, column `k`.
#[derive(Debug, Clone)]
struct LogTables<B: Backend> {
    alpha: Tensor<B, 2>,
    beta: Tensor<B, 2>,
    gamma: Tensor<B, 2>,
    keep: Tensor<B, 2>,
}

impl<B: Backend> LogTables<B> {
    /// Tables of `coefficients(k, t)` for `t = 0..=T`, `k = 0..K'`.
    fn new(
        steps: usize,
        regular: usize,
        coefficients: impl Fn(usize, usize) -> Coefficients,
        device: &B::Device,
    ) -> Self {
        let all: Vec<Coefficients> =
            (0..=steps).flat_map(|t| (0..regular).map(move |k| (k, t))).map(|(k, t)| coefficients(k, t)).collect();
        let upload = |f: &dyn Fn(&Coefficients) -> f64| {
            let values: Vec<f32> = all.iter().map(|c| clamped_ln(f(c))).collect();
            Tensor::from_data(TensorData::new(values, [steps + 1, regular]), device)
        };
        Self {
            alpha: upload(&|c| c.alpha),
            beta: upload(&|c| c.beta),
            gamma: upload(&|c| c.gamma),
            keep: upload(&|c| c.alpha + c.beta),
        }
    }

    /// Rows `t` (`[B]`) as `[B, 1, K']`.
    fn rows(&self, t: Tensor<B, 1, Int>) -> LogCoefficients<B> {
        let pick = |table: &Tensor<B, 2>| table.clone().select(0, t.clone()).unsqueeze_dim::<3>(1);
        LogCoefficients {
            alpha: pick(&self.alpha),
            beta: pick(&self.beta),
            gamma: pick(&self.gamma),
            keep: pick(&self.keep),
        }
    }
}

/// The log coefficient tables of a [`PerCodeSchedule`] on a device: `[T + 1, K']` tensors of the cumulative
/// `ln ᾱ^k_t`, `ln β̄^k_t`, `ln γ̄^k_t` and of the one-step `ln α^k_t`, `ln β^k_t`, `ln γ^k_t` (clamped to
/// [`LOG_ZERO`]; row 0 is the identity), plus the f64 schedule for jumps between arbitrary steps.
///
/// The logs are computed in f64 and rounded once to f32.
#[derive(Debug, Clone)]
pub struct LogSchedule<B: Backend> {
    schedule: PerCodeSchedule,
    cumulative: LogTables<B>,
    one_step: LogTables<B>,
    device: B::Device,
}

impl<B: Backend> LogSchedule<B> {
    /// Uploads the tables of `schedule` to `device`.
    pub fn new(schedule: &PerCodeSchedule, device: &B::Device) -> Self {
        let (steps, regular) = (schedule.steps(), schedule.num_regular());
        Self {
            cumulative: LogTables::new(steps, regular, |k, t| schedule.cumulative(k, t), device),
            one_step: LogTables::new(steps, regular, |k, t| schedule.one_step(k, t), device),
            schedule: schedule.clone(),
            device: device.clone(),
        }
    }

    /// The f64 schedule the tables were made from.
    pub fn schedule(&self) -> &PerCodeSchedule {
        &self.schedule
    }

    /// The device the tables live on.
    pub fn device(&self) -> &B::Device {
        &self.device
    }

    /// Number of diffusion steps `T`.
    pub fn steps(&self) -> usize {
        self.schedule.steps()
    }

    /// Number of codes `K`.
    pub fn num_codes(&self) -> usize {
        self.schedule.num_codes()
    }

    /// Number of regular categories `K' = K + 1`: the last dimension of `p(x_0)`.
    pub fn num_regular(&self) -> usize {
        self.schedule.num_regular()
    }

    /// Number of categories `C = K + 2`: the last dimension of distributions of `x_t`.
    pub fn num_classes(&self) -> usize {
        self.schedule.num_regular() + 1
    }

    /// Id of `[MASK]`: `K + 1`.
    pub fn mask_id(&self) -> usize {
        self.schedule.num_regular()
    }

    /// The transition `t − 1 ← t` for each batch row: rows of the tables gathered at `t` `[B]` (values in `1..=T`)
    /// and `t − 1`, shaped `[B, 1, K']` to broadcast against `[B, N, K']`.
    ///
    /// Steps outside `1..=T` are not checked here (the tensor stays on the device): ndarray panics on them, other
    /// backends may read garbage.
    pub fn transition(&self, t: Tensor<B, 1, Int>) -> Transition<B> {
        let previous = t.clone().sub_scalar(1);
        Transition {
            at_t: self.cumulative.rows(t.clone()),
            at_s: self.cumulative.rows(previous),
            step: self.one_step.rows(t),
        }
    }

    /// The jump `s ← t` (`0 ≤ s < t ≤ T`) for a whole batch, as fast sampling uses to skip steps: the coefficients of
    /// `q(x_t | x_s, x_0 = k)` from the cumulative ones ([`PerCodeSchedule::jump`]: `α = ᾱ_t/ᾱ_s`,
    /// `1 − γ = (1 − γ̄_t)/(1 − γ̄_s)`, `β = (1 − α − γ)/K'`), computed in f64 and uploaded, shaped `[1, 1, K']`.
    /// `jump(t, t − 1)` is the one-step [`transition`](Self::transition) at `t`.
    ///
    /// # Panics
    ///
    /// Unless `s < t ≤ T`.
    pub fn jump(&self, t: usize, s: usize) -> Transition<B> {
        let logs = self.jump_logs(t, s);
        Transition {
            at_t: logs.at_t.upload(&self.device),
            at_s: logs.at_s.upload(&self.device),
            step: logs.step.upload(&self.device),
        }
    }

    /// The values of [`jump`](Self::jump)`(t, s)` on the host, for the sampler's host step.
    ///
    /// # Panics
    ///
    /// Unless `s < t ≤ T`.
    pub(crate) fn jump_logs(&self, t: usize, s: usize) -> TransitionLogs {
        assert!(s < t && t <= self.steps(), "a jump needs 0 <= s < t <= T = {}, got s = {s}, t = {t}", self.steps());
        let regular = self.num_regular();
        let coefficients = |f: &(dyn Fn(usize) -> Coefficients + Sync)| {
            let values: Vec<Coefficients> = (0..regular).into_par_iter().map(f).collect();
            CoefficientLogs::new(&values)
        };
        TransitionLogs {
            at_t: coefficients(&|k| self.schedule.cumulative(k, t)),
            at_s: coefficients(&|k| self.schedule.cumulative(k, s)),
            step: coefficients(&|k| self.schedule.jump(k, s, t)),
        }
    }

    /// `ln q(x_t | x_0)` `[B, N, C]` at per-row steps `t` `[B]` (values in `0..=T`; 0 is the identity) for token ids
    /// `x_0` `[B, N]`, each position on the schedule of its own category `x_0`:
    /// `ln(ᾱ^k_t + β̄^k_t)` at `k = x_0`, `ln β̄^k_t` at the other regular categories, `ln γ̄^k_t` at `[MASK]`.
    ///
    /// `x_0` must hold regular ids only (`< K'`); neither it nor `t` is checked here (see
    /// [`transition`](Self::transition)).
    ///
    /// # Shapes
    ///
    /// - `x0`: `[batch, tokens]`
    /// - `t`: `[batch]`
    /// - output: `[batch, tokens, K + 2]`
    pub fn q_xt_given_x0(&self, x0: Tensor<B, 2, Int>, t: Tensor<B, 1, Int>) -> Tensor<B, 3> {
        let [batch, tokens] = x0.dims();
        let at = self.cumulative_at(x0.clone(), t); // [batch, tokens, 1] each
        // ln β̄ everywhere, raised to ln(ᾱ + β̄) at x_0 (one scatter; the sum rounds to about 1e-6 of ln β̄).
        let own = at.keep - at.beta.clone();
        let regular_part = at.beta.expand([batch, tokens, self.num_regular()]).scatter(
            2,
            x0.unsqueeze_dim::<3>(2),
            own,
            IndexingUpdateOp::Add,
        ); // [batch, tokens, K']
        Tensor::cat(vec![regular_part, at.gamma], 2)
    }

    /// The cumulative coefficients at `t` `[B]` of each position's own category `x0` `[B, N]`, `[B, N, 1]` each.
    fn cumulative_at(&self, x0: Tensor<B, 2, Int>, t: Tensor<B, 1, Int>) -> LogCoefficients<B> {
        let [batch, tokens] = x0.dims();
        let (regular, rows) = (self.num_regular(), self.steps() + 1);
        // Flat index t·K' + x0 into the [T + 1, K'] tables, one per position.
        let row_start = t.mul_scalar(regular as i64).reshape([batch, 1]).expand([batch, tokens]);
        let index = (row_start + x0).reshape([batch * tokens]);
        let pick = |table: &Tensor<B, 2>| {
            table.clone().reshape([rows * regular]).select(0, index.clone()).reshape([batch, tokens, 1])
        };
        let c = &self.cumulative;
        LogCoefficients { alpha: pick(&c.alpha), beta: pick(&c.beta), gamma: pick(&c.gamma), keep: pick(&c.keep) }
    }

    /// `ln q(x_T)` `[1, 1, C]`: the prior the sampler starts from, `γ̄_T` on `[MASK]` and `(1 − γ̄_T)/K'` on every
    /// regular category.
    ///
    /// `q(x_T | x_0)` is the same for every category's schedule (they all end at the base schedule's terminal
    /// values) and depends on `x_0` only through `ᾱ_T` (`9e-6` by default), which this prior spreads uniformly: it
    /// is `q(x_T | x_0)` averaged over a uniform `x_0`. Also the reference of [`prior_kl`](crate::loss::prior_kl).
    pub fn log_prior(&self) -> Tensor<B, 3> {
        let last = self.schedule.base().cumulative(self.steps());
        let regular = self.num_regular();
        let mut values = vec![clamped_ln((1.0 - last.gamma) / regular as f64); regular];
        values.push(clamped_ln(last.gamma));
        Tensor::from_data(TensorData::new(values, [1, 1, regular + 1]), &self.device)
    }
}

/// `ln p(x_s | x_t) = ln Σ_k q(x_s | x_t, x_0 = k) · p(x_0 = k)` `[B, N, C]` for `ln p(x_0)` `[B, N, K']`
/// (normalised over `K'`, so every entry `≤ 0`) and `x_t` ids `[B, N]` in `0..C`, for the transition `tr` (see the
/// [module docs](self) for the formulas). O(K') per position.
///
/// With a one-hot `log_x0` (`LOG_ZERO` elsewhere, [`log_one_hot`]) this is the true posterior `q(x_s | x_t, x_0)`;
/// for `s = 0` the result is `p(x_0)` itself with `[MASK]` at `LOG_ZERO`. The result is renormalised over `C` (it
/// sums to 1 in exact arithmetic) and clamped to `[LOG_ZERO, 0]` (up to the rounding of `ln e^LOG_ZERO`).
/// Differentiable in `log_x0`.
///
/// It is computed in probability space, with two transcendental functions per entry (see
/// [`posterior_parts`]); the candidates' sums are one matrix product.
///
/// # Shapes
///
/// - `log_x0`: `[batch, tokens, K']`
/// - `x_t`: `[batch, tokens]`
/// - the coefficients of `tr`: `[batch or 1, 1, K']`
/// - output: `[batch, tokens, K' + 1]`
pub fn posterior<B: Backend>(log_x0: Tensor<B, 3>, x_t: Tensor<B, 2, Int>, tr: &Transition<B>) -> Tensor<B, 3> {
    let parts = posterior_parts(log_x0, x_t, tr);
    Tensor::cat(vec![parts.regular, parts.mask], 2)
}

/// [`posterior`] split at `[MASK]`: the regular categories and the `[MASK]` column, each normalised over all `C`
/// (so the loss can read them without the concatenation).
#[derive(Debug, Clone)]
pub struct PosteriorParts<B: Backend> {
    /// `ln p(x_s = j | x_t)` for the regular `j`, `[B, N, K']`.
    pub regular: Tensor<B, 3>,
    /// `ln p(x_s = [MASK] | x_t)`, `[B, N, 1]` (`LOG_ZERO` where `x_t` is regular).
    pub mask: Tensor<B, 3>,
}

/// `e^LOG_ZERO`: probabilities are clamped from below to it before their logarithm.
const PROB_ZERO: f32 = 3.975_449_7e-31;

/// [`posterior`], without the final concatenation.
///
/// Per position with `x_t = i`, the unnormalised candidate weights `w_k = p(x_0 = k) / q_t(i | k)` are one
/// exponential, `exp(ln p(x_0 = k) − ln q_t(i | k))`: as `ln p(x_0) ≤ 0` and `ln q_t ≥ LOG_ZERO`, `w_k ≤ e^70`,
/// and `Σ_k w_k q_t(i | k) = Σ_k p(x_0 = k) = 1`, so the weighted sums are of order one and never overflow (nor
/// underflow above `e^LOG_ZERO` of the result). The four sums over the candidates (`Σ w a B`, `Σ w b B`,
/// `Σ w g B`, `Σ w G`) are one product of `w` `[B, N, K']` with a `[K', 4]` coefficient matrix; the result is
/// `w_j · D_j + E` (plus the `[j = i]` term) with per-row `D`, `E`, normalised by its sum, and one logarithm.
pub fn posterior_parts<B: Backend>(
    log_x0: Tensor<B, 3>,
    x_t: Tensor<B, 2, Int>,
    tr: &Transition<B>,
) -> PosteriorParts<B> {
    let [batch, tokens, regular] = log_x0.dims();
    let (at_t, at_s, step) = (&tr.at_t, &tr.at_s, &tr.step);

    let is_mask = x_t.clone().equal_elem(regular as i64).unsqueeze_dim::<3>(2); // [batch, tokens, 1]
    let on_mask = is_mask.clone().float();
    let off_mask = on_mask.clone().neg().add_scalar(1.0);
    // One of two [batch or 1, 1, K'] constants per row, exactly: the first for a regular x_t, the second for [MASK].
    let per_row =
        |regular_xt: Tensor<B, 3>, mask_xt: Tensor<B, 3>| regular_xt * off_mask.clone() + mask_xt * on_mask.clone();
    let at_i = x_t.clamp_max(regular as i64 - 1).unsqueeze_dim::<3>(2); // [batch, tokens, 1]; unused for [MASK]
    let pick_i = |x: &Tensor<B, 3>| pick(x, at_i.clone().squeeze_dim::<2>(2));

    // w_k = p(x_0 = k) / q(x_t = i | x_0 = k), with q as in the module docs (a constant: no gradient): ln β̄_k, but
    // ln(ᾱ_i + β̄_i) at k = i, for a regular x_t; ln γ̄_k for [MASK].
    let to_keep = (pick_i(&at_t.keep) - pick_i(&at_t.beta)).mask_fill(is_mask.clone(), 0.0);
    let log_q = per_row(at_t.beta.clone(), at_t.gamma.clone()).scatter(2, at_i.clone(), to_keep, IndexingUpdateOp::Add);
    let w = (log_x0 - log_q).exp(); // [batch, tokens, K']

    // Σ_k w_k a_k B_k, Σ_k w_k b_k B_k, Σ_k w_k g_k B_k, Σ_k w_k G_k: one product with [K', 4] per row.
    let coefficients = Tensor::cat(
        vec![
            step.alpha.clone() + at_s.beta.clone(),
            step.beta.clone() + at_s.beta.clone(),
            step.gamma.clone() + at_s.beta.clone(),
            at_s.gamma.clone(),
        ],
        1,
    )
    .exp()
    .swap_dims(1, 2); // [batch or 1, K', 4]
    let sums = if coefficients.dims()[0] == batch {
        ops::matmul(w.clone(), coefficients)
    } else {
        ops::reshape(
            ops::matmul(ops::reshape(w.clone(), [1, batch * tokens, regular]), coefficients),
            [batch, tokens, 4],
        )
    }; // [batch, tokens, 4]
    let sum = |c: usize| sums.clone().narrow(2, c, 1); // [batch, tokens, 1]
    let (sum_alpha, sum_beta, sum_gamma, sum_mask) = (sum(0), sum(1), sum(2), sum(3));

    // Regular x_t = i, regular j: w_j A_j b_j + Σ_k w_k b_k B_k, plus w_i A_i a_i + Σ_k w_k a_k B_k at j = i.
    // x_t = [MASK]: w_j A_j g_j + Σ_k w_k g_k B_k.
    let own = |c: &Tensor<B, 3>| (at_s.alpha.clone() + c.clone()).exp();
    let per_j = per_row(own(&step.beta), own(&step.gamma)); // [batch, tokens, K'], a constant
    let shared = sum_beta.mask_where(is_mask.clone(), sum_gamma); // [batch, tokens, 1]
    let w_i = w.clone().gather(2, at_i.clone());
    let spike =
        (w_i * pick_i(&(at_s.alpha.clone() + step.alpha.clone())).exp() + sum_alpha).mask_fill(is_mask.clone(), 0.0);
    let p = (w * per_j + shared).scatter(2, at_i, spike, IndexingUpdateOp::Add); // [batch, tokens, K']
    // [MASK] at s: Σ_k w_k G_k from [MASK]; impossible from a regular x_t.
    let not_mask = is_mask.bool_not();
    let mask_p = sum_mask.mask_fill(not_mask.clone(), 0.0);
    let inverse = (p.clone().sum_dim(2) + mask_p.clone()).recip(); // [batch, tokens, 1]
    let regular_part = (p * inverse.clone()).clamp(PROB_ZERO, 1.0).log();
    let mask_part = (mask_p * inverse).clamp(PROB_ZERO, 1.0).log().mask_fill(not_mask, LOG_ZERO);
    PosteriorParts { regular: regular_part, mask: mask_part }
}

/// Draws one category per position from log-probabilities `[B, N, C']` with one uniform number per position
/// (`uniforms` `[B, N]` in `[0, 1)`), by inverse CDF: the smallest category whose cumulative probability exceeds
/// `u` times the total.
///
/// The uniforms come from the caller's seeded RNG, so sampling is deterministic for a seed on every backend (up to
/// rounding of the cumulative sum at category boundaries). The log-probabilities need not be normalised;
/// categories whose probability relative to the most likely one is below `e^-35` (such as [`LOG_ZERO`] entries)
/// are never drawn.
///
/// # Shapes
///
/// - `log_probs`: `[batch, tokens, categories]`
/// - `uniforms`: `[batch, tokens]`
/// - output: `[batch, tokens]`, ids in `0..categories`
pub fn sample_categorical<B: Backend>(log_probs: Tensor<B, 3>, uniforms: Tensor<B, 2>) -> Tensor<B, 2, Int> {
    let [batch, tokens, categories] = log_probs.dims();
    let shape = [batch, tokens, categories];
    let relative = log_probs.clone() - log_probs.max_dim(2);
    let impossible = relative.clone().lower_elem(NEGLIGIBLE_LOG_PROB);
    let probs = relative.exp().mask_fill(impossible, 0.0);
    let cdf = probs.cumsum(2); // [batch, tokens, categories]
    let total = cdf.clone().narrow(2, categories - 1, 1);
    // Rounding can push u·total up to the total: keep the threshold below it, so that the category drawn (the
    // number of cumulative sums at or below the threshold) is one whose cumulative sum grows, a possible one.
    let below_total = total.clone().mul_scalar(1.0 - f32::EPSILON);
    let threshold = (uniforms.unsqueeze_dim::<3>(2) * total).min_pair(below_total); // [batch, tokens, 1]
    cdf.lower_equal(threshold.expand(shape)).int().sum_dim(2).reshape([batch, tokens])
}

/// One forward sample `x_t ~ q(x_t | x_0)` `[B, N]` for token ids `x_0` `[B, N]` (regular ids only) at per-row steps
/// `t` `[B]`, with one uniform number per position (`uniforms` `[B, N]` in `[0, 1)`): what [`sample_categorical`] of
/// [`LogSchedule::q_xt_given_x0`] draws, by the same inverse CDF over the categories in order, but in closed form
/// per position (the marginal has three distinct values, so its CDF is a line with one step), without the
/// `[B, N, C]` distribution. The draws equal `sample_categorical`'s up to rounding at category boundaries.
pub fn q_sample<B: Backend>(
    schedule: &LogSchedule<B>,
    x0: Tensor<B, 2, Int>,
    t: Tensor<B, 1, Int>,
    uniforms: Tensor<B, 2>,
) -> Tensor<B, 2, Int> {
    let [batch, tokens] = x0.dims();
    let regular = schedule.num_regular();
    let at = schedule.cumulative_at(x0.clone(), t); // [batch, tokens, 1] logs
    let [keep, other, mask] = [at.keep, at.beta, at.gamma].map(|x| x.reshape([batch, tokens]));
    // As sample_categorical: relative to the most likely category, those below e^NEGLIGIBLE_LOG_PROB are impossible.
    let top = keep.clone().max_pair(mask.clone());
    let probability = |log: Tensor<B, 2>| {
        let relative = log - top.clone();
        let impossible = relative.clone().lower_elem(NEGLIGIBLE_LOG_PROB);
        relative.exp().mask_fill(impossible, 0.0)
    };
    let (keep, other, mask) = (probability(keep), probability(other), probability(mask));
    // CDF over 0..K', [MASK]: (j + 1)·b below x0, j·b + keep from x0 on, the total at [MASK].
    let regular_total = other.clone().mul_scalar(regular as f32 - 1.0) + keep.clone();
    let total = regular_total.clone() + mask;
    let threshold = (uniforms * total.clone()).min_pair(total.mul_scalar(1.0 - f32::EPSILON));
    let k = x0.float();
    let before = k.clone() * other.clone(); // the mass below x0
    let step = other.clone().clamp_min(f32::MIN_POSITIVE);
    let below = threshold.clone().div(step.clone()).floor(); // j < x0 where threshold < before
    let above = (threshold.clone() - keep.clone()).div(step).floor().add_scalar(1.0).clamp_max(regular as f32 - 1.0);
    let drawn = above
        .mask_where(threshold.clone().lower(before.clone() + keep), k)
        .mask_where(threshold.clone().lower(before), below)
        .mask_fill(threshold.greater_equal(regular_total), regular as f32);
    drawn.int()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ScheduleConfig;
    use burn::backend::NdArray;

    type TestBackend = NdArray<f32>;

    fn ids(values: &[i64], shape: [usize; 2]) -> Tensor<TestBackend, 2, Int> {
        Tensor::from_data(TensorData::new(values.to_vec(), shape), &Default::default())
    }

    fn to_vec<const D: usize>(x: Tensor<TestBackend, D>) -> Vec<f32> {
        x.into_data().to_vec().expect("f32 data")
    }

    fn to_ids(x: Tensor<TestBackend, 2, Int>) -> Vec<i64> {
        x.into_data().convert::<i64>().to_vec().expect("i64 data")
    }

    /// A deterministic stream of uniforms in [0, 1) (SplitMix64).
    fn uniforms(count: usize, seed: u64) -> Vec<f32> {
        let mut state = seed;
        (0..count)
            .map(|_| {
                state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = state;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                (z >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect()
    }

    /// The posterior as first written, in log space (log-sum-exps over the candidates): the reference for the
    /// probability-space [`posterior`].
    fn log_space_posterior<B: Backend>(
        log_x0: Tensor<B, 3>,
        x_t: Tensor<B, 2, Int>,
        tr: &Transition<B>,
    ) -> Tensor<B, 3> {
        let [batch, tokens, regular] = log_x0.dims();
        let shape = [batch, tokens, regular];
        let full = |x: &Tensor<B, 3>| x.clone().expand(shape);
        let (at_t, at_s, step) = (&tr.at_t, &tr.at_s, &tr.step);

        let is_mask = x_t.clone().equal_elem(regular as i64).unsqueeze_dim::<3>(2); // [batch, tokens, 1]
        let is_mask_wide = is_mask.clone().expand(shape);
        let is_i = id_mask(x_t, regular); // [batch, tokens, K']: category k is x_t (all false for [MASK])

        // ln q(x_t = i | x_0 = k), then ln w_k = ln p(x_0 = k) − ln q(x_t = i | x_0 = k), normalised over k (the
        // posterior is renormalised at the end, so any constant factor of w cancels; this keeps the logs ≤ 0).
        let log_q = full(&at_t.beta)
            .mask_where(is_i.clone(), full(&at_t.keep))
            .mask_where(is_mask_wide.clone(), full(&at_t.gamma));
        let log_w = log_x0.clamp_min(LOG_ZERO) - log_q;
        let log_w = log_w.clone() - log_sum_exp(log_w, 2);

        // Sums over the candidates k of w_k · (one-step coefficient) · B_k: [batch, tokens, 1] each.
        let over_k =
            |coefficient: &Tensor<B, 3>| log_sum_exp(log_w.clone() + coefficient.clone() + at_s.beta.clone(), 2);
        let (sum_alpha, sum_beta, sum_gamma) = (over_k(&step.alpha), over_k(&step.beta), over_k(&step.gamma));
        let sum_mask = log_sum_exp(log_w.clone() + at_s.gamma.clone(), 2);

        // Regular x_t = i, regular j: w_j A_j (a_j + b_j) + Σ_k w_k (a_k + b_k) B_k at j = i, w_j A_j b_j + Σ_k w_k b_k B_k
        // elsewhere.
        let own = log_w.clone() + at_s.alpha.clone(); // ln w_j A_j
        let regular_i = log_add_exp(
            own.clone() + full(&step.beta).mask_where(is_i.clone(), full(&step.keep)),
            sum_beta.clone().expand(shape).mask_where(is_i, log_add_exp(sum_alpha, sum_beta).expand(shape)),
        );
        // x_t = [MASK], regular j: w_j g_j A_j + Σ_k w_k g_k B_k.
        let mask_i = log_add_exp(own + step.gamma.clone(), sum_gamma.expand(shape));
        let regular_part = regular_i.mask_where(is_mask_wide, mask_i); // [batch, tokens, K']
        // [MASK] at s: Σ_k w_k G_k from [MASK]; impossible from a regular x_t, and set to LOG_ZERO after the
        // normalisation too (a clamped LOG_ZERO would otherwise grow by the normaliser).
        let regular_total = log_sum_exp(regular_part.clone(), 2); // [batch, tokens, 1]
        let normaliser =
            regular_total.clone().mask_where(is_mask.clone(), log_add_exp(regular_total, sum_mask.clone()));
        let zero = Tensor::full([batch, tokens, 1], LOG_ZERO, &normaliser.device());
        let mask_part = zero.mask_where(is_mask, sum_mask - normaliser.clone());
        let regular_part = regular_part - normaliser;
        Tensor::cat(vec![regular_part, mask_part], 2).clamp(LOG_ZERO, 0.0) // [batch, tokens, K' + 1]
    }

    /// Soft predictions (some with entries far below `LOG_ZERO`), one-hot ones, and x_t of every kind.
    fn posterior_inputs(rows: usize, regular: usize) -> (Tensor<TestBackend, 3>, Tensor<TestBackend, 2, Int>) {
        let tokens = 3 * regular + 2;
        let device = Default::default();
        let noise = uniforms(rows * tokens * regular, 11);
        let mut logits: Vec<f32> = noise.iter().map(|u| 8.0 * u - 4.0).collect();
        for (position, row) in logits.chunks_mut(regular).enumerate() {
            match position % 4 {
                0 => row
                    .iter_mut()
                    .enumerate()
                    .for_each(|(j, l)| *l = if j == position % regular { 0.0 } else { -200.0 }),
                1 => row[position % regular] -= 90.0,
                _ => {}
            }
        }
        let logits = Tensor::from_data(TensorData::new(logits, [rows, tokens, regular]), &device);
        let log_x0 = burn::tensor::activation::log_softmax(logits, 2);
        let x_t: Vec<i64> = (0..rows * tokens).map(|n| (n % (regular + 1)) as i64).collect();
        (log_x0, ids(&x_t, [rows, tokens]))
    }

    fn assert_same_posterior(ours: Tensor<TestBackend, 3>, reference: Tensor<TestBackend, 3>, what: &str) {
        let (ours, reference) = (to_vec(ours), to_vec(reference));
        assert_eq!(ours.len(), reference.len());
        for (n, (&a, &b)) in ours.iter().zip(&reference).enumerate() {
            let (pa, pb) = (f64::from(a).exp(), f64::from(b).exp());
            assert!((pa - pb).abs() <= 1e-5 * pb.max(1e-3), "{what} entry {n}: {a} vs {b}");
            if b > -30.0 {
                assert!((a - b).abs() <= 1e-4, "{what} entry {n}: {a} vs {b}");
            }
            assert!((LOG_ZERO - 1e-5..=0.0).contains(&a), "{what} entry {n}: {a}");
        }
    }

    #[test]
    fn the_probability_space_posterior_equals_the_log_space_one() {
        let priorities = [0.3f32, 0.8, 1.0, 1.5, 2.2, 1.2, 0.7];
        for gamma_end in [0.9, 0.99999] {
            let config = ScheduleConfig::new().with_steps(30).with_gamma_bar_end(gamma_end);
            let schedule = PerCodeSchedule::from_priorities(&config, &priorities, 1.0).expect("valid");
            let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
            let steps = [1i64, 2, 9, 29, 30];
            let (log_x0, x_t) = posterior_inputs(steps.len(), priorities.len());
            let t = Tensor::from_data(TensorData::new(steps.to_vec(), [steps.len()]), &Default::default());
            let transition = log_schedule.transition(t);
            assert_same_posterior(
                posterior(log_x0.clone(), x_t.clone(), &transition),
                log_space_posterior(log_x0.clone(), x_t.clone(), &transition),
                &format!("one step, γ̄_T = {gamma_end}"),
            );
            for (t, s) in [(30, 0), (30, 20), (12, 11), (5, 1)] {
                let jump = log_schedule.jump(t, s);
                assert_same_posterior(
                    posterior(log_x0.clone(), x_t.clone(), &jump),
                    log_space_posterior(log_x0.clone(), x_t.clone(), &jump),
                    &format!("{s} <- {t}, γ̄_T = {gamma_end}"),
                );
            }
        }
    }

    #[test]
    fn log_add_exp_and_log_sum_exp_are_stable() {
        let device = Default::default();
        let a = Tensor::<TestBackend, 1>::from_floats([0.0, -1000.0, 80.0, LOG_ZERO], &device);
        let b = Tensor::<TestBackend, 1>::from_floats([0.0, -1000.0, 1.0, LOG_ZERO], &device);
        let sum = to_vec(log_add_exp(a, b));
        let ln2 = std::f32::consts::LN_2;
        assert!((sum[0] - ln2).abs() < 1e-6 && (sum[1] - (-1000.0 + ln2)).abs() < 1e-3, "{sum:?}");
        assert!((sum[2] - 80.0).abs() < 1e-6 && (sum[3] - (LOG_ZERO + ln2)).abs() < 1e-5, "{sum:?}");
        let x = Tensor::<TestBackend, 2>::from_floats([[1000.0, 1000.0, 1000.0], [-5.0, 0.0, LOG_ZERO]], &device);
        let lse = to_vec(log_sum_exp(x, 1));
        assert!((lse[0] - (1000.0 + 3f32.ln())).abs() < 1e-3, "{lse:?}");
        assert!((lse[1] - (1.0 + (-5f32).exp()).ln()).abs() < 1e-6, "{lse:?}");
    }

    #[test]
    fn log_one_hot_marks_the_id_only() {
        let out = to_vec(log_one_hot(ids(&[2, 0, 3], [1, 3]), 3));
        let z = LOG_ZERO;
        // An id past the classes ([MASK] against the regular categories) is all LOG_ZERO.
        assert_eq!(out, vec![z, z, 0.0, 0.0, z, z, z, z, z]);
    }

    #[test]
    fn one_hot_distributions_always_give_their_category() {
        let device = Default::default();
        let categories = 6;
        let positions = 64;
        let chosen: Vec<i64> = (0..positions as i64).map(|n| (n * 5 + 3) % categories as i64).collect();
        let log_probs = log_one_hot::<TestBackend>(ids(&chosen, [1, positions]), categories);
        // Extreme uniforms included: exactly 0, and the largest f32 below 1.
        let mut u = uniforms(positions, 7);
        u[0] = 0.0;
        u[1] = 1.0 - f32::EPSILON / 2.0;
        let u = Tensor::from_data(TensorData::new(u, [1, positions]), &device);
        assert_eq!(to_ids(sample_categorical(log_probs, u)), chosen);
    }

    #[test]
    fn stratified_uniforms_reproduce_the_probabilities() {
        // Unnormalised log-probabilities with an impossible category: stratified uniforms (n + 0.5)/N must give
        // every category its share of the N draws up to one draw.
        let device = Default::default();
        let probs = [0.1f64, 0.0, 0.25, 0.4, 0.25];
        let log_probs: Vec<f32> = probs.iter().map(|&p| clamped_ln(p) + 3.0).collect();
        let draws = 2000;
        let tiled: Vec<f32> = (0..draws).flat_map(|_| log_probs.iter().copied()).collect();
        let log_probs = Tensor::<TestBackend, 3>::from_data(TensorData::new(tiled, [2, draws / 2, 5]), &device);
        let u: Vec<f32> = (0..draws).map(|n| (n as f32 + 0.5) / draws as f32).collect();
        let u = Tensor::from_data(TensorData::new(u, [2, draws / 2]), &device);
        let drawn = to_ids(sample_categorical(log_probs, u));
        for (c, p) in probs.iter().enumerate() {
            let count = drawn.iter().filter(|&&d| d == c as i64).count();
            assert!((count as f64 - p * draws as f64).abs() <= 1.0, "category {c}: {count} of {draws}");
        }
    }

    #[test]
    fn random_uniforms_pass_a_chi_square_test() {
        let device = Default::default();
        let probs = [0.05f64, 0.3, 0.15, 0.0, 0.5];
        let log_probs: Vec<f32> = probs.iter().map(|&p| clamped_ln(p)).collect();
        let draws = 20_000;
        let tiled: Vec<f32> = (0..draws).flat_map(|_| log_probs.iter().copied()).collect();
        let log_probs = Tensor::<TestBackend, 3>::from_data(TensorData::new(tiled, [4, draws / 4, 5]), &device);
        let u = Tensor::from_data(TensorData::new(uniforms(draws, 2023), [4, draws / 4]), &device);
        let drawn = to_ids(sample_categorical(log_probs, u));
        let mut chi2 = 0.0;
        for (c, p) in probs.iter().enumerate() {
            let count = drawn.iter().filter(|&&d| d == c as i64).count() as f64;
            if *p == 0.0 {
                assert_eq!(count, 0.0, "impossible category {c} drawn");
            } else {
                chi2 += (count - p * draws as f64).powi(2) / (p * draws as f64);
            }
        }
        // 3 degrees of freedom: P(χ² > 16.27) = 0.001. The stream is fixed, so this is deterministic.
        assert!(chi2 < 16.27, "chi-square {chi2}");
    }

    #[test]
    fn q_sample_keeps_everything_at_step_zero_and_masks_at_the_end() {
        let config = ScheduleConfig::new().with_steps(10).with_gamma_bar_end(0.99999);
        let schedule = PerCodeSchedule::from_priorities(&config, &[0.5, 1.0, 2.0, 1.0], 0.5).expect("valid");
        let device = Default::default();
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &device);
        let x0: Vec<i64> = (0..40).map(|n| n % 4).collect();
        let u = || Tensor::from_data(TensorData::new(uniforms(80, 1), [2, 40]), &device);
        let t = Tensor::<TestBackend, 1, Int>::from_ints([0, 0], &device);
        let kept = to_ids(q_sample(&log_schedule, ids(&[x0.clone(), x0.clone()].concat(), [2, 40]), t, u()));
        assert_eq!(kept, [x0.clone(), x0.clone()].concat());
        let t = Tensor::<TestBackend, 1, Int>::from_ints([10, 10], &device);
        let masked = to_ids(q_sample(&log_schedule, ids(&[x0.clone(), x0].concat(), [2, 40]), t, u()));
        // γ̄_T = 0.99999: with these 80 uniforms every position is [MASK] (id 4).
        assert!(masked.iter().all(|&id| id == 4), "{masked:?}");
    }

    #[test]
    fn the_closed_form_forward_sample_draws_what_sample_categorical_draws() {
        let config = ScheduleConfig::new().with_steps(20);
        let priorities = [0.5f32, 1.0, 2.0, 1.0, 0.7];
        let schedule = PerCodeSchedule::from_priorities(&config, &priorities, 1.0).expect("valid");
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
        let (rows, n) = (21, 200);
        let x0: Vec<i64> = (0..rows * n).map(|i| (i * 7 % 5) as i64).collect();
        let x0 = ids(&x0, [rows, n]);
        let t = Tensor::<TestBackend, 1, Int>::from_data(
            TensorData::new((0..rows as i64).collect::<Vec<_>>(), [rows]),
            &Default::default(),
        );
        let mut u = uniforms(rows * n, 5);
        u[..4].copy_from_slice(&[0.0, 1.0 - f32::EPSILON / 2.0, 0.5, 0.25]);
        let u = Tensor::from_data(TensorData::new(u, [rows, n]), &Default::default());
        let ours = to_ids(q_sample(&log_schedule, x0.clone(), t.clone(), u.clone()));
        let theirs = to_ids(sample_categorical(log_schedule.q_xt_given_x0(x0, t), u));
        // The same inverse CDF: different only where rounding puts a uniform on the other side of a boundary.
        let differ = ours.iter().zip(&theirs).filter(|(a, b)| a != b).count();
        assert!(differ <= 2, "{differ} of {} draws differ", ours.len());
        assert!(ours.iter().all(|&id| (0..=5).contains(&id)));
        assert_eq!(&ours[..n], &to_ids(ids(&(0..n as i64).map(|i| i * 7 % 5).collect::<Vec<_>>(), [1, n]))[..]);
    }

    #[test]
    fn log_prior_is_the_terminal_marginal_up_to_alpha_bar() {
        let config = ScheduleConfig::new();
        let schedule = PerCodeSchedule::from_priorities(&config, &[0.3, 0.8, 1.0, 1.5, 2.2, 1.2], 1.0).expect("valid");
        let device = Default::default();
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &device);
        let prior: Vec<f64> = to_vec(log_schedule.log_prior()).iter().map(|&l| f64::from(l).exp()).collect();
        assert_eq!(prior.len(), 7);
        assert!((prior[6] - 0.9).abs() < 1e-6 && (prior.iter().sum::<f64>() - 1.0).abs() < 1e-6, "{prior:?}");
        let t = Tensor::<TestBackend, 1, Int>::from_ints([100], &device);
        let marginal = to_vec(log_schedule.q_xt_given_x0(ids(&[0, 1, 2, 3, 4, 5], [1, 6]), t));
        for (position, row) in marginal.chunks(7).enumerate() {
            for (j, (&q, &p)) in row.iter().zip(&prior).enumerate() {
                // Differs only by ᾱ_T = 9e-6 (and ᾱ_T/K' elsewhere).
                assert!((f64::from(q).exp() - p).abs() < 1e-5, "x0={position} j={j}");
            }
        }
    }

    #[test]
    #[should_panic(expected = "a jump needs")]
    fn a_jump_forward_in_time_panics() {
        let schedule = PerCodeSchedule::from_priorities(&ScheduleConfig::new(), &[1.0, 1.0], 0.5).expect("valid");
        let _ = LogSchedule::<TestBackend>::new(&schedule, &Default::default()).jump(3, 3);
    }
}
