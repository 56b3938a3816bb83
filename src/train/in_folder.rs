//! Training in a run folder under its lock, the library's whole `dprost train`: one process trains in a
//! folder at a time, and a start that fails leaves a folder that was missing or empty as it found it.

use super::open::{open_or_resume, Existing, Start};
use super::signal::what_an_exit_keeps;
use super::trainer::{train, TrainOptions, TrainSummary};
use crate::config::TrainConfig;
use crate::error::Result;
use crate::run::lock::RunLock;
use crate::run::run_dir::RunDir;
use crate::util::fs::read_json;
use crate::util::progress::note;
use std::path::Path;

/// What [`train_in`] did.
#[derive(Debug, Clone)]
pub struct Trained {
    /// The run folder.
    pub run: RunDir,
    /// Where training started; [`Start::Finished`]: the run had finished and nothing was trained.
    pub start: Start,
    /// This invocation's summary, or a finished run's `summary.json` as it was.
    pub summary: TrainSummary,
}

/// Trains `config` in the run folder `dir`, holding its lock ([`RunLock`]) throughout: opens, restarts or
/// resumes the run there ([`open_or_resume`] with `existing`), then trains it, unless it has finished. A
/// second process (or call) for the same folder is refused while the lock is held; when the start fails, a
/// folder that was missing or empty is left so ([`RunLock::release_after`]).
pub fn train_in(
    dir: &Path,
    config: &TrainConfig,
    existing: Existing,
    opts: &TrainOptions,
) -> Result<Trained> {
    opts.stop.set_default_exit_note(|| what_an_exit_keeps(None));
    let lock = RunLock::acquire(dir)?;
    lock.release_after(open_or_resume(dir, config, existing).and_then(|opened| {
        note(&format!("run directory: {}", opened.run.root().display()));
        let summary = if opened.start == Start::Finished {
            note("the run has finished: nothing to train; its summary.json is left as it is");
            read_json::<TrainSummary>(&opened.run.summary_path())?
        } else {
            train(config, &opened.run, opened.resume(), opts)?
        };
        Ok(Trained { run: opened.run, start: opened.start, summary })
    }))
}
