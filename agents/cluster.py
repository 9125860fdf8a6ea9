"""A virtual cluster in Linux network namespaces (``hswarm cluster``; root only).

One namespace per host -- ``<name>-r0`` (and ``<name>-r1``: two routers), ``<name>-plant`` and
``<name>-h0`` ... agent hosts -- joined by veth pairs, one /30 per link, created directly inside
the namespaces (nothing is added to the machine's own namespace; nothing leaves the machine)::

      plant (10.213.1.2/30) ----- (10.213.1.1/30) r0 [lo 10.213.0.1] ----- h0 (10.213.2.2/30)
                                                   |   '-------------------- h1 (10.213.3.2/30)
      with --routers 2, every host has a second link to r1 (10.214.k.0/30, r1 on 10.214.0.1)
      and r0 -- r1 are linked (10.250.0.0/30).

Router ``r`` is reached at its service address ``10.(213+r).0.1`` from every host (a host
route over the host's own link to it), so every client has the same connect endpoints.  The
processes are the real commands started with ``ip netns exec``: ``hswarm router`` with
``deploy/zenoh/mtls-router.json5`` and ``hswarm plant`` / ``hswarm agent`` with
``deploy/zenoh/mtls-client.json5``, unchanged -- each process runs in its own directory whose
``tls/`` holds the CA and *its own* certificate and key (``hswarm certs``), as on a real host.

Teardown (:meth:`Cluster.down`) stops every process this cluster started (SIGTERM, then
SIGKILL, by pid), then every process still inside its namespaces (``ip netns pids``), then
deletes the namespaces, which destroys their links; it runs on every exit path, and
``hswarm cluster down --name NAME`` does the same from the outside (e.g. after a SIGKILL).

Faults (:meth:`Cluster.loss`, :meth:`Cluster.cut`, :meth:`Cluster.heal`) are nftables rules in
an agent host's namespace (table ``inet hswarm_fault``): ``numgen random mod 100 < P drop`` on
input and output for loss, a plain ``drop`` for a cut.  The kernel here has no ``netem``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from agents import certs, secure, wire
from agents.launcher import (
    CHILD_ENV,
    agent_argv,
    count_agent_to_agent,
    freeze,
    read_reports,
    stop_agents,
)
from agents.options import (
    AgentOptions,
    ClusterOptions,
    PlantOptions,
    add_arguments,
    check_writable,
)
from hswarm.artifact import load_policy

ROOT = Path(__file__).resolve().parent.parent
ZDIR = ROOT / "deploy" / "zenoh"
ROUTER_CONFIG = ZDIR / "mtls-router.json5"
CLIENT_CONFIG = ZDIR / "mtls-client.json5"
STATE_DIR = Path(os.environ.get("HSWARM_CLUSTER_STATE", "/run/hswarm-cluster"))
PORT = 7447
NAME_RE = re.compile(r"^[a-z][a-z0-9]{1,11}$")


class ClusterError(RuntimeError):
    """The cluster cannot be built or used here (the message says why and what to do)."""


def _run(*cmd: str, check: bool = True, input: str | None = None) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, input=input)
    if check and r.returncode != 0:
        raise ClusterError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()}")
    return r


def why_not() -> str | None:
    """Why a cluster cannot be built on this machine (``None``: it can)."""
    if os.geteuid() != 0:
        return "needs root (network namespaces and veth links)"
    if shutil.which("ip") is None:
        return "needs iproute2 (`ip`): apt-get install -y iproute2"
    name = f"hswprobe{os.getpid()}"
    r = _run("ip", "netns", "add", name, check=False)
    if r.returncode != 0:
        return f"`ip netns add` does not work here: {r.stderr.strip()}"
    _run("ip", "netns", "del", name, check=False)
    return None


def ensure_nft(install: bool = True) -> str:
    """The path of ``nft``; when missing and root, installs Debian's ``nftables`` (the fault
    drills need it), else raises with the command to run."""
    path = shutil.which("nft")
    if path:
        return path
    how = "apt-get update && apt-get install -y nftables"
    if install and os.geteuid() == 0 and shutil.which("apt-get"):
        print(f"hswarm cluster: nft is missing; installing nftables ({how})", file=sys.stderr)
        subprocess.run(["apt-get", "update", "-qq"], capture_output=True)
        r = subprocess.run(["apt-get", "install", "-y", "-qq", "nftables"], capture_output=True,
                           text=True)
        if r.returncode == 0 and shutil.which("nft"):
            return shutil.which("nft")
    raise ClusterError(f"the fault drills need nftables: {how}")


def router_addr(r: int) -> str:
    """The service address of router ``r`` (on its loopback, routed from every host)."""
    return f"10.{213 + r}.0.1"


def router_endpoints(routers: int) -> list[str]:
    return [f"tls/{router_addr(r)}:{PORT}" for r in range(routers)]


class Cluster:
    """The namespaces and links of one virtual cluster, and the processes started in it."""

    def __init__(self, name: str | None = None, agent_hosts: int = 4, routers: int = 1) -> None:
        self.name = name or f"hsw{secrets.token_hex(3)}"
        if not NAME_RE.match(self.name):
            raise ClusterError(f"cluster name {self.name!r} is invalid: 2-12 lower-case letters "
                               "and digits, starting with a letter")
        if not 1 <= routers <= 2:
            raise ClusterError(f"--routers {routers}: use 1 or 2")
        if not 1 <= agent_hosts <= 200:
            raise ClusterError(f"--agent-hosts {agent_hosts}: use 1..200")
        self.routers = [f"{self.name}-r{r}" for r in range(routers)]
        self.plant = f"{self.name}-plant"
        self.hosts = [f"{self.name}-h{k}" for k in range(agent_hosts)]
        self.procs: dict[str, subprocess.Popen] = {}
        self.started: dict[str, tuple] = {}  # who -> the arguments of start(), for restart()
        self.made: list[str] = []

    # ------------------------------------------------------------------ network
    @property
    def namespaces(self) -> list[str]:
        return [*self.routers, self.plant, *self.hosts]

    def state_file(self) -> Path:
        return STATE_DIR / f"{self.name}.json"

    def up(self) -> Cluster:
        """Create the namespaces and links (on failure, everything made so far is removed)."""
        if (why := why_not()) is not None:
            raise ClusterError(f"hswarm cluster {why}")
        existing = set(list_namespaces())
        if clash := [n for n in self.namespaces if n in existing]:
            raise ClusterError(f"namespaces {clash} exist already: `hswarm cluster down --name "
                               f"{self.name}` or choose another --name")
        try:
            STATE_DIR.mkdir(parents=True, exist_ok=True)
            self.state_file().write_text(json.dumps({"namespaces": self.namespaces}))
            for ns in self.namespaces:
                _run("ip", "netns", "add", ns)
                self.made.append(ns)
                _run("ip", "-n", ns, "link", "set", "lo", "up")
            for r, rns in enumerate(self.routers):
                _run("ip", "-n", rns, "addr", "add", f"{router_addr(r)}/32", "dev", "lo")
            for k, host in enumerate([self.plant, *self.hosts], start=1):
                for r, rns in enumerate(self.routers):
                    self._link(host, f"e{r}", f"10.{213 + r}.{k}.2", rns, f"k{k}",
                               f"10.{213 + r}.{k}.1", router_addr(r))
            if len(self.routers) == 2:
                self._link(self.routers[0], "rr", "10.250.0.1", self.routers[1], "rr",
                           "10.250.0.2", router_addr(1))
                _run("ip", "-n", self.routers[1], "route", "add", f"{router_addr(0)}/32",
                     "via", "10.250.0.1")
        except BaseException:
            self.down()
            raise
        return self

    def _link(self, a: str, a_if: str, a_ip: str, b: str, b_if: str, b_ip: str,
              b_service: str) -> None:
        """A veth pair a:a_if <-> b:b_if, a /30 between them, and a's route to b's service
        address over it."""
        _run("ip", "link", "add", a_if, "netns", a, "type", "veth", "peer", "name", b_if,
             "netns", b)
        for ns, ifc, ip in ((a, a_if, a_ip), (b, b_if, b_ip)):
            _run("ip", "-n", ns, "addr", "add", f"{ip}/30", "dev", ifc)
            _run("ip", "-n", ns, "link", "set", ifc, "up")
        _run("ip", "-n", a, "route", "add", f"{b_service}/32", "via", b_ip)

    def down(self) -> list[str]:
        """Stop every process, delete every namespace; returns what could not be removed."""
        if self.procs:
            stop_agents(dict(self.procs), grace=5.0)
        self.procs.clear()
        return teardown(self.namespaces)

    def __enter__(self) -> Cluster:
        return self.up()

    def __exit__(self, *exc) -> None:
        self.down()

    # ------------------------------------------------------------------ processes
    def start(self, who: str, ns: str, argv: list[str], cwd: Path, log: Path,
              env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start ``argv`` in namespace ``ns`` (``ip netns exec`` execs it: the pid is the
        process's own, its parent is this process)."""
        self.started[who] = (ns, argv, cwd, log, env)
        return self._popen(who, "wb")

    def restart(self, who: str) -> subprocess.Popen:
        """Start ``who`` again as it was started (its log is appended to)."""
        return self._popen(who, "ab")

    def _popen(self, who: str, log_mode: str) -> subprocess.Popen:
        ns, argv, cwd, log, env = self.started[who]
        e = dict(os.environ, **CHILD_ENV, **(env or {}))
        with open(log, log_mode) as out:
            p = subprocess.Popen(["ip", "netns", "exec", ns, *argv], cwd=cwd, stdout=out,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=e)
        self.procs[who] = p
        return p

    def stop(self, who: str, grace: float = 5.0) -> int | None:
        """SIGTERM ``who`` (SIGKILL after ``grace`` s); its exit code."""
        p = self.procs.pop(who, None)
        return None if p is None else stop_agents({who: p}, grace=grace)[who]

    def kill(self, who: str) -> int | None:
        """SIGKILL ``who`` (a crash); its exit code."""
        p = self.procs.pop(who, None)
        if p is None:
            return None
        p.kill()
        return p.wait(timeout=10)

    # ------------------------------------------------------------------ faults (nftables)
    def _nft(self, ns: str, script: str) -> None:
        nft = ensure_nft()
        _run("ip", "netns", "exec", ns, nft, "-f", "-", input=script)

    def heal(self, ns: str) -> None:
        """Remove this cluster's fault rules from ``ns``."""
        nft = shutil.which("nft")
        if nft:
            _run("ip", "netns", "exec", ns, nft, "delete", "table", "inet", "hswarm_fault",
                 check=False)

    def _rules(self, ns: str, rule: str, ifaces: list[str] | None) -> None:
        self.heal(ns)
        match = "" if not ifaces else "{ " + ", ".join(f'"{i}"' for i in ifaces) + " }"
        lines = ["table inet hswarm_fault {"]
        for hook, dev in (("input", "iifname"), ("output", "oifname")):
            lines += [f"  chain {hook} {{", f"    type filter hook {hook} priority 0;",
                      f"    {dev + ' ' + match + ' ' if match else ''}{rule}", "  }"]
        self._nft(ns, "\n".join([*lines, "}"]) + "\n")

    def loss(self, ns: str, percent: float, ifaces: list[str] | None = None) -> None:
        """Drop ``percent`` % of the packets in and out of ``ns`` (its links ``ifaces``)."""
        self._rules(ns, f"numgen random mod 100 < {int(round(percent))} drop", ifaces)

    def delay(self, k: int, ms: float, r: int = 0) -> None:
        """Add ``ms`` of delay each way between agent host ``k`` and router ``r`` (a relay on
        the router's address inside the host; the kernel here has no ``netem``)."""
        host, who = self.hosts[k], f"delay-h{k}-r{r}"
        _run("ip", "-n", host, "addr", "add", f"{router_addr(r)}/32", "dev", "lo")
        log = Path(tempfile.gettempdir()) / f"hswarm-{self.name}-{who}.log"
        p = self.start(who, host, [sys.executable, "-c", DELAY_RELAY, router_addr(r),
                                   f"10.{213 + r}.{k + 2}.1", str(PORT), str(ms)],
                       Path(tempfile.gettempdir()), log)
        end = time.monotonic() + 10
        while "relay up" not in (log.read_text() if log.is_file() else ""):
            if p.poll() is not None or time.monotonic() > end:
                raise ClusterError(f"the delay relay on {host} did not start: "
                                   + (log.read_text() if log.is_file() else ""))
            time.sleep(0.05)

    def cut(self, ns: str, ifaces: list[str] | None = None) -> None:
        """Drop every packet in and out of ``ns`` (a partition; the links stay up)."""
        self._rules(ns, "drop", ifaces or [f"e{r}" for r in range(len(self.routers))])


#: A delaying TCP relay (no netem here): listens on the router's service address inside an
#: agent host's namespace and forwards every byte to the router over the host's own link,
#: each chunk held ``delay`` ms in each direction (order kept).  TLS stays end to end (the
#: agent still verifies the router's certificate by the address it dialled).
DELAY_RELAY = """
import asyncio, sys, time
listen, upstream, port, delay = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
async def pipe(reader, writer):
    q = asyncio.Queue()
    async def pump():
        while True:
            due, data = await q.get()
            if data is None:
                break
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()
    task = asyncio.create_task(pump())
    try:
        while data := await reader.read(65536):
            q.put_nowait((time.monotonic() + delay / 1000, data))
    except (ConnectionError, OSError):
        pass
    q.put_nowait((0, None))
    await task
async def handle(r1, w1):
    try:
        r2, w2 = await asyncio.open_connection(upstream, port)
    except OSError:
        w1.close(); return
    await asyncio.gather(pipe(r1, w2), pipe(r2, w1), return_exceptions=True)
async def main():
    srv = await asyncio.start_server(handle, listen, port)
    print("relay up", flush=True)
    async with srv:
        await srv.serve_forever()
asyncio.run(main())
"""


def list_namespaces() -> list[str]:
    r = _run("ip", "netns", "list", check=False)
    return [ln.split()[0] for ln in r.stdout.splitlines() if ln.strip()]


def teardown(namespaces: list[str]) -> list[str]:
    """Kill what runs inside ``namespaces`` (by pid), delete them; what is left is returned."""
    present = set(list_namespaces())
    for sig in (signal.SIGTERM, signal.SIGKILL):
        pids = []
        for ns in namespaces:
            if ns in present:
                out = _run("ip", "netns", "pids", ns, check=False).stdout.split()
                pids += [int(p) for p in out if p.isdigit()]
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        end = time.monotonic() + 3.0
        while pids and time.monotonic() < end:
            pids = [p for p in pids if _alive(p)]
            time.sleep(0.05)
        if not pids:
            break
    for ns in namespaces:
        if ns in present:
            _run("ip", "netns", "del", ns, check=False)
    left = [n for n in list_namespaces() if n in set(namespaces)]
    name = namespaces[0].rsplit("-", 1)[0] if namespaces else ""
    if not left and name:
        (STATE_DIR / f"{name}.json").unlink(missing_ok=True)
    return left


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(OSError):
        if Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
            return False
    return True


# ====================================================================== a swarm across it
def split_groups(d: int, n: int) -> list[list[int]]:
    """``n`` contiguous groups of ``d`` dimensions, earlier groups one larger (the plant's
    ``--agents N`` split)."""
    if not 1 <= n <= d:
        raise ClusterError(f"--agents {n}: need 1..{d} for a policy of {d} dimensions")
    q, r = divmod(d, n)
    out, lo = [], 0
    for i in range(n):
        hi = lo + q + (1 if i < r else 0)
        out.append(list(range(lo, hi)))
        lo = hi
    return out


def tls_dirs(work: Path, clients: list[str], routers: int) -> dict[str, Path]:
    """Certificates (``work/certs``) and one directory per process whose ``tls/`` holds
    ``ca.crt`` and its own pair as ``client.crt``/``client.key`` (routers: ``router.*``) --
    what ``deploy/zenoh/mtls-*.json5`` read relative to the working directory."""
    names = {f"router{r}": [router_addr(r), "localhost"] for r in range(routers)}
    paths = certs.make_all(work / "certs", clients, names)
    out = {}
    for who in [*names, *clients]:
        d = work / "hosts" / who
        (d / "tls").mkdir(parents=True, exist_ok=True)
        stem = "router" if who.startswith("router") else "client"
        shutil.copy(paths["ca"][1], d / "tls" / "ca.crt")
        shutil.copy(paths[who][1], d / "tls" / f"{stem}.crt")
        shutil.copy(paths[who][0], d / "tls" / f"{stem}.key")
        os.chmod(d / "tls" / f"{stem}.key", 0o600)
        out[who] = d
    return out


#: A liveliness observer beside the plant (the plant's identity): one line per token change,
#: ``<CLOCK_MONOTONIC s> PUT|DELETE <agent>`` -- the same clock as the orchestrator's, so
#: the time from a heal to the last rejoin is measured in seconds, in any mode.
OBSERVER = """
import json, signal, sys, time, zenoh
config, out_path, swarm, *endpoints = sys.argv[1:]
conf = zenoh.Config.from_file(config)
conf.insert_json5("connect/endpoints", json.dumps(endpoints))
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
with zenoh.open(conf) as z, open(out_path, "w") as out:
    sub = z.liveliness().declare_subscriber(f"hswarm/{swarm}/alive/*", history=True)
    while True:
        s = sub.recv()
        kind = str(s.kind).split(".")[-1]
        out.write(f"{time.monotonic():.4f} {kind} {str(s.key_expr).rsplit('/', 1)[1]}\\n")
        out.flush()
"""


class PlantWatch:
    """Reads the plant's output as it comes: the time each progress line ("step N") was seen,
    so that faults can be placed at steps of a ``--realtime`` run."""

    def __init__(self, proc: subprocess.Popen, log: Path) -> None:
        self.lines: list[str] = []
        self.marks: dict[int, float] = {}
        self.log = log
        self._t = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._t.start()

    def _read(self, proc) -> None:
        with open(self.log, "w") as fh:
            for line in proc.stdout:
                fh.write(line)
                fh.flush()
                self.lines.append(line)
                m = re.match(r"step\s+(\d+)\s", line)
                if m:
                    self.marks[int(m.group(1))] = time.monotonic()


def run(cluster: Cluster, policy_file: str, opts: ClusterOptions | None = None, *,
        faults: list[tuple[int, object]] | None = None, workdir: Path | None = None,
        plant_args: list[str] | None = None, observe: bool = False, plant_nice: int = 0,
        client_cfg: list[str] | None = None, router_cfg: list[str] | None = None,
        link_routers: bool = True, dirs: dict[str, Path] | None = None,
        start_routers: bool = True, planes: bool | None = None, say=None, **given) -> dict:
    """Run a swarm across ``cluster`` (which must be up): routers, plant, agents round-robin
    over the agent hosts, all over mutual TLS; return the plant's summary with the fields
    ``hswarm run`` adds (agent reports, ``agent_to_agent_messages`` ...) and the cluster's
    (``cluster``, ``fault_log``).  ``opts``: the run's :class:`ClusterOptions` (the plant's
    share becomes ``hswarm plant``'s argv by :meth:`PlantOptions.to_argv`, the agents' by
    :meth:`AgentOptions.to_argv`, so gather, fallback, seed and explore reach the processes
    that honour them); ``given``: instead, its fields as keywords (``agents``, ``steps``,
    ``swarm``, ``realtime``, ``deadline_ms``, ``replicas``, ``wait_timeout``, ``domain``,
    ``domain_params`` as a dict ...).  ``faults``: ``(step, callable(cluster))`` pairs, run when
    the realtime plant reaches ``step`` (placed by the clock from its progress lines; steps
    below 500 are not possible; without ``realtime`` the same clock places them: step S is
    (S - 500) x 10 ms after the plant reported step 500).  ``observe``: a liveliness observer
    beside the plant records every token change (``liveliness_log``: [t, PUT|DELETE, agent],
    ``CLOCK_MONOTONIC`` like ``fault_log``'s ``t``).  Every process is stopped before it
    returns.  ``plant_nice``: run the plant at this nice value (e.g. -10: a controller's loop
    ahead of the machine's other work; the agents keep the default).  ``dirs`` and
    ``start_routers=False``: several swarms on one running router set (:func:`run_swarms`).
    ``planes`` (default: with two routers): every process holds a session to each router
    (``--plane``, :mod:`agents.bus`) and the routers are not linked -- two independent planes,
    so losing a router changes only counters; ``planes=False``: the clients' Zenoh failover
    between two linked routers (one session at a time)."""
    if opts is None:
        if "domain_params" in given:
            given["domain_params"] = tuple(dict(given["domain_params"] or {}).items())
        opts = ClusterOptions(action="run", routers=len(cluster.routers), **given)
    elif given:
        raise TypeError(f"give the swarm's options in opts, not also as {sorted(given)}")
    agents, steps, swarm = int(opts.agents or 16), opts.steps_of(3000), opts.swarm
    realtime, wait_timeout, replicas = opts.realtime, opts.wait_timeout, opts.replicas
    say = say or (lambda s: None)
    policy = load_policy(policy_file)
    groups = split_groups(policy.d, agents)
    names = [f"agent_{i}" for i in range(agents)]
    own = tempfile.TemporaryDirectory(prefix=f"hswarm-cluster-{cluster.name}-") \
        if workdir is None else None
    work = Path(workdir or own.name)
    hswarm = [sys.executable, "-m", "hswarm.cli"]
    nr = len(cluster.routers)
    planes = nr >= 2 if planes is None else bool(planes)
    if planes and nr < 2:
        raise ClusterError("planes need two routers: build the cluster with --routers 2")
    link_routers = link_routers and not planes  # planes stay independent
    tag = "" if swarm == "demo" else f"{swarm}."  # process keys of this run in cluster.procs
    mine: set[str] = set()
    try:
        dirs = dirs or tls_dirs(work, ["plant", *names], nr)
        router_config = ROUTER_CONFIG  # deploy/zenoh's, unchanged: swarm demo, agent_0..15
        if start_routers and (swarm != "demo" or agents > 16):  # its access control, for more
            router_config = work / "mtls-router.json5"
            router_config.write_text(json.dumps(secure.mtls_router_dict(
                swarm, names, "tls/ca.crt", "tls/router.crt", "tls/router.key"), indent=1))
        for r, rns in enumerate(cluster.routers if start_routers else []):
            ready = work / f"router{r}.ready"
            argv = [*hswarm, "router", "--zenoh-config", str(router_config),
                    "--ready-file", str(ready)]
            if r > 0 and link_routers:  # the second router links to the first
                argv += ["--connect", router_endpoints(1)[0]]
            for item in router_cfg or []:
                argv += ["--cfg", item]
            cluster.start(f"router{r}", rns, argv, dirs[f"router{r}"], work / f"router{r}.log")
            mine.add(f"router{r}")
        for r in range(nr if start_routers else 0):
            _wait_file(work / f"router{r}.ready", 30, cluster.procs[f"router{r}"],
                       work / f"router{r}.log")
        zargs = ["--zenoh-config", str(CLIENT_CONFIG)]
        for ep in router_endpoints(nr):
            zargs += ["--plane" if planes else "--connect", ep]
        for item in client_cfg or []:
            zargs += ["--cfg", item]
        pj = work / "plant.json"
        if observe:
            mine.add(tag + "observer")
            cluster.start(tag + "observer", cluster.plant,
                          [sys.executable, "-c", OBSERVER, str(CLIENT_CONFIG),
                           str(work / "liveliness.log"), swarm, *router_endpoints(nr)],
                          dirs["plant"], work / "observer.log")
        popts = PlantOptions(
            domain=opts.domain, policy=str(Path(policy_file).resolve()), swarm=swarm,
            groups=";".join(wire.format_dims(g) for g in groups), steps=steps,
            deadline_ms=opts.deadline_ms, gather=opts.gather, replicas=opts.replicas,
            realtime=realtime, fallback=opts.fallback, seed=opts.seed,
            domain_params=opts.domain_params, wait_timeout=wait_timeout, json=str(pj),
            restart=opts.restart)
        pargv = [*hswarm, "plant", *popts.to_argv(), *(plant_args or []), *zargs]
        e = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
                 PYTHONUNBUFFERED="1")
        nice = ["nice", "-n", str(plant_nice)] if plant_nice else []
        plant = subprocess.Popen(["ip", "netns", "exec", cluster.plant, *nice, *pargv],
                                 cwd=dirs["plant"], stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=e,
                                 text=True)
        cluster.procs[tag + "plant"] = plant
        mine.add(tag + "plant")
        watch = PlantWatch(plant, work / "plant.log")
        t_start = time.monotonic()
        placement = {}
        from agents.plant import replica_groups
        held = replica_groups(dict(zip(names, [tuple(g) for g in groups])), replicas) \
            if replicas > 1 else dict(zip(names, groups))
        for i, a in enumerate(names):
            host = cluster.hosts[i % len(cluster.hosts)]
            placement[a] = host
            argv = [*agent_argv(AgentOptions(
                swarm=swarm, agent=a, dims=wire.format_dims(held[a]),
                policy_id=policy.policy_id, report=str(work / f"{a}.json"),
                exit_with_parent=True, explore=opts.explore,
                seed=opts.seed if opts.explore else None)), *zargs]
            mine.add(tag + a)
            cluster.start(tag + a, host, argv, dirs[a], work / f"{a}.log")
        say(f"cluster {cluster.name}: {nr} router(s), plant, {agents} agents on "
            f"{len(cluster.hosts)} hosts; mutual TLS; running {steps} steps")
        fault_log = _drive(cluster, plant, watch, sorted(faults or [], key=lambda f: f[0]),
                           timeout=wait_timeout + steps * 0.05 + 120)
        t_plant_end = time.monotonic()
        rc = plant.wait(timeout=60)
        router_cpu = {who: _cpu_s(cluster.procs[who].pid) for who in cluster.procs
                      if who.startswith("router")}
        agent_procs = {a: cluster.procs.pop(tag + a) for a in names if tag + a in cluster.procs}
        codes = stop_agents(agent_procs)
        reports = read_reports(work, names)
        if not pj.is_file():
            raise ClusterError(f"the plant wrote no summary (exit {rc}):\n"
                               + "".join(watch.lines[-20:]))
        summary = json.loads(pj.read_text())
        live_log = []
        if observe:
            cluster.stop(tag + "observer")
            with contextlib.suppress(OSError):
                for ln in (work / "liveliness.log").read_text().splitlines():
                    t, kind, agent = ln.split()
                    if float(t) <= t_plant_end:  # not the agents' own stop at the end
                        live_log.append([float(t), kind, agent])
        a2a, unknown = count_agent_to_agent(reports, swarm, summary["messages"]["state"], names)
        summary.update(
            coordination="h", processes=len(names), agent_reports=reports,
            agent_exit_codes=codes, agents_without_report=sorted(set(names) - set(reports)),
            agent_to_agent_messages=a2a, agent_to_agent_unknown=unknown,
            faults=[f["fault"] for f in fault_log], authentication="mutual TLS (per-process "
            "certificates; access control by certificate common name)",
            interrupted=False, plant_exit_code=rc,
            startup_s=round((watch.marks.get(500, t_start) - t_start) - 5.0, 3)
            if realtime and 500 in watch.marks else None,
            cluster={"name": cluster.name, "routers": nr, "planes": planes,
                     "agent_hosts": len(cluster.hosts),
                     "placement": placement, "endpoints": router_endpoints(nr),
                     "router_config": (str(ROUTER_CONFIG.relative_to(ROOT))
                                       if router_config == ROUTER_CONFIG else
                                       f"generated for {swarm!r} and {agents} agents"),
                     "client_config": str(CLIENT_CONFIG.relative_to(ROOT))},
            fault_log=fault_log,
            router_cpu_s=router_cpu,
            liveliness_log=live_log if observe else None,
        )
        return summary
    finally:
        for who in [w for w in list(cluster.procs) if w in mine]:
            cluster.stop(who)
        if own is not None:
            own.cleanup()


def run_swarms(cluster: Cluster, policy_file: str, swarms: list[str], *, agents: int = 16,
               steps: int = 3000, workdir: Path | None = None, planes: bool | None = None
               ) -> list[dict]:
    """Several swarms at once through the same router(s) (one plant each, ``agents`` agents
    each, the same hosts): a router carrying ``len(swarms) * agents`` agents.  The router's
    access control is :func:`agents.secure.mtls_router_dict` for each swarm, merged."""
    own = tempfile.TemporaryDirectory(prefix=f"hswarm-cluster-{cluster.name}-") \
        if workdir is None else None
    work = Path(workdir or own.name)
    names = [f"agent_{i}" for i in range(agents)]
    nr = len(cluster.routers)
    planes = nr >= 2 if planes is None else bool(planes)
    try:
        dirs = tls_dirs(work, ["plant", *names], nr)
        merged = None
        for sw in swarms:
            d = secure.mtls_router_dict(sw, names, "tls/ca.crt", "tls/router.crt",
                                        "tls/router.key")
            acl = d["access_control"]
            for r in acl["rules"]:
                r["id"] = f"{sw}-{r['id']}"
            for pol in acl["policies"]:
                pol["rules"] = [f"{sw}-{x}" for x in pol["rules"]]
            if merged is None:
                merged = d
                continue
            m = merged["access_control"]
            m["rules"] += acl["rules"]
            by_id = {pol["id"]: pol for pol in m["policies"]}
            for pol in acl["policies"]:
                by_id[pol["id"]]["rules"] += pol["rules"]
        config = work / "router-swarms.json5"
        config.write_text(json.dumps(merged, indent=1))
        hswarm = [sys.executable, "-m", "hswarm.cli"]
        for r, rns in enumerate(cluster.routers):
            argv = [*hswarm, "router", "--zenoh-config", str(config), "--ready-file",
                    str(work / f"router{r}.ready")]
            if r > 0 and not planes:
                argv += ["--connect", router_endpoints(1)[0]]
            cluster.start(f"router{r}", rns, argv, dirs[f"router{r}"], work / f"router{r}.log")
        for r in range(nr):
            _wait_file(work / f"router{r}.ready", 30, cluster.procs[f"router{r}"],
                       work / f"router{r}.log")
        out: dict[str, dict | BaseException] = {}

        def one(sw: str) -> None:
            try:
                (work / sw).mkdir(exist_ok=True)
                out[sw] = run(cluster, policy_file, agents=agents, steps=steps, swarm=sw,
                              workdir=work / sw, dirs=dirs, start_routers=False, planes=planes)
            except BaseException as exc:  # noqa: BLE001 (reported below)
                out[sw] = exc

        threads = [threading.Thread(target=one, args=(sw,)) for sw in swarms]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for sw in swarms:
            if isinstance(out[sw], BaseException):
                raise ClusterError(f"swarm {sw}: {out[sw]}")
        return [out[sw] for sw in swarms]
    finally:
        for r in range(nr):
            cluster.stop(f"router{r}")
        if own is not None:
            own.cleanup()


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a live process (``/proc/PID/stat``)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _wait_file(path: Path, timeout: float, proc: subprocess.Popen, log: Path) -> None:
    end = time.monotonic() + timeout
    while not path.is_file():
        if proc.poll() is not None or time.monotonic() > end:
            tail = log.read_text(errors="replace")[-2000:] if log.is_file() else ""
            raise ClusterError(f"{path.stem} did not start (exit {proc.poll()}):\n{tail}")
        time.sleep(0.05)


def _drive(cluster: Cluster, plant: subprocess.Popen, watch: PlantWatch, faults, timeout: float
           ) -> list[dict]:
    """Wait for the plant to finish, applying ``faults`` at their steps (by the realtime clock
    from the first progress line, step 500)."""
    applied, end = [], time.monotonic() + timeout
    queue = list(faults)
    while plant.poll() is None:
        if time.monotonic() > end:
            raise ClusterError("the plant did not finish in time")
        if queue and 500 in watch.marks:
            step, action = queue[0]
            due = watch.marks[500] + (step - 500) * 0.01
            if time.monotonic() >= due:
                queue.pop(0)
                t = time.monotonic()
                action(cluster)
                applied.append({"step": step, "fault": getattr(action, "label", repr(action)),
                                "t": round(t, 4),
                                "t_since_step500": round(t - watch.marks[500], 3)})
                continue
        time.sleep(0.005)
    return applied


# ====================================================================== CLI
def configure(parser: argparse.ArgumentParser) -> None:
    """``hswarm cluster``'s options: the fields of :class:`agents.options.ClusterOptions`."""
    add_arguments(parser, ClusterOptions)


def _interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def main(args: argparse.Namespace | ClusterOptions) -> int:
    try:
        args = args if isinstance(args, ClusterOptions) else ClusterOptions.from_args(args)
        unknown = sorted(set(args.scenario) - set(SCENARIOS))
        if unknown:
            raise ValueError(f"--scenario {', '.join(unknown)}: use {', '.join(sorted(SCENARIOS))}")
        if args.json is not None:
            check_writable(args.json, "--json")
    except ValueError as exc:
        print(f"hswarm cluster: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _interrupt)  # so that every finally (teardown) runs
    try:
        if args.action == "status":
            mine = [n for n in list_namespaces() if re.match(r"^[a-z][a-z0-9]{1,11}-", n)
                    and (args.name is None or n.startswith(args.name + "-"))]
            states = sorted(p.stem for p in STATE_DIR.glob("*.json")) if STATE_DIR.is_dir() \
                else []
            print(json.dumps({"namespaces": mine, "clusters": states}, indent=2))
            return 0
        if args.action == "down":
            if not args.name:
                raise ClusterError("down needs --name (see `hswarm cluster status`)")
            f = STATE_DIR / f"{args.name}.json"
            ns = json.loads(f.read_text())["namespaces"] if f.is_file() else [
                n for n in list_namespaces() if n.startswith(args.name + "-")]
            left = teardown(ns)
            print(f"removed {len(ns) - len(left)} namespaces" + (f"; left {left}" if left
                                                                  else ""))
            return 1 if left else 0
        if args.action == "faults":
            if not args.policy:
                raise ClusterError("faults needs --policy FILE")
            ensure_nft()
            rows = drills(args.policy, list(args.scenario) or list(SCENARIOS), agents=args.agents,
                          steps=args.steps, hosts=args.agent_hosts, realtime=args.realtime,
                          plant_nice=args.plant_nice,
                          out=Path(args.json) if args.json else None)
            return 0 if rows else 1
        if args.action == "scale":
            if not args.policy:
                raise ClusterError("scale needs --policy FILE")
            rows = scaling(args.policy, args.agent_counts, steps=args.steps,
                           hosts=args.agent_hosts, out=Path(args.json) if args.json else None,
                           domain=args.domain, domain_params=dict(args.domain_params))
            return 0 if rows else 1
        c = Cluster(args.name, args.agent_hosts, args.routers)
        if args.action == "up":
            c.up()
            print(f"cluster {c.name} up: {', '.join(c.namespaces)}; routers at "
                  f"{', '.join(router_addr(r) for r in range(args.routers))}; "
                  f"`hswarm cluster down --name {c.name}` removes it")
            return 0
        if not args.policy:
            raise ClusterError("run needs --policy FILE (deploy/cluster/demo trains one)")
        try:
            c.up()
            s = run(c, args.policy, args, planes=False if args.failover else None,
                    workdir=Path(args.workdir) if args.workdir else None,
                    say=lambda m: print(m, flush=True))
        finally:
            left = c.down()
            print(f"cluster {c.name} torn down" + (f"; LEFT {left}" if left else ""),
                  flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(s, indent=2) + "\n")
            print(f"wrote {args.json}")
        lat = s["latency_us"]
        print(f"steps {s['steps']}  terminated {s['terminated']}  agreement {s['agreement']}  "
              f"agent-to-agent {s['agent_to_agent_messages']}  missing bits "
              f"{s['missing_bits']}  deadline steps {s['deadline_steps']}  latency p50 "
              f"{lat['p50']:.0f} p99 {lat['p99']:.0f} us  plant exit {s['plant_exit_code']}")
        return 0 if (not s["terminated"] and s["plant_exit_code"] == 0) else 3
    except (ClusterError, OSError, ValueError) as exc:
        print(f"hswarm cluster: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


# ====================================================================== fault drills, scaling
class Action:
    """A named fault action on the cluster (``label`` goes into the summary's ``faults``)."""

    def __init__(self, label: str, fn) -> None:
        self.label, self.fn = label, fn

    def __call__(self, c: Cluster) -> None:
        self.fn(c)

    def __repr__(self) -> str:
        return self.label


def _all_hosts(fn):
    return lambda c: [fn(c, h) for h in c.hosts]


def _restart_router(r: int):
    def go(c: Cluster) -> None:
        ready = Path(c.started[f"router{r}"][3]).with_suffix(".ready")
        ready.unlink(missing_ok=True)
        c.restart(f"router{r}")
    return go


def _freeze_router(r: int, ms: float):
    """SIGSTOP router ``r`` and SIGCONT it ``ms`` later (a stalled router: its TCP links stay
    open, nothing moves through it)."""
    return lambda c: freeze(c.procs[f"router{r}"].pid, ms)


def _kill(who: str):
    return lambda c: c.kill(who)


#: name -> (routers, faults before the run, (step, action) during it, replicas[, run kwargs]);
#: with two routers every process holds a session to each (planes) unless
#: ``{"planes": False}`` (Zenoh's client failover between two linked routers)
SCENARIOS: dict[str, tuple] = {
    "baseline": (1, [], [], 1),
    "loss-1%": (1, [Action("loss 1% all agent hosts", _all_hosts(lambda c, h: c.loss(h, 1)))],
                [], 1),
    "loss-5%": (1, [Action("loss 5% all agent hosts", _all_hosts(lambda c, h: c.loss(h, 5)))],
                [], 1),
    "relay-0ms": (1, [Action("relay with no delay (the relay's own cost), all agent hosts",
                             lambda c: [c.delay(k, 0) for k in range(len(c.hosts))])], [], 1),
    "delay-1ms": (1, [Action("delay 1 ms each way, all agent hosts",
                             lambda c: [c.delay(k, 1) for k in range(len(c.hosts))])], [], 1),
    "delay-5ms": (1, [Action("delay 5 ms each way, all agent hosts",
                             lambda c: [c.delay(k, 5) for k in range(len(c.hosts))])], [], 1),
    "cut-2s": (1, [], [(1000, Action("cut h0 (4 agents)", lambda c: c.cut(c.hosts[0]))),
                       (1200, Action("heal h0", lambda c: c.heal(c.hosts[0])))], 1),
    "cut-2s-replicas-3": (1, [], [(1000, Action("cut h0 (4 agents)", lambda c: c.cut(c.hosts[0]))),
                                  (1200, Action("heal h0", lambda c: c.heal(c.hosts[0])))], 3),
    "router-restart": (1, [], [(1000, Action("kill router0", lambda c: c.kill("router0"))),
                               (1050, Action("restart router0", _restart_router(0)))], 1),
    "2-routers": (2, [], [], 1),
    "2-routers-kill-r0": (2, [], [(1000, Action("kill router0", _kill("router0"))),
                                  (2000, Action("restart router0", _restart_router(0)))], 1),
    "2-routers-kill-each": (2, [], [(1000, Action("kill router0", _kill("router0"))),
                                    (1200, Action("restart router0", _restart_router(0))),
                                    (2000, Action("kill router1", _kill("router1")))], 1),
    "2-routers-freeze-r0-2s": (2, [], [
        (1000, Action("freeze router0 for 2 s (SIGSTOP)", _freeze_router(0, 2000)))], 1),
    "2-routers-loss-1%": (2, [Action("loss 1% all agent hosts (both planes' links)",
                                     _all_hosts(lambda c, h: c.loss(h, 1)))], [], 1),
    "2-routers-loss-5%": (2, [Action("loss 5% all agent hosts (both planes' links)",
                                     _all_hosts(lambda c, h: c.loss(h, 5)))], [], 1),
    "2-routers-cut-h0-r0": (2, [], [
        (1000, Action("cut h0's link to router0", lambda c: c.cut(c.hosts[0], ["e0"]))),
        (1200, Action("heal h0", lambda c: c.heal(c.hosts[0])))], 1),
    "2-routers-failover-kill-r0": (2, [], [(1000, Action("kill router0", _kill("router0"))),
                                           (2000, Action("restart router0",
                                                         _restart_router(0)))], 1,
                                   {"planes": False}),
}


def load() -> str:
    """The load averages (1, 5, 15 min), as `uptime` shows them."""
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def drill_row(name: str, s: dict) -> dict:
    """One row of the fault table from a run's summary.  ``recovery_s``: from the end of the
    fault (the last action: heal, restart) to the last token of an agent that died during it
    coming back (the observer's clock); 0 when nobody died, ``None`` when someone never came
    back or the run ended (the bicycle fell) before the fault did.  With planes, who died is
    the plant's view (alive on any plane) and a router's own recovery is in
    ``plane_outages_s``."""
    log = s.get("liveliness_log") or []
    faults = s.get("fault_log") or []
    t0 = faults[0]["t"] if faults else None
    t_end = faults[-1]["t"] if faults else None
    planes = s["cluster"].get("planes", False)
    if planes:  # the observer holds one session, so it sees a router's death as everyone's:
        died = sorted(s["deaths"])  # the plant (on every plane) decides who died
    else:
        died = sorted({a for t, k, a in log if k == "DELETE" and t0 is not None and t >= t0})
    # (the log ends when the plant does: the agents' own stop is not in it)
    recovery = 0.0
    if s["terminated"] or (planes and died):  # (with planes: see the plant's events)
        recovery = None
    elif died:
        back = {a: max((t for t, k, x in log if k == "PUT" and x == a and t >= t0),
                       default=None) for a in died}
        if any(v is None for v in back.values()):
            recovery = None
        else:
            recovery = round(max(0.0, max(back.values()) - t_end), 3)
    lat = s["latency_us"]
    bus = s.get("bus") or {}
    return {
        "scenario": name, "routers": s["cluster"]["routers"],
        "planes": s["cluster"].get("planes", False), "faults": s["faults"],
        "realtime": s["realtime"], "replicas": s["replicas"],
        "stayed_up": (not s["terminated"]) and s["steps"] == s.get("steps_asked", s["steps"]),
        "steps": s["steps"], "p50_us": lat["p50"], "p99_us": lat["p99"], "max_us": lat["max"],
        "deadline_steps": s["deadline_steps"], "missing_bits": s["missing_bits"],
        "overrun_periods": s.get("overrun_periods"), "late_bits": s["late_bits"],
        "agents_died": died, "deaths": sum(s["deaths"].values()),
        "rejoins": sum(s["rejoins"].values()), "recovery_s": recovery,
        "agreement": s["agreement"], "agent_to_agent": s["agent_to_agent_messages"],
        "plant_cpu_us_per_step": s["plant_cpu_us_per_step"],
        "duplicates_discarded": bus.get("duplicates"),
        "plane_outages_s": plane_outages(bus.get("events") or []),
    }


def plane_outages(events: list[dict]) -> list[dict]:
    """Each plane's outages as the plant's bus saw them: from losing all its tokens to its
    first token again (``back_after_s`` ``None``: not back before the run ended)."""
    out, lost = [], {}
    for e in events:
        if e["event"] == "lost all tokens":
            lost[e["plane"]] = e["t"]
        elif e["event"] == "first token" and e["plane"] in lost:
            t0 = lost.pop(e["plane"])
            out.append({"plane": e["plane"], "at_s": t0, "back_after_s": round(e["t"] - t0, 3)})
    out += [{"plane": p, "at_s": t0, "back_after_s": None} for p, t0 in lost.items()]
    return out


def _scale_row(summaries: list[dict], hosts: int, before: str) -> dict:
    """One scaling row from the summaries of swarms run at once (one, or several)."""
    s = summaries[0]
    n = sum(x["agents"] for x in summaries)
    reps = [r for x in summaries for r in x["agent_reports"].values()]
    loop = [r["loop_cpu_us_per_state"] for r in reps if "loop_cpu_us_per_state" in r]
    rcpu = max(sum(v for v in x["router_cpu_s"].values() if v is not None) for x in summaries)
    lat = s["latency_us"]
    return {"agents": n, "swarms": len(summaries), "hosts": hosts, "steps": s["steps"],
            "stayed_up": not any(x["terminated"] for x in summaries),
            "p50_us": lat["p50"], "p90_us": lat["p90"], "p99_us": lat["p99"],
            "step_p50_us": s["step_us"]["p50"],
            "plant_cpu_us_per_step": s["plant_cpu_us_per_step"],
            "router_cpu_us_per_step": round(rcpu / max(1, s["steps"]) * 1e6, 1),
            "agent_loop_cpu_us_per_state": round(sum(loop) / len(loop), 1) if loop else None,
            "msgs_per_step": sum(x["messages"]["per_step"] for x in summaries),
            "missing_bits": sum(x["missing_bits"] for x in summaries),
            "deadline_steps": max(x["deadline_steps"] for x in summaries),
            "agreement": min(x["agreement"] for x in summaries),
            "agent_to_agent": sum(x["agent_to_agent_messages"] for x in summaries),
            "load_before": before, "load_after": load()}


def scaling(policy: str, counts: list[int], *, steps: int = 2000, hosts: int = 4,
            out: Path | None = None, say=print, domain: str = "bicycle",
            domain_params: dict | None = None) -> list[dict]:
    """Latency, plant and router CPU per step against the number of agents (and hosts):
    one fresh cluster per count, not ``--realtime`` (the plant waits for every bit).  A count
    above the policy's dimensions d runs count/d swarms of d agents at once through the one
    router (each with its own plant): the latency and plant CPU are then per swarm, the router
    CPU per step is the router's whole."""
    rows = []
    d = load_policy(policy).d
    for n in counts:
        before = load()
        with Cluster(agent_hosts=min(n, hosts)) as c:
            if n <= d:  # episodes restart: a short test length must not end the measurement
                summaries = [run(c, policy, agents=n, steps=steps, domain=domain,
                                 domain_params=domain_params, plant_args=["--restart"])]
            else:
                if n % d:
                    raise ClusterError(f"--counts {n}: above {d} agents use multiples of {d}")
                summaries = run_swarms(c, policy, ["demo", *[f"demo{k}" for k in
                                                               range(2, n // d + 1)]],
                                       agents=d, steps=steps)
        row = _scale_row(summaries, min(n, hosts), before)
        row["domain"] = domain if not domain_params else f"{domain} {domain_params}"
        rows.append(row)
        say(json.dumps(row))
        if out is not None:
            out.write_text(json.dumps(rows, indent=2) + "\n")
    return rows


def drills(policy: str, names: list[str], *, agents: int = 16, steps: int = 3000,
           hosts: int = 4, realtime: bool = False, plant_nice: int = 0,
           out: Path | None = None, say=print) -> list[dict]:
    """Run each scenario on a fresh cluster and return the table's rows."""
    rows = []
    for name in names:
        routers, pre, during, replicas, *kw = SCENARIOS[name]
        before = load()
        c = Cluster(agent_hosts=hosts, routers=routers)
        try:
            c.up()
            for a in pre:
                a(c)
            s = run(c, policy, agents=agents, steps=steps, realtime=realtime, faults=during,
                    replicas=replicas, observe=True, plant_nice=plant_nice, **(kw[0] if kw
                                                                               else {}))
        except ClusterError as exc:  # the plant crashed: a row that says so
            s = None
            err = " ".join(str(exc).split())[-600:]
        finally:
            c.down()
        if s is None:
            row = {"scenario": name, "routers": routers, "stayed_up": False, "error": err,
                   "faults": []}
            rows.append(row)
            say(json.dumps(row))
            continue
        s["steps_asked"] = steps
        row = drill_row(name, s)
        row["plant_nice"] = plant_nice
        row["faults"] = [a.label for a in pre] + row["faults"]
        # faults placed by the clock that the run never reached (it ended or fell first): a
        # row that stayed up without them proves nothing about them
        row["faults_not_applied"] = [a.label for _, a in during][len(s["fault_log"]):]
        row["load_before"], row["load_after"] = before, load()
        rows.append(row)
        say(json.dumps(row))
        if out is not None:
            out.write_text(json.dumps(rows, indent=2) + "\n")
    return rows
