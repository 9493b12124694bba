#!/usr/bin/env bash
# Starts a multi-process run the way a lab starts onboard processes: the
# coordinator and one robot-agent per robot, each a separate background
# process. Records the PIDs in OUT_DIR/pids.json, waits for all of them and
# returns the coordinator's exit code. Rerunnable: it removes its own
# pids.json and passes --force, so the coordinator replaces an earlier run's
# files in OUT_DIR (and still refuses a directory holding anything else).
#
#   scripts/launch.sh SCENARIO [OUT_DIR]
#
# Environment: RUN_ID (default: launch-<pid>), BIN_DIR (default:
# target/release), COORDINATOR_ARGS (extra arguments for `coordinator run`).
set -euo pipefail

usage() { echo "usage: $0 SCENARIO [OUT_DIR]" >&2; exit 2; }
[ $# -ge 1 ] && [ $# -le 2 ] || usage
scenario=$1
out=${2:-out/$(basename "${scenario%.toml}")-launch}
root=$(cd "$(dirname "$0")/.." && pwd)
bin=${BIN_DIR:-$root/target/release}
run_id=${RUN_ID:-launch-$$}

for b in coordinator robot-agent; do
  [ -x "$bin/$b" ] || { echo "error: $bin/$b not found: run 'cargo build --release' first (or set BIN_DIR)" >&2; exit 2; }
done
[ -f "$scenario" ] || { echo "error: scenario $scenario not found" >&2; exit 2; }
# Validate first so a bad scenario fails before any process starts; the
# robot count comes from the coordinator's reading of the file (any TOML
# form of `robots.count`).
summary=$("$bin/coordinator" validate "$scenario" --format json) || exit $?
count=$(printf '%s' "$summary" | python3 -c 'import json, sys; print(json.load(sys.stdin)["robots"])')
mkdir -p "$out" || { echo "error: cannot create $out" >&2; exit 3; }
ulimit -n "$(ulimit -Hn)" 2>/dev/null || true

# shellcheck disable=SC2086
ready="$out/.ready"
rm -f "$ready" "$out/pids.json" "$out/pids.json.tmp"
"$bin/coordinator" run "$scenario" --out "$out" --force --run-id "$run_id" --ready-file "$ready" ${COORDINATOR_ARGS:-} &
coord=$!
# Start the robots once the coordinator's services are up (after its
# cleanup of any stale run with this id).
for _ in $(seq 1 600); do
  [ -f "$ready" ] && break
  kill -0 "$coord" 2>/dev/null || { wait "$coord"; exit $?; }
  sleep 0.05
done
[ -f "$ready" ] || { echo "error: coordinator did not come up within 30 s" >&2; kill -TERM "$coord"; wait "$coord"; exit 5; }
rm -f "$ready"
robots=()
for ((i = 0; i < count; i++)); do
  "$bin/robot-agent" --run-id "$run_id" --id "$i" --scenario "$scenario" </dev/null >/dev/null &
  robots+=("$!")
done

{
  printf '{"run_id": "%s", "coordinator": %d, "robots": {' "$run_id" "$coord"
  for ((i = 0; i < count; i++)); do
    [ "$i" -gt 0 ] && printf ', '
    printf '"%d": %d' "$i" "${robots[$i]}"
  done
  printf '}}\n'
} > "$out/pids.json.tmp" && mv "$out/pids.json.tmp" "$out/pids.json"

# Forward Ctrl-C (as SIGINT) and SIGTERM to the coordinator, which ends the run cleanly.
trap 'kill -INT "$coord" 2>/dev/null || true' INT
trap 'kill -TERM "$coord" 2>/dev/null || true' TERM

set +e
wait "$coord"
code=$?
# A trapped signal interrupts `wait`: keep waiting for the coordinator's
# own exit code (it writes its outputs before it exits).
while kill -0 "$coord" 2>/dev/null; do
  wait "$coord"
  code=$?
done
# The coordinator's end of run stops every robot; give stragglers a moment.
for pid in "${robots[@]}"; do
  for _ in $(seq 1 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.05; done
  kill -0 "$pid" 2>/dev/null && kill -KILL "$pid" 2>/dev/null
  wait "$pid" 2>/dev/null
done
exit "$code"
