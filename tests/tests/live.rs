//! `--live`: a run served over the Foxglove WebSocket protocol, checked as
//! a client sees it. A WebSocket client (subprotocol `foxglove.sdk.v1`)
//! reads `serverInfo` and the advertisements, subscribes to every channel,
//! decodes what it receives, and compares the robots' positions with the
//! run's own `trace.csv` at the ticks the messages carry. The run waits for
//! the client (`--live-wait-client`), so it cannot end before it connects.

use e2e_tests::*;
use foxglove::messages::{Log, PointCloud, PoseInFrame, SceneUpdate};
use prost::Message as _;
use std::collections::BTreeMap;
use std::net::TcpStream;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

const T: Duration = Duration::from_secs(120);

/// A port nobody listens on now.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

/// Connects to `ws://127.0.0.1:port` with the Foxglove subprotocol,
/// retrying while the server starts (up to 60 s).
fn connect(port: u16) -> Ws {
    let end = Instant::now() + Duration::from_secs(60);
    loop {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .expect("request");
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.sdk.v1".parse().expect("header"),
        );
        match tungstenite::connect(req) {
            Ok((ws, resp)) => {
                let proto = resp.headers().get("Sec-WebSocket-Protocol");
                assert_eq!(proto.and_then(|p| p.to_str().ok()), Some("foxglove.sdk.v1"));
                if let MaybeTlsStream::Plain(s) = ws.get_ref() {
                    s.set_read_timeout(Some(Duration::from_secs(60)))
                        .expect("timeout");
                }
                return ws;
            }
            Err(e) if Instant::now() < end => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("no live server on port {port}: {e}"),
        }
    }
}

/// One advertised channel: topic -> (id, schema name, encodings).
type Channels = BTreeMap<String, (u64, String, String, String)>;

/// Reads `serverInfo` and advertisements until `want` topics are known.
fn handshake(ws: &mut Ws, want: &[&str]) -> (serde_json::Value, Channels) {
    let mut info = None;
    let mut channels = Channels::new();
    while info.is_none() || !want.iter().all(|t| channels.contains_key(*t)) {
        let Message::Text(text) = ws.read().expect("read") else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        match v["op"].as_str() {
            Some("serverInfo") => info = Some(v),
            Some("advertise") => {
                for c in v["channels"].as_array().expect("channels") {
                    let s = |k: &str| c[k].as_str().unwrap_or_default().to_owned();
                    let id = c["id"].as_u64().expect("id");
                    channels.insert(
                        s("topic"),
                        (id, s("schemaName"), s("encoding"), s("schemaEncoding")),
                    );
                }
            }
            _ => {}
        }
    }
    (info.expect("serverInfo"), channels)
}

/// What the client received, decoded, by topic: (tick, message bytes).
type Received = BTreeMap<String, Vec<(u64, Vec<u8>)>>;

/// Subscribes to `topics` (the robots last: their subscription ends the
/// run's wait) and reads message data until the server closes.
fn subscribe_and_read(ws: &mut Ws, channels: &Channels, topics: &[&str], dt_ns: u64) -> Received {
    let subs: Vec<serde_json::Value> = topics
        .iter()
        .enumerate()
        .map(|(k, t)| serde_json::json!({"id": k, "channelId": channels[*t].0}))
        .collect();
    let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs});
    ws.send(Message::Text(msg.to_string().into()))
        .expect("subscribe");
    let mut got = Received::new();
    loop {
        match ws.read() {
            Ok(Message::Binary(b)) => {
                // MessageData: op 1, subscription id (u32), log time (u64), payload.
                assert_eq!(b[0], 1, "opcode");
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap()) as usize;
                let payload = b[13..].to_vec();
                let topic = topics[sub].to_owned();
                let tick = stamp_tick(&topic, &payload, dt_ns);
                got.entry(topic).or_default().push((tick, payload));
            }
            Ok(Message::Close(_)) | Err(_) => return got,
            Ok(_) => {}
        }
    }
}

/// The tick of a message from its timestamp (field 1 of every message
/// here but a SceneUpdate, whose entities carry it).
fn stamp_tick(topic: &str, payload: &[u8], dt_ns: u64) -> u64 {
    let ts = match topic {
        "/obstacles" | "/route" => SceneUpdate::decode(payload).expect("SceneUpdate").entities[0]
            .timestamp
            .expect("timestamp"),
        "/events" => Log::decode(payload).expect("Log").timestamp.expect("ts"),
        "/virtual_agent/pose" => PoseInFrame::decode(payload)
            .expect("pose")
            .timestamp
            .expect("ts"),
        "/metrics" => plots::TickMetrics::decode(payload)
            .expect("metrics")
            .timestamp
            .expect("ts"),
        _ => PointCloud::decode(payload)
            .expect("cloud")
            .timestamp
            .expect("ts"),
    };
    let ns = ts.total_nanos();
    assert_eq!(ns % dt_ns, 0, "{topic}: a timestamp off the tick grid");
    ns / dt_ns
}

/// `trace.csv`: (tick, id) -> (x, y).
fn trace(dir: &Path) -> BTreeMap<(u64, i64), [f64; 2]> {
    let text = std::fs::read_to_string(dir.join("trace.csv")).expect("trace.csv");
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let v = |k: usize| f[k].parse::<f64>().unwrap();
            ((f[0].parse().unwrap(), f[1].parse().unwrap()), [v(2), v(3)])
        })
        .collect()
}

/// The points of a `foxglove.PointCloud` of float64 x, y, z.
fn points(c: &PointCloud) -> Vec<[f64; 2]> {
    assert_eq!(c.point_stride, 24);
    let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["x", "y", "z"]);
    c.data
        .chunks(24)
        .map(|p| {
            let f = |k: usize| f64::from_le_bytes(p[8 * k..8 * k + 8].try_into().unwrap());
            assert_eq!(f(2), 0.0);
            [f(0), f(1)]
        })
        .collect()
}

const TOPICS: [&str; 8] = [
    "/obstacles",
    "/points/obstacles",
    "/route",
    "/metrics",
    "/events",
    "/virtual_agent/pose",
    "/points/virtual_agent",
    "/points/robots",
];

/// Runs `cmd` (with `--live 127.0.0.1:port --live-wait-client`) and reads
/// it as a client; returns what was received and the run's outcome.
fn watch(cmd: &mut Command, port: u16) -> (serde_json::Value, Channels, Received, Ran) {
    let line = format!("{cmd:?}");
    let child = start(cmd);
    let mut ws = connect(port);
    let (info, channels) = handshake(&mut ws, &TOPICS);
    let got = subscribe_and_read(&mut ws, &channels, &TOPICS, 10_000_000);
    let ran = finish(child, line, T);
    (info, channels, got, ran)
}

/// Checks what a client of a narrow-passage run in `out` received.
fn check_received(out: &Path, info: &serde_json::Value, channels: &Channels, got: &Received) {
    assert!(
        info["name"]
            .as_str()
            .unwrap_or_default()
            .contains("narrow_passage"),
        "{info}"
    );
    for (topic, schema) in [
        ("/points/robots", "foxglove.PointCloud"),
        ("/points/virtual_agent", "foxglove.PointCloud"),
        ("/points/obstacles", "foxglove.PointCloud"),
        ("/virtual_agent/pose", "foxglove.PoseInFrame"),
        ("/obstacles", "foxglove.SceneUpdate"),
        ("/route", "foxglove.SceneUpdate"),
        ("/metrics", "formation.TickMetrics"),
        ("/events", "foxglove.Log"),
    ] {
        let (_, name, enc, schema_enc) = &channels[topic];
        assert_eq!(name, schema, "{topic}");
        assert_eq!(
            (enc.as_str(), schema_enc.as_str()),
            ("protobuf", "protobuf")
        );
        assert!(
            got.contains_key(topic),
            "nothing received on {topic}: {:?}",
            got.keys()
        );
    }
    let states = trace(out);
    let robots = &got["/points/robots"];
    for (tick, b) in robots {
        let pts = points(&PointCloud::decode(&b[..]).unwrap());
        let want: Vec<[f64; 2]> = (0..5).map(|id| states[&(*tick, id)]).collect();
        assert_eq!(pts, want, "the robots at tick {tick}");
    }
    assert_eq!(robots[0].0, 0, "the first frame is tick 0 (the run waited)");
    for (tick, b) in &got["/virtual_agent/pose"] {
        let p = PoseInFrame::decode(&b[..])
            .unwrap()
            .pose
            .unwrap()
            .position
            .unwrap();
        assert_eq!([p.x, p.y], states[&(*tick, -1)], "the agent at tick {tick}");
    }
    for (tick, b) in &got["/metrics"] {
        let m = plots::TickMetrics::decode(&b[..]).unwrap();
        assert_eq!((m.tick, m.members), (*tick, 5));
        assert!(m.deviation.is_some_and(f64::is_finite));
    }
    let scene = SceneUpdate::decode(&got["/obstacles"][0].1[..]).unwrap();
    let scenario: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("scenario.json")).unwrap()).unwrap();
    let obstacles = scenario["obstacles"].as_array().expect("obstacles").len();
    assert_eq!(scene.entities.len(), obstacles, "one entity per obstacle");
    assert!(points(&PointCloud::decode(&got["/points/obstacles"][0].1[..]).unwrap()).len() > 100);
    let route = SceneUpdate::decode(&got["/route"][0].1[..]).unwrap();
    assert_eq!(route.entities[0].id, "route");
    let events: Vec<String> = got["/events"]
        .iter()
        .map(|(_, b)| Log::decode(&b[..]).unwrap().message)
        .collect();
    assert!(events[0].starts_with("live view from tick 0"), "{events:?}");
}

/// `coordinator simulate SCENARIO --out OUT --no-plots --live LIVE`, for
/// the caller's further flags.
fn simulate_live(scenario: &Path, out: &Path, live: &str) -> Command {
    let mut c = Command::new(bin("coordinator"));
    c.arg("simulate")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(["--no-plots", "--live", live]);
    c
}

#[test]
fn simulate_live_is_what_the_trace_says() {
    let s = long_scenario("narrow_passage.toml", 1500);
    let out = temp_dir("live-sim");
    let port = free_port();
    let mut cmd = simulate_live(&s, out.path(), &format!("127.0.0.1:{port}"));
    cmd.arg("--force").args(["--live-wait-client", "60"]);
    let (info, channels, got, ran) = watch(&mut cmd, port);
    ran.expect_code(0);
    check_received(out.path(), &info, &channels, &got);
    // The run with a viewer is the run without one.
    let digest = metrics(out.path())["trace_digest"].clone();
    assert_eq!(digest.as_str().unwrap(), reference_digest(&s));
}

#[test]
fn run_spawn_live_is_what_the_trace_says() {
    let s = long_scenario("narrow_passage.toml", 600);
    let out = temp_dir("live-run");
    let port = free_port();
    let id = run_id("live");
    let mut cmd = coordinator_run(&s, out.path(), id.as_str());
    cmd.args(["--spawn", "--no-plots", "--force"])
        .args(["--live", &format!("127.0.0.1:{port}")])
        .args(["--live-wait-client", "60"]);
    let (info, channels, got, ran) = watch(&mut cmd, port);
    ran.expect_code(0);
    check_received(out.path(), &info, &channels, &got);
    let digest = metrics(out.path())["trace_digest"].clone();
    assert_eq!(digest.as_str().unwrap(), reference_digest(&s));
    assert_clean(&id);
}

#[test]
fn a_bad_or_busy_live_address_is_invalid_input() {
    let s = scenario("narrow_passage.toml");
    let out = temp_dir("live-bad");
    let sim = |live: &str, extra: &[&str]| {
        run(
            simulate_live(&s, out.path(), live)
                .arg("--force")
                .args(extra),
            T,
        )
    };
    let r = sim("localhost", &[]);
    r.expect_code(2);
    assert!(
        r.stderr.contains("--live") && r.stderr.contains("ADDR:PORT"),
        "{r}"
    );
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap().to_string();
    let r = sim(&addr, &[]);
    r.expect_code(2);
    assert!(r.stderr.contains(&format!("--live {addr}")), "{r}");
    assert!(r.stderr.contains("another port"), "{r}");
    assert!(
        !out.join("metrics.json").exists(),
        "no run without its live view"
    );
    // Nobody comes: exit 4, nothing run.
    let free = format!("127.0.0.1:{}", free_port());
    let r = sim(&free, &["--live-wait-client", "0.3"]);
    r.expect_code(4);
    assert!(r.stderr.contains("--live-wait-client"), "{r}");
    assert!(!out.join("metrics.json").exists());
}

#[test]
fn the_shipped_layout_shows_what_the_live_view_serves() {
    let text = std::fs::read_to_string(root().join("docs/foxglove/layout.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).expect("layout.json is JSON");
    let panels = v["configById"].as_object().expect("configById");
    let kinds: Vec<&str> = panels
        .keys()
        .map(|k| k.split('!').next().unwrap())
        .collect();
    assert_eq!(kinds, ["3D", "Plot", "RosOut"], "a 3D panel, a plot, a log");
    let three_d = panels["3D!formation"]["topics"].as_object().unwrap();
    for t in three_d.keys() {
        assert!(
            TOPICS.contains(&t.as_str()),
            "the 3D panel shows {t}, not served"
        );
    }
    assert_eq!(panels["RosOut!events"]["topicToRender"], "/events");
    let fields = [
        "tick",
        "t",
        "members",
        "min_robot_distance",
        "min_obstacle_clearance",
        "deviation",
    ];
    for p in panels["Plot!metrics"]["paths"].as_array().unwrap() {
        let path = p["value"].as_str().unwrap();
        let field = path.strip_prefix("/metrics.").expect("a /metrics path");
        assert!(
            fields.contains(&field),
            "{path}: no such field of formation.TickMetrics"
        );
    }
    // Every panel of the layout tree is configured.
    fn leaves(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Object(o) => {
                leaves(&o["first"], out);
                leaves(&o["second"], out);
            }
            v => panic!("a layout node {v}"),
        }
    }
    let mut ids = Vec::new();
    leaves(&v["layout"], &mut ids);
    ids.sort();
    let mut want: Vec<String> = panels.keys().cloned().collect();
    want.sort();
    assert_eq!(ids, want);
}

/// How a run of [`live_cost`] is watched.
#[derive(Debug, Clone, Copy)]
enum Watch {
    Off,
    Unwatched,
    Client,
}

/// The ticks/s of one run of `args` (a `coordinator` command line whose
/// output directory is appended) watched as `w`.
fn ticks_per_second(args: &[&str], w: Watch) -> f64 {
    let out = temp_dir("live-cost");
    let port = free_port();
    let live = format!("127.0.0.1:{port}");
    let mut cmd = Command::new(bin("coordinator"));
    cmd.args(args)
        .arg("--out")
        .arg(out.path())
        .args(["--quiet", "--no-plots"]);
    match w {
        Watch::Off => {}
        Watch::Unwatched => {
            cmd.args(["--live", &live]);
        }
        Watch::Client => {
            cmd.args(["--live", &live, "--live-wait-client", "60"]);
        }
    }
    let ran = match w {
        Watch::Client => {
            let line = format!("{cmd:?}");
            let child = start(&mut cmd);
            let mut ws = connect(port);
            let (_, channels) = handshake(&mut ws, &TOPICS);
            let got = subscribe_and_read(&mut ws, &channels, &TOPICS, 1);
            assert!(got.contains_key("/points/robots"));
            finish(child, line, Duration::from_secs(600))
        }
        _ => run(&mut cmd, Duration::from_secs(600)),
    };
    ran.expect_code(0);
    metrics(out.path())["ticks_per_second"]
        .as_f64()
        .expect("ticks/s")
}

/// The cost of `--live`: ticks/s without it, with it and no client, and
/// with a client subscribed to every topic, alternating, `LIVE_COST_ROUNDS`
/// rounds (default 3). Run by hand, on an otherwise idle machine:
/// `cargo test --release -p e2e-tests --test live -- --ignored --nocapture live_cost`.
#[test]
#[ignore]
fn live_cost() {
    let rounds = std::env::var("LIVE_COST_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let np = scenario("narrow_passage.toml");
    let np = np.to_str().unwrap();
    let stress = scenario("stress/stress_1024.toml");
    let stress = stress.to_str().unwrap();
    let runs: [(&str, Vec<&str>); 3] = [
        ("narrow passage, simulate", vec!["simulate", np]),
        ("narrow passage, run --spawn", vec!["run", np, "--spawn"]),
        (
            "stress_1024, run --spawn --no-trace",
            vec!["run", stress, "--spawn", "--no-trace"],
        ),
    ];
    println!("| run | without --live | --live, no client | --live, a client |");
    println!("|---|---|---|---|");
    for (name, args) in runs {
        let mut rates: [Vec<f64>; 3] = Default::default();
        for _ in 0..rounds {
            for (k, w) in [Watch::Off, Watch::Unwatched, Watch::Client]
                .into_iter()
                .enumerate()
            {
                rates[k].push(ticks_per_second(&args, w));
            }
        }
        let cell = |r: &Vec<f64>| {
            let mut s = r.clone();
            s.sort_by(f64::total_cmp);
            let list: Vec<String> = r.iter().map(|v| format!("{v:.0}")).collect();
            format!("{:.0} ({})", s[s.len() / 2], list.join(", "))
        };
        println!(
            "| {name} | {} | {} | {} |",
            cell(&rates[0]),
            cell(&rates[1]),
            cell(&rates[2])
        );
    }
}

#[test]
fn a_killed_robot_is_an_event_and_leaves_the_cloud() {
    let s = long_scenario("narrow_passage.toml", 600);
    let out = temp_dir("live-kill");
    let port = free_port();
    let id = run_id("livek");
    let mut cmd = coordinator_run(&s, out.path(), id.as_str());
    cmd.args(["--spawn", "--no-plots", "--force", "--kill", "2@100"])
        .args(["--live", &format!("127.0.0.1:{port}")])
        .args(["--live-wait-client", "60"]);
    let (_, _, got, ran) = watch(&mut cmd, port);
    ran.expect_code(0);
    let events: Vec<(u64, i32, String)> = got["/events"]
        .iter()
        .map(|(t, b)| {
            let l = Log::decode(&b[..]).unwrap();
            (*t, l.level, l.message)
        })
        .collect();
    let failed = events
        .iter()
        .find(|e| e.2.starts_with("robot 2 failed in tick 100"));
    assert!(
        failed.is_some_and(|e| e.1 == 4),
        "an ERROR naming the failure: {events:?}"
    );
    let left = events
        .iter()
        .find(|e| e.2 == "robot 2 left the membership at tick 101");
    assert!(left.is_some_and(|e| e.0 == 101), "{events:?}");
    assert!(
        events.last().unwrap().2.starts_with("run ended at tick"),
        "{events:?}"
    );
    let states = trace(out.path());
    for (tick, b) in &got["/points/robots"] {
        let pts = points(&PointCloud::decode(&b[..]).unwrap());
        let ids: Vec<i64> = (0..5)
            .filter(|r| states.contains_key(&(*tick, *r)))
            .collect();
        let want: Vec<[f64; 2]> = ids.iter().map(|r| states[&(*tick, *r)]).collect();
        assert_eq!(pts, want, "the members at tick {tick}");
    }
    assert_clean(&id);
}

#[test]
fn a_signal_ends_the_wait_for_a_viewer() {
    let out = temp_dir("live-term");
    let port = free_port();
    let mut cmd = simulate_live(
        &scenario("narrow_passage.toml"),
        out.path(),
        &format!("127.0.0.1:{port}"),
    );
    cmd.args(["--live-wait-client", "600"]);
    let line = format!("{cmd:?}");
    let child = start(&mut cmd);
    // The server is up (and waiting) once it accepts a connection.
    let end = Instant::now() + Duration::from_secs(60);
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < end, "no live server on {port}");
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(child.id(), libc::SIGTERM);
    let r = finish(child, line, Duration::from_secs(20));
    r.expect_code(143);
    assert!(!out.join("metrics.json").exists(), "nothing run");
}

#[test]
fn live_speed_paces_the_run_and_nothing_else() {
    let s = long_scenario("narrow_passage.toml", 300);
    let out = temp_dir("live-speed");
    let port = free_port();
    let mut cmd = simulate_live(&s, out.path(), &format!("127.0.0.1:{port}"));
    cmd.args(["--live-speed", "10"]);
    let t = Instant::now();
    run(&mut cmd, T).expect_code(0);
    // 300 ticks of 10 ms at ten times real time: 0.3 s at least.
    assert!(
        t.elapsed() >= Duration::from_millis(290),
        "{:?}",
        t.elapsed()
    );
    let m = metrics(out.path());
    assert!(m["wall_time_s"].as_f64().unwrap() >= 0.29, "{m}");
    assert_eq!(m["trace_digest"].as_str().unwrap(), reference_digest(&s));
    let r = run(
        Command::new(bin("coordinator"))
            .arg("simulate")
            .arg(&s)
            .arg("--out")
            .arg(out.path())
            .args(["--force", "--live", "--live-speed", "0"]),
        T,
    );
    r.expect_code(2);
    assert!(r.stderr.contains("--live-speed"), "{r}");
    // Multi-process at real time: 100 ticks of 10 ms take 1 s, and the
    // waits are between ticks, not in their latency.
    let s = long_scenario("narrow_passage.toml", 100);
    let out = temp_dir("live-speed-run");
    let id = run_id("lspeed");
    let mut cmd = coordinator_run(&s, out.path(), id.as_str());
    cmd.args([
        "--spawn",
        "--no-plots",
        "--live",
        &format!("127.0.0.1:{port}"),
    ])
    .args(["--live-speed", "1"]);
    run(&mut cmd, T).expect_code(0);
    let m = metrics(out.path());
    assert!(m["wall_time_s"].as_f64().unwrap() >= 0.99, "{m}");
    let p50 = m["runtime"]["tick_latency_us"]["p50"].as_f64().unwrap();
    assert!(
        p50 < 5000.0,
        "tick latency p50 {p50} us holds the pace's waits"
    );
    assert_eq!(m["trace_digest"].as_str().unwrap(), reference_digest(&s));
    assert_clean(&id);
}
