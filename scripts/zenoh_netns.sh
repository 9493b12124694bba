#!/usr/bin/env bash
# Robots on hosts of their own, emulated with network namespaces: the
# coordinator in one namespace, robots 0,1,3,4 in a second and robot 2 in a
# third, each joined to the coordinator's by a veth link, talking Zenoh
# over TCP. Optionally a fault on robot 2 (or the coordinator) once the run
# is going. Needs root (ip netns).
#
#   scripts/zenoh_netns.sh [--fault none|kill9|linkdown|sigstop|coordinator]
#                          [--scenario FILE] [--out DIR] [--no-build]
#
# The binaries come from $BIN_DIR if set, else target/release.
# The run's outputs go to DIR/run, the processes' logs to DIR.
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
    -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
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
[ "$build" = 1 ] && cargo build --release --bins --quiet
B="${BIN_DIR:-${CARGO_TARGET_DIR:-target}/release}"
tag="fz$$"
out="${out:-$(mktemp -d /tmp/fpf-zenoh-netns.XXXXXX)}"
mkdir -p "$out"

nc="${tag}c" nb="${tag}b" nx="${tag}x"
if ! ip netns add "$nc" 2>/dev/null; then
  echo "zenoh_netns.sh: network namespaces are not available here (needs root and ip netns)" >&2
  exit 77
fi
pids=()
cleanup() {
  for p in "${pids[@]:-}"; do
    [ -n "$p" ] || continue
    kill -CONT "$p" 2>/dev/null || true
    kill -9 "$p" 2>/dev/null || true
  done
  wait 2>/dev/null || true
  for n in "$nc" "$nb" "$nx"; do ip netns del "$n" 2>/dev/null || true; done
}
trap cleanup EXIT
ip netns add "$nb"; ip netns add "$nx"
link() { # link NS SUBNET: a veth from the coordinator's namespace to NS
  local ns="$1" net="$2"
  ip link add "v${ns}" type veth peer name "p${ns}"
  ip link set "v${ns}" netns "$nc"; ip link set "p${ns}" netns "$ns"
  ip -n "$nc" addr add "10.77.${net}.1/24" dev "v${ns}"; ip -n "$nc" link set "v${ns}" up
  ip -n "$ns" addr add "10.77.${net}.2/24" dev "p${ns}"; ip -n "$ns" link set "p${ns}" up
  ip -n "$ns" link set lo up
}
ip -n "$nc" link set lo up
link "$nb" 1
link "$nx" 2

now_ms() { echo $(( $(date +%s%N) / 1000000 )); }
ref="$(mktemp -d /tmp/fpf-zenoh-ref.XXXXXX)"
"$B/coordinator" simulate "$scenario" --out "$ref" --force --no-trace --quiet >/dev/null
reference=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["trace_digest"])' "$ref/metrics.json")
rm -rf "$ref"

ip netns exec "$nc" "$B/coordinator" run "$scenario" --out "$out/run" --force --no-plots --quiet \
  --transport zenoh --listen tcp/0.0.0.0:7447 --run-id "$tag" --deadline-ms 5000 \
  >"$out/coordinator.log" 2>&1 &
coord=$!; pids+=("$coord")
declare -A robot
for id in 0 1 2 3 4; do
  if [ "$id" = 2 ]; then ns="$nx" at=10.77.2.1; else ns="$nb" at=10.77.1.1; fi
  ip netns exec "$ns" "$B/robot-agent" --run-id "$tag" --id "$id" \
    --transport zenoh --connect "tcp/$at:7447" >"$out/robot-$id.log" 2>&1 &
  robot[$id]=$!; pids+=("$!")
done

for _ in $(seq 600); do [ -s "$out/run/scenario.json" ] && break; sleep 0.05; done
sleep 2
t0=$(now_ms)
case "$fault" in
  kill9) kill -9 "${robot[2]}" ;;
  linkdown) ip -n "$nx" link set "p$nx" down ;;
  sigstop) kill -STOP "${robot[2]}" ;;
  coordinator) kill -9 "$coord" ;;
esac

stops="{}"
if [ "$fault" = coordinator ]; then
  stops="{"
  for id in 0 1 2 3 4; do
    code=0; wait "${robot[$id]}" || code=$?
    stops+="\"$id\": {\"stopped_ms\": $(( $(now_ms) - t0 )), \"exit\": $code},"
  done
  stops="${stops%,}}"
  wait "$coord" || true
else
  code=0; wait "$coord" || code=$?
  [ "$fault" = sigstop ] && kill -CONT "${robot[2]}" 2>/dev/null || true
  [ "$code" = 0 ] || { echo "zenoh_netns.sh: the coordinator exited $code; see $out/coordinator.log" >&2; exit 1; }
fi

python3 - "$out" "$fault" "$reference" "$stops" <<'EOF'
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
EOF
