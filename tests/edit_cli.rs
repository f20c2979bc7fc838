//! `m2dm generate --edit/--prefix` and `m2dm compose` with the shipped model: the files, the kept frames, the
//! timeline, a BVH clip as the source, and one-line errors naming the argument.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::path::{Path, PathBuf};

use common::cli::{m2dm, s, stderr};
use m2dm_core::npy;

fn features(dir: &Path) -> m2dm_core::array::F32Array {
    npy::read_f32(&dir.join("features.npy")).unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn fixture_bvh(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bvh").join(name)
}

#[test]
fn an_edit_and_a_continuation_keep_the_source_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let (src, edited, long) = (tmp.path().join("src"), tmp.path().join("edited"), tmp.path().join("long"));
    let text = "a person walks forward";
    let o = m2dm(&["generate", "--text", text, "--length", "120", "--steps", "10", "--no-render", "--out", s(&src)]);
    assert!(o.status.success(), "{}", stderr(&o));

    let args = ["generate", "--text", "a person jumps", "--edit", s(&src), "--span", "40:80", "--steps", "10"];
    let o = m2dm(&args.into_iter().chain(["--out", s(&edited)]).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (features(&src), features(&edited));
    assert_eq!(a.shape, b.shape);
    let row = a.shape[1];
    assert_eq!(a.data[..40 * row], b.data[..40 * row]);
    assert_eq!(a.data[80 * row..], b.data[80 * row..]);
    assert_ne!(a.data[40 * row..80 * row], b.data[40 * row..80 * row]);
    for f in ["joints.npy", "tokens.json", "motion.bvh", "motion.glb", "motion.gif"] {
        assert!(edited.join(f).is_file(), "{f}");
    }
    let params = json(&edited.join("params.json"));
    assert_eq!((params["span"].as_str(), params["frames"].as_u64()), (Some("40:80"), Some(120)));
    assert_eq!(params["source"].as_str(), Some(s(&src)));

    let args = ["generate", "--text", "a person runs", "--prefix", s(&src), "--length", "240", "--steps", "10"];
    let o = m2dm(&args.into_iter().chain(["--no-render", "--out", s(&long)]).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let c = features(&long);
    assert_eq!(c.shape, [240, row]);
    assert_eq!(c.data[..120 * row], a.data[..]);
    assert_eq!(json(&long.join("params.json"))["prefix_frames"], 120);
}

#[test]
fn a_bvh_clip_is_a_source() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("edited");
    let bvh = fixture_bvh("mocapbank.bvh");
    let args = ["generate", "--text", "a person waves", "--edit", s(&bvh), "--span", "8:24", "--steps", "10"];
    let o = m2dm(&args.into_iter().chain(["--no-render", "--out", s(&out)]).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let imported = m2dm_motion_io::import::import_file(&bvh, None).unwrap().features;
    let edited = features(&out);
    let row = imported.dim;
    assert_eq!(edited.shape, [imported.frames(), row]);
    assert_eq!(edited.data[..8 * row], imported.data[..8 * row]);
    assert_eq!(edited.data[24 * row..], imported.data[24 * row..]);
}

#[test]
fn a_timeline_of_prompts_becomes_one_motion_with_its_timeline() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("composed");
    let segments = ["a person walks forward:4s", "a person jumps:2s", "a person sits down:3s"];
    let o = m2dm(&["compose", "--steps", "10", "--out", s(&out)].into_iter().chain(segments).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let timeline = json(&out.join("timeline.json"));
    let spans: Vec<(u64, u64)> = timeline["segments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["start"].as_u64().unwrap(), s["end"].as_u64().unwrap()))
        .collect();
    assert_eq!(spans, [(0, 80), (80, 120), (120, 180)]);
    assert_eq!(timeline["segments"][1]["text"], "a person jumps");
    assert_eq!(features(&out).shape[0], 180);
    for f in ["joints.npy", "tokens.json", "params.json", "motion.bvh", "motion.glb", "motion.gif"] {
        assert!(out.join(f).is_file(), "{f}");
    }

    // The same from a TOML file, longer than the model's 196 frames.
    let file = tmp.path().join("timeline.toml");
    let toml = "[[segments]]\ntext = \"a person walks forward\"\nlength = \"8s\"\n\n[[segments]]\ntext = \"a person \
                jumps\"\nlength = 80\n";
    std::fs::write(&file, toml).unwrap();
    let long = tmp.path().join("long");
    let o = m2dm(&["compose", "--steps", "10", "--no-render", "--timeline", s(&file), "--out", s(&long)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(features(&long).shape[0], 240);
    assert_eq!(json(&long.join("timeline.json"))["segments"][1]["start"], 160);
}

#[test]
fn bad_edits_and_timelines_get_one_line_naming_the_argument() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    let o = m2dm(&["generate", "--text", "a person walks", "--length", "40", "--steps", "5", "--out", s(&src)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = tmp.path().join("out");
    let edit = |span: &str| {
        let o = m2dm(&["generate", "--text", "a person jumps", "--edit", s(&src), "--span", span, "--out", s(&out)]);
        assert!(!o.status.success());
        stderr(&o)
    };
    let e = edit("41:80");
    assert!(e.contains("--span") && e.contains("multiples of 4"), "{e}");
    let e = edit("20:44");
    assert!(e.contains("--span") && e.contains("ends past the source's 40 frames"), "{e}");
    let e = edit("0:40");
    assert!(e.contains("covers the whole source"), "{e}");
    let e = edit("forty");
    assert!(e.contains("--span") && e.contains("START:END"), "{e}");
    let missing = tmp.path().join("missing.npy");
    let o = m2dm(&["generate", "--text", "a", "--edit", s(&missing), "--span", "0:8", "--out", s(&out)]);
    assert!(!o.status.success() && stderr(&o).contains("missing.npy"), "{}", stderr(&o));
    let o = m2dm(&["generate", "--text", "a", "--edit", s(&src), "--span", "0:8", "--length", "40", "--out", s(&out)]);
    assert!(!o.status.success() && stderr(&o).contains("--length"), "{}", stderr(&o));
    let o = m2dm(&["compose", "--out", s(&out), "a person walks:4s", "a person jumps:2x"]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("segment 2") && e.contains("unknown unit"), "{e}");
    let o = m2dm(&["compose", "--out", s(&out), "a person walks"]);
    assert!(!o.status.success() && stderr(&o).contains("PROMPT:LENGTH"), "{}", stderr(&o));
    assert!(!out.exists(), "a refused command wrote {}", out.display());
}
