//! The training instances: the real and PBR GT instances a config selects, and the validation part held out
//! of the real ones.

use crate::bop::check::check_models;
use crate::bop::{listed_images, Dataset, InstanceRef, ModelSet, Split};
use crate::config::{DataConfig, SplitConfig};
use crate::error::{Error, Result};
use crate::util::progress::warn_note;
use crate::util::rng::derived_rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};

/// Tag of the RNG that chooses the validation images.
const VALIDATION_TAG: u64 = 0x7661_6c69;

/// Where an instance comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Source {
    /// The real training split.
    Real,
    /// The PBR split.
    Pbr,
}

/// The trained objects scored (and trained) as symmetric, and where that set comes from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SymmetricSet {
    /// The object ids, ascending.
    pub objects: Vec<u32>,
    /// Where the set comes from: `data.symmetric_objects` or `models_info.json symmetries`.
    pub source: String,
}

/// The selected instances of one run, with the splits and dataset they come from.
#[derive(Debug)]
pub struct TrainingSet {
    dataset: Dataset,
    real_split: Split,
    pbr_split: Option<Split>,
    /// Real instances trained on, in split order.
    pub train: Vec<InstanceRef>,
    /// Real instances held out for validation, in split order.
    pub validation: Vec<InstanceRef>,
    /// PBR instances.
    pub pbr: Vec<InstanceRef>,
    objects: Vec<u32>,
    radii: BTreeMap<u32, f64>,
}

impl TrainingSet {
    /// Opens the dataset and splits of `cfg`, selects the instances (objects filter, image lists, visible
    /// fraction, a usable box) and holds out `validation_fraction` of the real images, chosen by `seed`.
    pub fn open(cfg: &DataConfig, seed: u64, validation_fraction: f64) -> Result<Self> {
        let dataset = Dataset::open(&cfg.root).map_err(|e| e.from_config_key("data.root"))?;
        let objects = objects_of(&dataset, cfg)?;
        warn_untrained_symmetric(cfg, &objects);
        let radii = radii(&dataset, &objects)?;
        let real_split = open_split(&dataset, &cfg.real)?;
        let real = select(&real_split, &cfg.real, "data.real", cfg, &objects)?;
        if real.is_empty() {
            return Err(Error::data(
                format!("{}", real_split.dir().display()),
                format!(
                    "no real training instance of objects {objects:?} (visib_fract ≥ {}{})",
                    cfg.min_visib_fract,
                    if cfg.real.lists.is_empty() { "" } else { ", in the image lists" }
                ),
            ));
        }
        let (pbr_split, pbr) = if cfg.n_pbr > 0 {
            let split = open_split(&dataset, &cfg.pbr)?;
            let pbr = select(&split, &cfg.pbr, "data.pbr", cfg, &objects)?;
            if pbr.is_empty() {
                return Err(Error::data(
                    format!("{}", split.dir().display()),
                    format!("no PBR instance of objects {objects:?} while data.n_pbr = {}", cfg.n_pbr),
                ));
            }
            (Some(split), pbr)
        } else {
            (None, Vec::new())
        };
        let (train, validation) = hold_out(real, validation_fraction, seed);
        Ok(TrainingSet { dataset, real_split, pbr_split, train, validation, pbr, objects, radii })
    }

    /// Every instance of `split` that passes `cfg`'s filters, all in [`TrainingSet::validation`] (nothing to
    /// train on): for scoring a trained model on a test split with the validation code.
    pub fn open_for_evaluation(cfg: &DataConfig, split: &SplitConfig) -> Result<Self> {
        let dataset = Dataset::open(&cfg.root).map_err(|e| e.from_config_key("data.root"))?;
        let objects = objects_of(&dataset, cfg)?;
        let radii = radii(&dataset, &objects)?;
        let real_split = open_split(&dataset, split)?;
        let validation = select(&real_split, split, "validation.test_split", cfg, &objects)?;
        Ok(TrainingSet {
            dataset,
            real_split,
            pbr_split: None,
            train: Vec::new(),
            validation,
            pbr: Vec::new(),
            objects,
            radii,
        })
    }

    /// The dataset the models and radii come from.
    pub fn dataset(&self) -> &Dataset {
        &self.dataset
    }

    /// The split `source` instances come from.
    pub fn split(&self, source: Source) -> Result<&Split> {
        match source {
            Source::Real => Ok(&self.real_split),
            Source::Pbr => self.pbr_split.as_ref().ok_or_else(|| {
                Error::argument("data.pbr", "no PBR split is open (data.n_pbr = 0)".to_string())
            }),
        }
    }

    /// The trained objects that `cfg` (the config's data section) trains and scores as symmetric
    /// ([`DataConfig::is_symmetric`]).
    pub fn symmetric(&self, cfg: &DataConfig) -> Result<SymmetricSet> {
        let mut objects = Vec::new();
        for &id in &self.objects {
            if cfg.is_symmetric(id, self.dataset.model_info(id)?) {
                objects.push(id);
            }
        }
        objects.sort_unstable();
        Ok(SymmetricSet { objects, source: cfg.symmetric_source().to_string() })
    }

    /// The trained object ids, in the order of the model's reference volumes.
    pub fn objects(&self) -> &[u32] {
        &self.objects
    }

    /// The position of `obj_id` in [`TrainingSet::objects`].
    pub fn object_index(&self, obj_id: u32) -> Result<usize> {
        self.objects.iter().position(|&o| o == obj_id).ok_or_else(|| {
            Error::data(format!("object {obj_id}"), "is not one of the trained objects".to_string())
        })
    }

    /// The radius (max vertex norm, mm) of `obj_id`.
    pub fn radius(&self, obj_id: u32) -> Result<f64> {
        self.radii.get(&obj_id).copied().ok_or_else(|| {
            Error::data(format!("object {obj_id}"), "is not one of the trained objects".to_string())
        })
    }
}

/// The objects `cfg` trains (`data.objects`, else all of the dataset's), each one the dataset has, after
/// refusing an id of `data.symmetric_objects` that the dataset's `models_info.json` does not list (a config
/// error: a typo must not pass).
fn objects_of(dataset: &Dataset, cfg: &DataConfig) -> Result<Vec<u32>> {
    let known = dataset.object_ids();
    let symmetric = cfg.symmetric_objects.as_deref().unwrap_or_default();
    let unknown: Vec<u32> = symmetric.iter().copied().filter(|o| !known.contains(o)).collect();
    if !unknown.is_empty() {
        return Err(Error::config(
            "config key `data.symmetric_objects`",
            format!(
                "objects {unknown:?} are not in {} (its objects: {known:?}): list objects of the dataset, or \
                 [] for none symmetric",
                dataset.root().join("models").join("models_info.json").display()
            ),
        ));
    }
    if cfg.objects.is_empty() {
        return Ok(known);
    }
    let lacking: Vec<u32> = cfg.objects.iter().copied().filter(|o| !known.contains(o)).collect();
    if !lacking.is_empty() {
        return Err(Error::data(
            "config key `data.objects`",
            format!(
                "objects {lacking:?} are not in {} (its objects: {known:?})",
                dataset.root().join("models").join("models_info.json").display()
            ),
        ));
    }
    Ok(cfg.objects.clone())
}

/// Warns of the ids of `data.symmetric_objects` that are not among the trained `objects`: they change
/// nothing (a config shared by runs of one object each may list them all).
fn warn_untrained_symmetric(cfg: &DataConfig, objects: &[u32]) {
    let symmetric = cfg.symmetric_objects.as_deref().unwrap_or_default();
    let untrained: Vec<u32> = symmetric.iter().copied().filter(|o| !objects.contains(o)).collect();
    if !untrained.is_empty() {
        warn_note(&format!(
            "data.symmetric_objects lists objects {untrained:?}, which the run does not train (its objects: \
             {objects:?}): they change nothing"
        ));
    }
}

/// The radius of every object of `objects`, after reading all their meshes (every problem reported at once).
fn radii(dataset: &Dataset, objects: &[u32]) -> Result<BTreeMap<u32, f64>> {
    Error::check_all("the models of the trained objects", check_models(dataset, objects, ModelSet::Models))?;
    objects.iter().map(|&obj| Ok((obj, dataset.radius(obj)?))).collect()
}

fn open_split(dataset: &Dataset, cfg: &SplitConfig) -> Result<Split> {
    match &cfg.root {
        Some(root) => Dataset::open(root)?.split(&cfg.split),
        None => dataset.split(&cfg.split),
    }
}

/// The instances of `split` that pass the filters, in split order. `key` names the split's config section
/// in messages. A list entry naming a frame the split does not have is an error, or a warning with a count
/// when `allow_missing_frames` is set.
fn select(
    split: &Split,
    sc: &SplitConfig,
    key: &str,
    cfg: &DataConfig,
    objects: &[u32],
) -> Result<Vec<InstanceRef>> {
    let instances = split.instances()?;
    let allowed = if sc.lists.is_empty() {
        None
    } else {
        if let Some(list) = sc.lists.iter().find(|l| !l.file.is_file()) {
            return Err(Error::missing(&list.file, format!("no such file (from config key `{key}.lists`)")));
        }
        Some(listed_images(split, &sc.list_files(), key, Some(sc.allow_missing_frames))?)
    };
    let mut out = Vec::new();
    for inst in instances {
        if !objects.contains(&inst.obj_id) {
            continue;
        }
        if let Some(a) = &allowed {
            if !a.contains(&(inst.scene_id, inst.im_id)) {
                continue;
            }
        }
        let info = inst.info.as_ref().ok_or_else(|| {
            Error::missing(
                split
                    .dir()
                    .join(format!("{:06}", inst.scene_id))
                    .join("scene_gt_info.json")
                    .display()
                    .to_string(),
                "missing: training needs the GT boxes and visible fractions of scene_gt_info.json"
                    .to_string(),
            )
        })?;
        let b = info.bbox(cfg.box_source);
        if info.visib_fract < cfg.min_visib_fract || info.visib_fract <= 0.0 || b[2] < 1.0 || b[3] < 1.0 {
            continue;
        }
        out.push(inst);
    }
    Ok(out)
}

/// Splits the real instances by image: a seeded random `fraction` of the images (at least one when the
/// fraction is positive and there are two images or more) goes to validation.
fn hold_out(real: Vec<InstanceRef>, fraction: f64, seed: u64) -> (Vec<InstanceRef>, Vec<InstanceRef>) {
    let mut images: Vec<(u32, u32)> = real.iter().map(|i| (i.scene_id, i.im_id)).collect();
    images.sort_unstable();
    images.dedup();
    let mut n_val = (fraction * images.len() as f64).round() as usize;
    if fraction > 0.0 && images.len() >= 2 {
        n_val = n_val.clamp(1, images.len() - 1);
    }
    images.shuffle(&mut derived_rng(seed, &[VALIDATION_TAG]));
    let held: HashSet<(u32, u32)> = images.into_iter().take(n_val).collect();
    real.into_iter().partition(|i| !held.contains(&(i.scene_id, i.im_id)))
}
