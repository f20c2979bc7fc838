//! The dynamic assessment end to end on toys: the agent learns a planted structure, resumption is exact, and the
//! VQ decoder's error model does what its docs say.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

use burn::backend::{Autodiff, NdArray};
use burn::module::Module;
use burn::tensor::{Tensor, TensorData};
use m2dm_core::run::{RunDir, Silent};
use m2dm_priority::dynamic::{
    DynamicConfig, DynamicSummary, ErrorModel, MaskGroup, MaskingPolicyConfig, VqErrorModel, agent_orders, load_run,
    masking_step_priorities, order_errors, train,
};
use m2dm_priority::{Error, Measure};
use rand::{Rng, SeedableRng};

type TestBackend = NdArray<f32>;
type TestAutodiffBackend = Autodiff<TestBackend>;

/// The backend RNG (weight initialisation) is global: tests that train run one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

const K: usize = 8;
/// Codes 0 and 1 carry most of the signal.
const PLANTED: [usize; 2] = [0, 1];

/// A toy decoder: masking a token of a planted code costs 10, any other token 1, and costs add up.
struct Planted;

impl ErrorModel for Planted {
    fn errors(&self, groups: &[MaskGroup<'_>]) -> Result<Vec<Vec<f64>>, Error> {
        Ok(groups
            .iter()
            .map(|g| {
                g.masks
                    .iter()
                    .map(|m| {
                        let cost: f64 = g
                            .tokens
                            .iter()
                            .zip(m)
                            .filter(|(_, m)| **m)
                            .map(|(&id, _)| if PLANTED.contains(&id) { 10.0 } else { 1.0 })
                            .sum();
                        cost / g.tokens.len() as f64
                    })
                    .collect()
            })
            .collect())
    }
}

/// Sequences of 5 to 8 tokens, one or two of them planted codes, at random positions.
fn sequences(n: usize, seed: u64) -> Vec<Vec<usize>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let len = rng.random_range(5..=8);
            let mut s: Vec<usize> = (0..len).map(|_| rng.random_range(2..K)).collect();
            for _ in 0..rng.random_range(1..=2) {
                let p = rng.random_range(0..len);
                s[p] = PLANTED[rng.random_range(0..2)];
            }
            s
        })
        .collect()
}

fn micro_config(steps: u64) -> DynamicConfig {
    DynamicConfig {
        policy: MaskingPolicyConfig::new(K)
            .with_max_tokens(8)
            .with_d_model(16)
            .with_layers(1)
            .with_heads(2)
            .with_ff_dim(32),
        steps,
        batch_size: 8,
        rollouts: 4,
        lr: 3e-3,
        warmup_steps: 5,
        entropy_weight: 0.0,
        seed: 3,
        log_every: 10,
        eval_every: 1000,
        eval_sequences: 32,
        random_orders: 2,
        checkpoint_every: 1000,
    }
}

/// An agent trained for `steps` steps in `dir` against the planted costs, with its training and held-out sequences.
fn train_planted(steps: u64, dir: &std::path::Path) -> (DynamicSummary, Vec<Vec<usize>>, Vec<Vec<usize>>) {
    let config = micro_config(steps);
    let (train_data, held_out) = (sequences(200, 1), sequences(32, 2));
    let summary = train_in(dir, &config, &Planted, &train_data, &held_out);
    (summary, train_data, held_out)
}

/// An agent trained by `config` in a new run `dir` against `model`, to the end.
fn train_in<E: ErrorModel>(
    dir: &std::path::Path,
    config: &DynamicConfig,
    model: &E,
    train_data: &[Vec<usize>],
    held_out: &[Vec<usize>],
) -> DynamicSummary {
    let run = RunDir::create(dir, &serde_json::to_string(config).unwrap()).unwrap();
    train::<TestAutodiffBackend, _>(config, &run, model, train_data, held_out, &Default::default(), &mut Silent, None)
        .unwrap()
}

/// The short version of the test below: 15 REINFORCE steps already beat masking at random (by 19% when written).
#[test]
fn a_few_steps_of_training_beat_random_masking() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let e = train_planted(15, dir.path()).0.evaluation;
    eprintln!("{e:?}");
    assert!(e.agent.cumulative < 0.9 * e.random.cumulative, "{e:?}");
}

#[test]
#[ignore = "heavy (60 REINFORCE steps, 20 s unoptimised): scripts/test.sh --heavy runs it"]
fn the_agent_learns_to_mask_the_planted_codes_last() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (summary, train_data, held_out) = train_planted(60, dir.path());
    let device = Default::default();
    let e = summary.evaluation;
    // Greedy is optimal here (costs add up): the agent must be close to it and far from random.
    assert!(e.agent_over_greedy < 1.05, "{e:?}");
    assert!(e.agent.cumulative < 0.8 * e.random.cumulative, "{e:?}");

    let agent = load_run::<TestBackend>(dir.path(), &device).unwrap();
    let orders = agent_orders(&agent.policy, &held_out, &device).unwrap();
    let planted_last = held_out
        .iter()
        .zip(&orders)
        .filter(|(s, order)| {
            let planted = s.iter().filter(|id| PLANTED.contains(id)).count();
            order[order.len() - planted..].iter().all(|&p| PLANTED.contains(&s[p]))
        })
        .count();
    assert!(planted_last as f64 >= 0.9 * held_out.len() as f64, "{planted_last} of {}", held_out.len());

    let orders = agent_orders(&agent.policy, &train_data, &device).unwrap();
    let priorities = masking_step_priorities(&train_data, &orders, K).unwrap();
    assert_eq!(priorities.measure, Measure::MeanMaskingStep);
    let lowest_planted = PLANTED.iter().map(|&k| priorities.scores[k]).fold(f32::INFINITY, f32::min);
    let highest_other = (2..K).map(|k| priorities.scores[k]).fold(f32::NEG_INFINITY, f32::max);
    // Among the other codes the order does not matter, so their scores scatter below the planted ones.
    assert!(lowest_planted > 1.2 && lowest_planted > highest_other + 0.2, "{:?}", priorities.scores);
    for f in ["config.json", "log.jsonl", "model.mpk", "evaluation.json", "checkpoint/state.json"] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
}

#[test]
fn a_resumed_run_gives_the_same_policy_as_an_uninterrupted_one() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let config = micro_config(6);
    let (train_data, held_out) = (sequences(40, 5), sequences(8, 6));
    let device = Default::default();
    // The logits of the final policy on the held-out sequences (the model files differ in burn's random parameter
    // ids, so the weights are compared through what they compute), and the final evaluation.
    let outcome = |stop: Option<u64>, config: &DynamicConfig| {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::create(dir.path(), &serde_json::to_string(config).unwrap()).unwrap();
        let go = |stop_after| {
            train::<TestAutodiffBackend, _>(
                config,
                &run,
                &Planted,
                &train_data,
                &held_out,
                &device,
                &mut Silent,
                stop_after,
            )
            .unwrap()
        };
        if let Some(s) = stop {
            let first = go(Some(s));
            assert_eq!((first.steps, first.new_steps), (s, s));
            assert!(!dir.path().join("model.mpk").exists(), "an interrupted run has no final model");
        }
        let summary = go(None);
        assert_eq!(summary.steps, 6);
        assert_eq!(summary.new_steps, 6 - stop.unwrap_or(0));
        let agent = load_run::<TestBackend>(dir.path(), &device).unwrap();
        let masks: Vec<Vec<bool>> = held_out.iter().map(|s| vec![false; s.len()]).collect();
        let rows: Vec<(&[usize], &[bool])> = held_out.iter().zip(&masks).map(|(s, m)| (&s[..], &m[..])).collect();
        let logits = agent.policy.forward(agent.policy.input(&rows, &device).unwrap()).into_data();
        (logits, summary.evaluation)
    };
    let straight = outcome(None, &config);
    assert_eq!(straight, outcome(Some(4), &config), "the resumed policy differs");
    let other = DynamicConfig { seed: 4, ..config.clone() };
    assert_ne!(straight.0, outcome(None, &other).0, "another seed gives another policy (the comparison can fail)");
}

#[test]
fn bad_configs_and_sequences_are_errors() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let device = Default::default();
    let mut config = micro_config(1);
    config.rollouts = 1;
    let run = RunDir::create(dir.path(), "{}").unwrap();
    let data = sequences(4, 0);
    let go = |config: &DynamicConfig, data: &[Vec<usize>]| {
        train::<TestAutodiffBackend, _>(config, &run, &Planted, data, data, &device, &mut Silent, None)
    };
    assert!(matches!(go(&config, &data), Err(Error::InvalidConfig { field: "rollouts", .. })));
    let config = micro_config(1);
    let long = vec![vec![2usize; 9]];
    assert!(go(&config, &long).unwrap_err().to_string().contains("9 tokens"));
    assert!(matches!(go(&config, &[vec![2, K]]), Err(Error::IdOutOfRange { id: K, .. })));
}

/// The VQ decoder as the error model: `E(∅) = 0`, errors match a direct decoding, do not depend on batching, and
/// masked positions receive the usage-weighted mean code vector.
#[test]
fn the_vq_error_model_scores_masks_against_the_unmasked_decoding() {
    let device = Default::default();
    // Through a record, so that the lazy parameters are concrete and clones share them.
    let config = m2dm_vq::VqVaeConfig::tiny(24);
    let record = config.init::<TestBackend>(&device).unwrap().into_record();
    let vq = config.init::<TestBackend>(&device).unwrap().load_record(record);
    let (k, d) = (vq.codebook_size(), vq.code_dim());
    let codes: Vec<f32> = vq.code_vectors().into_data().iter::<f32>().collect();
    let mut usage = vec![0u64; k];
    usage[3] = 3;
    usage[5] = 1;
    let model = VqErrorModel::new(vq.clone(), Some(&usage), &device).unwrap();
    for j in 0..d {
        let expected = 0.75 * codes[3 * d + j] + 0.25 * codes[5 * d + j];
        assert!((model.neutral()[j] - expected).abs() < 1e-6);
    }

    let a = [3usize, 7, 7, 1, 9];
    let b = [2usize, 4, 6];
    let masks_a = vec![vec![false; 5], vec![false, true, false, false, true], vec![true; 5]];
    let masks_b = vec![vec![true, false, false]];
    let groups = [MaskGroup { tokens: &a, masks: masks_a.clone() }, MaskGroup { tokens: &b, masks: masks_b.clone() }];
    let errors = model.errors(&groups).unwrap();
    assert!(errors[0][0].abs() < 1e-12, "nothing masked, no error: {}", errors[0][0]);
    assert!(errors[0][1] > 0.0 && errors[0][2] > 0.0 && errors[1][0] > 0.0);

    // By hand: decode [codes with neutral at masked positions] and the unmasked codes, mean squared difference.
    let decode = |tokens: &[usize], mask: &[bool]| {
        let values: Vec<f32> = tokens
            .iter()
            .zip(mask)
            .flat_map(|(&id, &m)| if m { model.neutral().to_vec() } else { codes[id * d..(id + 1) * d].to_vec() })
            .collect();
        let x = Tensor::<TestBackend, 3>::from_data(TensorData::new(values, [1, tokens.len(), d]), &device);
        vq.decode_codes(x, &[tokens.len()]).unwrap()
    };
    let reference = decode(&a, &masks_a[0]);
    let diff = decode(&a, &masks_a[1]) - reference;
    let numel = diff.shape().num_elements() as f64;
    let expected = f64::from(diff.square().sum().into_scalar()) / numel;
    assert!((errors[0][1] - expected).abs() < 1e-6 * expected.max(1.0), "{} vs {expected}", errors[0][1]);

    let one_at_a_time = VqErrorModel::new(vq.clone(), Some(&usage), &device).unwrap().with_max_rows(1);
    let again = one_at_a_time.errors(&groups).unwrap();
    for (x, y) in errors.iter().flatten().zip(again.iter().flatten()) {
        assert!((x - y).abs() < 1e-6 * x.max(1e-3), "{x} vs {y}");
    }

    // Replaying an order gives the errors of its prefixes.
    let replay = order_errors(&model, &[&a], &[vec![1, 4, 0, 2, 3]]).unwrap();
    assert!((replay[0][1] - errors[0][1]).abs() < 1e-6 * errors[0][1]);
    assert!((replay[0][4] - errors[0][2]).abs() < 1e-6 * errors[0][2], "all masked");
    assert!(model.errors(&[MaskGroup { tokens: &a, masks: vec![vec![true; 4]] }]).is_err());
    assert!(VqErrorModel::new(vq, Some(&[1, 2]), &device).is_err());
}

/// Codes the VQ-decoder sequences draw from: a handful, so that a micro policy can learn each one's cost.
const VQ_CODES: [usize; 8] = [3, 17, 40, 41, 90, 128, 200, 255];

/// The agent against a real VQ decoder's error (a tiny VQ-VAE decoder at its initial weights), where masking costs
/// do not add up as in [`Planted`]: the decoder's attention and nonlinearities mix positions, so greedy is not
/// optimal and the order has to be learnt from the error itself. Sequences of 5 to 8 tokens from [`VQ_CODES`]. The
/// lookup is Euclidean (no l2) and the first two codes are set ten times longer than the rest, so that masking
/// them (the decoder then reads the neutral latent, the usage-weighted mean) changes the decoding most: a
/// structure to find, through the decoder.
fn train_against_the_vq_decoder(steps: u64) -> m2dm_priority::dynamic::Evaluation {
    let device = Default::default();
    // The decoder's weights come from the backend's global RNG: seeded, so that the test is the same every run.
    <TestBackend as burn::tensor::backend::Backend>::seed(&device, 21);
    let config = m2dm_vq::VqVaeConfig::tiny(24).with_l2_normalize(false);
    let record = config.init::<TestBackend>(&device).unwrap().into_record();
    let vq = config.init::<TestBackend>(&device).unwrap().load_record(record);
    let (k, d) = (vq.codebook_size(), vq.code_dim());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
    let vectors: Vec<f32> = VQ_CODES
        .iter()
        .enumerate()
        .flat_map(|(i, _)| {
            let scale = if i < 2 { 2.0 } else { 0.2 };
            (0..d).map(|_| scale * rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>()
        })
        .collect();
    let vectors = Tensor::<TestBackend, 2>::from_data(TensorData::new(vectors, [VQ_CODES.len(), d]), &device);
    let vq = vq.restart_codes(&VQ_CODES, vectors).unwrap();
    let draw = |n: usize, seed: u64| -> Vec<Vec<usize>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| (0..rng.random_range(5..=8)).map(|_| VQ_CODES[rng.random_range(0..VQ_CODES.len())]).collect())
            .collect()
    };
    let (train_data, held_out) = (draw(200, 11), draw(32, 12));
    let mut usage = vec![0u64; k];
    for s in &train_data {
        for &id in s {
            usage[id] += 1;
        }
    }
    let model = VqErrorModel::new(vq, Some(&usage), &device).unwrap();
    let config = micro_config(steps).for_codebook(k);
    let dir = tempfile::tempdir().unwrap();
    let summary = train_in(dir.path(), &config, &model, &train_data, &held_out);
    eprintln!("against the VQ decoder, {steps} steps: {:?}", summary.evaluation);
    summary.evaluation
}

/// The short version: a few steps against the VQ decoder already beat random masking.
#[test]
fn a_few_steps_against_the_vq_decoder_beat_random_masking() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let e = train_against_the_vq_decoder(15);
    assert!(e.agent.cumulative < 0.9 * e.random.cumulative, "{e:?}");
}

#[test]
#[ignore = "heavy (60 REINFORCE steps against a VQ decoder): scripts/test.sh --heavy runs it"]
fn the_agent_learns_an_order_against_the_vq_decoder_close_to_greedy() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let e = train_against_the_vq_decoder(60);
    // DESIGN.md §6's bar: beat random, come close to greedy (within 10%).
    assert!(e.agent_over_greedy < 1.1, "{e:?}");
    assert!(e.agent.cumulative < 0.8 * e.random.cumulative, "{e:?}");
}
