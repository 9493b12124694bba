//! `run.mcap`: a run as an MCAP log for Foxglove and Rerun.
//!
//! Every channel is protobuf-encoded: Foxglove's well-known schemas
//! (`foxglove.PoseInFrame`, `foxglove.PointCloud`, `foxglove.SceneUpdate`,
//! `foxglove.Log`) and `formation.TickMetrics` for the per-tick metrics,
//! each schema a compiled FileDescriptorSet (`plots/proto/`). Foxglove
//! decodes any protobuf channel from its schema; Rerun turns the Foxglove
//! protobuf schemas into its own archetypes (poses, points, text logs) and
//! decodes other protobuf messages by reflection. (Rerun does not decode
//! JSON channels: it keeps them as raw bytes.)

use crate::proto::{self, color, pose, timestamp, vector3, Msg};
use crate::run::Run;
use crate::PlotError;
use formation::obstacle::Obstacle;
use formation::output::AtomicFile;
use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The frame every pose, point and scene entity is in.
pub const FRAME: &str = "world";

/// Spacing (m) of the points that trace obstacle outlines on
/// `/points/obstacles`.
const OUTLINE_STEP: f64 = 0.02;

/// Nanoseconds of simulated time at `tick`.
pub(crate) fn log_time(tick: u64, dt: f64) -> u64 {
    let ns = (tick as f64 * dt * 1e9).round();
    if ns.is_finite() && ns > 0.0 {
        ns as u64
    } else {
        0
    }
}

fn heading(vx: f64, vy: f64) -> f64 {
    if vx == 0.0 && vy == 0.0 {
        0.0
    } else {
        vy.atan2(vx)
    }
}

/// `foxglove.PoseInFrame`, heading from the velocity.
fn pose_msg(ns: u64, x: f64, y: f64, vx: f64, vy: f64) -> Vec<u8> {
    Msg::new()
        .msg(1, &timestamp(ns))
        .string(2, FRAME)
        .msg(3, &pose(x, y, heading(vx, vy)))
        .into_bytes()
}

/// `foxglove.PackedElementField.NumericType.FLOAT64`.
const FLOAT64: u64 = 8;

/// `foxglove.PointCloud` of `points` (x, y, z as float64, z = 0).
fn cloud_msg(ns: u64, points: &[[f64; 2]]) -> Vec<u8> {
    let mut m = Msg::new()
        .msg(1, &timestamp(ns))
        .string(2, FRAME)
        .msg(3, &pose(0.0, 0.0, 0.0))
        .fixed32(4, 24);
    for (k, name) in ["x", "y", "z"].into_iter().enumerate() {
        let field = Msg::new()
            .string(1, name)
            .fixed32(2, 8 * k as u32)
            .uint(3, FLOAT64);
        m = m.msg(5, &field);
    }
    let mut data = Vec::with_capacity(24 * points.len());
    for p in points {
        for v in [p[0], p[1], 0.0] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    m.bytes(6, &data).into_bytes()
}

/// Points every [`OUTLINE_STEP`] along the segment `a`-`b` (without `b`).
fn sample(a: &[f64; 2], b: &[f64; 2], out: &mut Vec<[f64; 2]>) {
    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let n = (len / OUTLINE_STEP).ceil().clamp(1.0, 1e6) as usize;
    for i in 0..n {
        let s = i as f64 / n as f64;
        out.push([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]);
    }
}

/// The outlines of `obstacles` as points.
fn outline_points(obstacles: &[Obstacle]) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    for o in obstacles.iter().flat_map(Obstacle::primitives) {
        match &o {
            // Not among the primitives: sampled as its two polygons.
            Obstacle::Passage { .. } => {}
            Obstacle::Polygon { vertices } => {
                for (k, a) in vertices.iter().enumerate() {
                    sample(a, &vertices[(k + 1) % vertices.len()], &mut out);
                }
            }
            Obstacle::Segment { a, b } => {
                sample(a, b, &mut out);
                out.push(*b);
            }
            Obstacle::Point { at } => out.push(*at),
        }
    }
    out
}

/// `foxglove.SceneUpdate`: line loops (polygons), lines (segments) and
/// spheres (points), grey.
fn obstacles_msg(obstacles: &[Obstacle], ns: u64) -> Vec<u8> {
    let grey = color(0.45, 0.45, 0.45, 1.0);
    let identity = pose(0.0, 0.0, 0.0);
    let pt = |p: &[f64; 2]| vector3(p[0], p[1], 0.0);
    let mut update = Msg::new();
    for (k, o) in obstacles.iter().enumerate() {
        let mut entity = Msg::new()
            .msg(1, &timestamp(ns))
            .string(2, FRAME)
            .string(3, &format!("obstacle/{k}"))
            .msg(4, &timestamp(0))
            .uint(5, 0);
        let line_loop = |vertices: &[[f64; 2]]| {
            // LinePrimitive: type LINE_LOOP = 1.
            let mut line = Msg::new()
                .uint(1, 1)
                .msg(2, &identity)
                .double(3, 0.03)
                .uint(4, 0);
            for v in vertices {
                line = line.msg(5, &pt(v));
            }
            line.msg(6, &grey)
        };
        match o {
            Obstacle::Polygon { vertices } => entity = entity.msg(11, &line_loop(vertices)),
            Obstacle::Passage { .. } => {
                for block in o.blocks().unwrap_or_default() {
                    entity = entity.msg(11, &line_loop(&block));
                }
            }
            Obstacle::Segment { a, b } => {
                // LINE_STRIP = 0.
                let line = Msg::new()
                    .uint(1, 0)
                    .msg(2, &identity)
                    .double(3, 0.05)
                    .uint(4, 0)
                    .msg(5, &pt(a))
                    .msg(5, &pt(b))
                    .msg(6, &grey);
                entity = entity.msg(11, &line);
            }
            Obstacle::Point { at } => {
                let sphere = Msg::new()
                    .msg(1, &pose(at[0], at[1], 0.0))
                    .msg(2, &vector3(0.1, 0.1, 0.1))
                    .msg(3, &grey);
                entity = entity.msg(9, &sphere);
            }
        }
        update = update.msg(2, &entity);
    }
    update.into_bytes()
}

/// `foxglove.Log.Level.WARNING`.
const WARNING: u64 = 3;
/// `foxglove.Log.Level.ERROR`.
const ERROR: u64 = 4;

/// The id of the route's entity on `/route` (stable: each message replaces it).
pub(crate) const ROUTE_ENTITY: &str = "route";

/// `foxglove.SceneUpdate` with the route entity: a teal line strip
/// through `waypoints` (z = 0) and a small sphere at each gate.
fn route_msg(ns: u64, waypoints: &[[f64; 2]], gates: &[[f64; 2]]) -> Vec<u8> {
    let teal = color(0.0, 0.5, 0.5, 1.0);
    let mut line = Msg::new()
        .uint(1, 0) // LINE_STRIP
        .msg(2, &pose(0.0, 0.0, 0.0))
        .double(3, 0.03)
        .uint(4, 0);
    for w in waypoints {
        line = line.msg(5, &vector3(w[0], w[1], 0.0));
    }
    let line = line.msg(6, &teal);
    let mut entity = Msg::new()
        .msg(1, &timestamp(ns))
        .string(2, FRAME)
        .string(3, ROUTE_ENTITY)
        .msg(4, &timestamp(0))
        .uint(5, 0);
    for g in gates {
        let sphere = Msg::new()
            .msg(1, &pose(g[0], g[1], 0.0))
            .msg(2, &vector3(0.08, 0.08, 0.08))
            .msg(3, &teal);
        entity = entity.msg(9, &sphere);
    }
    if waypoints.len() >= 2 {
        entity = entity.msg(11, &line);
    }
    Msg::new().msg(2, &entity).into_bytes()
}

/// `foxglove.Log` at level `level`.
fn log_msg(ns: u64, level: u64, message: &str, name: &str, file: &str) -> Vec<u8> {
    Msg::new()
        .msg(1, &timestamp(ns))
        .uint(2, level)
        .string(3, message)
        .string(4, name)
        .string(5, file)
        .fixed32(6, 0)
        .into_bytes()
}

/// `formation.TickMetrics`; a non-finite metric is left out (absent).
fn metrics_msg(ns: u64, row: &crate::run::TickRow) -> Vec<u8> {
    let mut m = Msg::new()
        .msg(1, &timestamp(ns))
        .uint(2, row.tick)
        .double(3, row.t)
        .uint(4, row.members);
    for (field, v) in [
        (5, row.min_robot_distance),
        (6, row.min_obstacle_clearance),
        (7, row.deviation),
    ] {
        if v.is_finite() {
            m = m.double(field, v);
        }
    }
    m.into_bytes()
}

struct Log {
    w: Writer<BufWriter<AtomicFile>>,
    seq: BTreeMap<u16, u32>,
    path: PathBuf,
}

impl Log {
    fn err(&self) -> impl Fn(mcap::McapError) -> PlotError + '_ {
        |source| PlotError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn schema(&mut self, name: &str, descriptor_set: &[u8]) -> Result<u16, PlotError> {
        let r = self.w.add_schema(name, "protobuf", descriptor_set);
        r.map_err(self.err())
    }

    fn channel(&mut self, schema: u16, topic: &str) -> Result<u16, PlotError> {
        let r = self
            .w
            .add_channel(schema, topic, "protobuf", &BTreeMap::new());
        r.map_err(self.err())
    }

    fn write(&mut self, channel: u16, ns: u64, data: &[u8]) -> Result<(), PlotError> {
        let seq = self.seq.entry(channel).or_insert(0);
        *seq += 1;
        let header = MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: ns,
            publish_time: ns,
        };
        let r = self.w.write_to_known_channel(&header, data);
        r.map_err(self.err())
    }
}

/// Writes `out_dir/run.mcap` from the run in `out_dir` and returns its path.
///
/// Topics (all protobuf; `log_time` = `publish_time` = the message's
/// `timestamp` = tick · dt in nanoseconds; frame `world`):
///
/// - `/robot/<id>/pose` (`foxglove.PoseInFrame`, heading from the
///   velocity): every tick the robot is in the trace;
/// - `/virtual_agent/pose` (`foxglove.PoseInFrame`): every tick;
/// - `/points/robots` (`foxglove.PointCloud`, the robots in the trace at
///   that tick, ordered by id) and `/points/virtual_agent` (one point):
///   every tick;
/// - `/obstacles` (`foxglove.SceneUpdate`, line loops, lines and spheres)
///   and `/points/obstacles` (`foxglove.PointCloud`, the outlines every
///   2 cm): once, at the first tick;
/// - `/metrics` (`formation.TickMetrics`, `plots/proto/TickMetrics.proto`):
///   every row of `ticks.csv`;
/// - `/route` (`foxglove.SceneUpdate`, only when `metrics.json` has a
///   `route`): the virtual agent's planned route as a line strip (and
///   spheres at its gates) in the entity `route`, at log time 0, and again
///   at each replan's tick with the route then in force (the same entity
///   id, so each message replaces the previous route);
/// - `/events` (`foxglove.Log`): robots that vanish from the trace, the
///   failures a multi-process run reports in `metrics.json` and a stall
///   (level ERROR), and each replan (level WARNING: "replanned at tick N:
///   reason").
///
/// A metadata record `run` holds the scenario name, robot count, `dt` and
/// the text of `metrics.json`. Chunks are zstd-compressed.
pub fn write_mcap(out_dir: &Path) -> Result<PathBuf, PlotError> {
    let run = Run::load(out_dir)?;
    let path = out_dir.join("run.mcap");
    let mut log = Log::create(&path)?;
    let ch = Channels::open(&mut log, &run)?;
    let mut routes = Timed::new(ch.route, route_messages(&mut log, &run, ch.route)?);
    let mut events = Timed::new(Some(ch.events), event_messages(&run));
    let dt = run.dt;
    let first_ns = log_time(run.ticks[0], dt);
    let obstacles = &run.model.obstacles;
    log.write(ch.obstacles, first_ns, &obstacles_msg(obstacles, first_ns))?;
    log.write(
        ch.obstacle_pts,
        first_ns,
        &cloud_msg(first_ns, &outline_points(obstacles)),
    )?;
    let mut rows = run.rows.iter().peekable();
    let mut present: Vec<[f64; 2]> = Vec::with_capacity(run.slots());
    for (k, &tick) in run.ticks.iter().enumerate() {
        write_poses(&mut log, &ch, &run, k, &mut present)?;
        while let Some(row) = rows.next_if(|row| row.tick <= tick) {
            let rns = log_time(row.tick, dt);
            log.write(ch.metrics, rns, &metrics_msg(rns, row))?;
        }
        events.write_until(&mut log, Some(tick), dt)?;
        routes.write_until(&mut log, Some(tick), dt)?;
    }
    // Rows and events after the last traced tick.
    for row in rows {
        let rns = log_time(row.tick, dt);
        log.write(ch.metrics, rns, &metrics_msg(rns, row))?;
    }
    events.write_until(&mut log, None, dt)?;
    routes.write_until(&mut log, None, dt)?;
    log.finish(&run)?;
    tracing::info!(path = %path.display(), "MCAP log written");
    Ok(path)
}

impl Log {
    /// A log writing to a fresh temporary file that [`Log::finish`]
    /// renames over `path`: a symlink planted there is replaced, never
    /// followed (`formation::output`).
    fn create(path: &Path) -> Result<Log, PlotError> {
        let file = AtomicFile::create(path).map_err(|source| PlotError::Write {
            path: path.to_owned(),
            source,
        })?;
        let opts = WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("");
        let w = opts
            .create(BufWriter::new(file))
            .map_err(|source| PlotError::Mcap {
                path: path.to_owned(),
                source,
            })?;
        Ok(Log {
            w,
            seq: BTreeMap::new(),
            path: path.to_owned(),
        })
    }

    /// The metadata record `run`, the summary, and the file renamed into
    /// place.
    fn finish(mut self, run: &Run) -> Result<(), PlotError> {
        let mut meta = BTreeMap::new();
        meta.insert("scenario".to_owned(), run.scenario.name.clone());
        meta.insert("robots".to_owned(), run.slots().to_string());
        meta.insert("dt".to_owned(), run.dt.to_string());
        meta.insert("metrics.json".to_owned(), run.metrics.to_string());
        let r = self.w.write_metadata(&Metadata {
            name: "run".to_owned(),
            metadata: meta,
        });
        r.map_err(self.err())?;
        let r = self.w.finish();
        r.map_err(self.err())?;
        let path = self.path;
        let write = |source| PlotError::Write {
            path: path.clone(),
            source,
        };
        let file = self
            .w
            .into_inner()
            .into_inner()
            .map_err(|e| write(e.into_error()))?;
        file.commit().map_err(write)?;
        Ok(())
    }
}

/// The log's channels (their ids follow the order they are opened in).
struct Channels {
    va: u16,
    robots: Vec<u16>,
    robots_pts: u16,
    va_pts: u16,
    obstacles: u16,
    obstacle_pts: u16,
    metrics: u16,
    events: u16,
    /// Only when the run has a route.
    route: Option<u16>,
}

impl Channels {
    fn open(log: &mut Log, run: &Run) -> Result<Channels, PlotError> {
        let pose_s = log.schema("foxglove.PoseInFrame", proto::POSE_IN_FRAME)?;
        let cloud_s = log.schema("foxglove.PointCloud", proto::POINT_CLOUD)?;
        let scene_s = log.schema("foxglove.SceneUpdate", proto::SCENE_UPDATE)?;
        let log_s = log.schema("foxglove.Log", proto::LOG)?;
        let metrics_s = log.schema("formation.TickMetrics", proto::TICK_METRICS)?;
        let va = log.channel(pose_s, "/virtual_agent/pose")?;
        let robots = (0..run.slots())
            .map(|r| log.channel(pose_s, &format!("/robot/{r}/pose")))
            .collect::<Result<_, _>>()?;
        Ok(Channels {
            va,
            robots,
            robots_pts: log.channel(cloud_s, "/points/robots")?,
            va_pts: log.channel(cloud_s, "/points/virtual_agent")?,
            obstacles: log.channel(scene_s, "/obstacles")?,
            obstacle_pts: log.channel(cloud_s, "/points/obstacles")?,
            metrics: log.channel(metrics_s, "/metrics")?,
            events: log.channel(log_s, "/events")?,
            route: match run.route {
                Some(_) => Some(log.channel(scene_s, "/route")?),
                None => None,
            },
        })
    }
}

/// Messages by tick, in time order, written as the ticks pass them.
struct Timed {
    channel: Option<u16>,
    msgs: Vec<(u64, Vec<u8>)>,
    next: usize,
}

impl Timed {
    fn new(channel: Option<u16>, msgs: Vec<(u64, Vec<u8>)>) -> Timed {
        Timed {
            channel,
            msgs,
            next: 0,
        }
    }

    /// Writes the messages up to `tick` (`None`: all that are left).
    fn write_until(&mut self, log: &mut Log, tick: Option<u64>, dt: f64) -> Result<(), PlotError> {
        let Some(ch) = self.channel else {
            return Ok(());
        };
        while let Some((t, msg)) = self.msgs.get(self.next) {
            if tick.is_some_and(|tick| *t > tick) {
                break;
            }
            log.write(ch, log_time(*t, dt), msg)?;
            self.next += 1;
        }
        Ok(())
    }
}

/// Trace row `k`: the virtual agent's and every present robot's pose,
/// and both point clouds.
fn write_poses(
    log: &mut Log,
    ch: &Channels,
    run: &Run,
    k: usize,
    present: &mut Vec<[f64; 2]>,
) -> Result<(), PlotError> {
    let ns = log_time(run.ticks[k], run.dt);
    let va = run.va[k];
    log.write(
        ch.va,
        ns,
        &pose_msg(ns, va.pos.x, va.pos.y, va.vel.x, va.vel.y),
    )?;
    log.write(ch.va_pts, ns, &cloud_msg(ns, &[[va.pos.x, va.pos.y]]))?;
    present.clear();
    for (r, s) in run.robots[k].iter().enumerate() {
        if let Some(s) = s {
            log.write(
                ch.robots[r],
                ns,
                &pose_msg(ns, s.pos.x, s.pos.y, s.vel.x, s.vel.y),
            )?;
            present.push([s.pos.x, s.pos.y]);
        }
    }
    log.write(ch.robots_pts, ns, &cloud_msg(ns, present))
}

/// The route at log time 0 (written now), then the routes in force after
/// each replan (a failed replan keeps the old one), each replacing the
/// entity `route`: returned by tick, to be interleaved with the ticks.
fn route_messages(
    log: &mut Log,
    run: &Run,
    channel: Option<u16>,
) -> Result<Vec<(u64, Vec<u8>)>, PlotError> {
    let (Some(route), Some(ch)) = (&run.route, channel) else {
        return Ok(Vec::new());
    };
    let xy =
        |v: &[nalgebra::Vector2<f64>]| -> Vec<[f64; 2]> { v.iter().map(|w| [w.x, w.y]).collect() };
    let gates = xy(&route.gate_points().collect::<Vec<_>>());
    log.write(ch, 0, &route_msg(0, &xy(&route.waypoints), &gates))?;
    let mut replans: Vec<_> = route.replans.iter().collect();
    replans.sort_by_key(|r| r.tick);
    let mut routes = Vec::new();
    for r in replans {
        let ns = log_time(r.tick, run.dt);
        // Gates belong to the first plan: only with it.
        let active = route.active_at(r.tick);
        let g: &[[f64; 2]] = if active == &route.waypoints[..] {
            &gates
        } else {
            &[]
        };
        routes.push((r.tick, route_msg(ns, &xy(active), g)));
    }
    Ok(routes)
}

/// The `/events` messages by tick, in time order: robots that left the
/// trace, reported failures, replans and a stall.
fn event_messages(run: &Run) -> Vec<(u64, Vec<u8>)> {
    let dt = run.dt;
    let mut events: Vec<(u64, Vec<u8>)> = Vec::new();
    for d in &run.deaths {
        let ns = log_time(d.tick, dt);
        let text = format!(
            "robot {} left the run after tick {} at ({:.3}, {:.3})",
            d.robot, d.tick, d.pos.x, d.pos.y
        );
        let name = format!("robot/{}", d.robot);
        events.push((d.tick, log_msg(ns, ERROR, &text, &name, "trace.csv")));
    }
    for (robot, tick, entry) in run.reported_failures() {
        let ns = log_time(tick, dt);
        let text = format!("failure of robot {robot} detected at tick {tick}: {entry}");
        let name = format!("robot/{robot}");
        events.push((tick, log_msg(ns, ERROR, &text, &name, "metrics.json")));
    }
    if let Some(route) = &run.route {
        for r in &route.replans {
            let ns = log_time(r.tick, dt);
            let text = format!("replanned at tick {}: {}", r.tick, r.reason);
            let msg = log_msg(ns, WARNING, &text, "virtual_agent/route", "metrics.json");
            events.push((r.tick, msg));
        }
    }
    if let Some(stall) = &run.stall {
        let ns = log_time(stall.tick, dt);
        let text = stall_text(stall);
        events.push((
            stall.tick,
            log_msg(ns, ERROR, &text, "stall", "metrics.json"),
        ));
    }
    events.sort_by_key(|e| e.0);
    events
}

/// A stall in words: its tick, its reason and each robot named in it.
fn stall_text(stall: &crate::run::Stall) -> String {
    let robots: Vec<String> = stall
        .robots
        .iter()
        .map(|r| {
            let mut s = format!("{} at ({:.3}, {:.3})", r.robot, r.pos.x, r.pos.y);
            if let Some(lag) = r.lag {
                s += &format!(" lagging {lag:.3} m");
            }
            if let Some(t) = r.stalled_s {
                s += &format!(" for {t:.1} s");
            }
            s
        })
        .collect();
    format!(
        "stalled at tick {}: {}; robots {}",
        stall.tick,
        stall.reason,
        if robots.is_empty() {
            "none recorded".to_owned()
        } else {
            robots.join(", ")
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outlines_are_sampled_densely() {
        let square = Obstacle::Polygon {
            vertices: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
        };
        let pts = outline_points(&[square, Obstacle::Point { at: [5.0, 5.0] }]);
        assert_eq!(pts.len(), 4 * 50 + 1);
        assert_eq!(pts[0], [0.0, 0.0]);
        assert_eq!(pts[50], [1.0, 0.0]);
        assert_eq!(*pts.last().unwrap(), [5.0, 5.0]);
        let seg = Obstacle::Segment {
            a: [0.0, 0.0],
            b: [0.0, 0.1],
        };
        assert_eq!(outline_points(&[seg]).len(), 6);
    }
}
