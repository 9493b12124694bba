//! Run ids and the per-run iceoryx2 configuration that isolates runs, and users, from
//! each other.
//!
//! Every run uses its own [`Config`] with
//! * `global.prefix` = [`shm_prefix`] = `fpf<uid>_<run>.` — every `/dev/shm` object iceoryx2
//!   creates starts with it. The effective uid makes the names per user, so two users can use
//!   the same run id at once; the `.` terminator is not a valid run-id character, so the prefix
//!   of run `a` is never a prefix of run `a_b`'s files (nor, the uid being digits ended by `_`,
//!   of another user's), and
//! * root path = [`run_root_path`] = `/dev/shm/fpf-<uid>/<run>/` — static service configs,
//!   node monitors/details and the listeners' unix datagram sockets live below it. On tmpfs,
//!   not iceoryx2's default `/tmp/iceoryx2/`: thousands of robots create and delete these
//!   files at start-up, and on ext4 the inode allocator's `recently_deleted` scans and block
//!   lookups were about 15 % of the machine's time while 1024 robots started.
//!
//! # Per user, and why not `$XDG_RUNTIME_DIR`
//!
//! [`user_root`] (`/dev/shm/fpf-<uid>/`) is created `0700` by the first run of the user and
//! kept (like `/run/user/<uid>`); [`prepare_run`] refuses to use it unless it is a real
//! directory owned by the effective uid with no group/other write bit. Nothing of a run is
//! readable or writable by another user: the root path is inside that directory, and the
//! `/dev/shm` objects are `0600` (the one iceoryx2 0.10 makes `0666`, the node-counter segment
//! `<prefix><hash>_node.0_10_0.global_mgmt`, [`prepare_run`] creates itself, `0600`, before
//! iceoryx2 opens it). `$XDG_RUNTIME_DIR` is not used although it cannot be squatted: it is
//! unset for root, cron, `su`/`sudo` and most services, it differs between sessions of one
//! user (a coordinator and robots started from different shells would not find each other),
//! logind removes it when the user's last session ends (mid-run), and the `/dev/shm` objects,
//! which iceoryx2 always puts there, would still need the per-user prefix. One rule that every
//! process of a user computes from its uid alone is what lets robots started anywhere join.
//!
//! # Why a run id has at most [`RUN_ID_MAX_LEN`] (16) characters
//!
//! The longest *path* iceoryx2 0.10 builds for a run is the unix datagram socket of every event
//! listener: `<root path><prefix><listener id><".event">` where the listener id is a `u128`
//! printed in decimal (up to 39 digits). With `L` = run-id length and `D` = digits of the uid
//! that is `(15 + D + L) + (5 + D + L) + 39 + 6 = 65 + 2D + 2L` bytes, which must fit into
//! `sockaddr_un.sun_path` (108 bytes incl. the terminating NUL; longer names make listener
//! creation fail with `ListenerCreateError::ResourceCreationFailed`): `D + L <= 21`. Uids up
//! to 99999 (5 digits) allow all 16 characters; longer uids allow fewer
//! ([`max_run_id_len`]), which [`prepare_run`] checks and [`RunId::generate`] respects.
//! `/dev/shm` names (`<prefix><u128>_<u128>.connection` ≈ 95 + D + L bytes) stay far below
//! the 255-byte file-name limit.

use std::ffi::CString;
use std::fmt;
use std::io;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::run_lock::RunCleanup;
use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, NodeBuilder, SemanticString};

/// Maximum length of a [`RunId`] (see the module docs for the derivation).
pub const RUN_ID_MAX_LEN: usize = 16;

/// What every user's root directory starts with: [`user_root`] is
/// `/dev/shm/fpf-<uid>/`.
pub const USER_ROOT_PREFIX: &str = "/dev/shm/fpf-";

/// Directory in which POSIX shared memory objects appear on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// `D + L` ([`max_run_id_len`]): the sum of the uid's decimal digits and the
/// run id's length that still fits the longest socket path.
const UID_AND_RUN_MAX: usize = 21;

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
    /// For a uid of more than 5 digits the stamp keeps only its low hex digits, so the id
    /// fits [`max_run_id_len`] of the effective uid.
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
        let mut s = format!("{pid:x}-{:x}", stamp & MASK);
        let max = max_run_id_len(effective_uid());
        if s.len() > max {
            // The low digits change every microsecond; the high ones are the day.
            let cut = s.len() - max;
            let dash = s.find('-').unwrap_or(0);
            s.replace_range(dash + 1..dash + 1 + cut, "");
        }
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

/// The effective uid of this process: the owner of every file it creates.
pub fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The longest run id the socket paths of a user with `uid` can hold (see the module docs):
/// [`RUN_ID_MAX_LEN`] for uids up to 99999, fewer for longer uids.
pub fn max_run_id_len(uid: u32) -> usize {
    let digits = uid.to_string().len();
    (UID_AND_RUN_MAX - digits).min(RUN_ID_MAX_LEN)
}

/// This user's directory for the root paths of all its runs: `/dev/shm/fpf-<uid>/`.
pub fn user_root() -> PathBuf {
    user_root_of(effective_uid())
}

fn user_root_of(uid: u32) -> PathBuf {
    PathBuf::from(format!("{USER_ROOT_PREFIX}{uid}/"))
}

/// The iceoryx2 `global.prefix` of a run: `fpf<uid>_<run>.`. Every `/dev/shm` object of the
/// run starts with it.
pub fn shm_prefix(run: &RunId) -> String {
    shm_prefix_of(effective_uid(), run)
}

fn shm_prefix_of(uid: u32, run: &RunId) -> String {
    format!("fpf{uid}_{}.", run.0)
}

/// The iceoryx2 root path of a run: `/dev/shm/fpf-<uid>/<run>/`.
pub fn run_root_path(run: &RunId) -> PathBuf {
    run_root_of(effective_uid(), run)
}

fn run_root_of(uid: u32, run: &RunId) -> PathBuf {
    PathBuf::from(format!("{USER_ROOT_PREFIX}{uid}/{}/", run.0))
}

/// The iceoryx2 configuration of a run: `Config::default()` with the per-user, per-run
/// [`shm_prefix`] and [`run_root_path`], and all three automatic dead-node cleanups
/// (`global.node.cleanup_dead_nodes_on_creation`, `global.node.cleanup_dead_nodes_on_destruction`,
/// `global.service.cleanup_dead_nodes_on_open`) turned off — they scan every node of the run on
/// each node creation/drop/service open, which made 1024-robot start-up take minutes. The
/// coordinator cleans up dead nodes explicitly (`Node::list` + `DeadNodeView::try_remove_stale_resources`).
pub fn run_config(run: &RunId) -> Config {
    config_of(effective_uid(), run)
}

fn config_of(uid: u32, run: &RunId) -> Config {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(shm_prefix_of(uid, run).as_bytes())
        .expect("a validated run id always yields a valid file name prefix");
    let root = run_root_of(uid, run);
    cfg.global.set_root_path(
        &iceoryx2::prelude::Path::new(root.as_os_str().as_encoded_bytes())
            .expect("a validated run id always yields a valid root path"),
    );
    cfg.global.node.cleanup_dead_nodes_on_creation = false;
    cfg.global.node.cleanup_dead_nodes_on_destruction = false;
    cfg.global.service.cleanup_dead_nodes_on_open = false;
    cfg
}

/// Why a run cannot use its files.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The run id is too long for this user's socket paths.
    #[error("run id {run} has {len} characters, but uid {uid} allows at most {max} (the unix socket paths below {root} are limited to 107 bytes): choose a shorter --run-id")]
    RunIdTooLong {
        /// The run id.
        run: RunId,
        /// Its length.
        len: usize,
        /// The effective uid.
        uid: u32,
        /// [`max_run_id_len`] of `uid`.
        max: usize,
        /// [`user_root`].
        root: PathBuf,
    },
    /// A path the run would use belongs to another user (or is a link, or is writable by
    /// others): it is neither used nor removed.
    #[error("{path} is not this user's: {why}; the run does not use it (remove it as its owner or as root, or choose another --run-id)")]
    NotOurs {
        /// The path.
        path: PathBuf,
        /// Owner, type or mode that disqualified it.
        why: String,
    },
    /// The run's lock stayed held for [`crate::run_lock::LOCK_WAIT`].
    #[error("the run's lock {path} stayed held for {secs} s: a process of the run that stopped while it created its node or removed the run's files holds it, or thousands start at once (`fuser {path}` names the holders); end a stopped one, or try again")]
    Locked {
        /// The lock file ([`crate::run_lock::run_lock_path`]).
        path: PathBuf,
        /// How long this process waited.
        secs: f64,
    },
    /// A system call failed.
    #[error("{what} {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        source: io::Error,
    },
}

fn io_err(what: &'static str, path: &Path) -> impl FnOnce(io::Error) -> RunError {
    let path = path.to_path_buf();
    move |source| RunError::Io { path, what, source }
}

/// Whether `meta` (from `lstat`) is a file or directory of `uid` without group/other write
/// bits; why not otherwise.
fn ours(meta: &std::fs::Metadata, uid: u32, want_dir: bool) -> Result<(), String> {
    let ft = meta.file_type();
    if ft.is_symlink() {
        return Err("it is a symbolic link".into());
    }
    if want_dir && !ft.is_dir() {
        return Err("it is not a directory".into());
    }
    if meta.uid() != uid {
        return Err(format!(
            "it is owned by uid {}, this process runs as uid {uid}",
            meta.uid()
        ));
    }
    if meta.mode() & 0o022 != 0 {
        return Err(format!(
            "its mode {:o} lets others write",
            meta.mode() & 0o7777
        ));
    }
    Ok(())
}

/// Creates the user root `0700` if missing and checks it is this user's
/// private directory. Returns `false` if it does not exist and `create` is off.
pub(crate) fn check_user_root(uid: u32, create: bool) -> Result<bool, RunError> {
    check_private_dir(&user_root_of(uid), uid, create)
}

fn check_private_dir(dir: &Path, uid: u32, create: bool) -> Result<bool, RunError> {
    if create {
        use std::os::unix::fs::DirBuilderExt;
        match std::fs::DirBuilder::new().mode(0o700).create(dir) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(io_err("create", dir)(e)),
        }
    }
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound && !create => return Ok(false),
        Err(e) => return Err(io_err("inspect", dir)(e)),
    };
    ours(&meta, uid, true).map_err(|why| RunError::NotOurs {
        path: dir.to_path_buf(),
        why,
    })?;
    if meta.mode() & 0o077 != 0 {
        // Ours, only too open (made by hand): nothing of a run is for others to read.
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .map_err(io_err("chmod", dir))?;
    }
    Ok(true)
}

/// The SHA-1 of `core::any::type_name` of iceoryx2 0.10's node-counter type
/// (`iceoryx2::node::global_management_segment::State`), which iceoryx2 puts into the
/// segment's name; a test checks that iceoryx2 opens the file [`global_mgmt_path`] names.
const GLOBAL_MGMT_TYPE_HASH: &str = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";

/// The iceoryx2 package version as its dynamic storages record it
/// (`major << 32 | minor << 16 | patch`, 0.10.0).
const ICEORYX2_VERSION_WORD: u64 = 10 << 16;

/// The size of the node-counter segment: the version word and a `u32` counter, padded.
const GLOBAL_MGMT_LEN: libc::off_t = 16;

/// `/dev/shm/<prefix><hash>_node.0_10_0.global_mgmt`: the node counter iceoryx2 0.10 keeps
/// per prefix and creates world-writable.
pub fn global_mgmt_path(run: &RunId) -> PathBuf {
    Path::new(SHM_DIR).join(format!(
        "{}{GLOBAL_MGMT_TYPE_HASH}_node.0_10_0.global_mgmt",
        shm_prefix(run)
    ))
}

fn c_path(path: &Path) -> CString {
    CString::new(path.as_os_str().as_encoded_bytes()).expect("run paths contain no NUL")
}

/// Creates the node-counter segment `0600` the way iceoryx2 would (write-only while it is
/// initialised, so iceoryx2 processes wait; then the version word; then readable), unless it
/// exists; an existing one must be this user's, and is made `0600` if it is not.
/// Returns whether this call created it.
fn ensure_global_mgmt(run: &RunId, uid: u32) -> Result<bool, RunError> {
    let path = global_mgmt_path(run);
    let c = c_path(&path);
    let flags = libc::O_RDWR | libc::O_CREAT | libc::O_EXCL | libc::O_NOFOLLOW | libc::O_CLOEXEC;
    // SAFETY: c is a valid NUL-terminated path.
    let fd = unsafe { libc::open(c.as_ptr(), flags, 0o200 as libc::c_uint) };
    if fd >= 0 {
        // SAFETY: fd is owned here; the buffer outlives the call.
        let ok = unsafe {
            let word = ICEORYX2_VERSION_WORD.to_ne_bytes();
            libc::ftruncate(fd, GLOBAL_MGMT_LEN) == 0
                && libc::pwrite(fd, word.as_ptr().cast(), word.len(), 0) == word.len() as isize
                && libc::fchmod(fd, 0o600) == 0
        };
        let err = io::Error::last_os_error();
        // SAFETY: fd is owned here.
        unsafe { libc::close(fd) };
        if !ok {
            let _ = std::fs::remove_file(&path);
            return Err(io_err("initialise", &path)(err));
        }
        return Ok(true);
    }
    let err = io::Error::last_os_error();
    if err.raw_os_error() != Some(libc::EEXIST) {
        return Err(io_err("create", &path)(err));
    }
    let meta = std::fs::symlink_metadata(&path).map_err(io_err("inspect", &path))?;
    ours(&meta, uid, false)
        .or_else(|why| {
            // Made by iceoryx2 itself (0666) for a process of this user that did not go
            // through prepare_run: ours, so it is made private.
            if meta.file_type().is_file() && meta.uid() == uid {
                Ok(())
            } else {
                Err(why)
            }
        })
        .map_err(|why| RunError::NotOurs {
            path: path.clone(),
            why,
        })?;
    if meta.mode() & 0o077 != 0 {
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
            .map_err(io_err("chmod", &path))?;
    }
    Ok(false)
}

/// `/dev/shm` entries that carry the run's [`shm_prefix`] but belong to another user (or are
/// not regular files): names squatted before the run; with the reason for each.
pub fn foreign_entries(run: &RunId) -> io::Result<Vec<(PathBuf, String)>> {
    let uid = effective_uid();
    let mut out = Vec::new();
    for (path, meta) in prefixed_entries(run)? {
        if let Err(why) = ours(&meta, uid, false) {
            out.push((path, why));
        }
    }
    Ok(out)
}

/// Makes the run's files usable and private before the first node of this process:
/// * the run id fits this user's socket paths ([`max_run_id_len`]);
/// * [`user_root`] exists, `0700`, and is this user's real directory;
/// * the node-counter segment ([`global_mgmt_path`]) exists `0600` and is this user's;
/// * when this call created that segment (the run's first process), no `/dev/shm` entry with
///   the run's prefix belongs to another user ([`foreign_entries`]).
///
/// A path that is not this user's is refused ([`RunError::NotOurs`]), never used or removed.
pub fn prepare_run(run: &RunId) -> Result<(), RunError> {
    let uid = effective_uid();
    check_run_id(run)?;
    check_user_root(uid, true)?;
    if ensure_global_mgmt(run, uid)? {
        let foreign = foreign_entries(run).map_err(io_err("list", Path::new(SHM_DIR)))?;
        if let Some((path, why)) = foreign.into_iter().next() {
            // A refused run leaves nothing: the segment was this call's.
            let _ = std::fs::remove_file(global_mgmt_path(run));
            return Err(RunError::NotOurs { path, why });
        }
    }
    Ok(())
}

/// Refuses a run id too long for this user's socket paths ([`max_run_id_len`]).
pub(crate) fn check_run_id(run: &RunId) -> Result<(), RunError> {
    let uid = effective_uid();
    let max = max_run_id_len(uid);
    if run.0.len() > max {
        return Err(RunError::RunIdTooLong {
            run: run.clone(),
            len: run.0.len(),
            uid,
            max,
            root: user_root_of(uid),
        });
    }
    Ok(())
}

/// [`prepare_run`], then `NodeBuilder::new().config(&run_config(run))` — add `.name(..)` /
/// `.signal_handling_mode(..)` and `.create::<ipc::Service>()`.
pub fn node_builder(run: &RunId) -> Result<NodeBuilder, RunError> {
    builder_with(run, run_config(run))
}

fn builder_with(run: &RunId, cfg: Config) -> Result<NodeBuilder, RunError> {
    prepare_run(run)?;
    Ok(NodeBuilder::new().config(&cfg))
}

/// [`node_builder`] for a node whose subscribers keep at most `expired` connections to
/// publishers that are gone while one of their samples is still held (iceoryx2's
/// `subscriber_expired_connection_buffer`, 128 by default). Each subscriber allocates its
/// connection table for every publisher it may have plus these, when it is created, so the
/// default costs a robot whose subscribers have one publisher each a tenth of its start-up
/// (docs/performance.md). Too few risks more: a connection that does not fit is dropped
/// with its held sample still mapped.
pub fn node_builder_keeping(run: &RunId, expired: usize) -> Result<NodeBuilder, RunError> {
    let mut cfg = run_config(run);
    cfg.defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = expired;
    builder_with(run, cfg)
}

/// Removes what the run's dead nodes (processes that died without
/// cleaning up) left in shared memory; how many dead nodes there were.
/// Does nothing unless [`user_root`] is this user's: the node files below a
/// root that another user controls could name anybody's files.
pub fn remove_dead_nodes(run: &RunId) -> usize {
    use iceoryx2::node::{Node, NodeState};
    use iceoryx2::prelude::{ipc, CallbackProgression};
    if !matches!(check_user_root(effective_uid(), false), Ok(true)) {
        return 0;
    }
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

/// `/dev/shm` entries starting with the run's prefix, whoever owns them, with their `lstat`.
fn prefixed_entries(run: &RunId) -> io::Result<Vec<(PathBuf, std::fs::Metadata)>> {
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
            match std::fs::symlink_metadata(entry.path()) {
                Ok(m) => out.push((entry.path(), m)),
                Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                Err(e) => return Err(e),
            }
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// The run's `/dev/shm` entries that this user owns (another user's are never cleanup's).
fn shm_entries(run: &RunId) -> io::Result<Vec<PathBuf>> {
    let uid = effective_uid();
    Ok(prefixed_entries(run)?
        .into_iter()
        .filter(|(_, m)| m.uid() == uid)
        .map(|(p, _)| p)
        .collect())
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

/// Everything of this user's run left on the host: `/dev/shm` entries starting with
/// [`shm_prefix`] that this user owns and all non-directory entries below [`run_root_path`].
/// Empty after a clean shutdown plus [`remove_run_leftovers`].
pub fn list_run_leftovers(run: &RunId) -> io::Result<Vec<PathBuf>> {
    let mut out = shm_entries(run)?;
    collect_tree(&run_root_path(run), &mut out)?;
    collect_tree(&crate::run_lock::run_lock_path(run), &mut out)?;
    Ok(out)
}

/// Removes everything of this user's run from the host: every `/dev/shm` entry starting with
/// [`shm_prefix`] that this user owns, the whole [`run_root_path`] directory and the run's
/// lock file, last. Returns the number of removed files (directories and the lock are not
/// counted). Missing entries are not an error. It removes under the run's exclusive lock
/// ([`RunCleanup`]), so no node of the run is halfway created meanwhile; a caller that must
/// first decide whether anything of the run is alive takes that lock itself, decides, and
/// calls [`RunCleanup::remove_leftovers`].
///
/// Touches only this user's files, also as root (who may unlink anybody's file in the sticky
/// `/dev/shm`): another user's entry with the run's prefix is left alone, and the root path
/// is only removed when [`user_root`] is this user's private directory.
///
/// Only call this when no process of the run is alive (start-up of a run id reused after a
/// crash, or after the coordinator finished): it pulls the shared memory out from under any
/// live process.
///
/// Note: even a perfectly clean shutdown leaves two things behind that this removes — the
/// per-run node-counter segment [`global_mgmt_path`] (persistent by design in iceoryx2 0.10)
/// and the empty directories below the root path. [`user_root`] itself stays.
pub fn remove_run_leftovers(run: &RunId) -> io::Result<usize> {
    match RunCleanup::begin(run) {
        Ok(cleanup) => cleanup.remove_leftovers(),
        // No lock of ours to take (another user's root, an impossible id): no node of
        // this user's run can be under way below it, and what is ours is removed below.
        Err(RunError::NotOurs { .. } | RunError::RunIdTooLong { .. }) => remove_run_files(run),
        Err(e @ RunError::Locked { .. }) => Err(io::Error::new(io::ErrorKind::WouldBlock, e)),
        Err(e) => Err(io::Error::other(e)),
    }
}

/// [`remove_run_leftovers`] without the run's lock: the caller holds it, or there is none.
pub(crate) fn remove_run_files(run: &RunId) -> io::Result<usize> {
    let mut removed = 0;
    for p in shm_entries(run)? {
        match std::fs::remove_file(&p) {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    match check_user_root(effective_uid(), false) {
        Ok(true) => {}
        Ok(false) => return Ok(removed),
        Err(e) => return Err(io::Error::new(io::ErrorKind::PermissionDenied, e)),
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
        let uid = effective_uid();
        assert_eq!(shm_prefix(&run), format!("fpf{uid}_r1."));
        assert_eq!(
            run_root_path(&run),
            PathBuf::from(format!("/dev/shm/fpf-{uid}/r1/"))
        );
        assert_eq!(user_root(), PathBuf::from(format!("/dev/shm/fpf-{uid}/")));
        let cfg = run_config(&run);
        assert_eq!(cfg.global.prefix.as_str(), format!("fpf{uid}_r1."));
        assert_eq!(
            cfg.global.root_path().to_string(),
            format!("/dev/shm/fpf-{uid}/r1/")
        );
        assert!(!cfg.global.node.cleanup_dead_nodes_on_creation);
        assert!(!cfg.global.node.cleanup_dead_nodes_on_destruction);
        assert!(!cfg.global.service.cleanup_dead_nodes_on_open);
        // Two users, one run id: nothing in common.
        assert_ne!(shm_prefix_of(0, &run), shm_prefix_of(65534, &run));
        assert_ne!(run_root_of(0, &run), run_root_of(65534, &run));
        // The uid's digits end at `_`: uid 1 with run `2_x` is not uid 12 with run `_x`.
        let a = shm_prefix_of(1, &RunId::parse("2_x").unwrap());
        let b = shm_prefix_of(12, &RunId::parse("_x").unwrap());
        assert!(!a.starts_with(&b) && !b.starts_with(&a), "{a} {b}");
    }

    #[test]
    fn worst_case_socket_path_fits_for_every_uid() {
        // <root><prefix><u128 decimal><suffix> must fit into sun_path (108 incl. NUL).
        for uid in [0, 1000, 65534, 99_999, 100_000, 1_234_567, u32::MAX] {
            let max = max_run_id_len(uid);
            let run = RunId::parse(&"x".repeat(max)).unwrap();
            let cfg = config_of(uid, &run);
            let path = format!(
                "{}{}{}{}",
                cfg.global.root_path(),
                cfg.global.prefix.as_str(),
                u128::MAX,
                cfg.global.service.event_connection_suffix.as_str()
            );
            assert!(path.len() < 108, "uid {uid}: {} bytes: {path}", path.len());
            // One more character would not fit: the bound is the real one.
            assert!(path.len() + 2 >= 108 || max == RUN_ID_MAX_LEN, "uid {uid}");
        }
        assert_eq!(max_run_id_len(0), RUN_ID_MAX_LEN);
        assert_eq!(max_run_id_len(65534), RUN_ID_MAX_LEN);
        assert_eq!(max_run_id_len(u32::MAX), 11);
    }

    fn test_run(tag: &str) -> RunId {
        RunId::parse(&format!("rt{tag}{:x}", std::process::id() & 0xffffff)).unwrap()
    }

    /// The node-counter segment iceoryx2 0.10 creates `0666` is created `0600` by
    /// `prepare_run`, under the name iceoryx2 uses (it opens it rather than making its own),
    /// and a node of the run works with it.
    #[test]
    fn the_node_counter_segment_is_private_and_is_the_one_iceoryx2_uses() {
        use iceoryx2::prelude::{ipc, NodeName};
        let run = test_run("g");
        let _ = remove_run_leftovers(&run);
        let node = node_builder(&run)
            .expect("prepare")
            .name(&NodeName::new("t").unwrap())
            .create::<ipc::Service>()
            .expect("node");
        let segments: Vec<PathBuf> = shm_entries(&run)
            .unwrap()
            .into_iter()
            .filter(|p| p.to_string_lossy().ends_with(".global_mgmt"))
            .collect();
        assert_eq!(segments, vec![global_mgmt_path(&run)]);
        let mode = std::fs::metadata(global_mgmt_path(&run)).unwrap().mode() & 0o777;
        assert_eq!(mode, 0o600);
        drop(node);
        remove_run_leftovers(&run).unwrap();
        assert!(list_run_leftovers(&run).unwrap().is_empty());
    }

    /// Another user's file under the run's names is refused, not used, and not removed —
    /// also by root's cleanup.
    #[test]
    fn another_users_file_under_the_runs_names_is_refused_and_kept() {
        if effective_uid() != 0 {
            eprintln!("skipped: needs root to make a file another user's");
            return;
        }
        for planted in ["global_mgmt", "other"] {
            let run = test_run(&planted[..1]);
            let _ = remove_run_leftovers(&run);
            let path = match planted {
                "global_mgmt" => global_mgmt_path(&run),
                _ => Path::new(SHM_DIR).join(format!("{}squat", shm_prefix(&run))),
            };
            std::fs::write(&path, [0u8; 16]).unwrap();
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).unwrap();
            std::os::unix::fs::chown(&path, Some(65534), Some(65534)).unwrap();
            let err = prepare_run(&run).expect_err("a foreign file must be refused");
            assert_eq!(list_run_leftovers(&run).unwrap(), Vec::<PathBuf>::new());
            let text = err.to_string();
            assert!(
                matches!(&err, RunError::NotOurs { path: p, .. } if *p == path),
                "{text}"
            );
            assert!(text.contains("owned by uid 65534"), "{text}");
            remove_run_leftovers(&run).unwrap();
            remove_dead_nodes(&run);
            let meta = std::fs::symlink_metadata(&path).expect("the foreign file stays");
            assert_eq!((meta.uid(), meta.len()), (65534, 16));
            std::fs::remove_file(&path).unwrap();
            remove_run_leftovers(&run).unwrap();
        }
    }

    /// A user root that is a link, another user's, or writable by others is refused.
    #[test]
    fn a_user_root_that_is_not_private_is_refused() {
        if effective_uid() != 0 {
            eprintln!("skipped: needs root to make a directory another user's");
            return;
        }
        // A directory of the same kind elsewhere, so no real run is disturbed.
        let uid = 0;
        let dir = std::env::temp_dir().join(format!("fpf-userroot-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert!(!check_private_dir(&dir, uid, false).unwrap(), "missing");
        assert!(check_private_dir(&dir, uid, true).unwrap());
        let mode = std::fs::metadata(&dir).unwrap().mode() & 0o777;
        assert_eq!(mode, 0o700);
        // Too open (read) but ours: made private.
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        assert!(check_private_dir(&dir, uid, true).unwrap());
        assert_eq!(std::fs::metadata(&dir).unwrap().mode() & 0o777, 0o700);
        // Writable by others: refused.
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_private_dir(&dir, uid, true).expect_err("world-writable");
        assert!(e.to_string().contains("lets others write"), "{e}");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        // Another user's.
        std::os::unix::fs::chown(&dir, Some(65534), None).unwrap();
        let e = check_private_dir(&dir, uid, true).expect_err("foreign");
        assert!(e.to_string().contains("owned by uid 65534"), "{e}");
        std::fs::remove_dir(&dir).unwrap();
        // A link to a directory of this user.
        let target = std::env::temp_dir().join(format!("fpf-link-{}", std::process::id()));
        std::fs::create_dir_all(&target).unwrap();
        std::os::unix::fs::symlink(&target, &dir).unwrap();
        let e = check_private_dir(&dir, uid, true).expect_err("link");
        assert!(e.to_string().contains("symbolic link"), "{e}");
        std::fs::remove_file(&dir).unwrap();
        std::fs::remove_dir(&target).unwrap();
    }

    #[test]
    fn a_run_id_too_long_for_the_uid_is_refused_with_the_limit() {
        let uid = effective_uid();
        let max = max_run_id_len(uid);
        if max == RUN_ID_MAX_LEN {
            // RunId::parse already refuses longer ids.
            assert!(RunId::parse(&"x".repeat(max + 1)).is_err());
        } else {
            let run = RunId::parse(&"x".repeat(max + 1)).unwrap();
            let e = prepare_run(&run).expect_err("too long");
            assert!(e.to_string().contains(&format!("at most {max}")), "{e}");
        }
        assert!(RunId::generate().as_str().len() <= max);
    }
}
