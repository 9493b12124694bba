//! The figures of one run.

use crate::draw::{self, font, DrawOut, DrawResult, Figure, Mark, View, Xy};
use crate::run::{Replan, Run};
use crate::PlotError;
use nalgebra::Vector2;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// At most this many points per time series or path in a vector figure.
const MAX_POINTS: usize = 3000;
/// At most this many frames in the animation.
const MAX_FRAMES: usize = 120;
/// Colours of the moments I..V.
const MOMENT_COLOURS: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(44, 160, 44),
];
/// Names of the moments.
const MOMENT_NAMES: [&str; 5] = ["I", "II", "III", "IV", "V"];
/// What the moments are.
const MOMENT_WHAT: [&str; 5] = ["before", "approaching", "squeezing", "leaving", "re-formed"];

/// The virtual agent's first planned route and its gates.
const ROUTE: RGBColor = RGBColor(0, 128, 128);
/// Dash and gap (px) of the first plan.
const ROUTE_DASH: (u32, u32) = (12, 6);
/// Colours of the replanned routes, in turn.
const REPLAN_COLOURS: [RGBColor; 3] = [
    RGBColor(200, 30, 140),
    RGBColor(225, 150, 0),
    RGBColor(90, 60, 200),
];
/// Dash and gap (px) of a replanned route.
const REPLAN_DASH: (u32, u32) = (4, 4);
/// Stalled robots' crosses.
const STALL: RGBColor = RGBColor(130, 0, 0);
/// At most this many replans get a legend entry of their own.
const MAX_REPLAN_ENTRIES: usize = 4;

fn replan_colour(i: usize) -> RGBColor {
    REPLAN_COLOURS[i % REPLAN_COLOURS.len()]
}

fn path_of(v: &[Vector2<f64>]) -> Vec<(f64, f64)> {
    v.iter().map(|&w| p(w)).collect()
}

/// Draws the first planned route (dashed) and the replans `show` accepts
/// (dashed in their own colours, from where the agent replanned on), and
/// returns their legend entries (with the gates' of [`draw_gates`]);
/// `note` gives an optional continuation line of a replan's entry.
/// Nothing without a route.
fn draw_route<DB: DrawingBackend>(
    plot: &DrawingArea<DB, Xy>,
    view: &View,
    run: &Run,
    show: &dyn Fn(&Replan) -> bool,
    note: &dyn Fn(&Replan) -> Option<String>,
) -> DrawOut<DB, Vec<(Mark, String)>> {
    let Some(route) = &run.route else {
        return Ok(Vec::new());
    };
    let mut entries = Vec::new();
    let (dash, gap) = ROUTE_DASH;
    if route.waypoints.len() >= 2 {
        let style = ROUTE.mix(0.9).stroke_width(3);
        draw::dashed_clipped(plot, view, (path_of(&route.waypoints), dash, gap, style))?;
        entries.push((Mark::Dash(ROUTE, dash, gap, 3), "route".to_owned()));
    }
    if route.gate_points().next().is_some() {
        entries.push((Mark::Diamond(ROUTE), "route gate".to_owned()));
    }
    let shown: Vec<(usize, &Replan)> = route
        .replans
        .iter()
        .enumerate()
        .filter(|(_, r)| show(r))
        .collect();
    let (dash, gap) = REPLAN_DASH;
    for (n, &(i, r)) in shown.iter().enumerate() {
        let col = replan_colour(i);
        if r.waypoints.len() >= 2 {
            let style = col.stroke_width(2);
            draw::dashed_clipped(plot, view, (path_of(&r.waypoints), dash, gap, style))?;
        }
        let listed = shown.len() <= MAX_REPLAN_ENTRIES || n + 1 < MAX_REPLAN_ENTRIES;
        if !listed {
            continue;
        }
        let text = format!("replan at t = {:.1} s", r.tick as f64 * run.dt);
        if r.waypoints.len() >= 2 {
            entries.push((Mark::Dash(col, dash, gap, 2), text));
        } else {
            entries.push((Mark::Blank, format!("{text}:")));
            entries.push((Mark::None, "none found, route kept".to_owned()));
        }
        if let Some(note) = note(r) {
            entries.push((Mark::None, note));
        }
    }
    if shown.len() > MAX_REPLAN_ENTRIES {
        let more = shown.len() + 1 - MAX_REPLAN_ENTRIES;
        entries.push((Mark::Blank, format!("(and {more} more replans)")));
    }
    Ok(entries)
}

/// Marks the route's gates with diamonds of half-diagonal `r` px (drawn
/// after the paths, so that they stay visible).
fn draw_gates<DB: DrawingBackend>(
    plot: &DrawingArea<DB, Xy>,
    view: &View,
    run: &Run,
    r: i32,
) -> DrawResult<DB> {
    if let Some(route) = &run.route {
        for g in route.gate_points() {
            draw::draw_diamond(plot, view, p(g), r, ROUTE)?;
        }
    }
    Ok(())
}

/// Marks the robots the stall monitor gave up on with crosses, if the run
/// stalled at or before `upto` (a tick), and returns the legend entries.
fn draw_stall<DB: DrawingBackend>(
    plot: &DrawingArea<DB, Xy>,
    view: &View,
    run: &Run,
    upto: u64,
    labels: bool,
) -> DrawOut<DB, Vec<(Mark, String)>> {
    let Some(stall) = run.stall.as_ref().filter(|s| s.tick <= upto) else {
        return Ok(Vec::new());
    };
    for r in &stall.robots {
        if !view.contains(r.pos) {
            continue;
        }
        plot.draw(&Cross::new(p(r.pos), 8, STALL.stroke_width(3)))?;
        if labels {
            plot.draw(
                &(EmptyElement::at(p(r.pos))
                    + Text::new(
                        format!("robot {} stalled", r.robot),
                        (12, 2),
                        font(13.0).color(&STALL),
                    )),
            )?;
        }
    }
    if stall.robots.is_empty() {
        return Ok(Vec::new());
    }
    Ok(vec![
        (Mark::Cross(STALL), "stalled robot".to_owned()),
        (
            Mark::None,
            format!("at t = {:.1} s", stall.tick as f64 * run.dt),
        ),
    ])
}

/// The smallest plotting-area height (px) whose canvas fits `rows` legend
/// rows, at least `min`.
fn legend_min_height(rows: f64, min: u32) -> u32 {
    let need = 24.0 * rows + 16.0 - f64::from(draw::MARGIN + draw::X_LABELS);
    min.max(need.ceil().max(0.0) as u32)
}

/// A rough count of the legend rows the route and stall add.
fn route_legend_rows(run: &Run) -> f64 {
    let mut rows = 0.0;
    if let Some(r) = &run.route {
        rows += 2.0;
        let n = r.replans.len();
        rows += 5.0 / 3.0 * n.min(MAX_REPLAN_ENTRIES) as f64;
    }
    if run.stall.is_some() {
        rows += 5.0 / 3.0;
    }
    rows
}

fn stride(n: usize, max: usize) -> usize {
    n.div_ceil(max.max(1)).max(1)
}

/// Indices `0, s, 2s, ...` and the last one.
fn sampled(n: usize, max: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let s = stride(n, max);
    let mut v: Vec<usize> = (0..n).step_by(s).collect();
    if v.last() != Some(&(n - 1)) {
        v.push(n - 1);
    }
    v
}

fn p(v: Vector2<f64>) -> (f64, f64) {
    (v.x, v.y)
}

/// The robot's path as runs of consecutive present ticks (sampled).
fn robot_runs(run: &Run, r: usize, idx: &[usize]) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for &k in idx {
        match run.robots[k][r] {
            Some(s) => cur.push(p(s.pos)),
            None => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// First and last positions of robot `r` in the trace.
fn first_last(run: &Run, r: usize) -> Option<(Vector2<f64>, Vector2<f64>)> {
    let first = run.robots.iter().find_map(|t| t[r])?;
    let last = run.robots.iter().rev().find_map(|t| t[r])?;
    Some((first.pos, last.pos))
}

/// Pixel radius of a robot body, at least `min`.
/// Where moment `m`'s label goes for a formation spanning `bottom..top`
/// in y and centred on `cx`: `(above, x)`. Alternating (I, III, V above)
/// where that side is clear of the obstacles; otherwise the spot above or
/// below, centred or shifted sideways, farthest from every obstacle, so a
/// label does not sit on a wall.
fn label_spot(run: &Run, view: &View, m: usize, cx: f64, (bottom, top): (f64, f64)) -> (bool, f64) {
    // The label's middle is about 20 px beyond the formation; shifts are
    // 60 px, about a label's width.
    let d = 20.0 / view.scale();
    let clear = |x: f64, above: bool| {
        let y = if above { top + d } else { bottom - d };
        formation::obstacle::min_clearance(&run.model.obstacles, Vector2::new(x, y))
    };
    let preferred = m.is_multiple_of(2);
    if clear(cx, preferred) >= 2.0 * d {
        return (preferred, cx);
    }
    let mut best = (preferred, cx, f64::NEG_INFINITY);
    for x in [cx, cx - 3.0 * d, cx + 3.0 * d] {
        for above in [preferred, !preferred] {
            let c = clear(x, above);
            if c > best.2 + 1e-9 {
                best = (above, x, c);
            }
        }
    }
    (best.0, best.1)
}

fn body_px(run: &Run, view: &View, min: f64) -> i32 {
    (run.scenario.robots.radius * view.scale()).max(min).round() as i32
}

fn all_positions(run: &Run) -> Vec<Vector2<f64>> {
    let idx = sampled(run.ticks.len(), MAX_POINTS);
    let mut pts = Vec::new();
    for &k in &idx {
        pts.push(run.va[k].pos);
        pts.extend(run.robots[k].iter().flatten().map(|s| s.pos));
    }
    // Include every start and final exactly.
    for r in 0..run.slots() {
        if let Some((a, b)) = first_last(run, r) {
            pts.push(a);
            pts.push(b);
        }
    }
    // And the planned routes, and where robots stalled.
    if let Some(route) = &run.route {
        pts.extend(route.all_points());
    }
    if let Some(stall) = &run.stall {
        pts.extend(stall.robots.iter().map(|r| r.pos));
    }
    pts
}

fn robot_legend(run: &Run) -> Vec<(Mark, String)> {
    let n = run.slots();
    if n <= draw::ROBOT_COLOURS.len() {
        (0..n)
            .map(|r| {
                (
                    Mark::Line(draw::robot_colour(r), 2),
                    format!("robot {r} path"),
                )
            })
            .collect()
    } else {
        vec![(
            Mark::Line(draw::robot_colour(0), 2),
            format!("{n} robot paths"),
        )]
    }
}

/// Every robot's trajectory (`trajectories.svg`).
pub(crate) struct Trajectories<'a> {
    run: &'a Run,
    view: View,
}

impl<'a> Trajectories<'a> {
    pub(crate) fn new(run: &'a Run) -> Self {
        let pad = 0.35 + run.scenario.robots.radius;
        let rows = robot_legend(run).len() as f64
            + 6.0
            + draw::obstacle_legend(&run.model.obstacles).len() as f64
            + route_legend_rows(run);
        let min_h = legend_min_height(rows, 340);
        let view = View::fit(all_positions(run), pad, (920, 680.max(min_h)), (420, min_h));
        Trajectories { run, view }
    }
}

impl Figure for Trajectories<'_> {
    fn size(&self) -> (u32, u32) {
        self.view.canvas(true)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let run = self.run;
        let t_end = run.time(run.ticks.len() - 1);
        let title = format!(
            "{}: trajectories of {} robots over {:.1} s",
            run.scenario.name,
            run.slots(),
            t_end
        );
        let (area, panel) = draw::layout(root, &title, true)?;
        let chart = draw::spatial_chart(&area, &self.view)?;
        let plot = chart.plotting_area();
        draw::draw_obstacles(plot, &run.model.obstacles, &self.view)?;
        let idx = sampled(run.ticks.len(), MAX_POINTS);
        for r in 0..run.slots() {
            for seg in robot_runs(run, r, &idx) {
                plot.draw(&PathElement::new(
                    seg,
                    draw::robot_colour(r).stroke_width(2),
                ))?;
            }
        }
        let route_entries = draw_route(plot, &self.view, run, &|_| true, &|_| None)?;
        let va_path: Vec<(f64, f64)> = idx.iter().map(|&k| p(run.va[k].pos)).collect();
        draw::dashed(plot, (va_path, 6, 4, draw::VA.stroke_width(2)))?;
        draw_gates(plot, &self.view, run, 6)?;
        let body = body_px(run, &self.view, 4.0);
        for r in 0..run.slots() {
            if let Some((a, b)) = first_last(run, r) {
                plot.draw(&Circle::new(p(a), body, draw::START.filled()))?;
                plot.draw(&Circle::new(p(b), body, draw::FINAL.filled()))?;
            }
        }
        for d in &run.deaths {
            plot.draw(&Cross::new(p(d.pos), 7, BLACK.stroke_width(3)))?;
        }
        let stall_entries = draw_stall(plot, &self.view, run, u64::MAX, true)?;
        plot.draw(&Circle::new(p(run.va[0].pos), 5, draw::VA.stroke_width(2)))?;
        draw::draw_star(plot, p(run.va[run.va.len() - 1].pos), 11.0)?;
        let mut entries = robot_legend(run);
        entries.push((Mark::Dashed(draw::VA), "virtual agent path".into()));
        entries.push((Mark::Ring(draw::VA), "virtual agent start".into()));
        entries.push((Mark::Star, "virtual agent final".into()));
        entries.push((Mark::Dot(draw::START), "robot start".into()));
        entries.push((Mark::Dot(draw::FINAL), "robot final".into()));
        if !run.deaths.is_empty() {
            entries.push((Mark::Cross(BLACK), "robot lost".into()));
        }
        entries.extend(stall_entries);
        entries.extend(route_entries);
        entries.extend(draw::obstacle_legend(&run.model.obstacles));
        draw::legend(&panel, &entries)
    }
}

/// The formation potential field (`fpf.svg`, Fig. 2).
pub(crate) struct Fpf<'a> {
    run: &'a Run,
    view: View,
}

impl<'a> Fpf<'a> {
    pub(crate) fn new(run: &'a Run) -> Self {
        let c = run.va[run.va.len() - 1].pos;
        let r = 2.0 * run.model.design_radius.max(0.1);
        let mut pts = vec![c + Vector2::new(r, r), c - Vector2::new(r, r)];
        for k in 0..run.slots() {
            if let Some((a, b)) = first_last(run, k) {
                pts.push(a);
                pts.push(b);
            }
        }
        let view = View::fit(pts, 0.3, (720, 640), (420, 420));
        Fpf { run, view }
    }
}

impl Figure for Fpf<'_> {
    fn size(&self) -> (u32, u32) {
        let (w, h) = self.view.canvas(true);
        (w, h.max(560))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let run = self.run;
        let fpf = &run.model.fpf;
        let c = run.va[run.va.len() - 1].pos;
        let title = format!(
            "{}: formation potential field around the virtual agent",
            run.scenario.name
        );
        let (area, panel) = draw::layout(root, &title, true)?;
        let chart = draw::spatial_chart(&area, &self.view)?;
        let plot = chart.plotting_area();
        let lo = fpf.potential(run.model.design_radius);
        let hi = fpf.potential(0.0);
        let span = if hi > lo { hi - lo } else { 1.0 };
        // Heat map, cells of about 7 px.
        let cell = 7.0 / self.view.scale();
        let nx = ((self.view.x.end - self.view.x.start) / cell).ceil() as usize;
        let ny = ((self.view.y.end - self.view.y.start) / cell).ceil() as usize;
        let (x0, y0) = (self.view.x.start, self.view.y.start);
        for k in 0..nx * ny {
            let (i, j) = (k % nx, k / nx);
            let a = (x0 + i as f64 * cell, y0 + j as f64 * cell);
            let b = (
                (a.0 + cell).min(self.view.x.end),
                (a.1 + cell).min(self.view.y.end),
            );
            let m = Vector2::new(0.5 * (a.0 + b.0), 0.5 * (a.1 + b.1));
            let u = fpf.potential((m - c).norm());
            plot.draw(&Rectangle::new(
                [a, b],
                draw::colour_map((u - lo) / span).filled(),
            ))?;
        }
        // The ring of minima.
        let ring: Vec<(f64, f64)> = (0..=120)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 120.0;
                p(c + run.model.design_radius * Vector2::new(a.cos(), a.sin()))
            })
            .collect();
        draw::dashed(plot, (ring, 6, 4, WHITE.stroke_width(2)))?;
        // The final polygon.
        let last = run.ticks.len() - 1;
        let poly = run.polygon(last);
        if poly.len() >= 2 {
            let mut closed: Vec<(f64, f64)> = poly.iter().map(|&v| p(v)).collect();
            closed.push(closed[0]);
            plot.draw(&PathElement::new(closed, draw::FINAL.stroke_width(2)))?;
        }
        let body = body_px(run, &self.view, 5.0);
        for r in 0..run.slots() {
            if let Some((a, b)) = first_last(run, r) {
                plot.draw(&Circle::new(p(a), body, draw::START.filled()))?;
                plot.draw(&Circle::new(p(a), body, WHITE.stroke_width(1)))?;
                plot.draw(&Circle::new(p(b), body, draw::FINAL.filled()))?;
                plot.draw(&Circle::new(p(b), body, WHITE.stroke_width(1)))?;
            }
        }
        draw::draw_star(plot, p(c), 12.0)?;
        let (pw, ph) = panel.dim_in_pixel();
        let (top, bottom) = panel.split_vertically(ph.min(190));
        let entries = vec![
            (Mark::Dot(draw::START), "robot start".to_owned()),
            (Mark::Dot(draw::FINAL), "robot final".to_owned()),
            (Mark::Line(draw::FINAL, 2), "final polygon".to_owned()),
            (Mark::Star, "virtual agent".to_owned()),
            (
                Mark::Dashed(WHITE),
                format!("ring R = {:.3} m", run.model.design_radius),
            ),
        ];
        draw::legend(&top, &entries)?;
        let _ = pw;
        draw::colour_bar(&bottom, lo, hi, "potential gain·U_v", false)
    }
}

/// The formation at the five moments (`passage.svg`, Fig. 5).
pub(crate) struct Passage<'a> {
    run: &'a Run,
    view: View,
    moments: [usize; 5],
}

impl<'a> Passage<'a> {
    pub(crate) fn new(run: &'a Run) -> Self {
        let moments = run.moments();
        let idx = sampled(run.ticks.len(), MAX_POINTS);
        let mut pts: Vec<Vector2<f64>> = idx.iter().map(|&k| run.va[k].pos).collect();
        for &k in &moments {
            pts.extend(run.robots[k].iter().flatten().map(|s| s.pos));
        }
        let rows = 7.0
            + draw::obstacle_legend(&run.model.obstacles).len() as f64
            + route_legend_rows(run)
            + run.route.as_ref().map_or(0.0, |r| {
                2.0 / 3.0 * r.replans.len().min(MAX_REPLAN_ENTRIES) as f64
            });
        let min_h = legend_min_height(rows, 380);
        let view = View::fit(pts, 0.45, (1000, 600.max(min_h)), (480, min_h));
        Passage { run, view, moments }
    }
}

impl Figure for Passage<'_> {
    fn size(&self) -> (u32, u32) {
        let (w, h) = self.view.canvas(true);
        (w, h.max(310))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let run = self.run;
        let title = format!(
            "{}: the formation at five moments of the passage",
            run.scenario.name
        );
        let (area, panel) = draw::layout(root, &title, true)?;
        let chart = draw::spatial_chart(&area, &self.view)?;
        let plot = chart.plotting_area();
        draw::draw_obstacles(plot, &run.model.obstacles, &self.view)?;
        // A replan's route only with the moments at or after it.
        let moment_ticks = self.moments.map(|k| run.ticks[k]);
        let after = |r: &Replan| -> Vec<&str> {
            (0..5)
                .filter(|&m| moment_ticks[m] >= r.tick)
                .map(|m| MOMENT_NAMES[m])
                .collect()
        };
        let route_entries = draw_route(plot, &self.view, run, &|r| !after(r).is_empty(), &|r| {
            Some(format!("(moments {})", after(r).join(", ")))
        })?;
        let idx = sampled(run.ticks.len(), MAX_POINTS);
        let va_path: Vec<(f64, f64)> = idx.iter().map(|&k| p(run.va[k].pos)).collect();
        draw::dashed(plot, (va_path, 6, 4, draw::VA.stroke_width(1)))?;
        draw_gates(plot, &self.view, run, 6)?;
        let stall_entries = draw_stall(plot, &self.view, run, u64::MAX, false)?;
        let body = body_px(run, &self.view, 3.0);
        let mut entries = Vec::new();
        for (m, &k) in self.moments.iter().enumerate() {
            let col = MOMENT_COLOURS[m];
            draw_shape(plot, run, k, col)?;
            let poly = run.polygon(k);
            if poly.len() >= 2 {
                let mut closed: Vec<(f64, f64)> = poly.iter().map(|&v| p(v)).collect();
                closed.push(closed[0]);
                plot.draw(&PathElement::new(closed, col.stroke_width(2)))?;
            }
            for v in &poly {
                plot.draw(&Circle::new(p(*v), body, col.filled()))?;
            }
            let va = run.va[k].pos;
            draw::draw_star(plot, p(va), 7.0)?;
            let top = poly.iter().map(|v| v.y).fold(va.y, f64::max);
            let bottom = poly.iter().map(|v| v.y).fold(va.y, f64::min);
            let cx = if poly.is_empty() {
                va.x
            } else {
                poly.iter().map(|v| v.x).sum::<f64>() / poly.len() as f64
            };
            let (above, cx) = label_spot(run, &self.view, m, cx, (bottom, top));
            let (anchor_y, vpos, dy) = if above {
                (top, plotters::style::text_anchor::VPos::Bottom, -10)
            } else {
                (bottom, plotters::style::text_anchor::VPos::Top, 10)
            };
            let label = MOMENT_NAMES[m].to_owned();
            let style = font(18.0)
                .color(&col)
                .pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    vpos,
                ));
            let (w, h) = plot.estimate_text_size(&label, &style)?;
            let (w, h) = (w as i32, h as i32);
            let box_y = if above {
                (dy - h - 2, dy + 2)
            } else {
                (dy - 2, dy + h + 2)
            };
            plot.draw(
                &(EmptyElement::at((cx, anchor_y))
                    + Rectangle::new(
                        [(-w / 2 - 3, box_y.0), (w / 2 + 3, box_y.1)],
                        WHITE.mix(0.85).filled(),
                    )
                    + Text::new(label, (0, dy), style)),
            )?;
            entries.push((
                Mark::Line(col, 3),
                format!(
                    "{} {} t = {:.1} s",
                    MOMENT_NAMES[m],
                    MOMENT_WHAT[m],
                    run.time(k)
                ),
            ));
        }
        entries.push((Mark::Dashed(draw::VA), "virtual agent path".into()));
        entries.push((Mark::Star, "virtual agent".into()));
        entries.extend(stall_entries);
        entries.extend(route_entries);
        entries.extend(draw::obstacle_legend(&run.model.obstacles));
        draw::legend(&panel, &entries)
    }
}

/// The shape in force at trace index `k`: the curve its robots settle on
/// (the equilibrium ring of the members, scaled by the shape's axes),
/// dashed, round the virtual agent.
fn draw_shape<DB: DrawingBackend>(
    plot: &DrawingArea<DB, Xy>,
    run: &Run,
    k: usize,
    col: RGBColor,
) -> DrawResult<DB> {
    let Some(shape) = run.shape_at(k) else {
        return Ok(());
    };
    let members = run.robots[k].iter().flatten().count();
    if members == 0 {
        return Ok(());
    }
    let ring = run.model.equilibrium_radius(members);
    let va = run.va[k].pos;
    let curve: Vec<(f64, f64)> = (0..=96)
        .map(|j| p(va + shape.place(ring, std::f64::consts::TAU * j as f64 / 96.0)))
        .collect();
    draw::dashed(plot, (curve, 4, 4, col.mix(0.7).stroke_width(1)))
}

/// A time-series chart's common frame.
fn time_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    t_end: f64,
    y: std::ops::Range<f64>,
    y_desc: &str,
) -> Result<ChartContext<'a, DB, Xy>, DrawingAreaErrorKind<DB::ErrorType>> {
    let mut chart = ChartBuilder::on(area)
        .margin(draw::MARGIN)
        .margin_right(24)
        .x_label_area_size(draw::X_LABELS)
        .y_label_area_size(draw::Y_LABELS + 6)
        .build_cartesian_2d(0.0..t_end.max(1e-9), y)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .label_style(font(13.0))
        .axis_desc_style(font(15.0))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()?;
    Ok(chart)
}

/// Vertical lines at the moments, labelled I..V.
fn moment_lines<DB: DrawingBackend>(
    chart: &ChartContext<'_, DB, Xy>,
    run: &Run,
    moments: &[usize; 5],
    y: &std::ops::Range<f64>,
) -> DrawResult<DB> {
    let plot = chart.plotting_area();
    for (m, &k) in moments.iter().enumerate() {
        let t = run.time(k);
        draw::dashed(
            plot,
            (
                vec![(t, y.start), (t, y.end)],
                5,
                4,
                RGBColor(90, 90, 90).stroke_width(1),
            ),
        )?;
        plot.draw(
            &(EmptyElement::at((t, y.end))
                + Text::new(
                    MOMENT_NAMES[m].to_owned(),
                    (4, 3),
                    font(15.0).pos(plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Left,
                        plotters::style::text_anchor::VPos::Top,
                    )),
                )),
        )?;
    }
    Ok(())
}

fn padded(lo: f64, hi: f64, top_extra: f64) -> std::ops::Range<f64> {
    if !(lo.is_finite() && hi.is_finite()) {
        return 0.0..1.0;
    }
    let span = (hi - lo).max(1e-9);
    lo - 0.05 * span..hi + (0.05 + top_extra) * span
}

/// The `top_extra` of [`padded`] that keeps the curves below an upper
/// legend of `entries` rows on a plotting area about `plot_px` high: the
/// legend takes 12 px plus 22 px a row from the top, and the data
/// (`1.05` of the span above `lo`) ends below it.
fn legend_room(entries: usize, plot_px: f64) -> f64 {
    let taken = ((12.0 + 22.0 * entries as f64) / plot_px).min(0.8);
    (1.05 / (1.0 - taken) - 1.1).max(0.2)
}

fn legend_box<'a, DB: DrawingBackend + 'a>(chart: &mut ChartContext<'a, DB, Xy>) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(160, 160, 160))
        .label_font(font(14.0))
        .draw()
}

/// The total force on robot 1 (`forces.svg`, Fig. 6).
pub(crate) struct Forces<'a> {
    run: &'a Run,
    robot: usize,
    /// `(t, Fx, Fy)` where the robot is present.
    series: Vec<(f64, f64, f64)>,
}

impl<'a> Forces<'a> {
    pub(crate) fn new(run: &'a Run) -> Self {
        let robot = if run.slots() > 1 { 1 } else { 0 };
        let series = sampled(run.ticks.len(), MAX_POINTS)
            .into_iter()
            .filter_map(|k| {
                let f = run.model.robot_forces(&run.snapshot(k), robot)?.total();
                Some((run.time(k), f.x, f.y))
            })
            .collect();
        Forces { run, robot, series }
    }
}

impl Figure for Forces<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 460)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let run = self.run;
        let title = format!(
            "{}: total force on robot {} (FPF + robots + obstacles)",
            run.scenario.name, self.robot
        );
        let (area, _) = draw::layout(root, &title, false)?;
        let (lo, hi) = self
            .series
            .iter()
            .flat_map(|&(_, x, y)| [x, y])
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        let y = padded(lo, hi, 0.25);
        let t_end = run.time(run.ticks.len() - 1);
        let mut chart = time_chart(&area, t_end, y.clone(), "force (m/s², unit mass)")?;
        let blue = draw::robot_colour(0);
        let orange = draw::robot_colour(1);
        chart
            .draw_series(LineSeries::new(
                self.series.iter().map(|&(t, x, _)| (t, x)),
                blue.stroke_width(2),
            ))?
            .label("Fx")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2))
            });
        chart
            .draw_series(LineSeries::new(
                self.series.iter().map(|&(t, _, y)| (t, y)),
                orange.stroke_width(2),
            ))?
            .label("Fy")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(2))
            });
        moment_lines(&chart, run, &run.moments(), &y)?;
        legend_box(&mut chart)
    }
}

/// Distances against the collision thresholds (`distances.svg`).
pub(crate) struct Distances<'a> {
    run: &'a Run,
}

impl<'a> Distances<'a> {
    pub(crate) fn new(run: &'a Run) -> Self {
        Distances { run }
    }
}

impl Figure for Distances<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 460)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let run = self.run;
        let r = run.scenario.robots.radius;
        let title = format!(
            "{}: smallest robot-robot distance and obstacle clearance",
            run.scenario.name
        );
        let (area, _) = draw::layout(root, &title, false)?;
        let rows: Vec<_> = sampled(run.rows.len(), MAX_POINTS)
            .into_iter()
            .map(|k| run.rows[k])
            .collect();
        let hi = rows
            .iter()
            .flat_map(|r| [r.min_robot_distance, r.min_obstacle_clearance])
            .filter(|v| v.is_finite())
            .fold(2.0 * r, f64::max);
        let lo = rows
            .iter()
            .flat_map(|r| [r.min_robot_distance, r.min_obstacle_clearance])
            .filter(|v| v.is_finite())
            .fold(0.0, f64::min);
        let entries = 3 + usize::from(!run.model.obstacles.is_empty());
        let y = padded(lo, hi, legend_room(entries, 320.0));
        let t_end = run.time(run.ticks.len() - 1);
        let mut chart = time_chart(&area, t_end, y.clone(), "distance (m)")?;
        let blue = draw::robot_colour(0);
        let purple = draw::robot_colour(2);
        let segments = |f: &dyn Fn(&crate::run::TickRow) -> f64| -> Vec<Vec<(f64, f64)>> {
            let mut out = Vec::new();
            let mut cur = Vec::new();
            for row in &rows {
                let v = f(row);
                if v.is_finite() {
                    cur.push((row.t, v));
                } else if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
            if !cur.is_empty() {
                out.push(cur);
            }
            out
        };
        let robot_segs = segments(&|r| r.min_robot_distance);
        let obstacle_segs = segments(&|r| r.min_obstacle_clearance);
        if !robot_segs.is_empty() {
            chart
                .draw_series(
                    robot_segs
                        .into_iter()
                        .map(|s| PathElement::new(s, blue.stroke_width(2))),
                )?
                .label("min robot-robot distance")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2))
                });
        }
        if !obstacle_segs.is_empty() {
            chart
                .draw_series(
                    obstacle_segs
                        .into_iter()
                        .map(|s| PathElement::new(s, purple.stroke_width(2))),
                )?
                .label("min obstacle clearance")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], purple.stroke_width(2))
                });
        }
        let red = draw::START;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0.0, 2.0 * r), (t_end, 2.0 * r)],
                8,
                5,
                red.stroke_width(2),
            ))?
            .label(format!("robot-robot collision, 2r = {:.3} m", 2.0 * r))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2)));
        if !run.model.obstacles.is_empty() {
            let dark = RGBColor(120, 0, 0);
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(0.0, r), (t_end, r)],
                    3,
                    3,
                    dark.stroke_width(2),
                ))?
                .label(format!("robot-obstacle collision, r = {r:.3} m"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], dark.stroke_width(2))
                });
        }
        legend_box(&mut chart)
    }
}

/// The formation deviation over time (`deviation.svg`).
pub(crate) struct Deviation<'a> {
    run: &'a Run,
}

impl<'a> Deviation<'a> {
    pub(crate) fn new(run: &'a Run) -> Self {
        Deviation { run }
    }
}

impl Figure for Deviation<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 420)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let run = self.run;
        let title = format!(
            "{}: formation deviation (largest distance of a robot from its ring)",
            run.scenario.name
        );
        let (area, _) = draw::layout(root, &title, false)?;
        let pts: Vec<(f64, f64)> = sampled(run.rows.len(), MAX_POINTS)
            .into_iter()
            .map(|k| (run.rows[k].t, run.rows[k].deviation))
            .filter(|(_, d)| d.is_finite())
            .collect();
        let hi = pts.iter().map(|p| p.1).fold(0.0, f64::max);
        let y = padded(0.0, hi.max(1e-6), 0.1);
        let t_end = run.time(run.ticks.len() - 1);
        let mut chart = time_chart(&area, t_end, y.clone(), "deviation (m)")?;
        let blue = draw::robot_colour(0);
        chart
            .draw_series(LineSeries::new(pts, blue.stroke_width(2)))?
            .label("formation deviation")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2))
            });
        moment_lines(&chart, run, &run.moments(), &y)?;
        legend_box(&mut chart)
    }
}

/// Writes the animation `run.gif`.
pub(crate) fn animation(run: &Run, path: &Path) -> Result<PathBuf, PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let pad = 0.3 + run.scenario.robots.radius;
    let view = View::fit(all_positions(run), pad, (520, 320), (300, 220));
    let size = view.canvas(false);
    let frames = sampled(run.ticks.len(), MAX_FRAMES);
    let delay_ms = 70;
    crate::draw::via_temp(path, |tmp| {
        let root = BitMapBackend::gif(tmp, size, delay_ms)
            .map_err(|e| err(&e))?
            .into_drawing_area();
        for &k in &frames {
            frame(run, &view, &root, k, &frames).map_err(|e| err(&e))?;
            root.present().map_err(|e| err(&e))?;
        }
        Ok(())
    })?;
    Ok(path.to_owned())
}

fn frame<DB: DrawingBackend>(
    run: &Run,
    view: &View,
    root: &DrawingArea<DB, Shift>,
    k: usize,
    frames: &[usize],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let members = run.robots[k].iter().flatten().count();
    let title = format!(
        "{}   t = {:6.2} s   robots {}/{}",
        run.scenario.name,
        run.time(k),
        members,
        run.slots()
    );
    let (area, _) = draw::layout(root, &title, false)?;
    let chart = draw::spatial_chart_plain(&area, view)?;
    let plot = chart.plotting_area();
    draw::draw_obstacles(plot, &run.model.obstacles, view)?;
    let upto: Vec<usize> = frames
        .iter()
        .copied()
        .filter(|&f| f <= k)
        .chain([k])
        .collect();
    let mut first_plan = false;
    if let Some(route) = &run.route {
        // The route in force at this tick, in its colour.
        let tick = run.ticks[k];
        let active = route.active_at(tick);
        let replanned = route
            .replans
            .iter()
            .rposition(|r| r.tick <= tick && !r.waypoints.is_empty());
        let col = replanned.map_or(ROUTE, replan_colour);
        if active.len() >= 2 {
            draw::dashed_clipped(plot, view, (path_of(active), 8, 5, col.stroke_width(2)))?;
        }
        first_plan = replanned.is_none();
    }
    let va_path: Vec<(f64, f64)> = upto.iter().map(|&f| p(run.va[f].pos)).collect();
    plot.draw(&PathElement::new(
        va_path,
        RGBColor(150, 150, 150).stroke_width(1),
    ))?;
    for r in 0..run.slots() {
        for seg in robot_runs(run, r, &upto) {
            plot.draw(&PathElement::new(
                seg,
                draw::lighter(draw::robot_colour(r), 0.55).stroke_width(2),
            ))?;
        }
    }
    let poly = run.polygon(k);
    if poly.len() >= 2 {
        let mut closed: Vec<(f64, f64)> = poly.iter().map(|&v| p(v)).collect();
        closed.push(closed[0]);
        plot.draw(&PathElement::new(
            closed,
            RGBColor(60, 60, 60).stroke_width(1),
        ))?;
    }
    let body = body_px(run, view, 4.0);
    for (r, s) in run.robots[k].iter().enumerate() {
        if let Some(s) = s {
            plot.draw(&Circle::new(p(s.pos), body, draw::robot_colour(r).filled()))?;
        }
    }
    if first_plan {
        // The gates belong to the first plan.
        draw_gates(plot, view, run, 4)?;
    }
    draw::draw_star(plot, p(run.va[k].pos), 8.0)?;
    draw_stall(plot, view, run, run.ticks[k], true)?;
    for d in run.deaths.iter().filter(|d| d.index <= k) {
        plot.draw(&Cross::new(p(d.pos), 7, draw::START.stroke_width(3)))?;
        plot.draw(&Text::new(
            format!("robot {} lost", d.robot),
            p(d.pos),
            font(13.0).color(&draw::START),
        ))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_upper_legend_leaves_the_curves_below_it() {
        for entries in 1..=6 {
            let plot_px = 320.0;
            let y = padded(0.0, 1.0, legend_room(entries, plot_px));
            // Pixels from the top of the area down to the highest data point.
            let from_top = (y.end - 1.0) / (y.end - y.start) * plot_px;
            assert!(
                from_top >= 12.0 + 22.0 * entries as f64 - 1e-9,
                "{entries} rows: {from_top} px"
            );
        }
    }
}
