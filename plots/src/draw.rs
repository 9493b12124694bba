//! Drawing helpers shared by the figures: the bundled font, saving one
//! figure as SVG (and PNG), equal-aspect views, legends, obstacles, stars,
//! the colour map.

use crate::PlotError;
use formation::obstacle::Obstacle;
use nalgebra::Vector2;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The font every figure's text is drawn with (DejaVu Sans).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the bundled font as plotters' `sans-serif` (once).
pub(crate) fn init_font() -> Result<(), PlotError> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

/// What plotters' drawing calls return.
pub(crate) type DrawResult<DB> =
    Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A drawing call's result carrying a value.
pub(crate) type DrawOut<DB, T> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A chart area and its legend panel.
pub(crate) type Areas<DB> = (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>);

/// A figure that can be drawn on any backend.
pub(crate) trait Figure {
    /// Canvas size in pixels.
    fn size(&self) -> (u32, u32);
    /// Draws the figure on `root` (already filled white).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

fn draw_err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// Writes `dir/stem.svg` (and `dir/stem.png` when `png`).
pub(crate) fn save(
    fig: &impl Figure,
    dir: &Path,
    stem: &str,
    png: bool,
) -> Result<Vec<PathBuf>, PlotError> {
    let mut out = Vec::new();
    let svg = dir.join(format!("{stem}.svg"));
    save_svg(fig, &svg)?;
    out.push(svg);
    if png {
        let p = dir.join(format!("{stem}.png"));
        save_png(fig, &p)?;
        out.push(p);
    }
    Ok(out)
}

fn write_err(path: &Path) -> impl FnOnce(std::io::Error) -> PlotError + '_ {
    |source| PlotError::Write {
        path: path.to_owned(),
        source,
    }
}

/// Writes one figure as SVG: drawn into memory, then written through a
/// fresh temporary file renamed over `path` (a symlink there is replaced,
/// never followed: `formation::output`).
pub(crate) fn save_svg(fig: &impl Figure, path: &Path) -> Result<(), PlotError> {
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, fig.size()).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        fig.draw(&root).map_err(|e| draw_err(path, e))?;
        root.present().map_err(|e| draw_err(path, e))?;
    }
    formation::output::write_atomic(path, text.as_bytes()).map_err(write_err(path))?;
    check_written(path)
}

/// Renders into a fresh temporary file next to `path` that `render` opens
/// by its path (plotters' bitmap backends write only to a path), then
/// renames it over `path`.
pub(crate) fn via_temp(
    path: &Path,
    render: impl FnOnce(&Path) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    let tmp = formation::output::AtomicFile::create(path).map_err(write_err(path))?;
    render(tmp.temp_path())?;
    tmp.commit().map_err(write_err(path))?;
    check_written(path)
}

/// Writes one figure as PNG (through [`via_temp`]).
pub(crate) fn save_png(fig: &impl Figure, path: &Path) -> Result<(), PlotError> {
    via_temp(path, |tmp| {
        let root = BitMapBackend::new(tmp, fig.size()).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        fig.draw(&root).map_err(|e| draw_err(path, e))?;
        root.present().map_err(|e| draw_err(path, e))
    })
}

/// The SVG backend reports write errors only on drop: check the file.
fn check_written(path: &Path) -> Result<(), PlotError> {
    match std::fs::metadata(path) {
        Ok(m) if m.len() > 0 => Ok(()),
        Ok(_) => Err(draw_err(path, "empty file written")),
        Err(source) => Err(PlotError::Write {
            path: path.to_owned(),
            source,
        }),
    }
}

/// Colours of the robots' paths (no red or green: those mark the starts and
/// finals).
pub(crate) const ROBOT_COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
    RGBColor(127, 127, 127),
];
/// Start positions.
pub(crate) const START: RGBColor = RGBColor(214, 39, 40);
/// Final positions.
pub(crate) const FINAL: RGBColor = RGBColor(44, 160, 44);
/// Obstacles.
pub(crate) const OBSTACLE: RGBColor = RGBColor(110, 110, 110);
/// The virtual agent.
pub(crate) const VA: RGBColor = RGBColor(20, 20, 20);
/// Infeasible design-map cells.
pub(crate) const INFEASIBLE: RGBColor = RGBColor(185, 185, 185);
/// Their hatching.
pub(crate) const HATCH: RGBColor = RGBColor(105, 105, 105);
/// The star's fill.
pub(crate) const STAR: RGBColor = RGBColor(255, 200, 0);

/// The colour of robot `i`.
pub(crate) fn robot_colour(i: usize) -> RGBColor {
    ROBOT_COLOURS[i % ROBOT_COLOURS.len()]
}

/// Text style of the given size.
pub(crate) fn font(size: f64) -> TextStyle<'static> {
    ("sans-serif", size).into_font().color(&BLACK)
}

/// Margins and label sizes of every chart (pixels).
pub(crate) const MARGIN: u32 = 12;
/// Room for the y axis' labels.
pub(crate) const Y_LABELS: u32 = 64;
/// Room for the x axis' labels.
pub(crate) const X_LABELS: u32 = 48;
/// Height of the title strip.
pub(crate) const TITLE: u32 = 34;
/// Width of the legend panel right of a spatial chart.
pub(crate) const LEGEND: u32 = 200;

/// An equal-aspect view of the plane: data ranges and the plotting area
/// size in pixels, with the same metres per pixel on both axes.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct View {
    pub x: Range<f64>,
    pub y: Range<f64>,
    /// Plotting area width (px).
    pub pw: u32,
    /// Plotting area height (px).
    pub ph: u32,
}

impl View {
    /// The smallest equal-aspect view of the points padded by `pad` metres
    /// that fits `max_w` x `max_h` pixels, at least `min_w` x `min_h`.
    pub(crate) fn fit(
        points: impl IntoIterator<Item = Vector2<f64>>,
        pad: f64,
        (max_w, max_h): (u32, u32),
        (min_w, min_h): (u32, u32),
    ) -> View {
        let mut lo = Vector2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vector2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for p in points {
            if p.x.is_finite() && p.y.is_finite() {
                lo = lo.inf(&p);
                hi = hi.sup(&p);
            }
        }
        if !lo.x.is_finite() {
            lo = Vector2::new(-1.0, -1.0);
            hi = Vector2::new(1.0, 1.0);
        }
        let (cx, cy) = (0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y));
        let xr = (hi.x - lo.x + 2.0 * pad).max(1e-3);
        let yr = (hi.y - lo.y + 2.0 * pad).max(1e-3);
        // Pixels per metre: as large as fits.
        let s = (f64::from(max_w) / xr).min(f64::from(max_h) / yr);
        let pw = ((xr * s).round() as u32).clamp(min_w.min(max_w), max_w);
        let ph = ((yr * s).round() as u32).clamp(min_h.min(max_h), max_h);
        let (hx, hy) = (0.5 * f64::from(pw) / s, 0.5 * f64::from(ph) / s);
        View {
            x: cx - hx..cx + hx,
            y: cy - hy..cy + hy,
            pw,
            ph,
        }
    }

    /// Pixels per metre.
    pub(crate) fn scale(&self) -> f64 {
        f64::from(self.pw) / (self.x.end - self.x.start)
    }

    /// Canvas size of a titled chart of this view with a legend panel.
    pub(crate) fn canvas(&self, legend: bool) -> (u32, u32) {
        (
            self.pw + 2 * MARGIN + Y_LABELS + if legend { LEGEND } else { 0 },
            self.ph + 2 * MARGIN + X_LABELS + TITLE,
        )
    }

    /// Whether a point is inside the view.
    pub(crate) fn contains(&self, p: Vector2<f64>) -> bool {
        self.x.contains(&p.x) && self.y.contains(&p.y)
    }
}

/// Splits a canvas into its title strip (drawn), the chart area and the
/// legend panel.
pub(crate) fn layout<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    legend: bool,
) -> DrawOut<DB, Areas<DB>> {
    let (top, rest) = root.split_vertically(TITLE);
    let (w, _) = top.dim_in_pixel();
    top.draw(&Text::new(
        title.to_owned(),
        (w as i32 / 2, 9),
        font(19.0).pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Top,
        )),
    ))?;
    let (rw, _) = rest.dim_in_pixel();
    if legend {
        let (chart, panel) = rest.split_horizontally(rw.saturating_sub(LEGEND));
        Ok((chart, panel))
    } else {
        let (chart, panel) = rest.split_horizontally(rw);
        Ok((chart, panel))
    }
}

/// An equal-aspect cartesian chart of a view on an area laid out by [`layout`].
pub(crate) fn spatial_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    view: &View,
) -> DrawOut<DB, ChartContext<'a, DB, Xy>> {
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN)
        .x_label_area_size(X_LABELS)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(view.x.clone(), view.y.clone())?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(font(13.0))
        .axis_desc_style(font(15.0))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()?;
    Ok(chart)
}

/// The same chart without the fine grid (animation frames: fewer colours).
pub(crate) fn spatial_chart_plain<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    view: &View,
) -> Result<ChartContext<'a, DB, Xy>, DrawingAreaErrorKind<DB::ErrorType>> {
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN)
        .x_label_area_size(X_LABELS)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(view.x.clone(), view.y.clone())?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(font(13.0))
        .axis_desc_style(font(15.0))
        .light_line_style(TRANSPARENT)
        .bold_line_style(RGBColor(225, 225, 225))
        .draw()?;
    Ok(chart)
}

/// `c` blended towards white by `f` in [0, 1].
pub(crate) fn lighter(c: RGBColor, f: f64) -> RGBColor {
    let m = |v: u8| (f64::from(v) + f * (255.0 - f64::from(v))).round() as u8;
    RGBColor(m(c.0), m(c.1), m(c.2))
}

/// A legend entry's symbol.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Mark {
    /// A line.
    Line(RGBColor, u32),
    /// A dashed line.
    Dashed(RGBColor),
    /// A filled dot.
    Dot(RGBColor),
    /// An open circle.
    Ring(RGBColor),
    /// The virtual agent's star.
    Star,
    /// A filled box.
    Box(RGBColor),
    /// A cross.
    Cross(RGBColor),
    /// A dashed line of the given dash and gap (pixels) and width.
    Dash(RGBColor, u32, u32, u32),
    /// A small filled diamond (route gates).
    Diamond(RGBColor),
    /// No symbol (text only, on its own line).
    Blank,
    /// A white contour line on a dark box.
    Contour,
    /// A grey hatched box (infeasible cells).
    Hatched,
    /// No mark: the text goes on the entry above.
    None,
}

/// Draws legend entries top-down in a panel.
pub(crate) fn legend<DB: DrawingBackend>(
    panel: &DrawingArea<DB, Shift>,
    entries: &[(Mark, String)],
) -> DrawResult<DB> {
    let x0 = 8;
    let mut y = MARGIN as i32 + 8;
    for (mark, text) in entries {
        let c = (x0 + 14, y);
        match *mark {
            Mark::Line(col, w) => panel.draw(&PathElement::new(
                vec![(x0, y), (x0 + 28, y)],
                col.stroke_width(w),
            ))?,
            Mark::Dashed(col) => {
                if col == WHITE {
                    // A white line is drawn over the colour map: show it on
                    // the map's dark end, as it appears.
                    panel.draw(&Rectangle::new(
                        [(x0 - 3, y - 6), (x0 + 30, y + 6)],
                        colour_map(0.0).filled(),
                    ))?;
                }
                for k in 0..3 {
                    panel.draw(&PathElement::new(
                        vec![(x0 + 11 * k, y), (x0 + 11 * k + 6, y)],
                        col.stroke_width(2),
                    ))?
                }
            }
            Mark::Dot(col) => panel.draw(&Circle::new(c, 5, col.filled()))?,
            Mark::Ring(col) => panel.draw(&Circle::new(c, 5, col.stroke_width(2)))?,
            Mark::Star => draw_star_px(panel, c, 9.0)?,
            Mark::Box(col) => panel.draw(&Rectangle::new(
                [(x0 + 4, y - 7), (x0 + 24, y + 7)],
                col.filled(),
            ))?,
            Mark::Cross(col) => panel.draw(&Cross::new(c, 6, col.stroke_width(3)))?,
            Mark::Dash(col, dash, gap, w) => {
                let (dash, gap) = (dash.max(1) as i32, gap as i32);
                let mut x = x0;
                while x < x0 + 28 {
                    let end = (x + dash).min(x0 + 28);
                    panel.draw(&PathElement::new(
                        vec![(x, y), (end, y)],
                        col.stroke_width(w),
                    ))?;
                    x = end + gap;
                }
            }
            Mark::Diamond(col) => panel.draw(&Polygon::new(diamond_points(c, 6), col.filled()))?,
            Mark::Blank => {}
            Mark::Contour => {
                panel.draw(&Rectangle::new(
                    [(x0, y - 8), (x0 + 28, y + 8)],
                    colour_map(0.2).filled(),
                ))?;
                panel.draw(&PathElement::new(
                    vec![(x0 + 2, y), (x0 + 26, y)],
                    WHITE.stroke_width(2),
                ))?
            }
            Mark::Hatched => {
                panel.draw(&Rectangle::new(
                    [(x0, y - 8), (x0 + 28, y + 8)],
                    INFEASIBLE.filled(),
                ))?;
                for k in 0..4 {
                    panel.draw(&PathElement::new(
                        vec![(x0 + 7 * k, y + 8), (x0 + 7 * k + 7, y - 8)],
                        HATCH.stroke_width(1),
                    ))?;
                }
            }
            Mark::None => y -= 8,
        }
        panel.draw(&Text::new(text.clone(), (x0 + 36, y - 8), font(14.0)))?;
        y += 24;
    }
    Ok(())
}

/// The vertices of a five-pointed star of outer radius `r` (pixels) around `c`.
fn star_points(c: (i32, i32), r: f64) -> Vec<(i32, i32)> {
    (0..10)
        .map(|k| {
            let a = std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 5.0;
            let rr = if k % 2 == 0 { r } else { 0.42 * r };
            (
                c.0 + (rr * a.cos()).round() as i32,
                c.1 - (rr * a.sin()).round() as i32,
            )
        })
        .collect()
}

/// The corners of a diamond of half-diagonal `r` pixels around `c`.
fn diamond_points(c: (i32, i32), r: i32) -> Vec<(i32, i32)> {
    vec![
        (c.0, c.1 - r),
        (c.0 + r, c.1),
        (c.0, c.1 + r),
        (c.0 - r, c.1),
    ]
}

/// Draws a filled diamond of half-diagonal `r` pixels with a white rim at
/// `c` (data coordinates) if it is inside the view.
pub(crate) fn draw_diamond<DB: DrawingBackend>(
    area: &DrawingArea<DB, Xy>,
    view: &View,
    c: (f64, f64),
    r: i32,
    col: RGBColor,
) -> DrawResult<DB> {
    if !view.contains(Vector2::new(c.0, c.1)) {
        return Ok(());
    }
    let pts = diamond_points((0, 0), r);
    let mut closed = pts.clone();
    closed.push(pts[0]);
    area.draw(
        &(EmptyElement::at(c)
            + Polygon::new(pts, col.filled())
            + PathElement::new(closed, WHITE.stroke_width(1))),
    )
}

/// Clips a polyline to an axis-aligned box (Liang-Barsky on every
/// segment): the runs of it inside the box.
pub(crate) fn clip_polyline(
    line: &[(f64, f64)],
    x: &Range<f64>,
    y: &Range<f64>,
) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let close =
        |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-12;
    for w in line.windows(2) {
        let (a, b) = (w[0], w[1]);
        let d = (b.0 - a.0, b.1 - a.1);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let mut inside = true;
        for (p, q) in [
            (-d.0, a.0 - x.start),
            (d.0, x.end - a.0),
            (-d.1, a.1 - y.start),
            (d.1, y.end - a.1),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    inside = false;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
        if !inside || t0 > t1 {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        let s = (a.0 + t0 * d.0, a.1 + t0 * d.1);
        let e = (a.0 + t1 * d.0, a.1 + t1 * d.1);
        if cur.last().is_some_and(|&l| close(l, s)) {
            cur.push(e);
        } else {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            cur.extend([s, e]);
        }
        if t1 < 1.0 {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out.retain(|r| r.len() >= 2);
    out
}

/// Draws a dashed polyline clipped to the view.
pub(crate) fn dashed_clipped<DB: DrawingBackend>(
    area: &DrawingArea<DB, Xy>,
    view: &View,
    (points, dash, gap, style): (Vec<(f64, f64)>, u32, u32, ShapeStyle),
) -> DrawResult<DB> {
    for run in clip_polyline(&points, &view.x, &view.y) {
        dashed(area, (run, dash, gap, style))?;
    }
    Ok(())
}

/// Plotters' f64 x f64 cartesian coordinates.
pub(crate) type Xy =
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>;

/// Draws the virtual agent's star of outer radius `r` pixels at `c` (data
/// coordinates).
pub(crate) fn draw_star<DB: DrawingBackend>(
    area: &DrawingArea<DB, Xy>,
    c: (f64, f64),
    r: f64,
) -> DrawResult<DB> {
    let pts = star_points((0, 0), r);
    let mut closed = pts.clone();
    closed.push(pts[0]);
    area.draw(
        &(EmptyElement::at(c)
            + Polygon::new(pts, STAR.filled())
            + PathElement::new(closed, VA.stroke_width(1))),
    )
}

/// Draws a star in pixel coordinates (legends).
fn draw_star_px<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    c: (i32, i32),
    r: f64,
) -> DrawResult<DB> {
    let pts = star_points(c, r);
    let mut closed = pts.clone();
    closed.push(pts[0]);
    area.draw(&Polygon::new(pts, STAR.filled()))?;
    area.draw(&PathElement::new(closed, VA.stroke_width(1)))
}

/// Clips a polygon to an axis-aligned box (Sutherland-Hodgman).
pub(crate) fn clip_polygon(poly: &[(f64, f64)], x: &Range<f64>, y: &Range<f64>) -> Vec<(f64, f64)> {
    type Inside = fn(&(f64, f64), f64) -> bool;
    let edges: [(Inside, f64, bool); 4] = [
        (|p, v| p.0 >= v, x.start, true),
        (|p, v| p.0 <= v, x.end, true),
        (|p, v| p.1 >= v, y.start, false),
        (|p, v| p.1 <= v, y.end, false),
    ];
    let mut out: Vec<(f64, f64)> = poly.to_vec();
    for (inside, v, vertical) in edges {
        let input = std::mem::take(&mut out);
        let n = input.len();
        for k in 0..n {
            let cur = input[k];
            let prev = input[(k + n - 1) % n];
            let cross = |a: (f64, f64), b: (f64, f64)| -> (f64, f64) {
                if vertical {
                    let t = (v - a.0) / (b.0 - a.0);
                    (v, a.1 + t * (b.1 - a.1))
                } else {
                    let t = (v - a.1) / (b.1 - a.1);
                    (a.0 + t * (b.0 - a.0), v)
                }
            };
            match (inside(&cur, v), inside(&prev, v)) {
                (true, true) => out.push(cur),
                (true, false) => {
                    out.push(cross(prev, cur));
                    out.push(cur);
                }
                (false, true) => out.push(cross(prev, cur)),
                (false, false) => {}
            }
        }
    }
    out
}

/// Draws the obstacles clipped to the view: polygons filled, segments as
/// thick lines, points as dots.
pub(crate) fn draw_obstacles<DB: DrawingBackend>(
    area: &DrawingArea<DB, Xy>,
    obstacles: &[Obstacle],
    view: &View,
) -> DrawResult<DB> {
    for o in obstacles.iter().flat_map(Obstacle::primitives) {
        match &o {
            // Not among the primitives: drawn as its two polygons.
            Obstacle::Passage { .. } => {}
            Obstacle::Polygon { vertices } => {
                let pts: Vec<(f64, f64)> = vertices.iter().map(|v| (v[0], v[1])).collect();
                let c = clip_polygon(&pts, &view.x, &view.y);
                if c.len() >= 3 {
                    area.draw(&Polygon::new(c.clone(), OBSTACLE.mix(0.75).filled()))?;
                    let mut closed = c.clone();
                    closed.push(c[0]);
                    area.draw(&PathElement::new(closed, OBSTACLE.stroke_width(1)))?;
                }
            }
            Obstacle::Segment { a, b } => {
                // A segment is a degenerate polygon: clip it as one.
                let c = clip_polygon(&[(a[0], a[1]), (b[0], b[1])], &view.x, &view.y);
                if c.len() >= 2 {
                    area.draw(&PathElement::new(c, OBSTACLE.stroke_width(4)))?;
                }
            }
            Obstacle::Point { at } => {
                if view.contains(Vector2::new(at[0], at[1])) {
                    area.draw(&Circle::new((at[0], at[1]), 4, OBSTACLE.filled()))?;
                }
            }
        }
    }
    Ok(())
}

/// The legend entries of the obstacles present.
pub(crate) fn obstacle_legend(obstacles: &[Obstacle]) -> Vec<(Mark, String)> {
    let mut out = Vec::new();
    if obstacles
        .iter()
        .any(|o| matches!(o, Obstacle::Polygon { .. } | Obstacle::Passage { .. }))
    {
        out.push((Mark::Box(OBSTACLE), "obstacle".to_owned()));
    }
    if obstacles
        .iter()
        .any(|o| matches!(o, Obstacle::Segment { .. }))
    {
        out.push((Mark::Line(OBSTACLE, 4), "wall segment".to_owned()));
    }
    if obstacles
        .iter()
        .any(|o| matches!(o, Obstacle::Point { .. }))
    {
        out.push((Mark::Dot(OBSTACLE), "point obstacle".to_owned()));
    }
    out
}

/// A perceptual colour map (viridis, by its anchor colours) at `t` in [0, 1].
pub(crate) fn colour_map(t: f64) -> RGBColor {
    const ANCHORS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (ANCHORS.len() - 1) as f64;
    let i = (x.floor() as usize).min(ANCHORS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    let mix = |p: u8, q: u8| (f64::from(p) + f * (f64::from(q) - f64::from(p))).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Draws a vertical colour bar for values `lo..hi` in a panel region.
pub(crate) fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    lo: f64,
    hi: f64,
    label: &str,
    log: bool,
) -> DrawResult<DB> {
    if log && lo > 0.0 && hi > lo {
        return colour_bar_log(area, lo, hi, label);
    }
    let (lo, hi) = if hi > lo {
        (lo, hi)
    } else {
        (lo - 0.5, lo + 0.5)
    };
    let mut chart = ChartBuilder::on(area)
        .margin_top(MARGIN + 6)
        .margin_bottom(MARGIN + X_LABELS)
        .margin_left(10)
        .margin_right(10)
        .y_label_area_size(54)
        .caption(label, font(14.0))
        .build_cartesian_2d(0.0..1.0, lo..hi)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .disable_y_mesh()
        .label_style(font(12.0))
        .y_labels(8)
        .draw()?;
    let n = 100;
    chart.draw_series((0..n).map(|k| {
        let a = lo + (hi - lo) * k as f64 / n as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / n as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            colour_map((k as f64 + 0.5) / n as f64).filled(),
        )
    }))?;
    Ok(())
}

/// Draws a dashed polyline (dash and gap in pixels).
pub(crate) fn dashed<DB: DrawingBackend>(
    area: &DrawingArea<DB, Xy>,
    (points, dash, gap, style): (Vec<(f64, f64)>, u32, u32, ShapeStyle),
) -> DrawResult<DB> {
    for e in DashedLineSeries::new(points, dash, gap, style) {
        area.draw(&e)?;
    }
    Ok(())
}

/// A colour bar on a logarithmic scale (`0 < lo < hi`).
fn colour_bar_log<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    lo: f64,
    hi: f64,
    label: &str,
) -> DrawResult<DB> {
    let mut chart = ChartBuilder::on(area)
        .margin_top(MARGIN + 6)
        .margin_bottom(MARGIN + X_LABELS)
        .margin_left(10)
        .margin_right(10)
        .y_label_area_size(54)
        .caption(label, font(14.0))
        .build_cartesian_2d(0.0..1.0, lo.ln()..hi.ln())?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .disable_y_mesh()
        .label_style(font(12.0))
        .y_labels(10)
        .y_label_formatter(&|v| format!("{:.2}", v.exp()))
        .draw()?;
    let n = 100;
    let (la, lb) = (lo.ln(), hi.ln());
    for k in 0..n {
        let a = la + (lb - la) * k as f64 / n as f64;
        let b = la + (lb - la) * (k + 1) as f64 / n as f64;
        chart.plotting_area().draw(&Rectangle::new(
            [(0.0, a), (1.0, b)],
            colour_map((k as f64 + 0.5) / n as f64).filled(),
        ))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polylines_are_clipped_to_the_box() {
        let (x, y) = (0.0..1.0, 0.0..1.0);
        // Inside: unchanged.
        let inside = [(0.1, 0.1), (0.5, 0.5), (0.9, 0.2)];
        assert_eq!(clip_polyline(&inside, &x, &y), vec![inside.to_vec()]);
        // Leaves and comes back: two runs, cut at the border.
        let out = clip_polyline(&[(0.5, 0.5), (0.5, 2.0), (0.8, 2.0), (0.8, 0.5)], &x, &y);
        assert_eq!(
            out,
            vec![vec![(0.5, 0.5), (0.5, 1.0)], vec![(0.8, 1.0), (0.8, 0.5)]]
        );
        // Crosses the box without a vertex in it.
        let out = clip_polyline(&[(-1.0, 0.5), (2.0, 0.5)], &x, &y);
        assert_eq!(out, vec![vec![(0.0, 0.5), (1.0, 0.5)]]);
        // Entirely outside.
        assert!(clip_polyline(&[(2.0, 2.0), (3.0, 3.0)], &x, &y).is_empty());
    }
}
