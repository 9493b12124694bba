#!/usr/bin/env python3
"""Runs every shipped scenario in the reference simulator and prints the
README's table: reached, time to goal, collisions, closest approaches,
route, replans, safety-filter activity and stalled robots.

    scripts/maps_table.py [--bin target/release/coordinator]
"""
import argparse
import json
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent


def row(bin_path: str, scenario: pathlib.Path, out: pathlib.Path) -> str:
    r = subprocess.run(
        [bin_path, "simulate", str(scenario), "--out", str(out), "--json", "--no-trace"],
        capture_output=True, text=True, timeout=600,
    )
    if r.returncode not in (0, 9):
        sys.exit(f"{scenario}: exit {r.returncode}: {r.stderr.strip()}")
    m = json.loads(r.stdout)
    c = m["collisions"]
    route = m.get("route") or {}
    stall = m.get("stall") or {}
    ttg = m["time_to_goal_s"]
    fmt = lambda v: "-" if v is None else f"{v:.3f}"
    stalled = ", ".join(str(s["robot"]) for s in stall.get("robots", [])) or "-"
    return (
        f"| `{scenario.relative_to(ROOT / 'scenarios')}` | {'yes' if m['reached_goal'] else 'no'} "
        f"| {'-' if ttg is None else f'{ttg:.2f} s'} | {c['robot_robot']} / {c['robot_obstacle']} "
        f"| {fmt(m['min_robot_distance'])} / {fmt(m['min_obstacle_clearance'])} "
        f"| {len(route.get('waypoints', []))} wp, {abs(route.get('length', 0)):.2f} m{' (squeezes)' if route.get('squeezes') else ''} "
        f"| {len(route.get('replans', []))} | {m['safety']['robot_steps']} | {m['stop_reason']} | {stalled} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/coordinator"))
    a = ap.parse_args()
    scenarios = (
        sorted((ROOT / "scenarios").glob("*.toml"))
        + sorted((ROOT / "scenarios/maps").glob("*.toml"))
        + sorted((ROOT / "scenarios/shapes").glob("*.toml"))
    )
    print("| scenario | reached | time to goal | collisions rr / ro | closest robot-robot / robot-obstacle (m) | route | replans | safety steps | stop | stalled robots |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="fpf-maps-") as tmp:
        for k, sc in enumerate(scenarios):
            print(row(a.bin, sc, pathlib.Path(tmp) / str(k)), flush=True)


if __name__ == "__main__":
    main()
