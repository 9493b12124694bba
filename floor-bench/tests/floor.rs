//! The wake-up floor finishes with a few children and reports positive
//! figures (no timing assertions).

use std::process::Command;

use floor_bench::{run, Config, Variant};

fn check(v: Variant) {
    let cfg = Config::new(4, 100);
    let r = run(v, &cfg).expect("the floor run finishes");
    assert_eq!(r.robots, 4);
    assert_eq!(r.ticks, 100);
    assert_eq!(r.windows, 2);
    assert!(r.ticks_per_second > 0.0 && r.ticks_per_second.is_finite());
    assert!(r.tick_latency_us.p50 > 0.0);
    assert!(r.tick_latency_us.p99 >= r.tick_latency_us.p50);
    assert!(r.tick_latency_us.max >= r.tick_latency_us.p99);
}

#[test]
fn pipe_variant_finishes() {
    check(Variant::Pipe);
}

#[test]
fn futex_variant_finishes() {
    check(Variant::Futex);
}

/// Runs `wakeup-floor` with `args`.
fn floor_bin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_wakeup-floor"))
        .args(args)
        .output()
        .expect("runs")
}

/// Runs `wakeup-floor` with `args`, which must succeed, and parses its JSON.
fn floor_json(args: &[&str]) -> serde_json::Value {
    let out = floor_bin(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

#[test]
fn binary_prints_json_for_both_variants() {
    let v = floor_json(&["--robots", "4", "--ticks", "100", "--json"]);
    for k in ["pipe", "futex"] {
        let tps = v["floor_ticks_per_second"][k].as_f64().expect(k);
        assert!(tps > 0.0, "{k}: {tps}");
        assert!(v["variants"][k]["tick_latency_us"]["p99"].as_f64().unwrap() > 0.0);
    }
}

#[test]
fn zero_robots_is_refused() {
    assert!(run(Variant::Futex, &Config::new(0, 10)).is_err());
}

fn scenario(rel: &str) -> floor_bench::Config {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel);
    let s = formation::Scenario::load(&path).expect("scenario loads");
    let mut cfg = Config::new(s.robots.count, 100);
    cfg.scenario = Some(s);
    cfg
}

#[test]
fn step_variant_matches_the_reference_with_a_cut_off() {
    // The run itself fails if the children's states after the 110 ticks
    // are not bit-identical to the reference simulator's.
    let cfg = scenario("scenarios/stress/stress_8.toml");
    let r = run(Variant::FutexStep, &cfg).expect("the step floor runs and matches");
    assert_eq!(r.variant, Variant::FutexStep);
    assert_eq!((r.robots, r.ticks, r.windows), (8, 100, 2));
    assert!(r.ticks_per_second > 0.0 && r.ticks_per_second.is_finite());
}

#[test]
fn step_variant_matches_the_reference_all_pairs() {
    let cfg = scenario("scenarios/self_organize_5.toml");
    assert!(cfg
        .scenario
        .as_ref()
        .unwrap()
        .repulsion
        .robot
        .cutoff
        .is_none());
    run(Variant::FutexStep, &cfg).expect("the step floor runs and matches");
}

#[test]
fn step_variant_refuses_a_different_robot_count() {
    let mut cfg = scenario("scenarios/stress/stress_8.toml");
    cfg.robots = 9;
    let e = run(Variant::FutexStep, &cfg).expect_err("9 robots for an 8-robot scenario");
    assert!(e.to_string().contains("robots.count = 8"), "{e}");
    cfg.scenario = None;
    let e = run(Variant::FutexStep, &cfg).expect_err("no scenario");
    assert!(e.to_string().contains("--scenario"), "{e}");
}

#[test]
fn binary_runs_the_step_floor_with_a_scenario_and_exits_2_without() {
    let scen = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/stress/stress_8.toml"
    );
    let v = floor_json(&[
        "--robots",
        "8",
        "--ticks",
        "100",
        "--json",
        "--scenario",
        scen,
    ]);
    for k in ["pipe", "futex", "futex_step"] {
        assert!(
            v["floor_ticks_per_second"][k].as_f64().expect(k) > 0.0,
            "{k}"
        );
    }
    let out = floor_bin(&["--robots", "8", "--variant", "futex-step"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--scenario"));
    let out = floor_bin(&["--robots", "8", "--scenario", "/nonexistent/s.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/s.toml"));
    let out = floor_bin(&["--robots", "9", "--scenario", scen]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("robots.count = 8"));
}
