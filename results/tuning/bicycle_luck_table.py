"""Markdown table of the bicycle test search (issue 16 point 3): for every bicycle sweep under
results/tuning/sweeps/ with displacement noise or random test starts, its domain settings and
the fraction of runs balanced 30 000 steps per method, with the run count.

    .venv/bin/python results/tuning/bicycle_luck_table.py
"""
import csv
import json
from pathlib import Path

SWEEPS = Path(__file__).resolve().parent / "sweeps"
METHODS = ("h-alp", "h-ralp", "random-orthonormal")

print("| sweep | noise (m) | test starts ± | training starts ± | other | H-ALP | H-RALP | "
      "floor (random-orthonormal) |")
print("| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |")
rows = []
for d in sorted(SWEEPS.glob("bicycle-*/meta.json")):
    meta = json.loads(d.read_text())
    env = meta["env"]
    if not (env.get("noise", 0) > 0 or env.get("test_spread", 0) > 0):
        continue
    over = meta["identity"]["overrides"]
    other = ", ".join(f"{k}={v}" for k, v in over.items()
                      if k not in ("noise", "test_spread", "start_spread")) or "–"
    runs = list(csv.DictReader((d.parent / "runs.csv").open()))
    cell = {}
    for m in METHODS:
        b = [int(r["balanced"]) for r in runs if r["method"] == m and r["episodes"] == "50"]
        cell[m] = f"{sum(b) / len(b):.2f} ({len(b)})" if b else "–"
    rows.append((env["noise"], env["test_spread"], env["start_spread"], d.parent.name, other,
                 cell))
for noise, ts, ss, name, other, cell in sorted(rows):
    print(f"| {name} | {noise:g} | {ts:g} | {ss:g} | {other} | {cell['h-alp']} | "
          f"{cell['h-ralp']} | {cell['random-orthonormal']} |")
