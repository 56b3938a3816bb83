//! The run folder: the resolved config, `metrics.jsonl`, the checkpoints and the loss curve.

pub mod checkpoint;
pub mod load;
pub mod loss_curve;
pub mod official;
pub mod run_dir;
