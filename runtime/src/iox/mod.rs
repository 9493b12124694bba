//! The iceoryx2 transport: zero-copy shared memory on one host, with the
//! futex page as the default wake-up.

mod coordinator;
pub mod parent;
mod robot;

pub use coordinator::{Iceoryx2Coordinator, Leftovers};
pub use robot::{clean_up_if_last, coordinator_alive, Iceoryx2Robot, RobotNode};

/// A failure to take the run's lock ([`ipc_types::run_lock`]), as a transport error.
fn lock_error(e: ipc_types::RunError) -> crate::TransportError {
    crate::TransportError::Run {
        what: "lock the run's files",
        source: e,
    }
}
