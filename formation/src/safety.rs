//! A safety filter on a robot's velocity: the velocity closest to the
//! desired one that keeps every clearance over the next step, found by an
//! exact 2-D quadratic program.
//!
//! # Why a constraint on the velocity is enough
//!
//! A robot steps with semi-implicit Euler (`v' = v + dt a`, then the speed
//! cap, then `q' = q + dt v'`), so next tick's position is affine in the
//! velocity handed to the position update. The filter sits between the two:
//! it takes `v'` (the *desired* velocity) and returns the velocity to
//! integrate. Each clearance becomes a half-plane on that velocity,
//! `n . v >= b` with `|n| = 1` (a [`Halfplane`]).
//!
//! *Obstacle piece* (a point, a segment, or one polygon edge: each is
//! convex). Let `p` be its nearest point to the robot's centre `q`, at
//! distance `d > 0`, `n = (q - p) / d` and `h = d - r_safe`. The piece lies
//! in the half-plane `{x : (x - p) . n <= 0}` (that is what "nearest point
//! of a convex set" means), so after the step the distance to it is at
//! least the distance to that half-plane, `d + dt (n . v)`. Asking for at
//! least `r_safe + (1 - gamma) h` gives `n . v >= -gamma h / dt`. With
//! `gamma = 1` the filter intervenes least: it acts only when the straight
//! step would cross the bound. [`Constraints::push`] takes `gamma` as its
//! `share` (1 for an obstacle with `gamma = 1`).
//!
//! *Peer robot*. With centre distance `D`, `n = (q_i - q_j) / D` and
//! `h = D - 2 r_safe`, each robot takes half the step's budget:
//! `b = -gamma h / (2 dt)` (`share = gamma / 2`). Both robots step from the
//! same snapshot (a Jacobi update) and apply the mirrored constraint, so
//! their relative velocity meets the full bound `n . (v_i - v_j) >= -h / dt`
//! and `D' >= n . (q_i' - q_j') >= 2 r_safe`: ORCA's reciprocal split. Both
//! must see the same `D`, and they do: `q_j - q_i` is the exact negation of
//! `q_i - q_j`, and a norm does not depend on signs.
//!
//! *Speed bound* (optional): `|v| <= vmax`.
//!
//! # Feasibility
//!
//! When every `h >= 0`, every `b <= 0`, so `v = 0` meets every constraint:
//! from a safe state the problem always has a solution, and since the
//! feasible set is convex and holds 0, the projection of the desired
//! velocity onto it is never faster than the desired velocity. Only an
//! already unsafe state (some `h < 0`: a robot placed too close, or pushed
//! in) gives `b > 0`, and the set may then be empty: [`filter`] returns the
//! least-violating velocity and says so.
//!
//! # Algorithm
//!
//! The incremental method of ORCA's `linearProgram2` (van den Berg et al.,
//! the RVO2 library), which is exact for a strictly convex objective in the
//! plane: start from the desired velocity (put into the speed disc); for
//! each constraint in order, if the current velocity violates it, the
//! optimum of the constraints so far lies on its line, so solve the 1-D
//! problem there: the previous half-planes and the disc cut the line to an
//! interval, and the point closest to the desired velocity is the clamped
//! projection. An empty interval proves the set empty.
//!
//! When it is empty, the filter minimises the largest violation `s` (the
//! smallest `s` such that every `n . v >= b - s` has a solution in the disc
//! `|v| <= vmax`, or `|v| <= |desired|` without a speed bound), found by
//! bisection on `s` with the same solver, and returns the velocity closest
//! to the desired one at that `s`. It is deterministic and never faster
//! than `max(|desired|, vmax)`.
//!
//! # Rounding
//!
//! The returned velocity meets every constraint to within
//! `1e-12 (1 + |b|)` in `n . v - b`. The physical clearance is the
//! caller's: it puts a margin into `r_safe` (the robot radius plus, say,
//! `1e-9` m), larger than the rounding of this bound, of the position
//! update and of the distance computation, so the clearance to the true
//! radius holds exactly.
//!
//! A desired velocity that already meets every constraint is returned
//! itself, bit for bit, so a filter that never binds changes no trajectory.
//! Nothing allocates: constraints live in a fixed-capacity buffer.

use nalgebra::Vector2;

/// One velocity constraint `n . v >= b` (`n` a unit vector).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Halfplane {
    /// The unit normal, pointing into the allowed side.
    pub n: Vector2<f64>,
    /// The bound (m/s).
    pub b: f64,
}

impl Halfplane {
    /// By how much `v` meets the constraint (negative: violated).
    fn slack(&self, v: Vector2<f64>) -> f64 {
        self.n.dot(&v) - self.b
    }

    /// `v` meets the constraint to within rounding.
    fn meets(&self, v: Vector2<f64>) -> bool {
        self.slack(v) >= -TOL * (1.0 + self.b.abs())
    }
}

/// The largest number of constraints one step may carry; further ones are
/// dropped after keeping the most restrictive ones (see
/// [`Constraints::push`]).
pub const MAX_CONSTRAINTS: usize = 32;

/// Relative tolerance of the solver's decisions and of the promise kept.
const TOL: f64 = 1e-12;

/// Below this `|sin|` of the angle between two lines, they are parallel.
const PARALLEL: f64 = 1e-12;

/// A desired speed above `vmax` by at most this relative amount is the
/// rounding of a speed cap (`v * (vmax / |v|)`), not an excess.
const SPEED_ROUNDING: f64 = 1e-14;

/// At most this many halvings of the violation bound in the fallback.
const BISECTIONS: usize = 64;

/// A step's constraints, in a fixed-capacity buffer (no allocation).
#[derive(Debug, Clone)]
pub struct Constraints {
    items: [Halfplane; MAX_CONSTRAINTS],
    len: usize,
    dropped: usize,
}

impl Default for Constraints {
    fn default() -> Self {
        Self::new()
    }
}

impl Constraints {
    /// An empty set.
    pub fn new() -> Self {
        let none = Halfplane {
            n: Vector2::zeros(),
            b: 0.0,
        };
        Constraints {
            items: [none; MAX_CONSTRAINTS],
            len: 0,
            dropped: 0,
        }
    }

    /// Empties the set (and the count of dropped constraints) for reuse.
    pub fn clear(&mut self) {
        self.len = 0;
        self.dropped = 0;
    }

    /// Adds the constraint keeping clearance `h` (m, may be negative) along
    /// the unit normal `n` over one step of `dt` (s), with share `share` of
    /// it (1.0 for an obstacle, 0.5 for a peer; times `gamma` if it is
    /// below 1): `b = -share h / dt`.
    ///
    /// A constraint that cannot bind for a velocity no faster than `reach`
    /// (`b <= -reach`) is skipped: the answer cannot depend on it when the
    /// solution stays in the disc `|v| <= reach`, which holds from a safe
    /// state with `reach = |desired|` (see the module docs), and skipping
    /// keeps the buffer small. From an unsafe state the solution may be
    /// faster; pass `vmax` or `f64::INFINITY` to keep more.
    ///
    /// When the buffer is full, the new constraint replaces the least
    /// restrictive stored one (the smallest `b`, the first of equals) if it
    /// is more restrictive, else it is dropped; either way one constraint
    /// is lost and counted in [`Constraints::dropped`]. A constraint with a
    /// non-finite normal or bound (a zero `dt`, a zero distance giving no
    /// direction, a NaN) carries nothing usable: it is dropped and counted.
    pub fn push(&mut self, n: Vector2<f64>, h: f64, share: f64, dt: f64, reach: f64) {
        let b = -(share * h) / dt;
        if b <= -reach {
            return;
        }
        if !(b.is_finite() && n.x.is_finite() && n.y.is_finite()) {
            self.dropped += 1;
            return;
        }
        let c = Halfplane { n, b };
        if self.len < MAX_CONSTRAINTS {
            self.items[self.len] = c;
            self.len += 1;
            return;
        }
        self.dropped += 1;
        let k = self.weakest();
        if b > self.items[k].b {
            self.items[k] = c;
        }
    }

    /// The index of the least restrictive stored constraint (the first of
    /// equals, so replacement is deterministic).
    fn weakest(&self) -> usize {
        let mut k = 0;
        for (i, c) in self.as_slice().iter().enumerate() {
            if c.b < self.items[k].b {
                k = i;
            }
        }
        k
    }

    /// Number of stored constraints.
    pub fn len(&self) -> usize {
        self.len
    }

    /// No constraint is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Number of constraints lost to the capacity or to non-finite input
    /// since the last [`Constraints::clear`].
    pub fn dropped(&self) -> usize {
        self.dropped
    }

    /// The stored constraints, in the order kept.
    pub fn as_slice(&self) -> &[Halfplane] {
        &self.items[..self.len]
    }
}

/// What the filter did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    /// The velocity to integrate.
    pub v: Vector2<f64>,
    /// The filter changed the velocity.
    pub acted: bool,
    /// Every constraint is met by v (false only when the state was already
    /// unsafe and the constraints contradict each other).
    pub feasible: bool,
}

/// The velocity closest to `desired` (Euclidean) that meets every
/// constraint and `|v| <= vmax` (if given). Returns `desired` itself, bit
/// for bit, with `acted = false`, when it already meets them all (a speed
/// above `vmax` by rounding only counts as meeting the bound). When no
/// velocity meets them all, returns the least-violating one (see the module
/// docs) with `feasible = false`. A negative or NaN `vmax` counts as 0.
pub fn filter(desired: Vector2<f64>, cons: &Constraints, vmax: Option<f64>) -> Filtered {
    let vmax = vmax.map(|m| m.max(0.0));
    let planes = cons.as_slice();
    if within_speed(desired, vmax) && planes.iter().all(|c| c.n.dot(&desired) >= c.b) {
        return Filtered {
            v: desired,
            acted: false,
            feasible: true,
        };
    }
    let (v, feasible) = match solve(desired, planes, 0.0, vmax) {
        Some(v) => (v, true),
        None => least_violation(desired, planes, vmax),
    };
    let same = v.x.to_bits() == desired.x.to_bits() && v.y.to_bits() == desired.y.to_bits();
    Filtered {
        v,
        acted: !same,
        feasible,
    }
}

/// The constraints' promise for `v`: the smallest `n . v - b` (negative:
/// violated), `+inf` with no constraint. Used in tests and metrics.
pub fn slack(v: Vector2<f64>, cons: &Constraints) -> f64 {
    cons.as_slice()
        .iter()
        .map(|c| c.slack(v))
        .fold(f64::INFINITY, f64::min)
}

/// `v` is within the speed bound, allowing for the rounding of a cap.
fn within_speed(v: Vector2<f64>, vmax: Option<f64>) -> bool {
    vmax.is_none_or(|m| v.norm() <= m * (1.0 + SPEED_ROUNDING))
}

/// The point of the speed disc closest to `desired`.
fn into_disc(desired: Vector2<f64>, radius: Option<f64>) -> Vector2<f64> {
    match radius {
        Some(r) if !within_speed(desired, radius) => desired * (r / desired.norm()),
        _ => desired,
    }
}

/// The velocity closest to `desired` meeting every `n . v >= b - shift` and
/// the disc `|v| <= radius`, or `None` when the set is empty. A `shift` of
/// 0 leaves every bound exactly as stored.
fn solve(
    desired: Vector2<f64>,
    planes: &[Halfplane],
    shift: f64,
    radius: Option<f64>,
) -> Option<Vector2<f64>> {
    let mut v = into_disc(desired, radius);
    for (i, c) in planes.iter().enumerate() {
        let b = c.b - shift;
        if c.n.dot(&v) < b {
            v = on_line(desired, c.n, b, &planes[..i], shift, radius)?;
        }
    }
    Some(v)
}

/// The 1-D problem on the line `n . v = b`, parametrised as
/// `v = b n + t d` with `d` the normal turned a quarter left: the point
/// closest to `desired` meeting the previous constraints and the disc.
fn on_line(
    desired: Vector2<f64>,
    n: Vector2<f64>,
    b: f64,
    prev: &[Halfplane],
    shift: f64,
    radius: Option<f64>,
) -> Option<Vector2<f64>> {
    let d = Vector2::new(-n.y, n.x);
    let (mut lo, mut hi) = disc_interval(b, radius)?;
    for c in prev {
        let bj = c.b - shift;
        // Constraint j along the line: t (n_j . d) >= b_j - b (n_j . n).
        let denom = c.n.dot(&d);
        let numer = bj - b * c.n.dot(&n);
        if denom.abs() < PARALLEL {
            // Parallel: it holds on the whole line or nowhere on it.
            if numer > TOL * (1.0 + bj.abs()) {
                return None;
            }
        } else if denom > 0.0 {
            lo = lo.max(numer / denom);
        } else {
            hi = hi.min(numer / denom);
        }
    }
    let t = clamp_into(d.dot(&desired), lo, hi)?;
    Some(n * b + d * t)
}

/// The parameter interval of the line `n . v = b` inside the disc
/// (the whole line without one), or `None` if the line misses it.
fn disc_interval(b: f64, radius: Option<f64>) -> Option<(f64, f64)> {
    let Some(r) = radius else {
        return Some((f64::NEG_INFINITY, f64::INFINITY));
    };
    let left = r * r - b * b;
    if left >= 0.0 {
        let s = left.sqrt();
        Some((-s, s))
    } else if b.abs() <= r * (1.0 + TOL) {
        // Tangent up to rounding.
        Some((0.0, 0.0))
    } else {
        None
    }
}

/// `t` clamped into `[lo, hi]`; an interval inverted by rounding only
/// collapses to its midpoint, a truly empty one gives `None`. Written with
/// `max`/`min`, which never panic (unlike `f64::clamp`).
fn clamp_into(t: f64, lo: f64, hi: f64) -> Option<f64> {
    if lo <= hi {
        Some(t.max(lo).min(hi))
    } else if lo - hi <= TOL * (1.0 + lo.abs() + hi.abs()) {
        Some(0.5 * (lo + hi))
    } else {
        None
    }
}

/// The fallback for an empty set: the velocity closest to `desired` among
/// those in the disc whose largest violation is the smallest possible, and
/// whether it meets every constraint after all (up to rounding).
fn least_violation(
    desired: Vector2<f64>,
    planes: &[Halfplane],
    vmax: Option<f64>,
) -> (Vector2<f64>, bool) {
    let radius = Some(vmax.unwrap_or_else(|| desired.norm()));
    let worst = planes.iter().map(|c| c.b).fold(0.0, f64::max);
    // Shifted by `hi`, every bound is <= 0, so v = 0 is feasible.
    let (mut lo, mut hi) = (0.0, worst + TOL * (1.0 + worst));
    for _ in 0..BISECTIONS {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if solve(desired, planes, mid, radius).is_some() {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let v = solve(desired, planes, hi, radius).unwrap_or_else(Vector2::zeros);
    (v, planes.iter().all(|c| c.meets(v)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obstacle::Obstacle;
    use proptest::prelude::*;
    use std::f64::consts::TAU;

    const DT: f64 = 0.01;
    /// The caller's rounding margin on the robot radius.
    const MARGIN: f64 = 1e-9;

    fn unit(theta: f64) -> Vector2<f64> {
        Vector2::new(libm::cos(theta), libm::sin(theta))
    }

    fn bits(v: Vector2<f64>) -> [u64; 2] {
        [v.x.to_bits(), v.y.to_bits()]
    }

    fn meets_all(v: Vector2<f64>, cons: &Constraints) -> bool {
        cons.as_slice().iter().all(|c| c.meets(v))
    }

    /// Constraints from `(normal, h)` pairs with an obstacle's share,
    /// keeping every one.
    fn walls(list: &[(Vector2<f64>, f64)]) -> Constraints {
        let mut cons = Constraints::new();
        for &(n, h) in list {
            cons.push(n, h, 1.0, DT, f64::INFINITY);
        }
        cons
    }

    #[test]
    fn no_constraints_leave_the_velocity_bit_for_bit() {
        let cons = Constraints::new();
        for desired in [
            Vector2::new(0.1, -0.3),
            Vector2::new(-0.0, 0.0),
            Vector2::new(1e-300, 7.0),
        ] {
            let f = filter(desired, &cons, None);
            assert_eq!(bits(f.v), bits(desired));
            assert!(!f.acted && f.feasible);
        }
    }

    #[test]
    fn non_binding_constraints_leave_the_velocity_bit_for_bit() {
        let cons = walls(&[(unit(0.0), 0.5), (unit(2.0), 0.0), (unit(4.0), 0.003)]);
        // A velocity capped as `integrate_robot` does, in many directions:
        // its norm may exceed vmax by rounding; it still is a no-op.
        let vmax = 0.7;
        for k in 0..200 {
            let raw = unit(k as f64 * 0.0313) * (1.3 + k as f64 * 1e-3);
            let capped = raw * (vmax / raw.norm());
            let f = filter(capped, &walls(&[]), Some(vmax));
            assert_eq!(bits(f.v), bits(capped));
            assert!(!f.acted);
        }
        let desired = Vector2::new(0.2, 0.1);
        assert!(slack(desired, &cons) >= 0.0);
        let f = filter(desired, &cons, Some(1.0));
        assert_eq!(bits(f.v), bits(desired));
        assert!(!f.acted && f.feasible);
    }

    #[test]
    fn a_binding_wall_stops_the_step_at_the_bound_and_keeps_the_slide() {
        // Wall 0.06 m away on the robot's left; r = 0.05, so h = 0.01.
        let n = Vector2::new(1.0, 0.0);
        let cons = walls(&[(n, 0.06 - 0.05)]);
        let b = cons.as_slice()[0].b;
        let desired = Vector2::new(-2.0, 0.0);
        let f = filter(desired, &cons, None);
        assert!(f.acted && f.feasible);
        assert!((f.v.dot(&n) - b).abs() < 1e-12);
        assert_eq!(f.v.y, 0.0);
        // With a tangential part, the closest point keeps it exactly.
        let desired = Vector2::new(-2.0, 0.75);
        let f = filter(desired, &cons, None);
        assert!((f.v.dot(&n) - b).abs() < 1e-12);
        assert_eq!(f.v.y.to_bits(), desired.y.to_bits());
    }

    #[test]
    fn a_corner_sends_the_velocity_to_the_lines_intersection() {
        let cons = walls(&[
            (Vector2::new(1.0, 0.0), 0.01),
            (Vector2::new(0.0, 1.0), 0.02),
        ]);
        let f = filter(Vector2::new(-3.0, -5.0), &cons, None);
        assert!(f.acted && f.feasible);
        assert!((f.v - Vector2::new(-1.0, -2.0)).norm() < 1e-12);
        assert!(meets_all(f.v, &cons));
        // Reversed order: the same point.
        let rev = walls(&[
            (Vector2::new(0.0, 1.0), 0.02),
            (Vector2::new(1.0, 0.0), 0.01),
        ]);
        let g = filter(Vector2::new(-3.0, -5.0), &rev, None);
        assert!((g.v - f.v).norm() < 1e-12);
    }

    #[test]
    fn a_narrow_gap_is_feasible_from_either_side() {
        let (left, right) = (Vector2::new(1.0, 0.0), Vector2::new(-1.0, 0.0));
        let cons = walls(&[(left, 0.005), (right, 0.002)]);
        for (desired, vx) in [
            (Vector2::new(2.0, 1.0), 0.2),
            (Vector2::new(-2.0, 1.0), -0.5),
        ] {
            let f = filter(desired, &cons, None);
            assert!(f.acted && f.feasible && meets_all(f.v, &cons));
            assert!((f.v.x - vx).abs() < 1e-12 && f.v.y == 1.0);
        }
        // Touching both walls: only sliding along the gap is left.
        let tight = walls(&[(left, 0.0), (right, 0.0)]);
        let f = filter(Vector2::new(3.0, -1.0), &tight, Some(2.0));
        assert!(f.feasible && meets_all(f.v, &tight));
        assert!(f.v.x.abs() < 1e-12 && (f.v.y + 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_speed_disc_and_a_constraint_hold_together() {
        let cons = walls(&[(Vector2::new(1.0, 0.0), 0.005)]);
        let f = filter(Vector2::new(-2.0, 2.0), &cons, Some(1.0));
        assert!(f.acted && f.feasible && meets_all(f.v, &cons));
        assert!(f.v.norm() <= 1.0 + 1e-12);
        let corner = Vector2::new(-0.5, libm::sqrt(0.75));
        assert!((f.v - corner).norm() < 1e-12);
        // Faster than the bound and otherwise free: projected onto the disc.
        let f = filter(Vector2::new(3.0, 4.0), &Constraints::new(), Some(1.0));
        assert!((f.v - Vector2::new(0.6, 0.8)).norm() < 1e-12 && f.acted);
    }

    #[test]
    fn contradictory_constraints_give_the_least_violation() {
        // An unsafe start squeezed from both sides: x >= 1 and x <= -0.5.
        let cons = walls(&[
            (Vector2::new(1.0, 0.0), -0.01),
            (Vector2::new(-1.0, 0.0), -0.005),
        ]);
        let desired = Vector2::new(0.3, 0.4);
        let f = filter(desired, &cons, None);
        assert!(!f.feasible && f.acted);
        assert!(f.v.x.is_finite() && f.v.y.is_finite());
        assert!(f.v.norm() <= desired.norm() + 1e-12);
        // The largest violation is the least possible (0.75 at x = 0.25),
        // and among such velocities the closest: the slide stays.
        assert!((f.v.x - 0.25).abs() < 1e-9 && (f.v.y - 0.4).abs() < 1e-9);
        assert!((slack(f.v, &cons) + 0.75).abs() < 1e-9);
        let g = filter(Vector2::new(5.0, 0.0), &cons, Some(0.2));
        assert!(!g.feasible && g.v.norm() <= 0.2 + 1e-12);
        let z = filter(Vector2::zeros(), &cons, None);
        assert!(!z.feasible && z.v == Vector2::zeros());
    }

    #[test]
    fn an_overlap_alone_is_pushed_out() {
        let n = Vector2::new(0.0, 1.0);
        let cons = walls(&[(n, -0.002)]);
        let f = filter(Vector2::new(0.3, -1.0), &cons, None);
        assert!(f.feasible && (f.v.dot(&n) - 0.2).abs() < 1e-12);
        assert_eq!(f.v.x, 0.3);
    }

    #[test]
    fn push_skips_constraints_that_cannot_bind() {
        let mut cons = Constraints::new();
        let n = Vector2::new(0.0, 1.0);
        cons.push(n, 0.02, 1.0, DT, 2.0); // b = -2 = -reach: skipped
        cons.push(n, 0.05, 0.5, DT, 2.0); // b = -2.5: skipped
        assert!(cons.is_empty() && cons.dropped() == 0);
        cons.push(n, 0.0199, 1.0, DT, 2.0);
        cons.push(n, 0.03, 0.5, DT, 2.0);
        assert_eq!(cons.len(), 2);
        assert!((cons.as_slice()[0].b + 1.99).abs() < 1e-12);
        assert!((cons.as_slice()[1].b + 1.5).abs() < 1e-12);
        cons.push(Vector2::new(f64::NAN, 0.0), 0.01, 1.0, DT, 2.0);
        cons.push(n, -0.01, 1.0, 0.0, 2.0);
        assert_eq!((cons.len(), cons.dropped()), (2, 2));
        cons.clear();
        assert!(cons.is_empty() && cons.dropped() == 0);
    }

    #[test]
    fn a_full_buffer_keeps_the_most_restrictive() {
        let mut cons = Constraints::default();
        let total = 45;
        for k in 0..total {
            // h runs through 0..45 in a scrambled order: b = -h.
            let h = ((k * 7) % total) as f64;
            cons.push(unit(k as f64), h, 1.0, 1.0, f64::INFINITY);
        }
        assert_eq!(cons.len(), MAX_CONSTRAINTS);
        assert_eq!(cons.dropped(), total - MAX_CONSTRAINTS);
        let mut kept: Vec<f64> = cons.as_slice().iter().map(|c| -c.b).collect();
        kept.sort_by(f64::total_cmp);
        let want: Vec<f64> = (0..MAX_CONSTRAINTS).map(|h| h as f64).collect();
        assert_eq!(kept, want);
    }

    /// The smallest clearance over 1000 steps of a point robot of radius
    /// `r` driven by `force` into the given walls, the filter fed with
    /// constraints rebuilt each step from the true distances.
    fn run_into(obstacles: &[Obstacle], force: Vector2<f64>, r: f64) -> f64 {
        let (mut q, mut v) = (Vector2::new(0.5, 0.4), Vector2::zeros());
        let mut worst = f64::INFINITY;
        let mut cons = Constraints::new();
        for _ in 0..1000 {
            let desired = v + force * DT;
            cons.clear();
            for o in obstacles {
                let near = o.nearest(q);
                let n = (q - near.point) / near.distance;
                cons.push(n, near.distance - (r + MARGIN), 1.0, DT, desired.norm());
            }
            let f = filter(desired, &cons, None);
            assert!(f.feasible);
            v = f.v;
            q += v * DT;
            for o in obstacles {
                worst = worst.min(o.nearest(q).distance - r);
            }
        }
        worst
    }

    #[test]
    fn a_huge_force_never_pushes_a_robot_into_a_wall() {
        let wall = Obstacle::Segment {
            a: [0.0, -1.0],
            b: [0.0, 2.0],
        };
        let floor = Obstacle::Segment {
            a: [-1.0, 0.0],
            b: [2.0, 0.0],
        };
        let r = 0.05;
        let straight = run_into(std::slice::from_ref(&wall), Vector2::new(-1e4, 0.0), r);
        assert!(straight >= 0.0, "clearance {straight}");
        assert!(straight < 1e-6, "the robot reaches the wall");
        let corner = run_into(&[wall, floor], Vector2::new(-1e4, -3e4), r);
        assert!((0.0..1e-6).contains(&corner), "clearance {corner}");
    }

    /// The smallest centre distance over 1000 Jacobi steps of two point
    /// robots of radius `r`, robot 0 at the origin and robot 1 at `other`,
    /// pushed together by `force` and `-force`, each taking half of the
    /// constraint; and how many robot steps the filter acted in.
    fn run_pair(other: Vector2<f64>, force: Vector2<f64>, r: f64) -> (f64, usize) {
        let mut q = [Vector2::zeros(), other];
        let mut v = [Vector2::zeros(); 2];
        let (mut closest, mut acted) = (f64::INFINITY, 0);
        for _ in 0..1000 {
            let mut next = [Vector2::zeros(); 2];
            for (i, out) in next.iter_mut().enumerate() {
                // Both read the same snapshot `q`, `v`.
                let push = if i == 0 { force } else { -force };
                let desired = v[i] + push * DT;
                let gap = q[i] - q[1 - i];
                let d = gap.norm();
                let mut cons = Constraints::new();
                cons.push(gap / d, d - 2.0 * (r + MARGIN), 0.5, DT, desired.norm());
                let f = filter(desired, &cons, None);
                assert!(f.feasible);
                acted += usize::from(f.acted);
                *out = f.v;
            }
            v = next;
            for (qi, vi) in q.iter_mut().zip(&v) {
                *qi += vi * DT;
            }
            closest = closest.min((q[0] - q[1]).norm());
        }
        (closest, acted)
    }

    #[test]
    fn two_robots_pushed_together_never_overlap() {
        let r = 0.05;
        let (head_on, acted) = run_pair(Vector2::new(1.0, 0.0), Vector2::new(1e4, 0.0), r);
        assert!(head_on >= 2.0 * r, "centre distance {head_on}");
        assert!(head_on < 2.0 * r + 1e-6 && acted > 1000, "the robots meet");
        // Glancing: they slide past each other, never through.
        let (glance, acted) = run_pair(Vector2::new(1.0, 0.03), Vector2::new(1e4, -2e3), r);
        assert!(glance >= 2.0 * r && acted > 0, "centre distance {glance}");
    }

    /// A fixed spread of problems from a small linear congruential
    /// generator (tests only; the filter itself has no randomness).
    fn problems() -> Vec<(Vector2<f64>, Constraints, Option<f64>)> {
        let mut s: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = move || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..300)
            .map(|k| {
                let mut cons = Constraints::new();
                for _ in 0..1 + k % 20 {
                    cons.push(unit(next() * TAU), 0.014 * next() - 0.002, 1.0, DT, 1.5);
                }
                let desired = unit(next() * TAU) * next();
                let vmax = (k % 3 == 0).then(|| 0.2 + next());
                (desired, cons, vmax)
            })
            .collect()
    }

    #[test]
    fn the_filter_is_deterministic() {
        let first: Vec<_> = problems()
            .iter()
            .map(|(d, c, m)| filter(*d, c, *m))
            .collect();
        let again: Vec<_> = problems()
            .iter()
            .map(|(d, c, m)| filter(*d, &c.clone(), *m))
            .collect();
        assert!(first.iter().any(|f| !f.feasible), "some unsafe cases");
        for (a, b) in first.iter().zip(&again) {
            assert_eq!(bits(a.v), bits(b.v));
            assert_eq!((a.acted, a.feasible), (b.acted, b.feasible));
        }
    }

    fn plane() -> impl Strategy<Value = (f64, f64)> {
        (0.0..TAU, prop_oneof![1 => Just(0.0), 4 => 0.0f64..0.012])
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        /// From a safe state the result meets every constraint (also those
        /// `push` skipped), is never faster than the desired velocity nor
        /// than vmax, and no sampled feasible velocity is closer to the
        /// desired one.
        #[test]
        fn the_filter_is_feasible_no_faster_and_closest(
            planes in prop::collection::vec(plane(), 1..=20),
            (dr, da) in (0.0f64..=1.0, 0.0..TAU),
            vmax in prop::option::of(0.05f64..1.5),
            cands in prop::collection::vec((0.0f64..=1.0, 0.0..TAU), 50),
        ) {
            let desired = unit(da) * dr;
            let mut all = Constraints::new();
            let mut kept = Constraints::new();
            for &(theta, h) in &planes {
                all.push(unit(theta), h, 1.0, DT, f64::INFINITY);
                kept.push(unit(theta), h, 1.0, DT, desired.norm());
            }
            let f = filter(desired, &kept, vmax);
            prop_assert!(f.feasible);
            prop_assert!(meets_all(f.v, &all), "slack {}", slack(f.v, &all));
            prop_assert!(f.v.norm() <= desired.norm() + 1e-12);
            if let Some(m) = vmax {
                prop_assert!(f.v.norm() <= m + 1e-12);
            }
            let gap = (f.v - desired).norm();
            let fits = |u: &Vector2<f64>| {
                slack(*u, &all) >= 0.0 && vmax.is_none_or(|m| u.norm() <= m)
            };
            let mut tried = vec![Vector2::zeros()];
            tried.extend(cands.iter().map(|&(r, a)| unit(a) * (1.5 * r)));
            for u in tried.iter().filter(|u| fits(u)) {
                prop_assert!(gap <= (u - desired).norm() + 1e-9);
            }
        }
    }
}
