//! Tests of the VQ-VAE model: shapes, input errors, gradients, padding, ablation switches, save/load, overfitting.

use burn::backend::{Autodiff, NdArray};
use burn::module::{AutodiffModule, Module};
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::record::{BinBytesRecorder, FullPrecisionSettings, Recorder};
use burn::tensor::{Int, Tensor, TensorData, Tolerance, backend::Backend};

use crate::{CodebookUsage, Error, VqVae, VqVaeConfig, ids_from_tensor, ids_to_tensor};

type TestBackend = NdArray<f32>;
type TestAutodiffBackend = Autodiff<TestBackend>;

const DIM: usize = 24;

/// Deterministic values in [-1, 1) (SplitMix64), so tests need no RNG crate.
pub(crate) fn pseudo_random(len: usize, seed: u64) -> Vec<f32> {
    let mut state = seed;
    (0..len)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = state;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^= x >> 31;
            ((x >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Smooth motion-like features `[batch, frames, DIM]`: per item and channel a sinusoid of its own frequency,
/// phase and amplitude (periods of 16 to 64 frames), plus a slow drift.
fn smooth_features(batch: usize, frames: usize, seed: u64) -> Vec<f32> {
    let params = pseudo_random(batch * DIM * 4, seed);
    let mut values = Vec::with_capacity(batch * frames * DIM);
    for b in 0..batch {
        for t in 0..frames {
            for c in 0..DIM {
                let p = &params[(b * DIM + c) * 4..][..4];
                let omega = std::f32::consts::TAU / (40.0 + 24.0 * p[0]);
                let phase = std::f32::consts::PI * p[1];
                let amplitude = 0.8 + 0.4 * p[2];
                values.push(amplitude * (omega * t as f32 + phase).sin() + 0.3 * p[3] * t as f32 / frames as f32);
            }
        }
    }
    values
}

fn tensor<B: Backend>(values: Vec<f32>, shape: [usize; 3], device: &B::Device) -> Tensor<B, 3> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn tiny<B: Backend>(device: &B::Device) -> VqVae<B> {
    VqVaeConfig::tiny(DIM).init(device).expect("valid config")
}

fn ints<B: Backend>(t: Tensor<B, 2, Int>) -> Vec<i64> {
    t.into_data().iter::<i64>().collect()
}

fn floats<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().iter::<f32>().collect()
}

#[test]
fn downsampling_by_four_gives_16_and_49_tokens() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    assert_eq!((model.rate(), model.codebook_size(), model.feature_dim(), model.pad_id()), (4, 256, DIM, 256));
    for (frames, tokens) in [(64, 16), (196, 49)] {
        let x = tensor::<TestBackend>(smooth_features(2, frames, 1), [2, frames, DIM], &device);
        let out = model.forward(x, &[frames, frames - 8]).expect("valid input");
        assert_eq!(out.reconstruction.dims(), [2, frames, DIM]);
        assert_eq!(out.indices.dims(), [2, tokens]);
        assert_eq!(out.latents.dims(), [2, tokens, 8]);
        assert_eq!(out.token_lengths, vec![tokens, tokens - 2]);
        let ids = ints(out.indices);
        assert!(ids[..tokens].iter().all(|&id| (0..256).contains(&id)), "{ids:?}");
        assert!(ids[2 * tokens - 2..].iter().all(|&id| id == 256), "padding is marked with K: {ids:?}");
        assert!(out.losses.values().total.is_finite());
    }
}

#[test]
fn other_rates_give_their_token_counts() {
    let device = Default::default();
    for (rate, frames, lengths, tokens) in
        [(1, 12, [12, 5], [12, 5]), (6, 60, [60, 31], [10, 6]), (5, 40, [7, 40], [2, 8])]
    {
        let model = VqVaeConfig::tiny(DIM).with_down_rate(rate).init::<TestBackend>(&device).expect("valid");
        let x = tensor::<TestBackend>(smooth_features(2, frames, 2), [2, frames, DIM], &device);
        let out = model.forward(x.clone(), &lengths).expect("valid input");
        assert_eq!(out.reconstruction.dims(), [2, frames, DIM], "rate {rate}");
        assert_eq!(out.indices.dims(), [2, frames / rate], "rate {rate}");
        assert_eq!(out.token_lengths, tokens.to_vec(), "rate {rate}");
        let ids = model.encode_ids(x, &lengths).expect("valid input");
        assert_eq!(ids.iter().map(Vec::len).collect::<Vec<_>>(), tokens.to_vec());
    }
}

#[test]
fn bad_inputs_are_errors_that_name_the_problem() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let x = |frames: usize, dim: usize| tensor::<TestBackend>(vec![0.0; 2 * frames * dim], [2, frames, dim], &device);
    assert!(matches!(model.forward(x(64, DIM + 1), &[64, 64]), Err(Error::Shape { what: "features", .. })));
    assert!(matches!(
        model.forward(x(62, DIM), &[62, 62]),
        Err(Error::FramesNotMultipleOfRate { frames: 62, rate: 4 })
    ));
    assert!(matches!(model.forward(x(64, DIM), &[64]), Err(Error::LengthCount { count: 1, batch: 2, .. })));
    assert!(matches!(
        model.forward(x(64, DIM), &[64, 0]),
        Err(Error::LengthOutOfRange { item: 1, length: 0, max: 64, .. })
    ));
    assert!(matches!(model.encode(x(64, DIM), &[65, 64]), Err(Error::LengthOutOfRange { item: 0, length: 65, .. })));
    let empty = tensor::<TestBackend>(vec![], [0, 64, DIM], &device);
    assert!(matches!(model.forward(empty, &[]), Err(Error::Empty(_))));

    let (ids, lengths) = ids_to_tensor::<TestBackend>(&[vec![1, 2, 3], vec![256]], 256, &device).expect("ids");
    assert!(matches!(
        model.decode(ids.clone(), &lengths),
        Err(Error::InvalidId { id: 256, item: 1, position: 0, codebook_size: 256 })
    ));
    assert!(matches!(model.decode(ids, &[3, 4]), Err(Error::LengthOutOfRange { item: 1, length: 4, max: 3, .. })));
    assert!(matches!(model.decode_ids(&[vec![]], &device), Err(Error::Empty(_))));
    let codes = Tensor::<TestBackend, 3>::zeros([1, 4, 31], &device);
    assert!(matches!(model.decode_codes(codes, &[4]), Err(Error::Shape { what: "codes", .. })));
}

#[test]
fn ids_convert_to_tensors_and_back() {
    let device = Default::default();
    let ids = vec![vec![5, 0, 7], vec![3], vec![1, 2]];
    let (tensor, lengths) = ids_to_tensor::<TestBackend>(&ids, 99, &device).expect("ids");
    assert_eq!(tensor.dims(), [3, 3]);
    assert_eq!(lengths, vec![3, 1, 2]);
    assert_eq!(ints(tensor.clone()), vec![5, 0, 7, 3, 99, 99, 1, 2, 99]);
    assert_eq!(ids_from_tensor(tensor, &lengths).expect("valid"), ids);
    let negative = Tensor::<TestBackend, 2, Int>::from_data(TensorData::new(vec![1i64, -1], [1, 2]), &device);
    assert!(matches!(ids_from_tensor(negative, &[2]), Err(Error::NegativeId { id: -1, item: 0, position: 1 })));
}

/// `decode(encode(x))` is the forward pass's reconstruction, and `decode_ids` agrees.
#[test]
fn decode_of_encode_is_the_reconstruction() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let lengths = [64, 36];
    let x = tensor::<TestBackend>(smooth_features(2, 64, 3), [2, 64, DIM], &device);
    let out = model.forward(x.clone(), &lengths).expect("valid");
    let ids = model.encode(x, &lengths).expect("valid");
    assert_eq!(ints(ids.clone()), ints(out.indices.clone()));
    let decoded = model.decode(ids, &out.token_lengths).expect("valid ids");
    decoded.clone().into_data().assert_approx_eq::<f32>(&out.reconstruction.into_data(), Tolerance::absolute(1e-6));

    let (from_ids, frames) = model.decode_ids(&out_ids(&out.indices, &out.token_lengths), &device).expect("valid");
    assert_eq!(frames, vec![64, 36]);
    from_ids.into_data().assert_approx_eq::<f32>(&decoded.into_data(), Tolerance::absolute(1e-6));
}

fn out_ids<B: Backend>(indices: &Tensor<B, 2, Int>, lengths: &[usize]) -> Vec<Vec<usize>> {
    ids_from_tensor(indices.clone(), lengths).expect("valid")
}

/// What the padding holds changes nothing valid: outputs, ids, losses and gradients, even with NaN there.
#[test]
fn padding_content_changes_nothing_valid() {
    let device = Default::default();
    let model = tiny::<TestAutodiffBackend>(&device);
    let lengths = [64usize, 40];
    let clean = smooth_features(2, 64, 4);
    let with_pad = |fill: &dyn Fn(usize) -> f32| {
        let mut values = clean.clone();
        for (i, v) in values.iter_mut().enumerate().skip((64 + 40) * DIM) {
            *v = fill(i);
        }
        values
    };
    let noise = pseudo_random(2 * 64 * DIM, 9);
    let variants = [with_pad(&|_| 0.0), with_pad(&|i| 100.0 * noise[i]), with_pad(&|_| f32::NAN)];
    // Valid reconstruction, ids, the five losses, the encoder's input-weight gradient.
    type Observed = (Vec<f32>, Vec<i64>, Vec<f32>, Vec<f32>);
    let mut reference: Option<Observed> = None;
    for values in variants {
        let out = model.forward(tensor(values, [2, 64, DIM], &device), &lengths).expect("valid");
        let losses = floats(Tensor::cat(
            vec![
                out.losses.reconstruction.clone(),
                out.losses.codebook.clone(),
                out.losses.commitment.clone(),
                out.losses.orthogonal.clone(),
                out.losses.total.clone(),
            ],
            0,
        ));
        let grads = out.losses.total.backward();
        let grad = floats(model.encoder.input.weight.grad(&grads).expect("encoder gradient"));
        assert!(grad.iter().all(|g| g.is_finite()), "non-finite encoder gradient");
        let recon = floats(out.reconstruction.inner());
        assert!(recon[(64 + 40) * DIM..].iter().all(|&v| v == 0.0), "reconstruction is zero past the length");
        let current = (recon, ints(out.indices.inner()), losses, grad);
        match &reference {
            None => reference = Some(current),
            Some(r) => assert!(r == &current, "padding content changed a valid output, a loss or a gradient"),
        }
    }
}

/// A sequence padded into a longer batch gives (up to float summation order) what it gives alone.
#[test]
fn padding_is_equivalent_to_truncation() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let batch = smooth_features(2, 64, 5);
    let out = model.forward(tensor(batch.clone(), [2, 64, DIM], &device), &[64, 40]).expect("valid");
    let alone = tensor::<TestBackend>(batch[64 * DIM..(64 + 40) * DIM].to_vec(), [1, 40, DIM], &device);
    let single = model.forward(alone, &[40]).expect("valid");
    let padded = out.reconstruction.slice([1..2, 0..40, 0..DIM]);
    padded.into_data().assert_approx_eq::<f32>(&single.reconstruction.into_data(), Tolerance::absolute(1e-5));
    assert_eq!(ints(out.indices.slice([1..2, 0..10])), ints(single.indices));
}

/// The reconstruction loss reaches the encoder through the straight-through estimator, and not the codebook; the
/// codebook loss reaches the codebook and not the encoder; the commitment loss the encoder and not the codebook.
#[test]
fn gradients_follow_the_straight_through_path() {
    let device = Default::default();
    let model = tiny::<TestAutodiffBackend>(&device);
    let x = tensor(smooth_features(2, 64, 6), [2, 64, DIM], &device);
    let norm = |g: Option<Tensor<TestBackend, 2>>| g.map_or(0.0, |g| g.abs().sum().into_scalar());
    let run = |pick: &dyn Fn(&crate::VqLosses<TestAutodiffBackend>) -> Tensor<TestAutodiffBackend, 1>| {
        let out = model.forward(x.clone(), &[64, 48]).expect("valid");
        let grads = pick(&out.losses).backward();
        let encoder_in = norm(model.encoder.input.weight.grad(&grads));
        let encoder_out = norm(model.encoder.output.weight.grad(&grads));
        let codebook = norm(model.codebook.grad(&grads));
        (encoder_in, encoder_out, codebook)
    };
    let (encoder_in, encoder_out, codebook) = run(&|l| l.reconstruction.clone());
    assert!(encoder_in > 1e-6 && encoder_out > 1e-6, "no gradient to the encoder: {encoder_in} {encoder_out}");
    assert_eq!(codebook, 0.0, "the reconstruction loss must not reach the codebook");
    let (encoder_in, _, codebook) = run(&|l| l.codebook.clone());
    assert!(codebook > 1e-6, "the codebook loss must reach the codebook");
    assert_eq!(encoder_in, 0.0, "the codebook loss must not reach the encoder");
    let (encoder_in, _, codebook) = run(&|l| l.commitment.clone());
    assert!(encoder_in > 1e-6, "the commitment loss must reach the encoder");
    assert_eq!(codebook, 0.0, "the commitment loss must not reach the codebook");
}

/// The l2 switch: on the sphere the nearest code is the one of the same direction; without it, the nearest by
/// plain distance. A constructed case where they differ.
#[test]
fn l2_switch_changes_the_lookup() {
    let device = Default::default();
    let codes = Tensor::<TestBackend, 2>::from_data(TensorData::new(vec![3.0f32, 0.0, 0.6, 0.8], [2, 2]), &device);
    let z = Tensor::<TestBackend, 3>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 1, 2]), &device);
    let lookup = |l2: bool| {
        let model = VqVaeConfig::tiny(DIM)
            .with_codebook_size(2)
            .with_code_dim(2)
            .with_l2_normalize(l2)
            .init::<TestBackend>(&device)
            .expect("valid")
            .restart_codes(&[0, 1], codes.clone())
            .expect("two codes of width 2");
        let q = model.quantize(z.clone()).expect("same widths");
        (ints(q.ids), floats(q.codes), floats(q.latents), floats(model.code_vectors()))
    };
    // |z − c0|² = 4, |z − c1|² = 0.8; cos(z, c0) = 1, cos(z, c1) = 0.6.
    let (ids, codes_seen, latents, vectors) = lookup(true);
    assert_eq!(ids, vec![0]);
    assert_eq!(codes_seen, vec![1.0, 0.0], "the decoder receives the normalised code");
    assert_eq!(latents, vec![1.0, 0.0]);
    assert_eq!(vectors, vec![1.0, 0.0, 0.6, 0.8]);
    let (ids, codes_seen, _, vectors) = lookup(false);
    assert_eq!(ids, vec![1]);
    assert_eq!(codes_seen, vec![0.6, 0.8]);
    assert_eq!(vectors, vec![3.0, 0.0, 0.6, 0.8], "raw codes without l2");
}

/// The orthogonal switch: without it the total is exactly reconstruction + codebook + η·commitment, and the
/// codes no token uses get no gradient; with it, δ times the orthogonal term is added and every code gets one.
#[test]
fn orthogonal_switch_removes_the_term_from_the_total() {
    let device = Default::default();
    let x = smooth_features(2, 64, 7);
    for orthogonal in [false, true] {
        let config = VqVaeConfig::tiny(DIM).with_orthogonal_regularizer(orthogonal);
        let model = config.init::<TestAutodiffBackend>(&device).expect("valid");
        let out = model.forward(tensor(x.clone(), [2, 64, DIM], &device), &[64, 64]).expect("valid");
        let v = out.losses.values();
        let without = v.reconstruction + v.codebook + config.commitment_weight * v.commitment;
        let expected = if orthogonal { without + config.orthogonal_weight * v.orthogonal } else { without };
        assert!((v.total - expected).abs() < 1e-6, "orthogonal {orthogonal}: {v:?}");

        let used: Vec<usize> = out.ids().expect("ids").into_iter().flatten().collect();
        let usage = CodebookUsage::from_ids(used, 256).expect("ids");
        let unused = usage.counts().iter().position(|&c| c == 0).expect("32 tokens leave codes unused");
        let grads = out.losses.total.backward();
        let grad = model.codebook.grad(&grads).expect("the codebook loss reaches the codebook");
        let row = grad.slice(unused..unused + 1).abs().sum().into_scalar();
        assert_eq!(row > 0.0, orthogonal, "unused code {unused}: gradient {row}");
    }
}

#[test]
fn restart_replaces_exactly_the_given_codes() {
    let device = Default::default();
    let model = tiny::<TestAutodiffBackend>(&device);
    let d = model.code_dim();
    let before = floats(model.codebook().inner());
    let id = model.codebook.id;
    let vectors =
        Tensor::<TestAutodiffBackend, 2>::from_data(TensorData::new(pseudo_random(2 * d, 8), [2, d]), &device);
    let model = model.restart_codes(&[3, 200], vectors.clone()).expect("valid restart");
    assert_eq!(model.codebook.id, id, "the parameter keeps its id");
    assert!(model.codebook.val().is_require_grad());
    let after = floats(model.codebook().inner());
    for k in 0..256 {
        let row = &after[k * d..(k + 1) * d];
        match k {
            3 => assert_eq!(row, &floats(vectors.clone().inner())[..d]),
            200 => assert_eq!(row, &floats(vectors.clone().inner())[d..]),
            _ => assert_eq!(row, &before[k * d..(k + 1) * d]),
        }
    }
    assert!(matches!(
        model.clone().restart_codes(&[256], vectors.clone().slice(0..1)),
        Err(Error::IdOutOfRange { id: 256, .. })
    ));
    assert!(matches!(model.restart_codes(&[1], vectors), Err(Error::Shape { .. })));
}

/// A record saved to bytes and loaded into a freshly built model gives identical outputs.
#[test]
fn save_and_load_round_trip_gives_identical_outputs() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let x = tensor::<TestBackend>(smooth_features(2, 64, 10), [2, 64, DIM], &device);
    let lengths = [64, 52];
    // The first forward materialises the lazy parameters; recording before would record other weights.
    let out = model.forward(x.clone(), &lengths).expect("valid");
    let recorder = BinBytesRecorder::<FullPrecisionSettings>::default();
    let bytes: Vec<u8> = Recorder::<TestBackend>::record(&recorder, model.clone().into_record(), ()).expect("record");
    let json = serde_json::to_string(model.config()).expect("config to JSON");

    let config: VqVaeConfig = serde_json::from_str(&json).expect("config from JSON");
    let fresh = config.init::<TestBackend>(&device).expect("valid");
    let record = Recorder::<TestBackend>::load(&recorder, bytes, &device).expect("load record");
    let loaded = fresh.load_record(record);
    let again = loaded.forward(x, &lengths).expect("valid");
    assert_eq!(floats(again.reconstruction), floats(out.reconstruction));
    assert_eq!(ints(again.indices), ints(out.indices));
    assert_eq!(floats(loaded.codebook()), floats(model.codebook()));
}

/// The tiny model overfits 8 smooth clips (32 frames, some padded): the reconstruction error falls at least
/// tenfold. (Measured: 0.176 to below 0.0176 after 80 Adam steps at this learning rate, 0.006 after 100.)
#[test]
fn tiny_model_overfits_eight_clips() {
    // Other tests draw from the same global backend RNG in parallel, so the initial weights vary
    // from run to run: train until the error has fallen 10×, within a budget that a working
    // model meets from any initialisation (it takes 80–90 steps from seed 7 alone).
    const MAX_STEPS: usize = 300;
    const LR: f64 = 3e-3;
    let device = Default::default();
    TestAutodiffBackend::seed(&device, 7);
    let mut model = tiny::<TestAutodiffBackend>(&device);
    let lengths = [32, 32, 32, 32, 28, 24, 32, 20];
    let x = tensor::<TestAutodiffBackend>(smooth_features(8, 32, 11), [8, 32, DIM], &device);
    let error = |model: &VqVae<TestAutodiffBackend>| {
        let out = model.valid().forward(x.clone().inner(), &lengths).expect("valid");
        out.losses.reconstruction.into_scalar()
    };
    let initial = error(&model);
    let mut optimizer = AdamConfig::new().init();
    let mut last = initial;
    let mut steps = 0;
    while steps < MAX_STEPS && last * 10.0 > initial {
        for _ in 0..10 {
            let out = model.forward(x.clone(), &lengths).expect("valid");
            let grads = GradientsParams::from_grads(out.losses.total.backward(), &model);
            model = optimizer.step(LR, model, grads);
        }
        steps += 10;
        last = error(&model);
    }
    eprintln!("overfit: reconstruction {initial:.4} -> {last:.4} ({:.1}x) in {steps} steps", initial / last);
    assert!(last * 10.0 <= initial, "reconstruction error fell from {initial} to {last} only, in {steps} steps");
}

/// A trained VQ-VAE of [`tiny`] with statistics that are not the identity, so that a missing normalisation shows.
fn trained(device: &burn::tensor::Device<TestBackend>) -> crate::train::TrainedVq<TestBackend> {
    let stats = m2dm_core::normalize::MeanStd {
        mean: (0..DIM).map(|c| 0.1 * c as f32).collect(),
        std: (0..DIM).map(|c| 0.5 + 0.05 * c as f32).collect(),
    };
    crate::train::TrainedVq { config: crate::train::VqTrainConfig::tiny(), model: tiny(device), stats }
}

#[test]
fn trained_models_decode_and_reconstruct_whole_motions_in_data_units() {
    let device = Default::default();
    let vq = trained(&device);
    let lengths = [64, 36];
    let motions: Vec<m2dm_core::Features> = lengths
        .iter()
        .enumerate()
        .map(|(b, &n)| {
            let mut x = smooth_features(1, n, 10 + b as u64);
            vq.stats.denormalize(&mut x);
            m2dm_core::Features::new(DIM, x).unwrap()
        })
        .collect();
    let refs: Vec<&m2dm_core::Features> = motions.iter().collect();
    let out = vq.reconstruct_motions(&refs, &device).unwrap();
    assert_eq!(out.iter().map(m2dm_core::Features::frames).collect::<Vec<_>>(), lengths);

    // The same as the model's own forward pass on the normalised, padded batch, then cut and de-normalised.
    let mut x = vec![0f32; 2 * 64 * DIM];
    for (b, m) in motions.iter().enumerate() {
        let row = &mut x[b * 64 * DIM..][..m.data.len()];
        row.copy_from_slice(&m.data);
        vq.stats.normalize(row);
    }
    let forward = vq.model.forward(tensor::<TestBackend>(x, [2, 64, DIM], &device), &lengths).unwrap();
    let expected = floats(forward.reconstruction);
    for (b, m) in out.iter().enumerate() {
        let mut want = expected[b * 64 * DIM..][..lengths[b] * DIM].to_vec();
        vq.stats.denormalize(&mut want);
        assert_eq!(m.data, want, "motion {b}");
    }

    // Decoding the tokens of the forward pass gives the same motions.
    let ids = out_ids(&forward.indices, &forward.token_lengths);
    let decoded = vq.decode_motions(&ids, &device).unwrap();
    for (d, r) in decoded.iter().zip(&out) {
        assert_eq!(d.frames(), r.frames());
        assert!(d.data.iter().zip(&r.data).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    // One motion through `train::reconstruct` drops the frames that make no whole token (alone, not in a batch
    // of two: the same up to float rounding).
    let mut long = motions[1].data.clone();
    long.extend_from_slice(&motions[1].data[..3 * DIM]);
    let one = crate::train::reconstruct(&vq, &m2dm_core::Features::new(DIM, long).unwrap(), &device).unwrap();
    assert_eq!(one.frames(), 36);
    assert!(one.data.iter().zip(&out[1].data).all(|(a, b)| (a - b).abs() < 1e-5));

    // A length that is not a multiple of the rate, or another width, is an error naming the shape.
    let odd = m2dm_core::Features::new(DIM, vec![0.0; 37 * DIM]).unwrap();
    let e = vq.reconstruct_motions(&[&odd], &device).unwrap_err();
    assert!(matches!(e, Error::Shape { ref got, .. } if got == &vec![37, DIM]), "{e}");
    let wide = m2dm_core::Features::new(DIM + 1, vec![0.0; 36 * (DIM + 1)]).unwrap();
    assert!(vq.reconstruct_motions(&[&wide], &device).is_err());
}
