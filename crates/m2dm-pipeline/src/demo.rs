//! The demo: the whole pipeline on the built-in synthetic data, at small sizes. This module holds what the demo
//! decides and writes, apart from how it runs its stages: the [`Plan`] (how much it trains and evaluates), the
//! state a stage finds its output in ([`stage_state`]), the evaluation settings, and the report (`report.json`
//! and `REPORT.md`, with the quality bar). The `m2dm demo` command runs the stages.

use std::path::Path;

use m2dm_core::dataset::check_dir;
use m2dm_core::npy::write_atomic;
use m2dm_core::run::RunDir;
use m2dm_core::synth::SynthConfig;
use m2dm_eval::protocol::Interval;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::error::{Error, Result, loading};
use crate::protocol::{EvalOptions, Report, table};

/// The example prompts, generated with the static-priority model at the end.
pub const PROMPTS: [&str; 4] = [
    "a person walks forward",
    "a person jumps forward twice",
    "a person waves with the left hand",
    "a person sits down",
];

/// The number of stages (the demo's headers count `[n/7]`).
pub const STAGES: usize = 7;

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

    /// A plan of the user's own, from a JSON file with the fields of `DIR/demo.json`.
    ///
    /// # Errors
    /// [`Error::Load`] when the file cannot be read or is not a plan.
    pub fn load(path: &Path) -> Result<Plan> {
        let text = std::fs::read_to_string(path).map_err(loading("the demo plan", path))?;
        serde_json::from_str(&text).map_err(loading("the demo plan", path))
    }

    /// Checks that every stage has work to do and the evaluation has whole batches.
    ///
    /// # Errors
    /// [`Error::DemoPlan`] naming the first field out of range.
    pub fn validate(&self) -> Result<()> {
        let min = |field: &str, value: u64, least: u64| {
            if value < least {
                Err(Error::DemoPlan(format!("`{field}` = {value}, must be at least {least}")))
            } else {
                Ok(())
            }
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
            return Err(Error::DemoPlan("sampling steps must be at most the models' 100 diffusion steps".into()));
        }
        Ok(())
    }

    /// The evaluation of stage 7: the rows real, VQ reconstruction, the generated runs and random tokens.
    pub fn eval_options(&self) -> EvalOptions {
        EvalOptions {
            replications: self.replications,
            mm_texts: self.mm_texts,
            mm_repeats: self.mm_repeats,
            mm_times: self.mm_repeats.min(10),
            diversity_times: 300,
            max_items: Some(self.eval_items),
            steps: Some(self.eval_sampling_steps),
            guidance: 1.0,
            truncation: 1.0,
            temperature: 1.0,
            generated: true,
            random_tokens: true,
            composed: false,
            paraphrases: None,
            lengths: crate::protocol::Lengths::Free,
            random_crop: true,
            seed: self.seed,
        }
    }
}

/// Checks that `out` holds nothing or an earlier demo with the same plan, and records the plan in `out/demo.json`.
///
/// # Errors
/// [`Error::DemoDir`] for a directory holding something else or another plan; a file that cannot be written.
pub fn prepare(out: &Path, plan: &Plan) -> Result<()> {
    record_plan(out, "demo.json", plan, "demo", |earlier: &Plan| {
        format!("the {} plan, seed {}", earlier.name, earlier.seed)
    })
}

/// Checks that `out` holds nothing or an earlier run of the same `plan` (recorded in `out/file`), and records it:
/// the demo's and the ablation's directories. `what` names such a run ("demo"), `describe` an earlier plan.
///
/// # Errors
/// [`Error::DemoDir`] for a directory holding something else or another plan; a file that cannot be written.
pub(crate) fn record_plan<P: Serialize + serde::de::DeserializeOwned + PartialEq>(
    out: &Path,
    file: &str,
    plan: &P,
    what: &str,
    describe: impl Fn(&P) -> String,
) -> Result<()> {
    let record = out.join(file);
    let refuse = |problem: String| Err(Error::DemoDir { dir: out.to_path_buf(), problem });
    let article = if what.starts_with(['a', 'e', 'i', 'o', 'u']) { "an" } else { "a" };
    if record.is_file() {
        let text = std::fs::read_to_string(&record).map_err(loading("the plan", &record))?;
        let earlier: P = serde_json::from_str(&text).map_err(loading("the plan", &record))?;
        if &earlier != plan {
            return refuse(format!(
                "holds {article} {what} with other settings ({}); use another --out, or the same settings to \
                 continue it",
                describe(&earlier)
            ));
        }
        return Ok(());
    }
    if let Ok(mut entries) = std::fs::read_dir(out)
        && entries.next().is_some()
    {
        return refuse(format!("is not empty and holds no {what}; choose a new --out"));
    }
    std::fs::create_dir_all(out).map_err(|source| m2dm_core::Error::Write { path: out.to_path_buf(), source })?;
    let json = serde_json::to_string_pretty(plan).map_err(|e| Error::DemoPlan(e.to_string()))?;
    write_atomic(&record, json.as_bytes())?;
    Ok(())
}

/// A folder name for a prompt.
pub fn slug(prompt: &str) -> String {
    prompt.split_whitespace().collect::<Vec<_>>().join("_")
}

/// The state a stage finds its output in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StageState {
    /// Nothing there: run it.
    Fresh,
    /// An interrupted run: resume it from its last checkpoint.
    Resume,
    /// A finished run whose `model.mpk` is not the one it wrote (damaged, truncated): resume it from its
    /// checkpoint, which writes the model again.
    Damaged,
    /// Complete: keep it.
    Done,
}

impl StageState {
    /// Whether the stage continues a run (from its last checkpoint).
    pub fn resumes(self) -> bool {
        matches!(self, StageState::Resume | StageState::Damaged)
    }
}

/// The state of a training stage's run directory. A kept `model.mpk` must be the one the run wrote (its
/// fingerprint in `run.json`).
pub fn stage_state(run: &Path) -> StageState {
    let intact =
        |dir: &Path| RunDir::open(dir).and_then(|r| r.verify_files("model.mpk").map(|()| r.records("model.mpk")));
    if run.join("model.mpk").is_file() {
        match intact(run) {
            Ok(true) => StageState::Done,
            Ok(false) | Err(_) => StageState::Damaged,
        }
    } else if run.join("config.json").is_file() {
        StageState::Resume
    } else {
        StageState::Fresh
    }
}

/// The state of the dataset stage: done when `data` holds a synthetic set that passes `m2dm data check`,
/// [`StageState::Damaged`] when it holds one that does not (it is written again), else fresh.
pub fn data_state(data: &Path) -> StageState {
    if !data.join("synth.json").is_file() {
        StageState::Fresh
    } else if check_dir(data, m2dm_core::DatasetKind::HumanMl3d).is_ok_and(|r| r.is_ok()) {
        StageState::Done
    } else {
        StageState::Damaged
    }
}

/// The state of the priority stage: done when the file loads, [`StageState::Damaged`] when it is there but does
/// not (it is computed again), else fresh.
pub fn priority_state(priority: &Path) -> StageState {
    match m2dm_priority::Priorities::load(priority) {
        Ok(_) => StageState::Done,
        Err(_) if priority.exists() => StageState::Damaged,
        Err(_) => StageState::Fresh,
    }
}

/// Stage timings, seconds (0: kept from an earlier run).
#[derive(Debug, Default, Clone, Serialize)]
pub struct Timings {
    /// The synthetic dataset.
    pub data: f64,
    /// The VQ-VAE.
    pub vq: f64,
    /// The static priorities.
    pub priority: f64,
    /// The denoiser with the linear schedule.
    pub linear: f64,
    /// The denoiser with the static-priority schedule.
    pub r#static: f64,
    /// The evaluator.
    pub evaluator: f64,
    /// The evaluation.
    pub eval: f64,
    /// The example prompts.
    pub samples: f64,
    /// All of it.
    pub total: f64,
}

impl Timings {
    /// Whether a stage before the evaluation ran now (then the evaluation and samples must run again).
    pub fn trained_now(&self) -> bool {
        [self.data, self.vq, self.priority, self.linear, self.r#static, self.evaluator].iter().any(|&s| s > 0.0)
    }
}

/// The quality bar of the full demo, on the synthetic test split.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QualityBar {
    /// The static row's R@3 over the real row's (at least 0.7).
    pub r3_ratio: Option<f64>,
    /// The static row's FID over the random-token row's (at most 0.2).
    pub fid_ratio: Option<f64>,
    /// The static row's MModality (above 0).
    pub mmodality: Option<f64>,
    /// All three hold.
    pub passed: bool,
}

impl QualityBar {
    /// The bar of `rows` (as [`rows_json`] writes them).
    pub fn of(rows: &Value) -> QualityBar {
        let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        let r3_ratio = ratio(mean(rows, "static", "r_precision_top3"), mean(rows, "real", "r_precision_top3"));
        let fid_ratio = ratio(mean(rows, "static", "fid"), mean(rows, "random_tokens", "fid"));
        let mmodality = mean(rows, "static", "mmodality");
        let passed = r3_ratio.is_some_and(|r| r >= 0.7)
            && fid_ratio.is_some_and(|r| r <= 0.2)
            && mmodality.is_some_and(|m| m > 0.0);
        QualityBar { r3_ratio, fid_ratio, mmodality, passed }
    }

    /// The bar in a sentence, after "quality bar ".
    pub fn sentence(&self) -> String {
        format!(
            "({}): static R@3 / real R@3 = {} (at least 0.7), static FID / random-token FID = {} (at most 0.2), \
             static MModality = {} (above 0)",
            if self.passed { "met" } else { "not met" },
            fmt(self.r3_ratio),
            fmt(self.fid_ratio),
            fmt(self.mmodality)
        )
    }
}

/// The metric names of report.json, in table order.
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
pub fn rows_json(report: &Report) -> Value {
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

fn fmt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
}

/// What the demo ends with: the evaluation, its bar and the timings, for the `backend` it ran on.
#[derive(Debug, Clone)]
pub struct DemoReport<'a> {
    plan: &'a Plan,
    report: &'a Report,
    timings: &'a Timings,
    backend: &'a str,
    /// The evaluation's rows as report.json has them.
    rows: Value,
    bar: QualityBar,
}

impl<'a> DemoReport<'a> {
    /// The report of `plan`'s evaluation `report`, with the stage `timings`, on `backend`.
    pub fn new(plan: &'a Plan, report: &'a Report, timings: &'a Timings, backend: &'a str) -> DemoReport<'a> {
        let rows = rows_json(report);
        let bar = QualityBar::of(&rows);
        DemoReport { plan, report, timings, backend, rows, bar }
    }

    /// The quality bar of the evaluation.
    pub fn quality_bar(&self) -> &QualityBar {
        &self.bar
    }

    /// `report.json`: `rows.<row>.<metric> = {mean, ci95}`, the quality bar, the timings, the settings and the
    /// sample files.
    pub fn json(&self) -> Value {
        json!({
            "plan": self.plan,
            "rows": self.rows,
            "quality_bar": self.bar,
            "timings_s": self.timings,
            "evaluation": { "settings": self.report.settings, "seconds": self.report.seconds },
            "samples": PROMPTS.iter().map(|p| json!({
                "text": p,
                "dir": format!("samples/{}", slug(p)),
                "gif": format!("samples/{}/motion.gif", slug(p)),
                "bvh": format!("samples/{}/motion.bvh", slug(p)),
            })).collect::<Vec<_>>(),
            "backend": self.backend,
        })
    }

    /// `REPORT.md`: the table, the bar, the example prompts' GIFs, the settings and the timings.
    pub fn markdown(&self) -> String {
        let (plan, st, t, bar) = (self.plan, &self.report.settings, self.timings, &self.bar);
        let mut s = String::from("# m2dm demo report\n\n");
        s.push_str(&format!(
            "The whole pipeline on the built-in synthetic data ({} plan, seed {}, {} backend), written by `m2dm \
             demo{}`.\n\n",
            plan.name,
            plan.seed,
            self.backend,
            if plan.name == "quick" { " --quick" } else { "" }
        ));
        s.push_str(&format!(
            "## Metrics\n\nThe synthetic test split through the evaluator trained in `evaluator/`: {} replications of \
             {} items, mean ± 95% interval; generated rows sampled with {} of {} steps, {}. `reconstruction` is the \
             VQ-VAE's encode-decode of the real motions, `random_tokens` decodes uniformly random codes.\n\n",
            st.replications,
            st.items_per_replication,
            st.sampling_steps,
            st.diffusion_steps,
            match st.lengths {
                crate::protocol::Lengths::Free => "each of the length the model chose ([PAD])",
                crate::protocol::Lengths::GroundTruth => "at the test motions' lengths",
            }
        ));
        s.push_str(&table(&self.report.rows));
        s.push_str(&format!("\nQuality bar {}.\n\n", bar.sentence()));
        s.push_str("## Example prompts (static-priority model)\n\n");
        for p in PROMPTS {
            s.push_str(&format!("### {p}\n\n![{p}](samples/{}/motion.gif)\n\n", slug(p)));
            s.push_str(&format!(
                "Files: `samples/{}/` (motion.bvh, features.npy, joints.npy, tokens.json).\n\n",
                slug(p)
            ));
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
            "\n## Timings (seconds; 0: kept from an earlier run)\n\nThe VQ-VAE and the evaluator trained side by \
             side, as did the two denoisers (one process each), so the total is less than the sum.\n\n| stage | s \
             |\n|---|---|\n",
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
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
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
        assert!(QualityBar::of(&rows(0.8, 1.0, 1.0, 10.0, Some(0.5))).passed);
        assert!(!QualityBar::of(&rows(0.69, 1.0, 1.0, 10.0, Some(0.5))).passed, "R@3 ratio below 0.7");
        assert!(!QualityBar::of(&rows(0.8, 1.0, 2.1, 10.0, Some(0.5))).passed, "FID ratio above 0.2");
        assert!(!QualityBar::of(&rows(0.8, 1.0, 1.0, 10.0, Some(0.0))).passed, "MModality 0");
        assert!(!QualityBar::of(&rows(0.8, 1.0, 1.0, 10.0, None)).passed, "MModality missing");
        let bar = QualityBar::of(&rows(0.8, 1.0, 1.0, 10.0, Some(0.5)));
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
        let state = stage_state(&run_dir);
        assert!(state != StageState::Done && state.resumes(), "a truncated model.mpk is not kept: {state:?}");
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

    #[test]
    fn plans_out_of_range_are_refused_by_field() {
        assert!(Plan::quick(0).validate().is_ok() && Plan::full(3).validate().is_ok());
        let err = Plan { eval_items: 8, ..Plan::quick(0) }.validate().unwrap_err().to_string();
        assert!(err.contains("`eval_items` = 8"), "{err}");
        let err = Plan { sample_steps: 101, ..Plan::quick(0) }.validate().unwrap_err().to_string();
        assert!(err.contains("at most"), "{err}");
    }
}
