//! The command line: documented exit codes and messages that name the problem.

use e2e_tests::*;
use std::process::Command;
use std::time::Duration;

const T: Duration = Duration::from_secs(60);

fn coordinator(args: &[&str]) -> Ran {
    run(Command::new(bin("coordinator")).args(args), T)
}

#[test]
fn design_map_paper_example() {
    let r = coordinator(&[
        "design-map",
        "--kv",
        "2",
        "--varsigma",
        "2.4",
        "--format",
        "json",
    ]);
    r.expect_code(0);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert!(
        (v["radius_scaled"].as_f64().unwrap() - 0.8052).abs() < 1e-3,
        "{v}"
    );
    let r = coordinator(&[
        "design-map",
        "--kv",
        "1.05:2.5:30",
        "--varsigma",
        "1.05:2.5:30",
        "--format",
        "csv",
    ]);
    r.expect_code(0);
    assert_eq!(r.stdout.lines().count(), 1 + 900);
}

#[test]
fn infeasible_design_is_invalid_input() {
    let r = coordinator(&["design-map", "--kv", "2", "--varsigma", "0.9"]);
    r.expect_code(2);
    assert!(r.stderr.contains("varsigma"), "{r}");
    let r = coordinator(&["design-map", "--kv", "abc", "--varsigma", "2"]);
    r.expect_code(2);
    assert!(r.stderr.contains("abc"), "{r}");
}

#[test]
fn invalid_scenario_names_the_field() {
    let d = temp_dir("cli");
    let text = std::fs::read_to_string(scenario("narrow_passage.toml"))
        .unwrap()
        .replace("goal = [4.0, 0.0]", "goal = [0.0, 2.0]");
    let p = d.join("bad.toml");
    std::fs::write(&p, text).unwrap();
    for sub in ["validate", "simulate", "run"] {
        let mut args = vec![sub, p.to_str().unwrap()];
        if sub != "validate" {
            args.extend(["--out", d.to_str().unwrap()]);
        }
        let r = coordinator(&args);
        r.expect_code(2);
        assert!(r.stderr.contains("virtual_agent.goal"), "{r}");
    }
    coordinator(&[
        "validate",
        scenario("narrow_passage.toml").to_str().unwrap(),
    ])
    .expect_code(0);
}

#[test]
fn too_many_robots_for_the_descriptor_limit_is_refused_up_front() {
    // 64 robots need about 7 descriptors each in the coordinator: under a
    // limit of 200 the run is refused before any robot starts, naming the
    // field and the fix.
    let out = temp_dir("fdlimit");
    let r = run(
        Command::new("sh")
            .arg("-c")
            .arg("ulimit -n 200 && exec \"$0\" \"$@\"")
            .arg(bin("coordinator"))
            .arg("run")
            .arg(scenario("stress/stress_64.toml"))
            .arg("--out")
            .arg(&out)
            .arg("--spawn"),
        T,
    );
    r.expect_code(2);
    assert!(r.stderr.contains("robots.count = 64"), "{r}");
    assert!(r.stderr.contains("ulimit -Hn"), "{r}");
}

#[test]
fn unwritable_output_is_refused_before_the_run() {
    let r = coordinator(&[
        "simulate",
        scenario("self_organize_5.toml").to_str().unwrap(),
        "--out",
        "/proc/fpf-cannot-write",
    ]);
    r.expect_code(3);
    assert!(r.stderr.contains("/proc/fpf-cannot-write"), "{r}");
    let r = coordinator(&[
        "run",
        scenario("self_organize_5.toml").to_str().unwrap(),
        "--out",
        "/proc/fpf-cannot-write",
        "--spawn",
    ]);
    r.expect_code(3);
}

#[test]
fn a_missing_scenario_is_named_once() {
    let r = coordinator(&[
        "simulate",
        "/tmp/fpf-no-such-scenario.toml",
        "--out",
        "/tmp/x",
    ]);
    r.expect_code(2);
    assert!(r.stderr.contains("/tmp/fpf-no-such-scenario.toml"), "{r}");
    assert_eq!(r.stderr.matches("No such file").count(), 1, "{r}");
}

#[test]
fn bad_cli_values_are_invalid_input() {
    let sc = scenario("self_organize_5.toml");
    let sc = sc.to_str().unwrap();
    coordinator(&["run", sc, "--out", "/tmp/x", "--deadline-ms", "soon"]).expect_code(2);
    coordinator(&["run", sc, "--out", "/tmp/x", "--join-timeout-s", "-1"]).expect_code(2);
    let r = coordinator(&["run", sc, "--out", "/tmp/x", "--run-id", "has space"]);
    r.expect_code(2);
    assert!(r.stderr.contains("run id"), "{r}");
    let r = run(
        Command::new(bin("robot-agent")).args(["--run-id", "x", "--id", "-3"]),
        T,
    );
    r.expect_code(2);
}

#[test]
fn robot_without_coordinator_gives_up_with_its_code() {
    let run_id = run_id("nc");
    let r = run(
        Command::new(bin("robot-agent")).args([
            "--run-id",
            run_id.as_str(),
            "--id",
            "0",
            "--join-timeout-s",
            "0.5",
        ]),
        T,
    );
    r.expect_code(4);
    assert!(r.stderr.contains("no coordinator"), "{r}");
    assert_clean(&run_id);
}

/// The offset-gap map with `obstacles` instead of its wall.
fn map_with(obstacles: &str, tag: &str) -> std::path::PathBuf {
    let base = std::fs::read_to_string(scenario("maps/offset_gap.toml")).unwrap();
    let head = base.split("[[obstacles]]").next().unwrap();
    let path = temp_dir(tag).join("map.toml");
    std::fs::write(&path, format!("{head}{obstacles}")).unwrap();
    path
}

#[test]
fn a_goal_no_route_reaches_exits_2_naming_the_obstacles() {
    // The goal in a closed box of four walls.
    let sc = map_with(
        "[[obstacles]]\ntype = \"polygon\"\nvertices = [[2.0, -2.0], [6.0, -2.0], [6.0, -1.7], [2.0, -1.7]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[2.0, 1.7], [6.0, 1.7], [6.0, 2.0], [2.0, 2.0]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[2.0, -1.7], [2.3, -1.7], [2.3, 1.7], [2.0, 1.7]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[5.7, -1.7], [6.0, -1.7], [6.0, 1.7], [5.7, 1.7]]\n",
        "enclosed",
    );
    let out = temp_dir("enclosed-out");
    for args in [
        vec!["validate"],
        vec!["simulate", "--out", out.to_str().unwrap()],
    ] {
        let cmd = args[0];
        let mut a = args.clone();
        a.insert(1, sc.to_str().unwrap());
        let r = coordinator(&a);
        r.expect_code(2);
        assert!(
            r.stderr.contains("virtual_agent.goal") && r.stderr.contains("obstacles[2]"),
            "{cmd}: {}",
            r.stderr
        );
    }
}

#[test]
fn a_stalled_run_exits_9_and_names_why() {
    // A 0.14 m slit is the only way into the goal's box: the agent fits,
    // the robots cannot be pulled in.
    let sc = map_with(
        "[[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, -3.0], [7.0, -3.0], [7.0, -2.7], [1.0, -2.7]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, 2.7], [7.0, 2.7], [7.0, 3.0], [1.0, 3.0]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[6.7, -2.7], [7.0, -2.7], [7.0, 2.7], [6.7, 2.7]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, -2.7], [1.3, -2.7], [1.3, -0.07], [1.0, -0.07]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, 0.07], [1.3, 0.07], [1.3, 2.7], [1.0, 2.7]]\n",
        "slit",
    );
    // validate accepts it but warns that the robots may not get through.
    let v = coordinator(&["validate", sc.to_str().unwrap()]);
    v.expect_code(0);
    assert!(
        v.stderr.contains("warning: virtual_agent.goal")
            && v.stderr.contains("may not get through"),
        "{}",
        v.stderr
    );
    let out = temp_dir("slit-out");
    let r = coordinator(&[
        "simulate",
        sc.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
    ]);
    r.expect_code(9);
    assert!(r.stdout.contains("stalled at tick"), "{}", r.stdout);
    let m = metrics(&out);
    assert_eq!(m["stop_reason"], "stalled");
    assert!(m["route"]["warning"]
        .as_str()
        .unwrap()
        .contains("may not get through"));
    assert!(m["stall"]["reason"]
        .as_str()
        .unwrap()
        .contains("no progress"));
}
