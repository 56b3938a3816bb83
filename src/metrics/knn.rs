//! The k nearest other points of each point of a set: a kd-tree built by median splits over an index
//! array (O(N log N), 4 bytes a point and a node per 16 points), searched nearest child first.

use super::candidate_grid::dist_sq;

/// Most points in a leaf.
const LEAF: usize = 16;

/// A kd-tree node (of this tree and of [`super::nearest`]'s): an axis-aligned box and either two children or
/// a range of points.
#[derive(Debug, Clone, Copy)]
pub(super) struct Node {
    pub(super) lo: [f64; 3],
    pub(super) hi: [f64; 3],
    /// Left child, or the first point of a leaf.
    pub(super) a: u32,
    /// Right child, or one past the last point of a leaf.
    pub(super) b: u32,
    pub(super) leaf: bool,
}

/// A kd-tree over `points`, which it borrows.
pub(super) struct KdIndex<'a> {
    points: &'a [[f64; 3]],
    order: Vec<u32>,
    nodes: Vec<Node>,
}

impl<'a> KdIndex<'a> {
    /// Builds the tree over `points` (median splits on the widest axis of each node's box).
    pub(super) fn new(points: &'a [[f64; 3]]) -> Self {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * points.len().div_ceil(LEAF));
        if !points.is_empty() {
            build(points, &mut order, 0, &mut nodes);
        }
        KdIndex { points, order, nodes }
    }

    /// Fills `found` with the (up to) `k` points nearest to point `i` other than `i` itself, as (squared
    /// distance, index) in no order; ties are broken arbitrarily.
    pub(super) fn nearest(&self, i: usize, k: usize, found: &mut Vec<(f64, u32)>) {
        found.clear();
        if self.nodes.is_empty() || k == 0 {
            return;
        }
        let q = &self.points[i];
        // The k-th best squared distance so far (infinite until k are found), and where it is in `found`.
        let mut worst = (f64::INFINITY, 0usize);
        let mut stack: Vec<(u32, f64)> = vec![(0, 0.0)];
        while let Some((ni, gap)) = stack.pop() {
            if gap >= worst.0 {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.leaf {
                for &j in &self.order[node.a as usize..node.b as usize] {
                    let d = dist_sq(q, &self.points[j as usize]);
                    if j as usize == i || d >= worst.0 {
                        continue;
                    }
                    if found.len() < k {
                        found.push((d, j));
                    } else {
                        found[worst.1] = (d, j);
                    }
                    if found.len() == k {
                        worst = found.iter().enumerate().fold((f64::NEG_INFINITY, 0), |w, (at, &(d, _))| {
                            if d > w.0 {
                                (d, at)
                            } else {
                                w
                            }
                        });
                    }
                }
            } else {
                let (l, r) = (node.a, node.b);
                let (dl, dr) =
                    (point_gap_sq(q, &self.nodes[l as usize]), point_gap_sq(q, &self.nodes[r as usize]));
                if dl < dr {
                    stack.extend([(r, dr), (l, dl)]);
                } else {
                    stack.extend([(l, dl), (r, dr)]);
                }
            }
        }
    }
}

/// Builds the subtree over `order` (positions from `offset` of the whole index array) and returns its id.
fn build(points: &[[f64; 3]], order: &mut [u32], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let (lo, hi) = bounds_of(points, order);
    let id = nodes.len() as u32;
    nodes.push(Node { lo, hi, a: offset as u32, b: (offset + order.len()) as u32, leaf: true });
    if order.len() > LEAF {
        let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
        let mid = order.len() / 2;
        order.select_nth_unstable_by(mid, |&a, &b| {
            points[a as usize][axis].total_cmp(&points[b as usize][axis])
        });
        let (left, right) = order.split_at_mut(mid);
        let l = build(points, left, offset, nodes);
        let r = build(points, right, offset + mid, nodes);
        nodes[id as usize] = Node { lo, hi, a: l, b: r, leaf: false };
    }
    id
}

/// The box of the points `order` names.
fn bounds_of(points: &[[f64; 3]], order: &[u32]) -> ([f64; 3], [f64; 3]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for &i in order {
        let p = &points[i as usize];
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (lo, hi)
}

/// The squared distance between the box [lo, hi] and the box of `node`.
pub(super) fn box_gap_sq(lo: &[f64; 3], hi: &[f64; 3], node: &Node) -> f64 {
    (0..3)
        .map(|d| {
            let gap = (node.lo[d] - hi[d]).max(0.0) + (lo[d] - node.hi[d]).max(0.0);
            gap * gap
        })
        .sum()
}

/// The squared distance from `q` to the box of `node`.
pub(super) fn point_gap_sq(q: &[f64; 3], node: &Node) -> f64 {
    box_gap_sq(q, q, node)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn finds_the_k_nearest_distances_of_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut points: Vec<[f64; 3]> =
            (0..700).map(|_| [0, 1, 2].map(|_| rng.random_range(-20.0..20.0))).collect();
        // Repeats and a lattice give ties.
        points.extend((0..100).map(|i| [(i % 5) as f64, (i / 5 % 5) as f64, (i / 25) as f64]));
        points.extend_from_within(..30);
        let index = KdIndex::new(&points);
        let mut found = Vec::new();
        for k in [1, 5, 24, 900] {
            for i in (0..points.len()).step_by(7) {
                index.nearest(i, k, &mut found);
                let mut got: Vec<f64> = found.iter().map(|f| f.0).collect();
                got.sort_by(f64::total_cmp);
                let mut want: Vec<f64> =
                    (0..points.len()).filter(|&j| j != i).map(|j| dist_sq(&points[i], &points[j])).collect();
                want.sort_by(f64::total_cmp);
                want.truncate(k);
                assert_eq!(got, want, "point {i}, k {k}");
                assert!(found.iter().all(|&(_, j)| j as usize != i));
            }
        }
        KdIndex::new(&points[..1]).nearest(0, 3, &mut found);
        assert!(found.is_empty());
    }
}
