use super::*;

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("formation-output-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scenario() -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/narrow_passage.toml");
    Scenario::load(&path).unwrap()
}

fn opts(force: bool) -> OutputOptions {
    OutputOptions {
        force,
        ..OutputOptions::default()
    }
}

#[test]
fn a_planted_symlink_is_replaced_not_followed() {
    let d = temp_dir("symlink");
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    let elsewhere = d.join("elsewhere");
    std::fs::write(&elsewhere, "keep me").unwrap();
    for name in ["trace.csv", "metrics.json", "scenario.json"] {
        std::os::unix::fs::symlink(&elsewhere, out.join(name)).unwrap();
    }
    let sc = scenario();
    let (model, _) = sc.compile().unwrap();
    let mut dir = OutputDir::create(&out, &sc, opts(true)).unwrap();
    let mut rec = dir.recorder(&sc, &model);
    dir.checkpoint(&mut rec).unwrap();
    drop(rec.finish("settled", 0.0).unwrap());
    assert_eq!(std::fs::read_to_string(&elsewhere).unwrap(), "keep me");
    for name in ["trace.csv", "metrics.json", "scenario.json"] {
        let m = std::fs::symlink_metadata(out.join(name)).unwrap();
        assert!(m.file_type().is_file(), "{name} is not a plain file");
    }
    // A temporary name taken by a planted link is refused, not followed.
    let dest = out.join("ticks.csv");
    let mut f = AtomicFile::create(&dest).unwrap();
    f.write_all(b"x").unwrap();
    let tmp = f.temp_path().to_owned();
    drop(f);
    std::os::unix::fs::symlink(&elsewhere, &tmp).unwrap();
    let e = OpenOptions::new()
        .write(true)
        .create_new(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(&tmp)
        .unwrap_err();
    assert_eq!(e.kind(), std::io::ErrorKind::AlreadyExists);
    assert_eq!(std::fs::read_to_string(&elsewhere).unwrap(), "keep me");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_non_empty_directory_is_refused_unless_forced() {
    let d = temp_dir("nonempty");
    std::fs::write(d.join("metrics.json"), "{}").unwrap();
    std::fs::create_dir(d.join("plots")).unwrap();
    std::fs::write(d.join("plots/fpf.svg"), "<svg/>").unwrap();
    std::fs::write(d.join(".tmp.123.4.trace.csv"), "").unwrap();
    let e = prepare(&d, false).unwrap_err();
    assert!(matches!(e, OutputError::NotEmpty { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("--force") && msg.contains("metrics.json"),
        "{msg}"
    );
    assert!(std::fs::exists(d.join("metrics.json")).unwrap());
    prepare(&d, true).unwrap();
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 0);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn foreign_files_are_refused_and_left_alone_even_with_force() {
    let d = temp_dir("foreign");
    std::fs::write(d.join("metrics.json"), "{}").unwrap();
    std::fs::write(d.join("notes.txt"), "mine").unwrap();
    std::fs::create_dir(d.join("plots")).unwrap();
    std::fs::write(d.join("plots/mine.svg"), "<svg/>").unwrap();
    let e = prepare(&d, true).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, OutputError::Foreign { .. }), "{msg}");
    assert!(
        msg.contains("notes.txt") && msg.contains("plots/mine.svg"),
        "{msg}"
    );
    assert!(!msg.contains("metrics.json"), "{msg}");
    assert_eq!(
        std::fs::read_to_string(d.join("notes.txt")).unwrap(),
        "mine"
    );
    assert!(std::fs::exists(d.join("metrics.json")).unwrap());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_checkpoint_holds_what_was_measured_so_far() {
    let d = temp_dir("checkpoint");
    let sc = scenario();
    let (model, init) = sc.compile().unwrap();
    let mut dir = OutputDir::create(&d, &sc, opts(false)).unwrap();
    let first: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(first["complete"], false);
    assert_eq!(first["ticks"], 0);
    let mut rec = dir.recorder(&sc, &model);
    let snap = crate::dynamics::SliceSnapshot {
        va: init.va,
        robots: &init.robots,
    };
    for tick in 0..=5 {
        rec.record(&model, tick, &snap);
    }
    assert!(!dir.checkpoint_due(&mut rec, false).unwrap(), "not due yet");
    assert!(
        dir.checkpoint_due(&mut rec, true).unwrap(),
        "an event forces one"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(v["complete"], false);
    assert_eq!(v["stop_reason"], "running");
    assert_eq!(v["ticks"], 5);
    // The trace reached the file at the checkpoint: 6 ticks of 1 + N rows.
    let rows = std::fs::read_to_string(d.join("trace.csv")).unwrap();
    assert_eq!(rows.lines().count(), 1 + 6 * (1 + sc.robots.count));
    let m = rec.finish("settled", 0.1).unwrap();
    assert!(m.complete);
    assert_eq!(m.trace_digest, v["trace_digest"].as_str().unwrap());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn the_size_bound_names_max_ticks_and_the_decimation_that_fits() {
    let o = OutputOptions::default();
    check_size(5, 9_000, &o).unwrap();
    let e = check_size(64, 100_000_000, &o).unwrap_err();
    let OutputError::TooLarge {
        fits_every: Some(k),
        ..
    } = e
    else {
        panic!("{e}");
    };
    let with = |k| {
        estimate_bytes(
            64,
            100_000_000,
            &OutputOptions {
                trace_every: k,
                ..o
            },
        )
    };
    assert!(with(k) <= DEFAULT_MAX_OUTPUT_BYTES && with(k - 1) > DEFAULT_MAX_OUTPUT_BYTES);
    let msg = e.to_string();
    assert!(
        msg.contains("max_ticks = 100000000") && msg.contains(&format!("--trace-every {k}")),
        "{msg}"
    );
    assert!(msg.contains("--no-trace"), "{msg}");
    assert!(e.is_invalid_input());
    // ticks.csv alone is 18 GB here: --no-trace is not offered.
    let msg = check_size(64, 200_000_000, &o).unwrap_err().to_string();
    assert!(
        msg.contains("--trace-every") && !msg.contains("--no-trace"),
        "{msg}"
    );
    let unbounded = OutputOptions {
        max_output_bytes: None,
        ..o
    };
    check_size(64, 100_000_000, &unbounded).unwrap();
}
