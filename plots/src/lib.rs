//! Figures, animations and MCAP logs of formation runs.
//!
//! [`render_run`] reads a run's output directory (`scenario.json`,
//! `trace.csv`, `ticks.csv`, `metrics.json`) and draws the paper's figures
//! from it into `OUT_DIR/plots/`; [`design_map_plot`] draws the design map
//! (the paper's Fig. F02); [`sweep_plots`] draws a sweep's success maps;
//! [`write_mcap`] writes `OUT_DIR/run.mcap` for
//! Foxglove and Rerun (protobuf messages with Foxglove's well-known
//! schemas, see [`write_mcap`]); [`live`] serves a run while it goes
//! over the Foxglove WebSocket protocol, with the same messages.
//!
//! Text is drawn with a font compiled into the library (DejaVu Sans, see
//! `assets/LICENSE-DejaVu.txt`) through `ab_glyph`, so PNG and GIF output
//! needs no system fonts or C libraries.

mod design;
mod draw;
mod figures;
pub mod live;
mod mcap_log;
mod messages;
mod moments;
mod run;
mod sweep;

pub use design::design_map_plot;
pub use formation::design_map::Range;
pub use mcap_log::write_mcap;
pub use messages::{Level, TickMetrics};
pub use moments::{five_moments, BASELINE_FRACTION, RISE_FRACTION};
pub use sweep::sweep_plots;

use std::path::{Path, PathBuf};

/// What [`render_run`] writes besides the SVG files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlotOptions {
    /// Also write a PNG next to every SVG.
    pub png: bool,
}

/// Why a plot or log could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// A file of the run could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A file of the run is malformed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line (0: the file as a whole).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// `scenario.json` is not a valid scenario.
    #[error("{path}: invalid scenario: {message}")]
    Scenario {
        /// The file.
        path: PathBuf,
        /// The problems.
        message: String,
    },
    /// The trace has no ticks.
    #[error("{path}: no ticks recorded")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A bad argument (a design-map range, ...).
    #[error("invalid argument `{name}`: {message}")]
    Invalid {
        /// The argument.
        name: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The bundled font could not be loaded.
    #[error("the bundled font could not be loaded")]
    Font,
    /// A figure could not be drawn or written.
    #[error("cannot draw {path}: {message}")]
    Draw {
        /// The output file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// An output file or folder could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("cannot write MCAP {path}: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
}

/// Renders every figure of the run in `out_dir` into `out_dir/plots/` and
/// returns the files written:
///
/// - `trajectories.svg`: obstacles, every robot's path, the virtual agent's
///   path, start (red) and final (green) positions;
///   with `metrics.json`'s `route` also the planned route (dashed teal),
///   its gates (diamonds) and each replan's route (dotted, own colour),
///   and with its `stall` the stalled robots (crosses) — here, in
///   `passage.svg` (a replan only if some moment is at or after it) and in
///   the animation (the route in force at each frame);
/// - `fpf.svg`: the formation potential field around the virtual agent's
///   final position with the robots' start and final positions (Fig. 2);
/// - `passage.svg` (only with obstacles): the polygon at the five moments
///   I..V of [`five_moments`] (Fig. 5);
/// - `forces.svg`: the total force `Fx`, `Fy` on robot 1 (robot 0 if
///   there is only one) over time with the moments marked (Fig. 6);
/// - `distances.svg`: the smallest inter-robot distance and obstacle
///   clearance against the collision thresholds;
/// - `deviation.svg`: the formation deviation over time;
/// - `run.gif`: an animation (at most about 200 frames) with lost robots
///   marked where they vanished from the trace.
///
/// With [`PlotOptions::png`] a PNG is written next to every SVG.
pub fn render_run(out_dir: &Path, opts: &PlotOptions) -> Result<Vec<PathBuf>, PlotError> {
    draw::init_font()?;
    let run = run::Run::load(out_dir)?;
    let dir = run::Run::plot_dir(out_dir);
    std::fs::create_dir_all(&dir).map_err(|source| PlotError::Write {
        path: dir.clone(),
        source,
    })?;
    let mut out = Vec::new();
    out.extend(draw::save(
        &figures::Trajectories::new(&run),
        &dir,
        "trajectories",
        opts.png,
    )?);
    out.extend(draw::save(&figures::Fpf::new(&run), &dir, "fpf", opts.png)?);
    if !run.model.obstacles.is_empty() {
        out.extend(draw::save(
            &figures::Passage::new(&run),
            &dir,
            "passage",
            opts.png,
        )?);
    }
    out.extend(draw::save(
        &figures::Forces::new(&run),
        &dir,
        "forces",
        opts.png,
    )?);
    out.extend(draw::save(
        &figures::Distances::new(&run),
        &dir,
        "distances",
        opts.png,
    )?);
    out.extend(draw::save(
        &figures::Deviation::new(&run),
        &dir,
        "deviation",
        opts.png,
    )?);
    out.push(figures::animation(&run, &dir.join("run.gif"))?);
    tracing::info!(dir = %dir.display(), files = out.len(), "plots written");
    Ok(out)
}
