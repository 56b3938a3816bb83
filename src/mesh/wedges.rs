//! The render's form of a mesh whose texture coordinates are given per face corner: a vertex whose
//! corners have different coordinates is copied once per coordinate, so that each vertex has one.

use super::Mesh;
use std::collections::HashMap;

/// A mesh's triangles over vertices with one texture coordinate each.
#[derive(Debug, Clone, PartialEq)]
pub struct Wedges {
    /// For each vertex, the index of the mesh vertex it copies.
    pub source: Vec<u32>,
    /// The texture coordinates of each vertex.
    pub uvs: Vec<[f32; 2]>,
    /// The triangles over these vertices, in the mesh's order.
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// The mesh split into [`Wedges`] by its per-corner texture coordinates (`None` without them): one
    /// vertex per distinct pair of a mesh vertex and a corner's coordinates, numbered in corner order.
    /// The mesh's own vertices, which the metrics use, are not changed.
    pub fn wedges(&self) -> Option<Wedges> {
        let face_uvs = self.face_uvs.as_ref()?;
        let mut index: HashMap<(u32, [u32; 2]), u32> = HashMap::new();
        let mut wedges =
            Wedges { source: Vec::new(), uvs: Vec::new(), faces: Vec::with_capacity(self.faces.len()) };
        for (face, uvs) in self.faces.iter().zip(face_uvs) {
            let mut corner = |k: usize, w: &mut Wedges| {
                let key = (face[k], uvs[k].map(f32::to_bits));
                *index.entry(key).or_insert_with(|| {
                    w.source.push(face[k]);
                    w.uvs.push(uvs[k]);
                    w.source.len() as u32 - 1
                })
            };
            let triangle = [corner(0, &mut wedges), corner(1, &mut wedges), corner(2, &mut wedges)];
            wedges.faces.push(triangle);
        }
        Some(wedges)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vertex_is_copied_only_where_its_corners_differ() {
        let mesh = Mesh {
            vertices: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2], [2, 1, 3]],
            face_uvs: Some(vec![[[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]], [[0.0, 0.5], [0.9, 0.9], [1.0, 1.0]]]),
            ..Mesh::default()
        };
        let w = mesh.wedges().expect("wedges");
        // Vertex 2 has the same coordinates in both faces, vertex 1 two different ones.
        assert_eq!(w.source, vec![0, 1, 2, 1, 3]);
        assert_eq!(w.faces, vec![[0, 1, 2], [2, 3, 4]]);
        assert_eq!(w.uvs[3], [0.9, 0.9]);
        assert_eq!(mesh.vertices.len(), 4);
        assert!(Mesh::default().wedges().is_none());
    }
}
