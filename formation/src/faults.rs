//! Reproducible fault schedules, shared by the reference simulator and the
//! multi-process runtime so that a fault run has a reference trajectory too.

use std::fmt;
use std::str::FromStr;

/// A scheduled kill: robot `robot` is killed when tick `tick` begins. It
/// misses that tick's report, so it is still in snapshot `tick` (its peers
/// feel it one last time) and absent from snapshot `tick + 1` on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Kill {
    /// Robot id.
    pub robot: u32,
    /// The tick at whose beginning it dies.
    pub tick: u64,
}

/// Why a `ID@TICK` kill could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KillParseError {
    /// Not of the form `ID@TICK`.
    #[error("`{0}` is not of the form ID@TICK (e.g. 2@500)")]
    Form(String),
    /// The id is not a whole number.
    #[error("robot id `{0}` in a kill is not a whole number >= 0")]
    Id(String),
    /// The tick is not a whole number.
    #[error("tick `{0}` in a kill is not a whole number >= 0")]
    Tick(String),
}

impl FromStr for Kill {
    type Err = KillParseError;
    fn from_str(s: &str) -> Result<Kill, KillParseError> {
        let (id, tick) = s
            .split_once('@')
            .ok_or_else(|| KillParseError::Form(s.to_string()))?;
        let robot = id
            .trim()
            .parse()
            .map_err(|_| KillParseError::Id(id.to_string()))?;
        let tick = tick
            .trim()
            .parse()
            .map_err(|_| KillParseError::Tick(tick.to_string()))?;
        Ok(Kill { robot, tick })
    }
}

impl fmt::Display for Kill {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}@{}", self.robot, self.tick)
    }
}

/// A reproducible fault schedule: kills, and restarts of killed robots.
///
/// A restart `ID@TICK` brings robot `ID` back in snapshot `TICK`, at rest
/// where it was last seen (a robot whose onboard computer rebooted stays
/// where it stopped); it needs a kill of `ID` at a tick below `TICK - 1`.
/// A robot can be killed and restarted again and again
/// ([`FaultPlan::validate`] has the rules).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FaultPlan {
    /// Robots killed when a tick begins.
    pub kills: Vec<Kill>,
    /// Killed robots started again (same `ID@TICK` form).
    pub restarts: Vec<Kill>,
}

impl FaultPlan {
    /// Whether a kill or a restart is still to come at or after `tick`
    /// (faults of `tick` itself are applied after its stop decision).
    pub fn pending(&self, tick: u64) -> bool {
        self.kills
            .iter()
            .chain(&self.restarts)
            .any(|f| f.tick >= tick)
    }

    /// Whether a restart is still to come at or after `tick`.
    pub fn restart_pending(&self, tick: u64) -> bool {
        self.restarts.iter().any(|f| f.tick >= tick)
    }

    /// The robots killed when `tick` begins.
    pub fn kills_at(&self, tick: u64) -> impl Iterator<Item = usize> + '_ {
        at(&self.kills, tick)
    }

    /// The robots started again at `tick`.
    pub fn restarts_at(&self, tick: u64) -> impl Iterator<Item = usize> + '_ {
        at(&self.restarts, tick)
    }

    /// Whether a kill or a restart happens at `tick` (a failure event).
    pub fn event_at(&self, tick: u64) -> bool {
        self.kills_at(tick)
            .chain(self.restarts_at(tick))
            .next()
            .is_some()
    }
}

fn at(faults: &[Kill], tick: u64) -> impl Iterator<Item = usize> + '_ {
    faults
        .iter()
        .filter(move |f| f.tick == tick)
        .map(|f| f.robot as usize)
}

/// Why a fault schedule does not fit its scenario: each names the bad entry.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FaultPlanError {
    /// A kill's robot is not in the scenario.
    #[error("--kill {kill}: robot {} is outside the scenario (robots 0..={})", .kill.robot, .robots.saturating_sub(1))]
    KillOutside {
        /// The kill.
        kill: Kill,
        /// The scenario's robots.
        robots: usize,
    },
    /// A kill's tick is past the run.
    #[error("--kill {kill}: tick {} is not below the scenario's max_ticks {max_ticks}", .kill.tick)]
    KillTooLate {
        /// The kill.
        kill: Kill,
        /// The scenario's tick budget.
        max_ticks: u64,
    },
    /// The same kill twice.
    #[error("--kill {0}: given twice")]
    KillGivenTwice(Kill),
    /// A restart's robot is not in the scenario.
    #[error("--restart {restart}: robot {} is outside the scenario (robots 0..={})", .restart.robot, .robots.saturating_sub(1))]
    RestartOutside {
        /// The restart.
        restart: Kill,
        /// The scenario's robots.
        robots: usize,
    },
    /// A restart's tick is past the run.
    #[error("--restart {restart}: tick {} is not below max_ticks {max_ticks}", .restart.tick)]
    RestartTooLate {
        /// The restart.
        restart: Kill,
        /// The scenario's tick budget.
        max_ticks: u64,
    },
    /// More restarts of one robot than a run can hold.
    #[error("--restart {0}: robot {robot} is restarted more than {MAX_RESTARTS_PER_ROBOT} times (the most one robot id can rejoin in a run)", robot = .0.robot)]
    TooManyRestarts(Kill),
    /// A restart of a robot not killed before it.
    #[error("--restart {0}: robot {robot} is not killed before tick {tick} (add --kill {robot}@TICK before it)", robot = .0.robot, tick = .0.tick)]
    NotKilled(Kill),
    /// Two restarts without a kill between them.
    #[error("--restart {0}: robot {robot} is restarted twice without a --kill {robot}@TICK in between", robot = .0.robot)]
    RestartedTwice(Kill),
    /// A restart before its robot has left the membership.
    #[error("--restart {restart}: must be at tick {} or later (the robot is killed at tick {killed} and leaves the membership at tick {})", .killed + 2, .killed + 1)]
    RestartTooSoon {
        /// The restart.
        restart: Kill,
        /// The tick its robot is killed at.
        killed: u64,
    },
    /// Two kills without a restart between them.
    #[error("--kill {0}: robot {robot} is killed twice without a --restart {robot}@TICK in between", robot = .0.robot)]
    KilledTwice(Kill),
    /// A kill before its robot is back.
    #[error("--kill {kill}: must be at tick {} or later (the robot is restarted at tick {restarted})", .restarted + 1)]
    KillTooSoon {
        /// The kill.
        kill: Kill,
        /// The tick its robot is restarted at.
        restarted: u64,
    },
}

/// How many times one robot can be restarted in a run: a bound on the
/// plan, so that one robot cannot take up the multi-process runtime's
/// slack of report publishers for processes that died and are not yet
/// cleaned up (the coordinator sizes `fpf/reports` for two processes per
/// robot). The simulator keeps to it so every plan it accepts can be run
/// multi-process.
pub const MAX_RESTARTS_PER_ROBOT: usize = 15;

impl FaultPlan {
    /// Checks the plan against a scenario: ids in range, ticks below
    /// `max_ticks`, and per robot its kills and restarts alternate, in tick
    /// order, starting with a kill: a robot is killed only while it runs, a
    /// restart comes at least two ticks after its kill (the robot is gone
    /// for at least one tick), and a robot can be killed and restarted any
    /// number of times up to [`MAX_RESTARTS_PER_ROBOT`]. The error names
    /// the bad entry.
    pub fn validate(&self, robots: usize, max_ticks: u64) -> Result<(), FaultPlanError> {
        validate_kills(&self.kills, robots, max_ticks)?;
        let mut events: Vec<(u32, u64, bool)> = Vec::new();
        for r in &self.restarts {
            if r.robot as usize >= robots {
                return Err(FaultPlanError::RestartOutside {
                    restart: *r,
                    robots,
                });
            }
            if r.tick >= max_ticks {
                return Err(FaultPlanError::RestartTooLate {
                    restart: *r,
                    max_ticks,
                });
            }
            events.push((r.robot, r.tick, true));
        }
        events.extend(self.kills.iter().map(|k| (k.robot, k.tick, false)));
        // Per robot in tick order; at one tick a restart sorts first, so a
        // kill at its restart's tick is refused as too early.
        events.sort_unstable_by_key(|&(robot, tick, restart)| (robot, tick, !restart));
        let mut last: Option<(u32, u64, bool)> = None;
        let mut restarts = 0;
        for &(robot, tick, restart) in &events {
            if last.is_none_or(|p| p.0 != robot) {
                restarts = 0;
            }
            restarts += usize::from(restart);
            let e = Kill { robot, tick };
            if restarts > MAX_RESTARTS_PER_ROBOT {
                return Err(FaultPlanError::TooManyRestarts(e));
            }
            let prev = last.filter(|p| p.0 == robot);
            match (prev, restart) {
                (None, true) => return Err(FaultPlanError::NotKilled(e)),
                (Some((_, _, true)), true) => return Err(FaultPlanError::RestartedTwice(e)),
                (Some((_, k, false)), true) if tick <= k + 1 => {
                    return Err(FaultPlanError::RestartTooSoon {
                        restart: e,
                        killed: k,
                    })
                }
                (Some((_, _, false)), false) => return Err(FaultPlanError::KilledTwice(e)),
                (Some((_, r, true)), false) if tick <= r => {
                    return Err(FaultPlanError::KillTooSoon {
                        kill: e,
                        restarted: r,
                    })
                }
                _ => {}
            }
            last = Some((robot, tick, restart));
        }
        Ok(())
    }
}

/// Checks a kill schedule against a scenario: ids in range, ticks within the
/// budget, no robot killed twice at one tick. The error names the bad
/// entry. [`FaultPlan::validate`] checks kills against restarts.
pub fn validate_kills(kills: &[Kill], robots: usize, max_ticks: u64) -> Result<(), FaultPlanError> {
    let mut seen = std::collections::BTreeSet::new();
    for &kill in kills {
        if kill.robot as usize >= robots {
            return Err(FaultPlanError::KillOutside { kill, robots });
        }
        if kill.tick >= max_ticks {
            return Err(FaultPlanError::KillTooLate { kill, max_ticks });
        }
        if !seen.insert((kill.robot, kill.tick)) {
            return Err(FaultPlanError::KillGivenTwice(kill));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        assert_eq!(
            "3@120".parse::<Kill>(),
            Ok(Kill {
                robot: 3,
                tick: 120
            })
        );
        assert!(matches!(
            "3-120".parse::<Kill>(),
            Err(KillParseError::Form(_))
        ));
        assert!(matches!("x@1".parse::<Kill>(), Err(KillParseError::Id(_))));
        assert!(matches!(
            "1@-4".parse::<Kill>(),
            Err(KillParseError::Tick(_))
        ));
        assert!(validate_kills(&[Kill { robot: 5, tick: 1 }], 5, 10)
            .unwrap_err()
            .to_string()
            .contains("outside"));
        assert!(validate_kills(
            &[Kill { robot: 1, tick: 1 }, Kill { robot: 1, tick: 1 }],
            5,
            10
        )
        .is_err());
        let two_kills = FaultPlan {
            kills: vec![Kill { robot: 1, tick: 1 }, Kill { robot: 1, tick: 2 }],
            restarts: vec![],
        };
        assert!(two_kills
            .validate(5, 10)
            .unwrap_err()
            .to_string()
            .contains("killed twice without a --restart"));
        assert!(validate_kills(&[Kill { robot: 1, tick: 10 }], 5, 10).is_err());
        let k = Kill { robot: 1, tick: 3 };
        let plan = |t| FaultPlan {
            kills: vec![k],
            restarts: vec![Kill { robot: 1, tick: t }],
        };
        assert!(plan(4).validate(5, 10).is_err());
        assert!(plan(5).validate(5, 10).is_ok());
        assert!(FaultPlan {
            kills: vec![],
            restarts: vec![k]
        }
        .validate(5, 10)
        .is_err());
    }

    fn events(spec: &[(&str, u32, u64)]) -> FaultPlan {
        let mut plan = FaultPlan::default();
        for &(what, robot, tick) in spec {
            let e = Kill { robot, tick };
            match what {
                "kill" => plan.kills.push(e),
                _ => plan.restarts.push(e),
            }
        }
        plan
    }

    #[test]
    fn kills_and_restarts_alternate_per_robot() {
        // Given out of order, and mixed with another robot: fine.
        let ok = events(&[
            ("restart", 1, 30),
            ("kill", 1, 10),
            ("kill", 2, 10),
            ("kill", 1, 40),
            ("restart", 1, 12),
            ("kill", 1, 20),
        ]);
        assert_eq!(ok.validate(5, 100), Ok(()));
        let refused = |spec: &[(&str, u32, u64)], what: &str| {
            let e = events(spec).validate(5, 100).unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        };
        refused(
            &[("kill", 1, 10), ("restart", 1, 12), ("restart", 1, 20)],
            "restarted twice",
        );
        refused(
            &[("kill", 1, 10), ("restart", 1, 12), ("kill", 1, 12)],
            "must be at tick 13 or later",
        );
        refused(
            &[("kill", 1, 10), ("restart", 1, 11)],
            "must be at tick 12 or later (the robot is killed at tick 10",
        );
        refused(&[("restart", 1, 5), ("kill", 1, 10)], "not killed before");
        refused(
            &[("kill", 1, 10), ("restart", 7, 20)],
            "outside the scenario",
        );
        refused(&[("kill", 1, 10), ("restart", 1, 100)], "max_ticks");
        let cycles = |n: u64| {
            let mut spec = Vec::new();
            for k in 0..n {
                spec.push(("kill", 1, 10 * k));
                spec.push(("restart", 1, 10 * k + 5));
            }
            spec
        };
        assert_eq!(
            events(&cycles(MAX_RESTARTS_PER_ROBOT as u64)).validate(5, 1000),
            Ok(())
        );
        let e = events(&cycles(MAX_RESTARTS_PER_ROBOT as u64 + 1))
            .validate(5, 1000)
            .unwrap_err()
            .to_string();
        assert!(e.contains("restarted more than 15 times"), "{e}");
    }

    #[test]
    fn every_refusal_reads_as_one_line_naming_its_entry() {
        let k = |robot, tick| Kill { robot, tick };
        let cases = [
            (
                FaultPlanError::KillOutside { kill: k(5, 1), robots: 5 },
                "--kill 5@1: robot 5 is outside the scenario (robots 0..=4)",
            ),
            (
                FaultPlanError::KillTooLate { kill: k(1, 10), max_ticks: 10 },
                "--kill 1@10: tick 10 is not below the scenario's max_ticks 10",
            ),
            (FaultPlanError::KillGivenTwice(k(1, 1)), "--kill 1@1: given twice"),
            (
                FaultPlanError::RestartOutside { restart: k(7, 20), robots: 5 },
                "--restart 7@20: robot 7 is outside the scenario (robots 0..=4)",
            ),
            (
                FaultPlanError::RestartTooLate { restart: k(1, 100), max_ticks: 100 },
                "--restart 1@100: tick 100 is not below max_ticks 100",
            ),
            (
                FaultPlanError::TooManyRestarts(k(1, 155)),
                "--restart 1@155: robot 1 is restarted more than 15 times (the most one robot id can rejoin in a run)",
            ),
            (
                FaultPlanError::NotKilled(k(1, 5)),
                "--restart 1@5: robot 1 is not killed before tick 5 (add --kill 1@TICK before it)",
            ),
            (
                FaultPlanError::RestartedTwice(k(1, 20)),
                "--restart 1@20: robot 1 is restarted twice without a --kill 1@TICK in between",
            ),
            (
                FaultPlanError::RestartTooSoon { restart: k(1, 801), killed: 800 },
                "--restart 1@801: must be at tick 802 or later (the robot is killed at tick 800 and leaves the membership at tick 801)",
            ),
            (
                FaultPlanError::KilledTwice(k(1, 2)),
                "--kill 1@2: robot 1 is killed twice without a --restart 1@TICK in between",
            ),
            (
                FaultPlanError::KillTooSoon { kill: k(1, 12), restarted: 12 },
                "--kill 1@12: must be at tick 13 or later (the robot is restarted at tick 12)",
            ),
        ];
        for (e, text) in cases {
            assert_eq!(e.to_string(), text);
        }
    }
}
