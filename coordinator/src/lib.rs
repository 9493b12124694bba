//! The coordinator: plans the virtual agent, runs the lock-step tick loop
//! over iceoryx2, and is the user's command-line entry point (`simulate`,
//! `validate`, `design-map`, `run`, `sweep`).

pub mod cli;
pub mod exit;
pub mod runtime;
pub mod sweep;
