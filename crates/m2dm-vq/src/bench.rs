//! Timing the VQ-VAE, for `m2dm bench vq`: the training step and tokenising throughput.
//!
//! Timing belongs here, not in tests. The functions are generic over the backend, so the same loop measures
//! ndarray on a CPU and wgpu on a GPU. Each timed iteration ends with [`Backend::sync`], so lazy backends finish
//! their work inside the iteration. A PyTorch reference of the same step (issue 9) should time the same work:
//! forward, loss of eq. 4, backward and one Adam update on a fixed `[batch, frames, D]` batch.

use std::time::Instant;

use burn::module::{AutodiffModule, Module};
use burn::optim::{GradientsParams, Optimizer};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Tensor, TensorData};
use m2dm_core::dataset::{Caption, MotionDataset, RawClip};
use m2dm_core::normalize::MeanStd;
use m2dm_core::optim::FusedAdam;
use m2dm_core::synth::{SynthConfig, generate_clip};
use m2dm_core::{DatasetKind, MotionLayout};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::train::{TrainedVq, VqTrainConfig, tokenize};
use crate::{Error, VqVae, VqVaeConfig};

pub use m2dm_core::timing::Timing;

/// What [`train_step`] measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TrainStepBench {
    /// Crops per batch.
    pub batch: usize,
    /// Frames per crop.
    pub frames: usize,
    /// Trainable parameters of the model.
    pub params: usize,
    /// Warm-up steps run before timing (the first one draws the lazy parameters).
    pub warmup: usize,
    /// Seconds per training step; `per_second` is steps per second.
    pub step: Timing,
    /// The loss of the last step, to show that the step computed something finite.
    pub last_loss: f64,
}

/// Times the VQ-VAE training step on a fixed random batch `[batch, frames, D]` of unit variance and full
/// lengths: forward with the loss of eq. 4, backward, and one Adam update (β = (0.9, 0.999), weight decay 1e-4,
/// as [`train`](crate::train::train)). It runs `warmup` untimed steps, then `iters` timed ones.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a bad model config, [`Error::Empty`] for `batch`, `frames` or `iters` of 0,
/// [`Error::FramesNotMultipleOfRate`], [`Error::Backend`] if the backend fails to finish its work.
pub fn train_step<B: AutodiffBackend>(
    config: &VqVaeConfig,
    batch: usize,
    frames: usize,
    warmup: usize,
    iters: usize,
    seed: u64,
    device: &B::Device,
) -> Result<TrainStepBench, Error> {
    if batch == 0 || frames == 0 {
        return Err(Error::Empty("a benchmark batch of no crops or no frames"));
    }
    if iters == 0 {
        return Err(Error::Empty("no timed iterations"));
    }
    B::seed(device, seed);
    let mut model: VqVae<B> = config.init(device)?;
    let mut optim = FusedAdam::new(Some(1e-4)).init::<B, VqVae<B>>();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // Uniform on [−√3, √3): zero mean, unit variance, like normalised features.
    let values: Vec<f32> =
        (0..batch * frames * config.feature_dim).map(|_| rng.random_range(-1.732_f32..1.732)).collect();
    let x = Tensor::<B, 3>::from_data(TensorData::new(values, [batch, frames, config.feature_dim]), device);
    let lengths = vec![frames; batch];
    let mut times = Vec::with_capacity(iters);
    let mut last_loss = f64::NAN;
    for i in 0..warmup + iters {
        let started = Instant::now();
        let out = model.forward(x.clone(), &lengths)?;
        let loss = out.losses.total.clone();
        let grads = GradientsParams::from_grads(out.losses.total.backward(), &model);
        model = optim.step(1e-4, model, grads);
        B::sync(device)?;
        let elapsed = started.elapsed().as_secs_f64();
        if i >= warmup {
            times.push(elapsed);
        }
        if i + 1 == warmup + iters {
            last_loss = loss.into_data().iter::<f64>().next().unwrap_or(f64::NAN);
        }
    }
    Ok(TrainStepBench {
        batch,
        frames,
        params: model.valid().num_params(),
        warmup,
        step: Timing::from_seconds(&times)?,
        last_loss,
    })
}

/// What [`tokenize_throughput`] measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TokenizeBench {
    /// Items encoded per batch.
    pub batch: usize,
    /// Whole clips among the items.
    pub clips: usize,
    /// Items tokenised: whole clips and their sub-clips.
    pub items: usize,
    /// Token ids written.
    pub tokens: usize,
    /// Seconds for all splits.
    pub seconds: f64,
    /// Whole clips per second.
    pub clips_per_s: f64,
    /// Items (clips and sub-clips) per second.
    pub items_per_s: f64,
    /// Tokens per second.
    pub tokens_per_s: f64,
}

/// Times [`tokenize`] (what `m2dm tokenize` runs) over `splits`, once each, after one untimed warm-up batch
/// of `batch` zero motions of the layout's full window.
///
/// # Errors
///
/// [`Error::Empty`] for no splits or no items, and the errors of [`tokenize`].
pub fn tokenize_throughput<B: Backend>(
    vq: &TrainedVq<B>,
    splits: &[(&str, &MotionDataset)],
    batch: usize,
    device: &B::Device,
) -> Result<TokenizeBench, Error> {
    let (_, first) = splits.first().ok_or(Error::Empty("no dataset split to tokenise"))?;
    if splits.iter().all(|(_, data)| data.is_empty()) {
        return Err(Error::Empty("dataset splits of no items"));
    }
    // Warm-up (lazy parameters, the allocator, autotuning on GPUs): one full-size batch of zeros.
    let (rate, dim) = (vq.model.rate(), vq.model.feature_dim());
    let frames = (first.layout().window_frames / rate).max(1) * rate;
    let n = batch.max(1);
    let zeros = Tensor::<B, 3>::zeros([n, frames, dim], device);
    vq.model.encode_ids(zeros, &vec![frames; n])?;
    B::sync(device)?;
    let started = Instant::now();
    let (mut clips, mut items, mut tokens) = (0, 0, 0);
    for (name, data) in splits {
        let file = tokenize(vq, data, name, "bench", batch, device)?;
        clips += file.items.iter().filter(|i| i.line.is_none()).count();
        items += file.items.len();
        tokens += file.items.iter().map(|i| i.tokens.len()).sum::<usize>();
    }
    B::sync(device)?;
    let seconds = started.elapsed().as_secs_f64().max(f64::MIN_POSITIVE);
    Ok(TokenizeBench {
        batch,
        clips,
        items,
        tokens,
        seconds,
        clips_per_s: clips as f64 / seconds,
        items_per_s: items as f64 / seconds,
        tokens_per_s: tokens as f64 / seconds,
    })
}

/// An in-memory synthetic dataset of `clips` clips (the generator of `m2dm data synth`, seed `seed`), all in one
/// split, normalised with its own statistics. Nothing is written to disk.
///
/// # Errors
///
/// The generator's and the loader's errors, as [`Error::Core`].
pub fn synthetic_dataset(clips: usize, seed: u64) -> Result<MotionDataset, Error> {
    let config = SynthConfig::new(clips, seed);
    let layout = MotionLayout::HUMANML3D;
    let mut raw = Vec::with_capacity(clips);
    for index in 0..clips {
        let clip = generate_clip(&config, index)?;
        let features = clip.features()?;
        let captions = clip
            .captions
            .iter()
            .enumerate()
            .filter_map(|(line, c)| Caption::parse(&c.to_line()).ok().map(|c| Caption { line: line + 1, ..c }))
            .collect();
        raw.push(RawClip { id: clip.id, features, captions });
    }
    let stats = MeanStd::compute(&layout, raw.iter().map(|c| &c.features))?;
    Ok(MotionDataset::from_clips(layout, stats, raw)?)
}

/// A [`TrainedVq`] with freshly initialised weights (throughput does not depend on them) for data normalised
/// with `stats`.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a bad model config.
pub fn untrained<B: Backend>(model: &VqVaeConfig, stats: MeanStd, device: &B::Device) -> Result<TrainedVq<B>, Error> {
    let kind = if model.feature_dim == MotionLayout::KIT.dim() { DatasetKind::Kit } else { DatasetKind::HumanMl3d };
    let config = VqTrainConfig { model: model.clone(), dataset: kind, ..VqTrainConfig::tiny() };
    Ok(TrainedVq { model: model.init(device)?, config, stats })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::{Autodiff, NdArray};

    type TestBackend = NdArray<f32>;

    #[test]
    fn train_step_runs_the_requested_iterations() {
        let device = Default::default();
        let config = VqVaeConfig::tiny(12).with_width(16).with_ff_dim(32).with_codebook_size(16);
        let bench = train_step::<Autodiff<TestBackend>>(&config, 2, 16, 1, 2, 0, &device).expect("bench");
        assert_eq!((bench.batch, bench.frames, bench.warmup, bench.step.iters), (2, 16, 1, 2));
        assert!(bench.last_loss.is_finite() && bench.last_loss > 0.0, "{}", bench.last_loss);
        assert_eq!(bench.params, config.init::<TestBackend>(&device).expect("valid").num_params());
        let err = train_step::<Autodiff<TestBackend>>(&config, 2, 16, 0, 0, 0, &device);
        assert!(matches!(err, Err(Error::Empty(_))));
    }
}
