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

#[cfg(feature = "ndarray")]
pub(crate) mod cpu;

use burn::tensor::{Tensor, backend::Backend};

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

    #[test]
    #[should_panic(expected = "inner dimension of matmul")]
    fn a_mismatched_product_panics_as_burns_does() {
        let _ = matmul(random::<Cpu, 2>([2, 3]), random::<Cpu, 2>([4, 2]));
    }
}
