//! End-to-end smoke tests of the wire contract over real iceoryx2 shared memory
//! (single process, several nodes in one thread — `ipc::Service` ports are not `Send`).

mod common;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::{Notifier, NotifierNotifyError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use ipc_types::*;

use common::{assert_clean_and_remove, fresh_run, Watchdog};

type SnapshotFactory = publish_subscribe::PortFactory<ipc::Service, [RobotSlot], SnapshotHeader>;
type ReportFactory = publish_subscribe::PortFactory<ipc::Service, Report, ()>;
type EventFactory = event::PortFactory<ipc::Service>;

const CAPACITY: usize = 64;
const ROBOTS: [u32; 3] = [3, 17, 42];
const HASH: [u8; 32] = [0xab; 32];

fn slot(i: usize) -> RobotSlot {
    let member = ROBOTS.contains(&(i as u32));
    RobotSlot {
        id: i as u32,
        status: if member {
            SlotStatus::Member.as_u32()
        } else {
            SlotStatus::Vacant.as_u32()
        },
        incarnation: 1000 + i as u64,
        pos: [i as f64, -(i as f64)],
        vel: [0.5 * i as f64, 0.25],
        ..Default::default()
    }
}

#[test]
fn snapshot_reports_done_and_cleanup() {
    let _wd = Watchdog::new("snapshot_reports_done_and_cleanup", Duration::from_secs(60));
    let run = fresh_run();
    let cfg = run_config(&run);

    let coord = node_builder(&run)
        .expect("prepare the run")
        .name(&NodeName::new("coordinator").unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let robots: Vec<Node<ipc::Service>> = ROBOTS
        .iter()
        .map(|id| {
            node_builder(&run)
                .expect("prepare the run")
                .name(&NodeName::new(&format!("robot-{id}")).unwrap())
                .create::<ipc::Service>()
                .unwrap()
        })
        .collect();

    // ---------------------------------------------------------------- snapshot (coordinator)
    let snap_svc = coord
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .max_publishers(1)
        .max_subscribers(ROBOTS.len())
        .max_nodes(ROBOTS.len() + 1)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .create()
        .unwrap();
    let snap_pub = snap_svc
        .publisher_builder()
        .initial_max_slice_len(CAPACITY)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(1)
        .create()
        .unwrap();

    // tick event: coordinator notifies, every robot listens
    let tick_svc = coord
        .service_builder(&tick_event())
        .event()
        .max_notifiers(1)
        .max_listeners(ROBOTS.len())
        .max_nodes(ROBOTS.len() + 1)
        .event_id_max_value(0)
        .create()
        .unwrap();
    let tick_notifier = tick_svc.notifier_builder().create().unwrap();

    // done event: every robot notifies with EventId = robot id, coordinator listens
    let done_svc = coord
        .service_builder(&done_event())
        .event()
        .max_notifiers(ROBOTS.len())
        .max_listeners(1)
        .max_nodes(ROBOTS.len() + 1)
        .event_id_max_value(CAPACITY - 1)
        .create()
        .unwrap();
    let done_listener = done_svc.listener_builder().create().unwrap();

    // ---------------------------------------------------------------- robots
    struct Robot {
        id: u32,
        snap_sub: Subscriber<ipc::Service, [RobotSlot], SnapshotHeader>,
        tick_listener: Listener<ipc::Service>,
        done_notifier: Notifier<ipc::Service>,
        report_pub: Publisher<ipc::Service, Report, ()>,
        // keep the service port factories alive as long as the ports
        _snap: SnapshotFactory,
        _tick: EventFactory,
        _done: EventFactory,
        _report: ReportFactory,
    }

    let mut bots = Vec::new();
    for (node, &id) in robots.iter().zip(ROBOTS.iter()) {
        let snap = node
            .service_builder(&snapshot_service())
            .publish_subscribe::<[RobotSlot]>()
            .user_header::<SnapshotHeader>()
            .open()
            .unwrap();
        let snap_sub = snap.subscriber_builder().create().unwrap();
        let tick = node.service_builder(&tick_event()).event().open().unwrap();
        let tick_listener = tick.listener_builder().create().unwrap();
        let done = node.service_builder(&done_event()).event().open().unwrap();
        let done_notifier = done.notifier_builder().create().unwrap();
        let report = node
            .service_builder(&service_name(&format!("smoke/report/{id}")).unwrap())
            .publish_subscribe::<Report>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .history_size(0)
            .subscriber_max_buffer_size(2)
            .enable_safe_overflow(true)
            .create()
            .unwrap();
        let report_pub = report.publisher_builder().create().unwrap();
        bots.push(Robot {
            id,
            snap_sub,
            tick_listener,
            done_notifier,
            report_pub,
            _snap: snap,
            _tick: tick,
            _done: done,
            _report: report,
        });
    }

    // opening with the wrong payload type fails
    let wrong = coord
        .service_builder(&snapshot_service())
        .publish_subscribe::<[Report]>()
        .user_header::<SnapshotHeader>()
        .open();
    assert!(matches!(
        wrong,
        Err(PublishSubscribeOpenError::IncompatibleTypes)
    ));

    // coordinator opens every report service and subscribes
    let mut report_subs = BTreeMap::new();
    for &id in &ROBOTS {
        let svc = coord
            .service_builder(&service_name(&format!("smoke/report/{id}")).unwrap())
            .publish_subscribe::<Report>()
            .open()
            .unwrap();
        let sub = svc.subscriber_builder().create().unwrap();
        report_subs.insert(id, (svc, sub));
    }

    // ---------------------------------------------------------------- one tick
    let header = SnapshotHeader {
        protocol_version: PROTOCOL_VERSION,
        kind: SnapshotKind::Tick.as_u32(),
        tick: 7,
        generation: 2,
        scenario_hash: HASH,
        capacity: CAPACITY as u32,
        members: ROBOTS.len() as u32,
        va_pos: [1.0, 2.0],
        va_vel: [0.1, 0.2],
        shape_axes: [1.0, 1.0],
        shape_heading: [1.0, 0.0],
        deadline_ms: 50,
        ordered: 0,
        trail: [[0.5, 0.0]; ipc_types::wire::TRAIL_LEN],
        trail_len: 1,
        check: 0,
    }
    .sealed();
    let mut sample = snap_pub.loan_slice_uninit(CAPACITY).unwrap();
    *sample.user_header_mut() = header;
    let sample = sample.write_from_fn(slot);
    assert_eq!(
        sample.send().unwrap(),
        ROBOTS.len(),
        "delivered to every subscriber"
    );

    assert_eq!(
        tick_notifier.notify().unwrap(),
        ROBOTS.len(),
        "notify() = listeners reached"
    );

    for bot in &bots {
        // wake-up: default event id 0, counted once
        let mut acts = Vec::new();
        bot.tick_listener
            .timed_wait(
                |a| acts.push((a.id.as_value(), a.count)),
                Duration::from_secs(5),
            )
            .unwrap();
        assert_eq!(acts, vec![(0, 1)]);

        let s = bot.snap_sub.receive().unwrap().expect("snapshot");
        assert_eq!(*s.user_header(), header);
        assert_eq!(s.user_header().snapshot_kind(), Some(SnapshotKind::Tick));
        let slots: &[RobotSlot] = s.payload();
        assert_eq!(slots.len(), CAPACITY);
        assert_eq!(s.header().number_of_elements(), CAPACITY as u64);
        for (i, sl) in slots.iter().enumerate() {
            assert_eq!(*sl, slot(i));
        }
        let me = &slots[bot.id as usize];
        assert_eq!(me.slot_status(), Some(SlotStatus::Member));
        assert!(bot.snap_sub.receive().unwrap().is_none());

        let report = Report {
            protocol_version: PROTOCOL_VERSION,
            kind: ReportKind::Step.as_u32(),
            robot: bot.id,
            pid: std::process::id(),
            tick: s.user_header().tick,
            incarnation: me.incarnation,
            scenario_hash: s.user_header().scenario_hash,
            pos: [me.pos[0] + 1.0, me.pos[1]],
            vel: me.vel,
            flags: 0,
            _reserved: 0,
        };
        drop(s);
        assert_eq!(bot.report_pub.send_copy(report).unwrap(), 1);
        assert_eq!(
            bot.done_notifier
                .notify_with_custom_event_id(done_event_id(bot.id))
                .unwrap(),
            1
        );
    }

    // out-of-range event ids are rejected
    assert_eq!(
        bots[0]
            .done_notifier
            .notify_with_custom_event_id(EventId::new(CAPACITY)),
        Err(NotifierNotifyError::EventIdOutOfBounds)
    );

    // coordinator collects exactly the robot ids, then reads only those subscribers
    let mut got: BTreeMap<usize, u64> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    while got.len() < ROBOTS.len() && Instant::now() < deadline {
        done_listener
            .timed_wait(
                |a| *got.entry(a.id.as_value()).or_default() += a.count,
                Duration::from_millis(500),
            )
            .unwrap();
    }
    let expected: BTreeMap<usize, u64> = ROBOTS.iter().map(|&r| (r as usize, 1)).collect();
    assert_eq!(got, expected);
    // nothing more pending
    assert_eq!(
        done_listener
            .try_wait(|_| panic!("unexpected event"))
            .unwrap(),
        0
    );

    for &id in got.keys() {
        let (_, sub) = &report_subs[&(id as u32)];
        let r = sub.receive().unwrap().expect("report");
        assert_eq!(r.robot as usize, id);
        assert_eq!(r.report_kind(), Some(ReportKind::Step));
        assert_eq!(r.tick, 7);
        assert_eq!(r.scenario_hash, HASH);
        assert_eq!(r.pos, [id as f64 + 1.0, -(id as f64)]);
        assert!(sub.receive().unwrap().is_none());
    }

    // same id notified twice before the wait is reported once with count 2
    bots[1]
        .done_notifier
        .notify_with_custom_event_id(done_event_id(17))
        .unwrap();
    bots[1]
        .done_notifier
        .notify_with_custom_event_id(done_event_id(17))
        .unwrap();
    let mut acts = Vec::new();
    let n = done_listener
        .timed_wait(
            |a| acts.push((a.id.as_value(), a.count)),
            Duration::from_secs(5),
        )
        .unwrap();
    assert_eq!((n, acts), (2, vec![(17, 2)]));

    // ---------------------------------------------------------------- introspection
    let mut alive = 0;
    let mut names = Vec::new();
    Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Alive(view) = &state {
            alive += 1;
            use iceoryx2::node::NodeView;
            names.push(view.details().as_ref().unwrap().name().as_str().to_owned());
        }
        CallbackProgression::Continue
    })
    .unwrap();
    names.sort();
    assert_eq!(alive, 1 + ROBOTS.len());
    assert_eq!(names, ["coordinator", "robot-17", "robot-3", "robot-42"]);

    let mut services = Vec::new();
    ipc::Service::list(&cfg, |s| {
        services.push(s.static_details.name().as_str().to_owned());
        CallbackProgression::Continue
    })
    .unwrap();
    services.sort();
    assert_eq!(
        services,
        [
            "fpf/done",
            "fpf/snapshot",
            "fpf/tick",
            "smoke/report/17",
            "smoke/report/3",
            "smoke/report/42"
        ]
    );

    if std::env::var_os("FPF_SHOW_FILES").is_some() {
        for p in list_run_leftovers(&run).unwrap() {
            eprintln!("live: {}", p.display());
        }
    }

    // ---------------------------------------------------------------- shutdown
    drop(report_subs);
    drop(bots);
    drop(done_listener);
    drop(done_svc);
    drop(tick_notifier);
    drop(tick_svc);
    drop(snap_pub);
    drop(snap_svc);
    drop(robots);
    drop(coord);

    if std::env::var_os("FPF_SHOW_FILES").is_some() {
        for p in list_run_leftovers(&run).unwrap() {
            eprintln!("after drop: {}", p.display());
        }
    }
    assert_clean_and_remove(&run);
}

#[test]
fn runs_are_isolated() {
    let _wd = Watchdog::new("runs_are_isolated", Duration::from_secs(60));
    let run_a = fresh_run();
    let run_b = fresh_run();
    assert_ne!(run_a, run_b);
    let cfg_a = run_config(&run_a);
    let cfg_b = run_config(&run_b);

    let node_a = node_builder(&run_a)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();
    let node_b = node_builder(&run_b)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();

    let svc_a = node_a
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .create()
        .unwrap();
    let ev_a = node_a
        .service_builder(&tick_event())
        .event()
        .create()
        .unwrap();

    // B does not see A's services ...
    for pattern in [MessagingPattern::PublishSubscribe, MessagingPattern::Event] {
        assert!(!ipc::Service::does_exist(&snapshot_service(), &cfg_b, pattern).unwrap());
        assert!(!ipc::Service::does_exist(&tick_event(), &cfg_b, pattern).unwrap());
    }
    assert!(ipc::Service::does_exist(
        &snapshot_service(),
        &cfg_a,
        MessagingPattern::PublishSubscribe
    )
    .unwrap());
    let open_b = node_b
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .open();
    assert!(matches!(
        open_b,
        Err(PublishSubscribeOpenError::DoesNotExist)
    ));
    assert!(node_b
        .service_builder(&tick_event())
        .event()
        .open()
        .is_err());

    let mut count_b = 0;
    ipc::Service::list(&cfg_b, |_| {
        count_b += 1;
        CallbackProgression::Continue
    })
    .unwrap();
    assert_eq!(count_b, 0);

    // ... nor A's node
    let mut nodes_b = Vec::new();
    Node::<ipc::Service>::list(&cfg_b, |s| {
        nodes_b.push(*s.node_id());
        CallbackProgression::Continue
    })
    .unwrap();
    assert_eq!(nodes_b, vec![*node_b.id()]);

    // B can create the same names independently; data does not cross runs
    let svc_b = node_b
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .create()
        .unwrap();
    let sub_a = svc_a.subscriber_builder().create().unwrap();
    let pub_b = svc_b
        .publisher_builder()
        .initial_max_slice_len(4)
        .create()
        .unwrap();
    let s = pub_b
        .loan_slice_uninit(4)
        .unwrap()
        .write_from_fn(|_| RobotSlot::default());
    assert_eq!(s.send().unwrap(), 0, "no subscriber in run B");
    assert!(sub_a.receive().unwrap().is_none());

    drop((sub_a, pub_b, svc_b, ev_a, svc_a));
    drop(node_a);
    drop(node_b);
    assert_clean_and_remove(&run_a);
    assert_clean_and_remove(&run_b);
}
