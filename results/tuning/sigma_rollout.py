"""Choose the RBF width σ of H-RALP by validation rollouts on the tuning seeds (issue 16).

Uses the simulator (the domain's deterministic test protocol), on the tuning data sets of
``hswarm tune`` (``tune.tuning_samples``: seeds disjoint from every sweep seed), with the
preset's ψ and ψ_faces.  One JSON line per (σ, data set) and the per-σ mean:

    .venv/bin/python results/tuning/sigma_rollout.py pendulum --sigma 0.2,0.3,0.5,1 --datasets 3
    .venv/bin/python results/tuning/sigma_rollout.py pendulum --sigma 0.3 --episodes 500 \
        --set h-ralp.psi_faces=1000
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from hswarm.lab import paper, tune


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("domain")
    p.add_argument("--sigma", default="0.2,0.3,0.5,1")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--datasets", type=int, default=3)
    p.add_argument("--preset", default="tuned")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed override for every σ (e.g. h-ralp.psi_faces=1000)")
    a = p.parse_args(argv)
    from hswarm.lab.experiment import parse_set

    fixed = parse_set(a.set)
    key = paper.domain_key(a.domain)
    dom = paper.make_domain(key, None, a.preset)
    means = {}
    for sg in [float(x) for x in a.sigma.split(",")]:
        scores = []
        for t in range(a.datasets):
            t0 = time.perf_counter()
            samples = tune.tuning_samples(dom, a.episodes, a.seed, t)
            s = paper.settings(key, "h-ralp", {**fixed, "h-ralp.sigma": sg}, a.preset)
            try:
                pol, _ = paper.train(dom, "h-ralp", samples, s)
                score = float(tune.rollouts(dom, [pol])[0])
            except Exception as exc:  # an LP failure scores as the fallback would: 0
                score, pol = 0.0, None
                print(json.dumps({"sigma": sg, "dataset": t, "error": str(exc)[:200]}),
                      flush=True)
            scores.append(score)
            print(json.dumps({"sigma": sg, "dataset": t, "total_reward": score,
                              "seconds": round(time.perf_counter() - t0, 1)}), flush=True)
        means[sg] = float(np.mean(scores))
    best = max(means, key=means.get)
    print(json.dumps({"domain": key, "episodes": a.episodes, "datasets": a.datasets, "set": fixed,
                      "preset": a.preset, "mean_total_reward": means, "chosen_sigma": best}))


if __name__ == "__main__":
    sys.exit(main())
