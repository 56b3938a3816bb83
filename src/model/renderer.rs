//! What each stage sees of the object at the current pose: the carved reference feature rendered by the
//! projector along the object grid, or the mesh rendered by the rasteriser (the paper's "mesh" setting;
//! under the authors' conventions shaded as their pytorch3d renderer does).
//! Either way the render is detached before it enters the network, as in the paper.

use crate::backend::tensor_bytes;
use crate::bop::{Dataset, ModelSet};
use crate::compat::{Compat, MeshShading};
use crate::config::{ModelConfig, Projector};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use crate::ops::projector::{project_slow_with, project_with, Projection, VolumeStack};
use crate::reference::{crop_size_warning, read_header, reference_path, ReferenceFeature};
use crate::render::{render, render_phong, Light, Phong, PreparedMesh, RenderTarget};
use crate::util::progress::{warn_note, WarnedFiles};
use candle_core::{Device, Tensor};
use nalgebra::{Matrix3, Vector3};
use std::path::{Path, PathBuf};

/// Loads object `obj`'s reference feature from `dir`, checking that it exists, holds that object, has no
/// NaN or infinite value, was carved with the dataset's `radius` and under the `compat` conventions; warns
/// (once a process) of one carved from view crops smaller than `crop_size`.
fn load_reference(
    dir: &Path,
    obj: u32,
    radius: f64,
    compat: Compat,
    dataset: &Dataset,
    crop_size: usize,
) -> Result<(PathBuf, ReferenceFeature)> {
    let path = reference_path(dir, obj);
    if !path.exists() {
        return Err(Error::missing(
            path.display().to_string(),
            format!("no reference feature for object {obj}: run `dprost carve` first"),
        ));
    }
    let feature = ReferenceFeature::load(&path)?;
    if let Some(warning) = crop_size_warning(&path, &read_header(&path)?, dataset.root(), crop_size) {
        static WARNED: WarnedFiles = WarnedFiles::new();
        if WARNED.first(&path) {
            warn_note(&warning);
        }
    }
    if feature.obj_id != obj {
        return Err(Error::data(
            path.display().to_string(),
            format!("holds object {}, not {obj}", feature.obj_id),
        ));
    }
    if (feature.radius - radius).abs() > 1e-6 * radius {
        return Err(Error::data(
            path.display().to_string(),
            format!("was carved with radius {} mm but the dataset's model has {radius} mm", feature.radius),
        ));
    }
    if feature.compat != compat {
        let carve = match compat {
            Compat::Dprost => "dprost carve",
            Compat::Official => "dprost carve --compat official",
        };
        return Err(Error::data(
            path.display().to_string(),
            format!(
                "was carved under the {:?} conventions but the model follows the {:?} ones: carve it with `{carve}`",
                feature.compat, compat
            ),
        ));
    }
    Ok((path, feature))
}

/// The renderer of the trained objects, indexed like `TrainingSet::objects`.
pub enum Renderer {
    /// Reference features stacked into one volume, sampled by the projector.
    Volume {
        /// The stacked features.
        volume: VolumeStack,
        /// Whether the projector's plain-op twin runs instead of its fused kernel.
        slow: bool,
        /// How the volume is read (dprost's conventions or the authors').
        projection: Projection,
    },
    /// Meshes rasterised at the pose.
    Mesh {
        /// One prepared mesh per object.
        meshes: Vec<PreparedMesh>,
        /// The objects' radii in mm (poses are in radius units).
        radii: Vec<f64>,
        /// dprost's shading or the authors' renderer's.
        shading: MeshShading,
    },
}

impl Renderer {
    /// Builds the renderer `cfg.projector` asks for: loads `reference_dir/obj_{id:06}.safetensors` for each
    /// object (checking that sizes agree, that each radius is the dataset's and that it was carved under the
    /// conventions of `cfg.compat`; warning of one carved from view crops smaller than the model's
    /// `crop_size`), or the `models/` meshes.
    pub fn new(
        cfg: &ModelConfig,
        objects: &[u32],
        dataset: &Dataset,
        reference_dir: &Path,
        crop_size: usize,
        device: &Device,
    ) -> Result<Self> {
        let mut radii = Vec::with_capacity(objects.len());
        for &obj in objects {
            radii.push(dataset.radius(obj)?);
        }
        let slow = match cfg.projector {
            Projector::Fused => false,
            Projector::Plain => true,
            Projector::Mesh => {
                let shading = cfg.compat.conventions().mesh;
                let mut meshes = Vec::with_capacity(objects.len());
                for &obj in objects {
                    let mesh = dataset.model(obj, ModelSet::Models)?;
                    meshes.push(match shading {
                        MeshShading::Lambert => PreparedMesh::new(&mesh)?,
                        MeshShading::Pytorch3dPhong => PreparedMesh::official(&mesh)?,
                    });
                }
                return Ok(Renderer::Mesh { meshes, radii, shading });
            }
        };
        let mut features = Vec::with_capacity(objects.len());
        let mut problems = Vec::new();
        for (&obj, &radius) in objects.iter().zip(&radii) {
            match load_reference(reference_dir, obj, radius, cfg.compat, dataset, crop_size) {
                Ok(f) => features.push(f),
                Err(e) => problems.push(e),
            }
        }
        Error::check_all("the reference features", problems)?;
        let mut rgbs = Vec::with_capacity(objects.len());
        let mut masks = Vec::with_capacity(objects.len());
        for (path, feature) in &features {
            if feature.size != features[0].1.size {
                return Err(Error::data(
                    path.display().to_string(),
                    format!("has size {} while other references have {}", feature.size, features[0].1.size),
                ));
            }
            let (rgb, mask) = feature.tensors(device)?;
            rgbs.push(rgb);
            masks.push(mask);
        }
        let volume = VolumeStack { rgb: Tensor::stack(&rgbs, 0)?, mask: Tensor::stack(&masks, 0)? };
        let projection = Projection::of(&cfg.compat.conventions(), cfg.tau);
        Ok(Renderer::Volume { volume, slow, projection })
    }

    /// Bytes its reference volumes hold on the device (meshes are rasterised on the host: 0).
    pub fn resident_bytes(&self) -> u64 {
        match self {
            Renderer::Volume { volume, .. } => tensor_bytes(&volume.rgb) + tensor_bytes(&volume.mask),
            Renderer::Mesh { .. } => 0,
        }
    }

    /// Renders each sample's object (`obj_index` `[B]` u32) at the pose (`r` `[B,3,3]`, `t` `[B,3]` radius
    /// units) into its crop (`rays` `[B,S,S,3]` of `k_crop` `[B,3,3]`): `[B,3,S,S]`, detached.
    pub fn render(
        &self,
        obj_index: &Tensor,
        rays: &Tensor,
        k_crop: &Tensor,
        r: &Tensor,
        t: &Tensor,
        n_z: usize,
    ) -> Result<Tensor> {
        let (r, t) = (r.detach(), t.detach());
        match self {
            Renderer::Volume { volume, slow, projection } => {
                let project = if *slow { project_slow_with } else { project_with };
                Ok(project(volume, obj_index, rays, &r, &t, n_z, projection)?.rgb.detach())
            }
            Renderer::Mesh { meshes, radii, shading } => {
                let size = rays.dim(1)?;
                let idx: Vec<u32> = obj_index.to_vec1()?;
                let ks: Vec<Vec<Vec<f32>>> = k_crop.to_dtype(candle_core::DType::F32)?.to_vec3()?;
                let rs: Vec<Vec<Vec<f32>>> = r.to_dtype(candle_core::DType::F32)?.to_vec3()?;
                let ts: Vec<Vec<f32>> = t.to_dtype(candle_core::DType::F32)?.to_vec2()?;
                let mut out = Vec::with_capacity(idx.len() * 3 * size * size);
                for (b, &i) in idx.iter().enumerate() {
                    let i = i as usize;
                    let mesh =
                        meshes.get(i).ok_or_else(|| Error::argument("renderer", format!("no object {i}")))?;
                    let rot = Matrix3::from_fn(|a, c| rs[b][a][c] as f64);
                    let tr = Vector3::new(ts[b][0] as f64, ts[b][1] as f64, ts[b][2] as f64) * radii[i];
                    let k = Intrinsics {
                        fx: ks[b][0][0] as f64,
                        fy: ks[b][1][1] as f64,
                        cx: ks[b][0][2] as f64,
                        cy: ks[b][1][2] as f64,
                    };
                    let instance = (mesh, Pose { r: rot, t: tr }, 1);
                    let target = RenderTarget { width: size, height: size, k };
                    let frame = match shading {
                        MeshShading::Lambert => render(&[instance], &target, &Light::default()),
                        MeshShading::Pytorch3dPhong => {
                            render_phong(&instance, &target, &Phong::official(radii[i]))
                        }
                    };
                    for c in 0..3 {
                        out.extend(frame.rgb.iter().map(|p| p[c]));
                    }
                }
                Ok(Tensor::from_vec(out, (idx.len(), 3, size, size), rays.device())?
                    .to_dtype(rays.dtype())?)
            }
        }
    }
}
