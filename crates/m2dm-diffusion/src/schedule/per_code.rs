//! Per-code schedules from priority scores (M2DM §3.3, eq. 13–14), as the time warp of DESIGN.md §5.
//!
//! Eq. 13–14 as printed (γ̄ⁱ_t · sin(tπ/T) · F) masks nothing at `t = T` and is neither monotone nor bounded, so
//! it is not a valid schedule. We keep its intent (important codes are corrupted later, so restored first) and its
//! `sin(πt/T)` shape as a monotone time warp per category `k`:
//!
//! ```text
//! τ_k(t) = t/T − λ_k · sin(π t / T) / π,     λ_k = clamp(λ · (F_k − 1), −1, 1)
//! ᾱ^k_t = ᾱ(τ_k(t)),   γ̄^k_t = γ̄(τ_k(t)),   β̄^k_t = (1 − ᾱ^k_t − γ̄^k_t)/K'
//! ```
//!
//! with ᾱ(τ), γ̄(τ) the base schedule as a continuous function of time ([`Schedule::cumulative_at`]).
//! `τ_k' = (1 − λ_k cos(πt/T))/T ≥ 0`, `τ_k(0) = 0` and `τ_k(T) = 1`: every category starts from the identity and
//! reaches the same terminal distribution, so the sampler's prior does not depend on priorities, and `F_k = 1`
//! gives back the base schedule exactly.

use super::{Coefficients, Schedule, ScheduleConfig};
use crate::Error;

/// Default warp strength λ (DESIGN.md §5).
pub const DEFAULT_WARP_LAMBDA: f64 = 0.5;

/// `λ_k = clamp(λ · (F_k − 1), −1, 1)`: how far category `k`'s clock runs behind (`λ_k > 0`, important codes) or
/// ahead (`λ_k < 0`) of the base schedule. NaN inputs give NaN.
pub fn warp_strength(priority: f32, lambda: f64) -> f64 {
    (lambda * (f64::from(priority) - 1.0)).clamp(-1.0, 1.0)
}

/// The warped time `τ_k(t) = t/T − λ_k sin(πt/T)/π ∈ [0, 1]` of step `t` for a category of warp strength
/// `strength = λ_k ∈ [−1, 1]` (see [`warp_strength`]) and `steps = T`.
///
/// Exact at the ends (`τ(0) = 0`, `τ(T) = 1`, whatever `λ_k`) and exactly `t/T` for `λ_k = 0`.
///
/// # Panics
///
/// If `t > steps` or `steps = 0`.
pub fn warped_time(t: usize, steps: usize, strength: f64) -> f64 {
    warped_step(t, steps, strength) / steps as f64
}

/// `T·τ_k(t) = t − λ_k T sin(πt/T)/π`, the warped time in step units, clamped to `[0, T]`.
///
/// The sine is taken of `min(t, T − t)` so that it is exactly 0 at both ends.
fn warped_step(t: usize, steps: usize, strength: f64) -> f64 {
    assert!(steps > 0 && t <= steps, "step {t} is outside 0..={steps}");
    let from_end = t.min(steps - t) as f64;
    let sine = (std::f64::consts::PI * from_end / steps as f64).sin();
    let shift = strength * steps as f64 * sine / std::f64::consts::PI;
    (t as f64 - shift).clamp(0.0, steps as f64)
}

/// One time-warped copy of the base schedule per regular category (`K` codes and `[PAD]`).
///
/// Category `k`'s tables are the base schedule read at its warped times (M2DM §3.3 as interpreted in DESIGN.md §5):
///
/// ```text
/// τ_k(t) = t/T − λ_k · sin(π t / T) / π,     λ_k = clamp(λ · (F_k − 1), −1, 1)
/// ᾱ^k_t = ᾱ(τ_k(t)),   γ̄^k_t = γ̄(τ_k(t)),   β̄^k_t = (1 − ᾱ^k_t − γ̄^k_t)/K'
/// ```
///
/// with ᾱ(τ), γ̄(τ) the base schedule as a continuous function of time ([`Schedule::cumulative_at`]). τ_k is
/// monotone with `τ_k(0) = 0` and `τ_k(T) = 1`, so every category starts at the identity and ends at the base
/// schedule's terminal distribution (the sampler's prior does not depend on priorities); `F_k = 1` gives the base
/// schedule exactly, and `F_k > 1` (important) means a later corruption. Eq. 13–14 as printed are not a valid
/// schedule; see the source's module docs for why.
///
/// Given a candidate `x_0 = k`, the forward chain uses category `k`'s schedule, and its replacement mass `K'·β̄^k_t`
/// spreads uniformly over all `K'` regular categories.
#[derive(Debug, Clone, PartialEq)]
pub struct PerCodeSchedule {
    base: Schedule,
    strengths: Vec<f64>,
    /// `[K'][T + 1]` row-major: the cumulative coefficients of category `k` at step `t`.
    cumulative: Vec<Coefficients>,
}

impl PerCodeSchedule {
    /// The per-code schedules of `priorities` (one score `F_k` per code, then one for `[PAD]`: `K + 1` values, as
    /// `m2dm-priority` writes them) on the base schedule of `config`, with warp strength `lambda` (λ, default
    /// [`DEFAULT_WARP_LAMBDA`]). Scores need not be normalised; `F_k = 1` means "the base schedule". A negative
    /// `lambda` reverses the order (important codes corrupted first), for ablations.
    ///
    /// # Errors
    ///
    /// What [`Schedule::linear`] reports, [`Error::TooFewPriorities`] for fewer than 2 scores,
    /// [`Error::NonFinitePriority`] and [`Error::NonFiniteLambda`].
    pub fn from_priorities(config: &ScheduleConfig, priorities: &[f32], lambda: f64) -> Result<Self, Error> {
        if priorities.len() < 2 {
            return Err(Error::TooFewPriorities { len: priorities.len() });
        }
        if let Some((index, &value)) = priorities.iter().enumerate().find(|(_, f)| !f.is_finite()) {
            return Err(Error::NonFinitePriority { index, value });
        }
        if !lambda.is_finite() {
            return Err(Error::NonFiniteLambda { value: lambda });
        }
        let base = Schedule::linear(config, priorities.len() - 1)?;
        let steps = base.steps();
        let strengths: Vec<f64> = priorities.iter().map(|&f| warp_strength(f, lambda)).collect();
        let cumulative = strengths
            .iter()
            .flat_map(|&strength| (0..=steps).map(move |t| warped_step(t, steps, strength)))
            .map(|s| base.cumulative_at_step(s))
            .collect();
        Ok(Self { base, strengths, cumulative })
    }

    /// The base schedule the categories are warped from.
    pub fn base(&self) -> &Schedule {
        &self.base
    }

    /// Number of diffusion steps `T`.
    pub fn steps(&self) -> usize {
        self.base.steps()
    }

    /// Number of codes `K`.
    pub fn num_codes(&self) -> usize {
        self.base.num_codes()
    }

    /// Number of regular categories `K' = K + 1` (codes and `[PAD]`), each with its own schedule.
    pub fn num_regular(&self) -> usize {
        self.base.num_regular()
    }

    /// The warp strength `λ_k` of category `k` (`k = K` is `[PAD]`).
    ///
    /// # Panics
    ///
    /// If `k ≥ K'`.
    pub fn warp_strength(&self, k: usize) -> f64 {
        self.strengths[k]
    }

    /// Cumulative coefficients ᾱ^k_t, β̄^k_t, γ̄^k_t of `q(x_t | x_0 = k)`.
    ///
    /// # Panics
    ///
    /// If `k ≥ K'` or `t > T`.
    pub fn cumulative(&self, k: usize, t: usize) -> Coefficients {
        let steps = self.steps();
        assert!(k < self.num_regular() && t <= steps, "category {k}, step {t} out of range");
        self.cumulative[k * (steps + 1) + t]
    }

    /// One-step coefficients α^k_t, β^k_t, γ^k_t of category `k`'s chain at step `t = 1..=T` (the identity at
    /// `t = 0`), from its consecutive cumulative values as in [`Schedule::one_step`].
    ///
    /// # Panics
    ///
    /// If `k ≥ K'` or `t > T`.
    pub fn one_step(&self, k: usize, t: usize) -> Coefficients {
        match t {
            0 => Coefficients::IDENTITY,
            _ => Coefficients::one_step(self.cumulative(k, t - 1), self.cumulative(k, t), self.num_regular()),
        }
    }

    /// Coefficients of the jump `q(x_t | x_s, x_0 = k)` of category `k`'s chain from step `s` to step `t`
    /// (`s ≤ t ≤ T`), from its cumulative values as in [`one_step`](Self::one_step): `α = ᾱ^k_t/ᾱ^k_s`,
    /// `1 − γ = (1 − γ̄^k_t)/(1 − γ̄^k_s)`, `β = (1 − α − γ)/K'`. This is the composition of the one-step transitions
    /// `s + 1..=t` (mask-and-replace transitions compose into one); `jump(k, t − 1, t) = one_step(k, t)`,
    /// `jump(k, 0, t) = cumulative(k, t)` and `jump(k, t, t)` is the identity.
    ///
    /// # Panics
    ///
    /// If `k ≥ K'`, `t > T` or `s > t`.
    pub fn jump(&self, k: usize, s: usize, t: usize) -> Coefficients {
        assert!(s <= t, "a jump goes forward in time: s = {s} > t = {t}");
        Coefficients::one_step(self.cumulative(k, s), self.cumulative(k, t), self.num_regular())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::test_support::{assert_close, compose};

    /// Codes of low, neutral and high priority, extreme ones that saturate the clamp, and [PAD].
    const PRIORITIES: [f32; 7] = [0.2, 1.0, 1.6, 3.0, 5.0, -4.0, 1.0];

    fn schedules() -> Vec<PerCodeSchedule> {
        [ScheduleConfig::new(), ScheduleConfig::new().with_gamma_bar_end(0.99999), ScheduleConfig::new().with_steps(9)]
            .iter()
            .map(|config| PerCodeSchedule::from_priorities(config, &PRIORITIES, DEFAULT_WARP_LAMBDA).expect("valid"))
            .collect()
    }

    #[test]
    fn every_category_starts_at_the_identity_and_ends_at_the_same_distribution() {
        for schedule in schedules() {
            let steps = schedule.steps();
            let last = schedule.base().cumulative(steps);
            for k in 0..schedule.num_regular() {
                assert_eq!(schedule.cumulative(k, 0), Coefficients::IDENTITY, "k={k}");
                assert_eq!(schedule.cumulative(k, steps), last, "k={k}");
            }
        }
    }

    #[test]
    fn neutral_priorities_give_the_base_schedule_exactly() {
        let config = ScheduleConfig::new();
        let base = Schedule::linear(&config, 5).expect("valid");
        let schedule = PerCodeSchedule::from_priorities(&config, &[1.0; 6], 0.5).expect("valid");
        for k in 0..6 {
            assert_eq!(schedule.warp_strength(k), 0.0);
            for t in 0..=config.steps {
                assert_eq!(schedule.cumulative(k, t), base.cumulative(t), "k={k} t={t}");
                assert_eq!(schedule.one_step(k, t), base.one_step(t), "k={k} t={t}");
            }
        }
        // λ = 0 switches priorities off too.
        let off = PerCodeSchedule::from_priorities(&config, &PRIORITIES, 0.0).expect("valid");
        let base = Schedule::linear(&config, PRIORITIES.len() - 1).expect("valid");
        assert!((0..PRIORITIES.len()).all(|k| (0..=config.steps).all(|t| off.cumulative(k, t) == base.cumulative(t))));
    }

    #[test]
    fn important_codes_are_corrupted_later_at_every_interior_step() {
        for schedule in schedules() {
            let (low, high) = (0, 2); // F = 0.2 and F = 1.6
            for t in 1..schedule.steps() {
                let (l, h) = (schedule.cumulative(low, t), schedule.cumulative(high, t));
                assert!(h.alpha > l.alpha, "t={t}: {h:?} vs {l:?}");
                assert!(h.gamma < l.gamma, "t={t}: {h:?} vs {l:?}");
                let neutral = schedule.base().cumulative(t);
                assert!(h.alpha > neutral.alpha && neutral.alpha > l.alpha, "t={t}");
            }
        }
    }

    #[test]
    fn warp_strength_is_clamped() {
        assert_eq!(warp_strength(1.0, 0.5), 0.0);
        assert_eq!(warp_strength(3.0, 0.5), 1.0);
        assert_eq!(warp_strength(5.0, 0.5), 1.0);
        assert_eq!(warp_strength(-4.0, 0.5), -1.0);
        assert!((warp_strength(0.2, 0.5) + 0.4).abs() < 1e-7);
    }

    #[test]
    fn warped_time_is_monotone_and_exact_at_the_ends_even_when_saturated() {
        for steps in [2, 9, 100, 1000] {
            for strength in [-1.0, -0.4, 0.0, 0.3, 1.0] {
                assert_eq!(warped_time(0, steps, strength), 0.0);
                assert_eq!(warped_time(steps, steps, strength), 1.0);
                for t in 1..=steps {
                    let (prev, cur) = (warped_time(t - 1, steps, strength), warped_time(t, steps, strength));
                    assert!(cur > prev, "T={steps} λ={strength} t={t}: {prev} -> {cur}");
                }
            }
            for t in 0..=steps {
                assert_eq!(warped_time(t, steps, 0.0), t as f64 / steps as f64);
            }
        }
        // λ_k = 1 runs behind the base clock, λ_k = −1 ahead of it.
        assert!(warped_time(50, 100, 1.0) < 0.5 && warped_time(50, 100, -1.0) > 0.5);
        assert!((warped_time(50, 100, 1.0) - (0.5 - 1.0 / std::f64::consts::PI)).abs() < 1e-15);
    }

    #[test]
    fn per_code_values_are_monotone_probabilities() {
        for schedule in schedules() {
            for k in 0..schedule.num_regular() {
                for t in 1..=schedule.steps() {
                    let (p, c) = (schedule.cumulative(k, t - 1), schedule.cumulative(k, t));
                    assert!(c.alpha <= p.alpha && c.gamma >= p.gamma, "k={k} t={t}: {p:?} -> {c:?}");
                    assert!((0.0..=1.0).contains(&c.alpha) && (0.0..=1.0).contains(&c.gamma) && c.beta >= 0.0);
                }
            }
        }
    }

    #[test]
    fn per_code_one_step_values_compose_to_the_cumulative_ones() {
        for schedule in schedules() {
            for k in 0..schedule.num_regular() {
                let one_step: Vec<_> = (1..=schedule.steps()).map(|t| schedule.one_step(k, t)).collect();
                for c in &one_step {
                    assert!([c.alpha, c.beta, c.gamma].iter().all(|x| (0.0..=1.0).contains(x)), "k={k}: {c:?}");
                }
                for (t, composed) in compose(one_step).into_iter().enumerate() {
                    assert_close(composed, schedule.cumulative(k, t), 1e-12, &format!("k={k} t={t}"));
                }
            }
        }
    }

    #[test]
    fn jumps_compose_the_one_step_transitions_between_their_ends() {
        for schedule in schedules() {
            let steps = schedule.steps();
            for k in 0..schedule.num_regular() {
                for (s, t) in [(0, steps), (0, 1), (1, 2), (2, steps / 2 + 1), (steps - 1, steps), (3, 3)] {
                    let one_step: Vec<_> = (s + 1..=t).map(|u| schedule.one_step(k, u)).collect();
                    let composed = *compose(one_step).last().expect("the identity at least");
                    assert_close(schedule.jump(k, s, t), composed, 1e-12, &format!("k={k} {s}->{t}"));
                }
                assert_eq!(schedule.jump(k, 4, 5), schedule.one_step(k, 5));
                assert_close(schedule.jump(k, 0, 7), schedule.cumulative(k, 7), 1e-15, "from 0");
            }
        }
    }

    #[test]
    fn invalid_priorities_are_errors() {
        let config = ScheduleConfig::new();
        assert!(matches!(
            PerCodeSchedule::from_priorities(&config, &[1.0], 0.5),
            Err(Error::TooFewPriorities { len: 1 })
        ));
        assert!(matches!(
            PerCodeSchedule::from_priorities(&config, &[1.0, f32::NAN, 1.0], 0.5),
            Err(Error::NonFinitePriority { index: 1, .. })
        ));
        assert!(matches!(
            PerCodeSchedule::from_priorities(&config, &[1.0, 1.0], f64::INFINITY),
            Err(Error::NonFiniteLambda { .. })
        ));
        assert!(matches!(
            PerCodeSchedule::from_priorities(&config.clone().with_steps(1), &[1.0, 1.0], 0.5),
            Err(Error::TooFewSteps { steps: 1 })
        ));
    }
}
