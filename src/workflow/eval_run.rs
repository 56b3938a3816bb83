//! The whole evaluation of a refiner on a split: samples, batched refinement, results, report and pictures.

use crate::backend::memory::name_sizes_on_out_of_memory;
use crate::bop::check::{check_images, check_models, ImageCheck};
use crate::bop::{Dataset, ModelSet, Split};
use crate::config::SplitConfig;
use crate::data::{check_training_images, SymmetricSet, TrainingSet};
use crate::error::{Error, Result};
use crate::evaluation::{
    begin_evaluation, check_out_dir, check_out_entries, check_plain_name, finish_evaluation,
    publish_evaluation, remove_earlier_evaluation, trained_evaluation_files, EvalOptions, Report,
    PICTURES_DIR, PICTURES_INDEX, VALIDATION_JSON,
};
use crate::geometry::BBox;
use crate::inference::results::{
    check_finite_poses, results_file_name, write_run_outputs, RunReport, RunReportOptions,
};
use crate::inference::runner::{run, RunOptions};
use crate::inference::targets::{build_targets, BoxSource, RefineTarget};
use crate::inference::trained::TrainedRefiner;
use crate::inference::{is_tiny_box, warn_tiny_box, ModelFiles, PoseRefiner, RefinerSet, BATCH_SIZE_FLAG};
use crate::pictures::{check_replaceable, pick_images, write_pictures, PictureOptions};
use crate::run::checkpoint::Slot;
use crate::run::load::{ModelSource, TrainedCascade};
use crate::train::{score_as_validation, Scores};
use crate::util::fs::{create_dir_all, write_json_atomic};
use crate::util::progress::note;
use candle_core::Device;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What [`evaluate_refiner`] does.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRunConfig {
    /// The split folder.
    pub split: String,
    /// Where the boxes come from.
    pub boxes: BoxSource,
    /// Crops per refiner call.
    pub batch_size: usize,
    /// Use only the first this many stages (`None` = all of them).
    pub stages: Option<usize>,
    /// Number of images to draw (0 = no pictures).
    pub pictures: usize,
    /// How they are drawn.
    pub picture_options: PictureOptions,
    /// Names of the results file and how it is scored; `eval.objects` (default: all of the refiner's objects)
    /// selects the objects refined and scored.
    pub report: RunReportOptions,
}

/// What [`evaluate_refiner`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRunOutput {
    /// The report of the final poses (as `dprost eval --estimates` of the CSV gives it).
    pub report: Report,
    /// The per-stage and timing tables.
    pub run: RunReport,
    /// The pictures' index, when pictures were drawn.
    pub pictures: Option<PathBuf>,
}

/// Refines every target instance of `cfg.split` with `refiner` and writes the results CSV, `report.json`,
/// `report.md`, `stages.json`, the recall curves (`recall.png`, `stages.png`) and (under
/// `out_dir/pictures/`) the pictures, in place of an earlier evaluation's files there: into the staging
/// folder inside `out_dir`, from which they replace the earlier files once all are written
/// (`begin_evaluation`, `publish_evaluation`), so that one cut off leaves the earlier evaluation whole. A
/// batch that runs out of the device's memory is refused naming `--batch-size`.
pub fn evaluate_refiner(
    refiner: &dyn PoseRefiner,
    dataset: &Dataset,
    cfg: &EvalRunConfig,
    out_dir: &Path,
) -> Result<EvalRunOutput> {
    let split = dataset.split(&cfg.split)?;
    let model_objects = refiner.object_ids();
    let objects: Vec<u32> = match &cfg.report.eval.objects {
        Some(asked) => {
            if let Some(id) = asked.iter().find(|id| !model_objects.contains(id)) {
                return Err(Error::config(
                    "--objects",
                    format!("object {id} is not one the model refines (its objects: {model_objects:?})"),
                ));
            }
            asked.clone()
        }
        None => model_objects.to_vec(),
    };
    check_outputs(cfg, out_dir)?;
    let samples = build_targets(dataset, &split, &cfg.report.eval.targets, &objects, &cfg.boxes)?;
    if samples.is_empty() {
        return Err(Error::data(
            format!("split '{}'", cfg.split),
            format!("no target instance of the model's objects {objects:?}"),
        ));
    }
    preflight(dataset, &split, &samples, &objects, cfg)?;
    let keep_visuals = pick_images(&samples, cfg.pictures);
    let opts = RunOptions { batch_size: cfg.batch_size, stages: cfg.stages, keep_visuals };
    let output = run(refiner, dataset, &split, samples, &opts).map_err(|e| {
        let what = format!("a batch of {} crops", cfg.batch_size);
        name_sizes_on_out_of_memory(e, refiner.device(), BATCH_SIZE_FLAG, &what)
    })?;
    check_finite_poses(&output)?;
    let mut report_opts = cfg.report.clone();
    report_opts.eval.objects = Some(objects);
    let stages = cfg.stages.map_or_else(|| "all stages".to_string(), |n| format!("its first {n} stage(s)"));
    report_opts.model = format!("{}, {stages}, from {}", cfg.report.model, cfg.boxes.describe());
    let csv = results_file_name(&cfg.report.method, &cfg.report.dataset_name, &cfg.split);
    let staging = begin_evaluation(out_dir)?;
    let (report, run) = write_run_outputs(dataset, &cfg.split, &output, &report_opts, (out_dir, &staging))?;
    let pictures = if cfg.pictures > 0 {
        write_pictures(dataset, &split, &output, &staging.join(PICTURES_DIR), &cfg.picture_options)?;
        Some(out_dir.join(PICTURES_DIR).join(PICTURES_INDEX))
    } else {
        None
    };
    publish_evaluation(out_dir, &trained_evaluation_files(&csv, cfg.pictures > 0))?;
    Ok(EvalRunOutput { report, run, pictures })
}

/// `eval` with the symmetric objects of the models of `refiner` where `eval` names none (no `--symmetric`)
/// and one of their configs sets `data.symmetric_objects`: each model's objects that its config treats as
/// symmetric (that key's, else those with symmetries in `dataset`'s `models_info.json`), the report naming
/// the runs' key as their source. Otherwise `eval` as it is.
pub fn with_models_symmetric(
    mut eval: EvalOptions,
    refiner: &RefinerSet<TrainedRefiner>,
    dataset: &Dataset,
) -> Result<EvalOptions> {
    let models: Vec<&TrainedCascade> = refiner.members().iter().map(TrainedRefiner::model).collect();
    if eval.symmetric.is_some() || models.iter().all(|m| m.config.data.symmetric_objects.is_none()) {
        return Ok(eval);
    }
    let mut symmetric = BTreeSet::new();
    for m in &models {
        for &id in &m.objects {
            if m.config.data.is_symmetric(id, dataset.model_info(id)?) {
                symmetric.insert(id);
            }
        }
    }
    eval.symmetric = Some(symmetric.into_iter().collect());
    let whose = if models.len() == 1 { "the run's" } else { "the runs'" };
    eval.symmetric_source = Some(format!("{whose} data.symmetric_objects"));
    Ok(eval)
}

/// The dataset's name in the results file's name: `given` (`--dataset-name`), else the name of the dataset
/// folder `dataset` (made absolute, so that `.` is named too).
pub fn results_dataset_name(dataset: &Path, given: Option<&str>) -> Result<String> {
    if let Some(name) = given {
        return Ok(name.to_string());
    }
    dataset
        .canonicalize()
        .ok()
        .and_then(|p| p.file_name().and_then(|n| n.to_str()).map(str::to_string))
        .ok_or_else(|| {
            Error::config(
                "--dataset-name",
                format!("cannot name the dataset from its folder {}; give --dataset-name", dataset.display()),
            )
        })
}

/// What the models of `files` are, as a report says it: the checkpoint file, or the run folder(s) and their
/// checkpoint slot ("the runs A, B (the best checkpoint)").
pub fn describe_models(files: &[ModelFiles]) -> String {
    let runs: Vec<(String, Slot)> = files
        .iter()
        .filter_map(|f| match &f.source {
            ModelSource::Run { dir, slot } => Some((dir.display().to_string(), *slot)),
            ModelSource::Checkpoint { .. } => None,
        })
        .collect();
    match &runs[..] {
        [(_, slot), rest @ ..] if runs.len() == files.len() && rest.iter().all(|(_, s)| s == slot) => {
            let dirs: Vec<&str> = runs.iter().map(|(dir, _)| dir.as_str()).collect();
            let plural = if runs.len() > 1 { "s" } else { "" };
            format!("the run{plural} {} (the {} checkpoint)", dirs.join(", "), slot.name())
        }
        _ => files.iter().map(describe_model).collect::<Vec<_>>().join(", "),
    }
}

/// One model of [`describe_models`].
fn describe_model(f: &ModelFiles) -> String {
    match &f.source {
        ModelSource::Run { dir, slot } => {
            format!("the run {} (the {} checkpoint)", dir.display(), slot.name())
        }
        ModelSource::Checkpoint { file, .. } => format!("the checkpoint {}", file.display()),
    }
}

/// Checks, before any work, where [`evaluate_refiner`] of `cfg` writes into `out_dir`: the results file's
/// name (`--dataset-name` and `--split` plain names), the folder itself (`--out`, see `check_out_dir`), the
/// entries in it that it writes or removes (`check_out_entries`) and its pictures folder, which must be one
/// an evaluation wrote.
pub fn check_outputs(cfg: &EvalRunConfig, out_dir: &Path) -> Result<()> {
    check_plain_name("--dataset-name", "the dataset in the results file's name", &cfg.report.dataset_name)?;
    check_plain_name("--split", "the split in the results file's name", &cfg.split)?;
    check_out_dir(out_dir)?;
    let csv = results_file_name(&cfg.report.method, &cfg.report.dataset_name, &cfg.split);
    let names = trained_evaluation_files(&csv, false);
    let files: Vec<&str> = names.iter().map(String::as_str).collect();
    check_out_entries(
        out_dir,
        &files,
        &[(PICTURES_DIR.to_string(), "the evaluation's pictures".to_string())],
    )?;
    check_replaceable(&out_dir.join(PICTURES_DIR))
}

/// Checks, before refining anything, every image the targets with a box will read, then (once they pass)
/// each box against its image, and the meshes of the objects (those the errors use and `models/`), all
/// problems at once.
fn preflight(
    dataset: &Dataset,
    split: &Split,
    samples: &[RefineTarget],
    objects: &[u32],
    cfg: &EvalRunConfig,
) -> Result<()> {
    let started = std::time::Instant::now();
    let images: BTreeSet<(u32, u32)> =
        samples.iter().filter(|s| s.bbox.is_some()).map(|s| (s.scene_id, s.im_id)).collect();
    let checks: Vec<ImageCheck> = images
        .into_iter()
        .map(|(scene_id, im_id)| ImageCheck { scene_id, im_id, masks: Vec::new() })
        .collect();
    let mut problems = check_models(dataset, objects, ModelSet::Models);
    if cfg.report.eval.vertices != ModelSet::Models {
        problems.extend(check_models(dataset, objects, cfg.report.eval.vertices));
    }
    let image_problems = check_images(dataset, split, &checks);
    if image_problems.is_empty() {
        problems.extend(boxes_outside(split, samples, &cfg.boxes));
    }
    problems.extend(image_problems);
    Error::check_all(format!("the pre-flight of evaluating split '{}'", cfg.split), problems)?;
    warn_tiny_detection(samples, &cfg.boxes);
    note(&format!(
        "eval pre-flight: {} images and {} objects checked in {:.2} s",
        checks.len(),
        objects.len(),
        started.elapsed().as_secs_f64()
    ));
    Ok(())
}

/// Warns, as `predict` does, of the first detection of `samples` under
/// [`crate::inference::TINY_BOX_PX`] on its longer side (every box normalised to [0, 1] is), naming the
/// detections file.
fn warn_tiny_detection(samples: &[RefineTarget], boxes: &BoxSource) {
    let (BoxSource::Detections(file) | BoxSource::EveryDetection { detections: file, .. }) = boxes else {
        return;
    };
    let tiny = samples.iter().find_map(|s| s.bbox.filter(is_tiny_box).map(|b| (s, b)));
    if let Some((s, b)) = tiny {
        let what = format!(
            "{}: the detection of scene {} image {} object {}",
            file.display(),
            s.scene_id,
            s.im_id,
            s.obj_id
        );
        warn_tiny_box(&what, &b);
    }
}

/// The boxes of `samples` that lie wholly outside their images, each a problem that names where it came
/// from: a detection, which contradicts its image (as one of an object the dataset lacks does), names the
/// detections file; a GT box moved off its image names `--box-noise`.
fn boxes_outside(split: &Split, samples: &[RefineTarget], boxes: &BoxSource) -> Vec<Error> {
    samples
        .iter()
        .filter_map(|s| {
            let bbox = s.bbox?;
            let (w, h) = split.scene(s.scene_id).and_then(|scene| scene.image_size(s.im_id)).ok()?;
            (!bbox.overlaps_image((w as f64, h as f64))).then(|| box_outside(split, s, &bbox, (w, h), boxes))
        })
        .collect()
}

/// The problem of the box `b` of sample `s`, which lies outside its `w`×`h` image.
fn box_outside(split: &Split, s: &RefineTarget, b: &BBox, (w, h): (u32, u32), boxes: &BoxSource) -> Error {
    let at = format!("scene {} image {} object {}", s.scene_id, s.im_id, s.obj_id);
    let shown = format!("[x, y, w, h] = [{}, {}, {}, {}]", b.x, b.y, b.w, b.h);
    match boxes {
        BoxSource::Detections(file) | BoxSource::EveryDetection { detections: file, .. } => Error::data(
            format!("{}: {at}", file.display()),
            format!("bbox {shown} lies outside the {w}×{h} image"),
        ),
        BoxSource::Gt { noise, seed, .. } if *noise > 0.0 => Error::config(
            "--box-noise",
            format!(
                "{at}: the GT box moved by noise {noise} (seed {seed}) is {shown}, outside the {w}×{h} image: \
                 the noise moves each corner by a std of {noise}·w (x) and {noise}·h (y) of the box"
            ),
        ),
        BoxSource::Gt { .. } => {
            let info = split.dir().join(format!("{:06}", s.scene_id)).join("scene_gt_info.json");
            Error::data(format!("{}: {at}", info.display()), format!("the GT box {shown} lies outside the {w}×{h} image"))
        }
    }
}

/// What [`evaluate_as_validation`] scored (`validation.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationScores {
    /// What was evaluated: the run and its checkpoint slot, or the checkpoint file.
    pub model: String,
    /// The split scored.
    pub split: String,
    /// The instances scored: every GT instance of the model's objects that its config's data filters keep.
    pub instances: usize,
    /// The scores of the initial pose and of each stage, as `summary.json`'s `test` holds them.
    pub scores: Scores,
    /// The objects scored as symmetric (the run's `data.symmetric_objects`, else those with symmetries in
    /// `models_info.json`), as `summary.json`'s `symmetric`.
    pub symmetric: SymmetricSet,
}

/// Scores the checkpoint of `source` on `split` of `dataset` as the end of its training scores
/// `validation.test_split` (`summary.json`'s `test`, the "test (best)" table of `dprost train`): with the
/// validation code, on the split's instances that the run's config keeps (`data.min_visib_fract`, boxes
/// of `data.box_source` of at least 1 px), each cropped from its GT box with the training's noise
/// (`data.box_noise`, drawn from `run.seed` as validation draws it). Checks the images first (the training's
/// pre-flight), then writes `validation.json` into `out_dir` in place of an earlier evaluation's files.
pub fn evaluate_as_validation(
    source: &ModelSource,
    model: &str,
    dataset: &Path,
    split: &str,
    device: &Device,
    out_dir: &Path,
) -> Result<ValidationScores> {
    check_out_dir(out_dir)?;
    check_out_entries(out_dir, &[VALIDATION_JSON], &[])?;
    let (mut config, weights) = source.resolve()?;
    config.data.root = dataset.to_path_buf();
    let chosen = SplitConfig { split: split.to_string(), ..SplitConfig::default() };
    let set = Arc::new(TrainingSet::open_for_evaluation(&config.data, &chosen)?);
    let checked = check_training_images(&set, &config.data)?;
    note(&format!("eval pre-flight: {} images checked in {:.2} s", checked.images, checked.seconds));
    note(&format!("scoring {model} on {} instances of split '{split}'", set.validation.len()));
    let scores = score_as_validation(&config, &weights, &set, device)?;
    let out = ValidationScores {
        model: model.to_string(),
        split: split.to_string(),
        instances: set.validation.len(),
        scores,
        symmetric: set.symmetric(&config.data)?,
    };
    create_dir_all(out_dir)?;
    remove_earlier_evaluation(out_dir)?;
    write_json_atomic(&out_dir.join(VALIDATION_JSON), &out)?;
    finish_evaluation(out_dir)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(dir: &str, slot: Slot) -> ModelFiles {
        ModelFiles::of(ModelSource::Run { dir: dir.into(), slot })
    }

    #[test]
    fn a_report_names_the_runs_and_their_slot_or_the_checkpoint() {
        assert_eq!(describe_models(&[run("runs/a", Slot::Best)]), "the run runs/a (the best checkpoint)");
        let both = [run("runs/a", Slot::Last), run("runs/b", Slot::Last)];
        assert_eq!(describe_models(&both), "the runs runs/a, runs/b (the last checkpoint)");
        let file = ModelFiles::of(ModelSource::Checkpoint { file: "w.safetensors".into(), config: None });
        assert_eq!(describe_models(std::slice::from_ref(&file)), "the checkpoint w.safetensors");
        let mixed = [run("runs/a", Slot::Best), run("runs/b", Slot::Last), file];
        assert_eq!(
            describe_models(&mixed),
            "the run runs/a (the best checkpoint), the run runs/b (the last checkpoint), the checkpoint w.safetensors"
        );
    }

    #[test]
    fn the_results_file_names_the_dataset_folder_unless_given_a_name() {
        let dir = tempfile::tempdir().unwrap();
        let lm = dir.path().join("lm");
        std::fs::create_dir(&lm).unwrap();
        assert_eq!(results_dataset_name(&lm.join("."), None).unwrap(), "lm");
        assert_eq!(results_dataset_name(&lm, Some("lmo")).unwrap(), "lmo");
        let err = results_dataset_name(&dir.path().join("missing"), None).unwrap_err();
        assert!(matches!(&err, Error::Config { key, .. } if key == "--dataset-name"), "{err}");
    }
}
