"""The orchestrator: start one process per decider, run the plant here, stop, report, count.

:func:`run` is the one orchestrator of every coordination mode (``h``, ``sequential``,
``central``; docs/coordination.md): it hosts the plant (:class:`agents.plant.Plant`, on the
env or replaying recorded states), starts the deciders with ``subprocess`` (a fresh interpreter:
a process forked after ``zenoh.open`` hangs; argv per mode from :func:`commands`), waits for
their liveliness, runs, stops every child on exit or Ctrl-C (SIGTERM, then SIGKILL after a grace
period) and merges their exit reports into the summary.  ``hswarm run`` (in
:mod:`hswarm.lab.run`, which trains a policy when none is given) and the benchmarks call it.

``agent_to_agent_messages`` is measured from what the agents themselves received: every agent
reports on exit its received messages by key and the steps of the states it received; a
message on any key other than the state and policy keys counts, and so does every state that
was not the plant's -- invalid, a second one of a step, or one of a step the plant never
published (:func:`count_agent_to_agent`: by step, never netted against missed states).  An
agent without a report (killed with SIGKILL, or an incarnation a fault killed) is listed in
``agent_to_agent_unknown``, and the table calls the count a lower bound.  The plant's audit
subscriber on ``hswarm/<swarm>/**`` separately counts state messages it did not publish
(``foreign_state``) and traffic on unexpected keys.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agents import deciders, session, wire
from agents.plant import (
    Plant,
    PlantError,
    add_run_arguments,
    check_outputs,
    close_plant,
    parse_groups,
    progress_line,
    replicas_for,
    report_summary,
    swap_lead_steps,
)
from agents.process import REPORT_PREFIX
from hswarm.artifact import PolicyError, load_policy, policy_kind
from hswarm.ensemble import EnsemblePolicy

log = logging.getLogger("hswarm.run")

MODES = deciders.MODES

#: In ``--cfg`` values this placeholder becomes ``plant`` for the plant and the agent's name for
#: each agent, so one command line gives every process its own user name on a secure router.
WHO = "{who}"

#: Child processes must not start BLAS thread pools on a 2-core machine running 17 processes.
CHILD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class LaunchError(RuntimeError):
    """An agent process failed to start or died before joining (message has its output)."""


# ====================================================================== argv per mode
def agent_command(
    swarm: str,
    agent: str,
    dims,
    zenoh_args: list[str],
    policy_id: str | None = None,
    report: str | None = None,
    policy_file: str | None = None,
    decider: str = "h",
    copies=None,
) -> list[str]:
    """The argv of one decision process (``python -m hswarm.cli agent ...``); ``copies``: the
    copy index of each of ``dims`` (an ensemble's member for each)."""
    cmd = [sys.executable, "-m", "hswarm.cli", "agent", "--swarm", swarm, "--agent", agent]
    cmd += ["--dims", wire.format_dims(dims)]
    if copies is not None:
        cmd += ["--copies", ",".join(str(int(c)) for c in copies)]
    if decider != "h":
        cmd += ["--decider", decider]
    if policy_id:
        cmd += ["--policy-id", policy_id]
    if policy_file:
        cmd += ["--policy", policy_file]
    if report:
        cmd += ["--report", report]
    return cmd + ["--exit-with-parent", *zenoh_args]


def commands(mode: str, swarm: str, groups: dict[str, tuple[int, ...]], zenoh_args: list[str],
             workdir: Path, policy_id: str | None, d: int, *, echo: bool = False,
             extra: list[str] | None = None,
             copies: dict[str, tuple[int, ...]] | None = None) -> dict[str, list[str]]:
    """Process name -> argv of every decider of ``mode`` (``echo``: the transport floor;
    ``copies``: each agent's copy indices, for an ensemble)."""
    report = {a: str(workdir / f"{a}.json") for a in [*groups, deciders.CENTRAL]}

    def zargs(who: str) -> list[str]:
        return [a.replace(WHO, who) for a in zenoh_args]

    extra = list(extra or [])
    if mode == "central":
        names = list(groups)
        return {deciders.CENTRAL: [
            sys.executable, "-m", "hswarm.cli", "agent", "--decider", "central", "--swarm",
            swarm, "--names", ",".join(names),
            "--groups", ";".join(wire.format_dims(groups[a]) for a in names),
            *(["--policy-id", policy_id] if policy_id else []),
            "--report", report[deciders.CENTRAL], "--exit-with-parent",
            *zargs(deciders.CENTRAL), *extra]}
    if mode == "h":
        kind = "echo" if echo else "h"
        return {a: agent_command(swarm, a, g, zargs(a), policy_id, report[a], decider=kind,
                                 copies=None if copies is None else copies[a])
                + extra for a, g in groups.items()}
    # sequential: link k listens on its own port, link k+1 connects to it (gossip off: exactly
    # the chain links, no mesh; a Zenoh peer does not route, so the plant cannot relay)
    order = deciders.chain_order(groups, d)
    ports = [session.free_port() for _ in order]
    out = {}
    for k, a in enumerate(order):
        cmd = agent_command(swarm, a, groups[a], zargs(a), policy_id, report[a], decider="chain")
        cmd += ["--listen", f"tcp/127.0.0.1:{ports[k]}", "--cfg",
                "scouting/gossip/enabled:false"]
        if k > 0:
            cmd += ["--prev", order[k - 1], "--connect", f"tcp/127.0.0.1:{ports[k - 1]}"]
        if k + 1 < len(order):
            cmd += ["--next", order[k + 1]]
        out[a] = cmd + extra
    return out


def start(cmds: dict[str, list[str]], workdir: Path, log_suffix: str = "",
          env_extra: dict[str, str] | None = None) -> dict[str, subprocess.Popen]:
    """Start every process (``env_extra`` added to their environment, e.g. the run's secret);
    stdout/stderr go to ``workdir/<name><log_suffix>.log``."""
    env = dict(os.environ, **CHILD_ENV, **(env_extra or {}))
    procs: dict[str, subprocess.Popen] = {}
    for name, cmd in cmds.items():
        with open(workdir / f"{name}{log_suffix}.log", "wb") as out:
            procs[name] = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, env=env)
    return procs


def stop_agents(procs: dict[str, subprocess.Popen], grace: float = 5.0) -> dict[str, int]:
    """SIGTERM every child, wait up to ``grace`` s, SIGKILL the rest; return exit codes."""
    for p in procs.values():
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
    end = time.monotonic() + grace
    codes = {}
    for a, p in procs.items():
        try:
            codes[a] = p.wait(timeout=max(0.05, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            codes[a] = p.wait(timeout=5)
    return codes


# ====================================================================== reports
def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no output)"


def report_from_log(text: str) -> dict | None:
    """The agent report line of an agent's output, if any."""
    for line in reversed(text.splitlines()):
        if line.startswith(REPORT_PREFIX):
            with contextlib.suppress(ValueError):
                return json.loads(line[len(REPORT_PREFIX) :])
    return None


def read_reports(workdir: str | Path, agents) -> dict[str, dict]:
    """The exit reports of the agents: the ``<agent>.json`` each wrote, else the report line of
    its log (an agent killed with SIGKILL writes no file); agents with neither are absent."""
    out = {}
    for a in agents:
        f = Path(workdir) / f"{a}.json"
        if f.is_file():
            with contextlib.suppress(ValueError):
                out[a] = json.loads(f.read_text())
        if a not in out:
            r = report_from_log(_tail(Path(workdir) / f"{a}.log", 5))
            if r is not None:
                out[a] = r
    return out


def count_agent_to_agent(reports: dict[str, dict], swarm: str, states_sent: int,
                         expected: list[str] | None = None) -> tuple[int, list[str]]:
    """``(count, unknown)``: the messages the agents received from anyone but the plant, and the
    agents whose receipts are not known.

    Counted by key and by step, never netted: every message on a key other than the state and
    policy keys; every state the agent dropped as not the plant's (malformed, another swarm or
    policy, refused by its decider: ``state_steps.foreign``); every second state of a step
    (``state_steps.repeated`` -- the plant publishes each step once) and every state of a step
    the plant never published (outside ``[0, states_sent)``).  An agent that missed some of
    the plant's states does not hide as many forged ones.  ``unknown``: agents of ``expected``
    without an exit report (e.g. SIGKILLed) or whose report has no per-step record (the echo
    floor, truncated ranges)."""
    plant_keys = (wire.state_key(swarm), wire.policy_key(swarm), wire.swap_key(swarm))
    total, unknown = 0, sorted(set(expected or ()) - set(reports))
    for a, r in reports.items():
        got = r.get("received", {})
        total += sum(int(n) for k, n in got.items() if k not in plant_keys)
        steps = r.get("state_steps")
        if not isinstance(steps, dict) or steps.get("ranges_truncated"):
            unknown.append(a)
            continue
        total += sum(int(steps.get(c, 0)) for c in ("foreign", "repeated", "beyond"))
        for lo, hi in steps.get("ranges", []):  # steps the plant never published
            total += max(0, int(hi) - max(int(lo), int(states_sent)) + 1)
    return total, sorted(set(unknown))


def zenoh_args_for_agents(zenoh_config: str | None, cfg: list[str] | None,
                          connect: list[str] | None, endpoint: str | None,
                          planes: list[str] | None = None) -> list[str]:
    """The Zenoh options the agent processes get (same file; connect to the plant, or to every
    plane)."""
    out: list[str] = []
    if zenoh_config:
        out += ["--zenoh-config", zenoh_config]
    for c in cfg or []:
        out += ["--cfg", c]
    if planes:
        for p in planes:
            out += ["--plane", p]
        return out
    for c in connect or ([endpoint] if endpoint else []):
        out += ["--connect", c]
    return out


def start_routers(cmds: dict[str, list[str]], workdir: Path,
                  env_extra: dict[str, str] | None = None, timeout: float = 30.0
                  ) -> dict[str, subprocess.Popen]:
    """Start ``hswarm router`` processes (argv with ``--ready-file``) and wait until each has
    written its ready file; :class:`LaunchError` with its output if one exits or times out."""
    procs = start(cmds, workdir, env_extra=env_extra)
    end = time.monotonic() + timeout
    for name, cmd in cmds.items():
        ready = Path(cmd[cmd.index("--ready-file") + 1])
        while not ready.exists():
            if procs[name].poll() is not None or time.monotonic() > end:
                stop_agents(procs)
                raise LaunchError(f"{name} did not start (exit {procs[name].poll()}):\n"
                                  + _tail(workdir / f"{name}.log"))
            time.sleep(0.02)
    return procs


# ====================================================================== faults
@dataclass(frozen=True)
class Fault:
    """One injected fault.  At a step: ``kill:AGENT@STEP`` (SIGKILL), ``restart:AGENT@STEP``
    (start the same agent again), ``freeze:AGENT@STEP+MS`` (SIGSTOP, SIGCONT ``MS`` ms later).
    For the whole run: ``drop:AGENT:P`` (the agent skips each publication with probability
    ``P``), ``delay:AGENT:MS`` (it holds each answer ``MS`` ms), ``flip:P`` (the plant flips each
    received bit with probability ``P`` before decoding, standing in for wrong bits)."""

    kind: str
    agent: str
    step: int = 0
    ms: float = 0.0
    p: float = 0.0

    def __str__(self) -> str:
        if self.kind == "flip":
            return f"flip:{self.p:g}"
        if self.kind == "drop":
            return f"drop:{self.agent}:{self.p:g}"
        if self.kind == "delay":
            return f"delay:{self.agent}:{self.ms:g}"
        return f"{self.kind}:{self.agent}@{self.step}" + (f"+{self.ms:g}" if self.ms else "")

    @property
    def at_step(self) -> bool:
        """Applied by the launcher at a step (else configured for the whole run)."""
        return self.kind in STEP_FAULTS


STEP_FAULTS = ("kill", "restart", "freeze")
FAULT_KINDS = (*STEP_FAULTS, "drop", "delay", "flip")
_FAULT_HELP = ("use kill:AGENT@STEP, restart:AGENT@STEP, freeze:AGENT@STEP+MS, drop:AGENT:P, "
               "delay:AGENT:MS or flip:P (e.g. kill:agent_0@1000, drop:agent_3:0.1)")


def parse_fault(spec: str) -> Fault:
    """A :class:`Fault` from its ``--fault`` text (``ValueError`` naming the forms)."""
    kind, sep, rest = str(spec).partition(":")
    try:
        if kind not in FAULT_KINDS or not sep:
            raise ValueError
        if kind == "flip":
            f = Fault("flip", "", p=float(rest))
            ok = 0 <= f.p <= 1
        elif kind in ("drop", "delay"):
            agent, colon, value = rest.partition(":")
            wire.check_name(agent, "agent")
            f = (Fault(kind, agent, p=float(value)) if kind == "drop"
                 else Fault(kind, agent, ms=float(value)))
            ok = bool(colon) and (0 <= f.p <= 1 if kind == "drop" else 0 < f.ms <= 60_000)
        else:
            agent, at, when = rest.partition("@")
            step, plus, ms = when.partition("+")
            wire.check_name(agent, "agent")
            f = Fault(kind, agent, int(step), float(ms) if plus else 0.0)
            ok = bool(at) and f.step >= 0 and (kind == "freeze") == (f.ms > 0) and f.ms >= 0
        if not ok:
            raise ValueError
    except ValueError:
        raise ValueError(f"--fault {spec!r} is invalid: {_FAULT_HELP}") from None
    return f


class FaultPlan:
    """Applies faults at their steps from the plant's ``on_step`` hook and records them."""

    def __init__(self, faults: list[Fault], cmds: dict[str, list[str]], workdir: Path,
                 env_extra: dict[str, str] | None = None,
                 others: dict[str, subprocess.Popen] | None = None):
        """``others``: processes that are not deciders (the routers of ``hswarm run
        --routers``), killed, frozen and restarted by name like agents; their argv in ``cmds``."""
        self.pending = sorted((f for f in faults if f.at_step), key=lambda f: f.step)
        self.cmds, self.workdir, self.env_extra = cmds, workdir, env_extra
        self.others = others if others is not None else {}
        # the run-wide ones are in the processes' argv (drop, delay) or the plant (flip)
        self.applied: list[dict] = [{"fault": str(f), "step": 0} for f in faults
                                    if not f.at_step]
        self._timers: list[threading.Timer] = []
        self.killed: set[str] = set()  # agents a kill or restart took a process from

    def __call__(self, plant: Plant, procs: dict[str, subprocess.Popen]) -> None:
        while self.pending and plant.steps >= self.pending[0].step:
            f = self.pending.pop(0)
            pool = procs if f.agent in procs else self.others
            p = pool.get(f.agent)
            note = {"fault": str(f), "step": plant.steps}
            if p is None:
                note["error"] = f"no process {f.agent}"
            elif f.kind == "kill":
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
                p.wait(timeout=10)
            elif f.kind == "freeze":
                self._timers.append(freeze(p.pid, f.ms))
            else:  # restart: a fresh process with the same argv, after the old one is gone
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
                p.wait(timeout=10)
                pool.update(start({f.agent: self.cmds[f.agent]}, self.workdir,
                                  log_suffix=f".restart{len(self.applied)}",
                                  env_extra=self.env_extra))
            if f.kind in ("kill", "restart") and p is not None and pool is procs:
                self.killed.add(f.agent)
            self.applied.append(note)
            if plant.fault_step is None:
                plant.fault_step = plant.steps

    def close(self) -> None:
        for timer in self._timers:  # thaw anything still frozen, so it can be stopped
            timer.cancel()
            timer.function(*timer.args)


def _resume(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGCONT)


def freeze(pid: int, ms: float) -> threading.Timer:
    """SIGSTOP ``pid`` now and SIGCONT it ``ms`` later (a daemon timer, returned: cancel it and
    call its function to thaw early); a process gone meanwhile is no error."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGSTOP)
    timer = threading.Timer(ms / 1e3, _resume, (pid,))
    timer.daemon = True
    timer.start()
    return timer


# ====================================================================== the orchestrator
def check_endpoints(routers: int, planes: list[str] | None, listen: list[str] | None,
                    connect: list[str] | None) -> None:
    """``--routers`` and ``--plane`` against the other endpoint options (``ValueError``, or
    :class:`session.ConfigError` from :func:`session.check_planes`)."""
    if not 0 <= routers <= 4:
        raise ValueError(f"--routers {routers}: use 0 (the plant listens) to 4")
    if routers and (planes or listen or connect):
        raise ValueError("--routers starts the routers and sets every endpoint: drop "
                         "--plane/--listen/--connect")
    session.check_planes(planes, listen, connect)


def check_fault_steps(faults: list[Fault] | None, n_steps: int) -> None:
    """Every fault applied at a step falls inside the run's ``n_steps`` (``ValueError``)."""
    for f in faults or []:
        if f.at_step and not f.step < n_steps:
            raise ValueError(f"--fault {f} is at step {f.step}, but the run has {n_steps} steps "
                             f"(0..{n_steps - 1}): move it or raise --steps")


def check_swap_at(swap_at: int | None, n_steps: int, lead: int) -> None:
    """``--swap-at`` leaves the swap its announcement lead (``lead`` steps,
    :attr:`Plant.swap_lead`) and takes effect before the run's last step (``ValueError``)."""
    if swap_at is not None and not lead < int(swap_at) < n_steps:
        raise ValueError(f"--swap-at {swap_at} is outside {lead + 1}..{n_steps - 1}: a swap is "
                         f"announced {lead} steps ahead and must take effect before the run "
                         f"ends at step {n_steps}: pick a step in that range (or raise --steps)")


def check_steps(domain: str, steps: int | None, faults: list[Fault] | None,
                swap_at: int | None, domain_params: dict | None = None) -> None:
    """``--steps``, the fault steps and ``--swap-at`` against the domain's run (its test length
    when ``steps`` is not given, its control period for the swap's lead), before anything
    starts or trains (``ValueError``)."""
    import envs  # the domain's clock and test length (no env, no Zenoh)

    if steps is not None and steps < 1:
        raise ValueError(f"--steps {steps} is invalid: need at least 1")
    dom = envs.domain(domain, **(domain_params or {}))
    n_steps = int(steps or dom.test_max_steps)
    check_fault_steps(faults, n_steps)
    check_swap_at(swap_at, n_steps, swap_lead_steps(dom.dt))


def check_mode(mode: str, zenoh_config: str | None, connect: list[str] | None,
               replicas: int = 1) -> None:
    """What the coordination modes other than ``h`` do not support (``ValueError``)."""
    if replicas != 1 and mode != "h":
        raise ValueError(f"--replicas is for --coordination h (got {mode})")
    if mode != "h" and (zenoh_config or connect):
        raise ValueError(
            f"--coordination {mode} runs on the embedded loopback star only: drop "
            "--zenoh-config/--connect (or use --coordination h)"
        )


def run(
    mode: str,
    domain: str,
    policy,
    groups=None,
    *,
    steps: int | None = None,
    swarm: str = "demo",
    deadline_ms: float = 50.0,
    realtime: bool = False,
    seed: int = 0,
    wait_timeout: float = 60.0,
    zenoh_config: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    cfg: list[str] | None = None,
    progress: Callable[[Plant], None] | None = None,
    every: int = 500,
    workdir: str | Path | None = None,
    on_step: Callable | None = None,
    warmup: int = 0,
    agent_args: list[str] | None = None,
    echo: bool = False,
    restart: bool = False,
    chunk_bytes: int = wire.CHUNK_BYTES,
    states=None,
    replicas: int = 1,
    gather: str = "all",
    fallback: str = "hold",
    faults: list[Fault] | None = None,
    swap: tuple[object, int] | None = None,
    record: str | os.PathLike | None = None,
    explore: float = 0.0,
    auth: bool | None = None,
    say: Callable[[str], None] | None = None,
    planes: list[str] | None = None,
    routers: int = 0,
    domain_params: dict | None = None,
) -> dict:
    """Run a whole swarm of ``mode`` (plant here, deciders as processes); return the summary.

    ``states``: the plant replays them instead of stepping the env; ``echo``: ``h`` agents
    answer with fixed bits (the transport floor); ``agent_args``: extra argv for every decider.
    ``on_step(plant, procs)`` is called after every step (tests kill, restart and inject there);
    returning ``False`` ends the run; ``procs`` maps names to processes: replace an entry to have
    a restarted agent stopped at the end too.  The summary adds ``coordination``,
    ``processes``, ``agent_reports``, ``agent_exit_codes``, ``agent_to_agent_messages``,
    ``agents_without_report``, ``startup_s``, ``faults`` (as applied), ``interrupted`` and
    ``output_errors`` (``record`` could not be written after the run: exit status 4).
    ``record``: save every transition as applied (:meth:`Plant.samples`) to this ``.npz``
    (also when interrupted); ``explore``: the agents' ε (``hswarm agent --explore``).
    ``swap``: ``(policy, step)`` -- a live swap to ``policy`` active from ``step`` (announced
    about a second of steps before; ``policy_switches`` in the summary, with each agent's fetch
    time).  ``replicas``: copies of every dimension (``h`` only); ``faults``: :class:`Fault` s
    applied at their steps (``agreement_after_faults`` counts from the first).  ``auth``
    (default: on the embedded loopback star, unless ``cfg`` sets authentication itself): a
    per-run secret — every process of the run authenticates with it (Zenoh user/password) and
    requires it of its peers, so another local process cannot join; the children get it through
    their environment, never their command line.  The summary says which (``authentication``).
    ``planes``: redundant planes (``--plane``; :mod:`agents.bus`), one session per endpoint in
    every process; ``routers``: start that many ``hswarm router`` processes on loopback
    (``router0`` ...; faults can kill, freeze and restart them by name) with every process their
    client -- two or more are redundant planes, so a router's loss changes only counters.
    ``domain_params``: the env's parameters (``--set n=8``), as the policy was trained with.
    """
    deciders.check_policy(policy, mode)
    check_mode(mode, zenoh_config, connect or planes or (["router"] if routers else None),
               replicas)
    check_endpoints(routers, planes, listen, connect)
    check_outputs({"--record": record})
    own_auth = any("transport/auth" in c for c in cfg or [])
    if auth is None:  # our own star or routers: a per-run secret; someone else's: their config
        auth = not (zenoh_config or connect or planes or own_auth)
    router_eps = [f"tcp/127.0.0.1:{session.free_port()}" for _ in range(routers)]
    if routers:  # every process is a client of every router
        cfg = [*(cfg or []), 'mode:"client"']
        if routers == 1:
            connect = router_eps
        else:
            planes = router_eps
    endpoint = None
    if not zenoh_config and not listen and not connect and not planes:
        endpoint = f"tcp/127.0.0.1:{session.free_port()}"
        listen = [endpoint]
    elif listen:
        endpoint = listen[0].replace("0.0.0.0", "127.0.0.1")
    if mode != "h" and not (endpoint or "").startswith("tcp/127.0.0.1:"):
        raise ValueError(f"--listen {endpoint}: coordination runs use tcp/127.0.0.1:PORT")
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix=f"hswarm-{mode}-")
        workdir = tmp.name
    workdir = Path(workdir)
    plant_cfg = [c.replace(WHO, "plant") for c in cfg or []]
    env_extra: dict[str, str] = {}
    users: Path | None = None
    if auth:  # a per-run secret: nobody without it can join this run's Zenoh sessions
        secret = secrets.token_urlsafe(24)
        users = workdir / f".zenoh-users-{os.getpid()}"
        fd = os.open(users, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(f"{session.RUN_USER}:{secret}\n")
        plant_cfg += session.run_secret_cfg(session.RUN_USER, secret, str(users))
        env_extra = {session.SECRET_ENV: secret, session.DICTIONARY_ENV: str(users)}
    if planes:
        confs = session.plane_configs("plant", list(planes), zenoh_config, plant_cfg)
    else:
        confs = [session.make_config("plant", zenoh_config, listen, connect, plant_cfg)]
        if endpoint is None:
            eps = session.endpoints(confs[0], "listen")
            endpoint = eps[0].replace("0.0.0.0", "127.0.0.1") if eps else None
    router_cmds = {f"router{r}": [sys.executable, "-m", "hswarm.cli", "router", "--listen", ep,
                                  "--ready-file", str(workdir / f"router{r}.ready"),
                                  "--exit-with-parent"]
                   for r, ep in enumerate(router_eps)}
    router_procs: dict[str, subprocess.Popen] = {}
    try:
        if router_cmds:
            router_procs = start_routers(router_cmds, workdir, env_extra)
        z = session.open_bus(confs)
    except (session.ConfigError, LaunchError):
        stop_agents(router_procs)
        if users is not None:
            users.unlink(missing_ok=True)
        if tmp is not None:
            tmp.cleanup()
        raise
    plant: Plant | None = None
    procs: dict[str, subprocess.Popen] = {}
    plan: FaultPlan | None = None
    summary, interrupted, codes = None, False, {}
    output_errors: list[str] = []  # outputs that could not be written after the run
    try:
        plant = Plant(z, swarm, domain, policy, groups, deadline_ms=deadline_ms,
                      realtime=realtime, seed=seed, warmup=warmup, chunk_bytes=chunk_bytes,
                      states=states, replicas=replicas, gather=gather,
                      fallback=fallback, record=record is not None,
                      domain_params=domain_params)
        if mode == "sequential":
            deciders.chain_order(plant.groups, policy.d)
        n_steps = int(steps or plant.domain.test_max_steps)
        check_fault_steps(faults, n_steps)
        check_swap_at(None if swap is None else swap[1], n_steps, plant.swap_lead)
        cmds = commands(mode, swarm, plant.groups,
                        zenoh_args_for_agents(zenoh_config, cfg, connect, endpoint, planes),
                        workdir,
                        plant.policy_id, policy.d, echo=echo,
                        extra=[*(agent_args or []),
                               *(["--explore", f"{explore:g}"] if explore else []),
                               *(["--seed", str(int(seed))]
                                 if (explore or faults) and mode != "sequential" else [])],
                        copies=plant.copies if plant.policy_kind == "h-ensemble" else None)
        unknown = sorted({f.agent for f in faults or [] if f.agent} - set(cmds)
                         - set(router_cmds))
        if unknown:
            raise ValueError(f"--fault names {unknown}, which this run does not start: the "
                             f"processes are {sorted([*cmds, *router_cmds])}")
        bad = sorted({str(f) for f in faults or [] if f.agent in router_cmds
                      and not f.at_step})
        if bad:
            raise ValueError(f"--fault {', '.join(bad)}: a router can be killed, frozen or "
                             "restarted at a step, not given drop or delay")
        for f in faults or []:
            if f.kind == "drop":
                cmds[f.agent] += ["--drop", f"{f.p:g}"]
            elif f.kind == "delay":
                cmds[f.agent] += ["--delay-ms", f"{f.ms:g}"]
            elif f.kind == "flip":
                plant.flip_p = f.p
            if not f.at_step:
                plant.fault_step = 0
        plan = FaultPlan(list(faults or []), {**cmds, **router_cmds}, workdir, env_extra,
                         others=router_procs)
        if swap is not None:
            new_policy, swap_step = swap
            announce_at = max(1, int(swap_step) - plant.swap_lead)
            swap_hook = on_step

            def on_step(plant, procs):  # noqa: F811 (the swap first, then the caller's)
                if plant.steps == announce_at:
                    plant.swap(new_policy, at_step=int(swap_step))
                return None if swap_hook is None else swap_hook(plant, procs)
        procs = start(cmds, workdir, env_extra=env_extra)
        plant.procs = procs  # for on_step hooks
        if faults:
            user_hook = on_step

            def on_step(plant, procs):  # noqa: F811 (the faults first, then the caller's)
                plan(plant, procs)
                return None if user_hook is None else user_hook(plant, procs)
        if say is not None:
            say(f"swarm {swarm!r}: {len(procs)} {mode} processes for {len(plant.agents)} agents"
                f" of {plant.domain.name}, groups "
                f"{[wire.format_dims(g) for g in plant.groups.values()]}; waiting for them to "
                "join")

        def exited(missing: list[str]) -> None:  # noqa: ARG001
            for name, p in procs.items():
                if p.poll() is not None:
                    raise LaunchError(f"{name} exited with code {p.returncode} before joining:\n"
                                      + _tail(workdir / f"{name}.log"))

        t_wait = time.monotonic()
        plant.wait_for_agents(wait_timeout, check=exited)
        startup = time.monotonic() - t_wait
        if say is not None:
            say(f"all {len(plant.agents)} agents joined in {startup:.1f} s (each process "
                f"fetched policy {plant.policy_id[:12]} over the bus); running {n_steps} steps")
        summary = plant.run(n_steps, progress, every, restart=restart, on_step=on_step,
                            procs=procs)
        summary["startup_s"] = round(startup, 3)
    except KeyboardInterrupt:
        interrupted = True
        summary = plant.summary() if plant is not None else None
    finally:
        if record is not None and plant is not None:  # nothing recorded is lost
            rec = plant.samples()
            try:
                saved = rec.save(record)
                if say is not None:
                    say(f"recorded {len(rec)} transitions to {saved}")
            except OSError as exc:  # e.g. the directory removed during the run
                output_errors.append(f"--record {record}: could not write the {len(rec)} "
                                     f"transitions ({exc.strerror or exc})")
        if plan is not None:
            plan.close()
        codes = stop_agents(procs) if procs else {}
        close_plant(plant, z)
        router_codes = stop_agents(router_procs) if router_procs else {}
        if users is not None:  # the secret does not outlive the run
            users.unlink(missing_ok=True)
        reports = read_reports(workdir, procs)
        if tmp is not None:
            tmp.cleanup()
    if summary is None:
        raise KeyboardInterrupt
    a2a, a2a_unknown = count_agent_to_agent(reports, swarm, summary["messages"]["state"],
                                            list(procs))
    if plan is not None:  # a killed incarnation's receipts are lost
        a2a_unknown = sorted(set(a2a_unknown) | plan.killed)
    for sw in summary.get("policy_switches", []):  # each agent's own fetch, from its report
        fetched = {a: e for a, r in reports.items() for e in r.get("swaps", [])
                   if e.get("policy_id") == sw["policy_id"] and "fetch_s" in e}
        sw["agents_switched"] = len(fetched)
        # an incarnation started after the swap (a restart) fetched the new policy at its start
        sw["agents_started_on_it"] = sorted(a for a, r in reports.items() if a not in fetched
                                            and r.get("policy_id") == sw["policy_id"])
        sw["agents_not_switched"] = sorted(set(reports) - set(fetched)
                                           - set(sw["agents_started_on_it"]))
        sw["slowest_fetch_s"] = max((e["fetch_s"] for e in fetched.values()), default=None)
    summary.update(
        coordination=mode,
        processes=len(procs),
        agent_reports=reports,
        agent_exit_codes=codes,
        agents_without_report=sorted(set(procs) - set(reports)),
        agent_to_agent_messages=a2a,
        agent_to_agent_unknown=a2a_unknown,
        faults=plan.applied if plan is not None else [],
        routers={"started": len(router_cmds), "endpoints": router_eps,
                 "exit_codes": router_codes} if router_cmds else None,
        authentication=("per-run secret" if auth else
                        "from the configuration" if (own_auth or zenoh_config) else "none"),
        interrupted=interrupted,
        output_errors=output_errors,
    )
    return summary


def run_swarm(domain: str, policy, groups=None, **kw) -> dict:
    """:func:`run` in ``h`` mode (every agent decides its own dimensions at once)."""
    return run("h", domain, policy, groups, **kw)


# ====================================================================== CLI (hswarm run)
def _interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``hswarm run`` that concern the runtime (training options are added by
    :mod:`hswarm.lab.run`)."""
    parser.add_argument("domain", help="domain name: bicycle, pendulum, double_integrator")
    parser.add_argument(
        "--policy", metavar="FILE", action="append",
        help="use this policy instead of training; repeated (K files of H policies of one "
        "feature map): their ensemble, one member per copy of every dimension (--replicas K)")
    parser.add_argument(
        "--ensemble", type=int, metavar="K",
        help="train K H-ALP policies on bootstrap resamples of the same samples (method "
        "h-alp-ensK, 2..9) and let copy r of every dimension be decided by member r: the "
        "plant's soft vote is the ensemble's decision (implies --replicas K)")
    parser.add_argument(
        "--coordination", choices=MODES, default="h",
        help="h: every agent decides at once (H policy); sequential: a P&L-2011 TreePolicy, "
        "one group of levels per agent in a chain; central: one process decides every bit "
        "(docs/coordination.md)",
    )
    parser.add_argument(
        "--fault", action="append", metavar="SPEC", default=[],
        help="inject a fault (repeatable): kill:AGENT@STEP, restart:AGENT@STEP, "
        "freeze:AGENT@STEP+MS, drop:AGENT:P, delay:AGENT:MS, flip:P; the summary lists them "
        "and agreement_after_faults",
    )
    parser.add_argument(
        "--record", metavar="FILE.npz",
        help="record every transition (s, a, r, s', done) exactly as the plant applied it "
        "(the samples format of envs.collect and hswarm train)")
    parser.add_argument(
        "--explore", type=float, default=0.0, metavar="EPS",
        help="with --record: each agent answers a state with random bits with probability EPS")
    parser.add_argument(
        "--swap-policy", metavar="FILE",
        help="swap this policy in live, without stopping (with --swap-at): announced about 1 s "
        "ahead, every agent fetches and verifies it and switches at exactly that step")
    parser.add_argument("--swap-at", type=int, metavar="STEP",
                        help="the step from which --swap-policy decides")
    parser.add_argument(
        "--no-auth", action="store_true",
        help="do not give this run a per-run secret (by default, on the embedded loopback star, "
        "every process authenticates with one, so no other local process can join)",
    )
    parser.add_argument(
        "--routers", type=int, default=0, metavar="N",
        help="start N hswarm router processes on loopback (router0, ...) and make every process "
        "their client; N >= 2: redundant planes (every process holds a session to each, "
        "agents/bus.py), so --fault kill:router0@STEP changes only counters")
    add_run_arguments(parser)
    session.add_arguments(parser)


def load_ensemble(paths: list[str]):
    """The policy of ``--policy FILE`` (any kind), or of K such options: the
    :class:`~hswarm.ensemble.EnsemblePolicy` of K H policies (``PolicyError``/``ValueError``
    name the file that does not fit)."""
    if len(paths) == 1:
        return load_policy(paths[0])
    members = []
    for p in paths:
        pol = load_policy(p)
        if policy_kind(pol) != "hpolicy":
            raise ValueError(f"{p} is a {policy_kind(pol)}: an ensemble of --policy files needs "
                             "H policies (hpolicy)")
        members.append(pol)
    return EnsemblePolicy(members, method="given:" + ",".join(Path(p).name for p in paths))


def main(args: argparse.Namespace, train: Callable[[str], object] | None = None) -> int:
    """``hswarm run``: the policy from ``--policy`` or ``train(method)``, then :func:`run`."""
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    mode = args.coordination
    try:
        groups = parse_groups(args.groups, args.agents)
        faults = [parse_fault(f) for f in args.fault]
        check_mode(mode, args.zenoh_config, args.connect or args.plane or
                   (["router"] if args.routers else None), args.replicas)  # before training
        check_endpoints(args.routers, args.plane, args.listen, args.connect)
        check_outputs({"--json": args.json, "--record": args.record})  # before training
        check_steps(args.domain, args.steps, faults, args.swap_at, dict(args.domain_params))
        session.make_config("plant", args.zenoh_config, args.listen, args.connect,
                            [c.replace(WHO, "plant") for c in args.cfg or []])
        if args.ensemble is not None and not 2 <= args.ensemble <= 9:
            raise ValueError(f"--ensemble {args.ensemble} is invalid: need 2..9 members")
        if args.ensemble is not None and args.policy:
            raise ValueError("--ensemble K trains the members; to run given policies as an "
                             "ensemble, repeat --policy FILE instead")
        if args.policy:
            policy = load_ensemble(args.policy)
            print(f"{policy_kind(policy)} {policy.policy_id[:12]} from "
                  f"{', '.join(args.policy)}", flush=True)
        elif train is None:
            raise ValueError("no --policy FILE given and no trainer in this build: pass one")
        else:
            policy = train("pl-2011" if mode == "sequential" else
                           f"h-alp-ens{args.ensemble}" if args.ensemble else "h-alp")
        deciders.check_policy(policy, mode)
        swap = None
        if not 0 <= args.explore <= 1:
            raise ValueError(f"--explore {args.explore:g}: need a probability in [0, 1]")
        if (args.swap_policy is None) != (args.swap_at is None):
            raise ValueError("--swap-policy FILE and --swap-at STEP go together")
        if args.swap_policy is not None:
            if mode == "sequential":
                raise ValueError("a live swap is for H policies (--coordination h or central)")
            swap = (load_policy(args.swap_policy), args.swap_at)
        replicas = replicas_for(policy, args.replicas)
        if replicas != args.replicas:  # an ensemble's K copies
            check_mode(mode, args.zenoh_config, args.connect or args.plane, replicas)
    except (PolicyError, session.ConfigError, PlantError, ValueError) as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    progress = None if args.quiet else (lambda p: print(progress_line(p), flush=True))
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops the swarm like Ctrl-C does
    try:
        summary = run(
            mode, args.domain, policy, groups,
            steps=args.steps, swarm=args.swarm, deadline_ms=args.deadline_ms,
            realtime=args.realtime, seed=args.seed, wait_timeout=args.wait_timeout,
            zenoh_config=args.zenoh_config, listen=args.listen, connect=args.connect,
            cfg=args.cfg, progress=progress, say=lambda m: print(m, flush=True),
            replicas=replicas, gather=args.gather, fallback=args.fallback, faults=faults,
            swap=swap, record=args.record, explore=args.explore,
            auth=False if args.no_auth else None, planes=args.plane, routers=args.routers,
            domain_params=dict(args.domain_params), restart=args.restart,
        )
    except (PlantError, LaunchError, session.ConfigError, ValueError) as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    rc = report_summary(summary, args.json, "hswarm run")
    return 130 if summary["interrupted"] else rc
