//! Adam in one pass over each parameter on the CPU backend.
//!
//! burn's `Adam` updates a parameter in about a dozen tensor operations (the two moments, their bias corrections,
//! the square root, the division, the step), each a pass over the whole tensor into a new buffer, and on the CPU
//! backend each on one thread. Over the 34 million parameters of the paper-size VQ-VAE that was a sizeable part of
//! its training step.
//!
//! [`FusedAdam`] is burn's `Adam` with burn's defaults (β = (0.9, 0.999), ε = 1e-5, no AMSGrad) and an optional
//! L2 weight decay: the same arithmetic in the same order, so the same updates to the bit, and the same state
//! records, so checkpoints of either load into the other. With the `ndarray` feature, on `NdArray<f32>` it updates
//! the parameter and its moments in place, in one pass split over the compute threads; on every other backend,
//! and for a tensor it cannot update in place, it is burn's `Adam`.

#[cfg(feature = "ndarray")]
mod cpu;

use burn::module::AutodiffModule;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{Adam, AdamConfig, AdamState, LearningRate, SimpleOptimizer};
use burn::tensor::Tensor;
use burn::tensor::backend::{AutodiffBackend, Backend};

/// burn's `Adam` with its defaults and an optional weight decay, fused on the CPU backend (see the module).
#[derive(Clone)]
// Without the `ndarray` feature only `burn` is used: every update is burn's.
#[cfg_attr(not(feature = "ndarray"), allow(dead_code))]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    weight_decay: Option<f32>,
    /// The same optimiser as burn builds it, for backends and tensors without the fused pass.
    burn: Adam,
}

impl FusedAdam {
    /// Adam with β = (0.9, 0.999), ε = 1e-5 and, when `weight_decay` is given, that L2 penalty added to the
    /// gradient (burn's `WeightDecayConfig`).
    pub fn new(weight_decay: Option<f32>) -> Self {
        let burn = AdamConfig::new()
            .with_beta_1(0.9)
            .with_beta_2(0.999)
            .with_epsilon(1e-5)
            .with_weight_decay(weight_decay.map(WeightDecayConfig::new))
            .build();
        Self { beta_1: 0.9, beta_2: 0.999, epsilon: 1e-5, weight_decay, burn }
    }

    /// The optimiser over the parameters of a module `M` (burn's `AdamConfig::init`, without gradient clipping;
    /// add it with `OptimizerAdaptor::with_grad_clipping`).
    pub fn init<B: AutodiffBackend, M: AutodiffModule<B>>(self) -> OptimizerAdaptor<Self, M, B> {
        OptimizerAdaptor::from(self)
    }

    /// The factors of step `time` (1 for the first): `√(1 − β₂ᵗ) / (1 − β₁ᵗ)` for the first moment and
    /// `ε √(1 − β₂ᵗ)` for the denominator, in f32 as burn computes them.
    #[cfg_attr(not(feature = "ndarray"), allow(dead_code))]
    fn corrections(&self, time: usize) -> (f32, f32) {
        let time = time as i32;
        let bias_correction2_sqrt = (1.0 - self.beta_2.powi(time)).sqrt();
        (bias_correction2_sqrt / (1.0 - self.beta_1.powi(time)), self.epsilon * bias_correction2_sqrt)
    }
}

impl<B: Backend> SimpleOptimizer<B> for FusedAdam {
    type State<const D: usize> = AdamState<B, D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<B, D>,
        grad: Tensor<B, D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<B, D>, Option<Self::State<D>>) {
        #[cfg(feature = "ndarray")]
        let (tensor, grad, state) = match cpu::step(self, lr, tensor, grad, state) {
            Ok((tensor, state)) => return (tensor, Some(state)),
            Err(untouched) => untouched,
        };
        SimpleOptimizer::<B>::step(&self.burn, lr, tensor, grad, state)
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &B::Device) -> Self::State<D> {
        <Adam as SimpleOptimizer<B>>::to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{GradientsParams, Optimizer};
    use burn::record::{BinBytesRecorder, FullPrecisionSettings, Recorder};
    use burn::tensor::Distribution;

    type B = Autodiff<NdArray<f32>>;

    fn weights(model: &Linear<B>) -> Vec<f32> {
        let mut out = model.weight.val().into_data().to_vec::<f32>().expect("f32");
        out.extend(model.bias.as_ref().expect("bias").val().into_data().to_vec::<f32>().expect("f32"));
        out
    }

    /// A few steps of a linear layer on a fixed loss, by an optimiser of each kind.
    fn train<O: Optimizer<Linear<B>, B>>(mut optim: O, steps: usize) -> (Linear<B>, O) {
        let device = Default::default();
        B::seed(&device, 7);
        let mut model = LinearConfig::new(5, 3).init::<B>(&device);
        let x = Tensor::<B, 2>::random([4, 5], Distribution::Normal(0.0, 1.0), &device);
        for step in 0..steps {
            let loss = model.forward(x.clone()).powf_scalar(2.0).sum().add_scalar(step as f32);
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(1e-2, model, grads);
        }
        (model, optim)
    }

    #[test]
    fn the_fused_updates_are_burns_to_the_bit_with_and_without_weight_decay() {
        for decay in [None, Some(0.05)] {
            let burn = AdamConfig::new()
                .with_beta_1(0.9)
                .with_beta_2(0.999)
                .with_weight_decay(decay.map(WeightDecayConfig::new))
                .init::<B, Linear<B>>();
            let (ours, _) = train(FusedAdam::new(decay).init::<B, Linear<B>>(), 5);
            let (theirs, _) = train(burn, 5);
            assert_eq!(weights(&ours), weights(&theirs), "weight decay {decay:?}");
            // And not by accident: the parameters moved.
            let (start, _) = train(FusedAdam::new(decay).init::<B, Linear<B>>(), 0);
            assert_ne!(weights(&ours), weights(&start));
        }
    }

    /// The moments are burn's records: a state saved by burn's Adam resumes in ours, and the next steps agree.
    #[test]
    fn the_state_is_burns_record() {
        let burn = AdamConfig::new().init::<B, Linear<B>>();
        let (_, burn_optim) = train(burn, 3);
        let recorder = BinBytesRecorder::<FullPrecisionSettings>::default();
        let bytes = recorder.record(burn_optim.to_record(), ()).expect("record");
        let ours = FusedAdam::new(None).init::<B, Linear<B>>();
        let ours = ours.load_record(recorder.load(bytes, &Default::default()).expect("load"));
        let (a, _) = train(ours, 2);
        let (b, _) = train(burn_optim, 2);
        assert_eq!(weights(&a), weights(&b));
    }
}
