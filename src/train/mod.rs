//! Training: the loop and its validation, the run directory, checkpoints, the learning-rate schedule, RNG
//! state and Ctrl-C handling.

pub mod checkpoint;
pub mod rng;
pub mod run_dir;
pub mod schedule;
pub mod signal;
pub mod trainer;
pub mod validate;
