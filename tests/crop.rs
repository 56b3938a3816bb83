//! Zoom-in: square boxes, K_crop against the resampler, black outside the image.

use dprost::geometry::crop::{crop_intrinsics, crop_mask, crop_rgb, square_box};
use dprost::geometry::{BBox, Intrinsics};
use image::{GrayImage, Luma, Rgb, RgbImage};
use nalgebra::Vector3;

/// An image whose red channel is the column and green the row, so a bilinear sample at a continuous point
/// (x, y) reads exactly (x − 0.5, y − 0.5) away from the border.
fn ramp(width: u32, height: u32) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| Rgb([x as u8, y as u8, 200]))
}

#[test]
fn square_box_keeps_centre_and_scales_longer_side() {
    let b = BBox { x: 100.0, y: 50.0, w: 40.0, h: 80.0 };
    let s = square_box(&b, 1.1);
    assert!((s.w - 88.0).abs() < 1e-12 && (s.h - 88.0).abs() < 1e-12);
    let (cx, cy) = s.center();
    assert!((cx - 120.0).abs() < 1e-12 && (cy - 90.0).abs() < 1e-12);
}

#[test]
fn crop_intrinsics_follow_the_formula() {
    let k = Intrinsics { fx: 585.0, fy: 578.0, cx: 330.4, cy: 236.2 };
    let sq = BBox { x: 200.0, y: 100.0, w: 64.0, h: 64.0 };
    let kc = crop_intrinsics(&k, &sq, 128);
    for (got, want) in [(kc.fx, 1170.0), (kc.fy, 1156.0), (kc.cx, 260.8), (kc.cy, 272.4)] {
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }
}

/// K_crop maps a 3-D point to the crop pixel whose resampled value shows that point, for magnifying and
/// minifying crops with fractional corners.
#[test]
fn k_crop_projection_matches_resampled_pixel() {
    let img = ramp(220, 180);
    let k = Intrinsics { fx: 300.0, fy: 310.0, cx: 105.3, cy: 88.9 };
    for (sq, size) in [
        (BBox { x: 37.3, y: 21.8, w: 61.7, h: 61.7 }, 128),
        (BBox { x: 12.6, y: 5.1, w: 150.2, h: 150.2 }, 48),
    ] {
        let kc = crop_intrinsics(&k, &sq, size);
        let crop = crop_rgb(&img, &sq, size);
        let plane = size * size;
        for (u, v) in [(3usize, 5usize), (size / 2, size / 3), (size - 4, size - 7)] {
            // The camera point on the ray through crop-pixel centre (u, v), at depth 700 mm.
            let z = 700.0;
            let p =
                Vector3::new((u as f64 + 0.5 - kc.cx) / kc.fx * z, (v as f64 + 0.5 - kc.cy) / kc.fy * z, z);
            let back = kc.project(&p);
            assert!((back.x - (u as f64 + 0.5)).abs() < 1e-9 && (back.y - (v as f64 + 0.5)).abs() < 1e-9);
            let full = k.project(&p);
            let shown_x = crop[v * size + u] as f64 * 255.0 + 0.5;
            let shown_y = crop[plane + v * size + u] as f64 * 255.0 + 0.5;
            assert!((shown_x - full.x).abs() < 1e-3, "x: crop shows {shown_x}, K projects to {}", full.x);
            assert!((shown_y - full.y).abs() < 1e-3, "y: crop shows {shown_y}, K projects to {}", full.y);
            assert!((crop[2 * plane + v * size + u] - 200.0 / 255.0).abs() < 1e-6);
        }
    }
}

#[test]
fn boxes_off_the_image_give_black_without_panic() {
    let img = RgbImage::from_pixel(64, 48, Rgb([255, 255, 255]));
    let outside = BBox { x: 500.0, y: -300.0, w: 40.0, h: 40.0 };
    assert!(crop_rgb(&img, &outside, 16).iter().all(|&v| v == 0.0));
    // Half off the left edge: crop columns sampling x < 0.5 see no pixel centre inside and are black.
    let half = BBox { x: -16.0, y: 8.0, w: 32.0, h: 32.0 };
    let crop = crop_rgb(&img, &half, 32);
    for v in 0..32 {
        for u in 0..32 {
            let val = crop[v * 32 + u];
            if u < 16 {
                assert_eq!(val, 0.0, "pixel ({u}, {v}) should be black");
            } else {
                assert!((val - 1.0).abs() < 1e-6, "pixel ({u}, {v}) should be white, is {val}");
            }
        }
    }
    for weird in [
        BBox { x: f64::NAN, y: 0.0, w: 10.0, h: 10.0 },
        BBox { x: 0.0, y: 0.0, w: f64::INFINITY, h: 10.0 },
        BBox { x: -1e300, y: 1e300, w: 1e-300, h: 0.0 },
    ] {
        assert_eq!(crop_rgb(&img, &weird, 8).len(), 3 * 64);
    }
    let empty = RgbImage::new(0, 0);
    assert!(crop_rgb(&empty, &half, 4).iter().all(|&v| v == 0.0));
}

#[test]
fn crop_mask_is_in_unit_range_with_soft_edges() {
    let mask = GrayImage::from_fn(40, 40, |x, _| Luma([if x < 20 { 255 } else { 0 }]));
    let sq = BBox { x: 10.0, y: 10.0, w: 20.0, h: 20.0 };
    let crop = crop_mask(&mask, &sq, 40);
    assert!(crop.iter().all(|&v| (0.0..=1.0).contains(&v)));
    // Crop column u samples image x = 10 + (u + 0.5)/2; the edge between columns 19 and 20 is at x = 20.
    assert_eq!(crop[5 * 40 + 10], 1.0);
    assert_eq!(crop[5 * 40 + 30], 0.0);
    assert!((crop[5 * 40 + 19] - 0.75).abs() < 1e-6 && (crop[5 * 40 + 20] - 0.25).abs() < 1e-6);
}
