//! The pipeline's integration tests, one binary (each binary re-instantiates burn's kernels and the models).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod batch;
mod edit;
mod seams;

use std::path::Path;
use std::sync::OnceLock;

use burn::backend::NdArray;
use m2dm_pipeline::Generator;

/// The shipped model (`models/default`), loaded once for every test of the binary.
fn shipped() -> &'static Generator<NdArray<f32>> {
    static GENERATOR: OnceLock<Generator<NdArray<f32>>> = OnceLock::new();
    GENERATOR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default");
        Generator::load(&dir, &Default::default()).expect("the shipped model loads")
    })
}
