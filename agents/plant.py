"""The plant: hosts the PettingZoo swarm env, serves the policy, aggregates the agents' bits.

The plant is transport around a *state source*: :class:`EnvSource` (the swarm env; the normal
case) or :class:`ReplaySource` (recorded states, so that every configuration of a benchmark sees
the same ones).  Each step (:meth:`Plant.step_once`, the only one) it publishes ``State`` on
``hswarm/<swarm>/state`` and gathers one ``Bits`` per live agent for that step until all arrived
or ``--deadline-ms`` passed.  Bits of other steps
(``late_bits`` for earlier steps, ``wrong_step`` for later ones), of another policy id, another
swarm, an unknown agent or the wrong dimensions are dropped and counted; a missing agent's last
bits are held (``missing_bits``; never-seen agents hold 0).  The agents' integers are assembled
once into the joint bit vector, which the env decodes through its own
:class:`envs.swarm.Aggregator` and action code (``SwarmEnv.step_bits``), so the distributed and
the in-process paths decode identically.  ``agreement`` with the centralised decision of the same
policy is computed in one batch (``select_batch`` over every state of the run) when the summary is
made, off the control path.

Liveliness (``hswarm/<swarm>/alive/*``) tells the plant who is up: it waits for every expected
agent before the first step (naming who is missing after ``--wait-timeout``), stops waiting for
an agent whose token disappears (death) and waits for it again once it reappears (rejoin).

``latency_us`` is the decision latency: from the ``put`` of a state to the arrival of the last
live agent's bits for it (or the deadline); ``step_us`` is the whole control step.

Two subscribers: the *hot* one on ``hswarm/<swarm>/bits/*`` is all the step waits on; the *audit*
one on ``hswarm/<swarm>/**`` is drained after the step, so every other message on the swarm's keys
is classified without delaying a decision: traffic on any other key (``unexpected_key``), state
messages the plant did not publish (``foreign_state``) and the chain messages of
``--coordination sequential`` (``chain_seen_by_plant``) are measured, not assumed away.

Receiving uses FIFO channels only (no callbacks).  The deadline is a local wake-up message that a
timer thread puts on ``hswarm/<swarm>/bits/_deadline`` (no agent can have that name) with
``allowed_destination=SESSION_LOCAL``, so the main loop can block in ``recv()`` (lowest latency)
and still never wait past the deadline.  The wake-up carries a per-run random nonce: a message on
that key from anyone else is dropped as ``forged_deadline`` and cannot end a step early.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import os
import queue
import signal
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from agents import keys, session, wire
from agents.bus import bus_report
from agents.options import PlantOptions, SwarmOptions, add_arguments, check_writable
from agents.vote import MarginBounds, bounded_sum
from envs.swarm import SwarmEnv, parallel_env
from hswarm.artifact import PolicyError, load_policy, policy_from_bytes, policy_kind
from hswarm.samples import Samples

log = logging.getLogger("hswarm.plant")


#: Distinct off-protocol keys counted by name; the rest are counted under :data:`OTHER_KEYS`.
MAX_KEYS = 256

#: ``--gather`` modes: wait for every live agent, or for a copy of every dimension.
GATHER = ("all", "first")
#: What decides a dimension no copy of which arrived in time (``--fallback``): ``hold`` its last
#: bit (an actuator holds its last command), ``zero`` the bit of the code's neutral action (each
#: variable's level nearest 0), ``central`` the plant's own decision of the same policy -- a
#: degraded mode (the plant is then a central controller for those dimensions), reported as such.
FALLBACKS = ("hold", "zero", "central")
OTHER_KEYS = "(other keys)"

#: The "step" of the wake-up a death sends (no real step is negative).
DEATH = -1

#: Steps whose states wait for the batched agreement check (one ``select_batch`` per batch,
#: after a step, never inside the decision's gather).
AGREEMENT_BATCH = 4096
#: The summary's ``reward_per_1000_steps`` sums the reward of this many control steps each.
REWARD_BLOCK = 1000


class PlantError(RuntimeError):
    """The plant cannot run as configured (the message says what to change)."""


class AgentsMissing(PlantError):
    """Expected agents did not declare their liveliness token in time."""

    def __init__(self, missing: list[str], swarm: str, timeout: float):
        self.missing = list(missing)
        super().__init__(
            f"agents {', '.join(missing)} of swarm {swarm!r} did not come up within "
            f"{timeout:g} s (no liveliness token on hswarm/{swarm}/alive/<agent>): start them "
            "(hswarm agent --swarm ... --agent ... --dims ...), check they connect to this "
            "plant's endpoint, or raise --wait-timeout"
        )


def percentiles(xs) -> dict[str, float]:
    """``{p50, p90, p99, max, mean}`` of a sequence (µs in, µs out), NaN when empty."""
    a = np.asarray(xs, dtype=float)
    if a.size == 0:
        return {k: float("nan") for k in ("p50", "p90", "p99", "max", "mean")}
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {
        "p50": round(float(p50), 1),
        "p90": round(float(p90), 1),
        "p99": round(float(p99), 1),
        "max": round(float(a.max()), 1),
        "mean": round(float(a.mean()), 1),
    }


def replica_groups(primary: dict[str, tuple[int, ...]], k: int) -> dict[str, tuple[int, ...]]:
    """Every agent's dimensions with ``k`` copies of each: agent ``i`` (in order) holds its own
    group and the groups of the ``k − 1`` agents before it (cyclically), so the copies of a
    dimension sit on ``k`` different, consecutive agents and no agent holds one twice."""
    names = list(primary)
    if not 1 <= k <= len(names):
        raise ValueError(f"--replicas {k} is invalid with {len(names)} agents: need 1..{len(names)}"
                         " (every copy of a dimension on a different agent)")
    out = {}
    for i, a in enumerate(names):
        dims: list[int] = []
        for r in range(k):
            dims += primary[names[(i - r) % len(names)]]
        out[a] = tuple(dims)
    return out


def replica_copies(primary: dict[str, tuple[int, ...]], k: int) -> dict[str, tuple[int, ...]]:
    """The copy index of every dimension :func:`replica_groups` gives an agent, in the same
    order: agent ``i``'s own group is copy 0, the group of the agent ``r`` before it copy ``r``
    (with an ensemble, copy ``r`` is decided by member ``r``)."""
    names = list(primary)
    return {a: tuple(r for r in range(k) for _ in primary[names[(i - r) % len(names)]])
            for i, a in enumerate(names)}


def replicas_for(policy, requested: int) -> int:
    """Copies per dimension for ``policy``: an ensemble of K runs with K (``requested`` 1, the
    default, means K; any other value is a ``ValueError``); any other policy ``requested``."""
    if policy_kind(policy) != "h-ensemble":
        return int(requested)
    if requested not in (1, policy.K):
        raise ValueError(f"an ensemble of {policy.K} runs with --replicas {policy.K} "
                         f"(one copy per member), not {requested}")
    return policy.K


class EnvSource:
    """The state source of a normal run: the PettingZoo swarm env stepped with the joint bits."""

    def __init__(self, env: SwarmEnv, seed: int, start: str):
        self.env, self.seed, self.start = env, int(seed), start

    def reset(self) -> None:
        self.env.reset(seed=self.seed, options={"start": self.start})

    def state(self, k: int) -> np.ndarray:  # noqa: ARG002
        return self.env.physical_state

    def step(self, bits: np.ndarray) -> tuple[float, bool, bool]:
        return self.env.step_bits(bits)


class ReplaySource:
    """Recorded states (cycled) instead of the env: every configuration of a benchmark sees
    exactly the same states.  Reward 0, never terminates."""

    def __init__(self, states):
        self.replay = np.asarray(states, dtype=float)
        if self.replay.ndim != 2 or len(self.replay) == 0:
            raise PlantError("replay states must be a non-empty (n, state_dim) array")

    def reset(self) -> None:
        pass

    def state(self, k: int) -> np.ndarray:
        return self.replay[k % len(self.replay)]

    def step(self, bits: np.ndarray) -> tuple[float, bool, bool]:  # noqa: ARG002
        return 0.0, False, False


class LatencyRecord:
    """Bounded latency record: a histogram of log-spaced bins (0.5% wide, 0.1 µs to 1000 s,
    HdrHistogram's idea) plus exact count, mean and max, and the last ``recent`` values for the
    progress line.  Memory is fixed however long the run; percentiles are within 0.5%."""

    LO, HI, REL = 0.1, 1e9, 0.005  # µs

    def __init__(self, recent: int = 500):
        self._log_lo = math.log(self.LO)
        self._step = math.log1p(self.REL)
        n = int(math.ceil((math.log(self.HI) - self._log_lo) / self._step)) + 1
        self.counts = np.zeros(n, dtype=np.int64)
        self.n, self.total, self.max = 0, 0.0, 0.0
        self.recent: deque[float] = deque(maxlen=recent)

    def add(self, us: float) -> None:
        i = int((math.log(max(us, self.LO)) - self._log_lo) / self._step)
        self.counts[min(i, len(self.counts) - 1)] += 1
        self.n += 1
        self.total += us
        self.max = max(self.max, us)
        self.recent.append(us)

    def percentiles(self) -> dict[str, float]:
        """``{p50, p90, p99, max, mean}`` (µs; NaN when empty), each percentile the geometric
        centre of its bin (capped at the exact max)."""
        if self.n == 0:
            return {k: float("nan") for k in ("p50", "p90", "p99", "max", "mean")}
        cum = np.cumsum(self.counts)
        out = {}
        for name, q in (("p50", 0.50), ("p90", 0.90), ("p99", 0.99)):
            i = int(np.searchsorted(cum, q * self.n))
            centre = math.exp(self._log_lo + (i + 0.5) * self._step)
            out[name] = round(min(centre, self.max), 1)
        out["max"] = round(self.max, 1)
        out["mean"] = round(self.total / self.n, 1)
        return out


class Plant:
    """The plant of one swarm on an open Zenoh session (the caller closes the session)."""

    def __init__(
        self,
        z: zenoh.Session,
        swarm: str,
        domain: str,
        policy,
        groups=None,
        *,
        deadline_ms: float = 50.0,
        realtime: bool = False,
        seed: int = 0,
        start: str = "test",
        max_cycles: int | None = None,
        domain_params: dict | None = None,
        warmup: int = 0,
        chunk_bytes: int = wire.CHUNK_BYTES,
        states=None,
        replicas: int = 1,
        gather: str = "all",
        fallback: str = "hold",
        record: bool = False,
    ):
        """``warmup``: the first steps not counted in the latency percentiles; ``chunk_bytes``:
        the size of the policy chunks served (at most ~60 KiB in the low-latency transport);
        ``states``: replay these states instead of stepping the env (:class:`ReplaySource`);
        ``replicas``: copies of every dimension, held by different agents (:func:`replica_groups`),
        decided by the sign of the sum of the margins that arrived; ``gather``: ``"all"`` waits
        for every live agent, ``"first"`` steps as soon as every dimension has a copy (the hedged
        request of "The Tail at Scale"; the slower copies arrive as ``late_bits``);
        ``fallback``: what decides a dimension none of whose copies arrived (:data:`FALLBACKS`).
        ``realtime``: the plant keeps the domain's clock -- step ``k`` is published at
        ``t0 + k·dt`` and gathered until its period ends (or the deadline, if sooner); a step
        that overran a period costs the plant the periods it missed, stepped with the last
        bits held (``overrun_periods``), as a real plant would have moved on.
        ``record``: keep every transition ``(s, a, r, s', done)`` exactly as applied -- ``a`` the
        vertex of the joint bits the env was stepped with (held, fallback, replicated and
        explored bits included) -- for :meth:`samples`."""
        self.z = z
        self.swarm = wire.check_name(swarm, "swarm")
        try:
            self.env = parallel_env(domain, groups, max_cycles=max_cycles,
                                    **(domain_params or {}))
        except (ValueError, KeyError, TypeError) as exc:
            raise PlantError(f"cannot build the {domain!r} swarm env: {exc}") from None
        self.domain = self.env.domain
        self.agg = self.env.aggregator
        self.source = EnvSource(self.env, seed, start) if states is None else ReplaySource(states)
        if not getattr(policy, "is_full", True):  # a TreePolicy is always whole
            raise PlantError("the plant needs the full policy (all dimensions), not a slice")
        if policy.code != self.domain.code:
            raise PlantError(
                f"the policy's action code {policy.code!r} is not the {domain} domain's "
                f"{self.domain.code!r}: train the policy for this domain"
            )
        self.policy = policy
        self.policy_kind = policy_kind(policy)
        self.policy_id = policy.policy_id
        self.blob = policy.to_bytes()
        self.chunk_bytes = int(chunk_bytes)
        self.chunks = wire.chunks(self.swarm, self.policy_id, self.blob, self.chunk_bytes)
        self._served = {self.policy_id: self.chunks}  # id -> chunks (the active and a pending one)
        self.deadline_ns = int(float(deadline_ms) * 1e6)
        if not self.deadline_ns > 0:
            raise PlantError(f"--deadline-ms={deadline_ms} is invalid: need > 0")
        self.realtime = bool(realtime)
        self.warmup = int(warmup)
        self.seed, self.start = int(seed), start
        self.agents = list(self.agg.agents)
        self.primary = {a: tuple(self.agg.group(a)) for a in self.agents}
        try:
            self.groups = replica_groups(self.primary, int(replicas))
        except ValueError as exc:
            raise PlantError(str(exc)) from None
        self.replicas = int(replicas)
        wide = {a: len(g) for a, g in self.groups.items() if len(g) > wire.MAX_GROUP_DIMS}
        if wide:
            a, n = next(iter(wide.items()))
            raise PlantError(f"{a} would hold {n} dimensions: one agent holds at most "
                             f"{wire.MAX_GROUP_DIMS} (its bits are one 64-bit integer on the "
                             "wire): use more agents (--agents) or fewer --replicas")
        self.copies = replica_copies(self.primary, self.replicas)
        if self.policy_kind == "h-ensemble" and policy.K != self.replicas:
            raise PlantError(
                f"the policy is an ensemble of {policy.K}: run it with --replicas {policy.K} "
                f"(one copy of every dimension per member), not {self.replicas}")
        if gather not in GATHER:
            raise PlantError(f"--gather {gather!r} is unknown: use one of {', '.join(GATHER)}")
        self.gather_first = gather == "first"
        self.gather_mode = gather
        # what --gather first must cover before it steps: a copy of every dimension; with an
        # ensemble a copy of every (dimension, member) -- only then is the soft vote the
        # ensemble's decision (every member votes), so the hedge waits for every live agent
        if self.policy_kind == "h-ensemble":
            self._cover = {a: tuple(zip(g, self.copies[a], strict=True))
                           for a, g in self.groups.items()}
        else:
            self._cover = {a: tuple(g) for a, g in self.groups.items()}
        self._cover_all = frozenset(x for c in self._cover.values() for x in c)
        if fallback not in FALLBACKS:
            raise PlantError(f"--fallback {fallback!r} is unknown: use one of "
                             f"{', '.join(FALLBACKS)}")
        self.fallback = fallback
        if record and states is not None:
            raise PlantError("--record needs the env as the state source, not replayed states")
        self._rec: dict[str, list] | None = (
            {"s": [], "a": [], "r": [], "s2": [], "done": []} if record else None)
        self._dt_ns = int(float(self.domain.dt) * 1e9)  # the clock of --realtime
        self._margin_ns = self._dt_ns // 10  # left in a period for the env step and decoding
        self._clock0 = time.perf_counter_ns()
        code = self.domain.code  # the neutral action's bits (each variable's level nearest 0)
        self._zero_bits = np.asarray(code.bits_of_levels(code.levels_of_values(
            np.zeros(code.n_vars))), dtype=np.uint8).reshape(-1)
        # one assembly of the joint bits: dimension j is bit shift[j] of agent owner[j]'s integer
        d = self.domain.code.d
        self._owner = np.empty(d, dtype=np.int64)
        self._shift = np.empty(d, dtype=np.int64)
        for i, g in enumerate(self.primary.values()):
            self._owner[list(g)] = i
            self._shift[list(g)] = np.arange(len(g))
        # with replicas: every agent's dims as an index array, for the soft vote
        self._dims = {a: np.asarray(g, dtype=np.int64) for a, g in self.groups.items()}
        self._last_bits = self._zero_bits.copy()  # a dimension never heard: the neutral action
        self.held_bits = 0  # (step, dimension) decisions with no copy: by the fallback
        self.overrun_periods = 0  # --realtime: control periods the plant stepped without bits
        self.refused_states = 0  # states of the source that were not finite
        self.stop_reason: str | None = None
        # live policy swaps (swap(), hswarm swap): announced ahead, activated at one step
        self._pending: dict | None = None
        self.policy_switches: list[dict] = []
        self.old_policy_bits = 0  # bits under a replaced policy for a step after its swap
        self.mixed_steps = 0  # steps whose accepted bits came from more than one policy
        self._swap_requests: queue.SimpleQueue = queue.SimpleQueue()  # from hswarm swap
        self._replaced: set[str] = set()
        self.decided_by_replica = 0  # (step, dimension) decisions without the primary's copy
        self.tied_bits = 0  # (step, dimension) decisions whose copies' margins cancelled
        self._changes = np.zeros(d, dtype=np.int64)  # per dimension: steps its bit changed
        self.not_waited_for = 0  # (step, agent): live agents --gather first stepped without
        self.flip_p = 0.0  # --fault flip:P
        self.flipped_bits = 0
        self.clipped_margins = 0  # copies' margins the bounded vote clipped (agents.vote)
        self._bounds: MarginBounds | None = None  # of the active policy, built on first use
        self._copy_col = {a: np.asarray(c, dtype=np.int64) for a, c in self.copies.items()}
        self._rng = np.random.default_rng(seed)
        self.steps_uncovered = 0  # steps with at least one dimension held
        self.fault_step: int | None = None  # agreement_after_faults counts from here
        self.agree_after = 0
        # keys
        sw = self.swarm  # every key from the one table (agents.keys.KEYS)
        self.state_key = wire.state_key(sw)
        self.bits_prefix = keys.prefix("bits", sw)
        self.alive_prefix = keys.prefix("alive", sw)
        self.chain_prefix = keys.prefix("chain", sw)  # links of --coordination sequential
        self.chain_seen = 0
        self.wake_key = keys.expr("deadline", sw)
        self._nonce = os.urandom(8)
        self._death_wake = self._wake(DEATH)
        # state of the run
        self.alive: dict[str, bool] = dict.fromkeys(self.agents, False)
        self.deaths: Counter[str] = Counter()
        self.joins: Counter[str] = Counter()
        self.rejoined: Counter[str] = Counter()  # rejoins whose agent then answered a step
        self._rejoining: set[str] = set()  # back by liveliness, no bits accepted yet
        self.drops = wire.DropCounter(log)
        self.unexpected_keys: Counter[str] = Counter()
        self.foreign_state = 0
        self.missing: Counter[str] = Counter()
        self.late_bits = 0
        self.bits_received = 0
        self.states_sent = 0
        self.policy_requests = 0
        self.latency_us = LatencyRecord()  # bounded: a long run must not grow the plant
        self.step_us = LatencyRecord()
        self.deadline_steps = 0
        self.agree_steps = 0
        self._seen_states: list[np.ndarray] = []  # (state, joint bits) of every step since
        self._seen_bits: list[np.ndarray] = []  # step _seen_from, for the batched agreement
        self._seen_from = 0
        self.steps = 0
        self.episodes = 1
        self.total_reward = 0.0
        self.reward_blocks: list[float] = []  # reward per REWARD_BLOCK control steps (with the
        # periods an overrun stepped after them)
        self.terminated = False
        self.truncated = False
        self.events: list[dict] = []
        self._t0 = time.monotonic()
        self._cpu0 = time.process_time()
        self._th0 = time.thread_time()
        self._pack_state = wire.StatePacker(self.swarm, self.policy_id).pack
        # zenoh entities: channels, never callbacks
        self._hot = z.declare_subscriber(keys.expr("bits_all", sw),
                                         zenoh.handlers.FifoChannel(16384))
        self._audit = z.declare_subscriber(keys.expr("swarm", sw),
                                           zenoh.handlers.FifoChannel(16384))
        self._live = z.liveliness().declare_subscriber(
            keys.expr("alive_all", sw), zenoh.handlers.FifoChannel(4096), history=True
        )
        self._queryable = z.declare_queryable(
            wire.policy_key(self.swarm), zenoh.handlers.FifoChannel(256)
        )
        self._pub = z.declare_publisher(
            self.state_key, express=True, allowed_destination=zenoh.Locality.REMOTE
        )
        self._swap_pub = z.declare_publisher(
            wire.swap_key(self.swarm), allowed_destination=zenoh.Locality.REMOTE)
        self._admin = z.declare_queryable(wire.admin_swap_key(self.swarm),
                                          zenoh.handlers.FifoChannel(16))
        self._arm_q: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        self._server = threading.Thread(target=self._serve_policy, name="policy", daemon=True)
        self._server.start()
        # a second liveliness subscriber, on a thread: a death wakes a waiting gather at once
        # (the main thread still reads the first one, so all bookkeeping stays in one thread)
        self._live_watch = z.liveliness().declare_subscriber(
            keys.expr("alive_all", sw), zenoh.handlers.FifoChannel(4096))
        self._watcher = threading.Thread(target=self._watch_deaths, name="deaths", daemon=True)
        self._watcher.start()
        self._timer = threading.Thread(target=self._deadlines, name="deadline", daemon=True)
        self._timer.start()
        self._admin_thread = threading.Thread(target=self._serve_admin, name="admin",
                                              daemon=True)
        self._admin_thread.start()

    @classmethod
    def from_options(cls, z: zenoh.Session, opts: SwarmOptions, policy, **extra) -> Plant:
        """The plant of ``opts`` (``hswarm plant``, ``hswarm run``, the cluster's plant): the
        one place options become a Plant; ``extra``: programmatic arguments (``states``,
        ``warmup``, ``chunk_bytes``, ``record``)."""
        return cls(z, opts.swarm, opts.domain, policy, opts.group_spec,
                   deadline_ms=opts.deadline_ms, realtime=opts.realtime, seed=opts.seed,
                   replicas=replicas_for(policy, opts.replicas), gather=opts.gather,
                   fallback=opts.fallback, domain_params=dict(opts.domain_params), **extra)

    # ------------------------------------------------------------------ threads
    def _serve_policy(self) -> None:
        """Answer ``hswarm/<swarm>/policy?chunk=i[;policy_id=...]`` with chunk ``i``: of the
        policy asked for, of the running one when none is named, and of the running one too when
        the id asked for was replaced by a live swap (the chunks carry their own id: an agent
        started with the replaced ``--policy-id``, e.g. restarted, learns the current one)."""
        key = wire.policy_key(self.swarm)
        while True:
            try:
                q = self._queryable.recv()
            except Exception:  # channel closed: the plant is shutting down
                return
            try:
                params = q.parameters
                want = params.get("policy_id")
                raw = params.get("chunk") or "0"
                i = int(raw) if raw.isdigit() else -1
                served = self._served  # one read: the main thread replaces the dict whole
                chunks = served.get(want) if want else served.get(self.policy_id)
                if chunks is None and want in self._replaced:  # the swap's successor
                    chunks = served.get(self.policy_id)
                if chunks is None:
                    q.reply_err(
                        f"this plant serves policy {self.policy_id}, not {want}".encode()
                    )
                elif 0 <= i < len(chunks):
                    q.reply(key, chunks[i].encode())
                    self.policy_requests += 1
                else:
                    q.reply_err(f"chunk {raw!r} is not in 0..{len(chunks) - 1}".encode())
            except Exception as exc:  # a bad query must not stop the server
                log.warning("policy query failed: %s", exc)
            finally:
                q.drop()

    def _wake(self, step: int) -> bytes:
        return msgpack.packb([self._nonce, step])

    def _serve_admin(self) -> None:
        """Answer ``hswarm swap``'s queries on ``hswarm/<swarm>/admin/swap`` (payload: a policy
        artifact; parameter ``at``: the activation step): the artifact is verified here, the swap
        made by the main thread between two steps; the reply is JSON ``{policy_id, step}`` or an
        error naming the cause."""
        while True:
            try:
                q = self._admin.recv()
            except Exception:  # channel closed
                return
            try:
                data = q.payload.to_bytes() if q.payload is not None else b""
                at = q.parameters.get("at")
                try:
                    pol = policy_from_bytes(data, source="the swap request")
                    at_step = int(at) if at else None
                except (PolicyError, ValueError) as exc:
                    q.reply_err(str(exc).encode())
                    continue
                done = threading.Event()
                box: dict = {}
                self._swap_requests.put((pol, at_step, done, box))
                if not done.wait(10.0):
                    q.reply_err(b"the plant did not take the swap within 10 s (is it stepping?)")
                elif "error" in box:
                    q.reply_err(box["error"].encode())
                else:
                    q.reply(wire.admin_swap_key(self.swarm), json.dumps(box).encode())
            except Exception as exc:  # a bad query must not stop the server
                log.warning("swap query failed: %s", exc)
            finally:
                q.drop()

    def _deadlines(self) -> None:
        """Put a local wake-up message when an armed step's deadline passes."""
        item = self._arm_q.get()
        while item is not None:
            step, t_ns = item
            try:
                item = self._arm_q.get(timeout=max(0.0, (t_ns - time.perf_counter_ns()) / 1e9))
                continue  # re-armed before the deadline
            except queue.Empty:
                pass
            try:
                self.z.put(self.wake_key, self._wake(step),
                           allowed_destination=zenoh.Locality.SESSION_LOCAL)
            except Exception:  # session closed
                return
            item = self._arm_q.get()

    def _watch_deaths(self) -> None:
        """Put a local wake-up (step ``-1``) when a liveliness token disappears, so that a gather
        stops waiting for a dead agent now, not at the deadline."""
        while True:
            try:
                sample = self._live_watch.recv()
            except Exception:  # channel closed: the plant is shutting down
                return
            if sample.kind != zenoh.SampleKind.PUT:
                try:
                    self.z.put(self.wake_key, self._wake(DEATH),
                               allowed_destination=zenoh.Locality.SESSION_LOCAL)
                except Exception:  # session closed
                    return

    def _is_wake(self, payload: bytes, step: int) -> bool:
        """Is this message on the wake key our deadline for ``step``?  A stale wake-up of an
        earlier step is ignored; anything without our nonce is counted as forged."""
        if payload == self._wake(step):
            return True
        try:
            nonce, _ = msgpack.unpackb(payload)
            ours = nonce == self._nonce
        except Exception:  # msgpack raises several unrelated types; garbage is forged
            ours = False
        if not ours:
            self.drops.drop("forged_deadline", "a deadline message the plant did not send",
                            self.wake_key)
        return False

    # ------------------------------------------------------------------ liveliness
    def _liveliness(self, sample) -> None:
        agent = str(sample.key_expr)[len(self.alive_prefix) :]
        if agent not in self.alive:
            self.drops.drop("unknown_agent", f"liveliness of unknown agent {agent!r}")
            return
        t = round(time.monotonic() - self._t0, 3)
        if sample.kind == zenoh.SampleKind.PUT:
            if not self.alive[agent]:
                self.alive[agent] = True
                self.joins[agent] += 1
                ev = "join" if self.joins[agent] == 1 else "rejoin"
                if ev == "rejoin":  # counted in rejoins once it answers (gather)
                    self._rejoining.add(agent)
                self.events.append({"t": t, "step": self.steps, "agent": agent, "event": ev})
                log.info("%s %s at step %d", agent, ev, self.steps)
        else:
            if self.alive[agent]:
                self.alive[agent] = False
                self._rejoining.discard(agent)
                self.deaths[agent] += 1
                self.events.append({"t": t, "step": self.steps, "agent": agent, "event": "death"})
                log.warning("%s died at step %d (liveliness token gone)", agent, self.steps)

    def poll_liveliness(self) -> None:
        while (s := self._live.try_recv()) is not None:
            self._liveliness(s)

    def wait_for_agents(self, timeout: float = 60.0,
                        check: Callable[[list[str]], None] | None = None) -> None:
        """Block until every expected agent's token is up; :class:`AgentsMissing` otherwise.
        ``check(missing)`` runs on every poll (the launcher raises there when a process it
        started has exited)."""
        end = time.monotonic() + timeout
        while True:
            self.poll_liveliness()
            missing = [a for a in self.agents if not self.alive[a]]
            if not missing:
                return
            if check is not None:
                check(missing)
            if time.monotonic() > end:
                raise AgentsMissing(missing, self.swarm, timeout)
            time.sleep(0.01)

    # ------------------------------------------------------------------ stepping
    def reset(self) -> None:
        self.source.reset()

    def _take_bits(self, key: str, sample, step: int, got: dict, waiting: set) -> None:
        """One sample of the hot subscriber (a bits key): validate, keep this step's."""
        self.bits_received += 1
        agent = key[len(self.bits_prefix) :]
        try:
            b = wire.decode_bits(sample.payload.to_bytes())
        except wire.WireError as exc:
            self.drops.drop(exc, key=key)
            return
        if agent not in self.groups:
            self.drops.drop("unknown_agent", f"bits from unknown agent {agent!r}", key)
        elif b.agent != agent:
            self.drops.drop("agent_mismatch", f"{b.agent!r} published on {key}", key)
        elif b.swarm != self.swarm:
            self.drops.drop("wrong_swarm", f"bits for swarm {b.swarm!r}", key)
        elif b.policy_id != self.policy_id and b.policy_id in self._replaced:
            self.old_policy_bits += 1  # an agent that did not switch in time: missing
        elif b.policy_id != self.policy_id:
            self.drops.drop(
                "wrong_policy",
                f"{agent} acts under policy {b.policy_id[:12]}, the plant runs "
                f"{self.policy_id[:12]}: restart the agent so it fetches this policy",
                key,
            )
        elif b.dims != self.groups[agent]:
            self.drops.drop(
                "wrong_dims",
                f"{agent} sent dims {list(b.dims)}, it owns {list(self.groups[agent])}",
                key,
            )
        elif b.step < step:
            self.late_bits += 1
        elif b.step > step:
            self.drops.drop("wrong_step", f"bits for step {b.step} during step {step}", key)
        elif agent in got:
            self.drops.drop("duplicate", f"second bits of {agent} for step {step}", key)
        else:
            if self.flip_p:
                self._flip(b)
            got[agent] = b
            waiting.discard(agent)

    def _vote_bounds(self) -> MarginBounds:
        """The bounds of the bounded vote for the active policy (rebuilt after a swap)."""
        if self._bounds is None or self._bounds.policy_id != self.policy_id:
            self._bounds = MarginBounds(self.policy, self.groups, self.copies,
                                        self.policy_kind == "h-ensemble")
        return self._bounds

    def _flip(self, b: wire.Bits) -> None:
        """``--fault flip:P``: flip each received decision with probability P before decoding,
        counted in ``flipped_bits``.  The flipped copy's margin becomes a draw of ``|H_i1 −
        H_i0|`` from the policy's training profile with the flipped bit's sign
        (:meth:`agents.vote.MarginBounds.draw`): a wrong decision as confident as the policy's
        own; a policy without a profile negates the real margin (the old model)."""
        flips = self._rng.random(len(b.dims)) < self.flip_p
        if flips.any():
            bounds = self._vote_bounds()
            margins = list(b.margins)
            for k in np.flatnonzero(flips).tolist():
                b.bits ^= 1 << k
                if bounds.quantiles is None:
                    margins[k] = -margins[k]
                else:
                    margins[k] = bounds.draw(b.agent, k, self._rng) * (
                        1.0 if (b.bits >> k) & 1 else -1.0)
            b.margins = tuple(margins)
            self.flipped_bits += int(flips.sum())

    def _hot_sample(self, sample, step: int, got: dict, waiting: set) -> bool:
        """Handle one sample of ``bits/*``; True if it is this step's deadline.  A death wake-up
        re-reads liveliness and stops waiting for the agents that are gone."""
        key = str(sample.key_expr)
        if key == self.wake_key:
            payload = sample.payload.to_bytes()
            if payload == self._death_wake:
                self.poll_liveliness()
                waiting.intersection_update(a for a in waiting if self.alive[a])
                return False
            return self._is_wake(payload, step)
        self._take_bits(key, sample, step, got, waiting)
        return False

    def audit(self) -> None:
        """Classify what arrived on ``hswarm/<swarm>/**`` besides the bits (after the step)."""
        while (sample := self._audit.try_recv()) is not None:
            key = str(sample.key_expr)
            if key.startswith(self.bits_prefix):
                continue  # the hot subscriber's (the wake key included)
            if key == self.state_key:
                self.foreign_state += 1
                self.drops.drop("foreign_state", "a state message the plant did not publish",
                                key)
            elif key.startswith(self.chain_prefix):  # sequential coordination: seen, not ours
                self.chain_seen += 1
            else:
                if key in self.unexpected_keys or len(self.unexpected_keys) < MAX_KEYS:
                    self.unexpected_keys[key] += 1
                else:  # bounded: a flood of distinct rogue keys must not grow the plant
                    self.unexpected_keys[OTHER_KEYS] += 1
                self.drops.drop("unexpected_key", f"message on {key}, outside the protocol", key)

    def gather(self, k: int, s: np.ndarray) -> tuple[np.ndarray, int]:
        """Publish state ``s`` as step ``k`` and gather the bits of every live agent until all
        have answered or the deadline passes; returns ``(joint bits (d,) uint8, t0_ns)``.  An
        agent that did not answer keeps its last bits (counted in ``missing``)."""
        self.poll_liveliness()
        waiting = {a for a in self.agents if self.alive[a]}
        got: dict[str, wire.Bits] = {}
        payload = self._pack_state(k, time.time_ns(), s)
        t0 = time.perf_counter_ns()
        self._pub.put(payload)
        due = t0 + self.deadline_ns
        if self.realtime:  # the clock does not wait: gather until this period's end at most
            end = self._clock0 + (self.steps + self.overrun_periods + 1) * self._dt_ns
            due = min(due, end - self._margin_ns)
        self._arm_q.put((k, due))
        self.states_sent += 1
        hit_deadline = False
        uncovered = set(self._cover_all) if self.gather_first else None
        counted = 0
        while waiting:
            if self._hot_sample(self._hot.recv(), k, got, waiting):
                hit_deadline = True
                break
            if uncovered is not None and len(got) > counted:  # --gather first: stop once
                for a in list(got)[counted:]:  # every dimension has a copy
                    uncovered.difference_update(self._cover[a])
                counted = len(got)
                if not uncovered:
                    break
        t1 = time.perf_counter_ns()
        if k >= self.warmup:  # the first steps are not counted
            self.latency_us.add((t1 - t0) / 1e3)
        if hit_deadline:
            self.deadline_steps += 1
        # drain what else is already queued (late bits, garbage) without blocking
        while (extra := self._hot.try_recv()) is not None:
            self._hot_sample(extra, k, got, waiting)
        if len(got) > 1 and len({b.policy_id for b in got.values()}) > 1:
            self.mixed_steps += 1  # never, by construction: checked, not assumed
        for a in self._rejoining.intersection(got):  # back, and its bits were accepted
            self._rejoining.discard(a)
            self.rejoined[a] += 1
        covered_early = uncovered is not None and not uncovered and not hit_deadline
        for a in self.agents:
            if a not in got:
                if covered_early and a in waiting:  # --gather first did not wait for it
                    self.not_waited_for += 1
                else:
                    self.missing[a] += 1
        bits = self._decode(got, s) if self.replicas > 1 else self._assemble(got, s)
        self._last_bits = bits
        return bits, t0

    def _fallback_bits(self, s: np.ndarray) -> np.ndarray:
        """The ``(d,)`` bits :data:`FALLBACKS` gives the dimensions without a copy."""
        if self.fallback == "hold":
            return self._last_bits
        if self.fallback == "zero":
            return self._zero_bits
        return np.asarray(self.policy.select(s), dtype=np.uint8)  # central: degraded

    def _assemble(self, got: dict[str, wire.Bits], s: np.ndarray) -> np.ndarray:
        """One copy per dimension: the agents' integers into the joint bits; a missing agent's
        dimensions are decided by the fallback (counted in ``held_bits``)."""
        if len(got) == len(self.agents):
            ints = [got[a].bits for a in self.agents]
            return ((np.asarray(ints, dtype=np.int64)[self._owner] >> self._shift) & 1).astype(
                np.uint8)
        ints, arrived = [], []
        for a in self.agents:
            b = got.get(a)
            ints.append(0 if b is None else b.bits)
            arrived.append(b is not None)
            if b is None:
                self.held_bits += len(self.primary[a])
        self.steps_uncovered += 1
        new = (np.asarray(ints, dtype=np.int64)[self._owner] >> self._shift) & 1
        return np.where(np.asarray(arrived)[self._owner], new,
                        self._fallback_bits(s)).astype(np.uint8)

    def _decode(self, got: dict[str, wire.Bits], s: np.ndarray) -> np.ndarray:
        """Soft decoding of the copies (§4.5's redundancy, on the margins), bounded: each
        dimension's bit is the sign of the sum of the copies' margins ``H_i1 − H_i0`` after
        clipping each to its training scale and, for copies of one function, to the lower
        median of the copies' ``|m|`` (:mod:`agents.vote`: no copy can buy the vote; counted
        in ``clipped_margins``); a single copy decides its own bit (``bits == (margins >
        0)``, checked on the wire).  A dimension without a copy is decided by the fallback and
        counted.  A tie (copies whose margins cancel exactly, e.g. two identical copies of
        which one was flipped) keeps the last decision (``tied_bits``) instead of 0."""
        d = len(self._last_bits)
        bounds = self._vote_bounds()
        M = np.full((d, self.replicas), np.nan)  # (dimension, copy): the margins that arrived
        for a, b in got.items():
            m, n = bounds.clip(a, b.margins)
            M[self._dims[a], self._copy_col[a]] = m
            self.clipped_margins += n
        total, count, n = bounded_sum(M, bounds.same_function)
        self.clipped_margins += n
        have = count > 0
        held = d - int(have.sum())
        bits = (total > 0) if not held else np.where(have, total > 0, self._fallback_bits(s))
        tie = have & (total == 0)  # e.g. two identical copies, one flipped: no evidence
        if tie.any():
            bits = np.where(tie, self._last_bits, bits)  # keep the last decision
            self.tied_bits += int(tie.sum())
        bits = bits.astype(np.uint8)
        if held:
            self.held_bits += held
            self.steps_uncovered += 1
        for a, g in self.primary.items():  # decided without the primary holder's copy
            if a not in got:
                self.decided_by_replica += int(have[list(g)].sum())
        return bits

    # ------------------------------------------------------------------ live swap
    @property
    def swap_lead(self) -> int:
        """Steps between a swap's announcement and its activation by default: one second of
        control periods, at least 50 steps (time for every agent to fetch and verify)."""
        return swap_lead_steps(self.domain.dt)

    def swap(self, policy, at_step: int | None = None, lead_steps: int | None = None) -> int:
        """Announce ``policy`` to replace the running one from step ``at_step`` on (default:
        ``lead_steps`` ahead, default 1 s of control periods, at least 50 steps) and return that
        step.  The plant serves it at once (``policy_id=`` queries), announces it on
        ``hswarm/<swarm>/swap`` until the activation, and from that step publishes states under
        the new id and accepts only bits under it.  :class:`PlantError` if it does not fit."""
        kind = policy_kind(policy)
        if kind not in ("hpolicy", "h-ensemble") or kind != self.policy_kind:
            # the agents were started for this kind (an ensemble's get --copies): keep it
            raise PlantError(f"a live swap replaces an H policy by an H policy and an ensemble "
                             f"by an ensemble (running {self.policy_kind}, got {kind})")
        if not getattr(policy, "is_full", False) or policy.code != self.domain.code:
            raise PlantError("the new policy must be a full policy of this domain's action code")
        if kind == "h-ensemble" and policy.K != self.replicas:
            raise PlantError(f"the new policy has {policy.K} members, this run "
                             f"{self.replicas} copies per dimension: they must match")
        if policy.policy_id == self.policy_id:
            raise PlantError(f"policy {policy.policy_id[:12]} is already running")
        if self._pending is not None:
            raise PlantError(f"a swap to {self._pending['policy_id'][:12]} is already pending "
                             f"for step {self._pending['step']}")
        if lead_steps is None:
            lead_steps = self.swap_lead
        step = int(at_step) if at_step is not None else self.steps + int(lead_steps)
        if step <= self.steps:
            raise PlantError(f"--swap-at {step}: the run is already at step {self.steps}")
        blob = policy.to_bytes()
        chunks = wire.chunks(self.swarm, policy.policy_id, blob, self.chunk_bytes)
        self._served = {self.policy_id: self.chunks, policy.policy_id: chunks}
        self._pending = {"policy": policy, "policy_id": policy.policy_id, "step": step,
                         "announced_at": self.steps, "blob": blob, "chunks": chunks}
        self._announce()
        log.info("swap to policy %s announced for step %d", policy.policy_id[:12], step)
        return step

    def _announce(self) -> None:
        p = self._pending
        self._swap_pub.put(wire.Swap(self.swarm, p["policy_id"], p["step"]).encode())

    def _swap_tick(self) -> None:
        """Between steps: take ``hswarm swap`` requests, repeat a pending announcement, and
        activate the swap at its step (the agreement batch of the old policy is closed first)."""
        while True:
            try:
                pol, at_step, done, box = self._swap_requests.get_nowait()
            except queue.Empty:
                break
            try:
                box.update(policy_id=pol.policy_id, step=self.swap(pol, at_step))
            except PlantError as exc:
                box["error"] = str(exc)
            done.set()
        p = self._pending
        if p is None:
            return
        if self.steps < p["step"]:
            if (self.steps - p["announced_at"]) % 10 == 0:  # late joiners hear it too
                self._announce()
            return
        self.agreement_steps()  # the steps so far were the old policy's
        self._replaced.add(self.policy_id)
        self.policy, self.policy_id = p["policy"], p["policy_id"]
        self.policy_kind = policy_kind(self.policy)
        self.blob, self.chunks = p["blob"], p["chunks"]
        self._served = {self.policy_id: self.chunks}
        self._pack_state = wire.StatePacker(self.swarm, self.policy_id).pack
        self.policy_switches.append({"step": self.steps, "policy_id": self.policy_id,
                                     "announced_at": p["announced_at"]})
        self._pending = None
        log.info("policy %s active from step %d", self.policy_id[:12], self.steps)

    def step_once(self) -> bool:
        """One control step; returns False once the episode is over."""
        self._swap_tick()
        s = self.source.state(self.steps)
        if not np.all(np.isfinite(s)):  # never published: the agents' features would refuse it
            self.refused_states += 1
            self.terminated = True
            self.stop_reason = (f"the {self.domain.name} state at step {self.steps} is not "
                                f"finite ({np.asarray(s).tolist()}): refused, the run stops")
            log.error("%s", self.stop_reason)
            return False
        prev = self._last_bits
        bits, t0 = self.gather(self.steps, s)
        if self.steps:
            self._changes += bits != prev
        self._apply(s, bits)
        self.steps += 1
        if self.steps > self.warmup:
            self.step_us.add((time.perf_counter_ns() - t0) / 1e3)
        self._seen_states.append(s)
        self._seen_bits.append(bits)
        if len(self._seen_states) >= AGREEMENT_BATCH:  # bounded memory on a long run
            self.agreement_steps()
        self.audit()
        return not (self.terminated or self.truncated)

    def agreement_steps(self) -> int:
        """Steps whose joint bits equal the centralised decision of the same policy on the same
        state, computed in one batch over the steps not counted yet."""
        if self._seen_states:
            S = np.asarray(self._seen_states)
            B = np.asarray(self._seen_bits)
            K = self._seen_from + np.arange(len(S))  # one state per step, in order
            self._seen_states, self._seen_bits = [], []
            self._seen_from += len(S)
            same = np.all(self.policy.select_batch(S) == B, axis=1)
            self.agree_steps += int(same.sum())
            if self.fault_step is not None:
                self.agree_after += int(same[K >= self.fault_step].sum())
        return self.agree_steps

    def run(
        self,
        steps: int,
        progress: Callable[[Plant], None] | None = None,
        every: int = 500,
        stop: threading.Event | None = None,
        restart: bool = False,
        on_step: Callable | None = None,
        procs: dict | None = None,
    ) -> dict:
        """Run up to ``steps`` steps (or until the episode ends; with ``restart`` a new episode
        starts instead and ``episodes`` counts them); return :meth:`summary`.
        ``on_step(plant, procs)`` is called after every step (fault tests kill, restart and
        inject there); returning ``False`` ends the run."""
        gc.collect()
        gc.freeze()  # everything built so far is long-lived: keep it out of the collections
        self.reset()
        self._clock0 = time.perf_counter_ns()
        self._cpu0 = time.process_time()
        while self.steps < steps and not (stop is not None and stop.is_set()):
            more = self.step_once()
            if more and self.realtime:  # the periods an overrun missed end the episode too
                more = self._keep_clock()
            if on_step is not None and on_step(self, procs) is False:
                break
            if progress is not None and (self.steps % every == 0 or not more):
                progress(self)
            if not more:
                if not restart:
                    break
                self.episodes += 1
                self.reset()
        return self.summary()

    def _keep_clock(self) -> bool:
        """``--realtime``: sleep to the next period; if the step overran whole periods, the
        plant moved on meanwhile with its actuators holding the last bits -- step the source
        that many times (``overrun_periods``), as the real system would have.  False if the
        episode ended during those periods."""
        due = self._clock0 + (self.steps + self.overrun_periods) * self._dt_ns
        now = time.perf_counter_ns()
        if now < due:
            time.sleep((due - now) / 1e9)
            return True
        behind = (now - due) // self._dt_ns
        for _ in range(int(behind)):
            self._apply(self.source.state(self.steps), self._last_bits)
            self.overrun_periods += 1
            if self.terminated or self.truncated:
                return False
        return True

    def _apply(self, s: np.ndarray, bits: np.ndarray) -> None:
        """Step the source from state ``s`` with ``bits``: the reward (in the current block of
        :data:`REWARD_BLOCK` control steps) and, with ``record``, the transition."""
        r, self.terminated, self.truncated = self.source.step(bits)
        self.total_reward += r
        block = self.steps // REWARD_BLOCK
        while len(self.reward_blocks) <= block:
            self.reward_blocks.append(0.0)
        self.reward_blocks[block] += r
        if self._rec is not None:
            self._record(s, r)

    def _record(self, s: np.ndarray, r: float) -> None:
        rec, env = self._rec, self.env
        rec["s"].append(np.array(s, dtype=float))
        rec["a"].append(env.last_vertex)  # the vertex the env was stepped with
        rec["r"].append(r)
        rec["s2"].append(np.array(env.physical_state, dtype=float))
        rec["done"].append(self.terminated)

    def samples(self) -> Samples:
        """The recorded transitions (``record=True``) as :class:`hswarm.samples.Samples` of the
        domain's action code, the format of ``envs.collect`` and ``hswarm train``."""
        if self._rec is None:
            raise PlantError("this plant does not record: make it with record=True (--record)")
        rec = self._rec
        sd = self.domain.state_dim
        return Samples(np.asarray(rec["s"], dtype=float).reshape(-1, sd),
                       # a wide code's vertices (d > 62) are Python integers
                       np.asarray(rec["a"], dtype=object if self.domain.code.wide
                                  else np.int64),
                       np.asarray(rec["r"], dtype=float),
                       np.asarray(rec["s2"], dtype=float).reshape(-1, sd),
                       np.asarray(rec["done"], dtype=bool), self.domain.code.n_actions)

    # ------------------------------------------------------------------ report
    def summary(self) -> dict:
        n = max(self.steps, 1)
        self.audit()
        invalid = self.drops.total
        return {
            "domain": self.domain.name,
            "swarm": self.swarm,
            "agents": len(self.agents),
            "groups": {a: list(g) for a, g in self.groups.items()},
            "steps": self.steps,
            "total_reward": round(self.total_reward, 6),
            "reward_per_1000_steps": [round(x, 3) for x in self.reward_blocks],
            "terminated": self.terminated,
            "truncated": self.truncated,
            "episodes": self.episodes,
            "latency_us": self.latency_us.percentiles(),
            "step_us": self.step_us.percentiles(),
            "warmup_steps": self.warmup,
            "messages": {
                "state": self.states_sent,
                "bits": self.bits_received,
                "per_step": round((self.states_sent + self.bits_received) / n, 3),
            },
            # measured from the agents' own exit reports (hswarm run fills it in); the plant
            # alone sees only foreign_state
            "agent_to_agent_messages": None,
            "agent_to_agent_unknown": None,
            "foreign_state": self.foreign_state,
            "chain_seen_by_plant": self.chain_seen,  # sequential mode's chain messages
            "missing_bits": int(sum(self.missing.values())),
            "missing_by_agent": dict(sorted(self.missing.items())),
            "late_bits": self.late_bits,
            "invalid_messages": invalid,
            "dropped": self.drops.as_dict(),
            "unexpected_keys": dict(self.unexpected_keys),
            "deadline_steps": self.deadline_steps,
            "plant_cpu_us_per_step": round((time.process_time() - self._cpu0) / n * 1e6, 1),
            "main_thread_us": round((time.thread_time() - self._th0) / n * 1e6, 1),
            "deadline_ms": self.deadline_ns / 1e6,
            "agreement": round(self.agreement_steps() / n, 6),
            "agreement_after_faults": (
                None if self.fault_step is None
                else round(self.agree_after / max(self.steps - self.fault_step, 1), 6)),
            "replicas": self.replicas,
            "gather": self.gather_mode,
            "not_waited_for": self.not_waited_for,
            "flipped_bits": self.flipped_bits,
            "clipped_margins": self.clipped_margins,
            "margin_bounds": None if self.replicas == 1 else {
                "source": self._vote_bounds().source,
                "median_bound": self._vote_bounds().same_function},
            "held_bits": self.held_bits,
            "fallback": self.fallback,
            "degraded": self.fallback == "central" and self.held_bits > 0,
            "realtime": self.realtime,
            "overrun_periods": self.overrun_periods,
            "refused_states": self.refused_states,
            "stop_reason": self.stop_reason,
            "decided_by_replica": self.decided_by_replica,
            "tied_bits": self.tied_bits,
            # the dimensions whose applied bit changed at least once: the agents that decided
            "active_dimensions": np.flatnonzero(self._changes).tolist(),
            "bit_changes": self._changes.tolist(),
            "steps_with_held_dimensions": self.steps_uncovered,
            "deaths": dict(self.deaths),
            # a rejoin counts once the agent's bits were accepted again; not_back: agents that
            # died and were, at the end, gone or back without an accepted answer
            "rejoins": dict(self.rejoined),
            "not_back": sorted(a for a in self.deaths
                               if not self.alive[a] or a in self._rejoining),
            "events": self.events,
            "policy_id": self.policy_id,
            "policy_kind": self.policy_kind,
            "policy_requests": self.policy_requests,
            "policy_switches": self.policy_switches,
            "swap_pending": (None if self._pending is None else
                             {"policy_id": self._pending["policy_id"],
                              "step": self._pending["step"]}),
            "old_policy_bits": self.old_policy_bits,
            "recorded": None if self._rec is None else len(self._rec["a"]),
            "mixed_steps": self.mixed_steps,
            # outputs that could not be written after the run (--record, --json): exit status 4
            "output_errors": [],
            # redundant planes (--plane): receipts per plane, second copies discarded, and
            # each plane losing / regaining its tokens (None: one session)
            "bus": bus_report(self.z),
        }

    def close(self) -> None:
        """Undeclare everything and stop the helper threads (the session stays open)."""
        if self._closed:
            return
        self._closed = True
        self._arm_q.put(None)
        for ent in (self._queryable, self._hot, self._audit, self._live, self._live_watch,
                    self._pub, self._swap_pub, self._admin):
            try:
                ent.undeclare()
            except Exception:  # already gone with the session
                pass
        self._timer.join(timeout=2)

    def join_threads(self, timeout: float = 2.0) -> None:
        """Wait for the threads blocked in a channel's ``recv`` (policy server, death watcher,
        admin server): they return once the session is closed -- an ``undeclare`` from another
        thread fails with "Already borrowed" while they wait in ``recv``, so joining them before
        the session closes waited out every timeout (6 s per run)."""
        for t in (self._server, self._watcher, self._admin_thread):
            t.join(timeout=timeout)


#: Exit status of ``hswarm run``/``hswarm plant`` when the controlled system did not stay up
#: (the episode terminated: the bicycle or pendulum fell, the double integrator left its box).
EXIT_FELL = 3
#: Exit status when the run finished but an output (``--json``, ``--record``) could not be
#: written: the summary was printed, stderr names the file and the cause.  It wins over
#: :data:`EXIT_FELL` (stderr says that too): a script must not read a file that is not there.
EXIT_OUTPUT = 4


def exit_status(summary: dict) -> int:
    """0 if the system stayed up for the whole run and every output was written,
    :data:`EXIT_OUTPUT` if an output could not be written (``output_errors``), else
    :data:`EXIT_FELL` if it terminated."""
    if summary.get("output_errors"):
        return EXIT_OUTPUT
    return EXIT_FELL if summary.get("terminated") else 0


def swap_lead_steps(dt: float) -> int:
    """A live swap's announcement lead (:attr:`Plant.swap_lead`) for a control period ``dt``
    (s): one second of control periods, at least 50 steps."""
    return max(50, int(round(1.0 / float(dt))))


def verdict(summary: dict) -> str | None:
    """The line a command prints to stderr when the run failed its purpose, else ``None``."""
    if summary.get("terminated"):
        why = f" ({summary['stop_reason']})" if summary.get("stop_reason") else ""
        return (f"the {summary['domain']} did not stay up: the episode terminated at step "
                f"{summary['steps']}{why} (exit status {exit_status(summary)})")
    return None


def close_plant(plant: Plant | None, z: zenoh.Session) -> bool:
    """Close ``plant`` (if it was made) and then its session, bounded by
    :func:`session.close_within`; ``False`` if Zenoh was wedged."""
    closers = [plant.close] if plant is not None else []
    after = [plant.join_threads] if plant is not None else []
    return session.close_within([*closers, z.close, *after], what="the plant's Zenoh session")


# ====================================================================== CLI
def configure(parser: argparse.ArgumentParser) -> None:
    """``hswarm plant``'s options: the fields of :class:`agents.options.PlantOptions`."""
    add_arguments(parser, PlantOptions)


def progress_line(p: Plant) -> str:
    lat = list(p.latency_us.recent)
    p50 = float(np.median(lat)) if lat else math.nan
    live = sum(p.alive.values())
    return (
        f"step {p.steps:6d}  reward {p.total_reward:10.2f}  latency p50 {p50:7.0f} us  "
        f"agents {live}/{len(p.agents)}  missing {sum(p.missing.values())}  "
        f"invalid {p.drops.total}"
    )


def summary_table(s: dict) -> str:
    """The summary as an aligned two-column table."""
    lat = s["latency_us"]
    rows = [
        ("domain", s["domain"]),
        ("agents", s["agents"]),
        ("steps", s["steps"]),
        ("total reward", f"{s['total_reward']:.2f}"),
        (
            "outcome",
            f"terminated (failure) at step {s['steps']}"
            if s["terminated"]
            else f"no termination in {s['steps']} steps (the bicycle stayed up)"
            if s["domain"] == "bicycle"
            else f"no termination in {s['steps']} steps",
        ),
        (
            "latency (us)",
            f"p50 {lat['p50']:.0f}  p90 {lat['p90']:.0f}  p99 {lat['p99']:.0f}  "
            f"max {lat['max']:.0f}",
        ),
        (
            "messages",
            f"state {s['messages']['state']}  bits {s['messages']['bits']}  "
            f"per step {s['messages']['per_step']:.2f}",
        ),
        (
            "agent-to-agent msgs",
            "n/a (needs the agents' reports: hswarm run)"
            if s["agent_to_agent_messages"] is None
            else f"{s['agent_to_agent_messages']}" + (
                f" (a lower bound: unknown for {', '.join(s['agent_to_agent_unknown'])}, "
                "without a full exit report)" if s.get("agent_to_agent_unknown") else ""),
        ),
        ("missing bits", s["missing_bits"]),
        ("no copy / by replica", f"{s['held_bits']} bits without a copy, decided by "
         f"--fallback {s['fallback']}; {s['decided_by_replica']} decided by a replica (copies "
         f"per dimension: {s['replicas']})"),
        *([("DEGRADED", f"the plant decided {s['held_bits']} bits itself (--fallback central): "
            "for those the swarm was a central controller")] if s["degraded"] else []),
        *([("overrun periods", f"{s['overrun_periods']} control periods passed with the "
            "actuators held (a step overran its period under --realtime)")]
          if s["overrun_periods"] else []),
        *([("bounded vote", f"{s['clipped_margins']} margins clipped; scale: "
            f"{s['margin_bounds']['source']}"
            + ("; copies also bounded by their median |margin|"
               if s["margin_bounds"]["median_bound"] else ""))]
          if s.get("margin_bounds") else []),
        ("late bits", s["late_bits"]),
        ("invalid messages", f"{s['invalid_messages']}  {s['dropped'] or ''}"),
        ("active dimensions", f"{len(s['active_dimensions'])} of {len(s['bit_changes'])} "
         f"changed their bit: {s['active_dimensions'][:16]}"
         + (" ..." if len(s["active_dimensions"]) > 16 else "")),
        ("agreement", f"{s['agreement']:.4f}" + (
            "" if s.get("agreement_after_faults") is None
            else f"  (after the first fault {s['agreement_after_faults']:.4f})")),
        ("deaths / rejoins", f"{s['deaths'] or 0} / {s['rejoins'] or 0}" + (
            f"  NOT BACK: {', '.join(s['not_back'])} (no accepted bits since the death)"
            if s.get("not_back") else "")),
        *([("policy swaps", "; ".join(
            f"{w['policy_id'][:12]} from step {w['step']}"
            + (f" ({w['agents_switched']} agents switched, slowest fetch "
               f"{w['slowest_fetch_s']} s)" if "agents_switched" in w else "")
            for w in s["policy_switches"]) + f"; mixed steps {s['mixed_steps']}")]
          if s.get("policy_switches") else []),
        ("policy", s["policy_id"][:16]),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


class _Stop(Exception):
    pass


def _on_signal(signum, frame):  # noqa: ARG001
    raise _Stop()


def main(args: argparse.Namespace | PlantOptions) -> int:
    """``hswarm plant``: options validated and outputs checked before the bus opens."""
    try:
        opts = args if isinstance(args, PlantOptions) else PlantOptions.from_args(args)
        if opts.json is not None:
            check_writable(opts.json, "--json")
    except ValueError as exc:
        print(f"hswarm plant: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.INFO if opts.verbose else logging.WARNING,
        format="%(asctime)s plant %(levelname)s %(message)s",
    )
    z = plant = None
    try:
        policy = load_policy(opts.policy)
        confs = session.configs_from_args(opts, "plant")
        signal.signal(signal.SIGTERM, _on_signal)
        z = session.open_bus(confs)
        plant = Plant.from_options(z, opts, policy)
        steps = opts.steps_of(plant.domain.test_max_steps)
        where = " | ".join(", ".join([*session.endpoints(c, "listen"),
                                      *session.endpoints(c, "connect")]) for c in confs)
        print(
            f"plant {opts.swarm}: {opts.domain}, {len(plant.agents)} agents "
            f"{[list(g) for g in plant.groups.values()]}, {plant.policy_kind} "
            f"{plant.policy_id[:12]}, zenoh {where}; waiting for agents...",
            flush=True,
        )
        plant.wait_for_agents(opts.wait_timeout)
        prog = None if opts.quiet else (lambda p: print(progress_line(p), flush=True))
        summary = plant.run(steps, prog, restart=opts.restart)
        summary["options"] = opts.as_dict()
    except (_Stop, KeyboardInterrupt):
        summary = plant.summary() if plant else None
    except (PolicyError, session.ConfigError, PlantError, ValueError) as exc:
        print(f"hswarm plant: {exc}", file=sys.stderr)
        return 2
    finally:
        if z is not None:
            close_plant(plant, z)
    if summary is None:
        return 130
    return report_summary(summary, opts.json, "hswarm plant")


def report_summary(summary: dict, json_path: str | None, label: str) -> int:
    """Print the summary table (and write ``json_path``), say on stderr if an output could not
    be written (``output_errors``: after the table) or the system did not stay up, and return
    the exit status (:func:`exit_status`)."""
    print(summary_table(summary), flush=True)
    if json_path:
        try:
            Path(json_path).write_text(json.dumps(summary, indent=2) + "\n")
            print(f"wrote {json_path}", flush=True)
        except OSError as exc:  # after the run (e.g. the directory was removed meanwhile)
            summary["output_errors"] = [*summary.get("output_errors", []), (
                f"--json {json_path}: could not write the summary "
                f"({exc.strerror or exc}); it is printed above")]
    for err in summary.get("output_errors", []):
        print(f"{label}: {err} (exit status {EXIT_OUTPUT})", file=sys.stderr)
    if (why := verdict(summary)) is not None:
        print(f"{label}: {why}", file=sys.stderr)
    return exit_status(summary)
