//! Zoom-in: square a box about its centre, give the crop its own intrinsics, and
//! resample an image into the crop by bilinear sampling at crop-pixel centres, black outside the image.
//!
//! Pixel convention: pixel (col, row) covers [col, col+1) × [row, row+1) with its centre at +0.5, in both
//! the full image and the crop. Crop pixel (u, v) therefore shows the full-image point
//! (x0 + (u + 0.5)·w/size, y0 + (v + 0.5)·h/size), and `crop_intrinsics` maps a camera point to the same
//! crop coordinates.

use crate::geometry::{BBox, Intrinsics};
use image::{GrayImage, RgbImage};

/// The square box that the zoom-in uses: the centre of `b` kept, side = `scale`·max(w, h).
///
/// The square may leave the image; the crop functions fill the outside with black.
pub fn square_box(b: &BBox, scale: f64) -> BBox {
    let (cx, cy) = b.center();
    let side = scale * b.w.max(b.h);
    BBox { x: cx - 0.5 * side, y: cy - 0.5 * side, w: side, h: side }
}

/// The intrinsics of a `size`×`size` crop of the box `square` taken from an image with intrinsics `k`.
///
/// With s_x = size/w and s_y = size/h (equal for a square): fx' = s_x·fx, fy' = s_y·fy,
/// cx' = s_x·(cx − x0), cy' = s_y·(cy − y0), where (x0, y0) is the box's top-left corner.
pub fn crop_intrinsics(k: &Intrinsics, square: &BBox, size: usize) -> Intrinsics {
    let sx = size as f64 / square.w;
    let sy = size as f64 / square.h;
    Intrinsics { fx: sx * k.fx, fy: sy * k.fy, cx: sx * (k.cx - square.x), cy: sy * (k.cy - square.y) }
}

/// Resamples the box `square` of `img` to a planar `[3, size, size]` crop with values in [0, 1].
///
/// Bilinear at crop-pixel centres; image pixels outside the image count as black (zero padding), so a box
/// that leaves the image, even entirely, gives black there and never panics.
pub fn crop_rgb(img: &RgbImage, square: &BBox, size: usize) -> Vec<f32> {
    resample::<3>(img.as_raw(), img.width() as usize, img.height() as usize, square, size)
}

/// Resamples the box `square` of a 0/255 mask to a `[size, size]` crop with values in [0, 1].
///
/// The same sampling as [`crop_rgb`]: bilinear at crop-pixel centres, zero outside the image.
pub fn crop_mask(mask: &GrayImage, square: &BBox, size: usize) -> Vec<f32> {
    resample::<1>(mask.as_raw(), mask.width() as usize, mask.height() as usize, square, size)
}

/// One output coordinate's two bilinear taps: clamped source indices and their weights (0 for taps
/// outside the image).
#[derive(Clone, Copy)]
struct Taps {
    i0: usize,
    i1: usize,
    w0: f32,
    w1: f32,
}

/// The taps of `size` crop coordinates along one axis: crop pixel u samples the source at
/// `origin + (u + 0.5)·extent/size`, i.e. at source index position that − 0.5.
fn axis_taps(origin: f64, extent: f64, size: usize, len: usize) -> Vec<Taps> {
    (0..size)
        .map(|u| {
            let pos = origin + (u as f64 + 0.5) * extent / size as f64 - 0.5;
            if !pos.is_finite() || len == 0 {
                return Taps { i0: 0, i1: 0, w0: 0.0, w1: 0.0 };
            }
            let f = pos.floor();
            let frac = (pos - f) as f32;
            let weight = |i: f64, w: f32| {
                if i >= 0.0 && i < len as f64 {
                    (i as usize, w)
                } else {
                    (0, 0.0)
                }
            };
            let (i0, w0) = weight(f, 1.0 - frac);
            let (i1, w1) = weight(f + 1.0, frac);
            Taps { i0, i1, w0, w1 }
        })
        .collect()
}

/// Separable bilinear resampling of an interleaved u8 image with `C` channels into planar f32 / 255.
fn resample<const C: usize>(
    data: &[u8],
    width: usize,
    height: usize,
    square: &BBox,
    size: usize,
) -> Vec<f32> {
    let xs = axis_taps(square.x, square.w, size, width);
    let ys = axis_taps(square.y, square.h, size, height);
    let plane = size * size;
    let mut out = vec![0.0f32; C * plane];
    let px = |row: usize, col: usize, c: usize| data[(row * width + col) * C + c] as f32;
    for (v, ty) in ys.iter().enumerate() {
        if ty.w0 == 0.0 && ty.w1 == 0.0 {
            continue;
        }
        for (u, tx) in xs.iter().enumerate() {
            if tx.w0 == 0.0 && tx.w1 == 0.0 {
                continue;
            }
            for c in 0..C {
                let top = tx.w0 * px(ty.i0, tx.i0, c) + tx.w1 * px(ty.i0, tx.i1, c);
                let bottom = tx.w0 * px(ty.i1, tx.i0, c) + tx.w1 * px(ty.i1, tx.i1, c);
                out[c * plane + v * size + u] = (ty.w0 * top + ty.w1 * bottom) / 255.0;
            }
        }
    }
    out
}
