//! The im2col convolution and the max-pool: gradients against central finite differences (f64) and values
//! against candle's stock ops where those are right.

mod support;

use candle_core::{DType, Device, Module, Tensor, Var};
use dprost::nn::conv::{conv2d, Conv2d, Conv2dConfig};
use dprost::nn::pool::{max_pool2d, max_pool2d_stock};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use support::assert_gradient;

/// A tensor of uniform values in [-1, 1) from a seeded generator.
fn random(shape: &[usize], seed: u64, dtype: DType) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).and_then(|t| t.to_dtype(dtype)).expect("tensor")
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b)
        .and_then(|d| d.abs())
        .and_then(|d| d.flatten_all())
        .and_then(|d| d.max(0))
        .and_then(|d| d.to_dtype(DType::F64))
        .and_then(|d| d.to_scalar::<f64>())
        .expect("diff")
}

/// (input shape, out channels, kernel, stride, padding) cases covering ResNet's convolutions.
const CASES: &[([usize; 4], usize, usize, usize, usize)] = &[
    ([2, 3, 6, 5], 4, 3, 1, 1), // 3×3 same, non-square input
    ([1, 2, 7, 7], 3, 3, 2, 2), // the official 3×3/s2/p2 stem
    ([2, 2, 9, 8], 2, 7, 2, 3), // torchvision's 7×7/s2/p3 stem
    ([2, 3, 6, 6], 4, 1, 2, 0), // 1×1/s2 downsample
    ([1, 2, 5, 6], 3, 3, 2, 1), // 3×3/s2/p1 block entry
];

#[test]
fn conv_gradients_match_finite_differences() {
    for (ci, &(xs, o, k, stride, padding)) in CASES.iter().enumerate() {
        let cfg = Conv2dConfig { stride, padding };
        let x = random(&xs, 10 + ci as u64, DType::F64);
        let w = random(&[o, xs[1], k, k], 20 + ci as u64, DType::F64);
        let b = random(&[o], 30 + ci as u64, DType::F64);
        let y_shape = conv2d(&x, &w, cfg).expect("conv").dims().to_vec();
        // A fixed random weighting makes every output element matter differently.
        let r = random(&y_shape, 40 + ci as u64, DType::F64);
        let layer = |x: &Tensor, w: &Tensor, b: &Tensor| {
            Conv2d::from_tensors(w.clone(), Some(b.clone()), cfg).forward(x).and_then(|y| y * &r)
        };
        assert_gradient(&|x| layer(x, &w, &b), &x, 1e-6, 1e-6, 1e-8);
        assert_gradient(&|w| layer(&x, w, &b), &w, 1e-6, 1e-6, 1e-8);
        assert_gradient(&|b| layer(&x, &w, b), &b, 1e-6, 1e-6, 1e-8);
    }
}

#[test]
fn conv_matches_candle_stock_forward_and_backward() {
    for dtype in [DType::F64, DType::F32] {
        for (ci, &(xs, o, k, stride, padding)) in CASES.iter().enumerate() {
            let x = Var::from_tensor(&random(&xs, 50 + ci as u64, dtype)).expect("var");
            let w = Var::from_tensor(&random(&[o, xs[1], k, k], 60 + ci as u64, dtype)).expect("var");
            let ours = conv2d(&x, &w, Conv2dConfig { stride, padding }).expect("ours");
            let stock = x.conv2d(&w, padding, stride, 1, 1).expect("stock");
            assert_eq!(ours.dims(), stock.dims(), "case {ci}: shape");
            let tol = if dtype == DType::F64 { 1e-12 } else { 1e-4 };
            assert!(max_abs_diff(&ours, &stock) < tol, "case {ci} {dtype:?}: forward differs");
            // candle's stock input gradient has the wrong shape when the stride does not divide the padded
            // extent (here the 9×8 case: its transposed convolution has no output padding); compare there
            // only the forward: finite differences check our backward.
            if (xs[2] + 2 * padding - k) % stride != 0 || (xs[3] + 2 * padding - k) % stride != 0 {
                continue;
            }
            let r = random(ours.dims(), 70 + ci as u64, dtype);
            let g_ours = (&ours * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            let g_stock = (&stock * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            for (name, v) in [("input", &x), ("weight", &w)] {
                let a = g_ours.get(v).expect("our grad");
                let b = g_stock.get(v).expect("stock grad");
                assert!(max_abs_diff(a, b) < tol, "case {ci} {dtype:?}: {name} gradient differs");
            }
        }
    }
}

#[test]
fn conv_analytic_case() {
    // A 1×1 input channel, 2×2 all-ones kernel, stride 1, padding 1 on [[1,2],[3,4]]: each output is the sum
    // of the input values under the window.
    let x = Tensor::new(&[[[[1f64, 2.], [3., 4.]]]], &Device::Cpu).expect("x");
    let w = Tensor::ones((1, 1, 2, 2), DType::F64, &Device::Cpu).expect("w");
    let y = conv2d(&x, &w, Conv2dConfig { stride: 1, padding: 1 }).expect("conv");
    let got: Vec<Vec<f64>> =
        y.squeeze(0).and_then(|t| t.squeeze(0)).and_then(|t| t.to_vec2()).expect("values");
    assert_eq!(got, vec![vec![1., 3., 2.], vec![4., 10., 6.], vec![3., 7., 4.]]);
}

#[test]
fn conv_rejects_mismatched_channels() {
    let x = random(&[1, 3, 5, 5], 1, DType::F32);
    let w = random(&[2, 4, 3, 3], 2, DType::F32);
    let err = conv2d(&x, &w, Conv2dConfig::default()).expect_err("must fail");
    assert!(err.to_string().contains("3 channels"), "{err}");
    let w = random(&[2, 3, 9, 9], 2, DType::F32);
    assert!(conv2d(&x, &w, Conv2dConfig::default()).is_err(), "kernel larger than the input");
}

/// (input shape, kernel, stride, padding) pool cases.
const POOLS: &[([usize; 4], usize, usize, usize)] =
    &[([2, 3, 7, 6], 3, 2, 1), ([1, 2, 8, 8], 2, 2, 0), ([1, 2, 5, 5], 3, 1, 1), ([2, 1, 6, 7], 3, 3, 0)];

#[test]
fn max_pool_gradient_matches_finite_differences() {
    for (ci, &(xs, k, s, p)) in POOLS.iter().enumerate() {
        // Distinct values (no ties) keep the max differentiable at the probe points.
        let x = random(&xs, 80 + ci as u64, DType::F64);
        let r = random(max_pool2d(&x, k, s, p).expect("pool").dims(), 90 + ci as u64, DType::F64);
        assert_gradient(&|x| max_pool2d(x, k, s, p).and_then(|y| y * &r), &x, 1e-7, 1e-6, 1e-8);
        assert_gradient(&|x| max_pool2d_stock(x, k, s, p).and_then(|y| y * &r), &x, 1e-7, 1e-6, 1e-8);
    }
}

#[test]
fn max_pool_matches_stock_and_fallback() {
    for (ci, &(xs, k, s, p)) in POOLS.iter().enumerate() {
        let x = Var::from_tensor(&random(&xs, 100 + ci as u64, DType::F32)).expect("var");
        let ours = max_pool2d(&x, k, s, p).expect("pool");
        let fallback = max_pool2d_stock(&x, k, s, p).expect("fallback");
        assert_eq!(max_abs_diff(&ours, &fallback), 0.0, "case {ci}: forward vs fallback");
        if k == s && p == 0 {
            let stock = x.max_pool2d(k).expect("stock");
            assert_eq!(max_abs_diff(&ours, &stock), 0.0, "case {ci}: forward vs candle");
        }
        let r = random(ours.dims(), 110 + ci as u64, DType::F32);
        let ga = (&ours * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
        let gb = (&fallback * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
        assert!(max_abs_diff(ga.get(&x).expect("g"), gb.get(&x).expect("g")) < 1e-6, "case {ci}: backward");
    }
}

#[test]
fn max_pool_analytic_case_and_padding() {
    // 3×3/s2/p1 on a 4×4 ramp: windows are clipped by the −∞ padding, never by zeros.
    let v: Vec<f64> = (0..16).map(|i| -(i as f64)).collect();
    let x = Tensor::from_vec(v, (1, 1, 4, 4), &Device::Cpu).expect("x");
    let y = max_pool2d(&x, 3, 2, 1).expect("pool");
    let got: Vec<Vec<f64>> =
        y.squeeze(0).and_then(|t| t.squeeze(0)).and_then(|t| t.to_vec2()).expect("values");
    assert_eq!(got, vec![vec![0., -1.], vec![-4., -5.]]);
    // Ties: the gradient goes to the first maximum only, as in PyTorch.
    let x = Var::from_tensor(&Tensor::ones((1, 1, 2, 2), DType::F64, &Device::Cpu).expect("x")).expect("var");
    let g = max_pool2d(&x, 2, 2, 0).and_then(|y| y.sum_all()).and_then(|y| y.backward()).expect("bwd");
    let g: Vec<f64> = g.get(&x).expect("g").flatten_all().and_then(|t| t.to_vec1()).expect("g");
    assert_eq!(g, vec![1., 0., 0., 0.]);
    assert!(max_pool2d(&x, 2, 2, 2).is_err(), "padding over half the kernel");
}
