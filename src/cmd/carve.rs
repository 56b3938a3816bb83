//! `dprost carve`: space-carve reference features and write a preview of each.

use super::Outcome;
use anyhow::Context;
use clap::Args;
use dprost::bop::{Dataset, ListFile};
use dprost::compat::Compat;
use dprost::reference::{
    carve_planned, plan_references, remove_stale_temps, CarveOptions, Interp, NRefSetting, MIN_VISIB_FRACT,
};
use dprost::util::signal::ctrlc_flag;
use std::path::{Path, PathBuf};

/// Arguments of `dprost carve`.
#[derive(Args)]
pub struct CarveArgs {
    /// The BOP dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// The object to carve.
    #[arg(long, required_unless_present = "all", conflicts_with = "all")]
    obj_id: Option<u32>,
    /// Carve every object of models_info.json.
    #[arg(long)]
    all: bool,
    /// The split the reference views come from.
    #[arg(long, default_value = "train")]
    split: String,
    /// Take the reference views only from the images this image list names (repeatable): `FILE` for
    /// `SS/IIIIII` lines with 1-based frames (DeepIM's and DProST's LM lists), `SCENE=FILE` for plain 0-based
    /// ids of one scene (GDR-Net's). LM's training images are such a list within its `test` split.
    #[arg(long = "list", value_name = "[SCENE=]FILE")]
    lists: Vec<ListFile>,
    /// Number of reference views.
    #[arg(long, default_value_t = 8)]
    n_ref: usize,
    /// Side S of the voxel volume.
    #[arg(long, default_value_t = 128)]
    size: usize,
    /// Side of each reference view's zoomed crop, in pixels.
    #[arg(long, default_value_t = 128)]
    crop_size: usize,
    /// Sampling of the views: nearest (paper) or bilinear [default: nearest]; `--compat official` reads
    /// bilinear, as the authors do, and takes no --interp.
    #[arg(long, value_parser = ["nearest", "bilinear"])]
    interp: Option<String>,
    /// Conventions: dprost's, or the authors' (`official`: half-resolution RoIAlign views, voxels at
    /// −1 + 2i/S, summed colours, bilinear reads), which models imported with `dprost import --official` need.
    #[arg(long, default_value = "dprost", value_parser = ["dprost", "official"])]
    compat: String,
    /// Output folder: obj_{id:06}.safetensors and obj_{id:06}_preview.png per object (the preview written
    /// first, so that a reference is there only with its own preview).
    #[arg(long)]
    out: PathBuf,
}

/// What a Ctrl-C that ends `dprost carve` keeps: the objects carved so far in `out`, and how to go on.
fn exit_note(out: &Path, done: &[u32], todo: &[u32]) -> String {
    let kept = if done.is_empty() {
        "no reference is complete yet".to_string()
    } else {
        format!("the references of objects {done:?} are complete in {}", out.display())
    };
    format!(
        "{kept}, objects {todo:?} are not carved (a temporary file, or a preview whose reference was not written \
         yet, may be left: the next carve removes or replaces them); the same command (`{}`) carves them again",
        super::command_line()
    )
}

/// Runs `dprost carve`: checks every object's views first (all problems at once), then carves each.
pub fn run(args: CarveArgs) -> anyhow::Result<Outcome> {
    let stop = ctrlc_flag()?;
    stop.set_exit_note(|| {
        format!("nothing is carved yet: the same command (`{}`) starts again", super::command_line())
    });
    let official = args.compat == "official";
    if let (true, Some(interp)) = (official, &args.interp) {
        return Err(dprost::Error::config(
            "--interp",
            format!(
                "{interp}: --compat official reads the views bilinear, as the authors do; leave --interp out"
            ),
        )
        .into());
    }
    let interp: Interp = args.interp.as_deref().unwrap_or("nearest").parse()?;
    let opts = CarveOptions {
        split: args.split,
        lists: args.lists,
        n_ref: args.n_ref,
        size: args.size,
        crop_size: args.crop_size,
        interp,
        min_visib_fract: MIN_VISIB_FRACT,
        compat: if official { Compat::Official } else { Compat::Dprost },
        n_ref_setting: NRefSetting::default(),
    };
    opts.validate()?;
    let dataset = Dataset::open(&args.dataset)?;
    let ids = match args.obj_id {
        Some(id) => vec![id],
        None => dataset.object_ids(),
    };
    let plans = plan_references(&dataset, &ids, &opts)?;
    dprost::util::fs::create_dir_all(&args.out).context("cannot create the output folder")?;
    for stale in remove_stale_temps(&args.out)? {
        eprintln!("removed {}, left by a carve that was cut off", stale.display());
    }
    let planned: Vec<u32> = plans.iter().map(|p| p.obj_id).collect();
    // Each object's note is set before its carving begins, the first one's before the bar says it started.
    let note_before = |done: usize| {
        let (out, carved_ids, todo) = (args.out.clone(), planned[..done].to_vec(), planned[done..].to_vec());
        move || exit_note(&out, &carved_ids, &todo)
    };
    stop.set_exit_note(note_before(0));
    let bar = dprost::util::progress::bar(ids.len() as u64, "carve");
    for (done, plan) in plans.iter().enumerate() {
        let (id, start) = (plan.obj_id, std::time::Instant::now());
        stop.set_exit_note(note_before(done));
        let carved = carve_planned(&dataset, plan, &opts).with_context(|| format!("carving object {id}"))?;
        let files = carved.write_into(&args.out)?;
        let (kept, voxels) = carved.kept_voxels();
        bar.suspend(|| {
            println!(
                "object {id}: {} views, {kept} of {voxels} voxels kept ({:.1} %), {:.2} s → {} (preview {})",
                carved.views.len(),
                100.0 * kept as f64 / voxels as f64,
                start.elapsed().as_secs_f64(),
                files.reference.display(),
                files.preview.display()
            )
        });
        bar.inc(1);
    }
    bar.finish();
    Ok(Outcome::Done)
}
