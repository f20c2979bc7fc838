//! Data-parallel training: several workers, each with a replica of the model on a device of its own and its own
//! rows of every batch, whose gradients are summed before every optimiser step. The exchange is burn's own
//! collective operations (`burn-collective`, all-reduce), compiled in with this crate's `collective` feature.
//!
//! What makes N workers train the model that one worker trains at the whole batch:
//! - everything random in a step (the items, crops, diffusion steps, noise, captions) is drawn for the whole
//!   batch from the step's seed, as one worker draws it, and each worker takes its [`Shard::rows`];
//! - each worker's loss is its share of the whole batch's loss (its rows' mean times their part of the batch), so
//!   the sum of the workers' gradients ([`Collective::sum_gradients`]) is the gradient of the whole batch;
//! - every replica starts from the same weights, with the same parameter ids (the all-reduce pairs gradients by
//!   id), and takes the same optimiser step from the same summed gradients, so the replicas stay equal;
//! - worker 0, the leader, alone writes the log, the checkpoints and the final model
//!   ([`train_loop`](super::train_loop)).
//!
//! The sums are in a different order than one worker's, so the models agree to float rounding, not to the bit.

use std::ops::Range;

use burn::optim::GradientsParams;
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::{Tensor, TensorData};

use super::{BadField, Progress};
use crate::error::{Error, Result};

/// Where one worker stands among the workers of a run: its rank and how many there are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    rank: usize,
    workers: usize,
}

impl Shard {
    /// The only worker of a run that is not data-parallel.
    pub const SOLO: Shard = Shard { rank: 0, workers: 1 };

    /// Worker `rank` of `workers`.
    ///
    /// # Errors
    ///
    /// No worker, or a rank that is not below the count.
    pub fn new(rank: usize, workers: usize) -> Result<Shard> {
        if workers == 0 || rank >= workers {
            return Err(Error::Collective(format!("worker {rank} of {workers} does not exist")));
        }
        Ok(Shard { rank, workers })
    }

    /// This worker's rank, from 0.
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// How many workers the run has.
    pub fn workers(&self) -> usize {
        self.workers
    }

    /// Whether this worker writes the run's files (rank 0).
    pub fn is_leader(&self) -> bool {
        self.rank == 0
    }

    /// The rows of a batch of `batch` items this worker takes: the `rank`-th of `workers` contiguous parts, equal
    /// when [`check_batch`](Self::check_batch) holds.
    pub fn rows(&self, batch: usize) -> Range<usize> {
        self.rank * batch / self.workers..(self.rank + 1) * batch / self.workers
    }

    /// That a batch of `batch` items splits into equal parts, one per worker (`field` names the batch size).
    ///
    /// # Errors
    ///
    /// The field, when it is not a multiple of the workers.
    pub fn check_batch(&self, field: &'static str, batch: usize) -> std::result::Result<(), BadField> {
        if batch.is_multiple_of(self.workers) {
            Ok(())
        } else {
            let workers = self.workers;
            Err(BadField { field, reason: format!("= {batch} must be a multiple of the {workers} workers") })
        }
    }
}

/// What the workers of a run share: the gradients of every step, and sums of figures.
///
/// Every worker calls the same operations in the same order, or they wait for each other forever.
pub trait Collective<B: AutodiffBackend> {
    /// This worker's place in the run.
    fn shard(&self) -> Shard;

    /// The sum over the workers of their gradients, each worker's parameters paired by id.
    ///
    /// # Errors
    ///
    /// The exchange failed (a worker is gone).
    fn sum_gradients(&self, grads: GradientsParams) -> Result<GradientsParams>;

    /// The elementwise sum over the workers of a tensor each gives in the same shape.
    ///
    /// # Errors
    ///
    /// The exchange failed (a worker is gone).
    fn sum(&self, values: Tensor<B::InnerBackend, 1>) -> Result<Tensor<B::InnerBackend, 1>>;

    /// [`sum`](Self::sum) of a few numbers (figures, counts), in `f32` on `device`.
    ///
    /// # Errors
    ///
    /// The exchange failed (a worker is gone).
    fn sum_values(&self, values: &[f64], device: &B::Device) -> Result<Vec<f64>> {
        if self.shard().workers == 1 {
            return Ok(values.to_vec());
        }
        let data = TensorData::new(values.iter().map(|&v| v as f32).collect::<Vec<f32>>(), [values.len()]);
        let summed = self.sum(Tensor::from_data(data, device))?;
        Ok(summed.into_data().iter::<f32>().map(f64::from).collect())
    }
}

/// The one worker of a run that is not data-parallel: every sum is what it gives.
#[derive(Clone, Copy, Debug, Default)]
pub struct Solo;

impl<B: AutodiffBackend> Collective<B> for Solo {
    fn shard(&self) -> Shard {
        Shard::SOLO
    }

    fn sum_gradients(&self, grads: GradientsParams) -> Result<GradientsParams> {
        Ok(grads)
    }

    fn sum(&self, values: Tensor<B::InnerBackend, 1>) -> Result<Tensor<B::InnerBackend, 1>> {
        Ok(values)
    }
}

/// That this build can train on `workers` workers: one always, several with the `collective` feature.
///
/// # Errors
///
/// [`Error::Collective`], saying how to build it, for several workers without the feature.
pub fn check_available(workers: usize) -> Result<()> {
    if workers > 1 && !cfg!(feature = "collective") {
        return Err(Error::Collective(format!(
            "{workers} workers asked for, but this m2dm was built without the `collective` feature (cargo build \
             --features collective)"
        )));
    }
    Ok(())
}

/// Runs `work` once per device, as the workers of one data-parallel run, and returns what worker 0 returns.
///
/// Worker 0 runs on the calling thread and alone is given `progress`; the others run on threads of their own with
/// a silent one. With one device, `work` runs once with [`Solo`]. When a worker fails, the others are released
/// from the operation they wait in, and the first failure is returned. Runs of one process take turns: burn's
/// collective server serves one group of workers at a time.
///
/// # Errors
///
/// What a worker returns; [`Error::Collective`] when several devices are asked of a build without the
/// `collective` feature, or when the workers cannot register.
pub fn run_workers<B, R, E, W>(devices: &[B::Device], progress: &mut dyn Progress, work: W) -> Result<R, E>
where
    B: AutodiffBackend,
    R: Send,
    E: From<Error> + Send,
    W: Fn(&dyn Collective<B>, &B::Device, &mut dyn Progress) -> Result<R, E> + Sync,
{
    match devices {
        [] => Err(Error::Collective("no device to train on".into()).into()),
        [device] => work(&Solo, device, progress),
        _ => peers::run::<B, R, E, W>(devices, progress, work),
    }
}

#[cfg(not(feature = "collective"))]
mod peers {
    use super::*;

    pub(super) fn run<B, R, E, W>(devices: &[B::Device], _: &mut dyn Progress, _: W) -> Result<R, E>
    where
        B: AutodiffBackend,
        E: From<Error>,
    {
        check_available(devices.len())?;
        Err(Error::Collective("several workers without the `collective` feature".into()).into())
    }
}

#[cfg(feature = "collective")]
mod peers {
    use std::marker::PhantomData;
    use std::panic::{AssertUnwindSafe, catch_unwind};
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering};

    use burn::collective::{
        CollectiveConfig, CollectiveError, PeerId, ReduceOperation, all_reduce, finish_collective, register,
        reset_collective,
    };
    use burn::tensor::TensorPrimitive;

    use super::*;
    use crate::run::Silent;

    /// burn's local collective server is one per backend and process: one group of workers at a time.
    static TURN: Mutex<()> = Mutex::new(());

    fn failed(what: &str, e: CollectiveError) -> Error {
        Error::Collective(format!("{what}: {e:?}"))
    }

    /// A worker registered with burn's collective server; it leaves the group when dropped.
    struct Peer<B: AutodiffBackend> {
        shard: Shard,
        id: PeerId,
        backend: PhantomData<fn() -> B>,
    }

    impl<B: AutodiffBackend> Peer<B> {
        /// Registers worker `shard` on `device`; returns when all `shard.workers()` have registered.
        fn register(shard: Shard, device: &B::Device) -> Result<Self> {
            let id = PeerId::from(shard.rank() as u32);
            let config = CollectiveConfig::default().with_num_devices(shard.workers());
            register::<B::InnerBackend>(id, device.clone(), config)
                .map_err(|e| failed(&format!("worker {} cannot register", shard.rank()), e))?;
            Ok(Peer { shard, id, backend: PhantomData })
        }
    }

    impl<B: AutodiffBackend> Drop for Peer<B> {
        fn drop(&mut self) {
            // The group is gone already when a worker failed; nothing is left to undo.
            let _ = finish_collective::<B::InnerBackend>(self.id);
        }
    }

    impl<B: AutodiffBackend> Collective<B> for Peer<B> {
        fn shard(&self) -> Shard {
            self.shard
        }

        fn sum_gradients(&self, grads: GradientsParams) -> Result<GradientsParams> {
            grads.all_reduce::<B::InnerBackend>(self.id, ReduceOperation::Sum).map_err(|e| failed("gradients", e))
        }

        fn sum(&self, values: Tensor<B::InnerBackend, 1>) -> Result<Tensor<B::InnerBackend, 1>> {
            let TensorPrimitive::Float(primitive) = values.into_primitive() else {
                return Err(Error::Collective("a quantized tensor cannot be summed".into()));
            };
            let summed = all_reduce::<B::InnerBackend>(self.id, primitive, ReduceOperation::Sum)
                .map_err(|e| failed("sum", e))?;
            Ok(Tensor::from_primitive(TensorPrimitive::Float(summed)))
        }
    }

    /// One worker: registers, works, and on failure (an error or a panic) releases the others; the first to
    /// fail leaves its rank in `first_failure`.
    fn worker<B, R, E, W>(
        shard: Shard,
        device: &B::Device,
        progress: &mut dyn Progress,
        work: &W,
        first_failure: &AtomicUsize,
    ) -> Result<R, E>
    where
        B: AutodiffBackend,
        E: From<Error>,
        W: Fn(&dyn Collective<B>, &B::Device, &mut dyn Progress) -> Result<R, E>,
    {
        let result = catch_unwind(AssertUnwindSafe(|| {
            let peer = Peer::<B>::register(shard, device)?;
            work(&peer, device, progress)
        }));
        if !matches!(result, Ok(Ok(_))) {
            let _ = first_failure.compare_exchange(usize::MAX, shard.rank(), Ordering::SeqCst, Ordering::SeqCst);
            reset_collective::<B::InnerBackend>();
        }
        match result {
            Ok(r) => r,
            Err(panic) => {
                let message = panic
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_owned())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".into());
                Err(Error::Collective(format!("worker {} stopped: {message}", shard.rank())).into())
            }
        }
    }

    pub(super) fn run<B, R, E, W>(devices: &[B::Device], progress: &mut dyn Progress, work: W) -> Result<R, E>
    where
        B: AutodiffBackend,
        R: Send,
        E: From<Error> + Send,
        W: Fn(&dyn Collective<B>, &B::Device, &mut dyn Progress) -> Result<R, E> + Sync,
    {
        let _turn = TURN.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let workers = devices.len();
        let first_failure = AtomicUsize::new(usize::MAX);
        let (leader, followers) = std::thread::scope(|scope| {
            let (work, first_failure) = (&work, &first_failure);
            let handles: Vec<_> = devices
                .iter()
                .enumerate()
                .skip(1)
                .map(|(rank, device)| {
                    std::thread::Builder::new().name(format!("m2dm-worker-{rank}")).stack_size(8 << 20).spawn_scoped(
                        scope,
                        move || {
                            let shard = Shard { rank, workers };
                            worker::<B, R, E, W>(shard, device, &mut Silent, work, first_failure).map(drop)
                        },
                    )
                })
                .collect();
            let leader = worker::<B, R, E, W>(Shard { rank: 0, workers }, &devices[0], progress, work, first_failure);
            let followers: Vec<Result<(), E>> = handles
                .into_iter()
                .map(|h| match h {
                    Ok(h) => h.join().unwrap_or_else(|_| Err(Error::Collective("a worker panicked".into()).into())),
                    Err(e) => Err(Error::Collective(format!("cannot start a worker thread: {e}")).into()),
                })
                .collect();
            (leader, followers)
        });
        // The first worker to fail says why: the others failed after it, released with the group gone.
        let first = first_failure.load(Ordering::SeqCst);
        let mut followers = followers.into_iter();
        match leader {
            Ok(r) if first == usize::MAX => Ok(r),
            Err(e) if first == 0 || first == usize::MAX => Err(e),
            _ => match followers.nth(first.saturating_sub(1)) {
                Some(Err(e)) => Err(e),
                _ => Err(Error::Collective(format!("worker {first} failed")).into()),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::backend::{Autodiff, NdArray};

    use super::*;
    use crate::run::Silent;

    type B = Autodiff<NdArray<f32>>;

    #[test]
    fn shards_split_a_batch_into_contiguous_parts_that_cover_it() {
        for (batch, workers) in [(8, 2), (12, 3), (7, 3), (2, 4)] {
            let rows: Vec<Range<usize>> = (0..workers).map(|r| Shard::new(r, workers).unwrap().rows(batch)).collect();
            assert_eq!(rows.first().unwrap().start, 0);
            assert_eq!(rows.last().unwrap().end, batch);
            assert!(rows.windows(2).all(|w| w[0].end == w[1].start), "{rows:?}");
            let even = Shard::new(0, workers).unwrap().check_batch("batch_size", batch).is_ok();
            assert_eq!(even, rows.iter().all(|r| r.len() == batch / workers), "{batch} over {workers}");
        }
        let bad = Shard::new(1, 3).unwrap().check_batch("batch_size", 10).unwrap_err();
        assert_eq!((bad.field, bad.reason.as_str()), ("batch_size", "= 10 must be a multiple of the 3 workers"));
        assert!(Shard::new(2, 2).is_err() && Shard::new(0, 0).is_err());
        assert!(Shard::SOLO.is_leader() && !Shard::new(1, 2).unwrap().is_leader());
    }

    #[test]
    fn one_device_runs_solo_and_none_is_an_error() {
        let device = Default::default();
        let got = run_workers::<B, _, Error, _>(&[device], &mut Silent, |c, _, _| {
            let summed = c.sum_values(&[1.5, -2.0], &Default::default())?;
            Ok((c.shard(), summed))
        })
        .unwrap();
        assert_eq!(got, (Shard::SOLO, vec![1.5, -2.0]));
        let none = run_workers::<B, (), Error, _>(&[], &mut Silent, |_, _, _| Ok(()));
        assert!(matches!(none, Err(Error::Collective(_))));
    }

    #[cfg(feature = "collective")]
    #[test]
    fn workers_sum_what_each_gives_and_a_failing_worker_releases_the_others() {
        let devices = vec![Default::default(); 3];
        let sums = run_workers::<B, _, Error, _>(&devices, &mut Silent, |c, device, _| {
            let rank = c.shard().rank() as f64;
            let mut out = Vec::new();
            for round in 0..3 {
                out.push(c.sum_values(&[rank, 10.0 * f64::from(round)], device)?);
            }
            Ok(out)
        })
        .unwrap();
        assert_eq!(sums, [vec![3.0, 0.0], vec![3.0, 30.0], vec![3.0, 60.0]]);

        // Worker 2 fails before its first sum; the others, waiting in it, are released, and its error is the one.
        let failed = run_workers::<B, (), Error, _>(&devices, &mut Silent, |c, device, _| {
            if c.shard().rank() == 2 {
                return Err(Error::invalid("worker 2", "out of data"));
            }
            c.sum_values(&[1.0], device)?;
            Ok(())
        });
        match failed {
            Err(Error::Invalid { what, .. }) => assert_eq!(what, "worker 2"),
            other => panic!("expected worker 2's error, got {other:?}"),
        }
        // The server serves the next group.
        let again =
            run_workers::<B, _, Error, _>(&devices[..2], &mut Silent, |c, device, _| c.sum_values(&[2.0], device));
        assert_eq!(again.unwrap(), [4.0]);
    }

    #[cfg(not(feature = "collective"))]
    #[test]
    fn several_devices_without_the_feature_say_how_to_build_it() {
        let devices = vec![Default::default(); 2];
        let err = run_workers::<B, (), Error, _>(&devices, &mut Silent, |_, _, _| Ok(())).unwrap_err();
        assert!(err.to_string().contains("--features collective"), "{err}");
    }
}
