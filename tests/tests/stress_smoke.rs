//! The stress benchmark's smoke run: `scripts/stress.sh` works end to end at
//! small N (the full run is a benchmark, kept out of the test suite): matching
//! digests, a measured detect_ms from the fault run, the machine in every
//! row, and the plot next to the JSON (target/release/stress-plot, built by
//! `cargo build --release --bins`).

use e2e_tests::*;
use std::process::Command;
use std::time::Duration;

#[test]
fn stress_script_smoke_run_reports_matching_rows() {
    let dir = temp_dir("stress");
    let out = dir.join("stress.json");
    let r = run(
        Command::new(root().join("scripts/stress.sh"))
            .args([
                "--robots",
                "8,64",
                "--ticks",
                "200",
                "--repeats",
                "2",
                "--no-build",
                "--profile",
                "release",
                "--out",
            ])
            .arg(&out)
            .arg("--work")
            .arg(dir.join("work"))
            .current_dir(root()),
        Duration::from_secs(300),
    );
    r.expect_code(0);
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let rows = rows.as_array().expect("a list of rows");
    assert_eq!(rows.len(), 2, "{rows:?}");
    for row in rows {
        assert_eq!(row["status"], "ok", "{row:#}");
        assert_eq!(row["digest_match"], true, "{row:#}");
        for k in ["ticks_per_second", "reference_ticks_per_second"] {
            assert!(row[k].as_f64().unwrap() > 0.0, "{k}: {row:#}");
        }
        assert!(
            row["floor_ticks_per_second"]["futex"].as_f64().unwrap() > 0.0,
            "{row:#}"
        );
        assert!(
            row["floor_ticks_per_second"]["pipe"].as_f64().unwrap() > 0.0,
            "{row:#}"
        );
        // The step floor ran and matched the reference bit for bit (the
        // floor binary fails otherwise, and the row with it).
        assert!(
            row["floor_ticks_per_second"]["futex_step"]
                .as_f64()
                .unwrap()
                > 0.0,
            "{row:#}"
        );
        let ratio = row["ratio_to_floor"]["futex_step"].as_f64().unwrap();
        assert!(ratio > 0.0);
        // Two repeats, each digest-checked, the ratio their median.
        let reps = row["repeats"].as_array().expect("repeats");
        assert_eq!(reps.len(), 2, "{row:#}");
        for rp in reps {
            assert_eq!(rp["digest"], row["reference_digest"], "{row:#}");
            assert!(rp["ratio_to_step_floor"].as_f64().unwrap() > 0.0);
        }
        // The sampled run (PSS, descriptors) is not one of the repeats:
        // the sampler's reads cost CPU while it ticks. Each repeat is a
        // run of its own.
        assert_eq!(
            row["sampled_run"]["digest"], row["reference_digest"],
            "{row:#}"
        );
        assert!(row["sampled_run"]["ticks_per_second"].as_f64().unwrap() > 0.0);
        let n = row["robots"].as_u64().unwrap();
        for r in 0..2 {
            let repeat = dir.join(format!("work/n{n}/run_r{r}.json"));
            assert!(repeat.is_file(), "{} missing", repeat.display());
        }
        let range = &row["ratio_to_step_floor_range"];
        let (lo, hi) = (range[0].as_f64().unwrap(), range[1].as_f64().unwrap());
        assert!(lo <= ratio && ratio <= hi, "{row:#}");
        // The repeats' start-ups, each spawn to all joined.
        let start = &row["startup_s_range"];
        let (lo, hi) = (start[0].as_f64().unwrap(), start[1].as_f64().unwrap());
        assert!(0.0 < lo && lo <= hi, "{row:#}");
        assert!(row["machine"]["caches"].as_str().is_some(), "{row:#}");
        assert!(row["machine"]["nproc"].as_u64().unwrap() > 0, "{row:#}");
        assert_eq!(row["shm_leftovers"], 0, "{row:#}");
    }
    let row = rows
        .iter()
        .find(|r| r["robots"] == 64)
        .expect("the N = 64 row");
    // Robots hold their own ports only, not the coordinator's descriptors
    // (when the sampler caught the run: at 200 ticks it can be over before
    // every robot is seen; tests/runtime.rs checks this for certain).
    if let Some(robot_fds) = row["robot_fds_max"].as_u64() {
        assert!(robot_fds < 40, "{row:#}");
    }
    let detect_ms = row["detect_ms"].as_f64();
    assert!(detect_ms.is_some_and(|d| d > 0.0), "detect_ms: {row:#}");
    let fault = &row["fault"];
    assert_eq!(fault["exited_0"], true, "{row:#}");
    assert_eq!(fault["robot"], 32, "{row:#}");
    assert_eq!(fault["detect_ms"].as_f64(), detect_ms, "{row:#}");
    assert!(
        fault["cause"].as_str().is_some_and(|c| !c.is_empty()),
        "{row:#}"
    );
    assert_eq!(fault["shm_leftovers"], 0, "{row:#}");
    for ext in ["svg", "png"] {
        let plot = dir.join(format!("stress.{ext}"));
        let len = std::fs::metadata(&plot).map(|m| m.len()).unwrap_or(0);
        assert!(
            len > 0,
            "{} missing or empty; stdout: {}",
            plot.display(),
            r.stdout
        );
    }
}
