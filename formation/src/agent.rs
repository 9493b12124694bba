//! The virtual agent's route: planned before the run ([`crate::route`]),
//! followed waypoint by waypoint, replanned when progress stalls; the trail
//! of passed route points that robots follow back into sight; and the stall
//! monitor that ends a run which cannot finish.
//!
//! The reference simulator and the coordinator drive one [`AgentPlanner`]
//! each, with the same snapshots in the same order, so both make the same
//! decisions at the same ticks and trajectories stay bit-identical.
//!
//! Following: the agent aims at its current target, the first waypoint
//! ahead that is not a gate. It moves its aim on when it comes within half
//! the route's clearance of it, or sees the next target with 0.9 of the
//! route's clearance. On the last leg the pull is the paper's goal term
//! `lambda (goal - q)`, bit for bit; before it, the pull points at the
//! target with the magnitude the goal term would have at the remaining
//! route length, so the agent does not slow down at a waypoint.

use crate::dynamics::{step_virtual_agent_with, AgentState, Model, Shaped, Snapshot};
pub use crate::route::RouteSettings;
use crate::route::{Route, RouteParams};
use crate::shape::{ShapeFrame, ShapePlanner};
use nalgebra::Vector2;
use serde::Serialize;

/// How many passed route points a snapshot carries (the wire's trail).
pub const TRAIL_LEN: usize = 8;

/// One replan of the route.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Replan {
    /// The tick at which the agent replanned.
    pub tick: u64,
    /// Why.
    pub reason: String,
    /// The new route's waypoints.
    pub waypoints: Vec<[f64; 2]>,
    /// Whether the new route squeezes the formation.
    pub squeezes: bool,
}

/// A robot that made no progress towards its place.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StalledRobot {
    /// Its slot id.
    pub robot: usize,
    /// Where it was when the run stopped.
    pub pos: [f64; 2],
    /// How far outside its ring it was (m).
    pub lag: f64,
    /// For how long it had made no progress (s).
    pub stalled_s: f64,
}

/// Why a run stalled.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stall {
    /// The tick at which it was decided.
    pub tick: u64,
    /// What made no progress.
    pub reason: String,
    /// The robots without progress.
    pub robots: Vec<StalledRobot>,
}

/// The route section of `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct RouteMetrics {
    /// The first route's waypoints (start to goal).
    pub waypoints: Vec<[f64; 2]>,
    /// Which of them are gates (narrow passages on a leg).
    pub gates: Vec<usize>,
    /// Its length (m).
    pub length: f64,
    /// The clearance it keeps (m).
    pub clearance: f64,
    /// Whether the formation must deform to follow it.
    pub squeezes: bool,
    /// The virtual agent's travelled path length (m).
    pub agent_path_length: f64,
    /// Ticks at which the safety filter bounded the agent's own step.
    pub agent_safety_ticks: u64,
    /// Every replan.
    pub replans: Vec<Replan>,
    /// Why the route may not work out (see [`route_warning`]).
    pub warning: Option<String>,
}

/// Progress record of one robot (or of the agent): the best distance seen
/// and when it was last improved on.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Best {
    value: f64,
    tick: u64,
}

impl Best {
    /// Takes `value` as progress when it beats the best by `by` (or when
    /// `done`), and says for how many ticks nothing has been gained.
    fn update(&mut self, value: f64, tick: u64, by: f64, done: bool) -> u64 {
        if done || value < self.value - by {
            *self = Best { value, tick };
        }
        tick.saturating_sub(self.tick)
    }
}

/// The virtual agent's route follower, trail and stall monitor.
#[derive(Debug, Clone)]
pub struct AgentPlanner {
    settings: RouteSettings,
    route: Option<Route>,
    /// Waypoint indices the agent aims at (every non-gate one after the start).
    targets: Vec<usize>,
    aim: usize,
    /// The next route point not yet passed.
    next_pass: usize,
    trail: Vec<Vector2<f64>>,
    agent: Best,
    formation: Best,
    robots: Vec<Option<Best>>,
    follow: Vec<bool>,
    metrics: RouteMetrics,
    shape: ShapePlanner,
    /// The tick of the snapshot the next [`AgentPlanner::step`] reads.
    tick: u64,
}

impl AgentPlanner {
    /// A follower of `route` (`None`: the paper's goal attraction, no
    /// monitor) for a run with `slots` robot slots.
    pub fn new(model: &Model, route: Option<Route>, slots: usize) -> AgentPlanner {
        let mut p = AgentPlanner {
            settings: model.route.clone(),
            route: None,
            targets: Vec::new(),
            aim: 0,
            next_pass: 1,
            trail: Vec::new(),
            agent: Best {
                value: f64::INFINITY,
                tick: 0,
            },
            formation: Best {
                value: f64::INFINITY,
                tick: 0,
            },
            robots: vec![None; slots],
            follow: vec![false; slots],
            metrics: RouteMetrics::default(),
            shape: ShapePlanner::new(model.shape.clone()),
            tick: 0,
        };
        if let Some(r) = &route {
            p.metrics.waypoints = r.waypoints.iter().map(|w| [w.x, w.y]).collect();
            p.metrics.gates = r.gates.clone();
            p.metrics.length = r.length;
            p.metrics.clearance = r.clearance;
            p.metrics.squeezes = r.squeezes;
            p.metrics.warning = route_warning(&model.route, r);
        }
        // The route's start is the trail's first point: a robot left in the
        // start area behind a corner (the agent and every passed point out
        // of its sight) heads back to where the route began, from where it
        // sees the way on.
        if let Some(start) = route.as_ref().and_then(|r| r.waypoints.first()) {
            p.trail.push(*start);
        }
        p.set_route(model, route);
        let obstacles = &model.obstacles;
        p.shape.fit_goal(model.va.goal, |q| {
            crate::obstacle::min_clearance(obstacles, q)
        });
        p
    }

    fn set_route(&mut self, model: &Model, route: Option<Route>) {
        if let Some(r) = &route {
            let obstacles = &model.obstacles;
            self.shape.set_route(&r.waypoints, |q| {
                crate::obstacle::min_clearance(obstacles, q)
            });
        }
        self.targets = route
            .as_ref()
            .map(|r| {
                (1..r.waypoints.len())
                    .filter(|k| !r.gates.contains(k))
                    .collect()
            })
            .unwrap_or_default();
        self.route = route;
        self.aim = 0;
        self.next_pass = 1;
    }

    /// The route being followed.
    pub fn route(&self) -> Option<&Route> {
        self.route.as_ref()
    }

    /// The passed route points, oldest first (at most [`TRAIL_LEN`]).
    pub fn trail(&self) -> &[Vector2<f64>] {
        &self.trail
    }

    /// Per slot: the robot is told to follow the trail although it may see
    /// the agent, because it has lagged beyond `stall_lag` without closing
    /// in for a third of `stall_time` (set by [`AgentPlanner::observe`];
    /// the snapshot carries it).
    pub fn following(&self) -> &[bool] {
        &self.follow
    }

    /// Every replan so far, in order.
    pub fn replans(&self) -> &[Replan] {
        &self.metrics.replans
    }

    /// What `metrics.json` reports of the route (`None` without one).
    pub fn metrics(&self) -> Option<RouteMetrics> {
        self.settings.enabled.then(|| self.metrics.clone())
    }

    /// The shape in force at the tick of the next [`AgentPlanner::step`]
    /// (what that tick's snapshot carries).
    pub fn shape(&self) -> ShapeFrame {
        self.shape.frame()
    }

    /// What `metrics.json` reports of the shape.
    pub fn shape_metrics(&self) -> &crate::shape::ShapeMetrics {
        self.shape.metrics()
    }

    /// `snap` with the shape in force, for whoever measures the formation
    /// against it (the stop decision, the metrics).
    pub fn shaped<'a, S: Snapshot + ?Sized>(&self, snap: &'a S) -> Shaped<'a, S> {
        Shaped {
            snap,
            shape: self.shape.frame(),
        }
    }

    /// The agent's state at tick `k + 1` from the snapshot of tick `k`,
    /// and the shape in force at tick `k + 1`.
    pub fn step<S: Snapshot + ?Sized>(&mut self, model: &Model, snap: &S) -> AgentState {
        let snap = &self.shaped(snap);
        let pos = snap.virtual_agent().pos;
        let attraction = match &self.route {
            None => crate::field::goal_force(model.va.lambda, pos, model.va.goal),
            Some(_) => {
                self.advance_aim(model, pos);
                self.attraction(model, pos)
            }
        };
        let (next, acted) = step_virtual_agent_with(model, snap, attraction);
        self.metrics.agent_safety_ticks += u64::from(acted);
        self.metrics.agent_path_length += (next.pos - pos).norm();
        self.pass_points(next.pos);
        self.tick += 1;
        self.shape
            .step(self.tick, next.pos, next.vel, model.va.goal);
        next
    }

    fn advance_aim(&mut self, model: &Model, pos: Vector2<f64>) {
        let Some(r) = &self.route else { return };
        while self.aim + 1 < self.targets.len() {
            let here = r.waypoints[self.targets[self.aim]];
            let next = r.waypoints[self.targets[self.aim + 1]];
            let reached = (here - pos).norm() <= 0.5 * r.clearance;
            if !reached && !model.visible(pos, next, 0.9 * r.clearance) {
                break;
            }
            self.aim += 1;
        }
    }

    fn attraction(&self, model: &Model, pos: Vector2<f64>) -> Vector2<f64> {
        let lambda = model.va.lambda;
        let (Some(r), Some(&k)) = (&self.route, self.targets.get(self.aim)) else {
            return crate::field::goal_force(lambda, pos, model.va.goal);
        };
        if k + 1 == r.waypoints.len() {
            return crate::field::goal_force(lambda, pos, model.va.goal);
        }
        let to = r.waypoints[k] - pos;
        let d = to.norm();
        if d == 0.0 {
            return Vector2::zeros();
        }
        to * (lambda * (d + rest_length(&r.waypoints, k)) / d)
    }

    /// Moves passed route points (beyond the perpendicular through the point
    /// on the way to the next one) onto the trail.
    fn pass_points(&mut self, pos: Vector2<f64>) {
        let Some(r) = &self.route else { return };
        let limit = self.targets.get(self.aim).copied().unwrap_or(0);
        while self.next_pass < r.waypoints.len() - 1 && self.next_pass <= limit {
            let w = r.waypoints[self.next_pass];
            let ahead = r.waypoints[self.next_pass + 1] - w;
            if (pos - w).dot(&ahead) <= 0.0 {
                break;
            }
            if self.trail.len() == TRAIL_LEN {
                self.trail.remove(0);
            }
            self.trail.push(w);
            self.next_pass += 1;
        }
    }

    /// The route length left from `pos`: to the current target, then along
    /// the route.
    fn remaining(&self, pos: Vector2<f64>) -> f64 {
        match (&self.route, self.targets.get(self.aim)) {
            (Some(r), Some(&k)) => (r.waypoints[k] - pos).norm() + rest_length(&r.waypoints, k),
            _ => 0.0,
        }
    }

    /// Watches the snapshot of `tick` for progress, before the stop
    /// decision: replans when the agent or a robot has made none for
    /// `stall_time`, and returns the stall that ends the run once the
    /// replans are used up.
    pub fn observe<S: Snapshot + ?Sized>(
        &mut self,
        model: &Model,
        tick: u64,
        goal_tolerance: f64,
        snap: &S,
    ) -> Option<Stall> {
        self.route.as_ref()?;
        let va = snap.virtual_agent().pos;
        let at_goal = (va - model.va.goal).norm() <= goal_tolerance;
        let s = self.settings.clone();
        let idle = self
            .agent
            .update(self.remaining(va), tick, s.stall_progress, at_goal);
        let (lagging, stuck) = self.lagging_robots(model, tick, snap);
        let behind = self
            .formation
            .update(lagging, tick, s.stall_progress, lagging == 0.0);
        let reason = if idle >= s.stall_ticks {
            format!(
                "the virtual agent made no progress along its route for {:.1} s",
                idle as f64 * model.dt
            )
        } else if behind >= s.stall_ticks {
            format!(
                "the robots lagging behind their places came no closer for {:.1} s",
                behind as f64 * model.dt
            )
        } else {
            return None;
        };
        if self.metrics.replans.len() < s.max_replans as usize {
            self.replan(model, tick, va, reason);
            return None;
        }
        Some(Stall {
            tick,
            reason,
            robots: stuck,
        })
    }

    /// How far the members lag beyond `stall_lag` outside their ring, in
    /// sum (the formation's progress: it falls whenever one robot closes
    /// in, so a queue at a gap counts as progress), and the lagging robots
    /// with how long each has not closed in.
    fn lagging_robots<S: Snapshot + ?Sized>(
        &mut self,
        model: &Model,
        tick: u64,
        snap: &S,
    ) -> (f64, Vec<StalledRobot>) {
        let va = snap.virtual_agent().pos;
        let members = (0..snap.slots())
            .filter(|&j| snap.robot(j).is_some())
            .count();
        let ring = model.equilibrium_radius(members);
        let shape = self.shape.frame();
        let s = &self.settings;
        let (mut sum, mut out) = (0.0, Vec::new());
        for (id, best) in self.robots.iter_mut().enumerate() {
            let Some(me) = snap.robot(id) else {
                *best = None;
                self.follow[id] = false;
                continue;
            };
            let lag = shape.offset(me.pos - va, ring).max(0.0);
            let b = best.get_or_insert(Best { value: lag, tick });
            let idle = b.update(lag, tick, s.stall_progress, lag <= s.stall_lag);
            self.follow[id] = lag > s.stall_lag && idle >= s.stall_ticks / 3;
            if lag > s.stall_lag {
                sum += lag - s.stall_lag;
                out.push(StalledRobot {
                    robot: id,
                    pos: [me.pos.x, me.pos.y],
                    lag,
                    stalled_s: idle as f64 * model.dt,
                });
            }
        }
        (sum, out)
    }

    /// Plans again from `from`; a route that squeezed is replaced by a
    /// detour that keeps the formation whole, if one exists.
    fn replan(&mut self, model: &Model, tick: u64, from: Vector2<f64>, reason: String) {
        let mut params = self.settings.params;
        if self.route.as_ref().is_some_and(|r| r.squeezes) {
            params.squeeze_penalty = f64::INFINITY;
        }
        // A failed replan (the agent pushed next to a wall) keeps the route.
        if let Ok(r) = plan_from(
            &model.obstacles,
            from,
            model.va.goal,
            &self.settings,
            &params,
        ) {
            self.metrics.replans.push(Replan {
                tick,
                reason,
                waypoints: r.waypoints.iter().map(|w| [w.x, w.y]).collect(),
                squeezes: r.squeezes,
            });
            self.set_route(model, Some(r));
        } else {
            self.metrics.replans.push(Replan {
                tick,
                reason: format!("{reason}; no new route from here, the old one is kept"),
                waypoints: Vec::new(),
                squeezes: false,
            });
        }
        self.agent = Best {
            value: f64::INFINITY,
            tick,
        };
        self.formation = Best {
            value: f64::INFINITY,
            tick,
        };
        for b in self.robots.iter_mut().flatten() {
            *b = Best {
                value: b.value,
                tick,
            };
        }
    }
}

/// [`crate::route::plan`] from an agent at `from`, avoiding passages that
/// leave less than `settings.pull_clearance` (robots could not be pulled
/// into them) when another way exists, and taking them when none does.
pub fn plan_from(
    obstacles: &[crate::obstacle::Obstacle],
    from: Vector2<f64>,
    goal: Vector2<f64>,
    settings: &RouteSettings,
    params: &RouteParams,
) -> Result<Route, crate::route::RouteError> {
    let mut strict = *params;
    strict.robot_clearance = strict.robot_clearance.max(settings.pull_clearance);
    strict.formation_clearance = strict.formation_clearance.max(strict.robot_clearance);
    match plan_between(obstacles, from, goal, &strict) {
        Ok(r) => Ok(r),
        Err(_) if strict != *params => plan_between(obstacles, from, goal, params),
        Err(e) => Err(e),
    }
}

/// [`crate::route::plan`] for a point agent: an end closer to an obstacle
/// than a robot's clearance (but outside it) lowers the clearance the
/// planner requires to what that end has; the planner still widens the
/// route wherever it can.
fn plan_between(
    obstacles: &[crate::obstacle::Obstacle],
    from: Vector2<f64>,
    goal: Vector2<f64>,
    params: &RouteParams,
) -> Result<Route, crate::route::RouteError> {
    let mut p = *params;
    let ends = crate::obstacle::min_clearance(obstacles, from)
        .min(crate::obstacle::min_clearance(obstacles, goal));
    if ends > 0.0 && ends < p.robot_clearance {
        p.robot_clearance = ends * (1.0 - 1e-6);
        p.formation_clearance = p.formation_clearance.max(p.robot_clearance);
    }
    crate::route::plan(obstacles, from, goal, &p)
}

/// A warning when the only route passes closer to a wall than the pull
/// clearance: there the walls push harder than the FPF can pull, so the
/// robots may not get through (the run then stops as stalled).
pub fn route_warning(settings: &RouteSettings, route: &Route) -> Option<String> {
    (route.clearance < settings.pull_clearance).then(|| {
        format!(
            "the only route keeps just {:.3} m from the walls, less than the {:.3} m within which their repulsion pushes harder than the FPF pulls: the robots may not get through (widen the passage, or weaken repulsion.obstacle)",
            route.clearance, settings.pull_clearance
        )
    })
}

/// The length of the route from waypoint `k` to the goal.
fn rest_length(w: &[Vector2<f64>], k: usize) -> f64 {
    w[k..].windows(2).map(|p| (p[1] - p[0]).norm()).sum()
}
