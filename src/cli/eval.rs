//! `m2dm eval`: the evaluation protocol of M2DM §4.1 (Guo et al. 2022's `final_evaluations.py`).
//!
//! Each replication draws, for every test item, one of its captions and a crop to a multiple of 4 frames
//! (the loaders' `Batcher`, seeded by the replication), and scores three rows, as the paper's Table 1:
//! - `real`: the test motions themselves;
//! - `reconstruction`: the same motions through the diffusion run's VQ-VAE (encode, quantise, decode);
//! - `generated`: motions sampled from the captions, at the test motion's length (tokens = frames / 4), decoded.
//!
//! FID compares each row with a second, independently drawn pass over the real test motions (Guo et al.'s
//! ground-truth loader), so the `real` row's FID is the protocol's floor, not 0. MModality: `--mm-texts` test
//! captions drawn per replication, each generated `--mm-repeats` times, `--mm-times` pairs. Each metric is
//! reported as mean ± 1.96·std/√R over `--replications`. Pairs are also split by caption length (Table 3:
//! < 15, 15–30, > 30 words), each bucket's FID against the real motions of the second pass in the same bucket.
//! JSON on stdout, a markdown table on stderr.
//!
//! The diffusion model and its VQ-VAE are loaded with `m2dm_diffusion::train::load_run` and
//! `m2dm_vq::train::load_run` (as `m2dm generate` does), so that whole batches are sampled and decoded at once.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use m2dm_core::dataset::{Batch, Batcher, Caption, MotionDataset, Split};
use m2dm_core::run::Progress;
use m2dm_diffusion::sample::{SampleConfig, SampleRequest, sample};
use m2dm_eval::protocol::{LengthBucket, ReplicationScores, RowSummary, random_index, sample_indices, select_rows};
use m2dm_eval::{Embeddings, Evaluator, R_PRECISION_BATCH, metric_rng_stream, multimodality};
use serde::Serialize;

use crate::backend::{self, Backend};
use crate::cli::train::load_split;
use crate::cli::train_diffusion::VQ_DIR;
use crate::progress::Bar;

/// Arguments of `m2dm eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The diffusion run (from `m2dm train diffusion`; its VQ-VAE is in RUN/vq).
    #[arg(long)]
    pub model: PathBuf,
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
    /// Score only the real and reconstruction rows.
    #[arg(long)]
    pub no_generated: bool,
    /// Seed of the crops, captions, sampling and metric draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

const ROWS: [&str; 3] = ["real", "reconstruction", "generated"];

/// The JSON report.
#[derive(Serialize)]
struct Report {
    settings: Settings,
    rows: Vec<Row>,
    buckets: Vec<Bucket>,
    seconds: f64,
}

#[derive(Serialize)]
struct Settings {
    model: String,
    evaluator: String,
    evaluator_kind: &'static str,
    data: String,
    split: &'static str,
    test_items: usize,
    items_per_replication: usize,
    replications: usize,
    mm_texts: usize,
    mm_repeats: usize,
    mm_times: usize,
    diversity_times: usize,
    sampling_steps: usize,
    diffusion_steps: usize,
    guidance: f32,
    lengths: &'static str,
    seed: u64,
    backend: &'static str,
}

#[derive(Serialize)]
struct Row {
    name: &'static str,
    #[serde(flatten)]
    summary: RowSummary,
}

#[derive(Serialize)]
struct Bucket {
    bucket: LengthBucket,
    label: &'static str,
    rows: Vec<Row>,
}

/// Embeddings of one pass over the test items.
struct Pass {
    text: Vec<f32>,
    rows: [Vec<f32>; 3],
    words: Vec<usize>,
}

struct Models {
    evaluator: Evaluator<Backend>,
    diffusion: m2dm_diffusion::train::TrainedDiffusion<Backend>,
    vq: m2dm_vq::train::TrainedVq<Backend>,
}

/// Raw (de-normalised) features of item `b` of a batch, cut to its length.
fn raw_item(batch: &Batch, b: usize, data: &MotionDataset) -> Vec<f32> {
    let mut x = batch.item(b)[..batch.lengths[b] * batch.dim].to_vec();
    data.stats().denormalize(&mut x);
    x
}

/// De-normalised VQ-VAE outputs `[batch, frames, dim]` cut to `lengths`.
fn split_features(models: &Models, values: Vec<f32>, frames: usize, lengths: &[usize]) -> Vec<Vec<f32>> {
    let dim = models.vq.model.feature_dim();
    lengths
        .iter()
        .enumerate()
        .map(|(b, &n)| {
            let mut x = values[b * frames * dim..(b * frames + n) * dim].to_vec();
            models.vq.stats.denormalize(&mut x);
            x
        })
        .collect()
}

/// The VQ-VAE reconstruction of raw motions (lengths multiples of the rate).
fn reconstruct(models: &Models, motions: &[Vec<f32>]) -> anyhow::Result<Vec<Vec<f32>>> {
    let device = backend::device();
    let dim = models.vq.model.feature_dim();
    let lengths: Vec<usize> = motions.iter().map(|m| m.len() / dim).collect();
    let frames = lengths.iter().copied().max().unwrap_or(0);
    let mut x = vec![0f32; motions.len() * frames * dim];
    for (b, m) in motions.iter().enumerate() {
        let mut v = m.clone();
        models.vq.stats.normalize(&mut v);
        x[b * frames * dim..b * frames * dim + v.len()].copy_from_slice(&v);
    }
    let t = burn::tensor::Tensor::<Backend, 3>::from_data(
        burn::tensor::TensorData::new(x, [motions.len(), frames, dim]),
        &device,
    );
    let out = models.vq.model.forward(t, &lengths)?;
    let values: Vec<f32> = out.reconstruction.into_data().iter::<f32>().collect();
    Ok(split_features(models, values, frames, &lengths))
}

/// Motions generated for `texts` at `lengths` frames (multiples of the rate).
fn generate(
    models: &Models,
    texts: &[&str],
    lengths: &[usize],
    config: &SampleConfig,
) -> anyhow::Result<Vec<Vec<f32>>> {
    let device = backend::device();
    let rate = models.vq.model.rate();
    let max_tokens = models.diffusion.config.model.denoiser.max_tokens;
    let schedule = models.diffusion.log_schedule(&device);
    let requests: Vec<SampleRequest> = texts
        .iter()
        .zip(lengths)
        .map(|(t, &n)| SampleRequest {
            text: (*t).to_owned(),
            length: Some((n / rate).clamp(1, max_tokens)),
            known: vec![],
        })
        .collect();
    let sampled = sample(&models.diffusion.model, &schedule, &requests, config, &device)?;
    let ids: Vec<Vec<usize>> = sampled.iter().map(|s| s.tokens.iter().map(|&t| t as usize).collect()).collect();
    if let Some(i) = ids.iter().position(Vec::is_empty) {
        bail!("the sampler returned no token for caption {:?}", texts[i]);
    }
    let (features, frames) = models.vq.model.decode_ids(&ids, &device)?;
    let [_, max_frames, _] = features.dims();
    let values: Vec<f32> = features.into_data().iter::<f32>().collect();
    Ok(split_features(models, values, max_frames, &frames))
}

#[allow(clippy::too_many_arguments)]
fn pass(
    models: &Models,
    data: &MotionDataset,
    seed: u64,
    batches: usize,
    reconstruction: bool,
    generation: Option<&SampleConfig>,
    progress: &mut dyn Progress,
    done: &mut u64,
) -> anyhow::Result<Pass> {
    let device = backend::device();
    let batcher = Batcher::new(data, R_PRECISION_BATCH, seed)?.drop_last(true);
    let ev = &models.evaluator;
    let mut out = Pass { text: Vec::new(), rows: [Vec::new(), Vec::new(), Vec::new()], words: Vec::new() };
    for i in 0..batches {
        let Some(batch) = batcher.batch_at_step(i as u64) else { break };
        let captions: Vec<&Caption> = batch.captions.iter().collect();
        out.text.extend(ev.embed_captions(&captions, R_PRECISION_BATCH, &device)?);
        out.words.extend(captions.iter().map(|c| LengthBucket::words(&c.text)));
        let real: Vec<Vec<f32>> = (0..batch.len()).map(|b| raw_item(&batch, b, data)).collect();
        let slices: Vec<&[f32]> = real.iter().map(Vec::as_slice).collect();
        out.rows[0].extend(ev.embed_motions(&slices, R_PRECISION_BATCH, &device)?);
        if reconstruction {
            let rec = reconstruct(models, &real)?;
            let slices: Vec<&[f32]> = rec.iter().map(Vec::as_slice).collect();
            out.rows[1].extend(ev.embed_motions(&slices, R_PRECISION_BATCH, &device)?);
        }
        if let Some(sample_config) = generation {
            let texts: Vec<&str> = captions.iter().map(|c| c.text.as_str()).collect();
            let config = SampleConfig { seed: sample_config.seed.wrapping_add(i as u64), ..sample_config.clone() };
            let generated = generate(models, &texts, &batch.lengths, &config)?;
            let slices: Vec<&[f32]> = generated.iter().map(Vec::as_slice).collect();
            out.rows[2].extend(ev.embed_motions(&slices, R_PRECISION_BATCH, &device)?);
        }
        *done += 1;
        progress.step(*done, "");
    }
    Ok(out)
}

/// Run `m2dm eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let device = backend::device();
    let diffusion = m2dm_diffusion::train::load_run::<Backend>(&args.model, &device)
        .with_context(|| format!("cannot load the diffusion run {}", args.model.display()))?;
    let vq_dir = args.model.join(VQ_DIR);
    let vq = m2dm_vq::train::load_run::<Backend>(&vq_dir, &device)
        .with_context(|| format!("cannot load the VQ-VAE of {} from {}", args.model.display(), vq_dir.display()))?;
    if vq.model.codebook_size() != diffusion.config.model.denoiser.num_codes {
        bail!(
            "{}: the diffusion model is for {} codes but its VQ-VAE has {}",
            args.model.display(),
            diffusion.config.model.denoiser.num_codes,
            vq.model.codebook_size()
        );
    }
    let kind = vq.config.dataset;
    let data = load_split(&args.data, kind, Split::Test)?;
    let evaluator = Evaluator::<Backend>::load(&args.evaluator, Some(data.stats()), &device)
        .with_context(|| format!("cannot load the evaluator {}", args.evaluator.display()))?;
    if evaluator.config.dim_pose != kind.layout().dim() {
        bail!(
            "the evaluator {} takes {}-d features, but the model and data are {} ({}-d)",
            args.evaluator.display(),
            evaluator.config.dim_pose,
            kind.name(),
            kind.layout().dim()
        );
    }
    let diffusion_steps = diffusion.config.schedule.steps;
    let sample_config =
        SampleConfig { steps: args.steps, guidance: args.guidance, seed: args.seed, ..SampleConfig::default() };
    sample_config.validate(diffusion_steps).context("invalid sampling settings")?;
    let models = Models { evaluator, diffusion, vq };

    let full = Batcher::new(&data, R_PRECISION_BATCH, args.seed)?.drop_last(true).batches_per_epoch();
    let batches = args.max_items.map_or(full, |n| (n / R_PRECISION_BATCH).min(full));
    if batches == 0 {
        bail!(
            "the test split of {} has {} items; R-Precision needs batches of {R_PRECISION_BATCH} (--max-items {:?})",
            args.data.display(),
            data.len(),
            args.max_items
        );
    }
    let generated = !args.no_generated;
    let mm_texts = if generated { args.mm_texts.min(data.len()) } else { 0 };
    let mm_batches_per_rep = mm_texts as u64;
    let total = args.replications as u64 * (2 * batches as u64 + mm_batches_per_rep);
    let mut bar = Bar::new();
    eprintln!(
        "evaluating {} on {} test items x {} replications ({} backend): {} rows, MModality {} texts x {}",
        args.model.display(),
        batches * R_PRECISION_BATCH,
        args.replications,
        backend::NAME,
        if generated { "real, reconstruction, generated" } else { "real, reconstruction" },
        mm_texts,
        args.mm_repeats
    );
    bar.start("eval", 0, total);
    let mut done = 0u64;
    let mut scores: Vec<[ReplicationScores; 3]> = Vec::new();
    let mut bucket_scores: Vec<Vec<[ReplicationScores; 3]>> = vec![Vec::new(); 3];
    let dim = models.evaluator.dim();
    for r in 0..args.replications {
        let rep_seed = args.seed.wrapping_add(r as u64 * 1_000_003);
        let sample_cfg = SampleConfig { seed: rep_seed.wrapping_mul(31).wrapping_add(7), ..sample_config.clone() };
        let generation = generated.then_some(&sample_cfg);
        let p = pass(&models, &data, rep_seed, batches, true, generation, &mut bar, &mut done)?;
        // The ground-truth pass FID compares with: other crops and captions of the same test motions.
        let gt = pass(&models, &data, rep_seed ^ 0x5eed_0f67, batches, false, None, &mut bar, &mut done)?;
        let gt_emb = Embeddings::new(&gt.rows[0], dim)?;
        let text = Embeddings::new(&p.text, dim)?;
        let mut row_scores = [ReplicationScores::default(); 3];
        for (k, name) in ROWS.iter().enumerate() {
            if p.rows[k].is_empty() {
                continue;
            }
            let m = Embeddings::new(&p.rows[k], dim)?;
            let mut rng = metric_rng_stream(rep_seed, k as u64);
            row_scores[k] = ReplicationScores::score(&text, &m, &gt_emb, args.diversity_times, &mut rng)
                .with_context(|| format!("scoring the {name} row"))?;
        }
        if mm_texts > 0 {
            let mut rng = metric_rng_stream(rep_seed, 10);
            let picks = sample_indices(&mut rng, data.len(), mm_texts);
            let mut mm = Vec::with_capacity(mm_texts * args.mm_repeats * dim);
            for (j, &item) in picks.iter().enumerate() {
                let it = &data.items()[item];
                let caption = &it.captions[random_index(&mut rng, it.captions.len())];
                let frames = (it.len() / 4 * 4).clamp(4, models.diffusion.config.model.denoiser.max_tokens * 4);
                let texts = vec![caption.text.as_str(); args.mm_repeats];
                let lengths = vec![frames; args.mm_repeats];
                let cfg =
                    SampleConfig { seed: sample_cfg.seed.wrapping_add(1_000_000 + j as u64), ..sample_cfg.clone() };
                let motions = generate(&models, &texts, &lengths, &cfg)?;
                let slices: Vec<&[f32]> = motions.iter().map(Vec::as_slice).collect();
                mm.extend(models.evaluator.embed_motions(&slices, R_PRECISION_BATCH, &device)?);
                done += 1;
                bar.step(done, "MModality");
            }
            let e = Embeddings::new(&mm, dim)?;
            row_scores[2].mmodality =
                Some(multimodality(&e, args.mm_repeats, args.mm_times, &mut rng).with_context(|| {
                    format!("MModality (--mm-repeats {} --mm-times {})", args.mm_repeats, args.mm_times)
                })?);
        }
        for (b, bucket) in LengthBucket::ALL.iter().enumerate() {
            let idx: Vec<usize> = (0..p.words.len()).filter(|&i| LengthBucket::of(p.words[i]) == *bucket).collect();
            let t = select_rows(&p.text, dim, &idx);
            // FID within the bucket: against the real motions whose drawn caption falls in it too.
            let gt_idx: Vec<usize> =
                (0..gt.words.len()).filter(|&i| LengthBucket::of(gt.words[i]) == *bucket).collect();
            let gt_bucket = select_rows(&gt.rows[0], dim, &gt_idx);
            let gt_bucket = Embeddings::new(&gt_bucket, dim)?;
            let mut s = [ReplicationScores::default(); 3];
            for (k, (slot, row)) in s.iter_mut().zip(&p.rows).enumerate() {
                if row.is_empty() {
                    continue;
                }
                let m = select_rows(row, dim, &idx);
                let mut rng = metric_rng_stream(rep_seed, 20 + (b * 3 + k) as u64);
                *slot = ReplicationScores::score(
                    &Embeddings::new(&t, dim)?,
                    &Embeddings::new(&m, dim)?,
                    &gt_bucket,
                    args.diversity_times,
                    &mut rng,
                )?;
            }
            bucket_scores[b].push(s);
        }
        scores.push(row_scores);
        bar.note(&format!(
            "replication {}/{}: R@1 real {} / reconstruction {} / generated {}",
            r + 1,
            args.replications,
            fmt_opt(row_scores[0].r_precision.map(|x| x[0])),
            fmt_opt(row_scores[1].r_precision.map(|x| x[0])),
            fmt_opt(row_scores[2].r_precision.map(|x| x[0])),
        ));
    }
    bar.finish();
    let rows_of = |s: &[[ReplicationScores; 3]]| -> Vec<Row> {
        ROWS.iter()
            .enumerate()
            .filter(|(k, _)| *k < 2 || generated)
            .map(|(k, name)| Row { name, summary: RowSummary::of(&s.iter().map(|x| x[k]).collect::<Vec<_>>()) })
            .collect()
    };
    let report = Report {
        settings: Settings {
            model: args.model.display().to_string(),
            evaluator: args.evaluator.display().to_string(),
            evaluator_kind: match models.evaluator.source {
                m2dm_eval::evaluator::EvaluatorSource::Published(_) => "published (Guo et al.)",
                m2dm_eval::evaluator::EvaluatorSource::Trained(_) => "trained by m2dm",
            },
            data: args.data.display().to_string(),
            split: "test",
            test_items: data.len(),
            items_per_replication: batches * R_PRECISION_BATCH,
            replications: args.replications,
            mm_texts,
            mm_repeats: args.mm_repeats,
            mm_times: args.mm_times,
            diversity_times: args.diversity_times.min(batches * R_PRECISION_BATCH),
            sampling_steps: args.steps.unwrap_or(diffusion_steps),
            diffusion_steps,
            guidance: args.guidance,
            lengths: "the test motions' (frames / 4 tokens)",
            seed: args.seed,
            backend: backend::NAME,
        },
        rows: rows_of(&scores),
        buckets: LengthBucket::ALL
            .iter()
            .zip(&bucket_scores)
            .map(|(b, s)| Bucket { bucket: *b, label: b.label(), rows: rows_of(s) })
            .collect(),
        seconds: started.elapsed().as_secs_f64(),
    };
    eprintln!("{}", markdown(&report));
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
}

fn cell(i: Option<m2dm_eval::protocol::Interval>) -> String {
    i.map_or_else(|| "–".to_owned(), |i| format!("{:.3} ± {:.3}", i.mean, i.conf))
}

fn table(rows: &[Row]) -> String {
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
