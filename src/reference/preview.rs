//! A preview of a carving: the reference views (top row, darkened outside their masks) beside the carved
//! volume seen from six directions (bottom row: from +x, −x, +y, −y, +z, −z), each an orthographic first-hit
//! raycast through the voxels with mask ≥ 0.5, showing their colour. Background is grey.

use super::carve::View;
use crate::reference::ReferenceFeature;
use image::imageops::{resize, FilterType};
use image::{Rgb, RgbImage};

/// Side of one tile of the preview, in pixels.
const TILE: u32 = 128;
/// Gap between tiles, in pixels.
const GAP: u32 = 4;
/// Colour of rays that hit nothing and of the gaps.
const BACKGROUND: Rgb<u8> = Rgb([96, 96, 96]);

/// An orthographic camera on an axis: looking along `forward`, with image right and up along `right`, `up`.
/// Each is (axis 0 = x, 1 = y, 2 = z; sign +1 or −1).
struct Axis {
    forward: (usize, i32),
    right: (usize, i32),
    up: (usize, i32),
}

/// The six cameras, at +x, −x, +y, −y (object z up) and +z, −z (object y up), all looking at the origin.
const AXES: [Axis; 6] = [
    Axis { forward: (0, -1), right: (1, 1), up: (2, 1) },
    Axis { forward: (0, 1), right: (1, -1), up: (2, 1) },
    Axis { forward: (1, -1), right: (0, -1), up: (2, 1) },
    Axis { forward: (1, 1), right: (0, 1), up: (2, 1) },
    Axis { forward: (2, -1), right: (0, 1), up: (1, 1) },
    Axis { forward: (2, 1), right: (0, -1), up: (1, 1) },
];

/// Index along an axis of length `s` for step `n`, counting from the end a positive direction starts at.
fn along(n: usize, sign: i32, s: usize) -> usize {
    if sign > 0 {
        n
    } else {
        s - 1 - n
    }
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// The volume seen from the camera `axis`: an S×S image of the first voxel with mask ≥ 0.5 along each ray.
fn raycast(vol: &ReferenceFeature, axis: &Axis) -> RgbImage {
    let s = vol.size;
    let n = s * s * s;
    let mut img = RgbImage::from_pixel(s as u32, s as u32, BACKGROUND);
    for row in 0..s {
        for col in 0..s {
            let mut ijk = [0usize; 3];
            ijk[axis.right.0] = along(col, axis.right.1, s);
            ijk[axis.up.0] = along(s - 1 - row, axis.up.1, s);
            for step in 0..s {
                ijk[axis.forward.0] = along(step, axis.forward.1, s);
                let idx = (ijk[2] * s + ijk[1]) * s + ijk[0];
                if vol.mask[idx] >= 0.5 {
                    let rgb = [vol.rgb[idx], vol.rgb[n + idx], vol.rgb[2 * n + idx]];
                    img.put_pixel(col as u32, row as u32, Rgb(rgb.map(to_u8)));
                    break;
                }
            }
        }
    }
    img
}

/// A view's image, darkened to 30 % outside its mask.
fn view_image(view: &View) -> RgbImage {
    let plane = view.width * view.height;
    RgbImage::from_fn(view.width as u32, view.height as u32, |x, y| {
        let idx = y as usize * view.width + x as usize;
        let shade = 0.3 + 0.7 * view.mask[idx];
        Rgb([0, 1, 2].map(|c| to_u8(view.rgb[c * plane + idx] * shade)))
    })
}

/// The preview image: the views in the top row, the six raycasts of `vol` in the bottom row.
pub fn preview(views: &[View], vol: &ReferenceFeature) -> RgbImage {
    let columns = views.len().max(AXES.len()) as u32;
    let width = columns * (TILE + GAP) + GAP;
    let height = 2 * (TILE + GAP) + GAP;
    let mut canvas = RgbImage::from_pixel(width, height, BACKGROUND);
    let tiles = views.iter().map(view_image).map(|img| (0, img));
    let renders = AXES.iter().map(|axis| (1, raycast(vol, axis)));
    let mut column = [0u32; 2];
    for (row, img) in tiles.chain(renders) {
        let tile = resize(&img, TILE, TILE, FilterType::Nearest);
        let x = GAP + column[row] * (TILE + GAP);
        let y = GAP + row as u32 * (TILE + GAP);
        image::imageops::replace(&mut canvas, &tile, x as i64, y as i64);
        column[row] += 1;
    }
    canvas
}
