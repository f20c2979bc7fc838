//! The M2DM pipeline as a library, over the workspace's model crates, generic over a burn [`Backend`]: load a
//! trained run and generate motion from text ([`Generator`]), the run bundle a diffusion run carries
//! ([`bundle`]), editing and long motions by inpainting in token space ([`edit`]: regenerate a span, continue a
//! motion, compose a timeline of prompts), the data the stages read ([`data`]), the demo's plan and report ([`demo`]) and the ablation's ([`ablation`]), the folder a generation writes ([`folder`]), setting up a training run ([`training`]), the priority assessment of a
//! VQ-VAE's codes ([`assess`]), and the evaluation protocol of the paper's §4.1 ([`protocol`]). Nothing here prints or picks a backend; the `m2dm` command line is built on it.
//!
//! ```no_run
//! use burn::backend::NdArray;
//! use m2dm_diffusion::sample::SampleConfig;
//! use m2dm_pipeline::{Generator, bundle};
//!
//! # fn main() -> m2dm_pipeline::Result<()> {
//! let device = Default::default();
//! let generator = Generator::<NdArray>::load(&bundle::model_dir(None)?, &device)?;
//! let config = SampleConfig { steps: Some(25), seed: 7, ..SampleConfig::default() };
//! let motion = generator.generate("a person walks forward", Some(80), &config)?;
//! println!("{} frames of {} joints", motion.frames(), motion.joints.joints);
//! # Ok(())
//! # }
//! ```
//!
//! [`Backend`]: burn::tensor::backend::Backend

pub mod ablation;
pub mod assess;
pub mod bundle;
pub mod data;
pub mod demo;
pub mod edit;
pub mod error;
pub mod folder;
pub mod generator;
pub mod protocol;
pub mod training;

pub use edit::{
    Composed, Segment, Span, TimelineSegment, continued_captions, edited_captions, parse_length, parse_segment,
    read_timeline,
};
pub use error::{Error, Result};
pub use generator::{Generator, Motion};
pub use m2dm_diffusion::sample::SampleConfig;
pub use protocol::{EvalOptions, Report, evaluate};
