//! Data-parallel denoiser training (`train_parallel`): two and three workers, each with its rows of every batch,
//! train the model one worker trains at the whole batch, to float rounding; worker 0 alone writes the run; and an
//! interrupted two-worker run resumes to the uninterrupted one.

use crate::common::{N, config, dataset};
use burn::backend::{Autodiff, NdArray};
use burn::tensor::{Bool, Int, Tensor, TensorData};
use m2dm_core::run::{RunDir, Silent};
use m2dm_diffusion::model::Denoise;
use m2dm_diffusion::train::{TextConditioning, load_run, train_parallel};

type B = NdArray<f32>;
type AB = Autodiff<B>;

/// The model's `log p(x0 | x_t)` for a fixed input: what the weights decide.
fn predict(dir: &std::path::Path) -> Vec<f32> {
    let device = Default::default();
    let trained = load_run::<B>(dir, &device).unwrap();
    let x_t = Tensor::<B, 2, Int>::from_data(
        TensorData::new(vec![17i64, 3, 16, 5, 17, 17, 1, 2, 9, 9, 16, 16], [1, N]),
        &device,
    );
    let t = Tensor::<B, 1, Int>::from_data(TensorData::new(vec![40i64], [1]), &device);
    let text = trained.model.encode_text(&["a man waves his right hand"], &device).unwrap();
    let drop = Tensor::<B, 1, Bool>::from_data(TensorData::new(vec![false], [1]), &device);
    trained.model.log_x0(x_t, t, &text, drop).into_data().to_vec::<f32>().unwrap()
}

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
