//! `m2dm_core::ops` on the CPU backend: `matmul` reads its operands in place, with their strides, and `reshape`
//! shares a standard-layout buffer. These check the products against a plain triple loop for every layout the
//! models produce (transposed operands, a broadcast weight, attention's four dimensions, broadcast batch axes, which
//! go to burn's own product), and that a reshaped tensor sharing its buffer is still copied on write.

use burn::backend::NdArray;
use burn::tensor::{Tensor, TensorData};
use m2dm_core::ops::{matmul, reshape};

type B = NdArray<f32>;

/// Deterministic values in [-1, 1).
fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(1);
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

fn tensor<const D: usize>(shape: [usize; D], seed: u64) -> Tensor<B, D> {
    let len = shape.iter().product();
    Tensor::from_data(TensorData::new(values(len, seed), shape), &Default::default())
}

fn floats<const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().to_vec::<f32>().expect("f32 data")
}

/// `a @ b` for `[batch, m, k]` and `[batch, k, n]` row-major data, batch broadcast where one side has 1.
fn naive(a: &[f32], b: &[f32], [ba, bb]: [usize; 2], m: usize, k: usize, n: usize) -> Vec<f32> {
    let batch = ba.max(bb);
    let mut out = vec![0.0f32; batch * m * n];
    for p in 0..batch {
        let (pa, pb) = (if ba == 1 { 0 } else { p }, if bb == 1 { 0 } else { p });
        for i in 0..m {
            for j in 0..n {
                out[(p * m + i) * n + j] =
                    (0..k).map(|l| a[(pa * m + i) * k + l] * b[(pb * k + l) * n + j]).sum::<f32>();
            }
        }
    }
    out
}

fn assert_close(ours: &[f32], theirs: &[f32]) {
    assert_eq!(ours.len(), theirs.len());
    for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
        assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "element {i}: {a} vs {b}");
    }
}

#[test]
fn products_of_standard_and_transposed_matrices() {
    let (m, k, n) = (7, 5, 6);
    let a = tensor([m, k], 1);
    let b = tensor([k, n], 2);
    let expected = naive(&floats(a.clone()), &floats(b.clone()), [1, 1], m, k, n);
    assert_close(&floats(matmul(a.clone(), b.clone())), &expected);
    // The same products from transposed storage: a strided view on each side.
    let a_t = tensor([k, m], 1).transpose();
    let a_from_t = floats(a_t.clone());
    let b_t = tensor([n, k], 2).transpose();
    let b_from_t = floats(b_t.clone());
    let expected_t = naive(&a_from_t, &b_from_t, [1, 1], m, k, n);
    assert_close(&floats(matmul(a_t.clone(), b_t.clone())), &expected_t);
    assert_close(&floats(matmul(a_t, tensor([k, n], 2))), &naive(&a_from_t, &floats(b), [1, 1], m, k, n));
    assert_close(&floats(matmul(a, b_t)), &naive(&floats(tensor([m, k], 1)), &b_from_t, [1, 1], m, k, n));
}

#[test]
fn batched_products_with_a_broadcast_weight() {
    // What a linear layer on [batch, tokens, in] does: the weight [in, out] broadcast to [1, in, out].
    let (batch, m, k, n) = (3, 4, 6, 5);
    let x = tensor([batch, m, k], 3);
    let w = tensor([k, n], 4).unsqueeze::<3>();
    let expected = naive(&floats(x.clone()), &floats(w.clone()), [batch, 1], m, k, n);
    assert_close(&floats(matmul(x.clone(), w.clone())), &expected);
    // And the other way round, the broadcast side on the left.
    let y = tensor([batch, n, m], 5);
    let v = tensor([k, n], 6).unsqueeze::<3>();
    assert_close(&floats(matmul(v.clone(), y.clone())), &naive(&floats(v), &floats(y), [1, batch], k, n, m));
}

#[test]
fn attention_products_in_four_dimensions() {
    // q @ kᵀ over [batch, heads, len, d_k], the key transposed in its last two axes; then a broadcast head axis.
    let (batch, heads, len, keys, d) = (2, 3, 5, 4, 8);
    let q = tensor([batch, heads, len, d], 7);
    let key = tensor([batch, heads, keys, d], 8);
    let key_t = key.clone().swap_dims(2, 3); // [batch, heads, d, keys], strided
    let expected = naive(&floats(q.clone()), &floats(key_t.clone()), [batch * heads, batch * heads], len, d, keys);
    let ours = matmul(q.clone(), key_t);
    assert_eq!(ours.dims(), [batch, heads, len, keys]);
    assert_close(&floats(ours), &expected);

    // A query of one head against every head: batch axes of size 1 broadcast.
    let one = tensor([batch, 1, len, d], 9);
    let value = tensor([batch, heads, d, keys], 10);
    let ours = floats(matmul(one.clone(), value.clone()));
    let (one, value) = (floats(one), floats(value));
    for b in 0..batch {
        let per_batch = naive(
            &one[b * len * d..(b + 1) * len * d],
            &value[b * heads * d * keys..(b + 1) * heads * d * keys],
            [1, heads],
            len,
            d,
            keys,
        );
        assert_close(&ours[b * heads * len * keys..(b + 1) * heads * len * keys], &per_batch);
    }
}

#[test]
fn a_reshaped_tensor_that_shares_its_buffer_is_copied_on_write() {
    let a = tensor([4, 6], 11);
    let before = floats(a.clone());
    // The reshape keeps a's buffer; the in-place-capable ops on it must not write into a.
    let b = reshape(a.clone(), [2, 12]).add_scalar(1.0).mul_scalar(2.0);
    let c = reshape::<_, 2, 1>(a.clone(), [24]).neg();
    assert_eq!(floats(a.clone()), before);
    let expected_b: Vec<f32> = before.iter().map(|v| (v + 1.0) * 2.0).collect();
    assert_eq!(floats(b), expected_b);
    assert_eq!(floats(c), before.iter().map(|v| -v).collect::<Vec<_>>());
    // A transposed tensor still reshapes to its row-major order.
    let t = reshape::<_, 2, 1>(a.clone().transpose(), [24]);
    let expected_t: Vec<f32> =
        (0..6).flat_map(|j| (0..4).map(move |i| (i, j))).map(|(i, j)| before[i * 6 + j]).collect();
    assert_eq!(floats(t), expected_t);
}
