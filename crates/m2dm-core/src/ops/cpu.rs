//! The kernels of [`super`] for `NdArray<f32>`, and their differentiation for `Autodiff<NdArray<f32>>`.
//!
//! Each entry takes the backend's float primitives and gives back the result, or the operands untouched when the
//! backend is another one (or a tensor is not f32), for the caller to hand to burn.

use std::any::{Any, TypeId};

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, binary, unary};
use burn::backend::autodiff::{Autodiff, NodeId};
use burn::backend::ndarray::{NdArray, NdArrayTensor};
use burn::tensor::backend::{Backend, BackendTypes};
use ndarray::parallel::prelude::*;
use ndarray::{ArcArray, Array3, ArrayView2, ArrayViewD, Axis, Ix2, IxDyn};

/// The CPU backend the kernels are for.
pub(crate) type Cpu = NdArray<f32>;
/// `Autodiff<NdArray<f32>>` with burn's default checkpointing (none), the training backend.
type Trained = Autodiff<Cpu, NoCheckpointing>;
/// The float primitive of [`Trained`]: burn-autodiff's tensor of [`Cpu`] primitives and a graph node.
type TrainedTensor = <Trained as BackendTypes>::FloatTensorPrimitive;
pub(crate) type Array = ArcArray<f32, IxDyn>;

/// `value` as a `U`, when `T` is `U`.
pub(crate) fn cast<T: 'static, U: 'static>(value: T) -> Result<U, T> {
    let mut slot = Some(value);
    match (&mut slot as &mut dyn Any).downcast_mut::<Option<U>>() {
        Some(same) => Ok(same.take().expect("the slot was filled above")),
        None => Err(slot.expect("the slot was not taken")),
    }
}

/// Whether `B` is `C`.
pub(crate) fn is<B: 'static, C: 'static>() -> bool {
    TypeId::of::<B>() == TypeId::of::<C>()
}

/// The f32 array of `tensor`, or `tensor` when it holds another element type.
pub(crate) fn array(tensor: NdArrayTensor) -> Result<Array, NdArrayTensor> {
    match tensor {
        NdArrayTensor::F32(storage) => Ok(storage.into_shared()),
        other => Err(other),
    }
}

fn both_f32(lhs: &NdArrayTensor, rhs: &NdArrayTensor) -> bool {
    matches!((lhs, rhs), (NdArrayTensor::F32(_), NdArrayTensor::F32(_)))
}

/// `lhs · rhs` on [`Cpu`] or [`Trained`]; the operands back otherwise. The batch dimensions are the same (checked
/// by the caller).
pub(super) fn matmul<B: Backend>(
    lhs: B::FloatTensorPrimitive,
    rhs: B::FloatTensorPrimitive,
) -> Result<B::FloatTensorPrimitive, (B::FloatTensorPrimitive, B::FloatTensorPrimitive)> {
    if is::<B, Cpu>() {
        let (lhs, rhs) = (cast::<_, NdArrayTensor>(lhs), cast::<_, NdArrayTensor>(rhs));
        if let (Ok(lhs), Ok(rhs)) = (lhs, rhs) {
            if both_f32(&lhs, &rhs) {
                return Ok(cast(product(lhs, rhs)).expect("B is NdArray<f32>"));
            }
            return Err((cast(lhs).expect("B is NdArray<f32>"), cast(rhs).expect("B is NdArray<f32>")));
        }
        unreachable!("NdArray's float primitive is NdArrayTensor");
    }
    if is::<B, Trained>() {
        let (lhs, rhs) = (cast::<_, TrainedTensor>(lhs), cast::<_, TrainedTensor>(rhs));
        if let (Ok(lhs), Ok(rhs)) = (lhs, rhs) {
            if both_f32(&lhs.primitive, &rhs.primitive) {
                return Ok(cast(tracked_product(lhs, rhs)).expect("B is Autodiff<NdArray<f32>>"));
            }
            return Err((cast(lhs).expect("B is Autodiff"), cast(rhs).expect("B is Autodiff")));
        }
        unreachable!("Autodiff's float primitive is AutodiffTensor");
    }
    Err((lhs, rhs))
}

/// The operands of [`frozen_affine`], handed back.
type AffineOperands<P> = (P, P, Option<P>);

/// `x · weight + bias` against the weight packed once in the open frozen scope, on [`Cpu`] (inference: not on
/// [`Trained`]); the operands back otherwise. The shapes fit (checked by the caller).
pub(super) fn frozen_affine<B: Backend>(
    x: B::FloatTensorPrimitive,
    weight: B::FloatTensorPrimitive,
    bias: Option<B::FloatTensorPrimitive>,
) -> Result<B::FloatTensorPrimitive, AffineOperands<B::FloatTensorPrimitive>> {
    if !is::<B, Cpu>() {
        return Err((x, weight, bias));
    }
    let back = |t: NdArrayTensor| cast::<_, B::FloatTensorPrimitive>(t).expect("B is NdArray<f32>");
    let (x, weight) = (
        cast::<_, NdArrayTensor>(x).expect("B is NdArray<f32>"),
        cast::<_, NdArrayTensor>(weight).expect("B is NdArray<f32>"),
    );
    let bias = bias.map(|b| cast::<_, NdArrayTensor>(b).expect("B is NdArray<f32>"));
    if !both_f32(&x, &weight) || bias.as_ref().is_some_and(|b| !matches!(b, NdArrayTensor::F32(_))) {
        return Err((back(x), back(weight), bias.map(back)));
    }
    let (Ok(x), Ok(weight)) = (array(x), array(weight)) else { unreachable!("both are f32 (checked above)") };
    let bias = bias.map(|b| match array(b) {
        Ok(b) => b,
        Err(_) => unreachable!("the bias is f32 (checked above)"),
    });
    // A layer's bias is one contiguous row, read in place (an iterator over a dynamic-rank array costs several
    // nanoseconds an element: a millisecond a sampling step).
    let bias = bias.as_ref().map(|b| match b.as_slice() {
        Some(values) => std::borrow::Cow::Borrowed(values),
        None => std::borrow::Cow::Owned(b.iter().copied().collect::<Vec<f32>>()),
    });
    let packed = super::frozen::packed(&weight);
    let x = x.view().into_dimensionality::<Ix2>().expect("x has two dimensions");
    let x = x.as_standard_layout(); // a view when it is (as a reshaped input is)
    let out = super::gemm::product(&x.view(), &packed, bias.as_deref());
    Ok(back(NdArrayTensor::from(out.into_dyn().into_shared())))
}

/// `tensor` in the shape `shape` (as many elements) on [`Cpu`] or [`Trained`]; `tensor` back otherwise.
pub(super) fn reshape<B: Backend>(
    tensor: B::FloatTensorPrimitive,
    shape: &[usize],
) -> Result<B::FloatTensorPrimitive, B::FloatTensorPrimitive> {
    if is::<B, Cpu>() {
        let tensor = cast::<_, NdArrayTensor>(tensor).expect("B is NdArray<f32>");
        return match array(tensor) {
            Ok(a) => Ok(cast(NdArrayTensor::from(reshaped(a, shape))).expect("B is NdArray<f32>")),
            Err(other) => Err(cast(other).expect("B is NdArray<f32>")),
        };
    }
    if is::<B, Trained>() {
        let tensor = cast::<_, TrainedTensor>(tensor).expect("B is Autodiff<NdArray<f32>>");
        if matches!(tensor.primitive, NdArrayTensor::F32(_)) {
            return Ok(cast(tracked_reshape(tensor, shape)).expect("B is Autodiff<NdArray<f32>>"));
        }
        return Err(cast(tensor).expect("B is Autodiff<NdArray<f32>>"));
    }
    Err(tensor)
}

/// GELU of `tensor` on [`Cpu`] in one parallel pass, in place when the buffer is not shared; `tensor` back on any
/// other backend (or element type). Each element is [`gelu_of`].
pub(super) fn gelu<B: Backend>(
    tensor: B::FloatTensorPrimitive,
) -> Result<B::FloatTensorPrimitive, B::FloatTensorPrimitive> {
    in_place::<B>(tensor, |values, _| {
        // Chunks long enough to share out, each a loop the compiler vectorises.
        rayon::slice::ParallelSliceMut::par_chunks_mut(values, 4096).for_each(|chunk| {
            chunk.iter_mut().for_each(|v| *v = gelu_of(*v));
        });
    })
}

/// `tensor` on [`Cpu`] as an owned standard-layout f32 array (no copy when its buffer is not shared and already in
/// standard layout), its values given to `f` with its shape; `tensor` back on any other backend or element type.
fn in_place<B: Backend>(
    tensor: B::FloatTensorPrimitive,
    f: impl FnOnce(&mut [f32], &[usize]),
) -> Result<B::FloatTensorPrimitive, B::FloatTensorPrimitive> {
    if !is::<B, Cpu>() {
        return Err(tensor);
    }
    let tensor = cast::<_, NdArrayTensor>(tensor).expect("B is NdArray<f32>");
    let a = match array(tensor) {
        Ok(a) => a,
        Err(other) => return Err(cast(other).expect("B is NdArray<f32>")),
    };
    let mut a = if a.is_standard_layout() { a.into_owned() } else { a.as_standard_layout().into_owned() };
    let shape = a.shape().to_vec();
    f(a.as_slice_mut().expect("a standard-layout array is one slice"), &shape);
    Ok(cast(NdArrayTensor::from(a.into_shared())).expect("B is NdArray<f32>"))
}

/// `x · (1 + erf(x / √2)) / 2` with [`erf_f32`]: within `1e-6 · max(1, |x|)` of the f64 erf's value.
#[inline(always)]
pub(crate) fn gelu_of(x: f32) -> f32 {
    (x * (erf_f32(x / std::f32::consts::SQRT_2) + 1.0)) / 2.0
}

/// erf in f32 arithmetic, branch-free so that loops over it vectorise: `z · P(z²) / Q(z²)` on `|z| < 4`, ±1 beyond
/// (where f32's erf is ±1 to half an ulp). `P` (degree 6) and `Q` (degree 4) are a near-minimax fit of our own,
/// `scripts/fit_erf.py`: 5.6e-8 in exact arithmetic, at most 3.7e-7 from the true erf in this f32 evaluation
/// (tested against libm's f64 erf). burn-ndarray's erf is libm's in f64, about ten times slower per element.
#[inline(always)]
pub(crate) fn erf_f32(z: f32) -> f32 {
    const P: [f32; 7] =
        [1.128_378_6, 0.213_844_5, 0.052_420_065, 0.004_288_866_7, 0.000_155_443_6, -1.990_163_4e-6, 1.922_303_4e-8];
    const Q: [f32; 5] = [1.0, 0.522_842_4, 0.120_758_09, 0.015_542_514, 0.001_097_047_5];
    let c = z.clamp(-4.0, 4.0);
    let u = c * c;
    let p = P.iter().rev().fold(0.0f32, |acc, &coefficient| acc * u + coefficient);
    let q = Q.iter().rev().fold(0.0f32, |acc, &coefficient| acc * u + coefficient);
    let inside = (c * p / q).clamp(-1.0, 1.0);
    if z.abs() >= 4.0 { 1.0f32.copysign(z) } else { inside }
}

/// [`in_place`], with `f` applied to each row of the last dimension in parallel, given the row's index (row-major
/// over the leading dimensions).
fn each_row<B: Backend>(
    tensor: B::FloatTensorPrimitive,
    f: impl Fn(usize, &mut [f32]) + Sync,
) -> Result<B::FloatTensorPrimitive, B::FloatTensorPrimitive> {
    in_place::<B>(tensor, |values, shape| {
        let width = shape.last().copied().unwrap_or(1).max(1);
        rayon::slice::ParallelSliceMut::par_chunks_mut(values, width)
            .enumerate()
            .for_each(|(row, values)| f(row, values));
    })
}

/// The f32 values of `tensor` on [`Cpu`], row-major; `None` on another backend or element type (the tensor is
/// dropped: callers pass a clone).
fn values<B: Backend>(tensor: B::FloatTensorPrimitive) -> Option<Vec<f32>> {
    let tensor = cast::<_, NdArrayTensor>(tensor).ok()?;
    let a = array(tensor).ok()?;
    Some(a.iter().copied().collect())
}

/// [`super::normalize`] on [`Cpu`]: each row of `x` `[batch, rows, dim]` normalised and scaled by row `b` (or the
/// one row) of `scale` and `shift` `[batch or 1, dim]`. The operands back on any other backend.
pub(super) fn normalize<B: Backend>(
    rows: usize,
    x: B::FloatTensorPrimitive,
    scale: B::FloatTensorPrimitive,
    shift: Option<B::FloatTensorPrimitive>,
    epsilon: f32,
) -> Result<B::FloatTensorPrimitive, AffineOperands<B::FloatTensorPrimitive>> {
    if !is::<B, Cpu>() {
        return Err((x, scale, shift));
    }
    // No shift is `Some(None)`; a shift that is not f32 is `None`, as a scale that is not.
    let shift_values = shift.clone().map_or(Some(None), |s| values::<B>(s).map(Some));
    let (Some(a), Some(b)) = (values::<B>(scale.clone()), shift_values) else {
        return Err((x, scale, shift));
    };
    each_row::<B>(x, |row, values| {
        let dim = values.len();
        // Row b of a [batch, dim] scale, or its one row.
        let at = if a.len() == dim { 0 } else { (row / rows) * dim };
        let (a, b) = (&a[at..at + dim], b.as_ref().map(|b| &b[at..at + dim]));
        let n = dim as f32;
        let mean = lane_sum(values, |v| v) / n;
        let var = lane_sum(values, |v| (v - mean) * (v - mean)) / n;
        let denominator = (var + epsilon).sqrt();
        match b {
            Some(b) => {
                for ((v, a), b) in values.iter_mut().zip(a).zip(b) {
                    *v = (*v - mean) / denominator * a + b;
                }
            }
            None => {
                for (v, a) in values.iter_mut().zip(a) {
                    *v = (*v - mean) / denominator * a;
                }
            }
        }
    })
    .map_err(|x| (x, scale, shift))
}

/// `Σ f(v)` over `values` in eight interleaved partial sums, added at the end: a loop the compiler vectorises (one
/// running f32 sum waits on each addition in turn).
#[inline(always)]
fn lane_sum(values: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut lanes = [0.0f32; 8];
    let chunks = values.chunks_exact(8);
    let rest: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += f(v);
        }
    }
    lanes.iter().sum::<f32>() + rest
}

/// [`super::softmax`] over the last dimension on [`Cpu`]; `x` back otherwise.
pub(super) fn softmax<B: Backend>(
    x: B::FloatTensorPrimitive,
) -> Result<B::FloatTensorPrimitive, B::FloatTensorPrimitive> {
    each_row::<B>(x, |_, values| {
        let max = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0f32;
        for v in values.iter_mut() {
            *v = (*v - max).exp();
            sum += *v;
        }
        let inverse = sum.recip();
        values.iter_mut().for_each(|v| *v *= inverse);
    })
}

/// [`super::log_softmax`] over the last dimension on [`Cpu`]; `x` back otherwise.
pub(super) fn log_softmax<B: Backend>(
    x: B::FloatTensorPrimitive,
) -> Result<B::FloatTensorPrimitive, B::FloatTensorPrimitive> {
    each_row::<B>(x, |_, values| {
        let max = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let log_sum = values.iter().map(|v| (v - max).exp()).sum::<f32>().ln();
        values.iter_mut().for_each(|v| *v = (*v - max) - log_sum);
    })
}

/// The product of two f32 tensors with the same batch dimensions.
fn product(lhs: NdArrayTensor, rhs: NdArrayTensor) -> NdArrayTensor {
    let (Ok(lhs), Ok(rhs)) = (array(lhs), array(rhs)) else {
        unreachable!("both operands are f32 (checked by the callers)");
    };
    NdArrayTensor::from(batched_product(&lhs.view(), &rhs.view()))
}

/// `a` `[..., m, k]` times `b` `[..., k, n]` (the same leading dimensions), `[..., m, n]`, each output matrix by
/// one GEMM that reads the operands' matrices where they are, with their strides. Batches run in parallel.
fn batched_product(a: &ArrayViewD<'_, f32>, b: &ArrayViewD<'_, f32>) -> Array {
    let d = a.ndim();
    let (m, n) = (a.shape()[d - 2], b.shape()[d - 1]);
    let leading = &a.shape()[..d - 2];
    let batches: usize = leading.iter().product();
    let mut out = Array3::<f32>::zeros((batches, m, n));
    if batches == 1 {
        let mut o = out.index_axis_mut(Axis(0), 0);
        ndarray::linalg::general_mat_mul(1.0, &matrix(a, 0), &matrix(b, 0), 0.0, &mut o);
    } else {
        out.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each(|(batch, mut o)| {
            ndarray::linalg::general_mat_mul(1.0, &matrix(a, batch), &matrix(b, batch), 0.0, &mut o);
        });
    }
    let mut shape = leading.to_vec();
    shape.extend([m, n]);
    out.into_shared().into_shape_with_order(IxDyn(&shape)).expect("the output holds batches × m × n elements")
}

/// The matrix (the last two axes) of `a` at the row-major index `batch` of its leading axes.
fn matrix<'a>(a: &ArrayViewD<'a, f32>, batch: usize) -> ArrayView2<'a, f32> {
    let leading = a.ndim() - 2;
    let mut index = vec![0; leading];
    let mut rest = batch;
    for axis in (0..leading).rev() {
        index[axis] = rest % a.shape()[axis];
        rest /= a.shape()[axis];
    }
    let mut view = a.clone();
    for i in index {
        view = view.index_axis_move(Axis(0), i);
    }
    view.into_dimensionality::<Ix2>().expect("two axes are left")
}

/// `a` with its last two axes swapped, a view of the same buffer.
fn transposed(tensor: NdArrayTensor) -> NdArrayTensor {
    let Ok(mut a) = array(tensor) else { unreachable!("the operands are f32") };
    let d = a.ndim();
    a.swap_axes(d - 2, d - 1);
    NdArrayTensor::from(a)
}

/// `a` in the shape `shape`: a standard-layout array keeps its buffer, any other is copied into standard layout.
fn reshaped(a: Array, shape: &[usize]) -> Array {
    let a = if a.is_standard_layout() { a } else { a.as_standard_layout().into_owned().into_shared() };
    a.into_shape_with_order(IxDyn(shape)).expect("the caller checked the number of elements")
}

/// The product as an operation of the graph: `d lhs = grad · rhsᵀ`, `d rhs = lhsᵀ · grad`, each a product of this
/// module over transposed views (burn's backward copies both transposes).
#[derive(Debug)]
struct Product;

impl Backward<Cpu, 2> for Product {
    type State = (Option<NodeId>, Option<NodeId>);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let (lhs, rhs) = ops.state;
        let lhs = lhs.map(|id| checkpointer.retrieve_node_output::<NdArrayTensor>(id));
        let rhs = rhs.map(|id| checkpointer.retrieve_node_output::<NdArrayTensor>(id));
        binary::<Cpu, _, _>(
            ops.parents,
            ops.node,
            grads,
            |grad| product(grad, transposed(rhs.expect("rhs is kept when lhs needs a gradient"))),
            |grad| product(transposed(lhs.expect("lhs is kept when rhs needs a gradient")), grad),
        );
    }
}

fn tracked_product(lhs: TrainedTensor, rhs: TrainedTensor) -> TrainedTensor {
    let (lhs_tracked, rhs_tracked) = (lhs.is_tracked(), rhs.is_tracked());
    match Product.prepare::<NoCheckpointing>([lhs.node.clone(), rhs.node.clone()]).compute_bound().stateful() {
        OpsKind::Tracked(mut prep) => {
            // Each operand is kept only for the other's gradient.
            let lhs_state = rhs_tracked.then(|| prep.checkpoint(&lhs));
            let rhs_state = lhs_tracked.then(|| prep.checkpoint(&rhs));
            prep.finish((lhs_state, rhs_state), product(lhs.primitive, rhs.primitive))
        }
        OpsKind::UnTracked(prep) => prep.finish(product(lhs.primitive, rhs.primitive)),
    }
}

/// The reshape as an operation of the graph: the gradient takes the input's shape back, without a copy.
#[derive(Debug)]
struct Reshape;

impl Backward<Cpu, 1> for Reshape {
    /// The input's shape.
    type State = Vec<usize>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let shape = ops.state;
        unary::<Cpu, _>(ops.parents, ops.node, grads, |grad| match array(grad) {
            Ok(a) => NdArrayTensor::from(reshaped(a, &shape)),
            Err(_) => unreachable!("the gradient of an f32 tensor is f32"),
        });
    }
}

fn tracked_reshape(tensor: TrainedTensor, shape: &[usize]) -> TrainedTensor {
    let Ok(a) = array(tensor.primitive.clone()) else { unreachable!("the caller checked f32") };
    let input_shape = a.shape().to_vec();
    let out = NdArrayTensor::from(reshaped(a, shape));
    match Reshape.prepare::<NoCheckpointing>([tensor.node.clone()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => prep.finish(input_shape, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The f32 erf of the one-pass GELU within 4e-7 of libm's f64 erf over [-6, 6] (every 1e-4), odd, ±1 from 4 on.
    #[test]
    fn the_f32_erf_is_within_four_tenths_of_a_millionth() {
        let mut worst = 0.0f64;
        for i in -60_000..=60_000 {
            let z = i as f32 * 1e-4;
            let (ours, exact) = (f64::from(erf_f32(z)), libm::erf(f64::from(z)));
            worst = worst.max((ours - exact).abs());
            assert_eq!(erf_f32(-z), -erf_f32(z), "erf is odd, at {z}");
            assert!(ours.abs() <= 1.0, "|erf({z})| = {ours} > 1");
        }
        assert!(worst <= 4e-7, "largest error {worst}");
        assert_eq!((erf_f32(4.0), erf_f32(-7.5), erf_f32(f32::INFINITY)), (1.0, -1.0, 1.0));
        assert!(erf_f32(f32::NAN).is_nan());
    }

    #[test]
    fn a_standard_layout_reshape_keeps_the_buffer_and_another_layout_is_copied_once() {
        let a: Array = ndarray::Array::from_shape_vec(IxDyn(&[4, 6]), (0..24).map(|i| i as f32).collect())
            .expect("24 elements")
            .into_shared();
        let r = reshaped(a.clone(), &[2, 3, 4]);
        assert_eq!(r.as_ptr(), a.as_ptr(), "a standard-layout reshape copied its buffer");
        assert_eq!(r.iter().copied().collect::<Vec<_>>(), a.iter().copied().collect::<Vec<_>>());

        let mut t = a.clone();
        t.swap_axes(0, 1);
        let r = reshaped(t.clone(), &[24]);
        assert_ne!(r.as_ptr(), a.as_ptr());
        assert_eq!(r.iter().copied().collect::<Vec<_>>(), t.iter().copied().collect::<Vec<_>>());
    }

    #[test]
    fn a_product_reads_transposed_operands_in_place() {
        // The kernel's GEMM is given the transposed view itself: its result is the product with the transpose.
        let a = ndarray::Array::from_shape_vec(IxDyn(&[2, 3]), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).expect("6");
        let mut at = a.clone().into_shared();
        at.swap_axes(0, 1); // [3, 2], not standard layout
        assert!(!at.is_standard_layout());
        let out = batched_product(&at.view(), &a.view()); // aᵀ a, [3, 3]
        let expected = [17.0, 22.0, 27.0, 22.0, 29.0, 36.0, 27.0, 36.0, 45.0];
        assert_eq!(out.shape(), &[3, 3]);
        assert_eq!(out.iter().copied().collect::<Vec<_>>(), expected);
    }

    #[test]
    fn the_backend_is_recognised_by_its_type() {
        assert!(is::<NdArray<f32>, Cpu>());
        assert!(is::<Autodiff<NdArray<f32>>, Trained>());
        assert!(!is::<NdArray<f64>, Cpu>());
        assert_eq!(cast::<u32, u32>(7), Ok(7));
        assert_eq!(cast::<u32, i32>(7), Err(7));
    }
}
