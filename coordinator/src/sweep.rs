//! `coordinator sweep`: every combination of `--vary` values, `--seeds`
//! runs each, on every core, into `sweep.jsonl` (appended as runs finish,
//! so a rerun with the same `--out` resumes), then `sweep.csv`,
//! `sweep.json` and `summary.csv`.

use crate::cli::{parse_range, Failure};
use crate::exit;
use anyhow::Context;
use formation::sweep::summary::{summarize, CellSummary, Spread, VERDICTS};
use formation::sweep::{parse_item, run_parallel, Axis, Row, SweepPlan, TreePath, Value};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// The base scenario file (TOML).
    pub scenario: PathBuf,
    /// A dotted path into the scenario and its values: a list
    /// (`robots.count=3,5,7`, `dynamics.safety=on,off`) or a range
    /// `start:end:count` (`obstacles[0].gap=0.4:1.6:7`). Repeatable: the
    /// sweep runs every combination.
    #[arg(long = "vary", value_name = "PATH=VALUES", value_parser = parse_axis, required = true)]
    pub vary: Vec<Axis>,
    /// Runs per cell, robots.random.seed + 0, 1, ..., K-1 (needs
    /// `[robots.random]`).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub seeds: u64,
    /// Output directory; a rerun with the same sweep resumes in it.
    #[arg(long)]
    pub out: PathBuf,
    /// Threads (default: every core).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// No progress and no summary (errors still go to stderr).
    #[arg(long)]
    pub quiet: bool,
    /// Print the per-cell summary as JSON on stdout instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also write every run's outputs and figures into OUT/runs/RUN/, as
    /// `simulate` does (slow: seconds per run).
    #[arg(long)]
    pub figures: bool,
    /// Draw OUT/plots/success_rate, time_to_goal (heat maps over the
    /// varied paths X and Y, a panel per value of a third) and
    /// closest_approach_cdf, as SVG and PNG.
    #[arg(long, value_name = "X,Y", value_parser = parse_plot)]
    pub plot: Option<(String, String)>,
}

/// Parses `X,Y`: two varied paths.
fn parse_plot(s: &str) -> Result<(String, String), String> {
    match s.split(',').map(str::trim).collect::<Vec<_>>().as_slice() {
        [x, y] if !x.is_empty() && !y.is_empty() => Ok((x.to_string(), y.to_string())),
        _ => Err(format!(
            "`{s}` is not X,Y: two varied paths, e.g. obstacles[0].gap,robots.count"
        )),
    }
}

/// Refuses `--plot` axes that are not varied, before any run.
fn check_plot(plot: &Option<(String, String)>, plan: &SweepPlan) -> Result<(), Failure> {
    let Some((x, y)) = plot else { return Ok(()) };
    let varied: Vec<&str> = plan.axes().iter().map(|a| a.path.as_str()).collect();
    for p in [x, y] {
        if !varied.contains(&p.as_str()) {
            return Err(Failure::new(
                exit::INVALID_INPUT,
                anyhow::anyhow!(
                    "--plot {x},{y}: `{p}` is not varied; give two of the --vary paths: {}",
                    varied.join(", ")
                ),
            ));
        }
    }
    if x == y {
        return Err(Failure::new(
            exit::INVALID_INPUT,
            anyhow::anyhow!("--plot {x},{y}: give two different varied paths"),
        ));
    }
    Ok(())
}

/// Parses `PATH=VALUES` (VALUES a comma list or `design-map`'s range).
pub fn parse_axis(s: &str) -> Result<Axis, String> {
    let (path, values) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}` is not PATH=VALUES, e.g. robots.count=3,5,7"))?;
    let path = TreePath::parse(path.trim()).map_err(|e| e.to_string())?;
    let values = if values.contains(':') {
        // Fifteen significant digits: `0.2:1.6:5` gives 0.9, not the
        // 0.9000000000000001 of its arithmetic, so the values are the
        // decimals the user meant and print as such.
        parse_range(values)?
            .values()
            .into_iter()
            .map(|x| Value::Float(format!("{x:.14e}").parse().unwrap_or(x)))
            .collect()
    } else {
        let items: Vec<&str> = values.split(',').collect();
        if items.iter().any(|i| i.trim().is_empty()) {
            return Err(format!(
                "--vary {}: `{values}` has an empty item; write a list as 3,5,7",
                path.as_str()
            ));
        }
        items.into_iter().map(parse_item).collect()
    };
    Ok(Axis { path, values })
}

/// What identifies a sweep in its directory: a rerun must match it.
fn spec_json(base: &formation::Scenario, plan: &SweepPlan) -> serde_json::Value {
    let axes: Vec<serde_json::Value> = plan
        .axes()
        .iter()
        .map(|a| {
            let v: Vec<String> = a.values.iter().map(|v| v.to_string()).collect();
            serde_json::json!({"path": a.path.as_str(), "values": v})
        })
        .collect();
    serde_json::json!({
        "scenario_hash": crate::cli::hex(&base.hash()),
        "vary": axes,
        "seeds": plan.seeds(),
    })
}

fn output_failure(path: &Path) -> impl FnOnce(std::io::Error) -> Failure + '_ {
    move |e| {
        Failure::new(
            exit::OUTPUT,
            anyhow::Error::new(e).context(format!(
                "cannot write {} (choose a writable --out directory)",
                path.display()
            )),
        )
    }
}

/// Writes the spec, or checks that the directory's spec is this sweep's.
fn claim_dir(out: &Path, spec: &serde_json::Value) -> Result<(), Failure> {
    std::fs::create_dir_all(out).map_err(output_failure(out))?;
    let p = out.join("sweep-spec.json");
    if let Ok(text) = std::fs::read_to_string(&p) {
        let old: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        if &old != spec {
            return Err(Failure::new(
                exit::INVALID_INPUT,
                anyhow::anyhow!(
                    "--out {} holds another sweep (its sweep-spec.json differs: another scenario, --vary or --seeds); choose another --out, or remove the directory to start again",
                    out.display()
                ),
            ));
        }
        return Ok(());
    }
    std::fs::write(&p, format!("{spec:#}\n")).map_err(output_failure(&p))
}

/// The rows already in the journal (a torn last line is dropped, so that
/// run is redone), and the journal rewritten without torn lines.
fn resume(journal: &Path, runs: usize) -> Result<Vec<Row>, Failure> {
    let Ok(text) = std::fs::read_to_string(journal) else {
        return Ok(Vec::new());
    };
    let mut seen = std::collections::BTreeSet::new();
    let rows: Vec<Row> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<Row>(l).ok())
        .filter(|r| r.run < runs && seen.insert(r.run))
        .collect();
    if rows.len() != text.lines().count() {
        let clean: String = rows.iter().map(|r| row_line(r) + "\n").collect();
        std::fs::write(journal, clean).map_err(output_failure(journal))?;
    }
    Ok(rows)
}

fn row_line(r: &Row) -> String {
    serde_json::to_string(r).unwrap_or_default()
}

/// Reads the base file and builds the plan (exit 2 on bad input).
fn load_plan(a: &SweepArgs) -> Result<(formation::Scenario, SweepPlan), Failure> {
    let invalid = |e: anyhow::Error| Failure::new(exit::INVALID_INPUT, e);
    let text = std::fs::read_to_string(&a.scenario)
        .with_context(|| format!("cannot read scenario {}", a.scenario.display()))
        .map_err(invalid)?;
    let base = formation::Scenario::from_toml(&text).map_err(|m| {
        invalid(anyhow::anyhow!(
            "scenario {} is malformed: {m}",
            a.scenario.display()
        ))
    })?;
    let plan = SweepPlan::new(&text, a.vary.clone(), a.seeds)
        .map_err(|e| Failure::new(exit::INVALID_INPUT, e))?;
    check_plot(&a.plot, &plan)?;
    Ok((base, plan))
}

/// Runs `coordinator sweep`.
pub fn sweep(a: SweepArgs) -> Result<i32, Failure> {
    let (base, plan) = load_plan(&a)?;
    claim_dir(&a.out, &spec_json(&base, &plan))?;
    let journal = a.out.join("sweep.jsonl");
    let mut rows = resume(&journal, plan.runs())?;
    let before = rows.len();
    let stop = crate::signals::install();
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut progress = SweepProgress::new(a.quiet || a.json, &plan, &rows);
    let figures = a.figures.then_some(a.out.as_path());
    let t = execute(
        &plan,
        jobs,
        &journal,
        &mut rows,
        &mut progress,
        figures,
        &|| stop.requested(),
    )?;
    rows.sort_by_key(|r| r.run);
    write_outputs(&a.out, &plan, &rows)?;
    if let Some((x, y)) = &a.plot {
        draw_plots(&a.out, &rows, x, y, a.quiet || a.json)?;
    }
    report(
        &a,
        &plan,
        &rows,
        Throughput {
            runs: rows.len() - before,
            ..t
        },
    );
    Ok(if stop.requested() {
        stop.exit_code()
    } else {
        exit::OK
    })
}

/// Runs the plan's runs missing from `rows` on `jobs` threads, appending
/// each to the journal as it finishes; a failed write stops the sweep.
fn execute(
    plan: &SweepPlan,
    jobs: usize,
    journal: &Path,
    rows: &mut Vec<Row>,
    progress: &mut SweepProgress,
    figures: Option<&Path>,
    interrupted: &(dyn Fn() -> bool + Sync),
) -> Result<Throughput, Failure> {
    let done: std::collections::BTreeSet<usize> = rows.iter().map(|r| r.run).collect();
    let todo: Vec<usize> = (0..plan.runs()).filter(|r| !done.contains(r)).collect();
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(journal)
        .map_err(output_failure(journal))?;
    let failed = std::sync::atomic::AtomicBool::new(false);
    let stop = || interrupted() || failed.load(std::sync::atomic::Ordering::Relaxed);
    let (start, mut ticks, mut write_error) = (Instant::now(), 0u64, None);
    run_parallel(
        &todo,
        jobs,
        &stop,
        &|run| match figures {
            None => plan.run(run, &stop),
            Some(out) => plan.run_with(run, &|s| {
                run_with_figures(s, &out.join("runs").join(run.to_string()), &stop)
            }),
        },
        &|run, msg| Row::panicked(plan, run, msg),
        &mut |row| {
            ticks += row.ticks.unwrap_or(0);
            if let Err(e) = writeln!(file, "{}", row_line(&row)).and_then(|_| file.flush()) {
                failed.store(true, std::sync::atomic::Ordering::Relaxed);
                write_error.get_or_insert(e);
            }
            progress.done(&row);
            rows.push(row);
        },
    );
    progress.finish();
    if let Some(e) = write_error {
        return Err(output_failure(journal)(e));
    }
    Ok(Throughput {
        runs: todo.len(),
        ticks,
        wall: start.elapsed().as_secs_f64(),
        jobs,
    })
}

fn draw_plots(out: &Path, rows: &[Row], x: &str, y: &str, quiet: bool) -> Result<(), Failure> {
    let files = plots::sweep_plots(&out.join("plots"), rows, x, y).map_err(|e| {
        let code = match e {
            plots::PlotError::Write { .. } | plots::PlotError::Draw { .. } => exit::OUTPUT,
            _ => exit::INVALID_INPUT,
        };
        Failure::new(code, e)
    })?;
    if !quiet {
        eprintln!("{} figures in {}", files.len(), out.join("plots").display());
    }
    Ok(())
}

/// What this invocation ran, for the summary.
struct Throughput {
    runs: usize,
    ticks: u64,
    wall: f64,
    jobs: usize,
}

fn report(a: &SweepArgs, plan: &SweepPlan, rows: &[Row], t: Throughput) {
    let cells = summarize(rows);
    let rate = |x: f64| x / t.wall.max(1e-9);
    if a.json {
        let v = serde_json::json!({
            "runs": plan.runs(),
            "recorded": rows.len(),
            "ran": t.runs,
            "jobs": t.jobs,
            "wall_time_s": t.wall,
            "runs_per_second": rate(t.runs as f64),
            "ticks_per_second": rate(t.ticks as f64),
            "cells": cells,
        });
        println!("{v}");
        return;
    }
    if a.quiet {
        return;
    }
    let counts: Vec<String> = VERDICTS
        .iter()
        .map(|v| {
            format!(
                "{} {}",
                rows.iter().filter(|r| r.verdict == *v).count(),
                v.as_str()
            )
        })
        .collect();
    println!(
        "{}/{} runs recorded ({}); this invocation ran {} in {:.2} s on {} threads: {:.2} runs/s, {:.0} ticks/s",
        rows.len(),
        plan.runs(),
        counts.join(", "),
        t.runs,
        t.wall,
        t.jobs,
        rate(t.runs as f64),
        rate(t.ticks as f64)
    );
    println!("  outputs in {}", a.out.display());
}

/// One run through `simulate`'s path (its files in `dir`) and its figures;
/// a failure to write them leaves the run out, with a warning.
fn run_with_figures(
    s: &formation::Scenario,
    dir: &Path,
    stop: &(dyn Fn() -> bool + Sync),
) -> Option<formation::metrics::Metrics> {
    // A resumed sweep redoes a torn run into its own directory.
    let opts = formation::sim::OutputOptions {
        force: true,
        ..Default::default()
    };
    match formation::sim::simulate(s, dir, opts, &|| stop()) {
        Ok(m) => {
            crate::cli::after_run_outputs(dir, true, true, false);
            Some(m)
        }
        Err(e) => {
            eprintln!("warning: {}: {e}", dir.display());
            None
        }
    }
}

/// Writes `sweep.csv`, `sweep.json` and `summary.csv` from every row.
fn write_outputs(out: &Path, plan: &SweepPlan, rows: &[Row]) -> Result<(), Failure> {
    let paths: Vec<&str> = plan.axes().iter().map(|a| a.path.as_str()).collect();
    let write = |name: &str, text: String| -> Result<(), Failure> {
        let p = out.join(name);
        std::fs::write(&p, text).map_err(output_failure(&p))
    };
    write("sweep.csv", rows_csv(&paths, rows))?;
    write(
        "sweep.json",
        serde_json::to_string_pretty(rows).unwrap_or_default() + "\n",
    )?;
    write("summary.csv", summary_csv(&paths, &summarize(rows)))
}

/// A CSV field, quoted when it holds a comma, a quote or a line break.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

fn opt<T: ToString>(x: Option<T>) -> String {
    x.map(|v| v.to_string()).unwrap_or_default()
}

fn value_text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

const ROW_COLUMNS: &str = "seed,verdict,time_to_goal_s,ticks,collisions_robot_robot,collisions_robot_obstacle,min_robot_distance,min_obstacle_clearance,final_side_cv,trace_digest,scenario_hash,wall_time_s,warnings,message";

/// `sweep.csv`: `run,cell`, one column per varied path, then [`ROW_COLUMNS`].
fn rows_csv(paths: &[&str], rows: &[Row]) -> String {
    let mut s = format!("run,cell,{},{ROW_COLUMNS}\n", header(paths));
    for r in rows {
        let mut f: Vec<String> = vec![r.run.to_string(), r.cell.to_string()];
        f.extend(r.values.iter().map(|(_, v)| field(&value_text(v))));
        f.extend([
            opt(r.seed),
            r.verdict.as_str().to_owned(),
            opt(r.time_to_goal_s),
            opt(r.ticks),
            opt(r.collisions_robot_robot),
            opt(r.collisions_robot_obstacle),
            opt(r.min_robot_distance),
            opt(r.min_obstacle_clearance),
            opt(r.final_side_cv),
            opt(r.trace_digest.as_ref()),
            opt(r.scenario_hash.as_ref()),
            r.wall_time_s.to_string(),
            field(&r.warnings.join("; ")),
            field(&opt(r.message.as_ref())),
        ]);
        s.push_str(&f.join(","));
        s.push('\n');
    }
    s
}

fn header(paths: &[&str]) -> String {
    paths.iter().map(|p| field(p)).collect::<Vec<_>>().join(",")
}

/// `summary.csv`: one row per cell.
fn summary_csv(paths: &[&str], cells: &[CellSummary]) -> String {
    let verdicts: Vec<&str> = VERDICTS.iter().map(|v| v.as_str()).collect();
    let mut s = format!(
        "cell,{},runs,{},success_rate,time_to_goal_s_median,time_to_goal_s_worst,collisions_median,collisions_worst,min_robot_distance_median,min_robot_distance_worst,min_obstacle_clearance_median,min_obstacle_clearance_worst,final_side_cv_median,final_side_cv_worst,warnings\n",
        header(paths),
        verdicts.join(",")
    );
    let spread = |x: &Spread| [opt(x.median), opt(x.worst)];
    for c in cells {
        let mut f = vec![c.cell.to_string()];
        f.extend(c.values.iter().map(|(_, v)| field(&value_text(v))));
        f.push(c.runs.to_string());
        f.extend(c.verdicts.iter().map(|n| n.to_string()));
        f.push(c.success_rate.to_string());
        for x in [
            &c.time_to_goal_s,
            &c.collisions,
            &c.min_robot_distance,
            &c.min_obstacle_clearance,
            &c.final_side_cv,
        ] {
            f.extend(spread(x));
        }
        f.push(field(&c.warnings.join("; ")));
        s.push_str(&f.join(","));
        s.push('\n');
    }
    s
}

/// The sweep's progress on stderr: complete cells and runs done, each
/// per second, and the time left at the runs' rate; rewritten in place about 4 times
/// a second on a terminal, a plain line every 10 s elsewhere (as
/// `simulate`'s progress).
struct SweepProgress {
    quiet: bool,
    tty: bool,
    total: usize,
    seeds: usize,
    /// Runs recorded per cell.
    per_cell: Vec<usize>,
    cells_done: usize,
    /// Cells completed by this invocation.
    new_cells: usize,
    runs_done: usize,
    new_runs: usize,
    start: Instant,
    last: Instant,
    drawn: bool,
}

impl SweepProgress {
    fn new(quiet: bool, plan: &SweepPlan, rows: &[Row]) -> SweepProgress {
        use std::io::IsTerminal;
        let now = Instant::now();
        if !quiet && !rows.is_empty() {
            eprintln!(
                "resuming: {} of {} runs already recorded",
                rows.len(),
                plan.runs()
            );
        }
        let mut p = SweepProgress {
            quiet,
            tty: std::io::stderr().is_terminal(),
            total: plan.runs(),
            seeds: plan.seeds() as usize,
            per_cell: vec![0; plan.cells()],
            cells_done: 0,
            new_cells: 0,
            runs_done: 0,
            new_runs: 0,
            start: now,
            last: now,
            drawn: false,
        };
        rows.iter().for_each(|r| p.count(r));
        p.new_cells = 0;
        p
    }

    fn count(&mut self, row: &Row) {
        self.runs_done += 1;
        if let Some(n) = self.per_cell.get_mut(row.cell) {
            *n += 1;
            if *n == self.seeds {
                self.cells_done += 1;
                self.new_cells += 1;
            }
        }
    }

    fn done(&mut self, row: &Row) {
        self.count(row);
        self.new_runs += 1;
        let every = if self.tty { 0.25 } else { 10.0 };
        if self.quiet || self.last.elapsed().as_secs_f64() < every {
            return;
        }
        self.last = Instant::now();
        let secs = self.start.elapsed().as_secs_f64().max(1e-9);
        let rate = self.new_runs as f64 / secs;
        let left = (self.total - self.runs_done) as f64 / rate.max(1e-9);
        let line = format!(
            "cells {}/{} ({:.2}/s), runs {}/{} ({:.0}%, {rate:.2}/s), {} left",
            self.cells_done,
            self.per_cell.len(),
            self.new_cells as f64 / secs,
            self.runs_done,
            self.total,
            100.0 * self.runs_done as f64 / self.total.max(1) as f64,
            duration(left)
        );
        if self.tty {
            eprint!("\r\x1b[2K{line}");
            self.drawn = true;
        } else {
            eprintln!("{line}");
        }
    }

    fn finish(&mut self) {
        if self.drawn {
            eprint!("\r\x1b[2K");
        }
    }
}

/// `1h02m`, `3m05s`, `12s`.
fn duration(s: f64) -> String {
    let s = s.round() as u64;
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, m, sec) => format!("{m}m{sec:02}s"),
        (h, m, _) => format!("{h}h{m:02}m"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_parse_lists_and_ranges() {
        let a = parse_axis("robots.count=3,5,7").unwrap();
        assert_eq!(
            a.values,
            vec![Value::Integer(3), Value::Integer(5), Value::Integer(7)]
        );
        let r = parse_axis("obstacles[0].gap=0.2:1.6:5").unwrap();
        assert_eq!(r.values.len(), 5);
        assert_eq!(r.values[2], Value::Float(0.9));
        assert_eq!(r.values[4], Value::Float(1.6));
        let s = parse_axis("dynamics.safety=on,off").unwrap();
        assert_eq!(s.values[1], Value::String("off".into()));
        assert!(parse_axis("fpf.kv").unwrap_err().contains("PATH=VALUES"));
        assert!(parse_axis("fpf.kv=1,,2")
            .unwrap_err()
            .contains("empty item"));
        assert!(parse_axis("fpf.kv=1:2:x").unwrap_err().contains("count"));
    }

    #[test]
    fn csv_fields_are_quoted() {
        assert_eq!(field("a,b"), "\"a,b\"");
        assert_eq!(field("say \"x\""), "\"say \"\"x\"\"\"");
        assert_eq!(duration(3725.0), "1h02m");
        assert_eq!(duration(65.0), "1m05s");
    }
}
