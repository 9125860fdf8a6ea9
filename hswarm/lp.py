"""The one place in hswarm that talks to an LP solver, and the LP reformulations hswarm uses.

``solve`` takes a linear program in the shape of :func:`scipy.optimize.linprog`::

    minimise    c @ x
    subject to  A_ub @ x <= b_ub,   A_eq @ x == b_eq,   lo <= x <= hi

with sparse (or dense) matrices, and hands it to Clarabel (interior point) or to HiGHS through
scipy (dual simplex). It returns an :class:`LPResult` with ``x, objective, status, message,
iterations, seconds, backend`` and raises :class:`LPInfeasible`, :class:`LPUnbounded` or
:class:`LPInaccurate` — each message says what to change — unless ``check=False``.

:mod:`hswarm.alp` writes its programs as ``min cᵀx s.t. G x ≥ h`` (one row per sample) and
hands them to :func:`solve_ge` with :class:`LPOptions`.  Between the two sit named
reformulations, each with its inverse (``recover``) so a solution maps back to the weights:

* :class:`Box` — the weight box ``|x_j| ≤ B`` as variable bounds (no new variables);
* :class:`L1Split` — ``Σ_{j∈J} |x_j| ≤ ψ`` (RALP) as ``x_J = p − q, p, q ≥ 0, Σp + Σq ≤ ψ``;
* :class:`OrthonormalBasis` — features ``Ψ = Φ T`` with orthonormal columns on the samples,
  weights ``w = T u``;
* :func:`constraint_generation` — the same LP solved on a growing subset of its rows; with
  ``LPOptions(warm_start=True)`` and HiGHS, one solver object keeps its basis between rounds and
  the dual simplex restarts from it after the new rows are added (:class:`_WarmHighs`).
"""

from __future__ import annotations

import difflib
import functools
import numbers
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

BACKENDS = ("clarabel", "highs")
DEFAULT_BACKEND = "highs"  # see docs/learning.md: faster with the L1 bound, no NumericalError
OBJECTIVES = ("all", "face")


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


# ==================================================================== options
def _bad(name: str, value, need: str) -> ValueError:
    """The error of a bad option value; ``.option`` names the option."""
    err = ValueError(f"LPOptions {name}={value!r} is invalid: {need}")
    err.option = name
    return err


def _flag(name: str, v) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise _bad(name, v, "need True or False")
    return bool(v)


def _count(name: str, v, *, least: int, optional: bool = False) -> int | None:
    if v is None and optional:
        return None
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral) or v < least:
        raise _bad(name, v, f"need an integer >= {least}" + (" (or None)" if optional else ""))
    return int(v)


def _real(name: str, v, *, positive: bool = True, optional: bool = False,
          below: float | None = None) -> float | None:
    if v is None and optional:
        return None
    ok = (isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
          and np.isfinite(v) and (v > 0 if positive else v >= 0) and (below is None or v < below))
    if not ok:
        need = "need a finite number " + ("> 0" if positive else ">= 0")
        need += f" and < {below:g}" if below is not None else ""
        raise _bad(name, v, need + (" (or None)" if optional else ""))
    return float(v)


@dataclass(frozen=True, kw_only=True)
class LPOptions:
    """How :mod:`hswarm.alp` forms and solves its LPs: one value, passed as ``options=``
    (like :func:`scipy.optimize.minimize`'s ``options``; a plain dict is accepted too).

    Which LP is solved is the method's own arguments (``psi``, ``psi_faces``, ``full``,
    ``v_vars``, ``perturb``: the paper's method) plus the *formulation* options below, which are
    not in the paper (the bicycle findings of ARCHITECTURE.md; off by default = the literal
    reading).  The *solver* options change how the same LP is solved.

    Solver:

    * ``backend`` — ``"highs"`` (dual simplex through scipy) or ``"clarabel"`` (interior point);
    * ``presolve`` — the solver's presolve (off: 1.0-2.8x faster on these dense LPs, same optima);
    * ``tol`` — Clarabel's gap and feasibility tolerance (HiGHS keeps its defaults);
    * ``time_limit`` — seconds per solver call (``None``: none);
    * ``jobs`` — worker processes for the independent per-dimension LPs of ``h_alp``/``h_ralp``;
    * ``constraint_generation`` — ``True``, ``False`` or ``"auto"`` (when the LP has more than
      ``cg_threshold`` rows): solve on a subset of the sample rows, add the ``cg_add`` most
      violated (``None``: ``max(cols, 100)``), starting from ``cg_init`` rows (``None``:
      ``max(4·cols, 1000)``), until no row is violated by more than ``cg_tol`` (relative to
      max |h|); ``cg_bound`` is the temporary box keeping the subset LPs bounded,
      ``cg_max_rounds`` the round limit;
    * ``warm_start`` — constraint generation with ``backend="highs"`` keeps one HiGHS model
      (``highspy``) and re-solves it from the previous round's optimal basis after adding the
      new rows (the basis stays dual feasible, so the dual simplex needs only the iterations the
      new rows cost) instead of building and solving each round's LP from scratch (2.5-4x
      faster on the L1-bounded face LPs, docs/learning.md).  Same LP and the same stopping rule,
      hence the same optimal value; where the optimum is not unique the two paths may stop at
      different optimal vertices.  Ignored by Clarabel and by direct solves.

    Formulation (change which LP):

    * ``nonneg`` — H ≥ 0 (V ≥ 0) on every sampled state; valid when all rewards are ≥ 0;
    * ``weight_bound`` — the box ``|u_j| ≤ B`` on the LP's coordinates (``None``: no box);
    * ``objective`` — ``"all"`` (every face's objective sums over every sample) or ``"face"``
      (over the samples it constrains); H-ALP/H-RALP only, ``ralp`` has one objective;
    * ``orthonormal`` — solve in an orthonormal basis of the feature span on the samples
      (:class:`OrthonormalBasis`); ``None``: exactly where the LP is invariant to it (no ψ, no
      box); ``True`` with ψ is an error (the L1 bound is not basis-invariant);
    * ``svd_cutoff``, ``svd_rank`` — that basis keeps singular values ``> svd_cutoff·s_max``,
      or exactly ``svd_rank`` directions.

    ``replace(**changes)`` gives a modified copy, ``to_dict()``/``from_dict(d)`` a plain,
    JSON-ready record.  Bad names or values raise at construction, naming the option.
    """

    # ---------------------------------------------------------------- solver
    backend: str = DEFAULT_BACKEND
    presolve: bool = False
    tol: float = 1e-9
    time_limit: float | None = None
    jobs: int = 1
    constraint_generation: bool | str = "auto"
    cg_threshold: int = 5000
    cg_init: int | None = None
    cg_add: int | None = None
    cg_tol: float = 1e-7
    cg_bound: float = 1e6
    cg_max_rounds: int = 200
    warm_start: bool = True
    # ---------------------------------------------------------------- formulation
    nonneg: bool = False
    weight_bound: float | None = None
    objective: str = "all"
    orthonormal: bool | None = None
    svd_cutoff: float = 1e-8
    svd_rank: int | None = None

    # Options that change only the path to the same LP's optimum (constraint generation stops
    # only when no row is violated; presolve and processes change no LP): a resumed sweep may
    # change them.  ``backend`` is not among them: an interior point and a simplex return
    # different points of a non-unique optimal face, at different accuracy.
    SAME_LP: ClassVar[frozenset[str]] = frozenset(
        {"constraint_generation", "cg_threshold", "cg_init", "cg_add", "jobs", "presolve",
         "warm_start"})

    def __post_init__(self) -> None:
        set_ = functools.partial(object.__setattr__, self)
        if self.backend not in BACKENDS:
            raise _bad("backend", self.backend, f"use one of {BACKENDS}")
        set_("presolve", _flag("presolve", self.presolve))
        set_("tol", _real("tol", self.tol))
        set_("time_limit", _real("time_limit", self.time_limit, optional=True))
        set_("jobs", _count("jobs", self.jobs, least=1))
        cg = self.constraint_generation
        if not (isinstance(cg, (bool, np.bool_)) or (isinstance(cg, str) and cg == "auto")):
            raise _bad("constraint_generation", cg, "use True, False or 'auto'")
        set_("constraint_generation", cg if isinstance(cg, str) else bool(cg))
        set_("cg_threshold", _count("cg_threshold", self.cg_threshold, least=0))
        set_("cg_init", _count("cg_init", self.cg_init, least=1, optional=True))
        set_("cg_add", _count("cg_add", self.cg_add, least=1, optional=True))
        set_("cg_tol", _real("cg_tol", self.cg_tol, positive=False))
        set_("cg_bound", _real("cg_bound", self.cg_bound))
        set_("cg_max_rounds", _count("cg_max_rounds", self.cg_max_rounds, least=0))
        set_("warm_start", _flag("warm_start", self.warm_start))
        set_("nonneg", _flag("nonneg", self.nonneg))
        set_("weight_bound", _real("weight_bound", self.weight_bound, optional=True))
        if self.objective not in OBJECTIVES:
            raise _bad("objective", self.objective, f"use one of {OBJECTIVES}")
        if self.orthonormal is not None:
            set_("orthonormal", _flag("orthonormal", self.orthonormal))
        set_("svd_cutoff", _real("svd_cutoff", self.svd_cutoff, positive=False, below=1.0))
        set_("svd_rank", _count("svd_rank", self.svd_rank, least=1, optional=True))

    def replace(self, **changes) -> LPOptions:
        """A copy with ``changes`` (:func:`dataclasses.replace`; names and values checked)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Every option as a plain value (JSON-ready), in field order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, strict: bool = True) -> LPOptions:
        """Options from :meth:`to_dict`'s record.  ``strict=False`` ignores other keys (e.g. the
        method arguments ``psi``, ``perturb`` that ``RALPResult.options`` also holds)."""
        names = cls.names()
        if not strict:
            d = {k: v for k, v in d.items() if k in names}
        return cls(**d)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def use_constraint_generation(self, rows: int) -> bool:
        """Whether an LP with ``rows`` constraint rows is solved by constraint generation."""
        return self.constraint_generation is True or (
            self.constraint_generation == "auto" and rows > self.cg_threshold)


def _check_names(init):
    """Wrap the dataclass ``__init__``: an unknown option name is an error that suggests the
    nearest known one (also for ``replace`` and ``from_dict``, which call the constructor)."""

    @functools.wraps(init)
    def __init__(self, *args, **kw):
        unknown = [k for k in kw if k not in _OPTION_NAMES]
        if unknown:
            hints = []
            for k in unknown:
                near = difflib.get_close_matches(k, _OPTION_NAMES, n=1)
                hints.append(f"{k!r}" + (f" (did you mean {near[0]!r}?)" if near else ""))
            raise TypeError(
                f"LPOptions has no option {', '.join(hints)}; the options are "
                f"{', '.join(_OPTION_NAMES)} (method arguments such as psi, psi_faces, full, "
                "v_vars and perturb are keywords of ralp/h_alp/h_ralp themselves)"
            )
        init(self, *args, **kw)

    return __init__


_OPTION_NAMES = LPOptions.names()
LPOptions.__init__ = _check_names(LPOptions.__init__)


def as_options(options: LPOptions | Mapping[str, Any] | None) -> LPOptions:
    """``options=`` as given to the ALP functions: an :class:`LPOptions`, a dict of them, or
    ``None`` (the defaults)."""
    if options is None:
        return LPOptions()
    if isinstance(options, LPOptions):
        return options
    if isinstance(options, Mapping):
        return LPOptions.from_dict(options)
    raise TypeError(
        f"options must be an LPOptions (or a dict of its fields), got {type(options).__name__}")


# ==================================================================== reformulations
@dataclass(frozen=True)
class Box:
    """The weight box ``|x_j| ≤ bound`` on the first ``n_boxed`` variables (``None``: all) of
    ``min cᵀx s.t. G x ≥ h``: variable bounds only, no new variables or rows, so the inverse
    :meth:`recover` is the identity.  ``bound=None``: no box."""

    bound: float | None
    n_boxed: int | None = None

    def apply(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` of the ``n`` variables."""
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        if self.bound is not None:
            lo[: self.n_boxed], hi[: self.n_boxed] = -self.bound, self.bound
        return lo, hi

    def recover(self, x: np.ndarray) -> np.ndarray:
        return x


@dataclass(frozen=True)
class L1Split:
    """RALP's L1 bound (Petrik et al. 2010; paper §6) ``Σ_{j∈J} |x_j| ≤ ψ`` as an LP.

    ``x = (x_rest, x_J)`` becomes ``z = (x with x_J := p, q)``, ``x_J = p − q``, ``p, q ≥ 0``
    and one row ``Σp + Σq ≤ ψ``: ``|J|`` extra columns.  Bounds ``lo ≤ x ≤ hi`` carry over as
    ``0 ≤ p ≤ hi_J``, ``0 ≤ q ≤ −lo_J`` (the same range for ``p − q``).  :meth:`recover`
    maps any expanded point back (``x_J = p − q``); :meth:`lift` is its right inverse.
    """

    n: int  # variables x of the original problem
    J: np.ndarray  # indices of the L1-bounded coordinates
    psi: float

    @property
    def n_split(self) -> int:
        """Variables of the expanded problem: ``n + |J|``."""
        return self.n + int(self.J.size)

    def objective(self, c: np.ndarray) -> np.ndarray:
        """``cᵀx = c_restᵀx_rest + c_Jᵀp − c_Jᵀq``."""
        return np.concatenate([c, -c[self.J]])

    def bounds(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo_z = lo.copy()
        lo_z[self.J] = 0.0  # p ≥ 0
        return np.concatenate([lo_z, np.zeros(self.J.size)]), np.concatenate([hi, -lo[self.J]])

    def rows(self, G) -> sp.csr_matrix:
        """Constraint rows ``G x`` in the expanded variables: ``[G, −G_J] z``."""
        if sp.issparse(G):
            return sp.hstack([G, -G[:, self.J]], format="csr")
        return sp.csr_matrix(np.hstack([G, -G[:, self.J]]))

    def budget(self) -> tuple[np.ndarray, np.ndarray]:
        """The one row ``Σp + Σq ≤ ψ`` as ``(A (1, n_split), b (1,))``."""
        row = np.zeros(self.n_split)
        row[self.J], row[self.n :] = 1.0, 1.0
        return row[None, :], np.array([self.psi])

    def apply(self, c, G, h, lo, hi):
        """The expanded problem of ``min cᵀx s.t. G x ≥ h, lo ≤ x ≤ hi, Σ_J |x_j| ≤ ψ`` in
        :func:`solve`'s form: ``(c_z, A_ub, b_ub, lo_z, hi_z)`` with ``A_ub z ≤ b_ub``."""
        A_x, b_x = self.budget()
        A = sp.vstack([-self.rows(G), sp.csr_matrix(A_x)])
        return self.objective(c), A, np.concatenate([-h, b_x]), *self.bounds(lo, hi)

    def recover(self, z: np.ndarray) -> np.ndarray:
        """The original variables of an expanded solution: ``x_J = p − q``."""
        x = z[: self.n].copy()
        x[self.J] -= z[self.n :]
        return x

    def lift(self, x: np.ndarray) -> np.ndarray:
        """An expanded point of ``x`` (``p = max(x_J, 0)``, ``q = max(−x_J, 0)``), for which
        ``Σp + Σq = Σ_J |x_j|``; ``recover(lift(x)) == x``."""
        z = np.concatenate([np.asarray(x, dtype=float), np.zeros(self.J.size)])
        z[self.J] = np.maximum(x[self.J], 0.0)
        z[self.n :] = np.maximum(-x[self.J], 0.0)
        return z


@dataclass(frozen=True)
class OrthonormalBasis:
    """An orthonormal basis of span(φ) on the sampled states: for ``M = U S Vᵀ`` (rows: the
    sampled states' features), ``T = V_r S_r⁻¹ √m`` so that ``Ψ = Φ T`` has orthogonal,
    unit-RMS columns on the rows of M.  Weights map back by ``w = T u`` (:meth:`recover`).

    Plain ALP depends on the features only through their span, so its solution is the same
    (up to the cut-off); a box or an L1 bound is not invariant to the change of basis.
    """

    T: np.ndarray  # (k, r)
    S: np.ndarray  # (r,) kept singular values
    Vt: np.ndarray  # (r, k) kept right singular vectors
    m: int  # rows of M

    @classmethod
    def fit(cls, M: np.ndarray, cutoff: float = 1e-8, rank: int | None = None):
        """Keep the singular values ``> cutoff·s_max`` (or exactly ``rank`` directions, at most
        the number of nonzero ones, at least one)."""
        _, S, Vt = np.linalg.svd(M, full_matrices=False)
        r = int(np.sum(S > cutoff * S[0])) if rank is None else rank
        r = max(1, min(r, int(np.sum(S > 0))))
        T = Vt[:r].T / S[:r] * np.sqrt(M.shape[0])
        return cls(T, S[:r], Vt[:r], int(M.shape[0]))

    @property
    def rank(self) -> int:
        return int(self.T.shape[1])

    def apply(self, Phi: np.ndarray) -> np.ndarray:
        """Features in the new basis: ``Ψ = Φ T``."""
        return Phi @ self.T

    def recover(self, u: np.ndarray) -> np.ndarray:
        """Feature weights of new-basis weights: ``w = T u`` (``Φ w = Ψ u``)."""
        return self.T @ u

    def lift(self, w: np.ndarray) -> np.ndarray:
        """New-basis weights ``u = T⁺ w = S_r V_rᵀ w / √m``; ``lift(recover(u)) == u``, and
        ``recover(lift(w)) == w`` for ``w`` in the kept row space."""
        return (self.S * (self.Vt @ w)) / np.sqrt(self.m)


# ==================================================================== the LP engine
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
    warm_retries: int = 0  # warm-started rounds not optimal from the basis, re-run from scratch
    warm_fallbacks: int = 0  # 1: finished cold (scipy): not optimal from scratch either, or a
    # warm solution short of its own active rows


def _solve_with(options: LPOptions, c, A, b, bounds) -> LPResult:
    return solve(c, A, b, bounds=bounds, backend=options.backend, tol=options.tol,
                 time_limit=options.time_limit, presolve=options.presolve)


def solve_ge(
    c: np.ndarray,
    G,
    h: np.ndarray,
    options: LPOptions,
    *,
    box: Box | None = None,
    split: L1Split | None = None,
    name: str = "LP",
) -> tuple[np.ndarray, LPStats]:
    """``min cᵀx s.t. G x ≥ h`` with the :class:`Box` and the :class:`L1Split` (if given),
    solved directly or by :func:`constraint_generation` (``options``); returns ``x`` (the
    reformulations undone) and the :class:`LPStats`."""
    lo, hi = (box or Box(None)).apply(c.size)
    m = G.shape[0]
    if options.use_constraint_generation(m):
        return constraint_generation(c, G, h, lo, hi, options, split=split, name=name)
    if split is None:
        c_z, A, b = c, sp.vstack([-sp.csr_matrix(G)]), -h
    else:
        c_z, A, b, lo, hi = split.apply(c, G, h, lo, hi)
    res = _solve_with(options, c_z, A, b, np.column_stack([lo, hi]))
    x = res.x if split is None else split.recover(res.x)
    return x, LPStats(name, m, c_z.size, res.seconds, res.iterations, options.backend, 0, m)


def constraint_generation(
    c: np.ndarray,
    G,
    h: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    options: LPOptions,
    *,
    split: L1Split | None = None,
    name: str = "LP",
) -> tuple[np.ndarray, LPStats]:
    """``min cᵀx s.t. G x ≥ h, lo ≤ x ≤ hi`` (and ``split``'s L1 bound) on a subset of the rows
    of G: solve, add the ``cg_add`` most violated rows, repeat until none is violated by more
    than ``cg_tol`` (relative to max |h|).

    Rows enter the solver in the split's variables only when they become active; violations
    are one product with G at the recovered x.  Variables without a bound get a temporary box
    ``±cg_bound`` so that the subset LPs stay bounded; if it is still active at the end, the
    full LP is (numerically) unbounded.  At convergence the subset optimum is feasible for every
    row, hence optimal for the full LP.  Its inverse is nothing: the LP is the same.
    """
    if split is not None:
        c, (lo, hi) = split.objective(c), split.bounds(lo, hi)
        rows, recover, extra = split.rows, split.recover, split.budget()
    else:
        rows, recover, extra = sp.csr_matrix, (lambda z: z), None
    m, n_z = G.shape[0], c.size
    temp_lo, temp_hi = ~np.isfinite(lo), ~np.isfinite(hi)
    bound = options.cg_bound
    lo_t, hi_t = np.where(temp_lo, -bound, lo), np.where(temp_hi, bound, hi)
    bounds = np.column_stack([lo_t, hi_t])
    active = np.zeros(m, dtype=bool)
    n0 = min(m, options.cg_init or max(4 * n_z, 1000))
    active[np.linspace(0, m - 1, n0).astype(np.int64)] = True  # spread over the data
    n_add = options.cg_add or max(n_z, 100)
    tol = options.cg_tol * max(1.0, float(np.abs(h).max()))
    Gs = sp.csr_matrix(G) if sp.issparse(G) else G
    seconds, iters, rounds, per_round, fallbacks = 0.0, 0, 0, [], 0
    warm = _WarmHighs(c, bounds, options) if _warm(options) else None
    if warm is not None and extra:
        warm.add_rows(extra[0], -np.inf, extra[1])  # Σp + Σq ≤ ψ
    new = np.flatnonzero(active)
    cold = warm is None  # True from the first warm failure on: this LP's rounds go cold
    while True:
        res = None
        if not cold:  # only the new rows enter; the solver restarts from its basis
            warm.add_rows(rows(G[new]), h[new], np.inf)
            try:
                res = warm.solve()
            except LPInaccurate as exc:  # not optimal from the basis nor from scratch
                cold, fallbacks = True, fallbacks + 1
                seconds += exc.result.seconds
        if res is None:
            idx = np.flatnonzero(active)
            A = sp.vstack([-rows(G[idx])] + ([sp.csr_matrix(extra[0])] if extra else []))
            b = np.concatenate([-h[idx]] + ([extra[1]] if extra else []))
            res = _solve_with(options, c, A, b, bounds)
        z = res.x
        viol = h - Gs @ recover(z)  # > 0: row violated
        if not cold and viol[active].max() > 10 * tol:
            # trust, but check: a rerun after lost accuracy has returned "optimal" with an
            # active row 0.005 short (pendulum, tests/test_mdp_lp.py); the cold path's
            # solutions hold their rows to ~1e-7.  Solve this round again, cold.
            cold, fallbacks = True, fallbacks + 1
            seconds += res.seconds
            continue
        seconds += res.seconds
        per_round.append(res.seconds)
        iters += res.iterations
        viol[active] = -np.inf
        cand = np.flatnonzero(viol > tol)
        if cand.size == 0:
            break
        rounds += 1
        if rounds > options.cg_max_rounds:
            raise LPInaccurate(
                f"constraint generation did not converge in {options.cg_max_rounds} rounds "
                f"({int(active.sum())} of {m} rows active); raise LPOptions cg_max_rounds or "
                "cg_add, or use constraint_generation=False"
            )
        new = cand[np.argsort(-viol[cand])[:n_add]]
        active[new] = True
    hit = (temp_lo & (z <= -0.999 * bound)) | (temp_hi & (z >= 0.999 * bound))
    if np.any(hit):
        raise LPUnbounded(
            f"LP unbounded: with every sample constraint satisfied, {int(hit.sum())} variables "
            f"still sit on the temporary box +-cg_bound={bound:g} of constraint generation "
            "(raise LPOptions cg_bound if the values are really that large)"
        )
    stats = LPStats(name, m, n_z, seconds, iters, options.backend, rounds, int(active.sum()),
                    per_round, warm_retries=0 if warm is None else warm.retries,
                    warm_fallbacks=fallbacks)
    return recover(z), stats


def _warm(options: LPOptions) -> bool:
    """Whether constraint generation re-solves one HiGHS model from its basis."""
    return bool(options.warm_start) and options.backend == "highs"


class _WarmHighs:
    """One HiGHS model (``highspy``) for the rounds of :func:`constraint_generation`:
    ``add_rows`` appends rows ``lower ≤ A x ≤ upper``, ``solve`` runs the dual simplex from the
    current basis (after new rows the old optimal basis is dual feasible: the standard warm
    start of row generation / cutting planes with the dual simplex; Bertsimas & Tsitsiklis,
    *Introduction to Linear Optimization*, 1997, chapters 4 and 6)."""

    def __init__(self, c: np.ndarray, bounds: np.ndarray, options: LPOptions) -> None:
        import highspy

        self._hs = highspy
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("presolve", "on" if options.presolve else "off")
        h.setOptionValue("solver", "simplex")
        h.setOptionValue("simplex_strategy", 1)  # dual simplex, as scipy's "highs-ds"
        if options.time_limit is not None:
            h.setOptionValue("time_limit", float(options.time_limit))
        none = np.zeros(0, dtype=np.int32)
        h.addCols(c.size, c, bounds[:, 0], bounds[:, 1], 0, none, none, np.zeros(0))
        self.h, self.n, self.retries = h, c.size, 0

    def add_rows(self, A, lower, upper) -> None:
        A = sp.csr_matrix(A)
        m = A.shape[0]
        lo = np.broadcast_to(np.asarray(lower, dtype=float), (m,)).copy()
        hi = np.broadcast_to(np.asarray(upper, dtype=float), (m,)).copy()
        lo[~np.isfinite(lo)], hi[~np.isfinite(hi)] = -self._hs.kHighsInf, self._hs.kHighsInf
        self.h.addRows(m, lo, hi, A.nnz, A.indptr[:-1].astype(np.int32),
                       A.indices.astype(np.int32), A.data.astype(float))

    def solve(self) -> LPResult:
        """Run from the current basis; a non-optimal outcome is run once more from scratch
        (``clearSolver``: the same model, no basis) before it counts."""
        M = self._hs.HighsModelStatus
        t0 = time.perf_counter()
        self.h.run()
        if self.h.getModelStatus() != M.kOptimal:  # e.g. "Unknown" after numerical trouble
            self.retries += 1
            self.h.clearSolver()
            self.h.run()
        seconds = time.perf_counter() - t0
        ms = self.h.getModelStatus()
        status = {M.kOptimal: "optimal", M.kInfeasible: "infeasible",
                  M.kUnbounded: "unbounded"}.get(ms, "inaccurate")
        info = self.h.getInfo()
        msg = self.h.modelStatusToString(ms)
        if status != "optimal":
            cls = {"infeasible": LPInfeasible, "unbounded": LPUnbounded}.get(status, LPInaccurate)
            res = LPResult(None, float("nan"), status, msg, int(info.simplex_iteration_count),
                           seconds, "highs")
            raise cls(f"LP {status} (highs, warm-started constraint generation: {msg}; "
                      f"{self.n} variables, {self.h.getNumRow()} rows): {_ADVICE[status]}", res)
        x = np.array(self.h.getSolution().col_value, dtype=float)
        return LPResult(x, float(info.objective_function_value), status, msg,
                        int(info.simplex_iteration_count), seconds, "highs")
