//! The sample list of a split: every target instance with the box it is refined from — the best detection of
//! its object in its image, or its GT box with optional noise — or every detection of the 6D detection task's
//! images.

use crate::bop::{read_detections, Dataset, Detection, GtBox, InstanceRef, Split};
use crate::data::noisy_box;
use crate::error::{Error, Result};
use crate::evaluation::{best_per_image, detection_images, select_targets, ImageSelection, TargetSelection};
use crate::geometry::BBox;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Where the boxes of the samples come from.
#[derive(Debug, Clone, PartialEq)]
pub enum BoxSource {
    /// A detections file in either public form (see [`read_detections`]).
    Detections(PathBuf),
    /// Every detection of such a file in the BOP'24 6D detection task's images, each image's
    /// `BOP24_ESTIMATES_PER_IMAGE` best-scored (of the objects refined): the results file is then a 6D
    /// detection submission.
    EveryDetection {
        /// The detections file.
        detections: PathBuf,
        /// Which images the task covers.
        images: ImageSelection,
    },
    /// The GT boxes of `scene_gt_info.json`, each corner moved by Gaussian noise of std `noise`·w (x) and
    /// `noise`·h (y), drawn from a generator seeded by `seed` and the instance.
    Gt {
        /// Which GT box.
        kind: GtBox,
        /// Relative noise std (0 = exact GT boxes).
        noise: f64,
        /// Seed of the noise.
        seed: u64,
    },
}

impl BoxSource {
    /// The boxes in words, as a report says them.
    pub fn describe(&self) -> String {
        match self {
            BoxSource::Detections(file) => format!("the best detection per target of {}", file.display()),
            BoxSource::EveryDetection { detections, .. } => {
                format!("every detection of {} in the 6D detection task's images", detections.display())
            }
            BoxSource::Gt { kind, noise, seed } => {
                let name = match kind {
                    GtBox::BboxObj => "bbox_obj",
                    GtBox::BboxVisib => "bbox_visib",
                };
                if *noise > 0.0 {
                    format!("GT boxes ({name}) with corner noise {noise} of w and h, seed {seed}")
                } else {
                    format!("GT boxes ({name})")
                }
            }
        }
    }
}

/// One instance to refine.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineTarget {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// The box to refine from, full-image pixels; `None` when no detection was found (a failure).
    pub bbox: Option<BBox>,
    /// The detection score (1 for GT boxes); the results CSV's score.
    pub score: f64,
}

/// The samples of `split`: one per target instance of an object in `objects`, sorted by scene, image and
/// object. The targets follow `targets` as `dprost eval --estimates` does: by default
/// `test_targets_bop19.json` for a `test*` split when it exists, else every GT instance.
///
/// With detections, a target of `inst_count` n takes the n highest-scoring detections of its object in its
/// image; targets left without one get a sample without a box. With every detection, each detection of an
/// object in `objects` in an image of the 6D detection task (see `evaluation::detection_images`) is a sample,
/// up to an image's `BOP24_ESTIMATES_PER_IMAGE` best-scored; a target without one is left to count as missed.
/// A detection of an object the dataset does not have is an error.
pub fn build_targets(
    dataset: &Dataset,
    split: &Split,
    targets: &TargetSelection,
    objects: &[u32],
    source: &BoxSource,
) -> Result<Vec<RefineTarget>> {
    for &id in objects {
        dataset.model_info(id)?;
    }
    let wanted: BTreeSet<u32> = objects.iter().copied().collect();
    let selection = targets;
    let (targets, _) = select_targets(dataset, split, targets)?;
    let mut out = Vec::new();
    match source {
        BoxSource::EveryDetection { detections: path, images } => {
            let images: BTreeSet<(u32, u32)> =
                detection_images(dataset, split, selection, images, &targets)?.images.into_iter().collect();
            let mut detections = checked_detections(dataset, path)?;
            let given = detections.len();
            detections.retain(|d| images.contains(&(d.scene_id, d.im_id)) && wanted.contains(&d.obj_id));
            let (kept, _) = best_per_image(&detections, |d| (d.scene_id, d.im_id), |d| d.score);
            out.extend(kept.into_iter().map(|i| &detections[i]).map(|d| RefineTarget {
                scene_id: d.scene_id,
                im_id: d.im_id,
                obj_id: d.obj_id,
                bbox: Some(d.bbox),
                score: d.score,
            }));
            if out.is_empty() {
                tracing::warn!(
                    "none of the {given} detections of {} is of a refined object in an image of the 6D detection \
                     task: every target counts as missed",
                    path.display()
                );
            }
        }
        BoxSource::Detections(path) => {
            let mut by_key: BTreeMap<(u32, u32, u32), Vec<(f64, BBox)>> = BTreeMap::new();
            let detections = checked_detections(dataset, path)?;
            let given = detections.len();
            for d in detections {
                by_key.entry((d.scene_id, d.im_id, d.obj_id)).or_default().push((d.score, d.bbox));
            }
            for list in by_key.values_mut() {
                list.sort_by(|a, b| b.0.total_cmp(&a.0));
            }
            let mut counts: BTreeMap<(u32, u32, u32), usize> = BTreeMap::new();
            for t in targets.iter().filter(|t| wanted.contains(&t.obj_id)) {
                *counts.entry((t.scene_id, t.im_id, t.obj_id)).or_default() += 1;
            }
            for (&(scene_id, im_id, obj_id), &n) in &counts {
                let dets = by_key.get(&(scene_id, im_id, obj_id)).map_or(&[][..], Vec::as_slice);
                for i in 0..n {
                    let det = dets.get(i);
                    out.push(RefineTarget {
                        scene_id,
                        im_id,
                        obj_id,
                        bbox: det.map(|d| d.1),
                        score: det.map_or(0.0, |d| d.0),
                    });
                }
            }
            if !out.is_empty() && out.iter().all(|t| t.bbox.is_none()) {
                let what = match given {
                    0 => format!("{} holds no detections", path.display()),
                    n => format!(
                        "none of the {n} detections of {} names a target of split '{}' (scene, image, object)",
                        path.display(),
                        split.name()
                    ),
                };
                tracing::warn!("{what}: every target counts as missed");
            }
        }
        BoxSource::Gt { kind, noise, seed } => {
            if !(noise.is_finite() && *noise >= 0.0) {
                return Err(Error::config(
                    "--box-noise",
                    format!("must be a finite number ≥ 0, found {noise}"),
                ));
            }
            for t in targets.iter().filter(|t| wanted.contains(&t.obj_id)) {
                let info = t.info.as_ref().ok_or_else(|| {
                    Error::missing(
                        format!("{}/{:06}/scene_gt_info.json", split.dir().display(), t.scene_id),
                        "GT boxes need scene_gt_info.json (bbox_obj, bbox_visib), which is missing",
                    )
                })?;
                let b = info.bbox(*kind);
                // The training rule (`data::noisy_box`), drawn per instance.
                let bbox = (b[2] > 0.0 && b[3] > 0.0).then(|| {
                    let mut rng = ChaCha8Rng::seed_from_u64(instance_seed(*seed, t));
                    noisy_box(&BBox::from_xywh(b), *noise, &mut rng)
                });
                out.push(RefineTarget {
                    scene_id: t.scene_id,
                    im_id: t.im_id,
                    obj_id: t.obj_id,
                    bbox,
                    score: 1.0,
                });
            }
        }
    }
    out.sort_by_key(|s| (s.scene_id, s.im_id, s.obj_id));
    Ok(out)
}

/// The detections of `path`, each of an object the dataset has.
fn checked_detections(dataset: &Dataset, path: &Path) -> Result<Vec<Detection>> {
    let detections = read_detections(path)?;
    if let Some(d) = detections.iter().find(|d| dataset.model_info(d.obj_id).is_err()) {
        return Err(Error::data(
            format!("{}: scene {} image {}", path.display(), d.scene_id, d.im_id),
            format!(
                "detection of object {}, which the dataset does not have (objects: {:?})",
                d.obj_id,
                dataset.object_ids()
            ),
        ));
    }
    Ok(detections)
}

/// A seed for one instance's box noise, independent of the order and batching of the samples.
fn instance_seed(seed: u64, inst: &InstanceRef) -> u64 {
    let key = ((inst.scene_id as u64) << 40) ^ ((inst.im_id as u64) << 16) ^ inst.gt_id as u64;
    seed ^ key.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}
