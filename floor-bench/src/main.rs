//! `wakeup-floor`: measures the machine's wake-up floor (N child processes
//! woken once per tick and collected, no work), by one pipe write per robot
//! and by one futex broadcast; with `--scenario`, also the step floor
//! (the futex variant with every child computing its robot's real step).
//!
//! Its children run with the robots' glibc tunables (`ipc_types::tunables`):
//! it runs itself again with them when started without.
//!
//! Exit codes: 0 success, 1 a variant failed (the message says which and
//! why) or running itself again failed, 2 bad arguments.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use floor_bench::{run, Config, Report, Variant};
use ipc_types::tunables::{robot_tunables, TUNABLES_VAR};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Which {
    Pipe,
    Futex,
    /// The step floor alone (needs --scenario).
    FutexStep,
    /// Pipe and futex; with --scenario also the step floor.
    Both,
}

/// The wake-up floor: N processes woken per tick and collected, no work.
#[derive(Debug, Parser)]
#[command(name = "wakeup-floor")]
struct Args {
    /// Number of child processes (robots).
    #[arg(long, default_value_t = 64)]
    robots: usize,
    /// Measured ticks per variant (after the warm-up).
    #[arg(long, default_value_t = 500)]
    ticks: usize,
    /// The scenario the step floor steps (its robots.count must equal
    /// --robots); adds the futex_step variant to --variant both.
    #[arg(long)]
    scenario: Option<std::path::PathBuf>,
    /// Which variant(s) to run.
    #[arg(long, value_enum, default_value_t = Which::Both)]
    variant: Which,
    /// Ticks per window; ticks/s is the median over windows.
    #[arg(long, default_value_t = 50)]
    window: usize,
    /// Warm-up ticks, not counted (default: ticks / 10, at least 5).
    #[arg(long)]
    warmup: Option<usize>,
    /// Longest wait for every answer of one tick (ms) before failing.
    #[arg(long, default_value_t = 10_000)]
    tick_timeout_ms: u64,
    /// Print JSON on stdout instead of a table.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = with_robot_tunables() {
        eprintln!("wakeup-floor: cannot run itself again with the robots' glibc tunables: {e}");
        return ExitCode::FAILURE;
    }
    let mut cfg = Config::new(args.robots, args.ticks);
    cfg.window = args.window;
    if let Some(w) = args.warmup {
        cfg.warmup = w;
    }
    cfg.tick_timeout = Duration::from_millis(args.tick_timeout_ms);
    if let Some(path) = &args.scenario {
        match formation::Scenario::load(path) {
            Ok(s) if s.robots.count != cfg.robots => {
                eprintln!(
                    "wakeup-floor: --robots is {} but {} has robots.count = {}; pass the same N",
                    cfg.robots,
                    path.display(),
                    s.robots.count
                );
                return ExitCode::from(2);
            }
            Ok(s) => cfg.scenario = Some(s),
            Err(e) => {
                eprintln!("wakeup-floor: --scenario: {e}");
                return ExitCode::from(2);
            }
        }
    }
    let variants: &[Variant] = match (args.variant, cfg.scenario.is_some()) {
        (Which::Pipe, _) => &[Variant::Pipe],
        (Which::Futex, _) => &[Variant::Futex],
        (Which::FutexStep, true) => &[Variant::FutexStep],
        (Which::FutexStep, false) => {
            eprintln!("wakeup-floor: --variant futex-step needs --scenario FILE");
            return ExitCode::from(2);
        }
        (Which::Both, false) => &[Variant::Pipe, Variant::Futex],
        (Which::Both, true) => &[Variant::Pipe, Variant::Futex, Variant::FutexStep],
    };
    let mut reports: BTreeMap<&'static str, Report> = BTreeMap::new();
    for &v in variants {
        match run(v, &cfg) {
            Ok(r) => {
                reports.insert(v.name(), r);
            }
            Err(e) => {
                eprintln!("wakeup-floor: {} variant failed: {e}", v.name());
                return ExitCode::FAILURE;
            }
        }
    }
    if args.json {
        let tps: BTreeMap<&str, f64> = reports
            .iter()
            .map(|(k, r)| (*k, r.ticks_per_second))
            .collect();
        let out = serde_json::json!({
            "robots": cfg.robots,
            "ticks": cfg.ticks,
            "window_ticks": cfg.window,
            "floor_ticks_per_second": tps,
            "variants": reports,
        });
        println!("{out}");
    } else {
        println!(
            "{:>10} {:>7} {:>12} {:>10} {:>10} {:>10} {:>9}",
            "variant", "robots", "ticks/s", "p50 us", "p99 us", "us/robot", "spawn s"
        );
        for (k, r) in &reports {
            println!(
                "{:>10} {:>7} {:>12.1} {:>10.1} {:>10.1} {:>10.2} {:>9.3}",
                k,
                r.robots,
                r.ticks_per_second,
                r.tick_latency_us.p50,
                r.tick_latency_us.p99,
                r.us_per_robot,
                r.spawn_s
            );
        }
    }
    ExitCode::SUCCESS
}

/// Runs this program again with the robots' glibc tunables
/// ([`ipc_types::tunables`]) unless it already has them: every child is
/// forked from this process, and a floor's children must run as the
/// robots do. Runs it again at most once: if the variable does not survive
/// the `exec` (glibc drops it in a setuid or setcap process, and so would
/// the robots' loader), it goes on with a warning. Returns only if it goes
/// on, or with the `exec` error.
fn with_robot_tunables() -> std::io::Result<()> {
    use std::os::unix::process::CommandExt;
    const AGAIN: &str = "WAKEUP_FLOOR_RAN_AGAIN";
    let current = match std::env::var(TUNABLES_VAR) {
        Ok(v) => Some(v),
        Err(std::env::VarError::NotPresent) => None,
        // Left as it is, as the coordinator leaves it for its robots.
        Err(std::env::VarError::NotUnicode(_)) => return Ok(()),
    };
    let wanted = robot_tunables(current.as_deref());
    if current.as_deref() == Some(wanted.as_str()) {
        return Ok(());
    }
    if std::env::var_os(AGAIN).is_some() {
        eprintln!("wakeup-floor: {TUNABLES_VAR} did not survive running again; going on without the robots' tunables");
        return Ok(());
    }
    let exe = std::env::current_exe()?;
    Err(std::process::Command::new(exe)
        .args(std::env::args_os().skip(1))
        .env(TUNABLES_VAR, wanted)
        .env(AGAIN, "1")
        .exec())
}
