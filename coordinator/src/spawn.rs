//! Starting a robot process without copying the coordinator's descriptor
//! table.
//!
//! The coordinator holds about 3 descriptors per robot of the run (iceoryx2
//! keeps its shared-memory files open), 12 000 at N = 4096. `posix_spawn`
//! (what `std::process::Command` uses) gives every child a copy of that
//! table, and the child's `execve` then closes each close-on-exec entry one
//! by one: O(N) kernel work per spawn, O(N^2) per start-up. Here the child
//! shares the table for the few instructions before its `execve`
//! (`CLONE_FILES`, with `CLONE_VM | CLONE_VFORK` like `posix_spawn`), and
//! its first system call replaces it with a private table holding only
//! descriptors 0 to 2 (`close_range(3, ~0, CLOSE_RANGE_UNSHARE)`): the
//! kernel copies three entries and closes nothing.

use std::ffi::{CStr, CString};
use std::io;
use std::os::unix::process::ExitStatusExt;
use std::process::ExitStatus;

/// A process started by [`RobotProcess::spawn`], a child of this one.
#[derive(Debug)]
pub struct RobotProcess {
    pid: libc::pid_t,
    /// Its exit status once reaped: the pid is no longer ours to signal.
    status: Option<ExitStatus>,
}

/// What the child reads (prepared by the parent, which is suspended until
/// the child execs or exits) and the error it leaves if it cannot exec.
struct ChildContext {
    program: *const libc::c_char,
    argv: *const *const libc::c_char,
    envp: *const *const libc::c_char,
    error: libc::c_int,
}

/// The child's stack: it runs only until its `execve`.
const CHILD_STACK: usize = 64 * 1024;

impl RobotProcess {
    /// Starts `program` with `args` (not including `argv[0]`, which is
    /// `program`) and the environment `env` (`NAME=value` entries, see
    /// [`environment`]), stdin and stdout on `/dev/null`, stderr
    /// inherited, an empty signal mask and default signal dispositions,
    /// and only descriptors 0 to 2 open.
    pub fn spawn(program: &CStr, args: &[CString], env: &[CString]) -> io::Result<RobotProcess> {
        let mut argv: Vec<*const libc::c_char> = Vec::with_capacity(args.len() + 2);
        argv.push(program.as_ptr());
        argv.extend(args.iter().map(|a| a.as_ptr()));
        argv.push(std::ptr::null());
        let mut envp: Vec<*const libc::c_char> = env.iter().map(|e| e.as_ptr()).collect();
        envp.push(std::ptr::null());
        let mut ctx = ChildContext {
            program: program.as_ptr(),
            argv: argv.as_ptr(),
            envp: envp.as_ptr(),
            error: 0,
        };
        let mut stack = vec![0u8; CHILD_STACK];
        // The stack grows down from its 16-byte aligned top.
        let top = (stack.as_mut_ptr() as usize + CHILD_STACK) & !15;
        let flags = libc::CLONE_VM | libc::CLONE_VFORK | libc::CLONE_FILES | libc::SIGCHLD;
        let pid = with_signals_blocked(|| {
            // SAFETY: the child runs `child_main` on its own stack, in this
            // address space, while this thread is suspended (CLONE_VFORK);
            // it makes only system calls and ends in execve or _exit, so
            // it touches nothing of ours but `ctx`, which outlives it.
            unsafe {
                libc::clone(
                    child_main,
                    top as *mut libc::c_void,
                    flags,
                    (&mut ctx as *mut ChildContext).cast(),
                )
            }
        });
        if pid < 0 {
            return Err(io::Error::last_os_error());
        }
        if ctx.error != 0 {
            // It exited (127) before exec: reap it, and say why.
            let mut p = RobotProcess { pid, status: None };
            let _ = p.wait();
            return Err(io::Error::from_raw_os_error(ctx.error));
        }
        Ok(RobotProcess { pid, status: None })
    }

    /// A child of this process started by someone else (the robot zygote
    /// hands its robots over, see `crate::zygote`).
    pub fn adopt(pid: libc::pid_t) -> RobotProcess {
        RobotProcess { pid, status: None }
    }

    /// Sends SIGKILL, unless the process is already reaped.
    pub fn kill(&mut self) -> io::Result<()> {
        self.signal(libc::SIGKILL)
    }

    /// Sends `sig`, unless the process is already reaped.
    pub fn signal(&mut self, sig: libc::c_int) -> io::Result<()> {
        if self.status.is_some() {
            return Ok(());
        }
        // SAFETY: kill(2) on our own child, not yet reaped, so the pid
        // cannot belong to anyone else.
        if unsafe { libc::kill(self.pid, sig) } != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }

    /// Whether it has been reaped already.
    pub fn reaped(&self) -> bool {
        self.status.is_some()
    }

    /// Its exit status if it has exited (reaping it), without blocking.
    pub fn try_wait(&mut self) -> io::Result<Option<ExitStatus>> {
        self.reap(libc::WNOHANG)
    }

    /// Waits for it to exit (reaping it).
    pub fn wait(&mut self) -> io::Result<ExitStatus> {
        loop {
            match self.reap(0) {
                Ok(Some(s)) => return Ok(s),
                Ok(None) => continue,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            }
        }
    }

    fn reap(&mut self, options: libc::c_int) -> io::Result<Option<ExitStatus>> {
        if let Some(s) = self.status {
            return Ok(Some(s));
        }
        let mut raw = 0;
        // SAFETY: waitpid(2) on our own child with a valid status pointer.
        match unsafe { libc::waitpid(self.pid, &mut raw, options) } {
            0 => Ok(None),
            r if r < 0 => Err(io::Error::last_os_error()),
            _ => {
                let s = ExitStatus::from_raw(raw);
                self.status = Some(s);
                Ok(Some(s))
            }
        }
    }
}

/// Whether any child of this process has exited and is not reaped yet
/// (without reaping it): one system call where a `try_wait` of each child
/// takes one per child.
pub fn any_child_exited() -> bool {
    exited_unreaped(libc::P_ALL, 0)
}

/// Whether a child of `idtype` and `id` (as for waitid(2)) has exited and
/// is not reaped yet; it is left to be reaped.
fn exited_unreaped(idtype: libc::idtype_t, id: libc::id_t) -> bool {
    // SAFETY: a zeroed siginfo_t is valid; waitid fills it.
    let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
    let options = libc::WEXITED | libc::WNOHANG | libc::WNOWAIT;
    // SAFETY: waitid(2) with a valid siginfo_t; WNOWAIT leaves the child
    // to be reaped by its owner.
    let r = unsafe { libc::waitid(idtype, id, &mut info, options) };
    // SAFETY: si_pid is set by waitid (0 when no child has changed state).
    r == 0 && unsafe { info.si_pid() } != 0
}

/// Runs `f` with every signal blocked in this thread: until the child has
/// reset its dispositions, a handler of ours must not run in it.
fn with_signals_blocked<T>(f: impl FnOnce() -> T) -> T {
    // SAFETY: sigset_t values filled by sigfillset, passed to
    // pthread_sigmask of this thread, and restored after `f`.
    unsafe {
        let mut all: libc::sigset_t = std::mem::zeroed();
        let mut old: libc::sigset_t = std::mem::zeroed();
        libc::sigfillset(&mut all);
        libc::pthread_sigmask(libc::SIG_SETMASK, &all, &mut old);
        let r = f();
        libc::pthread_sigmask(libc::SIG_SETMASK, &old, std::ptr::null_mut());
        r
    }
}

/// The child, from `clone` to `execve`. It shares the parent's memory, so
/// it allocates nothing, unwinds nothing and only makes system calls.
extern "C" fn child_main(arg: *mut libc::c_void) -> libc::c_int {
    // SAFETY: `arg` is the parent's ChildContext, alive while the parent
    // is suspended, which is until this child execs or exits.
    let ctx = unsafe { &mut *arg.cast::<ChildContext>() };
    // SAFETY: each call is a plain system call on this child's own state
    // (its descriptor table once unshared, its signal dispositions and
    // mask) with arguments prepared by the parent.
    unsafe {
        if private_descriptors().is_err() || !ipc_types::common::stdio_to_null() {
            return child_failed(ctx);
        }
        default_signals();
        let mut empty: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut empty);
        libc::sigprocmask(libc::SIG_SETMASK, &empty, std::ptr::null_mut());
        libc::execve(ctx.program, ctx.argv, ctx.envp);
        child_failed(ctx)
    }
}

/// Replaces the shared descriptor table with a private one holding only
/// 0 to 2. Kernels before 5.9 lack `CLOSE_RANGE_UNSHARE`: there the whole
/// table is copied, and `execve` closes what the supervisor marked
/// close-on-exec.
///
/// # Safety
/// Only for the child between `clone` and `execve`.
unsafe fn private_descriptors() -> Result<(), ()> {
    // SAFETY: system calls on the calling process's own state; only
    // `child_main` calls this, where that state is the child's.
    unsafe {
        let r = libc::syscall(
            libc::SYS_close_range,
            3u32,
            u32::MAX,
            libc::CLOSE_RANGE_UNSHARE,
        );
        if r == 0 || libc::unshare(libc::CLONE_FILES) == 0 {
            Ok(())
        } else {
            Err(())
        }
    }
}

/// Every signal the parent handles back to its default action, as after an
/// `execve`, but before the mask is lifted.
///
/// # Safety
/// Only for the child between `clone` and `execve`.
unsafe fn default_signals() {
    // SAFETY: system calls on the calling process's own state; only
    // `child_main` calls this, where that state is the child's.
    unsafe {
        for sig in 1..=libc::SIGRTMAX() {
            let mut cur: libc::sigaction = std::mem::zeroed();
            if libc::sigaction(sig, std::ptr::null(), &mut cur) != 0 {
                continue;
            }
            // A Rust program ignores SIGPIPE; its children get the default,
            // as std::process::Command gives them.
            let handled = cur.sa_sigaction != libc::SIG_DFL && cur.sa_sigaction != libc::SIG_IGN;
            if handled || sig == libc::SIGPIPE {
                let mut dfl: libc::sigaction = std::mem::zeroed();
                dfl.sa_sigaction = libc::SIG_DFL;
                libc::sigaction(sig, &dfl, std::ptr::null_mut());
            }
        }
    }
}

/// Leaves errno for the parent and exits without running anything of the
/// parent's (no atexit handlers, no buffers flushed).
///
/// # Safety
/// Only for the child between `clone` and `execve`.
unsafe fn child_failed(ctx: &mut ChildContext) -> libc::c_int {
    // SAFETY: system calls on the calling process's own state; only
    // `child_main` calls this, where that state is the child's.
    unsafe {
        ctx.error = *libc::__errno_location();
        if ctx.error == 0 {
            ctx.error = libc::ENOEXEC;
        }
        libc::_exit(127)
    }
}

/// This process's environment as `NAME=value` entries for
/// [`RobotProcess::spawn`]: a copy, read under the standard library's
/// environment lock (the live `environ` array may be reallocated by a
/// `setenv` in another thread while a child still reads it).
pub fn environment() -> Vec<CString> {
    use std::os::unix::ffi::OsStrExt;
    std::env::vars_os()
        .filter_map(|(k, v)| {
            let mut e = k.as_bytes().to_vec();
            e.push(b'=');
            e.extend_from_slice(v.as_bytes());
            CString::new(e).ok()
        })
        .collect()
}

/// The environment a spawned robot starts with: this process's
/// ([`environment`]) with the robots' glibc tunables merged into
/// `GLIBC_TUNABLES` ([`ipc_types::tunables`]).
pub fn robot_environment() -> Vec<CString> {
    robot_environment_from(environment())
}

/// `env` with the robots' glibc tunables merged into `GLIBC_TUNABLES`.
/// glibc reads the last copy of the variable, so the merge starts from the
/// last and leaves only the merged one. A value that is not UTF-8 is left
/// as it is (tunable names are ASCII; rewriting it could change it).
fn robot_environment_from(mut env: Vec<CString>) -> Vec<CString> {
    use ipc_types::tunables::{robot_tunables, TUNABLES_VAR};
    let prefix = format!("{TUNABLES_VAR}=");
    let is_var = |e: &CString| e.as_bytes().starts_with(prefix.as_bytes());
    let value = match env.iter().rev().find(|e| is_var(e)) {
        None => None,
        Some(e) => match std::str::from_utf8(&e.as_bytes()[prefix.len()..]) {
            Ok(v) => Some(v.to_owned()),
            Err(_) => return env,
        },
    };
    env.retain(|e| !is_var(e));
    let merged = format!("{prefix}{}", robot_tunables(value.as_deref()));
    // No NUL can be in it: the old value came from a C string.
    env.extend(CString::new(merged).ok());
    env
}

/// `s` as a C string, or an error naming it as `what`.
pub fn c_string(what: &str, s: &std::ffi::OsStr) -> io::Result<CString> {
    use std::os::unix::ffi::OsStrExt;
    CString::new(s.as_bytes()).map_err(|_| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{what} {} contains a NUL byte", s.to_string_lossy()),
        )
    })
}

/// Serialises the tests that depend on the close-on-exec flags of this
/// process's descriptors (`cargo test` runs them as threads).
#[cfg(test)]
pub(crate) static DESCRIPTOR_TESTS: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(script: &str) -> io::Result<RobotProcess> {
        let args = [c"-c".into(), CString::new(script).unwrap()];
        RobotProcess::spawn(c"/bin/sh", &args, &environment())
    }

    fn identity(fd: i32) -> (u64, u64) {
        // SAFETY: fstat on a descriptor number into a zeroed stat.
        unsafe {
            let mut st: libc::stat = std::mem::zeroed();
            assert_eq!(libc::fstat(fd, &mut st), 0);
            (st.st_dev, st.st_ino)
        }
    }

    /// A child that has exited is seen without being reaped: its owner
    /// still gets its exit code. A live one is not seen.
    #[test]
    fn an_exited_child_is_seen_and_left_to_be_reaped() {
        let mut p = sh("exec sleep 30").unwrap();
        let pid = p.pid as libc::id_t;
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert!(!exited_unreaped(libc::P_PID, pid), "a live child was seen");
        p.signal(libc::SIGTERM).unwrap();
        let end = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while !exited_unreaped(libc::P_PID, pid) {
            assert!(std::time::Instant::now() < end, "the exit was not seen");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(any_child_exited());
        let status = p.wait().unwrap();
        assert_eq!(status.signal(), Some(libc::SIGTERM));
        assert!(p.reaped());
        assert!(
            !exited_unreaped(libc::P_PID, pid),
            "a reaped child was seen"
        );
    }

    #[test]
    fn the_exit_code_comes_back() {
        let mut p = sh("exit 7").unwrap();
        assert_eq!(p.wait().unwrap().code(), Some(7));
        // Reaped: a second wait answers from memory, a kill does nothing.
        assert_eq!(p.try_wait().unwrap().and_then(|s| s.code()), Some(7));
        p.kill().unwrap();
    }

    #[test]
    fn no_descriptor_of_the_parent_reaches_the_child_and_the_parent_keeps_it() {
        // Not while another test marks every descriptor close-on-exec.
        let _one = DESCRIPTOR_TESTS.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: open(2) without O_CLOEXEC, closed below.
        let fd = unsafe { libc::open(c"/dev/null".as_ptr(), libc::O_RDONLY) };
        assert!(fd > 2);
        let mut p = sh(&format!("test ! -e /proc/self/fd/{fd}")).unwrap();
        let code = p.wait().unwrap().code();
        // SAFETY: F_GETFD and close(2) on the descriptor opened above.
        let (kept, inheritable) = unsafe {
            let flags = libc::fcntl(fd, libc::F_GETFD);
            libc::close(fd);
            (flags >= 0, flags & libc::FD_CLOEXEC == 0)
        };
        assert!(kept, "the spawn closed the parent's descriptor {fd}");
        assert!(inheritable, "the test needs an inheritable descriptor");
        assert_eq!(code, Some(0), "descriptor {fd} was inherited");
    }

    #[test]
    fn the_child_starts_with_no_signal_blocked_and_sigpipe_at_its_default() {
        // The test binary ignores SIGPIPE (Rust's runtime) and the spawn
        // blocks every signal around the clone.
        let script = "b=$(awk '/^SigBlk/{print $2}' /proc/$$/status); \
                      i=$(awk '/^SigIgn/{print $2}' /proc/$$/status); \
                      [ $((0x$b)) -eq 0 ] && [ $((0x$i & 0x1000)) -eq 0 ]";
        assert_eq!(sh(script).unwrap().wait().unwrap().code(), Some(0));
    }

    #[test]
    fn the_parents_stdio_is_left_alone() {
        let before = (identity(0), identity(1));
        let mut p = sh("exit 0").unwrap();
        p.wait().unwrap();
        assert_eq!((identity(0), identity(1)), before);
    }

    #[test]
    fn the_childs_stdin_and_stdout_are_dev_null() {
        use std::os::unix::fs::MetadataExt;
        let null = std::fs::metadata("/dev/null").unwrap();
        let script = format!(
            "[ \"$(stat -L -c %d:%i /proc/$$/fd/0)\" = {d}:{i} ] && [ \"$(stat -L -c %d:%i /proc/$$/fd/1)\" = {d}:{i} ]",
            d = null.dev(),
            i = null.ino()
        );
        assert_eq!(sh(&script).unwrap().wait().unwrap().code(), Some(0));
    }

    #[test]
    fn a_robot_starts_with_rseq_off_in_glibc() {
        // glibc's own loader prints the tunables it parsed from the
        // environment the child got.
        let loader = "/lib64/ld-linux-x86-64.so.2";
        assert!(std::path::Path::new(loader).exists(), "{loader} missing");
        let script = format!("{loader} --list-tunables | grep -q 'glibc.pthread.rseq: 0 '");
        let args = [c"-c".into(), CString::new(script).unwrap()];
        let base: Vec<CString> = environment()
            .into_iter()
            .filter(|e| !e.as_bytes().starts_with(b"GLIBC_TUNABLES="))
            .collect();
        let run = |env: &[CString]| {
            let mut child = RobotProcess::spawn(c"/bin/sh", &args, env).unwrap();
            child.wait().unwrap().code()
        };
        assert_eq!(run(&robot_environment_from(base.clone())), Some(0));
        // The check can fail: without the tunable, rseq is on.
        assert_eq!(run(&base), Some(1));
    }

    #[test]
    fn the_last_copy_of_glibc_tunables_is_merged_and_the_only_one_left() {
        let env = vec![
            CString::new("GLIBC_TUNABLES=glibc.pthread.rseq=1").unwrap(),
            CString::new("A=1").unwrap(),
            CString::new("GLIBC_TUNABLES=glibc.malloc.check=3").unwrap(),
        ];
        let out = robot_environment_from(env);
        let tunables: Vec<_> = out
            .iter()
            .filter(|e| e.as_bytes().starts_with(b"GLIBC_TUNABLES="))
            .collect();
        assert_eq!(
            tunables,
            [&CString::new("GLIBC_TUNABLES=glibc.malloc.check=3:glibc.pthread.rseq=0").unwrap()]
        );
        assert!(out.contains(&CString::new("A=1").unwrap()));
    }

    #[test]
    fn a_missing_program_is_an_error() {
        let e = RobotProcess::spawn(c"/nonexistent/robot-agent", &[], &[]).unwrap_err();
        assert_eq!(e.raw_os_error(), Some(libc::ENOENT));
    }

    #[test]
    fn a_killed_child_has_no_exit_code() {
        let mut p = sh("exec sleep 30").unwrap();
        p.kill().unwrap();
        let s = p.wait().unwrap();
        assert_eq!((s.code(), s.signal()), (None, Some(libc::SIGKILL)));
    }
}
