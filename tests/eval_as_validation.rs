//! `dprost eval --as-validation` gives the numbers of the test table that `dprost train` prints at its end
//! and stores in `summary.json` (`test`), by the command the training prints.

use crate::support;

use serde_json::Value;

/// The rows of the table headed by the line that starts with `title` in `stdout`: initial, stage 1, ….
fn table_rows(stdout: &str, title: &str) -> Vec<String> {
    let mut lines = stdout.lines().skip_while(|l| !l.starts_with(title)).skip(1);
    let mut rows = Vec::new();
    while let Some(line) = lines.next().filter(|l| l.starts_with("initial") || l.starts_with("stage ")) {
        rows.push(line.to_string());
    }
    rows
}

fn json(path: &std::path::Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .unwrap()
}

#[test]
fn the_eval_command_the_training_prints_reproduces_its_test_table() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = support::tiny_model_config();
    config.validation.test_split = Some("test".into());
    config.run.dir = Some(dir.path().join("run"));
    let file = support::write_config(dir.path(), "tiny.json", &config);
    let trained = support::dprost(&["train", "--config", file.to_str().unwrap()]);
    assert_eq!(trained.code, Some(0), "{}", trained.stderr);
    let rows = table_rows(&trained.stdout, "test (best)");
    assert_eq!(rows.len(), 3, "initial, stage 1, stage 2: {}", trained.stdout);
    let command =
        trained.stdout.lines().find_map(|l| l.strip_prefix("the test table again: dprost ")).unwrap_or_else(
            || panic!("the training says how to score its test table again: {}", trained.stdout),
        );
    let args: Vec<&str> = command.split_whitespace().collect();
    assert!(args.contains(&"--as-validation"), "{command}");
    let scored = support::dprost(&args);
    assert_eq!(scored.code, Some(0), "{command}: {}", scored.stderr);
    assert_eq!(table_rows(&scored.stdout, "test "), rows, "the same table: {}", scored.stdout);
    // The numbers themselves, not only as printed: summary.json's test is validation.json's scores.
    let run = dir.path().join("run");
    let summary = json(&run.join("summary.json"));
    let out = args.iter().skip_while(|a| **a != "--out").nth(1).expect("--out");
    let written = json(&std::path::Path::new(out).join("validation.json"));
    assert_eq!(written["scores"], summary["test"]);
    assert!(written["instances"].as_u64().is_some_and(|n| n > 0), "{written}");
    assert_eq!(written["split"], "test");
    // It scores as validation does, so the flags of the BOP protocol are refused with it.
    let mixed = support::dprost(&[&args[..], &["--gt-boxes"]].concat());
    assert_eq!(mixed.code, Some(2), "{}", mixed.stderr);
    assert!(mixed.stderr.contains("'--as-validation' cannot be used with '--gt-boxes'"), "{}", mixed.stderr);
    // The default evaluation of the same checkpoint scores another protocol: its per-stage table is not
    // this one, and it leaves no validation.json beside it.
    let bop = support::dprost(
        &[&args[..args.len() - 3], &["--gt-boxes", "--skip-vsd", "--pictures", "0", "--out", out]].concat(),
    );
    assert_eq!(bop.code, Some(0), "{}", bop.stderr);
    assert!(!std::path::Path::new(out).join("validation.json").exists(), "the earlier evaluation's files go");
}
