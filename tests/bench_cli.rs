//! `m2dm bench vq`: the JSON report has its keys and sane values (no timing assertions: the
//! numbers depend on the machine, and this is a debug binary).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{m2dm, s, stderr};

fn positive(v: &serde_json::Value, key: &str) -> f64 {
    let x = v[key].as_f64().unwrap_or_else(|| panic!("{key} missing or not a number in {v}"));
    assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    x
}

/// The tiny preset at the default batch 32 × 64 frames, one timed step and no warm-up (a few seconds in a debug
/// build); a small synthetic tokenising set in memory.
#[test]
fn bench_vq_reports_step_timings_and_tokenising_throughput() {
    let o = m2dm(&["bench", "vq", "--preset", "tiny", "--iters", "1", "--warmup", "0", "--clips", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["bench"], "vq");
    assert_eq!(r["preset"], "tiny");
    assert!(r["backend"].is_string());
    let step = &r["train_step"];
    assert_eq!((step["batch"].as_u64(), step["frames"].as_u64()), (Some(32), Some(64)));
    assert_eq!((step["iters"].as_u64(), step["warmup"].as_u64()), (Some(1), Some(0)));
    let median = positive(step, "median_s");
    // One timed step: every summary is that step's time.
    for key in ["mean_s", "min_s", "max_s"] {
        assert_eq!(positive(step, key), median, "{key}");
    }
    assert!((positive(step, "steps_per_s") * median - 1.0).abs() < 1e-9);
    positive(step, "last_loss");
    // The tiny model on 263-dim features has tens of thousands of parameters, not millions.
    let params = step["params"].as_u64().unwrap();
    assert!((10_000..1_000_000).contains(&params), "{params}");

    let tok = &r["tokenize"];
    assert_eq!(tok["clips"].as_u64(), Some(3), "{tok}");
    let items = tok["items"].as_u64().unwrap();
    assert!(items >= 3, "whole clips and sub-clips: {items}");
    // 40 to 196 frames per item at 4 frames per token.
    let tokens = tok["tokens"].as_u64().unwrap();
    assert!((10 * items..=49 * items).contains(&tokens), "{tokens} tokens for {items} items");
    let seconds = positive(tok, "seconds");
    assert!((positive(tok, "tokens_per_s") * seconds - tokens as f64).abs() < 1e-6 * tokens as f64);
    positive(tok, "clips_per_s");
    assert!(tok["source"].as_str().unwrap().starts_with("synthetic"));
    if cfg!(target_os = "linux") {
        assert!(positive(&r, "peak_rss_mib") >= positive(step, "peak_rss_mib"));
    }
}

#[test]
fn bench_vq_tokenises_a_dataset_directory_and_rejects_bad_sizes() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    assert!(m2dm(&["data", "synth", "--out", s(&data), "--clips", "10"]).status.success());
    let o =
        m2dm(&["bench", "vq", "--iters", "1", "--warmup", "0", "--batch", "1", "--frames", "8", "--data", s(&data)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // Every split: the clips of train, val and test together.
    assert_eq!(r["tokenize"]["clips"].as_u64(), Some(10), "{}", r["tokenize"]);
    assert_eq!(r["tokenize"]["source"].as_str(), Some(s(&data)));

    let o = m2dm(&["bench", "vq", "--frames", "30", "--no-tokenize"]);
    assert!(!o.status.success() && stderr(&o).contains("multiple of the downsampling rate 4"), "{}", stderr(&o));
    let o = m2dm(&["bench", "vq", "--iters", "0"]);
    assert!(!o.status.success() && stderr(&o).contains("--iters"), "{}", stderr(&o));
}

/// The tiny diffusion preset: one timed sampling call of 4 motions with 5 of the 100 steps, and one training step at
/// batch 32 (fresh weights, debug build: a few seconds).
#[test]
fn bench_diffusion_reports_sampling_latency_and_the_training_step() {
    let o = m2dm(&["bench", "diffusion", "--iters", "1", "--warmup", "0", "--steps", "5", "--batch", "4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["bench"], "diffusion");
    assert_eq!(r["preset"], "tiny");
    assert!(r["backend"].is_string());
    assert_eq!(
        (r["codes"].as_u64(), r["max_tokens"].as_u64(), r["diffusion_steps"].as_u64()),
        (Some(256), Some(49), Some(100))
    );
    let params = &r["params"];
    let (denoiser, text, total) = (
        params["denoiser"].as_u64().unwrap(),
        params["text_encoder"].as_u64().unwrap(),
        params["total"].as_u64().unwrap(),
    );
    assert_eq!(denoiser + text, total);
    // Width 64, 2 layers: about a hundred thousand parameters each, not millions.
    assert!((50_000..1_000_000).contains(&denoiser) && (10_000..1_000_000).contains(&text), "{params}");

    let s = &r["sample"];
    assert_eq!((s["batch"].as_u64(), s["steps"].as_u64(), s["iters"].as_u64()), (Some(4), Some(5), Some(1)));
    assert_eq!((s["warmup"].as_u64(), s["guidance"].as_f64()), (Some(0), Some(1.0)));
    let (call, motion) = (&s["per_call"], &s["per_motion"]);
    let median = positive(call, "median_s");
    for key in ["mean_s", "min_s", "max_s"] {
        assert_eq!(positive(call, key), median, "{key}: one timed call");
        assert!((positive(motion, key) * 4.0 - median).abs() < 1e-9 * median, "{key}: a quarter of the call");
    }
    assert!((positive(call, "calls_per_s") * median - 1.0).abs() < 1e-9);
    assert!((positive(motion, "motions_per_s") * median - 4.0).abs() < 1e-9);
    let tokens = positive(s, "mean_tokens");
    assert!(tokens <= 49.0, "{tokens}");

    let step = &r["train_step"];
    assert_eq!((step["batch"].as_u64(), step["tokens"].as_u64()), (Some(32), Some(49)));
    assert_eq!((step["iters"].as_u64(), step["warmup"].as_u64()), (Some(1), Some(0)));
    let median = positive(step, "median_s");
    assert!((positive(step, "steps_per_s") * median - 1.0).abs() < 1e-9);
    positive(step, "last_loss");
    if cfg!(target_os = "linux") {
        let peak = positive(&r, "peak_rss_mib");
        assert!(peak >= positive(s, "peak_rss_mib") && peak >= positive(step, "peak_rss_mib"));
    }
}

#[test]
fn bench_diffusion_parts_can_be_left_out_and_bad_settings_are_errors() {
    let o = m2dm(&[
        "bench",
        "diffusion",
        "--iters",
        "1",
        "--warmup",
        "0",
        "--no-sample",
        "--train-batch",
        "2",
        "--codes",
        "16",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(r["sample"].is_null(), "{r}");
    assert_eq!((r["codes"].as_u64(), r["train_step"]["batch"].as_u64()), (Some(16), Some(2)));
    let o = m2dm(&["bench", "diffusion", "--iters", "1", "--warmup", "0", "--no-train", "--steps", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(r["train_step"].is_null() && r["sample"]["steps"].as_u64() == Some(1), "{r}");

    for (args, needle) in [
        (&["--steps", "0"][..], "--steps 0"),
        (&["--steps", "101"][..], "1..=100"),
        (&["--no-sample", "--no-train"][..], "nothing to time"),
        (&["--iters", "0"][..], "--iters"),
        (&["--codes", "0"][..], "--codes"),
    ] {
        let o = m2dm(&[&["bench", "diffusion"][..], args].concat());
        assert!(!o.status.success() && stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
}
