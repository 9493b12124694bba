//! Executable versions of the snippets and claims in `notes/iceoryx2-api.md`.

mod common;

use std::os::unix::fs::MetadataExt;
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::ReceiveError;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use ipc_types::*;

use common::{assert_clean_and_remove, fresh_run, Watchdog};

/// (size, allocated bytes) of the run's publisher data segments in /dev/shm.
fn data_segments(run: &RunId) -> Vec<(u64, u64)> {
    list_run_leftovers(run)
        .unwrap()
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".data"))
        .map(|p| {
            let m = std::fs::metadata(&p).unwrap();
            (m.len(), m.blocks() * 512)
        })
        .collect()
}

#[test]
fn announce_history_reaches_late_joiner() {
    let _wd = Watchdog::new(
        "announce_history_reaches_late_joiner",
        Duration::from_secs(60),
    );
    let run = fresh_run();
    let node = node_builder(&run)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();
    let toml = b"[scenario]\nname = \"line\"\n";

    let svc = node
        .service_builder(&announce_service())
        .publish_subscribe::<[u8]>()
        .user_header::<AnnounceHeader>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .max_subscribers(8)
        .create()
        .unwrap();
    let publisher = svc
        .publisher_builder()
        .initial_max_slice_len(64)
        .allocation_strategy(AllocationStrategy::PowerOfTwo) // grow on demand
        .create()
        .unwrap();
    let mut s = publisher.loan_slice_uninit(toml.len()).unwrap();
    *s.user_header_mut() = AnnounceHeader {
        protocol_version: PROTOCOL_VERSION,
        coordinator_pid: 0,
        wake: 1,
        _reserved: 0,
        scenario_hash: [7; 32],
        len: toml.len() as u64,
    };
    assert_eq!(
        s.write_from_slice(toml).send().unwrap(),
        0,
        "nobody subscribed yet"
    );

    // a subscriber created afterwards does NOT get the history by itself: the publisher
    // delivers it only in its own send()/send_copy() or an explicit update_connections()
    let sub = svc.subscriber_builder().create().unwrap();
    assert!(sub.receive().unwrap().is_none());
    publisher.update_connections().unwrap();
    let got = sub.receive().unwrap().expect("history sample");
    assert_eq!(got.payload(), toml);
    assert_eq!(got.user_header().len, toml.len() as u64);
    drop(got);

    // a slice larger than initial_max_slice_len works with a dynamic allocation strategy
    let big = vec![b'x'; 1000];
    let s = publisher.loan_slice_uninit(big.len()).unwrap();
    assert_eq!(s.write_from_slice(&big).send().unwrap(), 1);
    assert_eq!(sub.receive().unwrap().unwrap().payload().len(), 1000);
    if std::env::var_os("FPF_SHOW_FILES").is_some() {
        for p in list_run_leftovers(&run).unwrap() {
            eprintln!("live: {}", p.display());
        }
    }

    drop((sub, publisher, svc, node));
    assert_clean_and_remove(&run);
}

#[test]
fn buffer_overflow_borrow_limits_and_max_nodes() {
    let _wd = Watchdog::new(
        "buffer_overflow_borrow_limits_and_max_nodes",
        Duration::from_secs(60),
    );
    let run = fresh_run();
    let a = node_builder(&run)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();
    let b = node_builder(&run)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();
    let c = node_builder(&run)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();

    let svc = a
        .service_builder(&service_name("notes/report").unwrap())
        .publish_subscribe::<Report>()
        .max_nodes(2)
        .max_subscribers(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .create()
        .unwrap();
    let svc_b = b
        .service_builder(&service_name("notes/report").unwrap())
        .publish_subscribe::<Report>()
        .open()
        .unwrap();
    // third node exceeds max_nodes(2)
    let err = c
        .service_builder(&service_name("notes/report").unwrap())
        .publish_subscribe::<Report>()
        .open()
        .unwrap_err();
    assert_eq!(err, PublishSubscribeOpenError::ExceedsMaxNumberOfNodes);
    // requesting more than the service offers fails as well
    let err = b
        .service_builder(&service_name("notes/report").unwrap())
        .publish_subscribe::<Report>()
        .max_subscribers(2)
        .open()
        .unwrap_err();
    assert_eq!(
        err,
        PublishSubscribeOpenError::DoesNotSupportRequestedAmountOfSubscribers
    );

    let publisher = svc.publisher_builder().create().unwrap();
    let sub = svc_b.subscriber_builder().create().unwrap();
    for tick in 1..=3 {
        publisher
            .send_copy(Report {
                tick,
                ..Report::default()
            })
            .unwrap();
    }
    // buffer size 1 + safe overflow: only the newest survives
    let s = sub.receive().unwrap().unwrap();
    assert_eq!(s.tick, 3);
    publisher
        .send_copy(Report {
            tick: 4,
            ..Report::default()
        })
        .unwrap();
    // holding one sample with subscriber_max_borrowed_samples(1): the next receive fails
    assert!(matches!(
        sub.receive(),
        Err(ReceiveError::ExceedsMaxBorrows)
    ));
    drop(s);
    assert_eq!(sub.receive().unwrap().unwrap().tick, 4);

    drop((sub, publisher, svc_b, svc));
    drop((a, b, c));
    assert_clean_and_remove(&run);
}

#[test]
fn data_segment_is_sized_for_worst_case() {
    let _wd = Watchdog::new(
        "data_segment_is_sized_for_worst_case",
        Duration::from_secs(60),
    );
    let run = fresh_run();
    let node = node_builder(&run)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();
    const SUBS: usize = 256;
    const CAP: usize = 256;
    let svc = node
        .service_builder(&snapshot_service())
        .publish_subscribe::<[RobotSlot]>()
        .user_header::<SnapshotHeader>()
        .max_subscribers(SUBS)
        .max_nodes(SUBS + 1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .create()
        .unwrap();
    let sample_bytes = (CAP * core::mem::size_of::<RobotSlot>()) as u64;

    let full = svc
        .publisher_builder()
        .initial_max_slice_len(CAP)
        .max_loaned_samples(1)
        .create()
        .unwrap();
    let seg = data_segments(&run);
    assert_eq!(seg.len(), 1);
    // worst case = max_subscribers * (buffer + borrowed) + history + max_loaned = 513 samples
    let samples = (SUBS * 2 + 1) as u64;
    eprintln!(
        "full preallocation: {} bytes file, {} bytes allocated, {} per sample",
        seg[0].0, seg[0].1, sample_bytes
    );
    assert!(seg[0].0 >= samples * sample_bytes);
    // the file is sparse: pages are only committed when a chunk is written; a steady
    // send/receive/release cycle keeps reusing a few chunks
    let sub = svc.subscriber_builder().create().unwrap();
    for i in 0..600 {
        let s = full
            .loan_slice_uninit(CAP)
            .unwrap()
            .write_from_fn(|_| RobotSlot {
                id: i,
                ..RobotSlot::default()
            });
        s.send().unwrap();
        drop(sub.receive().unwrap().unwrap());
    }
    let seg = data_segments(&run);
    eprintln!(
        "after 600 send/receive cycles: {} bytes allocated",
        seg[0].1
    );
    assert!(seg[0].1 < 16 * sample_bytes);
    drop(sub);
    drop(full);

    let small = svc
        .publisher_builder()
        .initial_max_slice_len(CAP)
        .max_loaned_samples(1)
        .override_sample_preallocation(|_worst_case| 4)
        .create()
        .unwrap();
    let seg = data_segments(&run);
    eprintln!(
        "override(4): {} bytes file, {} bytes allocated",
        seg[0].0, seg[0].1
    );
    assert!(seg[0].0 < 8 * sample_bytes);
    drop(small);

    drop((svc, node));
    assert_clean_and_remove(&run);
}

#[test]
fn force_remove_service_and_notify_counts() {
    let _wd = Watchdog::new(
        "force_remove_service_and_notify_counts",
        Duration::from_secs(60),
    );
    let run = fresh_run();
    let cfg = run_config(&run);
    let node = node_builder(&run)
        .expect("prepare the run")
        .create::<ipc::Service>()
        .unwrap();

    let ev = node
        .service_builder(&tick_event())
        .event()
        .max_listeners(4)
        .create()
        .unwrap();
    let notifier = ev.notifier_builder().create().unwrap();
    assert_eq!(notifier.notify().unwrap(), 0, "no listener");
    let l1 = ev.listener_builder().create().unwrap();
    let l2 = ev.listener_builder().create().unwrap();
    // listeners created after the notifier are picked up on the next notify
    assert_eq!(notifier.notify().unwrap(), 2);
    drop(l2);
    assert_eq!(notifier.notify().unwrap(), 1);
    // l1 got the default EventId 0, counted twice (two notifies)
    let mut acts = Vec::new();
    l1.try_wait(|a| acts.push((a.id.as_value(), a.count)))
        .unwrap();
    assert_eq!(acts, vec![(0, 2)]);
    drop((l1, notifier, ev));

    // force removal of a service whose owner is gone (here: simply still unused)
    let svc = node
        .service_builder(&done_event())
        .event()
        .create()
        .unwrap();
    std::mem::forget(svc); // simulate a leaked service (no Drop)
    assert!(ipc::Service::does_exist(&done_event(), &cfg, MessagingPattern::Event).unwrap());
    // SAFETY: no other process uses this service
    let removed = unsafe { node.force_remove_service(&done_event(), MessagingPattern::Event) };
    assert_eq!(removed, Ok(true));
    assert!(!ipc::Service::does_exist(&done_event(), &cfg, MessagingPattern::Event).unwrap());

    drop(node);
    // the forgotten port factory still holds its node's service tag / files; the run-level
    // helper removes whatever is left
    remove_run_leftovers(&run).unwrap();
    assert!(list_run_leftovers(&run).unwrap().is_empty());
}
