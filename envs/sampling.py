"""Vectorised samplers and evaluators over a domain's batched ``step``.

* :func:`random_episodes` runs ``n_episodes`` random-action episodes in lock-step (paper §6:
  training samples "collected in advance from random episodes") and returns
  :class:`hswarm.samples.Samples` with actions as vertex indices of ``domain.code``.
* :func:`policy_episodes` does the same with a policy's bits, each flipped with a probability
  (samples around a learned policy; not in the paper).
* :func:`evaluate` runs ``n_runs`` copies of a controller in lock-step from the test start until
  each terminates or reaches the step limit (paper §6: total accumulated reward per run).

Both loop over *time* only; every operation inside is over the batch of live runs.  Terminated
runs are dropped from the batch (frozen), so their totals stop changing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hswarm.samples import Samples

from .base import BaseDomain
from .base import domain as make_domain

__all__ = ["random_episodes", "policy_episodes", "evaluate", "EvalResult", "as_controller",
           "bits_decoder"]


def _as_domain(dom) -> BaseDomain:
    return make_domain(dom) if isinstance(dom, str) else dom


def _vertex_values(code) -> Callable[[np.ndarray], np.ndarray]:
    """vertex indices -> continuous actions, by table lookup when the table is small."""
    if code.d <= 20:
        table = code.all_values()
        return lambda a: table[a]
    return lambda a: code.values_of(code.bits_of(a))


def random_episodes(domain, n_episodes: int, rng: np.random.Generator,
                    max_steps: int | None = None) -> Samples:
    """Samples from ``n_episodes`` episodes of uniformly random vertices of ``domain.code``.

    Episodes start at ``domain.training_starts(rng, n_episodes)`` and run in lock-step for at most
    ``max_steps`` (default ``domain.train_max_steps``) steps; a terminated episode stops adding
    samples and its last transition has ``done=True``; truncated ones end with ``done=False``.
    Samples are ordered episode by episode, in time order within each.
    """
    dom = _as_domain(domain)
    code = dom.code
    values = _vertex_values(code)

    def act(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if code.wide:  # 2^d does not fit an int64: uniform random bits (= a uniform vertex)
            bits = code.random_bits(rng, len(S))
            return code.vertex_of(bits), code.values_of(bits)
        a = rng.integers(0, code.n_actions, size=len(S))  # uniform random vertex
        return a, values(a)

    return _episodes(dom, n_episodes, rng, act, max_steps)


def policy_episodes(domain, n_episodes: int, rng: np.random.Generator, policy,
                    explore: float = 0.05, max_steps: int | None = None) -> Samples:
    """Samples from ``n_episodes`` episodes of ``policy`` with every bit flipped with probability
    ``explore`` (not in the paper: the chain's samples around a learned policy, issue 15).

    ``policy`` has ``select_batch(S) -> bits (n, d)`` (an :class:`hswarm.policy.HPolicy`).
    Starts, lengths and ordering are those of :func:`random_episodes`; ``explore = 1/2`` gives
    uniformly random vertices again, ``explore = 0`` the policy's own actions.
    """
    dom = _as_domain(domain)
    if not 0 <= explore <= 1:
        raise ValueError(f"explore={explore!r} is invalid: need a probability in [0, 1]")
    if not hasattr(policy, "select_batch"):
        raise TypeError(f"policy must have select_batch(S) -> bits, got {type(policy).__name__}")
    code = dom.code

    def act(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        bits = np.asarray(policy.select_batch(S), dtype=np.uint8)
        if bits.shape != (len(S), code.d):
            raise ValueError(f"the policy returned bits shaped {bits.shape}; expected "
                             f"({len(S)}, {code.d})")
        bits = bits ^ (rng.random(bits.shape) < explore).astype(np.uint8)
        return code.vertex_of(bits), code.values_of(bits)

    return _episodes(dom, n_episodes, rng, act, max_steps)


def _episodes(dom: BaseDomain, n_episodes: int, rng: np.random.Generator,
              act: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
              max_steps: int | None) -> Samples:
    """The lock-step episode loop of the samplers: ``act(S) -> (vertices, actions)``."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (np.random.default_rng(seed))")
    n = BaseDomain._check_n(n_episodes)
    T = dom.train_max_steps if max_steps is None else int(max_steps)
    if T < 1:
        raise ValueError(f"max_steps={max_steps!r} is invalid: need >= 1")
    code = dom.code
    S = dom.training_starts(rng, n)
    ep = np.arange(n)
    parts: list[tuple] = []
    for t in range(T):
        if ep.size == 0:
            break
        a, u = act(S)
        S2, r, term = dom.step(S, u, rng=rng)
        parts.append((ep, np.full(ep.size, t), S, a, r, S2, term))
        if term.any():
            keep = ~term
            ep, S = ep[keep], S2[keep]
        else:
            S = S2
    if not parts:
        k = dom.state_dim
        return Samples(np.zeros((0, k)), np.zeros(0, object if code.wide else int),
                       np.zeros(0), np.zeros((0, k)),
                       np.zeros(0, bool), code.n_actions)
    cols = [np.concatenate(c) for c in zip(*parts)]
    order = np.lexsort((cols[1], cols[0]))  # by episode, then time
    _, _, s, a, r, s2, done = (c[order] for c in cols)
    return Samples(s, a, r, s2, done, n_actions=code.n_actions)


@dataclass(frozen=True)
class EvalResult:
    """Per-run outcome of :func:`evaluate` (arrays of length ``n_runs``)."""

    total_reward: np.ndarray
    steps: np.ndarray
    balanced: np.ndarray
    final_state: np.ndarray
    discounted_reward: np.ndarray

    @property
    def n_runs(self) -> int:
        return int(self.steps.shape[0])

    def summary(self) -> dict:
        """Means and counts as plain floats (for logs and JSON)."""
        return {
            "n_runs": self.n_runs,
            "mean_total_reward": float(self.total_reward.mean()) if self.n_runs else float("nan"),
            "mean_steps": float(self.steps.mean()) if self.n_runs else float("nan"),
            "balanced": int(self.balanced.sum()),
        }


def bits_decoder(code) -> Callable[[np.ndarray], np.ndarray]:
    """bits ``(n, d)`` -> continuous actions ``(n, n_vars)``, equal to ``code.values_of``.

    For ``d <= 20`` a table lookup on the vertex index (10x faster than ``values_of``; the
    evaluator's hot loop); unsigned 0/1 arrays skip the full validity check.
    """
    if code.d > 20:
        return code.values_of
    table = code.all_values()
    weights = (1 << np.arange(code.d - 1, -1, -1, dtype=np.int64)).astype(np.int64)

    def decode(bits) -> np.ndarray:
        b = np.asarray(bits)
        if b.ndim != 2 or b.shape[1] != code.d:
            raise ValueError(f"bit vectors must have last axis of length d={code.d}, got {b.shape}")
        if b.dtype.kind != "u" or (b.size and b.max() > 1):
            b = code._check_bits(b)  # the full check (and its clear message)
        return table[b.astype(np.int64) @ weights]

    return decode


def as_controller(policy, code) -> Callable[[np.ndarray], np.ndarray]:
    """Turn a policy into ``S (n, k) -> U (n, n_vars)``.

    Accepted: an object with ``select_batch(S) -> bits (n, d)`` (e.g. ``hswarm.policy.HPolicy``),
    an object with ``act_batch(S) -> U (n, n_vars)`` (continuous actions), or a callable
    ``S -> bits (n, d)``.  Bits are decoded through ``code``.
    """
    decode = bits_decoder(code)
    if hasattr(policy, "select_batch"):
        fn = policy.select_batch
        return lambda S: decode(fn(S))
    if hasattr(policy, "act_batch"):
        return policy.act_batch
    if callable(policy):
        return lambda S: decode(policy(S))
    raise TypeError(
        f"cannot act with {type(policy).__name__}: give an object with select_batch(S) -> bits, "
        "one with act_batch(S) -> actions, or a callable S -> bits"
    )


def evaluate(domain, policy, n_runs: int, rng: np.random.Generator | None = None,
             max_steps: int | None = None, start=None) -> EvalResult:
    """Run ``n_runs`` controllers in lock-step until each terminates or hits ``max_steps``.

    ``start`` is ``None`` (``domain.test_start(rng, n_runs)``), one state ``(state_dim,)`` for
    every run, or ``(n_runs, state_dim)``.  ``max_steps`` defaults to ``domain.test_max_steps``.
    ``balanced[i]`` is true when run ``i`` reached the limit without terminating.
    """
    dom = _as_domain(domain)
    n = BaseDomain._check_n(n_runs)
    T = dom.test_max_steps if max_steps is None else int(max_steps)
    if T < 0:
        raise ValueError(f"max_steps={max_steps!r} is invalid: need >= 0")
    act = as_controller(policy, dom.code)
    if start is None:
        S = dom.test_start(rng, n)
    else:
        S = np.array(start, dtype=float)
        if S.ndim == 1:
            S = np.tile(S, (n, 1))
        if S.shape != (n, dom.state_dim):
            raise ValueError(
                f"start must be ({dom.state_dim},) or ({n}, {dom.state_dim}), got {S.shape}"
            )
    total = np.zeros(n)
    disc = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    terminated = np.zeros(n, dtype=bool)
    final = S.copy()
    idx = np.arange(n)
    full = True  # no run has terminated yet: skip fancy indexing
    g = 1.0
    for _t in range(T):
        if idx.size == 0:
            break
        U = np.asarray(act(S), dtype=float)
        if U.shape != (idx.size, dom.code.n_vars):
            raise ValueError(
                f"the policy returned actions shaped {U.shape}; expected "
                f"({idx.size}, {dom.code.n_vars}) (bits must be (n, {dom.code.d}))"
            )
        S2, r, term = dom.step(S, U, rng=rng)
        if full:
            total += r
            disc += g * r
            steps += 1
        else:
            total[idx] += r
            disc[idx] += g * r
            steps[idx] += 1
        g *= dom.gamma
        if term.any():
            dead = idx[term]
            terminated[dead] = True
            final[dead] = S2[term]
            keep = ~term
            idx, S = idx[keep], S2[keep]
            full = False
        else:
            S = S2
    final[idx] = S
    balanced = ~terminated & (steps == T)
    return EvalResult(total, steps, balanced, final, disc)
