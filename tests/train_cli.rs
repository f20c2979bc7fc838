//! `m2dm train vq`, `m2dm tokenize` and `m2dm vq reconstruct` end to end on a few synthetic
//! clips with a micro model (the numbers are meaningless; the plumbing is what is tested).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{fixture, m2dm, s, stderr};
use common::micro::{micro_config, micro_diffusion_config, micro_vq};
use m2dm_core::npy;
use m2dm_core::tokens::{TokenFile, token_path};

#[test]
fn train_tokenize_and_reconstruct_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    let run = tmp.path().join("vq");
    let config = tmp.path().join("vq.json");
    assert!(m2dm(&["data", "synth", "--out", s(&data), "--clips", "20"]).status.success());
    micro_config(&config);

    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&run), "--config", s(&config)]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["config.json", "log.jsonl", "model.mpk", "Mean.npy", "Std.npy", "checkpoint/state.json"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["steps"], 4);
    assert!(summary["validation"]["mpjpe_mm"].as_f64().unwrap() > 0.0);

    // The run is not overwritten; resuming a finished run does no new step.
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&run), "--config", s(&config)]);
    assert!(!o.status.success() && stderr(&o).contains("already holds a run"), "{}", stderr(&o));
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&run), "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["new_steps"], 0);

    let o = m2dm(&["tokenize", "--vq", s(&run), "--data", s(&data)]);
    assert!(o.status.success(), "{}", stderr(&o));
    for split in ["train", "val", "test"] {
        let file = TokenFile::read(&token_path(&run, split)).unwrap();
        assert!(!file.items.is_empty(), "{split}");
        assert_eq!(file.header.codebook_size, 32);
        assert!(file.items.iter().all(|i| !i.captions.is_empty() && !i.tokens.is_empty()));
    }

    let out = tmp.path().join("rec.npy");
    let o = m2dm(&[
        "vq",
        "reconstruct",
        "--vq",
        s(&run),
        "--features",
        s(&fixture("012314_features.npy")),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(npy::read_f32(&out).unwrap().shape, vec![168, 263], "170 frames cut to a multiple of 4");

    let o =
        m2dm(&["vq", "reconstruct", "--vq", s(&run), "--features", s(&fixture("012314_joints.npy")), "--out", s(&out)]);
    assert!(!o.status.success() && stderr(&o).contains("012314_joints.npy"), "{}", stderr(&o));
}

#[test]
fn train_diffusion_and_generate_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, vq) = micro_vq(tmp.path());
    let run = tmp.path().join("diffusion");
    let config = micro_diffusion_config(tmp.path(), 3);

    // Priorities for another codebook are refused before anything is written.
    let bad_priority = tmp.path().join("PRIORITY.json");
    std::fs::write(&bad_priority, r#"{"scores": [1.0, 1.0, 1.0], "codebook_size": 2, "measure": "self_information"}"#)
        .unwrap();
    let args = |extra: &[&str]| {
        let mut a = vec!["train", "diffusion", "--vq", s(&vq), "--data", s(&data), "--out", s(&run)];
        a.extend_from_slice(extra);
        a.into_iter().map(str::to_owned).collect::<Vec<_>>()
    };
    let run_args = |extra: &[&str]| {
        let a = args(extra);
        m2dm(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let o = run_args(&["--config", s(&config), "--priority", s(&bad_priority)]);
    assert!(!o.status.success() && stderr(&o).contains("codebook of 2 codes"), "{}", stderr(&o));
    assert!(!run.exists());

    // Training tokenises the dataset first when the VQ run has no tokens yet.
    let o = run_args(&["--config", s(&config)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(token_path(&vq, "train").is_file() && token_path(&vq, "val").is_file());
    for f in ["config.json", "vocabulary.json", "log.jsonl", "model.mpk", "vq/model.mpk", "vq/Mean.npy"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["steps"], 3);
    let accuracy = summary["validation"]["x0_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&accuracy));
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(saved["model"]["denoiser"]["num_codes"], 32, "the codebook size is filled in from the VQ run");

    // Generation with a fixed length writes every file, with the requested length.
    let out = tmp.path().join("gen");
    let generate = |out: &std::path::Path, extra: &[&str]| {
        let mut a = vec!["generate", "--model", s(&run), "--text", "a person walks forward", "--out", s(out)];
        a.extend_from_slice(extra);
        m2dm(&a)
    };
    let o = generate(&out, &["--length", "16", "--steps", "5", "--seed", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(npy::read_f32(&out.join("features.npy")).unwrap().shape, vec![16, 263]);
    assert_eq!(npy::read_f32(&out.join("joints.npy")).unwrap().shape, vec![16, 22, 3]);
    let tokens: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("tokens.json")).unwrap()).unwrap();
    assert_eq!(tokens["tokens"].as_array().unwrap().len(), 4);
    assert_eq!(tokens["ids"].as_array().unwrap().len(), 49);
    let params: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("params.json")).unwrap()).unwrap();
    assert_eq!((params["seed"].as_u64(), params["steps"].as_u64()), (Some(3), Some(5)));
    assert_eq!(params["text"], "a person walks forward");
    assert_eq!(params["schedule"], "uniform");
    assert!(out.join("motion.bvh").is_file() && out.join("motion.glb").is_file() && out.join("motion.gif").is_file());

    // The same seed gives the same tokens.
    let again = tmp.path().join("again");
    let o = generate(&again, &["--length", "16", "--steps", "5", "--seed", "3", "--no-render"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(out.join("tokens.json")).unwrap(),
        std::fs::read_to_string(again.join("tokens.json")).unwrap()
    );
    assert!(!again.join("motion.gif").exists(), "--no-render writes no GIF");

    // Several samples go to numbered folders; a free length is the model's choice.
    let many = tmp.path().join("many");
    let o = generate(&many, &["--steps", "3", "--count", "2", "--no-render"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for i in ["000", "001"] {
        let f = npy::read_f32(&many.join(i).join("features.npy")).unwrap();
        assert!(f.shape[0] >= 4 && f.shape[0].is_multiple_of(4) && f.shape[0] <= 196, "{:?}", f.shape);
    }

    // Bad requests get clear errors.
    for (extra, needle) in [
        (vec!["--length", "15"], "multiple of 4"),
        (vec!["--length", "200"], "multiple of 4 frames in 4..=196"),
        (vec!["--steps", "0"], "steps must be in 1..=100"),
        (vec!["--count", "0"], "--count"),
    ] {
        let o = generate(&tmp.path().join("bad"), &extra);
        assert!(!o.status.success() && stderr(&o).contains(needle), "{extra:?}: {}", stderr(&o));
    }
    let o = m2dm(&["generate", "--model", s(&run), "--text", "  ", "--out", s(&tmp.path().join("bad"))]);
    assert!(!o.status.success() && stderr(&o).contains("text is empty"), "{}", stderr(&o));
    let o = m2dm(&["generate", "--model", s(&vq), "--text", "a walk", "--out", s(&tmp.path().join("bad"))]);
    assert!(!o.status.success() && stderr(&o).contains("diffusion run"), "{}", stderr(&o));
}

/// `--text-encoder minilm:DIR` (the tiny sentence-transformers fixture): the run records the encoder, has no
/// vocabulary, resumes, and generates through the encoder it records; bad encoder choices are refused up front.
#[test]
fn train_diffusion_on_a_frozen_text_encoder_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, vq) = micro_vq(tmp.path());
    let run = tmp.path().join("minilm");
    let config = micro_diffusion_config(tmp.path(), 4);
    let encoder = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/text/minilm_tiny");
    let choice = format!("minilm:{}", s(&encoder));
    let train = |extra: &[&str]| {
        let mut a = vec!["train", "diffusion", "--vq", s(&vq), "--data", s(&data), "--out", s(&run)];
        a.extend_from_slice(extra);
        m2dm(&a)
    };
    for (bad, needle) in [
        ("bert:/x", "builtin, clip:PATH or minilm:PATH"),
        ("minilm:", "path of the encoder's directory is empty"),
        ("minilm:/no/such/encoder", "/no/such/encoder"),
    ] {
        let o = train(&["--config", s(&config), "--text-encoder", bad]);
        assert!(!o.status.success() && stderr(&o).contains(needle), "{bad}: {}", stderr(&o));
        assert!(!run.exists(), "{bad}: nothing is written");
    }

    let o = train(&["--config", s(&config), "--text-encoder", &choice]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("the frozen text encoder minilm:"), "{}", stderr(&o));
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    let recorded = saved["text_encoder"].as_str().unwrap().to_owned();
    let absolute = encoder.canonicalize().unwrap();
    assert_eq!(recorded, format!("minilm:{}", absolute.display()), "the recorded path is absolute");
    assert_eq!(saved["model"]["denoiser"]["text_dim"], 16, "the fixture encoder's width");
    assert!(run.join("model.mpk").is_file() && !run.join("vocabulary.json").exists());

    // --resume keeps the recorded encoder (and refuses to be given another).
    let o = train(&["--resume", "--text-encoder", "builtin"]);
    assert!(!o.status.success() && stderr(&o).contains("--text-encoder"), "{}", stderr(&o));
    let o = train(&["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));

    let out = tmp.path().join("gen");
    let o = m2dm(&[
        "generate",
        "--model",
        s(&run),
        "--text",
        "somebody paces onward",
        "--length",
        "8",
        "--steps",
        "3",
        "--no-render",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let params: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("params.json")).unwrap()).unwrap();
    assert_eq!(params["text_encoder"], recorded);
    assert_eq!(npy::read_f32(&out.join("features.npy")).unwrap().shape, vec![8, 263]);
}

/// Issue 23's defect, checked at the paper's size: the paper preset's model (K = 8192) with the batch of 32 crops
/// (512 tokens) that once filled the codebook from one batch, for one step on the built-in synthetic set, leaves at
/// least 99% of its codes distinct (the old data initialisation, 512 latents drawn with repetition, left at most
/// 512). The batch is the only change from `--preset paper`, whose batch of 1024 is a GPU's.
#[test]
#[ignore = "heavy (a paper-size VQ-VAE step, about two minutes unoptimised): scripts/test.sh --heavy"]
fn the_paper_preset_starts_with_distinct_codes() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run, config) = (tmp.path().join("synth"), tmp.path().join("vq"), tmp.path().join("vq.json"));
    assert!(m2dm(&["data", "synth", "--out", s(&data), "--clips", "400"]).status.success());
    let o = m2dm(&["train", "vq", "--preset", "paper", "--data", s(&data), "--out", s(&run), "--print-config"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(c["batch_size"], 1024);
    c["batch_size"] = 32.into();
    std::fs::write(&config, c.to_string()).unwrap();
    let o = m2dm(&["train", "vq", "--config", s(&config), "--steps", "1", "--data", s(&data), "--out", s(&run)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let vq = m2dm_vq::train::load_run::<burn::backend::NdArray<f32>>(&run, &Default::default()).unwrap();
    assert_eq!(vq.config.steps, 1);
    let [k, d] = vq.model.codebook().dims();
    assert_eq!(k, 8192);
    let values: Vec<f32> = vq.model.codebook().into_data().iter::<f32>().collect();
    let distinct: std::collections::HashSet<Vec<u32>> =
        values.chunks(d).map(|r| r.iter().map(|v| v.to_bits()).collect()).collect();
    eprintln!("{} of {k} codes distinct after one step", distinct.len());
    assert!(distinct.len() * 100 >= 99 * k, "{} of {k} codes distinct after one step", distinct.len());
}

/// `--devices 2`: both trainers train data-parallel from the command line, to the validation of one worker; a
/// batch that does not split and a bad device list are refused before anything is written.
#[test]
fn both_trainers_train_on_two_workers_from_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, one_vq) = micro_vq(tmp.path());
    let config = tmp.path().join("vq.json");
    let two_vq = tmp.path().join("vq-2");
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&two_vq), "--config", s(&config), "--devices", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (one, two) = (summary_of(&one_vq.join("log.jsonl")), serde_json::from_slice::<serde_json::Value>(&o.stdout));
    let two = two.unwrap();
    assert_eq!(two["steps"], 4);
    let (a, b) = (one["validation"]["mpjpe_mm"].as_f64().unwrap(), two["validation"]["mpjpe_mm"].as_f64().unwrap());
    assert!((a - b).abs() < 1e-3 * a, "validation MPJPE of one worker {a} mm, of two {b} mm");
    assert!(two_vq.join("model.mpk").is_file() && two_vq.join("checkpoint/state.json").is_file());

    let o = m2dm(
        &["train", "vq", "--data", s(&data), "--out", s(&tmp.path().join("vq-3")), "--config", s(&config)]
            .into_iter()
            .chain(["--devices", "3"])
            .collect::<Vec<_>>(),
    );
    assert!(
        !o.status.success() && stderr(&o).contains("`batch_size` = 4 must be a multiple of the 3 workers (--devices)"),
        "{}",
        stderr(&o)
    );
    // A GPU list is refused by the CPU backend (with wgpu it names adapters this machine may not have).
    let bad: &[&str] = if cfg!(feature = "wgpu") { &["0", "two", "1,1"] } else { &["0", "two", "0,1"] };
    for &bad in bad {
        let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&tmp.path().join("vq-bad")), "--devices", bad]);
        assert!(!o.status.success() && stderr(&o).contains("--devices"), "{bad}: {}", stderr(&o));
    }
    assert!(!tmp.path().join("vq-bad").exists() && !tmp.path().join("vq-3").exists());

    let diffusion_config = micro_diffusion_config(tmp.path(), 3);
    let train = |out: &std::path::Path, devices: &str| {
        let o = m2dm(&[
            "train",
            "diffusion",
            "--vq",
            s(&one_vq),
            "--data",
            s(&data),
            "--out",
            s(out),
            "--config",
            s(&diffusion_config),
            "--devices",
            devices,
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        (serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap(), stderr(&o))
    };
    let (one, _) = train(&tmp.path().join("diffusion-1"), "1");
    let (two, err) = train(&tmp.path().join("diffusion-2"), "2");
    assert!(err.contains("model.text.dropout = 0.1 with 2 workers"), "the dropout note is missing: {err}");
    assert_eq!(two["steps"], 3);
    let vlb = |v: &serde_json::Value| v["validation"]["vlb"].as_f64().unwrap();
    // The built-in text encoder's dropout draws different masks on two workers: close, not equal.
    assert!((vlb(&one) - vlb(&two)).abs() < 0.05 * vlb(&one), "vlb of one worker {}, of two {}", vlb(&one), vlb(&two));
}

/// The summary a finished run's log ends with: its last validation line, as `{"validation": ...}`.
fn summary_of(log: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(log).unwrap();
    let last =
        text.lines().rev().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()).find(|l| l["kind"] == "val");
    serde_json::json!({ "validation": last.unwrap()["validation"] })
}
