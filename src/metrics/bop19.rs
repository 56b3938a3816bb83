//! The BOP Challenge 2019 pose errors MSSD and MSPD, and the thresholds of the BOP19 average recalls, as
//! the BOP toolkit's `pose_error.py` and `eval_bop19_pose.py` define them.

use crate::geometry::{Intrinsics, Pose};
use nalgebra::Vector3;

/// Steps a continuous symmetry is discretised into for MSSD, MSPD and VSD: ⌈π / 0.01⌉, the toolkit's
/// `max_sym_disc_step` of 0.01.
pub const BOP19_SYMMETRY_STEPS: usize = 315;

/// The VSD misalignment tolerance δ of every BOP dataset but ITODD's, mm.
pub const VSD_DELTA_MM: f64 = 15.0;

/// The image width the MSPD thresholds are given for; an image of width w scales MSPD by 640 / w.
pub const MSPD_REFERENCE_WIDTH: f64 = 640.0;

/// Ten values start, start + step, … as numpy's `arange` makes them (start + i·step), bit for bit.
fn arange10(start: f64, step: f64) -> [f64; 10] {
    std::array::from_fn(|i| start + i as f64 * step)
}

/// VSD's misalignment tolerances τ, fractions of the diameter: 0.05, 0.10, …, 0.50.
pub fn vsd_taus() -> [f64; 10] {
    arange10(0.05, 0.05)
}

/// The correctness thresholds of VSD (its value) and MSSD (fractions of the diameter): 0.05, …, 0.50.
pub fn fraction_thresholds() -> [f64; 10] {
    arange10(0.05, 0.05)
}

/// The correctness thresholds of MSPD, px at a 640-pixel-wide image: 5, 10, …, 50.
pub fn mspd_thresholds() -> [f64; 10] {
    arange10(5.0, 5.0)
}

/// The correctness thresholds of MSSD in mm of BOP'25's 6D detection score: 2, 4, …, 20.
pub fn mssd_mm_thresholds() -> [f64; 10] {
    arange10(2.0, 2.0)
}

/// The GT pose composed with a symmetry transformation: (R_g R_s, R_g t_s + t_g).
fn symmetric_gt(gt: &Pose, s: &Pose) -> Pose {
    Pose { r: gt.r * s.r, t: gt.r * s.t + gt.t }
}

/// MSSD in mm: the smallest, over the symmetric GT poses, of the largest vertex distance to the estimate.
///
/// `transforms` must hold the identity (as `symmetry_transforms` makes them); an empty list gives ∞.
pub fn mssd(pts: &[Vector3<f64>], est: &Pose, gt: &Pose, transforms: &[Pose]) -> f64 {
    let posed: Vec<_> = pts.iter().map(|p| est.apply(p)).collect();
    min_of_max(transforms, |s| {
        let g = symmetric_gt(gt, s);
        pts.iter().zip(&posed).map(move |(p, e)| (e - g.apply(p)).norm())
    })
}

/// MSPD in px: the smallest, over the symmetric GT poses, of the largest 2-D distance between projected
/// vertices.
pub fn mspd(pts: &[Vector3<f64>], est: &Pose, gt: &Pose, k: &Intrinsics, transforms: &[Pose]) -> f64 {
    let projected: Vec<_> = pts.iter().map(|p| k.project(&est.apply(p))).collect();
    min_of_max(transforms, |s| {
        let g = symmetric_gt(gt, s);
        pts.iter().zip(&projected).map(move |(p, e)| (e - k.project(&g.apply(p))).norm())
    })
}

/// The smallest over `transforms` of the largest of each one's distances; a transformation is left as soon
/// as one of its distances exceeds the smallest so far, which cannot change the result.
fn min_of_max<'a, I: Iterator<Item = f64>>(transforms: &'a [Pose], distances: impl Fn(&'a Pose) -> I) -> f64 {
    let mut best = f64::INFINITY;
    for s in transforms {
        let mut worst = 0.0f64;
        for d in distances(s) {
            worst = worst.max(d);
            if worst >= best {
                break;
            }
        }
        best = best.min(worst);
    }
    best
}

/// Whether the spheres of diameter `diameter` about the two translations overlap: the toolkit computes
/// MSSD only then and gives ∞ otherwise.
pub fn spheres_overlap(est: &Pose, gt: &Pose, diameter: f64) -> bool {
    (est.t - gt.t).norm() < diameter
}

/// Whether the image projections of the spheres of radius `radius` about the two translations overlap
/// (the toolkit's approximation): VSD is rendered only then and is 1 otherwise.
pub fn sphere_projections_overlap(est: &Pose, gt: &Pose, radius: f64) -> bool {
    let (a, b) = (est.t, gt.t);
    if a.z == 0.0 || b.z == 0.0 {
        return false;
    }
    let d = ((a.x / a.z - b.x / b.z).powi(2) + (a.y / a.z - b.y / b.z).powi(2)).sqrt();
    d < radius * (1.0 / a.z + 1.0 / b.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bop::ModelInfo;
    use crate::metrics::symmetry_transforms;
    use nalgebra::{Matrix3, Rotation3, Unit};

    fn box_points() -> Vec<Vector3<f64>> {
        let mut v = Vec::new();
        for x in [-30.0, 30.0] {
            for y in [-15.0, 15.0] {
                for z in [-10.0, 10.0] {
                    v.push(Vector3::new(x, y, z));
                }
            }
        }
        v
    }

    fn rot(axis: [f64; 3], deg: f64) -> Matrix3<f64> {
        *Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), deg.to_radians()).matrix()
    }

    #[test]
    fn thresholds_are_numpys_arange() {
        assert_eq!(fraction_thresholds()[2], 0.15000000000000002);
        assert_eq!(fraction_thresholds()[9], 0.5);
        assert_eq!(mspd_thresholds(), [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0]);
        assert_eq!(mssd_mm_thresholds(), [2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0]);
        assert_eq!(BOP19_SYMMETRY_STEPS, (std::f64::consts::PI / 0.01).ceil() as usize);
    }

    #[test]
    fn analytic_cases() {
        let pts = box_points();
        let id = [Pose::identity()];
        let gt = Pose { r: rot([0.0, 1.0, 0.0], 20.0), t: Vector3::new(10.0, -5.0, 600.0) };
        // A translation by d moves every vertex by |d|; its projection by fx·dx/z at depth z for dz = 0.
        let shifted = Pose { r: gt.r, t: gt.t + Vector3::new(3.0, 4.0, 0.0) };
        assert!((mssd(&pts, &shifted, &gt, &id) - 5.0).abs() < 1e-12);
        // A rotation by θ about the model's z axis moves the corner (30, 15, z) by 2·sin(θ/2)·|(30, 15)|.
        let turned = Pose { r: gt.r * rot([0.0, 0.0, 1.0], 10.0), t: gt.t };
        let expected = 2.0 * (5f64.to_radians()).sin() * (30f64.powi(2) + 15f64.powi(2)).sqrt();
        assert!((mssd(&pts, &turned, &gt, &id) - expected).abs() < 1e-9);
        // The box's 180° turn about z is a symmetry: with it, that pose has no error.
        let info: ModelInfo = serde_json::from_value(serde_json::json!({
            "diameter": 70.0, "min_x": -30.0, "min_y": -15.0, "min_z": -10.0,
            "size_x": 60.0, "size_y": 30.0, "size_z": 20.0,
            "symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]],
        }))
        .unwrap();
        let syms = symmetry_transforms(&info, BOP19_SYMMETRY_STEPS);
        let flipped = Pose { r: gt.r * rot([0.0, 0.0, 1.0], 180.0), t: gt.t };
        assert!(mssd(&pts, &flipped, &gt, &id) > 60.0);
        assert!(mssd(&pts, &flipped, &gt, &syms) < 1e-9);
        let k = Intrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0 };
        assert!(mspd(&pts, &flipped, &gt, &k, &syms) < 1e-9);
        // Far away, a sideways shift of dx projects to fx·dx/z for every vertex.
        let far = Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 1e6) };
        let far_shift = Pose { r: far.r, t: far.t + Vector3::new(1000.0, 0.0, 0.0) };
        assert!((mspd(&pts, &far_shift, &far, &k, &id) - 0.6).abs() < 1e-4);
    }

    #[test]
    fn overlap_checks() {
        let gt = Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 500.0) };
        let near = Pose { r: gt.r, t: Vector3::new(90.0, 0.0, 500.0) };
        assert!(spheres_overlap(&near, &gt, 100.0));
        assert!(!spheres_overlap(&near, &gt, 90.0));
        // Projections 0.18 apart against a sum of 2 · 50/500 = 0.2: they overlap; with radius 40, not.
        assert!(sphere_projections_overlap(&near, &gt, 50.0));
        assert!(!sphere_projections_overlap(&near, &gt, 40.0));
        let at_camera = Pose { r: gt.r, t: Vector3::zeros() };
        assert!(!sphere_projections_overlap(&at_camera, &gt, 1e9));
    }
}
