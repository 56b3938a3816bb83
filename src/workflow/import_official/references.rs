//! The references of an import: every object's views are chosen from `--split` and `--list` on each import
//! (so a missing split or list is always an error), the missing references are carved, and those already
//! there must be the ones these flags and the checkpoint's settings carve.

use super::staging::Leftovers;
use crate::bop::Dataset;
use crate::compat::Compat;
use crate::error::{Error, Result};
use crate::reference::{
    carve_planned, plan_references, reference_path, CarveOptions, ReferenceFeature, ReferenceView,
};
use crate::util::{fs, progress};
use std::path::{Path, PathBuf};

/// The references an import carved, and those it found and checked.
#[derive(Debug, Default)]
pub struct References {
    /// Carved now.
    pub carved: Vec<PathBuf>,
    /// There already, from the same views at the same size.
    pub found: Vec<PathBuf>,
}

/// Carves into `dir` the references of `ids` that it lacks, and checks those it has against what `carve`
/// gives. `leftovers` records what an unfinished carving leaves.
pub fn prepare(
    dataset: &Dataset,
    ids: &[u32],
    dir: &Path,
    carve: &CarveOptions,
    leftovers: &Leftovers,
) -> Result<References> {
    let plans = plan_references(dataset, ids, carve).map_err(|e| naming_import_facts(e, carve.n_ref))?;
    let mut done = References::default();
    let bar = progress::bar(plans.len() as u64, "carve");
    for plan in &plans {
        let path = reference_path(dir, plan.obj_id);
        let carved = carve_planned(dataset, plan, carve)?.feature;
        if path.exists() {
            check_reference(&path, &carved, carve)?;
            done.found.push(path);
        } else {
            if !dir.exists() {
                fs::create_dir_all(dir)?;
                leftovers.push_if_empty(dir.to_path_buf());
            }
            let tmp = fs::tmp_path(&path);
            leftovers.push_whole(tmp.clone());
            carved.save(&path)?;
            leftovers.forget(&tmp);
            done.carved.push(path);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(done)
}

/// Refuses a reference carved under dprost's conventions, or from other views or at another size than
/// `carved`, the reference these flags and the checkpoint's settings carve.
fn check_reference(path: &Path, carved: &ReferenceFeature, carve: &CarveOptions) -> Result<()> {
    let stored = ReferenceFeature::load(path)?;
    if stored.compat != Compat::Official {
        return Err(Error::data(
            path.display().to_string(),
            "was carved under dprost's conventions; the authors' networks need `dprost carve --compat \
             official` (or give another --references folder)",
        ));
    }
    let same_views = stored.views.len() == carved.views.len()
        && stored.views.iter().zip(&carved.views).all(|(a, b)| same_view(a, b));
    if stored.size == carved.size && same_views {
        return Ok(());
    }
    let lists: Vec<String> = carve
        .lists
        .iter()
        .map(|l| {
            format!(" --list {}{}", l.scene.map(|s| format!("{s}=")).unwrap_or_default(), l.path.display())
        })
        .collect();
    Err(Error::data(
        path.display().to_string(),
        format!(
            "was carved from {} views ({}) at S = {}; the checkpoint's N_ref = {} views at S = {} from --split {}{} \
             are {}: remove it (the import carves it again) or give another --references folder",
            stored.views.len(),
            view_ids(&stored.views),
            stored.size,
            carve.n_ref,
            carve.size,
            carve.split,
            lists.concat(),
            view_ids(&carved.views)
        ),
    ))
}

/// Whether two reference views are the same instance at the same pose.
fn same_view(a: &ReferenceView, b: &ReferenceView) -> bool {
    let close = |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 1e-9 * p.abs().max(1.0));
    (a.scene_id, a.im_id, a.gt_id) == (b.scene_id, b.im_id, b.gt_id)
        && close(&a.rotation, &b.rotation)
        && close(&a.translation, &b.translation)
}

/// The views as `scene/image` ids, sorted.
fn view_ids(views: &[ReferenceView]) -> String {
    let mut ids: Vec<(u32, u32)> = views.iter().map(|v| (v.scene_id, v.im_id)).collect();
    ids.sort_unstable();
    ids.iter().map(|(s, i)| format!("{s}/{i}")).collect::<Vec<_>>().join(", ")
}

/// `err` with carve's advice to ask for fewer views (`--n-ref`, a flag import lacks) replaced by the fact
/// that the checkpoint fixes their number.
fn naming_import_facts(err: Error, n_ref: usize) -> Error {
    match err {
        Error::Data { context, msg } => match msg.split_once("; ask for at most") {
            Some((head, _)) => Error::Data {
                context,
                msg: format!(
                    "{head}: the checkpoint was trained with N_ref = {n_ref} (reference_loader.args.reference_N); \
                     give --split or --list images with more views of it"
                ),
            },
            None => Error::Data { context, msg },
        },
        Error::Problems { what, problems, total } => Error::Problems {
            what,
            problems: problems.into_iter().map(|p| naming_import_facts(p, n_ref)).collect(),
            total,
        },
        other => other,
    }
}
