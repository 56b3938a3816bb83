//! Projector: the fused kernel and its plain-op twin agree, the twin's gradients by finite differences, an
//! analytic ellipsoid, multi-object batches, boxes off the image and clear errors.

use crate::support;
use support::{tensor, values, wrap};

use candle_core::{DType, Device, Tensor};
use dprost::ops::grid::rays;
use dprost::ops::projector::{project, project_slow, Render, VolumeStack, DEFAULT_TAU};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn row_major(m: &Matrix3<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

/// Voxel centre coordinate c(i) = −1 + (2i+1)/S.
fn centre(i: usize, s: usize) -> f64 {
    -1.0 + (2 * i + 1) as f64 / s as f64
}

/// `n` volumes of side `s`: a soft blob mask of varying radius and random colours.
fn blob_volumes(rng: &mut ChaCha8Rng, n: usize, s: usize) -> VolumeStack {
    let mut mask = Vec::with_capacity(n * s * s * s);
    for v in 0..n {
        let radius = 0.5 + 0.2 * v as f64;
        for z in 0..s {
            for y in 0..s {
                for x in 0..s {
                    let r = (centre(x, s).powi(2) + centre(y, s).powi(2) + centre(z, s).powi(2)).sqrt();
                    mask.push(1.0 / (1.0 + ((r - radius) * 12.0).exp()));
                }
            }
        }
    }
    let rgb: Vec<f64> = (0..n * 3 * s * s * s).map(|_| rng.random_range(0.0..1.0)).collect();
    VolumeStack::new(tensor(rgb, &[n, 3, s, s, s]), tensor(mask, &[n, s, s, s])).unwrap()
}

/// A crop of `size` pixels looking at the unit sphere at `t`, which fills about 90 % of it.
fn k_looking_at(t: &Vector3<f64>, size: usize) -> [f64; 9] {
    let f = 0.45 * size as f64 * t.z;
    let c = size as f64 / 2.0;
    [f, 0.0, c - f * t.x / t.z, 0.0, f, c - f * t.y / t.z, 0.0, 0.0, 1.0]
}

/// Rays and poses of a batch with its number of depth steps.
struct Poses {
    d: Tensor,
    r: Tensor,
    t: Tensor,
    n_z: usize,
}

/// `b` random poses looking at the unit sphere through `size`-pixel crops.
fn random_poses(rng: &mut ChaCha8Rng, b: usize, size: usize, n_z: usize) -> Poses {
    let (d, r, t) = random_pose_rays(rng, b, size);
    Poses { d, r, t, n_z }
}

/// Which implementation a test runs.
#[derive(Debug, Clone, Copy)]
enum Impl {
    Fused,
    Slow,
}

const BOTH: [Impl; 2] = [Impl::Fused, Impl::Slow];

fn render(
    vol: &VolumeStack,
    index: &Tensor,
    p: &Poses,
    t: &Tensor,
    tau: f64,
    imp: Impl,
) -> dprost::Result<Render> {
    match imp {
        Impl::Fused => project(vol, index, &p.d, &p.r, t, p.n_z, tau),
        Impl::Slow => project_slow(vol, index, &p.d, &p.r, t, p.n_z, tau),
    }
}

fn run(vol: &VolumeStack, index: &[u32], p: &Poses, imp: Impl) -> Render {
    let index = Tensor::new(index, &Device::Cpu).unwrap();
    render(vol, &index, p, &p.t, DEFAULT_TAU, imp).unwrap()
}

/// Σ w·render of the plain-op twin for fixed random weights `w`, as a function of the rgb volume or of t.
fn weighted(
    vol: &VolumeStack,
    index: &[u32],
    p: &Poses,
    t: &Tensor,
    w: &Tensor,
) -> candle_core::Result<Tensor> {
    let index = Tensor::new(index, &Device::Cpu)?;
    render(vol, &index, p, t, DEFAULT_TAU, Impl::Slow).map_err(wrap)?.rgb.mul(w)
}

/// Asserts that the first-hit selection does not change when τ moves by ±1e-3, so perturbations of the
/// inputs by finite-difference steps cannot flip a hit.
fn assert_away_from_hit_boundaries(vol: &VolumeStack, index: &[u32], p: &Poses) {
    let idx = Tensor::new(index, &Device::Cpu).unwrap();
    let depth = |tau: f64| values(&render(vol, &idx, p, &p.t, tau, Impl::Slow).unwrap().depth_index);
    assert_eq!(depth(DEFAULT_TAU - 1e-3), depth(DEFAULT_TAU + 1e-3), "pick another seed");
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn fused_and_slow_agree_in_value() {
    let mut rng = ChaCha8Rng::seed_from_u64(30);
    let vol = blob_volumes(&mut rng, 2, 10);
    let p = random_poses(&mut rng, 3, 8, 16);
    let index = [1, 0, 1];
    let fused = run(&vol, &index, &p, Impl::Fused);
    let slow = run(&vol, &index, &p, Impl::Slow);
    assert_eq!(fused.rgb.dims(), &[3, 3, 8, 8]);
    assert_eq!(fused.hit.dims(), &[3, 1, 8, 8]);
    assert_eq!(fused.depth_index.dims(), &[3, 8, 8]);
    assert_eq!(fused.depth_index.dtype(), DType::I64);
    assert!(max_abs_diff(&values(&fused.rgb), &values(&slow.rgb)) < 1e-12);
    assert_eq!(values(&fused.hit), values(&slow.hit));
    let depth = values(&fused.depth_index);
    assert_eq!(depth, values(&slow.depth_index));
    let hits = values(&fused.hit).iter().filter(|&&h| h > 0.5).count();
    assert!(hits > 20 && hits < 3 * 64, "a mix of hits ({hits}) and misses");
    assert!(
        depth.iter().zip(values(&fused.hit)).all(|(&d, h)| (d < 0.0) == (h < 0.5)),
        "−1 exactly for misses"
    );
    // The fused render is a value: nothing flows back to the volume or the pose.
    let w = tensor((0..3 * 3 * 64).map(|_| rng.random_range(-1.0..1.0)).collect(), &[3, 3, 8, 8]);
    let idx = Tensor::new(&index, &Device::Cpu).unwrap();
    let fused_rgb = |x: &Tensor| {
        let v = VolumeStack { rgb: x.clone(), mask: vol.mask.clone() };
        render(&v, &idx, &p, &p.t, DEFAULT_TAU, Impl::Fused).map_err(wrap)?.rgb.mul(&w)
    };
    assert!(values(&support::autograd(&fused_rgb, &vol.rgb)).iter().all(|&g| g == 0.0));
    let slow_rgb =
        |x: &Tensor| weighted(&VolumeStack { rgb: x.clone(), mask: vol.mask.clone() }, &index, &p, &p.t, &w);
    assert!(values(&support::autograd(&slow_rgb, &vol.rgb)).iter().any(|&g| g != 0.0));
}

#[test]
fn f32_fused_and_slow_agree_to_1e5() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let v64 = blob_volumes(&mut rng, 2, 12);
    let to32 = |t: &Tensor| t.to_dtype(DType::F32).unwrap();
    let vol = VolumeStack::new(to32(&v64.rgb), to32(&v64.mask)).unwrap();
    let p = random_poses(&mut rng, 2, 10, 24);
    let p = Poses { d: to32(&p.d), r: to32(&p.r), t: to32(&p.t), n_z: p.n_z };
    let index = [0, 1];
    let fused = run(&vol, &index, &p, Impl::Fused);
    let slow = run(&vol, &index, &p, Impl::Slow);
    assert_eq!(fused.rgb.dtype(), DType::F32);
    assert_eq!(values(&fused.depth_index), values(&slow.depth_index));
    assert!(max_abs_diff(&values(&fused.rgb), &values(&slow.rgb)) < 1e-5);
}

#[test]
fn slow_projector_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    let vol = blob_volumes(&mut rng, 2, 6);
    let p = random_poses(&mut rng, 2, 4, 8);
    let index = [1, 0];
    assert_away_from_hit_boundaries(&vol, &index, &p);
    let w = tensor((0..2 * 3 * 16).map(|_| rng.random_range(-1.0..1.0)).collect(), &[2, 3, 4, 4]);
    let wrt_rgb =
        |x: &Tensor| weighted(&VolumeStack { rgb: x.clone(), mask: vol.mask.clone() }, &index, &p, &p.t, &w);
    support::assert_gradient(&wrt_rgb, &vol.rgb, 1e-6, 1e-6, 1e-8);
    let wrt_t = |x: &Tensor| weighted(&vol, &index, &p, x, &w);
    support::assert_gradient(&wrt_t, &p.t, 1e-7, 1e-5, 1e-7);
}

/// Semi-axes of the test ellipsoid and its colour field (linear, so trilinear interpolation is exact).
const AXES: [f64; 3] = [0.9, 0.7, 0.55];

fn colour(p: &Vector3<f64>) -> [f64; 3] {
    [0.5 + 0.4 * p.x, 0.5 + 0.4 * p.y, 0.5 + 0.4 * p.z]
}

fn ellipsoid_volume(s: usize) -> VolumeStack {
    let mut mask = Vec::with_capacity(s * s * s);
    let mut rgb = vec![0.0; 3 * s * s * s];
    for z in 0..s {
        for y in 0..s {
            for x in 0..s {
                let p = Vector3::new(centre(x, s), centre(y, s), centre(z, s));
                let q = (p.x / AXES[0]).powi(2) + (p.y / AXES[1]).powi(2) + (p.z / AXES[2]).powi(2);
                mask.push(if q <= 1.0 { 1.0 } else { 0.0 });
                let o = (z * s + y) * s + x;
                for (c, v) in colour(&p).into_iter().enumerate() {
                    rgb[c * s * s * s + o] = v;
                }
            }
        }
    }
    VolumeStack::new(tensor(rgb, &[1, 3, s, s, s]), tensor(mask, &[1, s, s, s])).unwrap()
}

#[test]
fn ellipsoid_matches_analytic_ray_intersection() {
    let (s, size, n_z) = (96, 48, 64);
    let vol = ellipsoid_volume(s);
    let poses = [
        (
            Rotation3::from_scaled_axis(Vector3::new(0.3, -1.1, 0.4)).into_inner(),
            Vector3::new(0.2, -0.1, 6.0),
        ),
        (
            Rotation3::from_scaled_axis(Vector3::new(-1.5, 0.2, 0.9)).into_inner(),
            Vector3::new(-0.3, 0.25, 9.0),
        ),
    ];
    let k: Vec<f64> = poses.iter().flat_map(|(_, t)| k_looking_at(t, size)).collect();
    let r = tensor(poses.iter().flat_map(|(r, _)| row_major(r)).collect(), &[2, 3, 3]);
    let t = tensor(poses.iter().flat_map(|(_, t)| t.as_slice().to_vec()).collect(), &[2, 3]);
    let d = rays(&tensor(k, &[2, 3, 3]), size).unwrap();
    let dirs = values(&d);
    let p = Poses { d, r, t, n_z };
    // A point is off by at most one depth step along the ray plus the surface error of a binary
    // voxelisation (one voxel along the normal, stretched by 1/cos θ along the ray); the colour
    // field changes by 0.4 per unit length.
    let (step, voxel) = (2.0 / n_z as f64, 2.0 / s as f64);
    for kind in BOTH {
        let out = run(&vol, &[0, 0], &p, kind);
        let (hit, rgb) = (values(&out.hit), values(&out.rgb));
        for (b, (rot, tr)) in poses.iter().enumerate() {
            let origin = rot.transpose() * -tr;
            let (mut inter, mut union, mut checked) = (0, 0, 0);
            for p in 0..size * size {
                let ray = b * size * size + p;
                let dir = rot.transpose() * Vector3::new(dirs[3 * ray], dirs[3 * ray + 1], dirs[3 * ray + 2]);
                let scaled = |v: &Vector3<f64>| Vector3::new(v.x / AXES[0], v.y / AXES[1], v.z / AXES[2]);
                let (o, e) = (scaled(&origin), scaled(&dir));
                let (qa, qb, qc) = (e.dot(&e), 2.0 * o.dot(&e), o.dot(&o) - 1.0);
                let disc = qb * qb - 4.0 * qa * qc;
                let analytic = disc >= 0.0;
                let rendered = hit[ray] > 0.5;
                inter += (analytic && rendered) as usize;
                union += (analytic || rendered) as usize;
                if analytic && rendered {
                    let lambda = (-qb - disc.sqrt()) / (2.0 * qa);
                    let surface = origin + dir * lambda;
                    let normal = Vector3::new(
                        surface.x / AXES[0].powi(2),
                        surface.y / AXES[1].powi(2),
                        surface.z / AXES[2].powi(2),
                    )
                    .normalize();
                    let cos = normal.dot(&dir).abs();
                    if cos < 0.5 {
                        continue;
                    }
                    checked += 1;
                    let bound = 0.4 * (step + voxel / cos) + 1e-9;
                    let expected = colour(&surface);
                    for c in 0..3 {
                        let got = rgb[(b * 3 + c) * size * size + p];
                        assert!(
                            (got - expected[c]).abs() <= bound,
                            "{kind:?} b {b} px {p} c {c}: {got} vs {}",
                            expected[c]
                        );
                    }
                }
            }
            let iou = inter as f64 / union as f64;
            assert!(iou >= 0.98, "{kind:?} pose {b}: silhouette IoU {iou}");
            assert!(checked > size * size / 8, "{checked} colours checked");
        }
    }
}

#[test]
fn index_selects_the_volume_per_sample() {
    let s = 8;
    let full = |v: f64| tensor(vec![v; s * s * s], &[1, s, s, s]);
    let red = Tensor::cat(&[&full(0.2), &full(0.0), &full(0.0)], 0).unwrap().unsqueeze(0).unwrap();
    let green = Tensor::cat(&[&full(0.0), &full(0.7), &full(0.0)], 0).unwrap().unsqueeze(0).unwrap();
    let vol = VolumeStack::new(
        Tensor::cat(&[&red, &green], 0).unwrap(),
        Tensor::cat(&[&full(1.0), &full(1.0)], 0).unwrap(),
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let p = random_poses(&mut rng, 2, 6, 16);
    for kind in BOTH {
        let out = values(&run(&vol, &[1, 0], &p, kind).rgb);
        let hit = values(&run(&vol, &[1, 0], &p, kind).hit);
        for p in 0..36 {
            if hit[p] > 0.5 {
                assert!(out[p] == 0.0 && out[36 + p] > 0.0, "sample 0 renders volume 1 (green)");
            }
            if hit[36 + p] > 0.5 {
                assert!(out[3 * 36 + p] > 0.0 && out[4 * 36 + p] == 0.0, "sample 1 renders volume 0 (red)");
            }
        }
    }
}

#[test]
fn a_box_off_the_image_renders_without_nan() {
    let mut rng = ChaCha8Rng::seed_from_u64(34);
    let vol = blob_volumes(&mut rng, 1, 8);
    // Principal point far outside the crop (the box lies beyond the image corner) and the object beside it.
    let k = tensor(vec![400.0, 0.0, -300.0, 0.0, 420.0, 500.0, 0.0, 0.0, 1.0], &[1, 3, 3]);
    let t = tensor(vec![-4.5, 3.0, 6.0], &[1, 3]);
    let r = tensor(row_major(&Matrix3::identity()), &[1, 3, 3]);
    let p = Poses { d: rays(&k, 8).unwrap(), r, t, n_z: 16 };
    for kind in BOTH {
        let out = run(&vol, &[0], &p, kind);
        assert!(values(&out.rgb).iter().chain(&values(&out.hit)).all(|v| v.is_finite()));
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(35);
    let vol = blob_volumes(&mut rng, 2, 4);
    let p = random_poses(&mut rng, 1, 2, 4);
    for kind in BOTH {
        let call = |index: &[u32], d: &Tensor, r: &Tensor, t: &Tensor, n_z: usize| {
            let q = Poses { d: d.clone(), r: r.clone(), t: t.clone(), n_z };
            render(&vol, &Tensor::new(index, &Device::Cpu).unwrap(), &q, t, 0.5, kind).unwrap_err()
        };
        let (d, r, t) = (&p.d, &p.r, &p.t);
        support::assert_argument_error(
            &call(&[2], d, r, t, 4),
            "index",
            "index 2 out of range for 2 volumes",
        );
        support::assert_argument_error(&call(&[0, 1], d, r, t, 4), "index", "[B]");
        support::assert_argument_error(
            &call(&[0], &d.flatten_from(2).unwrap(), r, t, 4),
            "rays",
            "[B,H,W,3]",
        );
        support::assert_argument_error(&call(&[0], d, &r.squeeze(0).unwrap(), t, 4), "project: r", "[B,3,3]");
        support::assert_argument_error(&call(&[0], d, r, &t.to_dtype(DType::F32).unwrap(), 4), "t", "dtype");
        support::assert_argument_error(&call(&[5], d, r, t, 4), "index", "index 5 out of range");
        support::assert_argument_error(&call(&[0], d, r, t, 0), "n_z", "at least 1");
    }
    let bad = VolumeStack::new(vol.rgb.narrow(1, 0, 2).unwrap(), vol.mask.clone()).unwrap_err();
    support::assert_argument_error(&bad, "rgb", "to match the mask");
}

/// Rays and random poses for `b` samples looking at the unit sphere: (rays, r, t).
fn random_pose_rays(rng: &mut ChaCha8Rng, b: usize, size: usize) -> (Tensor, Tensor, Tensor) {
    let (mut r, mut t, mut k) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..b {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        r.extend(row_major(&Rotation3::from_scaled_axis(axis * 2.0).into_inner()));
        let tv = Vector3::new(
            rng.random_range(-0.3..0.3),
            rng.random_range(-0.3..0.3),
            rng.random_range(5.0..8.0),
        );
        t.extend(tv.as_slice());
        k.extend(k_looking_at(&tv, size));
    }
    (rays(&tensor(k, &[b, 3, 3]), size).unwrap(), tensor(r, &[b, 3, 3]), tensor(t, &[b, 3]))
}

#[test]
fn fused_equals_the_slow_twin_for_every_threshold() {
    let mut rng = ChaCha8Rng::seed_from_u64(36);
    let vol = blob_volumes(&mut rng, 2, 10);
    let p = random_poses(&mut rng, 3, 8, 16);
    let idx = Tensor::new(&[1u32, 0, 1], &Device::Cpu).unwrap();
    for tau in [DEFAULT_TAU, 0.2, 0.0] {
        let slow = render(&vol, &idx, &p, &p.t, tau, Impl::Slow).unwrap();
        let fused = render(&vol, &idx, &p, &p.t, tau, Impl::Fused).unwrap();
        assert_eq!(fused.rgb.dims(), &[3, 3, 8, 8]);
        assert_eq!(values(&fused.depth_index), values(&slow.depth_index), "τ = {tau}");
        assert_eq!(values(&fused.hit), values(&slow.hit));
        assert!(max_abs_diff(&values(&fused.rgb), &values(&slow.rgb)) < 1e-12);
    }
    let hits = values(&run(&vol, &[1, 0, 1], &p, Impl::Fused).hit).iter().filter(|&&h| h > 0.5).count();
    assert!(hits > 20 && hits < 3 * 64, "a mix of hits ({hits}) and misses");
}
