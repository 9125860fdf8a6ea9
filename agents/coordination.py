"""Three ways of coordinating one swarm: H in parallel, a sequential tree, one central decider.

Paper §4.3–§5: the d comparisons of an H-value function are independent, so agents holding
different dimensions decide at once from the state alone; the tree-shaped value function of
Pazis & Lagoudakis (2011) needs the same number of comparisons *in sequence*.  ``hswarm run
--coordination MODE`` runs the same plant, aggregator, deadline and counters under

* ``h`` — today's runtime (:mod:`agents.agent`): every agent holds ``HPolicy.slice(dims)`` and
  answers the state at once; no agent-to-agent messages.
* ``sequential`` — a :class:`~hswarm.binary_search.TreePolicy` distributed one group of
  consecutive levels per agent, in level order.  Agent 0 decides its levels from the state
  alone; agent k > 0 waits for the bits decided so far on ``hswarm/<swarm>/chain/agent_k``
  (published by agent k−1) and for the state, decides its levels, sends the grown prefix to
  agent k+1 (first: it is on the critical path) and then its own ``Bits`` to the plant.  So
  **every agent publishes its own Bits** (the plant gathers N, as in ``h``) and a step carries
  exactly N − 1 chain messages.  Chain messages are ``Bits`` whose ``dims`` are ``0..m−1``
  (the whole prefix) and whose ``agent`` is the sender.
* ``central`` — one process holding the whole ``HPolicy`` decides every bit and publishes each
  agent's ``Bits`` on that agent's key (declaring every agent's liveliness token), so the
  plant sees the same N messages per step as in ``h``; no agent-to-agent messages.

Links: in the loopback star agents connect only to the plant and a Zenoh peer does not route,
so for ``sequential`` agent k also listens on its own port and agent k+1 connects to it
(gossip off: exactly the chain links, no mesh).  The plant, subscribed to
``hswarm/<swarm>/**``, sees the chain messages too and counts them (``chain_seen_by_plant``);
``agent_to_agent_messages`` is measured from what the agents received, as in ``h``.

The chain and central processes are ``python -m agents.coordination chain|central ...``; they
share the start-up, signal and exit-report conventions of ``hswarm agent``.
:class:`ReplayPlant` publishes recorded states instead of stepping the env
(``hswarm bench coordination`` gives every configuration the same states).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import io
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from agents import session, wire
from agents.agent import (
    SIGNALS,
    fetch_policy,
    format_dims,
    newest_state,
    parse_dims,
    serve,
)
from agents.launcher import (
    CHILD_ENV,
    LaunchError,
    count_agent_to_agent,
    read_reports,
    shut_down,
    start_agents,
)
from agents.plant import AgentsMissing, Plant, PlantError

log = logging.getLogger("hswarm.coordination")
MODES = ("h", "sequential", "central")
CENTRAL = "central"  # the central decider's process name (its log and report file)


# ====================================================================== policies
def policy_from_bytes(data: bytes, source: str = "policy bytes"):
    """An ``HPolicy`` or a ``TreePolicy``, chosen by the artifact's metadata ``kind``."""
    from hswarm.binary_search import TreePolicy
    from hswarm.policy import HPolicy, PolicyFormatError

    try:
        with zipfile_meta(data) as meta:
            kind = meta.get("kind") if isinstance(meta, dict) else None
    except PolicyFormatError as exc:
        raise PolicyFormatError(f"{source}: {exc}") from None
    if kind == "treepolicy":
        return TreePolicy.from_bytes(data, source=source)
    return HPolicy.from_bytes(data, source=source)


@contextlib.contextmanager
def zipfile_meta(data: bytes):
    """The JSON metadata of a policy artifact (``PolicyFormatError`` if it is not one)."""
    import zipfile

    from hswarm.policy import PolicyFormatError

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
    except (KeyError, ValueError, OSError, EOFError, UnicodeError, zipfile.BadZipFile) as exc:
        raise PolicyFormatError(f"not an hswarm policy artifact ({exc})") from None
    yield meta


def load_policy(path: str | Path):
    """Read a policy file of either kind."""
    from hswarm.policy import PolicyFormatError

    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise PolicyFormatError(f"{path}: cannot read policy file ({exc})") from None
    return policy_from_bytes(data, source=str(path))


def policy_kind(policy) -> str:
    return "treepolicy" if type(policy).__name__ == "TreePolicy" else "hpolicy"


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


def chain_order(groups: dict[str, tuple[int, ...]], d: int) -> list[str]:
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


# ====================================================================== processes
def _bits_int(bits) -> int:
    return int(sum(int(b) << j for j, b in enumerate(bits)))


class _Tree:
    """Level decisions of a TreePolicy on one state, with the arithmetic of ``_decide``."""

    def __init__(self, policy):
        from hswarm.binary_search import _centres_fast

        self.f, self.w, self.code = policy.features, policy.w, policy.code
        self._centres = _centres_fast

    def decide(self, s: np.ndarray, p: int, level: int) -> tuple[int, float]:
        pp = np.array([2 * p, 2 * p + 1], dtype=np.int64)
        C = self._centres(self.code, np.full(2, level + 1, dtype=np.int64), pp)
        v = self.f(np.stack([s, s]), C) @ self.w
        return int(v[1] > v[0]), float(v[1] - v[0])


def _chain(z, args, swarm, agent, dims, policy, policy_id, received, published, drops, report):
    """One link of the sequential chain (see the module docstring)."""
    lo = dims[0]
    tree = _Tree(policy)
    skey, ckey = wire.state_key(swarm), wire.chain_key(swarm, agent)
    sub_s = z.declare_subscriber(skey, zenoh.handlers.FifoChannel(1024))
    sub_c = z.declare_subscriber(ckey, zenoh.handlers.FifoChannel(1024)) if args.prev else None
    # a marker queryable, declared after the subscriber and never queried: the plant has no
    # queryable there and peers do not route, so the predecessor's querier matches only once
    # the direct link carries our declarations -- the subscriber's included
    marker = z.declare_queryable(ckey, zenoh.handlers.FifoChannel(1)) if args.prev else None
    bkey = wire.bits_key(swarm, agent)
    pub_b = z.declare_publisher(bkey, express=True)
    nkey = wire.chain_key(swarm, args.next) if args.next else None
    pub_c = z.declare_publisher(nkey, express=True) if nkey else None
    if pub_c is not None:  # the next link must hear us before the plant may start (the
        # publisher's own matching status is no proof: the plant's ** subscriber matches too)
        probe = z.declare_querier(nkey)
        end = time.monotonic() + args.fetch_timeout
        try:
            while not probe.matching_status.matching:
                if time.monotonic() > end:
                    raise ValueError(f"no direct link to the next agent {args.next} within "
                                     f"{args.fetch_timeout:g} s: is it running?")
                time.sleep(0.01)
        finally:
            probe.undeclare()
    token = z.liveliness().declare_token(wire.alive_key(swarm, agent))
    gc.collect()
    gc.freeze()
    report["cpu_seconds_at_ready"] = round(time.process_time(), 3)
    dims_t = tuple(dims)
    states: dict[int, np.ndarray] = {}
    n = 0
    busy: list[int] = []
    try:
        while True:
            if sub_c is None:  # agent 0: the state alone
                st = newest_state(sub_s, SIGNALS.recv(sub_s), swarm, policy_id, received, drops)
                t_in = time.perf_counter_ns()
                if st is None:
                    continue
                step, s, p, pbits, pm = st.step, np.asarray(st.state, dtype=float), 0, [], []
            else:
                batch = [SIGNALS.recv(sub_c)]
                t_in = time.perf_counter_ns()
                while (nxt := sub_c.try_recv()) is not None:
                    batch.append(nxt)
                c = None
                for sample in batch:
                    received[ckey] += 1
                    try:
                        b = wire.decode_bits(bytes(sample.payload.to_bytes()))
                    except wire.WireError as exc:
                        drops.drop(exc, key=ckey)
                        continue
                    if b.swarm != swarm or b.policy_id != policy_id:
                        drops.drop("wrong_policy", "chain bits of another swarm/policy", ckey)
                    elif b.agent != args.prev or b.dims != tuple(range(lo)):
                        drops.drop("wrong_dims", f"chain bits from {b.agent} dims {b.dims}", ckey)
                    else:
                        if c is not None:
                            drops.drop("stale_chain", "a newer prefix was already queued", ckey)
                        c = b
                if c is None:
                    continue
                step = c.step
                while step not in states:  # the state of that step (usually already queued)
                    got = sub_s.try_recv()
                    if got is None:
                        got = SIGNALS.recv(sub_s)
                    st = newest_state(sub_s, got, swarm, policy_id, received, drops)
                    if st is not None:
                        states[st.step] = np.asarray(st.state, dtype=float)
                    if st is not None and st.step > step:
                        break  # the state of the prefix's step was lost or superseded
                for old in [k for k in states if k < step]:
                    drops.drop("unanswered_state", "no prefix arrived for this state")
                    del states[old]
                s = states.pop(step, None)
                if s is None:
                    drops.drop("stale_chain", f"no state for step {step}", ckey)
                    continue
                pbits = [(c.bits >> j) & 1 for j in range(lo)]
                pm = list(c.margins)
                p = 0
                for bit in pbits:
                    p = 2 * p + bit
            mine, mm = [], []
            for level in dims_t:
                bit, m = tree.decide(s, p, level)
                mine.append(bit)
                mm.append(m)
                p = 2 * p + bit
            t_ns = time.time_ns()
            if pub_c is not None:
                allb = pbits + mine
                pub_c.put(wire.Bits(swarm, step, agent, tuple(range(len(allb))), _bits_int(allb),
                                    tuple(pm + mm), policy_id, t_ns).encode())
                published[nkey] += 1
            pub_b.put(wire.Bits(swarm, step, agent, dims_t, _bits_int(mine), tuple(mm),
                                policy_id, t_ns).encode())
            published[bkey] += 1
            n += 1
            if len(busy) < 100_000:
                busy.append(time.perf_counter_ns() - t_in)
    finally:
        _finish(report, n, busy)
        for ent in (token, sub_s, sub_c, marker, pub_b, pub_c):
            if ent is not None:
                ent.undeclare()
    return 0


def _central(z, args, swarm, names, groups, policy, policy_id, received, published, drops,
             report):
    """The central decider: the whole H policy, every agent's Bits."""
    skey = wire.state_key(swarm)
    sub = z.declare_subscriber(skey, zenoh.handlers.FifoChannel(1024))
    pubs = [(a, tuple(g), z.declare_publisher(wire.bits_key(swarm, a), express=True))
            for a, g in zip(names, groups, strict=True)]
    tokens = [z.liveliness().declare_token(wire.alive_key(swarm, a)) for a in names]
    gc.collect()
    gc.freeze()
    report["cpu_seconds_at_ready"] = round(time.process_time(), 3)
    W2, fmap = policy._W2, policy.fmap  # the rows and arithmetic of HPolicy.select
    n = 0
    busy: list[int] = []
    try:
        while True:
            st = newest_state(sub, SIGNALS.recv(sub), swarm, policy_id, received, drops)
            t_in = time.perf_counter_ns()
            if st is None:
                continue
            h = W2 @ fmap.transform_one(np.asarray(st.state, dtype=float))
            bits = (h[1::2] > h[0::2]).tolist()
            m = (h[1::2] - h[0::2]).tolist()
            t_ns = time.time_ns()
            for a, g, pub in pubs:
                pub.put(wire.Bits(swarm, st.step, a, g, _bits_int(bits[i] for i in g),
                                  tuple(m[i] for i in g), policy_id, t_ns).encode())
                published[wire.bits_key(swarm, a)] += 1
            n += 1
            if len(busy) < 100_000:
                busy.append(time.perf_counter_ns() - t_in)
    finally:
        _finish(report, n, busy)
        for ent in (*tokens, sub, *(p for _, _, p in pubs)):
            ent.undeclare()
    return 0


def _finish(report: dict, n: int, busy: list[int]) -> None:
    report["states_answered"] = n
    if busy:
        b = np.asarray(busy) / 1e3
        report["busy_us"] = {"p50": round(float(np.percentile(b, 50)), 1),
                             "p99": round(float(np.percentile(b, 99)), 1)}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="role", required=True)
    for role in ("chain", "central"):
        p = sub.add_parser(role)
        p.add_argument("--swarm", required=True)
        if role == "chain":
            p.add_argument("--agent", required=True, help="this link's agent id")
            p.add_argument("--dims", required=True, help="its consecutive tree levels, e.g. 4-7")
            p.add_argument("--prev", help="the agent before it (none for the first)")
            p.add_argument("--next", help="the agent after it (none for the last)")
        else:
            p.add_argument("--names", required=True, help="agent ids, comma-separated")
            p.add_argument("--groups", required=True, help="their dims, e.g. '0-7;8-15'")
        p.add_argument("--policy", metavar="FILE", help="policy file (else fetched from the bus)")
        p.add_argument("--policy-id", metavar="SHA256")
        p.add_argument("--fetch-timeout", type=float, default=30.0)
        p.add_argument("--report", metavar="FILE")
        p.add_argument("--exit-with-parent", action="store_true")
        session.add_arguments(p)


def main(args: argparse.Namespace) -> int:
    name = args.agent if args.role == "chain" else CENTRAL
    logging.basicConfig(level=logging.WARNING,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    try:
        swarm = wire.check_name(args.swarm, "--swarm")
        conf = session.config_from_args(args, "agent")
        if args.role == "chain":
            agent = wire.check_name(args.agent, "--agent")
            dims = parse_dims(args.dims)
            if dims != list(range(dims[0], dims[0] + len(dims))):
                raise ValueError(f"--dims {args.dims}: a chain link holds consecutive levels")
        else:
            names = [wire.check_name(a, "--names") for a in args.names.split(",")]
            groups = [parse_dims(g) for g in args.groups.split(";")]
            if len(names) != len(groups):
                raise ValueError(f"{len(names)} names but {len(groups)} groups")
    except (ValueError, session.ConfigError) as exc:
        print(f"hswarm coordination {args.role}: {exc}", file=sys.stderr)
        return 2
    report: dict = {"agent": name, "swarm": swarm, "role": args.role}

    def body(z, received, published, drops) -> int:
        if args.policy:
            policy = load_policy(args.policy)
            policy_id = policy.policy_id
        else:
            policy, policy_id = fetch_policy(z, swarm, args.policy_id, args.fetch_timeout,
                                             received)
        check_policy(policy, "sequential" if args.role == "chain" else "central")
        report["policy_id"] = policy_id
        if args.role == "chain":
            report["dims"] = dims
            if max(dims) >= policy.d:
                raise ValueError(f"--dims {args.dims} exceeds the policy's {policy.d} levels")
            return _chain(z, args, swarm, agent, dims, policy, policy_id, received, published,
                          drops, report)
        report["dims"] = sorted(i for g in groups for i in g)
        return _central(z, args, swarm, names, groups, policy, policy_id, received, published,
                        drops, report)

    return serve(args, conf, report, body, label=f"hswarm coordination {name}")


# ====================================================================== plant side
class ReplayPlant(Plant):
    """A plant that publishes recorded states (cycled) instead of stepping its env: every
    configuration of a benchmark sees exactly the same states.  Gathering, deadline, missing
    bits, agreement and the counters are the plant's own."""

    def __init__(self, *args, states, **kw):
        super().__init__(*args, **kw)
        self.replay = np.asarray(states, dtype=float)
        if self.replay.ndim != 2 or len(self.replay) == 0:
            raise PlantError("replay states must be a non-empty (n, state_dim) array")

    def step_once(self) -> bool:
        s = self.replay[self.steps % len(self.replay)]
        local, t0 = self.gather(self.steps, s)
        if np.array_equal(self.agg.assemble(local), self.policy.select(s)):
            self.agree_steps += 1
        self.steps += 1
        self.step_us.append((time.perf_counter_ns() - t0) / 1e3)
        return True


def start_processes(mode: str, swarm: str, groups: dict[str, tuple[int, ...]], endpoint: str,
                    workdir: Path, policy_id: str, d: int, cfg: list[str] | None = None
                    ) -> dict[str, subprocess.Popen]:
    """The agent processes of ``mode``, connected to the plant at ``endpoint``."""
    zargs = ["--connect", endpoint]
    for c in cfg or []:
        zargs += ["--cfg", c]
    if mode == "h":
        return start_agents(swarm, groups, zargs, workdir, policy_id)
    env = dict(os.environ, **CHILD_ENV)
    base = [sys.executable, "-m", "agents.coordination"]
    cmds: dict[str, list[str]] = {}
    if mode == "central":
        names = list(groups)
        cmds[CENTRAL] = base + [
            "central", "--swarm", swarm, "--names", ",".join(names),
            "--groups", ";".join(format_dims(groups[a]) for a in names)]
    else:
        order = chain_order(groups, d)
        ports = [session.free_port() for _ in order]
        for k, a in enumerate(order):
            cmd = base + ["chain", "--swarm", swarm, "--agent", a, "--dims",
                          format_dims(groups[a]), "--listen", f"tcp/127.0.0.1:{ports[k]}",
                          "--cfg", "scouting/gossip/enabled:false"]
            if k > 0:
                cmd += ["--prev", order[k - 1], "--connect", f"tcp/127.0.0.1:{ports[k - 1]}"]
            if k + 1 < len(order):
                cmd += ["--next", order[k + 1]]
            cmds[a] = cmd
    procs = {}
    for name, cmd in cmds.items():
        cmd = cmd + ["--policy-id", policy_id, "--report", str(workdir / f"{name}.json"),
                     "--exit-with-parent", *zargs]
        with open(workdir / f"{name}.log", "wb") as out:
            procs[name] = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, env=env,
                                           cwd=str(Path(__file__).resolve().parents[1]))
    return procs


def _wait(plant: Plant, procs: dict[str, subprocess.Popen], workdir: Path, timeout: float):
    end = time.monotonic() + timeout
    while True:
        plant.poll_liveliness()
        missing = [a for a in plant.agents if not plant.alive[a]]
        if not missing:
            return
        for name, p in procs.items():
            if p.poll() is not None:
                tail = (workdir / f"{name}.log").read_text(errors="replace")[-2000:]
                raise LaunchError(f"{name} exited with code {p.returncode} before joining:\n"
                                  + tail)
        if time.monotonic() > end:
            raise AgentsMissing(missing, plant.swarm, timeout)
        time.sleep(0.02)


def run_coordinated(
    domain: str,
    policy,
    groups=None,
    *,
    mode: str = "h",
    steps: int | None = None,
    swarm: str = "demo",
    deadline_ms: float = 50.0,
    realtime: bool = False,
    seed: int = 0,
    wait_timeout: float = 60.0,
    listen: list[str] | None = None,
    cfg: list[str] | None = None,
    progress=None,
    every: int = 500,
    states=None,
    warmup: int = 0,
    restart: bool = False,
    say=None,
    on_step=None,
) -> dict:
    """Run a swarm under ``mode`` on the loopback star (plant here, agents as processes);
    with ``states`` the plant replays them instead of stepping the env.  Returns the plant's
    summary plus ``coordination``, ``agent_reports``, ``agent_to_agent_messages`` and
    ``processes``.  ``on_step(plant, procs)`` is called after every step (fault tests);
    returning ``False`` ends the run."""
    check_policy(policy, mode)
    endpoint = (listen or [f"tcp/127.0.0.1:{session.free_port()}"])[0]
    if not endpoint.startswith("tcp/127.0.0.1:"):
        raise ValueError(f"--listen {endpoint}: coordination runs use tcp/127.0.0.1:PORT")
    conf = session.make_config("plant", None, [endpoint], None,
                               [c.replace("{who}", "plant") for c in cfg or []])
    tmp = tempfile.TemporaryDirectory(prefix=f"hswarm-{mode}-")
    workdir = Path(tmp.name)
    z = session.open_session(conf)
    plant, procs, summary, interrupted = None, {}, None, False
    try:
        kw = dict(deadline_ms=deadline_ms, realtime=realtime, seed=seed, warmup=warmup)
        plant = (Plant(z, swarm, domain, policy, groups, **kw) if states is None
                 else ReplayPlant(z, swarm, domain, policy, groups, states=states, **kw))
        if mode == "sequential":
            chain_order(plant.groups, policy.d)
        n_steps = int(steps or plant.domain.test_max_steps)
        procs = start_processes(mode, swarm, plant.groups, endpoint, workdir, plant.policy_id,
                                policy.d, cfg)
        t_wait = time.monotonic()
        _wait(plant, procs, workdir, wait_timeout)
        startup = time.monotonic() - t_wait
        if say is not None:
            say(f"{mode}: {len(procs)} processes for {len(plant.agents)} agents joined in "
                f"{startup:.1f} s; running {n_steps} steps")
        summary = plant.run(n_steps, progress, every, restart=restart, on_step=on_step,
                            procs=procs)
        summary["startup_s"] = round(startup, 3)
    except KeyboardInterrupt:
        interrupted = True
        summary = plant.summary() if plant is not None else None
    finally:
        codes = shut_down(procs, plant, z)
        reports = read_reports(workdir, procs)
        tmp.cleanup()
    if summary is None:
        raise KeyboardInterrupt
    summary.update(
        coordination=mode,
        policy_kind=policy_kind(policy),
        processes=len(procs),
        agent_reports=reports,
        agent_exit_codes=codes,
        agent_to_agent_messages=count_agent_to_agent(reports, swarm, summary["messages"]["state"]),
        interrupted=interrupted,
    )
    return summary


if __name__ == "__main__":
    _p = argparse.ArgumentParser(prog="python -m agents.coordination",
                                 description=__doc__.split("\n")[0])
    configure(_p)
    sys.exit(main(_p.parse_args()))
