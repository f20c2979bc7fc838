//! `m2dm metrics` end to end on the fixtures of `scripts/metrics_reference.py` (tests/fixtures/metrics/): the JSON
//! keys, the values against the Python reference, deterministic sampling, and clear errors for bad input.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{m2dm, s, stderr};
use std::path::{Path, PathBuf};

use m2dm_core::npy;
use m2dm_eval::{Embeddings, diversity, metric_rng_stream, multimodality};
use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/metrics").join(name)
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("expected.json")).unwrap()).unwrap()
}

/// `m2dm metrics` on the fixtures with `--gt gt` and extra arguments; its JSON output.
fn metrics(gt: &str, extra: &[&str]) -> Value {
    let (text, motion, gt) = (fixture("text.npy"), fixture("motion.npy"), fixture(gt));
    let mut args = vec!["metrics", "--text", s(&text), "--motion", s(&motion), "--gt", s(&gt)];
    args.extend_from_slice(extra);
    let o = m2dm(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn rel(a: &Value, b: &Value) -> f64 {
    (f(a) - f(b)).abs() / f(b).abs()
}

#[test]
fn json_has_exactly_the_keys_and_the_reference_values() {
    let want = expected();
    let mm = fixture("mm.npy");
    let out = metrics("gt.npy", &["--mm", s(&mm), "--diversity-times", "100", "--mm-times", "5", "--seed", "3"]);
    let mut keys: Vec<&str> = out.as_object().unwrap().keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(keys, ["diversity", "diversity_gt", "fid", "mm_dist", "mmodality", "r_precision"]);

    assert_eq!(out["r_precision"], want["r_precision"]);
    assert!(rel(&out["mm_dist"], &want["mm_dist"]) < 1e-12, "{} vs {}", out["mm_dist"], want["mm_dist"]);
    assert!(rel(&out["fid"], &want["fid"]["gt"]["fid"]) < 1e-4, "{} vs {}", out["fid"], want["fid"]["gt"]["fid"]);
    // The sampled metrics draw other pairs than numpy did. They are the library's draws from streams 0, 1, 2 of the
    // seed, and Diversity with all 100 rows of --motion (and 100 of the 200 of --gt) in random order is close to
    // the all-pairs mean, its expectation (std of the estimate about 1.5%).
    let load = |name: &str| npy::read_f32(&fixture(name)).unwrap().data;
    let (motion, gt, mm_data) = (load("motion.npy"), load("gt.npy"), load("mm.npy"));
    let view = |data| Embeddings::new(data, 16).unwrap();
    let draw = |stream| metric_rng_stream(3, stream);
    assert_eq!(f(&out["diversity"]), diversity(&view(&motion), 100, &mut draw(0)).unwrap());
    assert_eq!(f(&out["diversity_gt"]), diversity(&view(&gt), 100, &mut draw(1)).unwrap());
    assert_eq!(f(&out["mmodality"]), multimodality(&view(&mm_data), 5, 5, &mut draw(2)).unwrap());
    for key in ["diversity", "diversity_gt"] {
        let e = rel(&out[key], &want[key]["all_pairs_mean"]);
        assert!(e < 0.05, "{key}: {} vs all-pairs mean {} (rel {e})", out[key], want[key]["all_pairs_mean"]);
    }
    // The same seed gives the same values; another seed other sampled values and the same exact ones.
    let again = metrics("gt.npy", &["--mm", s(&mm), "--diversity-times", "100", "--mm-times", "5", "--seed", "3"]);
    assert_eq!(again, out);
    let other = metrics("gt.npy", &["--mm", s(&mm), "--diversity-times", "100", "--mm-times", "5", "--seed", "4"]);
    assert_ne!(other["diversity"], out["diversity"]);
    assert_ne!(other["diversity_gt"], out["diversity_gt"]);
    assert_eq!(
        (&other["r_precision"], &other["fid"], &other["mm_dist"]),
        (&out["r_precision"], &out["fid"], &out["mm_dist"])
    );
}

#[test]
fn without_mm_mmodality_is_null_and_the_near_singular_gt_matches_scipy() {
    let want = expected();
    let out = metrics("gt_near_singular.npy", &["--diversity-times", "100"]);
    assert_eq!(out["mmodality"], Value::Null);
    let w = &want["fid"]["gt_near_singular"]["fid"];
    assert!(rel(&out["fid"], w) < 1e-4, "{} vs {w}", out["fid"]);
    let out = metrics("gt_rank_deficient.npy", &["--diversity-times", "10"]);
    let w = &want["fid"]["gt_rank_deficient"]["fid"];
    assert!(rel(&out["fid"], w) < 1e-4, "{} vs {w}", out["fid"]);
}

/// Runs `m2dm metrics` with the given files, expecting failure; its stderr.
fn failure(text: &Path, motion: &Path, gt: &Path, extra: &[&str]) -> String {
    let mut args = vec!["metrics", "--text", s(text), "--motion", s(motion), "--gt", s(gt)];
    args.extend_from_slice(extra);
    let o = m2dm(&args);
    assert!(!o.status.success(), "should fail: {args:?}");
    assert!(o.stdout.is_empty(), "no JSON on failure");
    stderr(&o)
}

#[test]
fn bad_input_gets_a_clear_error_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let (text, motion, gt, mm) = (fixture("text.npy"), fixture("motion.npy"), fixture("gt.npy"), fixture("mm.npy"));
    let write = |name: &str, shape: &[usize], data: &[f32]| {
        let p = tmp.path().join(name);
        // Written raw: one of them holds a NaN, which m2dm itself never writes.
        std::fs::write(&p, npy::to_bytes(shape, data).unwrap()).unwrap();
        p
    };

    let missing = tmp.path().join("nope.npy");
    let e = failure(&text, &missing, &gt, &["--diversity-times", "50"]);
    assert!(e.contains("--motion") && e.contains("nope.npy"), "{e}");

    let narrow = write("narrow.npy", &[100, 8], &[0.5; 800]);
    let e = failure(&text, &motion, &narrow, &["--diversity-times", "50"]);
    assert!(e.contains("--gt") && e.contains("narrow.npy") && e.contains("width 8"), "{e}");
    let e = failure(&text, &narrow, &gt, &["--diversity-times", "50"]);
    assert!(e.contains("--motion") && e.contains("narrow.npy"), "{e}");

    let mut values = npy::read_f32(&motion).unwrap().data;
    values[37] = f32::NAN;
    let nan = write("nan.npy", &[100, 16], &values);
    let e = failure(&text, &nan, &gt, &["--diversity-times", "50"]);
    assert!(e.contains("--motion") && e.contains("nan.npy") && e.contains("finite"), "{e}");

    let few: Vec<f32> = npy::read_f32(&text).unwrap().data[..20 * 16].to_vec();
    let few_text = write("few_text.npy", &[20, 16], &few);
    let few_motion = write("few_motion.npy", &[20, 16], &few);
    let e = failure(&few_text, &few_motion, &gt, &["--diversity-times", "10"]);
    assert!(e.contains("R-Precision") && e.contains("few_text.npy") && e.contains("at least 32 rows, got 20"), "{e}");

    let e = failure(&text, &few_motion, &gt, &["--diversity-times", "10"]);
    assert!(e.contains("100 text embeddings but 20 motion embeddings"), "{e}");

    // 100 rows of --motion and the default of 300 pairs.
    let e = failure(&text, &motion, &gt, &[]);
    assert!(e.contains("Diversity of --motion") && e.contains("at least 300 rows, got 100"), "{e}");

    let flat = write("flat.npy", &[1600], &[0.25; 1600]);
    let e = failure(&text, &motion, &flat, &["--diversity-times", "50"]);
    assert!(e.contains("--gt") && e.contains("(N', D)"), "{e}");

    let e = failure(&text, &motion, &gt, &["--diversity-times", "50", "--mm", s(&mm), "--mm-times", "6"]);
    assert!(e.contains("MModality of --mm") && e.contains("mm.npy"), "{e}");
    let e = failure(&text, &motion, &gt, &["--diversity-times", "50", "--mm", s(&text)]);
    assert!(e.contains("--mm") && e.contains("(S, R, D)"), "{e}");

    let e = failure(&text, &motion, &gt, &["--batch", "0"]);
    assert!(e.contains("--batch"), "{e}");
}
