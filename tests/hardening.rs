//! Hardening: a checkpoint sidecar may name only a plain file inside its own folder; weights files get the
//! permissions of every other output; a results CSV with a byte-order mark or its columns in another order
//! is read by column name, and a header that lacks a column is refused saying which.

use crate::support;

use dprost::evaluation::read_results_csv;
use dprost::run::checkpoint::Slot;
use dprost::run::run_dir::RunDir;
use dprost::train::{train, TrainOptions};
use std::os::unix::fs::PermissionsExt;

/// A run of one step in `dir/run`.
fn one_step(dir: &std::path::Path) -> RunDir {
    let mut c = support::tiny_train_config();
    c.data.objects = vec![1];
    c.model.stages = 1;
    let run = RunDir::create(&dir.join("run"), &c).unwrap();
    train(&c, &run, false, &TrainOptions { max_steps: Some(1), ..TrainOptions::default() }).unwrap();
    run
}

#[test]
fn a_sidecar_may_name_only_a_plain_file_of_its_folder() {
    let dir = tempfile::tempdir().unwrap();
    let run = one_step(dir.path());
    let sidecar = run.checkpoints().sidecar_path(Slot::Last);
    let original: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&sidecar).unwrap()).unwrap();
    let weights = original["weights"]["file"].as_str().unwrap().to_string();
    std::fs::copy(run.checkpoints().path().join(&weights), dir.path().join("outside.safetensors")).unwrap();
    std::os::unix::fs::symlink(&weights, run.checkpoints().path().join("link.safetensors")).unwrap();
    for (name, expected) in [
        ("../../outside.safetensors", "expected a file name inside"),
        ("/etc/passwd", "expected a file name inside"),
        ("link.safetensors", "is not a plain file"),
    ] {
        let mut side = original.clone();
        side["weights"]["file"] = serde_json::json!(name);
        std::fs::write(&sidecar, side.to_string()).unwrap();
        let err = support::error_of(run.checkpoints().load(Slot::Last).unwrap_err(), "checkpoint");
        assert!(err.contains(expected), "{name}: {err}");
    }
}

#[test]
fn weights_files_have_the_permissions_of_other_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let run = one_step(dir.path());
    let mode = |p: &std::path::Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    let side = run.checkpoints().load(Slot::Last).unwrap().unwrap();
    let config = mode(&run.root().join("config.json"));
    assert_eq!(mode(&run.checkpoints().file_path(&side.weights)), config);
    assert_eq!(mode(&run.checkpoints().file_path(side.optimizer.as_ref().unwrap())), config);
}

#[test]
fn a_results_csv_is_read_by_column_name() {
    let dir = tempfile::tempdir().unwrap();
    let original = support::fixture("bop_tiny").join("estimates/est_4deg_8mm.csv");
    let text = std::fs::read_to_string(&original).unwrap();
    let expected = read_results_csv(&original).unwrap();
    // Columns reordered as t,R,time,obj_id,score,im_id,scene_id plus an extra one, a BOM, CRLF line ends.
    let order = [5, 4, 6, 2, 3, 1, 0];
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let mut out = String::from("\u{feff}");
    let row = |fields: &[&str], extra: &str| {
        let mut v: Vec<&str> = order.iter().map(|&k| fields[k]).collect();
        v.push(extra);
        v.join(",")
    };
    out.push_str(&(row(&header, "note") + "\r\n"));
    for line in lines {
        out.push_str(&(row(&line.split(',').collect::<Vec<_>>(), "x") + "\r\n"));
    }
    let path = dir.path().join("reordered.csv");
    std::fs::write(&path, out).unwrap();
    assert_eq!(read_results_csv(&path).unwrap(), expected);
    std::fs::write(&path, "\u{feff}scene_id,im_id,obj_id,R,t,time\n").unwrap();
    let err = support::error_of(read_results_csv(&path).unwrap_err(), "malformed");
    assert!(err.contains("reordered.csv, line 1") && err.contains("no column `score`"), "{err}");
}
