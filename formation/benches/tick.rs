//! One reference-simulator tick (every robot's step plus the virtual
//! agent's) and one robot's step alone, for N = 5, 64, 1024, 4096 robots,
//! all-pairs (`all_pairs`) and with the 3 m robot-robot cut-off of the
//! stress scenarios (`cutoff`: a grid in the reference, a pre-filtered scan
//! in the robot's step), and the cut-off case again with the safety filter
//! off (`cutoff_safety_off`), so one run prints the filter's cost; and a
//! robot process's model build at start-up (`robot_model`), which every one
//! of N processes pays once.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use formation::sim::Simulation;
use formation::Scenario;
use std::hint::black_box;

fn scenario(n: usize, cutoff: bool, safety: bool) -> Scenario {
    // A ring large enough for n robots; random starts in a box around it.
    let radius = (n as f64 * 0.25 / std::f64::consts::TAU).max(0.8);
    let half = radius + 1.0;
    let text = format!(
        r#"
name = "bench_{n}"
dt = 0.01
max_ticks = 100000
[robots]
count = {n}
radius = 0.05
random = {{ seed = 1, min = [-{half}, -{half}], max = [{half}, {half}], min_separation = 0.12 }}
[fpf]
kv = 2.0
varsigma = 2.4
radius = {radius}
gain = 3.0
[repulsion.robot]
k = 0.3
s = 2.5
{cut}
[repulsion.obstacle]
k = 1.0
s = 8.0
[dynamics]
safety = "{safety}"
[virtual_agent]
start = [0.0, 0.0]
goal = [5.0, 0.0]
max_speed = 0.2
obstacle_repulsion = {{ k = 0.5, s = 4.0 }}
[[obstacles]]
type = "polygon"
vertices = [[2.0, {half}], [2.5, {half}], [2.5, {h2}], [2.0, {h2}]]
[stop]
when_settled = false
"#,
        h2 = half + 1.0,
        cut = if cutoff { "cutoff = 3.0" } else { "" },
        safety = if safety { "on" } else { "off" },
    );
    let s = Scenario::from_toml(&text).expect("bench scenario parses");
    s.validate().expect("bench scenario valid");
    s
}

const SIZES: [usize; 4] = [5, 64, 1024, 4096];

fn bench(c: &mut Criterion) {
    for (variant, cutoff, safety) in [
        ("all_pairs", false, true),
        ("cutoff", true, true),
        ("cutoff_safety_off", true, false),
    ] {
        let mut g = c.benchmark_group(format!("reference_tick/{variant}"));
        for n in SIZES {
            if n == 4096 && !cutoff {
                // 4096^2 pair terms: seconds per sample; fewer samples.
                g.sample_size(10);
            }
            let mut sim = Simulation::new(&scenario(n, cutoff, safety)).expect("valid");
            g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
                b.iter(|| sim.step())
            });
        }
        g.finish();
        let mut g = c.benchmark_group(format!("robot_step/{variant}"));
        for n in SIZES {
            let sim = Simulation::new(&scenario(n, cutoff, safety)).expect("valid");
            g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
                b.iter(|| {
                    black_box(formation::step_robot(
                        &sim.model,
                        &sim.snapshot(),
                        black_box(0),
                    ))
                })
            });
        }
        g.finish();
    }
}

/// A robot process's start-up model (`Scenario::compile_robot_model`).
fn bench_model(c: &mut Criterion) {
    let mut g = c.benchmark_group("robot_model/cutoff");
    for n in SIZES {
        let sc = scenario(n, true, true);
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(sc.compile_robot_model().expect("valid")))
        });
    }
    g.finish();
}

criterion_group!(benches, bench, bench_model);
criterion_main!(benches);
