//! Helpers shared by the integration tests in `tests/`.
//!
//! - [`cli`]: run the `m2dm` binary, read its output, find fixtures.
//! - [`micro`]: micro VQ-VAE and diffusion configs and runs for the CLI tests.
//! - [`gltf_pose`]: load a GLB with gltf-rs and pose it.
//! - [`equivalence`]: run one module with the same weights on ndarray and on wgpu and compare.
//! - [`studio`]: `m2dm serve` as a child process, and an HTTP client for it.
//! - [`webdriver`]: a WebDriver client for chromedriver and headless Chromium.

#![allow(dead_code, unused_imports, unused_macros)]

pub mod cli;
pub mod equivalence;
pub mod gltf_pose;
pub mod micro;
pub mod studio;
pub mod webdriver;
