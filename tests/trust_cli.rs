//! Nothing the user has is lost, no command writes NaN and exits 0, and hostile input gets one clear line: the
//! cases of the trust issue, each through the command line.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::cli::{fixture, m2dm, s, stderr};
use common::micro::{micro_config, micro_diffusion_config, micro_vq};
use m2dm_core::npy;

/// Files of the user's in `dir`, with recognisable contents.
fn user_files(dir: &Path) -> Vec<(PathBuf, String)> {
    fs::create_dir_all(dir.join("checkpoint")).unwrap();
    let files: Vec<(PathBuf, String)> =
        ["model.mpk", "Mean.npy", "log.jsonl", "checkpoint/x", "features.npy", "params.json"]
            .iter()
            .map(|n| (dir.join(n), format!("the user's {n}")))
            .collect();
    for (p, text) in &files {
        fs::write(p, text).unwrap();
    }
    files
}

fn assert_untouched(dir: &Path, files: &[(PathBuf, String)]) {
    for (p, text) in files {
        assert_eq!(&fs::read_to_string(p).unwrap(), text, "{} was touched", p.display());
    }
    let mut names: Vec<String> =
        fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    assert_eq!(
        names,
        ["Mean.npy", "checkpoint", "features.npy", "log.jsonl", "model.mpk", "params.json"],
        "files were added"
    );
}

fn refused(o: &std::process::Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    for n in needles {
        assert!(e.contains(n), "{n:?} not in: {e}");
    }
}

#[test]
fn training_never_writes_into_a_directory_of_the_users() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, vq) = micro_vq(tmp.path());
    let mine = tmp.path().join("mine");
    let files = user_files(&mine);
    let config = tmp.path().join("vq.json");
    micro_config(&config);
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&mine), "--config", s(&config)]);
    refused(&o, &[s(&mine), "not empty and not a run of m2dm"]);
    let o = m2dm(&["train", "evaluator", "--data", s(&data), "--out", s(&mine), "--steps", "1"]);
    refused(&o, &[s(&mine), "not empty"]);
    let dconfig = micro_diffusion_config(tmp.path(), 2);
    let o =
        m2dm(&["train", "diffusion", "--vq", s(&vq), "--data", s(&data), "--out", s(&mine), "--config", s(&dconfig)]);
    refused(&o, &[s(&mine), "not empty"]);
    let prio = tmp.path().join("p.json");
    let o = m2dm(&["priority", "dynamic", "--vq", s(&vq), "--data", s(&data), "--out", s(&prio), "--run", s(&mine)]);
    refused(&o, &[s(&mine), "not empty"]);
    assert_untouched(&mine, &files);
    // Resuming what is not a run is refused too.
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&mine), "--resume"]);
    refused(&o, &["not a run directory"]);
    assert_untouched(&mine, &files);
}

#[test]
fn a_run_is_locked_while_it_trains_and_resumes_exactly_after_a_kill() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    assert!(m2dm(&["data", "synth", "--out", s(&data), "--clips", "20"]).status.success());
    let config = tmp.path().join("vq.json");
    micro_config(&config);
    let mut c: serde_json::Value = serde_json::from_str(&fs::read_to_string(&config).unwrap()).unwrap();
    (c["steps"], c["log_every"], c["checkpoint_every"]) = (100_000.into(), 1.into(), 5.into());
    fs::write(&config, c.to_string()).unwrap();
    let run = tmp.path().join("run");
    let mut first = Command::new(env!("CARGO_BIN_EXE_m2dm"))
        .args(["train", "vq", "--data", s(&data), "--out", s(&run), "--config", s(&config)])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while !run.join("checkpoint/state.json").is_file() {
        assert!(started.elapsed() < Duration::from_secs(120), "no checkpoint after two minutes");
        std::thread::sleep(Duration::from_millis(50));
    }
    // A second training in the same run, fresh or resumed, is refused while the first runs.
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&run), "--resume"]);
    refused(&o, &["another m2dm process is training"]);
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&run), "--config", s(&config), "--seed", "1"]);
    refused(&o, &["already holds a run"]);
    first.kill().unwrap();
    first.wait().unwrap();

    // The lock went with the process: the run resumes; its log keeps no step past the checkpoint twice.
    let mut c = c.clone();
    c["steps"] = 12.into();
    let edited = run.join("config.json");
    let original = fs::read_to_string(&edited).unwrap();
    fs::write(&edited, serde_json::to_string_pretty(&c).unwrap()).unwrap();
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&run), "--resume"]);
    refused(&o, &["config.json", "`steps` was 100000", "now says 12"]);
    fs::write(&edited, &original).unwrap();
    let state: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("checkpoint/state.json")).unwrap()).unwrap();
    let at = state["step"].as_u64().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_m2dm"))
        .args(["train", "vq", "--data", s(&data), "--out", s(&run), "--resume"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let log = run.join("log.jsonl");
    let train_steps = |text: &str| -> Vec<u64> {
        text.lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter(|v| v["kind"] == "train")
            .map(|v| v["step"].as_u64().unwrap())
            .collect()
    };
    let before = train_steps(&fs::read_to_string(&log).unwrap()).into_iter().max().unwrap();
    assert!(before >= at);
    // Past every step logged before the kill: the resumed run has trimmed the log and gone on.
    while train_steps(&fs::read_to_string(&log).unwrap()).last().is_none_or(|&last| last <= before) {
        assert!(started.elapsed() < Duration::from_secs(240), "the resumed run logs nothing");
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let steps = train_steps(&fs::read_to_string(&log).unwrap());
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "a step was logged twice across the resume: {steps:?}");

    // Another dataset's statistics are not taken on resume.
    let other = tmp.path().join("other");
    assert!(m2dm(&["data", "synth", "--out", s(&other), "--clips", "20", "--seed", "7"]).status.success());
    let o = m2dm(&["train", "vq", "--data", s(&other), "--out", s(&run), "--resume"]);
    refused(&o, &["data/Mean.npy is not the file this run was started with"]);
}

#[test]
fn generate_keeps_the_users_files_and_writes_each_sample_when_it_is_done() {
    let tmp = tempfile::tempdir().unwrap();
    let mine = tmp.path().join("mine");
    let files = user_files(&mine);
    let generate = |out: &Path, extra: &[&str]| {
        let mut args =
            vec!["generate", "--text", "a person walks forward", "--steps", "5", "--no-render", "--out", s(out)];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_m2dm")).args(&args).env_remove("M2DM_MODEL").output().unwrap()
    };
    refused(&generate(&mine, &[]), &[s(&mine), "--force"]);
    assert_untouched(&mine, &files);
    // An earlier generation output is replaced; --force writes into any directory.
    let out = tmp.path().join("walk");
    assert!(generate(&out, &[]).status.success());
    let o = generate(&out, &["--seed", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = generate(&mine, &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(fs::read_to_string(mine.join("log.jsonl")).unwrap(), "the user's log.jsonl");

    // Samples are written one by one: interrupting a long --count keeps the finished ones.
    let many = tmp.path().join("many");
    let mut child = Command::new(env!("CARGO_BIN_EXE_m2dm"))
        .args([
            "generate",
            "--text",
            "a person jumps",
            "--steps",
            "5",
            "--no-render",
            "--count",
            "500",
            "--out",
            s(&many),
        ])
        .env_remove("M2DM_MODEL")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while !many.join("001/params.json").is_file() {
        assert!(started.elapsed() < Duration::from_secs(120), "no sample written after two minutes");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(npy::read_f32(&many.join("000/joints.npy")).unwrap().shape[1..], [22, 3]);
}

#[test]
fn an_output_is_never_an_input_and_a_failed_write_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let features = tmp.path().join("f.npy");
    fs::copy(fixture("012314_features.npy"), &features).unwrap();
    let before = fs::read(&features).unwrap();
    let o = m2dm(&["motion", "joints", "--features", s(&features), "--out", s(&features)]);
    refused(&o, &["is the --features file"]);
    let bvh = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bvh/mocapbank.bvh");
    let a = tmp.path().join("a.npy");
    let o = m2dm(&["motion", "from-bvh", "--bvh", s(&bvh), "--out", s(&a), "--joints-out", s(&a)]);
    refused(&o, &["same file"]);
    let o = m2dm(&["motion", "bvh", "--features", s(&features), "--out", s(&tmp.path().join("./f.npy"))]);
    refused(&o, &["is the --features file"]);
    assert_eq!(fs::read(&features).unwrap(), before);
    assert!(!a.exists());

    // A write that fails half way (here: past a 4 kB file-size limit, as a full disk would) removes its
    // temporary file and leaves no output.
    let out = tmp.path().join("j.npy");
    let script = format!(
        "trap '' XFSZ; ulimit -f 8; exec {} motion joints --features {} --out {}",
        env!("CARGO_BIN_EXE_m2dm"),
        s(&features),
        s(&out)
    );
    let o = Command::new("sh").args(["-c", &script]).output().unwrap();
    refused(&o, &["cannot write", "j.npy"]);
    let mut names: Vec<String> =
        fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    assert_eq!(names, ["f.npy"], "a temporary file or a partial output is left");
}

/// The real clip as a BVH of m2dm's t2m skeleton, with `edit` applied to each line (`None` after `Frame Time:`).
fn edited_bvh(tmp: &Path, edit: impl Fn(&str, Option<usize>) -> String) -> String {
    let path = tmp.join("clip.bvh");
    let o = m2dm(&["motion", "bvh", "--joints", s(&fixture("012314_joints.npy")), "--out", s(&path)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut frame = None;
    let mut out = String::new();
    for line in fs::read_to_string(&path).unwrap().lines() {
        out.push_str(&edit(line, frame));
        out.push('\n');
        if line.starts_with("Frame Time:") {
            frame = Some(0);
        } else if let Some(f) = &mut frame {
            *f += 1;
        }
    }
    out
}

#[test]
fn no_command_writes_nan_and_hostile_files_get_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    // All-zero joints have no body to take features of.
    let zeros = tmp.path().join("zeros.npy");
    npy::write_f32(&zeros, &[10, 22, 3], &[0.0; 660]).unwrap();
    let out = tmp.path().join("out.npy");
    let o = m2dm(&["motion", "features", "--joints", s(&zeros), "--out", s(&out)]);
    refused(&o, &["frame 0", "zero length"]);
    assert!(!out.exists());

    // A skeleton whose offsets are all zero; a frame with a value near f32's limit.
    let zero =
        edited_bvh(
            tmp.path(),
            |l, _| if l.trim_start().starts_with("OFFSET") { "OFFSET 0 0 0".into() } else { l.into() },
        );
    let huge =
        edited_bvh(
            tmp.path(),
            |l, f| if f == Some(5) { format!("1e38{}", &l[l.find(' ').unwrap()..]) } else { l.into() },
        );
    for (name, text, needle) in [("zero.bvh", zero, "zero length"), ("huge.bvh", huge.clone(), "too large")] {
        let bvh = tmp.path().join(name);
        fs::write(&bvh, text).unwrap();
        let o = m2dm(&["motion", "from-bvh", "--bvh", s(&bvh), "--out", s(&out)]);
        refused(&o, &[name, needle]);
        assert!(!out.exists(), "{name}");
    }

    // 100 000 nested joints: a message with the line, not a stack overflow.
    let deep = tmp.path().join("deep.bvh");
    let mut text = String::from("HIERARCHY\nROOT J0\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n");
    for i in 1..100_000 {
        text.push_str(&format!("JOINT J{i}\n{{\nOFFSET 0 1 0\n"));
    }
    fs::write(&deep, text + "MOTION\nFrames: 1\nFrame Time: 0.05\n0 0 0\n").unwrap();
    let o = m2dm(&["motion", "from-bvh", "--bvh", s(&deep), "--out", s(&out)]);
    refused(&o, &["deep.bvh:771:", "nested more than 256"]);

    // `from-bvh` of the fixture BVH written to `name` with its header line starting `key` replaced by `line`.
    let from_header = |name: &str, key: &str, line: &str| {
        let path = tmp.path().join(name);
        fs::write(&path, edited_bvh(tmp.path(), |l, _| if l.starts_with(key) { line.into() } else { l.into() }))
            .unwrap();
        m2dm(&["motion", "from-bvh", "--bvh", s(&path), "--out", s(&out)])
    };
    // `Frames:` claiming a billion frames is answered from what the file holds.
    refused(&from_header("liar.bvh", "Frames:", "Frames: 1000000000"), &["truncated", "1000000000"]);
    // A Frame Time in milliseconds would make hours of motion.
    refused(&from_header("slow.bvh", "Frame Time:", "Frame Time: 1000"), &["slow.bvh", "at most 3600 s"]);

    // An impossible npy shape and a garbage header: one short line each.
    let bad = tmp.path().join("bad.npy");
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    let dict =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({}), }}", "4611686018427387904, ".repeat(2));
    bytes.extend((dict.len() as u16).to_le_bytes());
    bytes.extend(dict.bytes());
    fs::write(&bad, &bytes).unwrap();
    let o = m2dm(&["motion", "joints", "--features", s(&bad), "--out", s(&out)]);
    refused(&o, &["impossibly large"]);
    let mut garbage = b"\x93NUMPY\x01\x00".to_vec();
    let dict = "x".repeat(5000);
    garbage.extend((dict.len() as u16).to_le_bytes());
    garbage.extend(dict.bytes());
    fs::write(&bad, &garbage).unwrap();
    let o = m2dm(&["motion", "joints", "--features", s(&bad), "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).len() < 600, "{} bytes of error", stderr(&o).len());
}

#[test]
fn a_diffusion_run_knows_its_priorities_and_its_vq_vae() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, vq) = micro_vq(tmp.path());
    let prio = tmp.path().join("PRIORITY.json");
    let o = m2dm(&["priority", "static", "--vq", s(&vq), "--data", s(&data), "--out", s(&prio)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let config = micro_diffusion_config(tmp.path(), 2);
    let run = tmp.path().join("diffusion");
    let o = m2dm(&[
        "train",
        "diffusion",
        "--vq",
        s(&vq),
        "--data",
        s(&data),
        "--priority",
        s(&prio),
        "--out",
        s(&run),
        "--config",
        s(&config),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let generate = |model: &Path| {
        m2dm(&[
            "generate",
            "--model",
            s(model),
            "--text",
            "a person walks",
            "--no-render",
            "--out",
            s(&tmp.path().join("g")),
            "--force",
        ])
    };
    assert!(generate(&run).status.success());

    // A VQ-VAE run where a diffusion run belongs: said so.
    refused(&generate(&vq), &["is a VQ-VAE run", "--model takes a diffusion run"]);

    // priorities.json gone: an error, not the uniform schedule.
    let scores = run.join("priorities.json");
    let kept = fs::read(&scores).unwrap();
    fs::remove_file(&scores).unwrap();
    refused(&generate(&run), &["priorities.json", "is missing"]);
    fs::write(&scores, &kept).unwrap();

    // Another VQ-VAE of the same codebook size in vq/: an error.
    let other = tmp.path().join("other");
    fs::create_dir_all(&other).unwrap();
    let ocfg = tmp.path().join("vq2.json");
    micro_config(&ocfg);
    let o =
        m2dm(&["train", "vq", "--data", s(&data), "--out", s(&other.join("vq")), "--config", s(&ocfg), "--seed", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    fs::copy(other.join("vq/model.mpk"), run.join("vq/model.mpk")).unwrap();
    refused(&generate(&run), &["vq/model.mpk", "not the file this run was trained with"]);

    // Negative and all-zero priorities are refused when training starts.
    let mut p: serde_json::Value = serde_json::from_slice(&fs::read(&prio).unwrap()).unwrap();
    let n = p["scores"].as_array().unwrap().len();
    p["scores"] = serde_json::json!(vec![0.0; n]);
    fs::write(&prio, p.to_string()).unwrap();
    let o = m2dm(&[
        "train",
        "diffusion",
        "--vq",
        s(&vq),
        "--data",
        s(&data),
        "--priority",
        s(&prio),
        "--out",
        s(&tmp.path().join("d2")),
        "--config",
        s(&config),
    ]);
    refused(&o, &["PRIORITY.json", "every code's priority score is 0"]);
    // A truncated final model says so, without burn's record-format hint.
    let model = run.join("model.mpk");
    let bytes = fs::read(&model).unwrap();
    fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    fs::copy(vq.join("model.mpk"), run.join("vq/model.mpk")).unwrap();
    let o = generate(&run);
    refused(&o, &["model.mpk"]);
    assert!(!stderr(&o).contains("record-backward-compat"), "{}", stderr(&o));
}

#[test]
fn metrics_warns_of_a_batch_too_small_to_rank() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/metrics");
    let o = m2dm(&[
        "metrics",
        "--text",
        s(&dir.join("text.npy")),
        "--motion",
        s(&dir.join("motion.npy")),
        "--gt",
        s(&dir.join("gt.npy")),
        "--batch",
        "1",
        "--diversity-times",
        "50",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning: --batch 1"), "{}", stderr(&o));
}

#[test]
fn a_dataset_from_still_poses_has_usable_statistics() {
    // Three clips of one pose held still: velocities and foot contacts never vary.
    let tmp = tempfile::tempdir().unwrap();
    let joints = npy::read_f32(&fixture("012314_joints.npy")).unwrap();
    let still: Vec<f32> = (0..60).flat_map(|_| joints.data[..66].iter().copied()).collect();
    let still_npy = tmp.path().join("still.npy");
    npy::write_f32(&still_npy, &[60, 22, 3], &still).unwrap();
    let src = tmp.path().join("bvh");
    fs::create_dir_all(&src).unwrap();
    for name in ["a", "b", "c"] {
        let o = m2dm(&["motion", "bvh", "--joints", s(&still_npy), "--out", s(&src.join(format!("{name}.bvh")))]);
        assert!(o.status.success(), "{}", stderr(&o));
        fs::write(src.join(format!("{name}.txt")), "a person stands still\n").unwrap();
    }
    let out = tmp.path().join("data");
    let o = m2dm(&["data", "from-bvh", "--bvh-dir", s(&src), "--out", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("do not vary over these clips"), "{}", stderr(&o));
    let std = npy::read_f32(&out.join("Std.npy")).unwrap();
    assert!(std.data.iter().all(|s| s.is_finite() && *s >= 1e-4), "{:?}", std.data);
    let o = m2dm(&["data", "check", s(&out)]);
    assert!(o.status.success(), "{}", common::cli::stdout(&o));
    // A Std.npy with a zero is a problem of `data check`, naming the file and the dimension.
    let mut zero = std.data.clone();
    zero[3] = 0.0;
    npy::write_f32(&out.join("Std.npy"), &[zero.len()], &zero).unwrap();
    let o = m2dm(&["data", "check", s(&out)]);
    assert!(!o.status.success());
    let report = common::cli::stdout(&o);
    assert!(report.contains("Std.npy") && report.contains("dim 3") && report.contains("zero or near zero"), "{report}");
}
