//! `data.symmetric_objects`: the set of objects a run trains and scores as symmetric, checked against the
//! dataset up front, given by a config or `--set`, kept by the run folder (one stored without the key reads
//! as before), and honoured by the training's test table, `eval --as-validation` and a plain `eval --run`.

use crate::support;

use serde_json::{json, Value};
use std::path::Path;

fn json_of(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .unwrap()
}

#[test]
fn a_symmetric_object_the_dataset_lacks_or_listed_twice_is_a_config_error_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = support::tiny_model_config();
    config.run.dir = Some(dir.path().join("run"));
    config.data.symmetric_objects = Some(vec![2, 42]);
    let file = support::write_config(dir.path(), "bad.json", &config);
    let ran = support::dprost(&["train", "--config", file.to_str().unwrap()]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(
        ran.stderr.contains("config key `data.symmetric_objects`") && ran.stderr.contains("[42]"),
        "names the key and the id: {}",
        ran.stderr
    );
    assert!(!dir.path().join("run").exists(), "a run refused before its first step leaves nothing");
    // Given by --set, the error names the flag.
    config.data.symmetric_objects = None;
    let file = support::write_config(dir.path(), "good.json", &config);
    let set = "data.symmetric_objects=[7]";
    let ran = support::dprost(&["train", "--config", file.to_str().unwrap(), "--set", set]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains(&format!("--set {set}")) && ran.stderr.contains("[7]"), "{}", ran.stderr);
    // An object of the dataset that the run does not train is warned of, not refused: it changes nothing.
    let mut one = config.clone();
    (one.data.objects, one.data.symmetric_objects) = (vec![1], Some(vec![2]));
    let set = dprost::data::TrainingSet::open(&one.data, 0, 0.0).unwrap();
    assert_eq!(set.symmetric(&one.data).unwrap().objects, Vec::<u32>::new());
    let twice = "data.symmetric_objects=[2,2]";
    let ran = support::dprost(&["train", "--config", file.to_str().unwrap(), "--set", twice]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains(&format!("--set {twice}")) && ran.stderr.contains("twice"), "{}", ran.stderr);
}

#[test]
fn a_set_given_by_set_is_stored_and_scores_the_test_table_as_validation_and_eval_do() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut config = support::tiny_model_config();
    config.validation.test_split = Some("test".into());
    config.run.dir = Some(run.clone());
    let file = support::write_config(dir.path(), "tiny.json", &config);
    // Object 2 has symmetries in models_info.json; the run scores and trains it as asymmetric.
    let trained =
        support::dprost(&["train", "--config", file.to_str().unwrap(), "--set", "data.symmetric_objects=[]"]);
    assert_eq!(trained.code, Some(0), "{}", trained.stderr);
    assert_eq!(json_of(&run.join("config.json"))["data"]["symmetric_objects"], json!([]));
    let said = "symmetric objects (ADD-S, symmetry-aware RE and TE), from data.symmetric_objects: none";
    assert!(trained.stdout.contains(said), "the test table says its set: {}", trained.stdout);
    let summary = json_of(&run.join("summary.json"));
    let none = json!({"objects": [], "source": "data.symmetric_objects"});
    assert_eq!(summary["symmetric"], none);

    let (data, out) = (config.data.root.to_str().unwrap(), dir.path().join("as-validation"));
    let run_arg = run.to_str().unwrap();
    let common = ["eval", "--run", run_arg, "--dataset", data, "--split", "test"];
    let scored =
        support::dprost(&[&common[..], &["--as-validation", "--out", out.to_str().unwrap()]].concat());
    assert_eq!(scored.code, Some(0), "{}", scored.stderr);
    assert!(scored.stdout.contains(said), "{}", scored.stdout);
    let written = json_of(&out.join("validation.json"));
    assert_eq!((&written["symmetric"], &written["scores"]), (&none, &summary["test"]));

    // A plain evaluation of the run takes its set, and --symmetric still overrides it.
    let bop = dir.path().join("bop");
    let plain =
        [&common[..], &["--gt-boxes", "--skip-vsd", "--pictures", "0", "--out", bop.to_str().unwrap()]];
    let eval = support::dprost(&plain.concat());
    assert_eq!(eval.code, Some(0), "{}", eval.stderr);
    let report = json_of(&bop.join("report.json"));
    assert_eq!(report["symmetric_objects"], json!([]));
    assert_eq!(report["symmetric_source"], "the run's data.symmetric_objects");
    let eval = support::dprost(&[&plain.concat()[..], &["--symmetric", "2"]].concat());
    assert_eq!(eval.code, Some(0), "{}", eval.stderr);
    let report = json_of(&bop.join("report.json"));
    assert_eq!(
        (&report["symmetric_objects"], &report["symmetric_source"]),
        (&json!([2]), &json!("--symmetric"))
    );
}

#[test]
fn a_run_stored_without_the_key_resumes_with_the_models_info_set_and_refuses_another() {
    let dir = tempfile::tempdir().unwrap();
    let run = support::tiny_run(dir.path());
    let stored = json_of(&run.join("config.json"));
    assert!(
        stored["data"].get("symmetric_objects").is_none(),
        "left out, as a run from before the key: {stored}"
    );
    let run_arg = run.to_str().unwrap();
    let other = support::dprost(&["train", "--resume", run_arg, "--set", "data.symmetric_objects=[2]"]);
    assert_eq!(other.code, Some(6), "what is trained and scored changes: {}", other.stderr);
    assert!(other.stderr.contains("data.symmetric_objects: default → [2]"), "{}", other.stderr);
    let resumed = support::dprost(&["train", "--resume", run_arg]);
    assert_eq!(resumed.code, Some(0), "{}", resumed.stderr);
    let summary = json_of(&run.join("summary.json"));
    assert_eq!(summary["symmetric"], json!({"objects": [2], "source": "models_info.json symmetries"}));
}
