//! The `passage` obstacle is exactly its two blocks: corners, distances,
//! forces and whole runs equal those of the two polygons.

mod common;

use formation::field::{Repulsion, RepulsionForm};
use formation::obstacle::{min_clearance, Obstacle};
use formation::Scenario;
use nalgebra::Vector2;

fn wall(gap: f64, gap_offset: f64) -> Obstacle {
    Obstacle::Passage {
        from: [0.0, -3.0],
        to: [0.0, 3.0],
        thickness: 0.3,
        gap,
        gap_offset,
    }
}

fn passage() -> Scenario {
    Scenario::load(&common::scenarios_dir().join("passage.toml")).unwrap()
}

#[test]
fn the_blocks_are_the_walls_of_the_narrow_passage() {
    let [a, b] = wall(1.0, 0.0).blocks().unwrap();
    assert_eq!(
        a,
        [[0.15, -3.0], [0.15, -0.5], [-0.15, -0.5], [-0.15, -3.0]]
    );
    assert_eq!(b, [[0.15, 0.5], [0.15, 3.0], [-0.15, 3.0], [-0.15, 0.5]]);
    let [_, up] = wall(0.5, 1.0).blocks().unwrap();
    assert_eq!(
        up[0],
        [0.15, 1.25],
        "the gap is [0.75, 1.25] above the middle"
    );
    assert_eq!(wall(1.0, 0.0).bounds(), ([-0.15, -3.0], [0.15, 3.0]));
}

#[test]
fn distances_and_forces_are_those_of_the_two_polygons() {
    let o = wall(0.8, 0.3);
    let polys = o.primitives();
    assert_eq!(polys.len(), 2);
    let rep = Repulsion {
        form: RepulsionForm::Exponential,
        k: 1.0,
        s: 8.0,
        cutoff: None,
    };
    for i in -20..=20 {
        for j in -40..=40 {
            let q = Vector2::new(i as f64 * 0.037, j as f64 * 0.081);
            let clearance = o.nearest(q).clearance();
            assert_eq!(clearance, min_clearance(&polys, q), "at {q:?}");
            assert_eq!(o.contains(q), polys.iter().any(|p| p.contains(q)));
            let sum = polys[0].force(&rep, q) + polys[1].force(&rep, q);
            assert_eq!(o.force(&rep, q), sum, "at {q:?}");
        }
    }
}

#[test]
fn a_run_with_a_passage_is_the_run_with_its_two_polygons() {
    let mut s = passage();
    s.max_ticks = 3000;
    let mut polygons = s.clone();
    polygons.obstacles = s.obstacles[0].primitives();
    let (a, b) = (
        common::run(&s, "passage"),
        common::run(&polygons, "passage-polys"),
    );
    assert_eq!(a.trace_digest, b.trace_digest);
    assert_eq!(a.route, b.route);
}

#[test]
fn bad_passages_name_the_field_and_the_fix() {
    let issues = |o: Obstacle| {
        let mut s = passage();
        s.obstacles = vec![o];
        s.validate().unwrap_err().to_string()
    };
    let wide = issues(wall(6.0, 0.0));
    assert!(
        wide.contains("obstacles[0].gap") && wide.contains("narrow the gap"),
        "{wide}"
    );
    let off = issues(wall(1.0, 2.6));
    assert!(
        off.contains("obstacles[0].gap") && off.contains("gap_offset"),
        "{off}"
    );
    let neg = issues(wall(-0.1, 0.0));
    assert!(neg.contains("obstacles[0].gap"), "{neg}");
    let flat = issues(Obstacle::Passage {
        from: [1.0, 1.0],
        to: [1.0, 1.0],
        thickness: 0.3,
        gap: 0.5,
        gap_offset: 0.0,
    });
    assert!(flat.contains("obstacles[0].to"), "{flat}");
    let thin = issues(Obstacle::Passage {
        from: [0.0, -3.0],
        to: [0.0, 3.0],
        thickness: 0.0,
        gap: 0.5,
        gap_offset: 0.0,
    });
    assert!(thin.contains("obstacles[0].thickness"), "{thin}");
}

#[test]
fn a_gap_narrower_than_the_squeeze_warns_and_one_narrower_than_a_robot_is_refused() {
    let with_gap = |gap: f64| {
        let mut s = passage();
        s.obstacles = vec![wall(gap, 0.0)];
        s
    };
    let none = with_gap(1.0);
    let (model, init) = none.compile().unwrap();
    let need = formation::feasibility::squeeze_width(&model);
    assert!(need > 0.4 && need < 1.0, "{need}");
    assert!(formation::feasibility::warnings(&none, &model, init.route.as_ref()).is_empty());
    let tight = with_gap(0.9 * need);
    let (model, init) = tight.compile().unwrap();
    let w = formation::feasibility::warnings(&tight, &model, init.route.as_ref());
    assert!(
        w.len() == 1 && w[0].starts_with("obstacles[0].gap:"),
        "{w:?}"
    );
    let shut = with_gap(0.09).validate().unwrap_err().to_string();
    assert!(
        shut.contains("obstacles[0].gap") && shut.contains("narrower than one robot"),
        "{shut}"
    );
}

#[test]
fn a_narrow_gap_between_two_polygons_warns_and_names_both() {
    let as_polygons = |gap: f64| {
        let mut s = passage();
        let [a, b] = wall(gap, 0.0).blocks().unwrap();
        s.obstacles = vec![
            Obstacle::Polygon {
                vertices: a.to_vec(),
            },
            Obstacle::Polygon {
                vertices: b.to_vec(),
            },
        ];
        s
    };
    let warns = |s: &Scenario| {
        let (model, init) = s.compile().unwrap();
        formation::feasibility::warnings(s, &model, init.route.as_ref())
    };
    let (model, _) = passage().compile().unwrap();
    let need = formation::feasibility::squeeze_width(&model);
    assert!(warns(&as_polygons(1.0)).is_empty());
    let w = warns(&as_polygons(0.9 * need));
    assert!(
        w.iter().any(
            |w| w.starts_with("obstacles[0], obstacles[1]: the gap between them is")
                && w.contains("squeeze through")
        ),
        "{w:?}"
    );
    let w = warns(&as_polygons(0.09));
    assert!(
        w.iter()
            .any(|w| w.starts_with("obstacles[0], obstacles[1]:")
                && w.contains("no robot passes between them")),
        "{w:?}"
    );
}

#[test]
fn many_narrow_gaps_are_named_up_to_a_bound_then_counted() {
    let mut s = passage();
    // Twelve posts 0.2 m apart in a row far from the start and the goal:
    // eleven gaps narrower than the squeeze width.
    s.obstacles = (0..12)
        .map(|k| Obstacle::Point {
            at: [0.0, 10.0 + 0.2 * k as f64],
        })
        .collect();
    let (model, init) = s.compile().unwrap();
    let w = formation::feasibility::warnings(&s, &model, init.route.as_ref());
    let named = w
        .iter()
        .filter(|w| w.contains("the gap between them"))
        .count();
    assert_eq!(named, 8, "{w:?}");
    assert!(
        w.iter()
            .any(|w| w.starts_with("obstacles: ") && w.contains("more pairs")),
        "{w:?}"
    );
}
