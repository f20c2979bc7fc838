//! The text–motion dataset of one split, built as HumanML3D's `Text2MotionDataset` builds it.

use std::collections::HashMap;
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rand::Rng;

use super::check::{self, Problem, ProblemKind, par_map, read_clip};
use super::texts::Caption;
use super::{FEATURES_DIR, Split, features_path};
use crate::array::Features;
use crate::error::{Error, Result};
use crate::layout::{DatasetKind, MotionLayout};
use crate::normalize::MeanStd;

/// A clip as read from disk (or made in memory), before filtering and normalisation.
#[derive(Clone, Debug, PartialEq)]
pub struct RawClip {
    /// The clip id (file stem).
    pub id: String,
    /// Raw (unnormalised) features.
    pub features: Features,
    /// All its captions, whole-clip and sub-clip.
    pub captions: Vec<Caption>,
}

/// One training item: a whole clip with its whole-clip captions, or a sub-clip with its one caption.
#[derive(Clone, Debug)]
pub struct MotionItem {
    /// The clip id.
    pub id: String,
    /// For a sub-clip, the line of its caption in `texts/ID.txt`; `None` for a whole clip.
    pub sub_clip_line: Option<usize>,
    /// The item's frames within its clip.
    pub frames: Range<usize>,
    /// The captions (at least one).
    pub captions: Vec<Caption>,
    /// The normalised features of the whole clip, shared by its items.
    clip: Arc<Features>,
}

impl MotionItem {
    /// A readable name: the id for a whole clip, `ID[start..end]` for a sub-clip.
    pub fn name(&self) -> String {
        match self.sub_clip_line {
            None => self.id.clone(),
            Some(_) => format!("{}[{}..{}]", self.id, self.frames.start, self.frames.end),
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the item has no frames (never, for items of a [`MotionDataset`]).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Width of a frame.
    pub fn dim(&self) -> usize {
        self.clip.dim
    }

    /// The normalised features, `len() × dim()` values, frame-major.
    pub fn data(&self) -> &[f32] {
        self.window(0..self.len())
    }

    /// The normalised features of `range`, relative to the item's first frame.
    ///
    /// # Panics
    /// If `range` reaches past the item.
    pub fn window(&self, range: Range<usize>) -> &[f32] {
        assert!(range.start <= range.end && range.end <= self.len(), "window {range:?} outside 0..{}", self.len());
        let d = self.clip.dim;
        let start = self.frames.start + range.start;
        &self.clip.data[start * d..(start + range.len()) * d]
    }

    /// A random window of `window` frames (uniform offset), as the VQ-VAE trains on; `None` when the item
    /// is shorter than `window`.
    pub fn crop(&self, window: usize, rng: &mut impl Rng) -> Option<&[f32]> {
        let slack = self.len().checked_sub(window)?;
        let offset = rng.random_range(0..=slack);
        Some(self.window(offset..offset + window))
    }
}

/// A clip the loader skipped, with why.
#[derive(Clone, Debug, PartialEq)]
pub struct Skipped {
    /// The clip id.
    pub id: String,
    /// What is wrong with its files.
    pub problems: Vec<Problem>,
}

/// What loading a split kept, filtered and skipped.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoadReport {
    /// The split loaded, if read from a directory.
    pub split: Option<Split>,
    /// Ids listed (or clips given).
    pub ids: usize,
    /// Whole clips kept as items.
    pub clips: usize,
    /// Sub-clips kept as items.
    pub sub_clips: usize,
    /// Clips shorter than the layout's `min_frames` (dropped with their captions).
    pub too_short: usize,
    /// Clips of `max_frames_exclusive` frames or more (dropped with their captions).
    pub too_long: usize,
    /// Sub-clips outside the length range.
    pub sub_clips_filtered: usize,
    /// Clips kept in range that have no whole-clip caption, so are no item themselves.
    pub without_whole_caption: usize,
    /// Bad clips, skipped.
    pub skipped: Vec<Skipped>,
}

impl LoadReport {
    /// Items made: whole clips plus sub-clips.
    pub fn items(&self) -> usize {
        self.clips + self.sub_clips
    }
}

impl fmt::Display for LoadReport {
    /// A summary with the first 10 skipped clips; `{:#}` lists every one.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(split) = self.split {
            write!(f, "{split}: ")?;
        }
        write!(
            f,
            "{} ids -> {} items ({} clips, {} sub-clips); length filter dropped {} short and {} long clips and {} \
             sub-clips; {} clips have only sub-clip captions; skipped {} bad clips",
            self.ids,
            self.items(),
            self.clips,
            self.sub_clips,
            self.too_short,
            self.too_long,
            self.sub_clips_filtered,
            self.without_whole_caption,
            self.skipped.len()
        )?;
        let shown = if f.alternate() { self.skipped.len() } else { self.skipped.len().min(10) };
        for s in &self.skipped[..shown] {
            for p in &s.problems {
                write!(f, "\n  skipped {}: {p}", s.id)?;
            }
        }
        if shown < self.skipped.len() {
            write!(f, "\n  ... and {} more skipped clips", self.skipped.len() - shown)?;
        }
        Ok(())
    }
}

/// The items of one split, normalised, with the report of how they were made.
#[derive(Clone, Debug)]
pub struct MotionDataset {
    layout: MotionLayout,
    stats: MeanStd,
    items: Vec<MotionItem>,
    report: LoadReport,
}

impl MotionDataset {
    /// Load `split` of the dataset in `dir`, by the rules of the [module documentation](super).
    ///
    /// Bad clips are skipped and listed in [`MotionDataset::report`], found by the same checks as
    /// [`check_dir`](super::check_dir). Fails only when `Mean.npy`/`Std.npy` or the split file is missing,
    /// corrupt or empty.
    pub fn load(dir: &Path, kind: DatasetKind, split: Split) -> Result<MotionDataset> {
        let layout = kind.layout();
        let stats = MeanStd::load(dir, &layout)?;
        let split_path = split.path(dir);
        let ids = check::read_split(&split_path)?;
        if ids.is_empty() {
            return Err(Error::invalid(split_path.display().to_string(), "the split lists no ids"));
        }
        let mut skipped = Vec::new();
        let mut first_line: HashMap<&str, usize> = HashMap::new();
        let mut unique = Vec::with_capacity(ids.len());
        for (line, id) in &ids {
            if !super::is_valid_id(id) {
                let p = Problem {
                    line: Some(*line),
                    ..Problem::new(ProblemKind::BadId, &split_path, check::bad_id_message(id))
                };
                skipped.push(Skipped { id: id.clone(), problems: vec![p] });
                continue;
            }
            match first_line.insert(id, *line) {
                Some(first) => {
                    let msg = format!("id `{id}` is listed again (first on line {first})");
                    let p = Problem { line: Some(*line), ..Problem::new(ProblemKind::DuplicateId, &split_path, msg) };
                    skipped.push(Skipped { id: id.clone(), problems: vec![p] });
                }
                None => unique.push((*line, id.as_str())),
            }
        }
        let files = par_map(&unique, |(_, id)| read_clip(dir, &layout, id, true));
        let mut raw = Vec::with_capacity(files.len());
        for ((line, id), clip) in unique.iter().zip(files) {
            match clip.features {
                Some(features) if clip.problems.is_empty() => {
                    raw.push(RawClip { id: (*id).to_owned(), features, captions: clip.captions });
                }
                _ => {
                    let motion = features_path(dir, id);
                    let problems = clip
                        .problems
                        .into_iter()
                        .map(|p| {
                            if p.kind == ProblemKind::MissingFile && p.path == motion {
                                let msg = format!("id `{id}` has no motion file {FEATURES_DIR}/{id}.npy");
                                Problem {
                                    line: Some(*line),
                                    ..Problem::new(ProblemKind::MissingMotion, &split_path, msg)
                                }
                            } else {
                                p
                            }
                        })
                        .collect();
                    skipped.push(Skipped { id: (*id).to_owned(), problems });
                }
            }
        }
        let mut dataset = MotionDataset::from_clips(layout, stats, raw)?;
        skipped.append(&mut dataset.report.skipped);
        dataset.report.skipped = skipped;
        dataset.report.split = Some(split);
        dataset.report.ids = ids.len();
        Ok(dataset)
    }

    /// Build the items from clips already in memory (raw features), by the rules of the
    /// [module documentation](super). Clips of the wrong width or with non-finite values are skipped.
    /// Fails when `stats` do not have the layout's width.
    pub fn from_clips(
        layout: MotionLayout,
        stats: MeanStd,
        clips: impl IntoIterator<Item = RawClip>,
    ) -> Result<MotionDataset> {
        let dim = layout.dim();
        if stats.mean.len() != dim || stats.std.len() != dim {
            return Err(Error::Shape {
                what: "normalisation statistics".into(),
                expected: format!("({dim},)"),
                found: vec![stats.mean.len(), stats.std.len()],
            });
        }
        let mut report = LoadReport::default();
        let mut items = Vec::new();
        for clip in clips {
            report.ids += 1;
            let path = || PathBuf::from(FEATURES_DIR).join(format!("{}.npy", clip.id));
            if clip.features.dim != dim {
                let msg = format!("features are {} wide, expected {dim}", clip.features.dim);
                let problems = vec![Problem::new(ProblemKind::WrongShape, path(), msg)];
                report.skipped.push(Skipped { id: clip.id, problems });
                continue;
            }
            if let Some(i) = clip.features.data.iter().position(|v| !v.is_finite()) {
                let msg =
                    format!("value {} at frame {}, dim {} is not finite", clip.features.data[i], i / dim, i % dim);
                let problems = vec![Problem::new(ProblemKind::NonFinite, path(), msg)];
                report.skipped.push(Skipped { id: clip.id, problems });
                continue;
            }
            let frames = clip.features.frames();
            if frames < layout.min_frames {
                report.too_short += 1;
                continue;
            }
            if frames >= layout.max_frames_exclusive {
                report.too_long += 1;
                continue;
            }
            let mut features = clip.features;
            stats.normalize(&mut features.data);
            let features = Arc::new(features);
            let (whole, subs): (Vec<Caption>, Vec<Caption>) =
                clip.captions.into_iter().partition(Caption::is_whole_clip);
            if whole.is_empty() {
                report.without_whole_caption += 1;
            } else {
                report.clips += 1;
                items.push(MotionItem {
                    id: clip.id.clone(),
                    sub_clip_line: None,
                    frames: 0..frames,
                    captions: whole,
                    clip: Arc::clone(&features),
                });
            }
            for caption in subs {
                let Some(span) = caption.span else { continue };
                let range = span.frames(&layout, frames);
                if !layout.keeps_length(range.len()) {
                    report.sub_clips_filtered += 1;
                    continue;
                }
                report.sub_clips += 1;
                items.push(MotionItem {
                    id: clip.id.clone(),
                    sub_clip_line: Some(caption.line),
                    frames: range,
                    captions: vec![caption],
                    clip: Arc::clone(&features),
                });
            }
        }
        Ok(MotionDataset { layout, stats, items, report })
    }

    /// The feature layout.
    pub fn layout(&self) -> &MotionLayout {
        &self.layout
    }

    /// The normalisation statistics the items were normalised with (to denormalise outputs).
    pub fn stats(&self) -> &MeanStd {
        &self.stats
    }

    /// The items.
    pub fn items(&self) -> &[MotionItem] {
        &self.items
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether there are no items.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// What was kept, filtered and skipped.
    pub fn report(&self) -> &LoadReport {
        &self.report
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::super::testdata::{Corruption, TestDir, raw_value, stats};
    use super::*;

    fn names(d: &MotionDataset) -> Vec<String> {
        d.items().iter().map(MotionItem::name).collect()
    }

    #[test]
    fn loads_items_as_text2motion_dataset_does() {
        let t = TestDir::new("load-clean", &[]);
        let d = MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Train).unwrap();
        assert_eq!(names(&d), vec!["000001", "000001[50..120]", "000002", "000004[20..90]", "000005", "000007"]);
        let r = d.report();
        assert_eq!((r.ids, r.clips, r.sub_clips, r.items()), (6, 4, 2, 6));
        assert_eq!((r.too_short, r.too_long, r.sub_clips_filtered, r.without_whole_caption), (1, 0, 1, 1));
        assert!(r.skipped.is_empty(), "{r:#}");
        let lens: Vec<usize> = d.items().iter().map(MotionItem::len).collect();
        assert_eq!(lens, vec![150, 70, 61, 70, 45, 80]);
        // Captions: whole-clip ones on the clip, each sub-clip caption on its own item.
        assert_eq!(d.items()[0].captions.len(), 1);
        assert_eq!(d.items()[1].captions[0].text, "a person jumps.");
        assert_eq!(d.items()[1].sub_clip_line, Some(2));
        assert_eq!(d.items()[2].captions.len(), 2);
        assert_eq!(d.items()[3].captions[0].text, "a person turns around.");
        let text = r.to_string();
        assert!(text.starts_with("train: 6 ids -> 6 items"), "{text}");

        let val = MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Val).unwrap();
        assert!(val.is_empty());
        assert_eq!(val.report().too_long, 1);
    }

    #[test]
    fn features_are_normalised_and_sub_clips_cropped() {
        let t = TestDir::new("load-norm", &[]);
        let d = MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Train).unwrap();
        let s = stats();
        let dim = d.layout().dim();
        // Item 1 is clip 1 frames 50..120; item 3 is clip 4 frames 20..90.
        for (item, clip, first) in [(0, 1, 0), (1, 1, 50), (3, 4, 20)] {
            let it = &d.items()[item];
            assert_eq!(it.data().len(), it.len() * dim);
            for t in [0, 7, it.len() - 1] {
                for dd in [0, 5, 262] {
                    let expected = (raw_value(clip, first + t, dd) - s.mean[dd]) / s.std[dd];
                    assert_eq!(it.data()[t * dim + dd], expected, "item {item} t {t} d {dd}");
                }
            }
        }
    }

    #[test]
    fn corrupted_clips_are_skipped_with_reasons() {
        let corruptions: Vec<Corruption> =
            Corruption::ALL.into_iter().filter(|c| *c != Corruption::MissingStd).collect();
        let t = TestDir::new("load-bad", &corruptions);
        let d = MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Train).unwrap();
        assert_eq!(names(&d), vec!["000007"]);
        let r = d.report();
        let skipped: Vec<(&str, ProblemKind)> = r.skipped.iter().map(|s| (s.id.as_str(), s.problems[0].kind)).collect();
        assert_eq!(
            skipped,
            vec![
                ("000001", ProblemKind::CorruptNpy),
                ("000002", ProblemKind::NonFinite),
                ("000003", ProblemKind::WrongShape),
                ("000004", ProblemKind::MissingFile),
                ("000005", ProblemKind::BadCaption),
                ("999999", ProblemKind::MissingMotion),
            ]
        );
        assert_eq!(r.skipped[4].problems[0].line, Some(2));
        assert_eq!(r.skipped[5].problems[0].path, Split::Train.path(t.path()));
        assert!(r.to_string().contains("skipped 6 bad clips"), "{r}");
        // The checker flags exactly these clips' files.
        let c = super::super::check_dir(t.path(), DatasetKind::HumanMl3d).unwrap();
        for s in &r.skipped {
            for p in &s.problems {
                assert!(c.problems.contains(p), "{p} not reported by check_dir:\n{c:#}");
            }
        }
        // Dir-level problems are errors.
        assert!(MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Val).is_err());
        std::fs::remove_file(t.path().join("Mean.npy")).unwrap();
        let e = MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Train).unwrap_err();
        assert!(e.to_string().contains("Mean.npy"), "{e}");
    }

    #[test]
    fn from_clips_skips_bad_in_memory_clips() {
        let layout = MotionLayout::HUMANML3D;
        let cap = Caption::parse("x#x/X#0#0").unwrap();
        let good = RawClip {
            id: "a".into(),
            features: Features::new(263, vec![1.0; 263 * 50]).unwrap(),
            captions: vec![cap.clone()],
        };
        let mut nan = good.clone();
        nan.id = "b".into();
        nan.features.data[263 * 3] = f32::INFINITY;
        let narrow =
            RawClip { id: "c".into(), features: Features::new(251, vec![0.0; 251 * 50]).unwrap(), captions: vec![cap] };
        let d = MotionDataset::from_clips(layout, stats(), [good, nan, narrow]).unwrap();
        assert_eq!(d.len(), 1);
        let kinds: Vec<ProblemKind> = d.report().skipped.iter().map(|s| s.problems[0].kind).collect();
        assert_eq!(kinds, vec![ProblemKind::NonFinite, ProblemKind::WrongShape]);
        assert!(MotionDataset::from_clips(MotionLayout::KIT, stats(), []).is_err());
    }

    #[test]
    fn crop_takes_a_window_inside_the_item() {
        let t = TestDir::new("load-crop", &[]);
        let d = MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Train).unwrap();
        let item = &d.items()[1]; // 70 frames
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut offsets = std::collections::BTreeSet::new();
        for _ in 0..50 {
            let w = item.crop(64, &mut rng).unwrap();
            assert_eq!(w.len(), 64 * 263);
            let offset = (0..=6).find(|o| item.window(*o..o + 64) == w).unwrap();
            offsets.insert(offset);
        }
        assert!(offsets.len() > 3, "{offsets:?}");
        assert!(item.crop(71, &mut rng).is_none());
        assert_eq!(item.crop(70, &mut rng).unwrap(), item.data());
    }
}
