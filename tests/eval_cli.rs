//! `m2dm train evaluator` and `m2dm eval` end to end on a few synthetic clips with micro models (the numbers are
//! meaningless; the plumbing, the report's structure and the errors are what is tested).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::path::{Path, PathBuf};

use common::cli::{m2dm, s, stderr, stdout};
use serde_json::Value;

/// `--print-config` of `args`, with `edit` applied, written to `path`.
fn edited_config(args: &[&str], path: &Path, edit: impl FnOnce(&mut Value)) {
    let o = m2dm(args);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut c: Value = serde_json::from_slice(&o.stdout).unwrap();
    edit(&mut c);
    std::fs::write(path, serde_json::to_string_pretty(&c).unwrap()).unwrap();
}

fn ok(args: &[&str]) -> std::process::Output {
    let o = m2dm(args);
    assert!(o.status.success(), "m2dm {args:?}: {}", stderr(&o));
    o
}

/// `m2dm eval` of the run `diffusion` with the micro settings: 2 replications of 32 items, MModality 2 texts x 3, 2
/// sampling steps. The evaluator's path is item 4 and `--max-items`' value item 10.
fn eval_args<'a>(diffusion: &'a Path, evaluator: &'a Path, data: &'a Path) -> Vec<&'a str> {
    vec![
        "eval",
        "--model",
        s(diffusion),
        "--evaluator",
        s(evaluator),
        "--data",
        s(data),
        "--replications",
        "2",
        "--max-items",
        "32",
        "--mm-texts",
        "2",
        "--mm-repeats",
        "3",
        "--mm-times",
        "2",
        "--steps",
        "2",
    ]
}

/// Synthetic data, a micro VQ-VAE, a micro diffusion run and a micro evaluator.
fn setup(tmp: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let data = tmp.join("synth");
    ok(&["data", "synth", "--out", s(&data), "--clips", "240"]);
    let vq = tmp.join("vq");
    let vq_config = tmp.join("vq.json");
    edited_config(&["train", "vq", "--data", "x", "--out", "x", "--print-config"], &vq_config, |c| {
        for (k, v) in [("width", 16), ("encoder_layers", 1), ("decoder_layers", 1), ("ff_dim", 32)] {
            c["model"][k] = v.into();
        }
        for (k, v) in [("codebook_size", 16), ("code_dim", 8)] {
            c["model"][k] = v.into();
        }
        for (k, v) in [("window", 16), ("batch_size", 4), ("steps", 2), ("warmup_steps", 1), ("val_every", 2)] {
            c[k] = v.into();
        }
        c["val_batches"] = 1.into();
        c["checkpoint_every"] = 2.into();
    });
    ok(&["train", "vq", "--data", s(&data), "--out", s(&vq), "--config", s(&vq_config)]);
    let diffusion = tmp.join("diffusion");
    let d_config = tmp.join("diffusion.json");
    std::fs::write(
        &d_config,
        r#"{"batch_size": 4, "steps": 2, "warmup_steps": 1, "log_every": 1, "val_every": 2, "val_batches": 1,
            "checkpoint_every": 2}"#,
    )
    .unwrap();
    ok(&["train", "diffusion", "--vq", s(&vq), "--data", s(&data), "--out", s(&diffusion), "--config", s(&d_config)]);
    let evaluator = tmp.join("evaluator");
    let e_config = tmp.join("evaluator.json");
    edited_config(&["train", "evaluator", "--data", "x", "--out", "x", "--print-config"], &e_config, |c| {
        for k in [
            "dim_word",
            "dim_text_hidden",
            "dim_coemb_hidden",
            "dim_motion_hidden",
            "dim_movement_enc_hidden",
            "dim_movement_latent",
        ] {
            c["model"][k] = 8.into();
        }
        for (k, v) in [("batch_size", 8), ("steps", 3), ("log_every", 1), ("val_every", 3), ("val_batches", 1)] {
            c[k] = v.into();
        }
        c["checkpoint_every"] = 2.into();
    });
    let o = ok(&["train", "evaluator", "--data", s(&data), "--out", s(&evaluator), "--config", s(&e_config)]);
    let summary: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["steps"], 3);
    assert_eq!(summary["validation"]["r_precision"].as_array().unwrap().len(), 3);
    for f in ["config.json", "words.json", "Mean.npy", "Std.npy", "log.jsonl", "model.mpk", "checkpoint/state.json"] {
        assert!(evaluator.join(f).exists(), "{f} missing");
    }
    (data, diffusion, evaluator)
}

#[test]
fn train_an_evaluator_and_run_the_protocol() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, diffusion, evaluator) = setup(tmp.path());

    // A finished evaluator run is not overwritten; resuming it does no new step.
    let o = m2dm(&["train", "evaluator", "--data", s(&data), "--out", s(&evaluator)]);
    assert!(!o.status.success() && stderr(&o).contains("already holds a run"), "{}", stderr(&o));
    let o = ok(&["train", "evaluator", "--data", s(&data), "--out", s(&evaluator), "--resume"]);
    assert_eq!(serde_json::from_slice::<Value>(&o.stdout).unwrap()["new_steps"], 0);

    let args = eval_args(&diffusion, &evaluator, &data);
    let o = ok(&args);
    let report: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let rows: Vec<&str> = report["rows"].as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(rows, ["real", "reconstruction", "generated"]);
    for row in report["rows"].as_array().unwrap() {
        assert_eq!(row["replications"], 2);
        assert_eq!(row["pairs"], 32.0);
        let r1 = &row["r_precision"][0];
        assert!((0.0..=1.0).contains(&r1["mean"].as_f64().unwrap()) && r1["conf"].as_f64().unwrap() >= 0.0, "{row}");
        assert!(row["fid"]["mean"].as_f64().unwrap().is_finite());
    }
    assert!(report["rows"][0]["mmodality"].is_null());
    assert!(report["rows"][2]["mmodality"]["mean"].as_f64().unwrap() >= 0.0);
    let buckets: Vec<&str> =
        report["buckets"].as_array().unwrap().iter().map(|b| b["bucket"].as_str().unwrap()).collect();
    assert_eq!(buckets, ["short", "medium", "long"]);
    let bucket_pairs: f64 =
        report["buckets"].as_array().unwrap().iter().map(|b| b["rows"][0]["pairs"].as_f64().unwrap()).sum();
    assert_eq!(bucket_pairs, 32.0, "every pair is in one bucket");
    assert_eq!(report["settings"]["replications"], 2);
    assert_eq!(report["settings"]["sampling_steps"], 2);
    // The paper's protocol by default: free lengths, Guo's random crop.
    assert_eq!((&report["settings"]["lengths"], &report["settings"]["random_crop"]), (&"free".into(), &true.into()));
    assert!(report["settings"]["empty_free_samples"].as_u64().is_some());
    assert!(stderr(&o).contains("| real | 32 |"), "{}", stderr(&o));

    // Only the real and reconstruction rows; ground-truth lengths and no crop jitter are recorded, and without the
    // jitter the real row's draws change (its R-Precision or FID differs from the jittered one's).
    let mut short = args.to_vec();
    short.extend(["--no-generated", "--lengths", "gt", "--no-random-crop"]);
    let plain: Value = serde_json::from_str(&stdout(&ok(&short))).unwrap();
    assert_eq!(plain["rows"].as_array().unwrap().len(), 2);
    assert_eq!(
        (&plain["settings"]["lengths"], &plain["settings"]["random_crop"]),
        (&"ground_truth".into(), &false.into())
    );
    assert_ne!(plain["rows"][0]["fid"], report["rows"][0]["fid"], "the random crop changed nothing");

    // A directory that is no evaluator, and too few items for a batch, are clear errors.
    let mut bad = args.to_vec();
    bad[4] = s(&data);
    let o = m2dm(&bad);
    assert!(!o.status.success() && stderr(&o).contains("cannot load the evaluator"), "{}", stderr(&o));
    let mut few = args.to_vec();
    few[10] = "16";
    let o = m2dm(&few);
    assert!(!o.status.success() && stderr(&o).contains("batches of 32"), "{}", stderr(&o));
}

#[test]
#[ignore = "heavy (several evaluations, a minute unoptimised): scripts/test.sh --heavy runs it"]
fn the_protocol_is_seeded_and_scores_runs_side_by_side_composed_and_paraphrased() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, diffusion, evaluator) = setup(tmp.path());
    let args = eval_args(&diffusion, &evaluator, &data);
    let report: Value = serde_json::from_str(&stdout(&ok(&args))).unwrap();

    // The same seed gives the same report (up to the time taken).
    let again: Value = serde_json::from_str(&stdout(&ok(&args))).unwrap();
    assert_eq!(again["rows"], report["rows"]);

    // Two runs side by side (the same one twice: the same samples, so the same R-Precision, FID and MModality),
    // and the random-token row.
    let mut two = args.to_vec();
    two.extend(["--model", s(&diffusion), "--name", "first", "--name", "second", "--random-tokens"]);
    let both: Value = serde_json::from_str(&stdout(&ok(&two))).unwrap();
    let names: Vec<&str> = both["rows"].as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["real", "reconstruction", "first", "second", "random_tokens"]);
    for metric in ["r_precision", "fid", "mm_dist", "mmodality"] {
        assert_eq!(both["rows"][2][metric], both["rows"][3][metric], "{metric}");
    }
    assert_eq!(both["rows"][2]["fid"], report["rows"][2]["fid"], "a second run does not change the first's samples");
    assert!(both["rows"][4]["mmodality"].is_null());
    assert!(both["rows"][4]["fid"]["mean"].as_f64().unwrap() > 0.0);
    // Composed timelines: a row per run, each item scored on its own segment; the other rows are unchanged.
    let mut composed = args.to_vec();
    composed.push("--composed");
    let with: Value = serde_json::from_str(&stdout(&ok(&composed))).unwrap();
    let name = report["rows"][2]["name"].as_str().unwrap();
    assert_eq!(with["rows"][3]["name"], format!("{name} composed"));
    assert_eq!(with["rows"].as_array().unwrap().len(), 4);
    for k in 0..3 {
        assert_eq!(with["rows"][k], report["rows"][k], "row {k}");
    }
    let r3 = with["rows"][3]["r_precision"][2]["mean"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&r3) && with["rows"][3]["mmodality"].is_null(), "{}", with["rows"][3]);
    let mut unnamed = two.clone();
    unnamed.truncate(args.len() + 2);
    unnamed.push("--name");
    unnamed.push("only-one");
    let o = m2dm(&unnamed);
    assert!(!o.status.success() && stderr(&o).contains("one name per run"), "{}", stderr(&o));

    // Paraphrases: generating from each caption itself gives the same report; from other words, other generated
    // rows but the same real rows; a caption without a paraphrase, or an empty one, is named.
    let mut captions = std::collections::BTreeSet::new();
    for id in std::fs::read_to_string(data.join("test.txt")).unwrap().split_whitespace() {
        for line in std::fs::read_to_string(data.join("texts").join(format!("{id}.txt"))).unwrap().lines() {
            captions.insert(line.split('#').next().unwrap().to_owned());
        }
    }
    let write = |name: &str, f: &dyn Fn(&str) -> String| {
        let map: serde_json::Map<String, Value> = captions.iter().map(|c| (c.clone(), Value::from(f(c)))).collect();
        let path = tmp.path().join(name);
        std::fs::write(&path, serde_json::to_string(&map).unwrap()).unwrap();
        path
    };
    let identity = write("identity.json", &|c| c.to_owned());
    let mut para = args.to_vec();
    para.extend(["--paraphrases", s(&identity)]);
    let same: Value = serde_json::from_str(&stdout(&ok(&para))).unwrap();
    assert_eq!(same["rows"], report["rows"]);
    assert_eq!(
        (same["settings"]["paraphrased"].as_bool(), report["settings"]["paraphrased"].as_bool()),
        (Some(true), Some(false))
    );
    let reworded = write("reworded.json", &|_| "somebody stands idle".to_owned());
    *para.last_mut().unwrap() = s(&reworded);
    let other: Value = serde_json::from_str(&stdout(&ok(&para))).unwrap();
    assert_eq!(other["rows"][0], report["rows"][0], "the real row reads the original captions");
    assert_ne!(other["rows"][2]["fid"], report["rows"][2]["fid"], "the generated row reads the paraphrases");
    let first = captions.iter().next().unwrap().clone();
    let empty = write("empty.json", &|c| if c == first { String::new() } else { c.to_owned() });
    *para.last_mut().unwrap() = s(&empty);
    let o = m2dm(&para);
    assert!(!o.status.success() && stderr(&o).contains("is empty"), "{}", stderr(&o));
    let mut missing: serde_json::Map<String, Value> = serde_json::Map::new();
    missing.insert("a caption of no test item".into(), "words".into());
    let path = tmp.path().join("missing.json");
    std::fs::write(&path, serde_json::to_string(&missing).unwrap()).unwrap();
    *para.last_mut().unwrap() = s(&path);
    let o = m2dm(&para);
    assert!(!o.status.success() && stderr(&o).contains("no paraphrase of"), "{}", stderr(&o));
}
