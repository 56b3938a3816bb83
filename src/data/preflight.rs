//! The pre-flight of a training run: before the first step, every image the run will read (the real
//! training and validation images, the PBR images) is checked from its header, in parallel, and all
//! problems are reported at once, each naming its file.

use crate::bop::check::{check_images, ImageCheck};
use crate::bop::{Dataset, InstanceRef, Split};
use crate::config::DataConfig;
use crate::data::set::{Source, TrainingSet};
use crate::error::{Error, Result};
use std::collections::BTreeSet;
use std::time::Instant;

/// What the pre-flight checked.
#[derive(Debug, Clone, PartialEq)]
pub struct PreflightReport {
    /// Images checked.
    pub images: usize,
    /// Seconds it took.
    pub seconds: f64,
}

/// The distinct images of `instances`, each to be checked without masks (training reads the RGB only).
fn images_of<'a>(instances: impl Iterator<Item = &'a InstanceRef>) -> Vec<ImageCheck> {
    let unique: BTreeSet<(u32, u32)> = instances.map(|i| (i.scene_id, i.im_id)).collect();
    unique.into_iter().map(|(scene_id, im_id)| ImageCheck { scene_id, im_id, masks: Vec::new() }).collect()
}

/// Checks every image `set` will read (see [`check_images`]); `cfg` says which dataset root the PBR split
/// comes from, whose cameras its images are checked against. Errors list every problem found.
pub fn check_training_images(set: &TrainingSet, cfg: &DataConfig) -> Result<PreflightReport> {
    let started = Instant::now();
    let real = images_of(set.train.iter().chain(&set.validation));
    let mut problems = check_images(set.dataset(), set.split(Source::Real)?, &real);
    let mut count = real.len();
    if !set.pbr.is_empty() {
        let pbr = images_of(set.pbr.iter());
        let other_root = cfg.pbr.root.as_deref().map(Dataset::open).transpose()?;
        let cameras = other_root.as_ref().unwrap_or(set.dataset());
        let split: &Split = set.split(Source::Pbr)?;
        problems.extend(check_images(cameras, split, &pbr));
        count += pbr.len();
    }
    Error::check_all(format!("the pre-flight of {count} training images"), problems)?;
    Ok(PreflightReport { images: count, seconds: started.elapsed().as_secs_f64() })
}
