//! `m2dm demo`: the whole pipeline on the built-in synthetic data, at small sizes, in one command.
//!
//! The stages, each in its own sub-directory of `--out`:
//! 1. `data/`: the synthetic dataset (`m2dm data synth`);
//! 2. `vq/`: the tiny VQ-VAE (`m2dm train vq`), which also tokenises every split;
//! 3. `priority.json`: static priorities from the training tokens (`m2dm priority static`);
//! 4. `linear/` and `static/`: the tiny denoiser trained twice (`m2dm train diffusion`), with the base (linear)
//!    schedule and with the static-priority one;
//! 5. `evaluator/`: a small text–motion evaluator (`m2dm train evaluator`);
//! 6. the protocol (`m2dm eval`) with the rows real, VQ reconstruction, linear, static and random tokens;
//! 7. `samples/`: the static model's motions for four example prompts (`m2dm generate`), as GIF and BVH.
//!
//! It ends with `REPORT.md` (the table, the settings, the timings, the GIFs) and `report.json` (the same numbers:
//! `rows.<row>.<metric> = {mean, ci95}`), and checks the quality bar (R@3, FID against random tokens,
//! MModality). A stage whose output is complete is skipped when the demo runs again with the same settings, and
//! an interrupted training stage resumes from its last checkpoint.
//!
//! Independent trainings run side by side, as child processes ([`side_by_side`](crate::cli::side_by_side)): the
//! VQ-VAE with the evaluator, and the two denoisers. Each computes on one core, so on two cores a pair takes about
//! the time of its longer run. Their output goes to `NAME.log` beside each run directory.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use m2dm_core::dataset::check_dir;
use m2dm_core::npy::write_atomic;
use m2dm_core::run::RunDir;
use m2dm_core::synth::{SynthConfig, write_dataset};
use m2dm_eval::protocol::Interval;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use m2dm_pipeline::Generator;
use m2dm_pipeline::protocol::{EvalOptions, Report, evaluate, table};

use crate::backend::{self, Backend};
use crate::cli::generate::{GenerateArgs, write_samples};
use crate::cli::output::OutputArgs;
use crate::cli::priority::{StaticArgs, StaticMeasure, static_priority_file};
use crate::cli::sampling::SamplingArgs;
use crate::cli::side_by_side::{Job, run_side_by_side};
use crate::progress::Bar;

/// Arguments of `m2dm demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output directory: the dataset, every run, the samples, REPORT.md and report.json.
    #[arg(long, default_value = "demo")]
    pub out: PathBuf,
    /// Smaller everything: finishes in a few minutes, for a first look (the quality bar is not expected to hold).
    #[arg(long)]
    pub quick: bool,
    /// Seed of the data and of every training run.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A JSON plan of your own (the fields of DIR/demo.json: clips, steps of each stage, evaluation sizes) instead of
    /// the full or quick one; its `seed` wins over --seed.
    #[arg(long, conflicts_with_all = ["quick", "seed"])]
    pub plan: Option<PathBuf>,
}

/// The example prompts, generated with the static-priority model at the end.
pub const PROMPTS: [&str; 4] = [
    "a person walks forward",
    "a person jumps forward twice",
    "a person waves with the left hand",
    "a person sits down",
];

/// How much the demo trains and evaluates. Written to `DIR/demo.json`; a second run into the same directory must
/// use the same plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// `full` or `quick`.
    pub name: String,
    /// Seed of the data and every run.
    pub seed: u64,
    /// Synthetic clips.
    pub clips: usize,
    /// VQ-VAE optimisation steps (tiny preset).
    pub vq_steps: u64,
    /// Denoiser optimisation steps, each schedule (tiny preset).
    pub diffusion_steps: u64,
    /// Evaluator optimisation steps (small preset).
    pub evaluator_steps: u64,
    /// Evaluation replications.
    pub replications: usize,
    /// Test items per replication.
    pub eval_items: usize,
    /// Reverse steps when sampling for the evaluation.
    pub eval_sampling_steps: usize,
    /// MModality texts per replication.
    pub mm_texts: usize,
    /// Generations per MModality text.
    pub mm_repeats: usize,
    /// Reverse steps for the example prompts.
    pub sample_steps: usize,
}

impl Plan {
    /// The full demo: about 15 minutes on two CPU cores.
    pub fn full(seed: u64) -> Plan {
        Plan {
            name: "full".into(),
            seed,
            clips: SynthConfig::default().clips,
            vq_steps: 2000,
            diffusion_steps: 3000,
            evaluator_steps: 600,
            replications: 5,
            eval_items: 192,
            eval_sampling_steps: 25,
            mm_texts: 10,
            mm_repeats: 10,
            sample_steps: 100,
        }
    }

    /// `--quick`: a few minutes.
    pub fn quick(seed: u64) -> Plan {
        Plan {
            name: "quick".into(),
            seed,
            clips: 600,
            vq_steps: 300,
            diffusion_steps: 200,
            evaluator_steps: 100,
            replications: 2,
            eval_items: 64,
            eval_sampling_steps: 10,
            mm_texts: 4,
            mm_repeats: 4,
            sample_steps: 25,
        }
    }
}

impl Plan {
    /// Checks that every stage has work to do and the evaluation has whole batches.
    ///
    /// # Errors
    /// The first field out of range, by name.
    pub fn validate(&self) -> anyhow::Result<()> {
        let min = |field: &str, value: u64, least: u64| {
            if value < least { bail!("demo plan `{field}` = {value}, must be at least {least}") } else { Ok(()) }
        };
        min("clips", self.clips as u64, 100)?;
        min("vq_steps", self.vq_steps, 1)?;
        min("diffusion_steps", self.diffusion_steps, 1)?;
        min("evaluator_steps", self.evaluator_steps, 1)?;
        min("replications", self.replications as u64, 1)?;
        min("eval_items", self.eval_items as u64, 32)?;
        min("eval_sampling_steps", self.eval_sampling_steps as u64, 1)?;
        min("mm_repeats", self.mm_repeats as u64, 2)?;
        min("sample_steps", self.sample_steps as u64, 1)?;
        if self.eval_sampling_steps > 100 || self.sample_steps > 100 {
            bail!("demo plan: sampling steps must be at most the models' 100 diffusion steps");
        }
        Ok(())
    }
}

/// The quality bar of the full demo, on the synthetic test split.
#[derive(Debug, Serialize)]
struct QualityBar {
    /// The static row's R@3 over the real row's (at least 0.7).
    r3_ratio: Option<f64>,
    /// The static row's FID over the random-token row's (at most 0.2).
    fid_ratio: Option<f64>,
    /// The static row's MModality (above 0).
    mmodality: Option<f64>,
    /// All three hold.
    passed: bool,
}

/// Stage timings, seconds.
#[derive(Debug, Default, Serialize)]
struct Timings {
    data: f64,
    vq: f64,
    priority: f64,
    linear: f64,
    r#static: f64,
    evaluator: f64,
    eval: f64,
    samples: f64,
    total: f64,
}

/// The metric names of report.json, in table order, with how to read each from a row summary.
const METRICS: [&str; 7] =
    ["r_precision_top1", "r_precision_top2", "r_precision_top3", "fid", "mm_dist", "diversity", "mmodality"];

/// report.json row names for the evaluation's rows.
fn row_key(name: &str) -> &str {
    if name == "reconstruction" { "vq_reconstruction" } else { name }
}

fn interval_json(i: Option<Interval>) -> Value {
    i.map_or(Value::Null, |i| json!({ "mean": i.mean, "ci95": i.conf }))
}

/// `rows.<row>.<metric> = {mean, ci95}` (null for a metric the row does not have).
fn rows_json(report: &Report) -> Value {
    let mut rows = serde_json::Map::new();
    for row in &report.rows {
        let s = &row.summary;
        let rp = |k: usize| s.r_precision.map(|r| r[k]);
        let values = [rp(0), rp(1), rp(2), s.fid, s.mm_dist, s.diversity, s.mmodality];
        let metrics: serde_json::Map<String, Value> =
            METRICS.iter().zip(values).map(|(m, v)| ((*m).to_owned(), interval_json(v))).collect();
        rows.insert(row_key(&row.name).to_owned(), Value::Object(metrics));
    }
    Value::Object(rows)
}

fn mean(rows: &Value, row: &str, metric: &str) -> Option<f64> {
    rows.get(row)?.get(metric)?.get("mean")?.as_f64()
}

fn quality_bar(rows: &Value) -> QualityBar {
    let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    };
    let r3_ratio = ratio(mean(rows, "static", "r_precision_top3"), mean(rows, "real", "r_precision_top3"));
    let fid_ratio = ratio(mean(rows, "static", "fid"), mean(rows, "random_tokens", "fid"));
    let mmodality = mean(rows, "static", "mmodality");
    let passed =
        r3_ratio.is_some_and(|r| r >= 0.7) && fid_ratio.is_some_and(|r| r <= 0.2) && mmodality.is_some_and(|m| m > 0.0);
    QualityBar { r3_ratio, fid_ratio, mmodality, passed }
}

/// A training stage's state in its run directory.
///
/// A kept `model.mpk` must be the one the run wrote (its fingerprint in `run.json`): a damaged or truncated one is
/// not trusted, and the stage resumes from its checkpoint, which writes the model again.
fn stage_state(run: &Path) -> StageState {
    let intact =
        |dir: &Path| RunDir::open(dir).and_then(|r| r.verify_files("model.mpk").map(|()| r.records("model.mpk")));
    if run.join("model.mpk").is_file() {
        match intact(run) {
            Ok(true) => StageState::Done,
            Ok(false) | Err(_) => {
                eprintln!(
                    "warning: {} is not the model its run wrote; resuming the run to write it again",
                    run.join("model.mpk").display()
                );
                StageState::Resume
            }
        }
    } else if run.join("config.json").is_file() {
        StageState::Resume
    } else {
        StageState::Fresh
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StageState {
    Fresh,
    Resume,
    Done,
}

/// Prints a stage header and runs it (unless done), returning its seconds.
fn stage(
    number: usize,
    title: &str,
    state: StageState,
    body: impl FnOnce(bool) -> anyhow::Result<()>,
) -> anyhow::Result<f64> {
    let started = Instant::now();
    match state {
        StageState::Done => {
            eprintln!("[{number}/7] {title}: done already, kept");
            return Ok(0.0);
        }
        StageState::Resume => eprintln!("[{number}/7] {title}: resuming from the last checkpoint"),
        StageState::Fresh => eprintln!("[{number}/7] {title}"),
    }
    body(state == StageState::Resume).with_context(|| format!("demo stage {number} ({title})"))?;
    let seconds = started.elapsed().as_secs_f64();
    eprintln!("[{number}/7] {title}: {seconds:.0} s");
    Ok(seconds)
}

/// A training stage of a side-by-side group: its number and title, its run, the `m2dm` arguments it always takes
/// (its inputs), and those of a fresh run only (a resumed one gets `--resume` instead).
struct TrainStage {
    number: usize,
    title: String,
    command: &'static [&'static str],
    run: PathBuf,
    steps: u64,
    args: Vec<String>,
    fresh_args: Vec<String>,
}

impl TrainStage {
    /// The `m2dm` arguments of the stage's child process: its command, `--out`, its inputs, and `--resume` or
    /// the arguments of a fresh run.
    fn args(&self, state: StageState) -> Vec<String> {
        let mut args = strings(self.command);
        args.extend(["--out".to_owned(), self.run.display().to_string()]);
        args.extend(self.args.iter().cloned());
        if state == StageState::Resume {
            args.push("--resume".to_owned());
        } else {
            args.extend(self.fresh_args.iter().cloned());
        }
        args
    }
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| (*s).to_owned()).collect()
}

/// Prints each stage's header, runs the stages not done yet side by side, and returns each one's seconds (0 for
/// those done already).
fn stage_group(stages: &[TrainStage]) -> anyhow::Result<Vec<f64>> {
    let mut jobs = Vec::new();
    let mut todo = Vec::new();
    for (i, st) in stages.iter().enumerate() {
        let state = stage_state(&st.run);
        match state {
            StageState::Done => {
                eprintln!("[{}/7] {}: done already, kept", st.number, st.title);
                continue;
            }
            StageState::Resume => eprintln!("[{}/7] {}: resuming from the last checkpoint", st.number, st.title),
            StageState::Fresh => eprintln!("[{}/7] {}", st.number, st.title),
        }
        let args = st.args(state);
        let name = st.run.file_name().map_or_else(|| "run".into(), |n| n.to_string_lossy().into_owned());
        let log = st.run.with_file_name(format!("{name}.log"));
        jobs.push(Job { label: format!("[{}/7] {name}", st.number), args, run: st.run.clone(), steps: st.steps, log });
        todo.push(i);
    }
    let mut seconds = vec![0.0; stages.len()];
    if jobs.is_empty() {
        return Ok(seconds);
    }
    let numbers: Vec<String> = todo.iter().map(|&i| stages[i].number.to_string()).collect();
    let spent = run_side_by_side(&jobs).with_context(|| format!("demo stage(s) {}", numbers.join(" and ")))?;
    for (&i, s) in todo.iter().zip(spent) {
        eprintln!("[{}/7] {}: {s:.0} s", stages[i].number, stages[i].title);
        seconds[i] = s;
    }
    Ok(seconds)
}

/// The first side-by-side group: the VQ-VAE (stage 2) and the evaluator (stage 6), which need only the data.
fn first_trainings(plan: &Plan, data: &Path, vq: &Path, evaluator: &Path) -> Vec<TrainStage> {
    let (d, seed) = (data.display().to_string(), plan.seed.to_string());
    vec![
        TrainStage {
            number: 2,
            title: format!("VQ-VAE, tiny, {} steps", plan.vq_steps),
            command: &["train", "vq"],
            run: vq.to_path_buf(),
            steps: plan.vq_steps,
            args: strings(&["--data", &d]),
            fresh_args: strings(&["--preset", "tiny", "--steps", &plan.vq_steps.to_string(), "--seed", &seed]),
        },
        TrainStage {
            number: 6,
            title: format!("evaluator, small, {} steps", plan.evaluator_steps),
            command: &["train", "evaluator"],
            run: evaluator.to_path_buf(),
            steps: plan.evaluator_steps,
            args: strings(&["--data", &d]),
            fresh_args: strings(&["--preset", "small", "--steps", &plan.evaluator_steps.to_string(), "--seed", &seed]),
        },
    ]
}

/// The second group: the denoiser with the linear schedule (stage 4) and with the static priorities (stage 5).
fn denoiser_trainings(
    plan: &Plan,
    data: &Path,
    vq: &Path,
    priority: &Path,
    linear: &Path,
    static_run: &Path,
) -> Vec<TrainStage> {
    let (d, seed, steps) = (data.display().to_string(), plan.seed.to_string(), plan.diffusion_steps);
    let (v, p) = (vq.display().to_string(), priority.display().to_string());
    let diffusion_args = |priority: Option<&str>| {
        let mut args = strings(&["--preset", "tiny", "--steps", &steps.to_string(), "--seed", &seed]);
        if let Some(p) = priority {
            args.extend(["--priority".to_owned(), p.to_owned()]);
        }
        args
    };
    vec![
        TrainStage {
            number: 4,
            title: format!("denoiser, linear schedule, {steps} steps"),
            command: &["train", "diffusion"],
            run: linear.to_path_buf(),
            steps,
            args: strings(&["--vq", &v, "--data", &d]),
            fresh_args: diffusion_args(None),
        },
        TrainStage {
            number: 5,
            title: format!("denoiser, static-priority schedule, {steps} steps"),
            command: &["train", "diffusion"],
            run: static_run.to_path_buf(),
            steps,
            args: strings(&["--vq", &v, "--data", &d]),
            fresh_args: diffusion_args(Some(&p)),
        },
    ]
}

/// Checks that `out` holds nothing or an earlier demo with the same plan, and records the plan.
fn prepare(out: &Path, plan: &Plan) -> anyhow::Result<()> {
    let record = out.join("demo.json");
    if record.is_file() {
        let text = std::fs::read_to_string(&record).with_context(|| format!("cannot read {}", record.display()))?;
        let earlier: Plan =
            serde_json::from_str(&text).with_context(|| format!("{} is not a demo plan", record.display()))?;
        if &earlier != plan {
            bail!(
                "{} holds a demo with other settings (the {} plan, seed {}); use another --out, or the same settings \
                 to continue it",
                out.display(),
                earlier.name,
                earlier.seed
            );
        }
        return Ok(());
    }
    if let Ok(mut entries) = std::fs::read_dir(out)
        && entries.next().is_some()
    {
        bail!("{} is not empty and holds no demo; choose a new --out", out.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    write_atomic(&record, serde_json::to_string_pretty(plan)?.as_bytes())?;
    Ok(())
}

/// A folder name for a prompt.
fn slug(prompt: &str) -> String {
    prompt.split_whitespace().collect::<Vec<_>>().join("_")
}

/// Run `m2dm demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let plan = match &args.plan {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).with_context(|| format!("cannot read the plan {}", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("{} is not a demo plan", path.display()))?
        }
        None if args.quick => Plan::quick(args.seed),
        None => Plan::full(args.seed),
    };
    plan.validate()?;
    let out = &args.out;
    prepare(out, &plan)?;
    eprintln!("m2dm demo ({} plan, seed {}, {} backend) -> {}", plan.name, plan.seed, backend::NAME, out.display());
    let data = out.join("data");
    let vq = out.join("vq");
    let priority = out.join("priority.json");
    let (linear, static_run) = (out.join("linear"), out.join("static"));
    let evaluator = out.join("evaluator");
    let mut t = Timings::default();

    // A kept stage is checked, not trusted: the dataset must pass `data check`, the priorities must load.
    let data_state = if !data.join("synth.json").is_file() {
        StageState::Fresh
    } else if check_dir(&data, m2dm_core::DatasetKind::HumanMl3d).is_ok_and(|r| r.is_ok()) {
        StageState::Done
    } else {
        eprintln!("warning: the kept dataset {} has problems (`m2dm data check`); writing it again", data.display());
        StageState::Fresh
    };
    t.data = stage(1, &format!("synthetic dataset, {} clips", plan.clips), data_state, |_| {
        if data.exists() {
            std::fs::remove_dir_all(&data).with_context(|| format!("cannot remove the partial {}", data.display()))?;
        }
        let config = SynthConfig { clips: plan.clips, seed: plan.seed, ..SynthConfig::default() };
        let report = write_dataset(&data, &config)?;
        eprintln!("{report}");
        Ok(())
    })?;

    let spent = stage_group(&first_trainings(&plan, &data, &vq, &evaluator))?;
    (t.vq, t.evaluator) = (spent[0], spent[1]);

    let priority_state = match m2dm_priority::Priorities::load(&priority) {
        Ok(_) => StageState::Done,
        Err(_) if priority.exists() => {
            eprintln!("warning: the kept {} does not load; computing it again", priority.display());
            StageState::Fresh
        }
        Err(_) => StageState::Fresh,
    };
    t.priority = stage(3, "static priorities (tokenising every split)", priority_state, |_| {
        let args = StaticArgs {
            vq: vq.clone(),
            data: data.clone(),
            measure: StaticMeasure::SelfInformation,
            out: priority.clone(),
            // Only a missing or damaged file is written here.
            force: true,
        };
        static_priority_file(&args).map(drop)
    })?;

    let spent = stage_group(&denoiser_trainings(&plan, &data, &vq, &priority, &linear, &static_run))?;
    (t.linear, t.r#static) = (spent[0], spent[1]);

    // The evaluation and the samples run again when a stage trained now or there is no report yet.
    let trained_now = [t.data, t.vq, t.priority, t.linear, t.r#static, t.evaluator].iter().any(|&s| s > 0.0);
    if !trained_now && out.join("report.json").is_file() && out.join("REPORT.md").is_file() {
        eprintln!(
            "[7/7] evaluation and example prompts: done already, kept ({} and {})",
            out.join("REPORT.md").display(),
            out.join("report.json").display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let eval_started = Instant::now();
    eprintln!(
        "[7/7] evaluation ({} replications x {} test items, {} sampling steps) and {} example prompts",
        plan.replications,
        plan.eval_items,
        plan.eval_sampling_steps,
        PROMPTS.len()
    );
    let options = EvalOptions {
        replications: plan.replications,
        mm_texts: plan.mm_texts,
        mm_repeats: plan.mm_repeats,
        mm_times: plan.mm_repeats.min(10),
        diversity_times: 300,
        max_items: Some(plan.eval_items),
        steps: Some(plan.eval_sampling_steps),
        guidance: 1.0,
        truncation: 1.0,
        temperature: 1.0,
        generated: true,
        random_tokens: true,
        composed: false,
        paraphrases: None,
        seed: plan.seed,
    };
    let runs = [("linear".to_owned(), linear.clone()), ("static".to_owned(), static_run.clone())];
    let report = evaluate::<Backend>(&runs, &evaluator, &data, &options, &backend::device(), &mut Bar::new())
        .context("demo stage 7 (evaluation)")?;
    t.eval = eval_started.elapsed().as_secs_f64();

    let samples_started = Instant::now();
    let samples = out.join("samples");
    let generator = Generator::<Backend>::load(&static_run, &backend::device()).context("demo stage 7")?;
    for (i, prompt) in PROMPTS.iter().enumerate() {
        let args = GenerateArgs {
            model: None,
            text: (*prompt).to_owned(),
            length: None,
            edit: None,
            span: None,
            prefix: None,
            sampling: SamplingArgs { steps: Some(plan.sample_steps), guidance: 1.0, truncation: 1.0, temperature: 1.0 },
            seed: plan.seed + i as u64,
            count: 1,
            // The demo's own folder (checked by `prepare`): its samples are replaced.
            output: OutputArgs { out: samples.join(slug(prompt)), no_render: false, gif_size: 480, force: true },
        };
        write_samples(&generator, &args).with_context(|| format!("demo stage 7 (generating {prompt:?})"))?;
    }
    t.samples = samples_started.elapsed().as_secs_f64();
    t.total = started.elapsed().as_secs_f64();

    let rows = rows_json(&report);
    let bar = quality_bar(&rows);
    let json = json!({
        "plan": plan,
        "rows": rows,
        "quality_bar": bar,
        "timings_s": t,
        "evaluation": { "settings": report.settings, "seconds": report.seconds },
        "samples": PROMPTS.iter().map(|p| json!({
            "text": p,
            "dir": format!("samples/{}", slug(p)),
            "gif": format!("samples/{}/motion.gif", slug(p)),
            "bvh": format!("samples/{}/motion.bvh", slug(p)),
        })).collect::<Vec<_>>(),
        "backend": backend::NAME,
    });
    write_atomic(&out.join("report.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
    let markdown = report_markdown(&plan, &report, &bar, &t);
    write_atomic(&out.join("REPORT.md"), markdown.as_bytes())?;
    eprintln!("\n{}", table(&report.rows));
    eprintln!(
        "quality bar ({}): static R@3 / real R@3 = {}, static FID / random-token FID = {}, static MModality = {}",
        if bar.passed { "met" } else { "NOT met" },
        fmt(bar.r3_ratio),
        fmt(bar.fid_ratio),
        fmt(bar.mmodality)
    );
    eprintln!(
        "demo finished in {:.0} s: {} and {}",
        t.total,
        out.join("REPORT.md").display(),
        out.join("report.json").display()
    );
    Ok(ExitCode::SUCCESS)
}

fn fmt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
}

fn report_markdown(plan: &Plan, report: &Report, bar: &QualityBar, t: &Timings) -> String {
    let st = &report.settings;
    let mut s = String::from("# m2dm demo report\n\n");
    s.push_str(&format!(
        "The whole pipeline on the built-in synthetic data ({} plan, seed {}, {} backend), written by `m2dm demo{}`.\n\n",
        plan.name,
        plan.seed,
        backend::NAME,
        if plan.name == "quick" { " --quick" } else { "" }
    ));
    s.push_str(&format!(
        "## Metrics\n\nThe synthetic test split through the evaluator trained in `evaluator/`: {} replications of {} \
         items, mean ± 95% interval; generated rows sampled with {} of {} steps at the test motions' lengths. \
         `reconstruction` is the VQ-VAE's encode-decode of the real motions, `random_tokens` decodes uniformly \
         random codes.\n\n",
        st.replications, st.items_per_replication, st.sampling_steps, st.diffusion_steps
    ));
    s.push_str(&table(&report.rows));
    s.push_str(&format!(
        "\nQuality bar ({}): static R@3 / real R@3 = {} (at least 0.7), static FID / random-token FID = {} (at most \
         0.2), static MModality = {} (above 0).\n\n",
        if bar.passed { "met" } else { "not met" },
        fmt(bar.r3_ratio),
        fmt(bar.fid_ratio),
        fmt(bar.mmodality)
    ));
    s.push_str("## Example prompts (static-priority model)\n\n");
    for p in PROMPTS {
        s.push_str(&format!("### {p}\n\n![{p}](samples/{}/motion.gif)\n\n", slug(p)));
        s.push_str(&format!("Files: `samples/{}/` (motion.bvh, features.npy, joints.npy, tokens.json).\n\n", slug(p)));
    }
    s.push_str("## Settings\n\n| | |\n|---|---|\n");
    let rows = [
        ("synthetic clips", plan.clips.to_string()),
        ("VQ-VAE", format!("tiny preset, {} steps (`vq/`)", plan.vq_steps)),
        ("priorities", "static, self-information of the training tokens (`priority.json`)".to_owned()),
        ("denoiser", format!("tiny preset, {} steps each (`linear/`, `static/`)", plan.diffusion_steps)),
        ("evaluator", format!("small preset, {} steps (`evaluator/`)", plan.evaluator_steps)),
        (
            "evaluation",
            format!(
                "{} replications x {} items, MModality {} texts x {}",
                plan.replications, plan.eval_items, st.mm_texts, st.mm_repeats
            ),
        ),
        ("example prompts", format!("{} reverse steps, seeds {}..", plan.sample_steps, plan.seed)),
    ];
    for (k, v) in rows {
        s.push_str(&format!("| {k} | {v} |\n"));
    }
    s.push_str(
        "\n## Timings (seconds; 0: kept from an earlier run)\n\nThe VQ-VAE and the evaluator trained side by side, as \
         did the two denoisers (one process each), so the total is less than the sum.\n\n| stage | s |\n|---|---|\n",
    );
    for (k, v) in [
        ("data", t.data),
        ("VQ-VAE", t.vq),
        ("priorities", t.priority),
        ("denoiser, linear", t.linear),
        ("denoiser, static", t.r#static),
        ("evaluator", t.evaluator),
        ("evaluation", t.eval),
        ("example prompts", t.samples),
        ("total", t.total),
    ] {
        s.push_str(&format!("| {k} | {v:.0} |\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(static_r3: f64, real_r3: f64, static_fid: f64, random_fid: f64, mm: Option<f64>) -> Value {
        let m = |v: f64| json!({ "mean": v, "ci95": 0.01 });
        json!({
            "real": { "r_precision_top3": m(real_r3), "fid": m(0.1), "mmodality": null },
            "static": {
                "r_precision_top3": m(static_r3),
                "fid": m(static_fid),
                "mmodality": mm.map_or(Value::Null, m),
            },
            "random_tokens": { "r_precision_top3": m(0.1), "fid": m(random_fid), "mmodality": null },
        })
    }

    #[test]
    fn the_quality_bar_holds_only_when_all_three_do() {
        assert!(quality_bar(&rows(0.8, 1.0, 1.0, 10.0, Some(0.5))).passed);
        assert!(!quality_bar(&rows(0.69, 1.0, 1.0, 10.0, Some(0.5))).passed, "R@3 ratio below 0.7");
        assert!(!quality_bar(&rows(0.8, 1.0, 2.1, 10.0, Some(0.5))).passed, "FID ratio above 0.2");
        assert!(!quality_bar(&rows(0.8, 1.0, 1.0, 10.0, Some(0.0))).passed, "MModality 0");
        assert!(!quality_bar(&rows(0.8, 1.0, 1.0, 10.0, None)).passed, "MModality missing");
        let bar = quality_bar(&rows(0.8, 1.0, 1.0, 10.0, Some(0.5)));
        assert!((bar.r3_ratio.unwrap() - 0.8).abs() < 1e-12);
        assert!((bar.fid_ratio.unwrap() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn report_rows_are_renamed_for_report_json() {
        assert_eq!(row_key("reconstruction"), "vq_reconstruction");
        assert_eq!(row_key("static"), "static");
    }

    #[test]
    fn a_kept_stage_is_trusted_only_while_its_model_is_the_one_its_run_wrote() {
        let dir = tempfile::tempdir().unwrap();
        let run_dir = dir.path().join("vq");
        assert_eq!(stage_state(&run_dir), StageState::Fresh);
        let run = RunDir::start(&run_dir, "vq", "{}", Default::default()).unwrap();
        assert_eq!(stage_state(&run_dir), StageState::Resume);
        run.write_file("model.mpk", &[7u8; 1000]).unwrap();
        drop(run);
        assert_eq!(stage_state(&run_dir), StageState::Done);
        std::fs::write(run_dir.join("model.mpk"), [7u8; 500]).unwrap();
        assert_eq!(stage_state(&run_dir), StageState::Resume, "a truncated model.mpk is not kept");
    }

    #[test]
    fn every_training_stage_passes_arguments_the_command_line_takes() {
        use clap::Parser;
        let out = Path::new("/demo");
        let (data, vq, evaluator) = (out.join("data"), out.join("vq"), out.join("evaluator"));
        let (priority, linear, static_run) = (out.join("priority.json"), out.join("linear"), out.join("static"));
        for plan in [Plan::quick(0), Plan::full(7)] {
            let mut stages = first_trainings(&plan, &data, &vq, &evaluator);
            stages.extend(denoiser_trainings(&plan, &data, &vq, &priority, &linear, &static_run));
            assert_eq!(stages.iter().map(|s| s.number).collect::<Vec<_>>(), [2, 6, 4, 5]);
            for stage in &stages {
                for state in [StageState::Fresh, StageState::Resume] {
                    let args = stage.args(state);
                    let parsed =
                        crate::cli::Cli::try_parse_from(std::iter::once("m2dm".to_owned()).chain(args.clone()))
                            .unwrap_or_else(|e| {
                                panic!("stage {} ({state:?}): m2dm {}: {e}", stage.number, args.join(" "))
                            });
                    assert!(matches!(parsed.command, crate::cli::Command::Train(_)), "{args:?}");
                    assert_eq!(args.contains(&"--resume".to_owned()), state == StageState::Resume, "{args:?}");
                }
            }
            let fresh = stages[3].args(StageState::Fresh);
            assert!(fresh.windows(2).any(|w| w[0] == "--priority" && w[1] == priority.display().to_string()));
            assert!(fresh.windows(2).any(|w| w[0] == "--steps" && w[1] == plan.diffusion_steps.to_string()));
        }
    }

    #[test]
    fn a_directory_with_another_plan_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        prepare(dir.path(), &Plan::quick(0)).unwrap();
        prepare(dir.path(), &Plan::quick(0)).unwrap();
        let err = prepare(dir.path(), &Plan::full(0)).unwrap_err().to_string();
        assert!(err.contains("other settings"), "{err}");
        let other = tempfile::tempdir().unwrap();
        std::fs::write(other.path().join("keep.txt"), "mine").unwrap();
        let err = prepare(other.path(), &Plan::quick(0)).unwrap_err().to_string();
        assert!(err.contains("not empty"), "{err}");
        assert_eq!(std::fs::read_to_string(other.path().join("keep.txt")).unwrap(), "mine");
    }
}
