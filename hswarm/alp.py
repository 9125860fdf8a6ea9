"""Learning V and H from (s, a, r, s', done) samples by approximate linear programming.

Read next to the paper (Pazis & Parr 2011):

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

Options (the bicycle findings of ARCHITECTURE.md, all off by default = the literal reading):
``nonneg`` (H ≥ 0 / V ≥ 0 on every sampled state; valid when all rewards are ≥ 0),
``weight_bound`` (a box on the LP's coordinates), ``objective="face"`` (sum each face's objective
only over its constrained samples), ``orthonormal`` (solve in an orthonormal basis of the feature
span on the samples — the LP is invariant to it unless ψ or a box is given — with a relative
singular-value cut-off), ``perturb`` (§4.2: a random constant in (0, ε) added to every reward),
``constraint_generation`` (solve on a subset of the sample constraints, add the most violated
ones, repeat), ``backend`` and ``jobs`` (independent per-dimension LPs in worker processes),
``presolve`` (HiGHS presolve; off by default: on these dense LPs it cost 1.0-2.8x the solve
time and changed no optimum, measured in docs/learning.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from hswarm import lp
from hswarm.codes import ActionCode
from hswarm.policy import HPolicy
from hswarm.samples import Samples

DEFAULT_BACKEND = "highs"  # see docs/learning.md: faster with the L1 bound, no NumericalError
OBJECTIVES = ("all", "face")
_ADVICE = (
    "what to do: more samples (terminal samples bound the values), regularise (h_ralp/ralp "
    "with psi=...), nonneg=True (valid when all rewards are >= 0), a weight box "
    "(weight_bound=...), or smoother features (fewer RBFs, larger sigma, orthonormal=True)"
)


# ==================================================================== results
@dataclass
class LPStats:
    """One LP as solved: its name, size, solver seconds (summed over constraint-generation
    rounds), iterations, rounds (0 = direct solve) and active rows at the end."""

    name: str
    rows: int
    cols: int
    seconds: float
    iterations: int
    backend: str
    rounds: int = 0
    active_rows: int = 0
    round_seconds: list[float] = field(default_factory=list)  # per constraint-generation solve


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
    options: dict = field(default_factory=dict)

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
    options: dict = field(default_factory=dict)


# ==================================================================== options and data
@dataclass
class _Opts:
    backend: str
    nonneg: bool
    weight_bound: float | None
    objective: str
    orthonormal: bool
    svd_cutoff: float
    svd_rank: int | None
    constraint_generation: bool | str
    cg_threshold: int
    cg_init: int | None
    cg_add: int | None
    cg_tol: float
    cg_bound: float
    cg_max_rounds: int
    jobs: int
    time_limit: float | None
    presolve: bool = False

    def public(self) -> dict:
        return dict(self.__dict__)


def _options(psi, **kw) -> _Opts:
    if kw["backend"] not in lp.BACKENDS:
        raise ValueError(f"backend={kw['backend']!r} is unknown: use one of {lp.BACKENDS}")
    if kw["objective"] not in OBJECTIVES:
        raise ValueError(f"objective={kw['objective']!r} is unknown: use one of {OBJECTIVES}")
    wb = kw["weight_bound"]
    if wb is not None and not (np.isfinite(wb) and wb > 0):
        raise ValueError(f"weight_bound={wb!r} is invalid: need a finite bound > 0 (or None)")
    if psi is not None and not (np.isfinite(psi) and psi > 0):
        raise ValueError(f"psi={psi!r} is invalid: need a finite L1 bound > 0 (or None)")
    if kw["orthonormal"] is None:  # auto: only where the LP is invariant to the basis
        kw["orthonormal"] = psi is None and wb is None
    elif kw["orthonormal"] and psi is not None:
        raise ValueError(
            "orthonormal=True with psi: the L1 bound is not invariant to a change of basis; "
            "use orthonormal=False (or None) with psi"
        )
    if kw["constraint_generation"] not in (True, False, "auto"):
        raise ValueError("constraint_generation must be True, False or 'auto'")
    if int(kw["jobs"]) < 1:
        raise ValueError(f"jobs={kw['jobs']!r} is invalid: need >= 1")
    kw["jobs"] = int(kw["jobs"])
    return _Opts(**kw)


@dataclass
class _Data:
    """Features of the samples in the LP's basis: ``Psi = Phi @ T`` (T = identity or the
    orthonormalising map), rewards (perturbed), bootstrap mask, sampled bits."""

    Psi: np.ndarray  # (n, p) features of s
    Psi2: np.ndarray  # (n, p) features of s2
    Psi_all: np.ndarray | None  # (m, p) every sampled state (s and live s2); None unless nonneg
    r: np.ndarray
    live: np.ndarray  # 1 - done, as float
    gamma: float
    T: np.ndarray | None  # (k, p) basis map: w = T @ u
    rank: int
    const: int | None  # index of the constant coordinate (feature basis only)

    @property
    def n(self) -> int:
        return int(self.r.size)

    def to_features(self, u: np.ndarray) -> np.ndarray:
        return u if self.T is None else self.T @ u


def _prepare(samples: Samples, fmap, gamma: float, opts: _Opts, perturb, rng) -> _Data:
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
            f"hold r = {r.min():g}; shift the rewards or use nonneg=False"
        )
    try:
        Phi, Phi2 = fmap.transform(samples.s), fmap.transform(samples.s2)
    except RuntimeError as exc:
        raise ValueError(f"feature map not ready ({exc}): call fmap.fit(samples.s)") from None
    live = (~samples.done).astype(float)
    M = None  # every sampled state once: needed for the basis and the nonneg rows only
    if opts.orthonormal or opts.nonneg:
        M = np.unique(np.vstack([Phi, Phi2[samples.done == 0]]), axis=0)
    T, const, rank = None, getattr(fmap, "constant_index", None), fmap.k
    if opts.orthonormal:
        # Orthonormal basis of span(φ) on the sampled states: M = U S Vᵀ, T = V_r S_r⁻¹ √m, so
        # the new features Ψ = Φ T have unit-RMS orthogonal columns.  Plain ALP depends on the
        # features only through their span, so the solution is the same (up to the cut-off).
        _, S, Vt = np.linalg.svd(M, full_matrices=False)
        rank = int(np.sum(S > opts.svd_cutoff * S[0])) if opts.svd_rank is None else opts.svd_rank
        rank = max(1, min(rank, int(np.sum(S > 0))))
        T = Vt[:rank].T / S[:rank] * np.sqrt(M.shape[0])
        Phi, Phi2, M, const = Phi @ T, Phi2 @ T, M @ T, None
    return _Data(Phi, Phi2, M, r, live, float(gamma), T, rank, const)


# ==================================================================== the LP engine
def _solve(
    name: str,
    c: np.ndarray,
    G,
    h: np.ndarray,
    opts: _Opts,
    *,
    l1: tuple[np.ndarray, float] | None = None,
    boxed: int | None = None,
) -> tuple[np.ndarray, LPStats]:
    """``min cᵀx s.t. G x ≥ h`` (+ ``weight_bound`` box on the first ``boxed`` variables, all by
    default, + ``Σ_{j∈J} |x_j| ≤ ψ`` for ``l1 = (J, ψ)``).

    The L1 bound uses the split ``x_J = p − q``, ``p, q ≥ 0``, ``Σ p + Σ q ≤ ψ`` (one extra row).
    Rows of G are handed to the solver directly, or by constraint generation; the split's
    extra columns are built only for the rows handed to the solver.
    """
    n_x = c.size
    lo, hi = np.full(n_x, -np.inf), np.full(n_x, np.inf)
    if opts.weight_bound is not None:
        lo[:boxed], hi[:boxed] = -opts.weight_bound, opts.weight_bound
    A_x = b_x = None
    J = None
    if l1 is not None:
        J, psi = l1
        c = np.concatenate([c, -c[J]])  # x_J = p - q: columns of q are minus those of p
        lo_q, hi_q = (
            np.zeros(J.size),
            np.full(J.size, np.inf if opts.weight_bound is None else opts.weight_bound),
        )
        lo[J] = 0.0
        lo, hi = np.concatenate([lo, lo_q]), np.concatenate([hi, hi_q])
        row = np.zeros(c.size)
        row[J], row[n_x:] = 1.0, 1.0
        A_x, b_x = row[None, :], np.array([psi])

    def rows(idx):
        """Constraint rows ``idx`` in the solver's variables (``[p, q]`` with the split)."""
        Gi = G[idx]
        if J is None:
            return sp.csr_matrix(Gi)
        if sp.issparse(Gi):
            return sp.hstack([Gi, -Gi[:, J]], format="csr")
        return sp.csr_matrix(np.hstack([Gi, -Gi[:, J]]))

    def merge(z: np.ndarray) -> np.ndarray:
        """The solver's variables back to x (``x_J = p − q``)."""
        if J is None:
            return z
        x = z[:n_x].copy()
        x[J] -= z[n_x:]
        return x

    m = G.shape[0]
    use_cg = opts.constraint_generation is True or (
        opts.constraint_generation == "auto" and m > opts.cg_threshold
    )
    try:
        if use_cg:
            x, stats = _solve_cg(name, c, G, h, lo, hi, A_x, b_x, opts, rows, merge)
        else:
            A = sp.vstack([-rows(slice(None))] + ([sp.csr_matrix(A_x)] if A_x is not None else []))
            b = np.concatenate([-h] + ([b_x] if b_x is not None else []))
            res = lp.solve(
                c,
                A,
                b,
                bounds=np.column_stack([lo, hi]),
                backend=opts.backend,
                time_limit=opts.time_limit,
                presolve=opts.presolve,
            )
            x = merge(res.x)
            stats = LPStats(name, m, c.size, res.seconds, res.iterations, opts.backend, 0, m)
    except lp.LPError as exc:
        raise type(exc)(f"{name}: {exc}\n  {_ADVICE}", exc.result) from None
    return x, stats


def _solve_cg(name, c, G, h, lo, hi, A_x, b_x, opts: _Opts, rows, merge):
    """Constraint generation: solve on a subset of the rows of ``G x ≥ h``, add the most
    violated rows, repeat until none is violated by more than ``cg_tol`` (relative to max |h|).

    ``rows(idx)`` gives rows in the solver's variables and ``merge(z)`` maps a solution back to
    x, so the violations are one product with G.  Variables without a bound get a temporary box
    ``±cg_bound`` so that the subset LPs stay bounded; if it is still active at the end, the
    full LP is (numerically) unbounded.  At convergence the subset optimum is feasible for every
    row, hence optimal for the full LP.  Returns ``(x, stats)``.
    """
    m = G.shape[0]
    n_z = c.size
    temp_lo, temp_hi = ~np.isfinite(lo), ~np.isfinite(hi)
    lo_t, hi_t = np.where(temp_lo, -opts.cg_bound, lo), np.where(temp_hi, opts.cg_bound, hi)
    bounds = np.column_stack([lo_t, hi_t])
    active = np.zeros(m, dtype=bool)
    n0 = min(m, opts.cg_init or max(4 * n_z, 1000))
    active[np.linspace(0, m - 1, n0).astype(np.int64)] = True  # spread over the data
    n_add = opts.cg_add or max(n_z, 100)
    tol = opts.cg_tol * max(1.0, float(np.abs(h).max()))
    Gs = sp.csr_matrix(G) if sp.issparse(G) else G
    seconds, iters, rounds, per_round = 0.0, 0, 0, []
    while True:
        idx = np.flatnonzero(active)
        A = sp.vstack([-rows(idx)] + ([sp.csr_matrix(A_x)] if A_x is not None else []))
        b = np.concatenate([-h[idx]] + ([b_x] if b_x is not None else []))
        res = lp.solve(c, A, b, bounds=bounds, backend=opts.backend, time_limit=opts.time_limit,
                       presolve=opts.presolve)
        seconds += res.seconds
        per_round.append(res.seconds)
        iters += res.iterations
        z = res.x
        viol = h - Gs @ merge(z)  # > 0: row violated
        viol[active] = -np.inf
        cand = np.flatnonzero(viol > tol)
        if cand.size == 0:
            break
        rounds += 1
        if rounds > opts.cg_max_rounds:
            raise lp.LPInaccurate(
                f"constraint generation did not converge in {opts.cg_max_rounds} rounds "
                f"({int(active.sum())} of {m} rows active); raise cg_max_rounds or cg_add, or "
                "use constraint_generation=False"
            )
        active[cand[np.argsort(-viol[cand])[:n_add]]] = True
    hit = (temp_lo & (z <= -0.999 * opts.cg_bound)) | (temp_hi & (z >= 0.999 * opts.cg_bound))
    if np.any(hit):
        raise lp.LPUnbounded(
            f"LP unbounded: with every sample constraint satisfied, {int(hit.sum())} variables "
            f"still sit on the temporary box +-cg_bound={opts.cg_bound:g} of constraint "
            "generation (raise cg_bound if the values are really that large)"
        )
    return merge(z), LPStats(
        name, m, n_z, seconds, iters, opts.backend, rounds, int(active.sum()), per_round
    )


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
            shared["data"], shared["bits"], key, shared["opts"], shared["v_vars"], shared["method"]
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


def _l1_group(data: _Data, p: int, psi: float | None, offset: int = 0):
    """``(J, ψ)``: the L1-bounded coordinates (all but the constant), or ``None``."""
    if psi is None:
        return None
    J = np.array([j for j in range(p) if j != data.const], dtype=np.int64) + offset
    return J, float(psi)


# ==================================================================== RALP (V)
def ralp(
    samples: Samples,
    fmap,
    gamma: float,
    psi: float | None = None,
    *,
    backend: str = DEFAULT_BACKEND,
    nonneg: bool = False,
    weight_bound: float | None = None,
    orthonormal: bool | None = None,
    svd_cutoff: float = 1e-8,
    svd_rank: int | None = None,
    perturb: float | None = None,
    rng: np.random.Generator | None = None,
    constraint_generation: bool | str = "auto",
    cg_threshold: int = 5000,
    cg_init: int | None = None,
    cg_add: int | None = None,
    cg_tol: float = 1e-7,
    cg_bound: float = 1e6,
    cg_max_rounds: int = 200,
    time_limit: float | None = None,
    presolve: bool = False,
) -> RALPResult:
    """V by (regularised) ALP: §2.2 with sampled constraints, RALP's L1 bound ψ (Petrik 2010).

    ``psi=None`` is plain ALP.  ``orthonormal=None`` (default) re-expresses the features in an
    orthonormal basis of their span exactly when the LP is invariant to it (no ψ, no box).
    Constraint generation runs when there are more than ``cg_threshold`` constraint rows
    (``constraint_generation="auto"``) or always (``True``).
    """
    t0 = time.perf_counter()
    opts = _options(
        psi,
        backend=backend,
        nonneg=nonneg,
        weight_bound=weight_bound,
        objective="all",
        orthonormal=orthonormal,
        svd_cutoff=svd_cutoff,
        svd_rank=svd_rank,
        constraint_generation=constraint_generation,
        cg_threshold=cg_threshold,
        cg_init=cg_init,
        cg_add=cg_add,
        cg_tol=cg_tol,
        cg_bound=cg_bound,
        cg_max_rounds=cg_max_rounds,
        jobs=1,
        time_limit=time_limit,
        presolve=presolve,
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
        options=dict(opts.public(), psi=psi, perturb=perturb),
    )


def _ralp_lp(data: _Data, psi, opts: _Opts, name: str) -> tuple[np.ndarray, LPStats]:
    # min Σ_j φ(s_j)ᵀw   s.t.  (φ(s_j) − γ(1 − done_j) φ(s'_j))ᵀ w ≥ r_j      (§2.2, one row/sample)
    c = data.Psi.mean(axis=0)  # the mean: same optimum as the sum, better scaled
    G = data.Psi - data.gamma * data.live[:, None] * data.Psi2
    h = data.r
    if opts.nonneg:  # V ≥ 0 on every sampled state (valid when rewards are ≥ 0)
        G, h = np.vstack([G, data.Psi_all]), np.concatenate([h, np.zeros(len(data.Psi_all))])
    return _solve(name, c, G, h, opts, l1=_l1_group(data, c.size, psi))


# ==================================================================== H-ALP / H-RALP
def _joint_lp(data: _Data, bits: np.ndarray, i: int, opts: _Opts, v_vars: bool, method: str):
    """§4.1's LP for dimension i: weights of H_i0 and H_i1 (and V_j with ``v_vars``)."""
    Psi, Psi2, p, n, g = data.Psi, data.Psi2, data.Psi.shape[1], data.n, data.gamma
    b = bits[:, i]
    face = [(b == 0).astype(float)[:, None], (b == 1).astype(float)[:, None]]
    for x in (0, 1):
        if not face[x].any():
            raise ValueError(
                f"{method} dimension {i}: no sample has bit {i} = {x}, so face {i}{x} is "
                "unconstrained; sample actions that cover both faces of every dimension"
            )
    if opts.objective == "all":  # Σ_j H_i0(s_j) + Σ_j H_i1(s_j) over every sample
        c = np.concatenate([Psi.mean(axis=0), Psi.mean(axis=0)])
    else:  # per face: each face's objective only over the samples it constrains
        c = np.concatenate([(face[0] * Psi).sum(0) / n, (face[1] * Psi).sum(0) / n])
    live = np.flatnonzero(data.live > 0)
    if not v_vars:
        # V_j ≥ H_iy(s'_j) substituted: H_ib(s_j) − γ(1−done_j) H_iy(s'_j) ≥ r_j, y = 0, 1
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
        x, stats = _solve(f"{method} dimension {i} (joint LP of faces {i}0/{i}1)", c, G, h, opts)
        return x[:p], x[p:], stats
    # Literal form: variables [w0, w1, V_j for live j]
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
        boxed=2 * p,  # the box is on weights, not on V
    )
    return x[:p], x[p : 2 * p], stats


def _trivial_lp(data: _Data, bits, V, i: int, x: int, psi, opts: _Opts, method: str):
    """§4.1's trivial LP of face ix with V fixed: H_ix(s_j) ≥ r_j + γ(1 − done_j) V_j."""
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
    return _solve(name, c, G, h, opts, l1=_l1_group(data, c.size, psi))


def _common(samples, fmap, code, gamma, psi, perturb, rng, **kw):
    if not isinstance(code, ActionCode):
        raise TypeError(f"code must be an ActionCode, got {type(code).__name__}")
    opts = _options(psi, **kw)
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
        **{k: opts.public()[k] for k in ("nonneg", "weight_bound", "objective", "orthonormal")},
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
        options=dict(opts.public(), **extra),
    )


def h_alp(
    samples: Samples,
    fmap,
    code: ActionCode,
    gamma: float,
    full: bool = False,
    *,
    v_vars: bool = False,
    backend: str = DEFAULT_BACKEND,
    nonneg: bool = False,
    weight_bound: float | None = None,
    objective: str = "all",
    orthonormal: bool | None = None,
    svd_cutoff: float = 1e-8,
    svd_rank: int | None = None,
    perturb: float | None = None,
    rng: np.random.Generator | None = None,
    constraint_generation: bool | str = "auto",
    cg_threshold: int = 5000,
    cg_init: int | None = None,
    cg_add: int | None = None,
    cg_tol: float = 1e-7,
    cg_bound: float = 1e6,
    cg_max_rounds: int = 200,
    jobs: int = 1,
    time_limit: float | None = None,
    presolve: bool = False,
) -> HResult:
    """§6's H-ALP: the joint LP for dimension 0, V from it, two trivial LPs per other dimension.

    ``full=True``: the joint LP for every dimension.  ``v_vars=True``: the literal joint LP
    with one V variable per sampled next state (same optimum, larger).  ``objective="face"``:
    each face's objective sums only over its constrained samples.  See the module docstring
    for the other options; defaults are the literal reading of the paper.
    """
    t0 = time.perf_counter()
    method = "H-ALP (full)" if full else "H-ALP"
    opts, data, bits = _common(
        samples,
        fmap,
        code,
        gamma,
        None,
        perturb,
        rng,
        backend=backend,
        nonneg=nonneg,
        weight_bound=weight_bound,
        objective=objective,
        orthonormal=orthonormal,
        svd_cutoff=svd_cutoff,
        svd_rank=svd_rank,
        constraint_generation=constraint_generation,
        cg_threshold=cg_threshold,
        cg_init=cg_init,
        cg_add=cg_add,
        cg_tol=cg_tol,
        cg_bound=cg_bound,
        cg_max_rounds=cg_max_rounds,
        jobs=jobs,
        time_limit=time_limit,
        presolve=presolve,
    )
    joint = [_joint_lp(data, bits, i, opts, v_vars, method) for i in range(1)]
    w0, w1, st = joint[0]
    # §6: "calculate an approximate V from that": V_j = max(H_00(s'_j), H_01(s'_j)), 0 if done
    V = np.maximum(data.Psi2 @ w0, data.Psi2 @ w1) * data.live
    U, lps = [(w0, w1)], [st]
    if full:
        shared = {"data": data, "bits": bits, "opts": opts, "v_vars": v_vars, "method": method}
        rest = _map([("joint", i) for i in range(1, code.d)], shared, opts.jobs)
        U += [(a, b) for a, b, _ in rest]
        lps += [s for _, _, s in rest]
    else:
        faces = [(i, x) for i in range(1, code.d) for x in (0, 1)]
        shared = {"data": data, "bits": bits, "V": V, "psi": None, "opts": opts, "method": method}
        rest = _map([("trivial", ix) for ix in faces], shared, opts.jobs)
        for j in range(0, len(rest), 2):
            U.append((rest[j][0], rest[j + 1][0]))
            lps += [rest[j][1], rest[j + 1][1]]
    return _finish(
        method,
        data,
        opts,
        fmap,
        code,
        gamma,
        U,
        V,
        lps,
        t0,
        len(samples),
        {"full": bool(full), "v_vars": bool(v_vars), "perturb": perturb},
    )


def h_ralp(
    samples: Samples,
    fmap,
    code: ActionCode,
    gamma: float,
    psi: float,
    *,
    psi_faces: float | None = None,
    backend: str = DEFAULT_BACKEND,
    nonneg: bool = False,
    weight_bound: float | None = None,
    objective: str = "all",
    perturb: float | None = None,
    rng: np.random.Generator | None = None,
    constraint_generation: bool | str = "auto",
    cg_threshold: int = 5000,
    cg_init: int | None = None,
    cg_add: int | None = None,
    cg_tol: float = 1e-7,
    cg_bound: float = 1e6,
    cg_max_rounds: int = 200,
    jobs: int = 1,
    time_limit: float | None = None,
    presolve: bool = False,
) -> HResult:
    """§6's H-RALP: V by RALP with L1 bound ψ, then the two trivial LPs of every dimension with
    the same ψ (the feature basis is kept: the L1 bound is not basis-invariant).

    ``psi_faces`` (not in the paper): another L1 bound for the trivial LPs (``None``: ψ).
    """
    if psi is None:
        raise ValueError("h_ralp needs psi (the L1 bound); for no regularisation use h_alp")
    if psi_faces is not None and not (np.isfinite(psi_faces) and psi_faces > 0):
        raise ValueError(f"psi_faces={psi_faces!r} is invalid: need a finite L1 bound > 0 "
                         "(or None for psi)")
    psi_h = float(psi if psi_faces is None else psi_faces)
    t0 = time.perf_counter()
    opts, data, bits = _common(
        samples,
        fmap,
        code,
        gamma,
        psi,
        perturb,
        rng,
        backend=backend,
        nonneg=nonneg,
        weight_bound=weight_bound,
        objective=objective,
        orthonormal=False,
        svd_cutoff=0.0,
        svd_rank=None,
        constraint_generation=constraint_generation,
        cg_threshold=cg_threshold,
        cg_init=cg_init,
        cg_add=cg_add,
        cg_tol=cg_tol,
        cg_bound=cg_bound,
        cg_max_rounds=cg_max_rounds,
        jobs=jobs,
        time_limit=time_limit,
        presolve=presolve,
    )
    method = "H-RALP"
    wv, st = _ralp_lp(data, psi, opts, f"{method} V (RALP, psi={psi:g})")
    V = (data.Psi2 @ wv) * data.live  # V(s'_j) from RALP, 0 after a terminal transition
    faces = [(i, x) for i in range(code.d) for x in (0, 1)]
    shared = {"data": data, "bits": bits, "V": V, "psi": psi_h, "opts": opts, "method": method}
    rest = _map([("trivial", ix) for ix in faces], shared, opts.jobs)
    U = [(rest[j][0], rest[j + 1][0]) for j in range(0, len(rest), 2)]
    lps = [st] + [s for _, s in rest]
    v_result = RALPResult(
        w=wv,
        objective=float(data.Psi.mean(axis=0) @ wv),
        status="optimal",
        message=st.name,
        psi=psi,
        lp_seconds=[st.seconds],
        lps=[st],
        rank=data.rank,
        seconds=time.perf_counter() - t0,
    )
    res = _finish(
        method,
        data,
        opts,
        fmap,
        code,
        gamma,
        U,
        V,
        lps,
        t0,
        len(samples),
        {"psi": float(psi), "psi_faces": psi_h, "perturb": perturb},
    )
    res.v_result = v_result
    return res
