//! From a BOP dataset to a reference feature: gather an object's training instances, select the reference
//! views (the plan), check every image they need before carving any object, zoom each like a training
//! crop (GT `bbox_obj`, no noise, amodal `mask/`), and carve.

use super::carve::{carve_with, Interp, View};
use super::record::{carve_flags, view_flags, Carving, ListedImages};
use super::select::{select, Candidate, NRefSetting, MIN_VISIB_FRACT};
use crate::bop::check::{check_images, check_models, ImageCheck};
use crate::bop::{listed_images, Dataset, GtInfo, InstanceRef, ListFile, ModelSet};
use crate::compat::Compat;
use crate::error::{Error, Result};
use crate::geometry::BBox;
use crate::reference::{ReferenceFeature, ReferenceView};
use crate::util::memory::check_fits;
use crate::util::progress::{note, warn_note};
use std::path::Path;

/// The settings of one carving.
#[derive(Debug, Clone)]
pub struct CarveOptions {
    /// The split the reference views come from.
    pub split: String,
    /// Image lists restricting the views to the images they name (e.g. LM's training 15 % of its `test`
    /// split); empty = every image of the split.
    pub lists: Vec<ListFile>,
    /// Number of reference views N_ref.
    pub n_ref: usize,
    /// What sets N_ref, for the advice of the error when too few views are eligible.
    pub n_ref_setting: NRefSetting,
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
            lists: Vec::new(),
            n_ref: 8,
            n_ref_setting: NRefSetting::default(),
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
    /// The settings it was carved with, which its file records.
    pub carving: Carving,
}

impl Carved {
    /// Writes the reference feature to `path` with its carving record, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.feature.save_with(path, Some(&self.carving))
    }
}

impl CarveOptions {
    /// Checks the sizes: at least one view, bounds on S, the crop side and N_ref, and the memory a carving
    /// of S³ voxels needs (about 48·S³ bytes: the volumes, their bytes and the file) against the machine's.
    pub fn validate(&self) -> Result<()> {
        let bounds = [
            ("--size", self.size, 1024),
            ("--crop-size", self.crop_size, 4096),
            ("--n-ref", self.n_ref, 256),
        ];
        for (flag, value, max) in bounds {
            if value == 0 || value > max {
                return Err(Error::config(flag, format!("{value}; expected 1 to {max}")));
            }
        }
        let bytes = 48u64.saturating_mul((self.size as u64).pow(3));
        check_fits("--size", &format!("carving a {0}×{0}×{0} volume", self.size), bytes)
    }

    /// The sampling the views are read with: `interp`, or bilinear under the authors' conventions.
    fn effective_interp(&self) -> Interp {
        if self.compat.is_dprost() {
            self.interp
        } else {
            Interp::Bilinear
        }
    }

    /// The record of these settings that a reference file keeps (the lists' paths made absolute).
    pub fn carving(&self) -> Result<Carving> {
        let lists = self
            .lists
            .iter()
            .map(|l| Ok(ListedImages { file: crate::util::fs::absolute(&l.path)?, scene: l.scene }))
            .collect::<Result<_>>()?;
        Ok(Carving {
            split: self.split.clone(),
            lists,
            n_ref: self.n_ref,
            crop_size: self.crop_size,
            interp: self.effective_interp().name().into(),
            min_visib_fract: self.min_visib_fract,
        })
    }

    /// The flags of `dprost carve` that choose these views: `--split S [--list [SCENE=]FILE …]`.
    pub fn view_flags(&self) -> String {
        let lists: Vec<ListedImages> =
            self.lists.iter().map(|l| ListedImages { file: l.path.clone(), scene: l.scene }).collect();
        view_flags(&self.split, &lists)
    }

    /// The flags of `dprost carve` that carve with these settings, the conventions first.
    pub fn flags(&self) -> String {
        carve_flags(
            self.compat,
            &self.view_flags(),
            self.n_ref,
            self.size,
            self.crop_size,
            self.interp.name(),
        )
    }
}

/// The views chosen for one object's reference feature.
#[derive(Debug, Clone)]
pub struct ReferencePlan {
    /// The object.
    pub obj_id: u32,
    /// The chosen instances and their `scene_gt_info.json` entries, in the order chosen.
    views: Vec<(InstanceRef, GtInfo)>,
}

/// Chooses the reference views of `obj_id` from the training instances of `dataset` (JSON only).
///
/// Errors: an unknown object, a missing split or scene file, no `scene_gt_info.json` (needed for
/// visib_fract), too few well-visible instances, or a chosen view whose box has no area.
pub fn plan_reference(dataset: &Dataset, obj_id: u32, opts: &CarveOptions) -> Result<ReferencePlan> {
    dataset.model_info(obj_id)?;
    plan_from(&view_pool(dataset, opts)?, obj_id, opts)
}

/// The instances of `opts.split` that may lend a reference view: those of the listed images when
/// `opts.lists` names any, else all of them.
fn view_pool(dataset: &Dataset, opts: &CarveOptions) -> Result<Vec<InstanceRef>> {
    let split = dataset.split(&opts.split)?;
    let mut pool = split.instances()?;
    if !opts.lists.is_empty() {
        let listed = listed_images(&split, &opts.lists, "--list", None)?;
        pool.retain(|i| listed.contains(&(i.scene_id, i.im_id)));
    }
    Ok(pool)
}

/// Chooses the reference views of `obj_id` among `pool`'s instances of it.
fn plan_from(pool: &[InstanceRef], obj_id: u32, opts: &CarveOptions) -> Result<ReferencePlan> {
    let mut instances = Vec::new();
    for inst in pool.iter().filter(|i| i.obj_id == obj_id).cloned() {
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
    let lists = if opts.lists.is_empty() { "" } else { ", in the --list images" };
    let context = format!("object {obj_id} in split {}{lists}", opts.split);
    let chosen = select(&candidates, opts.n_ref, opts.min_visib_fract, &context, &opts.n_ref_setting)?;
    let views: Vec<(InstanceRef, GtInfo)> = chosen.iter().map(|&i| instances[i].clone()).collect();
    for (inst, info) in &views {
        if !(info.bbox_obj[2] > 0.0 && info.bbox_obj[3] > 0.0) {
            return Err(Error::data(
                format!(
                    "split {}, scene {}, image {}, gt {}",
                    opts.split, inst.scene_id, inst.im_id, inst.gt_id
                ),
                format!("bbox_obj {:?} has no area", info.bbox_obj),
            ));
        }
    }
    Ok(ReferencePlan { obj_id, views })
}

impl ReferencePlan {
    /// The chosen views as a reference file records them, in the order chosen.
    pub fn reference_views(&self) -> Vec<ReferenceView> {
        self.views
            .iter()
            .map(|(inst, _)| ReferenceView {
                scene_id: inst.scene_id,
                im_id: inst.im_id,
                gt_id: inst.gt_id,
                rotation: inst.pose.r_row_major(),
                translation: [inst.pose.t.x, inst.pose.t.y, inst.pose.t.z],
            })
            .collect()
    }
}

/// The plans of every object of `ids`, after the pre-flight of all of them at once: the options' sizes,
/// each object's mesh and views, and every image and amodal mask the carving will read (headers only).
pub fn plan_references(dataset: &Dataset, ids: &[u32], opts: &CarveOptions) -> Result<Vec<ReferencePlan>> {
    opts.validate()?;
    let started = std::time::Instant::now();
    let mut problems = check_models(dataset, ids, ModelSet::Models);
    let mut plans = Vec::with_capacity(ids.len());
    match view_pool(dataset, opts) {
        Ok(pool) => {
            for &id in ids {
                match dataset.model_info(id).and_then(|_| plan_from(&pool, id, opts)) {
                    Ok(plan) => plans.push(plan),
                    Err(e) => problems.push(e),
                }
            }
        }
        Err(e) => problems.push(e),
    }
    let split = dataset.split(&opts.split)?;
    let images: Vec<ImageCheck> = plans
        .iter()
        .flat_map(|p| &p.views)
        .map(|(inst, _)| ImageCheck {
            scene_id: inst.scene_id,
            im_id: inst.im_id,
            masks: vec![(inst.gt_id, false)],
        })
        .collect();
    problems.extend(check_images(dataset, &split, &images));
    Error::check_all(format!("the pre-flight of carving {} objects", ids.len()), problems)?;
    note(&format!(
        "carve pre-flight: {} objects, {} views checked in {:.2} s",
        ids.len(),
        images.len(),
        started.elapsed().as_secs_f64()
    ));
    Ok(plans)
}

/// The chosen views of `plan`, each read and zoomed as `opts` carve from them, in the order chosen.
pub fn zoomed_views(dataset: &Dataset, plan: &ReferencePlan, opts: &CarveOptions) -> Result<Vec<View>> {
    let split = dataset.split(&opts.split)?;
    let conv = opts.compat.conventions();
    let mut views = Vec::with_capacity(plan.views.len());
    for (inst, info) in &plan.views {
        let scene = split.scene(inst.scene_id)?;
        let rgb = scene.rgb(inst.im_id)?;
        let mask = scene.mask(inst.im_id, inst.gt_id, false)?;
        let k = scene.intrinsics(inst.im_id)?;
        let bbox = BBox::from_xywh(info.bbox_obj);
        views.push(View::zoomed_with(&conv, &rgb, &mask, &bbox, &k, inst.pose, opts.crop_size));
    }
    Ok(views)
}

/// Carves the reference feature of `plan`'s object from its chosen views.
pub fn carve_planned(dataset: &Dataset, plan: &ReferencePlan, opts: &CarveOptions) -> Result<Carved> {
    let conv = opts.compat.conventions();
    let views = zoomed_views(dataset, plan, opts)?;
    let radius = dataset.radius(plan.obj_id)?;
    let volume =
        carve_with(&views, radius, opts.size, opts.effective_interp(), conv.carve_grid, conv.colour)?;
    check_kept(plan, &volume.mask)?;
    let feature = ReferenceFeature {
        obj_id: plan.obj_id,
        radius,
        size: volume.size,
        rgb: volume.rgb,
        mask: volume.mask,
        views: plan.reference_views(),
        compat: opts.compat,
    };
    Ok(Carved { feature, views, carving: opts.carving()? })
}

/// Refuses a carving that kept no voxel, which would train and evaluate against an empty object, and warns of
/// one that kept every voxel, whose views' masks cover the whole cube about a sphere of the model's radius.
fn check_kept(plan: &ReferencePlan, mask: &[f32]) -> Result<()> {
    let kept = mask.iter().filter(|&&m| m >= 0.5).count();
    let views = || {
        let ids: Vec<String> =
            plan.views.iter().map(|(v, _)| format!("{}/{}/{}", v.scene_id, v.im_id, v.gt_id)).collect();
        ids.join(" ")
    };
    if kept == 0 {
        return Err(Error::data(
            format!("object {}'s carved volume", plan.obj_id),
            format!(
                "no voxel lies inside the masks of all {} views (scene/image/gt {}): their masks are empty \
                 where the object is, or the poses, the intrinsics or the model's size do not fit the images",
                plan.views.len(),
                views()
            ),
        ));
    }
    if kept == mask.len() {
        warn_note(&format!(
            "carving object {}: every voxel lies inside the masks of all {} views (scene/image/gt {}): the \
             model is far smaller than the object in the images (a model in metres, the poses in mm?) or the \
             masks cover the whole crop",
            plan.obj_id,
            plan.views.len(),
            views()
        ));
    }
    Ok(())
}

/// Carves the reference feature of `obj_id` from the training instances of `dataset`: [`plan_reference`]
/// then [`carve_planned`].
pub fn build_reference(dataset: &Dataset, obj_id: u32, opts: &CarveOptions) -> Result<Carved> {
    opts.validate()?;
    carve_planned(dataset, &plan_reference(dataset, obj_id, opts)?, opts)
}
