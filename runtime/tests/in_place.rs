//! The futex page's snapshot in place, over real iceoryx2 services in one
//! process: a robot reads the one sample at each broadcast and only then, a
//! read that overlaps the coordinator's rewrite is dropped, and a robot
//! that subscribes after the sample was sent still gets it (history).

use formation::AgentState;
use ipc_types::wake::WakeMode;
use ipc_types::{RunId, SnapshotKind};
use runtime::iox::{Iceoryx2Coordinator, Iceoryx2Robot, RobotNode};
use runtime::{Announcement, CoordinatorLink, RobotLink, SnapshotOut, TickWait};
use std::time::{Duration, Instant};

const N: usize = 2;

fn run_id() -> RunId {
    RunId::parse(&format!("ip{}", std::process::id() % 1_000_000)).expect("valid id")
}

/// Removes the run's files when the test ends, passed or failed.
struct Cleanup(RunId);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = ipc_types::remove_run_leftovers(&self.0);
    }
}

/// Tick `tick`'s snapshot of `N` members at rest.
fn publish(c: &mut Iceoryx2Coordinator, tick: u64) {
    let robots = [Some(AgentState::default()); N];
    let snap = SnapshotOut {
        tick,
        kind: SnapshotKind::Tick,
        generation: 1,
        hash: &[7; 32],
        va: AgentState::default(),
        robots: &robots,
        incarnation: &[1; N],
        order: &[],
        trail: &[],
        follow: &[false; N],
        shape: formation::shape::ShapeFrame::RING,
        deadline_ms: 1000,
    };
    c.begin_tick(N as u32);
    c.publish(&snap).expect("publish");
}

/// Robot `id`'s ports, as the announcement `ann` asks (read here from the
/// test, not the service: the coordinator's publisher would have to update
/// its connections meanwhile, from another thread).
fn robot(rid: &RunId, id: u32, ann: &Announcement) -> Iceoryx2Robot {
    let deadline = Instant::now() + Duration::from_secs(10);
    let node = RobotNode::create(rid, id).expect("robot node");
    node.open(ann, N, deadline).expect("robot ports")
}

/// The tick of the snapshot the robot reads after its next wake-up.
fn next_tick(r: &mut Iceoryx2Robot) -> Option<u64> {
    assert_eq!(
        r.wait_tick(Duration::from_secs(5)).expect("wait"),
        TickWait::Tick
    );
    r.latest(|s| s.header.tick).expect("latest")
}

#[test]
fn robots_read_the_rewritten_sample_and_drop_a_read_that_overlaps_a_rewrite() {
    let rid = run_id();
    let _cleanup = Cleanup(rid.clone());
    Iceoryx2Coordinator::prepare(&rid).expect("prepare");
    let ann = Announcement {
        scenario: "{}".into(),
        scenario_hash: [7; 32],
        coordinator_pid: std::process::id(),
        wake: WakeMode::Futex as u32,
    };
    let mut c = Iceoryx2Coordinator::open(&rid, N, WakeMode::Futex, &ann).expect("open");
    let mut a = robot(&rid, 0, &ann);
    c.prepare_ticks();
    publish(&mut c, 1);
    c.wake().expect("wake");
    // The first tick's sample, whose slots each fill one cache line of it,
    // not two.
    assert_eq!(
        a.wait_tick(Duration::from_secs(5)).expect("wait"),
        TickWait::Tick
    );
    let first = a.latest(|s| (s.header.tick, s.slots.as_ptr() as usize % 64));
    assert_eq!(first.expect("latest"), Some((1, 0)));

    // No broadcast since: no new snapshot, though the sample is still there.
    assert_eq!(a.latest(|s| s.header.tick).expect("latest"), None);

    // Rewritten in place: the robot sees tick 2 in the same sample.
    publish(&mut c, 2);
    c.wake().expect("wake");
    assert_eq!(next_tick(&mut a), Some(2));

    // A read during which the coordinator rewrites the sample is dropped.
    publish(&mut c, 3);
    c.wake().expect("wake");
    assert_eq!(
        a.wait_tick(Duration::from_secs(5)).expect("wait"),
        TickWait::Tick
    );
    let torn = a
        .latest(|s| {
            let t = s.header.tick;
            publish(&mut c, 4);
            t
        })
        .expect("latest");
    assert_eq!(torn, None, "the read overlapped the rewrite to tick 4");
    c.wake().expect("wake");
    assert_eq!(next_tick(&mut a), Some(4));

    // A robot that subscribes after the sample was sent gets it from the
    // service's history once the coordinator updates its connections.
    let mut b = robot(&rid, 1, &ann);
    c.refresh();
    publish(&mut c, 5);
    c.wake().expect("wake");
    assert_eq!(next_tick(&mut b), Some(5), "the late robot's first read");
    assert_eq!(next_tick(&mut a), Some(5));
    drop((a, b));
    c.close(Duration::ZERO);
}
