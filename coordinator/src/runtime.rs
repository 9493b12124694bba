//! `coordinator run`: the multi-process runtime. The coordinator plans the
//! virtual agent and publishes one snapshot per tick; every robot is its
//! own process (the `robot-agent` crate) that reads the snapshot in place,
//! computes its own step and reports it. `docs/architecture.md` has the
//! tick protocol; [`crate::session`] runs it.
//!
//! This module turns the command line into a checked [`RunConfig`] and
//! runs it: [`run`] owns the planner and the recorder, the session owns
//! the transport, the robot processes and the membership.

use crate::exit;
use crate::failure::Failure;
use crate::run_metrics::{Latency, RuntimeMetrics, WindowedRate, RATE_WINDOW};
use crate::session::{Interrupted, Session};
use crate::signals;
use formation::agent::AgentPlanner;
use formation::faults::FaultPlan;
use formation::metrics::{Metrics, Recorder};
use formation::sim::{stop_reason, OutputDir, OutputOptions, StopReason};
use formation::{AgentState, Model, Scenario};
use ipc_types::common::TransportKind;
use ipc_types::wake::WakeMode;
use ipc_types::RunId;
use plots::live::Live;
use runtime::iox::Iceoryx2Coordinator;
use runtime::zn::ZenohCoordinator;
use runtime::{Announcement, CoordinatorLink};
use serde::Serialize;
use std::path::PathBuf;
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
    /// With --spawn: start every robot with an exec of its own, instead of
    /// forking it from one robot zygote that has compiled the scenario.
    #[arg(long, requires = "spawn")]
    pub spawn_exec: bool,
    /// How long to wait for every robot to join (s).
    #[arg(long, default_value_t = 60.0, value_parser = ipc_types::common::positive_seconds)]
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
    /// How the robots are reached: `iceoryx2` (shared memory, every robot
    /// on this host) or `zenoh` (TCP; robots on any host connect to `--listen`).
    #[arg(long, value_enum, default_value_t = TransportKind::Iceoryx2)]
    pub transport: TransportKind,
    /// With `--transport zenoh`: the endpoint this coordinator's Zenoh
    /// router listens on (`tcp/0.0.0.0:PORT` for robots on other hosts).
    #[arg(long, default_value = runtime::zn::DEFAULT_ENDPOINT, value_name = "tcp/ADDR:PORT")]
    pub listen: String,
    /// With `--transport zenoh`: a Zenoh configuration file for anything
    /// else (TLS, access control); the flags above are applied on top.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// `--live`, `--live-wait-client`.
    #[command(flatten)]
    pub live: crate::live_args::LiveArgs,
}

/// How a run reaches its robots.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transport {
    /// iceoryx2 shared memory on this host.
    Iceoryx2,
    /// Zenoh over TCP: a router on `listen`.
    Zenoh {
        /// The endpoint listened on.
        listen: String,
        /// A Zenoh configuration file.
        config: Option<PathBuf>,
    },
}

impl Transport {
    /// Its name in `metrics.json`.
    pub fn name(&self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Zenoh { .. } => "zenoh",
        }
    }

    /// The arguments a spawned robot-agent needs to reach this coordinator.
    pub fn robot_args(&self) -> Vec<String> {
        match self {
            Transport::Iceoryx2 => Vec::new(),
            Transport::Zenoh { listen, config } => {
                // A router listening on every interface is reached on loopback.
                let connect = listen.replace("/0.0.0.0:", "/127.0.0.1:");
                let mut args = vec![
                    "--transport".into(),
                    "zenoh".into(),
                    "--connect".into(),
                    connect,
                ];
                if let Some(c) = config {
                    args.extend(["--zenoh-config".into(), c.display().to_string()]);
                }
                args
            }
        }
    }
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

/// A checked `coordinator run`: everything the run needs, and nothing of
/// the command line.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// The validated scenario.
    pub scenario: Scenario,
    /// The output directory.
    pub out: PathBuf,
    /// The run's id.
    pub run: RunId,
    /// The robot-agent binary to spawn the robots from (`None`: robots are
    /// started by someone else).
    pub robot_bin: Option<PathBuf>,
    /// With `robot_bin`: start every robot with its own exec (no zygote).
    pub spawn_exec: bool,
    /// How long robots have to join (and a restarted robot to say hello).
    pub join_timeout: Duration,
    /// How long a member has to report in one tick.
    pub deadline: Duration,
    /// How the output directory is written: `trace.csv` or not
    /// (`--no-trace`), `--force`, `--trace-every`, `--max-output-gb`.
    pub output: OutputOptions,
    /// Scheduled kills and restarts (with spawned robots only).
    pub plan: FaultPlan,
    /// A file to write the run id into once the services are up.
    pub ready_file: Option<PathBuf>,
    /// How robots are woken (iceoryx2).
    pub wake: Wake,
    /// How robots are reached.
    pub transport: Transport,
    /// No progress line.
    pub quiet: bool,
    /// The live view (`--live`, `--live-wait-client`).
    pub live: crate::live_args::LiveArgs,
}

fn invalid(e: impl std::fmt::Display) -> Failure {
    Failure::new(exit::INVALID_INPUT, anyhow::anyhow!("{e}"))
}

/// A `--run-id` value, or the error that names the flag and the rule.
pub(crate) fn parse_run_id(s: &str) -> Result<RunId, Failure> {
    RunId::parse(s).map_err(|e| invalid(format!("--run-id {s}: {e}")))
}

impl RunArgs {
    /// The checked configuration of these arguments, with `scenario` loaded.
    pub fn config(&self, scenario: Scenario) -> Result<RunConfig, Failure> {
        let run = match &self.run_id {
            Some(s) => parse_run_id(s)?,
            None => RunId::generate(),
        };
        let robot_bin = self.spawn.then(|| self.robot_bin()).transpose()?;
        let faults = !self.kill.is_empty() || !self.restart.is_empty();
        if faults && !self.spawn {
            return Err(invalid("--kill needs --spawn (to kill robots started by someone else, use scripts/fault.sh)"));
        }
        let plan = FaultPlan {
            kills: self.kill.clone(),
            restarts: self.restart.clone(),
        };
        plan.validate(scenario.robots.count, scenario.max_ticks)
            .map_err(invalid)?;
        if self.transport == TransportKind::Zenoh {
            runtime::zn::check_endpoint("--listen", &self.listen).map_err(invalid)?;
        }
        Ok(RunConfig {
            scenario,
            out: self.out.clone(),
            run,
            robot_bin,
            spawn_exec: self.spawn_exec,
            join_timeout: Duration::from_secs_f64(self.join_timeout_s),
            deadline: Duration::from_millis(self.deadline_ms),
            output: self.output.options(!self.no_trace),
            plan,
            ready_file: self.ready_file.clone(),
            wake: self.wake,
            transport: match self.transport {
                TransportKind::Iceoryx2 => Transport::Iceoryx2,
                TransportKind::Zenoh => Transport::Zenoh {
                    listen: self.listen.clone(),
                    config: self.zenoh_config.clone(),
                },
            },
            quiet: self.quiet || self.json,
            live: self.live.clone(),
        })
    }

    fn robot_bin(&self) -> Result<PathBuf, Failure> {
        let bin = match &self.robot_bin {
            Some(p) => p.clone(),
            None => std::env::current_exe()
                .ok()
                .and_then(|p| p.parent().map(|d| d.join("robot-agent")))
                .unwrap_or_else(|| PathBuf::from("robot-agent")),
        };
        if !bin.is_file() {
            return Err(invalid(format!(
                "robot-agent binary {} not found (build it, or give --robot-bin)",
                bin.display()
            )));
        }
        Ok(bin)
    }
}

/// What a finished run hands back to the command line.
#[derive(Debug)]
pub struct RunOutcome {
    /// The formation's metrics.
    pub metrics: Metrics,
    /// The runtime's own figures.
    pub runtime: RuntimeMetrics,
    /// Both, as written into `metrics.json`.
    pub value: serde_json::Value,
    /// Why the run stopped.
    pub reason: StopReason,
}

impl RunOutcome {
    /// The exit code of this outcome (`interrupted`: the signal's).
    pub fn exit_code(&self) -> i32 {
        match self.reason {
            StopReason::Interrupted => signals::Stop.exit_code(),
            StopReason::Stalled => exit::STALLED,
            StopReason::NoMembers => exit::NO_MEMBERS,
            _ => exit::OK,
        }
    }
}

/// Refuses a run whose robots need more open files than the limit allows.
fn check_fd_limit(cfg: &RunConfig) -> Result<(), Failure> {
    // Measured: 3 descriptors per robot with the futex wake-up (797 at
    // N = 256, 3101 at N = 1024), 5 with iceoryx2 events (1309 at N = 256),
    // plus a few dozen of the coordinator's own (docs/performance.md); a
    // run past the limit would fail half-way through its start-up instead.
    let per_robot = match cfg.wake {
        Wake::Futex => 3,
        Wake::Events => 5,
    };
    let n = cfg.scenario.robots.count;
    let needed = per_robot * n as u64 + 256;
    let Some(limit) = ipc_types::common::raise_fd_limit() else {
        return Ok(());
    };
    tracing::debug!(
        soft = limit.soft,
        hard = limit.hard,
        needed,
        "file descriptor limit"
    );
    if limit.soft >= needed {
        return Ok(());
    }
    let fix = if limit.hard < needed {
        "raise the hard limit (ulimit -Hn, LimitNOFILE)".to_string()
    } else {
        format!(
            "the kernel refused to raise it to the hard limit {} (see sysctl fs.nr_open)",
            limit.hard
        )
    };
    Err(invalid(format!(
        "robots.count = {n} needs about {needed} open files in the coordinator, but its limit is {}: {fix}, or run fewer robots",
        limit.soft
    )))
}

/// Opens the iceoryx2 transport of `cfg`'s run, after cleaning what a
/// crashed run of the same id left.
fn open_iceoryx2(cfg: &RunConfig) -> Result<Iceoryx2Coordinator, Failure> {
    let ipc = |e| Failure::new(exit::IPC, e);
    let left = Iceoryx2Coordinator::prepare(&cfg.run).map_err(ipc)?;
    if left.dead_nodes + left.files > 0 {
        tracing::info!(run = %cfg.run, dead_nodes = left.dead_nodes, files = left.files, "removed leftovers of an earlier run with this id");
    }
    let announcement = cfg.announcement();
    let capacity = cfg.scenario.robots.count;
    Iceoryx2Coordinator::open(&cfg.run, capacity, cfg.wake.mode(), &announcement).map_err(ipc)
}

impl RunConfig {
    /// What this run's coordinator announces to its robots (over the
    /// transport, and to the robot zygote).
    pub fn announcement(&self) -> Announcement {
        Announcement {
            scenario: self.scenario.canonical_json(),
            scenario_hash: self.scenario.hash(),
            coordinator_pid: std::process::id(),
            wake: self.wake.mode() as u32,
        }
    }
}

/// Opens the Zenoh transport of `cfg`'s run: a router on `listen`.
fn open_zenoh(
    cfg: &RunConfig,
    listen: &str,
    config: Option<&std::path::Path>,
) -> Result<ZenohCoordinator, Failure> {
    let announcement = cfg.announcement();
    let capacity = cfg.scenario.robots.count;
    ZenohCoordinator::open(&cfg.run, capacity, listen, config, &announcement)
        .map_err(|e| Failure::new(exit::IPC, e))
}

/// Writes `--ready-file` (the run id), once the run's services are up.
fn write_ready_file(cfg: &RunConfig) -> Result<(), Failure> {
    let Some(p) = &cfg.ready_file else {
        return Ok(());
    };
    std::fs::write(p, format!("{}\n", cfg.run)).map_err(|e| {
        Failure::new(
            exit::OUTPUT,
            anyhow::anyhow!("cannot write --ready-file {}: {e}", p.display()),
        )
    })
}

/// `coordinator run`: the whole multi-process run of `cfg`.
pub fn run(cfg: &RunConfig) -> Result<RunOutcome, Failure> {
    let (model, init) = cfg.scenario.compile().map_err(invalid)?;
    let dir = OutputDir::create(&cfg.out, &cfg.scenario, cfg.output)
        .map_err(crate::output_args::output_failure)?;
    signals::install();
    if cfg.robot_bin.is_some() {
        signals::watch_children();
    }
    check_fd_limit(cfg)?;
    // Before the robots: a viewer waited for sees the run from its start.
    let live = cfg.live.start(&cfg.scenario)?;
    if !cfg.quiet {
        eprintln!("run id: {}", cfg.run);
    }
    let services_at = Instant::now();
    match &cfg.transport {
        Transport::Iceoryx2 => {
            let link = open_iceoryx2(cfg)?;
            run_over(cfg, link, &model, &init, dir, services_at, live)
        }
        Transport::Zenoh { listen, config } => {
            let link = open_zenoh(cfg, listen, config.as_deref())?;
            run_over(cfg, link, &model, &init, dir, services_at, live)
        }
    }
}

/// The run of `cfg` over an open `link`: join, ticks, end, metrics.
fn run_over<L: CoordinatorLink>(
    cfg: &RunConfig,
    link: L,
    model: &Model,
    init: &formation::scenario::InitialState,
    mut dir: OutputDir,
    services_at: Instant,
    mut live: Option<Live>,
) -> Result<RunOutcome, Failure> {
    let mut session = Session::new(cfg, link, model, &init.robots, signals::Stop);
    write_ready_file(cfg)?;
    session.join(services_at)?;
    let mut rec = dir.recorder(&cfg.scenario, model);
    let mut planner = AgentPlanner::new(model, init.route.clone(), cfg.scenario.robots.count);
    let started = Instant::now();
    let end = tick_loop(
        &mut session,
        model,
        &mut planner,
        &mut rec,
        &mut dir,
        init.va,
        live.as_mut(),
    )?;
    let wall = started.elapsed().as_secs_f64();
    if let Some(l) = live {
        l.finish(end.reason.as_str());
    }
    let figures = std::mem::take(&mut session.figures);
    let codes = session.finish(end.tick, end.va);
    let mut metrics = rec
        .finish(end.reason.as_str(), wall)
        .map_err(|e| Failure::new(exit::OUTPUT, e))?;
    metrics.route = planner.metrics();
    metrics.shape = Some(planner.shape_metrics().clone());
    metrics.stall = end.stall;
    let latency = Latency::of(&mut figures.latencies.clone());
    let runtime = runtime_metrics(cfg, &figures, codes, &metrics, latency);
    let mut value = serde_json::to_value(&metrics).unwrap_or_default();
    value["runtime"] = serde_json::to_value(&runtime).unwrap_or_default();
    let path = dir
        .write_metrics(&value)
        .map_err(|e| Failure::new(exit::OUTPUT, e))?;
    tracing::debug!(path = %path.display(), digest = %metrics.trace_digest, "metrics written");
    Ok(RunOutcome {
        metrics,
        runtime,
        value,
        reason: end.reason,
    })
}

/// The runtime's figures of a finished run, with each failure's
/// re-formation time taken from the formation's metrics.
/// Also what a checkpoint writes, with the figures so far and no exit
/// codes yet ([`CheckpointLatency`]).
fn runtime_metrics(
    cfg: &RunConfig,
    figures: &crate::session::SessionFigures,
    codes: std::collections::BTreeMap<String, Option<i32>>,
    metrics: &Metrics,
    tick_latency_us: Latency,
) -> RuntimeMetrics {
    let mut failures = figures.failures.clone();
    for f in &mut failures {
        f.reformation_ticks = metrics
            .membership
            .iter()
            .find(|c| c.tick == f.detected_tick + 1)
            .and_then(|c| c.reformation_ticks);
    }
    RuntimeMetrics {
        run_id: cfg.run.to_string(),
        transport: cfg.transport.name(),
        wake: matches!(cfg.transport, Transport::Iceoryx2).then_some(cfg.wake),
        spawned: if cfg.robot_bin.is_some() {
            cfg.scenario.robots.count
        } else {
            0
        },
        forked: figures.forked,
        join_s: figures.join_s,
        tick_latency_us,
        windowed_ticks_per_second: WindowedRate::of(&figures.tick_starts, RATE_WINDOW),
        reports: (figures.report_counts.iter().enumerate())
            .map(|(i, c)| (i.to_string(), *c))
            .collect(),
        failures,
        rejoins: figures.rejoins.clone(),
        notify_shortfalls: figures.shortfalls,
        robot_exit_codes: codes,
    }
}

/// The tick latencies' percentiles for checkpoints, ranked again only
/// once the ticks have doubled since: ranking them all every second would
/// cost O(n log n) each time (about 30 ms at a million ticks, 450 ms at
/// ten million), this costs O(n log n) over the whole run, and a
/// checkpoint's percentiles cover at least half its ticks.
#[derive(Default)]
struct CheckpointLatency {
    ranked: usize,
    latency: Latency,
}

impl CheckpointLatency {
    fn of(&mut self, samples: &[f64]) -> Latency {
        if samples.len() >= 2 * self.ranked.max(1) {
            self.latency = Latency::of(&mut samples.to_vec());
            self.ranked = samples.len();
        }
        self.latency
    }
}

/// Where the tick loop ended.
struct End {
    tick: u64,
    va: AgentState,
    reason: StopReason,
    stall: Option<formation::agent::Stall>,
}

/// The lock-step ticks, until a stop reason.
fn tick_loop<L: CoordinatorLink>(
    s: &mut Session<'_, L>,
    model: &Model,
    planner: &mut AgentPlanner,
    rec: &mut Recorder,
    dir: &mut OutputDir,
    mut va: AgentState,
    mut live: Option<&mut Live>,
) -> Result<End, Failure> {
    let cfg = s.config();
    let mut progress = crate::progress::Progress::new(cfg.quiet, cfg.scenario.max_ticks);
    let stop = signals::install();
    let mut tick = 0u64;
    let mut stall = None;
    let mut checkpoint_latency = CheckpointLatency::default();
    let reason = loop {
        s.admit(tick)?;
        let plain = s.snapshot(va);
        let snap = planner.shaped(&plain);
        let stop_now = if stop.requested() {
            Some(StopReason::Interrupted)
        } else if let Some(r) = stop_reason(model, &cfg.scenario, &cfg.plan, tick, &snap) {
            Some(r)
        } else {
            let tol = cfg.scenario.stop.goal_tolerance;
            stall = planner.observe(model, tick, tol, &plain);
            stall.is_some().then_some(StopReason::Stalled)
        };
        if let Some(r) = stop_now {
            rec.record(model, tick, &snap);
            break r;
        }
        if let Some(l) = live.as_deref_mut() {
            l.keep_pace(tick);
        }
        let t0 = s.begin_tick(tick, va, planner, model)?;
        // Recording overlaps the robots' computation.
        let summary = rec.record(model, tick, &planner.shaped(&s.snapshot(va)));
        progress.update(tick, summary.members, summary.deviation);
        if let Some(l) = live.as_deref_mut() {
            l.tick(tick, &s.snapshot(va), &summary, planner.replans());
        }
        let failures = s.figures.failures.len();
        if let Err(Interrupted) = s.collect(tick, va, t0, rec) {
            break StopReason::Interrupted;
        }
        if let Some(l) = live.as_deref() {
            for f in &s.figures.failures[failures..] {
                let text = format!(
                    "robot {} failed in tick {}: {}",
                    f.robot, f.detected_tick, f.cause
                );
                l.event(tick, plots::Level::Error, text);
            }
        }
        // Every second, and at each member removed (a failure event).
        let event = s.figures.failures.len() != failures;
        let runtime = |m: &Metrics| {
            let latency = checkpoint_latency.of(&s.figures.latencies);
            let r = runtime_metrics(cfg, &s.figures, Default::default(), m, latency);
            Some(("runtime", serde_json::to_value(&r).unwrap_or_default()))
        };
        if let Err(e) = dir.checkpoint_due_with(rec, event, runtime) {
            tracing::warn!(tick, "metrics.json checkpoint not written: {e}");
        }
        va = planner.step(model, &s.snapshot(va));
        s.advance();
        tick += 1;
    };
    progress.finish();
    Ok(End {
        tick,
        va,
        reason,
        stall,
    })
}
