//! The denoiser conditioned on a frozen pretrained encoder (`text_encoder = "minilm:DIR"`): the tiny
//! sentence-transformers fixture of `scripts/tiny_sentence_encoder.py` (random weights, so only its features'
//! distinctness matters). It must learn the toy captions as the built-in encoder does (`toy`), resume to the
//! same model, record and reload its encoder, and report a missing one by name.

use std::path::{Path, PathBuf};

use crate::common::{N, config, dataset, padded, toy};
use burn::backend::{Autodiff, NdArray};
use m2dm_core::run::{RunDir, Silent};
use m2dm_diffusion::model::DiffusionModel;
use m2dm_diffusion::sample::{SampleConfig, SampleRequest, sample};
use m2dm_diffusion::train::{DiffusionTrainConfig, TextConditioning, load_run, train};
use m2dm_text::{TextEncoder, TextEncoderChoice};

type B = NdArray<f32>;
type AB = Autodiff<B>;

fn encoder_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/text/minilm_tiny").canonicalize().unwrap()
}

/// The toy config conditioned on the fixture encoder, and the encoder.
fn setup(steps: u64) -> (DiffusionTrainConfig, TextConditioning) {
    let choice: TextEncoderChoice = format!("minilm:{}", encoder_dir().display()).parse().unwrap();
    let frozen = choice.load::<B>(&Default::default()).unwrap().unwrap();
    let config = config(steps).for_frozen_text(&dataset(), choice, TextEncoder::<B>::dim(&frozen));
    (config, TextConditioning::Frozen(frozen))
}

fn tmp(name: &str) -> std::path::PathBuf {
    crate::common::fresh_dir("frozen", name)
}

/// A denoiser on the fixture MiniLM's features, trained for `steps` steps in `dir`.
fn train_frozen(steps: u64, dir: &std::path::Path) {
    let device = Default::default();
    let (config, text) = setup(steps);
    assert_eq!(config.model.denoiser.text_dim, 16, "the fixture encoder's width");
    let run = RunDir::create(dir, &serde_json::to_string(&config).unwrap()).unwrap();
    train::<AB>(&config, &run, &text, None, &dataset(), Some(&dataset()), &device, &mut Silent, None).unwrap();
}

#[test]
#[ignore = "heavy (400 training steps, a minute unoptimised): scripts/test.sh --heavy runs it"]
fn a_denoiser_on_frozen_minilm_features_learns_the_toy_captions() {
    let _serial = crate::common::serial();
    let device = Default::default();
    let dir = tmp("toy");
    train_frozen(400, &dir);
    let trained = load_run::<B>(&dir, &device).unwrap();
    let schedule = trained.log_schedule(&device);
    let requests: Vec<_> = toy().iter().map(|(c, _)| SampleRequest::new(*c)).collect();
    let out = sample(
        &trained.model,
        &schedule,
        &requests,
        &SampleConfig { steps: Some(25), seed: 11, ..SampleConfig::default() },
        &device,
    )
    .unwrap();
    let (mut hits, mut total) = (0, 0);
    for ((_, want), got) in toy().iter().zip(&out) {
        let want = padded(want);
        hits += want.iter().zip(&got.ids).filter(|(a, b)| a == b).count();
        total += N;
    }
    eprintln!("{hits}/{total} positions reproduced");
    assert!(hits as f64 >= 0.9 * total as f64, "{hits}/{total} positions reproduced");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_denoiser_on_frozen_minilm_features_saves_and_reloads_its_encoder() {
    let _serial = crate::common::serial();
    let device = Default::default();
    let dir = tmp("reload");
    train_frozen(10, &dir);
    assert!(!dir.join("vocabulary.json").exists(), "a frozen encoder has no vocabulary");
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(saved["text_encoder"], format!("minilm:{}", encoder_dir().display()));

    let trained = load_run::<B>(&dir, &device).unwrap();
    assert!(matches!(trained.model, DiffusionModel::Frozen(_)));
    let schedule = trained.log_schedule(&device);
    // A caption the training never saw is encoded by the reloaded encoder.
    let unseen = sample(
        &trained.model,
        &schedule,
        &[SampleRequest::new("a figure strolls ahead")],
        &SampleConfig { steps: Some(5), ..SampleConfig::default() },
        &device,
    )
    .unwrap();
    assert_eq!(unseen[0].ids.len(), N);

    // A run whose encoder directory is gone says which encoder it needs.
    let config_path = dir.join("config.json");
    let moved =
        std::fs::read_to_string(&config_path).unwrap().replace(encoder_dir().to_str().unwrap(), "/no/such/minilm");
    std::fs::write(&config_path, moved).unwrap();
    let err = load_run::<B>(&dir, &device).unwrap_err().to_string();
    assert!(err.contains("/no/such/minilm") && err.contains("trained with the text encoder"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_frozen_run_resumes_to_the_same_model_and_refuses_other_conditioning() {
    let _serial = crate::common::serial();
    let device = Default::default();
    let data = dataset();
    let (mut config, text) = setup(12);
    config.checkpoint_every = 4;
    let whole = tmp("whole");
    let run = RunDir::create(&whole, &serde_json::to_string(&config).unwrap()).unwrap();
    train::<AB>(&config, &run, &text, None, &data, None, &device, &mut Silent, None).unwrap();
    let split = tmp("split");
    let run = RunDir::create(&split, &serde_json::to_string(&config).unwrap()).unwrap();
    train::<AB>(&config, &run, &text, None, &data, None, &device, &mut Silent, Some(5)).unwrap();
    let resumed = load_run::<B>(&split, &device).unwrap();
    assert!(matches!(resumed.conditioning(), TextConditioning::Frozen(_)));
    train::<AB>(
        &config,
        &RunDir::resume(&split).unwrap(),
        &resumed.conditioning(),
        None,
        &data,
        None,
        &device,
        &mut Silent,
        None,
    )
    .unwrap();
    assert_eq!(crate::common::predict(&whole), crate::common::predict(&split));

    // The config asks for MiniLM; built-in conditioning is refused, and the other way round.
    let other = tmp("other");
    let run = RunDir::create(&other, &serde_json::to_string(&config).unwrap()).unwrap();
    let words = TextConditioning::Words(m2dm_text::Vocabulary::build(data.captions(), 1));
    let err = train::<AB>(&config, &run, &words, None, &data, None, &device, &mut Silent, None).unwrap_err();
    assert!(err.to_string().contains("minilm:"), "{err}");
    let (builtin, _) = DiffusionTrainConfig::tiny().for_data(&data);
    let err = train::<AB>(&builtin, &run, &text, None, &data, None, &device, &mut Silent, None).unwrap_err();
    assert!(err.to_string().contains("builtin"), "{err}");
    for dir in [whole, split, other] {
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
