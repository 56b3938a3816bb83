//! Workflows over the library: the demo end to end, the evaluation of pose estimates from results files and
//! of a trained model on a split, prediction on your own images, and the import of an authors' checkpoint.

pub mod demo;
pub mod eval_estimates;
pub mod eval_run;
pub mod import_official;
pub mod predict;
