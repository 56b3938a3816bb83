//! Helpers shared by the integration tests: fixture paths and finite-difference gradient checks.

pub mod official;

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
    c.data.real = SplitConfig { split: "train".into(), root: None, lists: vec![] };
    c.data.pbr = SplitConfig { split: "test".into(), root: None, lists: vec![] };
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
    use dprost::run::run_dir::RunDir;
    use dprost::train::{train, TrainOptions};
    let root = dir.join("run");
    let run = RunDir::create(&root, &tiny_model_config()).expect("run dir");
    let opts = TrainOptions { max_steps: Some(1), ..TrainOptions::default() };
    train(&tiny_model_config(), &run, false, &opts).expect("train");
    root
}

/// The folder `tests/fixtures/NAME`.
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join("fixtures").join(name)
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

/// The kind of a dprost error as a word: io, malformed, config, argument, checkpoint, data or candle.
pub fn kind(err: &dprost::Error) -> &'static str {
    use dprost::Error::*;
    match err {
        Io { .. } => "io",
        Malformed { .. } => "malformed",
        Config { .. } => "config",
        Argument { .. } => "argument",
        Checkpoint { .. } => "checkpoint",
        Data { .. } => "data",
        Candle(_) => "candle",
    }
}

/// The text of `err` after asserting that it is of `kind` (see [`kind`]).
pub fn error_of(err: dprost::Error, expected: &str) -> String {
    assert_eq!(kind(&err), expected, "{err}");
    err.to_string()
}
