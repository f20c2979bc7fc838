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

/// A device of [`Backend`].
pub type Device = burn::tensor::Device<Backend>;

/// The default device of [`Backend`].
pub fn device() -> Device {
    Default::default()
}

/// The workers' devices of a data-parallel run (`--devices`): a count of workers on the default device, or a list
/// of GPU indices (wgpu's discrete GPUs, one worker each).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeviceSpec {
    /// This many workers on the default device.
    Count(usize),
    /// One worker on each of these GPUs.
    Gpus(Vec<usize>),
}

impl DeviceSpec {
    /// How many workers.
    pub fn workers(&self) -> usize {
        match self {
            DeviceSpec::Count(n) => *n,
            DeviceSpec::Gpus(gpus) => gpus.len(),
        }
    }

    /// The device of each worker.
    pub fn devices(&self) -> Vec<Device> {
        match self {
            DeviceSpec::Count(n) => vec![device(); *n],
            #[cfg(feature = "wgpu")]
            DeviceSpec::Gpus(gpus) => gpus.iter().map(|&i| burn::backend::wgpu::WgpuDevice::DiscreteGpu(i)).collect(),
            #[cfg(not(feature = "wgpu"))]
            DeviceSpec::Gpus(_) => unreachable!("a GPU list is refused when parsed without wgpu"),
        }
    }
}

impl std::str::FromStr for DeviceSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if !s.contains(',') {
            return match s.parse::<usize>() {
                Ok(0) => Err("no worker: give at least 1".into()),
                Ok(n) => Ok(DeviceSpec::Count(n)),
                Err(_) => Err(format!("'{s}' is neither a count of workers nor a list of GPU indices (0,1)")),
            };
        }
        if !cfg!(feature = "wgpu") {
            return Err(format!(
                "'{s}' names GPUs, but this m2dm runs on the {NAME} backend: give a count of workers, or build with \
                 --features wgpu"
            ));
        }
        let gpus = s
            .split(',')
            .map(|g| g.trim().parse::<usize>().map_err(|_| format!("'{g}' in '{s}' is not a GPU index")))
            .collect::<Result<Vec<_>, _>>()?;
        let mut sorted = gpus.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != gpus.len() {
            return Err(format!("'{s}' names a GPU twice: give a count for several workers on one device"));
        }
        Ok(DeviceSpec::Gpus(gpus))
    }
}
