//! Batched refinement of a sample list: load each image once, zoom in, refine in batches, and bring the
//! per-stage poses back to millimetres with per-image times.

use super::{PoseRefiner, RefineBatch, RefineTarget, SampleId, StageTiming};
use crate::bop::{Dataset, Split};
use crate::error::{Error, Result};
use crate::geometry::zoom::{zoom, Zoom};
use crate::geometry::{BBox, Intrinsics, Pose};
use crate::model::CascadeInput;
use candle_core::{DType, Tensor};
use nalgebra::{Matrix3, Vector3};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::Instant;

/// How [`run`] batches and what it keeps.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Crops per refiner call.
    pub batch_size: usize,
    /// Indices into the sample list whose crop and per-stage renders are kept for pictures.
    pub keep_visuals: BTreeSet<usize>,
}

impl Default for RunOptions {
    /// Batches of 16, no visuals kept.
    fn default() -> Self {
        RunOptions { batch_size: 16, keep_visuals: BTreeSet::new() }
    }
}

/// The crop a refiner saw for one sample and the reference it rendered at each stage.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleVisual {
    /// Crop side in pixels.
    pub size: usize,
    /// The square zoom-in box in full-image pixels.
    pub square: BBox,
    /// The crop's intrinsics.
    pub k_crop: Intrinsics,
    /// The crop, planar `[3, size, size]` in [0, 1].
    pub crop: Vec<f32>,
    /// The render at each pose the stages saw, each planar `[3, size, size]`.
    pub renders: Vec<Vec<f32>>,
}

/// The poses and timings of a run over a sample list.
#[derive(Debug, Clone)]
pub struct InferenceOutput {
    /// The samples, in the order of `poses[s]`.
    pub samples: Vec<RefineTarget>,
    /// `poses[s][i]`: sample i's pose (mm) before stage 1 (s = 0) or after stage s; `None` for a sample
    /// without a box.
    pub poses: Vec<Vec<Option<Pose>>>,
    /// Seconds spent on each image (scene, image): reading and cropping it plus its share of the refiner
    /// calls, split by the number of its crops in each batch.
    pub image_times: BTreeMap<(u32, u32), f64>,
    /// Each stage's time summed over all batches, ms.
    pub stage_timings: Vec<StageTiming>,
    /// Time spent reading images and cropping, ms.
    pub load_ms: f64,
    /// Time spent in the refiner calls, ms.
    pub refine_ms: f64,
    /// Visuals of the samples named in [`RunOptions::keep_visuals`].
    pub visuals: BTreeMap<usize, SampleVisual>,
}

impl InferenceOutput {
    /// The number of refinement stages (poses after the initial one).
    pub fn stages(&self) -> usize {
        self.poses.len().saturating_sub(1)
    }

    /// The number of images that had at least one sample refined.
    pub fn images(&self) -> usize {
        self.image_times.len()
    }
}

/// A sample's prepared crop.
struct Prepared {
    index: usize,
    zoom: Zoom,
}

/// Refines every sample with a box; samples without one keep `None` poses.
pub fn run(
    refiner: &dyn PoseRefiner,
    dataset: &Dataset,
    split: &Split,
    samples: Vec<RefineTarget>,
    opts: &RunOptions,
) -> Result<InferenceOutput> {
    if opts.batch_size == 0 {
        return Err(Error::argument("batch size", "must be at least 1"));
    }
    let ids = refiner.object_ids();
    let mut index_of = HashMap::new();
    let mut radius = HashMap::new();
    for (k, &id) in ids.iter().enumerate() {
        index_of.insert(id, k as u32);
        radius.insert(id, dataset.radius(id)?);
    }
    if let Some(s) = samples.iter().find(|s| !index_of.contains_key(&s.obj_id)) {
        return Err(Error::data(
            format!("scene {} image {}", s.scene_id, s.im_id),
            format!("object {} is not one the model refines (its objects: {ids:?})", s.obj_id),
        ));
    }
    let todo: Vec<usize> = (0..samples.len()).filter(|&i| samples[i].bbox.is_some()).collect();
    let mut out = InferenceOutput {
        poses: Vec::new(),
        image_times: BTreeMap::new(),
        stage_timings: Vec::new(),
        load_ms: 0.0,
        refine_ms: 0.0,
        visuals: BTreeMap::new(),
        samples,
    };
    let bar = crate::util::progress::bar(todo.len() as u64, "refine");
    let conventions = refiner.conventions();
    let mut image: Option<((u32, u32), image::RgbImage, Intrinsics)> = None;
    for chunk in todo.chunks(opts.batch_size) {
        let mut prepared = Vec::with_capacity(chunk.len());
        for &i in chunk {
            let s = &out.samples[i];
            let Some(bbox) = s.bbox else { continue };
            let key = (s.scene_id, s.im_id);
            let start = Instant::now();
            let (_, rgb, k_full) = match image.take() {
                Some(cached) if cached.0 == key => cached,
                _ => {
                    let scene = split.scene(s.scene_id)?;
                    (key, scene.rgb(s.im_id)?, scene.intrinsics(s.im_id)?)
                }
            };
            let size = refiner.crop_size();
            let zoom = zoom(&conventions, &rgb, None, &k_full, &bbox, refiner.crop_scale(), size);
            image = Some((key, rgb, k_full));
            let ms = start.elapsed().as_secs_f64() * 1e3;
            out.load_ms += ms;
            *out.image_times.entry(key).or_default() += ms / 1e3;
            prepared.push(Prepared { index: i, zoom });
        }
        let batch = make_batch(refiner, &prepared, &out.samples, &index_of)?;
        let start = Instant::now();
        let result = refiner.refine(&batch)?;
        let poses = read_poses(&result.poses, prepared.len())?;
        let ms = start.elapsed().as_secs_f64() * 1e3;
        out.refine_ms += ms;
        for p in &prepared {
            let s = &out.samples[p.index];
            *out.image_times.entry((s.scene_id, s.im_id)).or_default() += ms / 1e3 / prepared.len() as f64;
        }
        if out.poses.is_empty() {
            out.poses = vec![vec![None; out.samples.len()]; poses.len()];
            out.stage_timings = vec![StageTiming::default(); result.timings.len()];
        }
        if poses.len() != out.poses.len() || result.timings.len() != out.stage_timings.len() {
            return Err(Error::argument(
                "refiner output",
                format!(
                    "{} poses and {} timings for one batch, {} and {} for an earlier one",
                    poses.len(),
                    result.timings.len(),
                    out.poses.len(),
                    out.stage_timings.len()
                ),
            ));
        }
        for (acc, t) in out.stage_timings.iter_mut().zip(&result.timings) {
            acc.add(t);
        }
        for (stage, stage_poses) in poses.iter().enumerate() {
            for (p, pose) in prepared.iter().zip(stage_poses) {
                let r = radius[&out.samples[p.index].obj_id];
                out.poses[stage][p.index] = Some(Pose { r: pose.r, t: pose.t * r });
            }
        }
        for (b, p) in prepared.iter().enumerate() {
            if opts.keep_visuals.contains(&p.index) {
                let renders = result.renders.iter().map(|r| row_values(r, b)).collect::<Result<Vec<_>>>()?;
                let visual = SampleVisual {
                    size: refiner.crop_size(),
                    square: p.zoom.square,
                    k_crop: p.zoom.k_crop,
                    crop: p.zoom.crop.clone(),
                    renders,
                };
                out.visuals.insert(p.index, visual);
            }
        }
        bar.inc(prepared.len() as u64);
    }
    bar.finish_and_clear();
    Ok(out)
}

/// Stacks prepared crops into a batch on the refiner's device.
fn make_batch(
    refiner: &dyn PoseRefiner,
    prepared: &[Prepared],
    samples: &[RefineTarget],
    index_of: &HashMap<u32, u32>,
) -> Result<RefineBatch> {
    let dev = refiner.device();
    let b = prepared.len();
    let size = refiner.crop_size();
    let k3 = |k: &Intrinsics| k.row_major().map(|v| v as f32);
    let crops: Vec<f32> = prepared.iter().flat_map(|p| p.zoom.crop.iter().copied()).collect();
    let k_crop: Vec<f32> = prepared.iter().flat_map(|p| k3(&p.zoom.k_crop)).collect();
    let k_full: Vec<f32> = prepared.iter().flat_map(|p| k3(&p.zoom.frame_k)).collect();
    let boxes: Vec<f32> = prepared
        .iter()
        .flat_map(|p| {
            let b = &p.zoom.frame_bbox;
            [b.x, b.y, b.w, b.h].map(|v| v as f32)
        })
        .collect();
    let rays = match prepared.iter().map(|p| p.zoom.rays.as_deref()).collect::<Option<Vec<&[f32]>>>() {
        Some(rows) if !rows.is_empty() => Some(Tensor::from_vec(rows.concat(), (b, size, size, 3), dev)?),
        _ => None,
    };
    let obj_index: Vec<u32> = prepared.iter().map(|p| index_of[&samples[p.index].obj_id]).collect();
    let ids = prepared
        .iter()
        .map(|p| {
            let s = &samples[p.index];
            SampleId { scene_id: s.scene_id, im_id: s.im_id, obj_id: s.obj_id }
        })
        .collect();
    let input = CascadeInput {
        crop: Tensor::from_vec(crops, (b, 3, size, size), dev)?,
        k_crop: Tensor::from_vec(k_crop, (b, 3, 3), dev)?,
        k_full: Tensor::from_vec(k_full, (b, 3, 3), dev)?,
        bbox: Tensor::from_vec(boxes, (b, 4), dev)?,
        obj_index: Tensor::from_vec(obj_index, b, dev)?,
        rays,
    };
    Ok(RefineBatch { input, ids })
}

/// Reads `[B, 3, 3]` rotations and `[B, 3]` translations (radius units) of every stage.
fn read_poses(poses: &[(Tensor, Tensor)], b: usize) -> Result<Vec<Vec<Pose>>> {
    if poses.is_empty() {
        return Err(Error::argument(
            "refiner output",
            "no poses (expected the initial pose and one per stage)",
        ));
    }
    poses
        .iter()
        .enumerate()
        .map(|(stage, (r, t))| {
            if r.dims() != [b, 3, 3] || t.dims() != [b, 3] {
                return Err(Error::argument(
                    format!("refiner output, pose {stage}"),
                    format!("R {:?} and t {:?}, expected [{b}, 3, 3] and [{b}, 3]", r.dims(), t.dims()),
                ));
            }
            let rv: Vec<f64> = r.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
            let tv: Vec<f64> = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
            Ok((0..b)
                .map(|i| Pose {
                    r: Matrix3::from_row_slice(&rv[9 * i..9 * i + 9]),
                    t: Vector3::new(tv[3 * i], tv[3 * i + 1], tv[3 * i + 2]),
                })
                .collect())
        })
        .collect()
}

/// Row `b` of a `[B, …]` tensor as f32 values.
fn row_values(t: &Tensor, b: usize) -> Result<Vec<f32>> {
    Ok(t.get(b)?.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?)
}
