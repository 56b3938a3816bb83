//! `dprost predict`: poses of the boxed objects in your own images, from a trained run.

use super::eval_run::SlotArg;
use super::Outcome;
use anyhow::Context;
use clap::{ArgGroup, Args, ValueEnum};
use dprost::geometry::BBox;
use dprost::inference::{check_batch_size, ModelFiles, ObjectBox, PoseEstimator};
use dprost::run::checkpoint::Slot;
use dprost::run::load::ModelSource;
use dprost::util::signal::ctrlc_flag;
use dprost::workflow::predict::decode::ExifOrientation;
use dprost::workflow::predict::inputs::{BoxInput, ImageSource};
use dprost::workflow::predict::{predict, PredictConfig, SUMMARY_JSON};
use std::path::PathBuf;

/// Arguments of `dprost predict`.
#[derive(Args)]
#[command(group(ArgGroup::new("input").required(true).args(["image", "images", "list"])))]
#[command(group(ArgGroup::new("box_source").required(true).args(["detections", "boxes"])))]
#[command(
    after_help = "Exit status: 0 when every image was done, 8 when some images or detections were skipped \
                        (each is reported, and listed in OUT/summary.json), 5 when no image could be done; an \
                        error that stops the run exits with its kind's code (2 a bad flag or value, or an \
                        output that would write over an input or a file predict did not write, 3 a missing \
                        file, 4 a malformed one, 6 a run folder without the checkpoint); Ctrl-C exits at \
                        once with 130."
)]
pub struct PredictArgs {
    /// The training run folder whose checkpoint is used (see --slot). Several (`--run runs/lm/obj_*`, or the
    /// flag repeated) for models of different objects, as LINEMOD's one run per object: each box is refined by
    /// the run of its object.
    #[arg(long, value_name = "RUN_DIR", num_args = 1.., required = true)]
    run: Vec<PathBuf>,
    /// Which checkpoint of --run.
    #[arg(long, value_enum, default_value = "best")]
    slot: SlotArg,
    /// One image (PNG or JPEG).
    #[arg(long, value_name = "FILE")]
    image: Option<PathBuf>,
    /// Every .png, .jpg and .jpeg image of a folder, in name order.
    #[arg(long, value_name = "DIR")]
    images: Option<PathBuf>,
    /// A text file with one image path a line (relative to the file's folder).
    #[arg(long, value_name = "FILE")]
    list: Option<PathBuf>,
    /// The camera: {"fx", "fy", "cx", "cy"} (BOP camera.json), a scene_camera.json entry {"cam_K": [...]}, or
    /// an object of those keyed by image name, stem, image id (a scene_camera.json) or SCENE/IMAGE.
    #[arg(long, value_name = "FILE")]
    camera: PathBuf,
    /// 2-D detections: the BOP'22 list (matched to SCENE/rgb/IMAGE.png files by scene and image id) or a
    /// GDR-Net map keyed by 'SCENE/IMAGE' or by image name; every detection of an image is refined.
    #[arg(long, value_name = "FILE")]
    detections: Option<PathBuf>,
    /// A box to refine in every image: object id, then x,y,w,h in pixels (repeatable).
    #[arg(long = "box", value_name = "OBJ:x,y,w,h", value_parser = parse_box)]
    boxes: Vec<ObjectBox>,
    /// The output folder: one JSON per image, results_bop19.csv, summary.json, pictures/.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Use only the first N stages of the cascade.
    #[arg(long, value_name = "N")]
    stages: Option<usize>,
    /// Draw each image with the model's contour at the final pose into OUT/pictures/.
    #[arg(long)]
    pictures: bool,
    /// An image's EXIF orientation tag (phone and camera JPEGs): ignore = use the pixels as stored (as PIL
    /// and the BOP toolkit do), apply = turn the image upright first (as OpenCV's imread does); the camera
    /// and the boxes must be in the frame chosen.
    #[arg(long, value_enum, value_name = "MODE", default_value = "ignore")]
    exif_orientation: ExifArg,
    /// Crops per forward pass, 1 to 4096 (checked before any model loads): the boxes of consecutive images
    /// fill a batch (on the CPU the poses are the same at any size, and the same as `eval --run` gives).
    #[arg(long, default_value_t = 16)]
    batch_size: usize,
    /// The BOP dataset the run was trained on, for the objects' models [default: the (first) run config's
    /// data.root].
    #[arg(long, value_name = "DIR")]
    dataset: Option<PathBuf>,
    /// The reference features [default: the run config's data.reference_dir].
    #[arg(long, value_name = "DIR")]
    references: Option<PathBuf>,
    /// The device: cpu or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// `--exif-orientation`.
#[derive(Clone, Copy, ValueEnum)]
enum ExifArg {
    Ignore,
    Apply,
}

/// Parses `OBJ:x,y,w,h`.
fn parse_box(text: &str) -> Result<ObjectBox, String> {
    let bad = || format!("'{text}': expected OBJ:x,y,w,h (an object id, then four numbers in pixels)");
    let (obj, rest) = text.split_once(':').ok_or_else(bad)?;
    let obj_id: u32 = obj.trim().parse().map_err(|_| bad())?;
    let v: Vec<f64> =
        rest.split(',').map(|s| s.trim().parse()).collect::<Result<_, _>>().map_err(|_| bad())?;
    let [x, y, w, h] = v[..] else { return Err(bad()) };
    Ok(ObjectBox::new(obj_id, BBox { x, y, w, h }))
}

/// Runs `dprost predict`.
pub fn run(args: PredictArgs) -> anyhow::Result<Outcome> {
    check_batch_size(args.batch_size)?;
    let device = dprost::backend::device_named(&args.device, "--device")?;
    let slot = match args.slot {
        SlotArg::Best => Slot::Best,
        SlotArg::Last => Slot::Last,
    };
    let files: Vec<ModelFiles> = args
        .run
        .iter()
        .map(|dir| ModelFiles {
            source: ModelSource::Run { dir: dir.clone(), slot },
            dataset: args.dataset.clone(),
            references: args.references.clone(),
        })
        .collect();
    let runs = args.run.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ");
    let (estimator, dataset) =
        PoseEstimator::open_set(&files, &device).with_context(|| format!("loading the model of {runs}"))?;
    estimator.refiner().check_fits(args.batch_size, &device)?;
    let images = match (args.image, args.images, args.list) {
        (Some(file), _, _) => ImageSource::File(file),
        (None, Some(dir), _) => ImageSource::Dir(dir),
        (None, None, Some(list)) => ImageSource::List(list),
        (None, None, None) => anyhow::bail!("give --image FILE, --images DIR or --list FILE"),
    };
    let boxes = match args.detections {
        Some(file) => BoxInput::Detections(file),
        None => BoxInput::Boxes(args.boxes),
    };
    let cfg = PredictConfig {
        images,
        camera: args.camera,
        boxes,
        out: args.out,
        stages: args.stages,
        pictures: args.pictures,
        batch_size: args.batch_size,
        exif_orientation: match args.exif_orientation {
            ExifArg::Ignore => ExifOrientation::Ignore,
            ExifArg::Apply => ExifOrientation::Apply,
        },
        stop: ctrlc_flag()?,
    };
    let out = cfg.out.clone();
    cfg.stop.set_exit_note(move || {
        format!(
            "the images done so far have their files in {}, which its {SUMMARY_JSON} lists with \"finished\": \
             false (the next predict there removes them); the same command (`{}`) starts again",
            out.display(),
            super::command_line()
        )
    });
    let summary = predict(&estimator, &dataset, &cfg)?;
    println!(
        "{} in {} of {} ({} skipped) in {:.2} s: {:.2} images/s; wrote {} and {}",
        super::count(summary.objects as u64, "pose"),
        summary.done,
        super::count(summary.images as u64, "image"),
        summary.skipped.len(),
        summary.seconds,
        summary.images_per_s(),
        summary.csv.display(),
        summary.csv.with_file_name(SUMMARY_JSON).display()
    );
    if !summary.left_out.is_empty() {
        let n: usize = summary.left_out.values().sum();
        let objects: Vec<&u32> = summary.left_out.keys().collect();
        eprintln!("{n} detections of objects that no --run trained ({objects:?}) were left out");
    }
    for (n, one, several) in [
        (summary.skipped.len(), "image", "images"),
        (summary.skipped_detections.len(), "detection", "detections"),
    ] {
        if n > 0 {
            let what = if n == 1 { one } else { several };
            eprintln!("{n} {what} skipped; each reason is above and in summary.json");
        }
    }
    match (summary.done, summary.skipped.len()) {
        (_, 0) if summary.skipped_detections.is_empty() => Ok(Outcome::Done),
        (0, n) => Err(dprost::Error::data(
            "predict",
            format!(
                "none of the {n} images could be used; each reason is above and in {}",
                summary.csv.with_file_name(SUMMARY_JSON).display()
            ),
        )
        .into()),
        _ => Ok(Outcome::Skipped),
    }
}
