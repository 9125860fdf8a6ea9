"""Features that compose (issue 22): a restart after a live swap rejoins under the new policy;
``--gather first`` is hedged (and keeps an ensemble's vote the ensemble's); bad output paths and
step numbers are refused before anything starts, and an output that fails after the run costs
the file, never the summary."""

from __future__ import annotations

import re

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
    ens = train_policy("pendulum", "h-alp-ens3", episodes=50, seed=0)  # balances 300 steps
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
    assert sw["agents_switched"] == 1 and sw["agents_started_on_it"] == ["agent_1"]
    assert sw["agents_not_switched"] == []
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


# ---------------------------------------------------------------------- 2. the hedged gather
@pytest.mark.timeout(150)
def test_gather_first_does_not_wait_for_a_slow_copy_and_gather_all_does(pend) -> None:
    """2 agents, 2 copies: each agent holds every dimension, and agent_1 holds each answer
    20 ms. Under --gather first the plant steps on agent_0's copy: agent_1 is counted as not
    waited for on (nearly) every step and its bits come late, nothing is missing; under
    --gather all it waits for agent_1 every time (none late, none not waited for)."""
    from agents.launcher import parse_fault, run

    slow = [parse_fault("delay:agent_1:20")]
    n = 200
    first = run("h", "pendulum", pend["old"], 2, steps=n, swarm="hedge1", deadline_ms=2000,
                replicas=2, gather="first", faults=slow)
    every = run("h", "pendulum", pend["old"], 2, steps=n, swarm="hedge2", deadline_ms=2000,
                replicas=2, gather="all", faults=slow)
    for s in (first, every):
        assert s["steps"] == n and s["missing_bits"] == 0 and s["held_bits"] == 0
        assert s["deadline_steps"] == 0 and s["agreement"] == 1.0
    assert first["gather"] == "first" and first["not_waited_for"] >= 0.9 * n
    # the slow copy's answers, for steps already taken (it answers the newest queued state)
    assert first["late_bits"] > 0
    assert every["not_waited_for"] == 0 and every["late_bits"] == 0


@pytest.mark.timeout(150)
def test_gather_first_with_an_ensemble_keeps_the_ensembles_decision(pend, tmp_path) -> None:
    """3 member files as one ensemble, 3 agents, 3 copies, --gather first, agents 1 and 2 slow:
    every agent holds every dimension, so one copy of each came from agent_0 alone -- a mix of
    members, not their vote. The hedge waits for a copy of every (dimension, member), so every
    step is the ensemble's decision."""
    import json

    from swarm_helpers import hswarm

    files = [str(m.save(tmp_path / f"m{r}.npz")) for r, m in enumerate(pend["ens"].members)]
    out = tmp_path / "s.json"
    r = hswarm("run", "pendulum", *sum((["--policy", f] for f in files), []), "--agents", "3",
               "--steps", "300", "--gather", "first", "--deadline-ms", "2000",
               "--fault", "delay:agent_1:5", "--fault", "delay:agent_2:5",
               "--json", str(out), "--quiet", timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads(out.read_text())
    assert s["policy_kind"] == "h-ensemble" and s["replicas"] == 3 and s["gather"] == "first"
    assert s["steps"] == 300 and s["missing_bits"] == 0 and s["held_bits"] == 0
    assert s["agreement"] == 1.0


# ---------------------------------------------------------------------- 3. outputs and steps
PRE_RUN = {
    "record dir missing (training)": (["--episodes", "5", "--record", "/nonexistent/x.npz"],
                                      "--record /nonexistent/x.npz: the directory /nonexistent "
                                      "does not exist"),
    "json dir missing": (["--policy", "{old}", "--json", "/nonexistent/x.json"],
                         "--json /nonexistent/x.json: the directory"),
    "json is a directory": (["--policy", "{old}", "--json", "{tmp}"], "is a directory"),
    "swap inside the lead": (["--policy", "{old}", "--swap-policy", "{new}", "--swap-at", "1"],
                             "--swap-at 1 is outside 51..2999"),
    "swap after the run": (["--policy", "{old}", "--steps", "300", "--swap-policy", "{new}",
                            "--swap-at", "300"], "--swap-at 300 is outside 51..299"),
    "fault after the run": (["--policy", "{old}", "--steps", "300", "--fault",
                             "kill:agent_0@300"], "--fault kill:agent_0@300 is at step 300"),
    "restart after the run (training)": (["--episodes", "5", "--steps", "300", "--fault",
                                          "restart:agent_0@5000"], "raise --steps"),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", list(PRE_RUN))
def test_outputs_and_steps_are_checked_before_anything_starts(case, pend, tmp_path) -> None:
    from swarm_helpers import hswarm

    extra, msg = PRE_RUN[case]
    subst = {"old": pend["old_file"], "new": pend["new_file"], "tmp": str(tmp_path)}
    r = hswarm("run", "pendulum", "--agents", "2", *[a.format(**subst) for a in extra],
               timeout=90)
    assert r.returncode == 2, (r.returncode, r.stdout[-1000:], r.stderr[-2000:])
    assert msg in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr  # one line
    # before training and before any process
    assert "trained" not in r.stdout and "waiting for them to join" not in r.stdout, r.stdout


@pytest.mark.timeout(60)
def test_hswarm_plant_checks_its_json_path_first(pend) -> None:
    from swarm_helpers import hswarm

    r = hswarm("plant", "pendulum", "--policy", pend["old_file"], "--json",
               "/nonexistent/x.json", "--wait-timeout", "60", timeout=50)
    assert r.returncode == 2 and "--json /nonexistent/x.json" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and "waiting for agents" not in r.stdout


@pytest.mark.timeout(150)
def test_an_output_lost_after_the_run_keeps_the_summary_and_says_so(pend, tmp_path) -> None:
    """The output directory is removed while the swarm runs: the summary is printed, then one
    error per output, and the exit status is 4 (ran, an output could not be written)."""
    import shutil
    import subprocess
    import sys

    from agents.plant import EXIT_OUTPUT

    out = tmp_path / "out"
    out.mkdir()
    cmd = [sys.executable, "-m", "hswarm.cli", "run", "pendulum", "--policy", pend["old_file"],
           "--agents", "2", "--steps", "1500", "--quiet", "--deadline-ms", "2000",
           "--fault", "delay:agent_0:2",  # >= 3 s of stepping after the join
           "--json", str(out / "s.json"), "--record", str(out / "r.npz")]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        head = []
        while "running 1500 steps" not in (line := p.stdout.readline()):
            assert line, ("".join(head), p.stderr.read())
            head.append(line)
        shutil.rmtree(out)  # the swarm is stepping now
        stdout, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == EXIT_OUTPUT == 4, (p.returncode, stdout[-1500:], stderr[-2000:])
    assert "Traceback" not in stderr, stderr
    assert re.search(r"^ +steps +1500$", stdout, re.M) and "agreement" in stdout, stdout
    errors = stderr.strip().splitlines()
    assert any(e.startswith(f"hswarm run: --json {out / 's.json'}: could not write")
               for e in errors), stderr
    assert any(e.startswith(f"hswarm run: --record {out / 'r.npz'}: could not write")
               for e in errors), stderr
