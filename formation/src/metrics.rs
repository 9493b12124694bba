//! Per-run metrics and the trajectory trace, accumulated tick by tick from
//! snapshots, by the reference simulator and the multi-process coordinator
//! alike.
//!
//! # Trace digest
//! `trace_digest` is the SHA-256, in lower-case hex, over every recorded tick
//! in order, each contributing (all little-endian): the tick number as `u64`;
//! the virtual agent's `x, y, vx, vy` as the bits of `f64`; the number of
//! member robots as `u64`; then for every member in ascending slot id: the id
//! as `u64` and its `x, y, vx, vy` as `f64` bits. Two runs have the same
//! digest exactly when their trajectories are bit-identical.
//!
//! # Trace file
//! `trace.csv` has the header `tick,id,x,y,vx,vy`; `id` is `-1` for the
//! virtual agent, else the robot's slot id. Numbers are printed in Rust's
//! shortest round-trip form, so parsing them gives back the exact bits.

use crate::dynamics::{AgentState, Model, Snapshot};
use nalgebra::Vector2;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeSet;
use std::io::Write;

/// The trace digest (see the module docs), fed tick by tick: the one place
/// its byte order is written, for the recorder and for anyone checking a
/// `trace.csv` against its `metrics.json`.
#[derive(Debug, Clone, Default)]
pub struct TraceDigest(Sha256);

impl TraceDigest {
    /// Starts tick `tick`: the virtual agent and how many members follow.
    pub fn tick(&mut self, tick: u64, va: &crate::dynamics::AgentState, members: usize) {
        self.0.update(tick.to_le_bytes());
        self.state(va);
        self.0.update((members as u64).to_le_bytes());
    }

    /// One member of the current tick (in ascending slot order).
    pub fn member(&mut self, id: usize, s: &crate::dynamics::AgentState) {
        self.0.update((id as u64).to_le_bytes());
        self.state(s);
    }

    fn state(&mut self, s: &crate::dynamics::AgentState) {
        for x in [s.pos.x, s.pos.y, s.vel.x, s.vel.y] {
            self.0.update(x.to_bits().to_le_bytes());
        }
    }

    /// The digest in lower-case hex.
    pub fn finish(self) -> String {
        self.0
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// Collision counts and the offenders.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Collisions {
    /// Robot pairs that ever came closer than twice the robot radius.
    pub robot_robot: usize,
    /// Robots that ever came closer than the robot radius to an obstacle, or entered one.
    pub robot_obstacle: usize,
    /// The pairs, `[i, j]` with `i < j`.
    pub robot_robot_pairs: Vec<[usize; 2]>,
    /// The robots.
    pub robot_obstacle_robots: Vec<usize>,
}

/// The formation's shape at the end of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct FormationMetrics {
    /// The design radius `R` of the FPF's ring of minima (m).
    pub target_radius: f64,
    /// The regular polygon's equilibrium radius for the final member count (m).
    pub equilibrium_radius: f64,
    /// Mean distance of the members to the virtual agent at the end (m).
    pub final_mean_radius: f64,
    /// Max minus min distance to the virtual agent at the end (m).
    pub final_radius_spread: f64,
    /// Coefficient of variation of the polygon's side lengths at the end
    /// (members ordered by angle around the virtual agent).
    pub final_side_cv: f64,
    /// Number of members at the end.
    pub final_members: usize,
    /// The shape in force at the end, `[along, across]` as multiples of
    /// the ring's radius (`[1, 1]`: the ring).
    pub final_shape_axes: [f64; 2],
    /// The largest distance of a member from the shape in force at the
    /// end (m): the place error.
    pub final_shape_error: f64,
    /// `final_shape_error` over the shape's size (its longer semi-axis).
    pub final_shape_error_ratio: f64,
}

/// The `stop_reason` of a checkpoint: the run was still going.
pub const RUNNING: &str = "running";

/// What `metrics.json` holds (the runtime adds its own section next to it).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Metrics {
    /// `false` in a checkpoint written while the run went on (what was
    /// measured up to it; `stop_reason` is `running`), `true` once the run
    /// ended and this is its final record.
    pub complete: bool,
    /// Scenario name.
    pub scenario: String,
    /// Robots at the start.
    pub robots: usize,
    /// Steps taken.
    pub ticks: u64,
    /// Time step (s).
    pub dt: f64,
    /// Why the run ended: `settled`, `max_ticks`, `interrupted`, `stalled` or
    /// `no_members`.
    pub stop_reason: String,
    /// The virtual agent ended within `stop.goal_tolerance` of the goal.
    pub reached_goal: bool,
    /// Simulated time when the virtual agent first came within tolerance (s).
    pub time_to_goal_s: Option<f64>,
    /// Collisions.
    pub collisions: Collisions,
    /// Smallest centre distance between two robots over the run (m; `null`
    /// with fewer than two robots).
    pub min_robot_distance: Option<f64>,
    /// Smallest distance of a robot's centre to an obstacle over the run (m;
    /// negative inside; `null` without obstacles).
    pub min_obstacle_clearance: Option<f64>,
    /// The final formation.
    pub formation: FormationMetrics,
    /// Largest formation deviation over the run (m): max over ticks of the
    /// largest distance of a member from the equilibrium ring.
    pub max_formation_deviation: f64,
    /// Membership over time: the member count at the first tick and at every
    /// change, with how long the polygon took to become regular again.
    pub membership: Vec<MembershipChange>,
    /// Ticks from the last membership change until the polygon was regular
    /// again (side-length CV below [`REFORMED_SIDE_CV`]); `null` without a
    /// change or if it never re-formed.
    pub reformation_ticks: Option<u64>,
    /// SHA-256 of the trajectory (see the module docs for the order),
    /// over every tick whether or not its rows were written.
    pub trace_digest: String,
    /// Rows of `trace.csv` and `ticks.csv` were written for the ticks that
    /// are multiples of this (1: every tick).
    pub trace_every: u64,
    /// With `trace_every` > 1: the digest over the ticks written to
    /// `trace.csv` only (same byte order), which `plot` checks the file
    /// against; `null` when every tick was written.
    pub trace_file_digest: Option<String>,
    /// Wall-clock time of the run (s).
    pub wall_time_s: f64,
    /// Steps per wall-clock second.
    pub ticks_per_second: f64,
    /// The virtual agent's route (`null` with `route.enabled = false`).
    pub route: Option<crate::agent::RouteMetrics>,
    /// What the safety filter and the trail guidance did.
    pub safety: SafetyMetrics,
    /// Why the run stalled (`null` unless `stop_reason` is `stalled`).
    pub stall: Option<crate::agent::Stall>,
    /// The formation's shape over the run: the user's, every change with
    /// its tick and reason, and the route's narrow stretches.
    pub shape: Option<crate::shape::ShapeMetrics>,
}

/// How often the robots' steps went beyond the plain dynamics
/// ([`crate::dynamics::step_flags`]).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct SafetyMetrics {
    /// Robot steps whose velocity the safety filter changed.
    pub robot_steps: u64,
    /// Ticks in which it changed at least one robot's velocity.
    pub ticks: u64,
    /// The robots whose velocity it changed at least once.
    pub robots: Vec<usize>,
    /// Robot steps whose constraints contradicted each other (the robot
    /// was already closer than allowed): the clearance is not guaranteed
    /// there, and the run warns.
    pub infeasible_steps: u64,
    /// Robot steps that followed the agent's trail (the agent out of sight).
    pub guided_steps: u64,
    /// The robots that followed the trail at least once.
    pub guided_robots: Vec<usize>,
}

/// The side-length CV under which a polygon counts as regular again after a
/// membership change.
pub const REFORMED_SIDE_CV: f64 = 0.02;

/// A change of the member count.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct MembershipChange {
    /// The first snapshot with the new count.
    pub tick: u64,
    /// Members from this tick on.
    pub members: usize,
    /// Ticks from `tick` until the side-length CV fell below
    /// [`REFORMED_SIDE_CV`] (`null` for the first entry, or if never).
    pub reformation_ticks: Option<u64>,
}

/// Per-tick summary, one row of `ticks.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickSummary {
    /// Member count.
    pub members: usize,
    /// Smallest centre distance between two members (m; infinite with < 2).
    pub min_robot_distance: f64,
    /// Smallest robot clearance to an obstacle (m).
    pub min_obstacle_clearance: f64,
    /// Formation deviation (m).
    pub deviation: f64,
}

/// The coefficient of variation of the side lengths of the polygon of the
/// given points, ordered by angle around `centre`.
pub fn side_cv(centre: Vector2<f64>, points: &[Vector2<f64>]) -> f64 {
    let n = points.len();
    if n < 3 {
        return 0.0;
    }
    let mut by_angle: Vec<(f64, Vector2<f64>)> = points
        .iter()
        .map(|p| (libm::atan2(p.y - centre.y, p.x - centre.x), *p))
        .collect();
    by_angle.sort_by(|a, b| a.0.total_cmp(&b.0));
    let sides: Vec<f64> = (0..n)
        .map(|k| (by_angle[(k + 1) % n].1 - by_angle[k].1).norm())
        .collect();
    let mean = sides.iter().sum::<f64>() / n as f64;
    if mean == 0.0 {
        return 0.0;
    }
    let var = sides.iter().map(|s| (s - mean) * (s - mean)).sum::<f64>() / n as f64;
    var.sqrt() / mean
}

/// Smallest pairwise distance among `pts` and the pairs closer than
/// `threshold`, by a sort-and-sweep on x (fast for spread-out robots).
/// `order` is scratch space, reused across ticks. The sweep finds the same
/// minimum and pairs whatever the order among equal x, so the sort need not
/// be stable.
pub fn close_pairs(
    ids: &[usize],
    pts: &[Vector2<f64>],
    threshold: f64,
    pairs: &mut BTreeSet<[usize; 2]>,
    order: &mut Vec<usize>,
) -> f64 {
    order.clear();
    order.extend(0..pts.len());
    order.sort_unstable_by(|&a, &b| pts[a].x.total_cmp(&pts[b].x));
    let mut best = f64::INFINITY;
    for (oi, &a) in order.iter().enumerate() {
        for &b in &order[oi + 1..] {
            let dx = pts[b].x - pts[a].x;
            if dx >= best && dx >= threshold {
                break;
            }
            let d = (pts[a] - pts[b]).norm();
            best = best.min(d);
            if d < threshold {
                let (i, j) = (ids[a].min(ids[b]), ids[a].max(ids[b]));
                pairs.insert([i, j]);
            }
        }
    }
    best
}

/// Accumulates metrics, the digest and the trace from one snapshot per tick.
pub struct Recorder {
    radius: f64,
    goal_tolerance: f64,
    metrics: Metrics,
    rr: BTreeSet<[usize; 2]>,
    ro: BTreeSet<usize>,
    hasher: TraceDigest,
    file_hasher: Option<TraceDigest>,
    trace_every: u64,
    trace: Option<Box<dyn Write + Send>>,
    ticks_csv: Option<Box<dyn Write + Send>>,
    io_error: Option<std::io::Error>,
    last_tick: Option<u64>,
    awaiting_reformation: bool,
    scratch_ids: Vec<usize>,
    scratch_pts: Vec<Vector2<f64>>,
    scratch_order: Vec<usize>,
    last_safety_tick: Option<u64>,
    safety_robots: BTreeSet<usize>,
    guided_robots: BTreeSet<usize>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("metrics", &self.metrics)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// A recorder for a run of `scenario` with `robots` robots; `trace` and
    /// `ticks_csv` receive the trace and the per-tick summary if given.
    pub fn new(
        scenario: &crate::scenario::Scenario,
        model: &Model,
        trace: Option<Box<dyn Write + Send>>,
        ticks_csv: Option<Box<dyn Write + Send>>,
    ) -> Self {
        let mut r = Recorder {
            radius: scenario.robots.radius,
            goal_tolerance: scenario.stop.goal_tolerance,
            metrics: Metrics {
                scenario: scenario.name.clone(),
                robots: scenario.robots.count,
                dt: model.dt,
                ..Default::default()
            },
            rr: BTreeSet::new(),
            ro: BTreeSet::new(),
            hasher: TraceDigest::default(),
            file_hasher: None,
            trace_every: 1,
            trace,
            ticks_csv,
            io_error: None,
            last_tick: None,
            awaiting_reformation: false,
            scratch_ids: Vec::new(),
            scratch_pts: Vec::new(),
            scratch_order: Vec::new(),
            last_safety_tick: None,
            safety_robots: BTreeSet::new(),
            guided_robots: BTreeSet::new(),
        };
        r.metrics.formation.target_radius = model.design_radius;
        r.metrics.trace_every = 1;
        r.write_line(true, "tick,id,x,y,vx,vy");
        r.write_line(
            false,
            "tick,t,members,min_robot_distance,min_obstacle_clearance,deviation,shape_along,shape_across,shape_cos,shape_sin",
        );
        r
    }

    fn write_line(&mut self, trace: bool, line: &str) {
        let sink = if trace {
            self.trace.as_mut()
        } else {
            self.ticks_csv.as_mut()
        };
        if let Some(w) = sink {
            if let Err(e) = writeln!(w, "{line}") {
                self.io_error.get_or_insert(e);
            }
        }
    }

    /// Records the snapshot of tick `tick`.
    pub fn record<S: Snapshot + ?Sized>(
        &mut self,
        model: &Model,
        tick: u64,
        snap: &S,
    ) -> TickSummary {
        let va = snap.virtual_agent();
        self.scratch_ids.clear();
        self.scratch_pts.clear();
        for id in 0..snap.slots() {
            if let Some(s) = snap.robot(id) {
                self.scratch_ids.push(id);
                self.scratch_pts.push(s.pos);
            }
        }
        let written = tick.is_multiple_of(self.trace_every);
        let min_clear = self.hash_and_trace(model, tick, snap, written);
        let min_rr = close_pairs(
            &self.scratch_ids,
            &self.scratch_pts,
            2.0 * self.radius,
            &mut self.rr,
            &mut self.scratch_order,
        );
        let deviation = model.formation_deviation(snap);
        let shape = snap.shape();
        let f = &mut self.metrics.formation;
        f.final_shape_axes = shape.axes;
        f.final_shape_error = deviation;
        let size =
            model.equilibrium_radius(self.scratch_ids.len()) * shape.axes[0].max(shape.axes[1]);
        f.final_shape_error_ratio = if size > 0.0 { deviation / size } else { 0.0 };
        let summary = TickSummary {
            members: self.scratch_ids.len(),
            min_robot_distance: min_rr,
            min_obstacle_clearance: min_clear,
            deviation,
        };
        if written && self.ticks_csv.is_some() {
            let [along, across] = shape.axes;
            let [cos, sin] = shape.heading;
            let line = format!(
                "{tick},{},{},{},{},{},{along},{across},{cos},{sin}",
                tick as f64 * model.dt,
                summary.members,
                min_rr,
                min_clear,
                deviation
            );
            self.write_line(false, &line);
        }
        self.fold_extremes(model, tick, va.pos, &summary);
        self.note_formation(model, tick, va.pos);
        self.last_tick = Some(tick);
        summary
    }

    /// Tick `tick`'s states into the digests and (when `written`) the
    /// trace, the virtual agent first, then the members (in
    /// `scratch_ids`) by id; also counts robots closer to an obstacle
    /// than their radius. The smallest obstacle clearance of any member.
    fn hash_and_trace<S: Snapshot + ?Sized>(
        &mut self,
        model: &Model,
        tick: u64,
        snap: &S,
        written: bool,
    ) -> f64 {
        let va = snap.virtual_agent();
        self.hasher.tick(tick, &va, self.scratch_ids.len());
        if let (Some(h), true) = (self.file_hasher.as_mut(), written) {
            h.tick(tick, &va, self.scratch_ids.len());
        }
        let to_trace = written && self.trace.is_some();
        if to_trace {
            self.trace_state(tick, -1, &va);
        }
        let mut min_clear = f64::INFINITY;
        for k in 0..self.scratch_ids.len() {
            let id = self.scratch_ids[k];
            let Some(s) = snap.robot(id) else { continue };
            self.hasher.member(id, &s);
            if let (Some(h), true) = (self.file_hasher.as_mut(), written) {
                h.member(id, &s);
            }
            if to_trace {
                self.trace_state(tick, id as i64, &s);
            }
            // Exact below both the radius and the smallest so far, which
            // is all the figures need (the min, and who is within radius).
            let c = model.min_clearance_below(s.pos, min_clear.max(self.radius));
            min_clear = min_clear.min(c);
            if c < self.radius {
                self.ro.insert(id);
            }
        }
        min_clear
    }

    /// One `trace.csv` line: `tick,id,x,y,vx,vy` (`id = -1`: the virtual
    /// agent).
    fn trace_state(&mut self, tick: u64, id: i64, s: &AgentState) {
        let line = format!(
            "{tick},{id},{},{},{},{}",
            s.pos.x, s.pos.y, s.vel.x, s.vel.y
        );
        self.write_line(true, &line);
    }

    /// The run's extremes so far, with this tick's figures; the time the
    /// virtual agent (at `va`) first reached the goal.
    fn fold_extremes(&mut self, model: &Model, tick: u64, va: Vector2<f64>, t: &TickSummary) {
        let (min_rr, min_clear, deviation) =
            (t.min_robot_distance, t.min_obstacle_clearance, t.deviation);
        let m = &mut self.metrics;
        if min_rr.is_finite() {
            m.min_robot_distance = Some(m.min_robot_distance.map_or(min_rr, |x| x.min(min_rr)));
        }
        if min_clear.is_finite() {
            m.min_obstacle_clearance = Some(
                m.min_obstacle_clearance
                    .map_or(min_clear, |x| x.min(min_clear)),
            );
        }
        m.max_formation_deviation = m.max_formation_deviation.max(deviation);
        if m.time_to_goal_s.is_none() && (va - model.va.goal).norm() <= self.goal_tolerance {
            m.time_to_goal_s = Some(tick as f64 * model.dt);
        }
    }

    /// The formation at this tick (the members in `scratch_pts`, the
    /// virtual agent at `va`): the final-formation figures, overwritten
    /// every tick so the last one stays; a change of membership and the
    /// re-formation after it; whether the goal is reached.
    fn note_formation(&mut self, model: &Model, tick: u64, va: Vector2<f64>) {
        let m = &mut self.metrics;
        let n = self.scratch_pts.len();
        let dists: Vec<f64> = self.scratch_pts.iter().map(|p| (p - va).norm()).collect();
        let f = &mut m.formation;
        f.final_members = n;
        f.equilibrium_radius = model.equilibrium_radius(n);
        f.final_mean_radius = if n > 0 {
            dists.iter().sum::<f64>() / n as f64
        } else {
            0.0
        };
        f.final_radius_spread = dists.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - dists.iter().copied().fold(f64::INFINITY, f64::min);
        if n == 0 {
            f.final_radius_spread = 0.0;
        }
        f.final_side_cv = side_cv(va, &self.scratch_pts);
        let cv = f.final_side_cv;
        match m.membership.last() {
            Some(last) if last.members == n => {}
            first => {
                let is_first = first.is_none();
                m.membership.push(MembershipChange {
                    tick,
                    members: n,
                    reformation_ticks: None,
                });
                self.awaiting_reformation = !is_first;
                if !is_first {
                    m.reformation_ticks = None;
                }
            }
        }
        if self.awaiting_reformation && cv < REFORMED_SIDE_CV {
            if let Some(last) = m.membership.last_mut() {
                last.reformation_ticks = Some(tick - last.tick);
                m.reformation_ticks = last.reformation_ticks;
            }
            self.awaiting_reformation = false;
        }
        m.reached_goal = (va - model.va.goal).norm() <= self.goal_tolerance;
    }

    /// Counts what robot `robot`'s step from tick `tick` did
    /// ([`crate::dynamics::step_flags`] bits).
    pub fn note_step(&mut self, tick: u64, robot: usize, flags: u32) {
        use crate::dynamics::step_flags::{GUIDED, SAFETY_ACTED, SAFETY_INFEASIBLE};
        if flags == 0 {
            return;
        }
        let m = &mut self.metrics.safety;
        if flags & SAFETY_ACTED != 0 {
            m.robot_steps += 1;
            if self.last_safety_tick != Some(tick) {
                m.ticks += 1;
                self.last_safety_tick = Some(tick);
            }
            self.safety_robots.insert(robot);
        }
        if flags & SAFETY_INFEASIBLE != 0 {
            m.infeasible_steps += 1;
        }
        if flags & GUIDED != 0 {
            m.guided_steps += 1;
            self.guided_robots.insert(robot);
        }
    }

    /// [`Recorder::note_step`] for every slot's flags of one tick.
    pub fn note_steps(&mut self, tick: u64, flags: &[u32]) {
        for (id, &f) in flags.iter().enumerate() {
            self.note_step(tick, id, f);
        }
    }

    /// Writes the rows of `trace.csv` and `ticks.csv` only for the ticks
    /// that are multiples of `every` (at least 1); the digest still covers
    /// every tick, and `trace_file_digest` covers the rows written.
    pub fn with_trace_every(mut self, every: u64) -> Self {
        self.trace_every = every.max(1);
        self.metrics.trace_every = self.trace_every;
        self.file_hasher = (self.trace_every > 1).then(TraceDigest::default);
        self
    }

    /// The metrics so far (without digest and timing).
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// Pushes the buffered rows of `trace.csv` and `ticks.csv` to their
    /// files; returns the first I/O error met writing them so far.
    pub fn flush(&mut self) -> Result<(), std::io::Error> {
        for w in [self.trace.as_mut(), self.ticks_csv.as_mut()]
            .into_iter()
            .flatten()
        {
            if let Err(e) = w.flush() {
                self.io_error.get_or_insert(e);
            }
        }
        match &self.io_error {
            Some(e) => Err(std::io::Error::new(e.kind(), e.to_string())),
            None => Ok(()),
        }
    }

    /// What was measured up to the last recorded tick, as a checkpoint:
    /// `complete = false`, `stop_reason` [`RUNNING`], the digest of the
    /// ticks so far and `wall_time_s` of the run so far.
    pub fn partial_metrics(&self, wall_time_s: f64) -> Metrics {
        let mut m = self.summarise(
            RUNNING,
            wall_time_s,
            self.hasher.clone(),
            self.file_hasher.clone(),
        );
        m.collisions = self.collisions();
        m.safety.robots = self.safety_robots.iter().copied().collect();
        m.safety.guided_robots = self.guided_robots.iter().copied().collect();
        m.complete = false;
        m
    }

    fn collisions(&self) -> Collisions {
        let rr: Vec<[usize; 2]> = self.rr.iter().copied().collect();
        let ro: Vec<usize> = self.ro.iter().copied().collect();
        Collisions {
            robot_robot: rr.len(),
            robot_obstacle: ro.len(),
            robot_robot_pairs: rr,
            robot_obstacle_robots: ro,
        }
    }

    /// The metrics with the tick count, stop reason, digests and timing
    /// filled in (collisions and safety robots are the caller's).
    fn summarise(
        &self,
        stop_reason: &str,
        wall_time_s: f64,
        hasher: TraceDigest,
        file_hasher: Option<TraceDigest>,
    ) -> Metrics {
        let mut m = self.metrics.clone();
        m.ticks = self.last_tick.unwrap_or(0);
        m.stop_reason = stop_reason.to_string();
        m.trace_digest = hasher.finish();
        m.trace_file_digest = file_hasher.map(TraceDigest::finish);
        m.wall_time_s = wall_time_s;
        m.ticks_per_second = if wall_time_s > 0.0 {
            m.ticks as f64 / wall_time_s
        } else {
            0.0
        };
        m
    }

    /// Finishes the run: `ticks` steps taken, why it stopped, its wall time.
    /// Returns the metrics (`complete = true`), or the first I/O error met
    /// writing the trace.
    pub fn finish(
        mut self,
        stop_reason: &str,
        wall_time_s: f64,
    ) -> Result<Metrics, std::io::Error> {
        self.flush()?;
        let hasher = std::mem::take(&mut self.hasher);
        let file_hasher = self.file_hasher.take();
        let mut m = self.summarise(stop_reason, wall_time_s, hasher, file_hasher);
        m.collisions = self.collisions();
        m.safety.robots = self.safety_robots.into_iter().collect();
        m.safety.guided_robots = self.guided_robots.into_iter().collect();
        m.complete = true;
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regular_polygon_has_zero_side_cv() {
        let pts: Vec<_> = (0..7)
            .map(|k| {
                let a = 2.0 * std::f64::consts::PI * k as f64 / 7.0 + 0.3;
                Vector2::new(1.0 + 0.8 * a.cos(), -2.0 + 0.8 * a.sin())
            })
            .collect();
        assert!(side_cv(Vector2::new(1.0, -2.0), &pts) < 1e-12);
        let mut bent = pts.clone();
        bent[2] += Vector2::new(0.1, 0.0);
        assert!(side_cv(Vector2::new(1.0, -2.0), &bent) > 0.01);
    }

    #[test]
    fn sweep_finds_the_brute_force_minimum() {
        let mut rng = crate::scenario::SplitMix64::new(3);
        let spread: Vec<_> = (0..300)
            .map(|_| Vector2::new(rng.next_f64() * 5.0, rng.next_f64() * 5.0))
            .collect();
        // Columns of points on the same x: the unstable sort orders ties
        // arbitrarily, and the sweep must not depend on it.
        let columns: Vec<_> = (0..300)
            .map(|k| Vector2::new(f64::from(k % 7) * 0.03, rng.next_f64() * 2.0))
            .collect();
        let mut order = Vec::new();
        for pts in [&spread, &columns, &spread] {
            let ids: Vec<usize> = (0..300).collect();
            let mut pairs = BTreeSet::new();
            let best = close_pairs(&ids, pts, 0.05, &mut pairs, &mut order);
            let mut brute = f64::INFINITY;
            let mut bp = BTreeSet::new();
            for i in 0..300 {
                for j in i + 1..300 {
                    let d = (pts[i] - pts[j]).norm();
                    brute = brute.min(d);
                    if d < 0.05 {
                        bp.insert([i, j]);
                    }
                }
            }
            assert_eq!(best, brute);
            assert_eq!(pairs, bp);
        }
    }
}
