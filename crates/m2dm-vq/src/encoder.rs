//! The encoder `E` and decoder `D` of the VQ-VAE: temporal convolutions around a transformer (see the crate
//! documentation for the design).

use burn::module::Module;
use burn::nn::transformer::{TransformerEncoder, TransformerEncoderConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Tensor, backend::Backend};
use m2dm_core::nn::{gelu, linear, transformer_encoder};
use m2dm_core::ops;

use crate::VqVaeConfig;
use crate::sequence::{div_ceil, pad_mask, sinusoids, stage_factors, zero_padding};

fn transformer<B: Backend>(config: &VqVaeConfig, layers: usize, device: &B::Device) -> TransformerEncoder<B> {
    TransformerEncoderConfig::new(config.width, config.ff_dim, config.heads, layers)
        .with_dropout(config.dropout)
        .with_norm_first(true)
        .init(device)
}

/// A 1-D convolution over time on channel-last sequences, computed as one [`Linear`] over the unfolded windows.
///
/// Mathematically a `Conv1d` (zero padding, `channels_in · kernel` inputs per output, burn's default
/// initialisation for that fan-in); only the layout of its weight differs. It exists because burn 0.21's ndarray
/// convolution is generic code that is compiled in the crate naming the backend: in our unoptimised test and
/// debug builds a `Conv1d` of 64 channels over 64 frames took 0.3–0.7 s, and one of 512 channels 25–35 s, where
/// this matmul takes milliseconds (it also keeps the whole model channel-last, without transposes).
///
/// The kernel must be a multiple of the stride, and the padded length a multiple of the stride.
#[derive(Module, Debug)]
pub struct TemporalConv<B: Backend> {
    linear: Linear<B>,
    kernel: usize,
    stride: usize,
    pad_left: usize,
    pad_right: usize,
}

impl<B: Backend> TemporalConv<B> {
    fn new(
        channels: usize,
        kernel: usize,
        stride: usize,
        (pad_left, pad_right): (usize, usize),
        device: &B::Device,
    ) -> Self {
        debug_assert!(kernel.is_multiple_of(stride));
        Self {
            linear: LinearConfig::new(channels * kernel, channels).init(device),
            kernel,
            stride,
            pad_left,
            pad_right,
        }
    }

    /// # Shapes
    ///
    /// - `x`: `[batch, len, channels]`, `len + pad_left + pad_right` a multiple of the stride
    /// - output: `[batch, (len + pads − kernel) / stride + 1, channels]`
    fn forward(&self, x: Tensor<B, 3>) -> Tensor<B, 3> {
        let [batch, len, channels] = x.dims();
        let device = x.device();
        let mut parts = Vec::with_capacity(3);
        if self.pad_left > 0 {
            parts.push(Tensor::zeros([batch, self.pad_left, channels], &device));
        }
        parts.push(x);
        if self.pad_right > 0 {
            parts.push(Tensor::zeros([batch, self.pad_right, channels], &device));
        }
        let padded = Tensor::cat(parts, 1); // [batch, len + pads, channels]
        let blocks = (len + self.pad_left + self.pad_right) / self.stride;
        let grouped = ops::reshape(padded, [batch, blocks, self.stride * channels]); // stride frames per block
        let per_window = self.kernel / self.stride; // consecutive blocks per window
        let out_len = blocks + 1 - per_window;
        let windows: Vec<Tensor<B, 3>> =
            (0..per_window).map(|j| grouped.clone().slice([0..batch, j..j + out_len])).collect();
        linear(&self.linear, Tensor::cat(windows, 2)) // [batch, out_len, channels]
    }
}

/// The encoder `E`: features `[batch, frames, D]` to latents `[batch, frames / rate, d]`.
///
/// Linear `D → width`; per resampling stage of factor `s`, a convolution `width → width` of stride `s`, kernel
/// `2s` and padding `⌊s/2⌋` before, `⌈s/2⌉` after (kernel 4, stride 2, padding 1 for `s = 2`, as T2M-GPT), then
/// GELU; sinusoidal positions; a pre-norm transformer encoder with a token padding mask; LayerNorm; Linear
/// `width → d`. Padded positions are zeroed after every step that mixes positions, so that valid outputs never see
/// padding.
#[derive(Module, Debug)]
pub struct MotionEncoder<B: Backend> {
    pub(crate) input: Linear<B>,
    down: Vec<TemporalConv<B>>,
    transformer: TransformerEncoder<B>,
    norm: LayerNorm<B>,
    pub(crate) output: Linear<B>,
}

impl<B: Backend> MotionEncoder<B> {
    pub(crate) fn new(config: &VqVaeConfig, device: &B::Device) -> Self {
        let width = config.width;
        let down = stage_factors(config.down_rate)
            .into_iter()
            .map(|s| TemporalConv::new(width, 2 * s, s, (s / 2, s - s / 2), device))
            .collect();
        Self {
            input: LinearConfig::new(config.feature_dim, width).init(device),
            down,
            transformer: transformer(config, config.encoder_layers, device),
            norm: LayerNormConfig::new(width).init(device),
            output: LinearConfig::new(width, config.code_dim).init(device),
        }
    }

    /// Encodes features; values past each item's length are ignored.
    ///
    /// # Shapes
    ///
    /// - `features`: `[batch, frames, D]`, `frames` a multiple of the rate
    /// - `lengths`: `batch` frame counts in `1..=frames`
    /// - output: `[batch, frames / rate, d]`, zero at padded tokens (those `>= ceil(length / rate)`)
    pub(crate) fn forward(&self, features: Tensor<B, 3>, lengths: &[usize]) -> Tensor<B, 3> {
        let device = features.device();
        let [_, frames, _] = features.dims();
        let mut len = frames;
        let mut valid = lengths.to_vec();
        let frame_pad = pad_mask(&valid, len, &device);
        // Zero the padding first: a fill, so NaN there reaches neither the output nor the weight gradients.
        let features = zero_padding(features, &frame_pad);
        let mut h = zero_padding(linear(&self.input, features), &frame_pad); // [batch, frames, width]
        for conv in &self.down {
            let s = conv.stride;
            h = gelu(conv.forward(h)); // [batch, len / s, width]
            len /= s;
            valid.iter_mut().for_each(|n| *n = div_ceil(*n, s));
            h = zero_padding(h, &pad_mask(&valid, len, &device));
        }
        let [_, tokens, width] = h.dims();
        let pad = pad_mask(&valid, tokens, &device);
        let h = h + sinusoids(tokens, width, &device);
        let h = transformer_encoder(&self.transformer, h, Some(pad.clone()));
        let z = linear(&self.output, self.norm.forward(h)); // [batch, tokens, d]
        zero_padding(z, &pad)
    }
}

/// The decoder `D`: (quantised) latents `[batch, tokens, d]` to features `[batch, tokens · rate, D]`.
///
/// The mirror image of [`MotionEncoder`]: a fixed input scale (see below); Linear `d → width`; sinusoidal
/// positions; a pre-norm transformer encoder with a token padding mask; LayerNorm; per resampling stage of factor
/// `s` (in reverse order), nearest-neighbour upsampling by `s` (each position repeated `s` times), a convolution
/// `width → width` of kernel 3 and padding 1, GELU; Linear `width → D`. Padded positions are zeroed after every step
/// that mixes positions.
///
/// With [`l2_normalize`](VqVaeConfig::l2_normalize) the decoder receives unit codes and multiplies them by `√d`
/// first, so that each input element has unit scale, the scale of the sinusoidal positions added after the input
/// Linear. Unscaled, a unit code of width `d` gives the input Linear outputs about `√d` times smaller than the
/// positions: the decoder starts out all but blind to its codes, learns the mean motion first, and while it does
/// the encoder's latents drift away from the codebook: one of the two causes of the tiny model's collapse to 8–16
/// of 256 codes on the synthetic data (see [`VqVaeConfig::tiny`]). Without l2 normalisation the raw codes are used
/// as they are.
#[derive(Module, Debug)]
pub struct MotionDecoder<B: Backend> {
    input_scale: f64,
    input: Linear<B>,
    transformer: TransformerEncoder<B>,
    norm: LayerNorm<B>,
    up: Vec<TemporalConv<B>>,
    output: Linear<B>,
    rate: usize,
}

impl<B: Backend> MotionDecoder<B> {
    pub(crate) fn new(config: &VqVaeConfig, device: &B::Device) -> Self {
        let width = config.width;
        let up = stage_factors(config.down_rate)
            .into_iter()
            .map(|_| TemporalConv::new(width, 3, 1, (1, 1), device))
            .collect();
        let input_scale = if config.l2_normalize { (config.code_dim as f64).sqrt() } else { 1.0 };
        Self {
            input_scale,
            input: LinearConfig::new(config.code_dim, width).init(device),
            transformer: transformer(config, config.decoder_layers, device),
            norm: LayerNormConfig::new(width).init(device),
            up,
            output: LinearConfig::new(width, config.feature_dim).init(device),
            rate: config.down_rate,
        }
    }

    /// Decodes latents; values past each item's token length are ignored.
    ///
    /// # Shapes
    ///
    /// - `latents`: `[batch, tokens, d]`
    /// - `token_lengths`: `batch` token counts in `1..=tokens`
    /// - output: `[batch, tokens · rate, D]`, zero past `token_length · rate` frames
    pub(crate) fn forward(&self, latents: Tensor<B, 3>, token_lengths: &[usize]) -> Tensor<B, 3> {
        let device = latents.device();
        let [_, tokens, _] = latents.dims();
        let mut valid = token_lengths.to_vec();
        let pad = pad_mask(&valid, tokens, &device);
        let latents = zero_padding(latents, &pad);
        let h = zero_padding(linear(&self.input, latents * self.input_scale), &pad); // [batch, tokens, width]
        let [batch, _, width] = h.dims();
        let h = h + sinusoids(tokens, width, &device);
        let h = transformer_encoder(&self.transformer, h, Some(pad.clone()));
        let mut h = zero_padding(self.norm.forward(h), &pad);
        let mut len = tokens;
        let factors = stage_factors(self.rate);
        for (conv, &s) in self.up.iter().zip(factors.iter().rev()) {
            // Nearest-neighbour upsampling: [batch, len, width] -> [batch, len · s, width].
            h = h.unsqueeze_dim::<4>(2).repeat_dim(2, s).reshape([batch, len * s, width]);
            len *= s;
            valid.iter_mut().for_each(|n| *n *= s);
            h = zero_padding(gelu(conv.forward(h)), &pad_mask(&valid, len, &device));
        }
        zero_padding(linear(&self.output, h), &pad_mask(&valid, len, &device)) // [batch, frames, D]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;
    use burn::nn::PaddingConfig1d;
    use burn::nn::conv::Conv1dConfig;
    use burn::tensor::{TensorData, Tolerance};

    type TestBackend = NdArray<f32>;

    /// The unfolded-Linear convolution equals burn's Conv1d with the same weights (re-laid out), for the down
    /// stages of factors 2 and 3 and the kernel-3 up stage.
    #[test]
    fn temporal_conv_equals_conv1d() {
        let device = Default::default();
        let (batch, len, channels) = (2, 12, 5);
        let values: Vec<f32> = (0..batch * len * channels).map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0).collect();
        let x = Tensor::<TestBackend, 3>::from_data(TensorData::new(values, [batch, len, channels]), &device);
        for (kernel, stride, pads) in [(4, 2, (1, 1)), (6, 3, (1, 2)), (3, 1, (1, 1))] {
            let ours = TemporalConv::<TestBackend>::new(channels, kernel, stride, pads, &device);
            // Linear weight [kernel·C_in, C_out], row j·C_in + c  <->  Conv1d weight [C_out, C_in, kernel] at [o, c, j].
            let w: Vec<f32> = ours.linear.weight.val().into_data().iter::<f32>().collect();
            let mut conv_w = vec![0.0f32; channels * channels * kernel];
            for j in 0..kernel {
                for c in 0..channels {
                    for o in 0..channels {
                        conv_w[(o * channels + c) * kernel + j] = w[(j * channels + c) * channels + o];
                    }
                }
            }
            let mut conv = Conv1dConfig::new(channels, channels, kernel)
                .with_stride(stride)
                .with_padding(PaddingConfig1d::Explicit(pads.0, pads.1))
                .init::<TestBackend>(&device);
            conv.weight =
                burn::module::Param::from_data(TensorData::new(conv_w, [channels, channels, kernel]), &device);
            // The value, not a clone of the lazy parameter (which would draw its own).
            conv.bias = ours.linear.bias.as_ref().map(|b| burn::module::Param::from_tensor(b.val()));
            let expected = conv.forward(x.clone().swap_dims(1, 2)).swap_dims(1, 2);
            let got = ours.forward(x.clone());
            assert_eq!(got.dims(), expected.dims(), "kernel {kernel} stride {stride}");
            got.into_data().assert_approx_eq::<f32>(&expected.into_data(), Tolerance::absolute(1e-5));
        }
    }
}
