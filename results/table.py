#!/usr/bin/env python3
"""Prints the RESULTS.md tables from results/*.json (written by results/run.sh)."""
import json, pathlib, sys

here = pathlib.Path(__file__).parent
rows = {}
for p in sorted(here.glob("*.json")):
    if p.stat().st_size == 0:
        continue
    data, sim = p.stem.rsplit(".", 1)
    rows.setdefault(data, {})[sim] = json.loads(p.read_text())

def num(x):
    return "-" if x is None else f"{x:.3f}"

def pct(x):
    return "-" if x is None else f"{100 * x:.0f}"

for data, sims in rows.items():
    print(f"\n**{data}** (n = {next(iter(sims.values()))['n_test']})\n")
    print("| similarity | acc @20 % | @40 % | @60 % | @80 % | @100 % | final accuracy | mean nomination | nominated | precision | final pos. err. (m) | rollout end (m) | standing still (m) | spread (m) | classify median / p99 (us) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for sim in ["paper", "nearest", "dtw", "kinematic", "kinematic-resampled"]:
        r = sims.get(sim)
        if r is None:
            continue
        a = r["accuracy_at"]
        fpe = r["final_position_error_m"]
        print(f"| {sim} | " + " | ".join(pct(a[k]) for k in ["0.2", "0.4", "0.6", "0.8", "1.0"])
              + f" | {pct(r['accuracy'])} | {pct(r['mean_nomination_fraction'])} % | {pct(r['nominated_fraction'])} % | {r['nomination_precision']:.2f}"
              + f" | {num(fpe)} | {num(r.get('rollout_final_position_error_m'))} | {num(r.get('stand_still_position_error_m'))} | {r['final_pose_spread']['position_m']:.3f}"
              + f" | {r['classify_us_per_sample']['median']:.0f} / {r['classify_us_per_sample']['p99']:.0f} |")
