//! The sampling flags that `m2dm generate` and `m2dm eval` share.

use clap::Args;
use m2dm_pipeline::SampleConfig;

/// How the reverse process samples, flattened into a command's arguments.
#[derive(Clone, Debug, Args)]
pub struct SamplingArgs {
    /// Reverse diffusion steps (1..=T; fewer is faster). Default: all T.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Classifier-free guidance scale (1: none).
    #[arg(long, default_value_t = 1.0)]
    pub guidance: f32,
    /// Keep the top-r probability mass of each prediction (1: all).
    #[arg(long, default_value_t = 1.0)]
    pub truncation: f32,
    /// Sampling temperature.
    #[arg(long, default_value_t = 1.0)]
    pub temperature: f32,
}

impl SamplingArgs {
    /// The sampler's settings with `seed`.
    pub fn config(&self, seed: u64) -> SampleConfig {
        SampleConfig {
            steps: self.steps,
            guidance: self.guidance,
            truncation: self.truncation,
            temperature: self.temperature,
            seed,
        }
    }
}
