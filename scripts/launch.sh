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
# target/release; the robots run target/robot/robot-agent when that profile
# is built and not older), COORDINATOR_ARGS (extra arguments for
# `coordinator run`).
set -euo pipefail

usage() { echo "usage: $0 SCENARIO [OUT_DIR]" >&2; exit 2; }
[ $# -ge 1 ] && [ $# -le 2 ] || usage
scenario=$1
out=${2:-out/$(basename "${scenario%.toml}")-launch}
root=$(cd "$(dirname "$0")/.." && pwd)
# shellcheck source=lib/launch.sh
. "$root/scripts/lib/launch.sh"
run_id=${RUN_ID:-launch-$$}

launch_bins "$root"
[ -f "$scenario" ] || { echo "error: scenario $scenario not found" >&2; exit 2; }
# Validate first so a bad scenario fails before any process starts.
count=$(robot_count "$scenario")
mkdir -p "$out" || { echo "error: cannot create $out" >&2; exit 3; }
ulimit -n "$(ulimit -Hn)" 2>/dev/null || true

# shellcheck disable=SC2086
ready="$out/.ready"
rm -f "$ready" "$out/pids.json" "$out/pids.json.tmp"
"$bin/coordinator" run "$scenario" --out "$out" --force --run-id "$run_id" --ready-file "$ready" ${COORDINATOR_ARGS:-} &
coord=$!
# Start the robots once the coordinator's services are up (after its
# cleanup of any stale run with this id).
await_ready "$ready" "$coord"
robots=()
for ((i = 0; i < count; i++)); do
  GLIBC_TUNABLES=$robot_glibc_tunables "$robot_bin" --run-id "$run_id" --id "$i" --scenario "$scenario" </dev/null >/dev/null &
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

wait_coordinator "$coord"
for pid in "${robots[@]}"; do reap "$pid"; done
exit "$code"
