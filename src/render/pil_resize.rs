//! Pillow's bicubic resize of an 8-bit RGB image, to the bit: the DProST authors resize a model's texture with
//! it before reading the vertex colours, so their colours need its arithmetic, not just any cubic filter.
//!
//! Pillow convolves with the a = −0.5 cubic, its support widened by the scale when shrinking, first along
//! rows then along columns, each pass in 22-bit fixed point with rounding and an 8-bit result.

use image::RgbImage;

/// Bits of Pillow's fixed-point coefficients (`PRECISION_BITS`).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's bicubic kernel (a = −0.5), support 2.
fn bicubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// One output pixel's taps along an axis: the first input index and the fixed-point weights.
struct Taps {
    first: usize,
    weights: Vec<i64>,
}

/// The taps of every output index when `in_size` samples become `out_size` (Pillow's `precompute_coeffs`
/// and `normalize_coeffs_8bpc`).
fn taps(in_size: usize, out_size: usize) -> Vec<Taps> {
    let scale = in_size as f64 / out_size as f64;
    let filter_scale = scale.max(1.0);
    let support = 2.0 * filter_scale;
    (0..out_size)
        .map(|i| {
            let centre = (i as f64 + 0.5) * scale;
            let lo = ((centre - support + 0.5) as i64).max(0) as usize;
            let hi = ((centre + support + 0.5) as i64).min(in_size as i64) as usize;
            let w: Vec<f64> = (lo..hi).map(|x| bicubic((x as f64 - centre + 0.5) / filter_scale)).collect();
            let sum: f64 = w.iter().sum();
            let one = (1i64 << PRECISION_BITS) as f64;
            let weights = w
                .iter()
                .map(|&v| {
                    let v = if sum != 0.0 { v / sum } else { v };
                    if v < 0.0 {
                        (-0.5 + v * one) as i64
                    } else {
                        (0.5 + v * one) as i64
                    }
                })
                .collect();
            Taps { first: lo, weights }
        })
        .collect()
}

/// Pillow's `clip8`: the fixed-point sum to 8 bits.
fn clip8(v: i64) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// One pass along rows (`along_rows`) or columns of an interleaved RGB buffer of `w` × `h`.
fn pass(src: &[u8], w: usize, h: usize, taps: &[Taps], along_rows: bool) -> Vec<u8> {
    let (ow, oh) = if along_rows { (taps.len(), h) } else { (w, taps.len()) };
    let mut out = vec![0u8; ow * oh * 3];
    for y in 0..oh {
        for x in 0..ow {
            let t = if along_rows { &taps[x] } else { &taps[y] };
            let mut acc = [1i64 << (PRECISION_BITS - 1); 3];
            for (k, &wt) in t.weights.iter().enumerate() {
                let (sx, sy) = if along_rows { (t.first + k, y) } else { (x, t.first + k) };
                let p = &src[(sy * w + sx) * 3..(sy * w + sx) * 3 + 3];
                for c in 0..3 {
                    acc[c] += p[c] as i64 * wt;
                }
            }
            for c in 0..3 {
                out[(y * ow + x) * 3 + c] = clip8(acc[c]);
            }
        }
    }
    out
}

/// `Image.resize((width, height), Image.BICUBIC)` of Pillow on an RGB image.
pub fn resize_bicubic(img: &RgbImage, width: u32, height: u32) -> RgbImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (ow, oh) = (width as usize, height as usize);
    let mut buf = img.as_raw().clone();
    let mut cur_w = w;
    let vertical = taps(h, oh);
    let (first_row, last_row) = match (vertical.first(), vertical.last()) {
        (Some(a), Some(b)) => (a.first, b.first + b.weights.len()),
        _ => (0, 0),
    };
    if ow != w {
        let rows = &buf[first_row * w * 3..last_row * w * 3];
        buf = pass(rows, w, last_row - first_row, &taps(w, ow), true);
        cur_w = ow;
    } else {
        buf = buf[first_row * w * 3..last_row * w * 3].to_vec();
    }
    if oh != h {
        let shifted: Vec<Taps> =
            vertical.into_iter().map(|t| Taps { first: t.first - first_row, weights: t.weights }).collect();
        buf = pass(&buf, cur_w, last_row - first_row, &shifted, false);
    }
    RgbImage::from_raw(width, height, buf).expect("the buffer has width × height pixels")
}

#[cfg(test)]
mod tests {
    use super::resize_bicubic;
    use std::path::PathBuf;

    fn fixture(name: &str) -> image::RgbImage {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/official/mesh");
        image::open(dir.join(name)).expect("fixture").to_rgb8()
    }

    /// Shrinking 2048² to 1024², and stretching 37 × 23 to 100 × 61, give Pillow's bytes
    /// (`scripts/official_mesh_reference.py`).
    #[test]
    fn resizes_match_pillow_to_the_bit() {
        let texture = fixture("models/obj_000002.png");
        assert_eq!(resize_bicubic(&texture, 1024, 1024).as_raw(), fixture("resize_1024.png").as_raw());
        let piece = fixture("resize_piece.png");
        assert_eq!(resize_bicubic(&piece, 100, 61).as_raw(), fixture("resize_piece_100x61.png").as_raw());
    }
}
