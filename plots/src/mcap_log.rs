//! `run.mcap`: a run as an MCAP log for Foxglove and Rerun.
//!
//! Every channel is protobuf-encoded: Foxglove's well-known schemas
//! (`foxglove.PoseInFrame`, `foxglove.PointCloud`, `foxglove.SceneUpdate`,
//! `foxglove.Log`) and `formation.TickMetrics` for the per-tick metrics,
//! each schema a compiled FileDescriptorSet. The messages, their encoding
//! and their schemas are the Foxglove SDK's (`crate::messages`); they are
//! written with the `mcap` crate rather than the SDK's `McapWriter`, which
//! stamps its own log times and library metadata, writes to a path or a
//! seekable file of its own, and registers channels in a process-wide
//! context: here every time is tick · dt, the file is an `AtomicFile`
//! renamed into place, and the metadata record `run` is the run's. Foxglove
//! decodes any protobuf channel from its schema; Rerun turns the Foxglove
//! protobuf schemas into its own archetypes (poses, points, text logs) and
//! decodes other protobuf messages by reflection. (Rerun does not decode
//! JSON channels: it keeps them as raw bytes.)

use crate::messages::{
    cloud_msg, encode, log_msg, log_time, obstacles_msg, outline_points, pose_msg, route_msg,
    shape_msg, Level, TickMetrics,
};
use crate::run::Run;
use crate::PlotError;
use formation::output::AtomicFile;
use foxglove::messages::{PointCloud, PoseInFrame, SceneUpdate};
use foxglove::Encode;
use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// `formation.TickMetrics` of a `ticks.csv` row.
fn metrics_msg(ns: u64, row: &crate::run::TickRow) -> Vec<u8> {
    let m = [
        row.min_robot_distance,
        row.min_obstacle_clearance,
        row.deviation,
    ];
    encode(&TickMetrics::new(row.tick, row.t, ns, row.members, m))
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

    /// The schema of the SDK's (or this project's) message type `T`.
    fn schema<T: Encode>(&mut self) -> Result<u16, PlotError> {
        let s = T::get_schema().ok_or_else(|| PlotError::Invalid {
            name: "schema",
            message: "a message type without a schema".to_owned(),
        })?;
        let r = self.w.add_schema(&s.name, &s.encoding, &s.data);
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
/// - `/shape` (`foxglove.SceneUpdate`, entity `shape`): the curve of the
///   shape in force (the members' equilibrium ring scaled by its axes,
///   turned by its heading) round the virtual agent, at the first trace
///   row, every 10th and whenever the shape changes;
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
    log.write(
        ch.obstacles,
        first_ns,
        &encode(&obstacles_msg(obstacles, first_ns)),
    )?;
    let outline = cloud_msg(first_ns, &outline_points(obstacles));
    log.write(ch.obstacle_pts, first_ns, &encode(&outline))?;
    let mut rows = run.rows.iter().peekable();
    let mut present: Vec<[f64; 2]> = Vec::with_capacity(run.slots());
    let mut last_shape = None;
    for (k, &tick) in run.ticks.iter().enumerate() {
        write_poses(&mut log, &ch, &run, k, &mut present)?;
        write_shape(&mut log, &ch, &run, k, &mut last_shape)?;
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
    shape: u16,
}

impl Channels {
    fn open(log: &mut Log, run: &Run) -> Result<Channels, PlotError> {
        let pose_s = log.schema::<PoseInFrame>()?;
        let cloud_s = log.schema::<PointCloud>()?;
        let scene_s = log.schema::<SceneUpdate>()?;
        let log_s = log.schema::<foxglove::messages::Log>()?;
        let metrics_s = log.schema::<TickMetrics>()?;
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
            shape: log.channel(scene_s, "/shape")?,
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
    let pose = pose_msg(ns, va.pos.x, va.pos.y, va.vel.x, va.vel.y);
    log.write(ch.va, ns, &encode(&pose))?;
    let cloud = cloud_msg(ns, &[[va.pos.x, va.pos.y]]);
    log.write(ch.va_pts, ns, &encode(&cloud))?;
    present.clear();
    for (r, s) in run.robots[k].iter().enumerate() {
        if let Some(s) = s {
            let pose = pose_msg(ns, s.pos.x, s.pos.y, s.vel.x, s.vel.y);
            log.write(ch.robots[r], ns, &encode(&pose))?;
            present.push([s.pos.x, s.pos.y]);
        }
    }
    log.write(ch.robots_pts, ns, &encode(&cloud_msg(ns, present)))
}

/// The shape in force round the virtual agent at trace row `k`: at the
/// first row, every [`SHAPE_EVERY`]-th, and whenever it changes (the
/// entity is replaced each time).
fn write_shape(
    log: &mut Log,
    ch: &Channels,
    run: &Run,
    k: usize,
    last: &mut Option<formation::shape::ShapeFrame>,
) -> Result<(), PlotError> {
    let Some(shape) = run.shape_at(k) else {
        return Ok(());
    };
    if !k.is_multiple_of(SHAPE_EVERY) && *last == Some(shape) {
        return Ok(());
    }
    *last = Some(shape);
    let members = run.robots[k].iter().flatten().count().max(1);
    let ring = run.model.equilibrium_radius(members);
    let va = run.va[k].pos;
    let curve: Vec<[f64; 2]> = (0..64)
        .map(|j| {
            let q = va + shape.place(ring, std::f64::consts::TAU * j as f64 / 64.0);
            [q.x, q.y]
        })
        .collect();
    let ns = log_time(run.ticks[k], run.dt);
    log.write(ch.shape, ns, &encode(&shape_msg(ns, &curve)))
}

/// `/shape` follows the moving agent every this many trace rows.
const SHAPE_EVERY: usize = 10;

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
    log.write(ch, 0, &encode(&route_msg(0, &xy(&route.waypoints), &gates)))?;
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
        routes.push((r.tick, encode(&route_msg(ns, &xy(active), g))));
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
        events.push((
            d.tick,
            encode(&log_msg(ns, Level::Error, &text, &name, "trace.csv")),
        ));
    }
    for (robot, tick, entry) in run.reported_failures() {
        let ns = log_time(tick, dt);
        let text = format!("failure of robot {robot} detected at tick {tick}: {entry}");
        let name = format!("robot/{robot}");
        events.push((
            tick,
            encode(&log_msg(ns, Level::Error, &text, &name, "metrics.json")),
        ));
    }
    if let Some(route) = &run.route {
        for r in &route.replans {
            let ns = log_time(r.tick, dt);
            let text = format!("replanned at tick {}: {}", r.tick, r.reason);
            let msg = log_msg(
                ns,
                Level::Warning,
                &text,
                "virtual_agent/route",
                "metrics.json",
            );
            let msg = encode(&msg);
            events.push((r.tick, msg));
        }
    }
    if let Some(stall) = &run.stall {
        let ns = log_time(stall.tick, dt);
        let text = stall_text(stall);
        events.push((
            stall.tick,
            encode(&log_msg(ns, Level::Error, &text, "stall", "metrics.json")),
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
