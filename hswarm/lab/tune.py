"""Choose ψ by cross-validation (paper §6: "Cross validation was used to find a good value for
the regularization parameter ψ for RALP and H-RALP"), once per domain, on data the sweep never sees.

  hswarm tune pendulum h-ralp                       # held-out criterion, 5 folds, 3 data sets
  hswarm tune pendulum h-ralp --criterion rollout   # validation rollouts (uses the simulator)

**Seeds.**  The sweep's training data of (seed, e, r) come from ``SeedSequence([seed, e, r])``
and its training randomness from that sequence's first spawned child (spawn key ``(0,)``,
:func:`hswarm.lab.paper.data_seed` / ``train_rng``).  Tuning data set ``t`` at ``e`` episodes
comes from ``SeedSequence([seed, e, t], spawn_key=(TUNE_KEY,))`` and validation rollouts'
randomness from ``spawn_key=(TUNE_KEY, 1)`` (:func:`tuning_seed`, :func:`validation_seed`).
numpy assembles a sequence with a spawn key as the entropy padded to 4 words followed by the key,
so every tuning sequence has a nonzero word (TUNE_KEY) where every sweep sequence has 0 or nothing:
the pools differ for every seed, episodes and run (``tests/test_tune.py`` checks the words and the
drawn numbers).

**Folds.**  A tuning data set's samples are split into K folds *by episode* (an episode's
transitions are correlated; samples are stored episode by episode, a new episode starts where
``s[j] != s2[j-1]``), episodes dealt to folds in a random order from the tuning seed.

**Criteria** (the score is a loss: the chosen value is the argmin of the recorded scores;
an LP failure scores +inf and is recorded with its error):

* ``heldout`` (samples only, no simulator): train on K−1 folds, score on the held-out fold the
  L1 residual of the LP's own constraints.  For V (RALP): ``mean_j |V(s_j) − r_j − γ(1−done_j)
  V(s'_j)|``; for the faces (H-RALP, V from the training folds' RALP at the chosen ψ):
  ``mean_{j,i} |H_{i,b_i(a_j)}(s_j) − r_j − γ(1−done_j) V(s'_j)|`` over every dimension i, the
  face being the one the sampled action lies on.  Since the LP's constraints are one-sided
  (value ≥ sampled backup) this is the held-out LP objective excess plus twice the held-out
  constraint violation: too tight a ψ loses on the first term, an overfitted one on the second.
* ``rollout`` (uses the simulator): train on the whole tuning data set and run the policy with
  the domain's test protocol (from its test start; ``--rollout-spread`` adds random starts drawn
  from the validation seed); the score is minus the mean total reward.

**Stages.**  ``ralp``: a grid over ψ.  ``h-ralp``: ψ for V first (held-out: V's residual;
rollout: H-RALP's reward with the faces at ψ), then ψ_faces for the faces with that ψ fixed.
The paper's "the same regularization parameter" is read as describing its grid (one ψ per
domain printed); ψ_faces = ψ is one of the candidates (the ``psi`` grid values are added to the
``psi_faces`` grid).

The record (``results/tuning/<domain>-<method>.json``) holds the grids, every score per data set
and fold, the choice, seeds and timings; the choice becomes the ``tuned`` preset of
:mod:`hswarm.lab.paper` (``TUNED``; ``tests/test_tune.py`` checks that the preset equals the
record).  Per-run cross-validation on one run's samples: :func:`cv_psi_faces` (method
``h-ralp-cv`` in :mod:`hswarm.lab.paper`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from hswarm.jsonutil import jsonable
from hswarm.lab import paper
from hswarm.lab.paper import CV_FACE_GRID as DEFAULT_FACE_GRID
from hswarm.lab.paper import (  # noqa: F401 (the CV pieces live in paper, re-exported)
    argmin,
    cv_psi_faces,
    episode_ids,
    face_residuals,
    folds,
    heldout_faces,
)

TUNE_KEY = 0x74756E65  # "tune": the spawn key of every tuning sequence (sweep keys are 0 / none)
CRITERIA = ("heldout", "rollout")
DEFAULT_GRID = {
    # powers of √10 around the paper's printed ψ (pendulum 100, double integrator 10^1.5,
    # bicycle 0.1), two decades down, two up
    "pendulum": [10.0, 10**1.5, 100.0, 10**2.5, 1000.0],
    "double_integrator": [10**0.5, 10.0, 10**1.5, 100.0, 10**2.5],
    "bicycle": [0.01, 0.1**1.5, 0.1, 0.1**0.5, 1.0],
}


# ============================================================================ seeds and folds
def tuning_seed(seed: int, episodes: int, dataset: int) -> np.random.SeedSequence:
    """Seed of tuning data set ``dataset`` at ``episodes``: disjoint from every sweep seed."""
    return np.random.SeedSequence([int(seed), int(episodes), int(dataset)],
                                  spawn_key=(TUNE_KEY,))


def validation_seed(seed: int, episodes: int, dataset: int) -> np.random.SeedSequence:
    """Seed of the validation rollouts (random starts, noise) of a tuning data set."""
    return np.random.SeedSequence([int(seed), int(episodes), int(dataset)],
                                  spawn_key=(TUNE_KEY, 1))


def tuning_samples(dom, episodes: int, seed: int, dataset: int):
    """The random training episodes of tuning data set ``dataset`` (same law as the sweep's)."""
    import envs

    return envs.random_episodes(dom, int(episodes),
                                np.random.default_rng(tuning_seed(seed, episodes, dataset)))


# ============================================================================ held-out scores
def _lp_setup(domain: str, method: str, s: dict):

    return paper.feature_map(s), paper.lp_options(s, method)


def heldout_v(dom, s: dict, train, held, psi: float) -> float:
    """Held-out L1 residual of RALP's constraints (V trained on ``train`` with ψ)."""
    from hswarm import alp

    fmap = paper.feature_map(s).fit(train.s)
    res = alp.ralp(train, fmap, dom.gamma, float(psi),
                   options=paper.lp_options(dict(s, objective="all"), "ralp"))
    V = fmap.transform(held.s) @ res.w
    V2 = (fmap.transform(held.s2) @ res.w) * (~held.done)
    return float(np.mean(np.abs(V - held.r - dom.gamma * V2)))


# ============================================================================ rollouts
def rollouts(dom, policies, rng: np.random.Generator | None = None, spread: float = 0.0,
             n_starts: int = 1) -> np.ndarray:
    """Mean total reward of each policy over ``n_starts`` test episodes (the domain's test
    protocol; with ``spread`` > 0 the starts are the domain's with ``test_spread=spread``, drawn
    from ``rng``).  Uses the simulator."""
    from hswarm.lab.lockstep import stacked

    pols = [p for p in policies for _ in range(int(n_starts))]
    ctrl = stacked(pols, dom)
    n, T = len(pols), dom.test_max_steps
    if spread > 0:
        if not hasattr(dom, "test_spread"):
            raise ValueError(f"{dom.name} has no random test starts (test_spread): "
                             "use --rollout-spread 0")
        old = dom.test_spread
        dom.test_spread = float(spread)
        try:
            S = dom.test_start(rng, n)
        finally:
            dom.test_spread = old
    else:
        S = dom.test_start(None, n)
    total = np.zeros(n)
    rows = np.arange(n)
    for _ in range(T):
        if rows.size == 0:
            break
        S2, r, term = dom.step(S, ctrl.actions(S, rows), rng=rng)  # rng: domain noise
        total[rows] += r
        rows, S = rows[~term], S2[~term]
    return total.reshape(len(policies), int(n_starts)).mean(axis=1)


# ============================================================================ one grid point
def _evaluate(task: dict) -> dict:
    """Score one (data set, fold or 'all', ψ, ψ_faces) point; never raises on an LP failure."""
    from hswarm import lp

    t0 = time.perf_counter()
    dom = paper.make_domain(task["domain"], task["overrides"], task["base_preset"])
    s = paper.settings(task["domain"], task["method"], task["overrides"], task["base_preset"])
    samples = tuning_samples(dom, task["episodes"], task["seed"], task["dataset"])
    out = {k: task[k] for k in ("stage", "dataset", "fold", "psi", "psi_faces")}
    try:
        if task["criterion"] == "heldout":
            fl = folds(samples, task["folds"], np.random.default_rng(
                tuning_seed(task["seed"], task["episodes"], task["dataset"]).spawn(1)[0]))
            held_idx = fl[task["fold"]]
            train_idx = np.setdiff1d(np.arange(len(samples)), held_idx)
            train, held = samples.subset(train_idx), samples.subset(held_idx)
            if task["psi_faces"] is None:  # V's residual (ralp; h-ralp's first stage)
                score = heldout_v(dom, s, train, held, task["psi"])
            else:
                score = heldout_faces(dom, s, train, held, task["psi"], task["psi_faces"])
        else:
            s2 = dict(s, psi=task["psi"])
            if task["method"] != "ralp":
                s2["psi_faces"] = task["psi_faces"]
            policy, _ = paper.train(dom, task["method"], samples, s2)
            rng = np.random.default_rng(validation_seed(task["seed"], task["episodes"],
                                                        task["dataset"]))
            score = -float(rollouts(dom, [policy], rng, task["spread"], task["n_starts"])[0])
        out.update(score=score, status="ok")
    except (lp.LPError, ValueError) as exc:
        out.update(score=math.inf, status=type(exc).__name__,
                   error=str(exc).splitlines()[0][:200])
    out["seconds"] = time.perf_counter() - t0
    return out


def _run_tasks(tasks: list[dict], jobs: int, label: str, quiet: bool) -> list[dict]:
    t0 = time.perf_counter()
    results: list[dict] = []

    def report(r):
        results.append(r)
        if not quiet:
            extra = "" if r["status"] == "ok" else f" {r['status']}"
            pf = "-" if r["psi_faces"] is None else f"{r['psi_faces']:g}"
            print(f"[tune {label}] {len(results)}/{len(tasks)} psi={r['psi']:g} psi_faces={pf}"
                  f" set {r['dataset']} fold {r['fold']}: score {r['score']:.6g}{extra} "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    if jobs <= 1:
        for t in tasks:
            report(_evaluate(t))
    else:
        import multiprocessing as mp

        for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(k, "1")
        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
            for r in pool.map(_evaluate, tasks):
                report(r)
    return results


def _table(results: list[dict], key: str) -> list[dict]:
    """Per grid value: the mean score over data sets and folds (+inf if any point failed)."""
    vals = sorted({r[key] for r in results}, key=lambda v: (v is None, v))
    out = []
    for v in vals:
        rs = [r for r in results if r[key] == v]
        sc = [r["score"] for r in rs]
        out.append({key: v, "score": float(np.mean(sc)) if all(map(math.isfinite, sc))
                    else math.inf, "n": len(rs),
                    "failures": int(sum(r["status"] != "ok" for r in rs))})
    return out


# ============================================================================ the tuning
def tune(domain: str, method: str, *, criterion: str = "heldout", episodes: int = 200,
         datasets: int = 3, k: int = 5, seed: int = 0, psi_grid=None, psi_faces_grid=None,
         spread: float = 0.0, n_starts: int = 1, jobs: int = 1, overrides=None,
         base_preset: str = "paper", quiet: bool = False) -> dict:
    """Cross-validate ψ (and ψ_faces for h-ralp); returns the record (see the module doc)."""

    key = paper.domain_key(domain)
    if method not in ("ralp", "h-ralp"):
        raise ValueError(f"method {method!r} has no ψ: choose ralp or h-ralp")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion {criterion!r}: choose one of {CRITERIA}")
    if datasets < 1:
        raise ValueError("--datasets: need >= 1 data set")
    psi_grid = [float(x) for x in (psi_grid or DEFAULT_GRID[key])]
    face_grid = sorted({float(x) for x in (psi_faces_grid or DEFAULT_FACE_GRID[key])}
                       | set(psi_grid))
    overrides = dict(overrides or {})
    base = {"domain": key, "method": method, "criterion": criterion, "episodes": int(episodes),
            "seed": int(seed), "folds": int(k), "overrides": overrides,
            "base_preset": base_preset, "spread": float(spread), "n_starts": int(n_starts)}
    splits = list(range(k)) if criterion == "heldout" else ["all"]
    t0 = time.perf_counter()
    # stage 1: ψ (V)
    stage1 = [dict(base, stage="psi", dataset=t, fold=f, psi=p,
                   psi_faces=None if (criterion == "heldout" or method == "ralp") else p)
              for p in psi_grid for t in range(datasets) for f in splits]
    res1 = _run_tasks(stage1, jobs, f"{key} {method} psi", quiet)
    table1 = _table(res1, "psi")
    psi = argmin(table1, "psi")
    record: dict[str, Any] = {
        "domain": key, "method": method, "criterion": criterion,
        "uses_simulator": criterion == "rollout",
        "episodes": int(episodes), "datasets": int(datasets),
        "folds": int(k) if criterion == "heldout" else None, "seed": int(seed),
        "seeds": f"tuning data set t: SeedSequence([{seed}, {episodes}, t], spawn_key="
                 f"({TUNE_KEY},)); folds: its first spawned child; validation rollouts: "
                 f"spawn_key=({TUNE_KEY}, 1). Sweep seeds: SeedSequence([seed, e, r]) and "
                 "its child with spawn key (0,): disjoint",
        "base_preset": base_preset, "overrides": overrides,
        "rollout_spread": float(spread), "rollout_starts": int(n_starts),
        "grid": {"psi": psi_grid}, "scores": {"psi": table1}, "points": {"psi": res1},
        "chosen": {"psi": psi},
    }
    if method == "h-ralp":  # stage 2: ψ_faces with ψ fixed
        stage2 = [dict(base, stage="psi_faces", dataset=t, fold=f, psi=psi, psi_faces=pf)
                  for pf in face_grid for t in range(datasets) for f in splits]
        res2 = _run_tasks(stage2, jobs, f"{key} {method} psi_faces", quiet)
        table2 = _table(res2, "psi_faces")
        record["grid"]["psi_faces"] = face_grid
        record["scores"]["psi_faces"] = table2
        record["points"]["psi_faces"] = res2
        record["chosen"]["psi_faces"] = argmin(table2, "psi_faces")
    record["seconds"] = time.perf_counter() - t0
    record["jobs"] = int(jobs)
    return record


# ============================================================================ CLI
def _floats(text: str) -> list[float]:
    def one(x: str) -> float:
        base, _, power = x.strip().partition("**")
        return float(base) ** float(power) if power else float(base)

    try:
        vals = [one(x) for x in text.split(",") if x.strip()]
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"{text!r}: give numbers separated by commas, e.g. "
                                         "10,100,1e3 (10**1.5 allowed)") from None
    if not vals or any(not (math.isfinite(v) and v > 0) for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: every ψ must be a finite number > 0")
    return vals


def configure(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("domain", help="pendulum, double_integrator or bicycle")
    p.add_argument("method", help="ralp or h-ralp")
    p.add_argument("--criterion", choices=CRITERIA, default="heldout",
                   help="heldout: held-out constraint residual (samples only, default); "
                        "rollout: validation rollouts (uses the simulator)")
    p.add_argument("--episodes", type=int, default=200,
                   help="training episodes per tuning data set (default 200)")
    p.add_argument("--datasets", type=int, default=3, help="tuning data sets (default 3)")
    p.add_argument("--folds", type=int, default=5, help="K of K-fold (heldout; default 5)")
    p.add_argument("--seed", type=int, default=0, help="tuning seed (default 0)")
    p.add_argument("--psi", type=_floats, default=None, help="ψ grid for V (comma-separated)")
    p.add_argument("--psi-faces", type=_floats, default=None,
                   help="ψ_faces grid (h-ralp; the ψ grid is added)")
    p.add_argument("--rollout-spread", type=float, default=0.0,
                   help="rollout: random test starts ±spread from the validation seed "
                        "(domains with test_spread; default 0: the test start)")
    p.add_argument("--rollout-starts", type=int, default=1,
                   help="rollout: test episodes per policy (default 1)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="as hswarm experiment --set (applied under the 'paper' preset)")
    p.add_argument("--out", type=Path, default=None,
                   help="record path (default results/tuning/<domain>-<method>[-rollout].json)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def main(args: argparse.Namespace) -> int:
    from hswarm.lab.experiment import parse_set

    try:
        key = paper.domain_key(args.domain)
        if args.episodes < 1 or args.folds < 2 or args.jobs < 1 or args.rollout_starts < 1:
            raise ValueError("--episodes, --jobs, --rollout-starts need >= 1, --folds >= 2")
        rec = tune(key, args.method, criterion=args.criterion, episodes=args.episodes,
                   datasets=args.datasets, k=args.folds, seed=args.seed, psi_grid=args.psi,
                   psi_faces_grid=args.psi_faces, spread=args.rollout_spread,
                   n_starts=args.rollout_starts, jobs=args.jobs,
                   overrides=parse_set(args.overrides), quiet=args.quiet)
    except ValueError as exc:
        print(f"hswarm tune: {exc}", file=sys.stderr)
        return 2
    rec["command"] = ["hswarm", "tune", *sys.argv[2:]] if sys.argv[1:2] == ["tune"] else None
    suffix = "" if args.criterion == "heldout" else f"-{args.criterion}"
    out = args.out or Path("results") / "tuning" / f"{key}-{args.method}{suffix}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(jsonable(rec), indent=1) + "\n")
    for stage, table in rec["scores"].items():
        print(f"{key} {args.method} ({args.criterion}) {stage}:")
        for row in table:
            mark = "  <- chosen" if row[stage] == rec["chosen"][stage] else ""
            print(f"  {stage}={row[stage]:<10.6g} score {row['score']:.6g}"
                  f"{' (' + str(row['failures']) + ' failed)' if row['failures'] else ''}{mark}")
    print(f"chosen: {rec['chosen']}  ({rec['seconds']:.0f} s) -> {out}")
    return 0


# ======================================================================= H-RALP vs RALP per bit
def per_dimension(domain: str, episodes: int, run: int, *, seed: int = 0, preset: str = "paper",
                  overrides=None, max_states: int = 2000) -> dict:
    """Where H-RALP's decision departs from RALP's, per dimension, on the sweep's samples of
    (seed, episodes, run): both learn from those samples with the same V (H-RALP's first LP is
    RALP with the same ψ and feature map), so the only difference is the faces.

    On the sampled states ``s_j`` (at most ``max_states``, evenly spaced), with
    ``q(s, a) = r(s, a) + γ V(s'(s, a))`` from the model and RALP's V (RALP's own criterion):
    ``a_R = argmax_a q`` (RALP's decision), ``a_H`` = H-RALP's bits.  Per dimension i:
    ``differs[i]`` = fraction of states with ``bit_i(a_H) != bit_i(a_R)``; ``loss_alone[i]`` =
    mean ``q(a_R) − q(a_R with bit i set to H-RALP's)`` (the value lost by that bit alone).
    ``loss`` = mean ``q(a_R) − q(a_H)``; ``gap_faces[i]`` = mean over states of the H-RALP
    face value of the chosen face minus the exact face maximum ``max_{a: bit i = b} q(s, a)``.
    """
    from hswarm import alp
    from hswarm.policy import VModelPolicy

    key = paper.domain_key(domain)
    dom = paper.make_domain(key, overrides, preset)
    s = paper.settings(key, "h-ralp", overrides, preset)
    samples = paper.collect(dom, episodes, seed, run)
    fmap = paper.feature_map(s).fit(samples.s)
    v_fmap = None  # sigma_v: V in its own RBF width (paper.train_h_ralp)
    if s.get("sigma_v") is not None and float(s["sigma_v"]) != float(s["sigma"]):
        v_fmap = paper.feature_map(dict(s, sigma=float(s["sigma_v"]))).fit(samples.s)
    res = alp.h_ralp(samples, fmap, dom.code, dom.gamma, float(s["psi"]),
                     psi_faces=None if s["psi_faces"] is None else float(s["psi_faces"]),
                     v_fmap=v_fmap, options=paper.lp_options(s, "h-ralp"))
    wv, vf = res.v_result.w, v_fmap or fmap
    vpol = VModelPolicy(vf, dom.code, wv, paper.TerminalAwareModel(dom, vf, wv, dom.gamma),
                        dom.gamma)
    idx = np.unique(np.linspace(0, len(samples) - 1, min(max_states, len(samples))).astype(int))
    S = samples.s[idx]
    A, d = dom.code.n_actions, dom.code.d
    Q = np.empty((S.shape[0], A))
    for lo in range(0, S.shape[0], 64):
        blk = S[lo:lo + 64]
        m = blk.shape[0]
        Q[lo:lo + m] = vpol._scores(np.repeat(blk, A, axis=0),
                                    np.tile(vpol.U, (m, 1))).reshape(m, A)
    bits_all = dom.code.bits_of(np.arange(A))  # (A, d)
    aR = Q.argmax(axis=1)
    bR = bits_all[aR]
    bH = res.policy.select_batch(S).astype(bits_all.dtype)
    aH = dom.code.vertex_of(bH)
    rows = np.arange(S.shape[0])
    qR = Q[rows, aR]
    Hval = np.einsum("nk,dxk->ndx", fmap.transform(S), res.W)  # (n, d, 2)
    differs, loss_alone, gap = [], [], []
    for i in range(d):
        b = bR.copy()
        b[:, i] = bH[:, i]
        differs.append(float(np.mean(bH[:, i] != bR[:, i])))
        loss_alone.append(float(np.mean(qR - Q[rows, dom.code.vertex_of(b)])))
        face_max = np.stack([Q[:, bits_all[:, i] == x].max(axis=1) for x in (0, 1)], axis=1)
        gap.append(float(np.mean(Hval[rows, i, bH[:, i]] - face_max[rows, bH[:, i]])))
    return {
        "domain": key, "episodes": int(episodes), "run": int(run), "seed": int(seed),
        "preset": preset, "psi": float(s["psi"]),
        "psi_faces": float(s["psi_faces"] if s["psi_faces"] is not None else s["psi"]),
        "n_states": int(S.shape[0]), "differs": differs, "loss_alone": loss_alone,
        "gap_faces": gap, "loss": float(np.mean(qR - Q[rows, aH])),
        "same_action": float(np.mean(aH == aR)),
        "q_spread": float(np.mean(qR - Q.min(axis=1))),
    }
