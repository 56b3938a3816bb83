//! Progress that shows on a terminal and in a batch job's log alike: on a terminal, bars with log lines
//! printed above them; when stderr is not a terminal, the bars stay hidden and periodic log lines take
//! their place (at the start, at most one every [`log_interval`] and at the end, plus the lines a caller
//! writes).

use indicatif::{MultiProgress, ProgressBar, ProgressState, ProgressStyle};
use std::collections::BTreeSet;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// The least time between two periodic log lines of a bar when stderr is not a terminal, unless
/// [`LOG_INTERVAL_VAR`] says otherwise.
pub const DEFAULT_LOG_INTERVAL: Duration = Duration::from_secs(10);

/// The environment variable that sets [`log_interval`], in seconds (0: a line at every step).
pub const LOG_INTERVAL_VAR: &str = "DPROST_LOG_INTERVAL";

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

/// A line that says something may not be what the user wants (a setting without effect, a choice made
/// for them): a log line starting `warning: ` when stderr is not a terminal, a `warn` event otherwise.
pub fn warn_note(text: &str) {
    if is_terminal() {
        tracing::warn!("{text}");
    } else {
        log_line(&format!("warning: {text}"));
    }
}

/// The least time between two periodic log lines of a bar: [`LOG_INTERVAL_VAR`]'s seconds where it holds a
/// number ≥ 0, else [`DEFAULT_LOG_INTERVAL`] (warning once of a value that is not such a number).
pub fn log_interval() -> Duration {
    static INTERVAL: OnceLock<Duration> = OnceLock::new();
    *INTERVAL.get_or_init(|| {
        let Ok(text) = std::env::var(LOG_INTERVAL_VAR) else { return DEFAULT_LOG_INTERVAL };
        parse_interval(&text).unwrap_or_else(|| {
            warn_note(&format!(
                "{LOG_INTERVAL_VAR}={text:?} is not a number of seconds ≥ 0: progress is logged every {} s",
                DEFAULT_LOG_INTERVAL.as_secs()
            ));
            DEFAULT_LOG_INTERVAL
        })
    })
}

/// `text` as a time in seconds, when it is a finite number ≥ 0.
fn parse_interval(text: &str) -> Option<Duration> {
    let secs = text.trim().parse::<f64>().ok()?;
    Duration::try_from_secs_f64(secs).ok()
}

/// What the bars started while a [`Scope`] is held name first, before their own label.
static SCOPE: Mutex<Option<String>> = Mutex::new(None);

/// Names the work under way (a comparison's method) in the label of every bar started while it is held,
/// as `NAME: pose errors`; the name before it comes back when it is dropped.
pub struct Scope {
    previous: Option<String>,
}

/// Starts a [`Scope`] named `name`.
pub fn scope(name: &str) -> Scope {
    let mut current = SCOPE.lock().unwrap_or_else(|e| e.into_inner());
    Scope { previous: current.replace(name.to_string()) }
}

impl Drop for Scope {
    fn drop(&mut self) {
        *SCOPE.lock().unwrap_or_else(|e| e.into_inner()) = self.previous.take();
    }
}

/// A progress bar of `len` steps labelled `label`, or its log lines when stderr is not a terminal.
pub struct Bar {
    pb: ProgressBar,
    label: String,
    len: u64,
    pos: AtomicU64,
    /// The least time between two periodic log lines (`None`: only the lines the caller writes).
    interval: Option<Duration>,
    /// When a periodic line is next due, in nanoseconds since `started`: read without the lock of
    /// `logged`, so that a step that logs nothing takes no lock.
    next_due: AtomicU64,
    message: Mutex<String>,
    started: Instant,
    /// The step the last log line said, held while a line is written so that lines from several threads
    /// come out in order.
    logged: Mutex<u64>,
}

/// A bar with rate and ETA that logs a line at its start, then at most one every [`log_interval`] while
/// it advances and one at its end when stderr is not a terminal: a short phase logs two lines, a long one
/// a line every interval.
pub fn bar(len: u64, label: &str) -> Bar {
    Bar::new(len, label, Some(log_interval()))
}

/// A bar that logs only at its end and where the caller asks ([`Bar::status`], [`Bar::println`]).
pub fn quiet_bar(len: u64, label: &str) -> Bar {
    Bar::new(len, label, None)
}

/// Writes the rate `per_s` (steps a second) as a bar shows it: three significant digits, as `40.4/s`.
fn rate(per_s: f64, w: &mut dyn std::fmt::Write) {
    let decimals = if per_s >= 100.0 {
        0
    } else if per_s >= 10.0 {
        1
    } else {
        2
    };
    let _ = write!(w, "{per_s:.decimals$}/s");
}

impl Bar {
    fn new(len: u64, label: &str, interval: Option<Duration>) -> Self {
        let scope = SCOPE.lock().unwrap_or_else(|e| e.into_inner()).clone();
        let label = scope.map_or_else(|| label.to_string(), |name| format!("{name}: {label}"));
        let style =
            ProgressStyle::with_template("{prefix:>10.bold} [{bar:30}] {pos}/{len} {rate} eta {eta} {msg}")
                .map(|s| {
                    s.with_key("rate", |s: &ProgressState, w: &mut dyn std::fmt::Write| rate(s.per_sec(), w))
                })
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> ");
        let pb = multi().add(ProgressBar::new(len));
        pb.set_style(style);
        pb.set_prefix(label.clone());
        let bar = Bar {
            pb,
            label,
            len,
            pos: AtomicU64::new(0),
            interval,
            next_due: AtomicU64::new(0),
            message: Mutex::new(String::new()),
            started: Instant::now(),
            logged: Mutex::new(0),
        };
        if !is_terminal() && interval.is_some() {
            bar.line("started", false);
        }
        bar
    }

    /// Logs the count, `what` it is and the message. A periodic line (`periodic`) whose count another
    /// thread's line has already said, or that comes before the next is due, is left out, so the counts
    /// logged only grow.
    fn line(&self, what: &str, periodic: bool) {
        let mut logged = self.logged.lock().unwrap_or_else(|e| e.into_inner());
        let pos = self.pos.load(Ordering::SeqCst);
        let now = self.started.elapsed();
        if periodic && (pos <= *logged || nanos(now) < self.next_due.load(Ordering::SeqCst)) {
            return;
        }
        *logged = pos;
        let interval = self.interval.unwrap_or_default();
        self.next_due.store(nanos(now + interval), Ordering::SeqCst);
        let message = self.message.lock().map(|m| m.clone()).unwrap_or_default();
        let elapsed = now.as_secs_f64();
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
        if is_terminal() || self.interval.is_none() || pos >= self.len {
            return;
        }
        if nanos(self.started.elapsed()) >= self.next_due.load(Ordering::SeqCst) {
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

/// `d` in nanoseconds, saturating.
fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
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

/// The files a warning has been given of in this process, so that each is warned of once (a command may
/// read a file more than once).
pub struct WarnedFiles(Mutex<BTreeSet<PathBuf>>);

impl WarnedFiles {
    /// No file yet.
    pub const fn new() -> Self {
        WarnedFiles(Mutex::new(BTreeSet::new()))
    }

    /// Whether `path` is new here (then it is marked, so the next call says no).
    pub fn first(&self, path: &Path) -> bool {
        self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).insert(path.to_path_buf())
    }
}

impl Default for WarnedFiles {
    fn default() -> Self {
        Self::new()
    }
}

/// The form of `tracing`'s events in a batch job's log (stderr not a terminal): the lines
/// [`log_line`] writes, a warning's starting `warning: ` as [`warn_note`]'s do, an error's `error: `.
#[derive(Clone, Copy, Default)]
pub struct LogFormat;

impl<S, N> FormatEvent<S, N> for LogFormat
where
    S: tracing::Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> std::fmt::Result {
        let level = match *event.metadata().level() {
            tracing::Level::ERROR => "error: ",
            tracing::Level::WARN => "warning: ",
            tracing::Level::INFO => "",
            tracing::Level::DEBUG => "debug: ",
            tracing::Level::TRACE => "trace: ",
        };
        write!(writer, "[{:>8.1} s] {level}", started().elapsed().as_secs_f64())?;
        ctx.field_format().format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bars_rate_has_three_significant_digits() {
        let shown = |per_s: f64| {
            let mut text = String::new();
            rate(per_s, &mut text);
            text
        };
        assert_eq!([shown(40.4432), shown(1234.4), shown(0.123)], ["40.4/s", "1234/s", "0.12/s"]);
    }

    #[test]
    fn the_interval_is_a_number_of_seconds_at_least_zero() {
        assert_eq!(parse_interval("2.5"), Some(Duration::from_millis(2500)));
        assert_eq!(parse_interval(" 0 "), Some(Duration::ZERO));
        for bad in ["-1", "ten", "inf", "NaN", ""] {
            assert_eq!(parse_interval(bad), None, "{bad}");
        }
    }

    #[test]
    fn a_periodic_line_waits_for_the_interval() {
        let bar = Bar::new(100, "test", Some(Duration::from_secs(3600)));
        bar.next_due.store(nanos(bar.started.elapsed() + Duration::from_secs(3600)), Ordering::SeqCst);
        for _ in 0..50 {
            bar.pos.fetch_add(1, Ordering::SeqCst);
            bar.line("done", true);
        }
        assert_eq!(*bar.logged.lock().unwrap(), 0, "no line before the interval has passed");
        bar.next_due.store(0, Ordering::SeqCst);
        bar.line("done", true);
        assert_eq!(*bar.logged.lock().unwrap(), 50, "a line once it is due");
        bar.line("done", true);
        assert_eq!(*bar.logged.lock().unwrap(), 50);
    }
}
