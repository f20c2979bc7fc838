//! Training the VQ-VAE (paper §3.1, §4.1 "Implementation details"), generic over
//! `B: AutodiffBackend`: its step, codebook initialisation and validation in the loop every trainer
//! shares ([`m2dm_core::run::train_loop`]).
//!
//! - Adam, β = (0.9, 0.999), weight decay 1e-4 (L2, as PyTorch's `Adam(weight_decay=…)`), learning
//!   rate 1e-4 after a linear warm-up, on random 64-frame crops of the training split.
//! - Validation on the `val` split: reconstruction loss, MPJPE in millimetres after
//!   `recover_from_ric` on de-normalised features, codebook usage (codes used, perplexity).
//! - The run directory ([`m2dm_core::run`]) gets the configuration before the first step, `Mean.npy`
//!   / `Std.npy` of the data, a JSONL log of every logged step, and atomic checkpoints (model,
//!   optimiser, step). The final model is `RUN/model.mpk`.
//! - Resuming continues from the last checkpoint and gives the same model as an uninterrupted run:
//!   the batch of step `s` is a pure function of the seed and `s`
//!   ([`Batcher::batch_at_step`]), the backend RNG (dropout) is reseeded from the seed and the step
//!   before every step, and the optimiser state is restored.

use std::path::Path;
use std::time::Instant;

use burn::module::{AutodiffModule, Module};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Tensor, TensorData};
use m2dm_core::dataset::{Batcher, MotionDataset};
use m2dm_core::kinematics_tensor::recover_from_ric;
use m2dm_core::normalize::MeanStd;
use m2dm_core::optim::FusedAdam;
use m2dm_core::run::{
    Checkpoint, Collective, LoopRun, Progress, RunDir, Schedule, StepLoss, Trainer, Warmup, check_schedule,
    run_workers, train_loop,
};
use m2dm_core::{DatasetKind, Features, MotionLayout};
use serde::{Deserialize, Serialize};

use crate::latent_pool::LatentPool;
use crate::{CodebookUsage, Error, VqVae, VqVaeConfig};

pub use m2dm_core::run::MODEL_FILE;

/// Everything a VQ-VAE training run depends on; saved as `RUN/config.json` before the first step.
///
/// Missing fields of a config file take the values of [`VqTrainConfig::tiny`], except `model`,
/// which must be complete (print one with `m2dm train vq --print-config`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VqTrainConfig {
    /// The model.
    pub model: VqVaeConfig,
    /// Dataset convention of the data.
    pub dataset: DatasetKind,
    /// Training crop, frames (paper: 64).
    pub window: usize,
    /// Crops per batch.
    pub batch_size: usize,
    /// Optimisation steps (unless [`epochs`](Self::epochs) says otherwise).
    pub steps: u64,
    /// Learning rate after the warm-up (paper: 1e-4).
    pub lr: f64,
    /// Linear warm-up steps (unless [`epochs`](Self::epochs) says otherwise).
    pub warmup_steps: u64,
    /// The run's length and warm-up in epochs of the training split, as the paper counts them (100 epochs, 5 of
    /// warm-up): when given, `steps` and `warmup_steps` are these times the whole batches per epoch of the data
    /// the run trains on, worked out when it starts (and again, identically, when it resumes: the data is
    /// fingerprinted). `--steps` replaces it with a step count.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epochs: Option<Epochs>,
    /// Adam's L2 weight decay (paper: 1e-4).
    pub weight_decay: f64,
    /// Seed of the weights, the batches and dropout.
    pub seed: u64,
    /// Log the training losses every this many steps.
    pub log_every: u64,
    /// Validate every this many steps (and at the end).
    pub val_every: u64,
    /// Validation batches at most (0: the whole validation split).
    pub val_batches: usize,
    /// Write a checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// How the codebook starts: from random normal vectors, or from encoder outputs of the first
    /// batches (beyond the paper; see [`CodebookInit`]).
    pub codebook_init: CodebookInit,
    /// Re-initialise codes unused over the last `every` steps with random latents of the current
    /// batch (beyond the paper, off by default; reported in the log when on).
    pub dead_code_restart: Option<DeadCodeRestart>,
}

/// A run's length in epochs ([`VqTrainConfig::epochs`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Epochs {
    /// Epochs of training.
    pub total: u64,
    /// Epochs of linear learning-rate warm-up.
    pub warmup: u64,
}

/// How the codebook is initialised before the first step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CodebookInit {
    /// The model's own initialisation (random normal codes).
    Random,
    /// Each code is set to the encoder output of a different valid token of the first training
    /// batches (k-means++-free data initialisation, as vector-quantize-pytorch's `kmeans_init`
    /// starts): as many batches are encoded as it takes to find a distinct latent for every code
    /// (at most four times as many tokens as codes), and latents are drawn without replacement, so
    /// no two codes start equal (only if the data has fewer distinct latents than codes are the
    /// rest jittered copies). Without it, a randomly initialised encoder maps nearly every token to
    /// the same code and the codebook collapses before it can learn.
    Data,
}

/// Dead-code restart settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeadCodeRestart {
    /// Restart codes not used over this many steps.
    pub every: u64,
}

impl Default for VqTrainConfig {
    fn default() -> Self {
        Self::tiny()
    }
}

impl VqTrainConfig {
    /// The tiny model on HumanML3D-layout data, sized to train on a laptop CPU in minutes.
    pub fn tiny() -> Self {
        VqTrainConfig {
            model: VqVaeConfig::tiny(MotionLayout::HUMANML3D.dim()),
            dataset: DatasetKind::HumanMl3d,
            window: 64,
            batch_size: 32,
            steps: 2000,
            lr: 1e-3,
            warmup_steps: 100,
            epochs: None,
            weight_decay: 1e-4,
            seed: 0,
            log_every: 10,
            val_every: 500,
            val_batches: 8,
            checkpoint_every: 250,
            codebook_init: CodebookInit::Data,
            dead_code_restart: None,
        }
    }

    /// The paper's VQ-VAE training for a dataset (§4.1, "Implementation details"; train with the `wgpu`
    /// feature on a GPU). Each value, and where it comes from:
    ///
    /// - model: [`VqVaeConfig::for_layout`], the paper's 4 + 4 layers, 8 heads, width 512, rate 4, K = 8192
    ///   (see there for the values the paper leaves out: code width, η, δ, feed-forward width, dropout, and the
    ///   reconstruction loss, smooth L1 by default, `model.reconstruction_loss = "mse"` for the L2 the paper
    ///   names);
    /// - `window` 64: the paper's 64-frame crops;
    /// - `batch_size` 1024: the paper's batch (over 8 GPUs, so 128 per device once training is distributed);
    /// - Adam β = (0.9, 0.999), `lr` 1e-4, `weight_decay` 1e-4: the paper's;
    /// - `epochs` 100 with 5 of linear warm-up: the paper's (on HumanML3D's 23,384 training motions that is 22
    ///   whole batches per epoch, 2,200 steps);
    /// - not in the paper: the data initialisation of the codebook ([`CodebookInit::Data`]), no dead-code
    ///   restart, validation and checkpoints every 100 steps (a few epochs), the whole validation split.
    pub fn paper(kind: DatasetKind) -> Self {
        VqTrainConfig {
            model: VqVaeConfig::for_layout(&kind.layout()),
            dataset: kind,
            window: 64,
            batch_size: 1024,
            lr: 1e-4,
            weight_decay: 1e-4,
            epochs: Some(Epochs { total: 100, warmup: 5 }),
            log_every: 10,
            val_every: 100,
            val_batches: 0,
            checkpoint_every: 100,
            ..Self::tiny()
        }
    }

    /// Steps and warm-up steps of a run over data of `batches_per_epoch` whole batches: [`epochs`](Self::epochs)
    /// times the batches when given, else `steps` and `warmup_steps`.
    pub fn resolved_steps(&self, batches_per_epoch: usize) -> (u64, u64) {
        match self.epochs {
            Some(Epochs { total, warmup }) => (total * batches_per_epoch as u64, warmup * batches_per_epoch as u64),
            None => (self.steps, self.warmup_steps),
        }
    }

    /// Check the fields.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field: &'static str, value: String, reason: &'static str| {
            Err(Error::InvalidConfig { field, reason: format!("= {value} {reason}") })
        };
        self.model.validate()?;
        if self.model.feature_dim != self.dataset.layout().dim() {
            return bad("model.feature_dim", self.model.feature_dim.to_string(), "does not match the dataset's layout");
        }
        if self.window == 0 || !self.window.is_multiple_of(self.model.down_rate) {
            return bad("window", self.window.to_string(), "must be a positive multiple of the model's down_rate");
        }
        if self.batch_size == 0 {
            return bad("batch_size", "0".into(), "must be at least 1");
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("weight_decay", self.weight_decay.to_string(), "must be non-negative");
        }
        let every =
            [("log_every", self.log_every), ("val_every", self.val_every), ("checkpoint_every", self.checkpoint_every)];
        check_schedule(self.lr, &every)?;
        Ok(())
    }
}

/// Validation figures of a model on a dataset.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Validation {
    /// Mean reconstruction loss per batch (the configured loss, on normalised features).
    pub reconstruction: f64,
    /// Mean per-joint position error in millimetres, after `recover_from_ric` on de-normalised
    /// features, over valid frames.
    pub mpjpe_mm: f64,
    /// Codes used at least once.
    pub codes_used: usize,
    /// Perplexity of code usage, `exp(H)`.
    pub perplexity: f64,
    /// Items scored.
    pub items: usize,
}

/// Score `model` on `data`: whole items cut to a multiple of the rate (at most 196 frames), in
/// dataset order, `batch_size` at a time, at most `max_batches` batches (0: all).
pub fn validate<B: Backend>(
    model: &VqVae<B>,
    data: &MotionDataset,
    stats: &MeanStd,
    batch_size: usize,
    max_batches: usize,
    device: &B::Device,
) -> Result<Validation, Error> {
    let layout = *data.layout();
    let mut batcher = Batcher::new(data, batch_size, 0)?.shuffle(false);
    let mean = Tensor::<B, 1>::from_data(TensorData::new(stats.mean.clone(), [layout.dim()]), device);
    let std = Tensor::<B, 1>::from_data(TensorData::new(stats.std.clone(), [layout.dim()]), device);
    let (mut recon, mut err_sum, mut frames, mut batches, mut items) = (0.0, 0.0, 0usize, 0usize, 0usize);
    let mut ids = Vec::new();
    for mut batch in batcher.epoch() {
        if max_batches > 0 && batches >= max_batches {
            break;
        }
        let shape = batch.shape();
        let x = batch_tensor::<B>(&mut batch, device);
        let out = model.forward(x.clone(), &batch.lengths)?;
        recon += out.losses.values().reconstruction;
        ids.extend(out.ids()?.into_iter().flatten());
        // MPJPE on de-normalised features, valid frames only.
        let denorm = |t: Tensor<B, 3>| {
            t * std.clone().reshape([1, 1, layout.dim()]) + mean.clone().reshape([1, 1, layout.dim()])
        };
        let real = recover_from_ric(denorm(x), &layout);
        let fake = recover_from_ric(denorm(out.reconstruction), &layout);
        let dist = (real - fake).square().sum_dim(3).sqrt(); // [batch, frames, joints, 1]
        let mask: Vec<f32> = batch.mask().iter().map(|&m| if m { 1.0 } else { 0.0 }).collect();
        let mask = Tensor::<B, 1>::from_data(TensorData::new(mask, [shape[0] * shape[1]]), device)
            .reshape([shape[0], shape[1], 1, 1]);
        let total: f32 = (dist * mask).sum().into_scalar().elem();
        err_sum += f64::from(total);
        frames += batch.lengths.iter().sum::<usize>();
        batches += 1;
        items += batch.len();
    }
    if batches == 0 {
        return Err(Error::Empty("the validation split has no usable item"));
    }
    let usage = CodebookUsage::from_ids(ids, model.codebook_size())?;
    Ok(Validation {
        reconstruction: recon / batches as f64,
        mpjpe_mm: 1000.0 * err_sum / (frames * layout.joints) as f64,
        codes_used: usage.codes_used(),
        perplexity: usage.perplexity(),
        items,
    })
}

use burn::tensor::ElementConversion as _;

/// What [`train`] reached.
pub type TrainSummary = m2dm_core::run::TrainSummary<Validation>;

/// The figures of a logged training step.
#[derive(Serialize)]
struct StepFigures {
    #[serde(flatten)]
    losses: crate::VqLossValues,
    codes_used: usize,
    perplexity: f64,
}

/// The features of a batch as a `[batch, frames, dim]` tensor; they are moved out of the batch,
/// whose lengths, mask and captions stay usable.
fn batch_tensor<B: Backend>(batch: &mut m2dm_core::dataset::Batch, device: &B::Device) -> Tensor<B, 3> {
    let shape = batch.shape();
    Tensor::from_data(TensorData::new(std::mem::take(&mut batch.features), shape), device)
}

/// What a checkpoint keeps of the loop itself, so that a resumed run continues exactly.
#[derive(Serialize, Deserialize)]
struct TrainerState {
    /// Position of the trainer's ChaCha8 stream (codebook init, dead-code restarts), as text
    /// (a u128).
    rng_word_pos: String,
    /// Last step each code was used (dead-code restart).
    last_used: Vec<u64>,
}

/// The VQ-VAE's part of the training loop ([`m2dm_core::run::train_loop`]): its batches, its loss, the
/// codebook's data initialisation and dead-code restarts, and its validation.
struct VqTrainer<'a, B: AutodiffBackend> {
    config: &'a VqTrainConfig,
    batcher: Batcher<'a>,
    val_data: &'a MotionDataset,
    stats: &'a MeanStd,
    device: &'a B::Device,
    /// The trainer's ChaCha8 stream (codebook init, dead-code restarts).
    rng: rand_chacha::ChaCha8Rng,
    /// Last step each code was used (dead-code restart).
    last_used: Vec<u64>,
    /// Codes to restart after this step's optimiser step, with their new vectors.
    restart: Option<(Vec<usize>, Tensor<B, 2>)>,
    /// The workers this one trains with.
    collective: &'a dyn Collective<B>,
}

impl<B: AutodiffBackend> VqTrainer<'_, B> {
    /// The sum of `values` over the workers.
    fn sum(&self, values: &[f64]) -> Result<Vec<f64>, Error> {
        Ok(self.collective.sum_values(values, self.device)?)
    }

    /// The codebook usage of the whole batch from this worker's.
    fn whole_usage(&self, mine: CodebookUsage) -> Result<CodebookUsage, Error> {
        if self.collective.shard().workers() == 1 {
            return Ok(mine);
        }
        let summed = self.sum(&mine.counts().iter().map(|&c| c as f64).collect::<Vec<_>>())?;
        CodebookUsage::from_counts(summed.into_iter().map(|c| c.round() as u64).collect())
    }

    /// `n` distinct code vectors drawn from the valid-token latents of the whole batch ([`LatentPool::draw`]):
    /// each worker fills its `rows` of a zero tensor with its own latents, and the sum over the workers gathers
    /// them. `token_lengths` are the whole batch's.
    fn draw_latents(
        &mut self,
        out: &crate::VqOutput<B>,
        rows: std::ops::Range<usize>,
        token_lengths: &[usize],
        n: usize,
    ) -> Result<Tensor<B, 2>, Error> {
        let [_, tokens, d] = out.latents.dims();
        let mut values = vec![0f32; token_lengths.len() * tokens * d];
        let mine: Vec<f32> = out.latents.clone().into_data().iter::<f32>().collect();
        values[rows.start * tokens * d..][..mine.len()].copy_from_slice(&mine);
        let data = TensorData::new(values, [token_lengths.len() * tokens * d]);
        let gathered: Vec<f32> =
            self.collective.sum(Tensor::from_data(data, self.device))?.into_data().iter().collect();
        let mut pool = LatentPool::new(d);
        pool.add_values(&gathered, tokens, token_lengths);
        Ok(Tensor::from_data(TensorData::new(pool.draw(n, &mut self.rng)?, [n, d]), self.device))
    }
}

impl<B: AutodiffBackend> Trainer<B> for VqTrainer<'_, B> {
    type Model = VqVae<B>;
    type Figures = StepFigures;
    type Validation = Validation;
    type Error = Error;
    const LABEL: &'static str = "train vq";

    fn begin(&mut self, model: VqVae<B>, step: u64) -> Result<VqVae<B>, Error> {
        if step > 0 || self.config.codebook_init != CodebookInit::Data {
            return Ok(model);
        }
        // Latents of the first training batches (the batches of steps 0, 1, …, a pure function of the seed)
        // until the pool holds a distinct latent for every code, or enough batches were seen for four times
        // as many tokens as codes; the encoder runs without autodiff.
        let k = model.codebook_size();
        let encoder = model.valid();
        let mut pool = LatentPool::new(self.config.model.code_dim);
        let tokens_per_batch = (self.config.batch_size * (self.config.window / model.rate())).max(1);
        let max_batches = (4 * k).div_ceil(tokens_per_batch) as u64;
        for step in 0..max_batches.max(1) {
            if pool.len() >= k {
                break;
            }
            let mut batch = self.batcher.batch_at_step(step).ok_or(Error::Empty("no training batch"))?;
            let x = batch_tensor::<B::InnerBackend>(&mut batch, self.device);
            pool.add(&encoder.forward(x, &batch.lengths)?);
        }
        let rows = pool.draw(k, &mut self.rng)?;
        let vectors = Tensor::from_data(TensorData::new(rows, [k, self.config.model.code_dim]), self.device);
        let codes: Vec<usize> = (0..k).collect();
        model.restart_codes(&codes, vectors)
    }

    fn loss(&mut self, model: &VqVae<B>, step: u64, log: bool) -> Result<StepLoss<B, StepFigures>, Error> {
        // The whole batch of the step, as one worker draws it; this worker trains on its rows.
        let whole = self.batcher.batch_at_step(step).ok_or(Error::Empty("no training batch"))?;
        let shard = self.collective.shard();
        let all_frames: usize = whole.lengths.iter().sum();
        let whole_lengths = whole.lengths.clone();
        let rows = shard.rows(whole.len());
        let mut batch = whole.rows(rows.clone());
        // This worker's part of the whole batch's loss: every term is a mean over valid frames or tokens (or does
        // not depend on the batch), so the shares of the workers add up to it.
        let share = batch.lengths.iter().sum::<usize>() as f64 / all_frames.max(1) as f64;
        let x = batch_tensor::<B>(&mut batch, self.device);
        let out = model.forward(x, &batch.lengths)?;
        // The ids are read back once, for the usage figures and the dead-code ages alike.
        let restart = self.config.dead_code_restart;
        let usage = if log || restart.is_some() {
            let ids = out.ids()?.into_iter().flatten();
            Some(self.whole_usage(CodebookUsage::from_ids(ids, model.codebook_size())?)?)
        } else {
            None
        };
        let figures = match (&usage, log) {
            (Some(usage), true) => {
                let v = out.losses.values();
                let terms = [v.reconstruction, v.codebook, v.commitment, v.orthogonal, v.total].map(|t| t * share);
                let [reconstruction, codebook, commitment, orthogonal, total] = self.sum(&terms)?[..] else {
                    return Err(Error::Core(m2dm_core::Error::Collective("the loss terms came back cut".into())));
                };
                let losses = crate::VqLossValues { reconstruction, codebook, commitment, orthogonal, total };
                Some(StepFigures { losses, codes_used: usage.codes_used(), perplexity: usage.perplexity() })
            }
            _ => None,
        };
        if let (Some(DeadCodeRestart { every }), Some(usage)) = (restart, &usage) {
            for (id, _) in usage.counts().iter().enumerate().filter(|&(_, &c)| c > 0) {
                self.last_used[id] = step + 1;
            }
            let last_used = &self.last_used;
            let dead: Vec<usize> = (0..last_used.len()).filter(|&k| step + 1 - last_used[k] >= every).collect();
            if !dead.is_empty() {
                let token_lengths: Vec<usize> = whole_lengths.iter().map(|n| n.div_ceil(model.rate())).collect();
                let vectors = self.draw_latents(&out, rows, &token_lengths, dead.len())?;
                self.restart = Some((dead, vectors.detach()));
            }
        }
        let loss = if shard.workers() == 1 { out.losses.total } else { out.losses.total.mul_scalar(share) };
        Ok(StepLoss { loss, figures })
    }

    fn after_step(&mut self, model: VqVae<B>, done: u64, run: &RunDir) -> Result<VqVae<B>, Error> {
        let Some((dead, vectors)) = self.restart.take() else { return Ok(model) };
        for &k in &dead {
            self.last_used[k] = done;
        }
        if self.collective.shard().is_leader() {
            run.log(&serde_json::json!({"step": done, "kind": "dead_code_restart", "codes": dead.len()}))?;
        }
        model.restart_codes(&dead, vectors)
    }

    fn describe(&self, f: &StepFigures) -> String {
        format!(
            "loss {:.4} rec {:.4} codes {} ppl {:.1}",
            f.losses.total, f.losses.reconstruction, f.codes_used, f.perplexity
        )
    }

    fn validate(&mut self, model: &VqVae<B::InnerBackend>, _step: u64) -> Result<Validation, Error> {
        let c = self.config;
        validate(model, self.val_data, self.stats, c.batch_size, c.val_batches, self.device)
    }

    fn describe_validation(&self, step: u64, v: &Validation) -> String {
        format!(
            "step {step}: val reconstruction {:.4}, MPJPE {:.1} mm, codes used {}/{}, perplexity {:.1}",
            v.reconstruction, v.mpjpe_mm, v.codes_used, self.config.model.codebook_size, v.perplexity
        )
    }

    fn state(&self) -> Result<serde_json::Value, Error> {
        let state =
            TrainerState { rng_word_pos: self.rng.get_word_pos().to_string(), last_used: self.last_used.clone() };
        serde_json::to_value(state).map_err(|e| Error::Core(m2dm_core::Error::invalid("trainer state", e.to_string())))
    }

    fn collective(&self) -> &dyn Collective<B> {
        self.collective
    }

    fn restore(&mut self, state: &serde_json::Value, ckpt: &Checkpoint) -> Result<(), Error> {
        let bad = |problem: String| Error::Core(m2dm_core::Error::invalid(ckpt.dir.display().to_string(), problem));
        let state: TrainerState =
            serde_json::from_value(state.clone()).map_err(|e| bad(format!("bad trainer state: {e}")))?;
        self.rng.set_word_pos(state.rng_word_pos.parse().map_err(|_| bad("bad rng_word_pos".into()))?);
        if state.last_used.len() == self.last_used.len() {
            self.last_used = state.last_used;
        }
        Ok(())
    }
}

impl VqTrainConfig {
    /// The loop's schedule over data of `batches_per_epoch` whole batches: steps, warm-up
    /// ([`resolved_steps`](Self::resolved_steps)), logging, validation and checkpoints.
    pub fn loop_schedule(&self, batches_per_epoch: usize) -> Schedule {
        let (steps, warmup) = self.resolved_steps(batches_per_epoch);
        Schedule {
            steps,
            warmup: Warmup { lr: self.lr, steps: warmup },
            seed: self.seed,
            log_every: self.log_every,
            val_every: self.val_every,
            checkpoint_every: self.checkpoint_every,
        }
    }
}

/// Train (or resume) a VQ-VAE in `run`.
///
/// `run` must have been created with `config` (see [`RunDir::create`]); when it holds a checkpoint,
/// training resumes from it. `stop_after` ends the call early, after that many steps in total,
/// with a checkpoint (used to test resumption; `None` trains to `config.steps`). `stats` are the
/// normalisation statistics of `train_data` and are copied into the run.
#[allow(clippy::too_many_arguments)]
pub fn train<B: AutodiffBackend>(
    config: &VqTrainConfig,
    run: &RunDir,
    train_data: &MotionDataset,
    val_data: &MotionDataset,
    device: &B::Device,
    progress: &mut dyn Progress,
    stop_after: Option<u64>,
) -> Result<TrainSummary, Error> {
    train_parallel::<B>(config, run, train_data, val_data, std::slice::from_ref(device), progress, stop_after)
}

/// [`train`] data-parallel, one worker per device ([`m2dm_core::run::parallel`]): each trains on its equal share
/// of every batch (`batch_size` must split evenly), and the model is the one a single worker trains at the whole
/// batch, to float rounding. Code restarts draw from the whole batch's latents. Worker 0 writes the run.
///
/// # Errors
///
/// As [`train`], and a batch size that is not a multiple of the devices, or workers that cannot exchange their
/// gradients.
#[allow(clippy::too_many_arguments)]
pub fn train_parallel<B: AutodiffBackend>(
    config: &VqTrainConfig,
    run: &RunDir,
    train_data: &MotionDataset,
    val_data: &MotionDataset,
    devices: &[B::Device],
    progress: &mut dyn Progress,
    stop_after: Option<u64>,
) -> Result<TrainSummary, Error> {
    config.validate()?;
    let workers = devices.len().max(1);
    m2dm_core::run::Shard::new(0, workers)?
        .check_batch("batch_size", config.batch_size)
        .map_err(|bad| Error::InvalidConfig { field: bad.field, reason: bad.reason })?;
    let started = Instant::now();
    train_data.stats().save(run.path())?;
    let Some(first) = devices.first() else { return Err(m2dm_core::Error::Collective("no device".into()).into()) };
    B::seed(first, config.seed);
    // Materialised once (parameters are lazy) and then copied, so that every worker starts from the same weights
    // with the same parameter ids.
    let model: VqVae<B> = config.model.init(first)?.fork(first);
    let batcher = Batcher::new(train_data, config.batch_size, config.seed)?
        .crop(config.window)?
        .drop_last(train_data.len() >= config.batch_size);
    if batcher.batches_per_epoch() == 0 {
        return Err(Error::InvalidConfig {
            field: "window",
            reason: format!("= {}: no training item is that long", config.window),
        });
    }
    let schedule = config.loop_schedule(batcher.batches_per_epoch());
    run_workers::<B, _, Error, _>(devices, progress, |collective, device, progress| {
        let optim = FusedAdam::new(Some(config.weight_decay as f32)).init::<B, VqVae<B>>();
        let mut trainer = VqTrainer::<B> {
            config,
            batcher: batcher.clone(),
            val_data,
            stats: train_data.stats(),
            device,
            rng: rand::SeedableRng::seed_from_u64(config.seed),
            last_used: vec![0; config.model.codebook_size],
            restart: None,
            collective,
        };
        let at = LoopRun { run, stop_after, started };
        train_loop(&mut trainer, model.clone().fork(device), optim, &schedule, at, device, progress)
    })
}

/// A trained VQ-VAE loaded from a run directory: its config, model and normalisation statistics.
#[derive(Debug)]
pub struct TrainedVq<B: Backend> {
    /// The training configuration.
    pub config: VqTrainConfig,
    /// The model.
    pub model: VqVae<B>,
    /// Mean/Std of the data it was trained on.
    pub stats: MeanStd,
}

impl<B: Backend> TrainedVq<B> {
    /// Decodes token sequences (code ids, no `[PAD]`) into motions: one per sequence, `rate` frames per token,
    /// de-normalised with the statistics the model was trained on.
    ///
    /// # Errors
    ///
    /// An empty sequence, or an id outside the codebook.
    pub fn decode_motions(&self, ids: &[Vec<usize>], device: &B::Device) -> Result<Vec<Features>, Error> {
        let (features, frames) = self.model.decode_ids(ids, device)?;
        let [_, max_frames, _] = features.dims();
        self.cut(features, max_frames, &frames)
    }

    /// Encodes and decodes de-normalised motions as one batch (each padded to the longest); each comes back
    /// de-normalised, of its own length.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a motion of another width or whose length is not a positive multiple of the rate.
    pub fn reconstruct_motions(&self, motions: &[&Features], device: &B::Device) -> Result<Vec<Features>, Error> {
        let (x, lengths) = self.normalized_batch(motions, "motion to reconstruct", device)?;
        let frames = x.dims()[1];
        let out = self.model.forward(x, &lengths)?;
        self.cut(out.reconstruction, frames, &lengths)
    }

    /// The code ids of de-normalised motions, encoded as one batch (each padded to the longest): `frames / rate`
    /// ids per motion.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a motion of another width or whose length is not a positive multiple of the rate.
    pub fn encode_motions(&self, motions: &[&Features], device: &B::Device) -> Result<Vec<Vec<usize>>, Error> {
        let (x, lengths) = self.normalized_batch(motions, "motion to encode", device)?;
        self.model.encode_ids(x, &lengths)
    }

    /// Motions normalised and zero-padded into one `[batch, frames, dim]` tensor, with their lengths.
    fn normalized_batch(
        &self,
        motions: &[&Features],
        what: &'static str,
        device: &B::Device,
    ) -> Result<(Tensor<B, 3>, Vec<usize>), Error> {
        let (dim, rate) = (self.model.feature_dim(), self.model.rate());
        for m in motions {
            if m.dim != dim || m.frames() == 0 || !m.frames().is_multiple_of(rate) {
                return Err(Error::Shape {
                    what,
                    expected: format!("(T, {dim}) with T a positive multiple of {rate}"),
                    got: vec![m.frames(), m.dim],
                });
            }
        }
        let lengths: Vec<usize> = motions.iter().map(|m| m.frames()).collect();
        let frames = lengths.iter().copied().max().unwrap_or(0);
        let mut x = vec![0f32; motions.len() * frames * dim];
        for (b, m) in motions.iter().enumerate() {
            let out = &mut x[b * frames * dim..][..m.data.len()];
            out.copy_from_slice(&m.data);
            self.stats.normalize(out);
        }
        Ok((Tensor::<B, 3>::from_data(TensorData::new(x, [motions.len(), frames, dim]), device), lengths))
    }

    /// Items of a normalised `[batch, frames, dim]` output cut to `lengths` and de-normalised.
    fn cut(&self, values: Tensor<B, 3>, frames: usize, lengths: &[usize]) -> Result<Vec<Features>, Error> {
        let dim = self.model.feature_dim();
        let values: Vec<f32> = values.into_data().iter::<f32>().collect();
        lengths
            .iter()
            .enumerate()
            .map(|(b, &n)| {
                let mut x = values[b * frames * dim..][..n * dim].to_vec();
                self.stats.denormalize(&mut x);
                Ok(Features::new(dim, x)?)
            })
            .collect()
    }
}

/// Load the final model of a run (`RUN/model.mpk`), or its last checkpoint when the run is not
/// finished.
pub fn load_run<B: Backend>(path: &Path, device: &B::Device) -> Result<TrainedVq<B>, Error> {
    let run = RunDir::open(path)?;
    run.expect_kind("vq", "a VQ-VAE run (from `m2dm train vq`)")?;
    run.verify_files(MODEL_FILE)?;
    let config: VqTrainConfig = run.config()?;
    config.validate()?;
    let stats = MeanStd::load(path, &config.dataset.layout())?;
    let model = run.load_model(config.model.init::<B>(device)?, device)?;
    Ok(TrainedVq { config, model, stats })
}

/// Clips that [`tokenize`] encodes at a time unless told otherwise (`m2dm tokenize --batch`): the batch the
/// commands that tokenise a dataset on the way use.
pub const TOKENIZE_BATCH: usize = 64;

/// Token ids of every item of `data` (whole clips and sub-clips), cut to a multiple of the rate,
/// encoded `batch_size` at a time, as a token file for `split`.
///
/// `data` may have been normalised with other statistics than the run's; items are brought to the
/// run's normalisation first.
pub fn tokenize<B: Backend>(
    vq: &TrainedVq<B>,
    data: &MotionDataset,
    split: &str,
    vq_run: &str,
    batch_size: usize,
    device: &B::Device,
) -> Result<m2dm_core::tokens::TokenFile, Error> {
    use m2dm_core::tokens::{FORMAT, TokenFile, TokenHeader, TokenItem, VERSION};
    let rate = vq.model.rate();
    let dim = vq.model.feature_dim();
    let window = data.layout().window_frames;
    let same_stats = data.stats() == &vq.stats;
    let mut items = Vec::with_capacity(data.len());
    let all = data.items();
    for chunk in all.chunks(batch_size.max(1)) {
        let lengths: Vec<usize> = chunk.iter().map(|it| (it.len().min(window) / rate) * rate).collect();
        let frames = lengths.iter().copied().max().unwrap_or(0);
        if frames == 0 {
            continue;
        }
        let mut x = vec![0.0f32; chunk.len() * frames * dim];
        for (b, (item, &len)) in chunk.iter().zip(&lengths).enumerate() {
            let out = &mut x[b * frames * dim..(b * frames + len) * dim];
            out.copy_from_slice(&item.data()[..len * dim]);
            if !same_stats {
                data.stats().denormalize(out);
                vq.stats.normalize(out);
            }
        }
        if lengths.contains(&0) {
            return Err(Error::Empty("an item shorter than one token"));
        }
        let t = Tensor::<B, 3>::from_data(TensorData::new(x, [chunk.len(), frames, dim]), device);
        let ids = vq.model.encode_ids(t, &lengths)?;
        for (item, (len, tokens)) in chunk.iter().zip(lengths.iter().zip(ids)) {
            let start = item.frames.start;
            items.push(TokenItem {
                id: item.id.clone(),
                line: item.sub_clip_line,
                frames: [start, start + len],
                tokens: tokens.into_iter().map(|t| t as u32).collect(),
                captions: item.captions.iter().map(|c| c.to_line()).collect(),
            });
        }
    }
    Ok(TokenFile {
        header: TokenHeader {
            format: FORMAT.into(),
            version: VERSION,
            split: split.into(),
            codebook_size: vq.model.codebook_size(),
            rate,
            vq_run: vq_run.into(),
        },
        items,
    })
}

/// Encode and decode one motion with a trained VQ-VAE: features `(T, D)` in, their
/// reconstruction `(T', D)` out, both de-normalised, with `T' = T − T mod rate` (the last
/// `T mod rate` frames, which make no whole token, are dropped).
pub fn reconstruct<B: Backend>(vq: &TrainedVq<B>, features: &Features, device: &B::Device) -> Result<Features, Error> {
    let dim = vq.model.feature_dim();
    if features.dim != dim {
        return Err(Error::Shape {
            what: "features",
            expected: format!("(T, {dim})"),
            got: vec![features.frames(), features.dim],
        });
    }
    let rate = vq.model.rate();
    let frames = features.frames() - features.frames() % rate;
    if frames == 0 {
        return Err(Error::Empty("a motion shorter than one token"));
    }
    let whole = Features::new(dim, features.data[..frames * dim].to_vec())?;
    let mut out = vq.reconstruct_motions(&[&whole], device)?;
    Ok(out.remove(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_preset_counts_epochs_as_the_paper_does() {
        let c = VqTrainConfig::paper(DatasetKind::HumanMl3d);
        assert_eq!((c.window, c.batch_size), (64, 1024), "§4.1's crops and batch");
        assert!((c.lr - 1e-4).abs() < 1e-15 && (c.weight_decay - 1e-4).abs() < 1e-15);
        assert_eq!(c.epochs, Some(Epochs { total: 100, warmup: 5 }));
        assert_eq!(c.model.reconstruction_loss, crate::ReconstructionLoss::Mse);
        c.validate().unwrap();
        // 100 epochs of 22 batches (HumanML3D's 23,384 training motions at 1024), 5 of them warm-up.
        assert_eq!(c.resolved_steps(22), (2200, 110));
        let schedule = c.loop_schedule(22);
        assert_eq!((schedule.steps, schedule.warmup.steps), (2200, 110));
        // Without epochs the step counts are the config's.
        let tiny = VqTrainConfig::tiny();
        assert_eq!(tiny.resolved_steps(22), (tiny.steps, tiny.warmup_steps));
        // Serialised only when given, and read back.
        let json = serde_json::to_string(&c).unwrap();
        assert!(json.contains(r#""epochs":{"total":100,"warmup":5}"#), "{json}");
        assert_eq!(serde_json::from_str::<VqTrainConfig>(&json).unwrap(), c);
        assert!(!serde_json::to_string(&tiny).unwrap().contains("epochs"));
    }
}
