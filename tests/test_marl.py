"""MARL libraries' own loops on the swarm env, unmodified: Stable-Baselines3 + SuperSuit, TorchRL.

The env-side part (equal action spaces for one shared policy, SuperSuit's vector wrappers) needs
no torch; the training test needs the ``marl`` extra, which ``make test`` installs.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, seed_test

from envs import swarm

ROOT = Path(__file__).resolve().parents[1]
MARL_MISSING = [m for m in ("torch", "stable_baselines3", "supersuit", "torchrl")
                if importlib.util.find_spec(m) is None]
needs_marl = pytest.mark.skipif(
    bool(MARL_MISSING),
    reason=f"{', '.join(MARL_MISSING)} not installed: pip install -e '.[marl]' (make test does)",
)


def _example(name="sb3_swarm"):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_equal_spaces_pass_the_checkers_and_keep_own_bits():
    # the bicycle's 16 dimensions over 3 agents: groups of 6, 5, 5 bits
    kw = {"domain": "bicycle", "groups": 3, "equal_spaces": True}
    env = swarm.parallel_env(**kw)
    assert {env.action_space(a).n for a in env.possible_agents} == {64}
    assert swarm.parallel_env("bicycle", 3).action_space("agent_2").n == 32
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(infinity|all zeros|different action).*")
        parallel_api_test(swarm.parallel_env(**kw), num_cycles=200)
        api_test(swarm.env(**kw), num_cycles=200)
        seed_test(functools.partial(swarm.env, **kw, start="train"), num_cycles=100)
    # agent_2 owns 5 bits: action 32 + 7 applies the same joint action as 7
    a, b = swarm.parallel_env(**kw), swarm.parallel_env(**kw)
    a.reset(seed=0)
    b.reset(seed=0)
    a.step({"agent_0": 3, "agent_1": 9, "agent_2": 32 + 7})
    b.step({"agent_0": 3, "agent_1": 9, "agent_2": 7})
    assert a.last_vertex == b.last_vertex
    np.testing.assert_array_equal(a.physical_state, b.physical_state)
    with pytest.raises(ValueError, match="out of range"):
        a.step({"agent_0": 64, "agent_1": 0, "agent_2": 0})


def test_time_limit_flag_on_the_last_step_only():
    env = swarm.parallel_env("pendulum", 8, max_cycles=3)
    env.reset(seed=0)
    zero = {x: 0 for x in env.possible_agents}
    mid = env.aggregator.local_actions(env.domain.code.bits_of_levels([127]))  # u ≈ 0
    for t in range(3):
        _, _, term, trunc, infos = env.step(mid)
        assert ("TimeLimit.truncated" in infos["agent_0"]) == (t == 2)
    assert infos["agent_0"]["TimeLimit.truncated"] is True and not any(term.values())
    env = swarm.parallel_env("pendulum", 8, max_cycles=100)
    env.reset(seed=0)
    while env.agents:  # all-zero bits: full force one way, the pendulum falls
        _, _, term, trunc, infos = env.step(zero)
    assert all(term.values()) and infos["agent_5"]["TimeLimit.truncated"] is False


@needs_marl
def test_supersuit_vector_env_over_unequal_groups():
    mod = _example()
    vec = mod.make_vec_env("bicycle", 3, copies=2, seed=0)
    assert vec.num_envs == 6 and vec.action_space.n == 64
    assert vec.observation_space.shape == (4 + 3,)  # state + agent indicator
    obs = vec.reset()
    assert obs.shape == (6, 7)
    np.testing.assert_array_equal(obs[:3, 4:], np.eye(3))
    obs, rew, done, infos = vec.step(np.zeros(6, dtype=np.int64))
    assert rew.shape == (6,) and infos[0]["t"] == 1 and "vertex" in infos[5]
    vec.close()


@needs_marl
@pytest.mark.timeout(240)
def test_sb3_ppo_trains_through_supersuit_and_beats_uniform(tmp_path):
    """PPO's own learn() on the 8-agent pendulum swarm, then a test from 10 shared starts."""
    mod = _example()
    out_file = tmp_path / "sb3.json"
    # 5000 timesteps: 20 PPO updates of 256; 10 000 learned no better (mean return 203 vs 264
    # at seed 0; uniform 6.5) in twice the time
    out = mod.main(["--domain", "pendulum", "--groups", "8", "--timesteps", "5000",
                    "--test-runs", "10", "--test-steps", "300", "--halp-episodes", "0",
                    "--json", str(out_file)])
    assert json.loads(out_file.read_text())["mean_return"] == out["mean_return"]
    tr = out["training"]
    # the library's loop ran end to end over the swarm env
    assert tr["timesteps"] >= 5000
    assert tr["library_steps"] * out["algorithm"]["n_envs"] == tr["timesteps"]
    assert tr["infos_from_swarm_env"] == tr["timesteps"]  # every agent step was a swarm step
    assert tr["episodes"] > 10 and tr["longest_episode"] >= 1
    assert out["agents"] == 8 and out["action_space"] == "Discrete(2)"
    res = out["results"]
    assert all(len(v["returns"]) == 10 for v in res.values())
    # learned: better than uniform random actions and than the same network before training
    assert res["sb3_ppo"]["mean_return"] > 1.5 * res["uniform"]["mean_return"], out["mean_return"]
    assert res["sb3_ppo"]["mean_return"] > res["sb3_ppo_untrained"]["mean_return"]


@needs_marl
@pytest.mark.timeout(240)
def test_torchrl_mappo_trains_through_pettingzoo_wrapper_and_beats_uniform(tmp_path):
    """TorchRL's PettingZooWrapper, Collector and ClipPPOLoss: 1 280 swarm steps, 8 agents."""
    mod = _example("torchrl_swarm")
    out = mod.main(["--domain", "pendulum", "--groups", "8", "--frames", "1280",
                    "--test-runs", "10", "--test-steps", "300", "--halp-episodes", "0",
                    "--json", str(tmp_path / "trl.json")])
    assert out["group_map"] == {"agent": [f"agent_{i}" for i in range(8)]}
    tr = out["training"]
    assert tr["frames"] == 1280 and tr["batches"] == 10 and tr["episodes"] > 10
    res = out["results"]
    assert res["torchrl_mappo"]["mean_return"] > 1.5 * res["uniform"]["mean_return"], res
    assert res["torchrl_mappo"]["mean_return"] > res["torchrl_untrained"]["mean_return"]
