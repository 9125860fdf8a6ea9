"""What turns a state -- or a state and the bits decided before it -- into ``Bits``; no Zenoh.

A coordination mode (paper §4.3 vs §5) is a *decider kind* here plus an argv kind in
:mod:`agents.launcher`; the process around a decider (:mod:`agents.process`) is the same for all:

* ``h`` -- :class:`HDecider`: one agent's slice of an H policy; its bits from the state alone
  (``bit_i = H_i1(s) > H_i0(s)``, :meth:`hswarm.policy.HPolicy.decide`).  No agent-to-agent
  messages.  Of an :class:`~hswarm.ensemble.EnsemblePolicy` an agent holds, for each of its
  dimensions, the member of that copy (:meth:`EnsemblePolicy.part`): the plant's soft vote over
  the copies is then the ensemble's decision.
* ``sequential`` -- :class:`ChainLink`: consecutive levels of a P&L-2011
  :class:`~hswarm.binary_search.TreePolicy`; link k decides its levels from the state *and* the
  prefix of levels decided by links 0..k-1 (:meth:`TreePolicy.decide_levels`), so a step needs
  N - 1 agent-to-agent messages on the critical path.
* ``central`` -- :class:`CentralDecider`: one process holding the whole H policy decides every
  agent's bits from the state.
* ``echo`` -- :class:`EchoDecider`: fixed bits, no policy evaluation (the transport floor of
  ``hswarm bench swarm``).

Bits convention (the wire's): bit ``k`` (LSB = 0) of an agent's integer is its decision for
``dims[k]``.  A chain prefix of ``m`` levels is carried as an integer whose bit ``j`` is
level ``j``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hswarm.artifact import policy_kind
from hswarm.binary_search import TreePolicy
from hswarm.ensemble import EnsemblePolicy
from hswarm.policy import HPolicy

MODES = ("h", "sequential", "central")
KINDS = ("h", "chain", "central", "echo")
#: The decider kind that runs each coordination mode's agents.
KIND_OF_MODE = {"h": "h", "sequential": "chain", "central": "central"}
CENTRAL = "central"  # the central decider's process name (its log and report file)
#: The per-answer options each decider kind honours (:mod:`agents.process`: the h and central
#: deciders answer through the same publication path; a chain link's bits are a prefix the next
#: link waits for, and the echo floor has no policy to explore); the options module refuses the
#: others before any process starts.
SUPPORTS: dict[str, frozenset[str]] = {
    "h": frozenset({"explore", "drop", "delay"}),
    "central": frozenset({"explore", "drop", "delay"}),
    "chain": frozenset(),
    "echo": frozenset(),
}


def pack_bits(bits: Sequence[int] | np.ndarray) -> int:
    """``Σ_k bits[k]·2^k``: the wire's integer of per-dimension bits (bit k ↔ dims[k])."""
    out = 0
    for k, b in enumerate(np.asarray(bits).tolist()):
        out |= (int(b) & 1) << k
    return out


def unpack_bits(value: int, n: int) -> list[int]:
    """The inverse of :func:`pack_bits` for ``n`` dimensions."""
    return [(int(value) >> k) & 1 for k in range(n)]


def check_policy(policy, mode: str) -> None:
    """The policy kind each mode needs, with the fix in the message."""
    if mode not in MODES:
        raise ValueError(f"--coordination {mode!r} is unknown: use one of {', '.join(MODES)}")
    kind = policy_kind(policy)
    if mode == "sequential" and kind != "treepolicy":
        raise ValueError(
            "--coordination sequential distributes a TreePolicy (P&L-2011), this is an H "
            "policy: pass a tree policy file or omit --policy to train one"
        )
    if mode != "sequential" and kind == "treepolicy":
        raise ValueError(
            f"--coordination {mode} needs an H policy, this is a TreePolicy: use "
            "--coordination sequential for a tree policy"
        )


def chain_order(groups: Mapping[str, Sequence[int]], d: int) -> list[str]:
    """Agents in chain order; their groups must be consecutive levels covering 0..d−1."""
    order = sorted(groups, key=lambda a: min(groups[a]))
    nxt = 0
    for a in order:
        g = list(groups[a])
        if g != list(range(nxt, nxt + len(g))):
            raise ValueError(
                f"sequential coordination needs each agent to hold consecutive tree levels in "
                f"order; {a} holds {g}: use --agents N or --groups like '0-7;8-15'"
            )
        nxt += len(g)
    if nxt != d:
        raise ValueError(f"the groups cover {nxt} of the policy's {d} levels")
    return order


def _check_dims(dims: Sequence[int], d: int, what: str) -> tuple[int, ...]:
    dims = tuple(int(i) for i in dims)
    if not dims or max(dims) >= d or min(dims) < 0 or len(set(dims)) != len(dims):
        raise ValueError(
            f"{what} {list(dims)} must be distinct dimensions of the policy's 0..{d - 1}"
        )
    return dims


class HDecider:
    """One agent of an H swarm: holds only its dimensions' weights (``HPolicy.slice``)."""

    kind = "h"

    def __init__(self, policy: HPolicy | EnsemblePolicy, dims: Sequence[int],
                 copies: Sequence[int] | None = None):
        kind = policy_kind(policy)
        if kind == "treepolicy":
            raise ValueError(
                "the plant serves a TreePolicy: its agents run in --coordination sequential "
                "(hswarm agent --decider chain)"
            )
        self.dims = _check_dims(dims, policy.d, "--dims")
        if kind == "h-ensemble":  # copy r of a dimension is decided by member r
            if copies is None:
                raise ValueError(
                    f"the plant serves an ensemble of {policy.K} policies: an agent needs "
                    "--copies (the copy index of each of its --dims; hswarm run sets it)")
            self.policy = policy.part(self.dims, [int(c) for c in copies])
        else:
            if copies is not None and any(int(c) for c in copies):
                raise ValueError("--copies is for an ensemble policy (hswarm run --ensemble K); "
                                 "this plant serves a single H policy")
            self.policy = policy.slice(self.dims)  # the full policy is not kept

    def decide(self, s: np.ndarray) -> tuple[int, list[float]]:
        """``(bits, margins)`` of one state: the wire integer and ``H_i1 − H_i0`` per dim."""
        return self.policy.decide_packed(s)


class EchoDecider:
    """Fixed bits 0 and margins 0 for ``dims``: no policy, the transport floor."""

    kind = "echo"

    def __init__(self, dims: Sequence[int]):
        self.dims = tuple(int(i) for i in dims)
        self._margins = [0.0] * len(self.dims)

    def decide(self, s: np.ndarray | None = None) -> tuple[int, list[float]]:  # noqa: ARG002
        return 0, self._margins


class CentralDecider:
    """One process deciding every agent's bits with the whole H policy."""

    kind = "central"

    def __init__(self, policy: HPolicy, groups: Mapping[str, Sequence[int]]):
        check_policy(policy, "central")
        if not getattr(policy, "is_full", False):
            raise ValueError("the central decider needs the full H policy, not a slice")
        self.policy = policy
        self.groups = {a: _check_dims(g, policy.d, f"the dims of {a}") for a, g in groups.items()}
        flat = sorted(i for g in self.groups.values() for i in g)
        if flat != list(range(policy.d)):
            raise ValueError(f"the groups {list(self.groups.values())} must partition the "
                             f"policy's dimensions 0..{policy.d - 1}")
        self._idx = [np.asarray(g, dtype=np.int64) for g in self.groups.values()]
        self._pow = [np.int64(1) << np.arange(len(g), dtype=np.int64) for g in self._idx]

    def decide(self, s: np.ndarray) -> list[tuple[int, list[float]]]:
        """Every agent's ``(bits, margins)``, in the order of ``groups``."""
        bits, margins = self.policy.decide(s)
        return [(int(bits[g] @ w), margins[g].tolist())
                for g, w in zip(self._idx, self._pow, strict=True)]


class ChainLink:
    """One link of the sequential chain: consecutive tree levels ``dims`` of a TreePolicy."""

    kind = "chain"

    def __init__(self, policy: TreePolicy, dims: Sequence[int]):
        check_policy(policy, "sequential")
        self.dims = _check_dims(dims, policy.d, "--dims")
        if list(self.dims) != list(range(self.dims[0], self.dims[0] + len(self.dims))):
            raise ValueError(f"--dims {list(self.dims)}: a chain link holds consecutive levels")
        self.policy = policy
        self.first = self.dims[0]  # the prefix length this link needs

    def decide(self, s: np.ndarray, prefix: int = 0) -> tuple[int, list[float], int]:
        """``(bits, margins, grown_prefix)``: this link's levels given ``prefix`` (the wire
        integer of levels ``0..first−1``); ``grown_prefix`` carries levels ``0..last``."""
        p = 0  # the vertex prefix, MSB first (level 0 is the top bit)
        for j in range(self.first):
            p = 2 * p + ((prefix >> j) & 1)
        bits, margins = self.policy.decide_levels(s, p, self.dims)
        mine = pack_bits(bits)
        return mine, list(margins), prefix | (mine << self.first)
