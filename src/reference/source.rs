//! From a BOP dataset to a reference feature: gather an object's training instances, select the reference
//! views, zoom each like a training crop (GT `bbox_obj`, no noise, amodal `mask/`), and carve.

use super::carve::{carve_with, Interp, View};
use super::select::{select, Candidate, MIN_VISIB_FRACT};
use crate::bop::Dataset;
use crate::compat::Compat;
use crate::error::{Error, Result};
use crate::geometry::BBox;
use crate::reference::{ReferenceFeature, ReferenceView};

/// The settings of one carving.
#[derive(Debug, Clone)]
pub struct CarveOptions {
    /// The split the reference views come from.
    pub split: String,
    /// Number of reference views N_ref.
    pub n_ref: usize,
    /// Side S of the volume in voxels.
    pub size: usize,
    /// Side of each view's zoomed crop in pixels.
    pub crop_size: usize,
    /// How views are sampled at projected voxel centres.
    pub interp: Interp,
    /// Candidates need visib_fract above this.
    pub min_visib_fract: f64,
    /// The conventions of the carving: dprost's, or the authors' (`carving_feature`: half-resolution
    /// RoIAlign views, voxels at −1 + 2i/S, summed colours, bilinear reads; `interp` is then ignored).
    pub compat: Compat,
}

impl Default for CarveOptions {
    /// The paper's settings: 8 views of the train split, S = 128, 128-pixel crops, nearest sampling.
    fn default() -> Self {
        CarveOptions {
            split: "train".into(),
            n_ref: 8,
            size: 128,
            crop_size: 128,
            interp: Interp::Nearest,
            min_visib_fract: MIN_VISIB_FRACT,
            compat: Compat::Dprost,
        }
    }
}

/// A carving and the zoomed views it was carved from (for the preview).
#[derive(Debug, Clone)]
pub struct Carved {
    /// The reference feature.
    pub feature: ReferenceFeature,
    /// The chosen views, zoomed, in the order chosen.
    pub views: Vec<View>,
}

/// Carves the reference feature of `obj_id` from the training instances of `dataset`.
///
/// Errors: an unknown object, a missing split or scene file, no `scene_gt_info.json` (needed for
/// visib_fract), too few well-visible instances, or unreadable images and masks.
pub fn build_reference(dataset: &Dataset, obj_id: u32, opts: &CarveOptions) -> Result<Carved> {
    dataset.model_info(obj_id)?;
    if opts.crop_size == 0 {
        return Err(Error::argument("crop size", "0; expected at least 1 pixel"));
    }
    let split = dataset.split(&opts.split)?;
    let mut instances = Vec::new();
    for inst in split.instances()?.into_iter().filter(|i| i.obj_id == obj_id) {
        let Some(info) = inst.info.clone() else {
            return Err(Error::data(
                format!("split {}, scene {}, image {}", opts.split, inst.scene_id, inst.im_id),
                "scene_gt_info.json has no entry for this instance; reference selection needs its \
                 visib_fract and px_count_visib",
            ));
        };
        instances.push((inst, info));
    }
    let candidates: Vec<Candidate> = instances
        .iter()
        .map(|(inst, info)| Candidate {
            scene_id: inst.scene_id,
            im_id: inst.im_id,
            gt_id: inst.gt_id,
            rotation: inst.pose.r,
            px_count_visib: info.px_count_visib,
            visib_fract: info.visib_fract,
        })
        .collect();
    let context = format!("object {obj_id} in split {}", opts.split);
    let chosen = select(&candidates, opts.n_ref, opts.min_visib_fract, &context)?;
    let conv = opts.compat.conventions();
    let mut views = Vec::with_capacity(chosen.len());
    let mut refs = Vec::with_capacity(chosen.len());
    for &i in &chosen {
        let (inst, info) = &instances[i];
        let bbox = BBox::from_xywh(info.bbox_obj);
        if !(bbox.w > 0.0 && bbox.h > 0.0) {
            return Err(Error::data(
                format!(
                    "split {}, scene {}, image {}, gt {}",
                    opts.split, inst.scene_id, inst.im_id, inst.gt_id
                ),
                format!("bbox_obj {:?} has no area", info.bbox_obj),
            ));
        }
        let scene = split.scene(inst.scene_id)?;
        let rgb = scene.rgb(inst.im_id)?;
        let mask = scene.mask(inst.im_id, inst.gt_id, false)?;
        let k = scene.intrinsics(inst.im_id)?;
        views.push(View::zoomed_with(&conv, &rgb, &mask, &bbox, &k, inst.pose, opts.crop_size));
        refs.push(ReferenceView {
            scene_id: inst.scene_id,
            im_id: inst.im_id,
            gt_id: inst.gt_id,
            rotation: inst.pose.r_row_major(),
            translation: [inst.pose.t.x, inst.pose.t.y, inst.pose.t.z],
        });
    }
    let radius = dataset.radius(obj_id)?;
    let interp = if opts.compat.is_dprost() { opts.interp } else { Interp::Bilinear };
    let volume = carve_with(&views, radius, opts.size, interp, conv.carve_grid, conv.colour)?;
    let feature = ReferenceFeature {
        obj_id,
        radius,
        size: volume.size,
        rgb: volume.rgb,
        mask: volume.mask,
        views: refs,
        compat: opts.compat,
    };
    Ok(Carved { feature, views })
}
