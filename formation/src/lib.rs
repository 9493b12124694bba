//! The mathematics of quasi-centralized formation path planning (Nagarajan
//! et al.'s formation potential field), with no IPC in it: the fields, the
//! design map, robot and virtual-agent dynamics, scenarios and their
//! validation, metrics, and the single-process reference simulator.
//!
//! The multi-process runtime (the `coordinator` and `robot-agent` crates)
//! calls the same [`dynamics::step_robot`] and
//! [`dynamics::step_virtual_agent`] as [`sim::Simulation`], so both produce
//! bit-identical trajectories.
//!
//! Every transcendental function (exp, tanh, cosh, sin, atan2) comes from
//! the pure-Rust `libm` crate, not from the host's C library, and Rust
//! never fuses a multiply and an add on its own: a trajectory depends on
//! IEEE-754 arithmetic alone, so a scenario gives the same bits on every
//! host (glibc picks an FMA or an SSE2 `exp` per CPU and has changed its
//! implementations between versions). `tests/host_independent.rs` pins
//! the digests of two short runs; it checks the claim on every host that
//! runs the tests. The limits: the bits are those of the pinned `libm`
//! version (the workspace pins it exactly), of a target with IEEE-754
//! double arithmetic (SSE2 on x86; not x87-only targets such as i586),
//! and of runs without NaN states (NaN payloads differ between CPUs; a
//! robot reporting NaN is rejected anyway).

pub mod agent;
pub mod design_map;
pub mod dynamics;
pub mod faults;
pub mod feasibility;
pub mod field;
pub mod grid;
pub mod issue;
pub mod metrics;
pub mod obstacle;
pub mod output;
pub mod point;
pub mod roster;
pub mod route;
pub mod safety;
pub mod scenario;
pub mod shape;
pub mod sim;
pub mod sweep;

pub use dynamics::{step_robot, step_virtual_agent, AgentState, Model, Snapshot};
pub use scenario::Scenario;
