"""Why the bicycle's random-basis floor stays near one half (issue 16 point 3).

For each run of a committed bicycle sweep (``results/tuning/sweeps/<dir>``, its domain
parameters and seed read from ``meta.json``), train H-ALP and the floor ``random-orthonormal``
again on that run's samples with the sweep's generators (``paper.collect`` / ``train_rng``: the
same policies the sweep tested), evaluate both on the run's sampled states, and record the
fraction of states where the floor's torque has H-ALP's sign (``agree_T``) and its displacement
too (``agree_d``), beside each method's ``balanced`` from the sweep's ``runs.csv``.  Both
policies are functions of the first principal component p only (§6's features): along p (over
the samples' range) the torque's sign changes at "crossings", each a candidate sliding surface
p = const, oriented +1 (torque − below, + above) or −1.  ``halp_orient`` / ``floor_orient`` are
the orientations of the crossing nearest the upright state's p (``p0``), ``floor_crossings`` the
floor's number of crossings, ``same_orient`` whether the two nearest crossings agree.  No
simulation: the test outcomes are the sweep's.  One JSON line per run, then a summary:

    .venv/bin/python results/tuning/bicycle_floor_probe.py bicycle-noise0.02-spread0.02-start0.005
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from hswarm.lab import paper

SWEEPS = Path(__file__).resolve().parent / "sweeps"


def _crossings(grid, T):
    """(position, orientation) of every sign change of T along the grid."""
    sg = np.sign(T)
    idx = np.nonzero(sg[1:] != sg[:-1])[0]
    return [(float(0.5 * (grid[i] + grid[i + 1])), int(np.sign(sg[i + 1] - sg[i])))
            for i in idx]


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("sweep", help="a directory under results/tuning/sweeps")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--runs", type=int, default=20)
    a = p.parse_args(argv)
    d = SWEEPS / a.sweep
    meta = json.loads((d / "meta.json").read_text())
    ident = meta["identity"]
    over, preset, seed = ident["overrides"], ident["preset"], int(ident["seed"])
    balanced = {(r["method"], int(r["run"])): int(r["balanced"])
                for r in csv.DictReader((d / "runs.csv").open())
                if int(r["episodes"]) == a.episodes}
    dom = paper.make_domain("bicycle", over, preset)
    rows = []
    for run in range(a.runs):
        samples = paper.collect(dom, a.episodes, seed, run)
        acts = {}
        fm = paper.feature_map(paper.settings("bicycle", "h-alp", over, preset)).fit(samples.s)
        pcs = fm.project(samples.s)[:, 0]
        grid = np.linspace(pcs.min(), pcs.max(), 2001)
        line = fm.mean + fm.std * np.outer(grid, fm.components[0])
        p0 = float(fm.project(np.zeros((1, 4)))[0, 0])
        for m in ("h-alp", "random-orthonormal"):
            s = paper.settings("bicycle", m, over, preset)
            pol, _ = paper.train(dom, m, samples, s, paper.train_rng(seed, a.episodes, run))
            acts[m] = pol.act_batch(samples.s)
            acts[m + "/line"] = pol.act_batch(line)
        h, f = acts["h-alp"], acts["random-orthonormal"]
        cross = {m: _crossings(grid, acts[m + "/line"][:, 0])
                 for m in ("h-alp", "random-orthonormal")}
        near = {m: min(c, key=lambda x: abs(x[0] - p0)) if c else (None, 0)
                for m, c in cross.items()}
        row = {"run": run, "p0": p0,
               "halp_orient": near["h-alp"][1], "floor_orient": near["random-orthonormal"][1],
               "floor_crossings": len(cross["random-orthonormal"]),
               "same_orient": near["h-alp"][1] == near["random-orthonormal"][1],
               "agree_T": float(np.mean(np.sign(h[:, 0]) == np.sign(f[:, 0]))),
               "agree_d": float(np.mean(np.sign(h[:, 1]) == np.sign(f[:, 1]))),
               "h-alp": balanced.get(("h-alp", run)),
               "random-orthonormal": balanced.get(("random-orthonormal", run))}
        rows.append(row)
        print(json.dumps(row), flush=True)
    ok = [r for r in rows if r["h-alp"] == 1 and r["random-orthonormal"] is not None]
    hi = [r["random-orthonormal"] for r in ok if r["agree_T"] >= 0.5]
    lo = [r["random-orthonormal"] for r in ok if r["agree_T"] < 0.5]
    same = [r["random-orthonormal"] for r in ok if r["same_orient"]]
    diff = [r["random-orthonormal"] for r in ok if not r["same_orient"]]
    print(json.dumps({"sweep": a.sweep, "episodes": a.episodes, "runs": len(rows),
                      "h-alp balanced": sum(r["h-alp"] or 0 for r in rows),
                      "floor balanced": sum(r["random-orthonormal"] or 0 for r in rows),
                      "where H-ALP balanced: floor torque sign agrees on >= half the states":
                          [sum(hi), len(hi)],
                      "... on < half": [sum(lo), len(lo)],
                      "where H-ALP balanced: floor's nearest crossing oriented as H-ALP's":
                          [sum(same), len(same)],
                      "... oriented otherwise": [sum(diff), len(diff)]}))


if __name__ == "__main__":
    sys.exit(main())
