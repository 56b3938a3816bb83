//! The process's Ctrl-C handling, for every command: while a loop watches the flag (training's), the first
//! Ctrl-C raises it (the loop then writes a checkpoint and stops); a later one, or one while nothing watches,
//! ends the process at once with exit code 130, after the command's cleanup (see
//! [`StopFlag::with_exit_cleanup`]), saying what the command keeps (and removing the lock files it holds).
//! A SIGINT within [`SAME_REQUEST`] of the first is the same request: one keypress or `kill -INT` can reach
//! the process twice (`timeout` signals the process and then its process group).

use crate::error::{Error, Result};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// How long after the first Ctrl-C another SIGINT still counts as the same request, not as a second Ctrl-C:
/// long enough for copies of one signal, short enough for a deliberate second keypress.
pub const SAME_REQUEST: Duration = Duration::from_millis(500);

#[derive(Default)]
struct Inner {
    /// When the stop was requested, as nanoseconds on [`clock`] plus one; 0 while it is not.
    requested_at: AtomicU64,
    watchers: AtomicUsize,
    /// What an exit at once keeps, where the command says it (see [`StopFlag::set_exit_note`]).
    note: Mutex<Option<ExitNote>>,
    /// What it keeps where the command says nothing (see [`StopFlag::set_default_exit_note`]).
    default_note: Mutex<Option<ExitNote>>,
    /// What an exit at once runs first (see [`StopFlag::with_exit_cleanup`]).
    cleanup: Mutex<Option<ExitCleanup>>,
}

/// Says, when Ctrl-C ends the process at once, what the command keeps and how to go on.
pub type ExitNote = Arc<dyn Fn() -> String + Send + Sync>;

/// Removes, when Ctrl-C ends the process at once, what the unfinished work made, then calls the exit it is
/// given (which says the note and ends the process), so that a cleanup holding a lock holds it to the end.
pub type ExitCleanup = Arc<dyn Fn(&dyn Fn()) + Send + Sync>;

impl std::fmt::Debug for Inner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inner")
            .field("requested_at", &self.requested_at)
            .field("watchers", &self.watchers)
            .finish_non_exhaustive()
    }
}

/// A shared stop request.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<Inner>);

/// While alive, a training loop polls the flag (see [`StopFlag::watch`]).
#[derive(Debug)]
pub struct Watch(StopFlag);

impl Drop for Watch {
    fn drop(&mut self) {
        self.0 .0.watchers.fetch_sub(1, Ordering::SeqCst);
    }
}

impl StopFlag {
    /// A flag that nothing has raised.
    pub fn new() -> Self {
        StopFlag::default()
    }

    /// Whether a stop was requested.
    pub fn is_set(&self) -> bool {
        self.requested_at().is_some()
    }

    /// Requests a stop now.
    pub fn set(&self) {
        self.set_at(clock());
    }

    fn set_at(&self, now: Duration) {
        let nanos = u64::try_from(now.as_nanos()).unwrap_or(u64::MAX - 1);
        self.0.requested_at.store(nanos + 1, Ordering::SeqCst);
    }

    /// When the stop was requested, on [`clock`].
    fn requested_at(&self) -> Option<Duration> {
        let at = self.0.requested_at.load(Ordering::SeqCst);
        (at > 0).then(|| Duration::from_nanos(at - 1))
    }

    /// Marks the flag as polled until the returned guard is dropped.
    pub fn watch(&self) -> Watch {
        self.0.watchers.fetch_add(1, Ordering::SeqCst);
        Watch(self.clone())
    }

    /// Whether a training loop polls the flag now.
    pub fn is_watched(&self) -> bool {
        self.0.watchers.load(Ordering::SeqCst) > 0
    }

    /// Makes `note` what an exit at once says it keeps, in place of the default note: a command with phases
    /// besides training (the demo, carve, synth) says where it is.
    pub fn set_exit_note(&self, note: impl Fn() -> String + Send + Sync + 'static) {
        *lock(&self.0.note) = Some(Arc::new(note));
    }

    /// Makes `note` what an exit at once says it keeps where the command set no note of its own: training
    /// names its run's `last` checkpoint so, whichever command trains.
    pub fn set_default_exit_note(&self, note: impl Fn() -> String + Send + Sync + 'static) {
        *lock(&self.0.default_note) = Some(Arc::new(note));
    }

    /// What an exit at once keeps: the command's note, else the default note, else that nothing is kept.
    pub fn exit_note(&self) -> String {
        let note = lock(&self.0.note).clone().or_else(|| lock(&self.0.default_note).clone());
        note.map_or_else(|| "nothing is kept: the same command starts again".to_string(), |n| n())
    }

    /// Runs `work` with `cleanup` run before an exit at once that Ctrl-C makes while it runs: `cleanup(exit)`
    /// removes what the unfinished work made (an import's staging folder) and then calls `exit`.
    pub fn with_exit_cleanup<T>(
        &self,
        cleanup: impl Fn(&dyn Fn()) + Send + Sync + 'static,
        work: impl FnOnce() -> T,
    ) -> T {
        /// Takes the cleanup off when the work ends, by a panic too.
        struct Done<'a>(&'a StopFlag);
        impl Drop for Done<'_> {
            fn drop(&mut self) {
                *lock(&self.0 .0.cleanup) = None;
            }
        }
        *lock(&self.0.cleanup) = Some(Arc::new(cleanup));
        let _done = Done(self);
        work()
    }

    /// Ends the process at once with `exit`, after the cleanup of the work that runs (if any).
    fn exit_after_cleanup(&self, exit: &dyn Fn()) {
        let cleanup = lock(&self.0.cleanup).clone();
        if let Some(cleanup) = cleanup {
            cleanup(exit);
        }
        exit();
    }
}

/// What a Ctrl-C does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CtrlC {
    /// Raise the flag: the training loop finishes its step, writes a checkpoint and stops.
    FinishStep,
    /// Nothing: a copy of the request before it, within [`SAME_REQUEST`].
    SameRequest,
    /// End the process at once.
    ExitNow,
}

/// What a Ctrl-C at `now` does, given when a stop was first requested (`None`: not yet) and whether a
/// training loop watches the flag; times are on one clock.
pub fn ctrl_c_action(requested_at: Option<Duration>, now: Duration, watched: bool) -> CtrlC {
    match requested_at {
        None if watched => CtrlC::FinishStep,
        None => CtrlC::ExitNow,
        Some(first) if now.saturating_sub(first) < SAME_REQUEST => CtrlC::SameRequest,
        Some(_) => CtrlC::ExitNow,
    }
}

/// Applies a Ctrl-C at `now` (on [`clock`]) to `flag`: raises it when that is what the Ctrl-C does.
pub fn on_ctrl_c(flag: &StopFlag, now: Duration) -> CtrlC {
    let action = ctrl_c_action(flag.requested_at(), now, flag.is_watched());
    if action == CtrlC::FinishStep {
        flag.set_at(now);
    }
    action
}

/// The time since the process first read this clock (the clock of [`on_ctrl_c`]).
pub fn clock() -> Duration {
    static START: OnceLock<Instant> = OnceLock::new();
    START.get_or_init(Instant::now).elapsed()
}

/// The value under `m`, whether or not a thread panicked while holding it.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The process-wide flag raised by Ctrl-C; installs the handler on first use.
pub fn ctrlc_flag() -> Result<StopFlag> {
    static FLAG: OnceLock<StopFlag> = OnceLock::new();
    if let Some(flag) = FLAG.get() {
        return Ok(flag.clone());
    }
    let flag = StopFlag::new();
    let handler = flag.clone();
    ctrlc::set_handler(move || {
        let second = handler.is_set();
        match on_ctrl_c(&handler, clock()) {
            CtrlC::FinishStep => eprintln!(
                "Ctrl-C: finishing the current step, writing a checkpoint and exiting (Ctrl-C again to exit \
                 at once)"
            ),
            CtrlC::SameRequest => eprintln!(
                "Ctrl-C again within {} ms: the same request (a later one exits at once)",
                SAME_REQUEST.as_millis()
            ),
            CtrlC::ExitNow => handler.exit_after_cleanup(&|| {
                let which = if second { "second Ctrl-C" } else { "Ctrl-C" };
                eprintln!("{which}: exiting at once; {}", handler.exit_note());
                super::lock::remove_held_lock_files();
                std::process::exit(130);
            }),
        }
    })
    .map_err(|e| Error::argument("Ctrl-C handler", e.to_string()))?;
    Ok(FLAG.get_or_init(|| flag).clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_commands_exit_note_wins_over_the_default_one_whenever_it_was_set() {
        let flag = StopFlag::new();
        assert_eq!(flag.exit_note(), "nothing is kept: the same command starts again");
        flag.set_exit_note(|| "the demo data were cut off".into());
        flag.set_default_exit_note(|| "the last checkpoint is kept".into());
        assert_eq!(flag.exit_note(), "the demo data were cut off", "set before training began, still said");
        let trains = StopFlag::new();
        trains.set_default_exit_note(|| "the last checkpoint is kept".into());
        assert_eq!(trains.exit_note(), "the last checkpoint is kept");
    }

    #[test]
    fn an_exit_at_once_runs_the_cleanup_of_the_work_that_runs_then_the_exit() {
        let flag = StopFlag::new();
        let said = Arc::new(Mutex::new(Vec::<&str>::new()));
        let exit = {
            let said = said.clone();
            move || lock(&said).push("exit")
        };
        let cleaned = said.clone();
        flag.with_exit_cleanup(
            move |exit| {
                lock(&cleaned).push("cleanup");
                exit()
            },
            || flag.exit_after_cleanup(&exit),
        );
        // The exit here returns (the real one ends the process), so it is called again after the cleanup.
        assert_eq!(*lock(&said), ["cleanup", "exit", "exit"]);
        lock(&said).clear();
        flag.exit_after_cleanup(&exit);
        assert_eq!(*lock(&said), ["exit"], "no cleanup once the work is done");
    }
}
