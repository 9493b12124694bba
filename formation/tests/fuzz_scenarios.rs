//! A fuzz target over the scenario parser and validator (#16 item 13):
//! the shipped scenarios' TOML trees, mutated (values replaced with the
//! wrong type or extreme numbers, keys removed or added, arrays lengthened
//! or shortened, numbers scaled to the edges of f64, nested junk), then
//! parsed and validated as `coordinator validate` does.
//!
//! Asserted for every case: nothing panics; a scenario that validates
//! compiles into a reference simulation that takes a few ticks with every
//! state finite; every validation problem names a field path of the schema;
//! every parse error points at a line of the file and names the field or
//! shows the line. A fixed seed and case count keep it deterministic and to
//! a few seconds; `FUZZ_CASES` and `FUZZ_SEED` run it longer or elsewhere.

mod common;

use formation::scenario::Scenario;
use formation::sim::Simulation;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestRunner};
use toml::{Table, Value};

/// Every scenario file shipped, as TOML trees.
fn shipped() -> Vec<(String, Table)> {
    let dir = common::scenarios_dir();
    let mut out = Vec::new();
    for sub in [
        dir.clone(),
        dir.join("maps"),
        dir.join("stress"),
        dir.join("shapes"),
    ] {
        let mut files: Vec<_> = std::fs::read_dir(&sub)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        for p in files {
            let text = std::fs::read_to_string(&p).unwrap();
            // The largest stress scenarios take most of a second each to
            // place their robots; the small ones exercise the same schema.
            if text.contains("count = 1024") || text.contains("count = 2048") {
                continue;
            }
            out.push((p.display().to_string(), text.parse::<Table>().unwrap()));
        }
    }
    out
}

/// The schema's field names: the keys an added junk key is drawn from
/// (next to names the schema does not have), and the first segment every
/// validation problem's path must start with.
const TOP: &[&str] = &[
    "name",
    "description",
    "dt",
    "max_ticks",
    "robots",
    "fpf",
    "repulsion",
    "dynamics",
    "virtual_agent",
    "obstacles",
    "stop",
    "formation",
    "route",
];
const KEYS: &[&str] = &[
    "count",
    "radius",
    "start",
    "random",
    "seed",
    "min",
    "max",
    "kv",
    "s1",
    "s2",
    "varsigma",
    "gain",
    "k",
    "s",
    "cutoff",
    "form",
    "damping",
    "max_speed",
    "safety",
    "goal",
    "lambda",
    "pacing",
    "type",
    "at",
    "a",
    "b",
    "vertices",
    "from",
    "to",
    "gap",
    "thickness",
    "enabled",
    "junk",
    "",
    "dt",
    "robot",
    "obstacle",
];

fn leaf() -> impl Strategy<Value = Value> {
    prop_oneof![
        prop::sample::select(vec![
            0.0,
            -0.0,
            1e308,
            -1e308,
            1e300,
            1e150,
            1e-300,
            5e-324,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -1.0,
            0.05,
            2.4,
        ])
        .prop_map(Value::Float),
        (-10.0f64..10.0).prop_map(Value::Float),
        prop::sample::select(vec![
            0i64,
            1,
            2,
            3,
            -1,
            i64::MAX,
            i64::MIN,
            100_000_001,
            4097
        ])
        .prop_map(Value::Integer),
        prop::sample::select(vec![
            "nan",
            "inf",
            "-inf",
            "",
            "junk",
            "1.0",
            "\u{7}bell\u{1b}[31m",
            "on",
            "off",
            "exponential",
            "gaussian",
            "polygon",
            "passage",
            "point",
            "segment",
        ])
        .prop_map(|s| Value::String(s.to_string())),
        any::<bool>().prop_map(Value::Boolean),
    ]
}

fn junk() -> impl Strategy<Value = Value> {
    leaf().prop_recursive(2, 12, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..5).prop_map(Value::Array),
            prop::collection::vec((prop::sample::select(KEYS), inner), 0..4).prop_map(|kv| {
                Value::Table(kv.into_iter().map(|(k, v)| (k.to_string(), v)).collect())
            }),
        ]
    })
}

/// One change to a tree; `at` picks among the nodes it applies to.
#[derive(Debug, Clone)]
enum Op {
    Set(Value),
    Remove,
    AddKey(&'static str, Value),
    Push(Value),
    Pop,
    Scale(f64),
}

fn op() -> impl Strategy<Value = (u32, Op)> {
    let op = prop_oneof![
        3 => junk().prop_map(Op::Set),
        1 => Just(Op::Remove),
        1 => (prop::sample::select(KEYS), junk()).prop_map(|(k, v)| Op::AddKey(k, v)),
        1 => junk().prop_map(Op::Push),
        1 => Just(Op::Pop),
        8 => prop::sample::select(vec![1e300, -1.0, 0.0, 1e-300, 1e10, 1e-10, 2.0, 0.5, 1e154, f64::NAN])
            .prop_map(Op::Scale),
    ];
    (any::<u32>(), op)
}

#[derive(Debug, Clone)]
enum Seg {
    Key(String),
    Idx(usize),
}

/// The paths of every node below the root.
fn nodes(v: &Value, here: &mut Vec<Seg>, out: &mut Vec<Vec<Seg>>) {
    match v {
        Value::Table(t) => {
            for (k, c) in t {
                here.push(Seg::Key(k.clone()));
                out.push(here.clone());
                nodes(c, here, out);
                here.pop();
            }
        }
        Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                here.push(Seg::Idx(i));
                out.push(here.clone());
                nodes(c, here, out);
                here.pop();
            }
        }
        _ => {}
    }
}

fn get<'a>(v: &'a mut Value, path: &[Seg]) -> &'a mut Value {
    path.iter().fold(v, |v, s| match (s, v) {
        (Seg::Key(k), Value::Table(t)) => t.get_mut(k).unwrap(),
        (Seg::Idx(i), Value::Array(a)) => &mut a[*i],
        _ => unreachable!("paths come from the tree"),
    })
}

fn apply(root: &mut Value, at: u32, op: &Op) {
    let mut all = Vec::new();
    nodes(root, &mut Vec::new(), &mut all);
    // The root itself is a candidate for adding keys.
    all.insert(0, Vec::new());
    let fits = |p: &Vec<Seg>, root: &mut Value| {
        let v = get(root, p);
        match op {
            Op::Set(_) | Op::Remove => !p.is_empty(),
            Op::AddKey(..) => v.is_table(),
            Op::Push(_) | Op::Pop => v.is_array(),
            Op::Scale(_) => v.is_float() || v.is_integer(),
        }
    };
    let candidates: Vec<Vec<Seg>> = all.into_iter().filter(|p| fits(p, root)).collect();
    if candidates.is_empty() {
        return;
    }
    let path = &candidates[at as usize % candidates.len()];
    match op {
        Op::Set(x) => *get(root, path) = x.clone(),
        Op::Remove => {
            let (last, parent) = path.split_last().unwrap();
            match (last, get(root, parent)) {
                (Seg::Key(k), Value::Table(t)) => {
                    t.remove(k);
                }
                (Seg::Idx(i), Value::Array(a)) => {
                    a.remove(*i);
                }
                _ => unreachable!(),
            }
        }
        Op::AddKey(k, x) => {
            if let Value::Table(t) = get(root, path) {
                t.insert(k.to_string(), x.clone());
            }
        }
        Op::Push(x) => {
            if let Value::Array(a) = get(root, path) {
                a.push(x.clone());
            }
        }
        Op::Pop => {
            if let Value::Array(a) = get(root, path) {
                a.pop();
            }
        }
        Op::Scale(f) => {
            let v = get(root, path);
            // The number keeps its kind: an integer field stays an
            // integer (saturated), so the case reaches the validator.
            *v = match *v {
                Value::Integer(i) => Value::Integer((i as f64 * f) as i64),
                Value::Float(x) => Value::Float(x * f),
                _ => unreachable!("fits() picked a number"),
            };
        }
    }
}

/// A validation problem's path: a schema field first, then dotted keys
/// and `[index]`es.
fn is_field_path(p: &str) -> bool {
    let first = p.split(['.', '[']).next().unwrap_or("");
    TOP.contains(&first)
        && p.split('.').all(|seg| {
            let name = seg.split('[').next().unwrap_or("");
            !name.is_empty()
                && name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c == '_' || c.is_ascii_digit())
        })
}

/// How a case ended, when its checks passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Malformed,
    Invalid,
    Ran,
}

/// What one case checks; `Err` says which assertion failed.
fn check(text: &str) -> Result<Outcome, String> {
    let s = match Scenario::from_toml(text) {
        Err(e) => {
            let e = e.to_string();
            // toml's message: "TOML parse error at line L, column C", the
            // line with the offending span marked, then the reason (which
            // names a missing or unknown field in backquotes).
            if !e.contains("at line") {
                return Err(format!("parse error without a line: {e}"));
            }
            let names = e.contains('`')
                || e.starts_with("obstacles[")
                || e.lines().any(|l| {
                    // The marked line: `N | key = value` or `N | [table]`.
                    l.split_once(" | ").is_some_and(|(n, rest)| {
                        n.trim().parse::<u64>().is_ok()
                            && (rest.contains('=') || rest.trim_start().starts_with('['))
                    })
                });
            if !names {
                return Err(format!("parse error naming no field: {e}"));
            }
            return Ok(Outcome::Malformed);
        }
        Ok(s) => s,
    };
    match s.validate() {
        Err(issues) => {
            for i in &issues.0 {
                if !is_field_path(&i.path) {
                    return Err(format!("problem without a field path: {i:?}"));
                }
            }
            if s.compile().is_ok() {
                return Err(format!("validate refused but compile accepted: {issues}"));
            }
            Ok(Outcome::Invalid)
        }
        Ok(()) => {
            let mut sim =
                Simulation::new(&s).map_err(|e| format!("validated but does not start: {e}"))?;
            for _ in 0..5 {
                sim.step();
            }
            let finite = |p: nalgebra::Vector2<f64>| p.x.is_finite() && p.y.is_finite();
            let states = std::iter::once(sim.va).chain(sim.robots().iter().flatten().copied());
            for (k, st) in states.enumerate() {
                if !(finite(st.pos) && finite(st.vel)) {
                    return Err(format!(
                        "validated, but state {k} is not finite after 5 ticks: {st:?}"
                    ));
                }
            }
            Ok(Outcome::Ran)
        }
    }
}

#[test]
fn mutated_scenarios_never_panic_and_every_error_names_a_field() {
    let trees = shipped();
    assert!(trees.len() >= 15, "{} scenarios", trees.len());
    let cases: u32 = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(600);
    let seed: u64 = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(16);
    let config = Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        max_shrink_iters: 200,
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let n = trees.len();
    let strategy = (0..n, prop::collection::vec(op(), 1..4));
    let seen = std::cell::RefCell::new(std::collections::BTreeMap::<String, u32>::new());
    let result = runner.run(&strategy, |(which, ops)| {
        let mut root = Value::Table(trees[which].1.clone());
        for (at, op) in &ops {
            apply(&mut root, *at, op);
        }
        let Value::Table(t) = root else {
            unreachable!()
        };
        // A tree toml cannot write (none known) is not a file a user has.
        let Ok(text) = toml::to_string(&t) else {
            *seen.borrow_mut().entry("unwritable".into()).or_default() += 1;
            return Ok(());
        };
        let outcome = check(&text).map_err(|e| {
            TestCaseError::fail(format!(
                "{} with {ops:?}:\n{e}\n--- file ---\n{text}",
                trees[which].0
            ))
        })?;
        *seen.borrow_mut().entry(format!("{outcome:?}")).or_default() += 1;
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    // Every way a case can end is reached often: the mutations are neither
    // all fatal to the parser nor all harmless.
    let seen = seen.into_inner();
    eprintln!("outcomes of {cases} cases: {seen:?}");
    for o in [Outcome::Malformed, Outcome::Invalid, Outcome::Ran] {
        let n = seen.get(&format!("{o:?}")).copied().unwrap_or(0);
        assert!(
            n * 20 >= cases,
            "{o:?} in only {n} of {cases} cases: {seen:?}"
        );
    }
}

#[test]
fn unmutated_shipped_scenarios_pass_the_same_checks() {
    for (name, t) in shipped() {
        let text = toml::to_string(&t).unwrap();
        check(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        Scenario::from_toml(&text)
            .unwrap()
            .validate()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}
