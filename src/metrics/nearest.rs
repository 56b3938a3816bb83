//! Exact nearest-neighbour distances between a point set and a moved copy of itself (ADD-S).
//!
//! ADD-S asks, for every vertex p, the distance from M·p + c to the nearest vertex, where (M, c) maps the
//! GT-posed model into the estimate's model frame. Two exact structures answer it:
//! - a [`CandidateGrid`], built once per point set on the first call (about 25 ms for 5,000 vertices):
//!   a query's cell lists every point that can be its nearest (about 5), so a query costs a cell lookup
//!   and a short scan;
//! - a kd-tree (leaves of up to 24 points) for the queries whose cell has no list (those far from the
//!   model, i.e. from bad estimates), for small sets, for sets so large that the grid's cells would be too
//!   coarse to be faster (several hundred thousand vertices), and while another thread builds the grid. Its
//!   queries are taken a leaf at a time and share one traversal, pruned by the distance between their
//!   bounding box and each node's box, each starting from the distance to its own vertex.
//!
//! An estimate's R_e that is not orthonormal (a results file's R need be so only within 1e-2) distorts the
//! model, so distances in the model frame are not those of the posed estimate:
//! [`PointTree::sum_nearest_mapped`] then scans the grid's list for a start and walks the kd-tree for every
//! query, with the posed estimate's distances, each node bounded below by σ_min(R_e) times its model-frame
//! distance.
//!
//! `cargo bench --bench eval` (5,000-vertex models, estimates within about 4° and 8 mm), measured against
//! the kd-tree alone in back-to-back runs: ADD-S of 20 estimates 4.1 ms (41 ns a vertex) against 17.2 ms,
//! of 20 bad ones (up to 29° and 60 mm off) 20.8 ms against 31.6 ms; the grid costs 25 ms and about 1.6 MB
//! a model; evaluating 15,000 estimates of 13 models takes 2.2 s on 2 threads against 7.8 s. An R_e that
//! is not orthonormal to float64 rounding (one written with 3 decimals, or in float32) takes the search of
//! [`PointTree::sum_nearest_mapped`]: 16.6 ms for 20 estimates against 2.9 ms, and the 15,000 estimates
//! 8.4 s against 2.3 s (one bench run).
//!
//! On bop_tiny's duck subdivided to 34k, 135k and 540k vertices (a debug build, opt-level 1, one thread),
//! the first ADD-S, grid included, took 0.62, 3.0 and 35.5 s (max RSS 60, 156, 543 MB) when the grid's
//! reference points came from its own coarse cells, and takes 0.30, 1.06 and 0.43 s (61, 156, 88 MB) with
//! them from a kd-tree ([`super::knn`]) and no grid at 540k; later ADD-S 0.003, 0.02 and 0.31 s, the
//! sums bit for bit the same. A whole `eval` of one estimate there (release build, 2 threads, `--skip-vsd`)
//! took 0.39, 1.71 and 13.9 s (66, 162, 523 MB) and takes 0.33, 0.88 and 0.55 s (67, 163, 95 MB).

use super::candidate_grid::{bounds, dist_sq, CandidateGrid};
use super::knn::{box_gap_sq, point_gap_sq, Node};
use nalgebra::{Matrix3, Vector3};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// Most points in a leaf.
const LEAF: usize = 24;
/// Below this many points the kd-tree alone is used.
const MIN_GRID_POINTS: usize = 2 * LEAF;

/// A point set with a kd-tree (points stored coordinate by coordinate in leaf order) and, once built, a
/// candidate grid.
#[derive(Debug)]
pub struct PointTree {
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
    nodes: Vec<Node>,
    /// The grid, once built (`None` inside: too few distinct points for one).
    grid: OnceLock<Option<CandidateGrid>>,
    /// Set by the thread that builds the grid; the others use the tree meanwhile.
    building: AtomicBool,
}

/// Coordinates of a point set, axis by axis.
type Coords<'a> = (&'a [f64], &'a [f64], &'a [f64]);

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
            grid: OnceLock::new(),
            building: AtomicBool::new(false),
        }
    }

    /// The sum over the points p of the distance from m·p + c to the nearest point of the set.
    ///
    /// Every query's distance is the same whichever structure answers it, and the sum runs in one fixed order,
    /// so the result does not depend on whether the grid was ready.
    pub fn sum_nearest(&self, m: &Matrix3<f64>, c: &Vector3<f64>) -> f64 {
        let grid = self.grid();
        let coords = self.coords();
        let mut total = 0.0;
        let mut best = [0.0f64; LEAF];
        let (mut miss_at, mut miss_q, mut miss_best) = ([0usize; LEAF], [[0.0f64; 3]; LEAF], [0.0f64; LEAF]);
        for leaf in self.nodes.iter().filter(|n| n.leaf) {
            let mut misses = 0;
            for (j, i) in (leaf.a as usize..leaf.b as usize).enumerate() {
                let p = self.point(i);
                let q = moved(m, c, p);
                best[j] = grid.map_or(f64::INFINITY, |g| g.nearest_sq(&q));
                if best[j] == f64::INFINITY {
                    // The tree's search starts from the distance to the query's own vertex.
                    miss_at[misses] = j;
                    miss_q[misses] = q;
                    miss_best[misses] = dist_sq(&q, &p);
                    misses += 1;
                }
            }
            if misses > 0 {
                let q = &miss_q[..misses];
                self.descend(coords, 1.0, q, q, &mut miss_best[..misses]);
                for (&j, &b) in miss_at[..misses].iter().zip(&miss_best[..misses]) {
                    best[j] = b;
                }
            }
            total += best[..(leaf.b - leaf.a) as usize].iter().map(|b| b.sqrt()).sum::<f64>();
        }
        total
    }

    /// The sum over the points p of the distance from m·p + c to the nearest point of the set mapped by
    /// `a` (min over x of ‖a·x − (m·p + c)‖), for any `a`, orthonormal or not.
    ///
    /// Each query y = a⁻¹(m·p + c) is searched in the model-frame tree: ‖a·x − a·y‖ ≥ σ_min(a)·‖x − y‖
    /// bounds every node from below, and the grid's list for y gives a start near the answer. The
    /// distances are those between the mapped points and the queries, as a tree of the mapped set gives.
    pub fn sum_nearest_mapped(&self, a: &Matrix3<f64>, m: &Matrix3<f64>, c: &Vector3<f64>) -> f64 {
        // A singular `a` gives no bound (0), so every leaf is scanned; y then only orders the search.
        let (inv, floor) =
            a.try_inverse().map_or((Matrix3::zeros(), 0.0), |inv| (inv, sigma_min_sq_floor(a)));
        let (inv_m, inv_c) = (inv * m, inv * c);
        let zero = Vector3::zeros();
        let (mut xs, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..self.xs.len() {
            let x = moved(a, &zero, self.point(i));
            xs.push(x[0]);
            ys.push(x[1]);
            zs.push(x[2]);
        }
        let grid = self.grid();
        let mut total = 0.0;
        let (mut y, mut g, mut best) = ([[0.0f64; 3]; LEAF], [[0.0f64; 3]; LEAF], [0.0f64; LEAF]);
        for leaf in self.nodes.iter().filter(|n| n.leaf) {
            let n = (leaf.b - leaf.a) as usize;
            for (j, i) in (leaf.a as usize..leaf.b as usize).enumerate() {
                let p = self.point(i);
                (y[j], g[j]) = (moved(&inv_m, &inv_c, p), moved(m, c, p));
                // Start from the query's own vertex, lowered by the grid's candidates for y.
                best[j] = dist_sq(&[xs[i], ys[i], zs[i]], &g[j]);
                if let Some(grid) = grid {
                    best[j] = best[j].min(grid.nearest_by(&y[j], |x| dist_sq(&moved(a, &zero, *x), &g[j])));
                }
            }
            self.descend((&xs, &ys, &zs), floor, &y[..n], &g[..n], &mut best[..n]);
            total += best[..n].iter().map(|b| b.sqrt()).sum::<f64>();
        }
        total
    }

    /// Point `i` (in leaf order).
    fn point(&self, i: usize) -> [f64; 3] {
        [self.xs[i], self.ys[i], self.zs[i]]
    }

    /// The points' coordinates, axis by axis, in leaf order.
    fn coords(&self) -> Coords<'_> {
        (&self.xs, &self.ys, &self.zs)
    }

    /// The grid, built by the first caller; `None` while another thread builds it or for small sets.
    fn grid(&self) -> Option<&CandidateGrid> {
        if let Some(grid) = self.grid.get() {
            return grid.as_ref();
        }
        if self.building.swap(true, Ordering::AcqRel) {
            return None;
        }
        self.grid.get_or_init(|| self.build_grid()).as_ref()
    }

    /// A candidate grid over the points, unless they are too few, all equal, or so many that the grid's
    /// cells would be too coarse to answer faster than the tree ([`CandidateGrid::new`]).
    fn build_grid(&self) -> Option<CandidateGrid> {
        if self.xs.len() < MIN_GRID_POINTS {
            return None;
        }
        let spacing = self.mean_spacing()?;
        let points: Vec<[f64; 3]> =
            (0..self.xs.len()).map(|i| [self.xs[i], self.ys[i], self.zs[i]]).collect();
        CandidateGrid::new(&points, spacing)
    }

    /// The mean distance from a sample of the points to their nearest other point (`None` if all are equal).
    fn mean_spacing(&self) -> Option<f64> {
        let step = (self.xs.len() / 256).max(1);
        let gaps: Vec<f64> = (0..self.xs.len())
            .step_by(step)
            .map(|i| self.nearest_other_sq(&[self.xs[i], self.ys[i], self.zs[i]]))
            .filter(|d| d.is_finite())
            .map(f64::sqrt)
            .collect();
        (!gaps.is_empty()).then(|| gaps.iter().sum::<f64>() / gaps.len() as f64)
    }

    /// The squared distance from `q` to the nearest point other than `q` itself (infinite if none).
    fn nearest_other_sq(&self, q: &[f64; 3]) -> f64 {
        let mut best = f64::INFINITY;
        let mut stack: Vec<(u32, f64)> = vec![(0, 0.0)];
        while let Some((ni, lower)) = stack.pop() {
            if lower >= best {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.leaf {
                for i in node.a as usize..node.b as usize {
                    let d = dist_sq(q, &[self.xs[i], self.ys[i], self.zs[i]]);
                    if d > 0.0 && d < best {
                        best = d;
                    }
                }
            } else {
                self.push_children(node, q, q, &mut stack);
            }
        }
        best
    }

    /// Lowers each query's best squared distance to `target`s' nearest point of `coords` (the set itself, or
    /// the set mapped by a matrix whose squared σ_min is at least `floor`), in one traversal shared by the
    /// queries (at most a leaf's worth), pruned by `floor` times the squared distance from the box of the
    /// queries' model-frame points `prune` to each node.
    fn descend(&self, coords: Coords, floor: f64, prune: &[[f64; 3]], target: &[[f64; 3]], best: &mut [f64]) {
        let (lo, hi) = bounds(prune);
        let mut bound = best.iter().fold(0.0f64, |a, &b| a.max(b));
        let mut stack: Vec<(u32, f64)> = Vec::with_capacity(64);
        stack.push((0, 0.0));
        while let Some((ni, lower)) = stack.pop() {
            if floor * lower >= bound {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.leaf {
                bound = scan_leaf(node, coords, floor, prune, target, best);
            } else {
                self.push_children(node, &lo, &hi, &mut stack);
            }
        }
    }

    /// Pushes the children of `node` with their gaps to the box [lo, hi], the nearer one last (popped first).
    fn push_children(&self, node: &Node, lo: &[f64; 3], hi: &[f64; 3], stack: &mut Vec<(u32, f64)>) {
        let (l, r) = (node.a, node.b);
        let dl = box_gap_sq(lo, hi, &self.nodes[l as usize]);
        let dr = box_gap_sq(lo, hi, &self.nodes[r as usize]);
        if dl < dr {
            stack.extend([(r, dr), (l, dl)]);
        } else {
            stack.extend([(l, dl), (r, dr)]);
        }
    }
}

/// Lowers each query's best squared distance to its `target` by the points of leaf `node` in `coords`,
/// skipping queries whose `prune` point the leaf's box (scaled by `floor`) cannot improve; returns the
/// largest best.
fn scan_leaf(
    node: &Node,
    (xs, ys, zs): Coords,
    floor: f64,
    prune: &[[f64; 3]],
    target: &[[f64; 3]],
    best: &mut [f64],
) -> f64 {
    let range = node.a as usize..node.b as usize;
    let (xs, ys, zs) = (&xs[range.clone()], &ys[range.clone()], &zs[range]);
    let mut bound = 0.0f64;
    for ((pj, qj), bj) in prune.iter().zip(target).zip(best.iter_mut()) {
        if floor * point_gap_sq(pj, node) < *bj {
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

/// A lower bound on the smallest squared singular value of `a` (the least eigenvalue of aᵀa), lowered by
/// far more than the rounding of its computation.
fn sigma_min_sq_floor(a: &Matrix3<f64>) -> f64 {
    let least = (a.transpose() * a).symmetric_eigenvalues().min();
    (least * (1.0 - 1e-9)).max(0.0)
}

/// Builds the subtree over `pts` (which start at index `offset` of the whole set) and returns its node id.
fn build(pts: &mut [[f64; 3]], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let (lo, hi) = bounds(pts);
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

/// m·p + c.
fn moved(m: &Matrix3<f64>, c: &Vector3<f64>, p: [f64; 3]) -> [f64; 3] {
    let row = |r: usize| m[(r, 0)] * p[0] + m[(r, 1)] * p[1] + m[(r, 2)] * p[2] + c[r];
    [row(0), row(1), row(2)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    type Motion = (Matrix3<f64>, Vector3<f64>);

    fn brute(points: &[Vector3<f64>], m: &Matrix3<f64>, c: &Vector3<f64>) -> f64 {
        points
            .iter()
            .map(|p| {
                let q = m * p + c;
                points.iter().map(|x| (x - q).norm_squared()).fold(f64::INFINITY, f64::min).sqrt()
            })
            .sum()
    }

    /// Asserts that the tree's sum matches brute force for every motion.
    fn check(points: &[Vector3<f64>], motions: &[Motion], what: &str) {
        let tree = PointTree::new(points);
        for (k, (m, c)) in motions.iter().enumerate() {
            let (got, want) = (tree.sum_nearest(m, c), brute(points, m, c));
            assert!((got - want).abs() <= 1e-12 * want.max(1.0), "{what}, motion {k}: {got} vs {want}");
        }
    }

    /// Rotations with each axis-angle component ~ N(0, deg) and translations ~ N(0, mm) per axis.
    fn motions(rng: &mut ChaCha8Rng, count: usize, deg: f64, mm: f64) -> Vec<Motion> {
        let (rot, trans) = (Normal::new(0.0, deg.to_radians()).unwrap(), Normal::new(0.0, mm).unwrap());
        (0..count)
            .map(|_| {
                let w = Vector3::from_fn(|_, _| rot.sample(rng));
                (*Rotation3::new(w).matrix(), Vector3::from_fn(|_, _| trans.sample(rng)))
            })
            .collect()
    }

    /// Points in a shell 10 % thick around an ellipsoid with semi-axes 50, 35, 25 mm.
    fn shell(rng: &mut ChaCha8Rng, n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                let d = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
                let s = rng.random_range(0.9..1.0);
                Vector3::new(50.0 * d.x * s, 35.0 * d.y * s, 25.0 * d.z * s)
            })
            .collect()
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
    fn matches_brute_force_on_a_shell_for_good_bad_and_far_estimates() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let points = shell(&mut rng, 1500);
        let mut all = vec![(Matrix3::identity(), Vector3::zeros())];
        all.extend(motions(&mut rng, 12, 4.0, 8.0));
        all.extend(motions(&mut rng, 6, 30.0, 60.0));
        // Half-turns (a symmetric object's flip) and estimates a metre off.
        all.extend(
            motions(&mut rng, 3, 0.0, 5.0)
                .into_iter()
                .map(|(_, c)| (*Rotation3::new(Vector3::x() * 3.1).matrix(), c)),
        );
        all.extend(motions(&mut rng, 2, 20.0, 1000.0));
        check(&points, &all, "shell");
        assert!(PointTree::new(&points).grid().is_some());
    }

    #[test]
    fn matches_brute_force_on_lattices_with_ties_and_repeats() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let lattice: Vec<Vector3<f64>> = (0..480)
            .map(|i| Vector3::new((i % 10) as f64, ((i / 10) % 8) as f64, (i / 80) as f64) * 2.0)
            .collect();
        let repeated: Vec<Vector3<f64>> = lattice.iter().flat_map(|&p| [p; 3]).collect();
        let mut all = motions(&mut rng, 8, 5.0, 2.0);
        // Shifts by half a step put every query on a tie between lattice points; quarter turns about the
        // lattice's axis map it onto itself but for its rim.
        all.extend(
            [Vector3::new(1.0, 0.0, 0.0), Vector3::new(1.0, 1.0, 1.0), Vector3::new(0.0, 0.0, -3.0)]
                .map(|c| (Matrix3::identity(), c)),
        );
        all.push((
            *Rotation3::new(Vector3::z() * std::f64::consts::FRAC_PI_2).matrix(),
            Vector3::new(16.0, 0.0, 0.0),
        ));
        check(&lattice, &all, "lattice");
        check(&repeated, &all, "lattice, each point thrice");
    }

    #[test]
    fn matches_brute_force_on_flat_collinear_and_tiny_sets() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let square: Vec<Vector3<f64>> =
            (0..400).map(|i| Vector3::new((i % 20) as f64 * 1.5, (i / 20) as f64 * 1.5, 0.0)).collect();
        let disc: Vec<Vector3<f64>> = (0..400)
            .map(|_| Vector3::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0), 5.0))
            .collect();
        let line: Vec<Vector3<f64>> =
            (0..300).map(|i| Vector3::new(1.0, 2.0, -1.0) * (i as f64 * 0.37)).collect();
        let mut all_but_one = vec![Vector3::new(3.0, -2.0, 1.0); 60];
        all_but_one.push(Vector3::new(4.0, -2.0, 1.0));
        let few = shell(&mut rng, MIN_GRID_POINTS - 1);
        let all = [motions(&mut rng, 6, 5.0, 4.0), motions(&mut rng, 3, 40.0, 30.0)].concat();
        for (set, what) in [
            (&square, "flat square grid"),
            (&disc, "flat random disc"),
            (&line, "collinear"),
            (&all_but_one, "one point apart from many repeats"),
            (&few, "below the grid's minimum"),
            (&vec![Vector3::new(1.0, 2.0, 3.0)], "a single point"),
            (&vec![Vector3::new(1.0, 2.0, 3.0), Vector3::new(-1.0, 0.5, 2.0)], "two points"),
        ] {
            check(set, &all, what);
        }
    }

    #[test]
    fn mapped_sums_match_brute_force_for_maps_that_are_not_rotations() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let points = shell(&mut rng, 1200);
        let (with_grid, tree_only) = with_and_without_grid(&points);
        let shear = Matrix3::new(1.0, 0.3, 0.0, 0.0, 1.0, -0.2, 0.1, 0.0, 0.8);
        let singular = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0);
        let motions = [motions(&mut rng, 4, 4.0, 8.0), motions(&mut rng, 2, 30.0, 60.0)].concat();
        for (a, what) in [
            (Matrix3::identity(), "identity"),
            (Matrix3::identity() * 1.0049, "scaled"),
            (shear, "sheared"),
            (singular, "singular"),
        ] {
            for (k, (m, c)) in motions.iter().enumerate() {
                let mapped: Vec<Vector3<f64>> = points.iter().map(|x| a * x).collect();
                let want: f64 = points
                    .iter()
                    .map(|p| {
                        let q = m * p + c;
                        mapped.iter().map(|x| (x - q).norm_squared()).fold(f64::INFINITY, f64::min).sqrt()
                    })
                    .sum();
                for (tree, with) in [(&with_grid, "grid"), (&tree_only, "tree alone")] {
                    let got = tree.sum_nearest_mapped(&a, m, c);
                    assert!(
                        (got - want).abs() <= 1e-12 * want,
                        "{what}, motion {k}, {with}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn grid_is_built_only_for_enough_distinct_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        assert!(PointTree::new(&shell(&mut rng, MIN_GRID_POINTS)).grid().is_some());
        assert!(PointTree::new(&shell(&mut rng, MIN_GRID_POINTS - 1)).grid().is_none());
        assert!(PointTree::new(&vec![Vector3::new(1.0, 2.0, 3.0); 100]).grid().is_none());
    }

    #[test]
    fn threads_racing_for_the_grid_agree_with_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let points = shell(&mut rng, 1000);
        let (m, c) = motions(&mut rng, 1, 4.0, 8.0)[0];
        let want = brute(&points, &m, &c);
        let tree = PointTree::new(&points);
        let (a, b) = rayon::join(|| tree.sum_nearest(&m, &c), || tree.sum_nearest(&m, &c));
        for got in [a, b, tree.sum_nearest(&m, &c)] {
            assert!((got - want).abs() <= 1e-12 * want, "{got} vs {want}");
        }
    }

    /// Two trees over `points`: one with its grid built, and one that answers with the kd-tree alone, as
    /// while another thread builds the grid.
    fn with_and_without_grid(points: &[Vector3<f64>]) -> (PointTree, PointTree) {
        let with_grid = PointTree::new(points);
        assert!(with_grid.grid().is_some());
        let tree_only = PointTree::new(points);
        tree_only.building.store(true, Ordering::Release);
        (with_grid, tree_only)
    }

    #[test]
    fn the_sum_is_bitwise_the_same_with_and_without_the_grid() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let points = shell(&mut rng, 1200);
        let (with_grid, tree_only) = with_and_without_grid(&points);
        for (m, c) in [motions(&mut rng, 6, 4.0, 8.0), motions(&mut rng, 3, 30.0, 60.0)].concat() {
            let (a, b) = (with_grid.sum_nearest(&m, &c), tree_only.sum_nearest(&m, &c));
            assert_eq!(a.to_bits(), b.to_bits(), "{a} vs {b}");
        }
        assert!(tree_only.grid.get().is_none());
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
