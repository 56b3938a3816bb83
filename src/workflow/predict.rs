//! `dprost predict`: a trained model on your own images. Each image is read with its camera and boxes and
//! zoomed in on ([`PoseEstimator::prepare`]), and the crops are refined in batches that span images
//! ([`ImageBatcher`]); one JSON per image, a BOP19 CSV for all and, when asked, an overlay per image are
//! written, every output path checked first (in `outputs`). An image that cannot be used (it does not decode
//! or is cut off, its camera or all of its boxes are wrong, its camera is for another image size) is
//! reported and skipped, as is a box outside its image alone, and the others go on; running out of device
//! memory stops the run, naming `--batch-size`.

pub mod decode;
pub mod inputs;
mod outputs;

use crate::backend::memory::{is_out_of_memory, name_sizes_on_out_of_memory};
use crate::bop::{Dataset, ModelSet};
use crate::draw::{contour_overlay, Overlay};
use crate::error::{Error, Result};
use crate::evaluation::{write_results_csv, Estimate};
use crate::geometry::{BBox, Intrinsics, Pose};
use crate::inference::{
    check_batch_size, is_mostly_outside, is_tiny_box, warn_mostly_outside, warn_tiny_box, ImageBatcher,
    ImageEstimate, ImageOptions, ObjectBox, PoseEstimator, PoseRefiner, PreparedImage, TimingRow,
    BATCH_SIZE_FLAG, PREFETCH_IMAGES,
};
use crate::render::PreparedMesh;
use crate::util::fs::{create_dir_all, remove_file_if_exists, tmp_path, write_json_atomic, write_png};
use crate::util::lock::FolderLock;
use crate::util::prefetch::for_each_prefetched;
use crate::util::signal::StopFlag;
use decode::{decode_checked, describe, Decoded, ExifOrientation};
use inputs::{check_given, list_images, BoxInput, Boxes, Cameras, ImageRef, ImageSource};
use outputs::{
    check_output_folder, check_planned_outputs, input_files, planned_files, remove_earlier_outputs, PICTURES,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What [`predict`] runs on and writes.
#[derive(Debug, Clone)]
pub struct PredictConfig {
    /// The images.
    pub images: ImageSource,
    /// The camera file (see [`Cameras::read`]).
    pub camera: PathBuf,
    /// The boxes.
    pub boxes: BoxInput,
    /// The output folder.
    pub out: PathBuf,
    /// Keep only the first this many stages (`None` = all).
    pub stages: Option<usize>,
    /// Draw an overlay per image into `out/pictures/`.
    pub pictures: bool,
    /// Crops per forward pass, 1 to [`crate::inference::MAX_BATCH_SIZE`]; the crops of consecutive images fill
    /// a batch (on the CPU the poses do not depend on it).
    pub batch_size: usize,
    /// Use the pixels as stored or turned upright by the file's EXIF orientation.
    pub exif_orientation: ExifOrientation,
    /// The Ctrl-C flag (`util::signal::ctrlc_flag`): an exit at once removes the temporary files of the
    /// writes this run has under way.
    pub stop: StopFlag,
}

/// The name of the BOP19 results file in the output folder.
pub const RESULTS_CSV: &str = "results_bop19.csv";

/// The name of the run's summary in the output folder.
pub const SUMMARY_JSON: &str = "summary.json";

/// One pose as the per-image JSON holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StagePose {
    /// 0 = the initial pose from the box, i = after stage i.
    pub stage: usize,
    /// Rotation, row-major, model → camera.
    #[serde(rename = "R")]
    pub r: [f64; 9],
    /// Translation, mm.
    pub t: [f64; 3],
}

impl StagePose {
    fn new(stage: usize, p: &Pose) -> Self {
        StagePose { stage, r: p.r_row_major(), t: [p.t.x, p.t.y, p.t.z] }
    }
}

/// One object of the per-image JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectRecord {
    /// Object id.
    pub obj_id: u32,
    /// The box's score.
    pub score: f64,
    /// The box it was refined from, [x, y, w, h].
    pub bbox: [f64; 4],
    /// The final rotation, row-major.
    #[serde(rename = "R")]
    pub r: [f64; 9],
    /// The final translation, mm.
    pub t: [f64; 3],
    /// The initial pose and the pose after each stage.
    pub stages: Vec<StagePose>,
}

/// Where an image's time went, ms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageTiming {
    /// Reading and decoding the image.
    pub read_ms: f64,
    /// Squaring the boxes and resampling the crops.
    pub crop_ms: f64,
    /// The forward passes, all stages.
    pub refine_ms: f64,
    /// The sum of the three.
    pub total_ms: f64,
    /// Each stage's parts.
    pub stages: Vec<TimingRow>,
}

/// The per-image JSON `out/NAME.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageRecord {
    /// The image file, absolute, without `.` or `..` (written lossily where it is not UTF-8).
    #[serde(serialize_with = "lossy_path")]
    pub image: PathBuf,
    /// The scene id of the CSV: the BOP scene, else 0.
    pub scene_id: u32,
    /// The image id of the CSV: the BOP image id, else the image's place in the input (from 0).
    pub im_id: u32,
    /// The file's EXIF orientation, 1 to 8 (1 when it has none).
    #[serde(default = "no_orientation")]
    pub exif_orientation: u8,
    /// Whether the image was turned upright by it (`--exif-orientation apply`) before anything else: the
    /// width, height, camera and boxes are then those of the upright image.
    #[serde(default)]
    pub upright: bool,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The intrinsics used.
    pub camera: Intrinsics,
    /// One entry per box.
    pub objects: Vec<ObjectRecord>,
    /// Timings.
    pub timing: ImageTiming,
}

/// EXIF's "no orientation", for records written before the field existed.
fn no_orientation() -> u8 {
    1
}

/// An image, or a detection of one, that was reported and skipped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    /// The image file, as given (written lossily where it is not UTF-8).
    #[serde(serialize_with = "lossy_path")]
    pub image: PathBuf,
    /// Why: the error, which names the image (and the detection).
    pub error: String,
}

/// Writes a path as a string, lossily where it is not UTF-8 (serde refuses such a path).
fn lossy_path<S: serde::Serializer>(path: &Path, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.serialize_str(&path.to_string_lossy())
}

/// What [`predict`] did; also written to `out/summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictSummary {
    /// Images in the input.
    pub images: usize,
    /// Images with results.
    pub done: usize,
    /// Poses written.
    pub objects: usize,
    /// The images that were skipped, with the reason.
    pub skipped: Vec<Skipped>,
    /// The detections that were skipped (a box outside its image), with the reason; the image's others
    /// were refined.
    #[serde(default)]
    pub skipped_detections: Vec<Skipped>,
    /// Wall time of the loop over images, seconds.
    pub seconds: f64,
    /// The BOP19 results file, absolute, without `.` or `..` (the summary lies beside it).
    #[serde(serialize_with = "lossy_path")]
    pub csv: PathBuf,
    /// The per-image files written into the output folder, relative to it (`NAME.json`,
    /// `pictures/NAME.png`): a later run into the same folder removes them first.
    #[serde(default)]
    pub written: Vec<String>,
    /// Detections of objects the run did not train, left out, counted by object id.
    #[serde(default)]
    pub left_out: BTreeMap<u32, usize>,
    /// Whether the run got to its end. The summary written before the first image says `false` and lists
    /// every file the run may write, so that the next run into the folder removes those of one interrupted.
    #[serde(default = "finished_before_the_field")]
    pub finished: bool,
}

/// Summaries written before `finished` existed were written at the end of their run.
fn finished_before_the_field() -> bool {
    true
}

impl PredictSummary {
    /// Images done per second.
    pub fn images_per_s(&self) -> f64 {
        if self.seconds > 0.0 {
            self.done as f64 / self.seconds
        } else {
            0.0
        }
    }
}

/// Runs `estimator` on every image of `cfg` and writes the results into `cfg.out`. Errors that concern every
/// image (the image list, the camera or detections file as a whole, `--stages`, a `--box` that cannot be
/// refined, an output that would write over an input, a file predict did not write or a folder) stop before
/// any image; an error of one image skips it, and one of a detection (a box outside its image) skips that
/// detection (logged, and listed in the summary).
pub fn predict<R: PoseRefiner>(
    estimator: &PoseEstimator<R>,
    dataset: &Dataset,
    cfg: &PredictConfig,
) -> Result<PredictSummary> {
    check_batch_size(cfg.batch_size)?;
    let batcher = ImageBatcher::new(estimator, cfg.batch_size, cfg.stages)?;
    let images = list_images(&cfg.images)?;
    check_given("--camera", &cfg.camera)?;
    let cameras = Cameras::read(&cfg.camera)?;
    cameras.check_one_entry_each(&images)?;
    if let BoxInput::Detections(path) = &cfg.boxes {
        check_given("--detections", path)?;
    }
    let boxes = Boxes::read(&cfg.boxes)?;
    if let BoxInput::Detections(path) = &cfg.boxes {
        boxes.check_one_entry_each(path, &images)?;
        if images.iter().all(|i| boxes.get(i).is_empty()) {
            tracing::warn!(
                "no detection of {} names one of the {} images (by name, stem, SCENE/IMAGE or BOP scene and \
                 image id): no image gets a pose",
                path.display(),
                images.len()
            );
        }
    }
    if let BoxInput::Boxes(list) = &cfg.boxes {
        for b in list {
            let [x, y, w, h] = [b.bbox.x, b.bbox.y, b.bbox.w, b.bbox.h];
            estimator.check_box(b, &format!("--box {}:{x},{y},{w},{h}", b.obj_id), None)?;
        }
    }
    check_output_folder(&cfg.out)?;
    let planned = planned_files(&images, cfg.pictures);
    let inputs = input_files(cfg, &images);
    check_planned_outputs(&cfg.out, &planned, &inputs)?;
    let _lock = FolderLock::acquire(
        &cfg.out,
        "another dprost predict is writing into this folder; wait for it or choose another --out",
    )?
    .removing_file();
    remove_earlier_outputs(&cfg.out, &inputs)?;
    if cfg.pictures {
        create_dir_all(&cfg.out.join(PICTURES))?;
    }
    let temps: Vec<PathBuf> = planned
        .iter()
        .map(String::as_str)
        .chain([SUMMARY_JSON, RESULTS_CSV])
        .map(|name| tmp_path(&cfg.out.join(name)))
        .collect();
    let remove_temps = move |exit: &dyn Fn()| {
        for tmp in &temps {
            // The process ends next: a file that cannot be removed stays for the next run to remove.
            let _ = remove_file_if_exists(tmp);
        }
        exit();
    };
    let inputs = Inputs { images: &images, cameras: &cameras, boxes: &boxes };
    cfg.stop
        .with_exit_cleanup(remove_temps, || refine_images(estimator, dataset, cfg, batcher, &inputs, planned))
}

/// What [`predict`] read before the first image.
struct Inputs<'a> {
    images: &'a [ImageRef],
    cameras: &'a Cameras,
    boxes: &'a Boxes,
}

/// Refines every image of `inputs` and writes the results into `cfg.out`, listing the files `planned` (see
/// [`planned_files`]) in the summary written before the first image.
fn refine_images<'a, R: PoseRefiner>(
    estimator: &PoseEstimator<R>,
    dataset: &Dataset,
    cfg: &PredictConfig,
    mut batcher: ImageBatcher<'_, R, Queued<'a>>,
    inputs: &Inputs<'a>,
    planned: Vec<String>,
) -> Result<PredictSummary> {
    let Inputs { images, cameras, boxes } = *inputs;
    let csv = absolute(&cfg.out.join(RESULTS_CSV));
    let started = PredictSummary {
        images: images.len(),
        done: 0,
        objects: 0,
        skipped: Vec::new(),
        skipped_detections: Vec::new(),
        seconds: 0.0,
        csv: csv.clone(),
        written: planned,
        left_out: BTreeMap::new(),
        finished: false,
    };
    write_json_atomic(&cfg.out.join(SUMMARY_JSON), &started)?;
    let mut written = Written::default();
    let bar = crate::util::progress::bar(images.len() as u64, "predict");
    let start = Instant::now();
    let numbered: Vec<(usize, &ImageRef)> = images.iter().enumerate().collect();
    let read = |&(_, image): &(usize, &ImageRef)| {
        let start = Instant::now();
        // An image of another size than its camera's is refused from its header, before its pixels are
        // decoded (a camera entry's own error comes when the image is prepared).
        let check_size = |size, exif| match cameras.get(image) {
            Ok(camera) => {
                let upright = cfg.exif_orientation == ExifOrientation::Apply && exif != 1;
                camera.check_size(&cfg.camera, size, exif, upright)
            }
            Err(_) => Ok(()),
        };
        let decoded = decode_checked(&image.path, cfg.exif_orientation, &check_size);
        (decoded, start.elapsed().as_secs_f64() * 1e3)
    };
    let (mut warned, mut warned_centre, mut warned_scene) = (false, false, false);
    let (mut warned_tiny, mut warned_outside) = (false, false);
    let camera_scene = inputs::camera_scene(&cfg.camera);
    let mut left_out = BTreeMap::new();
    let out_of_memory = |err: Error| {
        if is_out_of_memory(&err) {
            let what = format!("refining the crops of the images in batches of {}", cfg.batch_size);
            name_sizes_on_out_of_memory(err, estimator.refiner().device(), BATCH_SIZE_FLAG, &what)
        } else {
            err
        }
    };
    // The bar's label names the image that each step counts: the one just finished, or skipped.
    let finish = |written: &mut Written, done: Vec<(Queued, ImageEstimate)>| {
        for (queued, est) in done {
            bar.set_message(queued.image.name.clone());
            written.image_done(dataset, cfg, queued, &est);
            bar.inc(1);
        }
    };
    for_each_prefetched(&numbered, PREFETCH_IMAGES, read, |&(n, image), decoded| -> Result<()> {
        let exif = decoded.0.as_ref().map_or(1, |d| d.exif);
        if exif != 1 && cfg.exif_orientation == ExifOrientation::Ignore && !warned {
            warned = true;
            warn_orientation_ignored(image, exif);
        }
        if let (false, Some(camera), Some((scene, _))) = (warned_scene, camera_scene, image.bop) {
            if camera != scene {
                warned_scene = true;
                warn_other_scene_camera(image, scene, &cfg.camera, camera);
            }
        }
        let image_id = inputs::csv_id(image, n);
        let (image_boxes, untrained): (Vec<_>, Vec<_>) =
            boxes.get(image).into_iter().partition(|(_, b)| estimator.object_ids().contains(&b.obj_id));
        for (_, b) in &untrained {
            if left_out.is_empty() {
                warn_untrained(image, b.obj_id, estimator.object_ids());
            }
            *left_out.entry(b.obj_id).or_insert(0) += 1;
        }
        match prepare_image(estimator, cfg, cameras, image_boxes, (n, image), decoded, image_id) {
            Ok((queued, prepared, refused)) => {
                for err in &refused {
                    written.skip_detection(n, image, err);
                }
                if !warned_centre && !queued.camera.centre_inside(queued.size) {
                    warned_centre = true;
                    warn_centre_outside(image, &queued.camera, queued.size);
                }
                if let (false, Some((i, b))) = (warned_tiny, queued.tiny_box) {
                    warned_tiny = true;
                    warn_tiny_box(&detection(i, &b, image), &b.bbox);
                }
                if let (false, Some((i, b))) = (warned_outside, queued.outside_box) {
                    warned_outside = true;
                    warn_mostly_outside(&detection(i, &b, image), &b.bbox, queued.size);
                }
                finish(&mut written, batcher.push(queued, prepared).map_err(out_of_memory)?)
            }
            Err(err) => {
                bar.set_message(format!("{} skipped", image.name));
                written.skip(n, image, &err);
                bar.inc(1);
            }
        }
        Ok(())
    })?;
    finish(&mut written, batcher.finish().map_err(out_of_memory)?);
    bar.finish_and_clear();
    let Written { estimates, skipped, skipped_detections, files, .. } = written;
    let in_order = |mut listed: Vec<(usize, Skipped)>| {
        listed.sort_by_key(|&(n, _)| n);
        listed.into_iter().map(|(_, s)| s).collect::<Vec<Skipped>>()
    };
    let (skipped, skipped_detections) = (in_order(skipped), in_order(skipped_detections));
    write_results_csv(&csv, &estimates)?;
    let summary = PredictSummary {
        images: images.len(),
        done: images.len() - skipped.len(),
        objects: estimates.len(),
        skipped,
        skipped_detections,
        seconds: start.elapsed().as_secs_f64(),
        csv,
        written: files,
        left_out,
        finished: true,
    };
    write_json_atomic(&cfg.out.join(SUMMARY_JSON), &summary)?;
    Ok(summary)
}

/// `path` made absolute, `.` and `..` taken out (as it is where the working folder cannot be read).
fn absolute(path: &Path) -> PathBuf {
    crate::util::fs::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}

/// An image waiting in the batcher: what its JSON, its picture and its CSV rows need.
struct Queued<'a> {
    /// Its place in the input.
    n: usize,
    image: &'a ImageRef,
    /// The CSV's scene and image ids.
    image_id: (u32, u32),
    camera: Intrinsics,
    /// Width and height, pixels.
    size: (u32, u32),
    /// The file's EXIF orientation, and whether the image was turned upright by it.
    exif: u8,
    upright: bool,
    /// The image, kept only when pictures are drawn.
    rgb: Option<image::RgbImage>,
    read_ms: f64,
    /// The place of each box refined (in the order of the crops) in the file's entry of the image, or
    /// among the `--box` flags.
    detections: Vec<usize>,
    /// Its first box under [`crate::inference::TINY_BOX_PX`] on its longer side, and that box's place (as in
    /// `detections`).
    tiny_box: Option<(usize, ObjectBox)>,
    /// Its first box with less than [`crate::inference::MIN_INSIDE_FRACTION`] of its area inside the image,
    /// and that box's place (as in `detections`).
    outside_box: Option<(usize, ObjectBox)>,
}

/// What the images done so far left: the meshes drawn, the CSV rows, the images and detections skipped
/// (with their images' places in the input), the files written (relative to the output folder) and whether
/// a degenerate pose was warned of.
#[derive(Default)]
struct Written {
    meshes: BTreeMap<u32, PreparedMesh>,
    estimates: Vec<Estimate>,
    skipped: Vec<(usize, Skipped)>,
    skipped_detections: Vec<(usize, Skipped)>,
    files: Vec<String>,
    warned_degenerate: bool,
}

impl Written {
    /// Writes an image's JSON (and picture) and keeps its CSV rows; an error there skips the image.
    fn image_done(&mut self, dataset: &Dataset, cfg: &PredictConfig, queued: Queued, est: &ImageEstimate) {
        let rec = record(&queued, est);
        if let Some(err) = non_finite_pose(&rec, &queued.detections) {
            return self.skip(queued.n, queued.image, &err);
        }
        if !self.warned_degenerate {
            if let Some(why) = degenerate_pose(dataset, &rec, &queued.detections) {
                self.warned_degenerate = true;
                tracing::warn!("{why} (said for the first such pose only)");
            }
        }
        let name = &queued.image.name;
        let written = (|| {
            if let Some(rgb) = &queued.rgb {
                let picture = format!("{PICTURES}/{name}.png");
                draw_picture(dataset, &mut self.meshes, &rec, rgb, &cfg.out.join(&picture))?;
                self.files.push(picture);
            }
            let json = format!("{name}.json");
            write_json_atomic(&cfg.out.join(&json), &rec)?;
            self.files.push(json);
            Ok(())
        })();
        if let Err(err) = written {
            return self.skip(queued.n, queued.image, &err);
        }
        let (scene_id, im_id) = queued.image_id;
        let time = rec.timing.total_ms / 1e3;
        self.estimates.extend(rec.objects.iter().map(|o| Estimate {
            scene_id,
            im_id,
            obj_id: o.obj_id,
            score: o.score,
            pose: Pose::from_bop(&o.r, &o.t),
            time,
        }));
    }

    /// Reports and lists the `n`-th input image, which cannot be used.
    fn skip(&mut self, n: usize, image: &ImageRef, err: &Error) {
        let skipped = skipped(image, err);
        tracing::warn!("skipped {}", skipped.error);
        self.skipped.push((n, skipped));
    }

    /// Reports and lists a detection of the `n`-th input image that cannot be refined; the image's others are.
    fn skip_detection(&mut self, n: usize, image: &ImageRef, err: &Error) {
        let skipped = skipped(image, err);
        tracing::warn!(
            "skipped a detection, not its image: {} (the image's other detections are refined)",
            skipped.error
        );
        self.skipped_detections.push((n, skipped));
    }
}

/// How the summary lists `image` (or a detection of it), skipped for `err`: the error, naming the image.
fn skipped(image: &ImageRef, err: &Error) -> Skipped {
    let (path, msg) = (image.path.display().to_string(), err.to_string());
    let error = if msg.contains(&path) { msg } else { format!("{path}: {msg}") };
    Skipped { image: image.path.clone(), error }
}

/// The error of the first object of `rec` whose pose (final or of a stage) is not finite: its box or the
/// camera is so far out of range that the arithmetic overflowed. `detections` gives each object's place in
/// the file (see [`Queued`]).
fn non_finite_pose(rec: &ImageRecord, detections: &[usize]) -> Option<Error> {
    let finite = |r: &[f64; 9], t: &[f64; 3]| r.iter().chain(t).all(|v| v.is_finite());
    let (i, o, t) = rec.objects.iter().enumerate().find_map(|(i, o)| {
        let stage = o.stages.iter().find(|s| !finite(&s.r, &s.t)).map(|s| {
            let name = if s.stage == 0 { "initial".to_string() } else { format!("stage-{}", s.stage) };
            (name, s.t)
        });
        let last = (!finite(&o.r, &o.t)).then(|| ("final".to_string(), o.t));
        stage.or(last).map(|t| (detections.get(i).copied().unwrap_or(i), o, t))
    })?;
    let k = &rec.camera;
    Some(Error::data(
        format!("{}: detection {i} (object {})", rec.image.display(), o.obj_id),
        format!(
            "its {} pose is not finite (t = {:?} mm): the box {:?} or the camera (fx {:?}, fy {:?}, cx {:?}, \
             cy {:?}) is out of range",
            t.0, t.1, o.bbox, k.fx, k.fy, k.cx, k.cy
        ),
    ))
}

/// Why the first object of `rec` whose final pose is degenerate is (its centre nearer to the camera, along
/// the optical axis, than the object's radius, so that the camera would be inside the object; behind the
/// camera, for `t_z` ≤ 0), or `None`. Such a pose comes from a camera or box far out of range (a focal length of a
/// fraction of a pixel, a box far larger than the image); it is finite, so it is written and warned of, as
/// suspect boxes are. `detections` gives each object's place in the file.
fn degenerate_pose(dataset: &Dataset, rec: &ImageRecord, detections: &[usize]) -> Option<String> {
    let (i, o, radius) = rec.objects.iter().enumerate().find_map(|(i, o)| {
        let radius = dataset.radius(o.obj_id).ok()?;
        (o.t[2] < radius).then_some((i, o, radius))
    })?;
    let k = &rec.camera;
    Some(format!(
        "{}: detection {} (object {}): its pose has t_z = {} mm, under the object's radius ({radius:.1} mm), \
         so the camera would be inside the object (or the object behind the camera): the box {:?} or the camera (fx {}, fy {}, cx {}, cy {}) is \
         likely out of range",
        rec.image.display(),
        detections.get(i).copied().unwrap_or(i),
        o.obj_id,
        o.t[2],
        o.bbox,
        k.fx,
        k.fy,
        k.cx,
        k.cy
    ))
}

/// Says, once a run, that `image`'s EXIF orientation `exif` is not applied, and what would apply it.
fn warn_orientation_ignored(image: &ImageRef, exif: u8) {
    tracing::warn!(
        "{}: its EXIF orientation tag says to {} for display; predict uses the pixels as stored (as PIL and the \
         BOP toolkit do), so its camera and boxes must be in that frame; `--exif-orientation apply` turns such \
         images upright first (as OpenCV's imread does); each image's JSON gives its tag",
        image.path.display(),
        describe(exif)
    );
}

/// Says, once a run, that an image's principal point lies outside it: a camera for another image size, or
/// one of a crop.
fn warn_centre_outside(image: &ImageRef, k: &Intrinsics, (w, h): (u32, u32)) {
    tracing::warn!(
        "the principal point (cx, cy) = ({}, {}) of {} lies outside its {w}×{h} image: unless the image is a \
         crop of a larger one, the camera is for another image size (scale fx, fy, cx and cy with the image), \
         and the poses will be wrong (said for the first such image only)",
        k.cx,
        k.cy,
        image.path.display()
    );
}

/// Says, once a run, that the detections of `image` for object `obj_id` (which the run did not train) and of
/// any other object not in `trained` are left out.
fn warn_untrained(image: &ImageRef, obj_id: u32, trained: &[u32]) {
    tracing::warn!(
        "{} has a detection of object {obj_id}, which no --run trained (their objects: {trained:?}): \
         detections of objects the model does not refine are left out, counted by object in summary.json \
         (said for the first only)",
        image.path.display()
    );
}

/// Says, once a run, that the BOP image `image` of scene `scene` takes its camera from `camera`, the
/// `scene_camera.json` of scene `camera_scene`.
fn warn_other_scene_camera(image: &ImageRef, scene: u32, camera: &Path, camera_scene: u32) {
    tracing::warn!(
        "{} is an image of BOP scene {scene}, and its camera comes from {}, the scene_camera.json of scene \
         {camera_scene}: unless both scenes share their camera, give its own scene's (said for the first such \
         image only)",
        image.path.display(),
        camera.display()
    );
}

/// Checks one image, `decoded` with the milliseconds it took, with its camera and boxes (each with its place
/// in the file), and zooms in on its boxes. A box that cannot be refined (outside the image) is left out,
/// its error returned with the image's; the image fails when all of its boxes are such.
fn prepare_image<'a, R: PoseRefiner>(
    estimator: &PoseEstimator<R>,
    cfg: &PredictConfig,
    cameras: &Cameras,
    image_boxes: Vec<(usize, ObjectBox)>,
    (n, image): (usize, &'a ImageRef),
    (decoded, read_ms): (Result<Decoded>, f64),
    image_id: (u32, u32),
) -> Result<(Queued<'a>, PreparedImage, Vec<Error>)> {
    let camera = cameras.get(image)?;
    let Decoded { rgb, exif } = decoded?;
    let size = (rgb.width(), rgb.height());
    let upright = cfg.exif_orientation == ExifOrientation::Apply && exif != 1;
    camera.check_size(&cfg.camera, size, exif, upright)?;
    let camera = camera.k;
    let label = image.path.display().to_string();
    let (mut kept, mut refused) = (Vec::new(), Vec::new());
    for (i, b) in image_boxes {
        let what = format!("{label}: detection {i} (object {})", b.obj_id);
        match estimator.check_box(&b, &what, Some((f64::from(size.0), f64::from(size.1)))) {
            Ok(_) => kept.push((i, b)),
            Err(err) => refused.push(err),
        }
    }
    if kept.is_empty() {
        Error::check_all(label.clone(), std::mem::take(&mut refused))?;
    }
    let boxes: Vec<ObjectBox> = kept.iter().map(|&(_, b)| b).collect();
    let opts = ImageOptions { label, image_id, visuals: false };
    let prepared = estimator.prepare(&rgb, &camera, &boxes, &opts)?;
    let rgb = cfg.pictures.then_some(rgb);
    let first = |suspect: &dyn Fn(&BBox) -> bool| kept.iter().copied().find(|(_, b)| suspect(&b.bbox));
    let tiny_box = first(&is_tiny_box);
    let outside_box = first(&|b| is_mostly_outside(b, size));
    let detections = kept.iter().map(|&(i, _)| i).collect();
    let queued = Queued {
        n,
        image,
        image_id,
        camera,
        size,
        exif,
        upright,
        rgb,
        read_ms,
        detections,
        tiny_box,
        outside_box,
    };
    Ok((queued, prepared, refused))
}

/// How a warning names the `i`-th box `b` of `image`.
fn detection(i: usize, b: &ObjectBox, image: &ImageRef) -> String {
    format!("detection {i} (object {}) of {}", b.obj_id, image.path.display())
}

/// The per-image JSON of an estimate.
fn record(queued: &Queued, est: &ImageEstimate) -> ImageRecord {
    let objects = est
        .objects
        .iter()
        .map(|o| ObjectRecord {
            obj_id: o.obj_id,
            score: o.score,
            bbox: [o.bbox.x, o.bbox.y, o.bbox.w, o.bbox.h],
            r: o.pose.r_row_major(),
            t: [o.pose.t.x, o.pose.t.y, o.pose.t.z],
            stages: o.stages.iter().enumerate().map(|(i, p)| StagePose::new(i, p)).collect(),
        })
        .collect();
    let stages = est.stage_timings.iter().enumerate().map(|(i, t)| TimingRow::new(i + 1, t)).collect();
    let (scene_id, im_id) = queued.image_id;
    ImageRecord {
        image: absolute(&queued.image.path),
        scene_id,
        im_id,
        exif_orientation: queued.exif,
        upright: queued.upright,
        width: queued.size.0,
        height: queued.size.1,
        camera: queued.camera,
        objects,
        timing: ImageTiming {
            read_ms: queued.read_ms,
            crop_ms: est.crop_ms,
            refine_ms: est.refine_ms,
            total_ms: queued.read_ms + est.crop_ms + est.refine_ms,
            stages,
        },
    }
}

/// Draws each object's contour at its final pose over the image (blue; with two or more objects, the colour
/// of each object's id and the id beside each contour) and writes the PNG to `path`.
fn draw_picture(
    dataset: &Dataset,
    meshes: &mut BTreeMap<u32, PreparedMesh>,
    rec: &ImageRecord,
    rgb: &image::RgbImage,
    path: &Path,
) -> Result<()> {
    for o in &rec.objects {
        if let std::collections::btree_map::Entry::Vacant(e) = meshes.entry(o.obj_id) {
            e.insert(PreparedMesh::new(dataset.model(o.obj_id, ModelSet::Models)?.as_ref())?);
        }
    }
    let items: Vec<Overlay> = rec
        .objects
        .iter()
        .map(|o| Overlay {
            obj_id: o.obj_id,
            mesh: &meshes[&o.obj_id],
            box3d: None,
            gt: None,
            pred: Some(Pose::from_bop(&o.r, &o.t)),
        })
        .collect();
    write_png(path, &contour_overlay(rgb, &rec.camera, &items, 2)?)
}
