//! A test refiner that knows the ground truth: its initial pose comes from the box as the cascade's does and
//! each stage returns the GT pose disturbed by noise that shrinks stage by stage. It renders the mesh at
//! each pose it is given, so the whole evaluation path — batches, poses, reports, pictures — can be run and
//! checked without a trained network.

use super::{PoseRefiner, RefineBatch, RefineOutput, SampleId, StageTiming};
use crate::bop::{Dataset, ModelSet, Split};
use crate::compat::{Compat, Conventions};
use crate::error::{Error, Result};
use crate::geometry::{BBox, Intrinsics, Pose};
use crate::ops::pose::initial_translation;
use crate::render::{render, Light, PreparedMesh, RenderTarget};
use candle_core::{DType, Device, Tensor};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::collections::HashMap;
use std::time::Instant;

/// How the oracle's stages approach the ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OracleConfig {
    /// Number of refinement stages.
    pub stages: usize,
    /// Crop side in pixels.
    pub crop_size: usize,
    /// Zoom-in box side as a multiple of max(w, h).
    pub crop_scale: f64,
    /// Rotation error of stage 1, degrees (about a random axis).
    pub rotation_deg: f64,
    /// Standard deviation of stage 1's translation error per axis, in object radii.
    pub translation: f64,
    /// Factor by which both errors shrink from one stage to the next.
    pub decay: f64,
    /// Seed of the noise (drawn per sample and stage, independent of batching).
    pub seed: u64,
}

impl Default for OracleConfig {
    /// Two stages at 64 px, 10° and 0.1 r at stage 1, halving per stage.
    fn default() -> Self {
        OracleConfig {
            stages: 2,
            crop_size: 64,
            crop_scale: 1.1,
            rotation_deg: 10.0,
            translation: 0.1,
            decay: 0.5,
            seed: 0,
        }
    }
}

/// The oracle refiner over one split of a dataset.
pub struct OracleRefiner {
    cfg: OracleConfig,
    object_ids: Vec<u32>,
    radius: Vec<f64>,
    meshes: Vec<PreparedMesh>,
    gt: HashMap<(u32, u32, u32), Vec<Pose>>,
    device: Device,
}

impl OracleRefiner {
    /// An oracle for `objects` on `split`, reading the GT poses and the `models/` meshes.
    pub fn new(dataset: &Dataset, split: &Split, objects: &[u32], cfg: OracleConfig) -> Result<Self> {
        if cfg.crop_size == 0 || cfg.stages == 0 {
            return Err(Error::argument("oracle config", "crop size and stages must be at least 1"));
        }
        let mut radius = Vec::new();
        let mut meshes = Vec::new();
        for &id in objects {
            radius.push(dataset.radius(id)?);
            meshes.push(PreparedMesh::new(dataset.model(id, ModelSet::Models)?.as_ref())?);
        }
        let mut gt: HashMap<(u32, u32, u32), Vec<Pose>> = HashMap::new();
        for inst in split.instances()? {
            gt.entry((inst.scene_id, inst.im_id, inst.obj_id)).or_default().push(inst.pose);
        }
        Ok(OracleRefiner { cfg, object_ids: objects.to_vec(), radius, meshes, gt, device: Device::Cpu })
    }

    /// The GT pose (radius units) of the instance of `id` whose projected origin is nearest the box centre.
    fn gt_pose(&self, id: &SampleId, k: &Intrinsics, b: &BBox, r: f64) -> Result<Pose> {
        let poses = self.gt.get(&(id.scene_id, id.im_id, id.obj_id)).ok_or_else(|| {
            Error::data(
                format!("oracle: scene {} image {}", id.scene_id, id.im_id),
                format!("no GT instance of object {}", id.obj_id),
            )
        })?;
        let (cx, cy) = b.center();
        let dist = |p: &Pose| {
            let uv = k.project(&p.t);
            (uv.x - cx).powi(2) + (uv.y - cy).powi(2)
        };
        let best = poses.iter().min_by(|a, b| dist(a).total_cmp(&dist(b))).copied().unwrap_or(poses[0]);
        Ok(Pose { r: best.r, t: best.t / r })
    }

    /// The GT pose disturbed as stage `stage` (≥ 1) of the cascade would leave it.
    fn noisy(&self, gt: &Pose, id: &SampleId, stage: usize) -> Pose {
        let key = ((id.scene_id as u64) << 42) ^ ((id.im_id as u64) << 20) ^ ((id.obj_id as u64) << 8);
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.cfg.seed ^ (key | stage as u64).wrapping_mul(0x2545_F491));
        let scale = self.cfg.decay.powi(stage as i32 - 1);
        let mut n = || rng.sample::<f64, _>(StandardNormal);
        let axis = Vector3::new(n(), n(), n());
        let angle = self.cfg.rotation_deg.to_radians() * scale;
        let delta = match Unit::try_new(axis, 1e-9) {
            Some(axis) => Rotation3::from_axis_angle(&axis, angle).into_inner(),
            None => Matrix3::identity(),
        };
        let dt = Vector3::new(n(), n(), n()) * self.cfg.translation * scale;
        Pose { r: delta * gt.r, t: gt.t + dt }
    }
}

/// All values of a tensor as f64, row-major.
fn rows(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?)
}

impl PoseRefiner for OracleRefiner {
    fn crop_size(&self) -> usize {
        self.cfg.crop_size
    }

    fn crop_scale(&self) -> f64 {
        self.cfg.crop_scale
    }

    fn object_ids(&self) -> &[u32] {
        &self.object_ids
    }

    fn stages(&self) -> usize {
        self.cfg.stages
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn conventions(&self) -> Conventions {
        Compat::Dprost.conventions()
    }

    fn refine(&self, batch: &RefineBatch) -> Result<RefineOutput> {
        let (b, input) = (batch.ids.len(), &batch.input);
        let (kf, kc, boxes) = (rows(&input.k_full)?, rows(&input.k_crop)?, rows(&input.bbox)?);
        let index: Vec<u32> = input.obj_index.to_vec1()?;
        let init = rows(&initial_translation(&input.bbox, &input.k_full)?)?;
        let intr = |v: &[f64], i: usize| Intrinsics {
            fx: v[9 * i],
            fy: v[9 * i + 4],
            cx: v[9 * i + 2],
            cy: v[9 * i + 5],
        };
        let mut stages: Vec<Vec<Pose>> = vec![Vec::with_capacity(b); self.cfg.stages + 1];
        for (i, id) in batch.ids.iter().enumerate() {
            let o = index[i] as usize;
            let bbox = BBox::from_xywh([boxes[4 * i], boxes[4 * i + 1], boxes[4 * i + 2], boxes[4 * i + 3]]);
            let k = intr(&kf, i);
            let t0 = Vector3::new(init[3 * i], init[3 * i + 1], init[3 * i + 2]);
            stages[0].push(Pose { r: Matrix3::identity(), t: t0 });
            let gt = self.gt_pose(id, &k, &bbox, self.radius[o])?;
            for (s, poses) in stages.iter_mut().enumerate().skip(1) {
                poses.push(self.noisy(&gt, id, s));
            }
        }
        let size = self.cfg.crop_size;
        let mut renders = Vec::with_capacity(self.cfg.stages);
        let mut timings = Vec::with_capacity(self.cfg.stages);
        for poses in &stages[..self.cfg.stages] {
            let start = Instant::now();
            let mut planar = vec![0f32; b * 3 * size * size];
            for (i, pose) in poses.iter().enumerate() {
                let o = index[i] as usize;
                let mm = pose.scaled(self.radius[o]);
                let target = RenderTarget { width: size, height: size, k: intr(&kc, i) };
                let frame = render(&[(&self.meshes[o], mm, 1)], &target, &Light::default());
                for (p, rgb) in frame.rgb.iter().enumerate() {
                    for c in 0..3 {
                        planar[(i * 3 + c) * size * size + p] = rgb[c];
                    }
                }
            }
            renders.push(Tensor::from_vec(planar, (b, 3, size, size), &self.device)?);
            let render_ms = start.elapsed().as_secs_f64() * 1e3;
            timings.push(StageTiming { rays_ms: 0.0, render_ms, network_ms: 0.0 });
        }
        let poses = stages
            .iter()
            .map(|ps| {
                let r: Vec<f32> = ps.iter().flat_map(|p| p.r_row_major().map(|v| v as f32)).collect();
                let t: Vec<f32> = ps.iter().flat_map(|p| [p.t.x, p.t.y, p.t.z].map(|v| v as f32)).collect();
                Ok((
                    Tensor::from_vec(r, (b, 3, 3), &self.device)?,
                    Tensor::from_vec(t, (b, 3), &self.device)?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(RefineOutput { poses, renders, timings })
    }
}
