//! Pictures: contours drawn at a known pose lie on the silhouette boundary in the right colours, boundaries
//! of analytic masks, 3-D boxes and the stage strip.

use crate::support;

use dprost::bop::{Dataset, ModelSet};
use dprost::draw::primitives::box3d_corners;
use dprost::draw::{
    boundary, contour_overlay, draw_box3d, object_colour, planar_to_image, stage_strip, Overlay, BLUE, GREEN,
    OBJECT_COLOURS,
};
use dprost::geometry::{Intrinsics, Pose};
use dprost::render::PreparedMesh;
use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Vector3};

fn duck_scene() -> (Dataset, PreparedMesh, Pose, Intrinsics, RgbImage, Vec<bool>) {
    let ds = Dataset::open(&support::fixture("bop_tiny")).expect("dataset");
    let scene = ds.split("test").expect("split").scene(2).expect("scene");
    let inst = &scene.instances(0).expect("instances")[0];
    assert_eq!(inst.obj_id, 1);
    let pose = Pose::from_bop(&inst.cam_R_m2c, &inst.cam_t_m2c);
    let mesh = PreparedMesh::new(&ds.model(1, ModelSet::Models).expect("model")).expect("mesh");
    let k = scene.intrinsics(0).expect("K");
    let rgb = scene.rgb(0).expect("rgb");
    let mask: Vec<bool> = scene.mask(0, 0, false).expect("mask").pixels().map(|p| p[0] > 127).collect();
    (ds, mesh, pose, k, rgb, mask)
}

#[test]
fn gt_contour_lies_on_the_fixture_mask_boundary_in_green() {
    let (_ds, mesh, pose, k, rgb, mask) = duck_scene();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let item = Overlay { obj_id: 1, mesh: &mesh, box3d: None, gt: Some(pose), pred: None };
    let out = contour_overlay(&rgb, &k, &[item], 1).unwrap();
    let edge = boundary(&mask, w, h);
    let (mut green, mut green_on_edge, mut changed_elsewhere) = (0usize, 0usize, 0usize);
    for i in 0..w * h {
        let (x, y) = ((i % w) as u32, (i / w) as u32);
        let p = *out.get_pixel(x, y);
        if p == GREEN {
            green += 1;
            // Within one pixel of the independently rendered mask's boundary (its edge pixels may differ).
            let near = (-1i64..=1).any(|dy| {
                (-1i64..=1).any(|dx| {
                    let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                    xx >= 0
                        && yy >= 0
                        && xx < w as i64
                        && yy < h as i64
                        && edge[yy as usize * w + xx as usize]
                })
            });
            green_on_edge += near as usize;
        } else if p != *rgb.get_pixel(x, y) {
            changed_elsewhere += 1;
        }
    }
    let edge_count = edge.iter().filter(|&&e| e).count();
    assert!(edge_count > 200, "the duck's outline is long ({edge_count})");
    assert!(
        (green as f64) > 0.9 * edge_count as f64 && (green as f64) < 1.1 * edge_count as f64,
        "{green} vs {edge_count}"
    );
    assert!(
        green_on_edge as f64 >= 0.99 * green as f64,
        "{green_on_edge} of {green} green pixels near the mask boundary"
    );
    assert_eq!(changed_elsewhere, 0, "only contour pixels change");
}

#[test]
fn prediction_is_drawn_in_blue_over_the_gt() {
    let (_ds, mesh, pose, k, rgb, _) = duck_scene();
    let same = Overlay { obj_id: 1, mesh: &mesh, box3d: None, gt: Some(pose), pred: Some(pose) };
    let out = contour_overlay(&rgb, &k, &[same], 1).unwrap();
    let count = |img: &RgbImage, c: Rgb<u8>| img.pixels().filter(|&&p| p == c).count();
    let gt_only = contour_overlay(&rgb, &k, &[Overlay { pred: None, ..same }], 1).unwrap();
    assert_eq!(count(&out, GREEN), 0, "the blue contour covers the identical green one");
    assert_eq!(count(&out, BLUE), count(&gt_only, GREEN));
    // A shifted prediction gives both colours.
    let shifted = Pose { r: pose.r, t: pose.t + Vector3::new(30.0, 0.0, 0.0) };
    let both = contour_overlay(&rgb, &k, &[Overlay { pred: Some(shifted), ..same }], 3).unwrap();
    assert!(count(&both, GREEN) > 100 && count(&both, BLUE) > 100);
}

#[test]
fn predictions_of_two_objects_are_drawn_each_in_its_colour_with_its_id() {
    let (ds, duck, pose, k, rgb, _) = duck_scene();
    let other = PreparedMesh::new(&ds.model(2, ModelSet::Models).expect("model")).expect("mesh");
    let beside = Pose { r: pose.r, t: pose.t + Vector3::new(60.0, 0.0, 0.0) };
    let items = [
        Overlay { obj_id: 1, mesh: &duck, box3d: None, gt: Some(pose), pred: Some(pose) },
        Overlay { obj_id: 2, mesh: &other, box3d: None, gt: None, pred: Some(beside) },
    ];
    let count = |img: &RgbImage, c: Rgb<u8>| img.pixels().filter(|&&p| p == c).count();
    let one = contour_overlay(&rgb, &k, &items[..1], 1).unwrap();
    let two = contour_overlay(&rgb, &k, &items, 1).unwrap();
    let (first, second) = (OBJECT_COLOURS[0], OBJECT_COLOURS[1]);
    assert_eq!(first, BLUE, "the first object keeps the one object's colour");
    assert!(count(&two, first) > 100 && count(&two, second) > 100, "each object in its colour");
    assert_eq!(count(&one, second), 0, "one object is drawn in blue alone");
    // Each contour has its id written above it on a box of its colour, which one object's picture lacks.
    let alone = contour_overlay(&rgb, &k, &items[1..], 1).unwrap();
    assert!(count(&two, second) > count(&alone, BLUE) + 200, "labels drawn");
    let only_contours = one.pixels().zip(rgb.pixels()).all(|(a, b)| a == b || *a == BLUE || *a == GREEN);
    assert!(only_contours, "no label for one object");
}

#[test]
fn an_objects_colour_follows_its_id_whichever_objects_the_picture_shows() {
    let (ds, duck, pose, k, rgb, _) = duck_scene();
    let other = PreparedMesh::new(&ds.model(2, ModelSet::Models).expect("model")).expect("mesh");
    let beside = Pose { r: pose.r, t: pose.t + Vector3::new(60.0, 0.0, 0.0) };
    let item = |obj_id: u32, mesh, pred| Overlay { obj_id, mesh, box3d: None, gt: None, pred: Some(pred) };
    let count = |img: &RgbImage, c: Rgb<u8>| img.pixels().filter(|&&p| p == c).count();
    let yellow = Rgb([255, 255, 0]);
    assert_eq!((object_colour(1), object_colour(4), object_colour(9)), (BLUE, yellow, yellow));
    // Object 4 is the second of objects 1 and 4 and the second of 3 and 4: yellow in both, and never the
    // colour that its place would give (magenta).
    for first in [1, 3] {
        let picture =
            contour_overlay(&rgb, &k, &[item(first, &duck, pose), item(4, &other, beside)], 1).unwrap();
        assert!(count(&picture, yellow) > 100, "object 4 in yellow beside object {first}");
        assert!(count(&picture, object_colour(first)) > 100, "object {first} in its colour");
        assert_eq!(count(&picture, OBJECT_COLOURS[1]), 0, "no magenta beside object {first}");
    }
    let alone = contour_overlay(&rgb, &k, &[item(4, &other, beside)], 1).unwrap();
    assert!(count(&alone, BLUE) > 100 && count(&alone, yellow) == 0, "one object alone in blue");
    // Colours that stand out: none of orange or red, nor the GT's green.
    for poor in [Rgb([255, 128, 0]), Rgb([255, 0, 0]), GREEN] {
        assert!(!OBJECT_COLOURS.contains(&poor), "{poor:?}");
    }
}

#[test]
fn boundary_of_rectangles() {
    let (w, h) = (12, 9);
    let rect = |x0: usize, y0: usize, x1: usize, y1: usize| -> Vec<bool> {
        (0..w * h).map(|i| (x0..x1).contains(&(i % w)) && (y0..y1).contains(&(i / w))).collect()
    };
    // An inner 6×4 rectangle: its outline of 2·6 + 2·4 − 4 pixels.
    let b = boundary(&rect(3, 2, 9, 6), w, h);
    assert_eq!(b.iter().filter(|&&v| v).count(), 16);
    assert!(b[2 * w + 3] && b[5 * w + 8] && !b[3 * w + 4]);
    // Touching the left and top border: no line along the border.
    let b = boundary(&rect(0, 0, 4, 3), w, h);
    let expected: Vec<usize> = vec![3, w + 3, 2 * w, 2 * w + 1, 2 * w + 2, 2 * w + 3];
    let got: Vec<usize> = (0..w * h).filter(|&i| b[i]).collect();
    assert_eq!(got, expected);
    // The whole image: no boundary.
    assert!(boundary(&vec![true; w * h], w, h).iter().all(|&v| !v));
}

#[test]
fn box3d_edges_pass_through_projected_corners() {
    let ds = Dataset::open(&support::fixture("bop_tiny")).expect("dataset");
    let info = ds.model_info(2).expect("info").clone();
    let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 160.0, cy: 120.0 };
    let pose = Pose { r: Matrix3::identity(), t: Vector3::new(0.0, 0.0, 400.0) };
    let mut img = RgbImage::new(320, 240);
    draw_box3d(&mut img, &info, &pose, &k, GREEN);
    for c in box3d_corners(&info) {
        let uv = k.project(&pose.apply(&c));
        assert_eq!(*img.get_pixel(uv.x.floor() as u32, uv.y.floor() as u32), GREEN, "corner {c:?}");
    }
    // Front face of a 60 × 30 box at z = 400 − 10: x from 160 − 30·500/390 to 160 + 30·500/390.
    let (x0, x1) = (160.0 - 30.0 * 500.0 / 390.0, 160.0 + 30.0 * 500.0 / 390.0);
    let row = (120.0 - 15.0 * 500.0 / 390.0) as u32;
    assert_eq!(*img.get_pixel(160, row), GREEN, "top edge of the near face");
    assert_eq!(*img.get_pixel(((x0 + x1) / 2.0) as u32, 120), Rgb([0, 0, 0]), "the box is hollow");
}

#[test]
fn stage_strip_layout() {
    let size = 8;
    let plane = size * size;
    let crop: Vec<f32> = (0..3 * plane).map(|i| (i % 7) as f32 / 7.0).collect();
    let mut render = vec![0f32; 3 * plane];
    for y in 2..6 {
        for x in 2..6 {
            render[y * size + x] = 1.0;
        }
    }
    let strip = stage_strip(&crop, &[render.clone(), render], size, 2);
    assert_eq!((strip.width(), strip.height()), (3 * 8 + 4 * 2, 2 * 8 + 3 * 2));
    let crop_img = planar_to_image(&crop, size);
    assert_eq!(*strip.get_pixel(2 + 3, 2 + 4), *crop_img.get_pixel(3, 4));
    assert_eq!(*strip.get_pixel(0, 0), Rgb([255, 255, 255]));
    // Render panel: red square; outline panel: blue on the square's border, crop inside.
    let (rx, ry) = (2 + 10, 2);
    assert_eq!(*strip.get_pixel(rx + 3, ry + 3), Rgb([255, 0, 0]));
    assert_eq!(*strip.get_pixel(rx, ry), Rgb([0, 0, 0]));
    let (ox, oy) = (2 + 10, 2 + 10);
    assert_eq!(*strip.get_pixel(ox + 2, oy + 3), BLUE);
    assert_eq!(*strip.get_pixel(ox + 3, oy + 3), *crop_img.get_pixel(3, 3));
}
