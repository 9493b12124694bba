//! The process exit codes of both binaries, in one table.
//!
//! [`TABLE`] is the single source: the named constants of [`coordinator`]
//! and [`robot`] are checked against it at compile time, `--help` of both
//! binaries prints [`help`], and the README's "Exit codes" table is
//! [`markdown`] (a test in the `tests` crate keeps the two equal).

/// The meaning of a code for a binary that never exits with it.
pub const NONE: &str = "-";

/// One exit code and what it means for each binary ([`NONE`] if unused).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExitCode {
    /// The process exit status.
    pub code: i32,
    /// What it means when `coordinator` exits with it.
    pub coordinator: &'static str,
    /// What it means when `robot-agent` exits with it.
    pub robot: &'static str,
}

/// One of the two binaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Binary {
    /// `coordinator`.
    Coordinator,
    /// `robot-agent`.
    Robot,
}

impl ExitCode {
    /// What this code means for `binary`; `None` if it never exits with it.
    pub const fn meaning(&self, binary: Binary) -> Option<&'static str> {
        let m = match binary {
            Binary::Coordinator => self.coordinator,
            Binary::Robot => self.robot,
        };
        if is_none(m) {
            None
        } else {
            Some(m)
        }
    }
}

/// Whether `meaning` is [`NONE`] (a `const` string comparison).
const fn is_none(meaning: &str) -> bool {
    let b = meaning.as_bytes();
    b.len() == 1 && b[0] == b'-'
}

/// Every exit code of either binary, in ascending order.
pub const TABLE: &[ExitCode] = &[
    ExitCode {
        code: 0,
        coordinator: "success",
        robot: "the coordinator ended the run",
    },
    ExitCode {
        code: 1,
        coordinator: "internal error",
        robot: NONE,
    },
    ExitCode {
        code: 2,
        coordinator: "invalid input: bad CLI value, malformed/invalid/unreadable scenario, infeasible design-map point, more robots than the descriptor limit allows, outputs estimated above `--max-output-gb`, a `--live` address that is malformed or cannot be listened on (message names the field)",
        robot: "invalid input: bad argument, id outside the scenario, bad `--scenario` file",
    },
    ExitCode {
        code: 3,
        coordinator: "output directory not writable, not empty (without `--force`), or holding files no run writes (checked before the run starts)",
        robot: "refused: protocol version, wire types or scenario hash differ from the coordinator's",
    },
    ExitCode {
        code: 4,
        coordinator: "not every robot joined in time (names the missing ids), a spawned robot exited before joining, or no live viewer subscribed within `--live-wait-client`",
        robot: "no coordinator announced the run within `--join-timeout-s`",
    },
    ExitCode {
        code: 5,
        coordinator: "shared-memory failure, the run id is in use by a live coordinator, a file under the run's names is not this user's (the message names it), or the robot zygote failed to start a robot (`--spawn-exec` avoids it)",
        robot: "shared-memory failure, the robot id is already taken by a live process, or a file under the run's names is not this user's",
    },
    ExitCode {
        code: 6,
        coordinator: NONE,
        robot: "the coordinator was lost mid-run",
    },
    ExitCode {
        code: 7,
        coordinator: NONE,
        robot: "removed from the membership",
    },
    ExitCode {
        code: 8,
        coordinator: NONE,
        robot: "stopped by SIGINT or SIGTERM",
    },
    ExitCode {
        code: 9,
        coordinator: "the run stalled: no progress of the virtual agent or of the lagging robots, replans did not help (`stop_reason = \"stalled\"`; outputs written, `metrics.json` names why)",
        robot: NONE,
    },
    ExitCode {
        code: 10,
        coordinator: "no robot was left in the run and none was to be restarted (`stop_reason = \"no_members\"`; outputs written)",
        robot: NONE,
    },
    ExitCode {
        code: 101,
        coordinator: NONE,
        robot: "(fixture `crash_at_tick` only) simulated crash",
    },
    ExitCode {
        code: 130,
        coordinator: "interrupted by SIGINT; the outputs recorded so far were written",
        robot: NONE,
    },
    ExitCode {
        code: 143,
        coordinator: "interrupted by SIGTERM; the outputs recorded so far were written",
        robot: NONE,
    },
];

/// Whether [`TABLE`] gives `code` a meaning for `binary`; the named
/// constants are checked with it at compile time.
pub const fn documented(binary: Binary, code: i32) -> bool {
    let mut i = 0;
    while i < TABLE.len() {
        if TABLE[i].code == code {
            return TABLE[i].meaning(binary).is_some();
        }
        i += 1;
    }
    false
}

/// Defines a binary's named codes, the list `ALL` of them, and a
/// compile-time check that each has a meaning for that binary in `TABLE`.
macro_rules! named_codes {
    ($binary:expr; $($(#[$doc:meta])+ $name:ident = $code:literal;)+) => {
        $($(#[$doc])+ pub const $name: i32 = $code;)+

        /// Every named code of this binary, with its name.
        pub const ALL: &[(&str, i32)] = &[$((stringify!($name), $name)),+];

        const _: () = {
            $(assert!(
                super::documented($binary, $name),
                concat!(stringify!($name), " has no meaning for this binary in exit::TABLE")
            );)+
        };
    };
}

/// The exit codes of `coordinator`.
pub mod coordinator {
    named_codes! { super::Binary::Coordinator;
        /// The run or command succeeded.
        OK = 0;
        /// An unexpected internal failure.
        INTERNAL = 1;
        /// Invalid input: a bad command-line value, a malformed, invalid or
        /// unreadable scenario, more robots than the descriptor limit
        /// allows, outputs estimated above `--max-output-gb`, or a `--live`
        /// address that is malformed or cannot be listened on. The
        /// message on stderr names the field.
        INVALID_INPUT = 2;
        /// The output directory cannot be created or written, is not empty
        /// (without `--force`), or holds files no run writes.
        OUTPUT = 3;
        /// Not every robot joined within the join timeout, or no live
        /// viewer subscribed within `--live-wait-client`.
        JOIN_TIMEOUT = 4;
        /// Shared-memory (iceoryx2) failure, the run id is in use by a live run,
        /// a file under the run's names is another user's, or the robot
        /// zygote failed to start a robot.
        IPC = 5;
        /// The run stalled: neither the virtual agent nor the lagging robots
        /// made progress, and replanning did not help. The outputs were written.
        STALLED = 9;
        /// Every robot was lost (dead or quarantined) and none was to be
        /// restarted: the run stopped at once. The outputs were written.
        NO_MEMBERS = 10;
        /// Interrupted by SIGINT (the outputs so far were written).
        INTERRUPTED_SIGINT = 130;
        /// Interrupted by SIGTERM (the outputs so far were written).
        INTERRUPTED_SIGTERM = 143;
    }
}

/// The exit codes of `robot-agent`.
pub mod robot {
    named_codes! { super::Binary::Robot;
        /// The coordinator ended the run.
        OK = 0;
        /// Invalid input: a bad argument, an id outside the scenario, a bad `--scenario` file.
        INVALID_INPUT = 2;
        /// Protocol version, wire types or scenario hash differ from the coordinator's.
        MISMATCH = 3;
        /// No coordinator announced the run within the join timeout.
        NO_COORDINATOR = 4;
        /// iceoryx2 failure, the id is taken by a live robot, or a file under
        /// the run's names is another user's.
        IPC = 5;
        /// The coordinator was lost mid-run.
        COORDINATOR_LOST = 6;
        /// Removed from the membership.
        REMOVED = 7;
        /// Stopped by SIGINT or SIGTERM.
        TERMINATED = 8;
        /// A simulated crash (the `crash_at_tick` test fixture only).
        SIMULATED_CRASH = 101;
    }
}

/// The README's exit-code table (GitHub markdown), one line per code.
pub fn markdown() -> String {
    let mut s = String::from("| code | `coordinator` | `robot-agent` |\n|---|---|---|\n");
    for e in TABLE {
        s += &format!("| {} | {} | {} |\n", e.code, e.coordinator, e.robot);
    }
    s
}

/// The exit codes of `binary` as plain text, for clap's `after_help`
/// (no trailing newline: clap ends the help with one).
pub fn help(binary: Binary) -> String {
    let rows = TABLE
        .iter()
        .filter_map(|e| Some(format!("  {:>3}  {}", e.code, e.meaning(binary)?)));
    std::iter::once("Exit codes:".to_owned())
        .chain(rows)
        .collect::<Vec<_>>()
        .join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_ascend_and_each_is_used() {
        for w in TABLE.windows(2) {
            assert!(w[0].code < w[1].code, "{} before {}", w[0].code, w[1].code);
        }
        for e in TABLE {
            assert!(
                e.meaning(Binary::Coordinator).is_some() || e.meaning(Binary::Robot).is_some(),
                "code {} means nothing to either binary",
                e.code
            );
        }
    }

    /// The reverse of the compile-time check: a documented code has a name.
    #[test]
    fn every_documented_code_has_a_named_constant() {
        for (binary, all) in [
            (Binary::Coordinator, coordinator::ALL),
            (Binary::Robot, robot::ALL),
        ] {
            for e in TABLE.iter().filter(|e| e.meaning(binary).is_some()) {
                assert!(
                    all.iter().any(|&(_, c)| c == e.code),
                    "{binary:?}: code {} is in TABLE but has no named constant",
                    e.code
                );
            }
        }
    }

    #[test]
    fn documented_rejects_unknown_and_unused_codes() {
        assert!(documented(Binary::Robot, robot::TERMINATED));
        assert!(!documented(Binary::Coordinator, robot::TERMINATED));
        assert!(!documented(Binary::Robot, 42));
    }

    #[test]
    fn markdown_has_a_row_per_code() {
        let md = markdown();
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 2 + TABLE.len());
        assert_eq!(lines[0], "| code | `coordinator` | `robot-agent` |");
        assert_eq!(lines[3], "| 1 | internal error | - |");
    }

    #[test]
    fn help_lists_only_the_binarys_codes() {
        let h = help(Binary::Robot);
        assert!(h.contains("    8  stopped by SIGINT or SIGTERM\n"), "{h}");
        assert!(!h.contains("internal error"), "{h}");
        assert_eq!(h.lines().count(), 1 + robot::ALL.len());
        let h = help(Binary::Coordinator);
        assert!(h.contains("  143  interrupted by SIGTERM"), "{h}");
        assert_eq!(h.lines().count(), 1 + coordinator::ALL.len());
    }
}
