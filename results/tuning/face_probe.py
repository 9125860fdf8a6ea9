"""Probe: H-RALP face-LP formulations side by side on the sweep's samples (issue 16).

For each run: RALP's V once (the sweep's samples, the preset's ψ), then the faces of every
dimension with each variant, each policy tested with the domain's deterministic test protocol
(uses the simulator).  Variants (all §4.1's trivial LP ``min Σ H_ix s.t. H_ix(s_j) ≥ r_j +
γ V(s'_j)`` on the samples with bit i = x, L1 ≤ ψ_faces on the non-constant weights):

* ``base``  — as ``alp.h_ralp`` today;
* ``cap``   — plus §4.1's ``V(s) ≥ H_ix(s)`` kept on every sampled state (s and live s');
* ``capS``  — the cap on the sampled states s only;
* ``diff:X`` — solve for H − V (V = RALP's), the L1 bound X on the deviation from V;
* ``all`` / ``all2`` — each face's objective over every sampled s (and live s');
* ``joint:X`` — §4.1's joint LP per dimension with ‖w_i0‖₁ + ‖w_i1‖₁ ≤ 2X (= ``alp.h_ralp(...,
  full=True)``);
* ``mix:A+B`` — dimension 0 from variant A, the others from B;
* ``base:X`` etc. — the variant with ψ_faces = X.

    .venv/bin/python results/tuning/face_probe.py pendulum 200 0-9 --variants base,cap,capS
    .venv/bin/python results/tuning/face_probe.py pendulum 200 0-5 \
        --variants base,diff:100,diff:1000,diff:10000
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from hswarm import alp, lp
from hswarm.lab import paper, tune
from hswarm.policy import HPolicy

CAP_SLACK = 1e-3  # the cap meets V's tight rows exactly: leave the solvers a margin


def faces(data, bits, V, base, i, x, psi, opts, cap, objective="face"):
    """Face ix's weights; ``base`` (V's weights or None): solve for H − V instead of H, the L1
    bound then on the deviation from V."""
    mask = bits[:, i] == x
    Psi = data.Psi
    if objective == "all":  # every sampled state s_j (§4.1's Σ_s read over the samples)
        c = Psi.mean(axis=0)
    elif objective == "all2":  # every sampled state, s_j and live s'_j
        c = np.vstack([Psi, data.Psi2[data.live > 0]]).mean(axis=0)
    else:  # the samples the face constrains (alp's default "face")
        c = Psi[mask].sum(axis=0) / data.n
    G, h = Psi[mask], data.r[mask] + data.gamma * data.live[mask] * V[mask]
    if base is not None:  # φᵀ(w_V + u) ≥ y  ⇔  φᵀu ≥ y − V(s)
        h = h - Psi[mask] @ base
    if cap is not None:
        Sc, Vc = cap
        if base is not None:
            Vc = Vc - Sc @ base
        G, h = np.vstack([G, -Sc]), np.concatenate([h, -(Vc + CAP_SLACK)])
    try:
        x_, _ = lp.solve_ge(c, G, h, opts, box=lp.Box(None),
                            split=alp._l1_bound(data, c.size, psi), name=f"face {i}{x}")
    except lp.LPError:
        x_, _ = lp.solve_ge(c, G, h, opts.replace(backend="clarabel"), box=lp.Box(None),
                            split=alp._l1_bound(data, c.size, psi), name=f"face {i}{x}")
    return x_ if base is None else x_ + base


def joint(data, bits, i, psi, opts):
    """§4.1's joint LP of dimension i (V_j ≥ H_iy(s'_j) substituted, as alp._joint_lp) with one
    L1 bound 2ψ over both faces' non-constant weights (§6's "new LP for each dimension")."""
    Psi, Psi2, p, g = data.Psi, data.Psi2, data.Psi.shape[1], data.gamma
    b = bits[:, i]
    face = [(b == 0).astype(float)[:, None], (b == 1).astype(float)[:, None]]
    c = np.concatenate([(face[0] * Psi).sum(0) / data.n, (face[1] * Psi).sum(0) / data.n])
    live = np.flatnonzero(data.live > 0)
    rows, rhs = [], []
    for y in (0, 1):
        keep = slice(None) if y == 0 else live
        blocks = [face[x] * Psi - (g * data.live[:, None] * Psi2 if x == y else 0.0)
                  for x in (0, 1)]
        rows.append(np.hstack(blocks)[keep])
        rhs.append(data.r[keep])
    G, h = np.vstack(rows), np.concatenate(rhs)
    J = np.array([j for j in range(2 * p) if j % p != data.const], dtype=np.int64)
    split = lp.L1Split(2 * p, J, 2 * float(psi))
    try:
        x_, _ = lp.solve_ge(c, G, h, opts, box=lp.Box(None), split=split, name=f"joint {i}")
    except lp.LPError:
        x_, _ = lp.solve_ge(c, G, h, opts.replace(backend="clarabel"), box=lp.Box(None),
                            split=split, name=f"joint {i}")
    return x_[:p], x_[p:]


def policies(key: str, episodes: int, run: int, variants, preset: str = "tuned",
             psi_faces: float | None = None, seed: int = 0):
    """``(dom, {variant: HPolicy or None (LP failed on both backends)}, V weights, fmap)``."""
    dom = paper.make_domain(key, None, preset)
    s = paper.settings(key, "h-ralp", None, preset)
    psi = float(s["psi"])
    psi_f = psi_faces or float(s["psi_faces"] if s["psi_faces"] is not None else psi)
    samples = paper.collect(dom, episodes, seed, run)
    fmap = paper.feature_map(s).fit(samples.s)
    opts = alp._options(paper.lp_options(s, "h-ralp"), psi)
    data = alp._prepare(samples, fmap, dom.gamma, opts, None, None)
    bits = dom.code.bits_of(samples.a)
    wv, _ = alp._ralp_lp(data, psi, opts, "V")
    V = (data.Psi2 @ wv) * data.live
    live = data.live > 0
    S_all = np.vstack([data.Psi, data.Psi2[live]])
    caps = {"base": None, "cap": (S_all, S_all @ wv), "capS": (data.Psi, data.Psi @ wv)}
    out = {}
    for v in [v for v in variants if not v.startswith("mix:")]:
        kind, _, val = v.partition(":")  # e.g. "base:1000", "diff:100", "capdiff:100"
        pf = float(val) if val else psi_f
        cap = caps["cap"] if kind.startswith("cap") and kind != "capS" else caps.get(kind)
        obj = kind if kind in ("all", "all2") else "face"
        base = wv if kind.endswith("diff") else None
        try:
            if kind == "joint":
                out[v] = HPolicy(fmap, dom.code, np.array([joint(data, bits, i, pf, opts)
                                                           for i in range(dom.code.d)]),
                                 gamma=dom.gamma)
                continue
            W = np.array([[faces(data, bits, V, base, i, x, pf, opts, cap, obj) for x in (0, 1)]
                          for i in range(dom.code.d)])
            out[v] = HPolicy(fmap, dom.code, W, gamma=dom.gamma)
        except lp.LPError:
            out[v] = None
    for v in variants:  # "mix:<a>+<b>": dimension 0 from variant a, the others from b
        if v.startswith("mix:"):
            a, b = v[4:].split("+")
            if out.get(a) is not None and out.get(b) is not None:
                W = np.concatenate([out[a].W[:1], out[b].W[1:]])
                out[v] = HPolicy(fmap, dom.code, W, gamma=dom.gamma)
            else:
                out[v] = None
    return dom, out, wv, fmap, psi, psi_f


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("domain")
    p.add_argument("episodes", type=int)
    p.add_argument("runs")
    p.add_argument("--preset", default="tuned")
    p.add_argument("--psi-faces", type=float, default=None)
    p.add_argument("--variants", default="base,cap,capS")
    a = p.parse_args(argv)
    lo, _, hi = a.runs.partition("-")
    key = paper.domain_key(a.domain)
    for run in range(int(lo), int(hi or lo) + 1):
        t0 = time.perf_counter()
        dom, pols, _, _, psi, psi_f = policies(key, a.episodes, run, a.variants.split(","),
                                               a.preset, a.psi_faces)
        ok = [v for v, pol in pols.items() if pol is not None]
        tot = dict(zip(ok, tune.rollouts(dom, [pols[v] for v in ok]))) if ok else {}
        row = {"domain": key, "episodes": a.episodes, "run": run, "psi": psi, "psi_faces": psi_f,
               **{v: (float(tot[v]) if v in tot else None) for v in pols},
               "seconds": round(time.perf_counter() - t0, 1)}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    sys.exit(main())
