//! One robot's onboard process: joins a run, checks the protocol and the
//! scenario announced by the coordinator, then per tick reads the snapshot
//! in place from shared memory, computes its own step with
//! [`formation::step_robot`], and reports it.
//!
//! # Exit codes
//! [`exit`], the robot's column of the shared table in [`ipc_types::exit`]
//! (`robot-agent --help` lists them).

use clap::Parser;
use formation::dynamics::Step;
use formation::{Model, Scenario};
use ipc_types::common::TransportKind;
use ipc_types::{ReportKind, RunId, SlotStatus, SnapshotKind};
use runtime::iox::{Iceoryx2Robot, RobotNode};
use runtime::zn::{ZenohRobot, ZenohRobotNode};
use runtime::{
    Announcement, Identity, Neighbours, RobotLink, TickWait, TransportError, WireSnapshot,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

pub use ipc_types::Report;

/// Exit codes: the robot's constants of the shared table [`ipc_types::exit`].
pub use ipc_types::exit::robot as exit;

/// One robot of a formation run.
#[derive(Debug, Clone, Parser)]
#[command(name = "robot-agent", version, about,
    after_help = ipc_types::exit::help(ipc_types::exit::Binary::Robot))]
pub struct Args {
    /// The run to join (printed by `coordinator run`).
    #[arg(long)]
    pub run_id: String,
    /// This robot's id, 0-based, below the scenario's robot count.
    #[arg(long, allow_hyphen_values = true, value_parser = robot_id)]
    pub id: u32,
    /// The scenario this robot expects; refused (exit 3) if the coordinator announces another.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// How long to wait for the coordinator to announce the run (s).
    #[arg(long, default_value_t = 120.0, value_parser = positive_seconds)]
    pub join_timeout_s: f64,
    /// How the robot reaches the coordinator: `iceoryx2` (shared memory on
    /// this host) or `zenoh` (TCP, to a coordinator on any host).
    #[arg(long, value_enum, default_value_t = TransportKind::Iceoryx2)]
    pub transport: TransportKind,
    /// With `--transport zenoh`: the coordinator's endpoint.
    #[arg(long, default_value = runtime::zn::DEFAULT_ENDPOINT, value_name = "tcp/ADDR:PORT")]
    pub connect: String,
    /// With `--transport zenoh`: a Zenoh configuration file for anything
    /// else (TLS, access control); the flags above are applied on top.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// How long without a tick before checking whether the coordinator is alive (ms).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=600_000))]
    pub coordinator_timeout_ms: u64,
    /// Serve `coordinator run --spawn` as its robot zygote: read the
    /// scenario and robot ids on stdin, and fork one robot process per id
    /// (each as if started with that `--id`; this one's is ignored).
    #[arg(long)]
    pub zygote: bool,
}

use ipc_types::common::{hex, positive_seconds};

mod huge_text;
mod zygote;

/// Parses `--id`: a robot id is 0, 1, 2, ... (a negative one is named as
/// such rather than taken for an unknown flag).
fn robot_id(s: &str) -> Result<u32, String> {
    match s.parse::<i64>() {
        Ok(v) if v < 0 => Err(format!(
            "`{v}` is not a robot id: ids count from 0 (0, 1, 2, ... below the scenario's robot count)"
        )),
        Ok(v) => u32::try_from(v).map_err(|_| format!("`{v}` is too large for a robot id")),
        Err(_) => Err(format!("`{s}` is not a robot id: give a number 0, 1, 2, ...")),
    }
}

/// Why a robot stopped with a non-zero exit code.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A bad argument or scenario file.
    #[error("{0}")]
    InvalidInput(String),
    /// Protocol or scenario mismatch.
    #[error("{0}")]
    Mismatch(String),
    /// No coordinator announced the run in time (the transport's words).
    #[error("{0}")]
    NoCoordinator(String),
    /// iceoryx2 failure.
    #[error("shared memory: {0}")]
    Ipc(String),
    /// The coordinator died mid-run.
    #[error("coordinator of run {0} is gone; stopped")]
    CoordinatorLost(String),
    /// Removed from the membership.
    #[error("robot {0} is no longer a member of the run")]
    Removed(u32),
    /// SIGINT or SIGTERM.
    #[error("stopped by a termination signal")]
    Terminated,
    /// Another live process already has this robot id.
    #[error("robot id {0} is already taken by a live process in this run; choose another --id")]
    Duplicate(u32),
}

impl AgentError {
    /// The exit code of this error.
    pub fn code(&self) -> i32 {
        match self {
            AgentError::InvalidInput(_) => exit::INVALID_INPUT,
            AgentError::Mismatch(_) => exit::MISMATCH,
            AgentError::NoCoordinator(_) => exit::NO_COORDINATOR,
            AgentError::Ipc(_) => exit::IPC,
            AgentError::CoordinatorLost(_) => exit::COORDINATOR_LOST,
            AgentError::Removed(_) => exit::REMOVED,
            AgentError::Terminated => exit::TERMINATED,
            AgentError::Duplicate(_) => exit::IPC,
        }
    }
}

impl From<TransportError> for AgentError {
    fn from(e: TransportError) -> AgentError {
        match e {
            TransportError::Mismatch(m) => AgentError::Mismatch(m),
            e @ TransportError::NoCoordinator { .. } => AgentError::NoCoordinator(e.to_string()),
            TransportError::Terminated => AgentError::Terminated,
            TransportError::Duplicate(id) => AgentError::Duplicate(id),
            e @ (TransportError::Ipc { .. }
            | TransportError::Run { .. }
            | TransportError::InUse(_)) => AgentError::Ipc(e.to_string()),
        }
    }
}

/// What a finished robot did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Summary {
    /// Steps computed and reported.
    pub steps: u64,
}

/// The process entry point: parse, log, run, map to an exit code.
pub fn main() -> i32 {
    main_with(&mut |_, _| Action::Send)
}

/// What a [`Hook`] does with a step report about to be sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Send it (possibly altered).
    Send,
    /// Die at once, without cleanup, as a crashing process would (exit 101).
    Crash,
    /// Stop responding for the given time, then carry on.
    Hang(std::time::Duration),
}

/// A fault-injection hook, called with the tick being computed and the
/// step report about to be sent. Normal robots use one that always sends;
/// the test fixtures (one binary per failure mode) alter or withhold it.
pub type Hook<'a> = dyn FnMut(u64, &mut Report) -> Action + 'a;

/// [`main`] with a fault-injection hook.
pub fn main_with(hook: &mut Hook<'_>) -> i32 {
    let args: Args = match ipc_types::common::parse_args() {
        Ok(a) => a,
        Err(code) => return code,
    };
    ipc_types::common::init_tracing("warn");
    if args.zygote {
        return zygote::serve(&args, hook);
    }
    exit_code(&args, run_with(&args, hook))
}

/// The exit code of a robot's run, its error printed.
fn exit_code(args: &Args, result: Result<Summary, AgentError>) -> i32 {
    let id = args.id;
    match result {
        Ok(s) => {
            tracing::info!(robot = id, steps = s.steps, "run ended by the coordinator");
            exit::OK
        }
        Err(e) => {
            let text = ipc_types::common::escape_controls(&e.to_string());
            eprintln!("robot-agent {id}: error: {text}");
            e.code()
        }
    }
}

/// Joins the run and runs until the coordinator ends it. On the way out,
/// if this robot was the run's last live process (the coordinator is gone
/// or never came), it removes what the run left in shared memory.
pub fn run(args: &Args) -> Result<Summary, AgentError> {
    run_with(args, &mut |_, _| Action::Send)
}

/// [`run`] with a fault-injection hook.
pub fn run_with(args: &Args, hook: &mut Hook<'_>) -> Result<Summary, AgentError> {
    run_prepared(args, hook, None)
}

/// [`run_with`], with the announcement `prepared` before the start (see
/// [`Prepared`]): over iceoryx2 it is trusted as this robot's
/// announcement, and the announce service is not read.
pub fn run_prepared(
    args: &Args,
    hook: &mut Hook<'_>,
    prepared: Option<Prepared>,
) -> Result<Summary, AgentError> {
    let run = RunId::parse(&args.run_id)
        .map_err(|e| AgentError::InvalidInput(format!("--run-id {}: {e}", args.run_id)))?;
    match args.transport {
        TransportKind::Iceoryx2 => {
            let result = join_iceoryx2(args, &run, prepared).and_then(|mut robot| robot.run(hook));
            // After a normal end the coordinator cleans up; after a
            // failure this robot may be the run's last process.
            if result.is_err() {
                runtime::iox::clean_up_if_last(&run);
            }
            result
        }
        TransportKind::Zenoh => {
            join_zenoh(args, &run, prepared).and_then(|mut robot| robot.run(hook))
        }
    }
}

/// The scenario hash `--scenario` expects, if given.
fn expected_hash(args: &Args) -> Result<Option<[u8; 32]>, AgentError> {
    let Some(p) = &args.scenario else {
        return Ok(None);
    };
    let sc = Scenario::load(p).map_err(|e| AgentError::InvalidInput(e.to_string()))?;
    Ok(Some(sc.hash()))
}

/// The handshake over iceoryx2: the node and the id lock, the
/// announcement and its checks, the ports, and the hello. A robot forked
/// from the zygote takes the zygote's announcement, which the coordinator
/// handed it over a pipe, and does not subscribe to the announce service;
/// the coordinator starts the zygote only once its services exist, so
/// they are opened at once.
fn join_iceoryx2(
    args: &Args,
    run: &RunId,
    prepared: Option<Prepared>,
) -> Result<Robot<Iceoryx2Robot>, AgentError> {
    let expected = expected_hash(args)?;
    let node = RobotNode::create(run, args.id)?;
    let deadline = Instant::now() + Duration::from_secs_f64(args.join_timeout_s);
    let (announced, scenario, model) = match prepared {
        Some(p) => {
            tracing::info!(robot = args.id, from = "the zygote", "announcement");
            (p.announced, p.scenario, p.model)
        }
        None => {
            let announced = node.announcement(deadline, args.join_timeout_s)?;
            tracing::info!(robot = args.id, from = "fpf/announce", "announcement");
            let (scenario, model) = compiled(&announced, None)?;
            (announced, scenario, model)
        }
    };
    check_announcement(args, &announced, expected, &scenario)?;
    let link = node.open(&announced, scenario.robots.count, deadline)?;
    let incarnation = Identity::fresh_incarnation();
    Robot::start(link, args, run, &announced, model, incarnation)
}

/// The handshake over Zenoh: the client session, the announcement and
/// its checks, the declarations, and the hello.
fn join_zenoh(
    args: &Args,
    run: &RunId,
    prepared: Option<Prepared>,
) -> Result<Robot<ZenohRobot>, AgentError> {
    runtime::zn::check_endpoint("--connect", &args.connect).map_err(AgentError::InvalidInput)?;
    let expected = expected_hash(args)?;
    let deadline = Instant::now() + Duration::from_secs_f64(args.join_timeout_s);
    let (connect, file) = (&args.connect, args.zenoh_config.as_deref());
    let node = ZenohRobotNode::connect(run, args.id, connect, file, deadline, args.join_timeout_s)?;
    let announced = node.announcement(deadline, args.join_timeout_s)?;
    let (scenario, model) = compiled(&announced, prepared)?;
    check_announcement(args, &announced, expected, &scenario)?;
    let incarnation = Identity::fresh_incarnation();
    let link = node.open(incarnation, deadline)?;
    Robot::start(link, args, run, &announced, model, incarnation)
}

/// The announced scenario and its model: `prepared`'s when it was compiled
/// from the very text announced, else parsed (checked against the
/// announced hash) and compiled here.
fn compiled(
    announced: &Announcement,
    prepared: Option<Prepared>,
) -> Result<(Scenario, Model), AgentError> {
    let same = |p: &Prepared| {
        p.announced.scenario_hash == announced.scenario_hash
            && p.announced.scenario == announced.scenario
    };
    match prepared.filter(same) {
        Some(p) => Ok((p.scenario, p.model)),
        None => {
            let scenario = parse_announced(announced)?;
            let model = robot_model(&scenario)?;
            Ok((scenario, model))
        }
    }
}

/// Refuses a run whose announced scenario is not the expected one, or
/// has no robot of this id.
fn check_announcement(
    args: &Args,
    announced: &Announcement,
    expected: Option<[u8; 32]>,
    scenario: &Scenario,
) -> Result<(), AgentError> {
    if let Some(h) = expected.filter(|h| *h != announced.scenario_hash) {
        return Err(AgentError::Mismatch(format!(
            "scenario mismatch: {} (hash {}) is not the scenario the coordinator runs ({}, hash {}); refusing to run",
            args.scenario.as_ref().map(|p| p.display().to_string()).unwrap_or_default(),
            hex(&h),
            scenario.name,
            hex(&announced.scenario_hash)
        )));
    }
    let capacity = scenario.robots.count as u32;
    if args.id >= capacity {
        return Err(AgentError::InvalidInput(format!(
            "--id {} is outside the scenario `{}`, which has robots 0..={}",
            args.id,
            scenario.name,
            capacity - 1
        )));
    }
    Ok(())
}

/// The announced scenario, parsed and checked against its announced hash.
fn parse_announced(announced: &Announcement) -> Result<Scenario, AgentError> {
    let scenario = Scenario::from_canonical_json(&announced.scenario)
        .map_err(|e| AgentError::Mismatch(format!("announced scenario does not parse: {e}")))?;
    if scenario.hash() != announced.scenario_hash {
        return Err(AgentError::Mismatch(
            "announced scenario does not match its announced hash".into(),
        ));
    }
    Ok(scenario)
}

/// The model a robot's step reads.
fn robot_model(scenario: &Scenario) -> Result<Model, AgentError> {
    // The coordinator validated the scenario it announces, and the hash
    // matched: only the model the step reads is built here (validation,
    // the start positions and the route settings' equilibrium radius are
    // O(N) per robot, O(N^2) for a whole start-up).
    scenario
        .compile_robot_model()
        .map_err(|e| AgentError::Mismatch(format!("announced scenario is invalid: {e}")))
}

/// An announcement, its scenario parsed and compiled before the robot
/// joins (by the zygote, once for all the robots it starts). Over
/// iceoryx2 it is the robot's announcement; over Zenoh its model is used
/// only if the coordinator announces exactly its text.
#[derive(Debug)]
pub struct Prepared {
    announced: Announcement,
    scenario: Scenario,
    model: Model,
}

impl Prepared {
    /// Parses `announced`'s scenario, checks it against its hash, and
    /// compiles it.
    pub fn from_announcement(announced: Announcement) -> Result<Prepared, AgentError> {
        let scenario = parse_announced(&announced)?;
        let model = robot_model(&scenario)?;
        Ok(Prepared {
            announced,
            scenario,
            model,
        })
    }
}

/// A joined robot: its link, who it is, and its model.
struct Robot<L: RobotLink> {
    link: L,
    me: Identity,
    model: Model,
    run: RunId,
    coordinator_timeout: Duration,
}

/// What one snapshot asks of this robot.
enum Turn {
    /// Nothing (an old tick, or not admitted yet).
    Skip,
    /// Nothing: the snapshot's header fails its checksum.
    Corrupt,
    /// Report this step (computed from snapshot `tick`).
    Step(u64, Step),
    /// The run ended normally.
    End(u64),
}

impl<L: RobotLink> Robot<L> {
    /// A joined robot on `link`, once its hello is sent.
    fn start(
        mut link: L,
        args: &Args,
        run: &RunId,
        announced: &Announcement,
        model: Model,
        incarnation: u64,
    ) -> Result<Robot<L>, AgentError> {
        let me = Identity {
            id: args.id,
            pid: std::process::id(),
            incarnation,
            hash: announced.scenario_hash,
        };
        link.send(&me.report(ReportKind::Hello, 0, None))?;
        tracing::info!(robot = me.id, run = %run, "joined");
        Ok(Robot {
            link,
            me,
            model,
            run: run.clone(),
            coordinator_timeout: Duration::from_millis(args.coordinator_timeout_ms),
        })
    }

    /// The tick loop: wait, read the newest snapshot, step, report.
    ///
    /// Not inlined into the start-up code: inlined, its locals would share
    /// start-up's 18 KB frame, several stack pages whose lines are cold
    /// again at every tick once the other robots have run.
    #[inline(never)]
    fn run(&mut self, hook: &mut Hook<'_>) -> Result<Summary, AgentError> {
        let cycle = self.coordinator_timeout.min(Duration::from_millis(100));
        let mut state = LoopState::default();
        loop {
            let woken = self.link.wait_tick(cycle)?;
            // The termination check costs a syscall: it runs after an
            // interrupted or idle wait and every 16th tick. A signal mostly
            // lands while the robot sleeps in the wait, which it
            // interrupts at once.
            state.unchecked += 1;
            if woken != TickWait::Tick || state.unchecked >= 16 {
                state.unchecked = 0;
                if woken == TickWait::Interrupted || self.link.terminated() {
                    return Err(AgentError::Terminated);
                }
            }
            let (me, model) = (self.me, &self.model);
            let turn = self.link.latest(|snap| state.turn(me, model, snap))?;
            match turn {
                None => self.on_idle(&mut state)?,
                Some(turn) => {
                    state.idle_since = None;
                    match turn? {
                        Turn::Skip | Turn::Corrupt => {}
                        Turn::End(tick) => {
                            let _ = self.link.send(&me.report(ReportKind::Bye, tick, None));
                            return Ok(Summary { steps: state.steps });
                        }
                        Turn::Step(tick, step) => self.report(tick, step, hook, &mut state)?,
                    }
                }
            }
        }
    }

    /// Reports a step (through the fault-injection hook).
    fn report(
        &mut self,
        tick: u64,
        step: Step,
        hook: &mut Hook<'_>,
        state: &mut LoopState,
    ) -> Result<(), AgentError> {
        if state.steps == 0 {
            // The coordinator's side of the handshake, seen in a whole
            // snapshot: from here on a death of this process is a member's.
            tracing::info!(robot = self.me.id, tick, "admitted");
        }
        state.last_state = Some(step.state);
        let mut r = self.me.report(ReportKind::Step, tick + 1, Some(step.state));
        r.flags = step.flags;
        match hook(tick, &mut r) {
            Action::Send => {}
            Action::Crash => {
                // SAFETY: _exit ends the process at once, like a crash: no destructors run.
                unsafe { libc::_exit(exit::SIMULATED_CRASH) }
            }
            Action::Hang(d) => std::thread::sleep(d),
        }
        self.link.send(&r)?;
        state.steps += 1;
        Ok(())
    }

    /// No snapshot came: after the coordinator timeout, check that the
    /// coordinator is alive, and brake to a stop if it is not. Out of line,
    /// like the termination check: their locals would spread the tick
    /// loop's frame.
    #[cold]
    #[inline(never)]
    fn on_idle(&mut self, state: &mut LoopState) -> Result<(), AgentError> {
        // The clock is read only while idle: a clock read per tick showed
        // up at 10 % of a robot's time at N = 256.
        let since = *state.idle_since.get_or_insert_with(Instant::now);
        if since.elapsed() < self.coordinator_timeout {
            return Ok(());
        }
        if self.link.coordinator_alive() {
            state.idle_since = Some(Instant::now());
            return Ok(());
        }
        if let Some(s) = state.last_state {
            brake(&self.model, self.me.id, s);
        }
        Err(AgentError::CoordinatorLost(self.run.to_string()))
    }
}

/// What the tick loop carries from one tick to the next.
#[derive(Default)]
struct LoopState {
    last_tick: Option<u64>,
    /// Since when no snapshot came.
    idle_since: Option<Instant>,
    steps: u64,
    was_member: bool,
    last_state: Option<formation::AgentState>,
    /// Ticks since the last termination check.
    unchecked: u32,
    near: Neighbours,
}

impl LoopState {
    /// What snapshot `snap` asks of robot `me`.
    fn turn(
        &mut self,
        me: Identity,
        model: &Model,
        snap: WireSnapshot<'_>,
    ) -> Result<Turn, AgentError> {
        let h = snap.header;
        if !h.intact() {
            // Corrupt memory (or a writer that is not the coordinator): a
            // step from it could steer into a wall. Without a report the
            // coordinator removes this robot at the deadline.
            tracing::warn!(
                robot = me.id,
                tick = h.tick,
                "snapshot header fails its checksum: not acting on it"
            );
            return Ok(Turn::Corrupt);
        }
        let member = snap.is_member(me.id, me.incarnation);
        if h.snapshot_kind() == Some(SnapshotKind::Stop) {
            if self.was_member && !member {
                // Removed (e.g. after hanging) before the run ended.
                return Err(AgentError::Removed(me.id));
            }
            return Ok(Turn::End(h.tick));
        }
        if self.last_tick.is_some_and(|t| h.tick <= t) {
            return Ok(Turn::Skip);
        }
        self.last_tick = Some(h.tick);
        let slot = snap
            .slots
            .get(me.id as usize)
            .filter(|s| s.slot_status() == Some(SlotStatus::Member));
        match slot {
            None if self.was_member => return Err(AgentError::Removed(me.id)),
            None => return Ok(Turn::Skip),
            // The slot still shows an earlier incarnation: not admitted yet.
            Some(_) if !member && !self.was_member => return Ok(Turn::Skip),
            Some(_) if !member => return Err(AgentError::Removed(me.id)),
            Some(_) => self.was_member = true,
        }
        Ok(match snap.step(model, me.id as usize, &mut self.near) {
            Some(step) => Turn::Step(h.tick, step),
            None => Turn::Skip,
        })
    }
}

/// The coordinator is lost: brake to a stop from `state`, saying where.
fn brake(model: &Model, id: u32, state: formation::AgentState) {
    let (rest, secs) = formation::dynamics::brake(model, state);
    tracing::warn!(
        robot = id,
        speed = state.vel.norm(),
        stop_s = secs,
        x = rest.pos.x,
        y = rest.pos.y,
        "coordinator lost: braking to a stop"
    );
    eprintln!(
        "robot-agent {id}: coordinator lost; braking from {:.3} m/s, at rest after {secs:.2} s at ({:.3}, {:.3})",
        state.vel.norm(),
        rest.pos.x,
        rest.pos.y
    );
}

/// Whether a live node named `coordinator` exists in the run.
pub fn coordinator_alive(run: &RunId) -> bool {
    runtime::iox::coordinator_alive(run)
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::AgentState;
    use runtime::codec::SnapshotOut;

    /// A tick snapshot of `scenario`'s start: robot 0 a member.
    fn turn_on(corrupt: bool) -> Turn {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/narrow_passage.toml");
        let sc = Scenario::load(&path).expect("scenario");
        let (model, init) = sc.compile().expect("compile");
        let robots: Vec<Option<AgentState>> = init.robots.clone();
        let incarnation = vec![7; robots.len()];
        let hash = [1; 32];
        let out = SnapshotOut {
            tick: 1,
            kind: SnapshotKind::Tick,
            generation: 1,
            va: init.va,
            ..SnapshotOut::stop_unjoined(&hash, &robots, &incarnation)
        };
        let mut header = out.header();
        if corrupt {
            header.va_pos[0] += 1e-9;
        }
        let slots: Vec<_> = (0..robots.len()).map(|i| out.slot(i)).collect();
        let me = Identity {
            id: 0,
            pid: 1,
            incarnation: 7,
            hash,
        };
        let snap = runtime::codec::WireSnapshot {
            header: &header,
            slots: &slots,
        };
        LoopState::default()
            .turn(me, &model, snap)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    /// The zygote's model is used only for the very text announced.
    #[test]
    fn a_prepared_model_is_used_only_for_the_text_it_was_compiled_from() {
        let load = |name: &str| {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../scenarios")
                .join(name);
            Scenario::load(&path).expect("scenario").canonical_json()
        };
        let announce = |text: String| Announcement {
            scenario_hash: Scenario::from_canonical_json(&text).expect("parse").hash(),
            scenario: text,
            coordinator_pid: 1,
            wake: 0,
        };
        let marked = || {
            let mut p = Prepared::from_announcement(announce(load("narrow_passage.toml")))
                .expect("prepare");
            p.model.dt = 123.0;
            p
        };
        let same = announce(load("narrow_passage.toml"));
        let (_, model) = compiled(&same, Some(marked())).expect("compile");
        assert_eq!(model.dt, 123.0, "the prepared model was not used");
        let other = announce(load("self_organize_5.toml"));
        let (sc, model) = compiled(&other, Some(marked())).expect("compile");
        assert_ne!(model.dt, 123.0, "a model of another scenario was used");
        assert_eq!(sc.robots.count, 5);
        let mut forged = announce(load("narrow_passage.toml"));
        forged.scenario_hash[0] ^= 1;
        assert!(compiled(&forged, Some(marked())).is_err());
        assert!(
            Prepared::from_announcement(forged).is_err(),
            "the zygote compiled a text that does not match its hash"
        );
    }

    /// A robot refuses a run of another scenario, or without its id.
    #[test]
    fn an_announcement_of_another_scenario_or_without_this_id_is_refused() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/self_organize_5.toml");
        let sc = Scenario::load(&path).expect("scenario");
        let announced = Announcement {
            scenario: sc.canonical_json(),
            scenario_hash: sc.hash(),
            coordinator_pid: 1,
            wake: 0,
        };
        let args = |id: &str| Args::parse_from(["robot-agent", "--run-id", "t", "--id", id]);
        assert!(check_announcement(&args("4"), &announced, Some(sc.hash()), &sc).is_ok());
        let e = check_announcement(&args("5"), &announced, None, &sc).unwrap_err();
        assert!(e.to_string().contains("--id 5 is outside"), "{e}");
        let e = check_announcement(&args("0"), &announced, Some([7; 32]), &sc).unwrap_err();
        assert!(e.to_string().contains("scenario mismatch"), "{e}");
    }

    #[test]
    fn a_snapshot_whose_header_fails_its_checksum_is_not_acted_on() {
        assert!(matches!(turn_on(false), Turn::Step(1, _)));
        assert!(matches!(turn_on(true), Turn::Corrupt));
    }
}
