//! Checkpoints and the run directory: atomic writes (the sidecar lands last), truncated, corrupt or missing
//! files refused as a corrupt checkpoint, the RNG state round trip, resume discovery and metrics.jsonl handling.

use crate::support;
use candle_core::{DType, Device};
use candle_nn::VarMap;
use dprost::config::TrainConfig;
use dprost::model::loss::StageLoss;
use dprost::run::checkpoint::{content_hash, CheckpointDir, Progress, RunningMetrics, Slot};
use dprost::run::run_dir::{MetricsRecord, RunDir};
use dprost::util::rng::{derived_rng, RngState};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

fn progress(step: u64) -> Progress {
    Progress {
        epoch: 3,
        batch: 2,
        step,
        rng: RngState::capture(&ChaCha8Rng::seed_from_u64(step)),
        metrics: RunningMetrics { train_loss: Some(0.5), ..RunningMetrics::default() },
        best_score: Some(1.25),
    }
}

fn varmap(value: f32) -> VarMap {
    let vm = VarMap::new();
    vm.get((3, 4), "w", candle_nn::Init::Const(value as f64), DType::F32, &Device::Cpu).unwrap();
    vm
}

/// A safetensors file of one tensor of bytes, `data`, holding `bytes`: a checkpoint file's content.
fn safetensors_of(bytes: &[u8]) -> Vec<u8> {
    use safetensors::tensor::{Dtype, TensorView};
    let view = TensorView::new(Dtype::U8, vec![bytes.len()], bytes).unwrap();
    safetensors::serialize([("data", view)], None).unwrap()
}

/// Writes [`safetensors_of`] `bytes` as a checkpoint file.
fn bytes_writer(bytes: Vec<u8>) -> impl Fn(&Path) -> dprost::Result<()> {
    let file = safetensors_of(&bytes);
    move |p: &Path| std::fs::write(p, &file).map_err(|e| dprost::Error::io(p, e))
}

#[test]
fn save_then_load_round_trips_weights_and_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    let ck = CheckpointDir::new(dir.path()).unwrap();
    assert!(ck.load(Slot::Last).unwrap().is_none(), "no checkpoint yet");
    let vm = varmap(2.5);
    let save_w = |p: &Path| vm.save(p).map_err(dprost::Error::from);
    let opt = bytes_writer(vec![7u8; 1000]);
    let written = ck.save(Slot::Last, "abc", progress(10), &save_w, Some(&opt)).unwrap();
    let read = ck.load(Slot::Last).unwrap().expect("checkpoint");
    assert_eq!(read, written);
    assert_eq!(read.progress, progress(10));
    assert_eq!(read.config_hash, "abc");
    let mut loaded = varmap(0.0);
    loaded.load(ck.file_path(&read.weights)).unwrap();
    let w: Vec<f32> =
        loaded.data().lock().unwrap()["w"].as_tensor().flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(w, vec![2.5; 12]);
    let optimizer = std::fs::read(ck.file_path(read.optimizer.as_ref().unwrap())).unwrap();
    assert_eq!(optimizer, safetensors_of(&[7u8; 1000]));
}

#[test]
fn failed_write_leaves_the_previous_checkpoint_intact() {
    let dir = tempfile::tempdir().unwrap();
    let ck = CheckpointDir::new(dir.path()).unwrap();
    let w1 = bytes_writer(vec![1u8; 64]);
    let first = ck.save(Slot::Last, "h", progress(5), &w1, Some(&w1)).unwrap();
    let w2 = bytes_writer(vec![2u8; 64]);
    let fail = |p: &Path| -> dprost::Result<()> {
        std::fs::write(p, [9u8; 10]).unwrap();
        Err(dprost::Error::io(p, std::io::Error::other("disk full")))
    };
    assert!(ck.save(Slot::Last, "h", progress(6), &w2, Some(&fail)).is_err());
    let still = ck.load(Slot::Last).unwrap().expect("the old checkpoint");
    assert_eq!(still, first, "the sidecar did not move");
    assert_eq!(std::fs::read(ck.file_path(&still.weights)).unwrap(), safetensors_of(&[1u8; 64]));
    // A later successful save cleans up the orphans of the failed one.
    ck.save(Slot::Last, "h", progress(7), &w2, Some(&w2)).unwrap();
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["last-00000007.optimizer.safetensors", "last-00000007.weights.safetensors", "last.json"]
    );
}

#[test]
fn last_and_best_coexist() {
    let dir = tempfile::tempdir().unwrap();
    let ck = CheckpointDir::new(dir.path()).unwrap();
    let w = bytes_writer(vec![3u8; 16]);
    ck.save(Slot::Best, "h", progress(4), &w, None).unwrap();
    ck.save(Slot::Last, "h", progress(4), &w, Some(&w)).unwrap();
    ck.save(Slot::Last, "h", progress(8), &w, Some(&w)).unwrap();
    let best = ck.load(Slot::Best).unwrap().unwrap();
    assert_eq!(best.progress.step, 4);
    assert!(best.optimizer.is_none());
    assert_eq!(ck.load(Slot::Last).unwrap().unwrap().progress.step, 8);
}

#[test]
fn truncated_file_is_refused_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let ck = CheckpointDir::new(dir.path()).unwrap();
    let vm = varmap(1.0);
    let save_w = |p: &Path| vm.save(p).map_err(dprost::Error::from);
    let s = ck.save(Slot::Last, "h", progress(1), &save_w, None).unwrap();
    let path = ck.file_path(&s.weights);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let msg = support::error_of(ck.load(Slot::Last).unwrap_err(), "checkpoint");
    assert!(msg.contains("truncated") && msg.contains(&s.weights.file), "{msg}");
}

#[test]
fn corrupt_or_missing_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let ck = CheckpointDir::new(dir.path()).unwrap();
    let w = bytes_writer((0..=255u8).collect());
    let s = ck.save(Slot::Last, "h", progress(1), &w, Some(&w)).unwrap();
    let opt = ck.file_path(s.optimizer.as_ref().unwrap());
    let mut bytes = std::fs::read(&opt).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&opt, &bytes).unwrap();
    let msg = support::error_of(ck.load(Slot::Last).unwrap_err(), "checkpoint");
    assert!(msg.contains("corrupt") && msg.contains("optimizer"), "{msg}");
    std::fs::remove_file(&opt).unwrap();
    let msg = support::error_of(ck.load(Slot::Last).unwrap_err(), "checkpoint");
    assert!(msg.contains("missing") && msg.contains("incomplete"), "{msg}");
}

#[test]
fn truncated_sidecar_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let ck = CheckpointDir::new(dir.path()).unwrap();
    let w = bytes_writer(vec![0u8; 8]);
    ck.save(Slot::Last, "h", progress(1), &w, None).unwrap();
    let side = ck.sidecar_path(Slot::Last);
    let text = std::fs::read_to_string(&side).unwrap();
    std::fs::write(&side, &text[..text.len() / 2]).unwrap();
    let msg = support::error_of(ck.load(Slot::Last).unwrap_err(), "checkpoint");
    assert!(
        msg.contains("last.json") && msg.contains("corrupt checkpoint file") && msg.contains("JSON"),
        "{msg}"
    );
}

#[test]
fn content_hash_sees_every_byte_and_the_length() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f");
    let mut data: Vec<u8> = (0..3_000_005u32).map(|i| (i * 31 % 251) as u8).collect();
    std::fs::write(&p, &data).unwrap();
    let (n, h0) = content_hash(&p).unwrap();
    assert_eq!(n, data.len() as u64);
    data[2_999_999] ^= 0x80;
    std::fs::write(&p, &data).unwrap();
    assert_ne!(content_hash(&p).unwrap().1, h0, "a flipped bit in the tail changes the hash");
    data[2_999_999] ^= 0x80;
    data.push(0);
    std::fs::write(&p, &data).unwrap();
    assert_ne!(content_hash(&p).unwrap().1, h0, "a zero byte appended changes the hash");
}

#[test]
fn rng_state_round_trips_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    rng.set_stream(3);
    for _ in 0..37 {
        rng.next_u32();
    }
    let state = RngState::capture(&rng);
    let json = serde_json::to_string(&state).unwrap();
    let back: RngState = serde_json::from_str(&json).unwrap();
    let mut restored = back.restore().unwrap();
    let a: Vec<u64> = (0..100).map(|_| rng.random()).collect();
    let b: Vec<u64> = (0..100).map(|_| restored.random()).collect();
    assert_eq!(a, b);
    let bad = RngState { seed: "zz".into(), ..state };
    assert!(support::error_of(bad.restore().unwrap_err(), "data").contains("seed"));
}

#[test]
fn derived_rngs_depend_on_every_tag() {
    let draw = |tags: &[u64]| derived_rng(7, tags).next_u64();
    assert_eq!(draw(&[1, 2]), draw(&[1, 2]));
    assert_ne!(draw(&[1, 2]), draw(&[2, 1]));
    assert_ne!(draw(&[1, 2]), draw(&[1, 3]));
    assert_ne!(derived_rng(7, &[1]).next_u64(), derived_rng(8, &[1]).next_u64());
}

fn train_record(step: u64) -> MetricsRecord {
    MetricsRecord::Train {
        epoch: 0,
        step,
        lr: 1e-4,
        loss: 1.0,
        stages: vec![StageLoss { gm: 0.5, gd: 0.5, re_deg: 10.0 }],
        samples_per_s: 3.0,
        data_wait: 0.1,
    }
}

#[test]
fn run_dir_create_open_and_resume_discovery() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("run");
    let mut config = TrainConfig::default();
    config.optim.epochs = 7;
    let run = RunDir::create(&root, &config).unwrap();
    assert!(!run.has_checkpoint());
    let err = support::error_of(RunDir::create(&root, &config).unwrap_err(), "checkpoint");
    assert!(err.contains("--resume"), "{err}");
    let w = bytes_writer(vec![1u8; 8]);
    run.checkpoints().save(Slot::Last, &config.result_hash(), progress(9), &w, Some(&w)).unwrap();
    let (reopened, back) = RunDir::open(&root).unwrap();
    assert_eq!(back, config.with_absolute_paths().unwrap(), "the config comes back, with absolute paths");
    assert!(reopened.has_checkpoint());
    let side = reopened.checkpoints().load(Slot::Last).unwrap().unwrap();
    assert_eq!(side.progress.step, 9);
    assert_eq!(side.config_hash, config.result_hash());
    let err = support::error_of(RunDir::open(&dir.path().join("nothing")).unwrap_err(), "io");
    assert!(err.contains("nothing: no such run folder"), "{err}");
}

#[test]
fn metrics_append_read_truncate() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::create(&dir.path().join("run"), &TrainConfig::default()).unwrap();
    for s in 1..=5 {
        run.append_metrics(&train_record(s)).unwrap();
    }
    let mut text = std::fs::read_to_string(run.metrics_path()).unwrap();
    text.push_str("{\"kind\":\"train\",\"ep");
    std::fs::write(run.metrics_path(), &text).unwrap();
    let recs = run.read_metrics().unwrap();
    assert_eq!(recs.len(), 5, "a cut-off last line is skipped");
    run.keep_metrics_until(3, 0).unwrap();
    let steps: Vec<u64> = run.read_metrics().unwrap().iter().map(|r| r.step()).collect();
    assert_eq!(steps, vec![1, 2, 3]);
    std::fs::write(run.metrics_path(), "garbage\n{}\n").unwrap();
    let err = support::error_of(run.read_metrics().unwrap_err(), "malformed");
    assert!(err.contains("line 1"), "{err}");
}

#[test]
fn loss_curve_png_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let recs: Vec<_> = (1..=20).map(train_record).collect();
    let path = dir.path().join("loss.png");
    dprost::run::loss_curve::write_loss_curve(&recs, &path).unwrap();
    let img = image::open(&path).unwrap();
    assert_eq!((img.width(), img.height()), (800, 500));
}
