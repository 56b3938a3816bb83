//! `evaluate` on bop_tiny: every recall and AUC of golden.json, the report files, its recall curves, the
//! comparison of several methods, and the CLI.

use crate::support;

use dprost::bop::Dataset;
use dprost::evaluation::{
    check_inputs_kept, evaluate, mean_curves, read_results_csv, render_curves, report_curves, select_targets,
    write_results_csv, Comparison, CurveAxis, Estimate, EvalOptions, Method, PanelAxis, Report, Scores,
    TargetSelection, UnmatchedEstimates, COMPARISON_FILES, REPORT_FILES,
};
use dprost::inference::oracle::{OracleConfig, OracleRefiner};
use dprost::workflow::eval_estimates::{evaluate_estimates, EstimatesConfig, EstimatesOutput};
use dprost::workflow::eval_run::evaluate_refiner;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn golden() -> Value {
    let text = std::fs::read_to_string(support::fixture("bop_tiny").join("golden.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn tiny_report(opts: &EvalOptions) -> Report {
    let root = support::fixture("bop_tiny");
    let ds = Dataset::open(&root).unwrap();
    let est = read_results_csv(&root.join("estimates").join("est_4deg_8mm.csv")).unwrap();
    evaluate(&ds, "test", &est, opts).unwrap()
}

/// Golden fractions × 100 against our percentages; AUCs to rounding of the summation order only.
fn check(ours: &Scores, g: &Value, what: &str) {
    let pairs = [
        (ours.add_s_or_add.d002, "recall_ad_0.02d"),
        (ours.add_s_or_add.d005, "recall_ad_0.05d"),
        (ours.add_s_or_add.d01, "recall_ad_0.1d"),
        (ours.add_s.d002, "recall_adi_all_0.02d"),
        (ours.add_s.d005, "recall_adi_all_0.05d"),
        (ours.add_s.d01, "recall_adi_all_0.1d"),
        (ours.add.d002, "recall_add_all_0.02d"),
        (ours.add.d005, "recall_add_all_0.05d"),
        (ours.add.d01, "recall_add_all_0.1d"),
        (ours.proj2d.px2, "recall_proj_2px"),
        (ours.proj2d.px5, "recall_proj_5px"),
        (ours.proj2d.px10, "recall_proj_10px"),
        (ours.re_te.deg5_cm5, "recall_re5deg_te50mm"),
        (ours.re_te.deg2_cm2, "recall_re2deg_te20mm"),
        (ours.auc_add_s_or_add, "auc_ad_0.1m"),
        (ours.auc_add_s, "auc_adi_0.1m"),
    ];
    for (value, key) in pairs {
        let expected = 100.0 * g[key].as_f64().unwrap_or_else(|| panic!("golden {what} {key}"));
        assert!((value - expected).abs() <= 1e-9, "{what} {key}: ours {value}, golden {expected}");
    }
}

#[test]
fn recalls_and_aucs_match_golden() {
    let report = tiny_report(&EvalOptions::default());
    let g = golden();
    let g = &g["estimates"]["est_4deg_8mm.csv"];
    assert_eq!(report.symmetric_objects, vec![2]);
    assert_eq!(report.symmetric_source, "models_info.json symmetries");
    assert_eq!((report.estimates, report.unmatched_estimates), (7, 0));
    for (id, obj) in &report.objects {
        let go = &g["per_object"][id.to_string()];
        assert_eq!(obj.instances as u64, go["n_gt"].as_u64().unwrap());
        assert_eq!(obj.estimated as u64, go["n_est"].as_u64().unwrap());
        assert_eq!(obj.symmetric, *id == 2);
        check(&obj.scores, go, &format!("object {id}"));
    }
    assert_eq!(report.objects.len(), 2);
    check(&report.mean, &g["mean_over_objects"], "mean");
    check(&report.pooled, &g["pooled_over_instances"], "pooled");
    // Per instance: the missing one is (image 0, gt 1), and ad follows the symmetry.
    assert_eq!(report.instances.len(), 8);
    for rec in g["per_estimate"].as_array().unwrap() {
        let inst = report
            .instances
            .iter()
            .find(|i| {
                i.im_id as u64 == rec["im_id"].as_u64().unwrap()
                    && i.gt_id as u64 == rec["gt_id"].as_u64().unwrap()
            })
            .unwrap();
        if rec["missing"].as_bool().unwrap() {
            assert!(inst.errors.is_none() && inst.ad.is_none() && inst.score.is_none());
        } else {
            let ad = rec["ad"].as_f64().unwrap();
            assert!((inst.ad.unwrap() - ad).abs() <= 1e-4 * ad);
            assert_eq!(inst.score, rec["score"].as_f64());
        }
    }
}

#[test]
fn symmetric_override_targets_all_and_object_filter() {
    // No symmetric object: ADD(-S) becomes ADD everywhere, which golden also gives (recall_add_all).
    let report = tiny_report(&EvalOptions { symmetric: Some(vec![]), ..EvalOptions::default() });
    assert!(report.symmetric_objects.is_empty());
    assert_eq!(report.symmetric_source, "--symmetric");
    let g = golden();
    let pooled = &g["estimates"]["est_4deg_8mm.csv"]["pooled_over_instances"];
    assert_eq!(report.pooled.add_s_or_add.d01, 100.0 * pooled["recall_add_all_0.1d"].as_f64().unwrap());
    // Every GT instance equals the target list here (one instance per object and image).
    let all = tiny_report(&EvalOptions { targets: TargetSelection::All, ..EvalOptions::default() });
    assert_eq!(all.instances.len(), 8);
    assert_eq!(all.pooled, tiny_report(&EvalOptions::default()).pooled);
    let only1 = tiny_report(&EvalOptions { objects: Some(vec![1]), ..EvalOptions::default() });
    assert_eq!(only1.objects.keys().copied().collect::<Vec<_>>(), vec![1]);
    assert_eq!(only1.objects[&1], tiny_report(&EvalOptions::default()).objects[&1]);
}

#[test]
fn report_files_have_the_documented_schema() {
    let report = tiny_report(&EvalOptions::default());
    let dir = tempfile::tempdir().unwrap();
    report.write(dir.path()).unwrap();
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap()).unwrap();
    let o1 = &json["objects"]["1"];
    for key in ["instances", "estimated", "symmetric", "auc_add(-s)", "auc_add-s"] {
        assert!(!o1[key].is_null(), "objects.1.{key}");
    }
    assert_eq!(o1["add(-s)"]["0.1"].as_f64(), Some(75.0));
    assert_eq!(json["objects"]["2"]["add-s"]["0.1"].as_f64(), Some(50.0));
    assert_eq!(o1["proj2d"]["10"].as_f64(), Some(50.0));
    assert_eq!(o1["re_te"]["5deg_5cm"].as_f64(), Some(75.0));
    assert_eq!(json["mean"]["add(-s)"]["0.1"].as_f64(), Some(62.5));
    assert!(
        json["pooled"]["auc_add(-s)"].as_f64().is_some() && json["pooled"]["auc_add-s"].as_f64().is_some()
    );
    let back: Report = serde_json::from_value(json).unwrap();
    assert_eq!((back.instances.len(), back.objects.len(), back.symmetric_objects), (8, 2, vec![2]));
    assert_eq!(back.objects[&2].scores.proj2d, report.objects[&2].scores.proj2d);
    let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    assert!(md.contains("| 2* | 4 | 3 |"), "{md}");
    assert!(md.contains("![recall curves](recall.png)"), "{md}");
    let png = image::open(dir.path().join("recall.png")).expect("recall.png decodes");
    assert_eq!((png.width(), png.height()), (1300, 440));
    assert!(md.contains("from models_info.json symmetries: 2"), "{md}");
}

#[test]
fn cli_writes_the_report_and_prints_the_table() {
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["eval", "--dataset"])
        .arg(&root)
        .args(["--split", "test", "--estimates"])
        .arg(root.join("estimates").join("est_4deg_8mm.csv"))
        .args(["--symmetric", "2", "--vertices", "models_eval", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("| 1 | 4 | 4 | 0.0 | 0.0 | 75.0 |"), "{stdout}");
    assert!(stdout.contains("from --symmetric: 2"), "{stdout}");
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(json["vertices"], "models_eval");
    assert_eq!(json["mean"]["proj2d"]["10"].as_f64(), Some(50.0));
}

#[test]
fn the_report_is_the_same_on_any_number_of_threads() {
    let dir = tempfile::tempdir().unwrap();
    let root = support::fixture("bop_tiny");
    let csv = root.join("estimates/est_4deg_8mm.csv");
    let report = |threads: &str| {
        let out = dir.path().join(threads);
        let args: [&std::ffi::OsStr; 9] = [
            "--threads".as_ref(),
            threads.as_ref(),
            "eval".as_ref(),
            "--dataset".as_ref(),
            root.as_os_str(),
            "--estimates".as_ref(),
            csv.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ];
        let ran = support::dprost_in(None, &args);
        assert_eq!(ran.code, Some(0), "{}", ran.stderr);
        std::fs::read(out.join("report.json")).unwrap()
    };
    assert_eq!(report("1"), report("3"));
}

/// The recall (%) of golden's per-estimate errors under `threshold` (mm) for `obj`, missing ones failing.
fn golden_recall(g: &Value, obj: u64, key: &str, threshold: impl Fn(f64) -> f64) -> f64 {
    let diameter = |id: u64| if id == 1 { 134.4003941752571 } else { 70.0 };
    let rows: Vec<&Value> =
        g["per_estimate"].as_array().unwrap().iter().filter(|r| r["obj_id"] == obj).collect();
    let hits = rows.iter().filter(|r| r[key].as_f64().is_some_and(|e| e < threshold(diameter(obj)))).count();
    100.0 * hits as f64 / rows.len() as f64
}

#[test]
fn recall_curves_agree_with_the_table_and_the_bop_toolkit_errors() {
    let report = tiny_report(&EvalOptions::default());
    let g = golden();
    let g = &g["estimates"]["est_4deg_8mm.csv"];
    let panels = report_curves(&report);
    assert_eq!(panels.iter().map(|p| p.axis).collect::<Vec<_>>(), CurveAxis::ALL.map(PanelAxis::Recall));
    for panel in &panels {
        let labels: Vec<&str> = panel.curves.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(labels, ["obj 1", "obj 2*", "mean"]);
        assert_eq!(panel.curves.iter().map(|c| c.emphasis).collect::<Vec<_>>(), [false, false, true]);
        for curve in &panel.curves {
            assert_eq!(curve.points.len(), 101);
            assert_eq!(curve.points[0], (0.0, 0.0), "nothing is under a threshold of 0");
            assert!(curve.points.windows(2).all(|w| w[0].0 < w[1].0 && w[0].1 <= w[1].1), "{curve:?}");
        }
    }
    // At the table's thresholds the curves give the table's recalls, for each object and their mean.
    let at = |axis: usize, curve: usize, threshold: f64| {
        let points = &panels[axis].curves[curve].points;
        points.iter().find(|p| p.0 == threshold).unwrap_or_else(|| panic!("threshold {threshold}")).1
    };
    let table: Vec<&Scores> = vec![&report.objects[&1].scores, &report.objects[&2].scores, &report.mean];
    for (c, scores) in table.iter().enumerate() {
        let d = scores.add_s_or_add;
        assert_eq!([at(0, c, 0.02), at(0, c, 0.05), at(0, c, 0.1)], [d.d002, d.d005, d.d01]);
        let p = scores.proj2d;
        assert_eq!([at(2, c, 2.0), at(2, c, 5.0), at(2, c, 10.0)], [p.px2, p.px5, p.px10]);
    }
    // Everywhere, each object's curve is the recall of the BOP toolkit's errors (golden.json), which none
    // lies close enough to a threshold to round differently.
    for (c, obj) in [(0, 1), (1, 2)] {
        for i in 0..=100 {
            let (k, mm, px) = (i as f64 / 500.0, i as f64, i as f64 / 5.0);
            assert_eq!(
                panels[0].curves[c].points[i].1,
                golden_recall(g, obj, "ad", |d| k * d),
                "obj {obj} {k}d"
            );
            assert_eq!(
                panels[1].curves[c].points[i].1,
                golden_recall(g, obj, "ad", |_| mm),
                "obj {obj} {mm} mm"
            );
            assert_eq!(
                panels[2].curves[c].points[i].1,
                golden_recall(g, obj, "proj", |_| px),
                "obj {obj} {px} px"
            );
        }
    }
    // One report given to `mean_curves` gives its mean curve, under the label given.
    let stages = mean_curves(&[("stage 1".to_string(), &report)]);
    for (panel, mine) in stages.iter().zip(&panels) {
        assert_eq!(panel.curves.len(), 1);
        assert_eq!((panel.curves[0].label.as_str(), panel.curves[0].emphasis), ("stage 1", false));
        assert_eq!(panel.curves[0].points, mine.curves[2].points);
    }
    // The figure draws each object's colour and the mean in black.
    let img = render_curves("recall", &panels, 900, 400).expect("render");
    let count = |rgb: [u8; 3]| img.pixels().filter(|p| p.0 == rgb).count();
    assert!(count([31, 119, 180]) > 200 && count([214, 39, 40]) > 200, "both objects' curves drawn");
    assert!(count([0, 0, 0]) > 600, "the mean's thick line, the axes and the labels drawn");
}

/// Writes the GT pose of every target of bop_tiny as a results CSV (a perfect method) to `path`.
fn write_gt_estimates(path: &std::path::Path) {
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    let split = ds.split("test").unwrap();
    let (gts, _) = select_targets(&ds, &split, &TargetSelection::Default).unwrap();
    let est: Vec<Estimate> = gts
        .iter()
        .map(|g| Estimate {
            scene_id: g.scene_id,
            im_id: g.im_id,
            obj_id: g.obj_id,
            score: 1.0,
            pose: g.pose,
            time: 0.5,
        })
        .collect();
    write_results_csv(path, &est).unwrap();
}

#[test]
fn a_comparison_puts_each_methods_report_side_by_side() {
    let tiny = tiny_report(&EvalOptions::default());
    let dir = tempfile::tempdir().unwrap();
    let gt_csv = dir.path().join("gt_tiny-test.csv");
    write_gt_estimates(&gt_csv);
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    let perfect =
        evaluate(&ds, "test", &read_results_csv(&gt_csv).unwrap(), &EvalOptions::default()).unwrap();
    assert_eq!(perfect.mean.add_s_or_add.d01, 100.0);
    let method = |label: &str, report: &Report| Method { label: label.to_string(), report: report.clone() };
    let comparison = Comparison::new(vec![method("tiny", &tiny), method("gt", &perfect)]).unwrap();
    let md = comparison.to_markdown();
    // The mean row of each method is its own report's, the better value in bold.
    assert!(md.contains("| tiny | 7 | 0 | 0.0 | 0.0 | 62.5 | 75.0 |"), "{md}");
    assert!(md.contains("| gt | 8 | 0 | **100.0** | **100.0** | **100.0** |"), "{md}");
    // The pooled BOP19 average recalls: tiny's are the BOP toolkit's (bop19_ar.json); GT poses score 100.
    assert!(md.contains("## BOP19 average recall, pooled over instances"), "{md}");
    // With them the mean time per image of each file's `time` column (the toolkit's 0.191325 s for tiny).
    assert!(md.contains("| tiny | 52.5 | 26.2 | 61.2 | 70.0 | 0.191 s |"), "{md}");
    assert!(md.contains("| gt | **100.0** | **100.0** | **100.0** | **100.0** | 0.500 s |"), "{md}");
    // The 6D detection mAPs over test_targets_bop24.json's images 0–2: GT poses find every instance there
    // (their image 3 targets are left out), and tiny's row is its own report's mean.
    assert!(md.contains("## BOP'24 6D detection, mean over objects"), "{md}");
    assert!(md.contains("| gt | 6 | **100.0** | **100.0** | **100.0** | **100.0** |"), "{md}");
    let d = tiny.bop24.as_ref().unwrap();
    let row = format!("| tiny | {} | {:.1} | {:.1} |", d.estimates, d.mean.map, d.mean.map_mssd);
    assert!(d.mean.map < 100.0 && md.contains(&row), "{row}\n{md}");
    // Each object's ADD(-S)@0.1d: object 1 is 75 % for tiny (golden), 2 is symmetric.
    assert!(md.contains("| 1 | 75.0 | **100.0** |") && md.contains("| 2* | 50.0 | **100.0** |"), "{md}");
    let out = dir.path().join("cmp");
    comparison.write(&out).unwrap();
    for file in COMPARISON_FILES {
        assert!(out.join(file).is_file(), "{file}");
    }
    let json: Value = serde_json::from_slice(&std::fs::read(out.join("comparison.json")).unwrap()).unwrap();
    assert_eq!(json["methods"][0]["label"], "tiny");
    assert_eq!(json["methods"][1]["mean"]["proj2d"]["2"].as_f64(), Some(100.0));
    // A later comparison into the same folder removes the reports of the methods it does not have; a folder
    // holding a file of the user's stays, with that file.
    std::fs::write(out.join("gt").join("notes.txt"), "mine").unwrap();
    Comparison::new(vec![method("tiny", &tiny), method("perfect", &perfect)]).unwrap().write(&out).unwrap();
    assert_eq!(names(&out.join("gt")), ["notes.txt"]);
    Comparison::new(vec![method("tiny", &tiny), method("gt", &perfect)]).unwrap().write(&out).unwrap();
    Comparison::new(vec![method("tiny", &tiny), method("other", &perfect)]).unwrap().write(&out).unwrap();
    std::fs::remove_file(out.join("gt").join("notes.txt")).unwrap();
    std::fs::remove_dir(out.join("gt")).unwrap();
    assert_eq!(
        names(&out),
        ["comparison.json", "comparison.md", "comparison.png", "comparison_detection.png", "other", "tiny"],
        "perfect's folder went with the comparison after it, gt's reports with the last"
    );
    let single = dir.path().join("single");
    tiny.write(&single).unwrap();
    let read = |d: &std::path::Path| std::fs::read(d.join("report.json")).unwrap();
    assert_eq!(read(&out.join("tiny")), read(&single), "a method's folder holds its own report");
    // A single report into a comparison's folder removes the comparison and its methods' reports (a file of
    // the user's stays); a comparison into a single report's folder removes that report.
    std::fs::write(out.join("tiny").join("notes.txt"), "mine").unwrap();
    tiny.write(&out).unwrap();
    assert_eq!(names(&out), ["detection.png", "recall.png", "report.json", "report.md", "tiny"]);
    assert_eq!(names(&out.join("tiny")), ["notes.txt"]);
    std::fs::remove_dir_all(out.join("tiny")).unwrap();
    Comparison::new(vec![method("tiny", &tiny), method("gt", &perfect)]).unwrap().write(&out).unwrap();
    assert_eq!(
        names(&out),
        ["comparison.json", "comparison.md", "comparison.png", "comparison_detection.png", "gt", "tiny"]
    );
    // One method, the same label twice, or other targets are refused, naming --estimates.
    let refused = |methods: Vec<Method>| Comparison::new(methods).unwrap_err().to_string();
    assert!(refused(vec![method("tiny", &tiny)]).contains("two results files or more"));
    assert!(refused(vec![method("a", &tiny), method("a", &perfect)]).contains("both named 'a'"));
    for bad in ["", "..", "a/b", "comparison.md"] {
        let text = refused(vec![method(bad, &tiny), method("gt", &perfect)]);
        assert!(text.contains("cannot name a method's folder"), "{bad}: {text}");
    }
    let only1 = tiny_report(&EvalOptions { objects: Some(vec![1]), ..EvalOptions::default() });
    let other = refused(vec![method("tiny", &tiny), method("obj1", &only1)]);
    assert!(other.contains("--estimates") && other.contains("'obj1' was scored on other targets"), "{other}");
    let no_sym = tiny_report(&EvalOptions { symmetric: Some(vec![]), ..EvalOptions::default() });
    let other = refused(vec![method("tiny", &tiny), method("no-sym", &no_sym)]);
    assert!(other.contains("'no-sym' was scored on other targets or options"), "{other}");
}

#[test]
fn cli_compares_several_results_files() {
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let tiny_csv = root.join("estimates/est_4deg_8mm.csv");
    // Two runs' files of the same name are told apart by their folders.
    for run in ["run_a", "run_b"] {
        std::fs::create_dir(dir.path().join(run)).unwrap();
    }
    std::fs::copy(&tiny_csv, dir.path().join("run_a/dprost_tiny-test.csv")).unwrap();
    write_gt_estimates(&dir.path().join("run_b/dprost_tiny-test.csv"));
    let eval = |out: &str, estimates: &[std::path::PathBuf]| {
        let out = dir.path().join(out);
        let mut args: Vec<&std::ffi::OsStr> = vec!["eval".as_ref(), "--dataset".as_ref(), root.as_os_str()];
        args.push("--estimates".as_ref());
        args.extend(estimates.iter().map(|p| p.as_os_str()));
        args.extend(["--out".as_ref(), out.as_os_str()]);
        (support::dprost_in(None, &args), out)
    };
    let (ran, out) = eval(
        "cmp",
        &[dir.path().join("run_a/dprost_tiny-test.csv"), dir.path().join("run_b/dprost_tiny-test.csv")],
    );
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(ran.stdout.contains("| run_a-dprost_tiny-test | 7 | 0 |"), "{}", ran.stdout);
    for folder in ["run_a-dprost_tiny-test", "run_b-dprost_tiny-test"] {
        assert!(
            out.join(folder).join("report.md").is_file() && out.join(folder).join("recall.png").is_file()
        );
    }
    let png = image::open(out.join("comparison.png")).expect("comparison.png decodes");
    assert_eq!(png.width(), 1300);
    // NAME=FILE names a method; the same name twice is a bad command line (exit 2), and nothing is written.
    let named = |name: &str, file: &std::path::Path| {
        let mut text = std::ffi::OsString::from(format!("{name}="));
        text.push(file);
        std::path::PathBuf::from(text)
    };
    let (ran, out) =
        eval("named", &[named("ours", &tiny_csv), dir.path().join("run_b/dprost_tiny-test.csv")]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(out.join("ours/report.json").is_file() && out.join("dprost_tiny-test/report.json").is_file());
    let (ran, out) = eval("twice", &[named("x", &tiny_csv), named("x", &tiny_csv)]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("are the same file given twice"), "{}", ran.stderr);
    assert!(!out.exists(), "a refused comparison writes nothing");
    let (ran, out) =
        eval("same", &[named("x", &tiny_csv), named("x", &dir.path().join("run_b/dprost_tiny-test.csv"))]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("both named 'x'"), "{}", ran.stderr);
    assert!(!out.exists(), "a refused comparison writes nothing");
    // A file in the working folder takes that folder's name (not an empty one: "-dprost_tiny-test"), and
    // one file given twice is said to be that, not two files of one name.
    let in_run_a = |out: &str, files: &[&str]| {
        let mut args: Vec<&std::ffi::OsStr> = vec!["eval".as_ref(), "--dataset".as_ref(), root.as_os_str()];
        args.push("--estimates".as_ref());
        args.extend(files.iter().map(std::ffi::OsStr::new));
        args.extend(["--skip-vsd", "--out", out].map(std::ffi::OsStr::new));
        support::dprost_in(Some(&dir.path().join("run_a")), &args)
    };
    let ran = in_run_a("cmp", &["dprost_tiny-test.csv", "../run_b/dprost_tiny-test.csv"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert_eq!(names(&dir.path().join("run_a/cmp"))[..2], ["comparison.json", "comparison.md"]);
    for folder in ["run_a-dprost_tiny-test", "run_b-dprost_tiny-test"] {
        assert!(dir.path().join("run_a/cmp").join(folder).join("report.json").is_file(), "{folder}");
    }
    let ran = in_run_a("again", &["./dprost_tiny-test.csv", "dprost_tiny-test.csv"]);
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    let said = "'./dprost_tiny-test.csv' and 'dprost_tiny-test.csv' are the same file given twice";
    assert!(ran.stderr.contains(said) && !ran.stderr.contains("both named"), "{}", ran.stderr);
    assert!(!dir.path().join("run_a/again").exists());
}

/// The names in folder `d`, sorted.
fn names(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The files of a trained model's evaluation of bop_tiny.
const TRAINED: [&str; 9] = [
    "detection.png",
    "dprost_tiny-test.csv",
    "pictures",
    "recall.png",
    "report.json",
    "report.md",
    "stages.json",
    "stages.png",
    "stages_detection.png",
];

/// bop_tiny and the oracle refiner of its objects 1 and 2, the trained model of these tests.
fn tiny_oracle() -> (Dataset, OracleRefiner) {
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    let cfg = OracleConfig { crop_size: 16, ..OracleConfig::default() };
    let refiner = OracleRefiner::new(&ds, &ds.split("test").unwrap(), &[1, 2], cfg).unwrap();
    (ds, refiner)
}

/// A trained model's evaluation (the oracle refiner's, with a picture) into `out`, beside a file of the
/// user's; the names in `out` other than those of [`TRAINED`].
fn trained_evaluation(out: &Path) -> Vec<String> {
    let (ds, refiner) = tiny_oracle();
    evaluate_refiner(&refiner, &ds, &support::eval_run_config(1), out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let all = names(out);
    assert!(TRAINED.iter().all(|t| all.contains(&t.to_string())), "{all:?}");
    all.into_iter().filter(|n| !TRAINED.contains(&n.as_str())).collect()
}

#[test]
fn every_evaluation_into_a_folder_removes_an_earlier_ones_files_of_any_kind() {
    let tiny = tiny_report(&EvalOptions { skip_vsd: true, ..EvalOptions::default() });
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // A single report into a trained model's evaluation removes its CSV, per-stage files and pictures.
    assert_eq!(trained_evaluation(&out), ["notes.txt"]);
    tiny.write(&out).unwrap();
    assert_eq!(names(&out), ["detection.png", "notes.txt", "recall.png", "report.json", "report.md"]);
    // So does a comparison, which no longer refuses such a folder.
    assert_eq!(trained_evaluation(&out), ["notes.txt"], "nothing of the single report is left over");
    let method = |label: &str| Method { label: label.to_string(), report: tiny.clone() };
    Comparison::new(vec![method("a"), method("b")]).unwrap().write(&out).unwrap();
    let compared = [
        "a",
        "b",
        "comparison.json",
        "comparison.md",
        "comparison.png",
        "comparison_detection.png",
        "notes.txt",
    ];
    assert_eq!(names(&out), compared);
    // A trained model's evaluation removes the comparison; a file of the user's in a method's folder stays.
    std::fs::write(out.join("a").join("mine.txt"), "mine").unwrap();
    assert_eq!(trained_evaluation(&out), ["a", "notes.txt"]);
    assert_eq!(names(&out.join("a")), ["mine.txt"]);
    // The CLI: the run's CSV scored into its own folder would be removed with the evaluation, so that is
    // refused before anything is written (a bad command line, exit 2); another file's report replaces it all.
    std::fs::remove_dir_all(out.join("a")).unwrap();
    let root = support::fixture("bop_tiny");
    let eval = |csv: &Path| {
        let args = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", csv.to_str().unwrap()];
        support::dprost(&[&args[..], &["--skip-vsd", "--out", out.to_str().unwrap()]].concat())
    };
    let own = eval(&out.join("dprost_tiny-test.csv"));
    assert_eq!(own.code, Some(2), "{}", own.stderr);
    assert!(own.stderr.contains("--out") && own.stderr.contains("dprost_tiny-test.csv"), "{}", own.stderr);
    assert!(own.stderr.contains("another folder"), "{}", own.stderr);
    assert!(out.join("stages.json").is_file() && out.join("pictures").is_dir(), "nothing removed");
    let other = eval(&root.join("estimates").join("est_4deg_8mm.csv"));
    assert_eq!(other.code, Some(0), "{}", other.stderr);
    assert_eq!(names(&out), ["detection.png", "notes.txt", "recall.png", "report.json", "report.md"]);
}

/// The state in which a trained model's evaluation (the oracle refiner's, with a picture, named
/// `dataset_name`) leaves `out` when cut off while it moves its files in: its list written, its results CSV
/// moved in, the rest still in the staging folder.
fn cut_off_trained_evaluation(out: &Path, dataset_name: &str) {
    let (ds, refiner) = tiny_oracle();
    let staged = tempfile::tempdir().unwrap();
    let mut run = support::eval_run_config(1);
    run.report.dataset_name = dataset_name.to_string();
    evaluate_refiner(&refiner, &ds, &run, staged.path()).unwrap();
    let csv = format!("dprost_{dataset_name}-test.csv");
    let files: Vec<String> = TRAINED.iter().map(|f| f.replace("dprost_tiny-test.csv", &csv)).collect();
    std::fs::write(out.join("unfinished.json"), serde_json::json!({ "files": files }).to_string()).unwrap();
    std::fs::rename(staged.path().join(&csv), out.join(&csv)).unwrap();
    std::fs::rename(staged.path(), out.join(".dprost-staging")).unwrap();
}

#[test]
fn the_files_of_an_evaluation_cut_off_are_removed_by_the_next_from_the_list_it_wrote_first() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    cut_off_trained_evaluation(&out, "tiny");
    let left = [".dprost-staging", "dprost_tiny-test.csv", "notes.txt", "unfinished.json"];
    assert_eq!(names(&out), left);
    // Its CSV, which the next evaluation would remove, is refused as an input into the folder, as is one in
    // its staging folder.
    for csv in [out.join("dprost_tiny-test.csv"), out.join(".dprost-staging/report.json")] {
        let err = support::error_of(check_inputs_kept(&out, &[csv]).unwrap_err(), "config");
        assert!(err.contains("--out") && err.contains("another folder"), "{err}");
    }
    // A single report removes the CSV, the staging folder and the list.
    let tiny = tiny_report(&EvalOptions { skip_vsd: true, ..EvalOptions::default() });
    tiny.write(&out).unwrap();
    assert_eq!(names(&out), ["detection.png", "notes.txt", "recall.png", "report.json", "report.md"]);
    // So does a trained model's evaluation whose CSV has another name: only its own files are left.
    cut_off_trained_evaluation(&out, "other");
    assert!(out.join("dprost_other-test.csv").is_file() && out.join("unfinished.json").is_file());
    assert_eq!(trained_evaluation(&out), ["notes.txt"], "neither the earlier CSV nor the list is left");
}

/// Runs `dprost eval` with `args` into `out` (after them).
fn eval_into(args: &[&str], out: &Path) -> support::Ran {
    support::dprost(&[args, &["--out", out.to_str().unwrap()]].concat())
}

#[test]
fn a_file_where_an_evaluation_writes_a_folder_is_refused_before_any_work_naming_it() {
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let no_run = dir.path().join("no-run");
    let run = ["eval", "--dataset", root.to_str().unwrap(), "--run", no_run.to_str().unwrap(), "--gt-boxes"];
    let expect_refused = |ran: support::Ran, at: &Path, says: &str| {
        assert_eq!(ran.code, Some(3), "{}", ran.stderr);
        let named = format!("{}: {says}", at.display());
        assert!(ran.stderr.contains(&named) && ran.stderr.contains("choose another --out"), "{}", ran.stderr);
        assert!(!ran.stderr.contains("no-run") && !ran.stderr.contains("missing.csv"), "before any work");
    };
    // OUT/pictures a file: eval --run writes its pictures folder there.
    std::fs::write(out.join("pictures"), "mine").unwrap();
    let says = "is a file, where the evaluation expects a folder (the evaluation's pictures)";
    expect_refused(eval_into(&run, &out), &out.join("pictures"), says);
    std::fs::remove_file(out.join("pictures")).unwrap();
    // A folder where it writes a file.
    std::fs::create_dir(out.join("stages.json")).unwrap();
    expect_refused(
        eval_into(&run, &out),
        &out.join("stages.json"),
        "is a folder where the evaluation writes",
    );
    std::fs::remove_dir(out.join("stages.json")).unwrap();
    // A comparison's method folder that is a file.
    std::fs::write(out.join("b"), "mine").unwrap();
    let missing = dir.path().join("missing.csv");
    let (a, b) = (format!("a={}", missing.display()), format!("b={}", missing.display()));
    let compare = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", &a, &b];
    expect_refused(
        eval_into(&compare, &out),
        &out.join("b"),
        "is a file, where the evaluation expects a folder",
    );
    assert_eq!(names(&out), ["b"], "nothing written");
}

#[test]
fn a_folder_in_out_that_cannot_be_written_is_refused_before_any_work_naming_it() {
    use std::os::unix::fs::PermissionsExt;
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // Pictures of an earlier evaluation whose images folder cannot be written: they could not be removed.
    let images = out.join("pictures/images");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::write(out.join("pictures/index.md"), "# dprost pictures\n").unwrap();
    std::fs::set_permissions(&images, std::fs::Permissions::from_mode(0o555)).unwrap();
    let privileged = std::fs::write(images.join("probe"), "").is_ok();
    if privileged {
        std::fs::remove_file(images.join("probe")).unwrap();
    }
    let no_run = dir.path().join("no-run");
    let (root_s, out_s) = (root.to_str().unwrap(), out.to_str().unwrap());
    let run = ["eval", "--dataset", root_s, "--run", no_run.to_str().unwrap(), "--gt-boxes", "--out", out_s];
    let missing = dir.path().join("missing.csv");
    let estimates = ["eval", "--dataset", root_s, "--estimates", missing.to_str().unwrap(), "--out", out_s];
    for args in [&run[..], &estimates[..]] {
        let Some(ran) = dprost_bound_by_permissions(privileged, args) else { return };
        assert_eq!(ran.code, Some(3), "{}", ran.stderr);
        let named = format!("{}: cannot be written", images.display());
        assert!(
            ran.stderr.contains(&named) && ran.stderr.contains("this process can write into"),
            "{}",
            ran.stderr
        );
        assert!(!ran.stderr.contains("no-run") && !ran.stderr.contains("missing.csv"), "{}", ran.stderr);
    }
    std::fs::set_permissions(&images, std::fs::Permissions::from_mode(0o755)).unwrap();
    let ran = dprost_bound_by_permissions(privileged, &estimates).unwrap();
    assert_eq!(ran.code, Some(3), "{}", ran.stderr);
    assert!(ran.stderr.contains("missing.csv"), "once writable, as far as the input: {}", ran.stderr);
}

#[test]
fn output_problems_are_refused_before_any_work_naming_the_flag_and_leaving_no_folder() {
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let csv = root.join("estimates/est_4deg_8mm.csv");
    let missing = dir.path().join("missing.csv");
    let file = dir.path().join("a-file");
    std::fs::write(&file, "mine").unwrap();
    let eval = |extra: &[&str], out: &Path| {
        let args =
            ["eval", "--dataset", root.to_str().unwrap(), "--skip-vsd", "--out", out.to_str().unwrap()];
        support::dprost(&[&args[..], extra].concat())
    };
    let refused = |extra: &[&str], out: &Path, flag: &str, says: &str| {
        let ran = eval(extra, out);
        assert_eq!(ran.code, Some(2), "{extra:?}: {}", ran.stderr);
        assert!(ran.stderr.contains(flag) && ran.stderr.contains(says), "{extra:?}: {}", ran.stderr);
    };
    // --out a file, or below one: refused before the (missing) estimates are read.
    let estimates = ["--estimates", missing.to_str().unwrap()];
    refused(&estimates, &file, "--out", "is a file, not a folder");
    refused(&estimates, &file.join("sub"), "--out", "lies in the file");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine");
    // A folder that can be made is not left behind by a failure that comes after the check.
    let fresh = dir.path().join("new/out");
    assert_eq!(eval(&estimates, &fresh).code, Some(3));
    assert!(!dir.path().join("new").exists(), "the check's folder is removed again");
    // Two methods of the same name, or one that cannot name a folder, before any file is read.
    let named = |name: &str, file: &Path| format!("{name}={}", file.display());
    let (x1, x2) = (named("x", &csv), named("x", &missing));
    refused(&["--estimates", &x1, &x2], &fresh, "--estimates", "both named 'x'");
    let (dots, other) = (named("..", &missing), named("y", &csv));
    refused(&["--estimates", &dots, &other], &fresh, "--estimates", "cannot name a method's folder");
    // eval --run: --dataset-name must be a plain name, checked before the (missing) run is opened.
    let run = dir.path().join("no-run");
    let model = ["--run", run.to_str().unwrap(), "--gt-boxes"];
    for bad in ["../../escape", "", ".", "..", "a/b"] {
        refused(&[&model[..], &["--dataset-name", bad]].concat(), &fresh, "--dataset-name", "cannot name");
    }
    refused(&model, &file, "--out", "is a file, not a folder");
    assert!(!dir.path().join("new").exists(), "no refused evaluation leaves a folder");
    let ran = eval(&[&model[..], &["--dataset-name", "tiny"]].concat(), &fresh);
    assert_eq!(ran.code, Some(3), "a good name gets as far as the run: {}", ran.stderr);
}

/// Runs the `dprost` binary with `args` as a process that folder permissions bind: where this test runs with
/// the privilege to write whatever the permissions say (as root does), through `setpriv` without that
/// privilege (`CAP_DAC_OVERRIDE`); `None`, saying why, where that cannot be done.
fn dprost_bound_by_permissions(privileged: bool, args: &[&str]) -> Option<support::Ran> {
    let bin = env!("CARGO_BIN_EXE_dprost");
    let mut cmd = if privileged {
        let drop = ["--bounding-set", "-dac_override", "--"];
        let works = std::process::Command::new("setpriv").args(drop).arg("true").status();
        if !works.is_ok_and(|s| s.success()) {
            eprintln!("skipped: this test may write into a read-only folder and cannot drop that privilege");
            return None;
        }
        let mut cmd = std::process::Command::new("setpriv");
        cmd.args(drop).arg(bin);
        cmd
    } else {
        std::process::Command::new(bin)
    };
    Some(support::run_command(cmd.args(args)))
}

#[test]
fn an_out_folder_that_cannot_be_written_is_refused_before_any_work_naming_the_flag() {
    use std::os::unix::fs::PermissionsExt;
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("read-only");
    std::fs::create_dir(&out).unwrap();
    std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o555)).unwrap();
    let privileged = std::fs::write(out.join("probe"), "").is_ok();
    if privileged {
        std::fs::remove_file(out.join("probe")).unwrap();
    }
    let missing = dir.path().join("missing.csv");
    let no_run = dir.path().join("no-run");
    let (root_s, out_s) = (root.to_str().unwrap(), out.to_str().unwrap());
    let estimates = ["eval", "--dataset", root_s, "--estimates", missing.to_str().unwrap(), "--out", out_s];
    let run = ["eval", "--dataset", root_s, "--run", no_run.to_str().unwrap(), "--gt-boxes", "--out", out_s];
    // Refused before the (missing) estimates or run are read, with the exit code of a write that fails.
    for (args, input) in [(&estimates[..], "missing.csv"), (&run[..], "no-run")] {
        let Some(ran) = dprost_bound_by_permissions(privileged, args) else { return };
        assert_eq!(ran.code, Some(3), "{}", ran.stderr);
        let named = format!("{out_s}: cannot be written");
        assert!(ran.stderr.contains(&named) && ran.stderr.contains("--out needs a folder"), "{}", ran.stderr);
        assert!(!ran.stderr.contains(input), "before any work: {}", ran.stderr);
    }
    assert_eq!(names(&out), Vec::<String>::new(), "no probe is left behind");
    // Once writable, the same command gets as far as its input.
    std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o755)).unwrap();
    let ran = dprost_bound_by_permissions(privileged, &estimates).unwrap();
    assert_eq!(ran.code, Some(3), "{}", ran.stderr);
    assert!(ran.stderr.contains("missing.csv") && !ran.stderr.contains("--out"), "{}", ran.stderr);
    assert_eq!(names(&out), Vec::<String>::new());
}

#[test]
fn estimates_no_target_takes_are_counted_by_why_in_the_report_and_on_stderr() {
    let root = support::fixture("bop_tiny");
    let ds = Dataset::open(&root).unwrap();
    let mixed = root.join("estimates/est_ar_mixed.csv");
    let report = evaluate(&ds, "test", &read_results_csv(&mixed).unwrap(), &EvalOptions::default()).unwrap();
    // Its 9 extra estimates are the lower-scored of images' objects whose one target took the best.
    let beyond = UnmatchedEstimates { beyond_instance_count: 9, ..UnmatchedEstimates::default() };
    assert_eq!((report.estimates, report.unmatched_estimates, report.unmatched), (16, 9, beyond));
    let md = report.to_markdown();
    assert!(md.contains("16 given, 9 not scored: 9 beyond their target's instance count"), "{md}");
    assert!(!md.contains("matched no target"), "{md}");
    // An exact duplicate is beyond the instance count too; an object without a target there (object 2,
    // with --objects 1) and an image or scene the split lacks are each counted as such.
    let text = std::fs::read_to_string(&mixed).unwrap();
    let first = text.lines().nth(1).unwrap().to_string();
    let elsewhere: Vec<String> = [(2, 99), (7, 0)]
        .iter()
        .map(|(scene, im)| {
            let rest: Vec<&str> = first.split(',').skip(2).collect();
            format!("{scene},{im},{}", rest.join(","))
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("more.csv");
    std::fs::write(&csv, format!("{text}{first}\n{}\n", elsewhere.join("\n"))).unwrap();
    let estimates = read_results_csv(&csv).unwrap();
    let all = evaluate(&ds, "test", &estimates, &EvalOptions::default()).unwrap();
    let expected = UnmatchedEstimates { beyond_instance_count: 10, no_target: 0, not_in_split: 2 };
    assert_eq!((all.unmatched_estimates, all.unmatched), (12, expected));
    let only1 = EvalOptions { objects: Some(vec![1]), ..EvalOptions::default() };
    let one = evaluate(&ds, "test", &estimates, &only1).unwrap();
    let expected = UnmatchedEstimates { beyond_instance_count: 5, no_target: 9, not_in_split: 2 };
    assert_eq!((one.unmatched_estimates, one.unmatched), (16, expected));
    let md = one.to_markdown();
    assert!(
        md.contains("9 for an object or image with no target, 2 for scenes or images the split lacks"),
        "{md}"
    );
    one.write(&dir.path().join("one")).unwrap();
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("one/report.json")).unwrap()).unwrap();
    assert_eq!(json["unmatched_estimates"], 16);
    assert_eq!(json["unmatched"]["no_target"], 9);
    // On stderr: a file none of whose estimates names a target says why.
    let lost = dir.path().join("lost.csv");
    std::fs::write(&lost, format!("{}\n{}\n", text.lines().next().unwrap(), elsewhere[1])).unwrap();
    let out = dir.path().join("lost");
    let args = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", lost.to_str().unwrap()];
    let ran = support::dprost(&[&args[..], &["--skip-vsd", "--out", out.to_str().unwrap()]].concat());
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(
        ran.stderr.contains("1 for scenes or images the split lacks; every target counts as missed"),
        "{}",
        ran.stderr
    );
}

/// The rows of results CSV `text` with the translation of every row that `metres` picks (by its place among
/// the rows, from 0) divided by 1000.
fn t_in_metres(text: &str, metres: impl Fn(usize) -> bool) -> String {
    let mut lines = text.lines();
    let mut out = format!("{}\n", lines.next().unwrap());
    for (i, line) in lines.enumerate() {
        let mut f: Vec<String> = line.split(',').map(str::to_string).collect();
        if metres(i) {
            let t: Vec<String> =
                f[5].split(' ').map(|v| (v.parse::<f64>().unwrap() / 1000.0).to_string()).collect();
            f[5] = t.join(" ");
        }
        out.push_str(&f.join(","));
        out.push('\n');
    }
    out
}

#[test]
fn a_results_file_whose_t_is_in_metres_is_warned_of_naming_it() {
    let root = support::fixture("bop_tiny");
    let ds = Dataset::open(&root).unwrap();
    let opts = EvalOptions { skip_vsd: true, ..EvalOptions::default() };
    let scale = |path: &Path| {
        let report = evaluate(&ds, "test", &read_results_csv(path).unwrap(), &opts).unwrap();
        report.translation_scale.expect("scored estimates")
    };
    // The fixture's files are in mm, however far off some of their estimates are.
    for file in ["est_4deg_8mm.csv", "est_ar_mixed.csv", "est_detection.csv", "est_detection_ties.csv"] {
        let s = scale(&root.join("estimates").join(file));
        assert_eq!(s.metres_warning(), None, "{file}: {s:?}");
    }
    let dir = tempfile::tempdir().unwrap();
    let mixed = std::fs::read_to_string(root.join("estimates/est_ar_mixed.csv")).unwrap();
    let few = dir.path().join("few.csv");
    std::fs::write(&few, t_in_metres(&mixed, |i| i == 0 || i == 5)).unwrap();
    assert_eq!(scale(&few).metres_warning(), None, "two estimates in metres of seven scored do not warn");
    let metres = dir.path().join("metres.csv");
    std::fs::write(&metres, t_in_metres(&mixed, |_| true)).unwrap();
    let warning = scale(&metres).metres_warning().expect("a file in metres is warned of");
    assert!(warning.contains("the t column looks like metres: BOP's is in mm"), "{warning}");
    // The command names the file; it says nothing of a file in mm.
    let eval = |csv: &Path, out: &str| {
        let out = dir.path().join(out);
        let args = ["eval", "--dataset", root.to_str().unwrap(), "--estimates", csv.to_str().unwrap()];
        support::dprost(&[&args[..], &["--skip-vsd", "--out", out.to_str().unwrap()]].concat())
    };
    let ran = eval(&metres, "metres");
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let said = format!("{}: the t column looks like metres", metres.display());
    assert!(ran.stderr.contains(&said), "{}", ran.stderr);
    let ran = eval(&root.join("estimates/est_ar_mixed.csv"), "mm");
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(!ran.stderr.contains("metres"), "{}", ran.stderr);
}

#[test]
fn poses_that_are_not_finite_stop_a_trained_models_evaluation_before_any_file_is_written() {
    let ds = Dataset::open(&support::fixture("bop_tiny")).unwrap();
    let cfg = OracleConfig { crop_size: 16, translation: f64::INFINITY, ..OracleConfig::default() };
    let refiner = OracleRefiner::new(&ds, &ds.split("test").unwrap(), &[1, 2], cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let err = evaluate_refiner(&refiner, &ds, &support::eval_run_config(1), &out).unwrap_err();
    let msg = support::error_of(err, "non_finite");
    assert!(
        msg.starts_with("stage 1 pose: ") && msg.contains(" estimates are not finite (the first: scene 2"),
        "{msg}"
    );
    assert!(msg.contains("nothing is written"), "{msg}");
    assert!(!out.exists() || names(&out).is_empty(), "{:?}", names(&out));
}

#[test]
fn an_evaluation_cut_off_by_ctrl_c_leaves_the_earlier_one_whole_and_the_next_succeeds() {
    use std::process::{Command, Stdio};
    let dir = tempfile::tempdir().unwrap();
    let run = support::tiny_run(dir.path());
    let out = dir.path().join("eval");
    let root = support::fixture("bop_tiny");
    let args = |images: &Path| -> Vec<std::ffi::OsString> {
        let run =
            ["--run".as_ref(), run.as_os_str(), "--slot".as_ref(), "last".as_ref(), "--gt-boxes".as_ref()];
        let rest =
            ["--skip-vsd".as_ref(), "--pictures".as_ref(), "1".as_ref(), "--out".as_ref(), out.as_os_str()];
        let head = ["eval".as_ref(), "--dataset".as_ref(), root.as_os_str(), "--detection-images".as_ref()];
        head.into_iter().chain([images.as_os_str()]).chain(run).chain(rest).map(Into::into).collect()
    };
    let images = root.join("test_targets_bop24.json");
    let first = support::run_command(Command::new(env!("CARGO_BIN_EXE_dprost")).args(args(&images)));
    assert_eq!(first.code, Some(0), "{}", first.stderr);
    let kept = ["dprost_bop_tiny-test.csv", "report.md", "report.json", "stages.json", "pictures/index.md"];
    let read = || -> Vec<Vec<u8>> { kept.iter().map(|f| std::fs::read(out.join(f)).unwrap()).collect() };
    let before = (read(), names(&out));
    let poses = support::csv_poses(&out.join(kept[0]));
    // A pipe that nobody writes as the 6D detection task's images holds the next evaluation at scoring, once
    // it has written its results CSV, until the signal comes.
    let fifo = dir.path().join("images.json");
    assert!(Command::new("mkfifo").arg(&fifo).status().expect("mkfifo").success());
    let child = Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(args(&fifo))
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn dprost");
    let staged = out.join(".dprost-staging/dprost_bop_tiny-test.csv");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    while !staged.is_file() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(staged.is_file(), "the evaluation writes into its staging folder");
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let done = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("an earlier evaluation's files there are left as they were"), "{stderr}");
    assert_eq!(read(), before.0, "the earlier evaluation's files are byte for byte as they were");
    let mut with_staging = before.1.clone();
    with_staging.insert(0, ".dprost-staging".to_string());
    assert_eq!(names(&out), with_staging, "nothing of the earlier evaluation is gone");
    // The next evaluation removes the staging folder left behind and replaces the earlier one.
    let next = support::run_command(Command::new(env!("CARGO_BIN_EXE_dprost")).args(args(&images)));
    assert_eq!(next.code, Some(0), "{}", next.stderr);
    assert_eq!(names(&out), before.1);
    assert_eq!(support::csv_poses(&out.join(kept[0])), poses, "the same poses again");
    assert!(!out.join("unfinished.json").exists());
}

#[test]
fn the_estimates_workflow_writes_one_report_or_a_comparison_and_refuses_no_input_before_any_work() {
    let root = support::fixture("bop_tiny");
    let dir = tempfile::tempdir().unwrap();
    let config = |estimates: Vec<PathBuf>, out: &str| EstimatesConfig {
        dataset: root.clone(),
        split: "test".into(),
        estimates,
        eval: EvalOptions::default(),
        out: dir.path().join(out),
    };
    let tiny = root.join("estimates").join("est_4deg_8mm.csv");
    let one = config(vec![tiny.clone()], "one");
    let output = evaluate_estimates(&one).unwrap();
    let EstimatesOutput::Report(report) = &output else { panic!("one file gives a report: {output:?}") };
    assert_eq!(report.mean, tiny_report(&EvalOptions::default()).mean);
    assert_eq!(output.to_markdown(), report.to_markdown());
    assert_eq!(names(&one.out), {
        let mut n: Vec<String> = REPORT_FILES.map(String::from).into();
        n.sort();
        n
    });

    let gt = dir.path().join("gt_tiny-test.csv");
    write_gt_estimates(&gt);
    let two = config(vec![tiny, PathBuf::from(format!("perfect={}", gt.display()))], "two");
    let output = evaluate_estimates(&two).unwrap();
    let EstimatesOutput::Comparison(comparison) = &output else { panic!("two files compare: {output:?}") };
    let labels: Vec<&str> = comparison.methods().iter().map(|m| m.label.as_str()).collect();
    assert_eq!(labels, ["est_4deg_8mm", "perfect"]);
    assert_eq!(comparison.methods()[1].report.mean.add_s_or_add.d01, 100.0);
    for file in COMPARISON_FILES {
        assert!(two.out.join(file).is_file(), "{file}");
    }
    for label in labels {
        assert!(two.out.join(label).join(REPORT_FILES[0]).is_file(), "{label}'s report");
    }

    let none = config(Vec::new(), "none");
    let msg = support::error_of(evaluate_estimates(&none).unwrap_err(), "config");
    assert!(msg.starts_with("--estimates: dprost eval needs an input"), "{msg}");
    assert!(!none.out.exists(), "nothing written");
}
