//! Scene layouts: "real-like" views of an object on a table (LINEMOD-like) and random `train_pbr` poses.

use super::objects::ObjectSet;
use crate::bop::models::drawn_vertices;
use crate::geometry::{Intrinsics, Pose};
use crate::render::Light;
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

/// Objects resting on the table in world coordinates (z up, the table is z = 0), target first.
#[derive(Debug, Clone)]
pub struct TableLayout {
    /// (object id, model-to-world pose); the first entry is the scene's object at the origin.
    pub objects: Vec<(u32, Pose)>,
    /// Direction from the table towards the light, world frame.
    pub light_dir: Vector3<f64>,
}

/// Places `target` at the origin, upright with a random turn about z and the lowest of the vertices that its
/// faces use on the table, and up to `n_occluders` other objects around it, resting so, upright and facing
/// the way the target faces (within ±20°), so that a camera's range of views about the target's front
/// applies to every object in the scene.
pub fn table_layout<R: Rng>(
    rng: &mut R,
    objects: &ObjectSet,
    target: u32,
    n_occluders: usize,
) -> TableLayout {
    let rest = |id: u32, yaw: f64, x: f64, y: f64| {
        let min_z = objects.meshes.get(&id).map_or(0.0, |m| drawn_vertices(m).bounds().0[2]);
        Pose {
            r: *Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix(),
            t: Vector3::new(x, y, -min_z),
        }
    };
    let radius = |id: u32| objects.meshes.get(&id).map_or(0.0, |m| m.radius());
    let front = rng.random_range(0.0..std::f64::consts::TAU);
    let mut placed = vec![(target, rest(target, front, 0.0, 0.0))];
    let others: Vec<u32> = objects.ids().into_iter().filter(|&id| id != target).collect();
    let n = n_occluders.min(others.len());
    let start = rng.random_range(0..others.len().max(1));
    let phase = rng.random_range(0.0..std::f64::consts::TAU);
    for i in 0..n {
        let id = others[(start + i) % others.len()];
        let angle = phase + std::f64::consts::TAU * i as f64 / n as f64 + rng.random_range(-0.3..0.3);
        let dist = 0.8 * (radius(target) + radius(id)) + rng.random_range(5.0..40.0);
        let yaw = front + rng.random_range(-20f64..20.0).to_radians();
        placed.push((id, rest(id, yaw, dist * angle.cos(), dist * angle.sin())));
    }
    let light_dir = Vector3::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5), 1.0).normalize();
    TableLayout { objects: placed, light_dir }
}

/// Where the real-like cameras may stand, around the scene's object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewRange {
    /// Elevation above the table, degrees.
    pub elevation_deg: [f64; 2],
    /// Azimuth relative to `front_deg`, degrees.
    pub azimuth_deg: [f64; 2],
    /// The world azimuth of the object's front, degrees.
    pub front_deg: f64,
    /// Distance to the aim point, mm.
    pub distance_mm: [f64; 2],
}

/// Uniform in `[lo, hi]`, or `lo` for an empty range.
fn uniform<R: Rng>(rng: &mut R, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// A camera on the upper hemisphere looking at `look_at` (world, z up) from within `views`, in-plane roll
/// ±10°, aim jittered by ~10 mm. Returns the world-to-camera pose.
pub fn hemisphere_camera<R: Rng>(rng: &mut R, look_at: Vector3<f64>, views: &ViewRange) -> Pose {
    let el = uniform(rng, views.elevation_deg).to_radians();
    let az = (views.front_deg + uniform(rng, views.azimuth_deg)).to_radians();
    let d = uniform(rng, views.distance_mm);
    let aim = look_at + Vector3::from_fn(|_, _| 10.0 * rng.sample::<f64, _>(StandardNormal));
    let centre = look_at + d * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    let z = (aim - centre).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let look = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), rng.random_range(-10f64..10.0).to_radians());
    let r = roll.matrix() * look;
    Pose { r, t: -(r * centre) }
}

/// Composes world-to-camera with model-to-world.
pub fn compose(w2c: &Pose, m2w: &Pose) -> Pose {
    Pose { r: w2c.r * m2w.r, t: w2c.r * m2w.t + w2c.t }
}

/// A rotation drawn uniformly (normalised Gaussian quaternion).
pub fn random_rotation<R: Rng>(rng: &mut R) -> Matrix3<f64> {
    let mut g = || rng.sample::<f64, _>(StandardNormal);
    let q = Quaternion::new(g(), g(), g(), g());
    *UnitQuaternion::from_quaternion(q).to_rotation_matrix().matrix()
}

/// Random `train_pbr` instances: 3–6 objects (repeats allowed), uniform rotations, centres anywhere in
/// the image at depth `depth`, kept at least 0.8·(r_i + r_j) apart where 30 tries allow.
pub fn pbr_instances<R: Rng>(
    rng: &mut R,
    objects: &ObjectSet,
    k: &Intrinsics,
    size: (u32, u32),
    depth: [f64; 2],
) -> Vec<(u32, Pose)> {
    let ids = objects.ids();
    let n = rng.random_range(3..=6);
    let radius = |id: u32| objects.meshes.get(&id).map_or(0.0, |m| m.radius());
    let mut out: Vec<(u32, Pose)> = Vec::with_capacity(n);
    for _ in 0..n {
        let id = ids[rng.random_range(0..ids.len())];
        let mut t = Vector3::zeros();
        for _ in 0..30 {
            let u = rng.random_range(0.05..0.95) * size.0 as f64;
            let v = rng.random_range(0.05..0.95) * size.1 as f64;
            let z = rng.random_range(depth[0]..depth[1]);
            t = Vector3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z);
            if out.iter().all(|(o, p)| (p.t - t).norm() >= 0.8 * (radius(*o) + radius(id))) {
                break;
            }
        }
        out.push((id, Pose { r: random_rotation(rng), t }));
    }
    out
}

/// A random light for `train_pbr`: direction towards the camera side, ambient 0.15–0.45, diffuse 0.5–1.0,
/// slightly tinted.
pub fn random_light<R: Rng>(rng: &mut R) -> Light {
    let mut g = || rng.sample::<f64, _>(StandardNormal) as f32;
    let d = [g(), g(), -g().abs() - 0.3];
    let ambient = rng.random_range(0.15..0.45);
    let diffuse = rng.random_range(0.5..1.0);
    let tint: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.85..1.0));
    Light { direction: d, diffuse: tint.map(|t| t * diffuse), ambient: tint.map(|t| t * ambient) }
}
