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

# The calibration candidates (results/candidates.sh): one row per candidate over the five real
# sets' time-ordered splits, then the synthetic rows.
cands = pathlib.Path(__file__).parent / "candidates"
SETS = ["ipromps-20171128-robot", "ipromps-20171128-human", "ipromps-20180329-human",
        "ipromps-20180329-robot", "buetepage-right-hand"]
by = {}
for p in sorted(cands.glob("*.json")):
    for s in SETS + ["synthetic"]:
        if p.stem.startswith(s + "."):
            by.setdefault(p.stem[len(s) + 1:], {})[s] = json.loads(p.read_text())
print()
print("| candidate | (set, fraction) below DTW-1NN of 25 | sets with a loss | mean acc. | mean acc. minus DTW-1NN | precision per set | mean nomination per set |")
print("|---|---|---|---|---|---|---|")
for name, sets in by.items():
    if not all(s in sets for s in SETS):
        continue
    losses, lost_sets, acc, margin, prec, nom = 0, 0, [], [], [], []
    for s in SETS:
        r = sets[s]
        a = [r["accuracy_at"][k] for k in FR]
        b = [r["baselines"]["dtw_1nn"]["accuracy_at"][k] for k in FR]
        n = sum(x < y - 1e-9 for x, y in zip(a, b))
        losses += n
        lost_sets += n > 0
        acc += a
        margin += [x - y for x, y in zip(a, b)]
        prec.append(f"{r['nomination_precision']:.2f}" if r["nominated_fraction"] > 0 else "-")
        nom.append(pct(r["mean_nomination_fraction"]))
    print(f"| {name} | {losses} | {lost_sets} | {100 * sum(acc) / len(acc):.1f} % | {100 * sum(margin) / len(margin):+.1f} | {' / '.join(prec)} | {' / '.join(nom)} % |")
for name, sets in by.items():
    r = sets.get("synthetic")
    if r is None:
        continue
    b = r["baselines"]["dtw_1nn"]["accuracy_at"]
    print(f"\nsynthetic {name}: " + " / ".join(pct(r["accuracy_at"][k]) for k in FR)
          + " (DTW-1NN " + " / ".join(pct(b[k]) for k in FR) + f"), accuracy {pct(r['accuracy'])} %,"
          + f" mean nomination {pct(r['mean_nomination_fraction'])} %, nominated {pct(r['nominated_fraction'])} %,"
          + f" precision {r['nomination_precision']:.2f}, fit {r['fit_seconds']:.0f} s")
