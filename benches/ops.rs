//! Grid generator, GM loss and projector at the paper's sizes (B = 14, 128×128 crops, N_z = 64, S = 128)
//! on the CPU, f32. Prints median/min wall time and peak heap per measurement and, measured in the same run,
//! the speed-up of each fused kernel over its plain-op twin (`*_slow`, what other devices run), and the
//! cost of the symmetric GM loss with K = 2, 4, 36 and 360 GT candidates per sample against K = 1, with the
//! prediction near a candidate or anywhere, and against K separate one-candidate passes.
//! Paper anchors (RTX 2080 Ti, per refinement step): grid generator 0.22 ms, projector 2.06 ms. Then the
//! network's fused layers at ResNet34's sizes for B 128-px crops (BatchNorm with its residual and ReLU, a 3×3
//! convolution, max-pool, ReLU; forward + backward) against their plain-op forms (candle's conv2d for the
//! convolution), and the fused Adam over ResNet34's weights against candle's AdamW.
//!
//! `cargo bench --bench ops [-- SECTION]` runs every section, or those whose name contains SECTION: `grid`,
//! `gm`, `symmetric-gm`, `projector`, `layers` (environment: `DPROST_BENCH_BATCH` overrides B,
//! `DPROST_BENCH_DEVICE=cuda:0` runs it on a GPU with a `--features cuda` build). With `OFFICIAL_PYTHON`,
//! `DPROST_AUTHORS` and `PYTORCH3D` set (see `common::official`), the authors' own grid generator, projector and GM loss are timed at the
//! same sizes on the same device afterwards (`scripts/bench_official_step.py --parts ops`), and each fused
//! op's speed is printed as a multiple of theirs.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use candle_core::{DType, Device, Tensor, Var};
use dprost::ops::grid::{object_grid, object_grid_slow, rays};
use dprost::ops::loss::{grid_matching, grid_matching_min, grid_matching_slow};
use dprost::ops::projector::{project, project_slow, VolumeStack, DEFAULT_TAU};

const SIZE: usize = 128;
const N_Z: usize = 64;
const S: usize = 128;
/// Two objects in the batch, so the per-sample volume index is exercised.
const VOLUMES: usize = 2;

/// Ellipsoids with a linear colour field: the rays that meet them stop about a third of the way in.
fn volume(device: &Device) -> dprost::Result<VolumeStack> {
    let mut mask = vec![0f32; VOLUMES * S * S * S];
    let mut rgb = vec![0f32; VOLUMES * 3 * S * S * S];
    let c = |i: usize| -1.0 + (2 * i + 1) as f32 / S as f32;
    for v in 0..VOLUMES {
        let axes = [0.9 - 0.1 * v as f32, 0.7, 0.55];
        for z in 0..S {
            for y in 0..S {
                for x in 0..S {
                    let p = [c(x), c(y), c(z)];
                    let q: f32 = (0..3).map(|a| (p[a] / axes[a]).powi(2)).sum();
                    let o = (z * S + y) * S + x;
                    mask[v * S * S * S + o] = if q <= 1.0 { 1.0 } else { 0.0 };
                    for ch in 0..3 {
                        rgb[(v * 3 + ch) * S * S * S + o] = 0.5 + 0.4 * p[ch];
                    }
                }
            }
        }
    }
    VolumeStack::new(
        Tensor::from_vec(rgb, (VOLUMES, 3, S, S, S), device)?,
        Tensor::from_vec(mask, (VOLUMES, S, S, S), device)?,
    )
}

/// B poses near the optical axis and crop intrinsics in which the unit sphere fills ~90 % of the crop.
fn poses(b: usize, device: &Device) -> dprost::Result<(Tensor, Tensor, Tensor)> {
    let mut r = Vec::new();
    let mut t = Vec::new();
    let mut k = Vec::new();
    for i in 0..b {
        let a = 0.3 * i as f32;
        let (s, c) = a.sin_cos();
        r.extend([c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c]);
        let (tx, ty, tz) = (0.05 * i as f32 - 0.3, 0.1, 6.0 + 0.2 * i as f32);
        t.extend([tx, ty, tz]);
        let f = 0.45 * SIZE as f32 * tz;
        let half = SIZE as f32 / 2.0;
        k.extend([f, 0.0, half - f * tx / tz, 0.0, f, half - f * ty / tz, 0.0, 0.0, 1.0]);
    }
    Ok((
        Tensor::from_vec(r, (b, 3, 3), device)?,
        Tensor::from_vec(t, (b, 3), device)?,
        Tensor::from_vec(k, (b, 3, 3), device)?,
    ))
}

/// Rotations about the model's z axis by `angle` (radians), `[n,3,3]` f32: the turns of a continuous
/// symmetry.
fn turns(angles: &[f32], device: &Device) -> dprost::Result<Tensor> {
    let m: Vec<f32> = angles
        .iter()
        .flat_map(|a| {
            let (s, c) = a.sin_cos();
            [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]
        })
        .collect();
    Ok(Tensor::from_vec(m, (angles.len(), 3, 3), device)?)
}

/// The GM loss (fwd + bwd) of an object with a K-fold symmetry about its z axis, for K = 1, 2, 4, 36 and 360
/// (a continuous symmetry at 1°, as `loss.continuous_steps` defaults to): the
/// fused op in one pass against K = 1, and against K one-candidate passes and a minimum. The GT is the
/// prediction turned by a third of a step about z and tilted by 10° ("near": the nearest candidate is 10°
/// off, as once training has converged) or rotated at random ("anywhere", as at the start of training).
fn symmetric_gm(d: &Tensor, r: &Tensor, t: &Tensor, b: usize) -> dprost::Result<()> {
    let device = d.device();
    let (r_var, t_var) = (Var::from_tensor(r)?, Var::from_tensor(t)?);
    let t_gt = (t + 0.05)?;
    let tilt = {
        let a = 10f32.to_radians();
        let (s, c) = a.sin_cos();
        Tensor::from_vec(vec![1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c], (1, 3, 3), device)?.repeat((b, 1, 1))?
    };
    let random: Vec<f32> = (0..b)
        .flat_map(|i| {
            let (a, e) = (1.7 * i as f32 + 0.4, 0.9 * i as f32 - 1.1);
            let (sa, ca) = a.sin_cos();
            let (se, ce) = e.sin_cos();
            [ca, -sa * ce, sa * se, sa, ca * ce, -ca * se, 0.0, se, ce]
        })
        .collect();
    let random = Tensor::from_vec(random, (b, 3, 3), device)?;
    for (scenario, base) in [("near", r.matmul(&tilt)?), ("anywhere", random)] {
        let mut one = None;
        for k in [1usize, 2, 4, 36, 360] {
            let step = std::f32::consts::TAU / k as f32;
            let angles: Vec<f32> = (0..k).map(|j| j as f32 * step + step / 3.0).collect();
            // Row after row: sample i's GT rotation composed with each turn.
            let r_gt = base.unsqueeze(1)?.broadcast_mul(&Tensor::ones((1, k, 1, 1), DType::F32, device)?)?;
            let r_gt = r_gt.reshape((b * k, 3, 3))?.matmul(&turns(&angles, device)?.repeat((b, 1, 1))?)?;
            let t_gt = t_gt.unsqueeze(1)?.repeat((1, k, 1))?.reshape((b * k, 3))?;
            let counts = vec![k; b];
            let fused = common::measure_on(
                device,
                &format!("symmetric GM fwd + bwd, K = {k}, {scenario}"),
                5,
                || {
                    let loss = grid_matching_min(
                        d,
                        r_var.as_tensor(),
                        t_var.as_tensor(),
                        &r_gt,
                        &t_gt,
                        &counts,
                        N_Z,
                    )
                    .expect("gm");
                    loss.mean_all().expect("mean").backward().expect("backward");
                },
            );
            let base_ms = *one.get_or_insert(fused.median_ms);
            println!("  K = {k}, {scenario}: {:.2}× the time of K = 1", fused.median_ms / base_ms);
            if k == 36 {
                let passes = common::measure_on(
                    device,
                    &format!("  the same as {k} one-candidate passes + min"),
                    2,
                    || {
                        let each: Vec<Tensor> = (0..k)
                            .map(|j| {
                                let pick = Tensor::from_vec(
                                    (0..b as u32).map(|i| i * k as u32 + j as u32).collect::<Vec<_>>(),
                                    b,
                                    device,
                                )
                                .expect("idx");
                                grid_matching(
                                    d,
                                    r_var.as_tensor(),
                                    t_var.as_tensor(),
                                    &r_gt.index_select(&pick, 0).expect("r"),
                                    &t_gt.index_select(&pick, 0).expect("t"),
                                    N_Z,
                                )
                                .expect("gm")
                            })
                            .collect();
                        let min = Tensor::stack(&each, 0).and_then(|x| x.min(0)).expect("min");
                        min.mean_all().expect("mean").backward().expect("backward");
                    },
                );
                println!(
                    "  one screened pass vs {k} passes: {:.1}× faster",
                    passes.median_ms / fused.median_ms
                );
            }
        }
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    dprost::util::threads::candle_ops_on_the_calling_thread();
    let device = common::device();
    let b: usize = std::env::var("DPROST_BENCH_BATCH").ok().and_then(|v| v.parse().ok()).unwrap_or(14);
    println!(
        "B = {b}, crop {SIZE}×{SIZE}, N_z = {N_Z}, S = {S}, {VOLUMES} volumes, f32, {} rayon threads",
        rayon::current_num_threads()
    );
    let vol = volume(&device)?;
    let (r, t, k) = poses(b, &device)?;
    let index = Tensor::from_vec((0..b as u32).map(|i| i % VOLUMES as u32).collect::<Vec<_>>(), b, &device)?;

    let only: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let section = |name: &str| only.as_deref().is_none_or(|f| name.contains(f));

    let mut fused = Vec::new();
    if section("grid") {
        fused.push(("grid generator", "authors' grid generator", grid_section(&k, &r, &t)?));
    }
    let d = rays(&k, SIZE)?;
    if section("gm") {
        fused.push(("GM loss fwd + bwd", "authors' GM loss", gm_section(&d, &r, &t)?));
    }
    if section("symmetric-gm") {
        symmetric_gm(&d, &r, &t, b)?;
    }
    if section("projector") {
        fused.push(("projector", "authors' projector", projector_section(&vol, &index, &d, &r, &t, b)?));
    }
    if section("layers") {
        layers_section(b, &device)?;
    }
    if fused.is_empty() {
        return Ok(());
    }
    let batch = b.to_string();
    if let Some(text) = common::official(&device, &["--parts", "ops", "--batch", &batch, "--reps", "5"])? {
        for (name, label, ours) in fused {
            let theirs = common::official_median(&text, label)?;
            println!(
                "fused {name} vs the authors' PyTorch on the same device: {:.3} ms vs {theirs:.3} ms, {:.1}× their speed",
                ours.median_ms,
                theirs / ours.median_ms
            );
        }
    }
    Ok(())
}

/// The speed-up and peak memory of `new` over `old`.
fn ratio(old: &common::Measurement, new: &common::Measurement) -> String {
    format!(
        "{:.1}× faster, peak memory {:.1} → {:.1} MiB",
        old.median_ms / new.median_ms,
        old.peak_mib,
        new.peak_mib
    )
}

/// The grid generator, fused against plain ops; the fused measurement.
fn grid_section(k: &Tensor, r: &Tensor, t: &Tensor) -> dprost::Result<common::Measurement> {
    let grid_slow = common::measure_on(k.device(), "grid generator (rays + grid), plain ops", 10, || {
        let d = rays(k, SIZE).expect("rays");
        object_grid_slow(&d, r, t, N_Z).expect("grid");
    });
    let grid_time = common::measure_on(k.device(), "grid generator (rays + grid), fused kernel", 10, || {
        let d = rays(k, SIZE).expect("rays");
        object_grid(&d, r, t, N_Z).expect("grid");
    });
    println!("fused grid vs plain ops: {}", ratio(&grid_slow, &grid_time));
    println!("vs paper GPU anchor: fused grid {:.0}× the 0.22 ms", grid_time.median_ms / 0.22);
    Ok(grid_time)
}

/// The one-pose GM loss (fwd + bwd), fused against plain ops; the fused measurement.
fn gm_section(d: &Tensor, r: &Tensor, t: &Tensor) -> dprost::Result<common::Measurement> {
    let t_gt = (t + 0.05)?;
    let (r_var, t_var) = (Var::from_tensor(r)?, Var::from_tensor(t)?);
    type Gm = fn(&Tensor, &Tensor, &Tensor, &Tensor, &Tensor, usize) -> dprost::Result<Tensor>;
    let gm = |f: Gm| {
        let loss = f(d, r_var.as_tensor(), t_var.as_tensor(), r, &t_gt, N_Z).expect("gm");
        loss.mean_all().expect("mean").backward().expect("backward");
    };
    let gm_slow =
        common::measure_on(d.device(), "GM loss fwd + bwd, plain ops (both grids built)", 3, || {
            gm(grid_matching_slow)
        });
    let gm_fused =
        common::measure_on(d.device(), "GM loss fwd + bwd, fused from the poses (no grid)", 10, || {
            gm(grid_matching)
        });
    println!("fused GM vs plain ops: {}", ratio(&gm_slow, &gm_fused));
    Ok(gm_fused)
}

/// The projector forward, fused against plain ops; the fused measurement.
fn projector_section(
    vol: &VolumeStack,
    index: &Tensor,
    d: &Tensor,
    r: &Tensor,
    t: &Tensor,
    b: usize,
) -> dprost::Result<common::Measurement> {
    let render = project(vol, index, d, r, t, N_Z, DEFAULT_TAU)?;
    let hits = render.hit.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    println!("{:.1} % of rays hit", 100.0 * hits / (b * SIZE * SIZE) as f64);
    let slow = project_slow(vol, index, d, r, t, N_Z, DEFAULT_TAU)?;
    let differ = slow.depth_index.ne(&render.depth_index)?.to_dtype(DType::F64)?.sum_all()?;
    println!(
        "fused vs plain-op projector: {} of {} rays with another hit sample",
        differ.to_scalar::<f64>()?,
        b * SIZE * SIZE
    );
    let proj_fused =
        common::measure_on(d.device(), "projector forward, fused from the pose (no grid)", 10, || {
            project(vol, index, d, r, t, N_Z, DEFAULT_TAU).expect("fused");
        });
    let proj_slow = common::measure_on(d.device(), "projector forward, plain ops (grid built)", 3, || {
        project_slow(vol, index, d, r, t, N_Z, DEFAULT_TAU).expect("slow");
    });
    println!("fused projector vs plain ops: {}", ratio(&proj_slow, &proj_fused));
    println!(
        "vs paper GPU anchor: fused projector (grid points included) {:.0}× the 2.06 ms",
        proj_fused.median_ms / 2.06
    );
    Ok(proj_fused)
}

/// Forward + backward of `f` on `x`, with the sum of its output as the loss.
fn fwd_bwd(x: &Var, f: impl Fn(&Tensor) -> candle_core::Result<Tensor>) {
    f(x.as_tensor()).and_then(|y| y.sum_all()).and_then(|l| l.backward()).expect("forward + backward");
}

/// The network's layers at ResNet34's sizes for `b` 128-px crops (the BasicBlock tail at layer 1, the stem's
/// max-pool and ReLU), fused against plain ops, and one Adam step over ResNet34's weights against candle's AdamW.
fn layers_section(b: usize, device: &Device) -> anyhow::Result<()> {
    use candle_nn::{Optimizer, ParamsAdamW, VarBuilder, VarMap};
    use dprost::nn::adam::{Adam, AdamConfig};
    use dprost::nn::batch_norm::{BatchNorm2d, Tail};
    use dprost::nn::conv::{conv2d, conv2d_slow, Conv2dConfig, ConvImpl};
    use dprost::nn::pool::{max_pool2d, max_pool2d_slow};
    use dprost::nn::refiner::StageNet;
    use dprost::nn::resnet::{ResNetConfig, Stem};
    let vm = VarMap::new();
    let bn = BatchNorm2d::new(VarBuilder::from_varmap(&vm, DType::F32, device), 64)?;
    let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, 64, 32, 32), device)?)?;
    let residual = Tensor::randn(0f32, 1.0, (b, 64, 32, 32), device)?;
    let label = "BatchNorm + residual + ReLU fwd + bwd, [B,64,32,32]";
    let slow = common::measure_on(device, &format!("{label}, plain ops"), 5, || {
        fwd_bwd(&x, |x| bn.forward_tail_slow(x, true, Tail::AddRelu(&residual)))
    });
    let fused = common::measure_on(device, &format!("{label}, fused"), 10, || {
        fwd_bwd(&x, |x| bn.forward_tail(x, true, Tail::AddRelu(&residual)))
    });
    println!("fused BatchNorm vs plain ops: {}", ratio(&slow, &fused));
    let w = Var::from_tensor(&(Tensor::randn(0f32, 1.0, (64, 64, 3, 3), device)? * 0.05)?)?;
    let cfg = Conv2dConfig { stride: 1, padding: 1 };
    let label = "conv 3×3, 64 → 64 channels, fwd + bwd (input and weight), [B,64,32,32]";
    let slow = common::measure_on(device, &format!("{label}, candle's conv2d"), 5, || {
        fwd_bwd(&x, |x| conv2d_slow(x, &w, cfg))
    });
    let fused =
        common::measure_on(device, &format!("{label}, fused"), 10, || fwd_bwd(&x, |x| conv2d(x, &w, cfg)));
    println!("fused conv vs plain ops (candle's conv2d): {}", ratio(&slow, &fused));
    let stem = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, 64, 64, 64), device)?.relu()?)?;
    let label = "max-pool 3×3/2, padding 1, fwd + bwd, [B,64,64,64]";
    let slow = common::measure_on(device, &format!("{label}, plain ops"), 5, || {
        fwd_bwd(&stem, |x| max_pool2d_slow(x, 3, 2, 1))
    });
    let fused = common::measure_on(device, &format!("{label}, fused"), 10, || {
        fwd_bwd(&stem, |x| max_pool2d(x, 3, 2, 1))
    });
    println!("fused max-pool vs plain ops: {}", ratio(&slow, &fused));
    let label = "ReLU fwd + bwd, [B,64,64,64]";
    let slow =
        common::measure_on(device, &format!("{label}, candle's relu"), 10, || fwd_bwd(&stem, |x| x.relu()));
    let fused = common::measure_on(device, &format!("{label}, fused"), 10, || {
        fwd_bwd(&stem, dprost::nn::activation::relu)
    });
    println!("fused ReLU vs plain ops: {}", ratio(&slow, &fused));

    let vm = VarMap::new();
    let config = ResNetConfig { depth: 34, in_channels: 6, stem: Stem::Official3x3, conv: ConvImpl::Fused };
    let net = StageNet::new(VarBuilder::from_varmap(&vm, DType::F32, device), &config)?;
    let input = Tensor::randn(0f32, 1.0, (b, 6, 128, 128), device)?;
    let (rot, trans) = net.forward_t(&input, true)?;
    let grads = (rot.sqr()?.sum_all()? + trans.sqr()?.sum_all()?)?.backward()?;
    let vars = common::trainable(&vm)?;
    let count: usize = vars.iter().map(|(_, v)| v.elem_count()).sum();
    let label =
        format!("Adam step over ResNet34's {} tensors ({:.1} M weights)", vars.len(), count as f64 / 1e6);
    let mut adamw = candle_nn::AdamW::new(
        vars.iter().map(|(_, v)| v.clone()).collect(),
        ParamsAdamW { lr: 1e-4, weight_decay: 0.0, ..Default::default() },
    )?;
    let slow = common::measure_on(device, &format!("{label}, candle's AdamW"), 5, || {
        adamw.step(&grads).expect("AdamW")
    });
    let mut adam = Adam::new(vars, AdamConfig { lr: 1e-4, ..AdamConfig::default() })?;
    let fused =
        common::measure_on(device, &format!("{label}, fused"), 10, || adam.step(&grads).expect("Adam"));
    println!("fused Adam vs plain ops (candle's AdamW): {}", ratio(&slow, &fused));
    Ok(())
}
