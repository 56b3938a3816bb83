//! The im2col convolution, the max-pool and the fused BatchNorm: gradients against central finite differences (f64) and values
//! against candle's stock ops where those are right.

use crate::support;

use candle_core::{DType, Device, Module, ModuleT, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use dprost::nn::activation::relu;
use dprost::nn::batch_norm::{BatchNorm2d, Tail};
use dprost::nn::conv::{conv2d, Conv2d, Conv2dConfig};
use dprost::nn::conv_forward_grads::conv2d_forward_grads;
use dprost::nn::pool::{max_pool2d, max_pool2d_slow};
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
    ([2, 2, 1, 1], 3, 3, 1, 1), // 3×3 same on 1×1 (layer4 of a small crop)
    ([1, 2, 2, 3], 2, 5, 1, 2), // 5×5 same, kernel larger than the image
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
fn conv_layer_bias_matches_stock_broadcast_add_and_finite_differences() {
    for dtype in [DType::F64, DType::F32] {
        let tol = if dtype == DType::F64 { 1e-12 } else { 1e-4 };
        let x = Var::from_tensor(&random(&[2, 3, 7, 9], 100, dtype)).expect("var");
        let w = Var::from_tensor(&random(&[4, 3, 3, 3], 101, dtype)).expect("var");
        let b = Var::from_tensor(&random(&[4], 102, dtype)).expect("var");
        let cfg = Conv2dConfig { stride: 2, padding: 2 };
        let layer = Conv2d::from_tensors(w.as_tensor().clone(), Some(b.as_tensor().clone()), cfg);
        let ours = layer.forward(&x).expect("ours");
        let stock =
            x.conv2d(&w, 2, 2, 1, 1).and_then(|y| y.broadcast_add(&b.reshape((1, 4, 1, 1))?)).expect("stock");
        assert!(max_abs_diff(&ours, &stock) < tol, "{dtype:?}: forward");
        let r = random(ours.dims(), 103, dtype);
        let g_ours = (&ours * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
        let g_stock = (&stock * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
        for (name, v) in [("input", &x), ("weight", &w), ("bias", &b)] {
            let (p, q) = (g_ours.get(v).expect("ours"), g_stock.get(v).expect("stock"));
            assert!(max_abs_diff(p, q) < tol, "{dtype:?}: {name} gradient");
        }
    }
    let x = random(&[2, 3, 5, 5], 104, DType::F64);
    let w = random(&[2, 3, 3, 3], 105, DType::F64);
    let b = random(&[2], 106, DType::F64);
    let r = random(&[2, 2, 3, 3], 107, DType::F64);
    let through_bias = |b: &Tensor| {
        let layer = Conv2d::from_tensors(w.clone(), Some(b.clone()), Conv2dConfig { stride: 2, padding: 1 });
        layer.forward(&x).and_then(|y| y * &r)
    };
    assert_gradient(&through_bias, &b, 1e-6, 1e-7, 1e-9);
}

/// Batches large enough that the op runs in several chunks (one image per chunk at 34×34 output, two at
/// 24×24 with a smaller last chunk, two at a strided 24×24).
const CHUNKED: &[([usize; 4], usize, usize, usize, usize)] =
    &[([3, 2, 34, 34], 3, 3, 1, 1), ([3, 2, 24, 24], 3, 3, 1, 1), ([3, 3, 47, 47], 2, 3, 2, 1)];

/// Batch-1 layers whose GEMMs are split by hand across threads: along the rows unevenly (48 output channels
/// at 9×9), and along the columns (20 channels at 17×17, and the weight gradient's 32 × 288 of the first).
const SPLIT: &[([usize; 4], usize, usize, usize, usize)] =
    &[([1, 32, 9, 9], 48, 3, 1, 1), ([1, 16, 17, 17], 20, 3, 1, 1), ([2, 24, 11, 11], 40, 3, 2, 1)];

/// Weight gradients summed column-major (at most 128 output channels, fewer than c·kh·kw: 128 at 3×3 from 16
/// channels, in two chunks) and row-major (more than 128 output channels; as many as c·kh·kw, a 1×1 kernel).
const WEIGHT_GRAD_LAYOUTS: &[([usize; 4], usize, usize, usize, usize)] =
    &[([4, 16, 20, 20], 128, 3, 1, 1), ([2, 16, 6, 6], 144, 3, 1, 1), ([2, 96, 5, 5], 96, 1, 1, 0)];

#[test]
fn conv_weight_gradient_in_either_layout_matches_candle_stock() {
    assert_conv_cases_match_stock(WEIGHT_GRAD_LAYOUTS, 140);
}

#[test]
fn conv_with_split_gemms_matches_candle_stock() {
    assert_conv_cases_match_stock(SPLIT, 120);
}

/// The bits of a convolution's output and both gradients, f32, on a pool of `threads` threads.
fn conv_bits_on(threads: usize, xs: [usize; 4], o: usize, k: usize, cfg: Conv2dConfig) -> Vec<Vec<u32>> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
    pool.install(|| {
        let x = Var::from_tensor(&random(&xs, 160, DType::F32)).expect("var");
        let w = Var::from_tensor(&random(&[o, xs[1], k, k], 161, DType::F32)).expect("var");
        let y = conv2d(&x, &w, cfg).expect("conv");
        let r = random(y.dims(), 162, DType::F32);
        let g = (&y * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
        let bits = |t: &Tensor| -> Vec<u32> {
            t.flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .expect("values")
                .iter()
                .map(|v| v.to_bits())
                .collect()
        };
        vec![bits(&y), bits(g.get(&x).expect("dx")), bits(g.get(&w).expect("dw"))]
    })
}

#[test]
fn conv_gives_the_same_bits_on_any_number_of_threads() {
    // Batch-1 ResNet layers whose GEMMs have few columns (7 × 7 = 49 outputs over 128 channels: halving the
    // rows would make parts that gemm sums in other k blocks) and a larger one split along its columns.
    let cases =
        [([1, 64, 13, 13], 128, 3, 2, 1), ([1, 128, 7, 7], 128, 3, 1, 1), ([2, 16, 24, 24], 64, 3, 1, 1)];
    for (xs, o, k, stride, padding) in cases {
        let cfg = Conv2dConfig { stride, padding };
        let one = conv_bits_on(1, xs, o, k, cfg);
        for threads in [2, 3, 7] {
            assert!(
                conv_bits_on(threads, xs, o, k, cfg) == one,
                "{xs:?} → {o}: {threads} threads differ from 1"
            );
        }
    }
}

#[test]
fn conv_gives_an_image_the_same_bits_in_any_batch() {
    // The last layers of a 32 px crop under the 7 × 7 stem have one output pixel, so a batch-1 GEMM has one
    // column (gemm's matrix-vector path) or, with few rows, sums each output as one dot product; a 4 × 4 map
    // has neither.
    let cases = [
        ([256, 2, 2], 512, 3, 2, 1),
        ([512, 1, 1], 512, 3, 1, 1),
        ([256, 2, 2], 512, 1, 2, 0),
        ([32, 1, 1], 64, 3, 1, 1),
        ([64, 4, 4], 64, 3, 1, 1),
    ];
    for ([c, h, w], o, k, stride, padding) in cases {
        let cfg = Conv2dConfig { stride, padding };
        let x = random(&[5, c, h, w], 170, DType::F32);
        let kernel = random(&[o, c, k, k], 171, DType::F32);
        let first = |b: usize| -> Vec<u32> {
            let y = conv2d(&x.narrow(0, 0, b).expect("narrow"), &kernel, cfg).expect("conv");
            let v = y.get(0).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1::<f32>()).expect("values");
            v.iter().map(|v| v.to_bits()).collect()
        };
        let alone = first(1);
        for b in [2, 5] {
            assert!(first(b) == alone, "[{c}, {h}, {w}] → {o}: the first image in a batch of {b} differs");
        }
    }
}

#[test]
fn conv_with_forward_conv_gradients_matches_the_fused_conv_and_finite_differences() {
    assert_convs_agree(CASES, 90, conv2d_forward_grads, conv2d);
    for (ci, &(xs, o, k, stride, padding)) in CASES.iter().enumerate() {
        let cfg = Conv2dConfig { stride, padding };
        let x = random(&xs, 130 + ci as u64, DType::F64);
        let w = random(&[o, xs[1], k, k], 140 + ci as u64, DType::F64);
        let r = random(conv2d(&x, &w, cfg).expect("conv").dims(), 150 + ci as u64, DType::F64);
        let weighted = |x: &Tensor, w: &Tensor| conv2d_forward_grads(x, w, cfg).and_then(|y| y * &r);
        assert_gradient(&|x| weighted(x, &w), &x, 1e-6, 1e-6, 1e-8);
        assert_gradient(&|w| weighted(&x, w), &w, 1e-6, 1e-6, 1e-8);
    }
}

#[test]
fn conv_in_chunks_matches_candle_stock() {
    assert_conv_cases_match_stock(CHUNKED, 80);
}

/// Each case's forward and both gradients in f64 against candle's stock convolution (forward within
/// 1e-12, gradients within 1e-10), with random tensors seeded from `seed`.
fn assert_conv_cases_match_stock(cases: &[([usize; 4], usize, usize, usize, usize)], seed: u64) {
    assert_convs_agree(cases, seed, conv2d, |x, w, cfg| x.conv2d(w, cfg.padding, cfg.stride, 1, 1));
}

/// Each case's forward and both gradients in f64 of the convolution `ours` against `reference` (forward
/// within 1e-12, gradients within 1e-10), with random tensors seeded from `seed`.
fn assert_convs_agree(
    cases: &[([usize; 4], usize, usize, usize, usize)],
    seed: u64,
    ours: impl Fn(&Tensor, &Tensor, Conv2dConfig) -> candle_core::Result<Tensor>,
    reference: impl Fn(&Tensor, &Tensor, Conv2dConfig) -> candle_core::Result<Tensor>,
) {
    for (ci, &(xs, o, k, stride, padding)) in cases.iter().enumerate() {
        let cfg = Conv2dConfig { stride, padding };
        let x = Var::from_tensor(&random(&xs, seed + ci as u64, DType::F64)).expect("var");
        let w = Var::from_tensor(&random(&[o, xs[1], k, k], seed + 10 + ci as u64, DType::F64)).expect("var");
        let (y, y_ref) = (ours(&x, &w, cfg).expect("ours"), reference(&x, &w, cfg).expect("reference"));
        assert_eq!(y.dims(), y_ref.dims(), "case {ci}: shape");
        assert!(max_abs_diff(&y, &y_ref) < 1e-12, "case {ci}: forward differs");
        let r = random(y.dims(), seed + 20 + ci as u64, DType::F64);
        let g = (&y * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
        let g_ref = (&y_ref * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
        for (name, v) in [("input", &x), ("weight", &w)] {
            let diff = max_abs_diff(g.get(v).expect("ours"), g_ref.get(v).expect("reference"));
            assert!(diff < 1e-10, "case {ci}: {name} gradient differs by {diff}");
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
        assert_gradient(&|x| max_pool2d_slow(x, k, s, p).and_then(|y| y * &r), &x, 1e-7, 1e-6, 1e-8);
    }
}

#[test]
fn max_pool_matches_stock_and_fallback() {
    for (ci, &(xs, k, s, p)) in POOLS.iter().enumerate() {
        let x = Var::from_tensor(&random(&xs, 100 + ci as u64, DType::F32)).expect("var");
        let ours = max_pool2d(&x, k, s, p).expect("pool");
        let fallback = max_pool2d_slow(&x, k, s, p).expect("fallback");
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
    // A NaN in a window wins and takes the gradient, as in PyTorch.
    let x = Var::from_tensor(&Tensor::new(&[[[[1.0f64, f64::NAN], [3.0, 2.0]]]], &Device::Cpu).expect("x"))
        .expect("var");
    let y = max_pool2d(&x, 2, 2, 0).expect("pool");
    assert!(y.flatten_all().and_then(|t| t.to_vec1::<f64>()).expect("y")[0].is_nan());
    let g = y.sum_all().and_then(|s| s.backward()).expect("bwd");
    let g: Vec<f64> = g.get(&x).expect("g").flatten_all().and_then(|t| t.to_vec1()).expect("g");
    assert_eq!(g, vec![0., 1., 0., 0.]);
    // Ties: the gradient goes to the first maximum only, as in PyTorch.
    let x = Var::from_tensor(&Tensor::ones((1, 1, 2, 2), DType::F64, &Device::Cpu).expect("x")).expect("var");
    let g = max_pool2d(&x, 2, 2, 0).and_then(|y| y.sum_all()).and_then(|y| y.backward()).expect("bwd");
    let g: Vec<f64> = g.get(&x).expect("g").flatten_all().and_then(|t| t.to_vec1()).expect("g");
    assert_eq!(g, vec![1., 0., 0., 0.]);
    assert!(max_pool2d(&x, 2, 2, 2).is_err(), "padding over half the kernel");
}

/// Our BatchNorm2d and candle-nn's (PyTorch semantics), each on its own VarMap with the same parameters.
fn batch_norms(dtype: DType) -> (BatchNorm2d, candle_nn::BatchNorm, VarMap, VarMap) {
    let (ours_map, stock_map) = (VarMap::new(), VarMap::new());
    let ours = BatchNorm2d::new(VarBuilder::from_varmap(&ours_map, dtype, &Device::Cpu), 3).expect("bn");
    let cfg = candle_nn::BatchNormConfig { eps: 1e-5, remove_mean: true, affine: true, momentum: 0.1 };
    let stock =
        candle_nn::batch_norm(3, cfg, VarBuilder::from_varmap(&stock_map, dtype, &Device::Cpu)).expect("bn");
    for (i, name) in ["weight", "bias", "running_mean", "running_var"].iter().enumerate() {
        let mut v = random(&[3], 200 + i as u64, dtype);
        if name.starts_with("running_var") || *name == "weight" {
            v = (v.abs().expect("abs") + 0.5).expect("pos");
        }
        ours_map.data().lock().expect("lock")[*name].set(&v).expect("set");
        stock_map.data().lock().expect("lock")[*name].set(&v).expect("set");
    }
    (ours, stock, ours_map, stock_map)
}

#[test]
fn batch_norm_matches_candle_nn_in_train_and_eval() {
    for dtype in [DType::F64, DType::F32] {
        let tol = if dtype == DType::F64 { 1e-12 } else { 1e-5 };
        let (ours, stock, ours_map, stock_map) = batch_norms(dtype);
        let x = random(&[2, 3, 5, 4], 210, dtype).affine(2.0, 0.3).expect("x");
        let x = Var::from_tensor(&x).expect("var");
        let r = random(&[2, 3, 5, 4], 211, dtype);
        for train in [true, true, false] {
            let a = ours.forward_t(&x, train).expect("ours");
            let b = stock.forward_t(&x, train).expect("stock");
            assert!(max_abs_diff(&a, &b) < tol, "{dtype:?} train={train}: forward");
            for name in ["running_mean", "running_var"] {
                let (p, q) =
                    (&ours_map.data().lock().expect("l")[name], &stock_map.data().lock().expect("l")[name]);
                assert!(max_abs_diff(p.as_tensor(), q.as_tensor()) < tol, "{dtype:?}: {name}");
            }
            let ga = (&a * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            let gb = (&b * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            assert!(
                max_abs_diff(ga.get(&x).expect("g"), gb.get(&x).expect("g")) < tol,
                "{dtype:?} train={train}: dx"
            );
            for name in ["weight", "bias"] {
                let (p, q) =
                    (&ours_map.data().lock().expect("l")[name], &stock_map.data().lock().expect("l")[name]);
                let (gp, gq) = (ga.get(p.as_tensor()).expect("g"), gb.get(q.as_tensor()).expect("g"));
                assert!(max_abs_diff(gp, gq) < tol, "{dtype:?} train={train}: d{name}");
            }
        }
    }
}

#[test]
fn batch_norm_gradients_match_finite_differences() {
    let (ours, _, map, _) = batch_norms(DType::F64);
    let x = (random(&[2, 3, 4, 3], 220, DType::F64) * 1.5).expect("x");
    let r = random(&[2, 3, 4, 3], 221, DType::F64);
    // Training mode (batch statistics): the input gradient couples all elements of a channel.
    assert_gradient(&|x| ours.forward_t(x, true).and_then(|y| y * &r), &x, 1e-6, 1e-6, 1e-8);
    let w = map.data().lock().expect("lock")["weight"].as_tensor().clone();
    let b = map.data().lock().expect("lock")["bias"].as_tensor().clone();
    let with = |w: &Tensor, b: &Tensor| {
        let vm = VarMap::new();
        let bn = BatchNorm2d::new(VarBuilder::from_varmap(&vm, DType::F64, &Device::Cpu), 3).expect("bn");
        vm.data().lock().expect("lock")["weight"].set(w).expect("set");
        vm.data().lock().expect("lock")["bias"].set(b).expect("set");
        (vm, bn)
    };
    let (vm, bn) = with(&w, &b);
    let g = bn.forward_t(&x, true).and_then(|y| (y * &r)?.sum_all()).and_then(|y| y.backward()).expect("bwd");
    let analytic_w = g.get(vm.data().lock().expect("lock")["weight"].as_tensor()).expect("gw").clone();
    let numeric_w =
        support::finite_difference(&|w| with(w, &b).1.forward_t(&x, true).and_then(|y| y * &r), &w, 1e-6);
    assert!(max_abs_diff(&analytic_w, &numeric_w) < 1e-7, "weight gradient");
    let analytic_b = g.get(vm.data().lock().expect("lock")["bias"].as_tensor()).expect("gb").clone();
    let numeric_b =
        support::finite_difference(&|b| with(&w, b).1.forward_t(&x, true).and_then(|y| y * &r), &b, 1e-6);
    assert!(max_abs_diff(&analytic_b, &numeric_b) < 1e-7, "bias gradient");
}

/// `relu(bn(x))` and `relu(bn(x) + r)` of the fused op against candle-nn's BatchNorm followed by stock ReLU and
/// add, in train and eval mode: values, running statistics and the gradients of x, r, weight and bias.
#[test]
fn batch_norm_tails_match_stock_composition() {
    for dtype in [DType::F64, DType::F32] {
        let tol = if dtype == DType::F64 { 1e-12 } else { 2e-5 };
        let (ours, stock, ours_map, stock_map) = batch_norms(dtype);
        let x =
            Var::from_tensor(&random(&[2, 3, 5, 4], 240, dtype).affine(2.0, 0.3).expect("x")).expect("var");
        let res = Var::from_tensor(&random(&[2, 3, 5, 4], 241, dtype)).expect("var");
        let r = random(&[2, 3, 5, 4], 242, dtype);
        for (train, tail) in [(true, 1), (true, 2), (false, 1), (false, 2), (true, 0)] {
            let a = match tail {
                0 => ours.forward_tail(&x, train, Tail::Identity),
                1 => ours.forward_tail(&x, train, Tail::Relu),
                _ => ours.forward_tail(&x, train, Tail::AddRelu(&res)),
            }
            .expect("ours");
            let y = stock.forward_t(&x, train).expect("stock");
            let b = match tail {
                0 => y,
                1 => y.relu().expect("relu"),
                _ => (y + res.as_tensor()).and_then(|t| t.relu()).expect("add relu"),
            };
            let case = format!("{dtype:?} train={train} tail={tail}");
            assert!(max_abs_diff(&a, &b) < tol, "{case}: forward");
            for name in ["running_mean", "running_var"] {
                let (p, q) =
                    (&ours_map.data().lock().expect("l")[name], &stock_map.data().lock().expect("l")[name]);
                assert!(max_abs_diff(p.as_tensor(), q.as_tensor()) < tol, "{case}: {name}");
            }
            let ga = (&a * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            let gb = (&b * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
            let diff = |p: &Tensor, q: &Tensor| max_abs_diff(ga.get(p).expect("g"), gb.get(q).expect("g"));
            assert!(diff(&x, &x) < tol, "{case}: dx");
            if tail == 2 {
                assert!(diff(&res, &res) < tol, "{case}: dr");
            }
            for name in ["weight", "bias"] {
                let (p, q) =
                    (&ours_map.data().lock().expect("l")[name], &stock_map.data().lock().expect("l")[name]);
                assert!(diff(p.as_tensor(), q.as_tensor()) < tol, "{case}: d{name}");
            }
        }
    }
}

#[test]
fn batch_norm_add_relu_gradients_match_finite_differences() {
    let (ours, _, _, _) = batch_norms(DType::F64);
    let x = (random(&[2, 3, 4, 3], 250, DType::F64) * 1.5).expect("x");
    let res = random(&[2, 3, 4, 3], 251, DType::F64);
    let r = random(&[2, 3, 4, 3], 252, DType::F64);
    for train in [true, false] {
        let through_x = |x: &Tensor| ours.forward_tail(x, train, Tail::AddRelu(&res)).and_then(|y| y * &r);
        assert_gradient(&through_x, &x, 1e-6, 1e-6, 1e-8);
        let through_r = |res: &Tensor| ours.forward_tail(&x, train, Tail::AddRelu(res)).and_then(|y| y * &r);
        assert_gradient(&through_r, &res, 1e-6, 1e-6, 1e-8);
    }
}

#[test]
fn relu_matches_stock_and_finite_differences() {
    let x = random(&[2, 3, 4, 5], 230, DType::F64);
    let r = random(&[2, 3, 4, 5], 231, DType::F64);
    assert_gradient(&|x| relu(x).and_then(|y| y * &r), &x, 1e-7, 1e-6, 1e-9);
    // At exactly 0 the gradient is 0, as in PyTorch.
    let v = Var::from_tensor(&Tensor::new(&[-1.0f32, 0.0, 2.0], &Device::Cpu).expect("t")).expect("var");
    let y = relu(&v).expect("relu");
    assert_eq!(y.to_vec1::<f32>().expect("y"), vec![0.0, 0.0, 2.0]);
    let g = y.sum_all().and_then(|s| s.backward()).expect("bwd");
    assert_eq!(g.get(&v).expect("g").to_vec1::<f32>().expect("g"), vec![0.0, 0.0, 1.0]);
    // Away from 0 it agrees with candle's stock relu (whose gradient at 0 is 1).
    let x = Var::from_tensor(&x).expect("var");
    let ours =
        (relu(&x).expect("relu") * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
    let stock =
        (x.relu().expect("relu") * &r).and_then(|t| t.sum_all()).and_then(|t| t.backward()).expect("bwd");
    assert_eq!(max_abs_diff(ours.get(&x).expect("g"), stock.get(&x).expect("g")), 0.0);
}
