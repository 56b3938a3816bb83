//! A z-buffer triangle rasteriser for BOP meshes: RGB, depth (mm) and instance ids per pixel.
//!
//! Pixel (col, row) is covered by a triangle when the ray through its centre (col + 0.5, row + 0.5)
//! hits it (the convention OpenGL and the BOP renderer use), with the top-left rule on
//! exact edge hits. Depth is the camera z of the nearest surface; colours and normals are interpolated
//! perspective-correctly and shaded Lambertian + ambient under a directional [`Light`]. Full frames are
//! rasterised in parallel bands (rayon); the output does not depend on the number of threads. [`render_phong`]
//! shades one instance as pytorch3d's Phong shader does, for the authors' mesh mode.

mod mesh;
mod phong;
mod pil_resize;
mod raster;

pub use mesh::{PreparedMesh, Texture};
pub use phong::{render_phong, Phong};

use crate::geometry::{Intrinsics, Pose};
use image::RgbImage;
use nalgebra::Vector3;
use rayon::prelude::*;

/// One mesh placed in the scene: the mesh, its model-to-camera pose (mm) and its instance id (≥ 1).
pub type Instance<'a> = (&'a PreparedMesh, Pose, u32);

/// The image to render into: size and intrinsics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderTarget {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Pinhole intrinsics of this image (e.g. a crop's K_crop).
    pub k: Intrinsics,
}

/// A directional light in the camera frame, with an ambient term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Direction from the surface towards the light, camera frame (normalised on use).
    pub direction: [f32; 3],
    /// RGB intensity of the directional part.
    pub diffuse: [f32; 3],
    /// RGB intensity of the ambient part.
    pub ambient: [f32; 3],
}

impl Default for Light {
    /// A light from above-left behind the camera: ambient 0.35, diffuse 0.65.
    fn default() -> Self {
        Light { direction: [-0.3, -0.5, -1.0], diffuse: [0.65; 3], ambient: [0.35; 3] }
    }
}

/// Depth and instance ids of a render, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Camera z of the nearest surface in mm; 0 where nothing was hit.
    pub depth: Vec<f32>,
    /// Instance id of the nearest surface; 0 where nothing was hit.
    pub instance: Vec<u32>,
}

/// A shaded render: RGB in [0, 1] (black where nothing was hit), depth and instance ids, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB per pixel.
    pub rgb: Vec<[f32; 3]>,
    /// Camera z of the nearest surface in mm; 0 where nothing was hit.
    pub depth: Vec<f32>,
    /// Instance id of the nearest surface; 0 where nothing was hit.
    pub instance: Vec<u32>,
}

impl Frame {
    /// Converts to 8 bits, taking `background`'s pixel where nothing was hit (black if `None`).
    pub fn to_rgb8(&self, background: Option<&RgbImage>) -> RgbImage {
        let (w, h) = (self.width as u32, self.height as u32);
        RgbImage::from_fn(w, h, |x, y| {
            let i = (y * w + x) as usize;
            match background {
                Some(bg) if self.instance[i] == 0 && x < bg.width() && y < bg.height() => *bg.get_pixel(x, y),
                _ => image::Rgb(self.rgb[i].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)),
            }
        })
    }
}

/// Renders depth and instance ids only (no shading), e.g. for masks.
pub fn render_depth(instances: &[Instance], target: &RenderTarget) -> DepthFrame {
    let tris = raster::screen_triangles(instances, target);
    let g = raster::rasterize(&tris, target.width, target.height);
    let instance = g.tri.iter().map(|&t| tri_instance(&tris, instances, t)).collect();
    DepthFrame { width: target.width, height: target.height, depth: g.depth, instance }
}

/// Renders the instances with shading under `light`.
pub fn render(instances: &[Instance], target: &RenderTarget, light: &Light) -> Frame {
    let tris = raster::screen_triangles(instances, target);
    let g = raster::rasterize(&tris, target.width, target.height);
    let rotations: Vec<nalgebra::Matrix3<f32>> =
        instances.iter().map(|(_, p, _)| p.r.cast::<f32>()).collect();
    let l = Vector3::from(light.direction);
    let l = if l.norm() > 0.0 { l.normalize() } else { Vector3::z() };
    let k = target.k;
    let rgb = shade_pixels(&g, &tris, [0.0; 3], |t, i| {
        let mesh = instances[t.instance as usize].0;
        let face = mesh.faces[t.face as usize];
        let b = t.face_bary(g.bary[i]);
        let albedo = mesh.albedo(t.face as usize, b);
        let n = rotations[t.instance as usize] * Vector3::from(mesh::interpolate(&mesh.normals, face, b));
        let (col, row) = ((i % target.width) as f64 + 0.5, (i / target.width) as f64 + 0.5);
        let view = Vector3::new(-((col - k.cx) / k.fx) as f32, -((row - k.cy) / k.fy) as f32, -1.0);
        let n = if n.dot(&view) < 0.0 { -n } else { n };
        let lambert = (n.dot(&l) / n.norm().max(1e-12)).max(0.0);
        std::array::from_fn(|c| albedo[c] * (light.ambient[c] + light.diffuse[c] * lambert))
    });
    let instance = g.tri.iter().map(|&t| tri_instance(&tris, instances, t)).collect();
    Frame { width: target.width, height: target.height, rgb, depth: g.depth, instance }
}

/// Shades every pixel of `g` in parallel: `background` where nothing was hit, else `shade(triangle, pixel)`.
fn shade_pixels(
    g: &raster::GBuffer,
    tris: &[raster::ScreenTri],
    background: [f32; 3],
    shade: impl Fn(&raster::ScreenTri, usize) -> [f32; 3] + Sync,
) -> Vec<[f32; 3]> {
    (0..g.tri.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| match g.tri[i] {
            u32::MAX => background,
            ti => shade(&tris[ti as usize], i),
        })
        .collect()
}

fn tri_instance(tris: &[raster::ScreenTri], instances: &[Instance], t: u32) -> u32 {
    if t == u32::MAX {
        0
    } else {
        instances[tris[t as usize].instance as usize].2
    }
}
