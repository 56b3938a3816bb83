//! The inference entry point: a [`PoseEstimator`] takes one camera image, its intrinsics and 2-D boxes of
//! the objects in it, and returns each object's pose after every stage of the cascade, in millimetres.
//! `dprost predict` and `dprost eval --run` both go through it: each image is checked and zoomed in on
//! ([`PoseEstimator::prepare`]) and its crops refined with those of the images around it
//! ([`super::batcher::ImageBatcher`]).

use super::batcher::{ImageBatcher, ImageEstimate, PreparedImage};
use super::load::{load_models, ModelFiles};
use super::refiner_set::RefinerSet;
use super::trained::TrainedRefiner;
use super::PoseRefiner;
use crate::bop::Dataset;
use crate::error::{Error, Result};
use crate::geometry::zoom::{zoom, Zoom};
use crate::geometry::{BBox, Intrinsics, Pose};
use candle_core::Device;
use image::RgbImage;
use std::path::Path;
use std::time::Instant;

/// A box under this many pixels on its longer side is warned of: a crop of so few pixels shows nothing of the
/// object, and boxes given in normalised coordinates, not pixels, are all this small.
pub const TINY_BOX_PX: f64 = 2.0;

/// Whether `b` is under [`TINY_BOX_PX`] on its longer side.
pub fn is_tiny_box(b: &BBox) -> bool {
    b.w.max(b.h) < TINY_BOX_PX
}

/// Warns that the box `b`, which `what` names (its detection and image), is under [`TINY_BOX_PX`] on its
/// longer side; said for the first such box of a run only.
pub fn warn_tiny_box(what: &str, b: &BBox) {
    tracing::warn!(
        "{what} is a box of {}×{} px: boxes are (x, y, w, h) in pixels of the image, from its top-left corner \
         (boxes normalised to [0, 1] would all be this small); a crop of so few pixels shows nothing of the \
         object, and its pose is a guess (said for the first such box only)",
        b.w,
        b.h
    );
}

/// A box with less than this fraction of its area inside its image is warned of: one far larger than the
/// image, or mostly outside it, is often for another image size or in another form (x1, y1, x2, y2 read as
/// x, y, w, h), and its crop shows little of the image.
pub const MIN_INSIDE_FRACTION: f64 = 0.5;

/// Whether less than [`MIN_INSIDE_FRACTION`] of `b`'s area lies inside its `w` × `h` image.
pub fn is_mostly_outside(b: &BBox, (w, h): (u32, u32)) -> bool {
    b.fraction_inside((w as f64, h as f64)) < MIN_INSIDE_FRACTION
}

/// Warns that the box `b`, which `what` names (its detection and image), has less than
/// [`MIN_INSIDE_FRACTION`] of its area inside its `w` × `h` image; said for the first such box of a run only.
pub fn warn_mostly_outside(what: &str, b: &BBox, (w, h): (u32, u32)) {
    tracing::warn!(
        "{what} is a box [x, y, w, h] = [{}, {}, {}, {}] with only {:.1}% of its area inside the {w}×{h} image: \
         a box far larger than its image, or mostly outside it, is often for another image size or in another \
         form ((x1, y1, x2, y2) read as (x, y, w, h)); its crop shows little of the image, and its pose is \
         likely wrong (said for the first such box only)",
        b.x,
        b.y,
        b.w,
        b.h,
        100.0 * b.fraction_inside((w as f64, h as f64))
    );
}

/// A 2-D box of one object in an image, as a detector gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectBox {
    /// The object id (as in the training dataset's `models_info.json`).
    pub obj_id: u32,
    /// The box [x, y, w, h] in full-image pixels.
    pub bbox: BBox,
    /// The detector's confidence, copied to the result.
    pub score: f64,
}

impl ObjectBox {
    /// A box of `obj_id` with score 1.
    pub fn new(obj_id: u32, bbox: BBox) -> Self {
        ObjectBox { obj_id, bbox, score: 1.0 }
    }
}

/// What the cascade saw for one object: its crop and the reference rendered at each pose a stage started
/// from (for pictures).
#[derive(Debug, Clone, PartialEq)]
pub struct SampleVisual {
    /// Crop side in pixels.
    pub size: usize,
    /// The square zoom-in box in full-image pixels.
    pub square: BBox,
    /// The crop's intrinsics.
    pub k_crop: Intrinsics,
    /// The crop, planar `[3, size, size]` in [0, 1].
    pub crop: Vec<f32>,
    /// The render at each pose the stages saw, each planar `[3, size, size]`.
    pub renders: Vec<Vec<f32>>,
}

/// The estimated pose of one object.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectPose {
    /// The object id.
    pub obj_id: u32,
    /// The box's score.
    pub score: f64,
    /// The box it was refined from.
    pub bbox: BBox,
    /// The final pose (model → camera, mm): the last of `stages`.
    pub pose: Pose,
    /// The pose before stage 1 (`[0]`, from the box) and after each stage, mm.
    pub stages: Vec<Pose>,
    /// The crop and renders, when [`EstimateOptions::visuals`] asked for them.
    pub visual: Option<SampleVisual>,
}

/// How [`PoseEstimator::prepare`] names an image and what it keeps of it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImageOptions {
    /// How errors name the image (its file, or `scene S image I`).
    pub label: String,
    /// The scene and image ids handed to the refiner with each crop (a trained model ignores them).
    pub image_id: (u32, u32),
    /// Keep each object's crop and renders.
    pub visuals: bool,
}

/// How [`PoseEstimator::estimate_image`] runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateOptions {
    /// How errors name the image (its file, or `scene S image I`).
    pub label: String,
    /// Crops per forward pass; an image with more boxes takes several.
    pub batch_size: usize,
    /// Keep only the first this many stages (`None` = all).
    pub stages: Option<usize>,
    /// Keep each object's crop and renders.
    pub visuals: bool,
    /// The scene and image ids handed to the refiner with each crop (a trained model ignores them).
    pub image_id: (u32, u32),
}

impl Default for EstimateOptions {
    /// Errors name "image", 16 crops per pass, every stage, no visuals, ids (0, 0).
    fn default() -> Self {
        EstimateOptions {
            label: "image".into(),
            batch_size: 16,
            stages: None,
            visuals: false,
            image_id: (0, 0),
        }
    }
}

/// A pose estimator: a refiner (the trained cascade by default) and the radii of its objects.
pub struct PoseEstimator<R = TrainedRefiner> {
    refiner: R,
    radii: Vec<f64>,
}

impl PoseEstimator<TrainedRefiner> {
    /// The `best` checkpoint of the training run in `run_dir`, on `device`, with the dataset and reference
    /// features its config names.
    ///
    /// ```no_run
    /// use dprost::geometry::{BBox, Intrinsics};
    /// use dprost::inference::{ObjectBox, PoseEstimator};
    ///
    /// let est = PoseEstimator::load("runs/demo", &candle_core::Device::Cpu)?;
    /// let rgb = image::open("frame.png").expect("an image").to_rgb8();
    /// let intrinsics = Intrinsics { fx: 572.4, fy: 573.6, cx: 325.3, cy: 242.0 };
    /// let detections = [ObjectBox::new(1, BBox { x: 300.0, y: 200.0, w: 80.0, h: 90.0 })];
    /// for pose in est.estimate(&rgb, &intrinsics, &detections)? {
    ///     println!("object {}: R {:?}, t {:?} mm", pose.obj_id, pose.pose.r, pose.pose.t);
    /// }
    /// # Ok::<(), dprost::Error>(())
    /// ```
    pub fn load(run_dir: impl AsRef<Path>, device: &Device) -> Result<Self> {
        Ok(Self::open(&ModelFiles::run(run_dir), device)?.0)
    }

    /// The model of `files` on `device`, and the dataset it reads its objects from.
    pub fn open(files: &ModelFiles, device: &Device) -> Result<(Self, Dataset)> {
        let (mut models, dataset) = load_models(std::slice::from_ref(files), device)?;
        let estimator = Self::with_dataset(models.remove(0).1, &dataset)?;
        Ok((estimator, dataset))
    }
}

impl PoseEstimator<RefinerSet<TrainedRefiner>> {
    /// The models of one or more runs, each for its own objects (LINEMOD's one model per object), as one
    /// estimator on `device`. All read their objects from one dataset: the first's `dataset`, else the first model's
    /// `data.root`.
    pub fn open_set(files: &[ModelFiles], device: &Device) -> Result<(Self, Dataset)> {
        let (models, dataset) = load_models(files, device)?;
        Ok((Self::with_dataset(RefinerSet::new(models)?, &dataset)?, dataset))
    }
}

impl<R: PoseRefiner> PoseEstimator<R> {
    /// An estimator over `refiner` whose objects have the radii `radii` (mm, in the order of
    /// [`PoseRefiner::object_ids`]).
    pub fn new(refiner: R, radii: Vec<f64>) -> Result<Self> {
        if radii.len() != refiner.object_ids().len() || radii.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
            return Err(Error::argument(
                "PoseEstimator::new: radii",
                format!(
                    "expected {} positive radii (one per object {:?}), found {radii:?}",
                    refiner.object_ids().len(),
                    refiner.object_ids()
                ),
            ));
        }
        Ok(PoseEstimator { refiner, radii })
    }

    /// An estimator over `refiner` with the radii of its objects' `models/` meshes in `dataset`.
    pub fn with_dataset(refiner: R, dataset: &Dataset) -> Result<Self> {
        let radii = refiner.object_ids().iter().map(|&id| dataset.radius(id)).collect::<Result<_>>()?;
        Self::new(refiner, radii)
    }

    /// The refiner.
    pub fn refiner(&self) -> &R {
        &self.refiner
    }

    /// The objects it estimates.
    pub fn object_ids(&self) -> &[u32] {
        self.refiner.object_ids()
    }

    /// The number of cascade stages.
    pub fn stages(&self) -> usize {
        self.refiner.stages()
    }

    /// The number of stages to keep when `asked` (`None` = all); an error naming `--stages` outside 1 to
    /// [`PoseEstimator::stages`].
    pub fn check_stages(&self, asked: Option<usize>) -> Result<usize> {
        let n = self.stages();
        match asked {
            None => Ok(n),
            Some(k) if (1..=n).contains(&k) => Ok(k),
            Some(k) => {
                Err(Error::config("--stages", format!("{k} asked, the model has {n} stages (use 1 to {n})")))
            }
        }
    }

    /// The poses of the objects boxed in `rgb`, an image taken with `intrinsics`: one per box, in order.
    pub fn estimate(
        &self,
        rgb: &RgbImage,
        intrinsics: &Intrinsics,
        boxes: &[ObjectBox],
    ) -> Result<Vec<ObjectPose>> {
        Ok(self.estimate_image(rgb, intrinsics, boxes, &EstimateOptions::default())?.objects)
    }

    /// [`PoseEstimator::estimate`] with options, timings and, when asked, each object's crop and renders:
    /// [`PoseEstimator::prepare`], then the crops through the refiner `opts.batch_size` at a time, in the order
    /// of the boxes (an [`ImageBatcher`] of one image).
    pub fn estimate_image(
        &self,
        rgb: &RgbImage,
        intrinsics: &Intrinsics,
        boxes: &[ObjectBox],
        opts: &EstimateOptions,
    ) -> Result<ImageEstimate> {
        let mut batcher = ImageBatcher::new(self, opts.batch_size, opts.stages)?;
        let image =
            ImageOptions { label: opts.label.clone(), image_id: opts.image_id, visuals: opts.visuals };
        let prepared = self.prepare(rgb, intrinsics, boxes, &image)?;
        let mut done = batcher.push((), prepared)?;
        done.extend(batcher.finish()?);
        Ok(done.pop().expect("the one image pushed").1)
    }

    /// Checks an image, its intrinsics and boxes and zooms in on each box: squared (side
    /// `crop_scale`·max(w, h) about its centre) and resampled to the refiner's crop size under its
    /// conventions ([`crate::geometry::zoom`]), for an [`ImageBatcher`]. Errors name `image.label`:
    /// intrinsics that are not finite with fx, fy > 0, an empty image, a box that is not finite, has no area
    /// or lies wholly outside the image, an object the refiner does not know.
    pub fn prepare(
        &self,
        rgb: &RgbImage,
        intrinsics: &Intrinsics,
        boxes: &[ObjectBox],
        image: &ImageOptions,
    ) -> Result<PreparedImage> {
        let index = self.check_inputs(rgb, intrinsics, boxes, &image.label)?;
        let start = Instant::now();
        let size = self.refiner.crop_size();
        let conventions = self.refiner.conventions();
        let scale = self.refiner.crop_scale();
        let crops = boxes
            .iter()
            .zip(index)
            .map(|(b, obj_index)| Prepared {
                object: *b,
                obj_index,
                zoom: zoom(&conventions, rgb, None, intrinsics, &b.bbox, scale, size),
            })
            .collect();
        let crop_ms = start.elapsed().as_secs_f64() * 1e3;
        Ok(PreparedImage { crops, image_id: image.image_id, visuals: image.visuals, crop_ms })
    }

    /// The radius (mm) of the object at `obj_index` into [`PoseEstimator::object_ids`].
    pub(super) fn radius(&self, obj_index: u32) -> f64 {
        self.radii[obj_index as usize]
    }

    /// Checks the image, intrinsics and boxes; returns each box's object index into the refiner's objects.
    fn check_inputs(
        &self,
        rgb: &RgbImage,
        k: &Intrinsics,
        boxes: &[ObjectBox],
        label: &str,
    ) -> Result<Vec<u32>> {
        let (w, h) = (rgb.width() as f64, rgb.height() as f64);
        if w == 0.0 || h == 0.0 {
            return Err(Error::argument(label.to_string(), "the image has no pixels"));
        }
        for (name, v) in [("fx", k.fx), ("fy", k.fy), ("cx", k.cx), ("cy", k.cy)] {
            let positive = !name.starts_with('f') || v > 0.0;
            if !(v.is_finite() && positive) {
                let expected = if positive { "a finite number" } else { "a finite number > 0" };
                return Err(Error::argument(
                    format!("{label}: camera {name}"),
                    format!("{v}: expected {expected}"),
                ));
            }
        }
        boxes
            .iter()
            .enumerate()
            .map(|(i, b)| {
                self.check_box(b, &format!("{label}: detection {i} (object {})", b.obj_id), Some((w, h)))
            })
            .collect()
    }

    /// Checks a box on its own, or against a `width`×`height` image when `image` is given: its object must
    /// be one the refiner knows, its numbers finite with w, h > 0, and it must overlap the image. Returns the
    /// object's index into [`PoseEstimator::object_ids`]; errors name `what` and the field.
    pub fn check_box(&self, b: &ObjectBox, what: &str, image: Option<(f64, f64)>) -> Result<u32> {
        let ids = self.refiner.object_ids();
        let index = ids.iter().position(|&id| id == b.obj_id).ok_or_else(|| {
            Error::argument(
                format!("{what}: obj_id"),
                format!("object {} is not one the model refines (its objects: {ids:?})", b.obj_id),
            )
        })?;
        let BBox { x, y, w: bw, h: bh } = b.bbox;
        let shown = format!("[x, y, w, h] = [{x}, {y}, {bw}, {bh}]");
        if ![x, y, bw, bh].iter().all(|v| v.is_finite()) || bw <= 0.0 || bh <= 0.0 {
            return Err(Error::argument(
                format!("{what}: bbox"),
                format!("{shown}: expected finite numbers with w, h > 0"),
            ));
        }
        if let Some((w, h)) = image.filter(|&size| !b.bbox.overlaps_image(size)) {
            return Err(Error::argument(
                format!("{what}: bbox"),
                format!("{shown} lies outside the {w}×{h} image"),
            ));
        }
        Ok(index as u32)
    }
}

/// A box's crop, ready to stack.
pub(super) struct Prepared {
    /// The box it was cut from.
    pub object: ObjectBox,
    /// The object's index into the refiner's objects.
    pub obj_index: u32,
    /// The crop, its intrinsics and the frame it came from.
    pub zoom: Zoom,
}
