//! End-to-end: the multi-process runtime against the reference simulator.

use e2e_tests::*;
use std::process::Command;
use std::time::Duration;

const T: Duration = Duration::from_secs(180);

fn assert_run_ok(out: &std::path::Path, reference: &str, robots: usize) -> serde_json::Value {
    let m = metrics(out);
    assert_eq!(
        m["trace_digest"].as_str(),
        Some(reference),
        "digest differs from simulate's: {m:#}"
    );
    let rt = &m["runtime"];
    assert_eq!(
        rt["failures"].as_array().map(|a| a.len()),
        Some(0),
        "{rt:#}"
    );
    assert_eq!(rt["reports"].as_object().map(|o| o.len()), Some(robots));
    assert!(rt["tick_latency_us"]["p50"].as_f64().unwrap() > 0.0);
    for field in ["join_s", "tick_latency_us"] {
        assert!(!rt[field].is_null(), "runtime.{field} missing");
    }
    m
}

/// How many robots logged (at `info`) taking their announcement from the
/// zygote, and how many from the announce service.
fn announcements_from(stderr: &str) -> (usize, usize) {
    let count = |from: &str| {
        stderr
            .lines()
            .filter(|l| l.contains("announcement") && l.contains(from))
            .count()
    };
    (count("from=\"the zygote\""), count("from=\"fpf/announce\""))
}

/// The zygote moved its text onto huge pages where the kernel has them
/// (transparent huge pages neither missing nor `never`), and logged what
/// it did (at `info`).
fn assert_text_on_huge_pages(stderr: &str) {
    let thp =
        std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled").unwrap_or_default();
    let moved = stderr
        .lines()
        .find(|l| l.contains("zygote text on huge pages"));
    if thp.is_empty() || thp.contains("[never]") {
        let kept = stderr.lines().any(|l| l.contains("zygote text stays"));
        assert!(
            moved.is_some() || kept,
            "no word on the zygote's text: {stderr}"
        );
        return;
    }
    let line = moved.unwrap_or_else(|| panic!("THP is {thp:?}, text not moved: {stderr}"));
    let at = line.find("bytes=").expect("bytes") + "bytes=".len();
    let bytes: usize = line[at..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(bytes >= 2 << 20, "{line}");
}

#[test]
fn narrow_passage_spawned_matches_simulate_bit_for_bit() {
    let sc = scenario("narrow_passage.toml");
    let reference = reference_digest(&sc);
    let out = temp_dir("np");
    let rid = run_id("np");
    let r = run(
        coordinator_run(&sc, &out, rid.as_str())
            .arg("--spawn")
            .env("RUST_LOG", "info"),
        T,
    );
    r.expect_code(0);
    let m = assert_run_ok(&out, &reference, 5);
    assert_eq!(m["reached_goal"], true);
    assert_eq!(m["collisions"]["robot_robot"], 0);
    for (id, code) in m["runtime"]["robot_exit_codes"].as_object().unwrap() {
        assert_eq!(code, 0, "robot {id} exit code");
    }
    // Forked from the robot zygote, each its own process; the zygote
    // ends with the run.
    assert_eq!(m["runtime"]["forked"], 5, "{:#}", m["runtime"]);
    assert_eq!(zygote_pids(&rid), Vec::<u32>::new());
    // Each took the zygote's announcement, none the announce service.
    assert_eq!(announcements_from(&r.stderr), (5, 0), "{r}");
    assert_text_on_huge_pages(&r.stderr);
    assert!(out.join("trace.csv").is_file() && out.join("ticks.csv").is_file());
    assert_clean(&rid);
}

#[test]
fn robots_started_with_an_exec_of_their_own_run_the_same_trajectory() {
    let sc = scenario("narrow_passage.toml");
    let reference = reference_digest(&sc);
    let out = temp_dir("npexec");
    let rid = run_id("npx");
    let r = run(
        coordinator_run(&sc, &out, rid.as_str())
            .args(["--spawn", "--spawn-exec"])
            .env("RUST_LOG", "info"),
        T,
    );
    r.expect_code(0);
    let m = assert_run_ok(&out, &reference, 5);
    assert_eq!(m["runtime"]["forked"], 0, "{:#}", m["runtime"]);
    assert_eq!(announcements_from(&r.stderr), (0, 5), "{r}");
    assert_eq!(m["runtime"]["spawned"], 5);
    assert_clean(&rid);
}

/// A `--robot-bin` that runs the real robot-agent, except as a zygote
/// (`--zygote`), where it runs `zygote` (shell) instead: a robot binary of
/// another version, or a broken one.
fn robot_bin_with_zygote(dir: &TempDir, zygote: &str) -> std::path::PathBuf {
    let wrapper = dir.path().join("robot-agent-wrapped");
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/sh\ncase \"$*\" in *--zygote*)\n{zygote}\nexit 0;;\nesac\nexec '{}' \"$@\"\n",
            bin("robot-agent").display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).unwrap();
    wrapper
}

/// A fake zygote (shell) that is ready in this protocol and answers every
/// `start` with `answer`. The scenario's text ends without a newline, so
/// the first `start` arrives on its last line.
fn zygote_answering(answer: &str) -> String {
    format!(
        "echo \"ready {} $$\"; while read -r l; do case \"$l\" in *\"start \"[0-9]*) echo '{answer}';; esac; done",
        ipc_types::zygote::ZYGOTE_PROTOCOL
    )
}

/// Runs the narrow passage with robots whose zygote runs `zygote`; each
/// must then have started with an exec of its own, on the reference's
/// trajectory, after a warning with each of `warnings` in it.
fn assert_exec_instead(tag: &str, zygote: &str, warnings: &[&str]) {
    let bins = temp_dir(&format!("{tag}bin"));
    let robot_bin = robot_bin_with_zygote(&bins, zygote);
    let sc = scenario("narrow_passage.toml");
    let reference = reference_digest(&sc);
    let out = temp_dir(tag);
    let rid = run_id(tag);
    let r = run(
        coordinator_run(&sc, &out, rid.as_str())
            .args(["--spawn", "--robot-bin"])
            .arg(&robot_bin),
        T,
    );
    r.expect_code(0);
    for w in warnings {
        assert!(r.stderr.contains(w), "no `{w}` in: {}", r.stderr);
    }
    let m = assert_run_ok(&out, &reference, 5);
    assert_eq!(m["runtime"]["forked"], 0, "{:#}", m["runtime"]);
    assert_eq!(m["runtime"]["spawned"], 5, "{:#}", m["runtime"]);
    assert_clean(&rid);
}

#[test]
fn a_robot_binary_without_a_zygote_is_started_with_exec_instead() {
    // A robot-agent that refuses --zygote, and runs as usual otherwise.
    let refuses = "echo 'no zygote here' >&2; exit 2";
    assert_exec_instead("nzy", refuses, &["no robot zygote"]);
}

#[test]
fn a_zygote_of_another_protocol_is_not_used() {
    // It answers `ready` in protocol 99 (and nothing after).
    let other = "echo \"ready 99 $$\"; while read -r l; do :; done";
    assert_exec_instead("zy99", other, &["no robot zygote", "zygote protocol 99"]);
}

#[test]
fn a_zygote_that_refuses_a_robot_leaves_it_and_the_rest_to_an_exec() {
    // Ready in this protocol; then it cannot fork (`error`) at every start.
    let refuses = zygote_answering("error fork: out of memory");
    let warning = "every robot from now on starts with its own exec";
    assert_exec_instead("zyno", &refuses, &[warning, "out of memory"]);
}

#[test]
fn a_zygote_that_answers_a_start_with_another_robots_pid_fails_the_run() {
    // Asked for robot 0, it claims to have started robot 999 (with a pid
    // that could be a robot's): the robot may exist, so the run ends
    // instead of starting a second process of the same id, and says how
    // to avoid the zygote.
    let bins = temp_dir("zygbadbin");
    let lies = zygote_answering("started 999 4242");
    let wrapper = robot_bin_with_zygote(&bins, &lies);
    let sc = scenario("narrow_passage.toml");
    let out = temp_dir("zybad");
    let rid = run_id("zybad");
    let r = run(
        coordinator_run(&sc, &out, rid.as_str())
            .args(["--spawn", "--robot-bin"])
            .arg(&wrapper),
        T,
    );
    r.expect_code(ipc_types::exit::coordinator::IPC);
    assert!(
        r.stderr
            .contains("the robot zygote failed to start robot 0")
            && r.stderr.contains("expected `started 0`")
            && r.stderr.contains("--spawn-exec"),
        "{}",
        r.stderr
    );
    assert_eq!(robot_pids(&rid), Vec::<u32>::new());
    assert_clean(&rid);
}

#[test]
fn self_organisation_through_launch_script_matches_simulate() {
    let sc = scenario("self_organize_10.toml");
    let reference = reference_digest(&sc);
    let out = temp_dir("launch");
    let rid = run_id("ln");
    let r = run_script(&sc, &out, &rid);
    r.expect_code(0);
    assert_run_ok(&out, &reference, 10);
    let pids: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("pids.json")).unwrap()).unwrap();
    assert!(pids["coordinator"].as_u64().unwrap() > 0);
    let robots = pids["robots"].as_object().unwrap();
    assert_eq!(robots.len(), 10);
    for pid in robots.values() {
        // Every robot process has exited.
        let alive = std::path::Path::new(&format!("/proc/{}", pid.as_u64().unwrap())).exists();
        assert!(!alive, "robot {pid} still running");
    }
    assert_clean(&rid);
}

fn run_script(sc: &std::path::Path, out: &std::path::Path, run: &ipc_types::RunId) -> Ran {
    let mut c = Command::new(root().join("scripts/launch.sh"));
    c.arg(sc)
        .arg(out)
        .env("RUN_ID", run.as_str())
        .env("BIN_DIR", bin_dir());
    e2e_tests::run(&mut c, T)
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let a_sc = scenario("narrow_passage.toml");
    let b_sc = scenario("self_organize_5.toml");
    let (ra, rb) = (reference_digest(&a_sc), reference_digest(&b_sc));
    let (oa, ob) = (temp_dir("a"), temp_dir("b"));
    let (ia, ib) = (run_id("a"), run_id("b"));
    let ca = start(coordinator_run(&a_sc, &oa, ia.as_str()).arg("--spawn"));
    let cb = start(coordinator_run(&b_sc, &ob, ib.as_str()).arg("--spawn"));
    finish(ca, "run a".into(), T).expect_code(0);
    finish(cb, "run b".into(), T).expect_code(0);
    assert_run_ok(&oa, &ra, 5);
    assert_run_ok(&ob, &rb, 5);
    assert_clean(&ia);
    assert_clean(&ib);
}

#[test]
fn sixty_four_robot_processes_match_simulate() {
    let sc = scenario("swarm_64.toml");
    let reference = reference_digest(&sc);
    let out = temp_dir("swarm");
    let rid = run_id("sw");
    run(
        coordinator_run(&sc, &out, rid.as_str())
            .arg("--spawn")
            .arg("--no-trace"),
        T,
    )
    .expect_code(0);
    let m = assert_run_ok(&out, &reference, 64);
    assert_eq!(m["runtime"]["spawned"], 64);
    assert_eq!(m["runtime"]["notify_shortfalls"], 0);
    assert_clean(&rid);
}

#[test]
fn both_wake_paths_match_the_grid_reference_with_a_cut_off() {
    // The stress scenario has a robot-robot cut-off: the reference sums over
    // a neighbour grid, each robot process over a pre-filtered scan of the
    // snapshot; both wake-up paths must give the reference's bits.
    let sc = scenario("stress/stress_64.toml");
    let reference = reference_digest(&sc);
    for wake in ["futex", "events"] {
        let out = temp_dir(&format!("wake_{wake}"));
        let rid = run_id(&format!("wk{}", &wake[..2]));
        run(
            coordinator_run(&sc, &out, rid.as_str()).args([
                "--spawn",
                "--no-trace",
                "--no-plots",
                "--wake",
                wake,
            ]),
            T,
        )
        .expect_code(0);
        let m = assert_run_ok(&out, &reference, 64);
        assert_eq!(m["runtime"]["wake"], wake);
        assert_eq!(m["runtime"]["notify_shortfalls"], 0);
        assert_clean(&rid);
    }
}

#[test]
fn robot_with_a_different_scenario_is_refused() {
    let out = temp_dir("mismatch");
    let rid = run_id("mm");
    let coord = start(
        coordinator_run(&scenario("narrow_passage.toml"), &out, rid.as_str())
            .args(["--join-timeout-s", "20"]),
    );
    let r = e2e_tests::run(
        Command::new(bin("robot-agent"))
            .args(["--run-id", rid.as_str(), "--id", "0", "--scenario"])
            .arg(scenario("self_organize_5.toml")),
        Duration::from_secs(60),
    );
    r.expect_code(3);
    assert!(r.stderr.contains("scenario mismatch"), "{r}");
    // An id outside the scenario is invalid input.
    let r = e2e_tests::run(
        Command::new(bin("robot-agent")).args(["--run-id", rid.as_str(), "--id", "5"]),
        Duration::from_secs(60),
    );
    r.expect_code(2);
    assert!(r.stderr.contains("outside the scenario"), "{r}");
    // SIGTERM ends the waiting coordinator cleanly.
    signal(coord.id(), libc::SIGTERM);
    let c = finish(coord, "coordinator".into(), Duration::from_secs(60));
    assert_eq!(c.code(), Some(143), "{c}");
    assert_clean(&rid);
}

#[test]
fn sigint_ends_a_run_cleanly_and_keeps_its_outputs() {
    let out = temp_dir("sigint");
    let rid = run_id("si");
    let sc = long_scenario("narrow_passage.toml", 10_000_000);
    let coord = start(coordinator_run(&sc, &out, rid.as_str()).arg("--spawn"));
    let pid = coord.id();
    // Let it tick for a while (it would run for minutes), then interrupt.
    std::thread::sleep(Duration::from_millis(1500));
    signal(pid, libc::SIGINT);
    let r = finish(coord, "coordinator".into(), Duration::from_secs(60));
    assert_eq!(r.code(), Some(130), "{r}");
    let m = metrics(&out);
    assert_eq!(m["stop_reason"], "interrupted", "{m:#}");
    assert!(m["ticks"].as_u64().unwrap() > 100, "{m:#}");
    // What was recorded is in the trace, up to the last tick.
    let rows = std::fs::read_to_string(out.join("ticks.csv"))
        .unwrap()
        .lines()
        .count() as u64;
    assert_eq!(
        rows,
        m["ticks"].as_u64().unwrap() + 2,
        "header plus ticks 0..=ticks"
    );
    for (id, code) in m["runtime"]["robot_exit_codes"].as_object().unwrap() {
        assert_eq!(code, 0, "robot {id}");
    }
    assert_clean(&rid);
}

/// Starts a coordinator for `rid` (no robots) and waits until its
/// services are up; it and its output directory.
fn start_a_waiting_coordinator(
    sc: &std::path::Path,
    rid: &ipc_types::RunId,
    tag: &str,
) -> (std::process::Child, TempDir) {
    let out = temp_dir(tag);
    let ready = out.join("ready");
    let coord = start(
        coordinator_run(sc, &out, rid.as_str())
            .arg("--ready-file")
            .arg(&ready),
    );
    let end = std::time::Instant::now() + Duration::from_secs(60);
    while !ready.exists() && std::time::Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(ready.exists(), "coordinator never came up");
    (coord, out)
}

/// Starts a coordinator for `rid` (no robots), waits until its services
/// are up, and SIGKILLs it.
fn sigkill_a_waiting_coordinator(sc: &std::path::Path, rid: &ipc_types::RunId, tag: &str) {
    let (coord, _out) = start_a_waiting_coordinator(sc, rid, tag);
    signal(coord.id(), libc::SIGKILL);
    let _ = finish(coord, "killed coordinator".into(), Duration::from_secs(30));
}

#[test]
fn leftovers_of_a_killed_run_do_not_break_the_next_run_with_the_same_id() {
    let sc = scenario("self_organize_5.toml");
    let reference = reference_digest(&sc);
    let rid = run_id("re");
    // A coordinator that is SIGKILLed while it waits for robots leaves its
    // services and node behind in shared memory.
    sigkill_a_waiting_coordinator(&sc, &rid, "crashed");
    assert!(
        !ipc_types::list_run_leftovers(&rid).unwrap().is_empty(),
        "a SIGKILLed coordinator should leave something behind"
    );
    assert!(
        ipc_types::wake::wake_path(&rid).exists(),
        "a SIGKILLed coordinator leaves its wake page"
    );
    // The next run with the same id cleans them up and runs normally.
    let out2 = temp_dir("rerun");
    run(coordinator_run(&sc, &out2, rid.as_str()).arg("--spawn"), T).expect_code(0);
    assert_run_ok(&out2, &reference, 5);
    assert_clean(&rid);
}

fn coordinator_clean(rid: &str) -> Command {
    let mut c = Command::new(bin("coordinator"));
    c.args(["clean", "--run-id", rid]);
    c
}

#[test]
fn coordinator_clean_removes_what_a_killed_run_left_and_refuses_a_live_one() {
    let sc = scenario("self_organize_5.toml");
    let rid = run_id("cl");
    // A live coordinator's files are refused, with the way out.
    let (coord, _out) = start_a_waiting_coordinator(&sc, &rid, "clean_live");
    let live = run(&mut coordinator_clean(rid.as_str()), T);
    live.expect_code(ipc_types::exit::coordinator::IPC);
    assert!(
        live.stderr.contains("in use by a live coordinator") && live.stderr.contains("end it"),
        "{live}"
    );
    assert!(!ipc_types::list_run_leftovers(&rid).unwrap().is_empty());
    // Killed, it leaves its files; clean removes every one, and says how many.
    signal(coord.id(), libc::SIGKILL);
    let _ = finish(coord, "killed coordinator".into(), Duration::from_secs(30));
    let left = ipc_types::list_run_leftovers(&rid).unwrap().len();
    assert!(left > 0, "a SIGKILLed coordinator leaves files");
    // --list names them all, the run's lock file among them, and removes none.
    let listed = run(coordinator_clean(rid.as_str()).arg("--list"), T);
    listed.expect_code(0);
    assert_eq!(listed.stdout.lines().count(), left, "{listed}");
    let lock = ipc_types::run_lock_path(&rid).display().to_string();
    assert!(listed.stdout.lines().any(|l| l == lock), "{listed}");
    assert_eq!(ipc_types::list_run_leftovers(&rid).unwrap().len(), left);
    let cleaned = run(&mut coordinator_clean(rid.as_str()), T);
    cleaned.expect_code(0);
    // The lock file goes too, but is not counted.
    assert!(
        cleaned
            .stdout
            .contains(&format!("removed {} files", left - 1)),
        "{left} files were left: {cleaned}"
    );
    assert_clean(&rid);
    // Again: nothing is left to remove, and that is no error.
    let again = run(&mut coordinator_clean(rid.as_str()), T);
    again.expect_code(0);
    assert!(again.stdout.contains("removed 0 files"), "{again}");
    // With --wait-s it waits for a live coordinator to end, then cleans.
    let (coord, _out) = start_a_waiting_coordinator(&sc, &rid, "clean_wait");
    let pid = coord.id();
    let ender = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(500));
        signal(pid, libc::SIGTERM);
        finish(coord, "ended coordinator".into(), Duration::from_secs(30))
    });
    let waited = run(coordinator_clean(rid.as_str()).args(["--wait-s", "30"]), T);
    assert_eq!(ender.join().unwrap().code(), Some(143));
    waited.expect_code(0);
    // Mostly none is left: the coordinator removes its files as it ends.
    assert!(waited.stdout.contains(" files ("), "{waited}");
    assert_clean(&rid);
    let bad = run(coordinator_clean(rid.as_str()).arg("--wait-s=-1"), T);
    bad.expect_code(ipc_types::exit::coordinator::INVALID_INPUT);
    assert!(bad.stderr.contains("--wait-s"), "{bad}");
    // A bad id is named with its rule.
    let bad = run(&mut coordinator_clean("a.b"), T);
    bad.expect_code(ipc_types::exit::coordinator::INVALID_INPUT);
    assert!(
        bad.stderr.contains("--run-id a.b") && bad.stderr.contains("invalid character"),
        "{bad}"
    );
}

#[test]
fn robots_started_before_the_coordinator_after_a_sigkilled_one_still_run() {
    let sc = scenario("self_organize_5.toml");
    let reference = reference_digest(&sc);
    let rid = run_id("rf");
    sigkill_a_waiting_coordinator(&sc, &rid, "crashed_rf");
    // Robots first: they find (and hold) the services the dead coordinator
    // left, so the run's files are not swept as a whole.
    let robots: Vec<_> = (0..5)
        .map(|id| {
            start(Command::new(bin("robot-agent")).args([
                "--run-id",
                rid.as_str(),
                "--id",
                &id.to_string(),
            ]))
        })
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let out2 = temp_dir("rerun_rf");
    let r = run(&mut coordinator_run(&sc, &out2, rid.as_str()), T);
    let codes: Vec<_> = robots
        .into_iter()
        .enumerate()
        .map(|(id, c)| finish(c, format!("robot {id}"), Duration::from_secs(30)))
        .collect();
    r.expect_code(0);
    for c in &codes {
        c.expect_code(0);
    }
    assert_run_ok(&out2, &reference, 5);
    assert_clean(&rid);
}

#[test]
fn a_routed_map_with_trail_guidance_matches_simulate_bit_for_bit() {
    // The offset gap: the agent follows a route through an off-line gate,
    // robots behind the wall follow its trail, all carried in the snapshot.
    let sc = scenario("maps/offset_gap.toml");
    let reference = reference_digest(&sc);
    let out = temp_dir("og");
    let rid = run_id("og");
    let r = run(
        coordinator_run(&sc, &out, rid.as_str())
            .arg("--spawn")
            .arg("--no-plots"),
        T,
    );
    r.expect_code(0);
    let m = assert_run_ok(&out, &reference, 5);
    assert_eq!(m["reached_goal"], true);
    assert_eq!(m["collisions"]["robot_obstacle"], 0);
    assert!(m["safety"]["guided_steps"].as_u64().unwrap() > 0, "{m:#}");
    assert!(m["route"]["waypoints"].as_array().unwrap().len() > 2);
    assert_clean(&rid);
}

#[test]
fn a_corridor_passed_as_a_column_matches_simulate_bit_for_bit() {
    // The shape in force (flattened ahead of the corridor, a ring again
    // after it) travels in every snapshot: each robot process acts on the
    // same shape at the same tick as the reference.
    let sc = scenario("shapes/corridor.toml");
    let reference = reference_digest(&sc);
    let out = temp_dir("corridor");
    let rid = run_id("corridor");
    let r = run(
        coordinator_run(&sc, &out, rid.as_str())
            .arg("--spawn")
            .arg("--no-plots"),
        T,
    );
    r.expect_code(0);
    let m = assert_run_ok(&out, &reference, 5);
    assert_eq!(m["stop_reason"], "settled");
    let changes = m["shape"]["changes"].as_array().expect("shape changes");
    assert_eq!(changes.len(), 2, "{m:#}");
    assert!(changes[0]["axes"][1].as_f64().unwrap() < 0.2, "{m:#}");
    assert_clean(&rid);
}

#[test]
fn spawned_robots_do_not_inherit_the_coordinators_descriptors() {
    let out = temp_dir("fds");
    let rid = run_id("fd");
    let sc = long_scenario("swarm_64.toml", 10_000_000);
    let mut coord = start(
        coordinator_run(&sc, &out, rid.as_str())
            .arg("--spawn")
            .arg("--no-trace"),
    );
    let end = std::time::Instant::now() + Duration::from_secs(60);
    while robot_pids(&rid).len() < 64
        && std::time::Instant::now() < end
        && coord.try_wait().unwrap().is_none()
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    // Let the last ones open their ports.
    std::thread::sleep(Duration::from_millis(1000));
    let fds: Vec<usize> = robot_pids(&rid)
        .iter()
        .filter_map(|p| Some(std::fs::read_dir(format!("/proc/{p}/fd")).ok()?.count()))
        .collect();
    signal(coord.id(), libc::SIGINT);
    let r = finish(coord, "coordinator".into(), Duration::from_secs(60));
    assert_eq!(r.code(), Some(130), "{r}");
    assert_eq!(fds.len(), 64, "robots found: {fds:?}");
    // A robot's own ports take about 23; a robot that inherited what the
    // coordinator holds when it spawns would hold about 2 more per robot
    // of the run (166 each at N = 64, measured with the inheritance).
    let most = *fds.iter().max().unwrap();
    assert!(most < 40, "a robot holds {most} descriptors: {fds:?}");
    assert_clean(&rid);
}
