//! Training: a run in its locked folder from start or resume to summary, one epoch of steps, one checked
//! optimizer step, the rules for checkpoints, validation and `best`, the learning-rate schedule, validation on
//! held-out data and what a Ctrl-C that exits at once keeps of a run.

pub mod data_wait;
mod epoch;
mod in_folder;
pub mod open;
pub mod policy;
pub mod schedule;
mod session;
pub mod signal;
mod step;
mod trainer;
pub mod validate;

pub use data_wait::{data_wait_hint, DATA_WAIT_HINT};
pub use in_folder::{train_in, Trained};
pub use open::{open_or_resume, run_differences, Existing, OpenedRun, Start};
pub use step::{checked_step, StepLoss};
pub use trainer::{score_as_validation, train, Scores, StepHook, StopReason, TrainOptions, TrainSummary};
