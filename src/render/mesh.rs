//! Meshes prepared for rasterising: per-vertex normals and albedo, and an optional UV texture.

use crate::error::{Error, Result};
use crate::mesh::Mesh;
use image::RgbImage;
use nalgebra::Vector3;

/// The side the authors' loader resizes a texture to before reading the vertex colours from it.
const OFFICIAL_TEXTURE_SIDE: u32 = 1024;

/// An RGB texture in linear [0, 1] floats, sampled bilinearly with wrap-around.
#[derive(Debug, Clone)]
pub struct Texture {
    width: usize,
    height: usize,
    texels: Vec<[f32; 3]>,
}

impl Texture {
    /// Converts an 8-bit RGB image.
    pub fn from_rgb(img: &RgbImage) -> Self {
        let texels = img.pixels().map(|p| [p[0] as f32 / 255.0, p[1] as f32 / 255.0, p[2] as f32 / 255.0]);
        Texture { width: img.width() as usize, height: img.height() as usize, texels: texels.collect() }
    }

    /// Samples at texture coordinates (u right, v up as in PLY); coordinates outside [0, 1] wrap.
    pub fn sample(&self, u: f32, v: f32) -> [f32; 3] {
        let x = u * self.width as f32 - 0.5;
        let y = (1.0 - v) * self.height as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let wrap = |i: f32, n: usize| (i as i64).rem_euclid(n as i64) as usize;
        let (xa, xb) = (wrap(x0, self.width), wrap(x0 + 1.0, self.width));
        let (ya, yb) = (wrap(y0, self.height), wrap(y0 + 1.0, self.height));
        let t = |xi: usize, yi: usize| self.texels[yi * self.width + xi];
        let (a, b, c, d) = (t(xa, ya), t(xb, ya), t(xa, yb), t(xb, yb));
        std::array::from_fn(|k| {
            (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
        })
    }
}

/// A mesh ready for [`render`](super::render): positions, unit vertex normals, albedo per vertex or
/// from a texture, and triangles.
#[derive(Debug, Clone)]
pub struct PreparedMesh {
    pub(crate) positions: Vec<[f32; 3]>,
    pub(crate) normals: Vec<[f32; 3]>,
    pub(crate) colors: Vec<[f32; 3]>,
    pub(crate) uvs: Option<Vec<[f32; 2]>>,
    pub(crate) texture: Option<Texture>,
    pub(crate) faces: Vec<[u32; 3]>,
}

impl PreparedMesh {
    /// Prepares `mesh`; if it has texture coordinates (per vertex or per face corner) and a
    /// `texture_file`, the texture is loaded. Vertices without colours are white; missing normals are the
    /// area-weighted face normals.
    pub fn new(mesh: &Mesh) -> Result<Self> {
        let texture = match (mesh.has_uvs(), &mesh.texture_file) {
            (true, Some(_)) => Some(Texture::from_rgb(&texture_image(mesh)?)),
            _ => None,
        };
        Self::build(mesh, texture, mesh.normals.as_deref())
    }

    /// Prepares `mesh` with an in-memory texture (the mesh must have texture coordinates).
    pub fn with_texture(mesh: &Mesh, texture: Texture) -> Result<Self> {
        if !mesh.has_uvs() {
            return Err(Error::argument("PreparedMesh::with_texture", "the mesh has no texture coordinates"));
        }
        Self::build(mesh, Some(texture), mesh.normals.as_deref())
    }

    /// Prepares `mesh` as the DProST authors' loader gives it to their renderer: normals from the faces
    /// (pytorch3d ignores the file's), and one colour per vertex: its PLY colour, or the texel of the texture
    /// resized to 1024² (Pillow's bicubic) at (⌊1024·u⌋, ⌊1024·(1 − v)⌋), clamped to the image.
    pub fn official(mesh: &Mesh) -> Result<Self> {
        let mut prepared = Self::build(mesh, None, None)?;
        if let (Some(uvs), Some(_)) = (&mesh.uvs, &mesh.texture_file) {
            let img = texture_image(mesh)?;
            let side = OFFICIAL_TEXTURE_SIDE;
            let img = super::pil_resize::resize_bicubic(&img, side, side);
            let index = |x: f64| (x.floor().max(0.0) as u32).min(side - 1);
            prepared.colors = uvs
                .iter()
                .map(|uv| {
                    let (x, y) =
                        (index(uv[0] as f64 * side as f64), index(side as f64 - uv[1] as f64 * side as f64));
                    img.get_pixel(x, y).0.map(|c| c as f32 / 255.0)
                })
                .collect();
        }
        Ok(prepared)
    }

    /// Checks and prepares `mesh`; `normals` are the file's (normalised on use) or, when `None`, the
    /// area-weighted face normals. With a texture and per-corner texture coordinates the vertices are
    /// split into the mesh's [`Wedges`](crate::mesh::Wedges), each copy keeping its vertex's normal and
    /// colour.
    fn build(mesh: &Mesh, texture: Option<Texture>, normals: Option<&[[f32; 3]]>) -> Result<Self> {
        let n = mesh.vertices.len();
        if let Some(bad) = mesh.faces.iter().flatten().find(|&&i| i as usize >= n) {
            return Err(Error::argument(
                "mesh faces",
                format!("vertex index {bad} out of range ({n} vertices)"),
            ));
        }
        let lengths = [
            mesh.normals.as_ref().map(Vec::len),
            mesh.colors.as_ref().map(Vec::len),
            mesh.uvs.as_ref().map(Vec::len),
        ];
        if let Some(l) = lengths.into_iter().flatten().find(|&l| l != n) {
            return Err(Error::argument("mesh attributes", format!("{l} entries for {n} vertices")));
        }
        let normals = match normals {
            Some(ns) => ns.iter().map(|v| unit(Vector3::new(v[0], v[1], v[2]))).collect(),
            None => face_weighted_normals(mesh),
        };
        let colors = match &mesh.colors {
            Some(cs) => cs.iter().map(|c| c.map(|x| x as f32 / 255.0)).collect(),
            None => vec![[1.0; 3]; n],
        };
        if let (Some(_), Some(wedges)) = (&texture, mesh.wedges()) {
            let copy = |values: &[[f32; 3]]| wedges.source.iter().map(|&i| values[i as usize]).collect();
            return Ok(PreparedMesh {
                positions: copy(&mesh.vertices),
                normals: copy(&normals),
                colors: copy(&colors),
                uvs: Some(wedges.uvs),
                texture,
                faces: wedges.faces,
            });
        }
        Ok(PreparedMesh {
            positions: mesh.vertices.clone(),
            normals,
            colors,
            uvs: texture.as_ref().and(mesh.uvs.clone()),
            texture,
            faces: mesh.faces.clone(),
        })
    }

    /// Vertex positions in model coordinates.
    pub fn vertices(&self) -> &[[f32; 3]] {
        &self.positions
    }

    /// The colour of each vertex in [0, 1] (white where the PLY has none).
    pub fn vertex_colors(&self) -> &[[f32; 3]] {
        &self.colors
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.faces.len()
    }

    /// The albedo at barycentric weights `b` of face `f`.
    pub(crate) fn albedo(&self, f: usize, b: [f32; 3]) -> [f32; 3] {
        let face = self.faces[f];
        match (&self.texture, &self.uvs) {
            (Some(tex), Some(uvs)) => {
                let (u, v) = (0..3).fold((0.0, 0.0), |(u, v), k| {
                    let t = uvs[face[k] as usize];
                    (u + b[k] * t[0], v + b[k] * t[1])
                });
                tex.sample(u, v)
            }
            _ => interpolate(&self.colors, face, b),
        }
    }
}

/// The texture image of `mesh` as 8-bit RGB (empty without one); a file that cannot be read or decoded is
/// named with the PLY line that names it.
fn texture_image(mesh: &Mesh) -> Result<RgbImage> {
    Ok(mesh.load_texture()?.map(|i| i.to_rgb8()).unwrap_or_default())
}

/// Interpolates a per-vertex attribute over a face.
pub(crate) fn interpolate(values: &[[f32; 3]], face: [u32; 3], b: [f32; 3]) -> [f32; 3] {
    let (a, c, d) = (values[face[0] as usize], values[face[1] as usize], values[face[2] as usize]);
    std::array::from_fn(|k| b[0] * a[k] + b[1] * c[k] + b[2] * d[k])
}

fn unit(v: Vector3<f32>) -> [f32; 3] {
    let n = v.norm();
    if n > 0.0 {
        (v / n).into()
    } else {
        [0.0, 0.0, 1.0]
    }
}

fn face_weighted_normals(mesh: &Mesh) -> Vec<[f32; 3]> {
    let mut acc = vec![Vector3::<f32>::zeros(); mesh.vertices.len()];
    let p = |i: u32| Vector3::from(mesh.vertices[i as usize]);
    for f in &mesh.faces {
        let n = (p(f[1]) - p(f[0])).cross(&(p(f[2]) - p(f[0])));
        for &i in f {
            acc[i as usize] += n;
        }
    }
    acc.into_iter().map(unit).collect()
}
