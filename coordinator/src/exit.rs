//! Documented process exit codes of `coordinator`: the constants of the
//! shared table in [`ipc_types::exit`], which `--help` and the README show.

pub use ipc_types::exit::coordinator::*;
