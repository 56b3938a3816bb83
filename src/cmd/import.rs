//! `dprost import --official CHECKPOINT.pth --out RUN_DIR --dataset DIR`: turn an authors' checkpoint into
//! a run folder (under their conventions) that `dprost eval --run` evaluates.

use super::Outcome;
use clap::Args;
use dprost::bop::ListFile;
use dprost::util::signal::ctrlc_flag;
use dprost::workflow::import_official::{import_official, ImportOptions};
use std::path::PathBuf;

/// Arguments of `dprost import`.
#[derive(Args)]
pub struct ImportArgs {
    /// The authors' checkpoint (a `.pth` saved by their Trainer, e.g. `model_best.pth`).
    #[arg(long, value_name = "CHECKPOINT.pth")]
    official: PathBuf,
    /// The run folder to create: a new or empty folder, or an earlier import's run folder, which is
    /// replaced. It is made beside it and renamed onto it once complete.
    #[arg(long, value_name = "RUN_DIR")]
    out: PathBuf,
    /// The BOP dataset the model is evaluated on (its models, and the training views of the references).
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// The object the model refines [default: the checkpoint's obj_list, else every object].
    #[arg(long, conflicts_with = "objects")]
    obj_id: Option<u32>,
    /// The objects the model refines (comma-separated ids), e.g. LM-O's 1,5,6,8,9,10,11,12.
    #[arg(long, value_delimiter = ',', value_name = "IDS")]
    objects: Option<Vec<u32>>,
    /// The folder of the references carved under the authors' conventions; missing ones are carved (none for
    /// a `use_mesh` checkpoint, which renders the dataset's meshes) [default: DIR/references_official].
    #[arg(long, value_name = "DIR")]
    references: Option<PathBuf>,
    /// The split the reference views are chosen from (a reference already there must have been carved from
    /// the same views).
    #[arg(long, default_value = "train")]
    split: String,
    /// Take the reference views only from the images this image list names (repeatable): `FILE` for
    /// `SS/IIIIII` lines with 1-based frames (DeepIM's and DProST's LM lists), `SCENE=FILE` for plain 0-based
    /// ids of one scene (GDR-Net's). LM's training images are such a list within its `test` split.
    #[arg(long = "list", value_name = "[SCENE=]FILE")]
    lists: Vec<ListFile>,
}

/// Runs `dprost import`.
pub fn run(args: ImportArgs) -> anyhow::Result<Outcome> {
    let objects = match (args.obj_id, args.objects) {
        (Some(id), _) => vec![id],
        (None, Some(ids)) => ids,
        (None, None) => Vec::new(),
    };
    let opts = ImportOptions {
        checkpoint: args.official.clone(),
        out: args.out.clone(),
        dataset: args.dataset.clone(),
        objects,
        references: args.references,
        carve_split: args.split,
        carve_lists: args.lists,
        stop: ctrlc_flag()?,
    };
    let done = import_official(&opts)?;
    let c = &done.checkpoint;
    println!(
        "{}: {:?}, {} stages{}, epoch {}",
        args.official.display(),
        c.backbone,
        c.stages,
        if c.module_prefix { " (DDP `module.` prefix)" } else { "" },
        c.settings.epoch.map_or("unknown".to_string(), |e| e.to_string())
    );
    if c.uses_mesh() {
        println!(
            "trained with use_mesh: the run renders the dataset's meshes as their pytorch3d renderer does"
        );
    }
    for path in &done.carved {
        println!("carved {} (authors' conventions)", path.display());
    }
    for path in &done.found {
        println!("using {}", path.display());
    }
    println!("wrote {} for objects {:?} (model.compat = \"official\")", args.out.display(), done.objects);
    println!(
        "evaluate it with: dprost eval --run {} --dataset {} --split test --detections FILE (or --gt-boxes) --out DIR",
        args.out.display(),
        args.dataset.display()
    );
    Ok(Outcome::Done)
}
