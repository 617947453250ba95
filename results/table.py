#!/usr/bin/env python3
"""Prints the RESULTS.md tables from results/held-out/*.json (written by results/run.sh)."""
import json, pathlib

here = pathlib.Path(__file__).parent / "held-out"
FR = ["0.2", "0.4", "0.6", "0.8", "1.0"]
SPLITS = [("ordered", "time-ordered 60/40"), ("folds", "5-fold (seed 7)"), ("seed21-seed22", "seed 21 / seed 22")]

def pct(x):
    return "-" if x is None else f"{100 * x:.0f}"

rows = {}
for p in sorted(here.glob("*.json")):
    if p.stat().st_size == 0:
        continue
    data, split = p.stem.rsplit(".", 1)
    rows.setdefault(data, {})[split] = json.loads(p.read_text())

print("| file | split | n | `handover` acc @20/40/60/80/100 % | DTW-1NN @20/40/60/80/100 % | lost to DTW at | mean nomination | nominated | precision | revocations / traj. | similarity chosen (first fit) |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for data, splits in rows.items():
    for key, name in SPLITS:
        r = splits.get(key)
        if r is None:
            continue
        a = r["accuracy_at"]
        b = r.get("baselines", {}).get("dtw_1nn", {}).get("accuracy_at", {})
        lost = [f"{int(float(k) * 100)} %" for k in FR if k in b and a[k] < b[k] - 1e-9]
        sims = r["settings"]["similarity"]["kind"]
        print(f"| {data} | {name} | {r['n_test']} | " + " / ".join(pct(a[k]) for k in FR)
              + " | " + " / ".join(pct(b.get(k)) for k in FR)
              + f" | {', '.join(lost) or 'never'} | {pct(r['mean_nomination_fraction'])} % | {pct(r['nominated_fraction'])} % | {r['nomination_precision']:.2f}"
              + f" | {r.get('revocations_per_trajectory', 0):.2f} | {sims} |")
