//! The sampling thread and its bounded queue.
//!
//! The model lives on one thread ([`Worker::run`]), which takes jobs from a queue of bounded length: a request
//! that finds the queue full is refused at once ([`Engine::submit`] gives [`Busy`], the server answers 503 with
//! `Retry-After`), so no client waits without bound. The worker takes what is waiting, up to `max_batch` jobs,
//! and samples the `generate` jobs that share their settings (steps, guidance) as one batch
//! ([`Generator::generate_batch`]): each still gets the motion it would get alone, since every request has its
//! own random stream. Edits, continuations and compositions run one at a time. A job whose client has gone is skipped, and a
//! panic in the model fails the jobs of its batch, not the server.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::Instant;

use burn::tensor::backend::Backend;
use m2dm_pipeline::{
    Generator, Motion, SampleConfig, Segment, Span, TimelineSegment, continued_captions, edited_captions,
};
use tokio::sync::oneshot;

use crate::error::ApiError;
use crate::store::{MotionId, Params, Store};

/// The sampler's settings a request chooses; jobs that share them can be batched.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampling {
    /// Reverse steps.
    pub steps: usize,
    /// Classifier-free guidance scale.
    pub guidance: f32,
}

/// What a job makes.
#[derive(Clone, Debug, PartialEq)]
pub enum Task {
    /// A new motion from text.
    Generate {
        /// The prompt.
        text: String,
        /// Frames, or `None`: the model chooses.
        frames: Option<usize>,
        /// Seed.
        seed: u64,
    },
    /// A stored motion with a span regenerated.
    Edit {
        /// The motion to edit.
        source: MotionId,
        /// The frames to regenerate.
        span: Span,
        /// Their prompt.
        text: String,
        /// Seed.
        seed: u64,
    },
    /// A stored motion continued.
    Extend {
        /// The motion to continue.
        source: MotionId,
        /// Frames of the whole continued motion.
        frames: usize,
        /// The new frames' prompt.
        text: String,
        /// Seed.
        seed: u64,
    },
    /// A timeline of prompts.
    Compose {
        /// The segments, in order.
        segments: Vec<Segment>,
        /// Seed.
        seed: u64,
    },
}

/// A stored motion a job made.
#[derive(Debug)]
pub struct Made {
    /// Its id in the store.
    pub id: MotionId,
    /// The motion.
    pub motion: Motion,
    /// What made it.
    pub params: Params,
    /// A composed motion's segments.
    pub segments: Option<Vec<TimelineSegment>>,
}

type Reply = oneshot::Sender<Result<Made, ApiError>>;

struct Job {
    task: Task,
    sampling: Sampling,
    reply: Reply,
}

/// How the worker queues and batches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EngineConfig {
    /// Jobs that may wait; one more is refused.
    pub queue: usize,
    /// Most jobs taken at once, and most `generate` jobs in one sampling call.
    pub max_batch: usize,
}

impl Default for EngineConfig {
    /// 64 waiting jobs, batches of up to 16.
    fn default() -> Self {
        EngineConfig { queue: 64, max_batch: 16 }
    }
}

/// The queue is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Busy {
    /// Jobs waiting.
    pub waiting: usize,
    /// Seconds a client should wait before trying again.
    pub retry_after: u32,
}

/// The handle the server submits jobs with; cheap to clone. When every handle is dropped, the worker finishes the
/// jobs still queued and returns.
#[derive(Clone)]
pub struct Engine {
    sender: SyncSender<Job>,
    stats: Arc<Stats>,
}

/// Counters the server reports (`GET /api/health`).
#[derive(Debug, Default)]
pub struct Stats {
    waiting: AtomicUsize,
    batches: AtomicUsize,
    sampled: AtomicUsize,
    /// Milliseconds the last batch took, for `Retry-After`.
    last_batch_ms: AtomicUsize,
}

/// The end of the queue the model's thread reads.
pub struct Worker {
    receiver: Receiver<Job>,
    stats: Arc<Stats>,
    config: EngineConfig,
}

/// A queue of `config.queue` jobs: the handle to submit with and the worker that runs them.
pub fn channel(config: EngineConfig) -> (Engine, Worker) {
    let (sender, receiver) = sync_channel(config.queue.max(1));
    let stats = Arc::new(Stats::default());
    let config = EngineConfig { max_batch: config.max_batch.max(1), ..config };
    (Engine { sender, stats: Arc::clone(&stats) }, Worker { receiver, stats, config })
}

impl Engine {
    /// Queues a job; its result comes on the returned receiver.
    ///
    /// # Errors
    /// [`Busy`] when the queue is full or the worker has stopped.
    pub fn submit(&self, task: Task, sampling: Sampling) -> Result<oneshot::Receiver<Result<Made, ApiError>>, Busy> {
        let (reply, receiver) = oneshot::channel();
        self.stats.waiting.fetch_add(1, Ordering::SeqCst);
        match self.sender.try_send(Job { task, sampling, reply }) {
            Ok(()) => Ok(receiver),
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                let waiting = self.stats.waiting.fetch_sub(1, Ordering::SeqCst) - 1;
                let batch_s = self.stats.last_batch_ms.load(Ordering::Relaxed).div_ceil(1000).max(1);
                Err(Busy { waiting, retry_after: u32::try_from(batch_s).unwrap_or(u32::MAX) })
            }
        }
    }

    /// Jobs waiting or running.
    pub fn waiting(&self) -> usize {
        self.stats.waiting.load(Ordering::SeqCst)
    }

    /// Sampling calls made so far and motions they made.
    pub fn batches(&self) -> (usize, usize) {
        (self.stats.batches.load(Ordering::SeqCst), self.stats.sampled.load(Ordering::SeqCst))
    }
}

impl Worker {
    /// Runs jobs with `generator`, storing what they make in `store`, until every [`Engine`] handle is dropped and
    /// the queue is empty.
    pub fn run<B: Backend>(self, generator: &Generator<B>, store: &Store) {
        while let Ok(first) = self.receiver.recv() {
            let mut jobs = vec![first];
            while jobs.len() < self.config.max_batch {
                match self.receiver.try_recv() {
                    Ok(job) => jobs.push(job),
                    Err(_) => break,
                }
            }
            let taken = jobs.len();
            // A client that has gone needs no motion.
            jobs.retain(|job| !job.reply.is_closed());
            let started = Instant::now();
            let mut generates: Vec<Job> = Vec::new();
            for job in jobs {
                if matches!(job.task, Task::Generate { .. }) {
                    generates.push(job);
                } else {
                    self.one(generator, store, job);
                }
            }
            while let Some(first) = generates.first() {
                let sampling = first.sampling;
                let (same, rest): (Vec<Job>, Vec<Job>) = generates.into_iter().partition(|j| j.sampling == sampling);
                generates = rest;
                self.batch(generator, store, same, sampling);
            }
            let ms = usize::try_from(started.elapsed().as_millis()).unwrap_or(usize::MAX);
            self.stats.last_batch_ms.store(ms, Ordering::Relaxed);
            self.stats.waiting.fetch_sub(taken, Ordering::SeqCst);
        }
    }

    /// `generate` jobs of the same settings, as one sampling call.
    fn batch<B: Backend>(&self, generator: &Generator<B>, store: &Store, jobs: Vec<Job>, sampling: Sampling) {
        let requests: Vec<(String, Option<usize>, u64)> = jobs
            .iter()
            .map(|j| match &j.task {
                Task::Generate { text, frames, seed } => (text.clone(), *frames, *seed),
                _ => unreachable!("only generate jobs are batched"),
            })
            .collect();
        let config = sample_config(sampling, 0);
        let made = guarded(|| generator.generate_batch(&requests, &config).map_err(|e| ApiError::from_pipeline(&e)));
        self.stats.batches.fetch_add(1, Ordering::SeqCst);
        match made {
            Ok(motions) => {
                self.stats.sampled.fetch_add(motions.len(), Ordering::SeqCst);
                for ((job, motion), (text, _, seed)) in jobs.into_iter().zip(motions).zip(requests) {
                    let result = motion.map_err(|e| ApiError::from_pipeline(&e)).and_then(|motion| {
                        let captions = vec![(0, text.clone())];
                        let params = params("generate", text, seed, sampling, &motion, captions);
                        store_motion(generator, store, motion, params, None)
                    });
                    let _ = job.reply.send(result);
                }
            }
            Err(e) => jobs.into_iter().for_each(|job| drop(job.reply.send(Err(e.clone())))),
        }
    }

    /// An edit or a composition.
    fn one<B: Backend>(&self, generator: &Generator<B>, store: &Store, job: Job) {
        let Job { task, sampling, reply } = job;
        let result = guarded(|| run_one(generator, store, task, sampling));
        self.stats.batches.fetch_add(1, Ordering::SeqCst);
        if result.is_ok() {
            self.stats.sampled.fetch_add(1, Ordering::SeqCst);
        }
        let _ = reply.send(result);
    }
}

fn run_one<B: Backend>(
    generator: &Generator<B>,
    store: &Store,
    task: Task,
    sampling: Sampling,
) -> Result<Made, ApiError> {
    let pipeline = |e: m2dm_pipeline::Error| ApiError::from_pipeline(&e);
    match task {
        Task::Edit { source, span, text, seed } => {
            let features = store.features(source, generator.layout().dim())?;
            let kept = store.params(source)?;
            let motion = generator.edit(&features, span, &text, &sample_config(sampling, seed)).map_err(pipeline)?;
            let captions = edited_captions(&kept.captions, span, &text, motion.frames());
            let params = Params {
                source: Some(source.to_string()),
                span: Some([span.start, span.end]),
                ..params("edit", text, seed, sampling, &motion, captions)
            };
            store_motion(generator, store, motion, params, None)
        }
        Task::Extend { source, frames, text, seed } => {
            let features = store.features(source, generator.layout().dim())?;
            let kept = store.params(source)?;
            let motion =
                generator.extend(&features, frames, &text, &sample_config(sampling, seed)).map_err(pipeline)?;
            // The frames kept are the source's whole tokens.
            let prefix = features.frames() / generator.rate() * generator.rate();
            let captions = continued_captions(&kept.captions, prefix, &text);
            let params = Params {
                source: Some(source.to_string()),
                span: Some([prefix, frames]),
                ..params("extend", text, seed, sampling, &motion, captions)
            };
            store_motion(generator, store, motion, params, None)
        }
        Task::Compose { segments, seed } => {
            let composed = generator.compose(&segments, &sample_config(sampling, seed)).map_err(pipeline)?;
            let text = segments.iter().map(|s| s.text.as_str()).collect::<Vec<_>>().join(" / ");
            let captions = composed.segments.iter().map(|s| (s.start, s.text.clone())).collect();
            let params = params("compose", text, seed, sampling, &composed.motion, captions);
            store_motion(generator, store, composed.motion, params, Some(composed.segments))
        }
        Task::Generate { .. } => Err(ApiError::internal("a generate job is sampled in a batch")),
    }
}

/// `params.json` of a motion made by a job of `kind`.
fn params(
    kind: &str,
    text: String,
    seed: u64,
    sampling: Sampling,
    motion: &Motion,
    captions: Vec<(usize, String)>,
) -> Params {
    Params {
        generator: "m2dm serve".into(),
        kind: kind.into(),
        text,
        seed,
        steps: sampling.steps,
        guidance: sampling.guidance,
        frames: motion.frames(),
        source: None,
        span: None,
        captions,
    }
}

fn store_motion<B: Backend>(
    generator: &Generator<B>,
    store: &Store,
    motion: Motion,
    params: Params,
    segments: Option<Vec<TimelineSegment>>,
) -> Result<Made, ApiError> {
    let id = store.save(generator, motion.clone(), &params)?;
    Ok(Made { id, motion, params, segments })
}

fn sample_config(sampling: Sampling, seed: u64) -> SampleConfig {
    SampleConfig { steps: Some(sampling.steps), guidance: sampling.guidance, seed, ..SampleConfig::default() }
}

/// Runs `work`, turning a panic into a 500 that says the model failed (the panic's message goes to stderr).
fn guarded<T>(work: impl FnOnce() -> Result<T, ApiError>) -> Result<T, ApiError> {
    std::panic::catch_unwind(AssertUnwindSafe(work)).unwrap_or_else(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        eprintln!("m2dm serve: the model panicked: {what}");
        Err(ApiError::internal("the model failed on this request; the server goes on"))
    })
}
