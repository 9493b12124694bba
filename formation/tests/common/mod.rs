//! Helpers shared by the formation crate's integration tests.
#![allow(dead_code)]

use formation::metrics::Metrics;
use formation::sim::{simulate, OutputOptions};
use formation::Scenario;
use std::path::{Path, PathBuf};

/// The workspace's `scenarios/` directory.
pub fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("scenarios")
}

/// A fresh, empty temporary directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("formation-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs a scenario in the reference simulator without writing a trace.
pub fn run(s: &Scenario, name: &str) -> Metrics {
    let out = temp_dir(name);
    let m = simulate(
        s,
        &out,
        OutputOptions {
            trace: false,
            ticks: false,
            ..OutputOptions::default()
        },
        &|| false,
    )
    .expect("simulate");
    let _ = std::fs::remove_dir_all(&out);
    m
}

/// A narrow-passage variant: `n` robots from seeded random starts, a wall
/// at x = 0 with a gap of width `gap`.
pub fn passage(n: usize, gap: f64, seed: u64) -> Scenario {
    let h = gap / 2.0;
    let text = format!(
        r#"
name = "passage_{n}_{gap}"
dt = 0.01
max_ticks = 30000
[robots]
count = {n}
radius = 0.05
random = {{ seed = {seed}, min = [-5.2, -1.2], max = [-2.8, 1.2] }}
[fpf]
kv = 2.0
s1 = 1.0
s2 = 2.4
gain = 3.0
[repulsion.robot]
k = 0.3
s = 2.5
[repulsion.obstacle]
k = 1.0
s = 8.0
[dynamics]
damping = 3.0
max_speed = 0.25
[virtual_agent]
start = [-4.0, 0.0]
goal = [4.0, 0.0]
lambda = 0.5
damping = 2.0
max_speed = 0.2
obstacle_repulsion = {{ k = 0.5, s = 4.0 }}
pacing = {{ free_lag = 0.1, stop_lag = 0.4, min_factor = 0.05 }}
[[obstacles]]
type = "polygon"
vertices = [[-0.15, {h}], [0.15, {h}], [0.15, 3.0], [-0.15, 3.0]]
[[obstacles]]
type = "polygon"
vertices = [[-0.15, -3.0], [0.15, -3.0], [0.15, -{h}], [-0.15, -{h}]]
"#
    );
    let s = Scenario::from_toml(&text).expect("parse");
    s.validate().expect("valid");
    s
}
