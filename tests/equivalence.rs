//! Cross-backend equivalence: the same module with the same weights, on ndarray and on wgpu,
//! must give the same outputs within an explicit tolerance.
//!
//! The harness is in `tests/common/equivalence.rs` (its header says how to add a case in a few
//! lines). The cases here are tiny on purpose: the first wgpu use in a test process pays tens of
//! seconds of shader compilation on lavapipe.
//!
//! Run with `cargo test --features wgpu --test equivalence` (add `-- --nocapture` to see the
//! adapter, the largest differences and the timings). Without an adapter every case prints a
//! `SKIPPED: no wgpu adapter (...)` line and compares nothing; `M2DM_REQUIRE_WGPU=1` turns that
//! into a failure. Built without the `wgpu` feature, one ignored test stands for them (run with
//! `--ignored`, it prints the same kind of line, and fails under `M2DM_REQUIRE_WGPU=1`).
//!
//! Tolerances are about 15–40× the largest difference measured on lavapipe (see each case).

mod common;

use common::equivalence::{Tolerance, compare, pseudo_random};

/// The comparison itself (no backend): one perturbed element is found and located, and a shape
/// mismatch is an error, so an equivalence case cannot pass by comparing the wrong things.
#[test]
fn compare_finds_the_perturbed_element() {
    let reference = pseudo_random([2, 3, 4], 1);
    let mut values = reference.to_vec::<f32>().expect("f32 data");
    values[13] += 1e-3;
    let other = burn::tensor::TensorData::new(values, [2, 3, 4]);

    let strict = compare(&reference, &other, Tolerance::abs(1e-4)).expect("same shapes");
    assert_eq!(strict.violations, 1);
    assert!((strict.max_abs - 1e-3).abs() < 1e-6, "max |diff| {}", strict.max_abs);
    let (index, _, _) = strict.worst.expect("a worst element");
    assert_eq!(index, vec![1, 0, 1]);

    let loose = compare(&reference, &other, Tolerance::abs(2e-3)).expect("same shapes");
    assert_eq!(loose.violations, 0);
    assert!(compare(&reference, &pseudo_random([4, 3, 2], 1), Tolerance::abs(1.0)).is_err());
    let nan = burn::tensor::TensorData::new(vec![f32::NAN; 24], [2, 3, 4]);
    assert_eq!(compare(&reference, &nan, Tolerance::abs(f64::INFINITY)).expect("same shapes").violations, 24);
}

/// burn 0.21 parameters are lazy, and a clone of a fresh module draws its own weights: recording
/// `module.clone()` twice gives different bytes. The harness materialises the parameters before
/// it shares them; without that, the two backends would silently run different weights.
#[cfg(feature = "ndarray")]
#[test]
fn weights_are_materialised_before_they_are_shared() {
    use common::equivalence::{Cpu, cpu_device, materialise, record_bytes};
    let device = cpu_device();
    let fresh = burn::nn::LinearConfig::new(8, 4).init::<Cpu>(&device);
    assert!(
        record_bytes::<Cpu, _>(&fresh) != record_bytes::<Cpu, _>(&fresh),
        "burn no longer re-initialises clones of lazy parameters (materialise may be unnecessary)"
    );
    materialise::<Cpu, _>(&fresh);
    assert!(record_bytes::<Cpu, _>(&fresh) == record_bytes::<Cpu, _>(&fresh));
}

/// Built without `wgpu` (or without `ndarray`, as in the default `scripts/test.sh`): an ignored test with its
/// reason, so that the summary counts it as ignored, never as a pass; run, it says loudly that nothing was
/// compared.
#[cfg(not(all(feature = "ndarray", feature = "wgpu")))]
#[test]
#[ignore = "compares nothing without the `wgpu` feature: run scripts/test.sh --wgpu"]
fn wgpu_equivalence() {
    common::equivalence::skip(
        "equivalence",
        "no wgpu adapter (the crate was built without the `wgpu` feature, or without `ndarray`; \
         run `cargo test --features wgpu`)",
    );
}

#[cfg(all(feature = "ndarray", feature = "wgpu"))]
mod wgpu_vs_ndarray {
    use std::path::Path;

    use burn::nn::transformer::{TransformerEncoder, TransformerEncoderConfig, TransformerEncoderInput};
    use burn::tensor::backend::Backend;
    use burn::tensor::{Bool, Tensor, TensorData};
    use m2dm_core::MotionLayout;
    use m2dm_core::kinematics_tensor::recover_from_ric;
    use m2dm_diffusion::DenoiserConfig;
    use m2dm_text::TextFeatures;
    use m2dm_vq::VqVaeConfig;

    use crate::common::equivalence::{self as eq, Tolerance, assert_close, assert_equivalent};

    /// The adapter exists and computes: a 2×2 matmul read back exactly.
    #[test]
    fn wgpu_adapter_computes() {
        let Some(device) = eq::wgpu_device("wgpu_adapter_computes") else { return };
        let a = Tensor::<eq::Gpu, 2>::from_floats([[1.0, 2.0], [3.0, 4.0]], &device);
        let b = Tensor::<eq::Gpu, 2>::from_floats([[5.0, 6.0], [7.0, 8.0]], &device);
        let product = a.matmul(b).into_data();
        assert_eq!(product.to_vec::<f32>().expect("f32 data"), vec![19.0, 22.0, 43.0, 50.0]);
    }

    fn encoder_config() -> TransformerEncoderConfig {
        // d_model 32, d_ff 64, 4 heads, 2 layers; dropout off (it is inactive without autodiff
        // anyway). Pre-norm, as our models use it.
        TransformerEncoderConfig::new(32, 64, 4, 2).with_dropout(0.0).with_norm_first(true)
    }

    /// Input [2, 7, 32]; the second sequence has its last 3 positions padded.
    fn encoder_inputs() -> (TensorData, TensorData) {
        let x = eq::pseudo_random([2, 7, 32], 11);
        let pad: Vec<bool> = (0..14).map(|i| i >= 7 + 4).collect();
        (x, TensorData::new(pad, [2, 7]))
    }

    fn encode<B: Backend>(
        encoder: &TransformerEncoder<B>,
        device: &B::Device,
        x: &TensorData,
        pad: &TensorData,
    ) -> Tensor<B, 3> {
        let input = TransformerEncoderInput::new(Tensor::from_data(x.clone(), device))
            .mask_pad(Tensor::<B, 2, Bool>::from_data(pad.clone(), device));
        encoder.forward(input)
    }

    /// burn's transformer encoder (pre-norm, 2 layers, d_model 32, 4 heads) with a padding mask.
    /// Measured on lavapipe: max |diff| 3.6e-7 (outputs are O(1) after the layer norms); the
    /// tolerance allows 1e-5 + 1e-5·|x|.
    #[test]
    fn transformer_encoder_with_padding_mask() {
        let (x, pad) = encoder_inputs();
        assert_equivalent!("transformer encoder", Tolerance::rel_abs(1e-5, 1e-5),
            build: |device| encoder_config().init(device),
            run: |encoder, device| encode(encoder, device, &x, &pad),
        );
    }

    /// The harness is sensitive: without the weight transfer the wgpu encoder (its own random
    /// initialisation) must differ from the ndarray one far beyond the tolerance above.
    #[test]
    fn untransferred_weights_are_detected() {
        let Some(gpu) = eq::wgpu_device("untransferred_weights_are_detected") else { return };
        let (x, pad) = encoder_inputs();
        let cpu = eq::cpu_device();
        let cpu_encoder = eq::build_on::<eq::Cpu, _>(&cpu, |d| encoder_config().init(d));
        let gpu_encoder = eq::build_on::<eq::Gpu, _>(&gpu, |d| encoder_config().init(d));
        let reference = eq::run_on(&cpu_encoder, &cpu, |e, d| encode(e, d, &x, &pad));
        let other = eq::run_on(&gpu_encoder, &gpu, |e, d| encode(e, d, &x, &pad));
        let comparison =
            eq::compare(&reference.data, &other.data, Tolerance::rel_abs(1e-5, 1e-5)).expect("same shapes");
        assert!(comparison.max_abs > 1e-2, "independent weights agree: {comparison}");
        assert!(comparison.violations > comparison.shape.iter().product::<usize>() / 2, "{comparison}");
    }

    fn fixture(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/humanml3d").join(name)
    }

    /// `recover_from_ric` on a real HumanML3D clip (170 frames), batched twice, on both backends,
    /// and both against the clip's known joint positions.
    /// Measured on lavapipe: wgpu vs ndarray max |diff| 2.4e-7 (one f32 ulp at 2.6 m); both vs
    /// the known joints 1.15e-6 m.
    #[test]
    fn recover_from_ric_on_real_clip() {
        let layout = MotionLayout::HUMANML3D;
        let features =
            m2dm_core::npy::read_features(&fixture("012314_features.npy"), layout.dim()).expect("fixture features");
        let joints = m2dm_core::npy::read_joints(&fixture("012314_joints.npy"), layout.joints).expect("fixture joints");
        let frames = features.frames();
        assert_eq!(joints.frames(), frames);
        let batch = |data: Vec<f32>, shape: &[usize]| {
            let mut full = data.clone();
            full.extend(data);
            TensorData::new(full, [&[2], shape].concat())
        };
        let x = batch(features.data.clone(), &[frames, layout.dim()]);
        let expected = batch(joints.positions.iter().flatten().copied().collect(), &[frames, layout.joints, 3]);

        let Some(outcome) = assert_equivalent!("recover_from_ric", Tolerance::abs(1e-5),
            run: |device| recover_from_ric(Tensor::from_data(x.clone(), device), &layout),
        ) else {
            return;
        };
        let known = Tolerance::abs(2e-5);
        let cpu = assert_close("ndarray recover_from_ric vs known joints", &expected, &outcome.reference.data, known);
        let gpu = assert_close("wgpu recover_from_ric vs known joints", &expected, &outcome.wgpu.data, known);
        eprintln!("recover_from_ric vs known joints: ndarray {cpu}; wgpu {gpu}");
    }

    /// The tiny VQ-VAE (m2dm-vq): encoder, l2 lookup, decoder, on two clips of 64 frames (the second padded
    /// after 40). A token that picked another code on one backend would change its 4 frames by O(1), far beyond
    /// the tolerance, so this also checks the ids.
    /// Measured on lavapipe: max |diff| 1.3e-7 (outputs O(0.1–1)); the tolerance allows 5e-6 + 1e-5·|x|.
    #[test]
    fn vq_vae_tiny_reconstruction() {
        let x = eq::pseudo_random([2, 64, 24], 13);
        assert_equivalent!("vq-vae tiny", Tolerance::rel_abs(1e-5, 5e-6),
            build: |device| VqVaeConfig::tiny(24).init(device).expect("a valid config"),
            run: |model, device| {
                model.forward(Tensor::from_data(x.clone(), device), &[64, 40]).expect("a valid batch").reconstruction
            },
        );
    }

    /// Text features of `tokens` `[batch, L, width]` with the padding mask `pad` `[batch, L]`, the tokens' mean as
    /// the pooled vector, on `device`.
    fn text_features<B: burn::tensor::backend::Backend>(
        tokens: &TensorData,
        pad: &TensorData,
        device: &B::Device,
    ) -> TextFeatures<B> {
        let tokens = Tensor::<B, 3>::from_data(tokens.clone(), device);
        TextFeatures {
            pooled: tokens.clone().mean_dim(1).squeeze_dim::<2>(1),
            tokens,
            padding: Tensor::from_data(pad.clone(), device),
        }
    }

    /// The tiny denoiser (m2dm-diffusion, 2 blocks, width 64, K = 12) on 3 sequences of 12 tokens holding codes,
    /// `[PAD]` and `[MASK]`, at steps 3, 87 and 50, with a text context of 6 tokens: row 1's caption is padded after
    /// 3 tokens, row 2's text is dropped (the null context). Output: log p(x0) `[3, 12, 13]`.
    /// Measured on lavapipe: max |diff| 4.8e-7 (log-probabilities near −2.6, two f32 ulps); tolerance 1e-5.
    #[test]
    fn denoiser_tiny_with_text_context() {
        let text = eq::pseudo_random([3, 6, 16], 17);
        let pad = TensorData::new((0..18).map(|i| (9..12).contains(&i)).collect::<Vec<bool>>(), [3, 6]);
        let ids = TensorData::new((0..36).map(|i| ((i * 7) % 14) as i64).collect::<Vec<i64>>(), [3, 12]);
        let steps = TensorData::new(vec![3i64, 87, 50], [3]);
        let drop = TensorData::new(vec![false, false, true], [3]);
        assert_equivalent!("denoiser tiny", Tolerance::abs(1e-5),
            build: |device| DenoiserConfig::tiny(12, 16).init(device),
            run: |model, device| {
                let features = text_features(&text, &pad, device);
                model.forward(
                    Tensor::from_data(ids.clone(), device),
                    Tensor::from_data(steps.clone(), device),
                    &features,
                    Tensor::from_data(drop.clone(), device),
                )
            },
        );
    }

    /// The same denoiser as the sampler runs it: the timestep's conditioning of four steps computed at once
    /// (`Denoiser::time`), and the batch at one of them through its row, a `[1, dim]` scale and shift broadcast over
    /// the three sequences (`forward_at`). Measured on lavapipe: max |diff| 4.8e-7; tolerance 1e-5.
    #[test]
    fn denoiser_tiny_at_one_step_of_a_time_conditioning() {
        let text = eq::pseudo_random([3, 6, 16], 31);
        let pad = TensorData::new((0..18).map(|i| (10..12).contains(&i)).collect::<Vec<bool>>(), [3, 6]);
        let ids = TensorData::new((0..36).map(|i| ((i * 5) % 14) as i64).collect::<Vec<i64>>(), [3, 12]);
        let steps = TensorData::new(vec![100i64, 64, 29, 1], [4]);
        let drop = TensorData::new(vec![false, true, false], [3]);
        assert_equivalent!("denoiser tiny, one step of four", Tolerance::abs(1e-5),
            build: |device| DenoiserConfig::tiny(12, 16).init(device),
            run: |model, device| {
                let features = text_features(&text, &pad, device);
                let context = model.context(&features, Tensor::from_data(drop.clone(), device));
                let time = model.time(Tensor::from_data(steps.clone(), device));
                model.forward_at(Tensor::from_data(ids.clone(), device), &time.row(2), &context)
            },
        );
    }

    /// The diffusion process (m2dm-diffusion `process`), K = 5 with per-code schedules (λ = 1): the posterior
    /// p(x_{t−1} | x_t) of a soft p(x0) at steps 1, 37 and 100 for every x_t id, then q(x_t | x0), as probabilities.
    /// Measured on lavapipe: max |diff| 6.0e-7 (probabilities up to 1); tolerance 1e-5.
    #[test]
    fn diffusion_posterior_and_marginal() {
        use m2dm_diffusion::{LogSchedule, PerCodeSchedule, ScheduleConfig, posterior};
        let schedule = PerCodeSchedule::from_priorities(&ScheduleConfig::new(), &[0.3, 0.8, 1.0, 1.5, 2.2, 1.2], 1.0)
            .expect("valid");
        let logits = eq::pseudo_random([3, 21, 6], 19);
        let x_t = TensorData::new((0..63).map(|i| (i % 7) as i64).collect::<Vec<i64>>(), [3, 21]);
        let x0 = TensorData::new((0..63).map(|i| ((i * 5) % 6) as i64).collect::<Vec<i64>>(), [3, 21]);
        let steps = TensorData::new(vec![1i64, 37, 100], [3]);
        assert_equivalent!("diffusion posterior", Tolerance::abs(1e-5),
            run: |device| {
                let log_schedule = LogSchedule::new(&schedule, device);
                let log_x0 = burn::tensor::activation::log_softmax(Tensor::<_, 3>::from_data(logits.clone(), device), 2);
                let t = Tensor::from_data(steps.clone(), device);
                let p = posterior(log_x0, Tensor::from_data(x_t.clone(), device), &log_schedule.transition(t.clone()));
                let q = log_schedule.q_xt_given_x0(Tensor::from_data(x0.clone(), device), t);
                Tensor::cat(vec![p, q], 1).exp()
            },
        );
    }

    /// Categorical sampling (m2dm-diffusion `sample_categorical`): the same uniforms draw the same ids.
    /// Measured on lavapipe: all 256 ids equal.
    #[test]
    fn diffusion_sample_categorical() {
        let logits = eq::pseudo_random([4, 64, 9], 23);
        let uniforms = eq::pseudo_random([4, 64], 29);
        assert_equivalent!("sample_categorical", Tolerance::abs(0.0),
            run: |device| {
                let u = Tensor::<_, 2>::from_data(uniforms.clone(), device).abs();
                m2dm_diffusion::sample_categorical(Tensor::from_data(logits.clone(), device).mul_scalar(3.0), u)
            },
        );
    }

    /// The masking policy of the dynamic priority assessment (m2dm-priority: 2 layers, width 64, K = 10) on 3
    /// sequences of 8, 5 and 8 tokens with some positions masked (the second padded after 5): its distribution over
    /// positions, as probabilities (0 at masked and padded positions).
    /// Measured on lavapipe: max |diff| 6.0e-8 (probabilities up to 0.52); tolerance 1e-5.
    #[test]
    fn masking_policy_distribution() {
        use m2dm_priority::dynamic::MaskingPolicyConfig;
        let sequences: [&[usize]; 3] = [&[1, 5, 9, 2, 2, 7, 0, 3], &[4, 4, 8, 1, 6], &[0, 1, 2, 3, 4, 5, 6, 7]];
        let masks: [&[bool]; 3] = [
            &[false, true, false, false, true, false, false, false],
            &[false, false, false, false, false],
            &[true, true, true, false, true, true, false, true],
        ];
        assert_equivalent!("masking policy", Tolerance::abs(1e-5),
            build: |device| MaskingPolicyConfig::new(10).with_max_tokens(8).init(device).expect("a valid config"),
            run: |policy, device| {
                let rows: Vec<(&[usize], &[bool])> = sequences.iter().copied().zip(masks.iter().copied()).collect();
                let logits = policy.forward(policy.input(&rows, device).expect("valid rows"));
                burn::tensor::activation::softmax(logits, 1)
            },
        );
    }

    /// Guo et al.'s evaluator (m2dm-eval, tiny sizes, 263-d features): text embeddings of 3 captions of different
    /// lengths (BiGRU over word vectors + POS one-hot, lengths 22, 7 and 3) and motion embeddings of 3 motions of
    /// 24, 16 and 8 frames (movement convolution + BiGRU over 6, 4 and 2 steps), `[6, 8]` together.
    /// Measured on lavapipe: max |diff| 3.3e-7 (outputs O(0.1–1)); tolerance 1e-5 + 1e-4·|x|.
    #[test]
    fn evaluator_tiny_text_and_motion() {
        use m2dm_core::dataset::Caption;
        use m2dm_eval::evaluator::{EvaluatorConfig, TextBatch, WordVocabulary};
        let vocab = WordVocabulary::new(["sos", "eos", "unk", "a", "man", "walk", "left"].map(String::from).to_vec())
            .expect("a vocabulary with unk");
        let long = format!("x#{}#0.0#0.0", ["a/DET", "man/NOUN", "walk/VERB", "left/ADV"].repeat(6).join(" "));
        let captions: Vec<Caption> =
            [long.as_str(), "x#a/DET man/NOUN walk/VERB left/ADV wave/VERB#0.0#0.0", "x#walk/VERB#0.0#0.0"]
                .iter()
                .map(|l| Caption::parse(l).expect("a caption"))
                .collect();
        let text = TextBatch::new(&vocab, &captions.iter().collect::<Vec<_>>(), 20);
        let motion = eq::pseudo_random([3, 24, 259], 23);
        let config = EvaluatorConfig::tiny(263);
        assert_equivalent!("evaluator tiny", Tolerance::rel_abs(1e-4, 1e-5),
            build: |device| config.init(vocab.len(), device),
            run: |nets, device| {
                let t = nets.embed_text(&text, device);
                let m = nets.embed_motion(Tensor::from_data(motion.clone(), device), &[24, 16, 8], 4);
                Tensor::cat(vec![t, m], 0)
            },
        );
    }

    /// Token ids of 3 captions in `[3, 10]`: `start … end` then padding with `pad`, lengths 10, 6 and 3; content ids
    /// below `top`.
    fn caption_ids(start: i64, end: i64, pad: i64, top: i64) -> TensorData {
        let lengths = [10usize, 6, 3];
        let mut ids = Vec::new();
        for (row, &n) in lengths.iter().enumerate() {
            for i in 0..10 {
                ids.push(match i {
                    0 => start,
                    i if i + 1 == n => end,
                    i if i < n => 1 + ((row * 10 + i) as i64 * 7919) % (top - 1),
                    _ => pad,
                });
            }
        }
        TensorData::new(ids, [3, 10])
    }

    /// CLIP's text tower (m2dm-text `clip`, tiny: OpenAI's vocabulary, width 16, 2 layers) on 3 captions'
    /// ids, padded with 0 after `<|endoftext|>`: the hidden states `[3, 10, 16]` flattened, then the text
    /// embeddings at the end-of-text tokens (argmax pooling), `[3, 176]` together.
    /// Measured on lavapipe: max |diff| 4.8e-7 (outputs O(1)); tolerance 1e-5 + 1e-4·|x|.
    #[test]
    fn clip_text_tiny() {
        use m2dm_text::ClipTextConfig;
        let ids = caption_ids(49406, 49407, 0, 49406);
        assert_equivalent!("clip text tiny", Tolerance::rel_abs(1e-4, 1e-5),
            build: |device| ClipTextConfig::tiny().init(device),
            run: |model, device| {
                let out = model.forward(Tensor::from_data(ids.clone(), device));
                Tensor::cat(vec![out.hidden.flatten::<2>(1, 2), out.embeds], 1)
            },
        );
    }

    /// BERT with mean pooling (m2dm-text `bert`, tiny: BERT's vocabulary, width 16, 2 layers) on 3 captions'
    /// ids with their padding mask: the hidden states `[3, 10, 16]` flattened, then the normalised mean-pooled
    /// embeddings, `[3, 176]` together.
    /// Measured on lavapipe: max |diff| 4.8e-7 (outputs O(1)); tolerance 1e-5 + 1e-4·|x|.
    #[test]
    fn bert_tiny_mean_pooled() {
        use m2dm_text::BertConfig;
        let ids = caption_ids(101, 102, 0, 30000);
        let pad = TensorData::new(
            ids.iter::<i64>().enumerate().map(|(i, _)| i % 10 >= [10, 6, 3][i / 10]).collect::<Vec<bool>>(),
            [3, 10],
        );
        assert_equivalent!("bert tiny", Tolerance::rel_abs(1e-4, 1e-5),
            build: |device| BertConfig::tiny().init(device),
            run: |model, device| {
                let out = model.forward(Tensor::from_data(ids.clone(), device), Tensor::from_data(pad.clone(), device));
                Tensor::cat(vec![out.hidden.flatten::<2>(1, 2), out.pooled], 1)
            },
        );
    }
}
