//! Space carving on an S³ canvas in the radius-normalised object frame.
//!
//! Voxel (i, j, k) = (x, y, z) has its centre at (c(i), c(j), c(k)) with c(i) = −1 + (2i + 1)/S; volumes
//! are stored in index order `[z][y][x]`, x fastest, RGB planar `[3][z][y][x]`. A voxel centre X (radius units)
//! lies at R·(r·X) + t = r·(R·X + t/r) in the camera (mm), so it projects to K·(R·X + t/r). The mask volume is
//! the product over views of the sampled masks; the RGB volume is the mean over views of the sampled colours,
//! times the mask. Under the authors' conventions ([`Conventions`]) voxel i is at −1 + 2i/S, the colour is
//! the sum over views, and the views are their half-resolution RoIAlign crops with integer-centre K_crop.

use crate::compat::{CarveGrid, CarvedColour, Compat, Conventions};
use crate::error::{Error, Result};
use crate::geometry::zoom::zoom;
use crate::geometry::{BBox, Intrinsics, Pose};
use image::{GrayImage, RgbImage};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::str::FromStr;

/// How a view is sampled at a projected voxel centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interp {
    /// The pixel that contains the point (the paper).
    Nearest,
    /// Bilinear between the four nearest pixel centres, zero outside the image (the authors' final code).
    Bilinear,
}

impl Interp {
    /// The name `--interp` and a reference file's carving record give it.
    pub fn name(self) -> &'static str {
        match self {
            Interp::Nearest => "nearest",
            Interp::Bilinear => "bilinear",
        }
    }
}

impl FromStr for Interp {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "nearest" => Ok(Interp::Nearest),
            "bilinear" => Ok(Interp::Bilinear),
            other => {
                Err(Error::config("interpolation", format!("`{other}`; expected `nearest` or `bilinear`")))
            }
        }
    }
}

/// One posed view to carve from: an image with its mask, intrinsics and the object's pose in it.
#[derive(Debug, Clone)]
pub struct View {
    /// Planar RGB `[3, height, width]` in [0, 1].
    pub rgb: Vec<f32>,
    /// The object's mask `[height, width]` in [0, 1].
    pub mask: Vec<f32>,
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Intrinsics of this image (for a zoomed view, K_crop).
    pub k: Intrinsics,
    /// Model-to-camera pose, translation in mm.
    pub pose: Pose,
}

impl View {
    /// A view zoomed like a training crop: the box `bbox` squared (side 1.1·max(w, h)), RGB and mask resampled
    /// to `size`×`size`, intrinsics K_crop. The resampled mask is binarised at 0.5, so its bilinear rim does
    /// not erode the silhouette when masks are multiplied over views.
    pub fn zoomed(
        rgb: &RgbImage,
        mask: &GrayImage,
        bbox: &BBox,
        k: &Intrinsics,
        pose: Pose,
        size: usize,
    ) -> View {
        Self::zoomed_with(&Compat::Dprost.conventions(), rgb, mask, bbox, k, pose, size)
    }

    /// A view zoomed as `conv` says, as a training crop is (the square of `bbox`, side 1.1·max(w, h)); the
    /// resampled mask binarised at 0.5 when `conv.binarise_views`. Under dprost's conventions this is
    /// [`View::zoomed`].
    pub fn zoomed_with(
        conv: &Conventions,
        rgb: &RgbImage,
        mask: &GrayImage,
        bbox: &BBox,
        k: &Intrinsics,
        pose: Pose,
        size: usize,
    ) -> View {
        let z = zoom(conv, rgb, Some(mask), k, bbox, 1.1, size);
        let mut mask = z.mask.unwrap_or_default();
        if conv.binarise_views {
            mask.iter_mut().for_each(|m| *m = if *m >= 0.5 { 1.0 } else { 0.0 });
        }
        View { rgb: z.crop, mask, width: size, height: size, k: z.k_crop, pose }
    }
}

/// A carved volume: `rgb` `[3, S, S, S]` and `mask` `[S, S, S]`, index order `[z][y][x]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    /// The side S in voxels.
    pub size: usize,
    /// Planar RGB, the views' colours combined (mean, or the authors' sum) times the mask.
    pub rgb: Vec<f32>,
    /// Product of the views' sampled masks.
    pub mask: Vec<f32>,
}

/// The centre of voxel index `i` on an S = `size` canvas over [−1, 1]: −1 + (2i + 1)/S.
pub fn voxel_center(i: usize, size: usize) -> f64 {
    CarveGrid::CellCentres.coordinate(i, size)
}

/// A view as carving sees it: a camera, and what the view shows at any continuous pixel coordinates. Raster
/// views ([`View`]) sample their image; a view whose silhouette is known in closed form can answer exactly.
pub trait Silhouette: Sync {
    /// The intrinsics (for a zoomed view, K_crop).
    fn intrinsics(&self) -> Intrinsics;
    /// The model-to-camera pose, translation in mm.
    fn pose(&self) -> Pose;
    /// (mask, r, g, b) at continuous pixel coordinates (u, v), with the mask in [0, 1]; zero where the view
    /// shows nothing.
    fn sample(&self, u: f64, v: f64) -> [f32; 4];
}

/// A [`View`] ready to sample: the image packed as one (mask, r, g, b) texel per pixel so that a sample
/// touches one cache line.
struct Raster<'a> {
    view: &'a View,
    texels: Vec<[f32; 4]>,
    interp: Interp,
}

impl<'a> Raster<'a> {
    fn new(view: &'a View, interp: Interp) -> Self {
        let plane = view.width * view.height;
        let texels = (0..plane)
            .map(|i| [view.mask[i], view.rgb[i], view.rgb[plane + i], view.rgb[2 * plane + i]])
            .collect();
        Raster { view, texels, interp }
    }
}

impl Silhouette for Raster<'_> {
    fn intrinsics(&self) -> Intrinsics {
        self.view.k
    }

    fn pose(&self) -> Pose {
        self.view.pose
    }

    fn sample(&self, u: f64, v: f64) -> [f32; 4] {
        let width = self.view.width;
        let (w, h) = (width as f64, self.view.height as f64);
        match self.interp {
            Interp::Nearest => {
                if u >= 0.0 && v >= 0.0 && u < w && v < h {
                    self.texels[v as usize * width + u as usize]
                } else {
                    [0.0; 4]
                }
            }
            Interp::Bilinear => {
                let (x, y) = (u - 0.5, v - 0.5);
                if !(x >= -1.0 && y >= -1.0 && x < w && y < h) {
                    return [0.0; 4];
                }
                // floor by truncation of a non-negative number (f64::floor is a libm call on baseline x86-64).
                let (x0, y0) = (((x + 1.0) as i64 - 1) as f64, ((y + 1.0) as i64 - 1) as f64);
                let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
                let mut out = [0.0f32; 4];
                if x0 >= 0.0 && y0 >= 0.0 && x0 + 1.0 < w && y0 + 1.0 < h {
                    let i = y0 as usize * width + x0 as usize;
                    let (a, b) = (&self.texels[i], &self.texels[i + 1]);
                    let (c, d) = (&self.texels[i + width], &self.texels[i + width + 1]);
                    for ch in 0..4 {
                        let top = a[ch] + fx * (b[ch] - a[ch]);
                        let bottom = c[ch] + fx * (d[ch] - c[ch]);
                        out[ch] = top + fy * (bottom - top);
                    }
                    out[0] = out[0].clamp(0.0, 1.0);
                    return out;
                }
                let taps = [
                    (0.0, 0.0, (1.0 - fx) * (1.0 - fy)),
                    (1.0, 0.0, fx * (1.0 - fy)),
                    (0.0, 1.0, (1.0 - fx) * fy),
                    (1.0, 1.0, fx * fy),
                ];
                for (dx, dy, weight) in taps {
                    let (col, row) = (x0 + dx, y0 + dy);
                    if col < 0.0 || row < 0.0 || col >= w || row >= h {
                        continue;
                    }
                    let t = &self.texels[row as usize * width + col as usize];
                    for ch in 0..4 {
                        out[ch] += weight * t[ch];
                    }
                }
                out[0] = out[0].min(1.0);
                out
            }
        }
    }
}

fn check_views(views: &[View]) -> Result<()> {
    for (n, v) in views.iter().enumerate() {
        let ctx = || format!("carving view {n}");
        let plane = v.width * v.height;
        if plane == 0 {
            return Err(Error::data(
                ctx(),
                format!("image is {}×{}; expected a non-empty image", v.width, v.height),
            ));
        }
        if v.rgb.len() != 3 * plane || v.mask.len() != plane {
            return Err(Error::data(
                ctx(),
                format!(
                    "rgb has {} values and mask {}; a {}×{} image needs {} and {}",
                    v.rgb.len(),
                    v.mask.len(),
                    v.width,
                    v.height,
                    3 * plane,
                    plane
                ),
            ));
        }
        let k = &v.k;
        if ![k.fx, k.fy, k.cx, k.cy].iter().all(|x| x.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0 {
            return Err(Error::data(ctx(), format!("intrinsics {k:?}; expected finite values, fx, fy > 0")));
        }
        if !v.pose.r.iter().chain(v.pose.t.iter()).all(|x| x.is_finite()) {
            return Err(Error::data(ctx(), "pose has a non-finite entry"));
        }
    }
    Ok(())
}

/// Carves an S = `size` volume of an object of radius `radius` (mm) from raster `views`, sampled with
/// `interp`.
///
/// Every voxel centre is projected into every view; a centre behind a camera or outside an image gets mask 0
/// from that view. Work is split over z-slices with rayon; nothing is allocated per voxel.
pub fn carve(views: &[View], radius: f64, size: usize, interp: Interp) -> Result<Volume> {
    carve_with(views, radius, size, interp, CarveGrid::CellCentres, CarvedColour::Mean)
}

/// [`carve`] with the voxels placed on `grid` and the colours combined by `colour`.
pub fn carve_with(
    views: &[View],
    radius: f64,
    size: usize,
    interp: Interp,
    grid: CarveGrid,
    colour: CarvedColour,
) -> Result<Volume> {
    check_views(views)?;
    let rasters: Vec<Raster> = views.iter().map(|view| Raster::new(view, interp)).collect();
    carve_silhouettes_with(&rasters, radius, size, grid, colour)
}

/// Carves an S = `size` volume of an object of radius `radius` (mm) from any [`Silhouette`]s, each sampled
/// exactly where a voxel centre projects (a centre behind a camera gets mask 0).
pub fn carve_silhouettes<S: Silhouette>(views: &[S], radius: f64, size: usize) -> Result<Volume> {
    carve_silhouettes_with(views, radius, size, CarveGrid::CellCentres, CarvedColour::Mean)
}

/// [`carve_silhouettes`] with the voxels placed on `grid` and the colours combined by `colour`.
pub fn carve_silhouettes_with<S: Silhouette>(
    views: &[S],
    radius: f64,
    size: usize,
    grid: CarveGrid,
    colour: CarvedColour,
) -> Result<Volume> {
    if views.is_empty() {
        return Err(Error::argument("carving", "no views given; need at least one"));
    }
    if size == 0 {
        return Err(Error::argument("carving", "volume size S = 0; expected at least 1"));
    }
    if !(radius.is_finite() && radius > 0.0) {
        return Err(Error::argument(
            "carving",
            format!("object radius {radius} mm; expected a positive number"),
        ));
    }
    // P = K·R and p = K·t/r, so a voxel centre X (radius units) projects through P·X + p.
    let cameras: Vec<(Matrix3<f64>, Vector3<f64>)> = views
        .iter()
        .map(|view| {
            let (k, pose) = (view.intrinsics().matrix(), view.pose());
            (k * pose.r, k * (pose.t / radius))
        })
        .collect();
    let centers: Vec<f64> = (0..size).map(|i| grid.coordinate(i, size)).collect();
    let n_views = match colour {
        CarvedColour::Mean => views.len() as f32,
        CarvedColour::Sum => 1.0,
    };
    let slice = size * size;
    let mut mask = vec![0.0f32; size * slice];
    let mut rgb = vec![0.0f32; 3 * size * slice];
    let (red, rest) = rgb.split_at_mut(size * slice);
    let (green, blue) = rest.split_at_mut(size * slice);
    mask.par_chunks_mut(slice)
        .zip(red.par_chunks_mut(slice))
        .zip(green.par_chunks_mut(slice))
        .zip(blue.par_chunks_mut(slice))
        .enumerate()
        .for_each(|(z, (((m_out, r_out), g_out), b_out))| {
            let cz = centers[z];
            for (y, &cy) in centers.iter().enumerate() {
                for (x, &cx) in centers.iter().enumerate() {
                    let point = Vector3::new(cx, cy, cz);
                    let mut prod = 1.0f32;
                    let mut sum = [0.0f32; 3];
                    for (view, (p, offset)) in views.iter().zip(&cameras) {
                        let q = p * point + offset;
                        let texel = if q.z > 0.0 {
                            let inv = 1.0 / q.z;
                            view.sample(q.x * inv, q.y * inv)
                        } else {
                            [0.0; 4]
                        };
                        prod *= texel[0];
                        if prod == 0.0 {
                            break;
                        }
                        for ch in 0..3 {
                            sum[ch] += texel[ch + 1];
                        }
                    }
                    let idx = y * size + x;
                    m_out[idx] = prod;
                    if prod > 0.0 {
                        let scale = prod / n_views;
                        r_out[idx] = sum[0] * scale;
                        g_out[idx] = sum[1] * scale;
                        b_out[idx] = sum[2] * scale;
                    }
                }
            }
        });
    Ok(Volume { size, rgb, mask })
}
