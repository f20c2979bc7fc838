//! The one training loop every trainer runs: resume, per-step seeding, the optimiser step, the JSONL log,
//! validation, atomic checkpoints and the final model. A trainer supplies only what is its own, through
//! [`Trainer`]: the loss of a step, what happens after it (the VQ-VAE's code restarts), its validation, and any
//! state of its own that a checkpoint must keep.
//!
//! Step `s` (0-based) of [`train_loop`]:
//! 1. the backend is reseeded with [`step_seed`]`(schedule.seed, s)` (dropout), so a resumed run repeats an
//!    uninterrupted one;
//! 2. [`Trainer::loss`] gives the loss (and, on logged steps, the figures to log); the loop takes its gradients
//!    and steps the optimiser at the learning rate of `schedule.warmup` for step `s`;
//! 3. [`Trainer::after_step`] may change the model (it sees `s + 1`, the steps done);
//! 4. every `log_every` steps a `train` line goes to `log.jsonl`: `step`, `kind`, `lr`, the trainer's figures, and
//!    `steps_per_second` over the steps since the last line;
//! 5. every `val_every` steps, and after the last, [`Trainer::validate`] runs on the model without autodiff; its
//!    result is logged under [`Trainer::VALIDATION_KEY`] unless it serialises to `null` (a trainer with nothing to
//!    validate on returns `None`);
//! 6. every `checkpoint_every` steps, and when the call stops, a checkpoint: model, optimiser, step, and
//!    [`Trainer::state`].
//!
//! A call that stopped before its first validation validates once more for its summary. When the run has reached
//! `schedule.steps`, the model without autodiff is written as [`MODEL_FILE`].
//!
//! A data-parallel trainer ([`Trainer::collective`], [`parallel`](super::parallel)) has its workers' gradients
//! summed between 2 and the optimiser step, and only its leader (worker 0) logs, validates during the run and
//! writes checkpoints and the model; the other workers validate once, for their summaries, when the call ends. The
//! backend seed of worker `r` is `step_seed(seed, s) + r`.

use std::time::Instant;

use burn::module::{AutodiffModule, Module};
use burn::optim::{GradientsParams, Optimizer};
use burn::tensor::Tensor;
use burn::tensor::backend::AutodiffBackend;
use serde::Serialize;
use serde::ser::SerializeMap;

use super::parallel::{Collective, Solo};
use super::{
    CHECKPOINT_MODEL_FILE, CHECKPOINT_OPTIMIZER_FILE, Checkpoint, CheckpointState, MODEL_FILE, Progress, RunDir,
    TrainSummary, Warmup, record_from_bytes, record_to_bytes, step_seed,
};
use crate::error::Error;

/// How long a run trains and how often it logs, validates and saves: the fields every training config has.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedule {
    /// Optimisation steps of the whole run.
    pub steps: u64,
    /// The learning rate of each step.
    pub warmup: Warmup,
    /// Seed of the per-step backend reseeding ([`step_seed`]).
    pub seed: u64,
    /// Log the training figures every this many steps.
    pub log_every: u64,
    /// Validate every this many steps (and after the last).
    pub val_every: u64,
    /// Write a checkpoint every this many steps (and when the call stops).
    pub checkpoint_every: u64,
}

/// A configuration field with a bad value, and why: each crate turns it into its own `InvalidConfig`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BadField {
    /// The field, as the config file names it.
    pub field: &'static str,
    /// What is wrong, starting with `= value`.
    pub reason: String,
}

/// The checks every training config shares: the learning rate is positive and finite, and each of `every`
/// (`log_every`, `val_every`, `checkpoint_every`, under the config's own names) is at least 1.
///
/// # Errors
///
/// The first bad field.
pub fn check_schedule(lr: f64, every: &[(&'static str, u64)]) -> Result<(), BadField> {
    if !(lr.is_finite() && lr > 0.0) {
        return Err(BadField { field: "lr", reason: format!("= {lr} must be positive") });
    }
    match every.iter().find(|(_, v)| *v == 0) {
        Some(&(field, _)) => Err(BadField { field, reason: "= 0 must be at least 1".into() }),
        None => Ok(()),
    }
}

/// The loss of one step, and the figures to log when the step is logged.
pub struct StepLoss<B: AutodiffBackend, F> {
    /// The scalar to minimise.
    pub loss: Tensor<B, 1>,
    /// Figures for the `train` log line and the progress line; `Some` when the loop asked for them.
    pub figures: Option<F>,
}

/// What a trainer brings to [`train_loop`].
pub trait Trainer<B: AutodiffBackend> {
    /// The model trained.
    type Model: AutodiffModule<B>;
    /// Figures of a logged step, flattened into its `train` line (a struct of named numbers).
    type Figures: Serialize;
    /// What a validation reports.
    type Validation: Serialize + Clone;
    /// The trainer's error.
    type Error: From<Error>;

    /// Shown by the progress bar (`train vq`).
    const LABEL: &'static str;
    /// `kind` of a validation's log line.
    const VALIDATION_KIND: &'static str = "val";
    /// The key of a validation's result in its log line.
    const VALIDATION_KEY: &'static str = "validation";

    /// Called once before the first step of this call, after a resume: `step` is where training stands.
    fn begin(&mut self, model: Self::Model, _step: u64) -> Result<Self::Model, Self::Error> {
        Ok(model)
    }
    /// The loss of step `step` (0-based); the figures too when `log`.
    fn loss(&mut self, model: &Self::Model, step: u64, log: bool) -> Result<StepLoss<B, Self::Figures>, Self::Error>;
    /// After the optimiser step; `done` steps are done. May change the model and log events of its own.
    fn after_step(&mut self, model: Self::Model, _done: u64, _run: &RunDir) -> Result<Self::Model, Self::Error> {
        Ok(model)
    }
    /// The progress line of a logged step.
    fn describe(&self, figures: &Self::Figures) -> String;
    /// Validate the model (without autodiff) after `step` steps.
    fn validate(
        &mut self,
        model: &<Self::Model as AutodiffModule<B>>::InnerModule,
        step: u64,
    ) -> Result<Self::Validation, Self::Error>;
    /// The line kept on screen after a validation.
    fn describe_validation(&self, step: u64, validation: &Self::Validation) -> String;
    /// State of the trainer's own (RNG positions, counters) a checkpoint keeps.
    fn state(&self) -> Result<serde_json::Value, Self::Error> {
        Ok(serde_json::Value::Null)
    }
    /// Restore [`state`](Self::state) from a checkpoint.
    fn restore(&mut self, _state: &serde_json::Value, _checkpoint: &Checkpoint) -> Result<(), Self::Error> {
        Ok(())
    }
    /// The workers this trainer trains with ([`parallel`](super::parallel)): the loop sums their gradients
    /// before every optimiser step, and only the leader writes. One worker unless the trainer says otherwise.
    fn collective(&self) -> &dyn Collective<B> {
        &Solo
    }
}

/// A `train` line of `log.jsonl`.
#[derive(Serialize)]
struct TrainLine<'a, F> {
    step: u64,
    kind: &'static str,
    lr: f64,
    #[serde(flatten)]
    figures: &'a F,
    steps_per_second: f64,
}

/// A validation's line of `log.jsonl`: `{"step", "kind", "lr", KEY: validation}`.
struct ValidationLine<'a, V> {
    step: u64,
    kind: &'static str,
    lr: f64,
    key: &'static str,
    validation: &'a V,
}

impl<V: Serialize> Serialize for ValidationLine<'_, V> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(4))?;
        map.serialize_entry("step", &self.step)?;
        map.serialize_entry("kind", self.kind)?;
        map.serialize_entry("lr", &self.lr)?;
        map.serialize_entry(self.key, self.validation)?;
        map.end()
    }
}

/// Where a call of [`train_loop`] trains, and how far.
#[derive(Clone, Copy, Debug)]
pub struct LoopRun<'a> {
    /// The run directory, opened to train.
    pub run: &'a RunDir,
    /// Stop after this many steps in total, with a checkpoint (`None`: train to `schedule.steps`); tests use it
    /// to interrupt a run.
    pub stop_after: Option<u64>,
    /// When the trainer started (the summary's seconds count from here).
    pub started: Instant,
}

/// Train `model` with `optim` in `at.run`, resuming from its checkpoint when it has one (model, optimiser, step
/// and [`Trainer::state`] restored). See the module documentation for what each step does.
///
/// # Errors
///
/// The trainer's errors, and those of reading and writing the run.
pub fn train_loop<B, T, O>(
    trainer: &mut T,
    mut model: T::Model,
    mut optim: O,
    schedule: &Schedule,
    at: LoopRun<'_>,
    device: &B::Device,
    progress: &mut dyn Progress,
) -> Result<TrainSummary<T::Validation>, T::Error>
where
    B: AutodiffBackend,
    T: Trainer<B>,
    O: Optimizer<T::Model, B>,
{
    let run = at.run;
    let mut step = 0u64;
    if let Some(ckpt) = run.load_checkpoint()? {
        let what = ckpt.dir.join(CHECKPOINT_MODEL_FILE).display().to_string();
        model = model.load_record(record_from_bytes::<B, _>(ckpt.read(CHECKPOINT_MODEL_FILE)?, device, &what)?);
        let what = ckpt.dir.join(CHECKPOINT_OPTIMIZER_FILE).display().to_string();
        optim = optim.load_record(record_from_bytes::<B, _>(ckpt.read(CHECKPOINT_OPTIMIZER_FILE)?, device, &what)?);
        step = ckpt.state.step;
        trainer.restore(&ckpt.state.extra, &ckpt)?;
        progress.note(&format!("resuming {} at step {step}", run.path().display()));
    }
    let mut model = trainer.begin(model, step)?;
    let end = at.stop_after.map_or(schedule.steps, |s| s.min(schedule.steps));
    let first = step;
    let shard = trainer.collective().shard();
    let leader = shard.is_leader();
    progress.start(T::LABEL, step, schedule.steps);
    let (mut window_start, mut window_steps) = (Instant::now(), 0u64);
    let mut last_val = None;
    while step < end {
        // Worker 0 seeds as a lone worker does, the others apart from it: dropout is all that draws from this.
        B::seed(device, step_seed(schedule.seed, step).wrapping_add(shard.rank() as u64));
        let lr = schedule.warmup.at(step);
        let log_now = (step + 1).is_multiple_of(schedule.log_every);
        let StepLoss { loss, figures } = trainer.loss(&model, step, log_now)?;
        let grads = trainer.collective().sum_gradients(GradientsParams::from_grads(loss.backward(), &model))?;
        model = optim.step(lr, model, grads);
        step += 1;
        model = trainer.after_step(model, step, run)?;
        window_steps += 1;
        match figures {
            Some(figures) if leader => {
                let steps_per_second = window_steps as f64 / window_start.elapsed().as_secs_f64().max(1e-9);
                (window_start, window_steps) = (Instant::now(), 0);
                run.log(&TrainLine { step, kind: "train", lr, figures: &figures, steps_per_second })?;
                progress.step(step, &trainer.describe(&figures));
            }
            _ => progress.step(step, ""),
        }
        if leader && (step.is_multiple_of(schedule.val_every) || step == schedule.steps) {
            let v = validate(trainer, &model, step, lr, run, progress)?;
            last_val = Some(v);
        }
        if leader && (step.is_multiple_of(schedule.checkpoint_every) || step == end) {
            let files = [
                (CHECKPOINT_MODEL_FILE, record_to_bytes::<B, _>(model.clone().into_record())?),
                (CHECKPOINT_OPTIMIZER_FILE, record_to_bytes::<B, _>(optim.to_record())?),
            ];
            run.save_checkpoint(&CheckpointState { step, extra: trainer.state()? }, &files)?;
        }
    }
    progress.finish();
    // A call stopped before its first validation still reports one (not logged: the log holds the schedule's), as
    // do the workers other than the leader, which validate only here.
    let validation = match last_val {
        Some(v) => v,
        None => trainer.validate(&model.valid(), step)?,
    };
    if leader && step >= schedule.steps {
        let bytes = record_to_bytes::<B::InnerBackend, _>(model.valid().into_record())?;
        run.write_file(MODEL_FILE, &bytes)?;
    }
    Ok(TrainSummary { steps: step, new_steps: step - first, validation, seconds: at.started.elapsed().as_secs_f64() })
}

/// Validate, log the result (unless it is `null`) and show it.
fn validate<B: AutodiffBackend, T: Trainer<B>>(
    trainer: &mut T,
    model: &T::Model,
    step: u64,
    lr: f64,
    run: &RunDir,
    progress: &mut dyn Progress,
) -> Result<T::Validation, T::Error> {
    let v = trainer.validate(&model.valid(), step)?;
    let is_null = serde_json::to_value(&v).is_ok_and(|j| j.is_null());
    if !is_null {
        run.log(&ValidationLine { step, kind: T::VALIDATION_KIND, lr, key: T::VALIDATION_KEY, validation: &v })?;
        progress.note(&trainer.describe_validation(step, &v));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use burn::backend::{Autodiff, NdArray};
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::AdamConfig;
    use burn::tensor::TensorData;
    use burn::tensor::backend::Backend;
    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::run::Silent;

    type B = Autodiff<NdArray<f32>>;

    /// Fits `y = 2x − 1` with a 1 → 1 linear layer on batches drawn from the step; counts the steps it saw (its
    /// own state, kept by checkpoints), and validates on a fixed point unless `no_validation`.
    struct Fit {
        seen: u64,
        no_validation: bool,
    }

    #[derive(Serialize)]
    struct Figures {
        loss: f64,
    }

    impl Trainer<B> for Fit {
        type Model = Linear<B>;
        type Figures = Figures;
        type Validation = Option<f64>;
        type Error = Error;
        const LABEL: &'static str = "fit";

        fn loss(
            &mut self,
            model: &Linear<B>,
            step: u64,
            log: bool,
        ) -> std::result::Result<StepLoss<B, Figures>, Error> {
            self.seen += 1;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(step_seed(7, step));
            let x: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
            let y: Vec<f32> = x.iter().map(|x| 2.0 * x - 1.0).collect();
            let device = Default::default();
            let x = Tensor::<B, 2>::from_data(TensorData::new(x, [4, 1]), &device);
            let y = Tensor::<B, 2>::from_data(TensorData::new(y, [4, 1]), &device);
            let loss = (model.forward(x) - y).powi_scalar(2).mean();
            let figures = log.then(|| Figures { loss: loss.clone().into_scalar().into() });
            Ok(StepLoss { loss, figures })
        }

        fn describe(&self, f: &Figures) -> String {
            format!("loss {}", f.loss)
        }

        fn validate(&mut self, model: &Linear<NdArray<f32>>, _: u64) -> std::result::Result<Option<f64>, Error> {
            if self.no_validation {
                return Ok(None);
            }
            let x = Tensor::<NdArray<f32>, 2>::from_data(TensorData::new(vec![0.5f32], [1, 1]), &Default::default());
            Ok(Some(model.forward(x).into_scalar().into()))
        }

        fn describe_validation(&self, step: u64, v: &Option<f64>) -> String {
            format!("step {step}: {v:?}")
        }

        fn state(&self) -> std::result::Result<serde_json::Value, Error> {
            Ok(serde_json::json!({ "seen": self.seen }))
        }

        fn restore(&mut self, state: &serde_json::Value, _: &Checkpoint) -> std::result::Result<(), Error> {
            self.seen = state["seen"].as_u64().unwrap_or(0);
            Ok(())
        }
    }

    const SCHEDULE: Schedule = Schedule {
        steps: 6,
        warmup: Warmup { lr: 0.05, steps: 2 },
        seed: 3,
        log_every: 2,
        val_every: 3,
        checkpoint_every: 5,
    };

    fn train(dir: &std::path::Path, trainer: &mut Fit, stop_after: Option<u64>) -> TrainSummary<Option<f64>> {
        let run = if dir.exists() { RunDir::resume(dir) } else { RunDir::start(dir, "fit", "{}", BTreeMap::new()) };
        let run = run.unwrap();
        let device = Default::default();
        B::seed(&device, 1);
        let model = LinearConfig::new(1, 1).init::<B>(&device);
        let optim = AdamConfig::new().init::<B, Linear<B>>();
        let at = LoopRun { run: &run, stop_after, started: Instant::now() };
        train_loop(trainer, model, optim, &SCHEDULE, at, &device, &mut Silent).unwrap()
    }

    fn lines(dir: &std::path::Path, kind: &str) -> Vec<serde_json::Value> {
        std::fs::read_to_string(dir.join(super::super::LOG_FILE))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|v| v["kind"] == kind)
            .collect()
    }

    #[test]
    fn an_interrupted_run_resumes_to_the_same_model_log_and_state() {
        let tmp = tempfile::tempdir().unwrap();
        let (straight, resumed) = (tmp.path().join("straight"), tmp.path().join("resumed"));
        let mut fit = Fit { seen: 0, no_validation: false };
        let done = train(&straight, &mut fit, None);
        assert_eq!((done.steps, done.new_steps, fit.seen), (6, 6, 6));

        let mut first = Fit { seen: 0, no_validation: false };
        let part = train(&resumed, &mut first, Some(4));
        assert_eq!((part.steps, part.new_steps), (4, 4));
        assert!(!resumed.join(MODEL_FILE).exists(), "an unfinished run has no final model");
        assert!(part.validation.is_some(), "a call stopped before a validation still reports one");
        // A fresh trainer: the count comes back from the checkpoint (step 4, written when the call stopped).
        let mut second = Fit { seen: 0, no_validation: false };
        let rest = train(&resumed, &mut second, None);
        assert_eq!((rest.steps, rest.new_steps, second.seen), (6, 2, 6));

        // The weights (records also hold random parameter ids, which differ).
        let weights = |dir: &std::path::Path| {
            let device = Default::default();
            let model = LinearConfig::new(1, 1).init::<NdArray<f32>>(&device);
            let model = RunDir::open(dir).unwrap().load_model(model, &device).unwrap();
            let bias = model.bias.expect("a bias").val().into_data();
            (model.weight.val().into_data(), bias)
        };
        assert_eq!(weights(&straight), weights(&resumed), "resuming changes the model");
        assert_eq!(done.validation, rest.validation);
        for kind in ["train", "val"] {
            let (a, b) = (lines(&straight, kind), lines(&resumed, kind));
            let steps = |v: &[serde_json::Value]| v.iter().map(|l| l["step"].as_u64().unwrap()).collect::<Vec<_>>();
            assert_eq!(steps(&a), steps(&b), "{kind} lines");
        }
        let train_lines = lines(&straight, "train");
        assert_eq!(train_lines.iter().map(|l| l["step"].as_u64().unwrap()).collect::<Vec<_>>(), [2, 4, 6]);
        // The warm-up: step 0 at lr/2, from step 2 on at lr.
        assert_eq!(train_lines[0]["lr"], 0.05);
        assert!(train_lines[0]["loss"].as_f64().unwrap() > 0.0 && train_lines[0]["steps_per_second"].is_number());
        let val = lines(&straight, "val");
        assert_eq!(val.iter().map(|l| l["step"].as_u64().unwrap()).collect::<Vec<_>>(), [3, 6]);
        assert_eq!(val[1]["validation"].as_f64(), done.validation);
        assert_ne!(val[0]["validation"], val[1]["validation"], "the model did not train");
    }

    #[test]
    fn a_validation_of_null_is_not_logged() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        let done = train(&dir, &mut Fit { seen: 0, no_validation: true }, None);
        assert_eq!(done.validation, None);
        assert!(lines(&dir, "val").is_empty());
        assert_eq!(lines(&dir, "train").len(), 3);
        assert!(dir.join(MODEL_FILE).is_file());
    }

    #[test]
    fn the_schedule_checks_name_the_field() {
        assert_eq!(check_schedule(1e-3, &[("log_every", 1), ("val_every", 2)]), Ok(()));
        let bad = check_schedule(0.0, &[("log_every", 1)]).unwrap_err();
        assert_eq!((bad.field, bad.reason.as_str()), ("lr", "= 0 must be positive"));
        assert_eq!(check_schedule(f64::NAN, &[]).unwrap_err().field, "lr");
        let bad = check_schedule(1e-3, &[("log_every", 1), ("eval_every", 0), ("checkpoint_every", 0)]).unwrap_err();
        assert_eq!((bad.field, bad.reason.as_str()), ("eval_every", "= 0 must be at least 1"));
    }
}
