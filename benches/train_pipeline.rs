//! The whole training step of the cascade at the paper's sizes (batch 14 = 7 real + 7 PBR, 128-px crops,
//! N_z 64, a 128³ reference, two ResNet34 stages): samples/s and the share of a step spent in data
//! loading, the rays, the projector (which computes the grid points as it marches), the networks' forward,
//! and loss + backward + Adam (training's own step, `train::checked_step`, with its one read of the loss and
//! its checks); the loader's production rate against the step's consumption rate; inference latency per
//! stage at batch 1.
//!
//! `cargo bench --bench train_pipeline` (data: the demo dataset under data/demo, made if missing; the
//! reference is a synthetic 128³ ball, since the projector's cost does not depend on its colours).
//! `TRAIN_PIPELINE_ITERS` (default 2) sets the measured iterations of the slow parts,
//! `TRAIN_PIPELINE_BACKBONE=resnet18` and `TRAIN_PIPELINE_CROP=64` give the demo's sizes.
//! `TRAIN_PIPELINE_FORWARD_GRADS=1` also times the step with candle's convolution and its gradients as forward
//! convolutions (`ConvImpl::ForwardGrads`) against the default (dprost's im2col + cuBLAS on a GPU); on by
//! default on a GPU.
//!
//! The authors' PyTorch step as the baseline, in the same run and on the same device, at the paper's sizes
//! (ResNet34, 128-px crops): set `OFFICIAL_PYTHON`, `DPROST_AUTHORS` and `PYTORCH3D` (see
//! `common::official`); `scripts/bench_official_step.py` then times their training step right after dprost's,
//! and the ratio is printed.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use dprost::config::{Backbone, LossConfig, ModelConfig, SplitConfig, TrainConfig};
use dprost::data::{make_batch, plan_epoch, BatchTensors, Loader, TrainingSet};
use dprost::model::init::seeded_var_builder;
use dprost::model::{Cascade, CascadeInput, Renderer};
use dprost::nn::adam::{Adam, AdamConfig};
use dprost::nn::conv::ConvImpl;
use dprost::ops::grid::rays;
use dprost::ops::projector::{project, VolumeStack};
use dprost::train::{checked_step, StepLoss};
use std::sync::Arc;
use std::time::Instant;

fn env(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

/// A ball of radius 0.9 in an S³ volume, coloured by position.
fn ball(s: usize, device: &Device) -> anyhow::Result<VolumeStack> {
    let c = |i: usize| -1.0 + (2 * i + 1) as f32 / s as f32;
    let mut mask = vec![0f32; s * s * s];
    let mut rgb = vec![0f32; 3 * s * s * s];
    for z in 0..s {
        for y in 0..s {
            for x in 0..s {
                let i = (z * s + y) * s + x;
                if c(x).powi(2) + c(y).powi(2) + c(z).powi(2) < 0.81 {
                    mask[i] = 1.0;
                    for (ch, v) in [c(x), c(y), c(z)].into_iter().enumerate() {
                        rgb[ch * s * s * s + i] = 0.5 + 0.5 * v;
                    }
                }
            }
        }
    }
    Ok(VolumeStack::new(
        Tensor::from_vec(rgb, (1, 3, s, s, s), device)?,
        Tensor::from_vec(mask, (1, s, s, s), device)?,
    )?)
}

fn main() -> anyhow::Result<()> {
    // As the binary runs: candle's element-wise ops on the calling thread.
    dprost::util::threads::candle_ops_on_the_calling_thread();
    let device = common::device();
    println!("device: {device:?}");
    let iters: usize = env("TRAIN_PIPELINE_ITERS", "2").parse()?;
    let crop: usize = env("TRAIN_PIPELINE_CROP", "128").parse()?;
    let backbone = if env("TRAIN_PIPELINE_BACKBONE", "resnet34") == "resnet18" {
        Backbone::Resnet18
    } else {
        Backbone::Resnet34
    };
    let (n_z, s_ref) = (64, 128);
    let dir = dprost::synth::ensure_demo_data(
        &dprost::synth::default_demo_dir(),
        &dprost::synth::SynthConfig::demo_default(),
        "the demo data",
    )?;
    let mut config = TrainConfig::default();
    config.data.root = dir;
    config.data.real = SplitConfig { split: "train".into(), ..SplitConfig::default() };
    config.data.pbr = SplitConfig { split: "train_pbr".into(), ..SplitConfig::default() };
    config.data.crop_size = crop;
    config.model = ModelConfig { backbone, n_z, ..ModelConfig::default() };
    let batch = config.batch_size();
    println!(
        "paper sizes: batch {batch} (7 + 7), crop {crop}, N_z {n_z}, reference {s_ref}³, 2 × {backbone:?}"
    );
    let set = Arc::new(TrainingSet::open(&config.data, 0, 0.0)?);
    let plans = plan_epoch(&set, &config.data, 0, 0);

    let load = common::measure_on(&device, "data: load + crop one batch (1 thread)", 5, || {
        make_batch(&set, &config.data, 0, &plans[1], true).map(|_| ()).unwrap_or(());
    });
    let samples = make_batch(&set, &config.data, 0, &plans[0], true)?.samples;
    let mut b = BatchTensors::new(&samples, None, &device)?;
    b.input.obj_index = Tensor::zeros(batch, candle_core::DType::U32, &candle_core::Device::Cpu)?;
    let vol = ball(s_ref, &device)?;
    let cascade_rays = rays(&b.input.k_crop, crop)?;
    let varmap = VarMap::new();
    // Every cascade built so shares the variables of `varmap`.
    let cascade_with = |conv| {
        let renderer = Renderer::Volume {
            volume: vol.clone(),
            slow: false,
            projection: dprost::ops::projector::Projection::dprost(0.5),
        };
        Cascade::with_conv(seeded_var_builder(&varmap, 0, &device), &config.model, crop, renderer, conv)
    };
    let cascade = cascade_with(ConvImpl::Fused)?;
    let (r0, t0) = cascade.initial_pose(&b.input)?;
    let grid = common::measure_on(&device, "rays, batch 14", 5, || {
        drop(rays(&b.input.k_crop, crop));
    });
    let proj =
        common::measure_on(&device, "projector from the pose (grid points on the fly), batch 14", 3, || {
            drop(project(&vol, &b.input.obj_index, &cascade_rays, &r0, &t0, n_z, 0.5));
        });
    let fwd = common::measure_on(&device, "cascade forward (2 stages, train mode)", iters, || {
        drop(cascade.forward(&b.input, true));
    });
    let mut adam = Adam::new(common::trainable(&varmap)?, AdamConfig { lr: 1e-4, ..AdamConfig::default() })?;
    let loss_cfg = LossConfig::default();
    // Training's own step: its reads of the loss and checks included.
    let step_loss = StepLoss { config: &loss_cfg, n_z, points: None };
    let mut step = |cascade: &Cascade| drop(checked_step(cascade, &mut adam, &b, &step_loss).expect("step"));
    let full =
        common::measure_on(&device, "training step: fwd + loss + bwd + Adam", iters, || step(&cascade));
    let forward_grads = env("TRAIN_PIPELINE_FORWARD_GRADS", if device.is_cuda() { "1" } else { "0" }) == "1";
    let other = if forward_grads {
        // The same variables, and the same optimiser, with the other convolution.
        let other = cascade_with(ConvImpl::ForwardGrads)?;
        let label = "training step, conv gradients as forward convs: fwd + loss + bwd + Adam";
        let other = common::measure_on(&device, label, iters, || step(&other));
        println!(
            "conv gradients as forward convs: {:.2}× the default step's time",
            other.median_ms / full.median_ms
        );
        Some(other)
    } else {
        None
    };
    let step_ms = full.median_ms + load.median_ms;
    println!(
        "training samples/s at batch {batch}: {:.2} (data on the training thread), {:.2} (data prefetched)",
        batch as f64 * 1e3 / step_ms,
        batch as f64 * 1e3 / full.median_ms
    );
    let paper_sizes = crop == 128 && matches!(backbone, Backbone::Resnet34);
    let (batch_arg, reps_arg) = (batch.to_string(), iters.max(1).to_string());
    let args = ["--parts", "step", "--batch", &batch_arg, "--reps", &reps_arg];
    let official = if paper_sizes { common::official(&device, &args)? } else { None };
    if let Some(text) = official {
        let theirs = common::official_median(&text, &format!("authors' step, batch {batch}"))?;
        println!(
            "training step vs the authors' PyTorch step on the same device: {:.1} ms vs {theirs:.1} ms, {:.2}× their speed",
            full.median_ms,
            theirs / full.median_ms
        );
        if let Some(other) = &other {
            println!(
                "training step with conv gradients as forward convs vs the authors' step: {:.1} ms vs {theirs:.1} ms, {:.2}× their speed",
                other.median_ms,
                theirs / other.median_ms
            );
        }
    }
    let net_fwd = (fwd.median_ms - grid.median_ms - 2.0 * proj.median_ms).max(0.0);
    let rest = (full.median_ms - fwd.median_ms).max(0.0);
    println!("share of a step (data inline): data {:.1} %, rays {:.1} %, projector {:.1} % (×2 stages), networks forward {:.1} %, loss + backward + Adam {:.1} %",
        100.0 * load.median_ms / step_ms,
        100.0 * grid.median_ms / step_ms,
        100.0 * 2.0 * proj.median_ms / step_ms,
        100.0 * net_fwd / step_ms,
        100.0 * rest / step_ms);

    let workers = 2;
    let n = plans.len().min(8);
    let t = Instant::now();
    let loader =
        Loader::new(set.clone(), Arc::new(config.data.clone()), 0, plans[..n].to_vec(), true, workers, n);
    let produced: usize = loader.map(|b| b.map(|b| b.samples.len()).unwrap_or(0)).sum();
    let per_batch = t.elapsed().as_secs_f64() * 1e3 / n as f64;
    println!(
        "loader: {produced} samples in {n} batches, {per_batch:.1} ms per batch produced with {workers} workers vs {:.1} ms per batch consumed by a step: {:.0}× headroom",
        full.median_ms,
        full.median_ms / per_batch
    );

    let first = |t: &Tensor| t.narrow(0, 0, 1);
    let i = &b.input;
    let one = CascadeInput {
        crop: first(&i.crop)?,
        k_crop: first(&i.k_crop)?,
        k_full: first(&i.k_full)?,
        bbox: first(&i.bbox)?,
        obj_index: first(&i.obj_index)?,
        rays: None,
    };
    let infer = common::measure_on(&device, "inference, batch 1, eval mode (2 stages)", 5, || {
        drop(cascade.forward(&one, false));
    });
    println!("inference latency per stage at batch 1: {:.1} ms", infer.median_ms / 2.0);
    Ok(())
}
