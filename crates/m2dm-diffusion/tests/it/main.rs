//! m2dm-diffusion's integration tests, in one binary: every test file linked separately re-instantiated burn's
//! ndarray and autodiff kernels and the training loop (about two minutes of compiling each on 2 cores).
//!
//! - [`posterior`]: the tensor posterior and forward marginal against brute force, and against VQ-Diffusion;
//! - [`toy`]: a tiny model learns three captions; resumption and the sampler's contracts;
//! - [`frozen_text`]: the same on a frozen pretrained encoder's features;
//! - [`data_parallel`]: several workers train the model one worker trains.
#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;
mod data_parallel;
mod frozen_text;
mod posterior;
mod toy;
