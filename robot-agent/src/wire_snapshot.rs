//! The snapshot as it lies in shared memory, read in place through
//! [`formation::Snapshot`]: no copy of the peers' states is made.

use formation::{AgentState, Snapshot};
use ipc_types::{RobotSlot, SlotStatus, SnapshotHeader};
use nalgebra::Vector2;

// The trail a snapshot carries is the planner's.
const _: () = assert!(ipc_types::wire::TRAIL_LEN == formation::agent::TRAIL_LEN);

/// A view on one snapshot sample: its header and its slot slice.
#[derive(Debug, Clone, Copy)]
pub struct WireSnapshot<'a> {
    /// The header (virtual agent, tick, membership).
    pub header: &'a SnapshotHeader,
    /// Every slot, indexed by robot id.
    pub slots: &'a [RobotSlot],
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
        (self.header.trail_len as usize).min(ipc_types::wire::TRAIL_LEN)
    }

    fn follows_trail(&self, id: usize) -> bool {
        self.slots.get(id).is_some_and(|s| s.follow != 0)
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
