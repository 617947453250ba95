#!/usr/bin/env bash
# Measures the calibration candidates on time-ordered held-out data (RESULTS.md, "Choosing
# the calibration"): a fixed list, every real set with conditions, each run with its DTW-1NN
# baseline on the same split. Usage: results/candidates.sh [DATA_DIR] [BIN]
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
files="ipromps-20171128-robot ipromps-20171128-human ipromps-20180329-human ipromps-20180329-robot buetepage-right-hand"
# Diagnostics: the argmax of the probability integral alone (no rule ever fires).
never="--no-calibrate --theta-nom 1 --rho-nom 1e12 --theta-elim 0 --rho-elim 0"
for f in $files; do
  for s in kinematic dtw; do
    run "$f.$s.never-nominate" --train "$data/$f.json" --split ordered --similarity $s $never
  done
  for s in kinematic auto; do
    for m in leave-one-out blocked-bound-plateau halves-accuracy halves-bound-plateau; do
      run "$f.$s.$m" --train "$data/$f.json" --split ordered --similarity $s --calibration-method $m
    done
  done
done
f=ipromps-20171128-robot
for m in blocked-accuracy blocked-bound; do
  run "$f.kinematic.$m" --train "$data/$f.json" --split ordered --similarity kinematic --calibration-method "$m"
done
"$bin" synth --out /tmp/handover-synth-21.json --seed 21 --trajectories 15
"$bin" synth --out /tmp/handover-synth-22.json --seed 22 --trajectories 15
for m in leave-one-out halves-bound-plateau; do
  run "synthetic.kinematic.$m" --train /tmp/handover-synth-21.json --test /tmp/handover-synth-22.json --similarity kinematic --calibration-method "$m"
done
