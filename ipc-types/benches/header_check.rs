//! What the snapshot header's checksum costs: sealing (the coordinator,
//! once per tick) and checking (every robot, once per tick).

use criterion::{criterion_group, criterion_main, Criterion};
use ipc_types::SnapshotHeader;
use std::hint::black_box;

fn header() -> SnapshotHeader {
    SnapshotHeader {
        protocol_version: ipc_types::PROTOCOL_VERSION,
        kind: 1,
        tick: 12_345,
        generation: 3,
        capacity: 1024,
        members: 1024,
        va_pos: [1.25, -0.5],
        va_vel: [0.3, 0.01],
        deadline_ms: 2000,
        trail: std::array::from_fn(|k| [k as f64 * 0.1, 0.0]),
        trail_len: 8,
        ..SnapshotHeader::default()
    }
}

fn bench(c: &mut Criterion) {
    let h = header();
    c.bench_function("header/seal", |b| b.iter(|| black_box(h).sealed()));
    let sealed = h.sealed();
    c.bench_function("header/intact", |b| b.iter(|| black_box(&sealed).intact()));
}

criterion_group!(benches, bench);
criterion_main!(benches);
