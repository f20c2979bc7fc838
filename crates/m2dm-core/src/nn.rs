//! Layer applications that suit burn 0.21's CPU backend better than the layers' own `forward`.
//!
//! burn's `Linear::forward` on a `[batch, tokens, in]` input runs a batched matmul against the weight broadcast to
//! `[1, in, out]`: on ndarray the forward copies the weight once per batch item, and the weight gradient is one
//! `[in, out]` product per batch item summed afterwards (with a transposed, copied input). Flattening the leading
//! dimensions first makes each of the three products one GEMM. The result is the same function (up to the order
//! of the floating-point sums); use [`linear`] on any activation with more than two dimensions.

use burn::nn::Linear;
use burn::tensor::{Tensor, backend::Backend};

/// `layer` applied to the last dimension of `x` with the leading dimensions flattened into one.
///
/// # Shapes
///
/// - `x`: `[d_1, ..., d_{D-1}, in]`
/// - output: `[d_1, ..., d_{D-1}, out]`
pub fn linear<B: Backend, const D: usize>(layer: &Linear<B>, x: Tensor<B, D>) -> Tensor<B, D> {
    if D <= 2 {
        return layer.forward(x);
    }
    let dims = x.dims();
    let rows: usize = dims[..D - 1].iter().product();
    let y = layer.forward(x.reshape([rows, dims[D - 1]])); // [rows, out]
    let mut out = dims;
    out[D - 1] = y.dims()[1];
    y.reshape(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};
    use burn::nn::LinearConfig;
    use burn::tensor::{Distribution, Tolerance};

    type B = Autodiff<NdArray<f32>>;

    #[test]
    fn flattened_linear_gives_the_layers_outputs_and_gradients() {
        let device = Default::default();
        let layer = LinearConfig::new(6, 5).init::<B>(&device);
        let x = Tensor::<B, 3>::random([3, 4, 6], Distribution::Normal(0.0, 1.0), &device).require_grad();

        let ours = linear(&layer, x.clone());
        let theirs = layer.forward(x.clone());
        assert_eq!(ours.dims(), [3, 4, 5]);
        ours.clone().into_data().assert_approx_eq::<f32>(&theirs.clone().into_data(), Tolerance::absolute(1e-6));

        let g_ours = ours.sin().sum().backward();
        let g_theirs = theirs.sin().sum().backward();
        let w = |g: &<B as burn::tensor::backend::AutodiffBackend>::Gradients| layer.weight.grad(g).unwrap();
        w(&g_ours).into_data().assert_approx_eq::<f32>(&w(&g_theirs).into_data(), Tolerance::absolute(1e-5));
        x.grad(&g_ours)
            .unwrap()
            .into_data()
            .assert_approx_eq::<f32>(&x.grad(&g_theirs).unwrap().into_data(), Tolerance::absolute(1e-5));
    }
}
