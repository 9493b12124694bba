//! `coordinator sweep`: rows that agree with `simulate`, invalid cells
//! recorded, refused paths, Ctrl-C and resume. Tiny grids of short runs.

use e2e_tests::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(60);

fn coordinator(args: &[&str]) -> Ran {
    run(Command::new(bin("coordinator")).args(args), T)
}

/// `scenarios/passage.toml` with `max_ticks` and the seed changed, in `dir`.
fn passage(dir: &Path, max_ticks: u64, seed: u64, count: usize) -> PathBuf {
    let text = std::fs::read_to_string(scenario("passage.toml"))
        .unwrap()
        .replace("max_ticks = 30000", &format!("max_ticks = {max_ticks}"))
        .replace("seed = 1,", &format!("seed = {seed},"))
        .replace("count = 5", &format!("count = {count}"));
    let p = dir.join(format!("passage-{seed}-{count}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

fn rows(out: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(out.join("sweep.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn rows_agree_with_simulate_and_an_invalid_cell_is_recorded() {
    let d = temp_dir("sweep");
    let base = passage(&d, 1500, 1, 5);
    let out = d.join("out");
    let r = coordinator(&[
        "sweep",
        s(&base),
        "--vary",
        "robots.count=0,3,4",
        "--seeds",
        "2",
        "--out",
        s(&out),
        "--json",
    ]);
    r.expect_code(0);
    let summary: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(summary["recorded"], 6, "{summary}");
    let rows = rows(&out);
    assert_eq!(rows.len(), 6);
    for row in &rows[..2] {
        assert_eq!(row["verdict"], "invalid");
        assert!(
            row["message"].as_str().unwrap().contains("robots.count"),
            "{row}"
        );
    }
    // Run 5: robots.count = 4, seed 1 + 1.
    assert_eq!(
        (rows[5]["values"][0][1].as_u64(), rows[5]["seed"].as_u64()),
        (Some(4), Some(2))
    );
    let same = passage(&d, 1500, 2, 4);
    assert_eq!(
        rows[5]["trace_digest"].as_str().unwrap(),
        reference_digest(&same)
    );
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 7);
    assert!(
        csv.starts_with("run,cell,robots.count,seed,verdict,"),
        "{csv}"
    );
    let cells = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    assert_eq!(cells.lines().count(), 4, "{cells}");
    assert!(
        cells
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("0,0,2,0,0,0,0,2,0,0,"),
        "{cells}"
    );
}

#[test]
fn bad_sweeps_are_refused_naming_the_fix() {
    let d = temp_dir("sweep-bad");
    let base = passage(&d, 100, 1, 5);
    let out = s(&d).to_owned() + "/out";
    let cases: [(&[&str], &str); 5] = [
        (&["--vary", "fpf.kvv=1,2"], "unknown field `kvv`"),
        (&["--vary", "obstacles[3].gap=1"], "obstacles[3]"),
        (&["--vary", "fpf.kv=1,,2"], "empty item"),
        (&["--vary", "fpf.kv"], "PATH=VALUES"),
        (&["--vary", "fpf.kv=2", "--seeds", "0"], "--seeds"),
    ];
    for (args, needle) in cases {
        let mut a = vec!["sweep", s(&base), "--out", &out];
        a.extend(args);
        let r = coordinator(&a);
        r.expect_code(2);
        assert!(r.stderr.contains(needle), "{needle}: {r}");
    }
    let explicit = scenario("narrow_passage.toml");
    let r = coordinator(&[
        "sweep",
        s(&explicit),
        "--vary",
        "fpf.kv=2",
        "--seeds",
        "3",
        "--out",
        &out,
    ]);
    r.expect_code(2);
    assert!(r.stderr.contains("[robots.random]"), "{r}");
    // Another sweep in the same directory is refused, not mixed in.
    coordinator(&[
        "sweep",
        s(&base),
        "--vary",
        "fpf.kv=2",
        "--out",
        &out,
        "--quiet",
    ])
    .expect_code(0);
    let r = coordinator(&["sweep", s(&base), "--vary", "fpf.kv=2.5", "--out", &out]);
    r.expect_code(2);
    assert!(r.stderr.contains("another sweep"), "{r}");
    let r = coordinator(&[
        "sweep",
        s(&base),
        "--vary",
        "fpf.kv=2",
        "--out",
        "/proc/fpf-sweep",
    ]);
    r.expect_code(3);
}

#[test]
fn a_rerun_resumes_and_redoes_only_the_missing_runs() {
    let d = temp_dir("sweep-resume");
    let base = passage(&d, 1000, 1, 3);
    let out = d.join("out");
    let args = [
        "sweep",
        s(&base),
        "--vary",
        "fpf.gain=2,3",
        "--seeds",
        "2",
        "--out",
        s(&out),
        "--json",
    ];
    coordinator(&args).expect_code(0);
    let full = rows(&out);
    // As if killed: two runs missing, the last line torn.
    let journal = out.join("sweep.jsonl");
    let text = std::fs::read_to_string(&journal).unwrap();
    let kept: Vec<&str> = text.lines().take(2).collect();
    std::fs::write(&journal, format!("{}\n{{\"run\": 3, \"ce", kept.join("\n"))).unwrap();
    let r = coordinator(&args);
    r.expect_code(0);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(
        (v["ran"].as_u64(), v["recorded"].as_u64()),
        (Some(2), Some(4)),
        "{v}"
    );
    let again = rows(&out);
    let digests = |rs: &[serde_json::Value]| -> Vec<String> {
        rs.iter().map(|r| r["trace_digest"].to_string()).collect()
    };
    assert_eq!(digests(&again), digests(&full));
    assert_eq!(
        std::fs::read_to_string(&journal).unwrap().lines().count(),
        4
    );
}

#[test]
fn ctrl_c_stops_the_sweep_with_its_rows_written() {
    let d = temp_dir("sweep-int");
    let base = passage(&d, 3000, 1, 3);
    let out = d.join("out");
    let mut cmd = Command::new(bin("coordinator"));
    cmd.args([
        "sweep",
        s(&base),
        "--vary",
        "fpf.gain=2:4:50",
        "--seeds",
        "4",
        "--out",
        s(&out),
    ]);
    let line = format!("{cmd:?}");
    let child = start(&mut cmd);
    let journal = out.join("sweep.jsonl");
    let t = Instant::now();
    while std::fs::read_to_string(&journal).map_or(0, |t| t.lines().count()) == 0 {
        assert!(t.elapsed() < T, "no run finished");
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(child.id(), libc::SIGINT);
    let r = finish(child, line, T);
    r.expect_code(130);
    let n = rows(&out).len();
    assert!(n > 0 && n < 200, "{n} rows");
    assert!(r.stdout.contains(&format!("{n}/200 runs recorded")), "{r}");
}

#[test]
fn plot_draws_success_maps_over_two_varied_paths() {
    let d = temp_dir("sweep-plot");
    let base = passage(&d, 800, 1, 3);
    let out = d.join("out");
    let r = coordinator(&[
        "sweep",
        s(&base),
        "--vary",
        "fpf.gain=2,3",
        "--vary",
        "obstacles[0].gap=0.8,1.2",
        "--vary",
        "dynamics.safety=on,off",
        "--out",
        s(&out),
        "--plot",
        "obstacles[0].gap,fpf.gain",
        "--quiet",
    ]);
    r.expect_code(0);
    for f in ["success_rate", "time_to_goal", "closest_approach_cdf"] {
        for ext in ["svg", "png"] {
            let p = out.join("plots").join(format!("{f}.{ext}"));
            assert!(
                std::fs::metadata(&p).is_ok_and(|m| m.len() > 1000),
                "{}",
                p.display()
            );
        }
    }
    let svg = std::fs::read_to_string(out.join("plots/success_rate.svg")).unwrap();
    assert!(
        svg.contains("dynamics.safety = off"),
        "a panel per value of the third path"
    );
    let r = coordinator(&[
        "sweep",
        s(&base),
        "--vary",
        "fpf.gain=2",
        "--out",
        s(&d.join("o2")),
        "--plot",
        "fpf.gain,robots.count",
    ]);
    r.expect_code(2);
    assert!(r.stderr.contains("`robots.count` is not varied"), "{r}");
    assert!(
        !d.join("o2").join("sweep.jsonl").exists(),
        "refused before any run"
    );
}

#[test]
fn figures_on_request_are_each_runs_simulate_outputs() {
    let d = temp_dir("sweep-fig");
    let base = passage(&d, 300, 1, 3);
    let out = d.join("out");
    let r = coordinator(&[
        "sweep",
        s(&base),
        "--vary",
        "fpf.gain=3",
        "--out",
        s(&out),
        "--figures",
        "--quiet",
    ]);
    r.expect_code(0);
    let row = &rows(&out)[0];
    let m = metrics(&out.join("runs/0"));
    assert_eq!(row["trace_digest"], m["trace_digest"]);
    assert!(out.join("runs/0/plots/trajectories.svg").is_file());
    assert!(out.join("runs/0/trace.csv").is_file());
}
