"""The one place in hswarm that talks to an LP solver.

``solve`` takes a linear program in the shape of :func:`scipy.optimize.linprog`::

    minimise    c @ x
    subject to  A_ub @ x <= b_ub,   A_eq @ x == b_eq,   lo <= x <= hi

with sparse (or dense) matrices, and hands it to Clarabel (interior point, default) or to HiGHS
through scipy (dual simplex). It returns an :class:`LPResult` with ``x, objective, status,
message, iterations, seconds, backend`` and raises :class:`LPInfeasible`, :class:`LPUnbounded`
or :class:`LPInaccurate` — each message says what to change — unless ``check=False``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

BACKENDS = ("clarabel", "highs")


class LPError(RuntimeError):
    """Base class of LP failures; ``result`` holds what the solver returned."""

    def __init__(self, message: str, result: LPResult | None = None):
        super().__init__(message)
        self.result = result


class LPInfeasible(LPError):
    """No point satisfies the constraints."""


class LPUnbounded(LPError):
    """The objective decreases without bound on the feasible set."""


class LPInaccurate(LPError):
    """The solver stopped before reaching the requested accuracy."""


@dataclass
class LPResult:
    """Outcome of :func:`solve` (shaped like :class:`scipy.optimize.OptimizeResult`)."""

    x: np.ndarray | None
    objective: float
    status: str  # "optimal", "infeasible", "unbounded", "inaccurate"
    message: str
    iterations: int
    seconds: float
    backend: str
    info: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == "optimal"


def _csc(A, n: int, name: str) -> sp.csc_matrix:
    if A is None:
        return sp.csc_matrix((0, n))
    A = sp.csc_matrix(A, dtype=float)
    if A.shape[1] != n:
        raise ValueError(f"{name} has {A.shape[1]} columns but c has {n} entries")
    return A


def _vec(b, m: int, name: str) -> np.ndarray:
    if b is None:
        if m:
            raise ValueError(f"{name} is missing for a matrix with {m} rows")
        return np.zeros(0)
    b = np.asarray(b, dtype=float).ravel()
    if b.shape != (m,):
        raise ValueError(f"{name} has {b.size} entries but its matrix has {m} rows")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"{name} holds NaN or infinite entries")
    return b


def _bounds(bounds, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalise ``bounds`` to arrays ``lo, hi`` (``-inf/inf`` for free)."""
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    if isinstance(bounds, tuple) and len(bounds) == 2 and not np.ndim(bounds[0]) > 0:
        lo, hi = bounds
        lo = -np.inf if lo is None else lo
        hi = np.inf if hi is None else hi
        return np.full(n, float(lo)), np.full(n, float(hi))
    arr = np.array(
        [(-np.inf if a is None else a, np.inf if b is None else b) for a, b in bounds], dtype=float
    )
    if arr.shape != (n, 2):
        raise ValueError(f"bounds must be one (lo, hi) pair or {n} of them, got {arr.shape}")
    return arr[:, 0], arr[:, 1]


_ADVICE = {
    "infeasible": "the constraints contradict each other: check the data (rewards, next states) "
    "and any weight box or L1 bound, which may be too tight",
    "unbounded": "the objective can decrease forever: add constraints (more samples, terminal "
    "samples), bound the weights (regularise with psi, or a weight box), or use smoother features",
    "inaccurate": "the solver lost accuracy: rescale or orthonormalise the features, drop "
    "near-duplicate samples, or try the other backend (backend='highs' / 'clarabel')",
}


def solve(
    c,
    A_ub=None,
    b_ub=None,
    A_eq=None,
    b_eq=None,
    bounds=None,
    *,
    backend: str = "clarabel",
    check: bool = True,
    tol: float = 1e-9,
    time_limit: float | None = None,
    max_iter: int | None = None,
    verbose: bool = False,
    presolve: bool = True,
) -> LPResult:
    """Solve ``min c@x s.t. A_ub x <= b_ub, A_eq x == b_eq, bounds`` with one backend.

    ``bounds`` is ``None`` (all free), one ``(lo, hi)`` pair for every variable, or a list of
    pairs (``None`` for no bound).  With ``check=True`` (default) an infeasible, unbounded or
    inaccurate outcome raises the matching :class:`LPError` subclass.  ``presolve`` switches
    the solver's presolve (HiGHS presolve, Clarabel's ``presolve_enable``).
    """
    c = np.asarray(c, dtype=float).ravel()
    n = c.size
    if n == 0:
        raise ValueError("the LP has no variables")
    if not np.all(np.isfinite(c)):
        raise ValueError("c holds NaN or infinite entries")
    Aub = _csc(A_ub, n, "A_ub")
    Aeq = _csc(A_eq, n, "A_eq")
    bub = _vec(b_ub, Aub.shape[0], "b_ub")
    beq = _vec(b_eq, Aeq.shape[0], "b_eq")
    lo, hi = _bounds(bounds, n)
    if np.any(lo > hi):
        j = int(np.argmax(lo > hi))
        raise LPInfeasible(f"variable {j} has lower bound {lo[j]} above upper bound {hi[j]}")
    if backend == "clarabel":
        res = _clarabel(c, Aub, bub, Aeq, beq, lo, hi, tol, time_limit, max_iter, verbose,
                        presolve)
    elif backend == "highs":
        res = _highs(c, Aub, bub, Aeq, beq, lo, hi, time_limit, max_iter, verbose, presolve)
    else:
        raise ValueError(f"backend={backend!r} is unknown: use one of {BACKENDS}")
    if check and res.status != "optimal":
        cls = {"infeasible": LPInfeasible, "unbounded": LPUnbounded}.get(res.status, LPInaccurate)
        raise cls(
            f"LP {res.status} ({backend}: {res.message}; {n} variables, "
            f"{Aub.shape[0]} inequalities, {Aeq.shape[0]} equalities): {_ADVICE[res.status]}",
            res,
        )
    return res


def _clarabel(c, Aub, bub, Aeq, beq, lo, hi, tol, time_limit, max_iter, verbose,
              presolve=True) -> LPResult:
    import clarabel

    n = c.size
    eye = sp.identity(n, format="csc")
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    # Clarabel's form: A x + s = b, s in a cone.  Equalities -> zero cone; inequalities and
    # finite bounds (-x <= -lo, x <= hi) -> nonnegative cone.
    blocks = [Aeq, Aub, -eye[fin_lo], eye[fin_hi]]
    A = sp.vstack(blocks, format="csc")
    b = np.concatenate([beq, bub, -lo[fin_lo], hi[fin_hi]])
    cones = []
    if Aeq.shape[0]:
        cones.append(clarabel.ZeroConeT(Aeq.shape[0]))
    m_ineq = A.shape[0] - Aeq.shape[0]
    if m_ineq:
        cones.append(clarabel.NonnegativeConeT(m_ineq))
    settings = clarabel.DefaultSettings()
    settings.verbose = verbose
    settings.presolve_enable = bool(presolve)
    settings.tol_gap_abs = settings.tol_gap_rel = tol
    settings.tol_feas = tol
    if time_limit is not None:
        settings.time_limit = float(time_limit)
    if max_iter is not None:
        settings.max_iter = int(max_iter)
    P = sp.csc_matrix((n, n))
    t0 = time.perf_counter()
    solver = clarabel.DefaultSolver(P, c, A, b, cones, settings)
    sol = solver.solve()
    seconds = time.perf_counter() - t0
    name = str(sol.status).split(".")[-1]
    status = {
        "Solved": "optimal",
        "AlmostSolved": "optimal",
        "PrimalInfeasible": "infeasible",
        "AlmostPrimalInfeasible": "infeasible",
        "DualInfeasible": "unbounded",
        "AlmostDualInfeasible": "unbounded",
    }.get(name, "inaccurate")
    x = np.asarray(sol.x, dtype=float) if status == "optimal" else None
    obj = float(c @ x) if x is not None else float("nan")
    return LPResult(x, obj, status, name, int(sol.iterations), seconds, "clarabel")


def _highs(c, Aub, bub, Aeq, beq, lo, hi, time_limit, max_iter, verbose,
           presolve=True) -> LPResult:
    from scipy.optimize import linprog

    options: dict = {"disp": verbose, "presolve": bool(presolve)}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    if max_iter is not None:
        options["maxiter"] = int(max_iter)
    bnds = np.column_stack([np.where(np.isfinite(lo), lo, -np.inf), hi])
    t0 = time.perf_counter()
    r = linprog(
        c,
        A_ub=Aub if Aub.shape[0] else None,
        b_ub=bub if Aub.shape[0] else None,
        A_eq=Aeq if Aeq.shape[0] else None,
        b_eq=beq if Aeq.shape[0] else None,
        bounds=bnds,
        method="highs-ds",
        options=options,
    )
    seconds = time.perf_counter() - t0
    status = {0: "optimal", 2: "infeasible", 3: "unbounded"}.get(r.status, "inaccurate")
    x = np.asarray(r.x, dtype=float) if status == "optimal" and r.x is not None else None
    obj = float(r.fun) if x is not None else float("nan")
    its = int(getattr(r, "nit", 0) or 0)
    return LPResult(x, obj, status, str(r.message), its, seconds, "highs")
