//! Exit codes a script can trust: each error kind has its code (a corrupt or incomplete checkpoint 6, a run
//! folder that does not exist 3); Ctrl-C writes a checkpoint and exits 130 (a SIGINT within half a second
//! of it is the same request; a later one, or one while nothing trains, exits at once with 130, saying what
//! it keeps); `--max-steps` exits 0 with a summary that says where in its epoch the run stopped and lists
//! only the files it wrote, whether `best` exists or not; `synth --out` refuses a folder that is not its own output unless
//! `--force`; an evaluation replaces its pictures instead of mixing them with older ones.

use crate::support;

use dprost::bop::Dataset;
use dprost::inference::oracle::{OracleConfig, OracleRefiner};
use dprost::run::checkpoint::Slot;
use dprost::run::run_dir::RunDir;
use dprost::train::signal::what_an_exit_keeps;
use dprost::util::signal::{ctrl_c_action, on_ctrl_c, CtrlC, StopFlag, SAME_REQUEST};
use dprost::workflow::eval_run::evaluate_refiner;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::Duration;

#[test]
fn each_error_kind_has_its_exit_code() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let (out, tiny) = (out.to_str().unwrap(), support::fixture("bop_tiny"));
    let tiny = tiny.to_str().unwrap();
    let good = support::fixture("bop_tiny").join("estimates/est_4deg_8mm.csv");
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "scene_id,im_id,obj_id,score,R,t,time\n2,0,1,0.5,1 0 0,1 2 3,0.1\n").unwrap();
    let config = support::write_config(dir.path(), "c.json", &support::tiny_train_config());
    let cases: [(&[&str], i32, &str); 9] = [
        (&["eval", "--dataset", tiny], 2, "--out"),
        (
            &["train", "--config", config.to_str().unwrap(), "--set", "no.such=1"],
            2,
            "unknown config key `no`",
        ),
        (&["eval", "--dataset", "/no/such", "--estimates", "x.csv", "--out", out], 3, "/no/such"),
        (
            &["eval", "--dataset", tiny, "--estimates", bad.to_str().unwrap(), "--out", out],
            4,
            "bad.csv, line 2",
        ),
        (
            &[
                "eval",
                "--dataset",
                tiny,
                "--split",
                "val",
                "--estimates",
                good.to_str().unwrap(),
                "--out",
                out,
            ],
            5,
            "val",
        ),
        (&["train", "--resume", dir.path().to_str().unwrap()], 6, "not a run folder (no config.json)"),
        (
            &["eval", "--dataset", tiny, "--run", out, "--gt-boxes", "--device", "cuda:7", "--out", out],
            2,
            "--device: cuda:7",
        ),
        (
            &["train", "--config", config.to_str().unwrap(), "--device", "gpu"],
            2,
            "--device: `gpu` is not a device",
        ),
        (
            &[
                "eval",
                "--dataset",
                tiny,
                "--estimates",
                good.to_str().unwrap(),
                "--pictures",
                "2",
                "--out",
                out,
            ],
            2,
            "--pictures applies to --run/--checkpoint only",
        ),
    ];
    for (args, code, text) in cases {
        let ran = support::dprost(args);
        assert_eq!(ran.code, Some(code), "{args:?}: {}", ran.stderr);
        assert!(ran.stderr.contains(text), "{args:?}: {}", ran.stderr);
    }
}

#[test]
fn a_ctrl_c_stops_training_only_while_a_loop_watches_and_only_once() {
    let flag = StopFlag::new();
    let at = |ms: u64| Duration::from_secs(100) + Duration::from_millis(ms);
    assert_eq!(on_ctrl_c(&flag, at(0)), CtrlC::ExitNow, "nothing trains: exit at once");
    assert!(!flag.is_set());
    let watch = flag.watch();
    assert_eq!(
        on_ctrl_c(&flag, at(0)),
        CtrlC::FinishStep,
        "the first Ctrl-C while training: finish the step"
    );
    assert!(flag.is_set());
    assert_eq!(on_ctrl_c(&flag, at(600)), CtrlC::ExitNow, "the second: exit at once");
    drop(watch);
    assert!(!flag.is_watched());
}

#[test]
fn a_sigint_within_half_a_second_of_the_first_is_the_same_request() {
    assert_eq!(SAME_REQUEST, Duration::from_millis(500));
    let first = Duration::from_secs(7);
    let later = |d: Duration| ctrl_c_action(Some(first), first + d, true);
    assert_eq!(later(Duration::ZERO), CtrlC::SameRequest, "timeout's copy to the process group");
    assert_eq!(later(Duration::from_millis(499)), CtrlC::SameRequest);
    assert_eq!(later(SAME_REQUEST), CtrlC::ExitNow, "a deliberate second Ctrl-C");
    assert_eq!(later(Duration::from_secs(60)), CtrlC::ExitNow);
    assert_eq!(ctrl_c_action(Some(first), first, false), CtrlC::SameRequest, "also once the loop is done");
    assert_eq!(ctrl_c_action(None, first, true), CtrlC::FinishStep);
    assert_eq!(ctrl_c_action(None, first, false), CtrlC::ExitNow);
    // Copies do not stretch the window: it is counted from the first request.
    let flag = StopFlag::new();
    let _watch = flag.watch();
    let at = |ms: u64| first + Duration::from_millis(ms);
    let actions: Vec<CtrlC> = [0, 300, 450, 700].map(|ms| on_ctrl_c(&flag, at(ms))).to_vec();
    assert_eq!(actions, [CtrlC::FinishStep, CtrlC::SameRequest, CtrlC::SameRequest, CtrlC::ExitNow]);
}

#[test]
fn an_exit_at_once_says_what_it_keeps() {
    let dir = tempfile::tempdir().unwrap();
    assert!(what_an_exit_keeps(None).contains("training has not started yet: the same command starts it"));
    let fresh = RunDir::create(&dir.path().join("fresh"), &support::tiny_train_config()).unwrap();
    let text = what_an_exit_keeps(Some(&fresh));
    assert!(text.ends_with("fresh has no checkpoint yet: the same command starts the run again"), "{text}");
    let (trained, _) = RunDir::open(&support::tiny_run(dir.path())).unwrap();
    let text = what_an_exit_keeps(Some(&trained));
    let resume = format!("`dprost train --resume {}` continues from it", trained.root().display());
    assert!(text.contains("the last checkpoint, step 1, is kept") && text.contains(&resume), "{text}");
}

/// A config of many short epochs on object 1, logging every step, training into `dir/run`.
fn long_config(dir: &Path) -> std::path::PathBuf {
    let mut c = support::tiny_run_config(&dir.join("run"));
    c.optim.epochs = 50;
    c.run.log_every = 1;
    support::write_config(dir, "long.json", &c)
}

/// `dprost train` of [`long_config`] in `dir`, once it has logged a step (the event, no clock involved; a
/// child that ends first fails the test), with its stderr line by line.
fn training_child(dir: &Path) -> (Child, Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["train", "--config"])
        .arg(long_config(dir))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    let (send, lines) = std::sync::mpsc::channel();
    std::thread::spawn(move || stderr.lines().map_while(Result::ok).try_for_each(|l| send.send(l)));
    let metrics = dir.join("run/metrics.jsonl");
    while std::fs::metadata(&metrics).map_or(true, |m| m.len() == 0) {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before its first step: {:?}", lines.iter().collect::<Vec<_>>());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    (child, lines)
}

/// Sends SIGINT to `child`.
fn interrupt(child: &Child) {
    // SAFETY: kill only sends a signal to the child, whose id is valid until it is waited for.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
}

/// The step of the `last` checkpoint of the run in `dir/run`.
fn last_step(dir: &Path) -> u64 {
    let run = RunDir::open(&dir.join("run")).unwrap().0;
    run.checkpoints().load(Slot::Last).unwrap().expect("a checkpoint after the Ctrl-C").progress.step
}

#[test]
fn ctrl_c_writes_a_checkpoint_exits_130_and_the_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, lines) = training_child(dir.path());
    interrupt(&child);
    let status = child.wait().unwrap();
    let stderr = lines.iter().collect::<Vec<_>>().join("\n");
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("Ctrl-C: finishing the current step"), "{stderr}");
    let step = last_step(dir.path());
    assert!(step >= 1);
    let resume = dir.path().join("run");
    let max = (step + 2).to_string();
    let ran = support::dprost(&["train", "--resume", resume.to_str().unwrap(), "--max-steps", &max]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stdout.contains(&format!("{} steps", step + 2)), "{}", ran.stdout);
}

#[test]
fn two_sigints_back_to_back_are_one_ctrl_c_that_writes_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, lines) = training_child(dir.path());
    interrupt(&child);
    // The second SIGINT follows the moment the first is handled (two signals sent together may merge into
    // one), while the run still finishes its step and writes the checkpoint.
    let mut seen: Vec<String> = Vec::new();
    while !seen.last().is_some_and(|l| l.contains("Ctrl-C: finishing the current step")) {
        seen.push(lines.recv().unwrap_or_else(|_| panic!("no Ctrl-C line: {seen:?}")));
    }
    interrupt(&child);
    let status = child.wait().unwrap();
    seen.extend(lines.iter());
    let stderr = seen.join("\n");
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("Ctrl-C again within 500 ms: the same request"), "{stderr}");
    assert!(!stderr.contains("exiting at once"), "{stderr}");
    assert!(last_step(dir.path()) >= 1);
}

#[test]
fn max_steps_exits_0_with_a_summary_without_a_best_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = support::tiny_run_config(&dir.path().join("run"));
    c.validation.fraction = 0.25;
    c.validation.test_split = Some("test".into());
    let config = support::write_config(dir.path(), "c.json", &c);
    let ran = support::dprost(&["train", "--config", config.to_str().unwrap(), "--max-steps", "1"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let first =
        "training stopped at --max-steps (checkpoint at step 1; continue with --resume): 0 epochs done, \
                 1 step,";
    assert!(ran.stdout.contains(first), "{}", ran.stdout);
    assert!(ran.stdout.contains("stopped after step 1, batch 1 of epoch 1's 3\n"), "{}", ran.stdout);
    assert!(!dir.path().join("run/checkpoints/best.json").exists(), "no epoch ended: no best yet");
    // Below run.log_every no metrics line was written, and no empty loss curve drawn.
    let files = format!(
        "checkpoints and summary.json in {} (metrics.jsonl and loss.png start at step 10, run.log_every)",
        dir.path().join("run").display()
    );
    assert!(ran.stdout.contains(&files), "{}", ran.stdout);
    assert!(!dir.path().join("run/metrics.jsonl").exists() && !dir.path().join("run/loss.png").exists());
}

#[test]
fn a_stop_after_the_last_batch_of_an_epoch_says_that_its_end_runs_on_resume() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = support::tiny_run_config(&dir.path().join("run"));
    c.model.stages = 1;
    c.optim.epochs = 2;
    c.validation.fraction = 0.25;
    c.run.log_every = 1;
    let config = support::write_config(dir.path(), "c.json", &c);
    let ran = support::dprost(&["train", "--config", config.to_str().unwrap(), "--max-steps", "6"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let stop = "stopped after step 6, the last batch of epoch 2: its end-of-epoch work (validation, `best`) \
                runs on --resume";
    assert!(ran.stdout.contains("): 1 epoch done, 6 steps,") && ran.stdout.contains(stop), "{}", ran.stdout);
    let run = dir.path().join("run");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    let fields = ["epochs_done", "epoch_batches", "batches_per_epoch", "steps"].map(|k| summary[k].as_u64());
    assert_eq!(fields, [Some(1), Some(3), Some(3), Some(6)], "{summary}");
    let files = format!("checkpoints, metrics.jsonl, loss.png and summary.json in {}\n", run.display());
    assert!(ran.stdout.contains(&files), "{}", ran.stdout);
    let ran = support::dprost(&["train", "--resume", run.to_str().unwrap()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stdout.contains("training finished: 2 epochs, 6 steps,"), "{}", ran.stdout);
    assert!(ran.stderr.contains("epoch 2/2 done at step 6"), "the resumed run ends epoch 2: {}", ran.stderr);
}

#[test]
fn synth_refuses_a_folder_that_is_not_its_own_output_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("data");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let synth = |train: &str, force: bool| {
        let mut args =
            vec!["synth", "--out", out.to_str().unwrap(), "--train", train, "--test", "1", "--pbr", "1"];
        if force {
            args.push("--force");
        }
        support::dprost(&args)
    };
    let ran = synth("1", false);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("not empty") && ran.stderr.contains("--force"), "{}", ran.stderr);
    assert!(!out.join("train").exists());
    assert_eq!(synth("2", true).code, Some(0));
    let rgb = out.join("train/000001/rgb");
    assert_eq!(std::fs::read_dir(&rgb).unwrap().count(), 2);
    // Its own output is replaced without --force, old images removed; other files are left alone.
    assert_eq!(synth("1", false).code, Some(0));
    assert_eq!(std::fs::read_dir(&rgb).unwrap().count(), 1, "the old second image is gone");
    assert_eq!(std::fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
}

#[test]
fn an_evaluation_replaces_its_pictures() {
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    let cfg = OracleConfig { crop_size: 16, ..OracleConfig::default() };
    let refiner = OracleRefiner::new(&ds, &ds.split("test").unwrap(), &[1, 2], cfg).unwrap();
    let out = tempfile::tempdir().unwrap();
    let images = out.path().join("pictures/images");
    let count = || std::fs::read_dir(&images).map(|d| d.count()).unwrap_or(0);
    evaluate_refiner(&refiner, &ds, &support::eval_run_config(2), out.path()).unwrap();
    assert_eq!(count(), 2);
    let result = evaluate_refiner(&refiner, &ds, &support::eval_run_config(1), out.path()).unwrap();
    assert_eq!(count(), 1, "the pictures of the earlier evaluation are gone");
    let index = std::fs::read_to_string(result.pictures.unwrap()).unwrap();
    assert_eq!(index.matches("![scene").count(), 1, "{index}");
    let result = evaluate_refiner(&refiner, &ds, &support::eval_run_config(0), out.path()).unwrap();
    assert!(result.pictures.is_none() && !out.path().join("pictures").exists());
    // A pictures folder that is not ours is refused before any work.
    let foreign = tempfile::tempdir().unwrap();
    std::fs::create_dir(foreign.path().join("pictures")).unwrap();
    std::fs::write(foreign.path().join("pictures/holiday.jpg"), "x").unwrap();
    let err = evaluate_refiner(&refiner, &ds, &support::eval_run_config(1), foreign.path()).unwrap_err();
    let err = support::error_of(err, "config");
    assert!(err.contains("not a dprost pictures folder"), "{err}");
    assert_eq!(std::fs::read_dir(foreign.path()).unwrap().count(), 1, "nothing written");
}

/// Rewrites the `last` sidecar of `run` so that it records the size and hash of its files as they are now
/// (a checkpoint whose files changed together with their sidecar).
fn rehash_last(run: &Path) {
    let sidecar = run.join("checkpoints/last.json");
    let mut side: serde_json::Value = serde_json::from_slice(&std::fs::read(&sidecar).unwrap()).unwrap();
    for key in ["weights", "optimizer"] {
        let file = run.join("checkpoints").join(side[key]["file"].as_str().unwrap());
        let (bytes, hash) = dprost::run::checkpoint::content_hash(&file).unwrap();
        side[key]["bytes"] = bytes.into();
        side[key]["hash"] = hash.into();
    }
    std::fs::write(&sidecar, side.to_string()).unwrap();
}

#[test]
fn a_resume_from_a_corrupt_checkpoint_fails_before_the_pre_flight() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    let mut config = support::tiny_run_config(&dir.path().join("run"));
    config.data.root = root.clone();
    let run = support::one_step_run(&dir.path().join("run"), &config);
    // A missing image that the pre-flight reports, on a resume from a sound checkpoint...
    std::fs::remove_file(root.join("train/000001/rgb/000003.png")).unwrap();
    let resume = || support::dprost(&["train", "--resume", run.to_str().unwrap()]);
    let ran = resume();
    assert!(ran.code != Some(0) && ran.stderr.contains("rgb/000003.png"), "{}", ran.stderr);
    // ...is never reached from a truncated one: the checkpoint's files are checked first.
    let side = RunDir::open(&run).unwrap().0.checkpoints().load(Slot::Last).unwrap().unwrap();
    let weights = run.join("checkpoints").join(&side.weights.file);
    let good_weights = std::fs::read(&weights).unwrap();
    std::fs::File::options().write(true).open(&weights).unwrap().set_len(1000).unwrap();
    let ran = resume();
    assert_eq!(ran.code, Some(6), "{}", ran.stderr);
    assert!(ran.stderr.contains("checkpoint file is truncated or changed"), "{}", ran.stderr);
    assert!(!ran.stderr.contains("000003.png") && !ran.stderr.contains("pre-flight"), "{}", ran.stderr);
    // ...nor from files that their sidecar records as they are but that are not safetensors: a header that
    // is not JSON, or one whose tensors' data end before the file does.
    let optimizer = run.join("checkpoints").join(&side.optimizer.as_ref().unwrap().file);
    let good_optimizer = std::fs::read(&optimizer).unwrap();
    std::fs::write(&weights, b"\x10\x00\x00\x00\x00\x00\x00\x00not a header, no").unwrap();
    let mut longer = good_optimizer.clone();
    longer.extend(b"more");
    std::fs::write(&optimizer, &longer).unwrap();
    rehash_last(&run);
    let ran = resume();
    assert_eq!(ran.code, Some(6), "{}", ran.stderr);
    let named =
        format!("{}: corrupt checkpoint file: not a safetensors file: its header:", weights.display());
    assert!(ran.stderr.contains(&named), "{}", ran.stderr);
    assert!(!ran.stderr.contains("000003.png") && !ran.stderr.contains("pre-flight"), "{}", ran.stderr);
    std::fs::write(&weights, &good_weights).unwrap();
    rehash_last(&run);
    let ran = resume();
    assert_eq!(ran.code, Some(6), "{}", ran.stderr);
    let end = format!(
        "the end of the tensors' data at byte {}, the file has {}",
        good_optimizer.len(),
        longer.len()
    );
    let named = format!("{}: corrupt checkpoint file: not a safetensors file", optimizer.display());
    assert!(ran.stderr.contains(&named) && ran.stderr.contains(&end), "{}", ran.stderr);
    assert!(!ran.stderr.contains("000003.png") && !ran.stderr.contains("pre-flight"), "{}", ran.stderr);
}

#[test]
fn a_corrupt_or_incomplete_checkpoint_exits_6_and_a_missing_run_folder_3() {
    let dir = tempfile::tempdir().unwrap();
    let run = support::tiny_run(dir.path());
    let checkpoints = run.join("checkpoints");
    let side = RunDir::open(&run).unwrap().0.checkpoints().load(Slot::Last).unwrap().unwrap();
    let weights = checkpoints.join(&side.weights.file);
    let optimizer = checkpoints.join(&side.optimizer.as_ref().unwrap().file);
    let (good_weights, good_optimizer) =
        (std::fs::read(&weights).unwrap(), std::fs::read(&optimizer).unwrap());
    let tiny = support::fixture("bop_tiny");
    let out = dir.path().join("eval");
    let run_s = run.to_str().unwrap();
    let eval_run = |run: &str| {
        let rest = ["--dataset", tiny.to_str().unwrap(), "--split", "test", "--gt-boxes", "--out"];
        let mut args = vec!["eval", "--run", run, "--slot", "last"];
        args.extend(rest);
        args.push(out.to_str().unwrap());
        support::dprost(&args)
    };
    let resume = |run: &str| support::dprost(&["train", "--resume", run]);
    let expect = |ran: support::Ran, code: i32, texts: &[&str]| {
        assert_eq!(ran.code, Some(code), "{}", ran.stderr);
        assert!(texts.iter().all(|t| ran.stderr.contains(t)), "{texts:?}: {}", ran.stderr);
    };
    let restore = || {
        std::fs::write(&weights, &good_weights).unwrap();
        std::fs::write(&optimizer, &good_optimizer).unwrap();
        rehash_last(&run);
    };

    std::fs::File::options().write(true).open(&weights).unwrap().set_len(1000).unwrap();
    expect(resume(run_s), 6, &["checkpoint file is truncated or changed"]);
    expect(eval_run(run_s), 6, &["checkpoint file is truncated or changed"]);
    restore();
    let mut flipped = good_optimizer.clone();
    flipped[good_optimizer.len() / 2] ^= 1;
    std::fs::write(&optimizer, &flipped).unwrap();
    expect(resume(run_s), 6, &["optimizer.safetensors", "checkpoint file is corrupt: hash"]);
    std::fs::remove_file(&optimizer).unwrap();
    expect(resume(run_s), 6, &["optimizer.safetensors: checkpoint file is missing", "incomplete"]);
    // Files that do not follow the safetensors format, recorded by their sidecar as they are.
    restore();
    std::fs::write(&weights, b"\xff\xff\xff\xff\xff\xff\xff\x7fnot safetensors").unwrap();
    rehash_last(&run);
    expect(resume(run_s), 6, &["weights.safetensors: corrupt checkpoint file"]);
    expect(eval_run(run_s), 6, &["weights.safetensors: corrupt checkpoint file"]);
    restore();
    std::fs::write(&optimizer, b"\x08\x00\x00\x00\x00\x00\x00\x00{broken}").unwrap();
    rehash_last(&run);
    expect(resume(run_s), 6, &["optimizer.safetensors: corrupt checkpoint file"]);
    restore();
    // Weights that follow the format, with their sidecar's hashes, but hold a NaN or a negative BatchNorm
    // variance: a ReLU would turn the NaN into zeros, so the poses would be finite and meaningless.
    let tensors = candle_core::safetensors::load(&weights, &candle_core::Device::Cpu).unwrap();
    let edit = |suffix: &str, value: f32| {
        let mut edited = tensors.clone();
        let (name, t) = tensors.iter().find(|(n, _)| n.ends_with(suffix)).unwrap();
        let mut values = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        values[0] = value;
        let shape = t.dims().to_vec();
        edited.insert(name.clone(), candle_core::Tensor::from_vec(values, shape, t.device()).unwrap());
        candle_core::safetensors::save(&edited, &weights).unwrap();
        rehash_last(&run);
        name.clone()
    };
    let nan = edit("conv1.weight", f32::NAN);
    let said = format!("tensor `{nan}` holds 1 value(s) that are not finite");
    expect(eval_run(run_s), 6, &["weights.safetensors", &said]);
    expect(resume(run_s), 6, &["weights.safetensors", &said]);
    let var = edit("running_var", -1.0);
    expect(eval_run(run_s), 6, &[&format!("BatchNorm variance `{var}` holds a negative value")]);
    restore();
    std::fs::write(checkpoints.join("last.json"), "{\"format\": 1,").unwrap();
    expect(eval_run(run_s), 6, &["last.json: corrupt checkpoint file (line 1): malformed JSON"]);

    // A folder that does not exist is missing; one that exists but is no run folder says what it is.
    let nope = dir.path().join("nope");
    let nope = nope.to_str().unwrap();
    expect(resume(nope), 3, &["nope: no such run folder"]);
    expect(eval_run(nope), 3, &["nope: no such run folder"]);
    let predict = |run: &str| {
        let image = tiny.join("test/000002/rgb/000000.png");
        let camera = tiny.join("camera.json");
        support::dprost(&[
            "predict",
            "--run",
            run,
            "--image",
            image.to_str().unwrap(),
            "--camera",
            camera.to_str().unwrap(),
            "--box",
            "1:10,10,40,40",
            "--out",
            out.to_str().unwrap(),
        ])
    };
    expect(predict(nope), 3, &["nope: no such run folder"]);
    let config = run.join("config.json");
    let hint = format!("is a file, not a run folder: give the folder that holds it, {run_s}");
    expect(predict(config.to_str().unwrap()), 6, &[&hint]);
    expect(
        eval_run(dir.path().to_str().unwrap()),
        6,
        &["not a run folder (no config.json): it holds the run folders run"],
    );
    std::fs::create_dir(dir.path().join("empty")).unwrap();
    expect(
        resume(dir.path().join("empty").to_str().unwrap()),
        6,
        &["not a run folder (no config.json): it is empty"],
    );
    assert!(!dir.path().join("nope").exists(), "nothing made");
    let file = support::write_config(dir.path(), "c.json", &support::tiny_train_config());
    let ran = support::dprost(&["train", "--config", file.to_str().unwrap(), "--set", "run.dir="]);
    expect(ran, 2, &["--set run.dir=: is empty"]);
}

#[test]
fn a_ctrl_c_in_an_evaluation_says_what_it_leaves_and_how_to_go_on() {
    let dir = tempfile::tempdir().unwrap();
    // A pipe that nobody writes holds the evaluation at reading its estimates until the signal comes.
    let fifo = dir.path().join("estimates.csv");
    let made = Command::new("mkfifo").arg(&fifo).status().expect("mkfifo");
    assert!(made.success());
    let out = dir.path().join("eval");
    let child = Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["eval", "--dataset"])
        .arg(support::fixture("bop_tiny"))
        .arg("--estimates")
        .arg(&fifo)
        .arg("--out")
        .arg(&out)
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn dprost");
    std::thread::sleep(Duration::from_millis(1500));
    interrupt(&child);
    let done = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    let said = format!("Ctrl-C: exiting at once; the evaluation into {} was stopped", out.display());
    assert!(stderr.contains(&said), "{stderr}");
    assert!(
        stderr.contains("the same command (`dprost eval --dataset ") && stderr.contains("evaluates again")
    );
}
