//! A uniform grid whose cells list every point that can be the nearest neighbour of a query in the cell.
//!
//! Each point p claims the cells that its Voronoi region may meet within a reach: those within the reach of
//! p that none of p's nearest points r rules out. r rules p out of a cell when r is nearer than p at all 8
//! corners, by a margin far above rounding (the difference of squared distances is affine in the query, so
//! the corners decide). The nearest neighbour of any query q is never ruled out of q's cell, so each list
//! is a superset of the possible answers, and a scan of it is exact. The claimed cells are found row by row
//! (see [`RowRuns`]). A cell keeps its list only if every query in it has its nearest point within the
//! reach, so that all possible answers have claimed it; queries elsewhere get no answer here.

use super::knn::KdIndex;

/// How many nearest points each point is tested against for dominance.
const REFS: usize = 24;
/// The cell side, in mean nearest-neighbour spacings of the points.
const CELL_SPACINGS: f64 = 2.0;
/// How far from the points the lists reach, as a fraction of the bounding-box diagonal.
const REACH_DIAGONALS: f64 = 0.15;
/// The reach is at least this many cells.
const MIN_REACH_CELLS: f64 = 4.0;
/// At most this many cells: coarser cells for sparse or far-spread point sets.
const MAX_CELLS: f64 = (1u32 << 20) as f64;
/// No grid when its cells would be coarser than this many times `CELL_SPACINGS` spacings. A list holds
/// about the square of this factor more points than on fine cells: on a 540,000-vertex mesh (which needs
/// 4.8) a grid query then costs as much as the kd-tree's, while the grid takes 6–16 s and 450 MB to build;
/// on a 135,000-vertex one (2.4) it is still 2–3 times faster than the kd-tree, for 1.6 s.
const MAX_COARSENING: f64 = 4.0;

/// Candidate lists on a uniform grid, in compressed rows.
#[derive(Debug)]
pub struct CandidateGrid {
    /// The corner of cell (0, 0, 0).
    origin: [f64; 3],
    /// 1 / cell side.
    inv_h: f64,
    /// Cells per axis, as floats for the bounds test.
    dims: [f64; 3],
    /// Index strides of y and z.
    strides: [u32; 2],
    /// For each cell, the start of its list in `ids`; one more entry for a last empty cell that stands for
    /// every query outside the grid.
    starts: Vec<u32>,
    /// The lists: indices into `points`.
    ids: Vec<u32>,
    /// The distinct points.
    points: Vec<[f64; 3]>,
}

impl CandidateGrid {
    /// Builds the lists over the distinct points of `points`, whose mean nearest-neighbour spacing (between
    /// distinct points) is `spacing`, which must be positive; `None` when the cells would have to be coarser
    /// than [`MAX_COARSENING`] allows (so many points that a kd-tree answers as fast).
    pub fn new(points: &[[f64; 3]], spacing: f64) -> Option<Self> {
        let points = distinct(points);
        let layout = Layout::new(&points, spacing);
        if layout.h > MAX_COARSENING * CELL_SPACINGS * spacing {
            return None;
        }
        let pairs = claims(&points, &layout);
        let (starts, ids) = complete_lists(&points, &pairs, &layout);
        Some(CandidateGrid {
            origin: layout.origin,
            inv_h: 1.0 / layout.h,
            dims: layout.dims.map(|d| d as f64),
            strides: [layout.dims[0] as u32, (layout.dims[0] * layout.dims[1]) as u32],
            starts,
            ids,
            points,
        })
    }

    /// The squared distance from `q` to the nearest point, or infinity when `q`'s cell has no list.
    #[inline]
    pub fn nearest_sq(&self, q: &[f64; 3]) -> f64 {
        self.nearest_by(q, |p| dist_sq(p, q))
    }

    /// The least `cost` over the points listed in `q`'s cell (every point that can be nearest to `q`), or
    /// infinity when the cell has no list.
    #[inline]
    pub fn nearest_by(&self, q: &[f64; 3], cost: impl Fn(&[f64; 3]) -> f64) -> f64 {
        let cell = self.cell(q);
        let list = &self.ids[self.starts[cell] as usize..self.starts[cell + 1] as usize];
        let mut best = f64::INFINITY;
        for &i in list {
            let d = cost(&self.points[i as usize]);
            if d < best {
                best = d;
            }
        }
        best
    }

    /// The index of the cell holding `q`, or of the empty cell past the grid when `q` is outside.
    #[inline]
    fn cell(&self, q: &[f64; 3]) -> usize {
        let axis = |d: usize| (q[d] - self.origin[d]) * self.inv_h;
        let f = [axis(0), axis(1), axis(2)];
        let inside = |d: usize| f[d] >= 0.0 && f[d] < self.dims[d];
        if inside(0) && inside(1) && inside(2) {
            // In range, so the truncating casts are floors and fit in u32.
            (f[0] as u32 + self.strides[0] * f[1] as u32 + self.strides[1] * f[2] as u32) as usize
        } else {
            self.starts.len() - 2
        }
    }
}

/// The grid's geometry.
struct Layout {
    origin: [f64; 3],
    h: f64,
    dims: [usize; 3],
    /// How far from a point its lists reach.
    reach: f64,
    /// The margin of the dominance tests, far above the rounding of their terms.
    eps: f64,
}

impl Layout {
    /// A grid over the points' box grown by the reach, with cells of about `CELL_SPACINGS` spacings.
    fn new(points: &[[f64; 3]], spacing: f64) -> Self {
        let (lo, hi) = bounds(points);
        let diagonal = dist_sq(&lo, &hi).sqrt();
        let mut h = CELL_SPACINGS * spacing;
        let mut reach = (REACH_DIAGONALS * diagonal).max(MIN_REACH_CELLS * h);
        let volume =
            |h: f64, reach: f64| (0..3).map(|d| (hi[d] - lo[d] + 2.0 * reach) / h + 1.0).product::<f64>();
        while volume(h, reach) > MAX_CELLS {
            h *= 1.25;
            reach = reach.max(MIN_REACH_CELLS * h);
        }
        let origin = [0, 1, 2].map(|d| lo[d] - reach);
        let dims = [0, 1, 2].map(|d| ((hi[d] - lo[d] + 2.0 * reach) / h) as usize + 1);
        let scale = (0..3).map(|d| lo[d].abs().max(hi[d].abs()) + reach).fold(0.0, f64::max);
        Layout { origin, h, dims, reach, eps: 1e-9 * scale * scale }
    }

    /// The number of cells.
    fn len(&self) -> usize {
        self.dims.iter().product()
    }

    /// The integer coordinates of the cell holding `p` (clamped into the grid).
    fn cell_of(&self, p: &[f64; 3]) -> [usize; 3] {
        [0, 1, 2].map(|d| (((p[d] - self.origin[d]) / self.h).max(0.0) as usize).min(self.dims[d] - 1))
    }

    /// The flat index of cell `c`.
    fn index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    /// The centre of cell `c`.
    fn centre(&self, c: [usize; 3]) -> [f64; 3] {
        [0, 1, 2].map(|d| self.origin[d] + (c[d] as f64 + 0.5) * self.h)
    }

    /// The centre of the cell with flat index `i`.
    fn centre_of_index(&self, i: usize) -> [f64; 3] {
        let (x, rest) = (i % self.dims[0], i / self.dims[0]);
        self.centre([x, rest % self.dims[1], rest / self.dims[1]])
    }
}

/// "Reference r is nearer than point p everywhere in the cell centred at c", as `k − c·w > 0`.
#[derive(Debug, Clone, Copy)]
struct Dominance {
    k: f64,
    w: [f64; 3],
}

impl Dominance {
    /// |x − p|² − |x − r|² = |p|² − |r|² − 2x·(p − r) is affine in x; its least value over the cell
    /// c ± h/2 is |p|² − |r|² − 2c·(p − r) − h·‖p − r‖₁, required to exceed `eps`.
    fn new(p: &[f64; 3], r: &[f64; 3], h: f64, eps: f64) -> Self {
        let d = [p[0] - r[0], p[1] - r[1], p[2] - r[2]];
        let k = dot(p, p) - dot(r, r) - h * (d[0].abs() + d[1].abs() + d[2].abs()) - eps;
        Dominance { k, w: d.map(|v| 2.0 * v) }
    }
}

/// The (cell, point) pairs of the cells that each point claims, testing it against its `REFS` nearest
/// points (found with a [`KdIndex`]; see [`claim`]).
fn claims(points: &[[f64; 3]], layout: &Layout) -> Vec<(u32, u32)> {
    let index = KdIndex::new(points);
    let [x, y, z] = layout.dims;
    let mut seen = vec![u32::MAX; (x * y).max(y * z).max(z * x)];
    let (mut pairs, mut queue, mut near, mut tests) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (i, p) in points.iter().enumerate() {
        index.nearest(i, REFS, &mut near);
        tests.clear();
        tests.extend(near.iter().map(|&(_, r)| Dominance::new(p, &points[r as usize], layout.h, layout.eps)));
        let runs = RowRuns::new(p, &tests);
        claim(i as u32, &runs, layout, &mut seen, &mut queue, &mut pairs);
    }
    pairs
}

/// Appends (cell, `i`) for the cells that point `i` claims: those that no dominance test rules out and that
/// lie within the reach, found as runs along grid rows (see [`RowRuns`]).
///
/// Rows are visited by a flood fill from the point's own row over rows with a non-empty run. The cells that
/// meet the point's Voronoi region within the reach are face-connected (the region is convex) and all
/// pass, so their rows are 4-connected and all visited.
fn claim(
    i: u32,
    runs: &RowRuns,
    layout: &Layout,
    seen: &mut [u32],
    queue: &mut Vec<[usize; 2]>,
    pairs: &mut Vec<(u32, u32)>,
) {
    let [a, b, c] = runs.axes;
    let row_index = |r: [usize; 2]| r[1] * layout.dims[b] + r[0];
    let start = layout.cell_of(&runs.p);
    queue.clear();
    queue.push([start[b], start[c]]);
    seen[row_index([start[b], start[c]])] = i;
    let mut next = 0;
    while let Some(&row) = queue.get(next) {
        next += 1;
        let Some((lo, hi)) = runs.run(layout, row) else { continue };
        for ja in lo..=hi {
            let mut cell = [0; 3];
            (cell[a], cell[b], cell[c]) = (ja, row[0], row[1]);
            pairs.push((layout.index(cell) as u32, i));
        }
        for (k, axis) in [(0, b), (1, c)] {
            for v in [row[k].checked_sub(1), (row[k] + 1 < layout.dims[axis]).then_some(row[k] + 1)] {
                let Some(v) = v else { continue };
                let mut nb = row;
                nb[k] = v;
                if seen[row_index(nb)] != i {
                    seen[row_index(nb)] = i;
                    queue.push(nb);
                }
            }
        }
    }
}

/// A point's dominance tests solved for the cell centre's coordinate along one axis, `a`, so that each grid
/// row (fixed centre coordinates cb, cc on the other two axes) gets its run of passing cells directly.
///
/// A test rules a cell out when k − ca·wa − cb·wb − cc·wc > 0; for wa ≠ 0 that is a bound
/// ca ≥ or ≤ (k − cb·wb − cc·wc) / wa, kept as the coefficients (k, wb, wc) / wa. The passing centres are
/// the grid points inside a convex set (the tests are half-spaces, the reach a convex bound), so each row's
/// run is an interval. The axis is the one on which the tests' normals are shortest: the surface normal,
/// roughly, along which the claimed cells stretch, so that rows are few.
struct RowRuns {
    p: [f64; 3],
    /// The run axis, then the two row axes.
    axes: [usize; 3],
    /// Tests with wa > 0: lower bounds on ca.
    lower: Vec<[f64; 3]>,
    /// Tests with wa < 0: upper bounds on ca.
    upper: Vec<[f64; 3]>,
    /// Tests with wa = 0, which rule out whole rows.
    flat: Vec<Dominance>,
}

impl RowRuns {
    /// The tests of point `p`, solved along the axis on which their normals are shortest.
    fn new(p: &[f64; 3], tests: &[Dominance]) -> Self {
        let spread = |d: usize| tests.iter().map(|t| t.w[d].abs()).sum::<f64>();
        let a = (0..3).min_by(|&x, &y| spread(x).total_cmp(&spread(y))).unwrap_or(0);
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        let mut runs =
            RowRuns { p: *p, axes: [a, b, c], lower: Vec::new(), upper: Vec::new(), flat: Vec::new() };
        for t in tests {
            let wa = t.w[a];
            if wa == 0.0 {
                runs.flat.push(*t);
            } else {
                let bound = [t.k / wa, t.w[b] / wa, t.w[c] / wa];
                if wa > 0.0 {
                    runs.lower.push(bound)
                } else {
                    runs.upper.push(bound)
                }
            }
        }
        runs
    }

    /// The first and last cell index along the run axis of the passing cells of `row` (cell indices along
    /// the two row axes); `None` if there are none.
    fn run(&self, layout: &Layout, row: [usize; 2]) -> Option<(usize, usize)> {
        let [a, b, c] = self.axes;
        let h = layout.h;
        let cb = layout.origin[b] + (row[0] as f64 + 0.5) * h;
        let cc = layout.origin[c] + (row[1] as f64 + 0.5) * h;
        let gap = |d: usize, cd: f64| ((self.p[d] - cd).abs() - 0.5 * h).max(0.0);
        let rest = layout.reach * layout.reach - gap(b, cb).powi(2) - gap(c, cc).powi(2);
        if rest < 0.0 || self.flat.iter().any(|t| t.k - cb * t.w[b] - cc * t.w[c] > 0.0) {
            return None;
        }
        let half = 0.5 * h + rest.sqrt();
        let bound = |t: &[f64; 3]| t[0] - cb * t[1] - cc * t[2];
        let (mut lo, mut hi) = (self.p[a] - half, self.p[a] + half);
        for t in &self.lower {
            let v = bound(t);
            if v > lo {
                lo = v;
            }
        }
        for t in &self.upper {
            let v = bound(t);
            if v < hi {
                hi = v;
            }
        }
        // Cells j whose centre origin + (j + 0.5)·h lies in [lo, hi], within 0..dims.
        let (first, last) = ((lo - layout.origin[a]) / h - 0.5, (hi - layout.origin[a]) / h - 0.5);
        let top = layout.dims[a] as f64 - 1.0;
        if !(first <= last && last >= 0.0 && first <= top) {
            return None;
        }
        let (first, last) = (ceil_non_negative(first.max(0.0)), last.min(top) as usize);
        (first <= last).then_some((first, last))
    }
}

/// The lists of the cells whose every query has its nearest point within the reach, in compressed rows
/// with one extra empty row for queries outside the grid.
fn complete_lists(points: &[[f64; 3]], pairs: &[(u32, u32)], layout: &Layout) -> (Vec<u32>, Vec<u32>) {
    let (mut starts, mut ids) = compressed_rows(layout.len(), pairs);
    let half_diagonal = 0.5 * layout.h * 3f64.sqrt();
    let limit = layout.reach * (1.0 - 1e-9);
    let mut kept = 0;
    for cell in 0..layout.len() {
        let (a, b) = (starts[cell] as usize, starts[cell + 1] as usize);
        let c = layout.centre_of_index(cell);
        let nearest =
            ids[a..b].iter().map(|&i| dist_sq(&points[i as usize], &c)).fold(f64::INFINITY, f64::min);
        starts[cell] = kept as u32;
        // Every query in the cell is within the half diagonal of the centre.
        if nearest.sqrt() + half_diagonal <= limit {
            ids.copy_within(a..b, kept);
            kept += b - a;
        }
    }
    starts[layout.len()] = kept as u32;
    starts.push(kept as u32);
    ids.truncate(kept);
    ids.shrink_to_fit();
    (starts, ids)
}

/// Groups `(row, value)` pairs by row: row starts (`rows` + 1 of them) and the values.
fn compressed_rows(rows: usize, pairs: &[(u32, u32)]) -> (Vec<u32>, Vec<u32>) {
    let mut starts = vec![0u32; rows + 1];
    for &(r, _) in pairs {
        starts[r as usize + 1] += 1;
    }
    for r in 0..rows {
        starts[r + 1] += starts[r];
    }
    let mut fill = starts.clone();
    let mut values = vec![0u32; pairs.len()];
    for &(r, v) in pairs {
        values[fill[r as usize] as usize] = v;
        fill[r as usize] += 1;
    }
    (starts, values)
}

/// The points without repeats, in their first-seen order.
fn distinct(points: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let key = |p: &[f64; 3]| p.map(f64::to_bits);
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_unstable_by_key(|&i| (key(&points[i]), i));
    order.dedup_by_key(|i| key(&points[*i]));
    order.sort_unstable();
    order.into_iter().map(|i| points[i]).collect()
}

/// ⌈x⌉ for x ≥ 0 (casts truncate, so this avoids a libm call on baseline x86-64).
fn ceil_non_negative(x: f64) -> usize {
    let t = x as usize;
    t + usize::from((t as f64) < x)
}

/// The componentwise minimum and maximum.
pub(super) fn bounds(points: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in points {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (lo, hi)
}

/// a · b.
fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// |a − b|².
pub(super) fn dist_sq(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn brute_sq(points: &[[f64; 3]], q: &[f64; 3]) -> f64 {
        points.iter().map(|p| dist_sq(p, q)).fold(f64::INFINITY, f64::min)
    }

    /// A bumpy closed surface: points on a sphere of radius 40 mm, pushed out by up to 4 mm.
    fn surface(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f64; 3]> {
        (0..n)
            .map(|_| {
                let (u, v): (f64, f64) =
                    (rng.random_range(-1.0..1.0), rng.random_range(0.0..std::f64::consts::TAU));
                let r = 40.0 + 4.0 * (3.0 * v).sin() * u;
                let s = (1.0 - u * u).sqrt();
                [r * s * v.cos(), r * s * v.sin(), r * u]
            })
            .collect()
    }

    /// Asserts that the grid's answer for `q`, if any, is the exact nearest squared distance; returns
    /// whether it answered.
    fn answers_exactly(grid: &CandidateGrid, points: &[[f64; 3]], q: &[f64; 3]) -> bool {
        let got = grid.nearest_sq(q);
        if got.is_finite() {
            assert_eq!(got, brute_sq(points, q), "query {q:?}");
        }
        got.is_finite()
    }

    #[test]
    fn lists_hold_the_nearest_point_of_every_query_in_their_cell() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // A lattice's equal coordinates give tests that rule out whole rows, and many ties.
        let lattice: Vec<[f64; 3]> = (0..1000)
            .map(|i| [(i % 10) as f64, ((i / 10) % 10) as f64, (i / 100) as f64].map(|v| 3.0 * v))
            .collect();
        for (points, spacing) in [(surface(&mut rng, 1200), 2.0), (lattice, 3.0)] {
            let grid = CandidateGrid::new(&points, spacing).unwrap();
            // Near the points (as good estimates put their queries) nearly every query has an answer.
            let mut answered = 0;
            for _ in 0..4000 {
                let p = points[rng.random_range(0..points.len())];
                let q = p.map(|v| v + rng.random_range(-6.0..6.0));
                answered += usize::from(answers_exactly(&grid, &points, &q));
            }
            assert!(answered > 3900, "{answered} of 4000 near queries answered");
            // Anywhere in and around the grid, including queries exactly on cell faces, edges and corners.
            let h = 1.0 / grid.inv_h;
            for _ in 0..4000 {
                let q = [0, 1, 2].map(|_| rng.random_range(-70.0..70.0));
                let on_corner = [0, 1, 2].map(|d| grid.origin[d] + ((q[d] - grid.origin[d]) / h).round() * h);
                answers_exactly(&grid, &points, &q);
                answers_exactly(&grid, &points, &on_corner);
                answers_exactly(&grid, &points, &[on_corner[0], q[1], q[2]]);
            }
        }
    }

    #[test]
    fn far_queries_get_no_answer_and_repeats_are_dropped() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let points = surface(&mut rng, 500);
        let doubled: Vec<[f64; 3]> = points.iter().flat_map(|&p| [p, p]).collect();
        let grid = CandidateGrid::new(&doubled, 2.0).unwrap();
        assert_eq!(grid.points.len(), points.len());
        for q in [[0.0, 0.0, 500.0], [-300.0, 0.0, 0.0], [f64::NAN, 0.0, 0.0], [0.0, f64::INFINITY, 0.0]] {
            assert_eq!(grid.nearest_sq(&q), f64::INFINITY, "{q:?}");
        }
        // The centre of the sphere is farther than the reach from every point.
        assert_eq!(grid.nearest_sq(&[0.0, 0.0, 0.0]), f64::INFINITY);
    }
}
