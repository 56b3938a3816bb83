//! The rules of a run, apart from the loop that follows them: when `last` is written, when validation runs,
//! what an epoch scores and when that score makes a new `best` (a rule that lives in `run::run_dir`, as the
//! loss curve marks `best` by it too).

use crate::config::TrainConfig;
use crate::run::run_dir::StageScore;

pub use crate::run::run_dir::is_new_best;

/// When the training loop writes the `last` checkpoint besides the end of each epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CheckpointPolicy {
    /// Every this many optimizer steps (0 = only at epoch ends and on a stop).
    pub every_steps: usize,
}

impl CheckpointPolicy {
    /// The policy of `config.run.checkpoint_every_steps`.
    pub fn from_config(config: &TrainConfig) -> Self {
        CheckpointPolicy { every_steps: config.run.checkpoint_every_steps }
    }

    /// Whether `last` is written after optimizer step `step` (counted from 1), given whether the run stops
    /// after it.
    pub fn after_step(&self, step: u64, stopping: bool) -> bool {
        stopping || (self.every_steps > 0 && step.is_multiple_of(self.every_steps as u64))
    }
}

/// Whether validation runs after 0-based `epoch`: every `every` epochs, and after the last of `epochs`.
pub fn validates_after(epoch: usize, every: usize, epochs: usize) -> bool {
    (epoch + 1).is_multiple_of(every.max(1)) || epoch + 1 == epochs
}

/// The score an epoch ranks by: the last stage's ADD(-S)@0.1d + Proj2D@5px when validation ran; without a
/// validation part, minus the epoch's mean training loss; `None` when there is a validation part but it did
/// not run after this epoch.
pub fn epoch_score(validation: Option<&StageScore>, has_validation: bool, epoch_loss: f64) -> Option<f64> {
    match (validation, has_validation) {
        (Some(last), _) => Some(last.add_01d + last.proj2d_5px),
        (None, false) => Some(-epoch_loss),
        (None, true) => None,
    }
}
