//! The robot zygote's client: `robot-agent --zygote`, started once per run
//! by the supervisor and asked for every robot's process (the lines are
//! [`ipc_types::zygote`]'s). Its robots are handed to this process, which
//! becomes a child subreaper for them, and are then waited for and
//! signalled like robots it started itself.

use ipc_types::zygote::{self as wire, Line};
use std::ffi::{CString, OsStr};
use std::io::{self, BufRead, BufReader, Write};
use std::os::fd::AsRawFd;
use std::os::unix::ffi::OsStrExt;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

/// How long the zygote may take to compile the scenario.
const READY_WITHIN: Duration = Duration::from_secs(60);
/// How long one robot's fork may take.
const START_WITHIN: Duration = Duration::from_secs(10);

/// A running zygote.
#[derive(Debug)]
pub struct Zygote {
    child: Child,
    input: ChildStdin,
    output: BufReader<ChildStdout>,
}

impl Zygote {
    /// Starts `program` with `args` and `--zygote`, in the environment
    /// `env` (`NAME=value`), and hands it the scenario's canonical JSON;
    /// returns once it has compiled it.
    pub fn start(
        program: &CString,
        args: &[CString],
        env: &[CString],
        scenario_json: &str,
    ) -> io::Result<Zygote> {
        become_subreaper()?;
        let os = |c: &CString| OsStr::from_bytes(c.as_bytes()).to_owned();
        let mut cmd = Command::new(os(program));
        cmd.args(args.iter().map(os))
            .arg("--zygote")
            .env_clear()
            .stdin(Stdio::piped())
            .stdout(Stdio::piped());
        for e in env {
            let bytes = e.as_bytes();
            if let Some(eq) = bytes.iter().position(|&b| b == b'=') {
                cmd.env(
                    OsStr::from_bytes(&bytes[..eq]),
                    OsStr::from_bytes(&bytes[eq + 1..]),
                );
            }
        }
        let mut child = cmd.spawn()?;
        let (Some(input), Some(output)) = (child.stdin.take(), child.stdout.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(io::Error::other("the zygote's pipes were not set up"));
        };
        let mut z = Zygote {
            child,
            input,
            output: BufReader::new(output),
        };
        z.input
            .write_all(wire::scenario_line(scenario_json.len()).as_bytes())?;
        z.input.write_all(scenario_json.as_bytes())?;
        z.input.flush()?;
        match z.read_line(READY_WITHIN)? {
            Line::Ready(_) => Ok(z),
            Line::Error(e) => Err(io::Error::other(e)),
            other => Err(io::Error::other(format!("expected `ready`, got {other:?}"))),
        }
    }

    /// Forks robot `id`'s process; its pid, a child of this process now.
    pub fn spawn(&mut self, id: u32) -> io::Result<libc::pid_t> {
        self.input.write_all(wire::start_line(id).as_bytes())?;
        self.input.flush()?;
        match self.read_line(START_WITHIN)? {
            Line::Started(i, pid) if i == id => libc::pid_t::try_from(pid)
                .map_err(|_| io::Error::other(format!("pid {pid} out of range"))),
            Line::Error(e) => Err(io::Error::other(e)),
            other => Err(io::Error::other(format!(
                "expected `started {id}`, got {other:?}"
            ))),
        }
    }

    /// The next line, waiting at most `within`.
    fn read_line(&mut self, within: Duration) -> io::Result<Line> {
        if self.output.buffer().is_empty() {
            wait_readable(self.output.get_ref().as_raw_fd(), within)?;
        }
        let mut line = String::new();
        if self.output.read_line(&mut line)? == 0 {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the zygote exited (see its message above)",
            ));
        }
        wire::parse(line.trim_end()).map_err(io::Error::other)
    }
}

impl Drop for Zygote {
    /// Its robots live on: they are this process's children.
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Makes this process the parent of any orphaned descendant, as the
/// zygote's robots are once their middle process exits.
fn become_subreaper() -> io::Result<()> {
    // SAFETY: prctl with integer arguments.
    if unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// Waits until `fd` is readable, at most `within`.
fn wait_readable(fd: libc::c_int, within: Duration) -> io::Result<()> {
    let end = Instant::now() + within;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        let mut p = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = left.as_millis().min(i32::MAX as u128) as libc::c_int;
        // SAFETY: poll on one valid pollfd.
        match unsafe { libc::poll(&mut p, 1, ms) } {
            n if n > 0 => return Ok(()),
            0 => {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    format!("the zygote did not answer within {} s", within.as_secs()),
                ))
            }
            _ => {
                let e = io::Error::last_os_error();
                if e.kind() != io::ErrorKind::Interrupted {
                    return Err(e);
                }
            }
        }
    }
}
