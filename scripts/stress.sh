#!/usr/bin/env bash
# The many-robots stress benchmark, side by side with the machine's wake-up
# floor, all measured in the same run.
#
#   scripts/stress.sh [--robots 8,64,256,1024,2048,4096] [--ticks 300] [--repeats 5] [--out FILE]
#                     [--timeout-s S] [--deadline-ms MS] [--work DIR] [--no-build]
#                     [--profile robot|release]
#                     [--no-fault] [--no-events] [--no-plot]
#                     [--transport iceoryx2|zenoh]
#
# For every N: the stress scenario (scenarios/stress/gen.py N TICKS: a ring of
# N robots ~0.25 m apart in an obstacle field, never settling), then
#   1. the wake-up floor (target/release/wakeup-floor, pipe and futex),
#      and the step floor on the same scenario (futex_step: the futex floor
#      with every child computing its robot's real step from a shared
#      snapshot, checked bit for bit against the reference; what one
#      process per robot costs with this math and the cheapest transport,
#      so the best any multi-process runtime could do here),
#   2. the single-process reference simulator (coordinator simulate),
#   3. the multi-process runtime (coordinator run --spawn --no-trace --json),
#      robots woken by the futex broadcast (--wake futex, the default),
#      sampled while it runs: PSS of every robot-agent process of the run
#      (/proc/PID/smaps_rollup) and the coordinator's open descriptors,
#   3b. the same run with iceoryx2 events as the wake-up (--wake events, the
#      fallback; skipped with --no-events), digest-checked too: the gain of
#      the futex broadcast is ticks_per_second / events.ticks_per_second;
#      where the coordinator refuses it up front for its descriptor limit
#      (events cost more per robot), events.note says so and it is not a
#      failure,
#   4. a separate, shorter fault run of the multi-process runtime (skipped
#      with --no-fault): the stress scenario cut to F = max(TICKS/2, K+10)
#      ticks, robot N/2 killed with SIGKILL when tick K = min(TICKS/4, 100)
#      begins (`coordinator run --spawn --kill N/2@K`); its detect_ms (kill to
#      removal from the membership), cause and exit code go into the row. A
#      kill changes the trajectory, so this is not the digest-checked run.
#   3z. with --transport zenoh (robots default to 8,32,64): the same run over
#      the Zenoh transport (`--transport zenoh`, robots spawned as clients of
#      the coordinator's router on TCP loopback), digest-checked too, in a
#      network namespace of its own where one can be made (root), so that
#      the namespace's loopback counters are this run's traffic alone: the
#      bytes on the wire per tick (IP packets: Zenoh framing, TCP/IP headers,
#      the joins and keep-alives included, divided by the ticks run). Without
#      namespaces the bytes are not measured (null, with a note).
# Then, with --repeats K (default 5), K pairs: the step floor, then the
# runtime, unsampled: the row's ticks/s, step floor and /step ratio are the
# medians over these pairs, each pair's ratio is its runtime over the step
# floor run just before it, and the range of those ratios is printed and
# kept (ratio_to_step_floor_range, `repeats`); the events and Zenoh ratios
# divide that median too. The sampled run of step 3 is not a repeat:
# reading every robot's smaps_rollup costs CPU while it ticks. It gives the
# row's start-up, tick latency, PSS and descriptors, and its own ticks/s
# (`sampled_run`, beside step 1's step floor). Both sides measure the
# scenario from tick 0 (the step floor runs with --warmup 0). Every run's
# digest must match; no repeat runs after the sampled run failed.
# A row counts only when the runtime exited 0 and its trace digest equals the
# reference's, the fault run exited 0 and reported the kill, and neither run
# left shared-memory files (/dev/shm/fpf<uid>_RUNID.*) behind; anything else is
# reported as failed with the reason, never skipped. Every command has a
# timeout (default 60 s + 0.3 s per robot).
# --deadline-ms is passed to `coordinator run` (its per-tick report deadline;
# default: the coordinator's own).
#
# Prints a table, then a `targets` line: for the N it ran of 256, 1024 and
# 2048, whether the /step median is at least 0.85, and for N = 1024 and
# 4096, whether the sampled run and every repeat started within 2 s and
# 10 s (printed only: the exit code says whether the rows are ok, not
# whether the machine met the targets). It writes the rows as JSON to --out (default
# out/stress/stress.json; a list of rows, each with a `machine` object: CPU
# model, nproc, physical cores, kernel, memory, load average at the start);
# per-N outputs go to --work (default: next to it). Then draws ticks/s
# against N (runtime, reference, floor pipe and futex; log-log) into
# OUT_STEM.svg and OUT_STEM.png next to the JSON (target/release/stress-plot,
# from the plots crate; skipped with --no-plot, or with a note if the binary
# is missing or fails: the exit code does not depend on the plot).
#
# Notes on the figures:
# - ticks_per_second of the runtime is the median over windows of 50 ticks
#   (the coordinator's runtime.windowed_ticks_per_second; ticks / wall time of
#   the whole tick loop is kept as ticks_per_second_overall); the reference's
#   is ticks / wall time of its loop; the floor's is the median over windows
#   of 50 ticks.
# - detect_ms comes from the fault run (null with --no-fault or N < 2; see
#   detect_ms_note and the `fault` object in each row).
set -euo pipefail

ROBOTS="8,64,256,1024,2048,4096"
TICKS=300
REPEATS=5
OUT="out/stress/stress.json"
TIMEOUT_S=""
DEADLINE_MS=""
WORK=""
BUILD=1
PROFILE=robot
FAULT=1
EVENTS=1
PLOT=1
TRANSPORT=iceoryx2
ROBOTS_GIVEN=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --robots) ROBOTS="$2"; ROBOTS_GIVEN=1; shift 2 ;;
        --transport) TRANSPORT="$2"; shift 2 ;;
        --ticks) TICKS="$2"; shift 2 ;;
        --repeats) REPEATS="$2"; shift 2 ;;
        --out) OUT="$2"; shift 2 ;;
        --timeout-s) TIMEOUT_S="$2"; shift 2 ;;
        --work) WORK="$2"; shift 2 ;;
        --deadline-ms) DEADLINE_MS="$2"; shift 2 ;;
        --no-build) BUILD=0; shift ;;
        --profile) PROFILE="$2"; shift 2 ;;
        --no-fault) FAULT=0; shift ;;
        --no-events) EVENTS=0; shift ;;
        --no-plot) PLOT=0; shift ;;
        -h|--help) awk 'NR > 1 && /^#/ { print; next } NR > 1 { exit }' "$0"; exit 0 ;;
        *) echo "stress.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

case "$TRANSPORT" in
    iceoryx2) ;;
    zenoh) [[ $ROBOTS_GIVEN -eq 1 ]] || ROBOTS="8,32,64" ;;
    *) echo "stress.sh: --transport $TRANSPORT: choose iceoryx2 or zenoh" >&2; exit 2 ;;
esac
case "$PROFILE" in
    robot|release) ;;
    *) echo "stress.sh: --profile $PROFILE: choose robot or release" >&2; exit 2 ;;
esac
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
if [[ $BUILD -eq 1 ]]; then
    # The workspace's build, as scripts/test.sh makes it (building only some
    # packages unifies their features differently and rebuilds).
    cargo build --release --bins >&2
    # The robot processes and the step floor's children in the robot
    # profile (fat LTO, one codegen unit; Cargo.toml): the same code
    # generation on both sides of the /step ratio.
    if [[ $PROFILE == robot ]]; then
        echo "stress.sh: building robot-agent and wakeup-floor in the robot profile (fat LTO; the first build takes minutes)" >&2
        cargo build --profile robot --bins -p robot-agent -p floor-bench >&2
    fi
fi
if [[ $PROFILE == robot && ! ( -x target/robot/robot-agent && -x target/robot/wakeup-floor ) ]]; then
    echo "stress.sh: target/robot/{robot-agent,wakeup-floor} are not built (--no-build): using the release profile" >&2
    PROFILE=release
fi
[[ -n "$WORK" ]] || WORK="$(dirname "$OUT")/stress_work"
mkdir -p "$(dirname "$OUT")" "$WORK"

export STRESS_ROBOTS="$ROBOTS" STRESS_TICKS="$TICKS" STRESS_OUT="$OUT" \
    STRESS_TIMEOUT_S="$TIMEOUT_S" STRESS_DEADLINE_MS="$DEADLINE_MS" STRESS_WORK="$WORK" STRESS_ROOT="$ROOT" \
    STRESS_FAULT="$FAULT" STRESS_EVENTS="$EVENTS" STRESS_PLOT="$PLOT" STRESS_TRANSPORT="$TRANSPORT" \
    STRESS_PROFILE="$PROFILE" STRESS_REPEATS="$REPEATS"
exec python3 - <<'PY'
import json
import os
import platform
import re
import signal
import statistics
import subprocess
import sys
import time

root = os.environ["STRESS_ROOT"]
bin_dir = os.path.join(root, "target", "release")
coord = os.path.join(bin_dir, "coordinator")
# The robots and the step floor in the profile asked for (--profile).
profile = os.environ["STRESS_PROFILE"]
robot_dir = os.path.join(root, "target", profile)
robot_bin = os.path.join(robot_dir, "robot-agent")
floor = os.path.join(robot_dir, "wakeup-floor")
gen = os.path.join(root, "scenarios", "stress", "gen.py")
ticks = int(os.environ["STRESS_TICKS"])
try:
    repeats = int(os.environ["STRESS_REPEATS"])
except ValueError:
    sys.exit("stress.sh: --repeats takes a positive integer")
if repeats < 1:
    sys.exit("stress.sh: --repeats takes a positive integer")
out_path = os.environ["STRESS_OUT"]
work = os.environ["STRESS_WORK"]
timeout_override = os.environ.get("STRESS_TIMEOUT_S") or None
deadline_ms = os.environ.get("STRESS_DEADLINE_MS") or None
fault_on = os.environ.get("STRESS_FAULT", "1") == "1"
events_on = os.environ.get("STRESS_EVENTS", "1") == "1"
plot_on = os.environ.get("STRESS_PLOT", "1") == "1"
zenoh_on = os.environ.get("STRESS_TRANSPORT", "iceoryx2") == "zenoh"
plotter = os.path.join(bin_dir, "stress-plot")
try:
    ns = [int(x) for x in os.environ["STRESS_ROBOTS"].split(",") if x.strip()]
except ValueError:
    sys.exit("stress.sh: --robots takes a comma-separated list of integers")
if ticks < 1 or not ns or min(ns) < 1:
    sys.exit("stress.sh: --ticks and every robot count must be positive")


def log(msg):
    print(f"[stress] {msg}", file=sys.stderr, flush=True)


def timeout_for(n):
    return float(timeout_override) if timeout_override else 60.0 + 0.3 * n


def run_cmd(args, timeout, stdout_path=None, stderr_path=None):
    """Runs a command with a timeout in its own process group; returns
    (exit code or None on timeout, stdout text, stderr tail)."""
    so = open(stdout_path, "w") if stdout_path else subprocess.PIPE
    se = open(stderr_path, "w") if stderr_path else subprocess.PIPE
    p = subprocess.Popen(args, stdout=so, stderr=se, text=True, start_new_session=True)
    try:
        o, e = p.communicate(timeout=timeout)
        code = p.returncode
    except subprocess.TimeoutExpired:
        kill_group(p)
        o, e = p.communicate()
        code = None
    if stdout_path:
        so.close()
        o = open(stdout_path).read()
    if stderr_path:
        se.close()
        e = open(stderr_path).read()
    return code, o or "", tail(e or "")


def kill_group(p, grace=5):
    for sig, wait_s in ((signal.SIGTERM, grace), (signal.SIGKILL, 10)):
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            return
        try:
            p.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def remove_leftovers(rid):
    """What a killed run of ours left in shared memory: removed by
    `coordinator clean`, which knows the run's file names and waits up to
    10 s for the run's processes (robots just killed may still be
    exiting); how many files."""
    r = subprocess.run([coord, "clean", "--run-id", rid, "--wait-s", "10"],
                       capture_output=True, text=True)
    m = re.search(r"removed (\d+) files", r.stdout)
    if r.returncode == 0 and m:
        return int(m.group(1))
    log(f"coordinator clean --run-id {rid} failed (exit {r.returncode}): {tail(r.stderr)}")
    return 0


def tail(text, n=5):
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", l) for l in text.strip().splitlines()]
    return " | ".join(lines[-n:])


def pgrep(args):
    r = subprocess.run(["pgrep"] + args, capture_output=True, text=True)
    return [int(x) for x in r.stdout.split()]


def pss_kib(pid):
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def fd_count(pid):
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def robot_fds(pids):
    """The most descriptors any of these robot processes holds."""
    counts = [c for c in (fd_count(r) for r in pids) if c is not None]
    return max(counts) if counts else None


def shm_files(rid):
    """The files run `rid` has on the host, as `coordinator clean --list`
    names them."""
    r = subprocess.run([coord, "clean", "--run-id", rid, "--list"], capture_output=True, text=True)
    return r.stdout.split()


def cache_sizes():
    """cpu0's caches from sysfs, e.g. "L1d 32K, L1i 32K, L2 4096K, L3 491520K"."""
    import glob
    out = []
    for d in sorted(glob.glob("/sys/devices/system/cpu/cpu0/cache/index*")):
        try:
            level = open(f"{d}/level").read().strip()
            kind = open(f"{d}/type").read().strip()
            size = open(f"{d}/size").read().strip()
        except OSError:
            continue
        tag = {"Data": "d", "Instruction": "i"}.get(kind, "")
        out.append(f"L{level}{tag} {size}")
    return ", ".join(out) or None


def machine_info():
    """The machine the figures were measured on (Linux /proc, uname)."""
    info = {"cpu_model": None, "nproc": None, "logical_cpus": None, "physical_cores": None,
            "kernel": platform.release(), "arch": platform.machine(),
            "mem_total_kib": None, "loadavg_at_start": None, "caches": cache_sizes()}
    try:
        info["nproc"] = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        info["nproc"] = os.cpu_count()
    try:
        logical, cores, phys = 0, set(), None
        with open("/proc/cpuinfo") as f:
            for line in f:
                k, _, v = line.partition(":")
                k, v = k.strip(), v.strip()
                if k == "processor":
                    logical += 1
                elif k == "model name" and info["cpu_model"] is None:
                    info["cpu_model"] = v
                elif k == "physical id":
                    phys = v
                elif k == "core id":
                    cores.add((phys, v))
        info["logical_cpus"] = logical or None
        info["physical_cores"] = len(cores) or None
    except OSError:
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    info["mem_total_kib"] = int(line.split()[1])
    except OSError:
        pass
    try:
        info["loadavg_at_start"] = [float(x) for x in open("/proc/loadavg").read().split()[:3]]
    except (OSError, ValueError):
        pass
    return info


def run_runtime(n, scen, d, rid, timeout, tag="run", extra=(), sample=True, prefix=()):
    """A multi-process run; sampled once every robot has joined (`sample`).
    Returns (exit code or None on timeout, stdout, stderr tail, samples,
    when sampled, wall s, robot processes that outlived it, shared-memory
    files it left)."""
    out_f = os.path.join(d, f"{tag}.json")
    err_f = os.path.join(d, f"{tag}.log")
    so, se = open(out_f, "w"), open(err_f, "w")
    args = list(prefix) + [coord, "run", scen, "--out", os.path.join(d, tag), "--force", "--spawn",
            "--no-trace", "--json", "--run-id", rid, "--robot-bin", robot_bin,
            "--join-timeout-s", str(int(max(60, timeout)))] + list(extra)
    if deadline_ms:
        args += ["--deadline-ms", deadline_ms]
    t_start = time.monotonic()
    # --json lowers the coordinator's default log level to warn; its info
    # line "robots joined" is what the sampler waits for.
    env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "coordinator=info,warn"))
    p = subprocess.Popen(args, stdout=so, stderr=se, text=True, start_new_session=True, env=env)
    samples = []  # (robot pids seen, pss list, coordinator fds, most fds of a robot)
    joined_at = None
    timed_out = False
    last_sample = 0.0
    last_pre = 0.0
    pre = None
    while p.poll() is None:
        now = time.monotonic()
        if now - t_start > timeout:
            timed_out = True
            # SIGTERM first: the coordinator then ends its robots and cleans up.
            kill_group(p, grace=60)
            break
        if not sample:
            time.sleep(0.02)
            continue
        if joined_at is None:
            try:
                if "robots joined" in open(err_f).read():
                    joined_at = now
            except OSError:
                pass
        # Before the join: a fallback for runs too short to be sampled after
        # it (every 0.5 s; every 20 ms at N <= 64 until one sample is taken,
        # since such a run can be over in 50 ms; listing processes that
        # often would slow the start-up of a large N).
        pre_every = 0.02 if (n <= 64 and pre is None) else 0.5
        if joined_at is None and now - last_pre > pre_every:
            robots = pgrep(["-f", f"robot-agent.*--run-id {rid}( |$)"])
            if len(robots) >= n:
                pss = [v for v in (pss_kib(r) for r in robots) if v is not None]
                if pss:
                    pre = (len(robots), pss, fd_count(p.pid), robot_fds(robots))
            last_pre = time.monotonic()
        # One sample after the join: reading smaps_rollup of every robot
        # costs CPU the run would use (with three, N = 1024 measured 61
        # ticks/s in stress.sh against 67-74 in standalone runs).
        if joined_at is not None and len(samples) < 1 and now - last_sample > 1.0:
            robots = pgrep(["-f", f"robot-agent.*--run-id {rid}( |$)"])
            pss = [v for v in (pss_kib(r) for r in robots) if v is not None]
            fds = fd_count(p.pid)
            if p.poll() is None and pss:
                samples.append((len(robots), pss, fds, robot_fds(robots)))
            last_sample = time.monotonic()
        time.sleep(0.02)
    code = p.wait()
    sampled = "during the run"
    if not samples and pre is not None:
        samples, sampled = [pre], "before the join (the run was too short to sample)"
    so.close()
    se.close()
    wall = time.monotonic() - t_start
    left = pgrep(["-f", f"robot-agent.*--run-id {rid}( |$)"])
    for pid in left:  # our own robots, if any outlived the run
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    shm_left = len(shm_files(rid))
    if shm_left or timed_out or code != 0:
        n = remove_leftovers(rid)
        if n:
            log(f"removed {n} shared-memory leftovers of run {rid}")
    return ((None if timed_out else code), open(out_f).read(), tail(open(err_f).read()),
            samples, sampled, wall, len(left), shm_left)


def fault_run(n, d, timeout, row):
    """Kills robot N/2 at tick K of an F-tick run; fills row["fault"] and
    row["detect_ms"]; returns the reasons the row fails for (if any)."""
    kill_robot = n // 2
    kill_tick = max(1, min(ticks // 4, 100))
    fault_ticks = max(ticks // 2, kill_tick + 10)
    f = {"robot": kill_robot, "kill_tick": kill_tick, "ticks": fault_ticks,
         "exit_code": None, "exited_0": False, "detected_tick": None, "detect_ms": None,
         "cause": None, "ticks_run": None, "failures": None, "shm_leftovers": None,
         "wall_s": None, "reason": None}
    row["fault"] = f
    row["detect_ms_note"] = (f"fault run: robot {kill_robot} SIGKILLed when tick {kill_tick} of a "
                             f"{fault_ticks}-tick run began; ms from the kill to its removal "
                             "from the membership (the coordinator's runtime.failures[].detect_ms)")
    scen = os.path.join(d, f"stress_{n}_fault.toml")
    with open(scen, "w") as fh:
        r = subprocess.run([sys.executable, gen, str(n), str(fault_ticks)], stdout=fh,
                           stderr=subprocess.PIPE, text=True)
    if r.returncode != 0:
        f["reason"] = f"fault scenario generation failed: {tail(r.stderr)}"
        return [f["reason"]]
    rid = f"sf{n}-{os.getpid() % 100000}"
    log(f"N={n}: fault run (run id {rid}, kill robot {kill_robot} at tick {kill_tick} of {fault_ticks})")
    code, o, e, _, _, wall, leftovers, shm_left = run_runtime(
        n, scen, d, rid, timeout, tag="fault", extra=["--no-plots", "--kill", f"{kill_robot}@{kill_tick}"], sample=False)
    f["exit_code"], f["exited_0"], f["wall_s"], f["shm_leftovers"] = code, code == 0, wall, shm_left
    reasons = []
    if leftovers:
        reasons.append(f"{leftovers} robot-agent processes outlived the fault run (killed)")
    if shm_left and code == 0:
        reasons.append(f"the fault run left {shm_left} files in /dev/shm (removed)")
    if code != 0:
        reasons.append("fault run " + ("timed out" if code is None else f"exited {code}") + f": {e}")
    else:
        try:
            m = json.loads(o)
        except ValueError:
            m = {}
            reasons.append(f"fault run: no JSON on stdout: {tail(o)}")
        fails = (m.get("runtime") or {}).get("failures") or []
        f["ticks_run"] = m.get("ticks")
        f["failures"] = len(fails)
        mine = [x for x in fails if x.get("robot") == kill_robot and x.get("tick") == kill_tick]
        if mine:
            x = mine[0]
            f["detected_tick"], f["detect_ms"], f["cause"] = x.get("detected_tick"), x.get("detect_ms"), x.get("cause")
            row["detect_ms"] = f["detect_ms"]
        elif m:
            reasons.append(f"fault run: the kill of robot {kill_robot} at tick {kill_tick} is not "
                           f"among runtime.failures ({len(fails)} entries)")
        if len(fails) > len(mine):
            reasons.append(f"fault run: {len(fails) - len(mine)} other robots failed")
        if f["ticks_run"] is not None and f["ticks_run"] != fault_ticks:
            reasons.append(f"fault run ran {f['ticks_run']} ticks, not {fault_ticks}")
    f["reason"] = "; ".join(reasons) or None
    return reasons


def lo_tx_bytes(netns):
    """Bytes sent on the loopback of network namespace `netns`."""
    r = subprocess.run(["ip", "-n", netns, "-s", "-j", "link", "show", "lo"],
                       capture_output=True, text=True)
    return json.loads(r.stdout)[0]["stats64"]["tx"]["bytes"] if r.returncode == 0 else None


def free_port():
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_run(n, scen, d, timeout, row):
    """The run over Zenoh (3z); fills row["zenoh"], returns the reasons the
    row fails for (if any)."""
    zrid = f"sz{n}-{os.getpid() % 100000}"
    ns = f"fpfsz{n}-{os.getpid() % 100000}"
    have_ns = subprocess.run(["ip", "netns", "add", ns], capture_output=True).returncode == 0
    z = {"exit_code": None, "ticks_per_second": None, "ticks_per_second_overall": None,
         "tick_latency_us": None, "startup_s": None, "digest": None, "digest_match": None,
         "wire_bytes_per_tick": None, "wire_bytes": None, "ticks_run": None,
         "wire_note": None, "wall_s": None, "netns": have_ns}
    row["zenoh"] = z
    try:
        if have_ns:
            subprocess.run(["ip", "-n", ns, "link", "set", "lo", "up"], check=True)
            prefix, listen = ["ip", "netns", "exec", ns], "tcp/127.0.0.1:7447"
            before = lo_tx_bytes(ns)
        else:
            prefix, listen, before = [], f"tcp/127.0.0.1:{free_port()}", None
            z["wire_note"] = "not measured: no network namespace (needs root and ip netns)"
        log(f"N={n}: multi-process runtime over Zenoh (run id {zrid}" + (f", netns {ns})" if have_ns else ")"))
        code, o, e, _, _, wall, leftovers, _ = run_runtime(
            n, scen, d, zrid, timeout, tag="zenoh", sample=False, prefix=prefix,
            extra=["--no-plots", "--transport", "zenoh", "--listen", listen])
        z["exit_code"], z["wall_s"] = code, wall
        after = lo_tx_bytes(ns) if have_ns else None
    finally:
        if have_ns:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    reasons = []
    if leftovers:
        reasons.append(f"{leftovers} robot-agent processes outlived the zenoh run (killed)")
    if code != 0:
        return reasons + ["zenoh run " + ("timed out" if code is None else f"exited {code}") + f": {e}"]
    m = json.loads(o)
    z.update(runtime_figures(m))
    z["ticks_run"] = m.get("ticks")
    if before is not None and after is not None and m.get("ticks"):
        z["wire_bytes"] = after - before
        z["wire_bytes_per_tick"] = (after - before) / m["ticks"]
    if row["reference_digest"] is not None:
        z["digest_match"] = z["digest"] == row["reference_digest"]
        if not z["digest_match"]:
            reasons.append("zenoh run: trace digest differs from the reference's")
    if (m.get("runtime") or {}).get("failures"):
        reasons.append(f"zenoh run: {len(m['runtime']['failures'])} robots failed mid-run")
    return reasons


def runtime_figures(m):
    """The figures of one `coordinator run --json` output that go into a row."""
    rt = m.get("runtime", {})
    lat = rt.get("tick_latency_us") or {}
    return {
        "ticks_per_second": (rt.get("windowed_ticks_per_second") or {}).get("median") or m.get("ticks_per_second"),
        "ticks_per_second_overall": m.get("ticks_per_second"),
        "tick_latency_us": {"p50": lat.get("p50"), "p99": lat.get("p99"), "max": lat.get("max")},
        "startup_s": rt.get("join_s"),
        "digest": m.get("trace_digest"),
        "notify_shortfalls": rt.get("notify_shortfalls"),
    }


def ratio(a, b):
    return a / b if (a is not None and b) else None


def runtime_outcome(code, o, e, leftovers, shm_left, reasons, what="runtime"):
    """The JSON of a runtime run that exited 0 and ran every tick, else
    None; what went wrong is added to `reasons`."""
    if leftovers:
        reasons.append(f"{leftovers} robot-agent processes outlived the {what} (killed)")
    if shm_left and code == 0:
        reasons.append(f"the {what} left {shm_left} files in /dev/shm (removed)")
    if code != 0:
        reasons.append(what + " " + ("timed out" if code is None else f"exited {code}") + f": {e}")
        return None
    m = json.loads(o)
    if m.get("ticks") != ticks:
        reasons.append(f"{what} ran {m.get('ticks')} ticks, not {ticks}")
    fails = len(m.get("runtime", {}).get("failures") or [])
    if fails:
        reasons.append(f"{what}: {fails} robots failed mid-run")
    return m


def step_floor_args(scen):
    """The step floor on `scen`, over the ticks the runtime's rate covers:
    from tick 0 (the floor's default warm-up would skip the first tenth)."""
    return ["--variant", "futex-step", "--scenario", scen, "--warmup", "0"]


def step_floor(n, scen, timeout, reasons):
    """The step floor's ticks/s on `scen` (None if it failed)."""
    code, o, e = run_cmd([floor, "--robots", str(n), "--ticks", str(ticks), "--json"] + step_floor_args(scen),
                         timeout)
    if code != 0:
        reasons.append("step floor " + ("timed out" if code is None else f"exited {code}") + f": {e}")
        return None
    return json.loads(o)["floor_ticks_per_second"].get("futex_step")


def repeat(n, scen, d, timeout, r, reasons):
    """Repeat `r` (from 0): the step floor, then the runtime, unsampled."""
    log(f"N={n}: repeat {r + 1} of {repeats}: step floor, then the runtime")
    out = {"step_floor": step_floor(n, scen, timeout, reasons), "runtime": None, "digest": None,
           "startup_s": None}
    rid = f"st{n}r{r}-{os.getpid() % 100000}"
    code, o, e, _, _, _, leftovers, shm_left = run_runtime(
        n, scen, d, rid, timeout, tag=f"run_r{r}", extra=["--no-plots"], sample=False)
    m = runtime_outcome(code, o, e, leftovers, shm_left, reasons, what=f"runtime repeat {r + 1}")
    if m is not None:
        f = runtime_figures(m)
        out["runtime"], out["digest"] = f["ticks_per_second"], f["digest"]
        out["startup_s"] = f["startup_s"]
    return out


def summarise_repeats(row):
    """Medians over the repeats into the row's headline figures; each
    repeat's ratio to its own step floor, and their range."""
    reps = row["repeats"]
    for rp in reps:
        rp["ratio_to_step_floor"] = ratio(rp["runtime"], rp["step_floor"])
    def med(key):
        vals = [rp[key] for rp in reps if rp[key] is not None]
        return (statistics.median(vals), min(vals), max(vals)) if vals else (None, None, None)
    row["ticks_per_second"], lo, hi = med("runtime")
    row["ticks_per_second_range"] = [lo, hi] if lo is not None else None
    row["floor_ticks_per_second"]["futex_step"], lo, hi = med("step_floor")
    row["step_floor_ticks_per_second_range"] = [lo, hi] if lo is not None else None
    r_med, lo, hi = med("ratio_to_step_floor")
    row["ratio_to_step_floor_range"] = [lo, hi] if lo is not None else None
    _, lo, hi = med("startup_s")
    row["startup_s_range"] = [lo, hi] if lo is not None else None
    return r_med


machine = machine_info()
log("machine: " + ", ".join(f"{k}={v}" for k, v in machine.items()))
rows = []
for n in ns:
    d = os.path.join(work, f"n{n}")
    os.makedirs(d, exist_ok=True)
    timeout = timeout_for(n)
    row = {"robots": n, "ticks": ticks, "status": "failed", "reason": None,
           "deadline_ms": int(deadline_ms) if deadline_ms else None,
           "ticks_per_second": None,
           "ticks_per_second_source": "the median over the repeats of the coordinator's median over windows of 50 ticks (runtime.windowed_ticks_per_second)",
           "ticks_per_second_overall": None, "wake": None,
           "events": None, "futex_gain_over_events": None,
           "tick_latency_us": None, "reference_ticks_per_second": None,
           "floor_ticks_per_second": {"pipe": None, "futex": None, "futex_step": None},
           "floor_tick_latency_us": {"pipe": None, "futex": None, "futex_step": None},
           "ratio_to_reference": None,
           "ratio_to_floor": {"pipe": None, "futex": None, "futex_step": None},
           "multi_tick_over_reference_tick": None,
           "step_floor_over_futex_floor": None,
           "step_floor_tick_over_reference_tick": None,
           "startup_s": None, "startup_s_range": None,
           "robot_pss_kib": None, "coordinator_fds": None, "robot_fds_max": None,
           "detect_ms": None, "detect_ms_note": None, "fault": None,
           "digest_match": None, "digest": None, "reference_digest": None,
           "notify_shortfalls": None, "runtime_failures": None, "wall_s": None,
           "shm_leftovers": None, "zenoh": None, "zenoh_tick_over_iceoryx2_tick": None,
           "sampled_run": None, "repeats": None, "ticks_per_second_range": None,
           "step_floor_ticks_per_second_range": None, "ratio_to_step_floor_range": None,
           "robot_profile": profile, "machine": machine}
    reasons = []
    scen = os.path.join(d, f"stress_{n}.toml")
    with open(scen, "w") as f:
        r = subprocess.run([sys.executable, gen, str(n), str(ticks)], stdout=f, stderr=subprocess.PIPE, text=True)
    if r.returncode != 0:
        row["reason"] = f"scenario generation failed: {tail(r.stderr)}"
        rows.append(row)
        continue
    code, o, e = run_cmd([coord, "validate", scen], 120)
    if code != 0:
        row["reason"] = f"scenario invalid (exit {code}): {e or tail(o)}"
        rows.append(row)
        continue

    # 1. The wake-up floor.
    log(f"N={n}: wake-up floor")
    # Two invocations, so a failed step floor keeps the empty floors' figures.
    for variants, extra in ((("pipe", "futex"), []),
                            (("futex_step",), step_floor_args(scen))):
        code, o, e = run_cmd([floor, "--robots", str(n), "--ticks", str(ticks), "--json"] + extra, timeout)
        if code == 0:
            fl = json.loads(o)
            for v in variants:
                row["floor_ticks_per_second"][v] = fl["floor_ticks_per_second"].get(v)
                lat = fl["variants"][v]["tick_latency_us"]
                row["floor_tick_latency_us"][v] = {"p50": lat["p50"], "p99": lat["p99"]}
        else:
            what = "step floor" if extra else "floor"
            reasons.append(what + " " + ("timed out" if code is None else f"exited {code}") + f": {e}")

    # 2. The reference simulator.
    log(f"N={n}: reference simulator")
    code, o, e = run_cmd([coord, "simulate", scen, "--out", os.path.join(d, "reference"), "--force", "--no-trace", "--json"], timeout)
    ref = None
    if code == 0:
        ref = json.loads(o)
        row["reference_ticks_per_second"] = ref["ticks_per_second"]
        row["reference_digest"] = ref["trace_digest"]
    else:
        reasons.append("reference " + ("timed out" if code is None else f"exited {code}") + f": {e}")

    # 3. The multi-process runtime, sampled; then (--repeats) the step floor
    # and the runtime, unsampled, alternating, so that each repeat's ratio
    # pairs runs taken a few seconds apart on a VM whose speed drifts.
    rid = f"st{n}-{os.getpid() % 100000}"
    log(f"N={n}: multi-process runtime (run id {rid}, timeout {timeout:.0f} s)")
    code, o, e, samples, sampled, wall, leftovers, shm_left = run_runtime(n, scen, d, rid, timeout)
    row["wall_s"] = wall
    row["shm_leftovers"] = shm_left
    m = runtime_outcome(code, o, e, leftovers, shm_left, reasons)
    if m is not None:
        row.update(runtime_figures(m))
        row["wake"] = m.get("runtime", {}).get("wake")
        row["runtime_failures"] = len(m.get("runtime", {}).get("failures") or [])
    row["sampled_run"] = {"ticks_per_second": row["ticks_per_second"], "digest": row["digest"],
                          "step_floor_ticks_per_second": row["floor_ticks_per_second"]["futex_step"]}
    row["repeats"] = [repeat(n, scen, d, timeout, r, reasons) for r in range(repeats)] if m is not None else []
    # From here on the row's ticks/s and step floor are the repeats' medians.
    step_ratio = summarise_repeats(row)
    if samples:
        full = [s for s in samples if s[0] >= n] or samples
        robots_seen, pss, fds, rfds = full[-1]
        row["robot_pss_kib"] = {"median": statistics.median(pss), "max": max(pss),
                                "processes_sampled": len(pss), "samples": len(samples),
                                "sampled": sampled}
        row["coordinator_fds"] = max(s[2] for s in samples if s[2] is not None) if any(s[2] is not None for s in samples) else None
        row["robot_fds_max"] = rfds
    # 3b. The same run woken by iceoryx2 events (the fallback).
    if events_on:
        erid = f"se{n}-{os.getpid() % 100000}"
        log(f"N={n}: multi-process runtime, --wake events (run id {erid})")
        code, o, e, _, _, wall, leftovers, shm_left = run_runtime(
            n, scen, d, erid, timeout, tag="events", extra=["--no-plots", "--wake", "events"], sample=False)
        ev = {"exit_code": code, "ticks_per_second": None, "ticks_per_second_overall": None,
              "tick_latency_us": None, "startup_s": None, "digest": None, "digest_match": None,
              "notify_shortfalls": None, "wall_s": wall}
        row["events"] = ev
        if leftovers:
            reasons.append(f"{leftovers} robot-agent processes outlived the events run (killed)")
        if shm_left and code == 0:
            reasons.append(f"the events run left {shm_left} files in /dev/shm (removed)")
        if code == 0:
            em = json.loads(o)
            ert = em.get("runtime", {})
            ev.update(runtime_figures(em))
            if row["reference_digest"] is not None:
                ev["digest_match"] = ev["digest"] == row["reference_digest"]
                if not ev["digest_match"]:
                    reasons.append("events run: trace digest differs from the reference's")
            if ert.get("failures"):
                reasons.append(f"events run: {len(ert['failures'])} robots failed mid-run")
            if ev["notify_shortfalls"]:
                reasons.append(f"events run: notify() missed listeners on {ev['notify_shortfalls']} ticks")
        elif code is not None and "open files in the coordinator" in e:
            # The coordinator refuses, up front, an N whose event
            # listeners need more descriptors than its limit: a property
            # of the fallback on this machine, not a failure of the run.
            ev["note"] = "not run: " + e.strip().splitlines()[-1].removeprefix("Error: ")
            log(f"N={n}: --wake events {ev['note']}")
        else:
            reasons.append("events run " + ("timed out" if code is None else f"exited {code}") + f": {e}")
        row["futex_gain_over_events"] = ratio(row["ticks_per_second"], ev["ticks_per_second"])

    # 3z. The same run over Zenoh.
    if zenoh_on:
        reasons += zenoh_run(n, scen, d, timeout, row)
        row["zenoh_tick_over_iceoryx2_tick"] = ratio(row["ticks_per_second"], row["zenoh"]["ticks_per_second"])

    # 4. The fault run: robot N/2 killed mid-run (a separate, shorter run).
    if not fault_on:
        row["detect_ms_note"] = "not measured: --no-fault"
    elif n < 2:
        row["detect_ms_note"] = "not measured: a fault run needs at least 2 robots"
    else:
        reasons += fault_run(n, d, timeout, row)
    if row["digest"] is not None and row["reference_digest"] is not None:
        digests = [row["digest"]] + [rp["digest"] for rp in row["repeats"] if rp["digest"] is not None]
        row["digest_match"] = all(dg == row["reference_digest"] for dg in digests)
        if not row["digest_match"]:
            reasons.append("trace digest differs from the reference's")
    tps = row["ticks_per_second"]
    row["ratio_to_reference"] = ratio(tps, row["reference_ticks_per_second"])
    row["multi_tick_over_reference_tick"] = ratio(row["reference_ticks_per_second"], tps)
    for v in ("pipe", "futex"):
        row["ratio_to_floor"][v] = ratio(tps, row["floor_ticks_per_second"][v])
    # The median of the repeats' paired ratios.
    row["ratio_to_floor"]["futex_step"] = step_ratio
    fts = row["floor_ticks_per_second"]
    row["step_floor_over_futex_floor"] = ratio(fts["futex_step"], fts["futex"])
    row["step_floor_tick_over_reference_tick"] = ratio(row["reference_ticks_per_second"], fts["futex_step"])
    if not reasons and row["digest_match"]:
        row["status"] = "ok"
    else:
        row["reason"] = "; ".join(reasons) or "no digest to compare"
    rows.append(row)
    log(f"N={n}: {row['status']}" + (f" ({row['reason']})" if row["reason"] else ""))

with open(out_path, "w") as f:
    json.dump(rows, f, indent=2)
    f.write("\n")


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def span(lohi):
    return "-" if not lohi else f"{lohi[0]:.2f}-{lohi[1]:.2f}"


hdr = f"{'N':>5} {'status':>6} {'ticks/s':>9} {'events':>8} {'p50 us':>9} {'p99 us':>9} {'ref t/s':>9} {'pipe t/s':>9} {'futex t/s':>9} {'step t/s':>9} {'/ref':>6} {'/futex':>6} {'/step':>6} {'/step range':>11} {'start s':>7} {'start range':>11} {'PSS med/max KiB':>16} {'fds':>6} {'r fds':>5} {'detect ms':>9} digest"
print(hdr)
for r in rows:
    lat = r["tick_latency_us"] or {}
    pss = r["robot_pss_kib"] or {}
    pss_s = f"{fmt(pss.get('median'), '.0f')}/{fmt(pss.get('max'), '.0f')}" if pss else "-"
    dm = {True: "match", False: "DIFFERS", None: "-"}[r["digest_match"]]
    ev_tps = (r.get("events") or {}).get("ticks_per_second")
    print(f"{r['robots']:>5} {r['status']:>6} {fmt(r['ticks_per_second'], '.1f'):>9} {fmt(ev_tps, '.1f'):>8} {fmt(lat.get('p50'), '.0f'):>9} "
          f"{fmt(lat.get('p99'), '.0f'):>9} {fmt(r['reference_ticks_per_second'], '.1f'):>9} "
          f"{fmt(r['floor_ticks_per_second']['pipe'], '.1f'):>9} {fmt(r['floor_ticks_per_second']['futex'], '.1f'):>9} "
          f"{fmt(r['floor_ticks_per_second']['futex_step'], '.1f'):>9} "
          f"{fmt(r['ratio_to_reference'], '.2f'):>6} {fmt(r['ratio_to_floor']['futex'], '.2f'):>6} "
          f"{fmt(r['ratio_to_floor']['futex_step'], '.2f'):>6} {span(r['ratio_to_step_floor_range']):>11} "
          f"{fmt(r['startup_s'], '.2f'):>7} {span(r['startup_s_range']):>11} {pss_s:>16} {fmt(r['coordinator_fds'], 'd'):>6} {fmt(r['robot_fds_max'], 'd'):>5} {fmt(r['detect_ms'], '.1f'):>9} {dm}")
    if r["status"] != "ok":
        print(f"      failed: {r['reason']}")
print(f"wrote {out_path}")
m = machine
print(f"machine: {m['cpu_model']}, nproc {m['nproc']} ({m['physical_cores']} physical cores), "
      f"Linux {m['kernel']}, caches {m['caches'] or '-'}, "
      f"{fmt(m['mem_total_kib'] and m['mem_total_kib'] / 1048576, '.1f')} GiB"
      f" (in every row's `machine`)")
print(f"robots and step floor: the {profile} profile (target/{profile}/; each row's `robot_profile`)")
# The targets this benchmark is held to (docs/performance.md): the runtime
# at least this fraction of the step floor, and start-ups within these
# times in the sampled run and in every repeat.
RATIO_TARGET = {256: 0.85, 1024: 0.85, 2048: 0.85}
STARTUP_TARGET_S = {1024: 2.0, 4096: 10.0}
by_n = {r["robots"]: r for r in rows}
verdicts = []
for n, want in RATIO_TARGET.items():
    got = by_n[n]["ratio_to_floor"]["futex_step"] if n in by_n else None
    if n in by_n:
        verdicts.append(f"/step >= {want} at N = {n}: " +
                        ("not measured" if got is None else f"{got:.2f}, " + ("met" if got >= want else "NOT met")))
for n, want in STARTUP_TARGET_S.items():
    if n in by_n:
        r = by_n[n]
        seen = [v for v in [r["startup_s"]] + list(r["startup_s_range"] or []) if v is not None]
        verdicts.append(f"start-up within {want:g} s at N = {n}: " +
                        ("not measured" if not seen else f"at most {max(seen):.2f} s, " + ("met" if max(seen) <= want else "NOT met")))
if verdicts:
    print("targets: " + "; ".join(verdicts))
zrows = [r for r in rows if r.get("zenoh")]
if zrows:
    print(f"\n{'N':>5} {'iox t/s':>9} {'iox p50':>8} {'iox p99':>8} {'zenoh t/s':>9} {'zn p50':>8} {'zn p99':>8} "
          f"{'zn/iox tick':>11} {'wire B/tick':>11} {'B/tick/robot':>12} digest")
    for r in zrows:
        z, lat, zl = r["zenoh"], r["tick_latency_us"] or {}, r["zenoh"]["tick_latency_us"] or {}
        dm = {True: "match", False: "DIFFERS", None: "-"}[z["digest_match"]]
        wb = z["wire_bytes_per_tick"]
        print(f"{r['robots']:>5} {fmt(r['ticks_per_second'], '.1f'):>9} {fmt(lat.get('p50'), '.0f'):>8} "
              f"{fmt(lat.get('p99'), '.0f'):>8} {fmt(z['ticks_per_second'], '.1f'):>9} {fmt(zl.get('p50'), '.0f'):>8} "
              f"{fmt(zl.get('p99'), '.0f'):>8} {fmt(r['zenoh_tick_over_iceoryx2_tick'], '.1f'):>11} "
              f"{fmt(wb, '.0f'):>11} {fmt(wb and wb / r['robots'], '.0f'):>12} {dm}")
    notes = {z["wire_note"] for z in (r["zenoh"] for r in zrows) if z["wire_note"]}
    for note in notes:
        print(f"wire bytes: {note}")
faults = [r for r in rows if r.get("fault")]
if faults:
    print("fault runs: " + "; ".join(
        f"N={r['robots']}: robot {r['fault']['robot']} killed at tick {r['fault']['kill_tick']}/{r['fault']['ticks']}, "
        f"exit {r['fault']['exit_code']}, detected at tick {r['fault']['detected_tick']} "
        f"after {fmt(r['fault']['detect_ms'], '.1f')} ms ({r['fault']['cause']})" for r in faults))

# The figure: ticks/s against N, next to the JSON.
if plot_on:
    stem = os.path.splitext(out_path)[0]
    if not os.access(plotter, os.X_OK):
        print(f"note: no plot ({plotter} is missing: cargo build --release -p plots)")
    else:
        code, o, e = run_cmd([plotter, out_path, stem], 120)
        if code == 0:
            print("plot: " + ", ".join(o.split()))
        else:
            print(f"note: no plot (stress-plot " + ("timed out" if code is None else f"exited {code}") + f": {e})")
sys.exit(0 if all(r["status"] == "ok" for r in rows) else 1)
PY
