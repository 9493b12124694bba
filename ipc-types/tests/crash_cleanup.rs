//! Multi-process behaviour: a robot process that dies without cleanup (dead node) and
//! `Node::wait` reacting to SIGTERM / SIGINT. The test binary re-executes itself as the child
//! (`child_process` test, active only when `FPF_CHILD_MODE` is set).

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use iceoryx2::node::{NodeView, NodeWaitFailure};
use iceoryx2::prelude::*;
use ipc_types::*;

use common::{assert_clean_and_remove, fresh_run, Watchdog};

const CHILD_ROBOT: u32 = 5;

fn spawn_child(mode: &str, run: &RunId) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_process",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("FPF_CHILD_MODE", mode)
        .env("FPF_CHILD_RUN", run.as_str())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Reads the child's stdout until a line containing `tag` shows up; returns the rest of it.
fn read_tag(lines: &mut impl Iterator<Item = std::io::Result<String>>, tag: &str) -> String {
    for line in lines.by_ref() {
        let line = line.unwrap();
        // the harness prints "test child_process ... " without a newline before our output
        if let Some(pos) = line.find(tag) {
            return line[pos + tag.len()..].trim().to_owned();
        }
        eprintln!("child: {line}");
    }
    panic!("child ended without printing {tag}");
}

/// The child side. Does nothing in a normal test run.
#[test]
fn child_process() {
    let (Ok(mode), Ok(run)) = (
        std::env::var("FPF_CHILD_MODE"),
        std::env::var("FPF_CHILD_RUN"),
    ) else {
        return;
    };
    let run = RunId::parse(&run).unwrap();
    let node = node_builder(&run)
        .expect("prepare the run")
        .name(&NodeName::new(&format!("robot-{CHILD_ROBOT}")).unwrap())
        .create::<ipc::Service>()
        .unwrap();
    match mode.as_str() {
        "crash" => {
            let snap = node
                .service_builder(&snapshot_service())
                .publish_subscribe::<[RobotSlot]>()
                .user_header::<SnapshotHeader>()
                .open()
                .unwrap();
            let _snap_sub = snap.subscriber_builder().create().unwrap();
            let report = node
                .service_builder(&report_service())
                .publish_subscribe::<Report>()
                .create()
                .unwrap();
            let report_pub = report.publisher_builder().create().unwrap();
            report_pub.send_copy(Report::default()).unwrap();
            let done = node.service_builder(&done_event()).event().open().unwrap();
            let notifier = done.notifier_builder().create().unwrap();
            assert_eq!(
                notifier
                    .notify_with_custom_event_id(done_event_id(CHILD_ROBOT))
                    .unwrap(),
                1
            );
            println!("CRASHING");
            // exit without running any destructor: the node becomes "dead"
            std::process::exit(0);
        }
        "wait" => {
            // the first wait() installs iceoryx2's SIGINT/SIGTERM capture handler
            node.wait(Duration::ZERO).unwrap();
            println!("READY {}", std::process::id());
            let first = loop {
                match node.wait(Duration::from_millis(20)) {
                    Ok(()) => continue,
                    Err(e) => break e,
                }
            };
            let second = node.wait(Duration::from_millis(1));
            let third = node.wait(Duration::from_millis(1));
            println!("FIRST {first:?}");
            println!("SECOND {second:?}");
            println!("THIRD {third:?}");
            drop(node);
        }
        "listen" | "listen_raw" => {
            if mode == "listen" {
                // installs iceoryx2's SIGINT/SIGTERM capture handler; without this call
                // ("listen_raw") the default action applies and SIGTERM kills the process
                node.wait(Duration::ZERO).unwrap();
            }
            let report = node
                .service_builder(&report_service())
                .publish_subscribe::<Report>()
                .create()
                .unwrap();
            let publisher = report.publisher_builder().create().unwrap();
            let tick = node
                .service_builder(&tick_event())
                .event()
                .create()
                .unwrap();
            let listener = tick.listener_builder().create().unwrap();
            println!("READY {}", std::process::id());
            let start = std::time::Instant::now();
            let first = listener.timed_wait(|_| (), Duration::from_secs(1));
            let elapsed = start.elapsed();
            let second = node.wait(Duration::from_millis(1));
            let third = node.wait(Duration::from_millis(1));
            println!("FIRST {first:?} after {} ms", elapsed.as_millis());
            println!("SECOND {second:?}");
            println!("THIRD {third:?}");
            drop((listener, tick, publisher, report));
            drop(node);
        }
        m => panic!("unknown child mode {m}"),
    }
}

#[test]
fn dead_robot_is_cleaned_up() {
    let _wd = Watchdog::new("dead_robot_is_cleaned_up", Duration::from_secs(60));
    let run = fresh_run();
    let cfg = run_config(&run);
    let coord = node_builder(&run)
        .expect("prepare the run")
        .name(&NodeName::new("coordinator").unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let snap = coord
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .max_subscribers(4)
        .create()
        .unwrap();
    let snap_pub = snap
        .publisher_builder()
        .initial_max_slice_len(8)
        .create()
        .unwrap();
    let done = coord
        .service_builder(&done_event())
        .event()
        .max_notifiers(4)
        .event_id_max_value(63)
        .create()
        .unwrap();
    let done_listener = done.listener_builder().create().unwrap();

    for round in 0..2 {
        let mut child = spawn_child("crash", &run);
        let child_pid = child.id();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        read_tag(&mut lines, "CRASHING");
        assert!(child.wait().unwrap().success());

        // the notification survives the notifier's death
        let mut acts = Vec::new();
        done_listener
            .timed_wait(
                |a| acts.push((a.id.as_value(), a.count)),
                Duration::from_secs(5),
            )
            .unwrap();
        assert_eq!(acts, vec![(CHILD_ROBOT as usize, 1)]);

        // the dead node is visible and its services still exist
        let mut dead = Vec::new();
        Node::<ipc::Service>::list(&cfg, |state| {
            if let NodeState::Dead(view) = state {
                dead.push(view);
            }
            CallbackProgression::Continue
        })
        .unwrap();
        assert_eq!(dead.len(), 1);
        let details = dead[0].details().clone().unwrap();
        assert_eq!(details.name().as_str(), format!("robot-{CHILD_ROBOT}"));
        assert_eq!(details.process_id().value() as u32, child_pid);
        assert!(ipc::Service::does_exist(
            &report_service(),
            &cfg,
            MessagingPattern::PublishSubscribe
        )
        .unwrap());

        if round == 0 {
            // explicit per-node cleanup
            dead.pop().unwrap().try_remove_stale_resources().unwrap();
        } else {
            // or everything at once via a live node
            drop(dead);
            let state = coord.try_cleanup_dead_nodes();
            assert_eq!((state.cleanups, state.failed_cleanups), (1, 0));
        }

        let mut states = Vec::new();
        Node::<ipc::Service>::list(&cfg, |s| {
            states.push(matches!(s, NodeState::Alive(_)));
            CallbackProgression::Continue
        })
        .unwrap();
        assert_eq!(states, vec![true], "only the coordinator is left");
        // a service whose only node died is removed together with the node
        assert!(!ipc::Service::does_exist(
            &report_service(),
            &cfg,
            MessagingPattern::PublishSubscribe
        )
        .unwrap());
        // the dead subscriber is gone from the snapshot service
        let s = snap_pub
            .loan_slice_uninit(8)
            .unwrap()
            .write_from_fn(|_| RobotSlot::default());
        assert_eq!(s.send().unwrap(), 0);
        let details = ipc::Service::details(
            &snapshot_service(),
            &cfg,
            MessagingPattern::PublishSubscribe,
        )
        .unwrap()
        .unwrap();
        assert_eq!(details.dynamic_details.unwrap().nodes.len(), 1);
    }

    drop((done_listener, done, snap_pub, snap));
    drop(coord);
    assert_clean_and_remove(&run);
}

fn signal_child(mode: &str, signal: &str) -> (String, String, String) {
    let run = fresh_run();
    let mut child = spawn_child(mode, &run);
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let pid = read_tag(&mut lines, "READY");
    std::thread::sleep(Duration::from_millis(100));
    let st = Command::new("kill").args([signal, &pid]).status().unwrap();
    assert!(st.success());
    let first = read_tag(&mut lines, "FIRST");
    let second = read_tag(&mut lines, "SECOND");
    let third = read_tag(&mut lines, "THIRD");
    assert!(
        child.wait().unwrap().success(),
        "signal must not kill the child"
    );
    assert_clean_and_remove(&run);
    (first, second, third)
}

#[test]
fn node_wait_reports_termination_signals() {
    let _wd = Watchdog::new(
        "node_wait_reports_termination_signals",
        Duration::from_secs(60),
    );
    // SIGTERM/SIGINT interrupt the nanosleep inside wait() -> Interrupt; the next wait() sees
    // the captured signal -> TerminationRequest; the one after that is Ok again (consumed).
    for sig in ["-TERM", "-INT"] {
        let (first, second, third) = signal_child("wait", sig);
        eprintln!("{sig}: first={first} second={second} third={third}");
        assert!(
            first == format!("{:?}", NodeWaitFailure::Interrupt)
                || first == format!("{:?}", NodeWaitFailure::TerminationRequest),
            "{sig}: {first}"
        );
        if first == format!("{:?}", NodeWaitFailure::Interrupt) {
            assert_eq!(
                second,
                format!("{:?}", Err::<(), _>(NodeWaitFailure::TerminationRequest))
            );
            assert_eq!(third, "Ok(())");
        }
    }
}

#[test]
fn listener_wait_and_termination_signals() {
    let _wd = Watchdog::new(
        "listener_wait_and_termination_signals",
        Duration::from_secs(60),
    );
    // Once the handler is installed the process survives SIGTERM/SIGINT. A listener wait is
    // only interrupted (Err(InterruptSignal)) if the signal happens to hit the waiting thread;
    // a process-directed signal usually lands on another thread (here: the test harness main
    // thread), so the wait runs to its timeout and returns Ok(0). Either way the signal stays
    // pending for the next node.wait().
    for sig in ["-TERM", "-INT"] {
        let (first, second, third) = signal_child("listen", sig);
        eprintln!("{sig}: first={first} second={second} third={third}");
        assert!(
            first.starts_with("Ok(0)") || first.starts_with("Err(InterruptSignal)"),
            "{sig}: {first}"
        );
        assert_eq!(second, "Err(TerminationRequest)", "{sig}");
        assert_eq!(third, "Ok(())", "{sig}");
    }
}

#[test]
fn sigterm_kills_process_that_never_called_node_wait() {
    let _wd = Watchdog::new(
        "sigterm_kills_process_that_never_called_node_wait",
        Duration::from_secs(60),
    );
    let run = fresh_run();
    let mut child = spawn_child("listen_raw", &run);
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let pid = read_tag(&mut lines, "READY");
    std::thread::sleep(Duration::from_millis(100));
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let status = child.wait().unwrap();
    assert!(!status.success(), "killed by SIGTERM");
    drop(lines);

    // the killed process left a dead node with services and shm behind ...
    let cfg = run_config(&run);
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(&cfg, |s| {
        if let NodeState::Dead(v) = s {
            dead.push(v);
        }
        CallbackProgression::Continue
    })
    .unwrap();
    assert_eq!(dead.len(), 1);
    assert!(list_run_leftovers(&run).unwrap().len() > 1);
    // ... which a process without any node of its own can clean up
    dead.pop().unwrap().try_remove_stale_resources().unwrap();
    assert!(!ipc::Service::does_exist(&tick_event(), &cfg, MessagingPattern::Event).unwrap());
    assert_clean_and_remove(&run);
}
