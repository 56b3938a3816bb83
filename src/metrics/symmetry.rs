//! Symmetry transformations of `models_info.json`, and rotation/translation errors that respect them.

use super::pose_error::{re, te};
use crate::bop::ModelInfo;
use crate::geometry::Pose;
use nalgebra::{Rotation3, Unit, Vector3};

/// Steps a continuous symmetry is discretised into (1°), as in `symmetry_transforms`.
pub const CONTINUOUS_STEPS: usize = 360;

/// The object's symmetry transformations (model frame, mm), as the BOP toolkit's
/// `get_symmetry_transformations` builds them: the identity and each discrete symmetry, each composed with
/// every rotation k·360°/`continuous_steps` (k = 0 … steps−1) about each continuous axis through its offset.
///
/// Unlike the toolkit, k starts at 0, so the identity is always in the set.
pub fn symmetry_transforms(info: &ModelInfo, continuous_steps: usize) -> Vec<Pose> {
    let mut discrete = vec![Pose::identity()];
    discrete.extend(info.symmetries_discrete.iter().map(Pose::from_row_major_4x4));
    let mut continuous = Vec::new();
    for sym in &info.symmetries_continuous {
        let axis = Unit::new_normalize(Vector3::from(sym.axis));
        let offset = Vector3::from(sym.offset);
        let steps = continuous_steps.max(1);
        for k in 0..steps {
            let r =
                *Rotation3::from_axis_angle(&axis, k as f64 * std::f64::consts::TAU / steps as f64).matrix();
            continuous.push(Pose { r, t: offset - r * offset });
        }
    }
    if continuous.is_empty() {
        return discrete;
    }
    let mut out = Vec::with_capacity(discrete.len() * continuous.len());
    for d in &discrete {
        for c in &continuous {
            out.push(Pose { r: c.r * d.r, t: c.r * d.t + c.t });
        }
    }
    out
}

/// RE (degrees) and TE (mm) against the symmetric equivalent of `gt` that is closest in rotation:
/// the minimum of RE over the GT poses (R_g R_s, R_g t_s + t_g), and the TE of that same pose.
pub fn symmetric_re_te(est: &Pose, gt: &Pose, transforms: &[Pose]) -> (f64, f64) {
    let mut best = (re(&est.r, &gt.r), te(&est.t, &gt.t));
    for s in transforms {
        let r = gt.r * s.r;
        let e = re(&est.r, &r);
        if e < best.0 {
            best = (e, te(&est.t, &(gt.r * s.t + gt.t)));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bop::format::ContinuousSymmetry;
    use nalgebra::Matrix3;

    fn info(discrete: Vec<[f64; 16]>, continuous: Vec<ContinuousSymmetry>) -> ModelInfo {
        ModelInfo {
            diameter: 100.0,
            min_x: -1.0,
            min_y: -1.0,
            min_z: -1.0,
            size_x: 2.0,
            size_y: 2.0,
            size_z: 2.0,
            symmetries_discrete: discrete,
            symmetries_continuous: continuous,
        }
    }

    const FLIP_X: [f64; 16] =
        [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 5.0, 0.0, 0.0, 0.0, 1.0];

    #[test]
    fn discrete_symmetries_are_read_row_major_with_translation() {
        let t = symmetry_transforms(&info(vec![FLIP_X], vec![]), CONTINUOUS_STEPS);
        assert_eq!(t.len(), 2);
        assert_eq!(t[0], Pose::identity());
        assert_eq!(t[1].r, Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0));
        assert_eq!(t[1].t, Vector3::new(0.0, 0.0, 5.0));
        assert_eq!(symmetry_transforms(&info(vec![], vec![]), 10), vec![Pose::identity()]);
    }

    #[test]
    fn continuous_symmetries_are_discretised_and_combined() {
        let cont = ContinuousSymmetry { axis: [0.0, 0.0, 2.0], offset: [1.0, 0.0, 0.0] };
        let t = symmetry_transforms(&info(vec![FLIP_X], vec![cont]), 4);
        assert_eq!(t.len(), 8); // (identity + 1 discrete) × 4 rotations
                                // Every transformation keeps the axis point (1, 0, 0) of the continuous symmetry fixed...
        let axis_point = Vector3::new(1.0, 0.0, 0.0);
        for s in &t[..4] {
            assert!((s.apply(&axis_point) - axis_point).norm() < 1e-12);
        }
        // ...the second is a 90° turn about z through it, and the sixth composes it after the flip.
        let p = Vector3::new(2.0, 0.0, 0.0);
        assert!((t[1].apply(&p) - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
        let flipped = Pose { r: t[4].r, t: t[4].t }.apply(&Vector3::new(2.0, 1.0, 0.0));
        assert!((flipped - Vector3::new(2.0, -1.0, 5.0)).norm() < 1e-12);
        let turned = t[5].apply(&Vector3::new(2.0, 1.0, 0.0));
        assert!((turned - Vector3::new(2.0, 1.0, 5.0)).norm() < 1e-12);
        for s in &t {
            assert!((s.r.transpose() * s.r - Matrix3::identity()).norm() < 1e-12);
        }
    }

    #[test]
    fn symmetric_errors_pick_the_closest_equivalent_pose() {
        let gt = Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 500.0) };
        let flips = symmetry_transforms(&info(vec![FLIP_X], vec![]), CONTINUOUS_STEPS);
        // The estimate is the flipped pose, 2° further about x, and (because the flip moves the model by 5 mm
        // along z) shifted accordingly: with symmetry RE = 2° and TE = 0; without, RE = 178°.
        let r2 = *Rotation3::from_axis_angle(&Vector3::x_axis(), 2f64.to_radians()).matrix();
        let est = Pose { r: r2 * flips[1].r, t: gt.t + flips[1].t };
        let (re_sym, te_sym) = symmetric_re_te(&est, &gt, &flips);
        assert!((re_sym - 2.0).abs() < 1e-9, "{re_sym}");
        assert!(te_sym < 1e-12);
        assert!((re(&est.r, &gt.r) - 178.0).abs() < 1e-9);
    }
}
