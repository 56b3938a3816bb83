//! Never train on garbage: a NaN or infinite value in a step's inputs, loss, gradients or updated weights
//! stops the run with an error naming the step and the batch's samples, before anything of that step is
//! saved; the last good checkpoint is kept. (A reference feature with a NaN is refused when it is loaded:
//! `preflight::reference_features_are_checked_before_the_first_step`.)

use crate::support;

use candle_core::{Device, Tensor, Var};
use dprost::config::TrainConfig;
use dprost::nn::adam::{Adam, AdamConfig};
use dprost::run::checkpoint::Slot;
use dprost::run::run_dir::RunDir;
use dprost::train::{train, TrainOptions};
use dprost::Error;

fn tiny() -> TrainConfig {
    let mut c = support::tiny_train_config();
    c.data.objects = vec![1];
    c.model.stages = 1;
    c.optim.epochs = 2;
    c.run.checkpoint_every_steps = 1;
    c.run.workers = 1;
    c
}

/// Trains `config` in a fresh run folder until it fails; returns the error's context and message, after
/// checking that the checkpoint kept is the one of the step before the failing one.
fn failing_run(config: &TrainConfig) -> (String, String) {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::create(&dir.path().join("run"), config).unwrap();
    let err = train(config, &run, false, &TrainOptions::default()).unwrap_err();
    let Error::NonFinite { context, msg } = err else { panic!("expected a non-finite error, got {err}") };
    let failed: u64 = context.split("step ").nth(1).unwrap().trim().parse().unwrap();
    let kept = run.checkpoints().load(Slot::Last).unwrap().map(|s| s.progress.step);
    if failed == 1 {
        assert_eq!(kept, None, "{msg}");
        assert!(msg.contains("no checkpoint had been written yet"), "{msg}");
    } else {
        assert_eq!(kept, Some(failed - 1), "{msg}");
        assert!(msg.contains(&format!("the last good checkpoint (step {}) is kept", failed - 1)), "{msg}");
    }
    assert!(msg.contains("batch of scene/image/gt 1/"), "the batch's samples are named: {msg}");
    (context, msg)
}

#[test]
fn an_input_that_is_not_finite_in_f32_stops_the_run() {
    let (_dir, root) = support::copy_fixture("bop_tiny");
    let path = root.join("train/000001/scene_gt.json");
    let mut gt: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    gt["4"][0]["cam_t_m2c"] = serde_json::json!([0.0, 0.0, 1e300]);
    std::fs::write(&path, gt.to_string()).unwrap();
    let mut config = tiny();
    config.data.root = root;
    let (_, msg) = failing_run(&config);
    assert!(msg.contains("the input of scene 1 image 4 gt 0") && msg.contains("GT translation"), "{msg}");
    assert!(msg.contains(" 1/4/0"), "{msg}");
}

#[test]
fn a_non_finite_loss_stops_the_run() {
    let mut config = tiny();
    config.optim.lr = 1e37; // finite weights after step 1 whose forward pass overflows at step 2
    let (context, msg) = failing_run(&config);
    assert!(context.ends_with("step 2"), "{context}");
    assert!(msg.contains("the loss is NaN") || msg.contains("the loss is inf"), "{msg}");
}

#[test]
fn weights_that_are_not_finite_after_an_update_stop_the_run() {
    let mut config = tiny();
    config.optim.lr = 1e39; // finite in f64, infinite in the f32 update
    let (context, msg) = failing_run(&config);
    assert!(context.ends_with("step 1"), "{context}");
    assert!(msg.contains("the parameter stage0.") && msg.contains("after the update"), "{msg}");
}

#[test]
fn adam_refuses_a_non_finite_gradient_or_update_naming_the_parameter() {
    let w = Var::from_slice(&[1.0f32, 2.0, 3.0], 3, &Device::Cpu).unwrap();
    let ok = Var::from_slice(&[1.0f32], 1, &Device::Cpu).unwrap();
    let mut adam =
        Adam::new(vec![("a.ok".into(), ok.clone()), ("b.w".into(), w.clone())], AdamConfig::default())
            .unwrap();
    let nan = Tensor::new(&[1.0f32, f32::NAN, 1.0], &Device::Cpu).unwrap();
    let loss =
        ((w.as_tensor() * &nan).unwrap().sum_all().unwrap() + ok.as_tensor().sum_all().unwrap()).unwrap();
    let err = adam.step(&loss.backward().unwrap()).unwrap_err();
    let Error::NonFinite { context, msg } = &err else { panic!("expected a non-finite error, got {err}") };
    assert_eq!(context, "the gradient of b.w");
    assert!(msg.contains("NaN or infinite"), "{msg}");
    // A finite gradient with an infinite step size gives non-finite weights.
    let mut adam =
        Adam::new(vec![("b.w".into(), w.clone())], AdamConfig { lr: 1e39, ..AdamConfig::default() }).unwrap();
    let loss = w.as_tensor().sum_all().unwrap();
    let err = adam.step(&loss.backward().unwrap()).unwrap_err();
    assert!(matches!(&err, Error::NonFinite { context, .. } if context == "the parameter b.w"), "{err}");
}
