//! `--live` and `--live-wait-client` of `simulate` and `run`: the run
//! served to Foxglove while it goes (`plots::live`), and the exit codes of
//! its errors; their own module so that both commands use them alike.

use crate::exit;
use crate::failure::Failure;
use formation::Scenario;
use plots::live::{Live, LiveError, RoutePoints, Scene};
use std::net::SocketAddr;
use std::time::Duration;

/// The address `--live` serves on when given without one.
pub const DEFAULT_LIVE: &str = "127.0.0.1:8765";

/// The live-view flags of `simulate` and `run`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LiveArgs {
    /// Serve the run live over the Foxglove WebSocket protocol on ADDR:PORT
    /// (127.0.0.1:8765 when given alone; 0.0.0.0:PORT for every interface):
    /// in Foxglove, Open connection -> ws://ADDR:PORT. It never changes the
    /// run (docs/figures-and-logs.md).
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
        default_missing_value = DEFAULT_LIVE, value_parser = parse_live_addr)]
    pub live: Option<SocketAddr>,
    /// With --live: before the first tick, wait up to SECS for a client to
    /// subscribe to /points/robots (exit 4 if none does), so that a viewer
    /// sees the run from its start.
    #[arg(long, value_name = "SECS", requires = "live",
        value_parser = ipc_types::common::positive_seconds)]
    pub live_wait_client: Option<f64>,
    /// With --live: play the run at X times real time (1: real time), so
    /// that it can be watched; without it a run goes as fast as it can.
    /// Only the wall clock changes, never the run.
    #[arg(long, value_name = "X", requires = "live", value_parser = parse_speed)]
    pub live_speed: Option<f64>,
}

/// Parses `--live`'s ADDR:PORT.
pub fn parse_live_addr(s: &str) -> Result<SocketAddr, String> {
    s.trim().parse().map_err(|_| {
        format!("`{s}` is not ADDR:PORT (for example {DEFAULT_LIVE}, or 0.0.0.0:8765 for every interface)")
    })
}

/// Parses `--live-speed`: a positive, finite factor.
pub fn parse_speed(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "`{s}` is not a positive factor of real time (1: real time, 10: ten times faster)"
        )),
    }
}

/// The exit code of a live-view error: 2 for an address that cannot be
/// served (the user's value), 4 for a viewer that did not come in time
/// (like robots that did not join), the signal's for an interrupted wait.
pub fn live_failure(e: LiveError) -> Failure {
    let code = match e {
        LiveError::NoViewer { .. } => exit::JOIN_TIMEOUT,
        LiveError::Interrupted => crate::signals::Stop.exit_code(),
        LiveError::Bind { .. } | LiveError::Thread(_) => exit::INVALID_INPUT,
    };
    Failure::new(code, e)
}

impl LiveArgs {
    /// The live view of `scenario` if `--live` is given, started and,
    /// with `--live-wait-client`, watched.
    pub fn start(&self, scenario: &Scenario) -> Result<Option<Live>, Failure> {
        let Some(addr) = self.live else {
            return Ok(None);
        };
        let mut live = Live::start(addr, &scene(scenario)).map_err(live_failure)?;
        if let Some(x) = self.live_speed {
            live.set_speed(x);
        }
        if let Some(secs) = self.live_wait_client {
            eprintln!(
                "waiting up to {secs} s for a Foxglove client on ws://{}",
                live.addr()
            );
            // The handlers are installed here too: Ctrl-C ends the wait.
            let stop = crate::signals::install();
            live.wait_for_viewer(Duration::from_secs_f64(secs), &|| stop.requested())
                .map_err(live_failure)?;
        }
        Ok(Some(live))
    }
}

/// What the live view shows of `scenario` besides its ticks.
fn scene(scenario: &Scenario) -> Scene {
    let route = scenario.compile().ok().and_then(|(_, init)| init.route);
    let xy = |v: &[nalgebra::Vector2<f64>]| v.iter().map(|w| [w.x, w.y]).collect::<Vec<_>>();
    Scene {
        name: scenario.name.clone(),
        dt: scenario.dt,
        obstacles: scenario.obstacles.clone(),
        route: route.map(|r| {
            let gates: Vec<_> = r
                .gates
                .iter()
                .filter_map(|&k| r.waypoints.get(k).copied())
                .collect();
            RoutePoints {
                waypoints: xy(&r.waypoints),
                gates: xy(&gates),
            }
        }),
    }
}
