//! Service names of the coordinator <-> robot protocol.
//!
//! | name               | pattern                          | creator     | users                    |
//! |--------------------|----------------------------------|-------------|--------------------------|
//! | `fpf/announce`     | pub-sub `[u8]` + [`AnnounceHeader`](crate::AnnounceHeader), history 1 | coordinator | every robot subscribes |
//! | `fpf/snapshot`     | pub-sub `[RobotSlot]` + [`SnapshotHeader`](crate::SnapshotHeader) | coordinator | every robot subscribes |
//! | `fpf/tick`         | event, 1 notifier, N listeners   | coordinator | wakes robots per tick    |
//! | `fpf/report/<id>`  | pub-sub [`Report`](crate::Report) | robot `<id>` | coordinator subscribes |
//! | `fpf/done`         | event, N notifiers, 1 listener; EventId = robot id | coordinator | robots notify |
//!
//! Isolation between runs is *not* done through these names but through the per-run
//! [`Config`](iceoryx2::config::Config) (see [`run_config`](crate::run_config)).

use iceoryx2::prelude::{EventId, ServiceName};
use iceoryx2::service::service_name::ServiceNameError;

/// Name of the scenario announce service.
pub const ANNOUNCE_SERVICE: &str = "fpf/announce";
/// Name of the per-tick snapshot service.
pub const SNAPSHOT_SERVICE: &str = "fpf/snapshot";
/// Name of the tick event (coordinator -> robots).
pub const TICK_EVENT: &str = "fpf/tick";
/// Name of the done event (robots -> coordinator, EventId = robot id).
pub const DONE_EVENT: &str = "fpf/done";
/// Name of the report service (robots -> coordinator): publish-subscribe,
/// one publisher per robot process, the coordinator its one subscriber.
/// Each process sends one sample and rewrites it in place
/// ([`crate::ReportHeader`]).
pub const REPORT_SERVICE: &str = "fpf/reports";

/// Builds an iceoryx2 [`ServiceName`] from a string (fails for empty names, names longer than
/// 255 bytes or names starting with the reserved `iox2://`).
pub fn service_name(name: &str) -> Result<ServiceName, ServiceNameError> {
    ServiceName::new(name)
}

fn known(name: &str) -> ServiceName {
    // The protocol names are non-empty, short constants without the reserved prefix.
    ServiceName::new(name).expect("protocol service names are always valid")
}

/// `fpf/announce` as [`ServiceName`].
pub fn announce_service() -> ServiceName {
    known(ANNOUNCE_SERVICE)
}

/// `fpf/snapshot` as [`ServiceName`].
pub fn snapshot_service() -> ServiceName {
    known(SNAPSHOT_SERVICE)
}

/// `fpf/tick` as [`ServiceName`].
pub fn tick_event() -> ServiceName {
    known(TICK_EVENT)
}

/// `fpf/done` as [`ServiceName`].
pub fn done_event() -> ServiceName {
    known(DONE_EVENT)
}

/// `fpf/reports` as [`ServiceName`].
pub fn report_service() -> ServiceName {
    known(REPORT_SERVICE)
}

/// The [`EventId`] a robot uses on the done event: its robot id. The done event service must
/// be created with `event_id_max_value >= max robot id`.
pub fn done_event_id(robot: u32) -> EventId {
    EventId::new(robot as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(announce_service().as_str(), "fpf/announce");
        assert_eq!(snapshot_service().as_str(), "fpf/snapshot");
        assert_eq!(tick_event().as_str(), "fpf/tick");
        assert_eq!(done_event().as_str(), "fpf/done");
        assert_eq!(report_service().as_str(), "fpf/reports");
        assert_eq!(done_event_id(2047).as_value(), 2047);
        assert!(service_name("").is_err());
        assert!(service_name("iox2://x").is_err());
    }
}
