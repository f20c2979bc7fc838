#![allow(clippy::unwrap_used)] // Test helpers unwrap: a panic is a failure with its message.

//! Micro configurations and runs for the CLI tests: models of a few thousand parameters that train in seconds
//! (the numbers are meaningless; the plumbing is what is tested).

use super::cli::{m2dm, s, stderr};

/// `path`: a micro VQ-VAE config (width 32, 32 codes, 4 steps of batch 4, checkpoints every 2 steps).
pub fn micro_config(path: &std::path::Path) {
    let o = m2dm(&["train", "vq", "--data", "unused", "--out", "unused", "--print-config"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for (k, v) in [
        ("width", 32),
        ("encoder_layers", 1),
        ("decoder_layers", 1),
        ("ff_dim", 64),
        ("codebook_size", 32),
        ("code_dim", 16),
    ] {
        c["model"][k] = v.into();
    }
    for (k, v) in [
        ("window", 16),
        ("batch_size", 4),
        ("steps", 4),
        ("warmup_steps", 1),
        ("log_every", 2),
        ("val_every", 4),
        ("val_batches", 1),
        ("checkpoint_every", 2),
    ] {
        c[k] = v.into();
    }
    std::fs::write(path, serde_json::to_string_pretty(&c).unwrap()).unwrap();
}

/// A finished micro VQ-VAE run on 20 synthetic clips.
pub fn micro_vq(tmp: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let data = tmp.join("synth");
    let run = tmp.join("vq");
    let config = tmp.join("vq.json");
    assert!(m2dm(&["data", "synth", "--out", s(&data), "--clips", "20"]).status.success());
    micro_config(&config);
    let o = m2dm(&["train", "vq", "--data", s(&data), "--out", s(&run), "--config", s(&config)]);
    assert!(o.status.success(), "{}", stderr(&o));
    (data, run)
}

/// `DIR/diffusion.json`: a micro diffusion config of `steps` steps (batch 4, validation at the end, checkpoints
/// every 2 steps).
pub fn micro_diffusion_config(dir: &std::path::Path, steps: usize) -> std::path::PathBuf {
    let config = dir.join("diffusion.json");
    let micro = format!(
        r#"{{"batch_size": 4, "steps": {steps}, "warmup_steps": 1, "log_every": 1, "val_every": {steps},
        "val_batches": 1, "checkpoint_every": 2}}"#
    );
    std::fs::write(&config, micro).unwrap();
    config
}
