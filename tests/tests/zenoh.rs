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

/// A second process under a robot id already in the run, as from another
/// host where no file lock can see the first: it is refused (exit 5, the
/// id named) and the run goes on with the first to the end.
#[test]
fn a_duplicate_robot_id_from_another_host_is_refused() {
    // Long enough (seconds over Zenoh) that the twin comes while it runs.
    let sc = long_scenario("self_organize_5.toml", 20_000);
    let out = temp_dir("zn-dup");
    let listen = endpoint();
    let rid = run_id("znd");
    let coord = start(&mut zenoh_run_as(&sc, &out, &listen, rid.as_str()));
    let robots: Vec<Child> = (0..5).map(|i| robot(rid.as_str(), i, &listen)).collect();
    wait_running(&out);
    let twin = finish(
        robot(rid.as_str(), 3, &listen),
        "robot 3 again".into(),
        Duration::from_secs(30),
    );
    twin.expect_code(5);
    assert!(
        twin.stderr.contains("robot id 3 is already taken"),
        "{twin}"
    );
    finish(coord, "coordinator".into(), T).expect_code(0);
    for (i, r) in robots.into_iter().enumerate() {
        finish(r, format!("robot {i}"), Duration::from_secs(30)).expect_code(0);
    }
    let m = metrics(&out);
    assert_eq!(
        m["runtime"]["failures"].as_array().map(Vec::len),
        Some(0),
        "{m}"
    );
    assert_eq!(m["ticks"], 20_000);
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
    // A fault needs a run that outlasts it (2 s in, then re-formation), not
    // the script's 120 000-tick default, which a loaded machine takes
    // minutes over.
    let held = long_scenario("self_organize_5.toml", 30_000);
    let mut cmd = Command::new(root().join("scripts/zenoh_netns.sh"));
    cmd.args(["--no-build", "--fault", fault])
        .env("BIN_DIR", bin_dir());
    if fault != "none" {
        cmd.arg("--scenario").arg(&*held);
    }
    let r = run(&mut cmd, T);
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

/// `scripts/launch_hosts.sh SCENARIO OUT --hosts 3` started in the background.
fn launch_hosts(sc: &std::path::Path, out: &std::path::Path, more: &[&str]) -> Child {
    start(
        Command::new(root().join("scripts/launch_hosts.sh"))
            .arg(sc)
            .arg(out)
            .args(["--hosts", "3"])
            .args(more)
            .args(["--", "--no-plots", "--quiet"])
            .env("BIN_DIR", bin_dir()),
    )
}

/// Ends a process group on drop: a failing test leaves no launcher running.
struct Group(i32);

impl Drop for Group {
    fn drop(&mut self) {
        // SAFETY: a signal to a process group this test started.
        unsafe { libc::killpg(self.0, libc::SIGTERM) };
    }
}

fn pids_json(out: &std::path::Path) -> serde_json::Value {
    let t = Instant::now();
    let path = out.join("pids.json");
    while !path.is_file() {
        assert!(t.elapsed() < Duration::from_secs(60), "no pids.json");
        std::thread::sleep(Duration::from_millis(20));
    }
    serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("JSON")
}

/// What a process sees: its network namespace and its /dev/shm mount.
fn seen_by(pid: u64) -> (String, Option<String>) {
    let net = std::fs::read_link(format!("/proc/{pid}/ns/net")).expect("ns link");
    let mounts = std::fs::read_to_string(format!("/proc/{pid}/mountinfo")).expect("mountinfo");
    let shm = mounts
        .lines()
        // The last mount on /dev/shm is the one the process sees.
        .rfind(|l| l.split(' ').nth(4) == Some("/dev/shm"))
        .map(|l| l.split(" - ").nth(1).unwrap_or("").to_owned());
    (net.display().to_string(), shm)
}

/// Each robot runs in the network namespace of the host pids.json names,
/// none in the coordinator's, and each sees a /dev/shm of its own; the run
/// ends on Ctrl-C with its outputs.
#[test]
fn launch_hosts_puts_each_robot_on_its_host_with_no_shared_memory_between() {
    let sc = long_scenario("self_organize_5.toml", 10_000_000);
    let out = temp_dir("zn-hosts");
    let launcher = launch_hosts(&sc, &out, &[]);
    let _group = Group(launcher.id() as i32);
    let p = pids_json(&out);
    if p["isolation"] != "netns" {
        eprintln!("skipped: network namespaces are not available here");
        finish(launcher, "launch_hosts.sh".into(), T);
        return;
    }
    wait_running(&out.join("run"));
    let coord = seen_by(p["coordinator"].as_u64().unwrap());
    let mut per_host = std::collections::BTreeMap::new();
    for id in 0..5 {
        let pid = p["robots"][id.to_string()].as_u64().unwrap();
        let host = p["robot_host"][id.to_string()].as_str().unwrap().to_owned();
        let (net, shm) = seen_by(pid);
        assert_ne!(net, coord.0, "robot {id} shares the coordinator's network");
        assert!(
            shm.as_deref()
                .is_some_and(|m| m.starts_with("tmpfs fpf-host")),
            "robot {id}'s /dev/shm is {shm:?}"
        );
        let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).unwrap();
        assert_eq!(
            comm.trim(),
            "robot-agent",
            "pids.json names the robot itself"
        );
        per_host.entry(host).or_insert_with(Vec::new).push(net);
    }
    assert_eq!(per_host.len(), 3, "{p}");
    for nets in per_host.values() {
        assert!(nets.windows(2).all(|w| w[0] == w[1]), "{per_host:?}");
    }
    let nets: std::collections::BTreeSet<_> = per_host.values().map(|v| &v[0]).collect();
    assert_eq!(nets.len(), 3, "the hosts share a network: {per_host:?}");
    // SAFETY: a signal to the child this test started.
    unsafe { libc::kill(launcher.id() as i32, libc::SIGINT) };
    let ran = finish(launcher, "launch_hosts.sh".into(), T);
    assert_eq!(ran.code(), Some(130), "{ran}");
    assert!(metrics(&out.join("run"))["ticks"].as_u64().unwrap() > 0);
}

/// `--loopback` (what it falls back to without namespaces): the same
/// digest as the reference, robots on loopback.
#[test]
fn launch_hosts_on_loopback_matches_the_reference() {
    let sc = scenario("narrow_passage.toml");
    let out = temp_dir("zn-loop");
    let ran = finish(
        launch_hosts(&sc, &out, &["--loopback"]),
        "launch_hosts.sh --loopback".into(),
        T,
    );
    ran.expect_code(0);
    assert!(ran.stderr.contains("loopback"), "{ran}");
    assert!(
        ran.stderr
            .contains("coordinator exit 0, robots' exits 0 0 0 0 0; outputs in"),
        "{ran}"
    );
    let p = pids_json(&out);
    assert_eq!(p["isolation"], "loopback");
    assert_eq!(p["hosts"]["host2"]["robots"], serde_json::json!([2]));
    assert_eq!(
        metrics(&out.join("run"))["trace_digest"],
        reference_metrics(&sc, &[])["trace_digest"]
    );
    let exits: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("robot_exits.json")).unwrap())
            .unwrap();
    for id in 0..5 {
        assert_eq!(exits[id.to_string()]["exit"], 0, "{exits}");
    }
}

/// `--zenoh-config` reaches the router: the shipped access-control file
/// lets the run through with the reference's digest, and the same file
/// allowing other keys only keeps every robot out (exit 4).
#[test]
fn the_zenoh_config_is_applied_access_control_allows_and_denies() {
    let sc = scenario("narrow_passage.toml");
    let acl = root().join("docs/zenoh/acl-router.json5");
    let out = temp_dir("zn-acl");
    run(
        zenoh_run(&sc, &out, &endpoint())
            .arg("--spawn")
            .arg("--zenoh-config")
            .arg(&acl),
        T,
    )
    .expect_code(0);
    assert_eq!(
        metrics(&out)["trace_digest"],
        simulate(&sc, &[])["trace_digest"]
    );
    let text = std::fs::read_to_string(&acl).expect("read the ACL");
    assert!(text.contains(r#"key_exprs: ["fpf/**"]"#), "{text}");
    let deny = TempFile::new("zn-deny", "acl.json5");
    std::fs::write(&deny, text.replace(r#"["fpf/**"]"#, r#"["other/**"]"#)).expect("write");
    let out = temp_dir("zn-acl-deny");
    let ran = run(
        zenoh_run(&sc, &out, &endpoint())
            .args(["--spawn", "--join-timeout-s", "3", "--zenoh-config"])
            .arg(&*deny),
        T,
    );
    ran.expect_code(4);
    assert!(ran.stderr.contains("did not join"), "{ran}");
}

/// A TLS endpoint on a build without the `tls` feature (the default) is
/// refused at once with the flag and the fix named (exit 2), on both ends;
/// so is an endpoint of no protocol.
#[test]
fn an_endpoint_this_build_cannot_use_is_refused_with_the_fix() {
    let sc = scenario("narrow_passage.toml");
    let out = temp_dir("zn-tls");
    let ran = run(zenoh_run(&sc, &out, "tls/127.0.0.1:7999").arg("--spawn"), T);
    ran.expect_code(2);
    assert!(
        ran.stderr
            .contains("--listen tls/127.0.0.1:7999: this build has no TLS")
            && ran
                .stderr
                .contains("--features coordinator/tls,robot-agent/tls"),
        "{ran}"
    );
    let ran = run(
        Command::new(bin("robot-agent"))
            .args(["--run-id", "x", "--id", "0", "--transport", "zenoh"])
            .args(["--connect", "127.0.0.1:7447"]),
        T,
    );
    ran.expect_code(2);
    assert!(
        ran.stderr
            .contains("--connect 127.0.0.1:7447: give tcp/HOST:PORT"),
        "{ran}"
    );
}
