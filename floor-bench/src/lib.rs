//! The machine's wake-up floor: N child processes, woken once per tick by a
//! parent that then collects one answer from each, with no work at all.
//!
//! This is the physical limit of a lock-step multi-process runtime on this
//! host: every runtime figure of `scripts/stress.sh` is compared with it.
//!
//! Two variants:
//!
//! * [`Variant::Pipe`]: one wake-up syscall per robot. The parent writes one
//!   byte into each child's own pipe; every child answers with one byte into a
//!   single shared answer pipe, which the parent drains.
//! * [`Variant::Futex`]: one broadcast for all. A tick counter in a shared
//!   anonymous mapping (created before `fork`) is incremented and every waiter
//!   is woken by one `FUTEX_WAKE` with `INT_MAX`; each child atomically
//!   increments a done counter, and the last one wakes the parent with a futex
//!   wake on the done word.
//! * [`Variant::FutexStep`]: the futex variant with the real work, each
//!   child computing its robot's step of a scenario (see [`step`]'s module
//!   docs): what one process per robot costs with this math and the
//!   cheapest transport.
//!
//! Children are plain `fork`ed copies that only make async-signal-safe
//! syscalls (read, write, futex, prctl, `_exit`), so forking from a
//! multi-threaded process (a test harness) is sound. Every child asks for
//! `SIGKILL` when its parent thread dies (`PR_SET_PDEATHSIG`), is told to exit
//! at the end, and is killed and reaped by [`Children`]'s `Drop` on any error
//! path, so none outlives the benchmark. Every wait of the parent has a
//! deadline, so the benchmark cannot hang.

use std::io;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

mod step;

/// How the parent wakes the children.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// One pipe write per child per tick; answers through one shared pipe.
    Pipe,
    /// One futex broadcast per tick; answers through a shared done counter.
    Futex,
    /// [`Variant::Futex`] with every child computing its robot's step of
    /// [`Config::scenario`] from a shared snapshot.
    #[serde(rename = "futex_step")]
    FutexStep,
}

impl Variant {
    /// The variant's name as used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Pipe => "pipe",
            Variant::Futex => "futex",
            Variant::FutexStep => "futex_step",
        }
    }
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct Config {
    /// Number of child processes (robots).
    pub robots: usize,
    /// Measured ticks (after the warm-up).
    pub ticks: usize,
    /// Ticks run before measuring, not counted.
    pub warmup: usize,
    /// Ticks per window; ticks/s is the median over windows.
    pub window: usize,
    /// Longest wait for all answers of one tick before the run fails.
    pub tick_timeout: Duration,
    /// The scenario [`Variant::FutexStep`] steps (its `robots.count` must
    /// be `robots`); unused by the other variants.
    pub scenario: Option<formation::Scenario>,
}

impl Config {
    /// `robots` children, `ticks` measured ticks, windows of 50 ticks, a
    /// warm-up of a tenth of the ticks (at least 5) and a 10 s tick timeout.
    pub fn new(robots: usize, ticks: usize) -> Self {
        Config {
            robots,
            ticks,
            warmup: (ticks / 10).max(5),
            window: 50,
            tick_timeout: Duration::from_secs(10),
            scenario: None,
        }
    }
}

/// Tick latency percentiles (microseconds).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Latency {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// The result of one variant.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The variant measured.
    pub variant: Variant,
    /// Number of child processes.
    pub robots: usize,
    /// Measured ticks.
    pub ticks: usize,
    /// Ticks per window.
    pub window_ticks: usize,
    /// Number of windows the median is taken over.
    pub windows: usize,
    /// Median over windows of the window's ticks per second.
    pub ticks_per_second: f64,
    /// Ticks per second over all measured ticks.
    pub ticks_per_second_overall: f64,
    /// Per-tick latency: wake all children until every answer is in.
    pub tick_latency_us: Latency,
    /// Median tick latency divided by the number of robots (us).
    pub us_per_robot: f64,
    /// Time to fork every child (s).
    pub spawn_s: f64,
}

/// The live children of one run; `Drop` kills and reaps any still running.
#[derive(Debug, Default)]
pub struct Children {
    pids: Vec<libc::pid_t>,
}

impl Children {
    /// Waits until every child has exited, at most `timeout`; then kills and
    /// reaps the rest. Returns how many had to be killed.
    pub fn reap(&mut self, timeout: Duration) -> usize {
        let deadline = Instant::now() + timeout;
        while !self.pids.is_empty() {
            self.pids.retain(|&pid| {
                let mut status = 0;
                // SAFETY: waitpid on our own child with a valid status pointer.
                let r = unsafe { libc::waitpid(pid, &mut status, libc::WNOHANG) };
                r == 0
            });
            if self.pids.is_empty() || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let killed = self.pids.len();
        self.kill_all();
        killed
    }

    fn kill_all(&mut self) {
        for &pid in &self.pids {
            // SAFETY: signalling and reaping our own child.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
                let mut status = 0;
                libc::waitpid(pid, &mut status, 0);
            }
        }
        self.pids.clear();
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.kill_all();
    }
}

/// Runs one variant with `cfg` and reports its figures.
pub fn run(variant: Variant, cfg: &Config) -> io::Result<Report> {
    if cfg.robots == 0 || cfg.ticks == 0 || cfg.window == 0 {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "robots, ticks and window must be positive",
        ));
    }
    ipc_types::common::raise_fd_limit();
    // SAFETY: ignoring SIGPIPE so a dead child shows up as EPIPE, not a kill.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_IGN);
    }
    match variant {
        Variant::Pipe => run_pipe(cfg),
        Variant::Futex => run_futex(cfg),
        Variant::FutexStep => match &cfg.scenario {
            Some(s) => step::run_step(cfg, s),
            None => Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "the futex_step variant needs a scenario (--scenario FILE)",
            )),
        },
    }
}

fn last_err() -> io::Error {
    io::Error::last_os_error()
}

fn errno() -> i32 {
    // SAFETY: reading this thread's errno.
    unsafe { *libc::__errno_location() }
}

pub(crate) fn timeout_err(what: &str) -> io::Error {
    io::Error::new(io::ErrorKind::TimedOut, what.to_string())
}

/// Called first in every child: die with the parent, and catch the race where
/// the parent died before the prctl.
fn child_prologue(parent: libc::pid_t) {
    // SAFETY: async-signal-safe syscalls only.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        );
        if libc::getppid() != parent {
            libc::_exit(1);
        }
    }
}

/// Forks one child that runs `body` (which should not return, and may only
/// make async-signal-safe calls); a child whose body returns exits 3.
pub(crate) fn spawn(children: &mut Children, body: impl FnOnce()) -> io::Result<()> {
    // SAFETY: getpid has no preconditions.
    let parent = unsafe { libc::getpid() };
    // SAFETY: the child only makes async-signal-safe syscalls, then _exit.
    let pid = unsafe { libc::fork() };
    if pid < 0 {
        return Err(last_err());
    }
    if pid == 0 {
        child_prologue(parent);
        body();
        // SAFETY: leaving the child without running destructors.
        unsafe { libc::_exit(3) };
    }
    children.pids.push(pid);
    Ok(())
}

struct Fd(libc::c_int);

impl Drop for Fd {
    fn drop(&mut self) {
        // SAFETY: closing a descriptor we own.
        unsafe {
            libc::close(self.0);
        }
    }
}

fn pipe() -> io::Result<(Fd, Fd)> {
    let mut fds = [0; 2];
    // SAFETY: pipe2 with a valid two-element array.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), 0) } != 0 {
        return Err(last_err());
    }
    Ok((Fd(fds[0]), Fd(fds[1])))
}

const TICK: u8 = 1;
const QUIT: u8 = 0;

fn pipe_child(wake: libc::c_int, answer: libc::c_int) -> ! {
    let mut b = 0u8;
    loop {
        // SAFETY: read/write of one byte on our own descriptors.
        let n = unsafe { libc::read(wake, (&mut b as *mut u8).cast(), 1) };
        if n == 1 && b == TICK {
            let w = unsafe { libc::write(answer, (&b as *const u8).cast(), 1) };
            if w != 1 {
                unsafe { libc::_exit(2) };
            }
        } else if n < 0 && errno() == libc::EINTR {
            continue;
        } else {
            unsafe { libc::_exit(0) };
        }
    }
}

fn run_pipe(cfg: &Config) -> io::Result<Report> {
    let n = cfg.robots;
    let (ans_r, ans_w) = pipe()?;
    let mut children = Children::default();
    let mut wakes: Vec<Fd> = Vec::with_capacity(n);
    let t0 = Instant::now();
    for _ in 0..n {
        let (r, w) = pipe()?;
        let (rfd, afd) = (r.0, ans_w.0);
        spawn(&mut children, move || pipe_child(rfd, afd))?;
        drop(r);
        wakes.push(w);
    }
    let spawn_s = t0.elapsed().as_secs_f64();
    drop(ans_w);
    // Non-blocking answers, so the parent can wait with a deadline.
    // SAFETY: fcntl on our own descriptor.
    unsafe {
        let fl = libc::fcntl(ans_r.0, libc::F_GETFL);
        libc::fcntl(ans_r.0, libc::F_SETFL, fl | libc::O_NONBLOCK);
    }
    let mut buf = vec![0u8; n];
    let timeout = cfg.tick_timeout;
    let tick = |buf: &mut [u8]| -> io::Result<()> {
        for w in &wakes {
            // SAFETY: one-byte write on our own descriptor.
            let r = unsafe { libc::write(w.0, (&TICK as *const u8).cast(), 1) };
            if r != 1 {
                return Err(last_err());
            }
        }
        let deadline = Instant::now() + timeout;
        let mut got = 0;
        while got < n {
            // SAFETY: reading into a buffer of at least n - got bytes.
            let r = unsafe { libc::read(ans_r.0, buf.as_mut_ptr().cast(), n - got) };
            if r > 0 {
                got += r as usize;
                continue;
            }
            if r == 0 {
                return Err(io::Error::other("every child closed the answer pipe"));
            }
            let e = errno();
            if e == libc::EINTR {
                continue;
            }
            if e != libc::EAGAIN {
                return Err(last_err());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(timeout_err("pipe: not every child answered in time"));
            }
            let mut pfd = libc::pollfd {
                fd: ans_r.0,
                events: libc::POLLIN,
                revents: 0,
            };
            let ms = left.as_millis().clamp(1, i32::MAX as u128) as libc::c_int;
            // SAFETY: poll on one valid pollfd.
            unsafe { libc::poll(&mut pfd, 1, ms) };
        }
        Ok(())
    };
    let stats = measure(cfg, || tick(&mut buf))?;
    for w in &wakes {
        // SAFETY: one-byte write on our own descriptor; errors ignored (the
        // child is told to quit, or is already gone).
        unsafe { libc::write(w.0, (&QUIT as *const u8).cast(), 1) };
    }
    drop(wakes);
    children.reap(Duration::from_secs(10));
    Ok(stats.report(Variant::Pipe, cfg, spawn_s))
}

/// The shared words of the futex variant, each on its own cache line.
#[repr(C, align(64))]
pub(crate) struct Line(pub(crate) AtomicU32);

#[repr(C)]
struct Shared {
    tick: Line,
    done: Line,
    quit: Line,
}

pub(crate) struct Mapping {
    pub(crate) ptr: *mut libc::c_void,
    len: usize,
}

impl Mapping {
    pub(crate) fn shared_anonymous(len: usize) -> io::Result<Self> {
        // SAFETY: an anonymous shared mapping; checked for MAP_FAILED.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED | libc::MAP_ANONYMOUS,
                -1,
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(last_err());
        }
        Ok(Mapping { ptr, len })
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmapping our own mapping.
        unsafe {
            libc::munmap(self.ptr, self.len);
        }
    }
}

/// `FUTEX_WAIT` on a shared word: the same system call as the runtime's
/// ([`ipc_types::wake::futex_wait`]); an interrupted or timed-out wait is
/// seen by the caller's next look at the word.
pub(crate) fn futex_wait(word: &AtomicU32, expected: u32, timeout: Option<Duration>) {
    let _ = ipc_types::wake::futex_wait(word, expected, timeout);
}

pub(crate) use ipc_types::wake::futex_wake;

/// The parent's wait until the done counter reaches `n`, at most
/// `timeout`; the error names the variant and how many answered.
pub(crate) fn wait_answers(
    done: &AtomicU32,
    n: u32,
    timeout: Duration,
    variant: &str,
) -> io::Result<()> {
    let deadline = Instant::now() + timeout;
    loop {
        let d = done.load(Ordering::Acquire);
        if d >= n {
            return Ok(());
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(timeout_err(&format!(
                "{variant}: {d} of {n} children answered in time"
            )));
        }
        futex_wait(done, d, Some(left));
    }
}

/// Tells every child to exit: the quit word, then one more tick.
pub(crate) fn quit_children(tick: &AtomicU32, quit: &AtomicU32) {
    quit.store(1, Ordering::Release);
    tick.fetch_add(1, Ordering::Release);
    futex_wake(tick, i32::MAX);
}

/// A child's wait for the next tick: returns once the tick word differs
/// from `seen` (and updates it); exits the child if the quit word is set.
pub(crate) fn next_tick_or_exit(tick: &AtomicU32, quit: &AtomicU32, seen: &mut u32) {
    loop {
        let t = tick.load(Ordering::Acquire);
        if t != *seen {
            *seen = t;
            break;
        }
        futex_wait(tick, *seen, None);
    }
    if quit.load(Ordering::Acquire) != 0 {
        // SAFETY: leaving the child without running destructors.
        unsafe { libc::_exit(0) };
    }
}

fn futex_child(sh: &Shared, n: u32) -> ! {
    let mut seen = 0u32;
    loop {
        next_tick_or_exit(&sh.tick.0, &sh.quit.0, &mut seen);
        if sh.done.0.fetch_add(1, Ordering::AcqRel) + 1 == n {
            futex_wake(&sh.done.0, 1);
        }
    }
}

fn run_futex(cfg: &Config) -> io::Result<Report> {
    let n = u32::try_from(cfg.robots)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "too many robots"))?;
    let map = Mapping::shared_anonymous(std::mem::size_of::<Shared>())?;
    // SAFETY: the mapping is zeroed, large enough and 64-byte aligned (page
    // aligned); all-zero atomics are valid.
    let sh: &Shared = unsafe { &*(map.ptr as *const Shared) };
    let mut children = Children::default();
    let t0 = Instant::now();
    for _ in 0..n {
        spawn(&mut children, || futex_child(sh, n))?;
    }
    let spawn_s = t0.elapsed().as_secs_f64();
    let timeout = cfg.tick_timeout;
    let tick = || -> io::Result<()> {
        sh.done.0.store(0, Ordering::Relaxed);
        sh.tick.0.fetch_add(1, Ordering::Release);
        futex_wake(&sh.tick.0, i32::MAX);
        wait_answers(&sh.done.0, n, timeout, "futex")
    };
    let stats = measure(cfg, tick)?;
    quit_children(&sh.tick.0, &sh.quit.0);
    children.reap(Duration::from_secs(10));
    drop(children);
    drop(map);
    Ok(stats.report(Variant::Futex, cfg, spawn_s))
}

pub(crate) struct Stats {
    latencies: Vec<Duration>,
}

pub(crate) fn measure(cfg: &Config, mut tick: impl FnMut() -> io::Result<()>) -> io::Result<Stats> {
    for _ in 0..cfg.warmup {
        tick()?;
    }
    let mut latencies = Vec::with_capacity(cfg.ticks);
    for _ in 0..cfg.ticks {
        let t = Instant::now();
        tick()?;
        latencies.push(t.elapsed());
    }
    Ok(Stats { latencies })
}

/// The `q` quantile (0..=1) of sorted values, nearest rank.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Median over consecutive windows of `window` ticks of each window's ticks
/// per second (one window of everything if there are fewer ticks); returns
/// the median and the number of windows.
pub fn windowed_rate(latencies_s: &[f64], window: usize) -> (f64, usize) {
    let w = window.clamp(1, latencies_s.len().max(1));
    let mut rates: Vec<f64> = latencies_s
        .chunks(w)
        .filter(|c| c.len() == w)
        .map(|c| c.len() as f64 / c.iter().sum::<f64>())
        .collect();
    rates.sort_by(f64::total_cmp);
    (quantile(&rates, 0.5), rates.len())
}

impl Stats {
    pub(crate) fn report(&self, variant: Variant, cfg: &Config, spawn_s: f64) -> Report {
        let secs: Vec<f64> = self.latencies.iter().map(Duration::as_secs_f64).collect();
        let (tps, windows) = windowed_rate(&secs, cfg.window);
        let mut us: Vec<f64> = secs.iter().map(|s| s * 1e6).collect();
        us.sort_by(f64::total_cmp);
        let p50 = quantile(&us, 0.5);
        Report {
            variant,
            robots: cfg.robots,
            ticks: cfg.ticks,
            window_ticks: cfg.window.min(cfg.ticks),
            windows,
            ticks_per_second: tps,
            ticks_per_second_overall: secs.len() as f64 / secs.iter().sum::<f64>(),
            tick_latency_us: Latency {
                p50,
                p99: quantile(&us, 0.99),
                max: us.last().copied().unwrap_or(f64::NAN),
            },
            us_per_robot: p50 / cfg.robots as f64,
            spawn_s,
        }
    }
}
