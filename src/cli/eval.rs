//! `m2dm eval`: the evaluation protocol of M2DM §4.1 (Guo et al. 2022's `final_evaluations.py`).
//!
//! Each replication draws, for every test item, one of its captions and a crop to a multiple of 4 frames
//! (the loaders' `Batcher`, seeded by the replication), and scores these rows, as the paper's Table 1:
//! - `real`: the test motions themselves;
//! - `reconstruction`: the same motions through the (first) diffusion run's VQ-VAE (encode, quantise, decode);
//! - one row per diffusion run (`generated` when there is one): motions sampled from the captions, at the test
//!   motion's length (tokens = frames / 4), decoded by that run's VQ-VAE;
//! - with `--random-tokens`, `random_tokens`: uniformly random code ids at the same lengths, decoded. It is the
//!   floor a model must clear: the decoder's idea of motion with no text and no model.
//!
//! FID compares each row with a second, independently drawn pass over the real test motions (Guo et al.'s
//! ground-truth loader), so the `real` row's FID is the protocol's floor, not 0. MModality (generated rows
//! only): `--mm-texts` test captions drawn per replication, each generated `--mm-repeats` times, `--mm-times`
//! pairs. Each metric is reported as mean ± 1.96·std/√R over `--replications`. Pairs are also split by caption
//! length (Table 3: < 15, 15–30, > 30 words), each bucket's FID against the real motions of the second pass in
//! the same bucket. JSON on stdout, a markdown table on stderr.
//!
//! The diffusion models and their VQ-VAEs are loaded with `m2dm_diffusion::train::load_run` and
//! `m2dm_vq::train::load_run` (as `m2dm generate` does), so that whole batches are sampled and decoded at once.
//!
//! With `--paraphrases FILE` (a JSON object from test captions to rewordings), the generated rows are sampled from
//! the rewording of each drawn caption and scored against the original: R-Precision then measures how well a
//! model's text encoder carries wording it never saw in training, while the evaluator reads the captions it knows.
//! [`evaluate`] is the protocol as a function; `m2dm demo` calls it with its two diffusion runs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use m2dm_core::Features;
use m2dm_core::dataset::{Batch, Batcher, Caption, MotionDataset, Split};
use m2dm_core::run::Progress;
use m2dm_diffusion::sample::{SampleConfig, SampleRequest, sample};
use m2dm_eval::protocol::{LengthBucket, ReplicationScores, RowSummary, random_index, sample_indices, select_rows};
use m2dm_eval::{Embeddings, Evaluator, R_PRECISION_BATCH, metric_rng_stream, multimodality};
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::generate::Generator;
use crate::cli::train::load_split;
use crate::progress::Bar;

/// Arguments of `m2dm eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A diffusion run (from `m2dm train diffusion`; its VQ-VAE is in RUN/vq). Repeat it to score several runs
    /// side by side, one row each (named by `--name`, or by the run's directory name).
    #[arg(long, required = true)]
    pub model: Vec<PathBuf>,
    /// Row names for the `--model` runs, in order (default: `generated` for one run, else directory names).
    #[arg(long)]
    pub name: Vec<String>,
    /// The evaluator: a directory from `m2dm train evaluator`, or Guo et al.'s published files (finest.tar and
    /// the GloVe our_vab_* files; the only way to numbers comparable with the literature).
    #[arg(long)]
    pub evaluator: PathBuf,
    /// Dataset directory in the HumanML3D layout; its test split is scored.
    #[arg(long)]
    pub data: PathBuf,
    /// Replications (the paper: 20).
    #[arg(long, default_value_t = 20, value_parser = positive)]
    pub replications: usize,
    /// Texts for MModality per replication (the paper: 100; 0 skips MModality).
    #[arg(long, default_value_t = 100)]
    pub mm_texts: usize,
    /// Generations per MModality text (the paper: 30).
    #[arg(long, default_value_t = 30, value_parser = positive)]
    pub mm_repeats: usize,
    /// Pairs per text for MModality (the paper: 10).
    #[arg(long, default_value_t = 10, value_parser = positive)]
    pub mm_times: usize,
    /// Pairs for Diversity (the paper: 300; fewer when the split has fewer items).
    #[arg(long, default_value_t = 300, value_parser = positive)]
    pub diversity_times: usize,
    /// Score at most this many test items per replication (whole batches of 32), for quick CPU runs.
    #[arg(long)]
    pub max_items: Option<usize>,
    /// Reverse diffusion steps (1..=T; fewer is faster). Default: all T.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Classifier-free guidance scale (1: none).
    #[arg(long, default_value_t = 1.0)]
    pub guidance: f32,
    /// Keep the top-r probability mass of each prediction when sampling (1: all).
    #[arg(long, default_value_t = 1.0)]
    pub truncation: f32,
    /// Score only the real and reconstruction rows (and `random_tokens` with --random-tokens).
    #[arg(long)]
    pub no_generated: bool,
    /// Also score motions decoded from uniformly random tokens (row `random_tokens`).
    #[arg(long)]
    pub random_tokens: bool,
    /// A JSON object mapping test captions to paraphrases: the generated rows are sampled from the paraphrase of
    /// each drawn caption and scored against the caption itself. Every drawn caption needs one.
    #[arg(long, value_name = "FILE")]
    pub paraphrases: Option<PathBuf>,
    /// Seed of the crops, captions, sampling and metric draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Reads a `--paraphrases` file: a JSON object from captions to non-empty paraphrases.
fn read_paraphrases(path: &Path) -> anyhow::Result<HashMap<String, String>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let map: HashMap<String, String> = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a JSON object from captions to paraphrases (strings)", path.display()))?;
    if map.is_empty() {
        bail!("{} holds no paraphrase", path.display());
    }
    if let Some((caption, _)) = map.iter().find(|(_, p)| p.trim().is_empty()) {
        bail!("{}: the paraphrase of {caption:?} is empty", path.display());
    }
    Ok(map)
}

fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

/// What `evaluate` scores, besides the real and reconstruction rows.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Replications.
    pub replications: usize,
    /// MModality texts per replication (0: none).
    pub mm_texts: usize,
    /// Generations per MModality text.
    pub mm_repeats: usize,
    /// MModality pairs per text.
    pub mm_times: usize,
    /// Diversity pairs.
    pub diversity_times: usize,
    /// At most this many test items per replication.
    pub max_items: Option<usize>,
    /// Reverse diffusion steps (`None`: all).
    pub steps: Option<usize>,
    /// Classifier-free guidance scale.
    pub guidance: f32,
    /// Top-r truncation of each prediction.
    pub truncation: f32,
    /// Score the generated rows.
    pub generated: bool,
    /// Score the `random_tokens` row.
    pub random_tokens: bool,
    /// Test captions to the paraphrases the generated rows are sampled from (`None`: the captions themselves).
    pub paraphrases: Option<HashMap<String, String>>,
    /// Seed of every draw.
    pub seed: u64,
}

impl EvalOptions {
    /// What the generated rows are sampled from for the drawn captions `texts`.
    fn prompts<'a>(&'a self, texts: &[&'a str]) -> anyhow::Result<Vec<&'a str>> {
        let Some(map) = &self.paraphrases else { return Ok(texts.to_vec()) };
        texts
            .iter()
            .map(|t| {
                map.get(*t).map(String::as_str).with_context(|| format!("--paraphrases has no paraphrase of {t:?}"))
            })
            .collect()
    }
}

/// Which motions a row scores.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    Real,
    Reconstruction,
    Generated(usize),
    RandomTokens,
}

/// The JSON report.
#[derive(Serialize)]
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
#[derive(Serialize)]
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
    /// How generated lengths are chosen.
    pub lengths: &'static str,
    /// Seed.
    pub seed: u64,
    /// Whether the generated rows were sampled from `--paraphrases` of the captions.
    pub paraphrased: bool,
    /// Backend.
    pub backend: &'static str,
}

/// One row's summary over the replications.
#[derive(Serialize)]
pub struct Row {
    /// `real`, `reconstruction`, a model's name or `random_tokens`.
    pub name: String,
    /// Metrics as mean ± 95% interval.
    #[serde(flatten)]
    pub summary: RowSummary,
}

/// The rows of one caption-length bucket.
#[derive(Serialize)]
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
}

struct Models {
    evaluator: Evaluator<Backend>,
    generators: Vec<Generator>,
}

impl Models {
    /// The VQ-VAE of the reconstruction and random-token rows: the first run's.
    fn vq(&self) -> &m2dm_vq::train::TrainedVq<Backend> {
        &self.generators[0].vq
    }
}

/// Raw (de-normalised) features of item `b` of a batch, cut to its length.
fn raw_item(batch: &Batch, b: usize, data: &MotionDataset) -> Vec<f32> {
    let mut x = batch.item(b)[..batch.lengths[b] * batch.dim].to_vec();
    data.stats().denormalize(&mut x);
    x
}

/// The VQ-VAE reconstruction of raw motions (lengths multiples of the rate).
fn reconstruct(vq: &m2dm_vq::train::TrainedVq<Backend>, motions: &[Vec<f32>]) -> anyhow::Result<Vec<Vec<f32>>> {
    let dim = vq.model.feature_dim();
    let motions: Vec<Features> = motions.iter().map(|m| Features::new(dim, m.clone())).collect::<Result<_, _>>()?;
    let motions: Vec<&Features> = motions.iter().collect();
    Ok(vq.reconstruct_motions(&motions, &backend::device())?.into_iter().map(|f| f.data).collect())
}

/// Token ids decoded by `vq` into raw features.
fn decode(vq: &m2dm_vq::train::TrainedVq<Backend>, ids: &[Vec<usize>]) -> anyhow::Result<Vec<Vec<f32>>> {
    Ok(vq.decode_motions(ids, &backend::device())?.into_iter().map(|f| f.data).collect())
}

/// Motions of `lengths` frames decoded from uniformly random code ids drawn with `seed`.
fn random_tokens(
    vq: &m2dm_vq::train::TrainedVq<Backend>,
    lengths: &[usize],
    seed: u64,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let mut rng = metric_rng_stream(seed, 30);
    let (rate, codes) = (vq.model.rate(), vq.model.codebook_size());
    let ids: Vec<Vec<usize>> =
        lengths.iter().map(|&n| (0..(n / rate).max(1)).map(|_| random_index(&mut rng, codes)).collect()).collect();
    decode(vq, &ids)
}

/// Motions generated for `texts` at `lengths` frames (multiples of the rate).
fn generate(
    generator: &Generator,
    texts: &[&str],
    lengths: &[usize],
    config: &SampleConfig,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let device = backend::device();
    let rate = generator.vq.model.rate();
    let max_tokens = generator.diffusion.config.model.denoiser.max_tokens;
    let schedule = generator.diffusion.log_schedule(&device);
    let requests: Vec<SampleRequest> = texts
        .iter()
        .zip(lengths)
        .map(|(t, &n)| SampleRequest {
            text: (*t).to_owned(),
            length: Some((n / rate).clamp(1, max_tokens)),
            known: vec![],
        })
        .collect();
    let sampled = sample(&generator.diffusion.model, &schedule, &requests, config, &device)?;
    let ids: Vec<Vec<usize>> = sampled.iter().map(|s| s.tokens.iter().map(|&t| t as usize).collect()).collect();
    if let Some(i) = ids.iter().position(Vec::is_empty) {
        bail!("the sampler returned no token for caption {:?}", texts[i]);
    }
    decode(&generator.vq, &ids)
}

/// One pass over `batches` test batches, embedding the motions of every row in `sources`.
#[allow(clippy::too_many_arguments)]
fn pass(
    models: &Models,
    data: &MotionDataset,
    seed: u64,
    batches: usize,
    sources: &[Source],
    sample_config: &SampleConfig,
    options: &EvalOptions,
    progress: &mut dyn Progress,
    done: &mut u64,
) -> anyhow::Result<Pass> {
    let device = backend::device();
    let batcher = Batcher::new(data, R_PRECISION_BATCH, seed)?.drop_last(true);
    let ev = &models.evaluator;
    let mut out = Pass { text: Vec::new(), rows: vec![Vec::new(); sources.len()], words: Vec::new() };
    for i in 0..batches {
        let Some(batch) = batcher.batch_at_step(i as u64) else { break };
        let captions: Vec<&Caption> = batch.captions.iter().collect();
        out.text.extend(ev.embed_captions(&captions, R_PRECISION_BATCH, &device)?);
        out.words.extend(captions.iter().map(|c| LengthBucket::words(&c.text)));
        let real: Vec<Vec<f32>> = (0..batch.len()).map(|b| raw_item(&batch, b, data)).collect();
        let texts: Vec<&str> = captions.iter().map(|c| c.text.as_str()).collect();
        let batch_seed = sample_config.seed.wrapping_add(i as u64);
        for (row, source) in out.rows.iter_mut().zip(sources) {
            let motions = match *source {
                Source::Real => real.clone(),
                Source::Reconstruction => reconstruct(models.vq(), &real)?,
                Source::Generated(g) => {
                    let config = SampleConfig { seed: batch_seed, ..sample_config.clone() };
                    generate(&models.generators[g], &options.prompts(&texts)?, &batch.lengths, &config)?
                }
                Source::RandomTokens => random_tokens(models.vq(), &batch.lengths, batch_seed ^ 0x7a9d_0c3e)?,
            };
            let slices: Vec<&[f32]> = motions.iter().map(Vec::as_slice).collect();
            row.extend(ev.embed_motions(&slices, R_PRECISION_BATCH, &device)?);
        }
        *done += 1;
        progress.step(*done, "");
    }
    Ok(out)
}

/// Row names for the runs of `m2dm eval`: the given ones, else `generated` for one run and directory names for
/// several.
fn row_names(models: &[PathBuf], names: &[String]) -> anyhow::Result<Vec<String>> {
    if !names.is_empty() {
        if names.len() != models.len() {
            bail!("--name was given {} times for {} --model runs; give one name per run", names.len(), models.len());
        }
        return Ok(names.to_vec());
    }
    if models.len() == 1 {
        return Ok(vec!["generated".to_owned()]);
    }
    Ok(models
        .iter()
        .map(|m| m.file_name().map_or_else(|| m.display().to_string(), |n| n.to_string_lossy().into_owned()))
        .collect())
}

/// Run `m2dm eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let names = row_names(&args.model, &args.name)?;
    let runs: Vec<(String, PathBuf)> = names.into_iter().zip(args.model.iter().cloned()).collect();
    let options = EvalOptions {
        replications: args.replications,
        mm_texts: args.mm_texts,
        mm_repeats: args.mm_repeats,
        mm_times: args.mm_times,
        diversity_times: args.diversity_times,
        max_items: args.max_items,
        steps: args.steps,
        guidance: args.guidance,
        truncation: args.truncation,
        generated: !args.no_generated,
        random_tokens: args.random_tokens,
        paraphrases: args.paraphrases.as_deref().map(read_paraphrases).transpose()?,
        seed: args.seed,
    };
    let report = evaluate(&runs, &args.evaluator, &args.data, &options)?;
    eprintln!("{}", markdown(&report));
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

/// The protocol over `runs` (row name, diffusion run; at least one: the first one's VQ-VAE also scores the
/// reconstruction and random-token rows), with the evaluator at `evaluator_path`, on the test split of `data_dir`.
/// Progress goes to stderr.
///
/// # Errors
/// A run, the evaluator or the data that cannot be loaded or do not fit together, invalid options, or a split
/// with fewer than 32 items.
pub fn evaluate(
    runs: &[(String, PathBuf)],
    evaluator_path: &Path,
    data_dir: &Path,
    options: &EvalOptions,
) -> anyhow::Result<Report> {
    let started = Instant::now();
    let device = backend::device();
    let Some((_, first)) = runs.first() else { bail!("evaluation needs at least one diffusion run") };
    let generators: Vec<Generator> = runs.iter().map(|(_, p)| Generator::load(p)).collect::<anyhow::Result<_>>()?;
    let kind = generators[0].vq.config.dataset;
    let data = load_split(data_dir, kind, Split::Test)?;
    let evaluator = Evaluator::<Backend>::load(evaluator_path, Some(data.stats()), &device)
        .with_context(|| format!("cannot load the evaluator {}", evaluator_path.display()))?;
    if evaluator.config.dim_pose != kind.layout().dim() {
        bail!(
            "the evaluator {} takes {}-d features, but the model and data are {} ({}-d)",
            evaluator_path.display(),
            evaluator.config.dim_pose,
            kind.name(),
            kind.layout().dim()
        );
    }
    let diffusion_steps = generators[0].diffusion.config.schedule.steps;
    let sample_config = SampleConfig {
        steps: options.steps,
        guidance: options.guidance,
        truncation: options.truncation,
        seed: options.seed,
        ..SampleConfig::default()
    };
    for ((_, path), g) in runs.iter().zip(&generators) {
        sample_config
            .validate(g.diffusion.config.schedule.steps)
            .with_context(|| format!("invalid sampling settings for {}", path.display()))?;
    }
    let models = Models { evaluator, generators };

    let full = Batcher::new(&data, R_PRECISION_BATCH, options.seed)?.drop_last(true).batches_per_epoch();
    let batches = options.max_items.map_or(full, |n| (n / R_PRECISION_BATCH).min(full));
    if batches == 0 {
        bail!(
            "the test split of {} has {} items; R-Precision needs batches of {R_PRECISION_BATCH} (--max-items {:?})",
            data_dir.display(),
            data.len(),
            options.max_items
        );
    }
    let mut sources = vec![Source::Real, Source::Reconstruction];
    let mut names = vec!["real".to_owned(), "reconstruction".to_owned()];
    if options.generated {
        for (g, (name, _)) in runs.iter().enumerate() {
            sources.push(Source::Generated(g));
            names.push(name.clone());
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
    let mut bar = Bar::new();
    eprintln!(
        "evaluating on {} test items x {} replications ({} backend): rows {}; MModality {} texts x {}",
        batches * R_PRECISION_BATCH,
        options.replications,
        backend::NAME,
        names.join(", "),
        mm_texts,
        options.mm_repeats
    );
    bar.start("eval", 0, total);
    let mut done = 0u64;
    let rows = sources.len();
    let mut scores: Vec<Vec<ReplicationScores>> = Vec::new();
    let mut bucket_scores: Vec<Vec<Vec<ReplicationScores>>> = vec![Vec::new(); LengthBucket::ALL.len()];
    let dim = models.evaluator.dim();
    for r in 0..options.replications {
        let rep_seed = options.seed.wrapping_add(r as u64 * 1_000_003);
        let sample_cfg = SampleConfig { seed: rep_seed.wrapping_mul(31).wrapping_add(7), ..sample_config.clone() };
        let p = pass(&models, &data, rep_seed, batches, &sources, &sample_cfg, options, &mut bar, &mut done)?;
        // The ground-truth pass FID compares with: other crops and captions of the same test motions.
        let gt = pass(
            &models,
            &data,
            rep_seed ^ 0x5eed_0f67,
            batches,
            &[Source::Real],
            &sample_cfg,
            options,
            &mut bar,
            &mut done,
        )?;
        let gt_emb = Embeddings::new(&gt.rows[0], dim)?;
        let text = Embeddings::new(&p.text, dim)?;
        let mut row_scores = vec![ReplicationScores::default(); rows];
        for (k, name) in names.iter().enumerate() {
            let m = Embeddings::new(&p.rows[k], dim)?;
            let mut rng = metric_rng_stream(rep_seed, k as u64);
            row_scores[k] = ReplicationScores::score(&text, &m, &gt_emb, options.diversity_times, &mut rng)
                .with_context(|| format!("scoring the {name} row"))?;
        }
        if mm_texts > 0 {
            for &(k, g) in &generated_rows {
                // The same texts and seeds for every model (stream 10), so their MModality compares like with like.
                let mut rng = metric_rng_stream(rep_seed, 10);
                let picks = sample_indices(&mut rng, data.len(), mm_texts);
                let generator = &models.generators[g];
                let rate = generator.vq.model.rate();
                let max_frames = generator.diffusion.config.model.denoiser.max_tokens * rate;
                let mut mm = Vec::with_capacity(mm_texts * options.mm_repeats * dim);
                for (j, &item) in picks.iter().enumerate() {
                    let it = &data.items()[item];
                    let caption = &it.captions[random_index(&mut rng, it.captions.len())];
                    let frames = (it.len() / rate * rate).clamp(rate, max_frames);
                    let texts = vec![options.prompts(&[caption.text.as_str()])?[0]; options.mm_repeats];
                    let lengths = vec![frames; options.mm_repeats];
                    let cfg =
                        SampleConfig { seed: sample_cfg.seed.wrapping_add(1_000_000 + j as u64), ..sample_cfg.clone() };
                    let motions = generate(generator, &texts, &lengths, &cfg)?;
                    let slices: Vec<&[f32]> = motions.iter().map(Vec::as_slice).collect();
                    mm.extend(models.evaluator.embed_motions(&slices, R_PRECISION_BATCH, &device)?);
                    done += 1;
                    bar.step(done, "MModality");
                }
                let e = Embeddings::new(&mm, dim)?;
                row_scores[k].mmodality =
                    Some(multimodality(&e, options.mm_repeats, options.mm_times, &mut rng).with_context(|| {
                        format!("MModality (--mm-repeats {} --mm-times {})", options.mm_repeats, options.mm_times)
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
        bar.note(&format!("replication {}/{}: R@1 {}", r + 1, options.replications, r1.join(" / ")));
        scores.push(row_scores);
    }
    bar.finish();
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
            lengths: "the test motions' (frames / 4 tokens)",
            seed: options.seed,
            paraphrased: options.paraphrases.is_some(),
            backend: backend::NAME,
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

fn cell(i: Option<m2dm_eval::protocol::Interval>) -> String {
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

fn markdown(report: &Report) -> String {
    let st = &report.settings;
    let mut s = format!(
        "\n## Evaluation ({} replications, mean ± 95% interval; evaluator: {}; {} items per replication, sampling {} of {} steps)\n\n",
        st.replications, st.evaluator_kind, st.items_per_replication, st.sampling_steps, st.diffusion_steps
    );
    s.push_str(&table(&report.rows));
    s.push_str("\n### By caption length (Table 3)\n");
    for b in &report.buckets {
        s.push_str(&format!("\n{}\n\n", b.label));
        s.push_str(&table(&b.rows));
    }
    s
}
