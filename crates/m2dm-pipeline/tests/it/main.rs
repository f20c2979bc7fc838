//! The pipeline's integration tests, one binary (each binary re-instantiates burn's kernels and the models).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod edit;
mod seams;
