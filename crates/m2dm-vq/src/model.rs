//! The VQ-VAE module [`VqVae`]: encoder, codebook, decoder, the loss of eq. 4, tokenising and decoding.

use burn::module::{Initializer, Module, Param};
use burn::tensor::{Int, Tensor, TensorData, backend::Backend};
use m2dm_core::ops;

use crate::encoder::{MotionDecoder, MotionEncoder};
use crate::loss::{VqLosses, reconstruction_loss, token_mean};
use crate::quantizer::{l2_normalize, nearest_codes, nearest_codes_euclidean, orthogonal_loss};
use crate::sequence::{div_ceil, pad_mask, zero_padding};
use crate::{Error, VqVaeConfig};

/// The transformer VQ-VAE of M2DM §3.1: encoder `E`, codebook `Z` (`K` codes of width `d`), decoder `D`.
///
/// Build it with [`VqVaeConfig::init`]. Everything that must be saved is in the module record (the codebook is a
/// trainable [`Param`]); the config itself is not in the record (save it next to it as JSON), and a model is
/// restored with `config.init(device)?.load_record(record)`.
///
/// Sequences are batched with padding: every method that takes a batch takes per-item lengths, and padding never
/// influences valid outputs, losses or gradients. Token ids at padded positions are [`pad_id`](Self::pad_id)
/// (`= K`, which is not a code).
#[derive(Module, Debug)]
pub struct VqVae<B: Backend> {
    pub(crate) encoder: MotionEncoder<B>,
    pub(crate) decoder: MotionDecoder<B>,
    /// The codebook `Z`, `[K, d]`, raw (normalised on use when `l2_normalize` is on).
    pub(crate) codebook: Param<Tensor<B, 2>>,
    #[module(skip)]
    config: VqVaeConfig,
}

/// What [`VqVae::forward`] returns for a batch.
#[derive(Clone, Debug)]
pub struct VqOutput<B: Backend> {
    /// The decoded features `[batch, frames, D]`, zero past each item's length.
    pub reconstruction: Tensor<B, 3>,
    /// Token ids `[batch, frames / rate]` (Int); [`VqVae::pad_id`] past each item's token length.
    pub indices: Tensor<B, 2, Int>,
    /// The encoder outputs as they are compared with the codes, `[batch, frames / rate, d]` (l2-normalised when
    /// [`l2_normalize`](VqVaeConfig::l2_normalize) is on); zero at padded tokens. What
    /// [`VqVae::restart_codes`] takes replacements from.
    pub latents: Tensor<B, 3>,
    /// Valid tokens of each item, `ceil(length / rate)`.
    pub token_lengths: Vec<usize>,
    /// The loss terms of eq. 4.
    pub losses: VqLosses<B>,
}

impl<B: Backend> VqOutput<B> {
    /// The valid token ids of each item (padding dropped), read back from the device; feed them to
    /// [`CodebookUsage::from_ids`](crate::CodebookUsage::from_ids) for usage and perplexity.
    ///
    /// # Errors
    ///
    /// None in practice (the ids come from the lookup); see [`ids_from_tensor`].
    pub fn ids(&self) -> Result<Vec<Vec<usize>>, Error> {
        ids_from_tensor(self.indices.clone(), &self.token_lengths)
    }
}

/// Result of the nearest-code lookup of a batch of latents.
pub(crate) struct Quantized<B: Backend> {
    /// `[batch, tokens]`, padding not yet marked.
    pub(crate) ids: Tensor<B, 2, Int>,
    /// The latents as compared, `[batch, tokens, d]`.
    pub(crate) latents: Tensor<B, 3>,
    /// Their nearest codes as the decoder receives them, `[batch, tokens, d]` (gradient to the codebook).
    pub(crate) codes: Tensor<B, 3>,
}

impl<B: Backend> VqVae<B> {
    pub(crate) fn new(config: &VqVaeConfig, device: &B::Device) -> Self {
        // Codes start with unit expected norm (entries N(0, 1/d)), the scale of l2-normalised latents.
        let std = 1.0 / (config.code_dim as f64).sqrt();
        let codebook = Initializer::Normal { mean: 0.0, std }.init([config.codebook_size, config.code_dim], device);
        Self {
            encoder: MotionEncoder::new(config, device),
            decoder: MotionDecoder::new(config, device),
            codebook,
            config: config.clone(),
        }
    }

    /// The config the model was built from.
    pub fn config(&self) -> &VqVaeConfig {
        &self.config
    }

    /// Number of codes `K`.
    pub fn codebook_size(&self) -> usize {
        self.config.codebook_size
    }

    /// The id that marks padded token positions: `K`, one past the last code.
    pub fn pad_id(&self) -> usize {
        self.config.codebook_size
    }

    /// Width `d` of a code.
    pub fn code_dim(&self) -> usize {
        self.config.code_dim
    }

    /// Frames per token (the temporal downsampling rate).
    pub fn rate(&self) -> usize {
        self.config.down_rate
    }

    /// Width `D` of a feature frame.
    pub fn feature_dim(&self) -> usize {
        self.config.feature_dim
    }

    /// Tokens of a motion of `frames` frames: `ceil(frames / rate)` (the last token of a motion whose length is not
    /// a multiple of the rate covers some padding).
    pub fn tokens_for_frames(&self, frames: usize) -> usize {
        div_ceil(frames, self.rate())
    }

    /// The codebook as stored, `[K, d]` (not normalised).
    pub fn codebook(&self) -> Tensor<B, 2> {
        self.codebook.val()
    }

    /// The vector the decoder receives for each code, `[K, d]`: the l2-normalised codebook, or the raw one when
    /// [`l2_normalize`](VqVaeConfig::l2_normalize) is off.
    pub fn code_vectors(&self) -> Tensor<B, 2> {
        self.normalise(self.codebook.val())
    }

    /// Encodes, quantises and decodes a batch, with the loss of eq. 4 (straight-through gradients: the decoder
    /// receives `ẑ + sg[ĉ − ẑ]`).
    ///
    /// Features past each item's length are ignored (they may hold anything, NaN included): the reconstruction
    /// loss averages over valid frames only, the codebook and commitment losses over valid tokens only, and the
    /// attention of both transformers masks padded tokens.
    ///
    /// # Shapes
    ///
    /// - `features`: `[batch, frames, D]`, `frames` a multiple of [`rate`](Self::rate)
    /// - `lengths`: `batch` valid frame counts in `1..=frames` (multiples of the rate, normally; any length works,
    ///   see [`tokens_for_frames`](Self::tokens_for_frames))
    /// - output: see [`VqOutput`]; `tokens = frames / rate`
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a feature width other than `D`, [`Error::Empty`] for an empty batch,
    /// [`Error::FramesNotMultipleOfRate`], [`Error::LengthCount`] and [`Error::LengthOutOfRange`] for bad lengths.
    pub fn forward(&self, features: Tensor<B, 3>, lengths: &[usize]) -> Result<VqOutput<B>, Error> {
        let [_, frames, _] = self.check_features(&features, lengths)?;
        let device = features.device();
        let frame_pad = pad_mask::<B>(lengths, frames, &device);
        let token_lengths: Vec<usize> = lengths.iter().map(|&n| self.tokens_for_frames(n)).collect();
        let token_pad = pad_mask::<B>(&token_lengths, frames / self.rate(), &device);

        let target = zero_padding(features, &frame_pad);
        let z = self.encoder.forward(target.clone(), lengths); // [batch, tokens, d]
        let Quantized { ids, latents, codes } = self.quantize(z)?;
        let straight_through = latents.clone() + (codes.clone() - latents.clone()).detach();
        let reconstruction = self.decoder.forward(straight_through, &token_lengths); // [batch, frames, D]
        let reconstruction = zero_padding(reconstruction, &frame_pad);

        let valid_frames: usize = lengths.iter().sum();
        let valid_tokens: usize = token_lengths.iter().sum();
        let reconstruction_term = reconstruction_loss(
            self.config.reconstruction_loss,
            reconstruction.clone(),
            target,
            &frame_pad,
            valid_frames,
        );
        let codebook_term = token_mean((latents.clone().detach() - codes.clone()).square(), &token_pad, valid_tokens);
        let commitment_term = token_mean((latents.clone() - codes.detach()).square(), &token_pad, valid_tokens);
        let (k, d) = (self.codebook_size() as f64, self.code_dim() as f64);
        let floor = (k * k / d - k).max(0.0); // min of L_orth over unit rows (tight frames)
        let orthogonal_term = (orthogonal_loss(self.codebook.val()) - floor) / (k * k);
        let mut total = reconstruction_term.clone()
            + codebook_term.clone()
            + commitment_term.clone() * self.config.commitment_weight;
        if self.config.orthogonal_regularizer {
            total = total + orthogonal_term.clone() * self.config.orthogonal_weight;
        }
        let indices = ids.mask_fill(token_pad, self.pad_id() as i64);
        Ok(VqOutput {
            reconstruction,
            indices,
            latents,
            token_lengths,
            losses: VqLosses {
                reconstruction: reconstruction_term,
                codebook: codebook_term,
                commitment: commitment_term,
                orthogonal: orthogonal_term,
                total,
            },
        })
    }

    /// Tokenises a batch: the nearest code of every token (eq. 1).
    ///
    /// # Shapes
    ///
    /// - `features`: `[batch, frames, D]`, `frames` a multiple of the rate
    /// - `lengths`: `batch` valid frame counts in `1..=frames`
    /// - output: `[batch, frames / rate]` (Int), [`pad_id`](Self::pad_id) past `ceil(length / rate)`
    ///
    /// # Errors
    ///
    /// As [`forward`](Self::forward).
    pub fn encode(&self, features: Tensor<B, 3>, lengths: &[usize]) -> Result<Tensor<B, 2, Int>, Error> {
        let [_, frames, _] = self.check_features(&features, lengths)?;
        let device = features.device();
        let token_lengths: Vec<usize> = lengths.iter().map(|&n| self.tokens_for_frames(n)).collect();
        let token_pad = pad_mask::<B>(&token_lengths, frames / self.rate(), &device);
        let z = self.encoder.forward(features, lengths);
        let Quantized { ids, .. } = self.quantize(z)?;
        Ok(ids.mask_fill(token_pad, self.pad_id() as i64))
    }

    /// [`encode`](Self::encode), read back: the valid token ids of each item (`ceil(length / rate)` of them).
    ///
    /// # Errors
    ///
    /// As [`forward`](Self::forward).
    pub fn encode_ids(&self, features: Tensor<B, 3>, lengths: &[usize]) -> Result<Vec<Vec<usize>>, Error> {
        let token_lengths: Vec<usize> = lengths.iter().map(|&n| self.tokens_for_frames(n)).collect();
        ids_from_tensor(self.encode(features, lengths)?, &token_lengths)
    }

    /// Decodes token ids to features. Ids past each item's token length are ignored (they may be anything, the
    /// [`pad_id`](Self::pad_id) for instance); the valid ones must be codes. Reads the ids back once to check them.
    ///
    /// # Shapes
    ///
    /// - `ids`: `[batch, tokens]` (Int)
    /// - `token_lengths`: `batch` valid token counts in `1..=tokens`
    /// - output: `[batch, tokens · rate, D]`, zero past `token_length · rate` frames
    ///
    /// # Errors
    ///
    /// [`Error::InvalidId`] for a valid position that holds no code, [`Error::Empty`], [`Error::LengthCount`],
    /// [`Error::LengthOutOfRange`].
    pub fn decode(&self, ids: Tensor<B, 2, Int>, token_lengths: &[usize]) -> Result<Tensor<B, 3>, Error> {
        let [batch, tokens] = ids.dims();
        check_lengths("token length", token_lengths, batch, tokens)?;
        let k = self.codebook_size();
        let values: Vec<i64> = ids.clone().into_data().iter::<i64>().collect();
        for (item, &len) in token_lengths.iter().enumerate() {
            for (position, &id) in values[item * tokens..item * tokens + len].iter().enumerate() {
                if id < 0 || id as u64 >= k as u64 {
                    return Err(Error::InvalidId { id, item, position, codebook_size: k });
                }
            }
        }
        let device = ids.device();
        let safe = ids.mask_fill(pad_mask::<B>(token_lengths, tokens, &device), 0); // codes everywhere
        let codes = self.lookup(safe.reshape([batch * tokens])).reshape([batch, tokens, self.code_dim()]);
        Ok(self.decoder.forward(codes, token_lengths))
    }

    /// Decodes sequences of token ids of different lengths, batched with padding. Returns the features and the
    /// valid frames of each item (`ids[b].len() · rate`).
    ///
    /// # Shapes
    ///
    /// - `ids`: `batch` sequences of at least one id in `0..K`
    /// - output: `[batch, max_len · rate, D]`, zero past each item's frames
    ///
    /// # Errors
    ///
    /// [`Error::Empty`] for no sequences or an empty one, [`Error::InvalidId`] for an id that is not a code.
    pub fn decode_ids(&self, ids: &[Vec<usize>], device: &B::Device) -> Result<(Tensor<B, 3>, Vec<usize>), Error> {
        let (tensor, token_lengths) = ids_to_tensor::<B>(ids, self.pad_id(), device)?;
        let features = self.decode(tensor, &token_lengths)?;
        Ok((features, token_lengths.iter().map(|&n| n * self.rate()).collect()))
    }

    /// Decodes code vectors directly (for instance rows of [`code_vectors`](Self::code_vectors), or mixtures of
    /// them); vectors past each item's token length are ignored.
    ///
    /// # Shapes
    ///
    /// - `codes`: `[batch, tokens, d]`
    /// - `token_lengths`: `batch` valid token counts in `1..=tokens`
    /// - output: `[batch, tokens · rate, D]`, zero past `token_length · rate` frames
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a width other than `d`, [`Error::Empty`], [`Error::LengthCount`],
    /// [`Error::LengthOutOfRange`].
    pub fn decode_codes(&self, codes: Tensor<B, 3>, token_lengths: &[usize]) -> Result<Tensor<B, 3>, Error> {
        let [batch, tokens, d] = codes.dims();
        if d != self.code_dim() {
            return Err(Error::Shape {
                what: "codes",
                expected: format!("[batch, tokens, {}]", self.code_dim()),
                got: vec![batch, tokens, d],
            });
        }
        check_lengths("token length", token_lengths, batch, tokens)?;
        let device = codes.device();
        let codes = zero_padding(codes, &pad_mask::<B>(token_lengths, tokens, &device));
        Ok(self.decoder.forward(codes, token_lengths))
    }

    /// Re-initialises the given codes with the given vectors (dead-code restart; beyond the paper, and never done
    /// by [`forward`](Self::forward)). A training loop may call it every so often with the codes its
    /// [`CodebookUsage`](crate::CodebookUsage) found unused and as many latents drawn from
    /// [`VqOutput::latents`] (valid tokens only). The parameter keeps its id, so optimiser state stays attached
    /// (the moments of the restarted rows are not reset).
    ///
    /// # Shapes
    ///
    /// - `codes`: `n` distinct ids in `0..K`
    /// - `vectors`: `[n, d]`
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if `vectors` is not `[n, d]`, [`Error::IdOutOfRange`] for an id `≥ K`.
    pub fn restart_codes(mut self, codes: &[usize], vectors: Tensor<B, 2>) -> Result<Self, Error> {
        let [n, d] = vectors.dims();
        if n != codes.len() || d != self.code_dim() {
            return Err(Error::Shape {
                what: "restart vectors",
                expected: format!("[{}, {}]", codes.len(), self.code_dim()),
                got: vec![n, d],
            });
        }
        let k = self.codebook_size();
        if let Some((position, &id)) = codes.iter().enumerate().find(|&(_, &id)| id >= k) {
            return Err(Error::IdOutOfRange { id, position, codebook_size: k });
        }
        let replacements: Vec<f32> = vectors.into_data().iter::<f32>().collect();
        self.codebook = self.codebook.map(|table| {
            let require_grad = table.is_require_grad();
            let device = table.device();
            let mut values: Vec<f32> = table.into_data().iter::<f32>().collect();
            for (row, &id) in codes.iter().enumerate() {
                values[id * d..(id + 1) * d].copy_from_slice(&replacements[row * d..(row + 1) * d]);
            }
            Tensor::from_data(TensorData::new(values, [k, d]), &device).set_require_grad(require_grad)
        });
        Ok(self)
    }

    /// The nearest code of every latent, and both as the loss and the decoder see them.
    pub(crate) fn quantize(&self, z: Tensor<B, 3>) -> Result<Quantized<B>, Error> {
        let [batch, tokens, d] = z.dims();
        let latents = self.normalise(ops::reshape(z, [batch * tokens, d])); // [batch·tokens, d]
        let table = self.codebook.val().detach(); // the lookup needs no gradient
        let ids = if self.config.l2_normalize {
            nearest_codes(latents.clone().detach(), table)?
        } else {
            nearest_codes_euclidean(latents.clone().detach(), table)?
        }; // [batch·tokens]
        let codes = self.lookup(ids.clone());
        Ok(Quantized {
            ids: ids.reshape([batch, tokens]),
            latents: ops::reshape(latents, [batch, tokens, d]),
            codes: ops::reshape(codes, [batch, tokens, d]),
        })
    }

    /// The decoder's vectors of `ids` `[n]`: `[n, d]`, differentiable with respect to the codebook.
    fn lookup(&self, ids: Tensor<B, 1, Int>) -> Tensor<B, 2> {
        self.normalise(self.codebook.val().select(0, ids))
    }

    fn normalise(&self, x: Tensor<B, 2>) -> Tensor<B, 2> {
        if self.config.l2_normalize { l2_normalize(x) } else { x }
    }

    fn check_features(&self, features: &Tensor<B, 3>, lengths: &[usize]) -> Result<[usize; 3], Error> {
        let [batch, frames, dim] = features.dims();
        if dim != self.feature_dim() {
            return Err(Error::Shape {
                what: "features",
                expected: format!("[batch, frames, {}]", self.feature_dim()),
                got: vec![batch, frames, dim],
            });
        }
        if frames % self.rate() != 0 {
            return Err(Error::FramesNotMultipleOfRate { frames, rate: self.rate() });
        }
        check_lengths("frame length", lengths, batch, frames)?;
        Ok([batch, frames, dim])
    }
}

fn check_lengths(what: &'static str, lengths: &[usize], batch: usize, max: usize) -> Result<(), Error> {
    if batch == 0 || max == 0 {
        return Err(Error::Empty(if batch == 0 { "a batch of no items" } else { "items of no positions" }));
    }
    if lengths.len() != batch {
        let what = if what == "frame length" { "frame lengths" } else { "token lengths" };
        return Err(Error::LengthCount { what, count: lengths.len(), batch });
    }
    if let Some((item, &length)) = lengths.iter().enumerate().find(|&(_, &n)| n == 0 || n > max) {
        return Err(Error::LengthOutOfRange { what, item, length, max });
    }
    Ok(())
}

/// Batches sequences of token ids into an Int tensor `[batch, max_len]`, padded with `pad_id`; returns it with the
/// length of each sequence.
///
/// # Errors
///
/// [`Error::Empty`] for no sequences or an empty one.
pub fn ids_to_tensor<B: Backend>(
    ids: &[Vec<usize>],
    pad_id: usize,
    device: &B::Device,
) -> Result<(Tensor<B, 2, Int>, Vec<usize>), Error> {
    if ids.is_empty() {
        return Err(Error::Empty("no token sequences"));
    }
    if ids.iter().any(Vec::is_empty) {
        return Err(Error::Empty("a token sequence of no ids"));
    }
    let lengths: Vec<usize> = ids.iter().map(Vec::len).collect();
    let max = lengths.iter().copied().max().unwrap_or(0);
    let values: Vec<i64> = ids
        .iter()
        .flat_map(|seq| seq.iter().map(|&id| id as i64).chain(std::iter::repeat_n(pad_id as i64, max - seq.len())))
        .collect();
    Ok((Tensor::from_data(TensorData::new(values, [ids.len(), max]), device), lengths))
}

/// Reads token ids `[batch, tokens]` back, keeping the first `lengths[b]` of item `b`.
///
/// # Errors
///
/// [`Error::LengthCount`] or [`Error::LengthOutOfRange`] for bad lengths, [`Error::NegativeId`] for a negative id
/// at a kept position.
pub fn ids_from_tensor<B: Backend>(ids: Tensor<B, 2, Int>, lengths: &[usize]) -> Result<Vec<Vec<usize>>, Error> {
    let [batch, tokens] = ids.dims();
    check_lengths("token length", lengths, batch, tokens)?;
    let values: Vec<i64> = ids.into_data().iter::<i64>().collect();
    lengths
        .iter()
        .enumerate()
        .map(|(item, &len)| {
            values[item * tokens..item * tokens + len]
                .iter()
                .enumerate()
                .map(|(position, &id)| usize::try_from(id).map_err(|_| Error::NegativeId { id, item, position }))
                .collect()
        })
        .collect()
}
