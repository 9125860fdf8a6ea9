"""RALP, H-ALP and H-RALP: exactness on tabular MDPs, control on a 1-D toy, equal paths."""

import numpy as np
import pytest

from hswarm import alp, exact, lp
from hswarm.codes import ActionCode
from hswarm.families import ActionSetFamily
from hswarm.features import FeatureMap, TabularFeatures
from hswarm.lp import LPOptions
from hswarm.mdp import FiniteMDP
from hswarm.samples import Samples

GAMMA = 0.9


# ---------------------------------------------------------------- a small finite MDP, tabular
def tabular_case(seed=0, n_states=12, bits=3, gamma=GAMMA, terminal=False):
    """Deterministic random MDP (one successor per (s, a)) with every (s, a) sampled once."""
    rng = np.random.default_rng(seed)
    code = ActionCode([(-1, 1, bits, "binary")])
    mdp = FiniteMDP.random(n_states, code.n_actions, rng, gamma=gamma, n_successors=1)
    s = np.repeat(np.arange(n_states), code.n_actions)
    a = np.tile(np.arange(code.n_actions), n_states)
    s2 = mdp.P[a, s].argmax(axis=1)
    done = np.zeros(s.size, bool)
    if terminal:  # state 0 is absorbing with value 0: transitions into it are terminal
        P = mdp.P.copy()
        P[:, 0, :] = 0.0
        P[:, 0, 0] = 1.0
        R = mdp.R.copy()
        R[0] = 0.0
        mdp = FiniteMDP(P, R, gamma)
        keep = s != 0
        s, a, s2, done = s[keep], a[keep], s2[keep], s2[keep] == 0
    r = mdp.R[s, a]
    smp = Samples(s[:, None] * 1.0, a, r, s2[:, None] * 1.0, done, code.n_actions)
    return mdp, code, smp, TabularFeatures(n_states)


def h_table(W):
    """``W (d, 2, S)`` of one-hot features -> rows ``2i + x`` as in ActionSetFamily.h."""
    return W.reshape(-1, W.shape[-1])


@pytest.mark.parametrize("backend", ["highs", "clarabel"])
def test_h_alp_full_recovers_exact_h_star(backend):
    mdp, code, smp, fm = tabular_case()
    ref = exact.solve(mdp, ActionSetFamily.h(code), "joint")
    res = alp.h_alp(smp, fm, code, GAMMA, full=True, options=LPOptions(backend=backend))
    assert res.status == "optimal" and res.W.shape == (code.d, 2, fm.k)
    np.testing.assert_allclose(h_table(res.W), ref.X, atol=1e-5)
    assert len(res.lp_seconds) == code.d  # one joint LP per dimension


def test_h_alp_variants_recover_h_star():
    mdp, code, smp, fm = tabular_case(seed=3, n_states=9, bits=4)
    ref = exact.solve(mdp, ActionSetFamily.h(code), "two_stage")
    for kw, opt in (
        ({}, {}),  # §6: joint LP for dimension 0, trivial LPs for the rest
        ({"full": True, "v_vars": True}, {}),  # the literal LP with one V per sampled next state
        ({}, {"orthonormal": False, "objective": "face", "nonneg": True}),
        ({}, {"constraint_generation": True, "cg_init": 20, "cg_add": 7}),
    ):
        res = alp.h_alp(smp, fm, code, GAMMA, **kw, options=LPOptions(**opt))
        np.testing.assert_allclose(h_table(res.W), ref.X, atol=1e-5, err_msg=str((kw, opt)))
    # the policy acts greedily: its vertex maximises Q* in every state
    V, Q = mdp.value_iteration()
    bits = res.policy.select_batch(np.arange(9.0)[:, None])
    best = Q[np.arange(9), code.vertex_of(bits)]
    np.testing.assert_allclose(best, Q.max(axis=1), atol=1e-6)


def test_h_ralp_full_solves_the_bounded_joint_lp_per_dimension():
    mdp, code, smp, fm = tabular_case(seed=2, n_states=8, bits=3)
    ref = exact.solve(mdp, ActionSetFamily.h(code), "joint")
    loose = float(np.abs(ref.X).sum())  # a bound no face pair reaches: the joint LP = H*
    res = alp.h_ralp(smp, fm, code, GAMMA, psi=loose, full=True)
    np.testing.assert_allclose(h_table(res.W), ref.X, atol=1e-5)
    assert len(res.lps) == code.d and res.v_result is None and res.policy.summary["full"]
    # the bound is on each dimension's pair: ‖w_i0‖₁ + ‖w_i1‖₁ ≤ 2ψ (H* is the least feasible
    # point and ≥ 0 here, so the LP is feasible exactly when every pair's norm of H* fits)
    pair = np.abs(ref.X).reshape(code.d, 2, -1).sum(axis=2)  # (d, 2) face norms
    psi = 0.505 * float(pair.sum(axis=1).max())
    ok = alp.h_ralp(smp, fm, code, GAMMA, psi=loose, psi_faces=psi, full=True)
    np.testing.assert_allclose(h_table(ok.W), ref.X, atol=1e-5)
    with pytest.raises(lp.LPInfeasible):
        alp.h_ralp(smp, fm, code, GAMMA, psi=loose, psi_faces=0.49 * float(pair.sum(1).min()),
                   full=True)
    # the trivial-LP H-RALP with the same bounds is another LP (per face, RALP's V)
    short = alp.h_ralp(smp, fm, code, GAMMA, psi=loose)
    assert len(short.lps) == 1 + 2 * code.d and "full" not in short.policy.summary


def test_ralp_without_psi_recovers_v_star_and_terminal_samples():
    for terminal in (False, True):
        mdp, code, smp, fm = tabular_case(seed=1, terminal=terminal)
        V, _ = mdp.value_iteration()
        res = alp.ralp(smp, fm, GAMMA)
        visited = np.unique(smp.s[:, 0]).astype(int)  # terminal state 0 is never a sample's s
        np.testing.assert_allclose(res.w[visited], V[visited], atol=1e-6)
        res2 = alp.ralp(smp, fm, GAMMA,
                        options=LPOptions(backend="clarabel", orthonormal=False))
        np.testing.assert_allclose(res2.w[visited], V[visited], atol=1e-6)


def test_h_alp_with_terminal_samples_matches_exact():
    mdp, code, smp, fm = tabular_case(seed=2, terminal=True)
    ref = exact.solve(mdp, ActionSetFamily.h(code), "two_stage")
    res = alp.h_alp(smp, fm, code, GAMMA, full=True)
    np.testing.assert_allclose(h_table(res.W)[:, 1:], ref.X[:, 1:], atol=1e-5)


def test_reward_perturbation_breaks_ties_and_needs_rng():
    mdp, code, smp, fm = tabular_case(seed=4)
    tied = Samples(smp.s, smp.a, np.ones(len(smp)), smp.s2, smp.done, code.n_actions)
    with pytest.raises(ValueError, match="rng"):
        alp.h_alp(tied, fm, code, GAMMA, perturb=1e-3)
    res = alp.h_alp(tied, fm, code, GAMMA, perturb=1e-3, rng=np.random.default_rng(0))
    m = res.policy.margins(np.arange(12.0)[:, None])
    assert np.all(np.abs(m) > 1e-9)  # every comparison decided
    assert np.abs(res.W).max() < 10 + 1e-2  # values of reward ~1 at gamma 0.9


# ---------------------------------------------------------------- 1-D toy control problem
TOY = ActionCode([(-1, 1, 3, "gray")])


def toy_step(x, u):
    """Unstable 1-D plant: x' = 1.1 x + 0.1 u; reward 1 - x'^2 while |x'| <= 1, else 0, end."""
    x2 = 1.1 * x + 0.1 * u
    done = np.abs(x2) > 1
    return x2, np.where(done, 0.0, 1 - x2**2), done


def toy_samples(rng, episodes=50, steps=20):
    """Random-action episodes from x ~ U[-1, 1] (the paper's 'random episodes')."""
    parts = []
    x = rng.uniform(-1, 1, episodes)
    alive = np.ones(episodes, bool)
    for _ in range(steps):
        a = rng.integers(0, TOY.n_actions, episodes)
        x2, r, d = toy_step(x, TOY.values_of(TOY.bits_of(a))[:, 0])
        parts.append((x[alive], a[alive], r[alive], x2[alive], d[alive]))
        alive &= ~d
        x = x2
    s, a, r, s2, d = (np.concatenate(p) for p in zip(*parts))
    return Samples(s[:, None], a, r, s2[:, None], d, TOY.n_actions)


def toy_return(act, x0, steps=200):
    x, total, alive = np.array(x0, float), np.zeros(len(x0)), np.ones(len(x0), bool)
    for _ in range(steps):
        x2, r, d = toy_step(x, act(x))
        total += np.where(alive, r, 0.0)
        alive &= ~d
        x = np.where(alive, x2, x)
    return float(total.mean())


@pytest.mark.parametrize("method", ["h_alp", "h_ralp"])
def test_learned_h_policy_beats_random_on_toy(method):
    smp = toy_samples(np.random.default_rng(0))
    fm = FeatureMap(n_components=1, grid=[(-2, 2, 200)], sigma=1.0).fit(smp.s)
    if method == "h_alp":
        res = alp.h_alp(smp, fm, TOY, 0.95)
    else:
        res = alp.h_ralp(smp, fm, TOY, 0.95, psi=10.0)
        # the L1 bound holds on every face's weights (constant excluded)
        assert np.abs(res.W[:, :, :-1]).sum(axis=2).max() <= 10.0 + 1e-6
        # psi_faces bounds the face LPs instead; V (the RALP) is the same
        wide = alp.h_ralp(smp, fm, TOY, 0.95, psi=10.0, psi_faces=40.0)
        assert np.allclose(wide.V, res.V)
        l1 = np.abs(wide.W[:, :, :-1]).sum(axis=2).max()
        assert 10.0 + 1e-3 < l1 <= 40.0 + 1e-6
    x0 = np.linspace(-0.9, 0.9, 10)
    rng = np.random.default_rng(1)
    random_score = toy_return(lambda x: rng.uniform(-1, 1, x.size), x0)
    score = toy_return(lambda x: res.policy.act_batch(x[:, None])[:, 0], x0)
    assert random_score < 20 and score > 150, (random_score, score)


def test_h_ralp_v_in_its_own_features_on_toy():
    """v_fmap: RALP's V in one basis, the faces in another; the trivial LPs read only V's values."""
    smp = toy_samples(np.random.default_rng(0))
    faces_fm = FeatureMap(n_components=1, grid=[(-2, 2, 40)], sigma=0.3).fit(smp.s)
    v_fm = FeatureMap(n_components=1, grid=[(-2, 2, 40)], sigma=1.0).fit(smp.s)
    res = alp.h_ralp(smp, faces_fm, TOY, 0.95, psi=10.0, v_fmap=v_fm)
    ralp = alp.ralp(smp, v_fm, 0.95, psi=10.0, options=LPOptions(orthonormal=False))
    np.testing.assert_allclose(res.v_result.w, ralp.w, atol=1e-6)  # V is v_fm's RALP
    np.testing.assert_allclose(res.V, v_fm.transform(smp.s2) @ ralp.w * ~smp.done, atol=1e-6)
    assert res.v_fmap is v_fm and res.W.shape[2] == faces_fm.k
    same = alp.h_ralp(smp, faces_fm, TOY, 0.95, psi=10.0)  # V in the faces' features
    assert not np.allclose(same.V, res.V, atol=1e-3)
    x0 = np.linspace(-0.9, 0.9, 10)
    assert toy_return(lambda x: res.policy.act_batch(x[:, None])[:, 0], x0) > 150


def test_literal_paper_features_on_toy():
    """The paper's H-ALP features (50 RBFs, sigma = 10): rank-deficient, solved in the
    orthonormal basis of their span."""
    smp = toy_samples(np.random.default_rng(2))
    fm = FeatureMap(n_components=1, grid=[(-1.5, 1.5, 50)], sigma=10).fit(smp.s)
    res = alp.h_alp(smp, fm, TOY, 0.95)
    assert res.rank < 10
    x0 = np.linspace(-0.9, 0.9, 10)
    assert toy_return(lambda x: res.policy.act_batch(x[:, None])[:, 0], x0) > 150


def test_constraint_generation_equals_direct_solve():
    smp = Samples.concatenate([toy_samples(np.random.default_rng(s)) for s in range(6)])
    fm = FeatureMap(n_components=1, grid=[(-2, 2, 30)], sigma=0.5).fit(smp.s)
    S = np.linspace(-1, 1, 201)[:, None]
    for psi, base in ((None, LPOptions(nonneg=True)), (5.0, LPOptions())):
        direct = alp.ralp(smp, fm, 0.95, psi, options=base.replace(constraint_generation=False))
        cg_opts = base.replace(constraint_generation=True, cg_init=50)
        cg = alp.ralp(smp, fm, 0.95, psi, options=cg_opts)
        assert cg.lps[0].rounds > 0 and cg.lps[0].active_rows < direct.lps[0].rows
        assert cg.objective == pytest.approx(direct.objective, rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(cg.values(fm, S), direct.values(fm, S), atol=1e-4)
        for cg_mode in (False, True):  # presolve changes the path, not the LP
            pre = alp.ralp(smp, fm, 0.95, psi, options=cg_opts.replace(
                constraint_generation=cg_mode, presolve=True))
            assert pre.objective == pytest.approx(direct.objective, rel=1e-6, abs=1e-6)
    d = alp.h_alp(smp, fm, TOY, 0.95,
                  options=LPOptions(nonneg=True, constraint_generation=False))
    c = alp.h_alp(smp, fm, TOY, 0.95,
                  options={"nonneg": True, "constraint_generation": True, "cg_init": 64})
    np.testing.assert_allclose(c.policy.h_values(S), d.policy.h_values(S), atol=1e-4)
    np.testing.assert_array_equal(c.policy.select_batch(S), d.policy.select_batch(S))


def test_jobs_give_the_same_policy():
    smp = toy_samples(np.random.default_rng(3))
    fm = FeatureMap(n_components=1, grid=[(-2, 2, 20)], sigma=0.5).fit(smp.s)
    a = alp.h_ralp(smp, fm, TOY, 0.95, psi=10.0, options=LPOptions(jobs=1))
    b = alp.h_ralp(smp, fm, TOY, 0.95, psi=10.0, options=LPOptions(jobs=2))
    np.testing.assert_allclose(a.W, b.W, atol=1e-9)


# ---------------------------------------------------------------- failures say what to do
def test_unbounded_lp_names_dimension_and_remedy():
    s = np.array([[0.0], [0.5]])
    smp = Samples(s, np.array([0, 7]), np.ones(2), np.array([[0.9], [-0.9]]), np.zeros(2, bool), 8)
    fm = FeatureMap(grid=[(-1, 1, 9)], sigma=0.2, standardize=False).fit(np.array([[-1], [1.0]]))
    for cg in (False, True):
        with pytest.raises((lp.LPUnbounded, lp.LPInfeasible)) as info:
            alp.h_alp(smp, fm, TOY, 0.95, options=LPOptions(constraint_generation=cg))
        msg = str(info.value)
        assert "dimension 0" in msg and "nonneg=True" in msg and "psi" in msg
    # the remedies work: H >= 0 on the samples, or a weight box, bound it
    alp.h_alp(smp, fm, TOY, 0.95, options=LPOptions(nonneg=True))
    for v_vars in (False, True):
        res = alp.h_alp(smp, fm, TOY, 0.95, v_vars=v_vars, options=LPOptions(weight_bound=1e3))
        assert np.abs(res.W).max() <= 1e3 * (1 + 1e-9)
        assert np.abs(res.W).max() > 1e3 * 0.99  # the box binds: the LP needs it


def test_bad_options_are_clear():
    mdp, code, smp, fm = tabular_case()
    with pytest.raises(ValueError, match="rewards >= 0"):
        neg = Samples(smp.s, smp.a, smp.r - 5, smp.s2, smp.done, code.n_actions)
        alp.h_alp(neg, fm, code, GAMMA, options=LPOptions(nonneg=True))
    with pytest.raises(ValueError, match="not invariant"):
        alp.ralp(smp, fm, GAMMA, psi=1.0, options=LPOptions(orthonormal=True))
    with pytest.raises(ValueError, match="not invariant"):
        alp.h_ralp(smp, fm, code, GAMMA, 1.0, options=LPOptions(orthonormal=True))
    with pytest.raises(ValueError, match="backend"):
        alp.ralp(smp, fm, GAMMA, options={"backend": "cplex"})
    with pytest.raises(ValueError, match="objective='all'"):
        alp.ralp(smp, fm, GAMMA, options=LPOptions(objective="face"))
    with pytest.raises(TypeError, match="cg_init"):  # the old keyword style: a clear error
        alp.ralp(smp, fm, GAMMA, options={"cg_intit": 5})
    with pytest.raises(TypeError, match="LPOptions"):
        alp.ralp(smp, fm, GAMMA, options=[("nonneg", True)])
    with pytest.raises(ValueError, match="face"):
        one_face = smp.subset(code.bits_of(smp.a)[:, 1] == 0)
        alp.h_alp(one_face, fm, code, GAMMA)
    with pytest.raises(ValueError, match="gamma"):
        alp.ralp(smp, fm, 1.0)
    with pytest.raises(ValueError, match=r"call fmap.fit\(samples.s\)"):
        alp.h_alp(smp, FeatureMap(grid=[(-1, 1, 3)]), code, GAMMA)
    with pytest.raises(ValueError, match="the code has 4"):
        alp.h_alp(smp, fm, ActionCode([(-1, 1, 2)]), GAMMA)
    with pytest.raises(ValueError, match="psi"):
        alp.h_ralp(smp, fm, code, GAMMA, None)
    with pytest.raises(ValueError, match="psi_faces"):
        alp.h_ralp(smp, fm, code, GAMMA, 1.0, psi_faces=-1.0)


def test_orthonormal_basis_leaves_plain_alp_unchanged():
    """Plain ALP/H-ALP depend on the features only through their span: solving in the
    orthonormal basis (no truncation on well-conditioned features) gives the same values."""
    smp = toy_samples(np.random.default_rng(4))
    fm = FeatureMap(n_components=1, grid=[(-2, 2, 8)], sigma=0.5).fit(smp.s)
    S = np.linspace(-1, 1, 101)[:, None]
    opts = LPOptions(nonneg=True, svd_cutoff=1e-12)
    raw = alp.h_alp(smp, fm, TOY, 0.95, options=opts.replace(orthonormal=False))
    orth = alp.h_alp(smp, fm, TOY, 0.95, options=opts.replace(orthonormal=True))
    assert orth.rank == fm.k
    np.testing.assert_allclose(orth.policy.h_values(S), raw.policy.h_values(S), atol=1e-6)
    v_raw = alp.ralp(smp, fm, 0.95, options=LPOptions(orthonormal=False)).values(fm, S)
    v_orth = alp.ralp(smp, fm, 0.95, options=LPOptions(orthonormal=True, svd_cutoff=1e-12)
                      ).values(fm, S)
    np.testing.assert_allclose(v_orth, v_raw, atol=1e-6)
