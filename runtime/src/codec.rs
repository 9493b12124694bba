//! Where formation's states become wire messages and back, written once
//! for both binaries: the snapshot the coordinator assembles
//! ([`SnapshotOut`]), the view a robot reads in place ([`WireSnapshot`]),
//! the neighbour-grid order the one encodes and the other searches
//! ([`GridOrder`], [`WireSnapshot::step`]), and the report a robot packs and
//! the coordinator unpacks ([`Identity::report`], [`report_state`]).

use formation::dynamics::{
    near_in_order, step_robot_detailed, NeighbourGrid, SearchHint, SliceSnapshot, Step,
};
use formation::shape::ShapeFrame;
use formation::{AgentState, Model, Snapshot};
use ipc_types::wire::TRAIL_LEN;
use ipc_types::{
    Report, ReportKind, RobotSlot, SlotStatus, SnapshotHeader, SnapshotKind, PROTOCOL_VERSION,
};
use nalgebra::Vector2;

// The trail a snapshot carries is the planner's.
const _: () = assert!(TRAIL_LEN == formation::agent::TRAIL_LEN);

/// Everything one snapshot carries, in the coordinator's terms.
#[derive(Debug, Clone, Copy)]
pub struct SnapshotOut<'a> {
    /// The tick this snapshot opens.
    pub tick: u64,
    /// A tick, or the end of the run.
    pub kind: SnapshotKind,
    /// Bumped on every membership change.
    pub generation: u64,
    /// The announced scenario's hash.
    pub hash: &'a [u8; 32],
    /// The virtual agent.
    pub va: AgentState,
    /// Every slot's state (`None`: vacant).
    pub robots: &'a [Option<AgentState>],
    /// Every slot's admitted incarnation.
    pub incarnation: &'a [u64],
    /// The members in neighbour-grid order (empty: no order).
    pub order: &'a [(i32, i32, usize)],
    /// The agent's trail, oldest first.
    pub trail: &'a [Vector2<f64>],
    /// Per slot: told to follow the trail.
    pub follow: &'a [bool],
    /// The formation's shape in force.
    pub shape: ShapeFrame,
    /// The tick deadline robots are held to (ms).
    pub deadline_ms: u64,
}

impl SnapshotOut<'_> {
    /// A stop snapshot with no members (ends a run before its first tick).
    pub fn stop_unjoined<'a>(
        hash: &'a [u8; 32],
        robots: &'a [Option<AgentState>],
        incarnation: &'a [u64],
    ) -> SnapshotOut<'a> {
        SnapshotOut {
            tick: 0,
            kind: SnapshotKind::Stop,
            generation: 0,
            hash,
            va: AgentState::default(),
            robots,
            incarnation,
            order: &[],
            trail: &[],
            follow: &[],
            shape: ShapeFrame::RING,
            deadline_ms: 0,
        }
    }

    /// The snapshot's header.
    pub fn header(&self) -> SnapshotHeader {
        SnapshotHeader {
            protocol_version: PROTOCOL_VERSION,
            kind: self.kind.as_u32(),
            tick: self.tick,
            generation: self.generation,
            scenario_hash: *self.hash,
            capacity: self.robots.len() as u32,
            members: self.robots.iter().filter(|r| r.is_some()).count() as u32,
            va_pos: [self.va.pos.x, self.va.pos.y],
            va_vel: [self.va.vel.x, self.va.vel.y],
            shape_axes: self.shape.axes,
            shape_heading: self.shape.heading,
            deadline_ms: self.deadline_ms.min(u32::MAX as u64) as u32,
            ordered: self.order.len() as u32,
            trail: trail_array(self.trail),
            trail_len: self.trail.len().min(TRAIL_LEN) as u32,
            check: 0,
        }
        .sealed()
    }

    /// Slot `i` (the grid order's `i`-th entry rides along in it).
    #[inline]
    pub fn slot(&self, i: usize) -> RobotSlot {
        let (order_cell, order) = self
            .order
            .get(i)
            .map_or(([0, 0], 0), |&(x, y, o)| ([x, y], o as u32));
        match self.robots[i] {
            Some(s) => RobotSlot {
                id: i as u32,
                status: SlotStatus::Member.as_u32(),
                incarnation: self.incarnation[i],
                pos: [s.pos.x, s.pos.y],
                vel: [s.vel.x, s.vel.y],
                order,
                order_cell,
                follow: u32::from(self.follow.get(i).copied().unwrap_or(false)),
            },
            None => RobotSlot {
                id: i as u32,
                status: SlotStatus::Vacant.as_u32(),
                order,
                order_cell,
                ..Default::default()
            },
        }
    }
}

/// The trail's points in the header's fixed array (unused entries zero).
fn trail_array(trail: &[Vector2<f64>]) -> [[f64; 2]; TRAIL_LEN] {
    let mut out = [[0.0; 2]; TRAIL_LEN];
    for (o, p) in out.iter_mut().zip(trail) {
        *o = [p.x, p.y];
    }
    out
}

/// The members in neighbour-grid order, as a snapshot carries them: with a
/// robot-robot cut-off each robot then finds its neighbours by binary
/// search instead of scanning all N slots (the same set, so the same bits:
/// [`formation::dynamics::near_in_order`]).
#[derive(Debug, Default)]
pub struct GridOrder {
    grid: NeighbourGrid,
    ranked: Vec<(i32, i32, usize)>,
}

impl GridOrder {
    /// The order of `snap`'s members for `cutoff`; none without a cut-off,
    /// or when a cell lies beyond `i32` (positions ~1e9 cut-offs away).
    pub fn rebuild(&mut self, snap: &SliceSnapshot<'_>, cutoff: Option<f64>) {
        self.ranked.clear();
        let Some(c) = cutoff else { return };
        self.grid.rebuild(snap, c);
        let fits = |v: i64| i32::try_from(v).is_ok();
        if self.grid.ranked().iter().all(|e| fits(e.0) && fits(e.1)) {
            let ranked = self.grid.ranked().iter();
            self.ranked
                .extend(ranked.map(|e| (e.0 as i32, e.1 as i32, e.2)));
        }
    }

    /// The order (cell x, cell y, slot), ascending.
    pub fn as_slice(&self) -> &[(i32, i32, usize)] {
        &self.ranked
    }
}

/// A view on one snapshot as it lies in shared memory (or in a receive
/// buffer), read in place through [`formation::Snapshot`]: no copy of the
/// peers' states is made.
#[derive(Debug, Clone, Copy)]
pub struct WireSnapshot<'a> {
    /// The header (virtual agent, tick, membership).
    pub header: &'a SnapshotHeader,
    /// Every slot, indexed by robot id.
    pub slots: &'a [RobotSlot],
}

/// A robot's scratch space for finding its neighbours, kept across ticks.
#[derive(Debug, Default)]
pub struct Neighbours {
    near: Vec<usize>,
    hint: SearchHint,
}

impl WireSnapshot<'_> {
    /// Robot `i`'s step from this snapshot: its neighbours by binary search
    /// in the coordinator's grid order when the snapshot carries one for
    /// every member, else by a scan (the same set, so the same bits).
    #[inline]
    pub fn step(&self, model: &Model, i: usize, scratch: &mut Neighbours) -> Option<Step> {
        let h = self.header;
        let indexed = match (model.robot_repulsion.cutoff, self.slots.get(i)) {
            (Some(c), Some(mine)) if h.ordered > 0 && h.ordered == h.members => {
                let slots = self.slots;
                let ranked = |k: usize| {
                    slots.get(k).map_or((i64::MAX, i64::MAX, usize::MAX), |s| {
                        (
                            s.order_cell[0] as i64,
                            s.order_cell[1] as i64,
                            s.order as usize,
                        )
                    })
                };
                let p = Vector2::new(mine.pos[0], mine.pos[1]);
                let (near, hint) = (&mut scratch.near, &mut scratch.hint);
                near_in_order(self, c, h.ordered as usize, ranked, p, near, hint)
            }
            _ => false,
        };
        if indexed {
            step_robot_detailed(model, self, i, scratch.near.iter().copied())
        } else {
            step_robot_detailed(model, self, i, 0..self.slots.len())
        }
    }

    /// Whether slot `id` holds incarnation `incarnation` as a member.
    #[inline]
    pub fn is_member(&self, id: u32, incarnation: u64) -> bool {
        self.slots.get(id as usize).is_some_and(|s| {
            s.slot_status() == Some(SlotStatus::Member) && s.incarnation == incarnation
        })
    }
}

impl Snapshot for WireSnapshot<'_> {
    fn virtual_agent(&self) -> AgentState {
        AgentState {
            pos: Vector2::new(self.header.va_pos[0], self.header.va_pos[1]),
            vel: Vector2::new(self.header.va_vel[0], self.header.va_vel[1]),
        }
    }

    fn slots(&self) -> usize {
        self.slots.len()
    }

    fn trail_len(&self) -> usize {
        (self.header.trail_len as usize).min(TRAIL_LEN)
    }

    fn follows_trail(&self, id: usize) -> bool {
        self.slots.get(id).is_some_and(|s| s.follow != 0)
    }

    fn shape(&self) -> ShapeFrame {
        ShapeFrame {
            axes: self.header.shape_axes,
            heading: self.header.shape_heading,
        }
    }

    fn trail_point(&self, k: usize) -> Vector2<f64> {
        let p = self.header.trail.get(k).copied().unwrap_or_default();
        Vector2::new(p[0], p[1])
    }

    #[inline]
    fn robot(&self, id: usize) -> Option<AgentState> {
        let s = self.slots.get(id)?;
        if s.status != SlotStatus::Member as u32 {
            return None;
        }
        Some(AgentState {
            pos: Vector2::new(s.pos[0], s.pos[1]),
            vel: Vector2::new(s.vel[0], s.vel[1]),
        })
    }
}

/// Who sends a report: the fields every report of one robot process shares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// Robot id.
    pub id: u32,
    /// Its process id.
    pub pid: u32,
    /// Unique per process ([`Identity::fresh_incarnation`]).
    pub incarnation: u64,
    /// The hash of the scenario it runs.
    pub hash: [u8; 32],
}

impl Identity {
    /// A number unique to this process: pid and start time.
    pub fn fresh_incarnation() -> u64 {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        (t << 20) ^ std::process::id() as u64
    }

    /// A report of `kind` for `tick`, carrying `state` (zero for none).
    #[inline]
    pub fn report(&self, kind: ReportKind, tick: u64, state: Option<AgentState>) -> Report {
        let s = state.unwrap_or_default();
        Report {
            protocol_version: PROTOCOL_VERSION,
            kind: kind.as_u32(),
            robot: self.id,
            pid: self.pid,
            tick,
            incarnation: self.incarnation,
            scenario_hash: self.hash,
            pos: [s.pos.x, s.pos.y],
            vel: [s.vel.x, s.vel.y],
            flags: 0,
            _reserved: 0,
        }
    }
}

/// The state a report carries.
pub fn report_state(r: &Report) -> AgentState {
    AgentState {
        pos: Vector2::new(r.pos[0], r.pos[1]),
        vel: Vector2::new(r.vel[0], r.vel[1]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(x: f64, y: f64) -> AgentState {
        AgentState {
            pos: Vector2::new(x, y),
            vel: Vector2::new(-y, x),
        }
    }

    #[test]
    fn a_snapshot_decodes_to_what_was_encoded() {
        let robots = [Some(state(1.0, 2.0)), None, Some(state(-3.5, 0.25))];
        let trail = [Vector2::new(0.5, 0.5), Vector2::new(1.0, 0.0)];
        let out = SnapshotOut {
            tick: 7,
            kind: SnapshotKind::Tick,
            generation: 3,
            hash: &[9; 32],
            va: state(0.125, -1.0),
            robots: &robots,
            incarnation: &[11, 0, 13],
            order: &[],
            trail: &trail,
            follow: &[false, false, true],
            shape: ShapeFrame {
                axes: [1.5, 0.25],
                heading: [0.6, 0.8],
            },
            deadline_ms: 250,
        };
        let header = out.header();
        let slots: Vec<RobotSlot> = (0..robots.len()).map(|i| out.slot(i)).collect();
        let view = WireSnapshot {
            header: &header,
            slots: &slots,
        };
        assert_eq!(view.virtual_agent(), out.va);
        assert_eq!(view.shape(), out.shape);
        for (i, r) in robots.iter().enumerate() {
            assert_eq!(view.robot(i), *r);
        }
        assert_eq!((header.members, header.capacity, header.tick), (2, 3, 7));
        assert_eq!(view.trail_len(), 2);
        assert_eq!(view.trail_point(1), trail[1]);
        assert!(view.follows_trail(2) && !view.follows_trail(0));
        assert!(view.is_member(2, 13) && !view.is_member(2, 12) && !view.is_member(1, 0));
    }

    #[test]
    fn a_report_carries_its_state_and_identity() {
        let me = Identity {
            id: 4,
            pid: 99,
            incarnation: 123,
            hash: [1; 32],
        };
        let r = me.report(ReportKind::Step, 8, Some(state(2.0, -1.0)));
        assert_eq!(report_state(&r), state(2.0, -1.0));
        assert_eq!(r.report_kind(), Some(ReportKind::Step));
        assert_eq!((r.robot, r.pid, r.incarnation, r.tick), (4, 99, 123, 8));
        let hello = me.report(ReportKind::Hello, 0, None);
        assert_eq!(report_state(&hello), AgentState::default());
    }

    #[test]
    fn grid_order_is_the_members_ranked_by_cell_and_absent_without_a_cutoff() {
        let robots = [Some(state(5.0, 0.0)), None, Some(state(0.0, 0.0))];
        let snap = SliceSnapshot {
            va: AgentState::default(),
            robots: &robots,
        };
        let mut order = GridOrder::default();
        order.rebuild(&snap, None);
        assert!(order.as_slice().is_empty());
        order.rebuild(&snap, Some(1.0));
        let slots: Vec<usize> = order.as_slice().iter().map(|e| e.2).collect();
        assert_eq!(slots, vec![2, 0]);
    }
}
