//! The zoom-in of a frame under either set of conventions ([`crate::compat`]): the frame the crop is taken
//! from (the full image, or the image resized with K and the box scaled naively), the square box, K_crop,
//! the crop (and the mask's), and under the authors' conventions their ray grid RoIAligned like the crop.

use super::crop::{crop_intrinsics, crop_mask, crop_rgb, square_box};
use super::roi_align::{resize_bilinear, FrameSize, Roi, RoiAlign};
use super::{BBox, Intrinsics};
use crate::compat::{Conventions, CropSampler, RayForm};
use image::{GrayImage, RgbImage};

/// A zoomed crop with what the model and the pictures read with it.
#[derive(Debug, Clone, PartialEq)]
pub struct Zoom {
    /// The square zoom-in box in full-image pixels.
    pub square: BBox,
    /// The intrinsics of the frame the crop was taken from (the full image, or the resized one).
    pub frame_k: Intrinsics,
    /// The (unsquared) box in that frame's pixels.
    pub frame_bbox: BBox,
    /// The crop's intrinsics.
    pub k_crop: Intrinsics,
    /// The crop, planar `[3, size, size]` in [0, 1].
    pub crop: Vec<f32>,
    /// The mask's crop `[size, size]` in [0, 1], when a mask was given.
    pub mask: Option<Vec<f32>>,
    /// The rays through the crop pixels `[size, size, 3]` when the conventions make them here
    /// ([`RayForm::RoiAlignedGrid`]); `None`: the model computes unit rays from K_crop.
    pub rays: Option<Vec<f32>>,
}

/// An 8-bit image as planar f32 in [0, 1]: `[channels, height, width]`.
fn planar(raw: &[u8], channels: usize, height: usize, width: usize) -> Vec<f32> {
    let plane = height * width;
    let mut out = vec![0.0f32; channels * plane];
    for (i, px) in raw.chunks_exact(channels).enumerate() {
        for (c, &v) in px.iter().enumerate() {
            out[c * plane + i] = v as f32 / 255.0;
        }
    }
    out
}

/// An image as planar f32, resized by a scale to ⌊h·scale⌋ × ⌊w·scale⌋.
struct Frame {
    data: Vec<f32>,
    channels: usize,
    height: usize,
    width: usize,
}

impl Frame {
    fn new(raw: &[u8], channels: usize, height: usize, width: usize, scale: f64) -> Frame {
        let data = planar(raw, channels, height, width);
        let (out_h, out_w) =
            ((height as f64 * scale).floor() as usize, (width as f64 * scale).floor() as usize);
        let data = resize_bilinear(&data, channels, height, width, out_h, out_w);
        Frame { data, channels, height: out_h, width: out_w }
    }

    fn size(&self) -> FrameSize {
        FrameSize { channels: self.channels, height: self.height, width: self.width }
    }
}

/// The box (x1, y1, x2, y2) of `b`.
fn roi_of(b: &BBox) -> Roi {
    Roi { x1: b.x, y1: b.y, x2: b.x + b.w, y2: b.y + b.h }
}

/// Zooms `rgb` (and `mask`, if given) with intrinsics `k` into the square of `bbox` (side `scale`·max(w, h))
/// at `size`×`size` pixels, as `conv` says: bilinear at crop-pixel centres of the full image, or RoIAlign of
/// the frame resized by `conv.frame_scale` (1 when absent).
pub fn zoom(
    conv: &Conventions,
    rgb: &RgbImage,
    mask: Option<&GrayImage>,
    k: &Intrinsics,
    bbox: &BBox,
    scale: f64,
    size: usize,
) -> Zoom {
    let shift = conv.centres.principal_point_shift();
    let CropSampler::RoiAlign { sampling_ratio } = conv.crop else {
        let square = square_box(bbox, scale);
        let mut k_crop = crop_intrinsics(k, &square, size);
        k_crop.cx += shift;
        k_crop.cy += shift;
        return Zoom {
            square,
            frame_k: *k,
            frame_bbox: *bbox,
            k_crop,
            crop: crop_rgb(rgb, &square, size),
            mask: mask.map(|m| crop_mask(m, &square, size)),
            rays: None,
        };
    };
    let ratio = conv.frame_scale.unwrap_or(1.0);
    let frame_k = Intrinsics { fx: k.fx * ratio, fy: k.fy * ratio, cx: k.cx * ratio, cy: k.cy * ratio };
    let frame_bbox = BBox { x: bbox.x * ratio, y: bbox.y * ratio, w: bbox.w * ratio, h: bbox.h * ratio };
    let square = square_box(&frame_bbox, scale);
    let mut k_crop = crop_intrinsics(&frame_k, &square, size);
    k_crop.cx += shift;
    k_crop.cy += shift;
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let op = RoiAlign { roi: roi_of(&square), size, sampling_ratio };
    let frame = Frame::new(rgb.as_raw(), 3, h, w, ratio);
    let crop = op.planar(&frame.data, frame.size());
    let mask = mask.map(|m| {
        let f = Frame::new(m.as_raw(), 1, h, w, ratio);
        op.planar(&f.data, f.size())
    });
    let rays =
        (conv.rays == RayForm::RoiAlignedGrid).then(|| grid_rays(&frame_k, frame.height, frame.width, &op));
    let full = BBox { x: square.x / ratio, y: square.y / ratio, w: square.w / ratio, h: square.h / ratio };
    Zoom { square: full, frame_k, frame_bbox, k_crop, crop, mask, rays }
}

/// The authors' ray grid over a `height`×`width` frame with intrinsics `k` (`grid_forming`: the unit ray
/// with f = (fx + fy)/2 through each integer pixel position), RoIAligned by `op` (`grid_cropping`):
/// `[size, size, 3]`, in the camera frame (x right, y down).
///
/// Inside the frame the result is nearly a unit ray; RoIAlign's border rules make the rays of crop
/// pixels outside the frame shorter, clamped to the border ray, or zero.
pub fn grid_rays(k: &Intrinsics, height: usize, width: usize, op: &RoiAlign) -> Vec<f32> {
    let f = (k.fx + k.fy) / 2.0;
    let value = |row: usize, col: usize, out: &mut [f64]| {
        let d = [col as f64 - k.cx, row as f64 - k.cy, f];
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        for (o, v) in out.iter_mut().zip(d) {
            *o = v / norm;
        }
    };
    let planar = op.sample(value, FrameSize { channels: 3, height, width });
    let plane = op.size * op.size;
    (0..plane).flat_map(|i| [planar[i], planar[plane + i], planar[2 * plane + i]]).collect()
}
