"""One decision process of the swarm (``hswarm agent``): the global state in, bits out (§4.3).

Every process -- an H agent, a link of the sequential chain, the central decider, the echo floor
-- is this one loop around a decider of :mod:`agents.deciders`::

    signals + session -> policy (file or fetched over the bus) -> liveliness token
    -> recv state (the newest queued) -> decide -> publish Bits -> ... -> report on exit

An H agent holds only its dimensions' weights (``HPolicy.slice(dims)``) and subscribes to the
state key alone: agents never hear each other.  Without ``--policy FILE`` the policy is fetched
from the plant's queryable ``hswarm/<swarm>/policy`` (chunked replies, joined, verified by
:func:`hswarm.artifact.policy_from_bytes` against their announced id and ``--policy-id``).  The
liveliness token ``hswarm/<swarm>/alive/<agent>`` is declared once the process is ready to answer.
SIGTERM or Ctrl-C end it cleanly: the session is closed (bounded) and a report of what it
received and published, by key, is printed as one JSON line (``HSWARM-AGENT-REPORT {...}``) and
written to ``--report FILE`` if given.

``--decider chain`` (``--prev``/``--next``) waits for the prefix decided before it on
``hswarm/<swarm>/chain/<agent>`` and forwards the grown prefix to the next link before sending its
own bits to the plant; ``--decider central`` (``--names``/``--groups``) publishes every agent's
bits and declares every agent's token; ``--decider echo`` answers each state with fixed bits and
no validation (the transport floor of ``hswarm bench swarm``).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import signal
import sys
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from agents import bus, deciders, session, wire
from agents.options import AgentOptions, add_arguments
from hswarm.artifact import MAX_ARTIFACT_BYTES, PolicyError, load_policy, policy_from_bytes

log = logging.getLogger("hswarm.agent")
REPORT_PREFIX = "HSWARM-AGENT-REPORT "
BUSY_SAMPLES = 100_000  # per-state busy times kept for the report's percentiles


class PolicyFetchError(RuntimeError):
    """The policy could not be fetched from the bus (the message says why and what to do)."""


# ====================================================================== policy over the bus
def fetch_policy(
    z: zenoh.Session,
    swarm: str,
    expected_id: str | None = None,
    timeout: float = 30.0,
    received: Counter | None = None,
    follow: bool = False,
):
    """Fetch the policy artifact from ``hswarm/<swarm>/policy``; retry until ``timeout``.

    Returns ``(policy, policy_id)`` (an ``HPolicy``, ``EnsemblePolicy`` or ``TreePolicy``, by
    the artifact's kind).  ``follow``: when the plant answers a query for ``expected_id`` with
    another policy's chunks -- it does so once that id was replaced by a live swap -- fetch and
    run that one (the policy the running agents switched to); a reply of ``expected_id`` itself
    is still preferred.  Without ``follow`` only ``expected_id`` is accepted.  Nothing is
    trusted: a reply declaring more than
    :data:`~hswarm.artifact.MAX_ARTIFACT_BYTES` is refused unread, and a reply that does not
    verify (damaged, another id) is not fatal -- its replier is no longer heard and the fetch
    asks again, so a rogue queryable cannot keep an agent from the real plant's policy.  Raises
    :class:`PolicyFetchError` with the last reason when ``timeout`` passes."""
    key = wire.policy_key(swarm)
    deadline = time.monotonic() + timeout
    last = "no reply (is the plant up and serving the policy?)"
    bad: set[str] = set()  # repliers whose chunks made an artifact that failed verification
    while time.monotonic() < deadline:
        parts: list[wire.PolicyChunk] = []
        sources: set[str] = set()
        count, pid = 1, expected_id
        successor = None  # chunk 0 of the policy that replaced expected_id (with follow)
        while len(parts) < count:
            i = len(parts)
            sel = f"{key}?chunk={i}" + (f";policy_id={pid}" if pid else "")
            got = None
            # every reply, not one consolidated: a rogue's must not hide the plant's
            for reply in z.get(sel, timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE):
                who = str(reply.replier_id)
                if who in bad:
                    continue
                if reply.ok is None:
                    last = f"error reply: {bytes(reply.err.payload.to_bytes())[:200]!r}"
                    continue
                if received is not None:
                    received[str(reply.ok.key_expr)] += 1
                try:
                    c = wire.decode_chunk(bytes(reply.ok.payload.to_bytes()))
                except wire.WireError as exc:
                    last = f"invalid policy chunk ({exc.cause}: {exc})"
                    continue
                if c.swarm != swarm or c.index != i:
                    last = f"chunk for another swarm/policy/index ({c.swarm}, {c.policy_id[:12]})"
                    continue
                if i and (c.count != count or c.size != parts[0].size):
                    last = "chunks of one policy announce different counts or sizes"
                    continue
                if c.size > MAX_ARTIFACT_BYTES or c.count * wire.MAX_MESSAGE_BYTES < c.size:
                    last = (f"a reply declares a {c.size}-byte policy (at most "
                            f"{MAX_ARTIFACT_BYTES} in {c.count} chunks): refused unread")
                    continue
                if pid and c.policy_id != pid:
                    if follow and i == 0:  # the plant's answer once pid was swapped out
                        successor = successor or (c, who)  # unless pid itself is offered too
                        last = f"policy {pid[:12]} was replaced by {c.policy_id[:12]}"
                    else:
                        last = f"chunk of another policy ({c.policy_id[:12]}, not {pid[:12]})"
                    continue
                got = c
                sources.add(who)
                break
            if got is None and successor is not None:  # expected_id was swapped out
                got, who = successor
                sources.add(who)
                log.warning("the plant replaced policy %s by %s (a live swap): running %s",
                            pid[:12], got.policy_id[:12], got.policy_id[:12])
            if got is None:
                break
            if i == 0:
                count, pid = got.count, got.policy_id
            parts.append(got)
        else:
            blob = b"".join(p.data for p in parts)
            if len(blob) != parts[0].size:
                last = f"joined {len(blob)} bytes, the plant announced {parts[0].size}"
            else:
                try:
                    pol = policy_from_bytes(blob, source=f"policy from {key}", expected_id=pid)
                except PolicyError as exc:  # a bad reply (a rogue's?): keep asking the plant
                    last = f"{exc} (announced as {pid[:16]}…)"
                    bad |= sources  # and no longer listen to who sent it
                    log.warning("bad policy reply, asking again: %s", last)
                    time.sleep(0.2)
                    continue
                if expected_id and pol.policy_id != expected_id and pol.policy_id != pid:
                    last = (f"the plant serves policy {pol.policy_id[:16]}…, --policy-id asks "
                            f"for {expected_id[:16]}…: start the plant with the intended policy")
                    bad |= sources
                    time.sleep(0.2)
                    continue
                return pol, pid
        time.sleep(0.2)
    raise PolicyFetchError(
        f"could not fetch the policy from {key} within {timeout:g} s: {last}; start the plant "
        "first (or pass --policy FILE), and check --swarm and the Zenoh endpoints"
    )


# ====================================================================== signals
class _Stop(Exception):
    pass


def watch_parent(ppid: int, period: float = 0.5) -> None:
    """A daemon thread that sends this process SIGTERM once its parent is gone."""

    def watch() -> None:
        while os.getppid() == ppid:
            time.sleep(period)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class _Signals:
    """SIGTERM/SIGINT: stop at once while blocked in ``recv`` (or starting up), but let a state
    that is being answered finish first, so the counts in the report are exact."""

    def __init__(self) -> None:
        self.stop = False
        self.raise_now = True

    def handler(self, signum, frame) -> None:  # noqa: ARG002
        self.stop = True
        if self.raise_now:
            raise _Stop()

    def recv(self, sub):
        """``sub.recv()`` that a signal may interrupt; :class:`_Stop` once a stop is pending."""
        self.raise_now = True
        try:
            if self.stop:
                raise _Stop()
            return sub.recv()
        finally:
            self.raise_now = False


SIGNALS = _Signals()


# ====================================================================== receiving
def drain(sub, first) -> list:
    """``first`` and every sample already queued on ``sub`` (without blocking)."""
    batch = [first]
    while (nxt := sub.try_recv()) is not None:
        batch.append(nxt)
    return batch


#: Steps an agent remembers having received (one byte each, grown on demand); a valid state
#: of a later step is counted in ``state_steps.beyond``.
STEP_MEMORY = 1 << 24
#: Ranges of received steps an exit report lists (the plant's states make one range per gap).
MAX_STEP_RANGES = 256


class StateInbox:
    """The state subscriber of one process: :meth:`newest` turns a received sample (and whatever
    else is queued) into the newest valid ``(step, state)``.  Valid states of the plant are read
    by :class:`wire.StateReader` (constant fields compared as bytes); anything else goes through
    the full :func:`wire.decode_state` and is dropped by cause.

    Every valid state's step is marked, so the exit report can say which steps arrived
    (:meth:`step_report`): the plant publishes each step once, so a second state of a step, or
    one of a step the plant never reached, came from someone else -- counted by step, never
    netted against the states this process missed."""

    def __init__(self, sub, swarm: str, policy_id: str, received: Counter,
                 drops: wire.DropCounter, key: str):
        self.sub, self.swarm, self.policy_id = sub, swarm, policy_id
        self.received, self.drops, self.key = received, drops, key
        self._read = wire.StateReader(swarm, policy_id).read
        self._seen = bytearray(4096)
        self.repeated = 0  # valid states of a step already received
        self.beyond = 0  # valid states of a step >= STEP_MEMORY
        self.foreign = 0  # states dropped as not the plant's (malformed, other swarm/policy)
        self._new: int | None = None  # the step the last mark set (for refuse())
        #: ``switch(policy_id, step) -> bool | None``: a state under another policy id -- True:
        #: the process switched to it at ``step`` (live swap), False: announced but not ready,
        #: None: unknown
        self.switch: Callable[[str, int], bool | None] | None = None

    def _mark(self, got: tuple[int, np.ndarray] | None) -> tuple[int, np.ndarray] | None:
        if got is not None:
            k = got[0]
            seen = self._seen
            if k >= len(seen):
                if k >= STEP_MEMORY:
                    self.beyond += 1
                    self._new = -1
                    return got
                seen.extend(bytes(max(k + 1, 2 * len(seen)) - len(seen)))
            if seen[k]:
                self.repeated += 1
                self._new = None
            else:
                seen[k] = 1
                self._new = k
        return got

    def refuse(self, step: int) -> None:
        """The state of ``step`` just returned was refused by the decider (wrong length, out of
        range): not the plant's -- count it as foreign, not as the step received."""
        self.foreign += 1
        if self._new == step:
            self._seen[step] = 0
        elif self._new == -1:
            self.beyond -= 1
        elif self._new is None and self.repeated:
            self.repeated -= 1  # it was counted as a second state of its step
        self._new = None

    def step_report(self) -> dict:
        """``{"ranges": [[first, last], ...], "distinct", "repeated", "beyond"}``: the steps
        received (at most :data:`MAX_STEP_RANGES` ranges; ``ranges_truncated`` counts the rest,
        whose steps are then in ``distinct`` only)."""
        marks = np.frombuffer(bytes(self._seen), dtype=np.uint8)
        idx = np.flatnonzero(marks)
        out: dict = {"distinct": int(idx.size), "repeated": self.repeated,
                     "beyond": self.beyond, "foreign": self.foreign}
        if idx.size:
            cut = np.flatnonzero(np.diff(idx) > 1)
            starts = np.concatenate([[idx[0]], idx[cut + 1]])
            ends = np.concatenate([idx[cut], [idx[-1]]])
            ranges = np.stack([starts, ends], axis=1).tolist()
        else:
            ranges = []
        out["ranges"] = ranges[:MAX_STEP_RANGES]
        if len(ranges) > MAX_STEP_RANGES:
            out["ranges_truncated"] = len(ranges) - MAX_STEP_RANGES
        return out

    def _slow(self, data: bytes) -> tuple[int, np.ndarray] | None:
        key = self.key
        try:
            st = wire.decode_state(data)
        except wire.WireError as exc:
            self.drops.drop(exc, key=key)
            self.foreign += 1
            return None
        ok = None if self.switch is None or st.swarm != self.swarm else (
            self.switch(st.policy_id, st.step) if st.policy_id != self.policy_id else None)
        if ok:  # a live swap: from this state on, the new policy's
            self.policy_id = st.policy_id
            self._read = wire.StateReader(self.swarm, st.policy_id).read
            return st.step, st.state
        if st.swarm != self.swarm:
            self.drops.drop("wrong_swarm", f"state of swarm {st.swarm!r}", key)
        elif ok is False:  # announced, still being fetched: this step is missed, not mixed
            self.drops.drop("policy_not_ready",
                            f"state under the announced policy {st.policy_id[:12]} before it "
                            "was fetched and verified", key)
            return None
        elif st.policy_id != self.policy_id:
            self.drops.drop(
                "wrong_policy",
                f"state under policy {st.policy_id[:12]}, this process holds "
                f"{self.policy_id[:12]}: restart it to fetch the plant's policy",
                key,
            )
        else:
            return st.step, st.state
        self.foreign += 1
        return None

    def newest(self, first) -> tuple[int, np.ndarray] | None:
        """The newest valid state of ``first`` and the samples queued behind it (a process
        that fell behind answers only the newest; the others count as ``stale_state``)."""
        nxt = self.sub.try_recv()
        if nxt is None:  # the common case: one state
            self.received[self.key] += 1
            data = first.payload.to_bytes()
            return self._mark(self._read(data) or self._slow(data))
        batch = drain(self.sub, nxt)
        batch.insert(0, first)
        self.received[self.key] += len(batch)
        got = None
        for sample in batch:
            data = sample.payload.to_bytes()
            cand = self._mark(self._read(data) or self._slow(data))
            if cand is not None:
                if got is not None:
                    self.drops.drop("stale_state", "a newer state was already queued", self.key)
                got = cand
        return got


class _Busy:
    """Per-state busy time (arrival of a state to the put of its bits) for the report."""

    def __init__(self) -> None:
        self.ns: list[int] = []
        self.n = 0
        self.cpu0 = time.thread_time()  # the main thread's CPU from ready on

    def add(self, t_in: int) -> None:
        self.n += 1
        if len(self.ns) < BUSY_SAMPLES:
            self.ns.append(time.perf_counter_ns() - t_in)

    def report(self, report: dict) -> None:
        report["states_answered"] = self.n
        if self.n:  # the loop's own CPU (decode, decide, encode, Zenoh calls) per state
            report["loop_cpu_us_per_state"] = round(
                (time.thread_time() - self.cpu0) / self.n * 1e6, 1)
        if self.ns:
            b = np.asarray(self.ns) / 1e3
            report["busy_us"] = {"p50": round(float(np.percentile(b, 50)), 1),
                                 "p99": round(float(np.percentile(b, 99)), 1)}


def _ready(report: dict) -> None:
    gc.collect()
    gc.freeze()  # startup objects out of the collector's way: fewer pauses in the loop
    report["cpu_seconds_at_ready"] = round(time.process_time(), 3)


def _undeclare(*entities) -> None:
    for ent in entities:
        if ent is not None:
            ent.undeclare()


def _random_answer(rng: np.random.Generator, n: int, margins) -> tuple[int, list[float]]:
    """Uniformly random bits for ``n`` dimensions; each margin keeps its size and takes the
    sign of its bit (``bits == margins > 0`` stays true on the wire)."""
    bits = int(rng.integers(0, 1 << n))
    return bits, [(abs(m) or 1e-12) * (1 if (bits >> k) & 1 else -1)
                  for k, m in enumerate(margins)]


# ====================================================================== live swaps
class Swapper:
    """An agent's side of a live policy swap: hears the plant's :class:`wire.Swap`
    announcements, fetches and verifies the announced policy on a thread, builds its decider
    with ``remake(policy)``, and says whether a state under the new id can be decided
    (:meth:`ready`).  Each swap is listed in the report (``swaps``: id, fetch seconds, the
    step it took effect, or the error)."""

    def __init__(self, z, swarm: str, remake, received: Counter, report: dict,
                 timeout: float = 30.0):
        self.z, self.swarm, self.remake, self.received = z, swarm, remake, received
        self.key = wire.swap_key(swarm)
        self.sub = z.declare_subscriber(self.key, zenoh.handlers.FifoChannel(64))
        self.timeout = timeout
        self.pending: dict[str, dict] = {}  # policy id -> {"decide", "fetch_s", "error"}
        self.log: list[dict] = report.setdefault("swaps", [])

    def poll(self) -> None:
        while (sample := self.sub.try_recv()) is not None:
            self.received[self.key] += 1
            try:
                sw = wire.decode_swap(sample.payload.to_bytes())
            except wire.WireError as exc:
                log.warning("invalid swap announcement: %s", exc)
                continue
            if sw.swarm == self.swarm and sw.policy_id not in self.pending:
                entry = {"policy_id": sw.policy_id, "step": sw.step}
                self.pending[sw.policy_id] = entry
                threading.Thread(target=self._fetch, args=(entry,), daemon=True,
                                 name="swap-fetch").start()

    def _fetch(self, entry: dict) -> None:
        t0 = time.perf_counter()
        try:
            pol, _ = fetch_policy(self.z, self.swarm, entry["policy_id"], self.timeout,
                                  self.received)
            decide = self.remake(pol)
        except (PolicyFetchError, PolicyError, ValueError) as exc:
            entry["error"] = str(exc)
            self.log.append({"policy_id": entry["policy_id"], "error": str(exc)})
            log.error("swap to %s failed: %s", entry["policy_id"][:12], exc)
            return
        entry["fetch_s"] = round(time.perf_counter() - t0, 4)
        entry["decide"] = decide  # last: ready() reads it without a lock

    def ready(self, policy_id: str):
        """The new decide of an announced ``policy_id`` if fetched, False if announced and not
        yet ready, None if never announced."""
        self.poll()
        entry = self.pending.get(policy_id)
        if entry is None:
            return None
        return entry.get("decide", False)


# ====================================================================== the one decision loop
class Answerer:
    """A decider kind plugged into :func:`answer_loop`: it declares its own subscriptions,
    publishers and liveliness tokens, says how the next input arrives (:meth:`next`), decides
    (:meth:`decide`) and publishes (:meth:`publish`).  ``kind``'s per-answer options (explore,
    drop, delay: :data:`agents.deciders.SUPPORTS`) are applied by the loop, between the two,
    for the kinds that honour them (the options refuse them for the others)."""

    kind = "h"
    report: dict

    def next(self) -> tuple[int, int, object] | None:
        """Block for the next input: ``(t_in ns, step, what decide needs)``, None to skip."""
        raise NotImplementedError

    def decide(self, step: int, inp) -> list[tuple[int, list[float]]] | object | None:
        """The answer to ``inp`` (None: refused, counted by the answerer)."""
        raise NotImplementedError

    def publish(self, step: int, out) -> None:
        raise NotImplementedError

    def after(self) -> None:
        """Work after the answer is out (e.g. start a live swap's fetch)."""

    def close(self) -> None:
        """Write the report's loop fields and undeclare everything."""


class Faults:
    """The per-answer faults and exploration of ``hswarm agent`` (``--explore``, ``--drop``,
    ``--delay-ms``), drawn reproducibly per (seed, process) when seeded."""

    def __init__(self, opts: AgentOptions, speakers: list[tuple[str, tuple[int, ...]]],
                 report: dict):
        self.explore, self.drop, self.delay_ms = opts.explore, opts.drop, opts.delay_ms
        self.speakers, self.report = speakers, report
        self.rng = np.random.default_rng(None if opts.seed is None else [
            opts.seed, zlib.crc32(",".join(a for a, _ in speakers).encode())])

    def __bool__(self) -> bool:
        return bool(self.explore or self.drop or self.delay_ms)

    def __call__(self, results: list[tuple[int, list[float]]]):
        """The answer as the faults leave it, None if dropped."""
        if self.explore and self.rng.random() < self.explore:
            results = [_random_answer(self.rng, len(dims), m)
                       for (_, dims), (_, m) in zip(self.speakers, results, strict=True)]
            self.report["explored"] = self.report.get("explored", 0) + 1
        if self.delay_ms:
            time.sleep(self.delay_ms / 1e3)
        if self.drop and self.rng.random() < self.drop:
            self.report["dropped_by_fault"] = self.report.get("dropped_by_fault", 0) + 1
            return None
        return results


def answer_loop(ans: Answerer, faults: Faults | None = None) -> int:
    """The one decision loop of every agent process: input -> decide -> (faults) -> publish,
    until a stop signal; the answerer's report fields are written on every exit."""
    faults = faults if faults and "explore" in deciders.SUPPORTS[ans.kind] else None
    busy = _Busy()
    _ready(ans.report)
    try:
        while True:
            got = ans.next()
            if got is None:
                continue
            t_in, step, inp = got
            out = ans.decide(step, inp)
            if out is None:
                continue
            if faults is not None:  # injected faults, exploration: off the normal path
                out = faults(out)
                if out is None:
                    continue
            ans.publish(step, out)
            busy.add(t_in)
            ans.after()
    finally:
        busy.report(ans.report)
        ans.close()
    return 0


class StateAnswerer(Answerer):
    """State in -> ``decide(s)`` -> one ``Bits`` per speaker out (an H agent speaks for itself,
    the central decider for every agent).  ``decide`` returns ``[(bits, margins), ...]``, one
    per speaker, in order.  ``remake(policy) -> decide``: live swaps are followed (the plant's
    announcement, :class:`Swapper`); the switch happens at the first state under the new id.
    Exploration (``--explore``) is done here, where the decision is made, so a recording plant
    records the action applied (counted as ``explored``)."""

    def __init__(self, z, swarm: str, policy_id: str,
                 speakers: list[tuple[str, tuple[int, ...]]], decide, received: Counter,
                 published: Counter, drops: wire.DropCounter, report: dict,
                 remake: Callable | None = None, kind: str = "h"):
        self.kind, self.report, self.published, self.drops = kind, report, published, drops
        self.decide_s, self.speakers = decide, speakers
        self.skey = wire.state_key(swarm)
        self.sub = z.declare_subscriber(self.skey, zenoh.handlers.FifoChannel(1024))
        self.outs = []
        for agent, dims in speakers:
            bkey = wire.bits_key(swarm, agent)
            self.outs.append((z.declare_publisher(bkey, express=True),
                              wire.BitsPacker(swarm, agent, dims, policy_id).pack, bkey))
        self.tokens = [z.liveliness().declare_token(wire.alive_key(swarm, a))
                       for a, _ in speakers]
        self.inbox = StateInbox(self.sub, swarm, policy_id, received, drops, self.skey)
        self.swapper = None if remake is None else Swapper(z, swarm, remake, received, report)
        if self.swapper is not None:
            self.inbox.switch = self._switch
        self.swarm = swarm

    def _switch(self, new_id: str, step: int) -> bool | None:
        new = self.swapper.ready(new_id)  # type: ignore[union-attr]
        if not new:
            return new
        self.decide_s = new
        self.outs = [(pub, wire.BitsPacker(self.swarm, agent, dims, new_id).pack, bkey)
                     for (pub, _, bkey), (agent, dims) in zip(self.outs, self.speakers,
                                                               strict=True)]
        entry = self.swapper.pending[new_id]  # type: ignore[union-attr]
        self.swapper.log.append({"policy_id": new_id, "fetch_s": entry["fetch_s"],  # type: ignore[union-attr]
                                 "announced_for": entry["step"], "at_step": step})
        self.report["policy_id"] = new_id
        return True

    def next(self):
        first = SIGNALS.recv(self.sub)
        t_in = time.perf_counter_ns()
        got = self.inbox.newest(first)
        return None if got is None else (t_in, got[0], got[1])

    def decide(self, step: int, s):
        try:
            return self.decide_s(s)
        except (ValueError, IndexError, TypeError) as exc:  # e.g. a state of another length
            self.drops.drop("bad_state", f"cannot decide on a state of {len(s)} values: {exc}",
                            self.skey)
            self.inbox.refuse(step)
            return None

    def publish(self, step: int, out) -> None:
        t_ns = time.time_ns()
        for (pub, pack, bkey), (bits, margins) in zip(self.outs, out, strict=True):
            pub.put(pack(step, bits, margins, t_ns))
            self.published[bkey] += 1

    def after(self) -> None:
        if self.swapper is not None:  # after the answer: announcements start their fetch now
            self.swapper.poll()

    def close(self) -> None:
        self.report["state_steps"] = self.inbox.step_report()
        _undeclare(*self.tokens, self.sub, *(p for p, _, _ in self.outs),
                   None if self.swapper is None else self.swapper.sub)


class EchoAnswerer(Answerer):
    """The transport floor: answer each state at once with fixed bits, no validation."""

    kind = "echo"

    def __init__(self, z, swarm: str, agent: str, dims: tuple[int, ...], received: Counter,
                 published: Counter, report: dict):
        self.swarm, self.agent, self.dims, self.report = swarm, agent, dims, report
        self.received, self.published = received, published
        self.skey, self.bkey = wire.state_key(swarm), wire.bits_key(swarm, agent)
        self.sub = z.declare_subscriber(self.skey, zenoh.handlers.FifoChannel(1024))
        self.pub = z.declare_publisher(self.bkey, express=True)
        self.token = z.liveliness().declare_token(wire.alive_key(swarm, agent))
        self.bits, self.zeros = deciders.EchoDecider(dims).decide()
        self.pack = None
        self.n = self.m = 0

    def next(self):
        sample = SIGNALS.recv(self.sub)
        self.m += 1
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes())
            step, pid = int(msg["step"]), str(msg["policy_id"])
        except (ValueError, TypeError, KeyError, msgpack.UnpackException):
            return None  # the floor validates nothing, but garbage must not stop it
        if self.pack is None:  # the floor answers under the plant's policy id
            self.pack = wire.BitsPacker(self.swarm, self.agent, self.dims, pid).pack
            self.report["policy_id"] = pid
        return time.perf_counter_ns(), step, None

    def decide(self, step: int, inp):  # noqa: ARG002
        return self.bits

    def publish(self, step: int, out) -> None:
        self.pub.put(self.pack(step, out, self.zeros, 0))  # type: ignore[misc]
        self.n += 1

    def close(self) -> None:
        self.received[self.skey] += self.m
        self.published[self.bkey] += self.n
        _undeclare(self.token, self.sub, self.pub)


class ChainAnswerer(Answerer):
    """One link of the sequential chain (:class:`agents.deciders.ChainLink`): link 0 decides
    from the state alone; link k waits for link k-1's prefix on its chain key, matches it with
    the state of the same step, decides its levels, and forwards the grown prefix to the next
    link (first: it is on the critical path) before sending its own bits to the plant."""

    kind = "chain"

    def __init__(self, z, swarm: str, agent: str, link: deciders.ChainLink, prev: str | None,
                 nxt: str | None, policy_id: str, link_timeout: float, received: Counter,
                 published: Counter, drops: wire.DropCounter, report: dict):
        self.link, self.prev, self.swarm, self.policy_id = link, prev, swarm, policy_id
        self.received, self.published, self.drops, self.report = (received, published, drops,
                                                                  report)
        self.skey, self.ckey, self.bkey = (wire.state_key(swarm), wire.chain_key(swarm, agent),
                                           wire.bits_key(swarm, agent))
        self.sub_s = z.declare_subscriber(self.skey, zenoh.handlers.FifoChannel(1024))
        self.sub_c = z.declare_subscriber(self.ckey, zenoh.handlers.FifoChannel(1024)) \
            if prev else None
        # a marker queryable, declared after the subscriber and never queried: the plant has no
        # queryable there and peers do not route, so the predecessor's querier matches only once
        # the direct link carries our declarations -- the subscriber's included
        self.marker = z.declare_queryable(self.ckey, zenoh.handlers.FifoChannel(1)) \
            if prev else None
        self.pub_b = z.declare_publisher(self.bkey, express=True)
        self.pack_b = wire.BitsPacker(swarm, agent, link.dims, policy_id).pack
        self.nkey = wire.chain_key(swarm, nxt) if nxt else None
        self.pub_c = z.declare_publisher(self.nkey, express=True) if self.nkey else None
        self.pack_c = wire.BitsPacker(swarm, agent, range(link.dims[-1] + 1), policy_id).pack
        if self.pub_c is not None:  # the next link must hear us before the plant may start
            # (the publisher's own matching status is no proof: the plant's ** subscriber
            # matches too)
            probe = z.declare_querier(self.nkey)
            end = time.monotonic() + link_timeout
            try:
                while not probe.matching_status.matching:
                    if time.monotonic() > end:
                        raise ValueError(f"no direct link to the next agent {nxt} within "
                                         f"{link_timeout:g} s: is it running?")
                    time.sleep(0.01)
            finally:
                probe.undeclare()
        self.token = z.liveliness().declare_token(wire.alive_key(swarm, agent))
        self.inbox = StateInbox(self.sub_s, swarm, policy_id, received, drops, self.skey)
        self.prefix_dims = tuple(range(link.first))
        self.states: dict[int, np.ndarray] = {}

    def next(self):
        if self.sub_c is None:  # link 0: the state alone
            got = self.inbox.newest(SIGNALS.recv(self.sub_s))
            t_in = time.perf_counter_ns()
            return None if got is None else (t_in, got[0], (got[1], 0, []))
        batch = drain(self.sub_c, SIGNALS.recv(self.sub_c))
        t_in = time.perf_counter_ns()
        self.received[self.ckey] += len(batch)
        c = None
        for sample in batch:
            try:
                b = wire.decode_bits(sample.payload.to_bytes())
            except wire.WireError as exc:
                self.drops.drop(exc, key=self.ckey)
                continue
            if b.swarm != self.swarm or b.policy_id != self.policy_id:
                self.drops.drop("wrong_policy", "chain bits of another swarm/policy", self.ckey)
            elif b.agent != self.prev or b.dims != self.prefix_dims:
                self.drops.drop("wrong_dims", f"chain bits from {b.agent} dims {b.dims}",
                                self.ckey)
            else:
                if c is not None:
                    self.drops.drop("stale_chain", "a newer prefix was already queued",
                                    self.ckey)
                c = b
        if c is None:
            return None
        step = c.step
        while step not in self.states:  # the state of that step (usually already queued)
            got = self.sub_s.try_recv()
            if got is None:
                got = SIGNALS.recv(self.sub_s)
            st = self.inbox.newest(got)
            if st is not None:
                self.states[st[0]] = st[1]
            if st is not None and st[0] > step:
                break  # the state of the prefix's step was lost or superseded
        for old in [k for k in self.states if k < step]:
            self.drops.drop("unanswered_state", "no prefix arrived for this state")
            del self.states[old]
        s = self.states.pop(step, None)
        if s is None:
            self.drops.drop("stale_chain", f"no state for step {step}", self.ckey)
            return None
        return t_in, step, (s, c.bits, list(c.margins))

    def decide(self, step: int, inp):
        s, prefix, pm = inp
        try:
            mine, mm, grown = self.link.decide(s, prefix)
        except (ValueError, IndexError, TypeError) as exc:
            self.drops.drop("bad_state", f"cannot decide on a state of {len(s)} values: {exc}",
                            self.skey)
            self.inbox.refuse(step)
            return None
        return mine, mm, grown, pm

    def publish(self, step: int, out) -> None:
        mine, mm, grown, pm = out
        t_ns = time.time_ns()
        if self.pub_c is not None:  # first: the next link is on the critical path
            self.pub_c.put(self.pack_c(step, grown, pm + mm, t_ns))
            self.published[self.nkey] += 1
        self.pub_b.put(self.pack_b(step, mine, mm, t_ns))
        self.published[self.bkey] += 1

    def close(self) -> None:
        self.report["state_steps"] = self.inbox.step_report()
        _undeclare(self.token, self.sub_s, self.sub_c, self.marker, self.pub_b, self.pub_c)


# ====================================================================== the process
def serve(args: AgentOptions, conf, report: dict, body, *, label: str) -> int:
    """The life of one decision process.

    Installs the stop signals (and the parent watch with ``--exit-with-parent``), opens the
    Zenoh session, runs ``body(z, received, published, drops) -> rc``, closes the session and
    prints (and with ``--report`` writes) the report line with the per-key counters.  A stop
    signal ends it with ``stopped_by``; a configuration, policy or input error with rc 2.
    """
    signal.signal(signal.SIGTERM, SIGNALS.handler)
    signal.signal(signal.SIGINT, SIGNALS.handler)
    if args.exit_with_parent:
        watch_parent(os.getppid())
    received: Counter[str] = Counter()
    published: Counter[str] = Counter()
    drops = wire.DropCounter(log)
    rc, z, t_start = 0, None, time.time()
    try:
        z = session.open_bus(conf)
        rc = body(z, received, published, drops)
    except (_Stop, KeyboardInterrupt):
        report["stopped_by"] = "signal"
    except (session.ConfigError, PolicyFetchError, PolicyError, ValueError) as exc:
        print(f"{label}: {exc}", file=sys.stderr)
        report["error"] = str(exc)
        rc = 2
    finally:
        SIGNALS.raise_now = False  # a second signal must not cut the close and the report
        if z is not None:  # bounded: a wedged runtime must not cost the report below
            session.close_within([z.close], what=f"{label}'s Zenoh session")
    if (planes := bus.bus_report(z)) is not None:
        report["bus"] = planes
    report.update(
        received=dict(received),
        published=dict(published),
        dropped=drops.as_dict(),
        seconds=round(time.time() - t_start, 3),
        cpu_seconds=round(time.process_time(), 3),
    )
    line = json.dumps(report, sort_keys=True)
    print(REPORT_PREFIX + line, flush=True)
    if args.report:
        try:
            Path(args.report).write_text(line + "\n")
        except OSError as exc:
            print(f"{label}: cannot write --report {args.report} ({exc}); the report is the "
                  "line above", file=sys.stderr)
            rc = rc or 2
    return rc


def _policy(z, opts: AgentOptions, swarm: str, received: Counter):
    """``(policy, id)`` from ``--policy FILE`` or fetched over the bus; ``--policy-id`` checked.
    A slice's id is its parent's (the id the plant runs)."""
    if opts.policy:
        pol = load_policy(opts.policy)
        pid = pol.policy_id if getattr(pol, "is_full", True) else (pol.parent_id or pol.policy_id)
        if opts.policy_id and pid != opts.policy_id:
            raise ValueError(f"{opts.policy} is policy {pid[:16]}…, --policy-id asks for "
                             f"{opts.policy_id[:16]}…")
        return pol, pid
    # an H or central agent follows live swaps anyway: started with a replaced id (restarted
    # after a swap), it runs the plant's current policy; a chain link keeps its pin
    return fetch_policy(z, swarm, opts.policy_id, opts.fetch_timeout, received,
                        follow=opts.kind in ("h", "central"))


def configure(parser: argparse.ArgumentParser) -> None:
    """``hswarm agent``'s options: the fields of :class:`agents.options.AgentOptions`."""
    add_arguments(parser, AgentOptions)


def main(args: argparse.Namespace | AgentOptions) -> int:
    """``hswarm agent``: the options (validated before anything opens), then :func:`serve`
    around the decider's loop."""
    try:
        opts = args if isinstance(args, AgentOptions) else AgentOptions.from_args(args)
    except ValueError as exc:
        print(f"hswarm agent: {exc}", file=sys.stderr)
        return 2
    name, kind, swarm, speakers = opts.name, opts.kind, opts.swarm, opts.speakers
    logging.basicConfig(
        level=logging.INFO if opts.verbose else logging.WARNING,
        format=f"%(asctime)s agent {name} %(levelname)s %(message)s",
    )
    try:
        conf = session.configs_from_args(opts, "agent", user=session.RUN_USER)
    except (ValueError, session.ConfigError) as exc:
        print(f"hswarm agent: {exc}", file=sys.stderr)
        return 2
    copies = opts.copy_indices
    report: dict = {"agent": name, "swarm": swarm,
                    "dims": sorted(i for _, g in speakers for i in g)}
    if kind != "h":
        report["role"] = kind

    def body(z, received, published, drops) -> int:
        if kind == "echo":
            return answer_loop(EchoAnswerer(z, swarm, name, speakers[0][1], received,
                                            published, report))
        policy, pid = _policy(z, opts, swarm, received)
        report["policy_id"] = pid
        if kind == "chain":
            link = deciders.ChainLink(policy, speakers[0][1])
            return answer_loop(ChainAnswerer(z, swarm, name, link, opts.prev, opts.next, pid,
                                             opts.fetch_timeout, received, published, drops,
                                             report))

        def remake(pol):  # the decide of a policy (the first, and a live swap's)
            if kind == "central":
                return deciders.CentralDecider(pol, dict(speakers)).decide
            one = deciders.HDecider(pol, speakers[0][1], copies).decide  # our slice only
            return lambda s: (one(s),)

        decide = remake(policy)
        del policy
        log.info("ready: %s of policy %s", kind, pid[:12])
        return answer_loop(StateAnswerer(z, swarm, pid, speakers, decide, received, published,
                                         drops, report, remake=remake, kind=kind),
                           Faults(opts, speakers, report))

    return serve(opts, conf, report, body, label=f"hswarm agent {name}")
