//! Pose metrics: ADD, ADD-S (exact nearest neighbour by candidate grid and kd-tree), Proj2D, RE, TE, recalls,
//! the VOCap AUC and COCO's average precision; the BOP19 errors MSSD, MSPD and VSD.
//!
//! The per-estimate errors follow the BOP toolkit's `pose_error.py` (`add`, `adi`, `proj`, `re`, `te`,
//! `mssd`, `mspd`, `vsd`); the AUC follows the YCB-Video toolbox's VOCap rule (`docs/ARCHITECTURE.md`,
//! "Evaluation protocol"). Scoring a whole results file against a dataset is one layer up, in `evaluation`.

mod auc;
mod bop19;
mod candidate_grid;
mod knn;
mod nearest;
mod pose_error;
mod symmetry;
mod vsd;

pub use auc::{average_precision, recall, vocap_auc};
pub use bop19::{
    fraction_thresholds, mspd, mspd_thresholds, mssd, mssd_mm_thresholds, sphere_projections_overlap,
    spheres_overlap, vsd_taus, BOP19_SYMMETRY_STEPS, MSPD_REFERENCE_WIDTH, VSD_DELTA_MM,
};
pub use pose_error::{add, adi, pose_errors, proj, re, te, ModelPoints, PoseErrors};
pub use symmetry::{symmetric_re_te, symmetry_transforms, CONTINUOUS_STEPS};
pub use vsd::{vsd, DepthMap, ModelDepth};
