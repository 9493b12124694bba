//! The futex tick broadcast: one shared-memory page of futex words that
//! wakes every robot of a run with one `futex(FUTEX_WAKE)` syscall, and lets
//! the last robot to answer wake the coordinator with one more.
//!
//! This is the one place the runtime goes below iceoryx2's public API.
//! iceoryx2 0.10's event service wakes each listener through its own unix
//! datagram, so a tick at N robots costs N `sendto` calls in the coordinator
//! and N `recvfrom` calls in the robots; the broadcast costs one syscall in
//! the coordinator and none in a robot that is already waiting. Data still
//! travels through iceoryx2 (the snapshot and the reports); the wake-ups go
//! through this page, and so does the sequence lock of the snapshot, which
//! the coordinator sends through iceoryx2 once and then rewrites in place
//! (see *The snapshot in place* below). The iceoryx2 event path stays
//! available as the fallback (`coordinator run --wake events`), with one
//! iceoryx2 sample per tick.
//!
//! # The page
//! `/dev/shm/fpf<uid>_<run>.wake` ([`wake_path`]): it starts with the run's
//! iceoryx2 prefix, so the run's leftover cleanup
//! ([`crate::run::remove_run_leftovers`]) removes it with everything else.
//! The coordinator creates it (`O_EXCL`, `0600`) before it announces the run
//! and unlinks it at the end; a robot maps it after reading the announcement,
//! and only if it is this user's file, not open to others, and not a link.
//!
//! # The snapshot in place
//! With this page, the coordinator loans one snapshot sample from iceoryx2,
//! sends it (the service keeps it as history for robots that subscribe
//! later), and every tick rewrites that sample's header and slots where
//! they are, between [`WakePage::snapshot_writing`] and
//! [`WakePage::snapshot_written`]. Each robot receives that one sample once
//! and keeps it for the run. After a wake-up it reads the snapshot in the
//! sample, between [`WakePage::snapshot_generation`] and
//! [`WakePage::snapshot_unchanged`]; a read that overlapped a rewrite is
//! dropped, as if no snapshot had come. The coordinator rewrites only after
//! every member reported or missed its deadline, so only a robot that is
//! already late (or not yet admitted) can overlap one. This saves each
//! robot iceoryx2's per-sample bookkeeping on every tick, about six
//! structures in four shared segments, each a cache and TLB miss after a
//! wake-up (docs/performance.md).
//!
//! # Protocol (per tick)
//! 1. The coordinator calls [`WakePage::begin_tick`] with the member count:
//!    the done counter goes to 0.
//! 2. It rewrites the snapshot in place (the first tick's goes out through
//!    iceoryx2 as a sample), then calls
//!    [`WakePage::broadcast`]: the tick sequence word is incremented
//!    (release) and every waiter is woken with one syscall.
//! 3. A robot blocked in [`WakePage::wait_tick`] returns once the sequence
//!    differs from the value it last saw (a robot not yet waiting sees the
//!    new value and does not block: no wake-up can be lost), reads the
//!    snapshot in its sample, steps, sends its report through iceoryx2, and calls
//!    [`WakePage::report_done`]: its slot's report count is incremented,
//!    then the done counter, and the robot that brings the done counter to
//!    the expected count wakes the coordinator.
//! 4. The coordinator waits in [`WakePage::wait_done`] and reads the
//!    reports of the robots whose count moved ([`WakePage::reports_sent`]);
//!    what a report says (tick, id, state) is checked as always, so a robot
//!    that lies still gets caught and one that stays silent still misses
//!    its deadline.
//!
//! Hellos and byes still travel as iceoryx2 events on `fpf/done`. A robot
//! that sent one then calls [`WakePage::control_sent`], and the
//! coordinator drains its listener only when [`WakePage::controls`] moved:
//! a drain visits every event id of the service (one atomic swap per
//! robot slot, 0.08-0.35 ms at N = 2048 in two profiles), which every pass
//! of a tick's collection paid before. The count goes up after the
//! notification, so a drain that follows a count it saw always finds that
//! robot's event.
//!
//! A robot late from an earlier tick can bump the counter early; the
//! coordinator then finds fewer fresh slots than expected and waits again,
//! so this costs a spurious wake-up, never a wrong answer. A robot that dies
//! never answers; the coordinator's waits are bounded by its cycle and the
//! tick deadline, as with iceoryx2 events.

use crate::run::{shm_prefix, RunId, SHM_DIR};
use std::ffi::CString;
use std::io;
use std::path::PathBuf;
use std::sync::atomic::{AtomicPtr, AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

/// The first 8 bytes of a wake page: `FPFWAKE` and the layout version.
pub const WAKE_MAGIC: u64 = u64::from_le_bytes(*b"FPFWAKE3");

/// How the coordinator wakes the robots for a tick (announced in
/// [`crate::AnnounceHeader::wake`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum WakeMode {
    /// iceoryx2 event notifications: one unix datagram per listener.
    Events = 1,
    /// The futex page of this module: one broadcast syscall per tick.
    Futex = 2,
}

impl WakeMode {
    /// The mode for a wire value.
    pub fn from_u32(v: u32) -> Option<WakeMode> {
        match v {
            1 => Some(WakeMode::Events),
            2 => Some(WakeMode::Futex),
            _ => None,
        }
    }

    /// The name used on the command line and in metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            WakeMode::Events => "events",
            WakeMode::Futex => "futex",
        }
    }
}

/// A futex word alone on its cache line (robots spin-read the sequence word
/// while the coordinator's done counter is written by every robot).
#[repr(C, align(64))]
struct Line(AtomicU32);

/// The page's fixed header; `capacity` per-robot done slots follow it.
#[repr(C)]
struct Header {
    magic: AtomicU64,
    capacity: AtomicU64,
    /// Incremented by every broadcast; robots wait on it.
    seq: Line,
    /// Reports counted this tick; the coordinator waits on it.
    done: Line,
    /// How many reports the coordinator expects this tick.
    expect: Line,
    /// The snapshot's write generation: odd while the coordinator rewrites
    /// the snapshot in place, even once it is whole (a sequence lock).
    snap: Line,
    /// Hellos and byes notified on `fpf/done` so far, counted after each
    /// notification.
    controls: Line,
}

/// Why a wake page could not be created or opened.
#[derive(Debug, thiserror::Error)]
pub enum WakeError {
    /// A system call failed.
    #[error("wake page {path}: {what}: {source}")]
    Io {
        /// The page's path.
        path: PathBuf,
        /// The call that failed.
        what: &'static str,
        /// The OS error.
        source: io::Error,
    },
    /// The file is not a wake page of this layout.
    #[error("wake page {0}: not a wake page of this version (bad magic or size)")]
    Invalid(PathBuf),
    /// The file is not this user's private file: another user's, or open to others. It is
    /// not mapped (a page others can write could stall or spin every robot).
    #[error("wake page {path}: not this user's ({why}); not used")]
    NotOurs {
        /// The page's path.
        path: PathBuf,
        /// Owner or mode that disqualified it.
        why: String,
    },
}

/// What [`WakePage::wait_tick`] saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woken {
    /// The sequence moved on to this value.
    Tick(u32),
    /// The timeout passed with no broadcast.
    TimedOut,
    /// A signal interrupted the wait.
    Interrupted,
}

/// `/dev/shm/<prefix>wake` (`/dev/shm/fpf<uid>_<run>.wake`).
pub fn wake_path(run: &RunId) -> PathBuf {
    PathBuf::from(SHM_DIR).join(format!("{}wake", shm_prefix(run)))
}

/// Removes a page of this run that a SIGKILLed coordinator left, if it is this user's;
/// whether there was one. Another user's file under the name stays (root may unlink it in
/// the sticky `/dev/shm`, and must not): [`WakePage::create`] then fails, naming it.
pub fn remove_stale_page(run: &RunId) -> bool {
    use std::os::unix::fs::MetadataExt;
    let path = wake_path(run);
    match std::fs::symlink_metadata(&path) {
        Ok(m) if m.uid() == crate::run::effective_uid() && !m.file_type().is_symlink() => {
            std::fs::remove_file(&path).is_ok()
        }
        _ => false,
    }
}

/// A mapped wake page.
#[derive(Debug)]
pub struct WakePage {
    base: *mut u8,
    len: usize,
    capacity: usize,
    path: PathBuf,
    owner: bool,
}

// SAFETY: the page is only accessed through atomics.
unsafe impl Send for WakePage {}
// SAFETY: as above.
unsafe impl Sync for WakePage {}

fn page_len(capacity: usize) -> Option<usize> {
    capacity
        .checked_mul(std::mem::size_of::<AtomicU64>())?
        .checked_add(std::mem::size_of::<Header>())
}

impl WakePage {
    /// Creates the run's page for `capacity` robots (the coordinator);
    /// fails if it exists. The page is unlinked when this value drops.
    pub fn create(run: &RunId, capacity: usize) -> Result<WakePage, WakeError> {
        let path = wake_path(run);
        let len = page_len(capacity).ok_or_else(|| WakeError::Invalid(path.clone()))?;
        let fd = open(&path, libc::O_RDWR | libc::O_CREAT | libc::O_EXCL)?;
        // SAFETY: fd is a valid descriptor owned here.
        let r = unsafe { libc::ftruncate(fd, len as libc::off_t) };
        if r != 0 {
            let e = io::Error::last_os_error();
            close_and_unlink(fd, &path);
            return Err(io_err(&path, "ftruncate", e));
        }
        let base = match map(fd, len, &path) {
            Ok(b) => b,
            Err(e) => {
                close_and_unlink(fd, &path);
                return Err(e);
            }
        };
        let page = WakePage {
            base,
            len,
            capacity,
            path,
            owner: true,
        };
        let h = page.header();
        h.capacity.store(capacity as u64, Ordering::Relaxed);
        h.magic.store(WAKE_MAGIC, Ordering::Release);
        Ok(page)
    }

    /// Opens the run's page (a robot).
    pub fn open(run: &RunId) -> Result<WakePage, WakeError> {
        let path = wake_path(run);
        let fd = open(&path, libc::O_RDWR)?;
        // SAFETY: a zeroed stat is a valid out-parameter.
        let mut st: libc::stat = unsafe { std::mem::zeroed() };
        // SAFETY: fd is valid, st is writable.
        if unsafe { libc::fstat(fd, &mut st) } != 0 {
            let e = io::Error::last_os_error();
            // SAFETY: fd is valid and owned here.
            unsafe { libc::close(fd) };
            return Err(io_err(&path, "fstat", e));
        }
        let uid = crate::run::effective_uid();
        let why = if st.st_uid != uid {
            Some(format!(
                "owned by uid {}, this process runs as uid {uid}",
                st.st_uid
            ))
        } else if st.st_mode & 0o077 != 0 {
            Some(format!("mode {:o} is open to others", st.st_mode & 0o7777))
        } else {
            None
        };
        if let Some(why) = why {
            // SAFETY: fd is valid and owned here.
            unsafe { libc::close(fd) };
            return Err(WakeError::NotOurs { path, why });
        }
        let len = st.st_size as usize;
        if len < std::mem::size_of::<Header>() {
            // SAFETY: as above.
            unsafe { libc::close(fd) };
            return Err(WakeError::Invalid(path));
        }
        let base = map(fd, len, &path)?;
        let mut page = WakePage {
            base,
            len,
            capacity: 0,
            path,
            owner: false,
        };
        let h = page.header();
        if h.magic.load(Ordering::Acquire) != WAKE_MAGIC {
            return Err(WakeError::Invalid(page.path.clone()));
        }
        let capacity = usize::try_from(h.capacity.load(Ordering::Relaxed)).unwrap_or(usize::MAX);
        if page_len(capacity) != Some(len) {
            return Err(WakeError::Invalid(page.path.clone()));
        }
        page.capacity = capacity;
        Ok(page)
    }

    fn header(&self) -> &Header {
        // SAFETY: base is a live mapping of at least size_of::<Header>()
        // bytes, page-aligned, and Header is all atomics.
        unsafe { &*(self.base as *const Header) }
    }

    fn slot(&self, id: usize) -> Option<&AtomicU64> {
        if id >= self.capacity {
            return None;
        }
        // SAFETY: the slots follow the header inside the mapping; id is in
        // range and the offset is 8-aligned (the header is 64-aligned).
        Some(unsafe {
            &*(self
                .base
                .add(std::mem::size_of::<Header>() + id * std::mem::size_of::<AtomicU64>())
                as *const AtomicU64)
        })
    }

    /// The number of robot slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The page's path.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Coordinator: starts a tick that expects `expect` reports.
    pub fn begin_tick(&self, expect: u32) {
        let h = self.header();
        h.expect.0.store(expect, Ordering::Relaxed);
        h.done.0.store(0, Ordering::Release);
    }

    /// Coordinator: `n` of this tick's expected robots will not report
    /// (their processes died), so the last of the others wakes it. Without
    /// this the coordinator slept out its wait cycle after the others had
    /// all reported (about 10 ms of every kill's `detect_ms`).
    pub fn lower_expected(&self, n: u32) {
        let e = &self.header().expect.0;
        let _ = e.fetch_update(Ordering::AcqRel, Ordering::Acquire, |v| {
            Some(v.saturating_sub(n))
        });
    }

    /// Coordinator: announces a new snapshot to every robot with one
    /// syscall. Returns how many waiting robots the kernel woke.
    pub fn broadcast(&self) -> u32 {
        let h = self.header();
        h.seq.0.fetch_add(1, Ordering::AcqRel);
        futex_wake(&h.seq.0, i32::MAX).max(0) as u32
    }

    /// Coordinator: the in-place snapshot is about to be rewritten. Every
    /// read begun before [`WakePage::snapshot_written`] and checked with
    /// [`WakePage::snapshot_unchanged`] is then refused.
    pub fn snapshot_writing(&self) {
        crate::seqlock::write_begin(&self.header().snap.0);
    }

    /// Coordinator: the in-place snapshot is whole again.
    pub fn snapshot_written(&self) {
        crate::seqlock::write_end(&self.header().snap.0);
    }

    /// Robot: the snapshot's generation before a read, or `None` while the
    /// coordinator is rewriting it.
    pub fn snapshot_generation(&self) -> Option<u32> {
        crate::seqlock::read_begin(&self.header().snap.0)
    }

    /// Robot: whether the snapshot read since
    /// [`WakePage::snapshot_generation`] returned `g` saw no rewrite, so
    /// that what was read is one whole snapshot.
    pub fn snapshot_unchanged(&self, g: u32) -> bool {
        crate::seqlock::read_valid(&self.header().snap.0, g)
    }

    /// The current tick sequence value.
    pub fn seq(&self) -> u32 {
        self.header().seq.0.load(Ordering::Acquire)
    }

    /// Robot: waits until the sequence differs from `seen`, at most
    /// `timeout` (`None`: until a wake-up or a signal).
    pub fn wait_tick(&self, seen: u32, timeout: Option<Duration>) -> Woken {
        let w = &self.header().seq.0;
        let now = w.load(Ordering::Acquire);
        if now != seen {
            return Woken::Tick(now);
        }
        match futex_wait(w, seen, timeout) {
            Err(e) if e.raw_os_error() == Some(libc::EINTR) => return Woken::Interrupted,
            _ => {}
        }
        match w.load(Ordering::Acquire) {
            v if v != seen => Woken::Tick(v),
            _ => Woken::TimedOut,
        }
    }

    /// Robot `id`: a report has been sent. The robot that completes the
    /// expected count wakes the coordinator.
    pub fn report_done(&self, id: usize) {
        let Some(slot) = self.slot(id) else { return };
        slot.fetch_add(1, Ordering::AcqRel);
        let h = self.header();
        let prev = h.done.0.fetch_add(1, Ordering::AcqRel);
        if prev.wrapping_add(1) >= h.expect.0.load(Ordering::Acquire) {
            futex_wake(&h.done.0, 1);
        }
    }

    /// Coordinator: the number of reports counted this tick.
    pub fn done(&self) -> u32 {
        self.header().done.0.load(Ordering::Acquire)
    }

    /// Coordinator: waits until the done counter differs from `seen`, at
    /// most `timeout`. Returns the counter.
    pub fn wait_done(&self, seen: u32, timeout: Duration) -> u32 {
        let w = &self.header().done.0;
        if w.load(Ordering::Acquire) == seen {
            let _ = futex_wait(w, seen, Some(timeout));
        }
        w.load(Ordering::Acquire)
    }

    /// Robot: a hello or a bye has been notified as an iceoryx2 event (call
    /// it after the notification).
    pub fn control_sent(&self) {
        self.header().controls.0.fetch_add(1, Ordering::Release);
    }

    /// Coordinator: how many hellos and byes robots have notified; the
    /// `fpf/done` listener has something to drain only when this moved.
    pub fn controls(&self) -> u32 {
        self.header().controls.0.load(Ordering::Acquire)
    }

    /// How many reports robot slot `id` has announced on this page.
    pub fn reports_sent(&self, id: usize) -> u64 {
        self.slot(id).map_or(0, |s| s.load(Ordering::Acquire))
    }
}

/// The done counter [`nudge_waiting_coordinator`] bumps (null: none).
static NUDGE: AtomicPtr<AtomicU32> = AtomicPtr::new(std::ptr::null_mut());

impl WakePage {
    /// Coordinator: lets [`nudge_waiting_coordinator`] end this page's
    /// [`WakePage::wait_done`] from a signal handler, until the page is
    /// dropped.
    pub fn enable_nudge(&self) {
        let done = &self.header().done.0 as *const AtomicU32 as *mut AtomicU32;
        NUDGE.store(done, Ordering::SeqCst);
    }
}

/// Ends the coordinator's current or next [`WakePage::wait_done`] at once
/// (async-signal-safe: one atomic add and one `FUTEX_WAKE`): for a SIGCHLD
/// handler, so a robot that dies is seen when it dies. A flag set by the
/// handler alone would miss a signal that lands between the coordinator's
/// last look at the flag and its futex wait, which then sleeps a whole
/// cycle; the bumped counter makes that wait return at once. To the
/// protocol this is one more spurious wake-up (see the module docs). Does
/// nothing unless [`WakePage::enable_nudge`] was called.
pub fn nudge_waiting_coordinator() {
    let p = NUDGE.load(Ordering::SeqCst);
    if !p.is_null() {
        // SAFETY: a non-null NUDGE points into a live page: Drop clears it
        // before unmapping, on the coordinator's one thread, which is also
        // the thread a handler interrupts.
        let done = unsafe { &*p };
        done.fetch_add(1, Ordering::AcqRel);
        futex_wake(done, 1);
    }
}

impl Drop for WakePage {
    fn drop(&mut self) {
        let done = &self.header().done.0 as *const AtomicU32 as *mut AtomicU32;
        let _ = NUDGE.compare_exchange(
            done,
            std::ptr::null_mut(),
            Ordering::SeqCst,
            Ordering::SeqCst,
        );
        // SAFETY: base/len are the live mapping made in create/open.
        unsafe { libc::munmap(self.base.cast(), self.len) };
        if self.owner {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn io_err(path: &std::path::Path, what: &'static str, source: io::Error) -> WakeError {
    WakeError::Io {
        path: path.to_path_buf(),
        what,
        source,
    }
}

fn open(path: &std::path::Path, flags: libc::c_int) -> Result<libc::c_int, WakeError> {
    let c = CString::new(path.as_os_str().as_encoded_bytes())
        .map_err(|_| WakeError::Invalid(path.to_path_buf()))?;
    // SAFETY: c is a valid NUL-terminated path.
    // O_NOFOLLOW: a link planted under the page's name is not followed to a file the link's
    // maker could not write themselves.
    let flags = flags | libc::O_CLOEXEC | libc::O_NOFOLLOW;
    let fd = unsafe { libc::open(c.as_ptr(), flags, 0o600 as libc::c_uint) };
    if fd < 0 {
        return Err(io_err(path, "open", io::Error::last_os_error()));
    }
    Ok(fd)
}

fn close_and_unlink(fd: libc::c_int, path: &std::path::Path) {
    // SAFETY: fd is valid and owned by the caller, who gives it up.
    unsafe { libc::close(fd) };
    let _ = std::fs::remove_file(path);
}

/// Maps `len` bytes of `fd` shared and closes `fd`.
fn map(fd: libc::c_int, len: usize, path: &std::path::Path) -> Result<*mut u8, WakeError> {
    // SAFETY: a fresh shared mapping of a regular file of at least len bytes.
    let p = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            len,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            fd,
            0,
        )
    };
    let err = io::Error::last_os_error();
    // SAFETY: fd is valid; the mapping stays valid after close.
    unsafe { libc::close(fd) };
    if p == libc::MAP_FAILED {
        return Err(io_err(path, "mmap", err));
    }
    Ok(p.cast())
}

/// `FUTEX_WAIT` (shared: the word is in a mapping shared between
/// processes) with a timeout: sleeps while `word` holds `expected`. An
/// error (`EAGAIN`: the word had changed, `ETIMEDOUT`, `EINTR`) is normal;
/// the caller reads the word again either way. The step floor makes the
/// same call.
#[inline]
pub fn futex_wait(word: &AtomicU32, expected: u32, timeout: Option<Duration>) -> io::Result<()> {
    let ts = timeout.map(|t| libc::timespec {
        tv_sec: t.as_secs().min(i64::MAX as u64) as libc::time_t,
        tv_nsec: t.subsec_nanos() as libc::c_long,
    });
    let tsp = ts
        .as_ref()
        .map_or(std::ptr::null(), |t| t as *const libc::timespec);
    // SAFETY: word points into a live shared mapping; ts outlives the call.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            tsp,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// `FUTEX_WAKE` of up to `count` waiters of a shared word; returns how many
/// were woken (negative on an error).
#[inline]
pub fn futex_wake(word: &AtomicU32, count: i32) -> i64 {
    // SAFETY: word points into a live shared mapping.
    unsafe { libc::syscall(libc::SYS_futex, word.as_ptr(), libc::FUTEX_WAKE, count) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn run(name: &str) -> RunId {
        RunId::parse(&format!("wk{}{name}", std::process::id() % 100_000)).expect("valid id")
    }

    #[test]
    fn create_open_and_unlink() {
        let r = run("a");
        let p = WakePage::create(&r, 7).expect("create");
        assert!(wake_path(&r).exists());
        assert!(matches!(WakePage::create(&r, 7), Err(WakeError::Io { .. })));
        let q = WakePage::open(&r).expect("open");
        assert_eq!(q.capacity(), 7);
        drop(q);
        assert!(wake_path(&r).exists(), "a robot never unlinks");
        drop(p);
        assert!(!wake_path(&r).exists(), "the coordinator unlinks");
        assert!(matches!(WakePage::open(&r), Err(WakeError::Io { .. })));
    }

    /// A read that overlaps a rewrite of the snapshot is refused; one that
    /// does not is accepted, however many rewrites came before it.
    #[test]
    fn the_snapshot_lock_refuses_a_read_that_overlaps_a_rewrite() {
        let r = run("s");
        let coord = WakePage::create(&r, 2).expect("create");
        let robot = WakePage::open(&r).expect("open");
        let g = robot.snapshot_generation().expect("whole at first");
        assert!(robot.snapshot_unchanged(g));
        coord.snapshot_writing();
        assert_eq!(robot.snapshot_generation(), None, "being rewritten");
        assert!(!robot.snapshot_unchanged(g), "began before the rewrite");
        coord.snapshot_written();
        assert!(!robot.snapshot_unchanged(g), "a rewrite came in between");
        let g2 = robot.snapshot_generation().expect("whole again");
        assert_ne!(g, g2);
        assert!(robot.snapshot_unchanged(g2));
        for _ in 0..3 {
            coord.snapshot_writing();
            coord.snapshot_written();
        }
        let g3 = robot.snapshot_generation().expect("whole");
        assert!(robot.snapshot_unchanged(g3) && !robot.snapshot_unchanged(g2));
    }

    /// The last report of the robots still expected wakes the coordinator
    /// once it lowered the count for a robot that died; and a nudge (what
    /// the SIGCHLD handler calls) ends a wait at once.
    #[test]
    fn fewer_expected_reports_and_a_nudge_end_the_wait() {
        let r = run("d");
        let coord = Arc::new(WakePage::create(&r, 3).expect("create"));
        let robot = WakePage::open(&r).expect("open");
        coord.begin_tick(3);
        robot.report_done(0);
        robot.report_done(1);
        // Robot 2 died: without the lowered count nobody would wake the
        // coordinator before its timeout.
        coord.lower_expected(1);
        let waiter = {
            let c = Arc::clone(&coord);
            std::thread::spawn(move || c.wait_done(2, Duration::from_secs(30)))
        };
        std::thread::sleep(Duration::from_millis(50));
        robot.report_done(0);
        assert_eq!(waiter.join().expect("waiter"), 3);
        // A nudge without a registered page does nothing; with one, it
        // moves the counter, so a wait on the old value returns at once.
        nudge_waiting_coordinator();
        assert_eq!(coord.done(), 3);
        coord.enable_nudge();
        nudge_waiting_coordinator();
        assert_eq!(coord.done(), 4);
        assert_eq!(coord.wait_done(3, Duration::from_secs(30)), 4);
        drop(robot);
        drop(coord);
        // Dropped: the nudge is off again (it would touch unmapped memory).
        nudge_waiting_coordinator();
    }

    #[test]
    fn a_foreign_file_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let r = run("b");
        std::fs::write(wake_path(&r), vec![0u8; 4096]).expect("write");
        std::fs::set_permissions(wake_path(&r), std::fs::Permissions::from_mode(0o600))
            .expect("chmod");
        assert!(matches!(WakePage::open(&r), Err(WakeError::Invalid(_))));
        std::fs::remove_file(wake_path(&r)).expect("rm");
    }

    /// A page open to others, another user's page, or a link under the page's name is not
    /// mapped, and the link's target is not touched.
    #[test]
    fn a_page_that_is_not_this_users_is_neither_used_nor_followed() {
        use std::os::unix::fs::PermissionsExt;
        let r = run("f");
        let p = WakePage::create(&r, 2).expect("create");
        let path = wake_path(&r);
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).expect("chmod");
        let e = WakePage::open(&r).expect_err("open to others");
        assert!(matches!(e, WakeError::NotOurs { .. }), "{e}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).expect("chmod");
        if crate::run::effective_uid() == 0 {
            std::os::unix::fs::chown(&path, Some(65534), None).expect("chown");
            let e = WakePage::open(&r).expect_err("another user's");
            assert!(e.to_string().contains("owned by uid 65534"), "{e}");
            assert!(!remove_stale_page(&r), "another user's page is not removed");
            assert!(path.exists());
        }
        drop(p);
        // A link to a file of this user's under the page's name.
        let target = std::env::temp_dir().join(format!("fpf-wake-target-{}", std::process::id()));
        std::fs::write(&target, b"precious").expect("target");
        std::os::unix::fs::symlink(&target, &path).expect("link");
        assert!(matches!(WakePage::open(&r), Err(WakeError::Io { .. })));
        assert!(matches!(WakePage::create(&r, 2), Err(WakeError::Io { .. })));
        assert!(!remove_stale_page(&r), "a link is not a stale page");
        assert_eq!(std::fs::read(&target).expect("target"), b"precious");
        std::fs::remove_file(&path).expect("rm link");
        std::fs::remove_file(&target).expect("rm target");
    }

    #[test]
    fn broadcast_wakes_every_waiter_and_the_last_report_wakes_the_coordinator() {
        let r = run("c");
        let coord = Arc::new(WakePage::create(&r, 8).expect("create"));
        let robots: Vec<_> = (0..8)
            .map(|id| {
                let page = WakePage::open(&r).expect("open");
                // Read before the coordinator's first broadcast (a robot
                // does it before its hello).
                let mut seen = page.seq();
                std::thread::spawn(move || {
                    for _ in 0..50u64 {
                        loop {
                            match page.wait_tick(seen, Some(Duration::from_secs(5))) {
                                Woken::Tick(s) => {
                                    seen = s;
                                    break;
                                }
                                Woken::TimedOut => panic!("robot {id}: no broadcast in 5 s"),
                                Woken::Interrupted => {}
                            }
                        }
                        page.report_done(id);
                    }
                })
            })
            .collect();
        for tick in 0..50u64 {
            coord.begin_tick(8);
            coord.broadcast();
            let mut c = coord.done();
            let t0 = std::time::Instant::now();
            while c < 8 {
                c = coord.wait_done(c, Duration::from_secs(1));
                assert!(
                    t0.elapsed() < Duration::from_secs(5),
                    "tick {tick}: {c} of 8"
                );
            }
            for id in 0..8 {
                assert_eq!(coord.reports_sent(id), tick + 1);
            }
        }
        for h in robots {
            h.join().expect("robot thread");
        }
    }

    #[test]
    fn hellos_and_byes_are_counted_for_the_coordinator() {
        let r = run("h");
        let coord = WakePage::create(&r, 2).expect("create");
        let robot = WakePage::open(&r).expect("open");
        assert_eq!(coord.controls(), 0);
        robot.control_sent();
        robot.control_sent();
        assert_eq!(coord.controls(), 2);
        // Step reports are not controls.
        robot.report_done(1);
        assert_eq!(coord.controls(), 2);
    }

    #[test]
    fn a_wait_times_out_without_a_broadcast() {
        let r = run("e");
        let p = WakePage::create(&r, 1).expect("create");
        let t0 = std::time::Instant::now();
        assert_eq!(
            p.wait_tick(p.seq(), Some(Duration::from_millis(30))),
            Woken::TimedOut
        );
        assert!(t0.elapsed() >= Duration::from_millis(25));
        assert_eq!(
            p.wait_tick(p.seq().wrapping_add(1), Some(Duration::ZERO)),
            Woken::Tick(p.seq())
        );
    }
}
