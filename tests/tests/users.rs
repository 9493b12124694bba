//! End-to-end: what other users can and cannot do to a run (issue 16, items 6 and 7; the
//! threat model in docs/threat-model.md). The tests that need a second user run as root and
//! use `nobody` through `setpriv`; without either they say so and pass.

use e2e_tests::*;
use ipc_types::RunId;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(60);
const NOBODY: u32 = 65534;

/// `setpriv` as `nobody`, when this test runs as root and both exist.
fn nobody() -> Option<Command> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: needs root to act as another user");
        return None;
    }
    let setpriv = ["/usr/bin/setpriv", "/bin/setpriv"]
        .into_iter()
        .find(|p| Path::new(p).exists());
    let Some(setpriv) = setpriv else {
        eprintln!("skipped: no setpriv");
        return None;
    };
    let mut c = Command::new(setpriv);
    c.args(["--reuid=nobody", "--regid=nogroup", "--clear-groups", "--"]);
    Some(c)
}

/// A directory holding `coordinator` and `robot-agent` that `nobody` can run: the build
/// directory if `nobody` may execute there, else copies in a temporary directory, which
/// lives as long as the returned guard.
fn binaries_for_nobody() -> (PathBuf, Option<TempDir>) {
    let dir = bin_dir();
    let probe = nobody()
        .expect("checked by the caller")
        .args(["/bin/sh", "-c", "test -x \"$0\" && test -x \"$1\""])
        .arg(dir.join("coordinator"))
        .arg(dir.join("robot-agent"))
        .status()
        .expect("run setpriv");
    if probe.success() {
        return (dir, None);
    }
    let copy = temp_dir("bins");
    for b in ["coordinator", "robot-agent"] {
        std::fs::copy(dir.join(b), copy.join(b)).expect("copy binary");
        std::fs::set_permissions(copy.join(b), std::fs::Permissions::from_mode(0o755))
            .expect("chmod binary");
    }
    (copy.to_path_buf(), Some(copy))
}

/// A run id no other test uses (short enough for any uid).
fn fresh_run(tag: &str) -> RunId {
    run_id(tag)
}

/// Every path of a live run: the `/dev/shm` entries with its prefix, whoever owns them,
/// everything (directories too) below the user root's run directory, the run's lock file,
/// plus the user root.
fn every_path_of(run: &RunId) -> Vec<PathBuf> {
    let prefix = ipc_types::shm_prefix(run);
    let mut out: Vec<PathBuf> = std::fs::read_dir(ipc_types::SHM_DIR)
        .expect("read /dev/shm")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .collect();
    out.push(ipc_types::user_root());
    let mut stack = vec![ipc_types::run_root_path(run), ipc_types::run_lock_path(run)];
    while let Some(p) = stack.pop() {
        let Ok(meta) = std::fs::symlink_metadata(&p) else {
            continue;
        };
        if meta.is_dir() {
            if let Ok(rd) = std::fs::read_dir(&p) {
                stack.extend(rd.filter_map(|e| e.ok()).map(|e| e.path()));
            }
        }
        out.push(p);
    }
    out.sort();
    out
}

/// Item 6: while a run is live, none of its files (nor its directories) has a group or
/// other write bit, all are this user's, and `nobody` can neither read nor write any of them.
#[test]
fn every_file_of_a_live_run_is_private() {
    let sc = long_scenario("narrow_passage.toml", 10_000_000);
    let out = temp_dir("private");
    let rid = fresh_run("pv");
    let coord = start(
        Command::new(bin("coordinator"))
            .arg("run")
            .arg(&sc)
            .args([
                "--spawn",
                "--no-plots",
                "--no-trace",
                "--run-id",
                rid.as_str(),
            ])
            .arg("--out")
            .arg(&out),
    );
    // Live: five robots connected to the snapshot (one connection file each).
    let end = Instant::now() + Duration::from_secs(20);
    let paths = loop {
        let paths = every_path_of(&rid);
        let connections = paths
            .iter()
            .filter(|p| p.to_string_lossy().ends_with(".connection"))
            .count();
        if connections >= 5 || Instant::now() > end {
            break paths;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut bad = Vec::new();
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    for p in &paths {
        let Ok(m) = std::fs::symlink_metadata(p) else {
            continue; // removed in the meantime
        };
        if m.mode() & 0o022 != 0 || m.uid() != uid || m.file_type().is_symlink() {
            bad.push(format!(
                "{:o} uid {} {}",
                m.mode() & 0o7777,
                m.uid(),
                p.display()
            ));
        }
    }
    let mut readable = String::new();
    if let Some(mut c) = nobody() {
        let r = c
            .args([
                "/bin/sh",
                "-c",
                "for f; do if [ -r \"$f\" ] || [ -w \"$f\" ]; then echo \"$f\"; fi; done",
                "sh",
            ])
            .args(paths.iter().filter(|p| **p != ipc_types::user_root()))
            .output()
            .expect("run setpriv");
        readable = String::from_utf8_lossy(&r.stdout).into_owned();
    }
    signal(coord.id(), libc::SIGINT);
    let r = finish(coord, "coordinator".into(), T);
    assert!(
        paths
            .iter()
            .any(|p| p.to_string_lossy().ends_with(".global_mgmt")),
        "the run never came up: {paths:?}\n{r}"
    );
    assert!(
        bad.is_empty(),
        "files open to others or not ours:\n{}",
        bad.join("\n")
    );
    assert!(readable.is_empty(), "nobody can read or write:\n{readable}");
    assert_eq!(r.code(), Some(130), "{r}");
    assert_clean(&rid);
}

/// Item 7: `nobody` and root run the narrow passage at the same time under the same run id;
/// both finish with the reference digest, and each cleans up only its own files.
#[test]
fn two_users_run_the_same_run_id_at_once() {
    if nobody().is_none() {
        return;
    }
    let (bins, _copies) = binaries_for_nobody();
    let sc = scenario("narrow_passage.toml");
    let reference = reference_digest(&sc);
    let work = temp_dir("users");
    let sc_copy = work.join("narrow_passage.toml");
    std::fs::copy(&sc, &sc_copy).expect("copy scenario");
    std::fs::set_permissions(&sc_copy, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let nobody_dir = work.join("nobody");
    std::fs::create_dir(&nobody_dir).expect("mkdir");
    std::os::unix::fs::chown(&nobody_dir, Some(NOBODY), Some(NOBODY)).expect("chown");
    let rid = fresh_run("us");
    let args = |out: &Path| {
        vec![
            "run".into(),
            sc_copy.clone().into_os_string(),
            "--spawn".into(),
            "--no-plots".into(),
            "--run-id".into(),
            rid.as_str().into(),
            "--out".into(),
            out.as_os_str().to_owned(),
        ]
    };
    let root_out = work.join("root");
    let nobody_out = nobody_dir.join("out");
    let theirs = start(
        nobody()
            .expect("checked")
            .arg(bins.join("coordinator"))
            .args(args(&nobody_out)),
    );
    let ours = start(Command::new(bins.join("coordinator")).args(args(&root_out)));
    let theirs = finish(theirs, "coordinator as nobody".into(), T);
    let ours = finish(ours, "coordinator as root".into(), T);
    theirs.expect_code(0);
    ours.expect_code(0);
    for out in [&root_out, &nobody_out] {
        let m = metrics(out);
        assert_eq!(
            m["trace_digest"].as_str(),
            Some(reference.as_str()),
            "{m:#}"
        );
        assert_eq!(
            m["runtime"]["failures"].as_array().map(|a| a.len()),
            Some(0)
        );
    }
    assert_eq!(
        std::fs::metadata(nobody_out.join("metrics.json"))
            .expect("metrics")
            .uid(),
        NOBODY
    );
    assert_clean(&rid);
    // Nothing of nobody's run is left either; its empty user root goes with the test.
    let theirs_prefix = format!("fpf{NOBODY}_{rid}.");
    let left: Vec<_> = std::fs::read_dir(ipc_types::SHM_DIR)
        .expect("read /dev/shm")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(&theirs_prefix))
        .map(|e| e.path())
        .collect();
    assert!(left.is_empty(), "nobody's run left {left:?}");
    let their_root = PathBuf::from(format!("{}{NOBODY}", ipc_types::USER_ROOT_PREFIX));
    assert!(!their_root.join(rid.as_str()).exists());
    let _ = std::fs::remove_dir(&their_root);
    let _ = std::fs::remove_dir_all(&work);
}

/// Plants `path` as nobody's file (or link to `link_to`), mode 0666. The file is a valid
/// iceoryx2 0.10 node-counter segment (version word 0.10.0, counter 0), which iceoryx2
/// itself would open and use.
fn plant(path: &Path, link_to: Option<&Path>) {
    match link_to {
        Some(target) => std::os::unix::fs::symlink(target, path).expect("plant link"),
        None => {
            let mut bytes = [0u8; 16];
            bytes[..8].copy_from_slice(&(10u64 << 16).to_ne_bytes());
            std::fs::write(path, bytes).expect("plant file");
            std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o666)).expect("chmod");
        }
    }
    std::os::unix::fs::lchown(path, Some(NOBODY), Some(NOBODY)).expect("chown");
}

/// Item 7: a file another user made under the run's names before the run (the node-counter
/// segment iceoryx2 would open, or a link as the wake page) is neither trusted nor followed:
/// the run refuses, naming the file and its owner, and leaves both it and the link's target
/// as they were.
#[test]
fn another_users_file_under_the_runs_names_is_neither_trusted_nor_followed() {
    if nobody().is_none() {
        return;
    }
    let sc = scenario("narrow_passage.toml");
    let precious = TempFile::new("precious", "precious");
    std::fs::write(&precious, b"root's file").expect("target");
    for planted in ["global_mgmt", "wake_link"] {
        let rid = fresh_run("sq");
        let path = match planted {
            "global_mgmt" => ipc_types::global_mgmt_path(&rid),
            _ => ipc_types::wake::wake_path(&rid),
        };
        let link_to = (planted == "wake_link").then_some(&*precious);
        plant(&path, link_to);
        let out = temp_dir("squat");
        let r = run(
            Command::new(bin("coordinator"))
                .arg("run")
                .arg(&sc)
                .args(["--spawn", "--no-plots", "--run-id", rid.as_str()])
                .arg("--out")
                .arg(&out),
            T,
        );
        let meta = std::fs::symlink_metadata(&path);
        let _ = std::fs::remove_file(&path);
        r.expect_code(5);
        assert!(
            r.stderr.contains(&path.display().to_string()),
            "{planted}: {r}"
        );
        assert!(
            r.stderr.contains("owned by uid 65534") || r.stderr.contains("symbolic link"),
            "{planted}: {r}"
        );
        let meta = meta.unwrap_or_else(|e| panic!("{planted}: the planted file was removed: {e}"));
        assert_eq!(meta.uid(), NOBODY, "{planted}");
        if link_to.is_none() {
            assert_eq!((meta.len(), meta.mode() & 0o777), (16, 0o666), "{planted}");
        }
        assert_eq!(std::fs::read(&precious).expect("target"), b"root's file");
        assert_clean(&rid);
    }
    let _ = std::fs::remove_dir_all(precious.parent().expect("dir"));
}
