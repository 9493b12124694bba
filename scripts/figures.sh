#!/usr/bin/env bash
# Regenerates the README figures in docs/figures/ from real runs:
#   narrow passage (paper Fig. 5, 6), self-organisation of 5 and 10 robots
#   (Fig. 2), the design map (Fig. F02) and the corridor passed as a column.
# (PNG, plus the small passage SVG; heat-map SVGs and the GIF stay in the run dirs.)
# Usage: scripts/figures.sh [WORK_DIR [FIGURES_DIR]]
#   runs go to WORK_DIR (default out/figures), the figures to FIGURES_DIR
#   (default docs/figures; the tests give a temporary one)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-out/figures}
DOCS=${2:-docs/figures}
# The workspace's build, as scripts/test.sh makes it (building only some
# packages unifies their features differently and rebuilds).
cargo build --release --bins --quiet
B=target/release
mkdir -p "$WORK" "$DOCS"

run() { # scenario name
    rm -rf "$WORK/$2"
    "$B/coordinator" simulate "scenarios/$1.toml" --out "$WORK/$2" --no-plots >/dev/null
    "$B/render-run" "$WORK/$2" --png >/dev/null
}

run narrow_passage np
run self_organize_5 so5
run self_organize_10 so10
run shapes/corridor corridor

cp "$WORK/np/plots/passage.png"      "$DOCS/narrow_passage.png"
cp "$WORK/np/plots/passage.svg"      "$DOCS/narrow_passage.svg"
cp "$WORK/np/plots/trajectories.png" "$DOCS/narrow_passage_trajectories.png"
cp "$WORK/np/plots/forces.png"       "$DOCS/narrow_passage_forces.png"
cp "$WORK/so5/plots/fpf.png"         "$DOCS/self_organize_5.png"
cp "$WORK/so10/plots/fpf.png"        "$DOCS/self_organize_10.png"
cp "$WORK/corridor/plots/passage.png" "$DOCS/corridor.png"
"$B/render-run" --design-map "$DOCS/design_map.png" --kv 0.6:2.5:80 --varsigma 0.6:2.5:80 >/dev/null
echo "figures written to $DOCS/:"
ls -1 "$DOCS"
