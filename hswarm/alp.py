"""Learning V and H from (s, a, r, s', done) samples by approximate linear programming.

Read next to the paper (Pazis & Parr 2011); every LP is ``min cᵀx s.t. G x ≥ h`` handed to
:func:`hswarm.lp.solve_ge`, which applies the weight box, the L1 split and constraint generation
(named steps of :mod:`hswarm.lp`, each with its inverse):

* :func:`ralp` — §2.2's ALP with one constraint per sample (§6: "we only have one constraint per
  sampled state"), optionally L1-regularised as in RALP (Petrik et al. 2010)::

      min_w  Σ_j φ(s_j)ᵀw
      s.t.   φ(s_j)ᵀw ≥ r_j + γ (1 − done_j) φ(s'_j)ᵀw      for every sample j
             ‖w without the constant‖₁ ≤ ψ                   (RALP; ψ = None: plain ALP)

* :func:`h_alp` — §4.1/§6's H-ALP.  Dimension i's LP has weights for the two faces H_i0, H_i1
  and one V per sampled next state, ``V_j ≥ H_i0(s'_j)``, ``V_j ≥ H_i1(s'_j)``::

      min  Σ_j H_i0(s_j) + Σ_j H_i1(s_j)
      s.t. H_ix(s_j) ≥ r_j + γ (1 − done_j) V_j     for every sample j whose action has bit i = x
           V_j ≥ H_i0(s'_j),  V_j ≥ H_i1(s'_j)

  By default V_j is eliminated — ``H_ix(s_j) ≥ r_j + γ H_iy(s'_j)`` for y = 0 and 1, the same
  feasible set for the weights, hence the same optimum, without n extra variables
  (``v_vars=True`` builds the literal form).  §6: the joint LP is solved for the first dimension,
  ``V_j = max_x H_0x(s'_j)`` is taken from it, and every other dimension is two *trivial* LPs::

      min  Σ_j H_ix(s_j)   s.t.  H_ix(s_j) ≥ r_j + γ (1 − done_j) V_j   (samples with bit i = x)

  ``full=True`` solves the joint LP for every dimension instead (the alternative §6 mentions).

* :func:`h_ralp` — §6's H-RALP: RALP for V first, then the two trivial LPs of every dimension
  with the same L1 bound ψ (``psi_faces``: another bound for them, not in the paper).
  ``full=True``: §6's alternative, "a new LP for each dimension separately" — §4.1's joint LP
  of every dimension (as H-ALP's, with its own V_j) under the L1 bound.

The method's own choices are keyword arguments (``psi``, ``psi_faces``, ``full``, ``v_vars``,
``perturb`` with ``rng``: §4.2's random constant in (0, ε) added to every reward).  Everything
else — the solver, constraint generation, and the formulation choices not in the paper
(``nonneg``, ``weight_bound``, ``objective``, ``orthonormal``) — is one
:class:`~hswarm.lp.LPOptions` passed as ``options=`` (defaults: the literal reading)::

    ralp(samples, fmap, gamma, psi=0.1, options=LPOptions(constraint_generation=True))
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from hswarm import lp
from hswarm.codes import ActionCode
from hswarm.lp import DEFAULT_BACKEND, OBJECTIVES, LPOptions, LPStats  # noqa: F401 (re-exported)
from hswarm.policy import HPolicy
from hswarm.samples import Samples

_ADVICE = (
    "what to do: more samples (terminal samples bound the values), regularise (h_ralp/ralp "
    "with psi=...), LPOptions(nonneg=True) (valid when all rewards are >= 0), a weight box "
    "(LPOptions(weight_bound=...)), or smoother features (fewer RBFs, larger sigma, "
    "LPOptions(orthonormal=True))"
)
Options = LPOptions | Mapping | None


# ==================================================================== results
@dataclass
class RALPResult:
    """V weights ``w (k,)`` in the feature map's features."""

    w: np.ndarray
    objective: float
    status: str
    message: str
    psi: float | None
    lp_seconds: list[float]
    lps: list[LPStats]
    rank: int
    seconds: float
    options: dict = field(default_factory=dict)  # LPOptions.to_dict() + the method arguments

    def values(self, fmap, S) -> np.ndarray:
        """``V(s) = φ(s)ᵀw`` of states ``S``."""
        return fmap.transform(S) @ self.w


@dataclass
class HResult:
    """H weights ``W (d, 2, k)`` and the ready :class:`HPolicy` (``policy``)."""

    W: np.ndarray
    policy: HPolicy
    V: np.ndarray  # V at every sample's next state as used by the trivial LPs (0 if done)
    status: str
    message: str
    method: str
    lp_seconds: list[float]
    lps: list[LPStats]
    rank: int
    seconds: float
    v_result: RALPResult | None = None
    options: dict = field(default_factory=dict)  # LPOptions.to_dict() + the method arguments
    v_fmap: object = None  # h_ralp's V features when they differ from the faces' (v_fmap=)


# ==================================================================== options and data
def _options(options: Options, psi: float | None) -> LPOptions:
    """The options for an LP with L1 bound ``psi``; ``orthonormal=None`` resolved to on exactly
    where the LP is invariant to the basis (no ψ, no box)."""
    opts = lp.as_options(options)
    if psi is not None and not (np.isfinite(psi) and psi > 0):
        raise ValueError(f"psi={psi!r} is invalid: need a finite L1 bound > 0 (or None)")
    if opts.orthonormal is None:
        return opts.replace(orthonormal=psi is None and opts.weight_bound is None)
    if opts.orthonormal and psi is not None:
        raise ValueError(
            "LPOptions(orthonormal=True) with psi: the L1 bound is not invariant to a change of "
            "basis; use orthonormal=False (or None) with psi"
        )
    return opts


@dataclass
class _Data:
    """Features of the samples in the LP's basis: ``Psi = Phi @ T`` (T = identity or the
    orthonormal basis), rewards (perturbed), bootstrap mask, sampled bits."""

    Psi: np.ndarray  # (n, p) features of s
    Psi2: np.ndarray  # (n, p) features of s2
    Psi_all: np.ndarray | None  # (m, p) every sampled state (s and live s2); None unless nonneg
    r: np.ndarray
    live: np.ndarray  # 1 - done, as float
    gamma: float
    basis: lp.OrthonormalBasis | None  # w = basis.recover(u); None: the features themselves
    rank: int
    const: int | None  # index of the constant coordinate (feature basis only)

    @property
    def n(self) -> int:
        return int(self.r.size)

    def to_features(self, u: np.ndarray) -> np.ndarray:
        return u if self.basis is None else self.basis.recover(u)


def _prepare(samples: Samples, fmap, gamma: float, opts: LPOptions, perturb, rng) -> _Data:
    if not isinstance(samples, Samples):
        raise TypeError(f"samples must be a hswarm.samples.Samples, got {type(samples).__name__}")
    if len(samples) == 0:
        raise ValueError("no samples: collect (s, a, r, s', done) transitions first")
    if not 0 <= gamma < 1:
        raise ValueError(f"gamma={gamma!r} is invalid: need 0 <= gamma < 1")
    r = np.array(samples.r, dtype=float)
    if perturb is not None:  # §4.2: a random constant in (0, eps_max) added to every reward
        if rng is None:
            raise ValueError("perturb= needs rng= (a numpy Generator) for the random constants")
        if not perturb > 0:
            raise ValueError(f"perturb={perturb!r} is invalid: need eps_max > 0")
        r = r + rng.uniform(0.0, perturb, r.size)
    if opts.nonneg and r.min() < 0:
        raise ValueError(
            f"nonneg=True assumes rewards >= 0 (then every true value is >= 0), but the samples "
            f"hold r = {r.min():g}; shift the rewards or use LPOptions(nonneg=False)"
        )
    try:
        Phi, Phi2 = fmap.transform(samples.s), fmap.transform(samples.s2)
    except RuntimeError as exc:
        raise ValueError(f"feature map not ready ({exc}): call fmap.fit(samples.s)") from None
    live = (~samples.done).astype(float)
    M = None  # every sampled state once: needed for the basis and the nonneg rows only
    if opts.orthonormal or opts.nonneg:
        M = np.unique(np.vstack([Phi, Phi2[samples.done == 0]]), axis=0)
    basis, const, rank = None, getattr(fmap, "constant_index", None), fmap.k
    if opts.orthonormal:  # Ψ = Φ T: same ALP solution, better conditioned (lp.OrthonormalBasis)
        basis = lp.OrthonormalBasis.fit(M, opts.svd_cutoff, opts.svd_rank)
        Phi, Phi2, M = basis.apply(Phi), basis.apply(Phi2), basis.apply(M)
        const, rank = None, basis.rank
    return _Data(Phi, Phi2, M, r, live, float(gamma), basis, rank, const)


def _l1_bound(data: _Data, p: int, psi: float | None) -> lp.L1Split | None:
    """RALP's ``‖w without the constant‖₁ ≤ ψ`` on ``p`` weights (Petrik 2010; §6), or None."""
    if psi is None:
        return None
    J = np.array([j for j in range(p) if j != data.const], dtype=np.int64)
    return lp.L1Split(p, J, float(psi))


def _solve(name: str, c, G, h, opts: LPOptions, *, l1: lp.L1Split | None = None,
           boxed: int | None = None) -> tuple[np.ndarray, LPStats]:
    """``min cᵀx s.t. G x ≥ h`` with ``opts.weight_bound``'s box on the first ``boxed``
    variables (all by default) and the L1 bound ``l1``; a failure names the LP and the remedies."""
    try:
        return lp.solve_ge(c, G, h, opts, box=lp.Box(opts.weight_bound, boxed), split=l1,
                           name=name)
    except lp.LPError as exc:
        raise type(exc)(f"{name}: {exc}\n  {_ADVICE}", exc.result) from None


# ==================================================================== RALP (V)
def ralp(
    samples: Samples,
    fmap,
    gamma: float,
    psi: float | None = None,
    *,
    perturb: float | None = None,
    rng: np.random.Generator | None = None,
    options: Options = None,
) -> RALPResult:
    """V by (regularised) ALP: §2.2 with sampled constraints, RALP's L1 bound ψ (Petrik 2010).

    ``psi=None`` is plain ALP; ``perturb`` (with ``rng``) is §4.2's reward perturbation.
    ``options`` (:class:`LPOptions`): by default the features are re-expressed in an orthonormal
    basis of their span exactly when the LP is invariant to it (no ψ, no box), and constraint
    generation runs above ``cg_threshold`` constraint rows.
    """
    t0 = time.perf_counter()
    opts = _options(options, psi)
    if opts.objective != "all":
        raise ValueError(
            f"LPOptions objective={opts.objective!r} applies to the faces of h_alp/h_ralp; "
            "ralp's V has one objective over every sample: use objective='all'"
        )
    data = _prepare(samples, fmap, gamma, opts, perturb, rng)
    w, stats = _ralp_lp(data, psi, opts, "RALP" if psi is not None else "ALP")
    return RALPResult(
        w=data.to_features(w),
        objective=float(data.Psi.mean(axis=0) @ w),
        status="optimal",
        message=f"{stats.name} solved ({opts.backend}, {stats.rows} rows, rank {data.rank})",
        psi=psi,
        lp_seconds=[stats.seconds],
        lps=[stats],
        rank=data.rank,
        seconds=time.perf_counter() - t0,
        options=dict(opts.to_dict(), psi=psi, perturb=perturb),
    )


def _ralp_lp(data: _Data, psi, opts: LPOptions, name: str) -> tuple[np.ndarray, LPStats]:
    # §2.2 with one row per sample (§6):
    #   min Σ_j φ(s_j)ᵀw   s.t.  (φ(s_j) − γ(1 − done_j) φ(s'_j))ᵀ w ≥ r_j
    c = data.Psi.mean(axis=0)  # the mean: same optimum as the sum, better scaled
    G = data.Psi - data.gamma * data.live[:, None] * data.Psi2
    h = data.r
    if opts.nonneg:  # V ≥ 0 on every sampled state (valid when rewards are ≥ 0; not in the paper)
        G, h = np.vstack([G, data.Psi_all]), np.concatenate([h, np.zeros(len(data.Psi_all))])
    return _solve(name, c, G, h, opts, l1=_l1_bound(data, c.size, psi))  # RALP: + ‖w‖₁ ≤ ψ


# ==================================================================== H-ALP / H-RALP
def _joint_l1(data: _Data, p: int, n_vars: int, psi: float | None) -> lp.L1Split | None:
    """H-RALP's bound on a joint LP: ``‖w_i0‖₁ + ‖w_i1‖₁ ≤ 2ψ`` over both faces' weights
    without their constants (the first ``2p`` of ``n_vars`` variables), or None (H-ALP).  One
    bound on the pair, not one per face: the LP layer takes one L1 row (not in the paper, which
    names this LP but does not solve it: §6)."""
    if psi is None:
        return None
    J = np.array([j for j in range(2 * p) if j % p != data.const], dtype=np.int64)
    return lp.L1Split(n_vars, J, 2.0 * float(psi))


def _joint_lp(data: _Data, bits: np.ndarray, i: int, opts: LPOptions, v_vars: bool, method: str,
              psi: float | None = None):
    """§4.1's LP for dimension i: weights of H_i0 and H_i1 (and V_j with ``v_vars``); ``psi``:
    H-RALP's L1 bound (:func:`_joint_l1`)."""
    Psi, Psi2, p, n, g = data.Psi, data.Psi2, data.Psi.shape[1], data.n, data.gamma
    b = bits[:, i]
    face = [(b == 0).astype(float)[:, None], (b == 1).astype(float)[:, None]]
    for x in (0, 1):
        if not face[x].any():
            raise ValueError(
                f"{method} dimension {i}: no sample has bit {i} = {x}, so face {i}{x} is "
                "unconstrained; sample actions that cover both faces of every dimension"
            )
    if opts.objective == "all":  # §4.1: Σ_j H_i0(s_j) + Σ_j H_i1(s_j) over every sample
        c = np.concatenate([Psi.mean(axis=0), Psi.mean(axis=0)])
    else:  # per face: each face's objective only over the samples it constrains
        c = np.concatenate([(face[0] * Psi).sum(0) / n, (face[1] * Psi).sum(0) / n])
    live = np.flatnonzero(data.live > 0)
    if not v_vars:
        # §4.1 with V_j ≥ H_iy(s'_j) substituted: H_ib(s_j) − γ(1−done_j) H_iy(s'_j) ≥ r_j, y = 0, 1
        rows, rhs = [], []
        for y in (0, 1):
            keep = slice(None) if y == 0 else live  # a terminal sample needs one row only
            blocks = [
                face[x] * Psi - (g * data.live[:, None] * Psi2 if x == y else 0.0) for x in (0, 1)
            ]
            rows.append(np.hstack(blocks)[keep])
            rhs.append(data.r[keep])
        G, h = np.vstack(rows), np.concatenate(rhs)
        if opts.nonneg:  # H_i0, H_i1 ≥ 0 on every sampled state
            Z = np.zeros_like(data.Psi_all)
            G = np.vstack([G, np.hstack([data.Psi_all, Z]), np.hstack([Z, data.Psi_all])])
            h = np.concatenate([h, np.zeros(2 * len(Z))])
        x, stats = _solve(f"{method} dimension {i} (joint LP of faces {i}0/{i}1)", c, G, h, opts,
                          l1=_joint_l1(data, p, 2 * p, psi))
        return x[:p], x[p:], stats
    # §4.1 literally: variables [w0, w1, V_j for live j]
    nl = live.size
    sel = sp.csr_matrix((np.ones(nl), (live, np.arange(nl))), shape=(n, nl))
    Hs = sp.csr_matrix(np.hstack([face[0] * Psi, face[1] * Psi]))
    A1 = sp.hstack([Hs, -g * sel])  # H_ib(s_j) − γ V_j ≥ r_j
    Z = np.zeros((nl, p))
    A2 = sp.hstack([sp.csr_matrix(np.hstack([-Psi2[live], Z])), sp.identity(nl)])  # V ≥ H_i0
    A3 = sp.hstack([sp.csr_matrix(np.hstack([Z, -Psi2[live]])), sp.identity(nl)])  # V ≥ H_i1
    blocks, h = [A1, A2, A3], [data.r, np.zeros(2 * nl)]
    if opts.nonneg:
        Za = np.zeros_like(data.Psi_all)
        na = len(Za)
        blocks += [
            sp.hstack([sp.csr_matrix(np.hstack([data.Psi_all, Za])), sp.csr_matrix((na, nl))]),
            sp.hstack([sp.csr_matrix(np.hstack([Za, data.Psi_all])), sp.csr_matrix((na, nl))]),
        ]
        h.append(np.zeros(2 * na))
    G = sp.vstack(blocks, format="csr")
    c = np.concatenate([c, np.zeros(nl)])
    x, stats = _solve(
        f"{method} dimension {i} (joint LP with V variables)",
        c,
        G,
        np.concatenate(h),
        opts,
        l1=_joint_l1(data, p, 2 * p + nl, psi),
        boxed=2 * p,  # the box is on weights, not on V
    )
    return x[:p], x[p : 2 * p], stats


def _trivial_lp(data: _Data, bits, V, i: int, x: int, psi, opts: LPOptions, method: str):
    """§3.3/§4.1's trivial LP of face ix with V fixed: H_ix(s_j) ≥ r_j + γ(1 − done_j) V_j."""
    mask = bits[:, i] == x
    if not mask.any():
        raise ValueError(
            f"{method} dimension {i}, face {x}: no sample has bit {i} = {x}; sample actions "
            "that cover both faces of every dimension"
        )
    Psi = data.Psi
    c = Psi.mean(axis=0) if opts.objective == "all" else Psi[mask].sum(axis=0) / data.n
    G = Psi[mask]
    h = data.r[mask] + data.gamma * data.live[mask] * V[mask]
    if opts.nonneg:
        G, h = np.vstack([G, data.Psi_all]), np.concatenate([h, np.zeros(len(data.Psi_all))])
    name = f"{method} dimension {i}, face {x} (trivial LP, {int(mask.sum())} samples)"
    return _solve(name, c, G, h, opts, l1=_l1_bound(data, c.size, psi))  # H-RALP: + ‖w‖₁ ≤ ψ


def _common(samples, fmap, code, gamma, psi, perturb, rng, options):
    if not isinstance(code, ActionCode):
        raise TypeError(f"code must be an ActionCode, got {type(code).__name__}")
    opts = _options(options, psi)
    data = _prepare(samples, fmap, gamma, opts, perturb, rng)
    if samples.a.size and samples.a.max() >= code.n_actions:
        raise ValueError(
            f"samples hold vertex {int(samples.a.max())} but the code has {code.n_actions}"
        )
    return opts, data, code.bits_of(samples.a)


def _finish(method, data, opts, fmap, code, gamma, U, V, lps, t0, n_samples, extra) -> HResult:
    W = np.stack([[data.to_features(u) for u in pair] for pair in U])  # (d, 2, k)
    secs = [s.seconds for s in lps]
    summary = {
        "n_samples": n_samples,
        "backend": opts.backend,
        "rank": data.rank,
        "lp_seconds": float(sum(secs)),
        "n_lps": len(lps),
        **extra,
        **{k: getattr(opts, k) for k in ("nonneg", "weight_bound", "objective", "orthonormal")},
    }
    policy = HPolicy(fmap, code, W, gamma=gamma, method=method, summary=summary)
    return HResult(
        W=W,
        policy=policy,
        V=V,
        status="optimal",
        message=f"{method}: {len(lps)} LPs solved ({opts.backend}, {sum(secs):.3g} s solving)",
        method=method,
        lp_seconds=secs,
        lps=lps,
        rank=data.rank,
        seconds=time.perf_counter() - t0,
        options=dict(opts.to_dict(), **extra),
    )


def h_alp(
    samples: Samples,
    fmap,
    code: ActionCode,
    gamma: float,
    full: bool = False,
    *,
    v_vars: bool = False,
    perturb: float | None = None,
    rng: np.random.Generator | None = None,
    options: Options = None,
) -> HResult:
    """§6's H-ALP: the joint LP for dimension 0, V from it, two trivial LPs per other dimension.

    ``full=True``: the joint LP for every dimension.  ``v_vars=True``: the literal joint LP
    with one V variable per sampled next state (same optimum, larger).  ``perturb`` (with
    ``rng``): §4.2's reward perturbation.  ``options``: :class:`LPOptions` (defaults are the
    literal reading of the paper).
    """
    t0 = time.perf_counter()
    method = "H-ALP (full)" if full else "H-ALP"
    opts, data, bits = _common(samples, fmap, code, gamma, None, perturb, rng, options)
    w0, w1, st = _joint_lp(data, bits, 0, opts, v_vars, method)
    # §6: "calculate an approximate V from that": V_j = max(H_00(s'_j), H_01(s'_j)), 0 if done
    V = np.maximum(data.Psi2 @ w0, data.Psi2 @ w1) * data.live
    U, lps = [(w0, w1)], [st]
    if full:  # §6's alternative: a new joint LP for every dimension
        shared = {"data": data, "bits": bits, "opts": opts, "v_vars": v_vars, "method": method}
        rest = _map([("joint", i) for i in range(1, code.d)], shared, opts.jobs)
        U += [(a, b) for a, b, _ in rest]
        lps += [s for _, _, s in rest]
    else:  # §6: "then solve two trivial LPs for each of the remaining dimensions"
        faces = [(i, x) for i in range(1, code.d) for x in (0, 1)]
        shared = {"data": data, "bits": bits, "V": V, "psi": None, "opts": opts, "method": method}
        rest = _map([("trivial", ix) for ix in faces], shared, opts.jobs)
        for j in range(0, len(rest), 2):
            U.append((rest[j][0], rest[j + 1][0]))
            lps += [rest[j][1], rest[j + 1][1]]
    extra = {"full": bool(full), "v_vars": bool(v_vars), "perturb": perturb}
    return _finish(method, data, opts, fmap, code, gamma, U, V, lps, t0, len(samples), extra)


def h_ralp(
    samples: Samples,
    fmap,
    code: ActionCode,
    gamma: float,
    psi: float,
    *,
    psi_faces: float | None = None,
    full: bool = False,
    v_vars: bool = False,
    v_fmap=None,
    perturb: float | None = None,
    rng: np.random.Generator | None = None,
    options: Options = None,
) -> HResult:
    """§6's H-RALP: V by RALP with L1 bound ψ, then the two trivial LPs of every dimension with
    the same ψ (the feature basis is kept: the L1 bound is not basis-invariant).

    ``psi_faces`` (not in the paper): another L1 bound for the faces (``None``: ψ).
    ``full=True``: §6's alternative ("a new LP for each dimension separately"): §4.1's joint LP
    of every dimension, its own V_j ≥ H_iy(s'_j) in place of RALP's V, with the bound
    ``‖w_i0‖₁ + ‖w_i1‖₁ ≤ 2 ψ_faces`` (:func:`_joint_l1`); RALP's V is then not solved
    (``v_result`` None, ``V`` = max of dimension 0's faces).  ``v_vars``: as in :func:`h_alp`.
    ``v_fmap`` (not in the paper, which uses one feature set): a fitted feature map for RALP's V
    (the faces keep ``fmap``); the trivial LPs only read V's values at the next states, so V
    and the faces may live in different bases (``res.v_fmap`` holds it; ``v_result.w`` is in it).
    ``perturb`` (with ``rng``): §4.2's reward perturbation.  ``options``: :class:`LPOptions`.
    """
    if psi is None:
        raise ValueError("h_ralp needs psi (the L1 bound); for no regularisation use h_alp")
    if psi_faces is not None and not (np.isfinite(psi_faces) and psi_faces > 0):
        raise ValueError(f"psi_faces={psi_faces!r} is invalid: need a finite L1 bound > 0 "
                         "(or None for psi)")
    psi_h = float(psi if psi_faces is None else psi_faces)
    t0 = time.perf_counter()
    opts, data, bits = _common(samples, fmap, code, gamma, psi, perturb, rng, options)
    extra = {"psi": float(psi), "psi_faces": psi_h, "perturb": perturb}
    if full:  # §6's alternative: §4.1's joint LP for every dimension, with the L1 bound
        method = "H-RALP (full)"
        shared = {"data": data, "bits": bits, "opts": opts, "v_vars": v_vars, "method": method,
                  "psi": psi_h}
        rest = _map([("joint", i) for i in range(code.d)], shared, opts.jobs)
        U, lps = [(a, b) for a, b, _ in rest], [st for _, _, st in rest]
        # V at the next states as in h_alp: max of dimension 0's faces, 0 if done
        V = np.maximum(data.Psi2 @ U[0][0], data.Psi2 @ U[0][1]) * data.live
        extra.update(full=True, v_vars=bool(v_vars))
        return _finish(method, data, opts, fmap, code, gamma, U, V, lps, t0, len(samples), extra)
    method = "H-RALP"
    # §6: "For H-RALP we first solve for the V-value function" (RALP) ...
    data_v = data
    if v_fmap is not None:  # V in its own features, on the same (perturbed) rewards
        data_v = _prepare(samples, v_fmap, gamma, opts, None, None)
        data_v.r = data.r
        extra.update(v_k=int(v_fmap.k), v_sigma=getattr(v_fmap, "sigma", None))
    wv, st = _ralp_lp(data_v, psi, opts, f"{method} V (RALP, psi={psi:g})")
    V = (data_v.Psi2 @ wv) * data.live  # V(s'_j) from RALP, 0 after a terminal transition
    # ... "and then solve the resulting two LPs for each dimension using the same
    # regularization parameter"
    faces = [(i, x) for i in range(code.d) for x in (0, 1)]
    shared = {"data": data, "bits": bits, "V": V, "psi": psi_h, "opts": opts, "method": method}
    rest = _map([("trivial", ix) for ix in faces], shared, opts.jobs)
    U = [(rest[j][0], rest[j + 1][0]) for j in range(0, len(rest), 2)]
    lps = [st] + [s for _, s in rest]
    v_result = RALPResult(
        w=wv,
        objective=float(data_v.Psi.mean(axis=0) @ wv),
        status="optimal",
        message=st.name,
        psi=psi,
        lp_seconds=[st.seconds],
        lps=[st],
        rank=data_v.rank,
        seconds=time.perf_counter() - t0,
    )
    res = _finish(method, data, opts, fmap, code, gamma, U, V, lps, t0, len(samples), extra)
    res.v_result = v_result
    res.v_fmap = v_fmap
    return res


# ==================================================================== per-dimension LPs in parallel
# Independent per-dimension LPs.  Threads do not pay (the solvers hold the GIL: measured, see
# docs/learning.md), so jobs > 1 uses spawned worker processes that receive the LP data once.
_SHARED: dict = {}


def _init_worker(shared: dict) -> None:
    _SHARED.update(shared)


def _run_lp(shared: dict, item):
    """One per-dimension LP: ``("joint", i)`` or ``("trivial", (i, x))``."""
    kind, key = item
    if kind == "joint":
        return _joint_lp(
            shared["data"], shared["bits"], key, shared["opts"], shared["v_vars"], shared["method"],
            shared.get("psi"),
        )
    return _trivial_lp(
        shared["data"],
        shared["bits"],
        shared["V"],
        key[0],
        key[1],
        shared["psi"],
        shared["opts"],
        shared["method"],
    )


def _run_in_worker(item):
    return _run_lp(_SHARED, item)


def _map(items: list, shared: dict, jobs: int) -> list:
    """``[_run_lp(shared, i) for i in items]``, in ``jobs`` spawned processes if ``jobs > 1``."""
    if jobs == 1 or len(items) < 2:
        return [_run_lp(shared, i) for i in items]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")  # never fork (Zenoh sessions, BLAS threads)
    with ProcessPoolExecutor(
        max_workers=min(jobs, len(items)),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(shared,),
    ) as pool:
        return list(pool.map(_run_in_worker, items))
