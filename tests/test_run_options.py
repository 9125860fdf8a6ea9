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
