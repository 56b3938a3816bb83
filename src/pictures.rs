//! The pictures of a run: for a spread of test images, GT (green) and predicted (blue) contours over the
//! image, and each refined sample's stage strip, with an `index.md` listing them.

use crate::bop::{Dataset, ModelSet, Split};
use crate::draw::figures::{contour_overlay, stage_strip, Overlay};
use crate::error::{Error, Result};
use crate::evaluation::{
    is_pictures_folder, DETECTION_PNG, PICTURES_INDEX, PICTURES_INDEX_TITLE, RECALL_PNG, REPORT_MD,
    STAGES_DETECTION_PNG, STAGES_PNG,
};
use crate::geometry::Pose;
use crate::inference::{InferenceOutput, RefineTarget};
use crate::render::PreparedMesh;
use crate::util::fs::{create_dir_all, write_atomic, write_png};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What [`write_pictures`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PictureOptions {
    /// Contour width in pixels.
    pub thickness: u32,
    /// Whether the 3-D boxes are drawn too.
    pub box3d: bool,
}

impl Default for PictureOptions {
    /// 2-pixel contours, no 3-D boxes.
    fn default() -> Self {
        PictureOptions { thickness: 2, box3d: false }
    }
}

/// The samples of `n` images spread evenly over the images that have a sample with a box (all of their
/// samples), in sample order.
pub fn pick_images(samples: &[RefineTarget], n: usize) -> BTreeSet<usize> {
    let images: Vec<(u32, u32)> = samples
        .iter()
        .filter(|s| s.bbox.is_some())
        .map(|s| (s.scene_id, s.im_id))
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let n = n.min(images.len());
    let chosen: BTreeSet<(u32, u32)> = (0..n).map(|i| images[i * images.len() / n]).collect();
    (0..samples.len()).filter(|&i| chosen.contains(&(samples[i].scene_id, samples[i].im_id))).collect()
}

/// The folder of the pictures folder that holds the images with their contours.
const IMAGES_DIR: &str = "images";

/// The folder of the pictures folder that holds the stage strips.
const STRIPS_DIR: &str = "stages";

/// Rotation error (degrees) and translation error (mm) between two poses.
fn pose_error(a: &Pose, b: &Pose) -> (f64, f64) {
    let c = (((a.r.transpose() * b.r).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    (c.acos().to_degrees(), (a.t - b.t).norm())
}

/// Draws the images of the samples in `output.visuals` into `out_dir/images/` and their stage strips into
/// `out_dir/stages/`, and writes `out_dir/index.md`; returns the index path. Each prediction is compared
/// with the nearest GT instance of its object in its image.
pub fn write_pictures(
    dataset: &Dataset,
    split: &Split,
    output: &InferenceOutput,
    out_dir: &Path,
    opts: &PictureOptions,
) -> Result<PathBuf> {
    create_dir_all(&out_dir.join(IMAGES_DIR))?;
    create_dir_all(&out_dir.join(STRIPS_DIR))?;
    let mut by_image: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for &i in output.visuals.keys() {
        let s = &output.samples[i];
        by_image.entry((s.scene_id, s.im_id)).or_default().push(i);
    }
    let mut meshes: BTreeMap<u32, PreparedMesh> = BTreeMap::new();
    let mut index = format!(
        "{PICTURES_INDEX_TITLE}\n\nGreen: ground-truth contour; blue: predicted contour (final stage; in an image with \
         predictions of two or more objects, each object's in the colour of its id, the same in every picture, with its id beside it). Stage strips: \
         top row the crop, then the reference rendered at the pose each stage started from; bottom row the \
         crop with that render's outline in blue.\n",
    );
    index.push_str(&evaluation_links(out_dir));
    let last = output.poses.len().saturating_sub(1);
    for ((scene_id, im_id), idx) in &by_image {
        let scene = split.scene(*scene_id)?;
        let rgb = scene.rgb(*im_id)?;
        let k = scene.intrinsics(*im_id)?;
        let gts = scene.instances(*im_id)?;
        let objects: BTreeSet<u32> = idx.iter().map(|&i| output.samples[i].obj_id).collect();
        for &id in &objects {
            if let std::collections::btree_map::Entry::Vacant(e) = meshes.entry(id) {
                e.insert(PreparedMesh::new(dataset.model(id, ModelSet::Models)?.as_ref())?);
            }
        }
        let mut infos = BTreeMap::new();
        for &id in &objects {
            infos.insert(id, dataset.model_info(id)?.clone());
        }
        let mut items = Vec::new();
        for gt in gts.iter().filter(|g| objects.contains(&g.obj_id)) {
            let pose = Pose::from_bop(&gt.cam_R_m2c, &gt.cam_t_m2c);
            let box3d = opts.box3d.then(|| &infos[&gt.obj_id]);
            items.push(Overlay {
                obj_id: gt.obj_id,
                mesh: &meshes[&gt.obj_id],
                box3d,
                gt: Some(pose),
                pred: None,
            });
        }
        let _ = writeln!(index, "\n## scene {scene_id}, image {im_id}\n");
        for &i in idx {
            let s = &output.samples[i];
            let Some(pred) = output.poses[last][i] else { continue };
            let box3d = opts.box3d.then(|| &infos[&s.obj_id]);
            items.push(Overlay {
                obj_id: s.obj_id,
                mesh: &meshes[&s.obj_id],
                box3d,
                gt: None,
                pred: Some(pred),
            });
        }
        let name = format!("{scene_id:06}_{im_id:06}.png");
        let picture = contour_overlay(&rgb, &k, &items, opts.thickness)?;
        write_png(&out_dir.join(IMAGES_DIR).join(&name), &picture)?;
        let _ = writeln!(index, "![scene {scene_id} image {im_id}]({IMAGES_DIR}/{name})\n");
        index.push_str(
            "| object | stage strip | RE (°) / TE (mm) per pose: initial, stage 1, … |\n|---|---|---|\n",
        );
        for (n, &i) in idx.iter().enumerate() {
            let s = &output.samples[i];
            let v = &output.visuals[&i];
            let strip_name = format!("{scene_id:06}_{im_id:06}_{n:02}_obj{:06}.png", s.obj_id);
            write_png(
                &out_dir.join(STRIPS_DIR).join(&strip_name),
                &stage_strip(&v.crop, &v.renders, v.size, 2),
            )?;
            let errors: Vec<String> = output
                .poses
                .iter()
                .filter_map(|stage| stage[i])
                .map(|p| {
                    let nearest = gts
                        .iter()
                        .filter(|g| g.obj_id == s.obj_id)
                        .map(|g| pose_error(&p, &Pose::from_bop(&g.cam_R_m2c, &g.cam_t_m2c)))
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    nearest.map_or("–".to_string(), |(re, te)| format!("{re:.1} / {te:.1}"))
                })
                .collect();
            let _ = writeln!(
                index,
                "| {} | ![strip]({STRIPS_DIR}/{strip_name}) | {} |",
                s.obj_id,
                errors.join(", ")
            );
        }
    }
    let path = out_dir.join(PICTURES_INDEX);
    write_atomic(&path, index.as_bytes())?;
    Ok(path)
}

/// Links to the evaluation beside the pictures folder (`../report.md` and its recall curves), for the files
/// of it that exist; empty where there are none.
fn evaluation_links(out_dir: &Path) -> String {
    let Some(parent) = out_dir.parent() else { return String::new() };
    let mut links = Vec::new();
    if parent.join(REPORT_MD).is_file() {
        links.push(format!("[{REPORT_MD}](../{REPORT_MD})"));
    }
    for (file, what) in [
        (RECALL_PNG, "recall per object"),
        (DETECTION_PNG, "6D detection AP per object"),
        (STAGES_PNG, "recall per stage"),
        (STAGES_DETECTION_PNG, "6D detection AP per stage"),
    ] {
        if parent.join(file).is_file() {
            links.push(format!("![{what}](../{file})"));
        }
    }
    if links.is_empty() {
        return String::new();
    }
    format!("\nThe evaluation these pictures belong to: {}.\n", links.join(", "))
}

/// Checks that the pictures folder `dir` may be replaced: it is absent, empty, or one that
/// [`write_pictures`] wrote (its `index.md` says so). Anything else is refused, before any work.
pub fn check_replaceable(dir: &Path) -> Result<()> {
    if crate::util::fs::is_missing_or_empty(dir)? || is_pictures_folder(dir) {
        return Ok(());
    }
    Err(Error::config(
        "--out",
        format!(
            "{} is not a dprost pictures folder (no index.md of ours): choose another --out",
            dir.display()
        ),
    ))
}
