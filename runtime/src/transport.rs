//! The transport seam: what the coordinator and a robot need from whatever
//! moves their bytes. The tick protocol, the membership, the report checks
//! and the fault handling are written once above these traits; a transport
//! only moves snapshots, reports and wake-ups, and says who is gone.
//!
//! The iceoryx2 transport ([`crate::iox`]) is the one on a single host.
//! A second transport implements the same two traits.

use crate::codec::{SnapshotOut, WireSnapshot};
use ipc_types::{AnnounceHeader, Report, PROTOCOL_VERSION};
use std::time::Duration;

/// Why a transport operation failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The underlying middleware refused an operation.
    #[error("{what}: {detail}")]
    Ipc {
        /// The operation.
        what: &'static str,
        /// The middleware's error.
        detail: String,
    },
    /// The run's files refused an operation ([`ipc_types::RunError`]: a run
    /// id too long for this user's paths, a lock held too long, a path of
    /// another user's, a system call that failed).
    #[error("{what}: {source}")]
    Run {
        /// The operation.
        what: &'static str,
        /// Why, with the path and the fix (the error's source).
        source: ipc_types::RunError,
    },
    /// Another live coordinator runs this run id.
    #[error("run id {0} is in use by a live coordinator; choose another --run-id")]
    InUse(String),
    /// The peer speaks another protocol or wire layout.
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
    /// SIGINT or SIGTERM arrived while waiting.
    #[error("stopped by a termination signal")]
    Terminated,
    /// Another live process already has this robot id.
    #[error("robot id {0} is already taken by a live process in this run; choose another --id")]
    Duplicate(u32),
}

impl TransportError {
    /// A middleware error of operation `what`.
    pub fn ipc<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> TransportError {
        move |e| TransportError::Ipc {
            what,
            detail: format!("{e:?}"),
        }
    }
}

/// What the coordinator announces to every robot before the run.
#[derive(Debug, Clone)]
pub struct Announcement {
    /// The scenario, in canonical JSON.
    pub scenario: String,
    /// Its hash.
    pub scenario_hash: [u8; 32],
    /// The coordinator's process id (meaningful on its own host only).
    pub coordinator_pid: u32,
    /// How robots are woken for a tick ([`ipc_types::wake::WakeMode`] as a number).
    pub wake: u32,
}

impl Announcement {
    /// The header it travels with (this binary's protocol version).
    pub fn header(&self) -> AnnounceHeader {
        AnnounceHeader {
            protocol_version: PROTOCOL_VERSION,
            coordinator_pid: self.coordinator_pid,
            wake: self.wake,
            _reserved: 0,
            scenario_hash: self.scenario_hash,
            len: self.scenario.len() as u64,
        }
    }

    /// The announcement `header` and its `scenario` text carry, if they
    /// speak this binary's protocol.
    pub fn from_header(
        h: &AnnounceHeader,
        scenario: String,
    ) -> Result<Announcement, TransportError> {
        if h.protocol_version != PROTOCOL_VERSION {
            return Err(TransportError::Mismatch(format!(
                "the coordinator speaks protocol {}, this robot-agent speaks {PROTOCOL_VERSION}: use binaries of the same version",
                h.protocol_version
            )));
        }
        Ok(Announcement {
            scenario,
            scenario_hash: h.scenario_hash,
            coordinator_pid: h.coordinator_pid,
            wake: h.wake,
        })
    }
}

/// The coordinator's end of a transport.
pub trait CoordinatorLink {
    /// Lets robots that came since the last call see the announcement.
    fn refresh(&mut self);
    /// Sets up the per-tick connections to every joined robot, outside the
    /// first tick's deadline.
    fn prepare_ticks(&mut self);
    /// A tick with `members` members begins: reports counted from now.
    fn begin_tick(&mut self, members: u32);
    /// Publishes one snapshot.
    fn publish(&mut self, snap: &SnapshotOut<'_>) -> Result<(), TransportError>;
    /// Wakes the robots for the snapshot just published; how many an
    /// event reached where the transport counts them.
    fn wake(&mut self) -> Result<Option<usize>, TransportError>;
    /// Waits up to `timeout` for hellos and byes, pushing the ids that sent one.
    fn wait_control(&mut self, timeout: Duration, ids: &mut Vec<usize>);
    /// Waits up to `timeout` for reports, pushing the ids with something
    /// new (of `pending` robots, and any hellos); whether a whole wait
    /// brought nothing (some member is silent).
    fn wait_reports(&mut self, pending: &[bool], timeout: Duration, ids: &mut Vec<usize>) -> bool;
    /// [`CoordinatorLink::wait_reports`] without waiting.
    fn poll_reports(&mut self, pending: &[bool], ids: &mut Vec<usize>);
    /// Robot `id`'s next unread report. Call until `None`.
    fn take_report(&mut self, id: usize) -> Option<Report>;
    /// Whether every report comes with its own wake-up, so that reading
    /// one report per wake-up reads them all.
    fn one_report_per_signal(&self) -> bool;
    /// `n` members of this tick will not report (found dead).
    fn lower_expected(&mut self, n: u32);
    /// Robots whose presence the transport has seen end (crashed processes).
    fn dead_robots(&self) -> Vec<u32>;
    /// Whether the process `pid` that robot `id` said hello from is gone,
    /// where the transport can tell at once (same host); `false` if not known.
    fn process_gone(&self, id: usize, pid: u32) -> bool;
    /// What [`CoordinatorLink::process_gone`] and
    /// [`CoordinatorLink::dead_robots`] found, in words (a failure's cause).
    fn gone_cause(&self) -> &'static str {
        "process died"
    }
    /// Removes what dead robots left, so a restarted robot finds its
    /// channels free; how many were cleaned.
    fn clean_dead(&mut self) -> usize;
    /// Ends the run's transport: waits up to `grace` for the robots to
    /// leave, then removes everything of the run.
    fn close(self, grace: Duration);
}

/// What a robot's wait for a tick ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickWait {
    /// A new snapshot may be there.
    Tick,
    /// The wait ran out with nothing.
    Idle,
    /// SIGINT or SIGTERM.
    Interrupted,
}

/// A robot's end of a transport.
pub trait RobotLink {
    /// Sends a report to the coordinator.
    fn send(&mut self, r: &Report) -> Result<(), TransportError>;
    /// Waits up to `timeout` for the next tick.
    fn wait_tick(&mut self, timeout: Duration) -> Result<TickWait, TransportError>;
    /// Calls `f` on the newest snapshot, read in place, if one is there
    /// that was not read before.
    fn latest<R>(
        &mut self,
        f: impl FnOnce(WireSnapshot<'_>) -> R,
    ) -> Result<Option<R>, TransportError>;
    /// Whether SIGINT or SIGTERM has arrived (a system call: call it
    /// sparingly on the hot path).
    fn terminated(&self) -> bool;
    /// Whether the coordinator is still there.
    fn coordinator_alive(&self) -> bool;
}
