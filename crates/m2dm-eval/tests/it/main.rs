//! m2dm-eval's integration tests, in one binary: each test file linked separately re-instantiated burn's ndarray
//! and autodiff kernels and the evaluator (about a minute of compiling each on 2 cores).
//!
//! - [`evaluator_import`]: the published evaluator and GloVe files, against PyTorch's embeddings;
//! - [`evaluator_train`]: training, resumption and reloading of the evaluator;
//! - [`reference`]: the metrics against reference values of the published evaluation code.
#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

use std::sync::{Mutex, MutexGuard};

mod evaluator_import;
mod evaluator_train;
mod reference;

/// The ndarray backend's RNG (initialisation, dropout) is global: tests that build models take turns, so that a
/// seed means the same weights.
static BACKEND_RNG: Mutex<()> = Mutex::new(());

/// Holds the turn until dropped (a test that panicked while holding it does not block the rest).
fn backend_rng() -> MutexGuard<'static, ()> {
    BACKEND_RNG.lock().unwrap_or_else(|e| e.into_inner())
}
