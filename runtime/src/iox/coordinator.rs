//! The coordinator's end of the iceoryx2 transport.
//!
//! Services of one run (names in [`ipc_types::names`]):
//! - `fpf/announce`: publish-subscribe with history 1, the scenario in
//!   canonical JSON behind an [`AnnounceHeader`];
//! - `fpf/snapshot`: publish-subscribe, read in place; with the futex page
//!   one sample, sent at the first tick and rewritten in place at every
//!   later one under the page's sequence lock, kept as history for robots
//!   that subscribe later; with events, one sample per tick;
//! - `fpf/tick` and `fpf/done`: events (the fallback wake-up, and hellos);
//! - `fpf/reports`: publish-subscribe, one publisher per robot process,
//!   each sending one sample and rewriting it in place for every report;
//! - the futex page ([`ipc_types::wake`]), the default wake-up.

use crate::codec::SnapshotOut;
use crate::transport::{Announcement, CoordinatorLink, TransportError};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use ipc_types::common::process_alive;
use ipc_types::wake::{WakeMode, WakePage};
use ipc_types::{
    announce_service, done_event, node_builder_keeping, remove_run_leftovers, report_service,
    run_config, seqlock, snapshot_service, tick_event, AnnounceHeader, NodeCreation, Report,
    ReportHeader, RobotSlot, RunCleanup, RunId, SnapshotHeader,
};
use std::time::{Duration, Instant};

use super::run_error;

use TransportError as E;

/// Names of the live nodes of a run (the coordinator, robots).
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

/// The robots' reports: the coordinator's one `fpf/reports` subscriber and,
/// per robot id, the sample of its current process, read in place.
///
/// Each robot process sends one sample, its first report, and rewrites it
/// in place for every later one ([`ReportHeader`]): a report costs the
/// robot a copy and two stores, and the coordinator three loads and a copy,
/// with none of iceoryx2's per-sample bookkeeping. One service for all
/// robots also keeps the coordinator's descriptors at two per robot
/// process (its connection and its data segment), where a service per
/// robot took five.
struct Reports {
    sub: Subscriber<ipc::Service, Report, ReportHeader>,
    /// Per robot id: its current process's sample and the sequence word of
    /// the report read from it last.
    current: Vec<Option<Held>>,
    /// Per robot id: the sample of a newer process, received but not yet
    /// read (it becomes the current one when it is).
    fresh: Vec<Option<ReportSample>>,
    /// A done event came since the last receive: a new process's first
    /// sample may be waiting. A receive visits every connection, so it
    /// runs only then, not for every report.
    maybe_new: bool,
}

type ReportSample = Sample<ipc::Service, Report, ReportHeader>;

/// A robot process's report sample, held for as long as it is current,
/// and where its header and report are. The coordinator reads one of these
/// per robot per tick, each cold by then: the addresses sit in 32 bytes
/// here, so a read touches this entry's line and the sample's, not also
/// the `Sample` and its chunk details.
struct Held {
    header: *const ReportHeader,
    report: *const Report,
    last: Option<u32>,
    /// Keeps the chunk mapped and owned by this subscriber.
    _sample: Box<ReportSample>,
}

impl Held {
    fn new(sample: ReportSample) -> Held {
        Held {
            header: sample.user_header(),
            report: sample.payload(),
            last: None,
            _sample: Box::new(sample),
        }
    }

    /// The report in the sample if it was rewritten since it was last read
    /// and the read overlapped no rewrite (a torn read is dropped: the
    /// robot signals again once its rewrite is done).
    #[inline]
    fn read(&mut self) -> Option<Report> {
        // SAFETY: the header lies in the chunk `_sample` holds, mapped while
        // it lives (a dead robot's connection with a held sample is kept
        // among the subscriber's expired ones); its word is only accessed
        // atomically.
        let word = unsafe { ReportHeader::seq_word(self.header) };
        let g = seqlock::read_begin(word)?;
        if self.last == Some(g) {
            return None;
        }
        // SAFETY: `report` is the held chunk's `Report`; the volatile copy
        // is checked by the sequence lock before it is used.
        let r = unsafe { std::ptr::read_volatile(self.report) };
        if !seqlock::read_valid(word, g) {
            return None;
        }
        self.last = Some(g);
        Some(r)
    }
}

impl Reports {
    fn open(node: &Node<ipc::Service>, nodes: usize, capacity: usize) -> Result<Reports, E> {
        let sub = node
            .service_builder(&report_service())
            .publish_subscribe::<Report>()
            .user_header::<ReportHeader>()
            .max_publishers(nodes)
            .max_subscribers(1)
            .max_nodes(nodes)
            .history_size(0)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .create()
            .map_err(E::ipc("create report service"))?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(E::ipc("report subscriber"))?;
        Ok(Reports {
            sub,
            current: (0..capacity).map(|_| None).collect(),
            fresh: (0..capacity).map(|_| None).collect(),
            maybe_new: false,
        })
    }

    /// Receives every first sample sent since the last receive, if a done
    /// event said one may have come. Of two unread samples of one robot
    /// id, the live process's wins (one process per id holds the id's
    /// lock), else the one received last.
    fn receive_new(&mut self) {
        if !std::mem::take(&mut self.maybe_new) {
            return;
        }
        loop {
            let s = match self.sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    tracing::debug!(error = ?e, "report receive");
                    break;
                }
            };
            let h = *s.user_header();
            let Some(slot) = self.fresh.get_mut(h.robot as usize) else {
                continue;
            };
            let keep = slot
                .as_ref()
                .is_some_and(|old| process_alive(old.user_header().pid) && !process_alive(h.pid));
            if !keep {
                *slot = Some(s);
            }
        }
    }

    /// Robot `id`'s next unread report: from its current process's sample,
    /// or else the first report of a newer process, whose sample then
    /// becomes the current one. Call it until it returns `None`.
    fn take(&mut self, id: usize) -> Option<Report> {
        loop {
            if let Some(r) = self.current.get_mut(id)?.as_mut().and_then(Held::read) {
                // A sample's initial value (all zero) is no report.
                if r.kind != 0 {
                    return Some(r);
                }
            }
            self.receive_new();
            let sample = self.fresh.get_mut(id)?.take()?;
            self.current[id] = Some(Held::new(sample));
        }
    }
}

/// The coordinator's iceoryx2 ports of one run.
pub struct Iceoryx2Coordinator {
    run: RunId,
    snap_pub: Publisher<ipc::Service, [RobotSlot], SnapshotHeader>,
    tick: Notifier<ipc::Service>,
    done: Listener<ipc::Service>,
    reports: Reports,
    announce: Publisher<ipc::Service, [u8], AnnounceHeader>,
    /// The futex page (`WakeMode::Futex`).
    wake: Option<WakePage>,
    /// The page's report count last read this tick.
    done_seen: u32,
    /// The page's count of hellos and byes when `done` was last drained.
    controls_seen: u32,
    /// Per robot slot: the page's report count last read.
    reports_seen: Vec<u64>,
    /// The one snapshot sample rewritten every tick (`WakeMode::Futex`),
    /// once it is sent.
    in_place: Option<InPlace>,
    _node: Node<ipc::Service>,
}

/// Where the snapshot sample sent at the first tick lies in this process:
/// the coordinator rewrites it in place every later tick, under the wake
/// page's sequence lock (`ipc_types::wake`, *The snapshot in place*).
struct InPlace {
    header: *mut SnapshotHeader,
    slots: *mut RobotSlot,
    len: usize,
}

impl InPlace {
    /// Rewrites the sample with `snap`, between the lock's two steps.
    fn rewrite(&self, wake: &WakePage, snap: &SnapshotOut<'_>) -> Result<(), E> {
        if snap.robots.len() != self.len {
            return Err(E::Ipc {
                what: "rewrite the snapshot",
                detail: format!("{} slots, the sample has {}", snap.robots.len(), self.len),
            });
        }
        wake.snapshot_writing();
        // SAFETY: the pointers are the header and the `len` slots of a
        // sample this process loaned and sent; its chunk is never reclaimed
        // (the service's history holds it and nothing is sent after it),
        // and the publisher's segment stays mapped while `snap_pub`, a
        // field of the same struct, lives. Robots only read it, and drop
        // what they read while the generation is odd or moved.
        unsafe {
            *self.header = snap.header();
            for i in 0..self.len {
                *self.slots.add(i) = snap.slot(i);
            }
        }
        wake.snapshot_written();
        Ok(())
    }
}

/// What [`Iceoryx2Coordinator::prepare`] found of earlier runs of this id.
#[derive(Debug, Clone, Copy, Default)]
pub struct Leftovers {
    /// Dead nodes cleaned up through iceoryx2.
    pub dead_nodes: usize,
    /// The run's files there were before anything was removed, seen under
    /// the run's lock (the lock file not counted).
    pub found: usize,
    /// Files removed after the dead nodes' cleanup (only when nothing of
    /// the run was alive; the run's lock file not counted).
    pub files: usize,
    /// Processes of the run still alive (robots waiting for a coordinator):
    /// while there are any, the run's files stay.
    pub alive: usize,
}

impl Iceoryx2Coordinator {
    /// Refuses a run id in use by a live coordinator (robots waiting for
    /// one are expected) and cleans what a crashed run of the same id
    /// left: through iceoryx2 for dead nodes, file by file only when
    /// nothing is alive.
    pub fn prepare(run: &RunId) -> Result<Leftovers, E> {
        // No node of the run is halfway created while this looks and removes.
        let cleanup = RunCleanup::begin(run).map_err(run_error("lock the run's files"))?;
        let alive = live_nodes(run);
        if alive.iter().any(|n| n == "coordinator") {
            return Err(E::InUse(run.to_string()));
        }
        let lock = ipc_types::run_lock_path(run);
        let found = ipc_types::list_run_leftovers(run)
            .map_or(0, |l| l.iter().filter(|p| **p != lock).count());
        let dead_nodes = ipc_types::remove_dead_nodes(run);
        let files = if alive.is_empty() {
            cleanup.remove_leftovers().unwrap_or(0)
        } else {
            0
        };
        Ok(Leftovers {
            dead_nodes,
            found,
            files,
            alive: alive.len(),
        })
    }

    /// Creates the run's services for `capacity` robots and announces
    /// the run (last, so a robot that sees it finds every other service).
    pub fn open(
        run: &RunId,
        capacity: usize,
        wake: WakeMode,
        announcement: &Announcement,
    ) -> Result<Iceoryx2Coordinator, E> {
        // Slack for robots that rejoin while their dead incarnation is not yet cleaned up.
        let nodes = 2 * capacity + 4;
        let creation = NodeCreation::begin(run).map_err(run_error("lock the run's files"))?;
        // The report subscriber holds a sample of every robot process it
        // knows (current and fresh): each may die while it is held.
        let node = node_builder_keeping(run, nodes)
            .map_err(run_error("prepare the run's files"))?
            .name(&NodeName::new("coordinator").map_err(E::ipc("node name"))?)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(E::ipc("create coordinator node"))?;
        creation.done();
        // With the futex page the one snapshot sample stays in the
        // service's history, for robots that subscribe after it was sent.
        let history = usize::from(wake == WakeMode::Futex);
        let snap_pub = open_snapshot(&node, nodes, capacity, history)?;
        let (tick, done) = open_events(&node, nodes, capacity)?;
        let reports = Reports::open(&node, nodes, capacity)?;
        let wake_page = open_wake_page(run, capacity, wake)?;
        let announce = announce(&node, nodes, announcement)?;
        Ok(Iceoryx2Coordinator {
            run: run.clone(),
            snap_pub,
            tick,
            done,
            reports,
            announce,
            wake: wake_page,
            done_seen: 0,
            controls_seen: 0,
            reports_seen: vec![0; capacity],
            in_place: None,
            _node: node,
        })
    }

    /// Pushes the ids whose report count moved on the futex page, and
    /// those of any events (hellos, and every report with events).
    fn collect(&mut self, pending: &[bool], ids: &mut Vec<usize>) {
        let Some(w) = &self.wake else {
            self.done_events(None, ids);
            return;
        };
        self.done_seen = w.done();
        for (id, p) in pending.iter().enumerate() {
            if *p {
                let sent = w.reports_sent(id);
                if sent != self.reports_seen[id] {
                    self.reports_seen[id] = sent;
                    ids.push(id);
                }
            }
        }
        // Only hellos and byes are events here (`ipc_types::wake`).
        if w.controls() != self.controls_seen {
            self.done_events(None, ids);
        }
    }

    /// Pushes the ids of the done events that came (waiting up to
    /// `timeout` for the first, if given): any of them may stand for a new
    /// process's first report sample.
    fn done_events(&mut self, timeout: Option<Duration>, ids: &mut Vec<usize>) {
        // The page's count of them, read before the drain: one counted
        // after it is drained again.
        if let Some(w) = &self.wake {
            self.controls_seen = w.controls();
        }
        let before = ids.len();
        let push = |e: EventActivation| ids.push(e.id.as_value());
        let _ = match timeout {
            Some(t) => self.done.timed_wait(push, t),
            None => self.done.try_wait(push),
        };
        if ids.len() > before {
            self.reports.maybe_new = true;
        }
    }
}

fn open_snapshot(
    node: &Node<ipc::Service>,
    nodes: usize,
    capacity: usize,
    history: usize,
) -> Result<Publisher<ipc::Service, [RobotSlot], SnapshotHeader>, E> {
    node.service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .max_publishers(1)
        .max_subscribers(nodes)
        .max_nodes(nodes)
        .history_size(history)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .create()
        .map_err(E::ipc("create snapshot service"))?
        .publisher_builder()
        .initial_max_slice_len(capacity)
        .create()
        .map_err(E::ipc("snapshot publisher"))
}

fn open_events(
    node: &Node<ipc::Service>,
    nodes: usize,
    capacity: usize,
) -> Result<(Notifier<ipc::Service>, Listener<ipc::Service>), E> {
    let tick = node
        .service_builder(&tick_event())
        .event()
        .max_notifiers(1)
        .max_listeners(nodes)
        .max_nodes(nodes)
        .create()
        .map_err(E::ipc("create tick event"))?
        .notifier_builder()
        .create()
        .map_err(E::ipc("tick notifier"))?;
    let done = node
        .service_builder(&done_event())
        .event()
        .max_notifiers(nodes)
        .max_listeners(1)
        .max_nodes(nodes)
        .event_id_max_value(capacity)
        .create()
        .map_err(E::ipc("create done event"))?
        .listener_builder()
        .create()
        .map_err(E::ipc("done listener"))?;
    Ok((tick, done))
}

fn open_wake_page(run: &RunId, capacity: usize, wake: WakeMode) -> Result<Option<WakePage>, E> {
    // A page left by a SIGKILLed coordinator of this run id goes first: the
    // page belongs to the coordinator alone, and the live-coordinator check
    // has passed (robots waiting for this run may keep its other files).
    let _ = ipc_types::wake::remove_stale_page(run);
    match wake {
        WakeMode::Futex => {
            let page = WakePage::create(run, capacity).map_err(|e| E::Ipc {
                what: "create the futex wake page",
                detail: e.to_string(),
            })?;
            // A spawned robot's SIGCHLD ends the wait for reports at once.
            page.enable_nudge();
            Ok(Some(page))
        }
        WakeMode::Events => Ok(None),
    }
}

fn announce(
    node: &Node<ipc::Service>,
    nodes: usize,
    a: &Announcement,
) -> Result<Publisher<ipc::Service, [u8], AnnounceHeader>, E> {
    let text = a.scenario.as_bytes();
    let publisher = node
        .service_builder(&announce_service())
        .publish_subscribe::<[u8]>()
        .user_header::<AnnounceHeader>()
        .max_publishers(1)
        .max_subscribers(nodes)
        .max_nodes(nodes)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        // A robot receives the one sample and drops its subscriber. The
        // data segment holds buffer + borrowed samples per subscriber, and
        // each dropped subscriber's connection is cleared over all of
        // them, so every sample per subscriber less is O(N) less work per
        // robot that has read the announcement.
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        // Open, not only create: robots of this run id started before this
        // coordinator may hold the announce service a SIGKILLed predecessor
        // left (its dead node was cleaned up above, so it is free to use).
        .open_or_create()
        .map_err(E::ipc("create announce service"))?
        .publisher_builder()
        .initial_max_slice_len(text.len())
        .create()
        .map_err(E::ipc("announce publisher"))?;
    let mut sample = publisher
        .loan_slice_uninit(text.len())
        .map_err(E::ipc("loan announce"))?;
    *sample.user_header_mut() = a.header();
    let sample = sample.write_from_slice(text);
    sample.send().map_err(E::ipc("send announce"))?;
    Ok(publisher)
}

impl CoordinatorLink for Iceoryx2Coordinator {
    fn refresh(&mut self) {
        // History (the announcement, and the snapshot sample rewritten in
        // place) reaches a new subscriber only when the publisher updates
        // its connections.
        let _ = self.announce.update_connections();
        if self.in_place.is_some() {
            let _ = self.snap_pub.update_connections();
        }
    }

    fn prepare_ticks(&mut self) {
        // The first send/notify sets up the connection to every robot,
        // which is costly at large N.
        let _ = self.snap_pub.update_connections();
        let _ = self.tick.update_connections();
    }

    fn begin_tick(&mut self, members: u32) {
        self.done_seen = 0;
        if let Some(w) = &self.wake {
            w.begin_tick(members);
        }
    }

    fn publish(&mut self, snap: &SnapshotOut<'_>) -> Result<(), E> {
        if let (Some(w), Some(p)) = (&self.wake, &self.in_place) {
            return p.rewrite(w, snap);
        }
        let sample = self
            .snap_pub
            .loan_slice_uninit(snap.robots.len())
            .map_err(E::ipc("loan snapshot"))?;
        let mut sample = sample;
        *sample.user_header_mut() = snap.header();
        let mut sample = sample.write_from_fn(|i| snap.slot(i));
        let place = InPlace {
            header: sample.user_header_mut(),
            slots: sample.payload_mut().as_mut_ptr(),
            len: snap.robots.len(),
        };
        sample.send().map_err(E::ipc("send snapshot"))?;
        if self.wake.is_some() {
            self.in_place = Some(place);
        }
        Ok(())
    }

    fn wake(&mut self) -> Result<Option<usize>, E> {
        match &self.wake {
            Some(w) => {
                w.broadcast();
                Ok(None)
            }
            None => self.tick.notify().map(Some).map_err(E::ipc("notify tick")),
        }
    }

    fn wait_control(&mut self, timeout: Duration, ids: &mut Vec<usize>) {
        self.done_events(Some(timeout), ids);
    }

    fn wait_reports(&mut self, pending: &[bool], timeout: Duration, ids: &mut Vec<usize>) -> bool {
        let Some(w) = &self.wake else {
            self.done_events(Some(timeout), ids);
            return false;
        };
        // Sleep until the last robot's report (or the timeout), then read
        // from the robots whose report count moved. A whole wait without
        // any report: some member is silent (a tick that is merely slow
        // keeps moving the count).
        let mut ran_out = false;
        if w.done() == self.done_seen {
            ran_out = w.wait_done(self.done_seen, timeout) == self.done_seen;
        }
        self.collect(pending, ids);
        ran_out
    }

    fn poll_reports(&mut self, pending: &[bool], ids: &mut Vec<usize>) {
        self.collect(pending, ids);
    }

    fn take_report(&mut self, id: usize) -> Option<Report> {
        self.reports.take(id)
    }

    fn one_report_per_signal(&self) -> bool {
        // With the futex page a hello always comes with its own event; an
        // iceoryx2 event merges a step's and a hello's notifications.
        self.wake.is_some()
    }

    fn lower_expected(&mut self, n: u32) {
        if let Some(w) = &self.wake {
            w.lower_expected(n);
        }
    }

    fn dead_robots(&self) -> Vec<u32> {
        let mut out = Vec::new();
        let _ = Node::<ipc::Service>::list(&run_config(&self.run), |s| {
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

    fn process_gone(&self, _id: usize, pid: u32) -> bool {
        // Robots on this host: a vanished (or zombie) process is dead now.
        pid != 0 && !process_alive(pid)
    }

    fn clean_dead(&mut self) -> usize {
        ipc_types::remove_dead_nodes(&self.run)
    }

    fn close(self, grace: Duration) {
        let end = Instant::now() + grace;
        while live_nodes(&self.run).len() > 1 && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(20));
        }
        let run = self.run.clone();
        drop(self);
        // Everything of the run goes at once: no per-dead-node cleanup
        // first (iceoryx2's visits every service per node: at N = 2048
        // with 591 dead robots it ran for minutes). Whatever still lives
        // after the grace loses its files: a robot that did not end after
        // the stop snapshot, or one started after the run ended. It fails,
        // and as the run's last process removes what it made again.
        if let Err(e) = remove_run_leftovers(&run) {
            tracing::warn!(error = %e, "could not remove the run's leftovers");
        }
    }
}
