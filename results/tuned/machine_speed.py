"""This machine's speed against the one that timed the committed paper-preset sweep (issue 16).

The committed sweep's rows carry their training times (``train_seconds``).  Rerun a few of its
runs with the code that made them (``git_commit`` in ``results/<domain>/meta.json``) and compare
row by row: same code, same data, same LPs (the rewards must match), so the ratio of training
times is the ratio of the machines' speeds under a 2-job sweep's load.

    git worktree add /tmp/old f9401a7
    (cd /tmp/old && PYTHONPATH=/tmp/old /path/to/.venv/bin/python -m hswarm.cli experiment \\
        pendulum --runs 10 --jobs 2 --quiet --no-figure --out /tmp/old-pendulum)
    .venv/bin/python results/tuned/machine_speed.py pendulum /tmp/old-pendulum
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from hswarm.lab.experiment import read_runs

KEY = ("method", "episodes", "run", "seed")


def rows(path: Path) -> dict[tuple, dict]:
    """A runs.csv's rows by run (``read_runs``: refuses a file of another version)."""
    return {tuple(r[k] for k in KEY): r for r in read_runs(path)}


def main(argv: list[str]) -> int:
    domain, rerun = argv[0], Path(argv[1])
    old, new = rows(Path("results") / domain / "runs.csv"), rows(rerun / "runs.csv")
    shared = [k for k in new if k in old]
    if not shared:
        print(f"no run of {rerun} is in results/{domain}/runs.csv: nothing to compare")
        return 1
    same = sum(new[k]["total_reward"] == old[k]["total_reward"] for k in shared)
    print(f"{domain}: {len(shared)} runs in both, {same} with the same total reward")
    print("| method | runs | training here / committed (sum) | median per run |")
    print("| --- | ---: | ---: | ---: |")
    tot_new = tot_old = 0.0
    for m in sorted({k[0] for k in shared}):
        ks = [k for k in shared if k[0] == m and old[k]["train_seconds"] > 0.05]
        if not ks:
            continue
        a = np.array([new[k]["train_seconds"] for k in ks])
        b = np.array([old[k]["train_seconds"] for k in ks])
        tot_new, tot_old = tot_new + a.sum(), tot_old + b.sum()
        print(f"| {m} | {len(ks)} | {a.sum() / b.sum():.2f} | {np.median(a / b):.2f} |")
    print(f"| all | | {tot_new / tot_old:.2f} | |")
    return 0 if same == len(shared) else 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
