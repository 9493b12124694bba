//! `stress-plot`: draws the stress benchmark's ticks per second against the
//! robot count from the rows `scripts/stress.sh` writes.
//!
//! ```text
//! stress-plot STRESS_JSON OUT_STEM
//! ```
//!
//! Writes `OUT_STEM.svg` and `OUT_STEM.png`: log-log, one curve each for the
//! multi-process runtime, the single-process reference and the wake-up floor
//! (pipe and futex), and the step floor (the futex floor with every robot
//! computing its real step: the best a multi-process runtime could do). A runtime point of a failed row (exit code, digest) is
//! drawn hollow. The title names the machine (the rows' `machine` object).
//!
//! Exit codes: 0 success, 1 the figure could not be made, 2 bad arguments.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The font the figure's text is drawn with (DejaVu Sans, as the other figures).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

const USAGE: &str =
    "usage: stress-plot STRESS_JSON OUT_STEM   (writes OUT_STEM.svg and OUT_STEM.png)";

/// One curve: its name, colour, whether dashed, and its (N, ticks/s, ok) points.
struct Curve {
    name: &'static str,
    colour: RGBColor,
    dashed: bool,
    marker: Marker,
    points: Vec<(f64, f64, bool)>,
}

#[derive(Clone, Copy)]
enum Marker {
    Circle,
    Square,
    Triangle,
    Diamond,
}

/// What is drawn.
struct Data {
    curves: Vec<Curve>,
    ns: Vec<f64>,
    title: String,
    subtitle: String,
    any_failed: bool,
}

fn num(v: &Value) -> Option<f64> {
    v.as_f64().filter(|x| x.is_finite() && *x > 0.0)
}

fn load(path: &Path) -> Result<Data, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let rows: Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: not JSON: {e}", path.display()))?;
    let rows = rows
        .as_array()
        .ok_or_else(|| format!("{}: expected a list of rows", path.display()))?;
    let mut curves = curves();
    let mut ns = Vec::new();
    let mut any_failed = false;
    let mut ticks = Vec::new();
    for row in rows {
        let Some(n) = num(&row["robots"]) else {
            continue;
        };
        ns.push(n);
        if let Some(t) = row["ticks"].as_u64() {
            ticks.push(t);
        }
        let ok = row["status"] == "ok";
        let values = [
            num(&row["ticks_per_second"]),
            num(&row["events"]["ticks_per_second"]),
            num(&row["reference_ticks_per_second"]),
            num(&row["floor_ticks_per_second"]["futex_step"]),
            num(&row["floor_ticks_per_second"]["futex"]),
            num(&row["floor_ticks_per_second"]["pipe"]),
        ];
        for (i, (c, v)) in curves.iter_mut().zip(values).enumerate() {
            if let Some(v) = v {
                // Only the runtime's points carry the row's verdict.
                let point_ok = ok || i > 1;
                any_failed |= !point_ok;
                c.points.push((n, v, point_ok));
            }
        }
    }
    for c in &mut curves {
        c.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    ns.sort_by(f64::total_cmp);
    ns.dedup();
    if curves.iter().all(|c| c.points.is_empty()) {
        return Err(format!("{}: no row has a ticks/s figure", path.display()));
    }
    Ok(Data {
        curves,
        ns,
        title: "Stress: ticks per second against the number of robots".to_owned(),
        subtitle: subtitle(rows, ticks),
        any_failed,
    })
}

/// The curves, one per figure a row may carry (in the order of
/// [`load`]'s values), with no points yet.
fn curves() -> Vec<Curve> {
    vec![
        Curve {
            name: "multi-process runtime (futex wake-up)",
            colour: RGBColor(31, 119, 180),
            dashed: false,
            marker: Marker::Circle,
            points: vec![],
        },
        Curve {
            name: "multi-process runtime (iceoryx2 events)",
            colour: RGBColor(23, 190, 207),
            dashed: true,
            marker: Marker::Circle,
            points: vec![],
        },
        Curve {
            name: "single-process reference",
            colour: RGBColor(255, 127, 14),
            dashed: false,
            marker: Marker::Square,
            points: vec![],
        },
        Curve {
            name: "step floor (futex + the real step)",
            colour: RGBColor(214, 39, 40),
            dashed: true,
            marker: Marker::Square,
            points: vec![],
        },
        Curve {
            name: "wake-up floor, futex",
            colour: RGBColor(44, 160, 44),
            dashed: true,
            marker: Marker::Triangle,
            points: vec![],
        },
        Curve {
            name: "wake-up floor, pipe",
            colour: RGBColor(148, 103, 189),
            dashed: true,
            marker: Marker::Diamond,
            points: vec![],
        },
    ]
}

/// The machine the rows were measured on (from the first row that names
/// one) and the ticks per run.
fn subtitle(rows: &[Value], mut ticks: Vec<u64>) -> String {
    ticks.sort_unstable();
    ticks.dedup();
    let ticks = match ticks.as_slice() {
        [t] => format!("{t} ticks per run"),
        [] => String::new(),
        ts => format!(
            "{} ticks per run",
            ts.iter().map(u64::to_string).collect::<Vec<_>>().join("/")
        ),
    };
    let m = rows
        .iter()
        .map(|r| &r["machine"])
        .find(|m| m.is_object())
        .cloned()
        .unwrap_or(Value::Null);
    let cpu = m["cpu_model"].as_str().unwrap_or("unknown CPU");
    let opt = |k: &str| m[k].as_u64().map_or("?".to_owned(), |v| v.to_string());
    let cores = format!("{} cores, nproc {}", opt("physical_cores"), opt("nproc"));
    let mut sub = vec![format!("{cpu}, {cores}")];
    if let Some(k) = m["kernel"].as_str() {
        sub.push(format!("Linux {k}"));
    }
    if let Some(kib) = m["mem_total_kib"].as_f64() {
        sub.push(format!("{:.1} GiB RAM", kib / 1024.0 / 1024.0));
    }
    if !ticks.is_empty() {
        sub.push(ticks);
    }
    sub.join(" · ")
}

fn font(size: f64) -> TextStyle<'static> {
    ("sans-serif", size).into_font().color(&BLACK)
}

/// Powers of ten and their 2x / 5x multiples inside `lo..=hi`.
fn decade_points(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut p = 10f64.powf(lo.log10().floor());
    while p <= hi * 1.0001 {
        for m in [1.0, 2.0, 5.0] {
            let v = p * m;
            if v >= lo * 0.9999 && v <= hi * 1.0001 {
                out.push(v);
            }
        }
        p *= 10.0;
    }
    out
}

fn fmt_count(v: f64) -> String {
    if v >= 1e6 {
        format!("{}M", trim(v / 1e6))
    } else if v >= 1e4 {
        format!("{}k", trim(v / 1e3))
    } else {
        trim(v)
    }
}

fn trim(v: f64) -> String {
    let s = format!("{v:.1}");
    s.strip_suffix(".0").map(str::to_owned).unwrap_or(s)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    d: &Data,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (w, _) = root.dim_in_pixel();
    let cx = w as i32 / 2;
    root.draw(&Text::new(
        d.title.clone(),
        (cx, 12),
        font(21.0).pos(Pos::new(HPos::Center, VPos::Top)),
    ))?;
    root.draw(&Text::new(
        d.subtitle.clone(),
        (cx, 40),
        font(14.0)
            .color(&RGBColor(70, 70, 70))
            .pos(Pos::new(HPos::Center, VPos::Top)),
    ))?;
    let area = root.margin(66, 12, 12, 24);

    let nmin = d.ns.first().copied().unwrap_or(1.0);
    let nmax = d.ns.last().copied().unwrap_or(1.0);
    let (xlo, xhi) = (nmin / 1.6, nmax * 1.6);
    let ys = d.curves.iter().flat_map(|c| c.points.iter().map(|p| p.1));
    let (ymin, ymax) = ys.fold((f64::MAX, 0f64), |(a, b), y| (a.min(y), b.max(y)));
    let (ylo, yhi) = (ymin / 2.0, ymax * 2.5);
    let yticks = decade_points(ylo, yhi);
    // The x ticks are the measured robot counts themselves.
    let mut chart = ChartBuilder::on(&area)
        .x_label_area_size(52)
        .y_label_area_size(84)
        .build_cartesian_2d(
            (xlo..xhi).log_scale().with_key_points(d.ns.clone()),
            (ylo..yhi).log_scale().with_key_points(yticks),
        )?;
    chart
        .configure_mesh()
        .x_desc("robots N (count, log scale)")
        .y_desc("ticks per second (ticks/s, log scale)")
        .x_label_formatter(&|v| trim(*v))
        .y_label_formatter(&|v| fmt_count(*v))
        .label_style(font(14.0))
        .axis_desc_style(font(16.0))
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(RGBColor(225, 225, 225))
        .draw()?;

    for c in &d.curves {
        let style = ShapeStyle::from(&c.colour).stroke_width(2);
        let line: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, p.1)).collect();
        if c.dashed {
            chart.draw_series(DashedLineSeries::new(line, 8, 5, style))?;
        } else {
            chart.draw_series(LineSeries::new(line, style))?;
        }
        let colour = c.colour;
        let shape = marker_shape(c.marker);
        let sh = shape.clone();
        chart
            .draw_series(c.points.iter().filter(|p| p.2).map(|&(x, y, _)| {
                EmptyElement::at((x, y))
                    + Polygon::new(sh.clone(), ShapeStyle::from(&colour).filled())
            }))?
            .label(c.name)
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(
                        vec![(-12, 0), (12, 0)],
                        ShapeStyle::from(&colour).stroke_width(2),
                    )
                    + Polygon::new(shape.clone(), ShapeStyle::from(&colour).filled())
            });
        let hollow = closed(marker_shape(c.marker));
        chart.draw_series(c.points.iter().filter(|p| !p.2).map(|&(x, y, _)| {
            EmptyElement::at((x, y))
                + Polygon::new(hollow.clone(), ShapeStyle::from(&WHITE).filled())
                + PathElement::new(hollow.clone(), ShapeStyle::from(&colour).stroke_width(2))
        }))?;
    }
    if d.any_failed {
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?
            .label("hollow: row failed (exit code or digest)")
            .legend(|(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(
                        closed(marker_shape(Marker::Circle)),
                        ShapeStyle::from(&BLACK).stroke_width(2),
                    )
            });
    }
    // Value labels on the runtime's points.
    if let Some(rt) = d.curves.first() {
        chart.draw_series(rt.points.iter().map(|&(x, y, _)| {
            EmptyElement::at((x, y))
                + Text::new(
                    fmt_count(y.round()),
                    (-8, 6),
                    font(13.0)
                        .color(&rt.colour)
                        .pos(Pos::new(HPos::Right, VPos::Top)),
                )
        }))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(font(14.0))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(160, 160, 160))
        .margin(12)
        .draw()?;
    Ok(())
}

/// A marker's outline around (0, 0) in pixels (radius ~5 px).
fn marker_shape(m: Marker) -> Vec<(i32, i32)> {
    match m {
        Marker::Circle => (0..16)
            .map(|i| {
                let a = f64::from(i) * std::f64::consts::TAU / 16.0;
                (
                    (5.5 * a.cos()).round() as i32,
                    (5.5 * a.sin()).round() as i32,
                )
            })
            .collect(),
        Marker::Square => vec![(-5, -5), (5, -5), (5, 5), (-5, 5)],
        Marker::Triangle => vec![(0, -7), (6, 5), (-6, 5)],
        Marker::Diamond => vec![(0, -7), (6, 0), (0, 7), (-6, 0)],
    }
}

fn closed(mut v: Vec<(i32, i32)>) -> Vec<(i32, i32)> {
    if let Some(&p) = v.first() {
        v.push(p);
    }
    v
}

fn save(d: &Data, stem: &Path) -> Result<Vec<PathBuf>, String> {
    let size = (1000, 640);
    let with_ext = |ext: &str| {
        let mut s = stem.as_os_str().to_owned();
        s.push(ext);
        PathBuf::from(s)
    };
    let (svg, png) = (with_ext(".svg"), with_ext(".png"));
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| format!("{}: {e}", svg.display()))?;
        draw(&root, d).map_err(|e| format!("{}: {e}", svg.display()))?;
        root.present()
            .map_err(|e| format!("{}: {e}", svg.display()))?;
    }
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| format!("{}: {e}", png.display()))?;
        draw(&root, d).map_err(|e| format!("{}: {e}", png.display()))?;
        root.present()
            .map_err(|e| format!("{}: {e}", png.display()))?;
    }
    for p in [&svg, &png] {
        match std::fs::metadata(p) {
            Ok(m) if m.len() > 0 => {}
            _ => return Err(format!("{}: not written", p.display())),
        }
    }
    Ok(vec![svg, png])
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{USAGE}");
        return ExitCode::SUCCESS;
    }
    let [input, stem] = args.as_slice() else {
        eprintln!("{USAGE}");
        return ExitCode::from(2);
    };
    if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
        eprintln!("stress-plot: cannot load the bundled font");
        return ExitCode::from(1);
    }
    let result = load(Path::new(input)).and_then(|d| save(&d, Path::new(stem)));
    match result {
        Ok(paths) => {
            for p in paths {
                println!("{}", p.display());
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("stress-plot: {e}");
            ExitCode::from(1)
        }
    }
}
