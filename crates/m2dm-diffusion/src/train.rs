//! Training the text-conditioned denoiser (paper §3.2, §4.1), generic over `B: AutodiffBackend`: its step and
//! validation in the loop every trainer shares ([`m2dm_core::run::train_loop`]).
//!
//! Each step takes a batch of token sequences, pads them with `[PAD]` to `N` tokens (so the model learns where a
//! motion ends), picks one caption per item, draws `t ~ U{1..T}` and `x_t ~ q(x_t | x0)` under the (per-code)
//! schedule, drops the text of each item with probability `text_drop` (classifier-free guidance), and minimises
//! the VLB plus the auxiliary `x0` loss ([`diffusion_loss`]). Adam with a linear warm-up (paper: lr 2e-4 after
//! 2000 iterations).
//!
//! Everything random in a step (the batch, captions, `t`, the forward sample, the text drop) is drawn from a
//! ChaCha stream seeded by the run's seed and the step, and the backend RNG (dropout) is reseeded the same way, so
//! a resumed run gives the same model as an uninterrupted one.
//!
//! The text encoder is the built-in word encoder, trained with the denoiser ([`TextToTokens`]), or a frozen
//! pretrained one ([`FrozenTextToTokens`]) whose features are computed once per distinct caption of the training
//! and validation data before the first step ([`FrozenTextEncoder::precompute`]).
//!
//! A run directory holds `config.json` (with the model sizes filled in from the data, and the text encoder in
//! `text_encoder`), `vocabulary.json` (the built-in encoder's), an optional `priorities.json` (the per-code scores
//! the schedule was built from), the JSONL log, checkpoints, and the final `model.mpk`.

use std::path::Path;
use std::time::Instant;

use burn::module::AutodiffModule;
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Bool, ElementConversion as _, Int, Tensor, TensorData};
use m2dm_core::npy::write_atomic;
use m2dm_core::optim::FusedAdam;
use m2dm_core::run::{
    Collective, LoopRun, Progress, RunDir, Schedule, StepLoss, Trainer, Warmup, check_schedule, run_workers, step_seed,
    train_loop,
};
use m2dm_text::{FrozenTextEncoder, TextEncoder, TextEncoderChoice, Vocabulary, WordEncoderConfig};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::data::TokenDataset;
use crate::denoiser::DenoiserConfig;
use crate::loss::diffusion_loss;
use crate::model::{Denoise, DiffusionModel, FrozenTextToTokens, TextToTokens, TextToTokensConfig};
use crate::process::{LogSchedule, q_sample};
use crate::schedule::{DEFAULT_WARP_LAMBDA, PerCodeSchedule, ScheduleConfig};

pub use m2dm_core::run::MODEL_FILE;
/// The vocabulary of the run's word encoder (runs with the built-in text encoder).
pub const VOCABULARY_FILE: &str = "vocabulary.json";
/// The per-code priority scores the run's schedule uses (absent: the uniform base schedule).
pub const PRIORITIES_FILE: &str = "priorities.json";

/// Everything a diffusion training run depends on; saved as `RUN/config.json` before the first step.
///
/// `model.denoiser.num_codes` and `model.text.vocab_size` are facts of the data: [`for_data`](Self::for_data)
/// fills them in. Missing fields of a config file take the values of [`tiny`](Self::tiny).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiffusionTrainConfig {
    /// The model. With a pretrained `text_encoder`, `model.text` (the built-in encoder) is unused and
    /// `model.denoiser.text_dim` is the pretrained encoder's width.
    pub model: TextToTokensConfig,
    /// The text encoder: `builtin` (trained with the denoiser), `clip:DIR` or `minilm:DIR` (frozen; the run
    /// records the directory, which generation loads it from).
    pub text_encoder: TextEncoderChoice,
    /// The base noise schedule.
    pub schedule: ScheduleConfig,
    /// Warp strength λ of the per-code schedules (DESIGN.md §5); unused without priorities.
    pub warp_lambda: f64,
    /// Weight of the auxiliary `x0` loss.
    pub aux_weight: f32,
    /// Probability of dropping an item's text (classifier-free guidance).
    pub text_drop: f64,
    /// Words seen fewer times in the training captions map to `<unk>`.
    pub min_word_count: usize,
    /// Sequences per batch.
    pub batch_size: usize,
    /// Optimisation steps.
    pub steps: u64,
    /// Learning rate after the warm-up (paper: 2e-4).
    pub lr: f64,
    /// Linear warm-up steps (paper: 2000).
    pub warmup_steps: u64,
    /// Adam's L2 weight decay.
    pub weight_decay: f64,
    /// Seed of the weights, the batches, the noise and dropout.
    pub seed: u64,
    /// Log the training losses every this many steps.
    pub log_every: u64,
    /// Validate every this many steps (and at the end).
    pub val_every: u64,
    /// Validation batches at most (0: the whole validation split).
    pub val_batches: usize,
    /// Write a checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
}

impl Default for DiffusionTrainConfig {
    fn default() -> Self {
        Self::tiny()
    }
}

impl DiffusionTrainConfig {
    /// The tiny model, sized to train on a laptop CPU in minutes. Sizes that come from the data are 0 until
    /// [`for_data`](Self::for_data).
    pub fn tiny() -> Self {
        let text = WordEncoderConfig::new(0).with_dim(64);
        let denoiser = DenoiserConfig::tiny(0, text.dim);
        Self {
            model: TextToTokensConfig::new(text, denoiser),
            text_encoder: TextEncoderChoice::Builtin,
            schedule: ScheduleConfig::new(),
            warp_lambda: DEFAULT_WARP_LAMBDA,
            aux_weight: 0.1,
            text_drop: 0.1,
            min_word_count: 1,
            batch_size: 32,
            steps: 3000,
            lr: 1e-3,
            warmup_steps: 100,
            weight_decay: 0.0,
            seed: 0,
            log_every: 10,
            val_every: 500,
            val_batches: 8,
            checkpoint_every: 250,
        }
    }

    /// The paper's diffusion training (§4.1, "Implementation details"; train with the `wgpu` feature on a GPU).
    /// Each value, and where it comes from:
    ///
    /// - the denoiser: 12 layers, 8 heads, width 512 (the paper's), MLP 2048 (4 × width, VQ-Diffusion's; not in
    ///   the paper), no dropout ([`DenoiserConfig`]);
    /// - `batch_size` 64, `lr` 2e-4 after `warmup_steps` 2000 linear warm-up iterations, `steps` 100,000: the
    ///   paper's;
    /// - the text: the paper conditions on CLIP's text features. A preset cannot name a directory of weights, so
    ///   this one trains the built-in word encoder (width 512) unless `--text-encoder clip:DIR` is given, which is
    ///   the paper's setting;
    /// - not in the paper, with where they come from: `T` = 100 steps and the base schedule's ends
    ///   (ᾱ_T = 9e-6, γ̄_T = 0.9, [`ScheduleConfig`]; VQ-Diffusion's shape, its γ̄_T lowered from 0.99999 so that
    ///   replacement stays alive), the warp strength λ = 0.5 of the per-code schedules (DESIGN.md §5), the
    ///   auxiliary `x0` loss weight 0.1, text dropout 0.1 for classifier-free guidance (whose scale is a
    ///   sampling option, 1 by default), no weight decay (the paper gives weight decay for the VQ-VAE only).
    pub fn paper() -> Self {
        let text = WordEncoderConfig::new(0).with_dim(512);
        let denoiser = DenoiserConfig::humanml3d(0, text.dim);
        Self {
            model: TextToTokensConfig::new(text, denoiser),
            batch_size: 64,
            steps: 100_000,
            lr: 2e-4,
            warmup_steps: 2000,
            val_every: 5000,
            val_batches: 0,
            checkpoint_every: 5000,
            ..Self::tiny()
        }
    }

    /// This config with the sizes of `data` filled in, and the vocabulary of its captions (for the built-in text
    /// encoder).
    pub fn for_data(mut self, data: &TokenDataset) -> (Self, Vocabulary) {
        let vocabulary = Vocabulary::build(data.captions(), self.min_word_count);
        self.model.text.vocab_size = vocabulary.len();
        self.model.denoiser.num_codes = data.num_codes();
        (self, vocabulary)
    }

    /// This config conditioned on the frozen encoder `choice` of width `text_dim`, with the codebook size of
    /// `data` filled in.
    pub fn for_frozen_text(mut self, data: &TokenDataset, choice: TextEncoderChoice, text_dim: usize) -> Self {
        self.text_encoder = choice;
        self.model.denoiser.num_codes = data.num_codes();
        self.model.denoiser.text_dim = text_dim;
        self
    }

    /// Checks the fields.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidTrainConfig`] naming the field, or what the model and schedule configs report.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(Error::InvalidTrainConfig { field, reason: format!("= {value} {reason}") })
        };
        self.schedule.validate()?;
        if self.model.denoiser.num_codes == 0 {
            return bad("model.denoiser.num_codes", "0".into(), "must be the codebook size (see for_data)");
        }
        if self.text_encoder == TextEncoderChoice::Builtin {
            self.model.validate()?;
            if self.model.text.vocab_size < 2 {
                let size = self.model.text.vocab_size.to_string();
                return bad("model.text.vocab_size", size, "must hold <pad> and <unk>");
            }
        } else {
            self.model.denoiser.validate()?;
        }
        if self.batch_size == 0 {
            return bad("batch_size", "0".into(), "must be at least 1");
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("weight_decay", self.weight_decay.to_string(), "must be non-negative");
        }
        if !(0.0..1.0).contains(&self.text_drop) {
            return bad("text_drop", self.text_drop.to_string(), "must be in [0, 1)");
        }
        if !(self.aux_weight.is_finite() && self.aux_weight >= 0.0) {
            return bad("aux_weight", self.aux_weight.to_string(), "must be non-negative");
        }
        if !self.warp_lambda.is_finite() {
            return bad("warp_lambda", self.warp_lambda.to_string(), "must be finite");
        }
        let every =
            [("log_every", self.log_every), ("val_every", self.val_every), ("checkpoint_every", self.checkpoint_every)];
        check_schedule(self.lr, &every).map_err(|b| Error::InvalidTrainConfig { field: b.field, reason: b.reason })?;
        Ok(())
    }

    /// The per-code schedule of `priorities` (one score per code plus `[PAD]`), or the base schedule without.
    ///
    /// # Errors
    ///
    /// What [`PerCodeSchedule::from_priorities`] reports, and [`Error::Model`] when the scores are not one per
    /// code plus `[PAD]`.
    pub fn per_code_schedule(&self, priorities: Option<&[f32]>) -> Result<PerCodeSchedule, Error> {
        let regular = self.model.denoiser.num_codes + 1;
        match priorities {
            Some(scores) if scores.len() != regular => Err(Error::Model(format!(
                "the priorities hold {} scores, but the codebook of {} codes needs {regular} (one per code, then [PAD])",
                scores.len(),
                regular - 1
            ))),
            Some(scores) => {
                if let Some((i, s)) = scores.iter().enumerate().find(|(_, s)| !s.is_finite() || **s < 0.0) {
                    return Err(Error::Model(format!(
                        "priority score {i} is {s}; scores must be finite and non-negative"
                    )));
                }
                if scores.iter().all(|s| *s == 0.0) {
                    return Err(Error::Model("every priority score is 0, which orders no code before another".into()));
                }
                PerCodeSchedule::from_priorities(&self.schedule, scores, self.warp_lambda)
            }
            None => PerCodeSchedule::from_priorities(&self.schedule, &vec![1.0; regular], self.warp_lambda),
        }
    }
}

/// Validation figures of a model on token data.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Validation {
    /// Mean VLB term per token (nats), at the seeded validation steps.
    pub vlb: f64,
    /// Mean auxiliary `x0` loss per token (nats).
    pub aux: f64,
    /// Share of positions where the most probable `x0` is the true id.
    pub x0_accuracy: f64,
    /// Sequences scored.
    pub items: usize,
}

/// What [`train`] reached; the last validation, when there was validation data.
pub type TrainSummary = m2dm_core::run::TrainSummary<Option<Validation>>;

/// The figures of a logged training step.
#[derive(Serialize)]
struct StepFigures {
    loss: f64,
    vlb: f64,
    aux: f64,
}

/// The tensors of one training (or validation) batch.
pub(crate) struct StepBatch<B: Backend> {
    pub(crate) x0: Tensor<B, 2, Int>,
    pub(crate) t: Tensor<B, 1, Int>,
    pub(crate) uniforms: Tensor<B, 2>,
    pub(crate) drop: Tensor<B, 1, Bool>,
    pub(crate) captions: Vec<String>,
}

impl<B: Backend> StepBatch<B> {
    /// Items `rows` of the batch (a data-parallel worker's share).
    fn rows(self, rows: std::ops::Range<usize>) -> StepBatch<B> {
        if rows.start == 0 && rows.end == self.captions.len() {
            return self;
        }
        StepBatch {
            x0: self.x0.slice([rows.clone()]),
            t: self.t.slice([rows.clone()]),
            uniforms: self.uniforms.slice([rows.clone()]),
            drop: self.drop.slice([rows.clone()]),
            captions: self.captions[rows].to_vec(),
        }
    }
}

/// The items of a training step: the configured batch, or the whole data when it holds fewer.
fn effective_batch(config: &DiffusionTrainConfig, data: &TokenDataset) -> usize {
    config.batch_size.min(data.len())
}

/// Builds the batch of `indices`: sequences padded with `[PAD]` (cut to `n`), one caption each, `t`, the forward
/// sample's uniforms and the text drop, all from `rng`.
pub(crate) fn step_batch<B: Backend>(
    data: &TokenDataset,
    indices: &[usize],
    n: usize,
    steps: usize,
    text_drop: f64,
    rng: &mut ChaCha8Rng,
    device: &B::Device,
) -> StepBatch<B> {
    let batch = indices.len();
    let pad = data.num_codes() as i64;
    let mut ids = vec![pad; batch * n];
    let mut captions = Vec::with_capacity(batch);
    for (b, &i) in indices.iter().enumerate() {
        let item = &data.items()[i];
        for (slot, &id) in ids[b * n..(b + 1) * n].iter_mut().zip(&item.tokens) {
            *slot = i64::from(id);
        }
        captions.push(item.captions[rng.random_range(0..item.captions.len())].clone());
    }
    let t: Vec<i64> = (0..batch).map(|_| rng.random_range(1..=steps) as i64).collect();
    let uniforms: Vec<f32> = (0..batch * n).map(|_| rng.random::<f32>()).collect();
    let drop: Vec<bool> = (0..batch).map(|_| rng.random_bool(text_drop)).collect();
    StepBatch {
        x0: Tensor::from_data(TensorData::new(ids, [batch, n]), device),
        t: Tensor::from_data(TensorData::new(t, [batch]), device),
        uniforms: Tensor::from_data(TensorData::new(uniforms, [batch, n]), device),
        drop: Tensor::from_data(TensorData::new(drop, [batch]), device),
        captions,
    }
}

/// The item indices of training step `step`: epochs of a seeded shuffle, `batch_size` at a time (the last,
/// incomplete batch of an epoch is dropped when the data holds a full batch).
fn batch_indices(len: usize, batch_size: usize, seed: u64, step: u64) -> Vec<usize> {
    let per_epoch = (len / batch_size).max(1) as u64;
    let (epoch, within) = (step / per_epoch, (step % per_epoch) as usize);
    let mut order: Vec<usize> = (0..len).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(step_seed(seed, epoch) ^ 0x5eed));
    let start = within * batch_size;
    order[start..(start + batch_size).min(len)].to_vec()
}

/// Scores `model` on `data`: items in order, `batch_size` at a time, at most `max_batches` batches (0: all), each
/// at steps and noise drawn from a fixed seed, so two calls on the same model agree.
///
/// # Errors
///
/// What the text encoder reports.
pub fn validate<B: Backend, M: Denoise<B>>(
    model: &M,
    schedule: &LogSchedule<B>,
    data: &TokenDataset,
    config: &DiffusionTrainConfig,
    device: &B::Device,
) -> Result<Validation, Error> {
    let n = model.max_tokens();
    let mut rng = ChaCha8Rng::seed_from_u64(0x7a1);
    let (mut vlb, mut aux, mut correct, mut positions, mut items) = (0.0, 0.0, 0usize, 0usize, 0usize);
    let indices: Vec<usize> = (0..data.len()).collect();
    for (i, chunk) in indices.chunks(config.batch_size).enumerate() {
        if config.val_batches > 0 && i >= config.val_batches {
            break;
        }
        let batch = step_batch::<B>(data, chunk, n, schedule.steps(), 0.0, &mut rng, device);
        let x_t = q_sample(schedule, batch.x0.clone(), batch.t.clone(), batch.uniforms);
        let texts: Vec<&str> = batch.captions.iter().map(String::as_str).collect();
        let text = model.encode_text(&texts, device)?;
        let log_x0 = model.log_x0(x_t.clone(), batch.t.clone(), &text, batch.drop);
        let predicted = log_x0.clone().argmax(2).squeeze_dim::<2>(2);
        let hits: i64 = predicted.equal(batch.x0.clone()).int().sum().into_scalar().elem();
        let loss = diffusion_loss(schedule, batch.x0, x_t, batch.t, log_x0, config.aux_weight);
        let rows = chunk.len();
        vlb += f64::from(loss.vlb.into_scalar().elem::<f32>()) * rows as f64;
        aux += f64::from(loss.aux.into_scalar().elem::<f32>()) * rows as f64;
        correct += hits as usize;
        positions += rows * n;
        items += rows;
    }
    if items == 0 {
        return Err(Error::Data("the validation split has no item".into()));
    }
    Ok(Validation {
        vlb: vlb / items as f64,
        aux: aux / items as f64,
        x0_accuracy: correct as f64 / positions as f64,
        items,
    })
}

/// What a run conditions its denoiser on.
#[derive(Clone, Debug)]
pub enum TextConditioning {
    /// The built-in word encoder with this vocabulary (saved in the run), trained with the denoiser.
    Words(Vocabulary),
    /// A frozen pretrained encoder (the one `config.text_encoder` names).
    Frozen(FrozenTextEncoder),
}

/// Train (or resume) a text-to-token model in `run`.
///
/// `run` must have been created with `config` (filled in by [`DiffusionTrainConfig::for_data`] or
/// [`for_frozen_text`](DiffusionTrainConfig::for_frozen_text)); when it holds a checkpoint, training resumes from
/// it. `text` is the text encoder: the word encoder's vocabulary (saved in the run) or the frozen encoder, which
/// first encodes every distinct caption of the data. `priorities` are the per-code scores of the schedule (saved in
/// the run; `None`: the uniform base schedule). `stop_after` ends the call early, after that many steps in total,
/// with a checkpoint.
///
/// # Errors
///
/// A bad config, data that does not fit the model (codebook size, sequences longer than `N`), and file errors.
#[allow(clippy::too_many_arguments)]
pub fn train<B: AutodiffBackend>(
    config: &DiffusionTrainConfig,
    run: &RunDir,
    text: &TextConditioning,
    priorities: Option<&[f32]>,
    train_data: &TokenDataset,
    val_data: Option<&TokenDataset>,
    device: &B::Device,
    progress: &mut dyn Progress,
    stop_after: Option<u64>,
) -> Result<TrainSummary, Error> {
    let devices = std::slice::from_ref(device);
    train_parallel::<B>(config, run, text, priorities, train_data, val_data, devices, progress, stop_after)
}

/// [`train`] data-parallel, one worker per device ([`m2dm_core::run::parallel`]): each trains on its equal share
/// of every batch (the batch, the smaller of `batch_size` and the training sequences, must split evenly), and the
/// model is the one a single worker trains at the whole batch, to float rounding. Worker 0 writes the run.
///
/// # Errors
///
/// As [`train`], and a batch that does not split evenly, or workers that cannot exchange their gradients.
#[allow(clippy::too_many_arguments)]
pub fn train_parallel<B: AutodiffBackend>(
    config: &DiffusionTrainConfig,
    run: &RunDir,
    text: &TextConditioning,
    priorities: Option<&[f32]>,
    train_data: &TokenDataset,
    val_data: Option<&TokenDataset>,
    devices: &[B::Device],
    progress: &mut dyn Progress,
    stop_after: Option<u64>,
) -> Result<TrainSummary, Error> {
    config.validate()?;
    let started = Instant::now();
    match (text, &config.text_encoder) {
        (TextConditioning::Words(_), TextEncoderChoice::Builtin) => {}
        (TextConditioning::Frozen(frozen), TextEncoderChoice::Pretrained { .. })
            if TextEncoder::<B>::dim(frozen) == config.model.denoiser.text_dim => {}
        (_, choice) => {
            return Err(Error::Model(format!(
                "the run's config asks for the text encoder {choice} (width {}), but the trainer was given another",
                config.model.denoiser.text_dim
            )));
        }
    }
    let n = config.model.denoiser.max_tokens;
    for (what, data) in [("training", Some(train_data)), ("validation", val_data)] {
        let Some(data) = data else { continue };
        if data.num_codes() != config.model.denoiser.num_codes {
            return Err(Error::Model(format!(
                "the {what} tokens come from a codebook of {} codes, the model has {}",
                data.num_codes(),
                config.model.denoiser.num_codes
            )));
        }
        if data.max_len() > n {
            return Err(Error::Data(format!(
                "a {what} sequence has {} tokens, more than the model's {n} (max_tokens)",
                data.max_len()
            )));
        }
    }
    let per_code = config.per_code_schedule(priorities)?;
    let workers = devices.len().max(1);
    m2dm_core::run::Shard::new(0, workers)?.check_batch("batch_size", effective_batch(config, train_data)).map_err(
        |bad| {
            Error::Model(format!(
                "{} {} (the batch is the smaller of it and the training sequences)",
                bad.field, bad.reason
            ))
        },
    )?;
    let Some(device) = devices.first() else { return Err(m2dm_core::Error::Collective("no device".into()).into()) };
    if let Some(scores) = priorities {
        save_json(&run.path().join(PRIORITIES_FILE), &scores)?;
        // Loading checks the file against this, so a run never falls back to the uniform schedule unnoticed.
        run.record_files(&[PRIORITIES_FILE])?;
    }
    let data = Data { train: train_data, val: val_data, per_code };
    B::seed(device, config.seed);
    let at = LoopRun { run, stop_after, started };
    match text {
        TextConditioning::Words(vocabulary) => {
            vocabulary.save(&run.path().join(VOCABULARY_FILE))?;
            let model: TextToTokens<B> = config.model.init(vocabulary.clone(), device)?;
            train_model(config, model, &data, devices, progress, at)
        }
        TextConditioning::Frozen(frozen) => {
            let captions = train_data.captions().chain(val_data.into_iter().flat_map(TokenDataset::captions));
            let encoded = frozen.precompute(captions, 64, progress)?;
            progress.note(&format!(
                "{}: {encoded} caption(s) encoded, {} cached, in {:.1} s",
                frozen.name(),
                frozen.cached(),
                started.elapsed().as_secs_f64()
            ));
            let model = FrozenTextToTokens::<B>::new(&config.model.denoiser, frozen.clone(), device)?;
            train_model(config, model, &data, devices, progress, at)
        }
    }
}

/// The token data and the schedule of a run.
struct Data<'a> {
    train: &'a TokenDataset,
    val: Option<&'a TokenDataset>,
    per_code: PerCodeSchedule,
}

/// The denoiser's part of the training loop ([`m2dm_core::run::train_loop`]), for either kind of model: its
/// batches, its loss and its validation.
struct DiffusionTrainer<'a, B: AutodiffBackend, M> {
    config: &'a DiffusionTrainConfig,
    data: &'a Data<'a>,
    /// The schedule's tables on this worker's device, for training and (without autodiff) validation.
    schedule: LogSchedule<B>,
    val_schedule: Option<LogSchedule<B::InnerBackend>>,
    device: &'a B::Device,
    /// The workers this one trains with.
    collective: &'a dyn Collective<B>,
    model: std::marker::PhantomData<M>,
}

impl<B, M> Trainer<B> for DiffusionTrainer<'_, B, M>
where
    B: AutodiffBackend,
    M: AutodiffModule<B> + Denoise<B>,
    M::InnerModule: Denoise<B::InnerBackend>,
{
    type Model = M;
    type Figures = StepFigures;
    type Validation = Option<Validation>;
    type Error = Error;
    const LABEL: &'static str = "train diffusion";

    fn loss(&mut self, model: &M, step: u64, log: bool) -> Result<StepLoss<B, StepFigures>, Error> {
        let (config, train_data, schedule) = (self.config, self.data.train, &self.schedule);
        let n = config.model.denoiser.max_tokens;
        let batch_size = effective_batch(config, train_data);
        let mut rng = ChaCha8Rng::seed_from_u64(step_seed(config.seed ^ 0xd1ff, step));
        let indices = batch_indices(train_data.len(), batch_size, config.seed, step);
        // The whole batch of the step, drawn as one worker draws it; this worker trains on its rows.
        let whole = step_batch::<B>(train_data, &indices, n, schedule.steps(), config.text_drop, &mut rng, self.device);
        let shard = self.collective.shard();
        let batch = whole.rows(shard.rows(indices.len()));
        // Every term is a mean over the batch's rows, so the workers' shares of rows add up to the whole.
        let share = batch.captions.len() as f64 / indices.len() as f64;
        let x_t = q_sample(schedule, batch.x0.clone(), batch.t.clone(), batch.uniforms);
        let texts: Vec<&str> = batch.captions.iter().map(String::as_str).collect();
        let text = model.encode_text(&texts, self.device)?;
        let log_x0 = model.log_x0(x_t.clone(), batch.t.clone(), &text, batch.drop);
        let loss = diffusion_loss(schedule, batch.x0, x_t, batch.t, log_x0, config.aux_weight);
        let figures = if log {
            let values = Tensor::cat(vec![loss.total.clone(), loss.vlb.clone(), loss.aux.clone()], 0);
            let values: Vec<f64> = values.into_data().iter::<f32>().map(|v| f64::from(v) * share).collect();
            match self.collective.sum_values(&values, self.device)?[..] {
                [loss, vlb, aux] => Some(StepFigures { loss, vlb, aux }),
                _ => return Err(Error::Data("the workers' loss figures came back cut".into())),
            }
        } else {
            None
        };
        if let Some(f) = &figures
            && !f.loss.is_finite()
        {
            return Err(Error::Data(format!("the loss is not finite ({}) at step {}", f.loss, step + 1)));
        }
        let loss = if shard.workers() == 1 { loss.total } else { loss.total.mul_scalar(share) };
        Ok(StepLoss { loss, figures })
    }

    fn collective(&self) -> &dyn Collective<B> {
        self.collective
    }

    fn describe(&self, f: &StepFigures) -> String {
        format!("loss {:.4} vlb {:.4} aux {:.4}", f.loss, f.vlb, f.aux)
    }

    fn validate(&mut self, model: &M::InnerModule, _step: u64) -> Result<Option<Validation>, Error> {
        match (self.data.val, &self.val_schedule) {
            (Some(val_data), Some(val_schedule)) => {
                Ok(Some(validate(model, val_schedule, val_data, self.config, self.device)?))
            }
            _ => Ok(None),
        }
    }

    fn describe_validation(&self, step: u64, v: &Option<Validation>) -> String {
        match v {
            Some(v) => {
                format!(
                    "step {step}: val vlb {:.4}, aux {:.4}, x0 accuracy {:.1}%",
                    v.vlb,
                    v.aux,
                    100.0 * v.x0_accuracy
                )
            }
            None => format!("step {step}: no validation split"),
        }
    }
}

impl DiffusionTrainConfig {
    /// The loop's schedule: steps, warm-up, logging, validation and checkpoints.
    pub fn loop_schedule(&self) -> Schedule {
        Schedule {
            steps: self.steps,
            warmup: Warmup { lr: self.lr, steps: self.warmup_steps },
            seed: self.seed,
            log_every: self.log_every,
            val_every: self.val_every,
            checkpoint_every: self.checkpoint_every,
        }
    }
}

/// The training loop of [`train`], for either kind of model, one worker per device.
fn train_model<B, M>(
    config: &DiffusionTrainConfig,
    model: M,
    data: &Data<'_>,
    devices: &[B::Device],
    progress: &mut dyn Progress,
    at: LoopRun<'_>,
) -> Result<TrainSummary, Error>
where
    B: AutodiffBackend,
    M: AutodiffModule<B> + Denoise<B> + Sync,
    M::InnerModule: Denoise<B::InnerBackend>,
{
    // Materialised once (parameters are lazy) and then copied, so that every worker starts from the same weights
    // with the same parameter ids.
    let Some(first) = devices.first() else { return Err(m2dm_core::Error::Collective("no device".into()).into()) };
    let model = model.fork(first);
    run_workers::<B, _, Error, _>(devices, progress, |collective, device, progress| {
        let optim = FusedAdam::new((config.weight_decay > 0.0).then_some(config.weight_decay as f32)).init::<B, M>();
        let mut trainer = DiffusionTrainer {
            config,
            data,
            schedule: LogSchedule::new(&data.per_code, device),
            val_schedule: data.val.map(|_| LogSchedule::new(&data.per_code, device)),
            device,
            collective,
            model: std::marker::PhantomData,
        };
        train_loop(&mut trainer, model.clone().fork(device), optim, &config.loop_schedule(), at, device, progress)
    })
}

fn save_json(path: &Path, value: &impl Serialize) -> Result<(), Error> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::Core(m2dm_core::Error::invalid(path.display().to_string(), e.to_string())))?;
    Ok(write_atomic(path, text.as_bytes())?)
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, Error> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| Error::Core(m2dm_core::Error::Read { path: path.to_path_buf(), source }))?;
    serde_json::from_str(&text)
        .map_err(|e| Error::Core(m2dm_core::Error::invalid(path.display().to_string(), e.to_string())))
}

/// A trained text-to-token model loaded from a run directory.
#[derive(Debug)]
pub struct TrainedDiffusion<B: Backend> {
    /// The training configuration (model sizes, schedule).
    pub config: DiffusionTrainConfig,
    /// The model.
    pub model: DiffusionModel<B>,
    /// The per-code schedule it was trained with.
    pub schedule: PerCodeSchedule,
    /// The priority scores of that schedule, when it has them.
    pub priorities: Option<Vec<f32>>,
}

impl<B: Backend> TrainedDiffusion<B> {
    /// The schedule's log tables on `device`, for sampling.
    pub fn log_schedule(&self, device: &B::Device) -> LogSchedule<B> {
        LogSchedule::new(&self.schedule, device)
    }

    /// The text conditioning to resume its training with.
    pub fn conditioning(&self) -> TextConditioning {
        match &self.model {
            DiffusionModel::Words(m) => TextConditioning::Words(m.text.vocabulary().clone()),
            DiffusionModel::Frozen(m) => TextConditioning::Frozen(m.text.clone()),
        }
    }
}

/// Load the final model of a run (`RUN/model.mpk`), or its last checkpoint when the run is not finished, with its
/// text encoder: the built-in one from `RUN/vocabulary.json`, a pretrained one from the directory the config
/// records.
///
/// # Errors
///
/// A missing or damaged run, config, vocabulary or model file, named; a pretrained encoder that cannot be loaded or
/// whose width is not the denoiser's.
pub fn load_run<B: Backend>(path: &Path, device: &B::Device) -> Result<TrainedDiffusion<B>, Error> {
    let run = RunDir::open(path)?;
    run.verify_files(MODEL_FILE)?;
    let config: DiffusionTrainConfig = run.config()?;
    config.validate()?;
    run.expect_kind("diffusion", "a diffusion run (from `m2dm train diffusion`)")?;
    let priorities_path = path.join(PRIORITIES_FILE);
    // The manifest says whether the run was trained with priorities: a missing or replaced file is an error,
    // not a silent switch of schedule.
    run.verify_files(PRIORITIES_FILE)?;
    if run.manifest().is_some() && !run.records(PRIORITIES_FILE) && priorities_path.exists() {
        return Err(Error::Core(m2dm_core::Error::invalid(
            priorities_path.display().to_string(),
            "is not part of this run: it was trained with the uniform schedule; remove the file",
        )));
    }
    let priorities: Option<Vec<f32>> =
        if priorities_path.is_file() { Some(read_json(&priorities_path)?) } else { None };
    let schedule = config.per_code_schedule(priorities.as_deref())?;
    let frozen = config.text_encoder.load::<B>(device).map_err(|e| {
        Error::Model(format!(
            "{} was trained with the text encoder {}, which cannot be loaded: {e}",
            path.display(),
            config.text_encoder
        ))
    })?;
    let model = match frozen {
        None => {
            let vocabulary = Vocabulary::load(&path.join(VOCABULARY_FILE))?;
            let model: TextToTokens<B> = config.model.init(vocabulary, device)?;
            DiffusionModel::Words(run.load_model(model, device)?)
        }
        Some(frozen) => {
            let model = FrozenTextToTokens::<B>::new(&config.model.denoiser, frozen, device).map_err(|e| {
                Error::Model(format!("{}: {e} (the text encoder of {})", path.display(), config.text_encoder))
            })?;
            DiffusionModel::Frozen(run.load_model(model, device)?)
        }
    };
    Ok(TrainedDiffusion { config, model, schedule, priorities })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_cover_each_epoch_once_and_depend_only_on_seed_and_step() {
        let (len, batch) = (10, 3);
        let mut seen: Vec<usize> = (0..3).flat_map(|s| batch_indices(len, batch, 7, s)).collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 9, "three batches of an epoch are disjoint");
        assert_eq!(batch_indices(len, batch, 7, 4), batch_indices(len, batch, 7, 4));
        assert_ne!(batch_indices(len, batch, 7, 0), batch_indices(len, batch, 7, 3), "epochs reshuffle");
        assert_eq!(batch_indices(2, 5, 1, 0).len(), 2);
    }

    #[test]
    fn the_paper_preset_has_the_papers_values() {
        let c = DiffusionTrainConfig::paper();
        let d = &c.model.denoiser;
        assert_eq!((d.layers, d.heads, d.dim), (12, 8, 512), "§4.1's denoiser");
        assert_eq!((c.batch_size, c.steps, c.warmup_steps), (64, 100_000, 2000), "§4.1's batch and iterations");
        assert!((c.lr - 2e-4).abs() < 1e-15);
    }
}
