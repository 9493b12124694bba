//! Reading a run's output directory back.

use crate::PlotError;
use formation::dynamics::{AgentState, Model, SliceSnapshot};
use formation::shape::ShapeFrame;
use formation::Scenario;
use nalgebra::Vector2;
use std::path::{Path, PathBuf};

/// One row of `ticks.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TickRow {
    pub tick: u64,
    pub t: f64,
    pub members: u64,
    pub min_robot_distance: f64,
    pub min_obstacle_clearance: f64,
    pub deviation: f64,
    /// The shape in force (the ring for runs written before it was there).
    pub shape: ShapeFrame,
}

/// A robot that vanished from the trace: last seen at `tick`, at `pos`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Death {
    pub robot: usize,
    /// The last tick the robot was in the trace.
    pub tick: u64,
    /// Index of that tick in [`Run::ticks`].
    pub index: usize,
    pub pos: Vector2<f64>,
}

/// One replan of the virtual agent's route (`metrics.json` `route.replans`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Replan {
    pub tick: u64,
    pub reason: String,
    /// The new route from the agent's position on; empty when no route
    /// was found (the old one is kept).
    pub waypoints: Vec<Vector2<f64>>,
}

/// The virtual agent's planned route (`metrics.json` `route`).
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Route {
    /// The first plan, start to goal.
    pub waypoints: Vec<Vector2<f64>>,
    /// Indices into `waypoints` of the gates (narrow passages).
    pub gates: Vec<usize>,
    /// Every replan, in the order recorded.
    pub replans: Vec<Replan>,
}

impl Route {
    /// The waypoints of the route in force at `tick`: the latest replan at
    /// or before it that found a route, else the first plan.
    pub(crate) fn active_at(&self, tick: u64) -> &[Vector2<f64>] {
        self.replans
            .iter()
            .rev()
            .find(|r| r.tick <= tick && !r.waypoints.is_empty())
            .map_or(&self.waypoints[..], |r| &r.waypoints[..])
    }

    /// The gates' positions.
    pub(crate) fn gate_points(&self) -> impl Iterator<Item = Vector2<f64>> + '_ {
        self.gates
            .iter()
            .filter_map(|&g| self.waypoints.get(g).copied())
    }

    /// Every waypoint of every plan.
    pub(crate) fn all_points(&self) -> impl Iterator<Item = Vector2<f64>> + '_ {
        self.waypoints
            .iter()
            .chain(self.replans.iter().flat_map(|r| r.waypoints.iter()))
            .copied()
    }
}

/// A robot the stall monitor gave up on (`metrics.json` `stall.robots`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StalledRobot {
    pub robot: u64,
    pub pos: Vector2<f64>,
    /// How far it lagged behind its place (m), if recorded.
    pub lag: Option<f64>,
    /// For how long it made no progress (s), if recorded.
    pub stalled_s: Option<f64>,
}

/// Why and where a run stalled (`metrics.json` `stall`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Stall {
    pub tick: u64,
    pub reason: String,
    pub robots: Vec<StalledRobot>,
}

fn point(v: &serde_json::Value) -> Option<Vector2<f64>> {
    let a = v.as_array()?;
    match a.as_slice() {
        [x, y] => {
            let p = Vector2::new(x.as_f64()?, y.as_f64()?);
            (p.x.is_finite() && p.y.is_finite()).then_some(p)
        }
        _ => None,
    }
}

/// A list of `[x, y]` points; `None` if any entry is not one.
fn points(v: Option<&serde_json::Value>) -> Option<Vec<Vector2<f64>>> {
    match v {
        None | Some(serde_json::Value::Null) => Some(Vec::new()),
        Some(v) => v.as_array()?.iter().map(point).collect(),
    }
}

/// The `route` of `metrics.json`; `None` when missing, `null` or malformed
/// (then with a warning).
pub(crate) fn parse_route(metrics: &serde_json::Value) -> Option<Route> {
    let v = metrics.get("route").filter(|v| !v.is_null())?;
    let parse = || -> Option<Route> {
        let waypoints = points(v.get("waypoints"))?;
        let gates = match v.get("gates") {
            None | Some(serde_json::Value::Null) => Vec::new(),
            Some(g) => g
                .as_array()?
                .iter()
                .map(|g| g.as_u64().map(|g| g as usize))
                .collect::<Option<_>>()?,
        };
        let replans = match v.get("replans") {
            None | Some(serde_json::Value::Null) => Vec::new(),
            Some(r) => r
                .as_array()?
                .iter()
                .map(|r| {
                    Some(Replan {
                        tick: r.get("tick")?.as_u64()?,
                        reason: r
                            .get("reason")
                            .and_then(|s| s.as_str())
                            .unwrap_or("")
                            .to_owned(),
                        waypoints: points(r.get("waypoints"))?,
                    })
                })
                .collect::<Option<_>>()?,
        };
        Some(Route {
            waypoints,
            gates,
            replans,
        })
    };
    let route = parse();
    if route.is_none() {
        tracing::warn!("metrics.json: malformed `route`; not drawn");
    }
    route
}

/// The `stall` of `metrics.json`; `None` when missing, `null` or malformed.
pub(crate) fn parse_stall(metrics: &serde_json::Value) -> Option<Stall> {
    let v = metrics.get("stall").filter(|v| !v.is_null())?;
    let parse = || -> Option<Stall> {
        let robots = match v.get("robots") {
            None | Some(serde_json::Value::Null) => Vec::new(),
            Some(r) => r
                .as_array()?
                .iter()
                .map(|r| {
                    Some(StalledRobot {
                        robot: r.get("robot")?.as_u64()?,
                        pos: point(r.get("pos")?)?,
                        lag: r.get("lag").and_then(|v| v.as_f64()),
                        stalled_s: r.get("stalled_s").and_then(|v| v.as_f64()),
                    })
                })
                .collect::<Option<_>>()?,
        };
        Some(Stall {
            tick: v.get("tick")?.as_u64()?,
            reason: v
                .get("reason")
                .and_then(|s| s.as_str())
                .unwrap_or("")
                .to_owned(),
            robots,
        })
    };
    let stall = parse();
    if stall.is_none() {
        tracing::warn!("metrics.json: malformed `stall`; not drawn");
    }
    stall
}

/// A run read back from its output directory.
pub(crate) struct Run {
    pub scenario: Scenario,
    pub model: Model,
    pub dt: f64,
    /// Ticks of the trace, increasing.
    pub ticks: Vec<u64>,
    /// The virtual agent at each tick.
    pub va: Vec<AgentState>,
    /// The robots at each tick, by slot.
    pub robots: Vec<Vec<Option<AgentState>>>,
    /// `ticks.csv`.
    pub rows: Vec<TickRow>,
    /// Robots that disappeared from the trace.
    pub deaths: Vec<Death>,
    /// `metrics.json` (`Null` when missing).
    pub metrics: serde_json::Value,
    /// The virtual agent's planned route (`None`: routing disabled, or an
    /// older run).
    pub route: Option<Route>,
    /// Where the run stalled, if it did.
    pub stall: Option<Stall>,
}

impl Run {
    /// The shape in force at trace index `k` (from `ticks.csv`'s row of
    /// the same tick), if the row is there.
    pub(crate) fn shape_at(&self, k: usize) -> Option<ShapeFrame> {
        let tick = *self.ticks.get(k)?;
        let i = self.rows.binary_search_by_key(&tick, |r| r.tick).ok()?;
        Some(self.rows[i].shape)
    }
}

fn read(path: &Path) -> Result<String, PlotError> {
    std::fs::read_to_string(path).map_err(|source| PlotError::Read {
        path: path.to_owned(),
        source,
    })
}

/// A trace file of an unfinished run (`complete = false`) without a last
/// line the kill cut short: the run writes whole lines, but a `write` that
/// SIGKILL interrupts can end mid-line. Rows after the checkpoint are not
/// covered by its digest, so the cut one is dropped, with a warning.
fn whole_lines(path: &Path, mut text: String, unfinished: bool) -> String {
    if unfinished && !text.is_empty() && !text.ends_with('\n') {
        let keep = text.rfind('\n').map_or(0, |i| i + 1);
        tracing::warn!(path = %path.display(), bytes = text.len() - keep, "the unfinished run's last line was cut short; dropped");
        text.truncate(keep);
    }
    text
}

fn parse_err(path: &Path, line: usize, message: impl Into<String>) -> PlotError {
    PlotError::Parse {
        path: path.to_owned(),
        line,
        message: message.into(),
    }
}

/// Splits a CSV file into its header's column indices for `names` and rows.
fn columns<'a>(
    path: &Path,
    text: &'a str,
    names: &[&str],
) -> Result<(Vec<usize>, impl Iterator<Item = (usize, &'a str)>), PlotError> {
    let mut lines = text.lines().enumerate();
    let header = lines
        .next()
        .ok_or_else(|| parse_err(path, 1, "empty file, expected a header"))?
        .1;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let idx = names
        .iter()
        .map(|n| {
            cols.iter()
                .position(|c| c == n)
                .ok_or_else(|| parse_err(path, 1, format!("no column `{n}` in the header")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((
        idx,
        lines
            .map(|(i, l)| (i + 1, l))
            .filter(|(_, l)| !l.trim().is_empty()),
    ))
}

fn field<T: std::str::FromStr>(
    path: &Path,
    line: usize,
    fields: &[&str],
    i: usize,
    name: &str,
) -> Result<T, PlotError> {
    let s = fields
        .get(i)
        .ok_or_else(|| parse_err(path, line, format!("missing field `{name}`")))?;
    s.trim()
        .parse()
        .map_err(|_| parse_err(path, line, format!("bad `{name}`: {s:?}")))
}

/// Reads `ticks.csv` (of an `unfinished` run: [`whole_lines`]).
pub(crate) fn read_ticks(path: &Path, unfinished: bool) -> Result<Vec<TickRow>, PlotError> {
    let text = whole_lines(path, read(path)?, unfinished);
    let names = [
        "tick",
        "t",
        "members",
        "min_robot_distance",
        "min_obstacle_clearance",
        "deviation",
    ];
    let shape_names = ["shape_along", "shape_across", "shape_cos", "shape_sin"];
    let has_shape = text
        .lines()
        .next()
        .is_some_and(|h| h.split(',').any(|c| c.trim() == shape_names[0]));
    let (idx, lines) = if has_shape {
        let all: Vec<&str> = names.iter().chain(&shape_names).copied().collect();
        columns(path, &text, &all)?
    } else {
        columns(path, &text, &names)?
    };
    let mut out = Vec::new();
    for (line, l) in lines {
        let f: Vec<&str> = l.split(',').collect();
        let shape = if has_shape {
            let v = |k: usize| field::<f64>(path, line, &f, idx[6 + k], shape_names[k]);
            ShapeFrame {
                axes: [v(0)?, v(1)?],
                heading: [v(2)?, v(3)?],
            }
        } else {
            ShapeFrame::RING
        };
        out.push(TickRow {
            shape,
            tick: field(path, line, &f, idx[0], names[0])?,
            t: field(path, line, &f, idx[1], names[1])?,
            members: field(path, line, &f, idx[2], names[2])?,
            min_robot_distance: field(path, line, &f, idx[3], names[3])?,
            min_obstacle_clearance: field(path, line, &f, idx[4], names[4])?,
            deviation: field(path, line, &f, idx[5], names[5])?,
        });
    }
    Ok(out)
}

/// Robot slots beyond this are refused (a corrupt id would allocate huge
/// per-tick vectors).
const MAX_SLOTS: usize = 100_000;

/// Refuses a `trace.csv` that is not the trace `metrics.json` describes
/// (files of two runs in one directory): its digest, recomputed from the
/// rows, must be the metrics' `trace_file_digest` (a trace written every
/// K > 1 ticks) or else `trace_digest` (when the metrics have one). The
/// checkpoint of an unfinished run (`complete = false`) covers the ticks up
/// to its `ticks`; the rows the run wrote after it are not checked.
fn check_digest(
    trace_path: &Path,
    metrics_path: &Path,
    metrics: &serde_json::Value,
    ticks: &[u64],
    va: &[AgentState],
    robots: &[Vec<Option<AgentState>>],
) -> Result<(), PlotError> {
    let file_digest = metrics["trace_file_digest"].as_str();
    let Some(want) = file_digest.or(metrics["trace_digest"].as_str()) else {
        return Ok(());
    };
    let upto = match (&metrics["complete"], metrics["ticks"].as_u64()) {
        (serde_json::Value::Bool(false), Some(last)) => {
            tracing::warn!("metrics.json is the checkpoint of an unfinished run (complete = false) at tick {last}");
            last
        }
        _ => u64::MAX,
    };
    let mut d = formation::metrics::TraceDigest::default();
    for (k, &tick) in ticks.iter().enumerate().take_while(|&(_, &t)| t <= upto) {
        let members: Vec<(usize, &AgentState)> = robots[k]
            .iter()
            .enumerate()
            .filter_map(|(id, r)| r.as_ref().map(|s| (id, s)))
            .collect();
        d.tick(tick, &va[k], members.len());
        for (id, s) in members {
            d.member(id, s);
        }
    }
    let got = d.finish();
    if got == want {
        return Ok(());
    }
    Err(parse_err(
        trace_path,
        0,
        format!(
            "is not the trace of {} (digest {got}, the metrics say {want}): the directory holds files of two runs; run again into an empty directory",
            metrics_path.display()
        ),
    ))
}

impl Run {
    /// Reads `scenario.json`, `trace.csv`, `ticks.csv` and (if present)
    /// `metrics.json` from a run's output directory.
    pub(crate) fn load(dir: &Path) -> Result<Run, PlotError> {
        let sc_path = dir.join("scenario.json");
        let scenario =
            Scenario::from_canonical_json(&read(&sc_path)?).map_err(|e| PlotError::Scenario {
                path: sc_path.clone(),
                message: e.to_string(),
            })?;
        let (model, _init) = scenario.compile().map_err(|issues| PlotError::Scenario {
            path: sc_path.clone(),
            message: issues.to_string(),
        })?;
        let slots = scenario.robots.count;
        let metrics_path = dir.join("metrics.json");
        let metrics = match std::fs::read_to_string(&metrics_path) {
            Ok(t) => serde_json::from_str(&t).unwrap_or_else(|e| {
                tracing::warn!(path = %metrics_path.display(), error = %e, "metrics.json unreadable; ignored");
                serde_json::Value::Null
            }),
            Err(_) => serde_json::Value::Null,
        };
        let unfinished = metrics["complete"] == serde_json::Value::Bool(false);
        let trace_path = dir.join("trace.csv");
        let text = whole_lines(&trace_path, read(&trace_path)?, unfinished);
        let names = ["tick", "id", "x", "y", "vx", "vy"];
        let (idx, lines) = columns(&trace_path, &text, &names)?;
        let mut ticks: Vec<u64> = Vec::new();
        let mut va: Vec<Option<AgentState>> = Vec::new();
        let mut robots: Vec<Vec<Option<AgentState>>> = Vec::new();
        let mut ignored = 0usize;
        for (line, l) in lines {
            let f: Vec<&str> = l.split(',').collect();
            let p = &trace_path;
            let tick: u64 = field(p, line, &f, idx[0], "tick")?;
            let id: i64 = field(p, line, &f, idx[1], "id")?;
            let s = AgentState {
                pos: Vector2::new(
                    field(p, line, &f, idx[2], "x")?,
                    field(p, line, &f, idx[3], "y")?,
                ),
                vel: Vector2::new(
                    field(p, line, &f, idx[4], "vx")?,
                    field(p, line, &f, idx[5], "vy")?,
                ),
            };
            match ticks.last() {
                Some(&last) if last == tick => {}
                Some(&last) if tick < last => {
                    return Err(parse_err(p, line, format!("tick {tick} after tick {last}")));
                }
                _ => {
                    ticks.push(tick);
                    va.push(None);
                    robots.push(vec![None; slots]);
                }
            }
            let k = ticks.len() - 1;
            if id == -1 {
                va[k] = Some(s);
            } else if id >= 0 && (id as usize) < slots.min(MAX_SLOTS) {
                robots[k][id as usize] = Some(s);
            } else {
                ignored += 1;
            }
        }
        if ignored > 0 {
            tracing::warn!(
                rows = ignored,
                "trace rows with ids outside the scenario ignored"
            );
        }
        if ticks.is_empty() {
            return Err(PlotError::Empty { path: trace_path });
        }
        // A tick without the virtual agent keeps its previous state.
        let mut prev: Option<AgentState> = None;
        let mut va_full = Vec::with_capacity(va.len());
        for (k, v) in va.into_iter().enumerate() {
            match v.or(prev) {
                Some(s) => {
                    prev = Some(s);
                    va_full.push(s);
                }
                None => {
                    return Err(parse_err(
                        &trace_path,
                        0,
                        format!("no virtual agent (id -1) at or before tick {}", ticks[k]),
                    ))
                }
            }
        }
        let rows = read_ticks(&dir.join("ticks.csv"), unfinished)?;
        check_digest(
            &trace_path,
            &metrics_path,
            &metrics,
            &ticks,
            &va_full,
            &robots,
        )?;
        let deaths = find_deaths(&ticks, &robots);
        let route = parse_route(&metrics);
        let stall = parse_stall(&metrics);
        Ok(Run {
            dt: scenario.dt,
            scenario,
            model,
            ticks,
            va: va_full,
            robots,
            rows,
            deaths,
            metrics,
            route,
            stall,
        })
    }

    /// The snapshot of tick index `k`.
    pub(crate) fn snapshot(&self, k: usize) -> SliceSnapshot<'_> {
        SliceSnapshot {
            va: self.va[k],
            robots: &self.robots[k],
        }
    }

    /// Time (s) of tick index `k`.
    pub(crate) fn time(&self, k: usize) -> f64 {
        self.ticks[k] as f64 * self.dt
    }

    /// Index of the tick `tick` in [`Run::ticks`] (the nearest one not after it).
    pub(crate) fn index_of(&self, tick: u64) -> usize {
        self.ticks.partition_point(|&t| t <= tick).saturating_sub(1)
    }

    /// Robot slots.
    pub(crate) fn slots(&self) -> usize {
        self.scenario.robots.count
    }

    /// The robots present at tick index `k`, in angular order around their
    /// centroid (around the virtual agent the polygon would cross itself
    /// while the virtual agent leads a squeezed formation; for a formed
    /// polygon both orders agree).
    pub(crate) fn polygon(&self, k: usize) -> Vec<Vector2<f64>> {
        let mut pts: Vec<Vector2<f64>> = self.robots[k].iter().flatten().map(|s| s.pos).collect();
        let c = if pts.is_empty() {
            self.va[k].pos
        } else {
            pts.iter().sum::<Vector2<f64>>() / pts.len() as f64
        };
        pts.sort_by(|a, b| {
            let aa = (a.y - c.y).atan2(a.x - c.x);
            let bb = (b.y - c.y).atan2(b.x - c.x);
            aa.total_cmp(&bb)
        });
        pts
    }

    /// The five moments I..V, as indices into [`Run::ticks`].
    pub(crate) fn moments(&self) -> [usize; 5] {
        let (t, d): (Vec<u64>, Vec<f64>) = self.rows.iter().map(|r| (r.tick, r.deviation)).unzip();
        let by_deviation = crate::five_moments(&t, &d).map(|tick| self.index_of(tick));
        match self.narrow_stretch() {
            // The deformation peaked before the formation reached the
            // route's narrow place (in the assembly): the moments are the
            // agent's way through that place instead.
            Some((from, to)) if self.along(by_deviation[2]) < from => {
                self.moments_through(from, to).unwrap_or(by_deviation)
            }
            _ => by_deviation,
        }
    }

    /// The narrowest stretch of the first route (`metrics.json`
    /// `shape.stretches`), as `[from, to]` metres along it.
    fn narrow_stretch(&self) -> Option<(f64, f64)> {
        let list = self.metrics.get("shape")?.get("stretches")?.as_array()?;
        let narrowest = list.iter().min_by(|a, b| {
            let c = |v: &serde_json::Value| v.get("clearance").and_then(|c| c.as_f64());
            c(a).unwrap_or(f64::INFINITY)
                .total_cmp(&c(b).unwrap_or(f64::INFINITY))
        })?;
        Some((
            narrowest.get("from")?.as_f64()?,
            narrowest.get("to")?.as_f64()?,
        ))
    }

    /// How far along the first route (m) the agent is at trace index `k`
    /// (of its nearest point; 0 without a route).
    fn along(&self, k: usize) -> f64 {
        let (Some(route), Some(va)) = (&self.route, self.va.get(k)) else {
            return 0.0;
        };
        let (mut best, mut at, mut run) = (f64::INFINITY, 0.0, 0.0);
        for w in route.waypoints.windows(2) {
            let ab = w[1] - w[0];
            let len = ab.norm();
            let t = if len > 0.0 {
                ((va.pos - w[0]).dot(&ab) / (len * len)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = (w[0] + ab * t - va.pos).norm();
            if d < best {
                (best, at) = (d, run + t * len);
            }
            run += len;
        }
        at
    }

    /// I..V as the agent goes through the stretch `[from, to]`: I the
    /// least deformed tick between the agent setting off and II; II when
    /// the formation's front reaches the stretch; III half way; IV at its
    /// end; V once the shape is the first tick's again and its deviation
    /// back to I's (or the last tick). `None` if the agent never reaches
    /// `to`.
    fn moments_through(&self, from: f64, to: f64) -> Option<[usize; 5]> {
        let n = self.ticks.len();
        let ring = self.model.equilibrium_radius(self.scenario.robots.count);
        let first = |s: f64, after: usize| (after..n).find(|&k| self.along(k) >= s);
        let row = |k: usize| {
            let tick = self.ticks.get(k)?;
            let i = self.rows.binary_search_by_key(tick, |r| r.tick).ok()?;
            self.rows.get(i)
        };
        let dev = |k: usize| row(k).map_or(f64::INFINITY, |r| r.deviation);
        let off = first(1e-3, 0)?;
        let two = first(from - ring, off + 1)?;
        let three = first(0.5 * (from + to), two + 1)?;
        let four = first(to, three + 1)?;
        let one = (off..two)
            .min_by(|&a, &b| dev(a).total_cmp(&dev(b)))
            .unwrap_or(off);
        let calm = dev(one).max(self.scenario.stop.settle_deviation);
        let user = row(0).map(|r| r.shape);
        let five = (four + 1..n)
            .find(|&k| row(k).map(|r| r.shape) == user && dev(k) <= calm)
            .unwrap_or(n - 1);
        (one < two && five > four).then_some([one, two, three, four, five])
    }

    /// Failures reported by a multi-process run (`metrics.json`
    /// `runtime.failures`), as `(robot, detected_tick, the entry)`.
    pub(crate) fn reported_failures(&self) -> Vec<(u64, u64, serde_json::Value)> {
        let Some(list) = self
            .metrics
            .get("runtime")
            .and_then(|r| r.get("failures"))
            .and_then(|f| f.as_array())
        else {
            return Vec::new();
        };
        list.iter()
            .filter_map(|f| {
                let robot = f.get("robot")?.as_u64()?;
                let tick = f.get("detected_tick")?.as_u64()?;
                Some((robot, tick, f.clone()))
            })
            .collect()
    }

    /// The output directory's plot folder.
    pub(crate) fn plot_dir(dir: &Path) -> PathBuf {
        dir.join("plots")
    }
}

/// Robots present at one tick and absent at the next (and never back at a
/// later one while absent: a robot that comes back ends that death).
fn find_deaths(ticks: &[u64], robots: &[Vec<Option<AgentState>>]) -> Vec<Death> {
    let mut out = Vec::new();
    let slots = robots.first().map_or(0, Vec::len);
    for r in 0..slots {
        for k in 0..robots.len().saturating_sub(1) {
            if let (Some(s), None) = (robots[k][r], robots[k + 1][r]) {
                out.push(Death {
                    robot: r,
                    tick: ticks[k],
                    index: k,
                    pos: s.pos,
                });
            }
        }
    }
    out.sort_by_key(|d| d.tick);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn route_and_stall_from_metrics() {
        assert_eq!(parse_route(&json!({})), None);
        assert_eq!(parse_route(&json!({"route": null})), None);
        assert_eq!(parse_route(&serde_json::Value::Null), None);
        assert_eq!(
            parse_route(&json!({"route": {"waypoints": [[0, "x"]]}})),
            None
        );
        let m = json!({
            "route": {
                "waypoints": [[-4.0, 0.0], [0.0, 1.6], [4.0, 0.0]],
                "gates": [1, 7],
                "replans": [
                    {"tick": 50, "reason": "a", "waypoints": [[-1.0, 0.0], [4.0, 0.0]]},
                    {"tick": 90, "reason": "b", "waypoints": []}
                ]
            },
            "stall": {"tick": 99, "reason": "r", "robots": [{"robot": 3, "pos": [1.0, 2.0], "lag": 0.4}]}
        });
        let r = parse_route(&m).expect("route");
        assert_eq!(r.waypoints.len(), 3);
        assert_eq!(
            r.gate_points().collect::<Vec<_>>(),
            [Vector2::new(0.0, 1.6)]
        );
        assert_eq!(r.replans.len(), 2);
        assert_eq!(r.active_at(49).len(), 3);
        assert_eq!(r.active_at(50).len(), 2);
        // A failed replan keeps the route in force.
        assert_eq!(r.active_at(1000).len(), 2);
        assert_eq!(r.all_points().count(), 5);
        let s = parse_stall(&m).expect("stall");
        assert_eq!((s.tick, s.robots.len()), (99, 1));
        assert_eq!(s.robots[0].pos, Vector2::new(1.0, 2.0));
        assert_eq!((s.robots[0].lag, s.robots[0].stalled_s), (Some(0.4), None));
        assert_eq!(parse_stall(&json!({"stall": null})), None);
    }
}
