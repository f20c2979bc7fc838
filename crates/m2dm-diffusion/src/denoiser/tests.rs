//! Tests of the denoiser: shapes and normalisation, what the output depends on (and does not), gradients,
//! save/load, config validation.

use burn::backend::{Autodiff, NdArray};
use burn::module::Module;
use burn::record::{BinBytesRecorder, FullPrecisionSettings, Recorder};
use burn::tensor::{Bool, Int, Tensor, TensorData, Tolerance, backend::Backend};
use m2dm_text::{TextEncoder, TextFeatures, Vocabulary, WordEncoderConfig};

use super::{Denoiser, DenoiserConfig};
use crate::Error;

type TestBackend = NdArray<f32>;
type TestAutodiffBackend = Autodiff<TestBackend>;

const K: usize = 12;
const TEXT_DIM: usize = 16;

fn tiny<B: Backend>(device: &B::Device) -> Denoiser<B> {
    DenoiserConfig::tiny(K, TEXT_DIM).init(device)
}

/// Deterministic values in [-1, 1) (SplitMix64).
fn pseudo_random(len: usize, seed: u64) -> Vec<f32> {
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

/// Text features of `lengths.len()` captions padded to `len`: pseudo-random tokens (the padding filled with large
/// values, which must not matter), the padding mask, and the masked mean as pooled.
fn text<B: Backend>(lengths: &[usize], len: usize, seed: u64, device: &B::Device) -> TextFeatures<B> {
    let batch = lengths.len();
    let mut values = pseudo_random(batch * len * TEXT_DIM, seed);
    let mut padding = Vec::with_capacity(batch * len);
    for (b, &n) in lengths.iter().enumerate() {
        for p in 0..len {
            padding.push(p >= n);
            if p >= n {
                values[(b * len + p) * TEXT_DIM..][..TEXT_DIM].iter_mut().for_each(|v| *v = 50.0 * *v + 7.0);
            }
        }
    }
    let tokens = Tensor::<B, 3>::from_data(TensorData::new(values, [batch, len, TEXT_DIM]), device);
    let padding = Tensor::<B, 2, Bool>::from_data(TensorData::new(padding, [batch, len]), device);
    let pooled = tokens.clone().mean_dim(1).squeeze_dim::<2>(1);
    TextFeatures { tokens, padding, pooled }
}

fn ids<B: Backend>(rows: &[Vec<i64>], device: &B::Device) -> Tensor<B, 2, Int> {
    let n = rows[0].len();
    Tensor::from_data(TensorData::new(rows.concat(), [rows.len(), n]), device)
}

/// Token ids with every category present: codes, `[PAD]` (K) and `[MASK]` (K + 1).
fn x_t<B: Backend>(batch: usize, n: usize, device: &B::Device) -> Tensor<B, 2, Int> {
    let rows: Vec<Vec<i64>> =
        (0..batch).map(|b| (0..n).map(|i| ((i * 5 + b * 3) % (K + 2)) as i64).collect()).collect();
    ids(&rows, device)
}

fn steps<B: Backend>(t: &[i64], device: &B::Device) -> Tensor<B, 1, Int> {
    Tensor::from_data(TensorData::new(t.to_vec(), [t.len()]), device)
}

fn flags<B: Backend>(drop: &[bool], device: &B::Device) -> Tensor<B, 1, Bool> {
    Tensor::from_data(TensorData::new(drop.to_vec(), [drop.len()]), device)
}

fn floats<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().iter::<f32>().collect()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn output_is_log_probabilities_over_codes_and_pad() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    assert_eq!((model.num_codes(), model.max_tokens(), model.text_dim()), (K, 49, TEXT_DIM));
    for n in [1, 7, 49] {
        let out = model.forward(
            x_t(3, n, &device),
            steps(&[1, 50, 100], &device),
            &text(&[4, 2, 5], 5, 1, &device),
            flags(&[false, true, false], &device),
        );
        assert_eq!(out.dims(), [3, n, K + 1]);
        let logp = floats(out.clone());
        assert!(logp.iter().all(|v| v.is_finite() && *v <= 1e-6), "log-probabilities");
        let sums = floats(out.exp().sum_dim(2));
        assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-5), "{sums:?}");
    }
}

#[test]
fn output_depends_on_the_step() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let text = text(&[4, 3], 4, 2, &device);
    let run =
        |t: &[i64]| floats(model.forward(x_t(2, 9, &device), steps(t, &device), &text, flags(&[false; 2], &device)));
    let (a, b) = (run(&[1, 1]), run(&[60, 60]));
    assert!(max_diff(&a, &b) > 1e-5, "t = 1 vs 60: max |diff| {}", max_diff(&a, &b));
    assert_eq!(run(&[1, 1]), a, "deterministic at inference");
    // Row-wise: changing the second row's step leaves the first row alone.
    let c = run(&[1, 60]);
    let half = a.len() / 2;
    assert!(max_diff(&a[..half], &c[..half]) < 1e-6);
    assert!(max_diff(&b[half..], &c[half..]) < 1e-6);
}

#[test]
fn output_depends_on_the_tokens() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let text = text(&[4], 4, 3, &device);
    let run = |row: Vec<i64>| {
        floats(model.forward(ids(&[row], &device), steps(&[10], &device), &text, flags(&[false], &device)))
    };
    let masked = run(vec![K as i64 + 1; 6]);
    let mut one_known = vec![K as i64 + 1; 6];
    one_known[2] = 3;
    let changed = run(one_known);
    // Self-attention spreads the change to every position, not only the one changed.
    let per_position = K + 1;
    for p in 0..6 {
        let d = max_diff(&masked[p * per_position..][..per_position], &changed[p * per_position..][..per_position]);
        assert!(d > 1e-5, "position {p}: max |diff| {d}");
    }
}

/// Different texts give different outputs; with `drop_text` set the text is ignored: two different texts give
/// identical outputs, and the dropped output differs from both conditional ones.
#[test]
fn output_depends_on_the_text_unless_it_is_dropped() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let (a, b) = (text(&[4], 5, 4, &device), text(&[2], 5, 5, &device));
    let run = |text: &TextFeatures<TestBackend>, drop: bool| {
        floats(model.forward(x_t(1, 8, &device), steps(&[30], &device), text, flags(&[drop], &device)))
    };
    let (cond_a, cond_b) = (run(&a, false), run(&b, false));
    assert!(max_diff(&cond_a, &cond_b) > 1e-4, "text a vs b: {}", max_diff(&cond_a, &cond_b));
    let (null_a, null_b) = (run(&a, true), run(&b, true));
    assert_eq!(null_a, null_b, "dropped rows ignore the text");
    assert!(max_diff(&null_a, &cond_a) > 1e-4 && max_diff(&null_a, &cond_b) > 1e-4);

    // In a batch: row 0 dropped, row 1 conditional; each equals its own single-row run.
    let batch = TextFeatures {
        tokens: Tensor::cat(vec![b.tokens.clone(), a.tokens.clone()], 0),
        padding: Tensor::cat(vec![b.padding.clone(), a.padding.clone()], 0),
        pooled: Tensor::cat(vec![b.pooled.clone(), a.pooled.clone()], 0),
    };
    let out = floats(model.forward(
        x_t(2, 8, &device).narrow(0, 0, 1).repeat_dim(0, 2),
        steps(&[30, 30], &device),
        &batch,
        flags(&[true, false], &device),
    ));
    let half = out.len() / 2;
    assert!(max_diff(&out[..half], &null_a) < 1e-5, "dropped row in a batch");
    assert!(max_diff(&out[half..], &cond_a) < 1e-5, "conditional row in a batch");
}

/// Padding in the text is ignored: a caption alone equals the same caption padded in a batch with a longer one.
#[test]
fn text_padding_is_ignored() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let batch = text(&[6, 2], 6, 6, &device); // the second caption is padded from position 2 on
    let alone = TextFeatures {
        tokens: batch.tokens.clone().slice([1..2, 0..2]),
        padding: batch.padding.clone().slice([1..2, 0..2]),
        pooled: batch.pooled.clone().narrow(0, 1, 1),
    };
    let x = x_t(2, 10, &device);
    let both = model.forward(x.clone(), steps(&[40, 40], &device), &batch, flags(&[false, false], &device));
    let single = model.forward(x.narrow(0, 1, 1), steps(&[40], &device), &alone, flags(&[false], &device));
    both.narrow(0, 1, 1).into_data().assert_approx_eq::<f32>(&single.into_data(), Tolerance::absolute(1e-5));
}

/// The context split: `forward` is `forward_with_context(context(..))`, and the null context is the null token
/// followed by padding (or the text's own mask when not dropped).
#[test]
fn context_holds_the_null_token_for_dropped_rows() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let text = text(&[3, 1], 4, 7, &device);
    let drop = flags(&[true, false], &device);
    let context = model.context(&text, drop.clone());
    assert_eq!(context.tokens.dims(), [2, 4, 64]);
    let padding: Vec<bool> = context.padding.clone().into_data().iter::<bool>().collect();
    assert_eq!(padding, [false, true, true, true, false, true, true, true]);
    let tokens = floats(context.tokens.clone());
    assert_eq!(tokens[..64], floats(model.null_text.val())[..], "the null token");
    let x = x_t(2, 5, &device);
    let t = steps(&[3, 90], &device);
    let split = model.forward_with_context(x.clone(), t.clone(), &context);
    assert_eq!(floats(model.forward(x, t, &text, drop)), floats(split));

    // A text of no tokens still conditions dropped rows on the null token.
    let empty = TextFeatures {
        tokens: Tensor::<TestBackend, 3>::zeros([1, 0, TEXT_DIM], &device),
        padding: Tensor::<TestBackend, 2, Bool>::from_data(TensorData::new(Vec::<bool>::new(), [1, 0]), &device),
        pooled: Tensor::zeros([1, TEXT_DIM], &device),
    };
    let context = model.context(&empty, flags(&[true], &device));
    assert_eq!(context.tokens.dims(), [1, 1, 64]);
    let out = model.forward_with_context(x_t(1, 5, &device), steps(&[3], &device), &context);
    let dropped = model.forward(x_t(1, 5, &device), steps(&[3], &device), &row(&text, 0), flags(&[true], &device));
    out.into_data().assert_approx_eq::<f32>(&dropped.into_data(), Tolerance::absolute(1e-6));
}

fn row<B: Backend>(text: &TextFeatures<B>, r: usize) -> TextFeatures<B> {
    TextFeatures {
        tokens: text.tokens.clone().narrow(0, r, 1),
        padding: text.padding.clone().narrow(0, r, 1),
        pooled: text.pooled.clone().narrow(0, r, 1),
    }
}

#[test]
fn gradients_reach_embedding_text_projection_null_token_and_adaln() {
    let device = Default::default();
    let model = tiny::<TestAutodiffBackend>(&device);
    let text = text(&[4, 2], 4, 8, &device);
    let out = model.forward(x_t(2, 6, &device), steps(&[5, 70], &device), &text, flags(&[false, true], &device));
    // Negative log-likelihood of some targets.
    let targets = Tensor::<TestAutodiffBackend, 3, Int>::from_data(
        TensorData::new((0..12).map(|i| (i % (K + 1)) as i64).collect::<Vec<_>>(), [2, 6, 1]),
        &device,
    );
    let grads = out.gather(2, targets).neg().mean().backward();
    let nonzero = |name: &str, g: Option<Tensor<TestBackend, 2>>| {
        let g = floats(g.unwrap_or_else(|| panic!("{name}: no gradient")));
        assert!(g.iter().all(|v| v.is_finite()) && g.iter().any(|v| v.abs() > 0.0), "{name}: zero gradient");
    };
    nonzero("token embedding", model.token_embedding.weight.grad(&grads));
    nonzero("text projection", model.text_projection.weight.grad(&grads));
    for (i, block) in model.blocks.iter().enumerate() {
        nonzero(&format!("block {i} self AdaLN"), block.norm_self.modulation.weight.grad(&grads));
        nonzero(&format!("block {i} cross AdaLN"), block.norm_cross.modulation.weight.grad(&grads));
    }
    let null = floats(model.null_text.grad(&grads).expect("null token gradient"));
    assert!(null.iter().any(|v| v.abs() > 0.0), "the dropped row trains the null token");
    // Only ids present in x_t get embedding gradients; [MASK] (K + 1) is among them.
    let embedding = floats(model.token_embedding.weight.grad(&grads).expect("embedding gradient"));
    assert!(embedding[(K + 1) * 64..].iter().any(|v| v.abs() > 0.0));
}

/// Only the dropped rows' text is replaced: without a dropped row the null token gets no gradient.
#[test]
fn null_token_is_untouched_when_nothing_is_dropped() {
    let device = Default::default();
    let model = tiny::<TestAutodiffBackend>(&device);
    let text = text(&[4, 2], 4, 9, &device);
    let out = model.forward(x_t(2, 6, &device), steps(&[5, 70], &device), &text, flags(&[false, false], &device));
    let grads = out.sum().backward();
    let null = model.null_text.grad(&grads).map(floats).unwrap_or_default();
    assert!(null.iter().all(|&v| v == 0.0), "{null:?}");
}

#[test]
fn save_load_round_trip_gives_identical_outputs() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let text = text(&[4, 2], 4, 10, &device);
    let run = |m: &Denoiser<TestBackend>| {
        m.forward(x_t(2, 7, &device), steps(&[12, 99], &device), &text, flags(&[false, true], &device)).into_data()
    };
    let expected = run(&model); // the forward pass materialises every (lazy) parameter before recording
    let recorder = BinBytesRecorder::<FullPrecisionSettings>::default();
    let bytes = recorder.record(model.into_record(), ()).unwrap();
    let record = Recorder::<TestBackend>::load(&recorder, bytes, &device).unwrap();
    let restored = tiny::<TestBackend>(&device).load_record(record);
    assert_eq!(run(&restored), expected);
    let fresh = run(&tiny::<TestBackend>(&device));
    assert_ne!(fresh, expected, "a fresh model differs, so the round trip is what made them equal");
}

/// The denoiser conditions on what the built-in word encoder yields, and trains it jointly.
#[test]
fn conditions_on_the_word_encoder_and_trains_it() {
    let device = Default::default();
    let captions = ["a person walks forward", "someone waves the left hand"];
    let vocabulary = Vocabulary::build(captions, 1);
    let encoder = WordEncoderConfig::new(vocabulary.len())
        .with_dim(TEXT_DIM)
        .with_heads(2)
        .init::<TestAutodiffBackend>(vocabulary, &device);
    let model = tiny::<TestAutodiffBackend>(&device);
    let text = encoder.encode(&captions, &device).unwrap();
    let out = model.forward(x_t(2, 5, &device), steps(&[20, 20], &device), &text, flags(&[false, false], &device));
    let grads = out.slice([0..2, 0..5, 0..1]).sum().backward();
    let g = floats(encoder.embedding().weight.grad(&grads).expect("word embedding gradient"));
    let id = encoder.vocabulary().id("walks") as usize;
    assert!(g[id * TEXT_DIM..][..TEXT_DIM].iter().any(|v| v.abs() > 0.0));
}

#[test]
fn presets_have_the_papers_sizes() {
    let paper = DenoiserConfig::humanml3d(8192, 512);
    assert_eq!(
        (paper.layers, paper.heads, paper.dim, paper.ff_dim, paper.max_tokens, paper.dropout),
        (12, 8, 512, 2048, 49, 0.0)
    );
    assert!(paper.validate().is_ok());
    let tiny = DenoiserConfig::tiny(K, TEXT_DIM);
    assert_eq!((tiny.layers, tiny.heads, tiny.dim, tiny.ff_dim), (2, 4, 64, 128));
    let json = serde_json::to_string(&tiny).unwrap();
    assert_eq!(serde_json::from_str::<DenoiserConfig>(&json).unwrap(), tiny);
}

#[test]
fn bad_configs_are_errors_that_name_the_field() {
    let device = Default::default();
    let good = DenoiserConfig::tiny(K, TEXT_DIM);
    for (config, field) in [
        (DenoiserConfig { num_codes: 0, ..good.clone() }, "num_codes"),
        (DenoiserConfig { text_dim: 0, ..good.clone() }, "text_dim"),
        (good.clone().with_max_tokens(0), "max_tokens"),
        (good.clone().with_dim(63).with_heads(1), "dim"),
        (good.clone().with_dim(2).with_heads(1), "dim"),
        (good.clone().with_heads(3), "heads"),
        (good.clone().with_heads(0), "heads"),
        (good.clone().with_ff_dim(0), "ff_dim"),
        (good.clone().with_dropout(1.0), "dropout"),
        (good.clone().with_dropout(-0.1), "dropout"),
    ] {
        match config.try_init::<TestBackend>(&device) {
            Err(Error::Model(message)) => assert!(message.contains(&format!("`{field}`")), "{message}"),
            other => panic!("{field}: expected an error, got {other:?}"),
        }
    }
    let zero_layers = good.with_layers(0).try_init::<TestBackend>(&device).expect("no blocks is a valid model");
    let out = zero_layers.forward(
        x_t(1, 3, &device),
        steps(&[1], &device),
        &text(&[2], 2, 1, &device),
        flags(&[false], &device),
    );
    assert_eq!(out.dims(), [1, 3, K + 1]);
}

#[test]
#[should_panic(expected = "the model takes 1 to 49")]
fn too_many_tokens_panic_with_a_clear_message() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let _ =
        model.forward(x_t(1, 50, &device), steps(&[1], &device), &text(&[2], 2, 1, &device), flags(&[false], &device));
}

#[test]
fn the_context_holds_each_blocks_cross_keys() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let features = text(&[3, 1], 4, 9, &device);
    let context = model.context(&features, flags(&[false, true], &device));
    assert_eq!(context.cross.len(), model.blocks.len());
    for (block, cross) in model.blocks.iter().zip(&context.cross) {
        let fresh = block.cross_keys(context.tokens.clone());
        assert_eq!(cross.key.dims(), [2, 4, 4, 16]);
        assert_eq!(floats(cross.key.clone()), floats(fresh.key));
        assert_eq!(floats(cross.value.clone()), floats(fresh.value));
    }
}

/// A time conditioning computed for several steps at once gives, row by row, the output of each step computed
/// alone, for every item of a batch (the sampler's use); one of another batch size is refused.
#[test]
fn the_steps_conditioning_is_computed_once_and_read_by_row() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let context = model.context(&text(&[4, 2, 3], 4, 5, &device), flags(&[false, true, false], &device));
    let all = model.time(steps(&[100, 61, 7, 1], &device));
    assert_eq!((all.rows(), all.blocks.len()), (4, model.blocks.len()));
    for (index, t) in [100i64, 61, 7, 1].into_iter().enumerate() {
        let alone = model.forward_with_context(x_t(3, 9, &device), steps(&[t; 3], &device), &context);
        let row = model.forward_at(x_t(3, 9, &device), &all.row(index), &context);
        assert_eq!(floats(row), floats(alone), "step {t}");
    }
}

#[test]
#[should_panic(expected = "a time conditioning of 2 rows for 3 sequences")]
fn a_time_conditioning_for_another_batch_size_panics() {
    let device = Default::default();
    let model = tiny::<TestBackend>(&device);
    let context = model.context(&text(&[4, 2, 3], 4, 5, &device), flags(&[false; 3], &device));
    let _ = model.forward_at(x_t(3, 9, &device), &model.time(steps(&[5, 9], &device)), &context);
}
