//! The ground truth of a synthetic dataset, submitted as pose estimates, scores 100 % on every metric.

use dprost::bop::Dataset;
use dprost::evaluation::{evaluate, Estimate, EvalOptions, TargetSelection};
use dprost::geometry::Intrinsics;
use dprost::synth::objects::ObjectSet;
use dprost::synth::{generate, SynthConfig};

/// A small dataset: 160 × 120 with LM intrinsics scaled by 1/4.
fn small_config() -> SynthConfig {
    let k = dprost::synth::LM_INTRINSICS;
    SynthConfig {
        width: 160,
        height: 120,
        k: Intrinsics { fx: k.fx / 4.0, fy: k.fy / 4.0, cx: k.cx / 4.0, cy: k.cy / 4.0 },
        train_per_object: 1,
        test_per_object: 3,
        pbr_images: 1,
        pbr_per_scene: 1,
        seed: 5,
        ..SynthConfig::default()
    }
}

/// Every number under a metric key of a report section, with its path.
fn metric_leaves(value: &serde_json::Value, path: &str, out: &mut Vec<(String, f64)>) {
    match value {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                metric_leaves(v, &format!("{path}.{k}"), out);
            }
        }
        serde_json::Value::Number(n) => out.push((path.to_string(), n.as_f64().unwrap_or(f64::NAN))),
        _ => {}
    }
}

#[test]
fn ground_truth_as_estimates_scores_100_percent_everywhere() {
    let tmp = tempfile::tempdir().expect("tempdir");
    generate(tmp.path(), &ObjectSet::builtin(), &small_config()).expect("generate");
    let dataset = Dataset::open(tmp.path()).expect("open");
    for split in ["test", "train"] {
        let estimates: Vec<Estimate> = dataset
            .split(split)
            .and_then(|s| s.instances())
            .expect("instances")
            .iter()
            .map(|i| Estimate {
                scene_id: i.scene_id,
                im_id: i.im_id,
                obj_id: i.obj_id,
                score: 1.0,
                pose: i.pose,
                time: -1.0,
            })
            .collect();
        let opts = EvalOptions { targets: TargetSelection::All, ..EvalOptions::default() };
        let report = evaluate(&dataset, split, &estimates, &opts).expect("evaluate");
        assert_eq!(report.objects.len(), 4, "{split}: every object is scored");
        let json = serde_json::to_value(&report).expect("json");
        let mut leaves = Vec::new();
        for key in ["mean", "pooled"] {
            metric_leaves(&json[key], key, &mut leaves);
        }
        for (id, object) in json["objects"].as_object().expect("objects") {
            for metric in ["add(-s)", "add-s", "add", "proj2d", "re_te", "auc_add(-s)", "auc_add-s"] {
                metric_leaves(&object[metric], &format!("objects.{id}.{metric}"), &mut leaves);
            }
            assert_eq!(object["instances"], object["estimated"], "{split}: object {id} fully estimated");
        }
        assert!(leaves.len() > 40, "{split}: found {} metric values", leaves.len());
        for (path, value) in &leaves {
            assert!((value - 100.0).abs() < 1e-9, "{split}: {path} = {value}, expected 100");
        }
    }
}
