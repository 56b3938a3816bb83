//! Ctrl-C handling: while a training loop watches the flag, the first Ctrl-C raises it (the loop then writes
//! a checkpoint and stops); a second one, or one while nothing watches, ends the process at once with
//! exit code 130.

use crate::error::{Error, Result};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

#[derive(Debug, Default)]
struct Inner {
    requested: AtomicBool,
    watchers: AtomicUsize,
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
        self.0.requested.load(Ordering::SeqCst)
    }

    /// Requests a stop.
    pub fn set(&self) {
        self.0.requested.store(true, Ordering::SeqCst);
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
}

/// What a Ctrl-C does to `flag`: raises it and returns `false` (keep running to the next checkpoint) when a
/// training loop watches it and it is not raised yet; returns `true` (exit at once) otherwise.
pub fn on_ctrl_c(flag: &StopFlag) -> bool {
    if flag.is_set() || !flag.is_watched() {
        return true;
    }
    flag.set();
    false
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
        if on_ctrl_c(&handler) {
            eprintln!(
                "{}: exiting at once (the last checkpoint is kept)",
                if second { "second Ctrl-C" } else { "Ctrl-C" }
            );
            std::process::exit(130);
        }
        eprintln!("Ctrl-C: finishing the current step, writing a checkpoint and exiting (again to abort)");
    })
    .map_err(|e| Error::argument("Ctrl-C handler", e.to_string()))?;
    Ok(FLAG.get_or_init(|| flag).clone())
}
