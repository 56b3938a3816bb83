//! Per-estimate pose errors, as the BOP toolkit's `pose_error.py` defines them.

use super::nearest::PointTree;
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use nalgebra::{Matrix3, Vector3};

/// A model's vertices (mm, f64) with a kd-tree over them for exact nearest-neighbour distances (ADD-S).
pub struct ModelPoints {
    points: Vec<Vector3<f64>>,
    tree: PointTree,
}

impl std::fmt::Debug for ModelPoints {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelPoints").field("len", &self.points.len()).finish_non_exhaustive()
    }
}

impl ModelPoints {
    /// Builds the point set and its kd-tree; `context` names the model in errors (no vertices, non-finite).
    pub fn new(vertices: &[[f32; 3]], context: &str) -> Result<Self> {
        if vertices.is_empty() {
            return Err(Error::data(context, "the model has no vertices"));
        }
        if let Some(v) = vertices.iter().find(|v| v.iter().any(|c| !c.is_finite())) {
            return Err(Error::data(context, format!("non-finite vertex {v:?}")));
        }
        let points: Vec<Vector3<f64>> =
            vertices.iter().map(|v| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64)).collect();
        let tree = PointTree::new(&points);
        Ok(ModelPoints { points, tree })
    }

    /// The vertices.
    pub fn points(&self) -> &[Vector3<f64>] {
        &self.points
    }

    /// The number of vertices.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are no vertices (never true for a constructed set).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// The five errors of one estimate against one ground-truth pose.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseErrors {
    /// ADD: mean distance between corresponding posed vertices, mm.
    pub add: f64,
    /// ADD-S (the toolkit's `adi`): mean distance from each GT-posed vertex to the nearest estimate-posed one, mm.
    pub adi: f64,
    /// Proj2D: mean 2-D distance between projected vertices, px.
    pub proj: f64,
    /// Rotation error, degrees.
    pub re: f64,
    /// Translation error, mm.
    pub te: f64,
}

/// ADD in mm: mean over vertices of ‖(R_e p + t_e) − (R_g p + t_g)‖.
pub fn add(pts: &ModelPoints, est: &Pose, gt: &Pose) -> f64 {
    let dr = est.r - gt.r;
    let dt = est.t - gt.t;
    pts.points.iter().map(|p| (dr * p + dt).norm()).sum::<f64>() / pts.len() as f64
}

/// The largest entry of |R_eᵀR_e − I| up to which R_e counts as orthonormal to float64 rounding.
const ORTHONORMAL_TO_ROUNDING: f64 = 1e-12;

/// ADD-S in mm: mean over GT-posed vertices of the distance to the nearest estimate-posed vertex.
///
/// For an orthonormal R_e the query R_eᵀ(R_g p + t_g − t_e) is made in the model frame, where the tree was
/// built once: a rigid motion keeps distances, so this equals the toolkit's query against a tree of the
/// posed estimate. Any other R_e (the results reader accepts |R_eᵀR_e − I| up to 1e-2) is searched with
/// the distances of the posed estimate, as the toolkit's, in the same tree.
pub fn adi(pts: &ModelPoints, est: &Pose, gt: &Pose) -> f64 {
    let sum = if est.orthonormality_error() <= ORTHONORMAL_TO_ROUNDING {
        let (m, c) = gt_to_est_model(est, gt);
        pts.tree.sum_nearest(&m, &c)
    } else {
        pts.tree.sum_nearest_mapped(&est.r, &gt.r, &(gt.t - est.t))
    };
    sum / pts.len() as f64
}

/// The map p ↦ R_eᵀ(R_g p + t_g − t_e) as (matrix, offset).
fn gt_to_est_model(est: &Pose, gt: &Pose) -> (Matrix3<f64>, Vector3<f64>) {
    let ret = est.r.transpose();
    (ret * gt.r, ret * (gt.t - est.t))
}

/// Proj2D in px: mean distance between the vertices projected with `k` under the two poses.
pub fn proj(pts: &ModelPoints, est: &Pose, gt: &Pose, k: &Intrinsics) -> f64 {
    pts.points.iter().map(|p| (k.project(&est.apply(p)) - k.project(&gt.apply(p))).norm()).sum::<f64>()
        / pts.len() as f64
}

/// Rotation error in degrees: arccos((tr(R_e R_g⁻¹) − 1) / 2), the cosine clipped to [−1, 1].
///
/// Like the toolkit, R_g is inverted numerically (not transposed), which matters at small angles.
pub fn re(r_est: &Matrix3<f64>, r_gt: &Matrix3<f64>) -> f64 {
    let inv = r_gt.try_inverse().unwrap_or_else(|| r_gt.transpose());
    let cos = (0.5 * ((r_est * inv).trace() - 1.0)).clamp(-1.0, 1.0);
    cos.acos().to_degrees()
}

/// Translation error in mm: ‖t_e − t_g‖.
pub fn te(t_est: &Vector3<f64>, t_gt: &Vector3<f64>) -> f64 {
    (t_est - t_gt).norm()
}

/// All five errors: ADD and Proj2D in one pass over the vertices, then ADD-S.
pub fn pose_errors(pts: &ModelPoints, est: &Pose, gt: &Pose, k: &Intrinsics) -> PoseErrors {
    let (mut add_sum, mut proj_sum) = (0.0, 0.0);
    for p in &pts.points {
        let xe = est.apply(p);
        let xg = gt.apply(p);
        add_sum += (xe - xg).norm();
        proj_sum += (k.project(&xe) - k.project(&xg)).norm();
    }
    let n = pts.len() as f64;
    PoseErrors {
        add: add_sum / n,
        adi: adi(pts, est, gt),
        proj: proj_sum / n,
        re: re(&est.r, &gt.r),
        te: te(&est.t, &gt.t),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                [rng.random_range(-50.0..50.0), rng.random_range(-30.0..30.0), rng.random_range(-20.0..20.0)]
            })
            .collect()
    }

    fn pose(angle: f64, axis: [f64; 3], t: [f64; 3]) -> Pose {
        let axis = nalgebra::Unit::new_normalize(Vector3::from(axis));
        Pose { r: *nalgebra::Rotation3::from_axis_angle(&axis, angle).matrix(), t: Vector3::from(t) }
    }

    /// The toolkit's `adi`: the nearest estimate-posed vertex of each GT-posed vertex, by brute force.
    fn toolkit_adi(pts: &ModelPoints, est: &Pose, gt: &Pose) -> f64 {
        let posed_est: Vec<_> = pts.points().iter().map(|p| est.r * p + est.t).collect();
        pts.points()
            .iter()
            .map(|p| {
                let g = gt.r * p + gt.t;
                posed_est.iter().map(|e| (e - g).norm()).fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / pts.len() as f64
    }

    #[test]
    fn adi_equals_brute_force_nearest_neighbour() {
        // Random points, and a regular grid whose many equal coordinates stress the kd-tree's splits.
        let mut grid = Vec::new();
        for i in 0..11 {
            for j in 0..6 {
                for k in 0..4 {
                    grid.push([i as f32 * 3.0 - 15.0, j as f32 * 3.0 - 7.5, k as f32 * 3.0 - 4.5]);
                }
            }
        }
        for verts in [cloud(500, 1), grid] {
            let pts = ModelPoints::new(&verts, "test").unwrap();
            let gt = pose(0.7, [1.0, 2.0, 0.5], [10.0, -20.0, 600.0]);
            let est = pose(0.75, [1.0, 2.1, 0.4], [14.0, -17.0, 590.0]);
            let brute = toolkit_adi(&pts, &est, &gt);
            let fast = adi(&pts, &est, &gt);
            assert!((fast - brute).abs() < 1e-9 * brute, "{fast} vs {brute}");
            assert_eq!(
                pose_errors(&pts, &est, &gt, &Intrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 }).adi,
                fast
            );
        }
    }

    #[test]
    fn adi_is_the_toolkits_for_an_accepted_rotation_that_is_not_orthonormal() {
        let round3 = |r: Matrix3<f64>| r.map(|v| (v * 1e3).round() / 1e3);
        let pts = ModelPoints::new(&cloud(2000, 3), "test").unwrap();
        let gt = pose(0.7, [1.0, 2.0, 0.5], [10.0, -20.0, 600.0]);
        for (angle, shift) in [(0.72, [3.0, 2.0, -4.0]), (0.9, [20.0, -30.0, 40.0]), (0.7, [0.0; 3])] {
            let exact = pose(angle, [1.0, 2.1, 0.4], [10.0 + shift[0], -20.0 + shift[1], 600.0 + shift[2]]);
            for r in [exact.r * 1.0049, round3(exact.r), round3(exact.r * 0.997)] {
                let est = Pose { r, t: exact.t };
                assert!(est.rotation_defect().is_none() && est.orthonormality_error() > 1e-6);
                let (got, want) = (adi(&pts, &est, &gt), toolkit_adi(&pts, &est, &gt));
                assert!((got - want).abs() <= 1e-9 * want, "angle {angle}: {got} vs toolkit {want}");
            }
        }
    }

    #[test]
    fn analytic_cases() {
        let pts = ModelPoints::new(&cloud(200, 2), "test").unwrap();
        let gt = pose(0.3, [0.0, 1.0, 0.0], [0.0, 0.0, 500.0]);
        // A pure translation offset d gives ADD = ADD-S bound = TE = |d| and RE = 0.
        let shifted = Pose { r: gt.r, t: gt.t + Vector3::new(3.0, 4.0, 0.0) };
        assert!((add(&pts, &shifted, &gt) - 5.0).abs() < 1e-12);
        assert!(adi(&pts, &shifted, &gt) <= 5.0 + 1e-12);
        assert!((te(&shifted.t, &gt.t) - 5.0).abs() < 1e-12);
        assert_eq!(re(&shifted.r, &gt.r), 0.0);
        // Identical poses: every error is zero.
        let k = Intrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0 };
        let e = pose_errors(&pts, &gt, &gt, &k);
        assert_eq!((e.add, e.adi, e.proj, e.re, e.te), (0.0, 0.0, 0.0, 0.0, 0.0));
        // A rotation of 10° about any axis gives RE = 10°.
        let rot = pose(10f64.to_radians(), [1.0, -1.0, 2.0], [0.0; 3]);
        let est = Pose { r: rot.r * gt.r, t: gt.t };
        assert!((re(&est.r, &gt.r) - 10.0).abs() < 1e-9);
        // Proj2D of a shift along x at depth z, for a point cloud near depth z: about fx·dx/z.
        let far = Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 1e6) };
        let far_shift = Pose { r: far.r, t: far.t + Vector3::new(1000.0, 0.0, 0.0) };
        assert!((proj(&pts, &far_shift, &far, &k) - 0.6).abs() < 1e-4);
    }

    #[test]
    fn empty_or_non_finite_models_are_errors() {
        assert!(ModelPoints::new(&[], "obj 3").unwrap_err().to_string().contains("obj 3"));
        assert!(ModelPoints::new(&[[0.0, f32::NAN, 0.0]], "obj 4").is_err());
    }
}
