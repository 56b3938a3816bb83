//! Inference: the [`PoseEstimator`] (one image, its intrinsics and boxes in; per-stage poses out), and
//! running it over a split: the targets and their boxes (detections or GT boxes), refinement in batches
//! that span images with per-stage poses and timings, and the results (BOP19 CSV, per-stage reports).
//!
//! Everything here is written over the [`PoseRefiner`] trait, which the trained cascade implements (and
//! [`RefinerSet`], several of them for disjoint objects); the [`oracle`] refiner implements it without a
//! network so that the whole path can be tested.

pub mod batcher;
pub mod estimator;
pub mod load;
pub mod oracle;
pub mod refiner_set;
pub mod results;
pub mod runner;
pub mod targets;
pub mod trained;

pub use batcher::{ImageBatcher, ImageEstimate, PreparedImage};
pub use estimator::{
    is_mostly_outside, is_tiny_box, warn_mostly_outside, warn_tiny_box, EstimateOptions, ImageOptions,
    ObjectBox, ObjectPose, PoseEstimator, SampleVisual, MIN_INSIDE_FRACTION, TINY_BOX_PX,
};
pub use load::{check_batch_size, load_refiner_set, LoadError, ModelFiles, BATCH_SIZE_FLAG, MAX_BATCH_SIZE};
pub use refiner_set::RefinerSet;
pub use results::{write_run_outputs, RunReport, RunReportOptions, StageRow, TimingRow};
pub use runner::{run, InferenceOutput, RunOptions, PREFETCH_IMAGES};
pub use targets::{build_targets, BoxSource, RefineTarget};

use crate::compat::Conventions;
use crate::error::Result;
use crate::model::CascadeInput;
use candle_core::{Device, Tensor};

/// One batch of zoom-in crops for a refiner, its tensors on the refiner's device.
#[derive(Debug, Clone)]
pub struct RefineBatch {
    /// Crops (`[B, 3, S, S]`, S = the refiner's crop size), intrinsics, boxes and object indices into
    /// [`PoseRefiner::object_ids`].
    pub input: CascadeInput,
    /// Which image and object each row comes from (for logging and for test refiners; a trained model
    /// ignores it).
    pub ids: Vec<SampleId>,
}

/// The image and object a batch row comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SampleId {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
}

/// Wall-clock milliseconds a stage spent in its three parts for one batch.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageTiming {
    /// The rays through the crop and the initial pose (stage 1 only).
    pub rays_ms: f64,
    /// The render at the current pose: the projector, which computes the grid points as it marches (or the
    /// mesh renderer).
    pub render_ms: f64,
    /// The pose estimator network and the pose update.
    pub network_ms: f64,
}

impl StageTiming {
    /// The sum of the three parts.
    pub fn total_ms(&self) -> f64 {
        self.rays_ms + self.render_ms + self.network_ms
    }

    /// Adds `other` part by part.
    pub fn add(&mut self, other: &StageTiming) {
        self.rays_ms += other.rays_ms;
        self.render_ms += other.render_ms;
        self.network_ms += other.network_ms;
    }

    /// Every part multiplied by `factor`.
    pub fn scaled(&self, factor: f64) -> StageTiming {
        StageTiming {
            rays_ms: self.rays_ms * factor,
            render_ms: self.render_ms * factor,
            network_ms: self.network_ms * factor,
        }
    }
}

/// What a refiner returns for a batch.
#[derive(Debug, Clone)]
pub struct RefineOutput {
    /// The pose before stage 1 (`[0]`, from the box) and after each stage (`[i]`): rotation `[B, 3, 3]` and
    /// translation `[B, 3]` in radius units (millimetres divided by the object's radius).
    pub poses: Vec<(Tensor, Tensor)>,
    /// The reference rendered at `poses[i]` as stage i + 1 saw it, `[B, 3, H, W]` in [0, 1]; at most one per
    /// pose.
    pub renders: Vec<Tensor>,
    /// The time each stage took on this batch.
    pub timings: Vec<StageTiming>,
}

/// A trained (or test) pose refiner: crops and boxes in, one pose per cascade stage out.
pub trait PoseRefiner {
    /// The side of the square crops it takes, in pixels.
    fn crop_size(&self) -> usize;
    /// The side of the square zoom-in box as a multiple of max(w, h) of the detection box.
    fn crop_scale(&self) -> f64;
    /// The objects it refines; `RefineBatch::input.obj_index` indexes this list.
    fn object_ids(&self) -> &[u32];
    /// The number of refinement stages (poses after the initial one).
    fn stages(&self) -> usize;
    /// The device its tensors live on.
    fn device(&self) -> &Device;
    /// The conventions its crops are zoomed under (a required method, so that no wrapper can fall back to
    /// dprost's for a model trained under the authors').
    fn conventions(&self) -> Conventions;
    /// Refines a batch.
    fn refine(&self, batch: &RefineBatch) -> Result<RefineOutput>;
}

impl<R: PoseRefiner + ?Sized> PoseRefiner for &R {
    fn crop_size(&self) -> usize {
        (**self).crop_size()
    }

    fn crop_scale(&self) -> f64 {
        (**self).crop_scale()
    }

    fn object_ids(&self) -> &[u32] {
        (**self).object_ids()
    }

    fn stages(&self) -> usize {
        (**self).stages()
    }

    fn device(&self) -> &Device {
        (**self).device()
    }

    fn conventions(&self) -> Conventions {
        (**self).conventions()
    }

    fn refine(&self, batch: &RefineBatch) -> Result<RefineOutput> {
        (**self).refine(batch)
    }
}
