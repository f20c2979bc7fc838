//! Loading and validating HumanML3D / KIT-ML dataset directories.
//!
//! # Layout
//!
//! ```text
//! DIR/new_joint_vecs/ID.npy   float32 (T, D)     features (D = 263 at 20 fps, KIT: 251 at 12.5 fps)
//! DIR/new_joints/ID.npy       float32 (T, J, 3)  joint positions (optional; checked when present)
//! DIR/texts/ID.txt            one caption a line: caption#word/POS word/POS ...#start#end
//! DIR/Mean.npy, DIR/Std.npy   float32 (D,)
//! DIR/train.txt val.txt test.txt   one ID a line
//! ```
//!
//! # Loading rules
//!
//! [`MotionDataset::load`] follows HumanML3D's `Text2MotionDataset` (`data_loaders/humanml/data/dataset.py`
//! in the text-to-motion and T2M-GPT code):
//!
//! 1. Read the split's ids; for each, the features and the captions ([`texts`]).
//! 2. A clip is kept only if `min_frames <= T < max_frames_exclusive` (HumanML3D 40..200, KIT 24..200,
//!    [`MotionLayout::keeps_length`](crate::layout::MotionLayout::keeps_length)). A clip outside that
//!    range is dropped with all its captions, sub-clips included (as in the reference).
//! 3. Every caption with a time span becomes its own item, the sub-clip
//!    `floor(start·fps)..floor(end·fps)` ([`TimeSpan::frames`]), if the sub-clip passes the same filter.
//! 4. The whole clip is an item when at least one of its captions is a whole-clip caption (`0.0#0.0` or
//!    `nan#nan`); it carries all its whole-clip captions.
//! 5. Features are normalised with `Mean.npy` / `Std.npy` ([`MeanStd`](crate::normalize::MeanStd)).
//!
//! Batching ([`Batcher`]) then, per item and with a seeded RNG: picks one caption, cuts the motion to a
//! multiple of `unit_length` (4) frames at a random offset, and pads it with zeros to `window_frames`
//! (196), reporting the length; or crops a fixed window (for the VQ-VAE) with [`Batcher::crop`].
//!
//! Bad clips (a corrupt or missing `.npy`, non-finite values, a wrong width, a missing or malformed caption
//! file) are skipped and listed in the [`LoadReport`], found by the same code as [`check_dir`], which
//! checks a whole directory and reports every problem with its file and line.

mod batch;
mod check;
mod loader;
pub mod texts;

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

pub use batch::{Batch, Batcher, Epoch};
pub use check::{CheckReport, CheckSummary, Problem, ProblemKind, check_dir};
pub use loader::{LoadReport, MotionDataset, MotionItem, RawClip, Skipped};
pub use texts::{Caption, TimeSpan, Token};

/// Directory of the feature files, `DIR/new_joint_vecs/ID.npy`.
pub const FEATURES_DIR: &str = "new_joint_vecs";
/// Directory of the joint position files, `DIR/new_joints/ID.npy`.
pub const JOINTS_DIR: &str = "new_joints";
/// Directory of the caption files, `DIR/texts/ID.txt`.
pub const TEXTS_DIR: &str = "texts";

/// One of the standard splits, read from `DIR/<name>.txt`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Split {
    /// `train.txt`.
    Train,
    /// `val.txt`.
    Val,
    /// `test.txt`.
    Test,
}

impl Split {
    /// The three splits, in order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// The split's name (`train`, `val`, `test`).
    pub const fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// The split file in a dataset directory.
    pub fn path(self, dir: &Path) -> PathBuf {
        dir.join(format!("{}.txt", self.name()))
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Split {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "train" => Ok(Split::Train),
            "val" | "valid" | "validation" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            other => Err(format!("unknown split `{other}` (expected train, val or test)")),
        }
    }
}

/// The feature file of clip `id`.
pub fn features_path(dir: &Path, id: &str) -> PathBuf {
    dir.join(FEATURES_DIR).join(format!("{id}.npy"))
}

/// The joint position file of clip `id`.
pub fn joints_path(dir: &Path, id: &str) -> PathBuf {
    dir.join(JOINTS_DIR).join(format!("{id}.npy"))
}

/// The caption file of clip `id`.
pub fn texts_path(dir: &Path, id: &str) -> PathBuf {
    dir.join(TEXTS_DIR).join(format!("{id}.txt"))
}

/// Fingerprints of what a training run takes from the dataset in `dir` besides its clips: `Mean.npy`, `Std.npy`
/// and the split files, under the names `data/Mean.npy`, ..., `data/test.txt` (files that do not exist are left
/// out). A run records them when it starts and refuses to resume on a dataset whose statistics or splits differ.
pub fn fingerprints(dir: &Path) -> crate::Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    let splits = Split::ALL.map(|s| format!("{}.txt", s.name()));
    for name in ["Mean.npy", "Std.npy"].into_iter().chain(splits.iter().map(String::as_str)) {
        let path = dir.join(name);
        if path.is_file() {
            out.insert(format!("data/{name}"), crate::fingerprint::of_file(&path)?);
        }
    }
    Ok(out)
}

/// Whether a clip id from a split file is a plain file stem: not empty, no path separator, not `.` or `..`
/// (so `DIR/new_joint_vecs/ID.npy` stays inside the dataset).
pub fn is_valid_id(id: &str) -> bool {
    !id.is_empty() && id != "." && id != ".." && !id.contains(['/', '\\', '\0'])
}

#[cfg(test)]
pub(crate) mod testdata;
