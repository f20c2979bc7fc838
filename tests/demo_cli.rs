//! `m2dm demo` end to end with a micro plan (the numbers are meaningless at these sizes; the stages, the
//! report's structure and continuing a demo are heavy tests), and the demo's refusals. The demo's plan, stage
//! states and report are unit-tested in `m2dm_pipeline::demo`, the arguments of its training stages in
//! `src/cli/demo.rs`. The full plan's quality bar is measured by hand (README, issue notes): it takes about 12
//! minutes.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{m2dm, s, stderr};
use serde_json::{Value, json};

const ROWS: [&str; 5] = ["real", "vq_reconstruction", "linear", "static", "random_tokens"];
const METRICS: [&str; 7] =
    ["r_precision_top1", "r_precision_top2", "r_precision_top3", "fid", "mm_dist", "diversity", "mmodality"];

/// The smallest plan the demo takes (the numbers it reports are meaningless at these sizes).
fn micro_plan() -> Value {
    json!({
        "name": "micro", "seed": 3, "clips": 240, "vq_steps": 3, "diffusion_steps": 2, "evaluator_steps": 2,
        "replications": 1, "eval_items": 32, "eval_sampling_steps": 2, "mm_texts": 2, "mm_repeats": 2,
        "sample_steps": 2
    })
}

/// The short version of the heavy tests below, without training: a folder holding a demo of other settings, a bad
/// plan, and a folder that holds something else are refused before anything runs, and nothing is written.
#[test]
fn a_demo_of_other_settings_a_bad_plan_and_a_folder_of_other_files_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let micro = micro_plan();
    let plan = tmp.path().join("plan.json");
    std::fs::write(&plan, micro.to_string()).unwrap();
    // A folder that holds an earlier demo with the micro plan.
    let out = tmp.path().join("demo");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("demo.json"), micro.to_string()).unwrap();
    let o = m2dm(&["demo", "--out", s(&out), "--quick"]);
    assert!(!o.status.success() && stderr(&o).contains("other settings"), "{}", stderr(&o));
    let bad = tmp.path().join("bad.json");
    let mut b = micro.clone();
    b["eval_items"] = 16.into();
    std::fs::write(&bad, b.to_string()).unwrap();
    let o = m2dm(&["demo", "--out", s(&tmp.path().join("other")), "--plan", s(&bad)]);
    assert!(!o.status.success() && stderr(&o).contains("eval_items"), "{}", stderr(&o));
    let o = m2dm(&["demo", "--out", s(tmp.path()), "--plan", s(&plan)]);
    assert!(!o.status.success() && stderr(&o).contains("not empty"), "{}", stderr(&o));
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1, "nothing was written into the refused demo folder");
    assert!(!tmp.path().join("other").exists(), "nothing was written for the bad plan");
}

/// A demo with the micro plan in a new directory, checked to have run every stage: the directory, the plan file,
/// the plan and the demo's folder.
fn micro_demo() -> (tempfile::TempDir, std::path::PathBuf, Value, std::path::PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let plan = tmp.path().join("plan.json");
    let micro = micro_plan();
    std::fs::write(&plan, micro.to_string()).unwrap();
    let out = tmp.path().join("demo");
    let o = m2dm(&["demo", "--out", s(&out), "--plan", s(&plan)]);
    assert!(o.status.success(), "{}", stderr(&o));
    for stage in 1..=7 {
        assert!(stderr(&o).contains(&format!("[{stage}/7]")), "stage {stage} not shown: {}", stderr(&o));
    }
    (tmp, plan, micro, out)
}

#[test]
#[ignore = "heavy (the demo once, a minute unoptimised): scripts/test.sh --heavy runs it"]
fn the_demo_runs_every_stage_and_writes_its_report() {
    let (_tmp, _, micro, out) = micro_demo();

    let report: Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let rows = report["rows"].as_object().unwrap();
    let mut keys: Vec<&str> = rows.keys().map(String::as_str).collect();
    keys.sort_unstable();
    let mut expected = ROWS.to_vec();
    expected.sort_unstable();
    assert_eq!(keys, expected);
    for row in ROWS {
        for metric in METRICS {
            let v = &rows[row][metric];
            let generated = row == "linear" || row == "static";
            if metric == "mmodality" && !generated {
                assert!(v.is_null(), "{row}.{metric} should not be measured: {v}");
                continue;
            }
            let (mean, ci) = (v["mean"].as_f64().unwrap(), v["ci95"].as_f64().unwrap());
            assert!(mean.is_finite() && mean >= 0.0 && ci >= 0.0, "{row}.{metric} = {v}");
            if metric.starts_with("r_precision") {
                assert!(mean <= 1.0, "{row}.{metric} = {v}");
            }
        }
    }
    // R-Precision is cumulative over the top k.
    for row in ROWS {
        let r = |k: &str| rows[row][k]["mean"].as_f64().unwrap();
        assert!(r("r_precision_top1") <= r("r_precision_top2") && r("r_precision_top2") <= r("r_precision_top3"));
    }
    assert!(report["quality_bar"]["passed"].is_boolean());
    assert_eq!(report["plan"], micro);

    // Every sample's files exist, and REPORT.md links the GIFs and carries the table.
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("| row | pairs | R@1 |"), "{md}");
    let samples = report["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 4);
    for sample in samples {
        for key in ["gif", "bvh"] {
            let rel = sample[key].as_str().unwrap();
            assert!(out.join(rel).is_file(), "{rel} missing");
        }
        let gif = sample["gif"].as_str().unwrap();
        assert!(md.contains(&format!("]({gif})")), "REPORT.md does not link {gif}");
    }
    for run in ["vq", "linear", "static", "evaluator"] {
        assert!(out.join(run).join("model.mpk").is_file(), "{run}/model.mpk missing");
    }
    let static_config: Value =
        serde_json::from_slice(&std::fs::read(out.join("static").join("priorities.json")).unwrap()).unwrap();
    assert!(static_config.is_object() || static_config.is_array(), "the static run keeps its priorities");
    assert!(!out.join("linear").join("priorities.json").exists(), "the linear run has no priorities");
}

#[test]
#[ignore = "heavy (the demo three times, two minutes unoptimised): scripts/test.sh --heavy runs it"]
fn a_demo_run_again_keeps_every_stage_and_an_interrupted_one_resumes() {
    let (_tmp, plan, _, out) = micro_demo();

    let report: Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();

    // Again with the same plan: everything is kept, the report too.
    let o = m2dm(&["demo", "--out", s(&out), "--plan", s(&plan)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stderr(&o).matches("done already, kept").count(), 7, "{}", stderr(&o));
    let again: Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(again, report);

    // An interrupted stage: without the evaluator's final model, it resumes from its checkpoint, and the
    // evaluation runs again with the same numbers (everything is seeded).
    std::fs::remove_file(out.join("evaluator").join("model.mpk")).unwrap();
    let o = m2dm(&["demo", "--out", s(&out), "--plan", s(&plan)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("[6/7] evaluator, small, 2 steps: resuming from the last checkpoint"),
        "{}",
        stderr(&o)
    );
    let again: Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(again["rows"], report["rows"]);
}
