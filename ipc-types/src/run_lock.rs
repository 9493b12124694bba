//! The lock that keeps removing a run's files apart from creating a node of the run.
//!
//! A coordinator that starts removes what a crashed run of its id left, file by file, but
//! only when no process of the run is alive ([`crate::remove_run_leftovers`]). A robot
//! started in the same instant may be halfway through creating its node: not yet listed as
//! alive, some of its files already there. Without a lock the removal takes those files,
//! and the robot fails with iceoryx2's `InternalError` or, worse, runs on with a node that
//! nobody can list. So listing and removing happen under an exclusive lock
//! ([`RunCleanup`]), creating a node under a shared one ([`NodeCreation`]): a node is either
//! listed alive or not begun.
//!
//! The lock is an `flock` on `<user root>/<run>.lock`, beside the run's root path (a run id
//! has no `.`, so no run's directory has this name). The removal unlinks it last, while it
//! still holds it, so nothing of the run is left behind; whoever was waiting for the
//! unlinked file finds that the path no longer names the file it locked, and locks the path
//! again. Waiting is bounded ([`LOCK_WAIT`]): a process stopped while it holds the lock is
//! named in the error rather than hanging the others.

use crate::run::{check_run_id, check_user_root, effective_uid, remove_run_files, user_root};
use crate::{RunError, RunId};
use std::fs::File;
use std::io;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How long a process waits for the run's lock before it gives up with
/// [`RunError::Locked`]. Holders keep it for milliseconds.
pub const LOCK_WAIT: Duration = Duration::from_secs(10);

/// The lock file of `run`: `<user root>/<run>.lock`.
pub fn run_lock_path(run: &RunId) -> PathBuf {
    user_root().join(format!("{}.lock", run.as_str()))
}

/// Held while this process creates a node of the run: the run's files are not removed
/// meanwhile. Call [`NodeCreation::done`] once the node exists (a live node keeps its files
/// by itself). Dropped without it (the node could not be created), it removes the lock file
/// if nothing else of the run is left, so a refused run leaves nothing behind.
#[derive(Debug)]
pub struct NodeCreation {
    file: File,
    run: RunId,
    done: bool,
}

impl NodeCreation {
    /// Waits (up to [`LOCK_WAIT`]) until no removal of the run's files is under way, and
    /// keeps any from starting while it lives.
    pub fn begin(run: &RunId) -> Result<NodeCreation, RunError> {
        Ok(NodeCreation {
            file: lock(run, libc::LOCK_SH, LOCK_WAIT)?,
            run: run.clone(),
            done: false,
        })
    }

    /// The node exists: the lock is released and its file stays with the run's others.
    pub fn done(mut self) {
        self.done = true;
    }
}

impl Drop for NodeCreation {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        // Exclusive at once or not at all: another holder handles the file itself.
        // SAFETY: flock on a descriptor this struct owns.
        if unsafe { libc::flock(self.file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            return;
        }
        let path = run_lock_path(&self.run);
        let alone = crate::list_run_leftovers(&self.run).is_ok_and(|l| l == [path.clone()]);
        if alone && names(&path, &self.file).unwrap_or(false) {
            // Empty directories iceoryx2 may have made go too.
            let _ = remove_all(&self.run);
        }
    }
}

/// Held while this process decides whether to remove the run's files and removes them: no
/// node of the run is being created meanwhile.
#[derive(Debug)]
pub struct RunCleanup {
    /// The exclusive lock, released when this is dropped (after the removal).
    _file: File,
    run: RunId,
}

impl RunCleanup {
    /// Waits (up to [`LOCK_WAIT`]) until no node of the run is being created, and keeps any
    /// from being created while it lives.
    pub fn begin(run: &RunId) -> Result<RunCleanup, RunError> {
        Ok(RunCleanup {
            _file: lock(run, libc::LOCK_EX, LOCK_WAIT)?,
            run: run.clone(),
        })
    }

    /// Removes everything of this user's run ([`crate::remove_run_leftovers`] says what),
    /// the lock file last; the number of files removed, the lock's not counted.
    pub fn remove_leftovers(self) -> io::Result<usize> {
        remove_all(&self.run)
    }
}

/// The run's files, then its lock file; the caller holds the lock exclusively.
fn remove_all(run: &RunId) -> io::Result<usize> {
    let removed = remove_run_files(run)?;
    match std::fs::remove_file(run_lock_path(run)) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    Ok(removed)
}

/// Opens (creating it) and `flock`s the run's lock file with `op`, until the path still
/// names the locked file afterwards; for at most `wait`.
fn lock(run: &RunId, op: libc::c_int, wait: Duration) -> Result<File, RunError> {
    check_run_id(run)?;
    check_user_root(effective_uid(), true)?;
    let path = run_lock_path(run);
    let io_err = |what| {
        let path = path.clone();
        move |source| RunError::Io { path, what, source }
    };
    let end = Instant::now() + wait;
    let mut pause = Duration::from_micros(200);
    loop {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .mode(0o600)
            .open(&path)
            .map_err(io_err("open"))?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), op | libc::LOCK_NB) } == 0 {
            if names(&path, &file).map_err(io_err("inspect"))? {
                return Ok(file);
            }
            // Unlinked by a removal since it was opened: lock the new file.
        } else {
            let e = io::Error::last_os_error();
            if e.kind() != io::ErrorKind::WouldBlock {
                return Err(io_err("lock")(e));
            }
        }
        if Instant::now() >= end {
            return Err(RunError::Locked {
                path,
                secs: wait.as_secs_f64(),
            });
        }
        std::thread::sleep(pause);
        pause = (pause * 2).min(Duration::from_millis(5));
    }
}

/// Whether `path` still names the open `file`.
fn names(path: &std::path::Path, file: &File) -> io::Result<bool> {
    let open = file.metadata()?;
    match std::fs::metadata(path) {
        Ok(now) => Ok(now.ino() == open.ino() && now.dev() == open.dev()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    fn run_id(tag: &str) -> RunId {
        RunId::parse(&format!("{tag}{}", std::process::id() % 1_000_000)).unwrap()
    }

    #[test]
    fn a_removal_takes_the_lock_file_last_and_a_waiter_locks_the_new_one() {
        let run = run_id("lk");
        let cleanup = RunCleanup::begin(&run).unwrap();
        assert!(crate::list_run_leftovers(&run)
            .unwrap()
            .contains(&run_lock_path(&run)));
        let (tx, rx) = mpsc::channel();
        let waiter = {
            let run = run.clone();
            std::thread::spawn(move || {
                let creation = NodeCreation::begin(&run).unwrap();
                tx.send(()).unwrap();
                let same = names(&run_lock_path(&run), &creation.file).unwrap();
                creation.done();
                same
            })
        };
        // The shared lock waits while the exclusive one is held.
        assert!(rx.recv_timeout(Duration::from_millis(100)).is_err());
        cleanup.remove_leftovers().unwrap();
        rx.recv_timeout(Duration::from_secs(5)).unwrap();
        assert!(
            waiter.join().unwrap(),
            "the waiter holds the file the path names"
        );
        crate::remove_run_leftovers(&run).unwrap();
        assert!(crate::list_run_leftovers(&run).unwrap().is_empty());
    }

    #[test]
    fn a_lock_held_too_long_is_named() {
        let run = run_id("lh");
        let creation = NodeCreation::begin(&run).unwrap();
        let e = lock(&run, libc::LOCK_EX, Duration::from_millis(30)).unwrap_err();
        assert!(matches!(e, RunError::Locked { .. }), "{e}");
        let text = e.to_string();
        assert!(
            text.contains(&run_lock_path(&run).display().to_string()),
            "{text}"
        );
        assert!(text.contains("fuser"), "{text}");
        // Shared locks do not wait for each other; the lock file stays
        // while another holds it.
        drop(NodeCreation::begin(&run).unwrap());
        assert!(run_lock_path(&run).exists());
        // A creation given up, with nothing else of the run left, leaves nothing.
        drop(creation);
        assert!(crate::list_run_leftovers(&run).unwrap().is_empty());
    }

    #[test]
    fn a_lock_file_unlinked_or_replaced_is_not_the_one_its_path_names() {
        let run = run_id("lr");
        let file = lock(&run, libc::LOCK_EX, LOCK_WAIT).unwrap();
        let path = run_lock_path(&run);
        assert!(names(&path, &file).unwrap());
        // Still linked elsewhere, so only its identity tells it apart.
        let aside = path.with_extension("aside");
        std::fs::hard_link(&path, &aside).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert!(!names(&path, &file).unwrap(), "unlinked");
        let newer = lock(&run, libc::LOCK_SH, LOCK_WAIT).unwrap();
        assert!(!names(&path, &file).unwrap(), "replaced");
        assert!(names(&path, &newer).unwrap());
        drop(newer);
        std::fs::remove_file(&aside).unwrap();
        crate::remove_run_leftovers(&run).unwrap();
    }

    #[test]
    fn a_done_creation_keeps_the_lock_file_for_the_cleanup() {
        let run = run_id("ld");
        NodeCreation::begin(&run).unwrap().done();
        assert!(run_lock_path(&run).exists());
        crate::remove_run_leftovers(&run).unwrap();
        assert!(crate::list_run_leftovers(&run).unwrap().is_empty());
    }
}
