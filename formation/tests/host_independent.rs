//! Trajectories are the same bits on every host: the digests of two short
//! reference runs are pinned here. They depend only on IEEE-754 arithmetic
//! (the transcendental functions are the `libm` crate's, not the C
//! library's), so this test fails on a host only if that stops being true,
//! or if the dynamics change (then update the digests, and say why in the
//! commit).

use formation::sim::Simulation;
use formation::Scenario;
use sha2::{Digest, Sha256};

fn digest(rel: &str, ticks: usize) -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel);
    let s = Scenario::load(&path).expect("scenario loads");
    let mut sim = Simulation::new(&s).expect("valid");
    let mut h = Sha256::new();
    for _ in 0..ticks {
        sim.step();
        for v in [sim.va.pos.x, sim.va.pos.y, sim.va.vel.x, sim.va.vel.y] {
            h.update(v.to_bits().to_le_bytes());
        }
        for r in sim.robots().iter().flatten() {
            for v in [r.pos.x, r.pos.y, r.vel.x, r.vel.y] {
                h.update(v.to_bits().to_le_bytes());
            }
        }
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn the_narrow_passage_gives_the_same_bits_on_every_host() {
    // 3000 ticks: the formation reaches and enters the passage (the FPF,
    // the obstacle and robot repulsions and the pacing all act).
    assert_eq!(
        digest("scenarios/narrow_passage.toml", 3000),
        "43a91fe0877ff32b86864bdc00c99a08c8b08fd00ae8a30c3b49fac5d66c8e0e"
    );
}

#[test]
fn the_stress_scenario_with_cut_offs_gives_the_same_bits_on_every_host() {
    assert_eq!(
        digest("scenarios/stress/stress_64.toml", 300),
        "259fc7a9e6cc51d1341ad340a744d40c0daaa67c177f8559dc9234089caa32f4"
    );
}

#[test]
fn a_robot_s_model_alone_steps_exactly_like_the_full_compile() {
    // Robot processes build only the model their step reads
    // (`compile_robot_model`: no validation, no start positions, no route
    // settings); their steps must be the reference's, bit for bit.
    for rel in [
        "scenarios/stress/stress_64.toml",
        "scenarios/narrow_passage.toml",
    ] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(rel);
        let s = Scenario::load(&path).expect("scenario loads");
        let (full, init) = s.compile().expect("compiles");
        let alone = s.compile_model().expect("model");
        let robot = s.compile_robot_model().expect("robot model");
        assert_eq!(
            full.guide_pull().map(f64::to_bits),
            robot.guide_pull().map(f64::to_bits),
            "{rel}: guide pull"
        );
        let snap = formation::dynamics::SliceSnapshot {
            va: init.va,
            robots: &init.robots,
        };
        let bits = |a: Option<formation::AgentState>| {
            a.map(|a| [a.pos.x, a.pos.y, a.vel.x, a.vel.y].map(f64::to_bits))
        };
        for i in 0..init.robots.len() {
            assert_eq!(
                bits(formation::step_robot(&full, &snap, i)),
                bits(formation::step_robot(&alone, &snap, i)),
                "{rel}: robot {i}"
            );
            assert_eq!(
                bits(formation::step_robot(&full, &snap, i)),
                bits(formation::step_robot(&robot, &snap, i)),
                "{rel}: robot {i}, robot model"
            );
        }
        let va = |m: &formation::Model| bits(Some(formation::step_virtual_agent(m, &snap)));
        assert_eq!(va(&full), va(&alone), "{rel}: virtual agent");
    }
}
