//! Evaluating 15,000 estimates of 13 LM-sized models (5,000 vertices each, objects 10 and 11 symmetric),
//! against a single-threaded run; then ADD-S alone: the index build, good and bad estimates, and brute force.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use dprost::bop::format::{CameraEntry, GtInstance, ModelInfo, ModelsInfo, SceneCamera, SceneGt};
use dprost::bop::{Dataset, ModelSet};
use dprost::evaluation::{evaluate, Estimate, EvalOptions, TargetSelection};
use dprost::geometry::Pose;
use dprost::mesh::{write_ply, Mesh};
use dprost::metrics::{adi, ModelPoints};
use dprost::util::fs::{create_dir_all, write_json_atomic};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::path::Path;

const OBJECTS: u32 = 13;
const VERTICES: usize = 5000;
const ESTIMATES: usize = 15_000;

/// A closed-looking blob: points on an ellipsoid with bumps, 5,000 vertices, 60–200 mm across.
fn blob(rng: &mut ChaCha8Rng) -> Mesh {
    let axes = [rng.random_range(30.0..100.0), rng.random_range(30.0..100.0), rng.random_range(30.0..100.0)];
    let vertices = (0..VERTICES)
        .map(|_| {
            let d = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize();
            let s = rng.random_range(0.9..1.0);
            [(d.x * axes[0] * s) as f32, (d.y * axes[1] * s) as f32, (d.z * axes[2] * s) as f32]
        })
        .collect();
    Mesh { vertices, ..Mesh::default() }
}

fn write_dataset(root: &Path, rng: &mut ChaCha8Rng) -> Vec<Estimate> {
    let models = root.join("models");
    create_dir_all(&models).unwrap();
    let mut info = ModelsInfo::new();
    for id in 1..=OBJECTS {
        let mesh = blob(rng);
        write_ply(&models.join(format!("obj_{id:06}.ply")), &mesh, None).unwrap();
        let pts = mesh.points_f64();
        let diameter = 2.0 * mesh.radius();
        let flip = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let min = |k: usize| pts.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
        let max = |k: usize| pts.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max);
        info.insert(
            id,
            ModelInfo {
                diameter,
                min_x: min(0),
                min_y: min(1),
                min_z: min(2),
                size_x: max(0) - min(0),
                size_y: max(1) - min(1),
                size_z: max(2) - min(2),
                symmetries_discrete: if id == 10 || id == 11 { vec![flip] } else { vec![] },
                symmetries_continuous: vec![],
            },
        );
    }
    write_json_atomic(&models.join("models_info.json"), &info).unwrap();
    let rot_noise = Normal::new(0.0, 4f64.to_radians()).unwrap();
    let trans_noise = Normal::new(0.0, 8.0).unwrap();
    let per_scene = ESTIMATES.div_ceil(OBJECTS as usize);
    let mut estimates = Vec::new();
    for obj in 1..=OBJECTS {
        let dir = root.join("test").join(format!("{obj:06}"));
        create_dir_all(&dir).unwrap();
        let (mut gt, mut cam) = (SceneGt::new(), SceneCamera::new());
        for im in 0..per_scene as u32 {
            if estimates.len() == ESTIMATES {
                break;
            }
            let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 1.0);
            let r = *Rotation3::new(axis * rng.random_range(0.0..2.0)).matrix();
            let t = Vector3::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-80.0..80.0),
                rng.random_range(600.0..1100.0),
            );
            let pose = Pose { r, t };
            gt.insert(
                im,
                vec![GtInstance { cam_R_m2c: pose.r_row_major(), cam_t_m2c: [t.x, t.y, t.z], obj_id: obj }],
            );
            cam.insert(
                im,
                CameraEntry {
                    cam_K: [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0],
                    depth_scale: 1.0,
                    cam_R_w2c: None,
                    cam_t_w2c: None,
                },
            );
            let w = Vector3::from_fn(|_, _| rot_noise.sample(rng));
            let d = Vector3::from_fn(|_, _| trans_noise.sample(rng));
            let est = Pose { r: *Rotation3::new(w).matrix() * r, t: t + d };
            estimates.push(Estimate {
                scene_id: obj,
                im_id: im,
                obj_id: obj,
                score: rng.random(),
                pose: est,
                time: 0.01,
            });
        }
        write_json_atomic(&dir.join("scene_gt.json"), &gt).unwrap();
        write_json_atomic(&dir.join("scene_camera.json"), &cam).unwrap();
    }
    estimates
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let estimates = write_dataset(dir.path(), &mut rng);
    let ds = Dataset::open(dir.path()).unwrap();
    let opts = EvalOptions { targets: TargetSelection::All, ..EvalOptions::default() };
    println!(
        "{} estimates, {OBJECTS} objects × {VERTICES} vertices, symmetric {:?}, {} rayon threads",
        estimates.len(),
        [10, 11],
        rayon::current_num_threads()
    );
    let mut summary = None;
    let parallel = common::measure("evaluate 15k estimates (rayon)", 3, || {
        summary = Some(evaluate(&ds, "test", &estimates, &opts).unwrap().mean.add_s_or_add.d01);
    });
    println!("  mean ADD(-S) 0.1d recall {:.1} %", summary.unwrap_or_default());
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let serial = common::measure("evaluate 15k estimates (1 thread)", 1, || {
        one.install(|| evaluate(&ds, "test", &estimates, &opts).unwrap());
    });
    println!("  parallel speed-up {:.2}×", serial.median_ms / parallel.median_ms);

    // ADD-S alone for a sample: the candidate grid's build, good and bad estimates, and brute force.
    let mesh = ds.model(1, ModelSet::Models).unwrap();
    common::measure("ADD-S index build (kd-tree + grid) + 1 estimate", 5, || {
        let pts = ModelPoints::new(&mesh.vertices, "obj 1").unwrap();
        let gt = Pose { r: nalgebra::Matrix3::identity(), t: Vector3::new(0.0, 0.0, 800.0) };
        std::hint::black_box(adi(&pts, &gt, &gt));
    });
    let pts = ModelPoints::new(&mesh.vertices, "obj 1").unwrap();
    let gt = Pose { r: nalgebra::Matrix3::identity(), t: Vector3::new(0.0, 0.0, 800.0) };
    let sample = |rng: &mut ChaCha8Rng, rot: f64, trans: f64| -> Vec<Pose> {
        (0..20)
            .map(|_| {
                let w = Vector3::from_fn(|_, _| rng.random_range(-rot..rot));
                let d = Vector3::from_fn(|_, _| rng.random_range(-trans..trans));
                Pose { r: *Rotation3::new(w).matrix(), t: gt.t + d }
            })
            .collect()
    };
    let good = sample(&mut rng, 0.07, 8.0);
    let bad = sample(&mut rng, 0.5, 60.0);
    let fast = common::measure("ADD-S, 20 estimates (within 4°, 8 mm)", 5, || {
        for e in &good {
            std::hint::black_box(adi(&pts, e, &gt));
        }
    });
    common::measure("ADD-S, 20 bad estimates (within 29°, 60 mm)", 5, || {
        for e in &bad {
            std::hint::black_box(adi(&pts, e, &gt));
        }
    });
    let brute = common::measure("ADD-S brute force O(N²), 20 estimates", 1, || {
        for e in &good {
            let posed: Vec<Vector3<f64>> = pts.points().iter().map(|p| e.apply(p)).collect();
            let s: f64 = pts
                .points()
                .iter()
                .map(|p| {
                    let g = gt.apply(p);
                    posed.iter().map(|q| (q - g).norm_squared()).fold(f64::INFINITY, f64::min).sqrt()
                })
                .sum();
            std::hint::black_box(s);
        }
    });
    println!("  speed-up over brute force {:.0}×", brute.median_ms / fast.median_ms);
}
