//! Timing the diffusion model, for `m2dm bench diffusion`: sampling latency and the training step.
//!
//! Timing belongs here, not in tests. The functions are generic over the backend, so the same loops measure
//! ndarray on a CPU and wgpu on a GPU; each timed iteration ends with [`Backend::sync`], so lazy backends finish
//! their work inside it. The models have fresh weights ([`untrained`]): the work of a sampling step or a training
//! step does not depend on the weights. Captions are in the synthetic dataset's style ([`CAPTIONS`]).
//!
//! A PyTorch reference (issue 9) should time the same work:
//! - sampling: [`sample`] of a batch of free-length requests with `S` reverse steps of a `T`-step schedule (one
//!   text encoding, then per step one denoiser pass (two with guidance), the posterior and a categorical draw);
//! - training: the forward sample `q(x_t | x0)`, the text encoder and the denoiser, the VLB + auxiliary loss,
//!   backward and one Adam update, on a batch of `[PAD]`-padded sequences of `N` tokens.

use std::time::Instant;

use burn::module::{AutodiffModule, Module};
use burn::optim::{GradientsParams, Optimizer};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Bool, Int, Tensor, TensorData};
use m2dm_core::ops::PackedWeights;
use m2dm_core::optim::FusedAdam;
use m2dm_core::timing::Timing;
use m2dm_text::Vocabulary;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::Error;
use crate::data::{TokenDataset, TokenExample};
use crate::loss::diffusion_loss;
use crate::model::{Denoise, DiffusionModel, TextToTokens};
use crate::process::{LogSchedule, q_sample};
use crate::sample::{SampleConfig, SampleRequest, sample};
use crate::train::{DiffusionTrainConfig, TrainedDiffusion, step_batch};

/// Captions in the style of the synthetic dataset's, of 4 to 13 words; benchmark batches cycle through them.
pub const CAPTIONS: &[&str] = &[
    "a person walks forward",
    "someone waves with their left hand",
    "a man jumps up and down twice",
    "a woman slowly walks backward and then turns left",
    "the person squats down and stands back up",
    "a figure kicks with the right leg",
    "a human runs forward quickly",
    "a person raises both arms above the head and then claps",
];

/// `n` captions, cycling through [`CAPTIONS`].
pub fn captions(n: usize) -> Vec<String> {
    CAPTIONS.iter().cycle().take(n).map(|c| (*c).to_string()).collect()
}

/// An in-memory token dataset of `items` random sequences over `num_codes` codes, of 10 to `max_tokens` tokens
/// (fewer when `max_tokens` is below 10; 10 tokens are the 40 frames of the shortest HumanML3D clip), each with
/// one caption of [`CAPTIONS`], cycling. With at least `CAPTIONS.len()` items its vocabulary holds every word of
/// [`CAPTIONS`].
///
/// # Errors
///
/// [`Error::NoCodes`] for `num_codes` 0, [`Error::Data`] for no items or `max_tokens` 0.
pub fn synthetic_tokens(num_codes: usize, items: usize, max_tokens: usize, seed: u64) -> Result<TokenDataset, Error> {
    if max_tokens == 0 {
        return Err(Error::Data("benchmark sequences of at most 0 tokens".into()));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let shortest = 10.min(max_tokens);
    let examples = captions(items)
        .into_iter()
        .map(|caption| {
            let len = rng.random_range(shortest..=max_tokens);
            let tokens = (0..len).map(|_| rng.random_range(0..num_codes.max(1)) as u32).collect();
            TokenExample { tokens, captions: vec![caption] }
        })
        .collect();
    TokenDataset::new(num_codes, examples)
}

/// `config` with the sizes of a [`synthetic_tokens`] set over `num_codes` codes filled in (codebook size,
/// vocabulary of [`CAPTIONS`]), and that vocabulary.
///
/// # Errors
///
/// What [`synthetic_tokens`] and [`DiffusionTrainConfig::validate`] report.
pub fn bench_config(
    config: DiffusionTrainConfig,
    num_codes: usize,
) -> Result<(DiffusionTrainConfig, Vocabulary), Error> {
    let data = synthetic_tokens(num_codes, CAPTIONS.len(), config.model.denoiser.max_tokens, 0)?;
    let (config, vocabulary) = config.for_data(&data);
    config.validate()?;
    Ok((config, vocabulary))
}

/// A model of `config` (sizes from [`bench_config`]) over `num_codes` codes with fresh weights and the uniform
/// base schedule; sampling speed depends on neither the weights nor the priorities.
///
/// burn draws parameters lazily, on their first use: this runs the model once on one caption and one all-`[MASK]`
/// sequence, so that drawing the weights (seconds for the paper's model) is not timed even without a warm-up.
///
/// # Errors
///
/// What [`bench_config`] reports, the model's and schedule's config errors, and [`Error::Backend`].
pub fn untrained<B: Backend>(
    config: DiffusionTrainConfig,
    num_codes: usize,
    device: &B::Device,
) -> Result<TrainedDiffusion<B>, Error> {
    let (config, vocabulary) = bench_config(config, num_codes)?;
    let schedule = config.per_code_schedule(None)?;
    let model: TextToTokens<B> = config.model.init(vocabulary, device)?;
    let (n, mask) = (model.max_tokens(), num_codes as i64 + 1);
    let text = model.encode_text(&[CAPTIONS[0]], device)?;
    let x_t = Tensor::<B, 2, Int>::from_data(TensorData::new(vec![mask; n], [1, n]), device);
    let t = Tensor::<B, 1, Int>::from_data(TensorData::new(vec![schedule.steps() as i64], [1]), device);
    let drop = Tensor::<B, 1, Bool>::from_data(TensorData::new(vec![false], [1]), device);
    model.log_x0(x_t, t, &text, drop).into_data();
    B::sync(device)?;
    Ok(TrainedDiffusion { config, model: DiffusionModel::Words(model), schedule, priorities: None })
}

/// Trainable parameters of a text-to-token model, by part.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ParamCount {
    /// The denoiser.
    pub denoiser: usize,
    /// The text encoder.
    pub text_encoder: usize,
    /// Both.
    pub total: usize,
}

impl ParamCount {
    /// The counts of `model`.
    pub fn of<B: Backend>(model: &TextToTokens<B>) -> Self {
        let (denoiser, text_encoder) = (model.denoiser.num_params(), model.text.num_params());
        Self { denoiser, text_encoder, total: denoiser + text_encoder }
    }
}

/// What [`sample_latency`] measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SampleBench {
    /// Motions per call.
    pub batch: usize,
    /// Reverse steps `S` per call.
    pub steps: usize,
    /// Steps `T` of the diffusion schedule.
    pub diffusion_steps: usize,
    /// Classifier-free guidance scale (not 1: two denoiser passes per step).
    pub guidance: f32,
    /// Untimed calls run first (the first draws the lazy parameters).
    pub warmup: usize,
    /// Seconds of the first call, warm-up or not: the one that packs the weights on the CPU backend (and draws
    /// the lazy parameters of fresh weights).
    pub first_call_s: f64,
    /// Seconds per call of [`sample`]; `per_second` is calls per second.
    pub per_call: Timing,
    /// Seconds per motion (a call's time over the batch); `per_second` is motions per second.
    pub per_motion: Timing,
    /// Mean tokens per motion of the last call (before the first `[PAD]`), to show that it sampled something.
    pub mean_tokens: f64,
}

/// Times [`sample`] (what `m2dm generate` runs) of `requests` as one batch with `config` (its `steps`, `None`
/// being all `T`): `warmup` untimed calls, then `iters` timed ones, each with the config's seed plus the call's
/// index. As a loaded generator does, the calls share one [`PackedWeights`]: on the CPU backend the first packs the
/// weights ([`first_call_s`](SampleBench::first_call_s)) and the others reuse the packing.
///
/// # Errors
///
/// [`Error::Data`] for `iters` of 0, [`Error::Backend`] if the backend fails to finish its work, and what
/// [`sample`] reports.
pub fn sample_latency<B: Backend, M: Denoise<B>>(
    model: &M,
    schedule: &LogSchedule<B>,
    requests: &[SampleRequest],
    config: &SampleConfig,
    warmup: usize,
    iters: usize,
    device: &B::Device,
) -> Result<SampleBench, Error> {
    if iters == 0 {
        return Err(Error::Data("no timed iterations".into()));
    }
    let packed = PackedWeights::new();
    let mut times = Vec::with_capacity(iters);
    let (mut mean_tokens, mut first_call_s) = (f64::NAN, f64::NAN);
    for i in 0..warmup + iters {
        let call = SampleConfig { seed: config.seed.wrapping_add(i as u64), ..config.clone() };
        let started = Instant::now();
        let sampled = {
            let _frozen = packed.freeze();
            sample(model, schedule, requests, &call, device)?
        };
        B::sync(device)?;
        let elapsed = started.elapsed().as_secs_f64();
        if i == 0 {
            first_call_s = elapsed;
        }
        if i >= warmup {
            times.push(elapsed);
        }
        mean_tokens = sampled.iter().map(|s| s.tokens.len()).sum::<usize>() as f64 / sampled.len().max(1) as f64;
    }
    let per_call = Timing::from_seconds(&times)?;
    Ok(SampleBench {
        batch: requests.len(),
        steps: config.step_times(schedule.steps()).len() - 1,
        diffusion_steps: schedule.steps(),
        guidance: config.guidance,
        warmup,
        first_call_s,
        per_call,
        per_motion: per_call.per_item(requests.len()),
        mean_tokens,
    })
}

/// What [`train_step`] measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TrainStepBench {
    /// Sequences per batch.
    pub batch: usize,
    /// Tokens per sequence (`[PAD]`-padded), the model's `N`.
    pub tokens: usize,
    /// Trainable parameters.
    pub params: ParamCount,
    /// Warm-up steps run before timing (the first one draws the lazy parameters).
    pub warmup: usize,
    /// Seconds per training step; `per_second` is steps per second.
    pub step: Timing,
    /// The loss of the last step, to show that the step computed something finite.
    pub last_loss: f64,
}

/// Times the training step of [`train`](crate::train::train) on random batches of a [`synthetic_tokens`] set
/// over the config's codebook: the forward sample `x_t ~ q(x_t | x0)` at `t ~ U{1..T}`, the text encoder and the
/// denoiser (text dropped with the config's `text_drop`), the VLB + auxiliary loss, backward, and one Adam update
/// at the config's learning rate (β = (0.9, 0.999) and weight decay as `train`). The batches are drawn before
/// each timed step. It runs `warmup` untimed steps, then `iters` timed ones.
///
/// `config` must have its data sizes filled in ([`bench_config`]); `vocabulary` is the text encoder's.
///
/// # Errors
///
/// A bad config, [`Error::Data`] for `batch` or `iters` of 0, [`Error::Backend`] if the backend fails to finish
/// its work, and what the text encoder reports.
pub fn train_step<B: AutodiffBackend>(
    config: &DiffusionTrainConfig,
    vocabulary: &Vocabulary,
    batch: usize,
    warmup: usize,
    iters: usize,
    device: &B::Device,
) -> Result<TrainStepBench, Error> {
    if batch == 0 {
        return Err(Error::Data("a benchmark batch of no sequences".into()));
    }
    if iters == 0 {
        return Err(Error::Data("no timed iterations".into()));
    }
    config.validate()?;
    let (num_codes, n) = (config.model.denoiser.num_codes, config.model.denoiser.max_tokens);
    let data = synthetic_tokens(num_codes, batch.max(CAPTIONS.len()), n, config.seed)?;
    let schedule = LogSchedule::<B>::new(&config.per_code_schedule(None)?, device);
    B::seed(device, config.seed);
    let mut model: TextToTokens<B> = config.model.init(vocabulary.clone(), device)?;
    let mut optim =
        FusedAdam::new((config.weight_decay > 0.0).then_some(config.weight_decay as f32)).init::<B, TextToTokens<B>>();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0xbe7c);
    let mut times = Vec::with_capacity(iters);
    let mut last_loss = f64::NAN;
    for i in 0..warmup + iters {
        let indices: Vec<usize> = (0..batch).map(|_| rng.random_range(0..data.len())).collect();
        let b = step_batch::<B>(&data, &indices, n, schedule.steps(), config.text_drop, &mut rng, device);
        let started = Instant::now();
        let x_t = q_sample(&schedule, b.x0.clone(), b.t.clone(), b.uniforms);
        let texts: Vec<&str> = b.captions.iter().map(String::as_str).collect();
        let text = model.encode_text(&texts, device)?;
        let log_x0 = model.log_x0(x_t.clone(), b.t.clone(), &text, b.drop);
        let loss = diffusion_loss(&schedule, b.x0, x_t, b.t, log_x0, config.aux_weight);
        let total = loss.total.clone();
        let grads = GradientsParams::from_grads(loss.total.backward(), &model);
        model = optim.step(config.lr, model, grads);
        B::sync(device)?;
        let elapsed = started.elapsed().as_secs_f64();
        if i >= warmup {
            times.push(elapsed);
        }
        if i + 1 == warmup + iters {
            last_loss = total.into_data().iter::<f64>().next().unwrap_or(f64::NAN);
        }
    }
    Ok(TrainStepBench {
        batch,
        tokens: n,
        params: ParamCount::of(&model.valid()),
        warmup,
        step: Timing::from_seconds(&times)?,
        last_loss,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};

    type TestBackend = NdArray<f32>;

    /// A very small model: 1 layer of width 16, 12 tokens.
    fn micro() -> DiffusionTrainConfig {
        let mut config = DiffusionTrainConfig::tiny();
        config.model.text = config.model.text.with_dim(16).with_layers(1).with_heads(2);
        config.model.denoiser =
            config.model.denoiser.with_dim(16).with_layers(1).with_heads(2).with_ff_dim(32).with_max_tokens(12);
        config.model.denoiser.text_dim = 16;
        config
    }

    #[test]
    fn synthetic_tokens_are_in_range_and_cover_the_captions() {
        let data = synthetic_tokens(7, 20, 12, 3).unwrap();
        assert_eq!((data.len(), data.num_codes()), (20, 7));
        assert!(data.items().iter().all(|i| (10..=12).contains(&i.tokens.len()) && i.tokens.iter().all(|&t| t < 7)));
        let mut seen: Vec<&str> = data.captions().collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), CAPTIONS.len());
        assert_eq!(synthetic_tokens(7, 20, 12, 3).unwrap(), data, "deterministic for a seed");
        assert!(synthetic_tokens(7, 3, 4, 0).unwrap().items().iter().all(|i| i.tokens.len() == 4));
        assert!(synthetic_tokens(0, 3, 4, 0).is_err() && synthetic_tokens(3, 0, 4, 0).is_err());
    }

    #[test]
    fn the_bench_config_knows_every_caption_word() {
        let (config, vocabulary) = bench_config(micro(), 9).unwrap();
        assert_eq!(config.model.denoiser.num_codes, 9);
        assert_eq!(config.model.text.vocab_size, vocabulary.len());
        for caption in CAPTIONS {
            assert!(!vocabulary.ids(caption).contains(&m2dm_text::UNK_ID), "{caption}");
        }
    }

    #[test]
    fn sample_latency_times_the_requested_calls() {
        let device = Default::default();
        let trained = untrained::<TestBackend>(micro(), 9, &device).unwrap();
        let schedule = trained.log_schedule(&device);
        let requests: Vec<SampleRequest> = captions(3).into_iter().map(SampleRequest::new).collect();
        let config = SampleConfig { steps: Some(4), ..SampleConfig::default() };
        let bench = sample_latency(&trained.model, &schedule, &requests, &config, 1, 2, &device).unwrap();
        assert_eq!((bench.batch, bench.steps, bench.diffusion_steps, bench.warmup), (3, 4, 100, 1));
        assert_eq!((bench.per_call.iters, bench.per_motion.iters), (2, 2));
        assert!(bench.first_call_s > 0.0 && bench.first_call_s.is_finite());
        assert!((bench.per_motion.median_s * 3.0 - bench.per_call.median_s).abs() < 1e-12);
        assert!((1.0..=12.0).contains(&bench.mean_tokens), "{}", bench.mean_tokens);
        let guided = SampleConfig { guidance: 2.0, steps: None, ..config.clone() };
        let bench = sample_latency(&trained.model, &schedule, &requests[..1], &guided, 0, 1, &device).unwrap();
        assert_eq!((bench.steps, bench.guidance), (100, 2.0));
        assert!(sample_latency(&trained.model, &schedule, &requests, &config, 0, 0, &device).is_err());
        let bad = SampleConfig { steps: Some(101), ..config };
        assert!(matches!(
            sample_latency(&trained.model, &schedule, &requests, &bad, 0, 1, &device),
            Err(Error::Sampling(_))
        ));
    }

    #[test]
    fn train_step_runs_the_requested_iterations() {
        let device = Default::default();
        let (config, vocabulary) = bench_config(micro(), 9).unwrap();
        let bench = train_step::<Autodiff<TestBackend>>(&config, &vocabulary, 3, 1, 2, &device).unwrap();
        assert_eq!((bench.batch, bench.tokens, bench.warmup, bench.step.iters), (3, 12, 1, 2));
        assert!(bench.last_loss.is_finite() && bench.last_loss > 0.0, "{}", bench.last_loss);
        let model = config.model.init::<TestBackend>(vocabulary.clone(), &device).unwrap();
        assert_eq!(bench.params, ParamCount::of(&model));
        assert_eq!(bench.params.total, model.num_params());
        assert!(train_step::<Autodiff<TestBackend>>(&config, &vocabulary, 0, 0, 1, &device).is_err());
        assert!(train_step::<Autodiff<TestBackend>>(&config, &vocabulary, 2, 0, 0, &device).is_err());
    }
}
