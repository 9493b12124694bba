//! Renders every figure and the MCAP log from a real short run of the
//! narrow passage, and checks the files.

use formation::sim::{simulate, OutputOptions};
use formation::Scenario;
use plots::{design_map_plot, render_run, write_mcap, PlotError, PlotOptions, Range};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A fresh directory under cargo's per-target temp dir.
fn temp_dir(name: &str) -> PathBuf {
    let d =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("plots-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// The narrow passage cut to `ticks` ticks, simulated into a fresh dir.
fn short_run(name: &str, ticks: u64) -> PathBuf {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/narrow_passage.toml"
    );
    let mut sc = Scenario::load(Path::new(path)).expect("scenario");
    sc.max_ticks = ticks;
    let dir = temp_dir(name);
    simulate(&sc, &dir, OutputOptions::default(), &|| false).expect("simulate");
    dir
}

fn bytes(p: &Path) -> Vec<u8> {
    let b = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert!(b.len() > 100, "{} is (nearly) empty", p.display());
    b
}

/// Checks that `text` is well-formed XML (the subset an SVG writer emits:
/// an optional `<?xml ...?>` declaration, comments, elements with quoted
/// attributes, text with entity references; no DTD or CDATA) and returns
/// the name of its root element and the number of elements by name.
fn check_xml(text: &str) -> Result<(String, BTreeMap<String, usize>), String> {
    fn entity(s: &str, at: usize) -> Result<usize, String> {
        let end = s[at..].find(';').ok_or(format!("unterminated & at {at}"))? + at;
        let name = &s[at + 1..end];
        let ok = matches!(name, "amp" | "lt" | "gt" | "quot" | "apos")
            || name
                .strip_prefix("#x")
                .is_some_and(|h| u32::from_str_radix(h, 16).is_ok())
            || name
                .strip_prefix('#')
                .is_some_and(|d| d.parse::<u32>().is_ok());
        if ok {
            Ok(end + 1)
        } else {
            Err(format!("bad entity &{name}; at {at}"))
        }
    }
    fn chars_ok(s: &str, from: usize, to: usize, forbid: char) -> Result<(), String> {
        let mut i = from;
        while i < to {
            let c = s[i..].chars().next().unwrap();
            if c == '<' || c == forbid {
                return Err(format!("raw {c:?} at {i}"));
            }
            i = if c == '&' {
                entity(s, i)?
            } else {
                i + c.len_utf8()
            };
        }
        Ok(())
    }
    let name_ok = |n: &str| {
        !n.is_empty()
            && n.chars()
                .all(|c| c.is_alphanumeric() || matches!(c, '-' | '_' | ':' | '.'))
            && !n.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '.')
    };
    let mut stack: Vec<String> = Vec::new();
    let mut counts = BTreeMap::new();
    let mut root = None;
    let mut i = 0;
    while i < text.len() {
        let Some(lt) = text[i..].find('<').map(|k| k + i) else {
            chars_ok(text, i, text.len(), '\0')?;
            if !text[i..].trim().is_empty() {
                return Err("text after the root element".into());
            }
            break;
        };
        chars_ok(text, i, lt, '\0')?;
        if stack.is_empty() && !text[i..lt].trim().is_empty() {
            return Err(format!("text outside the root element at {i}"));
        }
        let rest = &text[lt..];
        if rest.starts_with("<?") {
            i = lt + rest.find("?>").ok_or("unterminated <?")? + 2;
        } else if rest.starts_with("<!--") {
            i = lt + rest.find("-->").ok_or("unterminated comment")? + 3;
        } else if rest.starts_with("<!") {
            return Err(format!("DTD or CDATA at {lt}"));
        } else if let Some(close) = rest.strip_prefix("</") {
            let end = close.find('>').ok_or("unterminated end tag")?;
            let name = close[..end].trim_end();
            match stack.pop() {
                Some(open) if open == name => {}
                open => return Err(format!("</{name}> closes {open:?} at {lt}")),
            }
            i = lt + 2 + end + 1;
        } else {
            // A start tag: name, then name="value" pairs, then > or />.
            let mut j = lt + 1;
            let name_end = text[j..]
                .find(|c: char| c.is_whitespace() || c == '>' || c == '/')
                .ok_or("unterminated tag")?
                + j;
            let name = &text[j..name_end];
            if !name_ok(name) {
                return Err(format!("bad element name {name:?} at {lt}"));
            }
            if stack.is_empty() && root.replace(name.to_owned()).is_some() {
                return Err("a second root element".into());
            }
            *counts.entry(name.to_owned()).or_insert(0) += 1;
            j = name_end;
            let mut seen = Vec::new();
            loop {
                let t = &text[j..];
                let skip = t.len() - t.trim_start().len();
                j += skip;
                let t = &text[j..];
                if t.starts_with("/>") {
                    j += 2;
                    break;
                }
                if t.starts_with('>') {
                    stack.push(name.to_owned());
                    j += 1;
                    break;
                }
                if skip == 0 {
                    return Err(format!("no space before an attribute at {j}"));
                }
                let eq = t.find('=').ok_or(format!("attribute without = at {j}"))?;
                let attr = t[..eq].trim_end();
                if !name_ok(attr) || seen.contains(&attr) {
                    return Err(format!("bad or repeated attribute {attr:?} at {j}"));
                }
                seen.push(attr);
                let v = t[eq + 1..].trim_start();
                let start = j + t.len() - v.len();
                let q = v.chars().next().filter(|c| *c == '"' || *c == '\'');
                let q = q.ok_or(format!("unquoted attribute {attr} at {j}"))?;
                let end = v[1..].find(q).ok_or("unterminated attribute value")? + start + 1;
                chars_ok(text, start + 1, end, q)?;
                j = end + 1;
            }
            i = j;
        }
    }
    if let Some(open) = stack.pop() {
        return Err(format!("<{open}> is never closed"));
    }
    Ok((root.ok_or("no root element")?, counts))
}

fn assert_svg(p: &Path) {
    let b = bytes(p);
    let text = String::from_utf8(b).expect("SVG is UTF-8");
    let (root, counts) =
        check_xml(&text).unwrap_or_else(|e| panic!("{} is not well-formed XML: {e}", p.display()));
    assert_eq!(root, "svg", "{}: root element", p.display());
    let n = |k: &str| counts.get(k).copied().unwrap_or(0);
    assert!(
        n("text") >= 8,
        "{}: {} texts (title, axes, ticks)",
        p.display(),
        n("text")
    );
    let shapes = n("line") + n("polyline") + n("rect") + n("circle") + n("polygon") + n("path");
    assert!(shapes >= 20, "{}: only {shapes} shapes", p.display());
    assert!(
        text.contains("xmlns=\"http://www.w3.org/2000/svg\""),
        "{}: no SVG namespace",
        p.display()
    );
}

#[test]
fn the_xml_check_rejects_what_it_should() {
    let ok = r#"<?xml version="1.0"?><svg xmlns="x" a='1'><!-- c --><text x="1">a &amp; b &#969;</text><g/></svg>"#;
    let (root, counts) = check_xml(ok).unwrap();
    assert_eq!((root.as_str(), counts["text"], counts["g"]), ("svg", 1, 1));
    for bad in [
        "<svg><text></svg>",
        "<svg></text>",
        "<svg>a < b</svg>",
        "<svg>a & b</svg>",
        "<svg>&nope;</svg>",
        "<svg a=1></svg>",
        "<svg a=\"1\" a=\"2\"></svg>",
        "<svg a=\"1\"b=\"2\"></svg>",
        "<svg a=\"<\"></svg>",
        "<svg></svg><svg></svg>",
        "<svg>",
        "text<svg></svg>",
        "",
    ] {
        assert!(check_xml(bad).is_err(), "accepted {bad:?}");
    }
}

fn assert_png(p: &Path) {
    let b = bytes(p);
    assert_eq!(
        &b[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        p.display()
    );
}

fn assert_gif(p: &Path) {
    let b = bytes(p);
    assert_eq!(&b[..6], b"GIF89a", "{} is not a GIF89a", p.display());
}

const FIGURES: [&str; 6] = [
    "trajectories",
    "fpf",
    "passage",
    "forces",
    "distances",
    "deviation",
];

#[test]
fn renders_every_figure_as_svg_and_png() {
    // 3500 ticks take the formation through the gap.
    let dir = short_run("all", 3500);
    let files = render_run(&dir, &PlotOptions { png: true }).expect("render");
    let plots = dir.join("plots");
    for f in FIGURES {
        let svg = plots.join(format!("{f}.svg"));
        let png = plots.join(format!("{f}.png"));
        assert!(
            files.contains(&svg) && files.contains(&png),
            "{f} missing from {files:?}"
        );
        assert_svg(&svg);
        assert_png(&png);
    }
    assert!(files.contains(&plots.join("run.gif")));
    assert_gif(&plots.join("run.gif"));
    assert_eq!(files.len(), 2 * FIGURES.len() + 1);
}

#[test]
fn svg_only_by_default_and_no_passage_without_obstacles() {
    let dir = short_run("svg", 400);
    let files = render_run(&dir, &PlotOptions::default()).expect("render");
    assert!(files
        .iter()
        .all(|f| f.extension().is_some_and(|e| e == "svg" || e == "gif")));
    assert!(files.iter().any(|f| f.ends_with("plots/passage.svg")));
    // The same run without obstacles: no passage figure.
    let text = std::fs::read_to_string(dir.join("scenario.json")).unwrap();
    let mut sc = Scenario::from_canonical_json(&text).unwrap();
    sc.obstacles.clear();
    let free = temp_dir("free");
    simulate(&sc, &free, OutputOptions::default(), &|| false).unwrap();
    let files = render_run(&free, &PlotOptions::default()).expect("render");
    assert!(!files.iter().any(|f| f.ends_with("plots/passage.svg")));
    assert_svg(&free.join("plots/fpf.svg"));
}

/// Drops robot 2 from the trace after tick 200, as a failed robot would.
fn kill_robot(dir: &Path, robot: i64, after: u64) {
    let p = dir.join("trace.csv");
    let text = std::fs::read_to_string(&p).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            let f: Vec<&str> = l.split(',').collect();
            match (f[0].parse::<u64>(), f[1].parse::<i64>()) {
                (Ok(t), Ok(id)) => !(id == robot && t > after),
                _ => true,
            }
        })
        .collect();
    std::fs::write(&p, kept.join("\n") + "\n").unwrap();
    // The edited trace is no longer the one the metrics' digest names.
    forget_digest(dir);
}

/// Drops `trace_digest` from a run's metrics.json (after editing its trace
/// by hand, as these tests do to fake a fault).
fn forget_digest(dir: &Path) {
    let p = dir.join("metrics.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    m["trace_digest"] = serde_json::Value::Null;
    std::fs::write(&p, m.to_string()).unwrap();
}

#[test]
fn a_trace_of_another_run_is_refused() {
    // The issue's case: two runs into one directory, the second without a
    // trace: its metrics.json does not describe the trace left behind.
    let dir = short_run("mixed", 300);
    let other = short_run("mixed-other", 200);
    std::fs::copy(other.join("metrics.json"), dir.join("metrics.json")).unwrap();
    let e = plots::render_run(&dir, &plots::PlotOptions { png: false }).expect_err("refused");
    assert!(e.to_string().contains("is not the trace of"), "{e}");
    // Its own metrics are accepted.
    plots::render_run(&other, &plots::PlotOptions { png: false }).expect("own trace");
}

/// One field of a protobuf message on the wire.
#[derive(Debug, Clone, Copy)]
enum Wire<'a> {
    Varint(u64),
    Fixed64(u64),
    Fixed32(u32),
    Len(&'a [u8]),
}

fn read_varint(b: &[u8], at: &mut usize) -> u64 {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = b[*at];
        *at += 1;
        v |= u64::from(byte & 0x7f) << shift;
        if byte & 0x80 == 0 {
            return v;
        }
    }
    panic!("varint too long")
}

/// Decodes the fields of one protobuf message (panics on malformed input).
fn fields(b: &[u8]) -> Vec<(u32, Wire<'_>)> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < b.len() {
        let tag = read_varint(b, &mut at);
        let field = u32::try_from(tag >> 3).unwrap();
        let w = match tag & 7 {
            0 => Wire::Varint(read_varint(b, &mut at)),
            1 => {
                at += 8;
                Wire::Fixed64(u64::from_le_bytes(b[at - 8..at].try_into().unwrap()))
            }
            2 => {
                let n = usize::try_from(read_varint(b, &mut at)).unwrap();
                at += n;
                Wire::Len(&b[at - n..at])
            }
            5 => {
                at += 4;
                Wire::Fixed32(u32::from_le_bytes(b[at - 4..at].try_into().unwrap()))
            }
            t => panic!("wire type {t}"),
        };
        assert!(at <= b.len(), "field {field} runs past the message");
        out.push((field, w));
    }
    out
}

fn all<'a>(b: &'a [u8], field: u32) -> Vec<Wire<'a>> {
    fields(b)
        .into_iter()
        .filter(|(f, _)| *f == field)
        .map(|(_, w)| w)
        .collect()
}

fn one<'a>(b: &'a [u8], field: u32) -> Option<Wire<'a>> {
    let v = all(b, field);
    assert!(v.len() <= 1, "field {field} repeated");
    v.first().copied()
}

fn sub(b: &[u8], field: u32) -> &[u8] {
    match one(b, field) {
        Some(Wire::Len(s)) => s,
        None => &[],
        w => panic!("field {field} is {w:?}, not a message"),
    }
}

fn uint(b: &[u8], field: u32) -> u64 {
    match one(b, field) {
        Some(Wire::Varint(v)) => v,
        None => 0,
        w => panic!("field {field} is {w:?}, not a varint"),
    }
}

fn double(b: &[u8], field: u32) -> Option<f64> {
    match one(b, field) {
        Some(Wire::Fixed64(v)) => Some(f64::from_bits(v)),
        None => None,
        w => panic!("field {field} is {w:?}, not a double"),
    }
}

/// A proto3 `double` without presence: absent reads as 0 (encoders such
/// as prost leave fields equal to their default out).
fn dbl(b: &[u8], field: u32) -> f64 {
    double(b, field).unwrap_or(0.0)
}

fn string(b: &[u8], field: u32) -> String {
    String::from_utf8(sub(b, field).to_vec()).expect("UTF-8 string")
}

/// Nanoseconds of a `google.protobuf.Timestamp`.
fn stamp_ns(ts: &[u8]) -> u64 {
    uint(ts, 1) * 1_000_000_000 + uint(ts, 2)
}

/// The points of a `foxglove.PointCloud` (x, y, z float64 at 0, 8, 16).
fn cloud_points(m: &[u8]) -> Vec<[f64; 3]> {
    let names: Vec<(String, u32, u64)> = all(m, 5)
        .into_iter()
        .map(|w| match w {
            Wire::Len(f) => {
                let off = match one(f, 2) {
                    Some(Wire::Fixed32(o)) => o,
                    None => 0,
                    w => panic!("offset {w:?}"),
                };
                (string(f, 1), off, uint(f, 3))
            }
            w => panic!("{w:?}"),
        })
        .collect();
    let want: Vec<(String, u32, u64)> =
        vec![("x".into(), 0, 8), ("y".into(), 8, 8), ("z".into(), 16, 8)];
    assert_eq!(names, want, "x, y, z as FLOAT64");
    assert!(
        matches!(one(m, 4), Some(Wire::Fixed32(24))),
        "point_stride 24"
    );
    let data = sub(m, 6);
    assert_eq!(data.len() % 24, 0);
    data.chunks(24)
        .map(|p| {
            let f = |k: usize| f64::from_le_bytes(p[8 * k..8 * k + 8].try_into().unwrap());
            [f(0), f(1), f(2)]
        })
        .collect()
}

#[test]
fn a_lost_robot_is_drawn_and_logged() {
    let dir = short_run("lost", 600);
    kill_robot(&dir, 2, 200);
    let files = render_run(&dir, &PlotOptions::default()).expect("render");
    assert_gif(&dir.join("plots/run.gif"));
    assert!(files.len() >= 7);
    let mcap = write_mcap(&dir).expect("mcap");
    let data = std::fs::read(mcap).unwrap();
    let mut events = Vec::new();
    let mut robot2 = 0;
    let mut robots_after = None;
    for m in mcap::MessageStream::new(&data).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/events" => events.push((
                m.log_time,
                uint(&m.data, 2),
                string(&m.data, 3),
                string(&m.data, 4),
            )),
            "/robot/2/pose" => robot2 += 1,
            "/points/robots" if m.log_time == 3_000_000_000 => {
                robots_after = Some(cloud_points(&m.data).len());
            }
            _ => {}
        }
    }
    assert_eq!(robot2, 201, "robot 2 is in the trace for ticks 0..=200");
    assert_eq!(robots_after, Some(4), "4 robots in the cloud at tick 300");
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0].0, 2_000_000_000, "lost after tick 200 = 2 s");
    assert_eq!(events[0].1, 4, "level ERROR");
    assert!(events[0].2.contains("robot 2"), "{}", events[0].2);
    assert_eq!(events[0].3, "robot/2");
}

/// Every file (`FileDescriptorProto.name`) of a FileDescriptorSet and, per
/// file, its package and message names.
fn descriptor_files(set: &[u8]) -> Vec<(String, String, Vec<String>)> {
    all(set, 1)
        .into_iter()
        .map(|w| match w {
            Wire::Len(file) => {
                let messages = all(file, 4)
                    .into_iter()
                    .map(|m| match m {
                        Wire::Len(m) => string(m, 1),
                        w => panic!("{w:?}"),
                    })
                    .collect();
                (string(file, 1), string(file, 2), messages)
            }
            w => panic!("{w:?}"),
        })
        .collect()
}

#[test]
fn mcap_schemas_are_protobuf_file_descriptor_sets() {
    let dir = short_run("schemas", 20);
    let data = std::fs::read(write_mcap(&dir).expect("mcap")).unwrap();
    let summary = mcap::Summary::read(&data).unwrap().expect("summary");
    let mut names: Vec<String> = summary.schemas.values().map(|s| s.name.clone()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "formation.TickMetrics",
            "foxglove.Log",
            "foxglove.PointCloud",
            "foxglove.PoseInFrame",
            "foxglove.SceneUpdate"
        ]
    );
    for s in summary.schemas.values() {
        assert_eq!(s.encoding, "protobuf", "{}", s.name);
        let files = descriptor_files(&s.data);
        let (package, message) = s.name.split_once('.').unwrap();
        // The message's own file comes last, after everything it imports.
        let (file, pkg, messages) = files.last().expect("files");
        assert_eq!(file, &format!("{package}/{message}.proto"));
        assert_eq!(pkg, package);
        assert!(messages.iter().any(|m| m == message), "{messages:?}");
        let names: Vec<&str> = files.iter().map(|f| f.0.as_str()).collect();
        assert!(
            names.contains(&"google/protobuf/timestamp.proto"),
            "{names:?}"
        );
        for (k, f) in files.iter().enumerate() {
            assert!(!names[..k].contains(&f.0.as_str()), "{} twice", f.0);
        }
    }
    for c in summary.channels.values() {
        assert_eq!(c.message_encoding, "protobuf", "{}", c.topic);
    }
}

#[test]
fn mcap_round_trip() {
    let dir = short_run("mcap", 300);
    // Without a route (see `mcap_route_replans_and_stall` for one).
    edit_metrics(&dir, |m| {
        m.remove("route");
    });
    let path = write_mcap(&dir).expect("mcap");
    assert_eq!(path, dir.join("run.mcap"));
    let data = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&data).unwrap().expect("summary");
    let topics: BTreeMap<String, (String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            (c.topic.clone(), (schema, c.message_encoding.clone()))
        })
        .collect();
    let mut want = vec![
        "/virtual_agent/pose".to_owned(),
        "/obstacles".to_owned(),
        "/metrics".to_owned(),
        "/events".to_owned(),
        "/points/robots".to_owned(),
        "/points/virtual_agent".to_owned(),
        "/points/obstacles".to_owned(),
        "/shape".to_owned(),
    ];
    want.extend((0..5).map(|r| format!("/robot/{r}/pose")));
    want.sort();
    assert_eq!(topics.keys().cloned().collect::<Vec<_>>(), want);
    assert_eq!(topics["/robot/3/pose"].0, "foxglove.PoseInFrame");
    assert_eq!(topics["/virtual_agent/pose"].0, "foxglove.PoseInFrame");
    assert_eq!(topics["/points/robots"].0, "foxglove.PointCloud");
    assert_eq!(topics["/points/obstacles"].0, "foxglove.PointCloud");
    assert_eq!(topics["/obstacles"].0, "foxglove.SceneUpdate");
    assert_eq!(topics["/events"].0, "foxglove.Log");
    assert_eq!(topics["/metrics"].0, "formation.TickMetrics");
    assert_eq!(topics["/shape"].0, "foxglove.SceneUpdate");
    assert!(topics.values().all(|(_, enc)| enc == "protobuf"));

    // The trace, to compare positions with.
    let trace = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    let mut states: BTreeMap<(u64, i64), [f64; 4]> = BTreeMap::new();
    for l in trace.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let v = |k: usize| f[k].parse::<f64>().unwrap();
        states.insert(
            (f[0].parse().unwrap(), f[1].parse().unwrap()),
            [v(2), v(3), v(4), v(5)],
        );
    }

    // Every message: counts, timestamps (tick * dt in ns) and contents.
    let ticks = 301u64; // 0..=300
    let mut count: BTreeMap<String, u64> = BTreeMap::new();
    let mut last: BTreeMap<String, u64> = BTreeMap::new();
    for m in mcap::MessageStream::new(&data).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        let n = *count.get(&topic).unwrap_or(&0);
        let b = &m.data[..];
        if topic == "/shape" {
            // The ring here never changes: every 10th tick.
            assert_eq!(m.log_time, n * 100_000_000, "{topic} message {n}");
            assert_eq!(stamp_ns(sub(sub(b, 2), 1)), m.log_time, "{topic} timestamp");
        } else if topic != "/obstacles" && topic != "/events" {
            // The n-th message of a per-tick topic is tick n (and
            // `/points/obstacles` is at tick 0).
            assert_eq!(m.log_time, n * 10_000_000, "{topic} message {n}");
            assert_eq!(m.publish_time, m.log_time);
            assert_eq!(stamp_ns(sub(b, 1)), m.log_time, "{topic} timestamp");
        }
        let id = topic
            .strip_prefix("/robot/")
            .and_then(|t| t.strip_suffix("/pose"))
            .map(|r| r.parse::<i64>().unwrap())
            .or((topic == "/virtual_agent/pose").then_some(-1));
        if let Some(id) = id {
            assert_eq!(string(b, 2), "world");
            let pose = sub(b, 3);
            let (p, q) = (sub(pose, 1), sub(pose, 2));
            let s = states[&(n, id)];
            assert_eq!(dbl(p, 1), s[0], "{topic} x at tick {n}");
            assert_eq!(dbl(p, 2), s[1], "{topic} y at tick {n}");
            assert_eq!(dbl(p, 3), 0.0);
            let (qz, qw) = (dbl(q, 3), dbl(q, 4));
            assert!((qz * qz + qw * qw - 1.0).abs() < 1e-12, "unit quaternion");
            if s[2] != 0.0 || s[3] != 0.0 {
                let yaw = 2.0 * qz.atan2(qw);
                assert!((yaw - s[3].atan2(s[2])).abs() < 1e-9, "heading");
            }
        }
        match topic.as_str() {
            "/metrics" => {
                assert_eq!(uint(b, 2), n, "tick");
                assert!((dbl(b, 3) - n as f64 * 0.01).abs() < 1e-9);
                assert_eq!(uint(b, 4), 5, "members");
                for f in 5..=7 {
                    assert!(double(b, f).unwrap().is_finite());
                }
            }
            "/points/robots" => {
                let pts = cloud_points(b);
                assert_eq!(pts.len(), 5);
                for (r, p) in pts.iter().enumerate() {
                    let s = states[&(n, r as i64)];
                    assert_eq!(*p, [s[0], s[1], 0.0], "robot {r} at tick {n}");
                }
            }
            "/points/virtual_agent" => {
                let s = states[&(n, -1)];
                assert_eq!(cloud_points(b), [[s[0], s[1], 0.0]]);
            }
            "/points/obstacles" => {
                // The wall of the narrow passage, every 2 cm at most.
                let pts = cloud_points(b);
                assert!(pts.len() > 100, "{}", pts.len());
                for w in pts.windows(2) {
                    let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
                    assert!(d <= 0.02 + 1e-9 || d > 0.2, "gap {d}");
                }
            }
            "/obstacles" => {
                let entities = all(b, 2);
                assert!(!entities.is_empty());
                for e in entities {
                    let Wire::Len(e) = e else { panic!() };
                    assert_eq!(string(e, 2), "world");
                    assert!(string(e, 3).starts_with("obstacle/"));
                    let lines = all(e, 11).len() + all(e, 9).len();
                    assert_eq!(lines, 1, "one primitive per obstacle");
                }
            }
            _ => {}
        }
        if let Some(&prev) = last.get(&topic) {
            assert!(m.log_time >= prev, "{topic} goes back in time");
        }
        last.insert(topic.clone(), m.log_time);
        *count.entry(topic).or_default() += 1;
    }
    for r in 0..5 {
        assert_eq!(count[&format!("/robot/{r}/pose")], ticks);
    }
    assert_eq!(count["/virtual_agent/pose"], ticks);
    assert_eq!(count["/points/robots"], ticks);
    assert_eq!(count["/points/virtual_agent"], ticks);
    assert_eq!(count["/metrics"], ticks);
    assert_eq!(
        count["/shape"],
        ticks.div_ceil(10),
        "the shape every 10th tick"
    );
    assert_eq!(count["/obstacles"], 1);
    assert_eq!(count["/points/obstacles"], 1);
    assert_eq!(count.get("/events"), None, "no failures in a reference run");
    assert_eq!(last["/virtual_agent/pose"], 3_000_000_000);
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, 9 * ticks + 2 + ticks.div_ceil(10));
    // Every message decodes against its channel's schema.
    let decoded = decode_all(&data);
    assert_eq!(
        decoded.values().map(Vec::len).sum::<usize>() as u64,
        9 * ticks + 2 + ticks.div_ceil(10)
    );
}

#[test]
fn design_map_svg_and_png() {
    let dir = temp_dir("design");
    let kv = Range {
        start: 1.05,
        end: 2.5,
        count: 25,
    };
    let vs = Range {
        start: 1.05,
        end: 2.5,
        count: 25,
    };
    let svg = dir.join("sub/design_map.svg");
    design_map_plot(&svg, kv, vs).expect("svg");
    assert_svg(&svg);
    let png = dir.join("design_map.png");
    design_map_plot(&png, kv, vs).expect("png");
    assert_png(&png);
    let bad = Range {
        start: 1.0,
        end: 1.0,
        count: 10,
    };
    assert!(matches!(
        design_map_plot(&svg, bad, vs),
        Err(PlotError::Invalid { name: "kv", .. })
    ));
    let bad = Range {
        start: f64::NAN,
        end: 2.0,
        count: 10,
    };
    assert!(matches!(
        design_map_plot(&svg, kv, bad),
        Err(PlotError::Invalid {
            name: "varsigma",
            ..
        })
    ));
}

#[test]
fn bad_run_directories_are_errors_not_panics() {
    let dir = temp_dir("bad");
    assert!(matches!(
        render_run(&dir, &PlotOptions::default()),
        Err(PlotError::Read { .. })
    ));
    let run = short_run("bad-trace", 50);
    std::fs::write(
        run.join("trace.csv"),
        "tick,id,x,y,vx,vy\n0,-1,zero,0,0,0\n",
    )
    .unwrap();
    assert!(matches!(
        render_run(&run, &PlotOptions::default()),
        Err(PlotError::Parse { line: 2, .. })
    ));
    std::fs::write(run.join("trace.csv"), "tick,id,x,y,vx,vy\n").unwrap();
    assert!(matches!(write_mcap(&run), Err(PlotError::Empty { .. })));
    std::fs::write(run.join("scenario.json"), "{}").unwrap();
    assert!(matches!(
        render_run(&run, &PlotOptions::default()),
        Err(PlotError::Scenario { .. })
    ));
}

/// Rewrites the run's `metrics.json` with `f`.
fn edit_metrics(dir: &Path, f: impl FnOnce(&mut serde_json::Map<String, serde_json::Value>)) {
    let p = dir.join("metrics.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(m.as_object_mut().expect("metrics.json is an object"));
    std::fs::write(&p, serde_json::to_string_pretty(&m).unwrap()).unwrap();
}

/// `(x, y)` of trace id `id` at `tick`.
fn trace_pos(dir: &Path, tick: u64, id: i64) -> [f64; 2] {
    let trace = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    trace
        .lines()
        .skip(1)
        .find_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse::<u64>().ok()? == tick && f[1].parse::<i64>().ok()? == id)
                .then(|| [f[2].parse().unwrap(), f[3].parse().unwrap()])
        })
        .expect("traced")
}

/// A run with a synthetic route (see [`routed_run`]).
struct Routed {
    dir: PathBuf,
    /// The replans' ticks: one that found a detour (at moment II), one
    /// that found nothing, so the route is kept (at moment IV), and one
    /// after the trace's end (after every moment).
    replans: [u64; 3],
    /// The stall's tick.
    stall: u64,
}

/// Seconds of `tick` at the narrow passage's dt, as the figures print them.
fn secs(tick: u64) -> String {
    format!("{:.1}", tick as f64 * 0.01)
}

/// The narrow passage through the gap (3500 ticks) whose `metrics.json`
/// holds a synthetic route through the gap (5 waypoints, a gate at the
/// gap), three replans and a stall of robot 3.
fn routed_run(name: &str) -> Routed {
    let dir = short_run(name, 3500);
    // The moments of the passage figure, from the run's own deviation.
    let rows = std::fs::read_to_string(dir.join("ticks.csv")).unwrap();
    let (ticks, dev): (Vec<u64>, Vec<f64>) = rows
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse::<u64>().unwrap(), f[5].parse::<f64>().unwrap())
        })
        .unzip();
    assert!(rows.starts_with("tick,t,members,min_robot_distance,min_obstacle_clearance,deviation"));
    let m = plots::five_moments(&ticks, &dev);
    assert!(m[0] > 0 && m[4] < 3400, "moments {m:?}");
    let replans = [m[1], m[3], 5000];
    let stall = 3400;
    let from = trace_pos(&dir, replans[0], -1);
    let stuck = trace_pos(&dir, stall, 3);
    edit_metrics(&dir, |m| {
        m.insert(
            "route".into(),
            serde_json::json!({
                "waypoints": [[-4.0, 0.0], [-0.3, 0.0], [0.0, 0.0], [0.3, 0.0], [4.0, 0.0]],
                "gates": [2],
                "length": 8.0, "clearance": 0.45, "squeezes": true,
                "agent_path_length": 2.0, "agent_safety_ticks": 0,
                "replans": [
                    {"tick": replans[0], "reason": "the virtual agent made no progress",
                     "waypoints": [from, [-1.0, -0.25], [0.0, -0.1], [4.0, 0.0]], "squeezes": true},
                    {"tick": replans[1], "reason": "no route from here",
                     "waypoints": [], "squeezes": false},
                    {"tick": replans[2], "reason": "late",
                     "waypoints": [[-2.0, 0.5], [4.0, 0.0]], "squeezes": false}
                ]
            }),
        );
        m.insert(
            "stall".into(),
            serde_json::json!({
                "tick": stall,
                "reason": "the robots lagging behind their places came no closer for 30.0 s",
                "robots": [{"robot": 3, "pos": stuck, "lag": 0.4, "stalled_s": 30.0}]
            }),
        );
    });
    Routed {
        dir,
        replans,
        stall,
    }
}

/// The trimmed contents of the `<text>` elements of an SVG.
fn svg_texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            let body = &t[t.find('>')? + 1..];
            Some(body[..body.find("</text>")?].trim().to_owned())
        })
        .collect()
}

/// The route's colour in the SVG figures (teal).
const ROUTE_STROKE: &str = "stroke=\"#008080\"";

#[test]
fn a_planned_route_is_drawn() {
    let Routed {
        dir,
        replans,
        stall,
    } = routed_run("route");
    let files = render_run(&dir, &PlotOptions { png: true }).expect("render");
    assert_eq!(files.len(), 2 * FIGURES.len() + 1);
    let plots = dir.join("plots");
    assert_gif(&plots.join("run.gif"));
    for f in ["trajectories", "passage"] {
        let svg = plots.join(format!("{f}.svg"));
        assert_svg(&svg);
        assert_png(&plots.join(format!("{f}.png")));
        let text = std::fs::read_to_string(&svg).unwrap();
        let texts = svg_texts(&text);
        for want in [
            "route".to_owned(),
            "route gate".to_owned(),
            "stalled robot".to_owned(),
            format!("at t = {} s", secs(stall)),
            // The replan that found a route and the failed one.
            format!("replan at t = {} s", secs(replans[0])),
            format!("replan at t = {} s:", secs(replans[1])),
            "none found, route kept".to_owned(),
        ] {
            assert!(texts.contains(&want), "{f}: no {want:?} in {texts:?}");
        }
        // The dashed route: many teal dashes.
        let dashes = text.matches(ROUTE_STROKE).count();
        assert!(dashes >= 20, "{f}: {dashes} teal route dashes");
    }
    let traj = svg_texts(&std::fs::read_to_string(plots.join("trajectories.svg")).unwrap());
    let passage = svg_texts(&std::fs::read_to_string(plots.join("passage.svg")).unwrap());
    // The replan after the trace's end: in the trajectories, not with the
    // five moments (all before it).
    let late = format!("replan at t = {} s", secs(replans[2]));
    assert!(traj.contains(&late), "{traj:?}");
    assert!(!passage.iter().any(|t| t.contains(&late)), "{passage:?}");
    assert!(traj.iter().any(|t| t == "robot 3 stalled"));
    // With the moments a replan is listed with the moments after it.
    assert!(
        passage.iter().any(|t| t.starts_with("(moments ")),
        "{passage:?}"
    );
}

#[test]
fn a_run_without_a_route_draws_none() {
    let dir = routed_run("no-route").dir;
    // `null` (routing disabled) and missing (older runs) alike.
    for missing in [false, true] {
        edit_metrics(&dir, |m| {
            if missing {
                m.remove("route");
                m.remove("stall");
            } else {
                m.insert("route".into(), serde_json::Value::Null);
                m.insert("stall".into(), serde_json::Value::Null);
            }
        });
        render_run(&dir, &PlotOptions::default()).expect("render");
        for f in ["trajectories", "passage"] {
            let svg = dir.join(format!("plots/{f}.svg"));
            assert_svg(&svg);
            let text = std::fs::read_to_string(&svg).unwrap();
            let texts = svg_texts(&text);
            assert!(texts.iter().any(|t| t == "virtual agent path"), "{f}");
            assert!(
                !texts.iter().any(|t| t.starts_with("route")),
                "{f}: a route legend"
            );
            assert!(!text.contains("replan"), "{f}: a replan legend");
            assert!(!text.contains("stalled"), "{f}: a stall");
            assert!(!text.contains(ROUTE_STROKE), "{f}: a route drawn");
        }
        let data = std::fs::read(write_mcap(&dir).expect("mcap")).unwrap();
        let summary = mcap::Summary::read(&data).unwrap().expect("summary");
        assert!(summary.channels.values().all(|c| c.topic != "/route"));
    }
    // No metrics.json at all.
    std::fs::remove_file(dir.join("metrics.json")).unwrap();
    render_run(&dir, &PlotOptions::default()).expect("render");
    write_mcap(&dir).expect("mcap");
}

/// The fields of the messages of a FileDescriptorSet, by full name
/// (`.package.Message`): field number to (label, type, type name).
type Schema = BTreeMap<String, BTreeMap<u32, (u64, u64, String)>>;

fn schema_of(set: &[u8]) -> Schema {
    fn message(prefix: &str, m: &[u8], out: &mut Schema) {
        let name = format!("{prefix}.{}", string(m, 1));
        let mut fields = BTreeMap::new();
        for f in all(m, 2) {
            let Wire::Len(f) = f else { panic!("{f:?}") };
            let number = u32::try_from(uint(f, 3)).unwrap();
            fields.insert(number, (uint(f, 4), uint(f, 5), string(f, 6)));
        }
        for n in all(m, 3) {
            let Wire::Len(n) = n else { panic!("{n:?}") };
            message(&name, n, out);
        }
        out.insert(name, fields);
    }
    let mut out = Schema::new();
    for file in all(set, 1) {
        let Wire::Len(file) = file else {
            panic!("{file:?}")
        };
        let package = string(file, 2);
        let prefix = if package.is_empty() {
            String::new()
        } else {
            format!(".{package}")
        };
        for m in all(file, 4) {
            let Wire::Len(m) = m else { panic!("{m:?}") };
            message(&prefix, m, &mut out);
        }
    }
    out
}

/// Checks that `b` decodes as the message `name` of `schema`: every field
/// is declared, with its wire type, singular fields at most once, strings
/// UTF-8 and sub-messages (recursively) valid.
fn check_message(schema: &Schema, name: &str, b: &[u8]) -> Result<(), String> {
    let decl = schema.get(name).ok_or(format!("no message {name}"))?;
    let mut seen = Vec::new();
    for (number, wire) in fields(b) {
        let (label, ty, type_name) = decl
            .get(&number)
            .ok_or(format!("{name}: undeclared field {number}"))?;
        let repeated = *label == 3;
        if !repeated {
            if seen.contains(&number) {
                return Err(format!("{name}: singular field {number} repeated"));
            }
            seen.push(number);
        }
        let ok = match (ty, wire) {
            (3 | 4 | 5 | 8 | 13 | 14 | 17 | 18, Wire::Varint(_)) => true,
            (1 | 6 | 16, Wire::Fixed64(_)) => true,
            (2 | 7 | 15, Wire::Fixed32(_)) => true,
            (9, Wire::Len(s)) => std::str::from_utf8(s).is_ok(),
            (12, Wire::Len(_)) => true,
            (11, Wire::Len(s)) => {
                check_message(schema, type_name, s)?;
                true
            }
            // A packed repeated scalar.
            (_, Wire::Len(_)) => repeated && !matches!(ty, 9 | 11 | 12),
            _ => false,
        };
        if !ok {
            return Err(format!("{name}: field {number} of type {ty} as {wire:?}"));
        }
    }
    Ok(())
}

#[test]
fn the_schema_check_rejects_what_it_should() {
    let dir = short_run("schema-check", 5);
    let data = std::fs::read(write_mcap(&dir).expect("mcap")).unwrap();
    let summary = mcap::Summary::read(&data).unwrap().expect("summary");
    let log = summary
        .schemas
        .values()
        .find(|s| s.name == "foxglove.Log")
        .expect("Log schema");
    let schema = schema_of(&log.data);
    let good = [0x10, 0x03, 0x1a, 0x02, b'h', b'i'];
    assert_eq!(check_message(&schema, ".foxglove.Log", &good), Ok(()));
    for bad in [
        &[0x10, 0x03, 0x10, 0x04][..],       // level twice
        &[0x78, 0x01][..],                   // field 15
        &[0x1a, 0x02, 0xff, 0xfe][..],       // message not UTF-8
        &[0x11, 0, 0, 0, 0, 0, 0, 0, 0][..], // level as a double
        &[0x0a, 0x02, 0x28, 0x01][..],       // Timestamp field 5
    ] {
        assert!(
            check_message(&schema, ".foxglove.Log", bad).is_err(),
            "{bad:?}"
        );
    }
}

/// Checks every message of an MCAP file against its channel's schema and
/// returns the messages by topic as (log time, data).
fn decode_all(data: &[u8]) -> BTreeMap<String, Vec<(u64, Vec<u8>)>> {
    let mut schemas: BTreeMap<String, Schema> = BTreeMap::new();
    let mut out: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(data).unwrap() {
        let m = m.unwrap();
        let s = m.channel.schema.as_ref().expect("a schema");
        assert_eq!(s.encoding, "protobuf");
        let schema = schemas
            .entry(s.name.clone())
            .or_insert_with(|| schema_of(&s.data));
        check_message(schema, &format!(".{}", s.name), &m.data)
            .unwrap_or_else(|e| panic!("{}: {e}", m.channel.topic));
        out.entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, m.data.to_vec()));
    }
    out
}

#[test]
fn mcap_route_replans_and_stall() {
    let Routed {
        dir,
        replans,
        stall,
    } = routed_run("mcap-route");
    let ns = |tick: u64| tick * 10_000_000;
    let data = std::fs::read(write_mcap(&dir).expect("mcap")).unwrap();
    let summary = mcap::Summary::read(&data).unwrap().expect("summary");
    let route_ch = summary
        .channels
        .values()
        .find(|c| c.topic == "/route")
        .expect("a /route channel");
    assert_eq!(
        route_ch.schema.as_ref().map(|s| s.name.as_str()),
        Some("foxglove.SceneUpdate")
    );
    let topics = decode_all(&data);
    // The first plan at 0; then the detour; the failed replan keeps it;
    // then the late one (after the trace).
    let routes = &topics["/route"];
    let times: Vec<u64> = routes.iter().map(|r| r.0).collect();
    assert_eq!(times, [0, ns(replans[0]), ns(replans[1]), ns(replans[2])]);
    let from = trace_pos(&dir, replans[0], -1);
    let mut points = Vec::new();
    for (t, b) in routes {
        assert!(all(b, 1).is_empty(), "no deletions");
        let entities = all(b, 2);
        assert_eq!(entities.len(), 1);
        let Wire::Len(e) = entities[0] else { panic!() };
        assert_eq!(string(e, 3), "route", "a stable entity id");
        assert_eq!(string(e, 2), "world");
        assert_eq!(stamp_ns(sub(e, 1)), *t);
        assert_eq!(stamp_ns(sub(e, 4)), 0, "no lifetime: until replaced");
        let lines = all(e, 11);
        assert_eq!(lines.len(), 1);
        let Wire::Len(line) = lines[0] else { panic!() };
        assert_eq!(uint(line, 1), 0, "LINE_STRIP");
        let pts: Vec<[f64; 2]> = all(line, 5)
            .into_iter()
            .map(|w| {
                let Wire::Len(p) = w else { panic!() };
                [dbl(p, 1), dbl(p, 2)]
            })
            .collect();
        points.push((pts, all(e, 9).len()));
    }
    let counts: Vec<(usize, usize)> = points.iter().map(|(p, g)| (p.len(), *g)).collect();
    // (points, gate spheres)
    assert_eq!(counts, [(5, 1), (4, 0), (4, 0), (2, 0)]);
    assert_eq!(points[0].0[2], [0.0, 0.0]);
    assert_eq!(
        points[1].0[0], from,
        "the detour starts where the agent was"
    );
    assert_eq!(points[1].0, points[2].0, "a failed replan keeps the route");

    let events: Vec<(u64, u64, String)> = topics["/events"]
        .iter()
        .map(|(t, b)| (*t, uint(b, 2), string(b, 3)))
        .collect();
    assert_eq!(events.len(), 4, "{events:?}");
    assert_eq!(events[0].0, ns(replans[0]));
    assert_eq!(events[0].1, 3, "WARNING");
    assert_eq!(
        events[0].2,
        format!(
            "replanned at tick {}: the virtual agent made no progress",
            replans[0]
        )
    );
    assert!(events[1]
        .2
        .starts_with(&format!("replanned at tick {}: no route", replans[1])));
    assert_eq!(events[2].0, ns(stall));
    assert_eq!(events[2].1, 4, "ERROR");
    assert!(
        events[2]
            .2
            .starts_with(&format!("stalled at tick {stall}: the robots lagging"))
            && events[2].2.contains("; robots 3 at ("),
        "{}",
        events[2].2
    );
    assert_eq!(events[3].0, ns(replans[2]));
    assert!(events[3].2.starts_with("replanned at tick 5000: late"));
}
