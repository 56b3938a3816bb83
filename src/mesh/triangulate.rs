//! Triangulation of a PLY polygon face: the fan from its first corner where the polygon is convex (as it
//! always was), ear clipping in the polygon's plane where it is not, and the fan again where the polygon has
//! no plane (all corners on a line or a point) or clipping finds no ear (a self-crossing polygon).

use nalgebra::Vector3;

/// The triangles of the polygon with corners `corners`, in order, as triples of corner positions
/// (indices into `corners`), each wound as the polygon is.
pub fn triangulate(corners: &[Vector3<f64>]) -> Vec<[usize; 3]> {
    let n = corners.len();
    let fan = || (1..n.saturating_sub(1)).map(|k| [0, k, k + 1]).collect();
    if n <= 3 {
        return fan();
    }
    let Some(plane) = Plane::of(corners) else { return fan() };
    let points: Vec<[f64; 2]> = corners.iter().map(|p| plane.project(p)).collect();
    if is_convex(&points) {
        return fan();
    }
    ear_clip(&points).unwrap_or_else(fan)
}

/// An orthonormal frame of a polygon's plane, oriented so that the polygon turns counter-clockwise in it.
struct Plane {
    origin: Vector3<f64>,
    u: Vector3<f64>,
    v: Vector3<f64>,
}

impl Plane {
    /// The plane of Newell's normal of `corners`, or `None` where the polygon encloses no area.
    fn of(corners: &[Vector3<f64>]) -> Option<Plane> {
        let origin = corners[0];
        let mut normal = Vector3::zeros();
        for (i, a) in corners.iter().enumerate() {
            let b = corners[(i + 1) % corners.len()];
            normal += (a - origin).cross(&(b - origin));
        }
        let scale = corners.iter().map(|p| (p - origin).norm_squared()).fold(0.0, f64::max);
        if normal.norm() <= 1e-12 * scale || !normal.norm().is_finite() {
            return None;
        }
        let normal = normal.normalize();
        let helper = if normal.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let u = helper.cross(&normal).normalize();
        Some(Plane { origin, u, v: normal.cross(&u) })
    }

    fn project(&self, p: &Vector3<f64>) -> [f64; 2] {
        let d = p - self.origin;
        [d.dot(&self.u), d.dot(&self.v)]
    }
}

/// Twice the signed area of the triangle (a, b, c): positive where it turns counter-clockwise.
fn turn(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether no corner of the counter-clockwise polygon `points` turns clockwise beyond rounding (a corner
/// on a straight edge counts as convex).
fn is_convex(points: &[[f64; 2]]) -> bool {
    let n = points.len();
    (0..n).all(|i| {
        let (a, b, c) = (points[(i + n - 1) % n], points[i], points[(i + 1) % n]);
        let tol = 1e-9 * ((b[0] - a[0]).hypot(b[1] - a[1]) * (c[0] - b[0]).hypot(c[1] - b[1]));
        turn(a, b, c) >= -tol
    })
}

/// Whether `p` lies in the closed counter-clockwise triangle (a, b, c).
fn in_triangle(p: [f64; 2], a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> bool {
    turn(a, b, p) >= 0.0 && turn(b, c, p) >= 0.0 && turn(c, a, p) >= 0.0
}

/// Ear clipping of the counter-clockwise polygon `points`: repeatedly cuts off the first corner, counted
/// from the second of those left, that turns counter-clockwise with no other corner in its triangle;
/// `None` where at some point no corner is such an ear.
fn ear_clip(points: &[[f64; 2]]) -> Option<Vec<[usize; 3]>> {
    let mut left: Vec<usize> = (0..points.len()).collect();
    let mut triangles = Vec::with_capacity(points.len() - 2);
    while left.len() > 3 {
        let m = left.len();
        let ear = (1..=m).map(|k| k % m).find(|&k| {
            let (a, b, c) = (left[(k + m - 1) % m], left[k], left[(k + 1) % m]);
            let (pa, pb, pc) = (points[a], points[b], points[c]);
            turn(pa, pb, pc) > 0.0
                && left
                    .iter()
                    .filter(|&&j| j != a && j != b && j != c)
                    .all(|&j| points[j] == pa || points[j] == pc || !in_triangle(points[j], pa, pb, pc))
        })?;
        triangles.push([left[(ear + m - 1) % m], left[ear], left[(ear + 1) % m]]);
        left.remove(ear);
    }
    triangles.push([left[0], left[1], left[2]]);
    Some(triangles)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The L-shaped hexagon (2 × 2 less its top-right unit square, area 3), starting at a corner from
    /// which the fan crosses the notch.
    const L: [[f64; 2]; 6] = [[2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0], [0.0, 0.0]];

    fn in_l(p: [f64; 2]) -> bool {
        let e = 1e-9;
        (-e..=2.0 + e).contains(&p[0])
            && (-e..=2.0 + e).contains(&p[1])
            && !(p[0] > 1.0 + e && p[1] > 1.0 + e)
    }

    /// The hexagon on a tilted plane in 3-D, and its triangles mapped back to the L's 2-D points.
    fn tilted_l() -> (Vec<Vector3<f64>>, Vec<[usize; 3]>) {
        let r = nalgebra::Rotation3::from_euler_angles(0.4, -0.7, 1.1);
        let corners: Vec<_> =
            L.iter().map(|p| r * Vector3::new(p[0], p[1], 0.0) + Vector3::new(5.0, -3.0, 2.0)).collect();
        let triangles = triangulate(&corners);
        (corners, triangles)
    }

    #[test]
    fn a_concave_l_hexagon_gives_triangles_inside_it_that_cover_its_area() {
        let (_, triangles) = tilted_l();
        assert_eq!(triangles.len(), 4);
        let mut area = 0.0;
        for &[a, b, c] in &triangles {
            let (pa, pb, pc) = (L[a], L[b], L[c]);
            let twice = turn(pa, pb, pc);
            assert!(twice > 0.0, "triangle {:?} is not wound as the polygon", [a, b, c]);
            area += twice / 2.0;
            for w in [[1.0, 1.0, 1.0], [4.0, 1.0, 1.0], [1.0, 4.0, 1.0], [1.0, 1.0, 4.0]] {
                let s: f64 = w.iter().sum();
                let p = [0, 1].map(|k| (w[0] * pa[k] + w[1] * pb[k] + w[2] * pc[k]) / s);
                assert!(in_l(p), "triangle {:?} reaches {p:?}, outside the L", [a, b, c]);
            }
        }
        assert!((area - 3.0).abs() < 1e-12, "area {area}");
    }

    #[test]
    fn convex_polygons_keep_the_fan() {
        let hexagon: Vec<_> = (0..6)
            .map(|i| {
                let a = i as f64 * std::f64::consts::PI / 3.0;
                Vector3::new(a.cos(), 0.0, a.sin())
            })
            .collect();
        let fan = vec![[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]];
        assert_eq!(triangulate(&hexagon), fan);
        // A square with a corner on a straight edge is still convex.
        let square: Vec<_> = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
            .iter()
            .map(|p| Vector3::new(p[0], p[1], 0.0))
            .collect();
        assert_eq!(triangulate(&square), vec![[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
    }

    #[test]
    fn polygons_without_a_plane_are_fanned() {
        let line: Vec<_> = (0..5).map(|i| Vector3::new(i as f64, 2.0 * i as f64, 0.0)).collect();
        assert_eq!(triangulate(&line), vec![[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
    }
}
