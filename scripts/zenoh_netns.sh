#!/usr/bin/env bash
# A fault on a robot of its own host, over Zenoh: scripts/launch_hosts.sh
# with 3 hosts (network namespaces: robots 0 and 3 on host0, 1 and 4 on
# host1, robot 2 alone on host2), then, 2 s into the run, a fault on robot 2
# or on the coordinator. Needs root (ip netns).
#
#   scripts/zenoh_netns.sh [--fault none|kill9|linkdown|sigstop|coordinator]
#                          [--scenario FILE] [--out DIR] [--no-build]
#
# linkdown takes host2's end of its veth link down. The binaries come from
# $BIN_DIR if set, else target/release. DIR (default: a fresh temporary
# directory, removed at the end) gets launch_hosts.sh's layout: the run in
# DIR/run, the logs and pids.json in DIR.
# Prints one JSON line: the fault, the run's and the reference's digests
# (fault none), robot 2's failure (detect_ms, cause) or, for a killed
# coordinator, how long each robot took to stop and its exit code.
# Exit: 0 when the run did what the fault predicts, 1 when not, 2 for bad
# arguments, 77 when network namespaces are not available here.
set -euo pipefail
cd "$(dirname "$0")/.."

fault=none scenario="" out="" build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --fault) fault="$2"; shift 2 ;;
    --scenario) scenario="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --no-build) build=0; shift ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    *) echo "zenoh_netns.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
case "$fault" in none|kill9|linkdown|sigstop|coordinator) ;;
  *) echo "zenoh_netns.sh: --fault $fault: choose none, kill9, linkdown, sigstop or coordinator" >&2; exit 2 ;;
esac
if [ -z "$scenario" ]; then
  if [ "$fault" = none ]; then scenario=scenarios/narrow_passage.toml
  else scenario=scenarios/self_organize_5_hold.toml; fi
fi
probe="fzp$$"
if ! ip netns add "$probe" 2>/dev/null; then
  echo "zenoh_netns.sh: network namespaces are not available here (needs root and ip netns)" >&2
  exit 77
fi
ip netns del "$probe"
[ "$build" = 1 ] && cargo build --release --bins --quiet
B="${BIN_DIR:-${CARGO_TARGET_DIR:-target}/release}"
export BIN_DIR="$B"
scratch=""
if [ -z "$out" ]; then scratch="$(mktemp -d /tmp/fpf-zenoh-netns.XXXXXX)"; out="$scratch"; fi
mkdir -p "$out"
launcher=""
finish() {
  [ -n "$launcher" ] && kill -TERM "$launcher" 2>/dev/null && wait "$launcher" 2>/dev/null
  [ -n "$scratch" ] && rm -rf "$scratch"
  return 0
}
trap finish EXIT

now_ms() { echo $(( $(date +%s%N) / 1000000 )); }
ref="$(mktemp -d /tmp/fpf-zenoh-ref.XXXXXX)"
"$B/coordinator" simulate "$scenario" --out "$ref" --force --no-trace --quiet >/dev/null
reference=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["trace_digest"])' "$ref/metrics.json")
rm -rf "$ref"

RUN_ID="fz$$" scripts/launch_hosts.sh "$scenario" "$out" --hosts 3 -- \
  --no-plots --quiet --deadline-ms 5000 >/dev/null 2>"$out/launch.log" &
launcher=$!
for _ in $(seq 600); do [ -s "$out/pids.json" ] && [ -s "$out/run/scenario.json" ] && break; sleep 0.05; done
[ -s "$out/pids.json" ] || { echo "zenoh_netns.sh: the run did not start; see $out/launch.log" >&2; exit 1; }
field() { python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); print(eval(sys.argv[2], {"d": d}))' "$out/pids.json" "$1"; }
victim=$(field 'd["robots"]["2"]')
coord=$(field 'd["coordinator"]')
host=$(field 'd["robot_host"]["2"]')
ns=$(field "d['hosts']['$host']['netns']")
link=$(field "d['hosts']['$host']['link']")
robots=$(field '" ".join(str(d["robots"][k]) for k in sorted(d["robots"], key=int))')
sleep 2
t0=$(now_ms)
case "$fault" in
  kill9) kill -9 "$victim" ;;
  linkdown) ip -n "$ns" link set "$link" down ;;
  sigstop) kill -STOP "$victim" ;;
  coordinator) kill -9 "$coord" ;;
esac

stops="{}"
if [ "$fault" = coordinator ]; then
  # The robots are the launcher's children: watch them go from here.
  declare -A stopped
  left=5
  while [ "$left" -gt 0 ] && [ $(( $(now_ms) - t0 )) -lt 20000 ]; do
    i=0 left=0
    for p in $robots; do
      if [ -z "${stopped[$i]:-}" ]; then
        if kill -0 "$p" 2>/dev/null; then left=$((left + 1)); else stopped[$i]=$(( $(now_ms) - t0 )); fi
      fi
      i=$((i + 1))
    done
    sleep 0.005
  done
else
  while kill -0 "$coord" 2>/dev/null; do sleep 0.02; done
  [ "$fault" = sigstop ] && kill -CONT "$victim" 2>/dev/null || true
fi
code=0; wait "$launcher" || code=$?
launcher=""
if [ "$fault" = coordinator ]; then
  stops="{"
  for i in 0 1 2 3 4; do
    e=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))[sys.argv[2]]["exit"])' "$out/robot_exits.json" "$i")
    stops+="\"$i\": {\"stopped_ms\": ${stopped[$i]:-null}, \"exit\": $e},"
  done
  stops="${stops%,}}"
elif [ "$code" != 0 ]; then
  echo "zenoh_netns.sh: the coordinator exited $code; see $out/coordinator.log" >&2; exit 1
fi

python3 - "$out" "$fault" "$reference" "$stops" <<'PY'
import json, sys
out, fault, reference, stops = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
row = {"fault": fault, "reference_digest": reference}
try:
    m = json.load(open(f"{out}/run/metrics.json"))
except (OSError, ValueError):
    m = {}
row["digest"] = m.get("trace_digest")
row["complete"] = m.get("complete")
failures = m.get("runtime", {}).get("failures", [])
row["failure"] = failures[0] if failures else None
row["robot_stops"] = stops or None
print(json.dumps(row))
if fault == "none":
    ok = row["digest"] == reference
elif fault == "coordinator":
    ok = all(s["exit"] == 6 for s in stops.values())
else:
    f = row["failure"] or {}
    ok = f.get("robot") == 2
sys.exit(0 if ok else 1)
PY
