"""One agent of the swarm: the global state in, its own bits out (paper §4.3).

The agent holds only the H weights of its dimensions (``HPolicy.slice(dims)``).  For every
``State`` on ``hswarm/<swarm>/state`` it computes ``bit_i = H_i1(s) > H_i0(s)`` and the margins
``H_i1 − H_i0`` for its dimensions and publishes one ``Bits`` message on
``hswarm/<swarm>/bits/<agent>``.  It subscribes to nothing else: agents never hear each other.

Without ``--policy FILE`` the policy is fetched from the plant's queryable ``hswarm/<swarm>/policy``
(chunked replies, joined and checked against their ``policy_id``, and against ``--policy-id`` if
given); the full policy is dropped as soon as the slice is taken.  A liveliness token on
``hswarm/<swarm>/alive/<agent>`` tells the plant the agent is up (declared once the agent is ready
to answer).  SIGTERM or Ctrl-C end it cleanly: the session is closed and a report of what it
received, by key, is printed as one JSON line (``HSWARM-AGENT-REPORT {...}``) and written to
``--report FILE`` if given.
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
from collections import Counter
from pathlib import Path

import numpy as np
import zenoh

from agents import session, wire

log = logging.getLogger("hswarm.agent")
REPORT_PREFIX = "HSWARM-AGENT-REPORT "


class PolicyFetchError(RuntimeError):
    """The policy could not be fetched from the bus (the message says why and what to do)."""


def parse_dims(text: str) -> list[int]:
    """``"8-15"`` / ``"0,3,5-7"`` → sorted-as-given list of distinct dimension indices."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise ValueError(
            f"--dims {text!r} is invalid: give ranges and indices like 8-15 or 0,3,5-7"
        ) from None
    if not out or len(set(out)) != len(out) or min(out) < 0:
        raise ValueError(f"--dims {text!r} must name distinct non-negative dimensions")
    return out


def format_dims(dims) -> str:
    """The inverse of :func:`parse_dims` (compact ranges)."""
    dims = list(dims)
    parts, i = [], 0
    while i < len(dims):
        j = i
        while j + 1 < len(dims) and dims[j + 1] == dims[j] + 1:
            j += 1
        parts.append(str(dims[i]) if i == j else f"{dims[i]}-{dims[j]}")
        i = j + 1
    return ",".join(parts)


def fetch_policy(
    z: zenoh.Session,
    swarm: str,
    expected_id: str | None = None,
    timeout: float = 30.0,
    received: Counter | None = None,
):
    """Fetch the policy artifact from ``hswarm/<swarm>/policy``; retry until ``timeout``.

    Returns ``(HPolicy, policy_id)``.  Raises :class:`PolicyFetchError`.
    """
    from hswarm.policy import PolicyFormatError

    key = wire.policy_key(swarm)
    deadline = time.monotonic() + timeout
    last = "no reply (is the plant up and serving the policy?)"
    while time.monotonic() < deadline:
        parts: dict[int, wire.PolicyChunk] = {}
        count, pid = 1, expected_id
        ok = True
        i = 0
        while i < count:
            sel = f"{key}?chunk={i}" + (f";policy_id={pid}" if pid else "")
            got = None
            for reply in z.get(sel, timeout=2.0):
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
                if c.swarm != swarm or (pid and c.policy_id != pid) or c.index != i:
                    last = f"chunk for another swarm/policy/index ({c.swarm}, {c.policy_id[:12]})"
                    continue
                got = c
                break
            if got is None:
                ok = False
                break
            if i == 0:
                count, pid = got.count, got.policy_id
            parts[i] = got
            i += 1
        if ok:
            blob = b"".join(parts[j].data for j in range(count))
            if len(blob) != parts[0].size:
                last = f"joined {len(blob)} bytes, the plant announced {parts[0].size}"
            else:
                try:
                    from agents.coordination import policy_from_bytes  # H or tree, by kind

                    pol = policy_from_bytes(blob, source=f"policy from {key}")
                except PolicyFormatError as exc:
                    raise PolicyFetchError(str(exc)) from None
                if pol.policy_id != pid:
                    raise PolicyFetchError(
                        f"the policy served on {key} hashes to {pol.policy_id[:16]}… but was "
                        f"announced as {pid[:16]}…: a corrupt or forged artifact"
                    )
                if expected_id and pol.policy_id != expected_id:
                    raise PolicyFetchError(
                        f"the plant serves policy {pol.policy_id[:16]}…, --policy-id asks for "
                        f"{expected_id[:16]}…: start the plant with the intended policy"
                    )
                return pol, pid
        time.sleep(0.2)
    raise PolicyFetchError(
        f"could not fetch the policy from {key} within {timeout:g} s: {last}; start the plant "
        "first (or pass --policy FILE), and check --swarm and the Zenoh endpoints"
    )


class _Stop(Exception):
    pass


def _watch_parent(ppid: int, period: float = 0.5) -> None:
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


def newest_state(sub, first, swarm: str, policy_id: str, received, drops):
    """The newest valid :class:`wire.State` of sample ``first`` and whatever else is queued on
    ``sub`` (a process that fell behind answers only the newest; the others count as stale), or
    ``None``.  Every sample is counted in ``received`` per key; bad ones are dropped by cause."""
    batch = [first]
    while (nxt := sub.try_recv()) is not None:
        batch.append(nxt)
    st = None
    for sample in batch:
        key = str(sample.key_expr)
        received[key] += 1
        try:
            cand = wire.decode_state(bytes(sample.payload.to_bytes()))
        except wire.WireError as exc:
            drops.drop(exc, key=key)
            continue
        if cand.swarm != swarm:
            drops.drop("wrong_swarm", f"state of swarm {cand.swarm!r}", key)
        elif cand.policy_id != policy_id:
            drops.drop(
                "wrong_policy",
                f"state under policy {cand.policy_id[:12]}, this process holds "
                f"{policy_id[:12]}: restart it to fetch the plant's policy",
                key,
            )
        else:
            if st is not None:
                drops.drop("stale_state", "a newer state was already queued", key)
            st = cand
    return st


def _echo(sub, pub, token, swarm, agent, dims, policy_id, received, report) -> int:
    """The transport floor: answer each state at once with fixed bits (benchmarks only)."""
    import msgpack

    zeros = (0.0,) * len(dims)
    n = 0
    try:
        while True:
            sample = SIGNALS.recv(sub)
            received[str(sample.key_expr)] += 1
            step = msgpack.unpackb(sample.payload.to_bytes())["step"]
            pub.put(wire.Bits(swarm, step, agent, dims, 0, zeros, policy_id, 0).encode())
            n += 1
    finally:
        report["states_answered"] = n
        token.undeclare()
        sub.undeclare()
        pub.undeclare()


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--swarm", required=True, help="swarm name (the key prefix hswarm/NAME)")
    parser.add_argument("--agent", required=True, help="this agent's id, e.g. agent_1")
    parser.add_argument("--dims", required=True, help="global dimensions held, e.g. 8-15")
    parser.add_argument("--policy", metavar="FILE", help="policy file (else fetched from the bus)")
    parser.add_argument(
        "--policy-id", metavar="SHA256", help="require this policy id (checked after fetching)"
    )
    parser.add_argument(
        "--fetch-timeout", type=float, default=30.0, help="seconds to wait for the policy"
    )
    parser.add_argument("--report", metavar="FILE", help="write the exit report (JSON) here")
    parser.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop (as on SIGTERM) when the parent process dies (hswarm run sets this, so an "
        "agent never outlives a killed launcher)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every join and drop")
    # benchmark only: answer every state with fixed bits, no validation and no policy
    # evaluation -- the transport floor of `hswarm bench swarm`
    parser.add_argument("--echo-floor", action="store_true", help=argparse.SUPPRESS)
    session.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format=f"%(asctime)s agent {args.agent} %(levelname)s %(message)s",
    )
    try:
        swarm = wire.check_name(args.swarm, "--swarm")
        agent = wire.check_name(args.agent, "--agent")
        dims = parse_dims(args.dims)
        conf = session.config_from_args(args, "agent")
    except (ValueError, session.ConfigError) as exc:
        print(f"hswarm agent: {exc}", file=sys.stderr)
        return 2
    report: dict = {"agent": agent, "swarm": swarm, "dims": dims}

    def body(z, received, published, drops) -> int:
        return _run(z, args, swarm, agent, dims, received, published, drops, report)[0]

    return serve(args, conf, report, body, label=f"hswarm agent {args.agent}")


def serve(args: argparse.Namespace, conf, report: dict, body, *, label: str) -> int:
    """The life of one decision process (an agent, a chain link, the central decider).

    Installs the stop signals (and the parent watch with ``--exit-with-parent``), opens the
    Zenoh session, runs ``body(z, received, published, drops) -> rc``, closes the session and
    prints (and with ``--report`` writes) the report line with the per-key counters.  A stop
    signal ends it with ``stopped_by``; a configuration, policy or input error with rc 2.
    """
    from hswarm.policy import PolicyFormatError

    signal.signal(signal.SIGTERM, SIGNALS.handler)
    signal.signal(signal.SIGINT, SIGNALS.handler)
    if args.exit_with_parent:
        _watch_parent(os.getppid())
    received: Counter[str] = Counter()
    published: Counter[str] = Counter()
    drops = wire.DropCounter(log)
    rc, z, t_start = 0, None, time.time()
    try:
        z = session.open_session(conf)
        rc = body(z, received, published, drops)
    except (_Stop, KeyboardInterrupt):
        report["stopped_by"] = "signal"
    except (session.ConfigError, PolicyFetchError, PolicyFormatError, ValueError) as exc:
        print(f"{label}: {exc}", file=sys.stderr)
        report["error"] = str(exc)
        rc = 2
    finally:
        SIGNALS.raise_now = False  # a second signal must not cut the close and the report
        if z is not None:  # bounded: a wedged runtime must not cost the report below
            session.close_within([z.close], what=f"{label}'s Zenoh session")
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
        Path(args.report).write_text(line + "\n")
    return rc


def _run(z, args, swarm, agent, dims, received, published, drops, report) -> tuple[int, str]:
    from hswarm.policy import HPolicy, PolicyFormatError

    if args.policy:
        try:
            full = HPolicy.load(args.policy)
        except PolicyFormatError as exc:
            raise ValueError(str(exc)) from None
        policy_id = full.policy_id if full.is_full else (full.parent_id or full.policy_id)
        if args.policy_id and policy_id != args.policy_id:
            raise ValueError(
                f"{args.policy} is policy {policy_id[:16]}…, --policy-id asks for "
                f"{args.policy_id[:16]}…"
            )
    else:
        full, policy_id = fetch_policy(z, swarm, args.policy_id, args.fetch_timeout, received)
        if not isinstance(full, HPolicy):
            raise ValueError("the plant serves a TreePolicy: its agents run in "
                             "--coordination sequential (agents.coordination chain)")
    if max(dims) >= full.d:
        raise ValueError(f"--dims {args.dims} exceeds the policy's {full.d} dimensions")
    mine = full.slice(dims)
    del full  # hold only our slice
    report["policy_id"] = policy_id
    skey, bkey = wire.state_key(swarm), wire.bits_key(swarm, agent)
    sub = z.declare_subscriber(skey, zenoh.handlers.FifoChannel(1024))
    pub = z.declare_publisher(bkey, express=True)
    token = z.liveliness().declare_token(wire.alive_key(swarm, agent))
    gc.collect()
    gc.freeze()  # startup objects out of the collector's way: fewer pauses in the loop
    log.info("ready: dims %s of policy %s", format_dims(dims), policy_id[:12])
    report["cpu_seconds_at_ready"] = round(time.process_time(), 3)
    dims_t = tuple(dims)
    weights = 1 << np.arange(len(dims_t), dtype=np.int64)
    # rows (H_i0, H_i1) per held dimension, laid out as HPolicy.select lays them out, so one
    # matrix-vector product gives both the bits (the same arithmetic as the centralised select)
    # and the margins
    W2 = np.ascontiguousarray(mine.W.reshape(2 * len(dims_t), mine.k))
    fmap = mine.fmap
    n_states = 0
    busy: list[int] = []  # ns from a state's arrival to the put of its bits
    if getattr(args, "echo_floor", False):
        return _echo(sub, pub, token, swarm, agent, dims_t, policy_id, received, report), policy_id
    try:
        while True:
            first = SIGNALS.recv(sub)
            t_in = time.perf_counter_ns()
            st = newest_state(sub, first, swarm, policy_id, received, drops)
            if st is None:
                continue
            try:
                h = W2 @ fmap.transform_one(np.asarray(st.state, dtype=float))
            except (ValueError, IndexError) as exc:
                drops.drop("bad_state", f"{exc}", skey)
                continue
            h0, h1 = h[0::2], h[1::2]
            bits = int((h1 > h0).astype(np.int64) @ weights)
            m = (h1 - h0).tolist()
            msg = wire.Bits(
                swarm, st.step, agent, dims_t, bits, tuple(m), policy_id,
                time.time_ns(),
            )
            pub.put(msg.encode())
            published[bkey] += 1
            n_states += 1
            if len(busy) < 100_000:
                busy.append(time.perf_counter_ns() - t_in)
    finally:
        report["states_answered"] = n_states
        if busy:
            b = np.asarray(busy) / 1e3
            report["busy_us"] = {
                "p50": round(float(np.percentile(b, 50)), 1),
                "p99": round(float(np.percentile(b, 99)), 1),
            }
        token.undeclare()
        sub.undeclare()
        pub.undeclare()
    return 0, policy_id
