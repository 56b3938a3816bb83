//! The training config: the paper's defaults, unknown keys rejected naming the key, `--set` overrides,
//! validation errors, path resolution and the shipped configs.

use crate::support;
use dprost::bop::GtBox;
use dprost::config::{
    apply_override, Backbone, DeviceSpec, LossConfig, LossKind, Projector, SymmetricLoss, TrainConfig,
    RESULT_NEUTRAL_KEYS,
};
use dprost::nn::resnet::Stem;
use serde_json::json;
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, value: &serde_json::Value) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_vec_pretty(value).unwrap()).unwrap();
    path
}

fn err_text(r: dprost::Result<TrainConfig>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn defaults_are_the_papers() {
    let c = TrainConfig::default();
    assert_eq!(c.optim.lr, 1e-4);
    assert_eq!((c.optim.beta1, c.optim.beta2), (0.9, 0.999));
    assert_eq!(c.optim.epochs, 3000);
    assert_eq!(c.optim.lr_drops, vec![2000]);
    assert_eq!(c.optim.lr_factor, 0.1);
    assert_eq!((c.data.n_real, c.data.n_pbr), (7, 7));
    assert_eq!(c.batch_size(), 14);
    assert_eq!(c.data.crop_size, 128);
    assert_eq!(c.data.crop_scale, 1.1);
    assert_eq!(c.data.box_noise, 0.1);
    assert_eq!(c.data.box_source, GtBox::BboxObj);
    assert!(!c.data.augment.enabled);
    assert_eq!(c.model.n_z, 64);
    assert_eq!(c.model.stages, 2);
    assert_eq!(c.model.backbone, Backbone::Resnet34);
    assert_eq!(c.model.stem, Stem::Official3x3);
    assert_eq!(c.model.projector, Projector::Fused);
    assert_eq!(c.model.tau, 0.5);
    assert!(!c.model.detach_pose_between_stages);
    assert_eq!(c.loss.kind, LossKind::Gm);
    assert_eq!(c.loss.lambda_gd, 1.0);
    assert_eq!(c.loss.symmetric, SymmetricLoss::Auto, "the minimum over the symmetric GT poses");
    assert_eq!(c.loss.continuous_steps, 360, "1°, as the evaluation samples continuous symmetries");
    c.validate().expect("defaults are valid");
}

#[test]
fn empty_file_gives_defaults_with_paths_resolved_against_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.json", &json!({}));
    let c = TrainConfig::load(&path, &[]).unwrap();
    let mut expected = TrainConfig::default();
    expected.data.root = dir.path().join("data/lm");
    expected.data.reference_dir = dir.path().join("references/lm");
    assert_eq!(c, expected);
}

#[test]
fn unknown_key_in_file_is_rejected_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.json", &json!({"data": {"n_rea": 3}}));
    let msg = err_text(TrainConfig::load(&path, &[]));
    assert!(msg.contains("n_rea"), "{msg}");
    assert!(msg.contains("data.n_rea"), "names the full path: {msg}");
    let path = write(dir.path(), "d.json", &json!({"model": {"stages": 2}, "optimiser": {}}));
    let msg = err_text(TrainConfig::load(&path, &[]));
    assert!(msg.contains("optimiser"), "{msg}");
    let path = write(dir.path(), "e.json", &json!({"data": {"augment": {"hue": 0.1}}}));
    let msg = err_text(TrainConfig::load(&path, &[]));
    assert!(msg.contains("data.augment.hue"), "{msg}");
}

#[test]
fn wrong_type_names_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.json", &json!({"model": {"stages": "two"}}));
    let msg = err_text(TrainConfig::load(&path, &[]));
    assert!(msg.contains("model.stages"), "{msg}");
    let path = write(dir.path(), "d.json", &json!({"model": {"projector": "raytrace"}}));
    let msg = err_text(TrainConfig::load(&path, &[]));
    assert!(msg.contains("model.projector") && msg.contains("raytrace"), "{msg}");
}

#[test]
fn set_overrides_parse_json_and_fall_back_to_strings() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.json", &json!({"optim": {"epochs": 10, "lr_drops": [5]}}));
    let sets = [
        "optim.lr=0.001",
        "data.objects=[1, 5, 9]",
        "model.backbone=resnet18",
        "model.pretrained=/abs/weights.safetensors",
        "model.detach_pose_between_stages=true",
        "loss.kind=\"pm\"",
        "loss.symmetric=off",
        "loss.continuous_steps=36",
        "run.device=cuda:1",
    ]
    .map(String::from);
    let c = TrainConfig::load(&path, &sets).unwrap();
    assert_eq!(c.optim.lr, 1e-3);
    assert_eq!(c.optim.epochs, 10, "keys not overridden keep the file's value");
    assert_eq!(c.data.objects, vec![1, 5, 9]);
    assert_eq!(c.model.backbone, Backbone::Resnet18);
    assert_eq!(c.model.pretrained, Some(PathBuf::from("/abs/weights.safetensors")));
    assert!(c.model.detach_pose_between_stages);
    assert_eq!(c.loss.kind, LossKind::Pm);
    assert_eq!((c.loss.symmetric, c.loss.continuous_steps), (SymmetricLoss::Off, 36));
    assert_eq!(c.device().unwrap(), DeviceSpec::Cuda(1));
}

#[test]
fn a_section_set_whole_keeps_the_files_other_keys_and_lists_replace() {
    let dir = tempfile::tempdir().unwrap();
    let file = json!({"optim": {"epochs": 10, "lr_drops": [5, 8]}, "data": {"objects": [1, 2]}});
    let path = write(dir.path(), "c.json", &file);
    let sets = [r#"optim={"lr": 0.1, "lr_drops": [7]}"#, "data.objects=[3]"].map(String::from);
    let c = TrainConfig::load(&path, &sets).unwrap();
    assert_eq!((c.optim.lr, c.optim.epochs), (0.1, 10), "the file's epochs stay");
    assert_eq!((c.optim.lr_drops.clone(), c.data.objects.clone()), (vec![7], vec![3]), "lists are replaced");
}

#[test]
fn an_object_listed_twice_is_refused_naming_the_key() {
    let mut c = TrainConfig::default();
    c.data.objects = vec![1, 5, 1];
    let e = support::error_of(c.validate().unwrap_err(), "config");
    assert!(e.contains("data.objects") && e.contains("object 1 is listed twice"), "{e}");
}

#[test]
fn set_with_unknown_key_is_rejected_naming_it() {
    let mut v = json!({});
    let e = support::error_of(apply_override(&mut v, "model.stagez=3").unwrap_err(), "config");
    assert!(e.contains("model.stagez"), "{e}");
    assert!(e.contains("stages"), "lists the known keys: {e}");
    let e = support::error_of(apply_override(&mut v, "trainer.lr=3").unwrap_err(), "config");
    assert!(e.contains("`trainer`"), "{e}");
    let e = support::error_of(apply_override(&mut v, "model.stages.x=3").unwrap_err(), "config");
    assert!(e.contains("model.stages.x"), "{e}");
    let e = support::error_of(apply_override(&mut v, "model.stages").unwrap_err(), "config");
    assert!(e.contains("key.path=value"), "{e}");
    assert_eq!(v, json!({}), "failed overrides change nothing");
}

#[test]
fn a_wrong_type_names_the_set_that_gave_it_else_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.json", &json!({"optim": {"epochs": 10}}));
    let sets = ["optim.lr=nan", "data.objects=[1, \"x\"]"].map(String::from);
    let msg = err_text(TrainConfig::load(&path, &sets[..1]));
    assert!(msg.starts_with("--set optim.lr=nan: key `optim.lr`") && msg.contains("expected f64"), "{msg}");
    let msg = err_text(TrainConfig::load(&path, &sets[1..]));
    assert!(msg.starts_with("--set data.objects=[1, \"x\"]: key `data.objects[1]`"), "{msg}");
    let path = write(dir.path(), "bad.json", &json!({"optim": {"epochs": "ten"}}));
    let msg = err_text(TrainConfig::load(&path, &["optim.lr_factor=0.5".to_string()]));
    assert!(msg.contains("bad.json: key `optim.epochs`"), "the file's own error names the file: {msg}");
}

#[test]
fn bad_values_are_rejected_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "c.json", &json!({}));
    for (set, key) in [
        ("model.stages=0", "model.stages"),
        ("model.tau=1.5", "model.tau"),
        ("optim.lr=-1", "optim.lr"),
        ("optim.lr_drops=[200, 100]", "optim.lr_drops"),
        ("data.n_real=0", "data.n_real"),
        ("data.crop_size=16", "data.crop_size"),
        ("data.box_noise=-0.1", "data.box_noise"),
        ("validation.fraction=1.0", "validation.fraction"),
        ("run.device=tpu", "run.device"),
        ("data.augment.brightness=1.5", "data.augment.brightness"),
        ("loss.continuous_steps=0", "loss.continuous_steps"),
        ("loss.symmetric=maybe", "loss.symmetric"),
    ] {
        let msg = err_text(TrainConfig::load(&path, &[set.to_string()]));
        assert!(msg.contains(key), "{set}: {msg}");
    }
}

#[test]
fn result_hash_ignores_exactly_the_result_neutral_keys() {
    let a = TrainConfig::default();
    let values = ["\"cuda:1\"", "7", "9", "\"elsewhere\"", "3", "4", "\"test\""];
    assert_eq!(values.len(), RESULT_NEUTRAL_KEYS.len());
    let mut value = serde_json::to_value(&a).unwrap();
    for (key, v) in RESULT_NEUTRAL_KEYS.iter().zip(values) {
        apply_override(&mut value, &format!("{key}={v}")).unwrap();
    }
    let b = TrainConfig::from_value(value, "test").unwrap();
    assert_ne!(a, b);
    assert_eq!(a.result_hash(), b.result_hash());
    assert!(a.result_diff(&b).is_empty(), "{:?}", a.result_diff(&b));
    let mut c = b.clone();
    c.run.seed = 1;
    c.data.augment.noise = 0.5;
    assert_ne!(a.result_hash(), c.result_hash());
    assert_eq!(a.result_diff(&c), vec!["data.augment.noise: 0.02 → 0.5", "run.seed: 0 → 1"]);
    let mut d = a.clone();
    d.loss.symmetric = SymmetricLoss::Off;
    assert_ne!(a.result_hash(), d.result_hash());
}

#[test]
fn run_tf32_is_off_left_out_of_the_file_and_changes_the_result_when_on() {
    let off = TrainConfig::default();
    assert!(!off.run.tf32);
    let saved = serde_json::to_value(&off).unwrap();
    assert!(saved["run"].get("tf32").is_none(), "left out when off, so earlier runs keep their hash");
    let mut value = saved.clone();
    apply_override(&mut value, "run.tf32=true").unwrap();
    let on = TrainConfig::from_value(value, "test").unwrap();
    assert!(on.run.tf32);
    assert_eq!(serde_json::to_value(&on).unwrap()["run"]["tf32"], json!(true));
    assert_ne!(off.result_hash(), on.result_hash(), "TF32 changes the result: a resume may not switch it");
    assert_eq!(off.result_diff(&on), vec!["run.tf32: default → true"]);
}

#[test]
fn set_reaches_the_keys_a_file_leaves_out_at_their_defaults() {
    let mut value = serde_json::to_value(TrainConfig::default()).unwrap();
    for set in
        ["data.real.allow_missing_frames=true", "data.pbr.allow_missing_frames=true", "model.compat=official"]
    {
        apply_override(&mut value, set).unwrap_or_else(|e| panic!("{set}: {e}"));
    }
    let c = TrainConfig::from_value(value, "test").unwrap();
    assert!(c.data.real.allow_missing_frames && c.data.pbr.allow_missing_frames);
}

#[test]
fn loss_keys_serialise_as_before_with_the_symmetry_keys_beside_them() {
    let v = serde_json::to_value(LossConfig::default()).unwrap();
    assert_eq!(v, json!({"kind": "gm", "lambda_gd": 1.0, "symmetric": "auto", "continuous_steps": 360}));
    let new: LossConfig = serde_json::from_value(json!({"kind": "pm", "lambda_gd": 2.0})).unwrap();
    assert_eq!((new.symmetric, new.continuous_steps), (SymmetricLoss::Auto, 360), "a new config's default");
}

#[test]
fn a_stored_run_config_from_before_the_symmetric_key_reads_as_trained() {
    let mut stored = serde_json::to_value(TrainConfig::default()).unwrap();
    stored["loss"].as_object_mut().unwrap().remove("symmetric");
    let c = TrainConfig::from_stored_value(stored.clone(), "config.json").unwrap();
    assert_eq!(
        c.loss.symmetric,
        SymmetricLoss::Off,
        "runs before the key trained against the annotated pose"
    );
    assert_eq!(TrainConfig::from_value(stored, "c.json").unwrap().loss.symmetric, SymmetricLoss::Auto);
    let mut auto = serde_json::to_value(TrainConfig::default()).unwrap();
    auto["loss"]["symmetric"] = json!("auto");
    let c = TrainConfig::from_stored_value(auto, "config.json").unwrap();
    assert_eq!(c.loss.symmetric, SymmetricLoss::Auto, "a stored key is kept");
}

#[test]
fn shipped_configs_load() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    for name in ["lm.json", "lmo.json", "ycbv.json", "demo.json", "demo_symmetric.json", "sphere.json"] {
        let c = TrainConfig::load(&root.join(name), &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
        if name == "ycbv.json" {
            assert_eq!((c.optim.epochs, c.optim.lr_drops.clone()), (300, vec![200]));
            assert_eq!(c.model.projector, Projector::Mesh);
        }
        if name == "lmo.json" {
            assert_eq!(c.data.objects, vec![1, 5, 6, 8, 9, 10, 11, 12]);
        }
    }
    // The comparison config is the demo's with the symmetric loss on, in its own run folder.
    let demo = TrainConfig::load(&root.join("demo.json"), &[]).unwrap();
    let mut auto = TrainConfig::load(&root.join("demo_symmetric.json"), &[]).unwrap();
    assert_eq!((demo.loss.symmetric, auto.loss.symmetric), (SymmetricLoss::Off, SymmetricLoss::Auto));
    assert_ne!(demo.run.dir, auto.run.dir);
    auto.loss.symmetric = SymmetricLoss::Off;
    auto.run.dir = demo.run.dir.clone();
    assert_eq!(demo, auto);
    // The whole-sphere config is the demo's with the symmetric loss, trained longer, on its own data and in
    // its own run folder.
    let mut sphere = TrainConfig::load(&root.join("sphere.json"), &[]).unwrap();
    assert_eq!((sphere.optim.epochs, sphere.optim.lr_drops.clone()), (64, vec![42, 56]));
    assert_eq!(sphere.loss.symmetric, SymmetricLoss::Auto);
    sphere.loss.symmetric = SymmetricLoss::Off;
    assert!(
        sphere.data.root.ends_with("data/sphere") && sphere.data.reference_dir.ends_with("sphere/references")
    );
    sphere.optim.epochs = demo.optim.epochs;
    sphere.optim.lr_drops = demo.optim.lr_drops.clone();
    sphere.validation.every_epochs = demo.validation.every_epochs;
    sphere.run.log_every = demo.run.log_every;
    sphere.run.dir = demo.run.dir.clone();
    sphere.data.root = demo.data.root.clone();
    sphere.data.reference_dir = demo.data.reference_dir.clone();
    assert_eq!(demo, sphere);
}

#[test]
fn a_repeated_key_a_config_that_is_no_object_and_a_number_json_cannot_hold_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("twice.json");
    std::fs::write(&path, "{\"optim\": {\"lr\": 0.001,\n  \"lr\": 5}}").unwrap();
    let msg = err_text(TrainConfig::load(&path, &[]));
    assert!(msg.contains("twice.json, line 2") && msg.contains("key \"lr\" is given twice"), "{msg}");

    let path = write(dir.path(), "list.json", &json!([{"optim": {}}]));
    let msg = err_text(TrainConfig::load(&path, &[]));
    assert!(msg.contains("list.json") && msg.contains("expected a JSON object of config sections"), "{msg}");

    let path = write(dir.path(), "ok.json", &json!({}));
    let msg = err_text(TrainConfig::load(&path, &[r#"optim={"lr": 1, "lr": 2}"#.to_string()]));
    assert!(msg.starts_with("--set optim=") && msg.contains("key \"lr\" is given twice"), "{msg}");
    for raw in ["1e400", "+5", ".5"] {
        let msg = err_text(TrainConfig::load(&path, &[format!("optim.lr={raw}")]));
        assert!(msg.contains(&format!("`{raw}` is not a number JSON can hold")), "{msg}");
    }
    let list = json!({"data": {"real": {"lists": ["a.txt"]}}});
    let msg = err_text(TrainConfig::load(&write(dir.path(), "entry.json", &list), &[]));
    assert!(msg.contains("expected an image list: {\"file\": \"PATH\"}"), "{msg}");
}

#[test]
fn an_error_about_what_a_flag_gave_names_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let config = support::write_config(dir.path(), "c.json", &support::tiny_run_config(&run));
    let config = config.to_str().unwrap();
    for (args, code, says) in [
        (vec!["--device", "cuda:7"], 2, "error: --device: cuda:7: "),
        (vec!["--device", "gpu"], 2, "error: --device: `gpu` is not a device: expected cpu or cuda:N"),
        (vec!["--set", "run.device=cuda:7"], 2, "error: --set run.device=cuda:7: cuda:7: "),
        (vec!["--set", "data.objects=[1,1]"], 2, "error: --set data.objects=[1,1]: object 1 is listed twice"),
        (vec!["--set", "data.objects=[7]"], 5, "error: --set data.objects=[7]: objects [7] are not in"),
        (vec!["--set", "data.n_real=0"], 2, "error: --set data.n_real=0: must be at least 1"),
        (vec!["--set", "run.dir="], 2, "error: --set run.dir=: is empty: name the run folder"),
    ] {
        let ran = support::dprost(&[&["train", "--config", config], &args[..]].concat());
        assert_eq!(ran.code, Some(code), "{args:?}: {}", ran.stderr);
        assert!(ran.stderr.contains(says), "{args:?}: {}", ran.stderr);
        assert!(!ran.stderr.contains("config key"), "{args:?}: {}", ran.stderr);
    }
    assert!(!run.exists(), "no failed start left a run folder");
    let ran = support::dprost(&["train", "--config", config, "--max-steps", "1"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let resume = ["train", "--resume", run.to_str().unwrap()];
    let ran = support::dprost(&[&resume[..], &["--set", "optim.lr=-1"]].concat());
    assert_eq!(ran.code, Some(2), "{}", ran.stderr);
    assert!(ran.stderr.contains("error: --set optim.lr=-1: -1 must be > 0"), "{}", ran.stderr);
}

#[test]
fn a_files_paths_are_read_against_its_folder_and_a_sets_against_the_working_folder() {
    use dprost::config::{default_run_dir, ConfigSource};
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("configs")).unwrap();
    let value =
        json!({"data": {"root": "data", "real": {"split": "train", "lists": [{"file": "in_file.txt"}]}}});
    let path = write(&dir.path().join("configs"), "c.json", &value);
    let folder = dprost::util::fs::absolute(&dir.path().join("configs")).unwrap();
    let cwd = std::env::current_dir().unwrap();
    let c = TrainConfig::load(&path, &[]).unwrap();
    assert_eq!(
        (c.data.root.clone(), c.data.real.lists[0].file.clone()),
        (folder.join("data"), folder.join("in_file.txt"))
    );
    let sets = vec![
        "data.reference_dir=refs".to_string(),
        r#"data.real={"lists": [{"file": "typed.txt"}]}"#.to_string(),
    ];
    let c = TrainConfig::load(&path, &sets).unwrap();
    assert_eq!(c.data.root, folder.join("data"), "the file's own path, in a section a --set merges into");
    assert_eq!(c.data.reference_dir, cwd.join("refs"));
    assert_eq!(c.data.real.lists[0].file, cwd.join("typed.txt"));
    let stored = TrainConfig::load(&path, &[]).unwrap();
    let file = Path::new("run/config.json");
    let resumed = TrainConfig::from_source(ConfigSource::Stored { config: &stored, file }, &sets).unwrap();
    assert_eq!(resumed, c, "a resume with the same --set reads the same paths");
    let bad = vec!["optim.lr=\"fast\"".to_string()];
    let err = err_text(TrainConfig::from_source(ConfigSource::Stored { config: &stored, file }, &bad));
    assert!(err.contains("--set optim.lr=\"fast\""), "{err}");
    assert_eq!(default_run_dir(&path), Path::new("runs/c"));
}
