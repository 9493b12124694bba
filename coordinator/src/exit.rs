//! Documented process exit codes of `coordinator` (also in the README).

/// The run or command succeeded.
pub const OK: i32 = 0;
/// An unexpected internal failure.
pub const INTERNAL: i32 = 1;
/// Invalid input: a bad command-line value, a malformed, invalid or
/// unreadable scenario, or more robots than the coordinator's descriptor
/// limit allows. The message on stderr names the field.
pub const INVALID_INPUT: i32 = 2;
/// The output directory cannot be created or written.
pub const OUTPUT: i32 = 3;
/// Not every robot joined within the join timeout.
pub const JOIN_TIMEOUT: i32 = 4;
/// Shared-memory (iceoryx2) failure, or the run id is in use by a live run.
pub const IPC: i32 = 5;
/// The run stalled: neither the virtual agent nor the lagging robots made
/// progress, and replanning did not help (`stop_reason = "stalled"`;
/// `metrics.json` names the robots). The outputs were written.
pub const STALLED: i32 = 9;
/// The run was interrupted by SIGINT (outputs so far were written).
pub const INTERRUPTED_SIGINT: i32 = 130;
/// The run was interrupted by SIGTERM (outputs so far were written).
pub const INTERRUPTED_SIGTERM: i32 = 143;
