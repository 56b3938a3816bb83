//! Rigid poses, pinhole intrinsics and image boxes: the geometric vocabulary shared by every module.
//!
//! Conventions (`docs/ARCHITECTURE.md`): OpenCV camera (x right, y down, z forward), poses map model to camera,
//! lengths in millimetres unless a function says otherwise, and continuous pixel coordinates in which
//! pixel (col, row) covers [col, col+1) × [row, row+1), so its centre is (col + 0.5, row + 0.5).

use nalgebra::{Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid model-to-camera transform: X_cam = R · X_model + t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation, model to camera.
    pub r: Matrix3<f64>,
    /// Translation in millimetres (or radius units inside the model, where a function says so).
    pub t: Vector3<f64>,
}

impl Pose {
    /// Builds a pose from BOP's row-major `cam_R_m2c` and `cam_t_m2c`.
    pub fn from_bop(r: &[f64; 9], t: &[f64; 3]) -> Self {
        Pose { r: Matrix3::from_row_slice(r), t: Vector3::new(t[0], t[1], t[2]) }
    }

    /// Builds a pose from a row-major 4×4 rigid transform (a `models_info.json` discrete symmetry); the last
    /// row is not read.
    pub fn from_row_major_4x4(m: &[f64; 16]) -> Self {
        Pose::from_bop(&[m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]], &[m[3], m[7], m[11]])
    }

    /// The rotation as BOP's row-major 9 numbers.
    pub fn r_row_major(&self) -> [f64; 9] {
        let r = &self.r;
        [r[(0, 0)], r[(0, 1)], r[(0, 2)], r[(1, 0)], r[(1, 1)], r[(1, 2)], r[(2, 0)], r[(2, 1)], r[(2, 2)]]
    }

    /// The identity pose.
    pub fn identity() -> Self {
        Pose { r: Matrix3::identity(), t: Vector3::zeros() }
    }

    /// The same pose with its translation multiplied by `factor` (radius units to mm: the object's radius).
    pub fn scaled(&self, factor: f64) -> Self {
        Pose { r: self.r, t: self.t * factor }
    }

    /// Maps a model point into the camera frame.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }

    /// The largest entry of |RᵀR − I| (0 for an exact rotation).
    pub fn orthonormality_error(&self) -> f64 {
        (self.r.transpose() * self.r - Matrix3::identity()).abs().max()
    }

    /// Why `r` is not a rotation (orthonormal within 1e-2, det > 0), or `None` when it is one.
    pub fn rotation_defect(&self) -> Option<String> {
        let ortho = self.orthonormality_error();
        let det = self.r.determinant();
        (!(ortho <= 1e-2 && det > 0.0))
            .then(|| format!("not a rotation matrix (|RᵀR − I| = {ortho:.3e}, det = {det:.4})"))
    }
}

/// Pinhole intrinsics in continuous pixel coordinates (pixel centres at +0.5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

impl Intrinsics {
    /// Reads fx, fy, cx, cy from a row-major 3×3 `cam_K` (skew must be zero).
    pub fn from_row_major(k: &[f64; 9]) -> Self {
        Intrinsics { fx: k[0], fy: k[4], cx: k[2], cy: k[5] }
    }

    /// The 3×3 matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The row-major 9 numbers of K, as BOP writes `cam_K`.
    pub fn row_major(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }

    /// Whether the principal point lies strictly inside an image of `w` × `h` pixels.
    pub fn centre_inside(&self, (w, h): (u32, u32)) -> bool {
        self.cx > 0.0 && self.cx < w as f64 && self.cy > 0.0 && self.cy < h as f64
    }

    /// Projects a camera-frame point to continuous pixel coordinates.
    pub fn project(&self, p: &Vector3<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }
}

/// An axis-aligned image box [x, y, w, h] in continuous pixel coordinates (BOP's convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BBox {
    /// Left edge.
    pub x: f64,
    /// Top edge.
    pub y: f64,
    /// Width.
    pub w: f64,
    /// Height.
    pub h: f64,
}

impl BBox {
    /// Builds a box from BOP's `[x, y, w, h]`.
    pub fn from_xywh(b: [f64; 4]) -> Self {
        BBox { x: b[0], y: b[1], w: b[2], h: b[3] }
    }

    /// The box centre.
    pub fn center(&self) -> (f64, f64) {
        (self.x + 0.5 * self.w, self.y + 0.5 * self.h)
    }

    /// Whether the box overlaps an image of `w` × `h` pixels.
    pub fn overlaps_image(&self, (w, h): (f64, f64)) -> bool {
        self.x < w && self.y < h && self.x + self.w > 0.0 && self.y + self.h > 0.0
    }

    /// The fraction of the box's area that lies inside an image of `w` × `h` pixels (0 for a box of no area).
    pub fn fraction_inside(&self, (w, h): (f64, f64)) -> f64 {
        let inside = |start: f64, len: f64, size: f64| ((start + len).min(size) - start.max(0.0)).max(0.0);
        let area = self.w * self.h;
        if area > 0.0 {
            inside(self.x, self.w, w) * inside(self.y, self.h, h) / area
        } else {
            0.0
        }
    }
}
