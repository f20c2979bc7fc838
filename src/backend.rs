//! The one place where m2dm picks a burn backend, by cargo feature.
//!
//! - `wgpu`: `burn::backend::Wgpu` (Vulkan, Metal, DX12 or OpenGL; lavapipe on CPU-only Linux).
//! - `ndarray` (default): `burn::backend::NdArray` on the CPU.
//!
//! When both are enabled, wgpu wins. Library crates never name a backend; everything generic in
//! them is monomorphised here.

#[cfg(feature = "wgpu")]
mod selected {
    /// The inference backend.
    pub type Backend = burn::backend::Wgpu;
    /// Human-readable backend name.
    pub const NAME: &str = "wgpu";
}

#[cfg(all(feature = "ndarray", not(feature = "wgpu")))]
mod selected {
    /// The inference backend.
    pub type Backend = burn::backend::NdArray<f32>;
    /// Human-readable backend name.
    pub const NAME: &str = "ndarray";
}

#[cfg(not(any(feature = "ndarray", feature = "wgpu")))]
compile_error!("m2dm needs a backend: enable the `ndarray` (default) or `wgpu` feature");

pub use selected::{Backend, NAME};

/// The training backend: [`Backend`] with automatic differentiation.
pub type TrainBackend = burn::backend::Autodiff<Backend>;

/// The environment variables that set how many threads the CPU backend computes on: rayon's pool (burn-ndarray's
/// elementwise kernels and batched products), matrixmultiply's GEMM, and OpenBLAS's (with the `openblas` feature).
pub const THREAD_VARIABLES: [&str; 3] = ["RAYON_NUM_THREADS", "MATMUL_NUM_THREADS", "OPENBLAS_NUM_THREADS"];

/// Runs `work` on a worker of a rayon pool (as many threads as cores, or `RAYON_NUM_THREADS`), and returns what it
/// returns.
///
/// burn-ndarray's parallel kernels open a `rayon::scope` per operation. From a thread outside any pool, each of
/// those hands its closure to a pool thread and blocks until it is done: two context switches per tensor
/// operation, which made sampling with the paper's denoiser about 20% slower than on one thread. From a worker,
/// the scope runs in place and only the parallel parts are shared out.
///
/// # Errors
///
/// The pool cannot be built (no threads can be started).
pub fn run_in_compute_pool<R: Send>(work: impl FnOnce() -> R + Send) -> anyhow::Result<R> {
    // The main thread's stack size: the work moves from the main thread to a pool thread.
    let pool = rayon::ThreadPoolBuilder::new()
        .stack_size(8 << 20)
        .thread_name(|i| format!("m2dm-compute-{i}"))
        .build()
        .map_err(|e| anyhow::anyhow!("cannot start the compute threads: {e}"))?;
    Ok(pool.install(work))
}

/// The default device of [`Backend`].
pub fn device() -> burn::tensor::Device<Backend> {
    Default::default()
}
