//! Who is in a run, and the rules by which that changes: the membership
//! the reference simulator ([`crate::sim`]) and the coordinator's session
//! both keep, so that a fault run gives the same trajectory in both.
//!
//! The rules, per tick `k`:
//!
//! 1. Rejoins first ([`Roster::rejoin`]): a robot removed earlier comes
//!    back in snapshot `k` at rest where it was last seen; a robot never
//!    seen, or still a member, is refused.
//! 2. Snapshot `k` is the current states ([`Roster::snapshot`]); the stop
//!    decision ([`crate::sim::stop_reason`]) reads it.
//! 3. The steps of tick `k` fill the next states ([`Roster::begin_step`],
//!    [`Roster::set_next`]).
//! 4. A robot that fails in tick `k` (killed, silent, rejected) is removed
//!    ([`Roster::remove`]): it is in snapshot `k`, where it is last seen,
//!    and absent from snapshot `k + 1` on.
//! 5. [`Roster::advance`]: the next states become the current ones.

use crate::dynamics::{AgentState, SliceSnapshot};
use nalgebra::Vector2;

/// Why a robot cannot rejoin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RejoinError {
    /// The robot is a member still (its removal has not happened yet).
    #[error("robot {0} is still a member")]
    Member(usize),
    /// The robot was never removed in this run, so it has no place to come
    /// back to.
    #[error("robot {0} was never seen leaving this run")]
    NeverSeen(usize),
    /// No such slot.
    #[error("robot {0} is outside the run")]
    OutOfRange(usize),
}

/// The membership of a run: the current states by slot (`None`: not a
/// member), the next tick's states being filled, where each removed robot
/// was last seen, and a generation counted up at every change.
#[derive(Debug, Clone)]
pub struct Roster {
    robots: Vec<Option<AgentState>>,
    next: Vec<Option<AgentState>>,
    last_seen: Vec<Option<AgentState>>,
    generation: u64,
}

impl Roster {
    /// A roster at its first tick, with these states by slot; generation 1.
    pub fn new(start: Vec<Option<AgentState>>) -> Roster {
        let n = start.len();
        Roster {
            robots: start,
            next: vec![None; n],
            last_seen: vec![None; n],
            generation: 1,
        }
    }

    /// The current states by slot.
    pub fn states(&self) -> &[Option<AgentState>] {
        &self.robots
    }

    /// The number of slots (members or not).
    pub fn slots(&self) -> usize {
        self.robots.len()
    }

    /// The current state of robot `id`, if it is a member.
    pub fn state(&self, id: usize) -> Option<AgentState> {
        self.robots.get(id).copied().flatten()
    }

    /// Whether robot `id` is a member.
    pub fn is_member(&self, id: usize) -> bool {
        self.state(id).is_some()
    }

    /// How many robots are members.
    pub fn members(&self) -> usize {
        self.robots.iter().filter(|r| r.is_some()).count()
    }

    /// Counted up at every removal and rejoin, from 1.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Where robot `id` was last seen before its latest removal.
    pub fn last_seen(&self, id: usize) -> Option<AgentState> {
        self.last_seen.get(id).copied().flatten()
    }

    /// The current snapshot, with the virtual agent `va`.
    pub fn snapshot(&self, va: AgentState) -> SliceSnapshot<'_> {
        SliceSnapshot {
            va,
            robots: &self.robots,
        }
    }

    /// Starts a tick's steps: no next state yet.
    pub fn begin_step(&mut self) {
        self.next.fill(None);
    }

    /// The current snapshot (with the virtual agent `va`) to step from,
    /// and the next states to fill, side by side.
    pub fn split(&mut self, va: AgentState) -> (SliceSnapshot<'_>, &mut [Option<AgentState>]) {
        (
            SliceSnapshot {
                va,
                robots: &self.robots,
            },
            &mut self.next,
        )
    }

    /// Robot `id`'s state in the next snapshot (`None`: not a member then).
    pub fn set_next(&mut self, id: usize, state: Option<AgentState>) {
        self.next[id] = state;
    }

    /// Removes member `id`: it stays in the current snapshot, where it is
    /// last seen, and is absent from the next one on. A robot that is not
    /// a member is left as it is.
    pub fn remove(&mut self, id: usize) {
        let Some(seen) = self.state(id) else {
            return;
        };
        self.next[id] = None;
        self.last_seen[id] = Some(seen);
        self.generation += 1;
    }

    /// Admits removed robot `id` back into the current snapshot, at rest
    /// where it was last seen (a robot whose computer restarted stays where
    /// it stopped); its state.
    pub fn rejoin(&mut self, id: usize) -> Result<AgentState, RejoinError> {
        let slot = self.robots.get(id).ok_or(RejoinError::OutOfRange(id))?;
        if slot.is_some() {
            return Err(RejoinError::Member(id));
        }
        let seen = self.last_seen[id].ok_or(RejoinError::NeverSeen(id))?;
        let state = AgentState {
            pos: seen.pos,
            vel: Vector2::zeros(),
        };
        self.robots[id] = Some(state);
        self.generation += 1;
        Ok(state)
    }

    /// The next states become the current ones.
    pub fn advance(&mut self) {
        std::mem::swap(&mut self.robots, &mut self.next);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moving(x: f64) -> AgentState {
        AgentState {
            pos: Vector2::new(x, 0.0),
            vel: Vector2::new(0.5, -0.25),
        }
    }

    fn roster(n: usize) -> Roster {
        Roster::new((0..n).map(|i| Some(moving(i as f64))).collect())
    }

    /// One tick in which every member steps by `dx` and `failed` are removed.
    fn tick(r: &mut Roster, dx: f64, failed: &[usize]) {
        r.begin_step();
        for id in 0..r.slots() {
            let next = r.state(id).map(|s| moving(s.pos.x + dx));
            r.set_next(id, next);
        }
        for &id in failed {
            r.remove(id);
        }
        r.advance();
    }

    #[test]
    fn a_removed_robot_is_in_the_current_snapshot_and_gone_from_the_next() {
        let mut r = roster(3);
        r.begin_step();
        r.set_next(0, Some(moving(10.0)));
        r.set_next(1, Some(moving(11.0)));
        r.set_next(2, Some(moving(12.0)));
        r.remove(1);
        assert_eq!(r.state(1), Some(moving(1.0)), "still in snapshot k");
        assert_eq!(r.last_seen(1), Some(moving(1.0)));
        r.advance();
        assert_eq!(r.states(), &[Some(moving(10.0)), None, Some(moving(12.0))]);
        assert_eq!(r.members(), 2);
    }

    #[test]
    fn a_rejoin_is_at_rest_where_the_robot_was_last_seen() {
        let mut r = roster(2);
        tick(&mut r, 1.0, &[0]);
        tick(&mut r, 1.0, &[]);
        let back = r.rejoin(0).expect("removed before");
        assert_eq!(back, AgentState::at_rest([0.0, 0.0]));
        assert_eq!(r.state(0), Some(back));
        assert_eq!(r.state(1), Some(moving(3.0)));
    }

    #[test]
    fn only_a_removed_robot_rejoins() {
        let mut r = roster(2);
        assert_eq!(r.rejoin(0), Err(RejoinError::Member(0)));
        assert_eq!(r.rejoin(5), Err(RejoinError::OutOfRange(5)));
        let mut vacant = Roster::new(vec![Some(moving(0.0)), None]);
        assert_eq!(vacant.rejoin(1), Err(RejoinError::NeverSeen(1)));
        tick(&mut r, 1.0, &[1]);
        assert!(r.rejoin(1).is_ok());
        assert_eq!(r.rejoin(1), Err(RejoinError::Member(1)));
    }

    #[test]
    fn every_change_counts_a_generation() {
        let mut r = roster(3);
        assert_eq!(r.generation(), 1);
        tick(&mut r, 1.0, &[0, 2]);
        assert_eq!(r.generation(), 3);
        r.remove(0); // not a member: nothing changes
        assert_eq!(r.generation(), 3);
        r.rejoin(2).expect("removed");
        assert_eq!(r.generation(), 4);
    }

    #[test]
    fn removed_again_it_is_last_seen_at_its_latest_place() {
        let mut r = roster(1);
        tick(&mut r, 1.0, &[0]);
        r.rejoin(0).expect("removed");
        tick(&mut r, 2.0, &[]);
        tick(&mut r, 2.0, &[0]);
        assert_eq!(r.last_seen(0).map(|s| s.pos.x), Some(2.0));
        assert_eq!(r.members(), 0);
    }
}
