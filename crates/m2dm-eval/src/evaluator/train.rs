//! Contrastive training of the evaluator, as Guo et al.'s `TextMotionMatchTrainer`
//! (`networks/trainers.py`, `train_tex_mot_match.py`), on any dataset in the HumanML3D layout.
//!
//! - Batches as `Text2MotionDataset`: one random caption per item, the motion cut to a multiple of 4 frames at
//!   a random offset and zero-padded ([`Batcher`]); the dataset's Mean/Std normalise the motions and are saved
//!   with the evaluator.
//! - Loss: `ContrastiveLoss(margin)` on Euclidean distances: positives (text i, motion i) pull together,
//!   `d²`; negatives (text i, motion i + s mod B, one random shift `s` in `1..B` per step) push apart,
//!   `max(0, margin − d)²`. Guo et al. draw `s` in `0..B−1`, where `s = 0` makes the negatives positives;
//!   we leave 0 out. Adam, learning rate 1e-4 (Guo et al.) at the published sizes.
//! - Simplification: Guo et al. pretrain the movement encoder as an autoencoder (`train_decomp_v3.py`)
//!   and keep it fixed; here it trains jointly with the two BiGRUs from the contrastive loss alone.
//! - Word vectors: learned (a table over the training captions' words) or GloVe's (`our_vab_*` files), frozen.
//! - Validation: R-Precision and MM-Dist ([`matching_scores`]) on batches of 32 of the `val` split (one smaller
//!   batch for a split of fewer than 32 items).
//! - Run directory ([`m2dm_core::run`]): `config.json` first, `words.json`, `Mean.npy`/`Std.npy`, `log.jsonl`,
//!   atomic checkpoints (model, optimiser, step); `model.mpk` at the end. A resumed run gives the same model
//!   as an uninterrupted one: the batch, the shift and the dropout seed of step `s` depend on the seed and `s` only.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::{Module, Param};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Tensor, TensorData};
use m2dm_core::DatasetKind;
use m2dm_core::dataset::{Batch, Batcher, MotionDataset};
use m2dm_core::normalize::MeanStd;
use m2dm_core::optim::FusedAdam;
use m2dm_core::run::{
    LoopRun, Progress, RunDir, Schedule, StepLoss, Trainer, Warmup, check_schedule, step_seed, train_loop,
};

/// Mixed into the seed so that the evaluator's step seeds differ from the other trainers' for the same seed.
const STEP_SALT: u64 = 0xE7A1_0000_0000_0000;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::networks::{EvaluatorConfig, EvaluatorNets};
use super::words::{TextBatch, WordVocabulary};
use super::{Evaluator, EvaluatorError, EvaluatorSource};
use crate::{Embeddings, MatchingScores, R_PRECISION_BATCH, matching_scores};

pub use m2dm_core::run::MODEL_FILE;
/// The word list of a run.
pub const WORDS_FILE: &str = "words.json";

/// Where the word vectors come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WordVectors {
    /// A table learned with the encoders, over the words of the training captions seen `min_count` times.
    Learned {
        /// Words seen fewer times map to `unk`.
        min_count: usize,
    },
    /// GloVe vectors from `our_vab_data.npy` and `our_vab_idx.pkl` in `dir`, kept fixed.
    Glove {
        /// The directory of the files.
        dir: PathBuf,
    },
}

/// How to train an evaluator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluatorTrainConfig {
    /// Network sizes.
    pub model: EvaluatorConfig,
    /// The dataset convention.
    pub dataset: DatasetKind,
    /// Word vectors.
    pub word_vectors: WordVectors,
    /// Items per batch (Guo et al.: 32).
    pub batch_size: usize,
    /// Optimisation steps.
    pub steps: u64,
    /// Adam learning rate.
    pub lr: f64,
    /// Margin of the negative pairs' loss (Guo et al.'s `negative_margin`, 10).
    pub negative_margin: f64,
    /// Seed of the batches, shifts, initialisation and dropout.
    pub seed: u64,
    /// Log every this many steps.
    pub log_every: u64,
    /// Validate every this many steps (and at the end).
    pub val_every: u64,
    /// Validation batches of 32 (0: all).
    pub val_batches: usize,
    /// Checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
}

impl EvaluatorTrainConfig {
    /// Guo et al.'s evaluator at the published sizes (learned word vectors unless set to GloVe).
    pub fn paper(kind: DatasetKind) -> Self {
        let model = match kind {
            DatasetKind::Kit => EvaluatorConfig::kit(),
            _ => EvaluatorConfig::humanml3d(),
        };
        EvaluatorTrainConfig {
            model,
            dataset: kind,
            word_vectors: WordVectors::Learned { min_count: 1 },
            batch_size: 32,
            steps: 100_000,
            lr: 1e-4,
            negative_margin: 10.0,
            seed: 0,
            log_every: 10,
            val_every: 2_000,
            val_batches: 0,
            checkpoint_every: 2_000,
        }
    }

    /// The loop's schedule: a constant learning rate (no warm-up, as Guo et al.), logging, validation and
    /// checkpoints. Steps are seeded apart from the other trainers' (`seed ^ STEP_SALT`).
    pub fn loop_schedule(&self) -> Schedule {
        Schedule {
            steps: self.steps,
            warmup: Warmup { lr: self.lr, steps: 0 },
            seed: self.seed ^ STEP_SALT,
            log_every: self.log_every,
            val_every: self.val_every,
            checkpoint_every: self.checkpoint_every,
        }
    }

    /// A small evaluator that trains on a CPU in minutes ([`EvaluatorConfig::small`]).
    pub fn small(kind: DatasetKind) -> Self {
        EvaluatorTrainConfig {
            model: EvaluatorConfig::small(kind.layout().dim()),
            steps: 3_000,
            lr: 1e-3,
            val_every: 500,
            val_batches: 8,
            checkpoint_every: 500,
            ..Self::paper(kind)
        }
    }

    /// Checks the configuration.
    ///
    /// # Errors
    /// [`EvaluatorError::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<(), EvaluatorError> {
        self.model.validate()?;
        let bad = |field: &'static str, reason: String| Err(EvaluatorError::InvalidConfig { field, reason });
        if self.model.dim_pose != self.dataset.layout().dim() {
            return bad(
                "model.dim_pose",
                format!(
                    "= {}, but {} features have {}",
                    self.model.dim_pose,
                    self.dataset.name(),
                    self.dataset.layout().dim()
                ),
            );
        }
        if self.batch_size < 2 {
            return bad("batch_size", format!("= {}; negatives need at least 2 items", self.batch_size));
        }
        if !(self.negative_margin > 0.0 && self.negative_margin.is_finite()) {
            return bad("negative_margin", format!("= {} must be positive", self.negative_margin));
        }
        let every =
            [("log_every", self.log_every), ("val_every", self.val_every), ("checkpoint_every", self.checkpoint_every)];
        check_schedule(self.lr, &every)
            .map_err(|b| EvaluatorError::InvalidConfig { field: b.field, reason: b.reason })?;
        if let WordVectors::Learned { min_count: 0 } = self.word_vectors {
            return bad("word_vectors.min_count", "must be positive".into());
        }
        Ok(())
    }
}

/// Validation scores.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Validation {
    /// R-Precision top-1/2/3 in batches of 32.
    pub r_precision: [f64; 3],
    /// MM-Dist.
    pub mm_dist: f64,
    /// Pairs scored.
    pub pairs: usize,
}

/// The figures of a logged training step.
#[derive(Serialize)]
struct StepFigures {
    loss: f64,
    loss_pos: f64,
    loss_neg: f64,
}

/// What a training call did.
pub type TrainSummary = m2dm_core::run::TrainSummary<Validation>;

/// The motion of a batch as the movement encoder takes it: `[batch, frames, dim_pose − 4]`.
fn batch_motion<B: Backend>(batch: &mut Batch, config: &EvaluatorConfig, device: &B::Device) -> Tensor<B, 3> {
    let shape = batch.shape();
    let x = Tensor::<B, 3>::from_data(TensorData::new(std::mem::take(&mut batch.features), shape), device);
    // One unit of padding past the longest item gives the latents of the full padding (see
    // `EvaluatorConfig::max_motion_length`) at a fraction of the cost.
    let longest = batch.lengths.iter().copied().max().unwrap_or(0);
    let frames = (longest + config.unit_length).min(shape[1]);
    x.slice([0..shape[0], 0..frames, 0..config.movement_input()])
}

/// Text and motion embeddings of a batch.
fn embed_batch<B: Backend>(
    nets: &EvaluatorNets<B>,
    vocabulary: &WordVocabulary,
    config: &EvaluatorConfig,
    batch: &mut Batch,
    device: &B::Device,
) -> (Tensor<B, 2>, Tensor<B, 2>) {
    let captions: Vec<_> = batch.captions.iter().collect();
    let text = TextBatch::new(vocabulary, &captions, config.max_text_len);
    let t = nets.embed_text(&text, device);
    let lengths = batch.lengths.clone();
    let m = nets.embed_motion(batch_motion(batch, config, device), &lengths, config.unit_length);
    (t, m)
}

/// Row-wise Euclidean distance as PyTorch's `F.pairwise_distance` (eps 1e-6 added to the difference).
fn pairwise_distance<B: Backend>(a: Tensor<B, 2>, b: Tensor<B, 2>) -> Tensor<B, 1> {
    (a - b).add_scalar(1e-6).powi_scalar(2).sum_dim(1).sqrt().squeeze_dim(1)
}

/// R-Precision and MM-Dist of `nets` on `data` (batches of 32 in a fixed order; `max_batches` 0: all). A split
/// of fewer than 32 items is scored as one batch of all of them, which is not comparable with batches of 32.
///
/// # Errors
/// When `data` is empty.
pub fn validate<B: Backend>(
    nets: &EvaluatorNets<B>,
    vocabulary: &WordVocabulary,
    config: &EvaluatorConfig,
    data: &MotionDataset,
    max_batches: usize,
    seed: u64,
    device: &B::Device,
) -> Result<Validation, EvaluatorError> {
    // Batches of 32, or one batch of all items for a split smaller than that (tiny test sets only).
    let batch = R_PRECISION_BATCH.min(data.len()).max(1);
    let batcher = Batcher::new(data, batch, seed)?.drop_last(true);
    let total = batcher.batches_per_epoch();
    let n = if max_batches == 0 { total } else { max_batches.min(total) };
    let (mut texts, mut motions) = (Vec::new(), Vec::new());
    for i in 0..n {
        let Some(mut batch) = batcher.batch_at_step(i as u64) else { break };
        let (t, m) = embed_batch(nets, vocabulary, config, &mut batch, device);
        texts.extend(t.into_data().iter::<f32>());
        motions.extend(m.into_data().iter::<f32>());
    }
    let dim = config.dim_coemb_hidden;
    let scores: MatchingScores =
        matching_scores(&Embeddings::new(&texts, dim)?, &Embeddings::new(&motions, dim)?, batch)?;
    Ok(Validation { r_precision: scores.r_precision, mm_dist: scores.mm_dist, pairs: scores.batches * batch })
}

/// The word vocabulary and, for GloVe, the fixed vectors.
fn vocabulary_for(
    config: &EvaluatorTrainConfig,
    train_data: &MotionDataset,
) -> Result<(WordVocabulary, Option<Vec<f32>>), EvaluatorError> {
    match &config.word_vectors {
        WordVectors::Learned { min_count } => {
            let captions = train_data.items().iter().flat_map(|i| i.captions.iter());
            Ok((WordVocabulary::from_captions(captions, *min_count), None))
        }
        WordVectors::Glove { dir } => {
            let (vocabulary, vectors, width) =
                super::import::read_glove(&dir.join("our_vab_data.npy"), &dir.join("our_vab_idx.pkl"))?;
            if width != config.model.dim_word {
                return Err(EvaluatorError::InvalidConfig {
                    field: "model.dim_word",
                    reason: format!(
                        "= {}, but the GloVe vectors in {} have {width}",
                        config.model.dim_word,
                        dir.display()
                    ),
                });
            }
            Ok((vocabulary, Some(vectors)))
        }
    }
}

/// Train (or resume) an evaluator in `run`, created with `config` ([`RunDir::create`]). `stop_after` ends the
/// call after that many steps in total, with a checkpoint (to test resumption).
///
/// # Errors
/// Bad configuration, too little data (validation needs 32 items), file errors.
pub fn train<B: AutodiffBackend>(
    config: &EvaluatorTrainConfig,
    run: &RunDir,
    train_data: &MotionDataset,
    val_data: &MotionDataset,
    device: &B::Device,
    progress: &mut dyn Progress,
    stop_after: Option<u64>,
) -> Result<TrainSummary, EvaluatorError> {
    config.validate()?;
    let started = Instant::now();
    let words_path = run.path().join(WORDS_FILE);
    let (vocabulary, glove) = vocabulary_for(config, train_data)?;
    let vocabulary = if words_path.is_file() { WordVocabulary::load(&words_path)? } else { vocabulary };
    vocabulary.save(&words_path)?;
    train_data.stats().save(run.path())?;
    B::seed(device, config.seed);
    let mut nets: EvaluatorNets<B> = config.model.init(vocabulary.len(), device);
    if let Some(vectors) = glove {
        let table =
            Tensor::<B, 2>::from_data(TensorData::new(vectors, [vocabulary.len(), config.model.dim_word]), device);
        nets.word_vectors.weight = Param::from_tensor(table);
    }
    let optim = FusedAdam::new(None).init::<B, EvaluatorNets<B>>();
    let batcher = Batcher::new(train_data, config.batch_size, config.seed)?.drop_last(true);
    if batcher.batches_per_epoch() == 0 {
        return Err(EvaluatorError::InvalidConfig {
            field: "batch_size",
            reason: format!("= {}, but the training split has {} items", config.batch_size, train_data.len()),
        });
    }
    let mut trainer = EvaluatorTrainer { config, vocabulary: &vocabulary, batcher, val_data, device };
    let at = LoopRun { run, stop_after, started };
    train_loop(&mut trainer, nets, optim, &config.loop_schedule(), at, device, progress)
}

/// The evaluator's part of the training loop ([`m2dm_core::run::train_loop`]): its batches, the contrastive loss
/// with shifted negatives, and R-Precision and MM-Dist on the validation split.
struct EvaluatorTrainer<'a, B: AutodiffBackend> {
    config: &'a EvaluatorTrainConfig,
    vocabulary: &'a WordVocabulary,
    batcher: Batcher<'a>,
    val_data: &'a MotionDataset,
    device: &'a B::Device,
}

impl<B: AutodiffBackend> Trainer<B> for EvaluatorTrainer<'_, B> {
    type Model = EvaluatorNets<B>;
    type Figures = StepFigures;
    type Validation = Validation;
    type Error = EvaluatorError;
    const LABEL: &'static str = "train evaluator";

    fn begin(&mut self, mut nets: EvaluatorNets<B>, _step: u64) -> Result<EvaluatorNets<B>, EvaluatorError> {
        if matches!(self.config.word_vectors, WordVectors::Glove { .. }) {
            nets.word_vectors = nets.word_vectors.no_grad();
        }
        Ok(nets)
    }

    fn loss(
        &mut self,
        nets: &EvaluatorNets<B>,
        step: u64,
        log: bool,
    ) -> Result<StepLoss<B, StepFigures>, EvaluatorError> {
        let (config, device) = (self.config, self.device);
        let mut batch = self.batcher.batch_at_step(step).ok_or(EvaluatorError::InvalidConfig {
            field: "batch_size",
            reason: format!("= {}: no training batch", config.batch_size),
        })?;
        let b = batch.len();
        let shift =
            rand_chacha::ChaCha8Rng::seed_from_u64(step_seed(config.seed ^ 1 ^ STEP_SALT, step)).random_range(1..b);
        let (text, motion) = embed_batch(nets, self.vocabulary, &config.model, &mut batch, device);
        let order: Vec<i64> = (0..b).map(|i| ((i + shift) % b) as i64).collect();
        let order = Tensor::<B, 1, burn::tensor::Int>::from_data(TensorData::new(order, [b]), device);
        let negatives = motion.clone().select(0, order);
        let margin = config.negative_margin;
        let loss_pos = pairwise_distance(text.clone(), motion).powi_scalar(2).mean();
        let loss_neg = pairwise_distance(text, negatives).neg().add_scalar(margin).clamp_min(0.0).powi_scalar(2).mean();
        let loss = loss_pos.clone() + loss_neg.clone();
        let figures = log.then(|| {
            let v = |t: &Tensor<B, 1>| t.clone().into_data().iter::<f32>().next().map_or(f64::NAN, f64::from);
            StepFigures { loss: v(&loss), loss_pos: v(&loss_pos), loss_neg: v(&loss_neg) }
        });
        Ok(StepLoss { loss, figures })
    }

    fn describe(&self, f: &StepFigures) -> String {
        format!("loss {:.3} (pos {:.3}, neg {:.3})", f.loss, f.loss_pos, f.loss_neg)
    }

    fn validate(&mut self, nets: &EvaluatorNets<B::InnerBackend>, _step: u64) -> Result<Validation, EvaluatorError> {
        let c = self.config;
        validate(nets, self.vocabulary, &c.model, self.val_data, c.val_batches, c.seed, self.device)
    }

    fn describe_validation(&self, step: u64, v: &Validation) -> String {
        format!(
            "step {step}: val R-precision {:.3} {:.3} {:.3} (chance {:.3}), MM-Dist {:.3}",
            v.r_precision[0],
            v.r_precision[1],
            v.r_precision[2],
            1.0 / R_PRECISION_BATCH as f64,
            v.mm_dist
        )
    }
}

/// Load an evaluator trained by [`train`]: `RUN/model.mpk`, or its last checkpoint when unfinished.
///
/// # Errors
/// When the directory is not an evaluator run or a file is missing or corrupt.
pub fn load_trained<B: Backend>(dir: &Path, device: &B::Device) -> Result<Evaluator<B>, EvaluatorError> {
    let run = RunDir::open(dir)?;
    run.expect_kind("evaluator", "an evaluator run (from `m2dm train evaluator`)")?;
    run.verify_files(MODEL_FILE)?;
    let config: EvaluatorTrainConfig = run.config()?;
    config.validate()?;
    let stats = MeanStd::load(dir, &config.dataset.layout())?;
    let vocabulary = WordVocabulary::load(&dir.join(WORDS_FILE))?;
    let nets = run.load_model(config.model.init::<B>(vocabulary.len(), device), device)?;
    Ok(Evaluator { config: config.model, nets, vocabulary, stats, source: EvaluatorSource::Trained(dir.to_path_buf()) })
}
