"""The plant's vote over the copies of a dimension, bounded so that no copy can buy it.

``Plant._decode`` decides each dimension of a replicated swarm from the margins
``m_r = H_i1 − H_i0`` of the copies ``r`` that arrived (soft decoding of §4.5's redundancy, on the
margins).  An unbounded sum lets one copy with a huge margin outvote every other copy, so the sum
is of *bounded* margins (:func:`bounded_sum`):

1. **Training scale.**  Each copy's margin is clipped to ``[−s, +s]`` with ``s`` the largest
   ``|H_i1 − H_i0|`` of that dimension (and, for an ensemble, of that copy's member) over the
   policy's training states -- ``summary["margin_profile"]``, written by
   :func:`hswarm.lab.paper.train_policy` (:func:`hswarm.policy.margin_profile`).  One copy then
   weighs at most as much as a full-confidence honest copy.  This is the clipped ("bounded
   influence") estimator of robust statistics (Huber 1964: a bounded ψ-function caps what one
   observation can do to the estimate).
2. **Copies of one function agree.**  Without an ensemble every honest copy of a dimension is the
   same ``H_i1 − H_i0`` on the same state, bit for bit, so the copies are also clipped to the
   *lower median* of their own ``|m_r|`` on that step -- the coordinate-wise median bound of
   Byzantine-robust aggregation (Yin et al. 2018, "Byzantine-Robust Distributed Learning").  With
   ``K ≥ 3`` copies and one faulty copy the median is an honest magnitude, so the honest copies
   always decide; honest copies alone are unchanged by it.  Step 1 alone does not suffice:
   on the bicycle policy the median ``|m|`` is ~1/1000 of the maximum, so one copy at ``−s``
   outvotes two honest copies on almost every step.  An ensemble's members differ on purpose
   (their sum *is* the decision), so it gets step 1 only.

A policy whose artifact carries no profile (written before it) is voted **without clipping**
(step 2 still applies); the summary says so (``margin_bounds.source``).

``flip:P`` (:meth:`MarginBounds.draw`) replaces a flipped copy's margin by a draw of ``|m|``
from the same training profile (inverse CDF, linear between the stored quantiles), with the
sign of the flipped bit -- a wrong decision as confident as the policy's own decisions are, not
the exact negation of the right one.  Without a profile it negates the margin (the old model).
"""

from __future__ import annotations

import numpy as np

from hswarm.policy import MARGIN_LEVELS, margin_quantiles

#: The smallest positive margin: a drawn magnitude of 0 must still carry the flipped bit's sign.
TINY = float(np.nextafter(0.0, 1.0))


class MarginBounds:
    """Per agent, the clip scale and the margin quantiles of every copy it holds."""

    def __init__(self, policy, groups: dict[str, tuple[int, ...]],
                 copies: dict[str, tuple[int, ...]], ensemble: bool):
        self.policy_id = policy.policy_id
        self.same_function = not ensemble  # copies of one function: the median bound applies
        q = margin_quantiles(policy)
        self.scale: dict[str, np.ndarray] | None = None
        self.quantiles: dict[str, np.ndarray] | None = None
        if q is not None:
            member = {a: (np.asarray(copies[a]) if ensemble else np.zeros(len(g), dtype=int))
                      for a, g in groups.items()}
            self.quantiles = {a: q[member[a], list(g)] for a, g in groups.items()}
            self.scale = {a: qa[:, -1].copy() for a, qa in self.quantiles.items()}

    @property
    def source(self) -> str:
        if self.scale is None:
            return ("none: the policy artifact has no margin profile (written before it), so "
                    "margins are not clipped and flip:P negates the real margin")
        return ("training states: max |H_i1 - H_i0| per dimension"
                + ("" if self.same_function else " and member"))

    def clip(self, agent: str, margins) -> tuple[np.ndarray, int]:
        """``agent``'s margins clipped to its copies' scales, and how many were clipped."""
        m = np.asarray(margins, dtype=float)
        if self.scale is None:
            return m, 0
        s = self.scale[agent]
        c = np.clip(m, -s, s)
        return c, int(np.count_nonzero(c != m))

    def draw(self, agent: str, k: int, rng: np.random.Generator) -> float:
        """A magnitude of ``|H_i1 − H_i0|`` for ``agent``'s ``k``-th copy from the training
        profile (inverse CDF, linear between the stored quantiles); ``> 0``."""
        assert self.quantiles is not None
        return float(np.interp(rng.random(), MARGIN_LEVELS, self.quantiles[agent][k])) or TINY


def bounded_sum(M: np.ndarray, same_function: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """``(sum, count, clipped)`` per dimension of the copies' (already scale-clipped) margins
    ``M (d, R)`` (NaN: no copy arrived): with ``same_function`` each row is first clipped to the
    lower median of its own ``|m|`` (the module's rule 2); ``clipped`` counts the margins that
    bound changed."""
    have = ~np.isnan(M)
    count = have.sum(axis=1)
    clipped = 0
    if same_function and M.shape[1] > 1:
        A = np.sort(np.where(have, np.abs(M), np.inf), axis=1)
        med = A[np.arange(len(A)), np.maximum(count - 1, 0) // 2]  # lower median per row
        med = np.where(count > 0, med, 0.0)[:, None]
        C = np.clip(M, -med, med)
        clipped = int(np.count_nonzero(have & (C != M)))
        M = C
    return np.where(have, M, 0.0).sum(axis=1), count, clipped
