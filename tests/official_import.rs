//! `dprost import --official`: checkpoints as the authors' Trainer writes them (their `data.pkl`, rebuilt into
//! a `.pth` with seeded storages), with and without DDP's `module.` prefix, imported and evaluated with
//! `dprost eval --run` as a user runs them; the bad inputs are errors that name the file and the tensor.

use crate::support;
use crate::support::official::{rebuild_pth, rebuild_pth_edited, Weights};
use dprost::config::{Backbone, Projector};
use dprost::run::checkpoint::Slot;
use dprost::run::load::checkpoint_weights;
use dprost::run::official::read_official;
use dprost::run::run_dir::RunDir;
use std::ffi::OsString;
use std::path::Path;
use std::process::Output;

pub(crate) fn dprost(args: &[OsString]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_dprost")).args(args).output().expect("run dprost")
}

pub(crate) fn os(s: impl AsRef<std::ffi::OsStr>) -> OsString {
    s.as_ref().to_os_string()
}

pub(crate) fn import(pth: &Path, out: &Path, dataset: &Path) -> Output {
    import_with(pth, out, dataset, &[])
}

pub(crate) fn import_with(pth: &Path, out: &Path, dataset: &Path, extra: &[OsString]) -> Output {
    dprost(&[&import_args(pth, out, dataset)[..], &[os("--obj-id"), os("1")], extra].concat())
}

/// `dprost import` of `pth` into `out` for `dataset`, before any other flag.
pub(crate) fn import_args(pth: &Path, out: &Path, dataset: &Path) -> Vec<OsString> {
    [os("import"), os("--official"), os(pth), os("--out"), os(out), os("--dataset"), os(dataset)].to_vec()
}

/// `dprost carve` of object 1 of `dataset` into `out` with `extra` flags, asserting that it succeeds.
pub(crate) fn carve(dataset: &Path, out: &Path, extra: &[&str]) {
    let args = [os("carve"), os("--dataset"), os(dataset), os("--obj-id"), os("1"), os("--out"), os(out)];
    let done = dprost(&[&args[..], &extra.iter().map(os).collect::<Vec<_>>()].concat());
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
}

/// `dprost eval --run RUN` on the test split from GT boxes, asserting that it succeeds.
fn evaluate(run: &Path, dataset: &Path, out: &Path) -> Output {
    let eval = dprost(&[
        os("eval"),
        os("--run"),
        os(run),
        os("--dataset"),
        os(dataset),
        os("--split"),
        os("test"),
        os("--gt-boxes"),
        os("--pictures"),
        os("1"),
        os("--out"),
        os(out),
    ]);
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    eval
}

/// A copy of bop_tiny (the import carves its official reference into it).
pub(crate) fn dataset(dir: &Path) -> std::path::PathBuf {
    let to = dir.join("tiny");
    let from = support::fixture("bop_tiny");
    let mut stack = vec![from.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read_dir") {
            let p = e.expect("entry").path();
            let target = to.join(p.strip_prefix(&from).expect("prefix"));
            if p.is_dir() {
                stack.push(p);
            } else {
                std::fs::create_dir_all(target.parent().expect("parent")).expect("mkdir");
                std::fs::copy(&p, &target).expect("copy");
            }
        }
    }
    to
}

#[test]
fn trainer_checkpoints_import_and_evaluate_with_and_without_the_module_prefix() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dataset(dir.path());
    // The reference views come from the listed training images only (frames 3–10 = images 2–9).
    let list = dir.path().join("train.txt");
    std::fs::write(&list, (3..=10).map(|f| format!("1/{f:06}\n")).collect::<String>()).expect("list");
    for name in ["plain", "module"] {
        let pth = dir.path().join(format!("{name}.pth"));
        rebuild_pth(name, &pth);
        let checkpoint = read_official(&pth).expect("read");
        assert_eq!((checkpoint.backbone, checkpoint.stages), (Backbone::Resnet34, 2));
        assert_eq!(checkpoint.module_prefix, name == "module");
        assert_eq!(checkpoint.settings.epoch, Some(100));
        assert_eq!(checkpoint.settings.objects, Some(vec![1]), "their config's obj_list");
        assert_eq!(checkpoint.settings.n_z, Some(64));
        assert_eq!(checkpoint.tensors.len(), 370, "2 × (182 ResNet34 tensors + 4 head tensors)");

        let run = dir.path().join(format!("run-{name}"));
        let done = import_with(&pth, &run, &data, &[os("--list"), os(&list)]);
        assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
        let stdout = String::from_utf8_lossy(&done.stdout);
        assert!(stdout.contains("Resnet34, 2 stages") && stdout.contains("dprost eval --run"), "{stdout}");
        // The run's weights are the file's storages under dprost's names.
        let (opened, config) = RunDir::open(&run).expect("run folder");
        assert_eq!(config.model.compat, dprost::compat::Compat::Official);
        assert_eq!(config.loss.symmetric, dprost::config::SymmetricLoss::Off, "the loss they trained with");
        assert!(
            config.data.root.is_absolute() && config.data.reference_dir.is_absolute(),
            "works from any folder"
        );
        let weights = checkpoint_weights(&opened, Slot::Best).expect("weights");
        let seeded = Weights::load();
        for (ours, theirs) in [
            ("stage0.backbone.conv1.weight", "local_network.1.model.0.weight"),
            ("stage1.backbone.layer3.5.bn2.running_var", "local_network.2.model.6.5.bn2.running_var"),
            ("stage0.backbone.layer2.0.downsample.0.weight", "local_network.1.model.5.0.downsample.0.weight"),
            ("stage1.rot_head.weight", "local_network.2.rotat_fc.weight"),
        ] {
            let got = &weights[ours];
            let want = seeded.tensor(theirs, got.dims());
            let diff = (got - &want).and_then(|d| d.abs()?.max_all()?.to_scalar::<f32>()).expect("diff");
            assert_eq!(diff, 0.0, "{ours} is the file's {theirs}");
        }

        let out = dir.path().join(format!("eval-{name}"));
        let eval = evaluate(&run, &data, &out);
        let stdout = String::from_utf8_lossy(&eval.stdout);
        assert!(stdout.contains("## Per stage") && stdout.contains("| stage 2 |"), "{stdout}");
        // `predict` crops under the model's conventions as `eval --run` does: the same boxes give the same
        // poses to the last bit (the evaluation once zoomed an imported model's crops under dprost's).
        let (dets, predicted) =
            (dir.path().join("gt_boxes.json"), dir.path().join(format!("predict-{name}")));
        support::gt_detections(&dprost::bop::Dataset::open(&data).expect("dataset"), &[1], &dets);
        let scene = data.join("test").join("000002");
        let pred = dprost(&[
            os("predict"),
            os("--run"),
            os(&run),
            os("--images"),
            os(scene.join("rgb")),
            os("--camera"),
            os(scene.join("scene_camera.json")),
            os("--detections"),
            os(&dets),
            os("--out"),
            os(&predicted),
            os("--pictures"),
        ]);
        assert!(pred.status.success(), "{}", String::from_utf8_lossy(&pred.stderr));
        let poses = support::csv_poses(&predicted.join(dprost::workflow::predict::RESULTS_CSV));
        assert!(!poses.is_empty() && predicted.join("pictures").join("000002_000000.png").is_file());
        assert_eq!(
            poses,
            support::csv_poses(&out.join("dprost_tiny-test.csv")),
            "predict and eval --run agree"
        );
    }
    // The reference was carved once, under the authors' conventions.
    let reference = data.join("references_official").join("obj_000001.safetensors");
    let feature = dprost::reference::ReferenceFeature::load(&reference).expect("reference");
    assert_eq!(feature.compat, dprost::compat::Compat::Official);
    let mut ims: Vec<u32> = feature.views.iter().map(|v| v.im_id).collect();
    ims.sort_unstable();
    assert_eq!(ims, (2..=9).collect::<Vec<u32>>(), "the views of the list");
    let preview = dprost::reference::preview_path(&data.join("references_official"), 1);
    assert!(preview.is_file(), "carved with its preview, as `dprost carve` carves");
}

/// A checkpoint of their `use_mesh` setting (YCB-V) imports with the mesh projector under their renderer's
/// shading, carves nothing, and evaluates.
#[test]
fn a_use_mesh_checkpoint_imports_with_the_mesh_projector_and_evaluates() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dataset(dir.path());
    let pth = dir.path().join("mesh.pth");
    rebuild_pth("mesh", &pth);
    assert!(read_official(&pth).expect("read").uses_mesh());
    let run = dir.path().join("run-mesh");
    let list = dir.path().join("views.txt");
    std::fs::write(&list, "000001/000001\n").expect("list");
    let done = import_with(&pth, &run, &data, &[os("--list"), os(&list)]);
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{stderr}");
    assert!(stderr.contains("is a use_mesh checkpoint") && stderr.contains("are not used"), "{stderr}");
    let stdout = String::from_utf8_lossy(&done.stdout);
    assert!(stdout.contains("use_mesh") && !stdout.contains("carved"), "{stdout}");
    let (_, config) = RunDir::open(&run).expect("run folder");
    assert_eq!(config.model.projector, Projector::Mesh);
    assert_eq!(config.model.compat, dprost::compat::Compat::Official);
    assert!(!data.join("references_official").exists(), "nothing was carved");
    let eval = evaluate(&run, &data, &dir.path().join("eval-mesh"));
    let stdout = String::from_utf8_lossy(&eval.stdout);
    assert!(stdout.contains("| stage 2 |"), "{stdout}");
    let wrote = format!("report.json, {}", dir.path().join("eval-mesh/report.md").display());
    assert!(stdout.contains(&wrote), "the files it wrote, report.json too: {stdout}");
    let said = format!(
        "Evaluated: the run {} (the best checkpoint), all stages, from GT boxes (bbox_obj)",
        run.display()
    );
    assert!(stdout.contains(&said), "{stdout}");
    let stages = std::fs::read_to_string(dir.path().join("eval-mesh/stages.json")).expect("stages.json");
    assert!(
        stages.contains(&format!("\"model\": {}", serde_json::to_string(&said[11..]).unwrap())),
        "{stages}"
    );
    let stderr = String::from_utf8_lossy(&eval.stderr);
    let said = |what: &str| stderr.find(&format!("] scoring the {what} poses")).expect(what);
    assert!(said("stage 2") < said("initial") && said("initial") < said("stage 1"), "{stderr}");
}

#[test]
fn bad_checkpoints_are_errors_naming_the_file_and_the_tensor() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dataset(dir.path());
    let refuse = |pth: &Path, code: i32, expected: &[&str]| {
        let out = dir.path().join("never");
        let done = import(pth, &out, &data);
        let err = String::from_utf8_lossy(&done.stderr);
        assert_eq!(done.status.code(), Some(code), "{err}");
        assert!(err.contains(&pth.display().to_string()), "names the file: {err}");
        for e in expected {
            assert!(err.contains(e), "says `{e}`: {err}");
        }
        assert!(!out.exists(), "no run folder is left behind");
    };
    let res50 = dir.path().join("res50.pth");
    rebuild_pth("res50", &res50);
    refuse(&res50, 6, &["local_network.", ".conv3.weight", "ResNet50"]);
    let no_head = dir.path().join("no_head.pth");
    rebuild_pth("no_head", &no_head);
    refuse(&no_head, 6, &["`local_network.2.rotat_fc.", "is missing"]);
    let text = dir.path().join("not_a_checkpoint.pth");
    std::fs::write(&text, "model weights are on Google Drive\n").expect("write");
    refuse(&text, 4, &["not a PyTorch checkpoint"]);
    let err = read_official(&text).expect_err("not a checkpoint");
    support::error_of(err, "malformed");
    let err = read_official(&no_head).expect_err("no head");
    support::error_of(err, "checkpoint");
    // A reference carved under dprost's conventions is refused by the official model.
    let plain = dir.path().join("plain.pth");
    rebuild_pth("plain", &plain);
    let refs = dir.path().join("dprost-refs");
    carve(&data, &refs, &["--size", "16"]);
    let done = dprost(&[
        os("import"),
        os("--official"),
        os(&plain),
        os("--out"),
        os(dir.path().join("r")),
        os("--dataset"),
        os(&data),
        os("--references"),
        os(&refs),
    ]);
    let err = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(5), "{err}");
    assert!(err.contains("dprost carve --compat official"), "{err}");
}

/// The files `scripts/official_checkpoint.py` writes with the authors' own code (170 MB each, not
/// bundled): `DPROST_OFFICIAL_CHECKPOINTS=DIR cargo test official_import -- --ignored`.
#[test]
#[ignore = "needs DPROST_OFFICIAL_CHECKPOINTS: the folder scripts/official_checkpoint.py writes"]
fn the_authors_trainer_files_import_and_evaluate() {
    let root = std::path::PathBuf::from(
        std::env::var("DPROST_OFFICIAL_CHECKPOINTS").expect("DPROST_OFFICIAL_CHECKPOINTS"),
    );
    let dir = tempfile::tempdir().expect("tmp");
    let data = dataset(dir.path());
    for name in ["plain", "module"] {
        let run = dir.path().join(name);
        let done = import(&root.join(name).join("model_best.pth"), &run, &data);
        assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
        evaluate(&run, &data, &dir.path().join(format!("eval-{name}")));
    }
    for (name, says) in [("res50", "ResNet50"), ("no_head", "rotat_fc")] {
        let pth = root.join(name).join("model_best.pth");
        let done = import(&pth, &dir.path().join("never"), &data);
        let err = String::from_utf8_lossy(&done.stderr);
        assert!(
            !done.status.success() && err.contains(&pth.display().to_string()) && err.contains(says),
            "{err}"
        );
    }
    let done = import(&root.join("not_a_checkpoint.pth"), &dir.path().join("never"), &data);
    assert!(String::from_utf8_lossy(&done.stderr).contains("not a PyTorch checkpoint"));
}

#[test]
fn a_ycbv_checkpoint_imports_with_the_authors_symmetric_objects() {
    let dir = tempfile::tempdir().expect("tmp");
    let data = dataset(dir.path());
    let pth = dir.path().join("ycbv.pth");
    // Their config's data_dir, of the same length, naming YCB-V: their code then scores objects 1, 13, 16,
    // 18, 19, 20 and 21 with ADD-S, and bop_tiny's models_info.json lists no symmetry for object 1.
    let to_ycbv = |pkl: &mut Vec<u8>| {
        let (from, to) = (b"Dataset/LINEMOD", b"Dataset/YCBV_ab");
        let at = pkl.windows(from.len()).position(|w| w == from).expect("data_dir");
        pkl[at..at + from.len()].copy_from_slice(to);
    };
    rebuild_pth_edited("mesh", &pth, &[], &to_ycbv);
    let run = dir.path().join("run");
    let done = import(&pth, &run, &data);
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{stderr}");
    assert!(stderr.contains("data.symmetric_objects = [1]"), "the import says so: {stderr}");
    let (_, config) = RunDir::open(&run).expect("run folder");
    assert_eq!(config.data.symmetric_objects, Some(vec![1]));
    // An LM checkpoint's set is models_info's on object 1 (none symmetric): the key is left out.
    let lm = dir.path().join("lm.pth");
    rebuild_pth("mesh", &lm);
    let done = import(&lm, &dir.path().join("run-lm"), &data);
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    let (_, config) = RunDir::open(&dir.path().join("run-lm")).expect("run folder");
    assert_eq!(config.data.symmetric_objects, None);
}
