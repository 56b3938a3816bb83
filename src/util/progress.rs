//! Progress that shows on a terminal and in a batch job's log alike: on a terminal, bars with log lines
//! printed above them; when stderr is not a terminal, the bars stay hidden and periodic log lines take
//! their place (at the start, every tenth of the work and at the end, plus the lines a caller writes).

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

fn multi() -> &'static MultiProgress {
    static MULTI: OnceLock<MultiProgress> = OnceLock::new();
    MULTI.get_or_init(MultiProgress::new)
}

fn started() -> Instant {
    static START: OnceLock<Instant> = OnceLock::new();
    *START.get_or_init(Instant::now)
}

/// Starts the clock that log lines are stamped with (at the first call; the binary calls it first thing).
pub fn start_clock() {
    started();
}

/// Whether progress is drawn as bars (stderr is a terminal) rather than written as log lines.
pub fn is_terminal() -> bool {
    static TTY: OnceLock<bool> = OnceLock::new();
    *TTY.get_or_init(|| std::io::stderr().is_terminal())
}

/// Writes `text` as one log line on stderr, stamped with the seconds since the process started, above any
/// bar.
pub fn log_line(text: &str) {
    let line = format!("[{:>8.1} s] {text}\n", started().elapsed().as_secs_f64());
    let _ = multi().suspend(|| std::io::stderr().write_all(line.as_bytes()));
}

/// A line that batch logs need and a terminal shows anyway (a phase starting): a log line when stderr is
/// not a terminal, an `info` event otherwise.
pub fn note(text: &str) {
    if is_terminal() {
        tracing::info!("{text}");
    } else {
        log_line(text);
    }
}

/// A progress bar of `len` steps labelled `label`, or its log lines when stderr is not a terminal.
pub struct Bar {
    pb: ProgressBar,
    label: String,
    len: u64,
    pos: AtomicU64,
    /// Log a line every this many steps (0 = only the lines the caller writes).
    every: u64,
    message: Mutex<String>,
    started: Instant,
    /// The step the last log line said, held while a line is written so that lines from several threads
    /// come out in order.
    logged: Mutex<u64>,
}

/// A bar with rate and ETA that logs a line at its start, every tenth of `len` and at its end when stderr
/// is not a terminal.
pub fn bar(len: u64, label: &str) -> Bar {
    Bar::new(len, label, len.div_ceil(10).max(1))
}

/// A bar that logs only at its end and where the caller asks ([`Bar::status`], [`Bar::println`]).
pub fn quiet_bar(len: u64, label: &str) -> Bar {
    Bar::new(len, label, 0)
}

impl Bar {
    fn new(len: u64, label: &str, every: u64) -> Self {
        let style = ProgressStyle::with_template(
            "{prefix:>10.bold} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        let pb = multi().add(ProgressBar::new(len));
        pb.set_style(style);
        pb.set_prefix(label.to_string());
        let bar = Bar {
            pb,
            label: label.to_string(),
            len,
            pos: AtomicU64::new(0),
            every,
            message: Mutex::new(String::new()),
            started: Instant::now(),
            logged: Mutex::new(0),
        };
        if !is_terminal() && every > 0 {
            bar.line("started", false);
        }
        bar
    }

    /// Logs the count, `what` it is and the message. A periodic line (`periodic`) whose count another
    /// thread's line has already said is left out, so the counts logged only grow.
    fn line(&self, what: &str, periodic: bool) {
        let mut logged = self.logged.lock().unwrap_or_else(|e| e.into_inner());
        let pos = self.pos.load(Ordering::SeqCst);
        if periodic && pos <= *logged {
            return;
        }
        *logged = pos;
        let message = self.message.lock().map(|m| m.clone()).unwrap_or_default();
        let elapsed = self.started.elapsed().as_secs_f64();
        let mut text = format!("{}: {pos}/{} {what}", self.label, self.len);
        if !message.is_empty() {
            text.push_str(", ");
            text.push_str(&message);
        }
        if pos > 0 && pos < self.len && what != "finished" {
            let eta = elapsed / pos as f64 * (self.len - pos) as f64;
            text.push_str(&format!(" [{elapsed:.1} s, eta {eta:.0} s]"));
        } else if pos > 0 {
            text.push_str(&format!(" [{elapsed:.1} s]"));
        }
        log_line(&text);
    }

    /// Advances by `n` steps.
    pub fn inc(&self, n: u64) {
        self.pb.inc(n);
        let pos = self.pos.fetch_add(n, Ordering::SeqCst) + n;
        if !is_terminal() && self.every > 0 && pos < self.len && pos / self.every > (pos - n) / self.every {
            self.line("done", true);
        }
    }

    /// Sets the message shown after the bar and in its next log line.
    pub fn set_message(&self, message: String) {
        if let Ok(mut m) = self.message.lock() {
            m.clone_from(&message);
        }
        self.pb.set_message(message);
    }

    /// Sets the message shown after the bar; when stderr is not a terminal it is also logged at once.
    pub fn status(&self, message: String) {
        self.set_message(message);
        if !is_terminal() {
            self.line("done", false);
        }
    }

    /// Prints `text` as a log line, above the bar on a terminal.
    pub fn println(&self, text: &str) {
        log_line(&format!("{}: {text}", self.label));
    }

    /// Runs `f` with the bar hidden, for output to stdout.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        self.pb.suspend(f)
    }

    /// Finishes the bar, leaving it on a terminal; logs the final count otherwise.
    pub fn finish(&self) {
        self.pb.finish();
        self.finish_line();
    }

    /// Finishes and removes the bar; logs the final count when stderr is not a terminal.
    pub fn finish_and_clear(&self) {
        self.pb.finish_and_clear();
        self.finish_line();
    }

    fn finish_line(&self) {
        if !is_terminal() {
            self.line("finished", false);
        }
    }
}

/// A writer for `tracing_subscriber` that prints log lines to stderr without breaking the bars.
#[derive(Clone, Copy, Default)]
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        multi().suspend(|| std::io::stderr().write_all(buf))?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for LogWriter {
    type Writer = LogWriter;

    fn make_writer(&'a self) -> Self::Writer {
        LogWriter
    }
}
