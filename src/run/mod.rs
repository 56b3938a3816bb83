//! The run folder: the resolved config, `metrics.jsonl`, the checkpoints, the loss curve and the lock that
//! keeps a second process out.

pub mod checkpoint;
pub mod load;
pub mod lock;
pub mod loss_curve;
pub mod official;
pub mod run_dir;
