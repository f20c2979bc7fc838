//! The error type of motion I/O: importers, exporters and plots. What is particular to them (joint maps,
//! skeletons, images) has its own variant; files, lines and values at fault are m2dm-core's errors.

use std::path::PathBuf;

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of motion import, export and plotting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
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
        "{}: unknown skeleton, none of the built-in joint maps (t2m, mixamo-m2dm, mixamo, cmu-poser, mocapbank) fits it. Its joints: \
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
    /// A file could not be read, parsed or written, or a value is out of range (m2dm-core's errors, which name the
    /// file and line, the array or the value).
    #[error(transparent)]
    Core(#[from] m2dm_core::Error),
}

impl Error {
    /// An input or option out of its valid range: m2dm-core's [`Error::Invalid`](m2dm_core::Error::Invalid).
    pub fn invalid(what: impl Into<String>, problem: impl Into<String>) -> Error {
        Error::Core(m2dm_core::Error::invalid(what, problem))
    }
}
