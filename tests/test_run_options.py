"""``hswarm run --set KEY=VALUE`` (the env's parameters, for training and plant alike) and
``--restart`` (episodes restart until ``--steps``), on a real swarm."""

from __future__ import annotations

import json

from swarm_helpers import hswarm


def test_set_reaches_the_env_and_restart_runs_through_episodes(tmp_path) -> None:
    out = tmp_path / "s.json"
    r = hswarm("run", "pendulum", "--agents", "1", "--steps", "250", "--set",
               "test_max_steps=100", "--restart", "--json", str(out), "--quiet", timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads(out.read_text())
    # 100-step episodes (the --set), three of them to reach 250 steps (the --restart)
    assert s["steps"] == 250 and s["episodes"] == 3 and s["terminated"] is False
    assert s["agreement"] == 1.0 and s["missing_bits"] == 0

    r = hswarm("run", "pendulum", "--agents", "1", "--steps", "10", "--set", "bogus=1",
               timeout=120)
    assert r.returncode == 2 and "unknown setting 'bogus' for pendulum" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    # a method setting trains the policy and does not reach the plant's env
    r = hswarm("run", "pendulum", "--agents", "1", "--steps", "20", "--set", "h-alp.sigma=0.7",
               "--quiet", timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    r = hswarm("run", "pendulum", "--steps", "10", "--set", "novalue", timeout=60)
    assert r.returncode == 2 and "is not KEY=VALUE" in r.stderr, r.stderr


def test_a_wide_code_swarm_records_exact_vertices(tmp_path) -> None:
    """The chain at N = 8 (d = 64, 2^64 actions): a recording swarm keeps each applied vertex as
    an exact integer (above 2^63 too), not an overflowed int64."""
    from swarm_helpers import ROOT

    from hswarm.samples import Samples

    rec = tmp_path / "rec.npz"
    policy = ROOT / "results" / "chain" / "swarm" / "zero-force-n8-policy.npz"
    r = hswarm("run", "chain", "--set", "n=8", "--agents", "8", "--policy", str(policy),
               "--steps", "60", "--record", str(rec), "--explore", "0.5", "--seed", "1",
               "--quiet", timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    s = Samples.load(rec)
    assert len(s) == 60 and s.a.dtype == object
    assert max(s.a) >= 2**63  # explored vertices with the top bit set survive exactly
    assert all(0 <= int(a) < 2**64 for a in s.a)


def test_hswarm_run_chain_trains_the_refined_policy_by_default(tmp_path) -> None:
    """Without --policy, ``hswarm run chain`` trains the chain's ``run_method`` (h-alp-refine,
    100 episodes per round); ``--episodes`` changes the rounds' size, other domains keep H-ALP."""
    out, pol = tmp_path / "s.json", tmp_path / "p.npz"
    r = hswarm("run", "chain", "--set", "n=2", "--agents", "2", "--episodes", "20",
               "--json", str(out), "--save-policy", str(pol), timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "trained h-alp-refine for chain" in r.stdout, r.stdout
    s = json.loads(out.read_text())
    assert s["steps"] == 200 and not s["terminated"] and s["agreement"] == 1.0
    assert "active_dimensions" in s

    from hswarm.artifact import load_policy

    p = load_policy(pol)
    assert p.summary["rounds"] == 3 and p.summary["episodes"] == 20
    assert p.summary["n_samples"] > 3 * 20 * 10  # four rounds' worth of 20 episodes
