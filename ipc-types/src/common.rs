//! Helpers both binaries use, written once: argument parsing of times,
//! the clap-error exit code, logging set-up, process liveness, hex, the
//! open-files limit, stdio on `/dev/null` for a new robot, the transport
//! kinds and control characters escaped for a terminal.

use std::io::IsTerminal;

/// The longest time any `--...-s` argument may give (one day).
pub const MAX_SECONDS: f64 = 86_400.0;

/// Parses a positive, finite number of seconds, at most [`MAX_SECONDS`].
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is not a number of seconds"))?;
    if v.is_finite() && v > 0.0 && v <= MAX_SECONDS {
        Ok(v)
    } else {
        Err(format!("{v} must be in (0, {MAX_SECONDS}] seconds"))
    }
}

/// Parses the command line as `P`, or prints clap's message and returns
/// the exit code: [`crate::exit::coordinator::OK`] for `--help` and
/// `--version`, [`crate::exit::coordinator::INVALID_INPUT`] for a bad
/// argument (both binaries use the same two codes).
pub fn parse_args<P: clap::Parser>() -> Result<P, i32> {
    P::try_parse().map_err(|e| {
        let code = if e.use_stderr() {
            crate::exit::coordinator::INVALID_INPUT
        } else {
            crate::exit::coordinator::OK
        };
        let _ = e.print();
        code
    })
}

/// Logs to stderr, filtered by `RUST_LOG` (default `default_level`, with
/// Zenoh's own crates at `warn`: their session notices are not the run's),
/// in colour only on a terminal (and never with `NO_COLOR` set).
pub fn init_tracing(default_level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        let quiet = ["zenoh", "zenoh_transport", "zenoh_link_tcp", "zenoh_config"];
        let mut directives = default_level.to_string();
        for krate in quiet {
            directives.push_str(&format!(",{krate}=warn"));
        }
        tracing_subscriber::EnvFilter::new(directives)
    });
    let colour = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(colour)
        .try_init();
}

/// Whether process `pid` exists and is not a zombie (Linux `/proc`).
pub fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command name in parentheses.
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X"),
        Err(_) => false,
    }
}

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The `N` bytes whose [`hex`] is `text`; `None` for anything else
/// (another length, upper case, a sign).
pub fn from_hex<const N: usize>(text: &str) -> Option<[u8; N]> {
    let digit = |c: u8| match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        _ => None,
    };
    let digits = text.as_bytes();
    if digits.len() != 2 * N {
        return None;
    }
    let mut out = [0u8; N];
    for (o, pair) in out.iter_mut().zip(digits.chunks(2)) {
        *o = digit(pair[0])? << 4 | digit(pair[1])?;
    }
    Some(out)
}

/// The limits on open files of this process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FdLimit {
    /// The soft limit, the one in force.
    pub soft: u64,
    /// The hard limit, the most the soft one may be raised to.
    pub hard: u64,
}

/// Raises the soft limit on open files to the hard limit and returns the
/// limits now in force (`None` if they cannot be read). Each robot costs
/// the coordinator a few descriptors (iceoryx2's `notify()` silently skips
/// listeners it cannot reach), and the step floor's pipe variant holds a
/// pipe per child; the hard limit is the administrator's to set and is
/// left alone.
pub fn raise_fd_limit() -> Option<FdLimit> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit with valid pointers to local structs.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) != 0 {
            return None;
        }
        if r.rlim_cur < r.rlim_max {
            let want = libc::rlimit {
                rlim_cur: r.rlim_max,
                rlim_max: r.rlim_max,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &want) == 0 {
                r = want;
            }
        }
    }
    Some(FdLimit {
        soft: r.rlim_cur,
        hard: r.rlim_max,
    })
}

/// The transports both binaries speak (`--transport`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum TransportKind {
    /// iceoryx2 shared memory: every process on one host (the default).
    #[default]
    Iceoryx2,
    /// Zenoh over TCP: robots on hosts of their own.
    Zenoh,
}

/// `text` with every control character but newline and tab escaped
/// (`\u{1b}`): a file or run name can carry escape sequences, which a
/// terminal would otherwise act on.
pub fn escape_controls(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if c.is_control() && c != '\n' && c != '\t' {
            out.extend(c.escape_unicode());
        } else {
            out.push(c);
        }
    }
    out
}

/// Puts stdin and stdout on `/dev/null`, as every robot starts (its output
/// is its logs on stderr, which stay the parent's). Only system calls, no
/// allocation: safe in a child between `fork` or `clone` and `execve`.
/// `false` if `/dev/null` cannot be opened or duplicated.
pub fn stdio_to_null() -> bool {
    // SAFETY: open, dup2 and close on this process's own descriptors.
    unsafe {
        let fd = libc::open(c"/dev/null".as_ptr(), libc::O_RDWR);
        if fd < 0 {
            return false;
        }
        let ok = libc::dup2(fd, 0) == 0 && libc::dup2(fd, 1) == 1;
        if fd > 2 {
            libc::close(fd);
        }
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_are_positive_finite_and_bounded() {
        assert_eq!(positive_seconds("2.5"), Ok(2.5));
        assert_eq!(positive_seconds("86400"), Ok(86_400.0));
        for bad in ["0", "-1", "nan", "inf", "86400.5", "x"] {
            assert!(positive_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn this_process_is_alive_and_a_bogus_pid_is_not() {
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(u32::MAX));
    }

    #[test]
    fn hex_is_lower_case_pairs() {
        assert_eq!(hex(&[0, 15, 255]), "000fff");
        assert_eq!(from_hex::<3>("000fff"), Some([0, 15, 255]));
        for bad in ["000FFF", "+0ffff", "000ff", "000fffa", "0g0fff"] {
            assert_eq!(from_hex::<3>(bad), None, "{bad}");
        }
    }

    #[test]
    fn the_open_files_limit_is_raised_to_the_hard_limit() {
        let now = raise_fd_limit().expect("the limits are readable");
        let mut r = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit with a valid pointer to a local struct.
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) }, 0);
        assert_eq!((now.soft, now.hard), (r.rlim_cur, r.rlim_max));
        if now.soft < now.hard {
            // Only where the kernel refuses the raise (fs.nr_open below
            // the hard limit, a sandbox): then asking again fails too.
            let want = libc::rlimit {
                rlim_cur: r.rlim_max,
                rlim_max: r.rlim_max,
            };
            // SAFETY: setrlimit with a valid pointer to a local struct.
            assert_ne!(unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &want) }, 0);
        }
    }
}
