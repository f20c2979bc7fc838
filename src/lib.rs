//! m2dm: text to human motion with priority-centric discrete diffusion (M2DM, Kong et al.,
//! ICCV 2023).
//!
//! This package is the `m2dm` command line: argument parsing, printing and backend selection over the workspace
//! crates:
//! - [`m2dm_core`]: motion layouts, kinematics, datasets, `.npy` I/O;
//! - [`m2dm_vq`]: the transformer VQ-VAE tokenizer;
//! - [`m2dm_diffusion`]: mask-and-replace discrete diffusion;
//! - [`m2dm_priority`]: static and dynamic priority assessment;
//! - [`m2dm_eval`]: metrics and the evaluator;
//! - [`m2dm_pipeline`]: the pipeline as a library (generation, the evaluation protocol);
//! - [`m2dm_motion_io`]: BVH import and export, GIF previews, plots.
//!
//! [`backend`] is the only place a burn backend is chosen.

pub mod backend;
pub mod cli;
pub mod progress;
