//! `coordinator run`: the multi-process runtime. The coordinator plans the
//! virtual agent and publishes one snapshot per tick over iceoryx2; every
//! robot is its own process (see the `robot-agent` crate) that reads the
//! snapshot in place, computes its own step and reports it.
//!
//! # Tick protocol (lock-step)
//! 1. The coordinator publishes snapshot `k` (header: tick, generation,
//!    virtual agent; slice: every slot's state) and notifies `fpf/tick`.
//! 2. Each member reads it in place, computes its state at `k + 1` with
//!    [`formation::step_robot`], writes it to its own `fpf/report/<id>`
//!    (an iceoryx2 blackboard with one entry: the robot's latest report)
//!    and notifies `fpf/done` with its id as the event id (or counts it on
//!    the futex page), so the coordinator reads exactly that robot's entry.
//! 3. The coordinator waits for every member's report, up to the tick
//!    deadline; a member that misses it leaves the membership.
//! 4. It advances the virtual agent with [`formation::step_virtual_agent`]
//!    from snapshot `k` and assembles snapshot `k + 1`.

use crate::cli::{hex, Failure};
use crate::exit;
use formation::dynamics::SliceSnapshot;
use formation::sim::{stop_reason, OutputDir, StopReason};
use formation::{AgentState, Scenario};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::reader::{BlackboardValue, EntryHandle, Reader};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::wake::{WakeMode, WakePage};
use ipc_types::wire::TRAIL_LEN;
use ipc_types::{
    announce_service, done_event, node_builder, remove_run_leftovers, report_service, run_config,
    snapshot_service, tick_event, AnnounceHeader, Report, ReportKind, RobotSlot, RunId, SlotStatus,
    SnapshotHeader, SnapshotKind, PROTOCOL_VERSION, REPORT_ENTRIES,
};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Arguments of `coordinator run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The scenario file (TOML).
    pub scenario: PathBuf,
    /// Output directory (created if missing; checked before the run starts).
    #[arg(long)]
    pub out: PathBuf,
    /// Name of the run (1-16 of A-Z a-z 0-9 - _); default: a fresh unique id.
    #[arg(long)]
    pub run_id: Option<String>,
    /// Start the scenario's robot-agent processes (and reap them at the end).
    #[arg(long)]
    pub spawn: bool,
    /// The robot-agent binary for --spawn (default: next to this binary).
    #[arg(long)]
    pub robot_bin: Option<PathBuf>,
    /// How long to wait for every robot to join (s).
    #[arg(long, default_value_t = 60.0, value_parser = crate::cli::positive_seconds)]
    pub join_timeout_s: f64,
    /// How long to wait for a member's report in one tick before it is treated as failed (ms).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..=600_000))]
    pub deadline_ms: u64,
    /// Do not write trace.csv (the digest is still computed).
    #[arg(long)]
    pub no_trace: bool,
    /// `--force`, `--trace-every`, `--max-output-gb`.
    #[command(flatten)]
    pub output: crate::output_args::OutputArgs,
    /// Do not render figures and run.mcap at the end.
    #[arg(long)]
    pub no_plots: bool,
    /// Print the metrics as JSON on stdout instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// No progress and no summary (errors and warnings still go to stderr).
    #[arg(long)]
    pub quiet: bool,
    /// Kill robot ID with SIGKILL when tick TICK begins (repeatable; needs --spawn).
    #[arg(long = "kill", value_name = "ID@TICK")]
    pub kill: Vec<formation::faults::Kill>,
    /// Start killed robot ID again at tick TICK (repeatable; needs --spawn):
    /// it rejoins at rest where it was last seen.
    #[arg(long = "restart", value_name = "ID@TICK")]
    pub restart: Vec<formation::faults::Kill>,
    /// Write this file (containing the run id) once the run's services are up,
    /// so a launcher can start robots after the stale-run cleanup.
    #[arg(long)]
    pub ready_file: Option<PathBuf>,
    /// How robots are woken for a tick: `futex`, one broadcast syscall on a
    /// shared page (the default), or `events`, iceoryx2 event notifications
    /// (one datagram per robot; the fallback).
    #[arg(long, value_enum, default_value_t = Wake::Futex)]
    pub wake: Wake,
}

/// The `--wake` choices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Wake {
    /// One futex broadcast per tick (`ipc_types::wake`).
    Futex,
    /// iceoryx2 events.
    Events,
}

impl Wake {
    fn mode(self) -> WakeMode {
        match self {
            Wake::Futex => WakeMode::Futex,
            Wake::Events => WakeMode::Events,
        }
    }
}

/// Runtime figures added to `metrics.json` as `runtime`.
#[derive(Debug, Clone, Serialize, Default)]
pub struct RuntimeMetrics {
    /// The run id.
    pub run_id: String,
    /// How robots were woken for each tick (`futex` or `events`).
    pub wake: Option<Wake>,
    /// Robot processes the coordinator started (`--spawn`), else 0.
    pub spawned: usize,
    /// Seconds from the services' creation until every robot had joined.
    pub join_s: f64,
    /// Per-tick latency from publishing the snapshot to the last report (us).
    pub tick_latency_us: Latency,
    /// The tick rate over windows of [`RATE_WINDOW`] ticks.
    pub windowed_ticks_per_second: WindowedRate,
    /// Step reports accepted per robot id.
    pub reports: BTreeMap<String, u64>,
    /// Robots that missed a tick deadline and left the membership.
    pub failures: Vec<Failed>,
    /// Robots admitted again after a failure.
    pub rejoins: Vec<Rejoin>,
    /// Ticks on which `notify()` reached fewer listeners than there were
    /// members (iceoryx2 events only: a futex broadcast cannot miss a robot,
    /// which compares the sequence word before it sleeps).
    pub notify_shortfalls: u64,
    /// Exit codes of the spawned robot processes, by id (`null`: killed by a signal).
    pub robot_exit_codes: BTreeMap<String, Option<i32>>,
}

/// One failed robot.
#[derive(Debug, Clone, Serialize)]
pub struct Failed {
    /// Robot id.
    pub robot: u32,
    /// The tick at whose beginning it was killed by `--kill` (`null` otherwise).
    pub tick: Option<u64>,
    /// The tick whose report it missed or spoiled; it is absent from the
    /// snapshot of the next tick.
    pub detected_tick: u64,
    /// Milliseconds from the kill (or, without `--kill`, from the tick's
    /// notification) to the detection.
    pub detect_ms: f64,
    /// What happened: exited, killed by a signal, missed the deadline,
    /// process died, or rejected (and why).
    pub cause: String,
    /// Ticks from its removal until the survivors' polygon was regular
    /// again (side-length CV below 0.02); `null` if it never was.
    pub reformation_ticks: Option<u64>,
}

/// A robot that rejoined.
#[derive(Debug, Clone, Serialize)]
pub struct Rejoin {
    /// Robot id.
    pub robot: u32,
    /// The first snapshot it is a member of again.
    pub tick: u64,
    /// Its new incarnation.
    pub incarnation: u64,
    /// Seconds from its start (with --restart) or its hello to admission.
    pub join_s: f64,
}

/// Ticks per window of [`WindowedRate`].
pub const RATE_WINDOW: usize = 50;

/// The tick rate over consecutive windows of ticks (start of tick `k` to
/// start of tick `k + window`), so that start-up and the last ticks do not
/// blur the steady rate.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct WindowedRate {
    /// Ticks per window.
    pub window: usize,
    /// Number of whole windows.
    pub windows: usize,
    /// Median rate over the windows (ticks/s); `None` with no whole window.
    pub median: Option<f64>,
    /// Slowest window (ticks/s).
    pub min: Option<f64>,
    /// Fastest window (ticks/s).
    pub max: Option<f64>,
}

impl WindowedRate {
    /// The rates over the non-overlapping windows of `starts`.
    pub fn of(starts: &[Instant], window: usize) -> WindowedRate {
        let mut rates = Vec::new();
        let w = window.max(1);
        let mut k = 0;
        while k + w < starts.len() {
            let dt = (starts[k + w] - starts[k]).as_secs_f64();
            if dt > 0.0 {
                rates.push(w as f64 / dt);
            }
            k += w;
        }
        rates.sort_by(f64::total_cmp);
        WindowedRate {
            window: w,
            windows: rates.len(),
            median: (!rates.is_empty()).then(|| rates[rates.len() / 2]),
            min: rates.first().copied(),
            max: rates.last().copied(),
        }
    }
}

/// Latency percentiles.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Latency {
    /// Median (us).
    pub p50: f64,
    /// 99th percentile (us).
    pub p99: f64,
    /// Maximum (us).
    pub max: f64,
}

impl Latency {
    /// Percentiles of a set of samples (nearest rank).
    pub fn of(samples: &mut [f64]) -> Latency {
        if samples.is_empty() {
            return Latency::default();
        }
        samples.sort_by(f64::total_cmp);
        let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
        Latency {
            p50: at(0.5),
            p99: at(0.99),
            max: samples[samples.len() - 1],
        }
    }
}

fn ipc_err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> Failure {
    move |e| Failure::new(exit::IPC, anyhow::anyhow!("{what}: {e:?}"))
}

/// Raises the soft limit on open files to the hard limit: each robot costs
/// the coordinator a few descriptors, and iceoryx2's `notify()` silently
/// skips listeners it cannot reach.
pub fn raise_fd_limit() -> u64 {
    // SAFETY: getrlimit/setrlimit with a valid pointer to a local struct.
    unsafe {
        let mut r = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) == 0 {
            if r.rlim_cur < r.rlim_max {
                r.rlim_cur = r.rlim_max;
                let _ = libc::setrlimit(libc::RLIMIT_NOFILE, &r);
            }
            return r.rlim_cur;
        }
    }
    0
}

/// Whether any live node exists in the run (another coordinator or robots).
fn live_nodes(run: &RunId) -> Vec<String> {
    let mut out = Vec::new();
    let _ = Node::<ipc::Service>::list(&run_config(run), |s| {
        if let NodeState::Alive(v) = &s {
            out.push(
                v.details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_string())
                    .unwrap_or_else(|| "?".into()),
            );
        }
        CallbackProgression::Continue
    });
    out
}

struct Ports {
    snap_pub: Publisher<ipc::Service, [RobotSlot], SnapshotHeader>,
    tick: Notifier<ipc::Service>,
    done: Listener<ipc::Service>,
    reports: Vec<ReportEntry>,
    announce: Publisher<ipc::Service, [u8], AnnounceHeader>,
    /// The futex page (`--wake futex`).
    wake: Option<WakePage>,
    _node: Node<ipc::Service>,
}

/// Robot `id`'s reports: its `fpf/report/<id>` blackboard, one entry of
/// which the robot process overwrites with every report
/// ([`ipc_types::REPORT_ENTRIES`] says why there are several).
///
/// A blackboard rather than a publish-subscribe service: a report is read
/// once per tick and only the newest counts, so a queue buys nothing, and
/// writing an entry is a copy into a lock-free cell where sending a sample
/// loans, delivers and later reclaims a chunk. At N = 1024 the sample path
/// was about 9 % of a robot's CPU and 4 % of the coordinator's (perf).
struct ReportEntry {
    entries: Vec<EntryHandle<ipc::Service, u32, Report>>,
    /// Per entry, the value read last: a re-read of the same write is skipped.
    last: Vec<Option<BlackboardValue<Report>>>,
    /// The entry of the robot's current process (the one its hello came on).
    current: usize,
    _reader: Reader<ipc::Service, u32>,
}

// Every fault plan the simulator accepts can be run multi-process.
const _: () =
    assert!(formation::faults::MAX_RESTARTS_PER_ROBOT == ipc_types::REPORT_ENTRIES as usize - 1);

impl ReportEntry {
    /// Entry `k`'s report if it was written since it was last read.
    fn take_entry(&mut self, k: usize) -> Option<Report> {
        let entry = &self.entries[k];
        if self.last[k]
            .as_ref()
            .is_some_and(|l| entry.is_up_to_date(l))
        {
            return None;
        }
        let v = entry.get();
        let r = *v;
        self.last[k] = Some(v);
        // An entry's initial value (all zero) is no report.
        (r.kind != 0).then_some(r)
    }

    /// The robot's next unread report: from its current process's entry,
    /// or else a hello on another entry (a new process of this robot id),
    /// which makes that entry the current one. Call it until it returns
    /// `None`: one event or count can stand for writes to two entries (a
    /// process that wrote and died, then its successor's hello).
    fn take(&mut self) -> Option<Report> {
        if let Some(r) = self.take_entry(self.current) {
            return Some(r);
        }
        // Unread hellos on other entries: of processes that may since have
        // died. The live one wins (one process per id holds the id's lock),
        // else the last found.
        let current = self.current;
        let mut hello: Option<(usize, Report)> = None;
        for k in (0..self.entries.len()).filter(|&k| k != current) {
            if let Some(r) = self.take_entry(k) {
                if r.report_kind() == Some(ReportKind::Hello)
                    && !hello.is_some_and(|(_, h)| process_alive(h.pid) && !process_alive(r.pid))
                {
                    hello = Some((k, r));
                }
            }
        }
        let (k, r) = hello?;
        self.current = k;
        Some(r)
    }
}

impl Ports {
    /// Wakes the robots for a new snapshot; returns how many listeners an
    /// iceoryx2 notification reached (`None` for the futex broadcast,
    /// which reaches every robot by construction).
    fn wake_robots(&self) -> Result<Option<usize>, Failure> {
        match &self.wake {
            Some(w) => {
                w.broadcast();
                Ok(None)
            }
            None => self.tick.notify().map(Some).map_err(ipc_err("notify tick")),
        }
    }
}

fn open_ports(
    run: &RunId,
    scenario: &Scenario,
    capacity: usize,
    wake: Wake,
) -> Result<Ports, Failure> {
    let node = node_builder(run)
        .name(&NodeName::new("coordinator").map_err(ipc_err("node name"))?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(ipc_err("create coordinator node"))?;
    // Slack for robots that rejoin while their dead incarnation is not yet cleaned up.
    let nodes = 2 * capacity + 4;
    let snapshot = node
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .max_publishers(1)
        .max_subscribers(nodes)
        .max_nodes(nodes)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .create()
        .map_err(ipc_err("create snapshot service"))?;
    let snap_pub = snapshot
        .publisher_builder()
        .initial_max_slice_len(capacity)
        .create()
        .map_err(ipc_err("snapshot publisher"))?;
    let tick = node
        .service_builder(&tick_event())
        .event()
        .max_notifiers(1)
        .max_listeners(nodes)
        .max_nodes(nodes)
        .create()
        .map_err(ipc_err("create tick event"))?;
    let tick = tick
        .notifier_builder()
        .create()
        .map_err(ipc_err("tick notifier"))?;
    let done = node
        .service_builder(&done_event())
        .event()
        .max_notifiers(nodes)
        .max_listeners(1)
        .max_nodes(nodes)
        .event_id_max_value(capacity)
        .create()
        .map_err(ipc_err("create done event"))?;
    let done = done
        .listener_builder()
        .create()
        .map_err(ipc_err("done listener"))?;
    let mut reports = Vec::with_capacity(capacity);
    for id in 0..capacity as u32 {
        let mut board = node
            .service_builder(&report_service(id))
            .blackboard_creator::<u32>()
            .max_readers(1)
            .max_nodes(4);
        for k in 0..REPORT_ENTRIES {
            board = board.add::<Report>(k, Report::default());
        }
        let svc = board
            .create()
            .map_err(ipc_err("create report blackboard"))?;
        let reader = svc
            .reader_builder()
            .create()
            .map_err(ipc_err("report reader"))?;
        let entries = (0..REPORT_ENTRIES)
            .map(|k| reader.entry::<Report>(&k))
            .collect::<Result<Vec<_>, _>>()
            .map_err(ipc_err("report entry"))?;
        reports.push(ReportEntry {
            last: (0..entries.len()).map(|_| None).collect(),
            entries,
            current: 0,
            _reader: reader,
        });
    }
    // A page left by a SIGKILLed coordinator of this run id goes first: the
    // page belongs to the coordinator alone, and the live-coordinator check
    // has passed (robots waiting for this run may keep its other files).
    let _ = std::fs::remove_file(ipc_types::wake::wake_path(run));
    let wake_page = match wake {
        Wake::Futex => {
            let page = WakePage::create(run, capacity).map_err(|e| {
                Failure::new(
                    exit::IPC,
                    anyhow::anyhow!("create the futex wake page: {e}"),
                )
            })?;
            // A spawned robot's SIGCHLD ends the wait for reports at once.
            page.enable_nudge();
            Some(page)
        }
        Wake::Events => None,
    };
    // The announcement comes last: a robot that sees it finds every other service.
    let text = scenario.canonical_json();
    let announce = node
        .service_builder(&announce_service())
        .publish_subscribe::<[u8]>()
        .user_header::<AnnounceHeader>()
        .max_publishers(1)
        .max_subscribers(nodes)
        .max_nodes(nodes)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        // Open, not only create: robots of this run id started before this
        // coordinator may hold the announce service a SIGKILLed predecessor
        // left (its dead node was cleaned up above, so it is free to use).
        .open_or_create()
        .map_err(ipc_err("create announce service"))?;
    let announce = announce
        .publisher_builder()
        .initial_max_slice_len(text.len())
        .create()
        .map_err(ipc_err("announce publisher"))?;
    let mut sample = announce
        .loan_slice_uninit(text.len())
        .map_err(ipc_err("loan announce"))?;
    *sample.user_header_mut() = AnnounceHeader {
        protocol_version: PROTOCOL_VERSION,
        coordinator_pid: std::process::id(),
        wake: wake.mode() as u32,
        _reserved: 0,
        scenario_hash: scenario.hash(),
        len: text.len() as u64,
    };
    let sample = sample.write_from_slice(text.as_bytes());
    sample.send().map_err(ipc_err("send announce"))?;
    Ok(Ports {
        snap_pub,
        tick,
        done,
        reports,
        announce,
        wake: wake_page,
        _node: node,
    })
}

/// Spawned robot processes.
struct Robots {
    children: BTreeMap<u32, Child>,
    codes: BTreeMap<String, Option<i32>>,
    bin: PathBuf,
    run: RunId,
}

impl Robots {
    /// No robots yet; [`Robots::spawn_one`] starts them.
    fn new(bin: &Path, run: &RunId) -> Robots {
        Robots {
            children: BTreeMap::new(),
            codes: BTreeMap::new(),
            bin: bin.to_owned(),
            run: run.clone(),
        }
    }

    /// Starts (or starts again) the robot-agent of `id`.
    fn spawn_one(&mut self, id: u32) -> Result<(), Failure> {
        let child = Command::new(&self.bin)
            .args(["--run-id", self.run.as_str(), "--id", &id.to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .map_err(|e| {
                Failure::new(
                    exit::INVALID_INPUT,
                    anyhow::anyhow!(
                        "cannot start {}: {e} (give --robot-bin)",
                        self.bin.display()
                    ),
                )
            })?;
        if let Some(mut old) = self.children.insert(id, child) {
            // A killed incarnation not reaped yet: reap it now (it is dead
            // or dying) so that it does not stay a zombie.
            let _ = old.kill();
            let code = old.wait().ok().and_then(|s| s.code());
            tracing::debug!(robot = id, ?code, "reaped the previous incarnation");
        }
        Ok(())
    }

    /// Sends SIGKILL to robot `id`.
    fn kill(&mut self, id: u32) {
        if let Some(c) = self.children.get_mut(&id) {
            let _ = c.kill();
        }
    }

    /// `Some(exit code)` if robot `id` has exited (reaping it).
    fn exited(&mut self, id: u32) -> Option<Option<i32>> {
        let status = self.children.get_mut(&id)?.try_wait().ok().flatten()?;
        self.children.remove(&id);
        self.codes.insert(id.to_string(), status.code());
        Some(status.code())
    }

    /// Robots that have already exited, with their exit codes.
    fn any_exited(&mut self) -> Vec<(u32, Option<i32>)> {
        self.children
            .iter_mut()
            .filter_map(|(id, c)| c.try_wait().ok().flatten().map(|s| (*id, s.code())))
            .collect()
    }

    /// Waits for every child up to `timeout`, then kills the rest.
    fn reap(mut self, timeout: Duration) -> BTreeMap<String, Option<i32>> {
        let end = Instant::now() + timeout;
        let term_at = Instant::now() + timeout.min(Duration::from_secs(3));
        let mut termed = false;
        let mut codes = std::mem::take(&mut self.codes);
        while !self.children.is_empty() {
            let done: Vec<u32> = self
                .children
                .iter_mut()
                .filter_map(|(id, c)| c.try_wait().ok().flatten().map(|s| (*id, s)))
                .map(|(id, s)| {
                    codes.insert(id.to_string(), s.code());
                    id
                })
                .collect();
            for id in done {
                self.children.remove(&id);
            }
            if !termed && Instant::now() >= term_at {
                // Robots that did not see a stop snapshot (e.g. a failed
                // join): SIGTERM, which they handle (exit 8), before SIGKILL.
                termed = true;
                for c in self.children.values() {
                    // SAFETY: kill(2) on the pid of our own unreaped child.
                    unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
                }
            }
            if Instant::now() >= end {
                for (id, mut c) in std::mem::take(&mut self.children) {
                    tracing::warn!(robot = id, "robot did not exit in time; killing it");
                    let _ = c.kill();
                    let s = c.wait().ok();
                    codes.insert(id.to_string(), s.and_then(|s| s.code()));
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        codes
    }
}

fn validate_report(r: &Report, id: u32, hash: &[u8; 32]) -> bool {
    r.protocol_version == PROTOCOL_VERSION && r.robot == id && &r.scenario_hash == hash
}

use ipc_types::common::process_alive;

/// Waits for a hello on robot `id`'s report service: its incarnation and
/// pid, or why none came.
fn wait_hello(
    ports: &mut Ports,
    mut spawned: Option<&mut Robots>,
    id: usize,
    hash: &[u8; 32],
    until: Instant,
    stop: &crate::cli::signals::Stop,
) -> Result<(u64, u32), String> {
    let mut ids = Vec::new();
    while Instant::now() < until && !stop.requested() {
        let _ = ports.announce.update_connections();
        ids.clear();
        let _ = ports
            .done
            .timed_wait(|e| ids.push(e.id.as_value()), Duration::from_millis(10));
        let Some(entry) = ports.reports.get_mut(id) else {
            return Err(format!("robot {id} is outside the scenario"));
        };
        while let Some(r) = entry.take() {
            if r.report_kind() == Some(ReportKind::Hello) && validate_report(&r, id as u32, hash) {
                return Ok((r.incarnation, r.pid));
            }
        }
        // A spawned robot that exited says no hello: stop waiting for it.
        if let Some(code) = spawned.as_deref_mut().and_then(|r| r.exited(id as u32)) {
            return Err(match code {
                Some(c) => format!("it exited with {c} before its hello (see its message above)"),
                None => "it was killed by a signal before its hello".into(),
            });
        }
    }
    Err(if stop.requested() {
        "the run was interrupted".into()
    } else {
        "no hello within the join timeout".into()
    })
}

/// Robot ids whose nodes are dead (their process is gone).
fn dead_robots(run: &RunId) -> Vec<u32> {
    let mut out = Vec::new();
    let _ = Node::<ipc::Service>::list(&run_config(run), |s| {
        if let NodeState::Dead(v) = &s {
            if let Some(id) = v.details().as_ref().and_then(|d| {
                d.name()
                    .as_str()
                    .strip_prefix("robot-")
                    .and_then(|x| x.parse().ok())
            }) {
                out.push(id);
            }
        }
        CallbackProgression::Continue
    });
    out
}

/// Bounds on what a robot can physically do in one tick.
struct Reach {
    dt: f64,
    /// Largest force from fields and repulsions (all sources at contact).
    force: f64,
    damping: f64,
    max_speed: Option<f64>,
    /// The safety filter is on.
    safety: bool,
}

impl Reach {
    fn new(model: &formation::Model, capacity: usize) -> Reach {
        let peak = |f: &dyn Fn(f64) -> f64, span: f64| {
            (0..=4000)
                .map(|k| f(span * k as f64 / 4000.0).abs())
                .fold(0.0, f64::max)
        };
        let fpf = peak(&|d| model.fpf.radial_force(d), 60.0 / model.fpf.s1);
        let rr = peak(
            &|d| model.robot_repulsion.magnitude(d),
            20.0 / model.robot_repulsion.s,
        );
        let ro = peak(
            &|d| model.obstacle_repulsion.magnitude(d),
            20.0 / model.obstacle_repulsion.s,
        );
        let force =
            fpf + rr * capacity.saturating_sub(1) as f64 + ro * model.obstacles.len() as f64;
        Reach {
            dt: model.dt,
            force,
            damping: model.damping,
            max_speed: model.robot_max_speed,
            safety: model.safety_radius.is_some(),
        }
    }

    /// Why a step from `old` to `new` is physically impossible, if it is.
    fn violation(&self, old: AgentState, va: AgentState, new: AgentState) -> Option<String> {
        // Semi-implicit Euler: the new position follows from the new velocity exactly.
        let expected = old.pos + new.vel * self.dt;
        if expected != new.pos {
            return Some(format!(
                "position jumped {:.3e} m off its own velocity",
                (expected - new.pos).norm()
            ));
        }
        if let Some(vmax) = self.max_speed {
            if new.vel.norm() > vmax * (1.0 + 1e-9) {
                return Some(format!(
                    "speed {:.4} m/s above the bound {vmax}",
                    new.vel.norm()
                ));
            }
        }
        let dv = (new.vel - old.vel).norm();
        let mut bound =
            (self.force + self.damping * (old.vel.norm() + va.vel.norm())) * self.dt * 1.01 + 1e-12;
        if self.safety {
            // The filter projects the step's velocity onto a convex set
            // that holds 0, so it moves it by at most that velocity's size.
            bound = 2.0 * bound + old.vel.norm();
        }
        (dv > bound).then(|| {
            format!(
                "velocity changed by {dv:.3e} m/s in one tick, beyond the reachable {bound:.3e}"
            )
        })
    }
}

/// What to do with one received report.
enum Verdict {
    /// The member's state at the next tick.
    Accept(AgentState),
    /// Not for this tick or this incarnation (stale): drop silently.
    Ignore,
    /// A lie: quarantine the robot.
    Reject(String),
}

#[allow(clippy::too_many_arguments)]
fn check_report(
    r: &Report,
    id: usize,
    tick: u64,
    incarnation: u64,
    hash: &[u8; 32],
    old: Option<AgentState>,
    va: AgentState,
    reach: &Reach,
) -> Verdict {
    if r.incarnation != incarnation || r.report_kind() != Some(ReportKind::Step) || r.tick <= tick {
        return Verdict::Ignore;
    }
    if r.robot as usize != id {
        return Verdict::Reject(format!(
            "report on robot {id}'s channel claims to be robot {}",
            r.robot
        ));
    }
    if r.tick != tick + 1 || r.protocol_version != PROTOCOL_VERSION || &r.scenario_hash != hash {
        return Verdict::Reject(format!("report for tick {} during tick {tick}", r.tick));
    }
    let st = AgentState {
        pos: nalgebra::Vector2::new(r.pos[0], r.pos[1]),
        vel: nalgebra::Vector2::new(r.vel[0], r.vel[1]),
    };
    if !st.pos.iter().chain(st.vel.iter()).all(|x| x.is_finite()) {
        return Verdict::Reject("non-finite position or velocity".into());
    }
    if let Some(old) = old {
        if let Some(why) = reach.violation(old, va, st) {
            return Verdict::Reject(why);
        }
    }
    Verdict::Accept(st)
}

/// `coordinator run`.
pub fn run(a: RunArgs) -> Result<i32, Failure> {
    let scenario = crate::cli::load_scenario(&a.scenario)?;
    let run = match &a.run_id {
        Some(s) => RunId::parse(s)
            .map_err(|e| Failure::new(exit::INVALID_INPUT, anyhow::anyhow!("--run-id {s}: {e}")))?,
        None => RunId::generate(),
    };
    let robot_bin = match &a.robot_bin {
        Some(p) => p.clone(),
        None => std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(|d| d.join("robot-agent")))
            .unwrap_or_else(|| PathBuf::from("robot-agent")),
    };
    if a.spawn && !robot_bin.is_file() {
        return Err(Failure::new(
            exit::INVALID_INPUT,
            anyhow::anyhow!(
                "robot-agent binary {} not found (build it, or give --robot-bin)",
                robot_bin.display()
            ),
        ));
    }
    let (model, init) = scenario
        .compile()
        .map_err(|e| Failure::new(exit::INVALID_INPUT, anyhow::anyhow!("{e}")))?;
    let faults_scheduled = !a.kill.is_empty() || !a.restart.is_empty();
    if faults_scheduled && !a.spawn {
        return Err(Failure::new(exit::INVALID_INPUT, anyhow::anyhow!("--kill needs --spawn (to kill robots started by someone else, use scripts/fault.sh)")));
    }
    let plan = formation::faults::FaultPlan {
        kills: a.kill.clone(),
        restarts: a.restart.clone(),
    };
    plan.validate(scenario.robots.count, scenario.max_ticks)
        .map_err(|e| Failure::new(exit::INVALID_INPUT, anyhow::anyhow!(e)))?;
    let mut dir = OutputDir::create(&a.out, &scenario, a.output.options(!a.no_trace))
        .map_err(crate::output_args::output_failure)?;
    let stop = crate::cli::signals::install();
    if a.spawn {
        crate::cli::signals::watch_children();
    }
    let fd_limit = raise_fd_limit();
    tracing::debug!(fd_limit, "file descriptor limit");
    // Measured: about 6.1 descriptors per robot with the futex wake-up,
    // 8.1 with iceoryx2 events (N = 256 to 2048); a run past the limit
    // would fail half-way through its start-up instead.
    let per_robot = match a.wake {
        Wake::Futex => 7,
        Wake::Events => 9,
    };
    let needed = per_robot * scenario.robots.count as u64 + 64;
    if fd_limit > 0 && fd_limit < needed {
        return Err(Failure::new(
            exit::INVALID_INPUT,
            anyhow::anyhow!(
                "robots.count = {} needs about {needed} open files in the coordinator, but its limit is {fd_limit}: raise the hard limit (ulimit -Hn, LimitNOFILE) or run fewer robots",
                scenario.robots.count
            ),
        ));
    }

    // Refuse a run id in use by a live coordinator (robots waiting for one
    // are expected); clean what a crashed run of the same id left, through
    // iceoryx2 for dead nodes, and file by file only when nothing is alive.
    let alive = live_nodes(&run);
    if alive.iter().any(|n| n == "coordinator") {
        return Err(Failure::new(
            exit::IPC,
            anyhow::anyhow!(
                "run id {run} is in use by a live coordinator; choose another --run-id"
            ),
        ));
    }
    let stale = ipc_types::remove_dead_nodes(&run);
    let removed = if alive.is_empty() {
        remove_run_leftovers(&run).unwrap_or(0)
    } else {
        0
    };
    if stale + removed > 0 {
        tracing::info!(run = %run, dead_nodes = stale, files = removed, "removed leftovers of an earlier run with this id");
    }
    if !(a.quiet || a.json) {
        eprintln!("run id: {run}");
    }

    let capacity = scenario.robots.count;
    let hash = scenario.hash();
    let services_at = Instant::now();
    let mut ports = open_ports(&run, &scenario, capacity, a.wake)?;
    if let Some(p) = &a.ready_file {
        if let Err(e) = std::fs::write(p, format!("{run}\n")) {
            shutdown(ports, None, &run);
            return Err(Failure::new(
                exit::OUTPUT,
                anyhow::anyhow!("cannot write --ready-file {}: {e}", p.display()),
            ));
        }
    }
    let mut spawned = a.spawn.then(|| Robots::new(&robot_bin, &run));
    // Spawned robots start in batches, with the announcement's connections
    // updated and hellos read in between: robots that started early get
    // the scenario at once instead of polling while all N are spawned
    // (at N = 2048, spawning all first left 591 robots without the
    // announcement after 120 s).
    const SPAWN_BATCH: u32 = 32;
    let mut next_spawn = 0u32;

    // Join.
    let join_deadline = services_at + Duration::from_secs_f64(a.join_timeout_s);
    let mut incarnation = vec![0u64; capacity];
    let mut pids = vec![0u32; capacity];
    let mut joined = BTreeSet::new();
    let mut ids = Vec::new();
    while joined.len() < capacity {
        if stop.requested() {
            break;
        }
        if Instant::now() >= join_deadline {
            let missing: Vec<String> = (0..capacity as u32)
                .filter(|i| !joined.contains(i))
                .map(|i| i.to_string())
                .collect();
            stop_unjoined(&ports, &hash, capacity);
            shutdown(ports, spawned, &run);
            return Err(Failure::new(
                exit::JOIN_TIMEOUT,
                anyhow::anyhow!(
                    "{} of {capacity} robots did not join run {run} within {} s: robots {}",
                    missing.len(),
                    a.join_timeout_s,
                    missing.join(", ")
                ),
            ));
        }
        if let Some(r) = spawned.as_mut() {
            let until = (next_spawn + SPAWN_BATCH).min(capacity as u32);
            while next_spawn < until && !stop.requested() {
                if let Err(f) = r.spawn_one(next_spawn) {
                    stop_unjoined(&ports, &hash, capacity);
                    shutdown(ports, spawned, &run);
                    return Err(f);
                }
                next_spawn += 1;
            }
            let gone = r.any_exited();
            if let Some((id, code)) = gone.first() {
                stop_unjoined(&ports, &hash, capacity);
                shutdown(ports, spawned, &run);
                return Err(Failure::new(
                    exit::JOIN_TIMEOUT,
                    anyhow::anyhow!(
                        "robot {id} exited with {code:?} before joining (see its message above)"
                    ),
                ));
            }
        }
        // History (the announcement) reaches a new subscriber only when the
        // publisher updates its connections.
        let _ = ports.announce.update_connections();
        ids.clear();
        let still_spawning = spawned.is_some() && (next_spawn as usize) < capacity;
        let wait = Duration::from_millis(if still_spawning { 1 } else { 20 });
        let _ = ports.done.timed_wait(|e| ids.push(e.id.as_value()), wait);
        for &id in &ids {
            let Some(entry) = ports.reports.get_mut(id) else {
                continue;
            };
            while let Some(r) = entry.take() {
                if r.report_kind() == Some(ReportKind::Hello)
                    && validate_report(&r, id as u32, &hash)
                {
                    incarnation[id] = r.incarnation;
                    pids[id] = r.pid;
                    if joined.insert(id as u32) {
                        tracing::debug!(robot = id, pid = r.pid, "joined");
                    }
                }
            }
        }
    }
    let join_s = services_at.elapsed().as_secs_f64();
    tracing::info!(robots = joined.len(), join_s, "robots joined");

    // The first send/notify sets up the connection to every robot, which
    // is costly at large N: do it now, outside the first tick's deadline.
    let _ = ports.snap_pub.update_connections();
    let _ = ports.tick.update_connections();

    // Tick loop.
    let mut rec = dir.recorder(&scenario, &model);
    let mut robots: Vec<Option<AgentState>> = init.robots.clone();
    let mut next: Vec<Option<AgentState>> = vec![None; capacity];
    let mut va = init.va;
    let mut planner = formation::agent::AgentPlanner::new(&model, init.route.clone(), capacity);
    let mut stall = None;
    let mut generation = 1u64;
    let mut latencies = Vec::new();
    let mut tick_starts: Vec<Instant> = Vec::new();
    let mut grid = formation::dynamics::NeighbourGrid::default();
    let mut order: Vec<(i32, i32, usize)> = Vec::with_capacity(capacity);
    let mut report_counts = vec![0u64; capacity];
    // Per robot slot: the futex page's report count last read.
    let mut reports_seen = vec![0u64; capacity];
    let mut failures: Vec<Failed> = Vec::new();
    let mut killed_at: BTreeMap<u32, (u64, Instant)> = BTreeMap::new();
    let mut shortfalls = 0;
    let mut tick = 0u64;
    let mut pending = vec![false; capacity];
    let mut removed: Vec<(usize, String)> = Vec::new();
    let reach = Reach::new(&model, capacity);
    // The longest wait for reports before the coordinator looks for dead
    // robots. Spawned ones are also seen at once by their SIGCHLD; robots
    // started by someone else are checked through /proc only after a wait
    // that ran out (and from 20 ms into the tick), so a short cycle costs
    // nothing while every robot reports in time. (It was 100 ms for those,
    // the figure their detection took.)
    let cycle = Duration::from_millis(10);
    let mut last_seen: Vec<Option<AgentState>> = vec![None; capacity];
    let mut joiners: Vec<(usize, u64, u32, Instant)> = Vec::new();
    let mut rejoins: Vec<Rejoin> = Vec::new();
    let mut progress = crate::cli::Progress::new(a.quiet || a.json, scenario.max_ticks);
    let started = Instant::now();
    let reason = 'run: loop {
        // Scheduled restarts: start the robot and wait for its hello, so the
        // rejoin happens at exactly this tick (reproducible).
        for r in a.restart.iter().filter(|r| r.tick == tick) {
            let id = r.robot as usize;
            let t = Instant::now();
            if let Some(sp) = spawned.as_mut() {
                if let Err(f) = sp.spawn_one(r.robot) {
                    shutdown(ports, spawned.take(), &run);
                    return Err(f);
                }
            }
            match wait_hello(
                &mut ports,
                spawned.as_mut(),
                id,
                &hash,
                t + Duration::from_secs_f64(a.join_timeout_s),
                &stop,
            ) {
                Ok((inc, pid)) => joiners.push((id, inc, pid, t)),
                Err(why) => tracing::warn!(
                    robot = id,
                    tick,
                    reason = %why,
                    "restarted robot not admitted"
                ),
            }
        }
        let mut waiting = Vec::new();
        for (id, inc, pid, t) in joiners.drain(..) {
            if robots[id].is_some() {
                // The hello of a new process whose predecessor is still a
                // member: it waits until the predecessor is removed.
                if inc != incarnation[id] {
                    waiting.push((id, inc, pid, t));
                }
                continue;
            }
            let Some(seen) = last_seen[id] else {
                tracing::warn!(
                    robot = id,
                    "hello from a robot never seen in this run; ignored"
                );
                continue;
            };
            robots[id] = Some(AgentState {
                pos: seen.pos,
                vel: nalgebra::Vector2::zeros(),
            });
            incarnation[id] = inc;
            pids[id] = pid;
            generation += 1;
            tracing::info!(robot = id, tick, "robot rejoined");
            rejoins.push(Rejoin {
                robot: id as u32,
                tick,
                incarnation: inc,
                join_s: t.elapsed().as_secs_f64(),
            });
        }
        joiners = waiting;
        let _ = ports.announce.update_connections();
        let snap = SliceSnapshot {
            va,
            robots: &robots,
        };
        let stop_now = if stop.requested() {
            Some(StopReason::Interrupted)
        } else if let Some(r) = stop_reason(&model, &scenario, &plan, tick, &snap) {
            Some(r)
        } else if let Some(s) = planner.observe(&model, tick, scenario.stop.goal_tolerance, &snap) {
            stall = Some(s);
            Some(StopReason::Stalled)
        } else {
            None
        };
        if let Some(r) = stop_now {
            rec.record(&model, tick, &snap);
            break r;
        }
        for k in a.kill.iter().filter(|k| k.tick == tick) {
            if let Some(r) = spawned.as_mut() {
                r.kill(k.robot);
                killed_at.insert(k.robot, (tick, Instant::now()));
                tracing::info!(robot = k.robot, tick, "killed (SIGKILL) as scheduled");
            }
        }
        let members = robots.iter().filter(|r| r.is_some()).count();
        let t0 = Instant::now();
        tick_starts.push(t0);
        if let Some(w) = &ports.wake {
            w.begin_tick(members as u32);
        }
        // With a robot-robot cut-off, the snapshot carries the members in
        // neighbour-grid order, so each robot finds its neighbours by binary
        // search instead of scanning all N slots (the same set, so the same
        // bits: `formation::dynamics::near_in_order`).
        order.clear();
        if let Some(c) = model.robot_repulsion.cutoff {
            grid.rebuild(&snap, c);
            // Cells beyond i32 (positions ~1e9 cut-offs away): no order.
            let fits = |v: i64| i32::try_from(v).is_ok();
            if grid.ranked().iter().all(|e| fits(e.0) && fits(e.1)) {
                order.extend(grid.ranked().iter().map(|e| (e.0 as i32, e.1 as i32, e.2)));
            }
        }
        if let Err(f) = publish(
            &ports,
            tick,
            SnapshotKind::Tick,
            generation,
            &hash,
            va,
            &robots,
            &incarnation,
            &order,
            Guidance {
                trail: planner.trail(),
                follow: planner.following(),
            },
            a.deadline_ms,
        ) {
            shutdown(ports, spawned.take(), &run);
            return Err(f);
        }
        match ports.wake_robots() {
            Ok(Some(n)) if n < members => {
                shortfalls += 1;
                tracing::warn!(
                    tick,
                    reached = n,
                    members,
                    "tick notification reached fewer listeners than members"
                );
            }
            Ok(_) => {}
            Err(f) => {
                shutdown(ports, spawned.take(), &run);
                return Err(f);
            }
        }
        // Recording overlaps the robots' computation.
        let summary = rec.record(&model, tick, &snap);
        progress.update(tick, summary.members, summary.deviation);
        let mut n_pending = 0;
        for (p, r) in pending.iter_mut().zip(&robots) {
            *p = r.is_some();
            n_pending += usize::from(*p);
        }
        next.fill(None);
        removed.clear();
        // The deadline counts from the notification; reports that arrived
        // are always read once more before anyone is declared failed.
        // Tick 0 may meet robots still settling in after the join: it gets
        // the join timeout as its deadline.
        let tick_deadline = if tick == 0 {
            Duration::from_secs_f64(a.join_timeout_s).max(Duration::from_millis(a.deadline_ms))
        } else {
            Duration::from_millis(a.deadline_ms)
        };
        let deadline = Instant::now() + tick_deadline;
        let liveness_at = Instant::now() + Duration::from_millis(a.deadline_ms / 2);
        let mut liveness_checked = spawned.is_some();
        let mut last_pass = false;
        let mut done_seen = 0;
        while n_pending > 0 && !last_pass {
            let now = Instant::now();
            if stop.requested() {
                break 'run StopReason::Interrupted;
            }
            ids.clear();
            let mut cycle_ran_out = false;
            if let Some(w) = &ports.wake {
                // Futex page: sleep until the last robot's report (or the
                // cycle), then read from the robots whose report count
                // moved. Hellos of rejoining robots still come as iceoryx2
                // events.
                if now >= deadline {
                    last_pass = true;
                } else if w.done() == done_seen && !stop.child_exit_pending() {
                    // SIGCHLD is let in only here: a pending one runs its
                    // handler as it is unblocked, and its nudge makes the
                    // wait return at once.
                    let done = crate::cli::signals::children_unblocked(|| {
                        w.wait_done(done_seen, (deadline - now).min(cycle))
                    });
                    // A whole cycle without any report: some member is
                    // silent (a tick that is merely slow keeps moving the
                    // count, and is not scanned).
                    cycle_ran_out = done == done_seen;
                }
                done_seen = w.done();
                for (id, p) in pending.iter().enumerate() {
                    if *p {
                        let sent = w.reports_sent(id);
                        if sent != reports_seen[id] {
                            reports_seen[id] = sent;
                            ids.push(id);
                        }
                    }
                }
                let _ = ports.done.try_wait(|e| ids.push(e.id.as_value()));
            } else if now >= deadline || stop.child_exit_pending() {
                last_pass = now >= deadline;
                let _ = ports.done.try_wait(|e| ids.push(e.id.as_value()));
            } else {
                // No nudge reaches an iceoryx2 event wait: a SIGCHLD that
                // lands between this check and the wait costs up to a cycle.
                crate::cli::signals::children_unblocked(|| {
                    if !stop.child_exit_pending() {
                        let _ = ports
                            .done
                            .timed_wait(|e| ids.push(e.id.as_value()), (deadline - now).min(cycle));
                    }
                });
            }
            for &id in &ids {
                let Some(entry) = ports.reports.get_mut(id) else {
                    continue;
                };
                while let Some(r) = entry.take() {
                    let hello = r.report_kind() == Some(ReportKind::Hello)
                        && validate_report(&r, id as u32, &hash);
                    if hello && r.incarnation != incarnation[id] {
                        // A new process of this id: of a dead robot, or of
                        // a member whose old process is gone (the new one
                        // holds the id's lock), admitted once the old one
                        // is removed, which its silence brings about.
                        if !joiners.iter().any(|j| j.0 == id && j.1 == r.incarnation) {
                            joiners.push((id, r.incarnation, r.pid, Instant::now()));
                        }
                        continue;
                    }
                    if !pending.get(id).copied().unwrap_or(false) {
                        continue;
                    }
                    match check_report(&r, id, tick, incarnation[id], &hash, robots[id], va, &reach)
                    {
                        Verdict::Accept(st) => {
                            next[id] = Some(st);
                            report_counts[id] += 1;
                            rec.note_step(tick, id, r.flags);
                        }
                        Verdict::Ignore => continue,
                        Verdict::Reject(why) => {
                            tracing::warn!(robot = id, tick, reason = %why, "report rejected; robot quarantined");
                            removed.push((id, format!("rejected: {why}")));
                        }
                    }
                    pending[id] = false;
                    n_pending -= 1;
                    // With the futex page a hello always comes with its own
                    // event, which puts the id in `ids` again: the drain can
                    // stop here, sparing a look at the 15 other entries of
                    // every robot every tick. An iceoryx2 event merges a
                    // step's and a hello's notifications into one, so the
                    // events path drains on.
                    if ports.wake.is_some() {
                        break;
                    }
                }
            }
            // A spawned robot that exited is failed at once: checked on its
            // SIGCHLD (which also cut the wait short), and when a wait
            // brought nothing. Checking only the latter was two wait cycles
            // after a kill with the futex page (about 20 ms), since the
            // first timed-out wait also brings the other robots' reports.
            // Robots found dead here never report: `silent`.
            let mut silent = 0u32;
            if let Some(r) = spawned
                .as_mut()
                .filter(|_| stop.child_exited() || ids.is_empty())
            {
                for (id, p) in pending.iter_mut().enumerate() {
                    if *p {
                        if let Some(code) = r.exited(id as u32) {
                            let what = code
                                .map(|c| format!("exited with {c}"))
                                .unwrap_or_else(|| "killed by a signal".into());
                            removed.push((id, what));
                            *p = false;
                            n_pending -= 1;
                            silent += 1;
                        }
                    }
                }
            }
            // Robots started by someone else: one liveness check half-way to the deadline.
            // Robots on this host: a vanished (or zombie) process is dead now.
            if spawned.is_none()
                && (ids.is_empty() || cycle_ran_out)
                && n_pending > 0
                && t0.elapsed() >= Duration::from_millis(20)
            {
                for (id, p) in pending.iter_mut().enumerate() {
                    if *p && pids[id] != 0 && !process_alive(pids[id]) {
                        removed.push((id, "process died".into()));
                        *p = false;
                        n_pending -= 1;
                        silent += 1;
                    }
                }
            }
            if !liveness_checked && n_pending > 0 && Instant::now() >= liveness_at {
                liveness_checked = true;
                for id in dead_robots(&run) {
                    if pending.get(id as usize).copied().unwrap_or(false) {
                        removed.push((id as usize, "process died".into()));
                        pending[id as usize] = false;
                        n_pending -= 1;
                        silent += 1;
                    }
                }
            }
            if let Some(w) = ports.wake.as_ref().filter(|_| silent > 0) {
                w.lower_expected(silent);
            }
        }
        latencies.push(t0.elapsed().as_secs_f64() * 1e6);
        for (id, p) in pending.iter().enumerate() {
            if *p {
                removed.push((id, format!("missed the {} ms deadline", a.deadline_ms)));
            }
        }
        for (id, cause) in &removed {
            let id = *id;
            next[id] = None;
            last_seen[id] = robots[id];
            let (kill_tick, since) = match killed_at.remove(&(id as u32)) {
                Some((k, at)) => (Some(k), at),
                None => (None, t0),
            };
            let detect_ms = since.elapsed().as_secs_f64() * 1e3;
            tracing::warn!(robot = id, tick, detect_ms, cause = %cause, "robot failed; removed from the membership");
            failures.push(Failed {
                robot: id as u32,
                tick: kill_tick,
                detected_tick: tick,
                detect_ms,
                cause: cause.clone(),
                reformation_ticks: None,
            });
            generation += 1;
        }
        if !removed.is_empty() {
            // What the dead processes left in shared memory goes now, so a
            // restarted robot of the same id finds its service free.
            let n = ipc_types::remove_dead_nodes(&run);
            tracing::debug!(dead_nodes = n, "cleaned up dead nodes");
        }
        if let Err(e) = dir.checkpoint_due(&mut rec, !removed.is_empty()) {
            tracing::warn!(tick, "metrics.json checkpoint not written: {e}");
        }
        va = planner.step(&model, &snap);
        std::mem::swap(&mut robots, &mut next);
        tick += 1;
    };
    let wall = started.elapsed().as_secs_f64();
    progress.finish();

    // End of run: tell the robots, reap, clean.
    let _ = publish(
        &ports,
        tick,
        SnapshotKind::Stop,
        generation,
        &hash,
        va,
        &robots,
        &incarnation,
        &[],
        Guidance::default(),
        a.deadline_ms,
    );
    let _ = ports.wake_robots();
    let robot_exit_codes = shutdown(ports, spawned.take(), &run);
    let mut metrics = rec
        .finish(reason.as_str(), wall)
        .map_err(|e| Failure::new(exit::OUTPUT, e))?;
    metrics.route = planner.metrics();
    metrics.stall = stall;
    for f in &mut failures {
        f.reformation_ticks = metrics
            .membership
            .iter()
            .find(|c| c.tick == f.detected_tick + 1)
            .and_then(|c| c.reformation_ticks);
    }
    let runtime = RuntimeMetrics {
        run_id: run.to_string(),
        wake: Some(a.wake),
        spawned: if a.spawn { capacity } else { 0 },
        join_s,
        tick_latency_us: Latency::of(&mut latencies),
        windowed_ticks_per_second: WindowedRate::of(&tick_starts, RATE_WINDOW),
        reports: report_counts
            .iter()
            .enumerate()
            .map(|(i, c)| (i.to_string(), *c))
            .collect(),
        failures,
        rejoins,
        notify_shortfalls: shortfalls,
        robot_exit_codes,
    };
    let mut value = serde_json::to_value(&metrics).unwrap_or_default();
    value["runtime"] = serde_json::to_value(&runtime).unwrap_or_default();
    let path = dir
        .write_metrics(&value)
        .map_err(|e| Failure::new(exit::OUTPUT, e))?;
    if a.json {
        println!("{value}");
    } else if !a.quiet {
        crate::cli::print_summary(&metrics, &a.out);
        println!(
            "  runtime: run {run}, join {:.3} s, tick latency p50 {:.0} us p99 {:.0} us, failures {}",
            runtime.join_s,
            runtime.tick_latency_us.p50,
            runtime.tick_latency_us.p99,
            runtime.failures.len()
        );
    }
    tracing::debug!(path = %path.display(), digest = %metrics.trace_digest, hash = %hex(&hash), "metrics written");
    let interrupted = reason == StopReason::Interrupted;
    crate::cli::after_run_outputs(&a.out, !a.no_trace, !a.no_plots, interrupted);
    Ok(match reason {
        StopReason::Interrupted => stop.exit_code(),
        StopReason::Stalled => exit::STALLED,
        StopReason::NoMembers => exit::NO_MEMBERS,
        _ => exit::OK,
    })
}

#[allow(clippy::too_many_arguments)]
fn publish(
    ports: &Ports,
    tick: u64,
    kind: SnapshotKind,
    generation: u64,
    hash: &[u8; 32],
    va: AgentState,
    robots: &[Option<AgentState>],
    incarnation: &[u64],
    order: &[(i32, i32, usize)],
    guide: Guidance,
    deadline_ms: u64,
) -> Result<(), Failure> {
    let mut sample = ports
        .snap_pub
        .loan_slice_uninit(robots.len())
        .map_err(ipc_err("loan snapshot"))?;
    *sample.user_header_mut() = SnapshotHeader {
        protocol_version: PROTOCOL_VERSION,
        kind: kind.as_u32(),
        tick,
        generation,
        scenario_hash: *hash,
        capacity: robots.len() as u32,
        members: robots.iter().filter(|r| r.is_some()).count() as u32,
        va_pos: [va.pos.x, va.pos.y],
        va_vel: [va.vel.x, va.vel.y],
        deadline_ms: deadline_ms.min(u32::MAX as u64) as u32,
        ordered: order.len() as u32,
        trail: trail_array(guide.trail),
        trail_len: guide.trail.len().min(TRAIL_LEN) as u32,
        _reserved: 0,
    };
    let sample = sample.write_from_fn(|i| {
        let (order_cell, order) = order
            .get(i)
            .map_or(([0, 0], 0), |&(x, y, o)| ([x, y], o as u32));
        match robots[i] {
            Some(s) => RobotSlot {
                id: i as u32,
                status: SlotStatus::Member.as_u32(),
                incarnation: incarnation[i],
                pos: [s.pos.x, s.pos.y],
                vel: [s.vel.x, s.vel.y],
                order,
                order_cell,
                follow: u32::from(guide.follow.get(i).copied().unwrap_or(false)),
            },
            None => RobotSlot {
                id: i as u32,
                status: SlotStatus::Vacant.as_u32(),
                order,
                order_cell,
                ..Default::default()
            },
        }
    });
    sample.send().map_err(ipc_err("send snapshot"))?;
    Ok(())
}

/// What a snapshot tells robots that fall behind: the agent's trail, and
/// which robots are to follow it although they see the agent.
#[derive(Debug, Clone, Copy, Default)]
struct Guidance<'a> {
    trail: &'a [nalgebra::Vector2<f64>],
    follow: &'a [bool],
}

/// The trail's points in the header's fixed array (unused entries zero).
fn trail_array(trail: &[nalgebra::Vector2<f64>]) -> [[f64; 2]; TRAIL_LEN] {
    let mut out = [[0.0; 2]; TRAIL_LEN];
    for (o, p) in out.iter_mut().zip(trail) {
        *o = [p.x, p.y];
    }
    out
}

// The trail a snapshot carries is the planner's.
const _: () = assert!(TRAIL_LEN == formation::agent::TRAIL_LEN);

/// Tells the robots that joined so far to stop (a stop snapshot with no
/// members, and a wake-up) when the run ends before its first tick.
fn stop_unjoined(ports: &Ports, hash: &[u8; 32], capacity: usize) {
    let _ = publish(
        ports,
        0,
        SnapshotKind::Stop,
        0,
        hash,
        AgentState::default(),
        &vec![None; capacity],
        &vec![0; capacity],
        &[],
        Guidance::default(),
        0,
    );
    let _ = ports.wake_robots();
}

/// Ends the run: reaps spawned robots, waits (briefly) for the others'
/// nodes to go, drops the coordinator's ports, removes what is left.
fn shutdown(ports: Ports, spawned: Option<Robots>, run: &RunId) -> BTreeMap<String, Option<i32>> {
    let codes = spawned
        .map(|r| r.reap(Duration::from_secs(10)))
        .unwrap_or_default();
    let end = Instant::now() + Duration::from_secs(5);
    while live_nodes(run).len() > 1 && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(ports);
    // Everything of the run goes at once: no per-dead-node cleanup first
    // (iceoryx2's visits every service per node: at N = 2048 with 591 dead
    // robots it ran for minutes).
    if let Err(e) = remove_run_leftovers(run) {
        tracing::warn!(error = %e, "could not remove the run's leftovers");
    }
    codes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windowed_rate_is_the_median_over_whole_windows() {
        let t0 = Instant::now();
        // 10 ticks of 10 ms, then 10 of 20 ms, then 10 of 5 ms, then 3 more.
        let mut starts = vec![t0];
        for step_ms in [10u64; 10]
            .iter()
            .chain(&[20; 10])
            .chain(&[5; 10])
            .chain(&[1; 3])
        {
            let last = *starts.last().expect("non-empty");
            starts.push(last + Duration::from_millis(*step_ms));
        }
        let r = WindowedRate::of(&starts, 10);
        assert_eq!((r.window, r.windows), (10, 3));
        let near = |a: Option<f64>, b: f64| (a.expect("a rate") - b).abs() < 1e-6;
        assert!(near(r.median, 100.0), "{r:?}");
        assert!(near(r.min, 50.0) && near(r.max, 200.0), "{r:?}");
        assert_eq!(WindowedRate::of(&starts[..5], 10).median, None);
    }
}
