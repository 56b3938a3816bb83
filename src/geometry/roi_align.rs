//! torchvision's `roi_align` with `aligned=False` (the authors' crop of images, masks and their ray grid),
//! and the bilinear resize of `torch.nn.functional.interpolate` (`align_corners=False`, no antialiasing)
//! that halves their frames. Pixel centres are at integer coordinates here, as in both of those.

/// A box (x1, y1, x2, y2) in a frame's pixel coordinates, as `roi_align` reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Roi {
    /// Left.
    pub x1: f64,
    /// Top.
    pub y1: f64,
    /// Right.
    pub x2: f64,
    /// Bottom.
    pub y2: f64,
}

/// The four bilinear taps of one sample point: (row, col, weight) each, or none outside the frame.
fn taps(y: f64, x: f64, height: usize, width: usize) -> Option<[(usize, usize, f64); 4]> {
    let (h, w) = (height as f64, width as f64);
    if y < -1.0 || y > h || x < -1.0 || x > w || height == 0 || width == 0 {
        return None;
    }
    let (mut y, mut x) = (y.max(0.0), x.max(0.0));
    let (mut y_low, mut x_low) = (y as usize, x as usize);
    let y_high = if y_low >= height - 1 {
        y_low = height - 1;
        y = y_low as f64;
        y_low
    } else {
        y_low + 1
    };
    let x_high = if x_low >= width - 1 {
        x_low = width - 1;
        x = x_low as f64;
        x_low
    } else {
        x_low + 1
    };
    let (ly, lx) = (y - y_low as f64, x - x_low as f64);
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    Some([
        (y_low, x_low, hy * hx),
        (y_low, x_high, hy * lx),
        (y_high, x_low, ly * hx),
        (y_high, x_high, ly * lx),
    ])
}

/// One `roi_align(aligned=False)` call: the box, the output side and the samples per bin along each axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoiAlign {
    /// The box in the frame's pixels.
    pub roi: Roi,
    /// The output is `size`×`size`.
    pub size: usize,
    /// `sampling_ratio`² samples per output pixel.
    pub sampling_ratio: usize,
}

/// The `[channels, height, width]` frame a [`RoiAlign`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSize {
    /// Values per pixel.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
}

impl RoiAlign {
    /// The crop of a `frame` whose values `value(row, col, out)` writes: planar `[channels, size, size]`.
    ///
    /// As torchvision: the box is not shifted by half a pixel, its extent is at least 1, sample points more
    /// than one pixel outside the frame give 0 and those within it are clamped to the border.
    pub fn sample(&self, value: impl Fn(usize, usize, &mut [f64]), frame: FrameSize) -> Vec<f32> {
        roi_align(value, frame, self)
    }

    /// The crop of a planar `[channels, height, width]` f32 frame (see [`RoiAlign::sample`]).
    pub fn planar(&self, data: &[f32], frame: FrameSize) -> Vec<f32> {
        let (plane, width) = (frame.height * frame.width, frame.width);
        let value = |row: usize, col: usize, out: &mut [f64]| {
            for (c, o) in out.iter_mut().enumerate() {
                *o = data[c * plane + row * width + col] as f64;
            }
        };
        roi_align(value, frame, self)
    }
}

fn roi_align(value: impl Fn(usize, usize, &mut [f64]), frame: FrameSize, op: &RoiAlign) -> Vec<f32> {
    let FrameSize { channels, height, width } = frame;
    let RoiAlign { roi, size, sampling_ratio } = *op;
    let bin_h = (roi.y2 - roi.y1).max(1.0) / size as f64;
    let bin_w = (roi.x2 - roi.x1).max(1.0) / size as f64;
    let grid = sampling_ratio.max(1);
    let count = (grid * grid) as f64;
    let plane = size * size;
    let mut out = vec![0.0f32; channels * plane];
    let mut acc = vec![0.0f64; channels];
    let mut texel = vec![0.0f64; channels];
    for ph in 0..size {
        for pw in 0..size {
            acc.iter_mut().for_each(|a| *a = 0.0);
            for iy in 0..grid {
                let y = roi.y1 + ph as f64 * bin_h + (iy as f64 + 0.5) * bin_h / grid as f64;
                for ix in 0..grid {
                    let x = roi.x1 + pw as f64 * bin_w + (ix as f64 + 0.5) * bin_w / grid as f64;
                    let Some(taps) = taps(y, x, height, width) else { continue };
                    for (row, col, weight) in taps {
                        value(row, col, &mut texel);
                        for (a, t) in acc.iter_mut().zip(&texel) {
                            *a += weight * t;
                        }
                    }
                }
            }
            for (c, a) in acc.iter().enumerate() {
                out[c * plane + ph * size + pw] = (a / count) as f32;
            }
        }
    }
    out
}

/// Bilinear resize of a planar `[channels, height, width]` frame to `out_h`×`out_w` as `interpolate(mode=
/// "bilinear", align_corners=False)` without antialiasing: output pixel i reads the source at (i + 0.5)·in/out
/// − 0.5, clamped at 0 and at the last pixel. Halving averages each 2×2 block.
pub fn resize_bilinear(
    frame: &[f32],
    channels: usize,
    height: usize,
    width: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<f32> {
    let axis = |len: usize, out: usize| -> Vec<(usize, usize, f64)> {
        let scale = len as f64 / out as f64;
        (0..out)
            .map(|i| {
                let src = ((i as f64 + 0.5) * scale - 0.5).max(0.0);
                let lo = (src as usize).min(len.saturating_sub(1));
                let hi = if lo + 1 < len { lo + 1 } else { lo };
                (lo, hi, src - lo as f64)
            })
            .collect()
    };
    let (rows, cols) = (axis(height, out_h), axis(width, out_w));
    let mut out = vec![0.0f32; channels * out_h * out_w];
    for c in 0..channels {
        let src = &frame[c * height * width..(c + 1) * height * width];
        for (i, &(y0, y1, ly)) in rows.iter().enumerate() {
            for (j, &(x0, x1, lx)) in cols.iter().enumerate() {
                let at = |y: usize, x: usize| src[y * width + x] as f64;
                let top = (1.0 - lx) * at(y0, x0) + lx * at(y0, x1);
                let bottom = (1.0 - lx) * at(y1, x0) + lx * at(y1, x1);
                out[(c * out_h + i) * out_w + j] = ((1.0 - ly) * top + ly * bottom) as f32;
            }
        }
    }
    out
}
