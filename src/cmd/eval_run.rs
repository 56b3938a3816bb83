//! `dprost eval --run RUN_DIR [--run RUN_DIR …] | --checkpoint FILE`: evaluate a trained cascade (or several,
//! each for its own objects, as LINEMOD's one model per object) on a split. The flags below are flattened into
//! `dprost eval`'s; `eval.rs` calls [`run`] when one of them is given.

use anyhow::Context;
use clap::{ArgGroup, Args, ValueEnum};
use dprost::bop::{Dataset, GtBox};
use dprost::evaluation::{
    EvalOptions, DETECTION_PNG, RECALL_PNG, REPORT_JSON, REPORT_MD, STAGES_DETECTION_PNG, STAGES_JSON,
    STAGES_PNG, VALIDATION_JSON,
};
use dprost::inference::{load_refiner_set, BoxSource, ModelFiles, RunReportOptions};
use dprost::pictures::PictureOptions;
use dprost::run::checkpoint::Slot;
use dprost::run::load::ModelSource;
use dprost::workflow::eval_run::{
    check_outputs, describe_models, evaluate_as_validation, evaluate_refiner, results_dataset_name,
    with_models_symmetric, EvalRunConfig,
};
use dprost::Error;
use std::path::{Path, PathBuf};

/// The help's heading of the trained model's flags.
const RUN_ONLY_HEADING: &str =
    "Trained model (--run or --checkpoint; these flags apply to it only, not to --estimates)";

/// Which checkpoint of a run.
#[derive(Clone, Copy, ValueEnum)]
pub enum SlotArg {
    /// The checkpoint chosen by validation.
    Best,
    /// The latest checkpoint.
    Last,
}

/// Which GT box `--gt-boxes` uses.
#[derive(Clone, Copy, ValueEnum)]
pub enum GtBoxArg {
    /// `bbox_obj` (the whole projected object), as training uses by default.
    Obj,
    /// `bbox_visib` (its visible part).
    Visib,
}

/// The flags of `dprost eval` for trained models (the `model` group: `--run` or `--checkpoint`), which need
/// one: each of the others is refused with `--estimates` (and listed under their own heading in the help).
#[derive(Args)]
#[command(group(ArgGroup::new("model").args(["run", "checkpoint"])))]
#[command(next_help_heading = RUN_ONLY_HEADING)]
pub struct RunArgs {
    /// A training run directory: evaluate its checkpoint (see --slot). Several (`--run runs/lm/obj_*`, or the
    /// flag repeated) for models of different objects, as LINEMOD's one run per object: each target is refined
    /// by the run of its object, into one report.
    #[arg(long, value_name = "RUN_DIR", num_args = 1.., conflicts_with = "checkpoint")]
    pub run: Vec<PathBuf>,
    /// A checkpoint: a sidecar (checkpoints/best.json, last.json) or a weights .safetensors file.
    #[arg(long, value_name = "FILE")]
    pub checkpoint: Option<PathBuf>,
    /// The training config of --checkpoint [default: config.json of the run holding it].
    #[arg(long, value_name = "FILE", requires = "checkpoint", conflicts_with = "estimates")]
    pub config: Option<PathBuf>,
    /// Which checkpoint of --run.
    #[arg(long, conflicts_with = "estimates", value_enum, default_value = "best")]
    pub slot: SlotArg,
    /// 2-D detections (BOP'22 COCO list or GDR-Net map); the best-scoring one per target is refined.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["gt_boxes", "estimates"])]
    pub detections: Option<PathBuf>,
    /// Refine every detection of --detections in the BOP'24 6D detection task's images (an image's 100
    /// best-scored, of the model's objects), not only the best per target: the results file is then a 6D
    /// detection submission, and the localization scores still take each target's best-scored estimates.
    #[arg(long, requires = "detections", conflicts_with_all = ["gt_boxes", "estimates"])]
    pub every_detection: bool,
    /// Refine from the GT boxes instead of detections.
    #[arg(long, conflicts_with = "estimates")]
    pub gt_boxes: bool,
    /// Score as the end of training scores `validation.test_split` (the "test (best)" table of `dprost train`
    /// and `test` in summary.json, the same numbers): with the validation code, on every GT instance of the
    /// split that the run's config keeps, each from its GT box with the training's box noise; ADD(-S)@0.1d
    /// and Proj2D@5px over all instances, mean RE and TE. Writes OUT/validation.json.
    #[arg(
        long,
        conflicts_with_all = [
            "estimates", "detections", "gt_boxes", "stages", "targets", "detection_images", "symmetric", "vertices", "objects",
            "skip_vsd", "pictures", "box3d", "seed", "batch_size", "dataset_name",
        ]
    )]
    pub as_validation: bool,
    /// Gaussian noise on each GT box corner, as a fraction of the box's w (x) and h (y), as in training: not
    /// clamped to the image, so a box it moves wholly off its image is refused before any work.
    #[arg(long, default_value_t = 0.0, requires = "gt_boxes", conflicts_with = "estimates")]
    pub box_noise: f64,
    /// Which GT box.
    #[arg(long, value_enum, default_value = "obj", requires = "gt_boxes", conflicts_with = "estimates")]
    pub gt_box: GtBoxArg,
    /// Seed of the box noise.
    #[arg(long, conflicts_with = "estimates", default_value_t = 0)]
    pub seed: u64,
    /// Use only the first N stages of the cascade.
    #[arg(long, conflicts_with = "estimates", value_name = "N")]
    pub stages: Option<usize>,
    /// Crops per forward pass: the targets of consecutive images fill a batch (on the CPU the poses are the
    /// same at any size; only the time changes).
    #[arg(long, conflicts_with = "estimates", default_value_t = 16)]
    pub batch_size: usize,
    /// Number of test images drawn into OUT/pictures (0 = none).
    #[arg(long, conflicts_with = "estimates", default_value_t = 8)]
    pub pictures: usize,
    /// Also draw the 3-D bounding boxes.
    #[arg(long, conflicts_with = "estimates")]
    pub box3d: bool,
    /// The device: cpu or cuda:N.
    #[arg(long, conflicts_with = "estimates", default_value = "cpu")]
    pub device: String,
    /// The dataset name in the name of the results file that the model's evaluation writes [default: the
    /// dataset folder's name]; an evaluation of --estimates names the dataset by its folder.
    #[arg(long, conflicts_with = "estimates")]
    pub dataset_name: Option<String>,
}

/// `err`, a command line clap refused, with a tip where it gave a flag of a trained model's evaluation with
/// `--estimates`: that the flag applies to `--run`/`--checkpoint` only.
pub fn with_run_only_tip(mut err: clap::Error) -> clap::Error {
    use clap::error::{ContextKind, ContextValue, ErrorKind};
    if err.kind() != ErrorKind::ArgumentConflict {
        return err;
    }
    let texts = |value: Option<&ContextValue>| match value {
        Some(ContextValue::String(text)) => vec![text.clone()],
        Some(ContextValue::Strings(texts)) => texts.clone(),
        _ => Vec::new(),
    };
    let given =
        texts(err.get(ContextKind::InvalidArg)).into_iter().chain(texts(err.get(ContextKind::PriorArg)));
    let flags: Vec<String> = given.filter_map(|t| t.split(' ').next().map(str::to_string)).collect();
    let run_only: Vec<String> = RunArgs::augment_args(clap::Command::new("eval"))
        .get_arguments()
        .filter(|a| !["run", "checkpoint"].contains(&a.get_id().as_str()))
        .filter_map(|a| a.get_long().map(|long| format!("--{long}")))
        .collect();
    let flag = flags.iter().find(|f| run_only.contains(f));
    if let (Some(flag), true) = (flag, flags.iter().any(|f| f == "--estimates")) {
        let tip = format!(
            "{flag} applies to --run/--checkpoint only (a trained model's evaluation): --estimates scores \
             results files as they are, so leave {flag} out (`dprost help eval` lists these flags under \
             \"Trained model\")"
        );
        err.insert(ContextKind::Suggested, ContextValue::StyledStrs(vec![tip.into()]));
    }
    err
}

impl RunArgs {
    /// Whether a trained model was asked for.
    pub fn is_set(&self) -> bool {
        !self.run.is_empty() || self.checkpoint.is_some()
    }
}

/// Evaluates the trained model of `args` on `split` of `dataset`, scoring with `eval`, into `out`.
pub fn run(dataset: &Path, split: &str, out: &Path, eval: EvalOptions, args: &RunArgs) -> anyhow::Result<()> {
    if args.as_validation {
        return run_as_validation(dataset, split, out, args);
    }
    let boxes = match (&args.detections, args.gt_boxes) {
        (Some(file), _) if args.every_detection => {
            BoxSource::EveryDetection { detections: file.clone(), images: eval.detection_images.clone() }
        }
        (Some(file), _) => BoxSource::Detections(file.clone()),
        (None, true) => BoxSource::Gt {
            kind: match args.gt_box {
                GtBoxArg::Obj => GtBox::BboxObj,
                GtBoxArg::Visib => GtBox::BboxVisib,
            },
            noise: args.box_noise,
            seed: args.seed,
        },
        (None, false) => {
            return Err(Error::config(
                "--detections",
                "dprost eval of a trained model needs boxes: --detections FILE or --gt-boxes",
            )
            .into())
        }
    };
    let ds = Dataset::open(dataset)?;
    let files: Vec<ModelFiles> = model_sources(args)?.into_iter().map(ModelFiles::of).collect();
    let mut cfg = EvalRunConfig {
        split: split.to_string(),
        boxes,
        batch_size: args.batch_size,
        stages: args.stages,
        pictures: args.pictures,
        picture_options: PictureOptions { box3d: args.box3d, ..PictureOptions::default() },
        report: RunReportOptions {
            method: "dprost".into(),
            dataset_name: results_dataset_name(dataset, args.dataset_name.as_deref())?,
            model: describe_models(&files),
            eval,
        },
    };
    check_outputs(&cfg, out)?;
    let device = dprost::backend::device_named(&args.device, "--device")?;
    let refiner = load_refiner_set(&files, &ds, &device, args.batch_size)?;
    cfg.report.eval = with_models_symmetric(cfg.report.eval, &refiner, &ds)?;
    let result = evaluate_refiner(&refiner, &ds, &cfg, out)?;
    print!("{}", result.report.to_markdown());
    println!("\n{}", result.run.to_markdown());
    println!(
        "wrote {}, {}, {} and {}",
        result.run.csv.display(),
        out.join(REPORT_JSON).display(),
        out.join(REPORT_MD).display(),
        out.join(STAGES_JSON).display()
    );
    print_curve_files(out);
    if let Some(index) = &result.pictures {
        println!("pictures: {}", index.display());
    }
    Ok(())
}

/// The models of `args`: its runs' checkpoints of `--slot`, or its checkpoint file.
fn model_sources(args: &RunArgs) -> anyhow::Result<Vec<ModelSource>> {
    let slot = match args.slot {
        SlotArg::Best => Slot::Best,
        SlotArg::Last => Slot::Last,
    };
    Ok(match (&args.run[..], &args.checkpoint) {
        ([], Some(file)) => vec![ModelSource::Checkpoint { file: file.clone(), config: args.config.clone() }],
        ([], None) => return Err(Error::config("--run", "give --run RUN_DIR or --checkpoint FILE").into()),
        (dirs, _) => dirs.iter().map(|dir| ModelSource::Run { dir: dir.clone(), slot }).collect(),
    })
}

/// `dprost eval --as-validation`: scores the one model of `args` on `split` of `dataset` as the end of its
/// training scores its test split, prints the table `dprost train` prints and writes `validation.json`.
fn run_as_validation(dataset: &Path, split: &str, out: &Path, args: &RunArgs) -> anyhow::Result<()> {
    let mut sources = model_sources(args)?;
    if sources.len() > 1 {
        return Err(Error::config(
            "--as-validation",
            "scores one model, as its training did: give one --run RUN_DIR or --checkpoint FILE",
        )
        .into());
    }
    let files = [ModelFiles::of(sources.remove(0))];
    let device = dprost::backend::device_named(&args.device, "--device")?;
    let model = describe_models(&files);
    let scored = evaluate_as_validation(&files[0].source, &model, dataset, split, &device, out)
        .with_context(|| format!("scoring the model of {}", files[0].name().display()))?;
    println!(
        "{model} on split '{split}', {} instances, scored as its training's validation:",
        scored.instances
    );
    super::train::print_scores(split, &scored.scores);
    super::train::print_symmetric(&scored.symmetric);
    println!("wrote {}", out.join(VALIDATION_JSON).display());
    Ok(())
}

/// Prints where a trained model's evaluation in `out` put its curves (the demo's too).
pub(super) fn print_curve_files(out: &Path) {
    let file = |name: &str| out.join(name).display().to_string();
    println!("recall curves: {} and {}", file(RECALL_PNG), file(STAGES_PNG));
    println!("6D detection AP curves: {} and {}", file(DETECTION_PNG), file(STAGES_DETECTION_PNG));
}
