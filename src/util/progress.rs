//! Progress bars and logging that share the terminal: log lines are printed above the bars.

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::io::Write;
use std::sync::OnceLock;

fn multi() -> &'static MultiProgress {
    static MULTI: OnceLock<MultiProgress> = OnceLock::new();
    MULTI.get_or_init(MultiProgress::new)
}

/// A progress bar of `len` steps labelled `label`, with rate and ETA; hidden when stderr is no terminal.
pub fn bar(len: u64, label: &str) -> ProgressBar {
    let style =
        ProgressStyle::with_template("{prefix:>10.bold} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
    let pb = multi().add(ProgressBar::new(len));
    pb.set_style(style);
    pb.set_prefix(label.to_string());
    pb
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
