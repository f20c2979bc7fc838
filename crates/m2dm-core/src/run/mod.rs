//! Training runs on disk: the run directory, its manifest and lock, its configuration, the JSONL log,
//! atomic checkpoints, the learning-rate warm-up every trainer shares, and the one training loop
//! ([`trainer`]) that every trainer fills with its step and its validation.
//!
//! A run directory holds:
//! ```text
//! RUN/run.json             the manifest: the run's kind, the configuration it was started with, and the
//!                          fingerprints of its inputs (dataset statistics and splits, the VQ-VAE it decodes with)
//! RUN/run.lock             locked (an OS file lock) while a process trains in the run
//! RUN/config.json          the full configuration, written before the first step
//! RUN/log.jsonl            one JSON object per logged step (append-only; trimmed to the checkpoint on resume)
//! RUN/checkpoint/          the last checkpoint: state.json plus one file per record
//! ```
//!
//! The rules that keep a user's files safe:
//! - [`RunDir::start`] creates a run only in a directory that does not exist or is empty; it never writes into a
//!   directory of the user's, nor over another run.
//! - A process that trains holds `run.lock` for as long as it runs ([`RunDir::start`], [`RunDir::resume`]); a
//!   second one gets an error. The lock is the operating system's, so it goes with the process: a killed run can
//!   be resumed at once.
//! - [`RunDir::resume`] refuses a run whose `config.json` no longer matches the configuration in `run.json`,
//!   naming the field, and [`RunDir::verify_inputs`] one whose inputs changed (another dataset's Mean/Std or
//!   splits), naming the file. The log is cut back to the checkpoint the run resumes from, so steps repeated
//!   after the resume are not logged twice.
//!
//! A checkpoint is written into `checkpoint.tmp/`, then swapped in by renames
//! (`checkpoint` → `checkpoint.old`, `checkpoint.tmp` → `checkpoint`, then `checkpoint.old` is
//! removed). A crash at any point leaves one complete checkpoint: [`RunDir::load_checkpoint`]
//! falls back to `checkpoint.old` when `checkpoint` is missing.
//!
//! Module and optimiser records are stored with burn's `NamedMpkBytesRecorder` (named MessagePack)
//! at full precision ([`record_to_bytes`], [`record_from_bytes`]), so resuming restores them bit
//! for bit. (burn 0.21's `BinBytesRecorder` panics on malformed bytes instead of returning an
//! error, which a damaged checkpoint must not do.)

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};

use burn::record::{FullPrecisionSettings, NamedMpkBytesRecorder, Record, Recorder};
use burn::tensor::backend::Backend;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::fingerprint;
use crate::npy::write_atomic;

pub mod parallel;
pub mod trainer;

pub use parallel::{Collective, Shard, Solo, run_workers};
pub use trainer::{BadField, LoopRun, Schedule, StepLoss, Trainer, check_schedule, train_loop};

/// The configuration file of a run.
pub const CONFIG_FILE: &str = "config.json";
/// The manifest of a run: its kind, its starting configuration and the fingerprints of its inputs.
pub const MANIFEST_FILE: &str = "run.json";
/// The file a training process locks while it trains in the run.
pub const LOCK_FILE: &str = "run.lock";
/// The step log of a run.
pub const LOG_FILE: &str = "log.jsonl";
/// The checkpoint directory of a run.
pub const CHECKPOINT_DIR: &str = "checkpoint";
/// The final model of a finished run (every trainer's).
pub const MODEL_FILE: &str = "model.mpk";
/// The model's record in [`CHECKPOINT_DIR`].
pub const CHECKPOINT_MODEL_FILE: &str = "model.mpk";
/// The optimiser's record in [`CHECKPOINT_DIR`].
pub const CHECKPOINT_OPTIMIZER_FILE: &str = "optim.mpk";
const STATE_FILE: &str = "state.json";
/// `format` of every manifest: what marks a directory as a run of ours.
const MANIFEST_FORMAT: &str = "m2dm-run";
/// The kind of a run made by [`RunDir::create`], which says nothing more specific.
pub const GENERIC_KIND: &str = "run";

/// `run.json`: what a run is and what it was started with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always `m2dm-run`.
    pub format: String,
    /// Version of this file's layout (1).
    pub version: u32,
    /// What was trained: `vq`, `diffusion`, `evaluator`, `priority-dynamic` (or `run`).
    pub kind: String,
    /// The configuration the run was started with; `config.json` must stay equal to it.
    pub config: serde_json::Value,
    /// Fingerprints ([`fingerprint`]) of what the run depends on, by name: `data/Mean.npy` for a dataset
    /// file, `vq/model.mpk` for a file inside the run.
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
}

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

/// A training run directory. Opened to train ([`RunDir::start`], [`RunDir::resume`]) it holds the run's lock
/// until the last clone is dropped.
#[derive(Clone, Debug)]
pub struct RunDir {
    path: PathBuf,
    /// Shared by clones, so that what one records, all write.
    manifest: Arc<Mutex<Option<Manifest>>>,
    /// The locked `run.lock`, while this process trains in the run.
    lock: Option<Arc<fs::File>>,
}

fn write_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Write { path: path.to_path_buf(), source }
}

fn invalid_at(path: &Path, problem: impl Into<String>) -> Error {
    Error::invalid(path.display().to_string(), problem)
}

/// The first place where `a` (the manifest's) and `b` (config.json's) differ, as `field: A in run.json, B in
/// config.json`.
fn first_difference(prefix: &str, a: &serde_json::Value, b: &serde_json::Value) -> Option<String> {
    use serde_json::Value;
    let field = |key: &str| if prefix.is_empty() { key.to_owned() } else { format!("{prefix}.{key}") };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(u), Some(v)) => first_difference(&field(k), u, v),
                (Some(u), None) => Some(format!("`{}` is {u} in run.json but missing in config.json", field(k))),
                (None, Some(v)) => Some(format!("`{}` is {v} in config.json but not in run.json", field(k))),
                (None, None) => None,
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            x.iter().zip(y).enumerate().find_map(|(i, (u, v))| first_difference(&format!("{prefix}[{i}]"), u, v))
        }
        _ if a == b => None,
        _ => {
            let name = if prefix.is_empty() { "the configuration".to_owned() } else { format!("`{prefix}`") };
            Some(format!("{name} was {a} when the run started, config.json now says {b}"))
        }
    }
}

impl RunDir {
    /// Start a new run in `path` with `config_json` as its configuration and the generic kind `run`; see
    /// [`RunDir::start`].
    pub fn create(path: &Path, config_json: &str) -> Result<RunDir> {
        RunDir::start(path, GENERIC_KIND, config_json, BTreeMap::new())
    }

    /// Start a new run of `kind` in `path`: lock it, write its manifest (`kind`, `config_json`, `inputs`) and
    /// `config.json`, before anything else.
    ///
    /// `path` must not exist or be an empty directory. A directory that already holds a run is refused (resume it
    /// or choose another directory), and so is any other directory with files in it, so that nothing of the
    /// user's is overwritten; a second process starting a run in the same directory at the same time gets an
    /// error too.
    pub fn start(path: &Path, kind: &str, config_json: &str, inputs: BTreeMap<String, String>) -> Result<RunDir> {
        let config: serde_json::Value = serde_json::from_str(config_json)
            .map_err(|e| Error::invalid("the run's configuration", format!("not JSON: {e}")))?;
        refuse_unless_empty(path)?;
        fs::create_dir_all(path).map_err(write_err(path))?;
        let lock = lock(path)?;
        // Whoever got the lock first may have written the run meanwhile.
        refuse_unless_empty_but_lock(path)?;
        let manifest = Manifest { format: MANIFEST_FORMAT.into(), version: 1, kind: kind.into(), config, inputs };
        let run = RunDir { path: path.to_path_buf(), manifest: Arc::new(Mutex::new(Some(manifest))), lock: Some(lock) };
        run.write_manifest(&run.manifest_guard())?;
        write_atomic(&path.join(CONFIG_FILE), config_json.as_bytes())?;
        Ok(run)
    }

    /// Open an existing run to read it (it must have a `config.json`); takes no lock.
    pub fn open(path: &Path) -> Result<RunDir> {
        let config = path.join(CONFIG_FILE);
        if !config.is_file() {
            return Err(invalid_at(path, "is not a run directory (no config.json)"));
        }
        let manifest = read_manifest(path)?;
        Ok(RunDir { path: path.to_path_buf(), manifest: Arc::new(Mutex::new(manifest)), lock: None })
    }

    /// Open a run to continue training it: lock it, check that `config.json` is still the configuration the run
    /// was started with (naming the first field that differs), and cut the log back to the last checkpoint.
    ///
    /// A run made before manifests existed (no `run.json`) is given one now, from its `config.json`.
    pub fn resume(path: &Path) -> Result<RunDir> {
        let mut run = RunDir::open(path)?;
        run.lock = Some(lock(path)?);
        let config_path = path.join(CONFIG_FILE);
        let text = run.config_json()?;
        let config: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Parse {
            path: config_path.clone(),
            line: e.line(),
            problem: e.to_string(),
        })?;
        let mut guard = run.manifest_guard();
        match &*guard {
            Some(m) => {
                if let Some(diff) = first_difference("", &m.config, &config) {
                    return Err(invalid_at(
                        &config_path,
                        format!(
                            "was edited since the run started: {diff}; a run resumes only with the configuration it \
                             started with (restore config.json, or start a new run with --config)"
                        ),
                    ));
                }
            }
            None => {
                *guard = Some(Manifest {
                    format: MANIFEST_FORMAT.into(),
                    version: 1,
                    kind: GENERIC_KIND.into(),
                    config,
                    inputs: BTreeMap::new(),
                });
                run.write_manifest(&guard)?;
            }
        }
        drop(guard);
        let step = run.load_checkpoint()?.map_or(0, |c| c.state.step);
        run.trim_log(step)?;
        Ok(run)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn manifest_guard(&self) -> MutexGuard<'_, Option<Manifest>> {
        self.manifest.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The manifest, `None` for a run made before manifests existed.
    pub fn manifest(&self) -> Option<Manifest> {
        self.manifest_guard().clone()
    }

    /// The run's kind as its manifest records it (`None` without a manifest).
    pub fn kind(&self) -> Option<String> {
        self.manifest_guard().as_ref().map(|m| m.kind.clone())
    }

    /// Check that the run is of `kind` (a run without a manifest, or of the generic kind, passes).
    pub fn expect_kind(&self, kind: &str, what: &str) -> Result<()> {
        match self.kind() {
            Some(k) if k != kind && k != GENERIC_KIND => {
                Err(invalid_at(&self.path, format!("is a {} run, not {what}", kind_in_words(&k))))
            }
            _ => Ok(()),
        }
    }

    /// Check that `inputs` are what the run was started with: each name the manifest records must have the
    /// same fingerprint. Names the manifest does not know are recorded (a run made before it recorded them).
    pub fn verify_inputs(&self, inputs: &BTreeMap<String, String>, hint: &str) -> Result<()> {
        let mut guard = self.manifest_guard();
        let Some(manifest) = &mut *guard else { return Ok(()) };
        let mut added = false;
        for (name, fp) in inputs {
            match manifest.inputs.get(name) {
                Some(recorded) if recorded != fp => {
                    return Err(invalid_at(
                        &self.path,
                        format!("{name} is not the file this run was started with (its contents changed); {hint}"),
                    ));
                }
                Some(_) => {}
                None => {
                    manifest.inputs.insert(name.clone(), fp.clone());
                    added = true;
                }
            }
        }
        if added && self.lock.is_some() {
            self.write_manifest(&guard)?;
        }
        Ok(())
    }

    /// Record `inputs` in the manifest (replacing entries of the same name); only while training.
    pub fn record_inputs(&self, inputs: BTreeMap<String, String>) -> Result<()> {
        if self.lock.is_none() {
            return Err(invalid_at(&self.path, "is open only for reading"));
        }
        let mut guard = self.manifest_guard();
        if let Some(m) = &mut *guard {
            m.inputs.extend(inputs);
        }
        self.write_manifest(&guard)
    }

    /// Record the fingerprints of files inside the run (names relative to it, for example `vq/model.mpk`), so
    /// that loading it can tell when one is missing or replaced ([`RunDir::verify_files`]).
    pub fn record_files(&self, names: &[&str]) -> Result<()> {
        let mut inputs = BTreeMap::new();
        for name in names {
            inputs.insert((*name).to_owned(), fingerprint::of_file(&self.path.join(name))?);
        }
        self.record_inputs(inputs)
    }

    /// Check the files inside the run whose recorded names start with `prefix` (for example `vq/`) against the
    /// fingerprints the manifest holds: a recorded file that is missing or changed is an error. Runs without a
    /// manifest pass.
    pub fn verify_files(&self, prefix: &str) -> Result<()> {
        let guard = self.manifest_guard();
        let Some(m) = &*guard else { return Ok(()) };
        for (name, recorded) in m.inputs.range(prefix.to_owned()..) {
            if !name.starts_with(prefix) {
                break;
            }
            let path = self.path.join(name);
            if !path.is_file() {
                return Err(invalid_at(&path, "is missing, but the run was trained with it"));
            }
            if &fingerprint::of_file(&path)? != recorded {
                return Err(invalid_at(
                    &path,
                    "is not the file this run was trained with (its contents changed or it was replaced)",
                ));
            }
        }
        Ok(())
    }

    /// Write a file of the run atomically (for example the final `model.mpk`) and record its fingerprint, so that
    /// a truncated or replaced copy is recognised when the run is loaded ([`RunDir::verify_files`]).
    pub fn write_file(&self, name: &str, bytes: &[u8]) -> Result<()> {
        write_atomic(&self.path.join(name), bytes)?;
        self.record_inputs(BTreeMap::from([(name.to_owned(), fingerprint::of_bytes(bytes))]))
    }

    /// Whether the manifest records a file (or input) of this name.
    pub fn records(&self, name: &str) -> bool {
        self.manifest_guard().as_ref().is_some_and(|m| m.inputs.contains_key(name))
    }

    fn write_manifest(&self, manifest: &Option<Manifest>) -> Result<()> {
        let Some(m) = manifest else { return Ok(()) };
        let text = serde_json::to_string_pretty(m).map_err(|e| Error::invalid("run manifest", e.to_string()))?;
        write_atomic(&self.path.join(MANIFEST_FILE), text.as_bytes())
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

    /// Drop the log entries after step `step` (those a resumed run will log again) and any torn last line.
    fn trim_log(&self, step: u64) -> Result<()> {
        let path = self.path.join(LOG_FILE);
        let Ok(text) = fs::read_to_string(&path) else { return Ok(()) };
        let keep = |line: &&str| match serde_json::from_str::<serde_json::Value>(line) {
            Ok(v) => v.get("step").and_then(serde_json::Value::as_u64).is_none_or(|s| s <= step),
            Err(_) => false,
        };
        let kept: Vec<&str> = text.lines().filter(keep).collect();
        if kept.len() == text.lines().count() && text.ends_with('\n') || text.is_empty() {
            return Ok(());
        }
        let mut out = kept.join("\n");
        if !out.is_empty() {
            out.push('\n');
        }
        write_atomic(&path, out.as_bytes())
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

    /// `model` with the run's trained weights: the final [`MODEL_FILE`], or the last checkpoint's model when the
    /// run is not finished.
    ///
    /// # Errors
    ///
    /// When the run holds neither, or the record is damaged or not of this model (the file is named).
    pub fn load_model<B: Backend, M: burn::module::Module<B>>(&self, model: M, device: &B::Device) -> Result<M> {
        let final_model = self.path.join(MODEL_FILE);
        let (bytes, what) = if final_model.is_file() {
            let bytes = fs::read(&final_model).map_err(|source| Error::Read { path: final_model.clone(), source })?;
            (bytes, final_model.display().to_string())
        } else {
            let ckpt = self
                .load_checkpoint()?
                .ok_or_else(|| invalid_at(&self.path, "holds neither model.mpk nor a checkpoint"))?;
            (ckpt.read(CHECKPOINT_MODEL_FILE)?, ckpt.dir.join(CHECKPOINT_MODEL_FILE).display().to_string())
        };
        Ok(model.load_record(record_from_bytes::<B, _>(bytes, device, &what)?))
    }
}

/// The kind of a run in words, for messages.
pub fn kind_in_words(kind: &str) -> &str {
    match kind {
        "vq" => "VQ-VAE (`m2dm train vq`)",
        "diffusion" => "diffusion (`m2dm train diffusion`)",
        "evaluator" => "evaluator (`m2dm train evaluator`)",
        "priority-dynamic" => "masking-agent (`m2dm priority dynamic`)",
        other => other,
    }
}

/// A few names of what a directory holds, for messages.
fn some_entries(entries: &[String]) -> String {
    let shown: Vec<&str> = entries.iter().take(4).map(String::as_str).collect();
    let more = if entries.len() > 4 { format!(" and {} more", entries.len() - 4) } else { String::new() };
    format!("{}{more}", shown.join(", "))
}

fn entries(path: &Path) -> Result<Vec<String>> {
    let read = fs::read_dir(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    let mut names = Vec::new();
    for e in read {
        let e = e.map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
        names.push(e.file_name().to_string_lossy().into_owned());
    }
    names.sort();
    Ok(names)
}

fn refuse_unless_empty(path: &Path) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    if !path.is_dir() {
        return Err(invalid_at(path, "exists and is not a directory; choose a new run directory"));
    }
    refuse_entries(path, entries(path)?)
}

fn refuse_unless_empty_but_lock(path: &Path) -> Result<()> {
    let names: Vec<String> = entries(path)?.into_iter().filter(|n| n != LOCK_FILE).collect();
    refuse_entries(path, names)
}

fn refuse_entries(path: &Path, names: Vec<String>) -> Result<()> {
    if names.iter().any(|n| n == CONFIG_FILE || n == MANIFEST_FILE) {
        return Err(invalid_at(
            path,
            "already holds a run (config.json); resume it with --resume or choose another directory",
        ));
    }
    if !names.is_empty() {
        return Err(invalid_at(
            path,
            format!(
                "is not empty and not a run of m2dm (it holds {}); nothing was written: choose a new or empty \
                 directory",
                some_entries(&names)
            ),
        ));
    }
    Ok(())
}

/// The runs this process holds the lock of, so that a second [`RunDir`] of one run in the same process (a library
/// that trains, stops and resumes) shares the lock instead of being refused: the lock keeps other processes out.
static HELD: Mutex<Vec<(PathBuf, std::sync::Weak<fs::File>)>> = Mutex::new(Vec::new());

/// Lock `path/run.lock` for this process (or share the lock it already holds), or say that another process holds
/// it.
fn lock(path: &Path) -> Result<Arc<fs::File>> {
    let key = path.canonicalize().map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    let mut held = HELD.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    held.retain(|(_, weak)| weak.strong_count() > 0);
    if let Some(file) = held.iter().find(|(p, _)| *p == key).and_then(|(_, weak)| weak.upgrade()) {
        return Ok(file);
    }
    let lock_path = path.join(LOCK_FILE);
    let file = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(write_err(&lock_path))?;
    match file.try_lock() {
        Ok(()) => {
            let file = Arc::new(file);
            held.push((key, Arc::downgrade(&file)));
            Ok(file)
        }
        Err(fs::TryLockError::WouldBlock) => Err(invalid_at(
            path,
            format!(
                "another m2dm process is training in this run (it holds {LOCK_FILE}); wait for it to finish, stop \
                 it, or choose another directory"
            ),
        )),
        Err(fs::TryLockError::Error(source)) => Err(Error::Write { path: lock_path, source }),
    }
}

fn read_manifest(path: &Path) -> Result<Option<Manifest>> {
    let manifest_path = path.join(MANIFEST_FILE);
    let text = match fs::read_to_string(&manifest_path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(Error::Read { path: manifest_path, source }),
    };
    let manifest: Manifest = serde_json::from_str(&text).map_err(|e| Error::Parse {
        path: manifest_path.clone(),
        line: e.line(),
        problem: e.to_string(),
    })?;
    if manifest.format != MANIFEST_FORMAT || manifest.version != 1 {
        return Err(invalid_at(
            &manifest_path,
            format!(
                "is not an m2dm run manifest of version 1 (format `{}`, version {})",
                manifest.format, manifest.version
            ),
        ));
    }
    Ok(Some(manifest))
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
    NamedMpkBytesRecorder::<FullPrecisionSettings>::default().load(bytes, device).map_err(|e| {
        // burn's message suggests a record-format migration, which is never the cause for files m2dm wrote.
        let detail = e.to_string();
        let detail = detail.lines().next().unwrap_or_default();
        let detail: String = detail.chars().take(160).collect();
        Error::invalid(
            what,
            format!(
                "is damaged or truncated, or not a record of this model (burn: {detail}); re-copy it, or resume or                  retrain the run that wrote it"
            ),
        )
    })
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

/// What a training call reached: the VQ-VAE's, the denoiser's and the evaluator's trainers return it with their
/// own validation `V`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TrainSummary<V> {
    /// Steps done in total (including those before a resume).
    pub steps: u64,
    /// Steps done in this call.
    pub new_steps: u64,
    /// The last validation.
    pub validation: V,
    /// Seconds spent in this call.
    pub seconds: f64,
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
    fn a_run_starts_only_in_a_new_or_empty_directory_and_never_touches_the_users_files() {
        let dir = tmp("users");
        fs::create_dir_all(dir.join("checkpoint")).unwrap();
        for name in ["model.mpk", "Mean.npy", "log.jsonl", "checkpoint/x"] {
            fs::write(dir.join(name), name).unwrap();
        }
        let e = RunDir::create(&dir, "{}").unwrap_err().to_string();
        assert!(e.contains(&dir.display().to_string()) && e.contains("not empty"), "{e}");
        for name in ["model.mpk", "Mean.npy", "log.jsonl", "checkpoint/x"] {
            assert_eq!(fs::read_to_string(dir.join(name)).unwrap(), name, "{name} was touched");
        }
        assert!(!dir.join(CONFIG_FILE).exists() && !dir.join(LOCK_FILE).exists());
        // An empty directory is fine, and a file where the directory should be is refused.
        let empty = tmp("empty");
        fs::create_dir_all(&empty).unwrap();
        assert!(RunDir::create(&empty, "{}").is_ok());
        let file = tmp("file");
        fs::write(&file, "x").unwrap();
        assert!(RunDir::create(&file, "{}").unwrap_err().to_string().contains("not a directory"));
        for d in [dir, empty] {
            fs::remove_dir_all(&d).unwrap();
        }
        fs::remove_file(&file).unwrap();
    }

    #[test]
    fn a_run_is_locked_while_it_trains_and_free_once_its_holder_is_gone() {
        let dir = tmp("lock");
        // What another process would see: its own open file of run.lock, which cannot take the lock.
        let other_process = || fs::File::open(dir.join(LOCK_FILE)).unwrap().try_lock();
        let first = RunDir::start(&dir, "vq", r#"{"a": 1}"#, BTreeMap::new()).unwrap();
        assert!(matches!(other_process(), Err(fs::TryLockError::WouldBlock)));
        assert!(RunDir::open(&dir).is_ok(), "reading needs no lock");
        // In this process, resuming shares the lock (a library trains, stops and resumes).
        let again = RunDir::resume(&dir).unwrap();
        assert_eq!(again.kind().as_deref(), Some("vq"));
        drop(first);
        assert!(matches!(other_process(), Err(fs::TryLockError::WouldBlock)), "the resumed run still holds it");
        drop(again);
        assert!(other_process().is_ok(), "free once every holder is gone");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn resume_refuses_an_edited_config_naming_the_field() {
        let dir = tmp("edited");
        let config = r#"{"model": {"width": 64, "codebook_size": 512}, "steps": 10}"#;
        drop(RunDir::start(&dir, "vq", config, BTreeMap::new()).unwrap());
        // Reformatting is not an edit.
        fs::write(dir.join(CONFIG_FILE), "{\n \"steps\": 10, \"model\": {\"codebook_size\": 512, \"width\": 64}}")
            .unwrap();
        drop(RunDir::resume(&dir).unwrap());
        fs::write(dir.join(CONFIG_FILE), r#"{"model": {"width": 96, "codebook_size": 512}, "steps": 10}"#).unwrap();
        let e = RunDir::resume(&dir).unwrap_err().to_string();
        assert!(e.contains("`model.width` was 64") && e.contains("now says 96"), "{e}");
        fs::write(dir.join(CONFIG_FILE), r#"{"model": {"width": 64}, "steps": 10}"#).unwrap();
        let e = RunDir::resume(&dir).unwrap_err().to_string();
        assert!(e.contains("`model.codebook_size` is 512 in run.json but missing"), "{e}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn inputs_and_files_are_checked_against_their_fingerprints() {
        let dir = tmp("inputs");
        let inputs = BTreeMap::from([("data/Mean.npy".to_owned(), fingerprint::of_bytes(b"mean"))]);
        let run = RunDir::start(&dir, "diffusion", "{}", inputs.clone()).unwrap();
        fs::create_dir_all(dir.join("vq")).unwrap();
        fs::write(dir.join("vq/model.mpk"), "weights").unwrap();
        run.record_files(&["vq/model.mpk"]).unwrap();
        drop(run);
        let run = RunDir::resume(&dir).unwrap();
        run.verify_inputs(&inputs, "pass the same --data").unwrap();
        let other = BTreeMap::from([("data/Mean.npy".to_owned(), fingerprint::of_bytes(b"other"))]);
        let e = run.verify_inputs(&other, "pass the same --data").unwrap_err().to_string();
        assert!(e.contains("data/Mean.npy is not the file this run was started with"), "{e}");
        let read = RunDir::open(&dir).unwrap();
        read.verify_files("vq/").unwrap();
        assert!(read.records("vq/model.mpk") && !read.records("priorities.json"));
        assert!(read.expect_kind("diffusion", "a diffusion run").is_ok());
        let e = read.expect_kind("vq", "a VQ-VAE run").unwrap_err().to_string();
        assert!(e.contains("is a diffusion (`m2dm train diffusion`) run, not a VQ-VAE run"), "{e}");
        fs::write(dir.join("vq/model.mpk"), "another model").unwrap();
        let e = read.verify_files("vq/").unwrap_err().to_string();
        assert!(e.contains("vq/model.mpk") && e.contains("not the file this run was trained with"), "{e}");
        fs::remove_file(dir.join("vq/model.mpk")).unwrap();
        assert!(read.verify_files("vq/").unwrap_err().to_string().contains("is missing"));
        drop((run, read));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn resume_cuts_the_log_back_to_the_checkpoint() {
        let dir = tmp("trim");
        let run = RunDir::create(&dir, "{}").unwrap();
        for step in [10, 20, 30] {
            run.log(&serde_json::json!({"step": step})).unwrap();
        }
        run.log(&serde_json::json!({"note": "no step"})).unwrap();
        run.save_checkpoint(&CheckpointState { step: 20, extra: serde_json::Value::Null }, &[]).unwrap();
        let mut f = fs::OpenOptions::new().append(true).open(dir.join(LOG_FILE)).unwrap();
        f.write_all(b"{\"step\": 4").unwrap();
        drop((f, run));
        drop(RunDir::resume(&dir).unwrap());
        let text = fs::read_to_string(dir.join(LOG_FILE)).unwrap();
        assert_eq!(text, "{\"step\":10}\n{\"step\":20}\n{\"note\":\"no step\"}\n");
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
