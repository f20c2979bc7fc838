//! The server's motions on disk: one folder per motion, named by a random id, in the server's own store folder,
//! bounded in count (the oldest is removed first).
//!
//! A motion's folder holds what `m2dm generate --no-render` writes (`features.npy`, `joints.npy`, `tokens.json`,
//! `params.json`); `motion.bvh`, `motion.glb` and `motion.gif` are made from its joints on the first download.
//! No request names a path: a download names an id, which must be 32 lowercase hex digits, and one of
//! [`Download`]'s file names, so nothing outside the store can be reached.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use burn::tensor::backend::Backend;
use m2dm_core::{Features, npy};
use m2dm_pipeline::folder::{self, Animation, Exports};
use m2dm_pipeline::{Generator, Motion};
use serde::{Deserialize, Serialize};

use crate::error::ApiError;

/// The file that marks a folder as a store of `m2dm serve`, which it may remove motions from.
pub const MARKER: &str = ".m2dm-studio";

/// A motion's id: 128 random bits, written as 32 lowercase hex digits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MotionId([u8; 16]);

impl MotionId {
    /// A new id from the operating system's random source.
    ///
    /// # Errors
    /// The OS gives no random bytes.
    pub fn random() -> std::io::Result<MotionId> {
        let mut bytes = [0u8; 16];
        getrandom::fill(&mut bytes).map_err(|e| std::io::Error::other(e.to_string()))?;
        Ok(MotionId(bytes))
    }

    /// The id written as 32 lowercase hex digits, else `None` (anything else, a path among them).
    pub fn parse(s: &str) -> Option<MotionId> {
        if s.len() != 32 || !s.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
            return None;
        }
        let mut bytes = [0u8; 16];
        for (i, byte) in bytes.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(MotionId(bytes))
    }
}

impl std::fmt::Display for MotionId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

/// The files a motion can be downloaded as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Download {
    /// `motion.bvh`.
    Bvh,
    /// `motion.glb`.
    Glb,
    /// `motion.gif`.
    Gif,
    /// `features.npy`.
    Features,
    /// `joints.npy`.
    Joints,
}

impl Download {
    /// Every download.
    pub const ALL: [Download; 5] = [Download::Bvh, Download::Glb, Download::Gif, Download::Features, Download::Joints];

    /// The file's name.
    pub fn name(self) -> &'static str {
        match self {
            Download::Bvh => "motion.bvh",
            Download::Glb => "motion.glb",
            Download::Gif => "motion.gif",
            Download::Features => "features.npy",
            Download::Joints => "joints.npy",
        }
    }

    /// The download a file name names, if any.
    pub fn from_name(name: &str) -> Option<Download> {
        Download::ALL.into_iter().find(|d| d.name() == name)
    }

    /// Its media type.
    pub fn content_type(self) -> &'static str {
        match self {
            Download::Bvh => "text/plain; charset=utf-8",
            Download::Glb => "model/gltf-binary",
            Download::Gif => "image/gif",
            Download::Features | Download::Joints => "application/octet-stream",
        }
    }
}

/// `params.json` of a stored motion: what made it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// `m2dm serve`.
    pub generator: String,
    /// `generate`, `edit`, `extend` or `compose`.
    pub kind: String,
    /// The prompt (a composed motion's prompts joined by ` / `).
    pub text: String,
    /// Seed.
    pub seed: u64,
    /// Reverse steps.
    pub steps: usize,
    /// Guidance scale.
    pub guidance: f32,
    /// Frames.
    pub frames: usize,
    /// The motion an edit or a continuation started from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// The frames an edit regenerated or a continuation added, `[start, end]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub span: Option<[usize; 2]>,
    /// The caption from each frame on, `(first frame, caption)`: the GIF's titles and the page's.
    pub captions: Vec<(usize, String)>,
}

/// Motions on disk, at most `capacity` of them.
#[derive(Debug)]
pub struct Store {
    root: PathBuf,
    capacity: usize,
    /// Oldest first.
    ids: Mutex<VecDeque<MotionId>>,
    /// Remove the whole folder when the store is dropped (a store the server made for itself).
    temporary: bool,
}

/// Why a store cannot be opened.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The folder holds files the server did not write.
    #[error(
        "{}: holds files that `m2dm serve` did not write; give --store a new or empty folder, or one an earlier \
         `m2dm serve` used",
        .0.display()
    )]
    NotOurs(PathBuf),
    /// A file error.
    #[error(transparent)]
    Io(#[from] m2dm_core::Error),
}

impl Store {
    /// Opens the store in `root`, creating it, or taking up the motions an earlier server left there; a folder
    /// with files of anyone else's is refused. `temporary`: remove the folder when the store is dropped.
    ///
    /// # Errors
    /// [`StoreError::NotOurs`]; a folder that cannot be made or read.
    pub fn open(root: &Path, capacity: usize, temporary: bool) -> Result<Store, StoreError> {
        let read = |source| m2dm_core::Error::Read { path: root.to_path_buf(), source };
        let write = |source| m2dm_core::Error::Write { path: root.to_path_buf(), source };
        if root.exists() && !root.join(MARKER).is_file() && std::fs::read_dir(root).map_err(read)?.next().is_some() {
            return Err(StoreError::NotOurs(root.to_path_buf()));
        }
        std::fs::create_dir_all(root).map_err(write)?;
        npy::write_atomic(&root.join(MARKER), b"motions of m2dm serve; the oldest are removed first\n")?;
        let mut found = Vec::new();
        for entry in std::fs::read_dir(root).map_err(read)?.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(".tmp-") {
                // A motion whose writing was cut off.
                let _ = std::fs::remove_dir_all(entry.path());
            } else if let Some(id) = MotionId::parse(&name)
                && entry.path().join("params.json").is_file()
            {
                let modified = entry.metadata().and_then(|m| m.modified()).ok();
                found.push((modified, id));
            }
        }
        found.sort_by_key(|(modified, _)| *modified);
        let store = Store {
            root: root.to_path_buf(),
            capacity: capacity.max(1),
            ids: Mutex::new(found.into_iter().map(|(_, id)| id).collect()),
            temporary,
        };
        store.evict();
        Ok(store)
    }

    /// The store's folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Motions stored.
    pub fn len(&self) -> usize {
        self.ids.lock().map_or(0, |ids| ids.len())
    }

    /// Whether no motion is stored.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether `id` is stored.
    pub fn contains(&self, id: MotionId) -> bool {
        self.ids.lock().is_ok_and(|ids| ids.contains(&id))
    }

    fn dir(&self, id: MotionId) -> PathBuf {
        self.root.join(id.to_string())
    }

    /// Writes a motion under a new id (into a hidden folder first, renamed when complete) and removes the oldest
    /// beyond the capacity.
    ///
    /// # Errors
    /// A file that cannot be written.
    pub fn save<B: Backend>(
        &self,
        generator: &Generator<B>,
        motion: Motion,
        params: &Params,
    ) -> Result<MotionId, ApiError> {
        let id = MotionId::random().map_err(|e| ApiError::internal(format!("no random id: {e}")))?;
        let partial = self.root.join(format!(".tmp-{id}"));
        let failed = |e: &dyn std::fmt::Display| ApiError::internal(format!("cannot store the motion: {e}"));
        folder::write_motion(generator, motion, params, Vec::new(), &partial, None).map_err(|e| failed(&e))?;
        std::fs::rename(&partial, self.dir(id)).map_err(|e| failed(&e))?;
        self.ids.lock().map_err(|_| ApiError::internal("the store's index is poisoned"))?.push_back(id);
        self.evict();
        Ok(id)
    }

    /// Removes the oldest motions beyond the capacity.
    fn evict(&self) {
        let Ok(mut ids) = self.ids.lock() else { return };
        while ids.len() > self.capacity {
            if let Some(old) = ids.pop_front() {
                let _ = std::fs::remove_dir_all(self.dir(old));
            }
        }
    }

    fn known(&self, id: MotionId) -> Result<PathBuf, ApiError> {
        if self.contains(id) {
            Ok(self.dir(id))
        } else {
            Err(ApiError::not_found(format!("no motion {id}: it never existed or was removed to make room")))
        }
    }

    /// A stored motion's features, for editing it.
    ///
    /// # Errors
    /// 404 for an id not stored; 500 for a file that does not read.
    pub fn features(&self, id: MotionId, dim: usize) -> Result<Features, ApiError> {
        let dir = self.known(id)?;
        npy::read_features(&dir.join("features.npy"), dim)
            .map_err(|e| ApiError::internal(format!("cannot read motion {id}: {e}")))
    }

    /// A stored motion's `params.json`.
    ///
    /// # Errors
    /// 404 for an id not stored; 500 for a file that does not read.
    pub fn params(&self, id: MotionId) -> Result<Params, ApiError> {
        let path = self.known(id)?.join("params.json");
        let text = std::fs::read_to_string(&path).map_err(|e| ApiError::internal(format!("motion {id}: {e}")))?;
        serde_json::from_str(&text).map_err(|e| ApiError::internal(format!("motion {id}: params.json: {e}")))
    }

    /// The path of a stored motion's file, made from its joints first if it is an export not made yet.
    ///
    /// # Errors
    /// 404 for an id not stored; 500 for a file that cannot be read or made.
    pub fn file(&self, id: MotionId, download: Download, fps: f32, joints: usize) -> Result<PathBuf, ApiError> {
        let dir = self.known(id)?;
        let path = dir.join(download.name());
        if path.is_file() {
            return Ok(path);
        }
        let failed = |e: &dyn std::fmt::Display| ApiError::internal(format!("cannot make {}: {e}", download.name()));
        let animation = match download {
            Download::Bvh => Animation::Bvh,
            Download::Glb => Animation::Glb,
            Download::Gif => Animation::Gif,
            Download::Features | Download::Joints => return Err(failed(&"the file is missing")),
        };
        let joints = npy::read_joints(&dir.join("joints.npy"), joints).map_err(|e| failed(&e))?;
        let titles = if animation == Animation::Gif { self.params(id)?.captions } else { Vec::new() };
        folder::write_animation(&dir, animation, &joints, fps, Exports::default(), &titles).map_err(|e| failed(&e))?;
        Ok(path)
    }
}

impl Drop for Store {
    fn drop(&mut self) {
        if self.temporary {
            let _ = std::fs::remove_dir_all(&self.root);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn an_id_is_32_lowercase_hex_digits_and_nothing_else() {
        let id = MotionId::random().unwrap();
        assert_eq!(MotionId::parse(&id.to_string()), Some(id));
        assert_ne!(MotionId::random().unwrap(), id);
        for bad in ["", "..", "../../etc/passwd", "0123456789abcdef0123456789abcde", "0123456789abcdef0123456789abcdeF"]
        {
            assert_eq!(MotionId::parse(bad), None, "{bad}");
        }
        assert_eq!(MotionId::parse("g123456789abcdef0123456789abcdef"), None);
        assert_eq!(MotionId::parse("+123456789abcdef0123456789abcdef"), None, "from_str_radix takes a sign");
    }

    #[test]
    fn downloads_are_a_fixed_list() {
        assert_eq!(Download::from_name("motion.bvh"), Some(Download::Bvh));
        for bad in ["params.json", "../motion.bvh", "motion.bvh/", "MOTION.BVH", ".m2dm-studio"] {
            assert_eq!(Download::from_name(bad), None, "{bad}");
        }
    }

    #[test]
    fn a_folder_of_someone_elses_is_refused_and_an_earlier_store_is_taken_up() {
        let dir = tempfile::tempdir().unwrap();
        let theirs = dir.path().join("theirs");
        std::fs::create_dir_all(&theirs).unwrap();
        std::fs::write(theirs.join("thesis.tex"), b"mine").unwrap();
        assert!(matches!(Store::open(&theirs, 4, false), Err(StoreError::NotOurs(_))));
        assert_eq!(std::fs::read(theirs.join("thesis.tex")).unwrap(), b"mine");

        let ours = dir.path().join("ours");
        let store = Store::open(&ours, 2, false).unwrap();
        assert!(store.is_empty());
        drop(store);
        // Three motion folders left by an earlier server (and a half-written one): the two newest are kept.
        let mut ids = Vec::new();
        for i in 0..3 {
            let id = MotionId::random().unwrap();
            std::fs::create_dir_all(ours.join(id.to_string())).unwrap();
            std::fs::write(ours.join(id.to_string()).join("params.json"), b"{}").unwrap();
            ids.push(id);
            if i < 2 {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        }
        std::fs::create_dir_all(ours.join(".tmp-partial")).unwrap();
        let store = Store::open(&ours, 2, false).unwrap();
        assert_eq!(store.len(), 2);
        assert!(!store.contains(ids[0]) && !ours.join(ids[0].to_string()).exists(), "the oldest is removed");
        assert!(store.contains(ids[1]) && store.contains(ids[2]));
        assert!(!ours.join(".tmp-partial").exists());
        assert!(
            store.file(MotionId::random().unwrap(), Download::Bvh, 20.0, 22).unwrap_err().message.contains("no motion")
        );
        drop(store);
        assert!(ours.is_dir(), "a store the user named is kept");

        let temporary = dir.path().join("temporary");
        drop(Store::open(&temporary, 2, true).unwrap());
        assert!(!temporary.exists(), "a store of the server's own is removed");
    }
}
