"""The paper's per-domain settings (Pazis & Parr 2011, §6) as data, and training from them.

Every setting the paper states is here with its source; every choice it leaves open is here too,
as an explicit, overridable parameter, with a note saying so (``docs/experiments.md`` shows the
sensitivity to the ones that matter).  Two presets:

* ``"paper"`` (default): the paper's stated settings plus the choices for what it leaves open
  that reproduce its claims — on the bicycle near-upright training starts (±0.002) and a bounded
  LP (H ≥ 0 on every sampled state, per-face objectives).  See ARCHITECTURE.md, last section.
* ``"literal"``: the stated settings and nothing else (bicycle starts ±0.01, unbounded-prone LPs).

Two entry points, used by ``hswarm experiment`` and ``hswarm run``::

    policy = train_policy("bicycle", "h-alp", episodes=50, seed=0)              # -> HPolicy
    policy, info = train(domain, "h-ralp", samples, settings("bicycle", "h-ralp"))
    policy = train_policy("bicycle", "h-alp-ens3", episodes=50)          # -> EnsemblePolicy

Training data for ``(seed, episodes, run)`` come from :func:`data_rng` and do not depend on the
method, so all methods of a sweep learn from the same samples at the same (episodes, run).

Methods are a registry, ``METHODS = {name: train_fn}`` with
``train_fn(domain, samples, settings, rng) -> (policy, info)``; :func:`register_method` adds one
(its per-domain settings default to those of an existing method, e.g. ``"h-alp"``).

Ensembles (:func:`train_ensemble`): ``"h-alp-ensK"`` / ``"h-ralp-ensK"`` (K in 2..9) train K
members of the base method on K bootstrap resamples of the samples, over one feature map fitted
on all of them, and vote on margins (:class:`hswarm.ensemble.EnsemblePolicy`); ``*-ens3`` are
registered, any other K is registered when first named (:func:`ensemble_method`).
"""

from __future__ import annotations

import copy
import functools
import inspect
import math
import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import envs
from hswarm import alp, lp
from hswarm.ensemble import EnsemblePolicy
from hswarm.features import FeatureMap, QuadraticFeatures
from hswarm.lp import LPOptions
from hswarm.policy import HPolicy, VModelPolicy, margin_profile
from hswarm.samples import Samples

PRESETS = ("paper", "literal", "tuned")

# The "tuned" preset: "paper" plus ψ chosen by cross-validation (`hswarm tune DOMAIN h-ralp`,
# criterion and record in results/tuning/<domain>-h-ralp*.json, checked equal by
# tests/test_tune.py).  ψ is V's bound (RALP and H-RALP's V: one LP, so one value for both, as
# the paper prints one ψ per domain); ψ_faces is H-RALP's face LPs' bound.  An entry's "faces"
# are later stages, each run with the settings before it: H-RALP's face settings chosen by
# validation rollouts on the tuning seeds (uses the simulator), applied in order to H-RALP over
# "chosen" (V's ψ stays the first record's; RALP is untouched).  A domain without an entry is
# "paper" unchanged in its LPs.  Every domain's "tuned" also solves faster: TUNED_SOLVER (same
# LPs, same optimal values; see LPOptions.warm_start).
TUNED_FROM = "results/tuning/{domain}-h-ralp{suffix}.json"
TUNED: dict[str, dict[str, Any]] = {
    # hswarm tune pendulum h-ralp (heldout; 3 tuning data sets of 200 episodes, 5 folds)
    "pendulum": {"record": "results/tuning/pendulum-h-ralp.json", "criterion": "heldout",
                 "chosen": {"psi": 1000.0, "psi_faces": 31622.776601683792},
                 "faces": [
                     # results/tuning/sigma_rollout.py pendulum --sigma 0.2,0.3,0.5,1
                     #   --datasets 3 --set h-ralp.sigma_v=1 --set h-ralp.psi_faces=1000
                     # (the faces' RBF width, V in σ = 1; JSON lines, the last the choice)
                     {"record": "results/tuning/pendulum-sigma-rollout-sigma_v1.jsonl",
                      "criterion": "rollout",
                      "chosen": {"sigma": 0.2, "sigma_v": 1.0, "psi_faces": 1000.0}},
                     # hswarm tune pendulum h-ralp --criterion rollout --datasets 10
                     #   --psi 1000 --psi-faces 10^2.5,10^3,10^3.5,10^4
                     #   --set h-ralp.sigma=0.2 --set h-ralp.sigma_v=1   (ψ_faces at that width)
                     {"record": "results/tuning/pendulum-h-ralp-faces-sigma0.2-rollout.json",
                      "criterion": "rollout",
                      "chosen": {"psi_faces": 3162.2776601683795}},
                 ]},
    # hswarm tune double_integrator h-ralp --episodes 100 --folds 3 --datasets 2 (heldout)
    "double_integrator": {"record": "results/tuning/double_integrator-h-ralp.json",
                          "criterion": "heldout",
                          "chosen": {"psi": 316.22776601683796,
                                     "psi_faces": 3162.2776601683795}},
}

# The "tuned" preset's solver settings, on every domain and method (issue 16's full sweep in
# under an hour): constraint generation warm-started (2.5-4x on the L1 face LPs, measured side
# by side in docs/learning.md).  Solver keys only: the same LPs as without them.
TUNED_SOLVER: dict[str, Any] = {"warm_start": True}

# Keys of a method's settings (features and LP).  Everything else is a domain parameter
# (``envs.domain(name, **params)``: start_spread, reward, train_max_steps, ...).
METHOD_KEYS: dict[str, str] = {
    "grid": "RBF grid: one (lo, hi, count) per feature dimension",
    "sigma": "RBF width: exp(-||z - c||^2 / (2 sigma^2))",
    "sigma_v": "H-RALP: RBF width of V's features (RALP's LP; None: sigma, as §6); the faces "
               "keep sigma (not in the paper, issue 16)",
    "pca": "principal components kept after standardising (None: no PCA)",
    "standardize": "standardise the state with the samples' mean/std before PCA/RBFs",
    "psi": "L1 bound on the weights (RALP, H-RALP); None: unregularised",
    "psi_faces": "H-RALP: L1 bound of the trivial face LPs (None: psi, as §6; not in the paper)",
    "nonneg": "H >= 0 (V >= 0) on every sampled state (valid when every reward is >= 0)",
    "objective": "'all': every face's objective over all samples; 'face': over its own samples",
    "weight_bound": "box |w| <= bound on the LP's coordinates (None: no box)",
    "orthonormal": "solve in an orthonormal basis of the feature span (None: where invariant)",
    "svd_cutoff": "relative singular-value cut-off of that basis",
    "svd_rank": "keep exactly this many basis directions (None: by the cut-off)",
    "full": "H-ALP, H-RALP: the joint LP for every dimension instead of trivial LPs "
            "(H-RALP: with the L1 bound, no RALP V)",
    "perturb": "paper §4.2: add U(0, perturb) to every reward (None: off)",
    "backend": "LP solver: 'highs' or 'clarabel'",
    "presolve": "the LP solver's presolve (off: 1.0-2.8x faster on these dense LPs, same optima)",
    "constraint_generation": "True, False or 'auto' (above cg_threshold rows)",
    "cg_threshold": "constraint rows above which 'auto' uses constraint generation "
                    "(None: 200 with psi, 2000 without)",
    "cg_init": "constraint generation: rows in the first LP (None: 100 with psi, 400 without)",
    "cg_add": "constraint generation: most violated rows added per round (None: 50 / 200)",
    "lp_jobs": "worker processes for the independent per-dimension LPs (LPOptions jobs)",
    "max_actions": "ralp: largest action set searched exhaustively per decision",
    "features": "'rbf' (the paper's: grid, sigma, pca) or 'quadratic' (constant, linear and "
                "quadratic monomials of the standardised state; the chain's, issue 15)",
    "rounds": "h-alp-refine: rounds of new samples around the current policy (each as many "
              "episodes as the run's)",
    "explore": "h-alp-refine: probability of flipping each of the policy's bits in those "
               "rounds",
    "quad_band": "quadratic features: keep the products of sites at most this far apart "
                 "(None: every product; the chain at N = 16 uses 2)",
    "quad_blocks": "quadratic features: the state's blocks of one quantity per site (chain: 2)",
    "warm_start": "constraint generation re-solves one HiGHS model from its last basis "
                  "(LPOptions.warm_start; off in 'paper' and 'literal', which the committed "
                  "sweeps used; on in 'tuned')",
}

# Settings named otherwise than their LPOptions field (the other LP settings share the name).
_SETTING_OF_OPTION = {"jobs": "lp_jobs"}

# Settings that choose how the same LP is solved, not which LP (LPOptions.SAME_LP: constraint
# generation stops only when no sample constraint is violated; presolve and worker processes
# change no LP): a resumed sweep may change them (recorded per session).
SOLVER_KEYS = frozenset(_SETTING_OF_OPTION.get(k, k) for k in LPOptions.SAME_LP)

_LP_DEFAULTS: dict[str, Any] = {
    "standardize": True,
    "psi": None,
    "psi_faces": None,
    "sigma_v": None,
    "nonneg": False,
    "objective": "face",  # not stated: see _OBJECTIVE_NOTE
    "weight_bound": None,
    "orthonormal": None,
    "svd_cutoff": 1e-8,
    "svd_rank": None,
    "full": False,
    "perturb": None,
    "rounds": 3,  # h-alp-refine only
    "explore": 0.05,  # h-alp-refine only
    "backend": "highs",
    "presolve": False,
    # Constraint generation solves the same LP (it stops only when no sample constraint is
    # violated) on a small active set: ~20x faster for H-RALP on the bicycle at 1 000 episodes.
    # None = by LP kind (see cg_options): L1-bounded LPs (psi set: 2k+1 columns after the split,
    # sparse optimum, few active rows) from 200 rows, 100 initial rows, 50 added per round
    # (3.6-4.3x faster than direct on the bicycle and the double integrator at 100 episodes);
    # the others (H-ALP's orthonormal basis, a few dozen columns) from 2 000 rows, 400 initial,
    # 200 added (1.6-2.5x faster than 100/50 at 500-1 000 episodes on all three domains).
    "constraint_generation": "auto",
    "cg_threshold": None,
    "cg_init": None,
    "cg_add": None,
    "lp_jobs": 1,
    # Off here so that the committed "paper" sweeps reproduce row for row (a warm start can
    # stop at another vertex of a non-unique optimum); "tuned" turns it on (TUNED_SOLVER).
    "warm_start": False,
    "max_actions": 4096,
}


_OBJECTIVE_NOTE = (
    "not stated for samples: §4.1's exact LP sums every H_ix over all states, each of them "
    "constrained for face ix; with one sampled action per state a sample constrains one face "
    "only, so each face's objective sums over its own samples ('face'; this also makes every "
    "trivial LP bounded). 'all' (the 'literal' preset) sums over every sample and leaves "
    "trivial LPs unbounded, e.g. on the double integrator at 50 episodes"
)


@dataclass(frozen=True)
class DomainSettings:
    """One §6 domain: its ``envs.domain`` parameters and each method's feature/LP settings.

    ``presets[name]`` lists what a preset changes: ``{"env": {...}, "methods": {m: {...}}}``
    (``"*"`` as a method name: every method).  ``notes`` say where each value comes from.
    """

    name: str
    section: str
    env: dict[str, Any]
    methods: dict[str, dict[str, Any]]
    presets: dict[str, dict[str, Any]] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    # what `hswarm run DOMAIN` trains without --policy: method and training episodes
    run_method: str = "h-alp"
    run_episodes: int = 50


# ----------------------------------------------------------------------------- §6.1
PENDULUM = DomainSettings(
    name="pendulum",
    section="§6.1",
    # envs defaults follow §6.1 (γ 0.98, 100 ms, 2^8 forces in [-50, 50], 3 000-step test).
    env={"start_spread": 0.2},
    methods={
        # "a grid of 50 equally spaced Gaussian RBFs in [-1.5, 1.5] with σ = 10 plus a constant"
        "h-alp": {"grid": [(-1.5, 1.5, 50)], "sigma": 10.0, "pca": 1, "nonneg": True},
        # "a grid of 200 RBFs in [-1.5, 1.5] with σ = 1 plus a constant ... ψ = 100"
        "h-ralp": {"grid": [(-1.5, 1.5, 200)], "sigma": 1.0, "pca": 1, "psi": 100.0},
        "ralp": {"grid": [(-1.5, 1.5, 200)], "sigma": 1.0, "pca": 1, "psi": 100.0},
    },
    presets={"literal": {"methods": {"*": {"nonneg": False, "objective": "all"}}}},
    notes={
        "pca": "§6.1: standardised state, first principal component only (all methods)",
        "start_spread": "not stated ('a randomly perturbed state close to the equilibrium'): "
        "θ, θ̇ ~ U[-0.2, 0.2]",
        "train_max_steps": "not stated for training; 3 000 (the test limit) — random episodes "
        "fall within a few dozen steps anyway",
        "nonneg": "not stated: H-ALP adds H >= 0 on samples (valid: rewards are in [0, 1]); "
        "the 'literal' preset drops it",
        "objective": _OBJECTIVE_NOTE,
    },
)

# ----------------------------------------------------------------------------- §6.2
DOUBLE_INTEGRATOR = DomainSettings(
    name="double_integrator",
    section="§6.2",
    env={},
    methods={
        # "a grid of 10 × 10 RBFs in [-1.0, 1.0] with σ = 1 plus a constant feature"
        "h-alp": {"grid": [(-1.0, 1.0, 10), (-1.0, 1.0, 10)], "sigma": 1.0, "pca": None,
                  "standardize": False},
        # "a grid of 20 × 20 RBFs in [-1.0, 1.0] with σ = 1 ... ψ = 10^1.5"
        "h-ralp": {"grid": [(-1.0, 1.0, 20), (-1.0, 1.0, 20)], "sigma": 1.0, "pca": None,
                   "standardize": False, "psi": 10**1.5},
        "ralp": {"grid": [(-1.0, 1.0, 20), (-1.0, 1.0, 20)], "sigma": 1.0, "pca": None,
                 "standardize": False, "psi": 10**1.5},
    },
    notes={
        "standardize": "not stated: the grid [-1, 1]^2 is the state box |p|, |v| <= 1, so the "
        "RBFs sit on the raw state (no standardisation, no PCA)",
        "start": "not stated: random episodes start uniformly in the box [-1, 1]^2",
        "fail_reward": "not stated: leaving the box ends the episode with reward -50",
        "reward": "§6.2: cost p^2 + a^2, reward its negative",
        "objective": _OBJECTIVE_NOTE,
    },
    presets={"literal": {"methods": {"*": {"objective": "all"}}}},
)

# ----------------------------------------------------------------------------- §6.3
BICYCLE = DomainSettings(
    name="bicycle",
    section="§6.3",
    # envs defaults follow §6.3 (γ 0.98, 10 ms, 20-step training episodes, 30 000-step test).
    env={"start_spread": 0.002},
    methods={
        # "a grid of 50 RBFs in [-2.5, 2.5] with σ = 10 plus a constant feature"
        "h-alp": {"grid": [(-2.5, 2.5, 50)], "sigma": 10.0, "pca": 1, "nonneg": True},
        # "a grid of 200 RBFs in [-2.5, 2.5] with σ = 1 plus a constant ... ψ = 0.1"
        "h-ralp": {"grid": [(-2.5, 2.5, 200)], "sigma": 1.0, "pca": 1, "psi": 0.1},
        # §6.3: 65 536 actions are "beyond the reach of exhaustive enumeration"
        "ralp": {"grid": [(-2.5, 2.5, 200)], "sigma": 1.0, "pca": 1, "psi": 0.1},
    },
    presets={
        "literal": {
            "env": {"start_spread": 0.01},
            "methods": {"*": {"nonneg": False, "objective": "all"}},
        }
    },
    notes={
        "start_spread": "not stated: training starts ω, ω̇ ~ U[-s, s], θ = θ̇ = 0; s = 0.002 "
        "(literal reading 0.01 balances about half the runs, see docs/experiments.md)",
        "nonneg": "not stated: 20-step episodes contain no fall, so the first LP is often "
        "unbounded; H >= 0 on samples (valid: rewards >= 0) bounds it",
        "objective": _OBJECTIVE_NOTE,
        "orthonormal": "H-ALP's σ = 10 features have numerical rank ~7: solved in an "
        "orthonormal basis of their span (plain ALP is invariant to it)",
        "reward": "1 - |ω|/(π/15) ('paper' reading of the printed '×'); 'literal' gives the "
        "same policy without terminal samples",
    },
)

# ----------------------------------------------------------------------------- issue 15
# Not in the paper: N masses on springs, 8 bits per actuator (d = 8N), an exact LQ optimum.
_QUAD = {"features": "quadratic", "grid": None, "sigma": None, "pca": None,
         "quad_band": None, "quad_blocks": 2}  # the state is (x_1 … x_N, v_1 … v_N)
CHAIN = DomainSettings(
    name="chain",
    section="issue 15 (not in the paper)",
    env={},
    methods={
        # constraint generation off: H-ALP's joint LP at N = 8 (4 276 x 306, dense) took 146.5 s
        # with it and 53.0 s without, side by side (the trivial LPs 1.6 vs 1.8 s)
        "h-alp": dict(_QUAD, constraint_generation=False),
        # four H-ALP solves per run: neighbouring sites' products only (k = 69 at N = 8, not 153)
        "h-alp-refine": dict(_QUAD, constraint_generation=False, quad_band=1),
        "h-ralp": dict(_QUAD, psi=1000.0),
        "ralp": dict(_QUAD, psi=1000.0),
    },
    notes={
        "features": "the paper's one-component RBFs cannot hold a 2N-dimensional state: the "
        "constant, linear and quadratic monomials of the standardised state (k = m(m+1)/2 + m + "
        "1, m = 2N), which contain the LQ value function exactly (docs/learning.md, 'The chain')",
        "psi": "not tuned: an L1 bound loose enough for the quadratic value function's weights "
        "at N = 2..16 (the LQ V*(test start) is 5 to 50)",
        "objective": _OBJECTIVE_NOTE,
        "run": "hswarm run chain trains h-alp-refine on 100 episodes per round: H-ALP from "
        "uniformly random samples does not keep the chain in its box at N = 8 (results/chain)",
    },
    run_method="h-alp-refine",
    run_episodes=100,
)

PAPER: dict[str, DomainSettings] = {
    d.name: d for d in (PENDULUM, DOUBLE_INTEGRATOR, BICYCLE, CHAIN)
}

# The paper's Figure 2 x-axis (training episodes) and protocol (§6).
EPISODES = (10, 20, 50, 100, 200, 500, 1000)
RUNS = 100


# ============================================================================= resolving
def domain_key(name: str) -> str:
    """Canonical domain name (``double-integrator`` → ``double_integrator``)."""
    key = str(name).lower().replace("-", "_")
    if key not in PAPER:
        raise ValueError(f"unknown domain {name!r}: choose one of {sorted(PAPER)}")
    return key


def _env_params(key: str) -> set[str]:
    factory = envs.DOMAINS[key]
    return {p for p in inspect.signature(factory).parameters if p not in ("self", "code")}


def split_overrides(domain_name: str, overrides: Mapping[str, Any] | None):
    """``(env, common, per_method)`` from flat overrides.

    A key is a domain parameter (``start_spread``), a method setting for every method
    (``sigma``) or one method's setting (``h-ralp.psi``).  Unknown keys are an error.
    """
    key = domain_key(domain_name)
    env_keys = _env_params(key)
    env, common, per = {}, {}, {}
    for k, v in dict(overrides or {}).items():
        meth, _, name = k.rpartition(".")
        if meth:
            if not known_method(meth):
                raise ValueError(f"override {k!r}: unknown method {meth!r} ({sorted(METHODS)})")
            if name in env_keys:
                raise ValueError(
                    f"override {k!r}: {name!r} is a domain parameter, shared by all methods "
                    f"(methods learn from the same samples): write {name}=..."
                )
            if name not in METHOD_KEYS:
                raise ValueError(f"override {k!r}: unknown setting {name!r}; {_known(env_keys)}")
            per.setdefault(meth, {})[name] = v
        elif name in env_keys:
            env[name] = v
        elif name in METHOD_KEYS:
            common[name] = v
        else:
            raise ValueError(f"unknown setting {k!r} for {key}; {_known(env_keys)}")
    return env, common, per


def _known(env_keys) -> str:
    return (f"method settings: {', '.join(METHOD_KEYS)}; domain parameters: "
            f"{', '.join(sorted(env_keys))}")


def env_settings(domain_name: str, overrides=None, preset: str = "paper") -> dict[str, Any]:
    """The ``envs.domain`` parameters of a domain under a preset and overrides."""
    key = domain_key(domain_name)
    _check_preset(preset)
    ds = PAPER[key]
    env = dict(ds.env)
    env.update(ds.presets.get(preset, {}).get("env", {}))
    env.update(split_overrides(key, overrides)[0])
    return env


def settings(domain_name: str, method: str, overrides=None, preset: str = "paper") -> dict:
    """Resolved feature/LP settings of ``method`` on a domain (defaults, preset, overrides)."""
    key = domain_key(domain_name)
    _check_method(method)
    _check_preset(preset)
    ds = PAPER[key]
    source = method if method in ds.methods else SETTINGS_OF.get(method, method)
    if source not in ds.methods:
        raise ValueError(f"method {method!r} has no settings for {key}")
    out = dict(_LP_DEFAULTS)
    out.update(copy.deepcopy(ds.methods[source]))
    pm = ds.presets.get(preset, {}).get("methods", {})
    out.update(pm.get("*", {}))
    out.update(pm.get(method, {}))
    if preset == "tuned":
        out.update(TUNED_SOLVER)
    if preset == "tuned" and key in TUNED and source in ("h-ralp", "ralp"):
        chosen = TUNED[key]["chosen"]
        out["psi"] = float(chosen["psi"])
        if source == "h-ralp" and chosen.get("psi_faces") is not None:
            out["psi_faces"] = float(chosen["psi_faces"])
        for stage in TUNED[key].get("faces", []) if source == "h-ralp" else []:
            out.update({k: float(v) for k, v in stage["chosen"].items()})
    _, common, per = split_overrides(key, overrides)
    out.update(common)
    out.update(per.get(method, {}))
    return out


def make_domain(domain_name: str, overrides=None, preset: str = "paper"):
    """``envs.domain`` with the preset's and the overrides' parameters."""
    key = domain_key(domain_name)
    return envs.domain(key, **env_settings(key, overrides, preset))


def _check_method(method: str) -> None:
    if not known_method(method):
        raise ValueError(f"unknown method {method!r}: choose one of {sorted(METHODS)}")


def _check_preset(preset: str) -> None:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}: choose one of {PRESETS}")


# ============================================================================= seeds and data
def data_seed(seed: int, episodes: int, run: int) -> np.random.SeedSequence:
    """The seed of run ``run`` at ``episodes`` training episodes: method-independent."""
    return np.random.SeedSequence([int(seed), int(episodes), int(run)])


def data_rng(seed: int, episodes: int, run: int) -> np.random.Generator:
    """Generator for the training episodes of one (seed, episodes, run)."""
    return np.random.default_rng(data_seed(seed, episodes, run))


def train_rng(seed: int, episodes: int, run: int) -> np.random.Generator:
    """Generator for randomness inside training (§4.2 perturbation), separate from the data."""
    return np.random.default_rng(data_seed(seed, episodes, run).spawn(1)[0])


def collect(domain, episodes: int, seed: int, run: int = 0) -> Samples:
    """The random training episodes of (seed, episodes, run) (paper §6: 'random episodes')."""
    return envs.random_episodes(domain, int(episodes), data_rng(seed, episodes, run))


# ============================================================================= training
def feature_map(s: Mapping[str, Any]) -> FeatureMap | QuadraticFeatures:
    """The (unfitted) feature map of resolved settings (``features``: ``"rbf"``, the default,
    or ``"quadratic"``)."""
    kind = s.get("features") or "rbf"
    if kind == "quadratic":  # quad_band: products of sites at most that far apart (None: all)
        return QuadraticFeatures(standardize=bool(s["standardize"]), band=s.get("quad_band"),
                                 blocks=int(s.get("quad_blocks") or 1))
    if kind != "rbf":
        raise ValueError(f"features={kind!r} is unknown: use 'rbf' or 'quadratic'")
    return FeatureMap(grid=[tuple(g) for g in s["grid"]], sigma=float(s["sigma"]),
                      n_components=s["pca"], standardize=bool(s["standardize"]))


def cg_options(s: Mapping[str, Any]) -> dict[str, int]:
    """``cg_threshold, cg_init, cg_add`` of resolved settings: the setting where given, else the
    default of the LP kind (with or without ψ, see ``_LP_DEFAULTS``)."""
    l1 = s.get("psi") is not None
    auto = {"cg_threshold": 200 if l1 else 2000, "cg_init": 100 if l1 else 400,
            "cg_add": 50 if l1 else 200}
    return {k: int(s[k]) if s.get(k) is not None else v for k, v in auto.items()}


def lp_options(s: Mapping[str, Any], method: str = "h-alp") -> LPOptions:
    """The :class:`~hswarm.lp.LPOptions` of ``method``'s resolved settings.

    ``objective`` and ``lp_jobs`` are the H methods' (``ralp`` has one objective and one LP);
    ``orthonormal``, ``svd_cutoff``, ``svd_rank`` apply to LPs without ψ (the L1 bound is not
    basis-invariant: ``h-ralp``, and ``ralp`` with ψ, keep the feature basis).  Bad values raise
    ``ValueError`` naming the option.
    """
    kw: dict[str, Any] = {
        "backend": s["backend"],
        "presolve": s.get("presolve", False),
        "nonneg": s["nonneg"],
        "weight_bound": s["weight_bound"],
        "constraint_generation": s["constraint_generation"],
        "warm_start": bool(s.get("warm_start", False)),
        **cg_options(s),
    }
    method = (ensemble_method(method) or (method,))[0]  # an ensemble solves its base's LPs
    if method != "ralp":
        kw.update(objective=s["objective"], jobs=s["lp_jobs"])
    if method == "h-alp" or s.get("psi") is None:
        kw.update(orthonormal=s["orthonormal"], svd_cutoff=s["svd_cutoff"],
                  svd_rank=s["svd_rank"])
    try:
        return LPOptions(**kw)
    except ValueError as exc:  # name the setting (lp_jobs, not jobs)
        option = getattr(exc, "option", None)
        raise ValueError(f"{method} setting {_SETTING_OF_OPTION.get(option, option)}: {exc}"
                         ) from None


def _info(t0: float, res, samples: Samples, fmap) -> dict:
    return {
        "train_seconds": time.perf_counter() - t0,
        "lp_seconds": float(sum(res.lp_seconds)),
        "n_samples": len(samples),
        "n_lps": len(res.lp_seconds),
        "rank": int(res.rank),
        "k": int(fmap.k),
    }


def info_without_lp(t0: float, samples: Samples, k: int) -> dict:
    """``info`` of a method that solves no LP (baselines): ``lp_seconds`` is NaN."""
    return {"train_seconds": time.perf_counter() - t0, "lp_seconds": float("nan"),
            "n_samples": len(samples), "n_lps": 0, "rank": int(k), "k": int(k)}


def train_h_alp(domain, samples: Samples, s: Mapping[str, Any], rng=None, *, fmap=None):
    """H-ALP (§4.1, §6): joint LP for dimension 0, V from it, trivial LPs for the rest.
    ``fmap``: a fitted feature map to use (default: the settings' map fitted on ``samples``)."""
    t0 = time.perf_counter()
    fmap = feature_map(s).fit(samples.s) if fmap is None else fmap
    res = alp.h_alp(samples, fmap, domain.code, domain.gamma, full=bool(s["full"]),
                    perturb=s["perturb"], rng=rng, options=lp_options(s, "h-alp"))
    res.policy.method = "h-alp"
    return res.policy, _info(t0, res, samples, fmap)


def train_h_ralp(domain, samples: Samples, s: Mapping[str, Any], rng=None, *, fmap=None):
    """H-RALP (§6): V by RALP with ψ, then two trivial LPs per dimension with the same ψ.
    ``fmap``: a fitted feature map to use (default: the settings' map fitted on ``samples``)."""
    if s["psi"] is None:
        raise ValueError("h-ralp needs psi (the L1 bound): set psi=...")
    t0 = time.perf_counter()
    fmap = feature_map(s).fit(samples.s) if fmap is None else fmap
    v_fmap = None  # V's own RBF width (issue 16): RALP's V in sigma_v, the faces in sigma
    if s.get("sigma_v") is not None and float(s["sigma_v"]) != float(s["sigma"]):
        v_fmap = feature_map(dict(s, sigma=float(s["sigma_v"]))).fit(samples.s)
    res = alp.h_ralp(samples, fmap, domain.code, domain.gamma, float(s["psi"]),
                     psi_faces=None if s["psi_faces"] is None else float(s["psi_faces"]),
                     full=bool(s["full"]),  # §6's "new LP for each dimension" (joint, bounded)
                     v_fmap=v_fmap,
                     perturb=s["perturb"], rng=rng, options=lp_options(s, "h-ralp"))
    res.policy.method = "h-ralp"
    return res.policy, _info(t0, res, samples, fmap)


def train_h_alp_refine(domain, samples: Samples, s: Mapping[str, Any], rng=None):
    """H-ALP, then ``rounds`` rounds of new samples around its own policy (not in the paper).

    Each round runs as many training episodes as ``samples`` holds, acting with the current
    policy's bits, each flipped with probability ``explore`` (:func:`envs.policy_episodes`),
    adds them to the samples and solves H-ALP again on all of them.  Why (issue 15, the chain):
    from uniformly random actions a face's constraint ``H_ix(s) ≥ r + γV(s')`` carries the
    other d − 1 bits' random cost, and on the chain at N = 8 that noise (the other actuators'
    −Σu², std ≈ 0.8) buries the value of one bit (≈ 0.04 for a wrong sign near the optimum);
    around a policy the other bits are mostly the policy's own.  The data budget is
    ``(rounds + 1) ×`` the run's episodes, which ``info['n_samples']`` reports.
    """
    rounds, explore = s.get("rounds"), s.get("explore")
    if rounds is None or int(rounds) != rounds or rounds < 0:
        raise ValueError(f"h-alp-refine rounds={rounds!r} is invalid: need an integer >= 0")
    if explore is None or not 0 < float(explore) <= 0.5:
        raise ValueError(f"h-alp-refine explore={explore!r} is invalid: need a bit-flip "
                         "probability in (0, 0.5]")
    rng = np.random.default_rng(0) if rng is None else rng
    t0 = time.perf_counter()
    n_episodes = int(episode_ids(samples)[-1]) + 1 if len(samples) else 0
    policy, info = train_h_alp(domain, samples, s, rng)
    lp_seconds, n_lps = info["lp_seconds"], info["n_lps"]
    for _ in range(int(rounds)):
        new = envs.policy_episodes(domain, n_episodes, rng, policy, float(explore))
        samples = Samples.concatenate([samples, new])
        policy, info = train_h_alp(domain, samples, s, rng)
        lp_seconds, n_lps = lp_seconds + info["lp_seconds"], n_lps + info["n_lps"]
    policy.method = "h-alp-refine"
    policy.summary = dict(policy.summary, rounds=int(rounds), explore=float(explore))
    info = dict(info, train_seconds=time.perf_counter() - t0, lp_seconds=lp_seconds,
                n_lps=n_lps, n_samples=len(samples))
    return policy, info


# ============================================================================= cross-validation
# Shared by ``hswarm tune`` (hswarm.lab.tune, one choice per domain on tuning seeds) and the
# per-run method ``h-ralp-cv`` (this run's samples only).
CV_FACE_GRID = {
    "pendulum": [100.0, 1000.0, 10**3.5, 1e4, 10**4.5],
    "double_integrator": [10**1.5, 100.0, 10**2.5, 1000.0, 10**3.5],
    "bicycle": [0.1, 1.0, 10.0, 100.0],
}


def episode_ids(samples) -> np.ndarray:
    """Episode index of every sample (samples are stored episode by episode)."""
    n = len(samples)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    new = np.ones(n, dtype=bool)
    new[1:] = ~np.all(samples.s[1:] == samples.s2[:-1], axis=1) | samples.done[:-1]
    return np.cumsum(new) - 1


def folds(samples, k: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``k`` disjoint sample-index arrays covering every sample, whole episodes per fold."""
    if int(k) != k or k < 2:
        raise ValueError(f"folds={k!r} is invalid: need an integer >= 2")
    ep = episode_ids(samples)
    n_ep = int(ep.max()) + 1 if ep.size else 0
    if n_ep < k:
        raise ValueError(f"{n_ep} episodes cannot fill {k} folds: use more episodes or folds")
    order = rng.permutation(n_ep)
    fold_of_ep = np.empty(n_ep, dtype=np.int64)
    fold_of_ep[order] = np.arange(n_ep) % k
    f = fold_of_ep[ep]
    return [np.flatnonzero(f == i) for i in range(int(k))]


def face_residuals(dom, fmap, W, wv, held) -> np.ndarray:
    """``(n, d)`` residuals ``H_{i,b_i(a_j)}(s_j) − r_j − γ(1−done_j) V(s'_j)`` on ``held``."""
    Phi = fmap.transform(held.s)
    q = held.r + dom.gamma * (fmap.transform(held.s2) @ wv) * (~held.done)
    bits = dom.code.bits_of(held.a)  # (n, d)
    H = np.einsum("nk,dxk->ndx", Phi, W)  # (n, d, 2)
    Hsel = np.take_along_axis(H, bits[:, :, None].astype(np.int64), axis=2)[:, :, 0]
    return Hsel - q[:, None]


def heldout_faces(dom, s: dict, train, held, psi: float, psi_faces: float) -> float:
    """Held-out L1 residual of the faces' constraints (H-RALP trained on ``train``)."""
    fmap = feature_map(s).fit(train.s)
    res = alp.h_ralp(train, fmap, dom.code, dom.gamma, float(psi), psi_faces=float(psi_faces),
                     options=lp_options(s, "h-ralp"))
    return float(np.mean(np.abs(face_residuals(dom, fmap, res.W, res.v_result.w, held))))


def argmin(table: list[dict], key: str):
    """The grid value of the smallest finite score (the first on ties)."""
    finite = [row for row in table if math.isfinite(row["score"])]
    if not finite:
        raise ValueError("every grid value failed: widen the grid or change the LP settings")
    return min(finite, key=lambda row: row["score"])[key]


def cv_psi_faces(dom, samples, s: dict, grid, k: int = 3, rng=None) -> tuple[float, list]:
    """ψ_faces for one run by K-fold held-out CV on that run's samples only (criterion
    ``heldout``, ψ for V as in ``s``): ``(chosen, [(value, score), ...])``."""
    rng = np.random.default_rng(0) if rng is None else rng
    fl = folds(samples, k, rng)
    table = []
    for pf in grid:
        sc = []
        for f in fl:
            train = samples.subset(np.setdiff1d(np.arange(len(samples)), f))
            try:
                sc.append(heldout_faces(dom, s, train, samples.subset(f), s["psi"], pf))
            except (lp.LPError, ValueError):
                sc.append(math.inf)
        table.append({"psi_faces": float(pf), "score": float(np.mean(sc))})
    return argmin(table, "psi_faces"), table


def train_h_ralp_cv(domain, samples: Samples, s: Mapping[str, Any], rng=None):
    """H-RALP with ψ_faces chosen per run by 3-fold held-out cross-validation on this run's
    samples only (:func:`cv_psi_faces`: held-out residual of the faces'
    constraints; no simulator), over ``CV_FACE_GRID`` of the domain plus ψ.
    The folds' order comes from ``rng`` (the run's training generator)."""
    if s["psi"] is None:
        raise ValueError("h-ralp-cv needs psi (the L1 bound): set psi=...")
    t0 = time.perf_counter()
    grid = sorted(set(CV_FACE_GRID[domain_key(domain.name)]) | {float(s["psi"])})
    chosen, table = cv_psi_faces(domain, samples, dict(s), grid, k=3, rng=rng)
    policy, info = train_h_ralp(domain, samples, dict(s, psi_faces=chosen), rng)
    policy.method = "h-ralp-cv"
    policy.summary = dict(policy.summary, cv_psi_faces=chosen, cv_scores=table)
    info = dict(info, train_seconds=time.perf_counter() - t0)
    return policy, info


class TerminalAwareModel:
    """The domain as a model for :class:`VModelPolicy`: ``(S, U) -> (S', r')`` with
    ``r' = r − γ V(S')`` on terminal transitions, so that ``r' + γ V(S') = r`` there (a fallen
    state has no future value; V extrapolated out there must not count)."""

    def __init__(self, domain, fmap, w, gamma: float):
        self.domain, self.fmap, self.w, self.gamma = domain, fmap, np.asarray(w), float(gamma)

    def __call__(self, S, U):
        S2, r, term = self.domain.step(S, U)
        if np.any(term):
            r = np.where(term, r - self.gamma * (self.fmap.transform(S2) @ self.w), r)
        return S2, r


def train_ralp(domain, samples: Samples, s: Mapping[str, Any], rng=None):
    """RALP (Petrik et al. 2010) for V, acting through the model over every action (§6)."""
    t0 = time.perf_counter()
    fmap = feature_map(s).fit(samples.s)
    res = alp.ralp(samples, fmap, domain.gamma, None if s["psi"] is None else float(s["psi"]),
                   perturb=s["perturb"], rng=rng, options=lp_options(s, "ralp"))
    model = TerminalAwareModel(domain, fmap, res.w, domain.gamma)
    policy = VModelPolicy(fmap, domain.code, res.w, model, domain.gamma)
    return policy, _info(t0, res, samples, fmap)


TrainFn = Callable[..., tuple[Any, dict]]

# name -> train_fn(domain, samples, settings, rng) -> (policy, info)
METHODS: dict[str, TrainFn] = {
    "h-alp": train_h_alp,
    "h-ralp": train_h_ralp,
    "ralp": train_ralp,
}
# Methods without their own per-domain settings use those of another method.
SETTINGS_OF: dict[str, str] = {}
# Methods that act through the model over every action (infeasible for large action sets).
MODEL_METHODS: set[str] = {"ralp"}
# Methods that solve LPs with the settings' LPOptions (lp_options(s, method)).
LP_METHODS: tuple[str, ...] = ("h-alp", "h-ralp", "ralp")


def register_method(name: str, fn: TrainFn, *, settings_of: str | None = "h-alp",
                    uses_model: bool = False, solves_lps: bool = False) -> None:
    """Add a method: ``fn(domain, samples, settings, rng) -> (policy, info)``; its settings on
    each domain are those of ``settings_of`` unless the domain lists ``name`` itself.
    ``solves_lps``: it solves LPs with ``lp_options(settings, name)`` (joins ``LP_METHODS``, so
    ``hswarm experiment`` validates and records its LP options)."""
    global LP_METHODS
    METHODS[name] = fn
    if settings_of is not None:
        SETTINGS_OF[name] = settings_of
    if uses_model:
        MODEL_METHODS.add(name)
    if solves_lps and name not in LP_METHODS:
        LP_METHODS = (*LP_METHODS, name)


# ============================================================================= ensembles
ENSEMBLE_BASES: dict[str, TrainFn] = {"h-alp": train_h_alp, "h-ralp": train_h_ralp}
_ENSEMBLE_NAME = re.compile(r"(h-alp|h-ralp)-ens([2-9])")


def ensemble_method(name: str) -> tuple[str, int] | None:
    """``(base, K)`` of an ensemble method name, ``"h-alp-ens3"`` → ``("h-alp", 3)`` (bases
    ``h-alp`` and ``h-ralp``, K in 2..9); ``None`` for any other name."""
    m = _ENSEMBLE_NAME.fullmatch(str(name))
    return None if m is None else (m.group(1), int(m.group(2)))


def train_ensemble(domain, samples: Samples, s: Mapping[str, Any], rng=None, *, k: int = 3,
                   base: str = "h-alp"):
    """A bootstrap ensemble of ``k`` members of ``base`` (``"h-alp"`` or ``"h-ralp"``, with its
    settings ``s`` and LP options): member ``r`` learns from ``len(samples)`` transitions drawn
    with replacement from ``samples`` (Efron's bootstrap; the draws come from ``rng``, so the
    ensemble is deterministic for a generator state), over *one* feature map fitted on all the
    samples (the members must share it to vote, :class:`~hswarm.ensemble.EnsemblePolicy`).

    Returns ``(EnsemblePolicy, info)``, ``info`` as :func:`train`'s with ``lp_seconds`` and
    ``n_lps`` summed over the members.  An LP failure of any member propagates (the run is an LP
    failure, as for the base method), with a note naming the member.
    """
    if base not in ENSEMBLE_BASES:
        raise ValueError(f"ensemble base {base!r} is unknown: choose one of "
                         f"{sorted(ENSEMBLE_BASES)}")
    if int(k) != k or k < 2:
        raise ValueError(f"k={k!r} is invalid: an ensemble needs an integer k >= 2 members")
    t0 = time.perf_counter()
    rng = np.random.default_rng(0) if rng is None else rng
    fmap = feature_map(s).fit(samples.s)  # one map for every member: fitted on all the samples
    n = len(samples)
    draws = [np.sort(rng.integers(0, n, n)) for _ in range(int(k))]  # n draws with replacement
    members, infos = [], []
    for r, idx in enumerate(draws):
        try:
            pol, info = ENSEMBLE_BASES[base](domain, samples.subset(idx), s, rng, fmap=fmap)
        except (lp.LPError, ValueError) as exc:
            exc.add_note(f"{base}-ens{k}: LP of ensemble member {r} of {k} (bootstrap resample)")
            raise
        pol.method = base
        pol.summary = {"member": r, "bootstrap_distinct": int(np.unique(idx).size)}
        members.append(pol)
        infos.append(info)
    policy = EnsemblePolicy(members, method=f"{base}-ens{int(k)}",
                            summary={"base": base, "K": int(k), "bootstrap": "transitions",
                                     "n_samples": n})
    info = {
        "train_seconds": time.perf_counter() - t0,
        "lp_seconds": float(sum(i["lp_seconds"] for i in infos)),
        "n_samples": n,
        "n_lps": int(sum(i["n_lps"] for i in infos)),
        "rank": int(min(i["rank"] for i in infos)),
        "k": int(fmap.k),
    }
    return policy, info


def _register_ensemble(name: str) -> bool:
    """Register an ensemble method name on first use; ``False`` if ``name`` is none."""
    parsed = ensemble_method(name)
    if parsed is None:
        return False
    if name not in METHODS:
        base, k = parsed
        register_method(name, functools.partial(train_ensemble, k=k, base=base),
                        settings_of=base, solves_lps=True)
    return True


def known_method(name: str) -> bool:
    """Whether ``name`` is a method (an ensemble name ``h-alp-ensK`` is registered on the way)."""
    return name in METHODS or _register_ensemble(name)


for _name in ("h-alp-ens3", "h-ralp-ens3"):
    _register_ensemble(_name)


def infeasible_reason(domain, method: str, s: Mapping[str, Any]) -> str | None:
    """Why a method cannot be run on a domain (exhaustive search over too many actions)."""
    if method in MODEL_METHODS and domain.code.n_actions > int(s["max_actions"]):
        return (f"{method} searches all {domain.code.n_actions} actions through the model at "
                f"every decision (max_actions={s['max_actions']})")
    return None


def train(domain, method: str, samples: Samples, settings_: Mapping[str, Any],
          rng: np.random.Generator | None = None):
    """Train ``method`` on ``samples``: ``(policy, info)`` with ``info`` holding
    ``train_seconds, lp_seconds, n_samples, n_lps, rank, k``."""
    _check_method(method)
    missing = [k for k in ("grid", "sigma", "pca") if k not in settings_]
    if missing:
        raise ValueError(f"settings lack {missing}: build them with settings(domain, method)")
    if rng is None and settings_.get("perturb") is not None:
        rng = np.random.default_rng(0)
    return METHODS[method](domain, samples, settings_, rng)


def train_policy(domain_name: str, method: str = "h-alp", episodes: int = 50, seed: int = 0,
                 preset: str = "paper", run: int = 0, **overrides
                 ) -> HPolicy | EnsemblePolicy:
    """Train a policy with the paper's settings for a domain (run ``run`` of a sweep).

    ``overrides`` are flat settings (``start_spread=0.01``, ``sigma=5``, ``psi=1``); the samples
    are those of ``hswarm experiment --seed seed`` at (``episodes``, ``run``), so the policy is
    the one that sweep trained.  Returns an :class:`HPolicy` (a ``VModelPolicy`` for ``ralp``,
    an :class:`EnsemblePolicy` for ``h-alp-ensK`` / ``h-ralp-ensK``, K in 2..9).
    """
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes={episodes!r} is invalid: need a positive integer")
    key = domain_key(domain_name)
    dom = make_domain(key, overrides, preset)
    s = settings(key, method, overrides, preset)
    samples = collect(dom, int(episodes), seed, run)
    policy, info = train(dom, method, samples, s, train_rng(seed, episodes, run))
    if isinstance(policy, HPolicy | EnsemblePolicy):
        # |H_i1 − H_i0| over the training states (s and s'), per dimension and member: the
        # plant's bounded vote clips each copy's margin to its maximum, and flip:P draws from it
        S = np.vstack([samples.s, samples.s2])
        M = (policy.member_margins(S) if isinstance(policy, EnsemblePolicy)
             else policy.margins(S))
        describe(policy, domain=key, episodes=int(episodes), seed=int(seed), run=int(run),
                 preset=preset, margin_profile=margin_profile(M))
    return policy


def describe(policy, **fields) -> None:
    """Set ``policy.summary`` to its training summary without timings, plus ``fields``: the
    policy id hashes the summary, and the same training must give the same id (the timings stay
    in ``info``, which hswarm experiment records)."""
    kept = {k: v for k, v in policy.summary.items() if not k.endswith("_seconds")}
    policy.summary = dict(kept, **fields)


register_method("h-ralp-cv", train_h_ralp_cv, settings_of="h-ralp", solves_lps=True)
register_method("h-alp-refine", train_h_alp_refine, settings_of="h-alp", solves_lps=True)


def train_random_orthonormal(domain, samples: Samples, s: Mapping[str, Any], rng=None,
                             cutoff: float = 1e-10):
    """Floor: N(0, 1) coordinates in the orthonormal basis of the h-alp features' span on the
    samples (the basis H-ALP solves in): state-dependent random bits, not a near-constant action
    (``results/sensitivity/floor.py``'s floor as a method)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng() if rng is None else rng
    fmap = feature_map(s).fit(samples.s)
    M = np.vstack([fmap.transform(samples.s), fmap.transform(samples.s2)])
    _, sv, Vt = np.linalg.svd(M, full_matrices=False)
    r = int(np.sum(sv > cutoff * sv[0]))
    T = Vt[:r].T / sv[:r] * np.sqrt(M.shape[0])
    W = np.einsum("kr,dxr->dxk", T, rng.standard_normal((domain.code.d, 2, r)))
    pol = HPolicy(fmap, domain.code, W, gamma=domain.gamma, method="random-orthonormal")
    return pol, info_without_lp(t0, samples, fmap.k)


register_method("random-orthonormal", train_random_orthonormal, settings_of="h-alp")

# P&L-2011 and the floor baselines (hswarm.lab.baselines) join the registry.
from hswarm.lab import baselines as _baselines  # noqa: E402

_baselines.register(__import__(__name__, fromlist=["METHODS"]))
