//! Matrix products and reshapes that do not copy their operands on the CPU backend.
//!
//! burn-ndarray 0.21.0 copies a tensor's whole buffer on every reshape: a standard-layout array is reshaped into a
//! borrowed view, which is then copied into a new array (upstream burn fixed that after 0.21, in PR #5067). Its
//! `matmul` reshapes both operands to `[batches, rows, cols]` first, so every product copied its weight, and a
//! transposed operand twice; the backward passes of products and linear layers transpose their operands. Profiles of
//! the paper-size denoiser's training step put a quarter of its time in those copies.
//!
//! [`matmul`] and [`reshape`] are `Tensor::matmul` and `Tensor::reshape`, with the same results and gradients.
//! With the `ndarray` feature (on by default), on `NdArray<f32>` and `Autodiff<NdArray<f32>>` they run this
//! module's kernels instead of the backend's: a product reads each operand's matrices in place, with their own
//! strides (a transposed operand is a view), and a reshape of a standard-layout tensor keeps its buffer. On every
//! other backend, and for products whose batch dimensions broadcast, they are burn's own operations.
//!
//! The backend is recognised by its type, at run time: the model code stays generic over `B: Backend`, as burn's
//! API has no way to specialise a generic function for one backend.
//!
//! [`affine`] is a linear layer's `x · W + b`. While a [`frozen_weights`] guard lives (the sampler holds one over
//! its reverse steps, where the same weights meet 25–100 times), it packs each weight once for a product of our own
//! on `NdArray<f32>` and reuses the packing (`ops/gemm.rs`): matrixmultiply packs the weight again on every call, on one
//! thread, and that was a fifth of a sampling step.

#[cfg(feature = "ndarray")]
pub(crate) mod cpu;
#[cfg(feature = "ndarray")]
mod frozen;
#[cfg(feature = "ndarray")]
mod gemm;

use std::marker::PhantomData;

use burn::tensor::{Tensor, backend::Backend};

/// Declares that no weight changes on this thread while the guard lives, so that [`affine`] may pack each weight it
/// meets once and keep the packing until the guard (the outermost, as guards nest) is dropped.
///
/// A weight is recognised by its buffer, which the packing holds on to, so a weight written to meanwhile becomes a
/// new buffer (ndarray copies shared arrays on write) and is packed afresh: the guard can change how fast, not what,
/// [`affine`] computes, to float rounding. The packed copies cost as much memory as the weights they come from. On
/// backends other than `NdArray<f32>` the guard does nothing.
#[must_use = "the weights are frozen only while the guard lives"]
pub fn frozen_weights() -> FrozenWeights {
    #[cfg(feature = "ndarray")]
    frozen::enter(None);
    FrozenWeights { _thread: PhantomData }
}

/// Packed weights kept from one frozen scope to the next: whoever keeps a model loaded to sample from it again (a
/// [`Generator`](https://docs.rs/m2dm-pipeline), a server) holds one beside it and opens its scopes with
/// [`freeze`](Self::freeze), so that only the first sampling call packs the weights and the later ones reuse the
/// packing. It holds the packed copies (as much memory as the weights packed: about 300 MB for the paper's model,
/// every weight a sampling call multiplies by) and the weights' buffers until it is dropped or
/// [`clear`](Self::clear)ed.
///
/// Clones share the packing; it may be used from any thread. It holds nothing on backends other than
/// `NdArray<f32>`.
#[derive(Clone, Default)]
pub struct PackedWeights {
    #[cfg(feature = "ndarray")]
    store: frozen::Store,
}

impl PackedWeights {
    /// An empty store.
    pub fn new() -> Self {
        Self::default()
    }

    /// [`frozen_weights`], with the packings kept in (and taken from) this store rather than dropped with the
    /// guard.
    #[must_use = "the weights are frozen only while the guard lives"]
    pub fn freeze(&self) -> FrozenWeights {
        #[cfg(feature = "ndarray")]
        frozen::enter(Some(std::sync::Arc::clone(&self.store)));
        FrozenWeights { _thread: PhantomData }
    }

    /// How many weights it holds packed.
    pub fn len(&self) -> usize {
        #[cfg(feature = "ndarray")]
        return frozen::lock(&self.store).len();
        #[cfg(not(feature = "ndarray"))]
        0
    }

    /// Whether it holds no packed weight.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Drops the packed weights (a model's weights were replaced, or memory is wanted back).
    pub fn clear(&self) {
        #[cfg(feature = "ndarray")]
        frozen::lock(&self.store).clear();
    }
}

impl std::fmt::Debug for PackedWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedWeights").field("packed", &self.len()).finish()
    }
}

/// The guard of [`frozen_weights`] and [`PackedWeights::freeze`]; not `Send`, as the scope it holds open is its
/// thread's.
#[derive(Debug)]
pub struct FrozenWeights {
    _thread: PhantomData<*const ()>,
}

impl Drop for FrozenWeights {
    fn drop(&mut self) {
        #[cfg(feature = "ndarray")]
        frozen::leave();
    }
}

/// Whether `B` is the CPU backend of this module's kernels, `NdArray<f32>` (without autodiff): where a caller may
/// rather read a tensor's values on the host and loop over them in parallel than run a chain of the backend's
/// elementwise operations, which burn-ndarray runs on one thread. Always `false` without the `ndarray` feature.
pub fn on_cpu<B: Backend>() -> bool {
    #[cfg(feature = "ndarray")]
    return cpu::is::<B, cpu::Cpu>();
    #[cfg(not(feature = "ndarray"))]
    false
}

/// GELU, `x · (1 + erf(x / √2)) / 2`, as [`crate::nn::gelu`] writes it out in burn's operations. On `NdArray<f32>`
/// (without autodiff: inference) it is one parallel, vectorised pass over the elements with an f32 erf of our own
/// (at most 3.7e-7 from the exact erf, so within `1e-6 · max(1, |x|)` of burn's values); burn runs the five
/// operations one after another on one thread, erf in f64. Elsewhere it is those operations.
pub fn gelu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    #[cfg(feature = "ndarray")]
    let x = match cpu::gelu::<B>(primitive(x)) {
        Ok(out) => return tensor(out),
        Err(x) => tensor(x),
    };
    (x.clone() * x.div_scalar(std::f32::consts::SQRT_2).erf().add_scalar(1.0)).div_scalar(2.0)
}

/// `(x − mean) / √(var + ε) · scale + shift` over the last dimension of `x` `[batch, rows, dim]` (mean and biased
/// variance of each row), with `scale` and `shift` `[batch, dim]` (row `b` for batch item `b`) or `[1, dim]`: a layer
/// norm, or an adaptive one whose scale and shift come from a conditioning vector.
///
/// On `NdArray<f32>` (without autodiff) one parallel pass per row; elsewhere burn's operations (`var_mean_bias`, then
/// elementwise), whose values the pass gives to float rounding.
///
/// # Panics
///
/// When `scale` or `shift` is not `[batch or 1, dim]`.
pub fn normalize<B: Backend>(
    x: Tensor<B, 3>,
    scale: Tensor<B, 2>,
    shift: Option<Tensor<B, 2>>,
    epsilon: f64,
) -> Tensor<B, 3> {
    let [batch, _, dim] = x.dims();
    for (name, t) in [("scale", Some(&scale)), ("shift", shift.as_ref())] {
        if let Some(t) = t {
            let [r, d] = t.dims();
            assert!(d == dim && (r == batch || r == 1), "normalize: {name} is {:?} for x {:?}", t.dims(), x.dims());
        }
    }
    #[cfg(feature = "ndarray")]
    let (x, scale, shift) =
        match cpu::normalize::<B>(x.dims()[1], primitive(x), primitive(scale), shift.map(primitive), epsilon as f32) {
            Ok(out) => return tensor(out),
            Err((x, scale, shift)) => (tensor(x), tensor::<B, 2>(scale), shift.map(tensor::<B, 2>)),
        };
    let (var, mean) = x.clone().var_mean_bias(2); // [batch, rows, 1] each
    let normed = (x - mean) / var.add_scalar(epsilon).sqrt();
    let scaled = normed * scale.unsqueeze_dim::<3>(1);
    match shift {
        Some(shift) => scaled + shift.unsqueeze_dim::<3>(1),
        None => scaled,
    }
}

/// Softmax over the last dimension, `exp(x − max) · (1 / Σ exp(x − max))`, with the maximum detached (burn's
/// `softmax` divides by the sum, which costs more in the backward pass). On
/// `NdArray<f32>` (without autodiff) one parallel pass per row; elsewhere burn's operations.
pub fn softmax<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    #[cfg(feature = "ndarray")]
    let x = match cpu::softmax::<B>(primitive(x)) {
        Ok(out) => return tensor(out),
        Err(x) => tensor(x),
    };
    let exp = (x.clone() - x.detach().max_dim(D - 1)).exp();
    exp.clone() * exp.sum_dim(D - 1).recip()
}

/// burn's [`log_softmax`](burn::tensor::activation::log_softmax) over the last dimension. On `NdArray<f32>`
/// (without autodiff) one parallel pass per row, `(x − max) − ln Σ exp(x − max)`, burn's values to float rounding;
/// elsewhere burn's.
pub fn log_softmax<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    #[cfg(feature = "ndarray")]
    let x = match cpu::log_softmax::<B>(primitive(x)) {
        Ok(out) => return tensor(out),
        Err(x) => tensor(x),
    };
    burn::tensor::activation::log_softmax(x, D - 1)
}

/// `x · weight + bias`, for `x` `[rows, in]`, `weight` `[in, out]` and `bias` `[out]`: a linear layer.
///
/// Inside a [`frozen_weights`] scope on `NdArray<f32>`, the product runs against the weight packed once, with the
/// bias added as each tile is written; elsewhere it is [`matmul`] and a broadcast sum.
///
/// # Panics
///
/// When the shapes disagree, as `Tensor::matmul` does.
pub fn affine<B: Backend>(x: Tensor<B, 2>, weight: Tensor<B, 2>, bias: Option<Tensor<B, 1>>) -> Tensor<B, 2> {
    #[cfg(feature = "ndarray")]
    let (x, weight, bias) = {
        let ([_, inner], [w_in, w_out]) = (x.dims(), weight.dims());
        let bias_fits = bias.as_ref().is_none_or(|b| b.dims() == [w_out]);
        if inner == w_in && bias_fits && frozen::active() {
            match cpu::frozen_affine::<B>(primitive(x), primitive(weight), bias.map(primitive)) {
                Ok(out) => return tensor(out),
                Err((x, weight, bias)) => (tensor(x), tensor(weight), bias.map(tensor)),
            }
        } else {
            (x, weight, bias)
        }
    };
    let y = matmul(x, weight);
    match bias {
        Some(bias) => y + bias.unsqueeze::<2>(),
        None => y,
    }
}

/// `lhs.matmul(rhs)`: the product of the matrices in the last two dimensions of `lhs` `[..., m, k]` and `rhs`
/// `[..., k, n]`, batched over the leading dimensions, `[..., m, n]`.
///
/// On the CPU backend the operands are not copied when their batch dimensions are the same (a broadcast product
/// is burn's, which copies). burn's shape errors are kept: a mismatched product panics as `Tensor::matmul` does.
pub fn matmul<B: Backend, const D: usize>(lhs: Tensor<B, D>, rhs: Tensor<B, D>) -> Tensor<B, D> {
    #[cfg(feature = "ndarray")]
    let (lhs, rhs) = {
        let (l, r) = (lhs.dims(), rhs.dims());
        if D >= 2 && l[..D - 2] == r[..D - 2] && l[D - 1] == r[D - 2] {
            match cpu::matmul::<B>(primitive(lhs), primitive(rhs)) {
                Ok(out) => return tensor(out),
                Err((lhs, rhs)) => (tensor(lhs), tensor(rhs)),
            }
        } else {
            (lhs, rhs)
        }
    };
    lhs.matmul(rhs)
}

/// `tensor.reshape(shape)`: the same elements in row-major order, in the shape `shape`.
///
/// On the CPU backend a standard-layout tensor keeps its buffer (the result shares it, and is copied when it is
/// written to while shared); any other layout is copied once into standard layout.
///
/// # Panics
///
/// When `shape` does not hold as many elements as `tensor`, as `Tensor::reshape` does.
pub fn reshape<B: Backend, const D1: usize, const D2: usize>(
    tensor_: Tensor<B, D1>,
    shape: [usize; D2],
) -> Tensor<B, D2> {
    #[cfg(feature = "ndarray")]
    let tensor_ = {
        let elements: usize = tensor_.dims().iter().product();
        if elements == shape.iter().product::<usize>() {
            match cpu::reshape::<B>(primitive(tensor_), &shape) {
                Ok(out) => return tensor(out),
                Err(t) => tensor(t),
            }
        } else {
            tensor_
        }
    };
    tensor_.reshape(shape)
}

#[cfg(feature = "ndarray")]
fn primitive<B: Backend, const D: usize>(t: Tensor<B, D>) -> B::FloatTensorPrimitive {
    t.into_primitive().tensor()
}

#[cfg(feature = "ndarray")]
fn tensor<B: Backend, const D: usize>(p: B::FloatTensorPrimitive) -> Tensor<B, D> {
    Tensor::from_primitive(burn::tensor::TensorPrimitive::Float(p))
}

#[cfg(test)]
mod tests {
    //! The products against a plain loop, for every layout, are in `tests/ops.rs`; these check the gradients.
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::tensor::Distribution;
    use burn::tensor::backend::AutodiffBackend;

    type Cpu = NdArray<f32>;
    type Trained = Autodiff<Cpu>;
    type Grads = <Trained as AutodiffBackend>::Gradients;

    fn values<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
        t.into_data().to_vec::<f32>().expect("f32")
    }

    fn assert_close(ours: &[f32], expected: &[f32], tolerance: f32) {
        assert_eq!(ours.len(), expected.len());
        for (i, (a, b)) in ours.iter().zip(expected).enumerate() {
            assert!((a - b).abs() <= tolerance, "element {i}: {a} vs {b}");
        }
    }

    fn random<B: Backend, const D: usize>(shape: [usize; D]) -> Tensor<B, D> {
        Tensor::random(shape, Distribution::Normal(0.0, 1.0), &Default::default())
    }

    /// A linear layer over flattened rows and a batched product with a transposed operand, as attention has them,
    /// through these functions and through burn's: the same values and the same gradients for every input.
    #[test]
    fn products_and_reshapes_have_burns_values_and_gradients() {
        let x = random::<Trained, 3>([3, 4, 6]).require_grad();
        let w = random::<Trained, 2>([6, 5]).require_grad();
        let v = random::<Trained, 4>([3, 2, 4, 5]).require_grad();

        let run = |ours: bool| -> (Vec<f32>, Grads) {
            let (x, w, v) = (x.clone(), w.clone(), v.clone());
            let (z, loss) = if ours {
                let y = reshape(matmul(reshape(x, [12, 6]), w), [3, 2, 2, 5]);
                let z = matmul(y, v.transpose()); // [3, 2, 2, 4]
                (z.clone(), z.sin().sum())
            } else {
                let y = x.reshape([12, 6]).matmul(w).reshape([3, 2, 2, 5]);
                let z = y.matmul(v.transpose());
                (z.clone(), z.sin().sum())
            };
            (values(z), loss.backward())
        };
        let ((z_ours, g_ours), (z_burn, g_burn)) = (run(true), run(false));
        assert_eq!(z_ours, z_burn);
        assert_close(&values(x.grad(&g_ours).expect("x")), &values(x.grad(&g_burn).expect("x")), 1e-5);
        assert_close(&values(w.grad(&g_ours).expect("w")), &values(w.grad(&g_burn).expect("w")), 1e-5);
        assert_close(&values(v.grad(&g_ours).expect("v")), &values(v.grad(&g_burn).expect("v")), 1e-5);
    }

    /// Only the operand that needs a gradient gets one; a product of constants is not tracked.
    #[test]
    fn a_gradient_goes_only_where_it_is_wanted() {
        let x = random::<Trained, 2>([2, 3]).require_grad();
        let c = random::<Trained, 2>([3, 2]);
        let grads = matmul(x.clone(), c.clone()).sum().backward();
        // d/dx Σ (x c) = 1 cᵀ: every row of the gradient is the row sums of c.
        let sums: Vec<f32> = values(c.clone().sum_dim(1));
        let expected: Vec<f32> = (0..2).flat_map(|_| sums.iter().copied()).collect();
        assert_close(&values(x.grad(&grads).expect("x")), &expected, 1e-6);
        assert!(c.grad(&grads).is_none());
        let constant = matmul(c.clone().detach(), c.transpose().detach());
        assert!(!constant.is_require_grad());
    }

    /// Inside a frozen scope a linear layer's product runs against the weight packed once: the values of the
    /// unfrozen product to float rounding, one packing per weight however often it is used, none after the scope.
    #[test]
    #[cfg(feature = "ndarray")]
    fn a_frozen_weight_is_packed_once_and_gives_the_same_products() {
        let (x, w, b) = (random::<Cpu, 2>([49, 40]), random::<Cpu, 2>([40, 37]), random::<Cpu, 1>([37]));
        let plain = values(affine(x.clone(), w.clone(), Some(b.clone())));
        let plain_no_bias = values(affine(x.clone(), w.clone(), None));
        assert_eq!(frozen::len(), 0);
        {
            let _outer = frozen_weights();
            let first = values(affine(x.clone(), w.clone(), Some(b.clone())));
            {
                let _inner = frozen_weights();
                assert_close(&values(affine(x.clone(), w.clone(), None)), &plain_no_bias, 1e-4);
            }
            assert_eq!(frozen::len(), 1, "the inner guard dropped the outer scope's packing");
            assert_close(&first, &plain, 1e-4);
            assert_ne!(first, values(affine(x.clone(), w.clone().mul_scalar(2.0), Some(b.clone()))));
            assert_eq!(frozen::len(), 2, "a new weight is packed afresh");
        }
        assert_eq!(frozen::len(), 0, "the packings outlived the scope");
        assert_eq!(values(affine(x, w, Some(b))), plain);
    }

    /// A store keeps its packings from one scope to the next, on any thread, and serves the plain scopes opened
    /// inside its own (the sampler's, inside a `Generator`'s); the thread's own cache is not used meanwhile.
    #[test]
    #[cfg(feature = "ndarray")]
    fn a_store_keeps_the_packing_between_scopes() {
        let (x, w, b) = (random::<Cpu, 2>([49, 40]), random::<Cpu, 2>([40, 37]), random::<Cpu, 1>([37]));
        let plain = values(affine(x.clone(), w.clone(), Some(b.clone())));
        let store = PackedWeights::new();
        assert!(store.is_empty());
        for _call in 0..2 {
            let _scope = store.freeze();
            let _sampler = frozen_weights();
            assert_close(&values(affine(x.clone(), w.clone(), Some(b.clone()))), &plain, 1e-4);
            assert_eq!((store.len(), frozen::len()), (1, 0));
        }
        assert_eq!(store.len(), 1, "the packing went with the scope");
        let shared = store.clone();
        let (x2, w2) = (x.clone(), w.clone());
        let other_thread = std::thread::spawn(move || {
            let _scope = shared.freeze();
            values(affine(x2, w2, None))
        });
        assert_close(&other_thread.join().expect("no panic"), &values(affine(x.clone(), w.clone(), None)), 1e-4);
        assert_eq!(store.len(), 1, "the other thread packed the same weight again");
        {
            let _plain = frozen_weights();
            let _ = affine(x.clone(), w.clone().mul_scalar(3.0), None);
            assert_eq!((store.len(), frozen::len()), (1, 1), "a plain scope used the store");
        }
        store.clear();
        assert!(store.is_empty());
    }

    /// A weight written to inside the scope is a new buffer, packed again: the products follow the new values.
    #[test]
    fn a_weight_changed_inside_the_scope_is_not_served_stale() {
        let x = random::<Cpu, 2>([5, 8]);
        let mut w = random::<Cpu, 2>([8, 3]);
        let _frozen = frozen_weights();
        let before = values(affine(x.clone(), w.clone(), None));
        w = w.add_scalar(1.0);
        let after = values(affine(x.clone(), w.clone(), None));
        let expected = values(matmul(x, w));
        assert_ne!(before, after);
        assert_close(&after, &expected, 1e-4);
    }

    /// The one-pass GELU gives burn's chain of operations within `1e-6 · max(1, |x|)`, for a buffer it owns, one
    /// still shared with its input (which must keep its values) and a transposed view; ±0, huge values and f32's
    /// extremes exactly; NaN stays NaN.
    #[test]
    #[cfg(feature = "ndarray")]
    fn the_one_pass_gelu_is_burns_chain_to_float_rounding() {
        let chain = |x: Tensor<Cpu, 2>| {
            (x.clone() * x.div_scalar(std::f32::consts::SQRT_2).erf().add_scalar(1.0)).div_scalar(2.0)
        };
        let one_pass = |x: Tensor<Cpu, 2>| -> Tensor<Cpu, 2> {
            let Ok(out) = cpu::gelu::<Cpu>(primitive(x)) else { panic!("the kernel takes NdArray<f32>") };
            tensor(out)
        };
        let close = |ours: &[f32], expected: &[f32], what: &str| {
            for (i, (a, b)) in ours.iter().zip(expected).enumerate() {
                assert!(a == b || (a - b).abs() <= 1e-6 * b.abs().max(1.0), "{what}, element {i}: {a} vs {b}");
            }
        };
        let mut v: Vec<f32> = (0..8192).map(|i| (i as f32 - 4096.0) * 0.003_1).collect();
        v.extend([0.0, -0.0, 1e-30, -1e-30, 5.65, -5.65, 5.66, -5.66, 30.0, -30.0, 1e6, -1e6, f32::MAX, f32::MIN]);
        let shape = [v.len() / 2, 2];
        let x = Tensor::<Cpu, 2>::from_data(burn::tensor::TensorData::new(v.clone(), shape), &Default::default());
        let expected = values(chain(x.clone()));
        close(&values(one_pass(x.clone().add_scalar(0.0))), &expected, "owned buffer");
        close(&values(one_pass(x.clone())), &expected, "shared buffer");
        assert_eq!(values(x.clone()), v, "the shared input was written to");
        close(&values(one_pass(x.clone().transpose())), &values(chain(x.clone().transpose())), "transposed view");
        close(&values(gelu(x.clone())), &expected, "ops::gelu");
        let ours = values(one_pass(x));
        let n = v.len();
        assert_eq!(ours[n - 14..n - 12], [0.0, -0.0]);
        // x · (1 + 1) overflows at f32::MAX, as in burn's chain.
        assert_eq!(ours[n - 6..], [30.0, -0.0, 1e6, -0.0, f32::INFINITY, -0.0]);
        assert!(values(one_pass(random::<Cpu, 2>([3, 3]).mul_scalar(f32::NAN)))[0].is_nan());
    }

    /// The row kernels against burn's operations on the same inputs, through the public functions and called
    /// directly (so that a fallback to burn's would not pass unnoticed): per-batch and shared scales, with and
    /// without a shift, a transposed input, rows far from zero.
    #[test]
    #[cfg(feature = "ndarray")]
    fn the_row_kernels_give_burns_values() {
        let x = random::<Cpu, 3>([2, 5, 24]).mul_scalar(3.0).add_scalar(40.0);
        let chain_norm = |x: Tensor<Cpu, 3>, scale: Tensor<Cpu, 2>, shift: Option<Tensor<Cpu, 2>>| {
            let (var, mean) = x.clone().var_mean_bias(2);
            let y = (x - mean) / var.add_scalar(1e-5).sqrt() * scale.unsqueeze_dim::<3>(1);
            match shift {
                Some(shift) => y + shift.unsqueeze_dim::<3>(1),
                None => y,
            }
        };
        for (scale, shift) in [
            (random::<Cpu, 2>([2, 24]), Some(random::<Cpu, 2>([2, 24]))),
            (random::<Cpu, 2>([1, 24]), Some(random::<Cpu, 2>([1, 24]))),
            (random::<Cpu, 2>([2, 24]), None),
        ] {
            let expected = values(chain_norm(x.clone(), scale.clone(), shift.clone()));
            assert_close(&values(normalize(x.clone(), scale.clone(), shift.clone(), 1e-5)), &expected, 2e-5);
            let Ok(direct) =
                cpu::normalize::<Cpu>(5, primitive(x.clone()), primitive(scale), shift.map(primitive), 1e-5)
            else {
                panic!("the kernel takes NdArray<f32>")
            };
            assert_close(&values(tensor::<Cpu, 3>(direct)), &expected, 2e-5);
        }

        let scores = random::<Cpu, 4>([2, 3, 7, 9]).mul_scalar(4.0);
        let chain_softmax = |x: Tensor<Cpu, 4>| {
            let exp = (x.clone() - x.max_dim(3)).exp();
            exp.clone() * exp.sum_dim(3).recip()
        };
        for x in [scores.clone(), scores.clone().swap_dims(2, 3)] {
            let expected = values(chain_softmax(x.clone()));
            assert_close(&values(softmax(x.clone())), &expected, 1e-6);
            let Ok(direct) = cpu::softmax::<Cpu>(primitive(x.clone())) else { panic!("the kernel takes NdArray<f32>") };
            assert_close(&values(tensor::<Cpu, 4>(direct)), &expected, 1e-6);
            let expected = values(burn::tensor::activation::log_softmax(x.clone(), 3));
            assert_close(&values(log_softmax(x.clone())), &expected, 1e-5);
            let Ok(direct) = cpu::log_softmax::<Cpu>(primitive(x)) else { panic!("the kernel takes NdArray<f32>") };
            assert_close(&values(tensor::<Cpu, 4>(direct)), &expected, 1e-5);
        }
    }

    #[test]
    #[should_panic(expected = "normalize: scale")]
    fn a_scale_of_the_wrong_shape_panics() {
        let _ = normalize(random::<Cpu, 3>([2, 3, 4]), random::<Cpu, 2>([3, 4]), None, 1e-5);
    }

    #[test]
    #[should_panic(expected = "inner dimension of matmul")]
    fn a_mismatched_product_panics_as_burns_does() {
        let _ = matmul(random::<Cpu, 2>([2, 3]), random::<Cpu, 2>([4, 2]));
    }
}
