//! Rasteriser speed: full 640×480 frames with three objects (parallel and on one thread) and 128×128
//! crops of a ~10k-triangle model on one thread, as used inside training (mesh projector).

mod common;

#[global_allocator]
static ALLOC: common::CountingAlloc = common::CountingAlloc;

use dprost::geometry::{Intrinsics, Pose};
use dprost::render::{render, render_depth, Light, PreparedMesh, RenderTarget};
use dprost::synth::objects::ObjectSet;
use dprost::synth::LM_INTRINSICS;
use nalgebra::{Rotation3, Vector3};

fn pose(rx: f64, ry: f64, rz: f64, t: [f64; 3]) -> Pose {
    Pose { r: *Rotation3::from_euler_angles(rx, ry, rz).matrix(), t: Vector3::from(t) }
}

fn main() {
    let set = ObjectSet::builtin();
    let meshes: Vec<PreparedMesh> =
        [1, 2, 4].iter().map(|id| PreparedMesh::new(&set.meshes[id]).expect("mesh")).collect();
    let tris: usize = meshes.iter().map(PreparedMesh::triangle_count).sum();
    let light = Light::default();
    let frame = RenderTarget { width: 640, height: 480, k: LM_INTRINSICS };
    let scene = [
        (&meshes[0], pose(0.3, 0.2, 0.1, [-120.0, 20.0, 700.0]), 1),
        (&meshes[1], pose(1.0, -0.4, 0.6, [60.0, -40.0, 800.0]), 2),
        (&meshes[2], pose(-0.7, 0.5, 0.0, [140.0, 90.0, 650.0]), 3),
    ];
    println!("640x480 frame, 3 objects ({tris} triangles), {} rayon threads", rayon::current_num_threads());
    let par = common::measure("frame 640x480 shaded, all threads", 30, || {
        std::hint::black_box(render(&scene, &frame, &light));
    });
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let single = one.install(|| {
        common::measure("frame 640x480 shaded, 1 thread", 30, || {
            std::hint::black_box(render(&scene, &frame, &light));
        })
    });
    println!(
        "  -> {:.1} images/s (all threads), {:.1} images/s (1 thread), speed-up {:.2}x",
        1e3 / par.median_ms,
        1e3 / single.median_ms,
        single.median_ms / par.median_ms
    );

    let cyl = &meshes[2];
    let r = set.meshes[&4].radius();
    let z = 700.0;
    let side = 1.1 * 2.0 * r * LM_INTRINSICS.fx / z;
    let s = 128.0 / side;
    let k_crop = Intrinsics { fx: s * LM_INTRINSICS.fx, fy: s * LM_INTRINSICS.fy, cx: 64.0, cy: 64.0 };
    let crop = RenderTarget { width: 128, height: 128, k: k_crop };
    let inst = [(cyl, pose(0.8, 0.3, -0.4, [0.0, 0.0, z]), 1)];
    println!("128x128 crop of a {}-triangle model, 1 thread", cyl.triangle_count());
    let shaded = one.install(|| {
        common::measure("crop 128x128 shaded", 200, || {
            std::hint::black_box(render(&inst, &crop, &light));
        })
    });
    let depth = one.install(|| {
        common::measure("crop 128x128 depth + ids only", 200, || {
            std::hint::black_box(render_depth(&inst, &crop));
        })
    });
    println!(
        "  -> {:.3} ms per shaded crop, {:.3} ms depth-only ({:.2}x of shaded)",
        shaded.median_ms,
        depth.median_ms,
        depth.median_ms / shaded.median_ms
    );
}
