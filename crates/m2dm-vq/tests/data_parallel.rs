//! Data-parallel VQ-VAE training (`train_parallel`): two workers with half the batch each train the model that one
//! worker trains at the whole batch, to float rounding, with code restarts drawn from the whole batch; only worker
//! 0 writes the run; and an interrupted two-worker run resumes to the uninterrupted one.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use burn::backend::{Autodiff, NdArray};
use burn::tensor::{Tensor, TensorData};
use common::dataset;
use m2dm_core::run::{RunDir, Silent};
use m2dm_vq::train::{DeadCodeRestart, TrainedVq, VqTrainConfig, load_run, train_parallel};

type B = Autodiff<NdArray<f32>>;

/// The micro config with code restarts every 2 steps, so that the gathered latents are used.
fn config() -> VqTrainConfig {
    VqTrainConfig { dead_code_restart: Some(DeadCodeRestart { every: 2 }), ..common::config() }
}

/// The codebook and the reconstruction of a fixed batch: what the weights decide.
fn outputs(vq: &TrainedVq<NdArray<f32>>) -> (Vec<f32>, Vec<f32>) {
    let device = Default::default();
    let values: Vec<f32> = (0..2 * 16 * 263).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
    let x = Tensor::<NdArray<f32>, 3>::from_data(TensorData::new(values, [2, 16, 263]), &device);
    let out = vq.model.forward(x, &[16, 12]).unwrap();
    let floats = |t: Tensor<NdArray<f32>, 2>| t.into_data().iter::<f32>().collect::<Vec<_>>();
    (floats(vq.model.codebook()), out.reconstruction.into_data().iter::<f32>().collect())
}

fn max_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn log(run: &RunDir) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(run.path().join("log.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn two_workers_at_half_the_batch_train_the_model_of_one_at_the_whole() {
    let _serial = common::serial();
    let (train_data, val_data) = (dataset(0..8), dataset(8..10));
    let tmp = tempfile::tempdir().unwrap();
    let config = config();
    let json = serde_json::to_string(&config).unwrap();
    let device = Default::default();
    let train = |name: &str, workers: usize, stop_after: Option<u64>| {
        let dir = tmp.path().join(name);
        let run = if dir.exists() { RunDir::resume(&dir).unwrap() } else { RunDir::create(&dir, &json).unwrap() };
        let devices = vec![device; workers];
        train_parallel::<B>(&config, &run, &train_data, &val_data, &devices, &mut Silent, stop_after).unwrap();
        run
    };
    let one = train("one", 1, None);
    let two = train("two", 2, None);
    let (one_log, two_log) = (log(&one), log(&two));
    assert!(
        two_log.iter().any(|l| l["kind"] == "dead_code_restart"),
        "no code restart happened, so the gathered latents were never used"
    );
    let kinds = |log: &[serde_json::Value]| log.iter().map(|l| l["kind"].clone()).collect::<Vec<_>>();
    assert_eq!(kinds(&one_log), kinds(&two_log), "worker 0 alone logs, the same lines as one worker");
    // The losses of the whole batch, summed from the workers' shares.
    for (one, two) in one_log.iter().zip(&two_log).filter(|(a, _)| a["kind"] == "train") {
        for key in ["total", "reconstruction", "commitment", "codes_used", "perplexity"] {
            let (a, b) = (one[key].as_f64().unwrap(), two[key].as_f64().unwrap());
            assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "step {}: {key} {a} vs {b}", one["step"]);
        }
    }
    let (a, b) = (load_run::<NdArray<f32>>(one.path(), &device).unwrap(), load_run(two.path(), &device).unwrap());
    let ((codes_a, rec_a), (codes_b, rec_b)) = (outputs(&a), outputs(&b));
    eprintln!(
        "one worker vs two: codebooks within {:e}, reconstructions within {:e}",
        max_difference(&codes_a, &codes_b),
        max_difference(&rec_a, &rec_b)
    );
    // Seen: 1.2e-7 and 9.7e-8, the rounding of f32 sums in another order. Adam divides by the gradient's size, so
    // that rounding can grow with the steps; 1e-5 leaves room for it and none for a wrong share or a lost row.
    assert!(max_difference(&codes_a, &codes_b) < 1e-5, "codebooks differ by {}", max_difference(&codes_a, &codes_b));
    assert!(max_difference(&rec_a, &rec_b) < 1e-5, "reconstructions differ by {}", max_difference(&rec_a, &rec_b));
    // The two-worker model is not one worker's model at half the batch.
    let half = VqTrainConfig { batch_size: 2, ..config.clone() };
    let half_json = serde_json::to_string(&half).unwrap();
    let half_run = RunDir::create(&tmp.path().join("half"), &half_json).unwrap();
    train_parallel::<B>(&half, &half_run, &train_data, &val_data, &[device], &mut Silent, None).unwrap();
    let (codes_half, _) = outputs(&load_run(half_run.path(), &device).unwrap());
    assert!(max_difference(&codes_a, &codes_half) > 1e-3, "the batch size does not matter, the test proves nothing");

    // Interrupted after 3 steps (a checkpoint) and resumed: the same model as the uninterrupted two-worker run.
    train("resumed", 2, Some(3));
    let resumed = train("resumed", 2, None);
    let (codes_r, rec_r) = outputs(&load_run(resumed.path(), &device).unwrap());
    assert_eq!((codes_r, rec_r), (codes_b, rec_b), "a resumed two-worker run differs from an uninterrupted one");
}

#[test]
fn a_batch_that_does_not_split_evenly_is_refused_before_training() {
    let _serial = common::serial();
    let (train_data, val_data) = (dataset(0..8), dataset(8..10));
    let tmp = tempfile::tempdir().unwrap();
    let config = config();
    let run = RunDir::create(&tmp.path().join("run"), &serde_json::to_string(&config).unwrap()).unwrap();
    let devices = vec![Default::default(); 3];
    let err = train_parallel::<B>(&config, &run, &train_data, &val_data, &devices, &mut Silent, None).unwrap_err();
    assert!(err.to_string().contains("batch_size") && err.to_string().contains("3 workers"), "{err}");
    assert!(!run.path().join("log.jsonl").exists() || log(&run).is_empty());
}
