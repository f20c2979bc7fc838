//! Sampling: the reverse process from the prior `q(x_T)` to token ids (M2DM §3.2, with VQ-Diffusion's fast
//! inference and classifier-free guidance).
//!
//! Each step `t → s` (`s < t`) asks the model for `p_θ(x0 | x_t, text)`, reshapes it (guidance, temperature,
//! truncation, length constraints), and draws `x_s ~ Σ_k q(x_s | x_t, x0 = k) p_θ(x0 = k | x_t)`
//! ([`posterior`]). With `S = T` steps this is the full chain; with fewer, the chain jumps `t → s` with the
//! cumulative coefficients of the skipped steps ([`LogSchedule::jump`]). The last step (`s = 0`) draws `x0` from
//! `p_θ(x0 | x_t)` itself.
//!
//! - **Guidance**: `log p = log p_∅ + w · (log p_text − log p_∅)`, renormalised, with `p_∅` the model with the
//!   text dropped. `w = 1` is plain conditional sampling (the unconditional pass is skipped).
//! - **Temperature** divides `log p(x0)` before renormalising; **truncation** `r < 1` keeps, at each position,
//!   the most probable categories whose mass reaches `r` (at least one), as VQ-Diffusion's truncation rate.
//! - **Length**: free (the motion ends at the first `[PAD]`; `[PAD]` is barred from the first position so a
//!   motion has at least one token), or fixed: positions from the length on are held at `[PAD]` and `[PAD]` is
//!   barred before it, so the length is exact.
//! - **Inpainting**: positions the caller fixes are held at their ids in every `x_t`; only the others are sampled.
//!
//! Randomness comes from one seeded ChaCha stream per call, drawn as one uniform number per position and step,
//! so a seed gives the same tokens on every backend (up to float rounding at category boundaries).
//! [`sample_seeded`] gives every request a stream of its own instead, so that what a request gets does not depend
//! on the other requests it is batched with (a server batching its clients' requests).

use burn::tensor::activation::log_softmax;
use burn::tensor::backend::Backend;
use burn::tensor::{Bool, Int, Tensor, TensorData};
use m2dm_text::TextFeatures;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::host_step::{self, StepConstants, StepInputs};
use crate::model::Denoise;
use crate::process::{LOG_ZERO, LogSchedule, posterior, sample_categorical};

/// How to sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleConfig {
    /// Reverse steps `S` (`1..=T`); `None` runs all `T`.
    pub steps: Option<usize>,
    /// Classifier-free guidance scale `w` (1: none).
    pub guidance: f32,
    /// Keep the top-`r` probability mass of `p(x0)` at each step (1: all).
    pub truncation: f32,
    /// Temperature of `p(x0)` (1: as the model says).
    pub temperature: f32,
    /// Seed of the sampler's random stream.
    pub seed: u64,
}

impl Default for SampleConfig {
    fn default() -> Self {
        Self { steps: None, guidance: 1.0, truncation: 1.0, temperature: 1.0, seed: 0 }
    }
}

impl SampleConfig {
    /// Checks the values against a schedule of `steps` diffusion steps.
    ///
    /// # Errors
    ///
    /// [`Error::Sampling`] naming the offending field.
    pub fn validate(&self, steps: usize) -> Result<(), Error> {
        if let Some(s) = self.steps
            && !(1..=steps).contains(&s)
        {
            return Err(Error::Sampling(format!("steps must be in 1..={steps}, got {s}")));
        }
        if !self.guidance.is_finite() || self.guidance < 0.0 {
            return Err(Error::Sampling(format!("guidance must be finite and >= 0, got {}", self.guidance)));
        }
        if !(self.truncation > 0.0 && self.truncation <= 1.0) {
            return Err(Error::Sampling(format!("truncation must be in (0, 1], got {}", self.truncation)));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(Error::Sampling(format!("temperature must be finite and > 0, got {}", self.temperature)));
        }
        Ok(())
    }

    /// The steps the reverse chain visits, from `T` down to 0: `round(T·(S − i)/S)` for `i = 0..=S`.
    pub fn step_times(&self, steps: usize) -> Vec<usize> {
        let s = self.steps.unwrap_or(steps).clamp(1, steps);
        let mut times: Vec<usize> = (0..=s).map(|i| ((steps * (s - i)) as f64 / s as f64).round() as usize).collect();
        times.dedup();
        times
    }
}

/// One motion to sample.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SampleRequest {
    /// The caption.
    pub text: String,
    /// Fixed length in tokens (`1..=N`), or `None` for a free length.
    pub length: Option<usize>,
    /// Positions held at a known id (inpainting), `(position, id)` with `id` a code or `[PAD]`.
    pub known: Vec<(usize, u32)>,
}

impl SampleRequest {
    /// A free-length request for `text`.
    pub fn new(text: impl Into<String>) -> Self {
        Self { text: text.into(), ..Self::default() }
    }
}

/// One sampled sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sampled {
    /// All `N` ids (codes and `[PAD]`).
    pub ids: Vec<u32>,
    /// The motion's tokens: the ids before the first `[PAD]`.
    pub tokens: Vec<u32>,
}

/// Samples token sequences for a batch of requests.
///
/// # Errors
///
/// [`Error::Sampling`] for an empty batch, a bad config, a length out of `1..=N`, or a known position out of range
/// or with an id that is not a code or `[PAD]`; what the text encoder reports.
pub fn sample<B: Backend, M: Denoise<B>>(
    model: &M,
    schedule: &LogSchedule<B>,
    requests: &[SampleRequest],
    config: &SampleConfig,
    device: &B::Device,
) -> Result<Vec<Sampled>, Error> {
    sample_with(
        model,
        schedule,
        requests,
        config,
        Noise::Shared(Box::new(ChaCha8Rng::seed_from_u64(config.seed))),
        Tail::for_backend::<B>(),
        device,
    )
}

/// As [`sample`], with the random stream of request `i` seeded by `seeds[i]` (`config.seed` is not used): a
/// request's tokens are those it gets when sampled alone with its seed, whatever else is in the batch.
///
/// # Errors
///
/// As [`sample`]; [`Error::Sampling`] when `seeds` and `requests` differ in length.
pub fn sample_seeded<B: Backend, M: Denoise<B>>(
    model: &M,
    schedule: &LogSchedule<B>,
    requests: &[SampleRequest],
    seeds: &[u64],
    config: &SampleConfig,
    device: &B::Device,
) -> Result<Vec<Sampled>, Error> {
    if seeds.len() != requests.len() {
        return Err(Error::Sampling(format!("{} seeds for {} requests", seeds.len(), requests.len())));
    }
    let streams = seeds.iter().map(|&s| ChaCha8Rng::seed_from_u64(s)).collect();
    sample_with(model, schedule, requests, config, Noise::PerRequest(streams), Tail::for_backend::<B>(), device)
}

/// Where the uniform numbers of the reverse chain come from.
enum Noise {
    /// One stream for the whole batch, row after row.
    Shared(Box<ChaCha8Rng>),
    /// A stream for each request.
    PerRequest(Vec<ChaCha8Rng>),
}

impl Noise {
    /// One uniform number per position of each of `batch` rows of `n`, row-major.
    fn draw(&mut self, batch: usize, n: usize) -> Vec<f32> {
        match self {
            Noise::Shared(rng) => (0..batch * n).map(|_| rng.random::<f32>()).collect(),
            Noise::PerRequest(streams) => {
                streams.iter_mut().flat_map(|rng| (0..n).map(|_| rng.random::<f32>()).collect::<Vec<_>>()).collect()
            }
        }
    }

    /// [`draw`](Self::draw) as a tensor `[batch, n]`.
    fn uniforms<B: Backend>(&mut self, batch: usize, n: usize, device: &B::Device) -> Tensor<B, 2> {
        Tensor::from_data(TensorData::new(self.draw(batch, n), [batch, n]), device)
    }
}

/// Where a reverse step goes from `log p(x0)` to the next ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tail {
    /// Tensor operations on the model's device.
    Tensor,
    /// One parallel pass per position on the host ([`host_step`]), for the CPU backend, whose elementwise
    /// operations run on one thread.
    Host,
}

impl Tail {
    fn for_backend<B: Backend>() -> Self {
        if m2dm_core::ops::on_cpu::<B>() { Tail::Host } else { Tail::Tensor }
    }
}

fn sample_with<B: Backend, M: Denoise<B>>(
    model: &M,
    schedule: &LogSchedule<B>,
    requests: &[SampleRequest],
    config: &SampleConfig,
    mut noise: Noise,
    tail: Tail,
    device: &B::Device,
) -> Result<Vec<Sampled>, Error> {
    config.validate(schedule.steps())?;
    if requests.is_empty() {
        return Err(Error::Sampling("nothing to sample: no requests".into()));
    }
    if schedule.num_codes() != model.num_codes() {
        return Err(Error::Sampling(format!(
            "the schedule is for {} codes but the model has {}",
            schedule.num_codes(),
            model.num_codes()
        )));
    }
    let batch = requests.len();
    let n = model.max_tokens();
    let num_codes = model.num_codes();
    let constraints = Constraints::new(requests, n, num_codes, tail, device)?;
    let texts: Vec<&str> = requests.iter().map(|r| r.text.as_str()).collect();
    let text = model.encode_text(&texts, device)?;
    let guided = config.guidance != 1.0;
    let (text, drop) =
        if guided { doubled(text, batch, device) } else { (text, bool_tensor(&vec![false; batch], device)) };
    // The text's part of the model, once for all steps.
    let context = model.context(&text, drop);

    let prior = schedule.log_prior().expand([batch, n, num_codes + 2]);
    let mut x = sample_categorical(prior, noise.uniforms(batch, n, device));
    x = constraints.hold(x);
    let mut x_host = match tail {
        Tail::Host => ids_on_host(x.clone())?,
        Tail::Tensor => Vec::new(),
    };

    let times = config.step_times(schedule.steps());
    // The timestep's part of the model for every step visited (all but the last time, 0), before the weights are
    // frozen: each of its weights is used once, in one product for all steps (a caller's longer-lived scope, a
    // Generator's, packs them too, and the text encoder's, for its next calls).
    let visited: Vec<i64> = times[..times.len() - 1].iter().map(|&t| t as i64).collect();
    let count = visited.len();
    let time = model.time(Tensor::from_data(TensorData::new(visited, [count]), device));
    // The model's weights are the same at every step: the CPU backend packs each for its products once.
    let _frozen = m2dm_core::ops::frozen_weights();
    for (step, pair) in times.windows(2).enumerate() {
        let (t, s) = (pair[0], pair[1]);
        let time = model.time_row(&time, step);
        let log_x0 = if guided {
            let out = model.log_x0_with_context(Tensor::cat(vec![x.clone(), x.clone()], 0), &time, &context);
            let cond = out.clone().narrow(0, 0, batch);
            let uncond = out.narrow(0, batch, batch);
            guided_log_probs(cond, uncond, config.guidance)
        } else {
            model.log_x0_with_context(x.clone(), &time, &context)
        };
        let log_x0 = reshape_x0(log_x0, config.temperature, config.truncation);
        if tail == Tail::Host {
            let log_x0 = log_x0
                .into_data()
                .convert::<f32>()
                .into_vec::<f32>()
                .map_err(|e| Error::Sampling(format!("reading log p(x0) at step {t}: {e:?}")))?;
            let step = (s > 0).then(|| StepConstants::new(&schedule.jump_logs(t, s)));
            let inputs = StepInputs {
                log_x0: &log_x0,
                bias: &constraints.bias_host,
                x_t: &x_host,
                uniforms: &noise.draw(batch, n),
                held: &constraints.held_host,
            };
            x_host = host_step::next_ids(inputs, num_codes + 1, step.as_ref());
            let ids: Vec<i64> = x_host.iter().map(|&id| i64::from(id)).collect();
            x = Tensor::from_data(TensorData::new(ids, [batch, n]), device);
            continue;
        }
        let bias = constraints.bias.clone().expect("the tensor step has the bias on the device");
        let log_x0 = log_softmax(log_x0 + bias, 2);
        let log_next = if s == 0 {
            // The last step draws x0 itself; [MASK] has no mass.
            let mask_column = Tensor::full([batch, n, 1], LOG_ZERO, device);
            Tensor::cat(vec![log_x0, mask_column], 2)
        } else {
            posterior(log_x0, x.clone(), &schedule.jump(t, s))
        };
        x = sample_categorical(log_next, noise.uniforms(batch, n, device));
        x = constraints.hold(x);
    }

    let ids = match tail {
        Tail::Host => x_host,
        Tail::Tensor => ids_on_host(x)?,
    };
    Ok(ids
        .chunks(n)
        .map(|row| {
            let end = row.iter().position(|&v| v as usize == num_codes).unwrap_or(n);
            Sampled { tokens: row[..end].to_vec(), ids: row.to_vec() }
        })
        .collect())
}

/// The ids of `x`, row-major.
fn ids_on_host<B: Backend>(x: Tensor<B, 2, Int>) -> Result<Vec<u32>, Error> {
    let ids = x.into_data().convert::<i64>();
    let ids = ids.as_slice::<i64>().map_err(|e| Error::Sampling(format!("reading sampled ids: {e:?}")))?;
    Ok(ids.iter().map(|&v| v as u32).collect())
}

/// `log p = log p_∅ + w·(log p_text − log p_∅)`, renormalised over the last dimension.
pub fn guided_log_probs<B: Backend>(cond: Tensor<B, 3>, uncond: Tensor<B, 3>, guidance: f32) -> Tensor<B, 3> {
    log_softmax(uncond.clone() + (cond - uncond).mul_scalar(guidance), 2)
}

/// Temperature, then truncation to the top-`r` mass, of `log p(x0)` `[B, N, K']`; the result is renormalised.
pub fn reshape_x0<B: Backend>(log_x0: Tensor<B, 3>, temperature: f32, truncation: f32) -> Tensor<B, 3> {
    let mut log_x0 = log_x0;
    if temperature != 1.0 {
        log_x0 = log_softmax(log_x0.div_scalar(temperature), 2);
    }
    if truncation < 1.0 {
        let probs = log_x0.clone().exp();
        let (sorted, _) = probs.clone().sort_descending_with_indices(2);
        // Keep a category while the mass before it is below r; the most probable is always kept.
        let before = sorted.clone().cumsum(2) - sorted.clone();
        let kept = before.lower_elem(truncation).int().sum_dim(2); // [B, N, 1], >= 1
        let threshold = sorted.gather(2, kept.sub_scalar(1));
        let drop = probs.lower(threshold);
        log_x0 = log_softmax(log_x0.mask_fill(drop, LOG_ZERO), 2);
    }
    log_x0
}

/// Length and inpainting constraints of a batch.
struct Constraints<B: Backend> {
    /// Added to `log p(x0)` `[B, N, K']`: `LOG_ZERO` on barred categories; on the device for the tensor step
    /// (`None` for the host step).
    bias: Option<Tensor<B, 3>>,
    /// Held ids, `[B, N]`, and where they apply.
    held_ids: Tensor<B, 2, Int>,
    held: Tensor<B, 2, Bool>,
    /// The bias and the held ids on the host, for the host step.
    bias_host: Vec<f32>,
    held_host: Vec<Option<u32>>,
}

impl<B: Backend> Constraints<B> {
    fn new(
        requests: &[SampleRequest],
        n: usize,
        num_codes: usize,
        tail: Tail,
        device: &B::Device,
    ) -> Result<Self, Error> {
        let regular = num_codes + 1;
        let pad = num_codes;
        let batch = requests.len();
        let mut bias = vec![0.0f32; batch * n * regular];
        let mut held_ids = vec![0i64; batch * n];
        let mut held = vec![false; batch * n];
        for (b, request) in requests.iter().enumerate() {
            let mut hold = |pos: usize, id: usize| {
                held_ids[b * n + pos] = id as i64;
                held[b * n + pos] = true;
            };
            match request.length {
                Some(length) => {
                    if !(1..=n).contains(&length) {
                        return Err(Error::Sampling(format!("request {b}: length {length} tokens is outside 1..={n}")));
                    }
                    (length..n).for_each(|pos| hold(pos, pad));
                    for pos in 0..length {
                        bias[(b * n + pos) * regular + pad] = LOG_ZERO;
                    }
                }
                None => bias[b * n * regular + pad] = LOG_ZERO,
            }
            for &(pos, id) in &request.known {
                if pos >= n || id as usize > pad {
                    return Err(Error::Sampling(format!(
                        "request {b}: known token {id} at position {pos} is outside {n} positions of codes 0..{num_codes} and [PAD] {pad}"
                    )));
                }
                hold(pos, id as usize);
            }
        }
        let held_host = held.iter().zip(&held_ids).map(|(&held, &id)| held.then_some(id as u32)).collect();
        let (bias, bias_host) = match tail {
            Tail::Tensor => (Some(Tensor::from_data(TensorData::new(bias, [batch, n, regular]), device)), Vec::new()),
            Tail::Host => (None, bias),
        };
        Ok(Self {
            bias,
            held_ids: Tensor::from_data(TensorData::new(held_ids, [batch, n]), device),
            held: Tensor::from_data(TensorData::new(held, [batch, n]), device),
            bias_host,
            held_host,
        })
    }

    /// `x` with the held positions set to their ids.
    fn hold(&self, x: Tensor<B, 2, Int>) -> Tensor<B, 2, Int> {
        x.mask_where(self.held.clone(), self.held_ids.clone())
    }
}

/// The text features twice, the second copy with the text dropped: one batch for the guided pass.
fn doubled<B: Backend>(
    text: TextFeatures<B>,
    batch: usize,
    device: &B::Device,
) -> (TextFeatures<B>, Tensor<B, 1, Bool>) {
    let text = TextFeatures {
        tokens: Tensor::cat(vec![text.tokens.clone(), text.tokens], 0),
        padding: Tensor::cat(vec![text.padding.clone(), text.padding], 0),
        pooled: Tensor::cat(vec![text.pooled.clone(), text.pooled], 0),
    };
    let mut drop = vec![false; batch];
    drop.extend(std::iter::repeat_n(true, batch));
    (text, bool_tensor(&drop, device))
}

fn bool_tensor<B: Backend>(values: &[bool], device: &B::Device) -> Tensor<B, 1, Bool> {
    Tensor::from_data(TensorData::new(values.to_vec(), [values.len()]), device)
}

#[cfg(test)]
mod tests {
    use burn::backend::NdArray;

    use super::*;
    use crate::schedule::{PerCodeSchedule, ScheduleConfig};

    type TestBackend = NdArray<f32>;

    /// A model that knows the answer: `log p(x0)` is (almost) one-hot on `cond` with the text and on `uncond`
    /// without, whatever `x_t` and `t`.
    struct Oracle {
        cond: Vec<u32>,
        uncond: Vec<u32>,
        codes: usize,
    }

    impl Oracle {
        fn log_probs(&self, ids: &[u32], batch: usize) -> Tensor<TestBackend, 3> {
            let regular = self.codes + 1;
            let mut values = vec![-20.0f32; batch * ids.len() * regular];
            for b in 0..batch {
                for (pos, &id) in ids.iter().enumerate() {
                    values[(b * ids.len() + pos) * regular + id as usize] = 0.0;
                }
            }
            log_softmax(Tensor::from_data(TensorData::new(values, [batch, ids.len(), regular]), &Default::default()), 2)
        }
    }

    /// Text features the test models ignore (they read only the drop flags), refusing an empty caption.
    fn placeholder_text(
        texts: &[&str],
        device: &burn::tensor::Device<TestBackend>,
    ) -> Result<TextFeatures<TestBackend>, Error> {
        if texts.iter().any(|t| t.trim().is_empty()) {
            return Err(Error::Sampling("empty caption".into()));
        }
        let b = texts.len();
        Ok(TextFeatures {
            tokens: Tensor::zeros([b, 1, 2], device),
            padding: Tensor::from_data(TensorData::new(vec![false; b], [b, 1]), device),
            pooled: Tensor::zeros([b, 2], device),
        })
    }

    impl Denoise<TestBackend> for Oracle {
        /// The rows' drop flags.
        type Context = Tensor<TestBackend, 1, Bool>;
        /// It does not depend on the step.
        type Time = ();

        fn num_codes(&self) -> usize {
            self.codes
        }
        fn max_tokens(&self) -> usize {
            self.cond.len()
        }
        fn encode_text(
            &self,
            texts: &[&str],
            device: &burn::tensor::Device<TestBackend>,
        ) -> Result<TextFeatures<TestBackend>, Error> {
            placeholder_text(texts, device)
        }
        fn context(
            &self,
            _text: &TextFeatures<TestBackend>,
            drop_text: Tensor<TestBackend, 1, Bool>,
        ) -> Tensor<TestBackend, 1, Bool> {
            drop_text
        }
        fn time(&self, _t: Tensor<TestBackend, 1, Int>) {}
        fn time_row(&self, _time: &(), _index: usize) {}
        fn log_x0_with_context(
            &self,
            x_t: Tensor<TestBackend, 2, Int>,
            _time: &(),
            drop_text: &Tensor<TestBackend, 1, Bool>,
        ) -> Tensor<TestBackend, 3> {
            let batch = x_t.dims()[0];
            let drops: Vec<bool> = drop_text.clone().into_data().iter::<bool>().collect();
            let rows: Vec<_> =
                drops.iter().map(|&d| self.log_probs(if d { &self.uncond } else { &self.cond }, 1)).collect();
            assert_eq!(rows.len(), batch);
            Tensor::cat(rows, 0)
        }
    }

    fn setup(codes: usize) -> LogSchedule<TestBackend> {
        let schedule = PerCodeSchedule::from_priorities(&ScheduleConfig::new(), &vec![1.0; codes + 1], 0.5).unwrap();
        LogSchedule::new(&schedule, &Default::default())
    }

    #[test]
    fn step_times_run_from_t_to_zero() {
        let config = SampleConfig { steps: Some(25), ..SampleConfig::default() };
        let times = config.step_times(100);
        assert_eq!(times.len(), 26);
        assert_eq!((times[0], times[1], times[25]), (100, 96, 0));
        assert_eq!(SampleConfig::default().step_times(100), (0..=100).rev().collect::<Vec<_>>());
        let odd = SampleConfig { steps: Some(7), ..SampleConfig::default() }.step_times(10);
        assert!(odd.windows(2).all(|w| w[0] > w[1]) && odd[0] == 10 && *odd.last().unwrap() == 0);
    }

    #[test]
    fn an_oracle_is_reproduced_by_the_full_and_the_fast_chain() {
        let codes = 6;
        let oracle = Oracle { cond: vec![0, 5, 2, 2, 6, 6], uncond: vec![1, 1, 1, 6, 6, 6], codes };
        let schedule = setup(codes);
        let device = Default::default();
        let requests = vec![SampleRequest::new("x"), SampleRequest::new("y")];
        for steps in [None, Some(25), Some(1)] {
            let config = SampleConfig { steps, seed: 3, ..SampleConfig::default() };
            let out = sample(&oracle, &schedule, &requests, &config, &device).unwrap();
            for s in &out {
                assert_eq!(s.ids, oracle.cond, "steps {steps:?}");
                assert_eq!(s.tokens, vec![0, 5, 2, 2]);
            }
        }
        // Strong guidance follows the text; the unconditional answer would start with 1.
        let config = SampleConfig { steps: Some(10), guidance: 3.0, ..SampleConfig::default() };
        let out = sample(&oracle, &schedule, &requests[..1], &config, &device).unwrap();
        assert_eq!(out[0].ids, oracle.cond);
        // Guidance 0 is the unconditional model (PAD at 0 is barred, so it stays the uncond answer's code 1).
        let config = SampleConfig { steps: Some(10), guidance: 0.0, ..SampleConfig::default() };
        let out = sample(&oracle, &schedule, &requests[..1], &config, &device).unwrap();
        assert_eq!(out[0].ids, oracle.uncond);
    }

    #[test]
    fn guidance_one_is_the_conditional_distribution() {
        let oracle = Oracle { cond: vec![0, 3, 1], uncond: vec![2, 2, 2], codes: 4 };
        let cond = oracle.log_probs(&oracle.cond, 2);
        let uncond = oracle.log_probs(&oracle.uncond, 2);
        let guided = guided_log_probs(cond.clone(), uncond.clone(), 1.0);
        let diff: f32 = (guided - cond.clone()).abs().max().into_scalar();
        assert!(diff < 1e-5, "{diff}");
        let far: f32 = (guided_log_probs(cond.clone(), uncond, 2.0) - cond).abs().max().into_scalar();
        assert!(far > 1.0, "a scale of 2 must change the distribution");
    }

    #[test]
    fn truncation_keeps_the_top_mass_and_temperature_sharpens() {
        let device = Default::default();
        let p = [0.5f32, 0.3, 0.15, 0.05];
        let log_p = Tensor::<TestBackend, 3>::from_data(TensorData::new(p.map(f32::ln).to_vec(), [1, 1, 4]), &device);
        let kept = |r: f32| -> Vec<f32> { reshape_x0(log_p.clone(), 1.0, r).exp().into_data().iter::<f32>().collect() };
        // r = 0.7: 0.5 (mass before 0) and 0.3 (before: 0.5 < 0.7) stay; 0.15 (before 0.8) goes.
        let q = kept(0.7);
        assert!((q[0] - 0.625).abs() < 1e-5 && (q[1] - 0.375).abs() < 1e-5 && q[2] < 1e-6 && q[3] < 1e-6, "{q:?}");
        // A tiny r keeps the top category alone.
        let q = kept(0.01);
        assert!((q[0] - 1.0).abs() < 1e-5, "{q:?}");
        let q = kept(1.0);
        assert!((q[3] - 0.05).abs() < 1e-5, "{q:?}");
        let cold: Vec<f32> = reshape_x0(log_p.clone(), 0.5, 1.0).exp().into_data().iter::<f32>().collect();
        assert!(cold[0] > 0.6 && cold[3] < 0.05, "{cold:?}");
    }

    #[test]
    fn bad_settings_are_errors() {
        for config in [
            SampleConfig { steps: Some(0), ..SampleConfig::default() },
            SampleConfig { steps: Some(101), ..SampleConfig::default() },
            SampleConfig { truncation: 0.0, ..SampleConfig::default() },
            SampleConfig { temperature: f32::NAN, ..SampleConfig::default() },
            SampleConfig { guidance: -1.0, ..SampleConfig::default() },
        ] {
            assert!(config.validate(100).is_err(), "{config:?}");
        }
        let oracle = Oracle { cond: vec![0, 1], uncond: vec![0, 1], codes: 3 };
        let schedule = setup(3);
        let device = Default::default();
        let config = SampleConfig::default();
        assert!(sample(&oracle, &schedule, &[], &config, &device).is_err());
        let known = SampleRequest { known: vec![(2, 0)], ..SampleRequest::new("a") };
        assert!(sample(&oracle, &schedule, &[known], &config, &device).is_err());
        let known = SampleRequest { known: vec![(0, 4)], ..SampleRequest::new("a") };
        assert!(sample(&oracle, &schedule, &[known], &config, &device).is_err());
        assert!(sample(&oracle, &setup(4), &[SampleRequest::new("a")], &config, &device).is_err());
    }

    /// A model with spread-out, changing answers: `log p(x0)` a wave over the categories whose phase moves with the
    /// position, its current id, the step and the text, so that every step's draws depend on the last.
    struct Wave {
        codes: usize,
        tokens: usize,
    }

    impl Denoise<TestBackend> for Wave {
        type Context = Tensor<TestBackend, 1, Bool>;
        /// The steps, on the host.
        type Time = Vec<i64>;

        fn num_codes(&self) -> usize {
            self.codes
        }
        fn max_tokens(&self) -> usize {
            self.tokens
        }
        fn encode_text(
            &self,
            texts: &[&str],
            device: &burn::tensor::Device<TestBackend>,
        ) -> Result<TextFeatures<TestBackend>, Error> {
            placeholder_text(texts, device)
        }
        fn context(
            &self,
            _text: &TextFeatures<TestBackend>,
            drop_text: Tensor<TestBackend, 1, Bool>,
        ) -> Tensor<TestBackend, 1, Bool> {
            drop_text
        }
        fn time(&self, t: Tensor<TestBackend, 1, Int>) -> Vec<i64> {
            t.into_data().convert::<i64>().iter::<i64>().collect()
        }
        fn time_row(&self, time: &Vec<i64>, index: usize) -> Vec<i64> {
            vec![time[index]]
        }
        fn log_x0_with_context(
            &self,
            x_t: Tensor<TestBackend, 2, Int>,
            time: &Vec<i64>,
            drop_text: &Tensor<TestBackend, 1, Bool>,
        ) -> Tensor<TestBackend, 3> {
            let [batch, n] = x_t.dims();
            let regular = self.codes + 1;
            let ids: Vec<i64> = x_t.into_data().convert::<i64>().iter::<i64>().collect();
            let steps: Vec<i64> = if time.len() == 1 { vec![time[0]; batch] } else { time.clone() };
            let drops: Vec<bool> = drop_text.clone().into_data().iter::<bool>().collect();
            let mut values = Vec::with_capacity(batch * n * regular);
            for b in 0..batch {
                for pos in 0..n {
                    let phase = 0.37 * pos as f32 + 0.011 * ids[b * n + pos] as f32 + 0.05 * steps[b] as f32;
                    let phase = phase + if drops[b] { 1.1 } else { 0.0 };
                    values.extend((0..regular).map(|k| 2.5 * (0.21 * k as f32 + phase).sin()));
                }
            }
            let logits = Tensor::from_data(TensorData::new(values, [batch, n, regular]), &Default::default());
            log_softmax(logits, 2)
        }
    }

    /// The host step and the tensor step sample the same ids, with every setting that reaches the step: free and
    /// fixed lengths, known tokens, guidance, temperature, truncation, full and fast chains, shared and per-request
    /// streams.
    #[test]
    fn the_host_and_the_tensor_step_sample_the_same_ids() {
        let model = Wave { codes: 40, tokens: 12 };
        let schedule = setup(40);
        let device = Default::default();
        let requests = vec![
            SampleRequest::new("free"),
            SampleRequest { length: Some(5), ..SampleRequest::new("five") },
            SampleRequest { known: vec![(0, 3), (4, 40), (7, 11)], ..SampleRequest::new("known") },
        ];
        let configs = [
            SampleConfig { steps: Some(25), seed: 1, ..SampleConfig::default() },
            SampleConfig { steps: None, seed: 2, ..SampleConfig::default() },
            SampleConfig { steps: Some(10), guidance: 2.5, temperature: 0.7, truncation: 0.9, seed: 3 },
        ];
        let mut differing = 0;
        for config in &configs {
            let run = |tail: Tail, seeded: bool| {
                let noise = if seeded {
                    Noise::PerRequest((7..10).map(ChaCha8Rng::seed_from_u64).collect())
                } else {
                    Noise::Shared(Box::new(ChaCha8Rng::seed_from_u64(config.seed)))
                };
                sample_with(&model, &schedule, &requests, config, noise, tail, &device).expect("sampled")
            };
            for seeded in [false, true] {
                let (host, tensor) = (run(Tail::Host, seeded), run(Tail::Tensor, seeded));
                assert_eq!(host, tensor, "{config:?}, per-request streams: {seeded}");
                differing += usize::from(host[0].ids != run(Tail::Host, !seeded)[0].ids);
            }
            let first = &run(Tail::Host, false);
            assert_eq!(first[1].tokens.len(), 5);
            assert_eq!((first[2].ids[0], first[2].ids[4], first[2].ids[7]), (3, 40, 11));
        }
        assert!(differing > 0, "the streams never mattered: the comparison would not see a wrong draw");
    }
}
