//! Fuzzing of every parser that reads a user's files, on the stable toolchain (`harness = false`).
//!
//! Each target takes seed inputs (from `tests/fixtures` or built from m2dm's own writers), mutates them with a
//! seeded ChaCha stream (byte flips, inserted and deleted ranges, splices, truncations, and for text formats
//! whole-line and number-token edits towards values that break parsers: 0, -1, 1e38, NaN, 2^62, ...), and runs the
//! parser and what consumes its result. An input fails when the code panics, when it runs longer than
//! [`SLOW_INPUT`], or when the process's resident memory passes [`MEMORY_BOUND_MB`]; the failing input is written
//! to `target/fuzz/TARGET-failure.bin`. The input under test is always in `target/fuzz/TARGET.current`, so an
//! abort (stack overflow, failed allocation) leaves it behind too.
//!
//! `cargo test --test fuzz` runs every target for `M2DM_FUZZ_SECONDS` seconds (default 2); `scripts/fuzz.sh`
//! runs them longer in a release build. Arguments: `[--seconds S] [--seed N] [--only TARGET,...]`; with
//! `--ignored` (`cargo test -- --ignored`: the ignored tests only) it runs nothing.

use std::fs;
use std::io::{Seek, SeekFrom, Write};
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use m2dm_core::dataset::texts::parse_captions;
use m2dm_core::dataset::{MotionDataset, Split, check_dir};
use m2dm_core::layout::MotionLayout;
use m2dm_core::{DatasetKind, npy};
use m2dm_motion_io::import::bvh::Bvh;
use m2dm_motion_io::import::map::{JointMap, Mapper, map_template};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// An input that takes longer than this is a failure (a hang, or work out of proportion to the input).
const SLOW_INPUT: Duration = Duration::from_secs(20);
/// Resident memory, in MB, that the process must stay under.
const MEMORY_BOUND_MB: u64 = 2048;
/// Largest input a mutation may grow to.
const MAX_INPUT: usize = 256 * 1024;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn out_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target"), PathBuf::from);
    target.join("fuzz")
}

/// The code under test of a target, given one input.
type Run = Box<dyn Fn(&[u8])>;

/// A fuzz target: seed inputs, whether they are text, and the code under test (an `Err` is a fine outcome; a
/// panic is not).
struct Target {
    name: &'static str,
    text: bool,
    seeds: Vec<Vec<u8>>,
    run: Run,
}

/// Values that break parsers, put in place of number tokens.
const NUMBERS: &[&str] = &[
    "0",
    "-0",
    "1",
    "-1",
    "2",
    "255",
    "65536",
    "1e38",
    "-1e38",
    "3.4e38",
    "1e308",
    "1e-45",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "4611686018427387904",
    "18446744073709551615",
    "1000000000",
    "1000",
    "0.0000001",
    "99999999999999999999",
    "",
    "..",
    "../x",
    "0x10",
    "1,5",
];

fn mutate(rng: &mut ChaCha8Rng, input: &[u8], seeds: &[Vec<u8>], text: bool) -> Vec<u8> {
    let mut out = input.to_vec();
    let edits = 1 + rng.random_range(0..4);
    for _ in 0..edits {
        let choice = rng.random_range(0..if text { 12 } else { 7 });
        let len = out.len();
        match choice {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                out[i] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                out[i] = [0u8, 0xff, b'\n', b' ', b'#', b'{', b'}', b'/', b'.', b'"', b'['][rng.random_range(0..11)];
            }
            2 if len > 0 => {
                let a = rng.random_range(0..len);
                let b = (a + rng.random_range(0..64)).min(len);
                out.drain(a..b);
            }
            3 if len > 0 => {
                let a = rng.random_range(0..len);
                let b = (a + rng.random_range(1..256)).min(len);
                let piece = out[a..b].to_vec();
                let at = rng.random_range(0..=out.len());
                let times = if rng.random_bool(0.1) { rng.random_range(2..200) } else { 1 };
                for _ in 0..times {
                    out.splice(at..at, piece.iter().copied());
                }
            }
            4 => out.truncate(rng.random_range(0..=len)),
            5 if !seeds.is_empty() => {
                let other = &seeds[rng.random_range(0..seeds.len())];
                if !other.is_empty() {
                    let a = rng.random_range(0..other.len());
                    let b = (a + rng.random_range(1..512)).min(other.len());
                    let at = rng.random_range(0..=out.len());
                    out.splice(at..at, other[a..b].iter().copied());
                }
            }
            6 => {
                let at = rng.random_range(0..=len);
                let n = rng.random_range(1..16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                out.splice(at..at, bytes);
            }
            7..=9 => replace_number(rng, &mut out),
            10 => edit_lines(rng, &mut out),
            _ => {
                // A line of another seed, inserted at a line boundary.
                let other = &seeds[rng.random_range(0..seeds.len())];
                let lines: Vec<&[u8]> = other.split(|&b| b == b'\n').collect();
                let line = lines[rng.random_range(0..lines.len())].to_vec();
                let starts: Vec<usize> = std::iter::once(0)
                    .chain(out.iter().enumerate().filter(|(_, b)| **b == b'\n').map(|(i, _)| i + 1))
                    .collect();
                let at = starts[rng.random_range(0..starts.len())];
                let mut piece = line;
                piece.push(b'\n');
                out.splice(at..at, piece);
            }
        }
        out.truncate(MAX_INPUT);
    }
    out
}

/// Replace one number-like token (digits, signs, dots, exponents) by one of [`NUMBERS`].
fn replace_number(rng: &mut ChaCha8Rng, out: &mut Vec<u8>) {
    let is_num = |b: u8| b.is_ascii_digit() || b == b'.' || b == b'-' || b == b'e' || b == b'+';
    let starts: Vec<usize> =
        (0..out.len()).filter(|&i| out[i].is_ascii_digit() && (i == 0 || !is_num(out[i - 1]))).collect();
    if starts.is_empty() {
        return;
    }
    let a = starts[rng.random_range(0..starts.len())];
    let mut b = a;
    while b < out.len() && is_num(out[b]) {
        b += 1;
    }
    let with = NUMBERS[rng.random_range(0..NUMBERS.len())].as_bytes().to_vec();
    out.splice(a..b, with);
}

/// Delete, duplicate or swap whole lines.
fn edit_lines(rng: &mut ChaCha8Rng, out: &mut Vec<u8>) {
    let text = out.clone();
    let mut lines: Vec<&[u8]> = text.split(|&b| b == b'\n').collect();
    if lines.is_empty() {
        return;
    }
    let i = rng.random_range(0..lines.len());
    match rng.random_range(0..3) {
        0 => {
            lines.remove(i);
        }
        1 => {
            let times = if rng.random_bool(0.2) { rng.random_range(2..500) } else { 1 };
            for _ in 0..times {
                lines.insert(i, lines[i]);
            }
        }
        _ => {
            let j = rng.random_range(0..lines.len());
            lines.swap(i, j);
        }
    }
    *out = lines.join(&b'\n');
}

fn text(input: &[u8]) -> String {
    String::from_utf8_lossy(input).into_owned()
}

fn npy_target() -> Target {
    let f = fixtures();
    let mut seeds: Vec<Vec<u8>> = ["humanml3d/Mean.npy", "metrics/mm.npy", "metrics/text.npy"]
        .iter()
        .map(|p| fs::read(f.join(p)).expect("fixture"))
        .collect();
    seeds.push(npy::to_bytes(&[3, 4], &[0.5; 12]).expect("npy"));
    seeds.push(npy::to_bytes(&[2, 2, 3], &[1.0; 12]).expect("npy"));
    seeds.push(npy::to_bytes(&[0], &[]).expect("npy"));
    Target {
        name: "npy",
        text: false,
        seeds,
        run: Box::new(|input| {
            let path = Path::new("fuzz.npy");
            if let Ok(a) = npy::parse_f32(path, input) {
                // What parses, writes back to the same array.
                let n: usize = a.shape.iter().product();
                assert_eq!(n, a.data.len());
                if a.first_non_finite().is_none() {
                    let back =
                        npy::parse_f32(path, &npy::to_bytes(&a.shape, &a.data).expect("serialise")).expect("reparse");
                    assert_eq!(back, a);
                }
                if a.shape.len() == 2 && a.shape[1] == 263 {
                    let f = m2dm_core::Features::from_array(a, 263, "fuzz").expect("features");
                    let _ = m2dm_core::kinematics::recover_from_ric(&f, &MotionLayout::HUMANML3D);
                }
            }
        }),
    }
}

fn captions_target() -> Target {
    let seeds = [
        "a man kicks something or someone with his left leg.#a/DET man/NOUN kick/VERB something/PRON or/CCONJ someone/PRON with/ADP his/DET left/ADJ leg/NOUN#0.0#0.0\n",
        "a person jumps.#a/DET person/NOUN jump/VERB#2.5#6.0\nthe person walks forward.#the/DET person/NOUN walk/VERB forward/ADV#nan#nan\n",
        "x#x/X#4.24#8.0\r\nsomeone waves.#someone/PRON wave/VERB#0.0#0.0\r\n",
    ];
    Target {
        name: "captions",
        text: true,
        seeds: seeds.iter().map(|s| s.as_bytes().to_vec()).collect(),
        run: Box::new(|input| {
            let (captions, _errors) = parse_captions(Path::new("texts/fuzz.txt"), &text(input));
            for c in captions {
                // What parses, writes back to a line that parses to the same caption.
                let again = m2dm_core::dataset::Caption::parse(&c.to_line()).expect("to_line parses");
                assert_eq!(again, m2dm_core::dataset::Caption { line: 0, ..c.clone() });
                if let Some(span) = c.span {
                    let r = span.frames(&MotionLayout::HUMANML3D, 199);
                    assert!(r.start <= r.end && r.end <= 199);
                }
                let _ = c.evaluator_tokens(20);
            }
        }),
    }
}

/// A two-clip dataset to fuzz split files in.
fn split_dataset(dir: &Path) {
    let layout = MotionLayout::HUMANML3D;
    for sub in ["new_joint_vecs", "texts"] {
        fs::create_dir_all(dir.join(sub)).expect("mkdir");
    }
    for id in ["000001", "000002"] {
        let data: Vec<f32> = (0..60 * layout.dim()).map(|i| (i % 17) as f32 * 0.1).collect();
        npy::write_f32(&dir.join(format!("new_joint_vecs/{id}.npy")), &[60, layout.dim()], &data).expect("npy");
        fs::write(dir.join(format!("texts/{id}.txt")), "a person walks.#a/DET person/NOUN walk/VERB#0.0#0.0\n")
            .expect("texts");
    }
    npy::write_f32(&dir.join("Mean.npy"), &[layout.dim()], &vec![0.0; layout.dim()]).expect("mean");
    npy::write_f32(&dir.join("Std.npy"), &[layout.dim()], &vec![1.0; layout.dim()]).expect("std");
    for split in ["val", "test"] {
        fs::write(dir.join(format!("{split}.txt")), "000002\n").expect("split");
    }
}

fn split_target(dir: PathBuf) -> Target {
    split_dataset(&dir);
    let seeds = ["000001\n000002\n", "000001\n", "000001\r\n  000002  \n\n../000001\n000001\n"];
    Target {
        name: "split",
        text: true,
        seeds: seeds.iter().map(|s| s.as_bytes().to_vec()).collect(),
        run: Box::new(move |input| {
            fs::write(dir.join("train.txt"), input).expect("write the split");
            let report = check_dir(&dir, DatasetKind::HumanMl3d).expect("the directory is readable");
            let _ = report.to_string();
            if let Ok(data) = MotionDataset::load(&dir, DatasetKind::HumanMl3d, Split::Train) {
                assert!(data.items().iter().all(|item| !item.is_empty()));
            }
        }),
    }
}

/// A short BVH of the t2m skeleton as m2dm writes it, and the fixtures.
fn bvh_seeds() -> Vec<Vec<u8>> {
    let joints = npy::read_joints(&fixtures().join("humanml3d/012314_joints.npy"), 22).expect("fixture");
    let short = joints.clone().into_array();
    let frames = 12;
    let short = m2dm_core::Joints::from_array(
        m2dm_core::F32Array { shape: vec![frames, 22, 3], data: short.data[..frames * 66].to_vec() },
        22,
        "fixture",
    )
    .expect("joints");
    let options = m2dm_motion_io::export::bvh::BvhOptions::default();
    let ours = m2dm_motion_io::export::bvh::to_bvh_string(&short, &options).expect("bvh");
    let mocapbank = fs::read_to_string(fixtures().join("bvh/mocapbank.bvh")).expect("fixture");
    // The fixture cut to its first 30 frames, so that each input imports quickly.
    let mut cut = String::new();
    let mut frames_seen = None;
    for line in mocapbank.lines() {
        match frames_seen {
            None if line.trim_start().starts_with("Frames:") => {
                cut.push_str("Frames: 30\n");
                frames_seen = Some(0);
            }
            None => {
                cut.push_str(line);
                cut.push('\n');
            }
            Some(n) if n < 31 => {
                cut.push_str(line);
                cut.push('\n');
                frames_seen = Some(n + 1);
            }
            Some(_) => break,
        }
    }
    vec![ours.into_bytes(), cut.into_bytes()]
}

fn bvh_target() -> Target {
    Target {
        name: "bvh",
        text: true,
        seeds: bvh_seeds(),
        run: Box::new(|input| {
            if let Ok(bvh) = Bvh::parse(&text(input), Path::new("fuzz.bvh")) {
                assert_eq!(bvh.values.len(), bvh.frames() * bvh.channels);
                if let Ok(m) = m2dm_motion_io::import::import(&bvh, None) {
                    assert!(m.features.data.iter().all(|v| v.is_finite()), "an import wrote a non-finite feature");
                    assert!(m.joints.positions.iter().flatten().all(|v| v.is_finite()));
                }
            }
        }),
    }
}

fn map_target() -> Target {
    let bvh = Bvh::parse(&text(&bvh_seeds()[1]), Path::new("mocapbank.bvh")).expect("fixture");
    let names = m2dm_core::Skeleton::t2m().names;
    let mut seeds = vec![map_template().into_bytes()];
    for map in JointMap::builtins() {
        let mut s = format!("name = \"{}\"\nunits = \"cm\"\nup = \"y\"\nforward = \"z\"\n\n[joints]\n", map.name);
        for (j, b) in map.joints.iter().enumerate() {
            if let Some(b) = b {
                s.push_str(&format!("{} = \"{b}\"\n", names[j]));
            }
        }
        seeds.push(s.into_bytes());
    }
    Target {
        name: "joint-map",
        text: true,
        seeds,
        run: Box::new(move |input| {
            if let Ok(map) = JointMap::from_toml(&text(input), Path::new("fuzz.toml"))
                && let Ok(mapper) = Mapper::new(&map, &bvh)
            {
                let frame = mapper.frame(&bvh.pose(0));
                assert_eq!(frame.len(), 22);
            }
        }),
    }
}

fn priorities_target() -> Target {
    let p = m2dm_priority::Priorities {
        scores: vec![0.5, 1.5, 1.0, 2.0, 1.0],
        method: m2dm_priority::Method::Static,
        measure: m2dm_priority::Measure::SelfInformation,
        normalisation: m2dm_priority::Normalisation::Code,
        codebook_size: 4,
        vq_run: Some("runs/vq".into()),
        counts: Some(vec![10, 3, 7, 1]),
    };
    let seeds = vec![serde_json::to_vec_pretty(&p).expect("json"), serde_json::to_vec(&p).expect("json")];
    Target {
        name: "priority-json",
        text: true,
        seeds,
        run: Box::new(|input| {
            let Ok(p) = serde_json::from_str::<m2dm_priority::Priorities>(&text(input)) else { return };
            if p.validate().is_err() || p.codebook_size > 4096 {
                return;
            }
            let mut config = m2dm_diffusion::train::DiffusionTrainConfig::tiny();
            config.model.denoiser.num_codes = p.codebook_size;
            if let Ok(schedule) = config.per_code_schedule(Some(&p.scores)) {
                let _ = schedule.steps();
            }
        }),
    }
}

fn config_target(dir: PathBuf) -> Target {
    use m2dm_core::run::RunDir;
    let vq = m2dm_vq::train::VqTrainConfig::tiny();
    let diffusion = m2dm_diffusion::train::DiffusionTrainConfig::tiny();
    let evaluator = m2dm_eval::evaluator::train::EvaluatorTrainConfig::small(DatasetKind::HumanMl3d);
    let seeds = vec![
        serde_json::to_vec_pretty(&vq).expect("json"),
        serde_json::to_vec_pretty(&diffusion).expect("json"),
        serde_json::to_vec_pretty(&evaluator).expect("json"),
    ];
    // A run whose config.json the inputs replace: resuming must refuse or accept, never panic.
    let run = dir.join("run");
    let _ = fs::remove_dir_all(&run);
    drop(RunDir::start(&run, "vq", &String::from_utf8_lossy(&seeds[0]), Default::default()).expect("run"));
    Target {
        name: "config-json",
        text: true,
        seeds,
        run: Box::new(move |input| {
            let t = text(input);
            if let Ok(c) = serde_json::from_str::<m2dm_vq::train::VqTrainConfig>(&t) {
                let _ = c.validate();
            }
            if let Ok(c) = serde_json::from_str::<m2dm_diffusion::train::DiffusionTrainConfig>(&t) {
                let _ = c.validate();
            }
            if let Ok(c) = serde_json::from_str::<m2dm_eval::evaluator::train::EvaluatorTrainConfig>(&t) {
                let _ = c.validate();
            }
            fs::write(run.join("config.json"), input).expect("write");
            let _ = RunDir::resume(&run).map(|r| r.config::<m2dm_vq::train::VqTrainConfig>());
        }),
    }
}

/// Resident and peak resident memory of this process, MB (Linux; 0 elsewhere).
fn memory_mb() -> (u64, u64) {
    let status = fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |key: &str| {
        status
            .lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<u64>().ok())
            .map_or(0, |kb| kb / 1024)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

struct Outcome {
    inputs: u64,
    failures: Vec<String>,
    slowest_ms: f64,
}

fn fuzz(target: &Target, seconds: f64, seed: u64, out: &Path, started_input: &AtomicU64) -> Outcome {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed ^ target.name.bytes().fold(0u64, |h, b| h.rotate_left(5) ^ u64::from(b)));
    let mut current = fs::File::create(out.join(format!("{}.current", target.name))).expect("current input file");
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let mut outcome = Outcome { inputs: 0, failures: Vec::new(), slowest_ms: 0.0 };
    let mut corpus: Vec<Vec<u8>> = target.seeds.clone();
    let mut i = 0u64;
    while Instant::now() < deadline && outcome.failures.len() < 3 {
        let input = if (i as usize) < target.seeds.len() {
            target.seeds[i as usize].clone()
        } else {
            let base = corpus[rng.random_range(0..corpus.len())].clone();
            mutate(&mut rng, &base, &target.seeds, target.text)
        };
        i += 1;
        current
            .seek(SeekFrom::Start(0))
            .and_then(|_| current.set_len(0))
            .and_then(|()| current.write_all(&input))
            .expect("record the input");
        started_input.store(i, Ordering::SeqCst);
        let t = Instant::now();
        let result = panic::catch_unwind(AssertUnwindSafe(|| (target.run)(&input)));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        outcome.slowest_ms = outcome.slowest_ms.max(ms);
        outcome.inputs += 1;
        let failure = match result {
            Err(payload) => Some(format!(
                "panic: {}",
                payload
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| payload.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                    .unwrap_or_default()
            )),
            Ok(()) if ms > SLOW_INPUT.as_secs_f64() * 1e3 => Some(format!("slow: {ms:.0} ms")),
            Ok(()) => None,
        };
        if let Some(why) = failure {
            let path = out.join(format!("{}-failure-{}.bin", target.name, outcome.failures.len()));
            fs::write(&path, &input).expect("save the failing input");
            outcome.failures.push(format!("{why} (input saved to {})", path.display()));
        }
        // Keep some mutants that parse as new bases, so that mutations compound.
        if corpus.len() < 256 && rng.random_bool(0.02) {
            corpus.push(input);
        }
    }
    outcome
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut seconds: f64 = std::env::var("M2DM_FUZZ_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(2.0);
    let mut seed = 0u64;
    let mut only: Option<Vec<String>> = None;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => seconds = args.next().and_then(|s| s.parse().ok()).expect("--seconds S"),
            "--seed" => seed = args.next().and_then(|s| s.parse().ok()).expect("--seed N"),
            "--only" => only = Some(args.next().expect("--only A,B").split(',').map(str::to_owned).collect()),
            // `cargo test -- --ignored` runs the ignored tests only, and no fuzz target is one.
            "--ignored" => return,
            // What cargo's test runner passes (--nocapture, filters) is not for this harness.
            _ => {}
        }
    }
    let out = out_dir();
    fs::create_dir_all(&out).expect("target/fuzz");
    let work = tempfile::tempdir().expect("a temporary directory");
    let targets = vec![
        npy_target(),
        captions_target(),
        split_target(work.path().join("split")),
        bvh_target(),
        map_target(),
        priorities_target(),
        config_target(work.path().to_path_buf()),
    ];
    // Panics are caught and reported per input; the default hook would print each one.
    panic::set_hook(Box::new(|_| {}));

    // The watchdog: an input that runs far too long, or memory past the bound, ends the process with the input
    // under test named (it is in target/fuzz/TARGET.current).
    let state = Arc::new(Mutex::new(String::new()));
    let started_input = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    {
        let (state, started_input, done, out) =
            (Arc::clone(&state), Arc::clone(&started_input), Arc::clone(&done), out.clone());
        std::thread::spawn(move || {
            let mut seen = (0u64, Instant::now());
            while !done.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(100));
                let now = started_input.load(Ordering::SeqCst);
                if now != seen.0 {
                    seen = (now, Instant::now());
                }
                let name = state.lock().map(|s| s.clone()).unwrap_or_default();
                let (rss, _) = memory_mb();
                let stuck = seen.1.elapsed() > SLOW_INPUT * 3;
                if rss > MEMORY_BOUND_MB || stuck {
                    let why = if stuck {
                        "an input ran for a minute".to_owned()
                    } else {
                        format!("resident memory {rss} MB > {MEMORY_BOUND_MB} MB")
                    };
                    eprintln!("fuzz {name}: {why}; the input is {}", out.join(format!("{name}.current")).display());
                    std::process::exit(2);
                }
            }
        });
    }

    let mut failed = false;
    let mut report = Vec::new();
    for target in &targets {
        if only.as_ref().is_some_and(|o| !o.iter().any(|n| n == target.name)) {
            continue;
        }
        if let Ok(mut s) = state.lock() {
            *s = target.name.to_owned();
        }
        let t = Instant::now();
        let outcome = fuzz(target, seconds, seed, &out, &started_input);
        let (_, peak) = memory_mb();
        let line = serde_json::json!({
            "target": target.name,
            "inputs": outcome.inputs,
            "seconds": (t.elapsed().as_secs_f64() * 10.0).round() / 10.0,
            "failures": outcome.failures.len(),
            "slowest_ms": (outcome.slowest_ms * 10.0).round() / 10.0,
            "peak_rss_mb": peak,
        });
        println!("{line}");
        for f in &outcome.failures {
            println!("  {}: {f}", target.name);
        }
        failed |= !outcome.failures.is_empty();
        report.push(line);
    }
    done.store(true, Ordering::SeqCst);
    let summary = serde_json::to_string_pretty(&report).expect("json");
    fs::write(out.join("report.json"), summary).expect("report");
    if failed {
        eprintln!("fuzz: failures above");
        std::process::exit(1);
    }
}
