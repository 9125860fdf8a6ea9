"""Solver options side by side on the LPs of one §6 training run.

``hswarm bench lp`` (also ``python -m hswarm.lab.lp_options``).

Trains one run of ``--method`` on ``--domain`` at ``--episodes`` (the samples of
``hswarm experiment`` run ``--run``, seed ``--seed``, settings of ``--preset``) once per
configuration, all in one process one after the other, and reports the
training seconds, the LP seconds and whether the weights equal those of the first configuration.
Configurations are settings overrides (same LPs, different solver paths — what
``hswarm.lab.paper.SOLVER_KEYS`` = ``LPOptions.SAME_LP`` lists); each row records the
:class:`~hswarm.lp.LPOptions` they resolve to (``options``, its ``to_dict()``):

* ``default``       — the preset's settings as resolved (``cg_options``, presolve off);
* ``cold`` / ``warm`` — constraint generation rebuilding every round's LP from scratch, or
  re-solving one HiGHS model from its last basis (``warm_start``; "paper" is cold, "tuned"
  warm);
* ``presolve``      — the same with HiGHS presolve on;
* ``direct``        — no constraint generation;
* ``cg-100-50`` / ``cg-400-200`` — constraint generation on every LP, with that many initial /
  added rows per round.

All solve the same LPs to the same optimal value; ``same_weights`` can still be False where an LP
has several optimal solutions (the L1-bounded LPs over nearly collinear RBFs do: bicycle H-RALP,
direct vs constraint generation) and the solver path picks another one.

    hswarm bench lp --domain double_integrator --method h-ralp --episodes 500
    hswarm bench lp --domain pendulum --preset tuned --configs cold,warm --repeat 3
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from hswarm.lab import paper

CONFIGS: dict[str, dict] = {
    "default": {},
    "cold": {"warm_start": False},
    "warm": {"warm_start": True},
    "presolve": {"presolve": True},
    "direct": {"constraint_generation": False},
    "cg-100-50": {"constraint_generation": True, "cg_init": 100, "cg_add": 50},
    "cg-400-200": {"constraint_generation": True, "cg_init": 400, "cg_add": 200},
}


def compare(domain: str, method: str, episodes: int, *, run: int = 0, seed: int = 0,
            configs=tuple(CONFIGS), preset: str = "paper", repeat: int = 1) -> list[dict]:
    """One row per configuration: ``train_seconds``, ``lp_seconds`` (the least of ``repeat``
    trainings, interleaved round-robin so that a change of machine load hits every
    configuration alike), ``same_weights`` (max abs difference to the first configuration's
    weights ≤ 1e-6 relative), ``max_abs_diff`` and ``options`` (``LPOptions.to_dict()``)."""
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        raise ValueError(f"unknown configuration {unknown[0]!r}: choose from {sorted(CONFIGS)}")
    if int(repeat) < 1:
        raise ValueError(f"repeat={repeat!r} is invalid: need an integer >= 1")
    dom = paper.make_domain(domain, None, preset)
    samples = paper.collect(dom, episodes, seed, run)
    best: dict[str, dict] = {}
    for _ in range(int(repeat)):
        for name in configs:
            s = dict(paper.settings(domain, method, None, preset), **CONFIGS[name])
            t0 = time.perf_counter()
            policy, info = paper.train(dom, method, samples, s,
                                       paper.train_rng(seed, episodes, run))
            secs = time.perf_counter() - t0
            if name not in best or secs < best[name]["train_seconds"]:
                best[name] = {"train_seconds": secs, "lp_seconds": float(info["lp_seconds"]),
                              "policy": policy, "settings": s}
    rows, ref = [], None
    for name in configs:
        b = best[name]
        policy, s = b["policy"], b["settings"]
        options = paper.lp_options(s, method).to_dict() if method in paper.LP_METHODS else None
        w = np.asarray(policy.W if hasattr(policy, "W") else policy.w, dtype=float)  # H / V
        ref = w if ref is None else ref
        diff = float(np.max(np.abs(w - ref))) if w.shape == ref.shape else float("inf")
        rows.append({"config": name, "train_seconds": round(b["train_seconds"], 3),
                     "lp_seconds": round(b["lp_seconds"], 3),
                     "max_abs_diff": diff,
                     "same_weights": diff <= 1e-6 * max(1.0, float(np.max(np.abs(ref)))),
                     "options": options})
    return rows


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hswarm bench lp``."""
    p.add_argument("--domain", default="bicycle")
    p.add_argument("--method", default="h-ralp")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--run", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="paper", choices=paper.PRESETS)
    p.add_argument("--configs", default=",".join(CONFIGS),
                   help=f"comma-separated, from {', '.join(CONFIGS)}")
    p.add_argument("--repeat", type=int, default=1,
                   help="trainings per configuration, interleaved; the least time is kept")
    p.add_argument("--json", help="write the rows to this file")


def main(a: argparse.Namespace) -> int:
    """``hswarm bench lp``: the table; a bad configuration or preset is an error (exit 2)."""
    try:
        rows = compare(a.domain, a.method, a.episodes, run=a.run, seed=a.seed,
                       configs=tuple(a.configs.split(",")), preset=a.preset, repeat=a.repeat)
    except ValueError as exc:
        print(f"hswarm bench lp: {exc}", file=sys.stderr)
        return 2
    load = " ".join(open("/proc/loadavg").read().split()[:3])
    print(f"{a.domain} {a.method} at {a.episodes} episodes (run {a.run}, seed {a.seed}, preset "
          f"{a.preset}; least of {a.repeat}; load average {load})")
    for r in rows:
        print(f"  {r['config']:<11} train {r['train_seconds']:8.2f} s  LP {r['lp_seconds']:8.2f} s"
              f"  same weights {r['same_weights']} (max |Δw| {r['max_abs_diff']:.2g})")
    base = rows[0]["lp_seconds"]
    for r in rows[1:]:
        if r["lp_seconds"] > 0:
            ratio = base / r["lp_seconds"]
            print(f"  LP seconds {rows[0]['config']} / {r['config']}: {ratio:.2f}x")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"domain": a.domain, "method": a.method, "episodes": a.episodes,
                       "preset": a.preset, "repeat": a.repeat, "load": load, "rows": rows},
                      fh, indent=1)
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="python -m hswarm.lab.lp_options", description=__doc__)
    configure(_p)
    raise SystemExit(main(_p.parse_args()))
