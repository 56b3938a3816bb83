//! Workflows over the library: the demo end to end, and the evaluation of a trained model on a split.

pub mod demo;
pub mod eval_run;
