//! Formations that change shape: the corridor the ring stalls in, passed
//! as a column; a user's ellipse that turns with the route; and the
//! paper's gap, still squeezed through as a ring.

mod common;

use common::{run, scenarios_dir};
use formation::metrics::Metrics;
use formation::Scenario;

fn load(name: &str) -> Scenario {
    Scenario::load(&scenarios_dir().join(name)).expect("shipped scenario loads")
}

fn assert_arrived(m: &Metrics) {
    assert_eq!(m.stop_reason, "settled", "{m:#?}");
    assert!(m.reached_goal);
    assert_eq!(m.collisions.robot_robot, 0, "{:?}", m.collisions);
    assert_eq!(m.collisions.robot_obstacle, 0, "{:?}", m.collisions);
    assert_eq!(m.formation.final_members, m.robots, "no robot left behind");
    assert!(
        m.formation.final_shape_error_ratio < 0.02,
        "place error {} of the shape's size",
        m.formation.final_shape_error_ratio
    );
}

#[test]
fn a_corridor_longer_than_the_ring_is_passed_as_a_column() {
    let s = load("shapes/corridor.toml");
    let m = run(&s, "corridor");
    assert_arrived(&m);
    let sh = m.shape.as_ref().expect("shape metrics");
    // One flattening ahead of the corridor, one return to the ring after.
    assert_eq!(sh.changes.len(), 2, "{:?}", sh.changes);
    assert!(sh.changes[0].axes[1] < 0.2, "{:?}", sh.changes[0]);
    assert!(
        sh.changes[0].reason.contains("0.70 m wide"),
        "{:?}",
        sh.changes[0]
    );
    assert_eq!(sh.changes[1].axes, [1.0, 1.0]);
    assert!(sh.changes[0].tick < sh.changes[1].tick);
    assert!(sh.min_across < 0.2);
    // Back to the paper's regular pentagon at the goal.
    assert_eq!(m.formation.final_shape_axes, [1.0, 1.0]);
    assert!(m.formation.final_side_cv <= s.stop.settle_side_cv);
}

#[test]
fn a_fixed_ring_stalls_where_the_column_passes() {
    // The contrast that makes the tests here mean something: in a corridor
    // 0.5 m wide and 4 m long the paper's ring alone is held by the walls,
    // while the adapting shape passes.
    let text = std::fs::read_to_string(scenarios_dir().join("shapes/corridor_sweep.toml"))
        .expect("reads")
        .replace("gap = 0.7", "gap = 0.5");
    let mut s = Scenario::from_toml(&text).expect("parses");
    assert_arrived(&run(&s, "corridor_05"));
    s.formation.adapt = formation::shape::Adapt::Off;
    let m = run(&s, "corridor_05_fixed");
    assert_eq!(m.stop_reason, "stalled", "{m:#?}");
    assert!(!m.reached_goal);
    assert!(m.shape.as_ref().expect("shape").changes.is_empty());
}

#[test]
fn the_column_passes_the_shipped_corridor_sooner_than_the_ring() {
    // 0.7 m wide: the ring gets through too (robots held at the mouth head
    // for the agent), but the column does not wait for them.
    let mut s = load("shapes/corridor.toml");
    let column = run(&s, "corridor_column");
    s.formation.adapt = formation::shape::Adapt::Off;
    let ring = run(&s, "corridor_ring");
    let (a, b) = (column.time_to_goal_s, ring.time_to_goal_s);
    assert!(
        a.zip(b).is_some_and(|(a, b)| a < b),
        "column {a:?} s, ring {b:?} s"
    );
}

#[test]
fn a_users_ellipse_turns_with_the_route_and_settles_on_its_curve() {
    let s = load("shapes/ellipse_turn.toml");
    let m = run(&s, "ellipse_turn");
    assert_arrived(&m);
    assert_eq!(m.formation.final_shape_axes, [1.4, 0.7]);
    let sh = m.shape.as_ref().expect("shape");
    assert_eq!(sh.shape, "ellipse");
    assert!(sh.changes.is_empty(), "{:?}", sh.changes);
}

#[test]
fn the_papers_gap_is_squeezed_through_as_a_ring() {
    // A gap shorter than the formation: no change of shape, so the
    // paper's behaviour (and its digest, pinned in host_independent.rs).
    for name in ["narrow_passage.toml", "passage.toml"] {
        let s = load(name);
        let m = run(&s, name);
        assert_eq!(m.stop_reason, "settled", "{name}");
        let sh = m.shape.as_ref().expect("shape");
        assert!(sh.changes.is_empty(), "{name}: {:?}", sh.changes);
        assert_eq!(sh.stretches.len(), 1, "{name}: {:?}", sh.stretches);
        assert_eq!(sh.stretches[0].axes, [1.0, 1.0], "{name}");
        assert!(sh.stretches[0].narrow_length < 2.0 * m.formation.equilibrium_radius);
    }
}

#[test]
fn bad_formation_fields_are_named() {
    let text = std::fs::read_to_string(scenarios_dir().join("shapes/ellipse_turn.toml"))
        .expect("reads")
        .replace("across = 0.7", "across = -0.7\nturn_rate = 0.0");
    let s = Scenario::from_toml(&text).expect("parses");
    let issues = s.validate().expect_err("refused");
    let paths: Vec<_> = issues.0.iter().map(|i| i.path.as_str()).collect();
    assert!(paths.contains(&"formation.across"), "{paths:?}");
    assert!(paths.contains(&"formation.turn_rate"), "{paths:?}");
    let ring = text.replace("shape = \"ellipse\"", "shape = \"ring\"");
    let issues = Scenario::from_toml(&ring)
        .expect("parses")
        .validate()
        .expect_err("a ring with axes is refused");
    assert!(
        issues.0.iter().any(|i| i.path == "formation.shape"),
        "{issues}"
    );
    let unknown = text.replace("[formation]", "[formation]\nwobble = 1");
    let e = Scenario::from_toml(&unknown).expect_err("unknown field");
    assert!(e.to_string().contains("wobble"), "{e}");
}

#[test]
fn a_goal_in_a_corner_gets_a_shape_that_fits_and_settles() {
    let mut s = load("shapes/goal_corner.toml");
    let m = run(&s, "goal_corner");
    assert_arrived(&m);
    let fit = m
        .shape
        .as_ref()
        .and_then(|sh| sh.goal_fit.clone())
        .expect("fitted");
    assert!(fit.axes[0] < 1.0 && fit.axes[1] < 1.0, "{fit:?}");
    assert_eq!(m.formation.final_shape_axes, fit.axes);
    // The places keep the settle clearance from both walls.
    assert!(m.min_obstacle_clearance.expect("obstacles") > 0.6, "{m:#?}");
    // The paper's ring at the same goal reaches it but never settles: the
    // walls hold two robots off their places.
    s.formation.adapt = formation::shape::Adapt::Off;
    s.max_ticks = 12000;
    let fixed = run(&s, "goal_corner_fixed");
    assert!(fixed.reached_goal);
    assert_eq!(fixed.stop_reason, "max_ticks", "{fixed:#?}");
}

#[test]
fn a_goal_where_no_shape_fits_is_refused_naming_the_obstacle() {
    let text = std::fs::read_to_string(scenarios_dir().join("shapes/goal_corner.toml"))
        .expect("reads")
        .replace("goal = [4.7, 1.3]", "goal = [5.5, 0.5]");
    let s = Scenario::from_toml(&text).expect("parses");
    let issues = s.validate().expect_err("refused");
    let i = issues
        .0
        .iter()
        .find(|i| i.path == "virtual_agent.goal")
        .expect("on the goal");
    assert!(i.message.contains("fits at the goal in no shape"), "{i:?}");
    assert!(i.message.contains("obstacles["), "{i:?}");
    // With a fixed shape the same goal is the user's to choose.
    let fixed = text.replace(
        "[[obstacles]]\ntype = \"polygon\"\nvertices = [[-2.0",
        "[formation]\nadapt = \"off\"\n\n[[obstacles]]\ntype = \"polygon\"\nvertices = [[-2.0",
    );
    assert!(Scenario::from_toml(&fixed)
        .expect("parses")
        .validate()
        .is_ok());
}
