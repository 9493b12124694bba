//! Parameter sweeps: one scenario's TOML tree varied along dotted paths
//! (`robots.count`, `obstacles[0].gap`), every combination run by the
//! reference simulator in memory (no files), on several threads.
//!
//! A run's scenario is the base file's TOML tree with the cell's values
//! set, written back to TOML text and loaded by [`Scenario::from_toml`] and
//! [`Scenario::validate`], the path `coordinator simulate` takes: a run's
//! trace digest is that of `simulate` on the same text.
//!
//! # Seeds
//! With `[robots.random]`, run `k` of a cell (`k < seeds`) sets
//! `robots.random.seed` to the cell's seed plus `k`. With explicit
//! `robots.start` there is nothing random to vary: `seeds` must be 1, and
//! the rows carry no seed.

use crate::metrics::Metrics;
use crate::scenario::{Issues, Scenario};
use crate::sim::{stop_reason, Simulation, StopReason};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

pub mod summary;

pub use toml::Value;

/// Why a sweep cannot start (a bad `--vary`, a base file that does not parse).
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The base scenario's text is not TOML for the schema.
    #[error("the scenario is malformed: {0}")]
    Base(String),
    /// A path is not of the form `key.key[index].key`.
    #[error("--vary {path}: {reason}")]
    Path {
        /// The path as given.
        path: String,
        /// What is wrong with it and how to write it.
        reason: String,
    },
    /// A path names a field the scenario schema does not have.
    #[error("--vary {path}: the scenario has no such field: {message}")]
    UnknownField {
        /// The path as given.
        path: String,
        /// The parser's message (it lists the expected fields).
        message: String,
    },
    /// `--seeds` above 1 for a scenario with explicit start positions.
    #[error("--seeds {seeds}: the scenario gives explicit robots.start, so there is no random start to vary; give a [robots.random] table or drop --seeds")]
    SeedsWithoutRandom {
        /// The seeds asked for.
        seeds: u64,
    },
    /// Bad counts: no values, no seeds, too many runs.
    #[error("{0}")]
    Size(String),
}

/// One step of a dotted path: a table key or an array index.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Step {
    Key(String),
    Index(usize),
}

/// A dotted path into a TOML tree: `robots.count`, `obstacles[0].gap`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TreePath {
    text: String,
    steps: Vec<Step>,
}

impl TreePath {
    /// Parses `key(.key|[index])*`; keys are letters, digits, `_` and `-`.
    pub fn parse(text: &str) -> Result<TreePath, SweepError> {
        let bad = |reason: String| SweepError::Path {
            path: text.to_owned(),
            reason,
        };
        let mut steps = Vec::new();
        for part in text.split('.') {
            let (key, mut rest) = part.split_at(part.find('[').unwrap_or(part.len()));
            let key_ok = !key.is_empty()
                && key
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
            if !key_ok {
                return Err(bad(format!(
                    "`{part}` is not a key; write the path as key.key[index].key, e.g. obstacles[0].gap"
                )));
            }
            steps.push(Step::Key(key.to_owned()));
            while !rest.is_empty() {
                let close = rest.find(']').filter(|_| rest.starts_with('['));
                let Some(close) = close else {
                    return Err(bad(format!("`{part}`: an index is written [n]")));
                };
                let n = rest[1..close]
                    .parse::<usize>()
                    .map_err(|_| bad(format!("`{}` is not an index", &rest[1..close])))?;
                steps.push(Step::Index(n));
                rest = &rest[close + 1..];
            }
        }
        Ok(TreePath {
            text: text.to_owned(),
            steps,
        })
    }

    /// The path as written.
    pub fn as_str(&self) -> &str {
        &self.text
    }

    /// Sets the value at this path: missing tables on the way and a
    /// missing last key are created; an index must exist. A number takes
    /// the kind (integer or float) of the value it replaces.
    pub fn set(&self, tree: &mut toml::Table, value: Value) -> Result<(), SweepError> {
        let bad = |reason: String| SweepError::Path {
            path: self.text.clone(),
            reason,
        };
        let (last, walk) = self.steps.split_last().expect("a parsed path has a step");
        let mut here = TreeRef::Table(tree);
        for (k, step) in walk.iter().enumerate() {
            let next_is_key = matches!(self.steps[k + 1], Step::Key(_));
            here = here
                .child(step, next_is_key)
                .map_err(|e| bad(format!("at `{}`: {e}", self.prefix(k + 1))))?;
        }
        let slot = here.leaf(last).map_err(|e| bad(e.to_string()))?;
        *slot = coerce(Some(&*slot), value);
        Ok(())
    }

    /// The value at this path, if there is one.
    pub fn get<'a>(&self, tree: &'a toml::Table) -> Option<&'a Value> {
        let (first, rest) = self.steps.split_first()?;
        let Step::Key(k) = first else { return None };
        let mut here = tree.get(k)?;
        for step in rest {
            here = match step {
                Step::Key(k) => here.get(k.as_str())?,
                Step::Index(i) => here.get(*i)?,
            };
        }
        Some(here)
    }

    /// The first `n` steps, as text.
    fn prefix(&self, n: usize) -> String {
        let mut s = String::new();
        for step in &self.steps[..n] {
            match step {
                Step::Key(k) if s.is_empty() => s.push_str(k),
                Step::Key(k) => {
                    s.push('.');
                    s.push_str(k)
                }
                Step::Index(i) => s.push_str(&format!("[{i}]")),
            }
        }
        s
    }
}

/// A place in a TOML tree while a path is followed.
enum TreeRef<'a> {
    Table(&'a mut toml::Table),
    Value(&'a mut Value),
}

impl<'a> TreeRef<'a> {
    fn table(self) -> Option<&'a mut toml::Table> {
        match self {
            TreeRef::Table(t) => Some(t),
            TreeRef::Value(Value::Table(t)) => Some(t),
            TreeRef::Value(_) => None,
        }
    }

    fn array(self) -> Option<&'a mut Vec<Value>> {
        match self {
            TreeRef::Value(Value::Array(a)) => Some(a),
            _ => None,
        }
    }

    /// The child at `step`; a missing key becomes an empty table if a key
    /// follows (an array cannot be created: its length is not known).
    fn child(self, step: &Step, next_is_key: bool) -> Result<TreeRef<'a>, &'static str> {
        match step {
            Step::Key(k) => {
                let t = self.table().ok_or("not a table")?;
                if !t.contains_key(k) && next_is_key {
                    t.insert(k.clone(), Value::Table(toml::Table::new()));
                }
                t.get_mut(k).map(TreeRef::Value).ok_or("no such array")
            }
            Step::Index(i) => {
                let a = self.array().ok_or("not an array")?;
                let n = a.len();
                a.get_mut(*i).map(TreeRef::Value).ok_or(if n == 0 {
                    "the array is empty"
                } else {
                    "index past the array's end"
                })
            }
        }
    }

    fn leaf(self, step: &Step) -> Result<&'a mut Value, &'static str> {
        match step {
            Step::Key(k) => Ok(self
                .table()
                .ok_or("the last step's parent is not a table")?
                .entry(k.clone())
                .or_insert(Value::Table(toml::Table::new()))),
            Step::Index(i) => self
                .array()
                .ok_or("the last step's parent is not an array")?
                .get_mut(*i)
                .ok_or("index past the array's end"),
        }
    }
}

/// `value` in the kind of number it replaces: `robots.count=3:12:10`
/// gives integers where the file has an integer, `fpf.kv=2` a float where
/// it has a float. Anything else is left as it is.
pub fn coerce(existing: Option<&Value>, value: Value) -> Value {
    match (existing, value) {
        (Some(Value::Float(_)), Value::Integer(i)) => Value::Float(i as f64),
        (Some(Value::Integer(_)), Value::Float(f)) if f.fract() == 0.0 && f.abs() < 9.0e15 => {
            Value::Integer(f as i64)
        }
        (_, v) => v,
    }
}

/// One `--vary` item as a TOML value: an integer, a float, `true`/`false`,
/// else a string (`dynamics.safety=on,off`).
pub fn parse_item(s: &str) -> Value {
    let s = s.trim();
    if let Ok(i) = s.parse::<i64>() {
        Value::Integer(i)
    } else if let Ok(f) = s.parse::<f64>() {
        Value::Float(f)
    } else if let Ok(b) = s.parse::<bool>() {
        Value::Boolean(b)
    } else {
        Value::String(s.to_owned())
    }
}

/// A TOML value as JSON (for the rows).
fn to_json(v: &Value) -> serde_json::Value {
    match v {
        Value::Integer(i) => (*i).into(),
        Value::Float(f) => {
            serde_json::Number::from_f64(*f).map_or(serde_json::Value::Null, Into::into)
        }
        Value::Boolean(b) => (*b).into(),
        Value::String(s) => s.clone().into(),
        other => other.to_string().into(),
    }
}

/// One varied path and its values.
#[derive(Debug, Clone)]
pub struct Axis {
    /// The path.
    pub path: TreePath,
    /// Its values, in order.
    pub values: Vec<Value>,
}

/// The largest number of runs one sweep may hold.
pub const MAX_RUNS: usize = 1_000_000;

/// The runs of a sweep: the base tree, the axes and the seeds per cell.
/// Run `r` is cell `r / seeds`, seed index `r % seeds`; cells count with
/// the first axis slowest.
#[derive(Debug, Clone)]
pub struct SweepPlan {
    base: toml::Table,
    axes: Vec<Axis>,
    seeds: u64,
    random: bool,
}

/// What one run is: its cell, its values, its seed index.
#[derive(Debug, Clone, PartialEq)]
pub struct RunId {
    /// The run's index.
    pub run: usize,
    /// The cell's index.
    pub cell: usize,
    /// Index into each axis's values.
    pub picks: Vec<usize>,
    /// `0..seeds`.
    pub seed_index: u64,
}

impl SweepPlan {
    /// A plan over `base_text` (a scenario file's text); refuses a path the
    /// schema does not know, and `seeds > 1` without random starts.
    pub fn new(base_text: &str, axes: Vec<Axis>, seeds: u64) -> Result<SweepPlan, SweepError> {
        let base: toml::Table =
            toml::from_str(base_text).map_err(|e| SweepError::Base(e.to_string()))?;
        Scenario::from_toml(base_text).map_err(|e| SweepError::Base(e.to_string()))?;
        if seeds == 0 {
            return Err(SweepError::Size("--seeds must be at least 1".into()));
        }
        let mut runs = seeds as u128;
        for (k, a) in axes.iter().enumerate() {
            if a.values.is_empty() {
                return Err(SweepError::Size(format!(
                    "--vary {}: no values",
                    a.path.as_str()
                )));
            }
            if axes[..k].iter().any(|b| b.path == a.path) {
                return Err(SweepError::Size(format!(
                    "--vary {} is given twice; give one list of values",
                    a.path.as_str()
                )));
            }
            runs *= a.values.len() as u128;
        }
        if runs > MAX_RUNS as u128 {
            return Err(SweepError::Size(format!(
                "the sweep has {runs} runs, more than {MAX_RUNS}; vary fewer values"
            )));
        }
        let random = base.get("robots").and_then(|r| r.get("random")).is_some();
        if seeds > 1 && !random {
            return Err(SweepError::SeedsWithoutRandom { seeds });
        }
        let axes = axes
            .into_iter()
            .map(|a| {
                let old = a.path.get(&base);
                let values = a.values.into_iter().map(|v| coerce(old, v)).collect();
                Axis { values, ..a }
            })
            .collect();
        let plan = SweepPlan {
            base,
            axes,
            seeds,
            random,
        };
        plan.probe_paths()?;
        Ok(plan)
    }

    /// Refuses a path the schema does not know (a typo would otherwise make
    /// every cell invalid): each axis's first value alone on the base.
    fn probe_paths(&self) -> Result<(), SweepError> {
        for a in &self.axes {
            let mut tree = self.base.clone();
            a.path.set(&mut tree, a.values[0].clone())?;
            let text = toml::to_string(&tree).map_err(|e| SweepError::Base(e.to_string()))?;
            if let Err(e) = Scenario::from_toml(&text) {
                let message = e.to_string();
                if let Some(line) = message.lines().find(|l| l.contains("unknown field")) {
                    return Err(SweepError::UnknownField {
                        path: a.path.as_str().to_owned(),
                        message: line.trim_start_matches([' ', '|', '^']).to_owned(),
                    });
                }
            }
        }
        Ok(())
    }

    /// The axes.
    pub fn axes(&self) -> &[Axis] {
        &self.axes
    }

    /// Runs per cell.
    pub fn seeds(&self) -> u64 {
        self.seeds
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.axes.iter().map(|a| a.values.len()).product()
    }

    /// Number of runs.
    pub fn runs(&self) -> usize {
        self.cells() * self.seeds as usize
    }

    /// Which cell, values and seed run `run` is.
    pub fn run_id(&self, run: usize) -> RunId {
        let cell = run / self.seeds as usize;
        let mut rest = cell;
        let mut picks = vec![0; self.axes.len()];
        for (k, a) in self.axes.iter().enumerate().rev() {
            picks[k] = rest % a.values.len();
            rest /= a.values.len();
        }
        RunId {
            run,
            cell,
            picks,
            seed_index: (run % self.seeds as usize) as u64,
        }
    }

    /// The varied values of a run, by path, as JSON.
    pub fn values_json(&self, id: &RunId) -> Vec<(String, serde_json::Value)> {
        self.axes
            .iter()
            .zip(&id.picks)
            .map(|(a, &p)| (a.path.as_str().to_owned(), to_json(&a.values[p])))
            .collect()
    }

    /// The scenario text of a run and its seed (`None` without random
    /// starts), or why the values cannot be set.
    pub fn scenario_text(&self, id: &RunId) -> Result<(String, Option<u64>), String> {
        let mut tree = self.base.clone();
        for (a, &p) in self.axes.iter().zip(&id.picks) {
            a.path
                .set(&mut tree, a.values[p].clone())
                .map_err(|e| e.to_string())?;
        }
        let seed = if self.random {
            let path = TreePath::parse("robots.random.seed").map_err(|e| e.to_string())?;
            let base = match tree
                .get("robots")
                .and_then(|r| r.get("random"))
                .and_then(|r| r.get("seed"))
            {
                Some(Value::Integer(s)) if *s >= 0 => *s as u64,
                Some(other) => {
                    return Err(format!(
                        "robots.random.seed: must be a whole number >= 0, got {other}"
                    ))
                }
                None => 0,
            };
            let seed = base.wrapping_add(id.seed_index);
            let v = i64::try_from(seed).map_err(|_| {
                format!(
                    "robots.random.seed: {base} + {} is beyond TOML's integers",
                    id.seed_index
                )
            })?;
            path.set(&mut tree, Value::Integer(v))
                .map_err(|e| e.to_string())?;
            Some(seed)
        } else {
            None
        };
        let text = toml::to_string(&tree).map_err(|e| e.to_string())?;
        Ok((text, seed))
    }

    /// Runs run `run` to its end in memory (`None` if `stop` ended it
    /// first).
    pub fn run(&self, run: usize, stop: &(dyn Fn() -> bool + Sync)) -> Option<Row> {
        self.run_with(run, &|s| run_in_memory(s, &mut |_| !stop()).ok())
    }

    /// [`SweepPlan::run`] with `simulate` running the valid scenario (to
    /// write its files as well, say); `None` from it leaves the run out.
    pub fn run_with(
        &self,
        run: usize,
        simulate: &dyn Fn(&Scenario) -> Option<Metrics>,
    ) -> Option<Row> {
        let id = self.run_id(run);
        let mut row = Row::new(&id, self.values_json(&id));
        let (text, seed) = match self.scenario_text(&id) {
            Ok(x) => x,
            Err(e) => return Some(row.invalid(e)),
        };
        row.seed = seed;
        let scenario = match Scenario::from_toml(&text) {
            Ok(s) => s,
            Err(e) => return Some(row.invalid(parse_message(&e.to_string()))),
        };
        row.scenario_hash = Some(scenario.hash().iter().map(|b| format!("{b:02x}")).collect());
        let (model, init) = match scenario.compile() {
            Ok(x) => x,
            Err(issues) => return Some(row.invalid(issues_text(&issues))),
        };
        row.warnings = crate::feasibility::warnings(&scenario, &model, init.route.as_ref());
        let m = simulate(&scenario)?;
        (m.stop_reason != StopReason::Interrupted.as_str()).then(|| row.finished(&m))
    }
}

/// A parser's message on one line, without its line numbers (they count
/// lines of the generated text, not of the user's file): the reason and
/// the offending line, e.g. ``malformed: unknown variant `maybe`,
/// expected `on` or `off` (at `safety = "maybe"`)``.
fn parse_message(message: &str) -> String {
    let lines: Vec<&str> = message.lines().map(str::trim).collect();
    let reason = lines
        .iter()
        .rev()
        .map(|l| l.trim_start_matches(['|', '^', ' ']))
        .find(|l| !l.is_empty())
        .unwrap_or("");
    let source = lines
        .iter()
        .filter_map(|l| l.split_once(" | ").map(|(_, src)| src.trim()))
        .find(|src| !src.is_empty() && !src.starts_with('^'));
    match source {
        Some(src) => format!("malformed: {reason} (at `{src}`)"),
        None => format!("malformed: {reason}"),
    }
}

/// The issues on one line.
fn issues_text(issues: &Issues) -> String {
    issues
        .0
        .iter()
        .map(|i| i.to_string())
        .collect::<Vec<_>>()
        .join("; ")
}

/// How a run ended, for success maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The virtual agent ended at the goal and no robot ever collided.
    Reached,
    /// A robot came closer than `2 radius` to another or `radius` to an
    /// obstacle at some tick (whatever else happened).
    Collision,
    /// The run stalled ([`StopReason::Stalled`]).
    Stalled,
    /// The tick budget ran out with the agent away from the goal.
    MaxTicks,
    /// The cell's scenario did not parse or validate.
    Invalid,
    /// The simulator panicked on this run (a bug; the message says where).
    Panicked,
}

impl Verdict {
    /// A finished run's verdict: collision first, then reached, stalled,
    /// max_ticks.
    pub fn of(m: &Metrics) -> Verdict {
        if m.collisions.robot_robot + m.collisions.robot_obstacle > 0 {
            Verdict::Collision
        } else if m.reached_goal {
            Verdict::Reached
        } else if m.stop_reason == StopReason::Stalled.as_str() {
            Verdict::Stalled
        } else {
            Verdict::MaxTicks
        }
    }

    /// The name in the rows.
    pub fn as_str(&self) -> &'static str {
        match self {
            Verdict::Reached => "reached",
            Verdict::Collision => "collision",
            Verdict::Stalled => "stalled",
            Verdict::MaxTicks => "max_ticks",
            Verdict::Invalid => "invalid",
            Verdict::Panicked => "panicked",
        }
    }
}

/// One run of a sweep: a row of `sweep.csv` and `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The run's index in the sweep.
    pub run: usize,
    /// The cell's index.
    pub cell: usize,
    /// The varied values, in `--vary` order: `[path, value]`.
    pub values: Vec<(String, serde_json::Value)>,
    /// `robots.random.seed` of the run (`null` with explicit starts).
    pub seed: Option<u64>,
    /// How it ended.
    pub verdict: Verdict,
    /// Why it is invalid or panicked.
    pub message: Option<String>,
    /// Warnings of its scenario (`coordinator validate` prints the same).
    pub warnings: Vec<String>,
    /// Steps taken.
    pub ticks: Option<u64>,
    /// Simulated time until the agent first came within tolerance (s).
    pub time_to_goal_s: Option<f64>,
    /// Robot pairs that collided.
    pub collisions_robot_robot: Option<usize>,
    /// Robots that hit an obstacle.
    pub collisions_robot_obstacle: Option<usize>,
    /// Closest centre distance of two robots over the run (m).
    pub min_robot_distance: Option<f64>,
    /// Closest robot clearance to an obstacle over the run (m).
    pub min_obstacle_clearance: Option<f64>,
    /// Side-length CV of the final polygon.
    pub final_side_cv: Option<f64>,
    /// The trace digest (as `coordinator simulate` reports it).
    pub trace_digest: Option<String>,
    /// The hash of the run's scenario (as `coordinator validate` reports it).
    pub scenario_hash: Option<String>,
    /// Wall time of the run (s).
    pub wall_time_s: f64,
}

impl Row {
    fn new(id: &RunId, values: Vec<(String, serde_json::Value)>) -> Row {
        Row {
            run: id.run,
            cell: id.cell,
            values,
            seed: None,
            verdict: Verdict::Invalid,
            message: None,
            warnings: Vec::new(),
            ticks: None,
            time_to_goal_s: None,
            collisions_robot_robot: None,
            collisions_robot_obstacle: None,
            min_robot_distance: None,
            min_obstacle_clearance: None,
            final_side_cv: None,
            trace_digest: None,
            scenario_hash: None,
            wall_time_s: 0.0,
        }
    }

    fn invalid(mut self, message: String) -> Row {
        self.verdict = Verdict::Invalid;
        self.message = Some(message);
        self
    }

    fn finished(mut self, m: &Metrics) -> Row {
        self.verdict = Verdict::of(m);
        self.ticks = Some(m.ticks);
        self.time_to_goal_s = m.time_to_goal_s;
        self.collisions_robot_robot = Some(m.collisions.robot_robot);
        self.collisions_robot_obstacle = Some(m.collisions.robot_obstacle);
        self.min_robot_distance = m.min_robot_distance;
        self.min_obstacle_clearance = m.min_obstacle_clearance;
        self.final_side_cv = Some(m.formation.final_side_cv);
        self.trace_digest = Some(m.trace_digest.clone());
        self.wall_time_s = m.wall_time_s;
        if let Some(st) = &m.stall {
            self.message = Some(st.reason.clone());
        }
        self
    }

    /// The row of a run whose simulation panicked.
    pub fn panicked(plan: &SweepPlan, run: usize, message: String) -> Row {
        let id = plan.run_id(run);
        let mut row = Row::new(&id, plan.values_json(&id));
        row.verdict = Verdict::Panicked;
        row.message = Some(message);
        row
    }
}

/// Why an in-memory run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The scenario is invalid.
    #[error("invalid scenario: {0}")]
    Invalid(Issues),
}

/// Runs a valid scenario to its end in memory: the loop of
/// [`crate::sim::simulate`] without faults and with a recorder that writes
/// no files (the digest is the same). `keep_going` is asked every tick.
pub fn run_in_memory(
    scenario: &Scenario,
    keep_going: &mut dyn FnMut(u64) -> bool,
) -> Result<Metrics, RunError> {
    let mut sim = Simulation::new(scenario).map_err(RunError::Invalid)?;
    let plan = crate::faults::FaultPlan::default();
    let mut rec = crate::metrics::Recorder::new(scenario, &sim.model, None, None);
    let start = Instant::now();
    let mut stall = None;
    let reason = loop {
        let plain = sim.snapshot();
        let shaped = sim.planner.shaped(&plain);
        rec.record(&sim.model, sim.tick, &shaped);
        if let Some(r) = stop_reason(&sim.model, scenario, &plan, sim.tick, &shaped) {
            break r;
        }
        if let Some(s) = sim.observe(scenario.stop.goal_tolerance) {
            stall = Some(s);
            break StopReason::Stalled;
        }
        if !keep_going(sim.tick) {
            break StopReason::Interrupted;
        }
        let tick = sim.tick;
        sim.step();
        rec.note_steps(tick, &sim.flags);
    };
    let wall = start.elapsed().as_secs_f64();
    // Without files a recorder has no write to fail.
    let mut m = rec
        .finish(reason.as_str(), wall)
        .unwrap_or_else(|_| Metrics::default());
    m.route = sim.planner.metrics();
    m.shape = Some(sim.planner.shape_metrics().clone());
    m.stall = stall;
    Ok(m)
}

/// Runs `todo` on `jobs` threads, each taking the next index as it
/// finishes one; `on_row` sees every row on the calling thread as it
/// comes. A run that panics becomes `on_panic(run, message)`; one that
/// `task` gives up on (`None`: interrupted) is left out. No run starts
/// once `stop` is true.
pub fn run_parallel(
    todo: &[usize],
    jobs: usize,
    stop: &(dyn Fn() -> bool + Sync),
    task: &(dyn Fn(usize) -> Option<Row> + Sync),
    on_panic: &(dyn Fn(usize, String) -> Row + Sync),
    on_row: &mut dyn FnMut(Row),
) {
    let next = AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel::<Row>();
    std::thread::scope(|s| {
        for _ in 0..jobs.clamp(1, todo.len().max(1)) {
            let tx = tx.clone();
            let next = &next;
            s.spawn(move || loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                if k >= todo.len() || stop() {
                    break;
                }
                let run = todo[k];
                let row = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| task(run)))
                {
                    Ok(row) => row,
                    Err(p) => Some(on_panic(run, panic_message(p.as_ref()))),
                };
                if let Some(row) = row {
                    if tx.send(row).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for row in rx {
            on_row(row);
        }
    });
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    let text = p
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic payload".into());
    format!("the simulator panicked: {text}")
}
