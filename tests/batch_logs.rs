//! Logs for batch jobs and an installed binary: with stderr not a terminal (as in these tests), progress
//! becomes periodic log lines at the default verbosity (per logged step and per epoch in `train`, per
//! phase in `carve`, `eval` and `demo`, at its start and end and at most once every `DPROST_LOG_INTERVAL`
//! seconds between, naming the image just finished in `predict`); `dprost demo` finds its folders from the
//! working folder, not from where it was built.

use crate::support;

use dprost::config::{estimate_step_bytes, BatchKind};
use dprost::run::checkpoint::Slot;
use dprost::run::load::checkpoint_weights;
use dprost::run::run_dir::RunDir;
use dprost::util::memory::format_bytes;
use dprost::util::progress::LOG_INTERVAL_VAR;

#[test]
fn train_logs_its_steps_and_epochs() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = support::tiny_run_config(&dir.path().join("run"));
    c.optim.epochs = 2;
    c.run.log_every = 2;
    let config = support::write_config(dir.path(), "c.json", &c);
    let ran = support::dprost(&["train", "--config", config.to_str().unwrap()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let e = &ran.stderr;
    assert!(e.contains("pre-flight: ") && e.contains("images checked"), "{e}");
    // The memory line counts every stored variable once and the trained ones (not BatchNorm's running
    // statistics) three more times, as gradient and Adam's two moments; the mesh renderer holds no volume.
    let (run, _) = RunDir::open(&dir.path().join("run")).expect("run");
    let (mut all, mut trained) = (0, 0);
    for (name, t) in checkpoint_weights(&run, Slot::Last).expect("weights") {
        let bytes = (t.elem_count() * t.dtype().size_in_bytes()) as u64;
        all += bytes;
        if !name.ends_with("running_mean") && !name.ends_with("running_var") {
            trained += bytes;
        }
    }
    let step = estimate_step_bytes(&c.model, c.data.crop_size, c.batch_size(), BatchKind::Training);
    let line = format!(
        "memory: a step needs about {} (estimated) beside {} of weights, {} of their gradients and Adam's \
         moments and 0 B of reference volumes",
        format_bytes(step),
        format_bytes(all),
        format_bytes(3 * trained)
    );
    assert!(e.contains(&line), "{line} in {e}");
    assert!(e.contains("train: 8 steps to go"), "{e}");
    for step in [2, 4, 6, 8] {
        assert!(e.contains(&format!("done, step {step} epoch ")), "a line at step {step}: {e}");
    }
    assert!(!e.contains("done, step 3 "), "only every run.log_every steps: {e}");
    let other = format!("run.dir={}", dir.path().join("run3").display());
    let ran = support::dprost(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--set",
        "run.log_every=3",
        "--set",
        &other,
    ]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stderr.contains("train: 8/8 finished, step 8 epoch 2/2"), "the last step: {}", ran.stderr);
    assert!(
        e.contains("train: epoch 1/2 done at step 4: mean loss") && e.contains("epoch 2/2 done at step 8"),
        "{e}"
    );
}

#[test]
fn carve_and_eval_log_their_phases() {
    let dir = tempfile::tempdir().unwrap();
    let tiny = support::fixture("bop_tiny");
    let out = dir.path().join("refs");
    let args = ["--obj-id", "1", "--n-ref", "4", "--size", "16", "--crop-size", "32", "--out"];
    let mut all = vec!["carve", "--dataset", tiny.to_str().unwrap()];
    all.extend(args);
    all.push(out.to_str().unwrap());
    let ran = support::dprost(&all);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stderr.contains("carve pre-flight: 1 objects, 4 views checked"), "{}", ran.stderr);
    assert!(
        ran.stderr.contains("carve: 0/1 started") && ran.stderr.contains("carve: 1/1 finished"),
        "{}",
        ran.stderr
    );
    let csv = tiny.join("estimates/est_4deg_8mm.csv");
    let eval = dir.path().join("eval");
    let ran = support::dprost(&[
        "eval",
        "--dataset",
        tiny.to_str().unwrap(),
        "--estimates",
        csv.to_str().unwrap(),
        "--out",
        eval.to_str().unwrap(),
    ]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stderr.contains("pose errors: 0/") && ran.stderr.contains(" finished"), "{}", ran.stderr);
    for label in ["pose errors", "BOP19 errors", "BOP24 errors"] {
        let counts: Vec<u64> = ran
            .stderr
            .lines()
            .filter_map(|l| l.split_once(&format!("] {label}: "))?.1.split('/').next()?.parse().ok())
            .collect();
        assert!(counts.len() >= 2, "{label}: {}", ran.stderr);
        assert!(counts.windows(2).all(|w| w[0] < w[1]), "{label}: counts only grow, each once: {counts:?}");
    }
}

/// The log lines of `stderr` that bar `label` wrote, with their counts.
fn bar_lines<'a>(stderr: &'a str, label: &str) -> Vec<&'a str> {
    stderr.lines().filter(|l| l.contains(&format!("] {label}: ")) && l.contains('/')).collect()
}

#[test]
fn a_fast_phase_logs_its_start_and_end_and_a_set_interval_each_step() {
    let tiny = support::fixture("bop_tiny");
    let csv = tiny.join("estimates/est_4deg_8mm.csv");
    let dir = tempfile::tempdir().unwrap();
    let eval = |interval: Option<&str>, out: &str| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"));
        if let Some(seconds) = interval {
            cmd.env(LOG_INTERVAL_VAR, seconds);
        }
        // One thread counts the steps in order, so that each is logged at 0 s.
        cmd.args(["--threads", "1", "eval", "--skip-vsd", "--dataset"])
            .arg(&tiny)
            .arg("--estimates")
            .arg(&csv);
        let ran = support::run_command(cmd.arg("--out").arg(dir.path().join(out)));
        assert_eq!(ran.code, Some(0), "{}", ran.stderr);
        ran.stderr
    };
    let e = eval(None, "default");
    let lines = bar_lines(&e, "pose errors");
    assert_eq!(lines.len(), 2, "a phase of well under 10 s logs its start and end: {e}");
    assert!(lines[0].ends_with(" started") && lines[1].contains(" finished"), "{e}");
    let total: u64 = lines[1].split_once("/").unwrap().1.split(' ').next().unwrap().parse().unwrap();
    assert!(total > 2, "{e}");
    let e = eval(Some("0"), "every");
    assert_eq!(bar_lines(&e, "pose errors").len() as u64, total + 1, "at 0 s, a line each step: {e}");
    let e = eval(Some("soon"), "bad");
    assert!(e.contains("warning: DPROST_LOG_INTERVAL=\"soon\" is not a number of seconds ≥ 0"), "{e}");
    assert_eq!(bar_lines(&e, "pose errors").len(), 2, "{e}");
}

#[test]
fn predict_names_each_image_as_it_is_finished() {
    let dir = tempfile::tempdir().unwrap();
    let root = support::tiny_run(dir.path());
    let images = crate::predict::image(0).parent().unwrap().to_path_buf();
    let camera = support::fixture("bop_tiny").join("camera.json");
    let frames = crate::predict::frames(dir.path());
    // Every step is logged at an interval of 0 s, so that each line's image shows.
    let run = |images: &std::path::Path, out: &str| {
        let out = dir.path().join(out);
        let args = [&root, images, &camera, &out].map(|p| p.to_str().unwrap().to_string());
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"));
        cmd.env(LOG_INTERVAL_VAR, "0").args([
            "predict",
            "--run",
            &args[0],
            "--slot",
            "last",
            "--images",
            &args[1],
            "--camera",
            &args[2],
            "--box",
            "1:434,189,120,103",
            "--batch-size",
            "4",
            "--out",
            &args[3],
        ]);
        let ran = support::run_command(&mut cmd);
        (ran.code, ran.stderr)
    };
    // The four images' crops fill one batch, so they are finished together: each line names its own image.
    let (code, e) = run(&images, "four");
    assert_eq!(code, Some(0), "{e}");
    for (n, i) in [(1, 0), (2, 1), (3, 2)] {
        assert!(e.contains(&format!("predict: {n}/4 done, 000002_00000{i} [")), "image {i}: {e}");
    }
    assert!(e.contains("predict: 4/4 finished, 000002_000003 ["), "{e}");
    // An image skipped while earlier ones wait in the batch is named as skipped, and they after it.
    let (code, e) = run(&frames, "skipped");
    assert_eq!(code, Some(8), "{e}");
    assert!(e.contains("predict: 1/3 done, 000002_000002 skipped ["), "{e}");
    assert!(e.contains("predict: 2/3 done, 000002_000000 ["), "{e}");
    assert!(e.contains("predict: 3/3 finished, 000002_000001 ["), "{e}");
}

#[test]
fn demo_resolves_its_folders_from_the_working_folder() {
    let cwd = tempfile::tempdir().unwrap();
    let data = cwd.path().join("data/demo");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(data.join("mine.txt"), "not a synth dataset").unwrap();
    let ran = support::dprost_in(Some(cwd.path()), &["demo".as_ref()]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    let e = &ran.stderr;
    assert!(e.contains(&format!("demo: the dataset in {}", data.display())), "{e}");
    assert!(e.contains("not empty") && e.contains("no dprost synth output"), "{e}");
    assert_eq!(std::fs::read_to_string(data.join("mine.txt")).unwrap(), "not a synth dataset");
}

#[test]
fn demo_checks_its_device_before_making_any_data() {
    let cwd = tempfile::tempdir().unwrap();
    for (device, says) in
        [("gpu", "`gpu` is not a device: expected cpu or cuda:N"), ("cuda:7", "--device: cuda:7")]
    {
        let ran =
            support::dprost_in(Some(cwd.path()), &["demo".as_ref(), "--device".as_ref(), device.as_ref()]);
        assert_eq!(ran.code, Some(2), "{device}: {}", ran.stderr);
        assert!(ran.stderr.contains(says), "{device}: {}", ran.stderr);
        let left: Vec<_> = std::fs::read_dir(cwd.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "{device}: the failed start left {left:?}");
    }
}
