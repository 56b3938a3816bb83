//! Hardening: a checkpoint sidecar may name only a plain file inside its own folder; weights files get the
//! permissions of every other output; a results CSV with a byte-order mark or its columns in another order
//! is read by column name, and a header that lacks a column is refused saying which; quoted fields (a
//! `csv.QUOTE_ALL` or `QUOTE_NONNUMERIC` file) read as without their quotes.

use crate::support;

use dprost::evaluation::{read_results_csv, Estimate};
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

/// bop_tiny's `est_4deg_8mm.csv`: its text and its estimates.
fn tiny_csv() -> (String, Vec<Estimate>) {
    let original = support::fixture("bop_tiny").join("estimates/est_4deg_8mm.csv");
    (std::fs::read_to_string(&original).unwrap(), read_results_csv(&original).unwrap())
}

#[test]
fn a_results_csv_is_read_by_column_name() {
    let dir = tempfile::tempdir().unwrap();
    let (text, expected) = tiny_csv();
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

#[test]
fn a_results_csv_with_quoted_fields_reads_as_without_quotes() {
    let dir = tempfile::tempdir().unwrap();
    let (text, expected) = tiny_csv();
    let quoted = |all: bool| -> String {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let quote = |f: &str| format!("\"{f}\"");
        let mut out = lines.next().unwrap().split(',').map(quote).collect::<Vec<_>>().join(",") + "\n";
        for line in lines {
            // csv.QUOTE_ALL quotes every field; QUOTE_NONNUMERIC the names and the R and t strings.
            let fields: Vec<String> = line
                .split(',')
                .enumerate()
                .map(|(k, f)| if all || k == 4 || k == 5 { quote(f) } else { f.to_string() })
                .collect();
            out.push_str(&(fields.join(",") + "\n"));
        }
        out
    };
    let path = dir.path().join("quoted.csv");
    for all in [true, false] {
        std::fs::write(&path, quoted(all)).unwrap();
        assert_eq!(read_results_csv(&path).unwrap(), expected, "QUOTE_ALL {all}");
    }
    let first = text.lines().nth(1).unwrap();
    std::fs::write(&path, format!("\"{first}\n")).unwrap();
    let err = support::error_of(read_results_csv(&path).unwrap_err(), "malformed");
    assert!(err.contains("quoted.csv, line 1") && err.contains("field scene_id: '\""), "{err}");
}
