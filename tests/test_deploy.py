"""deploy/: configs parse and match the code; systemd units call real options; the secure router
authenticates and enforces each process's keys, with a real swarm running through it."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from swarm_helpers import ROOT, bicycle_policy_file, hswarm, wait_until_heard

from agents import secure, session, wire
from hswarm.cli import build_parser

DEPLOY = ROOT / "deploy"
ZDIR = DEPLOY / "zenoh"


def _json(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


@pytest.mark.parametrize("name", ["peer-loopback", "router", "client", "secure-router"])
def test_configs_parse(name: str) -> None:
    conf = zenoh.Config.from_file(str(ZDIR / f"{name}.json5"))
    assert _json(conf, "scouting/multicast/enabled") is False
    assert _json(conf, "transport/link/tx/lease") == 1000
    assert _json(conf, "transport/unicast/lowlatency") is True  # every process must agree
    assert _json(conf, "transport/unicast/qos/enabled") is False


def test_peer_loopback_file_is_the_embedded_default() -> None:
    for role in ("plant", "agent"):
        a = session.make_config(role, str(ZDIR / "peer-loopback.json5"))
        b = session.make_config(role)
        for key in ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast",
                    "scouting/gossip/enabled", "transport/link/tx/lease", "transport/unicast"):
            assert _json(a, key) == _json(b, key), (role, key)


def test_secure_router_file_is_generated_from_the_code(tmp_path) -> None:
    text = (ZDIR / "secure-router.json5").read_text()
    body = json.loads(text[text.index("{"):])
    assert body == secure.secure_router_dict("demo", secure.agent_names(16))
    users = [ln.split(":")[0] for ln in (ZDIR / "credentials.txt").read_text().split()]
    assert users == ["plant", *secure.agent_names(16), "admin"]


def _exec_start(unit: Path, env_file: Path, instance: str = "") -> list[str]:
    text = unit.read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("ExecStart="))
    env = dict(
        ln.split("=", 1) for ln in env_file.read_text().splitlines() if ln and ln[0] != "#"
    )
    line = re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)] or "''", line[len("ExecStart="):])
    return shlex.split(line.replace("%i", instance))


@pytest.mark.parametrize(
    "unit, env, instance",
    [
        ("hswarm-router.service", None, ""),
        ("hswarm-plant.service", "plant.env.example", ""),
        ("hswarm-agent@.service", "agent.env.example", "agent_3"),
    ],
)
def test_systemd_units_use_real_options(unit: str, env: str | None, instance: str,
                                        tmp_path) -> None:
    envf = DEPLOY / "systemd" / env if env else tmp_path / "empty.env"
    if env is None:
        envf.write_text("")
    argv = _exec_start(DEPLOY / "systemd" / unit, envf, instance)
    assert argv[0].endswith("/hswarm")
    args = build_parser(argv[1:]).parse_args(argv[1:])  # argparse exits on an unknown option
    assert hasattr(args, "_main")
    if instance:
        assert args.agent == instance and args.dims == "3"


def test_readme_covers_multi_host_and_policy_over_the_bus() -> None:
    text = (DEPLOY / "README.md").read_text()
    for needle in ("hswarm router", "hswarm plant", "hswarm agent", "secure-router.json5",
                   "hswarm/<swarm>/policy", "policy_id", "systemctl"):
        assert needle in text, needle


# ------------------------------------------------------------------ the secure router, live
def _client(port: int, user: str | None, password: str | None,
            timeout_ms: int = 3000) -> zenoh.Session:
    """A client of the router; a refused one raises once ``timeout_ms`` has passed."""
    cfg = []
    if user is not None:
        cfg += [
            f'transport/auth/usrpwd/user:"{user}"',
            f'transport/auth/usrpwd/password:"{password}"',
        ]
    conf = session.make_config("client", str(ZDIR / "client.json5"),
                               connect=[f"tcp/127.0.0.1:{port}"], cfg=cfg)
    conf.insert_json5("connect/timeout_ms", str(timeout_ms))
    conf.insert_json5("connect/exit_on_failure", "true")
    return zenoh.open(conf)


def _drain(handler, wait: float = 0.5) -> list:
    time.sleep(wait)
    out = []
    while (x := handler.try_recv()) is not None:
        out.append((str(x.key_expr), bytes(x.payload.to_bytes())))
    return out


@pytest.fixture()
def secure_router(tmp_path):
    port = session.free_port()
    ready = tmp_path / "ready"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hswarm.cli", "router", "--zenoh-config", "secure-router.json5",
         "--listen", f"tcp/127.0.0.1:{port}", "--ready-file", str(ready)],
        cwd=str(ZDIR), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    try:
        end = time.monotonic() + 30
        while not ready.exists():
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < end, "router did not start"
            time.sleep(0.05)
        yield port
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out.decode()


@pytest.mark.timeout(90)
def test_secure_router_refuses_puts_on_another_agents_key(secure_router) -> None:
    port, sw = secure_router, "demo"
    for user, pw in ((None, None), ("agent_1", "wrong-password"), ("mallory", "x")):
        with pytest.raises(zenoh.ZError):  # refused: the open gives up after its 1 s timeout
            _client(port, user, pw, timeout_ms=1000).close()
    plant = _client(port, "plant", "plant-change-me")
    a0 = _client(port, "agent_0", "agent_0-change-me")
    a1 = _client(port, "agent_1", "agent_1-change-me")
    try:
        bits = plant.declare_subscriber(f"hswarm/{sw}/bits/*", zenoh.handlers.FifoChannel(64))
        state = a0.declare_subscriber(wire.state_key(sw), zenoh.handlers.FifoChannel(64))
        # every sender must know there is a (remote) subscriber, so the forged puts really
        # leave a1 and it is the router that refuses them
        wait_until_heard(a0, wire.bits_key(sw, "agent_0"))
        wait_until_heard(a1, wire.bits_key(sw, "agent_0"))
        wait_until_heard(a1, wire.state_key(sw))
        wait_until_heard(plant, wire.state_key(sw))
        snoop = a1.declare_subscriber(f"hswarm/{sw}/bits/*", zenoh.handlers.FifoChannel(64))
        time.sleep(0.5)  # (its refused declaration would need no time; its own puts come back)
        a0.put(wire.bits_key(sw, "agent_0"), b"a0 on its own key")
        a1.put(wire.bits_key(sw, "agent_0"), b"a1 forging agent_0")  # refused by the router
        a1.put(wire.bits_key(sw, "agent_1"), b"a1 on its own key")
        a1.put(wire.state_key(sw), b"a1 forging the state")  # refused: only the plant may
        plant.put(wire.state_key(sw), b"the plant's state")
        got = _drain(bits)
        assert sorted(got) == [
            (wire.bits_key(sw, "agent_0"), b"a0 on its own key"),
            (wire.bits_key(sw, "agent_1"), b"a1 on its own key"),
        ]
        assert _drain(state, 0.1) == [(wire.state_key(sw), b"the plant's state")]
        # an agent may not subscribe to other agents' bits: only its own local puts come back
        assert sorted(p for _, p in _drain(snoop, 0.1)) == [
            b"a1 forging agent_0", b"a1 on its own key"
        ]
    finally:
        for z in (a1, a0, plant):
            z.close()


@pytest.mark.timeout(150)
def test_swarm_runs_through_the_secure_router(secure_router, tmp_path_factory, tmp_path) -> None:
    bike = bicycle_policy_file(tmp_path_factory)
    out = tmp_path / "run.json"
    r = hswarm(
        "run", "bicycle", "--policy", str(bike), "--swarm", "demo", "--agents", "2",
        "--steps", "300", "--deadline-ms", "5000", "--quiet", "--json", str(out),
        "--zenoh-config", str(ZDIR / "client.json5"),
        "--connect", f"tcp/127.0.0.1:{secure_router}",
        "--cfg", 'transport/auth/usrpwd/user:"{who}"',
        "--cfg", 'transport/auth/usrpwd/password:"{who}-change-me"',
        timeout=140,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads(out.read_text())
    assert s["steps"] == 300 and s["agreement"] == 1.0 and s["missing_bits"] == 0
    assert s["agent_to_agent_messages"] == 0 and s["invalid_messages"] == 0
    assert all(rep["received"].get(wire.policy_key("demo"), 0) >= 1
               for rep in s["agent_reports"].values())  # policy fetched through the router


@pytest.fixture()
def plain_router(tmp_path):
    port = session.free_port()
    ready = tmp_path / "ready"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hswarm.cli", "router", "--zenoh-config", "router.json5",
         "--listen", f"tcp/127.0.0.1:{port}", "--ready-file", str(ready)],
        cwd=str(ZDIR), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    try:
        end = time.monotonic() + 30
        while not ready.exists():
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < end, "router did not start"
            time.sleep(0.05)
        yield port
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out.decode()


@pytest.mark.timeout(120)
def test_forged_states_through_an_open_router_are_dropped_and_measured(plain_router,
                                                                       tmp_path_factory) -> None:
    """Without access control anyone can publish on the state key through a router: the agents
    drop such states by cause, keep answering the plant, and agent_to_agent_messages shows it."""
    from agents.launcher import run_swarm
    from hswarm.policy import HPolicy

    bike = HPolicy.load(bicycle_policy_file(tmp_path_factory))
    ep = f"tcp/127.0.0.1:{plain_router}"
    sw, steps, ctx, forged = "open", 400, {}, [0]

    def hook(plant, procs) -> bool:
        k = plant.steps
        if k == 1:
            ctx["z"] = session.open_session(
                session.make_config("client", str(ZDIR / "client.json5"), connect=[ep]))
            wait_until_heard(ctx["z"], wire.state_key(sw))  # the agents' subscriptions
        if 20 <= k < steps - 50 and k % 10 == 0:
            ctx["z"].put(wire.state_key(sw), b"\xc1 not a state")
            ctx["z"].put(wire.state_key(sw), wire.State(
                sw, k, 1, (0.3, 0.0, 0.0, 0.0), "f" * 64).encode())
            forged[0] += 2
        return True

    try:
        s = run_swarm("bicycle", bike, 2, steps=steps, swarm=sw, deadline_ms=5000,
                      zenoh_config=str(ZDIR / "client.json5"), connect=[ep], on_step=hook)
    finally:
        if "z" in ctx:
            ctx["z"].close()
    n = forged[0] // 2
    assert n >= 30
    assert s["agreement"] == 1.0 and s["missing_bits"] == 0 and s["steps"] == steps
    assert s["dropped"] == {"foreign_state": 2 * n}
    for rep in s["agent_reports"].values():
        assert rep["dropped"] == {"malformed": n, "wrong_policy": n}
        assert rep["states_answered"] == steps
    assert s["agent_to_agent_messages"] == 2 * 2 * n  # each of the 2 agents heard 2n forgeries
