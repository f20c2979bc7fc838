//! `m2dm priority static|dynamic|plot` end to end on a few synthetic clips with a micro VQ-VAE and a micro agent
//! (the numbers are meaningless; the plumbing, the file format and the checks are what is tested).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::path::Path;

use common::cli::{m2dm, s, stderr};
use common::micro::micro_vq;
use m2dm_core::tokens::{TokenFile, token_path};

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The occurrence-weighted mean of the code scores over the training tokens.
fn weighted_mean(priority: &serde_json::Value, vq: &Path) -> f64 {
    let scores: Vec<f64> = priority["scores"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let tokens = TokenFile::read(&token_path(vq, "train")).unwrap();
    let all: Vec<u32> = tokens.sequences().flatten().copied().collect();
    all.iter().map(|&t| scores[t as usize]).sum::<f64>() / all.len() as f64
}

#[test]
fn static_and_dynamic_priorities_and_their_plots_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, vq) = micro_vq(tmp.path());
    let out = tmp.path().join("PRIORITY.json");

    // Static: tokenises first, writes the file with its method, measure, VQ run and codebook size.
    let o = m2dm(&["priority", "static", "--vq", s(&vq), "--data", s(&data), "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(token_path(&vq, "train").is_file());
    let p = read_json(&out);
    assert_eq!((p["method"].as_str(), p["measure"].as_str()), (Some("static"), Some("self_information")));
    assert_eq!(p["codebook_size"], 32);
    assert_eq!(p["vq_run"].as_str(), Some(s(&vq)));
    assert_eq!(p["scores"].as_array().unwrap().len(), 33);
    assert!((weighted_mean(&p, &vq) - 1.0).abs() < 1e-4);
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!((summary["weighted_mean"].as_f64().unwrap() - 1.0).abs() < 1e-4);

    // Nothing is overwritten without --force; the entropy term is the other measure.
    let o = m2dm(&["priority", "static", "--vq", s(&vq), "--data", s(&data), "--out", s(&out)]);
    assert!(!o.status.success() && stderr(&o).contains("--force"), "{}", stderr(&o));
    let entropy = tmp.path().join("ENTROPY.json");
    let o = m2dm(&[
        "priority",
        "static",
        "--vq",
        s(&vq),
        "--data",
        s(&data),
        "--measure",
        "entropy-term",
        "--out",
        s(&entropy),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(read_json(&entropy)["measure"], "entropy_term");

    // The static file is accepted by the diffusion trainer (its config check runs before training).
    let o = m2dm(&[
        "train",
        "diffusion",
        "--vq",
        s(&vq),
        "--data",
        s(&data),
        "--priority",
        s(&out),
        "--out",
        "unused",
        "--print-config",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));

    // Dynamic, with a micro agent.
    let config = tmp.path().join("agent.json");
    let micro = r#"{"policy": {"codebook_size": 0, "max_tokens": 8, "d_model": 16, "layers": 1, "heads": 2, "ff_dim": 32,
        "dropout": 0.0},
        "steps": 3, "batch_size": 2, "rollouts": 2, "warmup_steps": 1, "log_every": 1, "eval_every": 2,
        "eval_sequences": 3, "random_orders": 1, "checkpoint_every": 2}"#;
    std::fs::write(&config, micro).unwrap();
    let dynamic = tmp.path().join("DYNAMIC.json");
    let o = m2dm(&[
        "priority",
        "dynamic",
        "--vq",
        s(&vq),
        "--data",
        s(&data),
        "--out",
        s(&dynamic),
        "--config",
        s(&config),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let p = read_json(&dynamic);
    assert_eq!((p["method"].as_str(), p["measure"].as_str()), (Some("dynamic"), Some("mean_masking_step")));
    assert_eq!(p["scores"].as_array().unwrap().len(), 33);
    assert!((weighted_mean(&p, &vq) - 1.0).abs() < 1e-4, "mean masking step normalised to 1");
    let agent = tmp.path().join("DYNAMIC-agent");
    for f in ["config.json", "log.jsonl", "model.mpk", "evaluation.json", "checkpoint/state.json"] {
        assert!(agent.join(f).exists(), "{f} missing");
    }
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let e = &report["training"]["evaluation"];
    let held_out = e["sequences"].as_u64().unwrap();
    assert!((1..=3).contains(&held_out), "at most eval_sequences held-out episodes: {e}");
    for who in ["agent", "random", "greedy"] {
        assert!(e[who]["cumulative"].as_f64().unwrap() > 0.0, "{who}: {e}");
    }
    let log = std::fs::read_to_string(agent.join("log.jsonl")).unwrap();
    assert!(log.contains("\"kind\":\"train\"") && log.contains("\"kind\":\"eval\""), "{log}");

    // A finished agent resumes without a new step; a second run in the same place is refused.
    let o = m2dm(&["priority", "dynamic", "--vq", s(&vq), "--data", s(&data), "--out", s(&dynamic), "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["training"]["new_steps"], 0);
    let o = m2dm(&[
        "priority",
        "dynamic",
        "--vq",
        s(&vq),
        "--data",
        s(&data),
        "--out",
        s(&dynamic),
        "--config",
        s(&config),
        "--force",
    ]);
    assert!(!o.status.success() && stderr(&o).contains("already holds a run"), "{}", stderr(&o));

    // Plots.
    let plots = tmp.path().join("plots");
    let o = m2dm(&["priority", "plot", s(&dynamic), "--out", s(&plots)]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["histogram.png", "schedules.png", "plot.json"] {
        assert!(plots.join(f).is_file(), "{f} missing");
    }
    assert_eq!(&std::fs::read(plots.join("schedules.png")).unwrap()[1..4], b"PNG");
    let plotted = read_json(&plots.join("plot.json"));
    let groups: Vec<&str> = plotted["codes"].as_array().unwrap().iter().map(|c| c["group"].as_str().unwrap()).collect();
    assert!(groups.contains(&"low") && groups.contains(&"middle") && groups.contains(&"high"), "{groups:?}");

    // Bad files are refused with their name.
    let bad = tmp.path().join("BAD.json");
    std::fs::write(
        &bad,
        r#"{"scores": [1.0, 1.0], "method": "static", "measure": "self_information", "codebook_size": 2}"#,
    )
    .unwrap();
    let o = m2dm(&["priority", "plot", s(&bad), "--out", s(&plots)]);
    assert!(!o.status.success() && stderr(&o).contains("BAD.json"), "{}", stderr(&o));
}
