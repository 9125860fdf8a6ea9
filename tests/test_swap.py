"""A policy swapped live, never mixed: announced ahead, fetched and verified by every agent,
switched at exactly one step; through hswarm run --swap-at and through hswarm swap."""

from __future__ import annotations

import subprocess
import sys

import pytest
from swarm_helpers import bicycle_policy_file

from agents import session


@pytest.fixture(scope="module")
def pols(tmp_path_factory):
    from hswarm.lab.paper import train_policy
    from hswarm.policy import HPolicy

    old = HPolicy.load(bicycle_policy_file(tmp_path_factory))
    new = train_policy("bicycle", "h-alp", episodes=50, seed=0, run=1)
    d = tmp_path_factory.mktemp("swap")
    pend = train_policy("pendulum", "h-alp", episodes=20, seed=0)
    return {"old": old, "new": new, "new_file": str(new.save(d / "new.npz")),
            "pendulum_file": str(pend.save(d / "pend.npz"))}


@pytest.mark.timeout(150)
def test_swap_at_a_step_switches_every_agent_at_that_step(pols) -> None:
    from agents.launcher import run

    old, new = pols["old"], pols["new"]
    assert old.policy_id != new.policy_id
    s = run("h", "bicycle", old, 4, steps=500, swarm="swap1", deadline_ms=2000,
            swap=(new, 300))
    assert s["steps"] == 500 and s["mixed_steps"] == 0 and s["old_policy_bits"] == 0
    [sw] = s["policy_switches"]
    assert sw["step"] == 300 and sw["policy_id"] == new.policy_id and sw["announced_at"] == 200
    assert sw["agents_switched"] == 4 and sw["agents_not_switched"] == []
    assert sw["slowest_fetch_s"] is not None and sw["slowest_fetch_s"] < 5
    assert s["policy_id"] == new.policy_id and s["missing_bits"] == 0
    # every step decided by the policy active for it (the agreement batch closes at the swap)
    assert s["agreement"] == 1.0
    for rep in s["agent_reports"].values():
        [e] = rep["swaps"]
        assert e["policy_id"] == new.policy_id and e["at_step"] == 300
        assert rep["policy_id"] == new.policy_id
    assert s["agent_to_agent_messages"] == 0  # the announcements are the plant's


@pytest.mark.timeout(150)
def test_hswarm_swap_hands_a_running_plant_a_new_policy(pols, tmp_path) -> None:
    from agents.launcher import run

    port = session.free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs = {}

    def swap_cmd(policy_file: str) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-m", "hswarm.cli", "swap", "--swarm", "swap2", "--connect", ep,
             policy_file], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def hook(plant, _) -> bool:
        if plant.steps == 50:  # a policy of another domain: refused, the run goes on
            procs["bad"] = swap_cmd(pols["pendulum_file"])
        if plant.steps == 150:
            procs["good"] = swap_cmd(pols["new_file"])
        # run on (up to 700 steps) until both answered and the good swap took effect
        return not (plant.steps > 150 and all(p.poll() is not None for p in procs.values())
                    and (plant.policy_id == pols["new"].policy_id
                         or procs["good"].returncode != 0))

    s = run("h", "bicycle", pols["old"], 4, steps=700, swarm="swap2", deadline_ms=2000,
            listen=[ep], auth=False, on_step=hook, realtime=True)
    out = {k: p.communicate(timeout=30) + (p.returncode,) for k, p in procs.items()}
    assert set(out) == {"bad", "good"}, (s["steps"], s["terminated"], s.get("stop_reason"))
    assert out["bad"][2] == 1 and "action code" in out["bad"][1], out["bad"]
    assert out["good"][2] == 0 and "decides from step" in out["good"][0], out["good"]
    step = int(out["good"][0].split("from step ")[1].split()[0])
    [sw] = s["policy_switches"]
    assert sw["step"] == step and sw["policy_id"] == pols["new"].policy_id
    assert s["mixed_steps"] == 0 and sw["agents_switched"] == 4
    # under --realtime on a shared machine some answers miss their 10 ms period (held bits);
    # every other step is the active policy's decision
    n = s["steps"]
    assert s["agreement"] * n >= n - s["steps_with_held_dimensions"] - 0.5


@pytest.mark.timeout(150)
def test_swap_between_ensembles_with_replicas(pols) -> None:
    """Replicas and ensembles swap the same way: every agent rebuilds its part (its copies'
    members) of the new ensemble and switches at the announced step."""
    from agents.launcher import run
    from hswarm.lab.paper import train_policy

    a = train_policy("bicycle", "h-alp-ens2", episodes=50, seed=0, run=0)
    b = train_policy("bicycle", "h-alp-ens2", episodes=50, seed=0, run=1)
    s = run("h", "bicycle", a, 4, steps=400, swarm="swapens", deadline_ms=2000, replicas=2,
            swap=(b, 250))
    [sw] = s["policy_switches"]
    assert sw["step"] == 250 and sw["agents_switched"] == 4 and s["mixed_steps"] == 0
    assert s["policy_kind"] == "h-ensemble" and s["policy_id"] == b.policy_id
    n = s["steps"]
    assert s["agreement"] * n >= n - s["steps_with_held_dimensions"] - 0.5


@pytest.mark.timeout(60)
def test_a_swap_keeps_the_kind_the_agents_were_started_for(pols) -> None:
    """Agents of an H policy run without --copies, so an ensemble cannot replace it live (nor an
    H policy an ensemble): the plant refuses with the reason instead of agents that never switch."""
    from agents.plant import Plant, PlantError, close_plant
    from hswarm.lab.paper import train_policy

    ens = train_policy("bicycle", "h-alp-ens2", episodes=10, seed=0)
    z = session.open_session(session.make_config(
        "plant", listen=[f"tcp/127.0.0.1:{session.free_port()}"]))
    plant = Plant(z, "kind", "bicycle", pols["old"], 4, replicas=2)
    try:
        with pytest.raises(PlantError, match="an ensemble by an ensemble"):
            plant.swap(ens)
        assert plant.swap(pols["new"]) == plant.steps + plant.swap_lead
    finally:
        close_plant(plant, z)
