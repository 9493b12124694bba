//! The robot zygote's client: `robot-agent --zygote`, started once per run
//! by the supervisor and asked for every robot's process (the lines are
//! [`ipc_types::zygote`]'s). Its robots are handed to this process, which
//! becomes a child subreaper for them, and are then waited for and
//! signalled like robots it started itself.

use ipc_types::zygote::{self as wire, Line};
use runtime::transport::Announcement;
use std::ffi::{CString, OsStr};
use std::io::{self, BufRead, BufReader};
use std::os::fd::AsRawFd;
use std::os::unix::ffi::OsStrExt;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

/// How long the zygote may take to read and compile the scenario.
const READY_WITHIN: Duration = Duration::from_secs(30);
/// How long the zygote may take for each answer (the first of a batch
/// comes once all of the batch's robots are forked).
const START_WITHIN: Duration = Duration::from_secs(10);
/// The longest answer line read (a robot's is under 30 bytes).
const LONGEST_LINE: usize = 64 * 1024;

/// Why the zygote did not start a robot.
#[derive(Debug, thiserror::Error)]
pub enum SpawnError {
    /// The request did not reach it (it is gone): no robot was forked.
    #[error("the zygote is gone: {0}")]
    NotAsked(io::Error),
    /// It answered that it could not fork: no robot was forked.
    #[error("{0}")]
    Refused(String),
    /// It was asked, and then gave no valid answer: the robot may exist.
    #[error("{0}")]
    Asked(io::Error),
}

/// A running zygote.
#[derive(Debug)]
pub struct Zygote {
    child: Child,
    input: ChildStdin,
    output: BufReader<ChildStdout>,
}

impl Zygote {
    /// Starts `program` with `args` and `--zygote`, in the environment
    /// `env` (`NAME=value`), and hands it the run's announcement; returns
    /// once it has compiled the scenario.
    pub fn start(
        program: &CString,
        args: &[CString],
        env: &[CString],
        announced: &Announcement,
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
        let text = [
            wire::announce_line(&announced.header()).as_bytes(),
            announced.scenario.as_bytes(),
        ]
        .concat();
        // Non-blocking once, so that every write can keep its deadline.
        set_nonblocking(z.input.as_raw_fd())?;
        write_within(z.input.as_raw_fd(), &text, READY_WITHIN)?;
        match z.read_line(READY_WITHIN)? {
            Line::Ready(_) => Ok(z),
            Line::Error(e) => Err(io::Error::other(e)),
            other => Err(io::Error::other(format!("expected `ready`, got {other:?}"))),
        }
    }

    /// Forks the processes of robots `ids`, asked for together (in chunks
    /// of at most [`wire::MAX_ASKED`]); each one's pid (a child of this
    /// process now) or why not, in order. After an answer that is missing
    /// or not valid, the zygote's state is not known: the rest of its
    /// chunk is [`SpawnError::Asked`], and later chunks are not asked
    /// ([`SpawnError::NotAsked`]).
    pub fn spawn_many(&mut self, ids: &[u32]) -> Vec<Result<libc::pid_t, SpawnError>> {
        let mut out = Vec::with_capacity(ids.len());
        for chunk in ids.chunks(wire::MAX_ASKED) {
            if out.iter().any(|r| matches!(r, Err(SpawnError::Asked(_)))) {
                let why = || io::Error::other("not asked after a lost answer");
                out.extend(chunk.iter().map(|_| Err(SpawnError::NotAsked(why()))));
            } else {
                out.extend(self.ask(chunk));
            }
        }
        out
    }

    /// [`Zygote::spawn_many`] for at most [`wire::MAX_ASKED`] robots.
    fn ask(&mut self, ids: &[u32]) -> Vec<Result<libc::pid_t, SpawnError>> {
        debug_assert!(ids.len() <= wire::MAX_ASKED);
        let asked: String = ids.iter().map(|&id| wire::start_line(id)).collect();
        // One write of at most `PIPE_BUF` bytes is atomic: every line
        // reached the zygote, or none.
        if let Err(e) = write_within(self.input.as_raw_fd(), asked.as_bytes(), START_WITHIN) {
            return ids
                .iter()
                .map(|_| {
                    Err(SpawnError::NotAsked(io::Error::new(
                        e.kind(),
                        e.to_string(),
                    )))
                })
                .collect();
        }
        let mut lost: Option<String> = None;
        let mut out = Vec::with_capacity(ids.len());
        for &id in ids {
            let answer = match &lost {
                Some(why) => Err(SpawnError::Asked(io::Error::other(why.clone()))),
                None => self.answer(id),
            };
            if let Err(SpawnError::Asked(e)) = &answer {
                lost.get_or_insert_with(|| format!("no answer after robot {id}'s: {e}"));
            }
            out.push(answer);
        }
        out
    }

    /// The zygote's answer for robot `id`.
    fn answer(&mut self, id: u32) -> Result<libc::pid_t, SpawnError> {
        let answer = self.read_line(START_WITHIN).map_err(SpawnError::Asked)?;
        match answer {
            Line::Started(i, pid) if i == id => match libc::pid_t::try_from(pid) {
                // 0 or 1 would make a kill reach the process group or init.
                Ok(p) if p > 1 => Ok(p),
                _ => Err(SpawnError::Asked(io::Error::other(format!(
                    "pid {pid} is not a robot's"
                )))),
            },
            Line::Error(e) => Err(SpawnError::Refused(e)),
            other => Err(SpawnError::Asked(io::Error::other(format!(
                "expected `started {id}`, got {other:?}"
            )))),
        }
    }

    /// The next line, waiting at most `within` for all of it (a line may
    /// come in parts: a batch's answers are not one atomic write).
    fn read_line(&mut self, within: Duration) -> io::Result<Line> {
        let end = Instant::now() + within;
        let mut line = Vec::new();
        loop {
            if self.output.buffer().is_empty() {
                let left = end.saturating_duration_since(Instant::now());
                wait_for(self.output.get_ref().as_raw_fd(), libc::POLLIN, left)?;
            }
            // Readable, or holding bytes: this does not block.
            let buf = self.output.fill_buf()?;
            if buf.is_empty() {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "the zygote exited (see its message above)",
                ));
            }
            let (part, done) = match buf.iter().position(|&b| b == b'\n') {
                Some(i) => (&buf[..i], true),
                None => (buf, false),
            };
            line.extend_from_slice(part);
            let used = part.len() + usize::from(done);
            self.output.consume(used);
            if done {
                break;
            }
            if line.len() > LONGEST_LINE {
                return Err(io::Error::other("the zygote's answer line is too long"));
            }
        }
        wire::parse(String::from_utf8_lossy(&line).trim_end()).map_err(io::Error::other)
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

/// Makes writes to the pipe `fd` non-blocking.
fn set_nonblocking(fd: libc::c_int) -> io::Result<()> {
    // SAFETY: fcntl on a descriptor we own.
    let ok = unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        flags >= 0 && libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) == 0
    };
    if ok {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Writes all of `bytes` to the non-blocking pipe `fd` within `within` (a
/// zygote that does not read must not hold the coordinator).
fn write_within(fd: libc::c_int, bytes: &[u8], within: Duration) -> io::Result<()> {
    let end = Instant::now() + within;
    let mut rest = bytes;
    while !rest.is_empty() {
        wait_for(
            fd,
            libc::POLLOUT,
            end.saturating_duration_since(Instant::now()),
        )?;
        // SAFETY: a write from a live slice to a descriptor we own.
        let n = unsafe { libc::write(fd, rest.as_ptr().cast(), rest.len()) };
        if n < 0 {
            let e = io::Error::last_os_error();
            if !matches!(
                e.kind(),
                io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
            ) {
                return Err(e);
            }
            continue;
        }
        rest = &rest[n as usize..];
    }
    Ok(())
}

/// Waits until `fd` has `events` (or an error or hang-up), at most
/// `within`.
fn wait_for(fd: libc::c_int, events: libc::c_short, within: Duration) -> io::Result<()> {
    let end = Instant::now() + within;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        let mut p = libc::pollfd {
            fd,
            events,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A zygote played by `sh -c`: it takes the announcement, answers
    /// `ready`, then runs `serve` on the requests.
    fn fake(serve: &str) -> Zygote {
        let script = format!(
            "read -r _ _ _ _ _ _ len; head -c \"$len\" >/dev/null; echo \"ready {} $$\"; {serve}",
            wire::ZYGOTE_PROTOCOL
        );
        let announced = Announcement {
            scenario: "{}".into(),
            scenario_hash: [0; 32],
            coordinator_pid: 1,
            wake: 0,
        };
        let args = [c"-c".into(), CString::new(script).expect("script")];
        let env = [c"PATH=/usr/bin:/bin".into()];
        Zygote::start(&c"/bin/sh".into(), &args, &env, &announced).expect("fake zygote")
    }

    /// Every request of a batch is written before any answer is awaited:
    /// this zygote answers only once it has read all three.
    #[test]
    fn a_batch_is_asked_for_at_once_and_answered_in_order() {
        let mut z = fake(
            "read -r _ a; read -r _ b; read -r _ c; \
             echo \"started $a 4001\"; echo \"error no room for $b\"; echo \"started $c 4003\"; \
             read -r _",
        );
        let got = z.spawn_many(&[1, 2, 3]);
        assert!(matches!(got[0], Ok(4001)), "{got:?}");
        assert!(
            matches!(&got[1], Err(SpawnError::Refused(e)) if e == "no room for 2"),
            "{got:?}"
        );
        assert!(matches!(got[2], Ok(4003)), "{got:?}");
    }

    /// After a lost answer no later robot's is trusted, and none is asked
    /// for again: this zygote answers one, then garbage, then reads on.
    #[test]
    fn after_a_lost_answer_the_rest_are_unknown() {
        let mut z = fake("read -r _ a; echo \"started $a 4001\"; echo garbage; cat >/dev/null");
        let ids: Vec<u32> = (0..wire::MAX_ASKED as u32 + 2).collect();
        let got = z.spawn_many(&ids);
        assert!(matches!(got[0], Ok(4001)), "{:?}", &got[..3]);
        let asked = &got[1..wire::MAX_ASKED];
        assert!(
            asked.iter().all(|r| matches!(r, Err(SpawnError::Asked(_)))),
            "{asked:?}"
        );
        // The second chunk is not written, though the zygote still reads.
        let rest = &got[wire::MAX_ASKED..];
        let unasked = |r: &Result<_, SpawnError>| matches!(r, Err(SpawnError::NotAsked(e)) if e.to_string().contains("after a lost answer"));
        assert!(rest.iter().all(unasked), "{rest:?}");
    }

    /// An answer that comes in parts is read whole.
    #[test]
    fn an_answer_in_parts_is_read_whole() {
        let mut z =
            fake("read -r _ a; printf 'star'; sleep 0.2; echo \"ted $a 4001\"; cat >/dev/null");
        let got = z.spawn_many(&[7]);
        assert!(matches!(got[0], Ok(4001)), "{got:?}");
    }
}
