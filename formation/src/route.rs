//! A route planner for the virtual agent: a polyline from a start to a goal
//! that keeps a chosen clearance from every obstacle.
//!
//! # Geometry
//!
//! Every obstacle is a set of *pieces* (segments; a point is a segment of
//! length zero) plus, for a polygon, its inside (even-odd, as in
//! [`crate::obstacle`]). The distance from a segment to a piece is exact
//! (zero when they touch or cross), and a segment with an end strictly inside
//! a polygon is at distance zero from it. [`visible`] demands the clearance
//! plus a relative margin of `1e-12`, so rounding never lets it accept a
//! segment that is closer than asked.
//!
//! # Planning at a clearance `delta`
//!
//! The graph's nodes are the start, the goal, and fans of points around
//! obstacle corners (convex polygon vertices, both ends of a segment, a
//! full circle around a point) at radius `delta / cos(step / 2) * (1 + 1e-6)`
//! with an angular step of at most 22.5 degrees, so a chord between two
//! neighbouring fan points keeps `delta` from their corner and the fan
//! follows the disc of radius `delta` closely (a route through a passage of
//! width `w` reaches a clearance within about 2 % of `w / 2`). Reflex
//! (concave) vertices get no nodes: a shortest path never bends there. Nodes
//! closer than `delta` to any obstacle are dropped. A* (Euclidean
//! heuristic, ties broken by node index) searches the graph, testing a
//! visibility edge only when it would improve a node's cost.
//!
//! # The route chosen
//!
//! Let `shortest` be the route at `robot_clearance` (none: the error
//! [`RouteError::Unreachable`], with a diagnosis of which end is enclosed by
//! which obstacles) and `detour` the route at `formation_clearance`, which
//! the formation follows undeformed.
//!
//! * If the detour exists and is at most `squeeze_penalty` longer than
//!   `shortest`, it is the route: no squeezing route can beat it, since none
//!   is shorter than `shortest`.
//! * Otherwise the *squeeze route* is the route at the largest clearance
//!   `delta*` in `[robot_clearance, formation_clearance]` (bisection to a
//!   relative `1e-6`) that is less than `squeeze_penalty` longer than
//!   `shortest`. Maximising the clearance centres the route in the tightest
//!   passage it uses, so the formation deforms as little as it can; the
//!   length condition keeps the widening from turning into a half detour
//!   that hugs the corners of a long wall instead of passing its gap.
//! * The detour is still taken if it is at most `squeeze_penalty` longer
//!   than that squeeze route: the penalty prices the squeeze actually
//!   made.
//!
//! For the wall with a 1 m gap in the tests, the squeeze route is the
//! straight line through the gap's centre, and the detour goes round a wall
//! end; the penalty decides between them.
//!
//! Each leg of the chosen route whose clearance is below
//! `formation_clearance` gets a *gate*: the point of the leg where its
//! clearance is smallest (the middle of that stretch when the minimum is
//! flat, as between two parallel walls), inserted as a waypoint. The
//! formation has to be deformed there. [`Route::squeezes`] says whether the
//! route's clearance is below `formation_clearance`.
//!
//! Everything is deterministic: the same input gives the same bits.

use crate::obstacle::{nearest_on_segment, Obstacle};
use nalgebra::Vector2;
use std::cmp::Ordering;
use std::collections::{BTreeSet, BinaryHeap, VecDeque};

type V = Vector2<f64>;

/// Relative margin `visible` adds to the clearance it tests.
const VIS_MARGIN: f64 = 1e-12;
/// Largest angle (rad) between neighbouring nodes around a corner.
const MAX_STEP: f64 = std::f64::consts::PI / 8.0;
/// Relative tolerance under which two pieces' distances count as a tie.
const TIE: f64 = 1e-9;
/// A waypoint this close (m) to a leg's end is not inserted as a gate.
const GATE_MIN_GAP: f64 = 1e-9;
/// Most bisection steps for the squeeze route's clearance.
const BISECTION_STEPS: usize = 30;
/// The bisection stops once its interval is below this, relative.
const BISECTION_TOL: f64 = 1e-6;

/// The route planner's and stall monitor's settings, compiled from the
/// scenario's `[route]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteSettings {
    /// Plan and follow a route (else: the paper's goal attraction).
    pub enabled: bool,
    /// The planner's clearances and bounds.
    pub params: RouteParams,
    /// The centre distance from a wall inside which the obstacle repulsion
    /// pushes harder than the FPF can pull (m): passages that leave less
    /// are avoided when another way exists.
    pub pull_clearance: f64,
    /// Ticks without progress before a replan or a stop.
    pub stall_ticks: u64,
    /// Progress (m) that counts within `stall_ticks`.
    pub stall_progress: f64,
    /// A robot within this (m) outside its ring is in place.
    pub stall_lag: f64,
    /// Replans before a stalled run stops.
    pub max_replans: u32,
}

/// Planner settings (all lengths in metres, all > 0 except
/// `squeeze_penalty >= 0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouteParams {
    /// Clearance one robot needs to pass (robot radius plus a margin). A
    /// route never comes closer than this to an obstacle; a passage narrower
    /// than twice this is impassable.
    pub robot_clearance: f64,
    /// Clearance the whole formation needs to pass undeformed (its ring
    /// radius plus a robot radius). `>= robot_clearance`.
    pub formation_clearance: f64,
    /// Length (m) charged for squeezing through a passage narrower than the
    /// formation, when comparing a squeezing route with a detour that keeps
    /// `formation_clearance`.
    pub squeeze_penalty: f64,
    /// Bound on the visibility graph's node count (the work is about
    /// nodes^2 x obstacles); more -> [`RouteError::TooComplex`].
    pub max_nodes: usize,
}

/// A planned route.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Waypoints from the start to the goal: `waypoints[0] == start` and the
    /// last `== goal`, bit for bit as given.
    pub waypoints: Vec<Vector2<f64>>,
    /// Which waypoints are gates (see the module docs), by index into
    /// `waypoints`, ascending.
    pub gates: Vec<usize>,
    /// The clearance the route keeps from every obstacle along its whole
    /// length (`>= robot_clearance`; `INFINITY` with no obstacles).
    pub clearance: f64,
    /// Total length of the polyline.
    pub length: f64,
    /// True when `clearance < formation_clearance`: the formation must
    /// deform to follow it.
    pub squeezes: bool,
}

/// Why no route was planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RouteError {
    /// The start point is within `robot_clearance` of (or inside) obstacle
    /// `obstacle`.
    #[error("{}", blocked_message("start", *.obstacle, *.clearance))]
    StartBlocked {
        /// Index of the nearest obstacle.
        obstacle: usize,
        /// Signed clearance from it (negative: inside it).
        clearance: f64,
    },
    /// The goal point is within `robot_clearance` of (or inside) obstacle
    /// `obstacle`.
    #[error("{}", blocked_message("goal", *.obstacle, *.clearance))]
    GoalBlocked {
        /// Index of the nearest obstacle.
        obstacle: usize,
        /// Signed clearance from it (negative: inside it).
        clearance: f64,
    },
    /// No route keeps `robot_clearance`.
    #[error("{}", unreachable_message(.enclosed, .by, *.gap, *.needed))]
    Unreachable {
        /// Which end is enclosed: `"goal"` or `"start"`.
        enclosed: &'static str,
        /// The obstacles around it, ascending.
        by: Vec<usize>,
        /// The widest gap between two of them that is still narrower than
        /// `needed`: (obstacle a, obstacle b, gap width), if any.
        gap: Option<(usize, usize, f64)>,
        /// The width a robot needs: `2 * robot_clearance`.
        needed: f64,
    },
    /// The map needs more than `max_nodes` graph nodes.
    #[error(
        "the route graph needs {nodes} nodes, more than the limit of {limit}: \
         simplify the map (fewer or simpler obstacles), raise the limit, \
         or set `route.enabled = false`"
    )]
    TooComplex {
        /// Nodes the map needs.
        nodes: usize,
        /// The limit (`max_nodes`).
        limit: usize,
    },
}

fn blocked_message(end: &str, obstacle: usize, clearance: f64) -> String {
    let place = if clearance < 0.0 {
        format!("is inside obstacles[{obstacle}]")
    } else {
        format!("is only {clearance:.3} m from obstacles[{obstacle}]")
    };
    format!(
        "the {end} {place}, closer than a robot's clearance allows: move the {end} away from it"
    )
}

fn unreachable_message(
    enclosed: &str,
    by: &[usize],
    gap: Option<(usize, usize, f64)>,
    needed: f64,
) -> String {
    let names: Vec<String> = by.iter().map(|i| format!("obstacles[{i}]")).collect();
    let around = if names.is_empty() {
        String::from("obstacles")
    } else {
        names.join(", ")
    };
    let why = match gap {
        Some((a, b, w)) => format!(
            "the widest gap between them, obstacles[{a}]-obstacles[{b}], is {w:.3} m, \
             narrower than a robot needs ({needed:.3} m)"
        ),
        None => format!("they leave no gap as wide as a robot needs ({needed:.3} m)"),
    };
    format!("the {enclosed} is enclosed by {around}: {why}; widen a gap or move the {enclosed}")
}

// ---------------------------------------------------------------------------
// Exact geometry.

/// Where a segment comes closest to something: the distance and the
/// interval `[lo, hi]` of segment parameters where it is attained.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Closest {
    dist: f64,
    lo: f64,
    hi: f64,
}

impl Closest {
    const FAR: Closest = Closest {
        dist: f64::INFINITY,
        lo: 0.0,
        hi: 0.0,
    };

    fn at(dist: f64, t: f64) -> Closest {
        Closest { dist, lo: t, hi: t }
    }

    /// The nearer of two; on a tie (within `TIE`) the span of both
    /// intervals when they meet (a flat edge and its end corner attain the
    /// same minimum), or the interval that starts first when they are apart.
    fn merge(self, o: Closest) -> Closest {
        if self.dist == f64::INFINITY {
            return o;
        }
        let tol = TIE * self.dist.min(o.dist);
        if o.dist < self.dist - tol {
            return o;
        }
        if self.dist < o.dist - tol {
            return self;
        }
        let dist = self.dist.min(o.dist);
        if self.lo.max(o.lo) <= self.hi.min(o.hi) {
            let (lo, hi) = (self.lo.min(o.lo), self.hi.max(o.hi));
            Closest { dist, lo, hi }
        } else if o.lo < self.lo {
            Closest { dist, ..o }
        } else {
            Closest { dist, ..self }
        }
    }

    fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
}

fn cross(u: V, w: V) -> f64 {
    u.x * w.y - u.y * w.x
}

/// The parameter of `q`'s projection on the line `a`-`b` (0 if `a == b`).
fn project(q: V, a: V, b: V) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 == 0.0 {
        0.0
    } else {
        (q - a).dot(&ab) / len2
    }
}

/// The point at parameter `t` of `a`-`b`, exactly `a` or `b` at the ends.
fn lerp(a: V, b: V, t: f64) -> V {
    if t <= 0.0 {
        a
    } else if t >= 1.0 {
        b
    } else {
        a + (b - a) * t
    }
}

fn point_segment(q: V, c: V, d: V) -> f64 {
    (q - nearest_on_segment(q, c, d)).norm()
}

fn opposite(x: f64, y: f64) -> bool {
    (x <= 0.0 && y >= 0.0) || (x >= 0.0 && y <= 0.0)
}

/// Where non-degenerate segments `a`-`b` and `c`-`d` touch or cross, as a
/// parameter on `a`-`b` (the first common point when they overlap).
fn crossing(a: V, b: V, c: V, d: V) -> Option<f64> {
    let (ab, cd) = (b - a, d - c);
    let (o1, o2) = (cross(ab, c - a), cross(ab, d - a));
    let (o3, o4) = (cross(cd, a - c), cross(cd, b - c));
    if !(opposite(o1, o2) && opposite(o3, o4)) {
        return None;
    }
    if o3 != o4 {
        return Some((o3 / (o3 - o4)).clamp(0.0, 1.0));
    }
    // Collinear: they meet where their parameter ranges overlap.
    let (uc, ud) = (project(c, a, b), project(d, a, b));
    let (lo, hi) = (uc.min(ud).max(0.0), uc.max(ud).min(1.0));
    (lo <= hi).then_some(lo)
}

/// Distance from segment `a`-`b` to piece `c`-`d`, and where on `a`-`b`.
fn piece_closest(a: V, b: V, c: V, d: V) -> Closest {
    if a == b {
        return Closest::at(point_segment(a, c, d), 0.0);
    }
    if c == d {
        let t = project(c, a, b).clamp(0.0, 1.0);
        return Closest::at((c - lerp(a, b, t)).norm(), t);
    }
    if let Some(t) = crossing(a, b, c, d) {
        return Closest::at(0.0, t);
    }
    let (tc, td) = (project(c, a, b), project(d, a, b));
    let (tc_in, td_in) = (tc.clamp(0.0, 1.0), td.clamp(0.0, 1.0));
    let candidates = [
        Closest::at(point_segment(a, c, d), 0.0),
        Closest::at(point_segment(b, c, d), 1.0),
        Closest::at((c - lerp(a, b, tc_in)).norm(), tc_in),
        Closest::at((d - lerp(a, b, td_in)).norm(), td_in),
    ];
    let mut best = candidates[0];
    for k in &candidates[1..] {
        if k.dist < best.dist {
            best = *k;
        }
    }
    let (ab, cd) = (b - a, d - c);
    let parallel = cross(ab, cd).abs() <= 1e-12 * ab.norm() * cd.norm();
    let (lo, hi) = (tc.min(td).max(0.0), tc.max(td).min(1.0));
    if parallel && lo <= hi {
        // Parallel and side by side: the distance is flat over the overlap.
        best.lo = lo;
        best.hi = hi;
    }
    best
}

/// Even-odd test, as in [`Obstacle::nearest`].
fn inside_ring(ring: &[V], q: V) -> bool {
    let n = ring.len();
    let mut inside = false;
    for i in 0..n {
        let (a, b) = (ring[i], ring[(i + 1) % n]);
        if (a.y > q.y) != (b.y > q.y) {
            let x = a.x + (q.y - a.y) / (b.y - a.y) * (b.x - a.x);
            if q.x < x {
                inside = !inside;
            }
        }
    }
    inside
}

fn v2(p: [f64; 2]) -> V {
    V::new(p[0], p[1])
}

/// The line through a segment, for a second, sharper pruning test: a long
/// diagonal segment's box overlaps most boxes, its line misses most.
#[derive(Debug, Clone, Copy)]
struct Line {
    a: V,
    /// Unit direction (zero for a point).
    u: V,
}

impl Line {
    fn new(a: V, b: V) -> Line {
        let d = b - a;
        let len = d.norm();
        let u = if len > 0.0 { d / len } else { V::zeros() };
        Line { a, u }
    }

    /// Whether all of box `r` lies farther than `need` on one side of the
    /// line (so farther than `need` from the segment too).
    fn misses(&self, r: &Aabb, need: f64) -> bool {
        if self.u == V::zeros() {
            return false;
        }
        let side = |x: f64, y: f64| self.u.x * (y - self.a.y) - self.u.y * (x - self.a.x);
        let s = [
            side(r.x0, r.y0),
            side(r.x1, r.y0),
            side(r.x0, r.y1),
            side(r.x1, r.y1),
        ];
        s.iter().all(|&d| d > need) || s.iter().all(|&d| d < -need)
    }
}

/// An obstacle prepared for distance queries.
#[derive(Debug, Clone)]
struct Shape {
    /// Boundary pieces.
    pieces: Vec<(V, V)>,
    /// Polygon rings (none for points and segments, two for a passage).
    rings: Vec<Vec<V>>,
    /// Bounding box.
    bounds: Aabb,
}

/// An axis-aligned box, in plain numbers: the pruning test runs for every
/// obstacle and every segment tested, so it avoids generic vector code.
#[derive(Debug, Clone, Copy)]
struct Aabb {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        x0: f64::INFINITY,
        y0: f64::INFINITY,
        x1: f64::NEG_INFINITY,
        y1: f64::NEG_INFINITY,
    };

    /// The box of segment `a`-`b`.
    fn of(a: V, b: V) -> Aabb {
        Aabb {
            x0: a.x.min(b.x),
            y0: a.y.min(b.y),
            x1: a.x.max(b.x),
            y1: a.y.max(b.y),
        }
    }

    fn join(&self, o: &Aabb) -> Aabb {
        Aabb {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }

    /// The larger of the two axis gaps: a lower bound on the distance
    /// between anything in the two boxes.
    fn gap(&self, o: &Aabb) -> f64 {
        let gx = (self.x0 - o.x1).max(o.x0 - self.x1);
        let gy = (self.y0 - o.y1).max(o.y0 - self.y1);
        gx.max(gy)
    }
}

impl Shape {
    fn new(o: &Obstacle) -> Shape {
        let rings: Vec<Vec<V>> = match o {
            Obstacle::Point { .. } | Obstacle::Segment { .. } => Vec::new(),
            Obstacle::Polygon { vertices } => vec![vertices.iter().map(|p| v2(*p)).collect()],
            Obstacle::Passage { .. } => o
                .blocks()
                .unwrap_or_default()
                .iter()
                .map(|b| b.iter().map(|p| v2(*p)).collect())
                .collect(),
        };
        let pieces: Vec<(V, V)> = match o {
            Obstacle::Point { at } => vec![(v2(*at), v2(*at))],
            Obstacle::Segment { a, b } => vec![(v2(*a), v2(*b))],
            _ => rings
                .iter()
                .flat_map(|r| (0..r.len()).map(|i| (r[i], r[(i + 1) % r.len()])))
                .collect(),
        };
        let mut bounds = Aabb::EMPTY;
        for &(c, d) in &pieces {
            bounds = bounds.join(&Aabb::of(c, d));
        }
        Shape {
            pieces,
            rings,
            bounds,
        }
    }

    /// A lower bound on the distance to anything inside box `q`.
    fn box_gap(&self, q: &Aabb) -> f64 {
        self.bounds.gap(q)
    }

    fn inside(&self, q: V) -> bool {
        self.rings.iter().any(|r| inside_ring(r, q))
    }

    /// Whether segment `a`-`b` (box `q`, line `line`) keeps `clearance`
    /// from this obstacle: the same test as on [`Shape::closest`]'s
    /// distance, with each piece pruned first and an early exit, since
    /// this is where the planner spends its time.
    fn clear_of(&self, a: V, b: V, q: &Aabb, line: &Line, clearance: f64) -> bool {
        let need = clearance * (1.0 + VIS_MARGIN);
        for &(c, d) in &self.pieces {
            let piece = Aabb::of(c, d);
            if piece.gap(q) > need || line.misses(&piece, need) {
                continue;
            }
            if !clears(piece_closest(a, b, c, d).dist, clearance) {
                return false;
            }
        }
        !(self.inside(a) || self.inside(b))
    }

    /// Where segment `a`-`b` comes closest to this obstacle.
    fn closest(&self, a: V, b: V) -> Closest {
        let mut best = Closest::FAR;
        for &(c, d) in &self.pieces {
            best = best.merge(piece_closest(a, b, c, d));
        }
        if best.dist > 0.0 && self.inside(a) {
            return Closest::at(0.0, 0.0);
        }
        if best.dist > 0.0 && self.inside(b) {
            return Closest::at(0.0, 1.0);
        }
        best
    }

    /// Signed clearance of `q` (negative inside a polygon).
    fn clearance(&self, q: V) -> f64 {
        let d = self
            .pieces
            .iter()
            .fold(f64::INFINITY, |m, &(c, e)| m.min(point_segment(q, c, e)));
        if d > 0.0 && self.inside(q) {
            -d
        } else {
            d
        }
    }

    /// Distance to another shape (0 when they touch or one holds the other).
    fn distance_to(&self, o: &Shape) -> f64 {
        let held = |s: &Shape, t: &Shape| t.pieces.first().is_some_and(|p| s.inside(p.0));
        if held(self, o) || held(o, self) {
            return 0.0;
        }
        let mut d = f64::INFINITY;
        for &(a, b) in &self.pieces {
            for &(c, e) in &o.pieces {
                d = d.min(piece_closest(a, b, c, e).dist);
            }
        }
        d
    }
}

/// The obstacles, prepared for visibility and distance queries. A
/// [`crate::Model`] keeps one, built when it is compiled, so a query in the
/// tick loop neither allocates nor prepares every obstacle again.
#[derive(Debug, Clone)]
pub(crate) struct Scene {
    shapes: Vec<Shape>,
}

fn clears(dist: f64, clearance: f64) -> bool {
    dist > 0.0 && dist >= clearance * (1.0 + VIS_MARGIN)
}

impl Scene {
    pub(crate) fn new(obstacles: &[Obstacle]) -> Scene {
        Scene {
            shapes: obstacles.iter().map(Shape::new).collect(),
        }
    }

    /// [`visible`] over these obstacles.
    pub(crate) fn visible(&self, a: V, b: V, clearance: f64) -> bool {
        let need = clearance * (1.0 + VIS_MARGIN);
        let q = Aabb::of(a, b);
        let line = Line::new(a, b);
        self.shapes.iter().all(|s| {
            s.box_gap(&q) > need
                || line.misses(&s.bounds, need)
                || s.clear_of(a, b, &q, &line, clearance)
        })
    }

    /// The smallest clearance along `a`-`b` and where it is attained.
    fn leg(&self, a: V, b: V) -> Closest {
        let mut best = Closest::FAR;
        let q = Aabb::of(a, b);
        for s in &self.shapes {
            if s.box_gap(&q) > best.dist {
                continue;
            }
            best = best.merge(s.closest(a, b));
        }
        best
    }

    /// The nearest obstacle to `q` and its signed clearance (lowest index on
    /// a tie); `None` without obstacles.
    fn nearest(&self, q: V) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        for (i, s) in self.shapes.iter().enumerate() {
            let c = s.clearance(q);
            if best.is_none_or(|(_, b)| c < b) {
                best = Some((i, c));
            }
        }
        best
    }

    fn point_clear(&self, q: V, clearance: f64) -> bool {
        self.nearest(q).is_none_or(|(_, c)| clears(c, clearance))
    }
}

/// Whether the segment `a`-`b` keeps at least `clearance` from every
/// obstacle (distance from every point of the segment to every obstacle
/// `>= clearance`) and never enters a polygon. `clearance = 0.0` means "does
/// not touch or cross any obstacle". Conservative: it demands the clearance
/// plus a relative `1e-12`.
pub fn visible(obstacles: &[Obstacle], a: Vector2<f64>, b: Vector2<f64>, clearance: f64) -> bool {
    Scene::new(obstacles).visible(a, b, clearance)
}

/// The pairs of obstacles `(i, j, width)` that do not touch but leave a gap
/// between them narrower than `below`, narrowest first (ties by index).
pub fn narrow_gaps(obstacles: &[Obstacle], below: f64) -> Vec<(usize, usize, f64)> {
    let scene = Scene::new(obstacles);
    let mut out = Vec::new();
    for (i, s) in scene.shapes.iter().enumerate() {
        for (j, o) in scene.shapes.iter().enumerate().skip(i + 1) {
            if s.bounds.gap(&o.bounds) >= below {
                continue;
            }
            let d = s.distance_to(o);
            if d > 0.0 && d < below {
                out.push((i, j, d));
            }
        }
    }
    out.sort_by(|a, b| a.2.total_cmp(&b.2).then((a.0, a.1).cmp(&(b.0, b.1))));
    out
}

/// The smallest clearance along segment `a`-`b` over all obstacles, and the
/// point of the segment where it is attained (the middle of the stretch when
/// the minimum is flat; 0.0 and the first crossing point if the segment
/// enters an obstacle). With no obstacles: `(INFINITY, a)`.
pub fn segment_clearance(
    obstacles: &[Obstacle],
    a: Vector2<f64>,
    b: Vector2<f64>,
) -> (f64, Vector2<f64>) {
    let c = Scene::new(obstacles).leg(a, b);
    (c.dist, lerp(a, b, c.mid()))
}

// ---------------------------------------------------------------------------
// The visibility graph.

/// A node around a corner: at `corner + dir * delta * scale`.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    corner: V,
    dir: V,
    scale: f64,
    owner: usize,
}

/// Appends a fan of nodes around `corner` from angle `from`, turning by
/// `sweep` (rad, either sign); `closed` fans (full circles) skip the end.
fn fan(out: &mut Vec<Candidate>, owner: usize, corner: V, from: f64, sweep: f64, closed: bool) {
    let k = ((sweep.abs() / MAX_STEP).ceil() as usize).max(1);
    let step = sweep / k as f64;
    let scale = (1.0 + 1e-6) / libm::cos(0.5 * step.abs());
    let last = if closed { k - 1 } else { k };
    for j in 0..=last {
        let angle = from + step * j as f64;
        out.push(Candidate {
            corner,
            dir: V::new(libm::cos(angle), libm::sin(angle)),
            scale,
            owner,
        });
    }
}

fn angle_of(u: V) -> f64 {
    libm::atan2(u.y, u.x)
}

fn point_fan(out: &mut Vec<Candidate>, owner: usize, p: V) {
    fan(out, owner, p, 0.0, 2.0 * std::f64::consts::PI, true);
}

/// The half-circle beyond end `b` of a segment coming from `a`.
fn end_fan(out: &mut Vec<Candidate>, owner: usize, a: V, b: V) {
    let u = (b - a).normalize();
    let right = V::new(u.y, -u.x);
    fan(out, owner, b, angle_of(right), std::f64::consts::PI, false);
}

/// The polygon's vertices without consecutive repeats (around the ring).
fn clean_ring(vertices: &[[f64; 2]]) -> Vec<V> {
    let mut ring: Vec<V> = Vec::with_capacity(vertices.len());
    for p in vertices.iter().map(|p| v2(*p)) {
        if ring.last() != Some(&p) {
            ring.push(p);
        }
    }
    while ring.len() > 1 && ring.first() == ring.last() {
        ring.pop();
    }
    ring
}

fn signed_area(ring: &[V]) -> f64 {
    let n = ring.len();
    (0..n)
        .map(|i| cross(ring[i], ring[(i + 1) % n]))
        .sum::<f64>()
        * 0.5
}

fn polygon_fans(out: &mut Vec<Candidate>, owner: usize, vertices: &[[f64; 2]]) {
    let ring = clean_ring(vertices);
    let area = signed_area(&ring);
    if area == 0.0 {
        // Degenerate (flat): circle every vertex rather than guess a side.
        for &p in &ring {
            point_fan(out, owner, p);
        }
        return;
    }
    let sign = area.signum();
    let n = ring.len();
    for i in 0..n {
        let (prev, here, next) = (ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]);
        let (e_in, e_out) = (here - prev, next - here);
        let turn = cross(e_in, e_out) * sign;
        if turn <= 0.0 {
            continue; // reflex or straight: no shortest path bends here
        }
        let normal_in = V::new(e_in.y, -e_in.x) * sign;
        let theta = libm::atan2(turn, e_in.dot(&e_out));
        fan(out, owner, here, angle_of(normal_in), sign * theta, false);
    }
}

fn candidates(obstacles: &[Obstacle]) -> Vec<Candidate> {
    let mut out = Vec::new();
    for (i, o) in obstacles.iter().enumerate() {
        match o {
            Obstacle::Point { at } => point_fan(&mut out, i, v2(*at)),
            Obstacle::Segment { a, b } if a == b => point_fan(&mut out, i, v2(*a)),
            Obstacle::Segment { a, b } => {
                end_fan(&mut out, i, v2(*a), v2(*b));
                end_fan(&mut out, i, v2(*b), v2(*a));
            }
            Obstacle::Polygon { vertices } => polygon_fans(&mut out, i, vertices),
            Obstacle::Passage { .. } => {
                for block in o.blocks().unwrap_or_default() {
                    polygon_fans(&mut out, i, &block);
                }
            }
        }
    }
    out
}

/// A graph node: its position and the obstacle it sits at (none for the
/// start and the goal).
#[derive(Debug, Clone, Copy)]
struct Node {
    at: V,
    owner: Option<usize>,
}

/// The map's graph, for any clearance.
struct Graph {
    scene: Scene,
    start: V,
    goal: V,
    cands: Vec<Candidate>,
}

/// A path found at some clearance.
#[derive(Debug, Clone)]
struct Path {
    points: Vec<V>,
    length: f64,
}

fn polyline_length(points: &[V]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

impl Path {
    fn new(points: Vec<V>) -> Path {
        let length = polyline_length(&points);
        Path { points, length }
    }
}

/// A* queue entry: the smallest `f` first, then the smallest node index.
#[derive(Debug, Clone, Copy)]
struct Entry {
    f: f64,
    node: usize,
}

impl Ord for Entry {
    fn cmp(&self, o: &Self) -> Ordering {
        o.f.total_cmp(&self.f).then_with(|| o.node.cmp(&self.node))
    }
}

impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

impl PartialEq for Entry {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}

impl Eq for Entry {}

const START: usize = 0;
const GOAL: usize = 1;

impl Graph {
    fn node_count(&self) -> usize {
        self.cands.len() + 2
    }

    /// The nodes at clearance `delta`: start, goal, then the corner nodes
    /// that keep `delta`.
    fn nodes(&self, delta: f64) -> Vec<Node> {
        let mut nodes = vec![
            Node {
                at: self.start,
                owner: None,
            },
            Node {
                at: self.goal,
                owner: None,
            },
        ];
        for c in &self.cands {
            let at = c.corner + c.dir * (delta * c.scale);
            if self.scene.point_clear(at, delta) {
                nodes.push(Node {
                    at,
                    owner: Some(c.owner),
                });
            }
        }
        nodes
    }

    /// The shortest path in the graph at clearance `delta`; `None` if there
    /// is none, or none shorter than `bound` (a pruning aid only: a path
    /// found may still be longer, and callers compare lengths themselves).
    fn search(&self, delta: f64, bound: f64) -> Option<Path> {
        if self.scene.visible(self.start, self.goal, delta) {
            return Some(Path::new(vec![self.start, self.goal]));
        }
        let nodes = self.nodes(delta);
        let parent = self.astar(&nodes, delta, bound)?;
        let mut order = vec![GOAL];
        while let Some(&last) = order.last() {
            if last == START || order.len() > nodes.len() {
                break;
            }
            order.push(parent[last]);
        }
        order.reverse();
        Some(Path::new(order.iter().map(|&i| nodes[i].at).collect()))
    }

    /// A* from the start to the goal, giving up once every path left is at
    /// least `bound` long; the parent of every settled node.
    fn astar(&self, nodes: &[Node], delta: f64, bound: f64) -> Option<Vec<usize>> {
        let n = nodes.len();
        let h = |i: usize| (nodes[i].at - self.goal).norm();
        let mut cost = vec![f64::INFINITY; n];
        let mut parent = vec![START; n];
        let mut closed = vec![false; n];
        let mut heap = BinaryHeap::new();
        cost[START] = 0.0;
        heap.push(Entry {
            f: h(START),
            node: START,
        });
        while let Some(Entry { node: u, f }) = heap.pop() {
            // The heuristic never overestimates, so `f` bounds every path
            // through `u`: a bisection step that only wants paths shorter
            // than `bound` stops here instead of exploring the whole map.
            if f >= bound {
                return None;
            }
            if closed[u] {
                continue;
            }
            closed[u] = true;
            if u == GOAL {
                return Some(parent);
            }
            for v in 0..n {
                let via = cost[u] + (nodes[v].at - nodes[u].at).norm();
                // Visibility is the expensive test: only when it would help.
                if !closed[v]
                    && via < cost[v]
                    && via + h(v) < bound
                    && self.scene.visible(nodes[u].at, nodes[v].at, delta)
                {
                    cost[v] = via;
                    parent[v] = u;
                    heap.push(Entry {
                        f: via + h(v),
                        node: v,
                    });
                }
            }
        }
        None
    }

    /// The nodes reachable from `from` at clearance `delta`.
    fn component(&self, nodes: &[Node], from: usize, delta: f64) -> Vec<bool> {
        let mut seen = vec![false; nodes.len()];
        let mut queue = VecDeque::from([from]);
        seen[from] = true;
        while let Some(u) = queue.pop_front() {
            for v in 0..nodes.len() {
                if !seen[v] && self.scene.visible(nodes[u].at, nodes[v].at, delta) {
                    seen[v] = true;
                    queue.push_back(v);
                }
            }
        }
        seen
    }
}

// ---------------------------------------------------------------------------
// Diagnosis of an unreachable goal.

impl Graph {
    /// Why no route keeps `rc`: which end is enclosed, by what, and the
    /// widest gap that is still too narrow.
    fn diagnose(&self, rc: f64) -> RouteError {
        let nodes = self.nodes(rc);
        let from_goal = self.component(&nodes, GOAL, rc);
        let from_start = self.component(&nodes, START, rc);
        let size = |c: &[bool]| c.iter().filter(|&&s| s).count();
        let (enclosed, end, inner) = if size(&from_goal) <= size(&from_start) {
            ("goal", GOAL, from_goal)
        } else {
            ("start", START, from_start)
        };
        let by = self.enclosing(&nodes, &inner, nodes[end].at, rc);
        RouteError::Unreachable {
            enclosed,
            gap: self.widest_narrow_gap(&by, 2.0 * rc),
            by,
            needed: 2.0 * rc,
        }
    }

    /// The obstacles owning the enclosed component's nodes, those nearest to
    /// its end `e`, and the first blocker on the way from `e` to every node
    /// outside it.
    fn enclosing(&self, nodes: &[Node], inner: &[bool], e: V, rc: f64) -> Vec<usize> {
        let mut by = BTreeSet::new();
        for (node, _) in nodes.iter().zip(inner).filter(|(_, &i)| i) {
            by.extend(node.owner);
        }
        let clear: Vec<f64> = self.scene.shapes.iter().map(|s| s.clearance(e)).collect();
        let least = clear.iter().copied().fold(f64::INFINITY, f64::min);
        let tol = TIE * least.abs();
        by.extend((0..clear.len()).filter(|&i| clear[i] <= least + tol));
        for (node, _) in nodes.iter().zip(inner).filter(|(_, &i)| !i) {
            by.extend(self.first_blocker(e, node.at, rc));
        }
        by.into_iter().collect()
    }

    /// The obstacle closer than `rc` to segment `a`-`b` that comes closest
    /// to it earliest along it.
    fn first_blocker(&self, a: V, b: V, rc: f64) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for (i, s) in self.scene.shapes.iter().enumerate() {
            let c = s.closest(a, b);
            if !clears(c.dist, rc) && best.is_none_or(|(_, t)| c.lo < t) {
                best = Some((i, c.lo));
            }
        }
        best.map(|(i, _)| i)
    }

    /// Among pairs of `by` closer than `needed`, the widest apart.
    fn widest_narrow_gap(&self, by: &[usize], needed: f64) -> Option<(usize, usize, f64)> {
        let mut best: Option<(usize, usize, f64)> = None;
        for (k, &i) in by.iter().enumerate() {
            for &j in &by[k + 1..] {
                let d = self.scene.shapes[i].distance_to(&self.scene.shapes[j]);
                if d < needed && best.is_none_or(|(_, _, w)| d > w) {
                    best = Some((i, j, d));
                }
            }
        }
        best
    }
}

// ---------------------------------------------------------------------------
// Choosing the route.

impl Graph {
    /// The route's polyline, chosen as the module docs describe.
    fn choose(&self, p: &RouteParams) -> Result<Path, RouteError> {
        let Some(shortest) = self.search(p.robot_clearance, f64::INFINITY) else {
            return Err(self.diagnose(p.robot_clearance));
        };
        if p.formation_clearance <= p.robot_clearance {
            return Ok(shortest);
        }
        let detour = self.search(p.formation_clearance, f64::INFINITY);
        let beats = |d: &Path, s: &Path| d.length <= s.length + p.squeeze_penalty;
        if let Some(d) = detour.as_ref().filter(|d| beats(d, &shortest)) {
            return Ok(d.clone());
        }
        let limit = Some(shortest.length + p.squeeze_penalty);
        let squeeze = self.widest(shortest, limit, p);
        match detour {
            Some(d) if beats(&d, &squeeze) => Ok(d),
            _ => Ok(squeeze),
        }
    }

    /// The route at the largest clearance whose length stays below `limit`,
    /// by bisection from `lo_path` (the route at `robot_clearance`).
    fn widest(&self, lo_path: Path, limit: Option<f64>, p: &RouteParams) -> Path {
        let (mut lo, mut hi, mut best) = (p.robot_clearance, p.formation_clearance, lo_path);
        for _ in 0..BISECTION_STEPS {
            if hi - lo <= BISECTION_TOL * hi {
                break;
            }
            let mid = lo + 0.5 * (hi - lo);
            match self.search(mid, limit.unwrap_or(f64::INFINITY)) {
                Some(r) if limit.is_none_or(|l| r.length < l) => {
                    lo = mid;
                    best = r;
                }
                _ => hi = mid,
            }
        }
        best
    }
}

/// `points` without consecutive repeats (bit for bit, so the ends stay as given).
fn dedupe(points: Vec<V>) -> Vec<V> {
    let mut out: Vec<V> = Vec::with_capacity(points.len());
    let same = |a: &V, b: &V| a.x.to_bits() == b.x.to_bits() && a.y.to_bits() == b.y.to_bits();
    for q in points {
        if !out.last().is_some_and(|l| same(l, &q)) {
            out.push(q);
        }
    }
    out
}

/// The route along `points`, with gates on legs narrower than `formation`.
fn finish(scene: &Scene, points: Vec<V>, formation: f64) -> Route {
    let points = dedupe(points);
    let mut waypoints = Vec::with_capacity(points.len() * 2);
    let mut gates = Vec::new();
    waypoints.extend(points.first().copied());
    for w in points.windows(2) {
        let c = scene.leg(w[0], w[1]);
        let gate = lerp(w[0], w[1], c.mid());
        let apart = |q: V| (gate - q).norm() > GATE_MIN_GAP;
        if c.dist < formation && apart(w[0]) && apart(w[1]) {
            gates.push(waypoints.len());
            waypoints.push(gate);
        }
        waypoints.push(w[1]);
    }
    let clearance = match waypoints.as_slice() {
        [only] => scene.nearest(*only).map_or(f64::INFINITY, |(_, c)| c),
        legs => legs
            .windows(2)
            .map(|w| scene.leg(w[0], w[1]).dist)
            .fold(f64::INFINITY, f64::min),
    };
    Route {
        length: polyline_length(&waypoints),
        waypoints,
        gates,
        clearance,
        squeezes: clearance < formation,
    }
}

/// Whether the start and the goal both keep `rc` from every obstacle.
fn check_ends(scene: &Scene, start: V, goal: V, rc: f64) -> Result<(), RouteError> {
    let blocked = |q: V| scene.nearest(q).filter(|&(_, c)| !clears(c, rc));
    if let Some((obstacle, clearance)) = blocked(start) {
        return Err(RouteError::StartBlocked {
            obstacle,
            clearance,
        });
    }
    if let Some((obstacle, clearance)) = blocked(goal) {
        return Err(RouteError::GoalBlocked {
            obstacle,
            clearance,
        });
    }
    Ok(())
}

/// Plans a route from `start` to `goal` around `obstacles` (see the module
/// docs for which route).
pub fn plan(
    obstacles: &[Obstacle],
    start: Vector2<f64>,
    goal: Vector2<f64>,
    p: &RouteParams,
) -> Result<Route, RouteError> {
    let scene = Scene::new(obstacles);
    check_ends(&scene, start, goal, p.robot_clearance)?;
    let graph = Graph {
        cands: candidates(obstacles),
        scene,
        start,
        goal,
    };
    if graph.node_count() > p.max_nodes {
        return Err(RouteError::TooComplex {
            nodes: graph.node_count(),
            limit: p.max_nodes,
        });
    }
    let path = graph.choose(p)?;
    Ok(finish(&graph.scene, path.points, p.formation_clearance))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v(x: f64, y: f64) -> V {
        V::new(x, y)
    }

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Obstacle {
        Obstacle::Polygon {
            vertices: vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]],
        }
    }

    fn params(squeeze_penalty: f64) -> RouteParams {
        RouteParams {
            robot_clearance: 0.06,
            formation_clearance: 0.86,
            squeeze_penalty,
            max_nodes: 2000,
        }
    }

    /// A wall at x = 0 (0.3 m thick, |y| <= 3) with a gap between `lo` and `hi`.
    fn wall_with_gap(x: f64, lo: f64, hi: f64) -> Vec<Obstacle> {
        vec![
            rect(x - 0.15, hi, x + 0.15, 3.0),
            rect(x - 0.15, -3.0, x + 0.15, lo),
        ]
    }

    /// Checks what every route must satisfy.
    fn check(obstacles: &[Obstacle], start: V, goal: V, r: &Route, p: &RouteParams) {
        assert_eq!(r.waypoints.first(), Some(&start));
        assert_eq!(r.waypoints.last(), Some(&goal));
        assert!(r.clearance >= p.robot_clearance, "{r:?}");
        for w in r.waypoints.windows(2) {
            assert_ne!(w[0], w[1], "{r:?}");
            assert!(
                visible(obstacles, w[0], w[1], r.clearance * (1.0 - 1e-9)),
                "{r:?}"
            );
        }
        let length = polyline_length(&r.waypoints);
        assert!((r.length - length).abs() <= 1e-12 * length.max(1.0));
        assert!(r.gates.windows(2).all(|g| g[0] < g[1]));
        assert!(r.gates.iter().all(|&g| g > 0 && g + 1 < r.waypoints.len()));
        assert_eq!(r.squeezes, r.clearance < p.formation_clearance);
    }

    /// The y where some leg crosses the line x = `x`, if one does.
    fn crossings(r: &Route, x: f64) -> Vec<f64> {
        r.waypoints
            .windows(2)
            .filter(|w| (w[0].x - x) * (w[1].x - x) <= 0.0 && w[0].x != w[1].x)
            .map(|w| w[0].y + (x - w[0].x) / (w[1].x - w[0].x) * (w[1].y - w[0].y))
            .collect()
    }

    #[test]
    fn open_map_is_a_straight_line() {
        let (start, goal) = (v(-4.0, 0.3), v(4.5, -0.2));
        let far = vec![
            rect(-1.0, 5.0, 1.0, 6.0),
            Obstacle::Point { at: [0.0, -5.0] },
        ];
        for obstacles in [Vec::new(), far] {
            let p = params(1.0);
            let r = plan(&obstacles, start, goal, &p).unwrap();
            check(&obstacles, start, goal, &r, &p);
            assert_eq!(r.waypoints, vec![start, goal]);
            assert!(r.gates.is_empty() && !r.squeezes);
            assert_eq!(r.length, (goal - start).norm());
        }
    }

    #[test]
    fn narrow_gap_squeezes_straight_through_its_centre() {
        let obstacles = wall_with_gap(0.0, -0.5, 0.5);
        let (start, goal) = (v(-4.0, 0.0), v(4.0, 0.0));
        let p = params(1.6);
        let r = plan(&obstacles, start, goal, &p).unwrap();
        check(&obstacles, start, goal, &r, &p);
        assert_eq!(r.waypoints.len(), 3, "{r:?}");
        assert_eq!(r.gates, vec![1]);
        assert!(r.waypoints[1].norm() < 1e-6, "{r:?}");
        assert!(r.squeezes);
        assert!((r.clearance - 0.5).abs() < 1e-9, "{r:?}");
        assert!((r.length - 8.0).abs() < 1e-12);
    }

    #[test]
    fn a_large_penalty_takes_the_detour_round_the_wall() {
        let obstacles = wall_with_gap(0.0, -0.5, 0.5);
        let (start, goal) = (v(-4.0, 0.0), v(4.0, 0.0));
        let p = params(100.0);
        let r = plan(&obstacles, start, goal, &p).unwrap();
        check(&obstacles, start, goal, &r, &p);
        assert!(r.length > 10.0 && !r.squeezes, "{r:?}");
        assert!(r.gates.is_empty() && r.clearance >= 0.86);
        assert!(crossings(&r, 0.0).iter().all(|y| y.abs() > 3.0), "{r:?}");
    }

    #[test]
    fn offset_gap_is_passed_near_its_centre() {
        let obstacles = wall_with_gap(0.0, 1.1, 2.1);
        let (start, goal) = (v(-4.0, 0.0), v(4.0, 0.0));
        let p = params(1.6);
        let r = plan(&obstacles, start, goal, &p).unwrap();
        check(&obstacles, start, goal, &r, &p);
        let ys = crossings(&r, 0.0);
        assert!(ys.iter().any(|&y| y > 1.1 && y < 2.1), "{r:?}");
        assert!((r.clearance - 0.5).abs() < 0.01, "{r:?}");
        assert!(r.squeezes && !r.gates.is_empty());
    }

    #[test]
    fn zig_zag_passes_both_gaps() {
        let mut obstacles = wall_with_gap(-1.5, 0.5, 1.5);
        obstacles.extend(wall_with_gap(1.5, -1.5, -0.5));
        let (start, goal) = (v(-4.0, 0.0), v(4.0, 0.0));
        let p = params(1.6);
        let r = plan(&obstacles, start, goal, &p).unwrap();
        check(&obstacles, start, goal, &r, &p);
        assert!(
            crossings(&r, -1.5).iter().any(|&y| y > 0.5 && y < 1.5),
            "{r:?}"
        );
        assert!(
            crossings(&r, 1.5).iter().any(|&y| y > -1.5 && y < -0.5),
            "{r:?}"
        );
    }

    /// A cup open towards -x: arms along y = +-2 from x = 0 to 3, bottom at x = 3.
    fn cup() -> Obstacle {
        Obstacle::Polygon {
            vertices: vec![
                [0.0, 1.7],
                [2.7, 1.7],
                [2.7, -1.7],
                [0.0, -1.7],
                [0.0, -2.0],
                [3.0, -2.0],
                [3.0, 2.0],
                [0.0, 2.0],
            ],
        }
    }

    #[test]
    fn cup_open_towards_the_start_is_gone_round() {
        let obstacles = vec![cup()];
        let (start, goal) = (v(-3.0, 0.0), v(5.0, 0.0));
        let p = params(0.1);
        let r = plan(&obstacles, start, goal, &p).unwrap();
        check(&obstacles, start, goal, &r, &p);
        assert!(r.waypoints.iter().any(|w| w.y.abs() > 2.0), "{r:?}");
        // Hugging the corners closer than the formation needs saves more
        // than a 0.1 m penalty; a 5 m penalty keeps the formation whole.
        assert!(r.squeezes && r.clearance < 0.86, "{r:?}");
        let whole = plan(&obstacles, start, goal, &params(5.0)).unwrap();
        check(&obstacles, start, goal, &whole, &params(5.0));
        assert!(!whole.squeezes && whole.gates.is_empty(), "{whole:?}");
        assert!(whole.length > r.length && whole.length < r.length + 5.0);
        // The same cup, wound the other way, gives the same route.
        let Obstacle::Polygon { mut vertices } = cup() else {
            unreachable!()
        };
        vertices.reverse();
        let reversed = vec![Obstacle::Polygon { vertices }];
        let r2 = plan(&reversed, start, goal, &p).unwrap();
        check(&reversed, start, goal, &r2, &p);
        assert!((r2.length - r.length).abs() < 1e-9, "{r:?} vs {r2:?}");
    }

    #[test]
    fn start_inside_the_cup_gets_out_through_its_mouth() {
        let obstacles = vec![cup()];
        let (start, goal) = (v(2.0, 0.0), v(5.0, 0.0));
        let p = params(1.0);
        let r = plan(&obstacles, start, goal, &p).unwrap();
        check(&obstacles, start, goal, &r, &p);
        assert!(crossings(&r, -0.01).len() >= 2, "{r:?}");
    }

    #[test]
    fn l_shaped_obstacle() {
        let l = Obstacle::Polygon {
            vertices: vec![
                [0.0, -2.0],
                [0.3, -2.0],
                [0.3, 1.7],
                [2.0, 1.7],
                [2.0, 2.0],
                [0.0, 2.0],
            ],
        };
        let obstacles = vec![l];
        let (start, goal) = (v(-2.0, 0.0), v(1.5, 1.0));
        let p = params(1.0);
        let r = plan(&obstacles, start, goal, &p).unwrap();
        check(&obstacles, start, goal, &r, &p);
        assert!(r.waypoints.iter().any(|w| w.y < -2.0), "{r:?}");
        // No node at the reflex corner (0.3, 1.7).
        let at_reflex = candidates(&obstacles)
            .iter()
            .any(|c| c.corner == v(0.3, 1.7));
        assert!(!at_reflex);
        assert_eq!(candidates(&obstacles).len(), 5 * 5);
    }

    /// A closed square ring of walls around the origin, after a far point.
    fn ring(split_right: bool) -> Vec<Obstacle> {
        let mut o = vec![
            Obstacle::Point { at: [-6.0, 4.0] },
            rect(-2.0, 1.8, 2.0, 2.0),
            rect(-2.0, -2.0, 2.0, -1.8),
            rect(-2.0, -1.8, -1.8, 1.8),
        ];
        if split_right {
            o.push(rect(1.8, 0.04, 2.0, 1.8));
            o.push(rect(1.8, -1.8, 2.0, -0.04));
        } else {
            o.push(rect(1.8, -1.8, 2.0, 1.8));
        }
        o
    }

    #[test]
    fn enclosed_goal_is_unreachable() {
        let (start, goal) = (v(-5.0, 0.5), v(0.3, 0.2));
        let e = plan(&ring(false), start, goal, &params(1.0)).unwrap_err();
        let RouteError::Unreachable {
            enclosed,
            by,
            gap,
            needed,
        } = &e
        else {
            panic!("{e:?}")
        };
        assert_eq!(*enclosed, "goal");
        assert_eq!(by, &vec![1, 2, 3, 4]);
        assert_eq!(gap.map(|g| g.2), Some(0.0));
        assert_eq!(*needed, 0.12);
        // The other way round, the start is the enclosed end.
        let e = plan(&ring(false), goal, start, &params(1.0)).unwrap_err();
        assert!(
            matches!(
                e,
                RouteError::Unreachable {
                    enclosed: "start",
                    ..
                }
            ),
            "{e:?}"
        );
    }

    #[test]
    fn narrow_gap_in_a_ring_is_named() {
        let (start, goal) = (v(-5.0, 0.5), v(0.3, 0.2));
        let e = plan(&ring(true), start, goal, &params(1.0)).unwrap_err();
        let RouteError::Unreachable {
            enclosed, by, gap, ..
        } = &e
        else {
            panic!("{e:?}")
        };
        assert_eq!(*enclosed, "goal");
        assert_eq!(by, &vec![1, 2, 3, 4, 5]);
        let (a, b, w) = gap.unwrap();
        assert_eq!((a, b), (4, 5));
        assert!((w - 0.08).abs() < 1e-9, "{w}");
        let msg = e.to_string();
        assert!(
            msg.contains("obstacles[4]-obstacles[5], is 0.080 m"),
            "{msg}"
        );
        assert!(
            msg.contains("(0.120 m)") && msg.starts_with("the goal"),
            "{msg}"
        );
        // A gap a robot fits through makes the goal reachable.
        let mut wide = ring(true);
        wide[4] = rect(1.8, 0.2, 2.0, 1.8);
        wide[5] = rect(1.8, -1.8, 2.0, -0.2);
        let p = params(1.0);
        let r = plan(&wide, start, goal, &p).unwrap();
        check(&wide, start, goal, &r, &p);
        assert!(r.squeezes && (r.clearance - 0.2).abs() < 0.01, "{r:?}");
    }

    #[test]
    fn goal_enclosed_by_one_concave_polygon_names_it() {
        // A C whose mouth (0.1 m) is too narrow for a robot.
        let c = Obstacle::Polygon {
            vertices: vec![
                [0.0, 0.05],
                [0.0, 1.0],
                [2.0, 1.0],
                [2.0, -1.0],
                [0.0, -1.0],
                [0.0, -0.05],
                [-0.3, -0.05],
                [-0.3, -1.3],
                [2.3, -1.3],
                [2.3, 1.3],
                [-0.3, 1.3],
                [-0.3, 0.05],
            ],
        };
        let obstacles = vec![rect(-9.0, 5.0, -8.0, 6.0), c];
        let e = plan(&obstacles, v(-4.0, 0.0), v(1.0, 0.0), &params(1.0)).unwrap_err();
        let RouteError::Unreachable {
            enclosed, by, gap, ..
        } = &e
        else {
            panic!("{e:?}")
        };
        assert_eq!((*enclosed, by.as_slice(), *gap), ("goal", &[1][..], None));
        assert!(e.to_string().contains("no gap"), "{e}");
    }

    #[test]
    fn blocked_ends_name_the_obstacle() {
        let obstacles = vec![
            Obstacle::Point { at: [0.0, 0.03] },
            rect(3.0, -1.0, 5.0, 1.0),
        ];
        let p = params(1.0);
        let e = plan(&obstacles, v(-4.0, 0.0), v(4.0, 0.5), &p).unwrap_err();
        let RouteError::GoalBlocked {
            obstacle,
            clearance,
        } = e
        else {
            panic!("{e:?}")
        };
        assert_eq!(obstacle, 1);
        assert!((clearance + 0.5).abs() < 1e-12, "{clearance}");
        assert!(e.to_string().contains("goal is inside obstacles[1]"), "{e}");
        let e = plan(&obstacles, v(0.0, 0.0), v(-4.0, 0.5), &p).unwrap_err();
        let RouteError::StartBlocked {
            obstacle,
            clearance,
        } = e
        else {
            panic!("{e:?}")
        };
        assert_eq!(obstacle, 0);
        assert!((clearance - 0.03).abs() < 1e-12, "{clearance}");
        assert!(
            e.to_string().contains("only 0.030 m from obstacles[0]"),
            "{e}"
        );
    }

    #[test]
    fn too_many_nodes_is_too_complex() {
        let obstacles = wall_with_gap(0.0, -0.5, 0.5);
        let p = RouteParams {
            max_nodes: 10,
            ..params(1.0)
        };
        let e = plan(&obstacles, v(-4.0, 0.0), v(4.0, 0.0), &p).unwrap_err();
        assert_eq!(
            e,
            RouteError::TooComplex {
                nodes: 42,
                limit: 10
            }
        );
        assert!(e.to_string().contains("route.enabled = false"), "{e}");
    }

    #[test]
    fn planning_is_deterministic() {
        let mut obstacles = wall_with_gap(-1.5, 0.5, 1.5);
        obstacles.extend(wall_with_gap(1.5, -1.5, -0.5));
        obstacles.push(Obstacle::Point { at: [0.0, 0.2] });
        obstacles.push(Obstacle::Segment {
            a: [2.5, 1.0],
            b: [3.5, -1.7],
        });
        let (start, goal) = (v(-4.0, 0.1), v(4.0, 0.0));
        let a = plan(&obstacles, start, goal, &params(1.6)).unwrap();
        let b = plan(&obstacles, start, goal, &params(1.6)).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        check(&obstacles, start, goal, &a, &params(1.6));
    }

    #[test]
    fn same_start_and_goal_is_one_waypoint() {
        let obstacles = vec![rect(1.0, 1.0, 2.0, 2.0)];
        let p = params(1.0);
        let r = plan(&obstacles, v(0.0, 0.0), v(0.0, 0.0), &p).unwrap();
        assert_eq!(r.waypoints, vec![v(0.0, 0.0)]);
        assert_eq!(r.length, 0.0);
        assert!((r.clearance - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn segment_geometry() {
        let (a, b) = (v(-1.0, 0.0), v(1.0, 0.0));
        assert_eq!(segment_clearance(&[], a, b), (f64::INFINITY, a));
        let point = [Obstacle::Point { at: [0.25, 1.0] }];
        assert_eq!(segment_clearance(&point, a, b), (1.0, v(0.25, 0.0)));
        // Exactly at the clearance is not enough: `visible` is conservative.
        assert!(!visible(&point, a, b, 1.0));
        assert!(visible(&point, a, b, 1.0 - 1e-9));
        // A crossing wall: distance 0 at the crossing.
        let wall = [Obstacle::Segment {
            a: [0.5, -1.0],
            b: [0.5, 1.0],
        }];
        assert_eq!(segment_clearance(&wall, a, b), (0.0, v(0.5, 0.0)));
        assert!(!visible(&wall, a, b, 0.0));
        // Touching counts as touching.
        let touch = [Obstacle::Segment {
            a: [1.0, 0.0],
            b: [1.0, 1.0],
        }];
        assert!(!visible(&touch, a, b, 0.0));
        // A segment wholly inside a polygon.
        let block = [rect(-2.0, -2.0, 2.0, 2.0)];
        assert_eq!(segment_clearance(&block, a, b).0, 0.0);
        assert!(!visible(&block, a, b, 0.0));
        // Parallel and flat: the middle of the overlap.
        let shelf = [Obstacle::Segment {
            a: [0.0, 0.5],
            b: [3.0, 0.5],
        }];
        assert_eq!(segment_clearance(&shelf, a, b), (0.5, v(0.5, 0.0)));
        // Skew segments: the nearer end.
        let skew = [Obstacle::Segment {
            a: [0.2, 0.3],
            b: [0.9, 2.0],
        }];
        let (d, at) = segment_clearance(&skew, a, b);
        assert!((d - 0.3).abs() < 1e-15 && (at - v(0.2, 0.0)).norm() < 1e-15);
    }

    fn boxes() -> impl Strategy<Value = Vec<Obstacle>> {
        let one = (0.0..9.0f64, 0.0..9.0f64, 0.2..2.5f64, 0.2..2.5f64)
            .prop_map(|(x, y, w, h)| rect(x, y, (x + w).min(10.0), (y + h).min(10.0)));
        prop::collection::vec(one, 1..6)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn routes_keep_their_clearance(
            obstacles in boxes(),
            s in (0.0..10.0f64, 0.0..10.0f64),
            g in (0.0..10.0f64, 0.0..10.0f64),
        ) {
            let (start, goal) = (v(s.0, s.1), v(g.0, g.1));
            let p = RouteParams { formation_clearance: 0.5, ..params(1.0) };
            if let Ok(r) = plan(&obstacles, start, goal, &p) {
                prop_assert_eq!(r.waypoints.first(), Some(&start));
                prop_assert_eq!(r.waypoints.last(), Some(&goal));
                prop_assert!(r.clearance >= p.robot_clearance);
                for w in r.waypoints.windows(2) {
                    prop_assert!(visible(&obstacles, w[0], w[1], r.clearance * (1.0 - 1e-9)));
                }
            }
        }
    }
}
