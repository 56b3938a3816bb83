//! Evaluating 15,000 estimates of 13 LM-sized models (5,000 vertices each, objects 10 and 11 symmetric; every
//! score, the BOP19 and BOP'24 ones included, VSD aside: the benchmark has no depth images),
//! against a single-threaded run, and with R written at 3 decimals; then ADD-S alone: the index build, good and
//! bad estimates, R at 3 decimals and in float32 (not orthonormal to float64 rounding), and brute force;
//! then ADD-S on a 540,000-vertex model (the first estimate with the index build, and 20 more);
//! then the BOP19 errors of one estimate: VSD's depth renders (in the projection's window against the full
//! frame) and cost, and MSSD and MSPD with one symmetry transformation and with a continuous symmetry's 630.

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use dprost::bop::format::{CameraEntry, GtInstance, ModelInfo, ModelsInfo, SceneCamera, SceneGt};
use dprost::bop::{Dataset, ModelSet};
use dprost::evaluation::{evaluate, Estimate, EvalOptions, TargetSelection};
use dprost::geometry::Intrinsics;
use dprost::geometry::Pose;
use dprost::mesh::{write_ply, Mesh};
use dprost::metrics::{
    adi, mspd, mssd, symmetry_transforms, vsd, vsd_taus, DepthMap, ModelDepth, ModelPoints,
};
use dprost::render::{render_depth, PreparedMesh, RenderTarget};
use dprost::util::fs::{create_dir_all, write_json_atomic};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::path::Path;

const OBJECTS: u32 = 13;
const VERTICES: usize = 5000;
const ESTIMATES: usize = 15_000;

/// A closed-looking blob: `n` points on an ellipsoid with bumps, 60–200 mm across.
fn blob(rng: &mut ChaCha8Rng, n: usize) -> Mesh {
    let axes = [rng.random_range(30.0..100.0), rng.random_range(30.0..100.0), rng.random_range(30.0..100.0)];
    let vertices = (0..n)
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
        let mesh = blob(rng, VERTICES);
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
                    depth_scale: Some(1.0),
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
    let three_decimals: Vec<Estimate> = estimates
        .iter()
        .map(|e| Estimate {
            pose: Pose { r: e.pose.r.map(|v| (v * 1e3).round() / 1e3), t: e.pose.t },
            ..e.clone()
        })
        .collect();
    common::measure("evaluate 15k estimates, R at 3 decimals (rayon)", 3, || {
        evaluate(&ds, "test", &three_decimals, &opts).unwrap();
    });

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
    // Rotations that are not orthonormal to float64 rounding: written with 3 decimals, or in float32.
    let rounded =
        |f: fn(f64) -> f64| -> Vec<Pose> { good.iter().map(|e| Pose { r: e.r.map(f), t: e.t }).collect() };
    for (what, list) in [
        ("ADD-S, 20 estimates, R at 3 decimals", rounded(|v| (v * 1e3).round() / 1e3)),
        ("ADD-S, 20 estimates, R in float32", rounded(|v| v as f32 as f64)),
    ] {
        common::measure(what, 5, || {
            for e in &list {
                std::hint::black_box(adi(&pts, e, &gt));
            }
        });
    }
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

    // A scanned model's size (YCB-V's models_fine): the first ADD-S, index included, and later ones.
    let big = blob(&mut ChaCha8Rng::seed_from_u64(11), 540_000);
    common::measure("ADD-S index build + 1 estimate, 540,000 vertices", 1, || {
        let pts = ModelPoints::new(&big.vertices, "big").unwrap();
        std::hint::black_box(adi(&pts, &good[0], &gt));
    });
    let pts = ModelPoints::new(&big.vertices, "big").unwrap();
    common::measure("ADD-S, 20 estimates (within 4°, 8 mm), 540,000 vertices", 1, || {
        for e in &good {
            std::hint::black_box(adi(&pts, e, &gt));
        }
    });

    bop19(&mut rng);
}

/// An ellipsoid of semi-axes 60, 40 and 30 mm as a latitude–longitude mesh of 50 × 100 = 5,000 vertices.
fn ellipsoid() -> Mesh {
    let (rings, segments) = (50usize, 100usize);
    let mut vertices = Vec::with_capacity(rings * segments);
    for i in 0..rings {
        let theta = std::f64::consts::PI * (i as f64 + 0.5) / rings as f64;
        for j in 0..segments {
            let phi = std::f64::consts::TAU * j as f64 / segments as f64;
            let d = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
            vertices.push([(60.0 * d[0]) as f32, (40.0 * d[1]) as f32, (30.0 * d[2]) as f32]);
        }
    }
    let mut faces = Vec::new();
    for i in 0..rings - 1 {
        for j in 0..segments {
            let (a, b) = ((i * segments + j) as u32, (i * segments + (j + 1) % segments) as u32);
            let (c, d) = (a + segments as u32, b + segments as u32);
            faces.push([a, c, b]);
            faces.push([b, c, d]);
        }
    }
    Mesh { vertices, faces, ..Mesh::default() }
}

/// VSD, MSSD and MSPD of 20 estimates within 4° and 8 mm of a GT pose at 700 mm in a 640 × 480 image.
fn bop19(rng: &mut ChaCha8Rng) {
    let mesh = ellipsoid();
    let prepared = PreparedMesh::new(&mesh).unwrap();
    let pts = mesh.points_f64();
    let k = Intrinsics { fx: 572.4114, fy: 573.57043, cx: 325.2611, cy: 242.04899 };
    let (w, h) = (640, 480);
    let gt = Pose {
        r: *Rotation3::new(Vector3::new(0.3, -0.5, 0.2)).matrix(),
        t: Vector3::new(20.0, -10.0, 700.0),
    };
    let target = RenderTarget { width: w, height: h, k };
    let test = render_depth(&[(&prepared, gt, 1)], &target).depth;
    let test = DepthMap::from_raw(w as u32, h as u32, test).unwrap();
    let rot = Normal::new(0.0, 4f64.to_radians()).unwrap();
    let trans = Normal::new(0.0, 8.0).unwrap();
    let estimates: Vec<Pose> = (0..20)
        .map(|_| {
            let wv = Vector3::from_fn(|_, _| rot.sample(rng));
            let d = Vector3::from_fn(|_, _| trans.sample(rng));
            Pose { r: *Rotation3::new(wv).matrix() * gt.r, t: gt.t + d }
        })
        .collect();
    let gt_depth = ModelDepth::render(&prepared, &gt, &k, w, h);
    println!(
        "BOP19 errors of one estimate (5,000 vertices, 9,800 triangles, 640 × 480, the object {} px)",
        gt_depth.covered()
    );
    let windowed = common::measure("depth renders of 20 estimates, projection's window", 5, || {
        for e in &estimates {
            std::hint::black_box(ModelDepth::render(&prepared, e, &k, w, h));
        }
    });
    let full = common::measure("depth renders of 20 estimates, full frame", 5, || {
        for e in &estimates {
            std::hint::black_box(render_depth(&[(&prepared, *e, 1)], &target));
        }
    });
    println!("  window speed-up {:.1}×", full.median_ms / windowed.median_ms);
    let mut mean_vsd = 0.0;
    let whole = common::measure("VSD of 20 estimates (render + 10 τ)", 5, || {
        mean_vsd = 0.0;
        for e in &estimates {
            let est = ModelDepth::render(&prepared, e, &k, w, h);
            mean_vsd += vsd(&test, &k, &est, &gt_depth, 15.0, &vsd_taus(), 144.0)[3] / 20.0;
        }
    });
    println!("  {:.2} ms an estimate; mean VSD at τ = 0.2: {mean_vsd:.3}", whole.median_ms / 20.0);
    let identity = [Pose::identity()];
    let info: ModelInfo = ModelInfo {
        diameter: 120.0,
        min_x: -60.0,
        min_y: -40.0,
        min_z: -30.0,
        size_x: 120.0,
        size_y: 80.0,
        size_z: 60.0,
        symmetries_discrete: vec![[
            1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ]],
        symmetries_continuous: vec![serde_json::from_value(
            serde_json::json!({"axis": [1, 0, 0], "offset": [0, 0, 0]}),
        )
        .unwrap()],
    };
    let symmetric = symmetry_transforms(&info, dprost::metrics::BOP19_SYMMETRY_STEPS);
    for (name, transforms) in [("1 transformation", &identity[..]), ("630 transformations", &symmetric[..])] {
        let m = common::measure(&format!("MSSD + MSPD of 20 estimates, {name}"), 3, || {
            for e in &estimates {
                std::hint::black_box(mssd(&pts, e, &gt, transforms) + mspd(&pts, e, &gt, &k, transforms));
            }
        });
        println!("  {:.3} ms an estimate", m.median_ms / 20.0);
    }
}
