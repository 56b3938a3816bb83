//! Adam: torch.optim.Adam semantics (checked against candle's AdamW with weight decay 0 and a hand-computed
//! first step), in-place updates, and a save/load round trip that continues bit-identically.

use crate::support;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use dprost::nn::adam::{Adam, AdamConfig};

/// A small non-quadratic loss over two parameters, so the gradients change from step to step.
fn loss(a: &Tensor, b: &Tensor) -> Tensor {
    let t =
        Tensor::new(&[0.3f64, -1.2, 2.0, 0.05], &Device::Cpu).and_then(|t| t.to_dtype(a.dtype())).expect("t");
    let la = (a - &t).and_then(|d| d.sqr()).and_then(|d| d.sum_all()).expect("la");
    let lb = b.sin().and_then(|s| (s * 3.0)?.sum_all()).expect("lb");
    (la + lb).expect("loss")
}

fn vars(dtype: DType) -> (Var, Var) {
    let a = Tensor::new(&[1.0f64, 2.0, -3.0, 0.5], &Device::Cpu).and_then(|t| t.to_dtype(dtype)).expect("a");
    let b =
        Tensor::new(&[[0.1f64, -0.7], [1.5, 4e-4]], &Device::Cpu).and_then(|t| t.to_dtype(dtype)).expect("b");
    (Var::from_tensor(&a).expect("a"), Var::from_tensor(&b).expect("b"))
}

fn values(v: &Var) -> Vec<f64> {
    v.as_tensor()
        .to_dtype(DType::F64)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1())
        .expect("values")
}

const LR: f64 = 0.05;

fn ours(a: &Var, b: &Var) -> Adam {
    Adam::new(
        vec![("a".into(), a.clone()), ("b".into(), b.clone())],
        AdamConfig { lr: LR, ..Default::default() },
    )
    .expect("adam")
}

#[test]
fn matches_candle_adamw_without_weight_decay() {
    // f32: the two evaluate the same formula in a different order; rounding of small moments near a sign
    // change of the gradient shows up at ~1e-5 of the step size.
    for (dtype, tol) in [(DType::F64, 1e-13), (DType::F32, 2e-5)] {
        let (a1, b1) = vars(dtype);
        let (a2, b2) = vars(dtype);
        let mut adam = ours(&a1, &b1);
        let params = ParamsAdamW { lr: LR, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 };
        let mut reference = AdamW::new(vec![a2.clone(), b2.clone()], params).expect("adamw");
        for step in 0..8 {
            adam.step(&loss(&a1, &b1).backward().expect("bwd")).expect("step");
            reference.backward_step(&loss(&a2, &b2)).expect("step");
            for (x, y) in [(&a1, &a2), (&b1, &b2)] {
                for (p, q) in values(x).iter().zip(values(y)) {
                    assert!((p - q).abs() <= tol * (1.0 + q.abs()), "{dtype:?} step {step}: {p} vs {q}");
                }
            }
        }
        // The parameters really moved (8 steps of ~lr each).
        assert!((values(&a1)[0] - 1.0).abs() > 0.2);
    }
}

#[test]
fn first_step_is_lr_times_sign_of_gradient() {
    // Step 1: m = 0.1 g, v = 0.001 g², so the update is lr · g / (|g| + eps) ≈ lr · sign(g).
    let (a, b) = vars(DType::F64);
    let start = values(&a);
    let mut adam = ours(&a, &b);
    let grads = loss(&a, &b).backward().expect("bwd");
    let g: Vec<f64> = grads.get(a.as_tensor()).expect("g").to_vec1().expect("g");
    adam.step(&grads).expect("step");
    for ((p, p0), gi) in values(&a).iter().zip(&start).zip(&g) {
        let want = p0 - LR * gi / (gi.abs() + 1e-8);
        assert!((p - want).abs() < 1e-14, "{p} vs {want}");
    }
}

#[test]
fn parameters_without_gradient_are_untouched_and_lr_is_settable() {
    let (a, b) = vars(DType::F32);
    let mut adam = ours(&a, &b);
    let before = values(&b);
    let only_a = (a.as_tensor() * 2.0).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
    adam.step(&only_a).expect("step");
    assert_eq!(values(&b), before);
    adam.set_lr(0.0);
    assert_eq!(adam.lr(), 0.0);
    let a_now = values(&a);
    adam.step(&loss(&a, &b).backward().expect("bwd")).expect("step");
    assert_eq!(values(&a), a_now, "lr 0 leaves parameters unchanged");
}

#[test]
fn save_load_continues_bit_identically() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("adam.safetensors");
    for dtype in [DType::F32, DType::F64] {
        let (a, b) = vars(dtype);
        let mut adam = ours(&a, &b);
        // `b` gets a gradient only in some steps, so the two parameters have different step counts.
        for i in 0..3 {
            let l = if i == 1 {
                (a.as_tensor().sqr()).and_then(|t| t.sum_all()).expect("l")
            } else {
                loss(&a, &b)
            };
            adam.step(&l.backward().expect("bwd")).expect("step");
        }
        adam.set_lr(0.02);
        adam.save(&path).expect("save");
        let (a2, b2) =
            (Var::from_tensor(a.as_tensor()).expect("a"), Var::from_tensor(b.as_tensor()).expect("b"));
        for _ in 0..4 {
            adam.step(&loss(&a, &b).backward().expect("bwd")).expect("step");
        }
        let mut resumed =
            Adam::new(vec![("a".into(), a2.clone()), ("b".into(), b2.clone())], AdamConfig::default())
                .expect("adam");
        resumed.load(&path).expect("load");
        assert_eq!(resumed.lr(), 0.02);
        for _ in 0..4 {
            resumed.step(&loss(&a2, &b2).backward().expect("bwd")).expect("step");
        }
        let bits = |v: &Var| values(v).iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&a2), "{dtype:?}: a");
        assert_eq!(bits(&b), bits(&b2), "{dtype:?}: b");
    }
}

#[test]
fn load_rejects_mismatched_state() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("adam.safetensors");
    let (a, b) = vars(DType::F32);
    ours(&a, &b).save(&path).expect("save");
    let err_of = |adam: &mut Adam, p: &std::path::Path, kind: &str| {
        support::error_of(adam.load(p).expect_err("must fail"), kind)
    };
    let err = |adam: &mut Adam, p: &std::path::Path| err_of(adam, p, "checkpoint");
    // Another parameter name.
    let mut other =
        Adam::new(vec![("a".into(), a.clone()), ("c".into(), b.clone())], AdamConfig::default()).expect("a");
    let e = err(&mut other, &path);
    assert!(e.contains("\"c\""), "{e}");
    // Another shape.
    let c = Var::zeros((4, 1), DType::F32, &Device::Cpu).expect("c");
    let mut other =
        Adam::new(vec![("a".into(), a.clone()), ("b".into(), c)], AdamConfig::default()).expect("a");
    let e = err(&mut other, &path);
    assert!(e.contains("[4, 1]") && e.contains("[2, 2]"), "{e}");
    // Another dtype.
    let (a64, b64) = vars(DType::F64);
    let e = err(&mut ours(&a64, &b64), &path);
    assert!(e.contains("F32") && e.contains("F64"), "{e}");
    // Fewer parameters.
    let mut fewer = Adam::new(vec![("a".into(), a.clone())], AdamConfig::default()).expect("a");
    assert!(err(&mut fewer, &path).contains("2 parameters"));
    // A truncated file.
    let bytes = std::fs::read(&path).expect("read");
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() - 5]).expect("write");
    let e = err_of(&mut ours(&a, &b), &cut, "malformed");
    assert!(e.contains("cut.safetensors"), "{e}");
    let e = err_of(&mut ours(&a, &b), &dir.path().join("absent"), "io");
    assert!(e.contains("absent"), "{e}");
    // Duplicate names are refused up front.
    assert!(Adam::new(vec![("a".into(), a.clone()), ("a".into(), b)], AdamConfig::default()).is_err());
}
