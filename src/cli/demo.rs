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

use anyhow::Context;
use clap::Args;
use m2dm_core::npy::write_atomic;
use m2dm_core::synth::{SynthConfig, write_dataset};
use m2dm_pipeline::Generator;
use m2dm_pipeline::demo::{
    DemoReport, PROMPTS, Plan, STAGES, StageState, Timings, data_state, prepare, priority_state, slug, stage_state,
};
use m2dm_pipeline::protocol::{evaluate, table};

use crate::backend::{self, Backend};
use crate::cli::generate::{GenerateArgs, write_samples};
use crate::cli::motion::RigArg;
use crate::cli::output::OutputArgs;
use crate::cli::priority::{NormaliseArg, StaticArgs, StaticMeasure, static_priority_file};
use crate::cli::sampling::SamplingArgs;
use crate::cli::side_by_side::{Job, run_side_by_side};
use crate::progress::Bar;

/// Arguments of `m2dm demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output directory: the dataset, every run, the samples, REPORT.md and report.json [default: demo, or
    /// demo-ablation with --ablation].
    #[arg(long)]
    pub out: Option<PathBuf>,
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
    /// The paper's ablation instead (Table 1, Fig. 6): linear, static and dynamic denoisers over 3 seeds on one
    /// VQ-VAE, and the VQ-VAE with and without l2 + L_orth; ABLATION.md and ablation.json. About an hour on 2
    /// cores (--quick: a few minutes).
    #[arg(long, conflicts_with = "plan")]
    pub ablation: bool,
}

/// Prints a stage's header (stage `number` of `of`): whether it runs, resumes or is kept.
fn header(number: usize, of: usize, title: &str, state: StageState) {
    match state {
        StageState::Done => eprintln!("[{number}/{of}] {title}: done already, kept"),
        StageState::Resume | StageState::Damaged => {
            eprintln!("[{number}/{of}] {title}: resuming from the last checkpoint");
        }
        StageState::Fresh => eprintln!("[{number}/{of}] {title}"),
    }
}

/// Prints a stage header and runs it (unless done), returning its seconds.
pub(crate) fn stage(
    (number, of): (usize, usize),
    title: &str,
    state: StageState,
    body: impl FnOnce() -> anyhow::Result<()>,
) -> anyhow::Result<f64> {
    let started = Instant::now();
    header(number, of, title, state);
    if state == StageState::Done {
        return Ok(0.0);
    }
    body().with_context(|| format!("demo stage {number} ({title})"))?;
    let seconds = started.elapsed().as_secs_f64();
    eprintln!("[{number}/{of}] {title}: {seconds:.0} s");
    Ok(seconds)
}

/// A training stage of a side-by-side group: its number (of `of`) and title, its run, the `m2dm` arguments it
/// always takes (its inputs), and those of a fresh run only (a resumed one gets `--resume` instead).
pub(crate) struct TrainStage {
    pub(crate) number: usize,
    pub(crate) of: usize,
    pub(crate) title: String,
    pub(crate) command: &'static [&'static str],
    pub(crate) run: PathBuf,
    pub(crate) steps: u64,
    pub(crate) args: Vec<String>,
    pub(crate) fresh_args: Vec<String>,
    /// A file the stage writes after its run finishes (the dynamic priorities): a finished run without it loading
    /// is resumed, which writes it.
    pub(crate) output: Option<PathBuf>,
}

impl TrainStage {
    /// The `m2dm` arguments of the stage's child process: its command, `--out RUN` (`--run RUN` for a stage with
    /// an output file), its inputs, and `--resume` or the arguments of a fresh run.
    pub(crate) fn args(&self, state: StageState) -> Vec<String> {
        let mut args = strings(self.command);
        // `priority dynamic` names its run with --run (its --out is the priority file, the stage's output).
        let flag = if self.output.is_some() { "--run" } else { "--out" };
        args.extend([flag.to_owned(), self.run.display().to_string()]);
        args.extend(self.args.iter().cloned());
        if state.resumes() {
            args.push("--resume".to_owned());
        } else {
            args.extend(self.fresh_args.iter().cloned());
        }
        args
    }
}

pub(crate) fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| (*s).to_owned()).collect()
}

/// Prints each stage's header, runs the stages not done yet side by side, and returns each one's seconds (0 for
/// those done already).
pub(crate) fn stage_group(stages: &[TrainStage]) -> anyhow::Result<Vec<f64>> {
    let mut jobs = Vec::new();
    let mut todo = Vec::new();
    for (i, st) in stages.iter().enumerate() {
        let mut state = stage_state(&st.run);
        if state == StageState::Done && st.output.as_deref().is_some_and(|p| priority_state(p) != StageState::Done) {
            state = StageState::Resume;
        }
        if state == StageState::Damaged {
            eprintln!(
                "warning: {} is not the model its run wrote; resuming the run to write it again",
                st.run.join("model.mpk").display()
            );
        }
        header(st.number, st.of, &st.title, state);
        if state == StageState::Done {
            continue;
        }
        let args = st.args(state);
        let name = st.run.file_name().map_or_else(|| "run".into(), |n| n.to_string_lossy().into_owned());
        let log = st.run.with_file_name(format!("{name}.log"));
        jobs.push(Job {
            label: format!("[{}/{}] {name}", st.number, st.of),
            args,
            run: st.run.clone(),
            steps: st.steps,
            log,
        });
        todo.push(i);
    }
    let mut seconds = vec![0.0; stages.len()];
    if jobs.is_empty() {
        return Ok(seconds);
    }
    let numbers: Vec<String> = todo.iter().map(|&i| stages[i].number.to_string()).collect();
    let spent = run_side_by_side(&jobs).with_context(|| format!("demo stage(s) {}", numbers.join(" and ")))?;
    for (&i, s) in todo.iter().zip(spent) {
        eprintln!("[{}/{}] {}: {s:.0} s", stages[i].number, stages[i].of, stages[i].title);
        seconds[i] = s;
    }
    Ok(seconds)
}

/// The first side-by-side group: the VQ-VAE (stage 2) and the evaluator (stage 6), which need only the data.
fn first_trainings(plan: &Plan, data: &Path, vq: &Path, evaluator: &Path) -> Vec<TrainStage> {
    let (d, seed) = (data.display().to_string(), plan.seed.to_string());
    vec![
        TrainStage {
            of: STAGES,
            output: None,
            number: 2,
            title: format!("VQ-VAE, tiny, {} steps", plan.vq_steps),
            command: &["train", "vq"],
            run: vq.to_path_buf(),
            steps: plan.vq_steps,
            args: strings(&["--data", &d]),
            fresh_args: strings(&["--preset", "tiny", "--steps", &plan.vq_steps.to_string(), "--seed", &seed]),
        },
        TrainStage {
            of: STAGES,
            output: None,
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
            of: STAGES,
            output: None,
            number: 4,
            title: format!("denoiser, linear schedule, {steps} steps"),
            command: &["train", "diffusion"],
            run: linear.to_path_buf(),
            steps,
            args: strings(&["--vq", &v, "--data", &d]),
            fresh_args: diffusion_args(None),
        },
        TrainStage {
            of: STAGES,
            output: None,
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

/// The first stage: the synthetic dataset of `clips` clips from `seed` in `data` (stage `n` of `of`), written
/// again when the kept one fails `data check`.
pub(crate) fn data_stage(n: (usize, usize), data: &Path, clips: usize, seed: u64) -> anyhow::Result<f64> {
    let mut state = data_state(data);
    if state == StageState::Damaged {
        eprintln!("warning: the kept dataset {} has problems (`m2dm data check`); writing it again", data.display());
        state = StageState::Fresh;
    }
    stage(n, &format!("synthetic dataset, {clips} clips"), state, || {
        if data.exists() {
            std::fs::remove_dir_all(data).with_context(|| format!("cannot remove the partial {}", data.display()))?;
        }
        let config = SynthConfig { clips, seed, ..SynthConfig::default() };
        let report = write_dataset(data, &config)?;
        eprintln!("{report}");
        Ok(())
    })
}

/// Static priorities of the VQ-VAE run `vq` in `priority` (stage `n` of `of`), computed again when the kept file
/// does not load.
pub(crate) fn static_priority_stage(n: (usize, usize), vq: &Path, data: &Path, priority: &Path) -> anyhow::Result<f64> {
    let mut state = priority_state(priority);
    if state == StageState::Damaged {
        eprintln!("warning: the kept {} does not load; computing it again", priority.display());
        state = StageState::Fresh;
    }
    stage(n, "static priorities (tokenising every split)", state, || {
        let args = StaticArgs {
            vq: vq.to_path_buf(),
            data: data.to_path_buf(),
            measure: StaticMeasure::SelfInformation,
            normalise: NormaliseArg::Code,
            out: priority.to_path_buf(),
            // Only a missing or damaged file is written here.
            force: true,
        };
        static_priority_file(&args).map(drop)
    })
}

/// Run `m2dm demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<ExitCode> {
    if args.ablation {
        return crate::cli::ablation::run(&args);
    }
    let started = Instant::now();
    let plan = match &args.plan {
        Some(path) => Plan::load(path)?,
        None if args.quick => Plan::quick(args.seed),
        None => Plan::full(args.seed),
    };
    plan.validate()?;
    let out = &args.out.clone().unwrap_or_else(|| PathBuf::from("demo"));
    prepare(out, &plan)?;
    eprintln!("m2dm demo ({} plan, seed {}, {} backend) -> {}", plan.name, plan.seed, backend::NAME, out.display());
    let data = out.join("data");
    let vq = out.join("vq");
    let priority = out.join("priority.json");
    let (linear, static_run) = (out.join("linear"), out.join("static"));
    let evaluator = out.join("evaluator");
    // A kept stage is checked, not trusted: the dataset must pass `data check`, the priorities must load.
    let mut t = Timings { data: data_stage((1, STAGES), &data, plan.clips, plan.seed)?, ..Timings::default() };

    let spent = stage_group(&first_trainings(&plan, &data, &vq, &evaluator))?;
    (t.vq, t.evaluator) = (spent[0], spent[1]);

    t.priority = static_priority_stage((3, STAGES), &vq, &data, &priority)?;

    let spent = stage_group(&denoiser_trainings(&plan, &data, &vq, &priority, &linear, &static_run))?;
    (t.linear, t.r#static) = (spent[0], spent[1]);

    // The evaluation and the samples run again when a stage trained now or there is no report yet.
    if !t.trained_now() && out.join("report.json").is_file() && out.join("REPORT.md").is_file() {
        eprintln!(
            "[7/{STAGES}] evaluation and example prompts: done already, kept ({} and {})",
            out.join("REPORT.md").display(),
            out.join("report.json").display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let eval_started = Instant::now();
    eprintln!(
        "[7/{STAGES}] evaluation ({} replications x {} test items, {} sampling steps) and {} example prompts",
        plan.replications,
        plan.eval_items,
        plan.eval_sampling_steps,
        PROMPTS.len()
    );
    let runs = [("linear".to_owned(), linear.clone()), ("static".to_owned(), static_run.clone())];
    let report =
        evaluate::<Backend>(&runs, &evaluator, &data, &plan.eval_options(), &backend::device(), &mut Bar::new())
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
            output: OutputArgs {
                out: samples.join(slug(prompt)),
                no_render: false,
                gif_size: 480,
                rig: RigArg::T2m,
                force: true,
            },
        };
        write_samples(&generator, &args).with_context(|| format!("demo stage 7 (generating {prompt:?})"))?;
    }
    t.samples = samples_started.elapsed().as_secs_f64();
    t.total = started.elapsed().as_secs_f64();

    let demo = DemoReport::new(&plan, &report, &t, backend::NAME);
    write_atomic(&out.join("report.json"), serde_json::to_string_pretty(&demo.json())?.as_bytes())?;
    write_atomic(&out.join("REPORT.md"), demo.markdown().as_bytes())?;
    eprintln!("\n{}", table(&report.rows));
    eprintln!("quality bar {}", demo.quality_bar().sentence());
    eprintln!(
        "demo finished in {:.0} s: {} and {}",
        t.total,
        out.join("REPORT.md").display(),
        out.join("report.json").display()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
