//! The scenario file's TOML schema: every table and its defaults. Every
//! table denies unknown fields.

use crate::dynamics::{DampingMode, Pacing};
use crate::field::Repulsion;
use crate::obstacle::Obstacle;
pub use crate::shape::FormationSpec;
use serde::{Deserialize, Serialize};

/// The largest robot count a scenario may ask for.
pub const MAX_ROBOTS: usize = 4096;

/// A scenario, as written in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, reported in `metrics.json`.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// Time step (s).
    pub dt: f64,
    /// Tick budget: the run stops after this many steps at the latest.
    pub max_ticks: u64,
    /// The robots.
    pub robots: Robots,
    /// The formation potential field.
    pub fpf: FpfSpec,
    /// Robot-robot and robot-obstacle repulsion.
    pub repulsion: RepulsionSpec,
    /// Robot dynamics.
    #[serde(default)]
    pub dynamics: Dynamics,
    /// The virtual agent.
    pub virtual_agent: VirtualAgent,
    /// Obstacles.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Stop conditions.
    #[serde(default)]
    pub stop: Stop,
    /// The virtual agent's route planning and stall detection.
    #[serde(default)]
    pub route: RouteSpec,
    /// The formation's shape, its heading and how it changes along the
    /// route ([`crate::shape`]); the paper's ring by default.
    #[serde(default, skip_serializing_if = "FormationSpec::is_default")]
    pub formation: FormationSpec,
}

/// The robots' count, size and start positions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robots {
    /// Number of robots.
    pub count: usize,
    /// Body radius (m): two robots collide closer than `2 radius`, a robot
    /// and an obstacle closer than `radius`.
    pub radius: f64,
    /// Explicit start positions, one per robot.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::point::exact_list_opt"
    )]
    pub start: Option<Vec<[f64; 2]>>,
    /// Seeded random start positions in a box.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random: Option<RandomStart>,
}

/// Random start positions, uniform in a box, reproducible from the seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomStart {
    /// Seed of the generator (SplitMix64).
    pub seed: u64,
    /// Lower-left corner (m).
    #[serde(deserialize_with = "crate::point::exact")]
    pub min: [f64; 2],
    /// Upper-right corner (m).
    #[serde(deserialize_with = "crate::point::exact")]
    pub max: [f64; 2],
    /// Smallest centre distance between two robots (m); default `4 radius`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_separation: Option<f64>,
}

/// The FPF, given either by its spreads or by the wanted radius.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FpfSpec {
    /// `Kv`.
    pub kv: f64,
    /// `sigma_1`; give `s1` and `s2`, or `varsigma` and `radius`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s1: Option<f64>,
    /// `sigma_2`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s2: Option<f64>,
    /// `varsigma = s2 / s1`, with `radius`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub varsigma: Option<f64>,
    /// The wanted formation radius (m), with `varsigma`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// Multiplier on the FPF force.
    #[serde(default = "one")]
    pub gain: f64,
}

fn one() -> f64 {
    1.0
}

/// Both repulsions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RepulsionSpec {
    /// Between two robots (centre distance).
    pub robot: Repulsion,
    /// From an obstacle's nearest point to a robot's centre.
    pub obstacle: Repulsion,
}

/// Robot dynamics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dynamics {
    /// Velocity damping `c` (1/s).
    #[serde(default = "default_damping")]
    pub damping: f64,
    /// `relative` (to the virtual agent's velocity, default) or `absolute`.
    #[serde(default)]
    pub damping_mode: DampingMode,
    /// Optional speed bound (m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_speed: Option<f64>,
    /// The safety filter on every step's velocity: `on` (default) or
    /// `off` (the paper's plain dynamics).
    #[serde(default)]
    pub safety: Safety,
}

fn default_damping() -> f64 {
    3.0
}

impl Default for Dynamics {
    fn default() -> Self {
        Dynamics {
            damping: default_damping(),
            damping_mode: DampingMode::Relative,
            max_speed: None,
            safety: Safety::On,
        }
    }
}

/// Whether the safety filter bounds each step's velocity
/// ([`crate::safety`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Safety {
    /// Every robot keeps its clearance by construction.
    #[default]
    On,
    /// The paper's plain dynamics: the fields alone keep robots apart.
    Off,
}

/// The `[route]` table: how the virtual agent's route is planned and when a
/// run counts as stalled. Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouteSpec {
    /// Plan a route around the obstacles (default); `false` gives the
    /// paper's straight goal attraction and no stall detection.
    #[serde(default = "yes")]
    pub enabled: bool,
    /// Length (m) a squeeze through a passage narrower than the formation
    /// costs against a detour that keeps the formation whole; default: the
    /// formation's diameter (twice its equilibrium radius).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub squeeze_penalty: Option<f64>,
    /// A robot's clearance on the route, as a multiple of its radius
    /// (default 1.2): passages narrower than twice this are impassable.
    #[serde(default = "default_robot_margin")]
    pub robot_margin: f64,
    /// Seconds without progress after which the virtual agent replans, and
    /// after which the lagging robots count as stalled (default 30).
    #[serde(default = "default_stall_time")]
    pub stall_time: f64,
    /// The progress (m) that counts within `stall_time` (default 0.05).
    #[serde(default = "default_stall_progress")]
    pub stall_progress: f64,
    /// A robot closer than this (m) outside its ring is in place and never
    /// stalled (default 0.2).
    #[serde(default = "default_stall_lag")]
    pub stall_lag: f64,
    /// Replans allowed before a stalled run stops (default 2).
    #[serde(default = "default_max_replans")]
    pub max_replans: u32,
    /// Bound on the planner's graph (nodes); larger maps are refused.
    #[serde(default = "default_max_nodes")]
    pub max_nodes: usize,
}

fn default_robot_margin() -> f64 {
    1.2
}
fn default_stall_time() -> f64 {
    30.0
}
fn default_stall_progress() -> f64 {
    0.05
}
fn default_stall_lag() -> f64 {
    0.2
}
fn default_max_replans() -> u32 {
    2
}
fn default_max_nodes() -> usize {
    4000
}

impl Default for RouteSpec {
    fn default() -> Self {
        RouteSpec {
            enabled: true,
            squeeze_penalty: None,
            robot_margin: default_robot_margin(),
            stall_time: default_stall_time(),
            stall_progress: default_stall_progress(),
            stall_lag: default_stall_lag(),
            max_replans: default_max_replans(),
            max_nodes: default_max_nodes(),
        }
    }
}

/// The virtual agent: start, goal and planner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VirtualAgent {
    /// Start position (m).
    #[serde(deserialize_with = "crate::point::exact")]
    pub start: [f64; 2],
    /// Goal position (m).
    #[serde(deserialize_with = "crate::point::exact")]
    pub goal: [f64; 2],
    /// Goal attraction gain `lambda`.
    #[serde(default = "one")]
    pub lambda: f64,
    /// Velocity damping (1/s).
    #[serde(default = "default_va_damping")]
    pub damping: f64,
    /// Speed bound (m/s).
    pub max_speed: f64,
    /// Obstacle repulsion acting on the virtual agent (`Kr`, `s_o`).
    pub obstacle_repulsion: Repulsion,
    /// Pacing from the formation's deviation; absent means off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pacing: Option<Pacing>,
}

fn default_va_damping() -> f64 {
    2.0
}

/// When a run ends before its tick budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stop {
    /// The goal counts as reached within this distance (m).
    #[serde(default = "default_goal_tolerance")]
    pub goal_tolerance: f64,
    /// Stop once the goal is reached and the formation has settled.
    #[serde(default = "yes")]
    pub when_settled: bool,
    /// Settled: every robot's speed relative to the virtual agent below this (m/s) ...
    #[serde(default = "default_settle_speed")]
    pub settle_speed: f64,
    /// ... and the formation deviation below this (m) ...
    #[serde(default = "default_settle_deviation")]
    pub settle_deviation: f64,
    /// ... and the side-length coefficient of variation below this.
    #[serde(default = "default_settle_side_cv")]
    pub settle_side_cv: f64,
}

fn default_goal_tolerance() -> f64 {
    0.05
}
fn yes() -> bool {
    true
}
fn default_settle_speed() -> f64 {
    2e-3
}
fn default_settle_deviation() -> f64 {
    0.01
}
fn default_settle_side_cv() -> f64 {
    0.005
}

impl Default for Stop {
    fn default() -> Self {
        Stop {
            goal_tolerance: default_goal_tolerance(),
            when_settled: true,
            settle_speed: default_settle_speed(),
            settle_deviation: default_settle_deviation(),
            settle_side_cv: default_settle_side_cv(),
        }
    }
}
