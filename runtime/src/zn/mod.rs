//! The Zenoh transport: the same tick protocol between hosts, over TCP.
//!
//! Topology: the coordinator's session is a Zenoh **router** listening on
//! `--listen`, every robot a **client** connecting to it (`--connect`).
//! Robots talk only to the coordinator, so a star of client links is all
//! the protocol needs: no robot-to-robot routing, no scouting, and a
//! robot's crash closes exactly one link, which the router sees at once.
//! (Peers would also work but, from Zenoh 1.9, no longer relay for each
//! other, and would open links among the robots that carry nothing.)
//!
//! Key expressions, under `fpf/<run>/`:
//! - `snapshot`: one put per tick, the coordinator's;
//! - `report/<id>`: robot `id`'s reports (hellos, steps, byes);
//! - `announce`: a queryable answering with the announcement;
//! - `alive/coordinator`, `alive/robot/<id>/<incarnation>`: liveliness tokens.
//!
//! Messages are the explicit little-endian layouts of
//! [`ipc_types::bytes`], so hosts of any byte order agree bit for bit.
//! Data goes reliable, with congestion control `Block` (a dropped
//! snapshot or report would fail a robot) and `express` (no batching
//! delay on a lock-step tick).
//!
//! Failures: a crashed robot's link closes and its token goes at once; a
//! silent one (link cut, SIGSTOP) is seen at the tick deadline or when its
//! lease expires ([`LEASE_MS`], shorter than Zenoh's 10 s default),
//! whichever comes first.

mod coordinator;
mod robot;

pub use coordinator::ZenohCoordinator;
pub use robot::{ZenohRobot, ZenohRobotNode};

use crate::transport::TransportError;
use std::path::Path;

/// The lease of every Zenoh link (ms): a peer silent this long is gone.
/// Keep-alives go at a quarter of it.
pub const LEASE_MS: u64 = 1000;

/// The default endpoint: the coordinator listens here, robots connect here.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Whether this build can use `endpoint` (`--listen`/`--connect`, named
/// `flag`): TCP always, TLS only when built with the `tls` feature; the
/// error names the flag and the fix.
pub fn check_endpoint(flag: &str, endpoint: &str) -> Result<(), String> {
    match endpoint.split_once('/').map(|(proto, _)| proto) {
        Some("tcp") => Ok(()),
        Some("tls") if cfg!(feature = "tls") => Ok(()),
        Some("tls") => Err(format!(
            "{flag} {endpoint}: this build has no TLS; build with `cargo build --release --features coordinator/tls,robot-agent/tls` (docs/zenoh.md), or use a tcp/ endpoint"
        )),
        _ => Err(format!(
            "{flag} {endpoint}: give tcp/HOST:PORT{}",
            if cfg!(feature = "tls") { " or tls/HOST:PORT" } else { "" }
        )),
    }
}

/// Where a run's keys live.
pub(crate) fn key(run: &ipc_types::RunId, rest: &str) -> String {
    format!("fpf/{run}/{rest}")
}

/// A Zenoh error of operation `what`.
pub(crate) fn net<E: std::fmt::Display>(what: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Ipc {
        what,
        detail: e.to_string(),
    }
}

/// The session configuration: `file` (if any) for anything else (TLS,
/// access control), then the mode, the endpoint, no scouting and the lease.
pub(crate) fn config(
    file: Option<&Path>,
    mode: &str,
    endpoint_key: &str,
    endpoint: &str,
) -> Result<zenoh::Config, TransportError> {
    let mut c = match file {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| TransportError::Ipc {
            what: "read --zenoh-config",
            detail: format!("{}: {e}", p.display()),
        })?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v).map_err(|e| TransportError::Ipc {
            what: "zenoh configuration",
            detail: format!("{k} = {v}: {e}"),
        })
    };
    set(&mut c, "mode", format!("\"{mode}\""))?;
    set(&mut c, endpoint_key, format!("[\"{endpoint}\"]"))?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "transport/link/tx/lease", LEASE_MS.to_string())?;
    set(&mut c, "transport/link/tx/keep_alive", "4".into())?;
    Ok(c)
}
