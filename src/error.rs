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
    /// variable, no checkpoint yet), or the checkpoint is corrupt or incomplete (a file its sidecar names
    /// is missing, truncated or changed, or does not follow its format).
    #[error("{path}: {msg}")]
    Checkpoint {
        /// The checkpoint file or run folder.
        path: PathBuf,
        /// What does not match.
        msg: String,
        /// The parser's error, for a checkpoint file that does not follow its format.
        source: Option<Cause>,
    },
    /// The data contradict themselves or the request: an object the dataset lacks, an empty selection, a
    /// non-finite value read from a file (one in a training batch or an estimate is [`Error::NonFinite`]).
    #[error("{context}: {msg}")]
    Data {
        /// Where the value comes from: a file and field, an instance, a training step.
        context: String,
        /// What was found and what was expected.
        msg: String,
    },
    /// A value in a training step (an input, a loss, a gradient or an updated weight: the run stops, keeping
    /// its last good checkpoint) or a pose estimate about to be scored is NaN or infinite.
    #[error("{context}: {msg}")]
    NonFinite {
        /// The step and the samples of its batch.
        context: String,
        /// Which value and what was found.
        msg: String,
    },
    /// Several problems found at once before any work started (the pre-flight of a command), each an
    /// error of its own kind; at most [`MAX_LISTED_PROBLEMS`] are kept.
    #[error("{}", listed(what, problems, *total))]
    Problems {
        /// What was checked.
        what: String,
        /// The first problems, in a stable order.
        problems: Vec<Error>,
        /// How many problems were found in all.
        total: usize,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// How many problems an [`Error::Problems`] lists.
pub const MAX_LISTED_PROBLEMS: usize = 20;

/// The message of a candle error without the backtrace candle captures when `RUST_BACKTRACE` is set, for the
/// errors that name what a user can change (a missing device, a size that does not fit).
pub fn candle_message(e: &candle_core::Error) -> String {
    match e {
        candle_core::Error::WithBacktrace { inner, .. } => candle_message(inner),
        other => other.to_string(),
    }
}

fn listed(what: &str, problems: &[Error], total: usize) -> String {
    let mut text = format!("{what}: {total} problems");
    for p in problems {
        text.push_str("\n  - ");
        text.push_str(&p.to_string());
    }
    if total > problems.len() {
        text.push_str(&format!("\n  … and {} more", total - problems.len()));
    }
    text
}

/// serde's message without the position it appends (the [`Error::Malformed`] line says it), its Rust
/// types named as a JSON file's reader knows them ("expected f64" is "expected a number").
fn serde_words(source: &serde_json::Error) -> String {
    let text = source.to_string();
    let position = format!(" at line {} column {}", source.line(), source.column());
    let words = text.strip_suffix(&position).unwrap_or(&text);
    let named = [
        ("f64", "a number"),
        ("f32", "a number"),
        ("u32", "a whole number ≥ 0"),
        ("u64", "a whole number ≥ 0"),
    ];
    for (rust, json) in named {
        if let Some(head) = words.strip_suffix(&format!("expected {rust}")) {
            return format!("{head}expected {json}");
        }
    }
    words.to_string()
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

    /// A JSON file that does not parse or does not match its schema, or a value that cannot be written as
    /// JSON: serde's words and line (see [`Error::json_entry`]).
    pub fn json(path: impl Into<PathBuf>, source: serde_json::Error) -> Self {
        Self::json_entry(path, None, source)
    }

    /// [`Error::json`] at `place` in the file (e.g. ``object 5, field `diameter` ``), which the message names
    /// before serde's words: "malformed JSON" for a file that does not parse, "bad JSON content" for one that
    /// parses but does not follow its schema. The line is serde's where it read the file (the line it had read up to); the
    /// message gives no other position, so serde's error, which appends its own, is not kept as the source.
    pub fn json_entry(path: impl Into<PathBuf>, place: Option<&str>, source: serde_json::Error) -> Self {
        let line = (source.line() > 0).then_some(source.line());
        let at = place.map(|e| format!("{e}: ")).unwrap_or_default();
        let kind = match source.classify() {
            serde_json::error::Category::Data => "bad JSON content",
            _ => "malformed JSON",
        };
        let msg = format!("{kind}: {at}{}", serde_words(&source));
        Error::Malformed { path: path.into(), line, msg, source: None }
    }

    /// An image that could not be decoded or encoded (an I/O failure stays an [`Error::Io`], except the end
    /// of a file that its decoder met early: a file cut off, malformed).
    pub fn image(path: impl Into<PathBuf>, source: image::ImageError) -> Self {
        match source {
            image::ImageError::IoError(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                Error::Malformed {
                    path: path.into(),
                    line: None,
                    msg: format!("the file is cut off: its data end early ({e})"),
                    source: Some(Box::new(e)),
                }
            }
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
        Error::Checkpoint { path: path.into(), msg: msg.into(), source: None }
    }

    /// The error of reading a file that a checkpoint holds: a file that does not follow its format makes
    /// the checkpoint corrupt, an [`Error::Checkpoint`] that keeps the line and the parser's error; other
    /// kinds pass unchanged.
    pub fn in_checkpoint(self) -> Self {
        match self {
            Error::Malformed { path, line, msg, source } => {
                let at = line.map(|l| format!(" (line {l})")).unwrap_or_default();
                Error::Checkpoint { path, msg: format!("corrupt checkpoint file{at}: {msg}"), source }
            }
            other => other,
        }
    }

    /// This error, raised by opening the file or folder that the config key `key` names, with the key said;
    /// kinds other than a missing or unreadable file pass unchanged.
    pub fn from_config_key(self, key: &str) -> Self {
        match self {
            Error::Io { path, source } => {
                let msg = format!("{source} (from config key `{key}`)");
                Error::Io { path, source: std::io::Error::new(source.kind(), msg) }
            }
            other => other,
        }
    }

    /// Data that contradict themselves or the request, at `context` (a file and field, an instance, a step).
    pub fn data(context: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Data { context: context.into(), msg: msg.into() }
    }

    /// A NaN or infinite value at `context`: a training step and its samples, or a stage's first estimate.
    pub fn non_finite(context: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::NonFinite { context: context.into(), msg: msg.into() }
    }

    /// `Ok` when `problems` is empty, the one problem itself when there is one, else an [`Error::Problems`]
    /// of `what` listing the first [`MAX_LISTED_PROBLEMS`]. A problem found twice (by two checks) counts once.
    pub fn check_all(what: impl Into<String>, mut problems: Vec<Error>) -> Result<()> {
        let mut seen = std::collections::HashSet::new();
        problems.retain(|e| seen.insert(e.to_string()));
        match problems.len() {
            0 => Ok(()),
            1 => Err(problems.remove(0)),
            total => {
                problems.truncate(MAX_LISTED_PROBLEMS);
                Err(Error::Problems { what: what.into(), problems, total })
            }
        }
    }
}
