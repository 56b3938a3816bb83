//! The cascade on hand-made batches: a new cascade is the identity refinement (every stage returns the
//! initial pose), the loss vanishes at the GT pose and reports
//! each stage's rotation error, the pose-detach switch cuts the gradient from a later
//! stage into an earlier stage's weights, and the seeded initialisation is reproducible.

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use dprost::config::{Backbone, LossConfig, LossKind, ModelConfig};
use dprost::data::BatchTensors;
use dprost::model::init::{seeded_values, seeded_var_builder};
use dprost::model::loss::cascade_loss;
use dprost::model::{Cascade, CascadeInput, CascadeOutput, PoseTarget, Renderer, SymmetricPoses};
use dprost::nn::adam::{Adam, AdamConfig};
use dprost::ops::pose::initial_translation;
use dprost::ops::projector::VolumeStack;
use dprost::train::{checked_step, StepLoss};
use dprost::Error;

const SIZE: usize = 32;

fn model_config(detach: bool) -> ModelConfig {
    ModelConfig {
        backbone: Backbone::Resnet18,
        n_z: 8,
        detach_pose_between_stages: detach,
        ..ModelConfig::default()
    }
}

/// A 6³ volume of one object: a ball of colour.
fn renderer() -> Renderer {
    ball(1.0)
}

/// The ball of [`renderer`] with its colours scaled by `scale`.
fn ball(scale: f32) -> Renderer {
    let s = 6;
    let mut mask = vec![0f32; s * s * s];
    for z in 0..s {
        for y in 0..s {
            for x in 0..s {
                let c = |i: usize| -1.0 + (2 * i + 1) as f32 / s as f32;
                if c(x).powi(2) + c(y).powi(2) + c(z).powi(2) < 0.8 {
                    mask[(z * s + y) * s + x] = 1.0;
                }
            }
        }
    }
    let rgb: Vec<f32> =
        (0..3).flat_map(|ch| mask.iter().map(move |m| m * scale * (0.3 + 0.2 * ch as f32))).collect();
    let volume = VolumeStack::new(
        Tensor::from_vec(rgb, (1, 3, s, s, s), &Device::Cpu).unwrap(),
        Tensor::from_vec(mask, (1, s, s, s), &Device::Cpu).unwrap(),
    )
    .unwrap();
    Renderer::Volume { volume, slow: true, projection: dprost::ops::projector::Projection::dprost(0.5) }
}

/// Two samples whose GT pose is the initial pose of their boxes (identity rotation, box-fitted translation).
fn batch_at_initial_pose() -> BatchTensors {
    let dev = Device::Cpu;
    let b = 2;
    let k_full = Tensor::from_vec(
        [[572.0f32, 0.0, 320.0, 0.0, 573.0, 240.0, 0.0, 0.0, 1.0]; 2].concat(),
        (b, 3, 3),
        &dev,
    )
    .unwrap();
    let bbox =
        Tensor::from_vec(vec![300f32, 200.0, 60.0, 50.0, 100.0, 120.0, 80.0, 90.0], (b, 4), &dev).unwrap();
    let t_gt = initial_translation(&bbox, &k_full).unwrap();
    let mut k_crop = Vec::new();
    for (x, y, w, h) in [(300.0f32, 200.0f32, 60.0f32, 50.0f32), (100.0, 120.0, 80.0, 90.0)] {
        let side = 1.1 * w.max(h);
        let (x0, y0) = (x + w / 2.0 - side / 2.0, y + h / 2.0 - side / 2.0);
        let s = SIZE as f32 / side;
        k_crop.extend([572.0 * s, 0.0, s * (320.0 - x0), 0.0, 573.0 * s, s * (240.0 - y0), 0.0, 0.0, 1.0]);
    }
    let crop: Vec<f32> = (0..b * 3 * SIZE * SIZE).map(|i| ((i * 37) % 101) as f32 / 100.0).collect();
    let input = CascadeInput {
        crop: Tensor::from_vec(crop, (b, 3, SIZE, SIZE), &dev).unwrap(),
        k_crop: Tensor::from_vec(k_crop, (b, 3, 3), &dev).unwrap(),
        k_full,
        bbox,
        obj_index: Tensor::new(&[0u32, 0], &dev).unwrap(),
        rays: None,
    };
    let r = Tensor::eye(3, DType::F32, &dev).unwrap().unsqueeze(0).unwrap().repeat((b, 1, 1)).unwrap();
    BatchTensors { input, target: PoseTarget { r, t: t_gt, symmetric: None } }
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar().unwrap()
}

fn var(varmap: &VarMap, name: &str) -> Var {
    varmap.data().lock().unwrap()[name].clone()
}

/// A new two-stage cascade (no detach) seeded with `seed`, its variables in `varmap`.
fn new_cascade(varmap: &VarMap, seed: u64) -> Cascade {
    Cascade::new(seeded_var_builder(varmap, seed, &Device::Cpu), &model_config(false), SIZE, renderer())
        .unwrap()
}

#[test]
fn new_cascade_is_the_identity_refinement_and_the_loss_vanishes_at_gt() {
    assert_eq!(renderer().resident_bytes(), 4 * (3 + 1) * 6 * 6 * 6, "an f32 colour and mask volume of 6³");
    let varmap = VarMap::new();
    let cascade = new_cascade(&varmap, 1);
    assert_eq!(cascade.num_stages(), 2);
    let b = batch_at_initial_pose();
    let out = cascade.forward(&b.input, true).unwrap();
    let (r0, t0) = &out.initial;
    assert!(max_abs_diff(r0, &b.target.r) == 0.0, "R0 = I");
    for (i, (r, t)) in out.stages.iter().enumerate() {
        assert!(max_abs_diff(r, r0) < 1e-6, "stage {i} keeps R");
        assert!(max_abs_diff(t, t0) < 1e-5, "stage {i} keeps t");
    }
    assert_eq!(out.renders[0].dims(), &[2, 3, SIZE, SIZE]);
    let hit: f32 = out.renders[0].sum_all().unwrap().to_scalar().unwrap();
    assert!(hit > 0.0, "the ball is visible at the initial pose");
    let loss = cascade_loss(
        &out,
        &b.input,
        &b.target,
        &LossConfig { kind: LossKind::Gm, ..LossConfig::default() },
        8,
        None,
    )
    .unwrap()
    .read(&[])
    .unwrap()
    .0;
    assert!(loss.total < 1e-4, "GM + GD at the GT pose: {}", loss.total);
    assert_eq!(loss.stages.len(), 2);
    let points = Tensor::from_vec(vec![0.5f32, 0.0, 0.0, 0.0, -0.5, 0.3], (1, 2, 3), &Device::Cpu).unwrap();
    let pm = cascade_loss(
        &out,
        &b.input,
        &b.target,
        &LossConfig { kind: LossKind::Pm, ..LossConfig::default() },
        8,
        Some(&points),
    )
    .unwrap()
    .read(&[])
    .unwrap()
    .0;
    assert!(pm.total < 1e-4 && pm.stages.iter().all(|s| s.gd == 0.0));
}

/// Asserts that every stage's training RE of `out` against `b`'s target is `want` degrees (`what` says why).
fn assert_training_re(out: &CascadeOutput, b: &BatchTensors, want: f64, what: &str) {
    let loss = cascade_loss(
        out,
        &b.input,
        &b.target,
        &LossConfig { kind: LossKind::Gm, lambda_gd: 1.0, ..LossConfig::default() },
        8,
        None,
    )
    .unwrap()
    .read(&[])
    .unwrap()
    .0;
    for (i, stage) in loss.stages.iter().enumerate() {
        assert!((stage.re_deg - want).abs() < 1e-3, "stage {i}: RE {} ≠ {what}", stage.re_deg);
    }
}

#[test]
fn loss_reports_each_stages_training_rotation_error() {
    let varmap = VarMap::new();
    let cascade = new_cascade(&varmap, 1);
    let mut b = batch_at_initial_pose();
    // GT rotations 90° about x and 150° about z; a new cascade stays at R₀ = I, so each stage is off by them.
    let (c, s) = (150f32.to_radians().cos(), 150f32.to_radians().sin());
    let gt =
        [[1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0], [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]].concat();
    b.target.r = Tensor::from_vec(gt.clone(), (2, 3, 3), &Device::Cpu).unwrap();
    let out = cascade.forward(&b.input, true).unwrap();
    assert_training_re(&out, &b, 120.0, "mean(90°, 150°)");
    // Row 0's object is symmetric under 90° about x, so the cascade's R₀ = I is one of its GT poses; row 1 has
    // its GT pose only. The training RE is then to the nearest symmetric pose: mean(0°, 150°).
    let eye = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let candidates = [&gt[..9], &eye[..], &gt[9..]].concat();
    let t = Tensor::cat(&[&b.target.t.narrow(0, 0, 1).unwrap(), &b.target.t], 0).unwrap();
    b.target.symmetric = Some(SymmetricPoses {
        r: Tensor::from_vec(candidates, (3, 3, 3), &Device::Cpu).unwrap(),
        t,
        counts: vec![2, 1],
    });
    assert_training_re(&out, &b, 75.0, "mean(0°, 150°)");
}

#[test]
fn detach_switch_cuts_the_gradient_between_stages() {
    let b = batch_at_initial_pose();
    let mut b_off = b.clone();
    b_off.target.t = (&b.target.t * 1.1).unwrap();
    for (detach, expect_grad) in [(false, true), (true, false)] {
        let varmap = VarMap::new();
        let cascade = Cascade::new(
            seeded_var_builder(&varmap, 1, &Device::Cpu),
            &model_config(detach),
            SIZE,
            renderer(),
        )
        .unwrap();
        let out = cascade.forward(&b_off.input, true).unwrap();
        let (_, t2) = &out.stages[1];
        let gd = dprost::ops::loss::grid_distance(t2, &b_off.target.t).unwrap().sum_all().unwrap();
        let grads = gd.backward().unwrap();
        let g1 = grads
            .get(var(&varmap, "stage0.trans_head.bias").as_tensor())
            .map(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap());
        let g2 = grads
            .get(var(&varmap, "stage1.trans_head.bias").as_tensor())
            .map(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap());
        assert!(g2.unwrap_or(0.0) > 0.0, "stage 2's own head always gets a gradient");
        assert_eq!(g1.unwrap_or(0.0) > 0.0, expect_grad, "detach = {detach}: stage-1 gradient {g1:?}");
    }
}

#[test]
fn seeded_initialisation_is_reproducible_and_name_dependent() {
    let build = |seed: u64| {
        let varmap = VarMap::new();
        new_cascade(&varmap, seed);
        let w: Vec<f32> =
            var(&varmap, "stage0.backbone.layer1.0.conv1.weight").flatten_all().unwrap().to_vec1().unwrap();
        let w1: Vec<f32> =
            var(&varmap, "stage1.backbone.layer1.0.conv1.weight").flatten_all().unwrap().to_vec1().unwrap();
        (w, w1)
    };
    let (a, a1) = build(5);
    let (b, _) = build(5);
    let (c, _) = build(6);
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_ne!(a, a1, "each stage has its own weights");
    // Kaiming-normal (fan-in 64·3·3, gain √2): the sample standard deviation is √(2/576).
    let std = (a.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
    assert!((std - (2.0f64 / 576.0).sqrt()).abs() < 0.03 * (2.0f64 / 576.0).sqrt(), "std {std}");
    let shape = candle_core::Shape::from((3, 4));
    let u = seeded_values(candle_nn::Init::Uniform { lo: -1.0, up: 1.0 }, &shape, 0, "x");
    assert!(u.iter().all(|v| (-1.0..1.0).contains(v)));
    assert_eq!(seeded_values(candle_nn::Init::Const(0.25), &shape, 0, "x"), vec![0.25; 12]);
}

#[test]
fn a_checked_step_reads_the_loss_once_and_stops_at_a_non_finite_render_before_the_weights_change() {
    let mut b = batch_at_initial_pose();
    b.target.t = (&b.target.t * 1.2).unwrap(); // farther than the initial pose: the loss has a gradient
    let cfg = LossConfig { kind: LossKind::Gm, ..LossConfig::default() };
    let loss = StepLoss { config: &cfg, n_z: 8, points: None };
    let weight = |varmap: &VarMap| -> Vec<f32> {
        var(varmap, "stage0.trans_head.weight").flatten_all().unwrap().to_vec1().unwrap()
    };
    for scale in [1.0, f32::NAN] {
        let varmap = VarMap::new();
        let cascade = Cascade::new(
            seeded_var_builder(&varmap, 1, &Device::Cpu),
            &model_config(false),
            SIZE,
            ball(scale),
        )
        .unwrap();
        let vars = varmap.data().lock().unwrap().iter().map(|(n, v)| (n.clone(), v.clone())).collect();
        let mut adam = Adam::new(vars, AdamConfig { lr: 1e-2, ..AdamConfig::default() }).unwrap();
        let before = weight(&varmap);
        let out = cascade.forward(&b.input, true).unwrap();
        let flag = Tensor::new(2.5f64, &Device::Cpu).unwrap();
        let (want, along) =
            cascade_loss(&out, &b.input, &b.target, &cfg, 8, None).unwrap().read(&[flag]).unwrap();
        assert_eq!(along, [2.5], "the values read along come back in order");
        match checked_step(&cascade, &mut adam, &b, &loss) {
            Ok(values) => {
                assert!(scale == 1.0);
                assert_eq!(values, want, "the step's values are its loss's");
                assert!(weight(&varmap) != before, "Adam updated the weights");
            }
            Err(Error::NonFinite { context, msg }) => {
                assert!(scale.is_nan(), "{context} {msg}");
                assert_eq!(context, "the render of stage 1", "{msg}");
                assert!(weight(&varmap) == before, "the weights are left as they were");
            }
            Err(e) => panic!("{e}"),
        }
    }
}
