//! End-to-end over the Zenoh transport (`--transport zenoh`): the same
//! protocol as over iceoryx2, so the same digests, and failures seen
//! through the robots' liveliness tokens. Each test listens on a port of
//! its own on loopback.

use e2e_tests::*;
use std::net::TcpListener;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(180);

/// A TCP port free on loopback now.
fn free_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind an ephemeral port");
    l.local_addr().expect("its address").port()
}

fn endpoint() -> String {
    format!("tcp/127.0.0.1:{}", free_port())
}

/// `coordinator run` over Zenoh, listening on `listen`, as run `run`.
fn zenoh_run_as(
    scenario: &std::path::Path,
    out: &std::path::Path,
    listen: &str,
    run: &str,
) -> Command {
    let mut c = coordinator_run(scenario, out, run);
    c.args(["--transport", "zenoh", "--listen", listen, "--no-plots"]);
    c
}

fn zenoh_run(scenario: &std::path::Path, out: &std::path::Path, listen: &str) -> Command {
    zenoh_run_as(scenario, out, listen, run_id("zn").as_str())
}

fn simulate(scenario: &std::path::Path, faults: &[&str]) -> serde_json::Value {
    reference_metrics(scenario, faults)
}

#[test]
fn narrow_passage_over_zenoh_matches_simulate_bit_for_bit() {
    let sc = scenario("narrow_passage.toml");
    let out = temp_dir("zn-np");
    run(zenoh_run(&sc, &out, &endpoint()).arg("--spawn"), T).expect_code(0);
    let m = metrics(&out);
    assert_eq!(m["trace_digest"], simulate(&sc, &[])["trace_digest"]);
    assert_eq!(m["reached_goal"], true);
    assert_eq!(m["runtime"]["transport"], "zenoh");
    for (id, code) in m["runtime"]["robot_exit_codes"].as_object().unwrap() {
        assert_eq!(code, 0, "robot {id} exit code");
    }
}

#[test]
fn kill_and_restart_over_zenoh_match_the_reference() {
    let sc = scenario("self_organize_5.toml");
    let faults = ["--kill", "1@300", "--restart", "1@600"];
    let out = temp_dir("zn-kr");
    run(
        zenoh_run(&sc, &out, &endpoint())
            .arg("--spawn")
            .args(faults),
        T,
    )
    .expect_code(0);
    let m = metrics(&out);
    assert_eq!(m["trace_digest"], simulate(&sc, &faults)["trace_digest"]);
    let rt = &m["runtime"];
    assert_eq!(rt["failures"][0]["robot"], 1, "{rt:#}");
    assert_eq!(rt["failures"][0]["detected_tick"], 300, "{rt:#}");
    assert_eq!(rt["rejoins"][0]["tick"], 600, "{rt:#}");
}

/// Waits until the run in `out` has ticked for a while (1.5 s after the
/// coordinator wrote its scenario).
fn wait_running(out: &std::path::Path) {
    let t = Instant::now();
    while !out.join("scenario.json").is_file() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the run did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1500));
}

fn robot(run: &str, id: u32, connect: &str) -> Child {
    start(
        Command::new(bin("robot-agent"))
            .args(["--run-id", run, "--id", &id.to_string()])
            .args(["--transport", "zenoh", "--connect", connect]),
    )
}

/// Robots started on their own (as on other hosts): a `kill -9` of one
/// closes its link, its token goes, and the coordinator removes it long
/// before the tick deadline; the survivors carry on to the end.
#[test]
fn a_killed_remote_robot_is_seen_through_its_token() {
    let sc = long_scenario("self_organize_5.toml", 15_000);
    let out = temp_dir("zn-kill");
    let listen = endpoint();
    let rid = run_id("znk");
    let coord =
        start(zenoh_run_as(&sc, &out, &listen, rid.as_str()).args(["--deadline-ms", "10000"]));
    let mut robots: Vec<Child> = (0..5).map(|i| robot(rid.as_str(), i, &listen)).collect();
    // Let the run get going, then kill robot 2 without warning.
    wait_running(&out);
    let _ = robots[2].kill();
    let _ = robots[2].wait();
    finish(coord, "coordinator".into(), T).expect_code(0);
    for (i, r) in robots.into_iter().enumerate().filter(|(i, _)| *i != 2) {
        finish(r, format!("robot {i}"), Duration::from_secs(30)).expect_code(0);
    }
    let m = metrics(&out);
    let f = &m["runtime"]["failures"][0];
    assert_eq!(f["robot"], 2, "{f}");
    assert_eq!(
        f["cause"], "its Zenoh link closed or its lease expired",
        "{f}"
    );
    // Seen through the token, not the 10 s deadline.
    assert!(f["detect_ms"].as_f64().unwrap() < 5000.0, "{f}");
    assert_eq!(m["membership"].as_array().map(|a| a.len() >= 2), Some(true));
}

/// A coordinator that dies leaves robots that brake and exit 6.
#[test]
fn robots_stop_when_the_zenoh_coordinator_dies() {
    let sc = long_scenario("self_organize_5.toml", 100_000);
    let out = temp_dir("zn-cd");
    let listen = endpoint();
    let rid = run_id("zncd");
    let mut coord = start(zenoh_run_as(&sc, &out, &listen, rid.as_str()).arg("--quiet"));
    let robots: Vec<Child> = (0..5).map(|i| robot(rid.as_str(), i, &listen)).collect();
    wait_running(&out);
    let _ = coord.kill();
    let _ = coord.wait();
    for (i, r) in robots.into_iter().enumerate() {
        let ran = finish(r, format!("robot {i}"), Duration::from_secs(30));
        ran.expect_code(6);
        assert!(ran.stderr.contains("braking"), "{ran}");
    }
}

/// `scripts/zenoh_netns.sh`: the coordinator and the robots in separate
/// network namespaces (so separate network stacks, as on separate hosts);
/// `Ok(None)` where namespaces are not available (not root).
fn netns(fault: &str) -> Option<serde_json::Value> {
    let r = run(
        Command::new(root().join("scripts/zenoh_netns.sh"))
            .args(["--no-build", "--fault", fault])
            .env("BIN_DIR", bin_dir()),
        T,
    );
    if r.code() == Some(77) {
        eprintln!(
            "skipped: network namespaces are not available here ({})",
            r.stderr.trim()
        );
        return None;
    }
    r.expect_code(0);
    let line = r.stdout.lines().last().expect("a JSON line");
    Some(serde_json::from_str(line).expect("JSON"))
}

#[test]
fn across_network_namespaces_the_digest_is_the_reference() {
    if let Some(row) = netns("none") {
        assert_eq!(row["digest"], row["reference_digest"], "{row}");
        assert_eq!(row["complete"], true, "{row}");
    }
}

#[test]
fn across_network_namespaces_a_killed_robot_is_seen_at_once() {
    if let Some(row) = netns("kill9") {
        let f = &row["failure"];
        assert_eq!(f["robot"], 2, "{row}");
        assert!(f["detect_ms"].as_f64().unwrap() < 1000.0, "{row}");
    }
}

#[test]
fn across_network_namespaces_a_cut_link_is_seen_at_the_lease() {
    if let Some(row) = netns("linkdown") {
        let f = &row["failure"];
        assert_eq!(f["robot"], 2, "{row}");
        // The lease is 1 s, the deadline 5 s: the lease comes first.
        let ms = f["detect_ms"].as_f64().unwrap();
        assert!((500.0..4000.0).contains(&ms), "{row}");
    }
}
