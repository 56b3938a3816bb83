//! `dprost eval --estimates` as a method-comparison tool: the warnings of a results file kept in the reports,
//! the method names a comparison refuses, what comparison.json and comparison.md hold, the flags of a trained
//! model's evaluation refused with --estimates, and missing input files named by their flag.

use crate::support;

use serde_json::Value;
use std::path::{Path, PathBuf};

/// `dprost eval --dataset bop_tiny` with `args`, run in `cwd`.
fn eval_in(cwd: &Path, args: &[&str]) -> support::Ran {
    let root = support::fixture("bop_tiny");
    let all: Vec<&std::ffi::OsStr> = ["eval", "--dataset"]
        .iter()
        .map(std::ffi::OsStr::new)
        .chain([root.as_os_str()])
        .chain(args.iter().map(std::ffi::OsStr::new))
        .collect();
    support::dprost_in(Some(cwd), &all)
}

fn tiny_csv() -> PathBuf {
    support::fixture("bop_tiny").join("estimates/est_4deg_8mm.csv")
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The rows of the fixture's est_4deg_8mm.csv, each changed by `edit` (its fields), header first.
fn edited(edit: impl Fn(usize, &mut Vec<String>)) -> String {
    let text = std::fs::read_to_string(tiny_csv()).unwrap();
    let mut lines = text.lines();
    let mut out = format!("{}\n", lines.next().unwrap());
    for (i, line) in lines.enumerate() {
        let mut fields: Vec<String> = line.split(',').map(str::to_string).collect();
        edit(i, &mut fields);
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

#[test]
fn the_warnings_of_a_results_file_are_kept_in_its_report_and_the_comparison_in_the_consoles_words() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: String| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let metres = write(
        "metres.csv",
        edited(|_, f| {
            let t: Vec<String> =
                f[5].split(' ').map(|v| (v.parse::<f64>().unwrap() / 1000.0).to_string()).collect();
            f[5] = t.join(" ");
        }),
    );
    let mut unknown_text = std::fs::read_to_string(tiny_csv()).unwrap();
    let extra = unknown_text.lines().nth(1).unwrap().replacen(",1,", ",7,", 1);
    unknown_text.push_str(&format!("{extra}\n"));
    let unknown = write("unknown.csv", unknown_text);
    // Each row its own time: the two estimates of scene 2 image 1 give different ones.
    let times = write("times.csv", edited(|i, f| f[6] = format!("0.{}", i + 1)));
    // One file alone: the warning on the console (naming the file) is the one in report.json and report.md.
    let out = dir.path().join("single");
    let ran = eval_in(
        dir.path(),
        &["--estimates", metres.to_str().unwrap(), "--skip-vsd", "--out", out.to_str().unwrap()],
    );
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let report = json(&out.join("report.json"));
    let warnings: Vec<&str> =
        report["warnings"].as_array().unwrap().iter().map(|w| w.as_str().unwrap()).collect();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(warnings[0].starts_with("the t column looks like metres"), "{warnings:?}");
    assert!(ran.stderr.contains(&format!("{}: {}", metres.display(), warnings[0])), "{}", ran.stderr);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains(&format!("## Warnings\n\n- {}\n", warnings[0])), "{md}");
    // A good file's report has none.
    let good = dir.path().join("good");
    let ran = eval_in(
        dir.path(),
        &["--estimates", tiny_csv().to_str().unwrap(), "--skip-vsd", "--out", good.to_str().unwrap()],
    );
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert_eq!(json(&good.join("report.json"))["warnings"], serde_json::json!([]));
    assert!(!std::fs::read_to_string(good.join("report.md")).unwrap().contains("Warnings"));
    // A comparison: each warned method's warnings in its report, in comparison.md and in comparison.json.
    let cmp = dir.path().join("cmp");
    let named = |name: &str, path: &Path| format!("{name}={}", path.display());
    let files = [
        named("good", &tiny_csv()),
        named("metres", &metres),
        named("unknown", &unknown),
        named("times", &times),
    ];
    let mut args: Vec<&str> = vec!["--estimates"];
    args.extend(files.iter().map(String::as_str));
    args.extend(["--skip-vsd", "--out", cmp.to_str().unwrap()]);
    let ran = eval_in(dir.path(), &args);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let md = std::fs::read_to_string(cmp.join("comparison.md")).unwrap();
    let summary = json(&cmp.join("comparison.json"));
    let expect = [
        ("good", ""),
        ("metres", "the t column looks like metres"),
        ("unknown", "1 estimate of object 7"),
        ("times", "give different times"),
    ];
    for (i, (label, says)) in expect.iter().enumerate() {
        let method = &summary["methods"][i];
        assert_eq!(method["label"], *label);
        let listed: Vec<String> =
            method["warnings"].as_array().unwrap().iter().map(|w| w.as_str().unwrap().to_string()).collect();
        let own = json(&cmp.join(label).join("report.json"));
        assert_eq!(own["warnings"], method["warnings"], "{label}");
        if says.is_empty() {
            assert!(listed.is_empty(), "{label}: {listed:?}");
            continue;
        }
        assert_eq!(listed.len(), 1, "{label}: {listed:?}");
        assert!(listed[0].contains(says), "{label}: {listed:?}");
        assert!(md.contains(&format!("- {label}: {}\n", listed[0])), "{label}\n{md}");
        let path = if *label == "metres" {
            &metres
        } else if *label == "unknown" {
            &unknown
        } else {
            &times
        };
        assert!(
            ran.stderr.contains(&format!("{}: {}", path.display(), listed[0])),
            "{label}: {}",
            ran.stderr
        );
    }
    assert!(md.find("## Warnings").unwrap() < md.find("## Mean over objects").unwrap(), "{md}");
}

#[test]
fn method_names_an_evaluation_writes_into_out_are_refused_and_a_name_cannot_hold_a_slash() {
    let dir = tempfile::tempdir().unwrap();
    let csv = tiny_csv();
    let csv = csv.to_str().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    for name in [
        "report.json",
        "report.md",
        "recall.png",
        "detection.png",
        "pictures",
        "stages.json",
        "stages.png",
        "stages_detection.png",
        "validation.json",
        "unfinished.json",
        "comparison.md",
        "Report.JSON",
    ] {
        let (a, b) = (format!("{name}={csv}"), format!("b={csv}"));
        let ran = eval_in(dir.path(), &["--estimates", &a, &b, "--skip-vsd", "--out", out]);
        assert_eq!(ran.code, Some(2), "{name}: {}", ran.stderr);
        assert!(
            ran.stderr.contains(&format!("'{name}' cannot name a method's folder")),
            "{name}: {}",
            ran.stderr
        );
        assert!(!Path::new(out).exists(), "{name}: nothing written");
    }
    // NAME=FILE with a '/' in NAME, where FILE exists: the name is refused, not the whole read as a path.
    let (a, b) = (format!("a/b={csv}"), format!("b={csv}"));
    let ran = eval_in(dir.path(), &["--estimates", &a, &b, "--skip-vsd", "--out", out]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("a method name (NAME=FILE) cannot hold '/'"), "{}", ran.stderr);
    // A real path through a folder whose name holds '=' is a file, named by its stem.
    let odd = dir.path().join("lr=0.1");
    std::fs::create_dir(&odd).unwrap();
    std::fs::copy(tiny_csv(), odd.join("mine.csv")).unwrap();
    let ran = eval_in(dir.path(), &["--estimates", "lr=0.1/mine.csv", &b, "--skip-vsd", "--out", out]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(Path::new(out).join("mine/report.json").is_file());
}

#[test]
fn comparison_json_holds_what_comparison_md_shows_and_an_earlier_list_is_still_removed() {
    let dir = tempfile::tempdir().unwrap();
    let csv = tiny_csv();
    let gt = dir.path().join("gt.csv");
    // The GT poses of the fixture's est_4deg_8mm rows are not at hand here: a second method is the same
    // file with every score halved, so the two differ only in what scores rank.
    std::fs::write(&gt, edited(|_, f| f[3] = (f[3].parse::<f64>().unwrap() / 2.0).to_string())).unwrap();
    let out = dir.path().join("cmp");
    let (a, b) = (format!("a={}", csv.display()), format!("b={}", gt.display()));
    let ran = eval_in(dir.path(), &["--estimates", &a, &b, "--skip-vsd", "--out", out.to_str().unwrap()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let summary = json(&out.join("comparison.json"));
    let report = json(&out.join("a/report.json"));
    for key in ["dataset", "split", "targets", "symmetric_objects", "symmetric_source", "vertices"] {
        assert_eq!(summary[key], report[key], "{key}");
    }
    assert_eq!(summary["detection_images"], report["bop24"]["images"]);
    assert_eq!(summary["detection_image_count"], report["bop24"]["image_count"]);
    assert_eq!(summary["skip_vsd"], true);
    assert_eq!(summary["vsd_skipped"], report["bop19"]["vsd_skipped"]);
    let method = &summary["methods"][0];
    for key in
        ["label", "estimates", "unmatched_estimates", "unmatched", "mean", "pooled", "time_per_image_s"]
    {
        assert!(method.get(key).is_some(), "{key} kept");
    }
    assert_eq!(method["mean"], report["mean"]);
    assert_eq!(method["bop24"]["mean"], report["bop24"]["mean"]);
    assert_eq!(method["bop24"]["estimates"], report["bop24"]["estimates"]);
    for id in ["1", "2"] {
        assert_eq!(
            method["add(-s)_0.1d_per_object"][id], report["objects"][id]["add(-s)"]["0.1"],
            "object {id}"
        );
    }
    // A comparison.json written as the bare list of methods (before it held the header) still names the
    // folders a later evaluation removes.
    let list: Vec<Value> = summary["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| serde_json::json!({"label": m["label"]}))
        .collect();
    std::fs::write(out.join("comparison.json"), serde_json::to_string(&list).unwrap()).unwrap();
    let ran = eval_in(
        dir.path(),
        &["--estimates", csv.to_str().unwrap(), "--skip-vsd", "--out", out.to_str().unwrap()],
    );
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(!out.join("a").exists() && !out.join("b").exists(), "the earlier methods' folders are removed");
}

#[test]
fn comparison_md_says_why_ar_is_missing_bolds_no_column_of_equal_values_and_logs_each_method() {
    let dir = tempfile::tempdir().unwrap();
    let csv = tiny_csv();
    let out = dir.path().join("cmp");
    let (a, b) = (format!("first={}", csv.display()), format!("second={}", csv.display()));
    let ran = eval_in(dir.path(), &["--estimates", &a, &b, "--skip-vsd", "--out", out.to_str().unwrap()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let md = std::fs::read_to_string(out.join("comparison.md")).unwrap();
    assert!(
        md.contains(
            "AR and AR_VSD are \"–\": VSD, and so AR, not computed: skipped on request (--skip-vsd)."
        ),
        "{md}"
    );
    assert!(!md.contains("**"), "two methods of the same scores: no column has a best\n{md}");
    // The figure of the means follows their table.
    let figure = md.find("![comparison](comparison.png)").expect("linked");
    assert!(
        md.find("## Mean over objects").unwrap() < figure && figure < md.find("## BOP19").unwrap(),
        "{md}"
    );
    // Each method's scoring is logged under its name (stderr is not a terminal here: log lines).
    assert!(ran.stderr.contains("scoring method first (1 of 2)"), "{}", ran.stderr);
    assert!(ran.stderr.contains("scoring method second (2 of 2)"), "{}", ran.stderr);
    assert!(ran.stderr.contains("second: pose errors"), "{}", ran.stderr);
}

#[test]
fn flags_of_a_trained_models_evaluation_given_with_estimates_say_they_apply_to_run_only() {
    let dir = tempfile::tempdir().unwrap();
    let csv = tiny_csv();
    let out = dir.path().join("out");
    for flag in [
        &["--dataset-name", "lmo"][..],
        &["--pictures", "0"],
        &["--every-detection"],
        &["--seed", "3"],
        &["--device", "cpu"],
    ] {
        let args =
            [&["--estimates", csv.to_str().unwrap(), "--out", out.to_str().unwrap()][..], flag].concat();
        let ran = eval_in(dir.path(), &args);
        assert_eq!(ran.code, Some(2), "{flag:?}: {}", ran.stderr);
        let says = format!("{} applies to --run/--checkpoint only", flag[0]);
        assert!(ran.stderr.contains(&says), "{flag:?}: {}", ran.stderr);
        assert!(!ran.stderr.contains("required arguments were not provided"), "{flag:?}: {}", ran.stderr);
        assert_eq!(
            ran.stderr.matches("--checkpoint <FILE>").count(),
            1,
            "the usage names the inputs once: {}",
            ran.stderr
        );
        assert!(!out.exists());
    }
    let help = support::dprost(&["help", "eval"]);
    assert_eq!(help.code, Some(0), "{}", help.stderr);
    let heading = help
        .stdout
        .find("Trained model (--run or --checkpoint; these flags apply to it only")
        .expect("heading");
    for flag in ["--dataset-name", "--pictures", "--every-detection", "--batch-size", "--device"] {
        let at =
            help.stdout.find(&format!("      {flag}")).unwrap_or_else(|| panic!("{flag}\n{}", help.stdout));
        assert!(at > heading, "{flag} under the heading\n{}", help.stdout);
    }
    let skip = help.stdout.find("      --skip-vsd").unwrap();
    assert!(skip < heading, "{}", help.stdout);
}

#[test]
fn a_missing_input_file_names_its_flag_and_the_working_folder_and_suggests_the_datasets_file() {
    let dir = tempfile::tempdir().unwrap();
    let root = support::fixture("bop_tiny");
    let csv = tiny_csv();
    let out = dir.path().join("out");
    let base = ["--estimates", csv.to_str().unwrap(), "--skip-vsd", "--out", out.to_str().unwrap()];
    let cwd = dir.path().canonicalize().unwrap();
    for (flag, name) in
        [("--targets", "test_targets_bop19.json"), ("--detection-images", "test_targets_bop24.json")]
    {
        let ran = eval_in(&cwd, &[&base[..], &[flag, name]].concat());
        assert_eq!(ran.code, Some(3), "{flag}: {}", ran.stderr);
        let says = format!(
            "{name}: {flag} names no such file (a relative path is read from the working folder, {})",
            cwd.display()
        );
        assert!(ran.stderr.contains(&says), "{flag}: {}", ran.stderr);
        let suggested = format!("did you mean {}?", root.join(name).display());
        assert!(ran.stderr.contains(&suggested), "{flag}: {}", ran.stderr);
    }
    let ran = eval_in(&cwd, &["--estimates", "missing.csv", "--skip-vsd", "--out", out.to_str().unwrap()]);
    assert_eq!(ran.code, Some(3), "{}", ran.stderr);
    assert!(ran.stderr.contains("missing.csv: --estimates names no such file"), "{}", ran.stderr);
    assert!(!ran.stderr.contains("did you mean"), "{}", ran.stderr);
}
