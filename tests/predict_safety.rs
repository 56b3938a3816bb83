//! `dprost predict` on inputs it must not harm or misread: it never writes over or removes its own inputs or
//! a file it did not write, and checks every output path before any image; a cut-off image, a file name
//! that is not UTF-8, hidden files, a bad box among good ones, the same image under two keys and a junk
//! `cam_K` are each handled; BOP ids do not depend on how a path is spelled; Ctrl-C leaves no temporary file.

use crate::predict::{config, dataset, estimator, image, object_1_box, os, predict_args, scene_dir, write};
use crate::support;

use dprost::workflow::predict::decode::{decode, decode_checked, ExifOrientation};
use dprost::workflow::predict::inputs::{list_images, BoxInput, Camera, Cameras, ImageRef, ImageSource};
use dprost::workflow::predict::{predict, ImageRecord, PredictSummary};
use std::path::{Path, PathBuf};

/// No box: the images are read and written without a pose (the oracle refines BOP images only).
fn no_boxes() -> BoxInput {
    BoxInput::Boxes(Vec::new())
}

fn camera() -> PathBuf {
    support::fixture("bop_tiny").join("camera.json")
}

fn summary(out: &Path) -> PredictSummary {
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary")).expect("json")
}

/// A summary as an earlier predict into a folder leaves it, listing `written`.
fn earlier_summary(out: &Path, written: &[&str], finished: bool) {
    let summary = serde_json::json!({
        "images": 1, "done": 1, "objects": 1, "skipped": [], "seconds": 1.0, "csv": "results_bop19.csv",
        "written": written, "finished": finished,
    });
    write(&out.join("summary.json"), &summary.to_string());
}

#[test]
fn predict_never_writes_over_its_inputs_nor_a_file_it_did_not_write() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    // The photos in OUT/pictures, pictures drawn into OUT: each overlay would replace its photo.
    let out = dir.path().join("w");
    let photos = out.join("pictures");
    std::fs::create_dir_all(&photos).expect("mkdir");
    for name in ["frame1.png", "frame2.png"] {
        std::fs::copy(image(0), photos.join(name)).expect("copy");
    }
    let photo = std::fs::read(photos.join("frame1.png")).expect("photo");
    let mut cfg = config(ImageSource::Dir(photos.clone()), camera(), object_1_box(), out.clone());
    cfg.pictures = true;
    let err = support::error_of(predict(&est, &ds, &cfg).expect_err("inputs"), "argument");
    let said = format!("{} is one of this run's inputs", photos.join("frame1.png").display());
    assert!(err.starts_with(&format!("--out {}", out.display())) && err.contains(&said), "{err}");
    assert_eq!(std::fs::read(photos.join("frame1.png")).expect("kept"), photo);
    assert!(!out.join("summary.json").exists(), "refused before anything is written");

    // Without pictures, after an earlier run whose summary lists the photos (as a run that overwrote them
    // did): the run goes on (without boxes, which the oracle could not refine outside a BOP layout), its own
    // earlier file is replaced and the photos stay.
    earlier_summary(&out, &["pictures/frame1.png", "pictures/frame2.png", "frame1.json"], true);
    write(&out.join("frame1.json"), "{}");
    let cfg = config(ImageSource::Dir(photos.clone()), camera(), no_boxes(), out.clone());
    let done = predict(&est, &ds, &cfg).expect("inputs kept");
    assert_eq!((done.done, done.skipped.len()), (2, 0));
    for name in ["frame1.png", "frame2.png"] {
        assert_eq!(std::fs::read(photos.join(name)).expect("kept"), photo, "{name} is an input");
    }
    assert!(std::fs::read_to_string(out.join("frame1.json")).expect("json").contains("\"objects\""));

    // A file of the user's own where an output goes (an annotation beside its image, a results CSV) is
    // refused, with or without an earlier summary that does not list it, and left as it was.
    let mine = dir.path().join("mine");
    std::fs::create_dir_all(&mine).expect("mkdir");
    for (file, listed) in
        [("frame1.json", None), ("frame2.json", Some("frame1.json")), ("results_bop19.csv", None)]
    {
        let _ = std::fs::remove_file(mine.join("summary.json"));
        if let Some(listed) = listed {
            earlier_summary(&mine, &[listed], true);
        }
        write(&mine.join(file), "my own");
        let cfg = config(ImageSource::Dir(photos.clone()), camera(), object_1_box(), mine.clone());
        let err = support::error_of(predict(&est, &ds, &cfg).expect_err(file), "argument");
        let said =
            format!("{} exists, and no earlier predict into the folder wrote it", mine.join(file).display());
        assert!(err.contains(&said), "{err}");
        assert_eq!(std::fs::read_to_string(mine.join(file)).expect("kept"), "my own");
        std::fs::remove_file(mine.join(file)).expect("rm");
    }
    // So is a camera file that an output would replace, even one an earlier summary lists.
    let own = dir.path().join("own");
    std::fs::create_dir_all(&own).expect("mkdir");
    std::fs::copy(camera(), own.join("frame1.json")).expect("copy");
    earlier_summary(&own, &["frame1.json"], true);
    let cfg = config(ImageSource::Dir(photos.clone()), own.join("frame1.json"), object_1_box(), own.clone());
    let err = support::error_of(predict(&est, &ds, &cfg).expect_err("camera"), "argument");
    assert!(err.contains("frame1.json is one of this run's inputs"), "{err}");
    assert_eq!(
        std::fs::read(own.join("frame1.json")).expect("kept"),
        std::fs::read(camera()).expect("camera")
    );
}

#[test]
fn an_output_path_that_cannot_be_written_is_refused_before_any_image() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    for (blocked, pictures, said) in [
        ("results_bop19.csv", false, "is a folder where predict writes a file of that name"),
        ("000002_000000.json", false, "is a folder where predict writes a file of that name"),
        ("pictures", true, "is not a folder, where predict writes its pictures"),
        ("results_bop19.csv.tmp", false, "is a folder where predict writes a file's temporary copy"),
        ("000002_000000.json.tmp", false, "is a folder where predict writes a file's temporary copy"),
    ] {
        let out = dir.path().join(blocked.replace('.', "_"));
        std::fs::create_dir_all(&out).expect("mkdir");
        if pictures {
            write(&out.join(blocked), "a file");
        } else {
            std::fs::create_dir(out.join(blocked)).expect("mkdir");
        }
        let mut cfg = config(ImageSource::File(image(0)), camera(), object_1_box(), out.clone());
        cfg.pictures = pictures;
        let err = support::error_of(predict(&est, &ds, &cfg).expect_err(blocked), "io");
        assert!(err.starts_with(&out.join(blocked).display().to_string()) && err.contains(said), "{err}");
        assert!(!out.join("summary.json").exists(), "refused before any image");
    }
}

#[test]
fn a_photo_with_data_after_its_image_is_decoded_as_a_whole_one() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut jpeg = Vec::new();
    let upright = image::open(image(0)).expect("png");
    upright.write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg).expect("encode");
    let whole = dir.path().join("whole.jpg");
    std::fs::write(&whole, &jpeg).expect("write");
    // What a phone appends after the image (a trailer, a motion photo's video): no EOI in the last bytes.
    jpeg.extend((0..8192u32).map(|i| (i * 31 % 253) as u8));
    let phone = dir.path().join("phone.jpg");
    std::fs::write(&phone, &jpeg).expect("write");
    let a = decode(&whole, ExifOrientation::Ignore).expect("whole");
    let b = decode(&phone, ExifOrientation::Ignore).expect("the trailer is not a cut");
    assert_eq!(a.rgb, b.rgb, "the same pixels");
}

#[test]
fn a_cut_off_image_is_skipped_as_cut_off_and_a_name_that_is_not_utf8_is_written_lossily() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).expect("mkdir");
    std::fs::copy(image(0), frames.join("good.png")).expect("copy");
    let png = std::fs::read(image(0)).expect("png");
    std::fs::write(frames.join("half.png"), &png[..png.len() / 2]).expect("write");
    let mut jpeg = Vec::new();
    image::open(image(0))
        .expect("png")
        .write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg)
        .expect("encode");
    std::fs::write(frames.join("cut.jpg"), &jpeg[..jpeg.len() / 10]).expect("write");
    let cut = "the file is cut off: it lacks its format's end marker";
    let err = support::error_of(
        decode(&frames.join("cut.jpg"), ExifOrientation::Ignore).expect_err("cut"),
        "malformed",
    );
    assert_eq!(err, format!("{}: {cut}", frames.join("cut.jpg").display()));
    // An empty file, and one cut within its header, say so.
    let header = "the file is cut off within its header";
    for (name, bytes, said) in [
        ("empty.png", &png[..0], "the file is empty (0 bytes): it holds no image"),
        ("head.png", &png[..20], header),
        ("head.jpg", &jpeg[..4], header),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).expect("write");
        let err = support::error_of(decode(&path, ExifOrientation::Ignore).expect_err(name), "malformed");
        assert_eq!(err, format!("{}: {said}", path.display()));
    }
    #[cfg(unix)]
    let latin1 = {
        use std::os::unix::ffi::OsStrExt;
        let name = std::ffi::OsStr::from_bytes(b"caf\xe9.png");
        std::fs::copy(image(0), frames.join(name)).expect("copy");
        frames.join(name)
    };
    let out = dir.path().join("out");
    let cfg = config(ImageSource::Dir(frames.clone()), camera(), no_boxes(), out.clone());
    let done = predict(&est, &ds, &cfg).expect("predict");
    let skipped: Vec<&str> = done.skipped.iter().map(|s| s.error.as_str()).collect();
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    assert!(skipped.iter().all(|e| e.contains(cut)), "{skipped:?}");
    assert!(done.finished && summary(&out) == done, "the summary is written, finished");
    assert!(done.csv.is_absolute(), "{}", done.csv.display());
    let rec: ImageRecord =
        serde_json::from_slice(&std::fs::read(out.join("good.json")).expect("json")).expect("record");
    assert_eq!(rec.image, frames.join("good.png"), "absolute, as the working folder is not --out");
    std::fs::create_dir_all(frames.join("sub")).expect("mkdir");
    let spelled = ImageSource::File(frames.join("sub/../good.png"));
    let again = predict(&est, &ds, &config(spelled, camera(), no_boxes(), frames.join("sub/../again")))
        .expect("again");
    let rec: ImageRecord =
        serde_json::from_slice(&std::fs::read(frames.join("again/good.json")).expect("json"))
            .expect("record");
    assert_eq!(rec.image, frames.join("good.png"), "`..` taken out");
    assert_eq!(again.csv, frames.join("again/results_bop19.csv"), "`..` taken out");
    #[cfg(unix)]
    {
        assert_eq!(done.done, 2, "good.png and the Latin-1 name");
        let name = "caf\u{fffd}";
        assert_eq!(ImageRef::new(latin1).name, name);
        let rec: ImageRecord =
            serde_json::from_slice(&std::fs::read(out.join(format!("{name}.json"))).expect("json"))
                .expect("record");
        assert!(rec.image.ends_with(format!("{name}.png")), "{}", rec.image.display());
    }
}

#[test]
fn hidden_files_are_left_out_bop_ids_do_not_depend_on_the_spelling_and_only_a_bop_layout_gives_them() {
    let dir = tempfile::tempdir().expect("tmp");
    for name in ["a.png", ".hidden.png", "._a.png"] {
        write(&dir.path().join(name), "x");
    }
    let names =
        |s: ImageSource| list_images(&s).expect("images").into_iter().map(|i| i.name).collect::<Vec<_>>();
    assert_eq!(names(ImageSource::Dir(dir.path().to_path_buf())), ["a"]);
    let twice = dir.path().join("twice.txt");
    write(&twice, "a.png\n./a.png\n");
    let err = support::error_of(list_images(&ImageSource::List(twice)).expect_err("twice"), "data");
    assert!(err.contains("a.png is listed twice (each would write `a.json`): give each image once"), "{err}");

    let scene = dir.path().join("000003");
    for folder in ["rgb", "gray", "depth"] {
        std::fs::create_dir_all(scene.join(folder)).expect("mkdir");
        write(&scene.join(folder).join("000007.png"), "x");
    }
    std::os::unix::fs::symlink(&scene, dir.path().join("link")).expect("symlink");
    for spelled in [
        scene.join("rgb/000007.png"),
        scene.join("rgb/../rgb/./000007.png"),
        dir.path().join("link/rgb/000007.png"),
    ] {
        let image = ImageRef::new(spelled.clone());
        assert_eq!(
            (image.bop, image.name.as_str()),
            (Some((3, 7)), "000003_000007"),
            "{}",
            spelled.display()
        );
        assert_eq!(image.path, spelled, "named as given");
    }
    assert_eq!(ImageRef::new(scene.join("gray/000007.png")).bop, Some((3, 7)));
    // A dataset whose scene, or its image folder, is a link to a folder of another name keeps its ids.
    let store = dir.path().join("store/scene_a/colour");
    std::fs::create_dir_all(&store).expect("mkdir");
    write(&store.join("000004.png"), "x");
    let linked = dir.path().join("bop/000009");
    std::fs::create_dir_all(&linked).expect("mkdir");
    std::os::unix::fs::symlink(&store, linked.join("rgb")).expect("symlink");
    std::os::unix::fs::symlink(dir.path().join("store/scene_a"), dir.path().join("bop/000010"))
        .expect("symlink");
    assert_eq!(ImageRef::new(linked.join("rgb/000004.png")).bop, Some((9, 4)), "a linked image folder");
    assert_eq!(
        ImageRef::new(dir.path().join("bop/000010/colour/000004.png")).bop,
        None,
        "colour is no image folder"
    );
    std::os::unix::fs::symlink(&store, dir.path().join("store/scene_a/rgb")).expect("symlink");
    assert_eq!(
        ImageRef::new(dir.path().join("bop/000010/rgb/000004.png")).bop,
        Some((10, 4)),
        "a linked scene"
    );

    assert_eq!(ImageRef::new(scene.join("depth/000007.png")).bop, None, "not a folder of images");
    let march = dir.path().join("photos/2024/march");
    std::fs::create_dir_all(&march).expect("mkdir");
    for name in ["0001.png", "1.png"] {
        write(&march.join(name), "x");
    }
    let photos = list_images(&ImageSource::Dir(march)).expect("distinct names");
    let got: Vec<(Option<(u32, u32)>, &str)> = photos.iter().map(|i| (i.bop, i.name.as_str())).collect();
    assert_eq!(got, [(None, "0001"), (None, "1")]);
}

#[test]
fn a_bad_box_skips_only_itself_named_by_its_place_in_the_file() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let det = dir.path().join("det.json");
    write(
        &det,
        r#"{"000000.png": [{"obj_id": 2, "bbox": [417, 204, 40, 58]}, {"obj_id": 1, "bbox": [700, 500, 50, 50]},
                           {"obj_id": 1, "bbox": [434, 189, 120, 103], "score": 0.5}]}"#,
    );
    let out = dir.path().join("out");
    let cfg = config(ImageSource::File(image(0)), camera(), BoxInput::Detections(det), out.clone());
    let done = predict(&est, &ds, &cfg).expect("predict");
    assert_eq!((done.done, done.objects, done.skipped.len()), (1, 2, 0), "{done:?}");
    let errors: Vec<&str> = done.skipped_detections.iter().map(|s| s.error.as_str()).collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    let said = format!("{}: detection 1 (object 1): bbox", image(0).display());
    assert!(errors[0].starts_with(&said) && errors[0].contains("outside the 640×480 image"), "{errors:?}");
    assert_eq!(summary(&out), done);
}

#[test]
fn the_same_image_under_two_keys_and_a_junk_cam_k_are_refused() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let entry = r#"{"cam_K": [585.0, 0, 330.4, 0, 578.0, 236.2, 0, 0, 1]}"#;
    let cams = dir.path().join("cams.json");
    write(&cams, &format!(r#"{{"000000.png": {entry}, "0": {entry}}}"#));
    let cfg = config(ImageSource::File(image(0)), cams.clone(), object_1_box(), dir.path().join("o1"));
    let err = support::error_of(predict(&est, &ds, &cfg).expect_err("camera aliases"), "malformed");
    let said = format!("{}: entries `000000.png` and `0` both name the image", cams.display());
    assert!(err.starts_with(&said) && err.ends_with("000000.png: keep one"), "{err}");
    let det = dir.path().join("det.json");
    let boxes = r#"[{"obj_id": 1, "bbox": [434, 189, 120, 103]}]"#;
    write(&det, &format!(r#"{{"000000.png": {boxes}, "2/0": {boxes}}}"#));
    let cfg = config(
        ImageSource::File(image(0)),
        camera(),
        BoxInput::Detections(det.clone()),
        dir.path().join("o2"),
    );
    let err = support::error_of(predict(&est, &ds, &cfg).expect_err("detection aliases"), "malformed");
    assert!(err.contains("entries `2/0` and `000000.png` both name the image"), "{err}");
    assert!(!dir.path().join("o1").exists() && !dir.path().join("o2").exists(), "nothing written");
    // Two spellings of one SCENE/IMAGE are one image too, refused as the camera file's are.
    for (a, b) in [("000002/000000", "2/0"), ("2/0", "2/000000")] {
        write(&det, &format!(r#"{{"{a}": {boxes}, "{b}": {boxes}}}"#));
        let out = dir.path().join("o3");
        let cfg =
            config(ImageSource::File(image(0)), camera(), BoxInput::Detections(det.clone()), out.clone());
        let err = support::error_of(predict(&est, &ds, &cfg).expect_err(b), "malformed");
        let said = format!("{}: entries `{a}` and `{b}` name the same image: keep one", det.display());
        assert_eq!(err, said);
        assert!(!out.exists(), "nothing written");
    }

    for junk in [
        r#"[572.4, 0, 325.2, 0, 573.5, 242.0, 0, 0, null, 1]"#,
        r#"[572.4, "0", 0, 325.2, 0, 573.5, 242.0, 0, 0, 1]"#,
    ] {
        write(&cams, &format!(r#"{{"cam_K": {junk}}}"#));
        let err = support::error_of(Cameras::read(&cams).expect_err(junk), "malformed");
        assert!(err.contains("cam_K: expected 9 numbers [fx, 0, cx, 0, fy, cy, 0, 0, 1]"), "{err}");
    }
    // A camera for the upright size of an image stored turned by its EXIF orientation says so.
    let upright = Camera {
        k: dprost::geometry::Intrinsics { fx: 1.0, fy: 1.0, cx: 1.0, cy: 1.0 },
        size: Some((640, 480)),
    };
    let err = upright.check_size(&cams, (480, 640), 6, false).expect_err("turned").to_string();
    assert!(err.contains("stored turned by its EXIF orientation: use --exif-orientation apply"), "{err}");
    // Without a tag that turns it, width and height swapped say the image is turned, not scaled.
    for exif in [1, 3] {
        let err = upright.check_size(&cams, (480, 640), exif, false).expect_err("swapped").to_string();
        let said = "width and height are swapped: the image looks turned by 90° against the camera's frame";
        assert!(err.contains(said) && !err.contains("scale"), "{err}");
    }
    let err = upright.check_size(&cams, (320, 240), 1, false).expect_err("another size").to_string();
    assert!(err.contains("scale fx and cx by 0.5, fy and cy by 0.5"), "{err}");
}

#[test]
fn a_rerun_without_pictures_removes_the_pictures_folder_it_empties() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("out");
    let mut cfg = config(ImageSource::File(image(0)), camera(), object_1_box(), out.clone());
    cfg.pictures = true;
    predict(&est, &ds, &cfg).expect("with pictures");
    assert!(out.join("pictures/000002_000000.png").is_file());
    cfg.pictures = false;
    predict(&est, &ds, &cfg).expect("without");
    assert!(!out.join("pictures").exists(), "the emptied folder goes");
    // One that holds a file of the user's own stays.
    cfg.pictures = true;
    predict(&est, &ds, &cfg).expect("with pictures");
    write(&out.join("pictures/mine.txt"), "mine");
    cfg.pictures = false;
    predict(&est, &ds, &cfg).expect("without");
    assert!(out.join("pictures/mine.txt").is_file() && !out.join("pictures/000002_000000.png").exists());
}

#[test]
fn the_temporary_files_of_a_run_cut_off_go_at_the_next_start() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("out");
    std::fs::create_dir_all(out.join("pictures")).expect("mkdir");
    earlier_summary(&out, &["gone.json", "pictures/gone.png"], false);
    let temps = ["gone.json.tmp", "pictures/gone.png.tmp", "summary.json.tmp", "results_bop19.csv.tmp"];
    for tmp in temps.iter().chain(&["notes.tmp"]) {
        write(&out.join(tmp), "cut off");
    }
    let cfg = config(ImageSource::File(image(0)), camera(), object_1_box(), out.clone());
    predict(&est, &ds, &cfg).expect("predict");
    for tmp in temps {
        assert!(!out.join(tmp).exists(), "{tmp} removed");
    }
    assert!(out.join("notes.tmp").is_file(), "a file of the user's own stays");
}

#[test]
fn cli_exit_codes_warnings_and_ctrl_c_of_predict_on_awkward_inputs() {
    let dir = tempfile::tempdir().expect("tmp");
    let root = support::tiny_run(dir.path());
    let boxed = ["--box", "1:434,189,120,103"];
    let run_in = |cwd: &Path, args: &[&dyn AsRef<std::ffi::OsStr>]| {
        let mut args = predict_args(&root, args);
        if !args.iter().any(|a| a == "--detections") {
            args.extend(boxed.iter().map(std::ffi::OsString::from));
        }
        let ran = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
            .args(args)
            .current_dir(cwd)
            .output()
            .expect("run dprost");
        (ran.status.code(), String::from_utf8_lossy(&ran.stderr).into_owned())
    };
    // From inside the scene folder, the image is the same BOP image.
    let out = dir.path().join("inside");
    let (code, stderr) = run_in(
        &scene_dir(),
        &[&"--image", &"rgb/000000.png", &"--camera", &"scene_camera.json", &"--out", &out],
    );
    assert_eq!(code, Some(0), "{stderr}");
    assert!(out.join("000002_000000.json").is_file());
    // A bad box among good ones: the others are refined, exit 8.
    let det = dir.path().join("det.json");
    write(
        &det,
        r#"{"000000.png": [{"obj_id": 1, "bbox": [700, 500, 50, 50]}, {"obj_id": 1, "bbox": [434, 189, 120, 103]}]}"#,
    );
    let out = dir.path().join("det");
    let (code, stderr) = run_in(
        dir.path(),
        &[&"--image", &image(0), &"--camera", &camera(), &"--detections", &det, &"--out", &out],
    );
    assert_eq!(code, Some(8), "{stderr}");
    assert!(
        stderr.contains("detection 0 (object 1): bbox") && stderr.contains("1 detection skipped"),
        "{stderr}"
    );
    let said = format!("skipped a detection, not its image: {}: detection 0", image(0).display());
    assert!(
        stderr.contains(&said) && !stderr.contains(&format!("skipped {}", image(0).display())),
        "{stderr}"
    );
    assert_eq!(support::csv_poses(&out.join("results_bop19.csv")).len(), 1);
    // A camera of a fraction of a pixel gives a degenerate pose: written, and warned of.
    let tiny = dir.path().join("tiny.json");
    write(&tiny, r#"{"fx": 1e-9, "fy": 1e-9, "cx": 330.4, "cy": 236.2}"#);
    let (code, stderr) =
        run_in(dir.path(), &[&"--image", &image(0), &"--camera", &tiny, &"--out", &dir.path().join("tiny")]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("under the object's radius") && stderr.contains("detection 0 (object 1)"),
        "{stderr}"
    );
    assert!(stderr.contains("so the camera would be inside the object (or the object behind"), "{stderr}");
    // The final line names the CSV and the summary alike: absolute, without `..`.
    std::fs::create_dir_all(dir.path().join("sub")).expect("mkdir");
    let mut args =
        predict_args(&root, &[&"--image", &image(0), &"--camera", &camera(), &"--out", &"sub/../rel"]);
    args.extend(os(&[&boxed[0], &boxed[1]]));
    let ran = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(args)
        .current_dir(dir.path())
        .output()
        .expect("run dprost");
    let stdout = String::from_utf8_lossy(&ran.stdout);
    let rel = dir.path().join("rel");
    let said = format!(
        "wrote {} and {}",
        rel.join("results_bop19.csv").display(),
        rel.join("summary.json").display()
    );
    assert!(ran.status.success() && stdout.contains(&said), "{stdout}");
    assert!(stdout.starts_with("1 pose in 1 of 1 image (0 skipped) in "), "{stdout}");
    // Another scene's scene_camera.json for a BOP image is warned of.
    let other = dir.path().join("000001");
    std::fs::create_dir_all(&other).expect("mkdir");
    std::fs::copy(scene_dir().join("scene_camera.json"), other.join("scene_camera.json")).expect("copy");
    let cam = other.join("scene_camera.json");
    let (code, stderr) =
        run_in(dir.path(), &[&"--image", &image(0), &"--camera", &cam, &"--out", &dir.path().join("other")]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("is an image of BOP scene 2") && stderr.contains("scene_camera.json of scene 1"),
        "{stderr}"
    );
    // Pictures that would replace their photos: exit 2 before any image.
    let w = dir.path().join("w");
    std::fs::create_dir_all(w.join("pictures")).expect("mkdir");
    std::fs::copy(image(0), w.join("pictures/frame.png")).expect("copy");
    let (code, stderr) = run_in(
        dir.path(),
        &[&"--images", &w.join("pictures"), &"--camera", &camera(), &"--out", &w, &"--pictures"],
    );
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("is one of this run's inputs"), "{stderr}");

    // Ctrl-C while an image is read (a pipe that nobody writes holds it): exit 130, saying what is kept,
    // and the run's temporary files are gone.
    let fifo = dir.path().join("frame.png");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().expect("mkfifo").success());
    let out = dir.path().join("stopped");
    std::fs::create_dir_all(&out).expect("mkdir");
    write(&out.join("frame.json.tmp"), "as a write cut off leaves it");
    let mut args = predict_args(&root, &[&"--image", &fifo, &"--camera", &camera(), &"--out", &out]);
    args.extend(os(&[&boxed[0], &boxed[1]]));
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(args)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn dprost");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    while !out.join("summary.json").is_file() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(out.join("summary.json").is_file(), "the run writes its summary first");
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let done = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("Ctrl-C: exiting at once; the images done so far have their files in"),
        "{stderr}"
    );
    assert!(!out.join("frame.json.tmp").exists(), "the run's temporary files are removed");
    assert!(!summary(&out).finished);
    let (code, stderr) = run_in(dir.path(), &[&"--image", &image(0), &"--camera", &camera(), &"--out", &out]);
    assert_eq!(code, Some(0), "the same folder again: {stderr}");
}

/// A PNG that holds its header, `w`×`h` RGB8, and no pixel data: what a forged or corrupt header is.
fn png_header_only(w: u32, h: u32) -> Vec<u8> {
    fn crc(bytes: &[u8]) -> u32 {
        let mut c = !0u32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            }
        }
        !c
    }
    let chunk = |kind: &[u8], data: &[u8]| {
        let body = [kind, data].concat();
        [&(data.len() as u32).to_be_bytes()[..], &body, &crc(&body).to_be_bytes()].concat()
    };
    let ihdr = [&w.to_be_bytes()[..], &h.to_be_bytes(), &[8, 2, 0, 0, 0]].concat();
    // A zlib stream of one zero byte: the first row's filter byte, and no pixel.
    let idat = chunk(b"IDAT", &[0x78, 0x9c, 0x63, 0x00, 0x00, 0x00, 0x01, 0x00, 0x01]);
    [&b"\x89PNG\r\n\x1a\n"[..], &chunk(b"IHDR", &ihdr), &idat, &chunk(b"IEND", &[])].concat()
}

#[test]
fn an_image_whose_header_declares_too_many_pixels_or_another_size_is_refused_before_decoding() {
    let ds = dataset();
    let est = estimator(&ds);
    let dir = tempfile::tempdir().expect("tmp");
    // 60000 × 60000 RGB, 10 GB decoded, from a file of 66 bytes: refused from its header, not allocated.
    let huge = dir.path().join("huge.png");
    std::fs::write(&huge, png_header_only(60_000, 60_000)).expect("write");
    let err = support::error_of(decode(&huge, ExifOrientation::Ignore).expect_err("huge"), "malformed");
    assert!(
        err.contains("its header declares 60000×60000 pixels, 10299 MiB decoded, over the 512 MiB"),
        "{err}"
    );
    // The camera's size refuses an image before its pixels are decoded: this header-only file would fail
    // to decode (no pixel data), so the size error shows that nothing was decoded first.
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).expect("mkdir");
    std::fs::write(frames.join("big.png"), png_header_only(2000, 1500)).expect("write");
    let checked = decode_checked(&frames.join("big.png"), ExifOrientation::Ignore, &|size, exif| {
        assert_eq!((size, exif), ((2000, 1500), 1));
        Err(dprost::Error::argument("check", "refused from the header"))
    });
    assert!(checked.expect_err("refused").to_string().contains("refused from the header"));
    let cfg = config(ImageSource::Dir(frames.clone()), camera(), no_boxes(), dir.path().join("out"));
    let done = predict(&est, &ds, &cfg).expect("predict");
    let skipped: Vec<&str> = done.skipped.iter().map(|s| s.error.as_str()).collect();
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert!(
        skipped[0].contains("this one is 2000×1500"),
        "the camera's size, not a decode error: {skipped:?}"
    );
}
