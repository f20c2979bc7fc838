//! The acceptance toy: a tiny model trained on three captions, each with a fixed token sequence, must
//! reproduce those sequences from their captions in at least 90% of positions (a heavy test). Also resumption, and
//! the sampler's contracts (guidance 1, fixed length, inpainting, seeds) on a briefly trained model.

use crate::common::{CODES, N, config, dataset, padded, toy};
use burn::backend::{Autodiff, NdArray};
use m2dm_core::run::{RunDir, Silent};
use m2dm_diffusion::sample::{SampleConfig, SampleRequest, sample};
use m2dm_diffusion::train::{TextConditioning, load_run, train};

type B = NdArray<f32>;
type AB = Autodiff<B>;

fn tmp(name: &str) -> std::path::PathBuf {
    crate::common::fresh_dir("diffusion", name)
}

/// The toy model trained for `steps` steps in `dir` (logging every `log_every`), with the per-code schedule of
/// `priorities` or the uniform one, loaded back.
fn trained(
    steps: u64,
    log_every: u64,
    priorities: Option<&[f32]>,
    dir: &std::path::Path,
) -> m2dm_diffusion::train::TrainedDiffusion<B> {
    let device = Default::default();
    let data = dataset();
    let (mut config, vocabulary) = config(steps).for_data(&data);
    config.log_every = log_every;
    let text = TextConditioning::Words(vocabulary);
    let run = RunDir::create(dir, &serde_json::to_string(&config).unwrap()).unwrap();
    train::<AB>(&config, &run, &text, priorities, &data, Some(&data), &device, &mut Silent, None).unwrap();
    load_run::<B>(dir, &device).unwrap()
}

/// Priorities that spread the codes' schedules far apart: even codes 1.8 (corrupted late), odd codes 0.2
/// (early), `[PAD]` 1. The toy's code frequencies are too even for static priorities to warp much (0.91..1.17),
/// so the scores are set, as a user's PRIORITY.json may set them.
fn toy_priorities() -> Vec<f32> {
    let mut scores: Vec<f32> = (0..CODES).map(|k| if k % 2 == 0 { 1.8 } else { 0.2 }).collect();
    scores.push(1.0);
    scores
}

#[test]
#[ignore = "heavy (400 training steps, 1.5 min unoptimised): scripts/test.sh --heavy runs it"]
fn a_tiny_model_learns_three_captions() {
    learns_three_captions(None, "toy");
}

/// The same with a per-code schedule: the priority warp changes when each code is corrupted, and the exact
/// posterior must follow it for sampling to reproduce the sequences.
#[test]
#[ignore = "heavy (400 training steps, 1.5 min unoptimised): scripts/test.sh --heavy runs it"]
fn a_tiny_model_with_a_per_code_schedule_learns_three_captions() {
    learns_three_captions(Some(&toy_priorities()), "toy-per-code");
}

fn learns_three_captions(priorities: Option<&[f32]>, name: &str) {
    let _serial = crate::common::serial();
    let device = Default::default();
    let dir = tmp(name);
    let trained = trained(400, 50, priorities, &dir);
    assert_eq!(trained.priorities.as_deref(), priorities, "the run keeps its priorities");
    let schedule = trained.log_schedule(&device);

    // Reproduction, with the full chain and with a fast 25-step one.
    for steps in [None, Some(25)] {
        let requests: Vec<_> = toy().iter().map(|(c, _)| SampleRequest::new(*c)).collect();
        let sample_config = SampleConfig { steps, seed: 11, ..SampleConfig::default() };
        let out = sample(&trained.model, &schedule, &requests, &sample_config, &device).unwrap();
        let (mut hits, mut total) = (0, 0);
        for ((_, want), got) in toy().iter().zip(&out) {
            let want = padded(want);
            hits += want.iter().zip(&got.ids).filter(|(a, b)| a == b).count();
            total += N;
        }
        let share = hits as f64 / total as f64;
        eprintln!("steps {steps:?}: {hits}/{total} positions reproduced");
        assert!(share >= 0.9, "steps {steps:?}: {hits}/{total} positions reproduced");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The short version of the tests above: in 30 steps the training loss falls. And what the sampler promises holds
/// for any weights and schedule, so this briefly trained model shows it.
#[test]
fn training_starts_to_learn_and_the_sampler_keeps_its_contracts() {
    let _serial = crate::common::serial();
    let device = Default::default();
    let dir = tmp("contracts");
    // The per-code schedule, so that the default tests train and sample with one (the heavy ones do both).
    let trained = trained(30, 1, Some(&toy_priorities()), &dir);
    let log = std::fs::read_to_string(dir.join(m2dm_core::run::LOG_FILE)).unwrap();
    let losses: Vec<f64> = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "train")
        .filter_map(|v| v["loss"].as_f64())
        .collect();
    assert_eq!(losses.len(), 30, "{log}");
    let mean = |l: &[f64]| l.iter().sum::<f64>() / l.len() as f64;
    let (first, last) = (mean(&losses[..5]), mean(&losses[25..]));
    assert!(last < 0.9 * first, "the training loss went from {first:.3} to {last:.3} in 30 steps");
    let schedule = trained.log_schedule(&device);
    let request = SampleRequest::new("a person walks forward");
    // A seed gives the same tokens; another seed may not, but the call is deterministic.
    let base = SampleConfig { steps: Some(10), seed: 5, ..SampleConfig::default() };
    let a = sample(&trained.model, &schedule, std::slice::from_ref(&request), &base, &device).unwrap();
    let b = sample(&trained.model, &schedule, std::slice::from_ref(&request), &base, &device).unwrap();
    assert_eq!(a, b);

    // A fixed length is exact: [PAD] from the length on, none before.
    for length in [3, 8, N] {
        let request = SampleRequest { length: Some(length), ..request.clone() };
        let out = sample(&trained.model, &schedule, &[request], &base, &device).unwrap();
        assert_eq!(out[0].tokens.len(), length, "{:?}", out[0].ids);
        assert!(out[0].ids[length..].iter().all(|&id| id as usize == CODES));
    }

    // Inpainting: held positions come back untouched, even with ids the caption never had.
    let known = vec![(0, 15), (1, 15), (5, 0)];
    let request = SampleRequest { known: known.clone(), ..request.clone() };
    let out = sample(&trained.model, &schedule, &[request], &base, &device).unwrap();
    for (pos, id) in known {
        assert_eq!(out[0].ids[pos], id);
    }

    // Bad requests are errors, not panics.
    let bad = SampleRequest { length: Some(N + 1), ..SampleRequest::new("a walk") };
    assert!(sample(&trained.model, &schedule, &[bad], &base, &device).is_err());
    let bad = SampleRequest::new("   ");
    assert!(sample(&trained.model, &schedule, &[bad], &base, &device).is_err());
    let bad_config = SampleConfig { steps: Some(0), ..base.clone() };
    assert!(sample(&trained.model, &schedule, &[SampleRequest::new("a walk")], &bad_config, &device).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resuming_gives_the_same_model_as_an_uninterrupted_run() {
    let _serial = crate::common::serial();
    let device = Default::default();
    let data = dataset();
    let (mut config, vocabulary) = config(12).for_data(&data);
    let text = TextConditioning::Words(vocabulary);
    config.checkpoint_every = 4;
    let whole = tmp("whole");
    let run = RunDir::create(&whole, &serde_json::to_string(&config).unwrap()).unwrap();
    train::<AB>(&config, &run, &text, None, &data, None, &device, &mut Silent, None).unwrap();
    let split = tmp("split");
    let run = RunDir::create(&split, &serde_json::to_string(&config).unwrap()).unwrap();
    train::<AB>(&config, &run, &text, None, &data, None, &device, &mut Silent, Some(5)).unwrap();
    assert!(!split.join("model.mpk").exists(), "an interrupted run has no final model");
    train::<AB>(&config, &RunDir::resume(&split).unwrap(), &text, None, &data, None, &device, &mut Silent, None)
        .unwrap();
    // Same weights (the files differ only in burn's random parameter ids): the same predictions.
    assert_eq!(crate::common::predict(&whole), crate::common::predict(&split));
    std::fs::remove_dir_all(&whole).unwrap();
    std::fs::remove_dir_all(&split).unwrap();
}
