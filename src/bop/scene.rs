//! One scene folder: its ground truth, cameras, images, depth maps and masks.

use super::format::{CameraEntry, GtInfo, GtInstance, SceneCamera, SceneGt, SceneGtInfo};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use crate::util::fs::read_json_by_id;
use image::{DynamicImage, GrayImage, ImageBuffer, Luma, RgbImage};
use std::path::{Path, PathBuf};

/// A scene: `scene_gt.json` and `scene_camera.json` (required), `scene_gt_info.json` (optional).
#[derive(Debug)]
pub struct Scene {
    id: u32,
    dir: PathBuf,
    gt: SceneGt,
    gt_info: Option<SceneGtInfo>,
    camera: SceneCamera,
}

impl Scene {
    /// Reads the scene JSON files of `dir` and checks that they agree with each other.
    pub(crate) fn open(dir: &Path, id: u32) -> Result<Scene> {
        let gt_path = dir.join("scene_gt.json");
        if !gt_path.is_file() {
            return Err(Error::missing(
                gt_path.display().to_string(),
                "missing: every BOP scene needs scene_gt.json",
            ));
        }
        let gt: SceneGt = read_json_by_id(&gt_path, "image")?;
        let cam_path = dir.join("scene_camera.json");
        if !cam_path.is_file() {
            return Err(Error::missing(
                cam_path.display().to_string(),
                "missing: every BOP scene needs scene_camera.json",
            ));
        }
        let camera: SceneCamera = read_json_by_id(&cam_path, "image")?;
        let info_path = dir.join("scene_gt_info.json");
        let gt_info: Option<SceneGtInfo> =
            if info_path.is_file() { Some(read_json_by_id(&info_path, "image")?) } else { None };
        for (im_id, instances) in &gt {
            let entry = camera.get(im_id).ok_or_else(|| {
                Error::data(
                    format!("{}: image {im_id}", cam_path.display()),
                    "no entry, but scene_gt.json has the image (every image needs its camera)",
                )
            })?;
            check_camera(&cam_path, *im_id, entry)?;
            for (gt_id, g) in instances.iter().enumerate() {
                check_instance(&gt_path, *im_id, gt_id, g)?;
            }
            if let Some(info) = &gt_info {
                check_gt_info(
                    &info_path,
                    *im_id,
                    info.get(im_id).map_or(&[], Vec::as_slice),
                    instances.len(),
                )?;
            }
        }
        Ok(Scene { id, dir: dir.to_path_buf(), gt, gt_info, camera })
    }

    /// The scene id.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The scene folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The image ids of `scene_gt.json`, sorted.
    pub fn image_ids(&self) -> Vec<u32> {
        self.gt.keys().copied().collect()
    }

    /// The GT instances of image `im_id`, in gt-id order.
    pub fn instances(&self, im_id: u32) -> Result<&[GtInstance]> {
        self.gt.get(&im_id).map(Vec::as_slice).ok_or_else(|| self.no_image("scene_gt.json", im_id))
    }

    /// The `scene_gt_info.json` entries of image `im_id`; an error if the scene has no such file.
    pub fn gt_info(&self, im_id: u32) -> Result<&[GtInfo]> {
        let info = self.gt_info.as_ref().ok_or_else(|| {
            Error::missing(self.dir.join("scene_gt_info.json").display().to_string(), "missing")
        })?;
        info.get(&im_id).map(Vec::as_slice).ok_or_else(|| self.no_image("scene_gt_info.json", im_id))
    }

    fn camera(&self, im_id: u32) -> Result<&CameraEntry> {
        self.camera.get(&im_id).ok_or_else(|| self.no_image("scene_camera.json", im_id))
    }

    fn no_image(&self, file: &str, im_id: u32) -> Error {
        Error::data(format!("{}: image {im_id}", self.dir.join(file).display()), "no such image id")
    }

    /// The intrinsics of image `im_id` from `cam_K`.
    pub fn intrinsics(&self, im_id: u32) -> Result<Intrinsics> {
        Ok(Intrinsics::from_row_major(&self.camera(im_id)?.cam_K))
    }

    /// The depth scale of image `im_id`: depth PNG value × scale = mm. Only reading depth needs it, so its
    /// absence (or a value that is not positive) is an error here, naming `scene_camera.json`, the image and
    /// the field.
    pub fn depth_scale(&self, im_id: u32) -> Result<f64> {
        let path = self.dir.join("scene_camera.json");
        let needs = format!("reading depth/{im_id:06}.png needs it (its 16-bit values × depth_scale = mm)");
        match self.camera(im_id)?.depth_scale {
            Some(scale) if scale.is_finite() && scale > 0.0 => Ok(scale),
            Some(scale) => Err(Error::malformed(
                path,
                None,
                format!("image {im_id}: depth_scale: {scale}; expected a positive number: {needs}"),
            )),
            None => Err(Error::malformed(path, None, format!("image {im_id}: no depth_scale: {needs}"))),
        }
    }

    /// The colour image `rgb/{im_id:06}.png` or `.jpg` (grey images are expanded to RGB).
    pub fn rgb(&self, im_id: u32) -> Result<RgbImage> {
        Ok(open_image(&self.rgb_path(im_id)?)?.to_rgb8())
    }

    /// The colour image file of `im_id`: `rgb/{im_id:06}.png`, `.jpg` or `.jpeg`, whichever exists; when none
    /// does, the error names a file of another extension (`.tif`, …) that is there.
    pub fn rgb_path(&self, im_id: u32) -> Result<PathBuf> {
        let base = self.dir.join("rgb");
        for ext in ["png", "jpg", "jpeg"] {
            let path = base.join(format!("{im_id:06}.{ext}"));
            if path.is_file() {
                return Ok(path);
            }
        }
        let stem = format!("{im_id:06}.");
        let others: Vec<String> = std::fs::read_dir(&base)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter_map(|e| e.file_name().to_str().map(str::to_string))
                    .filter(|name| name.starts_with(&stem))
                    .collect()
            })
            .unwrap_or_default();
        let msg = match others.iter().min() {
            Some(other) => format!(
                "missing (also tried .jpg, .jpeg): {other} is there, but RGB images are read as PNG or JPEG only \
                 (convert it, e.g. to {im_id:06}.png)"
            ),
            None => "missing (also tried .jpg, .jpeg)".to_string(),
        };
        Err(Error::missing(base.join(format!("{im_id:06}.png")).display().to_string(), msg))
    }

    /// The image size (width, height) from the header of the image's RGB file.
    pub fn image_size(&self, im_id: u32) -> Result<(u32, u32)> {
        let path = self.rgb_path(im_id)?;
        image::image_dimensions(&path).map_err(|source| Error::image(path, source))
    }

    /// The depth image file of `im_id`: `depth/{im_id:06}.png`.
    pub fn depth_path(&self, im_id: u32) -> PathBuf {
        self.dir.join("depth").join(format!("{im_id:06}.png"))
    }

    /// The depth map of image `im_id` in millimetres (0 = no measurement): BOP's 16-bit grey PNG, each value
    /// × depth_scale; any other form (an 8-bit PNG among them) is an error naming the file.
    pub fn depth_mm(&self, im_id: u32) -> Result<ImageBuffer<Luma<f32>, Vec<f32>>> {
        let scale = self.depth_scale(im_id)? as f32;
        let path = self.depth_path(im_id);
        let raw: Vec<f32> = match open_image(&path)? {
            DynamicImage::ImageLuma16(img) => img.pixels().map(|p| p[0] as f32 * scale).collect(),
            other => {
                let found = other.color();
                return Err(Error::malformed(
                    &path,
                    None,
                    format!(
                        "a BOP depth image is a 16-bit grey PNG in depth_scale units (value × depth_scale = mm), \
                         found {found:?} ({} bits a pixel)",
                        found.bits_per_pixel()
                    ),
                ));
            }
        };
        let (w, h) = image::image_dimensions(&path).map_err(|source| Error::image(path.clone(), source))?;
        self.check_size(&path, im_id, (w, h))?;
        ImageBuffer::from_raw(w, h, raw)
            .ok_or_else(|| Error::malformed(&path, None, "pixel count does not match size"))
    }

    /// The mask of instance `gt_id` in image `im_id`: `mask_visib/` if `visible`, else `mask/` (amodal),
    /// as 0 (outside) or 255 (inside). Any value above 0 is inside, as the BOP toolkit reads masks
    /// (`mask > 0`), so masks stored as 0/1, 0/255, 1-bit or 16-bit read alike; an error if its size
    /// differs from the image's.
    pub fn mask(&self, im_id: u32, gt_id: u32, visible: bool) -> Result<GrayImage> {
        let path = self.mask_path(im_id, gt_id, visible);
        let raw = open_image(&path)?.to_luma16();
        self.check_size(&path, im_id, raw.dimensions())?;
        let inside = raw.pixels().map(|p| if p[0] > 0 { 255 } else { 0 }).collect();
        GrayImage::from_raw(raw.width(), raw.height(), inside)
            .ok_or_else(|| Error::malformed(&path, None, "pixel count does not match size"))
    }

    /// The mask file of instance `gt_id` in image `im_id`: `mask_visib/` if `visible`, else `mask/`.
    pub fn mask_path(&self, im_id: u32, gt_id: u32, visible: bool) -> PathBuf {
        let folder = if visible { "mask_visib" } else { "mask" };
        self.dir.join(folder).join(format!("{im_id:06}_{gt_id:06}.png"))
    }

    /// Checks that the mask or depth image `path` of image `im_id` has its RGB image's `size`: one of
    /// another size contradicts it, a data error naming both files and sizes.
    fn check_size(&self, path: &Path, im_id: u32, size: (u32, u32)) -> Result<()> {
        let expected = self.image_size(im_id)?;
        if size != expected {
            return Err(size_differs(path, size, expected, &self.rgb_path(im_id)?));
        }
        Ok(())
    }
}

/// The data error of the mask or depth image `path`, of size `size`, whose RGB image `image` is `expected`.
pub(super) fn size_differs(path: &Path, size: (u32, u32), expected: (u32, u32), image: &Path) -> Error {
    Error::data(
        path.display().to_string(),
        format!(
            "size {}×{} differs from the image's {}×{} ({})",
            size.0,
            size.1,
            expected.0,
            expected.1,
            image.display()
        ),
    )
}

/// Checks one `scene_gt.json` instance: its rotation is one, and the object lies in front of the camera.
fn check_instance(path: &Path, im_id: u32, gt_id: usize, g: &GtInstance) -> Result<()> {
    let what = format!("image {im_id}, instance {gt_id} (object {})", g.obj_id);
    if let Some(defect) = Pose::from_bop(&g.cam_R_m2c, &g.cam_t_m2c).rotation_defect() {
        return Err(Error::malformed(path, None, format!("{what}: cam_R_m2c: {defect}")));
    }
    if g.cam_t_m2c[2] <= 0.0 {
        let msg =
            format!("{what}: cam_t_m2c: z = {} mm: the object is not in front of the camera", g.cam_t_m2c[2]);
        return Err(Error::malformed(path, None, msg));
    }
    Ok(())
}

/// Checks one image's `scene_gt_info.json` entries: one per GT instance (a count that differs from
/// `scene_gt.json`'s contradicts it, an [`Error::Data`]), each visible fraction in [0, 1].
fn check_gt_info(path: &Path, im_id: u32, entries: &[GtInfo], instances: usize) -> Result<()> {
    if entries.len() != instances {
        let msg = format!(
            "{} entries, but scene_gt.json lists {instances} instances (one entry per instance)",
            entries.len()
        );
        return Err(Error::data(format!("{}: image {im_id}", path.display()), msg));
    }
    if let Some((k, e)) = entries.iter().enumerate().find(|(_, e)| !(0.0..=1.0).contains(&e.visib_fract)) {
        let msg = format!("image {im_id}, instance {k}: visib_fract: {} is not in [0, 1]", e.visib_fract);
        return Err(Error::malformed(path, None, msg));
    }
    Ok(())
}

fn check_camera(path: &Path, im_id: u32, entry: &CameraEntry) -> Result<()> {
    let k = &entry.cam_K;
    let ok =
        k[0] > 0.0 && k[4] > 0.0 && k[1] == 0.0 && k[3] == 0.0 && k[6] == 0.0 && k[7] == 0.0 && k[8] == 1.0;
    if !ok {
        return Err(Error::malformed(
            path,
            None,
            format!(
                "image {im_id}: cam_K: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0, found {k:?}"
            ),
        ));
    }
    Ok(())
}

fn open_image(path: &Path) -> Result<DynamicImage> {
    if !path.is_file() {
        return Err(Error::missing(path.display().to_string(), "missing"));
    }
    image::open(path).map_err(|source| Error::image(path.to_path_buf(), source))
}
