//! Space carving against analytic and mesh ground truth, reference-view selection, the reference file.

use crate::support;

use dprost::bop::format::{GtInfo, SceneCamera, SceneGt, SceneGtInfo};
use dprost::geometry::crop::{crop_intrinsics, square_box};
use dprost::geometry::{BBox, Intrinsics, Pose};
use dprost::mesh::read_ply;
use dprost::reference::{
    carve, carve_silhouettes, geodesic_distance, select, voxel_center, Candidate, Interp, NRefSetting,
    Silhouette, View, Volume,
};
use dprost::reference::{reference_path, ReferenceFeature, ReferenceView};
use dprost::util::fs::read_json;
use nalgebra::{Matrix3, Vector3};

// ---------- geometry helpers ----------

/// A camera at `eye` (object frame, mm) looking at the origin, as a model-to-camera pose.
fn look_at(eye: Vector3<f64>) -> Pose {
    let f = (-eye).normalize();
    let a = if f.z.abs() < 0.9 { Vector3::z() } else { Vector3::x() };
    let x = a.cross(&f).normalize();
    let y = f.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), f.transpose()]);
    Pose { r, t: -(r * eye) }
}

/// `n` directions spread over the sphere (Fibonacci lattice).
fn fibonacci(n: usize) -> Vec<Vector3<f64>> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let rho = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            Vector3::new(rho * phi.cos(), rho * phi.sin(), z)
        })
        .collect()
}

const FULL_K: Intrinsics = Intrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0 };

/// The camera ray through continuous pixel (u, v), in the object frame: origin and direction.
fn object_ray(k: &Intrinsics, pose: &Pose, u: f64, v: f64) -> (Vector3<f64>, Vector3<f64>) {
    let d = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
    let rt = pose.r.transpose();
    (-(rt * pose.t), rt * d)
}

fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    inter as f64 / union as f64
}

fn voxel_centers(s: usize) -> impl Iterator<Item = (usize, Vector3<f64>)> {
    (0..s * s * s).map(move |idx| {
        let (x, y, z) = (idx % s, (idx / s) % s, idx / (s * s));
        (idx, Vector3::new(voxel_center(x, s), voxel_center(y, s), voxel_center(z, s)))
    })
}

// ---------- the analytic ellipsoid ----------

/// An axis-aligned ellipsoid with semi-axes `axes` (mm) about the model origin.
struct Ellipsoid {
    axes: Vector3<f64>,
}

impl Ellipsoid {
    /// The smallest ray parameter at which the ray meets the ellipsoid, if any.
    fn hit(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
        let (os, ds) = (o.component_div(&self.axes), d.component_div(&self.axes));
        let (a, b, c) = (ds.dot(&ds), 2.0 * os.dot(&ds), os.dot(&os) - 1.0);
        let disc = b * b - 4.0 * a * c;
        (disc >= 0.0).then(|| (-b - disc.sqrt()) / (2.0 * a)).filter(|&t| t > 0.0)
    }

    /// Whether the point `p` (mm) lies inside the ellipsoid shrunk by `margin` mm on each semi-axis.
    fn contains(&self, p: &Vector3<f64>, margin: f64) -> bool {
        p.component_div(&self.axes.add_scalar(-margin)).norm_squared() <= 1.0
    }

    /// The silhouette box in an image with intrinsics `k`, from densely sampled surface points.
    fn bbox(&self, k: &Intrinsics, pose: &Pose) -> BBox {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for i in 0..200 {
            for j in 0..400 {
                let (th, ph) =
                    (std::f64::consts::PI * i as f64 / 199.0, std::f64::consts::TAU * j as f64 / 400.0);
                let p = Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
                    .component_mul(&self.axes);
                let q = k.project(&pose.apply(&p));
                (x0, y0, x1, y1) = (x0.min(q.x), y0.min(q.y), x1.max(q.x), y1.max(q.y));
            }
        }
        BBox { x: x0, y: y0, w: x1 - x0, h: y1 - y0 }
    }
}

const BACKGROUND: [f32; 3] = [0.1, 0.2, 0.9];
const RED: [f32; 3] = [0.9, 0.1, 0.1];
const GREEN: [f32; 3] = [0.1, 0.8, 0.2];

/// The surface colour: red where model x > 0, green where x ≤ 0.
fn surface_colour(p: &Vector3<f64>) -> [f32; 3] {
    if p.x > 0.0 {
        RED
    } else {
        GREEN
    }
}

/// A zoomed `size`² view of the ellipsoid from `eye`, with the analytic mask and colour at pixel centres.
fn ellipsoid_view(e: &Ellipsoid, eye: Vector3<f64>, size: usize) -> View {
    let pose = look_at(eye);
    let k = crop_intrinsics(&FULL_K, &square_box(&e.bbox(&FULL_K, &pose), 1.1), size);
    let plane = size * size;
    let (mut rgb, mut mask) = (vec![0.0; 3 * plane], vec![0.0; plane]);
    for v in 0..size {
        for u in 0..size {
            let (o, d) = object_ray(&k, &pose, u as f64 + 0.5, v as f64 + 0.5);
            let colour = match e.hit(&o, &d) {
                Some(t) => {
                    mask[v * size + u] = 1.0;
                    surface_colour(&(o + t * d))
                }
                None => BACKGROUND,
            };
            for c in 0..3 {
                rgb[c * plane + v * size + u] = colour[c];
            }
        }
    }
    View { rgb, mask, width: size, height: size, k, pose }
}

const RADIUS: f64 = 50.0;

fn ellipsoid() -> Ellipsoid {
    Ellipsoid { axes: Vector3::new(42.0, 31.0, 23.0) }
}

/// Whether the voxel centre `x` (radius units) lies in the visual hull as sampled: in every view, the pixel
/// that contains its projection has a pixel-centre ray that hits the ellipsoid.
fn in_sampled_hull(e: &Ellipsoid, views: &[View], x: &Vector3<f64>) -> bool {
    views.iter().all(|view| {
        let q = view.pose.apply(&(x * RADIUS));
        if q.z <= 0.0 {
            return false;
        }
        let p = view.k.project(&q);
        if p.x < 0.0 || p.y < 0.0 || p.x >= view.width as f64 || p.y >= view.height as f64 {
            return false;
        }
        let (o, d) = object_ray(&view.k, &view.pose, p.x.floor() + 0.5, p.y.floor() + 0.5);
        e.hit(&o, &d).is_some()
    })
}

/// A view of the ellipsoid with an analytic silhouette: the mask and colour at any continuous pixel
/// coordinates come from the ray through them, with no pixel grid at all.
struct AnalyticView<'a> {
    e: &'a Ellipsoid,
    k: Intrinsics,
    pose: Pose,
}

impl Silhouette for AnalyticView<'_> {
    fn intrinsics(&self) -> Intrinsics {
        self.k
    }

    fn pose(&self) -> Pose {
        self.pose
    }

    fn sample(&self, u: f64, v: f64) -> [f32; 4] {
        let (o, d) = object_ray(&self.k, &self.pose, u, v);
        match self.e.hit(&o, &d) {
            Some(t) => {
                let c = surface_colour(&(o + t * d));
                [1.0, c[0], c[1], c[2]]
            }
            None => [0.0; 4],
        }
    }
}

/// The analytic visual hull, computed in 3-D without projecting: `x` (radius units) is in it when, for every
/// camera, the line from the camera centre through `x` meets the ellipsoid.
fn in_analytic_hull(e: &Ellipsoid, views: &[AnalyticView], x: &Vector3<f64>) -> bool {
    views.iter().all(|view| {
        let centre = -(view.pose.r.transpose() * view.pose.t);
        e.hit(&centre, &(x * RADIUS - centre)).is_some()
    })
}

#[test]
fn analytic_silhouettes_carve_to_the_analytic_visual_hull() {
    let (e, s) = (ellipsoid(), 32);
    let views: Vec<AnalyticView> = fibonacci(16)
        .into_iter()
        .map(|d| {
            let raster = ellipsoid_view(&e, d * 400.0, 64);
            AnalyticView { e: &e, k: raster.k, pose: raster.pose }
        })
        .collect();
    let vol = carve_silhouettes(&views, RADIUS, s).expect("carve");
    let carved: Vec<bool> = vol.mask.iter().map(|&m| m > 0.5).collect();
    let (mut inside, mut lost, mut hull_mismatch) = (vec![false; s * s * s], 0, 0);
    for (idx, x) in voxel_centers(s) {
        inside[idx] = e.contains(&(x * RADIUS), 0.0);
        lost += usize::from(inside[idx] && !carved[idx]);
        hull_mismatch += usize::from(carved[idx] != in_analytic_hull(&e, &views, &x));
    }
    let iou16 = iou(&carved, &inside);
    let n_inside = inside.iter().filter(|&&i| i).count();
    println!("analytic ellipsoid S={s}, 16 views: IoU {iou16:.4}, {lost} of {n_inside} inside voxels lost");
    assert!(n_inside > 1000, "the ellipsoid covers {n_inside} voxels");
    assert_eq!(lost, 0, "voxels inside the ellipsoid were carved away");
    assert_eq!(hull_mismatch, 0, "carved mask differs from the analytic visual hull");
    assert!(iou16 >= 0.9, "IoU {iou16} < 0.9 at 16 views");
    let vol4 = carve_silhouettes(&views[..4], RADIUS, s).expect("carve");
    let iou4 = iou(&vol4.mask.iter().map(|&m| m > 0.5).collect::<Vec<_>>(), &inside);
    println!("analytic ellipsoid S={s}, 4 views: IoU {iou4:.4}");
    assert!(iou4 < iou16, "IoU with 4 views {iou4} should be below 16 views {iou16}");
}

#[test]
fn ellipsoid_carves_to_its_visual_hull() {
    let (e, s) = (ellipsoid(), 32);
    let views: Vec<View> = fibonacci(16).into_iter().map(|d| ellipsoid_view(&e, d * 400.0, 64)).collect();
    let vol = carve(&views, RADIUS, s, Interp::Nearest).expect("carve");
    assert!(vol.mask.iter().all(|&m| m == 0.0 || m == 1.0), "binary masks carve to a binary volume");
    let carved: Vec<bool> = vol.mask.iter().map(|&m| m > 0.5).collect();
    let (mut inside, mut deep_lost, mut hull_mismatch, mut lost) = (vec![false; s * s * s], 0, 0, 0);
    for (idx, x) in voxel_centers(s) {
        let p = x * RADIUS;
        inside[idx] = e.contains(&p, 0.0);
        if carved[idx] != in_sampled_hull(&e, &views, &x) {
            hull_mismatch += 1;
        }
        if inside[idx] && !carved[idx] {
            lost += 1;
            // A crop pixel is about 1.4 mm here; a centre 2 mm inside can only be lost by a sampling bug.
            if e.contains(&p, 2.0) {
                deep_lost += 1;
            }
        }
    }
    let iou16 = iou(&carved, &inside);
    let n_inside = inside.iter().filter(|&&i| i).count();
    println!("ellipsoid S={s}, 16 views: IoU {iou16:.4}, {lost} of {n_inside} inside voxels lost at the rim");
    assert_eq!(hull_mismatch, 0, "carved mask differs from the sampled visual hull");
    assert_eq!(deep_lost, 0, "voxels 2 mm inside the ellipsoid were carved away");
    // The rest lie within a pixel of a silhouette rim, where the pixel-centre mask misses them.
    assert!(lost * 30 <= n_inside, "{lost} of {n_inside} inside voxels lost");
    assert!(iou16 >= 0.9, "IoU {iou16} < 0.9 at 16 views");
    // Fewer views, looser hull.
    let vol4 = carve(&views[..4], RADIUS, s, Interp::Nearest).expect("carve");
    let iou4 = iou(&vol4.mask.iter().map(|&m| m > 0.5).collect::<Vec<_>>(), &inside);
    println!("ellipsoid S={s}, 4 views: IoU {iou4:.4}");
    assert!(iou4 < iou16, "IoU with 4 views {iou4} should be below 16 views {iou16}");
}

#[test]
fn surface_voxels_take_the_surface_colour() {
    // Cameras on a circle in the model y–z plane: every ray from them keeps the sign of model x, so a voxel
    // with x clearly away from 0 sees the colour of its own half in every view.
    let (e, s) = (ellipsoid(), 32);
    let views: Vec<View> = (0..16)
        .map(|i| {
            let a = std::f64::consts::TAU * (i as f64 + 0.25) / 16.0;
            ellipsoid_view(&e, Vector3::new(0.0, a.cos(), a.sin()) * 400.0, 64)
        })
        .collect();
    let vol = carve(&views, RADIUS, s, Interp::Nearest).expect("carve");
    let n = s * s * s;
    let kept = |x: usize, y: usize, z: usize| vol.mask[(z * s + y) * s + x] > 0.5;
    let mut checked = 0;
    for (idx, c) in voxel_centers(s) {
        let (x, y, z) = (idx % s, (idx / s) % s, idx / (s * s));
        if !kept(x, y, z) {
            continue;
        }
        let surface = [x, y, z].iter().any(|&i| i == 0 || i == s - 1)
            || !kept(x - 1, y, z)
            || !kept(x + 1, y, z)
            || !kept(x, y - 1, z)
            || !kept(x, y + 1, z)
            || !kept(x, y, z - 1)
            || !kept(x, y, z + 1);
        if !surface || (c.x * RADIUS).abs() < 3.0 {
            continue;
        }
        let want = surface_colour(&c);
        let got = [vol.rgb[idx], vol.rgb[n + idx], vol.rgb[2 * n + idx]];
        for ch in 0..3 {
            assert!(
                (got[ch] - want[ch]).abs() < 1e-5,
                "voxel {idx} at {c:?}: colour {got:?}, surface {want:?}"
            );
        }
        checked += 1;
    }
    assert!(checked > 500, "only {checked} surface voxels checked");
}

#[test]
fn bilinear_keeps_the_interior_and_the_hull() {
    let (e, s) = (ellipsoid(), 24);
    let views: Vec<View> = fibonacci(16).into_iter().map(|d| ellipsoid_view(&e, d * 400.0, 64)).collect();
    let vol = carve(&views, RADIUS, s, Interp::Bilinear).expect("carve");
    let mut inside = vec![false; s * s * s];
    for (idx, x) in voxel_centers(s) {
        inside[idx] = e.contains(&(x * RADIUS), 0.0);
        if e.contains(&(x * RADIUS), 3.0) {
            assert!(vol.mask[idx] > 1.0 - 1e-5, "deep voxel {idx} not fully kept: {}", vol.mask[idx]);
        }
    }
    assert!(vol.mask.iter().all(|&m| (0.0..=1.0).contains(&m)));
    let carved: Vec<bool> = vol.mask.iter().map(|&m| m >= 0.5).collect();
    assert!(iou(&carved, &inside) >= 0.9);
}

#[test]
fn carving_rejects_bad_views() {
    let e = ellipsoid();
    let mut view = ellipsoid_view(&e, Vector3::new(0.0, 0.0, 400.0), 16);
    assert!(carve(&[], RADIUS, 8, Interp::Nearest).is_err());
    assert!(carve(std::slice::from_ref(&view), 0.0, 8, Interp::Nearest).is_err());
    assert!(carve(std::slice::from_ref(&view), RADIUS, 0, Interp::Nearest).is_err());
    view.mask.pop();
    let err = support::error_of(carve(&[view], RADIUS, 8, Interp::Nearest).unwrap_err(), "data");
    assert!(err.contains("view 0") && err.contains("255"), "{err}");
    assert!("cubic".parse::<Interp>().is_err());
    assert_eq!("bilinear".parse::<Interp>().expect("parse"), Interp::Bilinear);
}

#[test]
fn voxels_behind_the_camera_are_carved() {
    // One camera inside the canvas, looking along +z: everything with z below it is behind and carved.
    let size = 16;
    let view = View {
        rgb: vec![1.0; 3 * size * size],
        mask: vec![1.0; size * size],
        width: size,
        height: size,
        k: Intrinsics { fx: 1.0, fy: 1.0, cx: 8.0, cy: 8.0 },
        pose: Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 0.0) },
    };
    let s = 8;
    let vol = carve(&[view], RADIUS, s, Interp::Nearest).expect("carve");
    for z in 0..s {
        let kept = vol.mask[z * s * s + (s / 2) * s + s / 2] > 0.5;
        assert_eq!(kept, voxel_center(z, s) > 0.0, "slice {z}");
    }
}

// ---------- the duck of bop_tiny ----------

/// The fixture's true occupancy at 64³, reordered from the file's [x][y][z] to our [z][y][x].
fn duck_occupancy() -> Vec<bool> {
    let bytes = std::fs::read(support::fixture("bop_tiny").join("duck_occ_64.npy")).expect("npy");
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + header_len]).expect("header");
    assert!(
        header.contains("'|b1'")
            && header.contains("(64, 64, 64)")
            && header.contains("'fortran_order': False")
    );
    let data = &bytes[10 + header_len..];
    assert_eq!(data.len(), 64 * 64 * 64);
    let mut occ = vec![false; data.len()];
    for x in 0..64 {
        for y in 0..64 {
            for z in 0..64 {
                occ[(z * 64 + y) * 64 + x] = data[(x * 64 + y) * 64 + z] != 0;
            }
        }
    }
    occ
}

struct DuckScene {
    gt: SceneGt,
    info: SceneGtInfo,
    camera: SceneCamera,
}

fn duck_scene() -> DuckScene {
    let dir = support::fixture("bop_tiny").join("train/000001");
    DuckScene {
        gt: read_json(&dir.join("scene_gt.json")).expect("scene_gt"),
        info: read_json(&dir.join("scene_gt_info.json")).expect("scene_gt_info"),
        camera: read_json(&dir.join("scene_camera.json")).expect("scene_camera"),
    }
}

fn duck_radius() -> f64 {
    read_ply(&support::fixture("bop_tiny").join("models/obj_000001.ply")).expect("ply").radius()
}

fn duck_candidates(scene: &DuckScene) -> Vec<Candidate> {
    scene
        .gt
        .iter()
        .map(|(&im_id, inst)| {
            let info: &GtInfo = &scene.info[&im_id][0];
            Candidate {
                scene_id: 1,
                im_id,
                gt_id: 0,
                rotation: Pose::from_bop(&inst[0].cam_R_m2c, &inst[0].cam_t_m2c).r,
                px_count_visib: info.px_count_visib,
                visib_fract: info.visib_fract,
            }
        })
        .collect()
}

/// The duck's view in image `im_id`, zoomed like a training crop (GT bbox_obj, no noise).
fn duck_view(scene: &DuckScene, im_id: u32, size: usize) -> View {
    let dir = support::fixture("bop_tiny").join("train/000001");
    let rgb = image::open(dir.join(format!("rgb/{im_id:06}.png"))).expect("rgb").to_rgb8();
    let mask = image::open(dir.join(format!("mask/{im_id:06}_000000.png"))).expect("mask").to_luma8();
    let inst = &scene.gt[&im_id][0];
    let bbox = BBox::from_xywh(scene.info[&im_id][0].bbox_obj);
    let k = Intrinsics::from_row_major(&scene.camera[&im_id].cam_K);
    View::zoomed(&rgb, &mask, &bbox, &k, Pose::from_bop(&inst.cam_R_m2c, &inst.cam_t_m2c), size)
}

/// Kept fraction of the occupied voxels and IoU with the occupancy.
fn score(vol: &Volume, occ: &[bool]) -> (f64, f64) {
    let carved: Vec<bool> = vol.mask.iter().map(|&m| m >= 0.5).collect();
    let occupied = occ.iter().filter(|&&o| o).count();
    let kept = occ.iter().zip(&carved).filter(|(o, c)| **o && **c).count();
    (kept as f64 / occupied as f64, iou(&carved, occ))
}

#[test]
fn duck_from_fixture_views_keeps_the_object_and_tightens_with_views() {
    let (scene, occ, radius) = (duck_scene(), duck_occupancy(), duck_radius());
    assert!((radius - 69.206112).abs() < 1e-4);
    let cands = duck_candidates(&scene);
    let mut last_iou = 0.0;
    for n in [4, 8, 12] {
        let chosen = select(&cands, n, 0.95, "duck", &NRefSetting::default()).expect("select");
        let views: Vec<View> = chosen.iter().map(|&i| duck_view(&scene, cands[i].im_id, 128)).collect();
        let vol = carve(&views, radius, 64, Interp::Nearest).expect("carve");
        let (kept, iou) = score(&vol, &occ);
        println!("duck, fixture views: {n:>2} views  kept {:.4}  IoU {iou:.4}", kept);
        assert!(kept >= 0.99, "{n} views keep only {kept} of the occupied voxels");
        assert!(iou > last_iou, "IoU {iou} with {n} views does not grow (was {last_iou})");
        last_iou = iou;
    }
}

/// A pixel-centre silhouette of the duck mesh: pixel (u, v) is set when its centre lies in a projected
/// triangle (all vertices in front of the camera here).
fn silhouette(
    vertices: &[Vector3<f64>],
    faces: &[[u32; 3]],
    k: &Intrinsics,
    pose: &Pose,
    size: usize,
) -> Vec<f32> {
    let proj: Vec<(f64, f64)> =
        vertices.iter().map(|v| k.project(&pose.apply(v))).map(|p| (p.x, p.y)).collect();
    let mut mask = vec![0.0f32; size * size];
    for f in faces {
        let [a, b, c] = f.map(|i| proj[i as usize]);
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area == 0.0 {
            continue;
        }
        let lo = |x: f64| (x - 0.5).ceil().max(0.0) as usize;
        let hi = |x: f64| ((x - 0.5).floor() + 1.0).clamp(0.0, size as f64) as usize;
        let (u0, u1) = (lo(a.0.min(b.0).min(c.0)), hi(a.0.max(b.0).max(c.0)));
        let (v0, v1) = (lo(a.1.min(b.1).min(c.1)), hi(a.1.max(b.1).max(c.1)));
        for v in v0..v1 {
            for u in u0..u1 {
                let p = (u as f64 + 0.5, v as f64 + 0.5);
                let edge = |p0: (f64, f64), p1: (f64, f64)| {
                    (p1.0 - p0.0) * (p.1 - p0.1) - (p1.1 - p0.1) * (p.0 - p0.0)
                };
                let (e0, e1, e2) = (edge(a, b), edge(b, c), edge(c, a));
                if (e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0) || (e0 <= 0.0 && e1 <= 0.0 && e2 <= 0.0) {
                    mask[v * size + u] = 1.0;
                }
            }
        }
    }
    mask
}

#[test]
fn duck_from_synthetic_silhouettes_tightens_from_4_to_8_to_16_views() {
    let (scene, occ) = (duck_scene(), duck_occupancy());
    let mesh = read_ply(&support::fixture("bop_tiny").join("models/obj_000001.ply")).expect("ply");
    let radius = mesh.radius();
    let vertices = mesh.points_f64();
    let size = 128;
    // The silhouette renderer reproduces the fixture's masks at full resolution (up to edge pixels).
    let dir = support::fixture("bop_tiny").join("train/000001");
    let fixture_mask = image::open(dir.join("mask/000003_000000.png")).expect("mask").to_luma8();
    let inst = &scene.gt[&3][0];
    let k = Intrinsics::from_row_major(&scene.camera[&3].cam_K);
    let full = silhouette(&vertices, &mesh.faces, &k, &Pose::from_bop(&inst.cam_R_m2c, &inst.cam_t_m2c), 640);
    let differ = (0..480 * 640).filter(|&i| (fixture_mask.as_raw()[i] > 127) != (full[i] > 0.5)).count();
    assert!(differ <= 5, "silhouette differs from the fixture mask on {differ} pixels");

    let poses: Vec<Pose> = fibonacci(16).into_iter().map(|d| look_at(d * 600.0)).collect();
    let cands: Vec<Candidate> = poses
        .iter()
        .enumerate()
        .map(|(i, p)| Candidate {
            scene_id: 0,
            im_id: i as u32,
            gt_id: 0,
            rotation: p.r,
            px_count_visib: 1000,
            visib_fract: 1.0,
        })
        .collect();
    let views: Vec<View> = poses
        .iter()
        .map(|pose| {
            let coarse = silhouette(&vertices, &mesh.faces, &FULL_K, pose, 640);
            let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, 0.0f64, 0.0f64);
            for (i, &m) in coarse.iter().enumerate().filter(|(i, _)| *i < 640 * 480) {
                if m > 0.0 {
                    let (u, v) = ((i % 640) as f64, (i / 640) as f64);
                    (x0, y0, x1, y1) = (x0.min(u), y0.min(v), x1.max(u), y1.max(v));
                }
            }
            assert!(x1 < 640.0 && y1 < 480.0, "the duck leaves the image");
            let sq = square_box(&BBox { x: x0, y: y0, w: x1 - x0, h: y1 - y0 }, 1.1);
            let k = crop_intrinsics(&FULL_K, &sq, size);
            View {
                rgb: vec![0.5; 3 * size * size],
                mask: silhouette(&vertices, &mesh.faces, &k, pose, size),
                width: size,
                height: size,
                k,
                pose: *pose,
            }
        })
        .collect();
    let mut last_iou = 0.0;
    for n in [4, 8, 16] {
        let chosen = select(&cands, n, 0.95, "duck", &NRefSetting::default()).expect("select");
        let subset: Vec<View> = chosen.iter().map(|&i| views[i].clone()).collect();
        let vol = carve(&subset, radius, 64, Interp::Nearest).expect("carve");
        let (kept, iou) = score(&vol, &occ);
        println!("duck, synthetic silhouettes: {n:>2} views  kept {kept:.4}  IoU {iou:.4}");
        assert!(kept >= 0.99, "{n} views keep only {kept} of the occupied voxels");
        assert!(iou > last_iou, "IoU {iou} with {n} views does not grow (was {last_iou})");
        last_iou = iou;
    }
}

// ---------- selection ----------

fn rot_z(deg: f64) -> Matrix3<f64> {
    *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), deg.to_radians()).matrix()
}

fn cand(im_id: u32, deg: f64, px: u64, visib: f64) -> Candidate {
    Candidate { scene_id: 1, im_id, gt_id: 0, rotation: rot_z(deg), px_count_visib: px, visib_fract: visib }
}

#[test]
fn selection_takes_largest_mask_then_farthest_rotations() {
    let cands = vec![
        cand(0, 0.0, 500, 1.0),
        cand(1, 10.0, 900, 1.0),
        cand(2, 100.0, 400, 0.99),
        cand(3, 190.0, 950, 0.90), // largest mask, but not visible enough
        cand(4, 180.0, 300, 0.96),
        cand(5, 20.0, 600, 1.0),
    ];
    let chosen = select(&cands, 3, 0.95, "test", &NRefSetting::default()).expect("select");
    // First the largest eligible mask (im 1 at 10°), then the farthest (im 4 at 180°, 170° away), then the
    // one farthest from both (im 2 at 100°: 90° and 80°; im 0 is 10° from im 1).
    assert_eq!(chosen, vec![1, 4, 2]);
    // Any input order gives the same views.
    let mut shuffled = cands.clone();
    shuffled.reverse();
    let ids: Vec<u32> = select(&shuffled, 3, 0.95, "test", &NRefSetting::default())
        .expect("select")
        .iter()
        .map(|&i| shuffled[i].im_id)
        .collect();
    assert_eq!(ids, vec![1, 4, 2]);
    assert!((geodesic_distance(&rot_z(10.0), &rot_z(100.0)) - 90f64.to_radians()).abs() < 1e-9);
}

#[test]
fn selection_errors_are_clear() {
    let poor = vec![cand(0, 0.0, 500, 0.5), cand(1, 10.0, 900, 0.95)];
    let err = support::error_of(
        select(&poor, 1, 0.95, "object 7 in split train", &NRefSetting::default()).unwrap_err(),
        "data",
    );
    assert!(
        err.contains("object 7") && err.contains("no reference candidate") && err.contains("0.9500"),
        "{err}"
    );
    let err =
        support::error_of(select(&[], 1, 0.95, "object 7", &NRefSetting::default()).unwrap_err(), "data");
    assert!(err.contains("no instances"), "{err}");
    let few = vec![cand(0, 0.0, 500, 1.0), cand(1, 90.0, 900, 1.0)];
    let err =
        support::error_of(select(&few, 8, 0.95, "object 7", &NRefSetting::default()).unwrap_err(), "data");
    assert!(
        err.ends_with("fewer than the 8 reference views asked for; ask for at most 2 (--n-ref)"),
        "{err}"
    );
    assert!(select(&few, 0, 0.95, "object 7", &NRefSetting::default()).is_err());
}

#[test]
fn too_few_views_are_advised_as_the_caller_names_n_ref() {
    let few = vec![cand(0, 0.0, 500, 1.0), cand(1, 90.0, 900, 1.0)];
    let said = |setting: NRefSetting| {
        support::error_of(select(&few, 8, 0.95, "object 7", &setting).unwrap_err(), "data")
    };
    let err = said(NRefSetting::Adjustable("data.n_ref".into()));
    assert!(err.ends_with("asked for; ask for at most 2 (data.n_ref)"), "{err}");
    let fixed =
        "the checkpoint was trained with N_ref = 8 (reference_loader.args.reference_N); give --split or \
                 --list images with more views of it";
    let err = said(NRefSetting::Fixed(fixed.into()));
    assert!(err.ends_with(&format!("fewer than the 8 reference views asked for: {fixed}")), "{err}");
    assert!(!err.contains("ask for at most") && !err.contains("--n-ref"), "{err}");
}

// ---------- the reference file ----------

fn small_feature() -> ReferenceFeature {
    let s = 4;
    ReferenceFeature {
        obj_id: 3,
        radius: 69.206112,
        size: s,
        rgb: (0..3 * s * s * s).map(|i| i as f32 / 200.0).collect(),
        mask: (0..s * s * s).map(|i| (i % 2) as f32).collect(),
        views: vec![ReferenceView {
            scene_id: 1,
            im_id: 7,
            gt_id: 0,
            rotation: [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
            translation: [1.5, -2.25, 700.125],
        }],
        compat: dprost::compat::Compat::Dprost,
    }
}

#[test]
fn reference_feature_round_trips() {
    let dir = tempfile::tempdir().expect("tempdir");
    let f = small_feature();
    let path = reference_path(dir.path(), f.obj_id);
    assert!(path.ends_with("obj_000003.safetensors"));
    f.save(&path).expect("save");
    let back = ReferenceFeature::load(&path).expect("load");
    assert_eq!(back, f);
    let (rgb, mask) = back.tensors(&candle_core::Device::Cpu).expect("tensors");
    assert_eq!(rgb.dims(), &[3, 4, 4, 4]);
    assert_eq!(mask.dims(), &[4, 4, 4]);
    let v: Vec<f32> = rgb.flatten_all().and_then(|t| t.to_vec1()).expect("values");
    assert_eq!(v, f.rgb);
}

#[test]
fn reference_loader_rejects_bad_files() {
    use safetensors::tensor::TensorView;
    use safetensors::Dtype;
    use std::collections::HashMap;
    let dir = tempfile::tempdir().expect("tempdir");
    let f = small_feature();
    let good = dir.path().join("good.safetensors");
    f.save(&good).expect("save");
    let bytes = std::fs::read(&good).expect("read");
    let write = |name: &str, b: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, b).expect("write");
        p
    };
    let err = |p: &std::path::Path| support::error_of(ReferenceFeature::load(p).unwrap_err(), "malformed");
    let truncated = write("truncated.safetensors", &bytes[..bytes.len() - 10]);
    assert!(err(&truncated).contains("truncated"), "{}", err(&truncated));
    assert!(err(&truncated).contains("truncated.safetensors"));
    // Re-encode with changed metadata or tensors.
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("deserialize");
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).expect("meta");
    let meta = header.metadata().clone().expect("metadata");
    let rebuild = |name: &str, meta: HashMap<String, String>, mask_shape: Vec<usize>| {
        let rgb = st.tensor("rgb").expect("rgb");
        let mask = st.tensor("mask").expect("mask");
        let tensors = [
            ("rgb", TensorView::new(Dtype::F32, rgb.shape().to_vec(), rgb.data()).expect("view")),
            ("mask", TensorView::new(Dtype::F32, mask_shape, mask.data()).expect("view")),
        ];
        write(name, &safetensors::serialize(tensors, Some(meta)).expect("serialize"))
    };
    let mut v2 = meta.clone();
    v2.insert("version".into(), "2".into());
    let p = rebuild("v2.safetensors", v2, vec![4, 4, 4]);
    assert!(err(&p).contains("version `2`"), "{}", err(&p));
    let p = rebuild("shape.safetensors", meta.clone(), vec![4, 16]);
    assert!(err(&p).contains("shape [4, 16]"), "{}", err(&p));
    let mut nosize = meta.clone();
    nosize.remove("size");
    let p = rebuild("nosize.safetensors", nosize, vec![4, 4, 4]);
    assert!(err(&p).contains("`size` missing"), "{}", err(&p));
    let mut other = meta.clone();
    other.insert("format".into(), "something-else".into());
    let p = rebuild("other.safetensors", other, vec![4, 4, 4]);
    assert!(err(&p).contains("expected `dprost-reference`"), "{}", err(&p));
    let p = write("garbage.safetensors", b"hello");
    assert!(err(&p).contains("garbage.safetensors"));
    assert!(ReferenceFeature::load(&dir.path().join("absent.safetensors")).is_err());
}

#[test]
fn saving_into_an_unwritable_folder_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("not_a_dir");
    std::fs::write(&file, b"x").expect("write");
    let err = support::error_of(small_feature().save(&reference_path(&file, 3)).unwrap_err(), "io");
    assert!(err.contains("not_a_dir"), "{err}");
}

// ---------- the preview ----------

#[test]
fn preview_shows_views_and_six_oriented_renders() {
    use dprost::reference::preview::preview;
    use dprost::util::fs::write_png;
    let (e, s) = (ellipsoid(), 32);
    let views: Vec<View> = (0..8)
        .map(|i| {
            let a = std::f64::consts::TAU * (i as f64 + 0.25) / 8.0;
            ellipsoid_view(&e, Vector3::new(0.0, a.cos(), a.sin()) * 400.0, 64)
        })
        .collect();
    let vol = carve(&views, RADIUS, s, Interp::Nearest).expect("carve");
    let feature = ReferenceFeature {
        obj_id: 1,
        radius: RADIUS,
        size: s,
        rgb: vol.rgb,
        mask: vol.mask,
        views: Vec::new(),
        compat: dprost::compat::Compat::Dprost,
    };
    let img = preview(&views, &feature);
    // 8 tiles of 128 px with 4 px gaps in the top row, the six renders below.
    assert_eq!(img.dimensions(), (8 * 132 + 4, 2 * 132 + 4));
    let px = |tile: u32, x: u32, y: u32| img.get_pixel(4 + tile * 132 + x, 136 + y).0;
    let to_u8 = |c: [f32; 3]| c.map(|v| (v * 255.0).round() as u8);
    // Seen from +x the red half faces the camera, from −x the green one; from ±y and ±z the centre column
    // is the x = 0 seam, so left and right of it show the two halves, mirrored between + and −.
    assert_eq!(px(0, 64, 64), to_u8(RED));
    assert_eq!(px(1, 64, 64), to_u8(GREEN));
    assert_eq!(px(2, 40, 64), to_u8(RED), "+y camera: model +x is image left");
    assert_eq!(px(3, 40, 64), to_u8(GREEN), "−y camera: model +x is image right");
    assert_eq!(px(4, 88, 64), to_u8(RED), "+z camera: model +x is image right");
    assert_eq!(px(5, 88, 64), to_u8(GREEN), "−z camera: model +x is image left");
    assert_eq!(px(0, 2, 2), [96, 96, 96], "background where no voxel is hit");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("preview.png");
    write_png(&path, &img).expect("write");
    assert_eq!(image::open(&path).expect("read").to_rgb8(), img);
}

// ---------- from a BOP dataset, and the command line ----------

fn small_opts(split: &str, n_ref: usize) -> dprost::reference::CarveOptions {
    dprost::reference::CarveOptions {
        split: split.into(),
        n_ref,
        size: 32,
        crop_size: 64,
        ..Default::default()
    }
}

#[test]
fn build_reference_on_bop_tiny() {
    use dprost::bop::Dataset;
    let dataset = Dataset::open(&support::fixture("bop_tiny")).expect("dataset");
    let carved = dprost::reference::build_reference(&dataset, 1, &small_opts("train", 8)).expect("carve");
    let f = &carved.feature;
    assert_eq!((f.obj_id, f.size, f.views.len(), carved.views.len()), (1, 32, 8, 8));
    assert!((f.radius - 69.206112).abs() < 1e-4);
    // The first view is the largest visible duck (image 8, 14045 px); the views are distinct images.
    assert_eq!((f.views[0].scene_id, f.views[0].im_id, f.views[0].gt_id), (1, 8, 0));
    let mut ims: Vec<u32> = f.views.iter().map(|v| v.im_id).collect();
    ims.sort_unstable();
    ims.dedup();
    assert_eq!(ims.len(), 8);
    // The feature keeps roughly the duck's share of the canvas (44,194 of 64³ = 16.9 %), a bit more.
    let kept = f.mask.iter().filter(|&&m| m >= 0.5).count() as f64 / f.mask.len() as f64;
    assert!((0.16..0.25).contains(&kept), "kept fraction {kept}");
}

#[test]
fn build_reference_reports_bad_candidates() {
    use dprost::bop::Dataset;
    let dataset = Dataset::open(&support::fixture("bop_tiny")).expect("dataset");
    // In the test split the block is always partly hidden (visib_fract ≤ 0.62).
    let err = support::error_of(
        dprost::reference::build_reference(&dataset, 2, &small_opts("test", 1)).unwrap_err(),
        "data",
    );
    assert!(err.contains("object 2 in split test") && err.contains("no reference candidate"), "{err}");
    // The duck is fully visible in the 4 test images: fewer than 8.
    let err = support::error_of(
        dprost::reference::build_reference(&dataset, 1, &small_opts("test", 8)).unwrap_err(),
        "data",
    );
    assert!(err.contains("only 4") && err.contains("--n-ref"), "{err}");
    let err = support::error_of(
        dprost::reference::build_reference(&dataset, 9, &small_opts("train", 1)).unwrap_err(),
        "data",
    );
    assert!(err.contains("object 9"), "{err}");
    let err = support::error_of(
        dprost::reference::build_reference(&dataset, 1, &small_opts("val", 1)).unwrap_err(),
        "data",
    );
    assert!(err.contains("val"), "{err}");
}

#[test]
fn cli_carves_and_rejects_an_unwritable_output() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("refs");
    let run = |out: &std::path::Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
            .args(["carve", "--dataset"])
            .arg(support::fixture("bop_tiny"))
            .args([
                "--all",
                "--n-ref",
                "4",
                "--size",
                "24",
                "--crop-size",
                "48",
                "--interp",
                "bilinear",
                "--out",
            ])
            .arg(out)
            .output()
            .expect("run dprost")
    };
    let done = run(&out);
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    for id in [1, 2] {
        let f = ReferenceFeature::load(&reference_path(&out, id)).expect("load");
        assert_eq!((f.obj_id, f.size, f.views.len()), (id, 24, 4));
        let preview = image::open(out.join(format!("obj_{id:06}_preview.png"))).expect("preview");
        assert_eq!((preview.width(), preview.height()), (6 * 132 + 4, 2 * 132 + 4));
    }
    let official = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["carve", "--dataset"])
        .arg(support::fixture("bop_tiny"))
        .args(["--all", "--compat", "official", "--interp", "nearest", "--out"])
        .arg(dir.path().join("official"))
        .output()
        .expect("run dprost");
    assert_eq!(official.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&official.stderr);
    assert!(stderr.contains("--interp: nearest: --compat official reads the views bilinear"), "{stderr}");
    assert!(!dir.path().join("official").exists(), "refused before anything is written");
    let blocker = dir.path().join("a_file");
    std::fs::write(&blocker, b"x").expect("write");
    let failed = run(&blocker.join("refs"));
    assert!(!failed.status.success());
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert!(stderr.contains("a_file") && stderr.contains("output folder"), "{stderr}");
}

#[test]
fn image_lists_restrict_the_reference_views() {
    use dprost::bop::{Dataset, ListFile};
    let dataset = Dataset::open(&support::fixture("bop_tiny")).expect("dataset");
    let dir = tempfile::tempdir().expect("tempdir");
    // Images 1, 3, 5 and 7 of scene 1: once as `SS/IIIIII` (1-based frames), once as plain 0-based ids.
    let framed = dir.path().join("framed.txt");
    std::fs::write(&framed, "1/000002\n1/000004\n\n1/000006\n1/000008\n").expect("write");
    let plain = dir.path().join("plain.txt");
    std::fs::write(&plain, "1\n3\n5\n7\n").expect("write");
    let whole = dprost::reference::build_reference(&dataset, 1, &small_opts("train", 4)).expect("carve");
    let whole_ims: Vec<u32> = whole.feature.views.iter().map(|v| v.im_id).collect();
    assert!(
        whole_ims.iter().any(|im| im % 2 == 0),
        "the whole split's views {whole_ims:?} include even images"
    );
    let lists = [
        ListFile { path: framed.clone(), scene: None },
        format!("1={}", plain.display()).parse::<ListFile>().expect("parse"),
    ];
    for list in lists {
        let opts = dprost::reference::CarveOptions { lists: vec![list.clone()], ..small_opts("train", 4) };
        let carved = dprost::reference::build_reference(&dataset, 1, &opts).expect("carve");
        let mut ims: Vec<u32> = carved.feature.views.iter().map(|v| v.im_id).collect();
        ims.sort_unstable();
        assert_eq!(ims, vec![1, 3, 5, 7], "{list:?}");
    }
    // Five views from four listed images: too few candidates, said with the list.
    let opts = dprost::reference::CarveOptions {
        lists: vec![ListFile { path: framed.clone(), scene: None }],
        ..small_opts("train", 5)
    };
    let err = support::error_of(dprost::reference::build_reference(&dataset, 1, &opts).unwrap_err(), "data");
    assert!(err.contains("in the --list images") && err.contains("only 4"), "{err}");
    // A listed frame the split lacks names the file and line.
    let bad = dir.path().join("bad.txt");
    std::fs::write(&bad, "1/000002\n1/000099\n").expect("write");
    let opts = dprost::reference::CarveOptions {
        lists: vec![ListFile { path: bad.clone(), scene: None }],
        ..small_opts("train", 1)
    };
    let err = support::error_of(dprost::reference::build_reference(&dataset, 1, &opts).unwrap_err(), "data");
    assert!(err.contains("bad.txt, line 2") && err.contains("scene 1 image 98"), "{err}");
    assert!(!err.contains("allow_missing_frames"), "carve has no such switch to suggest: {err}");
}

#[test]
fn an_unknown_object_is_one_problem_of_the_carve_pre_flight() {
    let dataset = dprost::bop::Dataset::open(&support::fixture("bop_tiny")).expect("open");
    let err = dprost::reference::plan_references(&dataset, &[1, 99], &small_opts("train", 1)).unwrap_err();
    let err = support::error_of(err, "data");
    assert_eq!(err.matches("object 99: not listed").count(), 1, "{err}");
}

#[test]
fn list_arguments_parse_with_and_without_a_scene() {
    use dprost::bop::ListFile;
    let parsed: ListFile = "splits/ape_train.txt".parse().expect("parse");
    assert_eq!(parsed, ListFile { path: "splits/ape_train.txt".into(), scene: None });
    let parsed: ListFile = "12=lists/a=b.txt".parse().expect("parse");
    assert_eq!(parsed, ListFile { path: "lists/a=b.txt".into(), scene: Some(12) });
    let parsed: ListFile = "x=y.txt".parse().expect("parse");
    assert_eq!(parsed, ListFile { path: "x=y.txt".into(), scene: None });
    let err = "".parse::<ListFile>().unwrap_err().to_string();
    assert!(err.contains("--list"), "{err}");
    let err = "99999999999=a.txt".parse::<ListFile>().unwrap_err().to_string();
    assert!(err.contains("--list") && err.contains("99999999999"), "{err}");
}

#[test]
fn cli_carves_from_an_image_list() {
    let dir = tempfile::tempdir().expect("tempdir");
    let list = dir.path().join("train.txt");
    std::fs::write(&list, "1/000002\n1/000004\n1/000006\n").expect("write");
    let out = dir.path().join("refs");
    let done = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["carve", "--dataset"])
        .arg(support::fixture("bop_tiny"))
        .args(["--obj-id", "1", "--n-ref", "3", "--size", "16", "--crop-size", "32", "--list"])
        .arg(&list)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run dprost");
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    let f = ReferenceFeature::load(&reference_path(&out, 1)).expect("load");
    let mut ims: Vec<u32> = f.views.iter().map(|v| v.im_id).collect();
    ims.sort_unstable();
    assert_eq!(ims, vec![1, 3, 5]);
    let missing = std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["carve", "--dataset"])
        .arg(support::fixture("bop_tiny"))
        .args(["--obj-id", "1", "--list"])
        .arg(dir.path().join("absent.txt"))
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run dprost");
    assert_eq!(missing.status.code(), Some(3), "{}", String::from_utf8_lossy(&missing.stderr));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("absent.txt"));
}

#[test]
fn cli_names_an_empty_list_and_the_line_of_a_frame_the_split_lacks() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("refs");
    let carve = |list: &std::path::Path| {
        let dataset = support::fixture("bop_tiny");
        let (dataset, list, out) = (dataset.to_str().unwrap(), list.to_str().unwrap(), out.to_str().unwrap());
        support::dprost(&["carve", "--dataset", dataset, "--obj-id", "1", "--list", list, "--out", out])
    };
    for (name, text) in [("empty.txt", ""), ("blank.txt", "\n  \n")] {
        let list = dir.path().join(name);
        std::fs::write(&list, text).expect("write");
        let ran = carve(&list);
        assert_eq!(ran.code, Some(4), "{}", ran.stderr);
        let said = format!("{}: the list is empty: it names no image", list.display());
        assert!(
            ran.stderr.contains(&said) && !ran.stderr.contains("no reference candidate"),
            "{}",
            ran.stderr
        );
    }
    let bad = dir.path().join("bad.txt");
    std::fs::write(&bad, "1/000002\n1/000099\n").expect("write");
    let ran = carve(&bad);
    assert_eq!(ran.code, Some(5), "{}", ran.stderr);
    let said = format!(
        "{}, line 2: names scene 1 image 98 (frame 99), which split 'train' does not have",
        bad.display()
    );
    assert!(ran.stderr.contains(&said), "{}", ran.stderr);
    assert!(!out.exists(), "nothing carved");
}

/// `dprost carve` of bop_tiny's objects at side `size` into `out`, not yet waited for, stderr piped.
fn carve_child(out: &std::path::Path, size: &str) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_dprost"))
        .args(["carve", "--dataset"])
        .arg(support::fixture("bop_tiny"))
        .args(["--all", "--n-ref", "4", "--size", size, "--out"])
        .arg(out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run dprost")
}

#[test]
fn a_carve_removes_the_temporary_files_of_one_cut_off() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("refs");
    std::fs::create_dir(&out).unwrap();
    for name in ["obj_000001.safetensors.tmp", "obj_000002_preview.png.tmp", "notes.tmp"] {
        std::fs::write(out.join(name), b"half").unwrap();
    }
    let done = carve_child(&out, "16").wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{stderr}");
    let removed = format!(
        "removed {}, left by a carve that was cut off",
        out.join("obj_000001.safetensors.tmp").display()
    );
    assert!(stderr.contains(&removed), "{stderr}");
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let expected = [
        "notes.tmp",
        "obj_000001.safetensors",
        "obj_000001_preview.png",
        "obj_000002.safetensors",
        "obj_000002_preview.png",
    ];
    assert_eq!(names, expected, "the user's file stays");
}

#[test]
fn a_ctrl_c_in_carve_says_what_it_kept_and_leaves_nothing_half_made() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("refs");
    let mut child = carve_child(&out, "256");
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines().map_while(Result::ok);
    let mut seen: Vec<String> = Vec::new();
    while !seen.last().is_some_and(|l| l.contains("carve: 0/2 started")) {
        seen.push(lines.next().unwrap_or_else(|| panic!("no carve progress: {seen:?}")));
    }
    // SAFETY: kill only sends a signal to the child, whose id is valid until it is waited for.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let status = child.wait().unwrap();
    seen.extend(lines);
    let stderr = seen.join("\n");
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("Ctrl-C: exiting at once; "), "{stderr}");
    assert!(
        stderr.contains(
            "may be left: the next carve removes or replaces them); the same command (`dprost carve --dataset"
        ),
        "{stderr}"
    );
    assert!(stderr.contains("--size 256 --out") && stderr.ends_with("carves them again"), "{stderr}");
    let names = || -> Vec<String> {
        std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect()
    };
    for name in names() {
        if let Some(stem) = name.strip_suffix(".safetensors") {
            assert!(out.join(format!("{stem}_preview.png")).is_file(), "{name} has its preview");
        }
    }
    // A temporary file the exit at once cut off is removed by the next carve.
    assert!(carve_child(&out, "16").wait().unwrap().success());
    assert!(names().iter().all(|n| !n.ends_with(".tmp")), "{:?}", names());
}

/// `dprost carve` of object 1 of bop_tiny into `out` with 16³ volumes, `extra` flags after the others.
fn carve_small(out: &std::path::Path, extra: &[&std::ffi::OsStr]) -> support::Ran {
    let tiny = support::fixture("bop_tiny");
    let mut args: Vec<&std::ffi::OsStr> =
        ["carve", "--obj-id", "1", "--n-ref", "3", "--size", "16", "--crop-size", "32"]
            .iter()
            .map(std::ffi::OsStr::new)
            .collect();
    args.extend([
        std::ffi::OsStr::new("--dataset"),
        tiny.as_os_str(),
        std::ffi::OsStr::new("--out"),
        out.as_os_str(),
    ]);
    args.extend(extra);
    support::dprost_in(None, &args)
}

#[test]
fn a_scene_given_for_a_list_must_be_the_scene_its_lines_name() {
    let dir = tempfile::tempdir().expect("tempdir");
    let list = dir.path().join("train.txt");
    std::fs::write(&list, "1/000002\n1/000004\n1/000006\n").expect("write");
    let out = dir.path().join("refs");
    let other = std::ffi::OsString::from(format!("9={}", list.display()));
    let ran = carve_small(&out, &["--list".as_ref(), other.as_os_str()]);
    assert_eq!(ran.code, Some(4), "{}", ran.stderr);
    let said =
        format!("{}, line 1: '1/000002' names scene 1, but the list is given for scene 9", list.display());
    assert!(ran.stderr.contains(&said) && ran.stderr.contains("without a scene"), "{}", ran.stderr);
    assert!(!reference_path(&out, 1).exists(), "nothing carved");
    // The lines' own scene given as the list's is honoured: the same images as without it.
    let same = std::ffi::OsString::from(format!("1={}", list.display()));
    let ran = carve_small(&out, &["--list".as_ref(), same.as_os_str()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let f = ReferenceFeature::load(&reference_path(&out, 1)).expect("load");
    let mut ims: Vec<u32> = f.views.iter().map(|v| v.im_id).collect();
    ims.sort_unstable();
    assert_eq!(ims, vec![1, 3, 5]);
}

#[test]
fn a_carved_reference_records_its_carving_and_an_older_file_reads_without_it() {
    use dprost::reference::{read_header, Carving, ListedImages};
    let dir = tempfile::tempdir().expect("tempdir");
    let list = dir.path().join("train.txt");
    std::fs::write(&list, "1/000002\n1/000004\n1/000006\n").expect("write");
    let out = dir.path().join("refs");
    let ran =
        carve_small(&out, &["--list".as_ref(), list.as_os_str(), "--interp".as_ref(), "bilinear".as_ref()]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let path = reference_path(&out, 1);
    let header = read_header(&path).expect("header");
    let expected = Carving {
        split: "train".into(),
        lists: vec![ListedImages { file: list.clone(), scene: None }],
        n_ref: 3,
        crop_size: 32,
        interp: "bilinear".into(),
        min_visib_fract: dprost::reference::MIN_VISIB_FRACT,
    };
    assert_eq!(header.carving, Some(expected));
    let feature = ReferenceFeature::load(&path).expect("load");
    assert_eq!((header.obj_id, header.size, &header.views), (1, 16, &feature.views));
    // A file written before the record (ReferenceFeature::save writes none) reads as before.
    feature.save(&path).expect("save");
    assert_eq!(read_header(&path).expect("header").carving, None);
    assert_eq!(ReferenceFeature::load(&path).expect("load"), feature);
    // A file that is not a reference is an error naming it.
    std::fs::write(&path, b"junk").expect("write");
    let err = support::error_of(read_header(&path).unwrap_err(), "malformed");
    assert!(err.contains("obj_000001.safetensors"), "{err}");
}

#[test]
fn a_carving_that_keeps_no_voxel_is_refused_naming_the_object_and_its_views() {
    use dprost::bop::Dataset;
    let (_dir, root) = support::copy_fixture("bop_tiny");
    for entry in std::fs::read_dir(root.join("train/000001/mask")).unwrap() {
        let path = entry.unwrap().path();
        let (w, h) = image::image_dimensions(&path).unwrap();
        image::GrayImage::new(w, h).save(&path).unwrap();
    }
    let dataset = Dataset::open(&root).expect("dataset");
    let err = dprost::reference::build_reference(&dataset, 1, &small_opts("train", 4)).unwrap_err();
    let text = support::error_of(err, "data");
    assert!(
        text.contains("object 1's carved volume")
            && text.contains("no voxel lies inside the masks of all 4 views"),
        "{text}"
    );
    assert!(text.contains("scene/image/gt 1/"), "{text}");
}

#[test]
fn a_reference_that_keeps_no_voxel_is_neither_written_nor_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("obj_000003.safetensors");
    let mut empty = small_feature();
    empty.mask.iter_mut().for_each(|m| *m = 0.25);
    let err = support::error_of(empty.save(&path).unwrap_err(), "data");
    assert!(err.contains("obj_000003.safetensors") && err.contains("holds no voxel of the object"), "{err}");
    assert!(!path.exists(), "nothing written");
    // A file written empty by an older build is refused where it is read, as train's and eval's pre-flights do.
    small_feature().save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let ones: Vec<u8> = small_feature().mask.iter().flat_map(|m| m.to_le_bytes()).collect();
    let at = bytes.windows(ones.len()).position(|w| w == ones.as_slice()).expect("the mask's bytes");
    let mut patched = bytes.clone();
    patched[at..at + ones.len()].fill(0);
    std::fs::write(&path, patched).unwrap();
    let err = support::error_of(ReferenceFeature::load(&path).unwrap_err(), "data");
    assert!(err.contains("holds no voxel of the object") && err.contains("dprost carve"), "{err}");
}
