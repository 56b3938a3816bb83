//! The ResNet backbone and the stage network: parity with an independent NumPy implementation, torchvision
//! names, identity heads, BatchNorm train/eval behaviour and pretrained-weight loading.

use crate::support;
use candle_core::{DType, Device, ModuleT, Tensor};
use candle_nn::{VarBuilder, VarMap};
use dprost::nn::conv::ConvImpl;
use dprost::nn::pretrained::load_torchvision;
use dprost::nn::refiner::StageNet;
use dprost::nn::resnet::{ResNet, ResNetConfig, Stem};
use std::collections::HashMap;

/// Numbers printed by `scripts/nn_parity_reference.py` (NumPy, float64, convolution as a sum of shifted
/// strided slices — no im2col): a ResNet18 StageNet with closed-form weights on a fixed 2×6×32×32 input, one
/// training-mode pass (batch statistics; running statistics updated) and then one eval-mode pass.
struct Reference {
    /// Sum of each stage's (layer1..4) output.
    train_sums: &'static [f64],
    /// Sum of squares of each stage's output.
    train_sq: &'static [f64],
    train_rot: &'static [f64],
    train_trans: &'static [f64],
    /// `backbone.bn1.running_mean[..4]` after the training pass.
    running_mean_bn1: &'static [f64],
    /// `backbone.layer4.1.bn2.running_var[..4]` after the training pass.
    running_var_l4: &'static [f64],
    eval_sums: &'static [f64],
    eval_sq: &'static [f64],
    eval_rot: &'static [f64],
    eval_trans: &'static [f64],
}

/// `scripts/nn_parity_reference.py`, stem official.
const OFFICIAL: Reference = Reference {
    train_sums: &[1.171832166488e+04, 5.231534829541e+03, 4.111766123173e+03, 3.685897735563e+03],
    train_sq: &[2.696874402354e+04, 1.017248348665e+04, 9.331843379952e+03, 8.095289548459e+03],
    train_rot: &[
        -4.471945735570e-01,
        -3.320561244324e-01,
        -2.028331356551e-01,
        -9.669715997223e-02,
        -4.062667141514e-02,
        -4.052891068564e-02,
        4.458268637914e-01,
        -8.900488875138e-03,
        -5.129323779932e-01,
        -8.627822947317e-01,
        -9.138486333200e-01,
        -6.356127689570e-01,
    ],
    train_trans: &[
        1.820140346617e-01,
        3.652499888586e-01,
        5.263509458885e-01,
        3.980435139860e-01,
        -6.914718593725e-02,
        -4.192169883375e-01,
    ],
    running_mean_bn1: &[-5.237966259104e-02, -3.697376403752e-02, -3.458110065629e-03, 3.207713314391e-02],
    running_var_l4: &[1.217801515427e+00, 1.296686101494e+00, 1.189073885012e+00, 9.425776455022e-01],
    eval_sums: &[3.896908516219e+03, 3.930419919727e+03, 9.561112223529e+02, 9.297537211132e+02],
    eval_sq: &[4.046296688250e+03, 7.264763614734e+03, 5.788990633286e+02, 5.360623529491e+02],
    eval_rot: &[
        6.270067873751e-01,
        8.052429330163e-01,
        7.583289497411e-01,
        4.977453980163e-01,
        1.162700434274e-01,
        -2.470185644925e-01,
        6.299393096787e-01,
        8.068260835813e-01,
        7.585196095999e-01,
        4.970344913454e-01,
        1.154859490951e-01,
        -2.470365326816e-01,
    ],
    eval_trans: &[
        4.072719644267e-01,
        4.446857425224e-01,
        2.664625187314e-01,
        4.077518398016e-01,
        4.435682055127e-01,
        2.641709497653e-01,
    ],
};

/// `scripts/nn_parity_reference.py`, stem torchvision.
const TORCHVISION: Reference = Reference {
    train_sums: &[1.207969071563e+04, 3.490980818120e+03, 1.848212791854e+03, 7.717027321247e+02],
    train_sq: &[3.073546287823e+04, 7.539667884865e+03, 4.144863319575e+03, 9.245224598948e+02],
    train_rot: &[
        -1.055298311768e-01,
        -8.034996866155e-02,
        -1.193499815562e-01,
        -1.934129759834e-01,
        -2.582807975328e-01,
        -2.742184868232e-01,
        -2.785661192529e-01,
        6.707244514599e-02,
        2.746308659346e-01,
        2.868680284506e-01,
        1.235609881815e-01,
        -1.288386856157e-01,
    ],
    train_trans: &[
        3.617789026112e-01,
        3.920610378903e-01,
        3.452528575790e-01,
        7.001841237402e-01,
        9.809033807260e-01,
        1.033044346586e+00,
    ],
    running_mean_bn1: &[-4.157030265273e-02, -3.762337197269e-02, 4.880600678362e-03, 3.550719814267e-02],
    running_var_l4: &[1.037514080995e+00, 1.026601730495e+00, 1.227247277915e+00, 1.272082661943e+00],
    eval_sums: &[6.130908693994e+03, 4.120935923002e+03, 4.538672190233e+02, 2.357583994948e+02],
    eval_sq: &[8.159656624665e+03, 1.094517091786e+04, 2.967870596758e+02, 1.377771991244e+02],
    eval_rot: &[
        6.740599818735e-01,
        8.372540559848e-01,
        7.628541107699e-01,
        4.812154994456e-01,
        1.020016996723e-01,
        -2.304979961218e-01,
        7.035062593835e-01,
        8.642646495269e-01,
        7.804855194459e-01,
        4.857253928992e-01,
        9.425139452278e-02,
        -2.454094767158e-01,
    ],
    eval_trans: &[
        5.546352135596e-01,
        5.589377322353e-01,
        3.182326411585e-01,
        5.647806770931e-01,
        5.607875676096e-01,
        3.075470993342e-01,
    ],
};

/// The closed-form value of element `j` of the tensor with index `tag` in the sorted name list (as in the script).
fn value(j: usize, tag: usize) -> f64 {
    (0.7 * j as f64 + 1.3 * tag as f64 + 0.5).sin() * (0.013 * j as f64 + 2.1 * tag as f64).cos()
}

/// Sets every variable of `varmap` to the script's deterministic values.
fn set_parity_weights(varmap: &VarMap) {
    let vars = varmap.data().lock().expect("lock");
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    for (tag, name) in names.iter().enumerate() {
        let var = &vars[*name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let v: Vec<f64> = (0..n).map(|j| value(j, tag)).collect();
        let scaled: Vec<f64> = if name.ends_with("running_mean") {
            v.iter().map(|x| 0.1 * x).collect()
        } else if name.ends_with("running_var") {
            v.iter().map(|x| 1.0 + 0.5 * x.abs()).collect()
        } else if dims.len() == 4 {
            let s = (2.0 / (n / dims[0]) as f64).sqrt() * 2f64.sqrt();
            v.iter().map(|x| s * x).collect()
        } else if name.ends_with("head.weight") {
            v.iter().map(|x| 0.05 * x).collect()
        } else if name.ends_with(".bias") {
            v.iter().map(|x| 0.1 * x).collect()
        } else {
            v.iter().map(|x| 1.0 + 0.2 * x).collect()
        };
        var.set(&Tensor::from_vec(scaled, dims, &Device::Cpu).expect("t")).expect("set");
    }
}

fn parity_input() -> Tensor {
    let v: Vec<f64> = (0..2 * 6 * 32 * 32).map(|j| 0.5 + 0.5 * (0.37 * j as f64).sin()).collect();
    Tensor::from_vec(v, (2, 6, 32, 32), &Device::Cpu).expect("x")
}

fn values(t: &Tensor) -> Vec<f64> {
    t.flatten_all().and_then(|t| t.to_vec1()).expect("values")
}

fn assert_close(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        // The reference is printed with 13 significant digits.
        assert!((g - w).abs() <= 1e-9 * (1.0 + w.abs()), "{what}[{i}]: got {g:.12e}, reference {w:.12e}");
    }
}

fn stage_stats(stages: &[Tensor]) -> (Vec<f64>, Vec<f64>) {
    let sum = |t: &Tensor| t.sum_all().and_then(|s| s.to_scalar::<f64>()).expect("sum");
    (stages.iter().map(sum).collect(), stages.iter().map(|s| sum(&s.sqr().expect("sqr"))).collect())
}

fn check_parity(stem: Stem, r: &Reference) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F64, &Device::Cpu);
    let cfg = ResNetConfig { depth: 18, in_channels: 6, stem, conv: ConvImpl::Fused };
    let net = StageNet::new(vb, &cfg).expect("net");
    set_parity_weights(&varmap);
    let x = parity_input();
    for (train, sums, sq, rot, trans) in [
        (true, r.train_sums, r.train_sq, r.train_rot, r.train_trans),
        (false, r.eval_sums, r.eval_sq, r.eval_rot, r.eval_trans),
    ] {
        let mode = if train { "train" } else { "eval" };
        // Eval-mode stage outputs here, after the training pass has updated the running statistics; the
        // train-mode ones are checked below on reset weights.
        if !train {
            let (s, q) = stage_stats(&net.backbone().stages_t(&x, false).expect("stages"));
            assert_close(&s, sums, &format!("{stem:?} {mode} stage sums"));
            assert_close(&q, sq, &format!("{stem:?} {mode} stage sums of squares"));
        }
        let (got_rot, got_trans) = net.forward_t(&x, train).expect("forward");
        assert_close(&values(&got_rot), rot, &format!("{stem:?} {mode} rot"));
        assert_close(&values(&got_trans), trans, &format!("{stem:?} {mode} trans"));
        if train {
            let vars = varmap.data().lock().expect("lock");
            let head = |name: &str| values(&vars[name].as_tensor().narrow(0, 0, 4).expect("narrow"));
            assert_close(&head("backbone.bn1.running_mean"), r.running_mean_bn1, "bn1 running mean");
            assert_close(
                &head("backbone.layer4.1.bn2.running_var"),
                r.running_var_l4,
                "layer4.1.bn2 running var",
            );
        }
    }
    // Train-mode stage outputs of a network reset to the same weights (stats are recomputed from the batch).
    set_parity_weights(&varmap);
    let (s, q) = stage_stats(&net.backbone().stages_t(&x, true).expect("stages"));
    assert_close(&s, r.train_sums, &format!("{stem:?} train stage sums"));
    assert_close(&q, r.train_sq, &format!("{stem:?} train stage sums of squares"));
}

#[test]
fn stage_net_matches_numpy_reference_official_stem() {
    check_parity(Stem::Official3x3, &OFFICIAL);
}

#[test]
fn stage_net_matches_numpy_reference_torchvision_stem() {
    check_parity(Stem::Torchvision7x7, &TORCHVISION);
}

fn names(depth: usize, stem: Stem) -> (VarMap, Vec<String>) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    ResNet::new(vb, &ResNetConfig { depth, in_channels: 6, stem, conv: ConvImpl::Fused }).expect("net");
    let mut names: Vec<String> = varmap.data().lock().expect("lock").keys().cloned().collect();
    names.sort();
    (varmap, names)
}

#[test]
fn parameter_names_follow_torchvision() {
    // torchvision's resnet34 state_dict has 218 entries: 36 num_batches_tracked and fc.{weight,bias} dropped
    // leave 180; resnet18 has 122 → 100. The official stem adds conv1.bias.
    let (_, n34) = names(34, Stem::Torchvision7x7);
    assert_eq!(n34.len(), 180);
    let (_, n18) = names(18, Stem::Torchvision7x7);
    assert_eq!(n18.len(), 100);
    let (vm, n18o) = names(18, Stem::Official3x3);
    assert_eq!(n18o.len(), 101);
    for name in [
        "conv1.weight",
        "bn1.running_var",
        "layer1.1.conv2.weight",
        "layer2.0.downsample.0.weight",
        "layer2.0.downsample.1.running_mean",
        "layer4.1.bn2.bias",
    ] {
        assert!(n18.iter().any(|n| n == name), "missing {name}");
    }
    assert!(n34.iter().any(|n| n == "layer3.5.bn2.weight"));
    assert!(!n18.iter().any(|n| n.starts_with("layer1.0.downsample")), "layer1 has no downsample");
    let vars = vm.data().lock().expect("lock");
    assert_eq!(vars["conv1.weight"].dims(), &[64, 6, 3, 3]);
    assert_eq!(vars["layer3.0.downsample.0.weight"].dims(), &[256, 128, 1, 1]);
    assert!(ResNet::new(
        VarBuilder::from_varmap(&VarMap::new(), DType::F32, &Device::Cpu),
        &ResNetConfig { depth: 50, in_channels: 6, stem: Stem::Official3x3, conv: ConvImpl::Fused }
    )
    .is_err());
}

#[test]
fn heads_give_the_identity_update_at_init() {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let net = StageNet::new(
        vb,
        &ResNetConfig { depth: 18, in_channels: 6, stem: Stem::Official3x3, conv: ConvImpl::Fused },
    )
    .expect("net");
    let x = Tensor::rand(0f32, 1f32, (2, 6, 32, 32), &Device::Cpu).expect("x");
    for train in [true, false] {
        let (rot, trans) = net.forward_t(&x, train).expect("forward");
        let rot: Vec<Vec<f32>> = rot.to_vec2().expect("rot");
        let trans: Vec<Vec<f32>> = trans.to_vec2().expect("trans");
        for b in 0..2 {
            assert_eq!(rot[b], vec![1., 0., 0., 0., 1., 0.]);
            assert_eq!(trans[b], vec![0., 0., 1.]);
        }
    }
    // Existing variables are not overwritten by a second construction on the same map.
    let vars = varmap.data().lock().expect("lock");
    vars["rot_head.bias"].set(&Tensor::zeros(6, DType::F32, &Device::Cpu).expect("z")).expect("set");
    drop(vars);
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    StageNet::new(
        vb,
        &ResNetConfig { depth: 18, in_channels: 6, stem: Stem::Official3x3, conv: ConvImpl::Fused },
    )
    .expect("net");
    let vars = varmap.data().lock().expect("lock");
    assert_eq!(values(&vars["rot_head.bias"].as_tensor().to_dtype(DType::F64).expect("f64")), vec![0.0; 6]);
}

#[test]
fn batch_norm_updates_stats_in_train_and_uses_them_in_eval() {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F64, &Device::Cpu);
    let net = ResNet::new(
        vb,
        &ResNetConfig { depth: 18, in_channels: 6, stem: Stem::Official3x3, conv: ConvImpl::Fused },
    )
    .expect("net");
    let x = (parity_input() * 3.0).expect("x");
    let stat = |name: &str| values(varmap.data().lock().expect("lock")[name].as_tensor());
    let before = stat("bn1.running_mean");
    assert_eq!(before, vec![0.0; 64]);
    let eval1 = values(&net.forward_t(&x, false).expect("eval"));
    assert_eq!(stat("bn1.running_mean"), before, "eval mode must not touch running stats");
    assert_eq!(values(&net.forward_t(&x, false).expect("eval")), eval1, "eval is deterministic");
    net.forward_t(&x, true).expect("train");
    let after = stat("bn1.running_mean");
    assert!(after.iter().zip(&before).any(|(a, b)| a != b), "train mode must update running stats");
    assert!(stat("layer4.1.bn2.running_var").iter().any(|v| *v != 1.0));
    let eval2 = values(&net.forward_t(&x, false).expect("eval"));
    assert!(eval1.iter().zip(&eval2).any(|(a, b)| (a - b).abs() > 1e-9), "eval uses the updated stats");
}

/// A torchvision-style ResNet18 state_dict (RGB 7×7 stem, fc, num_batches_tracked) saved as safetensors.
fn fake_torchvision_file(
    dir: &std::path::Path,
    edit: impl Fn(&mut HashMap<String, Tensor>),
) -> std::path::PathBuf {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    ResNet::new(
        vb,
        &ResNetConfig { depth: 18, in_channels: 3, stem: Stem::Torchvision7x7, conv: ConvImpl::Fused },
    )
    .expect("net");
    let mut map: HashMap<String, Tensor> =
        varmap.data().lock().expect("lock").iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect();
    map.insert("fc.weight".into(), Tensor::zeros((1000, 512), DType::F32, &Device::Cpu).expect("fc"));
    map.insert("fc.bias".into(), Tensor::zeros(1000, DType::F32, &Device::Cpu).expect("fc"));
    map.insert("bn1.num_batches_tracked".into(), Tensor::new(&[7i64], &Device::Cpu).expect("nbt"));
    edit(&mut map);
    let path = dir.join("resnet18.safetensors");
    candle_core::safetensors::save(&map, &path).expect("save");
    path
}

#[test]
fn pretrained_weights_load_with_both_stems() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = fake_torchvision_file(dir.path(), |_| {});
    let file = candle_core::safetensors::load(&path, &Device::Cpu).expect("load");
    for stem in [Stem::Torchvision7x7, Stem::Official3x3] {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F64, &Device::Cpu);
        StageNet::new(vb, &ResNetConfig { depth: 18, in_channels: 6, stem, conv: ConvImpl::Fused })
            .expect("net");
        let conv1_before = values(varmap.data().lock().expect("lock")["backbone.conv1.weight"].as_tensor());
        load_torchvision(&varmap, "backbone.", &path, stem).expect("load");
        let vars = varmap.data().lock().expect("lock");
        let f64v = |t: &Tensor| values(&t.to_dtype(DType::F64).expect("f64"));
        assert_eq!(
            f64v(vars["backbone.layer3.1.conv2.weight"].as_tensor()),
            f64v(&file["layer3.1.conv2.weight"])
        );
        assert_eq!(f64v(vars["backbone.bn1.running_var"].as_tensor()), f64v(&file["bn1.running_var"]));
        let conv1 = vars["backbone.conv1.weight"].as_tensor();
        match stem {
            Stem::Torchvision7x7 => {
                let half =
                    f64v(&(file["conv1.weight"].to_dtype(DType::F64).expect("f64") / 2.0).expect("half"));
                assert_eq!(f64v(&conv1.narrow(1, 0, 3).expect("rgb")), half, "render half");
                assert_eq!(f64v(&conv1.narrow(1, 3, 3).expect("rgb")), half, "crop half");
            }
            Stem::Official3x3 => assert_eq!(values(conv1), conv1_before, "3×3 stem keeps its random init"),
        }
    }
}

#[test]
fn pretrained_errors_name_the_tensor() {
    let dir = tempfile::tempdir().expect("tmp");
    let load_as = |path: &std::path::Path, kind: &str| {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        StageNet::new(
            vb,
            &ResNetConfig { depth: 18, in_channels: 6, stem: Stem::Torchvision7x7, conv: ConvImpl::Fused },
        )
        .expect("net");
        support::error_of(
            load_torchvision(&varmap, "backbone.", path, Stem::Torchvision7x7).expect_err("must fail"),
            kind,
        )
    };
    let load = |path: &std::path::Path| load_as(path, "checkpoint");
    let e = load(&fake_torchvision_file(dir.path(), |m| {
        m.remove("layer2.1.bn1.weight");
    }));
    assert!(e.contains("layer2.1.bn1.weight") && e.contains("missing"), "{e}");
    let e = load(&fake_torchvision_file(dir.path(), |m| {
        m.insert(
            "layer1.0.conv1.weight".into(),
            Tensor::zeros((64, 64, 1, 1), DType::F32, &Device::Cpu).expect("t"),
        );
    }));
    assert!(
        e.contains("layer1.0.conv1.weight") && e.contains("[64, 64, 1, 1]") && e.contains("[64, 64, 3, 3]"),
        "{e}"
    );
    let e = load(&fake_torchvision_file(dir.path(), |m| {
        m.insert(
            "layer3.2.conv1.weight".into(),
            Tensor::zeros((256, 256, 3, 3), DType::F32, &Device::Cpu).expect("t"),
        );
    }));
    assert!(e.contains("layer3.2.conv1.weight") && e.contains("not part of this network"), "{e}");
    let e = load_as(&dir.path().join("absent.safetensors"), "io");
    assert!(e.contains("absent.safetensors"), "{e}");
    std::fs::write(dir.path().join("junk.safetensors"), b"not a safetensors file").expect("write");
    let e = load_as(&dir.path().join("junk.safetensors"), "malformed");
    assert!(e.contains("junk.safetensors"), "{e}");
}

#[test]
fn an_images_features_are_the_same_bits_in_any_batch() {
    // At 32 px the 7 × 7 stem leaves layer4 one pixel, the 3 × 3 stem two by two.
    for (stem, size) in [(Stem::Torchvision7x7, 32), (Stem::Torchvision7x7, 33), (Stem::Official3x3, 32)] {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let cfg = ResNetConfig { depth: 18, in_channels: 6, stem, conv: ConvImpl::Fused };
        let net = ResNet::new(vb, &cfg).expect("net");
        let x = Tensor::rand(0f32, 1f32, (3, 6, size, size), &Device::Cpu).expect("x");
        let first = |b: usize| -> Vec<Vec<u32>> {
            let stages = net.stages_t(&x.narrow(0, 0, b).expect("narrow"), false).expect("stages");
            let bits = |t: &Tensor| t.get(0).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1::<f32>());
            stages.iter().map(|t| bits(t).expect("values").iter().map(|v| v.to_bits()).collect()).collect()
        };
        let alone = first(1);
        for b in [2, 3] {
            assert!(first(b) == alone, "{stem:?} at {size} px: the first image in a batch of {b} differs");
        }
    }
}
