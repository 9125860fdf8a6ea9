"""Zenoh configuration, sessions that close cleanly, and the runtime CLIs' error messages."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest
import zenoh
from swarm_helpers import ROOT, bicycle_policy_file, hswarm

from agents import session


def _j(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


def test_embedded_default_is_a_loopback_star() -> None:
    plant, agent = session.make_config("plant"), session.make_config("agent")
    for c in (plant, agent):
        assert _j(c, "mode") == "peer"
        assert _j(c, "scouting/multicast/enabled") is False
        # gossip under 16 simultaneous joins wedged the plant's routing (session.DEFAULT)
        assert _j(c, "scouting/gossip/enabled") is False
        assert _j(c, "transport/link/tx/lease") == 1000
        assert _j(c, "transport/unicast/lowlatency") is True
    assert _j(plant, "listen/endpoints") == [session.DEFAULT_ENDPOINT]
    assert _j(plant, "connect/endpoints") == []
    assert _j(agent, "listen/endpoints") == []
    assert _j(agent, "connect/endpoints") == [session.DEFAULT_ENDPOINT]
    assert session.DEFAULT_ENDPOINT.startswith("tcp/127.0.0.1:")


def test_file_replaces_default_and_options_override(tmp_path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('// comment\n{ mode: "client", connect: { endpoints: ["tcp/10.0.0.5:7447"] } }\n')
    c = session.make_config("agent", str(f))
    assert _j(c, "mode") == "client"
    assert _j(c, "connect/endpoints") == ["tcp/10.0.0.5:7447"]
    assert _j(c, "transport/link/tx/lease") == 10000  # the file replaces, it does not merge
    c = session.make_config(
        "agent", str(f), listen=["tcp/127.0.0.1:9"], connect=["tcp/127.0.0.1:8"],
        cfg=['transport/link/tx/lease:500', 'transport/auth/usrpwd/user:"agent_2"'],
    )
    assert _j(c, "listen/endpoints") == ["tcp/127.0.0.1:9"]
    assert _j(c, "connect/endpoints") == ["tcp/127.0.0.1:8"]
    assert _j(c, "transport/link/tx/lease") == 500
    assert _j(c, "transport/auth/usrpwd/user") == "agent_2"


def test_config_errors_name_cause_and_fix(tmp_path) -> None:
    with pytest.raises(session.ConfigError, match="does not exist"):
        session.make_config("agent", str(tmp_path / "missing.json5"))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(session.ConfigError, match="invalid.*deploy/zenoh"):
        session.make_config("agent", str(bad))
    with pytest.raises(session.ConfigError, match="KEY:VALUE"):
        session.make_config("agent", cfg=["no-colon"])
    with pytest.raises(session.ConfigError, match="must exist"):
        session.make_config("agent", cfg=["no/such/key:1"])
    with pytest.raises(ValueError, match="role"):
        session.make_config("gardener")


@pytest.mark.timeout(60)
def test_channel_subscribers_do_not_keep_a_process_alive() -> None:
    """A process with FIFO-channel subscribers, a queryable and a liveliness token exits."""
    port = session.free_port()
    code = textwrap.dedent(f"""
        import time
        import zenoh
        from agents import session
        z = session.open_session(session.make_config("plant", listen=["tcp/127.0.0.1:{port}"]))
        a = session.open_session(session.make_config("agent", connect=["tcp/127.0.0.1:{port}"]))
        sub = z.declare_subscriber("hswarm/t/**", zenoh.handlers.FifoChannel(8))
        q = z.declare_queryable("hswarm/t/policy", zenoh.handlers.FifoChannel(8))
        tok = a.liveliness().declare_token("hswarm/t/alive/x")
        lv = z.liveliness().declare_subscriber("hswarm/t/alive/*", zenoh.handlers.FifoChannel(8),
                                               history=True)
        pub = a.declare_publisher("hswarm/t/bits/x")
        while not pub.matching_status.matching:  # until the subscription reached `a`
            time.sleep(0.01)
        pub.put(b"1")
        print(str(sub.recv().key_expr), str(lv.recv().key_expr), flush=True)
        a.close()
        z.close()
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=50,
                       cwd=str(ROOT))
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["hswarm/t/bits/x", "hswarm/t/alive/x"]


@pytest.mark.timeout(60)
def test_agent_without_a_plant_says_what_to_do() -> None:
    port = session.free_port()
    r = hswarm("agent", "--swarm", "nobody", "--agent", "agent_0", "--dims", "0-7",
               "--connect", f"tcp/127.0.0.1:{port}", "--fetch-timeout", "1", timeout=50)
    assert r.returncode == 2
    assert "could not fetch the policy from hswarm/nobody/policy" in r.stderr
    assert "start the plant" in r.stderr
    assert '"error"' in r.stdout  # the exit report still comes out


@pytest.mark.timeout(60)
def test_bad_arguments_are_refused_with_the_fix(tmp_path) -> None:
    r = hswarm("agent", "--swarm", "s", "--agent", "a/b", "--dims", "0", timeout=50)
    assert r.returncode == 2 and "--agent 'a/b' is invalid" in r.stderr
    r = hswarm("agent", "--swarm", "s", "--agent", "a", "--dims", "7-3", timeout=50)
    assert r.returncode == 2 and "--dims '7-3' is invalid" in r.stderr
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a policy")
    r = hswarm("agent", "--swarm", "s", "--agent", "a", "--dims", "0", "--policy", str(junk),
               "--connect", f"tcp/127.0.0.1:{session.free_port()}", timeout=50)
    assert r.returncode == 2 and "not an hswarm policy artifact" in r.stderr
    r = hswarm("plant", "bicycle", "--policy", str(junk), timeout=50)
    assert r.returncode == 2 and "not an hswarm policy artifact" in r.stderr
    r = hswarm("run", "bicycle", "--policy", str(junk), "--zenoh-config",
               str(tmp_path / "none.json5"), timeout=50)
    assert r.returncode == 2 and "does not exist" in r.stderr


@pytest.mark.timeout(60)
def test_plant_names_the_missing_agents(tmp_path_factory) -> None:
    bike = bicycle_policy_file(tmp_path_factory)
    port = session.free_port()
    r = hswarm("plant", "bicycle", "--policy", str(bike), "--agents", "2", "--swarm", "lonely",
               "--listen", f"tcp/127.0.0.1:{port}", "--wait-timeout", "1", timeout=50)
    assert r.returncode == 2
    assert "agents agent_0, agent_1 of swarm 'lonely' did not come up" in r.stderr
    assert "hswarm agent --swarm" in r.stderr


def test_free_port_is_bindable_and_outside_the_ephemeral_range():
    """Ports for listeners that peers reach before they listen stay out of the range the kernel
    hands out as source ports (a reconnecting peer could otherwise connect to itself)."""
    import socket

    lo_eph, _ = session._ephemeral_range()
    for _ in range(20):
        port = session.free_port()
        assert 10000 <= port < lo_eph
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", port))


def test_close_within_bounds_a_wedged_close_and_finish_exits_anyway(tmp_path) -> None:
    """A close that never returns (as Zenoh's does when its routing is wedged) costs at most the
    timeout, is recorded, and the process still exits with its code and its output flushed --
    even with a non-daemon thread still blocked, which would hold a normal exit forever."""
    script = textwrap.dedent(
        """
        import threading, time
        from agents import session
        calls = []
        assert session.close_within([lambda: calls.append(1)], timeout=5) and calls == [1]
        assert not session.STUCK
        forever = threading.Event()
        threading.Thread(target=forever.wait).start()  # non-daemon: blocks a normal exit
        t = time.monotonic()
        ok = session.close_within([lambda: 1 / 0, forever.wait], timeout=0.3, what="the test")
        print("ok", ok, "waited", round(time.monotonic() - t, 1), "stuck", len(session.STUCK))
        print("exiting", end="")  # no newline: only an explicit flush gets this out
        session.finish(7)
        """
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert r.returncode == 7, r.stdout + r.stderr
    assert "ok False waited 0.3 stuck 1" in r.stdout and r.stdout.endswith("exiting")
    assert "the test did not close within 0.3 s" in r.stderr
