//! `--trace-every`: the rows are decimated, the digest is not.

mod common;

use common::{scenarios_dir, temp_dir};
use formation::sim::{simulate, OutputOptions};
use formation::Scenario;

fn trace_ticks(text: &str) -> Vec<u64> {
    let mut ticks: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    ticks.dedup();
    ticks
}

#[test]
fn trace_every_keeps_the_digest_and_writes_every_kth_tick() {
    let mut sc = Scenario::load(&scenarios_dir().join("narrow_passage.toml")).unwrap();
    sc.max_ticks = 300;
    let full = temp_dir("every-1");
    let a = simulate(&sc, &full, OutputOptions::default(), &|| false).unwrap();
    let sparse = temp_dir("every-7");
    let opts = OutputOptions {
        trace_every: 7,
        ..OutputOptions::default()
    };
    let b = simulate(&sc, &sparse, opts, &|| false).unwrap();
    assert_eq!(a.trace_digest, b.trace_digest);
    assert!(a.complete && b.complete);
    assert_eq!((a.trace_every, b.trace_every), (1, 7));
    assert_eq!(a.trace_file_digest, None);
    let text = std::fs::read_to_string(sparse.join("trace.csv")).unwrap();
    let ticks = trace_ticks(&text);
    assert_eq!(ticks, (0..=300).step_by(7).collect::<Vec<u64>>());
    let ticks_csv = std::fs::read_to_string(sparse.join("ticks.csv")).unwrap();
    assert_eq!(ticks_csv.lines().count(), 1 + ticks.len());
    assert!(b.trace_file_digest.is_some_and(|d| d != b.trace_digest));
    let _ = std::fs::remove_dir_all(&full);
    let _ = std::fs::remove_dir_all(&sparse);
}
