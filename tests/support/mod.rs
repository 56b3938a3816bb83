//! Helpers shared by the integration tests: fixture paths and finite-difference gradient checks.

pub mod official;
pub mod scenes;

use candle_core::{DType, Device, Tensor, Var};
use std::path::PathBuf;

/// An f64 CPU tensor of `shape` from `v`.
pub fn tensor(v: Vec<f64>, shape: &[usize]) -> Tensor {
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// All values of `t`, flattened, as f64.
pub fn values(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

/// Asserts that `a` and `b` are equally long and max |a − b| ≤ `rel`·max |b| (a scale of at least 1e-6): sums
/// of many products taken in another order.
pub fn assert_within_scale(a: &[f64], b: &[f64], rel: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-6);
    let worst = a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(worst <= rel * scale, "{what}: differs by {worst} (scale {scale})");
}

/// A dprost error as a candle error, for closures that candle's gradient helpers call.
pub fn wrap(e: dprost::Error) -> candle_core::Error {
    candle_core::Error::wrap(e)
}

/// A tiny training config on bop_tiny: ResNet18, 32-px crops, the mesh projector, N_z 8, 3 real + 1 PBR
/// (the test split stands in for PBR), one epoch without validation, lr 1e-3; tests adjust the rest.
pub fn tiny_train_config() -> dprost::config::TrainConfig {
    use dprost::config::{Backbone, Projector, SplitConfig, TrainConfig};
    let mut c = TrainConfig::default();
    c.data.root = fixture("bop_tiny");
    c.data.real = SplitConfig { split: "train".into(), ..SplitConfig::default() };
    c.data.pbr = SplitConfig { split: "test".into(), ..SplitConfig::default() };
    c.data.n_real = 3;
    c.data.n_pbr = 1;
    c.data.crop_size = 32;
    c.model.backbone = Backbone::Resnet18;
    c.model.projector = Projector::Mesh;
    c.model.n_z = 8;
    c.optim.lr = 1e-3;
    c.optim.epochs = 1;
    c.optim.lr_drops = vec![];
    c.validation.fraction = 0.0;
    c
}

/// [`tiny_train_config`] on object 1, training into the run folder `run`.
pub fn tiny_run_config(run: &std::path::Path) -> dprost::config::TrainConfig {
    let mut c = tiny_train_config();
    c.data.objects = vec![1];
    c.run.dir = Some(run.to_path_buf());
    c
}

/// The config of the trained-model tests: [`tiny_train_config`] for objects 1 and 2, seed 5, no workers.
pub fn tiny_model_config() -> dprost::config::TrainConfig {
    let mut c = tiny_train_config();
    c.data.objects = vec![1, 2];
    c.run.seed = 5;
    c.run.workers = 0;
    c
}

/// A run of [`tiny_model_config`] trained for one optimizer step in `dir/run` (a `last` checkpoint, no
/// `best`); returns the run folder.
pub fn tiny_run(dir: &std::path::Path) -> PathBuf {
    one_step_run(&dir.join("run"), &tiny_model_config())
}

/// A run of `config` trained for one optimizer step in the folder `root` (a `last` checkpoint, no `best`);
/// returns `root`.
pub fn one_step_run(root: &std::path::Path, config: &dprost::config::TrainConfig) -> PathBuf {
    use dprost::run::run_dir::RunDir;
    use dprost::train::{train, TrainOptions};
    let run = RunDir::create(root, config).expect("run dir");
    let opts = TrainOptions { max_steps: Some(1), ..TrainOptions::default() };
    train(config, &run, false, &opts).expect("train");
    root.to_path_buf()
}

/// The folder `tests/fixtures/NAME` of the repository (`DPROST_REPO` where the test executable runs away from
/// the checkout it was built in, as on the GPU check's machine).
pub fn fixture(name: &str) -> PathBuf {
    let repo = std::env::var_os("DPROST_REPO").map(PathBuf::from);
    repo.unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("tests")
        .join("fixtures")
        .join(name)
}

/// The gradient of the scalar `f(x)` by candle's autograd.
pub fn autograd(f: &dyn Fn(&Tensor) -> candle_core::Result<Tensor>, x: &Tensor) -> Tensor {
    let var = Var::from_tensor(x).expect("var");
    let y = f(var.as_tensor()).expect("forward");
    let grads = y.sum_all().expect("sum").backward().expect("backward");
    grads.get(var.as_tensor()).cloned().unwrap_or_else(|| x.zeros_like().expect("zeros"))
}

/// The gradient of the scalar `f(x)` by central differences with step `eps` (x must be f64).
pub fn finite_difference(f: &dyn Fn(&Tensor) -> candle_core::Result<Tensor>, x: &Tensor, eps: f64) -> Tensor {
    assert_eq!(x.dtype(), DType::F64, "finite differences need f64");
    let shape = x.shape().clone();
    let base: Vec<f64> = x.flatten_all().and_then(|t| t.to_vec1()).expect("values");
    let eval = |v: &[f64]| -> f64 {
        let t = Tensor::from_slice(v, shape.clone(), x.device()).expect("tensor");
        f(&t).and_then(|y| y.sum_all()).and_then(|y| y.to_scalar::<f64>()).expect("forward")
    };
    let mut grad = vec![0.0; base.len()];
    let mut probe = base.clone();
    for i in 0..base.len() {
        probe[i] = base[i] + eps;
        let plus = eval(&probe);
        probe[i] = base[i] - eps;
        let minus = eval(&probe);
        probe[i] = base[i];
        grad[i] = (plus - minus) / (2.0 * eps);
    }
    Tensor::from_vec(grad, shape, &Device::Cpu).expect("tensor")
}

/// Asserts that autograd and central differences agree: |a − n| ≤ atol + rtol·|n| element-wise.
pub fn assert_gradient(
    f: &dyn Fn(&Tensor) -> candle_core::Result<Tensor>,
    x: &Tensor,
    eps: f64,
    rtol: f64,
    atol: f64,
) {
    let analytic: Vec<f64> = autograd(f, x).flatten_all().and_then(|t| t.to_vec1()).expect("analytic");
    let numeric: Vec<f64> =
        finite_difference(f, x, eps).flatten_all().and_then(|t| t.to_vec1()).expect("numeric");
    assert_eq!(analytic.len(), numeric.len());
    for (i, (a, n)) in analytic.iter().zip(&numeric).enumerate() {
        assert!(
            (a - n).abs() <= atol + rtol * n.abs(),
            "gradient element {i}: autograd {a} vs finite difference {n}"
        );
    }
}

/// Asserts that `err` is an [`dprost::Error::Argument`] naming an argument that contains `what`, with a
/// message that contains `msg`.
pub fn assert_argument_error(err: &dprost::Error, what: &str, msg: &str) {
    assert!(
        matches!(err, dprost::Error::Argument { what: w, msg: m } if w.contains(what) && m.contains(msg)),
        "expected an argument error on `{what}` saying `{msg}`, got {err:?}"
    );
}

/// The kind of a dprost error as a word: io, malformed, config, argument, checkpoint, data, non_finite,
/// problems or candle.
pub fn kind(err: &dprost::Error) -> &'static str {
    use dprost::Error::*;
    match err {
        Io { .. } => "io",
        Malformed { .. } => "malformed",
        Config { .. } => "config",
        Argument { .. } => "argument",
        Checkpoint { .. } => "checkpoint",
        Data { .. } => "data",
        NonFinite { .. } => "non_finite",
        Problems { .. } => "problems",
        Candle(_) => "candle",
    }
}

/// The text of `err` after asserting that it is of `kind` (see [`kind`]).
pub fn error_of(err: dprost::Error, expected: &str) -> String {
    assert_eq!(kind(&err), expected, "{err}");
    err.to_string()
}

/// A private copy of the fixture `tests/fixtures/NAME` that a test may break: (its temporary folder, the
/// copy's root).
pub fn copy_fixture(name: &str) -> (tempfile::TempDir, PathBuf) {
    fn copy(from: &std::path::Path, to: &std::path::Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap() {
            let path = entry.unwrap().path();
            let target = to.join(path.file_name().unwrap());
            if path.is_dir() {
                copy(&path, &target);
            } else {
                std::fs::copy(&path, target).unwrap();
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join(name);
    copy(&fixture(name), &root);
    (dir, root)
}

/// Writes `config` as a JSON config file `dir/NAME` and returns its path.
pub fn write_config(dir: &std::path::Path, name: &str, config: &dprost::config::TrainConfig) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, config.to_json()).unwrap();
    path
}

/// What a run of the `dprost` binary gave: its exit code (None when a signal ended it), stdout, stderr.
pub struct Ran {
    /// The exit code.
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error (never a panic: asserted).
    pub stderr: String,
}

/// Runs the `dprost` binary with `args` in the folder `cwd` (the test's own when `None`), stderr not a
/// terminal, and asserts that it did not panic.
pub fn dprost_in(cwd: Option<&std::path::Path>, args: &[&std::ffi::OsStr]) -> Ran {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"));
    cmd.args(args);
    if let Some(dir) = cwd {
        cmd.current_dir(dir);
    }
    run_command(&mut cmd)
}

/// Runs `cmd` (the `dprost` binary, or a program that runs it), stderr not a terminal, and asserts that it
/// did not panic.
pub fn run_command(cmd: &mut std::process::Command) -> Ran {
    let out = cmd.output().unwrap();
    let ran = Ran {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).to_string(),
        stderr: String::from_utf8_lossy(&out.stderr).to_string(),
    };
    assert!(!ran.stderr.contains("panicked"), "{}", ran.stderr);
    ran
}

/// [`dprost_in`] the test's folder, with string arguments.
pub fn dprost(args: &[&str]) -> Ran {
    let args: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
    dprost_in(None, &args)
}

/// The evaluation of a refiner on bop_tiny's test split from noise-free GT boxes, drawing `pictures`
/// images.
pub fn eval_run_config(pictures: usize) -> dprost::workflow::eval_run::EvalRunConfig {
    use dprost::inference::{BoxSource, RunReportOptions};
    dprost::workflow::eval_run::EvalRunConfig {
        split: "test".into(),
        boxes: BoxSource::Gt { kind: dprost::bop::GtBox::BboxObj, noise: 0.0, seed: 7 },
        batch_size: 4,
        stages: None,
        pictures,
        picture_options: dprost::pictures::PictureOptions::default(),
        report: RunReportOptions {
            method: "dprost".into(),
            dataset_name: "tiny".into(),
            model: "the oracle".into(),
            eval: dprost::evaluation::EvalOptions::default(),
        },
    }
}

/// Writes the exact GT boxes (`bbox_obj`) of the test targets of `objects` in `ds`, one BOP'22 detection each,
/// to `path`.
pub fn gt_detections(ds: &dprost::bop::Dataset, objects: &[u32], path: &std::path::Path) {
    use dprost::inference::{build_targets, BoxSource};
    let split = ds.split("test").expect("split");
    let src = BoxSource::Gt { kind: dprost::bop::GtBox::BboxObj, noise: 0.0, seed: 0 };
    let selection = dprost::evaluation::TargetSelection::Default;
    let targets = build_targets(ds, &split, &selection, objects, &src).expect("targets");
    let list: Vec<serde_json::Value> = targets
        .iter()
        .map(|t| {
            let b = t.bbox.expect("box");
            serde_json::json!({"scene_id": t.scene_id, "image_id": t.im_id, "category_id": t.obj_id,
                               "bbox": [b.x, b.y, b.w, b.h], "score": 1.0})
        })
        .collect();
    std::fs::write(path, serde_json::to_string(&list).expect("json")).expect("write detections");
}

/// Scene, image, object, R and t of every row of a BOP19 CSV, sorted.
pub fn csv_poses(path: &std::path::Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).expect("csv");
    let mut rows: Vec<String> = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            [f[0], f[1], f[2], f[4], f[5]].join(",")
        })
        .collect();
    rows.sort();
    rows
}
