//! Ctrl-C handling: while a training loop watches the flag, the first Ctrl-C raises it (the loop then writes
//! a checkpoint and stops); a later one, or one while nothing watches, ends the process at once with exit
//! code 130, saying what it keeps of the run (and removing the run folder's lock file first). A SIGINT within [`SAME_REQUEST`] of the first is the same
//! request: one keypress or `kill -INT` can reach the process twice (`timeout` signals the process and then
//! its process group).

use crate::error::{Error, Result};
use crate::run::checkpoint::{Sidecar, Slot};
use crate::run::run_dir::RunDir;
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
    /// The run whose `last` checkpoint an exit at once keeps.
    run: Mutex<Option<RunDir>>,
    /// What an exit at once keeps, where the command says it (see [`StopFlag::set_exit_note`]).
    note: Mutex<Option<ExitNote>>,
}

/// Says, when Ctrl-C ends the process at once, what the command keeps and how to go on.
pub type ExitNote = Arc<dyn Fn() -> String + Send + Sync>;

impl std::fmt::Debug for Inner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Inner")
            .field("requested_at", &self.requested_at)
            .field("watchers", &self.watchers)
            .field("run", &self.run)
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

    /// Names `run` as the run that an exit at once leaves behind (its `last` checkpoint is what it keeps).
    pub fn set_run(&self, run: &RunDir) {
        *self.0.run.lock().unwrap_or_else(|e| e.into_inner()) = Some(run.clone());
    }

    fn run(&self) -> Option<RunDir> {
        self.0.run.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Makes `note` what an exit at once says it keeps, in place of the run's `last` checkpoint: a command
    /// with phases besides training (the demo, carve, synth) says where it is.
    pub fn set_exit_note(&self, note: impl Fn() -> String + Send + Sync + 'static) {
        *self.0.note.lock().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(note));
    }

    /// What an exit at once keeps: the command's note, else [`what_an_exit_keeps`] of the run.
    pub fn exit_note(&self) -> String {
        let note = self.0.note.lock().unwrap_or_else(|e| e.into_inner()).clone();
        note.map_or_else(|| what_an_exit_keeps(self.run().as_ref()), |n| n())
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

/// What ending the process now keeps of `run` (`None`: training has not started), for the line of a Ctrl-C
/// that exits at once: its `last` checkpoint, or that it has none and the same command starts it again.
pub fn what_an_exit_keeps(run: Option<&RunDir>) -> String {
    let Some(run) = run else {
        return "training has not started yet: the same command starts it".to_string();
    };
    let resume = format!("`dprost train --resume {}`", run.root().display());
    what_an_exit_keeps_of(run, &resume)
}

/// [`what_an_exit_keeps`] of a run that `command` (a command line, or words such as "the same command")
/// continues.
pub fn what_an_exit_keeps_of(run: &RunDir, command: &str) -> String {
    let root = run.root().display();
    let sidecar = run.checkpoints().sidecar_path(Slot::Last);
    if !sidecar.exists() {
        return format!("{root} has no checkpoint yet: the same command starts the run again");
    }
    match crate::util::fs::read_json::<Sidecar>(&sidecar) {
        Ok(side) => {
            format!("the last checkpoint, step {}, is kept: {command} continues from it", side.progress.step)
        }
        Err(e) => format!("the last checkpoint cannot be read ({e})"),
    }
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
            CtrlC::ExitNow => {
                let which = if second { "second Ctrl-C" } else { "Ctrl-C" };
                eprintln!("{which}: exiting at once; {}", handler.exit_note());
                crate::util::lock::remove_held_lock_files();
                std::process::exit(130);
            }
        }
    })
    .map_err(|e| Error::argument("Ctrl-C handler", e.to_string()))?;
    Ok(FLAG.get_or_init(|| flag).clone())
}
