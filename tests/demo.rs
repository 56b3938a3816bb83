//! `dprost demo` before it makes any data: a config the demo data cannot serve, a folder that is not the
//! demo's data and a run folder of another config each fail at once, naming the demo's own flags and saying
//! how to go on; and what a Ctrl-C in its evaluation says it keeps.

use crate::support;

use dprost::run::run_dir::RunDir;
use dprost::workflow::demo::evaluation_exit_note;
use std::ffi::OsStr;
use std::path::Path;

/// `dprost demo ARGS --data DIR/data --run-dir DIR/run` in `dir`.
fn demo(dir: &Path, args: &[&str]) -> support::Ran {
    let (data, run) = (dir.join("data"), dir.join("run"));
    let mut all: Vec<&OsStr> = vec![OsStr::new("demo")];
    all.extend(args.iter().map(OsStr::new));
    all.extend([OsStr::new("--data"), data.as_os_str(), OsStr::new("--run-dir"), run.as_os_str()]);
    support::dprost_in(Some(dir), &all)
}

#[test]
fn an_object_the_demo_data_lack_fails_before_any_data_are_made() {
    let dir = tempfile::tempdir().unwrap();
    let ran = demo(dir.path(), &["--set", "data.objects=[9]"]);
    assert_eq!(ran.code, Some(5), "{}", ran.stderr);
    let text = "data.objects (--set): object 9 is not one of the demo data's objects [1, 2, 3, 4]";
    assert!(ran.stderr.contains(text), "{}", ran.stderr);
    let ran = demo(dir.path(), &["--set", "validation.test_split=val"]);
    assert_eq!(ran.code, Some(5), "{}", ran.stderr);
    assert!(ran.stderr.contains("validation.test_split (--set): split 'val' is not one"), "{}", ran.stderr);
    assert!(!dir.path().join("data").exists() && !dir.path().join("run").exists());
}

#[test]
fn a_folder_that_is_not_the_demo_data_names_data_not_synth_flags() {
    let (dir, tiny) = support::copy_fixture("bop_tiny");
    let run = dir.path().join("run");
    let args = [
        OsStr::new("demo"),
        OsStr::new("--data"),
        tiny.as_os_str(),
        OsStr::new("--run-dir"),
        run.as_os_str(),
    ];
    let ran = support::dprost_in(Some(dir.path()), &args);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    let text = format!("--data: {} is not empty and holds no dprost synth output", tiny.display());
    assert!(ran.stderr.contains(&text) && ran.stderr.contains("`dprost train`"), "{}", ran.stderr);
    assert!(!ran.stderr.contains("--out") && !ran.stderr.contains("--force"), "{}", ran.stderr);
    assert!(tiny.join("models/obj_000001.ply").is_file() && !run.exists(), "nothing changed or left");
}

#[test]
fn a_run_folder_of_another_config_says_how_to_go_on_before_any_data_are_made() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    support::one_step_run(&run, &support::tiny_run_config(&run));
    let ran = demo(dir.path(), &[]);
    assert_eq!(ran.code, Some(6), "{}", ran.stderr);
    for text in [
        format!("{}: holds a demo run of another config", run.display()),
        "optim.epochs: 1 → 8".to_string(),
        "the command that made it, with the same --set flags, continues it".to_string(),
        format!("give it another --run-dir (and --out), or remove {} (its run is lost)", run.display()),
    ] {
        assert!(ran.stderr.contains(&text), "{text}: {}", ran.stderr);
    }
    assert!(!dir.path().join("data").exists(), "no data made");
    assert!(RunDir::holds_checkpoint(&run).unwrap(), "the run is kept");
}

#[test]
fn a_ctrl_c_in_the_evaluation_says_training_finished_and_the_command_evaluates_again() {
    let dir = tempfile::tempdir().unwrap();
    let root = support::tiny_run(dir.path());
    let (run, _) = RunDir::open(&root).unwrap();
    let out = dir.path().join("eval");
    let text = evaluation_exit_note(&run, &out, "the same command (`dprost demo --set optim.epochs=1`)");
    let expected = format!(
        "training finished at step 1 (the run in {}); the evaluation into {} was stopped (once it has begun \
         writing, its files there are incomplete and listed in unfinished.json): the same command (`dprost \
         demo --set optim.epochs=1`) evaluates again, replacing them",
        root.display(),
        out.display()
    );
    assert_eq!(text, expected);
}
