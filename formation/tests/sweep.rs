//! Sweeps: paths into the TOML tree, the plan's runs and seeds, in-memory
//! runs equal to `simulate`'s, and a parallel runner that survives a panic.

mod common;

use formation::sweep::{
    parse_item, run_in_memory, run_parallel, Axis, Row, SweepError, SweepPlan, TreePath, Value,
    Verdict,
};
use formation::Scenario;

fn text(name: &str) -> String {
    std::fs::read_to_string(common::scenarios_dir().join(name)).unwrap()
}

/// `self_organize_5` cut to `ticks` ticks: a short run with random starts.
fn short_random(ticks: u64) -> String {
    text("self_organize_5.toml").replace("max_ticks = 20000", &format!("max_ticks = {ticks}"))
}

fn axis(path: &str, values: &[&str]) -> Axis {
    Axis {
        path: TreePath::parse(path).unwrap(),
        values: values.iter().map(|v| parse_item(v)).collect(),
    }
}

#[test]
fn paths_set_values_and_name_their_errors() {
    let mut tree: toml::Table = toml::from_str(&text("narrow_passage.toml")).unwrap();
    TreePath::parse("robots.count")
        .unwrap()
        .set(&mut tree, Value::Float(3.0))
        .unwrap();
    assert_eq!(
        tree["robots"]["count"],
        Value::Integer(3),
        "keeps the integer kind"
    );
    TreePath::parse("obstacles[1].vertices[0]")
        .unwrap()
        .set(
            &mut tree,
            Value::Array(vec![Value::Float(-0.2), Value::Float(-3.0)]),
        )
        .unwrap();
    assert_eq!(tree["obstacles"][1]["vertices"][0][0], Value::Float(-0.2));
    // A missing table on the way and a missing last key are created.
    TreePath::parse("route.stall_time")
        .unwrap()
        .set(&mut tree, Value::Integer(5))
        .unwrap();
    assert_eq!(tree["route"]["stall_time"], Value::Integer(5));
    let past = TreePath::parse("obstacles[7].gap")
        .unwrap()
        .set(&mut tree, Value::Float(1.0))
        .unwrap_err();
    assert!(past.to_string().contains("obstacles[7]"), "{past}");
    for bad in ["", "a..b", "obstacles[x]", "obstacles[0", "a b"] {
        assert!(TreePath::parse(bad).is_err(), "{bad:?} parses");
    }
}

#[test]
fn a_plan_refuses_unknown_fields_and_seeds_without_random_starts() {
    let np = text("narrow_passage.toml");
    let e = SweepPlan::new(&np, vec![axis("fpf.kvv", &["2"])], 1).unwrap_err();
    assert!(matches!(e, SweepError::UnknownField { .. }), "{e}");
    assert!(e.to_string().contains("`kv`"), "lists the fields: {e}");
    let e = SweepPlan::new(&np, vec![axis("fpf.kv", &["2"])], 3).unwrap_err();
    assert!(
        matches!(e, SweepError::SeedsWithoutRandom { seeds: 3 }),
        "{e}"
    );
    let e = SweepPlan::new(&np, vec![axis("fpf.kv", &["2"]), axis("fpf.kv", &["3"])], 1);
    assert!(e.unwrap_err().to_string().contains("twice"));
}

#[test]
fn runs_count_cells_first_axis_slowest_and_seeds_innermost() {
    let plan = SweepPlan::new(
        &short_random(10),
        vec![
            axis("robots.count", &["3", "4"]),
            axis("fpf.kv", &["2", "2.5", "3"]),
        ],
        2,
    )
    .unwrap();
    assert_eq!((plan.cells(), plan.runs()), (6, 12));
    let id = plan.run_id(7);
    assert_eq!(
        (id.cell, id.picks.clone(), id.seed_index),
        (3, vec![1, 0], 1)
    );
    let (text, seed) = plan.scenario_text(&id).unwrap();
    assert_eq!(seed, Some(6), "the file's seed 5 plus seed index 1");
    let s = Scenario::from_toml(&text).unwrap();
    assert_eq!((s.robots.count, s.fpf.kv), (4, 2.0));
    assert_eq!(s.robots.random.unwrap().seed, 6);
}

#[test]
fn an_invalid_cell_is_a_row_with_the_message() {
    let plan = SweepPlan::new(
        &short_random(10),
        vec![axis("robots.count", &["0", "3"])],
        1,
    )
    .unwrap();
    let row = plan.run(0, &|| false).unwrap();
    assert_eq!(row.verdict, Verdict::Invalid);
    assert!(row.message.unwrap().contains("robots.count"));
    let typed = SweepPlan::new(
        &short_random(10),
        vec![axis("robots.count", &["3", "many"])],
        1,
    )
    .unwrap()
    .run(1, &|| false)
    .unwrap();
    assert_eq!(typed.verdict, Verdict::Invalid);
    assert!(typed.message.unwrap().contains("malformed"));
}

#[test]
fn a_run_in_memory_has_the_digest_of_simulate() {
    let sc = short_random(400);
    let plan = SweepPlan::new(&sc, vec![axis("robots.count", &["4"])], 2).unwrap();
    for run in 0..2 {
        let row = plan.run(run, &|| false).unwrap();
        let (text, _) = plan.scenario_text(&plan.run_id(run)).unwrap();
        let s = Scenario::from_toml(&text).unwrap();
        let m = common::run(&s, &format!("sweep-digest-{run}"));
        assert_eq!(row.trace_digest.as_deref(), Some(m.trace_digest.as_str()));
        assert_eq!(row.ticks, Some(m.ticks));
        assert_eq!(row.min_robot_distance, m.min_robot_distance);
    }
    let s = Scenario::from_toml(&sc).unwrap();
    let mut calls = 0;
    let m = run_in_memory(&s, &mut |_| {
        calls += 1;
        calls < 50
    })
    .unwrap();
    assert_eq!((m.stop_reason.as_str(), m.ticks), ("interrupted", 49));
}

#[test]
fn the_parallel_runner_records_a_panic_and_goes_on() {
    let plan = SweepPlan::new(
        &short_random(10),
        vec![axis("fpf.kv", &["2", "2.5", "3", "3.5"])],
        1,
    )
    .unwrap();
    let todo = [0, 1, 2, 3];
    let mut rows: Vec<Row> = Vec::new();
    let task = |run: usize| {
        assert!(run != 2, "a bug in run {run}");
        plan.run(run, &|| false)
    };
    run_parallel(
        &todo,
        2,
        &|| false,
        &task,
        &|run, msg| Row::panicked(&plan, run, msg),
        &mut |r| rows.push(r),
    );
    rows.sort_by_key(|r| r.run);
    assert_eq!(rows.len(), 4);
    assert_eq!(rows[2].verdict, Verdict::Panicked);
    assert!(rows[2].message.as_ref().unwrap().contains("a bug in run 2"));
    assert!(rows
        .iter()
        .filter(|r| r.run != 2)
        .all(|r| r.trace_digest.is_some()));
    let mut none = 0;
    run_parallel(
        &todo,
        2,
        &|| true,
        &task,
        &|r, m| Row::panicked(&plan, r, m),
        &mut |_| none += 1,
    );
    assert_eq!(none, 0, "no run starts once stopped");
}
