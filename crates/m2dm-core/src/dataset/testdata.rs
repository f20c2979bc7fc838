//! A tiny HumanML3D-style dataset directory for the tests, with optional corruptions.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use super::{Split, features_path, joints_path, texts_path};
use crate::layout::MotionLayout;
use crate::normalize::MeanStd;
use crate::npy;

/// One clip of the fixture.
pub struct TestClip {
    pub id: &'static str,
    pub frames: usize,
    pub captions: Vec<&'static str>,
}

/// Deliberate damage to the fixture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Corruption {
    /// `new_joint_vecs/000001.npy` loses its last 100 bytes.
    TruncatedNpy,
    /// `new_joint_vecs/000002.npy` holds a NaN.
    NanValue,
    /// `new_joint_vecs/000003.npy` is 251 wide.
    WrongWidth,
    /// `texts/000004.txt` is missing.
    MissingText,
    /// Line 2 of `texts/000005.txt` has a token without `/`.
    BadCaptionLine,
    /// `train.txt` line 7 lists `999999`, which has no motion.
    SplitIdNoMotion,
    /// `val.txt` is empty.
    EmptySplit,
    /// `Std.npy` is missing.
    MissingStd,
    /// `new_joints/000006.npy` has one frame more than its features.
    JointsMismatch,
}

impl Corruption {
    pub const ALL: [Corruption; 9] = [
        Corruption::TruncatedNpy,
        Corruption::NanValue,
        Corruption::WrongWidth,
        Corruption::MissingText,
        Corruption::BadCaptionLine,
        Corruption::SplitIdNoMotion,
        Corruption::EmptySplit,
        Corruption::MissingStd,
        Corruption::JointsMismatch,
    ];
}

pub const KICK: &str = "a man kicks something or someone with his left leg.#a/DET man/NOUN kick/VERB \
                        something/PRON or/CCONJ someone/PRON with/ADP his/DET left/ADJ leg/NOUN#0.0#0.0";

/// The clips: train 000001..000005 and 000007, val 000006, test 000008.
pub fn clips() -> Vec<TestClip> {
    vec![
        // Whole clip plus a sub-clip 50..120.
        TestClip {
            id: "000001",
            frames: 150,
            captions: vec![KICK, "a person jumps.#a/DET person/NOUN jump/VERB#2.5#6.0"],
        },
        // Two whole-clip captions, one of them nan#nan.
        TestClip {
            id: "000002",
            frames: 61,
            captions: vec![
                "the person walks forward.#the/DET person/NOUN walk/VERB forward/ADV#nan#nan",
                "someone strolls.#someone/PRON stroll/VERB#0.0#0.0",
            ],
        },
        // Too short.
        TestClip { id: "000003", frames: 30, captions: vec!["a short clip.#a/DET short/ADJ clip/NOUN#0.0#0.0"] },
        // Only sub-clips: 10..40 (too short) and 20..90.
        TestClip {
            id: "000004",
            frames: 120,
            captions: vec![
                "a person waves.#a/DET person/NOUN wave/VERB#0.5#2.0",
                "a person turns around.#a/DET person/NOUN turn/VERB around/ADV#1.0#4.5",
            ],
        },
        TestClip {
            id: "000005",
            frames: 45,
            captions: vec![
                "a person sits down.#a/DET person/NOUN sit/VERB down/ADV#0.0#0.0",
                "someone takes a seat.#someone/PRON take/VERB a/DET seat/NOUN#0.0#0.0",
            ],
        },
        // Too long.
        TestClip { id: "000006", frames: 210, captions: vec!["a long walk.#a/DET long/ADJ walk/NOUN#0.0#0.0"] },
        TestClip { id: "000007", frames: 80, captions: vec!["a person runs.#a/DET person/NOUN run/VERB#0.0#0.0"] },
        TestClip { id: "000008", frames: 100, captions: vec!["a person bows.#a/DET person/NOUN bow/VERB#0.0#0.0"] },
    ]
}

/// Raw feature value of frame `t`, dim `d` of clip number `clip` (1-based): every frame is recognisable.
pub fn raw_value(clip: usize, t: usize, d: usize) -> f32 {
    (clip * 1000 + t) as f32 + (d % 7) as f32
}

/// The fixture's normalisation statistics.
pub fn stats() -> MeanStd {
    let dim = MotionLayout::HUMANML3D.dim();
    MeanStd { mean: (0..dim).map(|d| d as f32 * 0.01).collect(), std: (0..dim).map(|d| 1.0 + (d % 3) as f32).collect() }
}

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A fixture directory, removed on drop.
pub struct TestDir {
    root: PathBuf,
    pub clips: Vec<TestClip>,
}

fn features(clip: usize, frames: usize, dim: usize) -> Vec<f32> {
    (0..frames).flat_map(|t| (0..dim).map(move |d| raw_value(clip, t, d))).collect()
}

impl TestDir {
    /// Build the fixture in a fresh temporary directory, damaged by `corruptions`.
    pub fn new(name: &str, corruptions: &[Corruption]) -> TestDir {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let root = std::env::temp_dir().join(format!("m2dm-dataset-{name}-{}-{n}", std::process::id()));
        if root.exists() {
            fs::remove_dir_all(&root).unwrap();
        }
        for sub in [super::FEATURES_DIR, super::JOINTS_DIR, super::TEXTS_DIR] {
            fs::create_dir_all(root.join(sub)).unwrap();
        }
        let layout = MotionLayout::HUMANML3D;
        let dim = layout.dim();
        let has = |c: Corruption| corruptions.contains(&c);
        let clips = clips();
        for (i, clip) in clips.iter().enumerate() {
            let no = i + 1;
            let path = features_path(&root, clip.id);
            let mut data = features(no, clip.frames, dim);
            if no == 2 && has(Corruption::NanValue) {
                data[5 * dim + 17] = f32::NAN;
            }
            if no == 3 && has(Corruption::WrongWidth) {
                npy::write_f32(&path, &[clip.frames, 251], &features(no, clip.frames, 251)).unwrap();
            } else {
                // Written raw: `write_f32` refuses the NaN that the corruption puts in.
                fs::write(&path, npy::to_bytes(&[clip.frames, dim], &data).unwrap()).unwrap();
            }
            if no == 1 && has(Corruption::TruncatedNpy) {
                let bytes = fs::read(&path).unwrap();
                fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
            }
            let joint_frames = if no == 6 && has(Corruption::JointsMismatch) { clip.frames + 1 } else { clip.frames };
            let joints = vec![0.5f32; joint_frames * layout.joints * 3];
            npy::write_f32(&joints_path(&root, clip.id), &[joint_frames, layout.joints, 3], &joints).unwrap();
            let mut lines: Vec<&str> = clip.captions.clone();
            if no == 5 && has(Corruption::BadCaptionLine) {
                lines[1] = "a person walks#walk VERB#0.0#0.0";
            }
            if !(no == 4 && has(Corruption::MissingText)) {
                fs::write(texts_path(&root, clip.id), lines.join("\n") + "\n").unwrap();
            }
        }
        let s = stats();
        s.save(&root).unwrap();
        if has(Corruption::MissingStd) {
            fs::remove_file(root.join("Std.npy")).unwrap();
        }
        let mut train = "000001\n000002\n000003\n000004\n000005\n000007\n".to_owned();
        if has(Corruption::SplitIdNoMotion) {
            train.push_str("999999\n");
        }
        fs::write(Split::Train.path(&root), train).unwrap();
        let val = if has(Corruption::EmptySplit) { "\n" } else { "000006\n" };
        fs::write(Split::Val.path(&root), val).unwrap();
        fs::write(Split::Test.path(&root), "000008\n").unwrap();
        TestDir { root, clips }
    }

    pub fn path(&self) -> &Path {
        &self.root
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.root);
    }
}
