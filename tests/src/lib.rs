//! Harness for end-to-end tests that start real processes: locating the
//! release binaries, unique run ids, temporary directories, commands with a
//! watchdog (no test can hang), and checks that a run left nothing behind.

use ipc_types::{list_run_leftovers, RunId};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .expect("workspace root")
}

/// Where `coordinator` and `robot-agent` are: `$FPF_BIN_DIR`, else the
/// profile directory this test binary was built into.
pub fn bin_dir() -> PathBuf {
    if let Ok(d) = std::env::var("FPF_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().expect("current exe");
    let dir = exe
        .parent()
        .and_then(|p| p.parent())
        .expect("target/<profile>")
        .to_path_buf();
    for b in ["coordinator", "robot-agent"] {
        assert!(dir.join(b).is_file(), "{} missing: build the binaries first (`cargo build --release --bins`, as scripts/test.sh does)", dir.join(b).display());
    }
    dir
}

/// A path to one of the binaries.
pub fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

/// `coordinator run SCENARIO --out OUT --run-id RUN`: the command every
/// multi-process test starts from (it adds `--spawn`, faults, a transport).
pub fn coordinator_run(scenario: &Path, out: &Path, run: &str) -> Command {
    let mut c = Command::new(bin("coordinator"));
    c.arg("run")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(["--run-id", run]);
    c
}

/// A scenario shipped in `scenarios/`.
pub fn scenario(name: &str) -> PathBuf {
    root().join("scenarios").join(name)
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A run id unique to this test process and call (at most 16 characters).
pub fn run_id(tag: &str) -> RunId {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let tag: String = tag
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(4)
        .collect();
    RunId::parse(&format!("e{tag}{:x}{n:x}", std::process::id() & 0xffffff)).expect("valid run id")
}

/// A fresh temporary directory, removed when dropped. A test that panics
/// keeps its directory and prints where it is, so a failure can be read.
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl TempDir {
    /// The directory's path.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TempDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept for a look: {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A file inside a [`TempDir`] of its own, removed with it.
#[derive(Debug)]
pub struct TempFile {
    path: PathBuf,
    _dir: TempDir,
}

impl TempFile {
    /// A path `name` inside a fresh temporary directory (the file is not created).
    pub fn new(tag: &str, name: &str) -> Self {
        let dir = temp_dir(tag);
        TempFile {
            path: dir.join(name),
            _dir: dir,
        }
    }
}

impl std::ops::Deref for TempFile {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<Path> for TempFile {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<std::ffi::OsStr> for TempFile {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.path.as_os_str()
    }
}

/// A fresh temporary directory.
pub fn temp_dir(tag: &str) -> TempDir {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let d = std::env::temp_dir().join(format!("fpf-e2e-{}-{tag}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    TempDir(d)
}

/// The outcome of a command run under a watchdog.
#[derive(Debug)]
pub struct Ran {
    /// The command line, for messages.
    pub cmd: String,
    /// Exit status.
    pub status: ExitStatus,
    /// Captured stdout.
    pub stdout: String,
    /// Captured stderr.
    pub stderr: String,
}

impl Ran {
    /// The exit code (`None` if killed by a signal).
    pub fn code(&self) -> Option<i32> {
        self.status.code()
    }
    /// Panics with the whole context unless the exit code is `code`.
    pub fn expect_code(&self, code: i32) -> &Self {
        assert_eq!(self.code(), Some(code), "{self}");
        self
    }
}

impl std::fmt::Display for Ran {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "command: {}\nstatus: {}\n--- stdout\n{}\n--- stderr\n{}",
            self.cmd, self.status, self.stdout, self.stderr
        )
    }
}

/// Spawns `cmd` in its own process group with piped output. If the test
/// then panics, the group is killed: a failed assertion must not leave a
/// coordinator and its robots running (and loading the machine) after the
/// test process is gone.
pub fn start(cmd: &mut Command) -> Child {
    use std::os::unix::process::CommandExt;
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    let child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
    groups::started(child.id());
    child
}

/// The process groups [`start`] made, by the thread that made them: a
/// panic hook kills the panicking thread's (`cargo test` runs a binary's
/// tests as threads of one process, and one test's failure must not kill
/// its neighbours' processes).
mod groups {
    use std::sync::{Mutex, Once};
    use std::thread::ThreadId;

    static GROUPS: Mutex<Vec<(ThreadId, u32)>> = Mutex::new(Vec::new());
    static HOOK: Once = Once::new();

    /// Records the group led by `pid`, and installs the hook once.
    pub fn started(pid: u32) {
        HOOK.call_once(|| {
            let previous = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                previous(info);
                kill_mine();
            }));
        });
        let me = std::thread::current().id();
        GROUPS
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push((me, pid));
    }

    /// Forgets the group of `pid`, whose leader is being reaped.
    pub fn finished(pid: u32) {
        GROUPS
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .retain(|&(_, g)| g != pid);
    }

    fn kill_mine() {
        let me = std::thread::current().id();
        let mine: Vec<u32> = {
            let mut all = GROUPS.lock().unwrap_or_else(|e| e.into_inner());
            let mine = all
                .iter()
                .filter(|(t, _)| *t == me)
                .map(|&(_, g)| g)
                .collect();
            all.retain(|(t, _)| *t != me);
            mine
        };
        // Only a leader that is still our unreaped child: a test that
        // reaped it by hand left its number free for anyone to reuse.
        for g in mine.into_iter().filter(|&g| unreaped_child(g)) {
            // SAFETY: kill(2) of the group our unreaped child leads.
            unsafe { libc::kill(-(g as libc::pid_t), libc::SIGKILL) };
        }
    }

    fn unreaped_child(pid: u32) -> bool {
        // SAFETY: waitid(2) with WNOWAIT only asks; a zeroed siginfo_t
        // is a valid output buffer.
        unsafe {
            let mut info: libc::siginfo_t = std::mem::zeroed();
            let flags = libc::WEXITED | libc::WNOHANG | libc::WNOWAIT;
            libc::waitid(libc::P_PID, pid as libc::id_t, &mut info, flags) == 0
        }
    }
}

/// Waits for a started child under a watchdog: after `timeout` its whole
/// process group is killed and the test fails with everything it printed.
pub fn finish(child: Child, cmd: String, timeout: Duration) -> Ran {
    let pid = child.id() as i32;
    let (tx, rx) = std::sync::mpsc::channel::<std::io::Result<Output>>();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(timeout) {
        Ok(out) => {
            groups::finished(pid as u32);
            let out = out.expect("wait");
            Ran {
                cmd,
                status: out.status,
                stdout: String::from_utf8_lossy(&out.stdout).into(),
                stderr: String::from_utf8_lossy(&out.stderr).into(),
            }
        }
        Err(_) => {
            // SAFETY: kill(2) on our own child's process group.
            unsafe {
                libc::kill(-pid, libc::SIGKILL);
            }
            groups::finished(pid as u32);
            let out = rx
                .recv_timeout(Duration::from_secs(10))
                .ok()
                .and_then(|o| o.ok());
            let (so, se) = out
                .map(|o| {
                    (
                        String::from_utf8_lossy(&o.stdout).into_owned(),
                        String::from_utf8_lossy(&o.stderr).into_owned(),
                    )
                })
                .unwrap_or_default();
            panic!("watchdog: `{cmd}` did not finish within {timeout:?}; killed its process group\n--- stdout\n{so}\n--- stderr\n{se}");
        }
    }
}

/// Runs a command to its end under a watchdog.
pub fn run(cmd: &mut Command, timeout: Duration) -> Ran {
    let line = format!("{cmd:?}");
    let child = start(cmd);
    finish(child, line, timeout)
}

/// Sends a signal to a process.
pub fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) with a pid we started.
    unsafe {
        libc::kill(pid as i32, sig);
    }
}

/// Reads `DIR/metrics.json`.
pub fn metrics(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("metrics.json"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join("metrics.json").display()));
    serde_json::from_str(&text).expect("metrics.json is JSON")
}

/// The metrics of `coordinator simulate` of a scenario with a fault plan
/// (`--kill`/`--restart` arguments), without a trace.
pub fn reference_metrics(scenario: &Path, faults: &[&str]) -> serde_json::Value {
    let out = temp_dir("fref");
    run(
        Command::new(bin("coordinator"))
            .arg("simulate")
            .arg(scenario)
            .arg("--out")
            .arg(&out)
            .arg("--no-trace")
            .args(faults),
        Duration::from_secs(180),
    )
    .expect_code(0);
    metrics(&out)
}

/// The reference digest of a scenario from `coordinator simulate`.
pub fn reference_digest(scenario: &Path) -> String {
    reference_metrics(scenario, &[])["trace_digest"]
        .as_str()
        .expect("digest")
        .to_string()
}

/// Asserts that nothing of the run is left in /dev/shm or its root path,
/// waiting briefly for exiting processes.
pub fn assert_clean(run: &RunId) {
    let end = Instant::now() + Duration::from_secs(5);
    loop {
        let left = list_run_leftovers(run).expect("list leftovers");
        if left.is_empty() {
            return;
        }
        assert!(
            Instant::now() < end,
            "run {run} left {} files behind, e.g. {:?}",
            left.len(),
            &left[..left.len().min(5)]
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub mod fixture {
    //! Settings shared by the fault fixtures (`src/bin/*`).

    /// An unsigned number from the environment, or a default.
    pub fn env_u64(name: &str, default: u64) -> u64 {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    }

    /// The tick at which a fixture misbehaves (`FAULT_TICK`, default 50).
    pub fn fault_tick() -> u64 {
        env_u64("FAULT_TICK", 50)
    }
}

/// A copy of a shipped scenario that runs for `ticks` ticks without
/// stopping early (for tests that must act on a run in progress).
pub fn long_scenario(name: &str, ticks: u64) -> TempFile {
    let text = std::fs::read_to_string(scenario(name)).expect("shipped scenario");
    let mut out = String::new();
    for line in text.lines() {
        if line.starts_with("max_ticks") {
            out.push_str(&format!("max_ticks = {ticks}\n"));
        } else if line.starts_with("when_settled") {
            // Set below, once.
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    if !out.contains("[stop]") {
        out.push_str("\n[stop]\n");
    }
    let out = out.replacen("[stop]\n", "[stop]\nwhen_settled = false\n", 1);
    let path = TempFile::new("long", name);
    std::fs::write(&path, out).expect("write scenario");
    path
}

/// The pids of the live robot-agent processes of run `rid` (by command
/// line; zombies, which hold nothing, are left out).
pub fn robot_pids(rid: &RunId) -> Vec<u32> {
    agent_pids(&format!("--run-id\0{}\0", rid.as_str()))
}

/// The pid of run `rid`'s live robot zygote, if any (`--spawn`).
pub fn zygote_pids(rid: &RunId) -> Vec<u32> {
    agent_pids(&format!("--zygote-of-run\0{}\0", rid.as_str()))
}

/// Live robot-agent processes whose command line holds `want`.
fn agent_pids(want: &str) -> Vec<u32> {
    let zombie = |pid: u32| {
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
            s.rsplit(')')
                .next()
                .is_some_and(|r| r.trim_start().starts_with('Z'))
        })
    };
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&pid| {
            std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| {
                let c = String::from_utf8_lossy(&c);
                c.contains("robot-agent") && c.contains(want)
            }) && !zombie(pid)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    #[test]
    fn a_panicking_test_kills_the_process_groups_it_started() {
        let mut child = start(Command::new("sleep").arg("30"));
        let caught = std::panic::catch_unwind(|| panic!("a failed assertion, on purpose"));
        assert!(caught.is_err());
        let status = child.wait().expect("wait");
        assert_eq!(status.signal(), Some(libc::SIGKILL), "{status:?}");
    }
}
