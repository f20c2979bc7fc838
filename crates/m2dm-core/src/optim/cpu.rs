//! [`FusedAdam`]'s update on `NdArray<f32>`: the parameter and its two moments in place, in one pass.

use burn::backend::ndarray::NdArrayTensor;
use burn::optim::{AdamState, AdaptiveMomentumState, LearningRate};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorPrimitive};
use rayon::prelude::*;

use super::FusedAdam;
use crate::ops::cpu::{Array, Cpu, array, cast, is};

/// Elements per task of the parallel pass: large enough that splitting costs nothing, small enough that a
/// parameter of a few thousand elements still goes to both threads.
const CHUNK: usize = 4096;

/// What [`step`] gives back when it does not update: the tensor, the gradient and the state, as they came.
type Untouched<B, const D: usize> = (Tensor<B, D>, Tensor<B, D>, Option<AdamState<B, D>>);

/// The updated parameter and state, when `B` is `NdArray<f32>` and every tensor is a contiguous f32 array;
/// otherwise everything back untouched, for burn's `Adam`. The arrays are updated in place where this holds them
/// alone (a shared one is copied first, by its copy-on-write).
pub(super) fn step<B: Backend, const D: usize>(
    adam: &FusedAdam,
    lr: LearningRate,
    tensor: Tensor<B, D>,
    grad: Tensor<B, D>,
    state: Option<AdamState<B, D>>,
) -> Result<(Tensor<B, D>, AdamState<B, D>), Untouched<B, D>> {
    if !is::<B, Cpu>() || state.as_ref().is_some_and(|s| s.momentum.max_moment_2.is_some()) {
        return Err((tensor, grad, state));
    }
    let (time, moments) = match state {
        Some(s) => (s.momentum.time + 1, Some((s.momentum.moment_1, s.momentum.moment_2))),
        None => (1, None),
    };
    let first = moments.is_none();
    let mut tensors = vec![tensor, grad];
    tensors.extend(moments.into_iter().flat_map(|(m, v)| [m, v]));
    let primitives: Vec<NdArrayTensor> =
        tensors.into_iter().map(|t| cast(t.into_primitive().tensor()).expect("B is NdArray<f32>")).collect();
    let in_place = primitives.iter().all(|p| matches!(p, NdArrayTensor::F32(s) if s.view().is_standard_layout()));
    if !in_place {
        return Err(restore(primitives, time));
    }
    let mut arrays = primitives.into_iter().map(|p| array(p).expect("checked f32 above"));
    let (mut param, grad) = (arrays.next().expect("the parameter"), arrays.next().expect("the gradient"));
    let shape = param.raw_dim();
    let (mut m, mut v) = match (arrays.next(), arrays.next()) {
        (Some(m), Some(v)) => (m, v),
        _ => (Array::zeros(shape.clone()), Array::zeros(shape)),
    };
    update(adam, lr, time, &mut param, &grad, &mut m, &mut v, first);
    let state = AdamState::new(AdaptiveMomentumState::new(time, tensor_of(m), tensor_of(v)));
    Ok((tensor_of(param), state))
}

/// burn's Adam on one parameter, element by element, in burn's order of operations (`burn-optim` 0.21.0's
/// `adam.rs` and `decay.rs`):
///
/// - `g ← θ·λ + g` (weight decay λ);
/// - `m ← m·β₁ + g·(1 − β₁)` and `v ← v·β₂ + (g·g)·(1 − β₂)`, or without the first terms at the first step;
/// - `θ ← θ − ((m·c) / (√v + ε′))·lr`, with `c` and `ε′` of [`FusedAdam::corrections`].
#[allow(clippy::too_many_arguments)]
fn update(
    adam: &FusedAdam,
    lr: LearningRate,
    time: usize,
    param: &mut Array,
    grad: &Array,
    m: &mut Array,
    v: &mut Array,
    first: bool,
) {
    let (combined, epsilon) = adam.corrections(time);
    let (beta_1, beta_2, decay, lr) = (adam.beta_1, adam.beta_2, adam.weight_decay, lr as f32);
    let (factor_1, factor_2) = (1.0 - beta_1, 1.0 - beta_2);
    let grad = grad.as_slice().expect("standard layout");
    let param = param.as_slice_mut().expect("standard layout");
    let m = m.as_slice_mut().expect("standard layout");
    let v = v.as_slice_mut().expect("standard layout");
    param
        .par_chunks_mut(CHUNK)
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .zip(grad.par_chunks(CHUNK))
        .for_each(|(((param, m), v), grad)| {
            for (((p, m), v), &g) in param.iter_mut().zip(m).zip(v).zip(grad) {
                let g = match decay {
                    Some(decay) => *p * decay + g,
                    None => g,
                };
                if first {
                    *m = g * factor_1;
                    *v = (g * g) * factor_2;
                } else {
                    *m = *m * beta_1 + g * factor_1;
                    *v = *v * beta_2 + (g * g) * factor_2;
                }
                *p -= ((*m * combined) / (v.sqrt() + epsilon)) * lr;
            }
        });
}

fn tensor_of<B: Backend, const D: usize>(a: Array) -> Tensor<B, D> {
    let primitive = cast(NdArrayTensor::from(a)).expect("B is NdArray<f32>");
    Tensor::from_primitive(TensorPrimitive::Float(primitive))
}

/// The tensor, gradient and state of `primitives` (in [`step`]'s order), at step `time`, as they came.
fn restore<B: Backend, const D: usize>(primitives: Vec<NdArrayTensor>, time: usize) -> Untouched<B, D> {
    let mut tensors = primitives.into_iter().map(|p| {
        let primitive = cast(p).expect("B is NdArray<f32>");
        Tensor::<B, D>::from_primitive(TensorPrimitive::Float(primitive))
    });
    let (tensor, grad) = (tensors.next().expect("the parameter"), tensors.next().expect("the gradient"));
    let state = match (tensors.next(), tensors.next()) {
        (Some(m), Some(v)) => Some(AdamState::new(AdaptiveMomentumState::new(time - 1, m, v))),
        _ => None,
    };
    (tensor, grad, state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::optim::{AdamConfig, SimpleOptimizer};
    use burn::tensor::TensorData;

    fn tensor(values: &[f32], shape: [usize; 2]) -> Tensor<Cpu, 2> {
        Tensor::from_data(TensorData::new(values.to_vec(), shape), &Default::default())
    }

    fn values(t: Tensor<Cpu, 2>) -> Vec<f32> {
        t.into_data().to_vec::<f32>().expect("f32")
    }

    #[test]
    fn contiguous_tensors_are_updated_here_as_burn_would() {
        let adam = FusedAdam::new(Some(0.1));
        let burn = AdamConfig::new().with_weight_decay(Some(burn::optim::decay::WeightDecayConfig::new(0.1))).build();
        let param: Vec<f32> = (0..6).map(|i| i as f32 * 0.3 - 0.7).collect();
        let grad: Vec<f32> = (0..6).map(|i| 0.5 - i as f32 * 0.2).collect();
        let (mut ours, mut theirs) = (tensor(&param, [2, 3]), tensor(&param, [2, 3]));
        let (mut s_ours, mut s_theirs) = (None, None);
        for _ in 0..3 {
            let Ok((t, s)) = step(&adam, 0.01, ours, tensor(&grad, [2, 3]), s_ours) else {
                panic!("a contiguous f32 tensor on NdArray<f32> is updated in place");
            };
            (ours, s_ours) = (t, Some(s));
            let (t, s) = SimpleOptimizer::<Cpu>::step(&burn, 0.01, theirs, tensor(&grad, [2, 3]), s_theirs);
            (theirs, s_theirs) = (t, s);
        }
        assert_eq!(values(ours), values(theirs));
        assert_eq!(s_ours.expect("a state").momentum.time, 3);
    }

    #[test]
    fn a_transposed_tensor_goes_back_untouched() {
        let adam = FusedAdam::new(None);
        let param = tensor(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [3, 2]).transpose();
        let Err((t, g, state)) = step(&adam, 0.01, param.clone(), tensor(&[0.5; 6], [2, 3]), None) else {
            panic!("a strided tensor is burn's to update");
        };
        assert_eq!(values(t), values(param));
        assert_eq!(values(g), vec![0.5; 6]);
        assert!(state.is_none());
    }
}
