//! Space carving on an S³ canvas in the radius-normalised object frame.
//!
//! Voxel (i, j, k) = (x, y, z) has its centre at (c(i), c(j), c(k)) with c(i) = −1 + (2i + 1)/S; volumes
//! are stored in index order [z][y][x], x fastest, RGB planar [3][z][y][x]. A voxel centre X (radius units)
//! lies at R·(r·X) + t = r·(R·X + t/r) in the camera (mm), so it projects to K·(R·X + t/r). The mask volume is
//! the product over views of the sampled masks; the RGB volume is the mean over views of the sampled colours,
//! times the mask.

use crate::crop::{crop_intrinsics, crop_mask, crop_rgb, square_box};
use crate::error::{Error, Result};
use crate::pose::{BBox, Intrinsics, Pose};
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

impl FromStr for Interp {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "nearest" => Ok(Interp::Nearest),
            "bilinear" => Ok(Interp::Bilinear),
            other => {
                Err(Error::invalid("interpolation", format!("`{other}`; expected `nearest` or `bilinear`")))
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
        let square = square_box(bbox, 1.1);
        let mask =
            crop_mask(mask, &square, size).into_iter().map(|m| if m >= 0.5 { 1.0 } else { 0.0 }).collect();
        View {
            rgb: crop_rgb(rgb, &square, size),
            mask,
            width: size,
            height: size,
            k: crop_intrinsics(k, &square, size),
            pose,
        }
    }
}

/// A carved volume: `rgb` `[3, S, S, S]` and `mask` `[S, S, S]`, index order [z][y][x].
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    /// The side S in voxels.
    pub size: usize,
    /// Planar RGB, mean colour over the views times the mask.
    pub rgb: Vec<f32>,
    /// Product of the views' sampled masks.
    pub mask: Vec<f32>,
}

/// The centre of voxel index `i` on an S = `size` canvas over [−1, 1]: −1 + (2i + 1)/S.
pub fn voxel_center(i: usize, size: usize) -> f64 {
    -1.0 + (2 * i + 1) as f64 / size as f64
}

/// A view prepared for projection: P = K·R and p = K·t/r, so a voxel centre X projects through P·X + p.
struct Projector<'a> {
    view: &'a View,
    p: Matrix3<f64>,
    offset: Vector3<f64>,
}

impl Projector<'_> {
    /// The mask value and colour the view shows at continuous pixel coordinates (u, v).
    fn sample(&self, u: f64, v: f64, interp: Interp) -> (f32, [f32; 3]) {
        let view = self.view;
        let plane = view.width * view.height;
        let at =
            |idx: usize| (view.mask[idx], [view.rgb[idx], view.rgb[plane + idx], view.rgb[2 * plane + idx]]);
        match interp {
            Interp::Nearest => {
                if u >= 0.0 && v >= 0.0 && u < view.width as f64 && v < view.height as f64 {
                    at(v as usize * view.width + u as usize)
                } else {
                    (0.0, [0.0; 3])
                }
            }
            Interp::Bilinear => {
                let (x, y) = (u - 0.5, v - 0.5);
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
                let mut m = 0.0;
                let mut c = [0.0; 3];
                for (dy, wy) in [(0.0, 1.0 - fy), (1.0, fy)] {
                    for (dx, wx) in [(0.0, 1.0 - fx), (1.0, fx)] {
                        let (col, row) = (x0 + dx, y0 + dy);
                        let w = wx * wy;
                        if w == 0.0
                            || col < 0.0
                            || row < 0.0
                            || col >= view.width as f64
                            || row >= view.height as f64
                        {
                            continue;
                        }
                        let (tm, tc) = at(row as usize * view.width + col as usize);
                        m += w * tm;
                        for ch in 0..3 {
                            c[ch] += w * tc[ch];
                        }
                    }
                }
                (m.min(1.0), c)
            }
        }
    }
}

fn check_views(views: &[View]) -> Result<()> {
    if views.is_empty() {
        return Err(Error::invalid("carving", "no views given; need at least one"));
    }
    for (n, v) in views.iter().enumerate() {
        let ctx = || format!("carving view {n}");
        let plane = v.width * v.height;
        if plane == 0 {
            return Err(Error::invalid(
                ctx(),
                format!("image is {}×{}; expected a non-empty image", v.width, v.height),
            ));
        }
        if v.rgb.len() != 3 * plane || v.mask.len() != plane {
            return Err(Error::invalid(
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
            return Err(Error::invalid(
                ctx(),
                format!("intrinsics {k:?}; expected finite values, fx, fy > 0"),
            ));
        }
        if !v.pose.r.iter().chain(v.pose.t.iter()).all(|x| x.is_finite()) {
            return Err(Error::invalid(ctx(), "pose has a non-finite entry"));
        }
    }
    Ok(())
}

/// Carves an S = `size` volume of an object of radius `radius` (mm) from `views`.
///
/// Every voxel centre is projected into every view; a centre behind a camera or outside an image gets mask 0
/// from that view. Work is split over z-slices with rayon; nothing is allocated per voxel.
pub fn carve(views: &[View], radius: f64, size: usize, interp: Interp) -> Result<Volume> {
    if size == 0 {
        return Err(Error::invalid("carving", "volume size S = 0; expected at least 1"));
    }
    if !(radius.is_finite() && radius > 0.0) {
        return Err(Error::invalid(
            "carving",
            format!("object radius {radius} mm; expected a positive number"),
        ));
    }
    check_views(views)?;
    let projectors: Vec<Projector> = views
        .iter()
        .map(|view| {
            let k = view.k.matrix();
            Projector { view, p: k * view.pose.r, offset: k * (view.pose.t / radius) }
        })
        .collect();
    let centers: Vec<f64> = (0..size).map(|i| voxel_center(i, size)).collect();
    let n_views = views.len() as f32;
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
                    for proj in &projectors {
                        let q = proj.p * point + proj.offset;
                        let (m, c) = if q.z > 0.0 {
                            proj.sample(q.x / q.z, q.y / q.z, interp)
                        } else {
                            (0.0, [0.0; 3])
                        };
                        prod *= m;
                        if prod == 0.0 {
                            break;
                        }
                        for ch in 0..3 {
                            sum[ch] += c[ch];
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
