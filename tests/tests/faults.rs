//! Fault injection end to end: robots that die, hang, rejoin or lie, and a
//! coordinator that dies. Each fault run is checked against the reference
//! simulator replaying the same membership changes, bit for bit.

use e2e_tests::*;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(180);

fn reference(scenario: &Path, faults: &[&str]) -> serde_json::Value {
    reference_metrics(scenario, faults)
}

fn spawn_run(scenario: &Path, faults: &[&str], tag: &str) -> (serde_json::Value, ipc_types::RunId) {
    let out = temp_dir(tag);
    let rid = run_id(tag);
    let mut c = coordinator_run(scenario, &out, rid.as_str());
    c.arg("--spawn").arg("--no-trace").args(faults);
    run(&mut c, T).expect_code(0);
    (metrics(&out), rid)
}

fn regular_at_the_end(m: &serde_json::Value) {
    assert!(
        m["formation"]["final_side_cv"].as_f64().unwrap() < 0.02,
        "{:#}",
        m["formation"]
    );
    assert_eq!(m["collisions"]["robot_robot"], 0, "{:#}", m["collisions"]);
    assert_eq!(
        m["collisions"]["robot_obstacle"], 0,
        "{:#}",
        m["collisions"]
    );
}

#[test]
fn killed_robot_is_detected_and_the_survivors_form_a_square() {
    let sc = scenario("self_organize_5.toml");
    let faults = ["--kill", "2@800"];
    let (m, rid) = spawn_run(&sc, &faults, "k1");
    assert_eq!(m["trace_digest"], reference(&sc, &faults)["trace_digest"]);
    let f = &m["runtime"]["failures"][0];
    assert_eq!(f["robot"], 2);
    assert_eq!(f["tick"], 800);
    assert_eq!(f["detected_tick"], 800);
    // Detected while the tick's deadline (2000 ms) was still running.
    assert!(f["detect_ms"].as_f64().unwrap() < 2000.0, "{f}");
    assert!(f["reformation_ticks"].as_u64().is_some(), "{f}");
    assert_eq!(m["formation"]["final_members"], 4);
    regular_at_the_end(&m);
    assert_clean(&rid);
}

#[test]
fn kills_down_to_one_survivor_still_reach_the_goal() {
    let sc = scenario("narrow_passage.toml");
    let faults = [
        "--kill", "0@600", "--kill", "1@1800", "--kill", "3@3000", "--kill", "4@4200",
    ];
    let (m, rid) = spawn_run(&sc, &faults, "k4");
    assert_eq!(m["trace_digest"], reference(&sc, &faults)["trace_digest"]);
    assert_eq!(m["runtime"]["failures"].as_array().unwrap().len(), 4);
    assert_eq!(m["formation"]["final_members"], 1);
    assert_eq!(m["reached_goal"], true, "{m:#}");
    regular_at_the_end(&m);
    let members: Vec<u64> = m["membership"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["members"].as_u64().unwrap())
        .collect();
    assert_eq!(members, vec![5, 4, 3, 2, 1]);
    assert_clean(&rid);
}

#[test]
fn restarted_robot_rejoins_and_the_pentagon_comes_back() {
    let sc = scenario("self_organize_5.toml");
    let faults = ["--kill", "1@800", "--restart", "1@3000"];
    let (m, rid) = spawn_run(&sc, &faults, "rj");
    assert_eq!(m["trace_digest"], reference(&sc, &faults)["trace_digest"]);
    assert_eq!(m["runtime"]["rejoins"][0]["robot"], 1);
    assert_eq!(m["runtime"]["rejoins"][0]["tick"], 3000);
    // The restart is forked from the zygote too.
    assert_eq!(m["runtime"]["forked"], 6, "{:#}", m["runtime"]);
    assert_eq!(m["formation"]["final_members"], 5);
    let last = m["membership"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(last["members"], 5);
    assert!(last["reformation_ticks"].as_u64().is_some(), "{last}");
    regular_at_the_end(&m);
    assert_clean(&rid);
}

/// A zygote that is gone when a restart is due leaves the restart to an
/// exec of its own, and the run goes on as planned.
#[test]
fn a_restart_after_the_zygote_died_starts_the_robot_with_exec() {
    let sc = long_scenario("self_organize_5.toml", 60_000);
    let faults = ["--kill", "1@800", "--restart", "1@50000"];
    let out = temp_dir("zygdead");
    let rid = run_id("zd");
    let mut c = coordinator_run(&sc, &out, rid.as_str());
    c.arg("--spawn").arg("--no-trace").args(faults);
    let child = start(&mut c);
    // Once the five robots are up (forked), the zygote goes.
    let end = Instant::now() + Duration::from_secs(30);
    let zygote = loop {
        match zygote_pids(&rid).first() {
            Some(&pid) if robot_pids(&rid).len() == 5 => break pid,
            _ => {}
        }
        assert!(
            Instant::now() < end,
            "no zygote and five robots of run {rid} seen"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    // Not before robot 1's kill at tick 800: by then the coordinator has
    // read every answer of the zygote (ticks start once all have joined).
    // A zygote killed between a fork and its answer fails the run instead,
    // by design: the forked robot may live on.
    while robot_pids(&rid).len() == 5 {
        assert!(Instant::now() < end, "robot 1 of run {rid} not killed");
        std::thread::sleep(Duration::from_millis(5));
    }
    signal(zygote, libc::SIGKILL);
    let r = finish(child, "coordinator".into(), T);
    r.expect_code(0);
    assert!(r.stderr.contains("the robot zygote failed"), "{}", r.stderr);
    let m = metrics(&out);
    assert_eq!(m["trace_digest"], reference(&sc, &faults)["trace_digest"]);
    assert_eq!(m["runtime"]["rejoins"][0]["robot"], 1, "{:#}", m["runtime"]);
    // The five first robots were forked; the restart had an exec.
    assert_eq!(m["runtime"]["forked"], 5, "{:#}", m["runtime"]);
    assert_clean(&rid);
}

/// Each crash of a robot process uses up one entry of its report
/// blackboard (iceoryx2 keeps a crashed writer's entry taken): a robot id
/// killed three times takes a fresh entry at each restart and still rejoins.
#[test]
fn a_robot_killed_three_times_rejoins_each_time() {
    let sc = scenario("self_organize_5.toml");
    let faults = [
        "--kill",
        "1@300",
        "--restart",
        "1@600",
        "--kill",
        "1@900",
        "--restart",
        "1@1200",
        "--kill",
        "1@1500",
        "--restart",
        "1@1800",
    ];
    let (m, rid) = spawn_run(&sc, &faults, "k3");
    assert_eq!(m["trace_digest"], reference(&sc, &faults)["trace_digest"]);
    let rejoins: Vec<u64> = m["runtime"]["rejoins"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["tick"].as_u64().unwrap())
        .collect();
    assert_eq!(rejoins, vec![600, 1200, 1800]);
    assert_eq!(m["runtime"]["failures"].as_array().unwrap().len(), 3);
    assert_eq!(m["formation"]["final_members"], 5);
    regular_at_the_end(&m);
    assert_clean(&rid);
}

/// A robot id rejoins after any number of crashes: 20 processes of robot 1
/// are SIGKILLed (more than the report service's slack of publishers, so
/// the dead ones' ports must be freed for the next), and the 21st joins,
/// runs, and ends with the run. Each is killed once it is admitted, not
/// once its hello is out: a process killed while its hello waits behind
/// its predecessor's removal may never be seen, and then it neither
/// rejoins nor fails. (`--restart` plans stop at 15 restarts per robot, so
/// the processes are started and killed from outside here.)
#[test]
fn a_robot_id_rejoins_after_twenty_crashes() {
    let sc = long_scenario("self_organize_5.toml", 10_000_000);
    let out = temp_dir("k20");
    let rid = run_id("k20");
    let coord = waiting_coordinator(&sc, &out, &rid, &[]);
    let others: Vec<Child> = [0, 2, 3, 4]
        .iter()
        .map(|&i| robot(&rid, i, "robot-agent"))
        .collect();
    let robot_one = |log: &Path| {
        Command::new(bin("robot-agent"))
            .args(["--run-id", rid.as_str(), "--id", "1"])
            .env("RUST_LOG", "info")
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap()
    };
    let admitted = |c: &mut Child, log: &Path, k: usize| {
        let end = Instant::now() + Duration::from_secs(30);
        while !std::fs::read_to_string(log)
            .unwrap_or_default()
            .contains("admitted")
        {
            assert!(
                Instant::now() < end,
                "process {k} of robot 1 was not admitted"
            );
            assert!(
                c.try_wait().unwrap().is_none(),
                "process {k} of robot 1 exited: {}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    for k in 0..20 {
        let log = out.join(format!("robot-1-{k}.log"));
        let mut c = robot_one(&log);
        admitted(&mut c, &log, k);
        c.kill().unwrap();
        c.wait().unwrap();
    }
    let last = out.join("robot-1-20.log");
    let mut c = robot_one(&last);
    admitted(&mut c, &last, 20);
    // It is a member again: it steps until the run ends on SIGINT.
    std::thread::sleep(Duration::from_millis(500));
    assert!(c.try_wait().unwrap().is_none(), "the 21st process exited");
    signal(coord.id(), libc::SIGINT);
    let ran = finish(coord, "coordinator".into(), T);
    ran.expect_code(130);
    let rejoins = ran.stderr.matches("robot rejoined").count();
    assert_eq!(rejoins, 20, "every process after the first rejoined: {ran}");
    finish(c, "robot 1".into(), Duration::from_secs(60)).expect_code(0);
    for (i, o) in others.into_iter().enumerate() {
        finish(o, format!("robot {i}"), Duration::from_secs(60)).expect_code(0);
    }
    let said = std::fs::read_to_string(&last).unwrap();
    assert!(
        said.contains("joined") && said.contains("admitted"),
        "{said}"
    );
    assert_clean(&rid);
}

/// Starts a coordinator waiting for robots (not spawning them).
fn waiting_coordinator(
    scenario: &Path,
    out: &Path,
    rid: &ipc_types::RunId,
    extra: &[&str],
) -> Child {
    let ready = out.join(".ready");
    let child = start(
        coordinator_run(scenario, out, rid.as_str())
            .arg("--ready-file")
            .arg(&ready)
            .args(extra),
    );
    let end = Instant::now() + Duration::from_secs(60);
    while !ready.exists() {
        assert!(Instant::now() < end, "coordinator did not come up");
        std::thread::sleep(Duration::from_millis(10));
    }
    child
}

fn robot(rid: &ipc_types::RunId, id: u32, binary: &str) -> Child {
    start(
        Command::new(bin(binary))
            .args(["--run-id", rid.as_str(), "--id", &id.to_string()])
            .env("FAULT_TICK", "50")
            .env("FAULT_HANG_MS", "1500"),
    )
}

/// One robot misbehaves at tick 50; the others are ordinary robot-agents.
fn run_with_fixture(fixture: &str, extra: &[&str]) -> (serde_json::Value, Ran) {
    let sc = scenario("self_organize_5.toml");
    let out = temp_dir(fixture);
    let rid = run_id(&fixture[..3]);
    let coord = waiting_coordinator(&sc, &out, &rid, extra);
    let others: Vec<Child> = [0, 1, 2, 4]
        .iter()
        .map(|&i| robot(&rid, i, "robot-agent"))
        .collect();
    let bad = robot(&rid, 3, fixture);
    let c = finish(coord, "coordinator".into(), T);
    c.expect_code(0);
    let bad = finish(bad, fixture.into(), Duration::from_secs(60));
    for (i, o) in others.into_iter().enumerate() {
        finish(o, format!("robot {i}"), Duration::from_secs(60)).expect_code(0);
    }
    let m = metrics(&out);
    // Removing robot 3 after tick 50 is exactly what the reference does with --kill 3@50.
    assert_eq!(
        m["trace_digest"],
        reference(&sc, &["--kill", "3@50"])["trace_digest"],
        "{fixture}"
    );
    let f = &m["runtime"]["failures"][0];
    assert_eq!(f["robot"], 3, "{fixture}: {f}");
    assert_eq!(f["detected_tick"], 50, "{fixture}: {f}");
    regular_at_the_end(&m);
    assert_clean(&rid);
    (f.clone(), bad)
}

#[test]
fn lying_robots_are_rejected_and_quarantined() {
    for (fixture, why) in [
        ("nan_report", "non-finite"),
        ("wrong_tick_report", "for tick 56 during tick 50"),
        ("impostor_report", "claims to be robot 4"),
        ("teleport_report", "position jumped"),
    ] {
        let (f, bad) = run_with_fixture(fixture, &[]);
        assert!(f["cause"].as_str().unwrap().contains(why), "{fixture}: {f}");
        // The liar sees itself removed and exits with its documented code.
        assert_eq!(bad.code(), Some(7), "{bad}");
        assert!(bad.stderr.contains("no longer a member"), "{bad}");
    }
}

#[test]
fn crashing_robot_is_detected() {
    let (f, bad) = run_with_fixture("crash_at_tick", &[]);
    assert_eq!(bad.code(), Some(101), "{bad}");
    assert!(
        f["cause"].as_str().unwrap().contains("died")
            || f["cause"].as_str().unwrap().contains("deadline"),
        "{f}"
    );
}

#[test]
fn hanging_robot_misses_its_deadline_and_its_stale_report_is_refused() {
    let (f, bad) = run_with_fixture("hang_at_tick", &["--deadline-ms", "300"]);
    assert!(
        f["cause"].as_str().unwrap().contains("300 ms deadline"),
        "{f}"
    );
    let ms = f["detect_ms"].as_f64().unwrap();
    assert!(ms >= 300.0, "{f}");
    // It woke after 1.5 s, found itself removed, and said so.
    assert_eq!(bad.code(), Some(7), "{bad}");
}

/// Robots the coordinator spawned wait for ticks without a timeout (their
/// parent's death is signalled to them instead): SIGKILLed, the coordinator
/// leaves none of them waiting, each notices within its 1 s timeout plus a
/// liveness check, and the last one cleans the run up.
#[test]
fn spawned_robots_stop_when_the_coordinator_dies() {
    let sc = long_scenario("self_organize_5.toml", 10_000_000);
    let out = temp_dir("sdeath");
    let rid = run_id("sd");
    let ready = out.join(".ready");
    let coord = start(
        coordinator_run(&sc, &out, rid.as_str())
            .arg("--spawn")
            .arg("--ready-file")
            .arg(&ready),
    );
    let end = Instant::now() + Duration::from_secs(60);
    while robot_pids(&rid).len() < 5 {
        assert!(Instant::now() < end, "the robots did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    // Ticking for a while: every robot is waiting untimed between ticks.
    std::thread::sleep(Duration::from_millis(1500));
    signal(coord.id(), libc::SIGKILL);
    let killed_at = Instant::now();
    let _ = finish(coord, "coordinator".into(), Duration::from_secs(30));
    while !robot_pids(&rid).is_empty() {
        assert!(
            killed_at.elapsed() < Duration::from_secs(10),
            "robots {:?} still run {:?} after the coordinator died",
            robot_pids(&rid),
            killed_at.elapsed()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let end = Instant::now() + Duration::from_secs(10);
    while !ipc_types::list_run_leftovers(&rid)
        .unwrap_or_default()
        .is_empty()
    {
        assert!(Instant::now() < end, "the last robot did not clean up");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_clean(&rid);
}

#[test]
fn robots_stop_when_the_coordinator_dies_and_the_id_can_be_reused() {
    let sc = long_scenario("narrow_passage.toml", 10_000_000);
    let out = temp_dir("cdeath");
    let rid = run_id("cd");
    let coord = waiting_coordinator(&sc, &out, &rid, &[]);
    let robots: Vec<Child> = (0..5).map(|i| robot(&rid, i, "robot-agent")).collect();
    // Let it tick for a while (it would run for minutes), past its first
    // checkpoint (a second after the robots joined).
    std::thread::sleep(Duration::from_millis(2500));
    signal(coord.id(), libc::SIGKILL);
    let killed_at = Instant::now();
    let _ = finish(coord, "coordinator".into(), Duration::from_secs(30));
    for (i, r) in robots.into_iter().enumerate() {
        let r = finish(r, format!("robot {i}"), Duration::from_secs(30));
        assert_eq!(r.code(), Some(6), "{r}");
        assert!(r.stderr.contains("coordinator lost; braking from"), "{r}");
    }
    // Every robot noticed within the bound: its 1 s timeout plus a liveness check.
    assert!(
        killed_at.elapsed() < Duration::from_secs(10),
        "{:?}",
        killed_at.elapsed()
    );
    assert_clean(&rid);
    // What it measured up to its last checkpoint survived it.
    let m = metrics(&out);
    assert_eq!(m["complete"], false, "{m:#}");
    let ticks = m["ticks"].as_u64().unwrap();
    assert!(ticks > 0, "{m:#}");
    // With the runtime's figures up to that checkpoint: every robot's
    // reports and a latency for the ticks so far.
    let rt = &m["runtime"];
    assert_eq!(rt["run_id"], rid.as_str(), "{m:#}");
    let reports = rt["reports"].as_object().expect("reports");
    assert_eq!(reports.len(), 5, "{rt:#}");
    for (id, n) in reports {
        assert!(n.as_u64().unwrap() > 0, "robot {id}: {rt:#}");
    }
    assert!(
        rt["tick_latency_us"]["max"].as_f64().unwrap() > 0.0,
        "{rt:#}"
    );
    // The same id runs again.
    let out2 = temp_dir("cdeath2");
    run(
        coordinator_run(&scenario("self_organize_5.toml"), &out2, rid.as_str()).arg("--spawn"),
        T,
    )
    .expect_code(0);
    assert_clean(&rid);
}

#[test]
fn a_second_robot_with_a_live_id_is_refused() {
    let sc = scenario("self_organize_5.toml");
    let out = temp_dir("dup");
    let rid = run_id("du");
    let coord = waiting_coordinator(&sc, &out, &rid, &["--join-timeout-s", "30"]);
    let first = robot(&rid, 0, "robot-agent");
    std::thread::sleep(Duration::from_millis(300));
    let second = run(
        Command::new(bin("robot-agent")).args(["--run-id", rid.as_str(), "--id", "0"]),
        Duration::from_secs(60),
    );
    second.expect_code(5);
    assert!(second.stderr.contains("already taken"), "{second}");
    let others: Vec<Child> = (1..5).map(|i| robot(&rid, i, "robot-agent")).collect();
    finish(coord, "coordinator".into(), T).expect_code(0);
    finish(first, "first".into(), Duration::from_secs(60)).expect_code(0);
    for o in others {
        finish(o, "robot".into(), Duration::from_secs(60)).expect_code(0);
    }
    assert_clean(&rid);
}

#[test]
fn kill_needs_spawn_and_a_valid_schedule() {
    let sc = scenario("self_organize_5.toml");
    let sc = sc.to_str().unwrap();
    for (args, needle) in [
        (
            vec!["run", sc, "--out", "/tmp/fpf-x", "--kill", "1@10"],
            "--kill needs --spawn",
        ),
        (
            vec![
                "run",
                sc,
                "--out",
                "/tmp/fpf-x",
                "--spawn",
                "--kill",
                "9@10",
            ],
            "outside the scenario",
        ),
        (
            vec![
                "run",
                sc,
                "--out",
                "/tmp/fpf-x",
                "--spawn",
                "--kill",
                "one@10",
            ],
            "not a whole number",
        ),
        (
            vec!["simulate", sc, "--out", "/tmp/fpf-x", "--restart", "1@10"],
            "not killed before tick 10",
        ),
        (
            vec![
                "simulate",
                sc,
                "--out",
                "/tmp/fpf-x",
                "--kill",
                "1@10",
                "--kill",
                "1@20",
            ],
            "killed twice without a --restart",
        ),
    ] {
        let r = run(
            Command::new(bin("coordinator")).args(&args),
            Duration::from_secs(60),
        );
        r.expect_code(2);
        assert!(r.stderr.contains(needle), "{args:?}: {r}");
    }
}

#[test]
fn a_run_id_in_use_by_a_live_coordinator_is_refused() {
    let sc = scenario("self_organize_5.toml");
    let out = temp_dir("inuse");
    let rid = run_id("iu");
    let first = waiting_coordinator(&sc, &out, &rid, &["--join-timeout-s", "30"]);
    let out2 = temp_dir("inuse2");
    let second = run(
        Command::new(bin("coordinator"))
            .arg("run")
            .arg(&sc)
            .arg("--out")
            .arg(&out2)
            .arg("--run-id")
            .arg(rid.as_str())
            .arg("--spawn"),
        Duration::from_secs(60),
    );
    second.expect_code(5);
    assert!(
        second.stderr.contains("in use by a live coordinator"),
        "{second}"
    );
    signal(first.id(), libc::SIGTERM);
    finish(first, "first coordinator".into(), Duration::from_secs(60)).expect_code(143);
    assert_clean(&rid);
}

#[test]
fn a_run_whose_robots_are_all_lost_stops_at_once_with_exit_10() {
    let sc = scenario("self_organize_5.toml");
    let kills: Vec<String> = (0..5).map(|i| format!("{i}@{}", 100 + 10 * i)).collect();
    let mut args = vec![];
    for k in &kills {
        args.push("--kill");
        args.push(k.as_str());
    }
    for cmd in ["simulate", "run"] {
        let out = temp_dir("nomem");
        let rid = run_id("nomem");
        let mut c = Command::new(bin("coordinator"));
        c.arg(cmd)
            .arg(&sc)
            .arg("--out")
            .arg(&out)
            .arg("--no-trace")
            .args(&args);
        if cmd == "run" {
            c.arg("--spawn").arg("--run-id").arg(rid.as_str());
        }
        run(&mut c, T).expect_code(10);
        let m = metrics(&out);
        assert_eq!(m["stop_reason"], "no_members", "{cmd}: {m:#}");
        // The last robot dies when tick 140 begins; the run stops at 141.
        assert_eq!(m["ticks"], 141, "{cmd}");
        if cmd == "run" {
            assert_clean(&rid);
        }
    }
}

#[test]
fn a_scheduled_restart_is_not_dropped_when_the_run_settles_first() {
    // Four robots settle long before tick 12000; the run waits for the
    // restart, takes robot 1 back and settles as a pentagon.
    let sc = scenario("self_organize_5.toml");
    let m = reference(&sc, &["--kill", "1@800", "--restart", "1@12000"]);
    assert_eq!(m["stop_reason"], "settled", "{m:#}");
    assert!(m["ticks"].as_u64().unwrap() > 12000, "{m:#}");
    assert_eq!(m["formation"]["final_members"], 5);
}
