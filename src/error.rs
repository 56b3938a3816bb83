//! The library's error type: a few kinds a caller can match on, each naming the file, key or argument at
//! fault, with the underlying error kept as the source.

use std::path::PathBuf;

/// An underlying error kept as the source of an [`Error`].
pub type Cause = Box<dyn std::error::Error + Send + Sync>;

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
    /// A file's content does not follow its format (JSON, PLY, PNG, safetensors, CSV, a split list, …).
    #[error("{path}{}: {msg}", line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The 1-based line number, where the format is line-oriented or the parser reports one.
        line: Option<usize>,
        /// What was found and what was expected.
        msg: String,
        /// The parser's or decoder's error, when there is one.
        source: Option<Cause>,
    },
    /// A config key, `--set` override or command-line value is unknown, malformed or out of range.
    #[error("{key}: {msg}")]
    Config {
        /// The dotted config key or the flag, as the user wrote it.
        key: String,
        /// What was found and what was expected.
        msg: String,
    },
    /// A library call got an argument of the wrong shape, dtype, device or value.
    #[error("{what}: {msg}")]
    Argument {
        /// The function and argument, e.g. `grid::object_grid: r`.
        what: String,
        /// What was found and what was expected.
        msg: String,
    },
    /// A checkpoint or run folder does not fit what it is loaded into (another config, a missing or extra
    /// variable, no checkpoint yet).
    #[error("{path}: {msg}")]
    Checkpoint {
        /// The checkpoint file or run folder.
        path: PathBuf,
        /// What does not match.
        msg: String,
    },
    /// The data contradict themselves or the request: an object the dataset lacks, an empty selection, a
    /// non-finite value.
    #[error("{context}: {msg}")]
    Data {
        /// Where the value comes from: a file and field, an instance, a training step.
        context: String,
        /// What was found and what was expected.
        msg: String,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    /// A file or folder that should exist and does not: an [`Error::Io`] of kind `NotFound` whose message
    /// says what needs it.
    pub fn missing(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, msg.into()))
    }

    /// Malformed content in `path`, optionally at a 1-based `line`.
    pub fn malformed(path: impl Into<PathBuf>, line: Option<usize>, msg: impl Into<String>) -> Self {
        Error::Malformed { path: path.into(), line, msg: msg.into(), source: None }
    }

    /// A JSON file that does not parse or does not match its schema; serde's error (with the line and column)
    /// is the source.
    pub fn json(path: impl Into<PathBuf>, source: serde_json::Error) -> Self {
        let line = (source.line() > 0).then_some(source.line());
        let msg = format!("malformed JSON: {source}");
        Error::Malformed { path: path.into(), line, msg, source: Some(Box::new(source)) }
    }

    /// An image that could not be decoded or encoded (an I/O failure stays an [`Error::Io`]).
    pub fn image(path: impl Into<PathBuf>, source: image::ImageError) -> Self {
        match source {
            image::ImageError::IoError(e) => Error::io(path, e),
            other => Error::Malformed {
                path: path.into(),
                line: None,
                msg: other.to_string(),
                source: Some(Box::new(other)),
            },
        }
    }

    /// A bad config key or value (`key` is the dotted key or the flag).
    pub fn config(key: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Config { key: key.into(), msg: msg.into() }
    }

    /// A bad argument of a library call (`what` names the function and argument).
    pub fn argument(what: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Argument { what: what.into(), msg: msg.into() }
    }

    /// A checkpoint or run folder at `path` that does not fit.
    pub fn checkpoint(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::Checkpoint { path: path.into(), msg: msg.into() }
    }

    /// Data that contradict themselves or the request, at `context` (a file and field, an instance, a step).
    pub fn data(context: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Data { context: context.into(), msg: msg.into() }
    }
}
