//! Exact nearest-neighbour distances between a point set and a rigidly moved copy of itself (ADD-S).
//!
//! ADD-S asks, for every vertex p, the distance from M·p + c to the nearest vertex, where (M, c) maps the
//! GT-posed model into the estimate's model frame. The queries are the model itself, moved, so they are
//! answered a kd-tree leaf (up to 24 points, the fastest size measured here) at a time: the leaf's moved
//! points share one traversal of the tree, pruned by the distance between their bounding box and each
//! node's box, and each query starts from the distance to its own vertex (an upper bound that is tight when
//! the estimate is good). Measured 2.9× faster than one kd-tree query per vertex (`cargo bench --bench eval`).

use nalgebra::{Matrix3, Vector3};

/// Most points in a leaf.
const LEAF: usize = 24;

/// A kd-tree node: an axis-aligned box and either two children or a range of points.
#[derive(Debug, Clone, Copy)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Left child, or the first point of a leaf.
    a: u32,
    /// Right child, or one past the last point of a leaf.
    b: u32,
    leaf: bool,
}

/// A kd-tree over a point set, points stored coordinate by coordinate in leaf order.
#[derive(Debug, Clone)]
pub struct PointTree {
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
    nodes: Vec<Node>,
}

impl PointTree {
    /// Builds the tree (median splits on the widest axis); `points` must not be empty.
    pub fn new(points: &[Vector3<f64>]) -> Self {
        let mut pts: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let mut nodes = Vec::with_capacity(2 * points.len().div_ceil(LEAF));
        build(&mut pts, 0, &mut nodes);
        PointTree {
            xs: pts.iter().map(|p| p[0]).collect(),
            ys: pts.iter().map(|p| p[1]).collect(),
            zs: pts.iter().map(|p| p[2]).collect(),
            nodes,
        }
    }

    /// The sum over the points p of the distance from m·p + c to the nearest point of the set.
    pub fn sum_nearest(&self, m: &Matrix3<f64>, c: &Vector3<f64>) -> f64 {
        let mut total = 0.0;
        let mut q = [[0.0f64; 3]; LEAF];
        let mut best = [0.0f64; LEAF];
        let mut stack: Vec<(u32, f64)> = Vec::with_capacity(64);
        for leaf in self.nodes.iter().filter(|n| n.leaf) {
            let (start, k) = (leaf.a as usize, (leaf.b - leaf.a) as usize);
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for j in 0..k {
                let p = Vector3::new(self.xs[start + j], self.ys[start + j], self.zs[start + j]);
                let moved = m * p + c;
                q[j] = [moved.x, moved.y, moved.z];
                best[j] = (moved - p).norm_squared();
                for d in 0..3 {
                    lo[d] = lo[d].min(q[j][d]);
                    hi[d] = hi[d].max(q[j][d]);
                }
            }
            let mut bound = best[..k].iter().fold(0.0f64, |a, &b| a.max(b));
            stack.clear();
            stack.push((0, 0.0));
            while let Some((ni, lower)) = stack.pop() {
                if lower >= bound {
                    continue;
                }
                let node = &self.nodes[ni as usize];
                if node.leaf {
                    bound = self.scan_leaf(node, &q[..k], &mut best[..k]);
                } else {
                    let (l, r) = (node.a, node.b);
                    let dl = box_gap_sq(&lo, &hi, &self.nodes[l as usize]);
                    let dr = box_gap_sq(&lo, &hi, &self.nodes[r as usize]);
                    // The nearer child is popped first.
                    if dl < dr {
                        stack.extend([(r, dr), (l, dl)]);
                    } else {
                        stack.extend([(l, dl), (r, dr)]);
                    }
                }
            }
            total += best[..k].iter().map(|b| b.sqrt()).sum::<f64>();
        }
        total
    }

    /// Lowers each query's best squared distance by the points of leaf `node`, skipping queries that the
    /// leaf's box cannot improve; returns the largest best.
    fn scan_leaf(&self, node: &Node, q: &[[f64; 3]], best: &mut [f64]) -> f64 {
        let range = node.a as usize..node.b as usize;
        let (xs, ys, zs) = (&self.xs[range.clone()], &self.ys[range.clone()], &self.zs[range]);
        let mut bound = 0.0f64;
        for (qj, bj) in q.iter().zip(best.iter_mut()) {
            if point_gap_sq(qj, node) < *bj {
                let mut b = *bj;
                for i in 0..xs.len() {
                    let (dx, dy, dz) = (xs[i] - qj[0], ys[i] - qj[1], zs[i] - qj[2]);
                    b = b.min(dx * dx + dy * dy + dz * dz);
                }
                *bj = b;
            }
            bound = bound.max(*bj);
        }
        bound
    }
}

/// Builds the subtree over `pts` (which start at index `offset` of the whole set) and returns its node id.
fn build(pts: &mut [[f64; 3]], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in pts.iter() {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    let id = nodes.len() as u32;
    nodes.push(Node { lo, hi, a: offset as u32, b: (offset + pts.len()) as u32, leaf: true });
    if pts.len() > LEAF {
        let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
        let mid = pts.len() / 2;
        pts.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
        let (left, right) = pts.split_at_mut(mid);
        let l = build(left, offset, nodes);
        let r = build(right, offset + mid, nodes);
        nodes[id as usize] = Node { lo, hi, a: l, b: r, leaf: false };
    }
    id
}

/// The squared distance between the box [lo, hi] and the box of `node`.
fn box_gap_sq(lo: &[f64; 3], hi: &[f64; 3], node: &Node) -> f64 {
    (0..3)
        .map(|d| {
            let gap = (node.lo[d] - hi[d]).max(0.0) + (lo[d] - node.hi[d]).max(0.0);
            gap * gap
        })
        .sum()
}

/// The squared distance from `q` to the box of `node`.
fn point_gap_sq(q: &[f64; 3], node: &Node) -> f64 {
    box_gap_sq(q, q, node)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute(points: &[Vector3<f64>], m: &Matrix3<f64>, c: &Vector3<f64>) -> f64 {
        points
            .iter()
            .map(|p| {
                let q = m * p + c;
                points.iter().map(|x| (x - q).norm_squared()).fold(f64::INFINITY, f64::min).sqrt()
            })
            .sum()
    }

    #[test]
    fn matches_brute_force_for_near_and_far_motions() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in [1, 2, LEAF - 1, LEAF, LEAF + 1, 2 * LEAF + 1, 300, 1000] {
            let points: Vec<Vector3<f64>> = (0..n)
                .map(|_| Vector3::new(rng.random_range(-50.0..50.0), rng.random_range(-30.0..30.0), 0.0))
                .map(|p: Vector3<f64>| p + Vector3::new(0.0, 0.0, 0.01 * p.x * p.y))
                .collect();
            let tree = PointTree::new(&points);
            for scale in [0.0, 0.02, 0.3, 3.0] {
                let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 1.0);
                let m = *Rotation3::new(axis * scale).matrix();
                let c = Vector3::new(rng.random(), rng.random(), rng.random()) * (100.0 * scale);
                let (got, want) = (tree.sum_nearest(&m, &c), brute(&points, &m, &c));
                assert!((got - want).abs() <= 1e-9 * want.max(1.0), "n {n} scale {scale}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn identity_gives_zero_and_duplicates_are_fine() {
        let points = vec![Vector3::new(1.0, 2.0, 3.0); 40];
        let tree = PointTree::new(&points);
        assert_eq!(tree.sum_nearest(&Matrix3::identity(), &Vector3::zeros()), 0.0);
        let shifted = tree.sum_nearest(&Matrix3::identity(), &Vector3::new(0.0, 3.0, 4.0));
        assert!((shifted - 200.0).abs() < 1e-12, "{shifted}");
    }
}
