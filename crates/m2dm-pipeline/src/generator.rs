//! Text to motion with a trained diffusion run: [`Generator`] loads the run and the VQ-VAE bundled in it once, and
//! turns captions into token ids, features and joints as often as asked.

use std::path::{Path, PathBuf};

use burn::tensor::backend::Backend;
use m2dm_core::kinematics::recover_from_ric;
use m2dm_core::ops::PackedWeights;
use m2dm_core::run::RunDir;
use m2dm_core::{Features, Joints, MotionLayout};
use m2dm_diffusion::LogSchedule;
use m2dm_diffusion::sample::{SampleConfig, SampleRequest, Sampled, sample, sample_seeded};
use m2dm_diffusion::train::TrainedDiffusion;
use m2dm_vq::train::TrainedVq;

use crate::bundle::{VQ_DIR, refuse_vq_run};
use crate::error::{Error, Result, loading};

/// A generated motion: the sampled ids and the motion they decode to.
#[derive(Clone, Debug)]
pub struct Motion {
    /// The sampled ids: all positions, and the motion's tokens (those before the first `[PAD]`).
    pub sampled: Sampled,
    /// De-normalised features, `frames × dim`.
    pub features: Features,
    /// Joint positions recovered from the features, `frames × joints × 3`, metres.
    pub joints: Joints,
}

impl Motion {
    /// Frames.
    pub fn frames(&self) -> usize {
        self.features.frames()
    }
}

/// A loaded diffusion run with its VQ-VAE, on one device: everything generation needs.
///
/// On the CPU backend it keeps the weights of its sampling products packed after the first sampling call
/// ([`PackedWeights`]), so that later calls skip the packing (without it, each call packed the paper denoiser's
/// 190 MB of per-step weights again, some 50 ms); the packed copies, about 300 MB for the paper's model (the text
/// encoder's and the timestep layers' too), stay in memory while the generator lives.
pub struct Generator<B: Backend> {
    diffusion: TrainedDiffusion<B>,
    vq: TrainedVq<B>,
    schedule: LogSchedule<B>,
    packed: PackedWeights,
    dir: PathBuf,
    device: B::Device,
}

impl<B: Backend> Generator<B> {
    /// Loads the diffusion run in `dir` and the VQ-VAE copied into it (`dir/vq`) onto `device`.
    ///
    /// # Errors
    /// [`Error::VqRunGiven`] for a VQ-VAE run; [`Error::Load`] for a run that does not load (the source says
    /// why); a `vq/` that is not the one the run was trained with; [`Error::CodebookMismatch`].
    pub fn load(dir: &Path, device: &B::Device) -> Result<Self> {
        refuse_vq_run(dir)?;
        let diffusion = m2dm_diffusion::train::load_run::<B>(dir, device).map_err(loading("the diffusion run", dir))?;
        let vq_dir = dir.join(VQ_DIR);
        RunDir::open(dir)?.verify_files(&format!("{VQ_DIR}/"))?;
        let vq = m2dm_vq::train::load_run::<B>(&vq_dir, device)
            .map_err(loading(&format!("the VQ-VAE of {} from", dir.display()), &vq_dir))?;
        let denoiser = diffusion.config.model.denoiser.num_codes;
        if vq.model.codebook_size() != denoiser {
            return Err(Error::CodebookMismatch { path: dir.to_path_buf(), denoiser, vq: vq.model.codebook_size() });
        }
        let schedule = diffusion.log_schedule(device);
        let packed = PackedWeights::new();
        Ok(Generator { diffusion, vq, schedule, packed, dir: dir.to_path_buf(), device: device.clone() })
    }

    /// The diffusion run.
    pub fn diffusion(&self) -> &TrainedDiffusion<B> {
        &self.diffusion
    }

    /// The weights of its sampling products packed for the CPU backend, kept between sampling calls;
    /// [`clear`](PackedWeights::clear) it to give the memory back (the next call packs again).
    pub fn packed_weights(&self) -> &PackedWeights {
        &self.packed
    }

    /// The VQ-VAE that decodes its tokens.
    pub fn vq(&self) -> &TrainedVq<B> {
        &self.vq
    }

    /// The run's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The device the models are on.
    pub fn device(&self) -> &B::Device {
        &self.device
    }

    /// The motion layout of the data the run was trained on.
    pub fn layout(&self) -> MotionLayout {
        self.vq.config.dataset.layout()
    }

    /// Frames per token.
    pub fn rate(&self) -> usize {
        self.vq.model.rate()
    }

    /// Codes in the codebook (`[PAD]` is this id).
    pub fn codebook_size(&self) -> usize {
        self.vq.model.codebook_size()
    }

    /// Longest sequence, tokens.
    pub fn max_tokens(&self) -> usize {
        self.diffusion.config.model.denoiser.max_tokens
    }

    /// Longest motion, frames.
    pub fn max_frames(&self) -> usize {
        self.max_tokens() * self.rate()
    }

    /// The diffusion steps `T` the model was trained with.
    pub fn diffusion_steps(&self) -> usize {
        self.diffusion.schedule.steps()
    }

    /// Which schedule the model was trained with: `per-code` (priorities) or `uniform`.
    pub fn schedule_name(&self) -> &'static str {
        if self.diffusion.priorities.is_some() { "per-code" } else { "uniform" }
    }

    /// The text encoder the model conditions on (`builtin`, `clip:DIR`, `minilm:DIR`).
    pub fn text_encoder(&self) -> String {
        self.diffusion.config.text_encoder.to_string()
    }

    /// Checks a length in frames and turns it into tokens.
    ///
    /// # Errors
    /// [`Error::Length`] unless `frames` is a multiple of the rate in `rate..=max_frames`.
    pub fn length_tokens(&self, frames: usize) -> Result<usize> {
        let rate = self.rate();
        if frames == 0 || frames > self.max_frames() || !frames.is_multiple_of(rate) {
            return Err(Error::Length { frames, rate, max: self.max_frames() });
        }
        Ok(frames / rate)
    }

    /// Samples the token ids of one motion for `text`, `frames` long (`None`: the model chooses), with
    /// `config` (its seed included).
    ///
    /// # Errors
    /// [`Error::EmptyText`], [`Error::Length`], settings the sampler refuses.
    pub fn sample(&self, text: &str, frames: Option<usize>, config: &SampleConfig) -> Result<Sampled> {
        check_text(text)?;
        let length = frames.map(|f| self.length_tokens(f)).transpose()?;
        let request = SampleRequest { text: text.to_owned(), length, known: Vec::new() };
        Ok(self.sample_batch(std::slice::from_ref(&request), config)?.remove(0))
    }

    /// Samples a batch of requests at once (lengths in tokens), with one random stream seeded by `config`.
    ///
    /// # Errors
    /// What the sampler refuses (an empty batch, a length out of range, bad settings).
    pub fn sample_batch(&self, requests: &[SampleRequest], config: &SampleConfig) -> Result<Vec<Sampled>> {
        let _frozen = self.packed.freeze();
        Ok(sample(&self.diffusion.model, &self.schedule, requests, config, &self.device)?)
    }

    /// Samples a batch of requests at once, request `i` with its own random stream seeded by `seeds[i]`
    /// (`config.seed` is not used): each gets the tokens it gets alone, whatever it is batched with.
    ///
    /// # Errors
    /// As [`sample_batch`](Self::sample_batch); seeds and requests of different counts.
    pub fn sample_seeded(
        &self,
        requests: &[SampleRequest],
        seeds: &[u64],
        config: &SampleConfig,
    ) -> Result<Vec<Sampled>> {
        let _frozen = self.packed.freeze();
        Ok(sample_seeded(&self.diffusion.model, &self.schedule, requests, seeds, config, &self.device)?)
    }

    /// Several motions at once, one per `(text, frames, seed)` (frames `None`: the model chooses), sampled as one
    /// batch with [`sample_seeded`](Self::sample_seeded) and decoded as one: motion `i` is the one
    /// [`generate_batch`](Self::generate_batch) gives for request `i` alone. A request that fails on its own (an
    /// empty caption, a bad length, no token sampled) fails alone; the others are still made.
    ///
    /// # Errors
    /// The outer error fails them all: settings the sampler refuses, a decoding failure.
    pub fn generate_batch(
        &self,
        requests: &[(String, Option<usize>, u64)],
        config: &SampleConfig,
    ) -> Result<Vec<Result<Motion>>> {
        let mut out: Vec<Option<Result<Motion>>> = Vec::with_capacity(requests.len());
        let mut batch = Vec::new();
        let mut seeds = Vec::new();
        let mut rows = Vec::new();
        for (i, (text, frames, seed)) in requests.iter().enumerate() {
            let checked = check_text(text).and_then(|()| frames.map(|f| self.length_tokens(f)).transpose());
            match checked {
                Ok(length) => {
                    batch.push(SampleRequest { text: text.clone(), length, known: Vec::new() });
                    seeds.push(*seed);
                    rows.push(i);
                    out.push(None);
                }
                Err(e) => out.push(Some(Err(e))),
            }
        }
        if !batch.is_empty() {
            let sampled = self.sample_seeded(&batch, &seeds, config)?;
            let mut decode = Vec::new();
            for (s, &row) in sampled.into_iter().zip(&rows) {
                if s.tokens.is_empty() {
                    out[row] = Some(Err(Error::NoTokens { text: requests[row].0.clone() }));
                } else {
                    decode.push((row, s));
                }
            }
            // Decoded in batches of one length: padding a shorter motion would change its last frames (the
            // decoder's convolutions see past its end).
            decode.sort_by_key(|(_, s)| s.tokens.len());
            for group in decode.chunk_by(|a, b| a.1.tokens.len() == b.1.tokens.len()) {
                let ids: Vec<Vec<usize>> =
                    group.iter().map(|(_, s)| s.tokens.iter().map(|&t| t as usize).collect()).collect();
                for ((row, sampled), features) in group.iter().zip(self.decode_batch(&ids)?) {
                    let joints = self.joints(&features)?;
                    out[*row] = Some(Ok(Motion { sampled: sampled.clone(), features, joints }));
                }
            }
        }
        Ok(out.into_iter().map(|m| m.unwrap_or(Err(Error::NothingToDecode))).collect())
    }

    /// The de-normalised features of a motion's tokens.
    ///
    /// # Errors
    /// [`Error::NothingToDecode`] for an empty sequence; an id that is not a code.
    pub fn decode(&self, tokens: &[u32]) -> Result<Features> {
        if tokens.is_empty() {
            return Err(Error::NothingToDecode);
        }
        let ids: Vec<usize> = tokens.iter().map(|&t| t as usize).collect();
        Ok(self.decode_batch(&[ids])?.remove(0))
    }

    /// The de-normalised features of several token sequences, decoded as one batch.
    ///
    /// # Errors
    /// An empty sequence or an id that is not a code.
    pub fn decode_batch(&self, ids: &[Vec<usize>]) -> Result<Vec<Features>> {
        Ok(self.vq.decode_motions(ids, &self.device)?)
    }

    /// Joint positions of features in the run's layout.
    ///
    /// # Errors
    /// Features of another width.
    pub fn joints(&self, features: &Features) -> Result<Joints> {
        Ok(recover_from_ric(features, &self.layout())?)
    }

    /// One motion for `text`: [`sample`](Self::sample), [`decode`](Self::decode) and [`joints`](Self::joints).
    ///
    /// # Errors
    /// As those.
    pub fn generate(&self, text: &str, frames: Option<usize>, config: &SampleConfig) -> Result<Motion> {
        let sampled = self.sample(text, frames, config)?;
        if sampled.tokens.is_empty() {
            return Err(Error::NoTokens { text: text.to_owned() });
        }
        let features = self.decode(&sampled.tokens)?;
        let joints = self.joints(&features)?;
        Ok(Motion { sampled, features, joints })
    }
}

/// A caption to generate from: [`Error::EmptyText`] when it is empty or only spaces.
pub(crate) fn check_text(text: &str) -> Result<()> {
    if text.trim().is_empty() { Err(Error::EmptyText) } else { Ok(()) }
}
