#!/usr/bin/env python3
"""Runs every fault the runtime handles and prints the fault table of docs/faults.md
(measured detection and re-formation figures) as Markdown.

    scripts/fault_table.py            (needs cargo build --release --bins)
    scripts/fault_table.py --quick    (the first row only: a smoke run)
"""
import atexit, json, os, re, shutil, signal, subprocess, sys, tempfile, time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
B = os.path.join(ROOT, "target", "release")
SC = os.path.join(ROOT, "scenarios")
TMP = tempfile.mkdtemp(prefix="fpf-faults-")
# The runs' outputs (about 130 MB) go when the script ends, however it ends:
# atexit runs on a normal end, an error and Ctrl-C; SIGTERM and SIGHUP end
# it in `terminated` below.
atexit.register(shutil.rmtree, TMP, True)
# Every background process group this script starts (a launch.sh run, a
# coordinator and its robots), ended on the way out before the outputs go
# (atexit runs this first), so an interrupted script leaves no run going.
STARTED = []
# The processes `run` is waiting for now (see `terminated`).
FOREGROUND = set()


def terminated(sig, _frame):
    # Ends the script inside the handler with plain os calls: an exception
    # raised from a handler can land in subprocess's wait while it holds
    # its lock, and the wait on the way out then blocks on it for ever.
    for pid in list(FOREGROUND):
        try:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except OSError:
            pass
    end_started()
    shutil.rmtree(TMP, True)
    os._exit(128 + sig)


def reaped(pid):
    try:
        return os.waitpid(pid, os.WNOHANG)[0] == pid
    except ChildProcessError:
        return True


def run(args, check=False, timeout=None, capture_output=False, **kw):
    """subprocess.run, with the process known to `terminated`."""
    if capture_output:
        kw.update(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with subprocess.Popen(args, **kw) as p:
        FOREGROUND.add(p.pid)
        try:
            out, err = p.communicate(timeout=timeout)
        except BaseException:
            p.kill()
            raise
        finally:
            FOREGROUND.discard(p.pid)
    r = subprocess.CompletedProcess(args, p.returncode, out, err)
    if check:
        r.check_returncode()
    return r


for _sig in (signal.SIGTERM, signal.SIGHUP):
    signal.signal(_sig, terminated)


def background(args, run_id, **kw):
    p = subprocess.Popen(args, start_new_session=True, **kw)
    STARTED.append((p, run_id))
    return p


def remove_leftovers(rid):
    """What a killed run of ours left in shared memory, removed by
    `coordinator clean` (which knows the run's file names and waits up to
    10 s for a process of the run still ending). Plain os calls, as
    `terminated` needs; its report goes to /dev/null."""
    coord = os.path.join(B, "coordinator")
    try:
        pid = os.posix_spawn(coord, [coord, "clean", "--run-id", rid, "--wait-s", "10"],
                             os.environ,
                             file_actions=[(os.POSIX_SPAWN_OPEN, 1, os.devnull, os.O_WRONLY, 0),
                                           (os.POSIX_SPAWN_OPEN, 2, os.devnull, os.O_WRONLY, 0)])
        os.waitpid(pid, 0)
    except OSError:
        pass


def end_started():
    # SIGTERM first: launch.sh hands it to its coordinator, which ends the
    # run and cleans up; SIGKILL only for what is left after 5 s, and then
    # the run's files go by hand. Plain os calls, as `terminated` needs.
    # A group already waited for is not signalled: its number may be reused.
    live = [(p, rid) for p, rid in STARTED if p.returncode is None]
    for p, _ in live:
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except OSError:
            pass
    end = time.monotonic() + 5
    for p, _ in live:
        while time.monotonic() < end and not reaped(p.pid):
            time.sleep(0.05)
        try:
            os.killpg(p.pid, signal.SIGKILL)
            os.waitpid(p.pid, 0)
        except OSError:
            pass
    for _, rid in STARTED:
        remove_leftovers(rid)


atexit.register(end_started)
n = 0


def out_dir():
    global n
    n += 1
    return os.path.join(TMP, f"r{n}")


def metrics(d):
    with open(os.path.join(d, "metrics.json")) as f:
        return json.load(f)


def coordinator(*args, timeout=300):
    run([os.path.join(B, "coordinator"), *args], check=True, timeout=timeout,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def reference(scenario, faults):
    d = out_dir()
    coordinator("simulate", scenario, "--out", d, "--no-trace", *faults)
    return metrics(d)["trace_digest"]


def spawn(scenario, faults, extra=()):
    d = out_dir()
    coordinator("run", scenario, "--out", d, "--spawn", "--no-trace", *faults, *extra)
    return metrics(d)


def long_scenario(name):
    text = open(os.path.join(SC, name)).read()
    text = re.sub(r"max_ticks = \d+", "max_ticks = 10000000", text)
    text = text.replace("[stop]\n", "[stop]\nwhen_settled = false\n")
    p = os.path.join(TMP, "long_" + name)
    open(p, "w").write(text)
    return p


def with_fixture(fixture, extra=()):
    """Coordinator plus 4 robot-agents plus one fixture as robot 3."""
    d = out_dir()
    ready = os.path.join(TMP, f"ready{n}")
    rid = f"ft{os.getpid() % 10000}{n}"
    env = dict(os.environ, FAULT_TICK="50", FAULT_HANG_MS="1500")
    c = background([os.path.join(B, "coordinator"), "run", os.path.join(SC, "self_organize_5.toml"), "--out", d,
                          "--run-id", rid, "--ready-file", ready, "--no-trace", *extra], rid,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not os.path.exists(ready):
        time.sleep(0.01)
    procs = [background([os.path.join(B, fixture if i == 3 else "robot-agent"), "--run-id", rid, "--id", str(i)], rid,
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(5)]
    c.wait(timeout=300)
    codes = [p.wait(timeout=60) for p in procs]
    return metrics(d), codes[3]


rows = []
QUICK = sys.argv[1:] == ["--quick"]
if sys.argv[1:] and not QUICK:
    sys.exit(f"usage: {sys.argv[0]} [--quick]")


def row(fault, how, detect, reform, outcome):
    rows.append(f"| {fault} | {how} | {detect} | {reform} | {outcome} |")


def print_table():
    print("| fault | how | detection | re-formation | outcome |")
    print("|---|---|---|---|---|")
    print("\n".join(rows))


def digest_ok(m, ref):
    return "digest = reference" if m["trace_digest"] == ref else "DIGEST DIFFERS"


so5 = os.path.join(SC, "self_organize_5.toml")
np_ = os.path.join(SC, "narrow_passage.toml")

f = ["--kill", "2@800"]
m = spawn(so5, f)
x = m["runtime"]["failures"][0]
row("robot killed (SIGKILL)", "`run --spawn --kill 2@800`, 5 robots", f"{x['detect_ms']:.1f} ms",
    f"{x['reformation_ticks']} ticks to a regular square", f"side CV {m['formation']['final_side_cv']:.4f}, {digest_ok(m, reference(so5, f))}")
if QUICK:
    print_table()
    sys.exit(0)

f = ["--kill", "0@600", "--kill", "1@1800", "--kill", "3@3000", "--kill", "4@4200"]
m = spawn(np_, f)
xs = m["runtime"]["failures"]
row("4 of 5 killed, one by one", "narrow passage, `--kill` x4", f"max {max(x['detect_ms'] for x in xs):.1f} ms",
    ", ".join("-" if x["reformation_ticks"] is None else str(x["reformation_ticks"]) for x in xs) + " ticks (- : next kill came first)",
    f"goal reached: {m['reached_goal']}, collisions {m['collisions']['robot_robot']}+{m['collisions']['robot_obstacle']}, {digest_ok(m, reference(np_, f))}")

f = ["--kill", "1@800", "--restart", "1@3000"]
m = spawn(so5, f)
rj = m["runtime"]["rejoins"][0]
row("killed robot restarted", "`--kill 1@800 --restart 1@3000`", f"rejoin {rj['join_s'] * 1e3:.0f} ms after start",
    f"{m['membership'][-1]['reformation_ticks']} ticks back to a pentagon", f"members {m['formation']['final_members']}, {digest_ok(m, reference(so5, f))}")

# External kill -9 through scripts/fault.sh on a launch.sh run.
d = out_dir()
lp = long_scenario("narrow_passage.toml")
env = dict(os.environ, RUN_ID=f"fx{os.getpid() % 10000}")
L = background([os.path.join(ROOT, "scripts", "launch.sh"), lp, d], env["RUN_ID"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
time.sleep(2.0)
run([os.path.join(ROOT, "scripts", "fault.sh"), d, "2"], check=True, stdout=subprocess.DEVNULL)
time.sleep(1.0)
pids = json.load(open(os.path.join(d, "pids.json")))
os.kill(pids["coordinator"], signal.SIGINT)
L.wait(timeout=60)
x = metrics(d)["runtime"]["failures"][0]
row("robot killed from outside", "`scripts/fault.sh OUT 2` (kill -9) on a `launch.sh` run", f"{x['detect_ms']:.1f} ms", "-", f"cause: {x['cause']}")

for fixture, what in [("nan_report", "a NaN position"), ("wrong_tick_report", "a wrong tick number"),
                      ("impostor_report", "another robot's id"), ("teleport_report", "a 1 m jump"),
                      ("crash_at_tick", "crash (exit, no cleanup)")]:
    m, code = with_fixture(fixture)
    x = m["runtime"]["failures"][0]
    row(f"robot reports {what}" if "crash" not in fixture else "robot crashes", f"fixture `{fixture}` as robot 3, tick 50",
        f"{x['detect_ms']:.2f} ms", f"{x['reformation_ticks']} ticks", f"{x['cause']}; robot exit {code}")

m, code = with_fixture("hang_at_tick", ("--deadline-ms", "300"))
x = m["runtime"]["failures"][0]
row("robot hangs", "fixture `hang_at_tick`, `--deadline-ms 300`", f"{x['detect_ms']:.0f} ms", f"{x['reformation_ticks']} ticks",
    f"{x['cause']}; woke after 1.5 s, exit {code} (removed)")

# Coordinator SIGKILLed: every robot must stop by itself.
d = out_dir()
env = dict(os.environ, RUN_ID=f"fc{os.getpid() % 10000}")
L = background([os.path.join(ROOT, "scripts", "launch.sh"), lp, d], env["RUN_ID"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
time.sleep(2.0)
pids = json.load(open(os.path.join(d, "pids.json")))
t0 = time.time()
os.kill(pids["coordinator"], signal.SIGKILL)
robots = [int(p) for p in pids["robots"].values()]
while any(os.path.exists(f"/proc/{p}") and open(f"/proc/{p}/stat").read().split(")")[1].split()[0] != "Z" for p in robots):
    time.sleep(0.01)
stopped = time.time() - t0
L.wait(timeout=60)
left = run([os.path.join(B, "coordinator"), "clean", "--run-id", env["RUN_ID"], "--list"],
           capture_output=True, text=True).stdout.split()
row("coordinator killed (SIGKILL)", "`kill -9` of a `launch.sh` coordinator", f"all 5 robots stopped after {stopped * 1e3:.0f} ms",
    "-", f"robots exit 6; {len(left)} files left in /dev/shm")

# Over Zenoh, the coordinator and the robots in separate network namespaces
# (scripts/zenoh_netns.sh over launch_hosts.sh, root only): robot 2 alone on its host.
def netns(fault):
    r = run([os.path.join(ROOT, "scripts", "zenoh_netns.sh"), "--no-build", "--fault", fault,
                        "--out", out_dir()], capture_output=True, text=True, timeout=300, env=dict(os.environ, BIN_DIR=B))
    if r.returncode == 77:
        return None
    if r.returncode != 0:
        sys.exit(f"zenoh_netns.sh --fault {fault} failed: {r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])

for fault, how in [("kill9", "`kill -9` of robot 2"), ("linkdown", "robot 2's link taken down (`ip link set down`)"),
                   ("sigstop", "robot 2 stopped (SIGSTOP)")]:
    z = netns(fault)
    if z is None:
        print("network namespaces not available: the zenoh rows are left out", file=sys.stderr)
        break
    x = z["failure"]
    row(f"zenoh: remote robot, {fault}", f"{how}, `zenoh_netns.sh`", f"{x['detect_ms']:.0f} ms", f"{x['reformation_ticks']} ticks",
        x["cause"])
else:
    z = netns("coordinator")
    stops = z["robot_stops"].values()
    row("zenoh: coordinator killed (SIGKILL)", "`kill -9` of the coordinator, `zenoh_netns.sh`",
        f"all 5 robots stopped after {max(s['stopped_ms'] for s in stops)} ms", "-",
        f"robots exit {sorted({s['exit'] for s in stops})}")

print_table()
