//! Visible Surface Discrepancy (VSD), as the BOP toolkit's `pose_error.vsd` computes it for BOP19: depth
//! renders of the model at the two poses against the test depth image, visibility with missing depth taken
//! as visible, and the step cost at each misalignment tolerance.

use crate::geometry::{Intrinsics, Pose};
use crate::render::{render_depth, PreparedMesh, RenderTarget};
use image::{ImageBuffer, Luma};

/// The test image's depth, mm (0 where the sensor measured nothing).
pub type DepthMap = ImageBuffer<Luma<f32>, Vec<f32>>;

/// The depth render (camera z, mm) of a model at a pose, kept for the window of the image its projection
/// covers; 0 elsewhere.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDepth {
    x0: usize,
    y0: usize,
    width: usize,
    height: usize,
    depth: Vec<f32>,
}

/// Vertices closer to the camera than this (mm) make the render cover the whole image: clipping may put
/// their triangles' pixels outside the box of the projected vertices.
const WINDOW_MIN_Z: f64 = 1.0;

impl ModelDepth {
    /// Renders `mesh` at `pose` in an `image_width`×`image_height` image with intrinsics `k`, into the box of
    /// its projected vertices (a pixel is covered only where its centre lies in a projected triangle).
    pub fn render(
        mesh: &PreparedMesh,
        pose: &Pose,
        k: &Intrinsics,
        image_width: usize,
        image_height: usize,
    ) -> Self {
        let (x0, y0, x1, y1) = window(mesh, pose, k, image_width, image_height);
        if x0 >= x1 || y0 >= y1 {
            return ModelDepth { x0: 0, y0: 0, width: 0, height: 0, depth: Vec::new() };
        }
        let shifted = Intrinsics { cx: k.cx - x0 as f64, cy: k.cy - y0 as f64, ..*k };
        let target = RenderTarget { width: x1 - x0, height: y1 - y0, k: shifted };
        let frame = render_depth(&[(mesh, *pose, 1)], &target);
        ModelDepth { x0, y0, width: target.width, height: target.height, depth: frame.depth }
    }

    /// The depth at pixel (x, y) of the image, 0 outside the window.
    fn at(&self, x: usize, y: usize) -> f32 {
        if x < self.x0 || y < self.y0 || x >= self.x0 + self.width || y >= self.y0 + self.height {
            return 0.0;
        }
        self.depth[(y - self.y0) * self.width + (x - self.x0)]
    }

    /// Pixels with depth.
    pub fn covered(&self) -> usize {
        self.depth.iter().filter(|&&d| d > 0.0).count()
    }
}

/// The pixel window [x0, x1) × [y0, y1) that holds the projection, clamped to the image.
fn window(
    mesh: &PreparedMesh,
    pose: &Pose,
    k: &Intrinsics,
    w: usize,
    h: usize,
) -> (usize, usize, usize, usize) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for v in mesh.vertices() {
        let p = pose.apply(&nalgebra::Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64));
        if p.z < WINDOW_MIN_Z || !p.z.is_finite() {
            return (0, 0, w, h);
        }
        let q = k.project(&p);
        for a in 0..2 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    // Pixel i has its centre at i + 0.5; one pixel of margin on each side.
    let first = |v: f64, n: usize| ((v - 0.5).floor() - 1.0).clamp(0.0, n as f64) as usize;
    let end = |v: f64, n: usize| ((v - 0.5).ceil() + 2.0).clamp(0.0, n as f64) as usize;
    (first(lo[0], w), first(lo[1], h), end(hi[0], w), end(hi[1], h))
}

/// The distance from the camera centre of the point at depth `d` in pixel (x, y), as the toolkit's
/// `depth_im_to_dist_im_fast` computes it (from the pixel's corner, (x − cx)/fx, not its centre).
fn distance(x: usize, y: usize, d: f32, k: &Intrinsics) -> f64 {
    let (px, py) = ((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy);
    let d = d as f64;
    ((px * d).powi(2) + (py * d).powi(2) + d.powi(2)).sqrt()
}

/// VSD of an estimate at each tolerance of `taus` (fractions of `diameter`), given the depth renders at the
/// estimated and the GT pose and the test depth: 1 where neither pose leaves a visible pixel.
pub fn vsd(
    test: &DepthMap,
    k: &Intrinsics,
    est: &ModelDepth,
    gt: &ModelDepth,
    delta: f64,
    taus: &[f64],
    diameter: f64,
) -> Vec<f64> {
    let (w, h) = (test.width() as usize, test.height() as usize);
    let x0 = est.x0.min(gt.x0);
    let y0 = est.y0.min(gt.y0);
    let x1 = (est.x0 + est.width).max(gt.x0 + gt.width).min(w);
    let y1 = (est.y0 + est.height).max(gt.y0 + gt.height).min(h);
    let delta = delta as f32;
    let (mut union, mut inter) = (0usize, 0usize);
    let mut dists = Vec::new();
    for y in y0..y1 {
        for x in x0..x1 {
            let (de, dg) = (est.at(x, y), gt.at(x, y));
            if de <= 0.0 && dg <= 0.0 {
                continue;
            }
            let dist_test = distance(x, y, test.get_pixel(x as u32, y as u32)[0], k);
            let dist_gt = distance(x, y, dg, k);
            let dist_est = distance(x, y, de, k);
            // The toolkit's "bop19" visibility: the model is visible where it lies at most δ behind the test
            // surface, or where the test depth is missing; the estimate also where the GT is visible.
            let visible = |dist_model: f64| {
                dist_model > 0.0 && ((dist_model as f32 - dist_test as f32) <= delta || dist_test == 0.0)
            };
            let visib_gt = visible(dist_gt);
            let visib_est = visible(dist_est) || (visib_gt && dist_est > 0.0);
            if visib_gt || visib_est {
                union += 1;
            }
            if visib_gt && visib_est {
                inter += 1;
                dists.push((dist_gt - dist_est).abs() / diameter);
            }
        }
    }
    if union == 0 {
        return vec![1.0; taus.len()];
    }
    let complement = union - inter;
    taus.iter()
        .map(|&tau| {
            let costs = dists.iter().filter(|&&d| d >= tau).count();
            (costs + complement) as f64 / union as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use nalgebra::{Matrix3, Vector3};

    /// A square plate 100 mm wide in the model's z = 0 plane, facing the camera.
    fn plate() -> PreparedMesh {
        let vertices = vec![[-50.0, -50.0, 0.0], [50.0, -50.0, 0.0], [50.0, 50.0, 0.0], [-50.0, 50.0, 0.0]];
        PreparedMesh::new(&Mesh { vertices, faces: vec![[0, 1, 2], [0, 2, 3]], ..Mesh::default() }).unwrap()
    }

    fn at(z: f64, x: f64) -> Pose {
        Pose { r: Matrix3::identity(), t: Vector3::new(x, 0.0, z) }
    }

    #[test]
    fn a_window_render_equals_the_full_frame() {
        let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 80.3, cy: 60.7 };
        let mesh = plate();
        let pose = Pose {
            r: *nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 0.5).matrix(),
            t: Vector3::new(5.0, -3.0, 700.0),
        };
        let part = ModelDepth::render(&mesh, &pose, &k, 160, 120);
        let full = render_depth(&[(&mesh, pose, 1)], &RenderTarget { width: 160, height: 120, k });
        assert!(part.width < 160 && part.covered() > 100);
        for y in 0..120 {
            for x in 0..160 {
                assert_eq!(part.at(x, y), full.depth[y * 160 + x], "pixel ({x}, {y})");
            }
        }
        assert_eq!(part.covered(), full.depth.iter().filter(|&&d| d > 0.0).count());
    }

    #[test]
    fn analytic_cases() {
        let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 80.0, cy: 60.0 };
        let mesh = plate();
        let gt = at(1000.0, 0.0);
        let render = |p: &Pose| ModelDepth::render(&mesh, p, &k, 160, 120);
        let taus = [0.05, 0.1, 0.5];
        // The test depth is the GT render itself: the GT pose has no error.
        let g = render(&gt);
        let test = DepthMap::from_fn(160, 120, |x, y| Luma([g.at(x as usize, y as usize)]));
        assert_eq!(vsd(&test, &k, &g, &g, 15.0, &taus, 100.0), vec![0.0; 3]);
        // 20 mm nearer: the plate covers the GT's pixels and a rim around them where the test depth is
        // missing (visible). On the GT's pixels every distance is off by 20–20.2 mm, 0.2 of the diameter:
        // wrong at τ ≤ 0.1, right at 0.5, where only the rim counts.
        let nearer = render(&at(980.0, 0.0));
        let e = vsd(&test, &k, &nearer, &g, 15.0, &taus, 100.0);
        let rim = (nearer.covered() - g.covered()) as f64 / nearer.covered() as f64;
        assert!(rim > 0.0 && rim < 0.1);
        assert_eq!(e, vec![1.0, 1.0, rim]);
        // Shifted sideways by half its width: a third of the union is the overlap, correct at every τ.
        let half = render(&at(1000.0, 50.0));
        let e = vsd(&test, &k, &half, &g, 15.0, &taus, 100.0);
        assert!(e.iter().all(|&v| (v - 2.0 / 3.0).abs() < 0.02), "{e:?}");
        // Behind an occluder 100 mm in front of it that hides everything, with no missing depth: nothing
        // of either pose is visible, so VSD is 1.
        let wall = DepthMap::from_pixel(160, 120, Luma([900.0]));
        assert_eq!(vsd(&wall, &k, &g, &g, 15.0, &taus, 100.0), vec![1.0; 3]);
        // Missing depth counts as visible: on an empty depth map the GT pose is perfect.
        let empty = DepthMap::new(160, 120);
        assert_eq!(vsd(&empty, &k, &g, &g, 15.0, &taus, 100.0), vec![0.0; 3]);
    }
}
