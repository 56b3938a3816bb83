//! `dprost demo` before it makes any data: a config the demo data cannot serve (a list named by `--set`,
//! found in the working folder, included), a batch size out of bounds, a folder that is not the demo's data,
//! a run folder of another config and one another demo holds each fail at once, naming the demo's own flags
//! and saying how to go on; what a Ctrl-C in its evaluation says it keeps; and a rerun that keeps the
//! references that are up to date, each carved one with its preview.

use crate::support;

use dprost::bop::Dataset;
use dprost::reference::{preview_path, read_header, reference_path, CarveOptions, Freshness};
use dprost::run::lock::RunLock;
use dprost::run::run_dir::RunDir;
use dprost::train::TrainOptions;
use dprost::util::signal::StopFlag;
use dprost::workflow::demo::{carve_stale, demo_config, evaluation_exit_note, run_demo, DemoOptions};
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
    let ran = demo(dir.path(), &["--set", "data.symmetric_objects=[2,9]"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    let text = "data.symmetric_objects (--set): object 9 is not one of the demo data's objects [1, 2, 3, 4]";
    assert!(ran.stderr.contains(text), "{}", ran.stderr);
    let ran = demo(dir.path(), &["--set", "validation.test_split=val"]);
    assert_eq!(ran.code, Some(5), "{}", ran.stderr);
    assert!(ran.stderr.contains("validation.test_split (--set): split 'val' is not one"), "{}", ran.stderr);
    let ran = demo(dir.path(), &["--batch-size", "0"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("--batch-size: 0; expected 1 to 4096"), "{}", ran.stderr);
    assert!(!dir.path().join("data").exists() && !dir.path().join("run").exists());
}

#[test]
fn a_demo_in_a_run_folder_that_another_holds_is_refused_before_any_data_are_made() {
    let dir = tempfile::tempdir().unwrap();
    let (data, run) = (dir.path().join("data"), dir.path().join("run"));
    let set = |key: &str, path: &Path| format!("{key}={}", serde_json::to_string(path).unwrap());
    let config = demo_config(&[
        set("data.root", &data),
        set("data.reference_dir", &data.join("references")),
        set("run.dir", &run),
    ])
    .unwrap();
    let opts = DemoOptions {
        config,
        out: dir.path().join("eval"),
        pictures: 0,
        batch_size: 16,
        train: TrainOptions::default(),
        command: "dprost demo".into(),
    };
    let held = RunLock::acquire(&run).unwrap();
    let err = run_demo(&opts).unwrap_err().to_string();
    assert!(err.contains("another dprost process is training in this run folder"), "{err}");
    assert!(!data.exists(), "no data made");
    drop(held);
    assert!(!run.join(".lock").exists(), "the holder's release removed the lock file");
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
        "training finished at step 1 (the run in {}); the evaluation into {} was stopped (an earlier \
         evaluation there is kept whole; what this one wrote is in its .dprost-staging folder, which the next \
         removes): the same command (`dprost demo --set optim.epochs=1`) evaluates again",
        root.display(),
        out.display()
    );
    assert_eq!(text, expected);
}

#[test]
fn a_list_given_with_set_is_found_in_the_working_folder_and_read_before_any_data_are_made() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("lists")).unwrap();
    std::fs::write(dir.path().join("lists/train.txt"), "1/000001\n1/x\n").unwrap();
    let ran = demo(dir.path(), &["--set", r#"data.real.lists=[{"file": "lists/train.txt"}]"#]);
    assert_eq!(ran.code, Some(4), "{}", ran.stderr);
    let file = dir.path().join("lists/train.txt");
    assert!(ran.stderr.contains(&format!("{}, line 2", file.display())), "{}", ran.stderr);
    let ran = demo(dir.path(), &["--set", r#"data.real.lists=[{"file": "lists/none.txt"}]"#]);
    assert_eq!(ran.code, Some(3), "{}", ran.stderr);
    let file = dir.path().join("lists/none.txt");
    assert!(
        ran.stderr.contains(&file.display().to_string()) && ran.stderr.contains("data.real.lists"),
        "{}",
        ran.stderr
    );
    assert!(!dir.path().join("data").exists() && !dir.path().join("run").exists(), "no data made");
}

#[test]
fn the_demo_configs_own_paths_still_resolve_against_configs() {
    let config = demo_config(&[]).unwrap();
    let configs = std::env::current_dir().unwrap().join("configs");
    assert_eq!(config.data.root, configs.parent().unwrap().join("data/demo"));
    let config = demo_config(&[r#"data.real.lists=[{"file": "l.txt", "scene": 2}]"#.into()]).unwrap();
    assert_eq!(config.data.real.lists[0].file, std::env::current_dir().unwrap().join("l.txt"));
    assert_eq!(config.data.real.lists[0].scene, Some(2));
    assert_eq!(config.data.root, configs.parent().unwrap().join("data/demo"), "the rest as before");
}

/// The inode and modification time of `path`.
fn stamp(path: &Path) -> (u64, std::time::SystemTime) {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::metadata(path).unwrap();
    (meta.ino(), meta.modified().unwrap())
}

#[test]
fn a_rerun_keeps_the_references_that_are_up_to_date_and_carves_the_others_again() {
    let (dir, tiny) = support::copy_fixture("bop_tiny");
    let dataset = Dataset::open(&tiny).unwrap();
    let refs = dir.path().join("refs");
    let opts = CarveOptions { n_ref: 4, size: 16, crop_size: 32, ..CarveOptions::default() };
    let stop = StopFlag::new();
    let states = carve_stale(&dataset, &refs, &[1], &opts, &stop, "again").unwrap();
    assert_eq!(states, vec![(1, Freshness::Missing)]);
    let path = reference_path(&refs, 1);
    let preview = preview_path(&refs, 1);
    assert!(image::open(&preview).is_ok(), "the carving wrote the reference's preview beside it");
    let (first, first_preview) = (stamp(&path), stamp(&preview));
    let states = carve_stale(&dataset, &refs, &[1], &opts, &stop, "again").unwrap();
    assert_eq!(states, vec![(1, Freshness::Current)]);
    assert_eq!(stamp(&path), first, "an up-to-date reference is not written again");
    // Another crop size: carved again, and the file says so.
    let other = CarveOptions { crop_size: 24, ..opts.clone() };
    let states = carve_stale(&dataset, &refs, &[1], &other, &stop, "again").unwrap();
    let differs = vec!["from 32-pixel view crops, not 24-pixel ones (--crop-size)".to_string()];
    assert_eq!(states, vec![(1, Freshness::Stale(differs))]);
    assert_ne!(stamp(&path), first);
    assert_eq!(read_header(&path).unwrap().carving.unwrap().crop_size, 24);
    let again = stamp(&preview);
    assert!(again != first_preview && again.1 <= stamp(&path).1, "its preview is written again, first");
    // A file written before the record, whose views, S and conventions agree, is kept.
    let feature = dprost::reference::ReferenceFeature::load(&path).unwrap();
    feature.save(&path).unwrap();
    let old = stamp(&path);
    let states = carve_stale(&dataset, &refs, &[1], &other, &stop, "again").unwrap();
    assert_eq!(states, vec![(1, Freshness::Unrecorded)]);
    assert_eq!(stamp(&path), old);
}

#[test]
fn a_rerun_that_keeps_a_reference_without_its_preview_writes_the_preview_without_carving() {
    let (dir, tiny) = support::copy_fixture("bop_tiny");
    let dataset = Dataset::open(&tiny).unwrap();
    let refs = dir.path().join("refs");
    let opts = CarveOptions { n_ref: 4, size: 16, crop_size: 32, ..CarveOptions::default() };
    let stop = StopFlag::new();
    carve_stale(&dataset, &refs, &[1], &opts, &stop, "again").unwrap();
    let (path, preview) = (reference_path(&refs, 1), preview_path(&refs, 1));
    let carved_preview = std::fs::read(&preview).unwrap();
    // A reference written before previews were: the file alone.
    std::fs::remove_file(&preview).unwrap();
    let kept = stamp(&path);
    let states = carve_stale(&dataset, &refs, &[1], &opts, &stop, "again").unwrap();
    assert_eq!(states, vec![(1, Freshness::Current)]);
    assert_eq!(stamp(&path), kept, "the reference is kept, not carved again");
    assert_eq!(
        std::fs::read(&preview).unwrap(),
        carved_preview,
        "the preview the carving wrote, from the same views"
    );
    // One that predates the carving record too.
    dprost::reference::ReferenceFeature::load(&path).unwrap().save(&path).unwrap();
    std::fs::remove_file(&preview).unwrap();
    let states = carve_stale(&dataset, &refs, &[1], &opts, &stop, "again").unwrap();
    assert_eq!(states, vec![(1, Freshness::Unrecorded)]);
    assert_eq!(std::fs::read(&preview).unwrap(), carved_preview);
}
