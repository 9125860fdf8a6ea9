"""The chain domain (issue 15): physics, LQR references, wide action codes, envs, features."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test
from scipy.integrate import quad_vec
from scipy.linalg import expm

import envs
from envs.swarm import Aggregator, parallel_env
from hswarm.codes import ActionCode
from hswarm.features import QuadraticFeatures, feature_map_from_dict
from hswarm.samples import Samples


class Act:
    """A controller ``S -> U`` in :func:`envs.evaluate`'s ``act_batch`` form."""

    def __init__(self, fn):
        self.act_batch = fn


def test_zero_order_hold_is_exact():
    dom = envs.domain("chain", n=3, c=0.3)
    N = 3
    T = 2 * np.eye(N) - np.eye(N, k=1) - np.eye(N, k=-1)
    Ac = np.block([[np.zeros((N, N)), np.eye(N)], [-dom.k * T, -dom.c * T]])
    Bc = np.vstack([np.zeros((N, N)), np.eye(N)])
    assert np.allclose(dom.A, expm(Ac * dom.dt), atol=1e-13)
    # B = ∫_0^dt expm(Ac τ) dτ Bc (by quadrature, independent of the augmented-matrix trick)
    B, _ = quad_vec(lambda tau: expm(Ac * tau) @ Bc, 0.0, dom.dt)
    assert np.allclose(dom.B, B, atol=1e-12)
    rng = np.random.default_rng(0)
    s, u = rng.uniform(-0.3, 0.3, (5, 6)), rng.uniform(-1, 1, (5, 3))
    s2, r, term = dom.step(s, u)
    assert np.allclose(s2, s @ dom.A.T + u @ dom.B.T)
    assert np.allclose(r, -((s[:, :3] ** 2).sum(1) + (u**2).sum(1)))
    assert not term.any()


def test_termination_and_lightly_damped_open_loop():
    dom = envs.domain("chain", n=4)
    s = dom.test_start(None, 1)
    s[0, 0] = 0.99
    s[0, 4] = 5.0  # fast first mass: leaves its box
    s2, r, term = dom.step(s, np.zeros((1, 4)))
    assert term[0] and r[0] == dom.fail_reward == pytest.approx(-400.0)
    # open loop: every mode decays, slowly (damping ratios in (0, 0.1])
    eig = np.linalg.eigvals(dom.A)
    zeta = -np.log(np.abs(eig)) / dom.dt / np.abs(np.log(eig.astype(complex)) / dom.dt)
    assert np.all(np.abs(eig) < 1) and 0 < zeta.min() and zeta.max() <= 0.1 + 1e-9


def test_lqr_reference():
    dom = envs.domain("chain", n=4)
    ref = dom.lqr()
    K, P, g = ref["K"], ref["P"], dom.gamma
    A, B, Q, R = dom.A, dom.B, dom.Q, dom.R
    # the discounted Riccati equation holds
    rhs = Q + g * A.T @ P @ A - g**2 * A.T @ P @ B @ np.linalg.solve(R + g * B.T @ P @ B,
                                                                     B.T @ P @ A)
    assert np.allclose(P, rhs, atol=1e-9)
    # V*(x0) is the discounted cost of the closed loop (long horizon)
    x, disc = dom.test_start(None, 1)[0], 0.0
    for t in range(3000):
        u = -K @ x
        disc += g**t * (x @ Q @ x + u @ R @ u)
        x = A @ x + B @ u
    assert disc == pytest.approx(ref["V_star_start"], rel=1e-9)
    # the bounds never bind from the test start; quantising costs little; open loop is worse
    assert ref["max_abs_u"] < dom.u_max and ref["max_abs_x"] <= dom.test_x
    assert ref["total_reward"] >= ref["total_reward_quantised"] >= 1.01 * ref["total_reward"]
    open_loop = envs.evaluate(dom, Act(lambda S: 0 * S[:, :4]), 1)
    assert open_loop.total_reward[0] < 3 * ref["total_reward"]
    quant = envs.evaluate(dom, Act(dom.lqr_controller()), 1)
    assert quant.total_reward[0] == pytest.approx(ref["total_reward_quantised"])


def test_wide_code_vertices_are_exact_python_ints():
    code = envs.domain("chain", n=16).code
    assert code.d == 128 and code.wide and code.n_actions == 2**128
    rng = np.random.default_rng(1)
    bits = code.random_bits(rng, 7)
    v = code.vertex_of(bits)
    assert v.dtype == object
    for b, x in zip(bits, v):
        assert x == sum(int(bi) << (127 - i) for i, bi in enumerate(b))
    assert np.array_equal(code.bits_of(v), bits)
    assert code.vertex_of(bits[0]) == v[0] and isinstance(code.vertex_of(bits[0]), int)
    with pytest.raises(ValueError, match="refusing"):
        code.all_values()
    with pytest.raises(ValueError, match="out of range"):
        code.bits_of(np.array([2**128], dtype=object))
    # narrow codes keep int64 vertices
    narrow = ActionCode([(-1, 1, 8, "gray")] * 7)
    assert not narrow.wide and narrow.vertex_of(narrow.random_bits(rng, 3)).dtype == np.int64


def test_random_episodes_on_a_wide_code_and_samples_file(tmp_path):
    dom = envs.domain("chain", n=16)
    samples = envs.random_episodes(dom, 5, np.random.default_rng(2))
    assert samples.a.dtype == object and samples.n_actions == 2**128
    # the recorded vertices are the actions applied
    s2, r, _ = dom.step(samples.s, dom.code.values_of(dom.code.bits_of(samples.a)))
    assert np.allclose(s2, samples.s2) and np.allclose(r, samples.r)
    back = Samples.load(samples.save(tmp_path / "wide.npz"))
    assert list(back.a) == list(samples.a) and back.n_actions == 2**128


def test_gymnasium_envs():
    env = gym.make("hswarm/ChainHypercube-v0", n=8)
    assert env.action_space == gym.spaces.MultiBinary(64)
    check_env(env.unwrapped, skip_render_check=True)
    check_env(gym.make("hswarm/Chain-v0", n=3).unwrapped, skip_render_check=True)
    with pytest.raises(ValueError, match="MultiBinary"):
        envs.gym_envs.DomainEnv("chain", hypercube=True, n=8)
    # the bit env steps exactly like the domain
    env.reset(seed=0)
    b = np.random.default_rng(0).integers(0, 2, 64)
    s2, r, *_ = env.step(b)
    d = env.unwrapped.domain
    ref = d.step(d.test_start(None, 1), d.code.values_of(b.astype(np.uint8))[None])
    assert np.allclose(s2, ref[0][0].astype(np.float32)) and r == pytest.approx(ref[1][0])


def test_pettingzoo_swarm_one_agent_per_actuator():
    env = parallel_env("chain", n=8)
    assert len(env.possible_agents) == 8
    assert all(env.action_space(a).n == 256 for a in env.possible_agents)
    parallel_api_test(env, num_cycles=20)
    agg = Aggregator(envs.domain("chain", n=16).code, 16)
    local = {a: i * 13 % 256 for i, a in enumerate(agg.agents)}
    vertex, u = agg(local)
    bits = agg.assemble(local)
    assert isinstance(vertex, int) and vertex >= 2**64
    assert np.allclose(u, agg.code.values_of(bits))


def test_quadratic_features_hold_the_lq_value_exactly():
    dom = envs.domain("chain", n=3)
    P = dom.lqr()["P"]
    S = np.random.default_rng(3).uniform(-1, 1, (400, 6)) * [1, 2, 3, 0.5, 1, 1]
    fm = QuadraticFeatures().fit(S)
    assert fm.k == 21 + 6 + 1 and fm.constant_index == fm.k - 1
    Phi = fm.transform(S)
    V = np.einsum("ni,ij,nj->n", S, P, S)
    w, *_ = np.linalg.lstsq(Phi, V, rcond=None)
    assert np.max(np.abs(Phi @ w - V)) < 1e-9 * np.abs(V).max()
    # a cubic is not in the span
    w3, *_ = np.linalg.lstsq(Phi, S[:, 0] ** 3, rcond=None)
    assert np.max(np.abs(Phi @ w3 - S[:, 0] ** 3)) > 0.1
    back = feature_map_from_dict(fm.to_dict())
    assert np.array_equal(back.transform(S[:5]), Phi[:5])
    assert np.array_equal(fm.transform_one(S[0]), Phi[0])


def test_banded_quadratic_features_keep_neighbouring_sites_only():
    dom = envs.domain("chain", n=6)
    P = dom.lqr()["P"]
    S = np.random.default_rng(4).uniform(-1, 1, (600, 12))
    fm = QuadraticFeatures(band=1, blocks=2).fit(S)
    # per site 3 products (x², xv, v²), per neighbouring pair 4: 6*3 + 5*4, + 12 linear + 1
    assert fm.k == 18 + 20 + 12 + 1
    i, j = fm._iu
    assert np.all(np.abs(i % 6 - j % 6) <= 1) and (0, 6) in set(zip(i.tolist(), j.tolist()))
    Phi = fm.transform(S)
    site = np.arange(12) % 6
    Pb = np.where(np.abs(site[:, None] - site[None, :]) <= 1, P, 0.0)
    Vb = np.einsum("ni,ij,nj->n", S, Pb, S)  # a banded quadratic is in the span ...
    w, *_ = np.linalg.lstsq(Phi, Vb, rcond=None)
    assert np.max(np.abs(Phi @ w - Vb)) < 1e-9 * np.abs(Vb).max()
    x05 = S[:, 0] * S[:, 5]  # ... a product of sites 0 and 5 is not
    w5, *_ = np.linalg.lstsq(Phi, x05, rcond=None)
    assert np.max(np.abs(Phi @ w5 - x05)) > 0.1
    back = feature_map_from_dict(fm.to_dict())
    assert back.k == fm.k and np.array_equal(back.transform(S[:5]), Phi[:5])
    assert "band" not in QuadraticFeatures().fit(S).to_dict()  # full maps' files unchanged
    with pytest.raises(ValueError, match="blocks=2 equal blocks"):
        QuadraticFeatures(band=1, blocks=2).fit(S[:, :11])
    with pytest.raises(ValueError, match="band=-1"):
        QuadraticFeatures(band=-1)


def test_h_alp_learns_on_the_two_mass_chain():
    from hswarm.lab import paper

    dom = paper.make_domain("chain", {"n": 2})
    s = paper.settings("chain", "h-alp", {"n": 2})
    samples = paper.collect(dom, 100, 0, 0)
    policy, info = paper.train(dom, "h-alp", samples, s, paper.train_rng(0, 100, 0))
    assert info["k"] == 15 and policy.code.d == 16
    res = envs.evaluate(dom, policy, 1)
    zero = envs.evaluate(dom, Act(lambda S: 0 * S[:, :2]), 1)
    # learned from random actions: better than doing nothing, not better than the optimum
    assert res.balanced[0]
    assert zero.total_reward[0] < res.total_reward[0] <= dom.lqr()["total_reward"]


class Bits:
    """A policy that always picks the same bits (``select_batch`` form)."""

    def __init__(self, bits):
        self.bits = np.asarray(bits, dtype=np.uint8)

    def select_batch(self, S):
        return np.tile(self.bits, (len(S), 1))


def test_policy_episodes_flip_the_policys_bits_with_the_given_probability():
    dom = envs.domain("chain", n=2)
    code = dom.code
    fixed = np.r_[np.ones(8, np.uint8), np.zeros(8, np.uint8)]
    own = envs.policy_episodes(dom, 20, np.random.default_rng(0), Bits(fixed), explore=0.0)
    assert len(own) > 100 and np.all(code.bits_of(own.a) == fixed)  # its own actions
    again = envs.random_episodes(dom, 20, np.random.default_rng(0))
    assert np.array_equal(own.s[0], again.s[0])  # the same training starts
    noisy = envs.policy_episodes(dom, 40, np.random.default_rng(1), Bits(fixed), explore=0.2)
    flipped = (code.bits_of(noisy.a) != fixed).mean()
    assert 0.17 < flipped < 0.23
    # rewards and next states are the domain's for the actions taken
    s2, r, _ = dom.step(noisy.s, code.values_of(code.bits_of(noisy.a)))
    assert np.allclose(s2, noisy.s2) and np.allclose(r[~noisy.done], noisy.r[~noisy.done])
    with pytest.raises(ValueError, match="explore=1.5"):
        envs.policy_episodes(dom, 2, np.random.default_rng(0), Bits(fixed), explore=1.5)
    with pytest.raises(ValueError, match=r"bits shaped \(\d+, 3\)"):
        envs.policy_episodes(dom, 2, np.random.default_rng(0), Bits([1, 0, 1]))


def test_h_alp_refine_adds_rounds_of_samples_around_its_policy():
    from hswarm.lab import paper

    dom = paper.make_domain("chain", {"n": 2})
    samples = paper.collect(dom, 30, 0, 0)
    s = paper.settings("chain", "h-alp-refine", {"n": 2, "rounds": 2})
    assert s["quad_band"] == 1 and s["explore"] == 0.05
    policy, info = paper.train(dom, "h-alp-refine", samples, s, np.random.default_rng(0))
    assert policy.method == "h-alp-refine" and policy.summary["rounds"] == 2
    assert info["n_lps"] == 3 * 31  # three H-ALP solves: 1 joint + 2 x 15 trivial each
    assert info["n_samples"] > 2.5 * len(samples)  # two more rounds of 30 episodes
    res = envs.evaluate(dom, policy, 1)
    zero = envs.evaluate(dom, Act(lambda S: 0 * S[:, :2]), 1)
    assert res.balanced[0] and res.total_reward[0] > zero.total_reward[0]
    for bad, match in (({"rounds": -1}, "rounds=-1"), ({"explore": 0.0}, "explore=0.0")):
        with pytest.raises(ValueError, match=match):
            paper.train(dom, "h-alp-refine", samples, dict(s, **bad))


def test_experiment_references_and_lockstep_fallback():
    from hswarm.lab import experiment, lockstep

    dom = envs.domain("chain", n=2)
    refs = experiment.reference_lines("chain", dom)
    assert [y for y, _ in refs] == [dom.lqr()["total_reward"],
                                    dom.lqr()["total_reward_quantised"]]
    # quadratic-feature H policies are tested one call per run, with the same result
    rng = np.random.default_rng(4)
    fm = QuadraticFeatures().fit(dom.training_starts(rng, 200))
    from hswarm.policy import HPolicy

    pols = [HPolicy(fm, dom.code, rng.normal(size=(16, 2, fm.k))) for _ in range(3)]
    got = lockstep.evaluate_many(dom, pols)
    for p, tot in zip(pols, got["total_reward"]):
        assert tot == pytest.approx(envs.evaluate(dom, p, 1).total_reward[0])
