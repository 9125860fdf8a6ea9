"""agents/options.py: the runtime's options as data.

The parsers are generated from the fields, ``to_argv`` and ``from_args`` are exact inverses over
every field (hypothesis), and a combination the runtime cannot honour is refused by the options
themselves, naming both options, before any process starts (the CLI checks: exit 2, no
traceback, nothing trained).
"""

from __future__ import annotations

import dataclasses
import string
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from agents import deciders, launcher, wire
from agents.options import (
    AgentOptions,
    ClusterOptions,
    OptionError,
    PlantOptions,
    RunOptions,
    ZenohOptions,
    field_docs,
    options_table,
    specs,
)
from hswarm.lab.run import TrainOptions

NAME = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,8}", fullmatch=True)
TEXT = st.text(alphabet=string.ascii_letters + string.digits + "_-./:= '\"", min_size=1,
               max_size=12)
DIMS = st.lists(st.integers(0, 40), min_size=1, max_size=6, unique=True).map(
    lambda xs: wire.format_dims(sorted(xs)))
GROUPS = st.lists(DIMS, min_size=1, max_size=4).map(";".join)
FINITE = st.floats(allow_nan=False, allow_infinity=False)
PARAM_VALUE = st.one_of(st.integers(-10**6, 10**6), FINITE, st.booleans(), st.none(), TEXT,
                        st.text(max_size=6))
FAULTS = st.sampled_from(["kill:agent_0@100", "restart:agent_1@350", "freeze:agent_2@10+250.5",
                          "drop:agent_3:0.25", "delay:agent_0:2.5", "flip:0.01",
                          "kill:router0@5"])
BY_NAME = {
    "swarm": NAME, "agent": NAME, "prev": NAME, "next": NAME, "dims": DIMS, "groups": GROUPS,
    "names": st.lists(NAME, min_size=1, max_size=3).map(",".join),
    "copies": st.integers(0, 3).map(str), "domain": st.sampled_from(
        ["bicycle", "pendulum", "double_integrator", "chain"]),
    "explore": st.floats(0, 1), "drop": st.floats(0, 1), "delay_ms": st.floats(0, 60_000),
    "deadline_ms": st.floats(1e-3, 1e6), "wait_timeout": st.floats(1e-3, 1e6),
    "fetch_timeout": st.floats(1e-3, 1e6), "agents": st.integers(1, 64),
    "steps": st.integers(1, 10**6), "replicas": st.integers(1, 4), "routers": st.integers(0, 4),
    "ensemble": st.integers(2, 9), "swap_at": st.integers(1, 10**6),
    "warmup": st.integers(0, 1000), "chunk_bytes": st.integers(1024, 10**6),
    "every": st.integers(1, 10**4), "seed": st.integers(-2**40, 2**40),
    "train_seed": st.integers(-2**40, 2**40), "episodes": st.integers(1, 10**4),
    "fault": st.lists(FAULTS, max_size=3).map(tuple),
    "counts": st.lists(st.integers(1, 32), min_size=1, max_size=4).map(
        lambda xs: ",".join(map(str, xs))), "agent_hosts": st.integers(1, 8),
    "cfg": st.lists(st.tuples(st.sampled_from(["mode", "transport/auth/usrpwd/user"]), TEXT)
                    .map(":".join), max_size=2).map(tuple),
    "domain_params": st.lists(st.tuples(st.from_regex(r"[A-Za-z_][a-z0-9_]{0,5}",
                                                      fullmatch=True), PARAM_VALUE),
                              max_size=3).map(tuple),
}


def _strategy(cls: type, name: str):
    s = next(s for s in specs(cls) if s.name == name)
    if name in BY_NAME and not (name == "groups" and cls is AgentOptions and False):
        one = BY_NAME[name]
    elif s.kind == "flag":
        return st.booleans()
    elif s.choices:
        one = st.sampled_from(s.choices)
    elif s.parse is int:
        one = st.integers(-2**31, 2**31)
    elif s.parse is float:
        one = st.floats(allow_nan=False, allow_infinity=False)
    elif s.kind == "many":
        return st.lists(TEXT, max_size=3).map(tuple)
    else:
        one = TEXT
    if s.kind == "positional" or s.required:
        return one
    return one if s.kind == "many" else st.one_of(st.just(s.default), one)


#: AgentOptions' fields whose valid values depend on the decider kind (and on each other)
AGENT_KIND_FIELDS = ("decider", "echo_floor", "agent", "dims", "copies", "prev", "next", "names",
                     "groups", "explore", "drop", "delay_ms")


def _agent_kind_fields(draw) -> dict:
    """AgentOptions' kind-dependent fields, drawn consistent with the kind: drawn independently,
    about 19 of every 20 draws were refused (30 s for 60 examples); ``__post_init__`` still
    judges every draw."""
    kw = {"echo_floor": draw(st.booleans()),
          "decider": draw(_strategy(AgentOptions, "decider"))}
    kind = "echo" if kw["echo_floor"] else kw["decider"]
    if kind == "central":
        groups = draw(st.lists(DIMS, min_size=1, max_size=4))
        kw["groups"] = ";".join(groups)
        kw["names"] = ",".join(draw(st.lists(NAME, min_size=len(groups), max_size=len(groups))))
    else:
        kw["agent"], kw["dims"] = draw(NAME), draw(DIMS)
        if draw(st.booleans()):
            n = len(wire.parse_dims(kw["dims"]))
            kw["copies"] = ",".join(map(str, draw(st.lists(st.integers(0, 3), min_size=n,
                                                            max_size=n))))
        for name in ("prev", "next"):
            if kind == "chain" and draw(st.booleans()):
                kw[name] = draw(NAME)
    for name, what in (("explore", "explore"), ("drop", "drop"), ("delay_ms", "delay")):
        if what in deciders.SUPPORTS[kind] and draw(st.booleans()):
            kw[name] = draw(BY_NAME[name])
    return kw


def options_of(cls: type):
    """Valid options of ``cls`` with any subset of fields set (the invalid draws are discarded)."""
    fields = [f.name for f in dataclasses.fields(cls)]

    @st.composite
    def build(draw):
        kw = {}
        if cls is AgentOptions:
            kw = _agent_kind_fields(draw)
            fields_left = [f for f in fields if f not in AGENT_KIND_FIELDS]
        else:
            fields_left = fields
        for name in fields_left:
            s = next(s for s in specs(cls) if s.name == name)
            if s.kind == "positional" or s.required or draw(st.booleans()):
                kw[name] = draw(_strategy(cls, name))
        try:
            return cls(**kw)
        except ValueError:  # OptionError, or a name/dims the wire refuses
            assume(False)

    return build()


ROLES = [AgentOptions, PlantOptions, RunOptions, TrainOptions, ZenohOptions, ClusterOptions]


@pytest.mark.parametrize("cls", ROLES, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(data=st.data())
def test_to_argv_and_from_args_are_exact_inverses(cls, data) -> None:
    o = data.draw(options_of(cls))
    argv = o.to_argv()
    assert cls.parse(argv) == o, argv
    assert cls.parse(argv).to_argv() == argv


@pytest.mark.parametrize("cls", ROLES, ids=lambda c: c.__name__)
def test_every_field_is_an_option_with_its_docstring_as_help(cls) -> None:
    docs = field_docs(cls)
    parser = cls.parser()
    dests = {a.dest for a in parser._actions}
    helps = {a.dest: a.help for a in parser._actions}
    for s in specs(cls):
        assert s.name in dests, f"{cls.__name__}.{s.name} has no option"
        assert docs.get(s.name), f"{cls.__name__}.{s.name} has no docstring (its --help)"
        if not s.hidden:
            assert docs[s.name] in helps[s.name]
    table = options_table(cls)  # the docs' list shows every visible option once
    assert all(("`" + (s.name.upper() if s.kind == "positional" else ", ".join(s.flags)) + "`")
               in table for s in specs(cls) if not s.hidden)


def test_the_docs_list_of_run_options_is_generated_from_the_fields() -> None:
    text = (Path(__file__).resolve().parent.parent / "docs" / "runtime.md").read_text()
    begin = "<!-- hswarm run options: generated by agents.options.options_table(RunOptions); "
    body = text.split(begin, 1)[1].split("-->\n", 1)[1].split(
        "\n<!-- end of hswarm run options -->", 1)[0]
    assert body == options_table(RunOptions), (
        "docs/runtime.md's option list is stale: paste agents.options.options_table(RunOptions)")


def test_the_launchers_child_argv_reads_back_as_the_options_it_built(tmp_path) -> None:
    base = {"swarm": "sw", "policy_id": "ab" * 32, "zenoh_config": None,
            "cfg": ('transport/auth/usrpwd/user:"{who}"',), "plane": (),
            "connect": ("tcp/127.0.0.1:7000",), "explore": 0.1, "seed": 7}
    groups = {"agent_0": (0, 1), "agent_1": (2, 3)}
    for mode in ("h", "central", "sequential"):
        explore = {"explore": 0.0, "seed": None} if mode == "sequential" else {}
        cmds = launcher.commands(mode, {**base, **explore}, groups, tmp_path, 4)
        for name, o in cmds.items():
            argv = launcher.agent_argv(o)
            assert argv[:4] == [sys.executable, "-m", "hswarm.cli", "agent"]
            assert AgentOptions.parse(argv[4:]) == o
            assert f'user:"{name}"' in o.cfg[0]  # {who} became the process's own name
            assert o.report == str(tmp_path / f"{name}.json") and o.exit_with_parent


@pytest.mark.parametrize(("kw", "words"), [
    ({"coordination": "sequential", "explore": 0.1}, ["--explore", "--coordination"]),
    ({"coordination": "sequential", "fault": ("drop:agent_0:0.1",)},
     ["--fault drop:agent_0", "--coordination sequential"]),
    ({"coordination": "sequential", "fault": ("delay:agent_0:5",)},
     ["--fault delay:agent_0", "--coordination sequential"]),
    ({"echo": True, "fault": ("drop:agent_0:0.1",)}, ["--fault", "echo"]),
    ({"echo": True, "explore": 0.2}, ["--explore", "echo"]),
    ({"coordination": "central", "replicas": 2}, ["--replicas", "--coordination central"]),
    ({"coordination": "central", "routers": 2}, ["--coordination central", "--routers"]),
    ({"coordination": "sequential", "ensemble": 3}, ["--ensemble", "--coordination"]),
    ({"coordination": "central", "ensemble": 3}, ["--ensemble", "--coordination central"]),
    ({"ensemble": 3, "policy": ("a.npz",)}, ["--ensemble", "--policy"]),
    ({"swap_policy": "p.npz"}, ["--swap-policy", "--swap-at"]),
    ({"swap_at": 10}, ["--swap-policy", "--swap-at"]),
    ({"coordination": "sequential", "swap_policy": "p", "swap_at": 5},
     ["--swap-policy", "--coordination sequential"]),
    ({"routers": 2, "connect": ("tcp/127.0.0.1:1",)}, ["--routers", "--connect"]),
    ({"plane": ("tcp/127.0.0.1:1",)}, ["--plane given once"]),
    ({"fault": ("drop:router0:0.1",), "routers": 2}, ["--fault drop:router0", "router"]),
    ({"fault": ("kill:router1@5",), "routers": 1}, ["--fault kill:router1@5", "--routers 1"]),
    ({"fault": ("explode:agent_0",)}, ["--fault 'explode:agent_0' is invalid"]),
    ({"plane": ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")}, ["--plane", "without credentials",
                                                          "--no-auth"]),
    ({"connect": ("tcp/127.0.0.1:1",)}, ["--connect tcp/127.0.0.1:1 without credentials"]),
    ({"security": "acl", "coordination": "central"}, ["--security acl", "--coordination"]),
    ({"security": "mtls", "no_auth": True}, ["--security mtls", "--no-auth"]),
    ({"security": "acl", "connect": ("tcp/127.0.0.1:1",)}, ["--security acl", "--connect"]),
    ({"gather": "sometimes"}, ["--gather"]),
    ({"domain_params": (("A", float("inf")),)}, ["--set A=inf", "finite"]),
    ({"steps": "300"}, ["--steps '300'", "int"]),
    ({"realtime": 1}, ["--realtime 1", "bool"]),
    ({"deadline_ms": 0.0}, ["--deadline-ms"]),
    ({"explore": 1.5}, ["--explore"]),
])
def test_combinations_the_runtime_cannot_honour_are_refused_naming_both(kw, words) -> None:
    with pytest.raises(OptionError) as exc:
        RunOptions(domain="pendulum", **kw)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize(("kw", "words"), [
    ({"swap_policy": "p.npz", "swap_at": 300, "steps": 300}, ["--swap-at 300 is outside 51..299"]),
    ({"swap_policy": "p.npz", "swap_at": 5}, ["--swap-at 5 is outside 51..2999", "announced 50"]),
    ({"fault": ("kill:agent_0@500",), "steps": 300}, ["--fault kill:agent_0@500", "300 steps"]),
])
def test_steps_are_checked_against_the_domains_run(kw, words) -> None:
    with pytest.raises(OptionError) as exc:
        launcher.check_steps(RunOptions(domain="pendulum", **kw))
    for w in words:
        assert w in str(exc.value), str(exc.value)


@pytest.mark.parametrize(("kw", "words"), [
    ({"decider": "chain", "explore": 0.1}, ["--explore", "--decider chain"]),
    ({"decider": "echo", "drop": 0.1}, ["--drop", "--decider echo"]),
    ({"decider": "chain", "delay_ms": 3.0}, ["--delay-ms", "--decider chain"]),
    ({"decider": "h", "prev": "agent_0"}, ["--prev"]),
    ({"decider": "central", "names": "a,b", "groups": "0-3"}, ["--names", "--groups"]),
    ({"copies": "0,x"}, ["--copies"]),
])
def test_an_agent_refuses_options_its_decider_would_ignore(kw, words) -> None:
    base = {"swarm": "s", "agent": "agent_0", "dims": "0-3"}
    with pytest.raises(OptionError) as exc:
        AgentOptions(**{**base, **kw})
    for w in words:
        assert w in str(exc.value), str(exc.value)


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hswarm.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(("args", "words"), [
    (["--explore", "0.1", "--coordination", "sequential"], ["--explore", "sequential"]),
    (["--record", "/nonexistent/x.npz"], ["--record", "/nonexistent"]),
    (["--json", "/nonexistent/x.json"], ["--json", "/nonexistent"]),
    (["--fault", "drop:agent_0:0.5", "--coordination", "sequential"], ["--fault", "sequential"]),
    (["--policy", "missing.npz"], ["--policy missing.npz"]),
])
def test_hswarm_run_refuses_before_training_or_starting(args, words, tmp_path) -> None:
    r = _cli("run", "pendulum", "--steps", "50", *args, cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr and "trained" not in r.stdout, r.stdout + r.stderr
    for w in words:
        assert w in r.stderr, r.stderr


def test_hswarm_plant_and_agent_refuse_bad_combinations_with_status_2(tmp_path) -> None:
    r = _cli("agent", "--swarm", "s", "--agent", "a", "--dims", "0-3", "--decider", "chain",
             "--explore", "0.2", cwd=tmp_path)
    assert r.returncode == 2 and "--explore" in r.stderr and "Traceback" not in r.stderr
    r = _cli("plant", "pendulum", "--policy", "x.npz", "--json", "/nonexistent/s.json",
             cwd=tmp_path)
    assert r.returncode == 2 and "--json" in r.stderr and "Traceback" not in r.stderr
