//! Renders and writes the images of one BOP scene folder and its `scene_*.json` files.

use super::encode::{write_depth, write_mask, write_rgb};
use super::gtinfo::instance_gt;
use crate::bop::format::{CameraEntry, GtInfo, GtInstance, SceneCamera, SceneGt, SceneGtInfo};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use crate::render::{render, Instance, Light, PreparedMesh, RenderTarget};
use crate::util::fs::{create_dir_all, write_json_atomic};
use crate::util::progress::Bar;
use image::RgbImage;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

/// Instance id given to the table (and other unannotated scenery) in the renders.
const SCENERY_ID: u32 = u32::MAX;

/// Everything needed to render one image.
pub struct ImageSpec {
    /// Annotated objects in gt-id order: object id and model-to-camera pose.
    pub objects: Vec<(u32, Pose)>,
    /// Unannotated scenery (the table): mesh and model-to-camera pose.
    pub scenery: Vec<(Arc<PreparedMesh>, Pose)>,
    /// Camera intrinsics.
    pub k: Intrinsics,
    /// Light in the camera frame.
    pub light: Light,
    /// Shown where nothing was rendered.
    pub background: RgbImage,
    /// World-to-camera pose, for `scene_camera.json`, when the scene has a world frame.
    pub w2c: Option<Pose>,
}

/// Output settings shared by all images of a split.
pub struct ImageFormat {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Depth PNG value × depth_scale = mm.
    pub depth_scale: f64,
    /// JPEG quality for `rgb/*.jpg`, or `None` for PNG.
    pub jpeg_quality: Option<u8>,
}

/// Renders, measures and writes the images `images` of a scene (in parallel, each described by `spec` when
/// its turn comes, so that memory does not grow with the number of images), then its three JSON files.
/// Returns the gt infos of all instances.
pub fn write_scene(
    dir: &Path,
    images: Vec<u32>,
    spec: &(dyn Fn(u32) -> ImageSpec + Sync),
    meshes: &BTreeMap<u32, PreparedMesh>,
    fmt: &ImageFormat,
    bar: &Bar,
) -> Result<Vec<GtInfo>> {
    for sub in ["rgb", "depth", "mask", "mask_visib"] {
        create_dir_all(&dir.join(sub))?;
    }
    let results: Vec<(u32, Vec<GtInstance>, Vec<GtInfo>, CameraEntry)> = images
        .into_par_iter()
        .map(|im| {
            let out = write_image(dir, im, &spec(im), meshes, fmt)?;
            bar.inc(1);
            Ok(out)
        })
        .collect::<Result<_>>()?;
    let mut gt = SceneGt::new();
    let mut info = SceneGtInfo::new();
    let mut cams = SceneCamera::new();
    let mut all = Vec::new();
    for (im, g, i, c) in results {
        all.extend(i.iter().cloned());
        gt.insert(im, g);
        info.insert(im, i);
        cams.insert(im, c);
    }
    write_json_atomic(&dir.join("scene_gt.json"), &gt)?;
    write_json_atomic(&dir.join("scene_gt_info.json"), &info)?;
    write_json_atomic(&dir.join("scene_camera.json"), &cams)?;
    Ok(all)
}

fn write_image(
    dir: &Path,
    im: u32,
    spec: &ImageSpec,
    meshes: &BTreeMap<u32, PreparedMesh>,
    fmt: &ImageFormat,
) -> Result<(u32, Vec<GtInstance>, Vec<GtInfo>, CameraEntry)> {
    let (w, h) = (fmt.width as usize, fmt.height as usize);
    let target = RenderTarget { width: w, height: h, k: spec.k };
    let objects: Vec<(&PreparedMesh, u32, Pose)> = spec
        .objects
        .iter()
        .map(|(obj, pose)| {
            let mesh = meshes.get(obj).ok_or_else(|| {
                Error::argument(
                    dir.display().to_string(),
                    format!("image {im} places object {obj}, which has no model"),
                )
            })?;
            Ok((mesh, *obj, *pose))
        })
        .collect::<Result<_>>()?;
    let mut instances: Vec<Instance> =
        objects.iter().enumerate().map(|(gt_id, (m, _, pose))| (*m, *pose, gt_id as u32 + 1)).collect();
    for (m, pose) in &spec.scenery {
        instances.push((m.as_ref(), *pose, SCENERY_ID));
    }
    let frame = render(&instances, &target, &spec.light);
    let quantised: Vec<u16> = frame
        .depth
        .iter()
        .map(|&z| (z as f64 / fmt.depth_scale).round().clamp(0.0, 65535.0) as u16)
        .collect();
    let scene_depth: Vec<f32> = quantised.iter().map(|&q| (q as f64 * fmt.depth_scale) as f32).collect();
    let ext = if fmt.jpeg_quality.is_some() { "jpg" } else { "png" };
    write_rgb(
        &dir.join(format!("rgb/{im:06}.{ext}")),
        &frame.to_rgb8(Some(&spec.background)),
        fmt.jpeg_quality,
    )?;
    write_depth(&dir.join(format!("depth/{im:06}.png")), &quantised, fmt.width, fmt.height)?;
    let mut gts = Vec::new();
    let mut infos = Vec::new();
    for (gt_id, (mesh, obj, pose)) in objects.iter().enumerate() {
        let g = instance_gt(mesh, pose, &spec.k, w, h, &scene_depth);
        write_mask(&dir.join(format!("mask/{im:06}_{gt_id:06}.png")), &g.mask, fmt.width, fmt.height)?;
        write_mask(
            &dir.join(format!("mask_visib/{im:06}_{gt_id:06}.png")),
            &g.mask_visib,
            fmt.width,
            fmt.height,
        )?;
        gts.push(GtInstance { cam_R_m2c: pose.r_row_major(), cam_t_m2c: pose.t.into(), obj_id: *obj });
        infos.push(g.info);
    }
    let cam = CameraEntry {
        cam_K: spec.k.row_major(),
        depth_scale: Some(fmt.depth_scale),
        cam_R_w2c: spec.w2c.map(|p| p.r_row_major()),
        cam_t_w2c: spec.w2c.map(|p| p.t.into()),
    };
    Ok((im, gts, infos, cam))
}
