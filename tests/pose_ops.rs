//! 6-D rotations, the initial translation from a box and the cascade pose update (which reaches any
//! rotation from R₀ = I, and whose GM gradient there descends towards large rotation errors).

use crate::support;
use support::{tensor, values, wrap};

use candle_core::Tensor;
use dprost::ops::loss::grid_matching;
use dprost::ops::pose::{initial_translation, update_pose};
use dprost::ops::rotation::{matrix_to_rot6d, rot6d_to_matrix};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Gram–Schmidt on the columns, written independently with nalgebra.
fn gram_schmidt(x: &[f64]) -> Matrix3<f64> {
    let e1 = Vector3::new(x[0], x[1], x[2]);
    let e2 = Vector3::new(x[3], x[4], x[5]);
    let r1 = e1.normalize();
    let r2 = (e2 - r1 * r1.dot(&e2)).normalize();
    Matrix3::from_columns(&[r1, r2, r1.cross(&r2)])
}

fn random_rotation(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
    let axis =
        Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    Rotation3::from_scaled_axis(axis * 2.5).into_inner()
}

fn row_major(m: &Matrix3<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

#[test]
fn rot6d_is_gram_schmidt_on_the_first_two_columns() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let x: Vec<f64> = (0..4 * 6).map(|_| rng.random_range(-2.0..2.0)).collect();
    let r = values(&rot6d_to_matrix(&tensor(x.clone(), &[4, 6])).unwrap());
    for (b, m) in r.chunks(9).enumerate() {
        let m = Matrix3::from_row_slice(m);
        let expected = gram_schmidt(&x[b * 6..b * 6 + 6]);
        assert!((m - expected).abs().max() < 1e-12, "sample {b}");
        assert!((m.transpose() * m - Matrix3::identity()).abs().max() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }
    let identity = rot6d_to_matrix(&tensor(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0], &[1, 6])).unwrap();
    assert_eq!(values(&identity), row_major(&Matrix3::identity()));
}

#[test]
fn matrix_to_rot6d_round_trips() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let rots: Vec<Matrix3<f64>> = (0..5).map(|_| random_rotation(&mut rng)).collect();
    let r = tensor(rots.iter().flat_map(row_major).collect(), &[5, 3, 3]);
    let six = matrix_to_rot6d(&r).unwrap();
    let sv = values(&six);
    for (b, m) in rots.iter().enumerate() {
        let expected = [m[(0, 0)], m[(1, 0)], m[(2, 0)], m[(0, 1)], m[(1, 1)], m[(2, 1)]];
        assert_eq!(&sv[b * 6..b * 6 + 6], &expected);
    }
    let back = values(&rot6d_to_matrix(&six).unwrap());
    let orig = values(&r);
    assert!(back.iter().zip(&orig).all(|(a, b)| (a - b).abs() < 1e-12));
}

#[test]
fn rot6d_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let x = tensor((0..3 * 6).map(|_| rng.random_range(-2.0..2.0)).collect(), &[3, 6]);
    let w = tensor((0..27).map(|_| rng.random_range(-1.0..1.0)).collect(), &[3, 3, 3]);
    let f = |x: &Tensor| rot6d_to_matrix(x).map_err(wrap)?.mul(&w);
    support::assert_gradient(&f, &x, 1e-6, 1e-6, 1e-9);
}

/// LM intrinsics.
const LM_K: [f64; 9] = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0];

#[test]
fn initial_translation_centres_the_unit_sphere_in_the_box() {
    // An ordinary box, one running off the left/top of the image and one off the right/bottom.
    let boxes = [[200.0, 150.0, 80.0, 60.0], [-40.0, -25.0, 90.0, 120.0], [600.0, 430.0, 100.0, 100.0]];
    let b = boxes.len();
    let k = tensor(LM_K.repeat(b), &[b, 3, 3]);
    let t = values(&initial_translation(&tensor(boxes.concat(), &[b, 4]), &k).unwrap());
    let (fx, fy, px, py) = (LM_K[0], LM_K[4], LM_K[2], LM_K[5]);
    for (i, [x, y, w, h]) in boxes.iter().enumerate() {
        let (tx, ty, tz) = (t[3 * i], t[3 * i + 1], t[3 * i + 2]);
        assert!(tx.is_finite() && ty.is_finite() && tz.is_finite());
        assert!((tz - (fx / w + fy / h)).abs() < 1e-9, "Eq. 10 with d = 2");
        // The centre projects to the box centre.
        assert!((fx * tx / tz + px - (x + w / 2.0)).abs() < 1e-9);
        assert!((fy * ty / tz + py - (y + h / 2.0)).abs() < 1e-9);
    }
    // For a square box and fx = fy the unit sphere's (pinhole) diameter 2f/t_z equals the box side.
    let k = tensor(vec![500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0], &[1, 3, 3]);
    let t = values(&initial_translation(&tensor(vec![100.0, 100.0, 64.0, 64.0], &[1, 4]), &k).unwrap());
    assert!((2.0 * 500.0 / t[2] - 64.0).abs() < 1e-9);
}

fn pose_batch(rng: &mut ChaCha8Rng, b: usize) -> (Vec<Matrix3<f64>>, Vec<Vector3<f64>>) {
    let r = (0..b).map(|_| random_rotation(rng)).collect();
    let t = (0..b)
        .map(|_| {
            Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(5.0..15.0),
            )
        })
        .collect();
    (r, t)
}

fn crop_k(b: usize) -> Tensor {
    let k: Vec<f64> =
        (0..b).flat_map(|i| [900.0 + 50.0 * i as f64, 0.0, 60.0, 0.0, 880.0, 70.0, 0.0, 0.0, 1.0]).collect();
    tensor(k, &[b, 3, 3])
}

#[test]
fn identity_network_output_is_the_identity_update() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let (rs, ts) = pose_batch(&mut rng, 3);
    let r = tensor(rs.iter().flat_map(row_major).collect(), &[3, 3, 3]);
    let t = tensor(ts.iter().flat_map(|t| t.as_slice().to_vec()).collect(), &[3, 3]);
    let rot6 = tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0].repeat(3), &[3, 6]);
    let trans = tensor([0.0, 0.0, 1.0].repeat(3), &[3, 3]);
    let (r1, t1) = update_pose(&r, &t, &rot6, &trans, &crop_k(3), 128).unwrap();
    assert!(values(&r1).iter().zip(values(&r)).all(|(a, b)| (a - b).abs() < 1e-15));
    assert!(values(&t1).iter().zip(values(&t)).all(|(a, b)| (a - b).abs() < 1e-12));
}

#[test]
fn update_from_r0_reaches_any_rotation_and_its_gm_gradient_descends_towards_it() {
    let axis = nalgebra::Unit::new_normalize(Vector3::new(-0.3, 0.8, 0.5));
    let r0 = tensor(row_major(&Matrix3::identity()), &[1, 3, 3]);
    let t = tensor(vec![0.1, 0.2, 8.0], &[1, 3]);
    let trans = tensor(vec![0.0, 0.0, 1.0], &[1, 3]);
    let k = tensor(vec![44.0, 0.0, 6.0, 0.0, 44.0, 6.0, 0.0, 0.0, 1.0], &[1, 3, 3]);
    let d = dprost::ops::grid::rays(&k, 12).unwrap();
    for deg in [90.0, 150.0, 180.0] {
        let r_gt = Rotation3::from_axis_angle(&axis, f64::to_radians(deg)).into_inner();
        let rt_gt = tensor(row_major(&r_gt), &[1, 3, 3]);
        // The head's output for the GT is its first two columns; from R₀ = I the update lands on it.
        let (r1, _) = update_pose(&r0, &t, &matrix_to_rot6d(&rt_gt).unwrap(), &trans, &k, 12).unwrap();
        assert!(values(&r1).iter().zip(row_major(&r_gt)).all(|(a, b)| (a - b).abs() < 1e-12), "{deg}°");
        if deg == 180.0 {
            continue; // A critical point of any distance to the GT: no descent direction to test.
        }
        // From the new head's identity output, a small step against ∂GM/∂(6-D) lowers the rotation error.
        let gm = |x: &Tensor| -> candle_core::Result<Tensor> {
            let (r, t1) = update_pose(&r0, &t, x, &trans, &k, 12).map_err(wrap)?;
            grid_matching(&d, &r, &t1, &rt_gt, &t, 16).map_err(wrap)
        };
        let x0 = vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let g = values(&support::autograd(&gm, &tensor(x0.clone(), &[1, 6])));
        let norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(norm > 1e-3, "{deg}°: gradient {g:?}");
        let x1: Vec<f64> = x0.iter().zip(&g).map(|(x, gi)| x - 0.02 * gi / norm).collect();
        let (r_step, _) = update_pose(&r0, &t, &tensor(x1, &[1, 6]), &trans, &k, 12).unwrap();
        let after = dprost::metrics::re(&Matrix3::from_row_slice(&values(&r_step)), &r_gt);
        assert!(after < deg - 0.2, "{deg}°: RE after the step {after}°");
    }
}

#[test]
fn update_moves_the_projected_centre_by_v_pixels_and_scales_depth() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let b = 3;
    let (rs, ts) = pose_batch(&mut rng, b);
    let r = tensor(rs.iter().flat_map(row_major).collect(), &[b, 3, 3]);
    let t = tensor(ts.iter().flat_map(|t| t.as_slice().to_vec()).collect(), &[b, 3]);
    let six: Vec<f64> = (0..b * 6).map(|_| rng.random_range(-1.0..1.0)).collect();
    let o: Vec<f64> =
        (0..b).flat_map(|_| [rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), 1.2]).collect();
    let k = crop_k(b);
    let size = 128;
    let (r1, t1) =
        update_pose(&r, &t, &tensor(six.clone(), &[b, 6]), &tensor(o.clone(), &[b, 3]), &k, size).unwrap();
    let (r1, t1, kv) = (values(&r1), values(&t1), values(&k));
    for i in 0..b {
        let delta = gram_schmidt(&six[6 * i..6 * i + 6]);
        let expected = delta * rs[i];
        assert!((Matrix3::from_row_slice(&r1[9 * i..9 * i + 9]) - expected).abs().max() < 1e-12);
        let (fx, cx, fy, cy) = (kv[9 * i], kv[9 * i + 2], kv[9 * i + 4], kv[9 * i + 5]);
        let project = |t: &[f64]| (fx * t[0] / t[2] + cx, fy * t[1] / t[2] + cy);
        let before = project(ts[i].as_slice());
        let after = project(&t1[3 * i..3 * i + 3]);
        let (vx, vy) = (size as f64 * o[3 * i], size as f64 * o[3 * i + 1]);
        assert!((after.0 - before.0 - vx).abs() < 1e-9 && (after.1 - before.1 - vy).abs() < 1e-9);
        assert!((t1[3 * i + 2] - 1.2 * ts[i].z).abs() < 1e-12);
    }
}

#[test]
fn update_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let b = 2;
    let (rs, ts) = pose_batch(&mut rng, b);
    let r = tensor(rs.iter().flat_map(row_major).collect(), &[b, 3, 3]);
    let t = tensor(ts.iter().flat_map(|t| t.as_slice().to_vec()).collect(), &[b, 3]);
    let rot6 = tensor((0..b * 6).map(|_| rng.random_range(-1.0..1.0)).collect(), &[b, 6]);
    let trans = tensor((0..b).flat_map(|_| [0.05, -0.03, 0.9]).collect(), &[b, 3]);
    let k = crop_k(b);
    let f = |x: &Tensor| {
        let (r1, t1) = update_pose(&r, x, &rot6, &trans, &k, 64).map_err(wrap)?;
        r1.sum_all()?.broadcast_add(&t1)
    };
    support::assert_gradient(&f, &t, 1e-6, 1e-6, 1e-9);
    let g = |x: &Tensor| {
        let (r1, t1) = update_pose(&r, &t, &rot6, x, &k, 64).map_err(wrap)?;
        r1.sum_all()?.broadcast_add(&t1)
    };
    support::assert_gradient(&g, &trans, 1e-6, 1e-6, 1e-9);
}

#[test]
fn wrong_shapes_are_clear_errors() {
    let err = support::error_of(rot6d_to_matrix(&tensor(vec![0.0; 5], &[1, 5])).unwrap_err(), "argument");
    assert!(err.contains("rot6d_to_matrix") && err.contains("[B,6]"), "{err}");
    let err =
        initial_translation(&tensor(vec![0.0; 4], &[1, 4]), &tensor(vec![0.0; 18], &[2, 3, 3])).unwrap_err();
    assert!(err.to_string().contains("initial_translation: k"), "{err}");
}
