//! `m2dm demo --ablation`: the paper's Table 1 schedules and Fig. 6 codebook usage on the synthetic set
//! ([`m2dm_pipeline::ablation`] says what is compared and how the rows and verdicts are made).
//!
//! The stages, in `--out` (default `demo-ablation`):
//! 1. `data/`: the synthetic dataset;
//! 2. `vq/` (l2 + L_orth, the paper's), `vq-plain/` (neither) and `evaluator/`, side by side;
//! 3. `priority-static.json`: static priorities of `vq/`'s training tokens;
//! 4. `priority-dynamic.json`: dynamic priorities, a masking agent (`dynamic-agent/`) against `vq/`'s decoder;
//! 5. `linear-sN/`, `static-sN/`, `dynamic-sN/`: the tiny denoiser per schedule and seed, two at a time (the
//!    agent beside the first);
//! 6. one evaluation of every denoiser, then `ABLATION.md` and `ablation.json`.
//!
//! As with the demo, finished stages are kept when it runs again with the same plan, and interrupted trainings
//! resume from their checkpoints.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use m2dm_core::npy::write_atomic;
use m2dm_pipeline::ablation::{AblationPlan, AblationReport, Schedule, VqVariant, prepare};
use m2dm_pipeline::protocol::evaluate;
use m2dm_vq::train::VqTrainConfig;

use crate::backend::{self, Backend};
use crate::cli::demo::{DemoArgs, TrainStage, data_stage, stage_group, static_priority_stage, strings};
use crate::progress::Bar;

/// The number of stages (the headers count `[n/6]`).
const STAGES: usize = 6;

/// The trainings of stage 2: the paper's VQ-VAE, the one without l2 + L_orth (from the config file `plain`), and
/// the evaluator.
fn first_trainings(plan: &AblationPlan, data: &Path, out: &Path, plain: &Path) -> Vec<TrainStage> {
    let base = &plan.base;
    let (d, seed) = (data.display().to_string(), base.seed.to_string());
    let stage = |title: String, command, run: &str, steps, fresh_args| TrainStage {
        number: 2,
        of: STAGES,
        title,
        command,
        run: out.join(run),
        steps,
        args: strings(&["--data", &d]),
        fresh_args,
        output: None,
    };
    let vq_steps = base.vq_steps.to_string();
    vec![
        stage(
            format!("VQ-VAE with l2 + L_orth, tiny, {} steps", base.vq_steps),
            &["train", "vq"],
            "vq",
            base.vq_steps,
            strings(&["--preset", "tiny", "--steps", &vq_steps, "--seed", &seed]),
        ),
        stage(
            format!("VQ-VAE without l2 and L_orth, tiny, {} steps", base.vq_steps),
            &["train", "vq"],
            "vq-plain",
            base.vq_steps,
            strings(&["--config", &plain.display().to_string()]),
        ),
        stage(
            format!("evaluator, small, {} steps", base.evaluator_steps),
            &["train", "evaluator"],
            "evaluator",
            base.evaluator_steps,
            strings(&["--preset", "small", "--steps", &base.evaluator_steps.to_string(), "--seed", &seed]),
        ),
    ]
}

/// The masking agent of stage 4, then every denoiser of stage 5, in the order they train (two at a time).
fn later_trainings(plan: &AblationPlan, data: &Path, out: &Path) -> Vec<TrainStage> {
    let (d, v) = (data.display().to_string(), out.join("vq").display().to_string());
    let dynamic = out.join("priority-dynamic.json");
    let mut stages = vec![TrainStage {
        number: 4,
        of: STAGES,
        title: format!("dynamic priorities, masking agent, {} steps", plan.dynamic_steps),
        command: &["priority", "dynamic"],
        run: out.join("dynamic-agent"),
        steps: plan.dynamic_steps,
        args: strings(&["--vq", &v, "--data", &d, "--out", &dynamic.display().to_string()]),
        fresh_args: strings(&[
            "--steps",
            &plan.dynamic_steps.to_string(),
            "--seed",
            &plan.base.seed.to_string(),
            "--force",
        ]),
        output: Some(dynamic.clone()),
    }];
    let steps = plan.base.diffusion_steps;
    for (schedule, seed, name) in plan.runs() {
        let mut fresh = strings(&["--preset", "tiny", "--steps", &steps.to_string(), "--seed", &seed.to_string()]);
        let priority = match schedule {
            Schedule::Linear => None,
            Schedule::Static => Some(out.join("priority-static.json")),
            Schedule::Dynamic => Some(dynamic.clone()),
        };
        if let Some(p) = priority {
            fresh.extend(["--priority".to_owned(), p.display().to_string()]);
        }
        stages.push(TrainStage {
            number: 5,
            of: STAGES,
            title: format!("denoiser, {} schedule, seed {seed}, {steps} steps", schedule.name()),
            command: &["train", "diffusion"],
            run: out.join(&name),
            steps,
            args: strings(&["--vq", &v, "--data", &d]),
            fresh_args: fresh,
            output: None,
        });
    }
    stages
}

/// The config of the VQ-VAE without l2 and L_orth: the tiny preset with both switches off, the plan's steps and
/// seed.
fn plain_vq_config(plan: &AblationPlan) -> VqTrainConfig {
    let mut config = VqTrainConfig { steps: plan.base.vq_steps, seed: plan.base.seed, ..VqTrainConfig::tiny() };
    config.model = config.model.with_l2_normalize(false).with_orthogonal_regularizer(false);
    config
}

/// Run `m2dm demo --ablation`.
pub fn run(args: &DemoArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let plan = if args.quick { AblationPlan::quick(args.seed) } else { AblationPlan::full(args.seed) };
    plan.validate()?;
    let out = &args.out.clone().unwrap_or_else(|| PathBuf::from("demo-ablation"));
    prepare(out, &plan)?;
    eprintln!(
        "m2dm demo --ablation ({} plan, seeds {:?}, {} backend) -> {}",
        plan.name,
        plan.seeds,
        backend::NAME,
        out.display()
    );
    let data = out.join("data");
    let mut trained = data_stage((1, STAGES), &data, plan.base.clips, plan.base.seed)? > 0.0;

    let plain = out.join("vq-plain.json");
    write_atomic(&plain, serde_json::to_string_pretty(&plain_vq_config(&plan))?.as_bytes())?;
    trained |= stage_group(&first_trainings(&plan, &data, out, &plain))?.iter().any(|&s| s > 0.0);
    let vq = out.join("vq");
    trained |= static_priority_stage((3, STAGES), &vq, &data, &out.join("priority-static.json"))? > 0.0;
    for pair in later_trainings(&plan, &data, out).chunks(2) {
        trained |= stage_group(pair)?.iter().any(|&s| s > 0.0);
    }

    let (md, json) = (out.join("ABLATION.md"), out.join("ablation.json"));
    if !trained && md.is_file() && json.is_file() {
        eprintln!("[6/{STAGES}] evaluation: done already, kept ({} and {})", md.display(), json.display());
        return Ok(ExitCode::SUCCESS);
    }
    let base = &plan.base;
    eprintln!(
        "[6/{STAGES}] evaluation of {} denoisers ({} replications x {} test items, {} sampling steps)",
        plan.runs().len(),
        base.replications,
        base.eval_items,
        base.eval_sampling_steps
    );
    let runs: Vec<(String, PathBuf)> =
        plan.runs().into_iter().map(|(_, _, name)| (name.clone(), out.join(name))).collect();
    let report = evaluate::<Backend>(
        &runs,
        &out.join("evaluator"),
        &data,
        &base.eval_options(),
        &backend::device(),
        &mut Bar::new(),
    )
    .context("ablation stage 6 (evaluation)")?;
    let k = VqTrainConfig::tiny().model.codebook_size;
    let variants = vec![
        VqVariant::from_run("l2 + L_orth (the paper's)", &vq, "vq", k)?,
        VqVariant::from_run("neither", &out.join("vq-plain"), "vq-plain", k)?,
    ];
    let ablation = AblationReport::new(&plan, &report, variants, started.elapsed().as_secs_f64(), backend::NAME)?;
    write_atomic(&json, serde_json::to_string_pretty(&ablation.json())?.as_bytes())?;
    let markdown = ablation.markdown();
    write_atomic(&md, markdown.as_bytes())?;
    eprintln!("\n{markdown}");
    eprintln!("ablation finished in {:.0} s: {} and {}", started.elapsed().as_secs_f64(), md.display(), json.display());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every stage's arguments parse, fresh and resumed; the schedules get their priorities and seeds.
    #[test]
    fn every_ablation_stage_passes_arguments_the_command_line_takes() {
        use clap::Parser;
        let out = Path::new("/ablation");
        let plan = AblationPlan::full(3);
        let mut stages = first_trainings(&plan, &out.join("data"), out, &out.join("vq-plain.json"));
        stages.extend(later_trainings(&plan, &out.join("data"), out));
        assert_eq!(stages.len(), 3 + 1 + 9);
        for stage in &stages {
            for state in [m2dm_pipeline::demo::StageState::Fresh, m2dm_pipeline::demo::StageState::Resume] {
                let args = stage.args(state);
                crate::cli::Cli::try_parse_from(std::iter::once("m2dm".to_owned()).chain(args.clone()))
                    .unwrap_or_else(|e| panic!("m2dm {}: {e}", args.join(" ")));
            }
        }
        let fresh = |name: &str| {
            let stage = stages.iter().find(|s| s.run == out.join(name)).unwrap();
            stage.args(m2dm_pipeline::demo::StageState::Fresh).join(" ")
        };
        assert!(!fresh("linear-s3").contains("--priority"));
        assert!(fresh("static-s4").contains("--priority /ablation/priority-static.json"));
        assert!(fresh("dynamic-s5").contains("--seed 5") && fresh("dynamic-s5").contains("priority-dynamic.json"));
        assert!(fresh("dynamic-agent").contains("--steps 100"));
        let plain = plain_vq_config(&plan);
        assert!(!plain.model.l2_normalize && !plain.model.orthogonal_regularizer);
        assert_eq!((plain.steps, plain.seed), (plan.base.vq_steps, 3));
    }
}
