"""The runtime's options as data: one frozen dataclass per role, one field per option.

Each field's docstring *is* its ``--help`` (as in CleanRL's ``Args``); the parsers of ``hswarm
run``, ``hswarm plant``, ``hswarm agent`` and ``hswarm cluster run`` are generated from the
fields (:func:`add_arguments`), the argv that starts a child process is ``opts.to_argv()`` and
``Options.from_args(ns)`` reads it back -- exact inverses (``tests/test_options.py`` checks the
round trip over every field with hypothesis).  Validation lives here too: ``__post_init__`` runs
:meth:`Options.check`, so an options value that exists is one the runtime can honour; a
combination it cannot honour is refused with one line naming both options
(:class:`OptionError`), before any process starts.  Callbacks (progress, on-step, messages)
travel apart, in :class:`Hooks`.

Adding a runtime option is one field (with its docstring) plus the code that reads it::

    deadline_ms: float = 50.0
    \"\"\"wait this long for a step's bits\"\"\"

gives ``--deadline-ms`` to every parser built from the class, carries it to the children that
take it, and prints it in the summary's ``options`` (:meth:`Options.as_dict`).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import math
import os
import re
import textwrap
import types
import typing
from collections.abc import Callable, Iterable
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from agents import deciders, wire


class OptionError(ValueError):
    """An option, or a combination of options, the runtime cannot honour (one line, the fix)."""


# ====================================================================== field metadata
def opt(default: Any = MISSING, *, flag: str | None = None, short: str | None = None,
        metavar: str | None = None, parse: Callable[[str], Any] | None = None,
        show: Callable[[Any], str] | None = None, positional: bool = False,
        hidden: bool = False, group: str | None = None) -> Any:
    """A field with command-line metadata: ``flag`` (default ``--field-name``), ``short``
    (e.g. ``-v``), ``parse``/``show`` (text <-> value for one item; inverses), ``positional``,
    ``hidden`` (parsed, not listed in ``--help``: programmatic options), ``group`` (the help
    section)."""
    meta = {"flag": flag, "short": short, "metavar": metavar, "parse": parse, "show": show,
            "positional": positional, "hidden": hidden, "group": group}
    if default is MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Field name -> the docstring under it, over ``cls`` and its dataclass bases."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # no source (frozen app): no help text, same parser
            continue
        body = tree.body[0].body  # type: ignore[attr-defined]
        for a, b in zip(body, body[1:]):
            if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)
                    and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
                    and isinstance(b.value.value, str)):
                out[a.target.id] = " ".join(b.value.value.split())
    return out


@dataclass(frozen=True)
class _Spec:
    """How one field reads and writes on a command line."""

    name: str
    flags: tuple[str, ...]
    kind: str  # "flag" (bool), "one", "many" (repeatable), "positional"
    parse: Callable[[str], Any]
    show: Callable[[Any], str]
    choices: tuple | None
    default: Any
    required: bool
    metavar: str | None
    hidden: bool
    group: str | None


def _show_float(x: float) -> str:
    return repr(float(x))  # repr round-trips every finite float exactly


def _base(tp) -> tuple[Any, bool, bool]:
    """``(scalar type, optional, repeated)`` of a field annotation."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    optional = False
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        optional = True
        rest = [a for a in args if a is not type(None)]
        tp = rest[0]
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return args[0], optional, True
    return tp, optional, False


@functools.cache
def specs(cls: type) -> tuple[_Spec, ...]:
    """The command-line form of every field of ``cls``."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in fields(cls):
        m = f.metadata
        tp, _, many = _base(hints[f.name])
        choices = typing.get_args(tp) if typing.get_origin(tp) is Literal else None
        parse = m.get("parse") or (str if choices else
                                   {int: int, float: float, str: str, bool: bool}.get(tp, str))
        show = m.get("show") or (_show_float if tp is float else str)
        default = (f.default if f.default is not MISSING else
                   f.default_factory() if f.default_factory is not MISSING else MISSING)
        if m.get("positional"):
            kind = "positional"
        elif tp is bool and not many:
            kind = "flag"
            if default is not False:
                raise TypeError(f"{cls.__name__}.{f.name}: a bool option defaults to False "
                                "(name it for what the flag turns on)")
        else:
            kind = "many" if many else "one"
        flag = m.get("flag") or "--" + f.name.replace("_", "-")
        flags = (m["short"], flag) if m.get("short") else (flag,)
        out.append(_Spec(f.name, flags, kind, parse, show, choices, default,
                         default is MISSING, m.get("metavar"), bool(m.get("hidden")),
                         m.get("group")))
    return tuple(out)


def add_arguments(parser: argparse.ArgumentParser, cls: type, *,
                  skip: Iterable[str] = ()) -> None:
    """Add every field of ``cls`` (but ``skip``) to ``parser``: the generated ``--help``."""
    docs, groups = field_docs(cls), {}
    for s in specs(cls):
        if s.name in skip:
            continue
        target = parser
        if s.group:
            if s.group not in groups:
                groups[s.group] = parser.add_argument_group(s.group)
            target = groups[s.group]
        helptext = argparse.SUPPRESS if s.hidden else docs.get(s.name, "")
        if s.kind == "positional":
            target.add_argument(s.name, type=s.parse, help=helptext, metavar=s.metavar)
        elif s.kind == "flag":
            target.add_argument(*s.flags, dest=s.name, action="store_true", help=helptext)
        else:
            many = s.kind == "many"
            hint = "" if s.hidden or many or s.default in (MISSING, None) else \
                f" (default {s.show(s.default)})"
            target.add_argument(
                *s.flags, dest=s.name, type=s.parse, choices=s.choices,
                action="append" if many else "store", default=None,
                required=s.required, metavar=s.metavar,
                help=helptext if s.hidden else helptext + hint + (" (repeatable)"
                                                                  if many else ""))


@functools.cache
def _bases(cls: type) -> tuple[tuple[Any, bool, bool], ...]:
    """:func:`_base` of every field of ``cls``, in :func:`specs` order."""
    hints = typing.get_type_hints(cls)
    return tuple(_base(hints[f.name]) for f in fields(cls))


def _is_a(x: Any, tp: Any) -> bool:
    """Whether ``x`` is a value of the field type ``tp`` (a float field takes an int; a bool
    is no int)."""
    if typing.get_origin(tp) is Literal:
        return x in typing.get_args(tp)
    if tp is float:
        return isinstance(x, int | float) and not isinstance(x, bool)
    if tp is int:
        return isinstance(x, int) and not isinstance(x, bool)
    if tp in (str, bool):
        return isinstance(x, tp)
    return True  # structured items (--set pairs) are checked by their role


class Options:
    """Behaviour shared by the option dataclasses: check, argv, parse, replace, echo."""

    def __post_init__(self) -> None:
        for sp in specs(type(self)):  # friendly forms: a path for a file name, a list for items
            v = getattr(self, sp.name)
            if isinstance(v, os.PathLike):
                object.__setattr__(self, sp.name, os.fspath(v))
            elif sp.kind == "many" and isinstance(v, list):
                object.__setattr__(self, sp.name, tuple(os.fspath(x) if isinstance(
                    x, os.PathLike) else x for x in v))
        self.check()

    def check(self) -> None:
        """Refuse what the runtime cannot honour (:class:`OptionError`); subclasses extend.
        Here: every value has its field's type (a programmatic caller gets the same refusal
        as the command line)."""
        for s, (tp, optional, many) in zip(specs(type(self)), _bases(type(self)),
                                           strict=True):
            v = getattr(self, s.name)
            items = v if many else (v,)
            if many and not isinstance(v, tuple):
                raise OptionError(f"{s.flags[-1]} {v!r}: give a tuple of values")
            for x in items:
                if x is None and (optional or many):
                    continue
                if not _is_a(x, tp):
                    raise OptionError(f"{s.flags[-1] if s.kind != 'positional' else s.name} "
                                      f"{x!r}: need {getattr(tp, '__name__', tp)}")

    @classmethod
    def parser(cls, prog: str | None = None) -> argparse.ArgumentParser:
        p = argparse.ArgumentParser(prog=prog, description=(cls.__doc__ or "").strip())
        add_arguments(p, cls)
        return p

    @classmethod
    def from_args(cls, ns: argparse.Namespace | dict, **extra):
        """The options of a parsed namespace (fields missing from it keep their defaults;
        ``extra`` overrides); validated."""
        src = vars(ns) if isinstance(ns, argparse.Namespace) else dict(ns)
        kw: dict[str, Any] = {}
        for s in specs(cls):
            if s.name not in src or src[s.name] is None:
                continue
            v = src[s.name]
            kw[s.name] = tuple(v) if s.kind == "many" else v
        kw.update(extra)
        return cls(**kw)

    @classmethod
    def parse(cls, argv: list[str]):
        """``from_args(parser().parse_args(argv))``."""
        return cls.from_args(cls.parser().parse_args(argv))

    def to_argv(self, *, skip: Iterable[str] = ()) -> list[str]:
        """The command line that :meth:`from_args` reads back as these options (fields at
        their defaults are left out; ``skip``: fields the receiving role does not take)."""
        out: list[str] = []
        for s in specs(type(self)):
            if s.name in skip:
                continue
            v = getattr(self, s.name)
            if s.kind == "positional":
                out.insert(0, s.show(v))
                continue
            if not s.required and v == s.default:
                continue
            flag = s.flags[-1]
            if s.kind == "flag":
                out.append(flag)
            else:
                for item in (v if s.kind == "many" else (v,)):
                    text = s.show(item)  # a value that looks like an option travels as --f=v
                    out += [f"{flag}={text}"] if text.startswith("-") else [flag, text]
        return out

    def replace(self, **changes):
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Every option as JSON-ready data (the summary's ``options``)."""
        out = {}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            out[f.name] = [list(x) if isinstance(x, tuple) else x for x in v] \
                if isinstance(v, tuple) else v
        return out


def _one_of(value: str, allowed: Iterable[str], option: str) -> None:
    allowed = tuple(allowed)
    if value not in allowed:
        raise OptionError(f"{option} {value!r} is unknown: use one of {', '.join(allowed)}")


def _prob(value: float, option: str) -> None:
    if not (0.0 <= value <= 1.0):
        raise OptionError(f"{option} {value:g}: need a probability in [0, 1]")


def _positive(value: float | None, option: str, what: str = "> 0") -> None:
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise OptionError(f"{option} {value}: need a finite number {what}")


# ====================================================================== --set KEY=VALUE
def domain_param(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--set``: the value as a Python literal (int, float, bool, ...) or,
    failing that, the string (``argparse.ArgumentTypeError`` without ``=``)."""
    key, sep, value = text.partition("=")
    if not sep or not re.fullmatch(r"[A-Za-z_][\w.-]*", key):
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. n=8)")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value


def show_param(item: tuple[str, object]) -> str:
    """The inverse of :func:`domain_param`: a string that is not a literal travels bare, any
    other value as its ``repr`` (a float's repr round-trips exactly)."""
    key, value = item
    if isinstance(value, str):
        try:
            ast.literal_eval(value)
        except (ValueError, SyntaxError):
            return f"{key}={value}"
    return f"{key}={value!r}"


# ====================================================================== --fault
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
        if not ok or not all(math.isfinite(x) for x in (f.ms, f.p)):
            raise ValueError
    except ValueError:
        raise OptionError(f"--fault {spec!r} is invalid: {_FAULT_HELP}") from None
    return f


# ====================================================================== the roles
@dataclass(frozen=True, kw_only=True)
class ZenohOptions(Options):
    """Where a process meets the others on the bus (:mod:`agents.session`)."""

    zenoh_config: str | None = opt(None, metavar="FILE.json5", group="zenoh")
    """Zenoh configuration file replacing the embedded loopback peer default (examples in
    deploy/zenoh/)"""
    listen: tuple[str, ...] = opt((), metavar="ENDPOINT", group="zenoh")
    """endpoint to listen on, e.g. tcp/0.0.0.0:7460 (overrides the config)"""
    connect: tuple[str, ...] = opt((), metavar="ENDPOINT", group="zenoh")
    """endpoint to connect to, e.g. tcp/10.0.0.5:7447 (overrides the config)"""
    plane: tuple[str, ...] = opt((), metavar="ENDPOINT", group="zenoh")
    """a redundant plane: one Zenoh session per --plane (give two or more), each meeting the
    others at ENDPOINT only -- an independent router's (client mode), or, in peer mode, the
    plant's listener; every message goes on every plane and second copies are discarded, so
    losing a plane changes nothing but its counters (agents/bus.py)"""
    cfg: tuple[str, ...] = opt((), metavar="KEY:VALUE", group="zenoh")
    """set one configuration key to a JSON5 value, as zenohd does, e.g.
    'transport/auth/usrpwd/user:"agent_3"' (applied last)"""

    def check(self) -> None:
        super().check()
        if self.plane:
            if self.listen or self.connect:
                raise OptionError("--plane sets each plane's endpoint: drop --listen/--connect")
            if len(self.plane) < 2:
                raise OptionError("--plane given once: redundant planes need two or more (one "
                                  "endpoint is --connect)")
            if len(set(self.plane)) != len(self.plane):
                raise OptionError(f"--plane endpoints repeat ({', '.join(self.plane)}): each "
                                  "plane needs its own router or listener")
        for item in self.cfg:
            key, sep, _ = item.partition(":")
            if not sep or not key:
                raise OptionError(f"--cfg {item!r} is not KEY:VALUE, e.g. 'mode:\"client\"'")

    @property
    def zenoh(self) -> dict[str, Any]:
        """The keyword arguments of :func:`agents.session.make_config` (None: not given)."""
        return {"zenoh_config": self.zenoh_config, "listen": list(self.listen) or None,
                "connect": list(self.connect) or None, "cfg": list(self.cfg)}

    @property
    def own_auth(self) -> bool:
        """The configuration sets authentication itself (``--cfg transport/auth/...``)."""
        return any("transport/auth" in c for c in self.cfg)


@dataclass(frozen=True, kw_only=True)
class SwarmOptions(Options):
    """What a plant runs: shared by ``hswarm plant``, ``hswarm run`` and ``hswarm cluster run``."""

    swarm: str = "demo"
    """swarm name (keys hswarm/NAME/...)"""
    agents: int | None = opt(None, metavar="N")
    """number of agents (contiguous groups of dimensions; default one per action variable,
    16 = one per bit for the bicycle)"""
    groups: str | None = opt(None, metavar="DIMS;DIMS")
    """explicit dimension groups, e.g. '0-7;8-15' (overrides --agents)"""
    steps: int | None = None
    """steps to run (default: the domain's test length)"""
    deadline_ms: float = 50.0
    """wait this long for a step's bits"""
    gather: Literal["all", "first"] = "all"
    """all: wait for every live agent's bits; first: step as soon as every dimension has a
    copy (with --replicas: the hedged request, slower copies come late; with an ensemble: a copy
    from every member)"""
    replicas: int = opt(1, metavar="K")
    """copies of every dimension, each on a different agent (agent i also holds the groups of
    the K-1 agents before it); the plant decides each dimension by the sign of the sum of the
    margins that arrived (1: no copies)"""
    realtime: bool = False
    """keep the domain's clock: one step per control interval, gathered until the period ends
    (or --deadline-ms, if sooner); the plant never waits longer"""
    fallback: Literal["hold", "zero", "central"] = "hold"
    """what decides a dimension none of whose copies arrived in time: hold its last bit, zero
    (the neutral action's bit), central (the plant's own decision of the same policy: a degraded
    mode, reported as DEGRADED)"""
    seed: int = 0
    """env seed"""
    domain_params: tuple[tuple[str, Any], ...] = opt(
        (), flag="--set", metavar="KEY=VALUE", parse=domain_param, show=show_param)
    """a domain parameter of the env, e.g. n=8 for the chain; the policy must have been
    trained with the same"""
    wait_timeout: float = 60.0
    """seconds to wait for the agents"""
    json: str | None = opt(None, metavar="PATH")
    """write the summary as JSON here"""
    restart: bool = False
    """when an episode ends (the test length, or a fall), start the next one until --steps are
    done (measurements over many steps; the summary counts episodes, and terminated says
    whether the last one fell)"""
    quiet: bool = False
    """no live progress lines"""
    verbose: bool = opt(False, short="-v")
    """log joins, deaths, drops"""

    def check(self) -> None:
        super().check()
        wire.check_name(self.swarm, "--swarm")
        if self.agents is not None and self.agents < 1:
            raise OptionError(f"--agents {self.agents} is invalid: need at least 1")
        if self.groups is not None:
            wire.parse_groups(self.groups)
        if self.steps is not None and self.steps < 1:
            raise OptionError(f"--steps {self.steps} is invalid: need at least 1")
        _positive(self.deadline_ms, "--deadline-ms")
        _positive(self.wait_timeout, "--wait-timeout")
        if self.replicas < 1:
            raise OptionError(f"--replicas {self.replicas} is invalid: need at least 1")
        _one_of(self.gather, ("all", "first"), "--gather")
        _one_of(self.fallback, ("hold", "zero", "central"), "--fallback")
        for item in self.domain_params:
            if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str)):
                raise OptionError(f"--set {item!r}: give KEY=VALUE, e.g. n=8")
            if isinstance(item[1], float) and not math.isfinite(item[1]):
                raise OptionError(f"--set {item[0]}={item[1]}: a parameter must be finite")

    @property
    def group_spec(self):
        """``--groups`` as lists, else ``--agents`` (an int), else None (one per variable)."""
        return wire.parse_groups(self.groups) if self.groups else self.agents

    def steps_of(self, domain_max_steps: int) -> int:
        """The number of steps the run takes."""
        return int(self.steps or domain_max_steps)


@dataclass(frozen=True, kw_only=True)
class PlantOptions(SwarmOptions, ZenohOptions):
    """``hswarm plant DOMAIN --policy FILE``: host the swarm env, serve the policy, aggregate
    the bits (the agents are started elsewhere)."""

    domain: str = opt(positional=True)
    """domain name: bicycle, pendulum, double_integrator, chain"""
    policy: str = opt(metavar="FILE")
    """policy file to serve"""


@dataclass(frozen=True, kw_only=True)
class RunOptions(SwarmOptions, ZenohOptions):
    """``hswarm run DOMAIN``: the plant here, every decider its own process, one summary."""

    domain: str = opt(positional=True)
    """domain name: bicycle, pendulum, double_integrator, chain"""
    policy: tuple[str, ...] = opt((), metavar="FILE")
    """use this policy instead of training; repeated (K files of H policies of one feature
    map): their ensemble, one member per copy of every dimension (--replicas K)"""
    ensemble: int | None = opt(None, metavar="K")
    """train K H-ALP policies on bootstrap resamples of the same samples (method h-alp-ensK,
    2..9) and let copy r of every dimension be decided by member r: the plant's soft vote is the
    ensemble's decision (implies --replicas K)"""
    coordination: Literal["h", "sequential", "central"] = "h"
    """h: every agent decides at once (H policy); sequential: a P&L-2011 TreePolicy, one group
    of levels per agent in a chain; central: one process decides every bit
    (docs/coordination.md)"""
    fault: tuple[str, ...] = opt((), metavar="SPEC")
    """inject a fault: kill:AGENT@STEP, restart:AGENT@STEP, freeze:AGENT@STEP+MS,
    drop:AGENT:P, delay:AGENT:MS, flip:P; the summary lists them and agreement_after_faults"""
    record: str | None = opt(None, metavar="FILE.npz")
    """record every transition (s, a, r, s', done) exactly as the plant applied it (the
    samples format of envs.collect and hswarm train)"""
    explore: float = opt(0.0, metavar="EPS")
    """each agent answers a state with random bits with probability EPS (with --record:
    exploration data)"""
    swap_policy: str | None = opt(None, metavar="FILE")
    """swap this policy in live, without stopping (with --swap-at): announced about 1 s ahead,
    every agent fetches and verifies it and switches at exactly that step"""
    swap_at: int | None = opt(None, metavar="STEP")
    """the step from which --swap-policy decides"""
    no_auth: bool = False
    """do not give this run a per-run secret (by default, on the embedded loopback star, every
    process authenticates with one, so no other local process can join)"""
    routers: int = opt(0, metavar="N")
    """start N hswarm router processes on loopback (router0, ...) and make every process their
    client; N >= 2: redundant planes (every process holds a session to each, agents/bus.py), so
    --fault kill:router0@STEP changes only counters"""
    security: Literal["secret", "acl", "mtls"] = "secret"
    """secret: per-run Zenoh user/password secrets -- on the loopback star with --coordination
    h one per process, and the plant's own session enforces the key table's access control (an
    agent can put only its own bits); with --routers, sequential or central, one shared by the
    run's processes; acl: the run's routers (--routers, at least 1) enforce the key table's
    access control and every process authenticates as itself (its own per-run password, handed
    through its environment); mtls: the same with a per-run CA and a certificate per process
    (common name = its name) over TLS links"""
    # programmatic options (benchmarks, tests): on the command line, not in --help
    echo: bool = opt(False, hidden=True)
    """h agents answer with fixed bits (the transport floor of hswarm bench swarm)"""
    warmup: int = opt(0, hidden=True)
    """the first steps not counted in the latency percentiles"""
    chunk_bytes: int = opt(wire.CHUNK_BYTES, hidden=True)
    """the size of the policy chunks the plant serves"""
    every: int = opt(500, hidden=True)
    """steps between progress lines"""
    workdir: str | None = opt(None, hidden=True)
    """where the children's logs and reports go (default: a temporary directory)"""
    auth: Literal["default", "on", "off"] = opt("default", hidden=True)
    """the per-run secret: default (on for our own star or routers), on, off (= --no-auth)"""

    def check(self) -> None:
        super().check()
        mode = self.coordination
        _one_of(mode, deciders.MODES, "--coordination")
        _one_of(self.auth, ("default", "on", "off"), "auth")
        faults = self.faults
        if self.replicas != 1 and mode != "h":
            raise OptionError(f"--replicas {self.replicas} with --coordination {mode}: copies "
                              "are for --coordination h")
        if mode != "h" and (self.zenoh_config or self.connect or self.plane or self.routers):
            raise OptionError(
                f"--coordination {mode} runs on the embedded loopback star only: drop "
                "--zenoh-config/--connect/--plane/--routers (or use --coordination h)")
        if mode != "h" and self.listen and not all(
                ep.startswith("tcp/127.0.0.1:") for ep in self.listen):
            raise OptionError(f"--listen {self.listen[0]} with --coordination {mode}: "
                              "coordination runs use tcp/127.0.0.1:PORT")
        if not 0 <= self.routers <= 4:
            raise OptionError(f"--routers {self.routers}: use 0 (the plant listens) to 4")
        if self.routers and (self.plane or self.listen or self.connect):
            raise OptionError("--routers starts the routers and sets every endpoint: drop "
                              "--plane/--listen/--connect")
        if self.ensemble is not None and not 2 <= self.ensemble <= 9:
            raise OptionError(f"--ensemble {self.ensemble} is invalid: need 2..9 members")
        if self.ensemble is not None and self.policy:
            raise OptionError("--ensemble K with --policy: --ensemble trains the members; to "
                              "run given policies as an ensemble, repeat --policy FILE instead")
        if self.ensemble is not None and mode != "h":
            raise OptionError(f"--ensemble with --coordination {mode}: an ensemble's members "
                              "decide one copy each of every dimension (use --coordination h)")
        _prob(self.explore, "--explore")
        kind = "echo" if self.echo else deciders.KIND_OF_MODE[mode]
        if self.explore and "explore" not in deciders.SUPPORTS[kind]:
            raise OptionError(f"--explore {self.explore:g} with --coordination {mode}"
                              f"{' (echo)' if self.echo else ''}: its deciders do not explore "
                              "(drop --explore, or use --coordination h or central)")
        for f in faults:
            if f.kind in ("drop", "delay") and f.kind not in deciders.SUPPORTS[kind]:
                raise OptionError(f"--fault {f} with --coordination {mode}"
                                  f"{' (echo)' if self.echo else ''}: its deciders cannot "
                                  f"{f.kind} answers (use --coordination h or central)")
            if re.fullmatch(r"router\d+", f.agent) and not f.at_step:
                raise OptionError(f"--fault {f}: a router can be killed, frozen or restarted "
                                  "at a step, not given drop or delay")
            if re.fullmatch(r"router\d+", f.agent) and int(f.agent[6:]) >= self.n_routers:
                raise OptionError(f"--fault {f} with --routers {self.routers}: this run starts "
                                  f"no {f.agent}")
        if (self.swap_policy is None) != (self.swap_at is None):
            raise OptionError("--swap-policy FILE and --swap-at STEP go together")
        if self.swap_policy is not None and mode == "sequential":
            raise OptionError("--swap-policy with --coordination sequential: a live swap is "
                              "for H policies (--coordination h or central)")
        if self.swap_at is not None and self.swap_at < 1:
            raise OptionError(f"--swap-at {self.swap_at}: give a step of the run (>= 1)")
        if ((self.plane or self.connect) and not (self.zenoh_config or self.own_auth)
                and self.auth != "off" and not self.no_auth and self.security == "secret"):
            which = "--plane" if self.plane else "--connect"
            raise OptionError(f"{which} {(self.plane or self.connect)[0]} without credentials: "
                              "the run would be unauthenticated on someone else's bus; give the "
                              "routers' credentials (--cfg 'transport/auth/usrpwd/user:\"{who}\"' "
                              "and its password, or --zenoh-config FILE), use --routers N (our "
                              "own, with a per-run secret), or say --no-auth")
        _one_of(self.security, ("secret", "acl", "mtls"), "--security")
        if self.security != "secret":
            if mode != "h":
                raise OptionError(f"--security {self.security} with --coordination {mode}: the "
                                  "key table's access control has identities for the plant and "
                                  "H agents only (use --coordination h)")
            if self.zenoh_config or self.connect or self.plane or self.listen:
                raise OptionError(f"--security {self.security} starts its own routers: drop "
                                  "--zenoh-config/--connect/--plane/--listen")
            if self.no_auth or self.auth == "off":
                raise OptionError(f"--security {self.security} with --no-auth: an access-"
                                  "controlled run authenticates every process")
        if self.every < 1 or self.warmup < 0 or self.chunk_bytes < 1024:

            raise OptionError("every >= 1, warmup >= 0 and chunk_bytes >= 1024")
        for path, option in ((self.record, "--record"), (self.json, "--json")):
            if path is not None and not str(path).strip():
                raise OptionError(f"{option} needs a file name")

    @property
    def n_routers(self) -> int:
        """The routers this run starts (``--security acl|mtls`` needs at least one)."""
        return max(self.routers, 1) if self.security != "secret" else self.routers

    @property
    def faults(self) -> list[Fault]:
        """``--fault`` as :class:`Fault` s."""
        return [parse_fault(f) for f in self.fault]

    @property
    def secret(self) -> bool:
        """Whether this run carries a per-run secret: by default on our own loopback star or
        routers; someone else's configuration (a file, --connect, --plane, --cfg auth) keeps its
        own."""
        if self.security != "secret":  # every process authenticates as itself instead
            return False
        if self.auth != "default" or self.no_auth:
            return self.auth == "on" and not self.no_auth
        return not (self.zenoh_config or self.connect or self.plane or self.own_auth)

    def check_outputs(self) -> None:
        """Every output path can be written, before the swarm starts (:class:`OptionError`)."""
        for path, option in ((self.record, "--record"), (self.json, "--json")):
            if path is not None:
                check_writable(path, option)


def check_writable(path: str | Path, option: str) -> None:
    """``option``'s file can be created where it is asked for (its directory exists and is
    writable), so a finished run cannot lose its output (:class:`OptionError`)."""
    p = Path(path).expanduser()
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise OptionError(f"{option} {path}: is a directory; give a file name")
    if not parent.is_dir():
        raise OptionError(f"{option} {path}: the directory {parent} does not exist; create it "
                          "or write elsewhere")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise OptionError(f"{option} {path}: not writable here; write elsewhere")


@dataclass(frozen=True, kw_only=True)
class AgentOptions(ZenohOptions):
    """``hswarm agent``: one decision process -- the state in, its bits out."""

    swarm: str
    """swarm name (the key prefix hswarm/NAME)"""
    agent: str | None = None
    """this agent's id, e.g. agent_1 (not for --decider central)"""
    dims: str | None = None
    """global dimensions held, e.g. 8-15 (not for central)"""
    copies: str | None = None
    """with an ensemble policy: the copy (member) index of each --dims entry, e.g. 0,0,1,1
    (hswarm run --ensemble sets it)"""
    decider: Literal["h", "chain", "central", "echo"] = "h"
    """h: this agent's H comparisons; chain: consecutive levels of a tree policy after --prev
    (--coordination sequential); central: every agent's bits (--names, --groups); echo: fixed
    bits, the transport floor of hswarm bench swarm"""
    prev: str | None = None
    """chain: the agent before this one (none for the first)"""
    next: str | None = None
    """chain: the agent after this one (none for the last)"""
    names: str | None = None
    """central: the agent ids, comma-separated"""
    groups: str | None = None
    """central: their dims, e.g. '0-7;8-15'"""
    policy: str | None = opt(None, metavar="FILE")
    """policy file (else fetched from the bus)"""
    policy_id: str | None = opt(None, metavar="SHA256")
    """require this policy id (checked after fetching); none: the plant's current policy"""
    fetch_timeout: float = 30.0
    """seconds to wait for the policy"""
    report: str | None = opt(None, metavar="FILE")
    """write the exit report (JSON) here"""
    exit_with_parent: bool = False
    """stop (as on SIGTERM) when the parent process dies (hswarm run sets this, so an agent
    never outlives a killed launcher)"""
    verbose: bool = opt(False, short="-v")
    """log every join and drop"""
    drop: float = opt(0.0, metavar="P", group="fault injection (set by hswarm run --fault)")
    """skip each publication with probability P"""
    delay_ms: float = opt(0.0, metavar="MS", group="fault injection (set by hswarm run --fault)")
    """hold each answer MS milliseconds before publishing it"""
    seed: int | None = opt(None, metavar="N")
    """seed of the --drop and --explore draws (mixed with the agent's name; hswarm run passes
    its --seed); default: fresh entropy"""
    explore: float = opt(0.0, metavar="EPS")
    """answer a state with uniformly random bits with probability EPS (exploration for
    recording: hswarm run --record --explore)"""
    echo_floor: bool = opt(False, hidden=True)
    """the name of --decider echo before --decider existed (kept for scripts)"""

    def check(self) -> None:
        super().check()
        wire.check_name(self.swarm, "--swarm")
        kind = "echo" if self.echo_floor else self.decider
        _one_of(kind, deciders.KINDS, "--decider")
        _prob(self.explore, "--explore")
        _prob(self.drop, "--drop")
        if not (0 <= self.delay_ms <= 60_000):
            raise OptionError(f"--delay-ms {self.delay_ms:g}: need 0..60000 ms")
        _positive(self.fetch_timeout, "--fetch-timeout")
        for what, value in (("explore", self.explore), ("drop", self.drop),
                            ("delay", self.delay_ms)):
            if value and what not in deciders.SUPPORTS[kind]:
                raise OptionError(f"--{what.replace('delay', 'delay-ms')} with --decider {kind}:"
                                  f" the {kind} decider does not {what} (use --decider h or "
                                  "central)")
        if kind == "central":
            if not (self.names and self.groups):
                raise OptionError("--decider central needs --names a,b,... and --groups "
                                  "'0-7;8-15'")
            names = [wire.check_name(a, "--names") for a in self.names.split(",")]
            if len(names) != len(wire.parse_groups(self.groups)):
                raise OptionError(f"--names gives {len(names)} names but --groups "
                                  f"{len(wire.parse_groups(self.groups))} groups")
        else:
            if not (self.agent and self.dims):
                raise OptionError(f"--decider {kind} needs --agent NAME and --dims (e.g. 8-15)")
            wire.check_name(self.agent, "--agent")
            dims = wire.parse_dims(self.dims)
            if self.copies is not None:
                try:
                    copies = [int(c) for c in self.copies.split(",")]
                except ValueError:
                    raise OptionError(f"--copies {self.copies!r} is invalid: give comma-"
                                      "separated copy indices, one per --dims entry") from None
                if len(copies) != len(dims) or min(copies) < 0:
                    raise OptionError(f"--copies {self.copies!r}: give one copy index >= 0 per "
                                      f"--dims entry ({len(dims)})")
        for name in ("prev", "next"):
            if getattr(self, name):
                if kind != "chain":
                    raise OptionError(f"--{name} is for --decider chain only")
                wire.check_name(getattr(self, name), f"--{name}")

    @property
    def kind(self) -> str:
        """The decider kind (``--echo-floor`` is ``echo``)."""
        return "echo" if self.echo_floor else self.decider

    @property
    def name(self) -> str:
        """The process's name: the agent id, or ``central``."""
        return deciders.CENTRAL if self.kind == "central" else str(self.agent)

    @property
    def speakers(self) -> list[tuple[str, tuple[int, ...]]]:
        """``(agent, dims)`` of every agent this process answers for."""
        if self.kind == "central":
            return [(a, tuple(g)) for a, g in zip(self.names.split(","),  # type: ignore[union-attr]
                                                   wire.parse_groups(self.groups), strict=True)]
        return [(str(self.agent), tuple(wire.parse_dims(self.dims)))]

    @property
    def copy_indices(self) -> list[int] | None:
        return None if self.copies is None else [int(c) for c in self.copies.split(",")]


@dataclass(frozen=True, kw_only=True)
class ClusterOptions(SwarmOptions):
    """``hswarm cluster up|down|status|run|faults|scale``: a virtual cluster of network
    namespaces (one per router, the plant, each agent host), every process over mutual TLS."""

    action: Literal["up", "down", "status", "run", "faults", "scale"] = opt(positional=True)
    """up: build the namespaces and links; down: stop and remove them; status: what exists; run:
    build, run a swarm across it over mutual TLS, tear down; faults: the fault drills; scale:
    the scaling rows"""
    name: str | None = None
    """cluster name (namespace prefix; default random)"""
    agent_hosts: int = 4
    """agent host namespaces"""
    routers: int = 1
    """1 or 2 routers; with 2, every process holds a session to each (redundant planes,
    --plane) unless --failover"""
    failover: bool = False
    """run: with 2 routers, link them and let each client fail over between them (Zenoh's one
    session at a time) instead of planes"""
    policy: str | None = opt(None, metavar="FILE")
    """run, faults, scale: the policy file the plant serves"""
    domain: str = "bicycle"
    """run, scale: the plant's domain (the policy's)"""
    explore: float = opt(0.0, metavar="EPS")
    """run: each agent answers a state with random bits with probability EPS"""
    workdir: str | None = None
    """run: keep logs, certificates and reports here"""
    scenario: tuple[str, ...] = ()
    """faults: the scenarios to run (default all)"""
    plant_nice: int = 0
    """faults: run the plant at this nice value (e.g. -10)"""
    counts: str | None = opt(None, metavar="N,N,...")
    """scale: agent counts, e.g. 1,2,4,8,16"""
    agents: int | None = opt(16, metavar="N")
    """run: agents (contiguous groups of dimensions)"""
    steps: int | None = 3000
    """run: steps"""
    wait_timeout: float = 120.0
    """seconds to wait for the agents"""

    def check(self) -> None:
        super().check()
        if self.routers not in (1, 2):
            raise OptionError(f"--routers {self.routers}: a cluster has 1 or 2 routers")
        if self.agent_hosts < 1:
            raise OptionError(f"--agent-hosts {self.agent_hosts}: need at least 1")
        _prob(self.explore, "--explore")
        if self.failover and self.routers != 2:
            raise OptionError("--failover with --routers 1: fail-over needs two routers")
        if self.counts is not None:
            try:
                ok = all(int(c) >= 1 for c in self.counts.split(","))
            except ValueError:
                ok = False
            if not ok:  # an explicit check: an assert would vanish under python -O
                raise OptionError(f"--counts {self.counts!r}: give agent counts, e.g. "
                                  "1,2,4,8,16")

    @property
    def agent_counts(self) -> list[int]:
        return [int(c) for c in (self.counts or "1,2,4,8,16").split(",")]


# ====================================================================== callbacks
@dataclass
class Hooks:
    """What travels beside the options: callables, never printed or sent.

    ``progress(plant)`` every ``RunOptions.every`` steps; ``on_step(plant, procs)`` after every
    step (returning ``False`` ends the run; tests kill, restart and inject there); ``say(text)``
    for the orchestrator's messages."""

    progress: Callable | None = None
    on_step: Callable | None = None
    say: Callable[[str], None] | None = None


def options_table(cls: type) -> str:
    """The markdown table of ``cls``'s options (flag, default, help): the docs' option list."""
    docs = field_docs(cls)
    rows = ["| option | default | what it does |", "| --- | --- | --- |"]
    for s in specs(cls):
        if s.hidden:
            continue
        flag = s.name.upper() if s.kind == "positional" else ", ".join(s.flags)
        default = ("(required)" if s.required else "off" if s.kind == "flag"
                   else "-" if s.default in (None, ()) else s.show(s.default))
        rows.append(f"| `{flag}` | {default} | {docs.get(s.name, '')} |")
    return "\n".join(rows)
