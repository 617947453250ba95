#!/usr/bin/env bash
# Regenerates results/*.json (see RESULTS.md). Usage: results/run.sh [DATA_DIR] [BIN]
set -euo pipefail
data=${1:-../shared/data}
bin=${2:-target/release/handover}
out=$(dirname "$0")
for f in ipromps-20171128-robot ipromps-20171128-human ipromps-20180329-human ipromps-20180329-robot buetepage-right-hand; do
  for s in paper nearest dtw kinematic; do
    "$bin" evaluate --train "$data/$f.json" --folds 5 --seed 7 --similarity "$s" --json > "$out/$f.$s.json"
  done
done
# The ipromps recordings log a ~30 Hz Kinect at 50-100 rows/s: drop repeated rows, resample.
for f in ipromps-20171128-robot ipromps-20171128-human ipromps-20180329-human ipromps-20180329-robot; do
  "$bin" evaluate --train "$data/$f.json" --folds 5 --seed 7 --dedup --resample 30 --json > "$out/$f.kinematic-resampled.json"
done
"$bin" synth --out /tmp/handover-synth-paper-scale.json --seed 1 --trajectories 15
for s in paper kinematic; do
  "$bin" evaluate --train /tmp/handover-synth-paper-scale.json --folds 5 --seed 7 --similarity "$s" --json > "$out/synthetic.$s.json"
done
