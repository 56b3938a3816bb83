//! The fused projector fed by the pose instead of a grid: each march step computes its object-space point
//! G = (‖t‖ + s_n)·Rᵀd − Rᵀt from the ray d and the pose on the fly, so not even the grid is built.

use super::fused::{self, Backward, FusedProjector};
use super::{project, volume_ids, ProjectorKind, Render, Volume};
use crate::custom_op::float_dispatch;
use crate::grid::{check_dims, depth_steps, object_grid};
use crate::{Error, Result};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Shape, Tensor, WithDType};

/// Renders `vol` along the object grid of the pose `r` `[B,3,3]`, `t` `[B,3]` on `rays` `[B,H,W,3]` with `n_z`
/// depth steps: the same render as `project(vol, index, &object_grid(rays, r, t, n_z)?, tau, Fused)`.
///
/// On the CPU the fused kernel computes each grid point as it marches (in f64, so in f32 a ray whose hit
/// sample lies within rounding of τ can differ from the f32 grid), and no `[B,H,W,N_z,3]` tensor exists. The
/// render is differentiable with respect to the rgb volume only: the pose and the rays get no gradient here
/// (training detaches the render); use [`project`] on an [`object_grid`] for gradients with respect to the
/// grid. Off the CPU it runs that grid path on the detached pose.
pub fn project_from_pose(
    vol: &Volume,
    index: &Tensor,
    rays: &Tensor,
    r: &Tensor,
    t: &Tensor,
    n_z: usize,
    tau: f64,
) -> Result<Render> {
    const WHAT: &str = "projector::project_from_pose";
    vol.validate()?;
    let dims = check_dims(rays, &format!("{WHAT}: rays"), "[B,H,W,3]", &[None, None, None, Some(3)])?;
    let b = dims[0];
    check_dims(r, &format!("{WHAT}: r"), "[B,3,3] with the batch of rays", &[Some(b), Some(3), Some(3)])?;
    check_dims(t, &format!("{WHAT}: t"), "[B,3] with the batch of rays", &[Some(b), Some(3)])?;
    for (x, name) in [(rays, "rays"), (r, "r"), (t, "t")] {
        if x.dtype() != vol.mask.dtype() || !x.device().same_device(vol.mask.device()) {
            return Err(Error::invalid(
                format!("{WHAT}: {name}"),
                format!("expected the volume's dtype {:?} and device", vol.mask.dtype()),
            ));
        }
    }
    depth_steps(n_z, rays.dtype(), rays.device())?;
    let (r, t) = (r.detach(), t.detach());
    if !rays.device().is_cpu() {
        return project(vol, index, &object_grid(rays, &r, &t, n_z)?, tau, ProjectorKind::Fused);
    }
    let ids = volume_ids(index, b, vol.count(), &format!("{WHAT}: index"))?;
    let pose: Vec<f64> =
        Tensor::cat(&[&r.reshape((b, 9))?, &t], 1)?.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let poses = pose.chunks_exact(12).map(PosePoints::new).collect();
    let op = PoseProjector {
        kernel: FusedProjector { ids, tau, count: vol.count(), size: vol.size() },
        poses,
        n_z,
    };
    let packed =
        vol.rgb.contiguous()?.apply_op3(&vol.mask.contiguous()?, &rays.detach().contiguous()?, op)?;
    fused::unpack(&packed)
}

/// What one sample's grid points need: Rᵀ (row-major R), Rᵀt and ‖t‖.
#[derive(Clone)]
struct PosePoints {
    r: [f64; 9],
    t_obj: [f64; 3],
    dist: f64,
}

impl PosePoints {
    fn new(v: &[f64]) -> Self {
        let r: [f64; 9] = std::array::from_fn(|i| v[i]);
        let t = [v[9], v[10], v[11]];
        let t_obj = std::array::from_fn(|a| r[a] * t[0] + r[3 + a] * t[1] + r[6 + a] * t[2]);
        PosePoints { r, t_obj, dist: (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt() }
    }

    /// Rᵀd for ray `d`.
    fn rotate_back(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.r;
        std::array::from_fn(|a| r[a] * d[0] + r[3 + a] * d[1] + r[6 + a] * d[2])
    }

    /// The grid point (‖t‖ + s_n)·Rᵀd − Rᵀt of step `n` (of `n_z`) on the ray with Rᵀd = `rd`.
    fn point(&self, rd: &[f64; 3], n: usize, n_z: usize) -> [f64; 3] {
        let depth = self.dist + (2.0 * n as f64 / n_z as f64 - 1.0);
        std::array::from_fn(|a| depth * rd[a] - self.t_obj[a])
    }
}

/// Ray `i` of a `[…,3]` slice in f64.
fn ray<T: WithDType>(rays: &[T], i: usize) -> [f64; 3] {
    [rays[3 * i].to_f64(), rays[3 * i + 1].to_f64(), rays[3 * i + 2].to_f64()]
}

/// The forward op over (rgb `[N,3,S,S,S]`, mask `[N,S,S,S]`, rays `[B,H,W,3]`) → packed `[B,H,W,5]`.
struct PoseProjector {
    kernel: FusedProjector,
    poses: Vec<PosePoints>,
    n_z: usize,
}

impl PoseProjector {
    fn forward<T: WithDType>(&self, rgb: &[T], mask: &[T], rays: &[T], dims: &[usize]) -> Vec<T> {
        let hw = dims[1] * dims[2];
        let (poses, n_z) = (&self.poses, self.n_z);
        self.kernel.march(rgb, mask, dims[0] * hw, hw, n_z, |i| {
            let pose = &poses[i / hw];
            let rd = pose.rotate_back(ray(rays, i));
            move |n| pose.point(&rd, n, n_z)
        })
    }
}

impl CustomOp3 for PoseProjector {
    fn name(&self) -> &'static str {
        "dprost-fused-projector-from-pose"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = l3.shape().dims().to_vec();
        let shape = Shape::from((dims[0], dims[1], dims[2], fused::PACKED));
        let out = float_dispatch!(s1, "fused projector from pose", |T| {
            let (rgb, mask) = (fused::slice(s1, l1, "rgb")?, fused::slice(s2, l2, "mask")?);
            self.forward::<T>(rgb, mask, fused::slice(s3, l3, "rays")?, &dims)
        });
        Ok((out, shape))
    }

    fn bwd(
        &self,
        _rgb: &Tensor,
        _mask: &Tensor,
        rays: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let aux = Tensor::cat(&[res, &grad_res.contiguous()?], 3)?.contiguous()?;
        let k = &self.kernel;
        let op = PoseVolumeGrad {
            backward: Backward { ids: k.ids.clone(), count: k.count, size: k.size },
            poses: self.poses.clone(),
            n_z: self.n_z,
        };
        Ok((Some(rays.apply_op2_no_bwd(&aux, &op)?), None, None))
    }
}

/// The rgb-volume gradient over (rays, `[result | output gradient]`), the hit points recomputed from the pose.
struct PoseVolumeGrad {
    backward: Backward,
    poses: Vec<PosePoints>,
    n_z: usize,
}

impl PoseVolumeGrad {
    fn volume_grad<T: WithDType>(&self, rays: &[T], aux: &[T], dims: &[usize]) -> Vec<T> {
        let hw = dims[1] * dims[2];
        self.backward.volume_grad_at(aux, dims[0] * hw, hw, |i, n| {
            let pose = &self.poses[i / hw];
            pose.point(&pose.rotate_back(ray(rays, i)), n, self.n_z)
        })
    }
}

impl CustomOp2 for PoseVolumeGrad {
    fn name(&self) -> &'static str {
        "dprost-fused-projector-from-pose-volume-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let dims = l1.shape().dims().to_vec();
        let out = float_dispatch!(s1, "fused projector from pose backward", |T| {
            self.volume_grad::<T>(fused::slice(s1, l1, "rays")?, fused::slice(s2, l2, "gradient")?, &dims)
        });
        let s = self.backward.size;
        Ok((out, Shape::from((self.backward.count, 3, s, s, s))))
    }
}
