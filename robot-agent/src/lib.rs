//! One robot's onboard process: joins a run, checks the protocol and the
//! scenario announced by the coordinator, then per tick reads the snapshot
//! in place from shared memory, computes its own step with
//! [`formation::step_robot`], and reports it.
//!
//! # Exit codes
//! [`exit`], the robot's column of the shared table in [`ipc_types::exit`]
//! (`robot-agent --help` lists them).

pub mod wire_snapshot;

use clap::Parser;
use formation::dynamics::{near_in_order, step_robot_detailed, SearchHint, Step};
use formation::{Model, Scenario};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::writer::{EntryHandleMutError, WriterCreateError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use ipc_types::wake::{WakeMode, WakePage, Woken};
use ipc_types::{
    announce_service, done_event, done_event_id, node_builder, report_service, run_config,
    snapshot_service, tick_event, AnnounceHeader, Report, ReportKind, RobotSlot, RunId, SlotStatus,
    SnapshotHeader, SnapshotKind, PROTOCOL_VERSION, REPORT_ENTRIES,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use wire_snapshot::WireSnapshot;

/// Exit codes: the robot's constants of the shared table [`ipc_types::exit`].
pub use ipc_types::exit::robot as exit;

/// One robot of a formation run.
#[derive(Debug, Parser)]
#[command(name = "robot-agent", version, about,
    after_help = ipc_types::exit::help(ipc_types::exit::Binary::Robot))]
pub struct Args {
    /// The run to join (printed by `coordinator run`).
    #[arg(long)]
    pub run_id: String,
    /// This robot's id, 0-based, below the scenario's robot count.
    #[arg(long)]
    pub id: u32,
    /// The scenario this robot expects; refused (exit 3) if the coordinator announces another.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// How long to wait for the coordinator to announce the run (s).
    #[arg(long, default_value_t = 120.0, value_parser = positive_seconds)]
    pub join_timeout_s: f64,
    /// How long without a tick before checking whether the coordinator is alive (ms).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=600_000))]
    pub coordinator_timeout_ms: u64,
}

use ipc_types::common::{hex, positive_seconds, process_alive};

/// Why a robot stopped with a non-zero exit code.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A bad argument or scenario file.
    #[error("{0}")]
    InvalidInput(String),
    /// Protocol or scenario mismatch.
    #[error("{0}")]
    Mismatch(String),
    /// No coordinator announced the run in time.
    #[error("no coordinator announced run {run} within {secs} s (is `coordinator run --run-id {run}` running?)")]
    NoCoordinator {
        /// The run id.
        run: String,
        /// The timeout.
        secs: f64,
    },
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
            AgentError::NoCoordinator { .. } => exit::NO_COORDINATOR,
            AgentError::Ipc(_) => exit::IPC,
            AgentError::CoordinatorLost(_) => exit::COORDINATOR_LOST,
            AgentError::Removed(_) => exit::REMOVED,
            AgentError::Terminated => exit::TERMINATED,
            AgentError::Duplicate(_) => exit::IPC,
        }
    }
}

fn ipc<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> AgentError {
    move |e| AgentError::Ipc(format!("{what}: {e:?}"))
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
    let id = args.id;
    match run_with(&args, hook) {
        Ok(s) => {
            tracing::info!(robot = id, steps = s.steps, "run ended by the coordinator");
            exit::OK
        }
        Err(e) => {
            eprintln!("robot-agent {id}: error: {e}");
            e.code()
        }
    }
}

/// Unique incarnation number of this process (pid and start time).
fn incarnation() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    (t << 20) ^ std::process::id() as u64
}

/// Joins the run and runs until the coordinator ends it. On the way out,
/// if this robot was the run's last live process (the coordinator is gone
/// or never came), it removes what the run left in shared memory.
pub fn run(args: &Args) -> Result<Summary, AgentError> {
    run_with(args, &mut |_, _| Action::Send)
}

/// [`run`] with a fault-injection hook.
pub fn run_with(args: &Args, hook: &mut Hook<'_>) -> Result<Summary, AgentError> {
    let result = run_inner(args, hook);
    // After a normal end the coordinator cleans up; after a failure this
    // robot may be the run's last process.
    if let (Err(_), Ok(run)) = (&result, RunId::parse(&args.run_id)) {
        if !any_live_node(&run) {
            let _ = ipc_types::remove_run_leftovers(&run);
        }
    }
    result
}

fn any_live_node(run: &RunId) -> bool {
    let mut alive = false;
    let _ = Node::<ipc::Service>::list(&run_config(run), |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    alive
}

fn run_inner(args: &Args, hook: &mut Hook<'_>) -> Result<Summary, AgentError> {
    let run = RunId::parse(&args.run_id)
        .map_err(|e| AgentError::InvalidInput(format!("--run-id {}: {e}", args.run_id)))?;
    let expected = match &args.scenario {
        Some(p) => Some(
            Scenario::load(p)
                .map_err(|e| AgentError::InvalidInput(e.to_string()))?
                .hash(),
        ),
        None => None,
    };
    let node = node_builder(&run)
        .name(&NodeName::new(&format!("robot-{}", args.id)).map_err(ipc("node name"))?)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(ipc("create node"))?;
    // Another live process with this robot id: refuse rather than corrupt
    // its reports. An flock on a per-id file is O(1) (listing every node
    // made start-up O(N^2)) and dies with its process.
    let _id_lock = IdLock::acquire(&run, args.id)?;
    // The first wait installs iceoryx2's SIGINT/SIGTERM capture.
    if node.wait(Duration::ZERO).is_err() {
        return Err(AgentError::Terminated);
    }

    // 1. The announcement: protocol version and scenario.
    let deadline = Instant::now() + Duration::from_secs_f64(args.join_timeout_s);
    let mut pause = Duration::from_millis(2);
    let announce = loop {
        match node
            .service_builder(&announce_service())
            .publish_subscribe::<[u8]>()
            .user_header::<AnnounceHeader>()
            .open()
        {
            Ok(s) => break s,
            Err(e @ PublishSubscribeOpenError::IncompatibleTypes) => {
                return Err(AgentError::Mismatch(format!(
                    "the coordinator's wire types differ from this robot-agent's ({e:?}): use binaries of the same version (protocol {PROTOCOL_VERSION})"
                )));
            }
            Err(e) if Instant::now() < deadline => {
                tracing::trace!(error = ?e, "announce service not open yet");
                if node.wait(pause).is_err() {
                    return Err(AgentError::Terminated);
                }
                pause = (pause * 2).min(Duration::from_millis(50));
            }
            Err(e) => {
                tracing::debug!(error = ?e, "announce service did not open");
                return Err(AgentError::NoCoordinator {
                    run: run.to_string(),
                    secs: args.join_timeout_s,
                });
            }
        }
    };
    let announce_sub = announce
        .subscriber_builder()
        .create()
        .map_err(ipc("announce subscriber"))?;
    // Poll with a growing pause (2 ms to 50 ms): thousands of robots
    // polling at 100 Hz while the rest start would starve the coordinator.
    let mut pause = Duration::from_millis(2);
    let (header, text) = loop {
        if let Some(sample) = announce_sub.receive().map_err(ipc("announce receive"))? {
            break (
                *sample.user_header(),
                String::from_utf8_lossy(sample.payload()).into_owned(),
            );
        }
        if Instant::now() >= deadline {
            return Err(AgentError::NoCoordinator {
                run: run.to_string(),
                secs: args.join_timeout_s,
            });
        }
        if node.wait(pause).is_err() {
            return Err(AgentError::Terminated);
        }
        pause = (pause * 2).min(Duration::from_millis(50));
    };
    drop(announce_sub);
    if header.protocol_version != PROTOCOL_VERSION {
        return Err(AgentError::Mismatch(format!(
            "the coordinator speaks protocol {}, this robot-agent speaks {PROTOCOL_VERSION}: use binaries of the same version",
            header.protocol_version
        )));
    }
    let scenario = Scenario::from_canonical_json(&text)
        .map_err(|e| AgentError::Mismatch(format!("announced scenario does not parse: {e}")))?;
    if scenario.hash() != header.scenario_hash {
        return Err(AgentError::Mismatch(
            "announced scenario does not match its announced hash".into(),
        ));
    }
    if let Some(h) = expected {
        if h != header.scenario_hash {
            return Err(AgentError::Mismatch(format!(
                "scenario mismatch: {} (hash {}) is not the scenario the coordinator runs ({}, hash {}); refusing to run",
                args.scenario.as_ref().map(|p| p.display().to_string()).unwrap_or_default(),
                hex(&h),
                scenario.name,
                hex(&header.scenario_hash)
            )));
        }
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
    // The coordinator validated the scenario it announces, and the hash
    // matched: only the model is built here (validation and the start
    // positions are O(N) per robot, O(N^2) for a whole start-up).
    let model = scenario
        .compile_model()
        .map_err(|e| AgentError::Mismatch(format!("announced scenario is invalid: {e}")))?;

    // 2. Ports.
    let snapshot = node
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .open()
        .map_err(ipc("open snapshot service"))?;
    let snap_sub = snapshot
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(ipc("snapshot subscriber"))?;
    // Ticks are announced by the futex page (one broadcast per tick) or,
    // the fallback, by iceoryx2 events (one datagram per robot).
    let wake_mode = WakeMode::from_u32(header.wake).ok_or_else(|| {
        AgentError::Mismatch(format!(
            "the coordinator announced wake mode {}, which this robot-agent does not know: use binaries of the same version",
            header.wake
        ))
    })?;
    let ticks = match wake_mode {
        WakeMode::Futex => {
            let page = WakePage::open(&run).map_err(|e| AgentError::Ipc(e.to_string()))?;
            if page.capacity() != scenario.robots.count {
                return Err(AgentError::Mismatch(format!(
                    "the wake page {} has {} robot slots, the announced scenario {}",
                    page.path().display(),
                    page.capacity(),
                    scenario.robots.count
                )));
            }
            TickSource::Futex(page)
        }
        WakeMode::Events => {
            let tick = node
                .service_builder(&tick_event())
                .event()
                .open()
                .map_err(ipc("open tick event"))?;
            let listener = tick
                .listener_builder()
                .create()
                .map_err(ipc("tick listener"))?;
            TickSource::Events(Box::new(listener))
        }
    };
    let wake = match &ticks {
        TickSource::Futex(w) => Some(w),
        TickSource::Events(_) => None,
    };
    // Read before the hello: the first broadcast comes after it.
    let mut seen_seq = wake.map_or(0, |w| w.seq());
    let done = node
        .service_builder(&done_event())
        .event()
        .open()
        .map_err(ipc("open done event"))?;
    let done_notifier = done
        .notifier_builder()
        .create()
        .map_err(ipc("done notifier"))?;
    // The report: the one entry of this robot's blackboard, overwritten
    // with every report (the coordinator reads the newest once per tick).
    let report = node
        .service_builder(&report_service(args.id))
        .blackboard_opener::<u32>()
        .open()
        .map_err(ipc("open report blackboard"))?;
    let mut pause = Duration::from_millis(2);
    let report_writer = loop {
        match report.writer_builder().create() {
            Ok(w) => break w,
            // The blackboard has one writer. This process holds the id's
            // lock, so the writer there is a dead incarnation's whose node
            // nobody has cleaned up yet (a fast restart from outside).
            Err(WriterCreateError::ExceedsMaxSupportedWriters) if Instant::now() < deadline => {
                let removed = ipc_types::remove_dead_nodes(&run);
                tracing::debug!(removed, "report writer taken by a dead incarnation");
                if node.wait(pause).is_err() {
                    return Err(AgentError::Terminated);
                }
                pause = (pause * 2).min(Duration::from_millis(50));
            }
            Err(e) => return Err(ipc("report writer")(e)),
        }
    };
    // The first free entry: an entry stays taken after its writer crashed.
    let mut report_entry = None;
    for k in 0..REPORT_ENTRIES {
        match report_writer.entry::<Report>(&k) {
            Ok(e) => {
                report_entry = Some(e);
                break;
            }
            Err(EntryHandleMutError::HandleAlreadyExists) => continue,
            Err(e) => return Err(ipc("report entry")(e)),
        }
    }
    let report_entry = report_entry.ok_or_else(|| {
        AgentError::Ipc(format!(
            "every one of the {REPORT_ENTRIES} report entries of {} is held by an earlier process of robot {} that crashed (iceoryx2 0.10 does not free a crashed writer's entry): one robot id runs as at most {REPORT_ENTRIES} processes in one run (so it rejoins after at most {} crashes); start a new run",
            report_service(args.id),
            args.id,
            REPORT_ENTRIES - 1
        ))
    })?;

    let me = Me {
        id: args.id,
        pid: std::process::id(),
        incarnation: incarnation(),
        hash: header.scenario_hash,
    };
    let report = |kind: ReportKind, tick: u64, pos: [f64; 2], vel: [f64; 2]| Report {
        protocol_version: PROTOCOL_VERSION,
        kind: kind.as_u32(),
        robot: me.id,
        pid: me.pid,
        tick,
        incarnation: me.incarnation,
        scenario_hash: me.hash,
        pos,
        vel,
        flags: 0,
        _reserved: 0,
    };
    let send_report = |r: Report| -> Result<(), AgentError> {
        report_entry.update_with_copy(r);
        match (wake, r.report_kind()) {
            // Step reports are counted on the futex page; hellos and byes
            // (rare, outside the tick's collection) stay iceoryx2 events.
            (Some(w), Some(ReportKind::Step)) => w.report_done(me.id as usize),
            _ => {
                done_notifier
                    .notify_with_custom_event_id(done_event_id(me.id))
                    .map_err(ipc("notify done"))?;
            }
        }
        Ok(())
    };
    let send = |kind: ReportKind, tick: u64, pos: [f64; 2], vel: [f64; 2]| {
        send_report(report(kind, tick, pos, vel))
    };
    send(ReportKind::Hello, 0, [0.0; 2], [0.0; 2])?;
    tracing::info!(robot = me.id, run = %run, "joined");

    // 3. Ticks.
    let cycle = Duration::from_millis(args.coordinator_timeout_ms.min(100));
    let coordinator_timeout = Duration::from_millis(args.coordinator_timeout_ms);
    let mut last_tick: Option<u64> = None;
    // Since when no snapshot came (read the clock only while idle: a
    // clock read per tick showed up at 10 % of a robot's time at N = 256).
    let mut idle_since: Option<Instant> = None;
    let mut steps = 0;
    let mut was_member = false;
    let mut last_state: Option<formation::AgentState> = None;
    // `node.wait(0)` (iceoryx2's latched SIGINT/SIGTERM) costs a syscall:
    // it runs after an interrupted or idle wait and every 16th tick. A
    // signal mostly lands while the robot sleeps in the wait, which it
    // interrupts at once.
    let mut ticks_unchecked = 0u32;
    let mut near: Vec<usize> = Vec::new();
    let mut hint = SearchHint::default();
    loop {
        let (interrupted, idle) = match &ticks {
            TickSource::Futex(w) => match w.wait_tick(seen_seq, cycle) {
                Woken::Tick(s) => {
                    seen_seq = s;
                    (false, false)
                }
                Woken::TimedOut => (false, true),
                Woken::Interrupted => (true, false),
            },
            TickSource::Events(l) => {
                let waited = l.timed_wait(|_| {}, cycle);
                let interrupted = waited
                    .as_ref()
                    .is_err_and(|e| *e == ListenerWaitError::InterruptSignal);
                if !interrupted {
                    waited.map_err(ipc("wait for tick"))?;
                }
                (interrupted, false)
            }
        };
        ticks_unchecked += 1;
        if interrupted || idle || ticks_unchecked >= 16 {
            ticks_unchecked = 0;
            if interrupted || node.wait(Duration::ZERO).is_err() {
                return Err(AgentError::Terminated);
            }
        }
        // The subscriber's buffer holds one sample (safe overflow keeps
        // the newest), so one receive gets the latest snapshot.
        let latest = snap_sub.receive().map_err(ipc("receive snapshot"))?;
        let Some(sample) = latest else {
            let since = *idle_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= coordinator_timeout {
                if !process_alive(header.coordinator_pid) && !coordinator_alive(&run) {
                    if let Some(state) = last_state {
                        let (rest, secs) = formation::dynamics::brake(&model, state);
                        tracing::warn!(
                            robot = me.id,
                            speed = state.vel.norm(),
                            stop_s = secs,
                            x = rest.pos.x,
                            y = rest.pos.y,
                            "coordinator lost: braking to a stop"
                        );
                        eprintln!(
                            "robot-agent {}: coordinator lost; braking from {:.3} m/s, at rest after {secs:.2} s at ({:.3}, {:.3})",
                            me.id,
                            state.vel.norm(),
                            rest.pos.x,
                            rest.pos.y
                        );
                    }
                    return Err(AgentError::CoordinatorLost(run.to_string()));
                }
                idle_since = Some(Instant::now());
            }
            continue;
        };
        idle_since = None;
        let h = *sample.user_header();
        if h.snapshot_kind() == Some(SnapshotKind::Stop) {
            let still_member = sample.payload().get(me.id as usize).is_some_and(|s| {
                s.slot_status() == Some(SlotStatus::Member) && s.incarnation == me.incarnation
            });
            if was_member && !still_member {
                // Removed (e.g. after hanging) before the run ended.
                return Err(AgentError::Removed(me.id));
            }
            let _ = send(ReportKind::Bye, h.tick, [0.0; 2], [0.0; 2]);
            return Ok(Summary { steps });
        }
        if last_tick.is_some_and(|t| h.tick <= t) {
            continue;
        }
        last_tick = Some(h.tick);
        let slots = sample.payload();
        let mine = slots
            .get(me.id as usize)
            .filter(|s| s.slot_status() == Some(SlotStatus::Member));
        match mine {
            None if was_member => return Err(AgentError::Removed(me.id)),
            None => continue,
            // The slot still shows an earlier incarnation: not admitted yet.
            Some(slot) if slot.incarnation != me.incarnation && !was_member => continue,
            Some(slot) if slot.incarnation != me.incarnation => {
                return Err(AgentError::Removed(me.id))
            }
            Some(_) => was_member = true,
        }
        let snap = WireSnapshot { header: &h, slots };
        let i = me.id as usize;
        // With a cut-off and the coordinator's grid order in the snapshot:
        // the neighbours by binary search (the same set as a scan, so the
        // same bits); otherwise, or if the order does not fit, a scan.
        let indexed = match (model.robot_repulsion.cutoff, slots.get(i)) {
            (Some(c), Some(mine)) if h.ordered > 0 && h.ordered == h.members => {
                let ranked = |k: usize| {
                    slots.get(k).map_or((i64::MAX, i64::MAX, usize::MAX), |s| {
                        (
                            s.order_cell[0] as i64,
                            s.order_cell[1] as i64,
                            s.order as usize,
                        )
                    })
                };
                let p = nalgebra::Vector2::new(mine.pos[0], mine.pos[1]);
                near_in_order(
                    &snap,
                    c,
                    h.ordered as usize,
                    ranked,
                    p,
                    &mut near,
                    &mut hint,
                )
            }
            _ => false,
        };
        let stepped = if indexed {
            step_robot_detailed(&model, &snap, i, near.iter().copied())
        } else {
            step_robot_detailed(&model, &snap, i, 0..slots.len())
        };
        if let Some(Step { state: next, flags }) = stepped {
            drop(sample);
            last_state = Some(next);
            let mut r = report(
                ReportKind::Step,
                h.tick + 1,
                [next.pos.x, next.pos.y],
                [next.vel.x, next.vel.y],
            );
            r.flags = flags;
            match hook(h.tick, &mut r) {
                Action::Send => {}
                Action::Crash => {
                    // SAFETY: _exit ends the process at once, like a crash: no destructors run.
                    unsafe { libc::_exit(exit::SIMULATED_CRASH) }
                }
                Action::Hang(d) => std::thread::sleep(d),
            }
            send_report(r)?;
            steps += 1;
        }
    }
}

/// How this robot learns that a new snapshot is out.
enum TickSource {
    /// The run's futex page.
    Futex(WakePage),
    /// An iceoryx2 event listener (the fallback).
    Events(Box<iceoryx2::port::listener::Listener<ipc::Service>>),
}

struct Me {
    id: u32,
    pid: u32,
    incarnation: u64,
    hash: [u8; 32],
}

/// An exclusive lock on `<run root>/robot-<id>.lock`, held for the
/// process's life; the file is removed when the lock is dropped.
struct IdLock {
    path: PathBuf,
    _file: std::fs::File,
}

impl IdLock {
    fn acquire(run: &RunId, id: u32) -> Result<IdLock, AgentError> {
        use std::os::fd::AsRawFd;
        let dir = ipc_types::run_root_path(run);
        std::fs::create_dir_all(&dir)
            .map_err(|e| AgentError::Ipc(format!("create {}: {e}", dir.display())))?;
        let path = dir.join(format!("robot-{id}.lock"));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| AgentError::Ipc(format!("open {}: {e}", path.display())))?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            return Err(AgentError::Duplicate(id));
        }
        Ok(IdLock { path, _file: file })
    }
}

impl Drop for IdLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Whether a live node named `coordinator` exists in the run.
pub fn coordinator_alive(run: &RunId) -> bool {
    let cfg = run_config(run);
    let mut alive = false;
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Alive(view) = &state {
            if view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == "coordinator")
            {
                alive = true;
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    alive
}

/// Keeps [`Model`] referenced in docs.
pub type RobotModel = Model;
