"""FiniteMDP validation, the LP facade's errors (both backends), LPOptions and the LP
reformulations with their inverses."""

import dataclasses
import json

import numpy as np
import pytest

from hswarm import lp
from hswarm.mdp import FiniteMDP


def _mdp():
    P = np.full((2, 3, 3), 1 / 3)
    return P, np.zeros((3, 2))


def test_valid_mdp_and_value_iteration():
    rng = np.random.default_rng(0)
    m = FiniteMDP.random(10, 4, rng, gamma=0.95)
    V, Q = m.value_iteration()
    assert np.allclose(V, Q.max(axis=1))
    assert np.allclose(V, (m.R + m.gamma * np.einsum("ast,t->sa", m.P, V)).max(axis=1))


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda P, R, g: (P[:, :, :2], R, g), "n_states, n_states"),
        (lambda P, R, g: (P, R.T, g), r"R must be shaped \(n_states, n_actions\)"),
        (lambda P, R, g: (P * 0.9, R, g), "rows of P must sum to 1"),
        (lambda P, R, g: (np.where(np.arange(3) == 0, -0.5, 0.75) * np.ones_like(P), R, g),
         "negative probability"),
        (lambda P, R, g: (P, R, 1.0), r"gamma must lie in \(0, 1\)"),
        (lambda P, R, g: (P, R, 0.0), r"gamma must lie in \(0, 1\)"),
        (lambda P, R, g: (P, np.full_like(R, np.nan), g), "finite"),
    ],
)
def test_invalid_mdps_are_clear_errors(mutate, match):
    P, R = _mdp()
    with pytest.raises(ValueError, match=match):
        FiniteMDP(*mutate(P, R, 0.9))


@pytest.mark.parametrize("backend", lp.BACKENDS)
def test_lp_solves_and_reports(backend):
    # min x + y  s.t.  x + 2y >= 2,  x, y >= 0  -> (0, 1), objective 1
    r = lp.solve([1, 1], A_ub=[[-1, -2]], b_ub=[-2], bounds=(0, None), backend=backend)
    assert r.status == "optimal" and r.backend == backend
    assert np.allclose(r.x, [0, 1], atol=1e-7) and abs(r.objective - 1) < 1e-7
    assert r.seconds >= 0


@pytest.mark.parametrize("backend", lp.BACKENDS)
def test_lp_infeasible(backend):
    with pytest.raises(lp.LPInfeasible, match="constraints contradict"):
        lp.solve([1], A_ub=[[1], [-1]], b_ub=[-1, -1], backend=backend)


@pytest.mark.parametrize("backend", lp.BACKENDS)
def test_lp_unbounded(backend):
    with pytest.raises(lp.LPUnbounded, match="regularise"):
        lp.solve([1, 1], A_ub=[[-1, -2]], b_ub=[-2], backend=backend)


def test_lp_check_false_returns_status():
    r = lp.solve([1], A_ub=[[1], [-1]], b_ub=[-1, -1], check=False, backend="highs")
    assert r.status == "infeasible" and r.x is None and not r.success


def test_lp_bad_input():
    with pytest.raises(ValueError, match="unknown"):
        lp.solve([1], backend="cplex")
    with pytest.raises(ValueError, match="columns"):
        lp.solve([1, 2], A_ub=[[1]], b_ub=[1])
    with pytest.raises(ValueError, match="NaN"):
        lp.solve([np.nan])


# ---------------------------------------------------------------- LPOptions
def test_lp_options_defaults_replace_and_record():
    o = lp.LPOptions()
    assert (o.backend, o.constraint_generation, o.cg_threshold) == ("highs", "auto", 5000)
    assert (o.jobs, o.presolve, o.tol, o.time_limit) == (1, False, 1e-9, None)
    assert (o.nonneg, o.weight_bound, o.objective, o.orthonormal) == (False, None, "all", None)
    assert o.warm_start is True and "warm_start" in lp.LPOptions.SAME_LP
    p = o.replace(cg_init=50, nonneg=True)
    assert (p.cg_init, p.nonneg, o.cg_init, o.nonneg) == (50, True, None, False)  # o unchanged
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.jobs = 2
    d = json.loads(json.dumps(p.to_dict()))  # the record is plain JSON
    assert list(d) == list(lp.LPOptions.names()) and lp.LPOptions.from_dict(d) == p
    # a result's record also holds the method arguments: strict=False reads the options back
    assert lp.LPOptions.from_dict(dict(d, psi=0.1, perturb=None), strict=False) == p
    # numbers are normalised, so the record does not depend on how a value was spelled
    q = lp.LPOptions(jobs=np.int64(2), weight_bound=1000, constraint_generation=np.True_)
    assert type(q.jobs) is int and type(q.weight_bound) is float
    assert q.constraint_generation is True and q == lp.LPOptions(jobs=2, weight_bound=1e3,
                                                                 constraint_generation=True)
    assert lp.as_options(None) == o and lp.as_options({"nonneg": True}).nonneg
    assert lp.LPOptions.SAME_LP <= set(lp.LPOptions.names())


def test_lp_options_unknown_names_suggest_the_right_one():
    with pytest.raises(TypeError, match=r"no option 'cg_intit' \(did you mean 'cg_init'\?\)"):
        lp.LPOptions(cg_intit=5)
    with pytest.raises(TypeError, match="'weightbound' .*did you mean 'weight_bound'"):
        lp.LPOptions().replace(weightbound=1.0)
    with pytest.raises(TypeError, match="psi.*keywords of ralp/h_alp/h_ralp"):
        lp.LPOptions.from_dict({"psi": 0.1})
    with pytest.raises(TypeError):
        lp.LPOptions("highs")  # keyword-only
    with pytest.raises(TypeError, match="must be an LPOptions"):
        lp.as_options("highs")


@pytest.mark.parametrize("name, value, need", [
    ("backend", "cplex", "use one of"),
    ("presolve", None, "True or False"),
    ("tol", 0.0, "> 0"),
    ("time_limit", -1, "> 0"),
    ("jobs", 0, "integer >= 1"),
    ("jobs", 1.5, "integer >= 1"),
    ("constraint_generation", "yes", "True, False or 'auto'"),
    ("constraint_generation", 1, "True, False or 'auto'"),
    ("cg_threshold", -1, "integer >= 0"),
    ("cg_init", 0, "integer >= 1"),
    ("cg_add", True, "integer >= 1"),
    ("cg_tol", -1e-7, ">= 0"),
    ("cg_bound", np.inf, "finite"),
    ("cg_max_rounds", None, "integer >= 0"),
    ("warm_start", "on", "True or False"),
    ("nonneg", "yes", "True or False"),
    ("weight_bound", 0.0, "> 0"),
    ("weight_bound", np.nan, "finite"),
    ("objective", "mean", "use one of"),
    ("orthonormal", "auto", "True or False"),
    ("svd_cutoff", 1.0, "< 1"),
    ("svd_rank", 0, "integer >= 1"),
])
def test_lp_options_bad_values_name_the_option_and_the_fix(name, value, need):
    with pytest.raises(ValueError, match=f"LPOptions {name}=.* is invalid: .*{need}") as info:
        lp.LPOptions(**{name: value})
    assert info.value.option == name


# ---------------------------------------------------------------- reformulations and inverses
def _random_lp(seed=0, m=300, n=12):
    """``min cᵀx s.t. G x ≥ h`` that is bounded with the box or L1 bound, feasible at 0."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(m, n))
    return rng.normal(size=n), G, -rng.uniform(0.5, 1.0, m), rng


def test_l1_split_round_trip_and_solution():
    c, G, h, rng = _random_lp()
    J = np.arange(1, c.size)  # coordinate 0 (the "constant") is free
    split = lp.L1Split(c.size, J, 2.0)
    x = rng.normal(size=c.size)
    z = split.lift(x)
    assert z.size == split.n_split == c.size + J.size
    assert np.all(z[J] >= 0) and np.all(z[c.size:] >= 0)
    np.testing.assert_array_equal(split.recover(z), x)  # apply (lift) then recover
    A_x, b_x = split.budget()
    assert A_x @ z == pytest.approx(np.abs(x[J]).sum()) and b_x[0] == 2.0
    assert split.objective(c) @ z == pytest.approx(c @ x)
    np.testing.assert_allclose(split.rows(G) @ z, G @ x)
    # bounds lo ≤ x ≤ hi carry over so that p − q ranges over exactly [lo, hi]
    lo, hi = np.array([-1.0, -2.0, -np.inf]), np.array([3.0, np.inf, 4.0])
    lo_z, hi_z = lp.L1Split(3, np.array([1, 2]), 1.0).bounds(lo, hi)
    np.testing.assert_array_equal(lo_z, [-1, 0, 0, 0, 0])
    np.testing.assert_array_equal(hi_z, [3, np.inf, 4, 2, np.inf])
    # the expanded LP's optimum, recovered, is the optimum of an independent L1 formulation
    # (|x_j| ≤ t_j, Σ t ≤ ψ) of the same problem
    opts = lp.LPOptions(constraint_generation=False)
    x1, stats = lp.solve_ge(c, G, h, opts, split=split, box=lp.Box(10.0))
    n, k = c.size, J.size
    T = np.zeros((k, n))
    T[np.arange(k), J] = 1.0
    A = np.block([[-G, np.zeros((G.shape[0], k))], [T, -np.eye(k)], [-T, -np.eye(k)],
                  [np.zeros((1, n)), np.ones((1, k))]])
    b = np.concatenate([-h, np.zeros(2 * k), [2.0]])
    ref = lp.solve(np.concatenate([c, np.zeros(k)]), A, b, bounds=[(-10, 10)] * n + [(0, None)] * k,
                   backend="highs")
    assert c @ x1 == pytest.approx(ref.objective, rel=1e-9, abs=1e-9)
    assert np.abs(x1[J]).sum() <= 2.0 + 1e-9 and np.all(G @ x1 >= h - 1e-9)
    assert stats.cols == split.n_split and stats.rows == G.shape[0]


def test_box_bounds_and_identity_inverse():
    lo, hi = lp.Box(3.0, n_boxed=2).apply(4)
    np.testing.assert_array_equal(lo, [-3, -3, -np.inf, -np.inf])
    np.testing.assert_array_equal(hi, [3, 3, np.inf, np.inf])
    lo, hi = lp.Box(None).apply(3)
    assert np.all(np.isinf(lo)) and np.all(np.isinf(hi))
    x = np.arange(3.0)
    assert lp.Box(1.0).recover(x) is x
    c, G, h, _ = _random_lp(1, m=5)  # fewer rows than variables: unbounded without the box
    with pytest.raises(lp.LPUnbounded):
        lp.solve_ge(c, G, h, lp.LPOptions())
    x, _ = lp.solve_ge(c, G, h, lp.LPOptions(), box=lp.Box(0.5))
    assert np.abs(x).max() <= 0.5 + 1e-9 and np.abs(x).max() > 0.49  # the box binds


def test_orthonormal_basis_round_trip():
    rng = np.random.default_rng(2)
    M = rng.normal(size=(40, 3)) @ rng.normal(size=(3, 6))  # rank 3 in 6 features
    basis = lp.OrthonormalBasis.fit(M)
    assert basis.rank == 3 and lp.OrthonormalBasis.fit(M, rank=2).rank == 2
    Psi = basis.apply(M)
    np.testing.assert_allclose(Psi.T @ Psi / M.shape[0], np.eye(3), atol=1e-10)  # unit-RMS, ⟂
    u = rng.normal(size=3)
    np.testing.assert_allclose(basis.lift(basis.recover(u)), u, atol=1e-12)
    np.testing.assert_allclose(M @ basis.recover(u), Psi @ u, atol=1e-10)  # same values
    w = basis.recover(u)  # in the kept row space: recover(lift(w)) == w
    np.testing.assert_allclose(basis.recover(basis.lift(w)), w, atol=1e-10)


@pytest.mark.parametrize("warm", [False, True])
@pytest.mark.parametrize("l1", [False, True])
def test_constraint_generation_equals_the_direct_solve(l1, warm):
    c, G, h, _ = _random_lp(3, m=2000, n=10)
    split = lp.L1Split(c.size, np.arange(c.size), 3.0) if l1 else None
    box = lp.Box(None if l1 else 1.0)
    direct, d_stats = lp.solve_ge(c, G, h, lp.LPOptions(constraint_generation=False),
                                  box=box, split=split)
    opts = lp.LPOptions(constraint_generation=True, cg_init=20, cg_add=10, warm_start=warm)
    cg, stats = lp.solve_ge(c, G, h, opts, box=box, split=split)
    assert d_stats.rounds == 0 and stats.rounds > 0 and stats.active_rows < G.shape[0]
    assert len(stats.round_seconds) == stats.rounds + 1
    assert c @ cg == pytest.approx(c @ direct, rel=1e-7, abs=1e-9)
    assert np.all(G @ cg >= h - 1e-6)
    # "auto" switches on above cg_threshold rows
    assert lp.LPOptions(cg_threshold=G.shape[0] - 1).use_constraint_generation(G.shape[0])
    assert not lp.LPOptions(cg_threshold=G.shape[0]).use_constraint_generation(G.shape[0])


def test_warm_started_rounds_restart_from_the_basis():
    """One HiGHS model across the rounds: the same optimum as rebuilding every round, in fewer
    simplex iterations (the rounds after the first start from a dual feasible basis), and the
    same rows chosen while the two paths' iterates agree."""
    c, G, h, _ = _random_lp(5, m=4000, n=30)
    split = lp.L1Split(c.size, np.arange(1, c.size), 5.0)
    opts = lp.LPOptions(constraint_generation=True, cg_init=40, cg_add=20)
    cold, cs = lp.solve_ge(c, G, h, opts.replace(warm_start=False), split=split)
    warm, ws = lp.solve_ge(c, G, h, opts, split=split)
    assert cs.rounds >= 3 and ws.rounds >= 3
    assert c @ warm == pytest.approx(c @ cold, rel=1e-7, abs=1e-9)
    assert np.all(G @ warm >= h - 1e-6) and np.abs(warm[1:]).sum() <= 5.0 + 1e-6
    assert ws.iterations < cs.iterations
    # Clarabel has no basis: warm_start changes nothing there
    a, _ = lp.solve_ge(c, G, h, opts.replace(backend="clarabel", warm_start=True), split=split)
    b, _ = lp.solve_ge(c, G, h, opts.replace(backend="clarabel", warm_start=False), split=split)
    np.testing.assert_array_equal(a, b)


def test_a_warm_round_that_loses_accuracy_is_solved_again():
    """A real LP where HiGHS (1.16), restarted from the previous round's basis, ends with model
    status "Unknown": the pendulum's tuned H-RALP, run 0 at 500 episodes, dimension 7 face 0
    (found by the first warm-started sweep; the run then fell back to Clarabel for 199 s).  The
    round is run again from scratch in the same model, and HiGHS then says "optimal" for a point
    0.005 short of one of its active rows; the check of the active rows catches that and the LP
    is finished cold, at the cold path's optimum."""
    from hswarm import alp
    from hswarm.lab import paper

    s = paper.settings("pendulum", "h-ralp", None, "tuned")
    dom = paper.make_domain("pendulum", None, "tuned")
    smp = paper.collect(dom, 500, 0, 0)
    fm = paper.feature_map(s).fit(smp.s)
    vf = paper.feature_map(dict(s, sigma=float(s["sigma_v"]))).fit(smp.s)
    opts = alp._options(paper.lp_options(s, "h-ralp"), s["psi"])
    data, bits = alp._prepare(smp, fm, dom.gamma, opts, None, None), dom.code.bits_of(smp.a)
    data_v = alp._prepare(smp, vf, dom.gamma, opts, None, None)
    wv, _ = alp._ralp_lp(data_v, s["psi"], opts, "V")
    V = (data_v.Psi2 @ wv) * data.live
    i, x = 7, 0
    mask = bits[:, i] == x
    c = data.Psi[mask].sum(axis=0) / data.n  # objective "face"
    G, h = data.Psi[mask], data.r[mask] + data.gamma * data.live[mask] * V[mask]
    split = alp._l1_bound(data, c.size, s["psi_faces"])
    warm, ws = lp.solve_ge(c, G, h, opts, split=split)
    cold, _ = lp.solve_ge(c, G, h, opts.replace(warm_start=False), split=split)
    assert ws.warm_retries >= 1, "this LP no longer trips HiGHS: pick another"
    assert ws.warm_fallbacks == 1  # the rerun's "optimal" fails the check: solved cold
    assert c @ warm == pytest.approx(c @ cold, rel=1e-7)
    for w in (warm, cold):
        assert np.all(G @ w >= h - 1e-6 * max(1.0, np.abs(h).max()))


@pytest.mark.parametrize("warm", [False, True])
def test_constraint_generation_failures_say_what_to_change(warm):
    c, G, h, _ = _random_lp(4, m=2000, n=10)
    o = lp.LPOptions(warm_start=warm)
    with pytest.raises(lp.LPInaccurate, match="cg_max_rounds"):
        lp.constraint_generation(c, G, h, *lp.Box(1.0).apply(c.size),
                                 o.replace(cg_init=5, cg_add=1, cg_max_rounds=0))
    with pytest.raises(lp.LPUnbounded, match="cg_bound"):  # no box: unbounded
        lp.constraint_generation(-np.ones(2), np.array([[1.0, 0.0], [0.0, 1.0]]), np.zeros(2),
                                 *lp.Box(None).apply(2), o)
    # x >= 1 and -x >= 0 on one variable: infeasible, said as such on either path
    with pytest.raises(lp.LPInfeasible, match="infeasible"):
        lp.constraint_generation(np.ones(1), np.array([[1.0], [-1.0]]), np.array([1.0, 0.0]),
                                 *lp.Box(None).apply(1), o.replace(cg_init=2))
