//! The results of a run: the BOP19 results CSV of the final poses, the report of `dprost eval --estimates`
//! scored from that very file, a per-stage table (initial pose, stage 1, …) with its recall curves and a
//! timing table.

use super::{InferenceOutput, StageTiming};
use crate::bop::Dataset;
use crate::error::{Error, Result};
use crate::evaluation::{
    evaluate, mean_curves, mean_detection_curves, read_results_csv, write_curves, write_results_csv,
    Estimate, EvalOptions, Report, Scores, REPORT_MD, STAGES_DETECTION_PNG, STAGES_JSON, STAGES_PNG,
};
use crate::util::fs::{write_atomic, write_json_atomic};
use crate::util::progress::note;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// How the results are named and scored.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReportOptions {
    /// The method name of the CSV file (`METHOD_DATASET-SPLIT.csv`); must not contain `_`.
    pub method: String,
    /// The dataset name of the CSV file (e.g. `lm`, `ycbv`).
    pub dataset_name: String,
    /// What was evaluated, as the report says it: the model (a run and its checkpoint slot, or a checkpoint
    /// file), the stages and the boxes.
    pub model: String,
    /// How `evaluate` scores each stage (its targets must be those the samples were made from).
    pub eval: EvalOptions,
}

/// The scores of one stage's poses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRow {
    /// 0 = the initial pose from the box, i = after stage i.
    pub stage: usize,
    /// Instances with an estimate.
    pub estimated: usize,
    /// Mean over objects of the per-object scores.
    pub mean: Scores,
    /// Per-object scores.
    pub objects: BTreeMap<u32, Scores>,
    /// Mean rotation error over the estimated instances, degrees (symmetry-aware for symmetric objects);
    /// `None` without estimates.
    pub mean_re_deg: Option<f64>,
    /// Mean translation error over the estimated instances, mm (symmetry-aware for symmetric objects).
    pub mean_te_mm: Option<f64>,
    /// The BOP'24 6D detection mAP, % (`None` in a `stages.json` from before it existed).
    #[serde(default)]
    pub bop24_map: Option<f64>,
}

/// Time per image of one stage, ms (summed over the run, divided by the images refined).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimingRow {
    /// Stage number, from 1.
    pub stage: usize,
    /// Rays and the initial pose.
    pub rays_ms: f64,
    /// Render at the current pose (projector or mesh renderer, grid points included).
    pub render_ms: f64,
    /// Pose estimator network and update.
    pub network_ms: f64,
    /// The sum.
    pub total_ms: f64,
}

impl TimingRow {
    /// The row of stage `stage` (from 1) with `t`'s parts and their sum.
    pub fn new(stage: usize, t: &StageTiming) -> Self {
        TimingRow {
            stage,
            rays_ms: t.rays_ms,
            render_ms: t.render_ms,
            network_ms: t.network_ms,
            total_ms: t.total_ms(),
        }
    }
}

/// Everything a run's evaluation produced besides the CSV itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// What was evaluated: the model, the stages and the boxes (empty in a `stages.json` from before it).
    #[serde(default)]
    pub model: String,
    /// The results CSV of the final poses.
    pub csv: PathBuf,
    /// Samples: one per target instance, or with every detection one per detection.
    pub samples: usize,
    /// Target instances that had no box to refine from, and so no estimate (failures): with detections,
    /// those of an image's object beyond its detections there (with every detection no sample stands for
    /// them).
    pub missing_boxes: usize,
    /// Images refined.
    pub images: usize,
    /// The per-stage scores, initial pose first; the last row is the final poses as the CSV holds them.
    pub stages: Vec<StageRow>,
    /// Per-stage time per image.
    pub timing: Vec<TimingRow>,
    /// Reading and cropping per image, ms.
    pub load_ms_per_image: f64,
    /// Refiner calls per image (all stages, with batching and tensor transfers), ms.
    pub refine_ms_per_image: f64,
    /// Mean of the CSV's per-image times, s.
    pub mean_image_time_s: f64,
}

/// The estimates of stage `stage` (0 = initial), with each image's time.
pub fn stage_estimates(output: &InferenceOutput, stage: usize) -> Vec<Estimate> {
    output
        .samples
        .iter()
        .zip(&output.poses[stage])
        .filter_map(|(s, pose)| {
            let pose = (*pose)?;
            let time = output.image_times.get(&(s.scene_id, s.im_id)).copied().unwrap_or(-1.0);
            Some(Estimate {
                scene_id: s.scene_id,
                im_id: s.im_id,
                obj_id: s.obj_id,
                score: s.score,
                pose,
                time,
            })
        })
        .collect()
}

/// Refuses poses that are not finite, before any file is written: a results CSV cannot hold them, and they
/// come from weights or detections out of range, not from the data scored.
pub fn check_finite_poses(output: &InferenceOutput) -> Result<()> {
    for (stage, poses) in output.poses.iter().enumerate() {
        let bad: Vec<&super::RefineTarget> = output
            .samples
            .iter()
            .zip(poses)
            .filter(|(_, p)| p.is_some_and(|p| !(p.r.iter().chain(p.t.iter()).all(|v| v.is_finite()))))
            .map(|(s, _)| s)
            .collect();
        if let Some(first) = bad.first() {
            return Err(Error::non_finite(
                format!("{} pose", stage_name(stage)),
                format!(
                    "{} of {} estimates are not finite (the first: scene {} image {} object {}{}): the \
                     model's weights or the boxes are out of range; nothing is written",
                    bad.len(),
                    output.samples.len(),
                    first.scene_id,
                    first.im_id,
                    first.obj_id,
                    first
                        .bbox
                        .map(|b| format!(", box [{}, {}, {}, {}]", b.x, b.y, b.w, b.h))
                        .unwrap_or_default()
                ),
            ));
        }
    }
    Ok(())
}

/// A stage's name in the tables and the figure: "initial" for the pose from the box, then "stage i".
fn stage_name(stage: usize) -> String {
    if stage == 0 {
        "initial".to_string()
    } else {
        format!("stage {stage}")
    }
}

/// The BOP19 file name `METHOD_DATASET-SPLIT.csv`.
pub fn results_file_name(method: &str, dataset: &str, split: &str) -> String {
    format!("{method}_{dataset}-{split}.csv")
}

fn stage_row(stage: usize, report: &Report) -> StageRow {
    let done: Vec<(f64, f64)> = report.instances.iter().filter_map(|i| i.re_te).collect();
    let mean = |f: &dyn Fn(&(f64, f64)) -> f64| {
        (!done.is_empty()).then(|| done.iter().map(f).sum::<f64>() / done.len() as f64)
    };
    StageRow {
        stage,
        estimated: done.len(),
        mean: report.mean,
        objects: report.objects.iter().map(|(&id, o)| (id, o.scores)).collect(),
        mean_re_deg: mean(&|p| p.0),
        mean_te_mm: mean(&|p| p.1),
        bop24_map: report.bop24.as_ref().map(|d| d.mean.map),
    }
}

/// The target instances of `report` that no sample with a box stands for: of each image's object, the
/// targets beyond its samples with a box (each target takes one of them, as the scoring matches them).
fn targets_without_box(report: &Report, samples: &[super::RefineTarget]) -> usize {
    let mut boxed: BTreeMap<(u32, u32, u32), usize> = BTreeMap::new();
    for s in samples.iter().filter(|s| s.bbox.is_some()) {
        *boxed.entry((s.scene_id, s.im_id, s.obj_id)).or_default() += 1;
    }
    let mut targets: BTreeMap<(u32, u32, u32), usize> = BTreeMap::new();
    for i in &report.instances {
        *targets.entry((i.scene_id, i.im_id, i.obj_id)).or_default() += 1;
    }
    targets.iter().map(|(key, &n)| n.saturating_sub(boxed.get(key).copied().unwrap_or(0))).sum()
}

/// Writes the results of an evaluation into `out_dir` into the folder `dir` (the staging folder that
/// `begin_evaluation` made there, from which they move into `out_dir`), from poses [`check_finite_poses`]
/// accepted: the CSV of the final poses, `report.json` / `report.md` scored from that CSV as read back (so
/// `dprost eval --estimates` of the file gives the same numbers) with its `recall.png`, `stages.json` with
/// the per-stage and timing tables, which `report.md` also shows, the per-stage recall curves `stages.png`
/// and 6D detection AP curves `stages_detection.png`. `stages.json` names the CSV by its place in `out_dir`.
pub fn write_run_outputs(
    dataset: &Dataset,
    split: &str,
    output: &InferenceOutput,
    opts: &RunReportOptions,
    (out_dir, dir): (&Path, &Path),
) -> Result<(Report, RunReport)> {
    let stages = output.poses.len();
    let csv_name = results_file_name(&opts.method, &opts.dataset_name, split);
    let (csv, written) = (out_dir.join(&csv_name), dir.join(&csv_name));
    let final_stage = stages.saturating_sub(1);
    let finals = if stages == 0 { Vec::new() } else { stage_estimates(output, final_stage) };
    write_results_csv(&written, &finals)?;
    note(&format!("scoring the {} poses, the final ones", stage_name(final_stage)));
    let mut report = evaluate(dataset, split, &read_results_csv(&written)?, &opts.eval)?;
    report.model = Some(opts.model.clone());
    for warning in &report.warnings {
        tracing::warn!("{}: {warning}", csv.display());
    }
    let mut earlier = Vec::with_capacity(final_stage);
    for stage in 0..final_stage {
        note(&format!("scoring the {} poses", stage_name(stage)));
        earlier.push(evaluate(dataset, split, &stage_estimates(output, stage), &opts.eval)?);
    }
    let reports: Vec<&Report> = earlier.iter().chain((stages > 0).then_some(&report)).collect();
    let rows: Vec<StageRow> = reports.iter().enumerate().map(|(stage, r)| stage_row(stage, r)).collect();
    let images = output.images();
    let per_image = |ms: f64| if images == 0 { 0.0 } else { ms / images as f64 };
    let timing = output
        .stage_timings
        .iter()
        .enumerate()
        .map(|(i, t)| TimingRow::new(i + 1, &t.scaled(per_image(1.0))))
        .collect();
    let times: Vec<f64> = output.image_times.values().copied().collect();
    let run = RunReport {
        model: opts.model.clone(),
        csv,
        samples: output.samples.len(),
        missing_boxes: targets_without_box(&report, &output.samples),
        images,
        stages: rows,
        timing,
        load_ms_per_image: per_image(output.load_ms),
        refine_ms_per_image: per_image(output.refine_ms),
        mean_image_time_s: if times.is_empty() {
            0.0
        } else {
            times.iter().sum::<f64>() / times.len() as f64
        },
    };
    report.write_files(dir)?;
    let labelled: Vec<(String, &Report)> =
        reports.iter().enumerate().map(|(i, r)| (stage_name(i), *r)).collect();
    write_curves(&dir.join(STAGES_PNG), "recall per stage (mean over objects)", &mean_curves(&labelled))?;
    let title = "6D detection AP per stage (mean over objects)";
    write_curves(&dir.join(STAGES_DETECTION_PNG), title, &mean_detection_curves(&labelled))?;
    let markdown = format!("{}\n{}", report.to_markdown(), run.to_markdown());
    write_atomic(&dir.join(REPORT_MD), markdown.as_bytes())?;
    write_json_atomic(&dir.join(STAGES_JSON), &run)?;
    Ok((report, run))
}

impl RunReport {
    /// The per-stage table (mean over objects, like the paper's iteration ablation) and the timing table.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "## Per stage\n");
        if !self.model.is_empty() {
            let _ = writeln!(s, "Evaluated: {}\n", self.model);
        }
        let _ = writeln!(
            s,
            "{} samples; {} targets without a box (failures); results: `{}`\n",
            self.samples,
            self.missing_boxes,
            self.csv.display()
        );
        s.push_str(
            "| poses | est. | ADD(-S) 0.02d | 0.05d | 0.1d | Proj2D 2px | 5px | 10px | AUC ADD(-S) | BOP19 AR \
             | BOP24 mAP | mean RE (°) | mean TE (mm) |\n|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|\n",
        );
        for r in &self.stages {
            let name = stage_name(r.stage);
            let opt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.2}"));
            let m = &r.mean;
            let _ = writeln!(
                s,
                "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {} | {} | {} | {} |",
                r.estimated,
                m.add_s_or_add.d002,
                m.add_s_or_add.d005,
                m.add_s_or_add.d01,
                m.proj2d.px2,
                m.proj2d.px5,
                m.proj2d.px10,
                m.auc_add_s_or_add,
                m.bop19.ar.map_or("–".to_string(), |v| format!("{v:.1}")),
                r.bop24_map.map_or("–".to_string(), |v| format!("{v:.1}")),
                opt(r.mean_re_deg),
                opt(r.mean_te_mm)
            );
        }
        let _ = writeln!(s, "\nRecall against the threshold, per stage: ![recall per stage]({STAGES_PNG})");
        let _ = writeln!(
            s,
            "\n6D detection average precision against the threshold, per stage: \
             ![6D detection AP per stage]({STAGES_DETECTION_PNG})"
        );
        let _ = writeln!(s, "\n## Timing per image ({} images)\n", self.images);
        s.push_str(
            "| stage | rays (ms) | render (ms) | network (ms) | total (ms) |\n|---|--:|--:|--:|--:|\n",
        );
        for t in &self.timing {
            let _ = writeln!(
                s,
                "| {} | {:.2} | {:.2} | {:.2} | {:.2} |",
                t.stage, t.rays_ms, t.render_ms, t.network_ms, t.total_ms
            );
        }
        let _ = writeln!(
            s,
            "\nReading and cropping: {:.2} ms per image; refiner calls: {:.2} ms per image; mean time per image \
             in the CSV: {:.4} s.",
            self.load_ms_per_image, self.refine_ms_per_image, self.mean_image_time_s
        );
        s
    }
}
