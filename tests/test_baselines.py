"""P&L-2011 and the floor baselines as `hswarm experiment` methods."""

import csv
import subprocess
import sys

import numpy as np


def _sweep(out, domain="pendulum", episodes="50", runs="3", extra=()):
    r = subprocess.run(
        [sys.executable, "-m", "hswarm.cli", "experiment", domain, "--methods",
         "pl-2011,random-weights,uniform", "--episodes", episodes, "--runs", runs,
         "--out", str(out), *extra],
        capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    with open(out / "runs.csv") as fh:
        return list(csv.DictReader(fh))


def _mean(rows, method):
    return np.mean([float(r["total_reward"]) for r in rows if r["method"] == method])


def test_pl2011_and_floors_on_the_pendulum(tmp_path):
    rows = _sweep(tmp_path / "a")
    assert sorted({r["method"] for r in rows}) == ["pl-2011", "random-weights", "uniform"]
    assert len(rows) == 9 and all(r["status"] == "ok" for r in rows)
    # P&L-2011 balances for long stretches; random actions fall within a few steps
    assert _mean(rows, "pl-2011") > 20 * max(_mean(rows, "uniform"), 1.0)
    assert _mean(rows, "uniform") < 30
    assert (tmp_path / "a" / "figure.png").stat().st_size > 0


def test_floors_are_deterministic_for_a_seed(tmp_path):
    kw = {"domain": "double_integrator", "episodes": "10", "runs": "2",
          "extra": ("--no-figure",)}  # the rows are the claim; the figure is tested above
    a = _sweep(tmp_path / "a", **kw)
    b = _sweep(tmp_path / "b", **kw)
    key = ("method", "episodes", "run", "total_reward", "steps", "balanced")
    assert [tuple(r[k] for k in key) for r in a] == [tuple(r[k] for k in key) for r in b]
