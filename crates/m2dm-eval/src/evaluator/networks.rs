//! Guo et al.'s text–motion matching networks (`networks/modules.py` of `text-to-motion`):
//! `TextEncoderBiGRUCo`, `MovementConvEncoder` and `MotionEncoderBiGRUCo`, with their PyTorch field names,
//! so that the published `finest.tar` maps onto them key by key ([`super::import`]).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{
    BiGru, BiGruConfig, Dropout, DropoutConfig, Embedding, EmbeddingConfig, Initializer, LayerNorm, LayerNormConfig,
    LeakyRelu, LeakyReluConfig, Linear, LinearConfig, PaddingConfig1d,
};
use burn::tensor::backend::Backend;
use burn::tensor::{Distribution, Int, Tensor, TensorData};

use super::gru::final_states;
use super::words::{POS_CLASSES, TextBatch};

/// Sizes of the evaluator (Guo et al.'s option names; `text_mot_match/opt.txt`).
#[derive(Config, Debug, PartialEq)]
pub struct EvaluatorConfig {
    /// Feature width, foot contacts included (HumanML3D 263, KIT 251).
    pub dim_pose: usize,
    /// Trailing foot-contact dims left out of the movement encoder's input.
    #[config(default = 4)]
    pub foot_contact_dims: usize,
    /// Word-vector width (GloVe: 300).
    #[config(default = 300)]
    pub dim_word: usize,
    /// Part-of-speech classes of the one-hot.
    #[config(default = 15)]
    pub dim_pos_ohot: usize,
    /// Text GRU width.
    #[config(default = 512)]
    pub dim_text_hidden: usize,
    /// Width of the shared embedding space.
    #[config(default = 512)]
    pub dim_coemb_hidden: usize,
    /// Motion GRU width.
    #[config(default = 1024)]
    pub dim_motion_hidden: usize,
    /// Hidden width of the movement convolution.
    #[config(default = 512)]
    pub dim_movement_enc_hidden: usize,
    /// Movement latent width (the motion GRU's input).
    #[config(default = 512)]
    pub dim_movement_latent: usize,
    /// Frames per movement step (two stride-2 convolutions).
    #[config(default = 4)]
    pub unit_length: usize,
    /// Frames Guo et al.'s loaders pad motions to (196). Padding matters to the last latent of a motion: the
    /// second convolution sees the first one's response to the padding, not zeros. One unit of padding past a
    /// motion's end, up to this length, gives the same latents as padding to it.
    #[config(default = 196)]
    pub max_motion_length: usize,
    /// Words per caption (before `sos`/`eos`).
    #[config(default = 20)]
    pub max_text_len: usize,
}

impl EvaluatorConfig {
    /// The published HumanML3D evaluator's sizes.
    pub fn humanml3d() -> Self {
        EvaluatorConfig::new(263)
    }

    /// The published KIT-ML evaluator's sizes.
    pub fn kit() -> Self {
        EvaluatorConfig::new(251)
    }

    /// A small evaluator that trains on a CPU in minutes (the synthetic data).
    pub fn small(dim_pose: usize) -> Self {
        EvaluatorConfig::new(dim_pose)
            .with_dim_word(64)
            .with_dim_text_hidden(128)
            .with_dim_coemb_hidden(128)
            .with_dim_motion_hidden(128)
            .with_dim_movement_enc_hidden(128)
            .with_dim_movement_latent(128)
    }

    /// A tiny evaluator for tests.
    pub fn tiny(dim_pose: usize) -> Self {
        EvaluatorConfig::new(dim_pose)
            .with_dim_word(8)
            .with_dim_text_hidden(8)
            .with_dim_coemb_hidden(8)
            .with_dim_motion_hidden(8)
            .with_dim_movement_enc_hidden(8)
            .with_dim_movement_latent(8)
    }

    /// Width of the movement encoder's input.
    pub fn movement_input(&self) -> usize {
        self.dim_pose.saturating_sub(self.foot_contact_dims)
    }

    /// Checks the sizes.
    ///
    /// # Errors
    /// [`super::EvaluatorError::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<(), super::EvaluatorError> {
        let bad = |field: &'static str, reason: String| Err(super::EvaluatorError::InvalidConfig { field, reason });
        if self.foot_contact_dims >= self.dim_pose {
            return bad(
                "foot_contact_dims",
                format!("{} leaves no input of dim_pose {}", self.foot_contact_dims, self.dim_pose),
            );
        }
        if self.dim_pos_ohot != POS_CLASSES.len() {
            return bad(
                "dim_pos_ohot",
                format!("= {}; the tagger has {} classes", self.dim_pos_ohot, POS_CLASSES.len()),
            );
        }
        if self.unit_length != 4 {
            return bad("unit_length", format!("= {}; two stride-2 convolutions make it 4", self.unit_length));
        }
        for (field, v) in [
            ("dim_word", self.dim_word),
            ("dim_text_hidden", self.dim_text_hidden),
            ("dim_coemb_hidden", self.dim_coemb_hidden),
            ("dim_motion_hidden", self.dim_motion_hidden),
            ("dim_movement_enc_hidden", self.dim_movement_enc_hidden),
            ("dim_movement_latent", self.dim_movement_latent),
            ("max_text_len", self.max_text_len),
        ] {
            if v == 0 {
                return bad(field, "must be positive".into());
            }
        }
        Ok(())
    }

    /// The networks with fresh weights (Guo et al.'s `init_weight`: Xavier-normal weights, zero biases;
    /// PyTorch's GRU initialisation; a normal initial hidden state) and a word-vector table of `words` rows.
    pub fn init<B: Backend>(&self, words: usize, device: &B::Device) -> EvaluatorNets<B> {
        EvaluatorNets {
            word_vectors: EmbeddingConfig::new(words.max(1), self.dim_word).init(device),
            text_encoder: TextEncoderBiGruCo::new(self, device),
            movement_encoder: MovementConvEncoder::new(self, device),
            motion_encoder: MotionEncoderBiGruCo::new(self, device),
        }
    }
}

fn linear<B: Backend>(d_in: usize, d_out: usize, device: &B::Device) -> Linear<B> {
    LinearConfig::new(d_in, d_out)
        .with_initializer(Initializer::XavierNormal { gain: 1.0 })
        .init(device)
        .with_zero_bias()
}

trait ZeroBias {
    fn with_zero_bias(self) -> Self;
}

impl<B: Backend> ZeroBias for Linear<B> {
    fn with_zero_bias(mut self) -> Self {
        if let Some(b) = &self.bias {
            let [n] = b.shape().dims();
            self.bias = Some(Param::from_tensor(Tensor::zeros([n], &b.device())));
        }
        self
    }
}

fn bigru<B: Backend>(d_in: usize, hidden: usize, device: &B::Device) -> BiGru<B> {
    let k = 1.0 / (hidden as f64).sqrt();
    BiGruConfig::new(d_in, hidden, true).with_initializer(Initializer::Uniform { min: -k, max: k }).init(device)
}

fn initial_hidden<B: Backend>(hidden: usize, device: &B::Device) -> Param<Tensor<B, 3>> {
    Param::from_tensor(Tensor::random([2, 1, hidden], Distribution::Normal(0.0, 1.0), device))
}

/// Linear → LayerNorm → LeakyReLU(0.2) → Linear, PyTorch's `output_net` (indices 0, 1, 3).
#[derive(Module, Debug)]
pub struct OutputNet<B: Backend> {
    /// `output_net.0`.
    pub linear_in: Linear<B>,
    /// `output_net.1`.
    pub norm: LayerNorm<B>,
    /// `output_net.2`.
    pub activation: LeakyRelu,
    /// `output_net.3`.
    pub linear_out: Linear<B>,
}

impl<B: Backend> OutputNet<B> {
    fn new(d_in: usize, hidden: usize, d_out: usize, device: &B::Device) -> Self {
        OutputNet {
            linear_in: linear(d_in, hidden, device),
            norm: LayerNormConfig::new(hidden).init(device),
            activation: LeakyReluConfig::new().with_negative_slope(0.2).init(),
            linear_out: linear(hidden, d_out, device),
        }
    }

    /// # Shapes
    /// `[batch, d_in]` → `[batch, d_out]`.
    pub fn forward(&self, x: Tensor<B, 2>) -> Tensor<B, 2> {
        self.linear_out.forward(self.activation.forward(self.norm.forward(self.linear_in.forward(x))))
    }
}

/// `TextEncoderBiGRUCo`: word vectors plus a projection of the POS one-hot, a BiGRU, the final states of
/// both directions through [`OutputNet`].
#[derive(Module, Debug)]
pub struct TextEncoderBiGruCo<B: Backend> {
    /// `pos_emb`: POS one-hot → word-vector width.
    pub pos_emb: Linear<B>,
    /// `input_emb`: word-vector width → GRU width.
    pub input_emb: Linear<B>,
    /// `gru`.
    pub gru: BiGru<B>,
    /// `output_net`.
    pub output_net: OutputNet<B>,
    /// `hidden`: the learned initial state, `[2, 1, hidden]`.
    pub hidden: Param<Tensor<B, 3>>,
}

impl<B: Backend> TextEncoderBiGruCo<B> {
    fn new(c: &EvaluatorConfig, device: &B::Device) -> Self {
        TextEncoderBiGruCo {
            pos_emb: linear(c.dim_pos_ohot, c.dim_word, device),
            input_emb: linear(c.dim_word, c.dim_text_hidden, device),
            gru: bigru(c.dim_text_hidden, c.dim_text_hidden, device),
            output_net: OutputNet::new(2 * c.dim_text_hidden, c.dim_text_hidden, c.dim_coemb_hidden, device),
            hidden: initial_hidden(c.dim_text_hidden, device),
        }
    }

    /// Text embeddings.
    ///
    /// # Shapes
    /// - `word_embs`: `[batch, positions, dim_word]`, `pos_onehot`: `[batch, positions, dim_pos_ohot]`;
    /// - `lengths`: tokens per caption, `1..=positions`;
    /// - output: `[batch, dim_coemb_hidden]`.
    pub fn forward(&self, word_embs: Tensor<B, 3>, pos_onehot: Tensor<B, 3>, lengths: &[usize]) -> Tensor<B, 2> {
        let [batch, _, _] = word_embs.dims();
        let inputs = self.input_emb.forward(word_embs + self.pos_emb.forward(pos_onehot));
        let [_, _, h] = self.hidden.dims();
        let h0 = self.hidden.val().expand([2, batch, h]);
        let last = final_states(&self.gru, inputs, lengths, h0); // [2, batch, hidden]
        let last = Tensor::cat(vec![last.clone().narrow(0, 0, 1), last.narrow(0, 1, 1)], 2).squeeze_dim::<2>(0);
        self.output_net.forward(last)
    }
}

/// `MovementConvEncoder`: two convolutions (kernel 4, stride 2, padding 1) with dropout 0.2 and
/// LeakyReLU(0.2), then a linear layer; one latent per 4 frames.
#[derive(Module, Debug)]
pub struct MovementConvEncoder<B: Backend> {
    /// `main.0`.
    pub conv1: Conv1d<B>,
    /// `main.3`.
    pub conv2: Conv1d<B>,
    /// `main.1`, `main.4`.
    pub dropout: Dropout,
    /// `main.2`, `main.5`.
    pub activation: LeakyRelu,
    /// `out_net`.
    pub out_net: Linear<B>,
}

fn conv<B: Backend>(d_in: usize, d_out: usize, device: &B::Device) -> Conv1d<B> {
    let kernel = 4;
    let mut c = Conv1dConfig::new(d_in, d_out, kernel)
        .with_stride(2)
        .with_padding(PaddingConfig1d::Explicit(1, 1))
        .init(device);
    // Xavier-normal as PyTorch's `xavier_normal_` (fan_in = in·k, fan_out = out·k); burn's Xavier needs a
    // fan-out that Conv1d does not pass.
    let std = (2.0 / ((d_in + d_out) * kernel) as f64).sqrt();
    c.weight = Param::from_tensor(Tensor::random([d_out, d_in, kernel], Distribution::Normal(0.0, std), device));
    c.bias = Some(Param::from_tensor(Tensor::zeros([d_out], device)));
    c
}

impl<B: Backend> MovementConvEncoder<B> {
    fn new(c: &EvaluatorConfig, device: &B::Device) -> Self {
        MovementConvEncoder {
            conv1: conv(c.movement_input(), c.dim_movement_enc_hidden, device),
            conv2: conv(c.dim_movement_enc_hidden, c.dim_movement_latent, device),
            dropout: DropoutConfig::new(0.2).init(),
            activation: LeakyReluConfig::new().with_negative_slope(0.2).init(),
            out_net: linear(c.dim_movement_latent, c.dim_movement_latent, device),
        }
    }

    /// # Shapes
    /// `[batch, frames, movement_input]` (frames a multiple of 4) → `[batch, frames / 4, dim_movement_latent]`.
    pub fn forward(&self, motion: Tensor<B, 3>) -> Tensor<B, 3> {
        let x = self.activation.forward(self.dropout.forward(conv_k4_s2(&self.conv1, motion)));
        let x = self.activation.forward(self.dropout.forward(conv_k4_s2(&self.conv2, x)));
        self.out_net.forward(x)
    }
}

/// A kernel-4, stride-2, padding-1 [`Conv1d`] (its weights, `[out, in, 4]`) on time-major input, as two matrix
/// products: with one zero frame padded at each end, output `t` reads padded frames `2t..2t + 4`, that is the
/// frame pairs `t` and `t + 1`. burn-ndarray's direct convolution made training 5× slower than this.
///
/// # Shapes
/// `[batch, frames, in]` (frames even) → `[batch, frames / 2, out]`.
pub fn conv_k4_s2<B: Backend>(conv: &Conv1d<B>, x: Tensor<B, 3>) -> Tensor<B, 3> {
    let [batch, frames, d_in] = x.dims();
    let [d_out, _, _] = conv.weight.dims();
    let device = x.device();
    let zero = Tensor::<B, 3>::zeros([batch, 1, d_in], &device);
    let pairs = Tensor::cat(vec![zero.clone(), x, zero], 1).reshape([batch, frames / 2 + 1, 2 * d_in]);
    // [out, in, 4] -> [4, in, out] -> two [2·in, out] blocks: taps (0, 1) and (2, 3).
    let w = conv.weight.val().permute([2, 1, 0]);
    let first = w.clone().narrow(0, 0, 2).reshape([2 * d_in, d_out]);
    let second = w.narrow(0, 2, 2).reshape([2 * d_in, d_out]);
    let steps = frames / 2;
    let y = pairs.clone().slice([0..batch, 0..steps]).matmul(first.unsqueeze())
        + pairs.slice([0..batch, 1..steps + 1]).matmul(second.unsqueeze());
    match &conv.bias {
        Some(b) => y + b.val().unsqueeze_dims(&[0, 1]),
        None => y,
    }
}

/// `MotionEncoderBiGRUCo`: a BiGRU over the movement latents, the final states through [`OutputNet`].
#[derive(Module, Debug)]
pub struct MotionEncoderBiGruCo<B: Backend> {
    /// `input_emb`.
    pub input_emb: Linear<B>,
    /// `gru`.
    pub gru: BiGru<B>,
    /// `output_net`.
    pub output_net: OutputNet<B>,
    /// `hidden`: the learned initial state, `[2, 1, hidden]`.
    pub hidden: Param<Tensor<B, 3>>,
}

impl<B: Backend> MotionEncoderBiGruCo<B> {
    fn new(c: &EvaluatorConfig, device: &B::Device) -> Self {
        MotionEncoderBiGruCo {
            input_emb: linear(c.dim_movement_latent, c.dim_motion_hidden, device),
            gru: bigru(c.dim_motion_hidden, c.dim_motion_hidden, device),
            output_net: OutputNet::new(2 * c.dim_motion_hidden, c.dim_motion_hidden, c.dim_coemb_hidden, device),
            hidden: initial_hidden(c.dim_motion_hidden, device),
        }
    }

    /// # Shapes
    /// - `movements`: `[batch, steps, dim_movement_latent]`; `lengths`: valid steps, `1..=steps`;
    /// - output: `[batch, dim_coemb_hidden]`.
    pub fn forward(&self, movements: Tensor<B, 3>, lengths: &[usize]) -> Tensor<B, 2> {
        let [batch, _, _] = movements.dims();
        let inputs = self.input_emb.forward(movements);
        let [_, _, h] = self.hidden.dims();
        let h0 = self.hidden.val().expand([2, batch, h]);
        let last = final_states(&self.gru, inputs, lengths, h0);
        let last = Tensor::cat(vec![last.clone().narrow(0, 0, 1), last.narrow(0, 1, 1)], 2).squeeze_dim::<2>(0);
        self.output_net.forward(last)
    }
}

/// The three networks and the word-vector table (learned, or GloVe's and frozen).
#[derive(Module, Debug)]
pub struct EvaluatorNets<B: Backend> {
    /// One row per vocabulary word.
    pub word_vectors: Embedding<B>,
    /// The text encoder.
    pub text_encoder: TextEncoderBiGruCo<B>,
    /// The movement encoder.
    pub movement_encoder: MovementConvEncoder<B>,
    /// The motion encoder.
    pub motion_encoder: MotionEncoderBiGruCo<B>,
}

impl<B: Backend> EvaluatorNets<B> {
    /// Text embeddings of a batch of captions.
    ///
    /// # Shapes
    /// Output `[batch, dim_coemb_hidden]`.
    pub fn embed_text(&self, text: &TextBatch, device: &B::Device) -> Tensor<B, 2> {
        let (batch, positions) = (text.len(), text.positions);
        let ids: Vec<i64> = text.words.iter().map(|&w| w as i64).collect();
        let ids = Tensor::<B, 2, Int>::from_data(TensorData::new(ids, [batch, positions]), device);
        let classes = POS_CLASSES.len();
        let mut onehot = vec![0f32; batch * positions * classes];
        for (i, &p) in text.pos.iter().enumerate() {
            onehot[i * classes + p] = 1.0;
        }
        let onehot = Tensor::from_data(TensorData::new(onehot, [batch, positions, classes]), device);
        self.text_encoder.forward(self.word_vectors.forward(ids), onehot, &text.lengths)
    }

    /// Motion embeddings of normalised features without foot contacts.
    ///
    /// # Shapes
    /// - `motion`: `[batch, frames, movement_input]`, zero past each length; frames a multiple of 4;
    /// - `lengths`: valid frames per motion, multiples of 4 in `4..=frames`;
    /// - output: `[batch, dim_coemb_hidden]`.
    pub fn embed_motion(&self, motion: Tensor<B, 3>, lengths: &[usize], unit_length: usize) -> Tensor<B, 2> {
        let movements = self.movement_encoder.forward(motion);
        let steps: Vec<usize> = lengths.iter().map(|&n| (n / unit_length).max(1)).collect();
        self.motion_encoder.forward(movements, &steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::NdArray;
    use burn::tensor::Tolerance;

    type B = NdArray<f32>;

    #[test]
    fn the_matmul_convolution_equals_burns_conv1d() {
        let device = Default::default();
        let conv = conv::<B>(5, 3, &device);
        let mut conv = conv;
        conv.bias = Some(Param::from_tensor(Tensor::random([3], Distribution::Normal(0.0, 1.0), &device)));
        let x = Tensor::<B, 3>::random([2, 12, 5], Distribution::Normal(0.0, 1.0), &device);
        let want = conv.forward(x.clone().swap_dims(1, 2)).swap_dims(1, 2);
        let got = conv_k4_s2(&conv, x);
        assert_eq!(got.dims(), [2, 6, 3]);
        got.into_data().assert_approx_eq::<f32>(&want.into_data(), Tolerance::absolute(1e-5));
    }
}
