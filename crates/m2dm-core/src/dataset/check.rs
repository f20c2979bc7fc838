//! `data check`: validate a dataset directory and report every problem with its file (and line).
//!
//! The per-clip reading here ([`read_clip`]) is also what the loader uses, so a clip the checker flags is
//! exactly a clip the loader skips. Each file is read once; clips are read on all cores.

use std::collections::{BTreeSet, HashMap};
use std::fmt;
use std::fs;
use std::io::ErrorKind;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use super::texts::{Caption, parse_captions};
use super::{FEATURES_DIR, JOINTS_DIR, Split, TEXTS_DIR, features_path, joints_path, texts_path};
use crate::array::Features;
use crate::error::{Error, NpyProblem, Result};
use crate::layout::{DatasetKind, MotionLayout};
use crate::npy;

/// What kind of problem a [`Problem`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum ProblemKind {
    /// A required file or directory does not exist.
    MissingFile,
    /// A file exists but cannot be read (permissions, not UTF-8, ...).
    Unreadable,
    /// A `.npy` file is corrupt: bad header, wrong dtype, Fortran order, truncated or over-long data.
    CorruptNpy,
    /// A `.npy` array has the wrong shape (feature width, joint count, no frames).
    WrongShape,
    /// A `.npy` array holds NaN or infinite values.
    NonFinite,
    /// A caption line is malformed, or a caption file holds no caption.
    BadCaption,
    /// A split lists an id with no feature file.
    MissingMotion,
    /// A split file lists no ids.
    EmptySplit,
    /// A split lists an id that is not a plain file name (empty after trimming, `..`, or with a `/`).
    BadId,
    /// A split lists an id twice.
    DuplicateId,
    /// An id is listed in more than one split.
    SplitOverlap,
    /// The normalisation statistics are unusable (a negative, zero or near-zero standard deviation).
    BadStats,
    /// The joint positions and the features of a clip have different frame counts.
    FrameMismatch,
    /// Anything else.
    Other,
}

impl ProblemKind {
    /// A short kebab-case name, for summaries.
    pub const fn name(self) -> &'static str {
        match self {
            ProblemKind::MissingFile => "missing-file",
            ProblemKind::Unreadable => "unreadable",
            ProblemKind::CorruptNpy => "corrupt-npy",
            ProblemKind::WrongShape => "wrong-shape",
            ProblemKind::NonFinite => "non-finite",
            ProblemKind::BadCaption => "bad-caption",
            ProblemKind::MissingMotion => "missing-motion",
            ProblemKind::EmptySplit => "empty-split",
            ProblemKind::BadId => "bad-id",
            ProblemKind::DuplicateId => "duplicate-id",
            ProblemKind::SplitOverlap => "split-overlap",
            ProblemKind::BadStats => "bad-stats",
            ProblemKind::FrameMismatch => "frame-mismatch",
            ProblemKind::Other => "other",
        }
    }
}

impl fmt::Display for ProblemKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One problem found in a dataset directory.
#[derive(Clone, Debug, PartialEq)]
pub struct Problem {
    /// What kind of problem it is.
    pub kind: ProblemKind,
    /// The file at fault.
    pub path: PathBuf,
    /// The 1-based line, for text files.
    pub line: Option<usize>,
    /// What is wrong, without the location.
    pub message: String,
}

impl Problem {
    /// A problem of `kind` in `path`.
    pub fn new(kind: ProblemKind, path: impl Into<PathBuf>, message: impl Into<String>) -> Problem {
        Problem { kind, path: path.into(), line: None, message: message.into() }
    }

    /// The problem an [`Error`] describes; `path` is used when the error names no file.
    pub fn from_error(error: &Error, path: &Path) -> Problem {
        match error {
            Error::Read { path, source } if source.kind() == ErrorKind::NotFound => {
                Problem::new(ProblemKind::MissingFile, path, "file does not exist")
            }
            Error::Read { path, source } => {
                Problem::new(ProblemKind::Unreadable, path, format!("cannot read: {source}"))
            }
            Error::Npy { path, problem } => {
                let kind = match problem {
                    NpyProblem::Shape { .. } => ProblemKind::WrongShape,
                    NpyProblem::NonFinite { .. } => ProblemKind::NonFinite,
                    _ => ProblemKind::CorruptNpy,
                };
                Problem::new(kind, path, problem.to_string())
            }
            Error::Parse { path, line, problem } => Problem {
                kind: ProblemKind::BadCaption,
                path: path.clone(),
                line: Some(*line),
                message: problem.clone(),
            },
            other => Problem::new(ProblemKind::Other, path, other.to_string()),
        }
    }

    fn at_line(mut self, line: usize) -> Problem {
        self.line = Some(line);
        self
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Totals over the readable clips of a checked directory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CheckSummary {
    /// Frame rate of the layout, for [`CheckSummary::hours`].
    pub fps: f32,
    /// Feature files that read cleanly.
    pub clips: usize,
    /// Frames over those clips.
    pub frames: usize,
    /// Well-formed caption lines of those clips.
    pub captions: usize,
    /// Of the captions, those that name a sub-clip.
    pub sub_clip_captions: usize,
    /// Clips that pass the standard length filter.
    pub in_length_range: usize,
    /// Readable clips listed in no split.
    pub unlisted: usize,
    /// Ids listed in each split file that could be read.
    pub split_ids: Vec<(Split, usize)>,
}

impl CheckSummary {
    /// Hours of motion: `frames / fps / 3600`.
    pub fn hours(&self) -> f64 {
        if self.fps > 0.0 { self.frames as f64 / f64::from(self.fps) / 3600.0 } else { 0.0 }
    }
}

/// The result of [`check_dir`]: every problem found, and a summary of what was readable.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckReport {
    /// The checked directory.
    pub dir: PathBuf,
    /// The dataset convention it was checked against.
    pub kind: DatasetKind,
    /// Every problem, in order: statistics, splits, then clips by id.
    pub problems: Vec<Problem>,
    /// Totals.
    pub summary: CheckSummary,
}

/// How many problems `Display` lists (the alternate form `{:#}` lists all).
const SHOWN_PROBLEMS: usize = 50;

impl CheckReport {
    /// Whether no problem was found.
    pub fn is_ok(&self) -> bool {
        self.problems.is_empty()
    }

    /// Number of problems of `kind`.
    pub fn count(&self, kind: ProblemKind) -> usize {
        self.problems.iter().filter(|p| p.kind == kind).count()
    }

    /// The problems whose file is `path`.
    pub fn problems_in<'a>(&'a self, path: &'a Path) -> impl Iterator<Item = &'a Problem> + 'a {
        self.problems.iter().filter(move |p| p.path == path)
    }
}

impl fmt::Display for CheckReport {
    /// A human summary; `{:#}` lists every problem instead of the first 50.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.summary;
        writeln!(f, "dataset {} ({})", self.dir.display(), self.kind)?;
        writeln!(
            f,
            "  {} clips, {} frames ({:.2} h at {} fps), {} captions ({} of sub-clips)",
            s.clips,
            s.frames,
            s.hours(),
            s.fps,
            s.captions,
            s.sub_clip_captions
        )?;
        writeln!(f, "  {} clips in the length range, {} in no split", s.in_length_range, s.unlisted)?;
        let splits: Vec<String> = s.split_ids.iter().map(|(split, n)| format!("{split} {n} ids")).collect();
        writeln!(f, "  splits: {}", if splits.is_empty() { "none readable".to_owned() } else { splits.join(", ") })?;
        if self.problems.is_empty() {
            return write!(f, "  no problems");
        }
        let mut by_kind: Vec<(ProblemKind, usize)> = Vec::new();
        for p in &self.problems {
            match by_kind.iter_mut().find(|(k, _)| *k == p.kind) {
                Some((_, n)) => *n += 1,
                None => by_kind.push((p.kind, 1)),
            }
        }
        by_kind.sort();
        let kinds: Vec<String> = by_kind.iter().map(|(k, n)| format!("{n} {k}")).collect();
        writeln!(f, "  {} problems: {}", self.problems.len(), kinds.join(", "))?;
        let shown = if f.alternate() { self.problems.len() } else { SHOWN_PROBLEMS.min(self.problems.len()) };
        for p in &self.problems[..shown] {
            writeln!(f, "    {p}")?;
        }
        if shown < self.problems.len() {
            writeln!(f, "    ... and {} more", self.problems.len() - shown)?;
        }
        Ok(())
    }
}

/// The non-blank lines of a split file, trimmed, with their 1-based line numbers.
pub(crate) fn read_split(path: &Path) -> Result<Vec<(usize, String)>> {
    let contents = fs::read_to_string(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    Ok(contents
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i + 1, l.trim().to_owned()))
        .collect())
}

/// The message of a [`ProblemKind::BadId`].
pub(crate) fn bad_id_message(id: &str) -> String {
    format!(
        "id `{id}` is not a clip name: ids name files in {FEATURES_DIR}/ and {TEXTS_DIR}/, so they cannot hold `/` or \
         be `..`"
    )
}

/// What reading one clip's feature and caption files gave.
pub(crate) struct ClipFiles {
    /// The features, if they read cleanly.
    pub features: Option<Features>,
    /// The well-formed captions.
    pub captions: Vec<Caption>,
    /// The caption file's text, when it was read.
    pub caption_text: Option<String>,
    /// Everything wrong with the clip's files; the clip is unusable when this is not empty.
    pub problems: Vec<Problem>,
}

/// Read and check the features and (when `with_texts`) the captions of clip `id`.
pub(crate) fn read_clip(dir: &Path, layout: &MotionLayout, id: &str, with_texts: bool) -> ClipFiles {
    let mut problems = Vec::new();
    let path = features_path(dir, id);
    let features = match npy::read_features(&path, layout.dim()) {
        Ok(f) if f.frames() == 0 => {
            problems.push(Problem::new(ProblemKind::WrongShape, &path, "the clip has no frames"));
            None
        }
        Ok(f) => Some(f),
        Err(e) => {
            problems.push(Problem::from_error(&e, &path));
            None
        }
    };
    let mut captions = Vec::new();
    let mut caption_text = None;
    // A clip without features is only that; its captions are not worth reporting on.
    let no_motion = matches!(problems.first(), Some(p) if p.kind == ProblemKind::MissingFile);
    if with_texts && !no_motion {
        let path = texts_path(dir, id);
        match fs::read_to_string(&path) {
            Ok(contents) => {
                let (good, bad) = parse_captions(&path, &contents);
                if good.is_empty() && bad.is_empty() {
                    problems.push(Problem::new(ProblemKind::BadCaption, &path, "no captions in the file"));
                }
                problems.extend(bad.iter().map(|e| Problem::from_error(e, &path)));
                captions = good;
                caption_text = Some(contents);
            }
            Err(source) => problems.push(Problem::from_error(&Error::Read { path: path.clone(), source }, &path)),
        }
    }
    ClipFiles { features, captions, caption_text, problems }
}

/// Problems of the caption spans of a clip of `frames` frames that the loader tolerates as HumanML3D's does, but
/// that are almost certainly mistakes: a span with `nan` on one side only (read as 0), and a span that reaches past
/// the clip's last frame (the loader cuts it).
fn span_problems(path: &Path, text: &str, captions: &[Caption], layout: &MotionLayout, frames: usize) -> Vec<Problem> {
    let lines: Vec<&str> = text.lines().collect();
    let mut problems = Vec::new();
    for c in captions {
        let Some(span) = c.span else { continue };
        let raw = lines.get(c.line.wrapping_sub(1)).copied().unwrap_or_default();
        let fields: Vec<&str> = raw.trim().split('#').collect();
        let nan = |f: Option<&&str>| f.is_some_and(|f| f.trim().eq_ignore_ascii_case("nan"));
        if let [.., start, end] = fields.as_slice()
            && nan(Some(start)) != nan(Some(end))
        {
            let msg = format!("the span `{}#{}` has nan on one side only (read as 0)", start.trim(), end.trim());
            problems.push(Problem::new(ProblemKind::BadCaption, path, msg).at_line(c.line));
            continue;
        }
        let fps = f64::from(layout.fps);
        let (start, end) = ((span.start * fps).floor(), (span.end * fps).floor());
        if start >= frames as f64 || end > frames as f64 {
            let msg = format!(
                "the span {}..{} s (frames {start}..{end}) reaches past the clip's end ({frames} frames, {:.2} s)",
                span.start,
                span.end,
                frames as f64 / fps
            );
            problems.push(Problem::new(ProblemKind::BadCaption, path, msg).at_line(c.line));
        }
    }
    problems
}

/// `f` over `items` on all cores, results in order. Falls back to one thread for small inputs.
pub(crate) fn par_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(16).min(items.len() / 8 + 1);
    if threads <= 1 {
        return items.iter().map(f).collect();
    }
    let next = AtomicUsize::new(0);
    let mut slots: Vec<Option<R>> = std::iter::repeat_with(|| None).take(items.len()).collect();
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(item) = items.get(i) else { break };
                        done.push((i, f(item)));
                    }
                    done
                })
            })
            .collect();
        for worker in workers {
            match worker.join() {
                Ok(done) => done.into_iter().for_each(|(i, r)| slots[i] = Some(r)),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
    });
    slots.into_iter().flatten().collect()
}

/// The ids of the `.npy` files in `dir/sub`, sorted; `None` (with a problem) when it cannot be listed.
fn list_ids(dir: &Path, sub: &str, problems: &mut Vec<Problem>) -> Option<BTreeSet<String>> {
    let path = dir.join(sub);
    let entries = match fs::read_dir(&path) {
        Ok(entries) => entries,
        Err(source) => {
            problems.push(Problem::from_error(&Error::Read { path: path.clone(), source }, &path));
            return None;
        }
    };
    let mut ids = BTreeSet::new();
    for entry in entries {
        match entry {
            Ok(entry) => {
                let name = entry.file_name();
                let name = name.to_string_lossy();
                if let Some(id) = name.strip_suffix(".npy")
                    && !id.is_empty()
                    && !id.starts_with('.')
                {
                    ids.insert(id.to_owned());
                }
            }
            Err(source) => {
                problems.push(Problem::from_error(&Error::Read { path: path.clone(), source }, &path));
            }
        }
    }
    Some(ids)
}

/// Check `Mean.npy` and `Std.npy`, each on its own (the same checks as [`MeanStd::load`]).
///
/// [`MeanStd::load`]: crate::normalize::MeanStd::load
fn check_stats(dir: &Path, layout: &MotionLayout, problems: &mut Vec<Problem>) {
    for name in ["Mean.npy", "Std.npy"] {
        let path = dir.join(name);
        match npy::read_vector(&path, layout.dim()) {
            Ok(v) => {
                if name == "Std.npy"
                    && let Some(msg) = crate::normalize::bad_std(&v)
                {
                    problems.push(Problem::new(ProblemKind::BadStats, &path, msg));
                }
            }
            Err(e) => problems.push(Problem::from_error(&e, &path)),
        }
    }
}

/// Check a dataset directory: `Mean.npy`/`Std.npy`, the three split files, and every clip of
/// `new_joint_vecs/` with its caption file (and its `new_joints/` file when that directory exists).
///
/// Goes on past bad files and reports every problem with its file (and line, for text files). Fails only
/// when `dir` itself is not a readable directory.
pub fn check_dir(dir: &Path, kind: DatasetKind) -> Result<CheckReport> {
    let layout = kind.layout();
    let meta = fs::metadata(dir).map_err(|source| Error::Read { path: dir.to_path_buf(), source })?;
    if !meta.is_dir() {
        return Err(Error::invalid(dir.display().to_string(), "not a directory"));
    }
    let mut problems = Vec::new();
    let mut summary = CheckSummary { fps: layout.fps, ..CheckSummary::default() };
    check_stats(dir, &layout, &mut problems);

    // Feature files present; None when new_joint_vecs/ itself is missing (one problem, not one per id).
    let mut clip_problems = Vec::new();
    let motion_ids = list_ids(dir, FEATURES_DIR, &mut clip_problems);
    let texts_present = dir.join(TEXTS_DIR).is_dir();
    if !texts_present && motion_ids.as_ref().is_some_and(|ids| !ids.is_empty()) {
        clip_problems.push(Problem::new(ProblemKind::MissingFile, dir.join(TEXTS_DIR), "directory does not exist"));
    }

    // Splits.
    let mut listed_in: HashMap<String, Split> = HashMap::new();
    for split in Split::ALL {
        let path = split.path(dir);
        let ids = match read_split(&path) {
            Ok(ids) => ids,
            Err(e) => {
                problems.push(Problem::from_error(&e, &path));
                continue;
            }
        };
        summary.split_ids.push((split, ids.len()));
        if ids.is_empty() {
            problems.push(Problem::new(ProblemKind::EmptySplit, &path, "the split lists no ids"));
        }
        let mut seen: HashMap<&str, usize> = HashMap::new();
        for (line, id) in &ids {
            if !super::is_valid_id(id) {
                problems.push(Problem::new(ProblemKind::BadId, &path, bad_id_message(id)).at_line(*line));
                continue;
            }
            if let Some(first) = seen.insert(id, *line) {
                let msg = format!("id `{id}` is listed again (first on line {first})");
                problems.push(Problem::new(ProblemKind::DuplicateId, &path, msg).at_line(*line));
                continue;
            }
            match listed_in.get(id) {
                Some(other) => {
                    let msg = format!("id `{id}` is also listed in {other}.txt");
                    problems.push(Problem::new(ProblemKind::SplitOverlap, &path, msg).at_line(*line));
                }
                None => {
                    listed_in.insert(id.clone(), split);
                }
            }
            if let Some(motion) = &motion_ids
                && !motion.contains(id)
            {
                let msg = format!("id `{id}` has no motion file {FEATURES_DIR}/{id}.npy");
                problems.push(Problem::new(ProblemKind::MissingMotion, &path, msg).at_line(*line));
            }
        }
    }

    // Clips: each file read once, on all cores.
    let ids: Vec<String> = motion_ids.unwrap_or_default().into_iter().collect();
    let joints_present = dir.join(JOINTS_DIR).is_dir();
    let results = par_map(&ids, |id| {
        let mut clip = read_clip(dir, &layout, id, texts_present);
        if let (Some(features), Some(text)) = (&clip.features, &clip.caption_text) {
            let spans = span_problems(&texts_path(dir, id), text, &clip.captions, &layout, features.frames());
            clip.problems.extend(spans);
        }
        if joints_present && let Some(features) = &clip.features {
            let path = joints_path(dir, id);
            match npy::read_joints(&path, layout.joints) {
                Ok(j) if j.frames() != features.frames() => {
                    let msg = format!("{} frames, but {FEATURES_DIR}/{id}.npy has {}", j.frames(), features.frames());
                    clip.problems.push(Problem::new(ProblemKind::FrameMismatch, &path, msg));
                }
                Ok(_) => {}
                Err(e) => clip.problems.push(Problem::from_error(&e, &path)),
            }
        }
        (clip.features.map(|f| f.frames()), clip.captions, clip.problems)
    });
    for (id, (frames, captions, clip_probs)) in ids.iter().zip(results) {
        if let Some(frames) = frames {
            summary.clips += 1;
            summary.frames += frames;
            summary.in_length_range += usize::from(layout.keeps_length(frames));
            summary.unlisted += usize::from(!listed_in.contains_key(id));
        }
        summary.captions += captions.len();
        summary.sub_clip_captions += captions.iter().filter(|c| !c.is_whole_clip()).count();
        clip_problems.extend(clip_probs);
    }
    problems.extend(clip_problems);
    Ok(CheckReport { dir: dir.to_path_buf(), kind, problems, summary })
}

#[cfg(test)]
mod tests {
    use super::super::testdata::{Corruption, TestDir};
    use super::*;

    #[test]
    fn a_clean_dir_has_no_problems_and_a_summary() {
        let t = TestDir::new("check-clean", &[]);
        let r = check_dir(t.path(), DatasetKind::HumanMl3d).unwrap();
        assert!(r.is_ok(), "{r:#}");
        let s = &r.summary;
        assert_eq!(s.clips, t.clips.len());
        let frames: usize = t.clips.iter().map(|c| c.frames).sum();
        assert_eq!(s.frames, frames);
        assert!((s.hours() - frames as f64 / 20.0 / 3600.0).abs() < 1e-12);
        assert_eq!(s.captions, t.clips.iter().map(|c| c.captions.len()).sum::<usize>());
        assert_eq!(s.sub_clip_captions, 3);
        assert_eq!(s.unlisted, 0);
        assert_eq!(s.split_ids, vec![(Split::Train, 6), (Split::Val, 1), (Split::Test, 1)]);
        let text = r.to_string();
        assert!(text.contains(&format!("{} clips, {frames} frames", t.clips.len())) && text.contains("no problems"));
    }

    #[test]
    fn every_corruption_is_reported_with_its_file() {
        let t = TestDir::new("check-bad", &Corruption::ALL);
        let r = check_dir(t.path(), DatasetKind::HumanMl3d).unwrap();
        assert!(!r.is_ok());
        let d = t.path();
        let expect = |kind: ProblemKind, path: PathBuf, line: Option<usize>, needle: &str| {
            let found = r.problems_in(&path).find(|p| p.kind == kind);
            let p = found.unwrap_or_else(|| panic!("no {kind} for {}:\n{r:#}", path.display()));
            assert_eq!(p.line, line, "{p}");
            assert!(p.to_string().contains(needle), "{p}");
            assert!(p.to_string().starts_with(&path.display().to_string()), "{p}");
        };
        expect(ProblemKind::CorruptNpy, features_path(d, "000001"), None, "truncated");
        expect(ProblemKind::NonFinite, features_path(d, "000002"), None, "not finite");
        expect(ProblemKind::WrongShape, features_path(d, "000003"), None, "(T, 263)");
        expect(ProblemKind::MissingFile, texts_path(d, "000004"), None, "does not exist");
        expect(ProblemKind::BadCaption, texts_path(d, "000005"), Some(2), "token 1 `walk`");
        expect(ProblemKind::MissingMotion, Split::Train.path(d), Some(7), "new_joint_vecs/999999.npy");
        expect(ProblemKind::EmptySplit, Split::Val.path(d), None, "no ids");
        expect(ProblemKind::MissingFile, d.join("Std.npy"), None, "does not exist");
        expect(ProblemKind::FrameMismatch, joints_path(d, "000006"), None, "frames");
        assert_eq!(r.problems.len(), 9, "{r:#}");
        // The good clip still counts; the bad ones do not.
        assert_eq!(r.summary.clips, t.clips.len() - 3);
        let text = r.to_string();
        assert!(text.contains("9 problems") && text.contains("000005.txt:2: token 1"), "{text}");
    }

    #[test]
    fn split_level_problems() {
        let t = TestDir::new("check-splits", &[]);
        let d = t.path();
        fs::write(Split::Test.path(d), "000006\n000001\n000006\n").unwrap();
        fs::remove_file(Split::Val.path(d)).unwrap();
        let r = check_dir(d, DatasetKind::HumanMl3d).unwrap();
        assert_eq!(r.count(ProblemKind::SplitOverlap), 1, "{r:#}");
        assert_eq!(r.count(ProblemKind::DuplicateId), 1, "{r:#}");
        assert_eq!(r.problems_in(&Split::Test.path(d)).filter_map(|p| p.line).collect::<Vec<_>>(), vec![2, 3]);
        assert_eq!(r.count(ProblemKind::MissingFile), 1);
        assert_eq!(r.problems_in(&Split::Val.path(d)).count(), 1);
        assert!(check_dir(&d.join("nope"), DatasetKind::HumanMl3d).is_err());
        assert!(check_dir(&d.join("train.txt"), DatasetKind::HumanMl3d).is_err());
    }

    #[test]
    fn zero_std_bad_ids_and_suspicious_spans_are_problems() {
        let t = TestDir::new("check-suspicious", &[]);
        let d = t.path();
        let mut std = crate::npy::read_f32(&d.join("Std.npy")).unwrap().data;
        std[7] = 0.0;
        crate::npy::write_f32(&d.join("Std.npy"), &[std.len()], &std).unwrap();
        let train = fs::read_to_string(Split::Train.path(d)).unwrap();
        fs::write(Split::Train.path(d), format!("{train}../new_joint_vecs/000001\n")).unwrap();
        // 000001 has 150 frames (7.5 s): a span to 9 s reaches past its end; `nan#3.0` is one-sided.
        let text = texts_path(d, "000001");
        let mut captions = fs::read_to_string(&text).unwrap();
        captions.push_str(
            "a person sits.#a/DET person/NOUN sit/VERB#5.0#9.0\na person waves.#a/DET person/NOUN wave/VERB#nan#3.0\n",
        );
        fs::write(&text, captions).unwrap();
        let r = check_dir(d, DatasetKind::HumanMl3d).unwrap();
        let stats = r.problems.iter().find(|p| p.kind == ProblemKind::BadStats).expect("zero std");
        assert!(stats.message.contains("dim 7") && stats.message.contains("zero or near zero"), "{stats}");
        let id = r.problems.iter().find(|p| p.kind == ProblemKind::BadId).expect("bad id");
        assert_eq!(id.line, Some(train.lines().count() + 1));
        assert!(id.message.contains("not a clip name"), "{id}");
        let lines: Vec<Option<usize>> = r.problems_in(&text).map(|p| p.line).collect();
        assert_eq!(lines, vec![Some(3), Some(4)], "{r:#}");
        assert_eq!(r.problems.len(), 4, "{r:#}");
        // The loaders refuse the zero std too.
        let e = crate::normalize::MeanStd::load(d, &MotionLayout::HUMANML3D).unwrap_err().to_string();
        assert!(e.contains("Std.npy") && e.contains("dim 7"), "{e}");
    }

    #[test]
    fn a_whole_missing_directory_is_one_problem() {
        let t = TestDir::new("check-nodirs", &[]);
        fs::remove_dir_all(t.path().join(TEXTS_DIR)).unwrap();
        let r = check_dir(t.path(), DatasetKind::HumanMl3d).unwrap();
        assert_eq!(r.problems.len(), 1, "{r:#}");
        assert_eq!(r.problems[0].path, t.path().join(TEXTS_DIR));
        fs::remove_dir_all(t.path().join(FEATURES_DIR)).unwrap();
        let r = check_dir(t.path(), DatasetKind::HumanMl3d).unwrap();
        assert_eq!(r.problems.len(), 1, "{r:#}");
        assert_eq!(r.problems[0].path, t.path().join(FEATURES_DIR));
    }

    #[test]
    fn kit_width_is_checked() {
        let t = TestDir::new("check-kit", &[]);
        let r = check_dir(t.path(), DatasetKind::Kit).unwrap();
        assert_eq!(r.count(ProblemKind::WrongShape), t.clips.len() + 2, "{r:#}");
    }

    #[test]
    fn par_map_keeps_order() {
        let v: Vec<usize> = (0..1000).collect();
        assert_eq!(par_map(&v, |x| x * 2), v.iter().map(|x| x * 2).collect::<Vec<_>>());
        assert!(par_map(&[] as &[usize], |x| *x).is_empty());
    }
}
