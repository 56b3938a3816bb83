//! The BOP Challenge 2019 scores: each estimate's VSD, MSSD and MSPD against the GT instances of its object
//! in its image, and the average recalls AR_VSD, AR_MSSD, AR_MSPD and their mean AR, matching estimates to
//! GT instances afresh at every threshold as the BOP toolkit's `eval_calc_errors.py`/`eval_calc_scores.py`
//! do (`eval_bop19_pose.py`'s parameters).

use super::results_csv::Estimate;
use super::ImageObject;
use crate::bop::format::ModelsInfo;
use crate::bop::{Dataset, InstanceRef, ModelSet, Scene, Split};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use crate::metrics::{
    fraction_thresholds, mspd, mspd_thresholds, mssd, sphere_projections_overlap, spheres_overlap,
    symmetry_transforms, vsd, vsd_taus, DepthMap, ModelDepth, BOP19_SYMMETRY_STEPS, MSPD_REFERENCE_WIDTH,
    VSD_DELTA_MM,
};
use crate::render::PreparedMesh;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// How the BOP19 errors were computed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bop19Setup {
    /// The models whose vertices, meshes, diameters and symmetries they use: `models_eval/`, as the toolkit,
    /// where the dataset has it for every evaluated object, else `models/`.
    pub models: ModelSet,
    /// VSD's tolerance δ, mm.
    pub vsd_delta_mm: f64,
    /// Why VSD was not computed (then AR is not either); `None` when it was.
    pub vsd_skipped: Option<String>,
}

/// The BOP19 errors of one estimate against one GT instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bop19Errors {
    /// MSSD, mm; `None` where the toolkit does not compute it (the translations are a diameter or more
    /// apart: an error of ∞).
    pub mssd: Option<f64>,
    /// MSPD, px (in the image's own pixels: the thresholds scale it by 640 / width).
    pub mspd: f64,
    /// VSD at τ = 0.05, 0.10, …, 0.50 of the diameter; `None` where VSD was not computed.
    pub vsd: Option<Vec<f64>>,
}

/// The share of each BOP19 error's thresholds (for VSD, of its 10 τ × 10 thresholds) at which an estimate
/// matched an instance.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Bop19Hits {
    /// VSD's share; `None` where VSD was not computed.
    pub vsd: Option<f64>,
    /// MSSD's share.
    pub mssd: f64,
    /// MSPD's share.
    pub mspd: f64,
}

/// The BOP19 average recalls of a set of instances, %: the recall averaged over each error's thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Bop19Recalls {
    /// AR, the mean of the three; `None` without VSD.
    pub ar: Option<f64>,
    /// AR_VSD; `None` where VSD was not computed.
    pub ar_vsd: Option<f64>,
    /// AR_MSSD.
    pub ar_mssd: f64,
    /// AR_MSPD.
    pub ar_mspd: f64,
}

impl Bop19Recalls {
    /// The recalls of instances with these hits (all zero for none).
    pub fn of<'a>(hits: impl Iterator<Item = &'a Bop19Hits>) -> Self {
        let hits: Vec<&Bop19Hits> = hits.collect();
        if hits.is_empty() {
            return Bop19Recalls::default();
        }
        let n = hits.len() as f64;
        let ar_vsd = hits.iter().map(|h| h.vsd).sum::<Option<f64>>().map(|s| 100.0 * s / n);
        let ar_mssd = 100.0 * hits.iter().map(|h| h.mssd).sum::<f64>() / n;
        let ar_mspd = 100.0 * hits.iter().map(|h| h.mspd).sum::<f64>() / n;
        Bop19Recalls::new(ar_vsd, ar_mssd, ar_mspd)
    }

    /// The recalls, with AR their mean where VSD is there.
    pub fn new(ar_vsd: Option<f64>, ar_mssd: f64, ar_mspd: f64) -> Self {
        let ar = ar_vsd.map(|v| (v + ar_mssd + ar_mspd) / 3.0);
        Bop19Recalls { ar, ar_vsd, ar_mssd, ar_mspd }
    }

    /// The plain mean over sets (all zero for none; VSD only where every set has it).
    pub fn mean(list: &[Bop19Recalls]) -> Self {
        if list.is_empty() {
            return Bop19Recalls::default();
        }
        let n = list.len() as f64;
        let ar_vsd = list.iter().map(|r| r.ar_vsd).sum::<Option<f64>>().map(|s| s / n);
        Bop19Recalls::new(
            ar_vsd,
            list.iter().map(|r| r.ar_mssd).sum::<f64>() / n,
            list.iter().map(|r| r.ar_mspd).sum::<f64>() / n,
        )
    }
}

/// What one object contributes to the BOP19 (and BOP'24) errors.
pub(super) struct Bop19Object {
    pub(super) points: Vec<Vector3<f64>>,
    mesh: Option<PreparedMesh>,
    pub(super) diameter: f64,
    pub(super) transforms: Vec<Pose>,
}

/// The BOP19 errors of every (GT, estimate) pair and each GT instance's hits.
pub(super) struct Bop19Result {
    pub(super) setup: Bop19Setup,
    pub(super) errors: Vec<Bop19Errors>,
    pub(super) hits: Vec<Bop19Hits>,
    /// The models of the evaluated objects and of `also`'s.
    pub(super) objects: BTreeMap<u32, Bop19Object>,
}

/// The inputs `evaluate` has already gathered: the GT instances, the estimates, each (image, object)'s
/// instances and kept estimates (best score first), and every pair of them with the image's intrinsics.
pub(super) struct Matching<'a> {
    pub(super) gts: &'a [InstanceRef],
    pub(super) estimates: &'a [Estimate],
    pub(super) groups: &'a BTreeMap<ImageObject, (Vec<usize>, Vec<usize>)>,
    pub(super) pairs: &'a [(usize, usize)],
    pub(super) intrinsics: &'a HashMap<(u32, u32), Intrinsics>,
}

/// Computes the BOP19 errors of every pair (image by image, in parallel) and the hits of every instance;
/// the models it loads cover the objects `also` too.
pub(super) fn score(
    dataset: &Dataset,
    split: &Split,
    m: &Matching,
    skip_vsd: bool,
    also: &BTreeSet<u32>,
) -> Result<Bop19Result> {
    let ids: BTreeSet<u32> = m.gts.iter().map(|g| g.obj_id).chain(also.iter().copied()).collect();
    let (models, infos) = models_for(dataset, &ids)?;
    let mut by_image: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for (p, &(g, _)) in m.pairs.iter().enumerate() {
        by_image.entry((m.gts[g].scene_id, m.gts[g].im_id)).or_default().push(p);
    }
    let vsd_skipped = if skip_vsd {
        Some("skipped on request (--skip-vsd)".to_string())
    } else {
        missing_vsd_inputs(split, by_image.keys())?
    };
    let objects = objects_for(dataset, &ids, models, &infos, vsd_skipped.is_none())?;
    let fallback_width = dataset.cameras().values().next().map_or(MSPD_REFERENCE_WIDTH as u32, |c| c.width);
    let bar = crate::util::progress::bar(m.pairs.len() as u64, "BOP19 errors");
    let per_image: Vec<Vec<(usize, Bop19Errors, f64)>> = by_image
        .par_iter()
        .map(|(&image, ps)| {
            let scene = split.scene(image.0)?;
            let depth = if vsd_skipped.is_none() { Some(read_depth(&scene, image.1)?) } else { None };
            let (width, height) = match &depth {
                Some(d) => d.dimensions(),
                None => scene.image_size(image.1).unwrap_or((fallback_width, 0)),
            };
            let view = View { k: &m.intrinsics[&image], depth: depth.as_ref(), width, height };
            let mut gt_renders: HashMap<usize, ModelDepth> = HashMap::new();
            let out = ps
                .iter()
                .map(|&p| {
                    let (g, e) = m.pairs[p];
                    let obj = &objects[&m.gts[g].obj_id];
                    let errors = pair_errors(obj, &m.estimates[e].pose, &m.gts[g].pose, &view, |mesh| {
                        gt_renders.entry(g).or_insert_with(|| view.render(mesh, &m.gts[g].pose)).clone()
                    });
                    bar.inc(1);
                    (p, errors, MSPD_REFERENCE_WIDTH / width as f64)
                })
                .collect();
            Ok(out)
        })
        .collect::<Result<_>>()?;
    bar.finish_and_clear();
    // Every pair is in exactly one image: in pair order, the errors line up with `m.pairs`.
    let mut flat: Vec<(usize, Bop19Errors, f64)> = per_image.into_iter().flatten().collect();
    flat.sort_by_key(|(p, _, _)| *p);
    let normalised: Vec<Normalised> = flat
        .iter()
        .map(|(p, x, factor)| Normalised {
            mssd: x.mssd.map_or(f64::INFINITY, |v| v / objects[&m.gts[m.pairs[*p].0].obj_id].diameter),
            mspd: factor * x.mspd,
        })
        .collect();
    let errors: Vec<Bop19Errors> = flat.into_iter().map(|(_, x, _)| x).collect();
    let hits = hits(m, &errors, &normalised, vsd_skipped.is_none());
    let setup = Bop19Setup { models, vsd_delta_mm: VSD_DELTA_MM, vsd_skipped };
    Ok(Bop19Result { setup, errors, hits, objects })
}

/// One test image as the errors see it: its intrinsics, its depth (`None` without VSD) and its size.
struct View<'a> {
    k: &'a Intrinsics,
    depth: Option<&'a DepthMap>,
    width: u32,
    height: u32,
}

impl View<'_> {
    /// The depth render of `mesh` at `pose` in this image.
    fn render(&self, mesh: &PreparedMesh, pose: &Pose) -> ModelDepth {
        ModelDepth::render(mesh, pose, self.k, self.width as usize, self.height as usize)
    }
}

/// The BOP19 errors of an estimate against a GT pose, with the toolkit's shortcuts (MSSD ∞ for translations a
/// diameter apart, VSD 1 where the spheres' projections do not overlap); `gt_render` gives the GT's depth.
fn pair_errors(
    obj: &Bop19Object,
    est: &Pose,
    gt: &Pose,
    view: &View,
    gt_render: impl FnOnce(&PreparedMesh) -> ModelDepth,
) -> Bop19Errors {
    let vsd = match (view.depth, &obj.mesh) {
        (Some(depth), Some(mesh)) => Some(if sphere_projections_overlap(est, gt, obj.diameter / 2.0) {
            let est_depth = view.render(mesh, est);
            vsd(depth, view.k, &est_depth, &gt_render(mesh), VSD_DELTA_MM, &vsd_taus(), obj.diameter)
        } else {
            vec![1.0; vsd_taus().len()]
        }),
        _ => None,
    };
    Bop19Errors {
        mssd: spheres_overlap(est, gt, obj.diameter).then(|| mssd(&obj.points, est, gt, &obj.transforms)),
        mspd: mspd(&obj.points, est, gt, view.k, &obj.transforms),
        vsd,
    }
}

/// The depth image VSD compares against, mm; where it, or the RGB image whose size it is checked against,
/// cannot be read, or their sizes differ, the error names that file, keeps its kind and says that
/// `--skip-vsd` leaves VSD out.
fn read_depth(scene: &Scene, im_id: u32) -> Result<DepthMap> {
    const HINT: &str = "VSD cannot use it (--skip-vsd leaves VSD out)";
    scene.depth_mm(im_id).map_err(|e| match e {
        Error::Malformed { path, line, msg, source } => {
            Error::Malformed { path, line, msg: format!("{msg}: {HINT}"), source }
        }
        Error::Io { path, source } => {
            let source = std::io::Error::new(source.kind(), format!("{source}: {HINT}"));
            Error::Io { path, source }
        }
        Error::Data { context, msg } => Error::Data { context, msg: format!("{msg}: {HINT}") },
        other => other,
    })
}

/// `models_eval/` with its `models_info.json` where that lists every object and its PLY files exist, else
/// `models/` with its own (warned: BOP evaluates with `models_eval/`).
fn models_for(dataset: &Dataset, ids: &BTreeSet<u32>) -> Result<(ModelSet, ModelsInfo)> {
    let set = ModelSet::ModelsEval;
    let dir = dataset.root().join(set.dir_name());
    let lacking = match dataset.models_info_of(set)? {
        None => format!("{} has no models_info.json", dir.display()),
        Some(info) => {
            match ids.iter().find(|&&id| !info.contains_key(&id) || !dataset.model_path(id, set).is_file()) {
                None => return Ok((set, info)),
                Some(id) => format!(
                    "{} lacks object {id} (its PLY file or its models_info.json entry)",
                    dir.display()
                ),
            }
        }
    };
    tracing::warn!("{lacking}: the BOP19 errors use models/ (the BOP toolkit uses models_eval/)");
    let models = ModelSet::Models;
    Ok((models, dataset.models_info_of(models)?.unwrap_or_default()))
}

/// Why VSD cannot be computed: the files it reads that are missing, each image's depth file and the RGB
/// file whose size the depth is checked against (the first named, with the count).
fn missing_vsd_inputs<'a>(
    split: &Split,
    images: impl Iterator<Item = &'a (u32, u32)>,
) -> Result<Option<String>> {
    let mut missing = Vec::new();
    for &(scene_id, im_id) in images {
        let scene = split.scene(scene_id)?;
        let depth = scene.depth_path(im_id);
        if !depth.is_file() {
            missing.push(format!("no depth image {}", depth.display()));
        }
        if let Err(e @ Error::Io { .. }) = scene.rgb_path(im_id) {
            missing.push(format!("no RGB image, whose size its depth image must have: {e}"));
        }
    }
    Ok(missing.first().map(|first| {
        let more = if missing.len() > 1 {
            format!(" and {} more missing files", missing.len() - 1)
        } else {
            String::new()
        };
        format!("{first}{more}")
    }))
}

fn objects_for(
    dataset: &Dataset,
    ids: &BTreeSet<u32>,
    set: ModelSet,
    infos: &ModelsInfo,
    with_meshes: bool,
) -> Result<BTreeMap<u32, Bop19Object>> {
    let mut out = BTreeMap::new();
    for &id in ids {
        let info = match infos.get(&id) {
            Some(info) => info,
            None => dataset.model_info(id)?,
        };
        let mesh = dataset.model(id, set)?;
        out.insert(
            id,
            Bop19Object {
                points: mesh.points_f64(),
                mesh: if with_meshes { Some(PreparedMesh::new(&mesh)?) } else { None },
                diameter: info.diameter,
                transforms: symmetry_transforms(info, BOP19_SYMMETRY_STEPS),
            },
        );
    }
    Ok(out)
}

/// MSSD and MSPD of a pair as the thresholds take them: MSSD over the diameter (∞ where not computed), MSPD
/// times 640 / image width.
struct Normalised {
    mssd: f64,
    mspd: f64,
}

/// Each GT instance's hits: at every threshold of every error, the group's estimates, best score first,
/// each take the unmatched instance of lowest error below the threshold (the toolkit's `match_poses`).
fn hits(m: &Matching, errors: &[Bop19Errors], normalised: &[Normalised], with_vsd: bool) -> Vec<Bop19Hits> {
    let mut pair_of: HashMap<(usize, usize), usize> = HashMap::with_capacity(m.pairs.len());
    for (p, &pair) in m.pairs.iter().enumerate() {
        pair_of.insert(pair, p);
    }
    let mut out = vec![Bop19Hits { vsd: with_vsd.then_some(0.0), ..Bop19Hits::default() }; m.gts.len()];
    let fractions = fraction_thresholds();
    for (gt_ids, est_ids) in m.groups.values() {
        if est_ids.is_empty() {
            continue;
        }
        let table = |f: &dyn Fn(usize) -> f64| -> Vec<Vec<f64>> {
            est_ids.iter().map(|&e| gt_ids.iter().map(|&g| f(pair_of[&(g, e)])).collect()).collect()
        };
        let mssd = table(&|p| normalised[p].mssd);
        let mspd = table(&|p| normalised[p].mspd);
        for (i, n) in matched_counts(&mssd, &fractions).into_iter().enumerate() {
            out[gt_ids[i]].mssd = n as f64 / fractions.len() as f64;
        }
        for (i, n) in matched_counts(&mspd, &mspd_thresholds()).into_iter().enumerate() {
            out[gt_ids[i]].mspd = n as f64 / mspd_thresholds().len() as f64;
        }
        if with_vsd {
            let taus = vsd_taus().len();
            let mut counts = vec![0usize; gt_ids.len()];
            for t in 0..taus {
                let vsd = table(&|p| errors[p].vsd.as_ref().map_or(1.0, |v| v[t]));
                for (c, n) in counts.iter_mut().zip(matched_counts(&vsd, &fractions)) {
                    *c += n;
                }
            }
            for (i, n) in counts.into_iter().enumerate() {
                out[gt_ids[i]].vsd = Some(n as f64 / (taus * fractions.len()) as f64);
            }
        }
    }
    out
}

/// For each GT instance (column of `errors`, whose rows are the estimates best score first), the number of
/// `thresholds` at which an estimate matched it.
fn matched_counts(errors: &[Vec<f64>], thresholds: &[f64]) -> Vec<usize> {
    let mut counts = vec![0; errors.first().map_or(0, Vec::len)];
    for &th in thresholds {
        for g in match_greedily(errors, th).into_iter().flatten() {
            counts[g] += 1;
        }
    }
    counts
}

/// The toolkit's `match_poses` at one threshold: the estimates (rows of `errors`, best score first) each take
/// the unmatched GT instance (column) of lowest error below `th`; the column each took, if any.
pub(super) fn match_greedily(errors: &[Vec<f64>], th: f64) -> Vec<Option<usize>> {
    let mut taken = vec![false; errors.first().map_or(0, Vec::len)];
    errors
        .iter()
        .map(|row| {
            let mut best: Option<usize> = None;
            let mut best_error = th;
            for (g, &e) in row.iter().enumerate() {
                if !taken[g] && e < best_error {
                    best = Some(g);
                    best_error = e;
                }
            }
            if let Some(g) = best {
                taken[g] = true;
            }
            best
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matching_is_greedy_by_score_at_each_threshold() {
        // Two instances; the best-scoring estimate is nearest instance 1, the other nearest instance 0.
        let errors = vec![vec![0.3, 0.1], vec![0.2, 0.25]];
        // At 0.15 only the first matches (instance 1); at 0.22 the second takes instance 0; at 0.5 both.
        assert_eq!(matched_counts(&errors, &[0.15]), vec![0, 1]);
        assert_eq!(matched_counts(&errors, &[0.22]), vec![1, 1]);
        // The threshold is strict, and a taken instance cannot be matched twice.
        assert_eq!(matched_counts(&[vec![0.2]], &[0.2, 0.3]), vec![1]);
        assert_eq!(matched_counts(&[vec![0.2], vec![0.1]], &[0.2, 0.3]), vec![2]);
        assert_eq!(matched_counts(&[], &[0.1]), Vec::<usize>::new());
    }

    #[test]
    fn recalls_average_the_hits() {
        let hits = [
            Bop19Hits { vsd: Some(1.0), mssd: 0.5, mspd: 1.0 },
            Bop19Hits { vsd: Some(0.0), mssd: 0.0, mspd: 0.5 },
        ];
        let r = Bop19Recalls::of(hits.iter());
        assert_eq!((r.ar_vsd, r.ar_mssd, r.ar_mspd), (Some(50.0), 25.0, 75.0));
        assert_eq!(r.ar, Some(50.0));
        let without = Bop19Recalls::of([Bop19Hits { vsd: None, mssd: 1.0, mspd: 1.0 }].iter());
        assert_eq!((without.ar, without.ar_vsd, without.ar_mssd), (None, None, 100.0));
        assert_eq!(Bop19Recalls::mean(&[r, without]).ar, None);
        assert_eq!(Bop19Recalls::mean(&[r, r]), r);
    }
}
