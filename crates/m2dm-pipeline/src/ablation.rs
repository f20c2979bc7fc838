//! The paper's central claim on the synthetic set (`m2dm demo --ablation`): Table 1's comparison of the uniform
//! (linear) schedule with static and dynamic priorities, and Fig. 6's codebook usage with and without l2 + L_orth.
//!
//! The ablation trains, on one synthetic dataset, one evaluator and the demo's tiny VQ-VAE twice: as the paper's
//! (l2-normalised lookup and the orthogonal regulariser) and without both. On the first it computes static
//! priorities (self-information of the training tokens) and dynamic ones (a masking agent against its decoder),
//! and trains the tiny denoiser with each of the three schedules for every seed of the plan. One evaluation
//! ([`crate::protocol`]) scores every denoiser; each schedule's row is the mean over its seeds with a Student-t
//! 95% interval over the seeds ([`SeedInterval`]), because the seed, not the replication, is what varies most
//! between two trainings. A schedule beats linear on a metric when the two intervals do not overlap
//! ([`Verdict`]).
//!
//! This module holds what the ablation decides and writes: the [`AblationPlan`], the run names, the rows, the
//! verdicts and the report (`ablation.json`, `ABLATION.md`). The `m2dm demo --ablation` command runs the stages.

use std::path::Path;

use m2dm_eval::protocol::Interval;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::demo::{Plan, record_plan};
use crate::error::{Error, Result};
use crate::protocol::{Report, table};

/// The schedules compared, in table order.
pub const SCHEDULES: [Schedule; 3] = [Schedule::Linear, Schedule::Static, Schedule::Dynamic];

/// A denoiser's noise schedule in the ablation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The uniform base schedule (no priorities).
    Linear,
    /// Per-code schedules from static priorities.
    Static,
    /// Per-code schedules from dynamic priorities.
    Dynamic,
}

impl Schedule {
    /// Its name, as the run directories and rows use it.
    pub fn name(self) -> &'static str {
        match self {
            Schedule::Linear => "linear",
            Schedule::Static => "static",
            Schedule::Dynamic => "dynamic",
        }
    }
}

/// How much the ablation trains and evaluates. Written to `DIR/ablation.json`; a second run into the same
/// directory must use the same plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AblationPlan {
    /// `ablation` or `ablation-quick`.
    pub name: String,
    /// The sizes of the data, of each training and of the evaluation: the demo's plan (its seed is the data's,
    /// the VQ-VAEs' and the evaluator's; `sample_steps` is unused).
    pub base: Plan,
    /// The seeds of the denoisers of each schedule (at least 2, for an interval).
    pub seeds: Vec<u64>,
    /// REINFORCE steps of the masking agent that assesses the dynamic priorities.
    pub dynamic_steps: u64,
}

impl AblationPlan {
    /// The full ablation: the full demo's sizes, 3 seeds, a 100-step agent; about an hour on two cores.
    pub fn full(seed: u64) -> AblationPlan {
        AblationPlan {
            name: "ablation".into(),
            base: Plan::full(seed),
            seeds: vec![seed, seed + 1, seed + 2],
            dynamic_steps: 100,
        }
    }

    /// `--quick`: the quick demo's sizes, 2 seeds, a 10-step agent; a few minutes, numbers near chance.
    pub fn quick(seed: u64) -> AblationPlan {
        AblationPlan {
            name: "ablation-quick".into(),
            base: Plan::quick(seed),
            seeds: vec![seed, seed + 1],
            dynamic_steps: 10,
        }
    }

    /// Checks the base plan, the seeds (at least two, all different) and the agent's steps.
    ///
    /// # Errors
    /// [`Error::DemoPlan`] naming the field out of range.
    pub fn validate(&self) -> Result<()> {
        self.base.validate()?;
        let mut seeds = self.seeds.clone();
        seeds.sort_unstable();
        seeds.dedup();
        if seeds.len() < 2 || seeds.len() != self.seeds.len() {
            return Err(Error::DemoPlan(format!(
                "`seeds` = {:?}: an interval needs at least two different seeds",
                self.seeds
            )));
        }
        if self.dynamic_steps == 0 {
            return Err(Error::DemoPlan("`dynamic_steps` = 0, must be at least 1".into()));
        }
        Ok(())
    }

    /// The run directory name (and row name) of the denoiser of `schedule` with `seed`.
    pub fn run_name(schedule: Schedule, seed: u64) -> String {
        format!("{}-s{seed}", schedule.name())
    }

    /// Every denoiser run, schedule by schedule: (schedule, seed, name).
    pub fn runs(&self) -> Vec<(Schedule, u64, String)> {
        SCHEDULES
            .iter()
            .flat_map(|&schedule| self.seeds.iter().map(move |&seed| (schedule, seed, Self::run_name(schedule, seed))))
            .collect()
    }
}

/// Checks that `out` holds nothing or an earlier ablation with the same plan, and records the plan in
/// `out/ablation.json`.
///
/// # Errors
/// [`Error::DemoDir`] for a directory holding something else or another plan; a file that cannot be written.
pub fn prepare(out: &Path, plan: &AblationPlan) -> Result<()> {
    record_plan(out, "ablation.json", plan, "ablation", |earlier: &AblationPlan| {
        format!("the {} plan, seeds {:?}", earlier.name, earlier.seeds)
    })
}

/// Student's t quantile `t_{0.975, df}`: the 95% two-sided interval's factor for `df` degrees of freedom.
pub fn t_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        _ => 1.96,
    }
}

/// A metric over seeds: the mean of the per-seed means and `t_{0.975, n−1} · s / √n` (sample standard deviation).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedInterval {
    /// Mean over the seeds.
    pub mean: f64,
    /// Half-width of the 95% interval.
    pub ci95: f64,
    /// Each seed's value (its mean over the replications), in seed order.
    pub seeds: Vec<f64>,
}

impl SeedInterval {
    /// The interval of `values`, one per seed; `None` for fewer than two.
    pub fn of(values: &[f64]) -> Option<SeedInterval> {
        let n = values.len();
        if n < 2 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        Some(SeedInterval { mean, ci95: t_975(n - 1) * (var / n as f64).sqrt(), seeds: values.to_vec() })
    }

    /// The interval's ends.
    pub fn bounds(&self) -> (f64, f64) {
        (self.mean - self.ci95, self.mean + self.ci95)
    }
}

/// The metrics of a schedule's row, and which way is better for the verdicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// R-Precision top 1 (higher is better).
    RPrecisionTop1,
    /// R-Precision top 3 (higher is better).
    RPrecisionTop3,
    /// FID (lower is better).
    Fid,
    /// MM-Dist (lower is better).
    MmDist,
    /// Diversity (closer to the real motions' is better: no verdict).
    Diversity,
    /// MModality (no verdict: more is not better in itself).
    Mmodality,
}

impl Metric {
    /// All, in table order.
    pub const ALL: [Metric; 6] = [
        Metric::RPrecisionTop1,
        Metric::RPrecisionTop3,
        Metric::Fid,
        Metric::MmDist,
        Metric::Diversity,
        Metric::Mmodality,
    ];

    /// Its column label.
    pub fn label(self) -> &'static str {
        match self {
            Metric::RPrecisionTop1 => "R@1",
            Metric::RPrecisionTop3 => "R@3",
            Metric::Fid => "FID",
            Metric::MmDist => "MM-Dist",
            Metric::Diversity => "Diversity",
            Metric::Mmodality => "MModality",
        }
    }

    /// `Some(true)` when higher is better, `Some(false)` when lower is, `None` when neither (no verdict).
    pub fn higher_is_better(self) -> Option<bool> {
        match self {
            Metric::RPrecisionTop1 | Metric::RPrecisionTop3 => Some(true),
            Metric::Fid | Metric::MmDist => Some(false),
            Metric::Diversity | Metric::Mmodality => None,
        }
    }

    fn of(self, row: &m2dm_eval::protocol::RowSummary) -> Option<Interval> {
        match self {
            Metric::RPrecisionTop1 => row.r_precision.map(|r| r[0]),
            Metric::RPrecisionTop3 => row.r_precision.map(|r| r[2]),
            Metric::Fid => row.fid,
            Metric::MmDist => row.mm_dist,
            Metric::Diversity => row.diversity,
            Metric::Mmodality => row.mmodality,
        }
    }
}

/// A schedule's row: each metric over the seeds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScheduleRow {
    /// The schedule.
    pub schedule: Schedule,
    /// The metrics, in [`Metric::ALL`]'s order (`None` where a seed's row lacks it).
    pub metrics: Vec<(Metric, Option<SeedInterval>)>,
}

impl ScheduleRow {
    /// The interval of `metric`.
    pub fn get(&self, metric: Metric) -> Option<&SeedInterval> {
        self.metrics.iter().find(|(m, _)| *m == metric).and_then(|(_, i)| i.as_ref())
    }
}

/// Whether a schedule beats linear on a metric beyond the intervals: its interval lies wholly on the better side
/// of linear's.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Verdict {
    /// The schedule compared with linear.
    pub schedule: Schedule,
    /// The metric.
    pub metric: Metric,
    /// It beats linear beyond the intervals.
    pub beats: bool,
    /// It is worse than linear beyond the intervals.
    pub loses: bool,
}

/// Fig. 6's comparison: the codebook usage of the VQ-VAE with and without l2 + L_orth, on the validation split.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VqVariant {
    /// `l2 + L_orth` or `neither`.
    pub name: String,
    /// Its run directory, relative to the ablation's.
    pub run: String,
    /// Codes used at least once on the validation split.
    pub codes_used: usize,
    /// Codebook size.
    pub codebook_size: usize,
    /// Perplexity of the usage.
    pub perplexity: f64,
    /// Reconstruction MPJPE, millimetres.
    pub mpjpe_mm: f64,
}

impl VqVariant {
    /// The variant `name` from the last validation in the `log.jsonl` of its run `dir` (named `run` in the report).
    ///
    /// # Errors
    /// [`Error::Protocol`] when the log cannot be read or holds no validation.
    pub fn from_run(name: &str, dir: &Path, run: &str, codebook_size: usize) -> Result<VqVariant> {
        let path = dir.join(m2dm_core::run::LOG_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::Protocol(format!("cannot read {}: {e}", path.display())))?;
        let last = text
            .lines()
            .rev()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .find(|v| v["kind"] == "val")
            .ok_or_else(|| Error::Protocol(format!("{} holds no validation", path.display())))?;
        let v = &last["validation"];
        let number = |k: &str| {
            v[k].as_f64().ok_or_else(|| Error::Protocol(format!("{}: the last validation has no {k}", path.display())))
        };
        Ok(VqVariant {
            name: name.to_owned(),
            run: run.to_owned(),
            codes_used: number("codes_used")? as usize,
            codebook_size,
            perplexity: number("perplexity")?,
            mpjpe_mm: number("mpjpe_mm")?,
        })
    }
}

/// Each schedule's row over the seeds, from an evaluation whose rows are named by [`AblationPlan::run_name`].
///
/// # Errors
/// [`Error::Protocol`] when a run's row is missing.
pub fn schedule_rows(plan: &AblationPlan, report: &Report) -> Result<Vec<ScheduleRow>> {
    SCHEDULES
        .iter()
        .map(|&schedule| {
            let summaries = plan
                .seeds
                .iter()
                .map(|&seed| {
                    let name = AblationPlan::run_name(schedule, seed);
                    report
                        .rows
                        .iter()
                        .find(|r| r.name == name)
                        .map(|r| &r.summary)
                        .ok_or_else(|| Error::Protocol(format!("the evaluation has no row {name}")))
                })
                .collect::<Result<Vec<_>>>()?;
            let metrics = Metric::ALL
                .iter()
                .map(|&m| {
                    let values: Option<Vec<f64>> = summaries.iter().map(|s| m.of(s).map(|i| i.mean)).collect();
                    (m, values.and_then(|v| SeedInterval::of(&v)))
                })
                .collect();
            Ok(ScheduleRow { schedule, metrics })
        })
        .collect()
}

/// The verdicts of static and dynamic against linear on every metric that has a better direction.
pub fn verdicts(rows: &[ScheduleRow]) -> Vec<Verdict> {
    let Some(linear) = rows.iter().find(|r| r.schedule == Schedule::Linear) else { return Vec::new() };
    let mut out = Vec::new();
    for row in rows.iter().filter(|r| r.schedule != Schedule::Linear) {
        for metric in Metric::ALL {
            let (Some(higher), Some(a), Some(l)) = (metric.higher_is_better(), row.get(metric), linear.get(metric))
            else {
                continue;
            };
            let ((a_lo, a_hi), (l_lo, l_hi)) = (a.bounds(), l.bounds());
            let (beats, loses) = if higher { (a_lo > l_hi, a_hi < l_lo) } else { (a_hi < l_lo, a_lo > l_hi) };
            out.push(Verdict { schedule: row.schedule, metric, beats, loses });
        }
    }
    out
}

/// What the ablation ends with.
#[derive(Clone, Debug)]
pub struct AblationReport<'a> {
    plan: &'a AblationPlan,
    report: &'a Report,
    rows: Vec<ScheduleRow>,
    verdicts: Vec<Verdict>,
    vq: Vec<VqVariant>,
    seconds: f64,
    backend: &'a str,
}

impl<'a> AblationReport<'a> {
    /// The report of `plan`'s evaluation `report`, with the VQ-VAE variants, the ablation's wall time and the
    /// backend.
    ///
    /// # Errors
    /// [`Error::Protocol`] when a run's row is missing from the evaluation.
    pub fn new(
        plan: &'a AblationPlan,
        report: &'a Report,
        vq: Vec<VqVariant>,
        seconds: f64,
        backend: &'a str,
    ) -> Result<AblationReport<'a>> {
        let rows = schedule_rows(plan, report)?;
        let verdicts = verdicts(&rows);
        Ok(AblationReport { plan, report, rows, verdicts, vq, seconds, backend })
    }

    /// The schedules' rows.
    pub fn rows(&self) -> &[ScheduleRow] {
        &self.rows
    }

    /// The verdicts against linear.
    pub fn verdicts(&self) -> &[Verdict] {
        &self.verdicts
    }

    /// `ablation.json`: the plan, the schedules' rows (`{metric: {mean, ci95, seeds}}`), the verdicts, the VQ-VAE
    /// variants, every run's own row, the evaluation's settings and the wall time.
    pub fn json(&self) -> Value {
        let rows: serde_json::Map<String, Value> = self
            .rows
            .iter()
            .map(|r| {
                let metrics: serde_json::Map<String, Value> = r
                    .metrics
                    .iter()
                    .map(|(m, i)| {
                        (serde_json::to_value(m).unwrap_or_default().as_str().unwrap_or("").to_owned(), json!(i))
                    })
                    .collect();
                (r.schedule.name().to_owned(), Value::Object(metrics))
            })
            .collect();
        json!({
            "plan": self.plan,
            "schedules": rows,
            "verdicts": self.verdicts,
            "vq_variants": self.vq,
            "runs": self.report.rows,
            "evaluation": { "settings": self.report.settings, "seconds": self.report.seconds },
            "seconds": self.seconds,
            "backend": self.backend,
        })
    }

    /// `ABLATION.md`: the schedules' table, the verdicts, Fig. 6's usage, every run's row and the settings.
    pub fn markdown(&self) -> String {
        let (plan, st) = (self.plan, &self.report.settings);
        let mut s = String::from("# m2dm ablation: schedules (Table 1) and codebook usage (Fig. 6)\n\n");
        s.push_str(&format!(
            "The synthetic set ({} clips, seed {}), {} backend, written by `m2dm demo --ablation{}` in {:.0} s. \
             Each schedule's tiny denoiser ({} steps) was trained with seeds {:?} on the same VQ-VAE; each row is \
             the mean over the seeds ± the Student-t 95% interval over the seeds (each seed's value is its mean \
             over {} replications of {} test items, sampled with {} of {} steps, {} lengths).\n\n",
            plan.base.clips,
            plan.base.seed,
            self.backend,
            if plan.name == "ablation-quick" { " --quick" } else { "" },
            self.seconds,
            plan.base.diffusion_steps,
            plan.seeds,
            st.replications,
            st.items_per_replication,
            st.sampling_steps,
            st.diffusion_steps,
            st.lengths.label(),
        ));
        s.push_str("| schedule |");
        for m in Metric::ALL {
            s.push_str(&format!(" {} |", m.label()));
        }
        s.push_str("\n|---|");
        s.push_str(&"---|".repeat(Metric::ALL.len()));
        s.push('\n');
        for row in &self.rows {
            s.push_str(&format!("| {} |", row.schedule.name()));
            for (_, i) in &row.metrics {
                match i {
                    Some(i) => s.push_str(&format!(" {:.3} ± {:.3} |", i.mean, i.ci95)),
                    None => s.push_str(" – |"),
                }
            }
            s.push('\n');
        }
        s.push_str("\n## Against linear, beyond the intervals\n\n");
        for v in &self.verdicts {
            let word = if v.beats {
                "beats linear"
            } else if v.loses {
                "is worse than linear"
            } else {
                "overlaps linear (no difference shown)"
            };
            s.push_str(&format!("- {} on {}: {word}\n", v.schedule.name(), v.metric.label()));
        }
        s.push_str(
            "\n## Codebook usage with and without l2 + L_orth (Fig. 6)\n\nThe tiny VQ-VAE, same data, steps and \
             seed, on the validation split.\n\n| VQ-VAE | codes used | perplexity | MPJPE (mm) | run |\n|---|---|---|---|---|\n",
        );
        for v in &self.vq {
            s.push_str(&format!(
                "| {} | {}/{} | {:.1} | {:.1} | `{}/` |\n",
                v.name, v.codes_used, v.codebook_size, v.perplexity, v.mpjpe_mm, v.run
            ));
        }
        s.push_str("\n## Every run\n\nMean ± 95% interval over the replications of one run.\n\n");
        s.push_str(&table(&self.report.rows));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_intervals_use_students_t_over_the_seeds() {
        let i = SeedInterval::of(&[1.0, 2.0, 3.0]).unwrap();
        // s = 1, n = 3: 4.303 / √3.
        assert!((i.mean - 2.0).abs() < 1e-12 && (i.ci95 - 4.303 / 3f64.sqrt()).abs() < 1e-9, "{i:?}");
        assert_eq!(i.seeds, [1.0, 2.0, 3.0]);
        assert!(SeedInterval::of(&[1.0]).is_none());
        assert_eq!(t_975(1), 12.706);
        assert_eq!(t_975(100), 1.96);
    }

    fn row(schedule: Schedule, r3: [f64; 3], fid: [f64; 3]) -> ScheduleRow {
        let metrics = Metric::ALL
            .iter()
            .map(|&m| {
                let v = match m {
                    Metric::RPrecisionTop3 => SeedInterval::of(&r3),
                    Metric::Fid => SeedInterval::of(&fid),
                    _ => None,
                };
                (m, v)
            })
            .collect();
        ScheduleRow { schedule, metrics }
    }

    #[test]
    fn a_schedule_beats_linear_only_beyond_both_intervals_and_in_the_better_direction() {
        let linear = row(Schedule::Linear, [0.60, 0.61, 0.62], [4.0, 4.2, 4.4]);
        // Higher R@3 beyond the intervals, FID overlapping.
        let better = row(Schedule::Static, [0.70, 0.71, 0.72], [3.9, 4.1, 4.3]);
        // Lower R@3 beyond, higher FID beyond: worse on both.
        let worse = row(Schedule::Dynamic, [0.50, 0.51, 0.52], [6.0, 6.1, 6.2]);
        let v = verdicts(&[linear, better, worse]);
        let find = |s: Schedule, m: Metric| v.iter().find(|v| v.schedule == s && v.metric == m).unwrap().clone();
        assert!(find(Schedule::Static, Metric::RPrecisionTop3).beats);
        let fid = find(Schedule::Static, Metric::Fid);
        assert!(!fid.beats && !fid.loses);
        let (r3, fid) = (find(Schedule::Dynamic, Metric::RPrecisionTop3), find(Schedule::Dynamic, Metric::Fid));
        assert!(!r3.beats && r3.loses && !fid.beats && fid.loses);
        assert_eq!(v.len(), 4, "only metrics both rows have and that have a better direction: {v:?}");
    }

    #[test]
    fn plans_name_every_run_and_need_two_different_seeds() {
        let plan = AblationPlan::full(5);
        plan.validate().unwrap();
        let names: Vec<String> = plan.runs().into_iter().map(|(_, _, n)| n).collect();
        assert_eq!(names.len(), 9);
        assert_eq!(names[0], "linear-s5");
        assert_eq!(names[8], "dynamic-s7");
        for seeds in [vec![1], vec![2, 2]] {
            let bad = AblationPlan { seeds, ..AblationPlan::quick(0) };
            assert!(bad.validate().unwrap_err().to_string().contains("two different seeds"));
        }
        let bad = AblationPlan { dynamic_steps: 0, ..AblationPlan::quick(0) };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn a_vq_variant_is_read_from_its_runs_last_validation() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("log.jsonl"),
            "{\"step\":1,\"kind\":\"val\",\"validation\":{\"codes_used\":3,\"perplexity\":2.0,\"mpjpe_mm\":90.0}}\n\
             {\"step\":2,\"kind\":\"train\",\"loss\":1.0}\n\
             {\"step\":2,\"kind\":\"val\",\"validation\":{\"codes_used\":40,\"perplexity\":31.5,\"mpjpe_mm\":61.0}}\n",
        )
        .unwrap();
        let v = VqVariant::from_run("l2 + L_orth", dir.path(), "vq", 256).unwrap();
        assert_eq!((v.codes_used, v.perplexity, v.mpjpe_mm), (40, 31.5, 61.0));
        std::fs::write(dir.path().join("log.jsonl"), "{\"step\":1,\"kind\":\"train\"}\n").unwrap();
        assert!(VqVariant::from_run("x", dir.path(), "vq", 256).unwrap_err().to_string().contains("no validation"));
    }
}
