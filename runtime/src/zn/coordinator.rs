//! The coordinator's end of the Zenoh transport (a router).

use super::{config, key, net};
use crate::codec::SnapshotOut;
use crate::transport::{Announcement, CoordinatorLink, TransportError};
use ipc_types::bytes::{decode_report, encode_announce, encode_snapshot, AnnounceMessage};
use ipc_types::{Report, RunId};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// Reports kept per robot before the oldest is dropped: a robot that
/// floods its channel costs bounded memory (only the newest counts).
const QUEUE: usize = 16;

/// Which robot processes hold a liveliness token, by id.
#[derive(Debug, Default)]
struct Presence {
    tokens: BTreeMap<u32, BTreeSet<String>>,
}

impl Presence {
    /// `alive/robot/<id>/<incarnation>` appeared or went.
    fn note(&mut self, key: &str, kind: SampleKind) {
        let mut parts = key.rsplit('/');
        let (Some(inc), Some(id)) = (parts.next(), parts.next().and_then(|s| s.parse().ok()))
        else {
            return;
        };
        let set = self.tokens.entry(id).or_default();
        match kind {
            SampleKind::Put => set.insert(inc.to_string()),
            SampleKind::Delete => set.remove(inc),
        };
    }

    /// Robots that held a token and hold none now.
    fn gone(&self) -> Vec<u32> {
        let empty = |(id, s): (&u32, &BTreeSet<String>)| s.is_empty().then_some(*id);
        self.tokens.iter().filter_map(empty).collect()
    }

    fn any(&self) -> bool {
        self.tokens.values().any(|s| !s.is_empty())
    }
}

/// The coordinator's Zenoh session and declarations of one run.
pub struct ZenohCoordinator {
    snapshot: Publisher<'static>,
    inbox: Receiver<(usize, Report)>,
    queued: Vec<VecDeque<Report>>,
    presence: Arc<Mutex<Presence>>,
    buf: Vec<u8>,
    _reports: Subscriber<()>,
    _alive: Subscriber<()>,
    _announce: Queryable<()>,
    _token: LivelinessToken,
    session: Session,
}

impl ZenohCoordinator {
    /// Opens a router session listening on `listen` and declares the
    /// run's keys; the announcement is answered from then on.
    pub fn open(
        run: &RunId,
        capacity: usize,
        listen: &str,
        file: Option<&Path>,
        announcement: &Announcement,
    ) -> Result<ZenohCoordinator, TransportError> {
        let cfg = config(file, "router", "listen/endpoints", listen)?;
        let session = zenoh::open(cfg)
            .wait()
            .map_err(net("open the zenoh router"))?;
        let snapshot = session
            .declare_publisher(key(run, "snapshot"))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(net("declare the snapshot publisher"))?;
        let (tx, inbox) = std::sync::mpsc::channel();
        let reports = declare_reports(&session, run, capacity, tx)?;
        let presence = Arc::new(Mutex::new(Presence::default()));
        let alive = declare_presence(&session, run, presence.clone())?;
        let announce = declare_announce(&session, run, announcement)?;
        let token = session
            .liveliness()
            .declare_token(key(run, "alive/coordinator"))
            .wait()
            .map_err(net("declare the coordinator's token"))?;
        Ok(ZenohCoordinator {
            snapshot,
            inbox,
            queued: (0..capacity).map(|_| VecDeque::new()).collect(),
            presence,
            buf: Vec::new(),
            _reports: reports,
            _alive: alive,
            _announce: announce,
            _token: token,
            session,
        })
    }

    fn queue(&mut self, (id, r): (usize, Report), ids: &mut Vec<usize>) {
        let q = &mut self.queued[id];
        if q.len() == QUEUE {
            q.pop_front();
        }
        q.push_back(r);
        ids.push(id);
    }

    fn drain(&mut self, ids: &mut Vec<usize>) {
        while let Ok(m) = self.inbox.try_recv() {
            self.queue(m, ids);
        }
    }

    fn wait(&mut self, timeout: Duration, ids: &mut Vec<usize>) -> bool {
        match self.inbox.recv_timeout(timeout) {
            Ok(m) => {
                self.queue(m, ids);
                self.drain(ids);
                false
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => true,
        }
    }
}

/// Every robot's reports, decoded in Zenoh's thread and handed over with
/// the id of the key they came on (what the robot claims is checked later).
fn declare_reports(
    session: &Session,
    run: &RunId,
    capacity: usize,
    tx: Sender<(usize, Report)>,
) -> Result<Subscriber<()>, TransportError> {
    let tx = Mutex::new(tx);
    session
        .declare_subscriber(key(run, "report/*"))
        .callback(move |sample| {
            let id = sample.key_expr().as_str().rsplit('/').next();
            let Some(id) = id
                .and_then(|s| s.parse::<usize>().ok())
                .filter(|&i| i < capacity)
            else {
                return;
            };
            match decode_report(&sample.payload().to_bytes()) {
                Ok(r) => {
                    let _ = tx.lock().map(|t| t.send((id, r)));
                }
                Err(e) => tracing::warn!(robot = id, error = %e, "undecodable report dropped"),
            }
        })
        .wait()
        .map_err(net("declare the report subscriber"))
}

fn declare_presence(
    session: &Session,
    run: &RunId,
    presence: Arc<Mutex<Presence>>,
) -> Result<Subscriber<()>, TransportError> {
    session
        .liveliness()
        .declare_subscriber(key(run, "alive/robot/**"))
        .history(true)
        .callback(move |sample| {
            if let Ok(mut p) = presence.lock() {
                p.note(sample.key_expr().as_str(), sample.kind());
            }
        })
        .wait()
        .map_err(net("declare the liveliness subscriber"))
}

fn declare_announce(
    session: &Session,
    run: &RunId,
    a: &Announcement,
) -> Result<Queryable<()>, TransportError> {
    let message = encode_announce(&AnnounceMessage {
        header: a.header(),
        run: run.to_string(),
        scenario: a.scenario.clone(),
    });
    let k = key(run, "announce");
    session
        .declare_queryable(k.clone())
        .callback(move |query| {
            if let Err(e) = query.reply(k.clone(), message.clone()).wait() {
                tracing::warn!(error = %e, "announcement reply failed");
            }
        })
        .wait()
        .map_err(net("declare the announcement"))
}

impl CoordinatorLink for ZenohCoordinator {
    fn refresh(&mut self) {}

    fn prepare_ticks(&mut self) {}

    fn begin_tick(&mut self, _members: u32) {}

    fn publish(&mut self, snap: &SnapshotOut<'_>) -> Result<(), TransportError> {
        let slots = (0..snap.robots.len()).map(|i| snap.slot(i));
        encode_snapshot(&snap.header(), slots, &mut self.buf);
        self.snapshot
            .put(self.buf.clone())
            .wait()
            .map_err(net("put snapshot"))
    }

    fn wake(&mut self) -> Result<Option<usize>, TransportError> {
        // The put is the wake-up.
        Ok(None)
    }

    fn wait_control(&mut self, timeout: Duration, ids: &mut Vec<usize>) {
        self.wait(timeout, ids);
    }

    fn wait_reports(&mut self, _pending: &[bool], timeout: Duration, ids: &mut Vec<usize>) -> bool {
        self.wait(timeout, ids)
    }

    fn poll_reports(&mut self, _pending: &[bool], ids: &mut Vec<usize>) {
        self.drain(ids);
    }

    fn take_report(&mut self, id: usize) -> Option<Report> {
        self.queued.get_mut(id)?.pop_front()
    }

    fn one_report_per_signal(&self) -> bool {
        false
    }

    fn lower_expected(&mut self, _n: u32) {}

    fn dead_robots(&self) -> Vec<u32> {
        self.presence.lock().map(|p| p.gone()).unwrap_or_default()
    }

    fn process_gone(&self, id: usize, _pid: u32) -> bool {
        // A pid means nothing on another host; the robot's token does.
        self.presence
            .lock()
            .is_ok_and(|p| p.tokens.get(&(id as u32)).is_some_and(|s| s.is_empty()))
    }

    fn gone_cause(&self) -> &'static str {
        "its Zenoh link closed or its lease expired"
    }

    fn clean_dead(&mut self) -> usize {
        0
    }

    fn close(self, grace: Duration) {
        let end = Instant::now() + grace;
        while self.presence.lock().is_ok_and(|p| p.any()) && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Err(e) = self.session.close().wait() {
            tracing::warn!(error = %e, "zenoh session did not close cleanly");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presence_tracks_tokens_per_robot() {
        let mut p = Presence::default();
        p.note("fpf/r/alive/robot/3/100", SampleKind::Put);
        p.note("fpf/r/alive/robot/4/200", SampleKind::Put);
        assert!(p.gone().is_empty() && p.any());
        p.note("fpf/r/alive/robot/3/101", SampleKind::Put);
        p.note("fpf/r/alive/robot/3/100", SampleKind::Delete);
        assert!(
            p.gone().is_empty(),
            "a restarted robot's new token keeps it present"
        );
        p.note("fpf/r/alive/robot/3/101", SampleKind::Delete);
        assert_eq!(p.gone(), vec![3]);
        p.note("fpf/r/alive/robot/x/1", SampleKind::Put);
        assert_eq!(p.tokens.len(), 2);
    }
}
