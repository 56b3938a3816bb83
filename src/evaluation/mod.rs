//! Scoring pose estimates against a dataset's ground truth: target selection, matching, per-object and
//! pooled scores, the BOP Challenge 2019 average recalls, the BOP'24 6D detection average precisions, the
//! report (`report.json`, `report.md`) and its recall curves (`recall.png`), several methods' reports side
//! by side, and the folder an evaluation writes into.

mod bop19;
mod bop24;
mod comparison;
mod curves;
mod folder;
mod report;
mod results_csv;
mod targets;

pub use bop19::{Bop19Errors, Bop19Hits, Bop19Recalls, Bop19Setup};
pub use bop24::{
    best_per_image, Bop24Curves, Bop24Object, Bop24Precisions, Bop24Report, BOP24_ESTIMATES_PER_IMAGE,
    BOP24_VISIB_GT_MIN,
};
pub use comparison::{check_method_labels, label_results_files, Comparison, Method, COMPARISON_FILES};
pub use curves::{
    detection_curves, mean_curves, mean_detection_curves, render_curves, report_curves, write_curves, Curve,
    CurveAxis, CurvePanel, DetectionAxis, PanelAxis,
};
pub use folder::{
    begin_evaluation, check_inputs_kept, check_out_dir, check_out_entries, check_plain_name,
    finish_evaluation, is_pictures_folder, publish_evaluation, remove_earlier_evaluation,
    trained_evaluation_files, PICTURES_DIR, PICTURES_INDEX, PICTURES_INDEX_TITLE, STAGES_DETECTION_PNG,
    STAGES_JSON, STAGES_PNG, STAGING_DIR, UNFINISHED_JSON, VALIDATION_JSON,
};
pub use report::{
    Bop19Column, Bop24Column, DiameterRecalls, InstanceResult, ObjectReport, PixelRecalls, ReTeRecalls,
    Report, Scores, TranslationScale, UnmatchedEstimates, BOP19_COLUMNS, BOP24_COLUMNS, DETECTION_PNG,
    RECALL_PNG, REPORT_FILES, REPORT_JSON, REPORT_MD,
};
pub use results_csv::{read_results_csv, read_results_csv_lines, write_results_csv, Estimate};
pub use targets::{detection_images, select_targets, DetectionImages, ImageSelection, TargetSelection};

use crate::bop::check::check_models;
use crate::bop::{Dataset, InstanceRef, ModelSet};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use crate::metrics::{
    pose_errors, recall, symmetric_re_te, symmetry_transforms, vocap_auc, ModelPoints, CONTINUOUS_STEPS,
};
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// How `evaluate` selects instances and scores them.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct EvalOptions {
    /// Which GT instances are evaluated.
    pub targets: TargetSelection,
    /// Which images the BOP'24 6D detection scores cover.
    pub detection_images: ImageSelection,
    /// Objects scored with ADD-S; `None` = those with symmetries in models_info.json.
    pub symmetric: Option<Vec<u32>>,
    /// What gave `symmetric`, as the report names it and its errors; `None` = `--symmetric`.
    pub symmetric_source: Option<String>,
    /// Which models' vertices the errors use (`models/` by default, as the classic papers).
    pub vertices: ModelSet,
    /// Evaluate only these objects; `None` = every object with a target.
    pub objects: Option<Vec<u32>>,
    /// Leave out VSD (and so AR), which renders the model at both poses of every estimate.
    pub skip_vsd: bool,
}

/// (scene id, image id, object id): the unit within which estimates compete for GT instances.
pub(crate) type ImageObject = (u32, u32, u32);

/// What one object contributes to scoring.
struct ObjectData {
    points: ModelPoints,
    diameter: f64,
    symmetric: bool,
    transforms: Vec<Pose>,
}

/// The errors of one (estimate, GT instance) pair.
struct PairErrors {
    errors: crate::metrics::PoseErrors,
    ad: f64,
    re_te: (f64, f64),
}

/// Scores `estimates` against the GT of split `split`.
///
/// For each GT target instance the highest-scoring estimates of its object in its image are kept (as many as
/// the image has target instances of that object); with several instances, estimates and instances are paired
/// greedily by lowest ADD(-S). Instances left without an estimate count as failures. Per-estimate errors are
/// computed in parallel. The BOP19 average recalls match the same kept estimates afresh at each threshold. The
/// BOP'24 6D detection scores take every GT instance of the task's images and each image's best-scored
/// estimates.
pub fn evaluate(
    dataset: &Dataset,
    split: &str,
    estimates: &[Estimate],
    opts: &EvalOptions,
) -> Result<Report> {
    let split = dataset.split(split)?;
    let (mut gts, targets_desc) = select_targets(dataset, &split, &opts.targets)?;
    let images = targets::detection_images(dataset, &split, &opts.targets, &opts.detection_images, &gts)?;
    let mut detection_gts = detection_instances(&split, &images)?;
    if let Some(objects) = &opts.objects {
        detection_gts.retain(|g| objects.contains(&g.obj_id));
        for &id in objects {
            dataset.model_info(id).map_err(|e| Error::config("--objects", e.to_string()))?;
        }
        gts.retain(|g| objects.contains(&g.obj_id));
    }
    let missing_gt_info = targets::unknown_visibility(&split, gts.iter().chain(&detection_gts));
    let (time_per_image_s, time_warning) = time_per_image(estimates);
    let (symmetric, symmetric_source) = match &opts.symmetric {
        Some(ids) => {
            let source = opts.symmetric_source.clone().unwrap_or_else(|| "--symmetric".to_string());
            for &id in ids {
                dataset.model_info(id).map_err(|e| Error::config(&source, e.to_string()))?;
            }
            (ids.iter().copied().collect::<BTreeSet<u32>>(), source)
        }
        None => {
            let ids = dataset.object_ids().into_iter();
            let sym = ids.filter(|&id| dataset.model_info(id).is_ok_and(|i| i.is_symmetric())).collect();
            (sym, "models_info.json symmetries".to_string())
        }
    };
    let objects = object_data(dataset, &gts, &symmetric, opts.vertices)?;

    // Group GT instances and estimates by (scene, image, object); keep the best-scoring estimates.
    let mut groups: BTreeMap<ImageObject, (Vec<usize>, Vec<usize>)> = BTreeMap::new();
    for (i, g) in gts.iter().enumerate() {
        groups.entry((g.scene_id, g.im_id, g.obj_id)).or_default().0.push(i);
    }
    let mut unmatched = UnmatchedEstimates::default();
    for (j, e) in estimates.iter().enumerate() {
        match groups.get_mut(&(e.scene_id, e.im_id, e.obj_id)) {
            Some(group) => group.1.push(j),
            None if split.scene_ids().binary_search(&e.scene_id).is_ok()
                && split.scene(e.scene_id)?.instances(e.im_id).is_ok() =>
            {
                unmatched.no_target += 1
            }
            None => unmatched.not_in_split += 1,
        }
    }
    let mut intrinsics: HashMap<(u32, u32), Intrinsics> = HashMap::new();
    let mut pairs = Vec::new();
    for (&(scene_id, im_id, _), (gt_ids, est_ids)) in groups.iter_mut() {
        est_ids.sort_by(|&a, &b| estimates[b].score.total_cmp(&estimates[a].score));
        unmatched.beyond_instance_count += est_ids.len().saturating_sub(gt_ids.len());
        est_ids.truncate(gt_ids.len());
        if !est_ids.is_empty() && !intrinsics.contains_key(&(scene_id, im_id)) {
            intrinsics.insert((scene_id, im_id), split.scene(scene_id)?.intrinsics(im_id)?);
        }
        for &g in gt_ids.iter() {
            for &e in est_ids.iter() {
                pairs.push((g, e));
            }
        }
    }
    let translation_scale = translation_scale(&gts, estimates, &groups);

    let bar = crate::util::progress::bar(pairs.len() as u64, "pose errors");
    let errors: Vec<PairErrors> = pairs
        .par_iter()
        .map(|&(g, e)| {
            let gt = &gts[g];
            let est = &estimates[e];
            let obj = &objects[&gt.obj_id];
            let k = &intrinsics[&(gt.scene_id, gt.im_id)];
            let errors = pose_errors(&obj.points, &est.pose, &gt.pose, k);
            let (ad, re_te) = if obj.symmetric {
                (errors.adi, symmetric_re_te(&est.pose, &gt.pose, &obj.transforms))
            } else {
                (errors.add, (errors.re, errors.te))
            };
            bar.inc(1);
            PairErrors { errors, ad, re_te }
        })
        .collect();
    bar.finish_and_clear();
    let matching =
        bop19::Matching { gts: &gts, estimates, groups: &groups, pairs: &pairs, intrinsics: &intrinsics };
    let detection_ids: BTreeSet<u32> = detection_gts.iter().map(|g| g.obj_id).collect();
    let bop19 = bop19::score(dataset, &split, &matching, opts.skip_vsd, &detection_ids)?;
    let known: bop24::KnownErrors = pairs
        .iter()
        .zip(&bop19.errors)
        .map(|(&(g, e), x)| {
            let gt = &gts[g];
            ((gt.scene_id, gt.im_id, gt.gt_id, e), (x.mssd.unwrap_or(f64::INFINITY), x.mspd))
        })
        .collect();
    let detection = bop24::Detection {
        images: &images,
        instances: &detection_gts,
        estimates,
        only: opts.objects.as_deref(),
        known: &known,
    };
    let bop24 = bop24::score(&split, &detection, &bop19.objects, bop19.setup.models)?;

    // Greedy matching inside each group by lowest ADD(-S).
    let mut matched: Vec<Option<usize>> = vec![None; gts.len()];
    let mut by_group: BTreeMap<ImageObject, Vec<usize>> = BTreeMap::new();
    for (p, &(g, _)) in pairs.iter().enumerate() {
        let gt = &gts[g];
        by_group.entry((gt.scene_id, gt.im_id, gt.obj_id)).or_default().push(p);
    }
    for mut ps in by_group.into_values() {
        ps.sort_by(|&a, &b| errors[a].ad.total_cmp(&errors[b].ad));
        let mut used_est = BTreeSet::new();
        for p in ps {
            let (g, e) = pairs[p];
            if matched[g].is_none() && !used_est.contains(&e) {
                matched[g] = Some(p);
                used_est.insert(e);
            }
        }
    }

    let instances: Vec<InstanceResult> = gts
        .iter()
        .zip(&matched)
        .zip(&bop19.hits)
        .map(|((gt, m), hits)| {
            let pair = m.map(|p| (&estimates[pairs[p].1], &errors[p]));
            InstanceResult {
                scene_id: gt.scene_id,
                im_id: gt.im_id,
                gt_id: gt.gt_id,
                obj_id: gt.obj_id,
                score: pair.map(|(e, _)| e.score),
                errors: pair.map(|(_, pe)| pe.errors),
                ad: pair.map(|(_, pe)| pe.ad),
                re_te: pair.map(|(_, pe)| pe.re_te),
                bop19: m.map(|p| bop19.errors[p].clone()),
                bop19_hits: *hits,
            }
        })
        .collect();

    let mut per_object = BTreeMap::new();
    for (&id, obj) in &objects {
        let items: Vec<(&InstanceResult, f64)> =
            instances.iter().filter(|i| i.obj_id == id).map(|i| (i, obj.diameter)).collect();
        per_object.insert(
            id,
            ObjectReport {
                instances: items.len(),
                estimated: items.iter().filter(|(i, _)| i.errors.is_some()).count(),
                symmetric: obj.symmetric,
                diameter: obj.diameter,
                scores: scores(&items),
            },
        );
    }
    let all: Vec<(&InstanceResult, f64)> =
        instances.iter().map(|i| (i, objects[&i.obj_id].diameter)).collect();
    let object_scores: Vec<Scores> = per_object.values().map(|o: &ObjectReport| o.scores).collect();
    let metres_warning = translation_scale.and_then(|t| t.metres_warning());
    let count_warning = unscored_warning(estimates.len(), &unmatched, split.name());
    Ok(Report {
        model: None,
        dataset: dataset.root().to_path_buf(),
        split: split.name().to_string(),
        targets: targets_desc,
        vertices: opts.vertices,
        symmetric_objects: symmetric.into_iter().collect(),
        symmetric_source,
        bop19: bop19.setup,
        bop24: Some(bop24),
        estimates: estimates.len(),
        unmatched_estimates: unmatched.total(),
        unmatched,
        translation_scale,
        missing_gt_info,
        time_per_image_s,
        warnings: [time_warning, metres_warning, count_warning].into_iter().flatten().collect(),
        objects: per_object,
        mean: mean_scores(&object_scores),
        pooled: scores(&all),
        instances,
    })
}

/// What to warn of the estimates of objects that `models_info.json` lacks, one line an object naming how
/// many there are and the line of the first, given each estimate with its line in the results file (as
/// [`read_results_csv_lines`] reads them). As in the BOP toolkit, which scores targets and never looks at
/// them, [`evaluate`] leaves them unscored (no target takes them) and counts them with the estimates that
/// are not scored.
pub fn unknown_object_warnings(dataset: &Dataset, estimates: &[(usize, Estimate)]) -> Vec<String> {
    let mut unknown: BTreeMap<u32, (usize, &(usize, Estimate))> = BTreeMap::new();
    for e in estimates.iter().filter(|(_, e)| dataset.model_info(e.obj_id).is_err()) {
        unknown.entry(e.1.obj_id).or_insert((0, e)).0 += 1;
    }
    unknown
        .into_iter()
        .map(|(obj_id, (n, (line, first)))| {
            let (what, at, are) =
                if n == 1 { ("estimate", "", "it is") } else { ("estimates", "the first ", "they are") };
            format!(
                "{n} {what} of object {obj_id} ({at}at line {line}: scene {} image {}), which {} does not list \
                 (its objects: {:?}); {are} not scored",
                first.scene_id,
                first.im_id,
                dataset.root().join("models").join("models_info.json").display(),
                dataset.object_ids(),
            )
        })
        .collect()
}

/// Every GT instance of the detection task's images, image by image in `gt_id` order.
fn detection_instances(
    split: &crate::bop::Split,
    images: &targets::DetectionImages,
) -> Result<Vec<InstanceRef>> {
    let wanted: BTreeSet<(u32, u32)> = images.images.iter().copied().collect();
    let mut out: Vec<InstanceRef> =
        split.instances()?.into_iter().filter(|g| wanted.contains(&(g.scene_id, g.im_id))).collect();
    out.sort_by_key(|g| (g.scene_id, g.im_id, g.gt_id));
    Ok(out)
}

/// The median |t| of the estimates kept in `groups` and of the GT instances of the groups that kept one;
/// `None` where none kept one.
fn translation_scale(
    gts: &[InstanceRef],
    estimates: &[Estimate],
    groups: &BTreeMap<ImageObject, (Vec<usize>, Vec<usize>)>,
) -> Option<TranslationScale> {
    let scored = groups.values().filter(|(_, est_ids)| !est_ids.is_empty());
    let est: Vec<f64> =
        scored.clone().flat_map(|(_, e)| e.iter().map(|&j| estimates[j].pose.t.norm())).collect();
    let gt: Vec<f64> = scored.flat_map(|(g, _)| g.iter().map(|&i| gts[i].pose.t.norm())).collect();
    Some(TranslationScale { estimates_median: median(est)?, gt_median_mm: median(gt)? })
}

/// The median of `values` (the mean of the middle two for an even count); `None` for none.
fn median(mut values: Vec<f64>) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some(0.5 * (values[n / 2 - 1] + values[n / 2])),
    }
}

/// The mean over images of their estimates' `time`, as the BOP toolkit reports it: `None` where an estimate
/// gives none (a negative time, BOP's −1) or where an image's estimates differ by more than 1 ms (the toolkit
/// refuses such a file), then with the warning that names the first such image and counts the others.
fn time_per_image(estimates: &[Estimate]) -> (Option<f64>, Option<String>) {
    let mut times: BTreeMap<(u32, u32), f64> = BTreeMap::new();
    let mut differing: BTreeMap<(u32, u32), (f64, f64)> = BTreeMap::new();
    for e in estimates {
        if e.time.is_nan() || e.time < 0.0 {
            return (None, None);
        }
        let t = *times.entry((e.scene_id, e.im_id)).or_insert(e.time);
        if (t - e.time).abs() > 0.001 {
            differing.entry((e.scene_id, e.im_id)).or_insert((t, e.time));
        }
    }
    match differing.iter().next() {
        Some((&image, &pair)) => (None, Some(different_times_warning(image, pair, differing.len() - 1))),
        None => ((!times.is_empty()).then(|| times.values().sum::<f64>() / times.len() as f64), None),
    }
}

/// The warning that image `(scene_id, im_id)`'s estimates give the two `times`, as do those of `others`
/// other images.
fn different_times_warning((scene_id, im_id): (u32, u32), (a, b): (f64, f64), others: usize) -> String {
    let also = match others {
        0 => String::new(),
        1 => ", as do those of 1 other image".to_string(),
        n => format!(", as do those of {n} other images"),
    };
    format!(
        "the estimates of scene {scene_id} image {im_id} give different times ({a} and {b} s){also}: no time per \
         image is reported (the BOP toolkit refuses such a file)"
    )
}

/// What to warn of a results file of `estimates` estimates, `unmatched` of which no target of split `split`
/// takes, where none is scored: it holds none, or none names a target; `None` where some are scored.
fn unscored_warning(estimates: usize, unmatched: &UnmatchedEstimates, split: &str) -> Option<String> {
    if estimates == 0 {
        Some("the file holds no estimates: every target counts as missed".to_string())
    } else if unmatched.total() == estimates {
        Some(format!(
            "none of its {estimates} estimates names a target of split '{split}' (scene_id, im_id, obj_id): {}; \
             every target counts as missed",
            unmatched.describe()
        ))
    } else {
        None
    }
}

fn object_data(
    dataset: &Dataset,
    gts: &[InstanceRef],
    symmetric: &BTreeSet<u32>,
    set: ModelSet,
) -> Result<BTreeMap<u32, ObjectData>> {
    let ids: BTreeSet<u32> = gts.iter().map(|g| g.obj_id).collect();
    let list: Vec<u32> = ids.iter().copied().collect();
    Error::check_all("the models of the evaluated objects", check_models(dataset, &list, set))?;
    let mut out = BTreeMap::new();
    for id in ids {
        let info = dataset.model_info(id)?;
        let mesh = dataset.model(id, set)?;
        let context = dataset.model_path(id, set).display().to_string();
        out.insert(
            id,
            ObjectData {
                points: ModelPoints::new(&mesh.vertices, &context)?,
                diameter: info.diameter,
                symmetric: symmetric.contains(&id),
                transforms: symmetry_transforms(info, CONTINUOUS_STEPS),
            },
        );
    }
    Ok(out)
}

/// The percentage of `flags` that are true (0 for none).
fn pct(flags: impl Iterator<Item = bool>) -> f64 {
    let (mut n, mut k) = (0usize, 0usize);
    for f in flags {
        n += 1;
        k += f as usize;
    }
    if n == 0 {
        0.0
    } else {
        100.0 * k as f64 / n as f64
    }
}

/// Scores of instances given with their object's diameter; missing estimates are failures.
fn scores(items: &[(&InstanceResult, f64)]) -> Scores {
    let inf = f64::INFINITY;
    let diam = |get: &dyn Fn(&InstanceResult) -> f64| {
        let at = |k: f64| pct(items.iter().map(|(i, d)| get(i) < k * d));
        DiameterRecalls { d002: at(0.02), d005: at(0.05), d01: at(0.1) }
    };
    let ad = |i: &InstanceResult| i.ad.unwrap_or(inf);
    let adi = |i: &InstanceResult| i.errors.map_or(inf, |e| e.adi);
    let add = |i: &InstanceResult| i.errors.map_or(inf, |e| e.add);
    let proj: Vec<f64> = items.iter().map(|(i, _)| i.errors.map_or(inf, |e| e.proj)).collect();
    let rete = |max_re: f64, max_te: f64| {
        pct(items.iter().map(|(i, _)| i.re_te.is_some_and(|(r, t)| r < max_re && t < max_te)))
    };
    let auc = |get: &dyn Fn(&InstanceResult) -> f64| {
        let metres: Vec<f64> = items.iter().map(|(i, _)| get(i) / 1000.0).collect();
        100.0 * vocap_auc(&metres, 0.1)
    };
    Scores {
        add_s_or_add: diam(&ad),
        add_s: diam(&adi),
        add: diam(&add),
        proj2d: PixelRecalls { px2: recall(&proj, 2.0), px5: recall(&proj, 5.0), px10: recall(&proj, 10.0) },
        re_te: ReTeRecalls { deg2_cm2: rete(2.0, 20.0), deg5_cm5: rete(5.0, 50.0) },
        auc_add_s_or_add: auc(&ad),
        auc_add_s: auc(&adi),
        bop19: Bop19Recalls::of(items.iter().map(|(i, _)| &i.bop19_hits)),
    }
}

/// The plain mean of each score over objects (all zero for none).
fn mean_scores(list: &[Scores]) -> Scores {
    if list.is_empty() {
        return Scores::default();
    }
    let m = |f: &dyn Fn(&Scores) -> f64| list.iter().map(f).sum::<f64>() / list.len() as f64;
    let diam = |f: &dyn Fn(&Scores) -> DiameterRecalls| DiameterRecalls {
        d002: m(&|s| f(s).d002),
        d005: m(&|s| f(s).d005),
        d01: m(&|s| f(s).d01),
    };
    Scores {
        add_s_or_add: diam(&|s| s.add_s_or_add),
        add_s: diam(&|s| s.add_s),
        add: diam(&|s| s.add),
        proj2d: PixelRecalls {
            px2: m(&|s| s.proj2d.px2),
            px5: m(&|s| s.proj2d.px5),
            px10: m(&|s| s.proj2d.px10),
        },
        re_te: ReTeRecalls { deg2_cm2: m(&|s| s.re_te.deg2_cm2), deg5_cm5: m(&|s| s.re_te.deg5_cm5) },
        auc_add_s_or_add: m(&|s| s.auc_add_s_or_add),
        auc_add_s: m(&|s| s.auc_add_s),
        bop19: Bop19Recalls::mean(&list.iter().map(|s| s.bop19).collect::<Vec<_>>()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(scene_id: u32, im_id: u32, time: f64) -> Estimate {
        Estimate { scene_id, im_id, obj_id: 1, score: 1.0, pose: Pose::identity(), time }
    }

    #[test]
    fn the_time_per_image_is_the_mean_over_images_when_every_estimate_gives_its_images_time() {
        let two_images = [at(1, 0, 0.2), at(1, 0, 0.2005), at(1, 1, 0.4)];
        assert!((time_per_image(&two_images).0.unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(time_per_image(&[at(1, 0, 0.2), at(1, 1, -1.0)]), (None, None));
        let (time, warning) = time_per_image(&[at(1, 0, 0.2), at(1, 0, 0.25)]);
        assert_eq!(time, None);
        let warning = warning.unwrap();
        assert!(
            warning.contains("scene 1 image 0 give different times (0.2 and 0.25 s): no time"),
            "{warning}"
        );
        let three =
            [at(2, 5, 0.9), at(1, 3, 0.9), at(1, 3, 0.5), at(2, 5, 0.5), at(1, 4, 0.1), at(1, 4, 0.7)];
        let (time, warning) = time_per_image(&three);
        assert_eq!(time, None);
        let said =
            "scene 1 image 3 give different times (0.9 and 0.5 s), as do those of 2 other images: no time";
        assert!(warning.as_deref().unwrap().contains(said), "{warning:?}");
        let (_, warning) = time_per_image(&three[..4]);
        assert!(warning.unwrap().contains("0.5 s), as do those of 1 other image: no time"));
        assert_eq!(time_per_image(&[]), (None, None));
    }
}
