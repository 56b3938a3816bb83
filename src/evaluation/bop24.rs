//! The BOP Challenge 2024 6D detection scores: each image's 100 best-scored estimates against every GT
//! instance of their object there, matched greedily by score at each threshold of MSSD, MSPD and MSSD in mm,
//! and each object's average precision over its ranked estimates, as the BOP toolkit's `eval_bop24_pose.py`
//! computes them (its parameters).

use super::bop19::{match_greedily, Bop19Object};
use super::results_csv::Estimate;
use super::targets::DetectionImages;
use crate::bop::{InstanceRef, ModelSet, Split};
use crate::error::Result;
use crate::geometry::{Intrinsics, Pose};
use crate::metrics::{
    average_precision, fraction_thresholds, mspd, mspd_thresholds, mssd, mssd_mm_thresholds, spheres_overlap,
    MSPD_REFERENCE_WIDTH,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};

/// GT instances less visible than this fraction are not to be found: estimates matched to them are ignored.
pub const BOP24_VISIB_GT_MIN: f64 = 0.1;

/// The estimates of an image that count: its best-scored ones, this many (the toolkit drops the rest).
pub const BOP24_ESTIMATES_PER_IMAGE: usize = 100;

/// Mean average precisions, %.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Bop24Precisions {
    /// mAP, the mean of the MSSD and MSPD ones: BOP'24's 6D detection score.
    pub map: f64,
    /// Over MSSD, thresholds 0.05 … 0.5 of the diameter (BOP'25's score).
    pub map_mssd: f64,
    /// Over MSPD, thresholds 5 … 50 px at 640 px wide.
    pub map_mspd: f64,
    /// Over MSSD, thresholds 2 … 20 mm (BOP'25's score in mm).
    pub map_mssd_mm: f64,
}

impl Bop24Precisions {
    /// The precisions from the three means, mAP theirs of MSSD and MSPD.
    fn new(map_mssd: f64, map_mspd: f64, map_mssd_mm: f64) -> Self {
        Bop24Precisions { map: (map_mssd + map_mspd) / 2.0, map_mssd, map_mspd, map_mssd_mm }
    }
}

/// One object's average precision at each threshold, %.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Bop24Curves {
    /// At MSSD 0.05, 0.10, …, 0.50 of the diameter.
    pub mssd: Vec<f64>,
    /// At MSPD 5, 10, …, 50 px.
    pub mspd: Vec<f64>,
    /// At MSSD 2, 4, …, 20 mm.
    pub mssd_mm: Vec<f64>,
}

/// One object's 6D detection scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bop24Object {
    /// GT instances to find: those visible at least `BOP24_VISIB_GT_MIN`.
    pub instances: usize,
    /// Less visible GT instances: an estimate matched to one is neither right nor wrong.
    pub hidden: usize,
    /// Estimates ranked (of the object, in images that hold it).
    pub estimates: usize,
    /// The mean average precisions.
    #[serde(flatten)]
    pub precisions: Bop24Precisions,
    /// The average precision at each threshold.
    pub ap: Bop24Curves,
}

/// The BOP'24 6D detection scores of a results file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bop24Report {
    /// Where the images come from.
    pub images: String,
    /// How many images.
    pub image_count: usize,
    /// The models whose vertices, diameters and symmetries the errors use.
    pub models: ModelSet,
    /// Estimates ranked, all objects together.
    pub estimates: usize,
    /// Estimates dropped for being below an image's `BOP24_ESTIMATES_PER_IMAGE` best.
    pub beyond_limit: usize,
    /// Estimates of images outside the task's.
    pub other_images: usize,
    /// Estimates of an object that has no GT instance in their image: left out, as the toolkit does.
    pub absent_objects: usize,
    /// Scores of each object with an instance to find.
    pub objects: BTreeMap<u32, Bop24Object>,
    /// The mean over those objects: the BOP leaderboard's numbers.
    pub mean: Bop24Precisions,
}

/// One (image, object): its GT instances and ranked estimates, and their errors.
#[derive(Default)]
struct Group {
    /// Indices into the instances, in `gt_id` order.
    gts: Vec<usize>,
    /// Indices into the estimates, best score first (file order among equals).
    estimates: Vec<usize>,
    /// [estimate][instance] errors, each as the thresholds take it: MSSD over the diameter (∞ where the
    /// translations are a diameter apart), MSPD × 640 / image width, MSSD in mm.
    errors: Vec<Vec<[f64; 3]>>,
}

/// MSSD (mm, ∞ where not computed) and MSPD (px) already computed, keyed by the GT instance's (scene id,
/// image id, gt id) and the estimate's index.
pub(super) type KnownErrors = HashMap<(u32, u32, u32, usize), (f64, f64)>;

/// What the 6D detection scores take: the task's images, their GT instances, the estimates (of the objects
/// `only`, or all) and the pairs' errors already computed.
pub(super) struct Detection<'a> {
    pub(super) images: &'a DetectionImages,
    pub(super) instances: &'a [InstanceRef],
    pub(super) estimates: &'a [Estimate],
    pub(super) only: Option<&'a [u32]>,
    pub(super) known: &'a KnownErrors,
}

/// Scores the estimates on the 6D detection task with the objects' BOP19 models (`set`), taking the pairs'
/// errors from `known` where it has them.
pub(super) fn score(
    split: &Split,
    d: &Detection,
    objects: &BTreeMap<u32, Bop19Object>,
    set: ModelSet,
) -> Result<Bop24Report> {
    let Detection { images, instances, estimates, only, known } = *d;
    let position: HashMap<(u32, u32), usize> =
        images.images.iter().enumerate().map(|(i, &k)| (k, i)).collect();
    // The toolkit's order: images as listed, an image's objects as their first instances come.
    let mut keyed: BTreeMap<(usize, u32, u32), Group> = BTreeMap::new();
    let mut key_of: HashMap<(u32, u32, u32), (usize, u32, u32)> = HashMap::new();
    for (i, g) in instances.iter().enumerate() {
        let key = *key_of.entry((g.scene_id, g.im_id, g.obj_id)).or_insert((
            position[&(g.scene_id, g.im_id)],
            g.gt_id,
            g.obj_id,
        ));
        keyed.entry(key).or_default().gts.push(i);
    }
    let (kept, beyond_limit) = best_per_image(estimates, |e| (e.scene_id, e.im_id), |e| e.score);
    let (mut other_images, mut absent_objects) = (0, 0);
    for kept in kept {
        let e = &estimates[kept];
        if only.is_some_and(|ids| !ids.contains(&e.obj_id)) {
            continue;
        }
        if !position.contains_key(&(e.scene_id, e.im_id)) {
            other_images += 1;
        } else if let Some(key) = key_of.get(&(e.scene_id, e.im_id, e.obj_id)) {
            keyed.entry(*key).or_default().estimates.push(kept);
        } else {
            absent_objects += 1;
        }
    }
    let mut groups: Vec<Group> = keyed.into_values().collect();
    let views = image_views(split, instances, &groups)?;
    let with_estimates = groups.iter().filter(|g| !g.estimates.is_empty()).count();
    let bar = crate::util::progress::bar(with_estimates as u64, "BOP24 errors");
    groups.par_iter_mut().filter(|group| !group.estimates.is_empty()).for_each(|group| {
        let first = &instances[group.gts[0]];
        let (k, width) = &views[&(first.scene_id, first.im_id)];
        let obj = &objects[&first.obj_id];
        group.errors = group
            .estimates
            .iter()
            .map(|&e| {
                let est = &estimates[e].pose;
                group
                    .gts
                    .iter()
                    .map(|&g| {
                        let inst = &instances[g];
                        let (mm, px) = known
                            .get(&(inst.scene_id, inst.im_id, inst.gt_id, e))
                            .copied()
                            .unwrap_or_else(|| mssd_mspd(obj, est, &inst.pose, k));
                        [mm / obj.diameter, MSPD_REFERENCE_WIDTH / *width as f64 * px, mm]
                    })
                    .collect()
            })
            .collect();
        bar.inc(1);
    });
    bar.finish_and_clear();
    let ranked: usize = groups.iter().map(|g| g.estimates.len()).sum();
    let objects_scored = object_scores(instances, estimates, &groups);
    let mean = |f: fn(&Bop24Precisions) -> f64| {
        let n = objects_scored.len().max(1) as f64;
        // From +0.0: an empty f64 sum is −0.0, which would print as "-0.0" for no object.
        objects_scored.values().fold(0.0, |sum, o| sum + f(&o.precisions)) / n
    };
    let mean = Bop24Precisions::new(mean(|p| p.map_mssd), mean(|p| p.map_mspd), mean(|p| p.map_mssd_mm));
    Ok(Bop24Report {
        images: images.source.clone(),
        image_count: images.images.len(),
        models: set,
        estimates: ranked,
        beyond_limit,
        other_images,
        absent_objects,
        objects: objects_scored,
        mean,
    })
}

/// MSSD (mm; ∞ where the translations are a diameter apart, as the toolkit skips it) and MSPD (px) of a pair.
fn mssd_mspd(obj: &Bop19Object, est: &Pose, gt: &Pose, k: &Intrinsics) -> (f64, f64) {
    let mm = if spheres_overlap(est, gt, obj.diameter) {
        mssd(&obj.points, est, gt, &obj.transforms)
    } else {
        f64::INFINITY
    };
    (mm, mspd(&obj.points, est, gt, k, &obj.transforms))
}

/// The items that count, image by image, as the toolkit keeps estimates: each image's
/// `BOP24_ESTIMATES_PER_IMAGE` best-scored (file order among equals), in file order of the images' first
/// items; their indices and the number dropped.
pub fn best_per_image<T>(
    items: &[T],
    image: impl Fn(&T) -> (u32, u32),
    score: impl Fn(&T) -> f64,
) -> (Vec<usize>, usize) {
    let mut order: Vec<(u32, u32)> = Vec::new();
    let mut by_image: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (i, item) in items.iter().enumerate() {
        let list = by_image.entry(image(item)).or_insert_with(|| {
            order.push(image(item));
            Vec::new()
        });
        list.push(i);
    }
    let (mut kept, mut dropped) = (Vec::with_capacity(items.len()), 0);
    for key in order {
        let mut list = by_image.remove(&key).unwrap_or_default();
        list.sort_by(|&a, &b| score(&items[b]).total_cmp(&score(&items[a])));
        dropped += list.len().saturating_sub(BOP24_ESTIMATES_PER_IMAGE);
        kept.extend(list.into_iter().take(BOP24_ESTIMATES_PER_IMAGE));
    }
    (kept, dropped)
}

/// Each image's intrinsics and width (of its RGB file, else of the first camera), for the images with a
/// ranked estimate.
fn image_views(
    split: &Split,
    instances: &[InstanceRef],
    groups: &[Group],
) -> Result<HashMap<(u32, u32), (Intrinsics, u32)>> {
    let mut out = HashMap::new();
    for group in groups.iter().filter(|g| !g.estimates.is_empty()) {
        let g = &instances[group.gts[0]];
        if out.contains_key(&(g.scene_id, g.im_id)) {
            continue;
        }
        let scene = split.scene(g.scene_id)?;
        let k = scene.intrinsics(g.im_id)?;
        let width = scene.image_size(g.im_id).map_or(MSPD_REFERENCE_WIDTH as u32, |(w, _)| w);
        out.insert((g.scene_id, g.im_id), (k, width));
    }
    Ok(out)
}

fn visible(g: &InstanceRef) -> bool {
    g.info.as_ref().map_or(1.0, |i| i.visib_fract) >= BOP24_VISIB_GT_MIN
}

/// Each object's average precisions: at every threshold, the greedy matching inside each group, then the
/// object's estimates ranked by score over all its groups (the toolkit's order among equals), an estimate
/// matched to a visible instance right, one matched to a hidden instance left out, the others wrong.
fn object_scores(
    instances: &[InstanceRef],
    estimates: &[Estimate],
    groups: &[Group],
) -> BTreeMap<u32, Bop24Object> {
    let mut by_object: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, group) in groups.iter().enumerate() {
        by_object.entry(instances[group.gts[0]].obj_id).or_default().push(i);
    }
    let kinds: [(usize, [f64; 10]); 3] =
        [(0, fraction_thresholds()), (1, mspd_thresholds()), (2, mssd_mm_thresholds())];
    let mut out = BTreeMap::new();
    for (obj_id, members) in by_object {
        let gts = members.iter().flat_map(|&m| groups[m].gts.iter().map(|&g| &instances[g]));
        let to_find = gts.clone().filter(|g| visible(g)).count();
        if to_find == 0 {
            continue;
        }
        // (position in `members`, row in its group), best score first over all the object's groups.
        let mut ranked: Vec<(usize, usize)> = members
            .iter()
            .enumerate()
            .flat_map(|(p, &m)| (0..groups[m].estimates.len()).map(move |r| (p, r)))
            .collect();
        let score = |&(p, r): &(usize, usize)| estimates[groups[members[p]].estimates[r]].score;
        ranked.sort_by(|a, b| score(b).total_cmp(&score(a)));
        let curves: Vec<Vec<f64>> = kinds
            .iter()
            .map(|&(kind, thresholds)| {
                let tables: Vec<Vec<Vec<f64>>> = members
                    .iter()
                    .map(|&m| {
                        groups[m].errors.iter().map(|row| row.iter().map(|e| e[kind]).collect()).collect()
                    })
                    .collect();
                thresholds
                    .iter()
                    .map(|&th| {
                        let matches: Vec<Vec<Option<usize>>> =
                            tables.iter().map(|table| match_greedily(table, th)).collect();
                        let flags: Vec<bool> = ranked
                            .iter()
                            .filter_map(|&(p, r)| match matches[p][r] {
                                Some(col) => visible(&instances[groups[members[p]].gts[col]]).then_some(true),
                                None => Some(false),
                            })
                            .collect();
                        100.0 * average_precision(&flags, to_find)
                    })
                    .collect()
            })
            .collect();
        let mean = |c: &[f64]| c.iter().sum::<f64>() / c.len() as f64;
        let ap = Bop24Curves { mssd: curves[0].clone(), mspd: curves[1].clone(), mssd_mm: curves[2].clone() };
        out.insert(
            obj_id,
            Bop24Object {
                instances: to_find,
                hidden: gts.count() - to_find,
                estimates: ranked.len(),
                precisions: Bop24Precisions::new(mean(&ap.mssd), mean(&ap.mspd), mean(&ap.mssd_mm)),
                ap,
            },
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est(im_id: u32, score: f64) -> Estimate {
        Estimate { scene_id: 1, im_id, obj_id: 1, score, pose: Pose::identity(), time: -1.0 }
    }

    #[test]
    fn each_image_keeps_its_best_scored_estimates_in_file_order_among_equals() {
        let mut list: Vec<Estimate> =
            (0..BOP24_ESTIMATES_PER_IMAGE + 3).map(|i| est(0, (i % 7) as f64)).collect();
        list.insert(2, est(1, 0.5));
        let (kept, dropped) = best_per_image(&list, |e| (e.scene_id, e.im_id), |e| e.score);
        assert_eq!(dropped, 3);
        assert_eq!(kept.len(), BOP24_ESTIMATES_PER_IMAGE + 1);
        // Image 0 first (its estimate came first), best score first, equal scores in file order.
        assert_eq!(list[kept[0]].score, 6.0);
        assert!(kept[..BOP24_ESTIMATES_PER_IMAGE].windows(2).all(|w| {
            let (a, b) = (&list[w[0]], &list[w[1]]);
            a.score > b.score || (a.score == b.score && w[0] < w[1])
        }));
        // The three dropped are of the lowest score, 0, and the last in the file.
        assert_eq!(list[kept[BOP24_ESTIMATES_PER_IMAGE - 1]].score, 0.0);
        assert_eq!(kept[BOP24_ESTIMATES_PER_IMAGE], 2);
    }
}
