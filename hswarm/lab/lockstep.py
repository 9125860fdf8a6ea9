"""Test many *different* controllers in lock-step: one batch row per run, each with its own policy.

``envs.evaluate`` runs copies of one policy; a sweep tests 100 policies (one per training run) of
the same method and settings.  They share the feature *structure* (grid, σ, PCA size) and differ
in the fitted standardisation/PCA map and the weights, so one time step of all of them is a few
batched array operations instead of 100 Python-level policy calls.

Every operation is row-wise (element-wise arithmetic, reductions along a row, and a batched matmul
with one small product per row), so the result of a run does not depend on which other runs share
its batch: chunked, parallel and serial sweeps give identical rows.

Protocol (paper §6): from the domain's test start until termination or ``domain.test_max_steps``;
``total_reward`` is the undiscounted sum, ``balanced`` means the step limit was reached.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hswarm.binary_search import JointRBFFeatures, PolynomialFeatures, TreePolicy, centre_table
from hswarm.ensemble import EnsemblePolicy
from hswarm.features import FeatureMap
from hswarm.lab.baselines import RowwiseController
from hswarm.policy import HPolicy, VModelPolicy, face_bits, face_margins


def _affine(f: FeatureMap) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` with ``z = s @ A + b`` the standardise-then-PCA map of a fitted FeatureMap,
    from its public ``mean``, ``std`` and ``components`` (the expressions of
    ``FeatureMap._prepare``, so the same doubles)."""
    return (f.components / f.std).T, -(f.mean / f.std) @ f.components.T


class _StackedFeatures:
    """The fitted affine maps ``z = s @ A_i + b_i`` and shared RBF centres of n feature maps."""

    def __init__(self, fmaps: Sequence[FeatureMap]):
        f0 = fmaps[0]
        for f in fmaps:
            if not isinstance(f, FeatureMap) or not f.fitted:
                raise TypeError("lock-step evaluation needs fitted hswarm FeatureMaps")
            if (f.centres.shape != f0.centres.shape or not np.array_equal(f.centres, f0.centres)
                    or f.sigma != f0.sigma or f.constant != f0.constant):
                raise ValueError("policies in one lock-step batch must share grid, σ and constant")
        self.A = np.stack([_affine(f)[0] for f in fmaps])  # (n, state_dim, dims)
        self.b = np.stack([_affine(f)[1] for f in fmaps])  # (n, dims)
        self.C = f0.centres  # (m, dims)
        self.g = -0.5 / f0.sigma**2
        self.constant = f0.constant
        self.k = f0.k

    def transform(self, S: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Features ``(len(rows), k)`` of states ``S`` under the maps of runs ``rows``."""
        z = (S[:, :, None] * self.A[rows]).sum(axis=1) + self.b[rows]  # (n, dims)
        d2 = ((z[:, None, :] - self.C[None, :, :]) ** 2).sum(axis=2)  # (n, m)
        phi = np.exp(d2 * self.g)
        if self.constant:
            phi = np.concatenate([phi, np.ones((phi.shape[0], 1))], axis=1)
        return phi


class _Decoder:
    """``code.values_of`` for the bit vectors of one step: the code's table of every vertex's
    action (``ActionCode.all_values``: ``values_of`` itself, so the same doubles) indexed by
    ``vertex_of(bits)`` where ``2^d`` is small, else ``values_of``.  On the bicycle's 25-run
    lock-step tests decoding was 36% of the test time (per step, ``values_of`` runs a dozen
    small numpy calls)."""

    MAX_BITS = 16  # 65 536 vertices x n_vars doubles: at most a few MB

    def __init__(self, code):
        self.code = code
        self.table = code.all_values() if code.d <= self.MAX_BITS else None

    def __call__(self, bits: np.ndarray) -> np.ndarray:
        if self.table is None:
            return self.code.values_of(bits)
        return self.table[self.code.vertex_of(bits)]


class StackedH:
    """n H policies acting together: ``bits(S, rows)`` for live runs ``rows``."""

    def __init__(self, policies: Sequence[HPolicy]):
        self.code = policies[0].code
        for p in policies:
            if not p.is_full or p.code != self.code:
                raise ValueError("lock-step H policies must be full and share one action code")
        self.features = _StackedFeatures([p.fmap for p in policies])
        self.W2T = np.stack([p.rows.T for p in policies])  # (n, k, 2d): columns i0, i1, ...
        self.decode = _Decoder(self.code)

    def actions(self, S: np.ndarray, rows: np.ndarray) -> np.ndarray:
        phi = self.features.transform(S, rows)
        H = np.matmul(phi[:, None, :], self.W2T[rows])[:, 0, :]  # one (1,k)@(k,2d) per row
        return self.decode(face_bits(H))  # §4: bit_i = H_i1 > H_i0


class StackedEnsemble:
    """n H ensembles (:class:`EnsemblePolicy`; a plain :class:`HPolicy` counts as an ensemble of
    one) acting together: ``bit_i = Σ_r (H^r_i1 − H^r_i0) > 0`` per run, as
    :meth:`EnsemblePolicy.select_batch`.

    Runs with fewer members than the largest ensemble are padded with zero-weight members, whose
    margins are exactly 0 and leave the sum unchanged (a failed run's zero-weight fallback
    HPolicy can share the batch)."""

    def __init__(self, policies: Sequence[HPolicy | EnsemblePolicy]):
        self.code = policies[0].code
        for p in policies:
            if not p.is_full or p.code != self.code:
                raise ValueError("lock-step H ensembles must be full and share one action code")
        self.features = _StackedFeatures([p.fmap for p in policies])
        self.K = max(getattr(p, "K", 1) for p in policies)
        d, k = self.code.d, self.features.k
        W2T = np.zeros((len(policies), k, self.K * 2 * d))  # columns: member-major i0, i1, ...
        for j, p in enumerate(policies):
            W2T[j, :, : p.rows.shape[0]] = p.rows.T
        self.W2T = W2T
        self.decode = _Decoder(self.code)

    def actions(self, S: np.ndarray, rows: np.ndarray) -> np.ndarray:
        phi = self.features.transform(S, rows)
        H = np.matmul(phi[:, None, :], self.W2T[rows])[:, 0, :]  # one (1,k)@(k,K·2d) per row
        m = face_margins(H).reshape(H.shape[0], self.K, self.code.d).sum(axis=1)
        return self.decode((m > 0).view(np.uint8))  # the vote: Σ_r margins > 0


class StackedVModel:
    """n V policies acting through the model: argmax over every action of
    ``r + γ (1 − terminal) V_i(s')`` (what :class:`VModelPolicy` computes, batched over runs).

    The |A| candidate next states of a run form one block, so its products are the same
    whatever the other runs in the batch are."""

    def __init__(self, policies: Sequence[VModelPolicy], domain):
        self.domain = domain
        f = _StackedFeatures([p.fmap for p in policies])
        self.A, self.b, self.C, self.g = f.A, f.b, f.C, f.g
        w = np.stack([p.w for p in policies])  # (n, k)
        m = f.C.shape[0]
        self.w_rbf = np.ascontiguousarray(w[:, :m, None])  # (n, m, 1)
        self.w_const = w[:, m] if f.constant else np.zeros(len(policies))
        self.gamma = float(policies[0].gamma)
        self.U = domain.code.all_values()  # (|A|, n_vars)

    def actions(self, S: np.ndarray, rows: np.ndarray) -> np.ndarray:
        n, A = S.shape[0], self.U.shape[0]
        S2, r, term = self.domain.step(np.repeat(S, A, axis=0), np.tile(self.U, (n, 1)))
        z = np.matmul(S2.reshape(n, A, -1), self.A[rows]) + self.b[rows][:, None, :]
        if z.shape[2] == 1:
            d2 = (z - self.C[:, 0]) ** 2  # (n, A, m)
        else:
            d2 = ((z[:, :, None, :] - self.C) ** 2).sum(axis=3)
        np.multiply(d2, self.g, out=d2)
        np.exp(d2, out=d2)
        V = np.matmul(d2, self.w_rbf[rows])[:, :, 0] + self.w_const[rows][:, None]  # (n, A)
        q = r.reshape(n, A) + self.gamma * np.where(term.reshape(n, A), 0.0, V)
        return self.U[q.argmax(axis=1)]


class StackedTree:
    """n P&L-2011 binary-search policies acting together: d sequential decisions per step, each
    one batched over the runs (what :meth:`TreePolicy.select_batch` does for one policy).

    Supported features: :class:`JointRBFFeatures` sharing grid, widths and constant (each run
    with its own standardisation and principal components) and :class:`PolynomialFeatures`.
    The state part of the RBF distances is computed once per step and the action part added per
    decision, in the axis order of ``JointRBFFeatures.__call__``."""

    def __init__(self, policies: Sequence[TreePolicy]):
        self.code = policies[0].code
        f0 = policies[0].features
        for p in policies:
            f = p.features
            if p.code != self.code or type(f) is not type(f0):
                raise ValueError("lock-step tree policies must share one code and feature kind")
            if isinstance(f, JointRBFFeatures) and (
                    f.grid.shape != f0.grid.shape or not np.array_equal(f.grid, f0.grid)
                    or not np.array_equal(f.sigma, f0.sigma) or f.constant != f0.constant
                    or f.components.shape != f0.components.shape):
                raise ValueError("lock-step tree policies must share grid, σ and constant")
        if not isinstance(f0, JointRBFFeatures | PolynomialFeatures):
            raise TypeError(f"no lock-step form for {type(f0).__name__} features")
        self.f0, self.rbf = f0, isinstance(f0, JointRBFFeatures)
        self.W = np.stack([p.w for p in policies])  # (n, k)
        self.table = centre_table(self.code)  # (2^(d+1) - 1, n_vars) interval centres
        self.decode = _Decoder(self.code)
        if self.rbf:
            self.mean = np.stack([p.features.mean for p in policies])
            self.std = np.stack([p.features.std for p in policies])
            self.compsT = np.stack([p.features.components.T for p in policies])  # (n, sd, c)
            self.n_pc = f0.components.shape[0]

    def _values(self, d2_state, S, C, rows) -> np.ndarray:
        """Values ``(n,)`` of the after-decision nodes with interval centres ``C (n, n_vars)``."""
        if self.rbf:
            f = self.f0
            x = f.action_coordinates(C)
            d2 = d2_state.copy()
            for j in range(x.shape[1]):
                i = self.n_pc + j
                d2 += ((x[:, j, None] - f.grid[None, :, i]) / f.sigma[i]) ** 2
            phi = np.exp(-0.5 * d2)
            v = np.matmul(phi[:, None, :], self.W[rows, : phi.shape[1], None])[:, 0, 0]
            return v + (self.W[rows, -1] if f.constant else 0.0)
        phi = self.f0(S, C)
        return np.matmul(phi[:, None, :], self.W[rows][:, :, None])[:, 0, 0]

    def actions(self, S: np.ndarray, rows: np.ndarray) -> np.ndarray:
        n = S.shape[0]
        d2_state = None
        if self.rbf:
            f = self.f0
            Z = (S - self.mean[rows]) / self.std[rows]
            z = np.matmul(Z[:, None, :], self.compsT[rows])[:, 0, :]  # standardise -> PCA
            d2_state = np.zeros((n, f.grid.shape[0]))
            for i in range(self.n_pc):
                d2_state += ((z[:, i, None] - f.grid[None, :, i]) / f.sigma[i]) ** 2
        bits = np.zeros((n, self.code.d), dtype=np.uint8)
        p = np.zeros(n, dtype=np.int64)
        for level in range(self.code.d):  # sequential: decision l needs bits 0..l-1
            base = (1 << (level + 1)) - 1  # centre_table row of (level + 1, prefix)
            v0 = self._values(d2_state, S, self.table[base + 2 * p], rows)
            v1 = self._values(d2_state, S, self.table[base + 2 * p + 1], rows)
            bits[:, level] = v1 > v0  # ties -> 0, as TreePolicy
            p = 2 * p + bits[:, level]
        return self.decode(bits)


def stacked(policies: Sequence, domain):
    """The lock-step controller of a list of policies (all H, H and H ensembles, all V+model or
    all P&L trees; anything else asks each run's policy in turn)."""
    if not policies:
        raise ValueError("no policies to evaluate")
    if not all(isinstance(getattr(p, "fmap", None), FeatureMap | None) for p in policies):
        # other feature maps (the chain's quadratic features): one call per run
        return RowwiseController(policies, domain.code)
    if all(isinstance(p, HPolicy) for p in policies):
        return StackedH(policies)
    if all(isinstance(p, HPolicy | EnsemblePolicy) for p in policies):
        return StackedEnsemble(policies)
    if all(isinstance(p, VModelPolicy) for p in policies):
        return StackedVModel(policies, domain)
    if all(isinstance(p, TreePolicy) for p in policies) and isinstance(
            policies[0].features, JointRBFFeatures | PolynomialFeatures):
        return StackedTree(policies)
    return RowwiseController(policies, domain.code)  # e.g. uniform, tabular trees: one call per run


def evaluate_many(domain, policies: Sequence, max_steps: int | None = None) -> dict:
    """Test each policy once from ``domain.test_start`` in lock-step.

    Returns arrays of length ``len(policies)``: ``total_reward``, ``steps``, ``balanced``.
    The test start is deterministic (no rng): a ``test_spread`` > 0 is not supported here.
    """
    ctrl = stacked(list(policies), domain)
    n = len(policies)
    T = domain.test_max_steps if max_steps is None else int(max_steps)
    S = domain.test_start(None, n)
    total = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    terminated = np.zeros(n, dtype=bool)
    rows = np.arange(n)
    for _ in range(T):
        if rows.size == 0:
            break
        U = ctrl.actions(S, rows)
        S2, r, term = domain.step(S, U)
        total[rows] += r
        steps[rows] += 1
        if term.any():
            terminated[rows[term]] = True
            rows, S = rows[~term], S2[~term]
        else:
            S = S2
    return {"total_reward": total, "steps": steps, "balanced": ~terminated & (steps == T)}
