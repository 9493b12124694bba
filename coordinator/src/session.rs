//! One multi-process run, as the coordinator holds it: the transport link,
//! the robot processes it spawned, and the membership roster.
//!
//! [`Session::join`] waits for every robot's hello; then per tick
//! [`Session::admit`] (restarts and rejoins), [`Session::begin_tick`]
//! (kills, the snapshot, the wake-up) and [`Session::collect`] (reports,
//! failures); [`Session::finish`] ends the run. Dropping a session that
//! did not finish ends it too (robots told to stop, reaped, files removed).
//!
//! The tick protocol written here is the transport's user: it knows
//! nothing of shared memory or sockets ([`runtime::CoordinatorLink`]).

use crate::admission::{Admission, Expect, Verdict};
use crate::exit;
use crate::failure::Failure;
use crate::liveness::{self, exit_text, Pass, Probe, Watch};
use crate::run_metrics::{Failed, Rejoin};
use crate::runtime::RunConfig;
use crate::signals::{self, Stop};
use crate::supervisor::Supervisor;
use formation::agent::AgentPlanner;
use formation::dynamics::SliceSnapshot;
use formation::metrics::Recorder;
use formation::roster::{RejoinError, Roster};
use formation::{AgentState, Model};
use ipc_types::SnapshotKind;
use runtime::{CoordinatorLink, GridOrder, SnapshotOut, TransportError};
use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

/// Spawned robots start in batches, with the announcement's connections
/// updated and hellos read in between: robots started with an exec get
/// the scenario at once instead of polling while all N are spawned (at
/// N = 2048, spawning all first left 591 robots without the announcement
/// after 120 s), and the hellos of forked ones are taken as they come.
const SPAWN_BATCH: u32 = 32;

/// The longest wait for reports before the coordinator looks for dead
/// robots. Spawned ones are also seen at once by their SIGCHLD; robots
/// started by someone else are checked only after a wait that ran out
/// (and from [`FOREIGN_CHECK_AFTER`] into the tick), so a short cycle
/// costs nothing while every robot reports in time.
const CYCLE: Duration = Duration::from_millis(10);

/// The run was interrupted (SIGINT or SIGTERM) while collecting.
#[derive(Debug, Clone, Copy)]
pub struct Interrupted;

/// A robot process that said hello and waits to be admitted.
#[derive(Debug, Clone, Copy)]
struct Joiner {
    id: usize,
    incarnation: u64,
    pid: u32,
    since: Instant,
}

/// The members as the coordinator holds them: the roster (by the rules
/// the reference simulator keeps too) and each member's process, with what
/// stamps every snapshot of the run.
#[derive(Debug)]
struct Members {
    roster: Roster,
    /// The incarnation each member said hello with.
    incarnation: Vec<u64>,
    /// The process each member said hello from.
    pids: Vec<u32>,
    /// The announced scenario's hash.
    hash: [u8; 32],
    /// The tick deadline robots are held to.
    deadline_ms: u64,
}

impl Members {
    /// Snapshot `tick` of the current members, without a neighbour order,
    /// trail or guidance (a tick's snapshot adds them).
    fn snapshot(&self, tick: u64, kind: SnapshotKind, va: AgentState) -> SnapshotOut<'_> {
        SnapshotOut {
            tick,
            kind,
            generation: self.roster.generation(),
            hash: &self.hash,
            va,
            robots: self.roster.states(),
            incarnation: &self.incarnation,
            order: &[],
            trail: &[],
            follow: &[],
            shape: formation::shape::ShapeFrame::RING,
            deadline_ms: self.deadline_ms,
        }
    }
}

/// What a session measured, for `metrics.json`.
#[derive(Debug, Default)]
pub struct SessionFigures {
    /// Seconds from the services' creation until every robot had joined.
    pub join_s: f64,
    /// Per tick: publication to last report (us).
    pub latencies: Vec<f64>,
    /// When each tick began.
    pub tick_starts: Vec<Instant>,
    /// Step reports accepted per robot.
    pub report_counts: Vec<u64>,
    /// Robots removed from the membership.
    pub failures: Vec<Failed>,
    /// Robots admitted again.
    pub rejoins: Vec<Rejoin>,
    /// Ticks whose notification reached fewer listeners than members.
    pub shortfalls: u64,
    /// Robot processes forked by the robot zygote (`--spawn`).
    pub forked: usize,
}

/// One multi-process run over transport `L`.
pub struct Session<'c, L: CoordinatorLink> {
    cfg: &'c RunConfig,
    link: Option<L>,
    spawned: Option<Supervisor>,
    stop: Stop,
    admission: Admission,
    members: Members,
    joiners: Vec<Joiner>,
    joined: bool,
    order: GridOrder,
    killed_at: BTreeMap<u32, (u64, Instant)>,
    pending: Vec<bool>,
    removed: Vec<(usize, String)>,
    ids: Vec<usize>,
    /// What was measured.
    pub figures: SessionFigures,
}

fn transport_failure(e: TransportError) -> Failure {
    Failure::new(exit::IPC, e)
}

impl<'c, L: CoordinatorLink> Session<'c, L> {
    /// A session over `link` (open, announced) for `cfg`, whose robots start
    /// at `start`.
    pub fn new(
        cfg: &'c RunConfig,
        link: L,
        model: &Model,
        start: &[Option<AgentState>],
        stop: Stop,
    ) -> Session<'c, L> {
        let capacity = cfg.scenario.robots.count;
        let hash = cfg.scenario.hash();
        Session {
            cfg,
            link: Some(link),
            spawned: cfg.robot_bin.as_deref().map(|bin| {
                let zygote = (!cfg.spawn_exec).then(|| cfg.announcement());
                Supervisor::new(bin, &cfg.run, cfg.transport.robot_args(), zygote)
            }),
            stop,
            admission: Admission::new(hash, model, capacity),
            members: Members {
                roster: Roster::new(start.to_vec()),
                incarnation: vec![0; capacity],
                pids: vec![0; capacity],
                hash,
                deadline_ms: cfg.deadline.as_millis() as u64,
            },
            joiners: Vec::new(),
            joined: false,
            order: GridOrder::default(),
            killed_at: BTreeMap::new(),
            pending: vec![false; capacity],
            removed: Vec::new(),
            ids: Vec::new(),
            figures: SessionFigures {
                report_counts: vec![0; capacity],
                ..SessionFigures::default()
            },
        }
    }

    fn link(&mut self) -> &mut L {
        self.link
            .as_mut()
            .expect("the link lives until the session ends")
    }

    /// The snapshot of the current tick, with the virtual agent `va`.
    pub fn snapshot(&self, va: AgentState) -> SliceSnapshot<'_> {
        self.members.roster.snapshot(va)
    }

    /// The run's configuration.
    pub fn config(&self) -> &'c RunConfig {
        self.cfg
    }

    /// Waits for every robot's hello (spawning them first with `--spawn`).
    pub fn join(&mut self, services_at: Instant) -> Result<(), Failure> {
        let capacity = self.cfg.scenario.robots.count;
        let deadline = services_at + self.cfg.join_timeout;
        let mut joined = BTreeSet::new();
        let mut next_spawn = 0u32;
        while joined.len() < capacity && !self.stop.requested() {
            if Instant::now() >= deadline {
                return Err(self.join_timed_out(&joined));
            }
            self.spawn_batch(&mut next_spawn)?;
            self.link().refresh();
            let still_spawning = self.spawned.is_some() && (next_spawn as usize) < capacity;
            let wait = Duration::from_millis(if still_spawning { 1 } else { 20 });
            let mut ids = std::mem::take(&mut self.ids);
            ids.clear();
            self.link().wait_control(wait, &mut ids);
            for &id in &ids {
                while let Some(r) = self.link().take_report(id) {
                    if self.admission.is_hello(&r, id) {
                        self.members.incarnation[id] = r.incarnation;
                        self.members.pids[id] = r.pid;
                        if joined.insert(id) {
                            tracing::debug!(robot = id, pid = r.pid, "joined");
                        }
                    }
                }
            }
            self.ids = ids;
        }
        self.figures.join_s = services_at.elapsed().as_secs_f64();
        tracing::info!(
            robots = joined.len(),
            join_s = self.figures.join_s,
            "robots joined"
        );
        self.joined = true;
        // The first send/notify sets up the connection to every robot:
        // now, outside the first tick's deadline.
        self.link().prepare_ticks();
        Ok(())
    }

    fn join_timed_out(&self, joined: &BTreeSet<usize>) -> Failure {
        let capacity = self.cfg.scenario.robots.count;
        let missing: Vec<String> = (0..capacity)
            .filter(|i| !joined.contains(i))
            .map(|i| i.to_string())
            .collect();
        Failure::new(
            exit::JOIN_TIMEOUT,
            anyhow::anyhow!(
                "{} of {capacity} robots did not join run {} within {} s: robots {}",
                missing.len(),
                self.cfg.run,
                self.cfg.join_timeout.as_secs_f64(),
                missing.join(", ")
            ),
        )
    }

    /// Starts the next batch of robots (with `--spawn`); fails when one
    /// has already exited.
    fn spawn_batch(&mut self, next: &mut u32) -> Result<(), Failure> {
        let capacity = self.cfg.scenario.robots.count as u32;
        let stop = self.stop;
        let Some(sup) = self.spawned.as_mut() else {
            return Ok(());
        };
        if *next < capacity && !stop.requested() {
            let until = (*next + SPAWN_BATCH).min(capacity);
            let ids: Vec<u32> = (*next..until).collect();
            sup.spawn_many(&ids)?;
            *next = until;
        }
        self.figures.forked = sup.forked();
        if let Some((id, code)) = sup.any_exited().first() {
            return Err(Failure::new(
                exit::JOIN_TIMEOUT,
                anyhow::anyhow!(
                    "robot {id} {} before joining (see its message above)",
                    exit_text(*code)
                ),
            ));
        }
        Ok(())
    }

    /// Scheduled restarts of `tick` (started, and their hellos awaited so
    /// the rejoin happens at exactly this tick), then admission of every
    /// robot whose hello came and whose predecessor is gone.
    pub fn admit(&mut self, tick: u64) -> Result<(), Failure> {
        let restarts: Vec<u32> = (self.cfg.plan.restarts.iter())
            .filter(|r| r.tick == tick)
            .map(|r| r.robot)
            .collect();
        for robot in restarts {
            self.restart(robot, tick)?;
        }
        let mut waiting = Vec::new();
        for j in std::mem::take(&mut self.joiners) {
            match self.members.roster.rejoin(j.id) {
                Ok(_) => self.rejoined(j, tick),
                // The hello of a new process whose predecessor is still a
                // member: it waits until the predecessor is removed.
                Err(RejoinError::Member(_)) => {
                    if j.incarnation != self.members.incarnation[j.id] {
                        waiting.push(j);
                    }
                }
                Err(e) => tracing::warn!(robot = j.id, "hello ignored: {e}"),
            }
        }
        self.joiners = waiting;
        self.link().refresh();
        Ok(())
    }

    fn restart(&mut self, robot: u32, tick: u64) -> Result<(), Failure> {
        let since = Instant::now();
        if let Some(sup) = self.spawned.as_mut() {
            sup.spawn_one(robot)?;
            self.figures.forked = sup.forked();
        }
        match self.wait_hello(robot as usize, since + self.cfg.join_timeout) {
            Ok((incarnation, pid)) => self.joiners.push(Joiner {
                id: robot as usize,
                incarnation,
                pid,
                since,
            }),
            Err(why) => tracing::warn!(
                robot,
                tick,
                reason = %why,
                "restarted robot not admitted"
            ),
        }
        Ok(())
    }

    /// `j`'s robot rejoined (at rest where it was last seen): its process.
    fn rejoined(&mut self, j: Joiner, tick: u64) {
        self.members.incarnation[j.id] = j.incarnation;
        self.members.pids[j.id] = j.pid;
        tracing::info!(robot = j.id, tick, "robot rejoined");
        self.figures.rejoins.push(Rejoin {
            robot: j.id as u32,
            tick,
            incarnation: j.incarnation,
            join_s: j.since.elapsed().as_secs_f64(),
        });
    }

    /// Waits for a hello from robot `id`: its incarnation and pid, or why
    /// none came.
    fn wait_hello(&mut self, id: usize, until: Instant) -> Result<(u64, u32), NoHello> {
        let mut ids = Vec::new();
        while Instant::now() < until && !self.stop.requested() {
            self.link().refresh();
            ids.clear();
            self.link()
                .wait_control(Duration::from_millis(10), &mut ids);
            // The wait drained every robot's signal: another robot's hello
            // is noted here, or it would never be read.
            for &other in ids.iter().filter(|&&o| o != id) {
                self.note_new_hellos(other);
            }
            while let Some(r) = self.link().take_report(id) {
                if self.admission.is_hello(&r, id) {
                    return Ok((r.incarnation, r.pid));
                }
            }
            // A spawned robot that exited says no hello: stop waiting for it.
            if let Some(code) = self.spawned.as_mut().and_then(|s| s.exited(id as u32)) {
                return Err(NoHello::Exited(code));
            }
        }
        Err(if self.stop.requested() {
            NoHello::Interrupted
        } else {
            NoHello::TimedOut
        })
    }

    /// Begins `tick`: the scheduled kills, then the snapshot (with the
    /// planner's trail and guidance) and the wake-up. Returns when the
    /// tick began.
    pub fn begin_tick(
        &mut self,
        tick: u64,
        va: AgentState,
        planner: &AgentPlanner,
        model: &Model,
    ) -> Result<Instant, Failure> {
        self.kill_scheduled(tick);
        let members = self.members.roster.members();
        let t0 = Instant::now();
        self.figures.tick_starts.push(t0);
        self.link().begin_tick(members as u32);
        self.order.rebuild(
            &self.members.roster.snapshot(va),
            model.robot_repulsion.cutoff,
        );
        let out = SnapshotOut {
            order: self.order.as_slice(),
            trail: planner.trail(),
            follow: planner.following(),
            shape: planner.shape(),
            ..self.members.snapshot(tick, SnapshotKind::Tick, va)
        };
        let link = self
            .link
            .as_mut()
            .expect("the link lives until the session ends");
        link.publish(&out).map_err(transport_failure)?;
        match link.wake().map_err(transport_failure)? {
            Some(n) if n < members => {
                self.figures.shortfalls += 1;
                tracing::warn!(
                    tick,
                    reached = n,
                    members,
                    "tick notification reached fewer listeners than members"
                );
            }
            _ => {}
        }
        Ok(t0)
    }

    fn kill_scheduled(&mut self, tick: u64) {
        let Some(sup) = self.spawned.as_mut() else {
            return;
        };
        for k in self.cfg.plan.kills.iter().filter(|k| k.tick == tick) {
            sup.kill(k.robot);
            self.killed_at.insert(k.robot, (tick, Instant::now()));
            tracing::info!(robot = k.robot, tick, "killed (SIGKILL) as scheduled");
        }
    }

    /// Collects the members' reports of `tick` (begun at `t0`, with the
    /// virtual agent `va`) until each reported, failed or missed the
    /// deadline; removes the failed. Their states make the next snapshot
    /// once [`Session::advance`] is called.
    pub fn collect(
        &mut self,
        tick: u64,
        va: AgentState,
        t0: Instant,
        rec: &mut Recorder,
    ) -> Result<(), Interrupted> {
        let mut n_pending = 0;
        for (p, r) in self.pending.iter_mut().zip(self.members.roster.states()) {
            *p = r.is_some();
            n_pending += usize::from(*p);
        }
        self.members.roster.begin_step();
        self.removed.clear();
        // The deadline counts from the notification; reports that arrived
        // are always read once more before anyone is declared failed.
        let now = Instant::now();
        let deadline =
            now + liveness::tick_deadline(tick, self.cfg.deadline, self.cfg.join_timeout);
        let mut watch = Watch::new(self.spawned.is_some(), t0, now, self.cfg.deadline);
        let mut last_pass = false;
        while n_pending > 0 && !last_pass {
            if self.stop.requested() {
                return Err(Interrupted);
            }
            let (ran_out, last) = self.wait_reports(deadline);
            last_pass = last;
            n_pending -= self.read_reports(tick, va, rec);
            let pass = Pass {
                empty: self.ids.is_empty(),
                ran_out,
                child_exited: self.spawned.is_some() && self.stop.child_exited(),
                now: Instant::now(),
            };
            let mut probe = Sources {
                spawned: self.spawned.as_mut(),
                link: self
                    .link
                    .as_ref()
                    .expect("the link lives until the session ends"),
            };
            let gone = watch.check(
                pass,
                &mut self.pending,
                n_pending,
                &self.members.pids,
                &mut probe,
            );
            if !gone.is_empty() {
                n_pending -= gone.len();
                self.link().lower_expected(gone.len() as u32);
                self.removed.extend(gone);
            }
        }
        self.figures
            .latencies
            .push(t0.elapsed().as_secs_f64() * 1e6);
        let missed = watch.missed(&self.pending);
        self.removed.extend(missed);
        self.remove_failed(tick, t0);
        Ok(())
    }

    /// One wait for reports, up to the deadline (or the cycle); whether a
    /// whole wait brought nothing, and whether this was the last pass.
    fn wait_reports(&mut self, deadline: Instant) -> (bool, bool) {
        let now = Instant::now();
        let stop = self.stop;
        let mut ids = std::mem::take(&mut self.ids);
        ids.clear();
        let link = self
            .link
            .as_mut()
            .expect("the link lives until the session ends");
        let pending = &self.pending;
        let mut ran_out = false;
        let last_pass = now >= deadline;
        if last_pass || stop.child_exit_pending() {
            link.poll_reports(pending, &mut ids);
        } else {
            // SIGCHLD is let in only here: a pending one runs its handler
            // as it is unblocked, and its nudge ends the wait at once.
            ran_out = signals::children_unblocked(|| {
                if stop.child_exit_pending() {
                    link.poll_reports(pending, &mut ids);
                    false
                } else {
                    link.wait_reports(pending, (deadline - now).min(CYCLE), &mut ids)
                }
            });
        }
        self.ids = ids;
        (ran_out, last_pass)
    }

    /// Reads the reports of the robots in `self.ids`; how many pending
    /// members it settled (accepted or rejected).
    fn read_reports(&mut self, tick: u64, va: AgentState, rec: &mut Recorder) -> usize {
        let mut settled = 0;
        let one_per_signal = self.link().one_report_per_signal();
        let ids = std::mem::take(&mut self.ids);
        for &id in &ids {
            while let Some(r) = self.link().take_report(id) {
                if self.admission.is_hello(&r, id) && r.incarnation != self.members.incarnation[id]
                {
                    // A new process of this id: of a dead robot, or of a
                    // member whose old process is gone (the new one holds
                    // the id's lock), admitted once the old one is
                    // removed, which its silence brings about.
                    self.note_joiner(id, r.incarnation, r.pid);
                    continue;
                }
                if !self.pending.get(id).copied().unwrap_or(false) {
                    continue;
                }
                let expect = Expect {
                    id,
                    tick,
                    incarnation: self.members.incarnation[id],
                    old: self.members.roster.state(id),
                    va,
                };
                match self.admission.check(&r, expect) {
                    Verdict::Accept(st) => {
                        self.members.roster.set_next(id, Some(st));
                        self.figures.report_counts[id] += 1;
                        rec.note_step(tick, id, r.flags);
                    }
                    Verdict::Ignore => continue,
                    Verdict::Reject(why) => {
                        tracing::warn!(robot = id, tick, reason = %why, "report rejected; robot quarantined");
                        self.removed.push((id, format!("rejected: {why}")));
                    }
                }
                self.pending[id] = false;
                settled += 1;
                // Every report has its own wake-up: the drain can stop
                // here, sparing a look at the other entries of every
                // robot every tick.
                if one_per_signal {
                    break;
                }
            }
        }
        self.ids = ids;
        settled
    }

    /// Notes a hello of a new process of robot `id` among its unread
    /// reports, read between ticks (where nothing else of it counts).
    fn note_new_hellos(&mut self, id: usize) {
        while let Some(r) = self.link().take_report(id) {
            let known = self.members.incarnation.get(id) == Some(&r.incarnation);
            if self.admission.is_hello(&r, id) && !known {
                self.note_joiner(id, r.incarnation, r.pid);
            }
        }
    }

    fn note_joiner(&mut self, id: usize, incarnation: u64, pid: u32) {
        let known = self
            .joiners
            .iter()
            .any(|j| j.id == id && j.incarnation == incarnation);
        if !known {
            self.joiners.push(Joiner {
                id,
                incarnation,
                pid,
                since: Instant::now(),
            });
        }
    }

    /// Removes every robot that failed in `tick` from the membership.
    fn remove_failed(&mut self, tick: u64, t0: Instant) {
        let mut removed_any = false;
        for (id, cause) in std::mem::take(&mut self.removed) {
            self.members.roster.remove(id);
            let (kill_tick, since) = match self.killed_at.remove(&(id as u32)) {
                Some((k, at)) => (Some(k), at),
                None => (None, t0),
            };
            let detect_ms = since.elapsed().as_secs_f64() * 1e3;
            tracing::warn!(robot = id, tick, detect_ms, cause = %cause, "robot failed; removed from the membership");
            self.figures.failures.push(Failed {
                robot: id as u32,
                tick: kill_tick,
                detected_tick: tick,
                detect_ms,
                cause,
                reformation_ticks: None,
            });
            removed_any = true;
        }
        if removed_any {
            // What the dead processes left goes now, so a restarted robot
            // of the same id finds its channels free.
            let n = self.link().clean_dead();
            tracing::debug!(dead_nodes = n, "cleaned up dead nodes");
        }
    }

    /// The collected states become the current ones.
    pub fn advance(&mut self) {
        self.members.roster.advance();
    }

    /// Ends the run at `tick`: the stop snapshot, the wake-up, the robots
    /// reaped; their exit codes.
    pub fn finish(mut self, tick: u64, va: AgentState) -> BTreeMap<String, Option<i32>> {
        let out = self.members.snapshot(tick, SnapshotKind::Stop, va);
        let link = self
            .link
            .as_mut()
            .expect("the link lives until the session ends");
        let _ = link.publish(&out);
        let _ = link.wake();
        self.close()
    }

    /// Reaps the spawned robots, then closes the link.
    fn close(&mut self) -> BTreeMap<String, Option<i32>> {
        let codes = self
            .spawned
            .take()
            .map(|s| s.reap(Duration::from_secs(10)))
            .unwrap_or_default();
        if let Some(link) = self.link.take() {
            link.close(Duration::from_secs(5));
        }
        codes
    }
}

impl<L: CoordinatorLink> Drop for Session<'_, L> {
    fn drop(&mut self) {
        let Some(link) = self.link.as_mut() else {
            return;
        };
        if !self.joined {
            // Robots that joined so far are told to stop (a stop snapshot
            // with no members) when the run ends before its first tick.
            let capacity = self.members.roster.slots();
            let (none, zeros) = (vec![None; capacity], vec![0; capacity]);
            let hash = &self.members.hash;
            let _ = link.publish(&SnapshotOut::stop_unjoined(hash, &none, &zeros));
            let _ = link.wake();
        }
        self.close();
    }
}

/// What can tell the session's [`Watch`] that a robot is gone: the spawned
/// robots' exits and the transport.
struct Sources<'a, L> {
    spawned: Option<&'a mut Supervisor>,
    link: &'a L,
}

/// Why a restarted robot's hello did not come.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NoHello {
    /// Its process ended first, with this exit code (`None`: a signal).
    Exited(Option<i32>),
    /// The run was interrupted while waiting.
    Interrupted,
    /// The join timeout passed.
    TimedOut,
}

impl std::fmt::Display for NoHello {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NoHello::Exited(code) => write!(f, "it {} before its hello", exit_text(*code)),
            NoHello::Interrupted => f.write_str("the run was interrupted"),
            NoHello::TimedOut => f.write_str("no hello within the join timeout"),
        }
    }
}

impl<L: CoordinatorLink> Probe for Sources<'_, L> {
    fn exited(&mut self, id: usize) -> Option<Option<i32>> {
        self.spawned.as_mut()?.exited(id as u32)
    }
    fn process_gone(&self, id: usize, pid: u32) -> bool {
        self.link.process_gone(id, pid)
    }
    fn dead_robots(&self) -> Vec<u32> {
        self.link.dead_robots()
    }
    fn gone_cause(&self) -> &'static str {
        self.link.gone_cause()
    }
}
