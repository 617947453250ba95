#!/usr/bin/env bash
# Regenerates results/held-out/*.json (see RESULTS.md). Usage: results/run.sh [DATA_DIR] [BIN]
# Default settings throughout (similarity kinematic, calibration on held-out halves with
# target_precision 0.95), each run with its DTW-1NN baseline on the same split (--baselines).
set -euo pipefail
data=${1:-../shared/data}
bin=${2:-target/release/handover}
out=$(dirname "$0")/held-out
mkdir -p "$out"
# Files with more than one condition and at least two trajectories in each.
files="ipromps-20171128-robot ipromps-20171128-human ipromps-20180329-human ipromps-20180329-robot buetepage-right-hand"
# Time-ordered: per condition the first 60 % of the trajectories in id order train.
for f in $files; do
  "$bin" evaluate --train "$data/$f.json" --split ordered --train-fraction 0.6 --baselines --json > "$out/$f.ordered.json"
done
# Synthetic paper-scale: trained on seed 21, tested on seed 22.
"$bin" synth --out /tmp/handover-synth-21.json --seed 21 --trajectories 15
"$bin" synth --out /tmp/handover-synth-22.json --seed 22 --trajectories 15
"$bin" evaluate --train /tmp/handover-synth-21.json --test /tmp/handover-synth-22.json --baselines --json > "$out/synthetic.seed21-seed22.json"
# 5-fold cross-validation by trajectory (seeded, stratified).
for f in $files; do
  "$bin" evaluate --train "$data/$f.json" --folds 5 --seed 7 --baselines --json > "$out/$f.folds.json"
done
