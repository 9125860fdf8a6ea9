"""An identity per process (``hswarm run --security acl``): a real peer holding agent_1's own
credential -- read from the run's own dictionary -- can put agent_1's bits and nothing else:
not agent_0's bits, not the state, not a swap announcement, and it cannot ask for a swap.
Its allowed puts reaching the plant prove its session was connected and routed the whole time,
so the silence of the others is the router's refusal, not a dead link.
"""

from __future__ import annotations

import json
import time

import pytest

from agents import keys, session, wire
from agents.launcher import run
from agents.options import OptionError, RunOptions


@pytest.fixture(scope="module")
def bike():
    from hswarm.lab.paper import train_policy

    return train_policy("bicycle", "h-alp", episodes=50, seed=0)


@pytest.mark.timeout(150)
@pytest.mark.parametrize("security", ["secret", "acl"])
def test_a_peer_with_agent_1s_credential_speaks_for_nobody_else(security, bike,
                                                                tmp_path) -> None:
    """``secret``: the default loopback star, the plant's own session enforcing the key table;
    ``acl``: the run's router enforcing it."""
    sw, work = f"ident{security}", tmp_path / "run"
    work.mkdir()
    ctx: dict = {"n": 0, "swap_replies": None}
    star = f"tcp/127.0.0.1:{session.free_port()}"

    def hook(plant, procs):  # noqa: ARG001
        k = plant.steps
        if k == 50:  # agent_1's credential, as a stolen copy of the run's dictionary gives it
            (creds,) = [*work.glob(".credentials-*"), *work.glob(".zenoh-users-*")]
            pw = dict(line.split(":", 1) for line in creds.read_text().split())
            who = ['transport/auth/usrpwd/user:"agent_1"',
                   f"transport/auth/usrpwd/password:{json.dumps(pw['agent_1'])}"]
            if security == "acl":
                ep = json.loads((work / "router0.json5").read_text())["listen"]["endpoints"][0]
                conf = session.make_config("client", connect=[ep], listen=[],
                                           cfg=['mode:"client"', *who])
            else:  # a peer of the plant's star, as the agents are
                conf = session.make_config("agent", connect=[star], cfg=who)
            ctx["z"] = session.open_session(conf)
            time.sleep(0.5)  # its declarations reach the router
        if 60 <= k < 160 and "z" in ctx:
            z, g0 = ctx["z"], plant.groups["agent_0"]
            z.put(wire.bits_key(sw, "agent_1"), b"agent_1 on its own key")  # allowed: malformed
            z.put(wire.bits_key(sw, "agent_0"), wire.Bits(  # a valid forgery for this step
                sw, k, "agent_0", tuple(g0), 0, tuple(-1.0 for _ in g0), plant.policy_id,
                time.time_ns()).encode())
            z.put(wire.state_key(sw), wire.State(sw, k + 1, time.time_ns(), (0.2, 0, 0, 0),
                                                 plant.policy_id).encode())
            z.put(wire.swap_key(sw), wire.Swap(sw, "f" * 64, k + 200).encode())
            ctx["n"] += 1
        if k == 160 and "z" in ctx:
            ctx["swap_replies"] = list(ctx["z"].get(keys.expr("admin_swap", sw), timeout=2.0))
        return True

    try:
        s = run("h", "bicycle", bike, 2, steps=400, swarm=sw, deadline_ms=1000,
                security=security, workdir=str(work), on_step=hook,
                **({"listen": [star]} if security == "secret" else {}))
    finally:
        if "z" in ctx:
            ctx["z"].close()
    n = ctx["n"]
    assert n == 100
    assert s["authentication"].startswith({"secret": "per-run secret, one per process",
                                           "acl": "per-process passwords"}[security])
    assert s["steps"] == 400 and not s["terminated"] and s["agreement"] == 1.0
    # only agent_1's own key reached the plant: n malformed messages, nothing else
    assert s["dropped"] == {"malformed": n}, s["dropped"]
    published = sum(v for r in s["agent_reports"].values()
                    for key, v in r["published"].items() if "/bits/" in key)
    assert s["messages"]["bits"] == published + n  # no forged agent_0 bits arrived
    assert s["foreign_state"] == 0 and s["policy_switches"] == []
    for a, rep in s["agent_reports"].items():
        assert rep["dropped"] == {}, (a, rep["dropped"])  # no forged state, no forged swap
        assert rep["received"].get(wire.swap_key(sw), 0) == 0, a
        assert rep["state_steps"]["foreign"] == 0
    assert not any(r.ok for r in ctx["swap_replies"] or [])  # no swap for agent_1's identity
    assert not [*work.glob(".credentials-*"), *work.glob(".zenoh-users-*")]  # gone with it


def test_a_run_on_given_planes_is_authenticated_or_refused() -> None:
    planes = ("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002")
    with pytest.raises(OptionError, match="--plane tcp/127.0.0.1:7001 without credentials"):
        RunOptions(domain="bicycle", plane=planes)
    assert not RunOptions(domain="bicycle", plane=planes, no_auth=True).secret
    given = RunOptions(domain="bicycle", plane=planes, cfg=(
        'transport/auth/usrpwd/user:"{who}"', 'transport/auth/usrpwd/password:"x"'))
    assert given.own_auth and not given.secret  # the routers' credentials, as given


@pytest.mark.timeout(150)
@pytest.mark.parametrize("security", ["acl", "mtls"])
def test_the_operator_swaps_live_through_the_runs_access_control(security, bike, tmp_path):
    """``hswarm swap`` with the run's admin configuration (0600, removed with the run) hands
    the running plant a new policy through the routers' access control."""
    import subprocess
    import sys

    from hswarm.lab.paper import train_policy

    new = train_policy("bicycle", "h-alp", episodes=50, seed=1).save(tmp_path / "new.npz")
    sw, work = f"opswap{security}", tmp_path / "run"
    work.mkdir()
    ctx: dict = {}

    def hook(plant, procs):  # noqa: ARG001
        if plant.steps == 30:
            admin = work / "admin-client.json5"
            ctx["mode"] = admin.stat().st_mode & 0o777
            ctx["p"] = subprocess.Popen(
                [sys.executable, "-m", "hswarm.cli", "swap", "--swarm", sw, str(new),
                 "--zenoh-config", str(admin), "--at-step", "450"],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        return True

    s = run("h", "bicycle", bike, 2, steps=700, swarm=sw, deadline_ms=1000, realtime=True,
            security=security, workdir=str(work), on_step=hook)
    out, _ = ctx["p"].communicate(timeout=30)
    assert ctx["p"].returncode == 0, out
    assert ctx["mode"] == 0o600
    (swp,) = s["policy_switches"]
    assert swp["step"] == 450 and swp["agents_switched"] == 2 and s["mixed_steps"] == 0
    assert s["steps"] == 700 and not s["terminated"]
    assert not (work / "admin-client.json5").exists()  # the credential goes with the run
