//! A sweep's figures: heat maps of the success rate and of the time to
//! goal over two varied paths (one panel per value of a third), and the
//! distribution of the closest approaches.

use crate::draw::{self, font, DrawResult, Figure, Xy};
use crate::PlotError;
use formation::sweep::{Row, Verdict};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// The distinct values of one varied path, in ascending order (numbers)
/// or in order of appearance (anything else).
#[derive(Debug, Clone)]
struct Axis {
    path: String,
    values: Vec<serde_json::Value>,
}

impl Axis {
    fn of(path: &str, rows: &[Row]) -> Axis {
        let mut values: Vec<serde_json::Value> = Vec::new();
        for r in rows {
            if let Some(v) = value(r, path) {
                if !values.contains(v) {
                    values.push(v.clone());
                }
            }
        }
        if values.iter().all(|v| v.is_number()) {
            values.sort_by(|a, b| {
                let f = |v: &serde_json::Value| v.as_f64().unwrap_or(0.0);
                f(a).total_cmp(&f(b))
            });
        }
        Axis {
            path: path.to_owned(),
            values,
        }
    }

    fn index(&self, r: &Row) -> Option<usize> {
        let v = value(r, &self.path)?;
        self.values.iter().position(|x| x == v)
    }

    fn label(&self, k: usize) -> String {
        match &self.values[k] {
            serde_json::Value::String(s) => s.clone(),
            v => v.to_string(),
        }
    }
}

fn value<'a>(r: &'a Row, path: &str) -> Option<&'a serde_json::Value> {
    r.values.iter().find(|(p, _)| p == path).map(|(_, v)| v)
}

/// What a heat map shows in each cell.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Measure {
    SuccessRate,
    TimeToGoal,
}

/// A cell's value (`None`: no run, or none with the figure) and its runs.
type Cell = (Option<f64>, usize);

/// One heat map: `cells[facet][x][y]` is the value over the runs there
/// (`None`: no run, or none with the figure), with the runs' count.
struct HeatMap {
    measure: Measure,
    x: Axis,
    y: Axis,
    facet: Option<Axis>,
    cells: Vec<Vec<Vec<Cell>>>,
    pooled: Vec<String>,
    /// The varied paths with one value, `path = value`.
    fixed: Vec<String>,
    lo: f64,
    hi: f64,
}

impl HeatMap {
    fn new(rows: &[Row], x: &str, y: &str, measure: Measure) -> HeatMap {
        let (others, fixed): (Vec<Axis>, Vec<Axis>) = rows
            .first()
            .map(|r| r.values.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>())
            .unwrap_or_default()
            .into_iter()
            .filter(|p| p != x && p != y)
            .map(|p| Axis::of(&p, rows))
            .partition(|a| a.values.len() > 1);
        let facet = others.first().cloned();
        let (x, y) = (Axis::of(x, rows), Axis::of(y, rows));
        let nf = facet.as_ref().map_or(1, |f| f.values.len());
        let mut runs = vec![vec![vec![Vec::new(); y.values.len()]; x.values.len()]; nf];
        for r in rows {
            let f = facet.as_ref().map_or(Some(0), |f| f.index(r));
            if let (Some(f), Some(i), Some(j)) = (f, x.index(r), y.index(r)) {
                runs[f][i][j].push(r);
            }
        }
        let cells: Vec<Vec<Vec<Cell>>> = runs
            .iter()
            .map(|col| {
                col.iter()
                    .map(|c| c.iter().map(|rs| (measure.of(rs), rs.len())).collect())
                    .collect()
            })
            .collect();
        let (lo, hi) = match measure {
            Measure::SuccessRate => (0.0, 1.0),
            Measure::TimeToGoal => cells
                .iter()
                .flatten()
                .flatten()
                .filter_map(|c| c.0)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(v), b.max(v))
                }),
        };
        HeatMap {
            measure,
            x,
            y,
            facet,
            cells,
            pooled: others.into_iter().skip(1).map(|a| a.path).collect(),
            fixed: fixed
                .iter()
                .map(|a| format!("{} = {}", a.path, a.label(0)))
                .collect(),
            lo,
            hi,
        }
    }

    fn title(&self) -> String {
        let what = match self.measure {
            Measure::SuccessRate => "Success rate (reached, no collision)",
            Measure::TimeToGoal => "Median time to goal (s) of the runs that reached it",
        };
        let mut t = what.to_owned();
        if !self.fixed.is_empty() {
            t += &format!(" ({})", self.fixed.join(", "));
        }
        if !self.pooled.is_empty() {
            t += &format!("; pooled over {}", self.pooled.join(", "));
        }
        t
    }

    fn panel<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, f: usize) -> DrawResult<DB> {
        let (nx, ny) = (self.x.values.len(), self.y.values.len());
        let caption = self
            .facet
            .as_ref()
            .map(|a| format!("{} = {}", a.path, a.label(f)))
            .unwrap_or_default();
        let mut chart = ChartBuilder::on(area)
            .margin(draw::MARGIN)
            .caption(caption, font(14.0))
            .x_label_area_size(draw::X_LABELS)
            .y_label_area_size(draw::Y_LABELS)
            .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)?;
        let xl = |v: &f64| label_at(&self.x, *v);
        let yl = |v: &f64| label_at(&self.y, *v);
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(nx + 1)
            .y_labels(ny + 1)
            .x_label_formatter(&xl)
            .y_label_formatter(&yl)
            .x_desc(self.x.path.as_str())
            .y_desc(self.y.path.as_str())
            .label_style(font(12.0))
            .axis_desc_style(font(14.0))
            .draw()?;
        let plot: &DrawingArea<DB, Xy> = chart.plotting_area();
        for (i, col) in self.cells[f].iter().enumerate() {
            for (j, &(v, n)) in col.iter().enumerate() {
                self.cell(plot, (i as f64, j as f64), v, n)?;
            }
        }
        Ok(())
    }

    fn cell<DB: DrawingBackend>(
        &self,
        plot: &DrawingArea<DB, Xy>,
        (x, y): (f64, f64),
        v: Option<f64>,
        n: usize,
    ) -> DrawResult<DB> {
        let (a, b) = ((x - 0.5, y - 0.5), (x + 0.5, y + 0.5));
        let span = if self.hi > self.lo {
            self.hi - self.lo
        } else {
            1.0
        };
        let (fill, text) = match v {
            Some(v) => {
                let t = (v - self.lo) / span;
                let label = match self.measure {
                    Measure::SuccessRate => format!("{v:.2}"),
                    Measure::TimeToGoal => format!("{v:.0}"),
                };
                (draw::colour_map(t), label)
            }
            None if n == 0 => (draw::INFEASIBLE, String::new()),
            None => (draw::INFEASIBLE, "-".to_owned()),
        };
        plot.draw(&Rectangle::new([a, b], fill.filled()))?;
        plot.draw(&Rectangle::new([a, b], WHITE.stroke_width(1)))?;
        let dark = v.is_some_and(|v| (v - self.lo) / span < 0.6);
        let colour = if dark { WHITE } else { BLACK };
        let style = font(12.0)
            .color(&colour)
            .pos(Pos::new(HPos::Center, VPos::Center));
        plot.draw(&Text::new(text, (x, y), style))
    }
}

/// The label of the axis value at tick `v` (none between values).
fn label_at(axis: &Axis, v: f64) -> String {
    let k = v.round();
    if (v - k).abs() > 1e-6 || k < 0.0 || k as usize >= axis.values.len() {
        return String::new();
    }
    axis.label(k as usize)
}

impl Measure {
    /// The cell's value over its runs.
    fn of(&self, runs: &[&Row]) -> Option<f64> {
        if runs.is_empty() {
            return None;
        }
        match self {
            Measure::SuccessRate => {
                let ok = runs
                    .iter()
                    .filter(|r| r.verdict == Verdict::Reached)
                    .count();
                let invalid = runs.iter().all(|r| r.verdict == Verdict::Invalid);
                (!invalid).then(|| ok as f64 / runs.len() as f64)
            }
            Measure::TimeToGoal => {
                let ts: Vec<f64> = runs
                    .iter()
                    .filter(|r| r.verdict == Verdict::Reached)
                    .filter_map(|r| r.time_to_goal_s)
                    .collect();
                formation::sweep::summary::Spread::of(ts, false).median
            }
        }
    }
}

const PANEL: (u32, u32) = (420, 380);
const BAR: u32 = 120;
const MIN_WIDTH: u32 = 900;

impl Figure for HeatMap {
    fn size(&self) -> (u32, u32) {
        let nf = self.cells.len().min(4) as u32;
        let rows = (self.cells.len() as u32).div_ceil(4);
        // Wide enough for the title over a single panel.
        (
            (PANEL.0 * nf + BAR).max(MIN_WIDTH),
            PANEL.1 * rows + draw::TITLE,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (w, _) = self.size();
        let (top, rest) = root.split_vertically(draw::TITLE);
        top.draw(&Text::new(
            self.title(),
            (w as i32 / 2, 9),
            font(17.0).pos(Pos::new(HPos::Center, VPos::Top)),
        ))?;
        let (maps, bar) = rest.split_horizontally(w - BAR);
        let n = self.cells.len();
        let (cols, rows) = (n.min(4), n.div_ceil(4));
        for (f, area) in maps.split_evenly((rows, cols)).iter().enumerate().take(n) {
            self.panel(area, f)?;
        }
        let label = match self.measure {
            Measure::SuccessRate => "success rate",
            Measure::TimeToGoal => "time to goal (s)",
        };
        if self.lo <= self.hi {
            draw::colour_bar(&bar, self.lo, self.hi, label, false)?;
        }
        Ok(())
    }
}

/// The share of finished runs whose closest approach is at most `d`, for
/// robot-robot distance and robot-obstacle clearance.
struct ClosestCdf {
    robot: Vec<f64>,
    obstacle: Vec<f64>,
}

impl ClosestCdf {
    fn new(rows: &[Row]) -> ClosestCdf {
        let sorted = |f: &dyn Fn(&Row) -> Option<f64>| {
            let mut v: Vec<f64> = rows
                .iter()
                .filter_map(f)
                .filter(|x| x.is_finite())
                .collect();
            v.sort_by(f64::total_cmp);
            v
        };
        ClosestCdf {
            robot: sorted(&|r| r.min_robot_distance),
            obstacle: sorted(&|r| r.min_obstacle_clearance),
        }
    }
}

impl Figure for ClosestCdf {
    fn size(&self) -> (u32, u32) {
        (720, 460)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let all = self.robot.iter().chain(&self.obstacle);
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
        let (lo, hi) = if lo < hi {
            (lo.min(0.0), hi)
        } else {
            (0.0, 1.0)
        };
        let mut chart = ChartBuilder::on(root)
            .margin(draw::MARGIN)
            .margin_right(24)
            .caption("Closest approach over each run: CDF", font(17.0))
            .x_label_area_size(draw::X_LABELS)
            .y_label_area_size(draw::Y_LABELS)
            .build_cartesian_2d(lo..hi * 1.02, 0.0..1.0)?;
        chart
            .configure_mesh()
            .x_desc("closest approach (m)")
            .y_desc("share of runs at or below")
            .label_style(font(12.0))
            .axis_desc_style(font(14.0))
            .draw()?;
        let series = [
            (
                &self.robot,
                draw::robot_colour(0),
                "robot-robot centre distance",
            ),
            (
                &self.obstacle,
                draw::robot_colour(1),
                "robot-obstacle clearance",
            ),
        ];
        for (xs, colour, name) in series {
            let n = xs.len() as f64;
            let steps: Vec<(f64, f64)> = xs
                .iter()
                .enumerate()
                .flat_map(|(k, &x)| [(x, k as f64 / n), (x, (k + 1) as f64 / n)])
                .collect();
            chart
                .draw_series(LineSeries::new(steps, colour.stroke_width(2)))?
                .label(format!("{name} ({} runs)", xs.len()))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(font(12.0))
            .draw()?;
        Ok(())
    }
}

/// Draws a sweep's figures into `dir` (created if missing), SVG and PNG:
/// `success_rate`, `time_to_goal` (over `x` and `y`, a panel per value of
/// the first other varied path, any further ones pooled) and
/// `closest_approach_cdf`. Returns the files written.
pub fn sweep_plots(dir: &Path, rows: &[Row], x: &str, y: &str) -> Result<Vec<PathBuf>, PlotError> {
    let varied: Vec<&str> = rows
        .first()
        .map(|r| r.values.iter().map(|(p, _)| p.as_str()).collect())
        .unwrap_or_default();
    for (name, p) in [("--plot X", x), ("--plot Y", y)] {
        if !varied.contains(&p) {
            return Err(PlotError::Invalid {
                name: if name.ends_with('X') {
                    "--plot X"
                } else {
                    "--plot Y"
                },
                message: format!(
                    "`{p}` is not a varied path; give two of: {}",
                    varied.join(", ")
                ),
            });
        }
    }
    if x == y {
        return Err(PlotError::Invalid {
            name: "--plot",
            message: format!("X and Y are both `{x}`; give two different varied paths"),
        });
    }
    draw::init_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Write {
        path: dir.to_owned(),
        source,
    })?;
    let mut out = Vec::new();
    for (m, stem) in [
        (Measure::SuccessRate, "success_rate"),
        (Measure::TimeToGoal, "time_to_goal"),
    ] {
        out.extend(draw::save(&HeatMap::new(rows, x, y, m), dir, stem, true)?);
    }
    out.extend(draw::save(
        &ClosestCdf::new(rows),
        dir,
        "closest_approach_cdf",
        true,
    )?);
    Ok(out)
}
