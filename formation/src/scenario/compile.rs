//! A valid scenario compiled into the [`Model`] and the state at tick 0.

use super::{Safety, Scenario};
use crate::dynamics::{AgentState, Model, Pacing, VirtualAgentModel};
use crate::issue::{Issue, Issues};
use crate::route::{Route, RouteError, RouteParams, RouteSettings};
use crate::shape::{Adapt, ShapeKind, ShapeSettings};
use nalgebra::Vector2;

impl Scenario {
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

    /// The model alone, checked with [`Scenario::validate_parameters`].
    /// Skips the start positions and their checks, which are O(N) (each
    /// draw tested against every obstacle). A robot process, whose
    /// coordinator validated the whole scenario it announced, builds
    /// [`Scenario::compile_robot_model`].
    pub fn compile_model(&self) -> Result<Model, Issues> {
        let mut model = self.compile_step_model()?;
        let peak_pull = model
            .guide_pull()
            .unwrap_or_else(|| model.fpf.peak_pull(10.0 / model.fpf.s1).1);
        model.route = self.route_settings(&model, peak_pull);
        model.shape = self.shape_settings(&model);
        Ok(model)
    }

    /// The model a robot process steps with: [`Scenario::compile_model`]
    /// without the route planner's settings, which only the coordinator's
    /// virtual agent reads (`model.route` stays disabled, all zeros). Their
    /// equilibrium radius is O(N) to solve, so O(N^2) for a whole
    /// start-up; every value the robot's step reads has the same bits as
    /// in [`Scenario::compile_model`].
    pub fn compile_robot_model(&self) -> Result<Model, Issues> {
        self.compile_step_model()
    }

    /// The model with the route settings disabled; the guide's pull (also
    /// what the route's pull clearance is measured against) is sampled at
    /// most once, on first use, since the 4000-point scan is most of a
    /// model build.
    fn compile_step_model(&self) -> Result<Model, Issues> {
        self.validate_parameters()?;
        let fpf = self
            .fpf_params()
            .map_err(|e| Issues(vec![Issue::new("fpf", e.to_string())]))?;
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
        let guide =
            (self.route.enabled && !self.obstacles.is_empty()).then(std::sync::OnceLock::new);
        let model = Model {
            dt: self.dt,
            fpf,
            robot_repulsion: self.repulsion.robot,
            obstacle_repulsion: self.repulsion.obstacle,
            obstacles: self.obstacles.clone(),
            obstacle_reach,
            obstacle_grid,
            obstacle_boxes,
            scene: crate::route::Scene::new(&self.obstacles),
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
            guide,
            fpf_peak: std::sync::OnceLock::new(),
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
            shape: self.shape_settings_without_route(),
            eq_cache: Default::default(),
        };
        Ok(model)
    }

    /// The `[route]` table compiled against the model: the clearances come
    /// from the robot radius and the formation's equilibrium radius, the
    /// pull clearance from the FPF's `peak_pull`.
    fn route_settings(&self, model: &Model, peak_pull: f64) -> RouteSettings {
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
            pull_clearance: pull_clearance(model, peak_pull),
            stall_ticks: (rs.stall_time / self.dt).ceil().min(u64::MAX as f64) as u64,
            stall_progress: rs.stall_progress,
            stall_lag: rs.stall_lag,
            max_replans: rs.max_replans,
        }
    }

    /// The `[formation]` table compiled against the model and its route
    /// settings: the ring it scales is the formation's equilibrium ring,
    /// and it flattens where the route keeps less than the formation
    /// clearance.
    fn shape_settings(&self, model: &Model) -> ShapeSettings {
        let ring = model.equilibrium_radius(self.robots.count);
        let f = &self.formation;
        let along = ring * f.axes()[0].max(1.0);
        ShapeSettings {
            ring,
            formation_clearance: model.route.params.formation_clearance,
            pull_clearance: model.route.pull_clearance,
            // The formation's front, plus what the agent covers while an
            // axis changes all the way.
            look_ahead: along + self.robots.radius + self.virtual_agent.max_speed / f.morph_rate,
            settle_clearance: settle_clearance(model, self.stop.settle_deviation),
            ..self.shape_settings_without_route()
        }
    }

    /// The shape settings that need no route: the user's shape and rates;
    /// no adaptation.
    fn shape_settings_without_route(&self) -> ShapeSettings {
        let f = &self.formation;
        ShapeSettings {
            base: f.axes(),
            heading: f.heading.map(f64::to_radians),
            turn_per_tick: f.turn_rate.to_radians() * self.dt,
            morph_per_tick: f.morph_rate * self.dt,
            adapt: f.adapt == Adapt::Width && self.route.enabled,
            ring: 0.0,
            robot_radius: self.robots.radius,
            formation_clearance: 0.0,
            pull_clearance: 0.0,
            look_ahead: 0.0,
            squeezes_short_gaps: self.robots.count <= f.squeeze_robots,
            name: match f.shape {
                ShapeKind::Ring => "ring",
                ShapeKind::Ellipse => "ellipse",
            },
            settle_clearance: 0.0,
            spacing: f.spacing_for(self.robots.radius),
            robots: self.robots.count,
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
/// never pushes harder than the FPF's strongest pull: closer, a robot
/// cannot be pulled in. `pull` is that strongest pull,
/// `model.fpf.peak_pull(10.0 / s1).1`.
fn pull_clearance(model: &Model, pull: f64) -> f64 {
    push_below(model, pull)
}

/// How far from a wall a robot's place must be for it to settle there:
/// where the wall's push falls below the FPF's pull back to the ring at
/// half the settle deviation (its slope at the design radius times that
/// distance).
fn settle_clearance(model: &Model, settle_deviation: f64) -> f64 {
    let (r, h) = (model.design_radius, 1e-4 * model.design_radius);
    let slope = (model.fpf.radial_force(r - h) - model.fpf.radial_force(r + h)) / (2.0 * h);
    push_below(model, slope * 0.5 * settle_deviation)
}

/// The smallest distance from a wall beyond which its repulsion never
/// pushes harder than `force`, sampled over the repulsion's working range
/// (0 when it never does).
fn push_below(model: &Model, force: f64) -> f64 {
    let rep = &model.obstacle_repulsion;
    let span = 20.0 / rep.s;
    let n = 4000;
    (0..=n)
        .rev()
        .map(|k| span * k as f64 / n as f64)
        .find(|&d| rep.in_range(d) && rep.magnitude(d) > force)
        .map_or(0.0, |d| d + span / n as f64)
}

/// What a successful [`Scenario::check`] built: nothing is computed twice.
pub(super) struct Checked {
    pub(super) model: Model,
    pub(super) route: Option<Route>,
    pub(super) starts: Vec<[f64; 2]>,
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
