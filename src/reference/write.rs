//! Writing one carved object's files into a reference folder, the preview first, so that a reference is
//! there only with its own preview; and the preview of a reference written before previews were.

use super::carve::View;
use super::feature::{preview_path, reference_path, ReferenceFeature};
use super::preview::preview;
use super::source::{zoomed_views, CarveOptions, Carved, ReferencePlan};
use crate::bop::Dataset;
use crate::error::Result;
use crate::util::fs::{remove_file_if_exists, tmp_path, write_png};
use std::path::{Path, PathBuf};

/// The files of one object's reference in a folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CarvedFiles {
    /// The reference feature, `obj_{id:06}.safetensors`.
    pub reference: PathBuf,
    /// Its preview, `obj_{id:06}_preview.png`.
    pub preview: PathBuf,
}

impl CarvedFiles {
    /// The files of object `obj_id`'s reference in `dir`.
    pub fn of(dir: &Path, obj_id: u32) -> Self {
        CarvedFiles { reference: reference_path(dir, obj_id), preview: preview_path(dir, obj_id) }
    }

    /// The temporary files an atomic write of them makes before renaming each onto its name.
    pub fn temporaries(&self) -> [PathBuf; 2] {
        [tmp_path(&self.preview), tmp_path(&self.reference)]
    }
}

impl Carved {
    /// Writes the carving into `dir` (which exists): removes the object's old reference, then writes its
    /// preview and then its reference, each atomically, so that a reference is there only with its own
    /// preview. A write cut off leaves at most a temporary file ([`super::remove_stale_temps`] removes it)
    /// or a preview without its reference (the next write replaces it).
    pub fn write_into(&self, dir: &Path) -> Result<CarvedFiles> {
        let files = CarvedFiles::of(dir, self.feature.obj_id);
        remove_file_if_exists(&files.reference)?;
        write_preview(&files.preview, &self.views, &self.feature)?;
        self.save(&files.reference)?;
        Ok(files)
    }

    /// The voxels the carving kept (mask ≥ 0.5), and all of them.
    pub fn kept_voxels(&self) -> (usize, usize) {
        let mask = &self.feature.mask;
        (mask.iter().filter(|&&m| m >= 0.5).count(), mask.len())
    }
}

/// Writes the preview of `feature`, carved from `views`, to `path`, atomically.
fn write_preview(path: &Path, views: &[View], feature: &ReferenceFeature) -> Result<()> {
    write_png(path, &preview(views, feature))
}

/// Writes the preview of the reference of `plan`'s object in `dir` where the reference is there and its
/// preview is not (a reference written before previews were), from the reference and its views zoomed
/// again as `opts` say, without carving; returns the preview written, if any.
pub fn write_missing_preview(
    dataset: &Dataset,
    dir: &Path,
    plan: &ReferencePlan,
    opts: &CarveOptions,
) -> Result<Option<PathBuf>> {
    let files = CarvedFiles::of(dir, plan.obj_id);
    if !files.reference.exists() || files.preview.exists() {
        return Ok(None);
    }
    let feature = ReferenceFeature::load(&files.reference)?;
    write_preview(&files.preview, &zoomed_views(dataset, plan, opts)?, &feature)?;
    Ok(Some(files.preview))
}
