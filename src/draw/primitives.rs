//! Drawing primitives: silhouettes rendered at a pose, their boundary, masks and lines painted into images.

use super::plot::{plot_error, register_font};
use crate::bop::ModelInfo;
use crate::error::Result;
use crate::geometry::{Intrinsics, Pose};
use crate::render::{render_depth, PreparedMesh, RenderTarget};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use plotters::prelude::{BitMapBackend, IntoDrawingArea, IntoFont, RGBColor, Rectangle, Text, BLACK, WHITE};
use plotters::style::Color;

/// The font size of [`draw_label`]'s text, pixels.
const LABEL_SIZE: u32 = 16;

/// The colour of ground-truth contours (paper Fig. 6).
pub const GREEN: Rgb<u8> = Rgb([0, 255, 0]);
/// The colour of predicted contours (paper Fig. 6).
pub const BLUE: Rgb<u8> = Rgb([0, 0, 255]);

/// The silhouette of `mesh` at `pose` (mm) in a `width`×`height` image with intrinsics `k`, row-major:
/// the pixels whose centre ray hits the mesh.
pub fn silhouette(
    mesh: &PreparedMesh,
    pose: &Pose,
    k: &Intrinsics,
    width: usize,
    height: usize,
) -> Vec<bool> {
    let target = RenderTarget { width, height, k: *k };
    render_depth(&[(mesh, *pose, 1)], &target).instance.iter().map(|&i| i != 0).collect()
}

/// The boundary of a row-major mask: mask pixels with at least one 4-neighbour inside the image that is not
/// in the mask. Pixels on the image border are not boundary on account of the border alone, so an object cut
/// by the border gets no line along it.
pub fn boundary(mask: &[bool], width: usize, height: usize) -> Vec<bool> {
    let at = |x: usize, y: usize| mask[y * width + x];
    (0..width * height)
        .map(|i| {
            let (x, y) = (i % width, i / width);
            mask[i]
                && ((x > 0 && !at(x - 1, y))
                    || (x + 1 < width && !at(x + 1, y))
                    || (y > 0 && !at(x, y - 1))
                    || (y + 1 < height && !at(x, y + 1)))
        })
        .collect()
}

/// Paints every pixel within a square of half-side `radius` (0 = the pixel alone) of a set mask pixel.
pub fn draw_mask(img: &mut RgbImage, mask: &[bool], colour: Rgb<u8>, radius: u32) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let r = radius as i64;
    for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
        let (x, y) = ((i as i64) % w, (i as i64) / w);
        for yy in (y - r).max(0)..=(y + r).min(h - 1) {
            for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                img.put_pixel(xx as u32, yy as u32, colour);
            }
        }
    }
}

/// Writes `text` on a box of `colour` (in black on a light colour, white on a dark one) whose bottom-left
/// corner is just above the pixel `at` (below it where there is no room above), kept inside the image.
pub fn draw_label(img: &mut RgbImage, text: &str, at: (usize, usize), colour: Rgb<u8>) -> Result<()> {
    register_font()?;
    let (w, h) = img.dimensions();
    let mut buf = std::mem::take(img).into_raw();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let [r, g, b] = colour.0;
        let light = 0.299 * f64::from(r) + 0.587 * f64::from(g) + 0.114 * f64::from(b) > 127.5;
        let font = ("sans-serif", LABEL_SIZE).into_font().color(if light { &BLACK } else { &WHITE });
        let (tw, th) = root.estimate_text_size(text, &font).map_err(plot_error)?;
        let (bw, bh) = (tw as i32 + 4, th as i32 + 4);
        let x = (at.0 as i32).min(w as i32 - bw).max(0);
        let y = if at.1 as i32 >= bh + 2 {
            at.1 as i32 - bh - 2
        } else {
            (at.1 as i32 + 2).min(h as i32 - bh).max(0)
        };
        root.draw(&Rectangle::new([(x, y), (x + bw, y + bh)], RGBColor(r, g, b).filled()))
            .map_err(plot_error)?;
        root.draw(&Text::new(text, (x + 2, y + 2), font)).map_err(plot_error)?;
        root.present().map_err(plot_error)?;
    }
    *img = RgbImage::from_raw(w, h, buf).ok_or_else(|| plot_error("label buffer size"))?;
    Ok(())
}

/// Draws the segment between two points in continuous pixel coordinates, one pixel per step along the
/// longer axis; the parts outside the image are skipped.
pub fn draw_line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), colour: Rgb<u8>) {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let steps = dx.abs().max(dy.abs()).ceil();
    if !steps.is_finite() || steps > 1e5 {
        return;
    }
    let n = steps as usize;
    for s in 0..=n {
        let f = if n == 0 { 0.0 } else { s as f64 / n as f64 };
        let (x, y) = ((a.0 + f * dx).floor(), (a.1 + f * dy).floor());
        if x >= 0.0 && y >= 0.0 && x < img.width() as f64 && y < img.height() as f64 {
            img.put_pixel(x as u32, y as u32, colour);
        }
    }
}

/// The 8 corners of the model's 3-D bounding box (`min_*`, `size_*` of models_info.json), mm; corner c has
/// bit 0 for x, bit 1 for y and bit 2 for z set when at the maximum.
pub fn box3d_corners(info: &ModelInfo) -> [Vector3<f64>; 8] {
    std::array::from_fn(|c| {
        let pick = |bit: usize, min: f64, size: f64| if c >> bit & 1 == 1 { min + size } else { min };
        Vector3::new(
            pick(0, info.min_x, info.size_x),
            pick(1, info.min_y, info.size_y),
            pick(2, info.min_z, info.size_z),
        )
    })
}

/// Draws the 12 edges of the model's 3-D box at `pose`; edges with a corner behind the camera are skipped.
pub fn draw_box3d(img: &mut RgbImage, info: &ModelInfo, pose: &Pose, k: &Intrinsics, colour: Rgb<u8>) {
    let cam: Vec<Vector3<f64>> = box3d_corners(info).iter().map(|p| pose.apply(p)).collect();
    for a in 0..8usize {
        for bit in 0..3 {
            let b = a | (1 << bit);
            if b != a && cam[a].z > 1e-6 && cam[b].z > 1e-6 {
                let (pa, pb) = (k.project(&cam[a]), k.project(&cam[b]));
                draw_line(img, (pa.x, pa.y), (pb.x, pb.y), colour);
            }
        }
    }
}
