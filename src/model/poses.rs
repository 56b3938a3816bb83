//! A batch's poses off the device: the `[B, 3, 3]` rotations and `[B, 3]` translations (radius units) of
//! several poses of a forward pass, read in one transfer.

use super::cascade::CascadeOutput;
use crate::error::{Error, Result};
use crate::geometry::Pose;
use candle_core::{DType, Tensor};
use nalgebra::{Matrix3, Vector3};

/// Reads each `(R, t)` of `poses`, all of batch `b`, in one transfer: one `Vec` of `b` poses (radius units)
/// per entry, in order.
pub fn read_poses<'a>(
    poses: impl IntoIterator<Item = &'a (Tensor, Tensor)>,
    b: usize,
) -> Result<Vec<Vec<Pose>>> {
    let mut parts = Vec::new();
    for (i, (r, t)) in poses.into_iter().enumerate() {
        if r.dims() != [b, 3, 3] || t.dims() != [b, 3] {
            return Err(Error::argument(
                format!("cascade output, pose {i}"),
                format!("R {:?} and t {:?}, expected [{b}, 3, 3] and [{b}, 3]", r.dims(), t.dims()),
            ));
        }
        parts.push(r.flatten_all()?.to_dtype(DType::F64)?);
        parts.push(t.flatten_all()?.to_dtype(DType::F64)?);
    }
    let count = parts.len() / 2;
    if b == 0 || count == 0 {
        return Ok(vec![Vec::new(); count]);
    }
    let values: Vec<f64> = Tensor::cat(&parts, 0)?.to_vec1()?;
    Ok(values
        .chunks_exact(12 * b)
        .map(|pose| {
            let (rv, tv) = pose.split_at(9 * b);
            (0..b)
                .map(|i| Pose {
                    r: Matrix3::from_row_slice(&rv[9 * i..9 * i + 9]),
                    t: Vector3::new(tv[3 * i], tv[3 * i + 1], tv[3 * i + 2]),
                })
                .collect()
        })
        .collect())
}

impl CascadeOutput {
    /// The initial pose and each stage's, read in one transfer (radius units): `1 + stages` lists of the
    /// batch's poses.
    pub fn read_poses(&self) -> Result<Vec<Vec<Pose>>> {
        read_poses(std::iter::once(&self.initial).chain(&self.stages), self.initial.1.dim(0)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn each_pose_comes_back_row_by_row_in_order() {
        let dev = Device::Cpu;
        let r0 = Tensor::arange(0f32, 18.0, &dev).unwrap().reshape((2, 3, 3)).unwrap();
        let t0 = Tensor::new(&[[1f32, 2.0, 3.0], [4.0, 5.0, 6.0]], &dev).unwrap();
        let r1 = (&r0 * 2.0).unwrap();
        let t1 = (&t0 * -1.0).unwrap();
        let poses = read_poses([&(r0, t0), &(r1, t1)], 2).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0][1].r[(0, 1)], 10.0);
        assert_eq!(poses[0][1].r[(2, 0)], 15.0);
        assert_eq!(poses[1][0].r[(1, 2)], 10.0);
        assert_eq!(poses[0][0].t, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(poses[1][1].t, Vector3::new(-4.0, -5.0, -6.0));
    }

    #[test]
    fn a_pose_of_another_batch_is_named() {
        let dev = Device::Cpu;
        let good = (
            Tensor::zeros((2, 3, 3), DType::F32, &dev).unwrap(),
            Tensor::zeros((2, 3), DType::F32, &dev).unwrap(),
        );
        let bad = (
            Tensor::zeros((1, 3, 3), DType::F32, &dev).unwrap(),
            Tensor::zeros((1, 3), DType::F32, &dev).unwrap(),
        );
        let err = read_poses([&good, &bad], 2).unwrap_err().to_string();
        assert!(err.contains("pose 1") && err.contains("[1, 3, 3]"), "{err}");
    }
}
