//! Training the masking agent with REINFORCE and a leave-one-out baseline, and the priorities it gives.
//!
//! Each step draws `batch_size` training sequences (pieces of at most `max_tokens` tokens) and plays `rollouts`
//! episodes of each with the current policy, sampling positions from its softmax. The cost of a step `t` of an
//! episode is its cost-to-go `C_t = Σ_{s≥t} E_s / (L·E_L)`, the rest of the cumulative error (normalised per
//! sequence, see [`normalised_cumulative_error`]); the baseline of `C_t` is the mean of the other rollouts of the
//! same sequence at the same step (leave-one-out, so it does not depend on the action it judges), and the
//! advantages are scaled to unit standard deviation over the batch. The loss is
//! `Σ (C_t − b_t)·log π(a_t | s_t) / episodes − entropy_weight · mean entropy`, minimised with Adam (gradient norm
//! clipped to 1) after a linear warm-up.
//!
//! Rollouts are played with the policy's inference copy (`B::InnerBackend`), then every visited state goes through
//! the autodiff policy in one batch. Everything random in a step comes from a ChaCha stream seeded by the run's
//! seed and the step, so a resumed run gives the same policy as an uninterrupted one.
//!
//! A run directory holds `config.json`, the JSONL log (`kind: train` and `kind: eval` entries), checkpoints, the
//! final `model.mpk` and `evaluation.json`: the agent's cumulative error on the held-out sequences against the
//! random and greedy orders (see [`Evaluation`]).

use std::path::Path;
use std::time::Instant;

use burn::module::{AutodiffModule, Module};
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::tensor::activation::log_softmax;
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{ElementConversion as _, Int, Tensor, TensorData};
use m2dm_core::npy::write_atomic;
use m2dm_core::optim::FusedAdam;
use m2dm_core::run::{
    LoopRun, Progress, RunDir, Schedule, StepLoss, Trainer, Warmup, check_schedule, step_seed, train_loop,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::env::{ErrorModel, MaskGroup, greedy_orders, normalised_cumulative_error, order_errors, random_order};
use super::policy::{MaskingPolicy, MaskingPolicyConfig};
use crate::static_priority::PAD_SCORE;
use crate::{Error, Measure, Method, Normalisation, Priorities};

/// The final policy of a run is [`MODEL_FILE`].
pub use m2dm_core::run::MODEL_FILE;
/// The final evaluation of a run.
pub const EVALUATION_FILE: &str = "evaluation.json";
/// Rows of one inference batch of the policy.
const INFERENCE_ROWS: usize = 512;

/// Everything a masking-agent run depends on; saved as `RUN/config.json` before the first step. Missing fields of
/// a config file take the values of [`DynamicConfig::tiny`], except `policy`, which must be complete when given.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicConfig {
    /// The policy (`codebook_size` is a fact of the VQ-VAE: [`for_codebook`](Self::for_codebook) fills it in).
    pub policy: MaskingPolicyConfig,
    /// Optimisation steps.
    pub steps: u64,
    /// Training sequences per step.
    pub batch_size: usize,
    /// Episodes played per sequence (at least 2: the baseline of one is the mean of the others).
    pub rollouts: usize,
    /// Learning rate after the warm-up.
    pub lr: f64,
    /// Linear warm-up steps.
    pub warmup_steps: u64,
    /// Weight of the entropy bonus.
    pub entropy_weight: f64,
    /// Seed of the weights, the batches and the sampling.
    pub seed: u64,
    /// Log training figures every this many steps.
    pub log_every: u64,
    /// Evaluate on the held-out sequences every this many steps (and at the end).
    pub eval_every: u64,
    /// Held-out sequences evaluated at most (the first ones; 0: all).
    pub eval_sequences: usize,
    /// Random orders per held-out sequence for the random baseline.
    pub random_orders: usize,
    /// Write a checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
}

impl Default for DynamicConfig {
    fn default() -> Self {
        Self::tiny()
    }
}

impl DynamicConfig {
    /// A small policy (2 layers, width 64) on pieces of at most 16 tokens, sized to train on a CPU in minutes.
    /// The codebook size is 0 until [`for_codebook`](Self::for_codebook).
    pub fn tiny() -> Self {
        Self {
            policy: MaskingPolicyConfig::new(0),
            steps: 300,
            batch_size: 16,
            rollouts: 8,
            lr: 1e-3,
            warmup_steps: 20,
            entropy_weight: 0.01,
            seed: 0,
            log_every: 10,
            eval_every: 100,
            eval_sequences: 64,
            random_orders: 4,
            checkpoint_every: 50,
        }
    }

    /// This config for a codebook of `codebook_size` codes.
    pub fn for_codebook(mut self, codebook_size: usize) -> Self {
        self.policy.codebook_size = codebook_size;
        self
    }

    /// Checks the fields.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field: &'static str, reason: String| Err(Error::InvalidConfig { field, reason });
        self.policy.validate()?;
        if self.batch_size == 0 {
            return bad("batch_size", "= 0 must be at least 1".into());
        }
        if self.rollouts < 2 {
            return bad(
                "rollouts",
                format!("= {} must be at least 2 (the baseline is the other rollouts)", self.rollouts),
            );
        }
        if !(self.entropy_weight.is_finite() && self.entropy_weight >= 0.0) {
            return bad("entropy_weight", format!("= {} must be non-negative", self.entropy_weight));
        }
        if self.random_orders == 0 {
            return bad("random_orders", "= 0 must be at least 1".into());
        }
        let every = [
            ("log_every", self.log_every),
            ("eval_every", self.eval_every),
            ("checkpoint_every", self.checkpoint_every),
        ];
        check_schedule(self.lr, &every)?;
        Ok(())
    }
}

/// How good an ordering strategy is on a set of sequences.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrderScore {
    /// Mean over sequences of the cumulative error `Σ_t E_t` (what the bar is measured on).
    pub cumulative: f64,
    /// Mean over sequences of `Σ_t E_t / (L·E_L)` (every sequence weighs the same).
    pub normalised: f64,
}

impl OrderScore {
    fn of(errors: &[Vec<f64>]) -> Self {
        let n = errors.len().max(1) as f64;
        Self {
            cumulative: errors.iter().map(|e| e.iter().sum::<f64>()).sum::<f64>() / n,
            normalised: errors.iter().map(|e| normalised_cumulative_error(e)).sum::<f64>() / n,
        }
    }
}

/// The random and greedy baselines on the held-out sequences.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    /// Sequences scored.
    pub sequences: usize,
    /// Random orders (the mean over `random_orders` seeded orders per sequence).
    pub random: OrderScore,
    /// The greedy one-step lookahead.
    pub greedy: OrderScore,
}

/// The agent against the baselines on the held-out sequences.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Sequences scored.
    pub sequences: usize,
    /// The trained agent, taking its most probable position at every step.
    pub agent: OrderScore,
    /// Random orders.
    pub random: OrderScore,
    /// The greedy one-step lookahead.
    pub greedy: OrderScore,
    /// `agent.cumulative / greedy.cumulative` (≤ 1.1 is the bar; below 1 beats greedy).
    pub agent_over_greedy: f64,
    /// `agent.cumulative / random.cumulative`.
    pub agent_over_random: f64,
}

/// What [`train`] reached.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DynamicSummary {
    /// Steps done in total (including those before a resume).
    pub steps: u64,
    /// Steps done in this call.
    pub new_steps: u64,
    /// The final evaluation.
    pub evaluation: Evaluation,
    /// Seconds spent in this call.
    pub seconds: f64,
}

/// The figures of a logged training step.
#[derive(Serialize)]
struct StepFigures {
    loss: f64,
    /// Mean normalised cumulative error of the sampled episodes.
    cost: f64,
    entropy: f64,
}

fn check_sequences(what: &str, sequences: &[Vec<usize>], config: &MaskingPolicyConfig) -> Result<(), Error> {
    if sequences.is_empty() {
        return Err(Error::Episode(format!("no {what} sequences")));
    }
    for (i, s) in sequences.iter().enumerate() {
        if s.is_empty() || s.len() > config.max_tokens {
            return Err(Error::Episode(format!(
                "{what} sequence {i} has {} tokens; pieces of 1..={} are needed (see chunk_sequences)",
                s.len(),
                config.max_tokens
            )));
        }
        if let Some((position, &id)) = s.iter().enumerate().find(|&(_, &id)| id >= config.codebook_size) {
            return Err(Error::IdOutOfRange { sequence: i, position, id, codebook_size: config.codebook_size });
        }
    }
    Ok(())
}

/// Position drawn from the softmax of `logits` with the uniform `u ∈ [0, 1)`, among `available` positions.
fn sample_position(logits: &[f32], available: &[bool], u: f64) -> usize {
    let max = logits.iter().zip(available).filter(|(_, a)| **a).map(|(l, _)| *l).fold(f32::NEG_INFINITY, f32::max);
    let weights: Vec<f64> =
        logits.iter().zip(available).map(|(&l, &a)| if a { f64::from(l - max).exp() } else { 0.0 }).collect();
    let total: f64 = weights.iter().sum();
    let mut target = u * total;
    let mut last = 0;
    for (p, &w) in weights.iter().enumerate() {
        if w > 0.0 {
            last = p;
            if target < w {
                return p;
            }
            target -= w;
        }
    }
    last
}

/// The order in which the policy masks each sequence, taking its most probable position at every step (ties: the
/// lowest position).
///
/// # Errors
///
/// What [`MaskingPolicy::input`] reports for a bad sequence.
pub fn agent_orders<B: Backend>(
    policy: &MaskingPolicy<B>,
    sequences: &[Vec<usize>],
    device: &B::Device,
) -> Result<Vec<Vec<usize>>, Error> {
    let mut orders = Vec::with_capacity(sequences.len());
    for chunk in sequences.chunks(INFERENCE_ROWS) {
        let mut masks: Vec<Vec<bool>> = chunk.iter().map(|s| vec![false; s.len()]).collect();
        let mut chunk_orders: Vec<Vec<usize>> = chunk.iter().map(|s| Vec::with_capacity(s.len())).collect();
        let longest = chunk.iter().map(Vec::len).max().unwrap_or(0);
        for t in 0..longest {
            let active: Vec<usize> = (0..chunk.len()).filter(|&i| chunk[i].len() > t).collect();
            let rows: Vec<(&[usize], &[bool])> =
                active.iter().map(|&i| (chunk[i].as_slice(), masks[i].as_slice())).collect();
            let width = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
            let logits: Vec<f32> = policy.forward(policy.input(&rows, device)?).into_data().iter::<f32>().collect();
            for (j, &i) in active.iter().enumerate() {
                let row = &logits[j * width..j * width + chunk[i].len()];
                let mut best = None;
                for (p, &l) in row.iter().enumerate() {
                    if !masks[i][p] && best.is_none_or(|(_, b)| l > b) {
                        best = Some((p, l));
                    }
                }
                let (p, _) = best.ok_or_else(|| Error::Episode("no position left to mask".into()))?;
                masks[i][p] = true;
                chunk_orders[i].push(p);
            }
        }
        orders.extend(chunk_orders);
    }
    Ok(orders)
}

/// The random and greedy baselines on `sequences`: `random_orders` random orders per sequence from a ChaCha stream
/// seeded with `seed`, and the greedy one-step lookahead.
///
/// # Errors
///
/// What the model reports.
pub fn baselines<E: ErrorModel + ?Sized>(
    model: &E,
    sequences: &[Vec<usize>],
    random_orders: usize,
    seed: u64,
) -> Result<Baselines, Error> {
    let refs: Vec<&[usize]> = sequences.iter().map(Vec::as_slice).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7a2d_0e5e);
    let mut random_errors = Vec::with_capacity(sequences.len() * random_orders);
    for _ in 0..random_orders.max(1) {
        let orders: Vec<Vec<usize>> = refs.iter().map(|s| random_order(s.len(), &mut rng)).collect();
        random_errors.extend(order_errors(model, &refs, &orders)?);
    }
    let greedy: Vec<Vec<f64>> = greedy_orders(model, &refs)?.into_iter().map(|e| e.errors).collect();
    Ok(Baselines {
        sequences: sequences.len(),
        random: OrderScore::of(&random_errors),
        greedy: OrderScore::of(&greedy),
    })
}

/// The agent's score on `sequences`, against `baselines` computed on the same sequences.
///
/// # Errors
///
/// What the policy and the model report.
pub fn evaluate<B: Backend, E: ErrorModel + ?Sized>(
    policy: &MaskingPolicy<B>,
    model: &E,
    sequences: &[Vec<usize>],
    baselines: &Baselines,
    device: &B::Device,
) -> Result<Evaluation, Error> {
    let orders = agent_orders(policy, sequences, device)?;
    let refs: Vec<&[usize]> = sequences.iter().map(Vec::as_slice).collect();
    let agent = OrderScore::of(&order_errors(model, &refs, &orders)?);
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 1.0 };
    Ok(Evaluation {
        sequences: sequences.len(),
        agent,
        random: baselines.random,
        greedy: baselines.greedy,
        agent_over_greedy: ratio(agent.cumulative, baselines.greedy.cumulative),
        agent_over_random: ratio(agent.cumulative, baselines.random.cumulative),
    })
}

/// The sampled episodes of one training step.
struct Rollouts {
    /// Sequence index (into the training set) of each episode.
    sequence: Vec<usize>,
    /// Every visited state: episode, the mask before the action, the action.
    states: Vec<(usize, Vec<bool>, usize)>,
    /// `E_1..E_L` of each episode.
    errors: Vec<Vec<f64>>,
}

fn play<B: Backend, E: ErrorModel + ?Sized>(
    policy: &MaskingPolicy<B>,
    model: &E,
    train_data: &[Vec<usize>],
    picks: &[usize],
    rollouts: usize,
    rng: &mut ChaCha8Rng,
    device: &B::Device,
) -> Result<Rollouts, Error> {
    let sequence: Vec<usize> = picks.iter().flat_map(|&i| std::iter::repeat_n(i, rollouts)).collect();
    let mut masks: Vec<Vec<bool>> = sequence.iter().map(|&i| vec![false; train_data[i].len()]).collect();
    let mut errors: Vec<Vec<f64>> = vec![Vec::new(); sequence.len()];
    let mut states = Vec::new();
    let longest = picks.iter().map(|&i| train_data[i].len()).max().unwrap_or(0);
    for t in 0..longest {
        let active: Vec<usize> = (0..sequence.len()).filter(|&r| train_data[sequence[r]].len() > t).collect();
        let rows: Vec<(&[usize], &[bool])> =
            active.iter().map(|&r| (train_data[sequence[r]].as_slice(), masks[r].as_slice())).collect();
        let width = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
        let logits: Vec<f32> = policy.forward(policy.input(&rows, device)?).into_data().iter::<f32>().collect();
        for (j, &r) in active.iter().enumerate() {
            let len = train_data[sequence[r]].len();
            let available: Vec<bool> = masks[r].iter().map(|m| !m).collect();
            let p = sample_position(&logits[j * width..j * width + len], &available, rng.random::<f64>());
            states.push((r, masks[r].clone(), p));
            masks[r][p] = true;
        }
        // One group per drawn sequence: its active rollouts share its length, so they are all active or none.
        let groups: Vec<MaskGroup<'_>> = (0..picks.len())
            .filter(|&b| train_data[picks[b]].len() > t)
            .map(|b| MaskGroup {
                tokens: &train_data[picks[b]],
                masks: masks[b * rollouts..(b + 1) * rollouts].to_vec(),
            })
            .collect();
        let group_errors = model.errors(&groups)?;
        let drawn = (0..picks.len()).filter(|&b| train_data[picks[b]].len() > t);
        for (b, errs) in drawn.zip(group_errors) {
            for (i, e) in errs.into_iter().enumerate() {
                errors[b * rollouts + i].push(e);
            }
        }
    }
    Ok(Rollouts { sequence, states, errors })
}

/// Advantages of every visited state (same order as `rollouts.states`), and the mean normalised cumulative error.
fn advantages(rollouts: &Rollouts, episodes_per_sequence: usize) -> (Vec<f32>, f64) {
    // Cost-to-go of each episode and step, normalised by L·E_L.
    let cost_to_go: Vec<Vec<f64>> = rollouts
        .errors
        .iter()
        .map(|e| {
            let scale = match e.last() {
                Some(&last) if last > 0.0 => e.len() as f64 * last,
                _ => 1.0,
            };
            let mut c = vec![0.0; e.len()];
            let mut acc = 0.0;
            for t in (0..e.len()).rev() {
                acc += e[t] / scale;
                c[t] = acc;
            }
            c
        })
        .collect();
    let mean_cost =
        cost_to_go.iter().map(|c| c.first().copied().unwrap_or(0.0)).sum::<f64>() / cost_to_go.len().max(1) as f64;
    let m = episodes_per_sequence;
    let mut advantage: Vec<f64> = Vec::with_capacity(rollouts.states.len());
    let mut step_of = vec![0usize; rollouts.errors.len()];
    for (r, _, _) in &rollouts.states {
        let t = step_of[*r];
        step_of[*r] += 1;
        let group = r / m * m;
        let others: f64 = (group..group + m).filter(|&o| o != *r).map(|o| cost_to_go[o][t]).sum();
        advantage.push(cost_to_go[*r][t] - others / (m - 1) as f64);
    }
    let n = advantage.len().max(1) as f64;
    let mean = advantage.iter().sum::<f64>() / n;
    let std = (advantage.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n).sqrt();
    let scale = if std > 1e-12 { 1.0 / std } else { 0.0 };
    (advantage.into_iter().map(|a| (a * scale) as f32).collect(), mean_cost)
}

/// Train (or resume) a masking agent in `run` against `model`.
///
/// `train_data` and `eval_data` are token sequences of at most `config.policy.max_tokens` codes (cut longer ones
/// with [`chunk_sequences`](super::env::chunk_sequences)); the first `config.eval_sequences` of `eval_data` are the
/// held-out set. `run` must have been created with `config`; when it holds a checkpoint, training resumes from it.
/// `stop_after` ends the call early, after that many steps in total, with a checkpoint.
///
/// # Errors
///
/// A bad config, sequences that do not fit the policy, what the model reports, and file errors.
#[allow(clippy::too_many_arguments)]
pub fn train<B: AutodiffBackend, E: ErrorModel + ?Sized>(
    config: &DynamicConfig,
    run: &RunDir,
    model: &E,
    train_data: &[Vec<usize>],
    eval_data: &[Vec<usize>],
    device: &B::Device,
    progress: &mut dyn Progress,
    stop_after: Option<u64>,
) -> Result<DynamicSummary, Error> {
    config.validate()?;
    check_sequences("training", train_data, &config.policy)?;
    check_sequences("held-out", eval_data, &config.policy)?;
    let started = Instant::now();
    let eval_data = match config.eval_sequences {
        0 => eval_data,
        n => &eval_data[..n.min(eval_data.len())],
    };
    let baselines = baselines(model, eval_data, config.random_orders, config.seed)?;
    progress.note(&format!(
        "baselines on {} held-out sequences: random {:.5}, greedy {:.5} (mean cumulative error)",
        baselines.sequences, baselines.random.cumulative, baselines.greedy.cumulative
    ));

    B::seed(device, config.seed);
    // burn's parameters are lazy, and a copy of an unread one (`valid()`, `clone()`) draws weights of its own: make
    // them concrete first, so that the rollouts of the first step are played by the policy that is trained.
    let fresh = config.policy.init::<B>(device)?.into_record();
    let policy: MaskingPolicy<B> = config.policy.init(device)?.load_record(fresh);
    let optim =
        FusedAdam::new(None).init::<B, MaskingPolicy<B>>().with_grad_clipping(GradientClippingConfig::Norm(1.0).init());
    let mut trainer = AgentTrainer { config, model, train_data, eval_data, baselines: &baselines, device };
    let at = LoopRun { run, stop_after, started };
    let summary = train_loop(&mut trainer, policy, optim, &config.loop_schedule(), at, device, progress)?;
    if summary.steps >= config.steps {
        let json = serde_json::to_string_pretty(&summary.validation)
            .map_err(|e| m2dm_core::Error::invalid(EVALUATION_FILE, e.to_string()))?;
        write_atomic(&run.path().join(EVALUATION_FILE), json.as_bytes())?;
    }
    Ok(DynamicSummary {
        steps: summary.steps,
        new_steps: summary.new_steps,
        evaluation: summary.validation,
        seconds: summary.seconds,
    })
}

/// The masking agent's part of the training loop ([`m2dm_core::run::train_loop`]): episodes played by the
/// policy, the REINFORCE loss with the other rollouts as baseline and an entropy bonus, and the held-out
/// evaluation against the random and greedy orders.
struct AgentTrainer<'a, B: AutodiffBackend, E: ?Sized> {
    config: &'a DynamicConfig,
    model: &'a E,
    train_data: &'a [Vec<usize>],
    eval_data: &'a [Vec<usize>],
    baselines: &'a Baselines,
    device: &'a B::Device,
}

impl<B: AutodiffBackend, E: ErrorModel + ?Sized> Trainer<B> for AgentTrainer<'_, B, E> {
    type Model = MaskingPolicy<B>;
    type Figures = StepFigures;
    type Validation = Evaluation;
    type Error = Error;
    const LABEL: &'static str = "priority dynamic";
    const VALIDATION_KIND: &'static str = "eval";
    const VALIDATION_KEY: &'static str = "evaluation";

    fn loss(&mut self, policy: &MaskingPolicy<B>, step: u64, log: bool) -> Result<StepLoss<B, StepFigures>, Error> {
        let (config, train_data, device) = (self.config, self.train_data, self.device);
        let mut rng = ChaCha8Rng::seed_from_u64(step_seed(config.seed ^ 0x0d1a_a5e5, step));
        let picks: Vec<usize> = (0..config.batch_size).map(|_| rng.random_range(0..train_data.len())).collect();
        let rollouts = play(&policy.valid(), self.model, train_data, &picks, config.rollouts, &mut rng, device)?;
        let (advantage, cost) = advantages(&rollouts, config.rollouts);

        let rows: Vec<(&[usize], &[bool])> = rollouts
            .states
            .iter()
            .map(|(r, mask, _)| (train_data[rollouts.sequence[*r]].as_slice(), mask.as_slice()))
            .collect();
        let actions: Vec<i64> = rollouts.states.iter().map(|s| s.2 as i64).collect();
        let n = actions.len();
        let logits = policy.forward(policy.input(&rows, device)?); // [states, tokens]
        let log_p = log_softmax(logits, 1);
        let chosen = log_p
            .clone()
            .gather(1, Tensor::<B, 1, Int>::from_data(TensorData::new(actions, [n]), device).reshape([n, 1]))
            .reshape([n]);
        let entropy = (log_p.clone().exp() * log_p).sum_dim(1).neg().mean();
        let weights = Tensor::<B, 1>::from_data(TensorData::new(advantage, [n]), device);
        let episodes = rollouts.sequence.len() as f64;
        let loss = (chosen * weights).sum().div_scalar(episodes) - entropy.clone().mul_scalar(config.entropy_weight);
        let figures = log.then(|| {
            let scalar = |t: &Tensor<B, 1>| f64::from(t.clone().into_scalar().elem::<f32>());
            StepFigures { loss: scalar(&loss), cost, entropy: scalar(&entropy) }
        });
        if let Some(f) = &figures
            && !f.loss.is_finite()
        {
            return Err(Error::Episode(format!("the loss is not finite ({}) at step {}", f.loss, step + 1)));
        }
        Ok(StepLoss { loss, figures })
    }

    fn describe(&self, f: &StepFigures) -> String {
        format!("cost {:.4} entropy {:.3}", f.cost, f.entropy)
    }

    fn validate(&mut self, policy: &MaskingPolicy<B::InnerBackend>, _step: u64) -> Result<Evaluation, Error> {
        evaluate(policy, self.model, self.eval_data, self.baselines, self.device)
    }

    fn describe_validation(&self, step: u64, e: &Evaluation) -> String {
        format!(
            "step {step}: held-out cumulative error: agent {:.5}, random {:.5}, greedy {:.5} (agent/greedy {:.3})",
            e.agent.cumulative, e.random.cumulative, e.greedy.cumulative, e.agent_over_greedy
        )
    }
}

impl DynamicConfig {
    /// The loop's schedule: steps, warm-up, logging, held-out evaluation (`eval_every`) and checkpoints.
    pub fn loop_schedule(&self) -> Schedule {
        Schedule {
            steps: self.steps,
            warmup: Warmup { lr: self.lr, steps: self.warmup_steps },
            seed: self.seed,
            log_every: self.log_every,
            val_every: self.eval_every,
            checkpoint_every: self.checkpoint_every,
        }
    }
}

/// A trained masking agent loaded from a run directory.
#[derive(Debug)]
pub struct TrainedAgent<B: Backend> {
    /// The training configuration.
    pub config: DynamicConfig,
    /// The policy.
    pub policy: MaskingPolicy<B>,
}

/// Load the final policy of a run (`RUN/model.mpk`), or its last checkpoint when the run is not finished.
///
/// # Errors
///
/// A missing or damaged run, config or model file, named.
pub fn load_run<B: Backend>(path: &Path, device: &B::Device) -> Result<TrainedAgent<B>, Error> {
    let run = RunDir::open(path)?;
    run.expect_kind("priority-dynamic", "a masking-agent run (from `m2dm priority dynamic`)")?;
    run.verify_files(MODEL_FILE)?;
    let config: DynamicConfig = run.config()?;
    config.validate()?;
    let policy = run.load_model(config.policy.init::<B>(device)?, device)?;
    Ok(TrainedAgent { config, policy })
}

/// Priorities from masking orders: `F_k` is the mean masking step of code `k` over all its occurrences in
/// `sequences` (position masked at step `s = 1..L` of a sequence of `L` tokens counts `(s − ½)/L`), divided by the
/// mean over all occurrences, so the occurrence-weighted mean is 1 and codes masked late score above 1. Codes that
/// never occur, and `[PAD]`, get 1 (the base schedule).
///
/// # Errors
///
/// [`Error::Episode`] for an order that is not a permutation or a count mismatch, [`Error::IdOutOfRange`] for an id
/// that is not a code, [`Error::EmptyCodebook`] for `K = 0`, [`Error::NoCodeTokens`] when there is no token.
pub fn masking_step_priorities(
    sequences: &[Vec<usize>],
    orders: &[Vec<usize>],
    codebook_size: usize,
) -> Result<Priorities, Error> {
    if codebook_size == 0 {
        return Err(Error::EmptyCodebook);
    }
    if sequences.len() != orders.len() {
        return Err(Error::Episode(format!("{} orders for {} sequences", orders.len(), sequences.len())));
    }
    let mut sums = vec![0.0f64; codebook_size];
    let mut counts = vec![0u64; codebook_size];
    for (i, (tokens, order)) in sequences.iter().zip(orders).enumerate() {
        super::env::check_order(order, tokens.len())?;
        let len = tokens.len() as f64;
        for (s, &p) in order.iter().enumerate() {
            let id = tokens[p];
            if id >= codebook_size {
                return Err(Error::IdOutOfRange { sequence: i, position: p, id, codebook_size });
            }
            sums[id] += (s as f64 + 0.5) / len;
            counts[id] += 1;
        }
    }
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return Err(Error::NoCodeTokens { pad_tokens: 0 });
    }
    let mean = sums.iter().sum::<f64>() / total as f64;
    let mut scores: Vec<f32> =
        sums.iter().zip(&counts).map(|(&s, &c)| if c > 0 { (s / c as f64 / mean) as f32 } else { 1.0 }).collect();
    scores.push(PAD_SCORE);
    Ok(Priorities {
        scores,
        method: Method::Dynamic,
        measure: Measure::MeanMaskingStep,
        normalisation: Normalisation::Code,
        codebook_size,
        vq_run: None,
        counts: Some(counts),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_follows_the_softmax_and_skips_unavailable_positions() {
        let logits = [0.0f32, 1.0, 0.0, 5.0];
        let available = [true, true, true, false];
        // Probabilities 1/(2 + e), e/(2 + e), 1/(2 + e) over the first three.
        let p0 = 1.0 / (2.0 + std::f64::consts::E);
        assert_eq!(sample_position(&logits, &available, 0.0), 0);
        assert_eq!(sample_position(&logits, &available, p0 - 1e-9), 0);
        assert_eq!(sample_position(&logits, &available, p0 + 1e-9), 1);
        assert_eq!(sample_position(&logits, &available, 0.999_999), 2);
        assert_eq!(sample_position(&logits, &[false, false, true, false], 0.3), 2);
    }

    #[test]
    fn masking_steps_are_normalised_to_mean_one() {
        // Code 0 is always masked last, code 1 first; code 2 in between; code 3 never occurs.
        let sequences = vec![vec![1, 2, 0], vec![0, 1], vec![2, 1, 2, 0]];
        let orders = vec![vec![0, 1, 2], vec![1, 0], vec![1, 0, 2, 3]];
        let p = masking_step_priorities(&sequences, &orders, 4).unwrap();
        assert_eq!((p.method, p.measure, p.codebook_size), (Method::Dynamic, Measure::MeanMaskingStep, 4));
        let counts = [3.0, 3.0, 3.0];
        let mean: f64 = (0..3).map(|k| counts[k] * f64::from(p.scores[k])).sum::<f64>() / 9.0;
        assert!((mean - 1.0).abs() < 1e-6, "{mean}");
        assert!(p.scores[0] > p.scores[2] && p.scores[2] > p.scores[1], "{:?}", p.scores);
        // Code 0: steps (2.5/3, 1.5/2, 3.5/4) → mean 0.8194..; all occurrences average 0.5.
        let expected0 = (2.5 / 3.0 + 1.5 / 2.0 + 3.5 / 4.0) / 3.0 / 0.5;
        assert!((f64::from(p.scores[0]) - expected0).abs() < 1e-6);
        assert_eq!((p.scores[3], p.scores[4]), (1.0, 1.0), "unseen code and [PAD]");
        assert_eq!(p.counts.as_deref(), Some(&[3, 3, 3, 0][..]));
        assert!(masking_step_priorities(&sequences, &orders[..2], 4).is_err());
        assert!(masking_step_priorities(&[vec![5]], &[vec![0]], 4).is_err());
    }

    #[test]
    fn the_baseline_is_leave_one_out_and_advantages_have_unit_scale() {
        // Two sequences of one token... of two tokens, two rollouts each: E = (1, 2) or (2, 2).
        let rollouts = Rollouts {
            sequence: vec![0, 0, 1, 1],
            states: vec![
                (0, vec![false, false], 0),
                (1, vec![false, false], 1),
                (2, vec![false, false], 0),
                (3, vec![false, false], 1),
                (0, vec![true, false], 1),
                (1, vec![false, true], 0),
                (2, vec![true, false], 1),
                (3, vec![false, true], 0),
            ],
            errors: vec![vec![1.0, 2.0], vec![2.0, 2.0], vec![2.0, 2.0], vec![2.0, 2.0]],
        };
        let (a, cost) = advantages(&rollouts, 2);
        // Cost-to-go at t = 0: 3/4 and 1 for sequence 0; 1 and 1 for sequence 1.
        assert!((cost - (0.75 + 1.0 + 1.0 + 1.0) / 4.0).abs() < 1e-12);
        assert!(a[0] < 0.0 && a[1] > 0.0 && (a[0] + a[1]).abs() < 1e-6, "{a:?}");
        assert_eq!(&a[2..], &[0.0; 6], "equal rollouts and last steps carry no signal");
    }
}
