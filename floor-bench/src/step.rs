//! The step floor ([`Variant::FutexStep`]): the futex floor with the real
//! work. N children, woken by one broadcast per tick, each compute their
//! robot's step of a scenario from a snapshot in shared memory and write
//! the result back; the parent publishes the next snapshot (with the
//! neighbour grid's order, as the coordinator does) and steps the virtual
//! agent. No iceoryx2, no checks, no metrics, no outputs.
//!
//! It is what one-process-per-robot costs on this machine with this math
//! and the cheapest possible transport: the multi-process runtime can at
//! best reach it, and the gap between the two is what the runtime's IPC
//! (iceoryx2, membership, checks) and its coordinator's extra work cost.
//! After the measured ticks the parent runs the reference simulator for
//! as many ticks and checks that the states are bit-identical, so the work
//! measured is the real step.
//!
//! Children only read and write the shared mapping and compute (no
//! allocation: each child's neighbour list is allocated before the fork).

use std::io;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use formation::agent::TRAIL_LEN;
use formation::dynamics::{
    near_in_order, step_robot_detailed, AgentState, SearchHint, SliceSnapshot,
};
use formation::sim::Simulation;
use formation::{Scenario, Snapshot};
use nalgebra::Vector2;

use crate::{
    futex_wake, measure, next_tick_or_exit, quit_children, spawn, wait_answers, Children, Config,
    Line, Mapping, Report, Variant,
};

/// The words and the virtual agent at the start of the mapping.
#[repr(C)]
struct Header {
    tick: Line,
    done: Line,
    quit: Line,
    /// Virtual agent `[x, y, vx, vy]`.
    va: [f64; 4],
    /// Number of valid `order`/`cell` entries (0: no cut-off, scan).
    ordered: u64,
    /// The virtual agent's trail, as the runtime's snapshot carries it.
    trail: [[f64; 2]; TRAIL_LEN],
    /// Valid entries of `trail`.
    trail_len: u64,
}

/// One robot's slot of the snapshot: its state, and rank `k`'s entry of the
/// grid order (unrelated to this slot's robot), as in the runtime's
/// `RobotSlot`. One cache line.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Slot {
    pos: [f64; 2],
    vel: [f64; 2],
    order: u64,
    cell: [i64; 2],
    member: u64,
}

/// A child's answer, on its own cache line.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Answer {
    state: [f64; 4],
}

/// The shared mapping: header, `n` slots, `n` answers.
struct Layout {
    map: Mapping,
    n: usize,
    slots_at: usize,
    answers_at: usize,
}

impl Layout {
    fn new(n: usize) -> io::Result<Layout> {
        let slots_at = std::mem::size_of::<Header>().next_multiple_of(64);
        let answers_at = slots_at + n * std::mem::size_of::<Slot>();
        let len = answers_at + n * std::mem::size_of::<Answer>();
        Ok(Layout {
            map: Mapping::shared_anonymous(len)?,
            n,
            slots_at,
            answers_at,
        })
    }

    fn header(&self) -> &Header {
        // SAFETY: the mapping starts with a zeroed (valid) Header, page aligned.
        unsafe { &*(self.map.ptr as *const Header) }
    }

    fn header_ptr(&self) -> *mut Header {
        self.map.ptr as *mut Header
    }

    fn slots_ptr(&self) -> *mut Slot {
        // SAFETY: within the mapping, 64-byte aligned.
        unsafe { (self.map.ptr as *mut u8).add(self.slots_at) as *mut Slot }
    }

    fn answers_ptr(&self) -> *mut Answer {
        // SAFETY: within the mapping, 64-byte aligned.
        unsafe { (self.map.ptr as *mut u8).add(self.answers_at) as *mut Answer }
    }
}

/// The snapshot as children read it, in place.
struct View<'a> {
    va: AgentState,
    slots: &'a [Slot],
    trail: &'a [[f64; 2]],
}

impl Snapshot for View<'_> {
    fn virtual_agent(&self) -> AgentState {
        self.va
    }

    fn slots(&self) -> usize {
        self.slots.len()
    }

    fn trail_len(&self) -> usize {
        self.trail.len()
    }

    fn trail_point(&self, k: usize) -> Vector2<f64> {
        let p = self.trail.get(k).copied().unwrap_or_default();
        Vector2::new(p[0], p[1])
    }

    #[inline]
    fn robot(&self, id: usize) -> Option<AgentState> {
        let s = self.slots.get(id)?;
        (s.member != 0).then(|| AgentState {
            pos: Vector2::new(s.pos[0], s.pos[1]),
            vel: Vector2::new(s.vel[0], s.vel[1]),
        })
    }
}

fn state(v: [f64; 4]) -> AgentState {
    AgentState {
        pos: Vector2::new(v[0], v[1]),
        vel: Vector2::new(v[2], v[3]),
    }
}

fn words(s: &AgentState) -> [f64; 4] {
    [s.pos.x, s.pos.y, s.vel.x, s.vel.y]
}

/// Child `i`: wait for a tick, step, answer; until told to quit.
fn step_child(lay: &Layout, model: &formation::Model, i: usize, mut near: Vec<usize>, n: u32) -> ! {
    let h = lay.header();
    let mut hint = SearchHint::default();
    let mut seen = 0u32;
    loop {
        next_tick_or_exit(&h.tick.0, &h.quit.0, &mut seen);
        // SAFETY: the parent wrote the snapshot before the tick word
        // (release) and does not touch it until every answer is in.
        let (va, ordered, slots, trail) = unsafe {
            let hp = lay.header_ptr();
            let k = ((*hp).trail_len as usize).min(TRAIL_LEN);
            (
                (*hp).va,
                (*hp).ordered as usize,
                std::slice::from_raw_parts(lay.slots_ptr(), lay.n),
                &(&(*hp).trail)[..k],
            )
        };
        let view = View {
            va: state(va),
            slots,
            trail,
        };
        let me = slots[i];
        let indexed = match model.robot_repulsion.cutoff {
            Some(c) if ordered > 0 => near_in_order(
                &view,
                c,
                ordered,
                |k| {
                    let s = &slots[k];
                    (s.cell[0], s.cell[1], s.order as usize)
                },
                Vector2::new(me.pos[0], me.pos[1]),
                &mut near,
                &mut hint,
            ),
            _ => false,
        };
        let next = if indexed {
            step_robot_detailed(model, &view, i, near.iter().copied())
        } else {
            step_robot_detailed(model, &view, i, 0..slots.len())
        };
        let next = next.map_or([f64::NAN; 4], |s| words(&s.state));
        // SAFETY: answer `i` is this child's alone during the tick.
        unsafe {
            (*lay.answers_ptr().add(i)).state = next;
        }
        if h.done.0.fetch_add(1, Ordering::AcqRel) + 1 == n {
            futex_wake(&h.done.0, 1);
        }
    }
}

/// Runs the step floor on `scenario` (which must have `cfg.robots` robots):
/// the measured ticks' figures, after checking the final states against
/// the reference simulator's.
pub(crate) fn run_step(cfg: &Config, scenario: &Scenario) -> io::Result<Report> {
    if scenario.robots.count != cfg.robots {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "--robots is {} but the scenario has robots.count = {}; pass the same N",
                cfg.robots, scenario.robots.count
            ),
        ));
    }
    let mut sim = Simulation::new(scenario)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("scenario: {e}")))?;
    let n = cfg.robots;
    let n32 = u32::try_from(n)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "too many robots"))?;
    let lay = Layout::new(n)?;
    let model = &sim.model;
    let mut children = Children::default();
    let t0 = Instant::now();
    for i in 0..n {
        let near = Vec::with_capacity(n);
        let (lay, model) = (&lay, model);
        spawn(&mut children, move || step_child(lay, model, i, near, n32))?;
    }
    let spawn_s = t0.elapsed().as_secs_f64();
    let mut va = sim.va;
    let mut robots = sim.robots().to_vec();
    let mut planner = sim.planner.clone();
    let mut grid = formation::dynamics::NeighbourGrid::default();
    let cutoff = model.robot_repulsion.cutoff;
    let h = lay.header();
    let timeout = cfg.tick_timeout;
    let mut ticks_run = 0usize;
    let tick = || -> io::Result<()> {
        let snap = SliceSnapshot {
            va,
            robots: &robots,
        };
        // SAFETY: no child reads the snapshot between ticks (every answer
        // of the last tick is in); slots are within the mapping.
        unsafe {
            let slots = std::slice::from_raw_parts_mut(lay.slots_ptr(), n);
            for (s, r) in slots.iter_mut().zip(&robots) {
                match r {
                    Some(r) => {
                        s.pos = [r.pos.x, r.pos.y];
                        s.vel = [r.vel.x, r.vel.y];
                        s.member = 1;
                    }
                    None => s.member = 0,
                }
            }
            let mut ordered = 0;
            if let Some(c) = cutoff {
                grid.rebuild(&snap, c);
                for (s, &(cx, cy, id)) in slots.iter_mut().zip(grid.ranked()) {
                    s.order = id as u64;
                    s.cell = [cx, cy];
                }
                ordered = grid.ranked().len() as u64;
            }
            let hp = lay.header_ptr();
            (*hp).va = words(&va);
            (*hp).ordered = ordered;
            let trail = planner.trail();
            for (o, p) in (*hp).trail.iter_mut().zip(trail) {
                *o = [p.x, p.y];
            }
            (*hp).trail_len = trail.len() as u64;
        }
        h.done.0.store(0, Ordering::Relaxed);
        h.tick.0.fetch_add(1, Ordering::Release);
        futex_wake(&h.tick.0, i32::MAX);
        // The virtual agent's step while the children work, as the
        // coordinator does.
        let next_va = planner.step(model, &snap);
        wait_answers(&h.done.0, n32, timeout, "futex_step")?;
        // SAFETY: every child has answered (acquire above).
        let answers = unsafe { std::slice::from_raw_parts(lay.answers_ptr(), n) };
        for (r, a) in robots.iter_mut().zip(answers) {
            if r.is_some() {
                *r = Some(state(a.state));
            }
        }
        va = next_va;
        ticks_run += 1;
        Ok(())
    };
    let stats = measure(cfg, tick)?;
    quit_children(&h.tick.0, &h.quit.0);
    children.reap(Duration::from_secs(10));
    drop(children);
    // The same ticks in the reference simulator: the states must be the
    // same bits, or the step measured was not the real one.
    for _ in 0..ticks_run {
        sim.step();
    }
    let bits = |s: &Option<AgentState>| s.map(|s| words(&s).map(f64::to_bits));
    let same = bits(&Some(sim.va)) == bits(&Some(va))
        && sim
            .robots()
            .iter()
            .zip(&robots)
            .all(|(a, b)| bits(a) == bits(b));
    if !same {
        return Err(io::Error::other(format!(
            "futex_step: after {ticks_run} ticks the states differ from the reference simulator's"
        )));
    }
    Ok(stats.report(Variant::FutexStep, cfg, spawn_s))
}
