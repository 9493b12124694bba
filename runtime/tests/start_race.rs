//! A robot that starts in the same instant as its coordinator: the
//! coordinator's start-up removes what a crashed run of the id left, and
//! must never take the files of a robot node that is being created.

use iceoryx2::prelude::*;
use ipc_types::{run_config, RunId};
use runtime::iox::{Iceoryx2Coordinator, RobotNode};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Removes the run's files when the test ends, passed or failed.
struct Cleanup(RunId);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = ipc_types::remove_run_leftovers(&self.0);
    }
}

/// How many nodes of the run iceoryx2 lists as alive.
fn alive_nodes(run: &RunId) -> usize {
    let mut n = 0;
    let _ = Node::<ipc::Service>::list(&run_config(run), |s| {
        if matches!(s, NodeState::Alive(_)) {
            n += 1;
        }
        CallbackProgression::Continue
    });
    n
}

#[test]
fn a_coordinator_start_up_never_takes_a_robot_node_being_created() {
    let rid = RunId::parse(&format!("sr{}", std::process::id() % 1_000_000)).expect("id");
    let _cleanup = Cleanup(rid.clone());
    let stop = Arc::new(AtomicBool::new(false));
    let cleaner = {
        let (rid, stop) = (rid.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut passes = 0u32;
            while !stop.load(Ordering::Relaxed) {
                Iceoryx2Coordinator::prepare(&rid).expect("prepare");
                passes += 1;
                // Room for the robot's lock between passes (a coordinator
                // prepares once; this one models many starting in a row).
                std::thread::sleep(Duration::from_micros(100));
            }
            passes
        })
    };
    let end = Instant::now() + Duration::from_secs(3);
    let mut created = 0u32;
    while Instant::now() < end {
        let node = RobotNode::create(&rid, 0);
        let node = node.unwrap_or_else(|e| panic!("create #{created}: {e}"));
        // A node that was created stays listed while it lives, whatever
        // the coordinator's start-up removes meanwhile.
        std::thread::sleep(Duration::from_micros(200));
        assert_eq!(alive_nodes(&rid), 1, "node #{created} lost its files");
        drop(node);
        created += 1;
    }
    stop.store(true, Ordering::Relaxed);
    let passes = cleaner.join().expect("cleaner");
    assert!(
        created > 20 && passes > 20,
        "{created} nodes, {passes} passes"
    );
}
