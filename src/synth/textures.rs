//! Procedural images: random backgrounds (for `train_pbr` and beyond the table) and the table texture.

use image::{Rgb, RgbImage};
use rand::Rng;

fn random_colour<R: Rng>(rng: &mut R) -> [f32; 3] {
    [rng.random(), rng.random(), rng.random()]
}

fn to_rgb(c: [f32; 3]) -> Rgb<u8> {
    Rgb(c.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8))
}

/// A background: a vertical gradient between two random colours with 6–14 random flat rectangles and discs.
pub fn background<R: Rng>(rng: &mut R, width: u32, height: u32) -> RgbImage {
    let (top, bottom) = (random_colour(rng), random_colour(rng));
    let mut img = RgbImage::from_fn(width, height, |_, y| {
        let s = y as f32 / height.max(1) as f32;
        to_rgb(std::array::from_fn(|k| top[k] * (1.0 - s) + bottom[k] * s))
    });
    let n = rng.random_range(6..=14);
    for _ in 0..n {
        let c = to_rgb(random_colour(rng));
        let (cx, cy) = (rng.random_range(0.0..width as f32), rng.random_range(0.0..height as f32));
        let (rx, ry) =
            (rng.random_range(10.0..0.3 * width as f32), rng.random_range(10.0..0.3 * height as f32));
        let disc = rng.random_bool(0.5);
        let (x0, x1) = ((cx - rx).max(0.0) as u32, ((cx + rx) as u32).min(width));
        let (y0, y1) = ((cy - ry).max(0.0) as u32, ((cy + ry) as u32).min(height));
        for y in y0..y1 {
            for x in x0..x1 {
                let (dx, dy) = ((x as f32 + 0.5 - cx) / rx, (y as f32 + 0.5 - cy) / ry);
                if !disc || dx * dx + dy * dy <= 1.0 {
                    img.put_pixel(x, y, c);
                }
            }
        }
    }
    img
}

/// A wood-like table texture: grain stripes of a random base colour with per-plank tint and knots.
pub fn table_texture<R: Rng>(rng: &mut R, size: u32) -> RgbImage {
    let base = [rng.random_range(0.45..0.8), rng.random_range(0.3..0.55), rng.random_range(0.15..0.35)];
    let planks = 4;
    let tints: Vec<f32> = (0..planks).map(|_| rng.random_range(0.75..1.15)).collect();
    let phases: Vec<f32> = (0..planks).map(|_| rng.random_range(0.0..std::f32::consts::TAU)).collect();
    let knots: Vec<(f32, f32)> =
        (0..6).map(|_| (rng.random_range(0.0..size as f32), rng.random_range(0.0..size as f32))).collect();
    RgbImage::from_fn(size, size, |x, y| {
        let p = (y * planks / size) as usize;
        let xs = x as f32 / size as f32 * std::f32::consts::TAU;
        let grain = 0.8 + 0.2 * (7.0 * xs + phases[p] + 2.0 * (3.0 * xs).sin()).sin();
        let seam = if y % (size / planks) < 2 { 0.5 } else { 1.0 };
        let knot = knots.iter().fold(1.0f32, |acc, &(kx, ky)| {
            let d2 = ((x as f32 - kx).powi(2) + 4.0 * (y as f32 - ky).powi(2)) / 36.0;
            acc * (1.0 - 0.35 * (-d2).exp())
        });
        let s = tints[p] * grain * seam * knot;
        to_rgb(base.map(|c| c * s))
    })
}
