//! Importing an authors' checkpoint: read and check it, make sure every object it refines has a reference
//! carved under the authors' conventions from the asked views (carving the missing ones) unless it renders
//! meshes, and write the run folder, beside `--out` until it is complete.

mod references;
mod staging;

pub use staging::MARKER;

use crate::bop::{Dataset, ListFile};
use crate::compat::Compat;
use crate::config::TrainConfig;
use crate::error::Result;
use crate::reference::{CarveOptions, NRefSetting};
use crate::run::official::{imported_symmetric_objects, read_official, ImportTarget, OfficialCheckpoint};
use crate::util::fs;
use crate::util::progress::note;
use crate::util::signal::StopFlag;
use staging::{Leftovers, Staging};
use std::path::PathBuf;

/// What [`import_official`] does.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// The authors' `.pth` file.
    pub checkpoint: PathBuf,
    /// The run folder to create (or an earlier import's, which is replaced).
    pub out: PathBuf,
    /// The BOP dataset root.
    pub dataset: PathBuf,
    /// The objects; empty = the checkpoint's `obj_list`, else every object of the dataset.
    pub objects: Vec<u32>,
    /// The reference folder; `None` = `DATASET/references_official`.
    pub references: Option<PathBuf>,
    /// The split the reference views are chosen from.
    pub carve_split: String,
    /// Image lists restricting the reference views to their images (empty = the whole split).
    pub carve_lists: Vec<ListFile>,
    /// The Ctrl-C flag (`util::signal::ctrlc_flag`): an exit at once removes what the unfinished import
    /// made, saying that nothing of it is kept.
    pub stop: StopFlag,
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
    /// The references that were there already, checked to be the ones these views give.
    pub found: Vec<PathBuf>,
}

/// Reads `opts.checkpoint` (refusing objects outside its `obj_list`), carves the missing references
/// (`dprost carve --compat official`, with the checkpoint's N_ref and S where its config gives them; none
/// for a `use_mesh` checkpoint, whose run renders the dataset's meshes) and writes the run folder
/// `opts.out`, which `dprost eval --run` evaluates. A reference there already must have been carved under
/// the authors' conventions from the views these options choose, at that size. `opts.out` is missing,
/// empty or an earlier import's (then replaced); the run is made beside it and renamed onto it at the end,
/// so a failed or stopped import leaves no run folder, and nothing else than the references it finished.
/// The run's config holds absolute paths, so the run folder works from any directory. A Ctrl-C that ends
/// the process at once (`opts.stop`) removes what the import made first, as a failure does.
pub fn import_official(opts: &ImportOptions) -> Result<ImportOutput> {
    let out = opts.out.display().to_string();
    opts.stop.set_exit_note(move || {
        format!(
            "import stopped; nothing of it is kept ({out} is only made once complete; references already \
             carved stay and are reused): the same command starts it again"
        )
    });
    let leftovers = Leftovers::default();
    let cleanup = leftovers.clone();
    let done =
        opts.stop.with_exit_cleanup(move |exit| cleanup.remove_then(exit), || import(opts, &leftovers));
    if done.is_err() {
        leftovers.remove();
    }
    done
}

fn import(opts: &ImportOptions, leftovers: &Leftovers) -> Result<ImportOutput> {
    let staging = Staging::open(&opts.out, leftovers)?;
    note(&format!("import: reading {}", opts.checkpoint.display()));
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
    let data_dir = checkpoint.settings.data_dir.as_deref();
    config.data.symmetric_objects = imported_symmetric_objects(data_dir, &dataset, &config.data.objects)?;
    if let Some(ids) = &config.data.symmetric_objects {
        note(&format!(
            "import: data.symmetric_objects = {ids:?}, the objects the authors' code scores with ADD-S (its \
             data_dir {:?}), which differ from those models_info.json lists symmetries for",
            data_dir.unwrap_or_default()
        ));
    }
    let found = if checkpoint.uses_mesh() {
        if !opts.carve_lists.is_empty() || opts.references.is_some() {
            tracing::warn!(
                "{} is a use_mesh checkpoint: its run renders the dataset's meshes, so the reference flags \
                 (--list, --references, --split) are not used",
                opts.checkpoint.display()
            );
        }
        references::References::default()
    } else {
        let default = CarveOptions::default();
        let n_ref = checkpoint.settings.n_ref.unwrap_or(default.n_ref);
        let fixed_by = match checkpoint.settings.n_ref {
            Some(_) => "the checkpoint was trained with",
            None => "the checkpoint's config gives no reference_N, so the import carves the authors' default",
        };
        let carve = CarveOptions {
            split: opts.carve_split.clone(),
            lists: opts.carve_lists.clone(),
            n_ref,
            n_ref_setting: NRefSetting::Fixed(format!(
                "{fixed_by} N_ref = {n_ref} (reference_loader.args.reference_N); give --split or --list images \
                 with more views of it"
            )),
            size: checkpoint.settings.ref_size.unwrap_or(default.size),
            crop_size: checkpoint.settings.ref_size.unwrap_or(default.crop_size),
            compat: Compat::Official,
            ..default
        };
        note(&format!(
            "import: the references of objects {:?} in {}",
            config.data.objects,
            reference_dir.display()
        ));
        references::prepare(&dataset, &config.data.objects, &reference_dir, &carve, leftovers)?
    };
    note(&format!("import: writing the run folder {}", opts.out.display()));
    checkpoint.write_run(&config, staging.dir())?;
    let marker =
        serde_json::json!({ "checkpoint": fs::absolute(&opts.checkpoint)?, "dataset": config.data.root });
    fs::write_json_atomic(&staging.dir().join(MARKER), &marker)?;
    staging.install()?;
    let objects = config.data.objects.clone();
    Ok(ImportOutput { checkpoint, config, objects, carved: found.carved, found: found.found })
}
