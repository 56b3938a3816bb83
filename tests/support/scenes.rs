//! Test scenes for the fused ops: random poses and crops around the unit sphere, and soft-ball volumes.

use candle_core::{Device, Tensor};
use dprost::ops::projector::VolumeStack;
use nalgebra::{Rotation3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Random poses for `b` samples looking at the unit sphere, the last one behind the camera, with crops whose
/// principal points put some boxes across the image edge: (K_crop, R, t), f32.
pub fn scene(rng: &mut ChaCha8Rng, b: usize, size: usize) -> (Tensor, Tensor, Tensor) {
    let (mut k, mut r, mut t) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..b {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let rot = Rotation3::from_scaled_axis(axis * 2.0).into_inner();
        r.extend(rot.transpose().as_slice().iter().map(|&v| v as f32));
        let z: f64 = if i + 1 == b { -6.0 } else { rng.random_range(5.0..8.0) };
        let tv = [rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), z];
        t.extend(tv.map(|v| v as f32));
        let f = 0.45 * size as f64 * z.abs();
        let shift = if i % 2 == 0 { 0.0 } else { 0.6 * size as f64 };
        let c = size as f64 / 2.0 + shift;
        k.extend([f, 0.0, c, 0.0, f, c, 0.0, 0.0, 1.0].map(|v| v as f32));
    }
    let dev = &Device::Cpu;
    (
        Tensor::from_vec(k, (b, 3, 3), dev).unwrap(),
        Tensor::from_vec(r, (b, 3, 3), dev).unwrap(),
        Tensor::from_vec(t, (b, 3), dev).unwrap(),
    )
}

/// Two soft balls of random colours.
pub fn volumes(rng: &mut ChaCha8Rng, s: usize) -> VolumeStack {
    let c = |i: usize| -1.0 + (2 * i + 1) as f32 / s as f32;
    let mut mask = Vec::new();
    for v in 0..2 {
        for z in 0..s {
            for y in 0..s {
                for x in 0..s {
                    let r = (c(x).powi(2) + c(y).powi(2) + c(z).powi(2)).sqrt();
                    mask.push(1.0 / (1.0 + ((r - 0.5 - 0.2 * v as f32) * 12.0).exp()));
                }
            }
        }
    }
    let rgb: Vec<f32> = (0..2 * 3 * s * s * s).map(|_| rng.random_range(0.0..1.0)).collect();
    let dev = &Device::Cpu;
    VolumeStack::new(
        Tensor::from_vec(rgb, (2, 3, s, s, s), dev).unwrap(),
        Tensor::from_vec(mask, (2, s, s, s), dev).unwrap(),
    )
    .unwrap()
}

/// GT candidates for samples with `counts` candidates each, as a symmetric object's: each sample's first GT
/// pose (from [`scene`]) turned about the object's z axis by multiples of `step` degrees, `[C,3,3]` and
/// `[C,3]`, f32.
pub fn turned_candidates(rng: &mut ChaCha8Rng, counts: &[usize], size: usize, step: f64) -> (Tensor, Tensor) {
    let (_, r_first, t_first) = scene(rng, counts.len(), size);
    let (mut r_rows, mut t_rows) = (Vec::new(), Vec::new());
    for (i, &n) in counts.iter().enumerate() {
        for c in 0..n {
            let turn = Rotation3::from_axis_angle(&Vector3::z_axis(), (c as f64 * step).to_radians());
            let turn: Vec<f32> = turn.matrix().transpose().iter().map(|&v| v as f32).collect();
            let turn = Tensor::from_vec(turn, (3, 3), &Device::Cpu).unwrap();
            r_rows.push(r_first.get(i).unwrap().matmul(&turn).unwrap());
            t_rows.push(t_first.get(i).unwrap());
        }
    }
    (Tensor::stack(&r_rows, 0).unwrap(), Tensor::stack(&t_rows, 0).unwrap())
}
