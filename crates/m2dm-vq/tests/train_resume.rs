//! The VQ training loop on a few synthetic clips: it writes its run directory, a resumed run
//! gives the same model as an uninterrupted one, and tokens cover every item.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use burn::backend::{Autodiff, NdArray};
use common::{config, dataset};
use m2dm_core::run::{RunDir, Silent};
use m2dm_vq::train::{DeadCodeRestart, VqTrainConfig, load_run, tokenize, train};

type B = Autodiff<NdArray<f32>>;

/// With dead-code restarts on, the trainer's own RNG and usage counters must survive the
/// checkpoint too.
#[test]
fn resuming_with_dead_code_restarts_gives_the_same_model() {
    let _serial = common::serial();
    let train_data = dataset(0..8);
    let val_data = dataset(8..10);
    let device = Default::default();
    let tmp = std::env::temp_dir().join(format!("m2dm-vq-resume-restart-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let config = VqTrainConfig { dead_code_restart: Some(DeadCodeRestart { every: 2 }), ..config() };
    let json = serde_json::to_string(&config).unwrap();
    let straight = RunDir::create(&tmp.join("straight"), &json).unwrap();
    train::<B>(&config, &straight, &train_data, &val_data, &device, &mut Silent, None).unwrap();
    let resumed = RunDir::create(&tmp.join("resumed"), &json).unwrap();
    train::<B>(&config, &resumed, &train_data, &val_data, &device, &mut Silent, Some(3)).unwrap();
    train::<B>(&config, &resumed, &train_data, &val_data, &device, &mut Silent, None).unwrap();
    let log = std::fs::read_to_string(straight.path().join("log.jsonl")).unwrap();
    assert!(log.contains("dead_code_restart"), "no restart happened, the test would prove nothing");
    let a = load_run::<NdArray<f32>>(straight.path(), &device).unwrap();
    let b = load_run::<NdArray<f32>>(resumed.path(), &device).unwrap();
    assert_eq!(a.model.codebook().into_data(), b.model.codebook().into_data());
    std::fs::remove_dir_all(&tmp).unwrap();
}

#[test]
fn resuming_gives_the_same_model_as_an_uninterrupted_run() {
    let _serial = common::serial();
    let train_data = dataset(0..8);
    let val_data = dataset(8..10);
    let device = Default::default();
    let tmp = std::env::temp_dir().join(format!("m2dm-vq-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let json = serde_json::to_string(&config()).unwrap();

    let straight = RunDir::create(&tmp.join("straight"), &json).unwrap();
    let s = train::<B>(&config(), &straight, &train_data, &val_data, &device, &mut Silent, None).unwrap();
    assert_eq!((s.steps, s.new_steps), (6, 6));

    let resumed = RunDir::create(&tmp.join("resumed"), &json).unwrap();
    let first = train::<B>(&config(), &resumed, &train_data, &val_data, &device, &mut Silent, Some(3)).unwrap();
    assert_eq!(first.steps, 3);
    assert!(!resumed.path().join("model.mpk").exists(), "an interrupted run has no final model");
    let again = RunDir::resume(resumed.path()).unwrap();
    let second = train::<B>(&config(), &again, &train_data, &val_data, &device, &mut Silent, None).unwrap();
    assert_eq!((second.steps, second.new_steps), (6, 3));

    // Same weights (the files differ only in burn's random parameter ids): same codebook, same
    // reconstruction of a batch, bit for bit.
    let a = load_run::<NdArray<f32>>(straight.path(), &device).unwrap();
    let b = load_run::<NdArray<f32>>(resumed.path(), &device).unwrap();
    assert_eq!(a.model.codebook().into_data(), b.model.codebook().into_data());
    let x = burn::tensor::Tensor::<NdArray<f32>, 3>::from_data(
        burn::tensor::TensorData::new(val_data.items()[0].data()[..16 * 263].to_vec(), [1, 16, 263]),
        &device,
    );
    let ra = a.model.forward(x.clone(), &[16]).unwrap().reconstruction.into_data();
    let rb = b.model.forward(x, &[16]).unwrap().reconstruction.into_data();
    assert_eq!(ra, rb, "the resumed model differs from the uninterrupted one");
    assert_eq!(s.validation, second.validation);
    // A model trained with another seed is different (the comparison can fail).
    let other_config = VqTrainConfig { seed: 1, ..config() };
    let other = RunDir::create(&tmp.join("other"), &serde_json::to_string(&other_config).unwrap()).unwrap();
    train::<B>(&other_config, &other, &train_data, &val_data, &device, &mut Silent, None).unwrap();
    let c = load_run::<NdArray<f32>>(other.path(), &device).unwrap();
    assert_ne!(a.model.codebook().into_data(), c.model.codebook().into_data());

    // The log has a line per step and per validation; the config came first.
    let log = std::fs::read_to_string(straight.path().join("log.jsonl")).unwrap();
    assert_eq!(log.lines().filter(|l| l.contains("\"kind\":\"train\"")).count(), 6);
    assert_eq!(log.lines().filter(|l| l.contains("\"kind\":\"val\"")).count(), 2);
    let saved: VqTrainConfig = straight.config().unwrap();
    assert_eq!(saved, config());

    // Tokens: every item, lengths matching its frames, ids in the codebook.
    let file = tokenize(&a, &train_data, "train", "straight", 3, &device).unwrap();
    assert_eq!(file.items.len(), train_data.len());
    file.validate(std::path::Path::new("train.jsonl")).unwrap();
    for (item, t) in train_data.items().iter().zip(&file.items) {
        assert_eq!(t.tokens.len(), item.len().min(196) / 4);
        assert_eq!(t.id, item.id);
    }
    std::fs::remove_dir_all(&tmp).unwrap();
}

/// Rows of a codebook that are not bit-equal to an earlier row.
fn distinct_rows(model: &m2dm_vq::VqVae<NdArray<f32>>) -> usize {
    let [_, d] = model.codebook().dims();
    let values: Vec<f32> = model.codebook().into_data().iter::<f32>().collect();
    values
        .chunks(d)
        .map(|r| r.iter().map(|v| v.to_bits()).collect::<Vec<u32>>())
        .collect::<std::collections::HashSet<_>>()
        .len()
}

/// The data initialisation gives every code its own latent even when the codebook is larger than one batch's
/// tokens (4 crops × 4 tokens = 16 here): from several batches, drawn without replacement, and (when the data
/// has fewer distinct latents than codes, as 8 short clips at K = 256) jittered copies. One step at a learning
/// rate too small to move a code keeps the initial codebook.
#[test]
fn the_data_initialised_codebook_has_no_duplicate_codes() {
    let _serial = common::serial();
    let train_data = dataset(0..8);
    let val_data = dataset(8..10);
    let device = Default::default();
    let tmp = std::env::temp_dir().join(format!("m2dm-vq-init-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    for k in [64, 256] {
        let mut config = VqTrainConfig { steps: 1, lr: 1e-12, warmup_steps: 0, val_every: 1, ..config() };
        config.model = config.model.with_codebook_size(k);
        let run = RunDir::create(&tmp.join(format!("k{k}")), &serde_json::to_string(&config).unwrap()).unwrap();
        train::<B>(&config, &run, &train_data, &val_data, &device, &mut Silent, None).unwrap();
        let trained = load_run::<NdArray<f32>>(run.path(), &device).unwrap();
        assert_eq!(distinct_rows(&trained.model), k, "K = {k}: duplicate codes after the data initialisation");
    }
    std::fs::remove_dir_all(&tmp).unwrap();
}
