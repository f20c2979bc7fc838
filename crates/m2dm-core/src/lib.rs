//! m2dm-core: the motion representation, kinematics, datasets and file formats shared by every
//! m2dm crate.
//!
//! - [`layout`]: the HumanML3D (263-d) and KIT-ML (251-d) feature layouts, with named slices.
//! - [`skeleton`]: the t2m and KIT kinematic chains and the t2m target skeleton.
//! - [`quat`]: quaternion helpers with HumanML3D's conventions.
//! - [`kinematics`]: `recover_from_ric`, forward and inverse kinematics on plain arrays;
//!   [`kinematics_tensor`]: `recover_from_ric` on batched burn tensors.
//! - [`features`]: features from joint positions (HumanML3D's `process_file`).
//! - [`normalize`]: Mean/Std statistics in HumanML3D's convention.
//! - [`npy`]: `.npy` I/O with errors that name the file, atomic writes.
//! - [`dataset`]: the HumanML3D/KIT directory layout: loading, batching, validation.
//! - [`synth`]: the synthetic dataset, the embedded default of the whole project.
//! - [`run`]: training run directories (manifest, lock, resume checks), checkpoints, the JSONL log, warm-up,
//!   progress.
//! - [`fingerprint`]: content fingerprints of the files a run depends on.
//! - [`tokens`]: the token files that `m2dm tokenize` writes and the later stages read.
//! - [`nn`]: burn layers applied in fewer, larger operations (the transformer encoder every model uses).
//! - [`timing`]: summaries of repeated timings for the benchmarks.
//!
//! Nothing here picks a burn backend; tensor code is generic over `B: Backend`.

pub mod array;
pub mod dataset;
pub mod error;
pub mod features;
pub mod fingerprint;
pub mod kinematics;
pub mod kinematics_tensor;
pub mod layout;
pub mod nn;
pub mod normalize;
pub mod npy;
pub mod ops;
pub mod optim;
pub mod quat;
pub mod run;
pub mod skeleton;
pub mod synth;
pub mod timing;
pub mod tokens;

pub use array::{F32Array, Features, Joints};
pub use error::{Error, NpyProblem, Result};
pub use layout::{DatasetKind, MotionLayout};
pub use skeleton::Skeleton;
