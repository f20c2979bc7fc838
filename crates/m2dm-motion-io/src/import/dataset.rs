//! A dataset in the HumanML3D layout from a folder of BVH files (`m2dm data from-bvh`).
//!
//! # Input
//!
//! Every `.bvh` file under the folder (subfolders included, sorted by path) is one clip; its id is
//! the file stem (whitespace replaced by `_`), which must be unique. Each file is imported as by
//! `m2dm motion from-bvh` ([`super::import`]) with the given joint map, or the built-in map its
//! joint names select.
//!
//! Captions, one or more per clip ([`CaptionSource`]):
//! - by default a text file beside each BVH file, same stem: `walk_01.bvh` → `walk_01.txt`;
//! - `--captions DIR`: `DIR/STEM.txt`;
//! - `--captions FILE`: lines `STEM<TAB>caption` (several lines per stem allowed; blank lines and
//!   lines starting with `#` are skipped; `STEM.bvh` is accepted for `STEM`).
//!
//! A caption is plain text (`a person walks forward.`), or a full HumanML3D line
//! (`caption#word/POS ...#start#end`), kept as it is: that is how a caption describes only a part
//! of a clip, from `start` to `end` seconds. Plain captions get HumanML3D's tokens with lemmas and
//! Universal POS tags from the synthetic data's lexicon
//! ([`m2dm_core::synth::captions::LEXICON`]); words it does not know are tagged `OTHER` (the
//! evaluator's class for unknown tags). A clip without a caption is an error.
//!
//! # Output
//!
//! `new_joint_vecs/ID.npy` (features, `T − 1` rows), `new_joints/ID.npy` (`recover_from_ric` of
//! them, as in HumanML3D), `texts/ID.txt`, `Mean.npy`/`Std.npy` over every clip (HumanML3D's
//! `cal_mean_variance`: per-dimension mean, group-averaged std, [`MeanStd::compute`]),
//! `train.txt`/`val.txt`/`test.txt` (a seeded shuffle split by the given proportions, each split
//! at least one clip), and `from_bvh.json` (the source file, map and frame counts of every clip).
//! The loaders keep clips of 40 to 199 feature frames; longer or shorter clips are written but
//! listed in the report ([`DatasetReport::out_of_range`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use m2dm_core::dataset::{FEATURES_DIR, JOINTS_DIR, TEXTS_DIR, features_path, joints_path, texts_path};
use m2dm_core::normalize::MeanStd;
use m2dm_core::synth::captions::LEXICON;
use m2dm_core::{Features, MotionLayout, npy};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::map::JointMap;
use super::{Error, Result};

/// Where the captions of the clips are.
#[derive(Clone, Debug, PartialEq)]
pub enum CaptionSource {
    /// `STEM.txt` beside each `STEM.bvh`.
    Beside,
    /// `DIR/STEM.txt`.
    Dir(PathBuf),
    /// One file of `STEM<TAB>caption` lines.
    File(PathBuf),
}

impl CaptionSource {
    /// `Beside` for `None`, otherwise `Dir` or `File` by what the path is.
    pub fn from_path(path: Option<&Path>) -> CaptionSource {
        match path {
            None => CaptionSource::Beside,
            Some(p) if p.is_dir() => CaptionSource::Dir(p.to_path_buf()),
            Some(p) => CaptionSource::File(p.to_path_buf()),
        }
    }
}

/// Options of [`write_dataset`].
#[derive(Clone, Debug)]
pub struct DatasetOptions {
    /// The joint map for every file; `None` picks a built-in map per file.
    pub map: Option<JointMap>,
    /// Where the captions are.
    pub captions: CaptionSource,
    /// Proportions of train, val and test (normalised to sum to 1).
    pub split: [f64; 3],
    /// Seed of the split's shuffle.
    pub seed: u64,
}

impl Default for DatasetOptions {
    /// Built-in maps, captions beside the files, 80/10/10 split, seed 0.
    fn default() -> DatasetOptions {
        DatasetOptions { map: None, captions: CaptionSource::Beside, split: [0.8, 0.1, 0.1], seed: 0 }
    }
}

/// What [`write_dataset`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetReport {
    /// Clips written.
    pub clips: usize,
    /// Feature frames over all clips.
    pub frames: usize,
    /// Caption lines over all clips.
    pub captions: usize,
    /// Clips in train, val and test.
    pub splits: [usize; 3],
    /// Clips per joint map used.
    pub maps: BTreeMap<String, usize>,
    /// Clips the loaders will skip for their length: `(id, feature frames)`.
    pub out_of_range: Vec<(String, usize)>,
    /// Stems of the captions file that match no BVH file.
    pub unused_captions: Vec<String>,
    /// Feature dimensions that do not vary over the clips; `Std.npy` holds 1 for them
    /// ([`MeanStd::unit_std_for_constant_dims`]).
    pub constant_dims: Vec<usize>,
}

/// Parse `train,val,test` proportions such as `0.8,0.1,0.1` (or `8,1,1`).
///
/// # Errors
/// [`m2dm_core::Error::Invalid`] unless there are three positive finite numbers.
pub fn parse_split(s: &str) -> Result<[f64; 3]> {
    let bad = |problem: &str| m2dm_core::Error::Invalid { what: format!("split `{s}`"), problem: problem.to_owned() };
    let parts: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad("expected three comma-separated numbers, train,val,test (e.g. 0.8,0.1,0.1)"))?;
    let [a, b, c] = parts[..] else {
        return Err(bad("expected three comma-separated numbers, train,val,test (e.g. 0.8,0.1,0.1)").into());
    };
    if [a, b, c].iter().any(|v| !v.is_finite() || *v <= 0.0) {
        return Err(bad("every proportion must be positive: each split needs at least one clip").into());
    }
    let sum = a + b + c;
    Ok([a / sum, b / sum, c / sum])
}

/// Every `.bvh` file under `dir`, sorted.
///
/// # Errors
/// [`m2dm_core::Error::Read`] for a folder that cannot be listed.
pub fn find_bvh_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|source| m2dm_core::Error::Read { path: d.clone(), source })?;
        for entry in entries {
            let path = entry.map_err(|source| m2dm_core::Error::Read { path: d.clone(), source })?.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("bvh")) {
                found.push(path);
            }
        }
    }
    found.sort();
    Ok(found)
}

/// The clip id of a BVH file: its stem, whitespace replaced by `_`.
pub fn clip_id(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    stem.chars().map(|c| if c.is_whitespace() { '_' } else { c }).collect()
}

/// HumanML3D's `(word, POS)` tokens of a plain caption: lower-case words, punctuation dropped,
/// tagged and lemmatised (nouns and verbs, except "left") from the lexicon, `OTHER` otherwise.
pub fn tag_words(text: &str) -> Vec<(String, String)> {
    text.to_lowercase()
        .split(|c: char| !(c.is_alphanumeric() || c == '\''))
        .map(|w| w.trim_matches('\''))
        .filter(|w| !w.is_empty())
        .map(|w| match LEXICON.iter().find(|(word, _, _)| *word == w) {
            Some((word, tag, lemma)) => {
                let lemmatise = (*tag == "NOUN" || *tag == "VERB") && *word != "left";
                ((if lemmatise { *lemma } else { *word }).to_owned(), (*tag).to_owned())
            }
            None => (w.to_owned(), "OTHER".to_owned()),
        })
        .collect()
}

/// The `texts/ID.txt` line of a caption: a HumanML3D line (with `#`) is checked and kept; plain
/// text is tagged ([`tag_words`]) and describes the whole clip. `Err` is the problem, without a
/// location.
pub fn caption_line(caption: &str) -> std::result::Result<String, String> {
    let caption = caption.trim();
    if caption.contains('#') {
        return m2dm_core::dataset::Caption::parse(caption)
            .map(|c| c.to_line())
            .map_err(|e| format!("not a HumanML3D caption line (caption#word/POS ...#start#end): {e}"));
    }
    let tokens = tag_words(caption);
    if tokens.is_empty() {
        return Err(format!("caption `{caption}` has no words"));
    }
    let tokens: Vec<String> = tokens.iter().map(|(w, t)| format!("{w}/{t}")).collect();
    Ok(format!("{caption}#{}#0.0#0.0", tokens.join(" ")))
}

/// Caption lines of a text file, one caption a line (blank lines skipped).
fn read_caption_lines(path: &Path) -> Result<Vec<String>> {
    let text =
        std::fs::read_to_string(path).map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
    let mut lines = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        lines.push(caption_line(l).map_err(|problem| m2dm_core::Error::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            problem,
        })?);
    }
    Ok(lines)
}

/// The captions of a `STEM<TAB>caption` file, by stem.
fn read_captions_file(path: &Path) -> Result<BTreeMap<String, Vec<String>>> {
    let text =
        std::fs::read_to_string(path).map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() || l.trim_start().starts_with('#') {
            continue;
        }
        let err = |problem: String| m2dm_core::Error::Parse { path: path.to_path_buf(), line: i + 1, problem };
        let (stem, caption) =
            l.split_once('\t').ok_or_else(|| err("expected `STEM<TAB>caption` (no tab on the line)".into()))?;
        let stem = stem.trim();
        let stem = stem.strip_suffix(".bvh").or_else(|| stem.strip_suffix(".BVH")).unwrap_or(stem);
        let id: String = stem.chars().map(|c| if c.is_whitespace() { '_' } else { c }).collect();
        out.entry(id).or_default().push(caption_line(caption).map_err(err)?);
    }
    Ok(out)
}

/// Write a text file atomically.
fn write_text(path: &Path, text: &str) -> Result<()> {
    Ok(npy::write_atomic(path, text.as_bytes())?)
}

/// Build a dataset in `out` from the BVH files under `bvh_dir` (see the [module documentation](self)).
/// Files in `out` of the same names are replaced, others are left alone.
///
/// # Errors
/// [`m2dm_core::Error::Invalid`] for fewer than three files, duplicate ids or clips without captions;
/// [`m2dm_core::Error::Parse`] for a bad caption line; any error of importing a file, naming it.
pub fn write_dataset(bvh_dir: &Path, out: &Path, options: &DatasetOptions) -> Result<DatasetReport> {
    let files = find_bvh_files(bvh_dir)?;
    let invalid = |what: String, problem: String| m2dm_core::Error::Invalid { what, problem };
    if files.len() < 3 {
        return Err(invalid(
            bvh_dir.display().to_string(),
            format!("{} .bvh file(s); a dataset needs at least 3 (one clip per split)", files.len()),
        )
        .into());
    }
    let ids: Vec<String> = files.iter().map(|f| clip_id(f)).collect();
    let mut first: BTreeMap<&str, &Path> = BTreeMap::new();
    for (id, f) in ids.iter().zip(&files) {
        if let Some(other) = first.insert(id, f) {
            return Err(invalid(
                f.display().to_string(),
                format!("clip id `{id}` is also the id of {} (ids are file stems)", other.display()),
            )
            .into());
        }
    }

    // Captions first: a missing caption fails before any work.
    let mut unused_captions = Vec::new();
    let captions: Vec<Vec<String>> = match &options.captions {
        CaptionSource::File(path) => {
            let mut by_stem = read_captions_file(path)?;
            let found: Vec<Vec<String>> = ids.iter().map(|id| by_stem.remove(id).unwrap_or_default()).collect();
            unused_captions = by_stem.into_keys().collect();
            found
        }
        source => files
            .iter()
            .zip(&ids)
            .map(|(f, id)| {
                let path = match source {
                    CaptionSource::Dir(d) => d.join(format!("{id}.txt")),
                    _ => f.with_extension("txt"),
                };
                if path.is_file() { read_caption_lines(&path) } else { Ok(Vec::new()) }
            })
            .collect::<Result<_>>()?,
    };
    let uncaptioned: Vec<String> =
        files.iter().zip(&captions).filter(|(_, c)| c.is_empty()).map(|(f, _)| f.display().to_string()).collect();
    if !uncaptioned.is_empty() {
        let expected = match &options.captions {
            CaptionSource::Beside => "a STEM.txt beside each STEM.bvh".to_owned(),
            CaptionSource::Dir(d) => format!("{}/STEM.txt", d.display()),
            CaptionSource::File(f) => format!("STEM<TAB>caption lines in {}", f.display()),
        };
        return Err(invalid(
            format!("captions ({expected})"),
            format!("{} clip(s) have none: {}", uncaptioned.len(), uncaptioned.join(", ")),
        )
        .into());
    }

    let layout = MotionLayout::HUMANML3D;
    for sub in [FEATURES_DIR, JOINTS_DIR, TEXTS_DIR] {
        let d = out.join(sub);
        std::fs::create_dir_all(&d)
            .map_err(|source| Error::Core(m2dm_core::Error::Write { path: d.clone(), source }))?;
    }
    let mut all_features: Vec<Features> = Vec::with_capacity(files.len());
    let mut manifest = Vec::with_capacity(files.len());
    let mut maps: BTreeMap<String, usize> = BTreeMap::new();
    let mut out_of_range = Vec::new();
    for ((file, id), lines) in files.iter().zip(&ids).zip(&captions) {
        let imported = super::import_file(file, options.map.as_ref())?;
        let f = imported.features.clone().into_array();
        npy::write_f32(&features_path(out, id), &f.shape, &f.data)?;
        let j = imported.joints.clone().into_array();
        npy::write_f32(&joints_path(out, id), &j.shape, &j.data)?;
        write_text(&texts_path(out, id), &(lines.join("\n") + "\n"))?;
        let frames = imported.features.frames();
        if !layout.keeps_length(frames) {
            out_of_range.push((id.clone(), frames));
        }
        *maps.entry(imported.map.clone()).or_default() += 1;
        manifest.push(serde_json::json!({
            "id": id,
            "source": file.strip_prefix(bvh_dir).unwrap_or(file).display().to_string(),
            "map": imported.map,
            "source_frames": imported.source_frames,
            "source_fps": imported.source_fps,
            "frames": frames,
            "filled_in": imported.filled_in,
            "captions": lines.len(),
        }));
        all_features.push(imported.features);
    }
    let mut stats = MeanStd::compute(&layout, &all_features)?;
    let constant_dims = stats.unit_std_for_constant_dims();
    stats.save(out)?;

    let splits = split_ids(&ids, options.split, options.seed);
    for (name, split) in ["train.txt", "val.txt", "test.txt"].iter().zip(&splits) {
        write_text(&out.join(name), &split.iter().map(|id| format!("{id}\n")).collect::<String>())?;
    }
    let report = DatasetReport {
        clips: files.len(),
        frames: all_features.iter().map(Features::frames).sum(),
        captions: captions.iter().map(Vec::len).sum(),
        splits: [splits[0].len(), splits[1].len(), splits[2].len()],
        maps,
        out_of_range,
        unused_captions,
        constant_dims,
    };
    let json = serde_json::json!({
        "generator": "m2dm data from-bvh",
        "bvh_dir": bvh_dir.display().to_string(),
        "split": options.split,
        "seed": options.seed,
        "clips": manifest,
    });
    let text = serde_json::to_string_pretty(&json).map_err(|e| invalid("from_bvh.json".into(), e.to_string()))?;
    write_text(&out.join("from_bvh.json"), &(text + "\n"))?;
    Ok(report)
}

/// Split `ids` into train, val and test by `proportions` after a seeded shuffle: val and test get
/// `round(n · p)` clips but at least one each, train the rest (at least one); each split sorted.
fn split_ids(ids: &[String], proportions: [f64; 3], seed: u64) -> [Vec<String>; 3] {
    let n = ids.len();
    let count = |p: f64| ((n as f64 * p).round() as usize).max(1);
    let val = count(proportions[1]).min(n.saturating_sub(2));
    let test = count(proportions[2]).min(n.saturating_sub(1 + val));
    let mut shuffled = ids.to_vec();
    shuffled.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let train = n - val - test;
    let mut out = [shuffled[..train].to_vec(), shuffled[train..train + val].to_vec(), shuffled[train + val..].to_vec()];
    for s in &mut out {
        s.sort();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_captions_are_tagged_and_tagged_lines_kept() {
        let line = caption_line("A person walks forward, then waves his left hand.").unwrap();
        assert_eq!(
            line,
            "A person walks forward, then waves his left hand.#a/DET person/NOUN walk/VERB forward/ADV then/ADV \
             wave/VERB his/DET left/ADJ hand/NOUN#0.0#0.0"
        );
        let parsed = m2dm_core::dataset::Caption::parse(&line).unwrap();
        assert!(parsed.is_whole_clip());
        assert_eq!(
            caption_line("someone pirouettes").unwrap(),
            "someone pirouettes#someone/PRON pirouettes/OTHER#0.0#0.0"
        );
        let tagged = "a man jumps.#a/DET man/NOUN jump/VERB#1.5#3.0";
        assert_eq!(caption_line(tagged).unwrap(), tagged);
        assert!(caption_line("a man#jumps#1#2").unwrap_err().contains("word/POS"));
        assert!(caption_line(" ... ").unwrap_err().contains("no words"));
    }

    #[test]
    fn splits_follow_the_proportions_and_are_never_empty() {
        let ids: Vec<String> = (0..20).map(|i| format!("c{i:02}")).collect();
        let s = split_ids(&ids, [0.8, 0.1, 0.1], 3);
        assert_eq!([s[0].len(), s[1].len(), s[2].len()], [16, 2, 2]);
        let mut all: Vec<String> = s.concat();
        all.sort();
        assert_eq!(all, ids);
        assert_eq!(split_ids(&ids, [0.8, 0.1, 0.1], 3), s, "seeded");
        assert_ne!(split_ids(&ids, [0.8, 0.1, 0.1], 4), s);
        let s = split_ids(&ids[..3], [0.98, 0.01, 0.01], 0);
        assert_eq!([s[0].len(), s[1].len(), s[2].len()], [1, 1, 1]);
        assert_eq!(parse_split("8,1,1").unwrap(), [0.8, 0.1, 0.1]);
        for bad in ["0.8,0.2", "0.8,0.2,0", "a,b,c", "1,-1,1"] {
            assert!(parse_split(bad).is_err(), "{bad}");
        }
    }
}
