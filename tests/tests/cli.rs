//! The command line: documented exit codes and messages that name the problem.

use e2e_tests::*;
use std::process::Command;
use std::time::{Duration, Instant};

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
    // 64 robots need 3 descriptors each in the coordinator, beside its own
    // 256: under a hard limit of 200 the run is refused before any robot
    // starts, naming the field and the fix.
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
fn map_with(obstacles: &str, tag: &str) -> TempFile {
    let base = std::fs::read_to_string(scenario("maps/offset_gap.toml")).unwrap();
    let head = base.split("[[obstacles]]").next().unwrap();
    let path = TempFile::new(tag, "map.toml");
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

/// A copy of the narrow passage cut to `ticks` ticks.
fn short_narrow_passage(ticks: u64) -> TempFile {
    long_scenario("narrow_passage.toml", ticks)
}

fn simulate_into(sc: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> Ran {
    let mut args = vec![
        "simulate",
        sc.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ];
    args.extend(extra);
    coordinator(&args)
}

#[test]
fn sigkill_mid_run_leaves_a_readable_checkpoint() {
    // Ten million ticks: the run is far from its end when it is killed.
    let sc = long_scenario("narrow_passage.toml", 10_000_000);
    let out = temp_dir("sigkill");
    let child = start(
        Command::new(bin("coordinator"))
            .args(["simulate", sc.to_str().unwrap(), "--out"])
            .arg(&out)
            .args(["--quiet", "--max-output-gb", "100"]),
    );
    // Killed once a checkpoint with ticks in it (due 1 s after the start)
    // is out, not after a fixed time: on a loaded machine the start alone
    // can take most of a second.
    let end = Instant::now() + T;
    let ticked = || {
        let text = std::fs::read_to_string(out.join("metrics.json")).unwrap_or_default();
        serde_json::from_str::<serde_json::Value>(&text)
            .is_ok_and(|m| m["ticks"].as_u64().is_some_and(|t| t > 0))
    };
    while !ticked() {
        assert!(
            Instant::now() < end,
            "no checkpoint with ticks within {T:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    signal(child.id(), libc::SIGKILL);
    let r = finish(child, "simulate (killed)".into(), T);
    assert_eq!(r.status.code(), None, "{r}");
    let m = metrics(&out);
    assert_eq!(m["complete"], false, "{m:#}");
    assert_eq!(m["stop_reason"], "running");
    // The kill lands between two checkpoints (1 s apart), so this checks
    // the last whole one, not a write cut short.
    let ticks = m["ticks"].as_u64().unwrap();
    assert!(ticks > 0, "{m:#}");
    assert_eq!(m["robots"], 5);
    // The trace files reached the disk at the checkpoint: every tick up to
    // it has its ticks.csv row.
    let rows = std::fs::read_to_string(out.join("ticks.csv")).unwrap();
    assert!(
        rows.lines().count() as u64 > ticks,
        "{} rows",
        rows.lines().count()
    );
    // A write that SIGKILL cuts short can end a file mid-line: here one
    // is cut on purpose, in both files, as the kill may have done already.
    for (file, cut) in [("trace.csv", "9999999,0,1.5"), ("ticks.csv", "9999999,0.1")] {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(out.join(file))
            .unwrap();
        std::io::Write::write_all(&mut f, cut.as_bytes()).unwrap();
    }
    // `plot` accepts the checkpoint: the trace's first ticks are the ones
    // its digest covers, and the cut last lines are dropped with a warning.
    let plotted = coordinator(&["plot", out.to_str().unwrap()]);
    plotted.expect_code(0);
    assert!(plotted.stderr.contains("cut short"), "{plotted}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_non_empty_out_is_refused_unless_forced_and_foreign_files_always() {
    let sc = short_narrow_passage(100);
    let out = temp_dir("reuse");
    simulate_into(&sc, &out, &["--no-plots"]).expect_code(0);
    let r = simulate_into(&sc, &out, &["--no-plots"]);
    r.expect_code(3);
    assert!(
        r.stderr.contains("not empty") && r.stderr.contains("--force"),
        "{r}"
    );
    // The case: a --no-trace run over a traced one leaves no trace.
    simulate_into(&sc, &out, &["--no-trace", "--force"]).expect_code(0);
    assert!(!out.join("trace.csv").exists());
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let r = simulate_into(&sc, &out, &["--force"]);
    r.expect_code(3);
    assert!(r.stderr.contains("notes.txt"), "{r}");
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        "mine"
    );
    let r = coordinator(&[
        "run",
        sc.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--force",
        "--spawn",
    ]);
    r.expect_code(3);
    assert!(r.stderr.contains("notes.txt"), "{r}");
}

#[test]
fn a_symlink_planted_in_out_is_not_followed() {
    let sc = short_narrow_passage(100);
    let d = temp_dir("planted");
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    let elsewhere = d.join("elsewhere");
    std::fs::write(&elsewhere, "precious").unwrap();
    for f in ["trace.csv", "ticks.csv", "metrics.json", "run.mcap"] {
        std::os::unix::fs::symlink(&elsewhere, out.join(f)).unwrap();
    }
    std::fs::create_dir(out.join("plots")).unwrap();
    std::os::unix::fs::symlink(&elsewhere, out.join("plots/fpf.svg")).unwrap();
    simulate_into(&sc, &out, &["--force"]).expect_code(0);
    assert_eq!(std::fs::read_to_string(&elsewhere).unwrap(), "precious");
    for f in ["trace.csv", "metrics.json", "run.mcap", "plots/fpf.svg"] {
        let m = std::fs::symlink_metadata(out.join(f)).unwrap();
        assert!(m.file_type().is_file() && m.len() > 0, "{f}");
    }
    // Links planted after the run, before `plot`, are not followed either.
    for f in ["run.mcap", "plots/fpf.svg", "plots/run.gif"] {
        std::fs::remove_file(out.join(f)).unwrap();
        std::os::unix::fs::symlink(&elsewhere, out.join(f)).unwrap();
    }
    coordinator(&["plot", out.to_str().unwrap(), "--png", "--mcap"]).expect_code(0);
    assert_eq!(std::fs::read_to_string(&elsewhere).unwrap(), "precious");
}

#[test]
fn a_run_too_large_for_the_bound_is_refused_naming_the_fix() {
    let sc = long_scenario("narrow_passage.toml", 100_000_000);
    let out = temp_dir("huge");
    for sub in ["simulate", "run"] {
        let r = coordinator(&[sub, sc.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        r.expect_code(2);
        assert!(
            r.stderr.contains("max_ticks = 100000000") && r.stderr.contains("--trace-every 7 "),
            "{r}"
        );
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0, "{sub} wrote");
    }
    let r = coordinator(&[
        "simulate",
        sc.to_str().unwrap(),
        "--out",
        "/tmp/x",
        "--trace-every",
        "0",
    ]);
    r.expect_code(2);
}

#[test]
fn trace_every_keeps_the_digest_and_plot_checks_the_rows() {
    let sc = short_narrow_passage(400);
    let (full, sparse) = (temp_dir("every1"), temp_dir("every10"));
    simulate_into(&sc, &full, &["--no-plots"]).expect_code(0);
    simulate_into(&sc, &sparse, &["--trace-every", "10"]).expect_code(0);
    let (a, b) = (metrics(&full), metrics(&sparse));
    assert_eq!(a["trace_digest"], b["trace_digest"]);
    assert_eq!(
        (a["complete"].clone(), b["complete"].clone()),
        (true.into(), true.into())
    );
    assert_eq!(b["trace_every"], 10);
    assert!(sparse.join("plots/trajectories.svg").is_file());
    let rows = std::fs::read_to_string(sparse.join("trace.csv")).unwrap();
    assert_eq!(rows.lines().count(), 1 + 41 * 6);
}

#[test]
fn an_interrupted_run_skips_the_figures() {
    let sc = long_scenario("narrow_passage.toml", 10_000_000);
    let out = temp_dir("sigint");
    let child = start(
        Command::new(bin("coordinator"))
            .args(["simulate", sc.to_str().unwrap(), "--out"])
            .arg(&out)
            .args(["--quiet", "--max-output-gb", "100"]),
    );
    std::thread::sleep(Duration::from_millis(800));
    signal(child.id(), libc::SIGINT);
    let r = finish(child, "simulate (interrupted)".into(), T);
    r.expect_code(130);
    assert!(r.stderr.contains("figures skipped"), "{r}");
    assert!(!out.join("plots").exists() && !out.join("run.mcap").exists());
    let m = metrics(&out);
    assert_eq!(
        (m["complete"].clone(), m["stop_reason"].clone()),
        (true.into(), "interrupted".into())
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// Error texts that used to mislead (#16 item 12): each names what is
/// wrong and what to give instead.
#[test]
fn misleading_error_texts_now_say_what_to_give() {
    let sc = scenario("self_organize_5.toml");
    let out = temp_dir("texts");
    let r = coordinator(&[
        "simulate",
        sc.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--kill",
        "1@800",
        "--restart",
        "1@801",
    ]);
    r.expect_code(2);
    assert!(r.stderr.contains("must be at tick 802 or later"), "{r}");
    let r = coordinator(&["design-map", "--kv", "2", "--varsigma", "1e308"]);
    r.expect_code(2);
    assert!(r.stderr.contains("choose a smaller varsigma"), "{r}");
    assert!(!r.stderr.contains("too close to 1"), "{r}");
    let r = run(
        Command::new(bin("robot-agent")).args(["--run-id", "x", "--id", "-1"]),
        Duration::from_secs(10),
    );
    r.expect_code(2);
    assert!(r.stderr.contains("`-1` is not a robot id"), "{r}");
}

#[test]
fn design_map_plot_prints_no_numbers_and_refuses_other_extensions() {
    let d = temp_dir("dmplot");
    let svg = d.join("map.svg");
    let r = coordinator(&[
        "design-map",
        "--kv",
        "1.5:2.5:5",
        "--varsigma",
        "1.5:2.5:5",
        "--plot",
        svg.to_str().unwrap(),
    ]);
    r.expect_code(0);
    assert_eq!(r.stdout, "", "{r}");
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // Asked for, the numbers come too.
    let r = coordinator(&[
        "design-map",
        "--kv",
        "1.5:2.5:5",
        "--varsigma",
        "1.5:2.5:5",
        "--plot",
        svg.to_str().unwrap(),
        "--format",
        "csv",
    ]);
    r.expect_code(0);
    assert_eq!(r.stdout.lines().count(), 1 + 25, "{r}");
    // An SVG named .jpg would mislead every viewer: refused, nothing written.
    let jpg = d.join("map.jpg");
    let r = coordinator(&[
        "design-map",
        "--kv",
        "2",
        "--varsigma",
        "2.4",
        "--plot",
        jpg.to_str().unwrap(),
    ]);
    r.expect_code(2);
    assert!(r.stderr.contains(".svg or .png"), "{r}");
    assert!(!jpg.exists());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn design_map_text_of_a_grid_is_a_table_not_csv() {
    let r = coordinator(&["design-map", "--kv", "0.8:2:3", "--varsigma", "2:2.4:2"]);
    r.expect_code(0);
    let lines: Vec<&str> = r.stdout.lines().collect();
    assert_eq!(lines.len(), 1 + 6, "{r}");
    assert!(!r.stdout.contains(','), "{r}");
    assert_eq!(
        lines[0].split_whitespace().collect::<Vec<_>>(),
        ["kv", "varsigma", "Rs"]
    );
    // kv = 0.8 has no ring; kv = 2, varsigma = 2.4 is the paper's 0.805.
    assert!(lines[1].contains("no ring"), "{r}");
    assert!(lines.iter().any(|l| l.contains("0.8052038859")), "{r}");
}

#[test]
fn control_characters_in_names_are_escaped_in_errors() {
    let d = temp_dir("ctrl");
    let p = d.join("bad\u{1b}[31mred.toml");
    let r = coordinator(&["validate", p.to_str().unwrap()]);
    assert_ne!(r.code(), Some(0), "{r}");
    assert!(!r.stderr.contains('\u{1b}'), "{:?}", r.stderr);
    assert!(r.stderr.contains("bad\\u{1b}[31mred.toml"), "{r}");
    // The robot's errors too (its --scenario file).
    let r = run(
        Command::new(bin("robot-agent"))
            .args(["--run-id", "x", "--id", "0", "--scenario"])
            .arg(&p),
        Duration::from_secs(60),
    );
    assert_eq!(r.code(), Some(2), "{r}");
    assert!(!r.stderr.contains('\u{1b}'), "{:?}", r.stderr);
    assert!(r.stderr.contains("bad\\u{1b}[31mred.toml"), "{r}");
}

#[test]
fn meaningless_physics_is_invalid_input_naming_the_field() {
    let d = temp_dir("physics");
    let base = std::fs::read_to_string(scenario("narrow_passage.toml")).unwrap();
    for (from, to, field) in [
        ("lambda = 0.5", "lambda = 1e300", "virtual_agent.lambda"),
        (
            "goal = [4.0, 0.0]",
            "goal = [1e308, 1e308]",
            "virtual_agent.goal",
        ),
        (
            "k = 1.0\ns = 8.0",
            "k = 1.0\ns = 8.0\ncutoff = 1e-300",
            "repulsion.obstacle.cutoff",
        ),
    ] {
        let p = d.join("bad.toml");
        std::fs::write(&p, base.replacen(from, to, 1)).unwrap();
        for cmd in ["validate", "simulate"] {
            let out = d.join("out");
            let r = coordinator(
                &[cmd, p.to_str().unwrap(), "--out", out.to_str().unwrap()]
                    [..if cmd == "validate" { 2 } else { 4 }],
            );
            r.expect_code(2);
            assert!(r.stderr.contains(field), "{r}");
            assert!(
                !out.join("metrics.json").exists(),
                "{cmd} {field}: a run started"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}
