//! The coordinator: plans the virtual agent, runs the lock-step tick loop
//! over a transport (iceoryx2 on one host), and is the user's command-line
//! entry point (`simulate`, `validate`, `design-map`, `run`, `plot`, `sweep`).
//!
//! Where things live:
//! * [`cli`]: parsing and dispatch; [`failure`]: errors with exit codes;
//! * [`runtime`]: `coordinator run`'s configuration and entry point;
//! * [`session`]: one multi-process run (join, ticks, collection, end);
//! * [`admission`]: the checks every report passes (pure);
//! * [`liveness`]: who of a tick's members is gone, and why;
//! * [`supervisor`]: the robot processes a run spawned;
//! * [`run_metrics`]: the runtime figures in `metrics.json`;
//! * [`live_args`]: `--live`, the run served to Foxglove while it goes.
//! * [`sweep`]: `coordinator sweep`, many reference runs over a grid of values.

pub mod admission;
pub mod cli;
pub mod exit;
pub mod failure;
pub mod live_args;
pub mod liveness;
pub mod output_args;
pub mod progress;
pub mod run_metrics;
pub mod runtime;
pub mod session;
pub mod signals;
pub mod spawn;
pub mod supervisor;
pub mod sweep;
pub mod zygote;
