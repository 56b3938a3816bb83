//! Workflows over the library: the demo end to end, the evaluation of a trained model on a split, and
//! prediction on your own images.

pub mod demo;
pub mod eval_run;
pub mod predict;
