//! GM, GD and PM losses: values against closed forms and independent sums, the fused GM against its plain-op
//! twin, gradients by finite differences, and the GM gradient at large rotation errors.

use crate::support;
use support::{tensor, values, wrap};

use candle_core::{DType, Tensor};
use dprost::ops::grid::{object_grid, rays};
use dprost::ops::loss::{grid_distance, grid_matching, grid_matching_slow, point_matching};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_rotation(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
    let axis =
        Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    Rotation3::from_scaled_axis(axis * 2.0).into_inner()
}

fn row_major(m: &Matrix3<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

fn k_crop(b: usize) -> Tensor {
    tensor([600.0, 0.0, 12.0, 0.0, 610.0, 9.0, 0.0, 0.0, 1.0].repeat(b), &[b, 3, 3])
}

#[test]
fn gm_of_equal_distance_translations_is_their_offset() {
    // Same R and ‖t‖ = ‖t̄‖: G − Ḡ = Rᵀ(t̄ − t) at every point, so GM = ‖t − t̄‖.
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    let rot = random_rotation(&mut rng);
    let t_gt = Vector3::new(0.3, -0.2, 8.0);
    let t = Rotation3::from_scaled_axis(Vector3::new(0.01, -0.02, 0.0)) * t_gt;
    let r = tensor(row_major(&rot), &[1, 3, 3]);
    let d = rays(&k_crop(1), 8).unwrap();
    let (t, t_gt) = (tensor(t.as_slice().to_vec(), &[1, 3]), tensor(t_gt.as_slice().to_vec(), &[1, 3]));
    let offset = values(&(&t - &t_gt).unwrap().sqr().unwrap().sum_all().unwrap().sqrt().unwrap())[0];
    for gm in [grid_matching, grid_matching_slow] {
        let value = values(&gm(&d, &r, &t, &r, &t_gt, 16).unwrap());
        assert!((value[0] - offset).abs() < 1e-9, "{} vs {offset}", value[0]);
        let same = values(&gm(&d, &r, &t_gt, &r, &t_gt, 16).unwrap());
        assert!(same[0] < 2e-6, "zero distance gives ~√ε");
    }
    let gd = values(&grid_distance(&t, &tensor(vec![0.0, 0.0, 5.0], &[1, 3])).unwrap());
    let norm = values(&t.sqr().unwrap().sum_all().unwrap().sqrt().unwrap())[0];
    assert!((gd[0] - (norm - 5.0).abs()).abs() < 1e-9);
}

#[test]
fn gm_equals_an_explicit_mean_of_distances() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (b, size, n_z) = (2, 5, 7);
    let (r, t, r_gt, t_gt) = random_poses(&mut rng, b);
    let d = rays(&k_crop(b), size).unwrap();
    let a = values(&object_grid(&d, &r, &t, n_z).unwrap());
    let c = values(&object_grid(&d, &r_gt, &t_gt, n_z).unwrap());
    let per = size * size * n_z;
    for gm in [grid_matching, grid_matching_slow] {
        let value = values(&gm(&d, &r, &t, &r_gt, &t_gt, n_z).unwrap());
        for (s, &value) in value.iter().enumerate() {
            let mut sum = 0.0;
            for p in 0..per {
                let o = (s * per + p) * 3;
                sum +=
                    ((a[o] - c[o]).powi(2) + (a[o + 1] - c[o + 1]).powi(2) + (a[o + 2] - c[o + 2]).powi(2))
                        .sqrt();
            }
            assert!((value - sum / per as f64).abs() < 1e-9);
        }
    }
}

#[test]
fn fused_and_slow_gm_agree_in_f32_and_f64() {
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    let (r, t, r_gt, t_gt) = random_poses(&mut rng, 3);
    let d = rays(&k_crop(3), 6).unwrap();
    let w = tensor(vec![0.5, -1.0, 2.0], &[3]);
    for dtype in [DType::F64, DType::F32] {
        let to = |x: &Tensor| x.to_dtype(dtype).unwrap();
        let (d, r, t, r_gt, t_gt, w) = (to(&d), to(&r), to(&t), to(&r_gt), to(&t_gt), to(&w));
        let fused = values(&grid_matching(&d, &r, &t, &r_gt, &t_gt, 4).unwrap());
        let slow = values(&grid_matching_slow(&d, &r, &t, &r_gt, &t_gt, 4).unwrap());
        assert!(fused.iter().zip(&slow).all(|(x, y)| (x - y).abs() < 1e-6));
        let grad =
            |f: Gm| values(&support::autograd(&|x| f(&d, &r, x, &r_gt, &t_gt, 4).map_err(wrap)?.mul(&w), &t));
        let (gf, gs) = (grad(grid_matching), grad(grid_matching_slow));
        assert!(gf.iter().zip(&gs).all(|(x, y)| (x - y).abs() < 1e-6), "{dtype:?} gradients differ");
    }
}

/// The signature of [`grid_matching`] and its twin.
type Gm = fn(&Tensor, &Tensor, &Tensor, &Tensor, &Tensor, usize) -> dprost::Result<Tensor>;

#[test]
fn pm_equals_an_explicit_mean_of_vertex_distances() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let b = 2;
    let pts: Vec<Vector3<f64>> = (0..10)
        .map(|_| Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.5))
        .collect();
    let poses: Vec<_> = (0..2 * b)
        .map(|_| {
            (
                random_rotation(&mut rng),
                Vector3::new(rng.random_range(-1.0..1.0), 0.2, rng.random_range(5.0..9.0)),
            )
        })
        .collect();
    let rt = |range: std::ops::Range<usize>| {
        let r = tensor(poses[range.clone()].iter().flat_map(|(r, _)| row_major(r)).collect(), &[b, 3, 3]);
        let t = tensor(poses[range].iter().flat_map(|(_, t)| t.as_slice().to_vec()).collect(), &[b, 3]);
        (r, t)
    };
    let ((r, t), (r_gt, t_gt)) = (rt(0..b), rt(b..2 * b));
    let p = tensor(pts.iter().flat_map(|p| p.as_slice().to_vec()).collect(), &[10, 3]);
    let shared = values(&point_matching(&p, &r, &t, &r_gt, &t_gt).unwrap());
    let batched =
        point_matching(&p.unsqueeze(0).unwrap().repeat((b, 1, 1)).unwrap(), &r, &t, &r_gt, &t_gt).unwrap();
    assert_eq!(shared, values(&batched));
    for s in 0..b {
        let ((ra, ta), (rb, tb)) = (poses[s], poses[b + s]);
        let expected = pts.iter().map(|p| ((ra * p + ta) - (rb * p + tb)).norm()).sum::<f64>() / 10.0;
        assert!((shared[s] - expected).abs() < 1e-9);
    }
}

#[test]
fn loss_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let b = 2;
    let d = rays(&k_crop(b), 3).unwrap();
    let rot: Vec<f64> = (0..b).flat_map(|_| row_major(&random_rotation(&mut rng))).collect();
    let r = tensor(rot, &[b, 3, 3]);
    let r_gt = tensor((0..b).flat_map(|_| row_major(&random_rotation(&mut rng))).collect(), &[b, 3, 3]);
    let t = tensor(vec![0.1, -0.2, 7.0, -0.3, 0.1, 9.0], &[b, 3]);
    let t_gt = tensor(vec![0.0, -0.1, 7.5, -0.2, 0.3, 8.0], &[b, 3]);
    let gm_r = |x: &Tensor| grid_matching(&d, x, &t, &r_gt, &t_gt, 4).map_err(wrap);
    support::assert_gradient(&gm_r, &r, 1e-6, 1e-6, 1e-9);
    let gm_t = |x: &Tensor| grid_matching(&d, &r, x, &r_gt, &t_gt, 4).map_err(wrap);
    support::assert_gradient(&gm_t, &t, 1e-6, 1e-6, 1e-9);
    let slow_r = |x: &Tensor| grid_matching_slow(&d, x, &t, &r_gt, &t_gt, 4).map_err(wrap);
    support::assert_gradient(&slow_r, &r, 1e-6, 1e-6, 1e-9);
    let gd = |x: &Tensor| grid_distance(x, &t_gt).map_err(wrap);
    support::assert_gradient(&gd, &t, 1e-6, 1e-6, 1e-9);
    let p = tensor((0..8 * 3).map(|_| rng.random_range(-1.0..1.0)).collect(), &[8, 3]);
    let pm_r = |x: &Tensor| point_matching(&p, x, &t, &r_gt, &t_gt).map_err(wrap);
    support::assert_gradient(&pm_r, &r, 1e-6, 1e-6, 1e-9);
    let pm_t = |x: &Tensor| point_matching(&p, &r, x, &r_gt, &t_gt).map_err(wrap);
    support::assert_gradient(&pm_t, &t, 1e-6, 1e-6, 1e-9);
}

#[test]
fn gm_at_the_gt_pose_has_a_finite_gradient() {
    let d = rays(&k_crop(1), 4).unwrap();
    let r = tensor(row_major(&Matrix3::identity()), &[1, 3, 3]);
    let t = tensor(vec![0.0, 0.0, 6.0], &[1, 3]);
    for gm in [grid_matching, grid_matching_slow] {
        let grad = support::autograd(&|x| gm(&d, &r, x, &r, &t, 8).map_err(wrap), &t);
        assert!(values(&grad).iter().all(|v| v.is_finite()));
    }
}

#[test]
fn mismatched_shapes_are_clear_errors() {
    let d = rays(&k_crop(1), 2).unwrap();
    let r = tensor(row_major(&Matrix3::identity()), &[1, 3, 3]);
    let t = tensor(vec![0.0, 0.0, 6.0], &[1, 3]);
    let err = grid_matching(&d, &r, &t, &r, &tensor(vec![0.0; 6], &[2, 3]), 4).unwrap_err();
    support::assert_argument_error(&err, "t_gt", "[B,3]");
    let err = grid_distance(&tensor(vec![0.0; 3], &[1, 3]), &tensor(vec![0.0; 6], &[2, 3])).unwrap_err();
    support::assert_argument_error(&err, "t_gt", "[B,3]");
}

/// Random predicted and GT poses for `b` samples: (r, t, r_gt, t_gt), f64.
fn random_poses(rng: &mut ChaCha8Rng, b: usize) -> (Tensor, Tensor, Tensor, Tensor) {
    let rot = |rng: &mut ChaCha8Rng| {
        tensor((0..b).flat_map(|_| row_major(&random_rotation(rng))).collect(), &[b, 3, 3])
    };
    let tr = |rng: &mut ChaCha8Rng| {
        tensor(
            (0..b)
                .flat_map(|_| {
                    [rng.random_range(-0.4..0.4), rng.random_range(-0.4..0.4), rng.random_range(5.0..9.0)]
                })
                .collect(),
            &[b, 3],
        )
    };
    let (r, t) = (rot(rng), tr(rng));
    let (r_gt, t_gt) = (rot(rng), tr(rng));
    (r, t, r_gt, t_gt)
}

#[test]
fn fused_gm_equals_the_grid_based_twin_in_value_and_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let b = 3;
    let (r, t, r_gt, t_gt) = random_poses(&mut rng, b);
    let k = tensor(
        vec![
            600.0, 0.0, 12.0, 0.0, 610.0, 9.0, 0.0, 0.0, 1.0, 300.0, 1.5, -40.0, 0.0, 290.0, 70.0, 0.0, 0.0,
            1.0, 800.0, 0.0, 4.0, 0.0, 790.0, 3.0, 0.0, 0.0, 1.0,
        ],
        &[b, 3, 3],
    );
    let (size, n_z) = (6, 8);
    let d = rays(&k, size).unwrap();
    let w = tensor(vec![0.7, -1.3, 2.1], &[b]);
    let by_grid = |r: &Tensor, t: &Tensor| -> candle_core::Result<Tensor> {
        grid_matching_slow(&d, r, t, &r_gt, &t_gt, n_z).map_err(wrap)?.mul(&w)
    };
    let by_pose = |r: &Tensor, t: &Tensor| -> candle_core::Result<Tensor> {
        grid_matching(&d, r, t, &r_gt, &t_gt, n_z).map_err(wrap)?.mul(&w)
    };
    let gm = grid_matching(&d, &r, &t, &r_gt, &t_gt, n_z).unwrap();
    assert_eq!(gm.dims(), &[b]);
    let expected = values(&grid_matching_slow(&d, &r, &t, &r_gt, &t_gt, n_z).unwrap());
    let gm = values(&gm);
    assert!(gm.iter().all(|&v| v > 0.1), "poses far enough apart: {gm:?}");
    assert!(max_abs_diff(&gm, &expected) < 1e-10, "{gm:?} vs {expected:?}");
    for wrt in ["r", "t"] {
        let grad = |f: &dyn Fn(&Tensor, &Tensor) -> candle_core::Result<Tensor>| {
            let x = if wrt == "r" { &r } else { &t };
            values(&support::autograd(&|x| if wrt == "r" { f(x, &t) } else { f(&r, x) }, x))
        };
        let (gp, gg) = (grad(&by_pose), grad(&by_grid));
        assert!(gg.iter().any(|&g| g.abs() > 1e-3));
        assert!(max_abs_diff(&gp, &gg) < 1e-10, "gradient w.r.t. {wrt}: {gp:?} vs {gg:?}");
    }
}

#[test]
fn gm_from_pose_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let b = 2;
    let (r, t, r_gt, t_gt) = random_poses(&mut rng, b);
    let d = rays(&k_crop(b), 4).unwrap();
    let w = tensor(vec![1.5, -0.5], &[b]);
    let wrt_r = |x: &Tensor| grid_matching(&d, x, &t, &r_gt, &t_gt, 5).map_err(wrap)?.mul(&w);
    support::assert_gradient(&wrt_r, &r, 1e-6, 1e-6, 1e-9);
    let wrt_t = |x: &Tensor| grid_matching(&d, &r, x, &r_gt, &t_gt, 5).map_err(wrap)?.mul(&w);
    support::assert_gradient(&wrt_t, &t, 1e-6, 1e-6, 1e-9);
    // The GT pose is detached.
    let wrt_gt = support::autograd(&|x| grid_matching(&d, &r, &t, &r_gt, x, 5).map_err(wrap), &t_gt);
    assert!(values(&wrt_gt).iter().all(|&g| g == 0.0));
}

#[test]
fn gm_from_pose_in_f32_matches_f64() {
    let mut rng = ChaCha8Rng::seed_from_u64(27);
    let b = 2;
    let (r, t, r_gt, t_gt) = random_poses(&mut rng, b);
    let d = rays(&k_crop(b), 8).unwrap();
    let to32 = |x: &Tensor| x.to_dtype(DType::F32).unwrap();
    let f64_gm = grid_matching(&d, &r, &t, &r_gt, &t_gt, 16).unwrap();
    let f32_gm = grid_matching(&to32(&d), &to32(&r), &to32(&t), &to32(&r_gt), &to32(&t_gt), 16).unwrap();
    assert_eq!(f32_gm.dtype(), DType::F32);
    assert!(max_abs_diff(&values(&f64_gm), &values(&f32_gm)) < 1e-5);
    let grad = |x: &Tensor, dtype: DType| {
        let (d, r_gt, t_gt) =
            (d.to_dtype(dtype).unwrap(), r_gt.to_dtype(dtype).unwrap(), t_gt.to_dtype(dtype).unwrap());
        let x = x.to_dtype(dtype).unwrap();
        let t = t.to_dtype(dtype).unwrap();
        values(&support::autograd(&|x| grid_matching(&d, x, &t, &r_gt, &t_gt, 16).map_err(wrap), &x))
    };
    let (g64, g32) = (grad(&r, DType::F64), grad(&r, DType::F32));
    let scale = g64.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(max_abs_diff(&g64, &g32) < 1e-5 * scale.max(1.0), "{g64:?} vs {g32:?}");
}

/// GM of a rotation error of `deg` degrees about `axis` (applied on the left, as the update does) from the
/// GT, at the GT translation, on rays of a 12-px crop that the unit sphere at depth 8 fills as in training:
/// (GM by the fused op, its gradient with respect to R, the predicted R, the GT R).
fn gm_at_rotation_error(axis: Vector3<f64>, deg: f64) -> (f64, Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let r_gt = Rotation3::from_scaled_axis(Vector3::new(0.3, -1.1, 0.6)).into_inner();
    let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians()).into_inner()
        * r_gt;
    let t = tensor(vec![0.2, -0.1, 8.0], &[1, 3]);
    let d = rays(&tensor(vec![44.0, 0.0, 6.0, 0.0, 44.0, 6.0, 0.0, 0.0, 1.0], &[1, 3, 3]), 12).unwrap();
    let (rt, rt_gt) = (tensor(row_major(&r), &[1, 3, 3]), tensor(row_major(&r_gt), &[1, 3, 3]));
    let f = |x: &Tensor| grid_matching(&d, x, &t, &rt_gt, &t, 16).map_err(wrap);
    let g = values(&support::autograd(&f, &rt));
    (values(&f(&rt).unwrap())[0], Matrix3::from_row_slice(&g), r, r_gt)
}

#[test]
fn gm_gradient_at_large_rotation_errors_points_back_to_the_gt() {
    let axis = Vector3::new(0.2, 0.9, -0.4).normalize();
    let skew = |w: Vector3<f64>| w.cross_matrix();
    let mut slopes = Vec::new();
    for deg in [30.0, 90.0, 150.0, 175.0] {
        let (_, g, r, r_gt) = gm_at_rotation_error(axis, deg);
        // dGM/dθ along the error's own axis, by the chain rule and by central differences of GM(θ).
        let slope = (g.component_mul(&(skew(axis) * r))).sum().to_radians();
        let h = 0.01;
        let fd = (gm_at_rotation_error(axis, deg + h).0 - gm_at_rotation_error(axis, deg - h).0) / (2.0 * h);
        assert!((slope - fd).abs() < 1e-6 + 1e-4 * fd.abs(), "{deg}°: dGM/dθ {slope} vs {fd}");
        assert!(slope > 0.0, "{deg}°: GM must grow with the error (slope {slope})");
        // A small step against the gradient on SO(3) (ω_k = ⟨∂GM/∂R, [e_k]×R⟩) brings R closer to the GT.
        let omega = Vector3::from_fn(|k, _| g.component_mul(&(skew(Vector3::ith(k, 1.0)) * r)).sum());
        let step = Rotation3::from_scaled_axis(-omega.normalize() * 1f64.to_radians()).into_inner();
        let after = dprost::metrics::re(&(step * r), &r_gt);
        assert!(after < deg - 0.5, "{deg}°: a 1° descent step leaves RE at {after}°");
        slopes.push(slope);
    }
    // GM ≈ 2·sin(θ/2)·E‖q⊥‖ over the grid's points q, so its slope fades as cos(θ/2) towards 180°.
    assert!(slopes[3] < 0.2 * slopes[0], "slopes {slopes:?}");
}

#[test]
fn gm_rejects_bad_shapes() {
    let mut rng = ChaCha8Rng::seed_from_u64(28);
    let (r, t, r_gt, t_gt) = random_poses(&mut rng, 2);
    let d = rays(&k_crop(2), 3).unwrap();
    let err = grid_matching(&d, &r.narrow(0, 0, 1).unwrap(), &t, &r_gt, &t_gt, 4).unwrap_err();
    support::assert_argument_error(&err, "grid_matching: r", "[B,3,3]");
    let err = grid_matching(&d, &r, &t, &r_gt, &t_gt.narrow(1, 0, 2).unwrap(), 4).unwrap_err();
    support::assert_argument_error(&err, "t_gt", "[B,3]");
    let err = grid_matching(&d.flatten_from(1).unwrap(), &r, &t, &r_gt, &t_gt, 4).unwrap_err();
    support::assert_argument_error(&err, "rays", "[B,H,W,3]");
    let err = grid_matching(&d, &r.to_dtype(DType::F32).unwrap(), &t, &r_gt, &t_gt, 4).unwrap_err();
    support::assert_argument_error(&err, "r", "dtype");
    let err = grid_matching(&d, &r, &t, &r_gt, &t_gt, 0).unwrap_err();
    support::assert_argument_error(&err, "n_z", "at least 1");
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}
