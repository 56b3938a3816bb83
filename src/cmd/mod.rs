//! One module per subcommand; each turns its arguments into library calls.

pub mod carve;
pub mod demo;
pub mod eval;
pub mod eval_run;
pub mod import;
pub mod predict;
pub mod synth;
pub mod train;

use dprost::Error;
use tracing_subscriber::EnvFilter;

/// How a command that did not fail ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// It did its work (or stopped where asked, as `--max-steps`).
    Done,
    /// Ctrl-C stopped it after writing a checkpoint.
    Interrupted,
    /// It did its work on some inputs and skipped the others, each reported (`predict`).
    Skipped,
}

/// `n` `word`s, or one `word`.
fn count(n: u64, word: &str) -> String {
    format!("{n} {word}{}", if n == 1 { "" } else { "s" })
}

impl Outcome {
    /// The process exit code: 0, 8 when inputs were skipped, or 130 after Ctrl-C (as a shell reports a
    /// SIGINT).
    pub fn exit_code(self) -> u8 {
        match self {
            Outcome::Done => 0,
            Outcome::Skipped => 8,
            Outcome::Interrupted => 130,
        }
    }
}

/// The exit code of a failed command, by the kind of the first `dprost::Error` in its chain (README,
/// "Exit codes"): 2 config, flag or argument value, 3 file missing or unreadable, 4 malformed file, 5 data, 6 checkpoint or
/// run folder that does not fit (a corrupt or incomplete checkpoint too), 7 non-finite training value or pose; 1 for anything
/// else. A list of problems of one kind exits
/// with that kind's code, a mixed list with the data code.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    err.chain().find_map(|e| e.downcast_ref::<Error>()).map_or(1, kind_code)
}

fn kind_code(err: &Error) -> u8 {
    match err {
        Error::Config { .. } | Error::Argument { .. } => 2,
        Error::Io { .. } => 3,
        Error::Malformed { .. } => 4,
        Error::Data { .. } => 5,
        Error::Checkpoint { .. } => 6,
        Error::NonFinite { .. } => 7,
        Error::Problems { problems, .. } => {
            let codes: Vec<u8> = problems.iter().map(kind_code).collect();
            if codes.windows(2).all(|w| w[0] == w[1]) {
                codes.first().copied().unwrap_or(5)
            } else {
                5
            }
        }
        Error::Candle(_) => 1,
    }
}

/// This process's command line as a shell would take it back, `dprost` first: what a user runs again to go
/// on where a Ctrl-C stopped it.
pub fn command_line() -> String {
    let args = std::env::args().skip(1).map(|a| shell_quoted(&a));
    std::iter::once("dprost".to_string()).chain(args).collect::<Vec<_>>().join(" ")
}

/// `word` as it is where the shell takes it as it is, else in single quotes.
fn shell_quoted(word: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "-_./=:,@%+".contains(c);
    if !word.is_empty() && word.chars().all(plain) {
        word.to_string()
    } else {
        format!("'{}'", word.replace('\'', "'\\''"))
    }
}

/// Caps the computation at `n` CPU threads through `RAYON_NUM_THREADS`, which both rayon's global pool
/// (built on first use) and candle's own thread count read. Called first in `main`, on its only thread.
pub fn set_threads(n: usize) {
    std::env::set_var("RAYON_NUM_THREADS", n.to_string());
}

/// Sets up `tracing` at the level `-v` asks for (warn by default); `RUST_LOG` overrides it. In a batch
/// job's log its events take the form of dprost's log lines ([`dprost::util::progress::LogFormat`]).
pub fn init_logging(verbose: u8) {
    dprost::util::progress::start_clock();
    let level = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new(format!("dprost={level},{level}")));
    let subscriber = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(dprost::util::progress::LogWriter)
        .with_target(false);
    if dprost::util::progress::is_terminal() {
        subscriber.init();
    } else {
        subscriber.with_ansi(false).event_format(dprost::util::progress::LogFormat).init();
    }
}
