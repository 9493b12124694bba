//! A robot's end of the Zenoh transport (a client of the coordinator's
//! router).

use super::{config, key, net};
use crate::codec::WireSnapshot;
use crate::transport::{Announcement, RobotLink, TickWait, TransportError};
use ipc_types::bytes::{decode_announce, decode_snapshot, encode_report};
use ipc_types::{Report, RobotSlot, RunId, SnapshotHeader, PROTOCOL_VERSION};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use TransportError as E;

static TERMINATED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_termination(_: libc::c_int) {
    TERMINATED.store(true, Ordering::SeqCst);
}

/// SIGINT and SIGTERM set a flag the robot polls between waits (Zenoh's
/// waits are not interrupted by signals; a wait lasts at most a cycle).
fn install_termination_flag() {
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGINT,
            on_termination as *const () as libc::sighandler_t,
        );
        libc::signal(
            libc::SIGTERM,
            on_termination as *const () as libc::sighandler_t,
        );
    }
}

fn terminated() -> bool {
    TERMINATED.load(Ordering::SeqCst)
}

/// A robot's client session in a run, before it has its ports.
pub struct ZenohRobotNode {
    run: RunId,
    id: u32,
    session: Session,
}

impl ZenohRobotNode {
    /// Connects robot `id` of `run` to the coordinator's router at
    /// `connect`, retrying until `deadline` (the coordinator may start later).
    pub fn connect(
        run: &RunId,
        id: u32,
        connect: &str,
        file: Option<&Path>,
        deadline: Instant,
        timeout_s: f64,
    ) -> Result<ZenohRobotNode, E> {
        install_termination_flag();
        let mut pause = Duration::from_millis(20);
        loop {
            let cfg = config(file, "client", "connect/endpoints", connect)?;
            match zenoh::open(cfg).wait() {
                Ok(session) => {
                    return Ok(ZenohRobotNode {
                        run: run.clone(),
                        id,
                        session,
                    })
                }
                Err(e) if Instant::now() < deadline && !terminated() => {
                    tracing::debug!(error = %e, "coordinator's router not reachable yet");
                    std::thread::sleep(pause);
                    pause = (pause * 2).min(Duration::from_millis(500));
                }
                Err(e) if terminated() => {
                    tracing::debug!(error = %e, "interrupted while connecting");
                    return Err(E::Terminated);
                }
                Err(e) => {
                    tracing::debug!(error = %e, "coordinator's router not reachable");
                    return Err(E::NoCoordinator {
                        run: run.to_string(),
                        secs: timeout_s,
                    });
                }
            }
        }
    }

    /// Queries the announcement until `deadline`.
    pub fn announcement(&self, deadline: Instant, timeout_s: f64) -> Result<Announcement, E> {
        while Instant::now() < deadline {
            if terminated() {
                return Err(E::Terminated);
            }
            let replies = self
                .session
                .get(key(&self.run, "announce"))
                .timeout(Duration::from_millis(500))
                .wait()
                .map_err(net("query the announcement"))?;
            if let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.into_result() {
                    return self.check(&sample.payload().to_bytes());
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Err(E::NoCoordinator {
            run: self.run.to_string(),
            secs: timeout_s,
        })
    }

    fn check(&self, bytes: &[u8]) -> Result<Announcement, E> {
        let m = decode_announce(bytes).map_err(|e| {
            E::Mismatch(format!(
                "the coordinator's announcement does not decode ({e}): use binaries of the same version (protocol {PROTOCOL_VERSION})"
            ))
        })?;
        let announced = Announcement::from_header(&m.header, m.scenario)?;
        if m.run != self.run.as_str() {
            return Err(E::Mismatch(format!(
                "the coordinator announced run {}, not {}",
                m.run, self.run
            )));
        }
        Ok(announced)
    }

    /// Declares the snapshot subscriber, the report publisher and this
    /// process's liveliness token (`incarnation` names it); returns once
    /// the coordinator's report subscriber is known (until `deadline`), so
    /// that the hello is not sent into the void.
    pub fn open(self, incarnation: u64, deadline: Instant) -> Result<ZenohRobot, E> {
        let s = &self.session;
        // One slot, newest wins: the lock-step tick only ever needs the latest.
        let snapshots = s
            .declare_subscriber(key(&self.run, "snapshot"))
            .with(RingChannel::new(1))
            .wait()
            .map_err(net("declare the snapshot subscriber"))?;
        let report = s
            .declare_publisher(key(&self.run, &format!("report/{}", self.id)))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(net("declare the report publisher"))?;
        wait_matched(&report, deadline)?;
        let alive = Arc::new(AtomicBool::new(true));
        let flag = alive.clone();
        let coordinator = s
            .liveliness()
            .declare_subscriber(key(&self.run, "alive/coordinator"))
            .history(true)
            .callback(move |sample| {
                flag.store(sample.kind() == SampleKind::Put, Ordering::SeqCst);
            })
            .wait()
            .map_err(net("watch the coordinator's token"))?;
        // Ids are not locked across hosts as they are on one host (a file
        // lock): a live token under this id is another process, wherever it
        // runs. The check after declaring settles two that start at once:
        // the later incarnation (the larger number) gives way.
        if !self.tokens_of_id(incarnation)?.is_empty() {
            return Err(E::Duplicate(self.id));
        }
        let token = s
            .liveliness()
            .declare_token(key(
                &self.run,
                &format!("alive/robot/{}/{incarnation}", self.id),
            ))
            .wait()
            .map_err(net("declare the robot's token"))?;
        if self
            .tokens_of_id(incarnation)?
            .iter()
            .any(|&other| other < incarnation)
        {
            return Err(E::Duplicate(self.id));
        }
        Ok(ZenohRobot {
            snapshots,
            next: None,
            report,
            coordinator_alive: alive,
            header: SnapshotHeader::default(),
            slots: Vec::new(),
            _coordinator: coordinator,
            _token: token,
            _node: self,
        })
    }
}

impl ZenohRobotNode {
    /// The incarnations other than `mine` whose tokens are alive under this id.
    fn tokens_of_id(&self, mine: u64) -> Result<Vec<u64>, E> {
        let prefix = key(&self.run, &format!("alive/robot/{}/", self.id));
        let replies = self
            .session
            .liveliness()
            .get(format!("{prefix}*"))
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(net("query the robot tokens"))?;
        let mut found = Vec::new();
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.into_result() else {
                continue;
            };
            let tail = sample.key_expr().as_str().strip_prefix(prefix.as_str());
            if let Some(other) = tail.and_then(|t| t.parse::<u64>().ok()) {
                if other != mine {
                    found.push(other);
                }
            }
        }
        Ok(found)
    }
}

fn wait_matched(p: &Publisher<'_>, deadline: Instant) -> Result<(), E> {
    loop {
        let status = p.matching_status().wait().map_err(net("matching status"))?;
        if status.matching() || Instant::now() >= deadline {
            return Ok(());
        }
        if terminated() {
            return Err(E::Terminated);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A robot's open Zenoh declarations.
pub struct ZenohRobot {
    snapshots: Subscriber<RingChannelHandler<Sample>>,
    /// A snapshot received by the wait, not read yet.
    next: Option<Sample>,
    report: Publisher<'static>,
    coordinator_alive: Arc<AtomicBool>,
    header: SnapshotHeader,
    slots: Vec<RobotSlot>,
    _coordinator: Subscriber<()>,
    _token: LivelinessToken,
    _node: ZenohRobotNode,
}

impl RobotLink for ZenohRobot {
    fn send(&mut self, r: &Report) -> Result<(), E> {
        let bytes = encode_report(r);
        self.report
            .put(bytes.to_vec())
            .wait()
            .map_err(net("put report"))
    }

    fn wait_tick(&mut self, timeout: Duration) -> Result<TickWait, E> {
        if self.next.is_some() {
            return Ok(TickWait::Tick);
        }
        let got = self
            .snapshots
            .recv_timeout(timeout)
            .map_err(net("wait for a snapshot"))?;
        if terminated() {
            return Ok(TickWait::Interrupted);
        }
        Ok(match got {
            Some(s) => {
                self.next = Some(s);
                TickWait::Tick
            }
            None => TickWait::Idle,
        })
    }

    fn latest<R>(&mut self, f: impl FnOnce(WireSnapshot<'_>) -> R) -> Result<Option<R>, E> {
        let sample = match self.next.take() {
            Some(s) => s,
            None => match self
                .snapshots
                .try_recv()
                .map_err(net("receive a snapshot"))?
            {
                Some(s) => s,
                None => return Ok(None),
            },
        };
        let bytes = sample.payload().to_bytes();
        if let Err(e) = decode_snapshot(&bytes, &mut self.header, &mut self.slots) {
            return Err(E::Mismatch(format!(
                "a snapshot does not decode ({e}): use binaries of the same version (protocol {PROTOCOL_VERSION})"
            )));
        }
        Ok(Some(f(WireSnapshot {
            header: &self.header,
            slots: &self.slots,
        })))
    }

    fn terminated(&self) -> bool {
        terminated()
    }

    fn coordinator_alive(&self) -> bool {
        self.coordinator_alive.load(Ordering::SeqCst)
    }
}
