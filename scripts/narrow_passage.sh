#!/usr/bin/env bash
# The main job: builds the binaries, then runs the paper's narrow-passage
# scenario multi-process (a coordinator and 5 robot-agent processes started
# by scripts/launch.sh), and checks its trajectory against the
# single-process reference simulator.
#
#   scripts/narrow_passage.sh [OUT_DIR]     (default: out/narrow_passage)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-out/narrow_passage}
cd "$root"
cargo build --release --bins --quiet
# The reference of an earlier run goes first: launch.sh's --force leaves
# anything but a run's own files alone, and refuses a directory holding them.
rm -rf "$out/reference"
scripts/launch.sh scenarios/narrow_passage.toml "$out"
target/release/coordinator simulate scenarios/narrow_passage.toml --out "$out/reference" --no-trace >/dev/null
multi=$(grep -o '"trace_digest": "[0-9a-f]*"' "$out/metrics.json")
ref=$(grep -o '"trace_digest": "[0-9a-f]*"' "$out/reference/metrics.json")
if [ "$multi" = "$ref" ]; then
  echo "multi-process trajectory is bit-identical to the reference simulator's (${multi#*: })"
else
  echo "error: multi-process digest ${multi#*: } differs from the reference ${ref#*: }" >&2
  exit 1
fi
echo "outputs: $out/metrics.json, $out/trace.csv, $out/ticks.csv, $out/pids.json, $out/scenario.json"
