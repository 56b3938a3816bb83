//! One training sample: the noisy box around a GT instance, the zoom-in crop and its intrinsics, and the GT
//! pose.

use crate::bop::InstanceRef;
use crate::config::DataConfig;
use crate::data::augment::augment;
use crate::data::set::{Source, TrainingSet};
use crate::error::{Error, Result};
use crate::geometry::crop::{crop_intrinsics, crop_rgb, square_box};
use crate::geometry::{BBox, Intrinsics, Pose};
use rand::Rng;
use rand_distr::StandardNormal;

/// A prepared sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Real or PBR.
    pub source: Source,
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// GT index in the image.
    pub gt_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Position of the object among the trained objects (its reference volume).
    pub obj_index: usize,
    /// Object radius r in mm (max vertex norm).
    pub radius: f64,
    /// The box the sample was made from (the noisy training box), full-image pixels.
    pub bbox: BBox,
    /// The square zoom-in box.
    pub square: BBox,
    /// The full image's intrinsics.
    pub k_full: Intrinsics,
    /// The crop's intrinsics.
    pub k_crop: Intrinsics,
    /// The crop, planar [3, size, size], values in [0, 1].
    pub crop: Vec<f32>,
    /// The GT model-to-camera pose in mm.
    pub pose: Pose,
}

impl Sample {
    /// The GT pose in radius units (translation divided by r), as the model works with it.
    pub fn pose_radius_units(&self) -> Pose {
        Pose { r: self.pose.r, t: self.pose.t / self.radius }
    }
}

/// The GT box with independent Gaussian noise on each corner coordinate: std `std`·w for x and `std`·h for
/// y (the official code's rule). The corners are reordered if they cross, and the box is at least 1 px wide
/// and high.
pub fn noisy_box<R: Rng>(gt: &BBox, std: f64, rng: &mut R) -> BBox {
    let mut n = || rng.sample::<f64, _>(StandardNormal);
    let x1 = gt.x + n() * std * gt.w;
    let y1 = gt.y + n() * std * gt.h;
    let x2 = gt.x + gt.w + n() * std * gt.w;
    let y2 = gt.y + gt.h + n() * std * gt.h;
    let (x1, x2) = (x1.min(x2), x1.max(x2));
    let (y1, y2) = (y1.min(y2), y1.max(y2));
    let (cx, cy) = (0.5 * (x1 + x2), 0.5 * (y1 + y2));
    let (w, h) = ((x2 - x1).max(1.0), (y2 - y1).max(1.0));
    BBox { x: cx - 0.5 * w, y: cy - 0.5 * h, w, h }
}

/// Prepares the sample of `inst` from `source`: reads the image, draws the noisy box (noise std
/// `cfg.box_noise`), crops and, when `train` and `cfg.augment.enabled`, augments the crop.
pub fn prepare<R: Rng>(
    set: &TrainingSet,
    source: Source,
    inst: &InstanceRef,
    cfg: &DataConfig,
    train: bool,
    rng: &mut R,
) -> Result<Sample> {
    let scene = set.split(source)?.scene(inst.scene_id)?;
    let info = inst.info.as_ref().ok_or_else(|| {
        Error::data(
            format!("scene {} image {} gt {}", inst.scene_id, inst.im_id, inst.gt_id),
            "has no scene_gt_info.json entry".to_string(),
        )
    })?;
    let gt = BBox::from_xywh(info.bbox(cfg.box_source));
    let bbox = noisy_box(&gt, cfg.box_noise, rng);
    let square = square_box(&bbox, cfg.crop_scale);
    let k_full = scene.intrinsics(inst.im_id)?;
    let k_crop = crop_intrinsics(&k_full, &square, cfg.crop_size);
    let image = scene.rgb(inst.im_id)?;
    let mut crop = crop_rgb(&image, &square, cfg.crop_size);
    if train && cfg.augment.enabled {
        augment(&mut crop, cfg.crop_size, &cfg.augment, rng);
    }
    Ok(Sample {
        source,
        scene_id: inst.scene_id,
        im_id: inst.im_id,
        gt_id: inst.gt_id,
        obj_id: inst.obj_id,
        obj_index: set.object_index(inst.obj_id)?,
        radius: set.radius(inst.obj_id)?,
        bbox,
        square,
        k_full,
        k_crop,
        crop,
        pose: inst.pose,
    })
}
