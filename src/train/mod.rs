//! Training: a run from start or resume to summary, one epoch of steps, one checked optimizer step, the rules for checkpoints,
//! validation and `best`, the learning-rate schedule, validation on held-out data and Ctrl-C handling.

pub mod data_wait;
mod epoch;
pub mod open;
pub mod policy;
pub mod schedule;
mod session;
pub mod signal;
mod step;
mod trainer;
pub mod validate;

pub use data_wait::{data_wait_hint, DATA_WAIT_HINT};
pub use open::{open_or_resume, run_differences, Existing, OpenedRun, Start};
pub use step::{checked_step, StepLoss};
pub use trainer::{train, Scores, StepHook, StopReason, TrainOptions, TrainSummary};
