//! The final hidden states of burn's [`BiGru`] over padded sequences of different lengths, as PyTorch's
//! `nn.GRU(bidirectional=True)` computes them on a `pack_padded_sequence` (Guo et al.'s encoders do).
//!
//! burn 0.21's `BiGru` (burn-nn `modules/rnn/gru.rs`) has PyTorch's cell with `reset_after = true`
//! (`n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))`, `h' = (1 − z) ⊙ n + z ⊙ h`), but no sequence lengths:
//! its reverse direction starts at the last padded step. Here the forward direction stops at each
//! sequence's length and the reverse one starts there, by holding the state fixed on padded steps. The
//! weights are the `BiGru`'s own; only the time loop is ours (input projections of all steps in one
//! matrix product, the three hidden projections fused into one per step).

use burn::nn::{BiGru, Gru};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};

/// The final states of both directions, `[2, batch, hidden]` (forward first, as PyTorch's `h_n`).
///
/// `lengths[b]` (1..=seq) is the number of valid steps of sequence `b`; `initial` is `[2, batch, hidden]`.
///
/// # Shapes
/// - `input`: `[batch, seq, d_input]`, batch first.
///
/// # Panics
/// If `lengths` does not have one entry per sequence (a caller's bug; the public encoders check it).
pub fn final_states<B: Backend>(
    gru: &BiGru<B>,
    input: Tensor<B, 3>,
    lengths: &[usize],
    initial: Tensor<B, 3>,
) -> Tensor<B, 3> {
    let [batch, seq, d_input] = input.dims();
    assert_eq!(lengths.len(), batch, "one length per sequence");
    let steps = lengths.iter().copied().max().unwrap_or(0).min(seq);
    let input = input.slice([0..batch, 0..steps, 0..d_input]);
    let device = input.device();
    // [batch, steps, 1]: 1 on valid steps.
    let mask: Vec<f32> = lengths.iter().flat_map(|&n| (0..steps).map(move |t| if t < n { 1.0 } else { 0.0 })).collect();
    let mask = Tensor::<B, 3>::from_data(TensorData::new(mask, [batch, steps, 1]), &device);
    let [h_fwd, h_rev] = [0, 1].map(|d| initial.clone().narrow(0, d, 1).squeeze_dim(0));
    let fwd = run(&gru.forward, input.clone(), mask.clone(), h_fwd, false);
    let rev = run(&gru.reverse, input, mask, h_rev, true);
    Tensor::stack(vec![fwd, rev], 0)
}

/// One direction; returns the final state `[batch, hidden]`.
fn run<B: Backend>(
    gru: &Gru<B>,
    input: Tensor<B, 3>,
    mask: Tensor<B, 3>,
    mut hidden: Tensor<B, 2>,
    reverse: bool,
) -> Tensor<B, 2> {
    let [batch, steps, _] = input.dims();
    let h = gru.d_hidden;
    // [batch, steps, hidden] each: W_i x + b_i for all steps at once.
    let xz = gru.update_gate.input_transform.forward(input.clone());
    let xr = gru.reset_gate.input_transform.forward(input.clone());
    let xn = gru.new_gate.input_transform.forward(input);
    // [hidden, 3·hidden] and [3·hidden]: the hidden projections of z, r, n side by side.
    let gates = [&gru.update_gate.hidden_transform, &gru.reset_gate.hidden_transform, &gru.new_gate.hidden_transform];
    let w_h = Tensor::cat(gates.iter().map(|l| l.weight.val()).collect(), 1);
    let b_h = if gates.iter().all(|l| l.bias.is_some()) {
        Some(Tensor::cat(gates.iter().filter_map(|l| l.bias.as_ref().map(|b| b.val())).collect(), 0).unsqueeze_dim(0))
    } else {
        None
    };
    let at = |x: &Tensor<B, 3>, t: usize| x.clone().slice([0..batch, t..t + 1]).squeeze_dim::<2>(1);
    let order: Vec<usize> = if reverse { (0..steps).rev().collect() } else { (0..steps).collect() };
    for t in order {
        let m = at(&mask, t); // [batch, 1]
        let new = if gru.reset_after {
            let hh = hidden.clone().matmul(w_h.clone());
            let hh = match &b_h {
                Some(b) => hh + b.clone(),
                None => hh,
            };
            let z = gru.gate_activation.forward(at(&xz, t) + hh.clone().slice([0..batch, 0..h]));
            let r = gru.gate_activation.forward(at(&xr, t) + hh.clone().slice([0..batch, h..2 * h]));
            let n = gru.hidden_activation.forward(at(&xn, t) + r * hh.slice([0..batch, 2 * h..3 * h]));
            n.clone() + z * (hidden.clone() - n)
        } else {
            let z = gru.gate_activation.forward(at(&xz, t) + gates[0].forward(hidden.clone()));
            let r = gru.gate_activation.forward(at(&xr, t) + gates[1].forward(hidden.clone()));
            let n = gru.hidden_activation.forward(at(&xn, t) + gates[2].forward(hidden.clone() * r));
            n.clone() + z * (hidden.clone() - n)
        };
        // Padded steps leave the state as it is.
        hidden = hidden.clone() + m * (new - hidden);
        if let Some(clip) = gru.clip {
            hidden = hidden.clamp(-clip, clip);
        }
    }
    hidden
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;
    use burn::nn::BiGruConfig;
    use burn::tensor::{Distribution, Tolerance};

    type B = NdArray<f32>;

    #[test]
    fn full_length_sequences_match_burns_bigru_and_padding_is_ignored() {
        let device = Default::default();
        B::seed(&device, 3);
        let gru = BiGruConfig::new(3, 5, true).init::<B>(&device);
        let x = Tensor::<B, 3>::random([2, 6, 3], Distribution::Normal(0.0, 1.0), &device);
        let h0 = Tensor::<B, 3>::random([2, 2, 5], Distribution::Normal(0.0, 1.0), &device);
        let (_, want) = gru.forward(x.clone(), Some(h0.clone()));
        let got = final_states(&gru, x.clone(), &[6, 6], h0.clone());
        got.into_data().assert_approx_eq::<f32>(&want.into_data(), Tolerance::absolute(1e-6));
        // Sequence 0 of length 4: the same as running burn's BiGru on its first 4 steps alone.
        let short = x.clone().slice([0..1, 0..4]);
        let (_, want) = gru.forward(short, Some(h0.clone().slice([0..2, 0..1])));
        // Whatever is in the padding.
        let padded = x.slice_assign([0..1, 4..6], Tensor::ones([1, 2, 3], &device) * 100.0);
        let got = final_states(&gru, padded, &[4, 6], h0).slice([0..2, 0..1]);
        got.into_data().assert_approx_eq::<f32>(&want.into_data(), Tolerance::absolute(1e-6));
    }
}
