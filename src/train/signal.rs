//! Ctrl-C handling: the first Ctrl-C raises a flag that the training loop polls (it then writes a
//! checkpoint and exits cleanly); a second one ends the process at once.

use crate::error::{Error, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

/// A shared stop request.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag that nothing has raised.
    pub fn new() -> Self {
        StopFlag::default()
    }

    /// Whether a stop was requested.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// Requests a stop.
    pub fn set(&self) {
        self.0.store(true, Ordering::SeqCst);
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
        if handler.is_set() {
            eprintln!("second Ctrl-C: exiting without a checkpoint");
            std::process::exit(130);
        }
        eprintln!("Ctrl-C: finishing the current step, writing a checkpoint and exiting (again to abort)");
        handler.set();
    })
    .map_err(|e| Error::argument("Ctrl-C handler", e.to_string()))?;
    Ok(FLAG.get_or_init(|| flag).clone())
}
