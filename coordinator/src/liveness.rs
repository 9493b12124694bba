//! Who of a tick's pending members is gone, and why: the coordinator's
//! liveness checks as one type, [`Watch`], over what can tell ([`Probe`]:
//! the spawned robots' exits, the transport's view of processes and
//! presence).
//!
//! Per pass of the collect loop, in this order:
//!
//! 1. spawned robots that exited, asked on a SIGCHLD and after a wait that
//!    brought nothing (they never report);
//! 2. robots started by someone else whose process is gone, asked after a
//!    wait that brought nothing or ran out, from [`FOREIGN_CHECK_AFTER`]
//!    into the tick (a short cycle costs nothing while every robot
//!    reports in time);
//! 3. once per tick, half-way to the deadline, robots started by someone
//!    else whose presence the transport saw end.
//!
//! After the loop, whoever is still pending missed the deadline
//! ([`Watch::missed`]).

use std::time::{Duration, Instant};

/// How far into a tick a robot started by someone else may be checked for
/// a vanished process.
pub const FOREIGN_CHECK_AFTER: Duration = Duration::from_millis(20);

/// What can tell that a robot is gone.
pub trait Probe {
    /// `Some(exit code)` if spawned robot `id` has exited (`None` inside:
    /// killed by a signal).
    fn exited(&mut self, id: usize) -> Option<Option<i32>>;
    /// Whether the process `pid` that robot `id` said hello from is gone.
    fn process_gone(&self, id: usize, pid: u32) -> bool;
    /// Robots whose presence the transport saw end.
    fn dead_robots(&self) -> Vec<u32>;
    /// What [`Probe::process_gone`] and [`Probe::dead_robots`] found, in
    /// words.
    fn gone_cause(&self) -> &'static str;
}

/// What one pass of the collect loop saw.
#[derive(Debug, Clone, Copy)]
pub struct Pass {
    /// The wait brought no report.
    pub empty: bool,
    /// The wait ran its whole time.
    pub ran_out: bool,
    /// A SIGCHLD came since the last pass.
    pub child_exited: bool,
    /// When the pass looks.
    pub now: Instant,
}

/// The liveness checks of one tick.
#[derive(Debug, Clone)]
pub struct Watch {
    spawned: bool,
    t0: Instant,
    presence_at: Instant,
    presence_checked: bool,
    deadline: Duration,
}

impl Watch {
    /// The checks of a tick begun at `t0` whose collection starts `now`,
    /// with a report deadline of `deadline`; `spawned`: the robots are this
    /// coordinator's children (their exits are seen at once, so presence
    /// is not asked).
    pub fn new(spawned: bool, t0: Instant, now: Instant, deadline: Duration) -> Watch {
        Watch {
            spawned,
            t0,
            presence_at: now + deadline / 2,
            presence_checked: spawned,
            deadline,
        }
    }

    /// The pending members (`pending`, `n_pending` of them) found gone in
    /// this pass, each with its cause; they are no longer pending.
    pub fn check(
        &mut self,
        pass: Pass,
        pending: &mut [bool],
        n_pending: usize,
        pids: &[u32],
        probe: &mut impl Probe,
    ) -> Vec<(usize, String)> {
        let mut gone = Vec::new();
        if self.spawned && (pass.child_exited || pass.empty) {
            for (id, _) in pending.iter().enumerate().filter(|p| *p.1) {
                if let Some(code) = probe.exited(id) {
                    gone.push((id, exit_text(code)));
                }
            }
        }
        if !self.spawned
            && (pass.empty || pass.ran_out)
            && n_pending > gone.len()
            && pass.now.saturating_duration_since(self.t0) >= FOREIGN_CHECK_AFTER
        {
            let cause = probe.gone_cause();
            for (id, _) in pending.iter().enumerate().filter(|p| *p.1) {
                if probe.process_gone(id, pids[id]) {
                    gone.push((id, cause.into()));
                }
            }
        }
        mark(pending, &gone);
        if !self.presence_checked && n_pending > gone.len() && pass.now >= self.presence_at {
            self.presence_checked = true;
            let cause = probe.gone_cause();
            for id in probe.dead_robots().into_iter().map(|id| id as usize) {
                if pending.get(id).copied().unwrap_or(false) {
                    pending[id] = false;
                    gone.push((id, cause.into()));
                }
            }
        }
        gone
    }

    /// The members still pending after the last pass: each missed the
    /// deadline.
    pub fn missed(&self, pending: &[bool]) -> Vec<(usize, String)> {
        let why = format!("missed the {} ms deadline", self.deadline.as_millis());
        (0..pending.len())
            .filter(|&id| pending[id])
            .map(|id| (id, why.clone()))
            .collect()
    }
}

fn mark(pending: &mut [bool], gone: &[(usize, String)]) {
    for &(id, _) in gone {
        pending[id] = false;
    }
}

/// How long the members have to report in `tick`: `deadline`, except that
/// tick 0 may meet robots still settling in after the join and gets the
/// join timeout.
pub fn tick_deadline(tick: u64, deadline: Duration, join_timeout: Duration) -> Duration {
    if tick == 0 {
        join_timeout.max(deadline)
    } else {
        deadline
    }
}

/// How a robot process ended, in words.
pub fn exit_text(code: Option<i32>) -> String {
    match code {
        Some(c) => format!("exited with {c}"),
        None => "was killed by a signal".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Fake {
        exited: Vec<(usize, Option<i32>)>,
        gone_pids: Vec<u32>,
        dead: Vec<u32>,
    }

    impl Probe for Fake {
        fn exited(&mut self, id: usize) -> Option<Option<i32>> {
            let at = self.exited.iter().position(|e| e.0 == id)?;
            Some(self.exited.remove(at).1)
        }
        fn process_gone(&self, _id: usize, pid: u32) -> bool {
            self.gone_pids.contains(&pid)
        }
        fn dead_robots(&self) -> Vec<u32> {
            self.dead.clone()
        }
        fn gone_cause(&self) -> &'static str {
            "process died"
        }
    }

    fn pass(now: Instant, empty: bool, ran_out: bool, child_exited: bool) -> Pass {
        Pass {
            empty,
            ran_out,
            child_exited,
            now,
        }
    }

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn spawned_exits_are_asked_on_sigchld_or_an_empty_wait() {
        let t0 = Instant::now();
        let mut w = Watch::new(true, t0, t0, 2000 * MS);
        let mut p = Fake {
            exited: vec![(1, Some(7)), (2, None)],
            ..Fake::default()
        };
        let mut pending = vec![true; 3];
        let pids = [0; 3];
        // A report came and no SIGCHLD: nobody asked.
        let gone = w.check(
            pass(t0, false, false, false),
            &mut pending,
            3,
            &pids,
            &mut p,
        );
        assert!(gone.is_empty());
        let gone = w.check(pass(t0, false, false, true), &mut pending, 3, &pids, &mut p);
        assert_eq!(
            gone,
            vec![
                (1, "exited with 7".to_string()),
                (2, "was killed by a signal".to_string())
            ]
        );
        assert_eq!(pending, [true, false, false]);
    }

    #[test]
    fn spawned_robots_are_never_asked_for_processes_or_presence() {
        let t0 = Instant::now();
        let mut w = Watch::new(true, t0, t0, 2000 * MS);
        let mut p = Fake {
            gone_pids: vec![10],
            dead: vec![0],
            ..Fake::default()
        };
        let mut pending = vec![true];
        let late = t0 + 5000 * MS;
        let gone = w.check(
            pass(late, true, true, false),
            &mut pending,
            1,
            &[10],
            &mut p,
        );
        assert!(gone.is_empty());
    }

    #[test]
    fn a_foreign_process_is_asked_from_20_ms_into_the_tick() {
        let t0 = Instant::now();
        let mut w = Watch::new(false, t0, t0, 2000 * MS);
        let mut p = Fake {
            gone_pids: vec![11],
            ..Fake::default()
        };
        let pids = [10, 11];
        let mut pending = vec![true, true];
        let early = pass(t0 + 5 * MS, true, true, false);
        assert!(w.check(early, &mut pending, 2, &pids, &mut p).is_empty());
        // A wait that brought a report, late enough: not asked either.
        let busy = pass(t0 + 30 * MS, false, false, false);
        assert!(w.check(busy, &mut pending, 2, &pids, &mut p).is_empty());
        let idle = pass(t0 + 30 * MS, false, true, false);
        let gone = w.check(idle, &mut pending, 2, &pids, &mut p);
        assert_eq!(gone, vec![(1, "process died".to_string())]);
        assert_eq!(pending, [true, false]);
    }

    #[test]
    fn presence_is_asked_once_half_way_to_the_deadline() {
        let t0 = Instant::now();
        let mut w = Watch::new(false, t0, t0, 100 * MS);
        let mut p = Fake {
            dead: vec![0, 2, 9],
            ..Fake::default()
        };
        let pids = [0; 3];
        let mut pending = vec![true, false, true];
        let before = pass(t0 + 40 * MS, false, false, false);
        assert!(w.check(before, &mut pending, 2, &pids, &mut p).is_empty());
        let after = pass(t0 + 50 * MS, false, false, false);
        let gone = w.check(after, &mut pending, 2, &pids, &mut p);
        assert_eq!(
            gone,
            vec![(0, "process died".into()), (2, "process died".into())]
        );
        // Robot 1 is not pending and robot 9 is outside the run: not named.
        pending[1] = true;
        p.dead = vec![1];
        let again = pass(t0 + 60 * MS, false, false, false);
        assert!(w.check(again, &mut pending, 1, &pids, &mut p).is_empty());
    }

    #[test]
    fn a_vanished_robot_is_not_named_twice_by_presence() {
        let t0 = Instant::now();
        let mut w = Watch::new(false, t0, t0, 40 * MS);
        let mut p = Fake {
            gone_pids: vec![5],
            dead: vec![0],
            ..Fake::default()
        };
        let mut pending = vec![true, true];
        let gone = w.check(
            pass(t0 + 30 * MS, true, true, false),
            &mut pending,
            2,
            &[5, 6],
            &mut p,
        );
        assert_eq!(gone, vec![(0, "process died".to_string())]);
        assert_eq!(pending, [false, true]);
    }

    #[test]
    fn whoever_is_still_pending_missed_the_deadline() {
        let t0 = Instant::now();
        let w = Watch::new(false, t0, t0, 2000 * MS);
        assert_eq!(
            w.missed(&[false, true]),
            vec![(1, "missed the 2000 ms deadline".to_string())]
        );
    }

    #[test]
    fn tick_0_waits_the_join_timeout() {
        let (d, j) = (2000 * MS, 60_000 * MS);
        assert_eq!(tick_deadline(0, d, j), j);
        assert_eq!(tick_deadline(1, d, j), d);
        assert_eq!(tick_deadline(0, d, MS), d);
    }
}
