//! Bad scenarios are refused with every problem named by its field path.

mod common;

use formation::scenario::{Scenario, ScenarioError};

fn base() -> String {
    std::fs::read_to_string(common::scenarios_dir().join("narrow_passage.toml")).unwrap()
}

fn issues(text: &str) -> Vec<String> {
    let s = Scenario::from_toml(text).expect("parses");
    match s.validate() {
        Ok(()) => vec![],
        Err(i) => i.0.iter().map(|i| i.to_string()).collect(),
    }
}

fn has(list: &[String], path: &str, needle: &str) -> bool {
    list.iter()
        .any(|i| i.starts_with(path) && i.contains(needle))
}

#[test]
fn shipped_scenarios_are_valid() {
    for name in [
        "narrow_passage.toml",
        "self_organize_5.toml",
        "self_organize_10.toml",
    ] {
        Scenario::load(&common::scenarios_dir().join(name))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn start_inside_an_obstacle() {
    let t = base().replace("[-3.2, -0.4]", "[0.0, 1.0]");
    let i = issues(&t);
    assert!(has(&i, "robots.start[2]", "inside an obstacle"), "{i:?}");
}

#[test]
fn overlapping_robots() {
    let t = base().replace("[-3.5, 0.9]", "[-4.62, 0.52]");
    let i = issues(&t);
    assert!(has(&i, "robots.start[1]", "overlaps robot 0"), "{i:?}");
}

#[test]
fn robot_beyond_the_fields_reach() {
    let t = base().replace("[-4.9, -0.3]", "[-9.0, -0.3]");
    let i = issues(&t);
    assert!(
        has(&i, "robots.start[4]", "beyond the FPF's reach"),
        "{i:?}"
    );
}

#[test]
fn goal_inside_an_obstacle() {
    let t = base().replace("goal = [4.0, 0.0]", "goal = [0.0, 2.0]");
    let i = issues(&t);
    assert!(
        has(&i, "virtual_agent.goal", "inside obstacles[0]"),
        "{i:?}"
    );
}

#[test]
fn non_finite_numbers() {
    let t = base()
        .replace("dt = 0.01", "dt = nan")
        .replace("lambda = 0.5", "lambda = inf");
    let i = issues(&t);
    assert!(has(&i, "dt", "finite"), "{i:?}");
    assert!(has(&i, "virtual_agent.lambda", "finite"), "{i:?}");
}

#[test]
fn bad_field_parameters_name_the_condition() {
    let t = base().replace("kv = 2.0", "kv = 0.8");
    let i = issues(&t);
    assert!(has(&i, "fpf.kv", "must be > 1"), "{i:?}");
    let t = base().replace("s2 = 2.4", "s2 = 0.9");
    let i = issues(&t);
    assert!(has(&i, "fpf", "varsigma"), "{i:?}");
}

#[test]
fn every_problem_is_reported_at_once() {
    let t = base()
        .replace("dt = 0.01", "dt = -1.0")
        .replace("count = 5", "count = 4")
        .replace("k = 1.0", "k = -1.0");
    let i = issues(&t);
    assert!(has(&i, "dt", ""), "{i:?}");
    assert!(
        has(&i, "robots.start", "has 5 positions but robots.count is 4"),
        "{i:?}"
    );
    assert!(has(&i, "repulsion.obstacle.k", ""), "{i:?}");
}

#[test]
fn unknown_fields_are_refused_with_their_name() {
    let t = base().replace("dt = 0.01", "dt = 0.01\ndtt = 0.02");
    let e = Scenario::from_toml(&t).unwrap_err().to_string();
    assert!(e.contains("dtt"), "{e}");
}

#[test]
fn load_reports_the_file() {
    let dir = common::temp_dir("load");
    let p = dir.join("bad.toml");
    std::fs::write(&p, "name = 3").unwrap();
    match Scenario::load(&p) {
        Err(ScenarioError::Parse { path, .. }) => assert_eq!(path, p),
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        Scenario::load(&dir.join("missing.toml")),
        Err(ScenarioError::Io { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn radius_form_uses_the_design_map() {
    let t = base().replace("s1 = 1.0\ns2 = 2.4", "varsigma = 2.4\nradius = 1.2");
    let s = Scenario::from_toml(&t).unwrap();
    let p = s.fpf_params().unwrap();
    assert!(p.radial_force(1.2 - 1e-6) > 0.0 && p.radial_force(1.2 + 1e-6) < 0.0);
}

#[test]
fn hash_ignores_layout_but_not_content() {
    let a = Scenario::from_toml(&base()).unwrap();
    let b = Scenario::from_toml(&format!("# a comment\n{}", base())).unwrap();
    assert_eq!(a.hash(), b.hash());
    let c = Scenario::from_toml(&base().replace("max_ticks = 20000", "max_ticks = 20001")).unwrap();
    assert_ne!(a.hash(), c.hash());
    let back = Scenario::from_canonical_json(&a.canonical_json()).unwrap();
    assert_eq!(back, a);
    // Full-precision numbers survive the announcement round trip bit for bit
    // (robots re-hash the announced text; a one-ulp change would refuse them).
    let precise = Scenario::from_toml(
        &base()
            .replace("[-3.5, 0.9]", "[-3.5, 0.9030867504948699]")
            .replace("dt = 0.01", "dt = 1.0000000000000002e-2"),
    )
    .unwrap();
    let round = Scenario::from_canonical_json(&precise.canonical_json()).unwrap();
    assert_eq!(round.hash(), precise.hash());
    assert_eq!(
        round.robots.start.as_ref().unwrap()[1][1].to_bits(),
        0.9030867504948699f64.to_bits()
    );
}

#[test]
fn a_robot_s_model_is_checked_for_everything_but_the_start_positions() {
    // What a robot process builds (`compile_model`) still refuses bad
    // parameters and obstacles with their field paths, without panicking...
    let bad_dt = Scenario::from_toml(&base().replace("dt = 0.01", "dt = -1.0")).unwrap();
    let e = bad_dt.compile_model().expect_err("negative dt").to_string();
    assert!(e.contains("dt"), "{e}");
    let empty_polygon = base().replace(
        "[[obstacles]]",
        "[[obstacles]]\ntype = \"polygon\"\nvertices = []\n\n[[obstacles]]",
    );
    let s = Scenario::from_toml(&empty_polygon).expect("parses");
    let e = s.compile_model().expect_err("empty polygon").to_string();
    assert!(e.contains("obstacles[0]"), "{e}");
    // ...but not a start inside an obstacle, which only the coordinator's
    // full validation (O(N) start checks) reports.
    let t = base().replace("[-3.2, -0.4]", "[0.0, 1.0]");
    let s = Scenario::from_toml(&t).unwrap();
    assert!(s.validate().is_err());
    assert!(s.compile_model().is_ok());
}

#[test]
fn points_with_more_or_fewer_than_two_numbers_are_refused() {
    let base = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/narrow_passage.toml"),
    )
    .unwrap();
    for (from, to) in [
        ("goal = [4.0, 0.0]", "goal = [4.0, 0.0, 99.0]"),
        ("goal = [4.0, 0.0]", "goal = [4.0, 0.0, 99.0, \"junk\"]"),
        ("goal = [4.0, 0.0]", "goal = [4.0]"),
        ("[-4.6, 0.5], [-3.5, 0.9]", "[-4.6, 0.5, 1.0], [-3.5, 0.9]"),
        (
            "[[-0.15, 0.5], [0.15, 0.5],",
            "[[-0.15, 0.5], [0.15, 0.5, 7.0],",
        ),
    ] {
        assert!(base.contains(from), "{from}");
        let text = base.replacen(from, to, 1);
        let e = formation::Scenario::from_toml(&text)
            .expect_err(to)
            .to_string();
        assert!(e.contains("exactly 2 numbers"), "{to}: {e}");
    }
    // The file as shipped still loads, and its canonical JSON round-trips.
    let s = formation::Scenario::from_toml(&base).expect("shipped");
    let back = formation::Scenario::from_canonical_json(&s.canonical_json()).expect("json");
    assert_eq!(back, s);
}

#[test]
fn degenerate_obstacles_are_refused_with_their_index() {
    let base = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/narrow_passage.toml"),
    )
    .unwrap();
    let wall = "vertices = [[-0.15, -3.0], [0.15, -3.0], [0.15, -0.5], [-0.15, -0.5]]";
    assert!(base.contains(wall));
    for (bad, needle) in [
        (
            "vertices = [[1.0, 5.0], [2.0, 6.0], [1.0, 6.0], [2.0, 5.0]]",
            "crosses edge",
        ),
        ("vertices = [[1.0, 5.0], [2.0, 5.0], [3.0, 5.0]]", "no area"),
        ("vertices = [[1.0, 5.0], [1.0, 5.0], [1.0, 5.0]]", "repeats"),
        (
            "vertices = [[1.0, 5.0], [2.0, 5.0], [2.0, 5.0], [2.0, 6.0]]",
            "repeats",
        ),
    ] {
        let s = formation::Scenario::from_toml(&base.replacen(wall, bad, 1)).expect("parses");
        let e = s.validate().expect_err(bad).to_string();
        assert!(
            e.contains("obstacles[1].vertices") && e.contains(needle),
            "{bad}: {e}"
        );
    }
    let seg = base.replacen(
        &format!("type = \"polygon\"\n{wall}"),
        "type = \"segment\"\na = [1.0, 5.0]\nb = [1.0, 5.0]",
        1,
    );
    let e = formation::Scenario::from_toml(&seg)
        .expect("parses")
        .validate()
        .expect_err("segment");
    assert!(e.to_string().contains("obstacles[1].b"), "{e}");
    // A concave polygon (an L) is fine.
    let l = "vertices = [[1.0, 5.0], [3.0, 5.0], [3.0, 6.0], [2.0, 6.0], [2.0, 7.0], [1.0, 7.0]]";
    formation::Scenario::from_toml(&base.replacen(wall, l, 1))
        .expect("parses")
        .validate()
        .expect("an L is a valid polygon");
}

#[test]
fn a_name_with_control_characters_is_refused() {
    let base = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/narrow_passage.toml"),
    )
    .unwrap();
    let text = base.replacen(
        "name = \"narrow_passage\"",
        "name = \"np\\u001b[31mred\"",
        1,
    );
    let e = formation::Scenario::from_toml(&text)
        .expect("parses")
        .validate()
        .expect_err("refused");
    let msg = e.to_string();
    assert!(
        msg.contains("name: must not contain control characters"),
        "{msg}"
    );
    // The message shows the character escaped, not raw.
    assert!(!msg.contains('\u{1b}'), "{msg:?}");
}

#[test]
fn validate_reports_start_problems_alongside_parameter_problems() {
    let base = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/narrow_passage.toml"),
    )
    .unwrap();
    // dt NaN, robot 1 on robot 0, robot 2 inside the wall: all three at once.
    let text = base
        .replacen("dt = 0.01", "dt = nan", 1)
        .replacen("[-3.5, 0.9]", "[-4.6, 0.5]", 1)
        .replacen("[-3.2, -0.4]", "[0.0, 1.0]", 1);
    let e = formation::Scenario::from_toml(&text)
        .expect("parses")
        .validate()
        .expect_err("invalid");
    let paths: Vec<&str> = e.0.iter().map(|i| i.path.as_str()).collect();
    for p in ["dt", "robots.start[1]", "robots.start[2]"] {
        assert!(paths.contains(&p), "{p} missing from {paths:?}");
    }
}

#[test]
fn validate_refuses_what_simulate_would_refuse() {
    // s2 = 1e300: the design map has no ring; validate must say so, as
    // compiling the model does.
    let base = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/narrow_passage.toml"),
    )
    .unwrap();
    let s = formation::Scenario::from_toml(&base.replacen("s2 = 2.4", "s2 = 1e300", 1)).unwrap();
    let e = s.validate().expect_err("refused");
    assert!(e.to_string().contains("fpf"), "{e}");
    assert!(s.compile().is_err());
}

/// The narrow passage with `from` replaced by `to` (once), and its issues.
fn issues_with(from: &str, to: &str) -> Vec<String> {
    let b = base();
    assert!(b.contains(from), "{from} not in the base scenario");
    issues(&b.replacen(from, to, 1))
}

#[test]
fn a_cutoff_shorter_than_the_contact_distance_is_refused() {
    // Obstacles: contact at robots.radius = 0.05 m.
    let i = issues_with("k = 1.0\ns = 8.0", "k = 1.0\ns = 8.0\ncutoff = 1e-300");
    assert!(
        has(
            &i,
            "repulsion.obstacle.cutoff",
            "shorter than the contact distance"
        ),
        "{i:?}"
    );
    assert!(has(&i, "repulsion.obstacle.cutoff", ">= 0.05 m"), "{i:?}");
    // Peers: contact at 2 robots.radius = 0.1 m; 0.08 is above one radius.
    let i = issues_with("k = 0.3\ns = 2.5", "k = 0.3\ns = 2.5\ncutoff = 0.08");
    assert!(has(&i, "repulsion.robot.cutoff", ">= 0.1 m"), "{i:?}");
    // At the contact distance it is accepted.
    assert_eq!(
        issues_with("k = 1.0\ns = 8.0", "k = 1.0\ns = 8.0\ncutoff = 0.05"),
        Vec::<String>::new()
    );
}

#[test]
fn a_goal_pull_that_overflows_is_refused() {
    let i = issues_with("lambda = 0.5", "lambda = 1e300");
    assert!(has(&i, "virtual_agent.lambda", "too large"), "{i:?}");
    // 1e140 across the passage's ~10 m is within 2^500 N.
    assert_eq!(
        issues_with("lambda = 0.5", "lambda = 1e140"),
        Vec::<String>::new()
    );
}

#[test]
fn coordinates_whose_distances_overflow_are_refused() {
    let i = issues_with("goal = [4.0, 0.0]", "goal = [1e308, 1e308]");
    assert!(
        has(&i, "virtual_agent.goal", "overflow when squared"),
        "{i:?}"
    );
    // Named once: not also as a goal pull across an infinite extent.
    assert_eq!(i.len(), 1, "{i:?}");
    let i = issues_with("[-4.6, 0.5]", "[-4.6, 1e200]");
    assert!(has(&i, "robots.start[0]", "beyond"), "{i:?}");
}

#[test]
fn forces_that_overflow_are_refused_naming_the_field() {
    let i = issues_with("k = 0.3\ns = 2.5", "k = 1e300\ns = 2.5");
    assert!(has(&i, "repulsion.robot.k", "4 peers"), "{i:?}");
    let i = issues_with("gain = 3.0", "gain = 1e300");
    assert!(has(&i, "fpf.gain", "too large"), "{i:?}");
    let i = issues_with("kv = 2.0", "kv = 1e300");
    assert!(has(&i, "fpf.kv", "too large"), "{i:?}");
    let i = issues_with(
        "obstacle_repulsion = { form = \"exponential\", k = 0.5",
        "obstacle_repulsion = { form = \"exponential\", k = 1e300",
    );
    assert!(
        has(&i, "virtual_agent.obstacle_repulsion.k", "obstacle blocks"),
        "{i:?}"
    );
}

#[test]
fn a_damping_the_euler_step_amplifies_is_refused() {
    // dt = 0.01: c * dt >= 2 from c = 200 on.
    let i = issues_with("damping = 3.0", "damping = 200.0");
    assert!(has(&i, "dynamics.damping", "c * dt < 2"), "{i:?}");
    assert_eq!(
        issues_with("damping = 3.0", "damping = 199.0"),
        Vec::<String>::new()
    );
}

#[test]
fn a_tiny_fpf_radius_is_named_as_too_small() {
    let b = base().replacen("s1 = 1.0\ns2 = 2.4", "varsigma = 2.4\nradius = 1e-300", 1);
    let i = issues(&b);
    assert!(has(&i, "fpf.radius", "too small"), "{i:?}");
    assert!(has(&i, "fpf.radius", "give a radius of at least"), "{i:?}");
    assert!(!i.iter().any(|m| m.contains("s1^2")), "{i:?}");
    let i = issues(&base().replacen("s1 = 1.0\ns2 = 2.4", "s1 = 1e200\ns2 = 2.4e200", 1));
    assert!(has(&i, "fpf.s2", "too large"), "{i:?}");
}

#[test]
fn force_bound_is_two_to_the_500() {
    assert_eq!(formation::scenario::FORCE_BOUND, 2f64.powi(500));
}

#[test]
fn every_shipped_scenario_is_within_the_physical_bounds() {
    let dir = common::scenarios_dir();
    let mut files = Vec::new();
    for sub in [
        dir.clone(),
        dir.join("maps"),
        dir.join("stress"),
        dir.join("shapes"),
    ] {
        for e in std::fs::read_dir(&sub).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                files.push(p);
            }
        }
    }
    assert!(files.len() >= 15, "{files:?}");
    for p in files {
        Scenario::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
}

#[test]
fn a_passage_whose_length_overflows_is_refused() {
    // Found by tests/fuzz_scenarios.rs: its blocks could not be computed,
    // so its bounds were empty and the agent's state went NaN.
    let text = std::fs::read_to_string(common::scenarios_dir().join("passage.toml"))
        .unwrap()
        .replacen("to = [0.0, 3.0]", "to = [0.0, 3e154]", 1);
    let i = issues(&text);
    assert!(has(&i, "obstacles[0].to", "overflow when squared"), "{i:?}");
}

#[test]
fn a_malformed_obstacle_is_named_by_its_index() {
    // toml points only at the obstacle's header; the message says which.
    let text = base().replacen(
        "vertices = [[-0.15, -3.0]",
        "vertices = [[], [-0.15, -3.0]",
        1,
    );
    let e = Scenario::from_toml(&text)
        .expect_err("malformed")
        .to_string();
    assert!(e.starts_with("obstacles[1]: "), "{e}");
}

#[test]
fn a_malformed_obstacle_is_quoted_at_its_own_field() {
    // The second obstacle misspells `vertices`: the message quotes that
    // line, not the list's first `[[obstacles]]` header.
    let text = base().replacen("vertices = [[-0.15, -3.0]", "vertixes = [[-0.15, -3.0]", 1);
    let line = text
        .lines()
        .position(|l| l.starts_with("vertixes"))
        .expect("the edited line")
        + 1;
    let e = Scenario::from_toml(&text)
        .expect_err("malformed")
        .to_string();
    assert!(
        e.starts_with("obstacles[1]: unknown field `vertixes`"),
        "{e}"
    );
    assert!(e.contains(&format!("(at line {line}: `vertixes = ")), "{e}");
    assert!(!e.contains("[[obstacles]]"), "{e}");
}
