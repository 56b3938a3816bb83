//! Refinement across images: the crops of consecutive images share forward passes, `batch_size` at a time, so
//! that a split with one object per image (LINEMOD's test split) is not refined one crop at a time. Images
//! come back in the order they went in, each once all its crops are refined.

use super::estimator::{ObjectPose, PoseEstimator, Prepared, SampleVisual};
use super::{PoseRefiner, RefineBatch, SampleId, StageTiming};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::model::{read_poses, CascadeInput, InputRow};
use candle_core::{DType, Tensor};
use std::collections::VecDeque;
use std::time::Instant;

/// An image's boxes, checked and zoomed in, ready for an [`ImageBatcher`] (see [`PoseEstimator::prepare`]).
pub struct PreparedImage {
    pub(super) crops: Vec<Prepared>,
    pub(super) image_id: (u32, u32),
    pub(super) visuals: bool,
    pub(super) crop_ms: f64,
}

impl PreparedImage {
    /// The number of crops (one per box).
    pub fn len(&self) -> usize {
        self.crops.len()
    }

    /// Whether the image has no box.
    pub fn is_empty(&self) -> bool {
        self.crops.is_empty()
    }
}

/// The poses of one image and where the time went.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageEstimate {
    /// One pose per box, in the order of the boxes.
    pub objects: Vec<ObjectPose>,
    /// Each stage's time over the image's crops, ms: of each batch its crops were in, the share of its crops.
    pub stage_timings: Vec<StageTiming>,
    /// Squaring the boxes and resampling the crops, ms.
    pub crop_ms: f64,
    /// The refiner calls (stacking the batch, the forward pass, reading the poses back), ms: of each batch its
    /// crops were in, the share of its crops.
    pub refine_ms: f64,
}

/// Refines the crops of a stream of images in batches that may span images; each image is handed back with
/// a caller's tag `T` once its last crop is refined, in the order the images came.
///
/// On the CPU a crop's pose is the same bits whichever crops share its batch (every GEMM sums each value in
/// the same order at any batch size), so the batch size changes only the time.
pub struct ImageBatcher<'e, R, T> {
    estimator: &'e PoseEstimator<R>,
    batch_size: usize,
    keep: usize,
    queue: VecDeque<Pending<T>>,
}

/// An image in the queue: its crops, how many went into a batch, and its estimate so far.
struct Pending<T> {
    tag: T,
    image: PreparedImage,
    batched: usize,
    estimate: ImageEstimate,
}

impl<'e, R: PoseRefiner, T> ImageBatcher<'e, R, T> {
    /// A batcher over `estimator` that refines `batch_size` crops at a time and keeps the first `stages`
    /// stages (`None` = all); an error for a zero batch size or `stages` outside the model's.
    pub fn new(estimator: &'e PoseEstimator<R>, batch_size: usize, stages: Option<usize>) -> Result<Self> {
        let keep = estimator.check_stages(stages)?;
        if batch_size == 0 {
            return Err(Error::argument("batch size", "must be at least 1"));
        }
        Ok(ImageBatcher { estimator, batch_size, keep, queue: VecDeque::new() })
    }

    /// Queues an image, refines every full batch and returns the images that are now done, in order.
    pub fn push(&mut self, tag: T, image: PreparedImage) -> Result<Vec<(T, ImageEstimate)>> {
        let estimate = ImageEstimate {
            objects: Vec::with_capacity(image.len()),
            stage_timings: vec![StageTiming::default(); self.keep],
            crop_ms: image.crop_ms,
            refine_ms: 0.0,
        };
        self.queue.push_back(Pending { tag, image, batched: 0, estimate });
        while self.unrefined() >= self.batch_size {
            self.refine_next()?;
        }
        Ok(self.take_done())
    }

    /// Refines the crops left (the last batch may be short) and returns the remaining images, in order.
    pub fn finish(mut self) -> Result<Vec<(T, ImageEstimate)>> {
        while self.unrefined() > 0 {
            self.refine_next()?;
        }
        Ok(self.take_done())
    }

    /// The queued crops not yet in a batch.
    fn unrefined(&self) -> usize {
        self.queue.iter().map(|p| p.image.len() - p.batched).sum()
    }

    /// Refines the next `batch_size` queued crops (or all that are left) as one batch.
    fn refine_next(&mut self) -> Result<()> {
        let start = Instant::now();
        let mut rows: Vec<(usize, usize)> = Vec::with_capacity(self.batch_size);
        for (q, p) in self.queue.iter().enumerate() {
            let take = (p.image.len() - p.batched).min(self.batch_size - rows.len());
            rows.extend((p.batched..p.batched + take).map(|c| (q, c)));
        }
        let batch = self.make_batch(&rows)?;
        let refiner = self.estimator.refiner();
        let result = refiner.refine(&batch)?;
        if result.poses.len() < self.keep + 1 {
            return Err(Error::argument(
                "refiner output",
                format!(
                    "{} poses for a {}-stage cascade (expected the initial pose and one per stage)",
                    result.poses.len(),
                    self.keep
                ),
            ));
        }
        let poses = read_poses(&result.poses[..=self.keep], rows.len())?;
        let share = 1.0 / rows.len() as f64;
        let size = refiner.crop_size();
        for (row, &(q, c)) in rows.iter().enumerate() {
            let p = &mut self.queue[q];
            let crop = &p.image.crops[c];
            let radius = self.estimator.radius(crop.obj_index);
            let stages: Vec<Pose> = poses.iter().map(|stage| stage[row].scaled(radius)).collect();
            let visual = if p.image.visuals {
                let renders = result.renders.iter().take(self.keep).map(|r| row_values(r, row));
                Some(SampleVisual {
                    size,
                    square: crop.zoom.square,
                    k_crop: crop.zoom.k_crop,
                    crop: crop.zoom.crop.clone(),
                    renders: renders.collect::<Result<_>>()?,
                })
            } else {
                None
            };
            let b = crop.object;
            p.estimate.objects.push(ObjectPose {
                obj_id: b.obj_id,
                score: b.score,
                bbox: b.bbox,
                pose: stages[self.keep],
                stages,
                visual,
            });
            for (acc, t) in p.estimate.stage_timings.iter_mut().zip(&result.timings) {
                acc.add(&t.scaled(share));
            }
            p.batched = c + 1;
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 * share;
        for &(q, _) in &rows {
            self.queue[q].estimate.refine_ms += ms;
        }
        Ok(())
    }

    /// Stacks the queued crops `rows` (queue index, crop index) into a batch on the refiner's device.
    fn make_batch(&self, rows: &[(usize, usize)]) -> Result<RefineBatch> {
        let refiner = self.estimator.refiner();
        let mut inputs = Vec::with_capacity(rows.len());
        let mut ids = Vec::with_capacity(rows.len());
        for &(q, c) in rows {
            let p = &self.queue[q];
            let crop = &p.image.crops[c];
            let (scene_id, im_id) = p.image.image_id;
            inputs.push(InputRow {
                crop: &crop.zoom.crop,
                k_crop: &crop.zoom.k_crop,
                k_full: &crop.zoom.frame_k,
                bbox: &crop.zoom.frame_bbox,
                obj_index: crop.obj_index,
                rays: crop.zoom.rays.as_deref(),
            });
            ids.push(SampleId { scene_id, im_id, obj_id: crop.object.obj_id });
        }
        let input = CascadeInput::stack(&inputs, refiner.crop_size(), refiner.device())?;
        Ok(RefineBatch { input, ids })
    }

    /// Pops the images at the front of the queue whose crops are all refined.
    fn take_done(&mut self) -> Vec<(T, ImageEstimate)> {
        let mut done = Vec::new();
        while self.queue.front().is_some_and(|p| p.estimate.objects.len() == p.image.len()) {
            let p = self.queue.pop_front().expect("a front image");
            done.push((p.tag, p.estimate));
        }
        done
    }
}

/// Row `b` of a `[B, …]` tensor as f32 values.
fn row_values(t: &Tensor, b: usize) -> Result<Vec<f32>> {
    Ok(t.get(b)?.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?)
}
