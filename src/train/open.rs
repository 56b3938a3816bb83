//! Entering a run folder: a new run is created, a run of the same config is continued from its `last`
//! checkpoint (or started again when it has none), a finished one is recognised.

use super::trainer::{StopReason, TrainSummary};
use crate::config::TrainConfig;
use crate::error::{Error, Result};
use crate::run::run_dir::RunDir;
use std::path::Path;

/// What to do when the folder already holds a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Existing {
    /// Refuse it (a fresh `dprost train`): the user resumes with `--resume` or picks another folder.
    Refuse,
    /// Continue it when its config gives the same result (`dprost train --resume`, `dprost demo`).
    Continue,
}

/// Where training starts in an opened run folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// From the seeded initial weights.
    Fresh,
    /// From the `last` checkpoint.
    Resume,
    /// Nowhere: the run finished (its `summary.json` says so); resuming it trains nothing.
    Finished,
}

/// A run folder ready to train in.
#[derive(Debug, Clone)]
pub struct OpenedRun {
    /// The folder.
    pub run: RunDir,
    /// Where training starts.
    pub start: Start,
}

impl OpenedRun {
    /// Whether `train` should resume from the `last` checkpoint.
    pub fn resume(&self) -> bool {
        self.start != Start::Fresh
    }
}

/// Opens `dir` for `config`: creates a new run there, or, when `dir` already holds one and `existing` is
/// [`Existing::Continue`], continues it, provided its stored config differs from `config` only in keys that
/// do not change the result.
pub fn open_or_resume(dir: &Path, config: &TrainConfig, existing: Existing) -> Result<OpenedRun> {
    config.check_trainable()?;
    if !dir.join("config.json").exists() {
        return Ok(OpenedRun { run: RunDir::create(dir, config)?, start: Start::Fresh });
    }
    if existing == Existing::Refuse {
        return Err(Error::checkpoint(
            dir,
            "already holds a run (config.json): resume it with --resume, or set another run.dir",
        ));
    }
    let (run, stored) = RunDir::open(dir)?;
    if stored.result_hash() != config.result_hash() {
        return Err(Error::checkpoint(
            dir,
            format!(
                "the config differs from the run's ({}) in a key that changes the result; only run.device, \
                 run.workers and run.prefetch may change when a run continues",
                dir.join("config.json").display()
            ),
        ));
    }
    let finished = crate::util::fs::read_json::<TrainSummary>(&run.summary_path())
        .is_ok_and(|s| s.stopped == StopReason::Finished);
    let start = if finished {
        Start::Finished
    } else if run.has_checkpoint() {
        Start::Resume
    } else {
        Start::Fresh
    };
    Ok(OpenedRun { run, start })
}
