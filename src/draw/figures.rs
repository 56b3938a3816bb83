//! Figures: GT and predicted contours over a full image (paper Fig. 6) and the crop beside the reference
//! rendered at each stage (paper Fig. 7c).

use super::primitives::{boundary, draw_box3d, draw_label, draw_mask, silhouette, BLUE, GREEN};
use crate::bop::ModelInfo;
use crate::error::Result;
use crate::geometry::{Intrinsics, Pose};
use crate::render::PreparedMesh;
use image::{Rgb, RgbImage};
use std::collections::BTreeSet;

/// The colours of the predicted contours of the objects of a picture that shows two or more, object `i`'s
/// being `OBJECT_COLOURS[(i - 1) % 5]` (see [`object_colour`]): colours that stand out on most objects and
/// backgrounds (blue first, as for one object; never the GT's green).
pub const OBJECT_COLOURS: [Rgb<u8>; 5] =
    [BLUE, Rgb([255, 0, 255]), Rgb([0, 255, 255]), Rgb([255, 255, 0]), Rgb([255, 255, 255])];

/// The colour of object `obj_id`'s predicted contour in a picture of two objects or more: the same in every
/// picture, whichever other objects it shows (ids 1, 6, 11, … blue; 2, 7, … magenta; and so on).
pub fn object_colour(obj_id: u32) -> Rgb<u8> {
    let n = OBJECT_COLOURS.len();
    OBJECT_COLOURS[(obj_id as usize + n - 1) % n]
}

/// One object to draw: its mesh, optionally its 3-D box, and the GT and predicted poses (mm) if known.
#[derive(Debug, Clone, Copy)]
pub struct Overlay<'a> {
    /// The object's id.
    pub obj_id: u32,
    /// The mesh whose silhouette gives the contours.
    pub mesh: &'a PreparedMesh,
    /// The model's box; drawn in each pose's colour when given.
    pub box3d: Option<&'a ModelInfo>,
    /// The GT pose, drawn in green.
    pub gt: Option<Pose>,
    /// The predicted pose, drawn in blue (over the green).
    pub pred: Option<Pose>,
}

/// `image` with every item's GT contour in green and predicted contour in blue (and their 3-D boxes when
/// asked), contours `thickness` pixels wide (at least 1). Where the predictions are of two or more
/// objects, each object's are drawn in the colour of its id ([`object_colour`]), with its id beside each one.
pub fn contour_overlay(
    image: &RgbImage,
    k: &Intrinsics,
    items: &[Overlay],
    thickness: u32,
) -> Result<RgbImage> {
    let mut out = image.clone();
    let (w, h) = (image.width() as usize, image.height() as usize);
    let radius = thickness.max(1) / 2;
    let predicted: BTreeSet<u32> = items.iter().filter(|i| i.pred.is_some()).map(|i| i.obj_id).collect();
    let several = predicted.len() > 1;
    let pred_colour = |id: u32| if several { object_colour(id) } else { BLUE };
    let mut labels = Vec::new();
    for pick_gt in [true, false] {
        for item in items {
            let Some(pose) = (if pick_gt { item.gt } else { item.pred }) else { continue };
            let colour = if pick_gt { GREEN } else { pred_colour(item.obj_id) };
            let edge = boundary(&silhouette(item.mesh, &pose, k, w, h), w, h);
            draw_mask(&mut out, &edge, colour, radius);
            if let Some(info) = item.box3d {
                draw_box3d(&mut out, info, &pose, k, colour);
            }
            if several && !pick_gt {
                if let Some(top) = edge.iter().position(|&e| e) {
                    let left = (0..w * h).filter(|&i| edge[i]).map(|i| i % w).min().unwrap_or(0);
                    labels.push((format!("obj {}", item.obj_id), (left, top / w), colour));
                }
            }
        }
    }
    for (text, at, colour) in labels {
        draw_label(&mut out, &text, at, colour)?;
    }
    Ok(out)
}

/// A planar `[3, size, size]` image with values in [0, 1] as 8-bit RGB.
pub fn planar_to_image(planar: &[f32], size: usize) -> RgbImage {
    let plane = size * size;
    RgbImage::from_fn(size as u32, size as u32, |x, y| {
        let i = y as usize * size + x as usize;
        let v =
            |c: usize| (planar.get(c * plane + i).copied().unwrap_or(0.0).clamp(0.0, 1.0) * 255.0).round();
        Rgb([v(0) as u8, v(1) as u8, v(2) as u8])
    })
}

/// The stage strip of one sample: the top row shows the crop and then the reference rendered at each pose
/// the stages saw; the bottom row shows the crop again, then the crop with each render's outline in blue.
/// Panels are `size` pixels with a `gap`-pixel white margin.
pub fn stage_strip(crop: &[f32], renders: &[Vec<f32>], size: usize, gap: usize) -> RgbImage {
    let n = renders.len() + 1;
    let (w, h) = (n * size + (n + 1) * gap, 2 * size + 3 * gap);
    let mut out = RgbImage::from_pixel(w as u32, h as u32, Rgb([255, 255, 255]));
    let crop_img = planar_to_image(crop, size);
    let mut paste = |img: &RgbImage, col: usize, row: usize| {
        let (x0, y0) = (gap + col * (size + gap), gap + row * (size + gap));
        for (x, y, p) in img.enumerate_pixels() {
            out.put_pixel((x0 + x as usize) as u32, (y0 + y as usize) as u32, *p);
        }
    };
    paste(&crop_img, 0, 0);
    paste(&crop_img, 0, 1);
    for (i, r) in renders.iter().enumerate() {
        paste(&planar_to_image(r, size), i + 1, 0);
        let plane = size * size;
        let hit: Vec<bool> =
            (0..plane).map(|p| (0..3).any(|c| r.get(c * plane + p).is_some_and(|&v| v > 0.0))).collect();
        let mut outlined = crop_img.clone();
        draw_mask(&mut outlined, &boundary(&hit, size, size), BLUE, 0);
        paste(&outlined, i + 1, 1);
    }
    out
}
