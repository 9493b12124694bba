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

/// How many times one robot can be restarted in a run. The multi-process
/// runtime's limit (a robot's report blackboard has one entry per process
/// of that id, and a crashed process's entry stays taken:
/// `ipc_types::REPORT_ENTRIES`); the simulator keeps to it so every plan it
/// accepts can be run multi-process.
pub const MAX_RESTARTS_PER_ROBOT: usize = 15;

impl FaultPlan {
    /// Checks the plan against a scenario: ids in range, ticks below
    /// `max_ticks`, and per robot its kills and restarts alternate, in tick
    /// order, starting with a kill: a robot is killed only while it runs, a
    /// restart comes at least two ticks after its kill (the robot is gone
    /// for at least one tick), and a robot can be killed and restarted any
    /// number of times up to [`MAX_RESTARTS_PER_ROBOT`]. Returns a message
    /// naming the bad entry.
    pub fn validate(&self, robots: usize, max_ticks: u64) -> Result<(), String> {
        validate_kills(&self.kills, robots, max_ticks)?;
        let mut events: Vec<(u32, u64, bool)> = Vec::new();
        for r in &self.restarts {
            if r.robot as usize >= robots {
                return Err(format!(
                    "--restart {r}: robot {} is outside the scenario (robots 0..={})",
                    r.robot,
                    robots.saturating_sub(1)
                ));
            }
            if r.tick >= max_ticks {
                return Err(format!(
                    "--restart {r}: tick {} is not below max_ticks {max_ticks}",
                    r.tick
                ));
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
            if restarts > MAX_RESTARTS_PER_ROBOT {
                return Err(format!(
                    "--restart {}: robot {robot} is restarted more than {MAX_RESTARTS_PER_ROBOT} times (the most one robot id can rejoin in a run)",
                    Kill { robot, tick }
                ));
            }
            let e = Kill { robot, tick };
            let prev = last.filter(|p| p.0 == robot);
            match (prev, restart) {
                (None, true) => {
                    return Err(format!(
                        "--restart {e}: robot {robot} is not killed before tick {tick} (add --kill {robot}@TICK before it)"
                    ))
                }
                (Some((_, _, true)), true) => {
                    return Err(format!(
                        "--restart {e}: robot {robot} is restarted twice without a --kill {robot}@TICK in between"
                    ))
                }
                (Some((_, k, false)), true) if tick <= k + 1 => {
                    return Err(format!(
                        "--restart {e}: must be at tick {} or later (the robot is killed at tick {k} and leaves the membership at tick {})",
                        k + 2,
                        k + 1
                    ))
                }
                (Some((_, _, false)), false) => {
                    return Err(format!(
                        "--kill {e}: robot {robot} is killed twice without a --restart {robot}@TICK in between"
                    ))
                }
                (Some((_, r, true)), false) if tick <= r => {
                    return Err(format!(
                        "--kill {e}: must be at tick {} or later (the robot is restarted at tick {r})",
                        r + 1
                    ))
                }
                _ => {}
            }
            last = Some((robot, tick, restart));
        }
        Ok(())
    }
}

/// Checks a kill schedule against a scenario: ids in range, ticks within the
/// budget, no robot killed twice at one tick. Returns a message naming the
/// bad entry. [`FaultPlan::validate`] checks kills against restarts.
pub fn validate_kills(kills: &[Kill], robots: usize, max_ticks: u64) -> Result<(), String> {
    let mut seen = std::collections::BTreeSet::new();
    for k in kills {
        if k.robot as usize >= robots {
            return Err(format!(
                "--kill {k}: robot {} is outside the scenario (robots 0..={})",
                k.robot,
                robots.saturating_sub(1)
            ));
        }
        if k.tick >= max_ticks {
            return Err(format!(
                "--kill {k}: tick {} is not below the scenario's max_ticks {max_ticks}",
                k.tick
            ));
        }
        if !seen.insert((k.robot, k.tick)) {
            return Err(format!("--kill {k}: given twice"));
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
            let e = events(spec).validate(5, 100).unwrap_err();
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
            .unwrap_err();
        assert!(e.contains("restarted more than 15 times"), "{e}");
    }
}
