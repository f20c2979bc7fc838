//! Training runs on disk: the run directory, its configuration, the JSONL log, atomic
//! checkpoints, and the learning-rate warm-up every trainer shares.
//!
//! A run directory holds:
//! ```text
//! RUN/config.json          the full configuration, written before the first step
//! RUN/log.jsonl            one JSON object per logged step (append-only)
//! RUN/checkpoint/          the last checkpoint: state.json plus one file per record
//! ```
//! A checkpoint is written into `checkpoint.tmp/`, then swapped in by renames
//! (`checkpoint` → `checkpoint.old`, `checkpoint.tmp` → `checkpoint`, then `checkpoint.old` is
//! removed). A crash at any point leaves one complete checkpoint: [`RunDir::load_checkpoint`]
//! falls back to `checkpoint.old` when `checkpoint` is missing.
//!
//! Module and optimiser records are stored with burn's `NamedMpkBytesRecorder` (named MessagePack)
//! at full precision ([`record_to_bytes`], [`record_from_bytes`]), so resuming restores them bit
//! for bit. (burn 0.21's `BinBytesRecorder` panics on malformed bytes instead of returning an
//! error, which a damaged checkpoint must not do.)

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use burn::record::{FullPrecisionSettings, NamedMpkBytesRecorder, Record, Recorder};
use burn::tensor::backend::Backend;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::npy::write_atomic;

/// The configuration file of a run.
pub const CONFIG_FILE: &str = "config.json";
/// The step log of a run.
pub const LOG_FILE: &str = "log.jsonl";
/// The checkpoint directory of a run.
pub const CHECKPOINT_DIR: &str = "checkpoint";
const STATE_FILE: &str = "state.json";

/// What a checkpoint records besides the records: where training stands.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    /// Optimisation steps completed.
    pub step: u64,
    /// Trainer-specific state (best validation score, RNG positions, ...), as JSON.
    #[serde(default)]
    pub extra: serde_json::Value,
}

/// A loaded checkpoint: its state and its record files by name.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// Where training stood.
    pub state: CheckpointState,
    /// The directory it was read from.
    pub dir: PathBuf,
}

impl Checkpoint {
    /// The bytes of record `name` (for example `model.bin`).
    pub fn read(&self, name: &str) -> Result<Vec<u8>> {
        let path = self.dir.join(name);
        fs::read(&path).map_err(|source| Error::Read { path, source })
    }
}

/// A training run directory.
#[derive(Clone, Debug)]
pub struct RunDir {
    path: PathBuf,
}

fn write_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Write { path: path.to_path_buf(), source }
}

impl RunDir {
    /// Start a new run in `path`, writing `config_json` as its configuration before anything else.
    ///
    /// Refuses a directory that already holds a run (its `config.json`), so an existing run is
    /// never overwritten; resume it with [`RunDir::resume`] or choose another directory.
    pub fn create(path: &Path, config_json: &str) -> Result<RunDir> {
        let config = path.join(CONFIG_FILE);
        if config.exists() {
            return Err(Error::invalid(
                path.display().to_string(),
                "already holds a run (config.json); resume it with --resume or choose another directory",
            ));
        }
        fs::create_dir_all(path).map_err(write_err(path))?;
        write_atomic(&config, config_json.as_bytes())?;
        Ok(RunDir { path: path.to_path_buf() })
    }

    /// Open an existing run (it must have a `config.json`).
    pub fn open(path: &Path) -> Result<RunDir> {
        let config = path.join(CONFIG_FILE);
        if !config.is_file() {
            return Err(Error::invalid(path.display().to_string(), "is not a run directory (no config.json)"));
        }
        Ok(RunDir { path: path.to_path_buf() })
    }

    /// Open a run to resume it: same as [`RunDir::open`].
    pub fn resume(path: &Path) -> Result<RunDir> {
        RunDir::open(path)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The saved configuration, as JSON text.
    pub fn config_json(&self) -> Result<String> {
        let path = self.path.join(CONFIG_FILE);
        fs::read_to_string(&path).map_err(|source| Error::Read { path, source })
    }

    /// The saved configuration, parsed.
    pub fn config<T: for<'de> Deserialize<'de>>(&self) -> Result<T> {
        let path = self.path.join(CONFIG_FILE);
        let text = self.config_json()?;
        serde_json::from_str(&text).map_err(|e| Error::Parse { path, line: e.line(), problem: e.to_string() })
    }

    /// Append one entry to `log.jsonl`.
    pub fn log(&self, entry: &impl Serialize) -> Result<()> {
        let path = self.path.join(LOG_FILE);
        let mut line = serde_json::to_string(entry).map_err(|e| Error::invalid("log entry", e.to_string()))?;
        line.push('\n');
        let mut f = fs::OpenOptions::new().create(true).append(true).open(&path).map_err(write_err(&path))?;
        f.write_all(line.as_bytes()).map_err(write_err(&path))
    }

    /// Write a checkpoint atomically: `state` plus the named record files.
    pub fn save_checkpoint(&self, state: &CheckpointState, files: &[(&str, Vec<u8>)]) -> Result<()> {
        let final_dir = self.path.join(CHECKPOINT_DIR);
        let tmp = self.path.join(format!("{CHECKPOINT_DIR}.tmp"));
        let old = self.path.join(format!("{CHECKPOINT_DIR}.old"));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(write_err(&tmp))?;
        }
        fs::create_dir_all(&tmp).map_err(write_err(&tmp))?;
        for (name, bytes) in files {
            let path = tmp.join(name);
            let mut f = fs::File::create(&path).map_err(write_err(&path))?;
            f.write_all(bytes).map_err(write_err(&path))?;
            f.sync_all().map_err(write_err(&path))?;
        }
        let state_json =
            serde_json::to_vec_pretty(state).map_err(|e| Error::invalid("checkpoint state", e.to_string()))?;
        let state_path = tmp.join(STATE_FILE);
        let mut f = fs::File::create(&state_path).map_err(write_err(&state_path))?;
        f.write_all(&state_json).map_err(write_err(&state_path))?;
        f.sync_all().map_err(write_err(&state_path))?;
        if old.exists() {
            fs::remove_dir_all(&old).map_err(write_err(&old))?;
        }
        if final_dir.exists() {
            fs::rename(&final_dir, &old).map_err(write_err(&final_dir))?;
        }
        fs::rename(&tmp, &final_dir).map_err(write_err(&final_dir))?;
        if old.exists() {
            fs::remove_dir_all(&old).map_err(write_err(&old))?;
        }
        Ok(())
    }

    /// The last complete checkpoint, if any.
    pub fn load_checkpoint(&self) -> Result<Option<Checkpoint>> {
        let main = self.path.join(CHECKPOINT_DIR);
        let old = self.path.join(format!("{CHECKPOINT_DIR}.old"));
        let dir = if main.join(STATE_FILE).is_file() {
            main
        } else if old.join(STATE_FILE).is_file() {
            old
        } else {
            return Ok(None);
        };
        let path = dir.join(STATE_FILE);
        let text = fs::read_to_string(&path).map_err(|source| Error::Read { path: path.clone(), source })?;
        let state: CheckpointState =
            serde_json::from_str(&text).map_err(|e| Error::Parse { path, line: e.line(), problem: e.to_string() })?;
        Ok(Some(Checkpoint { state, dir }))
    }
}

/// A record (module or optimiser state) as bytes, at full precision.
pub fn record_to_bytes<B: Backend, R: Record<B>>(record: R) -> Result<Vec<u8>> {
    NamedMpkBytesRecorder::<FullPrecisionSettings>::default()
        .record(record, ())
        .map_err(|e| Error::invalid("record", e.to_string()))
}

/// A record from bytes written by [`record_to_bytes`]; `what` names it in errors (for example the
/// checkpoint file).
pub fn record_from_bytes<B: Backend, R: Record<B>>(bytes: Vec<u8>, device: &B::Device, what: &str) -> Result<R> {
    NamedMpkBytesRecorder::<FullPrecisionSettings>::default()
        .load(bytes, device)
        .map_err(|e| Error::invalid(what, format!("cannot load the record: {e}")))
}

/// A distinct, reproducible seed for step `step` of a run seeded with `seed` (SplitMix64 of the pair). Trainers
/// reseed the backend and their own streams from it before every step, so a resumed run repeats an uninterrupted
/// one.
pub fn step_seed(seed: u64, step: u64) -> u64 {
    let mut z = seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Linear warm-up to a base learning rate, then constant (the paper's schedule for both stages).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Warmup {
    /// Learning rate after the warm-up.
    pub lr: f64,
    /// Steps of the linear warm-up; 0 starts at `lr`.
    pub steps: u64,
}

impl Warmup {
    /// The learning rate of step `step` (0-based): `lr · (step + 1) / steps` during the warm-up.
    pub fn at(&self, step: u64) -> f64 {
        if step >= self.steps { self.lr } else { self.lr * (step + 1) as f64 / self.steps as f64 }
    }
}

/// Where a trainer reports progress; the command line draws a progress bar, tests stay silent.
pub trait Progress {
    /// Training starts (or resumes) at step `start` of `total`.
    fn start(&mut self, label: &str, start: u64, total: u64);
    /// Step `step` is done; `message` is a short status (loss, usage).
    fn step(&mut self, step: u64, message: &str);
    /// A line worth keeping on screen (validation results, warnings).
    fn note(&mut self, line: &str);
    /// Training is over.
    fn finish(&mut self);
}

/// A [`Progress`] that shows nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Progress for Silent {
    fn start(&mut self, _: &str, _: u64, _: u64) {}
    fn step(&mut self, _: u64, _: &str) {}
    fn note(&mut self, _: &str) {}
    fn finish(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("m2dm-run-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        p
    }

    #[test]
    fn a_run_is_created_once_and_its_config_read_back() {
        let dir = tmp("create");
        let run = RunDir::create(&dir, r#"{"lr": 0.5}"#).unwrap();
        let v: serde_json::Value = run.config().unwrap();
        assert_eq!(v["lr"], 0.5);
        let e = RunDir::create(&dir, "{}").unwrap_err().to_string();
        assert!(e.contains("already holds a run"), "{e}");
        assert_eq!(RunDir::open(&dir).unwrap().config_json().unwrap(), r#"{"lr": 0.5}"#);
        assert!(RunDir::open(&dir.join("nope")).is_err());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn log_appends_lines() {
        let dir = tmp("log");
        let run = RunDir::create(&dir, "{}").unwrap();
        run.log(&serde_json::json!({"step": 1})).unwrap();
        run.log(&serde_json::json!({"step": 2})).unwrap();
        let text = fs::read_to_string(dir.join(LOG_FILE)).unwrap();
        assert_eq!(text, "{\"step\":1}\n{\"step\":2}\n");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn checkpoints_replace_each_other_and_survive_an_interrupted_swap() {
        let dir = tmp("ckpt");
        let run = RunDir::create(&dir, "{}").unwrap();
        assert!(run.load_checkpoint().unwrap().is_none());
        let state = |step| CheckpointState { step, extra: serde_json::json!({"rng": [step]}) };
        run.save_checkpoint(&state(5), &[("model.bin", vec![1, 2, 3])]).unwrap();
        run.save_checkpoint(&state(9), &[("model.bin", vec![4, 5])]).unwrap();
        let c = run.load_checkpoint().unwrap().unwrap();
        assert_eq!(c.state, state(9));
        assert_eq!(c.read("model.bin").unwrap(), vec![4, 5]);
        assert!(!dir.join("checkpoint.tmp").exists() && !dir.join("checkpoint.old").exists());
        // A crash between the two renames leaves only checkpoint.old: it is used.
        fs::rename(dir.join(CHECKPOINT_DIR), dir.join("checkpoint.old")).unwrap();
        fs::create_dir_all(dir.join("checkpoint.tmp")).unwrap();
        let c = run.load_checkpoint().unwrap().unwrap();
        assert_eq!(c.state.step, 9);
        // The next save cleans up and works.
        run.save_checkpoint(&state(12), &[("model.bin", vec![6])]).unwrap();
        assert_eq!(run.load_checkpoint().unwrap().unwrap().state.step, 12);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn warmup_is_linear_then_constant() {
        let w = Warmup { lr: 1e-4, steps: 4 };
        for (s, want) in [2.5e-5, 5e-5, 7.5e-5, 1e-4, 1e-4, 1e-4].into_iter().enumerate() {
            assert!((w.at(s as u64) - want).abs() < 1e-18, "step {s}: {}", w.at(s as u64));
        }
        assert_eq!(Warmup { lr: 0.1, steps: 0 }.at(0), 0.1);
    }

    #[test]
    fn records_round_trip_and_bad_bytes_are_an_error() {
        use burn::backend::NdArray;
        use burn::module::{Module, Param};
        use burn::tensor::Tensor;
        type B = NdArray<f32>;
        #[derive(Module, Debug)]
        struct Tiny<B: Backend> {
            w: Param<Tensor<B, 1>>,
        }
        let device = Default::default();
        let m = Tiny::<B> { w: Param::from_tensor(Tensor::from_floats([1.5, -2.0], &device)) };
        let bytes = record_to_bytes::<B, _>(m.clone().into_record()).unwrap();
        let empty = Tiny::<B> { w: Param::from_tensor(Tensor::zeros([2], &device)) };
        let back = empty.load_record(record_from_bytes::<B, _>(bytes, &device, "model.bin").unwrap());
        assert_eq!(back.w.val().into_data().to_vec::<f32>().unwrap(), vec![1.5, -2.0]);
        let Err(e) = record_from_bytes::<B, TinyRecord<B>>(vec![1, 2, 3], &device, "model.bin") else {
            panic!("three bytes are not a record");
        };
        assert!(e.to_string().contains("model.bin"), "{e}");
    }
}
