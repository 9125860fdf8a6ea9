"""``hswarm bench chaos``, short: 10 500 steps (waiting mode, ~30-50 s) of chaos with all five
fault kinds on real processes and real Zenoh (4 agents, 3 copies, two routers), and the same
machinery with one copy of each dimension, where killing the holder of the moving bit must be
reported as a fall with a non-zero exit -- a verdict that could not say no would be no check."""

from __future__ import annotations

import json

import pytest

from hswarm.lab import bench_chaos as chaos
from hswarm.lab.bench_chaos import KINDS, ChaosOptions

pytestmark = pytest.mark.timeout(240)


def test_the_plan_is_seeded_and_leaves_every_fault_its_slot():
    o = ChaosOptions(minutes=10, seed=1)
    a, b = chaos.plan(o, 0.01), chaos.plan(o, 0.01)
    assert a == b and a != chaos.plan(o.replace(seed=2), 0.01)
    assert {f["kind"] for f in a} == set(KINDS)
    for f, g in zip(a, a[1:]):
        assert f["step"] < f["slot_end"] <= g["step"]
        assert f.get("restart_step", f["step"]) < f["slot_end"] - 300  # >= 3 s left to heal
    specs = [s for f in a for s in f.get("specs", ())]
    assert all(s.split(":")[0] in ("kill", "restart", "freeze") for s in specs)
    with pytest.raises(chaos.OptionError, match="--slot-s"):
        ChaosOptions(slot_s=3)
    with pytest.raises(chaos.OptionError, match="--kind"):
        ChaosOptions(kind=("meteor",))


def test_verdict_says_no_to_a_missing_agent_and_an_unhealed_fault():
    ok = {"planned_steps": 10, "launcher_faults": [], "summary": {"mixed_steps": 0},
          "end": {"alive": {"agent_0": True}, "running": {"agent_0": True},
                  "plane_tokens": [1, 1]},
          "faults": [{"id": 0, "kind": "agent_kill", "target": "agent_0", "applied_step": 3,
                      "healed": True}],
          "totals": {"stayed_up": True, "steps": 10, "fell_at": None, "not_back": [],
                     "deaths": {"agent_0": 1}, "rejoins": {"agent_0": 1}}}
    assert chaos.verdict(ok) == (0, [])
    bad = json.loads(json.dumps(ok))
    bad["faults"][0]["healed"] = False
    bad["totals"].update(not_back=["agent_0"], rejoins={})
    bad["end"]["alive"]["agent_0"] = False
    code, reasons = chaos.verdict(bad)
    assert code == chaos.EXIT_FAILED and len(reasons) == 4, reasons


def test_a_short_soak_stays_up_and_the_same_soak_with_one_copy_falls(tmp_path):
    # seed 89 draws all five kinds in 5 slots of 2 000 steps: router kill, agent kill, swap,
    # loss burst, freeze
    # waiting mode: the faults' mechanics and verdict without the 10 ms CPU deadline, which a
    # loaded 2-core machine cannot promise (the realtime soak is results/chaos/)
    o = ChaosOptions(minutes=1.75, seed=89, agents=4, slot_s=20, warmup_s=3, waiting=True,
                     out=str(tmp_path / "up"), swarm="chaos_up", quiet=True)
    rc = chaos.main(o)
    path = next((tmp_path / "up").glob("*-seed89-1.75min.json"))
    out = json.loads(path.read_text())
    assert path.with_suffix(".md").read_text().startswith("# hswarm bench chaos: seed 89")
    t = out["totals"]
    assert {f["kind"] for f in out["faults"]} == set(KINDS)
    assert rc == out["exit_status"] == 0, (out["reasons"], out["load"])
    assert out["run_options"]["realtime"] is False
    assert t["stayed_up"] and t["steps"] == 10500 and t["faults_healed"] == 5
    assert t["not_back"] == [] and t["deaths"] == t["rejoins"] and sum(t["deaths"].values())
    assert t["swaps"] == 1 and out["summary"]["mixed_steps"] == 0
    assert t["agreement"] == t["agreement_recomputed"]  # the per-window agreement is the plant's
    kill = next(f for f in out["faults"] if f["kind"] == "agent_kill")
    assert kill["cost"]["deaths"] == kill["cost"]["rejoins"] == 1
    assert kill["rejoin_step"] > kill["restart_step"] and kill["cost"]["decided_by_replica"] > 0
    burst = next(f for f in out["faults"] if f["kind"] == "loss_burst")
    assert burst["lost_steps"] > 0 and burst["cost"]["late_bits"] > 0

    # one copy: agent_0 holds dimension 0, whose bit moves; killed for 4.8 s (seed 1's draw)
    # nothing decides it and the bicycle falls: the soak must say so, and exit non-zero
    o = ChaosOptions(minutes=0.25, seed=1, agents=4, replicas=1, slot_s=8, warmup_s=3,
                     kind=("agent_kill",), victim=("agent_0",), down_s=5, waiting=True,
                     out=str(tmp_path / "down"), swarm="chaos_down", quiet=True)
    rc = chaos.main(o)
    out = json.loads(next((tmp_path / "down").glob("*.json")).read_text())
    assert rc == out["exit_status"] == chaos.EXIT_FELL
    assert not out["totals"]["stayed_up"] and out["totals"]["fell_at"] is not None
    assert any("FELL" in r for r in out["reasons"])
    assert out["faults"][0]["cost"]["steps_with_held_bits"] > 0
