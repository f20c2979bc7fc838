//! Data-parallel denoiser training (`train_parallel`): two and three workers, each with its rows of every batch,
//! train the model one worker trains at the whole batch, to float rounding; worker 0 alone writes the run; and an
//! interrupted two-worker run resumes to the uninterrupted one.

use crate::common::{config, dataset, predict};
use burn::backend::{Autodiff, NdArray};
use m2dm_core::run::{RunDir, Silent};
use m2dm_diffusion::train::{TextConditioning, train_parallel};

type AB = Autodiff<NdArray<f32>>;

fn max_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn train_lines(dir: &std::path::Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
    text.lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|l| l["kind"] == "train")
        .collect()
}

#[test]
fn workers_with_their_rows_of_the_batch_train_the_model_of_one_worker() {
    let _serial = crate::common::serial();
    let data = dataset();
    let (mut config, vocabulary) = config(8).for_data(&data);
    // Dropout masks are drawn per worker: without dropout the runs can be compared.
    config.model.text.dropout = 0.0;
    (config.log_every, config.checkpoint_every) = (2, 4);
    let text = TextConditioning::Words(vocabulary);
    let json = serde_json::to_string(&config).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let train = |name: &str, workers: usize, stop_after: Option<u64>| {
        let dir = tmp.path().join(name);
        let run = if dir.exists() { RunDir::resume(&dir).unwrap() } else { RunDir::create(&dir, &json).unwrap() };
        let devices = vec![Default::default(); workers];
        train_parallel::<AB>(&config, &run, &text, None, &data, Some(&data), &devices, &mut Silent, stop_after)
            .unwrap();
        dir
    };
    let one = train("one", 1, None);
    let reference = predict(&one);
    for workers in [2, 3] {
        let dir = train(&format!("{workers}"), workers, None);
        let difference = max_difference(&reference, &predict(&dir));
        eprintln!("one worker vs {workers}: log p(x0 | x_t) within {difference:e}");
        assert!(difference < 1e-5, "{workers} workers: predictions differ by {difference}");
        // Worker 0 logs the whole batch's losses, summed from the workers' shares.
        let (a, b) = (train_lines(&one), train_lines(&dir));
        assert_eq!(a.len(), b.len());
        for (a, b) in a.iter().zip(&b) {
            for key in ["loss", "vlb", "aux"] {
                let (x, y) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
                assert!((x - y).abs() <= 1e-4 * x.abs().max(1.0), "step {}: {key} {x} vs {y}", a["step"]);
            }
        }
    }
    // An interrupted two-worker run resumes to the uninterrupted one.
    train("resumed", 2, Some(5));
    let resumed = train("resumed", 2, None);
    assert_eq!(predict(&resumed), predict(&tmp.path().join("2")));

    // A batch of 12 over 5 workers does not split evenly.
    let run = RunDir::create(&tmp.path().join("five"), &json).unwrap();
    let devices = vec![Default::default(); 5];
    let err = train_parallel::<AB>(&config, &run, &text, None, &data, None, &devices, &mut Silent, None).unwrap_err();
    assert!(err.to_string().contains("batch_size = 12 must be a multiple of the 5 workers"), "{err}");
}
