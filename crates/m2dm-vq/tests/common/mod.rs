//! What the VQ-VAE's integration tests share: a few synthetic clips as a dataset, the micro training config, and
//! the turn that tests comparing seeded runs take.
#![allow(dead_code)]

use m2dm_core::dataset::texts::Caption;
use m2dm_core::dataset::{MotionDataset, RawClip};
use m2dm_core::normalize::MeanStd;
use m2dm_core::synth::{SynthConfig, generate_clip};
use m2dm_core::{Features, MotionLayout};
use m2dm_vq::VqVaeConfig;
use m2dm_vq::train::VqTrainConfig;

/// The ndarray backend's RNG is global: tests that seed it and compare runs must not overlap.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds the turn until dropped (a test that panicked while holding it does not block the rest).
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Synthetic clips `clips` (of 32, seed 5) as a dataset with their own statistics.
pub fn dataset(clips: std::ops::Range<usize>) -> MotionDataset {
    let layout = MotionLayout::HUMANML3D;
    let synth = SynthConfig::new(32, 5);
    let raw: Vec<RawClip> = clips
        .map(|i| {
            let clip = generate_clip(&synth, i).unwrap();
            let features: Features = clip.features().unwrap();
            let captions = clip.captions.iter().map(|c| Caption::parse(&c.to_line()).unwrap()).collect();
            RawClip { id: clip.id.clone(), features, captions }
        })
        .collect();
    let stats = MeanStd::compute(&layout, raw.iter().map(|c| &c.features)).unwrap();
    MotionDataset::from_clips(layout, stats, raw).unwrap()
}

/// A micro VQ-VAE (width 32, one layer each side, 32 codes) trained for 6 steps of batch 4 on 16-frame crops,
/// logging every step, validating and saving every 3.
pub fn config() -> VqTrainConfig {
    VqTrainConfig {
        model: VqVaeConfig::tiny(263)
            .with_width(32)
            .with_encoder_layers(1)
            .with_decoder_layers(1)
            .with_codebook_size(32)
            .with_code_dim(16)
            .with_ff_dim(64),
        window: 16,
        batch_size: 4,
        steps: 6,
        warmup_steps: 2,
        log_every: 1,
        val_every: 3,
        val_batches: 1,
        checkpoint_every: 3,
        ..VqTrainConfig::tiny()
    }
}
