//! `m2dm data ...`: the synthetic dataset, datasets from BVH files, and dataset validation.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Subcommand;
use m2dm_core::DatasetKind;
use m2dm_core::dataset::{FEATURES_DIR, JOINTS_DIR, TEXTS_DIR, check_dir};
use m2dm_core::synth::{SynthConfig, write_dataset};

use m2dm_motion_io::import::dataset::{self, CaptionSource};
use m2dm_motion_io::import::map::JointMap;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Write the built-in synthetic dataset in the HumanML3D layout: procedurally animated
    /// motions on the t2m skeleton with templated, POS-tagged captions. Deterministic for a seed.
    Synth {
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Number of clips.
        #[arg(long, default_value_t = SynthConfig::default().clips)]
        clips: usize,
        /// Random seed.
        #[arg(long, default_value_t = SynthConfig::default().seed)]
        seed: u64,
        /// Replace a dataset already in `--out` (its clips, captions and statistics are deleted
        /// first, so no stale clip survives). Without it, a non-empty `--out` is refused.
        #[arg(long)]
        force: bool,
    },
    /// A dataset in the HumanML3D layout from a folder of BVH files: every `.bvh` under it
    /// (subfolders too) is a clip with the file stem as its id, imported as `m2dm motion from-bvh`
    /// does (built-in joint maps or `--map`).
    ///
    /// Captions: by default `STEM.txt` beside each `STEM.bvh`; `--captions DIR` reads
    /// `DIR/STEM.txt`; `--captions FILE` reads `STEM<TAB>caption` lines. One caption a line, plain
    /// text (tagged with lemmas and POS tags, unknown words tagged OTHER) or a HumanML3D line
    /// `caption#word/POS ...#start#end` (kept as is; a start and end in seconds caption a
    /// sub-clip). Writes new_joint_vecs/, new_joints/, texts/, Mean.npy and Std.npy (over all
    /// clips, HumanML3D's group-averaged std), train/val/test.txt and from_bvh.json.
    FromBvh {
        /// Folder of `.bvh` files.
        #[arg(long)]
        bvh_dir: PathBuf,
        /// Captions: a folder of `STEM.txt` files or a `STEM<TAB>caption` file [default: STEM.txt
        /// beside each STEM.bvh].
        #[arg(long)]
        captions: Option<PathBuf>,
        /// Output dataset directory.
        #[arg(long)]
        out: PathBuf,
        /// A joint map file (TOML) used for every file (see `m2dm motion from-bvh --help`).
        #[arg(long)]
        map: Option<PathBuf>,
        /// Proportions of train, val and test (each split gets at least one clip).
        #[arg(long, default_value = "0.8,0.1,0.1")]
        split: String,
        /// Seed of the split's shuffle.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Replace a dataset already in `--out` (its clips, captions and statistics are deleted
        /// first). Without it, a non-empty `--out` is refused.
        #[arg(long)]
        force: bool,
    },
    /// Validate a dataset directory: every problem is reported with its file (and line); exits
    /// non-zero if anything is wrong.
    Check {
        /// The dataset directory.
        dir: PathBuf,
        /// Dataset convention to check against.
        #[arg(long, default_value = "humanml3d")]
        kind: DatasetKind,
        /// List every problem, not only the first ones.
        #[arg(long)]
        all: bool,
    },
}

/// Refuse to write into a non-empty directory unless `force`; with `force`, remove what a previous
/// dataset left there.
fn prepare_output(out: &Path, force: bool) -> anyhow::Result<()> {
    let non_empty = match std::fs::read_dir(out) {
        Ok(mut entries) => entries.next().is_some(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", out.display())),
    };
    if !non_empty {
        return Ok(());
    }
    if !force {
        bail!("{} is not empty; choose a new directory, or pass --force to replace the dataset in it", out.display());
    }
    for sub in [FEATURES_DIR, JOINTS_DIR, TEXTS_DIR] {
        let path = out.join(sub);
        if path.exists() {
            std::fs::remove_dir_all(&path).with_context(|| format!("cannot remove {}", path.display()))?;
        }
    }
    Ok(())
}

/// Run a `data` command.
pub fn run(cmd: DataCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DataCommand::Synth { out, clips, seed, force } => {
            let config = SynthConfig { clips, seed, ..SynthConfig::default() };
            prepare_output(&out, force)?;
            let start = Instant::now();
            let report = write_dataset(&out, &config)
                .with_context(|| format!("cannot write the synthetic dataset to {}", out.display()))?;
            eprintln!("{report}");
            eprintln!("wrote {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
            Ok(ExitCode::SUCCESS)
        }
        DataCommand::FromBvh { bvh_dir, captions, out, map, split, seed, force } => {
            let split = dataset::parse_split(&split)?;
            let map = map.as_deref().map(JointMap::read).transpose()?;
            let options =
                dataset::DatasetOptions { map, captions: CaptionSource::from_path(captions.as_deref()), split, seed };
            prepare_output(&out, force)?;
            let start = Instant::now();
            let r = dataset::write_dataset(&bvh_dir, &out, &options)
                .with_context(|| format!("cannot build a dataset from {}", bvh_dir.display()))?;
            let maps: Vec<String> = r.maps.iter().map(|(m, n)| format!("{n} {m}")).collect();
            eprintln!(
                "{} clips ({} frames, {:.2} h at 20 fps), {} captions; joint maps: {}; splits: train {}, val {}, test {}",
                r.clips,
                r.frames,
                r.frames as f64 / 20.0 / 3600.0,
                r.captions,
                maps.join(", "),
                r.splits[0],
                r.splits[1],
                r.splits[2]
            );
            if !r.out_of_range.is_empty() {
                let list: Vec<String> = r.out_of_range.iter().map(|(id, n)| format!("{id} ({n})")).collect();
                eprintln!(
                    "warning: {} clip(s) outside the loaders' 40..199 frames will be skipped by them unless \
                     captions with #start#end spans cut sub-clips: {}",
                    list.len(),
                    list.join(", ")
                );
            }
            if !r.constant_dims.is_empty() {
                eprintln!(
                    "warning: {} feature dimension(s) do not vary over these clips (first: {:?}); Std.npy holds 1 for \
                     them, so they are only centred",
                    r.constant_dims.len(),
                    &r.constant_dims[..r.constant_dims.len().min(8)]
                );
            }
            if !r.unused_captions.is_empty() {
                eprintln!("warning: captions for stems without a BVH file: {}", r.unused_captions.join(", "));
            }
            eprintln!("wrote {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
            Ok(ExitCode::SUCCESS)
        }
        DataCommand::Check { dir, kind, all } => {
            let report = check_dir(&dir, kind).with_context(|| format!("cannot check {}", dir.display()))?;
            if all {
                println!("{report:#}");
            } else {
                println!("{report}");
            }
            Ok(if report.is_ok() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
        }
    }
}
