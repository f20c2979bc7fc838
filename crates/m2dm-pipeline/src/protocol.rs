//! The evaluation protocol of M2DM §4.1 (Guo et al. 2022's `final_evaluations.py`) over trained runs.
//!
//! Each replication draws, for every test item, one of its captions and a crop to a multiple of 4 frames, one
//! 4-frame unit shorter with probability 1/3 as Guo et al.'s loader does ("random crop",
//! [`EvalOptions::random_crop`]; the loaders' `Batcher`, seeded by the replication), and scores these rows, as
//! the paper's Table 1:
//! - `real`: the test motions themselves;
//! - `reconstruction`: the same motions through the (first) diffusion run's VQ-VAE (encode, quantise, decode);
//! - one row per diffusion run: motions sampled from the captions, decoded by that run's VQ-VAE. Their length is
//!   the model's own choice by default ([`Lengths::Free`]: the motion ends at the first `[PAD]`, as M2DM is
//!   evaluated in the paper's Table 1), or the test motion's ([`Lengths::GroundTruth`], tokens = frames / rate,
//!   how MDM and MotionDiffuse are evaluated). A free-length sample with no token at all is sampled again at the
//!   test motion's length and counted in the report ([`Settings::empty_free_samples`]);
//! - with [`EvalOptions::random_tokens`], `random_tokens`: uniformly random code ids at the same lengths, decoded.
//!   It is the floor a model must clear: the decoder's idea of motion with no text and no model.
//!
//! FID compares each row with a second, independently drawn pass over the real test motions (Guo et al.'s
//! ground-truth loader), so the `real` row's FID is the protocol's floor, not 0. MModality (generated rows
//! only): `mm_texts` test captions drawn per replication, each generated `mm_repeats` times, `mm_times` pairs.
//! Each metric is reported as mean ± 1.96·std/√R over the replications. Pairs are also split by caption length
//! (Table 3: < 15, 15–30, > 30 words), each bucket's FID against the real motions of the second pass in the same
//! bucket.
//!
//! With [`EvalOptions::paraphrases`] (test captions to rewordings), the generated rows are sampled from the
//! rewording of each drawn caption and scored against the original: R-Precision then measures how well a model's
//! text encoder carries wording it never saw in training, while the evaluator reads the captions it knows.
//!
//! The metrics and one replication's scoring are `m2dm-eval`'s, which knows no model; this module supplies the
//! motions.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::backend::Backend;
use m2dm_core::Features;
use m2dm_core::dataset::{Batch, Batcher, Caption, MotionDataset, Split};
use m2dm_core::run::Progress;
use m2dm_diffusion::sample::{SampleConfig, SampleRequest};
use m2dm_eval::protocol::{
    Interval, LengthBucket, ReplicationScores, RowSummary, random_index, sample_indices, select_rows,
};
use m2dm_eval::{Embeddings, Evaluator, R_PRECISION_BATCH, metric_rng_stream, multimodality};
use m2dm_vq::train::TrainedVq;
use serde::Serialize;

use crate::data::{load_split, skipped_warning};
use crate::edit::Segment;
use crate::error::{Error, Result, loading};
use crate::generator::Generator;

/// What [`evaluate`] scores, besides the real and reconstruction rows.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Replications (the paper: 20).
    pub replications: usize,
    /// MModality texts per replication (0: none; the paper: 100).
    pub mm_texts: usize,
    /// Generations per MModality text (the paper: 30).
    pub mm_repeats: usize,
    /// MModality pairs per text (the paper: 10).
    pub mm_times: usize,
    /// Diversity pairs (the paper: 300).
    pub diversity_times: usize,
    /// At most this many test items per replication (whole batches of 32).
    pub max_items: Option<usize>,
    /// Reverse diffusion steps (`None`: all).
    pub steps: Option<usize>,
    /// Classifier-free guidance scale.
    pub guidance: f32,
    /// Top-r truncation of each prediction.
    pub truncation: f32,
    /// Sampling temperature.
    pub temperature: f32,
    /// Score the generated rows.
    pub generated: bool,
    /// Score the `random_tokens` row.
    pub random_tokens: bool,
    /// Also score each run's motions as segments of composed timelines: every [`COMPOSED_SEGMENTS`] consecutive
    /// test items of a batch become one timeline of their captions and lengths ([`Generator::compose`]), and each
    /// item is scored on its own segment (row `NAME composed`, no MModality).
    pub composed: bool,
    /// Test captions to the paraphrases the generated rows are sampled from (`None`: the captions themselves).
    pub paraphrases: Option<HashMap<String, String>>,
    /// How the generated rows (and MModality) choose their lengths; the composed rows always use the test
    /// motions' lengths, which are their timelines' segments.
    pub lengths: Lengths,
    /// Guo et al.'s random crop: each drawn test motion is one 4-frame unit shorter with probability 1/3.
    pub random_crop: bool,
    /// Seed of every draw.
    pub seed: u64,
}

/// How the generated rows of an evaluation choose their lengths.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Lengths {
    /// The model's own: the motion ends at the first `[PAD]` it samples (M2DM's setting in the paper).
    #[default]
    Free,
    /// The test motion's length, `frames / rate` tokens (for comparison with methods that need it, as MDM and
    /// MotionDiffuse are evaluated).
    GroundTruth,
}

impl Lengths {
    /// `free` or `ground-truth`, for reports.
    pub fn label(self) -> &'static str {
        match self {
            Lengths::Free => "free",
            Lengths::GroundTruth => "ground-truth",
        }
    }
}

impl Default for EvalOptions {
    /// The paper's protocol.
    fn default() -> Self {
        EvalOptions {
            replications: 20,
            mm_texts: 100,
            mm_repeats: 30,
            mm_times: 10,
            diversity_times: 300,
            max_items: None,
            steps: None,
            guidance: 1.0,
            truncation: 1.0,
            temperature: 1.0,
            generated: true,
            random_tokens: false,
            composed: false,
            paraphrases: None,
            lengths: Lengths::Free,
            random_crop: true,
            seed: 0,
        }
    }
}

impl EvalOptions {
    /// What the generated rows are sampled from for the drawn captions `texts`.
    fn prompts<'a>(&'a self, texts: &[&'a str]) -> Result<Vec<&'a str>> {
        let Some(map) = &self.paraphrases else { return Ok(texts.to_vec()) };
        texts
            .iter()
            .map(|t| {
                map.get(*t)
                    .map(String::as_str)
                    .ok_or_else(|| Error::Protocol(format!("--paraphrases has no paraphrase of {t:?}")))
            })
            .collect()
    }
}

/// Reads a paraphrase file: a JSON object from captions to non-empty paraphrases.
///
/// # Errors
/// [`Error::Paraphrases`] for a file that cannot be read, is not such an object, is empty or holds an empty
/// paraphrase.
pub fn read_paraphrases(path: &Path) -> Result<HashMap<String, String>> {
    let bad = |problem: String| Error::Paraphrases { path: path.to_path_buf(), problem };
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read it: {e}")))?;
    let map: HashMap<String, String> = serde_json::from_str(&text)
        .map_err(|e| bad(format!("not a JSON object from captions to paraphrases (strings): {e}")))?;
    if map.is_empty() {
        return Err(bad("holds no paraphrase".to_owned()));
    }
    if let Some((caption, _)) = map.iter().find(|(_, p)| p.trim().is_empty()) {
        return Err(bad(format!("the paraphrase of {caption:?} is empty")));
    }
    Ok(map)
}

/// Which motions a row scores.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    Real,
    Reconstruction,
    Generated(usize),
    Composed(usize),
    RandomTokens,
}

/// Test items per composed timeline of the `composed` rows.
pub const COMPOSED_SEGMENTS: usize = 3;

/// The report of an evaluation (`m2dm eval`'s JSON).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// What was scored and how.
    pub settings: Settings,
    /// One summary per row.
    pub rows: Vec<Row>,
    /// The rows again, per caption-length bucket.
    pub buckets: Vec<Bucket>,
    /// Wall time of the evaluation.
    pub seconds: f64,
}

/// The settings of a report.
#[derive(Clone, Debug, Serialize)]
pub struct Settings {
    /// The first diffusion run (its VQ-VAE scores the reconstruction row).
    pub model: String,
    /// Every scored diffusion run: row name and path.
    pub models: Vec<(String, String)>,
    /// The evaluator's path.
    pub evaluator: String,
    /// Where its weights came from.
    pub evaluator_kind: &'static str,
    /// The dataset directory.
    pub data: String,
    /// The scored split.
    pub split: &'static str,
    /// Items in the split.
    pub test_items: usize,
    /// Items scored per replication.
    pub items_per_replication: usize,
    /// Replications.
    pub replications: usize,
    /// MModality texts per replication.
    pub mm_texts: usize,
    /// Generations per MModality text.
    pub mm_repeats: usize,
    /// MModality pairs per text.
    pub mm_times: usize,
    /// Diversity pairs.
    pub diversity_times: usize,
    /// Reverse steps used in sampling.
    pub sampling_steps: usize,
    /// The diffusion models' T.
    pub diffusion_steps: usize,
    /// Classifier-free guidance scale.
    pub guidance: f32,
    /// Top-r truncation.
    pub truncation: f32,
    /// Sampling temperature.
    pub temperature: f32,
    /// How generated lengths were chosen.
    pub lengths: Lengths,
    /// Free-length samples that held no token and were sampled again at the test motion's length.
    pub empty_free_samples: usize,
    /// Whether Guo et al.'s random crop was on.
    pub random_crop: bool,
    /// Seed.
    pub seed: u64,
    /// Whether the generated rows were sampled from paraphrases of the captions.
    pub paraphrased: bool,
    /// Backend.
    pub backend: String,
}

/// One row's summary over the replications.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// `real`, `reconstruction`, a model's name or `random_tokens`.
    pub name: String,
    /// Metrics as mean ± 95% interval.
    #[serde(flatten)]
    pub summary: RowSummary,
}

/// The rows of one caption-length bucket.
#[derive(Clone, Debug, Serialize)]
pub struct Bucket {
    /// The bucket.
    pub bucket: LengthBucket,
    /// Its label.
    pub label: &'static str,
    /// Its rows.
    pub rows: Vec<Row>,
}

/// Embeddings of one pass over the test items: one list per row.
struct Pass {
    text: Vec<f32>,
    rows: Vec<Vec<f32>>,
    words: Vec<usize>,
    /// Free-length samples that came back empty and were sampled again at the ground-truth length.
    empty_free_samples: usize,
}

/// The models of an evaluation and the device they are on.
struct Models<'a, B: Backend> {
    evaluator: Evaluator<B>,
    generators: Vec<Generator<B>>,
    device: &'a B::Device,
}

impl<B: Backend> Models<'_, B> {
    /// The VQ-VAE of the reconstruction and random-token rows: the first run's.
    fn vq(&self) -> &TrainedVq<B> {
        self.generators[0].vq()
    }

    /// The VQ-VAE reconstruction of raw motions (lengths multiples of the rate).
    fn reconstruct(&self, motions: &[Vec<f32>]) -> Result<Vec<Vec<f32>>> {
        let vq = self.vq();
        let dim = vq.model.feature_dim();
        let motions: Vec<Features> = motions.iter().map(|m| Features::new(dim, m.clone())).collect::<Result<_, _>>()?;
        let motions: Vec<&Features> = motions.iter().collect();
        Ok(vq.reconstruct_motions(&motions, self.device)?.into_iter().map(|f| f.data).collect())
    }

    /// Motions of `lengths` frames decoded from uniformly random code ids drawn with `seed`.
    fn random_tokens(&self, lengths: &[usize], seed: u64) -> Result<Vec<Vec<f32>>> {
        let mut rng = metric_rng_stream(seed, 30);
        let first = &self.generators[0];
        let (rate, codes) = (first.rate(), first.codebook_size());
        let ids: Vec<Vec<usize>> =
            lengths.iter().map(|&n| (0..(n / rate).max(1)).map(|_| random_index(&mut rng, codes)).collect()).collect();
        Ok(first.decode_batch(&ids)?.into_iter().map(|f| f.data).collect())
    }
}

/// The tokens a generated row makes for a test item of `frames` frames: whole tokens, at least one, at most the
/// model's.
fn fitted_tokens<B: Backend>(generator: &Generator<B>, frames: usize) -> usize {
    (frames / generator.rate()).clamp(1, generator.max_tokens())
}

/// Motions generated by `generator` for `texts`, in one batch: of free length, or at `lengths` frames (fitted to
/// whole tokens the model can make). Free-length samples with no token are sampled again at their `lengths`
/// (one more batch, of those only, seeded apart); the second value counts them.
fn generate<B: Backend>(
    generator: &Generator<B>,
    texts: &[&str],
    lengths: &[usize],
    choice: Lengths,
    config: &SampleConfig,
) -> Result<(Vec<Vec<f32>>, usize)> {
    let request = |t: &str, n: usize, free: bool| SampleRequest {
        text: t.to_owned(),
        length: if free { None } else { Some(fitted_tokens(generator, n)) },
        known: vec![],
    };
    let free = choice == Lengths::Free;
    let requests: Vec<SampleRequest> = texts.iter().zip(lengths).map(|(t, &n)| request(t, n, free)).collect();
    let sampled = generator.sample_batch(&requests, config)?;
    let mut ids: Vec<Vec<usize>> = sampled.iter().map(|s| s.tokens.iter().map(|&t| t as usize).collect()).collect();
    let empty: Vec<usize> = (0..ids.len()).filter(|&i| ids[i].is_empty()).collect();
    if free && !empty.is_empty() {
        let again: Vec<SampleRequest> = empty.iter().map(|&i| request(texts[i], lengths[i], false)).collect();
        let config = SampleConfig { seed: config.seed ^ 0x00e4_f7a1, ..config.clone() };
        for (&i, s) in empty.iter().zip(generator.sample_batch(&again, &config)?) {
            ids[i] = s.tokens.iter().map(|&t| t as usize).collect();
        }
    }
    if let Some(i) = ids.iter().position(Vec::is_empty) {
        return Err(Error::NoTokens { text: texts[i].to_owned() });
    }
    let refilled = if free { empty.len() } else { 0 };
    Ok((generator.decode_batch(&ids)?.into_iter().map(|f| f.data).collect(), refilled))
}

/// Motions for `texts` at `lengths` frames as the segments of composed timelines, [`COMPOSED_SEGMENTS`] items to a
/// timeline (each timeline seeded apart), each item's motion cut from its timeline.
fn composed<B: Backend>(
    generator: &Generator<B>,
    texts: &[&str],
    lengths: &[usize],
    config: &SampleConfig,
) -> Result<Vec<Vec<f32>>> {
    let rate = generator.rate();
    let mut out = Vec::with_capacity(texts.len());
    for (k, (texts, lengths)) in texts.chunks(COMPOSED_SEGMENTS).zip(lengths.chunks(COMPOSED_SEGMENTS)).enumerate() {
        let segments: Vec<Segment> = texts
            .iter()
            .zip(lengths)
            .map(|(t, &n)| Segment { text: (*t).to_owned(), frames: fitted_tokens(generator, n) * rate })
            .collect();
        let config = SampleConfig { seed: config.seed.wrapping_add(1_000 * k as u64), ..config.clone() };
        let c = generator.compose(&segments, &config)?;
        let f = &c.motion.features;
        out.extend(c.segments.iter().map(|s| f.data[s.start * f.dim..s.end * f.dim].to_vec()));
    }
    Ok(out)
}

/// Raw (de-normalised) features of item `b` of a batch, cut to its length.
fn raw_item(batch: &Batch, b: usize, data: &MotionDataset) -> Vec<f32> {
    let mut x = batch.item(b)[..batch.lengths[b] * batch.dim].to_vec();
    data.stats().denormalize(&mut x);
    x
}

/// One pass over `batches` test batches, embedding the motions of every row in `sources`.
#[allow(clippy::too_many_arguments)]
fn pass<B: Backend>(
    models: &Models<'_, B>,
    data: &MotionDataset,
    seed: u64,
    batches: usize,
    sources: &[Source],
    sample_config: &SampleConfig,
    options: &EvalOptions,
    progress: &mut dyn Progress,
    done: &mut u64,
) -> Result<Pass> {
    let device = models.device;
    let batcher = Batcher::new(data, R_PRECISION_BATCH, seed)?.drop_last(true).length_jitter(options.random_crop);
    let ev = &models.evaluator;
    let mut out =
        Pass { text: Vec::new(), rows: vec![Vec::new(); sources.len()], words: Vec::new(), empty_free_samples: 0 };
    for i in 0..batches {
        let Some(batch) = batcher.batch_at_step(i as u64) else { break };
        let captions: Vec<&Caption> = batch.captions.iter().collect();
        out.text.extend(ev.embed_captions(&captions, R_PRECISION_BATCH, device)?);
        out.words.extend(captions.iter().map(|c| LengthBucket::words(&c.text)));
        let real: Vec<Vec<f32>> = (0..batch.len()).map(|b| raw_item(&batch, b, data)).collect();
        let texts: Vec<&str> = captions.iter().map(|c| c.text.as_str()).collect();
        let batch_seed = sample_config.seed.wrapping_add(i as u64);
        for (row, source) in out.rows.iter_mut().zip(sources) {
            let motions = match *source {
                Source::Real => real.clone(),
                Source::Reconstruction => models.reconstruct(&real)?,
                Source::Generated(g) => {
                    let config = SampleConfig { seed: batch_seed, ..sample_config.clone() };
                    let prompts = options.prompts(&texts)?;
                    let (motions, empty) =
                        generate(&models.generators[g], &prompts, &batch.lengths, options.lengths, &config)?;
                    out.empty_free_samples += empty;
                    motions
                }
                Source::Composed(g) => {
                    let config = SampleConfig { seed: batch_seed, ..sample_config.clone() };
                    composed(&models.generators[g], &options.prompts(&texts)?, &batch.lengths, &config)?
                }
                Source::RandomTokens => models.random_tokens(&batch.lengths, batch_seed ^ 0x7a9d_0c3e)?,
            };
            let slices: Vec<&[f32]> = motions.iter().map(Vec::as_slice).collect();
            row.extend(ev.embed_motions(&slices, R_PRECISION_BATCH, device)?);
        }
        *done += 1;
        progress.step(*done, "");
    }
    Ok(out)
}

/// The protocol over `runs` (row name, diffusion run; at least one: the first one's VQ-VAE also scores the
/// reconstruction and random-token rows), with the evaluator at `evaluator_path` (a directory from `m2dm train
/// evaluator`, or Guo et al.'s published files), on the test split of `data_dir`, computing on `device`. What the
/// loader skipped and the plan go to `progress` as notes before it starts.
///
/// # Errors
/// A run, the evaluator or the data that cannot be loaded or do not fit together, invalid options, or a split
/// with fewer than 32 items.
pub fn evaluate<B: Backend>(
    runs: &[(String, PathBuf)],
    evaluator_path: &Path,
    data_dir: &Path,
    options: &EvalOptions,
    device: &B::Device,
    progress: &mut dyn Progress,
) -> Result<Report> {
    let started = Instant::now();
    let Some((_, first)) = runs.first() else {
        return Err(Error::Protocol("evaluation needs at least one diffusion run".to_owned()));
    };
    let generators: Vec<Generator<B>> = runs.iter().map(|(_, p)| Generator::load(p, device)).collect::<Result<_>>()?;
    let kind = generators[0].vq().config.dataset;
    let data = load_split(data_dir, kind, Split::Test)?;
    if let Some(warning) = skipped_warning(&data, Split::Test) {
        progress.note(&warning);
    }
    let evaluator = Evaluator::<B>::load(evaluator_path, Some(data.stats()), device)
        .map_err(loading("the evaluator", evaluator_path))?;
    if evaluator.config.dim_pose != kind.layout().dim() {
        return Err(Error::Protocol(format!(
            "the evaluator {} takes {}-d features, but the model and data are {} ({}-d)",
            evaluator_path.display(),
            evaluator.config.dim_pose,
            kind.name(),
            kind.layout().dim()
        )));
    }
    let diffusion_steps = generators[0].diffusion().config.schedule.steps;
    let sample_config = SampleConfig {
        steps: options.steps,
        guidance: options.guidance,
        truncation: options.truncation,
        temperature: options.temperature,
        seed: options.seed,
    };
    for ((_, path), g) in runs.iter().zip(&generators) {
        sample_config
            .validate(g.diffusion().config.schedule.steps)
            .map_err(|source| Error::Sampling { path: path.clone(), source })?;
    }
    let models = Models { evaluator, generators, device };

    let full = Batcher::new(&data, R_PRECISION_BATCH, options.seed)?.drop_last(true).batches_per_epoch();
    let batches = options.max_items.map_or(full, |n| (n / R_PRECISION_BATCH).min(full));
    if batches == 0 {
        return Err(Error::Protocol(format!(
            "the test split of {} has {} items; R-Precision needs batches of {R_PRECISION_BATCH} (--max-items {:?})",
            data_dir.display(),
            data.len(),
            options.max_items
        )));
    }
    let mut sources = vec![Source::Real, Source::Reconstruction];
    let mut names = vec!["real".to_owned(), "reconstruction".to_owned()];
    if options.generated {
        for (g, (name, _)) in runs.iter().enumerate() {
            sources.push(Source::Generated(g));
            names.push(name.clone());
        }
    }
    if options.generated && options.composed {
        for (g, (name, _)) in runs.iter().enumerate() {
            sources.push(Source::Composed(g));
            names.push(format!("{name} composed"));
        }
    }
    if options.random_tokens {
        sources.push(Source::RandomTokens);
        names.push("random_tokens".to_owned());
    }
    let generated_rows: Vec<(usize, usize)> = sources
        .iter()
        .enumerate()
        .filter_map(|(k, s)| if let Source::Generated(g) = s { Some((k, *g)) } else { None })
        .collect();
    let mm_texts = if generated_rows.is_empty() { 0 } else { options.mm_texts.min(data.len()) };
    let total = options.replications as u64 * (2 * batches as u64 + (mm_texts * generated_rows.len()) as u64);
    let backend = B::name(device);
    progress.note(&format!(
        "evaluating on {} test items x {} replications ({backend} backend): rows {}; MModality {} texts x {}",
        batches * R_PRECISION_BATCH,
        options.replications,
        names.join(", "),
        mm_texts,
        options.mm_repeats
    ));
    progress.start("eval", 0, total);
    let mut done = 0u64;
    let mut empty_free_samples = 0usize;
    let rows = sources.len();
    let mut scores: Vec<Vec<ReplicationScores>> = Vec::new();
    let mut bucket_scores: Vec<Vec<Vec<ReplicationScores>>> = vec![Vec::new(); LengthBucket::ALL.len()];
    let dim = models.evaluator.dim();
    for r in 0..options.replications {
        let rep_seed = options.seed.wrapping_add(r as u64 * 1_000_003);
        let sample_cfg = SampleConfig { seed: rep_seed.wrapping_mul(31).wrapping_add(7), ..sample_config.clone() };
        let p = pass(&models, &data, rep_seed, batches, &sources, &sample_cfg, options, progress, &mut done)?;
        empty_free_samples += p.empty_free_samples;
        // The ground-truth pass FID compares with: other crops and captions of the same test motions.
        let gt = pass(
            &models,
            &data,
            rep_seed ^ 0x5eed_0f67,
            batches,
            &[Source::Real],
            &sample_cfg,
            options,
            progress,
            &mut done,
        )?;
        let gt_emb = Embeddings::new(&gt.rows[0], dim)?;
        let text = Embeddings::new(&p.text, dim)?;
        let mut row_scores = vec![ReplicationScores::default(); rows];
        for (k, name) in names.iter().enumerate() {
            let m = Embeddings::new(&p.rows[k], dim)?;
            let mut rng = metric_rng_stream(rep_seed, k as u64);
            row_scores[k] = ReplicationScores::score(&text, &m, &gt_emb, options.diversity_times, &mut rng)
                .map_err(|source| Error::Scoring { what: format!("the {name} row"), source })?;
        }
        if mm_texts > 0 {
            for &(k, g) in &generated_rows {
                // The same texts and seeds for every model (stream 10), so their MModality compares like with like.
                let mut rng = metric_rng_stream(rep_seed, 10);
                let picks = sample_indices(&mut rng, data.len(), mm_texts);
                let generator = &models.generators[g];
                let rate = generator.rate();
                let max_frames = generator.max_frames();
                let mut mm = Vec::with_capacity(mm_texts * options.mm_repeats * dim);
                for (j, &item) in picks.iter().enumerate() {
                    let it = &data.items()[item];
                    let caption = &it.captions[random_index(&mut rng, it.captions.len())];
                    let frames = (it.len() / rate * rate).clamp(rate, max_frames);
                    let texts = vec![options.prompts(&[caption.text.as_str()])?[0]; options.mm_repeats];
                    let lengths = vec![frames; options.mm_repeats];
                    let cfg =
                        SampleConfig { seed: sample_cfg.seed.wrapping_add(1_000_000 + j as u64), ..sample_cfg.clone() };
                    let (motions, empty) = generate(generator, &texts, &lengths, options.lengths, &cfg)?;
                    empty_free_samples += empty;
                    let slices: Vec<&[f32]> = motions.iter().map(Vec::as_slice).collect();
                    mm.extend(models.evaluator.embed_motions(&slices, R_PRECISION_BATCH, device)?);
                    done += 1;
                    progress.step(done, "MModality");
                }
                let e = Embeddings::new(&mm, dim)?;
                row_scores[k].mmodality =
                    Some(multimodality(&e, options.mm_repeats, options.mm_times, &mut rng).map_err(|source| {
                        Error::Scoring {
                            what: format!(
                                "the MModality of the {} row (--mm-repeats {} --mm-times {})",
                                names[k], options.mm_repeats, options.mm_times
                            ),
                            source,
                        }
                    })?);
            }
        }
        for (b, bucket) in LengthBucket::ALL.iter().enumerate() {
            let idx: Vec<usize> = (0..p.words.len()).filter(|&i| LengthBucket::of(p.words[i]) == *bucket).collect();
            let t = select_rows(&p.text, dim, &idx);
            // FID within the bucket: against the real motions whose drawn caption falls in it too.
            let gt_idx: Vec<usize> =
                (0..gt.words.len()).filter(|&i| LengthBucket::of(gt.words[i]) == *bucket).collect();
            let gt_bucket = select_rows(&gt.rows[0], dim, &gt_idx);
            let gt_bucket = Embeddings::new(&gt_bucket, dim)?;
            let mut s = vec![ReplicationScores::default(); rows];
            for (k, (slot, row)) in s.iter_mut().zip(&p.rows).enumerate() {
                let m = select_rows(row, dim, &idx);
                let mut rng = metric_rng_stream(rep_seed, 20 + (b * rows + k) as u64);
                *slot = ReplicationScores::score(
                    &Embeddings::new(&t, dim)?,
                    &Embeddings::new(&m, dim)?,
                    &gt_bucket,
                    options.diversity_times,
                    &mut rng,
                )?;
            }
            bucket_scores[b].push(s);
        }
        let r1: Vec<String> = names
            .iter()
            .zip(&row_scores)
            .map(|(n, s)| format!("{n} {}", fmt_opt(s.r_precision.map(|x| x[0]))))
            .collect();
        progress.note(&format!("replication {}/{}: R@1 {}", r + 1, options.replications, r1.join(" / ")));
        scores.push(row_scores);
    }
    progress.finish();
    let rows_of = |s: &[Vec<ReplicationScores>]| -> Vec<Row> {
        names
            .iter()
            .enumerate()
            .map(|(k, name)| Row {
                name: name.clone(),
                summary: RowSummary::of(&s.iter().map(|x| x[k]).collect::<Vec<_>>()),
            })
            .collect()
    };
    Ok(Report {
        settings: Settings {
            model: first.display().to_string(),
            models: runs.iter().map(|(n, p)| (n.clone(), p.display().to_string())).collect(),
            evaluator: evaluator_path.display().to_string(),
            evaluator_kind: match models.evaluator.source {
                m2dm_eval::evaluator::EvaluatorSource::Published(_) => "published (Guo et al.)",
                m2dm_eval::evaluator::EvaluatorSource::Trained(_) => "trained by m2dm",
            },
            data: data_dir.display().to_string(),
            split: "test",
            test_items: data.len(),
            items_per_replication: batches * R_PRECISION_BATCH,
            replications: options.replications,
            mm_texts,
            mm_repeats: options.mm_repeats,
            mm_times: options.mm_times,
            diversity_times: options.diversity_times.min(batches * R_PRECISION_BATCH),
            sampling_steps: options.steps.unwrap_or(diffusion_steps),
            diffusion_steps,
            guidance: options.guidance,
            truncation: options.truncation,
            temperature: options.temperature,
            lengths: options.lengths,
            empty_free_samples,
            random_crop: options.random_crop,
            seed: options.seed,
            paraphrased: options.paraphrases.is_some(),
            backend,
        },
        rows: rows_of(&scores),
        buckets: LengthBucket::ALL
            .iter()
            .zip(&bucket_scores)
            .map(|(b, s)| Bucket { bucket: *b, label: b.label(), rows: rows_of(s) })
            .collect(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
}

fn cell(i: Option<Interval>) -> String {
    i.map_or_else(|| "–".to_owned(), |i| format!("{:.3} ± {:.3}", i.mean, i.conf))
}

/// The rows as a markdown table: R-Precision, FID, MM-Dist, Diversity, MModality with their 95% intervals.
pub fn table(rows: &[Row]) -> String {
    let mut s = String::from(
        "| row | pairs | R@1 | R@2 | R@3 | FID | MM-Dist | Diversity | MModality |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let rp = r.summary.r_precision;
        s.push_str(&format!(
            "| {} | {:.0} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.name,
            r.summary.pairs,
            cell(rp.map(|x| x[0])),
            cell(rp.map(|x| x[1])),
            cell(rp.map(|x| x[2])),
            cell(r.summary.fid),
            cell(r.summary.mm_dist),
            cell(r.summary.diversity),
            cell(r.summary.mmodality),
        ));
    }
    s
}

impl Report {
    /// The report as markdown: the settings in a heading, the rows, and the rows by caption length (Table 3).
    pub fn markdown(&self) -> String {
        let st = &self.settings;
        let mut s = format!(
            "\n## Evaluation ({} replications, mean ± 95% interval; evaluator: {}; {} items per replication, sampling {} \
             of {} steps, {} lengths{}, random crop {})\n\n",
            st.replications,
            st.evaluator_kind,
            st.items_per_replication,
            st.sampling_steps,
            st.diffusion_steps,
            st.lengths.label(),
            if st.empty_free_samples > 0 {
                format!(" ({} empty samples drawn again at the ground-truth length)", st.empty_free_samples)
            } else {
                String::new()
            },
            if st.random_crop { "on" } else { "off" }
        );
        s.push_str(&table(&self.rows));
        s.push_str("\n### By caption length (Table 3)\n");
        for b in &self.buckets {
            s.push_str(&format!("\n{}\n\n", b.label));
            s.push_str(&table(&b.rows));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) -> PathBuf {
        let path = dir.join("paraphrases.json");
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_paraphrase_file_must_map_captions_to_non_empty_paraphrases() {
        let dir = tempfile::tempdir().unwrap();
        let map = read_paraphrases(&write(dir.path(), r#"{"a person walks": "someone strolls"}"#)).unwrap();
        assert_eq!(map["a person walks"], "someone strolls");
        for (text, problem) in [
            ("{}", "holds no paraphrase"),
            (r#"{"a person walks": "  "}"#, "is empty"),
            (r#"["a person walks"]"#, "not a JSON object"),
            (r#"{"a person walks": 3}"#, "not a JSON object"),
        ] {
            let err = read_paraphrases(&write(dir.path(), text)).unwrap_err().to_string();
            assert!(err.contains(problem) && err.contains("paraphrases.json"), "{text}: {err}");
        }
        let err = read_paraphrases(&dir.path().join("missing.json")).unwrap_err().to_string();
        assert!(err.contains("missing.json") && err.contains("cannot read"), "{err}");
    }

    /// The generated rows' lengths: the test motions' with `GroundTruth`, the model's own with `Free` (asked for
    /// 8-frame motions, which the shipped model never makes of itself).
    #[test]
    fn free_lengths_are_the_models_and_ground_truth_lengths_the_test_motions() {
        use burn::backend::NdArray;
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default");
        let generator = Generator::<NdArray<f32>>::load(&dir, &Default::default()).unwrap();
        let texts = ["a person walks forward", "a person jumps", "someone waves with the right hand"];
        let lengths = [8, 8, 8];
        let config = SampleConfig { steps: Some(10), ..SampleConfig::default() };
        let frames = |motions: &[Vec<f32>]| -> Vec<usize> { motions.iter().map(|m| m.len() / 263).collect() };
        let (gt, empty) = generate(&generator, &texts, &lengths, Lengths::GroundTruth, &config).unwrap();
        assert_eq!((frames(&gt), empty), (vec![8, 8, 8], 0));
        let (free, _) = generate(&generator, &texts, &lengths, Lengths::Free, &config).unwrap();
        let free = frames(&free);
        assert!(free.iter().all(|&n| n > 8 && n % 4 == 0 && n <= generator.max_frames()), "{free:?}");
        assert_eq!(serde_json::to_string(&Lengths::GroundTruth).unwrap(), "\"ground_truth\"");
    }

    #[test]
    fn prompts_are_the_captions_or_their_paraphrases_and_a_missing_one_is_named() {
        let mut options = EvalOptions::default();
        assert_eq!(options.prompts(&["a", "b"]).unwrap(), ["a", "b"]);
        options.paraphrases = Some(HashMap::from([("a".to_owned(), "x".to_owned())]));
        assert_eq!(options.prompts(&["a"]).unwrap(), ["x"]);
        let err = options.prompts(&["a", "b"]).unwrap_err().to_string();
        assert!(err.contains("no paraphrase of \"b\""), "{err}");
    }
}
