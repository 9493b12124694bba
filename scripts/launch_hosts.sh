#!/usr/bin/env bash
# Starts a run whose robots live on K "hosts" of their own, the way robots
# that each carry a computer run: the coordinator in one network namespace,
# the robots spread round-robin over K others (robot i on host i mod K),
# each host joined to the coordinator's by a veth link of its own, talking
# Zenoh over TCP. Every namespace's processes also get a private /dev/shm,
# so no shared memory can be reached from one "host" to another.
#
#   scripts/launch_hosts.sh SCENARIO [OUT_DIR] [--hosts K] [--loopback]
#                           [-- COORDINATOR_ARGS...]
#
# K defaults to 3. Where network namespaces are not available (not root, no
# `ip netns`), or with --loopback, it says so and falls back to loopback TCP
# on this host; the Zenoh transport opens no shared memory, so the robots'
# "hosts" are then separate only as processes.
#
# Writes OUT_DIR/pids.json while the run goes:
#   {"run_id", "transport": "zenoh", "isolation": "netns" | "loopback",
#    "coordinator": PID, "robots": {"ID": PID, ...},
#    "robot_host": {"ID": "hostH", ...},
#    "hosts": {"coordinator": {...}, "hostH": {"netns", "address", "link",
#              "robots": [ID, ...]}, ...}}
# (`coordinator` and `robots` as scripts/launch.sh writes them, so
# scripts/fault.sh works on it; `link` is the host's end of its veth, which
# `ip -n NETNS link set LINK down` cuts). At the end it writes
# OUT_DIR/robot_exits.json: each robot's exit code. The run's outputs go
# to OUT_DIR/run (metrics.json, trace.csv, the figures), the processes' logs
# to OUT_DIR/coordinator.log and OUT_DIR/robot-ID.log. Rerunnable into the
# same OUT_DIR: it replaces its own files there.
#
# Traffic goes only to addresses inside these namespaces (10.77.H.0/24) or
# to loopback. The namespaces are removed at the end, also on Ctrl-C.
# Environment: RUN_ID (default: hosts-<pid>), BIN_DIR (default:
# target/release; the robots run target/robot/robot-agent when that profile
# is built and not older), PORT (default 7447 in a namespace; a free port on
# loopback).
# Exit: the coordinator's exit code; 2 for bad arguments.
set -euo pipefail

usage() { echo "usage: $0 SCENARIO [OUT_DIR] [--hosts K] [--loopback] [-- COORDINATOR_ARGS...]" >&2; exit 2; }
scenario="" out="" hosts=3 loopback=0 extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --hosts) [ $# -ge 2 ] || usage; hosts="$2"; shift 2 ;;
    --loopback) loopback=1; shift ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) awk 'NR > 1 && /^#/ { print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    -*) echo "launch_hosts.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    *) if [ -z "$scenario" ]; then scenario="$1"; elif [ -z "$out" ]; then out="$1"; else usage; fi; shift ;;
  esac
done
[ -n "$scenario" ] || usage
[[ "$hosts" =~ ^[0-9]+$ ]] && [ "$hosts" -ge 1 ] && [ "$hosts" -le 200 ] ||
  { echo "launch_hosts.sh: --hosts $hosts: give a whole number from 1 to 200" >&2; exit 2; }
root=$(cd "$(dirname "$0")/.." && pwd)
# shellcheck source=lib/launch.sh
. "$root/scripts/lib/launch.sh"
out=${out:-out/$(basename "${scenario%.toml}")-hosts}
run_id=${RUN_ID:-hosts-$$}
launch_bins "$root"
[ -f "$scenario" ] || { echo "error: scenario $scenario not found" >&2; exit 2; }
count=$(robot_count "$scenario")
mkdir -p "$out" || { echo "error: cannot create $out" >&2; exit 3; }
rm -f "$out/pids.json" "$out/robot_exits.json" "$out/coordinator.log" "$out"/robot-*.log

tag="fh$$"
cns="${tag}c"
isolation=netns
if [ "$loopback" = 1 ]; then
  isolation=loopback
  echo "launch_hosts.sh: --loopback: every host on loopback TCP" >&2
elif ! ip netns add "$cns" 2>/dev/null; then
  isolation=loopback
  echo "launch_hosts.sh: network namespaces are not available here (needs root and ip netns); falling back to loopback TCP" >&2
fi

pids=() namespaces=()
[ "$isolation" = netns ] && namespaces+=("$cns")
cleanup() {
  for p in "${pids[@]:-}"; do
    [ -n "$p" ] || continue
    kill -CONT "$p" 2>/dev/null || true
    kill -9 "$p" 2>/dev/null || true
  done
  wait 2>/dev/null || true
  for n in "${namespaces[@]:-}"; do [ -n "$n" ] && ip netns del "$n" 2>/dev/null || true; done
}
trap cleanup EXIT

# host_ns H, host_addr H, coord_addr H: where host H lives and how it reaches the coordinator.
host_ns() { echo "${tag}h$1"; }
if [ "$isolation" = netns ]; then
  port=${PORT:-7447}
  listen="tcp/0.0.0.0:$port"
  ip -n "$cns" link set lo up
  for ((h = 0; h < hosts; h++)); do
    ns=$(host_ns "$h")
    ip netns add "$ns"; namespaces+=("$ns")
    ip link add "v$ns" type veth peer name "p$ns"
    ip link set "v$ns" netns "$cns"; ip link set "p$ns" netns "$ns"
    ip -n "$cns" addr add "10.77.$((h + 1)).1/24" dev "v$ns"; ip -n "$cns" link set "v$ns" up
    ip -n "$ns" addr add "10.77.$((h + 1)).2/24" dev "p$ns"; ip -n "$ns" link set "p$ns" up
    ip -n "$ns" link set lo up
  done
else
  port=${PORT:-$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
  listen="tcp/127.0.0.1:$port"
fi

# on NS CMD...: runs CMD in namespace NS with a /dev/shm of its own (or
# here, on loopback). The command keeps the pid the shell sees.
on() {
  local ns="$1"; shift
  if [ "$isolation" = netns ]; then
    exec ip netns exec "$ns" unshare --mount --propagation private \
      sh -c 'mount -t tmpfs -o mode=1777,size=256m fpf-host /dev/shm && exec "$0" "$@"' "$@"
  else
    exec "$@"
  fi
}

ready="$out/.ready"
rm -f "$ready"
(on "$cns" "$bin/coordinator" run "$scenario" --out "$out/run" --force --run-id "$run_id" \
  --transport zenoh --listen "$listen" --ready-file "$ready" ${extra[@]+"${extra[@]}"}) \
  >"$out/coordinator.log" 2>&1 &
coord=$!; pids+=("$coord")
await_ready "$ready" "$coord" "$out/coordinator.log"

robot=()
for ((i = 0; i < count; i++)); do
  h=$((i % hosts))
  if [ "$isolation" = netns ]; then at="tcp/10.77.$((h + 1)).1:$port"; else at="$listen"; fi
  (export GLIBC_TUNABLES=$robot_glibc_tunables; on "$(host_ns "$h")" "$robot_bin" --run-id "$run_id" --id "$i" --scenario "$scenario" \
    --transport zenoh --connect "$at") </dev/null >"$out/robot-$i.log" 2>&1 &
  robot[$i]=$!; pids+=("$!")
done

python3 - "$out/pids.json" "$run_id" "$isolation" "$coord" "$hosts" "$tag" "$count" "${robot[@]}" <<'PY'
import json, os, sys
path, run_id, isolation, coord, hosts, tag, count = sys.argv[1:8]
pids = sys.argv[8:]
hosts, count = int(hosts), int(count)
netns = isolation == "netns"
doc = {"run_id": run_id, "transport": "zenoh", "isolation": isolation,
       "coordinator": int(coord), "robots": {str(i): int(p) for i, p in enumerate(pids)},
       "robot_host": {str(i): f"host{i % hosts}" for i in range(count)},
       "hosts": {"coordinator": {"netns": f"{tag}c" if netns else None,
                                 "address": "10.77.H.1 on host H's link" if netns else "127.0.0.1"}}}
for h in range(hosts):
    doc["hosts"][f"host{h}"] = {"netns": f"{tag}h{h}" if netns else None,
                                "address": f"10.77.{h + 1}.2" if netns else "127.0.0.1",
                                "link": f"p{tag}h{h}" if netns else None,
                                "robots": [i for i in range(count) if i % hosts == h]}
with open(path + ".tmp", "w") as f:
    json.dump(doc, f, indent=1)
    f.write("\n")
os.replace(path + ".tmp", path)
PY

wait_coordinator "$coord"
# A robot cut off from the coordinator brakes and stops on its own once
# the Zenoh lease runs out.
exits="{"
codes=""
for ((i = 0; i < count; i++)); do
  reap "${robot[$i]}"; rc=$?
  exits+="\"$i\": {\"exit\": $rc},"
  codes+=" $rc"
done
exits="${exits%,}}"
printf '%s\n' "$exits" > "$out/robot_exits.json"
# The coordinator's own summary is in its log; say where everything went.
echo "launch_hosts.sh: run $run_id, $count robots on $hosts hosts ($isolation): coordinator exit $code, robots' exits${codes}; outputs in $out/run, logs in $out/coordinator.log and $out/robot-ID.log" >&2
exit "$code"
