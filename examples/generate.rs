//! Text to motion from Rust, with the shipped default model (`models/default`) or `$M2DM_MODEL`:
//!
//! ```text
//! cargo run --release --example generate -- "a person walks forward" walk.npy
//! cargo run --release --features wgpu --example generate -- "a person waves" wave.npy
//! ```
//!
//! It writes the joint positions (frames × 22 × 3, metres) as `.npy`. The same code runs on any burn backend: the
//! type `B` is the only thing that names one.

use m2dm_pipeline::{Generator, SampleConfig, bundle};

#[cfg(feature = "wgpu")]
type B = burn::backend::Wgpu;
#[cfg(not(feature = "wgpu"))]
type B = burn::backend::NdArray<f32>;

fn main() -> std::process::ExitCode {
    // `Result` from `main` would print the error's Debug form; a user reads its message and causes.
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err}");
            let mut source = err.source();
            while let Some(cause) = source {
                eprintln!("  caused by: {cause}");
                source = cause.source();
            }
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let text = args.next().unwrap_or_else(|| "a person walks forward".to_owned());
    let out = args.next().unwrap_or_else(|| "joints.npy".to_owned());

    let device = Default::default();
    let generator = Generator::<B>::load(&bundle::model_dir(None)?, &device)?;
    let config = SampleConfig { steps: Some(25), seed: 7, ..SampleConfig::default() };
    let motion = generator.generate(&text, Some(80), &config)?;

    let joints = motion.joints.into_array();
    m2dm_core::npy::write_f32(out.as_ref(), &joints.shape, &joints.data)?;
    println!("{text:?}: {} tokens, {:?} joint positions -> {out}", motion.sampled.tokens.len(), joints.shape);
    Ok(())
}
