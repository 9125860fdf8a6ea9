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
from dataclasses import dataclass, field
from pathlib import Path

import envs
from agents import certs, deciders, keys, secure, session, wire
from agents.options import (  # noqa: F401 (Fault, parse_fault: the launcher's public names)
    FAULT_KINDS,
    STEP_FAULTS,
    AgentOptions,
    Fault,
    Hooks,
    OptionError,
    RunOptions,
    ZenohOptions,
    add_arguments,
    parse_fault,
)
from agents.plant import (
    Plant,
    PlantError,
    close_plant,
    progress_line,
    replicas_for,
    report_summary,
    swap_lead_steps,
)
from agents.process import REPORT_PREFIX
from envs.swarm import parallel_env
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
#: The command every child process runs (a fresh interpreter: a fork after ``zenoh.open`` hangs).
HSWARM = [sys.executable, "-m", "hswarm.cli"]


def agent_argv(opts: AgentOptions) -> list[str]:
    """The argv of one decision process: ``hswarm agent`` and ``opts.to_argv()``, which the
    child reads back as exactly ``opts`` (:meth:`AgentOptions.from_args`)."""
    return [*HSWARM, "agent", *opts.to_argv()]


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
    """The argv of one H (or ``decider``) agent with raw Zenoh options ``zenoh_args`` appended
    (for processes started by hand; the launcher builds :class:`AgentOptions`)."""
    opts = AgentOptions(swarm=swarm, agent=agent, dims=wire.format_dims(dims),
                        copies=None if copies is None else ",".join(str(int(c)) for c in copies),
                        decider=decider, policy_id=policy_id, policy=policy_file, report=report,
                        exit_with_parent=True)
    return [*agent_argv(opts), *zenoh_args]


def commands(mode: str, base: dict, groups: dict[str, tuple[int, ...]], workdir: Path,
             d: int, *, echo: bool = False, copies: dict[str, tuple[int, ...]] | None = None
             ) -> dict[str, AgentOptions]:
    """Process name -> the options of every decider of ``mode``: ``base`` (the
    :class:`AgentOptions` fields they share: swarm, policy id, Zenoh, per-answer options)
    completed per process; ``{who}`` in ``--cfg`` becomes the
    process's name (``echo``: the transport floor; ``copies``: each agent's copy indices, for an
    ensemble)."""
    report = {a: str(workdir / f"{a}.json") for a in [*groups, deciders.CENTRAL]}

    def own(who: str, **kw) -> AgentOptions:
        return AgentOptions(**{**base, "cfg": tuple(c.replace(WHO, who) for c in base["cfg"]),
                               "report": report[who], "exit_with_parent": True, **kw})

    if mode == "central":
        names = list(groups)
        return {deciders.CENTRAL: own(
            deciders.CENTRAL, decider="central", names=",".join(names),
            groups=";".join(wire.format_dims(groups[a]) for a in names))}
    if mode == "h":
        return {a: own(a, agent=a, dims=wire.format_dims(g), decider="echo" if echo else "h",
                       copies=None if copies is None else ",".join(map(str, copies[a])))
                for a, g in groups.items()}
    # sequential: link k listens on its own port, link k+1 connects to it (gossip off: exactly
    # the chain links, no mesh; a Zenoh peer does not route, so the plant cannot relay)
    order = deciders.chain_order(groups, d)
    ports = [session.free_port() for _ in order]
    out = {}
    for k, a in enumerate(order):
        o = own(a, agent=a, dims=wire.format_dims(groups[a]), decider="chain",
                prev=order[k - 1] if k > 0 else None,
                next=order[k + 1] if k + 1 < len(order) else None)
        out[a] = o.replace(listen=(f"tcp/127.0.0.1:{ports[k]}",),
                           connect=(*o.connect, *([f"tcp/127.0.0.1:{ports[k - 1]}"] if k else [])),
                           cfg=(*o.cfg, "scouting/gossip/enabled:false"))
    return out


def argv_of(opts: AgentOptions | list[str]) -> list[str]:
    """The argv of a child: a decider's options, or a given argv (a router's)."""
    return agent_argv(opts) if isinstance(opts, AgentOptions) else list(opts)


def start(cmds: dict[str, AgentOptions | list[str]], workdir: Path, log_suffix: str = "",
          env_extra: dict[str, str] | Callable[[str], dict[str, str]] | None = None
          ) -> dict[str, subprocess.Popen]:
    """Start every process (a decider's options or an argv; ``env_extra`` added to their
    environment, e.g. the run's secret -- or a function of the process name, for a credential
    per process); stdout/stderr go to ``workdir/<name><log_suffix>.log``."""
    procs: dict[str, subprocess.Popen] = {}
    for name, cmd in cmds.items():
        more = env_extra(name) if callable(env_extra) else env_extra
        env = dict(os.environ, **CHILD_ENV, **(more or {}))
        with open(workdir / f"{name}{log_suffix}.log", "wb") as out:
            procs[name] = subprocess.Popen(argv_of(cmd), stdout=out, stderr=subprocess.STDOUT,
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
@dataclass
class _Run:
    """What the teardown of one run needs to read (filled while the run goes)."""

    plant: Plant | None = None
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    codes: dict[str, int] = field(default_factory=dict)
    router_codes: dict[str, int] = field(default_factory=dict)
    reports: dict[str, dict] = field(default_factory=dict)
    output_errors: list[str] = field(default_factory=list)


def _endpoints(opts: RunOptions) -> tuple[ZenohOptions, list[str], str | None]:
    """``(where every process meets, router endpoints, the agents' endpoint)``: our own
    routers (every process their client), or the plant's loopback listener, or the user's."""
    zen = ZenohOptions(zenoh_config=opts.zenoh_config, listen=opts.listen, connect=opts.connect,
                       plane=opts.plane, cfg=opts.cfg)
    scheme = "tls" if opts.security == "mtls" else "tcp"
    router_eps = [f"{scheme}/127.0.0.1:{session.free_port()}" for _ in range(opts.n_routers)]
    if router_eps:
        zen = zen.replace(cfg=(*zen.cfg, 'mode:"client"'),
                          **({"connect": tuple(router_eps)} if len(router_eps) == 1
                             else {"plane": tuple(router_eps)}))
    endpoint = None
    if not (zen.zenoh_config or zen.listen or zen.connect or zen.plane):
        endpoint = f"tcp/127.0.0.1:{session.free_port()}"
        zen = zen.replace(listen=(endpoint,))
    elif zen.listen:
        endpoint = zen.listen[0].replace("0.0.0.0", "127.0.0.1")
    return zen, router_eps, endpoint


def _agents_base(opts: RunOptions, zen: ZenohOptions, policy_id: str, endpoint: str | None
                 ) -> dict:
    """The options every decider of the run shares: the swarm, the policy id, the Zenoh options
    (the same file and settings; connect to the plant, or to every plane or router) and the
    per-answer options of the faults and exploration."""
    connect = (zen.connect or ((endpoint,) if endpoint else ())) if not zen.plane else ()
    seeded = (opts.explore or opts.fault) and opts.coordination != "sequential"
    return {"swarm": opts.swarm, "policy_id": policy_id, "zenoh_config": zen.zenoh_config,
            "cfg": zen.cfg, "plane": zen.plane, "connect": connect, "explore": opts.explore,
            "seed": opts.seed if seeded else None}


@dataclass
class _Identities:
    """Who is who in an access-controlled run (``--security acl|mtls``): the routers'
    configurations, the settings every client adds (``{who}`` = its name), the plant's own, and
    each child's environment (its own password, never on a command line)."""

    router_config: dict[str, Path]
    client: ZenohOptions
    plant_cfg: list[str]
    env: dict[str, dict[str, str]]
    authentication: str
    secrets_file: Path | None = None  # removed with the run (the passwords do not outlive it)
    admin_config: Path | None = None  # the operator's hswarm swap --zenoh-config (0600)

    def env_of(self, name: str) -> dict[str, str]:
        return self.env.get(name, {})


def _write_private(path: Path, text: str) -> Path:
    """Write ``text`` to a file only its owner can read (it holds a credential)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    return path


def _credentials(path: Path, who: list[str], nbytes: int = 18) -> dict[str, str]:
    """A fresh password per user, written as a 0600 ``user:password`` dictionary."""
    pw = {u: secrets.token_urlsafe(nbytes) for u in who}
    _write_private(path, "".join(f"{u}:{p}\n" for u, p in pw.items()))
    return pw


def _identities(opts: RunOptions, zen: ZenohOptions, router_eps: list[str], workdir: Path,
                star: bool = False) -> _Identities | None:
    """The per-process identities of ``--security acl`` (a password each, in a 0600
    dictionary only the routers read) or ``mtls`` (a per-run CA, a certificate each); the
    routers' access control is generated from the key table for this swarm's agents.
    ``star`` (the default ``secret`` on the loopback star, coordination h): a password per
    process too, and the plant -- the hub every agent links to, peers do not route -- enforces
    the same access control on its own session, so an agent can put only its own bits."""
    if opts.security == "secret" and not star:
        return None
    names = list(parallel_env(opts.domain, opts.group_spec,
                              **dict(opts.domain_params)).possible_agents)
    if opts.security == "secret":
        users = workdir / f".zenoh-users-{os.getpid()}"
        pw = _credentials(users, ["plant", *names])
        rules, subjects, policies = secure.acl_rules(opts.swarm, names,
                                                     (keys.PLANT, keys.AGENT))
        acl = {"enabled": True, "default_permission": "deny", "rules": rules,
               "subjects": subjects, "policies": policies}
        return _Identities(
            {}, zen, [*session.run_secret_cfg("plant", pw["plant"], str(users)),
                      f"access_control:{json.dumps(acl)}"],
            {a: {session.SECRET_ENV: pw[a], session.USER_ENV: a} for a in names},
            "per-run secret, one per process; the plant enforces the key table's access "
            "control", users)
    routers = [f"router{r}" for r in range(len(router_eps))]
    conf: dict[str, Path] = {}
    if opts.security == "acl":
        users = workdir / f".credentials-{os.getpid()}"
        pw = _credentials(users, ["plant", *names, keys.ADMIN_USER])
        for r, ep in zip(routers, router_eps, strict=True):
            conf[r] = workdir / f"{r}.json5"
            conf[r].write_text(json.dumps(secure.secure_router_dict(
                opts.swarm, names, listen=ep, dictionary_file=str(users)), indent=1))
        admin = _private(workdir / "admin-client.json5", {
            "mode": "client", "connect": {"endpoints": router_eps[:1]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": keys.ADMIN_USER,
                                              "password": pw[keys.ADMIN_USER]}}}})
        return _Identities(
            conf, zen, ['transport/auth/usrpwd/user:"plant"',
                        f"transport/auth/usrpwd/password:{json.dumps(pw['plant'])}"],
            {a: {session.SECRET_ENV: pw[a], session.USER_ENV: a} for a in names},
            "per-process passwords; router access control from the key table", users, admin)
    tls = workdir / "tls"
    paths = certs.make_all(tls, ["plant", *names, keys.ADMIN_USER],
                           {r: ["127.0.0.1", "localhost"] for r in routers})
    ca = str(paths["ca"][1])
    for r, ep in zip(routers, router_eps, strict=True):
        key_path, cert_path = paths[r]
        conf[r] = workdir / f"{r}.json5"
        conf[r].write_text(json.dumps(secure.mtls_router_dict(
            opts.swarm, names, ca, str(cert_path), str(key_path), listen=ep,
            routers=tuple(routers)), indent=1))
    client = workdir / "mtls-client.json5"
    client.write_text(json.dumps(secure.mtls_client_dict(
        ca, str(tls / "plant.crt"), str(tls / "plant.key"), list(router_eps)), indent=1))
    who_cfg = (f'transport/link/tls/connect_certificate:"{tls}/{WHO}.crt"',
               f'transport/link/tls/connect_private_key:"{tls}/{WHO}.key"')
    admin = _private(workdir / "admin-client.json5", secure.mtls_client_dict(
        ca, str(tls / f"{keys.ADMIN_USER}.crt"), str(tls / f"{keys.ADMIN_USER}.key"),
        router_eps[:1]))
    return _Identities(conf, zen.replace(zenoh_config=str(client), cfg=(*zen.cfg, *who_cfg)),
                       [], {}, "mutual TLS: a certificate per process; router access control "
                       "from the key table", admin_config=admin)


def _private(path: Path, conf: dict) -> Path:
    """Write a Zenoh configuration only its owner can read (it holds a credential)."""
    return _write_private(path, json.dumps(conf, indent=1))


def launch(opts: RunOptions, policy, hooks: Hooks | None = None, *, states=None,
           swap_to=None) -> dict:
    """Run the swarm of ``opts`` (plant here, deciders as processes); return the summary.

    The one orchestrator of ``hswarm run`` (every coordination mode), the benchmarks and the
    tests.  ``policy``: the policy object (trained or loaded); ``hooks``: progress, on-step and
    message callbacks (:class:`~agents.options.Hooks`); ``states``: the plant replays them
    instead of stepping the env; ``swap_to``: the policy of ``--swap-at`` (default: loaded from
    ``opts.swap_policy``).  Every process, session, file and directory it makes is an entry of
    one :class:`contextlib.ExitStack`, torn down in reverse order on every exit path; the
    summary adds ``options`` (every option, as given), ``coordination``, ``processes``,
    ``agent_reports``, ``agent_exit_codes``, ``agent_to_agent_messages``,
    ``agents_without_report``, ``startup_s``, ``faults`` (as applied), ``authentication``,
    ``output_errors`` and ``interrupted``.
    """
    hooks = hooks or Hooks()
    mode = opts.coordination
    deciders.check_policy(policy, mode)
    opts.check_outputs()
    check_steps(opts)
    if swap_to is None and opts.swap_policy is not None:
        swap_to = load_policy(opts.swap_policy)
    if swap_to is not None:
        deciders.check_policy(swap_to, mode)
    auth = opts.secret
    zen, router_eps, endpoint = _endpoints(opts)
    st = _Run()
    summary, interrupted = None, False
    with contextlib.ExitStack() as stack:
        workdir = Path(opts.workdir) if opts.workdir else Path(stack.enter_context(
            tempfile.TemporaryDirectory(prefix=f"hswarm-{mode}-")))
        plant_cfg = [c.replace(WHO, "plant") for c in zen.cfg]
        env_extra: dict[str, str] = {}
        # on our own loopback star in h mode, a secret per process and the plant's ACL
        ids = _identities(opts, zen, router_eps, workdir,
                          star=auth and mode == "h" and not router_eps)
        if auth and ids is None:  # a per-run secret: nobody without it can join this run
            users = workdir / f".zenoh-users-{os.getpid()}"
            secret = _credentials(users, [session.RUN_USER], nbytes=24)[session.RUN_USER]
            stack.callback(users.unlink, missing_ok=True)  # the secret does not outlive the run
            plant_cfg += session.run_secret_cfg(session.RUN_USER, secret, str(users))
            env_extra = {session.SECRET_ENV: secret, session.DICTIONARY_ENV: str(users)}
        for f in (ids.secrets_file, ids.admin_config) if ids is not None else ():
            if f is not None:
                stack.callback(f.unlink, missing_ok=True)
        if ids is not None:
            zen, plant_cfg = ids.client, [*plant_cfg, *ids.plant_cfg,
                                          *(c.replace(WHO, "plant") for c in ids.client.cfg
                                            if c not in zen.cfg)]
        if zen.plane:
            confs = session.plane_configs("plant", list(zen.plane), zen.zenoh_config, plant_cfg)
        else:
            confs = [session.make_config(  # a client of our routers listens nowhere
                "plant", zen.zenoh_config, [] if router_eps else list(zen.listen) or None,
                list(zen.connect) or None, plant_cfg)]
            if endpoint is None:
                eps = session.endpoints(confs[0], "listen")
                endpoint = eps[0].replace("0.0.0.0", "127.0.0.1") if eps else None
        stack.callback(lambda: st.reports.update(read_reports(workdir, st.procs)))
        router_cmds = {f"router{r}": [
            *HSWARM, "router", *(["--zenoh-config", str(ids.router_config[f"router{r}"])]
                                 if ids is not None else []),
            "--listen", ep, "--ready-file", str(workdir / f"router{r}.ready"),
            "--exit-with-parent"] for r, ep in enumerate(router_eps)}
        if ids is not None:  # each process's own credential, through its environment
            env_extra = ids.env_of  # type: ignore[assignment]
        router_procs: dict[str, subprocess.Popen] = {}
        stack.callback(lambda: st.router_codes.update(stop_agents(router_procs)))
        if router_cmds:
            router_procs.update(start_routers(router_cmds, workdir, env_extra))
        z = session.open_bus(confs)
        stack.callback(lambda: close_plant(st.plant, z))
        record = opts.record is not None
        extra = {k: v for k, v in (("states", states), ("warmup", opts.warmup),
                                   ("chunk_bytes", opts.chunk_bytes), ("record", record))
                 if v is not None}
        plant = st.plant = Plant.from_options(z, opts, policy, **extra)
        if mode == "sequential":
            deciders.chain_order(plant.groups, policy.d)
        n_steps = opts.steps_of(plant.domain.test_max_steps)
        cmds: dict[str, AgentOptions | list[str]] = dict(commands(
            mode, _agents_base(opts, zen, plant.policy_id, endpoint), plant.groups, workdir,
            policy.d, echo=opts.echo,
            copies=plant.copies if plant.policy_kind == "h-ensemble" else None))
        faults = opts.faults
        check_fault_targets(faults, cmds, router_cmds)
        for f in faults:
            if f.kind in ("drop", "delay"):
                cmds[f.agent] = cmds[f.agent].replace(  # type: ignore[union-attr]
                    **({"drop": f.p} if f.kind == "drop" else {"delay_ms": f.ms}))
            elif f.kind == "flip":
                plant.flip_p = f.p
            if not f.at_step:
                plant.fault_step = 0
        plan = FaultPlan(faults, {**cmds, **router_cmds}, workdir, env_extra,
                         others=router_procs)
        on_step = _chain_hooks(plant, opts, n_steps, swap_to, plan, hooks.on_step)
        stack.callback(lambda: st.codes.update(stop_agents(st.procs)))
        stack.callback(plan.close)  # before the stop: a frozen agent is thawed to hear it
        if record:  # nothing recorded is lost: saved first on every exit path
            stack.callback(_save_record, plant, opts.record, hooks.say, st.output_errors)
        st.procs.update(start(cmds, workdir, env_extra=env_extra))
        plant.procs = st.procs  # for on_step hooks
        if hooks.say is not None:
            hooks.say(f"swarm {opts.swarm!r}: {len(st.procs)} {mode} processes for "
                      f"{len(plant.agents)} agents of {plant.domain.name}, groups "
                      f"{[wire.format_dims(g) for g in plant.groups.values()]}; waiting for "
                      "them to join")

        def exited(missing: list[str]) -> None:  # noqa: ARG001
            for name, p in st.procs.items():
                if p.poll() is not None:
                    raise LaunchError(f"{name} exited with code {p.returncode} before joining:\n"
                                      + _tail(workdir / f"{name}.log"))

        try:
            t_wait = time.monotonic()
            plant.wait_for_agents(opts.wait_timeout, check=exited)
            startup = time.monotonic() - t_wait
            if hooks.say is not None:
                hooks.say(f"all {len(plant.agents)} agents joined in {startup:.1f} s (each "
                          f"process fetched policy {plant.policy_id[:12]} over the bus); "
                          f"running {n_steps} steps")
                if ids is not None and ids.admin_config is not None:
                    hooks.say(f"a live swap while it runs: hswarm swap --swarm {opts.swarm} "
                              f"--zenoh-config {ids.admin_config} NEW.npz (the admin identity; "
                              "the file goes with the run)")
            summary = plant.run(n_steps, hooks.progress, opts.every, restart=opts.restart,
                                on_step=on_step, procs=st.procs)
            summary["startup_s"] = round(startup, 3)
        except KeyboardInterrupt:
            interrupted = True
            summary = plant.summary()
    if summary is None:
        raise KeyboardInterrupt
    reports, procs = st.reports, st.procs
    a2a, a2a_unknown = count_agent_to_agent(reports, opts.swarm, summary["messages"]["state"],
                                            list(procs))
    a2a_unknown = sorted(set(a2a_unknown) | plan.killed)  # a killed incarnation's receipts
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
        options=opts.as_dict(),
        coordination=mode,
        processes=len(procs),
        agent_reports=reports,
        agent_exit_codes=st.codes,
        agents_without_report=sorted(set(procs) - set(reports)),
        agent_to_agent_messages=a2a,
        agent_to_agent_unknown=a2a_unknown,
        faults=plan.applied,
        routers={"started": len(router_cmds), "endpoints": router_eps,
                 "exit_codes": st.router_codes} if router_cmds else None,
        authentication=(ids.authentication if ids is not None else "per-run secret" if auth
                        else "from the configuration" if (zen.own_auth or zen.zenoh_config)
                        else "none"),
        output_errors=st.output_errors,
        interrupted=interrupted,
    )
    return summary


def check_swap_at(swap_at: int | None, n_steps: int, lead: int) -> None:
    """``--swap-at`` leaves the swap its announcement lead (``lead`` steps,
    :attr:`Plant.swap_lead`) and takes effect before the run's last step (:class:`OptionError`)."""
    if swap_at is not None and not lead < int(swap_at) < n_steps:
        raise OptionError(f"--swap-at {swap_at} is outside {lead + 1}..{n_steps - 1}: a swap is "
                          f"announced {lead} steps ahead and must take effect before the run "
                          f"ends at step {n_steps}: pick a step in that range (or raise --steps)")


def check_steps(opts: RunOptions) -> None:
    """The fault steps and ``--swap-at`` against the domain's run (its test length when
    ``--steps`` is not given, its control period for the swap's lead), before anything starts
    or trains (:class:`OptionError`)."""
    dom = envs.domain(opts.domain, **dict(opts.domain_params))
    n_steps = opts.steps_of(dom.test_max_steps)
    for f in opts.faults:
        if f.at_step and not f.step < n_steps:
            raise OptionError(f"--fault {f} is at step {f.step}, but the run has {n_steps} "
                              f"steps (0..{n_steps - 1}): move it or raise --steps")
    check_swap_at(opts.swap_at, n_steps, swap_lead_steps(dom.dt))


def check_fault_targets(faults: list[Fault], cmds: dict, router_cmds: dict) -> None:
    """Every ``--fault`` names a process this run starts (``ValueError`` listing them)."""
    unknown = sorted({f.agent for f in faults if f.agent} - set(cmds) - set(router_cmds))
    if unknown:
        raise OptionError(f"--fault names {unknown}, which this run does not start: the "
                          f"processes are {sorted([*cmds, *router_cmds])}")


def _save_record(plant: Plant, path: str, say, errors: list[str]) -> None:
    """Save the recorded transitions; a failed write is an output error, not a lost summary."""
    rec = plant.samples()
    try:
        saved = rec.save(path)
    except OSError as exc:
        errors.append(f"--record {path}: could not write the {len(rec)} transitions "
                      f"({exc.strerror or exc})")
        return
    if say is not None:
        say(f"recorded {len(rec)} transitions to {saved}")


def _chain_hooks(plant: Plant, opts: RunOptions, n_steps: int, swap_to, plan: FaultPlan,
                 user: Callable | None) -> Callable | None:
    """The plant's ``on_step``: the live swap's announcement, then the faults, then the
    caller's hook (returning its verdict)."""
    announce_at = swap_step = None
    if swap_to is not None:
        swap_step = int(opts.swap_at)  # type: ignore[arg-type]
        check_swap_at(swap_step, n_steps, plant.swap_lead)
        announce_at = max(1, swap_step - plant.swap_lead)
    if swap_to is None and not plan.pending and user is None:
        return None

    def on_step(plant: Plant, procs: dict):
        if plant.steps == announce_at:
            plant.swap(swap_to, at_step=swap_step)
        plan(plant, procs)
        return None if user is None else user(plant, procs)

    return on_step


def run(mode: str, domain: str, policy, groups=None, *, progress: Callable | None = None,
        on_step: Callable | None = None, say: Callable | None = None, states=None,
        swap: tuple[object, int] | None = None, faults: list | None = None,
        planes: list[str] | None = None, auth: bool | None = None,
        domain_params: dict | None = None, **options) -> dict:
    """:func:`launch` in keyword form: ``options`` are :class:`RunOptions` fields (``steps``,
    ``replicas``, ``gather``, ...); ``groups``: the number of agents or their dimension
    lists; ``swap``: ``(policy, step)``; ``faults``: :class:`Fault` s or their text;
    ``planes``: ``--plane`` endpoints; ``auth``: True/False/None (default) for the per-run
    secret; ``progress``/``on_step``/``say``: the :class:`Hooks`."""
    if isinstance(groups, int | type(None)):
        options["agents"] = groups
    else:
        options["groups"] = ";".join(wire.format_dims(g) for g in
                                     (groups.values() if isinstance(groups, dict) else groups))
    swap_to = None
    if swap is not None:
        swap_to, options["swap_at"] = swap
        options["swap_policy"] = f"<policy {swap_to.policy_id[:12]}>"
    tuples = {k: tuple(options[k]) for k in ("listen", "connect", "cfg") if options.get(k)}
    opts = RunOptions(
        domain=domain, coordination=mode, **{**options, **tuples},
        fault=tuple(str(f) for f in faults or ()), plane=tuple(planes or ()),
        auth="default" if auth is None else "on" if auth else "off",
        domain_params=tuple((domain_params or {}).items()))
    return launch(opts, policy, Hooks(progress=progress, on_step=on_step, say=say),
                  states=states, swap_to=swap_to)


def run_swarm(domain: str, policy, groups=None, **kw) -> dict:
    """:func:`run` in ``h`` mode (every agent decides its own dimensions at once)."""
    return run("h", domain, policy, groups, **kw)


# ====================================================================== CLI (hswarm run)
def _interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def configure(parser: argparse.ArgumentParser) -> None:
    """The options of ``hswarm run`` that concern the runtime: the fields of
    :class:`RunOptions` (training options are added by :mod:`hswarm.lab.run`)."""
    add_arguments(parser, RunOptions)


def load_ensemble(paths: list[str] | tuple[str, ...]):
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


def preflight(opts: RunOptions) -> None:
    """Everything about ``opts`` that can be checked before training and before any process
    starts: the output paths, the Zenoh configuration as the plant would read it, the policy
    files' existence (:class:`OptionError` / :class:`session.ConfigError`)."""
    opts.check_outputs()
    try:
        check_steps(opts)
    except (KeyError, TypeError) as exc:  # an unknown domain or parameter: said once, here
        raise OptionError(f"{opts.domain} {dict(opts.domain_params)}: {exc}") from None
    if not opts.routers:
        session.make_config("plant", opts.zenoh_config, list(opts.listen) or None,
                            list(opts.connect) or None,
                            [c.replace(WHO, "plant") for c in opts.cfg])
    for path, option in [*((p, "--policy") for p in opts.policy),
                         *(((opts.swap_policy, "--swap-policy"),) if opts.swap_policy else ())]:
        if not Path(path).is_file():
            raise OptionError(f"{option} {path}: no such file")


def main(args: argparse.Namespace | RunOptions,
         train: Callable[[str], object] | None = None) -> int:
    """``hswarm run``: options validated (all before training), the policy from ``--policy``
    or ``train(method)``, then :func:`launch`; the summary is printed before any output error
    (exit status :data:`agents.plant.EXIT_OUTPUT`)."""
    try:
        opts = args if isinstance(args, RunOptions) else RunOptions.from_args(args)
        preflight(opts)
    except (OptionError, session.ConfigError, ValueError) as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.INFO if opts.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    mode = opts.coordination
    try:
        if opts.policy:
            policy = load_ensemble(opts.policy)
            print(f"{policy_kind(policy)} {policy.policy_id[:12]} from "
                  f"{', '.join(opts.policy)}", flush=True)
        elif train is None:
            raise ValueError("no --policy FILE given and no trainer in this build: pass one")
        else:
            policy = train("pl-2011" if mode == "sequential" else
                           f"h-alp-ens{opts.ensemble}" if opts.ensemble else "h-alp")
        deciders.check_policy(policy, mode)
        replicas = replicas_for(policy, opts.replicas)
        if replicas != opts.replicas:  # an ensemble's K copies (validated again)
            opts = opts.replace(replicas=replicas)
        swap_to = load_policy(opts.swap_policy) if opts.swap_policy else None
        if swap_to is not None:
            deciders.check_policy(swap_to, mode)
    except (PolicyError, session.ConfigError, PlantError, ValueError) as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    progress = None if opts.quiet else (lambda p: print(progress_line(p), flush=True))
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops the swarm like Ctrl-C does
    try:
        summary = launch(opts, policy, Hooks(progress=progress,
                                             say=lambda m: print(m, flush=True)),
                         swap_to=swap_to)
    except (PlantError, LaunchError, session.ConfigError, ValueError) as exc:
        print(f"hswarm run: {exc}", file=sys.stderr)
        return 2
    rc = report_summary(summary, opts.json, "hswarm run")
    return 130 if summary["interrupted"] else rc
