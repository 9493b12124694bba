//! Maps a user writes: the shipped maps and variants the tests generate
//! reach the goal without collisions (recomputed from `trace.csv`), with the
//! virtual agent never inside an obstacle, and re-form; goals no route
//! reaches are refused; a run that cannot finish stops as `stalled`.

mod common;

use common::{scenarios_dir, temp_dir};
use formation::metrics::Metrics;
use formation::obstacle::{min_clearance, Obstacle};
use formation::sim::{simulate, OutputOptions};
use formation::Scenario;
use nalgebra::Vector2;

fn map(name: &str) -> Scenario {
    Scenario::load(&scenarios_dir().join("maps").join(name)).expect("shipped map loads")
}

/// Runs with a trace and checks it: the counts recomputed from
/// `trace.csv`: (robot-robot pairs closer than 2r, robot-obstacle ticks
/// closer than r, ticks with the agent inside an obstacle).
fn run_checked(s: &Scenario, tag: &str) -> (Metrics, [usize; 3]) {
    let out = temp_dir(tag);
    let m = simulate(s, &out, OutputOptions::default(), &|| false).expect("simulate");
    let text = std::fs::read_to_string(out.join("trace.csv")).expect("trace");
    let _ = std::fs::remove_dir_all(&out);
    (m, recount(s, &text))
}

fn recount(s: &Scenario, trace: &str) -> [usize; 3] {
    let r = s.robots.radius;
    let mut counts = [0; 3];
    let mut tick_rows: Vec<(i64, Vector2<f64>)> = Vec::new();
    let mut current = None;
    let flush = |rows: &mut Vec<(i64, Vector2<f64>)>, counts: &mut [usize; 3]| {
        let robots: Vec<Vector2<f64>> = rows
            .iter()
            .filter(|(id, _)| *id >= 0)
            .map(|x| x.1)
            .collect();
        for (i, a) in robots.iter().enumerate() {
            counts[0] += robots[i + 1..]
                .iter()
                .filter(|b| (a - *b).norm() < 2.0 * r)
                .count();
            counts[1] += usize::from(min_clearance(&s.obstacles, *a) < r);
        }
        for (_, va) in rows.iter().filter(|(id, _)| *id < 0) {
            counts[2] += usize::from(s.obstacles.iter().any(|o: &Obstacle| o.contains(*va)));
        }
        rows.clear();
    };
    for line in trace.lines().skip(1) {
        let f: Vec<f64> = line
            .split(',')
            .map(|x| x.parse().expect("number"))
            .collect();
        if current != Some(f[0]) {
            flush(&mut tick_rows, &mut counts);
            current = Some(f[0]);
        }
        tick_rows.push((f[1] as i64, Vector2::new(f[2], f[3])));
    }
    flush(&mut tick_rows, &mut counts);
    counts
}

fn assert_through(s: &Scenario, tag: &str) {
    let (m, counts) = run_checked(s, tag);
    assert!(
        m.reached_goal,
        "{tag}: goal not reached: {} {:?}",
        m.stop_reason, m.stall
    );
    assert_eq!(
        counts,
        [0, 0, 0],
        "{tag}: collisions / agent inside, from the trace"
    );
    assert_eq!(
        m.collisions.robot_robot + m.collisions.robot_obstacle,
        0,
        "{tag}"
    );
    assert!(
        m.formation.final_side_cv < 0.02,
        "{tag}: side cv {}",
        m.formation.final_side_cv
    );
    assert!(m.route.is_some(), "{tag}: no route in the metrics");
}

#[test]
fn every_shipped_map_is_passed_without_collision_and_reforms() {
    for name in [
        "offset_gap",
        "u_cup",
        "zig_zag",
        "thick_wall",
        "maze",
        "weak_gains",
    ] {
        assert_through(&map(&format!("{name}.toml")), name);
    }
}

/// A wall at `x` (thickness 0.3) from y = -6 to 6 with a gap of `width`
/// centred at `y`.
fn wall(x: f64, y: f64, width: f64) -> String {
    let (lo, hi) = (y - width / 2.0, y + width / 2.0);
    let (a, b) = (x - 0.15, x + 0.15);
    format!(
        "[[obstacles]]\ntype = \"polygon\"\nvertices = [[{a}, -6.0], [{b}, -6.0], [{b}, {lo}], [{a}, {lo}]]\n\
         [[obstacles]]\ntype = \"polygon\"\nvertices = [[{a}, {hi}], [{b}, {hi}], [{b}, 6.0], [{a}, 6.0]]\n"
    )
}

/// The offset-gap map with other obstacles and goal.
fn variant(obstacles: &str, goal: [f64; 2]) -> Scenario {
    let base = std::fs::read_to_string(scenarios_dir().join("maps/offset_gap.toml")).unwrap();
    let head = base.split("[[obstacles]]").next().unwrap();
    let head = head.replace(
        "goal = [4.0, 0.0]",
        &format!("goal = [{}, {}]", goal[0], goal[1]),
    );
    Scenario::from_toml(&format!(
        "{head}{obstacles}\n[stop]\ngoal_tolerance = 0.05\n"
    ))
    .expect("variant parses")
}

#[test]
fn maps_the_tests_do_not_ship_are_passed_too() {
    let cases = [
        ("gap below", wall(0.5, -1.4, 1.0), [4.0, 0.5]),
        ("gap high", wall(-0.5, 2.3, 1.1), [4.0, -0.5]),
        (
            "zig-zag",
            wall(-1.2, -1.1, 1.0) + &wall(1.6, 1.0, 1.0),
            [4.5, 0.0],
        ),
        ("narrow thick", wall(0.0, 0.6, 0.85), [4.0, 0.0]),
    ];
    for (tag, obstacles, goal) in cases {
        assert_through(&variant(&obstacles, goal), tag);
    }
}

#[test]
fn the_safety_filter_keeps_weak_gains_out_of_the_wall() {
    let on = map("weak_gains.toml");
    let mut off = on.clone();
    off.dynamics.safety = formation::scenario::Safety::Off;
    let (m_off, c_off) = run_checked(&off, "weak_off");
    // The paper's plain dynamics: robots are pulled into the wall.
    assert!(
        c_off[1] > 0 && m_off.collisions.robot_obstacle > 0,
        "{c_off:?}"
    );
    let (m_on, c_on) = run_checked(&on, "weak_on");
    assert_eq!(c_on, [0, 0, 0]);
    assert!(m_on.safety.robot_steps > 0 && !m_on.safety.robots.is_empty());
    assert!(m_on.reached_goal);
}

#[test]
fn without_a_route_the_offset_gap_is_not_passed() {
    // The textbook local minimum the route cures.
    let mut s = map("offset_gap.toml");
    s.route.enabled = false;
    s.max_ticks = 20000;
    let (m, _) = run_checked(&s, "no_route");
    assert!(!m.reached_goal);
    assert!(m.route.is_none());
}

#[test]
fn an_enclosed_goal_is_refused_naming_the_obstacles() {
    let ring = "[[obstacles]]\ntype = \"polygon\"\nvertices = [[2.0, -2.0], [6.0, -2.0], [6.0, -1.7], [2.0, -1.7]]\n\
        [[obstacles]]\ntype = \"polygon\"\nvertices = [[2.0, 1.7], [6.0, 1.7], [6.0, 2.0], [2.0, 2.0]]\n\
        [[obstacles]]\ntype = \"polygon\"\nvertices = [[2.0, -1.7], [2.3, -1.7], [2.3, 1.7], [2.0, 1.7]]\n\
        [[obstacles]]\ntype = \"polygon\"\nvertices = [[5.7, -1.7], [6.0, -1.7], [6.0, 1.7], [5.7, 1.7]]\n";
    let e = variant(ring, [4.0, 0.0])
        .validate()
        .expect_err("enclosed goal refused");
    let text = e.to_string();
    assert!(text.contains("virtual_agent.goal"), "{text}");
    assert!(text.contains("obstacles[2]"), "{text}");
}

#[test]
fn a_gap_narrower_than_a_robot_is_refused() {
    // 0.1 m: a robot (0.05 m radius, 1.2 radii of clearance) cannot pass,
    // and the walls close the map from y = -6 to 6 ... but the ends are
    // open, so close them too.
    let mut obstacles = wall(0.0, 0.0, 0.1);
    obstacles += "[[obstacles]]\ntype = \"polygon\"\nvertices = [[-0.15, 6.0], [0.15, 6.0], [0.15, 40.0], [-0.15, 40.0]]\n";
    obstacles += "[[obstacles]]\ntype = \"polygon\"\nvertices = [[-0.15, -40.0], [0.15, -40.0], [0.15, -6.0], [-0.15, -6.0]]\n";
    obstacles += "[[obstacles]]\ntype = \"polygon\"\nvertices = [[-40.0, 40.0], [40.0, 40.0], [40.0, 41.0], [-40.0, 41.0]]\n";
    obstacles += "[[obstacles]]\ntype = \"polygon\"\nvertices = [[-40.0, -41.0], [40.0, -41.0], [40.0, -40.0], [-40.0, -40.0]]\n";
    obstacles += "[[obstacles]]\ntype = \"polygon\"\nvertices = [[-41.0, -41.0], [-40.0, -41.0], [-40.0, 41.0], [-41.0, 41.0]]\n";
    obstacles += "[[obstacles]]\ntype = \"polygon\"\nvertices = [[40.0, -41.0], [41.0, -41.0], [41.0, 41.0], [40.0, 41.0]]\n";
    let e = variant(&obstacles, [4.0, 0.0])
        .validate()
        .expect_err("refused");
    let text = e.to_string();
    assert!(
        text.contains("virtual_agent.goal") && text.contains("obstacles["),
        "{text}"
    );
}

#[test]
fn a_slit_only_the_agent_fits_through_stops_as_stalled() {
    // The goal in a box whose only opening is a 0.14 m slit: a robot
    // (0.1 m wide) fits geometrically, but the walls' repulsion at the
    // slit outpulls the FPF; no detour exists, so the run stalls.
    let box_ = "[[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, -3.0], [7.0, -3.0], [7.0, -2.7], [1.0, -2.7]]\n\
        [[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, 2.7], [7.0, 2.7], [7.0, 3.0], [1.0, 3.0]]\n\
        [[obstacles]]\ntype = \"polygon\"\nvertices = [[6.7, -2.7], [7.0, -2.7], [7.0, 2.7], [6.7, 2.7]]\n\
        [[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, -2.7], [1.3, -2.7], [1.3, -0.07], [1.0, -0.07]]\n\
        [[obstacles]]\ntype = \"polygon\"\nvertices = [[1.0, 0.07], [1.3, 0.07], [1.3, 2.7], [1.0, 2.7]]\n";
    let mut s = variant(box_, [4.0, 0.0]);
    s.max_ticks = 60000;
    let (m, counts) = run_checked(&s, "slit");
    assert_eq!(m.stop_reason, "stalled", "{:?}", m.stall);
    assert!(m.ticks < s.max_ticks);
    let stall = m.stall.expect("stall recorded");
    assert!(stall.reason.contains("no progress"), "{stall:?}");
    // Robots are named when they lag; here the pacing may hold the agent
    // back with them, and then only the agent's lack of progress is.
    assert!(stall
        .robots
        .iter()
        .all(|r| r.lag > 0.2 && r.stalled_s >= 0.0));
    let route = m.route.expect("route");
    assert_eq!(route.replans.len(), 2, "{route:?}");
    assert_eq!(counts[0] + counts[1], 0);
}

#[test]
fn a_robot_that_lags_without_closing_in_is_told_to_follow_the_trail() {
    use formation::agent::AgentPlanner;
    use formation::dynamics::{SliceSnapshot, Trailed};
    use formation::AgentState;
    let s = map("offset_gap.toml");
    let (model, init) = s.compile().expect("valid");
    let mut planner = AgentPlanner::new(&model, init.route, 5);
    let va = AgentState::at_rest([-4.0, 0.0]);
    // Robots 1-4 on their ring; robot 0 stands 2 m beyond it, in sight of
    // the agent.
    let ring = model.equilibrium_radius(5);
    let mut robots: Vec<_> = (0..5)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / 5.0;
            Some(AgentState::at_rest([-4.0 + ring * a.cos(), ring * a.sin()]))
        })
        .collect();
    robots[0] = Some(AgentState::at_rest([-4.0, -2.8]));
    let third = model.route.stall_ticks / 3;
    for tick in 0..=third {
        let snap = SliceSnapshot {
            va,
            robots: &robots,
        };
        assert!(planner.observe(&model, tick, 0.05, &snap).is_none());
        assert_eq!(planner.following()[0], tick >= third, "tick {tick}");
        assert!(!planner.following()[1..].iter().any(|&f| f), "in place");
    }
    // Told to follow, it heads for the newest trail point it sees on its
    // way to the agent, else for the agent (which is on the route), rather
    // than for its place; not told, the FPF pulls it.
    let snap = SliceSnapshot {
        va,
        robots: &robots,
    };
    let trail = [
        nalgebra::Vector2::new(-4.0, -1.0),
        nalgebra::Vector2::new(1.0, -1.0),
    ];
    let told = [true, false, false, false, false];
    let view = |follow: &'static [bool]| Trailed {
        snap: &snap,
        trail: &trail,
        follow,
        shape: formation::shape::ShapeFrame::RING,
    };
    let q = nalgebra::Vector2::new(-4.0, -2.8);
    assert_eq!(model.trail_target(&view(&[]), 0, q, va.pos), None);
    let follow: &'static [bool] = Box::leak(Box::new(told));
    assert_eq!(
        model.trail_target(&view(follow), 0, q, va.pos),
        Some(trail[0])
    );
    let behind = [nalgebra::Vector2::new(-4.0, -4.0)];
    let behind_only = Trailed {
        snap: &snap,
        trail: &behind,
        follow,
        shape: formation::shape::ShapeFrame::RING,
    };
    assert_eq!(
        model.trail_target(&behind_only, 0, q, va.pos),
        Some(va.pos),
        "a point behind it is not on its way"
    );
    // Behind the wall, out of the agent's sight, it heads for the trail.
    let beyond = nalgebra::Vector2::new(0.5, -2.8);
    assert!(!model.visible(beyond, va.pos, 0.0));
    assert_eq!(
        model.trail_target(&view(follow), 0, beyond, va.pos),
        Some(trail[1])
    );
    // Out of its sight too, the trail's first point alone (the route's
    // start) guides only a robot told to follow.
    let start_only = Trailed {
        snap: &snap,
        trail: &trail[..1],
        follow: &[],
        shape: formation::shape::ShapeFrame::RING,
    };
    assert_eq!(model.trail_target(&start_only, 0, beyond, va.pos), None);
    // Closing in clears it.
    robots[0] = Some(AgentState::at_rest([-4.0, -0.9]));
    let snap = SliceSnapshot {
        va,
        robots: &robots,
    };
    planner.observe(&model, third + 1, 0.05, &snap);
    assert!(!planner.following()[0]);
}
