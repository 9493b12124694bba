//! The command line: parsing, dispatch, and the mapping of errors to exit codes.

use crate::exit;
pub use crate::failure::{error_chain, Failure};
pub use crate::progress::Progress;
use clap::{Parser, Subcommand, ValueEnum};
use formation::design_map::{self, Range};
use formation::scenario::{Scenario, ScenarioError};
use formation::sim::{self, SimulateError};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Quasi-centralized formation path planning: reference simulator, design
/// map, and the multi-process runtime's coordinator.
#[derive(Debug, Parser)]
#[command(name = "coordinator", version, about, long_about = None,
    after_help = ipc_types::exit::help(ipc_types::exit::Binary::Coordinator))]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a scenario in this process (the reference simulator).
    Simulate(SimulateArgs),
    /// Check a scenario file and report every problem with its field path.
    Validate {
        /// The scenario file (TOML).
        scenario: PathBuf,
        /// `text` (default), or `json`: one object with the scenario's
        /// name, robot count, obstacle count, hash and warnings, for
        /// scripts.
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
    },
    /// The design map: the scaled radius Rs(Kv, varsigma) of the FPF's ring of minima.
    DesignMap(DesignMapArgs),
    /// Run a scenario multi-process: this coordinator plus one robot-agent process per robot.
    Run(crate::runtime::RunArgs),
    /// Render a run's figures into OUT_DIR/plots/ (and optionally OUT_DIR/run.mcap).
    Plot(PlotArgs),
    /// Run every combination of varied scenario values in this process, on
    /// every core, into OUT/sweep.csv, sweep.json and summary.csv.
    Sweep(crate::sweep::SweepArgs),
    /// Remove what a killed run left in shared memory (its files under
    /// /dev/shm), as the next run of the same id would.
    Clean(CleanArgs),
}

/// Arguments of `clean`.
#[derive(Debug, clap::Args)]
pub struct CleanArgs {
    /// The run whose files to remove (`coordinator run` prints it; its files
    /// are `/dev/shm/fpf<uid>_<RUN_ID>.*` and `/dev/shm/fpf-<uid>/<RUN_ID>/`).
    /// Exit 5, and nothing removed but dead nodes, while a process of the
    /// run lives.
    #[arg(long)]
    pub run_id: String,
    /// Print the run's files, one per line, and remove nothing.
    #[arg(long)]
    pub list: bool,
    /// While a process of the run lives (robots still ending after a kill,
    /// its coordinator winding down), look again every 0.1 s for up to
    /// this many seconds before giving up with exit 5.
    #[arg(long, default_value_t = 0.0, value_name = "SECS", value_parser = wait_secs)]
    pub wait_s: f64,
}

/// The longest `--wait-s`: a day.
const MAX_WAIT_S: f64 = 86_400.0;

/// A `--wait-s` value: seconds from 0 to [`MAX_WAIT_S`].
fn wait_secs(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=MAX_WAIT_S).contains(&v) => Ok(v),
        _ => Err(format!(
            "`{s}` is not a number of seconds from 0 to {MAX_WAIT_S} (e.g. --wait-s 10)"
        )),
    }
}

/// Arguments of `plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// A run's output directory (from `simulate` or `run`, with its trace).
    pub out: PathBuf,
    /// Also write PNG next to every SVG.
    #[arg(long)]
    pub png: bool,
    /// Also write OUT_DIR/run.mcap (for Foxglove and Rerun).
    #[arg(long)]
    pub mcap: bool,
}

/// Renders a run's figures and MCAP log after it ended. A failure is
/// reported but never costs the run: its metrics are already written.
/// An interrupted run skips them (rendering a long trace takes minutes and
/// memory the user who pressed Ctrl-C did not ask for): `coordinator plot`
/// renders them when asked.
pub fn after_run_outputs(out: &std::path::Path, trace: bool, enabled: bool, interrupted: bool) {
    if !(trace && enabled) {
        return;
    }
    if interrupted {
        eprintln!(
            "figures skipped (the run was interrupted): render them with `coordinator plot {} --mcap`",
            out.display()
        );
        return;
    }
    let t = std::time::Instant::now();
    match plots::render_run(out, &plots::PlotOptions::default()) {
        Ok(files) => tracing::info!(
            files = files.len(),
            secs = t.elapsed().as_secs_f64(),
            "figures in {}",
            out.join("plots").display()
        ),
        Err(e) => eprintln!("warning: figures not rendered: {e}"),
    }
    if let Err(e) = plots::write_mcap(out) {
        eprintln!("warning: run.mcap not written: {e}");
    }
}

fn plot_failure(e: plots::PlotError) -> Failure {
    let code = match e {
        plots::PlotError::Write { .. } | plots::PlotError::Draw { .. } => exit::OUTPUT,
        _ => exit::INVALID_INPUT,
    };
    Failure::new(code, e)
}

pub use ipc_types::common::{hex, init_tracing, positive_seconds};

/// Arguments of `simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// The scenario file (TOML).
    pub scenario: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Do not write trace.csv (the digest is still computed; no figures).
    #[arg(long)]
    pub no_trace: bool,
    /// Do not render figures and run.mcap at the end.
    #[arg(long)]
    pub no_plots: bool,
    /// Print the metrics as JSON on stdout instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// No progress and no summary (errors and warnings still go to stderr).
    #[arg(long)]
    pub quiet: bool,
    /// `--force`, `--trace-every`, `--max-output-gb`.
    #[command(flatten)]
    pub output: crate::output_args::OutputArgs,
    /// Remove robot ID from the membership after tick TICK, exactly as
    /// `coordinator run --spawn --kill ID@TICK` does (repeatable): the
    /// reference of a fault run.
    #[arg(long = "kill", value_name = "ID@TICK")]
    pub kill: Vec<formation::faults::Kill>,
    /// Bring killed robot ID back at tick TICK, at rest where it was last
    /// seen, as `coordinator run --restart ID@TICK` does (repeatable).
    #[arg(long = "restart", value_name = "ID@TICK")]
    pub restart: Vec<formation::faults::Kill>,
    /// `--live`, `--live-wait-client`.
    #[command(flatten)]
    pub live: crate::live_args::LiveArgs,
}

/// `coordinator validate`: every problem (exit 2), else a summary with
/// the route's warning, if any, as text or JSON.
fn validate(path: &std::path::Path, format: Format) -> Result<i32, Failure> {
    let s = load_scenario(path)?;
    let warnings: Vec<String> = s
        .compile()
        .map(|(model, init)| formation::feasibility::warnings(&s, &model, init.route.as_ref()))
        .unwrap_or_default();
    if format == Format::Json {
        let v = serde_json::json!({
            "scenario": path.display().to_string(),
            "name": s.name,
            "robots": s.robots.count,
            "obstacles": s.obstacles.len(),
            "hash": hex(&s.hash()),
            "warnings": warnings,
        });
        println!("{v}");
        return Ok(exit::OK);
    }
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "{}: valid ({} robots, {} obstacles, hash {})",
        path.display(),
        s.robots.count,
        s.obstacles.len(),
        hex(&s.hash())
    );
    Ok(exit::OK)
}

/// Output format of `design-map` and `validate`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Human-readable.
    Text,
    /// JSON: an object for one point, an array for a grid.
    Json,
    /// CSV with the header `kv,varsigma,radius_scaled` (empty where infeasible).
    Csv,
}

/// Arguments of `design-map`.
#[derive(Debug, clap::Args)]
pub struct DesignMapArgs {
    /// Kv: a value (`2`) or a range `start:end:count` (`1.05:2.5:30`).
    #[arg(long, value_parser = parse_range)]
    pub kv: Range,
    /// varsigma = s2/s1: a value or a range `start:end:count`.
    #[arg(long, value_parser = parse_range)]
    pub varsigma: Range,
    /// A wanted formation radius R (m): also print s1 = Rs / R and s2 = varsigma s1.
    #[arg(long)]
    pub radius: Option<f64>,
    /// Output format (default text); with --plot, only printed when given.
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Draw the map over the grid into FILE (.svg, or .png) — the paper's Fig. F02.
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
}

/// Parses `x` or `start:end:count`.
pub fn parse_range(s: &str) -> Result<Range, String> {
    let num = |t: &str| -> Result<f64, String> {
        let v: f64 = t
            .trim()
            .parse()
            .map_err(|_| format!("`{t}` is not a number"))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(format!("`{t}` is not a finite number"))
        }
    };
    let parts: Vec<&str> = s.split(':').collect();
    match parts.as_slice() {
        [x] => Ok(Range {
            start: num(x)?,
            end: num(x)?,
            count: 1,
        }),
        [a, b, n] => {
            let count: usize = n
                .trim()
                .parse()
                .map_err(|_| format!("count `{n}` is not a whole number"))?;
            if !(1..=10_000).contains(&count) {
                return Err(format!("count {count} must be in 1..=10000"));
            }
            Ok(Range {
                start: num(a)?,
                end: num(b)?,
                count,
            })
        }
        _ => Err(format!(
            "`{s}` is neither a number nor a range start:end:count"
        )),
    }
}

fn scenario_failure(e: ScenarioError) -> Failure {
    Failure::new(exit::INVALID_INPUT, e)
}

/// Loads and validates a scenario file.
pub fn load_scenario(path: &std::path::Path) -> Result<Scenario, Failure> {
    Scenario::load(path).map_err(scenario_failure)
}

/// Runs a parsed command line; returns the exit code.
pub fn run(cli: Cli) -> Result<i32, Failure> {
    match cli.command {
        Command::Simulate(a) => simulate(a),
        Command::Validate { scenario, format } => validate(&scenario, format),
        Command::DesignMap(a) => design_map_cmd(a),
        Command::Run(a) => run_multi_process(a),
        Command::Sweep(a) => crate::sweep::sweep(a),
        Command::Clean(a) => clean(&a),
        Command::Plot(a) => {
            let files = plots::render_run(&a.out, &plots::PlotOptions { png: a.png })
                .map_err(plot_failure)?;
            for f in &files {
                println!("{}", f.display());
            }
            if a.mcap {
                println!(
                    "{}",
                    plots::write_mcap(&a.out).map_err(plot_failure)?.display()
                );
            }
            Ok(exit::OK)
        }
    }
}

/// `coordinator clean`: the leftovers of one run removed, by the rule a
/// new run of the id follows ([`runtime::iox::Iceoryx2Coordinator::prepare`]).
/// Exit 0 only once none of the run's files is left.
fn clean(a: &CleanArgs) -> Result<i32, Failure> {
    let run = crate::runtime::parse_run_id(&a.run_id)?;
    let ipc = |m: String| Failure::new(exit::IPC, anyhow::anyhow!(m));
    let list = || {
        ipc_types::list_run_leftovers(&run)
            .map_err(|e| ipc(format!("run {run}: list its files: {e}")))
    };
    if a.list {
        for f in list()? {
            println!("{}", f.display());
        }
        return Ok(exit::OK);
    }
    let left = prepare_waiting(&run, Duration::from_secs_f64(a.wait_s)).map_err(|e| match e {
        runtime::TransportError::InUse(_) => ipc(format!(
            "run {run} is in use by a live coordinator: end it (it removes its files as it ends), then clean"
        )),
        e => Failure::new(exit::IPC, e),
    })?;
    let after = list()?;
    if left.alive > 0 {
        return Err(ipc(format!(
            "run {run}: {} of its processes are alive, so its {} files stay ({} dead nodes removed): clean again once they have ended (robots end --coordinator-timeout-ms after their coordinator)",
            left.alive,
            after.len(),
            left.dead_nodes
        )));
    }
    if let Some(f) = after.first() {
        return Err(ipc(format!(
            "run {run}: {} of its files could not be removed, e.g. {}",
            after.len(),
            f.display()
        )));
    }
    println!(
        "run {run}: removed {} files ({} dead nodes)",
        left.found, left.dead_nodes
    );
    Ok(exit::OK)
}

/// [`runtime::iox::Iceoryx2Coordinator::prepare`] again every 0.1 s, for
/// up to `wait`, while a process of the run (coordinator or robot) lives;
/// its last result, with the dead nodes of every pass.
fn prepare_waiting(
    run: &ipc_types::RunId,
    wait: Duration,
) -> Result<runtime::iox::Leftovers, runtime::TransportError> {
    let end = Instant::now() + wait;
    let mut dead_nodes = 0;
    loop {
        let left = runtime::iox::Iceoryx2Coordinator::prepare(run);
        let alive = match &left {
            Ok(l) => l.alive > 0,
            Err(e) => matches!(e, runtime::TransportError::InUse(_)),
        };
        if !alive || Instant::now() >= end {
            return left.map(|l| runtime::iox::Leftovers {
                dead_nodes: dead_nodes + l.dead_nodes,
                ..l
            });
        }
        dead_nodes += left.map_or(0, |l| l.dead_nodes);
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `coordinator run`: the multi-process run, then its summary and figures.
fn run_multi_process(a: crate::runtime::RunArgs) -> Result<i32, Failure> {
    let cfg = a.config(load_scenario(&a.scenario)?)?;
    let outcome = crate::runtime::run(&cfg)?;
    if a.json {
        println!("{}", outcome.value);
    } else if !a.quiet {
        print_summary(&outcome.metrics, &a.out);
        let rt = &outcome.runtime;
        println!(
            "  runtime: run {}, join {:.3} s, tick latency p50 {:.0} us p99 {:.0} us, failures {}",
            rt.run_id,
            rt.join_s,
            rt.tick_latency_us.p50,
            rt.tick_latency_us.p99,
            rt.failures.len()
        );
    }
    let interrupted = outcome.reason == formation::sim::StopReason::Interrupted;
    after_run_outputs(&a.out, !a.no_trace, !a.no_plots, interrupted);
    Ok(outcome.exit_code())
}

fn simulate(a: SimulateArgs) -> Result<i32, Failure> {
    let scenario = load_scenario(&a.scenario)?;
    let stop = crate::signals::install();
    let opts = a.output.options(!a.no_trace);
    let mut live = a.live.start(&scenario)?;
    let mut progress = Progress::new(a.quiet || a.json, scenario.max_ticks);
    let m = sim::simulate_with_faults(
        &scenario,
        &formation::faults::FaultPlan {
            kills: a.kill.clone(),
            restarts: a.restart.clone(),
        },
        &a.out,
        opts,
        &mut |v| {
            progress.update(v.tick, v.summary.members, v.summary.deviation);
            if let Some(l) = live.as_mut() {
                l.keep_pace(v.tick + 1);
                l.tick(v.tick, v.snapshot, v.summary, v.replans);
            }
            !stop.requested()
        },
    )
    .map_err(|e| match e {
        SimulateError::Invalid(_) => Failure::new(exit::INVALID_INPUT, e),
        SimulateError::Output(e) => crate::output_args::output_failure(e),
    })?;
    if let Some(l) = live {
        l.finish(&m.stop_reason);
    }
    if a.json {
        println!("{}", serde_json::to_string(&m).unwrap_or_default());
    } else if !a.quiet {
        print_summary(&m, &a.out);
    }
    progress.finish();
    use formation::sim::StopReason;
    let interrupted = m.stop_reason == StopReason::Interrupted.as_str();
    after_run_outputs(&a.out, !a.no_trace, !a.no_plots, interrupted);
    Ok(if m.stop_reason == StopReason::Interrupted.as_str() {
        stop.exit_code()
    } else if m.stop_reason == StopReason::Stalled.as_str() {
        exit::STALLED
    } else if m.stop_reason == StopReason::NoMembers.as_str() {
        exit::NO_MEMBERS
    } else {
        exit::OK
    })
}

/// Prints a human-readable summary of a run's metrics.
pub fn print_summary(m: &formation::metrics::Metrics, out: &std::path::Path) {
    println!(
        "{}: {} robots, {} ticks ({:.2} s simulated) in {:.3} s ({:.0} ticks/s); stop: {}",
        m.scenario,
        m.robots,
        m.ticks,
        m.ticks as f64 * m.dt,
        m.wall_time_s,
        m.ticks_per_second,
        m.stop_reason
    );
    println!(
        "  reached goal: {} (t = {}), collisions: robot-robot {}, robot-obstacle {}",
        m.reached_goal,
        m.time_to_goal_s
            .map(|t| format!("{t:.2} s"))
            .unwrap_or_else(|| "never".into()),
        m.collisions.robot_robot,
        m.collisions.robot_obstacle
    );
    let opt = |x: Option<f64>| {
        x.map(|v| format!("{v:.4} m"))
            .unwrap_or_else(|| "n/a".into())
    };
    println!(
        "  min robot distance {}, min obstacle clearance {}, max deviation {:.4} m",
        opt(m.min_robot_distance),
        opt(m.min_obstacle_clearance),
        m.max_formation_deviation
    );
    println!(
            "  final formation: mean radius {:.4} m (design {:.4}, equilibrium {:.4}), spread {:.2e} m, side cv {:.2e}",
            m.formation.final_mean_radius, m.formation.target_radius, m.formation.equilibrium_radius, m.formation.final_radius_spread, m.formation.final_side_cv
        );
    print_shape_summary(m);
    print_route_summary(m);
    println!("  trace digest {}", m.trace_digest);
    println!("  outputs in {}", out.display());
}

/// The shape: the user's, the place error at the end, and how often it
/// changed along the route.
fn print_shape_summary(m: &formation::metrics::Metrics) {
    let Some(sh) = &m.shape else { return };
    let f = &m.formation;
    println!(
        "  shape: {} [{:.2}, {:.2}], at the end [{:.2}, {:.2}] with place error {:.4} m ({:.2} % of its size); changed {} times, {:.1} s not the user's",
        sh.shape,
        sh.axes[0],
        sh.axes[1],
        f.final_shape_axes[0],
        f.final_shape_axes[1],
        f.final_shape_error,
        100.0 * f.final_shape_error_ratio,
        sh.changes.len(),
        sh.ticks_changed as f64 * m.dt
    );
}

/// The route, the safety filter and a stall, as lines of the summary.
fn print_route_summary(m: &formation::metrics::Metrics) {
    if let Some(r) = &m.route {
        println!(
            "  route: {} waypoints, {:.2} m (agent travelled {:.2} m), clearance {:.3} m{}, replans {}",
            r.waypoints.len(),
            r.length,
            r.agent_path_length,
            r.clearance,
            if r.squeezes { ", squeezes" } else { "" },
            r.replans.len()
        );
        if let Some(w) = &r.warning {
            println!("  warning: {w}");
        }
    }
    let s = &m.safety;
    println!(
        "  safety filter: acted in {} robot steps ({} ticks, robots {:?}); trail followed in {} steps",
        s.robot_steps, s.ticks, s.robots, s.guided_steps
    );
    if s.infeasible_steps > 0 {
        println!(
            "  warning: in {} robot steps a robot was already closer than its clearance and the filter could not restore it",
            s.infeasible_steps
        );
    }
    if let Some(st) = &m.stall {
        println!("  stalled at tick {}: {}", st.tick, st.reason);
        for r in &st.robots {
            println!(
                "    robot {} at ({:.3}, {:.3}), {:.3} m outside its ring, no progress for {:.1} s",
                r.robot, r.pos[0], r.pos[1], r.lag, r.stalled_s
            );
        }
    }
}

fn design_map_cmd(a: DesignMapArgs) -> Result<i32, Failure> {
    if let Some(p) = &a.plot {
        // The figure is SVG or PNG; any other name would get one of them
        // under a misleading extension.
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if !matches!(ext.as_deref(), Some("svg" | "png")) {
            return Err(Failure::new(
                exit::INVALID_INPUT,
                anyhow::anyhow!(
                    "--plot {}: the figure is written as SVG or PNG; name the file .svg or .png",
                    p.display()
                ),
            ));
        }
        plots::design_map_plot(p, a.kv, a.varsigma).map_err(plot_failure)?;
        eprintln!("design map drawn to {}", p.display());
    }
    // With --plot the figure is the output; the numbers only when asked.
    let format = match (a.format, &a.plot) {
        (Some(f), _) => f,
        (None, None) => Format::Text,
        (None, Some(_)) => return Ok(exit::OK),
    };
    let single = a.kv.count == 1 && a.varsigma.count == 1;
    if single {
        let rs = design_map::scaled_radius(a.kv.start, a.varsigma.start)
            .map_err(|e| Failure::new(exit::INVALID_INPUT, e))?;
        let spreads = match a.radius {
            Some(r) => Some(
                design_map::spreads_for_radius(a.kv.start, a.varsigma.start, r)
                    .map_err(|e| Failure::new(exit::INVALID_INPUT, e))?,
            ),
            None => None,
        };
        match format {
            Format::Text => {
                println!(
                    "kv = {}, varsigma = {}: Rs = {rs:.12}",
                    a.kv.start, a.varsigma.start
                );
                if let (Some(r), Some((s1, s2))) = (a.radius, spreads) {
                    println!("for R = {r}: s1 = {s1:.12}, s2 = {s2:.12}");
                }
            }
            Format::Json => {
                let mut v = serde_json::json!({"kv": a.kv.start, "varsigma": a.varsigma.start, "radius_scaled": rs});
                if let (Some(r), Some((s1, s2))) = (a.radius, spreads) {
                    v["radius"] = r.into();
                    v["s1"] = s1.into();
                    v["s2"] = s2.into();
                }
                println!("{v}");
            }
            Format::Csv => {
                println!("kv,varsigma,radius_scaled");
                println!("{},{},{}", a.kv.start, a.varsigma.start, rs);
            }
        }
        return Ok(exit::OK);
    }
    let grid = design_map::grid(&a.kv, &a.varsigma);
    match format {
        Format::Json => println!("{}", serde_json::to_string(&grid).unwrap_or_default()),
        Format::Text => {
            println!("{:>14} {:>14} {:>16}", "kv", "varsigma", "Rs");
            for p in &grid {
                let rs = p
                    .radius_scaled
                    .map(|r| format!("{r:.12}"))
                    .unwrap_or_else(|| "no ring".into());
                println!("{:>14} {:>14} {rs:>16}", p.kv, p.varsigma);
            }
        }
        Format::Csv => {
            println!("kv,varsigma,radius_scaled");
            for p in &grid {
                println!(
                    "{},{},{}",
                    p.kv,
                    p.varsigma,
                    p.radius_scaled.map(|r| r.to_string()).unwrap_or_default()
                );
            }
        }
    }
    Ok(exit::OK)
}

/// Parses the process arguments, sets up logging, runs, and returns the exit code.
pub fn main() -> i32 {
    let cli: Cli = match ipc_types::common::parse_args() {
        Ok(c) => c,
        Err(code) => return code,
    };
    let quiet = match &cli.command {
        Command::Simulate(a) => a.quiet || a.json,
        Command::Run(a) => a.quiet || a.json,
        Command::Sweep(a) => a.quiet || a.json,
        _ => false,
    };
    init_tracing(if quiet { "warn" } else { "info" });
    match run(cli) {
        Ok(code) => code,
        Err(f) => {
            eprintln!("error: {}", error_chain(&f.error));
            f.code
        }
    }
}
