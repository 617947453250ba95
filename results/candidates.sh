#!/usr/bin/env bash
# Measures the calibration candidates on time-ordered held-out data (RESULTS.md, "Choosing
# the calibration"). Usage: results/candidates.sh [DATA_DIR] [BIN]
set -euo pipefail
data=${1:-../shared/data}
bin=${2:-target/release/handover}
out=$(dirname "$0")/candidates
mkdir -p "$out"
run() { # name, then evaluate arguments
  local name=$1; shift
  local start=$SECONDS
  "$bin" evaluate "$@" --baselines --json > "$out/$name.json"
  echo "$name $((SECONDS - start)) s"
}
f=ipromps-20171128-robot
for m in leave-one-out blocked-accuracy blocked-bound blocked-bound-plateau; do
  run "$f.kinematic.$m" --train "$data/$f.json" --split ordered --similarity kinematic --calibration-method "$m"
done
run "$f.auto.blocked-bound-plateau" --train "$data/$f.json" --split ordered
"$bin" synth --out /tmp/handover-synth-21.json --seed 21 --trajectories 15
"$bin" synth --out /tmp/handover-synth-22.json --seed 22 --trajectories 15
for m in leave-one-out blocked-bound-plateau; do
  run "synthetic.kinematic.$m" --train /tmp/handover-synth-21.json --test /tmp/handover-synth-22.json --similarity kinematic --calibration-method "$m"
done
run "synthetic.auto.blocked-bound-plateau" --train /tmp/handover-synth-21.json --test /tmp/handover-synth-22.json
