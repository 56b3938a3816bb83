//! The checks of an object's model: its `models_info.json` entry, its PLY, and the warnings of a mesh that
//! is readable but looks wrong (another unit, stray vertices, an origin off the model), shared by the dataset
//! reader and `dprost synth --objects`.

use super::format::{ModelInfo, ModelsInfo};
use crate::error::{Error, Result};
use crate::mesh::{read_ply, Mesh};
use crate::util::fs::read_json_by_id;
use crate::util::progress::{warn_note, WarnedFiles};
use nalgebra::Vector3;
use std::path::Path;

/// Reads the `models_info.json` at `path` and refuses its first defect ([`ModelInfo::defect`]), naming
/// the file and the object.
///
/// [`ModelInfo::defect`]: super::ModelInfo::defect
pub fn read_models_info_file(path: &Path) -> Result<ModelsInfo> {
    let info: ModelsInfo = read_json_by_id(path, "object")?;
    match info.iter().find_map(|(id, i)| i.defect().map(|d| (id, d))) {
        Some((id, defect)) => Err(Error::malformed(path, None, format!("object {id}: {defect}"))),
        None => Ok(info),
    }
}

/// Reads the PLY model `path`: a mesh with at least one vertex, all finite, not all at the origin.
pub fn read_model(path: &Path) -> Result<Mesh> {
    let mesh = read_ply(path)?;
    if mesh.vertices.is_empty() {
        return Err(Error::malformed(path, None, "the model has no vertices"));
    }
    if let Some(i) = mesh.vertices.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
        return Err(Error::malformed(
            path,
            None,
            format!("vertex {i} is {:?}; vertices must be finite", mesh.vertices[i]),
        ));
    }
    if mesh.radius() <= 0.0 {
        return Err(Error::malformed(
            path,
            None,
            "every vertex is at the origin: the model has no extent (radius 0 mm), and dprost normalises an \
             object by its radius",
        ));
    }
    Ok(mesh)
}

/// How far a mesh's size may be from its `models_info.json` diameter d beyond what geometry allows: the
/// diagonal of a mesh's bounding box lies between d and √3·d, so a diagonal below d / 2 or above 2·√3·d
/// is not the same model at the same scale. Models in cm, inches or metres where the diameter is in mm
/// (factors 10, 25.4, 1000) fall far outside; a differently decimated mesh of the same object does not.
pub const SCALE_MARGIN: f64 = 2.0;

/// Why `mesh` does not look like the model of the `diameter` (mm) `models_info.json` gives, if it does not
/// (see [`SCALE_MARGIN`]), naming both sizes and the likely cause.
pub fn scale_mismatch(mesh: &Mesh, diameter: f64) -> Option<String> {
    let diagonal = mesh.bbox_diagonal();
    let (lo, hi) = (diameter / SCALE_MARGIN, SCALE_MARGIN * 3f64.sqrt() * diameter);
    if (lo..=hi).contains(&diagonal) {
        return None;
    }
    let ratio = diameter / diagonal;
    let cause = if (300.0..=3000.0).contains(&ratio) {
        "the model looks like it is in metres while BOP's models, GT and models_info.json are in mm"
    } else if ratio > 1.0 {
        "the model is much smaller than the diameter says (another unit than mm?)"
    } else {
        "the model is much larger than the diameter says (another unit, or a wrong diameter?)"
    };
    Some(format!(
        "its bounding box's diagonal is {diagonal:.4} but models_info.json gives the diameter {diameter} mm \
         (a diagonal lies between the diameter and √3 × it): {cause}; scores, carving and training use the \
         model as it is"
    ))
}

/// The smallest diameter (mm) that is not warned of: below it the object is under a millimetre across.
pub const MIN_DIAMETER_MM: f64 = 1.0;

/// How far the centre of a model's bounding box may lie from its origin, as a fraction of its radius, before
/// it is warned of: dprost normalises every object by its radius about the origin.
pub const MAX_CENTRE_OFFSET: f64 = 0.25;

/// By how much (a fraction) vertices that no face uses may raise the radius before they are warned of.
pub const STRAY_RADIUS_MARGIN: f64 = 0.01;

/// What looks wrong in `mesh` as the model of an object of `diameter` (mm): a diameter under
/// [`MIN_DIAMETER_MM`], vertices that no face uses where they raise the radius, and, of the vertices that
/// faces use (the shape drawn, so that stray vertices are blamed alone), a size that contradicts the diameter
/// ([`scale_mismatch`]) and a bounding box centred far from the origin ([`MAX_CENTRE_OFFSET`]).
pub fn model_doubts(mesh: &Mesh, diameter: f64) -> Vec<String> {
    let mut doubts = Vec::new();
    if diameter < MIN_DIAMETER_MM {
        doubts.push(format!(
            "models_info.json gives the diameter {diameter}, under {MIN_DIAMETER_MM} mm: BOP models are in mm \
             (is the model in metres?)"
        ));
    }
    let shape = drawn_vertices(mesh);
    doubts.extend(scale_mismatch(&shape, diameter));
    doubts.extend(stray_vertices(mesh, &shape));
    doubts.extend(off_centre(&shape));
    doubts
}

/// The vertices of `mesh` that its faces use, as a mesh without faces (all of them for a point cloud).
pub fn drawn_vertices(mesh: &Mesh) -> Mesh {
    if mesh.faces.is_empty() {
        return Mesh { vertices: mesh.vertices.clone(), ..Mesh::default() };
    }
    let mut used = vec![false; mesh.vertices.len()];
    mesh.faces.iter().flatten().for_each(|&i| used[i as usize] = true);
    let vertices = mesh.vertices.iter().zip(used).filter(|(_, u)| *u).map(|(v, _)| *v).collect();
    Mesh { vertices, ..Mesh::default() }
}

/// The vertices of `mesh` outside `shape` ([`drawn_vertices`]), when they raise the radius by more than
/// [`STRAY_RADIUS_MARGIN`].
fn stray_vertices(mesh: &Mesh, shape: &Mesh) -> Option<String> {
    let (with, without) = (mesh.radius(), shape.radius());
    if with <= (1.0 + STRAY_RADIUS_MARGIN) * without {
        return None;
    }
    let n = mesh.vertices.len() - shape.vertices.len();
    let (these, make, them) = if n == 1 { ("vertex", "makes", "it") } else { ("vertices", "make", "them") };
    Some(format!(
        "{n} {these} that no face uses {make} its radius {with:.1} mm, {without:.1} mm without {them}: the \
         object is normalised by its radius (carving and training see it shrunk), so remove {them} (scores \
         use every vertex, as the BOP toolkit does)"
    ))
}

/// The offset of the bounding box's centre from the origin, when it is over [`MAX_CENTRE_OFFSET`] of the
/// radius.
fn off_centre(mesh: &Mesh) -> Option<String> {
    let (lo, hi) = mesh.bounds();
    let centre = Vector3::from_fn(|d, _| (lo[d] + hi[d]) / 2.0);
    let radius = mesh.radius();
    if centre.norm() <= MAX_CENTRE_OFFSET * radius {
        return None;
    }
    Some(format!(
        "the centre of its bounding box is at ({:.1}, {:.1}, {:.1}) mm, {:.1} mm from the origin, with the radius \
         {radius:.1} mm: the object is normalised by its radius about the origin (carving and training see it \
         small and off-centre), so centre the model (move its origin to the bounding box's centre)",
        centre.x,
        centre.y,
        centre.z,
        centre.norm()
    ))
}

/// Warns of each of [`model_doubts`] of the model `path`, naming it, the first time this process reads it.
pub fn warn_of_doubts(path: &Path, mesh: &Mesh, diameter: f64) {
    static WARNED: WarnedFiles = WarnedFiles::new();
    if !WARNED.first(path) {
        return;
    }
    for doubt in model_doubts(mesh, diameter) {
        warn_note(&format!("{}: {doubt}", path.display()));
    }
}

/// How far (mm) a `models_info.json` box may be from its mesh's before it is warned of: 1 % of the diameter,
/// at least [`BOX_TOLERANCE_MM`].
pub const BOX_TOLERANCE: f64 = 0.01;
/// The least tolerance (mm) of a box against its mesh's ([`BOX_TOLERANCE`]).
pub const BOX_TOLERANCE_MM: f64 = 1.0;

/// Why the bounding box of `info` contradicts `mesh`'s (of the vertices that faces use, [`drawn_vertices`])
/// by more than [`BOX_TOLERANCE`] in a corner, naming both boxes; `None` where they agree.
pub fn box_mismatch(mesh: &Mesh, info: &ModelInfo) -> Option<String> {
    let (lo, hi) = drawn_vertices(mesh).bounds();
    let given_lo = [info.min_x, info.min_y, info.min_z];
    let given_hi = [info.min_x + info.size_x, info.min_y + info.size_y, info.min_z + info.size_z];
    let tolerance = (BOX_TOLERANCE * info.diameter).max(BOX_TOLERANCE_MM);
    let off =
        (0..3).map(|d| (lo[d] - given_lo[d]).abs().max((hi[d] - given_hi[d]).abs())).fold(0.0, f64::max);
    if off <= tolerance {
        return None;
    }
    let show = |lo: [f64; 3], hi: [f64; 3]| {
        format!(
            "min ({:.1}, {:.1}, {:.1}) size ({:.1}, {:.1}, {:.1})",
            lo[0],
            lo[1],
            lo[2],
            hi[0] - lo[0],
            hi[1] - lo[1],
            hi[2] - lo[2]
        )
    };
    Some(format!(
        "its box {} mm contradicts its mesh's, {} mm (of the vertices that faces use), by {off:.1} mm: the \
         box draws `--box3d`, and the mesh is used for everything else (synth rests the object on the table by \
         its lowest vertex): correct the box, or leave out `min_*` and `size_*` to have it computed",
        show(given_lo, given_hi),
        show(lo, hi)
    ))
}
