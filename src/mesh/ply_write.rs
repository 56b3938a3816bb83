//! A binary little-endian PLY writer in the layout BOP models use.

use super::Mesh;
use crate::error::{Error, Result};
use std::path::Path;

/// Writes `mesh` as binary little-endian PLY (x y z, normals, colours, texture_u/v as present; triangles
/// with their corners' `texcoord` list where the mesh has face UVs, as MeshLab writes them), atomically.
/// `texture_name`, if given, is written as `comment TextureFile`.
pub fn write_ply(path: &Path, mesh: &Mesh, texture_name: Option<&str>) -> Result<()> {
    let n = mesh.vertices.len();
    let check = |len: Option<usize>, what: &str| match len {
        Some(l) if l != n => {
            Err(Error::argument(path.display().to_string(), format!("mesh has {n} vertices but {l} {what}")))
        }
        _ => Ok(()),
    };
    check(mesh.normals.as_ref().map(Vec::len), "normals")?;
    check(mesh.colors.as_ref().map(Vec::len), "colours")?;
    check(mesh.uvs.as_ref().map(Vec::len), "texture coordinates")?;
    if let Some(l) = mesh.face_uvs.as_ref().map(Vec::len).filter(|&l| l != mesh.faces.len()) {
        return Err(Error::argument(
            path.display().to_string(),
            format!("mesh has {} faces but {l} faces' texture coordinates", mesh.faces.len()),
        ));
    }
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    if let Some(t) = texture_name {
        header.push_str(&format!("comment TextureFile {t}\n"));
    }
    header.push_str(&format!("element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"));
    if mesh.normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if mesh.colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if mesh.uvs.is_some() {
        header.push_str("property float texture_u\nproperty float texture_v\n");
    }
    header.push_str(&format!("element face {}\nproperty list uchar int vertex_indices\n", mesh.faces.len()));
    if mesh.face_uvs.is_some() {
        header.push_str("property list uchar float texcoord\n");
    }
    header.push_str("end_header\n");
    let mut out = header.into_bytes();
    for i in 0..n {
        for c in mesh.vertices[i] {
            out.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(normals) = &mesh.normals {
            for c in normals[i] {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        if let Some(colors) = &mesh.colors {
            out.extend_from_slice(&colors[i]);
        }
        if let Some(uvs) = &mesh.uvs {
            for c in uvs[i] {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    for (k, f) in mesh.faces.iter().enumerate() {
        out.push(3);
        for &i in f {
            out.extend_from_slice(&(i as i32).to_le_bytes());
        }
        if let Some(face_uvs) = &mesh.face_uvs {
            out.push(6);
            for c in face_uvs[k].iter().flatten() {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    crate::util::fs::write_atomic(path, &out)
}
