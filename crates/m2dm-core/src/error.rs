//! The error type of m2dm-core.
//!
//! Every variant names what was at fault: the file (and line) for I/O and parsing, the array and
//! its shape for shape errors. Sources are kept, so `{:#}` in the binary prints the whole chain.

use std::path::PathBuf;

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of m2dm-core.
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
    /// A file or directory could not be written.
    #[error("cannot write {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A `.npy` file is not what was expected.
    #[error("{}: {problem}", path.display())]
    Npy {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: NpyProblem,
    },
    /// A line of a text file is malformed.
    #[error("{}:{line}: {problem}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with the line.
        problem: String,
    },
    /// An array has the wrong shape for what it is used as.
    #[error("{what}: expected shape {expected}, found {found:?}")]
    Shape {
        /// What the array is (for example "joints of clip 000001").
        what: String,
        /// The expected shape, in words (for example "(T, 22, 3)").
        expected: String,
        /// The shape found.
        found: Vec<usize>,
    },
    /// An argument or value is out of its valid range.
    #[error("{what}: {problem}")]
    Invalid {
        /// What was invalid.
        what: String,
        /// Why.
        problem: String,
    },
    /// The workers of a data-parallel run could not exchange what they share (gradients, figures), or one of
    /// them failed.
    #[error("data-parallel training: {0}")]
    Collective(String),
}

impl Error {
    /// Shorthand for [`Error::Invalid`].
    pub fn invalid(what: impl Into<String>, problem: impl Into<String>) -> Error {
        Error::Invalid { what: what.into(), problem: problem.into() }
    }
}

/// What is wrong with a `.npy` file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NpyProblem {
    /// The header could not be parsed.
    #[error("not a valid .npy file: {0}")]
    Header(String),
    /// The dtype is not little-endian float32.
    #[error("dtype is `{found}`, expected little-endian float32 (`<f4`); convert it with `arr.astype(np.float32)`")]
    Dtype {
        /// The dtype in the header.
        found: String,
    },
    /// The array is stored in Fortran (column-major) order.
    #[error("array is stored in Fortran order; save it in C order (`np.ascontiguousarray(arr)`)")]
    FortranOrder,
    /// Fewer data bytes follow the header than its shape needs.
    #[error("file is truncated: shape {shape:?} needs {expected} bytes of data, but only {found} follow the header")]
    Truncated {
        /// The shape in the header.
        shape: Vec<usize>,
        /// Bytes the shape needs.
        expected: u64,
        /// Bytes present.
        found: u64,
    },
    /// More data bytes follow than the shape needs.
    #[error("{extra} unexpected bytes after the data of shape {shape:?}")]
    TrailingBytes {
        /// The shape in the header.
        shape: Vec<usize>,
        /// Bytes beyond the data.
        extra: u64,
    },
    /// The header's shape holds more values than any file can (its byte count overflows).
    #[error(
        "the header's shape ({} dimensions: {:?}{}) is impossibly large; the header is corrupt",
        shape.len(),
        &shape[..shape.len().min(4)],
        if shape.len() > 4 { " ..." } else { "" }
    )]
    ShapeTooLarge {
        /// The shape in the header.
        shape: Vec<usize>,
    },
    /// The shape is not the one required.
    #[error("shape {found:?} does not match the expected {expected}")]
    Shape {
        /// Shape in the file.
        found: Vec<usize>,
        /// The expected shape, in words.
        expected: String,
    },
    /// A value to be written is NaN or infinite; nothing was written.
    #[error("not written: value {value} at index {index:?} is not finite")]
    NotWritten {
        /// Multi-index of the first bad value.
        index: Vec<usize>,
        /// The value.
        value: f32,
    },
    /// A value is NaN or infinite.
    #[error("value {value} at index {index:?} is not finite")]
    NonFinite {
        /// Multi-index of the first bad value.
        index: Vec<usize>,
        /// The value.
        value: f32,
    },
}
