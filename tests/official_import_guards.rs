//! `dprost import --official` guards: a run folder that appears only once complete (Ctrl-C and stale
//! leftovers leave nothing that blocks the same command), `--out` folders that are not an import's refused,
//! weights that are not finite and objects outside the checkpoint's `obj_list` refused, and references
//! that must come from the views `--split`/`--list` and the checkpoint's settings choose.

use crate::official_import::{carve, dataset, dprost, import, import_args, import_with, os};
use crate::support::official::{rebuild_pth, rebuild_pth_poisoned};
use dprost::run::run_dir::RunDir;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

/// The staging folder an import makes beside `run`.
fn staging(run: &Path) -> PathBuf {
    run.with_file_name(format!(".{}.import-partial", run.file_name().expect("name").to_string_lossy()))
}

/// Every path under `dir` whose name ends in `.tmp` or starts with `.tmp`.
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let (p, name) = (e.path(), e.file_name().to_string_lossy().into_owned());
            if name.ends_with(".tmp") || name.starts_with(".tmp") || name.contains(".import-") {
                found.push(p.clone());
            }
            if p.is_dir() {
                stack.push(p);
            }
        }
    }
    found
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A temporary folder with a copy of bop_tiny and the `plain` checkpoint: (folder, dataset, checkpoint).
fn setup() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dataset(dir.path());
    let pth = dir.path().join("plain.pth");
    rebuild_pth("plain", &pth);
    (dir, data, pth)
}

#[test]
fn an_interrupted_import_leaves_nothing_and_the_same_command_imports() {
    let (dir, data, pth) = setup();
    let run = dir.path().join("runs").join("int");
    let mut args = import_args(&pth, &run, &data);
    args.extend([os("--obj-id"), os("1")]);
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let started = Instant::now();
    while !staging(&run).exists() {
        assert!(started.elapsed() < Duration::from_secs(120), "the import never started its run folder");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: kill only sends a signal to the child this test spawned.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let stopped = child.wait_with_output().expect("wait");
    let err = stderr(&stopped);
    assert_eq!(stopped.status.code(), Some(130), "{err}");
    assert!(
        err.contains("nothing of it is kept") && err.contains("the same command starts it again"),
        "{err}"
    );
    assert!(
        !run.exists(),
        "no run folder: {:?}",
        std::fs::read_dir(dir.path().join("runs")).map(|d| d.count())
    );
    assert_eq!(temporaries(dir.path()), Vec::<PathBuf>::new(), "no temporary file is left");
    // What a killed import (kill -9) leaves: its staging folder with a half-written checkpoint.
    let stale = staging(&run);
    std::fs::create_dir_all(stale.join("checkpoints")).expect("mkdir");
    std::fs::write(stale.join("config.json"), "{}").expect("config");
    std::fs::write(stale.join("checkpoints").join(".tmpAbC123"), vec![0u8; 4096]).expect("tmp");
    let again = dprost(&args);
    assert!(again.status.success(), "{}", stderr(&again));
    RunDir::open(&run).expect("a run folder");
    let mut names: Vec<String> = std::fs::read_dir(&run)
        .expect("run")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["checkpoints", "config.json", "import.json"]);
    assert_eq!(temporaries(dir.path()), Vec::<PathBuf>::new(), "the stale staging folder is gone");
}

#[test]
fn an_earlier_import_is_replaced_and_other_out_folders_are_refused() {
    let (dir, data, pth) = setup();
    let run = dir.path().join("run");
    for _ in 0..2 {
        let done = import(&pth, &run, &data);
        assert!(done.status.success(), "the same command again replaces its run: {}", stderr(&done));
        assert!(!run.join(".lock").exists() && !staging(&run).exists(), "no lock file is left");
    }
    // The weights are created like every other output (candle's save made them owner-only).
    let mode = |p: &Path| {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(p).expect("meta").permissions().mode() & 0o777
    };
    let weights: Vec<PathBuf> = std::fs::read_dir(run.join("checkpoints"))
        .expect("checkpoints")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.to_string_lossy().ends_with(".weights.safetensors"))
        .collect();
    assert_eq!(weights.len(), 1, "{weights:?}");
    assert_eq!(mode(&weights[0]), mode(&run.join("config.json")), "{}", weights[0].display());
    let listing = |d: &Path| {
        let mut n: Vec<_> = std::fs::read_dir(d).expect("dir").map(|e| e.expect("e").file_name()).collect();
        n.sort();
        n
    };
    let before = listing(&data);
    let refuse = |out: &Path, says: &[&str]| {
        let done = import(&pth, out, &data);
        let err = stderr(&done);
        assert_eq!(done.status.code(), Some(2), "{err}");
        assert!(err.contains("--out") && err.contains(&out.display().to_string()), "{err}");
        for s in says {
            assert!(err.contains(s), "says `{s}`: {err}");
        }
    };
    refuse(&data, &["is not empty and is not an earlier import's run folder", "camera.json", "more"]);
    assert_eq!(listing(&data), before, "the dataset is left as it was");
    std::fs::write(run.join("notes.txt"), "mine").expect("write");
    refuse(&run, &["with other files", "notes.txt"]);
    assert_eq!(std::fs::read_to_string(run.join("notes.txt")).expect("kept"), "mine");
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").expect("write");
    refuse(&file, &["is a file"]);
    assert_eq!(temporaries(dir.path()), Vec::<PathBuf>::new());
}

#[test]
fn weights_that_are_not_finite_and_objects_it_was_not_trained_on_are_refused() {
    let (dir, data, pth) = setup();
    let out = dir.path().join("never");
    for (tensor, value, shown) in [
        ("local_network.2.trans_fc.bias", f32::INFINITY, "inf"),
        ("local_network.1.model.0.weight", f32::NAN, "NaN"),
    ] {
        let poisoned = dir.path().join("poisoned.pth");
        rebuild_pth_poisoned("plain", &poisoned, &[(tensor, value)]);
        let done = import(&poisoned, &out, &data);
        let err = stderr(&done);
        assert_eq!(done.status.code(), Some(6), "{err}");
        let (file, name) = (poisoned.display().to_string(), format!("`{tensor}`"));
        for s in [file.as_str(), name.as_str(), "not finite", shown, "index 0"] {
            assert!(err.contains(s), "says `{s}`: {err}");
        }
        assert!(!out.exists() && temporaries(dir.path()).is_empty(), "nothing is left");
    }
    for flags in [["--obj-id", "2"], ["--objects", "1,2"]] {
        let done = dprost(&[&import_args(&pth, &out, &data)[..], &[os(flags[0]), os(flags[1])]].concat());
        let err = stderr(&done);
        assert_eq!(done.status.code(), Some(5), "{err}");
        for s in [
            "obj_list",
            "trained on objects [1] only",
            "--obj-id/--objects asks for [2], which it was not trained on",
        ] {
            assert!(err.contains(s), "says `{s}`: {err}");
        }
        assert!(!out.exists() && !data.join("references_official").exists(), "nothing is written");
    }
}

#[test]
fn existing_references_must_come_from_the_views_the_flags_choose() {
    let (dir, data, pth) = setup();
    let refs = data.join("references_official");
    // Too few listed views for the checkpoint's N_ref = 8: the error names import's facts, and no empty
    // reference folder is left for later errors to list as a split.
    let few = dir.path().join("few.txt");
    std::fs::write(&few, "1/000003\n1/000004\n").expect("list");
    let done = import_with(&pth, &dir.path().join("r0"), &data, &[os("--list"), os(&few)]);
    let err = stderr(&done);
    assert_eq!(done.status.code(), Some(5), "{err}");
    assert!(err.contains("N_ref = 8") && err.contains("--list") && !err.contains("--n-ref"), "{err}");
    assert!(!refs.exists(), "no empty references_official/ is left");

    let list = dir.path().join("train.txt");
    std::fs::write(&list, (3..=10).map(|f| format!("1/{f:06}\n")).collect::<String>()).expect("list");
    let listed = [os("--list"), os(&list)];
    let done = import_with(&pth, &dir.path().join("r1"), &data, &listed);
    assert!(done.status.success(), "{}", stderr(&done));
    let done = import_with(&pth, &dir.path().join("r2"), &data, &listed);
    assert!(String::from_utf8_lossy(&done.stdout).contains("using "), "the same views reuse it");
    // A missing split or list is an error although the reference exists.
    let done = import_with(&pth, &dir.path().join("r3"), &data, &[os("--split"), os("nosplit")]);
    assert_eq!(done.status.code(), Some(5), "{}", stderr(&done));
    assert!(stderr(&done).contains("nosplit"), "{}", stderr(&done));
    let done =
        import_with(&pth, &dir.path().join("r4"), &data, &[os("--list"), os(dir.path().join("nolist.txt"))]);
    assert_eq!(done.status.code(), Some(3), "{}", stderr(&done));
    // Other views (the whole split, not the list's images) are refused, naming the flags.
    let done = import(&pth, &dir.path().join("r5"), &data);
    let err = stderr(&done);
    assert_eq!(done.status.code(), Some(5), "{err}");
    for s in
        ["obj_000001.safetensors", "was carved from 8 views", "--split train", "remove it", "--references"]
    {
        assert!(err.contains(s), "says `{s}`: {err}");
    }
    // So is a reference carved at another size and number of views, given by --references.
    let refs32 = dir.path().join("refs32");
    carve(&data, &refs32, &["--compat", "official", "--size", "32", "--n-ref", "3"]);
    let done = import_with(&pth, &dir.path().join("r6"), &data, &[os("--references"), os(&refs32)]);
    let err = stderr(&done);
    assert_eq!(done.status.code(), Some(5), "{err}");
    assert!(
        err.contains("was carved from 3 views") && err.contains("S = 32") && err.contains("S = 128"),
        "{err}"
    );
    for r in ["r0", "r3", "r4", "r5", "r6"] {
        assert!(!dir.path().join(r).exists(), "{r}");
    }
    assert_eq!(temporaries(dir.path()), Vec::<PathBuf>::new());
}

#[test]
fn a_reference_of_another_crop_size_is_refused_and_an_older_file_is_checked_as_far_as_it_can_be() {
    let (dir, data, pth) = setup();
    // Carved from the views and at the S the checkpoint asks for, but from 64-pixel crops.
    let refs64 = dir.path().join("refs64");
    carve(&data, &refs64, &["--compat", "official", "--crop-size", "64"]);
    let done = import_with(&pth, &dir.path().join("r1"), &data, &[os("--references"), os(&refs64)]);
    let err = stderr(&done);
    assert_eq!(done.status.code(), Some(5), "{err}");
    let file = refs64.join("obj_000001.safetensors").display().to_string();
    for s in [
        file.as_str(),
        "was carved from 64-pixel view crops, not 128-pixel ones (--crop-size)",
        "dprost carve --compat official --split train --n-ref 8 --size 128 --crop-size 128",
        "remove it",
    ] {
        assert!(err.contains(s), "says `{s}`: {err}");
    }
    assert!(!err.contains("was carved from 8 views"), "the views are the same: {err}");
    // The same file as written before references recorded their carving: what can be checked agrees, so it
    // is used, with a note that its crop size cannot be checked.
    let reference = refs64.join("obj_000001.safetensors");
    let feature = dprost::reference::ReferenceFeature::load(&reference).expect("load");
    feature.save(&reference).expect("save without the record");
    let done = import_with(&pth, &dir.path().join("r2"), &data, &[os("--references"), os(&refs64)]);
    let err = stderr(&done);
    assert!(done.status.success(), "{err}");
    assert!(
        err.contains("written before reference files recorded their carving") && err.contains(&file),
        "{err}"
    );
    assert!(String::from_utf8_lossy(&done.stdout).contains(&format!("using {file}")));
}

#[test]
fn an_import_made_before_import_json_existed_is_replaced() {
    let (dir, data, pth) = setup();
    let run = dir.path().join("run");
    let done = import(&pth, &run, &data);
    assert!(done.status.success(), "{}", stderr(&done));
    std::fs::remove_file(run.join("import.json")).expect("an import as they were written before the marker");
    let done = import(&pth, &run, &data);
    assert!(done.status.success(), "an earlier import's run folder is replaced: {}", stderr(&done));
    assert!(run.join("import.json").is_file());
    RunDir::open(&run).expect("a run folder");
    // A run folder of dprost's conventions without the marker is no import's.
    std::fs::remove_file(run.join("import.json")).expect("remove");
    let config = std::fs::read_to_string(run.join("config.json")).expect("config");
    assert!(config.contains("\"compat\": \"official\""), "{config}");
    std::fs::write(
        run.join("config.json"),
        config.replace("\"compat\": \"official\"", "\"compat\": \"dprost\""),
    )
    .expect("write");
    let done = import(&pth, &run, &data);
    let err = stderr(&done);
    assert_eq!(done.status.code(), Some(2), "{err}");
    assert!(err.contains("is not empty and is not an earlier import's run folder"), "{err}");
}
