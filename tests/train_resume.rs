//! The training loop on the bop_tiny fixture with a tiny config (ResNet18, 32-px crops, the mesh
//! projector so that no reference needs carving): a run stopped mid-epoch, or killed mid-epoch, and
//! resumed ends with exactly the weights of an uninterrupted run; the run directory holds what it should
//! (a NaN in a step: `non_finite`).

use crate::support;

use candle_core::Device;
use dprost::config::TrainConfig;
use dprost::data::TrainingSet;
use dprost::run::checkpoint::Slot;
use dprost::run::load::{checkpoint_weights, weights_file, TrainedCascade};
use dprost::run::run_dir::{MetricsRecord, RunDir, StageScore};
use dprost::train::validate::Validator;
use dprost::train::{train, StepHook, StopReason, TrainOptions};
use dprost::Error;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

fn tiny_config() -> TrainConfig {
    let mut c = support::tiny_train_config();
    c.data.objects = vec![1];
    c.optim.epochs = 2;
    c.optim.lr_drops = vec![1];
    c.validation.fraction = 0.25;
    c.validation.every_epochs = 1;
    c.run.seed = 3;
    c.run.workers = 1;
    c.run.log_every = 1;
    c
}

fn same_weights(a: &RunDir, b: &RunDir) {
    let wa = checkpoint_weights(a, Slot::Last).unwrap();
    let wb = checkpoint_weights(b, Slot::Last).unwrap();
    assert_eq!(wa.keys().collect::<Vec<_>>(), wb.keys().collect::<Vec<_>>());
    for (name, ta) in &wa {
        let x: Vec<f32> = ta.flatten_all().unwrap().to_vec1().unwrap();
        let y: Vec<f32> = wb[name].flatten_all().unwrap().to_vec1().unwrap();
        assert!(x == y, "{name} differs");
    }
}

fn train_losses(run: &RunDir) -> Vec<(u64, f64)> {
    run.read_metrics()
        .unwrap()
        .into_iter()
        .filter_map(|r| match r {
            MetricsRecord::Train { step, loss, .. } => Some((step, loss)),
            _ => None,
        })
        .collect()
}

#[test]
fn stopped_and_resumed_run_matches_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config();
    let full = RunDir::create(&dir.path().join("full"), &config).unwrap();
    let s = train(&config, &full, false, &TrainOptions::default()).unwrap();
    assert_eq!(s.stopped, StopReason::Finished);
    assert_eq!((s.epochs_done, s.steps), (2, 6), "9 training instances in batches of 3: 3 steps per epoch");
    let part = RunDir::create(&dir.path().join("part"), &config).unwrap();
    let opts = TrainOptions { max_steps: Some(2), ..TrainOptions::default() };
    let s = train(&config, &part, false, &opts).unwrap();
    assert_eq!((s.stopped, s.steps, s.epochs_done), (StopReason::MaxSteps, 2, 0));
    let side = part.checkpoints().load(Slot::Last).unwrap().unwrap();
    assert_eq!((side.progress.epoch, side.progress.batch, side.progress.step), (0, 2, 2), "mid-epoch");
    let (reopened, stored) = RunDir::open(part.root()).unwrap();
    assert_eq!(stored, config.with_absolute_paths().unwrap(), "stored with absolute paths");
    let mut with_test = stored.clone();
    with_test.validation.test_split = Some("test".into());
    let s = train(&with_test, &reopened, true, &TrainOptions::default()).unwrap();
    assert_eq!((s.stopped, s.steps, s.epochs_done), (StopReason::Finished, 6, 2));
    same_weights(&full, &reopened);
    assert_eq!(train_losses(&full), train_losses(&reopened), "the resumed run logs the same losses");
    for f in ["config.json", "metrics.jsonl", "loss.png", "summary.json", "checkpoints/best.json"] {
        assert!(full.root().join(f).exists(), "{f}");
    }
    let vals: Vec<_> = full
        .read_metrics()
        .unwrap()
        .into_iter()
        .filter(|r| matches!(r, MetricsRecord::Validation { .. }))
        .collect();
    assert_eq!(vals.len(), 2, "validation after each epoch");
    // The last checkpoint, loaded again, scores the validation part exactly as the run's last validation did.
    let set = Arc::new(TrainingSet::open(&config.data, config.run.seed, config.validation.fraction).unwrap());
    let weights = weights_file(&full, Slot::Last).unwrap();
    let model = TrainedCascade::load(config.clone(), &weights, set.dataset(), &Device::Cpu).unwrap();
    let scores =
        Validator::new(&set, &config).unwrap().run(&model.cascade, &set, &config, &Device::Cpu).unwrap();
    let MetricsRecord::Validation { initial, stages, .. } = &vals[1] else { unreachable!() };
    let close = |a: &StageScore, b: &StageScore| {
        let v = |s: &StageScore| [s.add_01d, s.proj2d_5px, s.re_deg, s.te_mm];
        v(a).iter().zip(v(b)).all(|(x, y)| (x - y).abs() <= 1e-12 * y.abs().max(1.0))
    };
    assert!(close(&scores.0, initial), "{:?} vs {initial:?}", scores.0);
    assert!(scores.1.iter().zip(stages).all(|(a, b)| close(a, b)), "{:?} vs {stages:?}", scores.1);
    // The test split scored with the best checkpoint at the end, every instance in the validation role.
    let (initial, stages) = s.test.expect("validation.test_split was set");
    assert_eq!(stages.len(), 2);
    assert!(initial.re_deg > 0.0 && initial.te_mm.is_finite() && stages[1].te_mm.is_finite());
    let test = TrainingSet::open_for_evaluation(&config.data, &config.data.pbr).unwrap();
    assert_eq!((test.validation.len(), test.train.len()), (4, 0));
}

#[test]
fn a_resume_that_trains_no_step_keeps_the_summary_of_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = tiny_config();
    config.run.log_every = 4;
    let full = RunDir::create(&dir.path().join("full"), &config).unwrap();
    let whole = train(&config, &full, false, &TrainOptions::default()).unwrap();
    assert_eq!(whole.steps, 6);
    let part = RunDir::create(&dir.path().join("part"), &config).unwrap();
    let opts = TrainOptions { max_steps: Some(6), ..TrainOptions::default() };
    let first = train(&config, &part, false, &opts).unwrap();
    assert_eq!((first.stopped, first.steps), (StopReason::MaxSteps, 6));
    let resumed = train(&config, &part, true, &TrainOptions::default()).unwrap();
    assert_eq!((resumed.stopped, resumed.steps, resumed.epochs_done), (StopReason::Finished, 6, 2));
    assert_eq!(train_losses(&full), train_losses(&part));
    assert_eq!(resumed.last_loss, whole.last_loss, "the last window metrics.jsonl logged, step 4's");
    assert_eq!(resumed.last_validation, whole.last_validation);
    assert!(resumed.last_validation.is_some());
    assert_eq!(resumed.best_score, whole.best_score);
    assert_eq!(resumed.samples_per_s, first.samples_per_s, "the throughput of the process that trained");
    assert!(resumed.samples_per_s > 0.0 && resumed.wall_s >= first.wall_s);
}

/// The step after which the child run marks its progress and waits to be killed: one step past its last
/// checkpoint (checkpoints every 2 steps).
const KILL_AFTER_STEP: u64 = 3;

/// Run by `killed_run_resumes_to_the_same_weights` in a child process, which kills it once it has trained
/// step 3 and written `reached` (its checkpoint is step 2's).
#[test]
#[ignore = "a child process of killed_run_resumes_to_the_same_weights; needs DPROST_TEST_KILL_DIR"]
fn child_training_to_be_killed() {
    let dir = std::env::var("DPROST_TEST_KILL_DIR").expect("DPROST_TEST_KILL_DIR names the run folder");
    let (run, config) = RunDir::open(Path::new(&dir)).unwrap();
    let marker = run.root().join("reached");
    let hook = StepHook(Arc::new(move |step| {
        if step == KILL_AFTER_STEP {
            std::fs::write(&marker, step.to_string()).unwrap();
            loop {
                std::thread::sleep(Duration::from_secs(1));
            }
        }
    }));
    train(&config, &run, false, &TrainOptions { after_step: Some(hook), ..TrainOptions::default() }).unwrap();
}

#[test]
fn killed_run_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = tiny_config();
    config.model.stages = 1;
    config.run.checkpoint_every_steps = 2;
    let killed = RunDir::create(&dir.path().join("killed"), &config).unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "train_resume::child_training_to_be_killed", "--ignored", "--nocapture"])
        .args(["--test-threads", "1"])
        .env("DPROST_TEST_KILL_DIR", killed.root())
        .spawn()
        .unwrap();
    // Wait for the child's event (no clock involved); a child that ends on its own fails the test.
    while !killed.root().join("reached").exists() {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the child run ended ({status}) before reaching step {KILL_AFTER_STEP}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let side = killed.checkpoints().load(Slot::Last).unwrap().expect("a checkpoint before the kill");
    assert_eq!(side.progress.step, 2, "killed after step 3, one past the last checkpoint");
    let s = train(&config, &killed, true, &TrainOptions::default()).unwrap();
    assert_eq!(s.steps, 6);
    let full = RunDir::create(&dir.path().join("full"), &config).unwrap();
    train(&config, &full, false, &TrainOptions::default()).unwrap();
    same_weights(&full, &killed);
    assert_eq!(train_losses(&full), train_losses(&killed), "metrics.jsonl reads as one uninterrupted run");
}

#[test]
fn resume_refuses_another_config() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = tiny_config();
    config.model.stages = 1;
    let run = RunDir::create(&dir.path().join("run"), &config).unwrap();
    let opts = TrainOptions { max_steps: Some(1), ..TrainOptions::default() };
    train(&config, &run, false, &opts).unwrap();
    let mut other = config.clone();
    other.optim.lr = 5e-4;
    let err = train(&other, &run, true, &TrainOptions::default()).unwrap_err();
    assert!(matches!(&err, Error::Checkpoint { msg, .. } if msg.contains("another config")), "{err}");
}
