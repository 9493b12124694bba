# shellcheck shell=bash
# What scripts/launch.sh and scripts/launch_hosts.sh share: the binaries,
# the robot count, waiting for the coordinator to come up, forwarding
# signals to it while waiting for its exit code, and reaping the robots.
# Sourced, not run.

# launch_bins ROOT: sets `bin` (the coordinator's directory, BIN_DIR or
# target/release) and `robot_bin` (the robot-agent to start: BIN_DIR's,
# else target/robot's when the robot profile is built and not older than
# the release build, else target/release's), and `robot_glibc_tunables`
# (robot_tunables). Exits 2 if one is missing.
launch_bins() {
  local root=$1
  bin=${BIN_DIR:-$root/target/release}
  robot_bin=$bin/robot-agent
  local fast=$root/target/robot/robot-agent
  if [ -z "${BIN_DIR:-}" ] && [ -x "$fast" ] && ! [ "$fast" -ot "$robot_bin" ]; then
    robot_bin=$fast
  fi
  local b
  for b in "$bin/coordinator" "$robot_bin"; do
    [ -x "$b" ] || { echo "error: $b not found: run 'cargo build --release' first (or set BIN_DIR)" >&2; exit 2; }
  done
  robot_tunables
}

# robot_tunables: sets `robot_glibc_tunables`, the GLIBC_TUNABLES value
# robots start with, as the coordinator's --spawn gives them
# (ipc_types::tunables, which says why): GLIBC_TUNABLES unchanged with
# `:glibc.pthread.rseq=0` appended unless it already sets rseq (a test in
# tests/tests/scripts.rs holds this to the Rust rule).
robot_tunables() {
  robot_glibc_tunables=${GLIBC_TUNABLES:-}
  case ":$robot_glibc_tunables" in
    *:glibc.pthread.rseq=*) ;;
    *) robot_glibc_tunables=${robot_glibc_tunables:+$robot_glibc_tunables:}glibc.pthread.rseq=0 ;;
  esac
}

# robot_count SCENARIO: validates the scenario (its errors and exit code
# are the coordinator's) and prints its robot count, read by the
# coordinator from any TOML form of `robots.count`.
robot_count() {
  local summary
  summary=$("$bin/coordinator" validate "$1" --format json) || exit $?
  printf '%s' "$summary" | python3 -c 'import json, sys; print(json.load(sys.stdin)["robots"])'
}

# await_ready READY_FILE COORD_PID [LOG]: waits up to 30 s for the
# coordinator's ready file (its services are up); exits with the
# coordinator's code if it ended first, 5 if it never came up.
await_ready() {
  local ready=$1 coord=$2 log=${3:-}
  for _ in $(seq 1 600); do
    [ -f "$ready" ] && { rm -f "$ready"; return 0; }
    kill -0 "$coord" 2>/dev/null || { wait "$coord"; exit $?; }
    sleep 0.05
  done
  echo "error: coordinator did not come up within 30 s${log:+; see $log}" >&2
  kill -TERM "$coord" 2>/dev/null
  wait "$coord"
  exit 5
}

# wait_coordinator COORD_PID: forwards Ctrl-C (as SIGINT) and SIGTERM to
# the coordinator, which ends the run cleanly, and sets `code` to its exit
# code (a trapped signal interrupts `wait`: it keeps waiting, since the
# coordinator writes its outputs before it exits).
wait_coordinator() {
  local coord=$1
  # shellcheck disable=SC2064
  trap "kill -INT $coord 2>/dev/null || true" INT
  # shellcheck disable=SC2064
  trap "kill -TERM $coord 2>/dev/null || true" TERM
  set +e
  wait "$coord"
  code=$?
  while kill -0 "$coord" 2>/dev/null; do
    wait "$coord"
    code=$?
  done
}

# reap PID: the coordinator's end of run stops every robot; gives a
# straggler 5 s, then kills it. Returns the robot's exit code.
reap() {
  local pid=$1
  for _ in $(seq 1 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.05; done
  kill -0 "$pid" 2>/dev/null && kill -KILL "$pid" 2>/dev/null
  wait "$pid" 2>/dev/null
}
