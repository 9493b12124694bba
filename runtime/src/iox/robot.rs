//! A robot's end of the iceoryx2 transport: the node and the id lock, the
//! announcement, then the snapshot subscriber, the wake-up and the report
//! sample.

use super::parent;
use super::run_error;
use crate::codec::WireSnapshot;
use crate::transport::{Announcement, RobotLink, TickWait, TransportError};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use ipc_types::common::process_alive;
use ipc_types::wake::{WakeMode, WakePage, Woken};
use ipc_types::{
    announce_service, done_event, done_event_id, node_builder_keeping, report_service, run_config,
    seqlock, snapshot_service, tick_event, AnnounceHeader, NodeCreation, Report, ReportHeader,
    ReportKind, RobotSlot, RunCleanup, RunId, SnapshotHeader, PROTOCOL_VERSION,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use TransportError as E;

/// Expired connections a robot's subscribers keep (see
/// [`node_builder_keeping`]): each has one publisher, the coordinator, and
/// borrows at most iceoryx2's default of 2 samples from it.
const ROBOT_EXPIRED_CONNECTIONS: usize = 2;

/// A robot process's node in a run, before it has its ports.
pub struct RobotNode {
    run: RunId,
    id: u32,
    node: Node<ipc::Service>,
    _id_lock: IdLock,
}

/// A growing pause (2 ms to 50 ms) between polls: thousands of robots
/// polling at 100 Hz while the rest start would starve the coordinator.
struct Backoff(Duration);

impl Backoff {
    fn new() -> Backoff {
        Backoff(Duration::from_millis(2))
    }

    fn pause(&mut self, node: &Node<ipc::Service>) -> Result<(), E> {
        if node.wait(self.0).is_err() {
            return Err(E::Terminated);
        }
        self.0 = (self.0 * 2).min(Duration::from_millis(50));
        Ok(())
    }
}

impl RobotNode {
    /// Creates robot `id`'s node in `run`, refusing an id another live
    /// process holds.
    pub fn create(run: &RunId, id: u32) -> Result<RobotNode, E> {
        // A coordinator starting meanwhile keeps its hands off this node's files.
        let creation = NodeCreation::begin(run).map_err(run_error("lock the run's files"))?;
        let node = node_builder_keeping(run, ROBOT_EXPIRED_CONNECTIONS)
            .map_err(run_error("prepare the run's files"))?
            .name(&NodeName::new(&format!("robot-{id}")).map_err(E::ipc("node name"))?)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(E::ipc("create node"))?;
        creation.done();
        // Another live process with this robot id: refuse rather than
        // corrupt its reports. An flock on a per-id file is O(1) (listing
        // every node made start-up O(N^2)) and dies with its process.
        let id_lock = IdLock::acquire(run, id)?;
        // The first wait installs iceoryx2's SIGINT/SIGTERM capture.
        if node.wait(Duration::ZERO).is_err() {
            return Err(E::Terminated);
        }
        Ok(RobotNode {
            run: run.clone(),
            id,
            node,
            _id_lock: id_lock,
        })
    }

    /// Waits until `deadline` for the coordinator's announcement.
    pub fn announcement(&self, deadline: Instant, timeout_s: f64) -> Result<Announcement, E> {
        let no_coordinator = || E::NoCoordinator {
            run: self.run.to_string(),
            secs: timeout_s,
        };
        let mut backoff = Backoff::new();
        let service = loop {
            match self
                .node
                .service_builder(&announce_service())
                .publish_subscribe::<[u8]>()
                .user_header::<AnnounceHeader>()
                .open()
            {
                Ok(s) => break s,
                Err(e @ PublishSubscribeOpenError::IncompatibleTypes) => {
                    return Err(open_error("open announce service")(e));
                }
                Err(e) if Instant::now() < deadline => {
                    tracing::trace!(error = ?e, "announce service not open yet");
                    backoff.pause(&self.node)?;
                }
                Err(e) => {
                    tracing::debug!(error = ?e, "announce service did not open");
                    return Err(no_coordinator());
                }
            }
        };
        let sub = service
            .subscriber_builder()
            .create()
            .map_err(E::ipc("announce subscriber"))?;
        let mut backoff = Backoff::new();
        loop {
            if let Some(sample) = sub.receive().map_err(E::ipc("announce receive"))? {
                let text = String::from_utf8_lossy(sample.payload()).into_owned();
                return Announcement::from_header(sample.user_header(), text);
            }
            if Instant::now() >= deadline {
                return Err(no_coordinator());
            }
            backoff.pause(&self.node)?;
        }
    }

    /// Opens the run's ports for a scenario of `capacity` robots, as
    /// announced; waits until `deadline` for a dead predecessor's writer.
    pub fn open(
        self,
        announced: &Announcement,
        capacity: usize,
        deadline: Instant,
    ) -> Result<Iceoryx2Robot, E> {
        let node = &self.node;
        let snap_sub = node
            .service_builder(&snapshot_service())
            .publish_subscribe::<[RobotSlot]>()
            .user_header::<SnapshotHeader>()
            .open()
            .map_err(open_error("open snapshot service"))?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(E::ipc("snapshot subscriber"))?;
        let ticks = self.tick_source(announced.wake, capacity)?;
        // Read before the hello: the first broadcast comes after it.
        let seen_seq = match &ticks {
            TickSource::Futex(w) => w.seq(),
            TickSource::Events(_) => 0,
        };
        let done = node
            .service_builder(&done_event())
            .event()
            .open()
            .map_err(E::ipc("open done event"))?
            .notifier_builder()
            .create()
            .map_err(E::ipc("done notifier"))?;
        let reports = self.report_out(deadline)?;
        Ok(Iceoryx2Robot {
            coordinator_pid: announced.coordinator_pid,
            snap_sub,
            ticks,
            seen_seq,
            done,
            reports,
            node: self,
            held: None,
            read_seq: seen_seq,
            parent_watched: parent::watch(announced.coordinator_pid),
        })
    }

    /// Ticks are announced by the futex page (one broadcast per tick) or,
    /// the fallback, by iceoryx2 events (one datagram per robot).
    fn tick_source(&self, wake: u32, capacity: usize) -> Result<TickSource, E> {
        let mode = WakeMode::from_u32(wake).ok_or_else(|| {
            E::Mismatch(format!(
                "the coordinator announced wake mode {wake}, which this robot-agent does not know: use binaries of the same version"
            ))
        })?;
        match mode {
            WakeMode::Futex => {
                let page = WakePage::open(&self.run).map_err(|e| E::Ipc {
                    what: "open the futex wake page",
                    detail: e.to_string(),
                })?;
                if page.capacity() != capacity {
                    return Err(E::Mismatch(format!(
                        "the wake page {} has {} robot slots, the announced scenario {capacity}",
                        page.path().display(),
                        page.capacity(),
                    )));
                }
                Ok(TickSource::Futex(page))
            }
            WakeMode::Events => {
                let listener = self
                    .node
                    .service_builder(&tick_event())
                    .event()
                    .open()
                    .map_err(E::ipc("open tick event"))?
                    .listener_builder()
                    .create()
                    .map_err(E::ipc("tick listener"))?;
                Ok(TickSource::Events(Box::new(listener)))
            }
        }
    }

    /// This process's report publisher on `fpf/reports`. Its slot may
    /// still be held by dead processes whose nodes nobody has cleaned up
    /// yet (fast restarts from outside): they are cleaned up and the
    /// publisher retried until `deadline`.
    fn report_out(&self, deadline: Instant) -> Result<ReportOut, E> {
        let service = self
            .node
            .service_builder(&report_service())
            .publish_subscribe::<Report>()
            .user_header::<ReportHeader>()
            .open()
            .map_err(open_error("open report service"))?;
        let mut backoff = Backoff::new();
        let publisher = loop {
            match service.publisher_builder().max_loaned_samples(1).create() {
                Ok(p) => break p,
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers)
                    if Instant::now() < deadline =>
                {
                    let removed = ipc_types::remove_dead_nodes(&self.run);
                    tracing::debug!(removed, "report publishers taken by dead processes");
                    backoff.pause(&self.node)?;
                }
                Err(e) => return Err(E::ipc("report publisher")(e)),
            }
        };
        Ok(ReportOut {
            publisher,
            sent: None,
            robot: self.id,
        })
    }
}

/// This process's report sample: sent with the first report, then
/// rewritten in place under the sequence lock in its header
/// ([`ipc_types::ReportHeader`]), where the coordinator holds and reads it.
struct ReportOut {
    publisher: Publisher<ipc::Service, Report, ReportHeader>,
    /// The sent sample's header and report in this process.
    sent: Option<(*mut ReportHeader, *mut Report)>,
    robot: u32,
}

impl ReportOut {
    /// Sends `r`: the first time as a sample, then by rewriting it.
    #[inline]
    fn write(&mut self, r: &Report) -> Result<(), E> {
        let Some((h, p)) = self.sent else {
            return self.first_send(r);
        };
        // SAFETY: `h` and `p` are the header and payload of the one
        // sample this publisher loaned and sent; its chunk is never
        // loaned again, and the publisher's segment stays mapped while
        // `publisher`, a field of the same struct, lives. The
        // coordinator only reads it, under the sequence lock.
        unsafe {
            let word = ReportHeader::seq_word(h);
            seqlock::write_begin(word);
            std::ptr::write_volatile(p, *r);
            seqlock::write_end(word);
        }
        Ok(())
    }

    /// Loans, fills and sends the one sample, and keeps its addresses.
    /// Out of line and cold so that [`ReportOut::write`]'s frame stays
    /// small: iceoryx2's loan and send keep about 10 KB of locals, which
    /// inlined would make every tick's rewrite probe three stack pages.
    #[cold]
    #[inline(never)]
    fn first_send(&mut self, r: &Report) -> Result<(), E> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(E::ipc("loan report"))?;
        *sample.user_header_mut() = ReportHeader {
            seq: 0,
            robot: self.robot,
            pid: std::process::id(),
            _reserved: 0,
        };
        let mut sample = sample.write_payload(*r);
        let place = (
            sample.user_header_mut() as *mut ReportHeader,
            sample.payload_mut() as *mut Report,
        );
        let delivered = sample.send().map_err(E::ipc("send report"))?;
        if delivered == 0 {
            return Err(E::Ipc {
                what: "send report",
                detail: "the coordinator's report subscriber is not connected".into(),
            });
        }
        self.sent = Some(place);
        Ok(())
    }
}

/// Notifies `fpf/done` with robot `id`'s event (hellos and byes, and every
/// report with `--wake events`). Out of line: iceoryx2's notify keeps large
/// locals, which inlined would grow the frame of the tick loop.
#[inline(never)]
/// Opening a service of the coordinator's failed: wire types that differ
/// from this binary's are a mismatch of versions (exit 3), the rest an
/// iceoryx2 failure of `what`.
fn open_error(what: &'static str) -> impl FnOnce(PublishSubscribeOpenError) -> E {
    move |e| {
        match e {
        PublishSubscribeOpenError::IncompatibleTypes => E::Mismatch(format!(
            "the coordinator's wire types differ from this robot-agent's ({e:?}): use binaries of the same version (protocol {PROTOCOL_VERSION})"
        )),
        e => E::ipc(what)(e),
    }
    }
}

fn notify_done(done: &Notifier<ipc::Service>, id: u32) -> Result<(), E> {
    done.notify_with_custom_event_id(done_event_id(id))
        .map_err(E::ipc("notify done"))?;
    Ok(())
}

/// The snapshot sample a robot holds for the run, and where its header and
/// slots are. The addresses are taken once: iceoryx2's slice `Deref` clones
/// the subscriber state's `Rc` and reads its receiver and the chunk header
/// at every call, lines that are cold again at each tick once every other
/// robot has run.
struct Held {
    header: *const SnapshotHeader,
    slots: *const [RobotSlot],
    /// Keeps the chunk mapped and owned by this subscriber.
    _sample: Sample<ipc::Service, [RobotSlot], SnapshotHeader>,
}

impl Held {
    fn new(sample: Sample<ipc::Service, [RobotSlot], SnapshotHeader>) -> Held {
        Held {
            header: sample.user_header(),
            slots: sample.payload(),
            _sample: sample,
        }
    }

    /// The snapshot, in place.
    #[inline]
    fn view(&self) -> WireSnapshot<'_> {
        // SAFETY: the chunk stays mapped while `_sample` lives: the sample
        // holds the subscriber state that owns the mapping, and iceoryx2
        // keeps a connection with a borrowed sample among its expired ones
        // instead of unmapping it. Its length is the chunk header's, set at
        // the loan and kept by every in-place rewrite. The coordinator
        // writes the chunk while these references live: a torn read is a
        // race the caller detects with the sequence lock and drops.
        unsafe {
            WireSnapshot {
                header: &*self.header,
                slots: &*self.slots,
            }
        }
    }
}

/// How this robot learns that a new snapshot is out.
enum TickSource {
    /// The run's futex page.
    Futex(WakePage),
    /// An iceoryx2 event listener (the fallback).
    Events(Box<Listener<ipc::Service>>),
}

/// A robot's open iceoryx2 ports.
pub struct Iceoryx2Robot {
    coordinator_pid: u32,
    snap_sub: Subscriber<ipc::Service, [RobotSlot], SnapshotHeader>,
    ticks: TickSource,
    seen_seq: u32,
    done: Notifier<ipc::Service>,
    reports: ReportOut,
    node: RobotNode,
    /// With the futex page: the one snapshot sample, received once and
    /// read in place at every tick (`ipc_types::wake`, *The snapshot in
    /// place*).
    held: Option<Held>,
    /// The tick sequence value of the last in-place read.
    read_seq: u32,
    /// This robot's parent is the coordinator and its death is signalled
    /// ([`parent::watch`]).
    parent_watched: bool,
}

impl RobotLink for Iceoryx2Robot {
    #[inline]
    fn send(&mut self, r: &Report) -> Result<(), E> {
        // Counted and notified under this process's own id, whatever the
        // report claims: the coordinator reads this robot's channel.
        let id = self.node.id;
        self.reports.write(r)?;
        match (&self.ticks, r.report_kind()) {
            // Step reports are counted on the futex page; hellos and byes
            // (rare, outside the tick's collection) stay iceoryx2 events.
            (TickSource::Futex(w), Some(ReportKind::Step)) => w.report_done(id as usize),
            (TickSource::Futex(w), _) => {
                // Counted even if the notification failed half-way (its
                // event may be set): the coordinator's next drain costs
                // one look.
                let sent = notify_done(&self.done, id);
                w.control_sent();
                sent?;
            }
            (TickSource::Events(_), _) => notify_done(&self.done, id)?,
        }
        Ok(())
    }

    #[inline]
    fn wait_tick(&mut self, timeout: Duration) -> Result<TickWait, E> {
        match &self.ticks {
            TickSource::Futex(w) => {
                // Untimed while the coordinator, this robot's parent, lives
                // (`parent`): its death interrupts the wait instead.
                let timed = !self.parent_watched || parent::gone();
                Ok(match w.wait_tick(self.seen_seq, timed.then_some(timeout)) {
                    Woken::Tick(s) => {
                        self.seen_seq = s;
                        TickWait::Tick
                    }
                    Woken::TimedOut => TickWait::Idle,
                    // The liveness check of an idle robot follows.
                    Woken::Interrupted if !timed && parent::gone() => TickWait::Idle,
                    Woken::Interrupted => TickWait::Interrupted,
                })
            }
            TickSource::Events(l) => match l.timed_wait(|_| {}, timeout) {
                Err(ListenerWaitError::InterruptSignal) => Ok(TickWait::Interrupted),
                Err(e) => Err(E::ipc("wait for tick")(e)),
                Ok(_) => Ok(TickWait::Tick),
            },
        }
    }

    #[inline]
    fn latest<R>(&mut self, f: impl FnOnce(WireSnapshot<'_>) -> R) -> Result<Option<R>, E> {
        if let TickSource::Futex(w) = &self.ticks {
            if self.held.is_none() {
                // Until the coordinator's one sample has arrived (at the
                // first tick, or from the history for a robot that joins
                // later), look for it at every call.
                self.held = self
                    .snap_sub
                    .receive()
                    .map_err(E::ipc("receive snapshot"))?
                    .map(Held::new);
            } else if self.read_seq == self.seen_seq {
                // No broadcast since the last read: no new snapshot.
                return Ok(None);
            }
            let Some(held) = &self.held else {
                return Ok(None);
            };
            self.read_seq = self.seen_seq;
            let Some(g) = w.snapshot_generation() else {
                return Ok(None);
            };
            let r = f(held.view());
            // A read that overlapped a rewrite (this robot is late) is
            // dropped: what it saw may mix two snapshots.
            return Ok(w.snapshot_unchanged(g).then_some(r));
        }
        // The subscriber's buffer holds one sample (safe overflow keeps
        // the newest), so one receive gets the latest snapshot.
        let Some(sample) = self
            .snap_sub
            .receive()
            .map_err(E::ipc("receive snapshot"))?
        else {
            return Ok(None);
        };
        Ok(Some(f(WireSnapshot {
            header: sample.user_header(),
            slots: sample.payload(),
        })))
    }

    // Out of line: iceoryx2's wait keeps large locals, which inlined
    // would spread the robot's tick loop over several stack pages.
    #[inline(never)]
    fn terminated(&self) -> bool {
        self.node.node.wait(Duration::ZERO).is_err()
    }

    fn coordinator_alive(&self) -> bool {
        process_alive(self.coordinator_pid) || coordinator_alive(&self.node.run)
    }
}

/// An exclusive lock on `<run root>/robot-<id>.lock`, held for the
/// process's life; the file is removed when the lock is dropped.
struct IdLock {
    path: PathBuf,
    _file: std::fs::File,
}

impl IdLock {
    fn acquire(run: &RunId, id: u32) -> Result<IdLock, E> {
        use std::os::fd::AsRawFd;
        let dir = ipc_types::run_root_path(run);
        std::fs::create_dir_all(&dir).map_err(|e| E::Ipc {
            what: "create the run root",
            detail: format!("{}: {e}", dir.display()),
        })?;
        let path = dir.join(format!("robot-{id}.lock"));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| E::Ipc {
                what: "open the id lock",
                detail: format!("{}: {e}", path.display()),
            })?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            return Err(E::Duplicate(id));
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
    let mut alive = false;
    let _ = Node::<ipc::Service>::list(&run_config(run), |state| {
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

/// Removes what the run left in shared memory if no process of it is
/// alive any more (a robot that fails may be the run's last process).
pub fn clean_up_if_last(run: &RunId) {
    let Ok(cleanup) = RunCleanup::begin(run) else {
        return;
    };
    let mut alive = false;
    let _ = Node::<ipc::Service>::list(&run_config(run), |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    if !alive {
        let _ = cleanup.remove_leftovers();
    }
}
