//! Robot and virtual-agent dynamics: one pure step function for each, used by
//! the reference simulator and by every robot process alike.
//!
//! Both are damped double integrators integrated with semi-implicit Euler
//! (`v' = v + dt a`, `q' = q + dt v'`). A step reads the states of tick `k`
//! only (a Jacobi update), through the [`Snapshot`] trait, so that a robot
//! process can read its peers in place from shared memory and still perform
//! exactly the floating-point operations of the single-process simulator, in
//! the same order.

use crate::field::{FpfParams, Repulsion};
pub(crate) use crate::grid::ObstacleGrid;
pub use crate::grid::{grid_cell, near_in_order, NeighbourGrid, SearchHint};
use crate::obstacle::Obstacle;
pub use crate::shape::ShapeFrame;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Position and velocity of a robot or of the virtual agent.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AgentState {
    /// Position (m).
    pub pos: Vector2<f64>,
    /// Velocity (m/s).
    pub vel: Vector2<f64>,
}

impl AgentState {
    /// A state at rest at `p`.
    pub fn at_rest(p: [f64; 2]) -> Self {
        AgentState {
            pos: Vector2::new(p[0], p[1]),
            vel: Vector2::zeros(),
        }
    }
}

/// Everything a step may read about tick `k`: the virtual agent and the
/// robots, by slot id (`None` for a vacant slot: a robot not in the run).
pub trait Snapshot {
    /// The virtual agent's state.
    fn virtual_agent(&self) -> AgentState;
    /// Number of robot slots (member or vacant).
    fn slots(&self) -> usize;
    /// The state of the robot in slot `id`, if it is a member.
    fn robot(&self, id: usize) -> Option<AgentState>;
    /// How many points of the virtual agent's trail this snapshot carries
    /// (the route points it has passed, oldest first; see
    /// [`crate::agent`]). None by default.
    fn trail_len(&self) -> usize {
        0
    }
    /// Trail point `k < trail_len()`.
    fn trail_point(&self, _k: usize) -> Vector2<f64> {
        Vector2::zeros()
    }
    /// Whether the robot in slot `id` is told to follow the trail even
    /// while it sees the agent: it has made no progress towards its place
    /// ([`crate::agent::AgentPlanner::following`]). No by default.
    fn follows_trail(&self, _id: usize) -> bool {
        false
    }
    /// The formation's shape in force ([`crate::shape`]); the paper's ring
    /// by default.
    fn shape(&self) -> ShapeFrame {
        ShapeFrame::RING
    }
}

/// A snapshot with the shape in force set (what the planner and the
/// metrics read when they measure the formation against its shape).
#[derive(Debug, Clone, Copy)]
pub struct Shaped<'a, S: ?Sized> {
    /// The snapshot.
    pub snap: &'a S,
    /// The shape in force.
    pub shape: ShapeFrame,
}

impl<S: Snapshot + ?Sized> Snapshot for Shaped<'_, S> {
    fn virtual_agent(&self) -> AgentState {
        self.snap.virtual_agent()
    }
    fn slots(&self) -> usize {
        self.snap.slots()
    }
    fn robot(&self, id: usize) -> Option<AgentState> {
        self.snap.robot(id)
    }
    fn trail_len(&self) -> usize {
        self.snap.trail_len()
    }
    fn trail_point(&self, k: usize) -> Vector2<f64> {
        self.snap.trail_point(k)
    }
    fn follows_trail(&self, id: usize) -> bool {
        self.snap.follows_trail(id)
    }
    fn shape(&self) -> ShapeFrame {
        self.shape
    }
}

/// A snapshot with the virtual agent's trail added (the reference
/// simulator's and the coordinator's view of what robots receive).
#[derive(Debug, Clone, Copy)]
pub struct Trailed<'a, S: ?Sized> {
    /// The snapshot.
    pub snap: &'a S,
    /// The trail, oldest first.
    pub trail: &'a [Vector2<f64>],
    /// Per slot: told to follow the trail (empty: nobody).
    pub follow: &'a [bool],
    /// The shape in force.
    pub shape: ShapeFrame,
}

impl<S: Snapshot + ?Sized> Snapshot for Trailed<'_, S> {
    fn virtual_agent(&self) -> AgentState {
        self.snap.virtual_agent()
    }
    fn slots(&self) -> usize {
        self.snap.slots()
    }
    fn robot(&self, id: usize) -> Option<AgentState> {
        self.snap.robot(id)
    }
    fn trail_len(&self) -> usize {
        self.trail.len()
    }
    fn trail_point(&self, k: usize) -> Vector2<f64> {
        self.trail.get(k).copied().unwrap_or_default()
    }
    fn follows_trail(&self, id: usize) -> bool {
        self.follow.get(id).copied().unwrap_or(false)
    }
    fn shape(&self) -> ShapeFrame {
        self.shape
    }
}

/// What a robot's step did beyond the plain dynamics (bits of
/// [`Step::flags`], also carried in a robot's report).
pub mod step_flags {
    /// The safety filter changed the velocity.
    pub const SAFETY_ACTED: u32 = 1;
    /// The safety filter's constraints contradicted each other (the robot
    /// was already too close); the velocity violates the least.
    pub const SAFETY_INFEASIBLE: u32 = 2;
    /// The robot could not see the virtual agent and followed its trail.
    pub const GUIDED: u32 = 4;
}

/// A robot's next state and what its step did ([`step_flags`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Step {
    /// The state at tick `k + 1`.
    pub state: AgentState,
    /// [`step_flags`] bits.
    pub flags: u32,
}

/// A snapshot held in ordinary memory (the reference simulator's).
#[derive(Debug, Clone, Copy)]
pub struct SliceSnapshot<'a> {
    /// The virtual agent.
    pub va: AgentState,
    /// Robots by slot.
    pub robots: &'a [Option<AgentState>],
}

impl Snapshot for SliceSnapshot<'_> {
    fn virtual_agent(&self) -> AgentState {
        self.va
    }
    fn slots(&self) -> usize {
        self.robots.len()
    }
    fn robot(&self, id: usize) -> Option<AgentState> {
        self.robots.get(id).copied().flatten()
    }
}

/// What the robots' velocity damping is relative to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DampingMode {
    /// `-c (v_i - v_v)`: damping relative to the virtual agent's velocity, so
    /// a formation in free space translates rigidly (the default).
    #[default]
    Relative,
    /// `-c v_i`: the paper's plain damping; robots trail a moving virtual agent.
    Absolute,
}

/// How the virtual agent's speed bound shrinks while the formation is deformed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pacing {
    /// Turn pacing on or off.
    #[serde(default = "yes")]
    pub enabled: bool,
    /// Lag (m, see [`Model::formation_lag`]) up to which the virtual agent
    /// moves at full speed.
    pub free_lag: f64,
    /// Lag (m) at and beyond which it moves at `min_factor` of its speed.
    pub stop_lag: f64,
    /// The smallest speed factor, in `[0, 1]`.
    #[serde(default)]
    pub min_factor: f64,
}

fn yes() -> bool {
    true
}

impl Pacing {
    /// The speed factor in `[min_factor, 1]` for a formation deviation.
    pub fn factor(&self, deviation: f64) -> f64 {
        if !self.enabled || deviation <= self.free_lag {
            return 1.0;
        }
        if deviation >= self.stop_lag {
            return self.min_factor;
        }
        let t = (self.stop_lag - deviation) / (self.stop_lag - self.free_lag);
        self.min_factor + (1.0 - self.min_factor) * t
    }
}

/// The virtual agent's planner parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualAgentModel {
    /// Goal position.
    pub goal: Vector2<f64>,
    /// Goal attraction gain `lambda`.
    pub lambda: f64,
    /// Velocity damping.
    pub damping: f64,
    /// Speed bound (m/s) at full pace.
    pub max_speed: f64,
    /// Obstacle repulsion acting on the virtual agent.
    pub obstacle_repulsion: Repulsion,
    /// Pacing from the formation's deviation.
    pub pacing: Pacing,
}

/// Everything the step functions need: compiled from a scenario, immutable
/// during a run.
#[derive(Debug)]
pub struct Model {
    /// Time step (s).
    pub dt: f64,
    /// The formation potential field.
    pub fpf: FpfParams,
    /// Robot-robot repulsion.
    pub robot_repulsion: Repulsion,
    /// Robot-obstacle repulsion.
    pub obstacle_repulsion: Repulsion,
    /// The obstacles (as compiled: [`Model::robot_forces`] relies on their
    /// bounding boxes, computed once).
    pub obstacles: Vec<Obstacle>,
    /// Each obstacle's bounding box grown by the obstacle cut-off (plus
    /// 1e-9 of it, so rounding can never skip an obstacle within range):
    /// a robot outside it feels exactly zero from that obstacle.
    pub(crate) obstacle_reach: Vec<[f64; 4]>,
    /// The obstacles whose reach box meets each cell of a grid, so a robot
    /// checks a few boxes instead of all (empty without a cut-off).
    pub(crate) obstacle_grid: ObstacleGrid,
    /// Each obstacle's bounding box `[x0, y0, x1, y1]`.
    pub(crate) obstacle_boxes: Vec<[f64; 4]>,
    /// The obstacles prepared for [`Model::visible`].
    pub(crate) scene: crate::route::Scene,
    /// Robot velocity damping `c`.
    pub damping: f64,
    /// What the damping is relative to.
    pub damping_mode: DampingMode,
    /// Optional robot speed bound (m/s).
    pub robot_max_speed: Option<f64>,
    /// The virtual agent's planner.
    pub va: VirtualAgentModel,
    /// The design radius `R` of the ring of minima (m).
    pub design_radius: f64,
    /// The robots' body radius (m).
    pub robot_radius: f64,
    /// The clearance the safety filter keeps (the robot radius and a hair
    /// for rounding), or `None` with `dynamics.safety = "off"`.
    pub safety_radius: Option<f64>,
    /// The pull (N) towards the virtual agent's trail on a robot that
    /// cannot see the agent ([`Model::guide_pull`]), or `None` without a
    /// route or obstacles. Sampled from the FPF on first use: a robot
    /// process that never follows the trail never pays the 4000-point scan,
    /// most of its model build.
    pub(crate) guide: Option<std::sync::OnceLock<f64>>,
    /// Where the FPF's pull peaks ([`FpfParams::peak_distance`]), found on
    /// the first step with a shape other than the ring.
    pub(crate) fpf_peak: std::sync::OnceLock<f64>,
    /// The route planner's settings.
    pub route: crate::route::RouteSettings,
    /// The shape planner's settings (only the virtual agent's planner
    /// reads them; a robot reads the shape in force from its snapshot).
    pub shape: crate::shape::ShapeSettings,
    /// Memo of [`Model::equilibrium_radius`] by member count.
    pub(crate) eq_cache: std::sync::Mutex<std::collections::BTreeMap<usize, f64>>,
}

/// The forces on robot `i` split by source (for plots and analysis).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotForces {
    /// From the formation potential field.
    pub fpf: Vector2<f64>,
    /// From the other robots.
    pub robots: Vector2<f64>,
    /// From the obstacles.
    pub obstacles: Vector2<f64>,
}

impl RobotForces {
    /// The total force.
    pub fn total(&self) -> Vector2<f64> {
        self.fpf + self.robots + self.obstacles
    }
}

impl Model {
    /// The forces on the robot in slot `i` at tick `k`; `None` if `i` is not a member.
    ///
    /// With a robot-robot cut-off `c`, peers whose coordinates differ from
    /// this robot's by more than `c` are skipped before any distance is
    /// computed (exact: such a peer is out of range); see
    /// [`Model::robot_forces_among`] for the guarantee that makes this and
    /// the reference simulator's grid give bit-identical sums.
    pub fn robot_forces<S: Snapshot + ?Sized>(&self, snap: &S, i: usize) -> Option<RobotForces> {
        match self.robot_repulsion.cutoff {
            None => self.robot_forces_among(snap, i, 0..snap.slots()),
            Some(c) => {
                let q = snap.robot(i)?.pos;
                let near = (0..snap.slots()).filter(|&j| {
                    snap.robot(j).is_some_and(|o| {
                        let d = o.pos - q;
                        d.x.abs() <= c && d.y.abs() <= c
                    })
                });
                self.robot_forces_among(snap, i, near)
            }
        }
    }

    /// The forces on the robot in slot `i`, summing the robot-robot
    /// repulsion over `peers` only, which must be in ascending slot order
    /// and include every member within the cut-off (slot `i` itself and
    /// vacant slots are skipped).
    ///
    /// The sum is bit-identical for every such `peers`: a peer beyond the
    /// cut-off contributes `+0.0`, and adding `+0.0` to a sum that starts at
    /// `+0.0` never changes it (in round-to-nearest such a sum is never
    /// `-0.0`). This is why a spatial grid ([`NeighbourGrid`]) and a full
    /// scan give the same trajectory, bit for bit.
    pub fn robot_forces_among<S: Snapshot + ?Sized>(
        &self,
        snap: &S,
        i: usize,
        peers: impl IntoIterator<Item = usize>,
    ) -> Option<RobotForces> {
        self.forces_with(snap, i, peers, &mut Contacts::none())
            .map(|(f, _)| f)
    }

    /// [`Model::robot_forces_among`], also saying whether the robot follows
    /// the trail, and noting into `contacts` the peers close enough for the
    /// safety filter (so it needs no second pass over the peers).
    fn forces_with<S: Snapshot + ?Sized>(
        &self,
        snap: &S,
        i: usize,
        peers: impl IntoIterator<Item = usize>,
        contacts: &mut Contacts,
    ) -> Option<(RobotForces, bool)> {
        let me = snap.robot(i)?;
        let va = snap.virtual_agent();
        let q = me.pos;
        let target = self.trail_target(snap, i, q, va.pos);
        let fpf = match target {
            Some(t) => self.guide_force(q, t),
            None => snap.shape().force(&self.fpf, q, va.pos, || {
                *self.fpf_peak.get_or_init(|| self.fpf.peak_distance())
            }),
        };
        let mut robots = Vector2::zeros();
        for j in peers {
            if j == i {
                continue;
            }
            if let Some(other) = snap.robot(j) {
                robots += self.robot_repulsion.force_from_point(q, other.pos);
                contacts.offer(q - other.pos);
            }
        }
        let mut obstacles = Vector2::zeros();
        if self.obstacle_reach.len() == self.obstacles.len() {
            // With a cut-off: obstacles out of reach add +0.0, a no-op
            // (see `robot_forces_among`), so skipping them is exact. The
            // grid lists, ascending, every obstacle whose reach box can
            // hold `q`: the same obstacles in the same order as a scan.
            for &k in self.obstacle_grid.candidates(q) {
                let (o, b) = (
                    &self.obstacles[k as usize],
                    &self.obstacle_reach[k as usize],
                );
                if q.x >= b[0] && q.y >= b[1] && q.x <= b[2] && q.y <= b[3] {
                    obstacles += o.force(&self.obstacle_repulsion, q);
                }
            }
        } else {
            for o in &self.obstacles {
                obstacles += o.force(&self.obstacle_repulsion, q);
            }
        }
        let forces = RobotForces {
            fpf,
            robots,
            obstacles,
        };
        Some((forces, target.is_some()))
    }

    /// Whether segment `a`-`b` keeps `clearance` from every obstacle
    /// ([`crate::route::visible`], over the scene prepared at compile time).
    pub fn visible(&self, a: Vector2<f64>, b: Vector2<f64>, clearance: f64) -> bool {
        self.scene.visible(a, b, clearance)
    }

    /// Where robot `i` at `q` heads instead of its place: `None` while it
    /// sees the virtual agent at `va` (the segment between them touches no
    /// obstacle) and is not told to follow the trail; when it sees it and
    /// is told to follow, the newest trail point it sees on its way to the
    /// agent (towards it), else the agent itself (the agent is on the
    /// route, so a robot held at a corridor's mouth is pulled along its
    /// middle, not into its corner, and never back to the route's start);
    /// else the newest trail point it sees (`None` if it
    /// sees none, and then the FPF pulls as usual). The trail's first point
    /// is the route's start; alone, it guides only a robot told to follow,
    /// so robots that are not spend no visibility test on it. Only the
    /// snapshot is read, so a robot process decides exactly as the
    /// reference does.
    pub fn trail_target<S: Snapshot + ?Sized>(
        &self,
        snap: &S,
        i: usize,
        q: Vector2<f64>,
        va: Vector2<f64>,
    ) -> Option<Vector2<f64>> {
        self.guide.as_ref()?;
        let n = snap.trail_len();
        let follows = snap.follows_trail(i);
        if n == 0 || (n == 1 && !follows) {
            return None;
        }
        if self.visible(q, va, 0.0) {
            if !follows {
                return None;
            }
            // The newest trail point it sees on its way to the agent, else
            // the agent itself.
            let on_the_way = (0..n)
                .rev()
                .map(|k| snap.trail_point(k))
                .find(|&t| (t - q).dot(&(va - q)) > 0.0 && self.visible(q, t, 0.0));
            return Some(on_the_way.unwrap_or(va));
        }
        (0..n)
            .rev()
            .map(|k| snap.trail_point(k))
            .find(|&t| self.visible(q, t, 0.0))
    }

    /// The guide's pull from `q` towards `target`: the FPF's strongest
    /// pull, so a guided robot moves as fast as the field could move it.
    fn guide_force(&self, q: Vector2<f64>, target: Vector2<f64>) -> Vector2<f64> {
        let d = target - q;
        let n = d.norm();
        match self.guide_pull() {
            Some(f) if n > 0.0 => d * (f / n),
            _ => Vector2::zeros(),
        }
    }

    /// The guide's pull (N): the FPF's strongest inward pull over its
    /// working range, or `None` without a route or obstacles.
    pub fn guide_pull(&self) -> Option<f64> {
        let peak = || self.fpf.peak_pull(10.0 / self.fpf.s1).1;
        self.guide.as_ref().map(|g| *g.get_or_init(peak))
    }

    /// The radius of the regular `n`-gon in equilibrium: where the FPF's
    /// inward pull balances the other robots' outward push. Slightly larger
    /// than the design radius because of the robot-robot repulsion.
    pub fn equilibrium_radius(&self, n: usize) -> f64 {
        if let Ok(cache) = self.eq_cache.lock() {
            if let Some(&r) = cache.get(&n) {
                return r;
            }
        }
        let r = self.solve_equilibrium_radius(n);
        if let Ok(mut cache) = self.eq_cache.lock() {
            cache.insert(n, r);
        }
        r
    }

    fn solve_equilibrium_radius(&self, n: usize) -> f64 {
        let r0 = self.design_radius;
        if n < 2 {
            return r0;
        }
        // sin(pi j / n) does not depend on r: computed once, not in each of
        // the ~100 evaluations below (each robot process solves this at
        // start-up; with the sines inside, N = 1024 cost 4 ms per robot,
        // 4 s of CPU per start-up, and grew as N^2). The same values in the
        // same order, so the same bits.
        let sines: Vec<f64> = (1..n)
            .map(|j| libm::sin(std::f64::consts::PI * j as f64 / n as f64))
            .collect();
        let net = |r: f64| {
            let mut f = self.fpf.radial_force(r);
            for &s in &sines {
                let d = 2.0 * r * s;
                if self.robot_repulsion.in_range(d) {
                    f += self.robot_repulsion.magnitude(d) * s;
                }
            }
            f
        };
        // net > 0 pushes outward; at r0 the FPF is zero so net >= 0 there.
        let (mut lo, mut hi) = (r0, r0);
        let mut steps = 0;
        while net(hi) > 0.0 && steps < 200 {
            lo = hi;
            hi *= 1.05;
            steps += 1;
        }
        if net(hi) > 0.0 {
            return hi;
        }
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if net(mid) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    /// How far the formation trails: the largest distance (m) by which a
    /// member is *outside* the equilibrium ring (0 when none is). Pacing uses
    /// this, not [`Model::formation_deviation`]: robots squeezed *inside*
    /// the ring by a passage are helped, not hindered, by the virtual agent
    /// moving on, while robots left behind need it to wait.
    pub fn formation_lag<S: Snapshot + ?Sized>(&self, snap: &S) -> f64 {
        self.ring_offsets(snap).fold(0.0, f64::max)
    }

    /// How deformed the formation is: the largest distance (m) of a member
    /// from the equilibrium ring of its member count. 0 with no members.
    pub fn formation_deviation<S: Snapshot + ?Sized>(&self, snap: &S) -> f64 {
        self.ring_offsets(snap).map(f64::abs).fold(0.0, f64::max)
    }

    /// Each member's signed distance from the equilibrium ring of the
    /// member count (positive outside).
    fn ring_offsets<'s, S: Snapshot + ?Sized>(
        &self,
        snap: &'s S,
    ) -> impl Iterator<Item = f64> + 's {
        let va = snap.virtual_agent().pos;
        let n = (0..snap.slots())
            .filter(|&j| snap.robot(j).is_some())
            .count();
        let r_eq = self.equilibrium_radius(n);
        let shape = snap.shape();
        (0..snap.slots())
            .filter_map(move |j| snap.robot(j))
            .map(move |s| shape.offset(s.pos - va, r_eq))
    }
}

/// The state at tick `k + 1` of the robot in slot `i`, from the snapshot of
/// tick `k` alone. `None` if `i` is not a member of the snapshot.
pub fn step_robot<S: Snapshot + ?Sized>(model: &Model, snap: &S, i: usize) -> Option<AgentState> {
    let q = snap.robot(i)?.pos;
    let step = match model.robot_repulsion.cutoff {
        None => step_robot_detailed(model, snap, i, 0..snap.slots()),
        // Peers beyond the cut-off box skipped before any distance, as
        // `Model::robot_forces` does: the same bits.
        Some(c) => step_robot_detailed(
            model,
            snap,
            i,
            (0..snap.slots()).filter(move |&j| {
                snap.robot(j).is_some_and(|o| {
                    let d = o.pos - q;
                    d.x.abs() <= c && d.y.abs() <= c
                })
            }),
        ),
    };
    step.map(|s| s.state)
}

/// [`step_robot`] with the robot-robot repulsion summed over `peers` only
/// (ascending, a superset of the members within the cut-off; see
/// [`Model::robot_forces_among`]). Bit-identical to [`step_robot`].
pub fn step_robot_among<S: Snapshot + ?Sized>(
    model: &Model,
    snap: &S,
    i: usize,
    peers: impl IntoIterator<Item = usize> + Clone,
) -> Option<AgentState> {
    step_robot_detailed(model, snap, i, peers).map(|s| s.state)
}

/// [`step_robot_among`] with what the step did ([`Step::flags`]): what the
/// reference simulator and the robot processes call.
pub fn step_robot_detailed<S: Snapshot + ?Sized>(
    model: &Model,
    snap: &S,
    i: usize,
    peers: impl IntoIterator<Item = usize> + Clone,
) -> Option<Step> {
    let me = snap.robot(i)?;
    let mut contacts = Contacts::for_robot(model, me.vel.norm());
    let (forces, guided) = model.forces_with(snap, i, peers.clone(), &mut contacts)?;
    let va = snap.virtual_agent();
    let damp = match model.damping_mode {
        DampingMode::Relative => (me.vel - va.vel) * model.damping,
        DampingMode::Absolute => me.vel * model.damping,
    };
    let acc = forces.total() - damp;
    let mut vel = me.vel + acc * model.dt;
    if let Some(vmax) = model.robot_max_speed {
        let speed = vel.norm();
        if speed > vmax {
            vel *= vmax / speed;
        }
    }
    let mut flags = if guided { step_flags::GUIDED } else { 0 };
    if let Some(r) = model.safety_radius {
        let mut cons = crate::safety::Constraints::new();
        let reach = vel.norm();
        model.obstacle_constraints(me.pos, r, reach, &mut cons);
        if contacts.complete(model, r, reach) {
            contacts.constrain(model, r, reach, &mut cons);
        } else {
            peer_constraints(model, snap, i, me.pos, r, reach, peers, &mut cons);
        }
        if !cons.is_empty() {
            let f = crate::safety::filter(vel, &cons, model.robot_max_speed);
            if f.acted {
                flags |= step_flags::SAFETY_ACTED;
            }
            if !f.feasible {
                flags |= step_flags::SAFETY_INFEASIBLE;
            }
            vel = f.v;
        }
    }
    Some(Step {
        state: AgentState {
            pos: me.pos + vel * model.dt,
            vel,
        },
        flags,
    })
}

/// The peers a robot's force pass found within one step's reach at the
/// speed bound, with their offsets `q - p`, in peer order: the safety
/// filter's peer constraints without a second pass over the peers.
struct Contacts {
    /// Half-width of the box kept (infinite: keep none, use a second pass).
    near: f64,
    len: usize,
    overflow: bool,
    found: [Vector2<f64>; CONTACTS],
}

/// At most this many close peers are kept; more (a crowd) fall back to a
/// second pass.
const CONTACTS: usize = 16;

impl Contacts {
    /// Keeps nothing (forces only).
    fn none() -> Contacts {
        Contacts {
            near: f64::NEG_INFINITY,
            len: 0,
            overflow: true,
            found: [Vector2::zeros(); CONTACTS],
        }
    }

    /// For one step of a robot moving at `speed` now: the box one step
    /// at the speed bound can reach (a hair wider: the speed cap can leave
    /// |v| an ulp above it), or without a bound one at four times this
    /// speed or 1 m/s; a step found faster than that makes a second pass
    /// ([`Contacts::complete`]). None without the filter.
    fn for_robot(model: &Model, speed: f64) -> Contacts {
        let Some(r) = model.safety_radius else {
            return Contacts::none();
        };
        let v = model.robot_max_speed.unwrap_or((4.0 * speed).max(1.0));
        Contacts {
            near: (2.0 * r + 2.0 * model.dt * v) * (1.0 + 1e-9),
            overflow: false,
            ..Contacts::none()
        }
    }

    #[inline]
    fn offer(&mut self, d: Vector2<f64>) {
        if d.x.abs() >= self.near || d.y.abs() >= self.near {
            return;
        }
        if self.len == CONTACTS {
            self.overflow = true;
            return;
        }
        self.found[self.len] = d;
        self.len += 1;
    }

    /// Whether the noted peers hold every one a step at speed `reach` can
    /// meet (see [`peer_constraints`]).
    fn complete(&self, model: &Model, r: f64, reach: f64) -> bool {
        !self.overflow && 2.0 * r + 2.0 * model.dt * reach <= self.near
    }

    /// The same constraints, in the same order, as [`peer_constraints`].
    fn constrain(&self, model: &Model, r: f64, reach: f64, cons: &mut crate::safety::Constraints) {
        constrain_offsets(
            model,
            r,
            reach,
            self.found[..self.len].iter().copied(),
            cons,
        );
    }
}

/// The peers' half-share constraints on robot `i` at `q` (clearance `2 r`
/// between centres); peers farther than one step at speed `reach` can
/// never bind and are skipped before any distance is computed.
#[allow(clippy::too_many_arguments)]
fn peer_constraints<S: Snapshot + ?Sized>(
    model: &Model,
    snap: &S,
    i: usize,
    q: Vector2<f64>,
    r: f64,
    reach: f64,
    peers: impl IntoIterator<Item = usize>,
    cons: &mut crate::safety::Constraints,
) {
    let offsets = peers
        .into_iter()
        .filter(|&j| j != i)
        .filter_map(|j| snap.robot(j).map(|o| q - o.pos));
    constrain_offsets(model, r, reach, offsets, cons);
}

/// The half-share constraint for each peer at offset `q - p` (in the
/// order given) that a step at speed `reach` can meet: the one rule both
/// [`peer_constraints`] and [`Contacts::constrain`] apply.
fn constrain_offsets(
    model: &Model,
    r: f64,
    reach: f64,
    offsets: impl Iterator<Item = Vector2<f64>>,
    cons: &mut crate::safety::Constraints,
) {
    let near = 2.0 * r + 2.0 * model.dt * reach;
    for d in offsets {
        if d.x.abs() >= near || d.y.abs() >= near {
            continue;
        }
        let dist = d.norm();
        if dist > 0.0 {
            cons.push(d / dist, dist - 2.0 * r, 0.5, model.dt, reach);
        }
    }
}

impl Model {
    /// The obstacles that may come within `near` of `q`: the obstacle
    /// grid's list when its cut-off covers `near`, else all of them.
    fn obstacles_near(&self, q: Vector2<f64>, near: f64) -> impl Iterator<Item = usize> + '_ {
        let listed = self.obstacle_reach.len() == self.obstacles.len()
            && self.obstacle_repulsion.cutoff.is_some_and(|c| c >= near);
        let (grid, all) = if listed {
            (self.obstacle_grid.candidates(q), 0..0)
        } else {
            (&[][..], 0..self.obstacles.len())
        };
        grid.iter().map(|&k| k as usize).chain(all)
    }

    /// The smallest signed clearance from `q` to any obstacle, as
    /// [`crate::obstacle::min_clearance`] gives it, whenever that is below
    /// `t`; otherwise some value of at least `t` (`INFINITY` if none).
    /// Obstacles whose box lies `t` or more away along an axis cannot be
    /// nearer than `t`, so they are skipped; the rest are measured exactly
    /// as the full scan does, so a result below `t` has the same bits (the
    /// margin covers the rounding of the box test).
    pub fn min_clearance_below(&self, q: Vector2<f64>, t: f64) -> f64 {
        let near = t + (t.abs() * 1e-9 + 1e-12);
        let (lo, hi) = ([q.x - near, q.y - near], [q.x + near, q.y + near]);
        let mut best = f64::INFINITY;
        for k in self.obstacles_near(q, near) {
            if let Some(b) = self.obstacle_boxes.get(k) {
                if near > 0.0 && (b[0] > hi[0] || b[1] > hi[1] || b[2] < lo[0] || b[3] < lo[1]) {
                    continue;
                }
            }
            best = best.min(self.obstacles[k].nearest(q).clearance());
        }
        best
    }

    /// Every obstacle piece near `q` as a constraint keeping clearance `r`
    /// (a polygon by its edges: each edge is convex, so the half-plane at
    /// its nearest point holds all of it, also for a concave polygon).
    pub(crate) fn obstacle_constraints(
        &self,
        q: Vector2<f64>,
        r: f64,
        reach: f64,
        cons: &mut crate::safety::Constraints,
    ) {
        let near = r + self.dt * reach;
        let mut piece = |p: Vector2<f64>| {
            let d = q - p;
            if d.x.abs() >= near || d.y.abs() >= near {
                return;
            }
            let dist = d.norm();
            if dist > 0.0 {
                cons.push(d / dist, dist - r, 1.0, self.dt, reach);
            }
        };
        let (lo, hi) = ([q.x - near, q.y - near], [q.x + near, q.y + near]);
        for k in self.obstacles_near(q, near) {
            let b = &self.obstacle_boxes[k];
            if b[0] > hi[0] || b[1] > hi[1] || b[2] < lo[0] || b[3] < lo[1] {
                continue;
            }
            match &self.obstacles[k] {
                Obstacle::Point { at } => piece(Vector2::new(at[0], at[1])),
                Obstacle::Segment { a, b } => piece(crate::obstacle::nearest_on_segment(
                    q,
                    Vector2::new(a[0], a[1]),
                    Vector2::new(b[0], b[1]),
                )),
                Obstacle::Polygon { vertices } => edge_pieces(q, vertices, &mut piece),
                o @ Obstacle::Passage { .. } => {
                    for block in o.blocks().unwrap_or_default() {
                        edge_pieces(q, &block, &mut piece);
                    }
                }
            }
        }
    }
}

/// Each edge of the polygon `vertices` as its nearest point to `q`.
fn edge_pieces(q: Vector2<f64>, vertices: &[[f64; 2]], piece: &mut impl FnMut(Vector2<f64>)) {
    for k in 0..vertices.len() {
        let (a, b) = (vertices[k], vertices[(k + 1) % vertices.len()]);
        piece(crate::obstacle::nearest_on_segment(
            q,
            Vector2::new(a[0], a[1]),
            Vector2::new(b[0], b[1]),
        ));
    }
}

/// The virtual agent's state at tick `k + 1`, from the snapshot of tick `k`:
/// goal attraction, obstacle repulsion and damping, with its speed bounded by
/// `max_speed` times the pacing factor of the formation's lag
/// ([`Model::formation_lag`]).
pub fn step_virtual_agent<S: Snapshot + ?Sized>(model: &Model, snap: &S) -> AgentState {
    let va = snap.virtual_agent();
    let attraction = crate::field::goal_force(model.va.lambda, va.pos, model.va.goal);
    step_virtual_agent_with(model, snap, attraction).0
}

/// [`step_virtual_agent`] with `attraction` in place of the goal term (the
/// route follower's pull towards its waypoint, [`crate::agent`]); the
/// repulsion, damping, pacing and safety filter are the same. Also says
/// whether the safety filter acted.
pub fn step_virtual_agent_with<S: Snapshot + ?Sized>(
    model: &Model,
    snap: &S,
    attraction: Vector2<f64>,
) -> (AgentState, bool) {
    let va = snap.virtual_agent();
    let p = &model.va;
    let mut force = attraction;
    for o in &model.obstacles {
        force += o.force(&p.obstacle_repulsion, va.pos);
    }
    let acc = force - va.vel * p.damping;
    let mut vel = va.vel + acc * model.dt;
    let bound = p.max_speed * p.pacing.factor(model.formation_lag(snap));
    let speed = vel.norm();
    if speed > bound {
        vel = if speed > 0.0 {
            vel * (bound / speed)
        } else {
            vel
        };
    }
    let mut acted = false;
    if let Some(r) = model.safety_radius {
        // The agent is never inside an obstacle: it keeps a robot's clearance.
        let mut cons = crate::safety::Constraints::new();
        model.obstacle_constraints(va.pos, r, vel.norm(), &mut cons);
        if !cons.is_empty() {
            let f = crate::safety::filter(vel, &cons, Some(bound));
            acted = f.acted;
            vel = f.v;
        }
    }
    let state = AgentState {
        pos: va.pos + vel * model.dt,
        vel,
    };
    (state, acted)
}

/// How a robot that lost its coordinator brings itself to a stop: it keeps
/// only its damping (no fields, no planner), `a = -c v`, integrated like
/// every step until its speed is below `1e-4` m/s (at most 10 000 steps).
/// Returns the state at rest and the time it took (s).
pub fn brake(model: &Model, mut state: AgentState) -> (AgentState, f64) {
    let mut t = 0.0;
    let mut steps = 0;
    while state.vel.norm() >= 1e-4 && steps < 10_000 {
        state.vel -= state.vel * (model.damping * model.dt);
        state.pos += state.vel * model.dt;
        t += model.dt;
        steps += 1;
    }
    state.vel = Vector2::zeros();
    (state, t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn crowd_model() -> Model {
        let text = r#"
name = "crowd"
dt = 0.01
max_ticks = 10
[robots]
count = 2
radius = 0.05
start = [[0.0, 0.0], [1.0, 0.0]]
[fpf]
kv = 2.0
s1 = 1.0
s2 = 2.4
[repulsion.robot]
k = 0.3
s = 2.5
[repulsion.obstacle]
k = 1.0
s = 8.0
[dynamics]
max_speed = 0.5
[virtual_agent]
start = [0.0, 0.0]
goal = [1.0, 0.0]
max_speed = 0.2
obstacle_repulsion = { k = 0.5, s = 4.0 }
"#;
        let s = crate::Scenario::from_toml(text).expect("parses");
        s.compile_model().expect("valid")
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        /// The peers noted during the force pass give the same constraints,
        /// in the same order, as a second pass over the peers: the filter's
        /// answer cannot depend on which path built them.
        #[test]
        fn contacts_give_the_second_pass_constraints(
            pts in prop::collection::vec((-0.3f64..0.3, -0.3f64..0.3), 2..24),
            speed in 0.0f64..0.5,
        ) {
            let m = crowd_model();
            let robots: Vec<Option<AgentState>> =
                pts.iter().map(|&(x, y)| Some(AgentState::at_rest([x, y]))).collect();
            let snap = SliceSnapshot { va: AgentState::at_rest([0.0, 0.0]), robots: &robots };
            let r = m.safety_radius.expect("on");
            for i in 0..robots.len() {
                let mut c = Contacts::for_robot(&m, 0.0);
                m.forces_with(&snap, i, 0..robots.len(), &mut c).expect("member");
                if !c.complete(&m, r, speed) {
                    continue;
                }
                let q = robots[i].expect("member").pos;
                let (mut a, mut b) = (crate::safety::Constraints::new(), crate::safety::Constraints::new());
                c.constrain(&m, r, speed, &mut a);
                peer_constraints(&m, &snap, i, q, r, speed, 0..robots.len(), &mut b);
                prop_assert_eq!(a.as_slice(), b.as_slice());
            }
        }
    }
}
