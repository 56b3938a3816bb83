//! The library's error type: every failure names the file, the field or the value at fault.

use std::path::PathBuf;

/// Errors raised by the dprost library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder involved.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A JSON file could not be parsed or does not match the expected schema.
    #[error("{path}: malformed JSON: {source}")]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// serde_json's error, which carries the line and column.
        source: serde_json::Error,
    },
    /// A text or binary file has content that does not follow its format.
    #[error("{path}{}: {msg}", line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Format {
        /// The file.
        path: PathBuf,
        /// The 1-based line number, where the format is line-oriented.
        line: Option<usize>,
        /// What was found and what was expected.
        msg: String,
    },
    /// An image could not be decoded or encoded.
    #[error("{path}: {source}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The image crate's error.
        source: image::ImageError,
    },
    /// A value is out of range or inconsistent with the rest of the input.
    #[error("{context}: {msg}")]
    Invalid {
        /// Where the value comes from: a file and field, a CLI flag, a config key.
        context: String,
        /// What was found and what was expected.
        msg: String,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A safetensors file could not be read or written.
    #[error("{path}: {msg}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        msg: String,
    },
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    /// A format error in `path`, optionally at a 1-based `line`.
    pub fn format(path: impl Into<PathBuf>, line: Option<usize>, msg: impl Into<String>) -> Self {
        Error::Format { path: path.into(), line, msg: msg.into() }
    }

    /// An invalid value in `context` (a file and field, a flag, a key).
    pub fn invalid(context: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Invalid { context: context.into(), msg: msg.into() }
    }
}
