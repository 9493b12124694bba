//! The robot processes a run started (`coordinator run --spawn`): start,
//! start again, kill, notice exits, and reap at the end.

use crate::exit;
use crate::failure::Failure;
use crate::spawn::{c_string, RobotProcess};
use crate::zygote::{SpawnError, Zygote};
use ipc_types::RunId;
use runtime::transport::Announcement;
use std::collections::BTreeMap;
use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The robot processes a run spawned (`--spawn`), by id.
pub struct Supervisor {
    children: BTreeMap<u32, RobotProcess>,
    codes: BTreeMap<String, Option<i32>>,
    bin: PathBuf,
    run: RunId,
    /// Arguments every robot gets after its run id and id (the transport's).
    extra: Vec<String>,
    /// The environment robots start with: the coordinator's at the start,
    /// with the robots' glibc tunables.
    env: Vec<CString>,
    zygote: ZygoteState,
    /// Robot processes the zygote forked.
    forked: usize,
}

/// Whether robots are forked from a zygote.
enum ZygoteState {
    /// Not started yet: the announcement it will hand its robots. It is
    /// started at the first robot, once the run's services exist: a
    /// forked robot opens them at once, with no announcement to wait for.
    Due(Announcement),
    Running(Zygote),
    /// Every robot starts with an exec of its own.
    Off,
}

impl Supervisor {
    /// No robots yet; [`Supervisor::spawn_many`] and
    /// [`Supervisor::spawn_one`] start them, forked from a
    /// zygote that is handed `zygote_announcement` if given.
    pub fn new(
        bin: &Path,
        run: &RunId,
        extra: Vec<String>,
        zygote_announcement: Option<Announcement>,
    ) -> Supervisor {
        Supervisor {
            zygote: zygote_announcement.map_or(ZygoteState::Off, ZygoteState::Due),
            forked: 0,
            children: BTreeMap::new(),
            codes: BTreeMap::new(),
            bin: bin.to_owned(),
            run: run.clone(),
            extra,
            env: crate::spawn::robot_environment(),
        }
    }

    /// Starts (or starts again) the robot-agent of `id`.
    pub fn spawn_one(&mut self, id: u32) -> Result<(), Failure> {
        self.spawn_many(&[id])
    }

    /// Starts (or starts again) the robot-agents of `ids`; those forked
    /// from the zygote are asked for together.
    pub fn spawn_many(&mut self, ids: &[u32]) -> Result<(), Failure> {
        let (forked, lost) = self.fork_from_zygote(ids);
        // Every robot forked is this process's child: kept before anything
        // can fail, so that it is signalled and reaped like the others.
        for (&id, pid) in ids.iter().zip(&forked) {
            if let Some(pid) = *pid {
                self.forked += 1;
                self.replace(id, RobotProcess::adopt(pid));
            }
        }
        if let Some(failure) = lost {
            return Err(failure);
        }
        for (&id, pid) in ids.iter().zip(&forked) {
            if pid.is_none() {
                let child = self.exec_one(id)?;
                self.replace(id, child);
            }
        }
        Ok(())
    }

    /// Makes `child` robot `id`'s process.
    fn replace(&mut self, id: u32, child: RobotProcess) {
        if let Some(mut old) = self.children.insert(id, child) {
            // A killed incarnation not reaped yet: reap it now (it is dead
            // or dying) so that it does not stay a zombie.
            let _ = old.kill();
            let code = old.wait().ok().and_then(|s| s.code());
            tracing::debug!(robot = id, ?code, "reaped the previous incarnation");
        }
    }

    /// Robot processes the zygote forked so far (the others had an exec of
    /// their own).
    pub fn forked(&self) -> usize {
        self.forked
    }

    /// The pids of robots `ids`, forked by the zygote (started at the
    /// first call); `None` for each it did not fork. A zygote that cannot
    /// start, is gone or refuses a robot is not asked again: the robots it
    /// did not fork, and every later one, start with an exec of their own.
    /// One that was asked and then gave no valid answer may have forked
    /// the robot already: the failure returned fails the run rather than
    /// start a second process of the same id.
    fn fork_from_zygote(&mut self, ids: &[u32]) -> (Vec<Option<libc::pid_t>>, Option<Failure>) {
        self.start_zygote();
        let ZygoteState::Running(z) = &mut self.zygote else {
            return (vec![None; ids.len()], None);
        };
        let answers = z.spawn_many(ids);
        let (mut lost, mut off) = (None, false);
        let pids = (ids.iter().zip(answers))
            .map(|(&id, answer)| match answer {
                Ok(pid) => Some(pid),
                Err(e @ (SpawnError::NotAsked(_) | SpawnError::Refused(_))) => {
                    if !off && lost.is_none() {
                        tracing::warn!(robot = id, error = %e, "the robot zygote failed; every robot from now on starts with its own exec");
                    }
                    off = true;
                    None
                }
                Err(e @ SpawnError::Asked(_)) => {
                    lost.get_or_insert_with(|| Failure::new(
                        exit::IPC,
                        anyhow::anyhow!(
                            "the robot zygote failed to start robot {id}: {e} (run with --spawn-exec to start each robot with its own exec)"
                        ),
                    ));
                    None
                }
            })
            .collect();
        if off || lost.is_some() {
            self.zygote = ZygoteState::Off;
        }
        (pids, lost)
    }

    /// Starts the zygote if it is due (once per run).
    fn start_zygote(&mut self) {
        if let ZygoteState::Due(announced) = &self.zygote {
            let started = self.argv(0).and_then(|(bin, args)| {
                mark_cloexec_from(3);
                Zygote::start(&bin, &args, &self.env, announced)
            });
            self.zygote = match started {
                Ok(z) => ZygoteState::Running(z),
                Err(e) => {
                    tracing::warn!(error = %e, "no robot zygote; every robot starts with its own exec");
                    ZygoteState::Off
                }
            };
        }
    }

    /// Starts robot `id` with an exec of its own.
    fn exec_one(&mut self, id: u32) -> Result<RobotProcess, Failure> {
        // Close-on-exec too, for kernels where the child cannot drop the
        // table (see `spawn`); one system call.
        mark_cloexec_from(3);
        let child = self
            .argv(id)
            .and_then(|(bin, args)| RobotProcess::spawn(&bin, &args, &self.env));
        child.map_err(|e| {
            Failure::new(
                exit::INVALID_INPUT,
                anyhow::anyhow!(
                    "cannot start {}: {e} (give --robot-bin)",
                    self.bin.display()
                ),
            )
        })
    }

    /// The program and the arguments of robot `id`.
    fn argv(&self, id: u32) -> std::io::Result<(CString, Vec<CString>)> {
        let bin = c_string("--robot-bin", self.bin.as_os_str())?;
        let id = id.to_string();
        let fixed = ["--run-id", self.run.as_str(), "--id", &id];
        let args = fixed
            .iter()
            .copied()
            .chain(self.extra.iter().map(String::as_str));
        let args = args
            .map(|a| c_string("argument", a.as_ref()))
            .collect::<std::io::Result<_>>()?;
        Ok((bin, args))
    }

    /// Sends SIGKILL to robot `id`.
    pub fn kill(&mut self, id: u32) {
        if let Some(c) = self.children.get_mut(&id) {
            let _ = c.kill();
        }
    }

    /// `Some(exit code)` if robot `id` has exited (reaping it).
    pub fn exited(&mut self, id: u32) -> Option<Option<i32>> {
        let status = self.children.get_mut(&id)?.try_wait().ok().flatten()?;
        self.children.remove(&id);
        self.codes.insert(id.to_string(), status.code());
        Some(status.code())
    }

    /// Robots that have already exited, with their exit codes.
    pub fn any_exited(&mut self) -> Vec<(u32, Option<i32>)> {
        // Checked after every batch of a start-up: one system call, not
        // one per robot started so far.
        if !crate::spawn::any_child_exited() && !self.children.values().any(RobotProcess::reaped) {
            return Vec::new();
        }
        self.children
            .iter_mut()
            .filter_map(|(id, c)| c.try_wait().ok().flatten().map(|s| (*id, s.code())))
            .collect()
    }

    /// Waits for every child up to `timeout`, then kills the rest.
    pub fn reap(mut self, timeout: Duration) -> BTreeMap<String, Option<i32>> {
        self.zygote = ZygoteState::Off;
        let end = Instant::now() + timeout;
        let term_at = Instant::now() + timeout.min(Duration::from_secs(3));
        let mut termed = false;
        let mut codes = std::mem::take(&mut self.codes);
        while !self.children.is_empty() {
            let done: Vec<u32> = self
                .children
                .iter_mut()
                .filter_map(|(id, c)| c.try_wait().ok().flatten().map(|s| (*id, s)))
                .map(|(id, s)| {
                    codes.insert(id.to_string(), s.code());
                    id
                })
                .collect();
            for id in done {
                self.children.remove(&id);
            }
            if !termed && Instant::now() >= term_at {
                // Robots that did not see a stop snapshot (e.g. a failed
                // join): SIGTERM, which they handle (exit 8), before SIGKILL.
                termed = true;
                for c in self.children.values_mut() {
                    let _ = c.signal(libc::SIGTERM);
                }
            }
            if Instant::now() >= end {
                for (id, mut c) in std::mem::take(&mut self.children) {
                    tracing::warn!(robot = id, "robot did not exit in time; killing it");
                    let _ = c.kill();
                    let s = c.wait().ok();
                    codes.insert(id.to_string(), s.and_then(|s| s.code()));
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        codes
    }
}

/// Marks every descriptor from `first` on close-on-exec. iceoryx2 opens
/// its shared-memory files without `O_CLOEXEC`; where a spawned child
/// cannot drop the table it shares (kernels before 5.9, see `spawn`), it
/// would otherwise inherit every descriptor the coordinator holds at that
/// moment (about 3 per robot of the run). Done before every spawn, since
/// iceoryx2 opens more as robots join.
fn mark_cloexec_from(first: u32) {
    // SAFETY: close_range(2) with CLOSE_RANGE_CLOEXEC only sets a flag on
    // this process's descriptors; it closes nothing.
    let r = unsafe {
        libc::syscall(
            libc::SYS_close_range,
            first,
            u32::MAX,
            libc::CLOSE_RANGE_CLOEXEC,
        )
    };
    if r == 0 {
        return;
    }
    // Kernels before 5.11: set the flag one descriptor at a time.
    let Ok(dir) = std::fs::read_dir("/proc/self/fd") else {
        return;
    };
    let fds: Vec<i32> = dir
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
        .filter(|&fd: &i32| fd >= first as i32)
        .collect();
    for fd in fds {
        // SAFETY: F_GETFD/F_SETFD on a descriptor number; a closed one
        // (the directory's own) just fails.
        unsafe {
            let flags = libc::fcntl(fd, libc::F_GETFD);
            if flags >= 0 {
                libc::fcntl(fd, libc::F_SETFD, flags | libc::FD_CLOEXEC);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloexec(fd: i32) -> bool {
        // SAFETY: F_GETFD on a descriptor this test owns.
        unsafe { libc::fcntl(fd, libc::F_GETFD) & libc::FD_CLOEXEC != 0 }
    }

    #[test]
    fn descriptors_opened_without_cloexec_are_not_inherited() {
        let _one = crate::spawn::DESCRIPTOR_TESTS
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        // SAFETY: open(2) of /dev/null without O_CLOEXEC, closed below.
        let fd = unsafe { libc::open(c"/dev/null".as_ptr(), libc::O_RDONLY) };
        assert!(fd >= 3);
        assert!(!cloexec(fd), "the test needs an inheritable descriptor");
        mark_cloexec_from(3);
        assert!(cloexec(fd));
        assert!(!cloexec(2), "stderr must stay inherited");
        // SAFETY: closing the descriptor opened above.
        unsafe { libc::close(fd) };
    }
}
