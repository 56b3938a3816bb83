//! Entering a run folder: a new run is created, a run without a checkpoint is started again, a run of the
//! same config is continued from its `last` checkpoint, a finished one is recognised.

use super::trainer::{StopReason, TrainSummary};
use crate::config::{TrainConfig, RESULT_NEUTRAL_KEYS};
use crate::error::{Error, Result};
use crate::run::official::IMPORT_MARKER;
use crate::run::run_dir::{RunDir, CONFIG_JSON};
use crate::util::fs::{listed_names, names_in};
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

/// Opens `dir` for `config`: creates a new run there; starts a run folder that has no checkpoint yet again
/// in place (a run that failed or was killed before its first checkpoint, whatever `existing` says); and
/// when `dir` holds a run with a checkpoint and `existing` is [`Existing::Continue`], continues it, provided
/// its stored config differs from `config` only in the [`RESULT_NEUTRAL_KEYS`].
pub fn open_or_resume(dir: &Path, config: &TrainConfig, existing: Existing) -> Result<OpenedRun> {
    config.check_trainable()?;
    if !dir.join(CONFIG_JSON).exists() {
        check_new_run_folder(dir)?;
        return Ok(OpenedRun { run: RunDir::create(dir, config)?, start: Start::Fresh });
    }
    if dir.join(IMPORT_MARKER).exists() {
        return Err(Error::checkpoint(
            dir,
            format!(
                "holds an imported checkpoint of the authors ({IMPORT_MARKER}): `dprost eval --run {}` \
                 evaluates it, but training does not continue it; set another run.dir",
                dir.display()
            ),
        ));
    }
    if !RunDir::holds_checkpoint(dir)? {
        tracing::info!("{}: no checkpoint yet, starting the run again", dir.display());
        return Ok(OpenedRun { run: RunDir::restart(dir, config)?, start: Start::Fresh });
    }
    if existing == Existing::Refuse {
        return Err(Error::checkpoint(
            dir,
            "already holds a run with a checkpoint: continue it with --resume, or set another run.dir",
        ));
    }
    let differences = run_differences(dir, config)?;
    if !differences.is_empty() {
        return Err(Error::checkpoint(
            dir,
            format!(
                "the config differs from the run's ({}) in {}: {}; only {} may change when a run continues. \
                 `dprost train --resume {}` without --config continues the run as it was; to train this \
                 config, set another run.dir",
                dir.join(CONFIG_JSON).display(),
                if differences.len() == 1 {
                    "a key that changes the result"
                } else {
                    "keys that change the result"
                },
                differences.join("; "),
                RESULT_NEUTRAL_KEYS.join(", "),
                dir.display()
            ),
        ));
    }
    let (run, _) = RunDir::open(dir)?;
    let finished = crate::util::fs::read_json::<TrainSummary>(&run.summary_path())
        .is_ok_and(|s| s.stopped == StopReason::Finished);
    let start = if finished { Start::Finished } else { Start::Resume };
    Ok(OpenedRun { run, start })
}

/// Refuses a folder for a new run that holds something else than a run (a dataset, the user's files): the
/// run's files would be written among them. A missing or empty folder, or one holding only a lock, is fine.
fn check_new_run_folder(dir: &Path) -> Result<()> {
    let Ok(mut names) = names_in(dir) else { return Ok(()) };
    names.retain(|n| n != ".lock");
    if names.is_empty() {
        return Ok(());
    }
    names.sort();
    Err(Error::config(
        "run.dir",
        format!(
            "{} is not empty and holds no run (it holds {}): give a new or empty folder",
            dir.display(),
            listed_names(&names)
        ),
    ))
}

/// The keys that change the result in which `config` differs from the run in `dir`, each as `key: old → new`;
/// none where `dir` holds no run with a checkpoint (a new or restarted run takes `config` as it is).
pub fn run_differences(dir: &Path, config: &TrainConfig) -> Result<Vec<String>> {
    if !dir.join(CONFIG_JSON).exists() || !RunDir::holds_checkpoint(dir)? {
        return Ok(Vec::new());
    }
    let (_, stored) = RunDir::open(dir)?;
    Ok(stored.result_diff(&config.with_absolute_paths()?))
}
