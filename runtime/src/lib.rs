//! The runtime layer both binaries share, over the wire types of
//! `ipc-types` and the mathematics of `formation`:
//!
//! * [`codec`]: formation states <-> wire messages (snapshot, grid order,
//!   reports), written once;
//! * [`transport`]: the seam, [`transport::CoordinatorLink`] and
//!   [`transport::RobotLink`], over which the tick protocol runs;
//! * [`iox`]: the iceoryx2 implementation of both ends.

pub mod codec;
pub mod iox;
pub mod transport;

pub use codec::{report_state, GridOrder, Identity, Neighbours, SnapshotOut, WireSnapshot};
pub use transport::{Announcement, CoordinatorLink, RobotLink, TickWait, TransportError};
