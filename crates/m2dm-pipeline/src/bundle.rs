//! The run bundle: what a diffusion run directory holds besides its own model, so that it generates with nothing
//! else (DESIGN.md §8).
//!
//! `m2dm train diffusion` copies the VQ-VAE it learned the tokens of into `RUN/vq/` ([`copy_vq`]): its config,
//! weights and the Mean/Std the decoder's output is de-normalised with. Their fingerprints go into the run's
//! manifest, so loading notices a `vq/` swapped for another VQ-VAE. A pretrained text encoder stays where it is:
//! the run's config records its absolute path.

use std::path::{Path, PathBuf};

use m2dm_core::run::RunDir;

use crate::error::{Error, Result};

/// Where a diffusion run keeps its copy of the VQ-VAE.
pub const VQ_DIR: &str = "vq";

/// The files of a VQ-VAE run that decoding needs, copied into `RUN/vq/`.
pub const VQ_FILES: [&str; 4] = [m2dm_core::run::CONFIG_FILE, m2dm_vq::train::MODEL_FILE, "Mean.npy", "Std.npy"];

/// The shipped default model: `models/default` in the source tree this crate was built from.
pub const DEFAULT_MODEL_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/default");

/// The model directory to use: `given`, else `$M2DM_MODEL`, else the shipped default model.
///
/// # Errors
/// [`Error::NoDefaultModel`] when neither is set and the shipped model is not in the source tree.
pub fn model_dir(given: Option<&Path>) -> Result<PathBuf> {
    if let Some(dir) = given {
        return Ok(dir.to_path_buf());
    }
    if let Some(dir) = std::env::var_os("M2DM_MODEL") {
        return Ok(PathBuf::from(dir));
    }
    let shipped = default_model_dir();
    if !shipped.join(m2dm_core::run::CONFIG_FILE).is_file() {
        return Err(Error::NoDefaultModel { path: shipped });
    }
    Ok(shipped)
}

/// [`DEFAULT_MODEL_DIR`] without its `crates/m2dm-pipeline/../..` detour.
pub fn default_model_dir() -> PathBuf {
    let dir = PathBuf::from(DEFAULT_MODEL_DIR);
    dir.canonicalize().unwrap_or(dir)
}

/// Copy what decoding needs of the VQ-VAE run `vq_run` into `RUN/vq/` of `run`, and record the copies'
/// fingerprints in the run's manifest.
///
/// # Errors
/// [`Error::UnfinishedVqRun`] when a file is missing; a file that cannot be read or written.
pub fn copy_vq(vq_run: &Path, run: &RunDir) -> Result<()> {
    let dest = run.path().join(VQ_DIR);
    std::fs::create_dir_all(&dest).map_err(|source| m2dm_core::Error::Write { path: dest.clone(), source })?;
    let mut copied = Vec::new();
    for name in VQ_FILES {
        let from = vq_run.join(name);
        if !from.is_file() {
            return Err(Error::UnfinishedVqRun { file: from, run: vq_run.to_path_buf() });
        }
        let bytes = std::fs::read(&from).map_err(|source| m2dm_core::Error::Read { path: from.clone(), source })?;
        m2dm_core::npy::write_atomic(&dest.join(name), &bytes)?;
        copied.push(format!("{VQ_DIR}/{name}"));
    }
    let names: Vec<&str> = copied.iter().map(String::as_str).collect();
    run.record_files(&names)?;
    Ok(())
}

/// Refuses a VQ-VAE run given where a diffusion run is needed, with a message that says what to pass, before
/// loading it as one fails on a missing field. Runs with a manifest say their kind; older ones are told by their
/// config.
///
/// # Errors
/// [`Error::VqRunGiven`].
pub fn refuse_vq_run(model_dir: &Path) -> Result<()> {
    let Ok(run) = RunDir::open(model_dir) else { return Ok(()) };
    let is_vq = match run.kind() {
        Some(kind) => kind == "vq",
        None => !model_dir.join("vocabulary.json").exists() && run.config::<m2dm_vq::train::VqTrainConfig>().is_ok(),
    };
    if is_vq {
        return Err(Error::VqRunGiven { path: model_dir.to_path_buf() });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vq_run_is_refused_as_a_model_and_a_diffusion_run_is_not() {
        let dir = tempfile::tempdir().unwrap();
        let vq = dir.path().join("vq");
        drop(RunDir::start(&vq, "vq", "{}", Default::default()).unwrap());
        let err = refuse_vq_run(&vq).unwrap_err();
        assert!(matches!(err, Error::VqRunGiven { .. }), "{err}");
        assert!(err.to_string().contains("--vq"), "the message says what to pass: {err}");
        let diffusion = dir.path().join("diffusion");
        drop(RunDir::start(&diffusion, "diffusion", "{}", Default::default()).unwrap());
        refuse_vq_run(&diffusion).unwrap();
        refuse_vq_run(&dir.path().join("missing")).unwrap();
    }

    #[test]
    fn copying_an_unfinished_vq_run_names_the_missing_file_and_records_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let vq = dir.path().join("vq");
        let vq_run = RunDir::start(&vq, "vq", "{}", Default::default()).unwrap();
        drop(vq_run);
        let run = RunDir::start(&dir.path().join("run"), "diffusion", "{}", Default::default()).unwrap();
        let err = copy_vq(&vq, &run).unwrap_err();
        assert!(
            matches!(&err, Error::UnfinishedVqRun { file, .. } if file.ends_with(m2dm_vq::train::MODEL_FILE)),
            "{err}"
        );
        assert!(!run.records(&format!("{VQ_DIR}/{}", m2dm_core::run::CONFIG_FILE)));

        for name in &VQ_FILES[1..] {
            std::fs::write(vq.join(name), name.as_bytes()).unwrap();
        }
        copy_vq(&vq, &run).unwrap();
        for name in VQ_FILES {
            assert_eq!(
                std::fs::read(run.path().join(VQ_DIR).join(name)).unwrap(),
                std::fs::read(vq.join(name)).unwrap()
            );
            assert!(run.records(&format!("{VQ_DIR}/{name}")), "{name} is fingerprinted");
        }
        run.verify_files(&format!("{VQ_DIR}/")).unwrap();
        std::fs::write(run.path().join(VQ_DIR).join("Std.npy"), b"another").unwrap();
        assert!(run.verify_files(&format!("{VQ_DIR}/")).is_err(), "a swapped file is noticed");
    }

    #[test]
    fn a_given_model_directory_wins() {
        assert_eq!(model_dir(Some(Path::new("/some/run"))).unwrap(), PathBuf::from("/some/run"));
    }
}
