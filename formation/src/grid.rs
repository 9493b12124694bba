//! The spatial indexes a step uses, in one place: the members by grid cell
//! ([`NeighbourGrid`], built by the reference simulator and the
//! coordinator, whose order the coordinator publishes), the search of a
//! published order ([`near_in_order`], a robot process's side), and the
//! obstacles by grid cell ([`ObstacleGrid`], built at compile time). Each
//! gives exactly the candidates a full scan would keep, in the scan's
//! order, so the result of a step does not depend on which is used. The
//! fourth, [`SpacingGrid`], keeps random start positions apart while they
//! are drawn.

use crate::dynamics::Snapshot;
use nalgebra::Vector2;
use std::collections::HashMap;

/// A uniform grid over the members' positions with cells a little larger
/// than the robot-robot cut-off, so that every member within the cut-off of
/// a robot lies in the 3 x 3 cells around it. Built once per tick by the
/// reference simulator; it turns the all-pairs O(N^2) repulsion into O(N)
/// for spread-out robots without changing a single bit of the result
/// ([`crate::dynamics::Model::robot_forces_among`]).
#[derive(Debug, Default, Clone)]
pub struct NeighbourGrid {
    cell: f64,
    /// `(cell x, cell y, slot)`, sorted.
    entries: Vec<(i64, i64, usize)>,
}

impl NeighbourGrid {
    /// The cell size for a cut-off: 1e-6 wider, so that a pair within the
    /// cut-off differs by less than one cell in each coordinate even after
    /// rounding of `x / cell`.
    pub fn cell_size(cutoff: f64) -> f64 {
        cutoff * (1.0 + 1e-6)
    }

    /// Rebuilds the grid over the members of `snap` for cut-off `cutoff`
    /// (m, > 0).
    pub fn rebuild<S: Snapshot + ?Sized>(&mut self, snap: &S, cutoff: f64) {
        self.cell = Self::cell_size(cutoff);
        self.entries.clear();
        for j in 0..snap.slots() {
            if let Some(s) = snap.robot(j) {
                let (cx, cy) = self.cell_of(s.pos);
                self.entries.push((cx, cy, j));
            }
        }
        self.entries.sort_unstable();
    }

    fn cell_of(&self, p: Vector2<f64>) -> (i64, i64) {
        cell_of(self.cell, p)
    }

    /// The members in grid order, `(cell x, cell y, slot)` sorted: what the
    /// coordinator publishes so robots can use [`near_in_order`].
    pub fn ranked(&self) -> &[(i64, i64, usize)] {
        &self.entries
    }

    /// The members in the 3 x 3 cells around `p`, in ascending slot order,
    /// into `out` (cleared first).
    pub fn near(&self, p: Vector2<f64>, out: &mut Vec<usize>) {
        out.clear();
        let (cx, cy) = self.cell_of(p);
        for x in cx.saturating_sub(1)..=cx.saturating_add(1) {
            let lo = self
                .entries
                .partition_point(|&(ex, ey, _)| (ex, ey) < (x, cy.saturating_sub(1)));
            let hi = self
                .entries
                .partition_point(|&(ex, ey, _)| (ex, ey) <= (x, cy.saturating_add(1)));
            out.extend(self.entries[lo..hi].iter().map(|e| e.2));
        }
        out.sort_unstable();
    }
}

/// A uniform grid over the obstacles' reach boxes (each obstacle's
/// bounding box grown by the obstacle cut-off): cell `c` lists, in
/// ascending order, every obstacle whose box meets the cell. A robot reads
/// its own cell's list and checks only those boxes.
///
/// Exact: cells are `floor((v - origin) / cell)` per axis, and correctly
/// rounded subtraction and division never reverse an order, so a point
/// inside a box lies in a cell between the cells of the box's corners,
/// which all list the obstacle. The sum over the list is therefore the sum
/// over the scan's obstacles in the scan's order.
///
/// Built at compile time. With 2044 obstacles at N = 256 it took the
/// reference from 263 to 327 ticks/s and the multi-process run from
/// 169-185 to 212-250; with the stress scenarios' 44 obstacles the change
/// was not measurable.
#[derive(Debug, Clone, Default)]
pub(crate) struct ObstacleGrid {
    origin: [f64; 2],
    cell: f64,
    dims: [usize; 2],
    /// Cell `c`'s obstacles are `ids[starts[c]..starts[c + 1]]`.
    starts: Vec<u32>,
    ids: Vec<u32>,
    /// Every obstacle, given to every query: for a handful of obstacles
    /// (a scan is as cheap), or boxes no grid can hold (a span beyond
    /// `f64::MAX`).
    all: Vec<u32>,
}

/// At most this many cells per axis (wider spans get wider cells): the
/// grid is private memory in every robot process (at most 17 KiB of cell
/// starts, plus the lists).
const OBSTACLE_GRID_MAX_DIM: usize = 64;

/// At most this many list entries in all (cells get wider until they fit;
/// 256 KiB).
const OBSTACLE_GRID_MAX_ENTRIES: u64 = 1 << 16;

/// Up to this many obstacles, no grid: every robot checks every box.
const OBSTACLE_GRID_MIN_OBSTACLES: usize = 4;

impl ObstacleGrid {
    /// A grid with cells at least `cell` (m) wide over `boxes`
    /// (`[x0, y0, x1, y1]`); empty if there are none.
    pub(crate) fn new(boxes: &[[f64; 4]], cell: f64) -> ObstacleGrid {
        let lo = |k: usize| boxes.iter().map(|b| b[k]).fold(f64::INFINITY, f64::min);
        let hi = |k: usize| boxes.iter().map(|b| b[k]).fold(f64::NEG_INFINITY, f64::max);
        let origin = [lo(0), lo(1)];
        let top = [hi(2), hi(3)];
        let span = [top[0] - origin[0], top[1] - origin[1]];
        if boxes.is_empty() {
            return ObstacleGrid::default();
        }
        if boxes.len() <= OBSTACLE_GRID_MIN_OBSTACLES
            || boxes.len() > u32::MAX as usize
            || !span.iter().all(|v| v.is_finite())
        {
            return ObstacleGrid {
                all: (0..boxes.len()).map(|k| k as u32).collect(),
                ..ObstacleGrid::default()
            };
        }
        let max_dim = OBSTACLE_GRID_MAX_DIM as f64;
        let mut cell = [cell, span[0] / max_dim, span[1] / max_dim, 1e-6]
            .into_iter()
            .filter(|c| c.is_finite())
            .fold(0.0, f64::max);
        // Widen the cells until the lists fit, counting before allocating.
        let mut g = ObstacleGrid::layout(origin, top, cell);
        while g.entries(boxes) > OBSTACLE_GRID_MAX_ENTRIES
            && g.dims != [1, 1]
            && (cell * 2.0).is_finite()
        {
            cell *= 2.0;
            g = ObstacleGrid::layout(origin, top, cell);
        }
        g.fill(boxes);
        g
    }

    /// Origin, cell and dimensions; no lists yet. Every box lies within
    /// `[origin, top]`, so (monotone rounding) its cells lie within
    /// `[0, axis(top)]`, which is at most about `OBSTACLE_GRID_MAX_DIM`.
    fn layout(origin: [f64; 2], top: [f64; 2], cell: f64) -> ObstacleGrid {
        let mut g = ObstacleGrid {
            origin,
            cell,
            ..ObstacleGrid::default()
        };
        g.dims = [0, 1].map(|k| g.axis(k, top[k]).clamp(0, 1 << 20) as usize + 1);
        g
    }

    /// The cells of box `b`, per axis.
    fn range(
        &self,
        b: &[f64; 4],
    ) -> (
        std::ops::RangeInclusive<usize>,
        std::ops::RangeInclusive<usize>,
    ) {
        let c = |k: usize, v: f64| self.axis(k, v).clamp(0, self.dims[k] as i64 - 1) as usize;
        (c(0, b[0])..=c(0, b[2]), c(1, b[1])..=c(1, b[3]))
    }

    /// How many list entries `boxes` would take.
    fn entries(&self, boxes: &[[f64; 4]]) -> u64 {
        boxes
            .iter()
            .map(|b| {
                let (xs, ys) = self.range(b);
                (xs.count() as u64) * (ys.count() as u64)
            })
            .fold(0u64, u64::saturating_add)
    }

    fn fill(&mut self, boxes: &[[f64; 4]]) {
        let cells = self.dims[0] * self.dims[1];
        let mut starts = vec![0u32; cells + 1];
        for b in boxes {
            let (xs, ys) = self.range(b);
            for x in xs {
                for y in ys.clone() {
                    starts[x * self.dims[1] + y + 1] += 1;
                }
            }
        }
        for c in 1..=cells {
            starts[c] += starts[c - 1];
        }
        let mut next = starts.clone();
        let mut ids = vec![0u32; starts[cells] as usize];
        for (k, b) in boxes.iter().enumerate() {
            let (xs, ys) = self.range(b);
            for x in xs {
                for y in ys.clone() {
                    let c = x * self.dims[1] + y;
                    ids[next[c] as usize] = k as u32;
                    next[c] += 1;
                }
            }
        }
        self.starts = starts;
        self.ids = ids;
    }

    /// The cell coordinate of `v` on axis `k` (unclamped).
    #[inline]
    fn axis(&self, k: usize, v: f64) -> i64 {
        floor_i64((v - self.origin[k]) / self.cell)
    }

    /// The obstacles whose reach box may hold `q`, ascending (empty
    /// outside the grid, where no box reaches).
    #[inline]
    pub(crate) fn candidates(&self, q: Vector2<f64>) -> &[u32] {
        if !self.all.is_empty() {
            return &self.all;
        }
        let (x, y) = (self.axis(0, q.x), self.axis(1, q.y));
        if x < 0 || y < 0 || x >= self.dims[0] as i64 || y >= self.dims[1] as i64 {
            return &[];
        }
        let c = x as usize * self.dims[1] + y as usize;
        &self.ids[self.starts[c] as usize..self.starts[c + 1] as usize]
    }
}

/// Where [`near_in_order`]'s three searches (one per grid column) ended
/// last time; start with `SearchHint::default()`, keep one per robot.
#[derive(Debug, Clone, Default)]
pub struct SearchHint([usize; 3]);

impl SearchHint {
    /// A hint that starts the three searches at these ranks (any values,
    /// also past the end: the result is the same, only the reads differ).
    pub fn from_ranks(ranks: [usize; 3]) -> SearchHint {
        SearchHint(ranks)
    }
}

/// The first `k < len` with `ranked(k) >= key` (or `len`), for `ranked`
/// ascending over `0..len`: galloping from `hint`, then a binary search in
/// the bracket found. The answer is the same for every `hint`.
fn lower_bound_from<K: Ord>(
    ranked: &impl Fn(usize) -> K,
    len: usize,
    key: K,
    hint: usize,
) -> usize {
    let h = hint.min(len);
    // Bracket the answer in (a, b]: every k < a has ranked(k) < key, and
    // b == len or ranked(b) >= key.
    let (mut a, mut b);
    if h < len && ranked(h) < key {
        // Forward: the answer is above h.
        a = h + 1;
        let mut step = 1;
        loop {
            let probe = h.saturating_add(step);
            if probe >= len {
                b = len;
                break;
            }
            if ranked(probe) >= key {
                b = probe;
                break;
            }
            a = probe + 1;
            step *= 2;
        }
    } else {
        // Backward: the answer is at h or below.
        b = h;
        a = 0;
        let mut step = 1;
        while step <= h {
            let probe = h - step;
            if ranked(probe) < key {
                a = probe + 1;
                break;
            }
            b = probe;
            step *= 2;
        }
    }
    while a < b {
        let mid = a + (b - a) / 2;
        if ranked(mid) < key {
            a = mid + 1;
        } else {
            b = mid;
        }
    }
    a
}

fn cell_of(cell: f64, p: Vector2<f64>) -> (i64, i64) {
    (floor_i64(p.x / cell), floor_i64(p.y / cell))
}

/// `v.floor() as i64` without a libm call (x86-64's baseline has no
/// rounding instruction; `floor` was 2.6 % of the run at N = 1024).
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// The grid cell of `p` for a cut-off (see [`NeighbourGrid::cell_size`]).
pub fn grid_cell(cutoff: f64, p: Vector2<f64>) -> (i64, i64) {
    cell_of(NeighbourGrid::cell_size(cutoff), p)
}

/// The members near `p` (in the 3 x 3 grid cells around it), in ascending
/// slot order, found by binary search in a grid order published by someone
/// else: `ranked(k)` is `(cell x, cell y, slot)` at rank `k < len` of a
/// [`NeighbourGrid`] built over `snap` with the same `cutoff`
/// ([`NeighbourGrid::ranked`]). The robot process's counterpart of
/// [`NeighbourGrid::near`]: O(log N) reads instead of a scan of every slot.
///
/// `hint` carries where each of the three searches ended last time: a
/// robot moves little between ticks, so a search that starts there (and
/// gallops outwards) reads a few ranks instead of log2 N. The ranks found
/// are the same from any hint, so the result does not depend on it.
///
/// Returns `false` (and leaves `out` unspecified) if what the search read
/// does not fit `snap`: ranks out of order, or a candidate that is not a
/// member or not in the cell published for it; the caller then scans.
pub fn near_in_order<S: Snapshot + ?Sized>(
    snap: &S,
    cutoff: f64,
    len: usize,
    ranked: impl Fn(usize) -> (i64, i64, usize),
    p: Vector2<f64>,
    out: &mut Vec<usize>,
    hint: &mut SearchHint,
) -> bool {
    out.clear();
    let cell = NeighbourGrid::cell_size(cutoff);
    let (cx, cy) = cell_of(cell, p);
    for (column, x) in (cx.saturating_sub(1)..=cx.saturating_add(1)).enumerate() {
        let lo = (x, cy.saturating_sub(1), 0);
        let hi = (x, cy.saturating_add(1), usize::MAX);
        // The first rank not below `lo`, then forward while within `hi`.
        let a = lower_bound_from(&ranked, len, lo, hint.0[column]);
        hint.0[column] = a;
        let mut prev = None;
        for k in a..len {
            let e = ranked(k);
            if e > hi {
                break;
            }
            if prev.is_some_and(|q| q >= e) {
                return false;
            }
            prev = Some(e);
            // The published cell must be the member's own.
            match snap.robot(e.2) {
                Some(s) if cell_of(cell, s.pos) == (e.0, e.1) => out.push(e.2),
                _ => return false,
            }
        }
    }
    out.sort_unstable();
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn inside(q: Vector2<f64>, b: &[f64; 4]) -> bool {
        q.x >= b[0] && q.y >= b[1] && q.x <= b[2] && q.y <= b[3]
    }

    fn boxes() -> impl Strategy<Value = Vec<[f64; 4]>> {
        prop::collection::vec(
            (-50.0f64..50.0, -50.0f64..50.0, 0.0f64..8.0, 0.0f64..8.0),
            0..40,
        )
        .prop_map(|v| {
            v.into_iter()
                .map(|(x, y, w, h)| [x, y, x + w, y + h])
                .collect()
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// Every box that holds a point is in the point's list, the list
        /// ascends, and a point outside the grid gets none: so the sum over
        /// the list is the scan's sum, bit for bit. Points are drawn
        /// anywhere and exactly on (and one ulp beside) every box edge.
        #[test]
        fn obstacle_grid_lists_every_box_that_holds_a_point(
            boxes in boxes(),
            cell in prop::sample::select(vec![1e-6, 0.01, 0.3, 1.5, 7.0, 1e3]),
            pts in prop::collection::vec((-70.0f64..70.0, -70.0f64..70.0), 50),
        ) {
            let g = ObstacleGrid::new(&boxes, cell);
            prop_assert!(g.ids.len() as u64 <= OBSTACLE_GRID_MAX_ENTRIES || g.dims == [1, 1]);
            let mut qs: Vec<Vector2<f64>> = pts.iter().map(|&(x, y)| Vector2::new(x, y)).collect();
            for b in &boxes {
                for &x in &[b[0], b[2]] {
                    for &y in &[b[1], b[3]] {
                        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
                            let nudge = |v: f64, d: f64| if d > 0.0 { v.next_up() } else if d < 0.0 { v.next_down() } else { v };
                            qs.push(Vector2::new(nudge(x, dx), nudge(y, dy)));
                        }
                    }
                }
            }
            for q in qs {
                let list = g.candidates(q);
                prop_assert!(list.windows(2).all(|w| w[0] < w[1]), "not ascending at {:?}", q);
                for (k, b) in boxes.iter().enumerate() {
                    if inside(q, b) {
                        prop_assert!(list.contains(&(k as u32)), "box {} = {:?} holds {:?}, list {:?}", k, b, q, list);
                    }
                }
            }
        }
    }

    #[test]
    fn obstacle_grid_of_nothing_or_of_unbounded_boxes() {
        let q = Vector2::new(1.0, 2.0);
        assert!(ObstacleGrid::new(&[], 1.0).candidates(q).is_empty());
        let g = ObstacleGrid::new(&[[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, f64::INFINITY, 1.0]], 1.0);
        assert_eq!(g.candidates(q), &[0, 1]);
        // Many wide boxes: cells grow until the lists fit.
        let wide = vec![[-1e4, -1e4, 1e4, 1e4]; 600];
        let g = ObstacleGrid::new(&wide, 0.5);
        assert!(g.ids.len() as u64 <= OBSTACLE_GRID_MAX_ENTRIES);
        assert_eq!(g.candidates(q).len(), 600);
        // A span beyond f64::MAX (valid obstacles near +-1e308): every
        // obstacle for every query, no panic.
        let mut far = vec![[0.0, 0.0, 1.0, 1.0]; 6];
        far.push([-1e308, 0.0, -1e308, 0.0]);
        far.push([1e308, 0.0, 1e308, 0.0]);
        let g = ObstacleGrid::new(&far, 1.0);
        assert_eq!(g.candidates(q).len(), 8);
        // A few obstacles: no grid, every box checked.
        let g = ObstacleGrid::new(&[[0.0, 0.0, 1.0, 1.0], [5.0, 5.0, 6.0, 6.0]], 1.0);
        assert_eq!(g.candidates(Vector2::new(100.0, 100.0)), &[0, 1]);
    }
}

/// Points placed one by one, by grid cell (cells a hair wider than the
/// separation, so every placed point closer than it lies in the 3 x 3 cells
/// around a candidate): the same test as against every placed point, in
/// O(1) per candidate instead of O(N), which keeps a robot process's
/// start-up from being O(N^2).
#[derive(Debug, Clone)]
pub struct SpacingGrid {
    sep: f64,
    cell: f64,
    cells: HashMap<(i64, i64), Vec<Vector2<f64>>>,
}

impl SpacingGrid {
    /// An empty grid for points at least `sep` apart.
    pub fn new(sep: f64) -> SpacingGrid {
        let cell = if sep > 0.0 { sep * (1.0 + 1e-6) } else { 1.0 };
        SpacingGrid {
            sep,
            cell,
            cells: HashMap::new(),
        }
    }

    fn key(&self, q: Vector2<f64>) -> (i64, i64) {
        (
            (q.x / self.cell).floor() as i64,
            (q.y / self.cell).floor() as i64,
        )
    }

    /// Whether a placed point is closer than the separation to `q`.
    pub fn crowded(&self, q: Vector2<f64>) -> bool {
        let (cx, cy) = self.key(q);
        // Saturating: a far-off point's key is clamped to the i64 range.
        let around = |c: i64| c.saturating_sub(1)..=c.saturating_add(1);
        around(cx).any(|gx| {
            around(cy).any(|gy| {
                self.cells
                    .get(&(gx, gy))
                    .is_some_and(|ps| ps.iter().any(|p| (p - q).norm() < self.sep))
            })
        })
    }

    /// Places `q`.
    pub fn insert(&mut self, q: Vector2<f64>) {
        let k = self.key(q);
        self.cells.entry(k).or_default().push(q);
    }
}
