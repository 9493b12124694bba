//! [`Scenario::validate`]: every problem with a scenario, each with its
//! field path, so a user fixes a file in one pass.

use super::compile::Checked;
use super::{Scenario, MAX_ROBOTS};
use crate::field::{FpfParams, Repulsion};
use crate::issue::{check_non_negative, check_point, check_positive, Issue, Issues};
use crate::obstacle::{min_clearance, Obstacle};
use nalgebra::Vector2;

/// The fraction of its peak pull at which the FPF no longer holds a robot:
/// a robot starting beyond [`FpfParams::reach`] of this fraction is an error.
pub const REACH_FRACTION: f64 = 0.05;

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
impl Scenario {
    /// Every problem with the scenario, each with its field path.
    pub fn validate(&self) -> Result<(), Issues> {
        self.check().map(|_| ())
    }

    /// [`Scenario::validate`], returning what it built on the way.
    pub(super) fn check(&self) -> Result<Checked, Issues> {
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
        if let Some(issue) = self.goal_fit_issue(&model, route.as_ref()) {
            return Err(Issues(vec![issue]));
        }
        Ok(Checked {
            model,
            route,
            starts,
        })
    }

    /// With the shape adapting and a run that stops once settled: the goal
    /// where the formation fits in no shape (turned, flattened or shrunk),
    /// so that it could never settle there, named with the obstacle
    /// nearest to it.
    fn goal_fit_issue(
        &self,
        model: &crate::dynamics::Model,
        route: Option<&crate::route::Route>,
    ) -> Option<Issue> {
        if !model.shape.adapt || !self.stop.when_settled || model.obstacles.is_empty() {
            return None;
        }
        let goal = model.va.goal;
        let arrival = route
            .and_then(|r| match r.waypoints.as_slice() {
                [.., a, b] => Some(libm::atan2(b.y - a.y, b.x - a.x)),
                _ => None,
            })
            .unwrap_or(0.0);
        let clearance = |q| crate::obstacle::min_clearance(&model.obstacles, q);
        let no = model.shape.fit_at_goal(goal, arrival, clearance).err()?;
        let (k, c) = model
            .obstacles
            .iter()
            .map(|o| o.nearest(goal).clearance())
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        Some(Issue::new(
            "virtual_agent.goal",
            format!(
                "the formation fits at the goal in no shape: obstacles[{k}] is {c:.3} m from it, and every shape tried (the user's, turned, flattened, shrunk to 0.3) puts a robot's place within {:.3} m of an obstacle (the best {:.3} m), where the wall's push keeps it from settling; move the goal away from obstacles[{k}], or set formation.adapt = \"off\" to keep the shape and not settle",
                no.needed, no.clearance
            ),
        ))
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
        self.basic_issues(&mut issues);
        let fpf = self.fpf_issues(&mut issues);
        self.dynamics_issues(&mut issues);
        let obstacles_ok = self.obstacle_issues(&mut issues);
        self.virtual_agent_issues(obstacles_ok, &mut issues);
        self.route_issues(&mut issues);
        self.formation.validate(&mut issues);
        self.stop_issues(&mut issues);
        self.robots_issues(&mut issues);
        self.physics_issues(fpf.as_ref(), &mut issues);
        (issues, fpf)
    }

    /// The name, the time step and the tick budget.
    fn basic_issues(&self, issues: &mut Vec<Issue>) {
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
    }

    /// The field's parameters, resolved through the design map when given
    /// as a radius; `None` when they are invalid.
    fn fpf_issues(&self, issues: &mut Vec<Issue>) -> Option<FpfParams> {
        match self.fpf_params() {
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
                issues.push(Issue::new("fpf", e.to_string()));
                None
            }
        }
    }

    /// The repulsions and the robots' dynamics; `fpf.gain` is checked with
    /// the other field parameters (> 0).
    fn dynamics_issues(&self, issues: &mut Vec<Issue>) {
        self.repulsion.robot.validate("repulsion.robot", issues);
        self.repulsion
            .obstacle
            .validate("repulsion.obstacle", issues);
        check_positive("dynamics.damping", self.dynamics.damping, issues);
        if let Some(v) = self.dynamics.max_speed {
            check_positive("dynamics.max_speed", v, issues);
        }
    }

    /// Each obstacle and the passages' gaps; whether the obstacles are valid.
    fn obstacle_issues(&self, issues: &mut Vec<Issue>) -> bool {
        for (k, o) in self.obstacles.iter().enumerate() {
            o.validate(&format!("obstacles[{k}]"), issues);
        }
        self.gap_issues(issues);
        !issues.iter().any(|i| i.path.starts_with("obstacles"))
    }

    /// The virtual agent's parameters, and its start and goal against the
    /// obstacles when those are valid.
    fn virtual_agent_issues(&self, obstacles_ok: bool, issues: &mut Vec<Issue>) {
        let va = &self.virtual_agent;
        check_point("virtual_agent.start", va.start, issues);
        check_point("virtual_agent.goal", va.goal, issues);
        check_positive("virtual_agent.lambda", va.lambda, issues);
        check_non_negative("virtual_agent.damping", va.damping, issues);
        check_positive("virtual_agent.max_speed", va.max_speed, issues);
        va.obstacle_repulsion
            .validate("virtual_agent.obstacle_repulsion", issues);
        if let Some(p) = &va.pacing {
            check_non_negative("virtual_agent.pacing.free_lag", p.free_lag, issues);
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
    }

    /// The stop rules.
    fn stop_issues(&self, issues: &mut Vec<Issue>) {
        check_positive("stop.goal_tolerance", self.stop.goal_tolerance, issues);
        check_non_negative("stop.settle_speed", self.stop.settle_speed, issues);
        check_non_negative("stop.settle_deviation", self.stop.settle_deviation, issues);
        check_non_negative("stop.settle_side_cv", self.stop.settle_side_cv, issues);
    }

    /// The robot count, radius and start positions (their count and
    /// finiteness; overlaps and clearances come with the placement).
    fn robots_issues(&self, issues: &mut Vec<Issue>) {
        let r = &self.robots;
        if r.count == 0 || r.count > MAX_ROBOTS {
            issues.push(Issue::new(
                "robots.count",
                format!("must be in 1..={MAX_ROBOTS}, got {}", r.count),
            ));
        }
        check_positive("robots.radius", r.radius, issues);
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
                    check_point(&format!("robots.start[{k}]"), *p, issues);
                }
            }
            (None, Some(rs)) => {
                check_point("robots.random.min", rs.min, issues);
                check_point("robots.random.max", rs.max, issues);
                if !(rs.min[0] < rs.max[0] && rs.min[1] < rs.max[1]) {
                    issues.push(Issue::new(
                        "robots.random",
                        "min must be below and left of max",
                    ));
                }
                if let Some(s) = rs.min_separation {
                    check_non_negative("robots.random.min_separation", s, issues);
                }
            }
        }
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
        self.cutoff_issues(issues);
        self.damping_issues(issues);
        // The forces are bounded with the scenario's extent, which needs
        // every coordinate in bounds.
        let Some(extent) = self.extent_issues(issues) else {
            return;
        };
        self.force_issues(extent, issues);
        if let Some(p) = fpf {
            self.fpf_force_issue(p, issues);
        }
    }

    /// Cut-offs shorter than the contact distance.
    fn cutoff_issues(&self, issues: &mut Vec<Issue>) {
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
    }

    /// Damping that the Euler step amplifies.
    fn damping_issues(&self, issues: &mut Vec<Issue>) {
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
    }

    /// Every coordinate the scenario gives, with its field path.
    fn coordinate_points(&self) -> Vec<(String, [f64; 2])> {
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
        points
    }

    /// Coordinates: within +-2^498 m, every difference of two is within
    /// 2^499 per axis and every distance within 2^500, whose square
    /// leaves a factor 2^24 below f64's overflow at 2^1024.
    /// Returns the scenario's extent when every coordinate is in bounds.
    fn extent_issues(&self, issues: &mut Vec<Issue>) -> Option<f64> {
        let points = self.coordinate_points();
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
            return None;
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
        Some(libm::hypot(hi[0] - lo[0], hi[1] - lo[1]))
    }

    /// Worst-case forces, each within 2^500 N so its square (in every
    /// norm) and the sum of a few stays finite.
    fn force_issues(&self, extent: f64, issues: &mut Vec<Issue>) {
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
    }

    /// The FPF's peak force, bounded as the others.
    fn fpf_force_issue(&self, p: &FpfParams, issues: &mut Vec<Issue>) {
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
}
