//! The robot-robot cut-off: the reference simulator's spatial grid and a
//! robot process's full scan give bit-identical steps, and the force the
//! cut-off drops is within its documented bound.

use formation::dynamics::{
    grid_cell, near_in_order, step_robot, step_robot_among, AgentState, NeighbourGrid, SearchHint,
    SliceSnapshot,
};
use formation::sim::Simulation;
use formation::{Model, Scenario};
use nalgebra::Vector2;
use proptest::prelude::*;

fn scenario(n: usize, cutoff: Option<f64>) -> Scenario {
    let cut = cutoff.map(|c| format!("cutoff = {c}")).unwrap_or_default();
    let text = format!(
        r#"
name = "cutoff_{n}"
dt = 0.01
max_ticks = 200
[robots]
count = {n}
radius = 0.05
random = {{ seed = 7, min = [-6.0, -6.0], max = [6.0, 6.0], min_separation = 0.12 }}
[fpf]
kv = 2.0
varsigma = 2.4
radius = 3.0
gain = 3.0
[repulsion.robot]
k = 0.3
s = 2.5
{cut}
[repulsion.obstacle]
k = 1.0
s = 8.0
{cut}
[virtual_agent]
start = [0.0, 0.0]
goal = [8.0, 0.0]
max_speed = 0.2
obstacle_repulsion = {{ k = 0.5, s = 4.0 }}
[[obstacles]]
type = "point"
at = [4.0, 1.0]
[[obstacles]]
type = "segment"
a = [-3.0, -2.0]
b = [-1.0, -2.5]
[[obstacles]]
type = "polygon"
vertices = [[1.0, 3.0], [2.5, 3.0], [2.5, 4.0], [1.0, 4.0]]
[stop]
when_settled = false
"#
    );
    let s = Scenario::from_toml(&text).expect("parses");
    s.validate().expect("valid");
    s
}

fn model(cutoff: Option<f64>) -> Model {
    scenario(3, cutoff).compile().expect("compiles").0
}

fn bits(s: Option<AgentState>) -> Option<[u64; 4]> {
    s.map(|s| {
        [
            s.pos.x.to_bits(),
            s.pos.y.to_bits(),
            s.vel.x.to_bits(),
            s.vel.y.to_bits(),
        ]
    })
}

fn robots() -> impl Strategy<Value = Vec<Option<AgentState>>> {
    // Clustered and spread-out positions, some vacant slots, some robots at
    // the same x or y as others (cell boundaries).
    prop::collection::vec(
        (
            any::<bool>(),
            -8.0f64..8.0,
            -8.0f64..8.0,
            -0.3f64..0.3,
            -0.3f64..0.3,
            0u8..4,
        ),
        1..80,
    )
    .prop_map(|v| {
        v.into_iter()
            .map(|(member, x, y, vx, vy, snap)| {
                member.then(|| {
                    // Snap some coordinates onto a 0.5 m lattice: exact cell
                    // edges for the cut-offs below.
                    let (x, y) = match snap {
                        0 => ((x * 2.0).round() / 2.0, y),
                        1 => (x, (y * 2.0).round() / 2.0),
                        _ => (x, y),
                    };
                    AgentState {
                        pos: Vector2::new(x, y),
                        vel: Vector2::new(vx, vy),
                    }
                })
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn grid_scan_and_all_pairs_are_bit_identical(robots in robots(), c in prop::sample::select(vec![0.5, 1.0, 1.5, 2.0, 3.7]), hints in prop::collection::vec(0usize..80, 3)) {
        let m = model(Some(c));
        let snap = SliceSnapshot { va: AgentState::at_rest([0.3, -0.2]), robots: &robots };
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&snap, c);
        let ranked = grid.ranked().to_vec();
        let mut near = Vec::new();
        let mut published = Vec::new();
        for i in 0..robots.len() {
            if let Some(me) = robots[i] {
                // A robot's binary search in the published order finds
                // exactly the grid's neighbours.
                grid.near(me.pos, &mut near);
                prop_assert!(near_in_order(&snap, c, ranked.len(), |k| ranked[k], me.pos, &mut published, &mut SearchHint::default()));
                prop_assert_eq!(&near, &published);
                // From any hint (a search that starts where an earlier
                // tick's ended, or anywhere, even past the end): the same.
                let mut hint = SearchHint::default();
                for round in 0..2 {
                    if round == 0 {
                        hint = SearchHint::from_ranks([hints[0], hints[1], hints[2]]);
                    }
                    prop_assert!(near_in_order(&snap, c, ranked.len(), |k| ranked[k], me.pos, &mut published, &mut hint));
                    prop_assert_eq!(&near, &published);
                }
            }
            let scan = step_robot(&m, &snap, i);
            let all = step_robot_among(&m, &snap, i, 0..robots.len());
            let via_grid = match robots[i] {
                Some(me) => {
                    grid.near(me.pos, &mut near);
                    step_robot_among(&m, &snap, i, near.iter().copied())
                }
                None => None,
            };
            prop_assert_eq!(bits(scan), bits(all));
            prop_assert_eq!(bits(scan), bits(via_grid));
        }
    }

    #[test]
    fn grid_cells_are_floors(x in prop::num::f64::ANY, y in -1e6f64..1e6, c in 0.01f64..10.0) {
        let cell = NeighbourGrid::cell_size(c);
        let want = ((x / cell).floor() as i64, (y / cell).floor() as i64);
        prop_assert_eq!(grid_cell(c, Vector2::new(x, y)), want);
    }

    #[test]
    fn dropped_force_is_within_the_bound(robots in robots(), c in prop::sample::select(vec![1.0, 2.0, 3.0])) {
        let cut = model(Some(c));
        let full = model(None);
        let snap = SliceSnapshot { va: AgentState::at_rest([0.0, 0.0]), robots: &robots };
        for i in 0..robots.len() {
            let (Some(a), Some(b)) = (cut.robot_forces(&snap, i), full.robot_forces(&snap, i)) else { continue };
            let me = robots[i].unwrap().pos;
            let beyond = robots.iter().enumerate().filter(|&(j, r)| {
                j != i && r.is_some_and(|r| (r.pos - me).norm() > c)
            }).count();
            // The documented bound: at most one `magnitude(c)` per peer beyond c.
            let bound = beyond as f64 * cut.robot_repulsion.cutoff_error();
            prop_assert!((a.robots - b.robots).norm() <= bound * (1.0 + 1e-12) + 1e-15);
            prop_assert_eq!(a.fpf, b.fpf);
        }
    }
}

#[test]
fn a_published_order_that_does_not_fit_is_refused() {
    let robots: Vec<Option<AgentState>> = (0..50)
        .map(|i| {
            Some(AgentState::at_rest([
                (i % 7) as f64 * 0.9,
                (i / 7) as f64 * 0.9,
            ]))
        })
        .collect();
    let snap = SliceSnapshot {
        va: AgentState::at_rest([0.0, 0.0]),
        robots: &robots,
    };
    let mut grid = NeighbourGrid::default();
    grid.rebuild(&snap, 1.0);
    let ranked = grid.ranked().to_vec();
    let mut out = Vec::new();
    let p = robots[24].unwrap().pos;
    assert!(near_in_order(
        &snap,
        1.0,
        ranked.len(),
        |k| ranked[k],
        p,
        &mut out,
        &mut SearchHint::default()
    ));
    assert!(!out.is_empty());
    // A neighbour published in the wrong cell: refused, so the robot scans.
    let mut wrong = ranked.clone();
    let j = ranked.iter().position(|e| e.2 == out[0]).unwrap();
    wrong[j].2 = (wrong[j].2 + 7) % 50;
    assert!(!near_in_order(
        &snap,
        1.0,
        wrong.len(),
        |k| wrong[k],
        p,
        &mut out,
        &mut SearchHint::default()
    ));
    // A published neighbour that is not a member: refused.
    let mut holed = robots.clone();
    holed[ranked[j].2] = None;
    let snap2 = SliceSnapshot {
        va: snap.va,
        robots: &holed,
    };
    assert!(!near_in_order(
        &snap2,
        1.0,
        ranked.len(),
        |k| ranked[k],
        p,
        &mut out,
        &mut SearchHint::default()
    ));
}

#[test]
fn skipping_obstacles_out_of_reach_is_exact() {
    use formation::dynamics::Snapshot;
    for c in [0.3, 0.7, 1.5] {
        let m = model(Some(c));
        // A fine lattice over the obstacles and their surroundings,
        // including points exactly at box edges and beyond the cut-off.
        for ix in -120..=120 {
            for iy in -120..=120 {
                let q = [ix as f64 * 0.05, iy as f64 * 0.05];
                let robots = [Some(AgentState::at_rest(q))];
                let snap = SliceSnapshot {
                    va: AgentState::at_rest([0.0, 0.0]),
                    robots: &robots,
                };
                let got = m.robot_forces(&snap, 0).expect("member").obstacles;
                let p = snap.robot(0).expect("member").pos;
                let mut want = Vector2::zeros();
                for o in &m.obstacles {
                    want += o.force(&m.obstacle_repulsion, p);
                }
                assert_eq!(
                    [got.x.to_bits(), got.y.to_bits()],
                    [want.x.to_bits(), want.y.to_bits()],
                    "c = {c}, q = {q:?}"
                );
            }
        }
    }
}

#[test]
fn reference_with_grid_matches_a_full_scan_for_a_whole_run() {
    let s = scenario(120, Some(1.2));
    let mut sim = Simulation::new(&s).expect("valid");
    let (m, init) = s.compile().expect("compiles");
    let mut robots = init.robots;
    let mut va = init.va;
    let mut planner = formation::agent::AgentPlanner::new(&m, init.route, robots.len());
    for _ in 0..200 {
        sim.step();
        let snap = SliceSnapshot {
            va,
            robots: &robots,
        };
        let trailed = formation::dynamics::Trailed {
            snap: &snap,
            trail: planner.trail(),
            follow: planner.following(),
            shape: planner.shape(),
        };
        let next: Vec<_> = (0..robots.len())
            .map(|i| step_robot(&m, &trailed, i))
            .collect();
        va = planner.step(&m, &snap);
        robots = next;
        assert_eq!(
            robots.iter().map(|r| bits(*r)).collect::<Vec<_>>(),
            sim.robots().iter().map(|r| bits(*r)).collect::<Vec<_>>()
        );
        assert_eq!(bits(Some(va)), bits(Some(sim.va)));
    }
}

#[test]
fn a_cut_off_far_beyond_every_pair_changes_nothing() {
    // 100 m is beyond every pair here: same bits as no cut-off at all.
    let mut with = Simulation::new(&scenario(40, Some(100.0))).expect("valid");
    let mut without = Simulation::new(&scenario(40, None)).expect("valid");
    for _ in 0..100 {
        with.step();
        without.step();
    }
    assert_eq!(
        with.robots().iter().map(|r| bits(*r)).collect::<Vec<_>>(),
        without
            .robots()
            .iter()
            .map(|r| bits(*r))
            .collect::<Vec<_>>()
    );
}

/// The pruned clearance the metrics use equals the full scan's, bit for
/// bit, wherever it is below the threshold, and is at least the threshold
/// otherwise: with and without an obstacle cut-off (grid or scan), for
/// thresholds from inside an obstacle to infinity.
#[test]
fn pruned_clearance_is_the_full_scan_below_its_threshold() {
    let cases = [scenario(4, Some(1.5)), scenario(4, None)];
    let models: Vec<Model> = cases
        .iter()
        .map(|s| s.compile().expect("compiles").0)
        .collect();
    let thresholds = [-0.2, 0.0, 0.05, 0.3, 1.0, 1.5, 2.0, 6.0, f64::INFINITY];
    let below = std::cell::Cell::new(0);
    proptest!(ProptestConfig::with_cases(600), |(x in -8.0f64..8.0, y in -8.0f64..8.0, k in 0usize..9)| {
        for model in &models {
            let q = Vector2::new(x, y);
            let t = thresholds[k];
            let full = formation::obstacle::min_clearance(&model.obstacles, q);
            let got = model.min_clearance_below(q, t);
            if full < t {
                prop_assert_eq!(got.to_bits(), full.to_bits(), "q {:?} t {}", q, t);
                below.set(below.get() + 1);
            } else {
                prop_assert!(got >= t, "q {:?} t {}: {} < t (full {})", q, t, got, full);
            }
        }
    });
    assert!(
        below.get() > 100,
        "below the threshold in only {} cases",
        below.get()
    );
}
