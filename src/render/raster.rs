//! The z-buffer pass: transform, near-plane clipping, projection and pixel-centre coverage.
//!
//! Triangles are binned into bands of rows; bands are rasterised in parallel (rayon), each pixel keeping
//! the nearest triangle (first in input order on exact ties), so the result does not depend on threads.

use super::{Instance, RenderTarget};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// Camera-space distance of the near clipping plane, mm.
const NEAR: f64 = 1.0;
/// Rows per band of the parallel raster.
const BAND: usize = 16;

/// A triangle after clipping and projection.
pub(crate) struct ScreenTri {
    /// Screen positions in continuous pixel coordinates.
    p: [[f64; 2]; 3],
    /// 1 / z of each corner.
    inv_z: [f64; 3],
    /// Barycentric weights of each corner with respect to the original mesh face.
    pub(crate) corner_bary: [[f32; 3]; 3],
    /// Index into the instance list.
    pub(crate) instance: u32,
    /// Face index in that instance's mesh.
    pub(crate) face: u32,
}

/// Per-pixel output of the z-buffer pass.
pub(crate) struct GBuffer {
    /// z of the nearest surface in mm, 0 where nothing was hit.
    pub(crate) depth: Vec<f32>,
    /// Index of the nearest screen triangle, `u32::MAX` where nothing was hit.
    pub(crate) tri: Vec<u32>,
    /// Perspective-correct weights of the screen triangle's corners 1 and 2.
    pub(crate) bary: Vec<[f32; 2]>,
}

/// Transforms, clips and projects every triangle of every instance.
pub(crate) fn screen_triangles(instances: &[Instance], target: &RenderTarget) -> Vec<ScreenTri> {
    let k = &target.k;
    let mut out = Vec::new();
    for (idx, (mesh, pose, _)) in instances.iter().enumerate() {
        let r: Matrix3<f64> = pose.r;
        let cam: Vec<Vector3<f64>> = mesh
            .positions
            .iter()
            .map(|v| r * Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) + pose.t)
            .collect();
        for (f, face) in mesh.faces.iter().enumerate() {
            let c = face.map(|i| cam[i as usize]);
            let mut emit = |pts: [Vector3<f64>; 3], bary: [[f32; 3]; 3]| {
                out.push(ScreenTri {
                    p: pts.map(|q| [k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy]),
                    inv_z: pts.map(|q| 1.0 / q.z),
                    corner_bary: bary,
                    instance: idx as u32,
                    face: f as u32,
                })
            };
            if c.iter().all(|q| q.z >= NEAR) {
                emit(c, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
            } else if c.iter().any(|q| q.z >= NEAR) {
                let poly = clip_near(c);
                for i in 1..poly.len().saturating_sub(1) {
                    emit([poly[0].0, poly[i].0, poly[i + 1].0], [poly[0].1, poly[i].1, poly[i + 1].1]);
                }
            }
        }
    }
    out
}

/// Sutherland–Hodgman clipping of a triangle against z ≥ NEAR; corners carry their original weights.
fn clip_near(c: [Vector3<f64>; 3]) -> Vec<(Vector3<f64>, [f32; 3])> {
    let bary = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut poly = Vec::with_capacity(4);
    for i in 0..3 {
        let (a, b) = (c[i], c[(i + 1) % 3]);
        let (ba, bb): ([f32; 3], [f32; 3]) = (bary[i], bary[(i + 1) % 3]);
        if a.z >= NEAR {
            poly.push((a, ba));
        }
        if (a.z >= NEAR) != (b.z >= NEAR) {
            let s = (NEAR - a.z) / (b.z - a.z);
            let p = a + (b - a) * s;
            let w = std::array::from_fn(|k| ba[k] + (bb[k] - ba[k]) * s as f32);
            poly.push((Vector3::new(p.x, p.y, NEAR), w));
        }
    }
    poly
}

/// Signed doubled area of (a, b, p); positive when p is on the interior side of a → b.
#[inline]
fn edge(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Top-left fill rule (y down, positive orientation): a pixel centre exactly on an edge belongs to
/// the triangle only for top or left edges, so shared edges are covered once.
#[inline]
fn top_left(a: [f64; 2], b: [f64; 2]) -> bool {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dy < 0.0 || (dy == 0.0 && dx > 0.0)
}

/// Runs the z-buffer over all screen triangles.
pub(crate) fn rasterize(tris: &[ScreenTri], width: usize, height: usize) -> GBuffer {
    let n_bands = height.div_ceil(BAND);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (i, t) in tris.iter().enumerate() {
        let ys = t.p.map(|p| p[1]);
        let (y0, y1) = (
            ys.iter().cloned().fold(f64::INFINITY, f64::min),
            ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        );
        if !(y1 >= 0.5 && y0 <= height as f64) {
            continue;
        }
        let r0 = ((y0 - 0.5).ceil().max(0.0) as usize).min(height - 1);
        let r1 = ((y1 - 0.5).floor().max(0.0) as usize).min(height - 1);
        if r0 > r1 {
            continue;
        }
        for bin in &mut bins[r0 / BAND..=r1 / BAND] {
            bin.push(i as u32);
        }
    }
    let mut g = GBuffer {
        depth: vec![0.0; width * height],
        tri: vec![u32::MAX; width * height],
        bary: vec![[0.0; 2]; width * height],
    };
    let chunk = BAND * width;
    g.depth
        .par_chunks_mut(chunk)
        .zip(g.tri.par_chunks_mut(chunk))
        .zip(g.bary.par_chunks_mut(chunk))
        .zip(bins.par_iter())
        .enumerate()
        .for_each(|(band, (((depth, tri), bary), bin))| {
            let row0 = band * BAND;
            let rows = depth.len() / width;
            let mut zbuf = vec![f64::INFINITY; depth.len()];
            for &ti in bin {
                raster_one(&tris[ti as usize], ti, row0, rows, width, &mut zbuf, tri, bary);
            }
            for (d, z) in depth.iter_mut().zip(&zbuf) {
                if z.is_finite() {
                    *d = *z as f32;
                }
            }
        });
    g
}

#[allow(clippy::too_many_arguments)]
fn raster_one(
    t: &ScreenTri,
    ti: u32,
    row0: usize,
    rows: usize,
    width: usize,
    zbuf: &mut [f64],
    tri: &mut [u32],
    bary: &mut [[f32; 2]],
) {
    let [a, mut b, mut c] = t.p;
    let mut inv_z = t.inv_z;
    let mut area = edge(a, b, c);
    let mut swapped = false;
    if area < 0.0 {
        std::mem::swap(&mut b, &mut c);
        inv_z.swap(1, 2);
        area = -area;
        swapped = true;
    }
    if area.is_nan() || area <= 0.0 {
        return;
    }
    let xs = [a[0], b[0], c[0]];
    let ys = [a[1], b[1], c[1]];
    let fmin = |v: [f64; 3]| v[0].min(v[1]).min(v[2]);
    let fmax = |v: [f64; 3]| v[0].max(v[1]).max(v[2]);
    let c0 = (fmin(xs) - 0.5).ceil().max(0.0);
    let c1 = (fmax(xs) - 0.5).floor().min(width as f64 - 1.0);
    let r0 = (fmin(ys) - 0.5).ceil().max(row0 as f64);
    let r1 = (fmax(ys) - 0.5).floor().min((row0 + rows) as f64 - 1.0);
    if c0 > c1 || r0 > r1 {
        return;
    }
    let (tl0, tl1, tl2) = (top_left(b, c), top_left(c, a), top_left(a, b));
    let inside = |w: f64, tl: bool| w > 0.0 || (w == 0.0 && tl);
    for row in r0 as usize..=r1 as usize {
        let py = row as f64 + 0.5;
        for col in c0 as usize..=c1 as usize {
            let p = [col as f64 + 0.5, py];
            let (w0, w1, w2) = (edge(b, c, p), edge(c, a, p), edge(a, b, p));
            if !(inside(w0, tl0) && inside(w1, tl1) && inside(w2, tl2)) {
                continue;
            }
            let (l0, l1, l2) = (w0 / area, w1 / area, w2 / area);
            let s = l0 * inv_z[0] + l1 * inv_z[1] + l2 * inv_z[2];
            if s <= 0.0 {
                continue;
            }
            let z = 1.0 / s;
            let i = (row - row0) * width + col;
            if z < zbuf[i] {
                zbuf[i] = z;
                tri[i] = ti;
                let (q1, q2) = (l1 * inv_z[1] * z, l2 * inv_z[2] * z);
                bary[i] = if swapped { [q2 as f32, q1 as f32] } else { [q1 as f32, q2 as f32] };
            }
        }
    }
}

impl ScreenTri {
    /// Weights of the original face's corners at a pixel with screen-triangle weights (1 − b1 − b2, b1, b2).
    pub(crate) fn face_bary(&self, b: [f32; 2]) -> [f32; 3] {
        let w = [1.0 - b[0] - b[1], b[0], b[1]];
        let cb = &self.corner_bary;
        std::array::from_fn(|k| w[0] * cb[0][k] + w[1] * cb[1][k] + w[2] * cb[2][k])
    }
}
