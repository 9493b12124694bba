//! Wire contract between the formation coordinator and the robot processes.
//!
//! * [`wire`]: `#[repr(C)]` zero-copy message types ([`SnapshotHeader`], [`RobotSlot`],
//!   [`Report`], [`ReportHeader`], [`AnnounceHeader`]), their enums and [`PROTOCOL_VERSION`].
//! * [`names`]: iceoryx2 service names (`fpf/announce`, `fpf/snapshot`, `fpf/tick`,
//!   `fpf/done`, `fpf/reports`).
//! * [`seqlock`]: the sequence lock of the samples rewritten in place.
//! * [`run`]: [`RunId`] and the per-user, per-run iceoryx2
//!   [`Config`](iceoryx2::config::Config) ([`run_config`]) that isolates concurrent runs and
//!   users on one host, the checks that keep other users' files out ([`prepare_run`]), plus
//!   leftover cleanup of this user's files.
//!
//! * [`bytes`]: the same types as explicit little-endian messages, for
//!   transports that leave the host.
//! * [`exit`]: the process exit codes of both binaries, in one table.
//! * [`wake`]: the futex tick broadcast, the one piece below iceoryx2's API
//!   (iceoryx2 events remain the fallback).
//! * [`tunables`]: the glibc tunables every robot process starts with.
//!
//! See `notes/iceoryx2-api.md` for the verified iceoryx2 0.10 API usage.

pub mod bytes;
pub mod common;
pub mod exit;
pub mod names;
pub mod run;
pub mod run_lock;
pub mod seqlock;
pub mod tunables;
pub mod wake;
pub mod wire;
pub mod zygote;

pub use names::{
    announce_service, done_event, done_event_id, report_service, service_name, snapshot_service,
    tick_event, ANNOUNCE_SERVICE, DONE_EVENT, REPORT_SERVICE, SNAPSHOT_SERVICE, TICK_EVENT,
};
pub use run::{
    effective_uid, foreign_entries, global_mgmt_path, list_run_leftovers, max_run_id_len,
    node_builder, node_builder_keeping, prepare_run, remove_dead_nodes, remove_run_leftovers,
    run_config, run_root_path, shm_prefix, user_root, RunError, RunId, RunIdError, RUN_ID_MAX_LEN,
    SHM_DIR, USER_ROOT_PREFIX,
};
pub use run_lock::{run_lock_path, NodeCreation, RunCleanup, LOCK_WAIT};
pub use wire::{
    AnnounceHeader, Report, ReportHeader, ReportKind, RobotSlot, SlotStatus, SnapshotHeader,
    SnapshotKind, PROTOCOL_VERSION, SCENARIO_HASH_LEN,
};

/// Re-export of the iceoryx2 crate version this contract is built against.
pub use iceoryx2;
