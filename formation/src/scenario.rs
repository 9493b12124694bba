//! Scenario files: the TOML schema, its validation, and its compilation into a
//! [`Model`] and the initial state.
//!
//! Every table denies unknown fields, and [`Scenario::validate`] reports
//! *every* problem with its field path (for example `robots.start[3]`), so a
//! user fixes a file in one pass.

use crate::dynamics::{AgentState, DampingMode, Model, Pacing, VirtualAgentModel};
use crate::field::{FpfParams, Repulsion};
use crate::issue::{check_non_negative, check_positive};
pub use crate::issue::{check_point, Issue, Issues};
use crate::obstacle::{min_clearance, Obstacle};
use crate::route::{Route, RouteError, RouteParams, RouteSettings};
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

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

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid TOML for the schema (unknown field, wrong type, ...).
    #[error("scenario {path} is malformed: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and column.
        message: String,
    },
    /// The file parsed but its values are invalid.
    #[error("scenario {path} is invalid: {issues}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Every problem.
        issues: Issues,
    },
}

/// SplitMix64: a tiny, portable, seedable generator, so random starts are
/// the same on every machine and in every version of this crate.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// A uniform number in `[0, 1)`.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// The fraction of its peak pull at which the FPF no longer holds a robot:
/// a robot starting beyond [`FpfParams::reach`] of this fraction is an error.
pub const REACH_FRACTION: f64 = 0.05;

impl Scenario {
    /// Parses TOML text (no validation).
    pub fn from_toml(text: &str) -> Result<Scenario, String> {
        toml::from_str(text).map_err(|e| {
            let message = e.to_string();
            // An obstacle is read whole before its `type` picks the variant,
            // so toml can only point at its `[[obstacles]]` header: name
            // which obstacle it is.
            let Some(span) = e.span() else {
                return message;
            };
            let here = text.get(span.start..).and_then(|t| t.lines().next());
            if here.is_none_or(|l| l.trim() != "[[obstacles]]") {
                return message;
            }
            // toml points at the list's first header whichever entry is
            // wrong: read the entries one by one to find it.
            let bad = text.parse::<toml::Table>().ok().and_then(|t| {
                let list = t.get("obstacles")?.as_array()?.clone();
                list.into_iter()
                    .position(|o| o.try_into::<Obstacle>().is_err())
            });
            match bad {
                Some(k) => format!("obstacles[{k}]: {message}"),
                None => message,
            }
        })
    }

    /// Reads, parses and validates a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_owned(),
            source,
        })?;
        let scenario = Scenario::from_toml(&text).map_err(|message| ScenarioError::Parse {
            path: path.to_owned(),
            message,
        })?;
        scenario
            .validate()
            .map_err(|issues| ScenarioError::Invalid {
                path: path.to_owned(),
                issues,
            })?;
        Ok(scenario)
    }

    /// The canonical text of the scenario (JSON, fields in schema order),
    /// what the coordinator announces to robots and what is hashed.
    pub fn canonical_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Parses the canonical text.
    pub fn from_canonical_json(text: &str) -> Result<Scenario, String> {
        serde_json::from_str(text).map_err(|e| e.to_string())
    }

    /// SHA-256 of the canonical text: two files that parse to the same
    /// scenario have the same hash, whatever their layout or comments.
    pub fn hash(&self) -> [u8; 32] {
        Sha256::digest(self.canonical_json().as_bytes()).into()
    }

    /// The FPF parameters, resolving `varsigma` + `radius` through the design map.
    pub fn fpf_params(&self) -> Result<FpfParams, String> {
        let f = &self.fpf;
        match (f.s1, f.s2, f.varsigma, f.radius) {
            (Some(s1), Some(s2), None, None) => Ok(FpfParams {
                kv: f.kv,
                s1,
                s2,
                gain: f.gain,
            }),
            (None, None, Some(vs), Some(r)) => {
                let (s1, s2) = crate::design_map::spreads_for_radius(f.kv, vs, r)
                    .map_err(|e| e.to_string())?;
                Ok(FpfParams {
                    kv: f.kv,
                    s1,
                    s2,
                    gain: f.gain,
                })
            }
            _ => Err("give either `s1` and `s2`, or `varsigma` and `radius`".into()),
        }
    }

    /// Every problem with the scenario, each with its field path.
    pub fn validate(&self) -> Result<(), Issues> {
        self.check().map(|_| ())
    }

    /// [`Scenario::validate`], returning what it built on the way.
    fn check(&self) -> Result<Checked, Issues> {
        let (mut issues, fpf) = self.parameter_issues();
        // Start positions against each other, obstacles and the FPF's reach
        // (without the reach if the FPF is invalid): whenever the robots
        // and obstacles themselves are valid, so one pass reports them too.
        let starts_checkable = !issues
            .iter()
            .any(|i| i.path.starts_with("robots") || i.path.starts_with("obstacles"));
        let mut starts = Vec::new();
        if starts_checkable {
            match self.start_positions() {
                Err(e) => issues.push(e),
                Ok(s) => {
                    self.check_starts(&s, fpf, &mut issues);
                    starts = s;
                }
            }
        }
        if !issues.is_empty() {
            return Err(Issues(issues));
        }
        let model = self.compile_model()?;
        let route = self.plan_route(&model).map_err(|e| Issues(vec![e]))?;
        Ok(Checked {
            model,
            route,
            starts,
        })
    }

    /// Every problem [`Scenario::validate`] finds except those of the start
    /// positions (their overlaps, clearances and reach): the parameters,
    /// obstacles and stop rules, in time linear in the obstacles and the
    /// explicit start list. What a robot process checks of the scenario its
    /// coordinator announced ([`Scenario::compile_model`]).
    pub fn validate_parameters(&self) -> Result<(), Issues> {
        let (issues, _) = self.parameter_issues();
        if issues.is_empty() {
            Ok(())
        } else {
            Err(Issues(issues))
        }
    }

    fn parameter_issues(&self) -> (Vec<Issue>, Option<FpfParams>) {
        let mut issues = Vec::new();
        if self.name.trim().is_empty() {
            issues.push(Issue::new("name", "must not be empty"));
        }
        if let Some(c) = self.name.chars().find(|c| c.is_control()) {
            issues.push(Issue::new(
                "name",
                format!(
                    "must not contain control characters, found {:?}; use printable text",
                    c
                ),
            ));
        }
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 0.1) {
            issues.push(Issue::new(
                "dt",
                format!("must be a finite time step in (0, 0.1] s, got {}", self.dt),
            ));
        }
        if self.max_ticks == 0 || self.max_ticks > 100_000_000 {
            issues.push(Issue::new(
                "max_ticks",
                format!("must be in 1..=100000000, got {}", self.max_ticks),
            ));
        }
        // Field.
        let fpf = match self.fpf_params() {
            Ok(p) => match self.spread_issue(&p) {
                Some(i) => {
                    issues.push(i);
                    None
                }
                None => match p.validate() {
                    Ok(()) => Some(p),
                    Err(e) => {
                        issues.push(Issue::new(e.path(), e.to_string()));
                        None
                    }
                },
            },
            Err(e) => {
                issues.push(Issue::new("fpf", e));
                None
            }
        };
        // fpf.gain is checked with the other field parameters (> 0).
        self.repulsion
            .robot
            .validate("repulsion.robot", &mut issues);
        self.repulsion
            .obstacle
            .validate("repulsion.obstacle", &mut issues);
        check_positive("dynamics.damping", self.dynamics.damping, &mut issues);
        if let Some(v) = self.dynamics.max_speed {
            check_positive("dynamics.max_speed", v, &mut issues);
        }
        // Obstacles.
        for (k, o) in self.obstacles.iter().enumerate() {
            o.validate(&format!("obstacles[{k}]"), &mut issues);
        }
        self.gap_issues(&mut issues);
        let obstacles_ok = !issues.iter().any(|i| i.path.starts_with("obstacles"));
        // Virtual agent.
        let va = &self.virtual_agent;
        check_point("virtual_agent.start", va.start, &mut issues);
        check_point("virtual_agent.goal", va.goal, &mut issues);
        check_positive("virtual_agent.lambda", va.lambda, &mut issues);
        check_non_negative("virtual_agent.damping", va.damping, &mut issues);
        check_positive("virtual_agent.max_speed", va.max_speed, &mut issues);
        va.obstacle_repulsion
            .validate("virtual_agent.obstacle_repulsion", &mut issues);
        if let Some(p) = &va.pacing {
            check_non_negative("virtual_agent.pacing.free_lag", p.free_lag, &mut issues);
            if !(p.stop_lag.is_finite() && p.stop_lag > p.free_lag) {
                issues.push(Issue::new(
                    "virtual_agent.pacing.stop_lag",
                    format!(
                        "must be a finite number > free_lag ({}), got {}",
                        p.free_lag, p.stop_lag
                    ),
                ));
            }
            if !(0.0..=1.0).contains(&p.min_factor) {
                issues.push(Issue::new(
                    "virtual_agent.pacing.min_factor",
                    format!("must be in [0, 1], got {}", p.min_factor),
                ));
            }
        }
        if obstacles_ok {
            for (what, p) in [
                ("virtual_agent.start", va.start),
                ("virtual_agent.goal", va.goal),
            ] {
                let q = Vector2::new(p[0], p[1]);
                if let Some(k) = self.obstacles.iter().position(|o| o.contains(q)) {
                    issues.push(Issue::new(
                        what,
                        format!("[{}, {}] is inside obstacles[{k}]; move it out", p[0], p[1]),
                    ));
                }
            }
        }
        self.route_issues(&mut issues);
        // Stop.
        check_positive("stop.goal_tolerance", self.stop.goal_tolerance, &mut issues);
        check_non_negative("stop.settle_speed", self.stop.settle_speed, &mut issues);
        check_non_negative(
            "stop.settle_deviation",
            self.stop.settle_deviation,
            &mut issues,
        );
        check_non_negative("stop.settle_side_cv", self.stop.settle_side_cv, &mut issues);
        // Robots.
        let r = &self.robots;
        if r.count == 0 || r.count > MAX_ROBOTS {
            issues.push(Issue::new(
                "robots.count",
                format!("must be in 1..={MAX_ROBOTS}, got {}", r.count),
            ));
        }
        check_positive("robots.radius", r.radius, &mut issues);
        match (&r.start, &r.random) {
            (Some(_), Some(_)) => issues.push(Issue::new(
                "robots",
                "give either `start` or `random`, not both",
            )),
            (None, None) => issues.push(Issue::new(
                "robots",
                "give start positions: `start = [[x, y], ...]` or a `[robots.random]` table",
            )),
            (Some(start), None) => {
                if start.len() != r.count {
                    issues.push(Issue::new(
                        "robots.start",
                        format!(
                            "has {} positions but robots.count is {}",
                            start.len(),
                            r.count
                        ),
                    ));
                }
                for (k, p) in start.iter().enumerate() {
                    check_point(&format!("robots.start[{k}]"), *p, &mut issues);
                }
            }
            (None, Some(rs)) => {
                check_point("robots.random.min", rs.min, &mut issues);
                check_point("robots.random.max", rs.max, &mut issues);
                if !(rs.min[0] < rs.max[0] && rs.min[1] < rs.max[1]) {
                    issues.push(Issue::new(
                        "robots.random",
                        "min must be below and left of max",
                    ));
                }
                if let Some(s) = rs.min_separation {
                    check_non_negative("robots.random.min_separation", s, &mut issues);
                }
            }
        }
        self.physics_issues(fpf.as_ref(), &mut issues);
        (issues, fpf)
    }

    /// Spreads too large to square (`s1^2` and `kv s2^2` are what
    /// [`FpfParams::validate`] compares): named as the field the user
    /// wrote, `fpf.radius` for the radius form, where a tiny radius makes
    /// the spreads huge.
    fn spread_issue(&self, p: &FpfParams) -> Option<Issue> {
        // False for NaN: FpfParams::validate names a NaN as not finite.
        let over = |x: f64| x.abs() > FORCE_BOUND;
        if !(over(p.s1) || over(p.s2)) {
            return None;
        }
        if let (Some(r), Some(vs)) = (self.fpf.radius, self.fpf.varsigma) {
            // s2 = varsigma * Rs / radius: the smallest radius whose s2 is
            // within the bound.
            let rs = crate::design_map::scaled_radius(self.fpf.kv, vs).unwrap_or(f64::NAN);
            return Some(Issue::new(
                "fpf.radius",
                format!(
                    "{r} m is too small: the spreads it needs (s1 = {:.3e}, s2 = {:.3e} 1/m) overflow when squared; give a radius of at least {:.3e} m",
                    p.s1,
                    p.s2,
                    vs * rs / FORCE_BOUND
                ),
            ));
        }
        let (name, v) = if over(p.s2) {
            ("fpf.s2", p.s2)
        } else {
            ("fpf.s1", p.s1)
        };
        if !v.is_finite() {
            return None;
        }
        Some(Issue::new(
            name,
            format!("{v} 1/m is too large: spreads above 2^500 ({FORCE_BOUND:.3e}) overflow when squared; lower it"),
        ))
    }

    /// What makes no physical sense though every number is valid on its
    /// own (docs/scenarios.md, "Physical bounds"): a cut-off shorter than
    /// the contact distance, a damping the Euler step amplifies, and
    /// coordinates or worst-case forces whose squares overflow. The
    /// comparisons are false for NaN, so a number already refused as not
    /// finite is not reported twice.
    fn physics_issues(&self, fpf: Option<&FpfParams>, issues: &mut Vec<Issue>) {
        let radius = self.robots.radius;
        // Cut-offs against the contact distances: a robot touches a wall
        // at `radius` from its centre and a peer at `2 radius`; a shorter
        // cut-off lets it collide without feeling the repulsion.
        for (path, rep, contact, what) in [
            (
                "repulsion.obstacle.cutoff",
                &self.repulsion.obstacle,
                radius,
                "a robot touches an obstacle at robots.radius",
            ),
            (
                "repulsion.robot.cutoff",
                &self.repulsion.robot,
                2.0 * radius,
                "two robots touch at 2 * robots.radius",
            ),
            (
                "virtual_agent.obstacle_repulsion.cutoff",
                &self.virtual_agent.obstacle_repulsion,
                radius,
                "the virtual agent keeps a robot's clearance, robots.radius,",
            ),
        ] {
            if let Some(c) = rep.cutoff {
                if c > 0.0 && c < contact {
                    issues.push(Issue::new(
                        path,
                        format!("{c} m is shorter than the contact distance: {what} = {contact} m, so the repulsion is ignored before a collision; give a cutoff >= {contact} m"),
                    ));
                }
            }
        }
        // Explicit Euler damps a velocity by (1 - c dt) each tick: from
        // c dt >= 2 on, it amplifies it instead, until it overflows.
        for (path, c) in [
            ("dynamics.damping", self.dynamics.damping),
            ("virtual_agent.damping", self.virtual_agent.damping),
        ] {
            if c * self.dt >= 2.0 && self.dt > 0.0 {
                issues.push(Issue::new(
                    path,
                    format!("{c} 1/s with dt = {} s gives c * dt = {} >= 2: each step multiplies the velocity by 1 - c * dt, so the damping amplifies it; keep c * dt < 2 (c < {} 1/s)", self.dt, c * self.dt, 2.0 / self.dt),
                ));
            }
        }
        // Coordinates: within +-2^498 m, every difference of two is within
        // 2^499 per axis and every distance within 2^500, whose square
        // leaves a factor 2^24 below f64's overflow at 2^1024.
        let mut points: Vec<(String, [f64; 2])> = vec![
            ("virtual_agent.start".into(), self.virtual_agent.start),
            ("virtual_agent.goal".into(), self.virtual_agent.goal),
        ];
        if let Some(start) = &self.robots.start {
            points.extend(
                start
                    .iter()
                    .enumerate()
                    .map(|(k, p)| (format!("robots.start[{k}]"), *p)),
            );
        }
        if let Some(rs) = &self.robots.random {
            points.push(("robots.random.min".into(), rs.min));
            points.push(("robots.random.max".into(), rs.max));
        }
        for (k, o) in self.obstacles.iter().enumerate() {
            if let Obstacle::Passage {
                from,
                to,
                thickness,
                gap,
                gap_offset,
            } = o
            {
                // Its blocks are computed from these numbers (and are
                // absent when the line's length overflows): bound them.
                points.push((format!("obstacles[{k}].from"), *from));
                points.push((format!("obstacles[{k}].to"), *to));
                for (name, x) in [
                    ("thickness", thickness),
                    ("gap", gap),
                    ("gap_offset", gap_offset),
                ] {
                    points.push((format!("obstacles[{k}].{name}"), [*x, 0.0]));
                }
            } else {
                let (lo, hi) = o.bounds();
                points.push((format!("obstacles[{k}]"), lo));
                points.push((format!("obstacles[{k}]"), hi));
            }
        }
        let coordinate_bound = FORCE_BOUND / 4.0;
        let mut far = 0;
        for (path, p) in &points {
            if p[0].abs() > coordinate_bound || p[1].abs() > coordinate_bound {
                far += 1;
                if far <= 10 && !issues.iter().any(|i| &i.path == path) {
                    issues.push(Issue::new(
                        path.clone(),
                        format!("[{}, {}] lies beyond +-2^498 m ({coordinate_bound:.3e} m) of the origin: distances this large overflow when squared; bring it closer", p[0], p[1]),
                    ));
                }
            }
        }
        if far > 0 {
            // The forces below are bounded with the scenario's extent.
            return;
        }
        let finite: Vec<[f64; 2]> = points
            .iter()
            .map(|(_, p)| *p)
            .filter(|p| p[0].is_finite() && p[1].is_finite())
            .collect();
        let (lo, hi) = finite.iter().fold(
            ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
            |(lo, hi), p| {
                (
                    [lo[0].min(p[0]), lo[1].min(p[1])],
                    [hi[0].max(p[0]), hi[1].max(p[1])],
                )
            },
        );
        let extent = libm::hypot(hi[0] - lo[0], hi[1] - lo[1]);
        // Worst-case forces, each within 2^500 N so its square (in every
        // norm) and the sum of a few stays finite.
        let sources = 2 * self.obstacles.len();
        let va = &self.virtual_agent;
        let goal_pull = va.lambda * extent;
        if goal_pull > FORCE_BOUND {
            issues.push(Issue::new(
                "virtual_agent.lambda",
                format!("{} is too large: across the scenario's extent of {extent:.3} m the goal pull reaches lambda * extent = {goal_pull:.3e} N, above 2^500 N ({FORCE_BOUND:.3e}), where the virtual agent's velocity overflows when squared; lower lambda", va.lambda),
            ));
        }
        let peers = self.robots.count.saturating_sub(1);
        for (path, rep, n, what) in [
            (
                "repulsion.robot",
                &self.repulsion.robot,
                peers,
                "peers (robots.count - 1)",
            ),
            (
                "repulsion.obstacle",
                &self.repulsion.obstacle,
                sources,
                "obstacle blocks",
            ),
            (
                "virtual_agent.obstacle_repulsion",
                &va.obstacle_repulsion,
                sources,
                "obstacle blocks",
            ),
        ] {
            let total = n as f64 * repulsion_peak(rep);
            if total > FORCE_BOUND {
                let field = if rep.k >= rep.s { "k" } else { "s" };
                issues.push(Issue::new(
                    format!("{path}.{field}"),
                    format!("is too large: with {n} {what} pushing at their peak of {:.3e} N each, the force reaches {total:.3e} N, above 2^500 N ({FORCE_BOUND:.3e}), where it overflows when squared; lower k or s", repulsion_peak(rep)),
                ));
            }
        }
        if let Some(p) = fpf {
            // |dU/dd| <= gain * 2 (s1 + kv s2) max tanh sech^2, and
            // max tanh(x) sech^2(x) = 2 / (3 sqrt 3).
            let peak = p.gain * 2.0 * (p.s1 + p.kv * p.s2) * (2.0 / (3.0 * 3f64.sqrt()));
            if peak > FORCE_BOUND {
                let field = if p.gain >= p.kv && p.gain >= p.s2 {
                    "fpf.gain"
                } else if self.fpf.radius.is_some() && p.s2 >= p.kv {
                    "fpf.radius"
                } else if p.kv >= p.s2 {
                    "fpf.kv"
                } else {
                    "fpf.s2"
                };
                issues.push(Issue::new(
                    field,
                    format!("is too large: the FPF's force peaks at gain * 2 (s1 + kv s2) * 0.385 = {peak:.3e} N, above 2^500 N ({FORCE_BOUND:.3e}), where it overflows when squared; lower gain, kv or s2 (or raise radius)"),
                ));
            }
        }
    }

    /// A passage whose gap no robot fits through (`2 robots.radius`);
    /// narrower than the formation can squeeze through is only a warning
    /// ([`crate::feasibility`]).
    fn gap_issues(&self, issues: &mut Vec<Issue>) {
        let width = 2.0 * self.robots.radius;
        for (k, o) in self.obstacles.iter().enumerate() {
            if let Obstacle::Passage { gap, .. } = o {
                if *gap < width {
                    issues.push(Issue::new(
                        format!("obstacles[{k}].gap"),
                        format!("{gap} m is narrower than one robot (2 * robots.radius = {width} m); widen the gap"),
                    ));
                }
            }
        }
    }

    fn route_issues(&self, issues: &mut Vec<Issue>) {
        let r = &self.route;
        if !(r.robot_margin.is_finite() && r.robot_margin >= 1.0) {
            issues.push(Issue::new(
                "route.robot_margin",
                format!(
                    "must be a finite multiple >= 1 of the robot radius, got {}",
                    r.robot_margin
                ),
            ));
        }
        if let Some(p) = r.squeeze_penalty {
            check_non_negative("route.squeeze_penalty", p, issues);
        }
        check_positive("route.stall_time", r.stall_time, issues);
        check_positive("route.stall_progress", r.stall_progress, issues);
        check_non_negative("route.stall_lag", r.stall_lag, issues);
        if r.max_nodes < 2 {
            issues.push(Issue::new(
                "route.max_nodes",
                format!("must be at least 2, got {}", r.max_nodes),
            ));
        }
    }

    fn check_starts(&self, starts: &[[f64; 2]], fpf: Option<FpfParams>, issues: &mut Vec<Issue>) {
        let radius = self.robots.radius;
        let field = if self.robots.start.is_some() {
            "robots.start"
        } else {
            "robots.random"
        };
        let pts: Vec<Vector2<f64>> = starts.iter().map(|p| Vector2::new(p[0], p[1])).collect();
        // Overlaps: sort by x and sweep so large counts stay fast.
        let mut order: Vec<usize> = (0..pts.len()).collect();
        order.sort_by(|&a, &b| pts[a].x.total_cmp(&pts[b].x));
        let mut overlaps = 0;
        for (oi, &a) in order.iter().enumerate() {
            for &b in &order[oi + 1..] {
                if pts[b].x - pts[a].x >= 2.0 * radius {
                    break;
                }
                if (pts[a] - pts[b]).norm() < 2.0 * radius {
                    overlaps += 1;
                    if overlaps <= 10 {
                        let (i, j) = (a.min(b), a.max(b));
                        issues.push(Issue::new(
                            format!("{field}[{j}]"),
                            format!("overlaps robot {i}: centres {:.4} m apart, less than 2 * robots.radius = {}", (pts[a] - pts[b]).norm(), 2.0 * radius),
                        ));
                    }
                }
            }
        }
        for (k, q) in pts.iter().enumerate() {
            let c = min_clearance(&self.obstacles, *q);
            if c < radius {
                let what = if c < 0.0 {
                    "is inside an obstacle".to_string()
                } else {
                    format!("is {c:.4} m from an obstacle, closer than robots.radius = {radius}")
                };
                issues.push(Issue::new(
                    format!("{field}[{k}]"),
                    format!("[{}, {}] {what}", starts[k][0], starts[k][1]),
                ));
            }
        }
        if let Some(fpf) = fpf {
            let reach = fpf.reach(REACH_FRACTION);
            let va = Vector2::new(self.virtual_agent.start[0], self.virtual_agent.start[1]);
            for (k, q) in pts.iter().enumerate() {
                let d = (q - va).norm();
                if d > reach {
                    issues.push(Issue::new(
                        format!("{field}[{k}]"),
                        format!(
                            "is {d:.3} m from virtual_agent.start, beyond the FPF's reach of {reach:.3} m (where its pull falls to {}% of its peak); move it closer",
                            REACH_FRACTION * 100.0
                        ),
                    ));
                }
            }
        }
    }

    /// The robots' start positions (explicit, or drawn from the seed).
    pub fn start_positions(&self) -> Result<Vec<[f64; 2]>, Issue> {
        if let Some(s) = &self.robots.start {
            return Ok(s.clone());
        }
        let Some(rs) = &self.robots.random else {
            return Err(Issue::new("robots", "no start positions"));
        };
        let sep = rs
            .min_separation
            .unwrap_or(4.0 * self.robots.radius)
            .max(2.0 * self.robots.radius);
        let fpf = self.fpf_params().ok();
        let reach = fpf
            .map(|p| p.reach(REACH_FRACTION))
            .unwrap_or(f64::INFINITY);
        let va = Vector2::new(self.virtual_agent.start[0], self.virtual_agent.start[1]);
        let mut rng = SplitMix64::new(rs.seed);
        let mut out: Vec<[f64; 2]> = Vec::with_capacity(self.robots.count);
        // The placed robots by grid cell (cells a hair wider than `sep`, so
        // every placed robot closer than `sep` is in the 3 x 3 cells around
        // a candidate): the same test as against every placed robot, in
        // O(1) per draw instead of O(N) (it made each robot process's
        // start-up O(N^2)).
        let cell = if sep > 0.0 { sep * (1.0 + 1e-6) } else { 1.0 };
        let key = |q: Vector2<f64>| ((q.x / cell).floor() as i64, (q.y / cell).floor() as i64);
        let mut grid: std::collections::HashMap<(i64, i64), Vec<usize>> =
            std::collections::HashMap::new();
        let budget = 2000 * self.robots.count.max(1);
        let mut tries = 0;
        while out.len() < self.robots.count {
            tries += 1;
            if tries > budget {
                return Err(Issue::new(
                    "robots.random",
                    format!(
                        "could not place {} robots {sep} m apart, clear of obstacles and within the FPF's reach, in the box after {budget} draws (placed {}); enlarge the box or lower min_separation",
                        self.robots.count,
                        out.len()
                    ),
                ));
            }
            let x = rs.min[0] + (rs.max[0] - rs.min[0]) * rng.next_f64();
            let y = rs.min[1] + (rs.max[1] - rs.min[1]) * rng.next_f64();
            let q = Vector2::new(x, y);
            if min_clearance(&self.obstacles, q) < self.robots.radius * 2.0
                || (q - va).norm() > reach
            {
                continue;
            }
            let (cx, cy) = key(q);
            let crowded = (cx - 1..=cx + 1).any(|gx| {
                (cy - 1..=cy + 1).any(|gy| {
                    grid.get(&(gx, gy)).is_some_and(|ids| {
                        ids.iter().any(|&i| {
                            let p = out[i];
                            (Vector2::new(p[0], p[1]) - q).norm() < sep
                        })
                    })
                })
            });
            if crowded {
                continue;
            }
            grid.entry((cx, cy)).or_default().push(out.len());
            out.push([x, y]);
        }
        Ok(out)
    }

    /// Compiles a *valid* scenario into its model and initial state
    /// (validating it first).
    pub fn compile(&self) -> Result<(Model, InitialState), Issues> {
        let Checked {
            model,
            route,
            starts,
        } = self.check()?;
        let init = InitialState {
            va: AgentState::at_rest(self.virtual_agent.start),
            robots: starts
                .iter()
                .map(|p| Some(AgentState::at_rest(*p)))
                .collect(),
            route,
        };
        Ok((model, init))
    }

    /// The model alone, checked with [`Scenario::validate_parameters`]: for
    /// a robot process, whose coordinator validated the whole scenario it
    /// announced. Skips the start positions and their checks, which are
    /// O(N) (each draw tested against every obstacle) in every one of N
    /// robot processes: O(N^2) for a whole start-up.
    pub fn compile_model(&self) -> Result<Model, Issues> {
        self.validate_parameters()?;
        let fpf = self
            .fpf_params()
            .map_err(|e| Issues(vec![Issue::new("fpf", e)]))?;
        let design_radius = crate::design_map::scaled_radius(fpf.kv, fpf.varsigma())
            .map_err(|e| Issues(vec![Issue::new("fpf", e.to_string())]))?
            / fpf.s1;
        let va = &self.virtual_agent;
        let obstacle_reach: Vec<[f64; 4]> = match self.repulsion.obstacle.cutoff {
            Some(c) => {
                let r = c * (1.0 + 1e-9);
                self.obstacles
                    .iter()
                    .map(|o| {
                        let (lo, hi) = o.bounds();
                        [lo[0] - r, lo[1] - r, hi[0] + r, hi[1] + r]
                    })
                    .collect()
            }
            None => Vec::new(),
        };
        let obstacle_grid = match self.repulsion.obstacle.cutoff {
            Some(c) => crate::dynamics::ObstacleGrid::new(&obstacle_reach, c),
            None => Default::default(),
        };
        let obstacle_boxes = self
            .obstacles
            .iter()
            .map(|o| {
                let (lo, hi) = o.bounds();
                [lo[0], lo[1], hi[0], hi[1]]
            })
            .collect();
        let guide_pull = (self.route.enabled && !self.obstacles.is_empty())
            .then(|| fpf.peak_pull(10.0 / fpf.s1).1);
        let mut model = Model {
            dt: self.dt,
            fpf,
            robot_repulsion: self.repulsion.robot,
            obstacle_repulsion: self.repulsion.obstacle,
            obstacles: self.obstacles.clone(),
            obstacle_reach,
            obstacle_grid,
            obstacle_boxes,
            damping: self.dynamics.damping,
            damping_mode: self.dynamics.damping_mode,
            robot_max_speed: self.dynamics.max_speed,
            va: VirtualAgentModel {
                goal: Vector2::new(va.goal[0], va.goal[1]),
                lambda: va.lambda,
                damping: va.damping,
                max_speed: va.max_speed,
                obstacle_repulsion: va.obstacle_repulsion,
                pacing: va.pacing.unwrap_or(Pacing {
                    enabled: false,
                    free_lag: 0.0,
                    stop_lag: 1.0,
                    min_factor: 1.0,
                }),
            },
            design_radius,
            robot_radius: self.robots.radius,
            safety_radius: (self.dynamics.safety == Safety::On)
                .then_some(self.robots.radius * (1.0 + 1e-9) + 1e-12),
            guide_pull,
            route: RouteSettings {
                enabled: false,
                params: RouteParams {
                    robot_clearance: 0.0,
                    formation_clearance: 0.0,
                    squeeze_penalty: 0.0,
                    max_nodes: 0,
                },
                pull_clearance: 0.0,
                stall_ticks: 0,
                stall_progress: 0.0,
                stall_lag: 0.0,
                max_replans: 0,
            },
            eq_cache: Default::default(),
        };
        model.route = self.route_settings(&model);
        Ok(model)
    }

    /// The `[route]` table compiled against the model: the clearances come
    /// from the robot radius and the formation's equilibrium radius.
    fn route_settings(&self, model: &Model) -> RouteSettings {
        let rs = &self.route;
        let ring = model.equilibrium_radius(self.robots.count);
        RouteSettings {
            enabled: rs.enabled,
            params: RouteParams {
                robot_clearance: self.robots.radius * rs.robot_margin,
                formation_clearance: (ring + self.robots.radius)
                    .max(self.robots.radius * rs.robot_margin),
                squeeze_penalty: rs.squeeze_penalty.unwrap_or(2.0 * ring),
                max_nodes: rs.max_nodes,
            },
            pull_clearance: pull_clearance(model),
            stall_ticks: (rs.stall_time / self.dt).ceil().min(u64::MAX as f64) as u64,
            stall_progress: rs.stall_progress,
            stall_lag: rs.stall_lag,
            max_replans: rs.max_replans,
        }
    }

    /// The virtual agent's route for a valid model (`None` with
    /// `route.enabled = false`), or why no route reaches the goal.
    pub fn plan_route(&self, model: &Model) -> Result<Option<Route>, Issue> {
        if !model.route.enabled {
            return Ok(None);
        }
        let va = &self.virtual_agent;
        let start = Vector2::new(va.start[0], va.start[1]);
        let goal = Vector2::new(va.goal[0], va.goal[1]);
        let r = &model.route;
        match crate::agent::plan_from(&model.obstacles, start, goal, r, &r.params) {
            Ok(r) => Ok(Some(r)),
            Err(e) => {
                let path = match &e {
                    RouteError::StartBlocked { .. } => "virtual_agent.start",
                    RouteError::TooComplex { .. } => "route.max_nodes",
                    _ => "virtual_agent.goal",
                };
                Err(Issue::new(path, e.to_string()))
            }
        }
    }
}

/// The smallest distance from a wall beyond which the obstacle repulsion
/// never pushes harder than the FPF's strongest pull (sampled over the
/// repulsion's working range): closer, a robot cannot be pulled in.
fn pull_clearance(model: &Model) -> f64 {
    let pull = model.fpf.peak_pull(10.0 / model.fpf.s1).1;
    let rep = &model.obstacle_repulsion;
    let span = 20.0 / rep.s;
    let n = 4000;
    (0..=n)
        .rev()
        .map(|k| span * k as f64 / n as f64)
        .find(|&d| rep.in_range(d) && rep.magnitude(d) > pull)
        .map_or(0.0, |d| d + span / n as f64)
}

/// The bound on worst-case force magnitudes (N), spreads (1/m) and
/// distances (m), 2^500 (about 3.3e150): its square, 2^1000, leaves a factor
/// 2^24 below f64's overflow at 2^1024 for the sums of squares in norms and
/// of forces over sources (docs/scenarios.md, "Physical bounds").
pub const FORCE_BOUND: f64 = 3.273_390_607_896_142e150;

/// The largest force magnitude of a repulsion over every distance:
/// `k s` at contact for the exponential, `2 k s` for the inverse square,
/// and `k s sqrt(2) e^(-1/2)` at `s d = 1 / sqrt 2` for the Gaussian.
fn repulsion_peak(r: &Repulsion) -> f64 {
    use crate::field::RepulsionForm;
    match r.form {
        RepulsionForm::Exponential => r.k * r.s,
        RepulsionForm::InverseSquare => 2.0 * r.k * r.s,
        RepulsionForm::Gaussian => r.k * r.s * std::f64::consts::SQRT_2 * libm::exp(-0.5),
    }
}

/// What a successful [`Scenario::check`] built: nothing is computed twice.
struct Checked {
    model: Model,
    route: Option<Route>,
    starts: Vec<[f64; 2]>,
}

/// The state at tick 0.
#[derive(Debug, Clone, PartialEq)]
pub struct InitialState {
    /// The virtual agent.
    pub va: AgentState,
    /// Robots by slot id (all members at tick 0).
    pub robots: Vec<Option<AgentState>>,
    /// The virtual agent's route (`None` with `route.enabled = false`).
    pub route: Option<Route>,
}
