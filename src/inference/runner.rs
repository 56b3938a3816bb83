//! Refinement of a sample list: each image is read once (the next ones on a background thread while this
//! one is refined), its samples' boxes are zoomed in on ([`PoseEstimator::prepare`]) and their crops
//! refined in batches that span images ([`ImageBatcher`], the path `dprost predict` takes), with per-image
//! times.

use super::batcher::{ImageBatcher, ImageEstimate};
use super::estimator::{ImageOptions, ObjectBox, PoseEstimator, SampleVisual};
use super::{PoseRefiner, RefineTarget, StageTiming};
use crate::bop::{Dataset, Split};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::util::prefetch::for_each_prefetched;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Images read ahead of the one being refined.
pub const PREFETCH_IMAGES: usize = 2;

/// How [`run`] batches and what it keeps.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Crops per refiner call (the crops of consecutive images fill a batch; the last may be short).
    pub batch_size: usize,
    /// Keep only the first this many stages (`None` = all).
    pub stages: Option<usize>,
    /// Indices into the sample list whose crop and per-stage renders are kept for pictures.
    pub keep_visuals: BTreeSet<usize>,
}

impl Default for RunOptions {
    /// Batches of 16, every stage, no visuals kept.
    fn default() -> Self {
        RunOptions { batch_size: 16, stages: None, keep_visuals: BTreeSet::new() }
    }
}

/// The poses and timings of a run over a sample list.
#[derive(Debug, Clone)]
pub struct InferenceOutput {
    /// The samples, in the order of `poses[s]`.
    pub samples: Vec<RefineTarget>,
    /// `poses[s][i]`: sample i's pose (mm) before stage 1 (s = 0) or after stage s; `None` for a sample
    /// without a box.
    pub poses: Vec<Vec<Option<Pose>>>,
    /// Seconds spent on each image (scene, image): reading and cropping it plus, of each batch its crops were
    /// in, the share of its crops.
    pub image_times: BTreeMap<(u32, u32), f64>,
    /// Each stage's time summed over all batches, ms.
    pub stage_timings: Vec<StageTiming>,
    /// Time spent reading images and cropping, ms.
    pub load_ms: f64,
    /// Time spent in the refiner calls, ms.
    pub refine_ms: f64,
    /// Visuals of the samples named in [`RunOptions::keep_visuals`].
    pub visuals: BTreeMap<usize, SampleVisual>,
}

impl InferenceOutput {
    /// The number of refinement stages (poses after the initial one).
    pub fn stages(&self) -> usize {
        self.poses.len().saturating_sub(1)
    }

    /// The number of images that had at least one sample refined.
    pub fn images(&self) -> usize {
        self.image_times.len()
    }
}

/// Refines every sample with a box, the crops of consecutive images in shared batches; samples without one
/// keep `None` poses.
pub fn run(
    refiner: &dyn PoseRefiner,
    dataset: &Dataset,
    split: &Split,
    samples: Vec<RefineTarget>,
    opts: &RunOptions,
) -> Result<InferenceOutput> {
    let estimator = PoseEstimator::with_dataset(refiner, dataset)?;
    let stages = estimator.check_stages(opts.stages)?;
    let mut batcher = ImageBatcher::new(&estimator, opts.batch_size, Some(stages))?;
    let ids = estimator.object_ids();
    if let Some(s) = samples.iter().find(|s| !ids.contains(&s.obj_id)) {
        return Err(Error::data(
            format!("scene {} image {}", s.scene_id, s.im_id),
            format!("object {} is not one the model refines (its objects: {ids:?})", s.obj_id),
        ));
    }
    let mut images: BTreeMap<(u32, u32), Vec<(usize, ObjectBox)>> = BTreeMap::new();
    for (i, s) in samples.iter().enumerate() {
        if let Some(bbox) = s.bbox {
            let b = ObjectBox { obj_id: s.obj_id, bbox, score: s.score };
            images.entry((s.scene_id, s.im_id)).or_default().push((i, b));
        }
    }
    let mut out = InferenceOutput {
        poses: vec![vec![None; samples.len()]; stages + 1],
        image_times: BTreeMap::new(),
        stage_timings: vec![StageTiming::default(); stages],
        load_ms: 0.0,
        refine_ms: 0.0,
        visuals: BTreeMap::new(),
        samples,
    };
    let bar = crate::util::progress::bar(images.values().map(|v| v.len() as u64).sum(), "refine");
    let images: Vec<_> = images.into_iter().collect();
    let read = |&((scene_id, im_id), _): &((u32, u32), Vec<(usize, ObjectBox)>)| {
        let start = Instant::now();
        let scene = split.scene(scene_id);
        let image = scene.and_then(|scene| Ok((scene.rgb(im_id)?, scene.intrinsics(im_id)?)));
        (image, start.elapsed().as_secs_f64() * 1e3)
    };
    let record = |out: &mut InferenceOutput, done: Vec<(Queued, ImageEstimate)>| {
        for ((key, idx, read_ms), est) in done {
            out.load_ms += read_ms + est.crop_ms;
            out.refine_ms += est.refine_ms;
            out.image_times.insert(key, (read_ms + est.crop_ms + est.refine_ms) / 1e3);
            for (acc, t) in out.stage_timings.iter_mut().zip(&est.stage_timings) {
                acc.add(t);
            }
            for (&i, object) in idx.iter().zip(est.objects) {
                for (stage, pose) in object.stages.iter().enumerate() {
                    out.poses[stage][i] = Some(*pose);
                }
                if let Some(visual) = object.visual.filter(|_| opts.keep_visuals.contains(&i)) {
                    out.visuals.insert(i, visual);
                }
            }
            bar.inc(idx.len() as u64);
        }
    };
    for_each_prefetched(
        &images,
        PREFETCH_IMAGES,
        read,
        |&((scene_id, im_id), ref items), (image, read_ms)| -> Result<()> {
            let (rgb, k) = image?;
            let (idx, boxes): (Vec<usize>, Vec<ObjectBox>) = items.iter().copied().unzip();
            let image = ImageOptions {
                label: format!("scene {scene_id} image {im_id}"),
                image_id: (scene_id, im_id),
                visuals: idx.iter().any(|i| opts.keep_visuals.contains(i)),
            };
            let prepared = estimator.prepare(&rgb, &k, &boxes, &image)?;
            record(&mut out, batcher.push(((scene_id, im_id), idx, read_ms), prepared)?);
            Ok(())
        },
    )?;
    record(&mut out, batcher.finish()?);
    bar.finish_and_clear();
    Ok(out)
}

/// An image waiting in the batcher: its (scene, image) ids, its samples' indices and the time reading it took.
type Queued = ((u32, u32), Vec<usize>, f64);
