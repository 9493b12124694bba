//! The single-process reference simulator: the same step functions, the
//! same inputs and the same order as the multi-process runtime, so that
//! both give bit-identical trajectories.

use crate::agent::{AgentPlanner, Stall};
use crate::dynamics::{
    step_robot_detailed, AgentState, Model, NeighbourGrid, SliceSnapshot, Snapshot, Trailed,
};
use crate::metrics::{side_cv, Metrics};
use crate::roster::Roster;
use crate::scenario::{Issues, Scenario, Stop};
use std::path::Path;
use std::time::Instant;

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The virtual agent reached the goal and the formation settled.
    Settled,
    /// The tick budget ran out.
    MaxTicks,
    /// The run was interrupted (signal, lost coordinator, ...).
    Interrupted,
    /// Neither the virtual agent nor some robot made progress, and replans
    /// did not help ([`crate::agent`]).
    Stalled,
    /// Every robot was lost and none was to be restarted.
    NoMembers,
}

impl StopReason {
    /// The name written to `metrics.json`.
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::Settled => "settled",
            StopReason::MaxTicks => "max_ticks",
            StopReason::Interrupted => "interrupted",
            StopReason::Stalled => "stalled",
            StopReason::NoMembers => "no_members",
        }
    }
}

/// Why a run stops at the snapshot of `tick`, if it does, before the stall
/// monitor is asked: no member left and no restart to come; settled, once
/// no scheduled fault is still to come (so none is dropped); or the tick
/// budget spent. The reference and the coordinator both decide by it.
pub fn stop_reason<S: Snapshot + ?Sized>(
    model: &Model,
    scenario: &Scenario,
    plan: &crate::faults::FaultPlan,
    tick: u64,
    snap: &S,
) -> Option<StopReason> {
    let members = (0..snap.slots())
        .filter(|&j| snap.robot(j).is_some())
        .count();
    if members == 0 && !plan.restart_pending(tick) {
        Some(StopReason::NoMembers)
    } else if !plan.pending(tick) && settled(model, &scenario.stop, snap) {
        Some(StopReason::Settled)
    } else if tick >= scenario.max_ticks {
        Some(StopReason::MaxTicks)
    } else {
        None
    }
}

/// Whether the run may stop at this snapshot: the virtual agent is at the
/// goal and the formation is at rest, on its ring, and regular.
pub fn settled<S: Snapshot + ?Sized>(model: &Model, stop: &Stop, snap: &S) -> bool {
    if !stop.when_settled {
        return false;
    }
    let va = snap.virtual_agent();
    if (va.pos - model.va.goal).norm() > stop.goal_tolerance {
        return false;
    }
    let mut pts = Vec::new();
    for id in 0..snap.slots() {
        if let Some(s) = snap.robot(id) {
            if (s.vel - va.vel).norm() > stop.settle_speed {
                return false;
            }
            pts.push(s.pos);
        }
    }
    if pts.is_empty() {
        return false;
    }
    // The side CV measures a regular polygon: only a ring has one.
    model.formation_deviation(snap) <= stop.settle_deviation
        && (!snap.shape().is_ring() || side_cv(va.pos, &pts) <= stop.settle_side_cv)
}

/// The state of a reference run.
#[derive(Debug)]
pub struct Simulation {
    /// The model.
    pub model: Model,
    /// Current tick.
    pub tick: u64,
    /// The virtual agent.
    pub va: AgentState,
    /// Who is in the run ([`crate::roster`] has the rules).
    pub roster: Roster,
    /// What each robot's last step did ([`crate::dynamics::step_flags`]).
    pub flags: Vec<u32>,
    /// The virtual agent's route follower.
    pub planner: AgentPlanner,
    grid: NeighbourGrid,
    near: Vec<usize>,
}

impl Simulation {
    /// A simulation at tick 0 of a valid scenario.
    pub fn new(scenario: &Scenario) -> Result<Simulation, Issues> {
        let (model, init) = scenario.compile()?;
        let planner = AgentPlanner::new(&model, init.route, init.robots.len());
        Ok(Simulation {
            model,
            tick: 0,
            va: init.va,
            flags: vec![0; init.robots.len()],
            planner,
            roster: Roster::new(init.robots),
            grid: NeighbourGrid::default(),
            near: Vec::new(),
        })
    }

    /// The snapshot of the current tick.
    pub fn snapshot(&self) -> SliceSnapshot<'_> {
        self.roster.snapshot(self.va)
    }

    /// The robots by slot (`None`: not a member).
    pub fn robots(&self) -> &[Option<AgentState>] {
        self.roster.states()
    }

    /// Advances every member and the virtual agent by one tick (Jacobi: all
    /// from the current snapshot, which carries the agent's trail).
    pub fn step(&mut self) {
        self.step_removing(std::iter::empty());
    }

    /// [`Simulation::step`], with the robots of `failed` removed in this
    /// tick: they step (their flags are recorded) and are absent from the
    /// next snapshot on, last seen in the current one.
    pub fn step_removing(&mut self, failed: impl IntoIterator<Item = usize>) {
        // Every slot's next state is written below: no clearing needed.
        let (plain, next) = self.roster.split(self.va);
        let snap = Trailed {
            snap: &plain,
            trail: self.planner.trail(),
            follow: self.planner.following(),
            shape: self.planner.shape(),
        };
        let cutoff = self.model.robot_repulsion.cutoff;
        if let Some(c) = cutoff {
            self.grid.rebuild(&snap, c);
        }
        let slots = plain.robots.len();
        for (id, next) in next.iter_mut().enumerate() {
            let step = match (plain.robot(id), cutoff) {
                (None, _) => None,
                // With a cut-off: the members near each robot from a grid,
                // bit-identical to the full scan a robot process does.
                (Some(me), Some(_)) => {
                    self.grid.near(me.pos, &mut self.near);
                    step_robot_detailed(&self.model, &snap, id, self.near.iter().copied())
                }
                (Some(_), None) => step_robot_detailed(&self.model, &snap, id, 0..slots),
            };
            *next = step.map(|s| s.state);
            self.flags[id] = step.map_or(0, |s| s.flags);
        }
        let va = self.planner.step(&self.model, &plain);
        for id in failed {
            self.roster.remove(id);
        }
        self.roster.advance();
        self.va = va;
        self.tick += 1;
    }

    /// The stall monitor's verdict on the current snapshot (see
    /// [`AgentPlanner::observe`]); call once per tick before stepping.
    pub fn observe(&mut self, goal_tolerance: f64) -> Option<Stall> {
        let snap = self.roster.snapshot(self.va);
        self.planner
            .observe(&self.model, self.tick, goal_tolerance, &snap)
    }
}

pub use crate::output::{OutputDir, OutputError, OutputOptions};

/// Why a reference run failed.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The scenario is invalid.
    #[error("invalid scenario: {0}")]
    Invalid(Issues),
    /// Outputs could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// Runs a scenario to its end in this process, writing `metrics.json`,
/// `trace.csv`, `ticks.csv` and `scenario.json` into `out`; `interrupted`
/// is polled every tick and ends the run early (the outputs so far are kept).
pub fn simulate(
    scenario: &Scenario,
    out: &Path,
    opts: OutputOptions,
    interrupted: &dyn Fn() -> bool,
) -> Result<Metrics, SimulateError> {
    simulate_with_faults(
        scenario,
        &crate::faults::FaultPlan::default(),
        out,
        opts,
        &mut |_| !interrupted(),
    )
}

/// What an observer of [`simulate_with_faults`] sees of a tick: read
/// only, so an observer cannot change the run.
pub struct TickView<'a> {
    /// The tick.
    pub tick: u64,
    /// Its metrics.
    pub summary: &'a crate::metrics::TickSummary,
    /// Its states.
    pub snapshot: &'a dyn Snapshot,
    /// The route's replans so far.
    pub replans: &'a [crate::agent::Replan],
}

/// [`simulate`] with a fault schedule replayed exactly as the multi-process
/// runtime applies it (see [`crate::faults::FaultPlan`]): the reference of a
/// fault run. `on_tick` sees every tick (for progress displays and the
/// live view), the last one too, and ends the run early by returning
/// `false`.
pub fn simulate_with_faults(
    scenario: &Scenario,
    plan: &crate::faults::FaultPlan,
    out: &Path,
    opts: OutputOptions,
    on_tick: &mut dyn FnMut(&TickView<'_>) -> bool,
) -> Result<Metrics, SimulateError> {
    let mut sim = Simulation::new(scenario).map_err(SimulateError::Invalid)?;
    plan.validate(scenario.robots.count, scenario.max_ticks)
        .map_err(|e| {
            SimulateError::Invalid(Issues(vec![crate::scenario::Issue::new(
                "--kill",
                e.to_string(),
            )]))
        })?;
    let mut dir = OutputDir::create(out, scenario, opts)?;
    let mut rec = dir.recorder(scenario, &sim.model);
    let start = Instant::now();
    let mut stall = None;
    let reason = loop {
        for id in plan.restarts_at(sim.tick) {
            // The plan is validated: a restarted robot was killed before.
            let _ = sim.roster.rejoin(id);
        }
        let summary = rec.record(&sim.model, sim.tick, &sim.planner.shaped(&sim.snapshot()));
        let view = TickView {
            tick: sim.tick,
            summary: &summary,
            snapshot: &sim.snapshot(),
            replans: sim.planner.replans(),
        };
        let go_on = on_tick(&view);
        let plain = sim.snapshot();
        let shaped = sim.planner.shaped(&plain);
        if let Some(r) = stop_reason(&sim.model, scenario, plan, sim.tick, &shaped) {
            break r;
        }
        if let Some(s) = sim.observe(scenario.stop.goal_tolerance) {
            stall = Some(s);
            break StopReason::Stalled;
        }
        if !go_on {
            break StopReason::Interrupted;
        }
        let tick = sim.tick;
        // A robot killed when tick k begins misses its report of k: it is
        // removed in tick k, as the coordinator removes it.
        sim.step_removing(plan.kills_at(tick));
        rec.note_steps(tick, &sim.flags);
        // Every second, and at each kill and restart (a failure event).
        dir.checkpoint_due(&mut rec, plan.event_at(tick))?;
    };
    let wall = start.elapsed().as_secs_f64();
    let mut metrics = rec
        .finish(reason.as_str(), wall)
        .map_err(|source| OutputError::Io {
            path: dir.dir.join("trace.csv"),
            source,
        })?;
    metrics.route = sim.planner.metrics();
    metrics.shape = Some(sim.planner.shape_metrics().clone());
    metrics.stall = stall;
    dir.write_metrics(&metrics)?;
    Ok(metrics)
}
