//! Run ids and the per-run iceoryx2 configuration that isolates runs from each other.
//!
//! Every run uses its own [`Config`] with
//! * `global.prefix` = [`shm_prefix`] = `fpf_<run>.` — every `/dev/shm` object iceoryx2 creates
//!   starts with it (the `.` terminator is not a valid run-id character, so the prefix of run
//!   `a` is never a prefix of run `a_b`'s files), and
//! * root path = [`run_root_path`] = `/dev/shm/fpf-root/<run>/` — static service configs,
//!   node monitors/details and the listeners' unix datagram sockets live below it. On tmpfs,
//!   not iceoryx2's default `/tmp/iceoryx2/`: thousands of robots create and delete these
//!   files at start-up, and on ext4 the inode allocator's `recently_deleted` scans and block
//!   lookups were about 15 % of the machine's time while 1024 robots started.
//!
//! # Why a run id has at most [`RUN_ID_MAX_LEN`] (16) characters
//!
//! The longest *path* iceoryx2 0.10 builds for a run is the unix datagram socket of every event
//! listener: `<root path><prefix><listener id><".event">` where the listener id is a `u128`
//! printed in decimal (up to 39 digits). With `L` = run-id length that is
//! `(19 + L) + (5 + L) + 39 + 6 = 69 + 2L` bytes, which must fit into `sockaddr_un.sun_path`
//! (108 bytes incl. the terminating NUL; longer names make listener creation fail with
//! `ListenerCreateError::ResourceCreationFailed`). `L <= 19` would fit; 16 leaves a margin.
//! `/dev/shm` names (`<prefix><u128>_<u128>.connection` ≈ 95 + L bytes) stay far below the
//! 255-byte file-name limit.

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, NodeBuilder, SemanticString};

/// Maximum length of a [`RunId`] (see the module docs for the derivation).
pub const RUN_ID_MAX_LEN: usize = 16;

/// Directory under which each run gets its own iceoryx2 root path.
pub const RUN_ROOT_BASE: &str = "/dev/shm/fpf-root/";

/// Directory in which POSIX shared memory objects appear on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Identifier of one run: 1..=[`RUN_ID_MAX_LEN`] characters out of `[A-Za-z0-9_-]`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunId(String);

/// Reasons why a string is not a valid [`RunId`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RunIdError {
    /// The run id is empty.
    #[error("run id is empty")]
    Empty,
    /// The run id is longer than [`RUN_ID_MAX_LEN`].
    #[error("run id has {len} characters, at most {max} are allowed")]
    TooLong {
        /// Length of the rejected run id in bytes.
        len: usize,
        /// The maximum ([`RUN_ID_MAX_LEN`]).
        max: usize,
    },
    /// The run id contains a character outside `[A-Za-z0-9_-]`.
    #[error("run id contains invalid character {ch:?} at byte {index} (allowed: A-Z a-z 0-9 - _)")]
    InvalidChar {
        /// The offending character.
        ch: char,
        /// Its byte offset.
        index: usize,
    },
}

impl RunId {
    /// Validates `s` as a run id.
    pub fn parse(s: &str) -> Result<RunId, RunIdError> {
        if s.is_empty() {
            return Err(RunIdError::Empty);
        }
        if let Some((index, ch)) = s
            .char_indices()
            .find(|&(_, c)| !(c.is_ascii_alphanumeric() || c == '-' || c == '_'))
        {
            return Err(RunIdError::InvalidChar { ch, index });
        }
        if s.len() > RUN_ID_MAX_LEN {
            return Err(RunIdError::TooLong {
                len: s.len(),
                max: RUN_ID_MAX_LEN,
            });
        }
        Ok(RunId(s.to_owned()))
    }

    /// Generates a fresh run id `<pid hex>-<µs hex>` (at most 6 + 1 + 9 = 16 characters):
    /// the process id (Linux pids are < 2^22) and the wall clock in microseconds modulo 2^36
    /// (~19 h), forced strictly increasing within the process so consecutive calls differ.
    pub fn generate() -> RunId {
        static LAST: AtomicU64 = AtomicU64::new(0);
        const MASK: u64 = (1 << 36) - 1;

        let now_us = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        let mut prev = LAST.load(Ordering::Relaxed);
        let stamp = loop {
            let next = now_us.max(prev + 1);
            match LAST.compare_exchange_weak(prev, next, Ordering::Relaxed, Ordering::Relaxed) {
                Ok(_) => break next,
                Err(p) => prev = p,
            }
        };
        let pid = std::process::id() & 0x00ff_ffff;
        let s = format!("{pid:x}-{:x}", stamp & MASK);
        debug_assert!(s.len() <= RUN_ID_MAX_LEN);
        RunId(s)
    }

    /// The run id as string.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for RunId {
    type Err = RunIdError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RunId::parse(s)
    }
}

impl AsRef<str> for RunId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// The iceoryx2 `global.prefix` of a run: `fpf_<run>.`. Every `/dev/shm` object of the run
/// starts with it.
pub fn shm_prefix(run: &RunId) -> String {
    format!("fpf_{}.", run.0)
}

/// The iceoryx2 root path of a run: `/dev/shm/fpf-root/<run>/`.
pub fn run_root_path(run: &RunId) -> PathBuf {
    PathBuf::from(format!("{RUN_ROOT_BASE}{}/", run.0))
}

/// The iceoryx2 configuration of a run: `Config::default()` with the per-run
/// [`shm_prefix`] and [`run_root_path`], and all three automatic dead-node cleanups
/// (`global.node.cleanup_dead_nodes_on_creation`, `global.node.cleanup_dead_nodes_on_destruction`,
/// `global.service.cleanup_dead_nodes_on_open`) turned off — they scan every node of the run on
/// each node creation/drop/service open, which made 1024-robot start-up take minutes. The
/// coordinator cleans up dead nodes explicitly (`Node::list` + `DeadNodeView::try_remove_stale_resources`).
pub fn run_config(run: &RunId) -> Config {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(shm_prefix(run).as_bytes())
        .expect("a validated run id always yields a valid file name prefix");
    let root = format!("{RUN_ROOT_BASE}{}/", run.0);
    cfg.global.set_root_path(
        &iceoryx2::prelude::Path::new(root.as_bytes())
            .expect("a validated run id always yields a valid root path"),
    );
    cfg.global.node.cleanup_dead_nodes_on_creation = false;
    cfg.global.node.cleanup_dead_nodes_on_destruction = false;
    cfg.global.service.cleanup_dead_nodes_on_open = false;
    cfg
}

/// `NodeBuilder::new().config(&run_config(run))` — add `.name(..)` /
/// `.signal_handling_mode(..)` and `.create::<ipc::Service>()`.
pub fn node_builder(run: &RunId) -> NodeBuilder {
    NodeBuilder::new().config(&run_config(run))
}

/// Removes what the run's dead nodes (processes that died without
/// cleaning up) left in shared memory; how many dead nodes there were.
pub fn remove_dead_nodes(run: &RunId) -> usize {
    use iceoryx2::node::{Node, NodeState};
    use iceoryx2::prelude::{ipc, CallbackProgression};
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(&run_config(run), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    let n = dead.len();
    for d in dead {
        let _ = d.try_remove_stale_resources();
    }
    n
}

fn shm_entries(run: &RunId) -> io::Result<Vec<PathBuf>> {
    let prefix = shm_prefix(run);
    let mut out = Vec::new();
    let dir = match std::fs::read_dir(SHM_DIR) {
        Ok(d) => d,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(e),
    };
    for entry in dir {
        let entry = entry?;
        if entry.file_name().to_string_lossy().starts_with(&prefix) {
            out.push(entry.path());
        }
    }
    out.sort();
    Ok(out)
}

fn collect_tree(path: &Path, out: &mut Vec<PathBuf>) -> io::Result<()> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    if meta.is_dir() {
        let mut children = std::fs::read_dir(path)?
            .map(|e| e.map(|e| e.path()))
            .collect::<io::Result<Vec<_>>>()?;
        children.sort();
        for c in children {
            collect_tree(&c, out)?;
        }
    } else {
        out.push(path.to_path_buf());
    }
    Ok(())
}

/// Everything a run left on the host: `/dev/shm` entries starting with [`shm_prefix`] and all
/// non-directory entries below [`run_root_path`]. Empty after a clean shutdown plus
/// [`remove_run_leftovers`].
pub fn list_run_leftovers(run: &RunId) -> io::Result<Vec<PathBuf>> {
    let mut out = shm_entries(run)?;
    collect_tree(&run_root_path(run), &mut out)?;
    Ok(out)
}

/// Removes everything of a run from the host: every `/dev/shm` entry starting with
/// [`shm_prefix`] and the whole [`run_root_path`] directory. Returns the number of removed
/// files (directories are not counted). Missing entries are not an error.
///
/// Only call this when no process of the run is alive (start-up of a run id reused after a
/// crash, or after the coordinator finished): it pulls the shared memory out from under any
/// live process.
///
/// Note: even a perfectly clean shutdown leaves two things behind that this removes — the
/// per-run node-counter segment `/dev/shm/<prefix>node.0_10_0.global_mgmt` (persistent by
/// design in iceoryx2 0.10) and the empty directories below the root path.
pub fn remove_run_leftovers(run: &RunId) -> io::Result<usize> {
    let mut removed = 0;
    for p in shm_entries(run)? {
        match std::fs::remove_file(&p) {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    let root = run_root_path(run);
    let mut files = Vec::new();
    collect_tree(&root, &mut files)?;
    match std::fs::remove_dir_all(&root) {
        Ok(()) => removed += files.len(),
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_rules() {
        assert!(RunId::parse("abc-DEF_123").is_ok());
        assert_eq!(RunId::parse(""), Err(RunIdError::Empty));
        assert_eq!(
            RunId::parse("a.b"),
            Err(RunIdError::InvalidChar { ch: '.', index: 1 })
        );
        assert!(matches!(
            RunId::parse("a/b"),
            Err(RunIdError::InvalidChar { ch: '/', .. })
        ));
        assert!(matches!(
            RunId::parse("ä"),
            Err(RunIdError::InvalidChar { ch: 'ä', index: 0 })
        ));
        assert!(RunId::parse(&"x".repeat(RUN_ID_MAX_LEN)).is_ok());
        assert_eq!(
            RunId::parse(&"x".repeat(RUN_ID_MAX_LEN + 1)),
            Err(RunIdError::TooLong {
                len: RUN_ID_MAX_LEN + 1,
                max: RUN_ID_MAX_LEN
            })
        );
        assert_eq!("run1".parse::<RunId>().unwrap().as_str(), "run1");
    }

    #[test]
    fn generate_is_valid_and_unique() {
        let ids: Vec<RunId> = (0..1000).map(|_| RunId::generate()).collect();
        for id in &ids {
            assert_eq!(RunId::parse(id.as_str()).as_ref(), Ok(id));
        }
        let mut set = std::collections::HashSet::new();
        assert!(ids.iter().all(|id| set.insert(id.clone())));
    }

    #[test]
    fn config_and_paths() {
        let run = RunId::parse("r1").unwrap();
        assert_eq!(shm_prefix(&run), "fpf_r1.");
        assert_eq!(run_root_path(&run), PathBuf::from("/dev/shm/fpf-root/r1/"));
        let cfg = run_config(&run);
        assert_eq!(cfg.global.prefix.as_str(), "fpf_r1.");
        assert_eq!(cfg.global.root_path().to_string(), "/dev/shm/fpf-root/r1/");
        assert!(!cfg.global.node.cleanup_dead_nodes_on_creation);
        assert!(!cfg.global.node.cleanup_dead_nodes_on_destruction);
        assert!(!cfg.global.service.cleanup_dead_nodes_on_open);
    }

    #[test]
    fn worst_case_socket_path_fits() {
        // <root><prefix><u128 decimal><suffix> must fit into sun_path (108 incl. NUL).
        let run = RunId::parse(&"x".repeat(RUN_ID_MAX_LEN)).unwrap();
        let cfg = run_config(&run);
        let path = format!(
            "{}{}{}{}",
            cfg.global.root_path(),
            cfg.global.prefix.as_str(),
            u128::MAX,
            cfg.global.service.event_connection_suffix.as_str()
        );
        assert!(path.len() < 108, "{} bytes: {path}", path.len());
    }
}
