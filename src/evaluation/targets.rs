//! Which GT instances are evaluated: a BOP target list, or every instance of the split; and which images
//! the 6D detection task covers.

use super::bop24::BOP24_VISIB_GT_MIN;
use crate::bop::{Dataset, ImageTarget, InstanceRef, Split, Target};
use crate::error::{Error, Result};
use crate::util::fs::read_json;
use crate::util::progress::WarnedFiles;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Where the evaluated GT instances come from.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum TargetSelection {
    /// `test_targets_bop19.json` when the split is `test*` and the file exists, else every GT instance.
    #[default]
    Default,
    /// A target file in the `test_targets_bop19.json` format.
    File(PathBuf),
    /// Every GT instance of the split.
    All,
}

/// Which images the BOP'24 6D detection task covers.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum ImageSelection {
    /// `test_targets_bop24.json` where the default target selection on a `test*` split finds it, else the
    /// images of the evaluated targets.
    #[default]
    Default,
    /// An image list in the `test_targets_bop24.json` format (a BOP19 target list reads as its images).
    File(PathBuf),
    /// The images of the evaluated targets.
    Targets,
}

/// The GT instances to evaluate (for a target of n instances, its n most visible) and a sentence saying where
/// they came from.
pub fn select_targets(
    dataset: &Dataset,
    split: &Split,
    sel: &TargetSelection,
) -> Result<(Vec<InstanceRef>, String)> {
    let file = match sel {
        TargetSelection::All => None,
        TargetSelection::File(f) => Some(f.clone()),
        TargetSelection::Default => default_list(dataset, split, "test_targets_bop19.json"),
    };
    let instances = split.instances()?;
    let Some(file) = file else {
        return Ok((instances, format!("all GT instances of split '{}'", split.name())));
    };
    let targets = dataset.targets(Some(&file)).map_err(|e| {
        if !lists_images(&file) {
            return e;
        }
        Error::config(
            "--targets",
            format!(
                "{} lists images, as test_targets_bop24.json does; --targets takes a list of (image, object, \
                 inst_count) targets, as test_targets_bop19.json (the 6D detection scores read \
                 test_targets_bop24.json at the dataset's root by themselves, and another image list with \
                 --detection-images)",
                file.display()
            ),
        )
    })?;
    if targets.is_empty() {
        return Err(Error::data(
            file.display().to_string(),
            "lists no target, so there is nothing to score: give a list with at least one target, or \
             --targets all",
        ));
    }
    let mut by_image: BTreeMap<(u32, u32, u32), Vec<&InstanceRef>> = BTreeMap::new();
    for inst in &instances {
        by_image.entry((inst.scene_id, inst.im_id, inst.obj_id)).or_default().push(inst);
    }
    let mut out = Vec::new();
    for Target { scene_id, im_id, obj_id, inst_count } in targets {
        let context = || format!("{}: target scene {scene_id} image {im_id} object {obj_id}", file.display());
        let mut gts = by_image.get(&(scene_id, im_id, obj_id)).cloned().ok_or_else(|| {
            Error::data(
                context(),
                format!("split '{}' has no GT instance of this object in this image", split.name()),
            )
        })?;
        if inst_count as usize > gts.len() {
            return Err(Error::data(
                context(),
                format!("inst_count {inst_count}, but the image holds {} GT instances of it", gts.len()),
            ));
        }
        // The most visible instances first, as a target of n instances asks for the n most visible.
        gts.sort_by(|a, b| visib(b).total_cmp(&visib(a)));
        out.extend(gts.into_iter().take(inst_count as usize).cloned());
    }
    out.sort_by_key(|i| (i.scene_id, i.im_id, i.gt_id));
    out.dedup_by_key(|i| (i.scene_id, i.im_id, i.gt_id));
    let what = format!("{} ({} target instances)", file.display(), out.len());
    Ok((out, what))
}

/// The images of the 6D detection task, in the order the BOP toolkit visits them, and where they came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DetectionImages {
    /// (scene id, image id), scene by scene as the list first names them, images as it names them.
    pub images: Vec<(u32, u32)>,
    /// Where they came from, as a sentence.
    pub source: String,
}

/// The images of the BOP'24 6D detection task as `images` selects them: by default those of
/// `test_targets_bop24.json` where the default target selection `targets_sel` on a test split finds it, else
/// the images of `targets` (the evaluated GT instances).
pub fn detection_images(
    dataset: &Dataset,
    split: &Split,
    targets_sel: &TargetSelection,
    images: &ImageSelection,
    targets: &[InstanceRef],
) -> Result<DetectionImages> {
    let listed = match (images, targets_sel) {
        (ImageSelection::File(f), _) => Some(f.clone()),
        (ImageSelection::Default, TargetSelection::Default) => {
            default_list(dataset, split, "test_targets_bop24.json")
        }
        _ => None,
    };
    let Some(file) = listed else {
        let images: BTreeSet<(u32, u32)> = targets.iter().map(|g| (g.scene_id, g.im_id)).collect();
        let source = format!("the images of the evaluated targets ({})", images.len());
        return Ok(DetectionImages { images: images.into_iter().collect(), source });
    };
    let mut scenes: Vec<(u32, Vec<u32>)> = Vec::new();
    let mut seen = BTreeSet::new();
    for ImageTarget { scene_id, im_id } in dataset.image_targets(&file)? {
        split.scene(scene_id).and_then(|scene| scene.instances(im_id).map(|_| ())).map_err(|e| {
            Error::data(
                format!("{}: target scene {scene_id} image {im_id}", file.display()),
                format!("split '{}' has no such image ({e})", split.name()),
            )
        })?;
        if !seen.insert((scene_id, im_id)) {
            continue;
        }
        match scenes.iter_mut().find(|(s, _)| *s == scene_id) {
            Some((_, ims)) => ims.push(im_id),
            None => scenes.push((scene_id, vec![im_id])),
        }
    }
    let images: Vec<(u32, u32)> =
        scenes.into_iter().flat_map(|(s, ims)| ims.into_iter().map(move |i| (s, i))).collect();
    let source = format!("{} ({} images)", file.display(), images.len());
    Ok(DetectionImages { images, source })
}

/// The target list `name` at the dataset's root, which the default selection takes for a `test*` split
/// where it exists.
fn default_list(dataset: &Dataset, split: &Split, name: &str) -> Option<PathBuf> {
    let file = dataset.root().join(name);
    (split.name().starts_with("test") && file.is_file()).then_some(file)
}

/// Whether `file` is a list of images in the `test_targets_bop24.json` format: entries with an image but no
/// object.
fn lists_images(file: &Path) -> bool {
    read_json::<Vec<serde_json::Value>>(file)
        .is_ok_and(|entries| entries.iter().all(|e| e.get("im_id").is_some() && e.get("obj_id").is_none()))
}

/// The `scene_gt_info.json` files that the scenes of `instances` lack, each warned of once a process (one
/// command evaluates several times: each stage of a trained model, each method of a comparison): every
/// instance there counts as fully visible, which the BOP'24 hidden instances and a target's most visible
/// instances then assume (the BOP toolkit cannot score such a scene).
pub(super) fn unknown_visibility<'a>(
    split: &Split,
    instances: impl Iterator<Item = &'a InstanceRef>,
) -> Vec<PathBuf> {
    static WARNED: WarnedFiles = WarnedFiles::new();
    let scenes: BTreeSet<u32> = instances.filter(|i| i.info.is_none()).map(|i| i.scene_id).collect();
    let mut files = Vec::with_capacity(scenes.len());
    for scene_id in scenes {
        let file = split.dir().join(format!("{scene_id:06}")).join("scene_gt_info.json");
        if WARNED.first(&file) {
            tracing::warn!(
                "{}: missing: every GT instance of scene {scene_id} {}",
                file.display(),
                visibility_assumed()
            );
        }
        files.push(file);
    }
    files
}

/// What is assumed of the GT instances of a scene without `scene_gt_info.json`, after "every GT instance of
/// the scene": in the warning and in the report.
pub(super) fn visibility_assumed() -> String {
    format!(
        "counts as fully visible, so the BOP'24 6D detection scores hide none (the BOP toolkit, which needs \
         this file, hides those under {:.0} % visible) and a target of n instances of an object takes its first \
         n, not its n most visible",
        100.0 * BOP24_VISIB_GT_MIN
    )
}

fn visib(i: &InstanceRef) -> f64 {
    i.info.as_ref().map_or(1.0, |info| info.visib_fract)
}
