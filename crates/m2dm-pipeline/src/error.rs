//! The error type of the pipeline: the crates' own errors, and what goes wrong putting them together (a run that
//! is not the kind asked for, a VQ-VAE that does not fit its denoiser, a length the model cannot make).

use std::path::PathBuf;

use m2dm_core::dataset::Split;

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of the pipeline.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Data, run-directory or file errors (they name the file).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
    /// The VQ-VAE failed.
    #[error(transparent)]
    Vq(#[from] m2dm_vq::Error),
    /// The diffusion model or its sampler failed.
    #[error(transparent)]
    Diffusion(#[from] m2dm_diffusion::Error),
    /// A priority table is unusable.
    #[error(transparent)]
    Priority(#[from] m2dm_priority::Error),
    /// A metric failed.
    #[error(transparent)]
    Metrics(#[from] m2dm_eval::Error),
    /// The evaluator failed.
    #[error(transparent)]
    Evaluator(#[from] m2dm_eval::EvaluatorError),
    /// Something could not be loaded; the source says why.
    #[error("cannot load {what} {}", path.display())]
    Load {
        /// What it is, with its article ("the diffusion run").
        what: String,
        /// Where it is.
        path: PathBuf,
        /// Why it did not load.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A VQ-VAE run where a diffusion run is needed.
    #[error(
        "{} is a VQ-VAE run (from `m2dm train vq`); --model takes a diffusion run (from `m2dm train diffusion --vq \
         {}`), which holds its VQ-VAE in vq/",
        path.display(),
        path.display()
    )]
    VqRunGiven {
        /// The run.
        path: PathBuf,
    },
    /// A diffusion run whose VQ-VAE has another codebook size than its denoiser.
    #[error("{}: the diffusion model is for {denoiser} codes but its VQ-VAE has {vq}", path.display())]
    CodebookMismatch {
        /// The diffusion run.
        path: PathBuf,
        /// Codes of the denoiser.
        denoiser: usize,
        /// Codes of the VQ-VAE.
        vq: usize,
    },
    /// No model was named and the shipped one is not there.
    #[error(
        "no --model given, and the shipped default model is missing at {} (set --model RUN or M2DM_MODEL)",
        path.display()
    )]
    NoDefaultModel {
        /// Where the shipped model should be.
        path: PathBuf,
    },
    /// A file a finished VQ-VAE run has is missing.
    #[error("{} is missing: is {} a finished VQ-VAE run?", file.display(), run.display())]
    UnfinishedVqRun {
        /// The missing file.
        file: PathBuf,
        /// The run.
        run: PathBuf,
    },
    /// A caption with nothing in it.
    #[error("the text is empty; say what the motion should show, for example --text \"a person walks forward\"")]
    EmptyText,
    /// A length the model cannot make.
    #[error("--length {frames}: a length must be a multiple of {rate} frames in {rate}..={max}")]
    Length {
        /// The length asked for, frames.
        frames: usize,
        /// Frames per token.
        rate: usize,
        /// The longest motion, frames.
        max: usize,
    },
    /// An empty token sequence to decode.
    #[error("nothing to decode: the token sequence is empty")]
    NothingToDecode,
    /// The sampler ended a sequence before its first token.
    #[error("the sampler returned no token for {text:?}")]
    NoTokens {
        /// The caption.
        text: String,
    },
    /// A split could not be loaded.
    #[error("cannot load the {split} split of {}", dir.display())]
    Split {
        /// The dataset directory.
        dir: PathBuf,
        /// The split.
        split: Split,
        /// Why.
        #[source]
        source: m2dm_core::Error,
    },
    /// A split with no clip the loader could use.
    #[error("the {split} split of {} has no usable clip", dir.display())]
    EmptySplit {
        /// The dataset directory.
        dir: PathBuf,
        /// The split.
        split: Split,
    },
    /// Token files written with another VQ-VAE.
    #[error(
        "the {split} tokens come from a codebook of {found} codes, but the VQ-VAE has {expected}; run `m2dm tokenize` \
         again"
    )]
    TokenCodebook {
        /// The split.
        split: String,
        /// Codes of the VQ-VAE.
        expected: usize,
        /// Codes of the token file.
        found: usize,
    },
    /// A token file without a non-empty sequence.
    #[error("the {split} tokens of {vq_run} hold no sequence")]
    NoSequences {
        /// The split.
        split: String,
        /// The VQ-VAE run that wrote them.
        vq_run: String,
    },
    /// A plot that cannot be drawn.
    #[error("cannot plot: {0}")]
    Plot(String),
    /// Drawing or writing a motion file failed.
    #[error(transparent)]
    MotionIo(#[from] m2dm_motion_io::Error),
    /// A demo plan that cannot be run.
    #[error("demo plan: {0}")]
    DemoPlan(String),
    /// A demo output directory that is not the demo's.
    #[error("{} {problem}", dir.display())]
    DemoDir {
        /// The directory.
        dir: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// An output folder that holds something else.
    #[error("output folder {} {problem}", dir.display())]
    OutputDir {
        /// The folder.
        dir: PathBuf,
        /// What is in the way.
        problem: String,
    },
    /// A motion file to edit or continue that cannot be read.
    #[error("{what} {}{hint}", path.display())]
    SourceFile {
        /// What it is given as (`--edit`).
        what: String,
        /// The file.
        path: PathBuf,
        /// What to do about it, if anything (`: ...`).
        hint: &'static str,
        /// Why.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Evaluation settings that cannot be run.
    #[error("{0}")]
    Protocol(String),
    /// Sampling settings a run cannot use.
    #[error("invalid sampling settings for {}", path.display())]
    Sampling {
        /// The run.
        path: PathBuf,
        /// Why.
        #[source]
        source: m2dm_diffusion::Error,
    },
    /// A row of the evaluation could not be scored.
    #[error("scoring {what}")]
    Scoring {
        /// What was scored ("the static row").
        what: String,
        /// Why.
        #[source]
        source: m2dm_eval::Error,
    },
    /// A source motion to edit or continue that cannot be used.
    #[error("the source motion {0}")]
    Source(String),
    /// A span to regenerate that cannot be.
    #[error("span {span} {problem}")]
    Span {
        /// The span, frames.
        span: crate::edit::Span,
        /// What is wrong.
        problem: String,
    },
    /// A continuation length the prefix cannot be continued to.
    #[error(
        "cannot continue a prefix of {prefix} frames to {frames}: the length must be a multiple of {rate} frames, \
         longer than the prefix"
    )]
    Extend {
        /// The length asked for, frames.
        frames: usize,
        /// The prefix's frames of whole tokens.
        prefix: usize,
        /// Frames per token.
        rate: usize,
    },
    /// A timeline segment that cannot be generated.
    #[error("segment {index} ({text:?}) {problem}")]
    Segment {
        /// Its place in the timeline, from 1.
        index: usize,
        /// Its prompt.
        text: String,
        /// What is wrong.
        problem: String,
    },
    /// A timeline file that cannot be used.
    #[error("timeline {}: {problem}", path.display())]
    Timeline {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A timeline without segments.
    #[error("the timeline has no segment")]
    EmptyTimeline,
    /// A paraphrase file that is not a map from captions to paraphrases.
    #[error("{}: {problem}", path.display())]
    Paraphrases {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

/// Maps an error to an [`Error::Load`] of `what` at `path`.
pub(crate) fn loading<E>(what: &str, path: &std::path::Path) -> impl FnOnce(E) -> Error + use<E>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let (what, path) = (what.to_owned(), path.to_path_buf());
    move |source| Error::Load { what, path, source: Box::new(source) }
}
