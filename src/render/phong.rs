//! Phong shading with a point light fixed in the model frame, as pytorch3d's `HardPhongShader` computes it;
//! the DProST authors' mesh mode (`use_mesh`, their YCB-V models) renders each stage's input this way.

use super::mesh::interpolate;
use super::{raster, shade_pixels, tri_instance, Frame, Instance, RenderTarget};
use nalgebra::Vector3;

/// A point light and Phong material: colour = albedo·(ambient + diffuse·max(0, n·l)) + specular·(v·r)^shininess
/// (the last term only where n·l > 0), the background where nothing was hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phong {
    /// Where the light is, in the model frame (mm).
    pub light: [f64; 3],
    /// The ambient weight.
    pub ambient: f32,
    /// The diffuse weight.
    pub diffuse: f32,
    /// The specular weight, in the albedo's units.
    pub specular: f32,
    /// The specular exponent.
    pub shininess: i32,
    /// The colour where nothing was hit.
    pub background: [f32; 3],
}

impl Phong {
    /// The authors' renderer for an object of radius `radius` mm: pytorch3d's default `PointLights` at
    /// (0, 1, 0) of their radius-normalised model frame, ambient 0.5, diffuse 0.3, specular 0.2, shininess 64,
    /// a white background, and the whole image divided by 255 (their vertex colours are 0–255), which leaves
    /// the albedo terms as they are and divides the specular term and the background by 255.
    pub fn official(radius: f64) -> Self {
        Phong {
            light: [0.0, radius, 0.0],
            ambient: 0.5,
            diffuse: 0.3,
            specular: 0.2 / 255.0,
            shininess: 64,
            background: [1.0 / 255.0; 3],
        }
    }
}

/// Renders one instance under `phong`. Normals are the mesh's vertex normals interpolated and normalised,
/// unflipped, so faces turned from the light get the ambient term only.
pub fn render_phong(instance: &Instance, target: &RenderTarget, phong: &Phong) -> Frame {
    let instances = std::slice::from_ref(instance);
    let tris = raster::screen_triangles(instances, target);
    let g = raster::rasterize(&tris, target.width, target.height);
    let (mesh, pose, _) = instance;
    let eye = -(pose.r.transpose() * pose.t);
    let light = Vector3::from(phong.light);
    let f64v = |v: [f32; 3]| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
    let rgb = shade_pixels(&g, &tris, phong.background, |t, i| {
        let face = mesh.faces[t.face as usize];
        let b = t.face_bary(g.bary[i]);
        let p = f64v(interpolate(&mesh.positions, face, b));
        let n = unit(f64v(interpolate(&mesh.normals, face, b)));
        let l = unit(light - p);
        let cos = n.dot(&l);
        let specular = if cos > 0.0 {
            let reflect = 2.0 * cos * n - l;
            phong.specular * (unit(eye - p).dot(&reflect).max(0.0) as f32).powi(phong.shininess)
        } else {
            0.0
        };
        let shade = phong.ambient + phong.diffuse * cos.max(0.0) as f32;
        mesh.albedo(t.face as usize, b).map(|a| a * shade + specular)
    });
    let instance = g.tri.iter().map(|&t| tri_instance(&tris, instances, t)).collect();
    Frame { width: target.width, height: target.height, rgb, depth: g.depth, instance }
}

/// v / max(|v|, 1e-6), as torch's `F.normalize` with pytorch3d's eps.
fn unit(v: Vector3<f64>) -> Vector3<f64> {
    v / v.norm().max(1e-6)
}
