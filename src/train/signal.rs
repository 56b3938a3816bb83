//! What a Ctrl-C that ends a training run at once says it keeps: the run's `last` checkpoint and the command
//! that continues it (the handler itself is [`crate::util::signal`]).

use crate::run::checkpoint::{Sidecar, Slot};
use crate::run::run_dir::RunDir;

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
