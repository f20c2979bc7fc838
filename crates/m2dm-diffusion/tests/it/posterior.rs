//! The O(K') tensor posterior and forward marginal against brute force in f64: explicit `(K + 2) × (K + 2)`
//! one-step transition matrices per category, multiplied out, then Bayes (DESIGN.md §5's required cross-checks),
//! and the uniform case against VQ-Diffusion's own formulas (`q_pred`, `q_pred_one_timestep`, `q_posterior` of
//! `image_synthesis/modeling/transformers/diffusion_transformer.py`) written out in scalar f64.

use burn::backend::NdArray;
use burn::prelude::*;
use m2dm_diffusion::process::{LOG_ZERO, LogSchedule, Transition, log_one_hot, posterior};
use m2dm_diffusion::{Coefficients, PerCodeSchedule, ScheduleConfig};

type TestBackend = NdArray<f32>;

/// K = 5 codes, so K' = 6 regular categories (PAD = 5) and C = 7 (MASK = 6).
const CODES: usize = 5;
const REGULAR: usize = CODES + 1;
const CLASSES: usize = CODES + 2;
const MASK: usize = CODES + 1;
const PRIORITIES: [f32; REGULAR] = [0.3, 0.8, 1.0, 1.5, 2.2, 1.2];
const TOLERANCE: f64 = 1e-5;

type Matrix = [[f64; CLASSES]; CLASSES];

/// `M[i][j] = q(x_u = i | x_{u−1} = j)` of a mask-and-replace step with coefficients `c`.
fn step_matrix(c: Coefficients) -> Matrix {
    let mut m = [[0.0; CLASSES]; CLASSES];
    for j in 0..REGULAR {
        for (i, row) in m.iter_mut().enumerate().take(REGULAR) {
            row[j] = c.beta + if i == j { c.alpha } else { 0.0 };
        }
        m[MASK][j] = c.gamma;
    }
    m[MASK][MASK] = 1.0;
    m
}

fn identity() -> Matrix {
    let mut m = [[0.0; CLASSES]; CLASSES];
    (0..CLASSES).for_each(|i| m[i][i] = 1.0);
    m
}

fn multiply(a: &Matrix, b: &Matrix) -> Matrix {
    let mut out = [[0.0; CLASSES]; CLASSES];
    for i in 0..CLASSES {
        for j in 0..CLASSES {
            out[i][j] = (0..CLASSES).map(|l| a[i][l] * b[l][j]).sum();
        }
    }
    out
}

/// Brute force from explicit one-step matrices only: the closed forms of the schedule are not used.
struct Brute<'a> {
    schedule: &'a PerCodeSchedule,
}

impl Brute<'_> {
    /// `Q^k_t ⋯ Q^k_{s+1}`: `q(x_t = i | x_s = j)` on category `k`'s chain.
    fn chain(&self, k: usize, s: usize, t: usize) -> Matrix {
        (s + 1..=t).fold(identity(), |acc, u| multiply(&step_matrix(self.schedule.one_step(k, u)), &acc))
    }

    /// `q(x_t = j | x_0 = k)` for every `j`.
    fn marginal(&self, k: usize, t: usize) -> [f64; CLASSES] {
        let m = self.chain(k, 0, t);
        std::array::from_fn(|j| m[j][k])
    }

    /// `p(x_s = j | x_t = i) = Σ_k p(x_0 = k) q(x_s = j | x_0 = k) q(x_t = i | x_s = j, k) / q(x_t = i | x_0 = k)`.
    fn posterior(&self, p0: &[f64; REGULAR], i: usize, s: usize, t: usize) -> [f64; CLASSES] {
        let mut out = [0.0; CLASSES];
        for (k, &p) in p0.iter().enumerate().filter(|(_, p)| **p > 0.0) {
            let before = self.marginal(k, s);
            let jump = self.chain(k, s, t);
            let evidence: f64 = (0..CLASSES).map(|j| jump[i][j] * before[j]).sum();
            for j in 0..CLASSES {
                out[j] += p * before[j] * jump[i][j] / evidence;
            }
        }
        out
    }
}

/// Distributions of x0 to test with: one-hot on each regular category, and soft ones (one with a near-zero entry).
fn x0_distributions() -> Vec<[f64; REGULAR]> {
    let mut out: Vec<[f64; REGULAR]> =
        (0..REGULAR).map(|k| std::array::from_fn(|j| if j == k { 1.0 } else { 0.0 })).collect();
    for seed in 0..3u64 {
        let logits: [f64; REGULAR] = std::array::from_fn(|j| {
            let x = (j as u64 + 1).wrapping_mul(2654435761).wrapping_add(seed * 40503) % 1000;
            x as f64 / 1000.0 * 4.0 - 2.0 + if seed == 2 && j == 3 { -12.0 } else { 0.0 }
        });
        let total: f64 = logits.iter().map(|l| l.exp()).sum();
        out.push(logits.map(|l| l.exp() / total));
    }
    out
}

/// `ln p(x0)` in f32 with zeros at [`LOG_ZERO`], as the network's clamped output would be.
fn log_probs(p: &[f64; REGULAR]) -> Vec<f32> {
    p.iter().map(|&p| if p > 0.0 { (p.ln() as f32).max(LOG_ZERO) } else { LOG_ZERO }).collect()
}

fn schedules() -> Vec<(String, PerCodeSchedule)> {
    let mut out = Vec::new();
    for config in [ScheduleConfig::new(), ScheduleConfig::new().with_gamma_bar_end(0.99999)] {
        let uniform = PerCodeSchedule::from_priorities(&config, &[1.0; REGULAR], 0.5).unwrap();
        out.push((format!("uniform γ̄_T={}", config.gamma_bar_end), uniform));
        for lambda in [0.5, 1.0] {
            let schedule = PerCodeSchedule::from_priorities(&config, &PRIORITIES, lambda).unwrap();
            out.push((format!("F λ={lambda} γ̄_T={}", config.gamma_bar_end), schedule));
        }
    }
    out
}

/// A position of a test batch: the id of x_t and the distribution of x0.
type Case = (usize, [f64; REGULAR]);

/// All pairs (x_t, p(x0)) as positions: returns `ln p(x0)` `[rows, N, K']` (the same for every row) and x_t `[rows, N]`.
fn positions(rows: usize) -> (Tensor<TestBackend, 3>, Tensor<TestBackend, 2, Int>, Vec<Case>) {
    let cases: Vec<Case> = (0..CLASSES).flat_map(|i| x0_distributions().into_iter().map(move |p| (i, p))).collect();
    let n = cases.len();
    let log_x0: Vec<f32> = (0..rows).flat_map(|_| cases.iter().flat_map(|(_, p)| log_probs(p))).collect();
    let x_t: Vec<i64> = (0..rows).flat_map(|_| cases.iter().map(|(i, _)| *i as i64)).collect();
    let device = Default::default();
    (
        Tensor::from_data(TensorData::new(log_x0, [rows, n, REGULAR]), &device),
        Tensor::from_data(TensorData::new(x_t, [rows, n]), &device),
        cases,
    )
}

fn probabilities(log: Tensor<TestBackend, 3>) -> Vec<f64> {
    log.into_data().to_vec::<f32>().unwrap().into_iter().map(|l| f64::from(l).exp()).collect()
}

/// Compares row `row` of a `[rows, N, C]` result with `expected(i, p)`, returning the largest difference.
fn compare(
    what: &str,
    got: &[f64],
    row: usize,
    cases: &[Case],
    expected: impl Fn(usize, &[f64; REGULAR]) -> [f64; CLASSES],
) -> f64 {
    let mut worst: f64 = 0.0;
    for (n, (i, p)) in cases.iter().enumerate() {
        let want = expected(*i, p);
        let start = (row * cases.len() + n) * CLASSES;
        for (j, (&g, &w)) in got[start..start + CLASSES].iter().zip(&want).enumerate() {
            let diff = (g - w).abs();
            assert!(diff <= TOLERANCE, "{what}: x_t={i} p={p:?} j={j}: {g} vs {w}");
            worst = worst.max(diff);
        }
    }
    worst
}

#[test]
fn one_step_posterior_equals_brute_force_bayes() {
    let steps = [1usize, 2, 37, 99, 100];
    let mut worst: f64 = 0.0;
    for (name, schedule) in schedules() {
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
        let (log_x0, x_t, cases) = positions(steps.len());
        let t =
            Tensor::from_data(TensorData::new(steps.map(|t| t as i64).to_vec(), [steps.len()]), &Default::default());
        let got = probabilities(posterior(log_x0, x_t, &log_schedule.transition(t)));
        let brute = Brute { schedule: &schedule };
        for (row, &t) in steps.iter().enumerate() {
            let what = format!("{name} t={t}");
            worst = worst.max(compare(&what, &got, row, &cases, |i, p| brute.posterior(p, i, t - 1, t)));
        }
    }
    eprintln!("largest difference to brute force, one step: {worst:e}");
}

#[test]
fn jump_posterior_equals_brute_force_bayes_over_the_product_of_one_step_matrices() {
    let mut worst: f64 = 0.0;
    for (name, schedule) in schedules() {
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
        let brute = Brute { schedule: &schedule };
        for (t, s) in [(100, 0), (100, 90), (100, 99), (50, 20), (7, 3), (2, 0), (30, 29)] {
            let (log_x0, x_t, cases) = positions(1);
            let got = probabilities(posterior(log_x0, x_t, &log_schedule.jump(t, s)));
            let what = format!("{name} {s}<-{t}");
            worst = worst.max(compare(&what, &got, 0, &cases, |i, p| brute.posterior(p, i, s, t)));
        }
    }
    eprintln!("largest difference to brute force, jumps: {worst:e}");
}

#[test]
fn a_jump_of_one_step_is_the_one_step_transition() {
    let (_, schedule) = schedules().swap_remove(2);
    let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
    for t in [1usize, 2, 50, 100] {
        let (log_x0, x_t, _) = positions(1);
        let steps = Tensor::from_data(TensorData::new(vec![t as i64], [1]), &Default::default());
        let one = posterior(log_x0.clone(), x_t.clone(), &log_schedule.transition(steps));
        let jump = posterior(log_x0, x_t, &log_schedule.jump(t, t - 1));
        one.into_data().assert_approx_eq::<f32>(&jump.into_data(), burn::tensor::Tolerance::absolute(1e-5));
    }
}

#[test]
fn the_posterior_at_step_zero_is_the_prediction_itself() {
    for (name, schedule) in schedules() {
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
        let transitions: Vec<(usize, Transition<TestBackend>)> = vec![
            (1, log_schedule.transition(Tensor::from_data(TensorData::new(vec![1i64], [1]), &Default::default()))),
            (40, log_schedule.jump(40, 0)),
            (100, log_schedule.jump(100, 0)),
        ];
        for (t, transition) in transitions {
            let (log_x0, x_t, cases) = positions(1);
            let got = probabilities(posterior(log_x0, x_t, &transition));
            compare(&format!("{name} 0<-{t}"), &got, 0, &cases, |_, p| {
                std::array::from_fn(|j| p.get(j).copied().unwrap_or(0.0))
            });
        }
    }
}

#[test]
fn the_posterior_is_normalised_and_never_leaves_a_regular_token_for_mask() {
    let (_, schedule) = schedules().swap_remove(5);
    let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
    let (log_x0, x_t, cases) = positions(3);
    let t = Tensor::from_data(TensorData::new(vec![1i64, 60, 100], [3]), &Default::default());
    let got = probabilities(posterior(log_x0, x_t, &log_schedule.transition(t)));
    for (position, distribution) in got.chunks(CLASSES).enumerate() {
        assert!((distribution.iter().sum::<f64>() - 1.0).abs() < 1e-5, "position {position}");
        let (i, _) = cases[position % cases.len()];
        if i != MASK {
            assert!(distribution[MASK] <= f64::from(LOG_ZERO).exp() * 1.001, "position {position}: {distribution:?}");
        }
    }
}

#[test]
fn closed_form_marginal_equals_iterated_one_step_matrices() {
    let mut worst: f64 = 0.0;
    for (name, schedule) in schedules() {
        let steps = schedule.steps();
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
        let rows = steps + 1;
        let x0: Vec<i64> = (0..rows).flat_map(|_| 0..REGULAR as i64).collect();
        let device = Default::default();
        let x0 = Tensor::from_data(TensorData::new(x0, [rows, REGULAR]), &device);
        let t = Tensor::from_data(TensorData::new((0..rows as i64).collect::<Vec<_>>(), [rows]), &device);
        let got = probabilities(log_schedule.q_xt_given_x0(x0, t));
        let brute = Brute { schedule: &schedule };
        let mut chains: Vec<Matrix> = vec![identity(); REGULAR];
        for t in 0..=steps {
            for (k, chain) in chains.iter_mut().enumerate() {
                if t > 0 {
                    *chain = multiply(&step_matrix(schedule.one_step(k, t)), chain);
                }
                let start = (t * REGULAR + k) * CLASSES;
                for j in 0..CLASSES {
                    let diff = (got[start + j] - chain[j][k]).abs();
                    assert!(diff <= TOLERANCE, "{name} t={t} x0={k} j={j}: {} vs {}", got[start + j], chain[j][k]);
                    worst = worst.max(diff);
                }
            }
        }
        // The helper the posterior tests use agrees with the incremental chain.
        for (k, chain) in chains.iter().enumerate() {
            let m = brute.marginal(k, steps);
            assert!((0..CLASSES).all(|j| (m[j] - chain[j][k]).abs() < 1e-12), "{name} x0={k}");
        }
    }
    eprintln!("largest difference of q(x_t | x0) to iterated matrices: {worst:e}");
}

/// VQ-Diffusion's uniform schedule and posterior, transcribed into scalar f64 with the structure of their code
/// (`alpha_schedule`, `q_pred`, `q_pred_one_timestep`, `q_posterior`; 0-based `t`, so their `t` is our `t − 1`,
/// and index `−1` of the cumulative tables wraps to the appended identity).
mod vq_diffusion {
    pub struct Tables {
        pub num_classes: usize,
        log_at: Vec<f64>,
        log_bt: Vec<f64>,
        log_ct: Vec<f64>,
        log_1_min_ct: Vec<f64>,
        log_cumprod_at: Vec<f64>,
        log_cumprod_bt: Vec<f64>,
        log_cumprod_ct: Vec<f64>,
        log_1_min_cumprod_ct: Vec<f64>,
    }

    fn log_add_exp(a: f64, b: f64) -> f64 {
        let maximum = a.max(b);
        maximum + ((a - maximum).exp() + (b - maximum).exp()).ln()
    }

    fn log_1_min_a(a: f64) -> f64 {
        (1.0 - a.exp() + 1e-40).ln()
    }

    fn logsumexp(x: &[f64]) -> f64 {
        let m = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        m + x.iter().map(|v| (v - m).exp()).sum::<f64>().ln()
    }

    /// `index_to_log_onehot`: ln(onehot.clamp(min = 1e-30)).
    pub fn log_onehot(index: usize, num_classes: usize) -> Vec<f64> {
        (0..num_classes).map(|c| if c == index { 0.0 } else { 1e-30f64.ln() }).collect()
    }

    impl Tables {
        /// `alpha_schedule(time_step, N = num_classes − 1, att_1, att_T, ctt_1, ctt_T)` and the buffers of
        /// `DiffusionTransformer.__init__`.
        pub fn new(time_step: usize, num_classes: usize, att_1: f64, att_t: f64, ctt_1: f64, ctt_t: f64) -> Self {
            let n = (num_classes - 1) as f64;
            let ramp = |a: f64, b: f64| (0..time_step).map(move |i| i as f64 / (time_step - 1) as f64 * (b - a) + a);
            let att: Vec<f64> = std::iter::once(1.0).chain(ramp(att_1, att_t)).collect();
            let at: Vec<f64> = (0..time_step).map(|i| att[i + 1] / att[i]).collect();
            let ctt: Vec<f64> = std::iter::once(0.0).chain(ramp(ctt_1, ctt_t)).collect();
            let ct: Vec<f64> = (0..time_step).map(|i| 1.0 - (1.0 - ctt[i + 1]) / (1.0 - ctt[i])).collect();
            let bt: Vec<f64> = (0..time_step).map(|i| (1.0 - at[i] - ct[i]) / n).collect();
            let att: Vec<f64> = att[1..].iter().copied().chain([1.0]).collect();
            let ctt: Vec<f64> = ctt[1..].iter().copied().chain([0.0]).collect();
            let btt: Vec<f64> = (0..=time_step).map(|i| (1.0 - att[i] - ctt[i]) / n).collect();
            let ln = |v: &[f64]| v.iter().map(|x| x.ln()).collect::<Vec<_>>();
            let (log_ct, log_cumprod_ct) = (ln(&ct), ln(&ctt));
            Self {
                num_classes,
                log_at: ln(&at),
                log_bt: ln(&bt),
                log_1_min_ct: log_ct.iter().map(|&a| log_1_min_a(a)).collect(),
                log_ct,
                log_cumprod_at: ln(&att),
                log_cumprod_bt: ln(&btt),
                log_1_min_cumprod_ct: log_cumprod_ct.iter().map(|&a| log_1_min_a(a)).collect(),
                log_cumprod_ct,
            }
        }

        fn steps(&self) -> usize {
            self.log_at.len()
        }

        /// `q_pred(log_x_start, t)`: q(x_t | x0), `t` in −1..T (−1 wraps to the identity).
        pub fn q_pred(&self, log_x_start: &[f64], t: i64) -> Vec<f64> {
            let t = ((t + self.steps() as i64 + 1) % (self.steps() as i64 + 1)) as usize;
            let last = self.num_classes - 1;
            let mut out: Vec<f64> = log_x_start[..last]
                .iter()
                .map(|&x| log_add_exp(x + self.log_cumprod_at[t], self.log_cumprod_bt[t]))
                .collect();
            out.push(log_add_exp(log_x_start[last] + self.log_1_min_cumprod_ct[t], self.log_cumprod_ct[t]));
            out
        }

        /// `q_pred_one_timestep(log_x_t, t)`: q(x_t | x_{t−1}) as a function of x_{t−1}.
        fn q_pred_one_timestep(&self, log_x_t: &[f64], t: usize) -> Vec<f64> {
            let last = self.num_classes - 1;
            let mut out: Vec<f64> =
                log_x_t[..last].iter().map(|&x| log_add_exp(x + self.log_at[t], self.log_bt[t])).collect();
            out.push(log_add_exp(log_x_t[last] + self.log_1_min_ct[t], self.log_ct[t]));
            out
        }

        /// `q_posterior(log_x_start, log_x_t, t)`: p(x_{t−1} | x_t) (their indices) for `log_x_start` over the
        /// `num_classes − 1` regular categories and a one-hot `x_t`.
        pub fn q_posterior(&self, log_x_start: &[f64], x_t: usize, t: usize) -> Vec<f64> {
            let last = self.num_classes - 1;
            let mask = x_t == last;
            let log_x_t = log_onehot(x_t, self.num_classes);
            let log_zero = 1e-30f64.ln();
            let mut log_qt = self.q_pred(&log_x_t, t as i64);
            log_qt.truncate(last);
            if mask {
                log_qt = vec![self.log_cumprod_ct[t]; last];
            }
            let mut log_qt_one_timestep = self.q_pred_one_timestep(&log_x_t, t);
            log_qt_one_timestep[last] = log_zero;
            if mask {
                log_qt_one_timestep = vec![self.log_ct[t]; last];
                log_qt_one_timestep.push(0.0);
            }
            let mut q: Vec<f64> = log_x_start[..last].iter().zip(&log_qt).map(|(x, qt)| x - qt).collect();
            q.push(log_zero);
            let q_log_sum_exp = logsumexp(&q);
            let q: Vec<f64> = q.iter().map(|v| v - q_log_sum_exp).collect();
            self.q_pred(&q, t as i64 - 1)
                .iter()
                .zip(&log_qt_one_timestep)
                .map(|(a, b)| (a + b + q_log_sum_exp).clamp(-70.0, 0.0))
                .collect()
        }
    }
}

#[test]
fn the_uniform_case_equals_vq_diffusion() {
    for config in [ScheduleConfig::new(), ScheduleConfig::new().with_gamma_bar_end(0.99999)] {
        let schedule = PerCodeSchedule::from_priorities(&config, &[1.0; REGULAR], 0.5).unwrap();
        let theirs = vq_diffusion::Tables::new(
            config.steps,
            CLASSES,
            config.alpha_bar_start,
            config.alpha_bar_end,
            config.gamma_bar_start,
            config.gamma_bar_end,
        );
        let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
        let steps = [1usize, 2, 50, 99, 100];
        let (log_x0, x_t, cases) = positions(steps.len());
        let t =
            Tensor::from_data(TensorData::new(steps.map(|t| t as i64).to_vec(), [steps.len()]), &Default::default());
        let got = probabilities(posterior(log_x0, x_t, &log_schedule.transition(t)));
        for (row, &t) in steps.iter().enumerate() {
            compare(&format!("γ̄_T={} t={t}", config.gamma_bar_end), &got, row, &cases, |i, p| {
                // Their network output is clamped to [−70, 0] like ours.
                let log_x_start: Vec<f64> = log_probs(p).iter().map(|&l| f64::from(l)).collect();
                let out = theirs.q_posterior(&log_x_start, i, t - 1);
                std::array::from_fn(|j| out[j].exp())
            });
        }

        // q_pred(onehot(x0), t − 1) is our q(x_t | x0).
        let rows = config.steps + 1;
        let device = Default::default();
        let x0: Vec<i64> = (0..rows).flat_map(|_| 0..REGULAR as i64).collect();
        let x0 = Tensor::from_data(TensorData::new(x0, [rows, REGULAR]), &device);
        let t = Tensor::from_data(TensorData::new((0..rows as i64).collect::<Vec<_>>(), [rows]), &device);
        let got = probabilities(log_schedule.q_xt_given_x0(x0, t));
        for t in 0..rows {
            for k in 0..REGULAR {
                let want = theirs.q_pred(&vq_diffusion::log_onehot(k, CLASSES), t as i64 - 1);
                for (j, w) in want.iter().enumerate() {
                    let g = got[(t * REGULAR + k) * CLASSES + j];
                    assert!((g - w.exp()).abs() <= TOLERANCE, "t={t} x0={k} j={j}: {g} vs {}", w.exp());
                }
            }
        }
    }
}

#[test]
fn one_hot_of_the_truth_gives_the_true_posterior_through_log_one_hot() {
    // log_one_hot is what the loss feeds the posterior with; it must agree with the f64 one-hot path above.
    let (_, schedule) = schedules().swap_remove(1);
    let log_schedule = LogSchedule::<TestBackend>::new(&schedule, &Default::default());
    let brute = Brute { schedule: &schedule };
    let device = Default::default();
    let x0 = [0i64, 3, 5, 2, 4, 1, 3];
    let xt = [0i64, 6, 5, 1, 6, 1, 2];
    let log_x0 = log_one_hot::<TestBackend>(Tensor::from_data(TensorData::new(x0.to_vec(), [1, 7]), &device), REGULAR);
    let x_t = Tensor::from_data(TensorData::new(xt.to_vec(), [1, 7]), &device);
    let got = probabilities(posterior(log_x0, x_t, &log_schedule.jump(20, 10)));
    for (n, (&k, &i)) in x0.iter().zip(&xt).enumerate() {
        let p: [f64; REGULAR] = std::array::from_fn(|j| f64::from(j == k as usize));
        let want = brute.posterior(&p, i as usize, 10, 20);
        for j in 0..CLASSES {
            assert!((got[n * CLASSES + j] - want[j]).abs() <= TOLERANCE, "x0={k} x_t={i} j={j}");
        }
    }
}
