"""Zenoh configuration and sessions for every hswarm process.

The embedded default (:data:`DEFAULT`, the same as ``deploy/zenoh/peer-loopback.json5``) is peer
mode on loopback with explicit TCP endpoints: the plant listens on ``tcp/127.0.0.1:7460`` and the
agents connect to it; multicast scouting is off (nothing leaves the machine, no router needed) and
so is gossip (agents need no discovery of each other, and gossip under 16 joins at once wedged the
plant's routing in eclipse-zenoh 1.10.2); the
link lease is 1 s so a frozen process is declared dead in about a second (default Zenoh: 10 s); and
the low-latency unicast transport is on (measured on 2 cores: 16 agents p50 1.09 -> 0.82 ms,
p99 2.26 -> 1.40 ms; it needs QoS off and does not fragment, hence the chunked policy replies).

``--zenoh-config FILE.json5`` replaces the default with a file (see ``deploy/zenoh/``);
``--listen`` / ``--connect`` then override its endpoints.  Every process in one swarm must agree
on ``transport/unicast/lowlatency``/``qos`` (peers negotiate down, but mixing costs the gain).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import logging
import os
import random
import socket
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import zenoh

from agents.bus import Bus

log = logging.getLogger("hswarm.session")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7460"

#: Seconds :func:`close_within` waits for undeclarations and ``Session.close``.
CLOSE_TIMEOUT = 10.0

#: What failed to close in time (a wedged Zenoh runtime); non-empty -> :func:`finish` skips the
#: interpreter's teardown, which would wait on that runtime forever.
STUCK: list[str] = []

#: Sessions this process opened (:func:`open_session`): then :func:`exit_process` ends it without
#: the interpreter's teardown.
OPENED: list[int] = [0]

#: The embedded default (peer mode on loopback).  ``listen``/``connect`` are filled per role.
DEFAULT: dict = {
    "mode": "peer",
    "listen": {"endpoints": []},
    "connect": {"endpoints": []},
    # gossip off: in the star every agent talks to the plant directly, so peer discovery has
    # nothing to find; with it on, 16 peers joining at once could wedge the plant's routing
    # (eclipse-zenoh 1.10.2: an rx thread holds the routing lock in Gossip::link_states while
    # its low-latency send blocks; zenoh issue #2581; seen here in 2 of 4 full test runs and 1 of
    # 79 isolated 16-agent runs, docs/runtime.md)
    "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    "transport": {
        "link": {"tx": {"lease": 1000}},
        "unicast": {"lowlatency": True, "qos": {"enabled": False}},
    },
}

#: Roles: which side of the default loopback star a process takes.
LISTENS = {"plant": True, "router": True, "agent": False, "client": False}


class ConfigError(RuntimeError):
    """A Zenoh configuration could not be read or applied (the message says how to fix it)."""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def default_dict(role: str, endpoint: str = DEFAULT_ENDPOINT) -> dict:
    """The embedded default as a dict for ``role`` (the listener listens, the others connect)."""
    if role not in LISTENS:
        raise ValueError(f"role {role!r} is unknown: use one of {sorted(LISTENS)}")
    d = copy.deepcopy(DEFAULT)
    if LISTENS[role]:
        d["listen"]["endpoints"] = [endpoint]
    else:
        d["connect"]["endpoints"] = [endpoint]
    if role == "router":
        d["mode"] = "router"
    return d


def load_file(path: str | Path) -> zenoh.Config:
    """Read a JSON5 Zenoh configuration file, with an error that names the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"Zenoh config {p} does not exist: pass an existing .json5 file")
    try:
        return zenoh.Config.from_file(str(p))
    except Exception as exc:
        raise ConfigError(
            f"Zenoh config {p} is invalid ({_one_line(exc)}): check it against "
            "deploy/zenoh/*.json5"
        ) from None


def make_config(
    role: str,
    zenoh_config: str | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    cfg: list[str] | None = None,
) -> zenoh.Config:
    """The configuration of a process: the file or the embedded default, endpoints overridden,
    then the ``KEY:VALUE`` settings of ``cfg``."""
    if zenoh_config:
        conf = load_file(zenoh_config)
        mode = json.loads(conf.get_json("mode")) or "peer"
        if (
            mode == "peer"
            and role in LISTENS
            and listen is None
            and connect is None
            and not endpoints(conf, "listen")
            and not endpoints(conf, "connect")
        ):  # a peer file without endpoints gets the loopback star (peer-loopback.json5)
            d = default_dict(role)
            conf.insert_json5("listen/endpoints", json.dumps(d["listen"]["endpoints"]))
            conf.insert_json5("connect/endpoints", json.dumps(d["connect"]["endpoints"]))
    else:
        conf = zenoh.Config.from_json5(json.dumps(default_dict(role)))
    for key, value in (("listen/endpoints", listen), ("connect/endpoints", connect)):
        if value is not None:
            try:
                conf.insert_json5(key, json.dumps(list(value)))
            except Exception as exc:
                raise ConfigError(
                    f"cannot set {key} to {value!r} ({_one_line(exc)}): endpoints look like "
                    "tcp/127.0.0.1:7460 or tls/host:7447"
                ) from None
    for item in cfg or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"--cfg {item!r} is not KEY:VALUE, e.g. 'mode:\"client\"'")
        try:
            conf.insert_json5(key, value)
        except Exception as exc:
            raise ConfigError(
                f"--cfg {item!r} was refused ({_one_line(exc)}): the key must exist in Zenoh's "
                "configuration and the value be JSON5 (strings in double quotes)"
            ) from None
    return conf


def plane_configs(
    role: str,
    planes: list[str],
    zenoh_config: str | None = None,
    cfg: list[str] | None = None,
) -> list[zenoh.Config]:
    """One configuration per redundant plane (``--plane``): the file or the default, with the
    plane's endpoint as the only one -- listened on by a peer-mode listener (the plant on the
    loopback star), connected to by everyone else (clients of the plane's router, agents)."""
    if role == "router":
        raise ConfigError("a router is one plane: start one router per plane and give --plane "
                          "to the plant and the agents, not to it")
    check_planes(planes)
    probe = make_config(role, zenoh_config, [], [], cfg)
    listens = (json.loads(probe.get_json("mode")) or "peer") == "peer" and LISTENS[role]
    return [make_config(role, zenoh_config, [ep] if listens else [], [] if listens else [ep],
                        cfg) for ep in planes]


def check_planes(planes: list[str] | None, listen: list[str] | None = None,
                 connect: list[str] | None = None) -> None:
    """``--plane`` against itself and the other endpoint options (:class:`ConfigError`)."""
    if not planes:
        return
    if listen or connect:
        raise ConfigError("--plane sets each plane's endpoint: drop --listen/--connect")
    if len(planes) < 2:
        raise ConfigError("--plane given once: redundant planes need two or more (one "
                          "endpoint is --connect)")
    if len(set(planes)) != len(planes):
        raise ConfigError(f"--plane endpoints repeat ({', '.join(planes)}): each plane needs its "
                          "own router or listener")


def config_from_args(args: argparse.Namespace, role: str, user: str | None = None
                     ) -> zenoh.Config:
    """:func:`make_config` from the options added by :func:`add_arguments`; with ``user``, the
    run's secret (:func:`run_secret_cfg`) is applied when the environment carries one."""
    return make_config(  # an empty endpoint list is "not given", as argparse's None
        role,
        getattr(args, "zenoh_config", None),
        getattr(args, "listen", None) or None,
        getattr(args, "connect", None) or None,
        [*(getattr(args, "cfg", None) or []), *(run_secret_cfg(user) if user else [])],
    )


#: Environment variables by which ``hswarm run`` hands its children the run's secret (never on
#: a command line, which every local user can read with ``ps``).
SECRET_ENV = "HSWARM_RUN_SECRET"
RUN_USER = "hswarm-run"  # the one user name of a run's processes (the secret is what counts)
DICTIONARY_ENV = "HSWARM_RUN_DICTIONARY"
#: With ``hswarm run --security acl`` each process authenticates as itself: its user name
#: (and its own password in :data:`SECRET_ENV`) come through its environment.
USER_ENV = "HSWARM_RUN_USER"


def run_secret_cfg(user: str, secret: str | None = None, dictionary: str | None = None
                   ) -> list[str]:
    """The ``--cfg`` settings that make ``user`` authenticate with the run's secret (Zenoh
    user/password) and require it of every peer (the run's dictionary file); ``secret`` and
    ``dictionary`` default to the environment's (:data:`SECRET_ENV`, :data:`DICTIONARY_ENV`;
    then :data:`USER_ENV`, if set, names the user), and without a secret there is nothing to
    apply."""
    if secret is None:  # the environment's: with --security acl, its own user name too
        secret, user = os.environ.get(SECRET_ENV), os.environ.get(USER_ENV) or user
    dictionary = dictionary if dictionary is not None else os.environ.get(DICTIONARY_ENV)
    if not secret:
        return []
    out = [f"transport/auth/usrpwd/user:{json.dumps(user)}",
           f"transport/auth/usrpwd/password:{json.dumps(secret)}"]
    if dictionary:
        out.append(f"transport/auth/usrpwd/dictionary_file:{json.dumps(dictionary)}")
    return out


def configs_from_args(args: argparse.Namespace, role: str, user: str | None = None
                      ) -> list[zenoh.Config]:
    """The configurations of a process: one (:func:`config_from_args`), or one per ``--plane``
    (:func:`plane_configs`; ``--listen``/``--connect`` cannot be combined with it)."""
    planes = getattr(args, "plane", None)
    if not planes:
        return [config_from_args(args, role, user)]
    check_planes(list(planes), getattr(args, "listen", None) or None,
                 getattr(args, "connect", None) or None)
    return plane_configs(role, list(planes), getattr(args, "zenoh_config", None),
                         [*(getattr(args, "cfg", None) or []),
                          *(run_secret_cfg(user) if user else [])])


def open_bus(confs: list[zenoh.Config]):
    """A session for one configuration, an :class:`agents.bus.Bus` over one session per
    configuration for several (redundant planes); every plane must open."""
    if len(confs) == 1:
        return open_session(confs[0])
    opened: list[zenoh.Session] = []
    try:
        for i, c in enumerate(confs):
            try:
                opened.append(open_session(c))
            except ConfigError as exc:
                raise ConfigError(f"plane {i}: {exc}") from None
    except ConfigError:
        close_within([s.close for s in opened], what="the opened planes")
        raise
    return Bus(opened)


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """Open a session (Rust logging follows ``RUST_LOG``); close it explicitly when done."""
    zenoh.try_init_log_from_env()
    try:
        z = zenoh.open(conf)
    except Exception as exc:
        raise ConfigError(
            f"cannot open a Zenoh session ({_one_line(exc)}): check the endpoints (is the port "
            "free / is "
            "the listener up?) and the configuration file"
        ) from None
    OPENED[0] += 1
    return z


def close_within(
    closers: list[Callable[[], object]], timeout: float = CLOSE_TIMEOUT, what: str = "Zenoh"
) -> bool:
    """Run ``closers`` in order on a daemon thread and wait at most ``timeout`` s.

    Returns ``False`` (logged, and recorded in :data:`STUCK`) if they did not finish: a Zenoh
    runtime whose routing is wedged blocks ``undeclare``/``close`` forever, and a process that
    must report and exit should not block with it.  Exceptions of a closer are ignored (closing
    twice or after the session is gone)."""
    done = threading.Event()

    def run() -> None:
        try:
            for close in closers:
                with contextlib.suppress(Exception):
                    close()
        finally:
            done.set()

    threading.Thread(target=run, name="zenoh-close", daemon=True).start()
    if done.wait(timeout):
        return True
    msg = (
        f"{what} did not close within {timeout:g} s (the Zenoh runtime is wedged): exiting "
        "without waiting for it; rerun with RUST_LOG=zenoh=debug to see where it stopped"
    )
    log.warning(msg)
    STUCK.append(msg)
    return False


def finish(rc: int) -> int:
    """Return ``rc``, or, if a session failed to close (:data:`STUCK`), flush the output and end
    the process now with ``rc``: the interpreter's teardown would wait on the wedged runtime."""
    if not STUCK:
        return rc
    _exit_now(rc)


def exit_process(rc: int) -> None:
    """End a command's process with ``rc`` (the entry point's last call).  A process that opened
    Zenoh sessions is ended without the interpreter's teardown, once its output is flushed: in
    that teardown CPython ends daemon threads that still come back from Zenoh calls (the plant's
    servers, the merged subscribers' callbacks) with ``pthread_exit``, whose forced unwinding
    through Zenoh's Rust frames aborted a finished ``hswarm run`` ("FATAL: exception not
    rethrown", exit -6, once in a full test run).  Everything a command writes is written and
    closed before it returns."""
    if OPENED[0]:
        _exit_now(rc)
    sys.exit(rc)


def _exit_now(rc: int) -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(rc)


def _ephemeral_range() -> tuple[int, int]:
    """The kernel's range for outgoing connections' local ports (Linux; a common default)."""
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 32768, 60999


def free_port(host: str = "127.0.0.1", *, tries: int = 200) -> int:
    """A TCP port that is free right now on ``host`` (for tests and ``hswarm run``).

    Chosen *below* the ephemeral range: a peer that keeps reconnecting to a loopback port in that
    range before anyone listens can be handed the same port as its own source port and connect
    to itself (TCP simultaneous open), which then keeps the listener from binding.
    """
    lo_eph, _ = _ephemeral_range()
    lo, hi = 10000, max(10001, lo_eph - 1)
    rng = random.Random()
    for _ in range(tries):
        port = rng.randrange(lo, hi)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # fall back to the kernel's pick
        s.bind((host, 0))
        return int(s.getsockname()[1])


def endpoints(conf: zenoh.Config, which: str) -> list[str]:
    """The ``listen`` or ``connect`` endpoints of a configuration (for messages and checks)."""
    raw = json.loads(conf.get_json(f"{which}/endpoints"))
    if isinstance(raw, dict):  # per-mode form {"router": [...], "peer": [...]}
        mode = json.loads(conf.get_json("mode")) or "peer"
        raw = raw.get(mode, [])
    return list(raw or [])
