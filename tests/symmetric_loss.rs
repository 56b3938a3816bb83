//! The symmetry-aware losses: GM and PM against the nearest of each sample's GT candidates, the fused GM
//! against its plain-op twin and against each candidate's own GM, zero loss at every symmetric pose,
//! asymmetric rows bit-identical to the one-pose loss, finite-difference gradients, and the candidates a
//! batch gets from `models_info.json`.

use crate::support;
use support::{tensor, values, wrap};

use candle_core::{DType, Device, Tensor};
use dprost::bop::{Dataset, ModelSet};
use dprost::config::{DataConfig, LossConfig, SymmetricLoss};
use dprost::geometry::{Intrinsics, Pose};
use dprost::metrics::{pose_errors, symmetry_transforms, ModelPoints};
use dprost::model::LossSymmetries;
use dprost::ops::grid::rays;
use dprost::ops::loss::{
    grid_matching, grid_matching_min, grid_matching_min_slow, point_matching, point_matching_min,
};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_rotation(rng: &mut ChaCha8Rng) -> Matrix3<f64> {
    let axis =
        Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    Rotation3::from_scaled_axis(axis * 2.0).into_inner()
}

fn rotation_about(axis: Vector3<f64>, degrees: f64) -> Matrix3<f64> {
    Rotation3::from_scaled_axis(axis.normalize() * degrees.to_radians()).into_inner()
}

fn pack(poses: &[Pose]) -> (Tensor, Tensor) {
    let n = poses.len();
    let r = tensor(poses.iter().flat_map(|p| p.r_row_major()).collect(), &[n, 3, 3]);
    let t = tensor(poses.iter().flat_map(|p| [p.t.x, p.t.y, p.t.z]).collect(), &[n, 3]);
    (r, t)
}

/// Crop intrinsics of `b` samples in which the unit sphere at about 7 radii fills most of the crop.
fn k_crop(b: usize, size: usize) -> Tensor {
    let f = 0.45 * size as f64 * 7.0;
    let c = size as f64 / 2.0;
    tensor([f, 0.0, c, 0.0, f, c, 0.0, 0.0, 1.0].repeat(b), &[b, 3, 3])
}

/// The symmetries of a box (three 180° flips) and of a cylinder about z at `steps` a turn, with an axis
/// offset, in radius units.
fn box_and_cylinder(steps: usize) -> (Vec<Pose>, Vec<Pose>) {
    let flip = |x: f64, y: f64, z: f64, t: [f64; 3]| Pose {
        r: Matrix3::from_diagonal(&Vector3::new(x, y, z)),
        t: Vector3::from(t),
    };
    let flips = vec![
        Pose::identity(),
        flip(1.0, -1.0, -1.0, [0.0, 0.0, 0.1]),
        flip(-1.0, 1.0, -1.0, [0.0, 0.0, 0.0]),
        flip(-1.0, -1.0, 1.0, [0.0, 0.0, 0.0]),
    ];
    let offset = Vector3::new(0.1, -0.05, 0.0);
    let turns = (0..steps)
        .map(|k| {
            let r = rotation_about(Vector3::z(), 360.0 * k as f64 / steps as f64);
            Pose { r, t: offset - r * offset }
        })
        .collect();
    (flips, turns)
}

/// The GT pose composed with each symmetry: (R̄·S, R̄·t_s + t̄).
fn candidates(gt: &Pose, symmetries: &[Pose]) -> Vec<Pose> {
    symmetries.iter().map(|s| Pose { r: gt.r * s.r, t: gt.r * s.t + gt.t }).collect()
}

/// A GT pose at about 7 radii, and a prediction near the symmetric pose `aim`: 15° off it about a random
/// axis and off in translation.
fn gt_and_prediction(rng: &mut ChaCha8Rng, aim: &Pose) -> (Pose, Pose) {
    let gt = Pose {
        r: random_rotation(rng),
        t: Vector3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), rng.random_range(6.0..8.0)),
    };
    let near = candidates(&gt, &[*aim])[0];
    let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 1.0);
    let pred = Pose {
        r: rotation_about(axis, 15.0) * near.r,
        t: near.t + Vector3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), 0.2),
    };
    (gt, pred)
}

/// A batch of three samples: an asymmetric one, a box near one of its flips and a cylinder (`steps` a turn)
/// near a turn of 2/5 of a revolution; with the rows' candidates, their counts and the predictions.
fn mixed_batch(rng: &mut ChaCha8Rng, steps: usize) -> (Vec<Pose>, Vec<Pose>, Vec<usize>) {
    let (flips, turns) = box_and_cylinder(steps);
    let mut preds = Vec::new();
    let mut cands = Vec::new();
    let mut counts = Vec::new();
    for symmetries in [vec![Pose::identity()], flips, turns] {
        let aim = symmetries[symmetries.len() * 2 / 5];
        let (gt, pred) = gt_and_prediction(rng, &aim);
        let own = candidates(&gt, &symmetries);
        counts.push(own.len());
        cands.extend(own);
        preds.push(pred);
    }
    (preds, cands, counts)
}

/// Each candidate's own GM against its sample's prediction, by the one-pose fused op.
fn each_candidates_gm(d: &Tensor, preds: &[Pose], cands: &[Pose], counts: &[usize], n_z: usize) -> Vec<f64> {
    let mut out = Vec::new();
    let mut first = 0;
    for (i, &k) in counts.iter().enumerate() {
        let (r, t) = pack(&vec![preds[i]; k]);
        let (r_gt, t_gt) = pack(&cands[first..first + k]);
        let rays = d.narrow(0, i, 1).unwrap().repeat((k, 1, 1, 1)).unwrap();
        out.extend(values(&grid_matching(&rays, &r, &t, &r_gt, &t_gt, n_z).unwrap()));
        first += k;
    }
    out
}

#[test]
fn symmetric_gm_is_the_smallest_gm_over_the_candidates() {
    // A 40-px crop and 24 depth steps: the fused op's screen works on 16×16 ray blocks and 8 depth runs, so
    // it estimates rather than sums; the result must still be the smallest exact GM.
    let mut rng = ChaCha8Rng::seed_from_u64(160);
    let (size, n_z) = (40, 24);
    for _ in 0..3 {
        let (preds, cands, counts) = mixed_batch(&mut rng, 36);
        let d = rays(&k_crop(3, size), size).unwrap();
        let (r, t) = pack(&preds);
        let (r_gt, t_gt) = pack(&cands);
        let fused = values(&grid_matching_min(&d, &r, &t, &r_gt, &t_gt, &counts, n_z).unwrap());
        let slow = values(&grid_matching_min_slow(&d, &r, &t, &r_gt, &t_gt, &counts, n_z).unwrap());
        let each = each_candidates_gm(&d, &preds, &cands, &counts, n_z);
        let mut first = 0;
        for (i, &k) in counts.iter().enumerate() {
            let own = &each[first..first + k];
            let min = own.iter().copied().fold(f64::INFINITY, f64::min);
            assert_eq!(fused[i], min, "sample {i}: the fused op sums the nearest candidate exactly");
            assert!((slow[i] - min).abs() < 1e-10, "sample {i}: {} vs {min}", slow[i]);
            if k > 1 {
                assert!(own[0] > min + 0.01, "sample {i}: the annotated pose is not the nearest");
            }
            first += k;
        }
    }
}

#[test]
fn a_prediction_at_any_symmetric_pose_has_zero_gm_and_pm() {
    let mut rng = ChaCha8Rng::seed_from_u64(161);
    let (flips, turns) = box_and_cylinder(12);
    let both: Vec<Pose> = flips.iter().flat_map(|f| turns.iter().map(move |c| combine(c, f))).collect();
    let points = tensor((0..30).map(|_| rng.random_range(-1.0..1.0)).collect(), &[10, 3]);
    for symmetries in [flips, turns, both] {
        let (gt, _) = gt_and_prediction(&mut rng, &Pose::identity());
        let cands = candidates(&gt, &symmetries);
        let k = cands.len();
        let d = rays(&k_crop(k, 24), 24).unwrap();
        // Every row predicts one of the candidates and is given all of them.
        let (r, t) = pack(&cands);
        let all: Vec<Pose> = (0..k).flat_map(|_| cands.clone()).collect();
        let (r_gt, t_gt) = pack(&all);
        let counts = vec![k; k];
        for gm in [grid_matching_min, grid_matching_min_slow] {
            let v = values(&gm(&d, &r, &t, &r_gt, &t_gt, &counts, 16).unwrap());
            assert!(v.iter().all(|&x| x < 2e-6), "GM at a symmetric pose is ~√ε: {v:?}");
        }
        let pm = values(&point_matching_min(&points, &r, &t, &r_gt, &t_gt, &counts).unwrap());
        assert!(pm.iter().all(|&x| x < 2e-6), "{pm:?}");
        // Against the annotated pose alone, every other candidate is far.
        let (r0, t0) = pack(&vec![gt; k]);
        let one = values(&grid_matching(&d, &r, &t, &r0, &t0, 16).unwrap());
        assert!(one[1..].iter().all(|&x| x > 0.05), "{one:?}");
    }
}

/// The symmetry `a` after `b`.
fn combine(a: &Pose, b: &Pose) -> Pose {
    Pose { r: a.r * b.r, t: a.r * b.t + a.t }
}

#[test]
fn asymmetric_rows_are_bit_identical_to_the_one_pose_loss() {
    let mut rng = ChaCha8Rng::seed_from_u64(162);
    let (preds, cands, counts) = mixed_batch(&mut rng, 36);
    let (size, n_z) = (20, 12);
    let d = rays(&k_crop(3, size), size).unwrap();
    let (r, t) = pack(&preds);
    let (r_gt, t_gt) = pack(&cands);
    // Row 0 is asymmetric: its one candidate is its GT pose.
    let (r_one, t_one) = (r_gt.narrow(0, 0, 1).unwrap(), t_gt.narrow(0, 0, 1).unwrap());
    let single = |x: &Tensor| x.narrow(0, 0, 1).unwrap();
    for dtype in [DType::F64, DType::F32] {
        let to = |x: &Tensor| x.to_dtype(dtype).unwrap();
        let (d, r, t, r_gt, t_gt) = (to(&d), to(&r), to(&t), to(&r_gt), to(&t_gt));
        let (r_one, t_one) = (to(&r_one), to(&t_one));
        type Min = fn(&Tensor, &Tensor, &Tensor, &Tensor, &Tensor, &[usize], usize) -> dprost::Result<Tensor>;
        for gm in [grid_matching_min as Min, grid_matching_min_slow as Min] {
            let mixed = gm(&d, &r, &t, &r_gt, &t_gt, &counts, n_z).unwrap();
            let alone = gm(&single(&d), &single(&r), &single(&t), &r_one, &t_one, &[1], n_z).unwrap();
            assert_eq!(values(&mixed)[0].to_bits(), values(&alone)[0].to_bits(), "{dtype:?}");
            let grad_mixed = support::autograd(
                &|x| gm(&d, x, &t, &r_gt, &t_gt, &counts, n_z).map_err(wrap)?.narrow(0, 0, 1),
                &r,
            );
            let grad_alone = support::autograd(
                &|x| gm(&single(&d), x, &single(&t), &r_one, &t_one, &[1], n_z).map_err(wrap),
                &single(&r),
            );
            let bits = |x: &Tensor| values(x).iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&grad_mixed.narrow(0, 0, 1).unwrap()), bits(&grad_alone), "{dtype:?}");
        }
        // With one candidate per row the entry point is the one-pose loss itself.
        let ones = grid_matching_min(
            &d,
            &r,
            &t,
            &r_gt.narrow(0, 0, 3).unwrap(),
            &t_gt.narrow(0, 0, 3).unwrap(),
            &[1, 1, 1],
            n_z,
        );
        let plain =
            grid_matching(&d, &r, &t, &r_gt.narrow(0, 0, 3).unwrap(), &t_gt.narrow(0, 0, 3).unwrap(), n_z);
        assert_eq!(values(&ones.unwrap()), values(&plain.unwrap()));
    }
}

#[test]
fn symmetric_loss_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(163);
    let (preds, cands, counts) = mixed_batch(&mut rng, 12);
    let d = rays(&k_crop(3, 6), 6).unwrap();
    let (r, t) = pack(&preds);
    let (r_gt, t_gt) = pack(&cands);
    let w = tensor(vec![0.7, -1.3, 2.1], &[3]);
    type Min = fn(&Tensor, &Tensor, &Tensor, &Tensor, &Tensor, &[usize], usize) -> dprost::Result<Tensor>;
    for gm in [grid_matching_min as Min, grid_matching_min_slow as Min] {
        let wrt_r = |x: &Tensor| gm(&d, x, &t, &r_gt, &t_gt, &counts, 5).map_err(wrap)?.mul(&w);
        support::assert_gradient(&wrt_r, &r, 1e-6, 1e-6, 1e-9);
        let wrt_t = |x: &Tensor| gm(&d, &r, x, &r_gt, &t_gt, &counts, 5).map_err(wrap)?.mul(&w);
        support::assert_gradient(&wrt_t, &t, 1e-6, 1e-6, 1e-9);
        let wrt_gt = support::autograd(&|x| gm(&d, &r, &t, &r_gt, x, &counts, 5).map_err(wrap), &t_gt);
        assert!(values(&wrt_gt).iter().all(|&g| g == 0.0), "the candidates are detached");
    }
    let fused = |x: &Tensor| grid_matching_min(&d, x, &t, &r_gt, &t_gt, &counts, 5).map_err(wrap)?.mul(&w);
    let slow =
        |x: &Tensor| grid_matching_min_slow(&d, x, &t, &r_gt, &t_gt, &counts, 5).map_err(wrap)?.mul(&w);
    let (gf, gs) = (values(&support::autograd(&fused, &r)), values(&support::autograd(&slow, &r)));
    assert!(gf.iter().zip(&gs).all(|(a, b)| (a - b).abs() < 1e-10), "{gf:?} vs {gs:?}");
    let points = tensor((0..24).map(|_| rng.random_range(-1.0..1.0)).collect(), &[8, 3]);
    let pm_r = |x: &Tensor| point_matching_min(&points, x, &t, &r_gt, &t_gt, &counts).map_err(wrap)?.mul(&w);
    support::assert_gradient(&pm_r, &r, 1e-6, 1e-6, 1e-9);
    let pm_t = |x: &Tensor| point_matching_min(&points, &r, x, &r_gt, &t_gt, &counts).map_err(wrap)?.mul(&w);
    support::assert_gradient(&pm_t, &t, 1e-6, 1e-6, 1e-9);
}

#[test]
fn symmetric_pm_is_the_smallest_pm_over_the_candidates() {
    let mut rng = ChaCha8Rng::seed_from_u64(164);
    let (preds, cands, counts) = mixed_batch(&mut rng, 36);
    let points = tensor((0..3 * 3 * 20).map(|_| rng.random_range(-1.0..1.0)).collect(), &[3, 20, 3]);
    let (r, t) = pack(&preds);
    let (r_gt, t_gt) = pack(&cands);
    let min = values(&point_matching_min(&points, &r, &t, &r_gt, &t_gt, &counts).unwrap());
    let mut first = 0;
    for (i, &k) in counts.iter().enumerate() {
        let (ri, ti) = pack(&vec![preds[i]; k]);
        let (rc, tc) = pack(&cands[first..first + k]);
        let p = points.narrow(0, i, 1).unwrap().repeat((k, 1, 1)).unwrap();
        let each = values(&point_matching(&p, &ri, &ti, &rc, &tc).unwrap());
        assert_eq!(min[i], each.iter().copied().fold(f64::INFINITY, f64::min), "sample {i}");
        first += k;
    }
}

#[test]
fn candidate_counts_are_checked() {
    let mut rng = ChaCha8Rng::seed_from_u64(165);
    let (preds, cands, _) = mixed_batch(&mut rng, 4);
    let d = rays(&k_crop(3, 4), 4).unwrap();
    let (r, t) = pack(&preds);
    let (r_gt, t_gt) = pack(&cands);
    let err = grid_matching_min(&d, &r, &t, &r_gt, &t_gt, &[1, 4], 4).unwrap_err();
    support::assert_argument_error(&err, "counts", "one count ≥ 1 for each of the 3 samples");
    let err = grid_matching_min(&d, &r, &t, &r_gt, &t_gt, &[1, 0, 8], 4).unwrap_err();
    support::assert_argument_error(&err, "counts", "one count ≥ 1");
    let err = grid_matching_min(&d, &r, &t, &r_gt, &t_gt, &[1, 4, 3], 4).unwrap_err();
    support::assert_argument_error(&err, "r_gt", "[8,3,3], the sum of the counts");
    let points = tensor(vec![0.0; 6], &[2, 3]);
    let err = point_matching_min(&points, &r, &t, &r_gt, &t_gt, &[1, 4, 3]).unwrap_err();
    support::assert_argument_error(&err, "r_gt", "the sum of the counts");
}

#[test]
fn batch_candidates_come_from_models_info_and_are_indistinguishable_from_the_gt() {
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    let objects = [1, 2];
    let auto = LossConfig { symmetric: SymmetricLoss::Auto, ..LossConfig::default() };
    let auto = LossSymmetries::new(&ds, &objects, &DataConfig::default(), &auto).unwrap();
    assert_eq!((auto.count(0), auto.count(1)), (1, 4), "object 2 has 3 discrete symmetries + the identity");
    let off = LossConfig { symmetric: SymmetricLoss::Off, ..LossConfig::default() };
    let off = LossSymmetries::new(&ds, &objects, &DataConfig::default(), &off).unwrap();
    assert_eq!((off.count(0), off.count(1)), (1, 1));
    let gt = Pose { r: rotation_about(Vector3::new(1.0, 2.0, 0.5), 70.0), t: Vector3::new(0.2, -0.1, 9.0) };
    let dev = Device::Cpu;
    assert!(auto.targets(&[(0, gt), (0, gt)], &dev).unwrap().is_none(), "asymmetric rows only");
    assert!(off.targets(&[(1, gt)], &dev).unwrap().is_none(), "off");
    let sym = auto.targets(&[(0, gt), (1, gt)], &dev).unwrap().expect("a symmetric row");
    assert_eq!(sym.counts, vec![1, 4]);
    assert_eq!((sym.r.dims(), sym.t.dims()), (&[5, 3, 3][..], &[5, 3][..]));
    // In mm, every candidate of the box poses its vertices onto the GT-posed vertex set (ADD-S 0), and the
    // flips move them (ADD > 0); the first candidate of each row is the GT pose.
    let radius = ds.radius(2).unwrap();
    let mesh = ds.model(2, ModelSet::Models).unwrap();
    let pts = ModelPoints::new(&mesh.vertices, "object 2").unwrap();
    let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 };
    let gt_mm = Pose { r: gt.r, t: gt.t * radius };
    let rs: Vec<Vec<Vec<f32>>> = sym.r.to_vec3().unwrap();
    let ts: Vec<Vec<f32>> = sym.t.to_vec2().unwrap();
    for c in 0..5 {
        let pose = Pose {
            r: Matrix3::from_fn(|i, j| rs[c][i][j] as f64),
            t: Vector3::new(ts[c][0] as f64, ts[c][1] as f64, ts[c][2] as f64) * radius,
        };
        let e = pose_errors(&pts, &pose, &gt_mm, &k);
        assert!(e.adi < 1e-3 * radius, "candidate {c}: ADD-S {} mm", e.adi);
        let first = c == 0 || c == 1;
        assert_eq!(e.add < 1e-3 * radius, first, "candidate {c}: ADD {} mm", e.add);
    }
    // The same set as the evaluation's.
    let info = ds.model_info(2).unwrap();
    assert_eq!(symmetry_transforms(info, 360).len(), 4);
}

#[test]
fn training_with_the_symmetric_loss_logs_a_lower_loss_than_off() {
    use dprost::run::run_dir::{MetricsRecord, RunDir};
    use dprost::train::{train, TrainOptions};
    let dir = tempfile::tempdir().unwrap();
    let losses = |mode: SymmetricLoss| {
        let mut c = support::tiny_train_config();
        c.data.objects = vec![1, 2];
        c.run.log_every = 1;
        c.loss.symmetric = mode;
        let run = RunDir::create(&dir.path().join(format!("{mode:?}")), &c).unwrap();
        train(&c, &run, false, &TrainOptions { max_steps: Some(1), ..TrainOptions::default() }).unwrap();
        let lines = run.read_metrics().unwrap();
        lines
            .into_iter()
            .find_map(|m| match m {
                MetricsRecord::Train { loss, .. } => Some(loss),
                _ => None,
            })
            .expect("a training line")
    };
    let (auto, off) = (losses(SymmetricLoss::Auto), losses(SymmetricLoss::Off));
    assert!(auto.is_finite() && off.is_finite());
    // The first step's weights are the same; object 2's rows take the nearest of 4 candidates, one of which is
    // the annotated pose, so the symmetric loss can only be lower, and with 4 candidates it is.
    assert!(auto < off, "auto {auto} vs off {off}");
}
