//! The references of an import: every object's views are chosen from `--split` and `--list` on each import
//! (so a missing split or list is always an error), the missing references are carved, and those already
//! there must be the ones these flags and the checkpoint's settings carve, as far as their files record it.

use super::staging::Leftovers;
use crate::bop::Dataset;
use crate::error::{Error, Result};
use crate::reference::{
    carve_planned, freshness, plan_references, reference_path, CarveOptions, CarvedFiles, Freshness,
};
use crate::util::{fs, progress};
use std::path::{Path, PathBuf};

/// The references an import carved, and those it found and checked.
#[derive(Debug, Default)]
pub struct References {
    /// Carved now.
    pub carved: Vec<PathBuf>,
    /// There already, carved with the same settings from the same views.
    pub found: Vec<PathBuf>,
}

/// Carves into `dir` the references of `ids` that it lacks, and checks those it has against what `carve`
/// gives (a file written before references recorded their carving is checked as far as it can be, with a
/// note saying so). `leftovers` records what an unfinished carving leaves.
pub fn prepare(
    dataset: &Dataset,
    ids: &[u32],
    dir: &Path,
    carve: &CarveOptions,
    leftovers: &Leftovers,
) -> Result<References> {
    let plans = plan_references(dataset, ids, carve)?;
    let mut done = References::default();
    let bar = progress::bar(plans.len() as u64, "carve");
    for plan in &plans {
        let path = reference_path(dir, plan.obj_id);
        match freshness(&path, plan, dataset.radius(plan.obj_id)?, carve)? {
            Freshness::Current => done.found.push(path),
            Freshness::Unrecorded => {
                progress::note(&format!(
                    "{}: written before reference files recorded their carving; its views, S and \
                     conventions are the ones asked for, whether its views were {}-pixel crops cannot be \
                     checked (`{}` carves it with the record)",
                    path.display(),
                    carve.crop_size,
                    recarve(dataset, dir, plan.obj_id, carve)
                ));
                done.found.push(path);
            }
            Freshness::Stale(differs) => {
                return Err(Error::data(
                    path.display().to_string(),
                    format!(
                        "was carved {}: carve it with the checkpoint's settings and these flags (`{}`), \
                         remove it (the import carves it again) or give another --references folder",
                        differs.join("; "),
                        recarve(dataset, dir, plan.obj_id, carve)
                    ),
                ))
            }
            Freshness::Missing => {
                let carved = carve_planned(dataset, plan, carve)?;
                if !dir.exists() {
                    fs::create_dir_all(dir)?;
                    leftovers.push_if_empty(dir.to_path_buf());
                }
                // Until its reference is written, the preview written before it is the import's too.
                let files = CarvedFiles::of(dir, plan.obj_id);
                let made = [vec![files.preview.clone()], files.temporaries().to_vec()].concat();
                made.iter().for_each(|p| leftovers.push_whole(p.clone()));
                carved.write_into(dir)?;
                made.iter().for_each(|p| leftovers.forget(p));
                done.carved.push(files.reference);
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(done)
}

/// The `dprost carve` command that carves object `obj_id`'s reference into `dir` as `carve` says.
fn recarve(dataset: &Dataset, dir: &Path, obj_id: u32, carve: &CarveOptions) -> String {
    format!(
        "dprost carve {} --dataset {} --obj-id {obj_id} --out {}",
        carve.flags(),
        dataset.root().display(),
        dir.display()
    )
}
