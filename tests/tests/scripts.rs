//! Every script the README names, run as a user would (smoke runs): the
//! main job, the outside kill of a launched robot, the figures (into a
//! temporary directory), the fault table's first row (`--quick`; the
//! whole table runs for minutes, by hand, see docs/faults.md), the fault
//! table's clean-up when terminated, the Rerun check's message where
//! Rerun is absent, and the launch scripts' glibc tunables.

use e2e_tests::*;
use std::process::Command;
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(300);

#[test]
fn the_main_job_script_runs_the_narrow_passage_and_matches_the_reference() {
    let out = temp_dir("np-script");
    let r = run(
        Command::new(root().join("scripts/narrow_passage.sh"))
            .arg(&out)
            .env("CARGO_TERM_COLOR", "never"),
        T,
    );
    r.expect_code(0);
    assert!(r.stdout.contains("bit-identical to the reference"), "{r}");
    let m = metrics(&out);
    assert_eq!(m["reached_goal"], true);
    assert_eq!(
        m["trace_digest"],
        metrics(&out.join("reference"))["trace_digest"]
    );
    for f in ["trace.csv", "pids.json", "run.mcap", "plots/passage.svg"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn fault_script_kills_a_launched_robot_from_outside() {
    let sc = long_scenario("self_organize_5.toml", 150_000);
    let out = temp_dir("fault-script");
    let rid = run_id("fs");
    let mut launch = Command::new(root().join("scripts/launch.sh"));
    launch
        .arg(&sc)
        .arg(&out)
        .env("RUN_ID", rid.as_str())
        .env("BIN_DIR", bin_dir());
    let cmd = format!("{launch:?}");
    let child = start(&mut launch);
    // The run is under way once launch.sh wrote pids.json.
    let t0 = Instant::now();
    while !out.join("pids.json").is_file() {
        assert!(t0.elapsed() < Duration::from_secs(60), "no pids.json");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    // The robots start with the robots' glibc tunables, as --spawn's do.
    let pids: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("pids.json")).unwrap()).unwrap();
    let pid = pids["robots"]["0"].as_u64().expect("robot 0's pid");
    let environ = std::fs::read(format!("/proc/{pid}/environ")).expect("robot 0's environment");
    let wanted = format!(
        "GLIBC_TUNABLES={}",
        ipc_types::tunables::robot_tunables(std::env::var("GLIBC_TUNABLES").ok().as_deref())
    );
    assert!(
        environ.split(|&b| b == 0).any(|e| e == wanted.as_bytes()),
        "robot 0 lacks {wanted}: {}",
        String::from_utf8_lossy(&environ)
    );
    let fault = |args: &[&str]| run(Command::new(root().join("scripts/fault.sh")).args(args), T);
    let o = out.to_str().unwrap();
    fault(&[o, "2"]).expect_code(0);
    fault(&[o, "9"]).expect_code(2);
    fault(&["/nonexistent-dir", "2"]).expect_code(3);
    let ran = finish(child, cmd, T);
    ran.expect_code(0);
    let m = metrics(&out);
    let failures = m["runtime"]["failures"].as_array().expect("failures");
    assert!(
        failures.iter().any(|f| f["robot"] == 2),
        "robot 2 not seen dead: {m:#}"
    );
    assert_clean(&rid);
}

#[test]
fn launch_scripts_merge_the_robots_glibc_tunables_as_the_coordinator_does() {
    let lib = root().join("scripts/lib/launch.sh");
    let script = format!(
        "source '{}'; robot_tunables; printf %s \"$robot_glibc_tunables\"",
        lib.display()
    );
    let inputs = [
        None,
        Some(""),
        Some("a=1"),
        Some("a=1:"),
        Some("glibc.pthread.rseq"),
        Some("glibc.pthread.rseq=1"),
        Some("x=1:glibc.pthread.rseq=1"),
        Some("glibc.pthread.rseq=0:y=2"),
    ];
    for v in inputs {
        let mut sh = Command::new("bash");
        sh.arg("-c").arg(&script).env_remove("GLIBC_TUNABLES");
        if let Some(v) = v {
            sh.env("GLIBC_TUNABLES", v);
        }
        let out = sh.output().expect("bash runs");
        assert!(out.status.success(), "{out:?}");
        assert_eq!(
            String::from_utf8_lossy(&out.stdout),
            ipc_types::tunables::robot_tunables(v),
            "GLIBC_TUNABLES={v:?}"
        );
    }
}

#[test]
fn rerun_check_says_what_is_missing_where_rerun_is_absent() {
    let has_rerun = Command::new("sh")
        .args(["-c", "command -v rerun"])
        .output()
        .is_ok_and(|o| o.status.success());
    if has_rerun {
        eprintln!(
            "rerun is installed: the check itself runs in rerun-enabled setups, skipped here"
        );
        return;
    }
    let out = temp_dir("rerun");
    let r = run(
        Command::new(root().join("scripts/rerun_check.sh")).arg(&out),
        T,
    );
    r.expect_code(2);
    assert!(r.stderr.contains("rerun not found"), "{r}");
}

#[test]
fn launch_script_reads_the_robot_count_from_any_toml_form() {
    // `robots = { count = 5, ... }`: an inline table, no `count =` line.
    let text = std::fs::read_to_string(scenario("self_organize_5.toml")).unwrap();
    let inline = text.replacen(
        "[robots]\ncount = 5\nradius = 0.05\nrandom = { seed = 5, min = [-1.5, -1.5], max = [1.5, 1.5] }",
        "robots = { count = 5, radius = 0.05, random = { seed = 5, min = [-1.5, -1.5], max = [1.5, 1.5] } }",
        1,
    );
    assert_ne!(inline, text, "the shipped file changed; update this test");
    // The inline table must come before the first [table].
    let (head, rest) = inline.split_once("\n[fpf]").unwrap();
    let dir = temp_dir("inline");
    let sc = dir.join("inline.toml");
    std::fs::write(&sc, format!("{head}\n[fpf]{rest}")).unwrap();
    let out = dir.join("out");
    let rid = run_id("inl");
    let launch = || {
        run(
            Command::new(root().join("scripts/launch.sh"))
                .arg(&sc)
                .arg(&out)
                .env("RUN_ID", rid.as_str())
                .env("BIN_DIR", bin_dir())
                .env("COORDINATOR_ARGS", "--no-plots"),
            T,
        )
    };
    launch().expect_code(0);
    // Rerunnable into the same directory (its own pids.json and the run's
    // files are replaced).
    launch().expect_code(0);
    let m = metrics(&out);
    assert_eq!(m["robots"], 5);
    assert_eq!(
        m["runtime"]["reports"].as_object().map(|o| o.len()),
        Some(5)
    );
    assert_clean(&rid);
}

#[test]
fn fault_table_removes_its_temporary_files_when_terminated() {
    // TMPDIR is where the script makes its fpf-faults-* directory.
    let tmp = temp_dir("ft-tmp");
    let mut child = start(
        Command::new(root().join("scripts/fault_table.py"))
            .env("TMPDIR", &tmp)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    );
    let ours = || -> Vec<std::path::PathBuf> {
        std::fs::read_dir(&tmp)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("fpf-faults-")
            })
            .collect()
    };
    let end = Instant::now() + Duration::from_secs(30);
    while ours().is_empty() {
        assert!(
            Instant::now() < end,
            "no fpf-faults-* directory in {}",
            tmp.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Into its first run, with outputs on disk.
    std::thread::sleep(Duration::from_millis(1500));
    signal(child.id(), libc::SIGTERM);
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(128 + libc::SIGTERM), "{status:?}");
    assert_eq!(ours(), Vec::<std::path::PathBuf>::new());
    // Nor any process of its runs going on (robots of a killed coordinator
    // brake and stop within about a second).
    let running = || -> Vec<String> {
        let needle = tmp.to_string_lossy().into_owned();
        std::fs::read_dir("/proc")
            .unwrap()
            .filter_map(|e| std::fs::read(e.ok()?.path().join("cmdline")).ok())
            .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
            .filter(|c| c.contains(&needle))
            .collect()
    };
    let end = Instant::now() + Duration::from_secs(5);
    while !running().is_empty() && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(running(), Vec::<String>::new());
    // Nor any shared memory of its launch.sh runs, whose ids are fx or fc
    // and its pid, as fault_table.py names them.
    let tag = (child.id() % 10000).to_string();
    let uid = unsafe { libc::geteuid() };
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .chain(
            std::fs::read_dir(format!("/dev/shm/fpf-{uid}"))
                .into_iter()
                .flatten(),
        )
        .filter_map(|e| Some(e.ok()?.file_name().to_string_lossy().into_owned()))
        .filter(|f| {
            ["fx", "fc"].iter().any(|k| {
                let id = format!("{k}{tag}");
                f == &id || f.starts_with(&format!("fpf{uid}_{id}."))
            })
        })
        .collect();
    assert_eq!(left, Vec::<String>::new(), "shared memory left behind");
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn figures_script_renders_every_shipped_figure() {
    // Into temporary directories: the committed docs/figures stay as they are.
    let dir = temp_dir("figures");
    let (work, figs) = (dir.join("work"), dir.join("figures"));
    let r = run(
        Command::new(root().join("scripts/figures.sh"))
            .arg(&work)
            .arg(&figs),
        T,
    );
    r.expect_code(0);
    for f in [
        "narrow_passage.png",
        "narrow_passage_trajectories.png",
        "narrow_passage_forces.png",
        "self_organize_5.png",
        "self_organize_10.png",
        "corridor.png",
        "design_map.png",
    ] {
        let bytes = std::fs::read(figs.join(f)).unwrap_or_else(|e| panic!("{f}: {e}\n{r}"));
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{f} is not a PNG");
        assert!(bytes.len() > 10_000, "{f} is only {} bytes", bytes.len());
    }
    let svg = std::fs::read_to_string(figs.join("narrow_passage.svg")).expect("passage svg");
    assert!(svg.contains("<svg"), "narrow_passage.svg is not an SVG");
    assert!(
        !r.stderr.contains("\x1b["),
        "colour codes in a redirected log:\n{r}"
    );
}

#[test]
fn fault_table_quick_measures_its_first_row() {
    let r = run(
        Command::new("python3")
            .arg(root().join("scripts/fault_table.py"))
            .arg("--quick"),
        T,
    );
    r.expect_code(0);
    let lines: Vec<&str> = r.stdout.lines().collect();
    assert_eq!(lines.len(), 3, "{r}");
    assert!(lines[0].starts_with("| fault | how | detection |"), "{r}");
    let row = lines[2];
    assert!(row.starts_with("| robot killed (SIGKILL) |"), "{r}");
    assert!(row.contains("digest = reference"), "{r}");
    // Detection is measured: a number of milliseconds.
    let detect = row.split('|').nth(3).unwrap_or("").trim();
    let ms: f64 = detect
        .trim_end_matches(" ms")
        .parse()
        .unwrap_or_else(|_| panic!("detection `{detect}`"));
    assert!((0.0..1000.0).contains(&ms), "{detect}");
}
