//! Training runs side by side: `m2dm train ...` commands as child processes, with one progress bar each.
//!
//! A small model's training step keeps one core busy but not two (its products are too small to split well), so
//! independent trainings (the demo's VQ-VAE and evaluator, its two denoisers) finish sooner side by side, each on
//! its share of the cores, than one after the other on all of them. Each child gets `cores / jobs` compute threads
//! (at least one) through [`THREAD_VARIABLES`](crate::backend::THREAD_VARIABLES), unless the environment already
//! sets them. Each runs in a process of its own rather than a thread: the ndarray backend's random number
//! generator is global to a process, and a seed must give the same weights as the run alone would.
//!
//! A child's output (its progress and summary) goes to a log file beside its run directory; the bars follow the
//! steps in the run's `log.jsonl`. When a child fails, the others are stopped (they resume from their checkpoints
//! the next time) and the error quotes the end of the failed child's log.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// One `m2dm` command to run.
#[derive(Clone, Debug)]
pub struct Job {
    /// What the progress bar calls it.
    pub label: String,
    /// The arguments after `m2dm`.
    pub args: Vec<String>,
    /// The run directory it trains (its `log.jsonl` gives the progress).
    pub run: PathBuf,
    /// Its steps in total.
    pub steps: u64,
    /// Where its stdout and stderr go.
    pub log: PathBuf,
}

/// The last `step` of a run's `log.jsonl` (0 before the first entry).
fn last_step(run: &Path) -> u64 {
    let Ok(file) = File::open(run.join(m2dm_core::run::LOG_FILE)) else { return 0 };
    BufReader::new(file)
        .lines()
        .map_while(Result::ok)
        .filter_map(|line| serde_json::from_str::<serde_json::Value>(&line).ok()?.get("step")?.as_u64())
        .last()
        .unwrap_or(0)
}

/// The last `lines` lines of a file, for an error message.
fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// The compute threads of each of `jobs` children: the cores shared out, at least one each.
fn threads_each(jobs: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    (cores / jobs.max(1)).max(1)
}

fn spawn(exe: &Path, job: &Job, threads: usize) -> anyhow::Result<Child> {
    let log = File::create(&job.log).with_context(|| format!("cannot create {}", job.log.display()))?;
    let err = log.try_clone().with_context(|| format!("cannot write {}", job.log.display()))?;
    let mut command = Command::new(exe);
    for variable in crate::backend::THREAD_VARIABLES {
        if std::env::var_os(variable).is_none() {
            command.env(variable, threads.to_string());
        }
    }
    command
        .args(&job.args)
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start {} {}", exe.display(), job.args.join(" ")))
}

/// Runs `jobs` at once, each as `m2dm ARGS` (this executable), and waits for all; returns each one's seconds.
///
/// # Errors
///
/// A job that cannot start or exits with failure (named, with the end of its log); the other jobs are stopped.
pub fn run_side_by_side(jobs: &[Job]) -> anyhow::Result<Vec<f64>> {
    let exe = std::env::current_exe().context("cannot find the m2dm executable to run the trainings with")?;
    let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
    let style = ProgressStyle::with_template("{prefix:<28} [{bar:30}] {pos}/{len} steps, ETA {eta}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    let started = Instant::now();
    let mut running: Vec<(Child, ProgressBar)> = Vec::with_capacity(jobs.len());
    for job in jobs {
        let bar = multi.add(ProgressBar::new(job.steps));
        bar.set_style(style.clone());
        bar.set_prefix(job.label.clone());
        match spawn(&exe, job, threads_each(jobs.len())) {
            Ok(child) => running.push((child, bar)),
            Err(e) => {
                stop(&mut running);
                return Err(e);
            }
        }
    }
    let mut seconds: Vec<Option<f64>> = vec![None; jobs.len()];
    while seconds.iter().any(Option::is_none) {
        std::thread::sleep(Duration::from_secs(1));
        for (i, job) in jobs.iter().enumerate() {
            if seconds[i].is_some() {
                continue;
            }
            let (child, bar) = &mut running[i];
            bar.set_position(last_step(&job.run));
            let status = child.try_wait().with_context(|| format!("cannot wait for {}", job.label))?;
            let Some(status) = status else { continue };
            if !status.success() {
                stop(&mut running);
                bail!(
                    "{} failed ({status}); the end of its log {}:\n{}",
                    job.label,
                    job.log.display(),
                    tail(&job.log, 12)
                );
            }
            bar.finish();
            seconds[i] = Some(started.elapsed().as_secs_f64());
        }
    }
    Ok(seconds.into_iter().flatten().collect())
}

/// Stops the children still running (they resume from their checkpoints later).
fn stop(running: &mut [(Child, ProgressBar)]) {
    for (child, bar) in running {
        if matches!(child.try_wait(), Ok(None)) {
            let _ = child.kill();
            let _ = child.wait();
        }
        bar.abandon();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_step_of_a_log_skips_lines_that_are_no_entries() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(last_step(dir.path()), 0, "no log yet");
        let log = "{\"step\":10,\"kind\":\"train\"}\n{\"step\":20,\"kind\":\"val\"}\n{\"step\":3";
        std::fs::write(dir.path().join(m2dm_core::run::LOG_FILE), log).unwrap();
        assert_eq!(last_step(dir.path()), 20, "a half-written last line is skipped");
    }

    #[test]
    fn tail_keeps_the_last_non_empty_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.log");
        std::fs::write(&path, "a\nb\n\nc\nd\n").unwrap();
        assert_eq!(tail(&path, 2), "c\nd");
        assert_eq!(tail(&dir.path().join("missing"), 2), "");
    }
}
