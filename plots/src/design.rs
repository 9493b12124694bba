//! The design map (the paper's Fig. F02): the scaled radius over (Kv, varsigma).

use crate::draw::{self, font, DrawResult, Figure, Xy};
use crate::PlotError;
use formation::design_map::{grid, Range};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// At most this many values per axis.
const MAX_COUNT: usize = 1000;

fn check_range(name: &'static str, r: &Range) -> Result<(), PlotError> {
    let bad = |message: String| Err(PlotError::Invalid { name, message });
    if !(r.start.is_finite() && r.end.is_finite()) {
        return bad(format!("bounds must be finite, got {}:{}", r.start, r.end));
    }
    if r.count < 2 || r.count > MAX_COUNT {
        return bad(format!("count must be 2 to {MAX_COUNT}, got {}", r.count));
    }
    if r.start == r.end {
        return bad(format!("start and end are equal ({})", r.start));
    }
    Ok(())
}

/// Draws the design map: the scaled radius `Rs` of
/// [`formation::design_map::scaled_radius`] over the grid `kv` x `varsigma`
/// as a heat map with labelled contour lines and a colour bar; cells
/// without a ring of minima are grey and hatched. Writes PNG when `path`
/// ends in `.png`, SVG otherwise; missing parent folders are created.
pub fn design_map_plot(path: &Path, kv: Range, varsigma: Range) -> Result<(), PlotError> {
    check_range("kv", &kv)?;
    check_range("varsigma", &varsigma)?;
    draw::init_font()?;
    let map = DesignMap::new(kv, varsigma);
    if map.lo > map.hi {
        tracing::warn!("no cell of the design map has a ring of minima");
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|source| PlotError::Write {
            path: parent.to_owned(),
            source,
        })?;
    }
    let png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if png {
        draw::save_png(&map, path)
    } else {
        draw::save_svg(&map, path)
    }
}

struct DesignMap {
    kv: Vec<f64>,
    vs: Vec<f64>,
    /// `rs[i][j]` at `kv[i]`, `vs[j]`.
    rs: Vec<Vec<Option<f64>>>,
    lo: f64,
    hi: f64,
}

impl DesignMap {
    fn new(kv: Range, varsigma: Range) -> Self {
        let mut kvs = kv.values();
        let mut vss = varsigma.values();
        let cells = grid(&kv, &varsigma);
        let mut rs = vec![vec![None; vss.len()]; kvs.len()];
        for (k, c) in cells.iter().enumerate() {
            let (i, j) = (k / vss.len(), k % vss.len());
            if i < rs.len() {
                rs[i][j] = c.radius_scaled.filter(|v| v.is_finite());
            }
        }
        // Ascending axes.
        if kvs.len() > 1 && kvs[0] > kvs[kvs.len() - 1] {
            kvs.reverse();
            rs.reverse();
        }
        if vss.len() > 1 && vss[0] > vss[vss.len() - 1] {
            vss.reverse();
            for row in &mut rs {
                row.reverse();
            }
        }
        let (lo, hi) = rs
            .iter()
            .flatten()
            .flatten()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        DesignMap {
            kv: kvs,
            vs: vss,
            rs,
            lo,
            hi,
        }
    }

    fn half_step(v: &[f64]) -> f64 {
        0.5 * (v[v.len() - 1] - v[0]) / (v.len() - 1) as f64
    }

    fn contour_levels(&self) -> Vec<f64> {
        if self.lo >= self.hi {
            return Vec::new();
        }
        // Roughly even steps on a log scale (1, 1.2, 1.5, 2, 3, 5, 8 per decade),
        // none above 5 where the lines crowd against Kv varsigma^2 = 1.
        let mut out = Vec::new();
        let mut decade = 10f64.powf(self.lo.log10().floor() - 1.0);
        while decade < self.hi && out.len() < 40 {
            for m in [1.0, 1.2, 1.5, 2.0, 3.0, 5.0, 8.0] {
                let l = m * decade;
                if l > self.lo && l < self.hi && l <= 5.0 {
                    out.push(l);
                }
            }
            decade *= 10.0;
        }
        out
    }

    /// Marching squares: the segments of the level line `level`.
    fn contour(&self, level: f64) -> Vec<[(f64, f64); 2]> {
        let mut out = Vec::new();
        for i in 0..self.kv.len() - 1 {
            for j in 0..self.vs.len() - 1 {
                let corners = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)];
                let vals: Option<Vec<f64>> = corners.iter().map(|&(a, b)| self.rs[a][b]).collect();
                let Some(vals) = vals else { continue };
                let mut pts = Vec::new();
                for e in 0..4 {
                    let (a, b) = (e, (e + 1) % 4);
                    let (va, vb) = (vals[a], vals[b]);
                    if (va < level) != (vb < level) {
                        let t = (level - va) / (vb - va);
                        let (pa, pb) = (corners[a], corners[b]);
                        let x = self.kv[pa.0] + t * (self.kv[pb.0] - self.kv[pa.0]);
                        let y = self.vs[pa.1] + t * (self.vs[pb.1] - self.vs[pa.1]);
                        pts.push((x, y));
                    }
                }
                for pair in pts.chunks_exact(2) {
                    out.push([pair[0], pair[1]]);
                }
            }
        }
        out
    }
}

impl Figure for DesignMap {
    fn size(&self) -> (u32, u32) {
        (820, 640)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let title = "Design map: scaled radius Rs = s1·R of the ring of minima";
        let (top, rest) = root.split_vertically(draw::TITLE);
        top.draw(&Text::new(
            title,
            (410, 9),
            font(19.0).pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Top,
            )),
        ))?;
        let (area, panel) = rest.split_horizontally(820 - 130);
        let (hk, hv) = (Self::half_step(&self.kv), Self::half_step(&self.vs));
        let xr = self.kv[0] - hk..self.kv[self.kv.len() - 1] + hk;
        let yr = self.vs[0] - hv..self.vs[self.vs.len() - 1] + hv;
        let mut chart = ChartBuilder::on(&area)
            .margin(draw::MARGIN)
            .margin_right(20)
            .x_label_area_size(draw::X_LABELS)
            .y_label_area_size(draw::Y_LABELS)
            .build_cartesian_2d(xr.clone(), yr.clone())?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("Kv (FPF depth gain)")
            .y_desc("ς = s2/s1 (varsigma)")
            .label_style(font(13.0))
            .axis_desc_style(font(15.0))
            .draw()?;
        let plot: &DrawingArea<DB, Xy> = chart.plotting_area();
        let any_infeasible = self.draw_cells(plot, hk, hv)?;
        self.draw_contours(plot)?;
        if xr.contains(&2.0) && yr.contains(&2.4) {
            draw_paper_point(plot)?;
        }
        let (_, ph) = panel.dim_in_pixel();
        let (bar, key) = panel.split_vertically(ph.saturating_sub(110));
        if self.lo <= self.hi {
            draw::colour_bar(&bar, self.lo, self.hi, "Rs (log)", true)?;
        }
        let mut entries = vec![(draw::Mark::Contour, "Rs contour".to_owned())];
        if any_infeasible {
            entries.push((draw::Mark::Hatched, "no ring:".to_owned()));
            entries.push((draw::Mark::None, "infeasible".to_owned()));
        }
        let _ = draw::legend(&key, &entries);
        Ok(())
    }
}

impl DesignMap {
    /// Every cell in its colour (log scale), the infeasible ones grey and
    /// hatched; whether there was any.
    fn draw_cells<DB: DrawingBackend>(
        &self,
        plot: &DrawingArea<DB, Xy>,
        hk: f64,
        hv: f64,
    ) -> Result<bool, DrawingAreaErrorKind<DB::ErrorType>> {
        // Colours on a log scale: Rs grows without bound as Kv varsigma^2 -> 1.
        let (llo, lhi) = (self.lo.max(1e-9).ln(), self.hi.max(1e-9).ln());
        let lspan = if lhi > llo { lhi - llo } else { 1.0 };
        let grey = draw::INFEASIBLE;
        let mut any_infeasible = false;
        for (i, &k) in self.kv.iter().enumerate() {
            for (j, &s) in self.vs.iter().enumerate() {
                let a = (k - hk, s - hv);
                let b = (k + hk, s + hv);
                match self.rs[i][j] {
                    Some(v) => plot.draw(&Rectangle::new(
                        [a, b],
                        draw::colour_map((v.max(1e-9).ln() - llo) / lspan).filled(),
                    ))?,
                    None => {
                        any_infeasible = true;
                        plot.draw(&Rectangle::new([a, b], grey.filled()))?;
                        plot.draw(&PathElement::new(
                            vec![a, b],
                            RGBColor(120, 120, 120).stroke_width(1),
                        ))?;
                    }
                }
            }
        }
        Ok(any_infeasible)
    }

    /// The contour lines, each labelled at its segment nearest the middle.
    fn draw_contours<DB: DrawingBackend>(&self, plot: &DrawingArea<DB, Xy>) -> DrawResult<DB> {
        for level in self.contour_levels() {
            let segs = self.contour(level);
            for s in &segs {
                plot.draw(&PathElement::new(s.to_vec(), WHITE.stroke_width(2)))?;
            }
            // Label the level at its segment nearest the middle of the line.
            let mut mids: Vec<(f64, f64)> = segs
                .iter()
                .map(|s| (0.5 * (s[0].0 + s[1].0), 0.5 * (s[0].1 + s[1].1)))
                .collect();
            mids.sort_by(|a, b| a.0.total_cmp(&b.0));
            if let Some(&m) = mids.get(mids.len() / 2) {
                let style = font(13.0).pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Center,
                ));
                let text = format!("{level:.2}");
                let (w, h) = plot.estimate_text_size(&text, &style)?;
                let half = (w as i32 / 2 + 2, h as i32 / 2 + 1);
                plot.draw(
                    &(EmptyElement::at(m)
                        + Rectangle::new(
                            [(-half.0, -half.1), (half.0, half.1)],
                            WHITE.mix(0.85).filled(),
                        )
                        + Text::new(text, (0, 0), style)),
                )?;
            }
        }
        Ok(())
    }
}

/// The paper's example point, labelled up and to the left of it on a
/// light box (an offset in pixels, not trailing spaces: SVG viewers
/// collapse those, and the dot then covers the text).
fn draw_paper_point<DB: DrawingBackend>(plot: &DrawingArea<DB, Xy>) -> DrawResult<DB> {
    plot.draw(&Circle::new((2.0, 2.4), 5, BLACK.filled()))?;
    let style = font(13.0).pos(plotters::style::text_anchor::Pos::new(
        plotters::style::text_anchor::HPos::Right,
        plotters::style::text_anchor::VPos::Center,
    ));
    let text = format!(
        "paper: Kv = 2, ς = 2.4, Rs = {:.3}",
        formation::design_map::scaled_radius(2.0, 2.4).unwrap_or(f64::NAN)
    );
    let (w, h) = plot.estimate_text_size(&text, &style)?;
    let (w, h) = (w as i32, h as i32);
    let at = (-10, -(h / 2 + 6));
    plot.draw(
        &(EmptyElement::at((2.0, 2.4))
            + Rectangle::new(
                [
                    (at.0 - w - 3, at.1 - h / 2 - 2),
                    (at.0 + 3, at.1 + h / 2 + 2),
                ],
                WHITE.mix(0.85).filled(),
            )
            + Text::new(text, at, style)),
    )?;
    Ok(())
}
