//! A run's output directory: what may be in it, and how its files are
//! written so that a crash loses nothing measured and a file planted in it
//! is never followed.
//!
//! - Every file is created under a fresh temporary name with `O_CREAT |
//!   O_EXCL | O_NOFOLLOW` (a symlink or any existing file under that name
//!   makes the open fail) and then renamed over its final name; a rename
//!   replaces a symlink there, never its target.
//! - `trace.csv` and `ticks.csv` are renamed into place as soon as they
//!   are created and then streamed; [`OutputDir::checkpoint_due`] flushes
//!   them.
//! - `metrics.json` is rewritten whole (temporary file, then rename) at
//!   every checkpoint with `"complete": false`, and a last time with
//!   `"complete": true`: a reader sees one complete version or the other,
//!   never a torn one.
//!
//! The guarantees are for the death of the writing process (SIGKILL, a
//! crash): nothing is fsynced, so a power loss may lose the last seconds.
//!
//! # Which directories are accepted
//! [`prepare`] refuses a directory that holds anything, unless `force` is
//! set; with `force` it removes the files this project writes
//! ([`is_own_file`]: [`OWN_FILES`], `plots/` with [`PLOT_FILES`], and the
//! temporary files a killed run left) and still refuses a directory that
//! holds anything else, which it leaves alone.

use crate::dynamics::Model;
use crate::metrics::{Metrics, Recorder};
use crate::scenario::Scenario;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The files the project writes at the top of an output directory: a
/// run's, `run.mcap` (after a run, or `coordinator plot --mcap`),
/// `pids.json` (`scripts/launch.sh`) and `run.rrd` (`scripts/rerun_check.sh`).
pub const OWN_FILES: &[&str] = &[
    "metrics.json",
    "trace.csv",
    "ticks.csv",
    "scenario.json",
    "run.mcap",
    "pids.json",
    "run.rrd",
];

/// The sub-directory the figures go into.
pub const PLOTS_DIR: &str = "plots";

/// The files the `plots` crate writes into [`PLOTS_DIR`].
pub const PLOT_FILES: &[&str] = &[
    "trajectories.svg",
    "trajectories.png",
    "fpf.svg",
    "fpf.png",
    "passage.svg",
    "passage.png",
    "forces.svg",
    "forces.png",
    "distances.svg",
    "distances.png",
    "deviation.svg",
    "deviation.png",
    "run.gif",
];

/// How often [`OutputDir::checkpoint_due`] writes without an event.
pub const CHECKPOINT_EVERY: Duration = Duration::from_secs(1);

/// Bytes of one `trace.csv` row assumed by [`estimate_bytes`]: the longest
/// row measured in the shipped scenarios is 98 bytes (average 81-87), see
/// `docs/outputs.md`.
pub const TRACE_ROW_BYTES: u64 = 100;

/// Bytes of one `ticks.csv` row assumed by [`estimate_bytes`] (longest
/// measured: 87 bytes, average 59-74).
pub const TICKS_ROW_BYTES: u64 = 90;

/// The default bound on the estimated output size (10 GB), above which a
/// run is refused unless the bound is raised (`--max-output-gb`).
pub const DEFAULT_MAX_OUTPUT_BYTES: u64 = 10_000_000_000;

/// What to write besides `metrics.json`, and how.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputOptions {
    /// Write `trace.csv` (every state of every written tick).
    pub trace: bool,
    /// Write `ticks.csv` (per-tick summary).
    pub ticks: bool,
    /// Write the rows of `trace.csv` and `ticks.csv` only for ticks that
    /// are multiples of this (at least 1); the digest still covers every tick.
    pub trace_every: u64,
    /// Clear the project's own files from a non-empty directory instead of
    /// refusing it.
    pub force: bool,
    /// Refuse a run whose estimated CSV output exceeds this many bytes
    /// (`None`: no bound).
    pub max_output_bytes: Option<u64>,
}

impl Default for OutputOptions {
    fn default() -> Self {
        OutputOptions {
            trace: true,
            ticks: true,
            trace_every: 1,
            force: false,
            max_output_bytes: Some(DEFAULT_MAX_OUTPUT_BYTES),
        }
    }
}

/// Why a run's outputs could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output directory or a file in it could not be created or written.
    #[error("cannot write {path}: {source} (choose a writable --out directory)")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The directory holds the files of an earlier run.
    #[error("--out {dir} is not empty (holds {}): choose an empty or new directory, or pass --force to remove the earlier run's files", list(.names))]
    NotEmpty {
        /// The directory.
        dir: PathBuf,
        /// What it holds.
        names: Vec<String>,
    },
    /// The directory holds files this project did not write.
    #[error("--out {dir} holds files no run writes ({}), which --force leaves alone: choose an empty or new directory, or move them away", list(.names))]
    Foreign {
        /// The directory.
        dir: PathBuf,
        /// The foreign entries.
        names: Vec<String>,
    },
    /// The estimated output exceeds the bound.
    #[error("{}", too_large(*.estimate, *.bound, *.max_ticks, *.fits_every, *.no_trace_fits))]
    TooLarge {
        /// Estimated bytes.
        estimate: u64,
        /// The bound in bytes.
        bound: u64,
        /// The scenario's `max_ticks`.
        max_ticks: u64,
        /// The smallest `--trace-every` that fits, if any does.
        fits_every: Option<u64>,
        /// Whether the run would fit without `trace.csv`.
        no_trace_fits: bool,
    },
    /// `trace_every` is 0.
    #[error("--trace-every must be at least 1 (1 writes every tick)")]
    TraceEveryZero,
}

impl OutputError {
    /// Whether the error is the user's input (a bad value, a run too
    /// large) rather than the directory.
    pub fn is_invalid_input(&self) -> bool {
        matches!(
            self,
            OutputError::TooLarge { .. } | OutputError::TraceEveryZero
        )
    }
}

fn list(names: &[String]) -> String {
    const SHOWN: usize = 8;
    let mut s = names
        .iter()
        .take(SHOWN)
        .map(|n| n.escape_debug().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > SHOWN {
        s += &format!(" and {} more", names.len() - SHOWN);
    }
    s
}

fn too_large(
    estimate: u64,
    bound: u64,
    max_ticks: u64,
    every: Option<u64>,
    no_trace_fits: bool,
) -> String {
    let gb = |b: u64| b as f64 / 1e9;
    let no_trace = if no_trace_fits { ", or --no-trace" } else { "" };
    let fix = match every {
        Some(k) => format!("lower max_ticks, pass --trace-every {k} (or more){no_trace}"),
        None => {
            "lower max_ticks or robots.count (even two ticks' rows exceed the bound)".to_owned()
        }
    };
    format!(
        "max_ticks = {max_ticks}: the run would write about {:.1} GB of trace.csv and ticks.csv, above the bound of {:.1} GB: {fix}, or raise the bound with --max-output-gb",
        gb(estimate),
        gb(bound)
    )
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The estimated size of `trace.csv` plus `ticks.csv` for at most
/// `max_ticks` ticks of `robots` robots, rows every `trace_every` ticks.
pub fn estimate_bytes(robots: usize, max_ticks: u64, opts: &OutputOptions) -> u64 {
    let per_tick = u64::from(opts.trace) * (robots as u64 + 1) * TRACE_ROW_BYTES
        + u64::from(opts.ticks) * TICKS_ROW_BYTES;
    let written_ticks = max_ticks / opts.trace_every.max(1) + 1;
    written_ticks.saturating_mul(per_tick)
}

/// Refuses a run whose estimated output exceeds `opts.max_output_bytes`,
/// naming the smallest `--trace-every` that would fit.
pub fn check_size(robots: usize, max_ticks: u64, opts: &OutputOptions) -> Result<(), OutputError> {
    if opts.trace_every == 0 {
        return Err(OutputError::TraceEveryZero);
    }
    let Some(bound) = opts.max_output_bytes else {
        return Ok(());
    };
    let estimate = estimate_bytes(robots, max_ticks, opts);
    if estimate <= bound {
        return Ok(());
    }
    let fits_with = |trace_every: u64, trace: bool| {
        let o = OutputOptions {
            trace_every,
            trace,
            ..*opts
        };
        estimate_bytes(robots, max_ticks, &o) <= bound
    };
    let fits = |k: u64| fits_with(k, opts.trace);
    // The estimate falls with k: the smallest k that fits, by bisection.
    let fits_every = fits(max_ticks.max(1)).then(|| {
        let (mut lo, mut hi) = (opts.trace_every, max_ticks.max(1));
        while lo + 1 < hi {
            let mid = lo + (hi - lo) / 2;
            if fits(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        hi
    });
    Err(OutputError::TooLarge {
        estimate,
        bound,
        max_ticks,
        fits_every,
        no_trace_fits: opts.trace && fits_with(opts.trace_every, false),
    })
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh temporary name for `name`, in the form [`is_own_file`] knows:
/// `.tmp.PID.N.NAME` (the extension stays last: plotters' PNG and GIF
/// encoders choose the format by it).
fn temp_name(name: &str) -> String {
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    format!(".tmp.{}.{n}.{name}", std::process::id())
}

/// Whether `name` is a temporary file of one of `known` (`.tmp.PID.N.NAME`).
fn is_temp_of(name: &str, known: &[&str]) -> bool {
    let Some(inner) = name.strip_prefix(".tmp.") else {
        return false;
    };
    let mut parts = inner.splitn(3, '.');
    let (Some(pid), Some(n), Some(base)) = (parts.next(), parts.next(), parts.next()) else {
        return false;
    };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    digits(n) && digits(pid) && known.contains(&base)
}

/// Whether `name`, at the top of an output directory, is a file this
/// project writes (or a temporary file of one). `plots/` is checked by
/// [`prepare`] entry by entry.
pub fn is_own_file(name: &str) -> bool {
    OWN_FILES.contains(&name) || is_temp_of(name, OWN_FILES)
}

fn is_own_plot(name: &str) -> bool {
    PLOT_FILES.contains(&name) || is_temp_of(name, PLOT_FILES)
}

/// A file being written under a temporary name, renamed over its final
/// name by [`AtomicFile::commit`] (removed if dropped uncommitted).
#[derive(Debug)]
pub struct AtomicFile {
    file: Option<File>,
    tmp: PathBuf,
    dest: PathBuf,
}

impl AtomicFile {
    /// Creates a fresh temporary file next to `dest` (exclusive, never
    /// following a symlink).
    pub fn create(dest: &Path) -> std::io::Result<AtomicFile> {
        let name = dest
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| std::io::Error::other("output path has no file name"))?;
        let tmp = dest.with_file_name(temp_name(name));
        let file = OpenOptions::new()
            .write(true)
            .read(true)
            .create_new(true)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&tmp)?;
        Ok(AtomicFile {
            file: Some(file),
            tmp,
            dest: dest.to_owned(),
        })
    }

    /// The temporary path (for writers that open by path themselves).
    pub fn temp_path(&self) -> &Path {
        &self.tmp
    }

    /// Renames the file over `dest` and returns the open file (for
    /// streaming into it under its final name).
    pub fn commit(mut self) -> std::io::Result<File> {
        std::fs::rename(&self.tmp, &self.dest)?;
        self.file
            .take()
            .ok_or_else(|| std::io::Error::other("file already taken"))
    }

    fn file(&mut self) -> std::io::Result<&mut File> {
        self.file
            .as_mut()
            .ok_or_else(|| std::io::Error::other("file already taken"))
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file()?.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file()?.flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.file()?.seek(pos)
    }
}

/// Writes `bytes` to `dest` through a temporary file and a rename.
pub fn write_atomic(dest: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = AtomicFile::create(dest)?;
    f.write_all(bytes)?;
    f.commit().map(drop)
}

/// Creates `dest` fresh (temporary name, then rename) and returns it open
/// for streaming.
pub fn create_streamed(dest: &Path) -> std::io::Result<File> {
    AtomicFile::create(dest)?.commit()
}

/// What `dir` holds: its own entries and the foreign ones (names).
fn survey(dir: &Path) -> Result<(Vec<PathBuf>, Vec<String>), OutputError> {
    let (mut own, mut foreign) = (Vec::new(), Vec::new());
    for e in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let e = e.map_err(io_err(dir))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let kind = e.file_type().map_err(io_err(&e.path()))?;
        if name == PLOTS_DIR && kind.is_dir() {
            survey_plots(&e.path(), &mut own, &mut foreign)?;
            own.push(e.path());
        } else if is_own_file(&name) && !kind.is_dir() {
            own.push(e.path());
        } else {
            foreign.push(name);
        }
    }
    Ok((own, foreign))
}

fn survey_plots(
    dir: &Path,
    own: &mut Vec<PathBuf>,
    foreign: &mut Vec<String>,
) -> Result<(), OutputError> {
    for e in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let e = e.map_err(io_err(dir))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let kind = e.file_type().map_err(io_err(&e.path()))?;
        if is_own_plot(&name) && !kind.is_dir() {
            own.push(e.path());
        } else {
            foreign.push(format!("{PLOTS_DIR}/{name}"));
        }
    }
    Ok(())
}

/// Creates `dir` if missing; refuses it if it holds anything, unless
/// `force`, which removes the project's own files (symlinks under their
/// names are removed, not followed) and refuses anything else.
pub fn prepare(dir: &Path, force: bool) -> Result<(), OutputError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let (own, mut foreign) = survey(dir)?;
    if !foreign.is_empty() {
        foreign.sort();
        return Err(OutputError::Foreign {
            dir: dir.to_owned(),
            names: foreign,
        });
    }
    if own.is_empty() {
        return Ok(());
    }
    if !force {
        // The top-level entries only: `plots/` stands for its figures.
        let mut names: Vec<String> = own
            .iter()
            .filter(|p| p.parent() == Some(dir))
            .filter_map(|p| p.file_name())
            .map(|n| match n.to_string_lossy() {
                n if n == PLOTS_DIR => format!("{PLOTS_DIR}/"),
                n => n.into_owned(),
            })
            .collect();
        names.sort();
        return Err(OutputError::NotEmpty {
            dir: dir.to_owned(),
            names,
        });
    }
    // Files first, then the (now empty) plots directory, listed last.
    for p in &own {
        let is_dir = std::fs::symlink_metadata(p).is_ok_and(|m| m.is_dir());
        let r = if is_dir {
            std::fs::remove_dir(p)
        } else {
            std::fs::remove_file(p)
        };
        r.map_err(io_err(p))?;
    }
    Ok(())
}

/// An output directory prepared before a run starts (so a run is never lost
/// to an unwritable directory at its end).
#[derive(Debug)]
pub struct OutputDir {
    /// The directory.
    pub dir: PathBuf,
    trace: Option<File>,
    ticks: Option<File>,
    trace_every: u64,
    started: Instant,
    last_checkpoint: Option<Instant>,
}

impl OutputDir {
    /// Checks the estimated size and the directory ([`check_size`],
    /// [`prepare`]), creates its files, writes the scenario in canonical
    /// form as `scenario.json` and a first `metrics.json` with
    /// `"complete": false`.
    pub fn create(
        dir: &Path,
        scenario: &Scenario,
        opts: OutputOptions,
    ) -> Result<OutputDir, OutputError> {
        check_size(scenario.robots.count, scenario.max_ticks, &opts)?;
        prepare(dir, opts.force)?;
        let sc = dir.join("scenario.json");
        let text = serde_json::to_string_pretty(scenario).unwrap_or_default();
        write_atomic(&sc, text.as_bytes()).map_err(io_err(&sc))?;
        let open = |name: &str, on: bool| -> Result<Option<File>, OutputError> {
            let p = dir.join(name);
            on.then(|| create_streamed(&p).map_err(io_err(&p)))
                .transpose()
        };
        let out = OutputDir {
            dir: dir.to_owned(),
            trace: open("trace.csv", opts.trace)?,
            ticks: open("ticks.csv", opts.ticks)?,
            trace_every: opts.trace_every.max(1),
            started: Instant::now(),
            last_checkpoint: None,
        };
        // A run killed before its first checkpoint still leaves metrics.json.
        let first = Metrics {
            scenario: scenario.name.clone(),
            robots: scenario.robots.count,
            dt: scenario.dt,
            stop_reason: crate::metrics::RUNNING.to_owned(),
            trace_every: out.trace_every,
            ..Default::default()
        };
        out.write_metrics(&first)?;
        Ok(out)
    }

    /// A recorder writing into this directory's trace files.
    pub fn recorder(&mut self, scenario: &Scenario, model: &Model) -> Recorder {
        let wrap = |f: Option<File>| {
            f.map(|f| {
                Box::new(BufWriter::with_capacity(1 << 20, f)) as Box<dyn std::io::Write + Send>
            })
        };
        self.started = Instant::now();
        Recorder::new(
            scenario,
            model,
            wrap(self.trace.take()),
            wrap(self.ticks.take()),
        )
        .with_trace_every(self.trace_every)
    }

    /// Writes `metrics.json` (any serialisable value), atomically.
    pub fn write_metrics<T: serde::Serialize>(&self, metrics: &T) -> Result<PathBuf, OutputError> {
        let p = self.dir.join("metrics.json");
        let text = serde_json::to_string_pretty(metrics).unwrap_or_default() + "\n";
        write_atomic(&p, text.as_bytes()).map_err(io_err(&p))?;
        Ok(p)
    }

    /// A checkpoint: flushes the trace files and writes `metrics.json`
    /// with what `rec` measured so far (`"complete": false`).
    pub fn checkpoint(&mut self, rec: &mut Recorder) -> Result<(), OutputError> {
        self.checkpoint_with(rec, |_| None)
    }

    /// [`OutputDir::checkpoint`] with one more top-level section built
    /// from the partial metrics, `(key, value)`: the multi-process
    /// runtime's `runtime` section as measured so far.
    pub fn checkpoint_with(
        &mut self,
        rec: &mut Recorder,
        section: impl FnOnce(&Metrics) -> Option<(&'static str, serde_json::Value)>,
    ) -> Result<(), OutputError> {
        rec.flush().map_err(io_err(&self.dir.join("trace.csv")))?;
        let m = rec.partial_metrics(self.started.elapsed().as_secs_f64());
        match section(&m) {
            Some((key, extra)) => {
                let mut value = serde_json::to_value(&m).unwrap_or_default();
                value[key] = extra;
                self.write_metrics(&value)?;
            }
            None => {
                self.write_metrics(&m)?;
            }
        }
        self.last_checkpoint = Some(Instant::now());
        Ok(())
    }

    /// [`OutputDir::checkpoint`] if `event` (a failure, a kill) or if
    /// [`CHECKPOINT_EVERY`] has passed since the last one; call once per
    /// tick. Returns whether it wrote.
    pub fn checkpoint_due(&mut self, rec: &mut Recorder, event: bool) -> Result<bool, OutputError> {
        self.checkpoint_due_with(rec, event, |_| None)
    }

    /// [`OutputDir::checkpoint_due`] with [`OutputDir::checkpoint_with`]'s
    /// extra section, built only when a checkpoint is due.
    pub fn checkpoint_due_with(
        &mut self,
        rec: &mut Recorder,
        event: bool,
        section: impl FnOnce(&Metrics) -> Option<(&'static str, serde_json::Value)>,
    ) -> Result<bool, OutputError> {
        let since = self.last_checkpoint.unwrap_or(self.started).elapsed();
        if !event && since < CHECKPOINT_EVERY {
            return Ok(false);
        }
        self.checkpoint_with(rec, section).map(|()| true)
    }
}

#[cfg(test)]
mod tests;
