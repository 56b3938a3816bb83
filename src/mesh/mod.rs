//! Triangle meshes as read from BOP's PLY models, and their PLY reader and writer.

mod ply_read;
mod ply_write;
mod triangulate;
mod wedges;

pub use ply_read::read_ply;
pub use ply_write::write_ply;
pub use wedges::Wedges;

use crate::error::Error;
use nalgebra::Vector3;
use std::path::PathBuf;

/// A triangle mesh in model coordinates (millimetres for BOP models).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Per-vertex normals, when the file has them.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Per-vertex RGB colours, when the file has them.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Per-vertex texture coordinates (u right, v up, as in PLY), when the file has them.
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Triangles as vertex indices (polygons are triangulated on reading).
    pub faces: Vec<[u32; 3]>,
    /// Texture coordinates of each triangle's three corners (u right, v up), when the file gives them per
    /// face (MeshLab's `texcoord` list); the vertices stay as the file gives them (see [`Mesh::wedges`]).
    pub face_uvs: Option<Vec<[[f32; 2]; 3]>>,
    /// The texture image named by `comment TextureFile`, resolved against the PLY's folder.
    pub texture_file: Option<PathBuf>,
    /// The PLY and the header line whose `comment TextureFile` names `texture_file`.
    pub texture_named_at: Option<(PathBuf, usize)>,
}

impl Mesh {
    /// Whether the mesh has texture coordinates, per vertex or per face corner.
    pub fn has_uvs(&self) -> bool {
        self.uvs.is_some() || self.face_uvs.is_some()
    }

    /// Where the `comment TextureFile` that names `texture_file` is, as a note to add to an error of it.
    fn texture_named_note(&self) -> Option<String> {
        let (ply, line) = self.texture_named_at.as_ref()?;
        Some(format!("named by the `comment TextureFile` on line {line} of {}", ply.display()))
    }

    /// The error of reading `texture_file`, which also names the PLY line that names the file.
    pub fn texture_read_error(&self, e: std::io::Error) -> Error {
        let path = self.texture_file.clone().unwrap_or_default();
        match self.texture_named_note() {
            Some(note) => Error::io(path, std::io::Error::new(e.kind(), format!("{e} ({note})"))),
            None => Error::io(path, e),
        }
    }

    /// The error of decoding `texture_file` (a malformed image, exit 4), which also names the PLY line that
    /// names the file.
    pub fn texture_decode_error(&self, source: image::ImageError) -> Error {
        let path = self.texture_file.clone().unwrap_or_default();
        match (Error::image(path, source), self.texture_named_note()) {
            (Error::Malformed { path, line, msg, source }, Some(note)) => {
                Error::Malformed { path, line, msg: format!("{msg} ({note})"), source }
            }
            (Error::Io { source, .. }, Some(_)) => self.texture_read_error(source),
            (other, _) => other,
        }
    }

    /// The bytes of the image that `texture_file` names (`None` without one); an error names the PLY line
    /// that names it.
    pub fn read_texture(&self) -> Result<Option<Vec<u8>>, Error> {
        let Some(path) = &self.texture_file else {
            return Ok(None);
        };
        std::fs::read(path).map(Some).map_err(|e| self.texture_read_error(e))
    }

    /// Decodes `bytes` as the image that `texture_file` names; an error names the PLY line that names it.
    pub fn decode_texture(&self, bytes: &[u8]) -> Result<image::DynamicImage, Error> {
        image::load_from_memory(bytes).map_err(|e| self.texture_decode_error(e))
    }

    /// The image that `texture_file` names, decoded (`None` without one); an error names the PLY line that
    /// names it.
    pub fn load_texture(&self) -> Result<Option<image::DynamicImage>, Error> {
        self.read_texture()?.map(|bytes| self.decode_texture(&bytes)).transpose()
    }

    /// The object radius r = max vertex norm about the model origin (the model's normalisation).
    pub fn radius(&self) -> f64 {
        self.vertices
            .iter()
            .map(|v| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64).norm())
            .fold(0.0, f64::max)
    }

    /// The componentwise minimum and maximum of the vertices (infinite for no vertices).
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for v in &self.vertices {
            for d in 0..3 {
                lo[d] = lo[d].min(f64::from(v[d]));
                hi[d] = hi[d].max(f64::from(v[d]));
            }
        }
        (lo, hi)
    }

    /// The diagonal of the vertices' axis-aligned bounding box (0 for no vertices).
    pub fn bbox_diagonal(&self) -> f64 {
        if self.vertices.is_empty() {
            return 0.0;
        }
        let (lo, hi) = self.bounds();
        Vector3::new(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]).norm()
    }

    /// The vertices as f64 vectors, for metrics.
    pub fn points_f64(&self) -> Vec<Vector3<f64>> {
        self.vertices.iter().map(|v| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64)).collect()
    }
}
