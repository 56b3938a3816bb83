//! `dprost carve`: space-carve reference features and write a preview of each.

use super::Outcome;
use anyhow::Context;
use clap::Args;
use dprost::bop::{Dataset, ListFile};
use dprost::compat::Compat;
use dprost::reference::preview::preview;
use dprost::reference::reference_path;
use dprost::reference::{carve_planned, plan_references, CarveOptions, Interp, MIN_VISIB_FRACT};
use dprost::util::fs::write_png;
use std::path::PathBuf;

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
    /// Sampling of the views: nearest (paper) or bilinear.
    #[arg(long, default_value = "nearest", value_parser = ["nearest", "bilinear"])]
    interp: String,
    /// Conventions: dprost's, or the authors' (`official`: half-resolution RoIAlign views, voxels at
    /// −1 + 2i/S, summed colours, bilinear reads), which models imported with `dprost import --official` need.
    #[arg(long, default_value = "dprost", value_parser = ["dprost", "official"])]
    compat: String,
    /// Output folder: obj_{id:06}.safetensors and obj_{id:06}_preview.png per object.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `dprost carve`: checks every object's views first (all problems at once), then carves each.
pub fn run(args: CarveArgs) -> anyhow::Result<Outcome> {
    let interp: Interp = args.interp.parse()?;
    let opts = CarveOptions {
        split: args.split,
        lists: args.lists,
        n_ref: args.n_ref,
        size: args.size,
        crop_size: args.crop_size,
        interp,
        min_visib_fract: MIN_VISIB_FRACT,
        compat: if args.compat == "official" { Compat::Official } else { Compat::Dprost },
    };
    opts.validate()?;
    let dataset = Dataset::open(&args.dataset)?;
    let ids = match args.obj_id {
        Some(id) => vec![id],
        None => dataset.object_ids(),
    };
    let plans = plan_references(&dataset, &ids, &opts)?;
    dprost::util::fs::create_dir_all(&args.out).context("cannot create the output folder")?;
    let bar = dprost::util::progress::bar(ids.len() as u64, "carve");
    for plan in &plans {
        let (id, start) = (plan.obj_id, std::time::Instant::now());
        let carved = carve_planned(&dataset, plan, &opts).with_context(|| format!("carving object {id}"))?;
        let path = reference_path(&args.out, id);
        carved.feature.save(&path)?;
        let preview_path = args.out.join(format!("obj_{id:06}_preview.png"));
        write_png(&preview_path, &preview(&carved.views, &carved.feature))?;
        let kept = carved.feature.mask.iter().filter(|&&m| m >= 0.5).count();
        bar.suspend(|| {
            println!(
                "object {id}: {} views, {kept} of {} voxels kept ({:.1} %), {:.2} s → {} (preview {})",
                carved.views.len(),
                carved.feature.mask.len(),
                100.0 * kept as f64 / carved.feature.mask.len() as f64,
                start.elapsed().as_secs_f64(),
                path.display(),
                preview_path.display()
            )
        });
        bar.inc(1);
    }
    bar.finish();
    Ok(Outcome::Done)
}
