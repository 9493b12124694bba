//! SIGINT/SIGTERM as a flag polled by loops, so a run ends cleanly and
//! still writes what it recorded.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static SIGNAL: AtomicI32 = AtomicI32::new(0);
static CHILD_EXITED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
}

extern "C" fn on_child(_: libc::c_int) {
    CHILD_EXITED.store(true, Ordering::SeqCst);
    ipc_types::wake::nudge_waiting_coordinator();
}

static WATCHING: AtomicBool = AtomicBool::new(false);

/// Notes every SIGCHLD (a spawned robot exited) for
/// [`Stop::child_exited`] and nudges the futex wait
/// ([`ipc_types::wake::nudge_waiting_coordinator`]).
///
/// SIGCHLD stays blocked except inside [`children_unblocked`], around
/// the waits for reports: a handler interrupts whatever syscall it
/// lands in, and iceoryx2 0.10 treats an interrupted sleep while it
/// opens a connection as a failure (a run could end with exit 5 when a
/// robot died while another connected). So a killed robot is seen at
/// once while the coordinator waits for reports, and otherwise at its
/// next wait. Children start with an empty signal mask (std resets it).
pub fn watch_children() {
    // SAFETY: the handler stores into an atomic and makes one
    // FUTEX_WAKE syscall, both async-signal-safe; the sigaction and
    // sigset structs are zeroed, then filled by libc.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_child as *const () as libc::sighandler_t;
        sa.sa_flags = libc::SA_NOCLDSTOP;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGCHLD, &sa, std::ptr::null_mut());
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGCHLD);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
    WATCHING.store(true, Ordering::SeqCst);
}

/// Runs `f` (a wait) with SIGCHLD unblocked if [`watch_children`] is on.
pub fn children_unblocked<R>(f: impl FnOnce() -> R) -> R {
    if !WATCHING.load(Ordering::SeqCst) {
        return f();
    }
    // SAFETY: a zeroed sigset filled by libc; pthread_sigmask on the
    // calling (only) thread.
    let mut set: libc::sigset_t = unsafe { std::mem::zeroed() };
    unsafe {
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGCHLD);
        libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
    }
    let r = f();
    // SAFETY: as above.
    unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) };
    r
}

/// A handle on the received signal.
#[derive(Debug, Clone, Copy)]
pub struct Stop;

/// Installs the handlers (idempotent).
pub fn install() -> Stop {
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    Stop
}

impl Stop {
    /// Whether SIGINT or SIGTERM arrived.
    pub fn requested(&self) -> bool {
        SIGNAL.load(Ordering::SeqCst) != 0
    }
    /// Whether a SIGCHLD came since the last call (see
    /// [`watch_children`]).
    pub fn child_exited(&self) -> bool {
        CHILD_EXITED.swap(false, Ordering::SeqCst)
    }
    /// Whether a SIGCHLD came that [`Stop::child_exited`] has not
    /// taken yet (a wait about to start would miss its interruption).
    pub fn child_exit_pending(&self) -> bool {
        CHILD_EXITED.load(Ordering::SeqCst)
    }
    /// The signal number received, 0 if none.
    pub fn signal(&self) -> i32 {
        SIGNAL.load(Ordering::SeqCst)
    }
    /// The exit code for the signal received (0 if none).
    pub fn exit_code(&self) -> i32 {
        match self.signal() {
            0 => crate::exit::OK,
            libc::SIGTERM => crate::exit::INTERRUPTED_SIGTERM,
            _ => crate::exit::INTERRUPTED_SIGINT,
        }
    }
}
