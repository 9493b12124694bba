//! The iceoryx2 transport: zero-copy shared memory on one host, with the
//! futex page as the default wake-up.

mod coordinator;
pub mod parent;
mod robot;

pub use coordinator::{Iceoryx2Coordinator, Leftovers};
pub use robot::{clean_up_if_last, coordinator_alive, Iceoryx2Robot, RobotNode};

/// A failure of operation `what` on the run's files (its lock,
/// [`ipc_types::run_lock`], or its directories), as a transport error.
fn run_error(what: &'static str) -> impl FnOnce(ipc_types::RunError) -> crate::TransportError {
    move |source| crate::TransportError::Run { what, source }
}
