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
//! - `TRAIN_STEP_TF32=1` also times the batch-1 forward and the step with TF32 GEMMs
//!   (`dprost::backend::allow_tf32`, `run.tf32`); on by default on a GPU, where PyTorch's convolutions use
//!   TF32 unless told not to;
//! - `TRAIN_STEP_PYTORCH`: a Python with torch installed; when set, `scripts/bench_pytorch_step.py` measures the
//!   same network in PyTorch in the same run, in `TRAIN_STEP_ROUNDS` rounds (default 5) that each time
//!   dprost's step and then PyTorch's, and the ratios of each round and their median are printed.
//!
//! CPUs differ between machines, so only a baseline measured in the same run compares; on a machine shared
//! with other work the load changes from minute to minute, so only rounds that alternate the two compare.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use dprost::backend::allow_tf32;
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
    // As the binary runs: candle's element-wise ops on the calling thread, GEMMs on every rayon thread.
    dprost::util::threads::candle_ops_on_the_calling_thread();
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
    let with_tf32 = std::env::var("TRAIN_STEP_TF32").map(|v| v == "1").unwrap_or(device.is_cuda());
    if with_tf32 {
        allow_tf32(true);
        let tf32 = common::measure_on(&device, "eval batch 1 (im2col conv, TF32 GEMMs)", 10, || {
            net.forward_t(&x1, false).expect("forward");
        });
        allow_tf32(false);
        println!("eval batch 1 with TF32 GEMMs: {:.1} ms", tf32.median_ms);
    }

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
        println!(
            "batch {b}: {:.2} samples/s; forward {:.0} ms, backward {:.0} ms, Adam {:.0} ms",
            b as f64 * 1e3 / ours.median_ms,
            fwd.median_ms,
            fb.median_ms - fwd.median_ms,
            opt.median_ms
        );
        let mut variant = |net: &StageNet, tf32: bool, step: &str, short: &str| {
            allow_tf32(tf32);
            let label = format!("batch {b}: training step ({step})");
            let m = common::measure_on(&device, &label, 3, || {
                let g = loss(net, &x).and_then(|l| l.backward()).expect("backward");
                adam.step(&g).expect("adam");
            });
            allow_tf32(false);
            println!(
                "batch {b}: {short} {:.2} samples/s, {:.2}× the default step's time",
                b as f64 * 1e3 / m.median_ms,
                m.median_ms / ours.median_ms
            );
        };
        if with_forward_grads {
            let step = "conv gradients as forward convs + Adam";
            variant(&forward_grads_net, false, step, "conv gradients as forward convs");
        }
        if with_tf32 {
            variant(&net, true, "im2col conv + Adam, TF32 GEMMs", "TF32 GEMMs");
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
        let rounds: usize = std::env::var("TRAIN_STEP_ROUNDS").map_or(Ok(5), |v| v.parse())?;
        let ours = |round: usize| -> anyhow::Result<Speeds> {
            let name = |what: &str| format!("round {round}: dprost {what}");
            let eval_ms = common::measure_on(&device, &name("eval batch 1"), 10, || {
                net.forward_t(&x1, false).expect("forward");
            });
            let mut rates = Vec::new();
            for &b in &batches {
                let x = Tensor::rand(0f32, 1f32, (b, 6, SIZE, SIZE), &device)?;
                let mut adam =
                    Adam::new(common::trainable(&varmap)?, AdamConfig { lr: 1e-4, ..Default::default() })?;
                let step = common::measure_on(&device, &name(&format!("batch {b} training step")), 3, || {
                    let g = loss(&net, &x).and_then(|l| l.backward()).expect("backward");
                    adam.step(&g).expect("adam");
                });
                rates.push(b as f64 * 1e3 / step.median_ms);
            }
            Ok(Speeds { eval_ms: eval_ms.median_ms, rates })
        };
        pytorch_rounds(&python, &stem_name, &batches, rounds, ours)?;
    }
    Ok(())
}

/// One round's figures: the batch-1 forward's median time and the training step's samples/s per batch size.
struct Speeds {
    eval_ms: f64,
    rates: Vec<f64>,
}

/// Times dprost (`ours`) and then the PyTorch script on the same network and batches, `rounds` times in turn,
/// and prints each round's ratios and their medians.
fn pytorch_rounds(
    python: &std::ffi::OsStr,
    stem: &str,
    batches: &[usize],
    rounds: usize,
    ours: impl Fn(usize) -> anyhow::Result<Speeds>,
) -> anyhow::Result<()> {
    let mut eval_ratios = Vec::new();
    let mut step_ratios = vec![Vec::new(); batches.len()];
    for round in 1..=rounds {
        let dprost = ours(round)?;
        let torch = pytorch(python, stem, batches)?;
        eval_ratios.push(torch.eval_ms / dprost.eval_ms);
        let mut line = format!(
            "round {round}: eval batch 1: dprost {:.1} ms, PyTorch {:.1} ms",
            dprost.eval_ms, torch.eval_ms
        );
        for (i, &b) in batches.iter().enumerate() {
            step_ratios[i].push(dprost.rates[i] / torch.rates[i]);
            line += &format!(
                "; batch {b}: dprost {:.2}, PyTorch {:.2} samples/s",
                dprost.rates[i], torch.rates[i]
            );
        }
        println!("{line}");
    }
    let summary = |ratios: &mut Vec<f64>| {
        ratios.sort_by(f64::total_cmp);
        let listed: Vec<String> = ratios.iter().map(|r| format!("{r:.2}")).collect();
        format!("{:.2}× (rounds: {})", ratios[ratios.len() / 2], listed.join(", "))
    };
    println!(
        "dprost against PyTorch over {rounds} alternating rounds, the median ratio (> 1: dprost is faster):"
    );
    println!("eval batch 1: PyTorch's time / dprost's {}", summary(&mut eval_ratios));
    for (ratios, b) in step_ratios.iter_mut().zip(batches) {
        println!("batch {b} training step: dprost's samples/s / PyTorch's {}", summary(ratios));
    }
    Ok(())
}

/// One run of the PyTorch script on the same network and batches (its output echoed).
fn pytorch(python: &std::ffi::OsStr, stem: &str, batches: &[usize]) -> anyhow::Result<Speeds> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/bench_pytorch_step.py");
    let listed: Vec<String> = batches.iter().map(|b| b.to_string()).collect();
    let out = std::process::Command::new(python)
        .args([script, "--threads", &rayon::current_num_threads().to_string(), "--stem", stem])
        .args(["--batches", &listed.join(",")])
        .output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    print!("{text}");
    if !out.status.success() {
        anyhow::bail!("{script} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let number = |prefix: &str| -> anyhow::Result<f64> {
        let line = text.lines().find_map(|l| l.strip_prefix(prefix));
        let value = line.and_then(|l| l.split_whitespace().next()?.trim_end_matches(';').parse().ok());
        value.ok_or_else(|| anyhow::anyhow!("{script} printed no '{prefix}' line"))
    };
    let rates = batches.iter().map(|b| number(&format!("batch {b}: "))).collect::<anyhow::Result<_>>()?;
    Ok(Speeds { eval_ms: number("eval batch 1: ")?, rates })
}
