//! `dprost predict`'s output folder: one run writes into it at a time, a folder of another command's outputs
//! is refused, an interrupted run's files are removed by the next, and no two images share a file or a CSV
//! row's ids; an image whose pose is not finite is skipped; a Ctrl-C exits at once, leaving no lock file.

use crate::predict::{config, dataset, frames, image, object_1_box, oracle, write};
use crate::support;

use candle_core::Device;
use dprost::compat::Conventions;
use dprost::inference::oracle::OracleRefiner;
use dprost::inference::{PoseEstimator, PoseRefiner, RefineBatch, RefineOutput};
use dprost::util::lock::FolderLock;
use dprost::workflow::predict::inputs::{list_images, ImageSource};
use dprost::workflow::predict::{predict, PredictSummary};
use std::cell::Cell;
use std::path::Path;

/// The oracle refiner, failing from its `stop_at`-th batch on, as a run stopped part way does.
struct StopsAt {
    inner: OracleRefiner,
    batches: Cell<usize>,
    stop_at: usize,
}

impl PoseRefiner for StopsAt {
    fn crop_size(&self) -> usize {
        self.inner.crop_size()
    }

    fn crop_scale(&self) -> f64 {
        self.inner.crop_scale()
    }

    fn object_ids(&self) -> &[u32] {
        self.inner.object_ids()
    }

    fn stages(&self) -> usize {
        self.inner.stages()
    }

    fn device(&self) -> &Device {
        self.inner.device()
    }

    fn conventions(&self) -> Conventions {
        self.inner.conventions()
    }

    fn refine(&self, batch: &RefineBatch) -> dprost::Result<RefineOutput> {
        let n = self.batches.replace(self.batches.get() + 1);
        if n >= self.stop_at {
            return Err(dprost::Error::data("the test", "stopped part way"));
        }
        self.inner.refine(batch)
    }
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut n: Vec<String> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    n.sort();
    n
}

fn summary(out: &Path) -> PredictSummary {
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary")).expect("json")
}

#[test]
fn an_interrupted_runs_files_are_listed_from_its_start_and_removed_by_the_next() {
    let ds = dataset();
    let dir = tempfile::tempdir().expect("tmp");
    let frames = frames(dir.path());
    let camera = support::fixture("bop_tiny").join("camera.json");
    let out = dir.path().join("out");
    let mut first = config(ImageSource::Dir(frames), camera.clone(), object_1_box(), out.clone());
    (first.pictures, first.batch_size) = (true, 1);
    let stops = StopsAt { inner: oracle(&ds), batches: Cell::new(0), stop_at: 1 };
    let est = PoseEstimator::with_dataset(stops, &ds).expect("estimator");
    let err = predict(&est, &ds, &first).expect_err("stopped");
    assert!(support::error_of(err, "data").contains("stopped part way"));
    let started = summary(&out);
    assert!(!started.finished, "the summary written at the start says the run has not ended");
    assert_eq!(
        started.written,
        [
            "000002_000000.json",
            "pictures/000002_000000.png",
            "000002_000001.json",
            "pictures/000002_000001.png",
            "000002_000002.json",
            "pictures/000002_000002.png",
        ],
        "every file the run may write, the undecodable image's too"
    );
    assert_eq!(
        names(&out),
        ["000002_000000.json", "pictures", "summary.json"],
        "an error exit removes the lock file"
    );

    let est = PoseEstimator::with_dataset(oracle(&ds), &ds).expect("estimator");
    let second = config(ImageSource::File(image(1)), camera, object_1_box(), out.clone());
    let done = predict(&est, &ds, &second).expect("second");
    assert!(done.finished && summary(&out).finished);
    assert_eq!(
        names(&out),
        ["000002_000001.json", "results_bop19.csv", "summary.json"],
        "the interrupted run's picture is gone, with the folder it leaves empty"
    );
}

#[test]
fn a_folder_of_another_commands_outputs_or_of_a_running_predict_is_refused() {
    let ds = dataset();
    let est = PoseEstimator::with_dataset(oracle(&ds), &ds).expect("estimator");
    let dir = tempfile::tempdir().expect("tmp");
    let camera = support::fixture("bop_tiny").join("camera.json");
    let into = |out: &Path| config(ImageSource::File(image(0)), camera.clone(), object_1_box(), out.into());
    for (file, text, said) in [
        ("config.json", "{}", "a training run (config.json)"),
        ("report.json", "{}", "an evaluation (report.json)"),
        (
            "unfinished.json",
            r#"{"files": ["results_bop19.csv"]}"#,
            "an evaluation that was cut off (unfinished.json)",
        ),
        (
            "summary.json",
            r#"{"stopped": "finished", "epochs_done": 3}"#,
            "a summary.json that predict did not write",
        ),
    ] {
        let out = dir.path().join(file.replace('.', "_"));
        std::fs::create_dir_all(&out).expect("mkdir");
        write(&out.join(file), text);
        let err = support::error_of(predict(&est, &ds, &into(&out)).expect_err(file), "argument");
        assert!(err.contains("--out") && err.contains(said), "{err}");
        assert_eq!(std::fs::read_to_string(out.join(file)).expect("kept"), text, "left as it was");
        assert_eq!(names(&out), [file], "nothing written beside it");
    }
    let busy = dir.path().join("busy");
    let held = FolderLock::acquire(&busy, "held by the test").expect("lock");
    let err = support::error_of(predict(&est, &ds, &into(&busy)).expect_err("locked"), "checkpoint");
    assert!(err.contains("another dprost predict is writing into this folder"), "{err}");
    drop(held);
    predict(&est, &ds, &into(&busy)).expect("free again");
}

#[test]
fn images_that_would_share_a_file_or_a_csv_row_are_refused_up_front() {
    let dir = tempfile::tempdir().expect("tmp");
    let bop = dir.path().join("000000").join("rgb");
    std::fs::create_dir_all(&bop).expect("mkdir");
    for name in ["000000/rgb/000001.png", "aaa.png", "summary.png", "b.png"] {
        write(&dir.path().join(name), "x");
    }
    let list = |name: &str, lines: &str| {
        let path = dir.path().join(name);
        write(&path, lines);
        list_images(&ImageSource::List(path))
    };
    let err =
        support::error_of(list("ids.txt", "000000/rgb/000001.png\naaa.png\n").expect_err("ids"), "data");
    assert!(err.contains("would both be scene 0 image 1 in results_bop19.csv"), "{err}");
    assert_eq!(list("apart.txt", "aaa.png\n000000/rgb/000001.png\n").expect("apart").len(), 2);
    let err = support::error_of(list("own.txt", "summary.png\n").expect_err("summary"), "data");
    assert!(err.contains("summary.png would write `summary.json`"), "{err}");
    let err = support::error_of(list("twice.txt", "b.png\nb.png\n").expect_err("twice"), "data");
    assert!(err.contains("b.png is listed twice"), "{err}");
}

#[test]
fn an_image_whose_pose_is_not_finite_is_skipped_naming_the_box_and_camera() {
    let ds = dataset();
    let est = PoseEstimator::with_dataset(oracle(&ds), &ds).expect("estimator");
    let dir = tempfile::tempdir().expect("tmp");
    let camera = dir.path().join("camera.json");
    write(&camera, r#"{"fx": 1e300, "fy": 578.0, "cx": 330.4, "cy": 236.2}"#);
    let out = dir.path().join("out");
    let cfg = config(ImageSource::File(image(0)), camera, object_1_box(), out.clone());
    let summary = predict(&est, &ds, &cfg).expect("run");
    assert_eq!((summary.done, summary.objects, summary.skipped.len()), (0, 0, 1));
    let err = &summary.skipped[0].error;
    assert!(
        err.contains("detection 0 (object 1)") && err.contains("not finite") && err.contains("fx 1e300"),
        "{err}"
    );
    assert!(!out.join("000002_000000.json").exists());
}

#[test]
fn a_ctrl_c_exits_at_once_removing_the_lock_file_and_says_how_to_go_on() {
    let dir = tempfile::tempdir().expect("tmp");
    let run = support::tiny_run(dir.path());
    // Enough images that the run is still at work when the signal comes, however fast the machine.
    let images = dir.path().join("images");
    std::fs::create_dir_all(&images).expect("mkdir");
    for i in 0..400 {
        std::fs::copy(image(i % 4), images.join(format!("{i:04}.png"))).expect("copy");
    }
    let out = dir.path().join("out");
    let camera = support::fixture("bop_tiny").join("camera.json");
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["predict", "--run"])
        .arg(&run)
        .args(["--slot", "last", "--images"])
        .arg(&images)
        .arg("--camera")
        .arg(&camera)
        .args(["--box", "1:434,189,120,103", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let started = std::time::Instant::now();
    while !out.join("summary.json").exists() {
        assert!(started.elapsed().as_secs() < 120, "predict never started writing");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(out.join(".lock").exists(), "held while it writes");
    // SAFETY: kill only sends a signal to the child this test spawned.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let stopped = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&stopped.stderr);
    assert_eq!(stopped.status.code(), Some(130), "{err}");
    assert!(err.contains("Ctrl-C: exiting at once") && err.contains("starts again"), "{err}");
    assert!(!out.join(".lock").exists(), "the exit at once removed the lock file");
}
