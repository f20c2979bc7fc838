//! `m2dm train diffusion`: the text-conditioned discrete diffusion model on the tokens of a VQ-VAE run.
//!
//! The diffusion run is made self-contained: the VQ-VAE it decodes with (config, weights, Mean/Std) is copied into
//! `RUN/vq/`, so `m2dm generate --model RUN` needs nothing else, except a pretrained text encoder
//! (`--text-encoder clip:DIR|minilm:DIR`), which stays where it is: the run records its absolute path.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use m2dm_core::dataset::Split;
use m2dm_diffusion::train::{DiffusionTrainConfig, TextConditioning, train_parallel};
use m2dm_pipeline::training::{RunInputs, diffusion_conditioning, vq_config};
use m2dm_text::TextEncoderChoice;

use super::Preset;
use crate::backend::{self, Backend, TrainBackend};
use crate::cli::loading::{split_tokens, token_dataset};
use crate::cli::runs::{DeviceArgs, RunArgs, print_summary};
use crate::progress::Bar;

/// Arguments of `m2dm train diffusion`.
#[derive(Debug, Args)]
pub struct TrainDiffusionArgs {
    /// The VQ-VAE run whose tokens to learn (RUN/tokens/SPLIT.jsonl; written first if missing).
    #[arg(long)]
    pub vq: PathBuf,
    /// The dataset directory the VQ-VAE run tokenises (used when its token files are missing).
    #[arg(long)]
    pub data: PathBuf,
    /// Per-code priorities (PRIORITY.json of `m2dm priority`); without it, the uniform base schedule.
    #[arg(long, conflicts_with = "resume")]
    pub priority: Option<PathBuf>,
    /// Run directory: config.json, vocabulary.json, log.jsonl, checkpoints, model.mpk, and a copy of the VQ-VAE.
    #[arg(long)]
    pub out: PathBuf,
    /// The text encoder: builtin (a word encoder trained with the denoiser), clip:DIR (CLIP's text tower, as the
    /// paper) or minilm:DIR (a sentence-transformers BERT such as all-MiniLM-L6-v2), from a HuggingFace-format
    /// directory. Pretrained encoders are frozen; each caption is encoded once before training. Default: the
    /// config's `text_encoder` (builtin).
    #[arg(long, value_name = "ENCODER", conflicts_with = "resume")]
    pub text_encoder: Option<TextEncoderChoice>,
    /// Preset used when no --config is given.
    #[arg(long, value_enum, default_value = "tiny", conflicts_with = "resume")]
    pub preset: Preset,
    /// The flags of every training run.
    #[command(flatten)]
    pub run: RunArgs,
    /// Data-parallel workers.
    #[command(flatten)]
    pub devices: DeviceArgs,
}

fn base_config(args: &TrainDiffusionArgs) -> anyhow::Result<DiffusionTrainConfig> {
    args.run.config(|| match args.preset {
        Preset::Tiny => DiffusionTrainConfig::tiny(),
        Preset::Paper => DiffusionTrainConfig::paper(),
    })
}

/// Run `m2dm train diffusion`.
pub fn run(args: TrainDiffusionArgs) -> anyhow::Result<ExitCode> {
    Ok(print_summary(train_diffusion_run(&args)?))
}

/// `m2dm train diffusion` without the printing: the summary as JSON (`null` after `--print-config`).
pub(crate) fn train_diffusion_run(args: &TrainDiffusionArgs) -> anyhow::Result<serde_json::Value> {
    let codebook_size = vq_config(&args.vq)?.model.codebook_size;
    let train_data = token_dataset(&split_tokens(&args.vq, &args.data, Split::Train)?, codebook_size)?;
    let val_data = token_dataset(&split_tokens(&args.vq, &args.data, Split::Val)?, codebook_size)?;

    let inputs = RunInputs::new("diffusion", "a diffusion run", &args.data, Some(&args.vq))?;
    let (config, run, text, priorities) = if args.run.resume {
        let run = inputs.resume(&args.out)?;
        let trained = m2dm_diffusion::train::load_run::<Backend>(&args.out, &backend::device())
            .with_context(|| format!("cannot resume {}", args.out.display()))?;
        (trained.config.clone(), run, trained.conditioning(), trained.priorities)
    } else {
        let priorities =
            args.priority.as_deref().map(|p| m2dm_priority::Priorities::load_scores(p, codebook_size)).transpose()?;
        let mut base = base_config(args)?;
        if let Some(choice) = &args.text_encoder {
            base.text_encoder = choice.clone();
        }
        let (config, text) = diffusion_conditioning::<Backend>(base, &train_data, &backend::device())?;
        config.validate().context("invalid diffusion training config")?;
        args.devices.check(config.batch_size.min(train_data.len()))?;
        if args.run.print_config {
            println!("{}", serde_json::to_string_pretty(&config)?);
            return Ok(serde_json::Value::Null);
        }
        let run = inputs.start(&args.out, &serde_json::to_string_pretty(&config)?)?;
        m2dm_pipeline::bundle::copy_vq(&args.vq, &run)?;
        (config, run, text, priorities)
    };
    let text_encoder = match &text {
        TextConditioning::Words(vocabulary) => format!("the built-in text encoder ({} words)", vocabulary.len()),
        TextConditioning::Frozen(frozen) => format!("the frozen text encoder {}", frozen.name()),
    };
    eprintln!(
        "training the diffusion model on {} sequences ({} validation), {text_encoder}, {} codes, {} schedule, with the {} backend; run: {}",
        train_data.len(),
        val_data.len(),
        codebook_size,
        if priorities.is_some() { "per-code" } else { "uniform" },
        backend::NAME,
        args.out.display()
    );
    let mut dropouts = vec![("model.denoiser.dropout", config.model.denoiser.dropout)];
    if let TextConditioning::Words(_) = &text {
        dropouts.push(("model.text.dropout", config.model.text.dropout));
    }
    let devices = args.devices.devices(&dropouts);
    let summary = train_parallel::<TrainBackend>(
        &config,
        &run,
        &text,
        priorities.as_deref(),
        &train_data,
        Some(&val_data),
        &devices,
        &mut Bar::new(),
        None,
    )?;
    if let Some(v) = summary.validation {
        eprintln!(
            "done: {} steps ({} new) in {:.0} s; validation vlb {:.4}, aux {:.4}, x0 accuracy {:.1}%",
            summary.steps,
            summary.new_steps,
            summary.seconds,
            v.vlb,
            v.aux,
            100.0 * v.x0_accuracy
        );
    }
    Ok(serde_json::to_value(summary)?)
}
