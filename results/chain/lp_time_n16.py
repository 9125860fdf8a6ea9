"""Time the LPs of one N = 16 run without solving all of them (issue 15).

A run at N = 16 builds, from 50 random episodes (~2 500 samples, k = 561 quadratic features),
H-ALP's joint LP (~2n x 2k) and 2 x 127 trivial LPs (~n/2 x k), H-RALP's RALP and 2 x 128
trivial LPs.  Their sizes depend on the samples and k, not on which bit splits the samples: this
script keeps the run's first two action bits (a 2-bit code over the same samples), solves H-ALP
(the joint LP of bit 0, the 2 trivial LPs of bit 1) and H-RALP (RALP, 2 x 2 trivial LPs), and
extrapolates the trivial LPs' mean time to d = 128.

    nice -n 10 .venv/bin/python results/chain/lp_time_n16.py [KEY=VALUE ...]

``KEY=VALUE`` are settings of both methods (e.g. ``quad_band=2 constraint_generation=false``);
with any, the record is ``lp_time_n16-<settings>.json``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from hswarm import alp
from hswarm.codes import ActionCode
from hswarm.lab import paper
from hswarm.lab.experiment import parse_set
from hswarm.samples import Samples

N, EPISODES = 16, 50
SETS = parse_set(sys.argv[1:])
dom = paper.make_domain("chain", {"n": N})
samples = paper.collect(dom, EPISODES, 0, 0)
bits = dom.code.bits_of(samples.a)
code2 = ActionCode([(-1.0, 1.0, 2, "binary")])  # the first two action bits of the run
small = Samples(samples.s, bits[:, 0].astype(np.int64) * 2 + bits[:, 1], samples.r, samples.s2,
                samples.done, code2.n_actions)
out = {"N": N, "episodes": EPISODES, "n_samples": len(samples), "settings": sys.argv[1:]}
for method in ("h-alp", "h-ralp"):
    s = paper.settings("chain", method, {"n": N, **SETS})
    fmap = paper.feature_map(s).fit(samples.s)
    t0 = time.perf_counter()
    if method == "h-alp":
        res = alp.h_alp(small, fmap, code2, dom.gamma, options=paper.lp_options(s, method))
        first, trivial = res.lps[0], res.lps[1:]
        n_trivial = 2 * (dom.code.d - 1)
    else:
        res = alp.h_ralp(small, fmap, code2, dom.gamma, float(s["psi"]),
                         options=paper.lp_options(s, method))
        first, trivial = res.lps[0], res.lps[1:]
        n_trivial = 2 * dom.code.d
    per = float(np.mean([t.seconds for t in trivial]))
    out[method] = {
        "k": fmap.k, "first_lp": [first.rows, first.cols, first.seconds],
        "trivial_lp": [trivial[0].rows, trivial[0].cols, per],
        "wall_seconds_measured": time.perf_counter() - t0,
        "estimated_run_lp_seconds": first.seconds + n_trivial * per,
        "n_trivial_lps": n_trivial,
    }
    print(method, json.dumps(out[method]), flush=True)
suffix = "-" + "-".join(sys.argv[1:]).replace("=", "") if SETS else ""
Path(__file__).with_name(f"lp_time_n16{suffix}.json").write_text(json.dumps(out, indent=1) + "\n")
