//! The generation folder: what `m2dm generate` and `m2dm compose` write for one motion (`features.npy`,
//! `joints.npy`, `tokens.json`, `params.json`, and unless asked not to `motion.bvh`, `motion.glb` and `motion.gif`; a composed
//! motion adds `timeline.json`), the check that a folder holds nothing of the user's before anything is written
//! into it, and reading such a folder (or a features `.npy`, or a BVH file) back as the source of an edit.

use std::path::Path;

use burn::tensor::backend::Backend;
use m2dm_core::{Features, Joints, npy};
use m2dm_motion_io::export::names::RigNames;
use m2dm_motion_io::export::{bvh, gltf, render};
use serde::Serialize;

use crate::edit::TimelineSegment;
use crate::error::{Error, Result};
use crate::generator::{Generator, Motion};

/// `params.json`'s `generator` of each command that writes such a folder: what marks a folder as a generation
/// output, which a later generation may replace.
pub const GENERATORS: [&str; 2] = ["m2dm generate", "m2dm compose"];

/// The files a generation writes into its folder.
pub const OUTPUT_FILES: [&str; 8] = [
    "features.npy",
    "joints.npy",
    "tokens.json",
    "params.json",
    "motion.bvh",
    "motion.glb",
    "motion.gif",
    "timeline.json",
];

/// `tokens.json`: the sampled ids.
#[derive(Serialize)]
struct Tokens<'a> {
    codebook_size: usize,
    pad_id: usize,
    /// The motion's tokens (before the first `[PAD]`).
    tokens: &'a [u32],
    /// All positions, `[PAD]` included.
    ids: &'a [u32],
}

/// `timeline.json`: the segments of a composed motion.
#[derive(Serialize)]
struct Timeline<'a> {
    segments: &'a [TimelineSegment],
}

/// Whether `dir` holds what an earlier generation wrote: a `params.json` marked as ours and otherwise only the files
/// a generation writes, or only numbered sample folders (`000`, `001`, ...) that are each such an output.
pub fn is_generation_output(dir: &Path) -> bool {
    let Ok(entries) = std::fs::read_dir(dir) else { return false };
    let names: Vec<String> = entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    let marked = std::fs::read_to_string(dir.join("params.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| GENERATORS.iter().any(|g| v["generator"] == *g));
    if marked {
        return names.iter().all(|n| OUTPUT_FILES.contains(&n.as_str()));
    }
    !names.is_empty()
        && names
            .iter()
            .all(|n| n.len() == 3 && n.bytes().all(|b| b.is_ascii_digit()) && is_generation_output(&dir.join(n)))
}

/// Refuses an output folder that holds files of the user's: it must not exist, be empty, or be an earlier
/// generation output, unless `force`. `command` names the command in the message (`m2dm generate`).
///
/// # Errors
/// [`Error::OutputDir`] saying what is in the way; a folder that cannot be read.
pub fn check_output_dir(out: &Path, force: bool, command: &str) -> Result<()> {
    if !out.exists() || force {
        return Ok(());
    }
    let refuse = |problem: String| Err(Error::OutputDir { dir: out.to_path_buf(), problem });
    if !out.is_dir() {
        return refuse("exists and is not a directory".to_owned());
    }
    let mut entries =
        std::fs::read_dir(out).map_err(|source| m2dm_core::Error::Read { path: out.to_path_buf(), source })?;
    if entries.next().is_some() && !is_generation_output(out) {
        return refuse(format!(
            "holds files that `{command}` did not write; choose a new or empty directory, or pass --force to write \
             into it (files named {} are replaced)",
            OUTPUT_FILES.join(", ")
        ));
    }
    Ok(())
}

/// The animation files of a generation folder: `motion.bvh`, `motion.glb` (their joints named by `rig`) and a
/// `motion.gif` of `gif_size` pixels a side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exports {
    /// Width and height of the GIF, pixels.
    pub gif_size: u32,
    /// The joint names of the BVH and the GLB.
    pub rig: RigNames,
}

impl Default for Exports {
    /// The command line's defaults: a 480-pixel GIF, t2m joint names.
    fn default() -> Exports {
        Exports { gif_size: render::RenderOptions::default().size, rig: RigNames::T2m }
    }
}

/// The animation files a generation folder holds beside its arrays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Animation {
    /// `motion.bvh`.
    Bvh,
    /// `motion.glb`.
    Glb,
    /// `motion.gif`.
    Gif,
}

impl Animation {
    /// All three.
    pub const ALL: [Animation; 3] = [Animation::Bvh, Animation::Glb, Animation::Gif];

    /// Its file name in the folder.
    pub fn file_name(self) -> &'static str {
        match self {
            Animation::Bvh => "motion.bvh",
            Animation::Glb => "motion.glb",
            Animation::Gif => "motion.gif",
        }
    }
}

/// Writes one animation file of `joints` (at `fps`) into `dir`, as `exports` says; `titles` caption the GIF.
///
/// # Errors
/// A file that cannot be written, captions out of order.
pub fn write_animation(
    dir: &Path,
    animation: Animation,
    joints: &Joints,
    fps: f32,
    exports: Exports,
    titles: &[(usize, String)],
) -> Result<()> {
    let (fps, rig, path) = (f64::from(fps), exports.rig, dir.join(animation.file_name()));
    match animation {
        Animation::Bvh => bvh::write_bvh(&path, joints, &bvh::BvhOptions { fps, names: rig, ..Default::default() })?,
        Animation::Glb => gltf::write_glb(&path, joints, &gltf::GltfOptions { fps, names: rig })?,
        Animation::Gif => {
            let options =
                render::RenderOptions { fps, titles: titles.to_vec(), size: exports.gif_size, ..Default::default() };
            render::render_gif(&path, joints, &options)?;
        }
    }
    Ok(())
}

/// Writes one motion's files into `dir` (created if missing): features, joints, tokens and `params`, and with
/// `exports` the BVH, the glTF binary and a GIF captioned with `titles` (`(first frame, caption)`).
///
/// # Errors
/// A file that cannot be written, captions out of order.
pub fn write_motion<B: Backend>(
    generator: &Generator<B>,
    motion: Motion,
    params: &impl Serialize,
    titles: Vec<(usize, String)>,
    dir: &Path,
    exports: Option<Exports>,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| m2dm_core::Error::Write { path: dir.to_path_buf(), source })?;
    let Motion { sampled, features, joints } = motion;
    let a = features.into_array();
    npy::write_f32(&dir.join("features.npy"), &a.shape, &a.data)?;
    let j = joints.clone().into_array();
    npy::write_f32(&dir.join("joints.npy"), &j.shape, &j.data)?;
    let tokens = Tokens {
        codebook_size: generator.codebook_size(),
        pad_id: generator.codebook_size(),
        tokens: &sampled.tokens,
        ids: &sampled.ids,
    };
    write_json(&dir.join("tokens.json"), &tokens)?;
    write_json(&dir.join("params.json"), params)?;
    if let Some(exports) = exports {
        for animation in Animation::ALL {
            write_animation(dir, animation, &joints, generator.layout().fps, exports, &titles)?;
        }
    }
    Ok(())
}

/// Writes `timeline.json` (`{"segments": [{"text", "start", "end"}]}`, frames) of a composed motion into `dir`.
///
/// # Errors
/// A file that cannot be written.
pub fn write_timeline(dir: &Path, segments: &[TimelineSegment]) -> Result<()> {
    write_json(&dir.join("timeline.json"), &Timeline { segments })
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let json = serde_json::to_string_pretty(value)
        .map_err(|e| m2dm_core::Error::invalid(path.display().to_string(), e.to_string()))?;
    Ok(npy::write_atomic(path, json.as_bytes())?)
}

/// The caption of a source motion: the text of the generation folder it comes from, else its file name.
pub fn source_caption(path: &Path) -> String {
    let params = path.is_dir().then(|| std::fs::read_to_string(path.join("params.json")).ok()).flatten();
    let text = params
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["text"].as_str().map(str::to_owned));
    text.unwrap_or_else(|| path.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned()))
}

/// The motion to edit or continue, `what` in messages (`--edit`): a generation folder (its `features.npy`), a
/// features `.npy` (T × `dim`), or a BVH file (imported with the built-in joint map its names select).
///
/// # Errors
/// [`Error::SourceFile`] naming the file and why it cannot be used.
pub fn read_source(path: &Path, what: &str, dim: usize) -> Result<Features> {
    let file = if path.is_dir() { path.join("features.npy") } else { path.to_path_buf() };
    let is_bvh = file.extension().is_some_and(|e| e.eq_ignore_ascii_case("bvh"));
    let fail = |hint: &'static str, source: Box<dyn std::error::Error + Send + Sync>| Error::SourceFile {
        what: what.to_owned(),
        path: file.clone(),
        hint,
        source,
    };
    if is_bvh {
        let imported = m2dm_motion_io::import::import_file(&file, None)
            .map_err(|e| fail(": a BVH of another skeleton needs `m2dm motion from-bvh --map` first", Box::new(e)))?;
        return Ok(imported.features);
    }
    npy::read_features(&file, dim).map_err(|e| fail("", Box::new(e)))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn only_an_earlier_generation_output_may_be_written_over() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        check_output_dir(&out, false, "m2dm generate").unwrap();
        std::fs::create_dir_all(&out).unwrap();
        check_output_dir(&out, false, "m2dm generate").unwrap();
        std::fs::write(out.join("params.json"), r#"{"generator": "m2dm compose"}"#).unwrap();
        std::fs::write(out.join("motion.gif"), b"GIF").unwrap();
        check_output_dir(&out, false, "m2dm generate").unwrap();
        std::fs::write(out.join("notes.txt"), b"mine").unwrap();
        let e = check_output_dir(&out, false, "m2dm generate").unwrap_err().to_string();
        assert!(e.contains("did not write") && e.contains("--force"), "{e}");
        check_output_dir(&out, true, "m2dm generate").unwrap();
        // Numbered sample folders, each an output.
        let many = dir.path().join("many");
        std::fs::create_dir_all(many.join("000")).unwrap();
        std::fs::write(many.join("000/params.json"), r#"{"generator": "m2dm generate"}"#).unwrap();
        assert!(is_generation_output(&many));
        std::fs::create_dir_all(many.join("001")).unwrap();
        assert!(!is_generation_output(&many), "an empty numbered folder is not an output");
    }
}
