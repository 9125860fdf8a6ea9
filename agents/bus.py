"""Several independent Zenoh sessions used as one: redundant planes (``--plane``).

A Zenoh client holds one router session at a time, so losing its router drops every
liveliness token and stops the bits until it has moved to another router -- the bicycle falls
in that gap (``results/cluster/``).  The remedy is the one of the Parallel Redundancy Protocol
(PRP, IEC 62439-3): every process holds one session per *plane* (an independent router, or a
listener of the plant), sends every message on every plane and discards the second copy of
what it receives.  Losing a plane then changes nothing but its counters.

:class:`Bus` offers the part of :class:`zenoh.Session` the plant and the agents use
(``declare_subscriber``, ``declare_publisher``, ``declare_queryable``, ``declare_querier``,
``liveliness()``, ``put``, ``get``, ``zid``, ``close``), so they take either.  What it changes:

* **Subscribers** merge the planes into one queue; a sample whose key and payload bytes equal
  one that arrived *on another plane* within the last :data:`WINDOW` samples is the same
  publication's second copy and is discarded (``duplicates``).  A repeat on the *same* plane
  is passed on: that is someone publishing twice, which the plant and agents count as before.
* **Liveliness** merges by key: a token is alive while it is alive on any plane -- the first
  plane's ``PUT`` is passed on, the last plane's ``DELETE`` too; each plane losing or regaining
  all its tokens is recorded (``events``), which times a router's failure and recovery.
* **Publishers, tokens, queryables, puts** are declared on every plane (a session-local put on
  the first plane only, where the merged subscribers hear it).
* **Queries** go to every plane at once; replies are yielded as they arrive, from any plane.

The merged queues hold at most :data:`CAPACITY` samples; beyond, a sample is dropped and counted
(``overflow``), where a :class:`zenoh.handlers.FifoChannel` would block the network thread.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator

import zenoh

#: Recent (key, payload) pairs remembered per merged subscriber for the duplicate check.
WINDOW = 8192
#: Samples a merged queue holds before it drops (and counts) the newest.
CAPACITY = 1 << 16

_CLOSED = object()  # put into a merged queue when it is closed: recv() raises


class BusClosed(RuntimeError):
    """The merged subscriber or queryable was undeclared (its session closed)."""


class Stats:
    """What a bus saw, for the reports: per-plane receipts, duplicates, overflow, events."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.received = [0] * n  # samples received per plane (before the duplicate check)
        self.duplicates = 0  # second copies discarded
        self.overflow = 0  # samples dropped by a full merged queue
        self.events: list[dict] = []  # planes losing / regaining all their liveliness tokens
        self.live_recorded = False  # a liveliness subscriber records the events already
        self._t0 = time.monotonic()
        self.lock = threading.Lock()  # one per bus: the callbacks of every plane count here

    def event(self, plane: int, what: str, tokens: int) -> None:
        self.events.append({"t": round(time.monotonic() - self._t0, 3), "plane": plane,
                            "event": what, "tokens": tokens})

    def as_dict(self) -> dict:
        return {"planes": self.n, "received_by_plane": list(self.received),
                "duplicates": self.duplicates, "overflow": self.overflow,
                "events": list(self.events[-200:])}


class _Merged:
    """One queue fed by a callback on every plane; ``recv``/``try_recv`` as a FifoChannel."""

    def __init__(self, stats: Stats, capacity: int = CAPACITY) -> None:
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.stats, self.capacity = stats, capacity
        self.entities: list = []
        self._closed = False

    def _put(self, item) -> None:
        if self.q.qsize() >= self.capacity:
            with self.stats.lock:
                self.stats.overflow += 1
            return
        self.q.put(item)

    def recv(self):
        item = self.q.get()
        if item is _CLOSED:
            self.q.put(_CLOSED)  # for any other reader
            raise BusClosed("undeclared")
        return item

    def try_recv(self):
        try:
            item = self.q.get_nowait()
        except queue.Empty:
            return None
        if item is _CLOSED:
            self.q.put(_CLOSED)
            return None
        return item

    def __iter__(self):
        while True:
            try:
                yield self.recv()
            except BusClosed:
                return

    def undeclare(self) -> None:
        if self._closed:
            return
        self._closed = True
        for e in self.entities:
            with contextlib.suppress(Exception):
                e.undeclare()
        self.q.put(_CLOSED)


class MergedSubscriber(_Merged):
    """A subscriber on every plane; second copies from another plane are discarded."""

    def __init__(self, stats: Stats, capacity: int = CAPACITY) -> None:
        super().__init__(stats, capacity)
        self._recent: OrderedDict[int, int] = OrderedDict()  # hash -> bitmask of planes seen
        self._all = (1 << stats.n) - 1
        self._lock = stats.lock

    def callback(self, plane: int):
        bit = 1 << plane

        def on_sample(sample) -> None:
            h = hash((str(sample.key_expr), sample.payload.to_bytes()))
            with self._lock:
                self.stats.received[plane] += 1
                seen = self._recent.get(h)
                if seen is not None and not seen & bit:  # the same message from another plane
                    seen |= bit
                    if seen == self._all:
                        del self._recent[h]
                    else:
                        self._recent[h] = seen
                    self.stats.duplicates += 1
                    return
                self._recent[h] = bit
                self._recent.move_to_end(h)
                if len(self._recent) > WINDOW:
                    self._recent.popitem(last=False)
            self._put(sample)

        return on_sample


class MergedLiveliness(_Merged):
    """A liveliness subscriber on every plane: a token is alive while alive on any plane."""

    def __init__(self, stats: Stats, capacity: int = CAPACITY, *, record: bool = True) -> None:
        super().__init__(stats, capacity)
        self.record = record  # the first liveliness subscriber of a bus records the events
        self._on: dict[str, int] = {}  # key -> bitmask of planes it is alive on
        self._count = [0] * stats.n  # tokens alive per plane
        self._lock = stats.lock

    def callback(self, plane: int):
        bit = 1 << plane

        def on_sample(sample) -> None:
            key = str(sample.key_expr)
            with self._lock:
                self.stats.received[plane] += 1
                was = self._on.get(key, 0)
                if sample.kind == zenoh.SampleKind.PUT:
                    now = was | bit
                else:
                    now = was & ~bit
                if now == was:
                    return
                self._on[key] = now
                n = self._count[plane] = self._count[plane] + (1 if now & bit else -1)
                if self.record and n == 0:
                    self.stats.event(plane, "lost all tokens", 0)
                elif self.record and n == 1 and now & bit:
                    self.stats.event(plane, "first token", 1)
                forward = (was == 0) != (now == 0)  # first plane up, or last plane down
            if forward:
                self._put(sample)

        return on_sample


class MergedQueryable(_Merged):
    """A queryable on every plane: every query, from any plane, in one queue."""

    def callback(self, plane: int):
        def on_query(q) -> None:
            with self.stats.lock:
                self.stats.received[plane] += 1
            self._put(q)

        return on_query


class _Many:
    """Entities declared on every plane, undeclared together."""

    def __init__(self, items: list) -> None:
        self.items = items

    def undeclare(self) -> None:
        for e in self.items:
            with contextlib.suppress(Exception):
                e.undeclare()


class MultiPublisher(_Many):
    def put(self, payload, **kw) -> None:
        for p in self.items:
            with contextlib.suppress(Exception):  # a plane that is down must not stop the rest
                p.put(payload, **kw)


class _Matching:
    def __init__(self, matching: bool) -> None:
        self.matching = matching


class MultiQuerier(_Many):
    @property
    def matching_status(self) -> _Matching:
        """Matching on every plane (the chain's probe: the next link hears us everywhere)."""
        return _Matching(all(q.matching_status.matching for q in self.items))


class _Liveliness:
    def __init__(self, bus: Bus) -> None:
        self.bus = bus

    def declare_token(self, key: str) -> _Many:
        return _Many([s.liveliness().declare_token(key) for s in self.bus.planes])

    def declare_subscriber(self, key: str, handler=None, *, history: bool = False
                           ) -> MergedLiveliness:  # noqa: ARG002 (the handler: our queue)
        m = MergedLiveliness(self.bus.stats, record=not self.bus.stats.live_recorded)
        self.bus.stats.live_recorded = True
        return self.bus.merge(m, lambda s, h: s.liveliness().declare_subscriber(
            key, h, history=history))


class Bus:
    """The sessions of several planes as one session (see the module's docstring)."""

    def __init__(self, sessions: list[zenoh.Session]) -> None:
        if len(sessions) < 2:
            raise ValueError("a bus needs at least two sessions (one is a plain session)")
        self.planes = list(sessions)
        self.stats = Stats(len(sessions))

    # -- declarations
    def merge(self, m: _Merged, declare: Callable) -> _Merged:
        """``m`` fed by ``declare(session, handler)`` on every plane, each plane's handler its
        callback (run on the network thread)."""
        m.entities = [declare(s, zenoh.handlers.Callback(m.callback(p), indirect=False))
                      for p, s in enumerate(self.planes)]
        return m

    def declare_subscriber(self, key: str, handler=None) -> MergedSubscriber:  # noqa: ARG002
        return self.merge(MergedSubscriber(self.stats),
                          lambda s, h: s.declare_subscriber(key, h))

    def declare_queryable(self, key: str, handler=None, **kw) -> MergedQueryable:  # noqa: ARG002
        return self.merge(MergedQueryable(self.stats),
                          lambda s, h: s.declare_queryable(key, h, **kw))

    def declare_publisher(self, key: str, **kw) -> MultiPublisher:
        return MultiPublisher([s.declare_publisher(key, **kw) for s in self.planes])

    def declare_querier(self, key: str, **kw) -> MultiQuerier:
        return MultiQuerier([s.declare_querier(key, **kw) for s in self.planes])

    def liveliness(self) -> _Liveliness:
        return _Liveliness(self)

    # -- operations
    def put(self, key: str, payload, **kw) -> None:
        """On every plane; a session-local put (``allowed_destination=SESSION_LOCAL``) on the
        first only, where every merged subscriber of this bus hears it once."""
        local = kw.get("allowed_destination") == zenoh.Locality.SESSION_LOCAL
        for s in self.planes[:1] if local else self.planes:
            with contextlib.suppress(Exception):
                s.put(key, payload, **kw)

    def get(self, selector: str, *, timeout: float = 10.0, **kw) -> Iterator:
        """Replies from every plane as they arrive; ends when every plane's query is done."""
        q: queue.SimpleQueue = queue.SimpleQueue()
        left = 0
        for s in self.planes:
            try:
                s.get(selector, zenoh.handlers.Callback(q.put, lambda: q.put(_CLOSED),
                                                        indirect=False),
                      timeout=timeout, **kw)
                left += 1
            except Exception:  # noqa: PERF203 (a plane that is down)
                continue
        end = time.monotonic() + timeout + 1.0
        while left:
            try:
                item = q.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                return
            if item is _CLOSED:
                left -= 1
            else:
                yield item

    def zid(self):
        return self.planes[0].zid()

    def close(self) -> None:
        for s in self.planes:
            with contextlib.suppress(Exception):
                s.close()

    def report(self) -> dict:
        return self.stats.as_dict()


def bus_report(z) -> dict | None:
    """The bus's counters of a session opened by :func:`agents.session.open_bus` (``None`` for
    a plain session: one plane)."""
    return z.report() if isinstance(z, Bus) else None


__all__ = ["CAPACITY", "WINDOW", "Bus", "BusClosed", "MergedLiveliness", "MergedQueryable",
           "MergedSubscriber", "MultiPublisher", "MultiQuerier", "Stats", "bus_report"]
