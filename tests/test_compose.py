"""Features that compose (issue 22): a restart after a live swap rejoins under the new policy;
``--gather first`` is hedged (and keeps an ensemble's vote the ensemble's); bad output paths and
step numbers are refused before anything starts, and an output that fails after the run costs
the file, never the summary."""

from __future__ import annotations

import pytest

#: long enough that a restarted process (~1 s to start) answers a few hundred steps
PENDULUM_STEPS = 1500


@pytest.fixture(scope="module")
def pend(tmp_path_factory):
    """Two pendulum H-ALP policies (another data set each) and a 3-member ensemble, saved."""
    from hswarm.lab.paper import train_policy

    d = tmp_path_factory.mktemp("compose")
    old = train_policy("pendulum", "h-alp", episodes=20, seed=0, run=0)
    new = train_policy("pendulum", "h-alp", episodes=20, seed=0, run=1)
    ens = train_policy("pendulum", "h-alp-ens3", episodes=20, seed=0)
    return {"old": old, "new": new, "ens": ens, "old_file": str(old.save(d / "old.npz")),
            "new_file": str(new.save(d / "new.npz")), "ens_file": str(ens.save(d / "ens.npz"))}


# ---------------------------------------------------------------------- 1. restart after a swap
@pytest.mark.timeout(150)
def test_an_agent_restarted_after_a_swap_rejoins_under_the_new_policy(pend) -> None:
    """The restarted agent is started with its first command line (the replaced --policy-id);
    the plant answers that id with the policy that replaced it, so the agent rejoins and its
    bits are accepted under the new id -- and only then does the summary count the rejoin."""
    from agents.launcher import parse_fault, run

    old, new = pend["old"], pend["new"]
    assert old.policy_id != new.policy_id
    faults = [parse_fault("kill:agent_1@300"), parse_fault("restart:agent_1@350")]
    s = run("h", "pendulum", old, 2, steps=PENDULUM_STEPS, swarm="swaprst", deadline_ms=2000,
            replicas=2, swap=(new, 200), faults=faults)
    assert s["steps"] == PENDULUM_STEPS, s.get("stop_reason")
    [sw] = s["policy_switches"]
    assert sw["step"] == 200 and s["policy_id"] == new.policy_id and s["mixed_steps"] == 0
    # agent_1 decides moving bits of this policy (so its loss is no idle agent's)
    assert set(s["active_dimensions"]) & set(s["groups"]["agent_1"])
    assert s["deaths"] == {"agent_1": 1} and s["rejoins"] == {"agent_1": 1}
    assert s["not_back"] == []
    # missing from the kill until the restarted process answered, then never again
    missing = s["missing_by_agent"]["agent_1"]
    assert 50 <= missing <= PENDULUM_STEPS - 300 - 200, missing
    rep = s["agent_reports"]["agent_1"]  # the restarted incarnation's report
    assert rep["policy_id"] == new.policy_id and rep.get("swaps", []) == []
    assert rep["states_answered"] >= PENDULUM_STEPS - 300 - missing - 5
    assert s["agreement"] == 1.0 and s["held_bits"] == 0


@pytest.mark.timeout(120)
def test_an_agent_that_never_comes_back_is_not_a_rejoin(pend) -> None:
    """Killed for good: a death, no rejoin, and the summary names it as not back."""
    from agents.launcher import parse_fault, run
    from agents.plant import summary_table

    s = run("h", "pendulum", pend["old"], 2, steps=300, swarm="noback", deadline_ms=2000,
            replicas=2, faults=[parse_fault("kill:agent_1@100")])
    assert s["deaths"] == {"agent_1": 1} and s["rejoins"] == {}
    assert s["not_back"] == ["agent_1"]
    assert "NOT BACK: agent_1" in summary_table(s)
