//! Setting up a training run: its config (a JSON file or a preset, then the number of steps and the seed), the
//! inputs whose fingerprints a resumed run must find unchanged ([`RunInputs`]), opening its run directory new or
//! resumed, and what the denoiser's training takes from its VQ-VAE run and text encoder.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::backend::Backend;
use m2dm_core::run::RunDir;
use m2dm_diffusion::data::TokenDataset;
use m2dm_diffusion::train::{DiffusionTrainConfig, TextConditioning};
use m2dm_vq::train::VqTrainConfig;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{Result, loading};

/// A training config that a run's common settings (`--steps`, `--seed`) override.
pub trait TrainConfig: Serialize + DeserializeOwned {
    /// What it is, in words, for "cannot load the ... FILE".
    const WHAT: &'static str;
    /// Sets the number of optimisation steps.
    fn set_steps(&mut self, steps: u64);
    /// Sets the seed.
    fn set_seed(&mut self, seed: u64);
}

macro_rules! train_config {
    ($($config:ty => $what:literal),* $(,)?) => {$(
        impl TrainConfig for $config {
            const WHAT: &'static str = $what;
            fn set_steps(&mut self, steps: u64) {
                self.steps = steps;
            }
            fn set_seed(&mut self, seed: u64) {
                self.seed = seed;
            }
        }
    )*};
}

impl TrainConfig for VqTrainConfig {
    const WHAT: &'static str = "VQ training config";
    /// A step count replaces a length in epochs (the paper preset's).
    fn set_steps(&mut self, steps: u64) {
        self.steps = steps;
        self.epochs = None;
    }
    fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }
}

train_config! {
    DiffusionTrainConfig => "diffusion training config",
    m2dm_eval::evaluator::train::EvaluatorTrainConfig => "evaluator training config",
    m2dm_priority::dynamic::DynamicConfig => "dynamic priority config",
}

/// The config of a new run: the JSON file `file` (fields it leaves out take their defaults), else `preset()`,
/// then `steps` and `seed` when given.
///
/// # Errors
/// [`Error::Load`](crate::Error::Load) when the file cannot be read or is not such a config.
pub fn config_of<C: TrainConfig>(
    file: Option<&Path>,
    preset: impl FnOnce() -> C,
    steps: Option<u64>,
    seed: Option<u64>,
) -> Result<C> {
    let what = format!("the {}", C::WHAT);
    let mut config = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(loading(&what, path))?;
            serde_json::from_str(&text).map_err(loading(&what, path))?
        }
        None => preset(),
    };
    if let Some(steps) = steps {
        config.set_steps(steps);
    }
    if let Some(seed) = seed {
        config.set_seed(seed);
    }
    Ok(config)
}

/// What a training run is: its kind in the manifest, and the fingerprints of its inputs, which a resumed run must
/// find unchanged.
#[derive(Debug, Clone)]
pub struct RunInputs {
    /// The manifest's kind (`vq`, `diffusion`, `evaluator`, `priority-dynamic`).
    pub kind: &'static str,
    /// The kind in words, for "is a ... run, not {what}".
    pub what: &'static str,
    /// Fingerprints by name (`data/Mean.npy`, `vq-run/model.mpk`, ...).
    pub inputs: BTreeMap<String, String>,
}

impl RunInputs {
    /// A run of `kind` (`what` in words) on the dataset in `data` and, if given, the VQ-VAE run `vq`.
    ///
    /// # Errors
    /// A dataset or run file that cannot be read.
    pub fn new(kind: &'static str, what: &'static str, data: &Path, vq: Option<&Path>) -> Result<RunInputs> {
        let mut inputs = m2dm_core::dataset::fingerprints(data).map_err(loading("the dataset", data))?;
        if let Some(vq) = vq {
            inputs.extend(vq_run_inputs(vq)?);
        }
        Ok(RunInputs { kind, what, inputs })
    }

    /// Starts the run in `out` with `config_json` (a new or empty directory only).
    ///
    /// # Errors
    /// A directory that holds something else, a file that cannot be written.
    pub fn start(&self, out: &Path, config_json: &str) -> Result<RunDir> {
        Ok(RunDir::start(out, self.kind, config_json, self.inputs.clone())?)
    }

    /// Reopens the run in `out` to resume it: it must be of this kind, and its inputs those it was started with.
    ///
    /// # Errors
    /// Another kind of run, or inputs that changed (naming them).
    pub fn resume(&self, out: &Path) -> Result<RunDir> {
        let run = RunDir::resume(out)?;
        run.expect_kind(self.kind, self.what)?;
        run.verify_inputs(&self.inputs, "pass the --data (and --vq) the run was started with, or start a new run")?;
        Ok(run)
    }
}

/// The fingerprints of what a run takes from the VQ-VAE run `vq`, under `vq-run/NAME`: its config, model and
/// statistics, and the token files of the splits, when they exist.
fn vq_run_inputs(vq: &Path) -> Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    for name in ["config.json", "model.mpk", "Mean.npy", "Std.npy", "tokens/train.jsonl", "tokens/val.jsonl"] {
        let path = vq.join(name);
        if path.is_file() {
            out.insert(format!("vq-run/{name}"), m2dm_core::fingerprint::of_file(&path)?);
        }
    }
    Ok(out)
}

/// The config of the VQ-VAE run `vq`, which must be one.
///
/// # Errors
/// [`Error::Load`](crate::Error::Load) when `vq` is not a VQ-VAE run.
pub fn vq_config(vq: &Path) -> Result<VqTrainConfig> {
    RunDir::open(vq)
        .and_then(|r| {
            r.expect_kind("vq", "a VQ-VAE run (pass `m2dm train vq`'s --out as --vq)")?;
            r.config()
        })
        .map_err(loading("the VQ-VAE run", vq))
}

/// The denoiser's config and text conditioning for a new run on `train_data`: the built-in word encoder with the
/// vocabulary of the training captions, or the frozen pretrained encoder `base.text_encoder` names (loaded on
/// `device`), with the config's sizes fitted to the data and the encoder.
///
/// # Errors
/// An encoder that does not load.
pub fn diffusion_conditioning<B: Backend>(
    base: DiffusionTrainConfig,
    train_data: &TokenDataset,
    device: &B::Device,
) -> Result<(DiffusionTrainConfig, TextConditioning)> {
    let choice = base.text_encoder.canonicalize().map_err(m2dm_diffusion::Error::from)?;
    let Some(frozen) = choice.load::<B>(device).map_err(m2dm_diffusion::Error::from)? else {
        let (config, vocabulary) = base.for_data(train_data);
        return Ok((config, TextConditioning::Words(vocabulary)));
    };
    let dim = m2dm_text::TextEncoder::<B>::dim(&frozen);
    Ok((base.for_frozen_text(train_data, choice, dim), TextConditioning::Frozen(frozen)))
}

#[cfg(test)]
mod tests {
    use m2dm_core::DatasetKind;

    use super::*;

    /// `--steps` on the paper preset, which counts epochs, gives a run of exactly that many steps.
    #[test]
    fn a_step_count_replaces_the_paper_presets_epochs() {
        let config = config_of(None, || VqTrainConfig::paper(DatasetKind::HumanMl3d), Some(7), Some(3)).unwrap();
        assert_eq!((config.epochs, config.steps, config.seed), (None, 7, 3));
        assert_eq!(config.resolved_steps(22).0, 7);
        let kept = config_of(None, || VqTrainConfig::paper(DatasetKind::HumanMl3d), None, None).unwrap();
        assert_eq!(kept.resolved_steps(22), (2200, 110));
    }
}
