//! A run folder is never a dead end: a run that fails before its first checkpoint is started again by the
//! same command, a start that fails leaves no folder it made, the stored config works from any folder, a
//! refused resume names each differing key while logging and checkpoint keys may change, one process trains
//! in a folder at a time, a resumed run's `metrics.jsonl` reads line for line as an uninterrupted run's, and a
//! finished run resumed, or one resumed with `--max-steps` at or below its step, leaves its files as they are.

use crate::support;

use dprost::config::TrainConfig;
use dprost::run::lock::RunLock;
use dprost::run::run_dir::{MetricsRecord, RunDir};
use dprost::train::{open_or_resume, train, Existing, Start, StopReason, TrainOptions};
use dprost::Error;
use std::ffi::OsStr;
use std::path::Path;

/// The tiny config on object 1 of `root`, training into `run`.
fn tiny_on(root: &Path, run: &Path) -> TrainConfig {
    let mut c = support::tiny_run_config(run);
    c.data.root = root.to_path_buf();
    c
}

/// A run in `dir/run` of the tiny config, trained one step; its folder and config.
fn one_step_run(dir: &Path) -> (std::path::PathBuf, TrainConfig) {
    let root = dir.join("run");
    let config = tiny_on(&support::fixture("bop_tiny"), &root);
    let opened = open_or_resume(&root, &config, Existing::Refuse).unwrap();
    let opts = TrainOptions { max_steps: Some(1), ..TrainOptions::default() };
    train(&config, &opened.run, false, &opts).unwrap();
    (root, config)
}

fn train_cli(cwd: Option<&Path>, args: &[&OsStr]) -> support::Ran {
    let mut all: Vec<&OsStr> = vec!["train".as_ref()];
    all.extend_from_slice(args);
    support::dprost_in(cwd, &all)
}

#[test]
fn a_failed_start_does_not_block_the_same_command() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let image = root.join("train/000001/rgb/000004.png");
    let saved = std::fs::read(&image).unwrap();
    std::fs::remove_file(&image).unwrap();
    let run = dir.path().join("runs/new/run");
    let file = support::write_config(dir.path(), "tiny.json", &tiny_on(&root, &run));
    let args: [&OsStr; 2] = ["--config".as_ref(), file.as_os_str()];
    let first = train_cli(None, &args);
    assert_eq!(first.code, Some(3), "a missing image: exit code 3\n{}", first.stderr);
    assert!(first.stderr.contains("rgb/000004.png"), "{}", first.stderr);
    assert!(!dir.path().join("runs").exists(), "the failed start removes the folders it made");

    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("notes.txt"), "mine").unwrap();
    let kept = train_cli(None, &args);
    assert_eq!(kept.code, Some(2), "{}", kept.stderr);
    let said = format!("run.dir: {} is not empty and holds no run (it holds notes.txt)", run.display());
    assert!(kept.stderr.contains(&said), "{}", kept.stderr);
    let mut left: Vec<_> = std::fs::read_dir(&run).unwrap().map(|e| e.unwrap().file_name()).collect();
    left.sort();
    assert_eq!(left, ["notes.txt"], "a folder of the user's files is refused, and kept as it was");
    std::fs::remove_file(run.join("notes.txt")).unwrap();
    std::fs::write(&image, saved).unwrap();
    let second = train_cli(None, &args);
    assert_eq!(second.code, Some(0), "{}", second.stderr);
    assert!(second.stdout.contains("training finished"), "{}", second.stdout);
}

#[test]
fn a_refused_resume_names_each_differing_key_and_logging_keys_may_change() {
    let dir = tempfile::tempdir().unwrap();
    let (root, config) = one_step_run(dir.path());
    let mut other = config.clone();
    other.optim.lr = 2e-3;
    other.model.n_z = 16;
    let err = open_or_resume(&root, &other, Existing::Continue).unwrap_err();
    let Error::Checkpoint { msg, .. } = &err else { panic!("expected a checkpoint error, got {err}") };
    assert!(msg.contains("keys that change the result"), "{msg}");
    assert!(msg.contains("optim.lr: 0.001 → 0.002") && msg.contains("model.n_z: 8 → 16"), "{msg}");
    let way_out = format!("`dprost train --resume {}` without --config continues the run", root.display());
    assert!(msg.contains(&way_out) && msg.contains("set another run.dir"), "{msg}");
    let mut neutral = config.clone();
    neutral.run.log_every = 7;
    neutral.run.checkpoint_every_steps = 5;
    neutral.run.workers = 0;
    neutral.validation.test_split = Some("test".into());
    assert_eq!(open_or_resume(&root, &neutral, Existing::Continue).unwrap().start, Start::Resume);
    assert_eq!(neutral.result_hash(), config.result_hash());
}

#[test]
fn a_run_works_from_any_folder() {
    let (dir, _) = support::copy_fixture("bop_tiny");
    std::fs::create_dir(dir.path().join("cfgs")).unwrap();
    let mut config = tiny_on(Path::new("../bop_tiny"), Path::new("runs/tiny"));
    config.optim.epochs = 2;
    let file = support::write_config(&dir.path().join("cfgs"), "tiny.json", &config);
    let args: [&OsStr; 4] =
        ["--config".as_ref(), "cfgs/tiny.json".as_ref(), "--max-steps".as_ref(), "1".as_ref()];
    let ran = train_cli(Some(dir.path()), &args);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(file.exists() && ran.stdout.contains("stopped at --max-steps"), "{}", ran.stdout);
    let run = dir.path().join("runs/tiny");
    let (_, stored) = RunDir::open(&run).unwrap();
    assert_eq!(stored.data.root, dir.path().join("bop_tiny"), "absolute, without `..`");
    assert_eq!(stored.run.dir.as_deref(), Some(run.as_path()));
    let elsewhere = tempfile::tempdir().unwrap();
    let ran = train_cli(Some(elsewhere.path()), &["--resume".as_ref(), run.as_os_str()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stdout.contains("training finished: 2 epochs"), "{}", ran.stdout);
    // A config file named without a folder resolves against the working folder.
    support::write_config(dir.path(), "here.json", &tiny_on(Path::new("bop_tiny"), Path::new("runs/here")));
    let args: [&OsStr; 4] = ["--config".as_ref(), "here.json".as_ref(), "--max-steps".as_ref(), "1".as_ref()];
    let ran = train_cli(Some(dir.path()), &args);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let (_, stored) = RunDir::open(&dir.path().join("runs/here")).unwrap();
    assert_eq!(stored.data.root, dir.path().join("bop_tiny"));
}

#[test]
fn a_run_folder_from_before_the_symmetric_loss_opens_as_it_trained() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("old");
    RunDir::create(&run, &tiny_on(Path::new("bop_tiny"), &run)).unwrap();
    let path = run.join("config.json");
    let mut stored: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(stored["loss"]["symmetric"], "auto", "written in full");
    stored["loss"].as_object_mut().unwrap().remove("symmetric");
    std::fs::write(&path, stored.to_string()).unwrap();
    let (_, config) = RunDir::open(&run).unwrap();
    assert_eq!(config.loss.symmetric, dprost::config::SymmetricLoss::Off);
}

#[test]
fn one_process_trains_in_a_run_folder_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let file = support::write_config(dir.path(), "tiny.json", &tiny_on(&support::fixture("bop_tiny"), &run));
    let args: [&OsStr; 4] = ["--config".as_ref(), file.as_os_str(), "--max-steps".as_ref(), "1".as_ref()];
    let held = RunLock::acquire(&run).unwrap();
    let ran = train_cli(None, &args);
    assert_eq!(ran.code, Some(6), "{}", ran.stderr);
    assert!(ran.stderr.contains("another dprost process"), "{}", ran.stderr);
    assert!(!run.join("config.json").exists(), "the refused start wrote nothing");
    drop(held);
    assert_eq!(train_cli(None, &args).code, Some(0));
}

/// The records of a run with the timing fields, which no two runs share, set to zero.
fn deterministic_records(run: &RunDir) -> Vec<MetricsRecord> {
    let mut records = run.read_metrics().unwrap();
    for r in &mut records {
        if let MetricsRecord::Train { samples_per_s, data_wait, .. } = r {
            (*samples_per_s, *data_wait) = (0.0, 0.0);
        }
    }
    records
}

#[test]
fn a_resumed_runs_metrics_equal_an_uninterrupted_runs_line_for_line() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = tiny_on(&support::fixture("bop_tiny"), &dir.path().join("unused"));
    config.model.stages = 1;
    config.optim.epochs = 2;
    config.validation.fraction = 0.25;
    config.validation.every_epochs = 1;
    config.run.log_every = 2;
    config.run.workers = 1;
    let full = RunDir::create(&dir.path().join("full"), &config).unwrap();
    assert_eq!(train(&config, &full, false, &TrainOptions::default()).unwrap().steps, 6);
    let part = RunDir::create(&dir.path().join("part"), &config).unwrap();
    // Stopped after the last batch of epoch 0 (before its validation), then mid-epoch 1, then to the end.
    for (max_steps, resume) in [(Some(3), false), (Some(5), true), (None, true)] {
        let s =
            train(&config, &part, resume, &TrainOptions { max_steps, ..TrainOptions::default() }).unwrap();
        let expected = if max_steps.is_some() { StopReason::MaxSteps } else { StopReason::Finished };
        assert_eq!(s.stopped, expected);
    }
    let (a, b) = (deterministic_records(&full), deterministic_records(&part));
    assert_eq!(a.len(), 5, "training lines at steps 2, 4, 6 and two validations: {a:?}");
    assert_eq!(a, b);
}

#[test]
fn a_finished_run_resumed_trains_nothing_and_leaves_its_files_as_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut config = tiny_on(&support::fixture("bop_tiny"), &run);
    config.model.stages = 1;
    config.validation.fraction = 0.25;
    let file = support::write_config(dir.path(), "tiny.json", &config);
    let trained = train_cli(None, &["--config".as_ref(), file.as_os_str()]);
    assert_eq!(trained.code, Some(0), "{}", trained.stderr);
    let files =
        ["summary.json", "metrics.jsonl", "loss.png", "checkpoints/last.json", "checkpoints/best.json"];
    let read = || files.map(|f| std::fs::read(run.join(f)).unwrap());
    let before = read();
    let summary: serde_json::Value = serde_json::from_slice(&before[0]).unwrap();
    assert!(!summary["last_validation"].is_null() && summary["samples_per_s"].as_f64() > Some(0.0));
    let again = train_cli(None, &["--resume".as_ref(), run.as_os_str()]);
    assert_eq!(again.code, Some(0), "{}", again.stderr);
    assert!(again.stderr.contains("the run has finished: nothing to train"), "{}", again.stderr);
    assert!(
        again.stdout.contains("training finished") && again.stdout.contains(" 3 steps"),
        "{}",
        again.stdout
    );
    for (f, (a, b)) in files.iter().zip(before.iter().zip(read())) {
        assert!(*a == b, "{f} changed");
    }
}

#[test]
fn a_resume_with_max_steps_at_or_below_its_step_trains_nothing_and_leaves_its_files_as_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut config = tiny_on(&support::fixture("bop_tiny"), &run);
    config.run.log_every = 1;
    let file = support::write_config(dir.path(), "tiny.json", &config);
    let stopped =
        train_cli(None, &["--config".as_ref(), file.as_os_str(), "--max-steps".as_ref(), "2".as_ref()]);
    assert_eq!(stopped.code, Some(0), "{}", stopped.stderr);
    let files = ["summary.json", "metrics.jsonl", "loss.png", "checkpoints/last.json"];
    let read = || files.map(|f| std::fs::read(run.join(f)).unwrap());
    let before = read();
    let summary: serde_json::Value = serde_json::from_slice(&before[0]).unwrap();
    assert!(summary["samples_per_s"].as_f64() > Some(0.0) && summary["wall_s"].as_f64() > Some(0.0));
    let resume = |max: &str| {
        train_cli(None, &["--resume".as_ref(), run.as_os_str(), "--max-steps".as_ref(), max.as_ref()])
    };
    for max in ["2", "1"] {
        let again = resume(max);
        assert_eq!(again.code, Some(0), "{}", again.stderr);
        let said =
            format!("the last checkpoint is at step 2, at or past --max-steps {max}: nothing to train");
        assert!(again.stderr.contains(&said), "{}", again.stderr);
        assert!(!again.stderr.contains("pre-flight"), "{}", again.stderr);
        assert!(again.stdout.contains("stopped after step 2, batch 2 of epoch 1's 4"), "{}", again.stdout);
        for (f, (a, b)) in files.iter().zip(before.iter().zip(read())) {
            assert!(*a == b, "{f} changed");
        }
    }
    // A run killed after its checkpoint has no summary of it: none is written, the checkpoint's step is told.
    std::fs::remove_file(run.join("summary.json")).unwrap();
    let again = resume("2");
    assert_eq!(again.code, Some(0), "{}", again.stderr);
    assert!(again.stdout.contains("stopped after step 2, batch 2 of epoch 1\n"), "{}", again.stdout);
    assert!(!run.join("summary.json").exists());
}

#[test]
fn an_imported_run_or_one_with_only_a_best_checkpoint_is_not_trained_over() {
    let dir = tempfile::tempdir().unwrap();
    let (root, config) = one_step_run(dir.path());
    let checkpoints = root.join("checkpoints");
    let last = std::fs::read(checkpoints.join("last.json")).unwrap();
    std::fs::write(checkpoints.join("best.json"), &last).unwrap();
    std::fs::remove_file(checkpoints.join("last.json")).unwrap();
    let config_before = std::fs::read(root.join("config.json")).unwrap();
    let err = open_or_resume(&root, &config, Existing::Continue).unwrap_err();
    let msg = support::error_of(err, "checkpoint");
    assert!(msg.contains("holds a `best` checkpoint but no `last` one"), "{msg}");
    assert_eq!(std::fs::read(root.join("config.json")).unwrap(), config_before, "left as it was");
    std::fs::write(root.join("import.json"), "{}").unwrap();
    let err = open_or_resume(&root, &config, Existing::Continue).unwrap_err();
    let msg = support::error_of(err, "checkpoint");
    assert!(msg.contains("holds an imported checkpoint of the authors (import.json)"), "{msg}");
    assert!(msg.contains(&format!("`dprost eval --run {}` evaluates it", root.display())), "{msg}");
}

#[test]
fn a_new_run_is_refused_in_a_folder_of_other_files() {
    let (_dir, data) = support::copy_fixture("bop_tiny");
    let config = tiny_on(&data, &data);
    let err = open_or_resume(&data, &config, Existing::Refuse).unwrap_err();
    let msg = support::error_of(err, "config");
    assert!(
        msg.starts_with("run.dir: ") && msg.contains("is not empty and holds no run (it holds "),
        "{msg}"
    );
    assert!(!data.join("config.json").exists() && !data.join("checkpoints").exists(), "nothing written");
}

#[test]
fn a_start_again_removes_the_stray_checkpoint_files_of_an_earlier_try() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("run");
    let config = tiny_on(&support::fixture("bop_tiny"), &root);
    open_or_resume(&root, &config, Existing::Refuse).unwrap();
    let checkpoints = root.join("checkpoints");
    let stray = [
        "last-00000007.weights.safetensors",
        "last-00000007.optimizer.safetensors.tmp",
        "last-00000007.optimizer.safetensors.tmp.tmp",
    ];
    for name in stray.iter().chain(&["notes.txt"]) {
        std::fs::write(checkpoints.join(name), "x").unwrap();
    }
    let opened = open_or_resume(&root, &config, Existing::Continue).unwrap();
    assert_eq!(opened.start, Start::Fresh);
    let left: Vec<_> = std::fs::read_dir(&checkpoints).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, ["notes.txt"], "the stray files go, the user's stay");
}

#[test]
fn a_relative_set_path_is_read_against_the_working_folder_with_config_and_with_resume_alike() {
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path();
    std::fs::create_dir_all(cwd.join("configs")).unwrap();
    std::fs::create_dir_all(cwd.join("lists")).unwrap();
    std::fs::write(cwd.join("lists/train.txt"), "1/000001\n1/000002\n1/000003\n1/000004\n").unwrap();
    std::fs::write(cwd.join("lists/other.txt"), "1/000002\n1/000003\n1/000004\n1/000005\n").unwrap();
    let mut config = tiny_on(&support::fixture("bop_tiny"), Path::new("run"));
    config.run.dir = None;
    config.optim.epochs = 10;
    let file = support::write_config(&cwd.join("configs"), "tiny.json", &config);
    let list = |name: &str| format!("data.real.lists=[{{\"file\": \"lists/{name}.txt\"}}]");
    let train = |args: &[&str]| train_cli(Some(cwd), &args.iter().map(OsStr::new).collect::<Vec<_>>());
    let started = train(&["--config", file.to_str().unwrap(), "--set", &list("train"), "--max-steps", "1"]);
    assert_eq!(started.code, Some(0), "lists/ of the working folder, not of configs/: {}", started.stderr);
    let run = cwd.join("runs/tiny");
    let (_, stored) = RunDir::open(&run).unwrap();
    assert_eq!(stored.data.real.lists[0].file, cwd.canonicalize().unwrap().join("lists/train.txt"));

    let run_arg = run.to_str().unwrap();
    let other = train(&["--resume", run_arg, "--set", &list("other"), "--max-steps", "2"]);
    assert_eq!(other.code, Some(6), "another list is another run: {}", other.stderr);
    assert!(
        other.stderr.contains("the config differs") && other.stderr.contains("other.txt"),
        "{}",
        other.stderr
    );
    let resumed = train(&["--resume", run_arg, "--set", &list("train"), "--max-steps", "2"]);
    assert_eq!(resumed.code, Some(0), "the same --set names the same list: {}", resumed.stderr);
    assert!(resumed.stdout.contains("2 steps"), "{}", resumed.stdout);
    let with_config = train(&[
        "--resume",
        run_arg,
        "--config",
        file.to_str().unwrap(),
        "--set",
        &list("train"),
        "--max-steps",
        "3",
    ]);
    assert_eq!(with_config.code, Some(0), "so does it with --config: {}", with_config.stderr);
}

#[test]
fn the_library_entry_locks_the_run_folder_so_a_second_start_there_is_refused_while_one_trains() {
    use dprost::train::{train_in, StepHook};
    use std::sync::{Arc, Mutex};
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let config = tiny_on(&support::fixture("bop_tiny"), &run);
    let second = Arc::new(Mutex::new(None));
    let (seen, again, folder) = (second.clone(), config.clone(), run.clone());
    let hook = StepHook(Arc::new(move |_| {
        let refused = train_in(&folder, &again, Existing::Continue, &TrainOptions::default()).map(|_| ());
        *seen.lock().unwrap() = Some(refused);
    }));
    let opts = TrainOptions { max_steps: Some(1), after_step: Some(hook), ..TrainOptions::default() };
    let trained = train_in(&run, &config, Existing::Refuse, &opts).unwrap();
    assert_eq!((trained.summary.steps, trained.start), (1, Start::Fresh));
    let err = second.lock().unwrap().take().expect("the hook ran").expect_err("the folder is locked");
    let err = support::error_of(err, "checkpoint");
    assert!(err.contains("another dprost process is training in this run folder"), "{err}");
    assert!(!run.join(".lock").exists(), "the lock goes with the call");
    let resumed = train_in(&run, &config, Existing::Continue, &TrainOptions::default()).unwrap();
    assert_eq!(resumed.start, Start::Resume, "free again once the first call returned");

    let missing = dir.path().join("new/run");
    let broken = tiny_on(&dir.path().join("no-dataset"), &missing);
    train_in(&missing, &broken, Existing::Refuse, &TrainOptions::default()).expect_err("no dataset");
    assert!(!dir.path().join("new").exists(), "a failed start leaves nothing it made");
}
