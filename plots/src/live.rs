//! The live view: a run served over the Foxglove WebSocket protocol
//! (`coordinator simulate|run --live`), through the Foxglove SDK's server.
//!
//! The tick loop calls [`Live::tick`] every tick. Without a subscriber
//! that is one atomic load; with one, it compares the membership with the
//! previous tick's (joins and departures become `/events`) and, about 30
//! times a second of wall clock, copies the states into a frame for the
//! publisher thread. That thread builds the messages and hands them to the
//! SDK, whose WebSocket sink queues them per client without blocking
//! (a full queue drops the oldest message), and the server's own thread
//! sends them. So the run never waits on the network, and what it computes
//! is the same with or without a viewer: only its states are read.
//!
//! The static scene (`/obstacles`, `/points/obstacles`) and the route in
//! force (`/route`) are sent to each client when it subscribes to them, so
//! a viewer that connects late sees them too; a replan sends the new route
//! to every subscriber.
//!
//! Topics, all protobuf, message timestamps tick · dt (log times are the
//! wall clock, as a live source's are): `/points/robots`
//! (`foxglove.PointCloud`, the members by id), `/virtual_agent/pose`
//! (`foxglove.PoseInFrame`), `/points/virtual_agent`, `/metrics`
//! (`formation.TickMetrics`), `/events` (`foxglove.Log`), `/obstacles`,
//! `/route` (`foxglove.SceneUpdate`) and `/points/obstacles`: the names and
//! schemas of `run.mcap`, so one Foxglove layout shows both. The per-robot
//! `/robot/<id>/pose` topics of `run.mcap` are not served: a thousand
//! robots would be a thousand channels to advertise, and the cloud holds
//! the same positions.

use crate::messages::{
    cloud_msg, log_msg, log_time, obstacles_msg, outline_points, pose_msg, route_msg, Level,
    TickMetrics,
};
use formation::agent::Replan;
use formation::dynamics::Snapshot;
use formation::metrics::TickSummary;
use formation::obstacle::Obstacle;
use foxglove::messages::{Log, PointCloud, PoseInFrame, SceneUpdate};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Channel, ChannelBuilder, Context, WebSocketServer, WebSocketServerHandle};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The wall-clock period of frames (about 30 Hz).
pub const FRAME_PERIOD: Duration = Duration::from_micros(33_333);

/// How long [`Live::finish`] keeps the server up for a subscribed viewer
/// to receive the last frame: the SDK's server drops what is still queued
/// when it stops.
pub const LINGER: Duration = Duration::from_millis(500);

/// The topic whose subscription ends [`Live::wait_for_viewer`].
pub const ROBOTS_TOPIC: &str = "/points/robots";

/// Why the live view could not be started or waited for.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The address could not be listened on.
    #[error("--live {addr}: cannot listen there ({source}); is another run or program using it? Pick another port: --live 127.0.0.1:PORT")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The server's error.
        source: foxglove::FoxgloveError,
    },
    /// The server's thread could not be started.
    #[error("--live: cannot start the server's thread: {0}")]
    Thread(std::io::Error),
    /// A signal ended the wait for a viewer.
    #[error("interrupted while waiting for a Foxglove client (--live-wait-client)")]
    Interrupted,
    /// No viewer subscribed in time.
    #[error("--live-wait-client: no Foxglove client subscribed to {ROBOTS_TOPIC} on ws://{addr} within {secs} s; connect one (Foxglove -> Open connection -> ws://{addr}) or drop --live-wait-client")]
    NoViewer {
        /// The address served.
        addr: SocketAddr,
        /// The timeout (s).
        secs: f64,
    },
}

/// What a run shows that does not change every tick.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// The scenario's name (the server's name).
    pub name: String,
    /// The time step (s).
    pub dt: f64,
    /// The obstacles.
    pub obstacles: Vec<Obstacle>,
    /// The first route (none without one).
    pub route: Option<RoutePoints>,
}

/// A route as drawn: its waypoints and its gates' points.
#[derive(Debug, Clone, Default)]
pub struct RoutePoints {
    /// The waypoints, start to goal.
    pub waypoints: Vec<[f64; 2]>,
    /// The gates (narrow passages on a leg).
    pub gates: Vec<[f64; 2]>,
}

/// The channels of the live view.
struct Channels {
    robots: Channel<PointCloud>,
    va_pose: Channel<PoseInFrame>,
    va_points: Channel<PointCloud>,
    metrics: Channel<TickMetrics>,
    events: Channel<Log>,
    obstacles: Channel<SceneUpdate>,
    outline: Channel<PointCloud>,
    route: Channel<SceneUpdate>,
}

impl Channels {
    fn new(ctx: &Arc<Context>) -> Channels {
        fn ch<T: foxglove::Encode>(ctx: &Arc<Context>, topic: &str) -> Channel<T> {
            ChannelBuilder::new(topic).context(ctx).build()
        }
        Channels {
            robots: ch(ctx, ROBOTS_TOPIC),
            va_pose: ch(ctx, "/virtual_agent/pose"),
            va_points: ch(ctx, "/points/virtual_agent"),
            metrics: ch(ctx, "/metrics"),
            events: ch(ctx, "/events"),
            obstacles: ch(ctx, "/obstacles"),
            outline: ch(ctx, "/points/obstacles"),
            route: ch(ctx, "/route"),
        }
    }
}

/// One tick's states, as the publisher thread gets them.
#[derive(Debug, Default)]
struct Frame {
    tick: u64,
    /// The virtual agent: x, y, vx, vy.
    va: [f64; 4],
    /// The members' positions, by id.
    robots: Vec<[f64; 2]>,
    summary: [f64; 3],
    members: u64,
}

/// What waits for the publisher thread.
#[derive(Debug, Default)]
struct Pending {
    frame: Option<Frame>,
    /// A buffer the publisher is done with, for the next frame.
    spare: Vec<[f64; 2]>,
    events: Vec<(u64, Level, String)>,
    route: Option<SceneUpdate>,
    stop: bool,
}

/// What the tick loop, the publisher thread and the server's callbacks share.
struct Shared {
    channels: Channels,
    dt: f64,
    /// Subscriptions (client, channel) in force.
    subscriptions: AtomicUsize,
    /// Whether some client has subscribed to [`ROBOTS_TOPIC`].
    viewer: Mutex<bool>,
    viewer_came: Condvar,
    pending: Mutex<Pending>,
    work: Condvar,
    /// The static scene and the route in force, as sent on subscription.
    obstacles: SceneUpdate,
    outline: PointCloud,
    route: Mutex<Option<SceneUpdate>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panicked holder leaves plain data behind: use it.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The server's callbacks: subscription counts, the viewer wait, and the
/// static scene sent to each new subscriber.
struct Listener(Arc<Shared>);

impl ServerListener for Listener {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let s = &self.0;
        s.subscriptions.fetch_add(1, Ordering::Relaxed);
        let sink = client.sink_id();
        let ch = &s.channels;
        match channel.topic() {
            ROBOTS_TOPIC => {
                *lock(&s.viewer) = true;
                s.viewer_came.notify_all();
            }
            "/obstacles" => ch.obstacles.log_to_sink(&s.obstacles, sink),
            "/points/obstacles" => ch.outline.log_to_sink(&s.outline, sink),
            "/route" => {
                if let Some(r) = &*lock(&s.route) {
                    ch.route.log_to_sink(r, sink);
                }
            }
            _ => {}
        }
    }

    fn on_unsubscribe(&self, _client: Client, _channel: ChannelView) {
        let n = &self.0.subscriptions;
        let _ = n.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |v| v.checked_sub(1));
    }
}

/// A running live view. Dropping it without [`Live::finish`] stops the
/// server at once.
pub struct Live {
    /// The SDK's context of the channels: the server holds it weakly and
    /// advertises nothing once it is gone.
    _ctx: Arc<Context>,
    shared: Arc<Shared>,
    addr: SocketAddr,
    publisher: Option<JoinHandle<()>>,
    server: Option<WebSocketServerHandle>,
    runtime: Option<tokio::runtime::Runtime>,
    due: Instant,
    /// The membership at the previous tick seen with a subscriber.
    members: Option<Vec<bool>>,
    replans: usize,
    last_tick: u64,
    started: bool,
    /// Simulated seconds per wall-clock second, from the first tick.
    pace: Option<(f64, Option<Instant>)>,
}

impl Live {
    /// Serves `scene` on `addr` (port 0: any free port, see [`Live::addr`]).
    pub fn start(addr: SocketAddr, scene: &Scene) -> Result<Live, LiveError> {
        let ctx = Context::new();
        let route = (scene.route.as_ref()).map(|r| route_msg(0, &r.waypoints, &r.gates));
        let shared = Arc::new(Shared {
            channels: Channels::new(&ctx),
            dt: scene.dt,
            subscriptions: AtomicUsize::new(0),
            viewer: Mutex::new(false),
            viewer_came: Condvar::new(),
            pending: Mutex::new(Pending::default()),
            work: Condvar::new(),
            obstacles: obstacles_msg(&scene.obstacles, 0),
            outline: cloud_msg(0, &outline_points(&scene.obstacles)),
            route: Mutex::new(route),
        });
        // One worker thread: the server only moves bytes, and the run's
        // own threads keep the cores.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("live-server")
            .enable_all()
            .build()
            .map_err(LiveError::Thread)?;
        let server = WebSocketServer::new()
            .name(format!("formation: {}", scene.name))
            .bind(addr.ip().to_string(), addr.port())
            .context(&ctx)
            .tokio_runtime(runtime.handle())
            .listener(Arc::new(Listener(shared.clone())))
            .start_blocking()
            .map_err(|source| LiveError::Bind { addr, source })?;
        let bound = SocketAddr::new(addr.ip(), server.port());
        let publisher = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("live-publisher".into())
                .spawn(move || publish_loop(&shared))
                .map_err(LiveError::Thread)?
        };
        tracing::info!("live view on ws://{bound} (Foxglove: Open connection)");
        Ok(Live {
            _ctx: ctx,
            shared,
            addr: bound,
            publisher: Some(publisher),
            server: Some(server),
            runtime: Some(runtime),
            due: Instant::now(),
            members: None,
            replans: 0,
            last_tick: 0,
            started: false,
            pace: None,
        })
    }

    /// The address served (with the port picked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Waits until a client subscribes to [`ROBOTS_TOPIC`], at most
    /// `timeout`, or until `stop()` (polled every 100 ms: a signal handler
    /// cannot wake a condition variable) says to give up.
    pub fn wait_for_viewer(
        &self,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<(), LiveError> {
        let s = &self.shared;
        let end = Instant::now() + timeout;
        let mut came = lock(&s.viewer);
        while !*came {
            let now = Instant::now();
            if now >= end {
                return Err(LiveError::NoViewer {
                    addr: self.addr,
                    secs: timeout.as_secs_f64(),
                });
            }
            if stop() {
                return Err(LiveError::Interrupted);
            }
            let slice = (end - now).min(Duration::from_millis(100));
            came = (s.viewer_came.wait_timeout(came, slice))
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
        Ok(())
    }

    /// Plays the run at `speed` times real time from its first tick (a
    /// run goes as fast as it can otherwise: the narrow passage's 90 s
    /// pass in a fraction of a second). Only wall-clock waits: the states
    /// are the same.
    pub fn set_speed(&mut self, speed: f64) {
        if speed.is_finite() && speed > 0.0 {
            self.pace = Some((speed, None));
        }
    }

    /// Sleeps until tick `tick` is due at the pace set, if any; called
    /// before the tick begins (in `run`, before the robots are woken, so
    /// the wait is neither tick latency nor a missed deadline).
    pub fn keep_pace(&mut self, tick: u64) {
        let Some((speed, start)) = &mut self.pace else {
            return;
        };
        let start = *start.get_or_insert_with(Instant::now);
        let due = Duration::try_from_secs_f64(tick as f64 * self.shared.dt / *speed);
        let now = Instant::now();
        if let Some(wait) = due
            .ok()
            .and_then(|d| (start + d).checked_duration_since(now))
        {
            std::thread::sleep(wait);
        }
    }

    /// Whether some client subscribes to something.
    fn watched(&self) -> bool {
        self.shared.subscriptions.load(Ordering::Relaxed) > 0
    }

    /// Tick `tick`'s snapshot and metrics; `replans` are the route's
    /// replans so far (`AgentPlanner::replans`). Cheap: see the module.
    pub fn tick(&mut self, tick: u64, snap: &dyn Snapshot, sum: &TickSummary, replans: &[Replan]) {
        self.last_tick = tick;
        if !self.watched() {
            // Unwatched ticks' changes are nobody's news.
            self.members = None;
            self.replans = replans.len();
            return;
        }
        if !self.started {
            self.started = true;
            let text = format!("live view from tick {tick}: {} robot slots", snap.slots());
            self.event(tick, Level::Info, text);
        }
        self.membership_events(tick, snap);
        if replans.len() > self.replans {
            self.replanned(&replans[self.replans..]);
            self.replans = replans.len();
        }
        let now = Instant::now();
        if now >= self.due {
            self.due = now + FRAME_PERIOD;
            self.hand_over(tick, snap, sum);
        }
    }

    /// Joins and departures since the previous watched tick, as events.
    fn membership_events(&mut self, tick: u64, snap: &dyn Snapshot) {
        let mut events = Vec::new();
        let prev = self.members.get_or_insert_with(|| {
            (0..snap.slots())
                .map(|id| snap.robot(id).is_some())
                .collect()
        });
        for (id, was) in prev.iter_mut().enumerate() {
            let is = snap.robot(id).is_some();
            if is != *was {
                events.push(match is {
                    true => (Level::Info, format!("robot {id} joined at tick {tick}")),
                    false => (
                        Level::Error,
                        format!("robot {id} left the membership at tick {tick}"),
                    ),
                });
                *was = is;
            }
        }
        for (level, text) in events {
            self.event(tick, level, text);
        }
    }

    /// The replans as events and the route now in force on `/route`.
    fn replanned(&mut self, new: &[Replan]) {
        for r in new {
            let text = format!("replanned at tick {}: {}", r.tick, r.reason);
            self.event(r.tick, Level::Warning, text);
        }
        let Some(r) = new.iter().rev().find(|r| !r.waypoints.is_empty()) else {
            return;
        };
        let msg = route_msg(log_time(r.tick, self.shared.dt), &r.waypoints, &[]);
        *lock(&self.shared.route) = Some(msg.clone());
        let mut p = lock(&self.shared.pending);
        p.route = Some(msg);
        self.shared.work.notify_one();
    }

    /// An event on `/events` (dropped when nobody subscribes).
    pub fn event(&self, tick: u64, level: Level, text: String) {
        if !self.watched() {
            return;
        }
        lock(&self.shared.pending).events.push((tick, level, text));
        self.shared.work.notify_one();
    }

    /// Copies the states of `snap` into the pending frame (replacing one
    /// the publisher has not taken yet).
    fn hand_over(&mut self, tick: u64, snap: &dyn Snapshot, sum: &TickSummary) {
        let mut p = lock(&self.shared.pending);
        let mut robots = std::mem::take(&mut p.spare);
        robots.clear();
        robots
            .extend((0..snap.slots()).filter_map(|id| snap.robot(id).map(|s| [s.pos.x, s.pos.y])));
        let va = snap.virtual_agent();
        let old = p.frame.replace(Frame {
            tick,
            va: [va.pos.x, va.pos.y, va.vel.x, va.vel.y],
            robots,
            summary: [
                sum.min_robot_distance,
                sum.min_obstacle_clearance,
                sum.deviation,
            ],
            members: sum.members as u64,
        });
        if let Some(old) = old {
            p.spare = old.robots;
        }
        self.shared.work.notify_one();
    }

    /// `ending` as an event at the last tick seen, a moment for
    /// subscribers to receive what is queued ([`LINGER`]; the last frame
    /// is at most [`FRAME_PERIOD`] old), then the server stopped.
    pub fn finish(mut self, ending: &str) {
        let watched = self.watched();
        if watched {
            let tick = self.last_tick;
            self.event(
                tick,
                Level::Info,
                format!("run ended at tick {tick}: {ending}"),
            );
        }
        self.stop_publisher();
        if watched {
            std::thread::sleep(LINGER);
        }
        self.stop_server();
    }

    fn stop_publisher(&mut self) {
        lock(&self.shared.pending).stop = true;
        self.shared.work.notify_one();
        if let Some(t) = self.publisher.take() {
            if t.join().is_err() {
                tracing::warn!("the live view's publisher thread panicked");
            }
        }
    }

    fn stop_server(&mut self) {
        if let Some(server) = self.server.take() {
            let done = server.stop();
            if let Some(rt) = &self.runtime {
                rt.block_on(done.wait());
            }
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(1));
        }
    }

    /// The last tick handed to [`Live::tick`].
    pub fn last_tick(&self) -> u64 {
        self.last_tick
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.stop_publisher();
        self.stop_server();
    }
}

/// The publisher thread: waits for work, builds the messages, logs them.
fn publish_loop(s: &Shared) {
    loop {
        let (frame, events, route, stop) = {
            let mut p = lock(&s.pending);
            while p.frame.is_none() && p.events.is_empty() && p.route.is_none() && !p.stop {
                p = s.work.wait(p).unwrap_or_else(PoisonError::into_inner);
            }
            (
                p.frame.take(),
                std::mem::take(&mut p.events),
                p.route.take(),
                p.stop,
            )
        };
        if let Some(r) = route {
            s.channels.route.log(&r);
        }
        if let Some(f) = frame {
            publish_frame(s, &f);
            lock(&s.pending).spare = f.robots;
        }
        for (tick, level, text) in events {
            let ns = log_time(tick, s.dt);
            let msg = log_msg(ns, level, &text, "run", "live");
            s.channels.events.log(&msg);
        }
        if stop {
            return;
        }
    }
}

/// The messages of one frame, each built only when its channel has a subscriber.
fn publish_frame(s: &Shared, f: &Frame) {
    let ns = log_time(f.tick, s.dt);
    let ch = &s.channels;
    if ch.robots.has_sinks() {
        ch.robots.log(&cloud_msg(ns, &f.robots));
    }
    let [x, y, vx, vy] = f.va;
    if ch.va_pose.has_sinks() {
        ch.va_pose.log(&pose_msg(ns, x, y, vx, vy));
    }
    if ch.va_points.has_sinks() {
        ch.va_points.log(&cloud_msg(ns, &[[x, y]]));
    }
    if ch.metrics.has_sinks() {
        let t = f.tick as f64 * s.dt;
        let m = TickMetrics::new(f.tick, t, ns, f.members, f.summary);
        ch.metrics.log(&m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::dynamics::AgentState;
    use formation::dynamics::SliceSnapshot;

    fn scene() -> Scene {
        Scene {
            name: "test".into(),
            dt: 0.01,
            obstacles: vec![Obstacle::Point { at: [1.0, 0.0] }],
            route: None,
        }
    }

    #[test]
    fn unwatched_it_builds_nothing_and_stops_at_once() {
        let any = SocketAddr::from(([127, 0, 0, 1], 0));
        let mut live = Live::start(any, &scene()).expect("a free port");
        assert_ne!(live.addr().port(), 0);
        let robots = [Some(AgentState::default()), None];
        let snap = SliceSnapshot {
            va: AgentState::default(),
            robots: &robots,
        };
        let sum = TickSummary {
            members: 1,
            min_robot_distance: f64::INFINITY,
            min_obstacle_clearance: 1.0,
            deviation: 0.0,
        };
        for tick in 0..1000 {
            live.tick(tick, &snap, &sum, &[]);
        }
        let p = lock(&live.shared.pending);
        assert!(
            p.frame.is_none() && p.events.is_empty(),
            "nothing handed over"
        );
        drop(p);
        let t = Instant::now();
        live.finish("done");
        assert!(t.elapsed() < LINGER, "no linger without a subscriber");
    }

    #[test]
    fn nobody_watching_is_a_timeout_and_a_taken_port_an_error() {
        let any = SocketAddr::from(([127, 0, 0, 1], 0));
        let live = Live::start(any, &scene()).expect("a free port");
        let e = live.wait_for_viewer(Duration::from_millis(20), &|| false);
        assert!(matches!(e, Err(LiveError::NoViewer { .. })), "{e:?}");
        let e = live.wait_for_viewer(Duration::from_secs(60), &|| true);
        assert!(matches!(e, Err(LiveError::Interrupted)), "{e:?}");
        let again = Live::start(live.addr(), &scene());
        assert!(matches!(again, Err(LiveError::Bind { .. })));
    }
}
