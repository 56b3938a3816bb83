//! Importing an authors' checkpoint: read and check it, make sure every object it refines has a reference
//! carved under the authors' conventions (carving the missing ones) unless it renders meshes, and write the
//! run folder.

use crate::bop::{Dataset, ListFile};
use crate::compat::Compat;
use crate::config::TrainConfig;
use crate::error::{Error, Result};
use crate::reference::{build_reference, reference_path, CarveOptions, ReferenceFeature};
use crate::run::official::{read_official, ImportTarget, OfficialCheckpoint};
use std::path::{Path, PathBuf};

/// What [`import_official`] does.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportOptions {
    /// The authors' `.pth` file.
    pub checkpoint: PathBuf,
    /// The run folder to create.
    pub out: PathBuf,
    /// The BOP dataset root.
    pub dataset: PathBuf,
    /// The objects; empty = the checkpoint's `obj_list`, else every object of the dataset.
    pub objects: Vec<u32>,
    /// The reference folder; `None` = `DATASET/references_official`.
    pub references: Option<PathBuf>,
    /// The split the missing references are carved from.
    pub carve_split: String,
    /// Image lists restricting the carving views to their images (empty = the whole split).
    pub carve_lists: Vec<ListFile>,
}

/// What [`import_official`] did.
#[derive(Debug)]
pub struct ImportOutput {
    /// The checkpoint as read.
    pub checkpoint: OfficialCheckpoint,
    /// The run's config.
    pub config: TrainConfig,
    /// The objects the run refines.
    pub objects: Vec<u32>,
    /// The references carved now.
    pub carved: Vec<PathBuf>,
    /// The references that were there already.
    pub found: Vec<PathBuf>,
}

/// Reads `opts.checkpoint`, carves the missing references (`dprost carve --compat official`, with the
/// checkpoint's N_ref and S where its config gives them; none for a `use_mesh` checkpoint, whose run
/// renders the dataset's meshes) and writes the run folder `opts.out`, which
/// `dprost eval --run` evaluates. A reference that exists but was carved under dprost's conventions is an
/// error; nothing is written when any step fails before the run folder. The run's config holds absolute
/// paths, so the run folder works from any directory.
pub fn import_official(opts: &ImportOptions) -> Result<ImportOutput> {
    let checkpoint = read_official(&opts.checkpoint)?;
    let dataset = Dataset::open(&opts.dataset)?;
    let reference_dir = opts.references.clone().unwrap_or_else(|| opts.dataset.join("references_official"));
    let target = ImportTarget {
        dataset: opts.dataset.clone(),
        objects: opts.objects.clone(),
        reference_dir: reference_dir.clone(),
    };
    let mut config = checkpoint.config(&target)?.with_absolute_paths()?;
    if config.data.objects.is_empty() {
        config.data.objects = dataset.object_ids();
    }
    for &id in &config.data.objects {
        dataset.model_info(id)?;
    }
    let carve = CarveOptions {
        split: opts.carve_split.clone(),
        lists: opts.carve_lists.clone(),
        n_ref: checkpoint.settings.n_ref.unwrap_or(CarveOptions::default().n_ref),
        size: checkpoint.settings.ref_size.unwrap_or(CarveOptions::default().size),
        crop_size: checkpoint.settings.ref_size.unwrap_or(CarveOptions::default().crop_size),
        compat: Compat::Official,
        ..CarveOptions::default()
    };
    let (mut carved, mut found) = (Vec::new(), Vec::new());
    let references = if checkpoint.uses_mesh() { &[][..] } else { &config.data.objects[..] };
    if !references.is_empty() {
        crate::util::fs::create_dir_all(&reference_dir)?;
    }
    for &id in references {
        let path = reference_path(&reference_dir, id);
        if path.exists() {
            check_reference(&path)?;
            found.push(path);
            continue;
        }
        let built = build_reference(&dataset, id, &carve)?;
        built.feature.save(&path)?;
        carved.push(path);
    }
    checkpoint.write_run(&config, &opts.out)?;
    let objects = config.data.objects.clone();
    Ok(ImportOutput { checkpoint, config, objects, carved, found })
}

/// Refuses a reference carved under dprost's conventions.
fn check_reference(path: &Path) -> Result<()> {
    let feature = ReferenceFeature::load(path)?;
    if feature.compat != Compat::Official {
        return Err(Error::data(
            path.display().to_string(),
            "was carved under dprost's conventions; the authors' networks need `dprost carve --compat \
             official` (or give another --references folder)",
        ));
    }
    Ok(())
}
