//! One ResNet34 training step (forward + backward + Adam) on 6×128×128 input, with the im2col conv and the
//! fused Adam against candle's stock conv2d and `AdamW`, plus eval latency at batch 1.
//!
//! `cargo bench --bench train_step`. Environment:
//! - `TRAIN_STEP_BATCHES`: batch sizes, default `8,14`;
//! - `TRAIN_STEP_STOCK=0` skips the slow stock-candle baseline;
//! - `TRAIN_STEP_STEM`: `official3x3` (default, the configs' conv1) or `torchvision7x7`;
//! - `TRAIN_STEP_FORWARD_GRADS=1` also times the step with `ConvImpl::ForwardGrads` (both conv gradients as
//!   forward convolutions instead of candle's transposed convolution); on by default on a GPU, where it is
//!   one of the two candle-based alternatives to dprost's own im2col + cuBLAS convolution;
//! - `TRAIN_STEP_PYTORCH`: a Python with torch installed; when set, `scripts/bench_pytorch_step.py` measures the
//!   same network in PyTorch right after, in the same run, and the ratios are printed.
//!
//! CPUs differ between machines, so only a baseline measured in the same run compares.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use dprost::nn::adam::{Adam, AdamConfig};
use dprost::nn::conv::ConvImpl;
use dprost::nn::refiner::StageNet;
use dprost::nn::resnet::{ResNetConfig, Stem};

const SIZE: usize = 128;

/// A ResNet34 stage network with small random head weights (so every gradient is non-zero), and the same
/// network (the same variables) running candle's stock convolution and `ConvImpl::ForwardGrads`.
fn network(stem: Stem, device: &Device) -> anyhow::Result<(VarMap, [StageNet; 3])> {
    let varmap = VarMap::new();
    let config = |conv| ResNetConfig { depth: 34, in_channels: 6, stem, conv };
    let vb = || VarBuilder::from_varmap(&varmap, DType::F32, device);
    let net = StageNet::new(vb(), &config(ConvImpl::Fused))?;
    let stock = StageNet::new(vb(), &config(ConvImpl::Slow))?;
    let forward_grads = StageNet::new(vb(), &config(ConvImpl::ForwardGrads))?;
    for (name, var) in varmap.data().lock().map_err(|_| anyhow::anyhow!("lock"))?.iter() {
        if name.ends_with("head.weight") {
            var.set(&(Tensor::randn(0f32, 1f32, var.dims(), device)? * 0.01)?)?;
        }
    }
    Ok((varmap, [net, stock, forward_grads]))
}

fn loss(net: &StageNet, x: &Tensor) -> candle_core::Result<Tensor> {
    let (rot, trans) = net.forward_t(x, true).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    rot.sqr()?.sum_all()? + trans.sqr()?.sum_all()?
}

fn main() -> anyhow::Result<()> {
    // candle's element-wise ops run on a spin-waiting barrier pool next to rayon's threads (which gemm and the
    // custom ops use); on a 2-core machine shared with other work the spinning costs 2–3× in the backward pass.
    // One candle thread keeps element-wise ops on the calling thread; GEMMs still use every rayon thread.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    let batches: Vec<usize> = std::env::var("TRAIN_STEP_BATCHES")
        .unwrap_or_else(|_| "8,14".into())
        .split(',')
        .map(|s| s.trim().parse())
        .collect::<Result<_, _>>()?;
    let with_stock = std::env::var("TRAIN_STEP_STOCK").map(|v| v != "0").unwrap_or(true);
    let stem_name = std::env::var("TRAIN_STEP_STEM").unwrap_or_else(|_| "official3x3".into());
    let stem = match stem_name.as_str() {
        "official3x3" => Stem::Official3x3,
        "torchvision7x7" => Stem::Torchvision7x7,
        other => anyhow::bail!("TRAIN_STEP_STEM: expected official3x3 or torchvision7x7, got {other}"),
    };
    println!(
        "ResNet34 StageNet ({stem_name}), 6×{SIZE}×{SIZE}, f32, {} rayon threads, CANDLE_NUM_THREADS={}",
        rayon::current_num_threads(),
        std::env::var("CANDLE_NUM_THREADS").unwrap_or_default()
    );

    let device = common::device();
    println!("device: {device:?}");
    let (varmap, [net, stock_net, forward_grads_net]) = network(stem, &device)?;
    let with_forward_grads =
        std::env::var("TRAIN_STEP_FORWARD_GRADS").map(|v| v == "1").unwrap_or(device.is_cuda());
    let x1 = Tensor::rand(0f32, 1f32, (1, 6, SIZE, SIZE), &device)?;
    let eval = common::measure_on(&device, "eval batch 1 (im2col conv)", 10, || {
        net.forward_t(&x1, false).expect("forward");
    });
    if with_stock {
        common::measure_on(&device, "eval batch 1 (stock conv2d)", 5, || {
            stock_net.forward_t(&x1, false).expect("forward");
        });
    }
    println!("eval batch 1: {:.1} ms", eval.median_ms);
    let mut ours_rate = Vec::new();

    for &b in &batches {
        let x = Tensor::rand(0f32, 1f32, (b, 6, SIZE, SIZE), &device)?;
        let mut adam = Adam::new(common::trainable(&varmap)?, AdamConfig { lr: 1e-4, ..Default::default() })?;
        let fwd = common::measure_on(&device, &format!("batch {b}: forward (train mode)"), 3, || {
            loss(&net, &x).expect("forward");
        });
        let mut grads = None;
        let fb = common::measure_on(&device, &format!("batch {b}: forward + backward"), 3, || {
            grads = Some(loss(&net, &x).and_then(|l| l.backward()).expect("backward"));
        });
        let grads = grads.ok_or_else(|| anyhow::anyhow!("no gradients"))?;
        let opt = common::measure_on(&device, &format!("batch {b}: Adam step (fused, in place)"), 5, || {
            adam.step(&grads).expect("adam");
        });
        let ours =
            common::measure_on(&device, &format!("batch {b}: training step (im2col conv + Adam)"), 3, || {
                let g = loss(&net, &x).and_then(|l| l.backward()).expect("backward");
                adam.step(&g).expect("adam");
            });
        ours_rate.push((b, b as f64 * 1e3 / ours.median_ms));
        println!(
            "batch {b}: {:.2} samples/s; forward {:.0} ms, backward {:.0} ms, Adam {:.0} ms",
            b as f64 * 1e3 / ours.median_ms,
            fwd.median_ms,
            fb.median_ms - fwd.median_ms,
            opt.median_ms
        );
        if with_forward_grads {
            let fg = common::measure_on(
                &device,
                &format!("batch {b}: training step (conv gradients as forward convs + Adam)"),
                3,
                || {
                    let g = loss(&forward_grads_net, &x).and_then(|l| l.backward()).expect("backward");
                    adam.step(&g).expect("adam");
                },
            );
            println!(
                "batch {b}: conv gradients as forward convs {:.2} samples/s, {:.2}× the default step's time",
                b as f64 * 1e3 / fg.median_ms,
                fg.median_ms / ours.median_ms
            );
        }
        if with_stock {
            let params = ParamsAdamW { lr: 1e-4, weight_decay: 0.0, ..Default::default() };
            let vars = common::trainable(&varmap)?.into_iter().map(|(_, v)| v).collect();
            let mut adamw = AdamW::new(vars, params)?;
            let stock = common::measure_on(
                &device,
                &format!("batch {b}: training step (stock conv2d + AdamW)"),
                1,
                || {
                    adamw.backward_step(&loss(&stock_net, &x).expect("forward")).expect("step");
                },
            );
            println!(
                "batch {b}: stock {:.2} samples/s; im2col + fused Adam is {:.1}× faster",
                b as f64 * 1e3 / stock.median_ms,
                stock.median_ms / ours.median_ms
            );
        }
    }
    if let Some(python) = std::env::var_os("TRAIN_STEP_PYTORCH") {
        pytorch_baseline(&python, &stem_name, eval.median_ms, &ours_rate)?;
    }
    Ok(())
}

/// Runs the PyTorch script on the same network and batches and prints how far dprost is from it.
fn pytorch_baseline(
    python: &std::ffi::OsStr,
    stem: &str,
    eval_ms: f64,
    ours: &[(usize, f64)],
) -> anyhow::Result<()> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/bench_pytorch_step.py");
    let batches: Vec<String> = ours.iter().map(|(b, _)| b.to_string()).collect();
    let out = std::process::Command::new(python)
        .args([script, "--threads", &rayon::current_num_threads().to_string(), "--stem", stem])
        .args(["--batches", &batches.join(",")])
        .output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    print!("{text}");
    if !out.status.success() {
        anyhow::bail!("{script} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let first_number = |line: &str, prefix: &str| -> Option<f64> {
        line.strip_prefix(prefix)?.split_whitespace().next()?.trim_end_matches(';').parse().ok()
    };
    for line in text.lines() {
        if let Some(ms) = first_number(line, "eval batch 1: ") {
            println!("eval batch 1: dprost {eval_ms:.1} ms, PyTorch {ms:.1} ms ({:.2}×)", eval_ms / ms);
        }
        for &(b, rate) in ours {
            if let Some(torch) = first_number(line, &format!("batch {b}: ")) {
                println!(
                    "batch {b}: dprost {rate:.2} samples/s, PyTorch {torch:.2} samples/s: PyTorch is {:.2}× faster",
                    torch / rate
                );
            }
        }
    }
    Ok(())
}
