//! Layer applications that suit burn 0.21's CPU backend better than the layers' own `forward`: the same functions
//! of the same records, in fewer and larger tensor operations.
//!
//! - [`linear`]: burn's `Linear::forward` on a `[batch, tokens, in]` input runs a batched matmul against the weight
//!   broadcast to `[1, in, out]`, and its weight gradient is one `[in, out]` product per batch item, summed
//!   afterwards. Flattening the leading dimensions first makes each of the three products one GEMM.
//! - [`attention_heads`] and [`attend`]: `MultiHeadAttention::forward` with its projections as one GEMM each and
//!   the key and value heads passed in, so that a caller can compute them once for many queries.
//! - [`gelu`]: written out, with the exact gradient.
//! - [`transformer_encoder`]: burn's `TransformerEncoder::forward` through the three above.
//!
//! Their products and reshapes are [`crate::ops`]'s, which do not copy their operands on the CPU backend.
//!
//! Each gives the layer's function (up to the order of floating-point sums), and its gradients; the tests compare
//! them with burn's layers. Checkpoints are unaffected: these read the layers' records as they are.

use burn::nn::Linear;
use burn::nn::activation::Activation;
use burn::nn::attention::MultiHeadAttention;
use burn::nn::transformer::{TransformerEncoder, TransformerEncoderLayer};
use burn::tensor::activation::quiet_softmax;
use burn::tensor::{Bool, Tensor, backend::Backend};

use crate::ops;

/// `layer` applied to the last dimension of `x` with the leading dimensions flattened into one.
///
/// # Shapes
///
/// - `x`: `[d_1, ..., d_{D-1}, in]`
/// - output: `[d_1, ..., d_{D-1}, out]`
pub fn linear<B: Backend, const D: usize>(layer: &Linear<B>, x: Tensor<B, D>) -> Tensor<B, D> {
    let dims = x.dims();
    let rows: usize = dims[..D - 1].iter().product();
    let y = ops::affine(ops::reshape(x, [rows, dims[D - 1]]), layer.weight.val(), layer.bias.as_ref().map(|b| b.val()));
    let mut out = dims;
    out[D - 1] = y.dims()[1];
    ops::reshape(y, out)
}

/// The projection `layer` (one of `attention`'s `query`, `key`, `value`) of `x` `[batch, len, dim]` split into the
/// heads of `attention`, `[batch, heads, len, d_k]` (burn's `MultiHeadAttention::attention_linear`, with one GEMM
/// over the flattened batch).
pub fn attention_heads<B: Backend>(
    attention: &MultiHeadAttention<B>,
    layer: &Linear<B>,
    x: Tensor<B, 3>,
) -> Tensor<B, 4> {
    let [batch, len, _] = x.dims();
    ops::reshape(linear(layer, x), [batch, len, attention.n_heads, attention.d_k]).swap_dims(1, 2)
}

/// burn's `MultiHeadAttention::forward` (its `context` output) for the query `query` `[batch, N, dim]` and the
/// key and value heads `[batch, heads, L, d_k]` of [`attention_heads`], with the optional padding mask `[batch, L]`
/// (`true` at padding): scaled dot products, dropout, the mask filled with the layer's `min_float`, softmax, and the
/// output projection.
///
/// The same function, in fewer copies on ndarray: the projections are one GEMM each over the flattened batch, the
/// scale `1/√d_k` goes to the query or to the scores, whichever is smaller (the same numbers when `d_k` is a power
/// of 4, as 16 and 64), and the softmax multiplies by the reciprocal of its sum.
pub fn attend<B: Backend>(
    attention: &MultiHeadAttention<B>,
    query: Tensor<B, 3>,
    key: Tensor<B, 4>,
    value: Tensor<B, 4>,
    mask_pad: Option<Tensor<B, 2, Bool>>,
) -> Tensor<B, 3> {
    let [batch, len, dim] = query.dims();
    let keys = key.dims()[2];
    let scale = (attention.d_k as f32).sqrt();
    let query = attention_heads(attention, &attention.query, query);
    let scores = if attention.d_k < keys {
        ops::matmul(query.div_scalar(scale), key.transpose())
    } else {
        ops::matmul(query, key.transpose()).div_scalar(scale)
    };
    let mut scores = attention.dropout.forward(scores); // [batch, heads, N, L]
    if let Some(mask) = mask_pad {
        let [mask_batch, keys] = mask.dims();
        scores = scores.mask_fill(mask.reshape([mask_batch, 1, 1, keys]), attention.min_float);
    }
    let weights = if attention.quiet_softmax { quiet_softmax(scores, 3) } else { ops::softmax(scores) };
    let context = ops::reshape(ops::matmul(weights, value).swap_dims(1, 2), [batch, len, dim]);
    linear(&attention.output, context)
}

/// GELU, `x · (1 + erf(x / √2)) / 2`: burn's [`gelu`](burn::tensor::activation::gelu) written out in the same
/// operations, so its forward is the same and its gradient is autodiff's through `erf`, which is exact (burn's own
/// backward differentiates the tanh approximation instead) and cheaper on ndarray. Without autodiff on the CPU
/// backend it is [`ops::gelu`]'s one parallel pass, with burn's values to within `1e-6 · max(1, |x|)`.
pub fn gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    ops::gelu(x)
}

/// burn's [`TransformerEncoder::forward`] of `x` `[batch, len, d_model]` with the padding mask `mask_pad`
/// `[batch, len]` (`true` at padding) and no attention mask, layer by layer as [`transformer_encoder_layer`].
pub fn transformer_encoder<B: Backend>(
    encoder: &TransformerEncoder<B>,
    x: Tensor<B, 3>,
    mask_pad: Option<Tensor<B, 2, Bool>>,
) -> Tensor<B, 3> {
    encoder.layers.iter().fold(x, |x, layer| transformer_encoder_layer(layer, x, mask_pad.clone()))
}

/// burn's [`TransformerEncoderLayer::forward`] (pre- or post-norm, as the layer says), with its attention through
/// [`attend`], its feed-forward linears through [`linear`] and an exact GELU through [`gelu`] (any other activation
/// is the layer's own).
pub fn transformer_encoder_layer<B: Backend>(
    layer: &TransformerEncoderLayer<B>,
    x: Tensor<B, 3>,
    mask_pad: Option<Tensor<B, 2, Bool>>,
) -> Tensor<B, 3> {
    let attention = &layer.mha;
    let h = if layer.norm_first { layer.norm_2.forward(x.clone()) } else { x.clone() };
    let key = attention_heads(attention, &attention.key, h.clone());
    let value = attention_heads(attention, &attention.value, h.clone());
    let mut x = x + layer.dropout.forward(attend(attention, h, key, value, mask_pad));
    let h = if layer.norm_first {
        layer.norm_1.forward(x.clone())
    } else {
        x = layer.norm_1.forward(x);
        x.clone()
    };
    let ff = &layer.pwff;
    let inner = linear(&ff.linear_inner, h);
    let inner = match &ff.activation {
        Activation::Gelu(g) if !g.approximate => gelu(inner),
        other => other.forward(inner),
    };
    let x = x + layer.dropout.forward(linear(&ff.linear_outer, ff.dropout.forward(inner)));
    if layer.norm_first { x } else { layer.norm_2.forward(x) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::nn::LinearConfig;
    use burn::nn::attention::{MhaInput, MultiHeadAttentionConfig};
    use burn::nn::transformer::{TransformerEncoderConfig, TransformerEncoderInput};
    use burn::tensor::backend::AutodiffBackend;
    use burn::tensor::{Distribution, TensorData, Tolerance};

    type B = Autodiff<NdArray<f32>>;

    fn close<const D: usize>(ours: Tensor<B, D>, theirs: Tensor<B, D>, tolerance: f32) {
        ours.into_data().assert_approx_eq::<f32>(&theirs.into_data(), Tolerance::absolute(tolerance));
    }

    fn grad<const D: usize>(x: &Tensor<B, D>, grads: &<B as AutodiffBackend>::Gradients) -> Tensor<NdArray<f32>, D> {
        x.grad(grads).expect("a gradient")
    }

    /// `[batch, len]` padding, `true` from `lengths[b]` on.
    fn padding(lengths: &[usize], len: usize) -> Tensor<B, 2, Bool> {
        let flags: Vec<bool> = lengths.iter().flat_map(|&l| (0..len).map(move |i| i >= l)).collect();
        Tensor::from_data(TensorData::new(flags, [lengths.len(), len]), &Default::default())
    }

    #[test]
    fn flattened_linear_gives_the_layers_outputs_and_gradients() {
        let device = Default::default();
        let layer = LinearConfig::new(6, 5).init::<B>(&device);
        let x = Tensor::<B, 3>::random([3, 4, 6], Distribution::Normal(0.0, 1.0), &device).require_grad();

        let ours = linear(&layer, x.clone());
        let theirs = layer.forward(x.clone());
        assert_eq!(ours.dims(), [3, 4, 5]);
        close(ours.clone(), theirs.clone(), 1e-6);

        let g_ours = ours.sin().sum().backward();
        let g_theirs = theirs.sin().sum().backward();
        let w = |g: &<B as AutodiffBackend>::Gradients| layer.weight.grad(g).expect("a gradient");
        w(&g_ours).into_data().assert_approx_eq::<f32>(&w(&g_theirs).into_data(), Tolerance::absolute(1e-5));
        grad(&x, &g_ours)
            .into_data()
            .assert_approx_eq::<f32>(&grad(&x, &g_theirs).into_data(), Tolerance::absolute(1e-5));
    }

    #[test]
    fn attention_with_flattened_projections_and_given_heads_is_burns_attention() {
        let device = Default::default();
        let attention = MultiHeadAttentionConfig::new(16, 4).with_dropout(0.0).init::<B>(&device);
        let x = Tensor::<B, 3>::random([3, 7, 16], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let text = Tensor::<B, 3>::random([3, 5, 16], Distribution::Normal(0.0, 1.0), &device);
        let padding = padding(&[5, 2, 1], 5);

        let key = attention_heads(&attention, &attention.key, x.clone());
        let value = attention_heads(&attention, &attention.value, x.clone());
        let ours = attend(&attention, x.clone(), key, value, None);
        let theirs = attention.forward(MhaInput::self_attn(x.clone())).context;
        close(ours.clone(), theirs.clone(), 1e-5);
        // The gradients agree too (to the input and to the projections).
        let (g_ours, g_theirs) = (ours.sin().sum().backward(), theirs.sin().sum().backward());
        grad(&x, &g_ours)
            .into_data()
            .assert_approx_eq::<f32>(&grad(&x, &g_theirs).into_data(), Tolerance::absolute(1e-5));
        let weight = |g| attention.query.weight.grad(g).expect("a gradient").into_data();
        weight(&g_ours).assert_approx_eq::<f32>(&weight(&g_theirs), Tolerance::absolute(1e-5));

        // Cross-attention to padded text, with the key and value heads computed once.
        let key = attention_heads(&attention, &attention.key, text.clone());
        let value = attention_heads(&attention, &attention.value, text.clone());
        let ours = attend(&attention, x.clone(), key, value, Some(padding.clone()));
        let theirs = attention.forward(MhaInput::new(x, text.clone(), text).mask_pad(padding)).context;
        close(ours, theirs, 1e-5);
    }

    /// erf by its Maclaurin series (|x| < 3 here, where 60 terms are exact to f64 rounding).
    fn erf(x: f64) -> f64 {
        let (mut term, mut sum) = (x, x);
        for n in 1..60 {
            term *= -x * x / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    #[test]
    fn gelu_is_burns_gelu_with_the_exact_gradient() {
        use burn::tensor::activation;
        let device = Default::default();
        let values: Vec<f32> = (0..64).map(|i| -2.9 + 5.8 * (i as f32) / 63.0).collect();
        let x = Tensor::<B, 1>::from_data(TensorData::new(values.clone(), [64]), &device).require_grad();
        let floats = |t: Tensor<B, 1>| t.into_data().to_vec::<f32>().expect("f32");
        assert_eq!(floats(gelu(x.clone())), floats(activation::gelu(x.clone())));
        let grads = gelu(x.clone()).sum().backward();
        let grad = grad(&x, &grads).into_data().to_vec::<f32>().expect("f32");
        for (&v, &g) in values.iter().zip(&grad) {
            // d/dx x·Φ(x) = Φ(x) + x·φ(x).
            let v = f64::from(v);
            let pdf = (-v * v / 2.0).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let cdf = 0.5 * (1.0 + erf(v / std::f64::consts::SQRT_2));
            assert!((f64::from(g) - (cdf + v * pdf)).abs() < 1e-5, "x = {v}: {g} vs {}", cdf + v * pdf);
        }
    }

    /// Outputs and gradients of the encoder and of its first layer's weights, for pre- and post-norm layers with a
    /// padding mask, against `TransformerEncoder::forward`. The gradients of burn's GELU are of its tanh
    /// approximation, so they agree to about 1e-3 only; with ReLU they agree exactly.
    #[test]
    fn transformer_encoder_is_burns_encoder() {
        use burn::nn::activation::ActivationConfig;
        let device = Default::default();
        for (norm_first, activation, grad_tolerance) in [
            (true, ActivationConfig::Gelu, 5e-3),
            (false, ActivationConfig::Gelu, 5e-3),
            (true, ActivationConfig::Relu, 1e-5),
        ] {
            let encoder = TransformerEncoderConfig::new(16, 32, 4, 2)
                .with_norm_first(norm_first)
                .with_dropout(0.0)
                .with_activation(activation)
                .init::<B>(&device);
            let x = Tensor::<B, 3>::random([3, 6, 16], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let mask = padding(&[6, 4, 1], 6);
            let ours = transformer_encoder(&encoder, x.clone(), Some(mask.clone()));
            let theirs = encoder.forward(TransformerEncoderInput::new(x.clone()).mask_pad(mask));
            assert_eq!(ours.dims(), [3, 6, 16]);
            close(ours.clone(), theirs.clone(), 1e-5);

            let (g_ours, g_theirs) = (ours.sin().sum().backward(), theirs.sin().sum().backward());
            let tol = Tolerance::absolute(grad_tolerance);
            grad(&x, &g_ours).into_data().assert_approx_eq::<f32>(&grad(&x, &g_theirs).into_data(), tol);
            let layer = &encoder.layers[0];
            for weight in [&layer.pwff.linear_inner.weight, &layer.mha.value.weight] {
                let w = |g| weight.grad(g).expect("a gradient").into_data();
                w(&g_ours).assert_approx_eq::<f32>(&w(&g_theirs), tol);
            }
        }
    }
}
