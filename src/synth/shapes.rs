//! Building blocks for the procedural objects: parametric patches with per-vertex colours.

use crate::mesh::Mesh;
use nalgebra::{Matrix3, Vector3};

/// A colour as a function of the model-space position (mm).
pub type ColorFn<'a> = &'a dyn Fn(Vector3<f64>) -> [f64; 3];

/// Accumulates patches into one vertex-coloured mesh with normals.
#[derive(Default)]
pub struct MeshBuilder {
    vertices: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    colors: Vec<[u8; 3]>,
    faces: Vec<[u32; 3]>,
}

/// A rigid placement of a part: x ↦ r·x + t.
#[derive(Clone, Copy)]
pub struct Place {
    /// Rotation.
    pub r: Matrix3<f64>,
    /// Translation, mm.
    pub t: Vector3<f64>,
}

impl Place {
    /// A pure translation.
    pub fn at(x: f64, y: f64, z: f64) -> Self {
        Place { r: Matrix3::identity(), t: Vector3::new(x, y, z) }
    }

    /// This placement with an extra rotation of `angle` rad about `axis` (applied before translating).
    pub fn rotated(self, axis: Vector3<f64>, angle: f64) -> Self {
        let rot = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
        Place { r: rot.matrix() * self.r, t: self.t }
    }
}

impl MeshBuilder {
    /// Adds an (nu+1)×(nv+1) vertex grid of `surface(u, v) -> (point, normal)` over [0,1]², in `place`,
    /// coloured by `color` at the placed point. `flip` reverses the winding.
    pub fn patch(
        &mut self,
        nu: usize,
        nv: usize,
        place: Place,
        surface: &dyn Fn(f64, f64) -> (Vector3<f64>, Vector3<f64>),
        color: ColorFn,
    ) {
        let base = self.vertices.len() as u32;
        for j in 0..=nv {
            for i in 0..=nu {
                let (p, n) = surface(i as f64 / nu as f64, j as f64 / nv as f64);
                let p = place.r * p + place.t;
                let n = (place.r * n).normalize();
                self.vertices.push(p.cast::<f32>().into());
                self.normals.push(n.cast::<f32>().into());
                self.colors.push(color(p).map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8));
            }
        }
        let idx = |i: usize, j: usize| base + (j * (nu + 1) + i) as u32;
        for j in 0..nv {
            for i in 0..nu {
                self.faces.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
                self.faces.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
            }
        }
    }

    /// An ellipsoid with semi-axes `a`.
    pub fn ellipsoid(&mut self, a: Vector3<f64>, n: usize, place: Place, color: ColorFn) {
        let surface = |u: f64, v: f64| {
            let (th, ph) = (u * std::f64::consts::TAU, v * std::f64::consts::PI);
            let d = Vector3::new(ph.sin() * th.cos(), ph.sin() * th.sin(), ph.cos());
            (d.component_mul(&a), d.component_div(&a))
        };
        self.patch(2 * n, n, place, &surface, color);
    }

    /// A box with half-extents `h`, `n` cells per face side; each face has its own vertices.
    pub fn cuboid(&mut self, h: Vector3<f64>, n: usize, place: Place, color: ColorFn) {
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                let surface = move |u: f64, v: f64| {
                    let mut p = Vector3::zeros();
                    p[axis] = sign * h[axis];
                    p[a] = (2.0 * u - 1.0) * h[a] * sign;
                    p[b] = (2.0 * v - 1.0) * h[b];
                    let mut nrm = Vector3::zeros();
                    nrm[axis] = sign;
                    (p, nrm)
                };
                self.patch(n, n, place, &surface, color);
            }
        }
    }

    /// A closed cylinder along z, radius `r`, from z = −h to z = h.
    pub fn cylinder(&mut self, r: f64, h: f64, n_around: usize, n_high: usize, place: Place, color: ColorFn) {
        let side = |u: f64, v: f64| {
            let th = u * std::f64::consts::TAU;
            (
                Vector3::new(r * th.cos(), r * th.sin(), h * (2.0 * v - 1.0)),
                Vector3::new(th.cos(), th.sin(), 0.0),
            )
        };
        self.patch(n_around, n_high, place, &side, color);
        let rings = (n_high / 4).max(2);
        for sign in [-1.0, 1.0] {
            let cap = move |u: f64, v: f64| {
                let th = sign * u * std::f64::consts::TAU;
                let rr = r * (1.0 - v);
                (Vector3::new(rr * th.cos(), rr * th.sin(), sign * h), Vector3::new(0.0, 0.0, sign))
            };
            self.patch(n_around, rings, place, &cap, color);
        }
    }

    /// Finishes the mesh, translated so that the centre of its bounding box is the origin.
    pub fn build_centred(self) -> Mesh {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for v in &self.vertices {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        let c: [f32; 3] = std::array::from_fn(|k| 0.5 * (lo[k] + hi[k]));
        let vertices = self.vertices.iter().map(|v| std::array::from_fn(|k| v[k] - c[k])).collect();
        Mesh {
            vertices,
            normals: Some(self.normals),
            colors: Some(self.colors),
            faces: self.faces,
            ..Mesh::default()
        }
    }
}
