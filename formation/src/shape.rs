//! The formation's shape about the virtual agent: the paper's ring, or an
//! ellipse (the ring scaled along and across a heading), and the planner
//! that turns and reshapes it along the route.
//!
//! The shape is an affine image of the paper's field: a robot at offset
//! `r` from the virtual agent feels the FPF potential at the *scaled*
//! distance `d' = |S^-1 H^T r|`, where `H` turns by the heading and
//! `S = diag(along, across)`. Its minima lie on the ellipse `d' = R`, the
//! force is the exact negative gradient of `gain U_v(d')`, and robots that
//! repel each other spread along that closed curve as they spread along the
//! ring, so each finds its place by itself, with no assignment. With
//! `along = across = 1` the field is the paper's, computed by the very same
//! code ([`ShapeFrame::force`] calls [`FpfParams::force`]), so a ring run
//! keeps its bits.
//!
//! What is in force at tick `k` ([`ShapeFrame`]) travels in the snapshot of
//! tick `k`; only the coordinator's [`ShapePlanner`] (and the reference
//! simulator's) changes it, so every robot acts on the same shape at the
//! same tick.

use crate::field::FpfParams;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// The shape in force at one tick, as every robot reads it from the
/// snapshot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeFrame {
    /// Semi-axes as multiples of the ring's radius: `[along, across]` the
    /// heading.
    pub axes: [f64; 2],
    /// The heading as a unit vector `[cos, sin]` (ignored by a ring).
    pub heading: [f64; 2],
}

impl Default for ShapeFrame {
    fn default() -> Self {
        ShapeFrame::RING
    }
}

impl ShapeFrame {
    /// The paper's ring.
    pub const RING: ShapeFrame = ShapeFrame {
        axes: [1.0, 1.0],
        heading: [1.0, 0.0],
    };

    /// Whether this is the paper's ring (the heading does not matter).
    #[inline]
    pub fn is_ring(&self) -> bool {
        self.axes == [1.0, 1.0]
    }

    /// Offset `r` in the shape's frame, divided by its axes: `(u/a, w/b)`.
    #[inline]
    fn scaled(&self, r: Vector2<f64>) -> (f64, f64) {
        let [c, s] = self.heading;
        let u = c * r.x + s * r.y;
        let w = c * r.y - s * r.x;
        (u / self.axes[0], w / self.axes[1])
    }

    /// What the potential is multiplied by: the longer semi-axis (at least
    /// 1), so that along it the pull is as strong as the ring's. Without
    /// it a column's tail, pulled `1 / along` as hard, is held at a
    /// corridor's mouth by its corners.
    #[inline]
    pub fn gain(&self) -> f64 {
        self.axes[0].max(self.axes[1]).max(1.0)
    }

    /// The FPF force on a robot at `q` from a virtual agent at `qv`, for
    /// this shape: the negative gradient of `gain() * fpf.gain * U_v(d')`.
    ///
    /// Beyond `peak` (the scaled distance of the FPF's strongest pull,
    /// [`FpfParams::peak_distance`], asked for only here) the pull stays at
    /// its peak: a flattened shape's field reaches `across` times as far
    /// across as the ring's, and without this a robot pushed a metre to
    /// the side of a column was lost to it (20 robots, 0.62 m corridor).
    #[inline]
    pub fn force(
        &self,
        fpf: &FpfParams,
        q: Vector2<f64>,
        qv: Vector2<f64>,
        peak: impl FnOnce() -> f64,
    ) -> Vector2<f64> {
        if self.is_ring() {
            return fpf.force(q, qv);
        }
        let (us, ws) = self.scaled(q - qv);
        let d = (us * us + ws * ws).sqrt();
        if d == 0.0 {
            return Vector2::zeros();
        }
        let f = fpf.radial_force(d.min(peak())) / d * self.gain();
        let (fu, fw) = (f * us / self.axes[0], f * ws / self.axes[1]);
        let [c, s] = self.heading;
        Vector2::new(c * fu - s * fw, s * fu + c * fw)
    }

    /// The signed distance (m, positive outside) of offset `r` from this
    /// shape's curve at ring radius `ring`: exactly `|r| - ring` for the
    /// ring, and to first order for an ellipse (`(d' - ring) / |grad d'|`).
    #[inline]
    pub fn offset(&self, r: Vector2<f64>, ring: f64) -> f64 {
        if self.is_ring() {
            return r.norm() - ring;
        }
        let (us, ws) = self.scaled(r);
        let d = (us * us + ws * ws).sqrt();
        if d == 0.0 {
            return -ring * self.axes[0].min(self.axes[1]);
        }
        let (gu, gw) = (us / self.axes[0], ws / self.axes[1]);
        let grad = (gu * gu + gw * gw).sqrt() / d;
        (d - ring) / grad
    }

    /// The place on the shape's curve at ring radius `ring` in direction
    /// `t` (radians) of its own frame, relative to the virtual agent.
    pub fn place(&self, ring: f64, t: f64) -> Vector2<f64> {
        let (u, w) = (
            ring * self.axes[0] * libm::cos(t),
            ring * self.axes[1] * libm::sin(t),
        );
        let [c, s] = self.heading;
        Vector2::new(c * u - s * w, s * u + c * w)
    }
}

/// The `[formation]` table: the shape the user wants, how it turns, and
/// whether it changes along the route. Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationSpec {
    /// `ring` (the paper's, default) or `ellipse`.
    #[serde(default)]
    pub shape: ShapeKind,
    /// The ellipse's semi-axis along the heading, as a multiple of the
    /// ring's radius (default 1).
    #[serde(default = "one")]
    pub along: f64,
    /// The ellipse's semi-axis across the heading, as a multiple of the
    /// ring's radius (default 1).
    #[serde(default = "one")]
    pub across: f64,
    /// A fixed heading (degrees, counter-clockwise from +x); absent: the
    /// shape faces the direction of travel.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading: Option<f64>,
    /// The fastest the shape turns (degrees per second, default 45).
    #[serde(default = "default_turn_rate")]
    pub turn_rate: f64,
    /// `width` (default): the shape flattens into a column where the route
    /// is narrower than the formation for longer than its diameter, and
    /// comes back after; `off`: the shape never changes.
    #[serde(default)]
    pub adapt: Adapt,
    /// The fastest an axis changes (multiples of the ring's radius per
    /// second, default 0.3).
    #[serde(default = "default_morph_rate")]
    pub morph_rate: f64,
    /// The most robots that squeeze through a short gap as a ring, the
    /// paper's way (default 10); a larger formation changes shape for it.
    #[serde(default = "default_squeeze_robots")]
    pub squeeze_robots: usize,
    /// The smallest distance (m) between neighbours spread evenly on the
    /// ring (default: 4 robot radii, one body's width between two bodies);
    /// a swarm too large for the field's ring gets a field stretched to a
    /// ring this sparse ([`crate::Scenario::swarm_scale`]). 0: never.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spacing: Option<f64>,
}

fn one() -> f64 {
    1.0
}
fn default_turn_rate() -> f64 {
    45.0
}
fn default_morph_rate() -> f64 {
    0.3
}
fn default_squeeze_robots() -> usize {
    10
}

impl Default for FormationSpec {
    fn default() -> Self {
        FormationSpec {
            shape: ShapeKind::Ring,
            along: 1.0,
            across: 1.0,
            heading: None,
            turn_rate: default_turn_rate(),
            adapt: Adapt::Width,
            morph_rate: default_morph_rate(),
            squeeze_robots: default_squeeze_robots(),
            spacing: None,
        }
    }
}

/// The user's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ShapeKind {
    /// The paper's regular polygon on a ring.
    #[default]
    Ring,
    /// The ring scaled by `along` and `across` the heading.
    Ellipse,
}

/// Whether the shape changes along the route.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Adapt {
    /// Flatten where the route is narrow (default).
    #[default]
    Width,
    /// A fixed shape.
    Off,
}

impl FormationSpec {
    /// Whether every field has its default (then `scenario.json` leaves
    /// the table out, as files written before it existed did).
    pub fn is_default(&self) -> bool {
        *self == FormationSpec::default()
    }

    /// The neighbour spacing for robots of `radius`: `spacing`, or 4 radii.
    pub fn spacing_for(&self, radius: f64) -> f64 {
        self.spacing.unwrap_or(4.0 * radius)
    }

    /// The user's shape's axes.
    pub fn axes(&self) -> [f64; 2] {
        match self.shape {
            ShapeKind::Ring => [1.0, 1.0],
            ShapeKind::Ellipse => [self.along, self.across],
        }
    }

    /// Checks every field; `issues` gets one entry per problem.
    pub fn validate(&self, issues: &mut Vec<crate::issue::Issue>) {
        use crate::issue::Issue;
        let mut positive = |name: &str, v: f64, what: &str| {
            if !(v.is_finite() && v > 0.0) {
                issues.push(Issue::new(
                    format!("formation.{name}"),
                    format!("must be a finite number > 0 ({what}), got {v}"),
                ));
            }
        };
        positive("along", self.along, "a multiple of the ring's radius");
        positive("across", self.across, "a multiple of the ring's radius");
        positive("turn_rate", self.turn_rate, "degrees per second");
        positive("morph_rate", self.morph_rate, "ring radii per second");
        if let Some(sp) = self.spacing {
            if !(sp.is_finite() && sp >= 0.0) {
                issues.push(Issue::new(
                    "formation.spacing",
                    format!(
                        "must be a finite distance >= 0 m (0: never stretch the ring), got {sp}"
                    ),
                ));
            }
        }
        if let Some(h) = self.heading {
            if !h.is_finite() {
                issues.push(Issue::new(
                    "formation.heading",
                    format!("must be a finite angle in degrees, got {h}"),
                ));
            }
        }
        if self.shape == ShapeKind::Ring && (self.along != 1.0 || self.across != 1.0) {
            issues.push(Issue::new(
                "formation.shape",
                "a ring has along = across = 1: give shape = \"ellipse\" to scale it",
            ));
        }
    }
}

/// One change of the shape's target, for `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShapeChange {
    /// The tick at which the shape began to change.
    pub tick: u64,
    /// The axes it changes to `[along, across]`.
    pub axes: [f64; 2],
    /// Why.
    pub reason: String,
}

/// The shape section of `metrics.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ShapeMetrics {
    /// The user's shape (`ring` or `ellipse`).
    pub shape: String,
    /// Its axes `[along, across]`.
    pub axes: [f64; 2],
    /// Every change of the target shape, in order.
    pub changes: Vec<ShapeChange>,
    /// Ticks during which the shape in force was not the user's.
    pub ticks_changed: u64,
    /// The narrowest across axis in force (multiples of the ring radius).
    pub min_across: f64,
    /// The narrow stretches of the first route where the shape changes:
    /// `[from, to]` (m along the route) with the free half-width there.
    pub stretches: Vec<Stretch>,
    /// The shape fitted at the goal, where the user's does not fit there.
    pub goal_fit: Option<GoalFit>,
}

/// A stretch of the route narrower than the formation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stretch {
    /// Where it begins (m along the route).
    pub from: f64,
    /// Where it ends (m along the route).
    pub to: f64,
    /// Where its narrow part ends (m along the route): once the
    /// formation's tail is past it, the shape comes back. (Its end `to`,
    /// where the clearance reaches the formation's, may lie beyond a goal
    /// just after a corridor, and a column waiting there for its tail to
    /// pass it never came back.)
    pub narrow_to: f64,
    /// The smallest clearance along it (m): the free half-width.
    pub clearance: f64,
    /// Over how long (m) the route stays within 15 % of that narrowest
    /// clearance.
    pub narrow_length: f64,
    /// The axes the formation takes there (the user's when it squeezes
    /// through as it is).
    pub axes: [f64; 2],
}

/// What the shape planner needs from the compiled scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeSettings {
    /// The user's shape.
    pub base: [f64; 2],
    /// A fixed heading (radians), or `None`: the direction of travel.
    pub heading: Option<f64>,
    /// The largest turn per tick (radians).
    pub turn_per_tick: f64,
    /// The largest change of an axis per tick.
    pub morph_per_tick: f64,
    /// Whether the shape adapts to the route's width.
    pub adapt: bool,
    /// The formation's ring radius (m, the equilibrium of its robots).
    pub ring: f64,
    /// A robot's radius (m).
    pub robot_radius: f64,
    /// Below this clearance (m) the route is narrower than the formation.
    pub formation_clearance: f64,
    /// How far from a wall (m) a robot must stay to be held by the FPF.
    pub pull_clearance: f64,
    /// How far ahead (m) the planner looks for a narrow stretch.
    pub look_ahead: f64,
    /// Whether a short gap is squeezed through as it is (few robots).
    pub squeezes_short_gaps: bool,
    /// The user's shape's name for metrics.
    pub name: &'static str,
    /// How far (m) a place on the shape must stay from every obstacle for
    /// the robot there to settle: beyond it a wall's push is below the
    /// FPF's pull back to the place at half the settle deviation.
    pub settle_clearance: f64,
    /// The smallest spacing (m) of robots spread along a fitted shape.
    pub spacing: f64,
    /// The robots in the formation.
    pub robots: usize,
}

/// The shape fitted at the goal where the user's does not fit there.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalFit {
    /// Its axes `[along, across]`.
    pub axes: [f64; 2],
    /// Its heading (radians), or `None`: the direction of arrival.
    pub heading: Option<f64>,
    /// How it differs from the user's shape.
    pub how: String,
}

/// Why no shape fits at the goal.
#[derive(Debug, Clone, PartialEq)]
pub struct NoFit {
    /// The smallest clearance (m) of the best shape tried.
    pub clearance: f64,
    /// The clearance (m) a place needs.
    pub needed: f64,
}

impl ShapeSettings {
    /// Whether the shape `axes` at heading `angle` round `goal` keeps every
    /// place `settle_clearance` from the obstacles (`clearance(p)`) and its
    /// robots `spacing` apart; the smallest clearance of its places.
    fn fits(
        &self,
        goal: Vector2<f64>,
        axes: [f64; 2],
        angle: f64,
        clearance: &impl Fn(Vector2<f64>) -> f64,
    ) -> (bool, f64) {
        let frame = ShapeFrame {
            axes,
            heading: [libm::cos(angle), libm::sin(angle)],
        };
        let perimeter = self.ring * ellipse_perimeter(axes[0], axes[1]);
        let roomy = perimeter >= self.spacing * self.robots as f64;
        let worst = (0..FIT_SAMPLES)
            .map(|j| {
                let t = std::f64::consts::TAU * j as f64 / FIT_SAMPLES as f64;
                clearance(goal + frame.place(self.ring, t))
            })
            .fold(f64::INFINITY, f64::min);
        (roomy && worst >= self.settle_clearance, worst)
    }

    /// The shape the formation takes at `goal`, arriving at heading
    /// `arrival`: `Ok(None)` when the user's shape fits; else the largest
    /// (by area) that fits, turned, flattened or shrunk, nearest the
    /// arrival heading among equals; `Err` when none fits.
    pub fn fit_at_goal(
        &self,
        goal: Vector2<f64>,
        arrival: f64,
        clearance: impl Fn(Vector2<f64>) -> f64,
    ) -> Result<Option<GoalFit>, NoFit> {
        let base = self.base;
        let heading0 = self.heading.unwrap_or(arrival);
        let (fits, worst) = self.fits(goal, base, heading0, &clearance);
        if fits {
            return Ok(None);
        }
        let mut tried = Vec::new();
        for shrink in (0..15).map(|k| 1.0 - 0.05 * k as f64) {
            for flat in (0..9).map(|k| 1.0 - 0.1 * k as f64) {
                let axes = [base[0] * shrink, base[1] * shrink * flat];
                let round = axes[0] == axes[1];
                for turn in 0..if round { 1 } else { 12 } {
                    // 0, +15, -15, +30, ... degrees from the arrival heading.
                    let k = (turn + 1) / 2;
                    let sign = if turn % 2 == 1 { 1.0 } else { -1.0 };
                    let delta = sign * (15.0 * k as f64).to_radians();
                    tried.push((axes, delta, heading0 + delta));
                }
            }
        }
        tried.sort_by(|a, b| {
            (b.0[0] * b.0[1])
                .total_cmp(&(a.0[0] * a.0[1]))
                .then(a.1.abs().total_cmp(&b.1.abs()))
        });
        let mut best = worst;
        for (axes, delta, angle) in tried {
            let (fits, w) = self.fits(goal, axes, angle, &clearance);
            best = best.max(w);
            if fits {
                let mut how = Vec::new();
                if axes[0] < base[0] {
                    how.push(format!("shrunk to {:.2}", axes[0] / base[0]));
                }
                if axes[1] / axes[0] < base[1] / base[0] {
                    how.push(format!(
                        "flattened to {:.2}",
                        (axes[1] / axes[0]) / (base[1] / base[0])
                    ));
                }
                if delta != 0.0 {
                    how.push(format!("turned {:+.0} degrees", delta.to_degrees()));
                }
                return Ok(Some(GoalFit {
                    axes,
                    heading: (axes[0] != axes[1]).then_some(angle),
                    how: how.join(", "),
                }));
            }
        }
        Err(NoFit {
            clearance: best,
            needed: self.settle_clearance,
        })
    }
}

/// Places sampled on a shape when it is fitted at the goal.
const FIT_SAMPLES: usize = 48;

/// Sample spacing (m) of the route's clearance profile.
const PROFILE_STEP: f64 = 0.05;

/// A stretch's narrow part is where its clearance is within this factor of
/// its narrowest: its length tells a gap in a wall (the paper's 1.0 m gap
/// in a 0.3 m wall is narrow for 0.85 m) from a corridor.
const NARROW_SLACK: f64 = 1.15;

/// The most samples a route's clearance profile takes (a 1 km route at
/// [`PROFILE_STEP`]).
const MAX_SAMPLES: usize = 20_000;

/// The planner of the shape in force: turns it towards the heading at a
/// bounded rate, and flattens it into a column ahead of a narrow stretch.
#[derive(Debug, Clone)]
pub struct ShapePlanner {
    settings: ShapeSettings,
    frame: ShapeFrame,
    angle: f64,
    target: [f64; 2],
    started: bool,
    route: Vec<Vector2<f64>>,
    /// The route's length (m).
    route_len: f64,
    stretches: Vec<Stretch>,
    goal_fit: Option<GoalFit>,
    metrics: ShapeMetrics,
}

impl ShapePlanner {
    /// A planner for `settings`, in the user's shape.
    pub fn new(settings: ShapeSettings) -> ShapePlanner {
        let base = settings.base;
        let angle = settings.heading.unwrap_or(0.0);
        ShapePlanner {
            metrics: ShapeMetrics {
                shape: settings.name.into(),
                axes: base,
                min_across: base[1],
                ..Default::default()
            },
            frame: ShapeFrame {
                axes: base,
                heading: [libm::cos(angle), libm::sin(angle)],
            },
            angle,
            target: base,
            started: false,
            settings,
            route: Vec::new(),
            route_len: 0.0,
            stretches: Vec::new(),
            goal_fit: None,
        }
    }

    /// Fits the shape at the goal (see [`ShapeSettings::fit_at_goal`]),
    /// for the last stretch of the way; a shape that fits nowhere is left
    /// as it is (validation refuses such a goal before a run).
    pub fn fit_goal(&mut self, goal: Vector2<f64>, clearance: impl Fn(Vector2<f64>) -> f64) {
        if !self.settings.adapt {
            return;
        }
        let arrival = arrival_heading(&self.route, goal);
        self.goal_fit = self
            .settings
            .fit_at_goal(goal, arrival, clearance)
            .ok()
            .flatten();
        self.metrics.goal_fit = self.goal_fit.clone();
    }

    /// The shape in force now.
    pub fn frame(&self) -> ShapeFrame {
        self.frame
    }

    /// What `metrics.json` reports.
    pub fn metrics(&self) -> &ShapeMetrics {
        &self.metrics
    }

    /// The narrow stretches of the route being followed.
    pub fn stretches(&self) -> &[Stretch] {
        &self.stretches
    }

    /// Takes a new route: measures its clearance and finds its narrow
    /// stretches (`clearance(p)`: the signed clearance at `p`).
    pub fn set_route(
        &mut self,
        waypoints: &[Vector2<f64>],
        clearance: impl Fn(Vector2<f64>) -> f64,
    ) {
        self.route = waypoints.to_vec();
        self.route_len = waypoints.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        if !self.started && self.settings.heading.is_none() {
            // The formation assembles facing its first leg.
            let first = waypoints.first().copied().unwrap_or_default();
            if let (_, Some(d)) = locate(waypoints, first, self.settings.ring) {
                self.angle = libm::atan2(d.y, d.x);
                self.frame.heading = [libm::cos(self.angle), libm::sin(self.angle)];
            }
        }
        self.stretches = if self.settings.adapt {
            find_stretches(&self.settings, waypoints, clearance)
        } else {
            Vec::new()
        };
        if self.metrics.stretches.is_empty() {
            self.metrics.stretches = self.stretches.clone();
        }
    }

    /// Moves the shape on by one tick for a virtual agent now at `pos`
    /// moving at `vel` towards `goal`, at `tick`.
    pub fn step(&mut self, tick: u64, pos: Vector2<f64>, vel: Vector2<f64>, goal: Vector2<f64>) {
        let s = &self.settings;
        let (along, dir) = locate(&self.route, pos, s.ring);
        let near_goal = self.near_goal(pos, goal, along);
        let fitted = self.goal_fit.as_ref().filter(|_| near_goal);
        let wanted = fitted
            .and_then(|f| f.heading)
            .or(s.heading)
            .unwrap_or_else(|| match dir {
                Some(d) => libm::atan2(d.y, d.x),
                None if vel.norm() > 1e-3 => libm::atan2(vel.y, vel.x),
                None if (goal - pos).norm() > 1e-9 => libm::atan2(goal.y - pos.y, goal.x - pos.x),
                None => self.angle,
            });
        self.angle = if self.started {
            turn_towards(self.angle, wanted, s.turn_per_tick)
        } else {
            wanted
        };
        self.started = true;
        let (target, reason) = match fitted {
            Some(f) => (
                f.axes,
                format!("the user's shape does not fit at the goal: {}", f.how),
            ),
            None => self.target_axes(along),
        };
        if target != self.target {
            self.target = target;
            self.metrics.changes.push(ShapeChange {
                tick,
                axes: target,
                reason,
            });
        }
        let m = self.settings.morph_per_tick;
        let axes = [
            approach(self.frame.axes[0], target[0], m),
            approach(self.frame.axes[1], target[1], m),
        ];
        self.frame = ShapeFrame {
            axes,
            heading: [libm::cos(self.angle), libm::sin(self.angle)],
        };
        if axes != self.settings.base {
            self.metrics.ticks_changed += 1;
        }
        self.metrics.min_across = self.metrics.min_across.min(axes[1]);
    }

    /// Whether the agent at `pos` (`along` metres down its route) is within
    /// the planner's look-ahead of the goal.
    fn near_goal(&self, pos: Vector2<f64>, goal: Vector2<f64>, along: Option<f64>) -> bool {
        let left = match along {
            Some(s) => self.route_len - s,
            None => (goal - pos).norm(),
        };
        left <= self.settings.look_ahead
    }

    /// The axes wanted with the agent `along` metres down its route: the
    /// narrowest adapted stretch within reach of the formation, else the
    /// user's shape.
    fn target_axes(&self, along: Option<f64>) -> ([f64; 2], String) {
        let base = (self.settings.base, "the user's shape".to_string());
        let Some(s) = along else { return base };
        let behind = self.settings.ring * self.frame.axes[0].max(1.0) + self.settings.robot_radius;
        let (lo, hi) = (s - behind, s + self.settings.look_ahead);
        self.stretches
            .iter()
            .filter(|st| st.narrow_to >= lo && st.from <= hi && st.axes != self.settings.base)
            .min_by(|a, b| a.axes[1].total_cmp(&b.axes[1]))
            .map_or(base, |st| {
                (
                    st.axes,
                    format!(
                        "the route is {:.2} m wide for {:.2} m from {:.2} m along it",
                        2.0 * st.clearance,
                        st.narrow_length,
                        st.from
                    ),
                )
            })
    }
}

/// The heading (radians) of the route's last leg, or +x.
fn arrival_heading(route: &[Vector2<f64>], goal: Vector2<f64>) -> f64 {
    let d = match route {
        [.., a, b] => b - a,
        [a] => goal - a,
        [] => Vector2::zeros(),
    };
    if d.norm() > 0.0 {
        libm::atan2(d.y, d.x)
    } else {
        0.0
    }
}

/// `x` moved towards `target` by at most `step` (landing on it exactly).
fn approach(x: f64, target: f64, step: f64) -> f64 {
    if (target - x).abs() <= step {
        target
    } else if target > x {
        x + step
    } else {
        x - step
    }
}

/// Angle `a` turned towards `b` by at most `step` (radians), the short way.
fn turn_towards(a: f64, b: f64, step: f64) -> f64 {
    let tau = 2.0 * std::f64::consts::PI;
    let mut d = (b - a) % tau;
    if d > std::f64::consts::PI {
        d -= tau;
    } else if d < -std::f64::consts::PI {
        d += tau;
    }
    if d.abs() <= step {
        b
    } else {
        a + step * d.signum()
    }
}

/// Where `pos` is along the polyline `route` (m from its start, of its
/// nearest point) and the route's direction `ahead` metres further on.
fn locate(
    route: &[Vector2<f64>],
    pos: Vector2<f64>,
    ahead: f64,
) -> (Option<f64>, Option<Vector2<f64>>) {
    if route.len() < 2 {
        return (None, None);
    }
    let (mut best, mut at, mut run) = (f64::INFINITY, 0.0, 0.0);
    for w in route.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = b - a;
        let len = ab.norm();
        let t = if len > 0.0 {
            ((pos - a).dot(&ab) / (len * len)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = (a + ab * t - pos).norm();
        if d < best {
            (best, at) = (d, run + t * len);
        }
        run += len;
    }
    (Some(at), direction_at(route, at + ahead))
}

/// The route's unit direction at `s` metres along it (its last leg's
/// beyond the end).
fn direction_at(route: &[Vector2<f64>], s: f64) -> Option<Vector2<f64>> {
    let mut run = 0.0;
    let mut last = None;
    for w in route.windows(2) {
        let ab = w[1] - w[0];
        let len = ab.norm();
        if len == 0.0 {
            continue;
        }
        last = Some(ab / len);
        if run + len >= s {
            return last;
        }
        run += len;
    }
    last
}

/// The route's stretches narrower than the formation, sampled every
/// [`PROFILE_STEP`], each with the axes the formation takes there.
fn find_stretches(
    s: &ShapeSettings,
    route: &[Vector2<f64>],
    clearance: impl Fn(Vector2<f64>) -> f64,
) -> Vec<Stretch> {
    let total: f64 = route.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    if !total.is_finite() {
        return Vec::new();
    }
    // A route longer than MAX_SAMPLES steps is sampled more coarsely.
    let step = PROFILE_STEP.max(total / MAX_SAMPLES as f64);
    let mut samples = Vec::new();
    let mut run = 0.0;
    for w in route.windows(2) {
        let ab = w[1] - w[0];
        let len = ab.norm();
        let n = (len / step).ceil().max(1.0) as usize;
        for k in 0..n {
            let t = k as f64 / n as f64;
            samples.push((run + t * len, clearance(w[0] + ab * t)));
        }
        run += len;
    }
    if let Some(&end) = route.last() {
        samples.push((run, clearance(end)));
    }
    let mut out = Vec::new();
    let mut k = 0;
    while k < samples.len() {
        if samples[k].1 >= s.formation_clearance {
            k += 1;
            continue;
        }
        let start = k;
        while k < samples.len() && samples[k].1 < s.formation_clearance {
            k += 1;
        }
        out.push(stretch(s, &samples[start..k], step));
    }
    out
}

/// One narrow stretch from its samples `(along, clearance)`.
fn stretch(s: &ShapeSettings, samples: &[(f64, f64)], step: f64) -> Stretch {
    let c = samples.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let near = c * NARROW_SLACK;
    let narrow = samples.iter().filter(|p| p.1 <= near).count() as f64 * step;
    let long = narrow > 2.0 * s.ring;
    // Within a robot's diameter of the pull clearance, the squeezed ring's
    // robots are pushed back about as hard as they are pulled through
    // (sweep of docs/sweeps.md: a ring stalls in a 0.6 m gap 0.5 m long).
    let tight = c < s.pull_clearance + 2.0 * s.robot_radius;
    let axes = if long || tight || !s.squeezes_short_gaps {
        column_axes(s, c)
    } else {
        s.base
    };
    Stretch {
        from: samples[0].0,
        to: samples[samples.len() - 1].0,
        narrow_to: samples
            .iter()
            .rev()
            .find(|p| p.1 <= near)
            .map_or(samples[samples.len() - 1].0, |p| p.0),
        clearance: c,
        narrow_length: narrow,
        axes,
    }
}

/// The ellipse that fits a free half-width `c`: across, what keeps its
/// robots `pull_clearance` from the walls (at least a robot's radius from
/// the centre line); along, what keeps the ring's perimeter, so its robots
/// keep their spacing (in two rows; in one file, the perimeter's length).
fn column_axes(s: &ShapeSettings, c: f64) -> [f64; 2] {
    let across_m = (c - s.pull_clearance).clamp(s.robot_radius, s.ring);
    let across = (across_m / s.ring).min(s.base[1]);
    let perimeter = ellipse_perimeter(s.base[0], s.base[1]);
    let (mut lo, mut hi) = (across, 4.0 * perimeter);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if ellipse_perimeter(mid, across) < perimeter {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let along = 0.5 * (lo + hi);
    // Rows closer than the robots' spacing, or pushed by the walls harder
    // than they can settle against, merge into one file, which needs the
    // whole perimeter's length, not half of it: a file of 20 robots on half
    // of it stood out 0.4 m past the column's ends, "lagging".
    let one_file = 2.0 * across_m < s.spacing || c - across_m < s.settle_clearance;
    if one_file && s.robots > 1 {
        let n = s.robots as f64;
        let file = 0.5 * perimeter * (n - 1.0) / n;
        return [along.max(file), across];
    }
    [along, across]
}

/// Ramanujan's approximation of an ellipse's perimeter.
pub fn ellipse_perimeter(a: f64, b: f64) -> f64 {
    std::f64::consts::PI * (3.0 * (a + b) - ((3.0 * a + b) * (a + 3.0 * b)).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ellipse(a: f64, b: f64, deg: f64) -> ShapeFrame {
        let t = deg.to_radians();
        ShapeFrame {
            axes: [a, b],
            heading: [t.cos(), t.sin()],
        }
    }

    #[test]
    fn ring_force_is_the_papers_bit_for_bit() {
        let p = FpfParams::PAPER;
        let f = ShapeFrame {
            axes: [1.0, 1.0],
            heading: [0.6, 0.8],
        };
        for k in 0..50 {
            let q = Vector2::new(0.1 * k as f64 - 2.0, 0.37 * k as f64 - 5.0);
            let qv = Vector2::new(0.2, -0.1);
            assert_eq!(f.force(&p, q, qv, || unreachable!()), p.force(q, qv));
            assert_eq!(f.offset(q - qv, 0.8), (q - qv).norm() - 0.8);
        }
    }

    #[test]
    fn ellipse_force_is_the_negative_gradient() {
        let p = FpfParams::PAPER;
        let f = ellipse(1.6, 0.3, 30.0);
        let pot = |q: Vector2<f64>| {
            let (u, w) = f.scaled(q);
            f.gain() * p.potential((u * u + w * w).sqrt())
        };
        let h = 1e-6;
        for k in 1..40 {
            let q = Vector2::new(0.07 * k as f64 - 1.3, 0.05 * k as f64 - 0.9);
            let g = Vector2::new(
                -(pot(q + Vector2::new(h, 0.0)) - pot(q - Vector2::new(h, 0.0))) / (2.0 * h),
                -(pot(q + Vector2::new(0.0, h)) - pot(q - Vector2::new(0.0, h))) / (2.0 * h),
            );
            let a = f.force(&p, q, Vector2::zeros(), || f64::INFINITY);
            assert!((a - g).norm() < 1e-6, "q {q:?}: {a:?} vs {g:?}");
        }
    }

    #[test]
    fn ellipse_places_are_its_minima() {
        let p = FpfParams::PAPER;
        let r = crate::design_map::scaled_radius(p.kv, p.varsigma()).expect("feasible") / p.s1;
        let f = ellipse(1.5, 0.4, -70.0);
        for k in 0..12 {
            let at = f.place(r, k as f64 * 0.5);
            assert!(f.force(&p, at, Vector2::zeros(), || 1.165).norm() < 1e-9);
            assert!(f.offset(at, r).abs() < 1e-12);
            // Just outside the curve the offset is positive and the field pulls in.
            let out = at * 1.01;
            assert!(f.offset(out, r) > 0.0);
            assert!(f.force(&p, out, Vector2::zeros(), || 1.165).dot(&at) < 0.0);
            // Far out, the pull stays at its peak.
            let far = f.force(&p, at * 20.0, Vector2::zeros(), || p.peak_distance());
            assert!(far.norm() > 0.3 && far.dot(&at) < 0.0, "{far:?}");
        }
    }

    #[test]
    fn turns_and_morphs_at_bounded_rates() {
        assert_eq!(turn_towards(0.0, 1.0, 0.1), 0.1);
        assert_eq!(turn_towards(3.0, -3.0, 0.1), 3.1);
        assert_eq!(turn_towards(0.0, 0.05, 0.1), 0.05);
        assert_eq!(approach(1.0, 0.2, 0.3), 0.7);
        assert_eq!(approach(0.3, 0.2, 0.3), 0.2);
    }

    fn settings() -> ShapeSettings {
        ShapeSettings {
            base: [1.0, 1.0],
            heading: None,
            turn_per_tick: 0.01,
            morph_per_tick: 0.01,
            adapt: true,
            ring: 0.8,
            robot_radius: 0.05,
            formation_clearance: 0.85,
            pull_clearance: 0.24,
            look_ahead: 2.0,
            squeezes_short_gaps: true,
            name: "ring",
            settle_clearance: 0.6,
            spacing: 0.2,
            robots: 5,
        }
    }

    #[test]
    fn a_corridor_is_a_stretch_a_short_gap_is_squeezed() {
        let s = settings();
        let route = [Vector2::new(-5.0, 0.0), Vector2::new(5.0, 0.0)];
        // A corridor 0.7 m wide for x in [-2, 2].
        let corridor = |q: Vector2<f64>| {
            if q.x.abs() <= 2.0 {
                0.35 - q.y.abs()
            } else {
                ((q.x.abs() - 2.0).powi(2) + 0.35f64.powi(2)).sqrt()
            }
        };
        let st = find_stretches(&s, &route, corridor);
        assert_eq!(st.len(), 1);
        assert!(st[0].narrow_length > 4.0, "{st:?}");
        assert!(st[0].axes[1] < 0.2 && st[0].axes[0] > 1.4, "{st:?}");
        // Within the settle clearance of the walls its rows merge into one
        // file as long as (n - 1) / n of the ring's perimeter.
        let file = std::f64::consts::PI * 4.0 / 5.0;
        assert!((st[0].axes[0] - file).abs() < 1e-12, "{st:?}");
        // Rows the walls leave alone keep the ring's perimeter.
        let roomy = ShapeSettings {
            settle_clearance: 0.0,
            spacing: 0.0,
            ..settings()
        };
        let st = find_stretches(&roomy, &route, corridor);
        let perim = ellipse_perimeter(st[0].axes[0], st[0].axes[1]);
        assert!((perim - 2.0 * std::f64::consts::PI).abs() < 1e-6);
        // A gap 1.0 m wide in a 0.3 m wall.
        let gap = |q: Vector2<f64>| {
            let dx = (q.x.abs() - 0.15).max(0.0);
            (dx * dx + 0.25).sqrt()
        };
        let st = find_stretches(&s, &route, gap);
        assert_eq!(st.len(), 1);
        assert_eq!(st[0].axes, [1.0, 1.0], "{st:?}");
        // With many robots the same gap changes the shape.
        let many = ShapeSettings {
            squeezes_short_gaps: false,
            ..settings()
        };
        assert!(find_stretches(&many, &route, gap)[0].axes[1] < 1.0);
    }

    #[test]
    fn the_planner_flattens_before_a_corridor_and_recovers_after() {
        let mut p = ShapePlanner::new(settings());
        let route = [Vector2::new(-5.0, 0.0), Vector2::new(5.0, 0.0)];
        p.set_route(&route, |q: Vector2<f64>| {
            if q.x.abs() <= 2.0 {
                0.35 - q.y.abs()
            } else {
                ((q.x.abs() - 2.0).powi(2) + 0.35f64.powi(2)).sqrt()
            }
        });
        let goal = Vector2::new(5.0, 0.0);
        let mut tick = 0;
        let mut x = -5.0;
        let mut flattest: f64 = 1.0;
        while x < 5.0 {
            p.step(tick, Vector2::new(x, 0.0), Vector2::new(0.2, 0.0), goal);
            if x > -2.0 && x < 2.0 {
                flattest = flattest.min(p.frame().axes[1]);
            }
            if (-1.5..1.5).contains(&x) {
                assert!(p.frame().axes[1] < 0.2, "at {x}: {:?}", p.frame());
            }
            x += 0.002;
            tick += 1;
        }
        assert!(flattest < 0.2);
        for _ in 0..1000 {
            p.step(tick, goal, Vector2::zeros(), goal);
            tick += 1;
        }
        assert!(p.frame().is_ring(), "{:?}", p.frame());
        assert_eq!(p.metrics().changes.len(), 2, "{:?}", p.metrics().changes);
    }
}
