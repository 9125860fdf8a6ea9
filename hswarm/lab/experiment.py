"""Reproduce the paper's Figure 2 for one domain: total reward vs training episodes, per method.

Each run draws fresh random training episodes (seeded by ``--seed``, the number of episodes and
the run index, not by the method, so all methods learn from the same samples), trains with the
paper's §6 settings (``hswarm.lab.paper``; ``--preset``/``--set`` change them) and tests the
controller with §6's protocol (pendulum up to 3 000 steps from (0, 0); double integrator 200
steps from (1, 0); bicycle up to 30 000 steps from upright).

Writes to ``--out``: ``runs.csv`` (one row per run, appended as runs complete), ``summary.csv``
(mean, 95% CI, fraction reaching the step limit), ``figure.png`` (Figure-2 style) and
``meta.json`` (versions, settings, seeds, wall time).  An interrupted sweep resumes where it
stopped: finished rows are kept and trained policies are cached until their test is written.
Results are deterministic for a seed, whatever ``--jobs`` and ``--chunk``.

  hswarm experiment bicycle --episodes 10,20,50,100,200,500,1000 --runs 100 --jobs 2 \\
      --out results/bicycle
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import pickle
import platform
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hswarm.jsonutil import jsonable
from hswarm.lab import paper
from hswarm.lab.progress import Progress

COLUMNS = ("method", "episodes", "run", "seed", "total_reward", "steps", "balanced",
           "train_seconds", "lp_seconds", "status", "n_samples")
TIMING_COLUMNS = ("train_seconds", "lp_seconds")
QUICK = {"runs": 4, "episodes": (10, 20)}
DEFAULT_METHODS = ("h-alp", "h-ralp", "ralp", "pl-2011", "random-weights", "uniform")
# Runs per work unit (--chunk): each unit trains them at every episode count and tests them in one
# lock-step batch (10 runs x 7 counts = 70 controllers); small enough that two workers share the
# last units of a sweep evenly.
CHUNK = 10
PAPER_CLAIMS = {
    "pendulum": "all controllers perform well; H-RALP close to RALP; regularisation helps "
                "(Figure 2a: H-RALP/RALP near the 3 000 maximum)",
    "double_integrator": "penalty for not using the model is very modest (Figure 2b: "
                         "H-ALP/H-RALP/RALP within a few units of each other, -15 to -20)",
    "bicycle": "H-ALP and H-RALP almost always balance for 30 000 steps with as little as 50 "
               "training episodes; RALP infeasible (65 536 actions)",
    "chain": "not in the paper (issue 15): how close H gets to the LQ optimum with 2^(8N) "
             "actions, one agent per actuator",
}
# Methods by default where the default set does not apply (chain: no exhaustive RALP over
# 2^(8N) actions, no P&L-2011 features for it).
DOMAIN_METHODS = {"chain": ("h-alp", "h-ralp", "h-alp-refine", "random-weights", "uniform")}


# ============================================================================ configuration
def parse_episodes(text: str) -> tuple[int, ...]:
    """``"10,20,50"`` -> ``(10, 20, 50)``; positive integers, no duplicates."""
    try:
        vals = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--episodes {text!r} is invalid: give positive integers separated by commas, "
            "e.g. 10,20,50"
        ) from None
    if not vals or any(v < 1 for v in vals) or len(set(vals)) != len(vals):
        raise argparse.ArgumentTypeError(
            f"--episodes {text!r} is invalid: give distinct positive integers, e.g. 10,20,50"
        )
    return tuple(sorted(vals))


def parse_methods(text: str) -> tuple[str, ...]:
    vals = [x.strip() for x in str(text).split(",") if x.strip()]
    bad = [v for v in vals if not paper.known_method(v)]
    if bad or not vals:
        raise argparse.ArgumentTypeError(
            f"--methods {text!r}: unknown method(s) {bad}; choose from {sorted(paper.METHODS)}"
        )
    return tuple(dict.fromkeys(vals))


def parse_value(text: str) -> Any:
    """``--set`` values: JSON (numbers, true/false/null, lists) or a bare string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        low = text.strip().lower()
        if low in ("none", "null"):
            return None
        if low in ("true", "false"):
            return low == "true"
        return text


def parse_set(items: Iterable[str]) -> dict[str, Any]:
    out = {}
    for item in items or ():
        key, eq, val = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"--set {item!r} is invalid: write key=value, e.g. sigma=5")
        out[key.strip()] = parse_value(val.strip())
    return out


def configure(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("domain", help=f"one of {sorted(paper.PAPER)}")
    p.add_argument("--methods", type=parse_methods, default=None,
                   help=f"comma-separated, from {sorted(paper.METHODS)} (default: "
                        f"{','.join(DEFAULT_METHODS)})")
    p.add_argument("--episodes", type=parse_episodes, default=None,
                   help="training-episode counts (default 10,20,50,100,200,500,1000)")
    p.add_argument("--runs", type=int, default=None, help="runs per point (default 100)")
    p.add_argument("--seed", type=int, default=0, help="sweep seed (default 0)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--chunk", type=int, default=CHUNK,
                   help="runs per work unit: a unit trains this many runs of one method at "
                        "every episode count and tests them all together in lock-step "
                        f"(default {CHUNK})")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default results/<domain>, quick: results/quick/...)")
    p.add_argument("--preset", choices=paper.PRESETS, default="paper",
                   help="'paper' (default: stated settings + the choices that reproduce the "
                        "paper) or 'literal' (stated settings only)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting: a domain parameter (start_spread=0.01), a method "
                        "setting for all methods (sigma=5) or for one (h-ralp.psi=1); repeatable")
    p.add_argument("--quick", action="store_true",
                   help=f"{QUICK['runs']} runs at {QUICK['episodes']} episodes (< 3 min)")
    p.add_argument("--no-figure", action="store_true", help="skip figure.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: rewrite summary, figure and meta from runs.csv")
    p.add_argument("--list-settings", action="store_true",
                   help="print the resolved settings and exit")


@dataclass
class Config:
    domain: str
    methods: tuple[str, ...]
    episodes: tuple[int, ...]
    runs: int
    seed: int
    preset: str
    overrides: dict[str, Any]

    def identity(self) -> dict:
        """What must match for an output directory to be resumed."""
        return {"domain": self.domain, "seed": self.seed, "preset": self.preset,
                "overrides": self.overrides}


# ============================================================================ work units
def _cache_path(out: Path, method: str, episodes: int, run: int) -> Path:
    return out / "cache" / f"{method}-e{episodes}-r{run}.pkl"


def _fallback_policy(dom, method: str, samples, s):
    """What a failed LP leaves: zero weights (an H policy picks vertex 0; a V+model policy
    picks the best immediate reward)."""
    from hswarm.policy import HPolicy, VModelPolicy

    fmap = paper.feature_map(s).fit(samples.s)
    if method in paper.MODEL_METHODS:
        w = np.zeros(fmap.k)
        return VModelPolicy(fmap, dom.code, w, paper.TerminalAwareModel(dom, fmap, w, dom.gamma),
                            dom.gamma)
    return HPolicy(fmap, dom.code, np.zeros((dom.code.d, 2, fmap.k)))


# An LP that fails with one solver is retried with the other (same LP, other algorithm).
RETRY_BACKEND = {"highs": "clarabel", "clarabel": "highs"}


def train_one(cfg: Config, method: str, episodes: int, run: int, out: Path | None = None):
    """``(policy, info)`` of one run, from the cache if a previous session trained it."""
    from hswarm import lp

    path = None if out is None else _cache_path(out, method, episodes, run)
    if path is not None and path.exists():
        try:
            with open(path, "rb") as fh:
                return pickle.load(fh)
        except (OSError, pickle.UnpicklingError, EOFError):
            path.unlink(missing_ok=True)  # a cache file cut short by the interruption
    dom = paper.make_domain(cfg.domain, cfg.overrides, cfg.preset)
    s = paper.settings(cfg.domain, method, cfg.overrides, cfg.preset)
    samples = paper.collect(dom, episodes, cfg.seed, run)
    t0 = time.perf_counter()
    try:
        policy, info = paper.train(dom, method, samples, s,
                                   paper.train_rng(cfg.seed, episodes, run))
        info = dict(info, status="ok")
    except (lp.LPError, ValueError) as exc:
        policy, info = None, {"train_seconds": time.perf_counter() - t0,
                              "lp_seconds": float("nan"), "status": type(exc).__name__,
                              "error": str(exc).splitlines()[0][:300]}
        other = RETRY_BACKEND.get(s.get("backend")) if isinstance(exc, lp.LPError) else None
        if other is not None and method in paper.LP_METHODS:
            # the same LP with the other solver (issue 16: no LP failure left uncounted): a
            # success is status "ok-<backend>" (counted as lp_retried in summary.csv)
            try:
                policy, info2 = paper.train(dom, method, samples, dict(s, backend=other),
                                            paper.train_rng(cfg.seed, episodes, run))
                info = dict(info2, status=f"ok-{other}", first_error=info["error"],
                            train_seconds=time.perf_counter() - t0)
            except (lp.LPError, ValueError) as exc2:
                info["error_" + other] = str(exc2).splitlines()[0][:300]
        if policy is None:
            policy = _fallback_policy(dom, method, samples, s)
    info.setdefault("n_samples", len(samples))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump((policy, info), fh)
        os.replace(tmp, path)
    return policy, info


_EVENTS = None  # progress queue of a worker process


def _init_worker(queue) -> None:
    global _EVENTS
    _EVENTS = queue


TEST_KEY = 0x74657374  # "test": spawn key of the test randomness (noise, random test starts)


def test_seed(seed: int, episodes: int, run: int) -> np.random.SeedSequence:
    """The randomness of run ``run``'s test (domain noise, random test starts): method-
    independent (all methods of a run meet the same starts and noise) and disjoint from the
    training data (spawn key TEST_KEY) and from ``hswarm tune``'s seeds (TUNE_KEY)."""
    return np.random.SeedSequence([int(seed), int(episodes), int(run)], spawn_key=(TEST_KEY,))


class RowGenerators:
    """A Generator-like ``uniform`` drawing row i of every batch from run i's own generator,
    so a run's test noise does not depend on which runs share its lock-step batch."""

    def __init__(self, gens: Sequence[np.random.Generator]):
        self.gens = list(gens)
        self.rows = np.arange(len(self.gens))

    def uniform(self, low=0.0, high=1.0, size=None):
        size = (size,) if isinstance(size, int) else tuple(size)
        if size[0] != self.rows.size:
            raise ValueError(f"RowGenerators: {size[0]} rows drawn, {self.rows.size} live")
        return np.stack([self.gens[i].uniform(low, high, size[1:]) for i in self.rows])


def needs_test_rng(dom) -> bool:
    """Whether the domain's test draws random numbers (noise or random test starts)."""
    return getattr(dom, "noise", 0) > 0 or getattr(dom, "test_spread", 0) > 0


def evaluate_random(dom, policies: Sequence, gens: Sequence[np.random.Generator]) -> dict:
    """As ``lockstep.evaluate_many`` with randomness: run i's test start and step noise come
    from ``gens[i]`` (``RowGenerators``), so rows are deterministic whatever the batch."""
    from hswarm.lab.lockstep import stacked

    ctrl = stacked(list(policies), dom)
    n, T = len(policies), dom.test_max_steps
    rg = RowGenerators(gens)
    S = dom.test_start(rg, n)
    total, steps = np.zeros(n), np.zeros(n, dtype=np.int64)
    terminated = np.zeros(n, dtype=bool)
    rows = np.arange(n)
    for _ in range(T):
        if rows.size == 0:
            break
        rg.rows = rows
        S2, r, term = dom.step(S, ctrl.actions(S, rows), rng=rg)
        total[rows] += r
        steps[rows] += 1
        if term.any():
            terminated[rows[term]] = True
        rows, S = rows[~term], S2[~term]
    return {"total_reward": total, "steps": steps, "balanced": ~terminated & (steps == T)}


def run_unit(cfg: Config, method: str, items: Sequence[tuple[int, int]],
             out: Path | None = None) -> list[dict]:
    """Train the runs ``items`` = ``(episodes, run)`` pairs of ``method``, test them together in
    lock-step, return their rows.  A run's row does not depend on which runs share its batch
    (every lock-step operation is row-wise, ``hswarm.lab.lockstep``), so one batch may mix
    episode counts: the per-step cost of a lock-step test is mostly fixed numpy overhead, paid
    once for the whole unit instead of once per episode count."""
    from hswarm.lab.lockstep import evaluate_many

    items = [(int(e), int(r)) for e, r in items]
    trained = []
    for episodes, run in items:
        trained.append(train_one(cfg, method, episodes, run, out))
        if _EVENTS is not None:
            _EVENTS.put(("trained", method, episodes, run))
    dom = paper.make_domain(cfg.domain, cfg.overrides, cfg.preset)
    if needs_test_rng(dom):  # noise (bicycle noise=0.02) or random test starts (test_spread)
        res = evaluate_random(dom, [p for p, _ in trained],
                              [np.random.default_rng(test_seed(cfg.seed, e, r))
                               for e, r in items])
    else:
        res = evaluate_many(dom, [p for p, _ in trained])
    rows = []
    for i, ((episodes, run), (_, info)) in enumerate(zip(items, trained)):
        rows.append({
            "method": method, "episodes": int(episodes), "run": int(run), "seed": cfg.seed,
            "total_reward": float(res["total_reward"][i]), "steps": int(res["steps"][i]),
            "balanced": int(bool(res["balanced"][i])),
            "train_seconds": float(info.get("train_seconds", float("nan"))),
            "lp_seconds": float(info.get("lp_seconds", float("nan"))),
            "status": info.get("status", "ok"), "n_samples": int(info.get("n_samples", 0)),
        })
    return rows


# ============================================================================ runs.csv
def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else "nan"
    return str(v)


def rows_to_csv(rows: Iterable[dict], header: bool) -> str:
    buf = io.StringIO()
    if header:
        buf.write(",".join(COLUMNS) + "\n")
    for r in rows:
        buf.write(",".join(_fmt(r[c]) for c in COLUMNS) + "\n")
    return buf.getvalue()


def _typed(row: dict) -> dict:
    out = dict(row)
    for c in ("episodes", "run", "seed", "steps", "balanced", "n_samples"):
        out[c] = int(out[c])
    for c in ("total_reward", "train_seconds", "lp_seconds"):
        out[c] = float(out[c])
    return out


def read_runs(path: Path) -> list[dict]:
    """Rows of a runs.csv; a last line cut short by an interruption is dropped (and removed)."""
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        path.write_text(text)
    lines = text.splitlines()
    if not lines:
        return []
    if tuple(lines[0].split(",")) != COLUMNS:
        raise ValueError(f"{path} is not a runs.csv of this version (header {lines[0]!r})")
    return [_typed(r) for r in csv.DictReader(io.StringIO(text))]


def append_rows(path: Path, rows: list[dict]) -> None:
    new = not path.exists() or path.stat().st_size == 0
    with open(path, "a") as fh:
        fh.write(rows_to_csv(rows, header=new))
        fh.flush()
        os.fsync(fh.fileno())


def sort_key(methods: Sequence[str]):
    order = {m: i for i, m in enumerate(methods)}
    return lambda r: (order.get(r["method"], len(order)), r["method"], r["episodes"], r["run"])


# ============================================================================ summary, figure
def summarise(rows: list[dict], methods: Sequence[str], max_steps: int) -> list[dict]:
    """Per (method, episodes): mean, 95% CI (Student t), fraction reaching the step limit."""
    from scipy import stats

    out = []
    cells: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        cells.setdefault((r["method"], r["episodes"]), []).append(r)
    key = sort_key(methods)
    for (m, e), rs in sorted(cells.items(), key=lambda kv: key(kv[1][0])):
        x = np.array([r["total_reward"] for r in rs])
        n = x.size
        sd = float(x.std(ddof=1)) if n > 1 else float("nan")
        half = float(stats.t.ppf(0.975, n - 1) * sd / np.sqrt(n)) if n > 1 else float("nan")
        lp_s = np.array([r["lp_seconds"] for r in rs])
        out.append({
            "method": m, "episodes": e, "n": n, "mean": float(x.mean()), "sd": sd,
            "ci95": half, "ci_low": float(x.mean()) - half, "ci_high": float(x.mean()) + half,
            "frac_limit": float(np.mean([r["steps"] >= max_steps for r in rs])),
            "frac_balanced": float(np.mean([r["balanced"] for r in rs])),
            "mean_steps": float(np.mean([r["steps"] for r in rs])),
            # failed with both solvers (the fallback policy was tested) / solved by the other
            "lp_failures": int(sum(not r["status"].startswith("ok") for r in rs)),
            "lp_retried": int(sum(r["status"].startswith("ok-") for r in rs)),
            "mean_train_seconds": float(np.mean([r["train_seconds"] for r in rs])),
            "mean_lp_seconds": float(np.nanmean(lp_s)) if np.isfinite(lp_s).any() else math.nan,
        })
    return out


def write_summary(path: Path, summary: list[dict], infeasible: dict) -> None:
    cols = ["method", "episodes", "n", "mean", "sd", "ci95", "ci_low", "ci_high", "frac_limit",
            "frac_balanced", "mean_steps", "lp_failures", "lp_retried", "mean_train_seconds",
            "mean_lp_seconds", "note"]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for s in summary:
            w.writerow([_fmt(s.get(c, "")) if c != "note" else "" for c in cols])
        for m, info in infeasible.items():
            w.writerow([m, "", 0] + [""] * (len(cols) - 4) + [
                f"infeasible: {info['seconds_per_decision']:.3g} s per decision over "
                f"{info['n_actions']} actions"])


def lqr_reference(dom) -> dict:
    """The discounted LQR optimum of the double integrator for the same time discretisation
    (exact zero-order hold, dt, γ, cost p² + a²), tested like the learned controllers:
    200 steps from (1, 0), undiscounted total reward (= −cost)."""
    from scipy.linalg import solve_discrete_are

    g = dom.gamma
    A, B = np.asarray(dom.A, float), np.array([[dom.dt**2 / 2], [dom.dt]])
    Q, R = np.diag([1.0, 0.0]), np.array([[1.0]])
    # Σ γ^t (xᵀQx + uᵀRu) is the undiscounted problem of (√γ A, √γ B)
    P = solve_discrete_are(np.sqrt(g) * A, np.sqrt(g) * B, Q, R)
    K = np.linalg.solve(R + g * B.T @ P @ B, g * B.T @ P @ A)
    x = np.array(dom.test_start(None, 1)[0], float)
    x0 = x.copy()
    cost = 0.0
    for _ in range(dom.test_max_steps):
        u = float(-(K @ x)[0])
        cost += x[0] ** 2 + u**2
        x = A @ x + B[:, 0] * u
    return {"K": K[0].tolist(), "V_star_start": float(x0 @ P @ x0),
            "total_reward": -cost, "steps": dom.test_max_steps}


def reference_lines(domain: str, dom) -> list[tuple[float, str]]:
    if domain == "double_integrator":
        ref = lqr_reference(dom)
        return [(ref["total_reward"], f"LQR optimum ({ref['total_reward']:.2f})")]
    if domain == "pendulum":
        return [(float(dom.test_max_steps), f"maximum ({dom.test_max_steps})")]
    if domain == "bicycle":
        return [(float(dom.test_max_steps), f"maximum ({dom.test_max_steps})")]
    if domain == "chain":
        ref = dom.lqr()
        return [(ref["total_reward"], f"LQR optimum ({ref['total_reward']:.2f})"),
                (ref["total_reward_quantised"],
                 f"LQR quantised to 256 levels ({ref['total_reward_quantised']:.2f})")]
    return []


LABELS = {"h-alp": "H-ALP", "h-ralp": "H-RALP", "ralp": "RALP", "pl-2011": "P&L-2011",
          "random-weights": "random weights", "uniform": "uniform random",
          "h-alp-ens3": "H-ALP ens×3", "h-ralp-ens3": "H-RALP ens×3"}


def plot(path: Path, domain: str, summary: list[dict], methods: Sequence[str], refs,
         infeasible: dict, title: str) -> None:
    """Figure 2 style: mean ± 95% CI of the total reward vs training episodes per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    for m in methods:
        pts = [s for s in summary if s["method"] == m]
        if not pts:
            continue
        x = np.array([s["episodes"] for s in pts])
        y = np.array([s["mean"] for s in pts])
        h = np.nan_to_num(np.array([s["ci95"] for s in pts]))
        line, = ax.plot(x, y, marker="o", ms=3.5, label=LABELS.get(m, m))
        ax.fill_between(x, y - h, y + h, alpha=0.2, color=line.get_color())
    for y, lab in refs:
        ax.axhline(y, ls="--", lw=1, color="0.3")
        ax.annotate(lab, (0.98, y), xycoords=("axes fraction", "data"), ha="right", va="top",
                    fontsize=8, color="0.3")
    for m, info in infeasible.items():
        ax.annotate(f"{LABELS.get(m, m)}: infeasible, {info['seconds_per_decision']:.2g} s per "
                    f"decision over {info['n_actions']} actions", (0.02, 0.03),
                    xycoords="axes fraction", fontsize=8, color="0.3")
    ax.set_xlabel("Number of training episodes")
    ax.set_ylabel("Total accumulated reward")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ============================================================================ infeasible
def decision_cost(cfg: Config, method: str, reps: int = 3) -> dict:
    """Measured seconds of one exhaustive decision of ``method`` (trained on 50 episodes)."""
    from hswarm.policy import VModelPolicy

    dom = paper.make_domain(cfg.domain, cfg.overrides, cfg.preset)
    s = dict(paper.settings(cfg.domain, method, cfg.overrides, cfg.preset))
    samples = paper.collect(dom, 50, cfg.seed, 0)
    policy, info = paper.train(dom, method, samples, s, paper.train_rng(cfg.seed, 50, 0))
    if not isinstance(policy, VModelPolicy):
        raise TypeError(f"{method}: no exhaustive decision to time")
    state = dom.test_start(None, 1)[0]
    policy.select(state)  # warm-up
    t0 = time.perf_counter()
    for _ in range(reps):
        policy.select(state)
    sec = (time.perf_counter() - t0) / reps
    return {"n_actions": dom.code.n_actions, "seconds_per_decision": sec,
            "train_seconds": info["train_seconds"], "test_max_steps": dom.test_max_steps,
            "reason": paper.infeasible_reason(dom, method, s)}


# ============================================================================ meta
def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("hswarm", "numpy", "scipy", "highspy", "clarabel", "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    try:
        out["git_commit"] = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).resolve().parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = None
    return out


# ============================================================================ the sweep
def resolve(args: argparse.Namespace) -> tuple[Config, Path]:
    domain = paper.domain_key(args.domain)
    methods = args.methods or DOMAIN_METHODS.get(domain, DEFAULT_METHODS)
    episodes = args.episodes or (QUICK["episodes"] if args.quick else paper.EPISODES)
    runs = args.runs if args.runs is not None else (QUICK["runs"] if args.quick else paper.RUNS)
    if runs < 1:
        raise ValueError(f"--runs {runs} is invalid: need >= 1")
    if args.jobs < 1 or args.chunk < 1:
        raise ValueError("--jobs and --chunk need values >= 1")
    overrides = parse_set(args.overrides)
    cfg = Config(domain, tuple(methods), tuple(episodes), int(runs), int(args.seed),
                 args.preset, overrides)
    for m in cfg.methods:  # validate every override against every method now
        s = paper.settings(domain, m, overrides, args.preset)
        if m in paper.LP_METHODS:  # LP option values too (a bad one would fail every run)
            paper.lp_options(s, m)
    paper.make_domain(domain, overrides, args.preset)
    out = args.out or (Path("results") / ("quick" if args.quick else "") / domain)
    return cfg, Path(out)


def run_sweep(cfg: Config, out: Path, *, jobs: int = 1, chunk: int = CHUNK, quiet: bool = False,
              figure: bool = True, argv: Sequence[str] | None = None,
              report_only: bool = False) -> dict:
    """Run (or resume) the sweep into ``out``; returns the meta dictionary."""
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / "meta.json"
    old = json.loads(meta_path.read_text()) if meta_path.exists() else None
    if old is not None and old.get("identity") != jsonable(cfg.identity()):
        raise ValueError(
            f"{out} holds a different sweep ({old.get('identity')}); resume needs the same "
            f"domain, seed, preset and --set overrides, or use another --out"
        )
    solver_changes: dict = {}
    if old is not None:  # the defaults may have changed in the code since: compare resolved
        env_now = jsonable(paper.env_settings(cfg.domain, cfg.overrides, cfg.preset))
        changed = []
        for m in cfg.methods:
            if m not in old.get("settings", {}):
                continue
            was = old["settings"][m]
            now = jsonable(paper.settings(cfg.domain, m, cfg.overrides, cfg.preset))
            diff = {k for k in set(was) | set(now) if was.get(k) != now.get(k)}
            if diff - paper.SOLVER_KEYS:
                changed.append(f"{m}: {', '.join(sorted(diff - paper.SOLVER_KEYS))}")
            elif diff:  # same LPs, solved another way: allowed, recorded in the session
                solver_changes[m] = {k: [was.get(k), now.get(k)] for k in sorted(diff)}
        if old.get("env_settings", env_now) != env_now or changed:
            raise ValueError(
                f"{out} was made with other settings (changed: {changed or 'domain'}); "
                "rows would mix two configurations: use another --out"
            )
    runs_path = out / "runs.csv"
    rows = read_runs(runs_path)
    # a session killed between writing a unit's rows and dropping its cache left the cache of
    # finished runs behind: those runs are never trained again, so drop it now
    _drop_cache(out, rows)
    done = {(r["method"], r["episodes"], r["run"]) for r in rows}
    dom = paper.make_domain(cfg.domain, cfg.overrides, cfg.preset)

    infeasible = dict(old.get("infeasible", {})) if old else {}
    methods = []
    for m in cfg.methods:
        s = paper.settings(cfg.domain, m, cfg.overrides, cfg.preset)
        if paper.infeasible_reason(dom, m, s):
            if m not in infeasible:
                infeasible[m] = decision_cost(cfg, m)
        else:
            methods.append(m)

    units = []  # (method, [(episodes, run), ...]): chunk runs of one method at every size
    for m in methods:  # the order of cfg.methods: the LP methods (slow units) first
        for i in range(0, cfg.runs, chunk):
            items = [(e, r) for e in cfg.episodes for r in range(i, min(i + chunk, cfg.runs))
                     if (m, e, r) not in done]
            if items:
                units.append((m, items))
    if report_only:
        if not done:
            raise ValueError(f"--report-only: {out} holds no runs of this configuration to "
                             "report; run the experiment without --report-only first")
        units = []
    total = len(methods) * len(cfg.episodes) * cfg.runs
    session = {"start": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "jobs": jobs,
               "chunk": chunk, "runs_before": len(done & {(m, e, r) for m in methods
                                                            for e in cfg.episodes
                                                            for r in range(cfg.runs)})}
    if solver_changes:  # {method: {key: [before, now]}}
        session["solver_settings_changed"] = solver_changes
    t0 = time.perf_counter()
    sessions_path = out / "sessions.json"
    past = (json.loads(sessions_path.read_text()) if sessions_path.exists()
            else list((old or {}).get("sessions", [])))

    def save_session() -> None:  # at the start, after every chunk and every 0.5 s of a
        # parallel sweep: a session killed at any point is on record with its wall time
        session["wall_seconds"] = time.perf_counter() - t0
        session["runs_after"] = len(rows)
        tmp = sessions_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(past + ([] if report_only else [session]), indent=1))
        os.replace(tmp, sessions_path)

    save_session()

    progress = Progress(total, session["runs_before"], enabled=not quiet,
                        label=f"{cfg.domain}")
    if jobs == 1:
        for m, items in units:
            progress.status(f"{m}: runs {items[0][1]}-{items[-1][1]} at {len(items)} points")
            new = run_unit(cfg, m, items, out)
            append_rows(runs_path, new)
            _drop_cache(out, new)
            rows += new
            save_session()
            progress.advance(len(new))
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        queue = ctx.Queue()
        env_threads = {k: os.environ.get(k) for k in _THREAD_VARS}
        for k in _THREAD_VARS:  # one BLAS thread per worker: the workers are the parallelism
            os.environ.setdefault(k, "1")
        try:
            with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                                     initargs=(queue,)) as pool:
                pending = {pool.submit(run_unit, cfg, m, items, out): m for m, items in units}
                while pending:
                    fin, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                    if not fin:
                        save_session()
                    while not queue.empty():
                        _, m, e, _r = queue.get_nowait()
                        progress.status(f"{m} @ {e} episodes (trained run {_r})")
                    for f in fin:
                        pending.pop(f)
                        new = f.result()
                        append_rows(runs_path, new)
                        _drop_cache(out, new)
                        rows += new
                        save_session()
                        progress.advance(len(new))
        finally:
            for k, v in env_threads.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    progress.close()
    session["end"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    save_session()

    wanted = {(m, e, r) for m in methods for e in cfg.episodes for r in range(cfg.runs)}
    rows.sort(key=sort_key(cfg.methods))
    # canonical order on disk (same file whether or not the sweep was interrupted)
    tmp = runs_path.with_suffix(".tmp")
    tmp.write_text(rows_to_csv(rows, header=True))
    os.replace(tmp, runs_path)
    complete = wanted <= {(r["method"], r["episodes"], r["run"]) for r in rows}
    summary = summarise(rows, cfg.methods, dom.test_max_steps)
    write_summary(out / "summary.csv", summary, infeasible)
    refs = reference_lines(cfg.domain, dom)
    if figure:
        plot(out / "figure.png", cfg.domain, summary, cfg.methods, refs, infeasible,
             _title(cfg, summary))
    sessions = json.loads(sessions_path.read_text())
    meta = {
        "identity": cfg.identity(),
        "domain": cfg.domain,
        "section": paper.PAPER[cfg.domain].section,
        "paper_claim": PAPER_CLAIMS.get(cfg.domain),
        "methods": list(cfg.methods),
        "episodes": list(cfg.episodes),
        "runs": cfg.runs,
        "seed": cfg.seed,
        "seeds": "training data of (episodes e, run r): numpy SeedSequence([seed, e, r]); "
                 "training randomness: its first spawned child; tests are deterministic unless "
                 f"the domain has noise or test_spread: then SeedSequence([seed, e, r], "
                 f"spawn_key=({TEST_KEY},)) per run",
        "preset": cfg.preset,
        "overrides": cfg.overrides,
        "env": dom.params,
        "env_settings": paper.env_settings(cfg.domain, cfg.overrides, cfg.preset),
        "settings": {m: paper.settings(cfg.domain, m, cfg.overrides, cfg.preset)
                     for m in cfg.methods},
        # what the settings mean for the LPs (LPOptions.to_dict(); not compared on resume:
        # "settings" above is the record that must match)
        "lp_options": {m: paper.lp_options(paper.settings(cfg.domain, m, cfg.overrides,
                                                          cfg.preset), m).to_dict()
                       for m in cfg.methods if m in paper.LP_METHODS},
        "notes": paper.PAPER[cfg.domain].notes,
        "test_max_steps": dom.test_max_steps,
        "references": {lab: y for y, lab in refs},
        "lqr": lqr_reference(dom) if cfg.domain == "double_integrator" else (
            {k: v for k, v in dom.lqr().items() if k != "P"} if cfg.domain == "chain" else None),
        "infeasible": infeasible,
        "complete": complete,
        "n_rows": len(rows),
        "sessions": sessions,
        "wall_seconds_total": sum(s.get("wall_seconds", 0.0) for s in sessions),
        "command": list(argv) if argv is not None else None,
        "versions": _versions(),
    }
    meta_path.write_text(json.dumps(jsonable(meta), indent=1) + "\n")
    return meta


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _drop_cache(out: Path, rows: list[dict]) -> None:
    for r in rows:
        _cache_path(out, r["method"], r["episodes"], r["run"]).unlink(missing_ok=True)


def _title(cfg: Config, summary) -> str:
    n = max((s["n"] for s in summary), default=0)
    extra = f", preset {cfg.preset}" if cfg.preset != "paper" else ""
    if cfg.overrides:
        extra += ", " + ", ".join(f"{k}={v}" for k, v in cfg.overrides.items())
    return f"{cfg.domain} ({paper.PAPER[cfg.domain].section}): mean ± 95% CI over {n} runs{extra}"


def main(args: argparse.Namespace) -> int:
    try:
        cfg, out = resolve(args)
    except ValueError as exc:
        print(f"hswarm experiment: {exc}", file=sys.stderr)
        return 2
    if args.list_settings:
        print(json.dumps(jsonable({
            "env": paper.env_settings(cfg.domain, cfg.overrides, cfg.preset),
            "methods": {m: paper.settings(cfg.domain, m, cfg.overrides, cfg.preset)
                        for m in cfg.methods}}), indent=1))
        return 0
    try:
        meta = run_sweep(cfg, out, jobs=args.jobs, chunk=args.chunk, quiet=args.quiet,
                         figure=not args.no_figure, argv=sys.argv,
                         report_only=args.report_only)
    except ValueError as exc:
        print(f"hswarm experiment: {exc}", file=sys.stderr)
        return 2
    summary = list(csv.DictReader(open(out / "summary.csv")))
    this = (f"this session {meta['sessions'][-1]['wall_seconds']:.0f} s, "
            if meta["sessions"] and not args.report_only else "")
    print(f"{cfg.domain}: {meta['n_rows']} runs in {out} "
          f"({this}total {meta['wall_seconds_total']:.0f} s)")
    print(f"{'method':<10} {'episodes':>8} {'n':>4} {'mean':>11} {'±95%':>9} {'at limit':>8}")
    for s in summary:
        if s["episodes"]:
            print(f"{s['method']:<10} {s['episodes']:>8} {s['n']:>4} {float(s['mean']):>11.2f} "
                  f"{float(s['ci95'] or 'nan'):>9.2f} {float(s['frac_limit']):>8.2f}")
        else:
            print(f"{s['method']:<10} {s['note']}")
    for lab in meta.get("references") or {}:
        print(f"reference: {lab}")
    return 0
