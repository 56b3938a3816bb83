//! The CUDA kernels against the CPU kernels on the same inputs (values and gradients, f32, within 1e-5
//! relative), including rays that miss, a pose behind the camera and a box across the image edge; the cascade's
//! training step (dprost's CUDA layers, Adam on the device) against the CPU's; the first losses of a seeded
//! training run; the convolutions (dprost's im2col + cuBLAS, and candle's with its gradients as forward
//! convolutions) against the CPU's im2col convolution; BatchNorm, ReLU and max-pooling; and Adam's update on the
//! device against the CPU's, bit for bit, with its saved state and its NaN check; TF32 GEMMs (`run.tf32`) near
//! the CPU and full precision back after them. Every test is skipped, saying why, where no GPU is present or the
//! build has no `cuda` feature.

use crate::support::scenes::{scene, turned_candidates, volumes};
use crate::support::{self, assert_within_scale, values};

use candle_core::{DType, Device, Tensor, Var};
use dprost::compat::Compat;
use dprost::ops::grid::{object_grid, rays};
use dprost::ops::loss::{grid_matching, grid_matching_min};
use dprost::ops::projector::{project_with, Projection, VolumeStack, DEFAULT_TAU};
use dprost::run::run_dir::{MetricsRecord, RunDir};
use dprost::train::{train, TrainOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::{RwLock, RwLockReadGuard};

/// Held for reading by every test that runs f32 GEMMs in full precision, for writing by the one that allows
/// TF32 (a switch for the whole process).
static PRECISION: RwLock<()> = RwLock::new(());

/// The first GPU with f32 GEMMs in full precision until the guard goes, or `None` (after saying why) when there
/// is none to test on.
fn gpu() -> Option<(Device, RwLockReadGuard<'static, ()>)> {
    let guard = PRECISION.read().unwrap_or_else(|e| e.into_inner());
    match Device::new_cuda(0) {
        Ok(device) => Some((device, guard)),
        Err(e) => {
            let reason = e.to_string();
            eprintln!("skipped: no CUDA device ({})", reason.lines().next().unwrap_or_default());
            None
        }
    }
}

/// Asserts |a − b| ≤ 1e-5·max(1, |b|) element-wise.
fn assert_close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-5 * y.abs().max(1.0), "{what}[{i}]: {x} on the GPU, {y} on the CPU");
    }
}

#[test]
fn object_grid_on_the_gpu_equals_the_cpu() {
    let Some((gpu, _fp32)) = gpu() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(70);
    let (k, r, t) = scene(&mut rng, 4, 16);
    let on = |d: &Device| {
        let d_rays = rays(&k.to_device(d).unwrap(), 16).unwrap();
        values(&object_grid(&d_rays, &r.to_device(d).unwrap(), &t.to_device(d).unwrap(), 12).unwrap())
    };
    assert_close(&on(&gpu), &on(&Device::Cpu), "object grid");
}

#[test]
fn projector_on_the_gpu_equals_the_cpu_under_either_convention() {
    let Some((gpu, _fp32)) = gpu() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(71);
    let (k, r, t) = scene(&mut rng, 5, 24);
    let vol = volumes(&mut rng, 20);
    let index = Tensor::new(&[0u32, 1, 1, 0, 1], &Device::Cpu).unwrap();
    // The authors' ray grid: rays of unequal length, as their RoIAlign of a resized ray image gives.
    let scale = Tensor::rand(0.8f32, 1.2, (5, 24, 24, 1), &Device::Cpu).unwrap();
    let grid_rays = rays(&k, 24).unwrap().broadcast_mul(&scale).unwrap();
    for compat in [Compat::Dprost, Compat::Official] {
        let how = Projection::of(&compat.conventions(), DEFAULT_TAU);
        let base = if compat.is_dprost() { rays(&k, 24).unwrap() } else { grid_rays.clone() };
        let on = |d: &Device| {
            let v = VolumeStack::new(vol.rgb.to_device(d).unwrap(), vol.mask.to_device(d).unwrap()).unwrap();
            let to = |x: &Tensor| x.to_device(d).unwrap();
            let out = project_with(&v, &to(&index), &to(&base), &to(&r), &to(&t), 32, &how).unwrap();
            (values(&out.rgb), values(&out.hit), values(&out.depth_index))
        };
        let (gpu_out, cpu_out) = (on(&gpu), on(&Device::Cpu));
        let hits = cpu_out.1.iter().filter(|&&h| h > 0.5).count();
        assert!(hits > 100 && hits < cpu_out.1.len() - 100, "{compat:?}: a mix of hits ({hits}) and misses");
        assert_eq!(gpu_out.2, cpu_out.2, "{compat:?}: hit samples");
        assert_close(&gpu_out.0, &cpu_out.0, &format!("{compat:?}: render"));
        assert_eq!(gpu_out.1, cpu_out.1, "{compat:?}: hits");
    }
}

/// GM (to the nearest of `counts` candidates per sample, or to one GT pose each without) on `d` over
/// `size`² crops, weighted by `weights` and summed, with its gradients: (GM, dGM/dR, dGM/dt).
fn gm_on(
    d: &Device,
    cam: (&Tensor, &Tensor, &Tensor),
    gt: (&Tensor, &Tensor),
    counts: Option<&[usize]>,
    weights: &[f32],
    size: usize,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let to = |x: &Tensor| x.to_device(d).unwrap();
    let (k, r, t) = cam;
    let (rv, tv) = (Var::from_tensor(&to(r)).unwrap(), Var::from_tensor(&to(t)).unwrap());
    let d_rays = rays(&to(k), size).unwrap();
    let (pr, pt, gr, gt) = (rv.as_tensor(), tv.as_tensor(), to(gt.0), to(gt.1));
    let gm = match counts {
        None => grid_matching(&d_rays, pr, pt, &gr, &gt, 24),
        Some(counts) => grid_matching_min(&d_rays, pr, pt, &gr, &gt, counts, 24),
    }
    .unwrap();
    let weights = Tensor::new(weights, d).unwrap();
    let grads = (&gm * &weights).unwrap().sum_all().unwrap().backward().unwrap();
    let grad = |v: &Var| values(grads.get(v.as_tensor()).expect("gradient"));
    (values(&gm), grad(&rv), grad(&tv))
}

/// Asserts that GM and its gradients agree between the GPU (`g`) and the CPU (`c`).
fn assert_gm_close(g: &(Vec<f64>, Vec<f64>, Vec<f64>), c: &(Vec<f64>, Vec<f64>, Vec<f64>), what: &str) {
    assert_close(&g.0, &c.0, what);
    assert_close(&g.1, &c.1, &format!("{what}: dGM/dR"));
    assert_close(&g.2, &c.2, &format!("{what}: dGM/dt"));
}

#[test]
fn grid_matching_on_the_gpu_equals_the_cpu_in_value_and_gradient() {
    let Some((gpu, _fp32)) = gpu() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(72);
    let (k, r, t) = scene(&mut rng, 4, 16);
    let (_, r_gt, t_gt) = scene(&mut rng, 4, 16);
    let weights = [0.5f32, -1.0, 2.0, 1.5];
    let on = |d: &Device| gm_on(d, (&k, &r, &t), (&r_gt, &t_gt), None, &weights, 16);
    assert_gm_close(&on(&gpu), &on(&Device::Cpu), "GM");
}

#[test]
fn grid_matching_to_the_nearest_candidate_on_the_gpu_equals_the_cpu() {
    let Some((gpu, _fp32)) = gpu() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(73);
    let counts = [1usize, 3, 4, 2];
    let (k, r, t) = scene(&mut rng, 4, 16);
    let (r_gt, t_gt) = turned_candidates(&mut rng, &counts, 16, 90.0);
    let on = |d: &Device| gm_on(d, (&k, &r, &t), (&r_gt, &t_gt), Some(&counts), &[1.0; 4], 16);
    assert_gm_close(&on(&gpu), &on(&Device::Cpu), "GM to the nearest candidate");
}

#[test]
fn grid_matching_over_more_candidates_than_one_pass_holds_on_the_gpu_equals_the_cpu() {
    let Some((gpu, _fp32)) = gpu() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(74);
    // 181 candidates of 128² rays: their per-ray terms (2.9 MB each) take two passes of the CUDA op.
    let counts = [1usize, 60, 60, 60];
    let (k, r, t) = scene(&mut rng, 4, 128);
    let (r_gt, t_gt) = turned_candidates(&mut rng, &counts, 128, 6.0);
    let on = |d: &Device| gm_on(d, (&k, &r, &t), (&r_gt, &t_gt), Some(&counts), &[1.0; 4], 128);
    assert_gm_close(&on(&gpu), &on(&Device::Cpu), "GM over 181 candidates");
}

#[test]
fn training_steps_on_the_gpu_log_the_cpus_losses() {
    let Some((_gpu, _fp32)) = gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let mut config = support::tiny_train_config();
    config.data.objects = vec![1];
    config.run.log_every = 1;
    config.run.seed = 5;
    let losses = |device: &str| {
        let mut c = config.clone();
        c.run.device = device.to_string();
        let run = RunDir::create(&dir.path().join(device.replace(':', "-")), &c).unwrap();
        train(&c, &run, false, &TrainOptions { max_steps: Some(3), ..TrainOptions::default() }).unwrap();
        run.read_metrics()
            .unwrap()
            .into_iter()
            .filter_map(|m| match m {
                MetricsRecord::Train { loss, .. } => Some(loss),
                _ => None,
            })
            .collect::<Vec<f64>>()
    };
    let (on_gpu, on_cpu) = (losses("cuda:0"), losses("cpu"));
    assert_eq!(on_gpu.len(), 3);
    for (g, c) in on_gpu.iter().zip(&on_cpu) {
        assert!((g - c).abs() <= 1e-4 * c.abs(), "loss {g} on the GPU, {c} on the CPU");
    }
}

#[test]
fn gpu_tensors_keep_their_dtype_through_the_ops() {
    let Some((gpu, _fp32)) = gpu() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(73);
    let (k, r, t) = scene(&mut rng, 2, 8);
    let d_rays = rays(&k.to_device(&gpu).unwrap(), 8).unwrap();
    let grid = object_grid(&d_rays, &r.to_device(&gpu).unwrap(), &t.to_device(&gpu).unwrap(), 4).unwrap();
    assert_eq!(grid.dtype(), DType::F32);
    assert!(grid.device().is_cuda());
}

#[test]
fn resnet_gradients_on_the_gpu_match_the_cpu() {
    use candle_nn::{VarBuilder, VarMap};
    use dprost::nn::conv::ConvImpl;
    use dprost::nn::refiner::StageNet;
    use dprost::nn::resnet::{ResNetConfig, Stem};
    let Some((gpu, _fp32)) = gpu() else { return };
    let config = ResNetConfig { depth: 18, in_channels: 6, stem: Stem::Official3x3, conv: ConvImpl::Fused };
    let cpu_vars = VarMap::new();
    let cpu_net =
        StageNet::new(VarBuilder::from_varmap(&cpu_vars, DType::F32, &Device::Cpu), &config).unwrap();
    let gpu_vars = VarMap::new();
    let gpu_net = StageNet::new(VarBuilder::from_varmap(&gpu_vars, DType::F32, &gpu), &config).unwrap();
    let mut names: Vec<String> = cpu_vars.data().lock().unwrap().keys().cloned().collect();
    names.sort();
    for name in &names {
        let value = cpu_vars.data().lock().unwrap()[name].as_tensor().clone();
        let noisy = (&value + Tensor::randn(0f32, 0.01, value.dims(), &Device::Cpu).unwrap()).unwrap();
        cpu_vars.data().lock().unwrap()[name].set(&noisy).unwrap();
        gpu_vars.data().lock().unwrap()[name].set(&noisy.to_device(&gpu).unwrap()).unwrap();
    }
    let x = Tensor::rand(0f32, 1f32, (3, 6, 32, 32), &Device::Cpu).unwrap();
    let step = |net: &StageNet, vars: &VarMap, d: &Device| {
        let (rot, trans) = net.forward_t(&x.to_device(d).unwrap(), true).unwrap();
        let loss = (rot.sqr().unwrap().sum_all().unwrap() + trans.sqr().unwrap().sum_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let data = vars.data().lock().unwrap();
        names
            .iter()
            .filter(|n| !n.contains("running_"))
            .map(|n| values(grads.get(data[n].as_tensor()).expect("gradient")))
            .collect::<Vec<_>>()
    };
    let (g, c) = (step(&gpu_net, &gpu_vars, &gpu), step(&cpu_net, &cpu_vars, &Device::Cpu));
    for ((name, g), c) in names.iter().filter(|n| !n.contains("running_")).zip(&g).zip(&c) {
        assert_within_scale(g, c, 1e-3, &format!("{name}: gradients"));
    }
}

#[test]
fn convolutions_on_the_gpu_match_the_cpu_in_value_and_gradients() {
    use dprost::nn::conv::{conv2d, Conv2dConfig};
    use dprost::nn::conv_forward_grads::conv2d_forward_grads;
    let Some((gpu, _fp32)) = gpu() else { return };
    type Conv = fn(&Tensor, &Tensor, Conv2dConfig) -> candle_core::Result<Tensor>;
    let on_gpu: [(&str, Conv); 2] =
        [("im2col + cuBLAS", conv2d), ("gradients as forward convs", conv2d_forward_grads)];
    for (stride, padding, k) in [(1, 1, 3), (2, 1, 3), (2, 2, 3), (2, 0, 1), (2, 3, 7)] {
        let cfg = Conv2dConfig { stride, padding };
        let x = Tensor::rand(-1f32, 1f32, (2, 8, 17, 17), &Device::Cpu).unwrap();
        let w = Tensor::rand(-1f32, 1f32, (16, 8, k, k), &Device::Cpu).unwrap();
        let r = conv2d(&x, &w, cfg).unwrap().rand_like(-1.0, 1.0).unwrap();
        let run = |d: &Device, conv: Conv| {
            let var = |t: &Tensor| Var::from_tensor(&t.to_device(d).unwrap()).unwrap();
            let (xv, wv) = (var(&x), var(&w));
            let y = conv(&xv, &wv, cfg).unwrap();
            let grads = (&y * r.to_device(d).unwrap()).unwrap().sum_all().unwrap().backward().unwrap();
            let grad = |v: &Var| values(grads.get(v.as_tensor()).expect("gradient"));
            (values(&y), grad(&xv), grad(&wv))
        };
        let c = run(&Device::Cpu, conv2d);
        for (how, conv) in on_gpu {
            let g = run(&gpu, conv);
            for (name, g, c) in
                [("value", &g.0, &c.0), ("input gradient", &g.1, &c.1), ("weight gradient", &g.2, &c.2)]
            {
                assert_within_scale(
                    g,
                    c,
                    1e-5,
                    &format!("conv {k}×{k}/s{stride}/p{padding} ({how}), {name}"),
                );
            }
        }
    }
}

#[test]
fn tf32_gemms_on_the_gpu_stay_near_the_cpu_and_switch_back_to_full_precision() {
    use dprost::backend::{allow_tf32, tf32_allowed};
    use dprost::nn::conv::{conv2d, Conv2dConfig};
    let _only = PRECISION.write().unwrap_or_else(|e| e.into_inner());
    let Ok(gpu) = Device::new_cuda(0) else {
        return eprintln!("skipped: no CUDA device");
    };
    let cfg = Conv2dConfig { stride: 1, padding: 1 };
    let x = Tensor::rand(-1f32, 1f32, (4, 64, 32, 32), &Device::Cpu).unwrap();
    let w = Tensor::rand(-0.05f32, 0.05f32, (64, 64, 3, 3), &Device::Cpu).unwrap();
    let (a, b) =
        (Tensor::rand(-1f32, 1f32, (256, 512), &Device::Cpu).unwrap(), w.reshape((512, 72)).unwrap());
    let run = |d: &Device| {
        let to = |t: &Tensor| t.to_device(d).unwrap();
        (values(&conv2d(&to(&x), &to(&w), cfg).unwrap()), values(&to(&a).matmul(&to(&b)).unwrap()))
    };
    let cpu = run(&Device::Cpu);
    allow_tf32(true);
    assert!(tf32_allowed());
    let tf32 = run(&gpu);
    allow_tf32(false);
    assert!(!tf32_allowed());
    let full = run(&gpu);
    for (name, tf32, full, cpu) in [("conv", &tf32.0, &full.0, &cpu.0), ("matmul", &tf32.1, &full.1, &cpu.1)]
    {
        assert_within_scale(full, cpu, 1e-5, &format!("{name} in full precision after TF32"));
        // TF32 keeps 10 of f32's 23 mantissa bits of each factor: about 1e-3 relative a product.
        assert_within_scale(tf32, cpu, 1e-2, &format!("{name} with TF32"));
        let scale = cpu.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let apart = tf32.iter().zip(full).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(
            apart > 1e-5 * scale,
            "{name}: TF32 gave full precision's numbers (apart {apart}, scale {scale})"
        );
    }
}

#[test]
fn adam_on_the_gpu_gives_the_cpus_parameters_saves_them_and_names_a_nan() {
    use dprost::nn::adam::{Adam, AdamConfig};
    let Some((gpu, _fp32)) = gpu() else { return };
    let cfg = AdamConfig { lr: 3e-3, ..AdamConfig::default() };
    let start = Tensor::randn(0f32, 1.0, (40, 9), &Device::Cpu).unwrap();
    let grads: Vec<Tensor> =
        (0..3).map(|_| Tensor::randn(0f32, 1e-2, (40, 9), &Device::Cpu).unwrap()).collect();
    // The gradient of Σ w·g is g.
    let steps = |adam: &mut Adam, var: &Var, grads: &[Tensor]| {
        for g in grads {
            let g = g.to_device(var.device()).unwrap();
            adam.step(&(var.as_tensor() * g).unwrap().sum_all().unwrap().backward().unwrap()).unwrap();
        }
    };
    let on = |d: &Device| {
        let var = Var::from_tensor(&start.to_device(d).unwrap()).unwrap();
        let adam = Adam::new(vec![("w".into(), var.clone())], cfg).unwrap();
        (var, adam)
    };
    let ((gpu_var, mut gpu_adam), (cpu_var, mut cpu_adam)) = (on(&gpu), on(&Device::Cpu));
    steps(&mut gpu_adam, &gpu_var, &grads[..2]);
    steps(&mut cpu_adam, &cpu_var, &grads[..2]);
    assert_eq!(values(gpu_var.as_tensor()), values(cpu_var.as_tensor()), "after two steps");
    // The GPU's state, saved and loaded on the CPU, goes on as the CPU's own.
    let dir = tempfile::tempdir().unwrap();
    gpu_adam.save(&dir.path().join("adam.safetensors")).unwrap();
    let (resumed_var, mut resumed) = on(&Device::Cpu);
    resumed_var.set(cpu_var.as_tensor()).unwrap();
    resumed.load(&dir.path().join("adam.safetensors")).unwrap();
    steps(&mut resumed, &resumed_var, &grads[2..]);
    steps(&mut cpu_adam, &cpu_var, &grads[2..]);
    steps(&mut gpu_adam, &gpu_var, &grads[2..]);
    assert_eq!(values(resumed_var.as_tensor()), values(cpu_var.as_tensor()), "resumed from the GPU's state");
    assert_eq!(values(gpu_var.as_tensor()), values(cpu_var.as_tensor()), "after three steps");
    // A NaN in the gradient is an error naming the parameter.
    let nan = Tensor::full(f32::NAN, (40, 9), &Device::Cpu).unwrap();
    let (var, mut adam) = on(&gpu);
    let err = adam
        .step(
            &(var.as_tensor() * nan.to_device(&gpu).unwrap()).unwrap().sum_all().unwrap().backward().unwrap(),
        )
        .unwrap_err();
    assert!(err.to_string().contains("the gradient of w"), "{err}");
}

#[test]
fn batch_norm_and_relu_on_the_gpu_equal_the_cpu_in_value_gradients_and_running_statistics() {
    use candle_nn::{VarBuilder, VarMap};
    use dprost::nn::batch_norm::{BatchNorm2d, Tail};
    let Some((gpu, _fp32)) = gpu() else { return };
    let x = (Tensor::randn(0f32, 1.0, (3, 4, 9, 7), &Device::Cpu).unwrap() + 20.0).unwrap();
    let residual = Tensor::randn(0f32, 1.0, (3, 4, 9, 7), &Device::Cpu).unwrap();
    let g = Tensor::randn(0f32, 1.0, (3, 4, 9, 7), &Device::Cpu).unwrap();
    let on = |d: &Device, train: bool| {
        let vm = VarMap::new();
        let bn = BatchNorm2d::new(VarBuilder::from_varmap(&vm, DType::F32, d), 4).unwrap();
        vm.data().lock().unwrap()["weight"].set(&Tensor::new(&[0.5f32, 1.5, -1.0, 2.0], d).unwrap()).unwrap();
        let (xv, rv) = (Var::from_tensor(&x.to_device(d).unwrap()).unwrap(), residual.to_device(d).unwrap());
        let y = bn.forward_tail(xv.as_tensor(), train, Tail::AddRelu(&rv)).unwrap();
        let relu = dprost::nn::activation::relu(&y.affine(1.0, -0.5).unwrap()).unwrap();
        let grads = (&relu * g.to_device(d).unwrap()).unwrap().sum_all().unwrap().backward().unwrap();
        let data = vm.data().lock().unwrap();
        let grad = |t: &Tensor| values(grads.get(t).expect("gradient"));
        let stats = [values(data["running_mean"].as_tensor()), values(data["running_var"].as_tensor())];
        (
            values(&relu),
            grad(xv.as_tensor()),
            grad(data["weight"].as_tensor()),
            grad(data["bias"].as_tensor()),
            stats,
        )
    };
    for train in [true, false] {
        let (g, c) = (on(&gpu, train), on(&Device::Cpu, train));
        assert_close(&g.0, &c.0, &format!("BatchNorm + ReLU (train {train}): value"));
        assert_close(&g.1, &c.1, &format!("BatchNorm + ReLU (train {train}): input gradient"));
        assert_close(&g.2, &c.2, &format!("BatchNorm + ReLU (train {train}): weight gradient"));
        assert_close(&g.3, &c.3, &format!("BatchNorm + ReLU (train {train}): bias gradient"));
        assert_close(&g.4[0], &c.4[0], &format!("BatchNorm (train {train}): running mean"));
        assert_close(&g.4[1], &c.4[1], &format!("BatchNorm (train {train}): running variance"));
    }
}

#[test]
fn max_pool_on_the_gpu_equals_the_cpu_in_value_and_gradient() {
    use dprost::nn::pool::max_pool2d;
    let Some((gpu, _fp32)) = gpu() else { return };
    let x = Tensor::randn(0f32, 1.0, (2, 3, 17, 16), &Device::Cpu).unwrap().relu().unwrap();
    for (k, stride, pad) in [(3, 2, 1), (2, 2, 0), (3, 1, 1)] {
        let on = |d: &Device| {
            let xv = Var::from_tensor(&x.to_device(d).unwrap()).unwrap();
            let y = max_pool2d(xv.as_tensor(), k, stride, pad).unwrap();
            let g = y.to_device(&Device::Cpu).unwrap().cos().unwrap().to_device(d).unwrap();
            let grads = (&y * g).unwrap().sum_all().unwrap().backward().unwrap();
            (values(&y), values(grads.get(xv.as_tensor()).expect("gradient")))
        };
        let (g, c) = (on(&gpu), on(&Device::Cpu));
        assert_close(&g.0, &c.0, &format!("max-pool {k}×{k}/{stride}/{pad}: value"));
        assert_close(&g.1, &c.1, &format!("max-pool {k}×{k}/{stride}/{pad}: input gradient"));
    }
}

/// A failed allocation on a CUDA device, wrapped as candle wraps the driver's errors, is read as running out
/// of memory (no GPU needed).
#[cfg(feature = "cuda")]
#[test]
fn a_cuda_allocation_failure_reads_as_out_of_memory() {
    use candle_core::cuda_backend::cudarc::driver::{sys::CUresult, DriverError};
    use candle_core::cuda_backend::WrapErr;
    use dprost::backend::memory::{is_out_of_memory, name_sizes_on_out_of_memory};
    let failed: Result<(), DriverError> = Err(DriverError(CUresult::CUDA_ERROR_OUT_OF_MEMORY));
    let err = dprost::Error::Candle(failed.w().unwrap_err());
    assert!(is_out_of_memory(&err), "{err}");
    let named = name_sizes_on_out_of_memory(err, &Device::Cpu, "--batch-size", "a batch of 64 crops");
    assert!(named.to_string().starts_with("--batch-size: a batch of 64 crops ran out of"), "{named}");
    let other: Result<(), DriverError> = Err(DriverError(CUresult::CUDA_ERROR_INVALID_VALUE));
    assert!(!is_out_of_memory(&dprost::Error::Candle(other.w().unwrap_err())));
}
