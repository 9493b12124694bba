//! The glibc tunables every robot process starts with, wherever it is
//! started: by the coordinator's `--spawn`, by the launch scripts, or as a
//! child of the step floor (`wakeup-floor`), which must run its children
//! as the robots run to stay their floor.
//!
//! **`glibc.pthread.rseq=0`.** glibc registers a restartable-sequences
//! area for each thread, and the kernel then updates it on every return to
//! user space after the thread was switched in (`rseq_handle_notify_resume`
//! reading and writing the thread's TLS). A robot is switched in once per
//! tick, and with hundreds of robots per core its TLS page and its
//! page-table entries are cold by then: the update cost about 1 us of
//! kernel time per robot and tick (`perf`, `docs/performance.md`). Nothing
//! in these processes uses rseq; glibc then answers `sched_getcpu` from the
//! vDSO instead.

/// The tunables a robot process runs with, as `name=value` entries.
pub const ROBOT_TUNABLES: &[(&str, &str)] = &[("glibc.pthread.rseq", "0")];

/// The environment variable glibc reads its tunables from.
pub const TUNABLES_VAR: &str = "GLIBC_TUNABLES";

/// The `GLIBC_TUNABLES` value for a robot process: `current` (the
/// variable's value in the starting process, if set), unchanged, with
/// `:name=value` appended for each of [`ROBOT_TUNABLES`] that it does not
/// set. A tunable the user set keeps the user's value; an entry without
/// `=` sets nothing (glibc ignores it). `scripts/lib/launch.sh` applies the
/// same rule, and a test holds the two to the same answers.
pub fn robot_tunables(current: Option<&str>) -> String {
    let mut out = current.unwrap_or("").to_owned();
    for (name, value) in ROBOT_TUNABLES {
        let set = out
            .split(':')
            .any(|e| e.split_once('=').is_some_and(|(n, _)| n == *name));
        if !set {
            if !out.is_empty() {
                out.push(':');
            }
            out.push_str(&format!("{name}={value}"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unset_gives_the_robot_tunables() {
        assert_eq!(robot_tunables(None), "glibc.pthread.rseq=0");
        assert_eq!(robot_tunables(Some("")), "glibc.pthread.rseq=0");
    }

    #[test]
    fn other_tunables_are_kept_and_the_users_value_wins() {
        assert_eq!(
            robot_tunables(Some("glibc.malloc.check=3")),
            "glibc.malloc.check=3:glibc.pthread.rseq=0"
        );
        assert_eq!(
            robot_tunables(Some("glibc.pthread.rseq=1:glibc.malloc.check=3")),
            "glibc.pthread.rseq=1:glibc.malloc.check=3"
        );
        // Applying it twice changes nothing.
        let once = robot_tunables(Some("glibc.malloc.check=3"));
        assert_eq!(robot_tunables(Some(&once)), once);
    }

    #[test]
    fn a_name_without_a_value_sets_nothing() {
        assert_eq!(
            robot_tunables(Some("glibc.pthread.rseq")),
            "glibc.pthread.rseq:glibc.pthread.rseq=0"
        );
        assert_eq!(robot_tunables(Some("a=1:")), "a=1::glibc.pthread.rseq=0");
    }
}
