//! What a reference file records of its carving (the metadata key `carving`: the views' split and lists,
//! N_ref, the crop side, the sampling), and how a file compares with the carving asked for now.

use super::feature::{read_header, ReferenceHeader, ReferenceView};
use super::source::{CarveOptions, ReferencePlan};
use crate::compat::Compat;
use crate::error::Result;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The settings a reference was carved with besides S and the conventions, which have metadata keys of
/// their own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Carving {
    /// The split of the views.
    pub split: String,
    /// The image lists that kept the views to their images, in the order given (empty: the whole split).
    pub lists: Vec<ListedImages>,
    /// The number of views N_ref.
    pub n_ref: usize,
    /// The side of each view's zoomed crop in pixels.
    pub crop_size: usize,
    /// How the views were sampled: `nearest` or `bilinear`.
    pub interp: String,
    /// Candidates needed visib_fract above this.
    pub min_visib_fract: f64,
}

/// One image list of a carving: its file (absolute) and the scene of its plain ids.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ListedImages {
    /// The list file.
    pub file: PathBuf,
    /// The scene of a list of plain image ids.
    pub scene: Option<u32>,
}

/// How a reference file compares with the carving asked for.
#[derive(Debug, Clone, PartialEq)]
pub enum Freshness {
    /// There is no file.
    Missing,
    /// Carved with these settings from these views.
    Current,
    /// Written before files recorded their carving: its object, radius, S, conventions and views agree;
    /// its crop side and sampling cannot be checked.
    Unrecorded,
    /// Carved otherwise: each differing fact, as it follows "was carved" (e.g. "from 64-pixel view crops,
    /// not 128-pixel ones (--crop-size)").
    Stale(Vec<String>),
}

/// Compares the reference file `path` with the one `opts` carve for `plan` (an object of radius `radius`
/// mm), reading the file's header alone: what the volume depends on (conventions, object, radius, views, S,
/// crop side, sampling, split). The lists and the visibility bound count through the views they choose.
/// Errors: a file that is there but is not a reference.
pub fn freshness(path: &Path, plan: &ReferencePlan, radius: f64, opts: &CarveOptions) -> Result<Freshness> {
    if !path.exists() {
        return Ok(Freshness::Missing);
    }
    let stored = read_header(path)?;
    let mut differs = Vec::new();
    if stored.compat != opts.compat {
        differs.push(format!("under {}, not {}", conventions(stored.compat), conventions(opts.compat)));
    }
    if stored.obj_id != plan.obj_id {
        differs.push(format!("for object {}, not {}", stored.obj_id, plan.obj_id));
    }
    if (stored.radius - radius).abs() > 1e-6 * radius {
        differs.push(format!("with radius {} mm, not the model's {radius} mm", stored.radius));
    }
    let views = plan.reference_views();
    let same_views =
        stored.views.len() == views.len() && stored.views.iter().zip(&views).all(|(a, b)| same_view(a, b));
    if !same_views {
        let source = stored.carving.as_ref().map(|c| format!(" of {}", c.source())).unwrap_or_default();
        differs.push(format!(
            "from {} views ({}){source}, not the {} views ({}) that `{}` choose",
            stored.views.len(),
            view_ids(&stored.views),
            views.len(),
            view_ids(&views),
            opts.view_flags()
        ));
    }
    if stored.size != opts.size {
        differs.push(format!("at S = {}, not S = {} (--size)", stored.size, opts.size));
    }
    let Some(was) = stored.carving else {
        return Ok(if differs.is_empty() { Freshness::Unrecorded } else { Freshness::Stale(differs) });
    };
    let now = opts.carving()?;
    if was.crop_size != now.crop_size {
        differs.push(format!(
            "from {}-pixel view crops, not {}-pixel ones (--crop-size)",
            was.crop_size, now.crop_size
        ));
    }
    if was.interp != now.interp {
        differs.push(format!("with {} sampling, not {} (--interp)", was.interp, now.interp));
    }
    if was.split != now.split && same_views {
        differs.push(format!("from split {}, not {} (--split)", was.split, now.split));
    }
    Ok(if differs.is_empty() { Freshness::Current } else { Freshness::Stale(differs) })
}

/// The conventions as the messages name them.
fn conventions(compat: Compat) -> &'static str {
    match compat {
        Compat::Dprost => "dprost's conventions",
        Compat::Official => "the authors' conventions (--compat official)",
    }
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

impl Carving {
    /// Where the views came from, as carve's flags, quoted.
    fn source(&self) -> String {
        format!("`{}`", view_flags(&self.split, &self.lists))
    }
}

/// What to warn of the reference file `path` (its header `header`, object `obj_id` of the dataset at
/// `dataset`) where it was carved from view crops smaller than `crop_size`, the side of the crops the model
/// sees (`data.crop_size`), so that it holds less detail than they do, with the `dprost carve` command that
/// carves it from crops of that side; `None` where its crops were as large or larger (as the demo's, carved
/// from 128-pixel crops for 48-pixel training crops), the file predates the carving record, or it follows
/// the authors' conventions (whose code carves from crops of the reference's side S, which `import`
/// checks). The volume's S does not depend on the crop, so the model can use it as it is: a warning.
pub fn crop_size_warning(
    path: &Path,
    header: &ReferenceHeader,
    dataset: &Path,
    crop_size: usize,
) -> Option<String> {
    if header.compat != Compat::Dprost {
        return None;
    }
    let carving = header.carving.as_ref().filter(|c| c.crop_size < crop_size)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let flags = carve_flags(
        header.compat,
        &view_flags(&carving.split, &carving.lists),
        carving.n_ref,
        header.size,
        crop_size,
        &carving.interp,
    );
    Some(format!(
        "{}: object {}'s reference was carved from {}-pixel view crops, smaller than the {crop_size}-pixel crops \
         the model sees (data.crop_size), so it holds less detail than they do; it is used as it is, and \
         `dprost carve --dataset {} --obj-id {} --out {} {flags}` carves it from {crop_size}-pixel ones",
        path.display(),
        header.obj_id,
        carving.crop_size,
        dataset.display(),
        header.obj_id,
        dir.display(),
    ))
}

/// The flags of `dprost carve` that carve under `compat` from the views `views` (as [`view_flags`] gives
/// them) with N_ref `n_ref`, S `size`, `crop_size`-pixel crops and the sampling `interp` (which the authors'
/// conventions fix: not given under them), the conventions first.
pub(crate) fn carve_flags(
    compat: Compat,
    views: &str,
    n_ref: usize,
    size: usize,
    crop_size: usize,
    interp: &str,
) -> String {
    let (compat, interp) = match compat {
        Compat::Dprost => (String::new(), format!(" --interp {interp}")),
        Compat::Official => ("--compat official ".to_string(), String::new()),
    };
    format!("{compat}{views} --n-ref {n_ref} --size {size} --crop-size {crop_size}{interp}")
}

/// The flags of `dprost carve` that choose views from `split` and `lists`: `--split S [--list [SCENE=]FILE …]`.
pub(crate) fn view_flags(split: &str, lists: &[ListedImages]) -> String {
    let lists = lists.iter().map(ListedImages::flag);
    std::iter::once(format!("--split {split}")).chain(lists).collect::<Vec<_>>().join(" ")
}

impl ListedImages {
    /// The list as carve's flag: `--list [SCENE=]FILE`.
    pub fn flag(&self) -> String {
        let scene = self.scene.map(|s| format!("{s}=")).unwrap_or_default();
        format!("--list {scene}{}", self.file.display())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header of a reference of object 3 carved from `crop`-pixel view crops (`None`: unrecorded).
    fn header(crop: Option<usize>, compat: Compat) -> ReferenceHeader {
        ReferenceHeader {
            obj_id: 3,
            radius: 50.0,
            size: 16,
            views: Vec::new(),
            compat,
            carving: crop.map(|crop_size| Carving {
                split: "train".into(),
                lists: Vec::new(),
                n_ref: 8,
                crop_size,
                interp: "nearest".into(),
                min_visib_fract: 0.1,
            }),
        }
    }

    #[test]
    fn only_a_reference_carved_from_smaller_crops_than_the_models_is_warned_of() {
        let (file, data) = (Path::new("refs/obj_000003.safetensors"), Path::new("data/lm"));
        let warning = crop_size_warning(file, &header(Some(64), Compat::Dprost), data, 128).expect("smaller");
        assert!(
            warning.starts_with(
                "refs/obj_000003.safetensors: object 3's reference was carved from 64-pixel view crops, smaller \
                 than the 128-pixel crops the model sees"
            ),
            "{warning}"
        );
        assert!(warning.contains("--crop-size 128"), "{warning}");
        for (crop, compat) in
            [(Some(128), Compat::Dprost), (Some(256), Compat::Dprost), (None, Compat::Dprost)]
        {
            assert_eq!(crop_size_warning(file, &header(crop, compat), data, 128), None, "{crop:?}");
        }
        assert_eq!(crop_size_warning(file, &header(Some(64), Compat::Official), data, 128), None, "authors'");
    }
}
