//! The toy task shared by `toy` and `frozen_text`: three captions, each with a fixed token sequence, and the tiny
//! training config that learns them.
#![allow(dead_code)]

use std::sync::{Mutex, MutexGuard};

use burn::backend::NdArray;
use burn::tensor::{Bool, Int, Tensor, TensorData};
use m2dm_diffusion::data::{TokenDataset, TokenExample};
use m2dm_diffusion::model::Denoise;
use m2dm_diffusion::train::{DiffusionTrainConfig, load_run};

/// Codebook size of the toy.
pub const CODES: usize = 16;
/// Sequence length of the toy.
pub const N: usize = 12;

/// The captions and their token sequences.
pub fn toy() -> Vec<(&'static str, Vec<u32>)> {
    vec![
        ("a person walks forward", vec![1, 2, 3, 4, 5, 6, 7, 8]),
        ("someone jumps up and down", vec![9, 9, 10, 11, 10, 11]),
        ("a man waves his right hand", vec![12, 13, 14, 15, 14, 13, 12, 0, 1, 2]),
    ]
}

/// The toy four times over.
pub fn dataset() -> TokenDataset {
    let items = (0..4)
        .flat_map(|_| toy())
        .map(|(caption, tokens)| TokenExample { tokens, captions: vec![caption.to_owned()] })
        .collect();
    TokenDataset::new(CODES, items).unwrap()
}

/// The tiny config for the toy, with `steps` steps (sizes from the data not yet filled in).
pub fn config(steps: u64) -> DiffusionTrainConfig {
    let mut config = DiffusionTrainConfig::tiny();
    config.model.denoiser.max_tokens = N;
    config.batch_size = 12;
    config.steps = steps;
    config.warmup_steps = 20;
    config.log_every = 50;
    config.val_every = 1000;
    config.checkpoint_every = 1000;
    config.seed = 3;
    config
}

/// `tokens` padded with `[PAD]` to `N`.
pub fn padded(tokens: &[u32]) -> Vec<u32> {
    let mut ids = tokens.to_vec();
    ids.resize(N, CODES as u32);
    ids
}

/// The ndarray backend's RNG is global: tests that train take turns, so that a seed means the same weights.
static SERIAL: Mutex<()> = Mutex::new(());

/// Holds the training turn until dropped (a test that panicked while holding it does not block the rest).
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A directory under the system's temporary one, named by `group`, `name` and the process, removed if a
/// previous run left it behind.
pub fn fresh_dir(group: &str, name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("m2dm-{group}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The model of the run in `dir`'s `log p(x0 | x_t)` for one fixed noisy sequence at step 40 and the caption "a man
/// waves his right hand": what its weights decide (run files differ in burn's random parameter ids).
pub fn predict(dir: &std::path::Path) -> Vec<f32> {
    type B = NdArray<f32>;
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
