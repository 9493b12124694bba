//! A robot spawned by the coordinator learns of its parent's death from
//! the kernel (`PR_SET_PDEATHSIG`), so it can wait for ticks without a
//! timeout while the coordinator lives.
//!
//! A futex wait with a timeout arms and cancels a kernel timer on every
//! tick in every robot; without one, N = 1024 ran 4-26 % more ticks per
//! second on the 2-core VM (three alternating pairs, docs/performance.md).
//! The timeout is only there to notice a coordinator that died: a robot
//! whose parent is the coordinator gets [`PARENT_DEATH_SIGNAL`] instead,
//! which interrupts the wait, and from then on waits with its timeout
//! again to run the usual liveness check. Robots started by anything else
//! keep the timeout throughout.

use std::sync::atomic::{AtomicBool, Ordering};

/// The signal the kernel sends a spawned robot when the coordinator dies.
pub const PARENT_DEATH_SIGNAL: libc::c_int = libc::SIGUSR2;

static PARENT_GONE: AtomicBool = AtomicBool::new(false);

extern "C" fn on_parent_death(_: libc::c_int) {
    PARENT_GONE.store(true, Ordering::SeqCst);
}

/// Arms the parent-death signal if this process's parent is `coordinator`
/// (the robot was spawned by it); whether it did. The handler is installed
/// without `SA_RESTART`, so the signal interrupts a wait.
pub fn watch(coordinator: u32) -> bool {
    // SAFETY: getppid has no preconditions.
    if coordinator == 0 || unsafe { libc::getppid() } as u32 != coordinator {
        return false;
    }
    // SAFETY: a zeroed sigaction with a handler that only stores to an
    // atomic (async-signal-safe); the mask is emptied before use.
    let installed = unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_parent_death as *const () as libc::sighandler_t;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(PARENT_DEATH_SIGNAL, &sa, std::ptr::null_mut()) == 0
    };
    // SAFETY: prctl with an integer argument.
    if !installed || unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, PARENT_DEATH_SIGNAL) } != 0 {
        return false;
    }
    // The parent may have died before the signal was armed.
    // SAFETY: as above.
    if unsafe { libc::getppid() } as u32 != coordinator {
        PARENT_GONE.store(true, Ordering::SeqCst);
    }
    true
}

/// Whether the parent-death signal came.
pub fn gone() -> bool {
    PARENT_GONE.load(Ordering::Relaxed)
}
