//! Shared benchmark harness: wall-clock medians and peak heap bytes per measured closure.
#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// A global allocator that tracks live and peak heap bytes.
pub struct CountingAlloc;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

/// The result of one measurement.
pub struct Measurement {
    /// Median wall time in milliseconds.
    pub median_ms: f64,
    /// Fastest run in milliseconds.
    pub min_ms: f64,
    /// Peak heap growth above the level at the start, in MiB (needs `CountingAlloc` installed).
    pub peak_mib: f64,
}

/// Runs `f` once to warm up, then `iters` times; prints and returns the median, minimum and peak memory.
pub fn measure(name: &str, iters: usize, mut f: impl FnMut()) -> Measurement {
    f();
    let base = LIVE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let mut times: Vec<f64> = (0..iters.max(1))
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let m = Measurement {
        median_ms: times[times.len() / 2],
        min_ms: times[0],
        peak_mib: (PEAK.load(Ordering::Relaxed).saturating_sub(base)) as f64 / (1024.0 * 1024.0),
    };
    println!(
        "{name:<48} median {:>10.3} ms   min {:>10.3} ms   peak +{:>9.1} MiB",
        m.median_ms, m.min_ms, m.peak_mib
    );
    m
}

/// The device the benchmarks run on: `DPROST_BENCH_DEVICE` (`cpu`, the default, or `cuda:N`, which needs a
/// build with the `cuda` feature).
pub fn device() -> candle_core::Device {
    match std::env::var("DPROST_BENCH_DEVICE").ok().as_deref().and_then(|d| d.strip_prefix("cuda:")) {
        Some(n) => candle_core::Device::new_cuda(n.parse().expect("DPROST_BENCH_DEVICE: cuda:N"))
            .expect("DPROST_BENCH_DEVICE names a CUDA device this build or machine does not have"),
        None => candle_core::Device::Cpu,
    }
}

/// [`measure`] of `f` followed by waiting for `device` to finish, so that GPU work is timed.
pub fn measure_on(
    device: &candle_core::Device,
    name: &str,
    iters: usize,
    mut f: impl FnMut(),
) -> Measurement {
    measure(name, iters, || {
        f();
        device.synchronize().expect("synchronize");
    })
}

/// The DProST authors' own PyTorch code timed on `device` by `scripts/bench_official_step.py` with `args`
/// (`--parts …`, `--batch`, `--reps`), when `OFFICIAL_PYTHON` names a Python with torch and torchvision and
/// `DPROST_AUTHORS` and `PYTORCH3D` name checkouts of their repository (github parkjaewoo0611/DProST) and of
/// pytorch3d: the script's output, echoed, or `None` without `OFFICIAL_PYTHON`.
pub fn official(device: &candle_core::Device, args: &[&str]) -> anyhow::Result<Option<String>> {
    let Some(python) = std::env::var_os("OFFICIAL_PYTHON") else { return Ok(None) };
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/bench_official_step.py");
    let checkout = |name: &str| {
        std::env::var(name).map_err(|_| anyhow::anyhow!("OFFICIAL_PYTHON needs {name} (a checkout)"))
    };
    let out = std::process::Command::new(python)
        .arg(script)
        .args(["--authors", &checkout("DPROST_AUTHORS")?, "--pytorch3d", &checkout("PYTORCH3D")?])
        .args(["--device", if device.is_cuda() { "cuda" } else { "cpu" }])
        .args(["--threads", &rayon::current_num_threads().to_string()])
        .args(args)
        .output()?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    print!("{text}");
    if !out.status.success() {
        anyhow::bail!("{script} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(Some(text))
}

/// The median (ms) on the line of `text` that starts with `label`, as `bench_official_step.py` prints it.
pub fn official_median(text: &str, label: &str) -> anyhow::Result<f64> {
    text.lines()
        .filter(|l| l.starts_with(label))
        .find_map(|l| l.split_once("median ")?.1.split_whitespace().next()?.parse().ok())
        .ok_or_else(|| anyhow::anyhow!("bench_official_step.py printed no median for {label:?}"))
}

/// The trainable variables of `varmap` (BatchNorm running statistics excluded), sorted by name.
pub fn trainable(varmap: &candle_nn::VarMap) -> anyhow::Result<Vec<(String, candle_core::Var)>> {
    let vars = varmap.data().lock().map_err(|_| anyhow::anyhow!("lock"))?;
    let mut v: Vec<(String, candle_core::Var)> =
        vars.iter().filter(|(n, _)| !n.contains("running_")).map(|(n, v)| (n.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(v)
}
