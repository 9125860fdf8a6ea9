"""The one key table (agents/keys.py): its contract, what is generated from it (wire keys, the
secure and mTLS access control, the docs' key list), and a real swarm through the generated
secure router -- a live swap switches every agent at its step, ``hswarm swap`` works for the
admin identity and not for an agent's, the router refused nothing the table gives and every key
the processes used is in the table (read from the router's own access-control log)."""

from __future__ import annotations

import ast
import dataclasses
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from swarm_helpers import ROOT, bicycle_policy_file

from agents import keys, secure, session, wire

ZDIR = ROOT / "deploy" / "zenoh"


# ================================================================== the table itself
def test_the_table_keeps_its_contract() -> None:
    keys.check_keys()  # raises, naming every violation
    assert keys.key_violations() == []
    names = [k.name for k in keys.KEYS]
    for must in ("state", "bits", "bits_all", "deadline", "alive", "alive_all", "policy",
                 "swap", "admin_swap", "chain", "swarm"):
        assert must in names, must


def test_check_keys_names_every_violation() -> None:
    bad = (
        *keys.KEYS,
        keys.Key("state", "hswarm/{swarm}/x", {"plant": frozenset({"put"})}, "dup"),
        keys.Key("orphan", "hswarm/{swarm}/orphan", {"plant": frozenset({"put"})}, "no sub"),
        keys.Key("who", "hswarm/{swarm}/who", {"mallory": frozenset({"subscribe"})}, "x"),
        keys.Key("how", "hswarm/{swarm}/how", {"agent": frozenset({"shout"})}, "x"),
        keys.Key("wild", "other/{swarm}/a*b", {"router": frozenset({"route"})}, ""),
    )
    v = keys.key_violations(bad)
    text = "\n".join(v)
    assert "'state'" in text and "twice" in text
    assert "'orphan'" in text and "nobody subscribes" in text
    assert "unknown role 'mallory'" in text
    assert "unknown operation 'shout'" in text
    assert "must start with hswarm/{swarm}/" in text and "'a*b'" in text
    assert "no description" in text
    with pytest.raises(keys.KeyTableError, match=r"violation\(s\)"):
        keys.check_keys(bad)


def test_observed_uses_outside_the_table_are_named() -> None:
    ok = [keys.Use("agent", "put", "hswarm/demo/bits/agent_1", "agent_1"),
          keys.Use("plant", "subscribe", "hswarm/demo/**"),
          keys.Use("admin", "query", "hswarm/demo/admin/swap"),
          keys.Use("central", "put", "hswarm/demo/bits/agent_7")]
    assert keys.key_violations(uses=ok) == []
    wrong = [keys.Use("agent", "put", "hswarm/demo/bits/agent_2", "agent_1"),
             keys.Use("agent", "query", "hswarm/demo/admin/swap", "agent_1"),
             keys.Use("plant", "put", "hswarm/demo/gossip"),
             keys.Use("plant", "put", "elsewhere/x")]
    v = keys.key_violations(uses=wrong)
    assert len(v) == 4, v
    assert "agent agent_1 does 'put' on hswarm/demo/bits/agent_2" in v[0]
    assert "none gives agent 'query'" in v[1]
    assert "rows matching the key: swarm -- none gives plant 'put'" in v[2]
    assert "no row matches the key" in v[3]


def test_key_expression_matching() -> None:
    assert keys.includes("a/**", "a/b/*") and keys.includes("a/*", "a/b")
    assert not keys.includes("a/*", "a/**") and not keys.includes("a/b", "a/*")
    assert keys.includes("a/**", "a") and keys.intersects("a/*/c", "a/b/**")
    assert not keys.intersects("a/b", "a/c") and keys.intersects("a/**", "a/b/c/d")


def test_wire_keys_come_from_the_table() -> None:
    assert wire.state_key("s") == keys.expr("state", "s") == "hswarm/s/state"
    assert wire.bits_key("s", "a1") == "hswarm/s/bits/a1"
    assert wire.alive_key("s", "a1") == "hswarm/s/alive/a1"
    assert wire.chain_key("s", "a1") == "hswarm/s/chain/a1"
    assert wire.policy_key("s") == "hswarm/s/policy"
    assert wire.swap_key("s") == "hswarm/s/swap"
    assert wire.admin_swap_key("s") == "hswarm/s/admin/swap"
    assert wire.swarm_prefix("s") == "hswarm/s"
    assert keys.prefix("bits", "s") == "hswarm/s/bits/"
    with pytest.raises(KeyError, match="rows: state"):
        keys.expr("nope", "s")


def test_no_runtime_module_builds_a_key_by_hand() -> None:
    """Outside keys.py, no string in the runtime's code starts a key (``hswarm/...`` or
    ``{prefix}/...``): they come from the table's functions (docstrings and messages aside)."""
    found = []
    for path in sorted((ROOT / "agents").glob("*.py")):
        if path.name == "keys.py":
            continue
        tree = ast.parse(path.read_text())
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef))
                and n.body and isinstance(n.body[0], ast.Expr)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and id(node) not in docs and node.value.startswith("hswarm/"):
                found.append(f"{path.name}:{node.lineno}: {node.value!r}")
            if isinstance(node, ast.JoinedStr) and node.values:
                first = node.values[0]
                if isinstance(first, ast.Constant) and str(first.value).startswith("hswarm/"):
                    found.append(f"{path.name}:{node.lineno}: f-string {first.value!r}...")
                if isinstance(first, ast.FormattedValue) and len(node.values) > 1 and \
                        isinstance(node.values[1], ast.Constant) and \
                        str(node.values[1].value).startswith(("/bits", "/alive", "/chain",
                                                              "/**", "/state", "/policy")):
                    found.append(f"{path.name}:{node.lineno}: f-string ...{node.values[1].value!r}")
    assert found == [], "keys built by hand instead of from agents.keys:\n" + "\n".join(found)


def test_docs_key_list_is_generated_from_the_table() -> None:
    text = (ROOT / "docs" / "runtime.md").read_text()
    assert text.count(keys.DOCS_BEGIN) == 1 and text.count(keys.DOCS_END) == 1
    body = text.split(keys.DOCS_BEGIN + "\n", 1)[1].split(keys.DOCS_END, 1)[0]
    assert body == keys.markdown_table(), (
        "docs/runtime.md's key table is stale: paste agents.keys.markdown_table() between "
        "the markers")


# ================================================================== the generated ACLs
def _expand(acl: dict, name_field: str) -> set[tuple[str, str, str, str]]:
    """Every (identity, flow, message, key_expr) an access-control section allows."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s[name_field] for s in acl["subjects"]}
    out = set()
    for p in acl["policies"]:
        for rid in p["rules"]:
            r = rules[rid]
            assert r["permission"] == "allow"
            for s in p["subjects"]:
                for who in subjects[s]:
                    for f in r["flows"]:
                        for m in r["messages"]:
                            for e in r["key_exprs"]:
                                out.add((who, f, m, e))
    return out


AGENTS = ["agent_0", "agent_1", "agent_2"]


def _grants(roles=(keys.PLANT, keys.AGENT, keys.ADMIN)) -> set[tuple[str, str, str, str]]:
    return {(g.who, g.flow, g.message, g.key_expr) for g in keys.acl_grants("sw", AGENTS, roles)}


def test_secure_acl_is_exactly_the_tables_grants() -> None:
    d = secure.secure_router_dict("sw", AGENTS)
    assert d["access_control"]["default_permission"] == "deny"
    assert _expand(d["access_control"], "usernames") == _grants()


def test_mtls_acl_is_exactly_the_tables_grants() -> None:
    d = secure.mtls_router_dict("sw", AGENTS, "ca", "crt", "key")
    got = _expand(d["access_control"], "cert_common_names")
    routers = {(r, f, m, "hswarm/sw/**") for r in ("router0", "router1")
               for f in ("ingress", "egress") for m in keys.ACL_MESSAGES}
    assert got == _grants() | routers
    assert {w for w, *_ in got} == {"plant", *AGENTS, "admin", "router0", "router1"}


@pytest.mark.parametrize("flavour", ["secure", "mtls"])
def test_the_swap_keys_are_allowed_to_exactly_their_roles(flavour: str) -> None:
    if flavour == "secure":
        g = _expand(secure.secure_router_dict("sw", AGENTS)["access_control"], "usernames")
    else:
        g = _expand(secure.mtls_router_dict("sw", AGENTS, "c", "c", "k", routers=())
                    ["access_control"], "cert_common_names")
    grants = [keys.Grant("", w, f, m, e) for w, f, m, e in g]

    def may(who, flow, msg, key) -> bool:
        return keys.allowed(grants, who, flow, msg, key)

    swap, admin, state = "hswarm/sw/swap", "hswarm/sw/admin/swap", "hswarm/sw/state"
    for a in AGENTS:  # agents hear the swap and fetch the policy by id ...
        assert may(a, "ingress", "declare_subscriber", swap) and may(a, "egress", "put", swap)
        assert may(a, "ingress", "query", "hswarm/sw/policy")
        # ... and may neither ask for a swap nor put the state or a swap
        assert not may(a, "ingress", "query", admin)
        assert not may(a, "ingress", "put", state) and not may(a, "ingress", "put", swap)
        assert not may(a, "ingress", "declare_queryable", admin)
        other = next(b for b in AGENTS if b != a)
        assert not may(a, "ingress", "put", wire.bits_key("sw", other))
    assert may("plant", "ingress", "put", swap) and may("plant", "egress", "declare_subscriber",
                                                        swap)
    assert may("plant", "ingress", "declare_queryable", admin)
    assert may("plant", "egress", "query", admin) and may("plant", "ingress", "reply", admin)
    assert may("admin", "ingress", "query", admin) and may("admin", "egress", "reply", admin)
    # the admin identity can do nothing else
    assert {(f, m, e) for w, f, m, e in g if w == "admin" and f == "ingress"} == \
        {("ingress", "query", admin)}


def test_committed_secure_router_allows_the_swap() -> None:
    text = (ZDIR / "secure-router.json5").read_text()
    acl = json.loads(text[text.index("{"):])["access_control"]
    g = _expand(acl, "usernames")
    assert ("agent_3", "ingress", "declare_subscriber", "hswarm/demo/swap") in g
    assert ("admin", "ingress", "query", "hswarm/demo/admin/swap") in g
    assert ("admin", "admin-change-me") == tuple(
        (ZDIR / "credentials.txt").read_text().split()[-1].split(":"))


# ================================================================== the router's log
ACL_LOG = "zenoh::net::routing::interceptor::access_control=trace"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_LINE = re.compile(
    r"ThreadId\((?P<thread>\d+)\).*access_control: (?:(?P<cached>Using cached result: )?"
    r"(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? is (?P<verdict>authorized|unauthorized) to "
    r"(?P<action>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)"
    r"|ACL \((?P<cflow>ingress|egress)\): caching permissions for `(?P<ckey>[^`]+)`)")
#: the access-control log's action names -> the ACL's message kinds
ACTIONS = {"Put": "put", "Delete": "delete", "Query": "query", "Get": "query", "Reply": "reply",
           "Declare Subscriber": "declare_subscriber",
           "Declare Queryable": "declare_queryable",
           "Declare Liveliness Token": "liveliness_token",
           "Liveliness Token": "liveliness_token",
           "Liveliness Query": "liveliness_query",
           "Declare Liveliness Subscriber": "declare_liveliness_subscriber"}


def _action(name: str) -> str:
    """The message kind of a log's action name (an undeclaration is checked as its kind)."""
    name = name.replace("Declare/Undeclare ", "Declare ").replace("Undeclare ", "Declare ")
    assert name in ACTIONS, f"unknown action in the router's log: {name!r}"
    return ACTIONS[name]


#: message kinds -> the table's operations (what a client sending it does)
OPS = {"put": keys.PUT, "delete": keys.PUT, "declare_subscriber": keys.SUBSCRIBE,
       "liveliness_token": keys.TOKEN, "declare_liveliness_subscriber": keys.LIVESUB,
       "liveliness_query": keys.LIVESUB, "query": keys.QUERY, "declare_queryable": keys.SERVE,
       "reply": keys.SERVE}


@dataclasses.dataclass(frozen=True)
class Decision:
    who: str
    flow: str
    message: str
    key: str
    allowed: bool
    real: bool  # a message's own check (False: one of the router's cache pre-computations)


def read_acl_log(text: str) -> list[Decision]:
    """The router's access-control decisions, from its trace log.  When it first sees a key
    expression the router pre-computes every message kind for it (``caching permissions``):
    those are kept, marked ``real=False``."""
    names: dict[str, str] = {}
    raw = []
    caching: dict[str, tuple[str, str]] = {}  # thread -> (flow, key) of a running cache block
    for line in _ANSI.sub("", text).splitlines():
        m = _LINE.search(line)
        if not m:
            continue
        t = m["thread"]
        if m["ckey"]:
            caching[t] = (m["cflow"], m["ckey"])
            continue
        if m["subject"]:
            who = re.search(r"(?:Username|CertCommonName)\(([^)]+)\)", m["subject"])
            if who:
                names[m["zid"]] = who[1]
        in_block = caching.get(t) == (m["flow"], m["key"]) and not m["cached"]
        if not in_block:
            caching.pop(t, None)
        raw.append((m["zid"], m["flow"], _action(m["action"]), m["key"], m["verdict"] ==
                    "authorized", not in_block))
    out = []
    for zid, flow, msg, key, ok, real in raw:
        assert zid in names, f"the log never named the subject of {zid}"
        out.append(Decision(names[zid], flow, msg, key, ok, real))
    return out


def role_of(who: str, agents: list[str]) -> str:
    return keys.AGENT if who in agents else {"plant": keys.PLANT, "admin": keys.ADMIN}[who]


def acl_problems(log: list[Decision], swarm: str, agents: list[str]) -> list[str]:
    """What the router's decisions say against the table: every refusal of something the
    table gives the role, and every key a process sent a message on that the table lacks."""
    grants = keys.acl_grants(swarm, agents)
    bad = []
    for d in log:
        if not d.allowed and keys.allowed(grants, d.who, d.flow, d.message, d.key):
            bad.append(f"the router refused {d.who} {d.message} ({d.flow}) on {d.key}, which "
                       "the key table gives its role")
    uses = {keys.Use(role_of(d.who, agents), OPS[d.message], d.key,
                     d.who if d.who in agents else None)
            for d in log if d.real and d.flow == "ingress"}
    bad += keys.key_violations(uses=sorted(uses, key=str), swarm=swarm)
    return bad


class Router:
    """A real ``hswarm router`` with the generated secure configuration for ``swarm`` and
    ``agents`` (in its own directory with the credentials), tracing its access control."""

    def __init__(self, tmp: Path, swarm: str, agents: list[str],
                 edit=None) -> None:
        self.dir = tmp / "router"
        self.dir.mkdir()
        self.port = session.free_port()
        cfg = self.dir / "secure-router.json5"
        secure.write_secure_config(cfg, swarm, agents, listen=f"tcp/127.0.0.1:{self.port}")
        if edit is not None:  # a test of the test: a broken configuration
            d = json.loads(cfg.read_text()[cfg.read_text().index("{"):])
            edit(d)
            cfg.write_text(json.dumps(d))
        secure.write_credentials(self.dir / "credentials.txt", agents)
        self.log = self.dir / "router.log"
        ready = self.dir / "ready"
        env = dict(os.environ, RUST_LOG=ACL_LOG)
        self._out = open(self.log, "w")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hswarm.cli", "router", "--zenoh-config", str(cfg),
             "--ready-file", str(ready)], cwd=str(self.dir), env=env,
            stdout=self._out, stderr=subprocess.STDOUT)
        end = time.monotonic() + 30
        while not ready.exists():
            assert self.proc.poll() is None, self.log.read_text()[-3000:]
            assert time.monotonic() < end, "router did not start"
            time.sleep(0.05)
        self.endpoint = f"tcp/127.0.0.1:{self.port}"

    def stop(self) -> list[Decision]:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        finally:
            self._out.close()
        assert self.proc.returncode == 0, self.log.read_text()[-3000:]
        return read_acl_log(self.log.read_text())


def _client(ep: str, user: str) -> zenoh.Session:
    conf = session.make_config("client", str(ZDIR / "client.json5"), connect=[ep], cfg=[
        f'transport/auth/usrpwd/user:"{user}"',
        f'transport/auth/usrpwd/password:"{user}-change-me"'])
    return zenoh.open(conf)


def _identity(who: str = "{who}") -> list[str]:
    return ["--cfg", f'transport/auth/usrpwd/user:"{who}"',
            "--cfg", f'transport/auth/usrpwd/password:"{who}-change-me"']


@pytest.mark.timeout(60)
def test_the_log_check_catches_a_refused_table_key(tmp_path) -> None:
    """The test of the test: a router whose agents may not subscribe to the swap key (the old
    rules' defect) -- the log check names that refusal; the same client on the generated
    configuration is refused nothing the table gives."""
    swarm, agents = "keysneg", ["agent_0"]

    def drop_swap_subscription(d: dict) -> None:
        for r in d["access_control"]["rules"]:
            if "declare_subscriber" in r["messages"] and r["flows"] == ["ingress"]:
                r["key_exprs"] = [e for e in r["key_exprs"] if e != wire.swap_key(swarm)]

    for edit, want in ((drop_swap_subscription, True), (None, False)):
        sub = tmp_path / ("broken" if edit else "ok")
        sub.mkdir()
        r = Router(sub, swarm, agents, edit)
        try:
            a = _client(r.endpoint, "agent_0")
            s = a.declare_subscriber(wire.swap_key(swarm))
            time.sleep(0.5)
            s.undeclare()
            a.close()
        finally:
            problems = acl_problems(r.stop(), swarm, agents)
        hit = [p for p in problems if "refused agent_0 declare_subscriber (ingress) on "
               f"hswarm/{swarm}/swap" in p]
        assert bool(hit) == want, problems
        if not want:
            assert problems == []


# ================================================================== real swarms
@pytest.fixture(scope="module")
def pols(tmp_path_factory):
    from hswarm.lab.paper import train_policy
    from hswarm.policy import HPolicy

    old = HPolicy.load(bicycle_policy_file(tmp_path_factory))
    new = train_policy("bicycle", "h-alp", episodes=50, seed=0, run=1)
    d = tmp_path_factory.mktemp("keys")
    assert old.policy_id != new.policy_id
    return {"old": old, "new": new, "new_file": str(new.save(d / "new.npz"))}


def _check_router(decisions: list[Decision], swarm: str, agents: list[str]) -> None:
    assert acl_problems(decisions, swarm, agents) == []
    real = {(d.who, d.flow, d.message, d.key) for d in decisions if d.real and d.allowed}
    # the log really saw the swap traffic go through (the check is not vacuous)
    for a in agents:
        assert (a, "ingress", "declare_subscriber", wire.swap_key(swarm)) in real, a
        assert (a, "egress", "put", wire.swap_key(swarm)) in real, a
        assert (a, "ingress", "put", wire.bits_key(swarm, a)) in real, a
    assert ("plant", "ingress", "put", wire.swap_key(swarm)) in real
    assert ("plant", "ingress", "declare_queryable", wire.admin_swap_key(swarm)) in real


@pytest.mark.timeout(200)
def test_live_swap_through_the_secure_router(pols, tmp_path) -> None:
    """``--swap-policy``/``--swap-at`` through the generated secure router: every agent switches
    at exactly the step, nothing is dropped as ``wrong_policy``, the router refused nothing the
    table gives and every key used is in the table."""
    from agents.launcher import run

    swarm, agents, at = "keys1", secure.agent_names(2), 250
    r = Router(tmp_path, swarm, agents)
    try:
        s = run("h", "bicycle", pols["old"], len(agents), steps=400, swarm=swarm,
                deadline_ms=1000, zenoh_config=str(ZDIR / "client.json5"),
                connect=[r.endpoint], cfg=_identity()[1::2], swap=(pols["new"], at))
    finally:
        decisions = r.stop()
    assert s["steps"] == 400 and not s["terminated"], s.get("stop_reason")
    [sw] = s["policy_switches"]
    assert sw["step"] == at and sw["policy_id"] == pols["new"].policy_id
    assert sw["agents_switched"] == len(agents) and sw["agents_not_switched"] == []
    assert s["mixed_steps"] == 0 and s["old_policy_bits"] == 0 and s["missing_bits"] == 0
    assert "wrong_policy" not in s["dropped"], s["dropped"]
    assert s["agreement"] == 1.0 and s["agent_to_agent_messages"] == 0
    for a, rep in s["agent_reports"].items():
        [e] = rep["swaps"]
        assert e["policy_id"] == pols["new"].policy_id and e["at_step"] == at, (a, e)
        assert "wrong_policy" not in rep.get("dropped", {}), (a, rep.get("dropped"))
    _check_router(decisions, swarm, agents)


@pytest.mark.timeout(200)
def test_hswarm_swap_through_the_secure_router_admin_only(pols, tmp_path) -> None:
    """``hswarm swap`` through the secure router: with an agent's identity the router drops the
    query (no plant answers, nothing swaps); with the admin identity the plant swaps."""
    from agents.launcher import run

    swarm, agents = "keys2", secure.agent_names(2)
    r = Router(tmp_path, swarm, agents)
    procs: dict[str, subprocess.Popen] = {}

    def swap_cmd(who: str, timeout: float) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-m", "hswarm.cli", "swap", "--swarm", swarm, "--zenoh-config",
             str(ZDIR / "client.json5"), "--connect", r.endpoint, *_identity(who),
             "--timeout", str(timeout), pols["new_file"]],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def hook(plant, _) -> bool:
        if plant.steps == 20:
            procs["agent"] = swap_cmd("agent_0", 4.0)
            procs["admin"] = swap_cmd("admin", 15.0)
        # run on until both answered and the swap (if any) took effect
        return not (plant.steps > 20 and all(p.poll() is not None for p in procs.values())
                    and (plant.policy_id == pols["new"].policy_id
                         or procs["admin"].returncode != 0))

    try:
        s = run("h", "bicycle", pols["old"], len(agents), steps=3000, swarm=swarm,
                deadline_ms=1000, zenoh_config=str(ZDIR / "client.json5"),
                connect=[r.endpoint], cfg=_identity()[1::2], on_step=hook, realtime=True)
    finally:
        out = {k: p.communicate(timeout=30) + (p.returncode,) for k, p in procs.items()}
        decisions = r.stop()
    assert out["agent"][2] == 1 and "no plant of swarm" in out["agent"][1], out["agent"]
    assert out["admin"][2] == 0 and "decides from step" in out["admin"][0], out["admin"]
    step = int(out["admin"][0].split("from step ")[1].split()[0])
    [sw] = s["policy_switches"]  # one swap: the agent's request never reached the plant
    assert sw["step"] == step and sw["agents_switched"] == len(agents)
    assert s["mixed_steps"] == 0 and "wrong_policy" not in s["dropped"]
    refused = [d for d in decisions if d.real and not d.allowed and d.who == "agent_0"
               and d.message == "query" and d.key == wire.admin_swap_key(swarm)]
    assert refused, "the router's log shows no refusal of agent_0's swap query"
    assert any(d.real and d.allowed and d.who == "admin" and d.message == "query"
               and d.key == wire.admin_swap_key(swarm) for d in decisions)
    # apart from the agent's forbidden request, the table covers everything the router saw
    _check_router([d for d in decisions if d not in refused], swarm, agents)
