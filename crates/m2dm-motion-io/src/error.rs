//! The error type of motion I/O: importers, exporters and plots. Each variant names the file (and line), the
//! map, the skeleton or the value at fault.

use std::path::PathBuf;

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of motion import, export and plotting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read.
    #[error("cannot read {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A BVH (or captions) file is malformed.
    #[error("{}:{line}: {problem}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// A joint map file is not valid TOML of the map format.
    #[error("cannot parse the joint map {}", path.display())]
    MapFile {
        /// The map file.
        path: PathBuf,
        /// The TOML error (with its line and column).
        #[source]
        source: toml::de::Error,
    },
    /// A joint map does not fit the file, or has a bad value.
    #[error("joint map {map}: {problem}")]
    Map {
        /// The map's name (its file for a map file).
        map: String,
        /// What is wrong.
        problem: String,
    },
    /// No built-in map fits the file's skeleton and no map was given.
    #[error(
        "{}: unknown skeleton, none of the built-in joint maps (t2m, cmu-poser, mocapbank) fits it. Its joints: \
         {joints}. Write a map file naming the BVH joint of each t2m joint (an end site is PARENT.end) and pass \
         it with --map MAP.toml, for example:\n{template}",
        path.display()
    )]
    UnknownSkeleton {
        /// The BVH file.
        path: PathBuf,
        /// Its joint names, comma-separated.
        joints: String,
        /// A map file to start from.
        template: String,
    },
    /// An input or option is out of its valid range.
    #[error("{what}: {problem}")]
    Invalid {
        /// What was invalid (an option, the input motion, a file).
        what: String,
        /// Why.
        problem: String,
    },
    /// The joints are not of a skeleton an exporter supports.
    #[error("{exporter} needs {expected}, got {found} joints per frame{hint}")]
    Skeleton {
        /// Which exporter.
        exporter: &'static str,
        /// The supported skeletons, in words.
        expected: &'static str,
        /// Joints per frame in the input.
        found: usize,
        /// An explanation for a known but unsupported skeleton (empty otherwise).
        hint: &'static str,
    },
    /// The GIF encoder failed (it encodes in memory; writing the file is [`Error::Core`]).
    #[error("cannot encode the GIF")]
    Gif(#[source] gif::EncodingError),
    /// An image could not be made or encoded.
    #[error("{0}")]
    Image(String),
    /// Feature extraction or writing failed (the error names the file or array).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
}

impl Error {
    /// Shorthand for [`Error::Invalid`].
    pub fn invalid(what: impl Into<String>, problem: impl Into<String>) -> Error {
        Error::Invalid { what: what.into(), problem: problem.into() }
    }
}
