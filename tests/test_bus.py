"""Redundant planes (agents/bus.py): one Zenoh session per plane in every process.

On real sessions over loopback: a publication sent on both planes arrives once (the second copy
counted as a duplicate), a repeat on the same plane is passed on, a token is alive while alive
on any plane.  On a real swarm with two ``hswarm router`` processes: killing either router
changes only counters -- beside the control with one router, where the same kill brings the
bicycle down.
"""

from __future__ import annotations

import time

import pytest
import zenoh
from swarm_helpers import bicycle_policy_file, hswarm

from agents import session
from agents.bus import Bus


def _until(cond, timeout: float = 15.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _drain(sub) -> list:
    out = []
    while (x := sub.try_recv()) is not None:
        out.append(x)
    return out


@pytest.mark.timeout(90)
def test_second_copies_are_discarded_and_tokens_live_on_any_plane() -> None:
    eps = [f"tcp/127.0.0.1:{session.free_port()}" for _ in range(2)]
    listen = session.open_bus(session.plane_configs("plant", eps))
    talk = session.open_bus(session.plane_configs("agent", eps))
    assert isinstance(listen, Bus) and isinstance(talk, Bus)
    try:
        sub = listen.declare_subscriber("hswarm/t/bits/*")
        live = listen.liveliness().declare_subscriber("hswarm/t/alive/*", history=True)
        pub = talk.declare_publisher("hswarm/t/bits/a")
        # both planes carry the subscription before we count
        probe = b"probe"
        assert _until(lambda: (pub.put(probe), time.sleep(0.05),
                               listen.stats.received[0] > 0 and listen.stats.received[1] > 0)[-1])
        time.sleep(0.2)
        _drain(sub)
        dup0 = listen.stats.duplicates
        for i in range(20):
            pub.put(f"m{i}".encode())
        assert _until(lambda: listen.stats.duplicates - dup0 >= 20, 10)
        got = [bytes(s.payload.to_bytes()) for s in _drain(sub)]
        assert got == [f"m{i}".encode() for i in range(20)]  # once each, in order
        # the same bytes again on one plane: someone publishing twice, passed on
        talk.planes[0].put("hswarm/t/bits/a", b"m3")
        assert _until(lambda: sub.try_recv() is not None, 5)

        token = talk.liveliness().declare_token("hswarm/t/alive/a")
        assert _until(lambda: any(s.kind == zenoh.SampleKind.PUT for s in _drain(live)), 10)
        # plane 0 of the agent goes: still alive (plane 1), and the plane's loss is recorded
        talk.planes[0].close()
        assert _until(lambda: any(e["plane"] == 0 and e["event"] == "lost all tokens"
                                  for e in listen.stats.events), 10)
        time.sleep(0.5)
        assert _drain(live) == []  # no DELETE while plane 1 has the token
        talk.planes[1].close()  # the last plane: now it is gone
        assert _until(lambda: any(s.kind == zenoh.SampleKind.DELETE for s in _drain(live)), 10)
        del token
    finally:
        talk.close()
        listen.close()


@pytest.fixture(scope="module")
def bike(tmp_path_factory):
    from hswarm.policy import HPolicy

    return HPolicy.load(bicycle_policy_file(tmp_path_factory))


@pytest.mark.timeout(240)
def test_killing_either_router_changes_only_counters(bike) -> None:
    """Two routers (two planes): router0 killed at step 300 and restarted at 500, router1
    killed at 1100 once plane 0 is back: every step gets every bit, nobody dies.  One router:
    the same kill brings the bicycle down (the check can fail)."""
    from agents.launcher import parse_fault, run

    def plane0_back(plant) -> bool:
        ev = plant.z.stats.events
        lost = [i for i, e in enumerate(ev) if e["plane"] == 0 and e["event"] == "lost all tokens"]
        return bool(lost) and any(e["plane"] == 0 and e["event"] == "first token"
                                  for e in ev[lost[-1]:])

    def hold(plant, procs):  # noqa: ARG001 (the second kill only once plane 0 is back)
        if plant.steps == 1099:
            assert _until(lambda: plane0_back(plant), 30), plant.z.stats.events

    faults = [parse_fault(f) for f in ("kill:router0@300", "restart:router0@500",
                                       "kill:router1@1100")]
    s = run("h", "bicycle", bike, 4, steps=1500, swarm="planes2", deadline_ms=1000,
            routers=2, faults=faults, on_step=hold)
    assert s["steps"] == 1500 and s["terminated"] is False
    assert [f["fault"] for f in s["faults"]] == [str(f) for f in faults]
    assert s["missing_bits"] == 0 and s["held_bits"] == 0 and s["deaths"] == {}
    assert s["agreement"] == 1.0 and s["agent_to_agent_messages"] == 0
    bus = s["bus"]
    assert bus["planes"] == 2 and bus["duplicates"] > 1000 and bus["overflow"] == 0
    lost = [(e["plane"], e["event"]) for e in bus["events"] if e["event"] == "lost all tokens"]
    assert lost == [(0, "lost all tokens"), (1, "lost all tokens")]
    assert s["routers"]["exit_codes"]["router1"] != 0
    for r in s["agent_reports"].values():
        assert r["bus"]["planes"] == 2 and r["bus"]["duplicates"] > 0
        assert r["state_steps"]["repeated"] == 0  # second copies never reach the inbox

    one = run("h", "bicycle", bike, 4, steps=1500, swarm="planes1", deadline_ms=1000,
              routers=1, faults=[parse_fault("kill:router0@300")])
    assert one["terminated"] is True and one["steps"] < 1500
    assert one["bus"] is None and sum(one["deaths"].values()) == 4


def test_plane_options_are_clear_errors(tmp_path_factory) -> None:
    bike = str(bicycle_policy_file(tmp_path_factory))
    ep = f"tcp/127.0.0.1:{session.free_port()}"
    for extra, msg in ((["--plane", ep], "--plane given once"),
                       (["--routers", "2", "--connect", ep], "--routers starts the routers"),
                       (["--routers", "9"], "--routers 9"),
                       (["--plane", ep, "--plane", ep + "1", "--listen", ep], "drop --listen")):
        r = hswarm("run", "bicycle", "--policy", bike, "--agents", "2", "--steps", "10", *extra,
                   timeout=60)
        assert r.returncode == 2 and msg in r.stderr, r.stdout + r.stderr
        assert "Traceback" not in r.stderr
    r = hswarm("router", "--plane", ep, "--plane", ep + "1", timeout=30)
    assert r.returncode == 2 and "a router is one plane" in r.stderr, r.stderr
    r = hswarm("agent", "--swarm", "x", "--agent", "a", "--dims", "0", "--plane", ep,
               "--plane", ep, timeout=30)
    assert r.returncode == 2 and "repeat" in r.stderr, r.stderr
    r = hswarm("swap", "--swarm", "x", bike, "--plane", ep, "--plane", ep + "1", timeout=30)
    assert r.returncode == 2 and "asks the plant once" in r.stderr, r.stderr
