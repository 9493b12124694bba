#!/usr/bin/env python3
"""Corridor maps the tests do not name: straight and bent corridors of
random width and length, for 5 to 50 robots, each run in the reference
simulator (`coordinator simulate`) with the shape adaptation on and off.

Every map is a room the robots start in, whose only way out is the
corridor, cut through a solid block; the goal lies beyond it. A run passes
when the virtual agent reaches the goal, the formation settles there, and
trace.csv holds no collision (recomputed here from the positions, not read
from metrics.json).

    scripts/corridor_maps.py [--maps N] [--seed S] [--robots 5,20,50]
                             [--out DIR] [--coordinator PATH] [--keep]

Prints one line per run and a summary per robot count; exits 1 if any run
with adaptation on fails (with it off, failures are the expected contrast).
"""

import argparse
import csv
import json
import math
import os
import random
import subprocess
import sys
import tempfile

GAINS = """dt = 0.01
max_ticks = {ticks}

[robots]
count = {n}
radius = 0.05
random = {{ seed = {seed}, min = [{x0}, {y0}], max = [{x1}, {y1}] }}

[fpf]
kv = 2.0
s1 = 1.0
s2 = 2.4
gain = 3.0

[repulsion.robot]
k = 0.3
s = 2.5

[repulsion.obstacle]
k = 1.0
s = 8.0

[dynamics]
damping = 3.0
max_speed = 0.25

[virtual_agent]
start = [{sx}, 0.0]
goal = [{gx}, {gy}]
lambda = 0.5
damping = 2.0
max_speed = 0.2
obstacle_repulsion = {{ k = 0.5, s = 4.0 }}
pacing = {{ free_lag = 0.1, stop_lag = 0.4, min_factor = 0.05 }}
"""


def polygon(vs):
    pts = ", ".join(f"[{x:.4f}, {y:.4f}]" for x, y in vs)
    return f'\n[[obstacles]]\ntype = "polygon"\nvertices = [{pts}]\n'


def segment(a, b):
    return (
        f'\n[[obstacles]]\ntype = "segment"\n'
        f"a = [{a[0]:.4f}, {a[1]:.4f}]\nb = [{b[0]:.4f}, {b[1]:.4f}]\n"
    )


def ring_radius(n):
    # The start box grows with the formation (see `room`).
    return max(0.82, 0.25 * n / (2 * math.pi))


def scenario(name, n, width, length, bend, seed, adapt):
    """A room [-room, 0] x [-h, h] opening into a corridor along +x of
    `length` m through a block; with `bend` the corridor turns up (+y)
    halfway and leaves the block at its top."""
    r = ring_radius(n)
    h = max(3.0, 2.5 * r)
    room = max(6.0, 4.0 * r)
    w = width / 2
    top = h + 1.0
    out = []
    if bend:
        run = length / 2
        up = length - run
        top = up
        x1 = run + w
        out.append(polygon([(0, -top), (x1 + 4, -top), (x1 + 4, top), (run + w, top),
                            (run + w, -w), (0, -w)]))
        out.append(polygon([(0, w), (run - w, w), (run - w, top), (0, top)]))
        goal = (run, top + 2.5 * r + 1.0)
    else:
        out.append(polygon([(0, w), (length, w), (length, top), (0, top)]))
        out.append(polygon([(0, -top), (length, -top), (length, -w), (0, -w)]))
        goal = (length + 2.5 * r + 1.0, 0.0)
    # The room: closed on its three other sides, meeting the block.
    out.append(segment((-room, -h), (0, -h)))
    out.append(segment((-room, h), (0, h)))
    out.append(segment((-room, -h), (-room, h)))
    if top < h:
        out.append(segment((0, top), (0, h)))
        out.append(segment((0, -h), (0, -top)))
    sx = -room / 2
    spread = min(r + 0.2, h - 0.5)
    text = f'name = "{name}"\n' + GAINS.format(
        ticks=120000, n=n, seed=seed, x0=sx - spread, y0=-spread, x1=sx + spread,
        y1=spread, sx=sx, gx=goal[0], gy=goal[1])
    text += "".join(out)
    if r > 0.82:
        # A larger ring for a larger swarm: the stress scenarios' spacing.
        text = text.replace("s1 = 1.0\ns2 = 2.4\n", f"varsigma = 2.4\nradius = {r:.4f}\n")
    text += f'\n[formation]\nadapt = "{adapt}"\n'
    return text


def collisions(trace, radius, obstacles_ok):
    """Robot-robot collisions recomputed from trace.csv: pairs closer than
    two radii at any tick."""
    by_tick = {}
    with open(trace) as f:
        for row in csv.DictReader(f):
            if int(row["id"]) < 0:
                continue
            by_tick.setdefault(row["tick"], []).append((float(row["x"]), float(row["y"])))
    hits = 0
    for pts in by_tick.values():
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                dx, dy = pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]
                if dx * dx + dy * dy < (2 * radius) ** 2:
                    hits += 1
    return hits


def run(coord, text, work, keep):
    path = os.path.join(work, "scenario.toml")
    with open(path, "w") as f:
        f.write(text)
    out = os.path.join(work, "out")
    p = subprocess.run(
        [coord, "simulate", path, "--out", out, "--force", "--no-plots", "--quiet",
         "--trace-every", "10"],
        capture_output=True, text=True)
    if p.returncode not in (0, 9) and not os.path.exists(os.path.join(out, "metrics.json")):
        return {"error": p.stderr.strip().splitlines()[-1:] or ["?"], "code": p.returncode}
    m = json.load(open(os.path.join(out, "metrics.json")))
    m["recomputed_collisions"] = collisions(os.path.join(out, "trace.csv"), 0.05, True)
    m["code"] = p.returncode
    return m


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maps", type=int, default=6, help="maps per robot count")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--robots", default="5,20,50")
    ap.add_argument("--coordinator", default="target/release/coordinator")
    ap.add_argument("--out", help="keep each run's scenario here")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    counts = [int(c) for c in a.robots.split(",")]
    failed_on = 0
    for n in counts:
        tally = {"width": [0, 0], "off": [0, 0]}
        for k in range(a.maps):
            width = round(rng.uniform(0.5, 1.0), 2)
            length = round(rng.uniform(2.0, 6.0), 1)
            bend = rng.random() < 0.5
            seed = rng.randrange(1, 1 << 30)
            for adapt in ("width", "off"):
                name = f"n{n}_w{width}_l{length}_{'bend' if bend else 'straight'}_{adapt}"
                text = scenario(name, n, width, length, bend, seed, adapt)
                with tempfile.TemporaryDirectory() as work:
                    m = run(a.coordinator, text, work, False)
                    if a.out:
                        os.makedirs(a.out, exist_ok=True)
                        with open(os.path.join(a.out, name + ".toml"), "w") as f:
                            f.write(text)
                if "error" in m:
                    ok, line = False, f"error {m['code']}: {m['error'][0]}"
                else:
                    cv = m["formation"].get("final_side_cv") or float("nan")
                    tg = m["time_to_goal_s"]
                    tg = float("nan") if tg is None else tg
                    ok = (m["stop_reason"] == "settled" and m["recomputed_collisions"] == 0)
                    line = (f"{m['stop_reason']:9} t_goal={tg:7.1f} s "
                            f"collisions={m['recomputed_collisions']} side_cv={cv:.4f}")
                tally[adapt][0 if ok else 1] += 1
                if adapt == "width" and not ok:
                    failed_on += 1
                print(f"{name:40} {'pass' if ok else 'FAIL'}  {line}", flush=True)
        for adapt, (p, f) in tally.items():
            print(f"N = {n}, adapt = {adapt}: {p} of {p + f} settled with no collision")
    sys.exit(1 if failed_on else 0)


if __name__ == "__main__":
    main()
