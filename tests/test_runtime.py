"""The swarm runtime end to end: real processes, real Zenoh on loopback, unique ports."""

from __future__ import annotations

import json

import numpy as np
import pytest
from swarm_helpers import bicycle_policy_file, central_reward, hswarm

from agents import session, wire


@pytest.fixture(scope="module")
def bike(tmp_path_factory):
    return bicycle_policy_file(tmp_path_factory)


@pytest.mark.timeout(180)
def test_clean_bicycle_run_with_16_agents(bike, tmp_path) -> None:
    """16 agent processes, one bit each: full agreement, no agent-to-agent traffic, balanced."""
    from hswarm.policy import HPolicy

    out = tmp_path / "run.json"
    steps = 1500
    port = session.free_port()
    r = hswarm(
        "run", "bicycle", "--policy", str(bike), "--agents", "16", "--steps", str(steps),
        "--swarm", "clean16", "--listen", f"tcp/127.0.0.1:{port}", "--deadline-ms", "5000",
        "--json", str(out), "--quiet", timeout=170,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads(out.read_text())
    for key in (
        "domain", "agents", "steps", "total_reward", "terminated", "latency_us", "messages",
        "agent_to_agent_messages", "missing_bits", "late_bits", "invalid_messages", "agreement",
        "policy_id",
    ):
        assert key in s, key
    assert set(s["latency_us"]) >= {"p50", "p90", "p99", "max"}
    assert set(s["messages"]) >= {"state", "bits", "per_step"}
    assert s["agents"] == 16 and s["steps"] == steps
    assert s["terminated"] is False  # balanced for the whole run
    assert s["agreement"] == 1.0
    assert s["agent_to_agent_messages"] == 0
    assert s["missing_bits"] == 0 and s["late_bits"] == 0 and s["invalid_messages"] == 0
    assert s["messages"] == {"state": steps, "bits": 16 * steps, "per_step": 17.0}
    policy = HPolicy.load(bike)
    assert s["policy_id"] == policy.policy_id
    ref_total, ref_term = central_reward(policy, steps)
    assert s["total_reward"] == pytest.approx(ref_total, abs=1e-5) and not ref_term
    # each agent fetched the policy over the bus, heard only the state key, and exited cleanly
    reports = s["agent_reports"]
    assert sorted(reports) == sorted(f"agent_{i}" for i in range(16))
    for name, rep in reports.items():
        assert rep["received"][wire.state_key("clean16")] >= steps
        assert set(rep["received"]) <= {wire.state_key("clean16"), wire.policy_key("clean16")}
        assert rep["received"].get(wire.policy_key("clean16"), 0) >= 1
        assert rep["published"] == {wire.bits_key("clean16", name): rep["states_answered"]}
        assert rep["stopped_by"] == "signal" and rep["policy_id"] == policy.policy_id
        assert len(rep["dims"]) == 1
    assert set(s["agent_exit_codes"].values()) == {0}


@pytest.mark.timeout(120)
def test_separate_plant_and_agent_processes(bike, tmp_path) -> None:
    """The multi-host shape on one machine: `hswarm plant` and two `hswarm agent` processes
    started independently (agents first: they retry until the plant serves the policy)."""
    import subprocess
    import sys

    port = session.free_port()
    ep = f"tcp/127.0.0.1:{port}"
    agents = []
    try:
        for i, dims in enumerate(("0-7", "8-15")):
            agents.append(subprocess.Popen(
                [sys.executable, "-m", "hswarm.cli", "agent", "--swarm", "apart", "--agent",
                 f"agent_{i}", "--dims", dims, "--connect", ep, "--report",
                 str(tmp_path / f"a{i}.json")],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            ))
        out = tmp_path / "plant.json"
        r = hswarm("plant", "bicycle", "--policy", str(bike), "--swarm", "apart", "--listen", ep,
                   "--steps", "500", "--deadline-ms", "5000", "--json", str(out), "--quiet",
                   timeout=100)
        assert r.returncode == 0, r.stdout + r.stderr
        s = json.loads(out.read_text())
        assert s["agents"] == 2 and s["steps"] == 500 and s["agreement"] == 1.0
        assert s["missing_bits"] == 0 and s["invalid_messages"] == 0 and not s["terminated"]
        assert s["policy_requests"] == 2  # each agent fetched the (single-chunk) policy
    finally:
        for p in agents:
            p.terminate()
        for p in agents:
            p.wait(timeout=20)
    for i, p in enumerate(agents):
        assert p.returncode == 0, p.stdout.read().decode()
        rep = json.loads((tmp_path / f"a{i}.json").read_text())
        assert rep["states_answered"] == 500 and rep["stopped_by"] == "signal"
        assert set(rep["received"]) == {wire.state_key("apart"), wire.policy_key("apart")}


def _pids_of(marker: str) -> list[int]:
    """Processes whose command line contains ``marker`` (our unique swarm name)."""
    import os

    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/cmdline", "rb") as fh:
                    if marker.encode() in fh.read():
                        out.append(int(d))
            except OSError:
                pass
    return out


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_interrupted_run_stops_every_child_and_reports(bike, sig) -> None:
    import signal
    import subprocess
    import sys
    import time

    swarm = f"stop{sig.lower()}{session.free_port()}"
    p = subprocess.Popen(
        [sys.executable, "-m", "hswarm.cli", "run", "bicycle", "--policy", str(bike),
         "--agents", "2", "--steps", "1000000", "--swarm", swarm],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        # a test runner started in the background (`make test &`) has SIGINT ignored, which a
        # child inherits (Python then installs no KeyboardInterrupt): give it Ctrl-C back
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        seen = []
        while not (seen and seen[-1].startswith("step")):  # the first progress line
            seen.append(p.stdout.readline())
            assert seen[-1], "".join(seen)  # EOF before stepping: the run failed
        assert "all 2 agents joined" in "".join(seen)
        assert len(set(_pids_of(swarm)) - {p.pid}) == 2  # the agent processes
        p.send_signal(getattr(signal, sig))
        rest, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, rest
    assert "agreement" in rest and "missing bits" in rest  # the summary of what ran
    time.sleep(0.5)
    assert _pids_of(swarm) == []  # no child left behind


@pytest.mark.timeout(120)
def test_a_run_that_falls_exits_non_zero(bike, tmp_path) -> None:
    """The verdict can say no: an H policy with zero weights (every bit 0, a constant action)
    lets the bicycle fall; `hswarm run` still writes its summary, says so on stderr and exits
    with status 3 instead of 0."""
    import numpy as np

    from agents.plant import EXIT_FELL
    from hswarm.policy import HPolicy

    good = HPolicy.load(bike)
    zero = HPolicy(good.fmap, good.code, np.zeros_like(good.W), method="zero-weights")
    path = zero.save(tmp_path / "zero.npz")
    out = tmp_path / "run.json"
    r = hswarm("run", "bicycle", "--policy", str(path), "--agents", "2", "--steps", "3000",
               "--swarm", "falls", "--listen", f"tcp/127.0.0.1:{session.free_port()}",
               "--json", str(out), "--quiet", timeout=110)
    s = json.loads(out.read_text())
    assert s["terminated"] is True and s["steps"] < 3000
    assert r.returncode == EXIT_FELL == 3, r.stdout + r.stderr
    assert f"did not stay up: the episode terminated at step {s['steps']}" in r.stderr


@pytest.mark.timeout(90)
def test_the_echo_floor_answers_every_state_without_a_policy(bike) -> None:
    """`hswarm bench swarm`'s floor: echo agents answer every state with fixed bits 0, never
    fetch the policy, and the plant counts their bits like any agent's."""
    from agents.launcher import run
    from hswarm.artifact import load_policy

    steps = 300
    s = run("h", "bicycle", load_policy(bike), 2, steps=steps, echo=True, restart=True,
            swarm="echofloor", deadline_ms=5000)
    assert s["messages"] == {"state": steps, "bits": 2 * steps, "per_step": 3.0}
    assert s["missing_bits"] == 0 and s["invalid_messages"] == 0
    skey = wire.state_key("echofloor")
    for name, rep in s["agent_reports"].items():
        assert rep["role"] == "echo" and rep["states_answered"] == steps
        assert rep["received"] == {skey: steps}  # no policy fetched
        assert rep["published"] == {wire.bits_key("echofloor", name): steps}
        assert rep["loop_cpu_us_per_state"] > 0
    assert s["agreement"] < 1.0  # fixed bits are not the policy's decisions


@pytest.mark.timeout(90)
def test_summary_reports_the_dimensions_whose_bits_change(tmp_path_factory) -> None:
    """active_dimensions: the dimensions whose applied bit changed at least once (on the trained
    bicycle policy only a few of the 16); bit_changes counts them, matching the centralised
    policy on the same states."""
    from swarm_helpers import bicycle_policy_file

    from agents.launcher import run_swarm
    from hswarm.policy import HPolicy

    bike = HPolicy.load(bicycle_policy_file(tmp_path_factory))
    s = run_swarm("bicycle", bike, 4, steps=400, swarm="active", deadline_ms=2000)
    assert s["agreement"] == 1.0
    changes = np.asarray(s["bit_changes"])
    assert changes.shape == (16,) and s["active_dimensions"] == np.flatnonzero(changes).tolist()
    assert 1 <= len(s["active_dimensions"]) < 16
