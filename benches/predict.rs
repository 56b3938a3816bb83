//! Latency of `PoseEstimator::estimate_image` on one 640×480 image: per stage (rays, render, network) and end
//! to end, at the demo's sizes (ResNet18, 48-px crops, N_z 32) and the paper's (ResNet34, 128-px crops,
//! N_z 64), both with a 128³ reference and two stages, on one and two threads, with one and with several
//! detections in the image (one batch); and the throughput over a stream of images of one detection each
//! (LINEMOD's test split), their crops refined in batches of 16 that span images against one at a time.
//!
//! `cargo bench --bench predict`. Environment:
//! - `PREDICT_THREADS`: thread counts, default `1,2`;
//! - `PREDICT_DETECTIONS`: detections per image, default `1,4`;
//! - `PREDICT_ITERS`: timed runs per measurement, default 10 (rounds of the stream measurement: a third of
//!   that, at least 1);
//! - `PREDICT_STREAM`: images in the stream, default 16;
//! - `PREDICT_PYTORCH`: a Python with torch installed; when set, `scripts/bench_pytorch_forward.py` measures
//!   the same stage network's forward in PyTorch in the same run, and the end-to-end latency is compared
//!   with two PyTorch forwards plus dprost's own render and crop time (what a PyTorch network with this
//!   projector would take).
//!
//! CPUs differ between machines, so only a baseline measured in the same run compares.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use dprost::config::{Backbone, Projector, TrainConfig};
use dprost::geometry::{BBox, Intrinsics};
use dprost::inference::trained::TrainedRefiner;
use dprost::inference::{
    EstimateOptions, ImageBatcher, ImageEstimate, ImageOptions, ObjectBox, PoseEstimator,
};
use dprost::model::{Cascade, Renderer};
use dprost::ops::projector::VolumeStack;
use dprost::run::load::TrainedCascade;
use std::collections::BTreeMap;
use std::time::Instant;

/// The sizes of one setting.
struct Setting {
    name: &'static str,
    backbone: Backbone,
    depth: usize,
    crop: usize,
    n_z: usize,
}

const SETTINGS: [Setting; 2] = [
    Setting { name: "demo", backbone: Backbone::Resnet18, depth: 18, crop: 48, n_z: 32 },
    Setting { name: "paper", backbone: Backbone::Resnet34, depth: 34, crop: 128, n_z: 64 },
];

/// The side of the reference volume.
const VOLUME: usize = 128;

/// A reference volume of a textured ball of radius 0.8 (in the unit cube's coordinates).
fn ball(s: usize) -> anyhow::Result<VolumeStack> {
    let mut mask = vec![0f32; s * s * s];
    let mut rgb = vec![0f32; 3 * s * s * s];
    for z in 0..s {
        for y in 0..s {
            for x in 0..s {
                let c = |i: usize| -1.0 + (2 * i + 1) as f32 / s as f32;
                let (px, py, pz) = (c(x), c(y), c(z));
                let i = (z * s + y) * s + x;
                if px * px + py * py + pz * pz <= 0.64 {
                    mask[i] = 1.0;
                    for (ch, v) in [px, py, pz].iter().enumerate() {
                        rgb[ch * s * s * s + i] = 0.5 + 0.5 * (4.0 * v).sin();
                    }
                }
            }
        }
    }
    let dev = Device::Cpu;
    let volume = VolumeStack::new(
        Tensor::from_vec(rgb, (1, 3, s, s, s), &dev)?,
        Tensor::from_vec(mask, (1, s, s, s), &dev)?,
    )?;
    Ok(volume)
}

/// An estimator of `setting` with freshly initialised weights (the timing does not depend on their values).
fn estimator(setting: &Setting) -> anyhow::Result<PoseEstimator> {
    let mut config = TrainConfig::default();
    config.data.crop_size = setting.crop;
    config.model.backbone = setting.backbone;
    config.model.n_z = setting.n_z;
    config.model.stages = 2;
    config.model.projector = Projector::Fused;
    config.model.pretrained = None;
    let renderer = Renderer::Volume {
        volume: ball(VOLUME)?,
        slow: false,
        projection: dprost::ops::projector::Projection::dprost(config.model.tau),
    };
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let cascade = Cascade::new(vb, &config.model, setting.crop, renderer)?;
    let model =
        TrainedCascade { config, objects: vec![1], cascade, weights: Default::default(), resident_bytes: 0 };
    Ok(PoseEstimator::new(TrainedRefiner::new(model, &Device::Cpu), vec![100.0])?)
}

/// A 640×480 image of noise, LINEMOD's intrinsics, and `n` boxes of about 100 px around its centre.
fn scene(n: usize) -> (image::RgbImage, Intrinsics, Vec<ObjectBox>) {
    let mut state = 0x2545_f491_u32;
    let rgb = image::RgbImage::from_fn(640, 480, |_, _| {
        let mut byte = || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state >> 24) as u8
        };
        image::Rgb([byte(), byte(), byte()])
    });
    let k = Intrinsics { fx: 572.4114, fy: 573.57043, cx: 325.2611, cy: 242.04899 };
    let boxes = (0..n)
        .map(|i| {
            let shift = 40.0 * i as f64;
            ObjectBox::new(1, BBox { x: 250.0 + shift, y: 180.0 + 0.5 * shift, w: 100.0, h: 110.0 })
        })
        .collect();
    (rgb, k, boxes)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The median end-to-end time of one image and the median of each part, ms.
struct Latency {
    total_ms: f64,
    crop_ms: f64,
    rays_ms: f64,
    render_ms: Vec<f64>,
    network_ms: Vec<f64>,
}

/// Times `iters` calls of `estimate_image` (after one warm-up) and prints the parts.
fn measure(est: &PoseEstimator, n: usize, iters: usize, label: &str) -> anyhow::Result<Latency> {
    let (rgb, k, boxes) = scene(n);
    let opts = EstimateOptions::default();
    est.estimate_image(&rgb, &k, &boxes, &opts)?;
    let mut runs: Vec<(f64, ImageEstimate)> = Vec::with_capacity(iters);
    for _ in 0..iters {
        let start = Instant::now();
        let out = est.estimate_image(&rgb, &k, &boxes, &opts)?;
        runs.push((start.elapsed().as_secs_f64() * 1e3, out));
    }
    let part = |f: &dyn Fn(&ImageEstimate) -> f64| median(runs.iter().map(|(_, e)| f(e)).collect());
    let stages = runs[0].1.stage_timings.len();
    let lat = Latency {
        total_ms: median(runs.iter().map(|(t, _)| *t).collect()),
        crop_ms: part(&|e| e.crop_ms),
        rays_ms: part(&|e| e.stage_timings[0].rays_ms),
        render_ms: (0..stages).map(|s| part(&|e| e.stage_timings[s].render_ms)).collect(),
        network_ms: (0..stages).map(|s| part(&|e| e.stage_timings[s].network_ms)).collect(),
    };
    let per_stage: Vec<String> = (0..stages)
        .map(|s| {
            format!("stage {}: render {:.2} + network {:.2}", s + 1, lat.render_ms[s], lat.network_ms[s])
        })
        .collect();
    println!(
        "{label:<34} end to end {:>8.2} ms ({:>6.1} images/s); crop {:.2}, rays {:.2}, {}",
        lat.total_ms,
        1e3 / lat.total_ms,
        lat.crop_ms,
        lat.rays_ms,
        per_stage.join(", ")
    );
    Ok(lat)
}

/// Milliseconds per image to refine `images` images of one detection each, their crops `batch_size` at a
/// time (across images), in one timed pass.
fn stream_ms(est: &PoseEstimator, images: usize, batch_size: usize) -> anyhow::Result<f64> {
    let (rgb, k, boxes) = scene(1);
    let start = Instant::now();
    let mut batcher = ImageBatcher::new(est, batch_size, None)?;
    let mut done = 0;
    for i in 0..images {
        let opts = ImageOptions { label: format!("image {i}"), image_id: (0, i as u32), visuals: false };
        done += batcher.push(i, est.prepare(&rgb, &k, &boxes, &opts)?)?.len();
    }
    done += batcher.finish()?.len();
    anyhow::ensure!(done == images, "{done} of {images} images came back");
    Ok(start.elapsed().as_secs_f64() * 1e3 / images as f64)
}

/// The stream's ms per image in batches of 1 and of 16, alternating for `rounds` rounds after a warm-up, and
/// their ratio.
fn measure_stream(est: &PoseEstimator, images: usize, rounds: usize, label: &str) -> anyhow::Result<()> {
    stream_ms(est, images.min(16), 16)?;
    let (mut one, mut sixteen) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        one.push(stream_ms(est, images, 1)?);
        sixteen.push(stream_ms(est, images, 16)?);
    }
    let (one, sixteen) = (median(one), median(sixteen));
    println!(
        "{label:<34} {images} images of 1 detection: batches of 16 {sixteen:>8.2} ms an image, of 1 {one:>8.2} \
         ms ({:.2}×)",
        one / sixteen
    );
    Ok(())
}

fn list(var: &str, default: &str) -> anyhow::Result<Vec<usize>> {
    Ok(std::env::var(var)
        .unwrap_or_else(|_| default.into())
        .split(',')
        .map(|s| s.trim().parse())
        .collect::<Result<_, _>>()?)
}

fn main() -> anyhow::Result<()> {
    // As the binary runs: candle's element-wise ops on the calling thread, GEMMs and the fused ops on the
    // rayon pool of each measurement.
    dprost::util::threads::candle_ops_on_the_calling_thread();
    let threads = list("PREDICT_THREADS", "1,2")?;
    let detections = list("PREDICT_DETECTIONS", "1,4")?;
    let iters = list("PREDICT_ITERS", "10")?.first().copied().unwrap_or(10).max(1);
    let stream = list("PREDICT_STREAM", "16")?.first().copied().unwrap_or(16).max(1);
    let python = std::env::var_os("PREDICT_PYTORCH");
    println!(
        "PoseEstimator::estimate_image on a 640×480 image, 2 stages, {VOLUME}³ reference, f32, {iters} runs"
    );
    for setting in &SETTINGS {
        let est = estimator(setting)?;
        println!("\n{}: ResNet{}, {}² crops, N_z {}", setting.name, setting.depth, setting.crop, setting.n_z);
        for &t in &threads {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build()?;
            let mut ours = BTreeMap::new();
            for &n in &detections {
                let label = format!("{} threads, {n} detection{}", t, if n == 1 { "" } else { "s" });
                ours.insert(n, pool.install(|| measure(&est, n, iters, &label))?);
            }
            let label = format!("{t} threads, a stream");
            pool.install(|| measure_stream(&est, stream, iters.div_ceil(3), &label))?;
            if let Some(python) = &python {
                pytorch_baseline(python, setting, t, &ours)?;
            }
        }
    }
    Ok(())
}

/// Runs the PyTorch forward script and compares: our end to end against two PyTorch forwards plus our own
/// crop, rays and renders.
fn pytorch_baseline(
    python: &std::ffi::OsStr,
    setting: &Setting,
    threads: usize,
    ours: &BTreeMap<usize, Latency>,
) -> anyhow::Result<()> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/bench_pytorch_forward.py");
    let batches: Vec<String> = ours.keys().map(|b| b.to_string()).collect();
    let out = std::process::Command::new(python)
        .args([script, "--threads", &threads.to_string(), "--depth", &setting.depth.to_string()])
        .args(["--size", &setting.crop.to_string(), "--batches", &batches.join(",")])
        .output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        anyhow::bail!("{script} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    for line in text.lines() {
        println!("  {line}");
        for (n, lat) in ours {
            let Some(ms) = line
                .strip_prefix(&format!("forward batch {n}: "))
                .and_then(|r| r.split_whitespace().next())
                .and_then(|v| v.parse::<f64>().ok())
            else {
                continue;
            };
            let network: f64 = lat.network_ms.iter().sum();
            let rest = lat.crop_ms + lat.rays_ms + lat.render_ms.iter().sum::<f64>();
            let baseline = 2.0 * ms + rest;
            println!(
                "  {n} detection(s): network {network:.2} ms vs PyTorch 2 × {ms:.2} ms ({:.2}×); end to end \
                 {:.2} ms vs PyTorch forwards + dprost's crop, rays and renders {baseline:.2} ms: {:.2}×",
                network / (2.0 * ms),
                lat.total_ms,
                lat.total_ms / baseline
            );
        }
    }
    Ok(())
}
