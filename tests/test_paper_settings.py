"""The paper's per-domain settings (§6) as data, and train_policy/train built on them."""

from __future__ import annotations

import numpy as np
import pytest

import envs
from hswarm.lab import paper
from hswarm.lp import LPOptions
from hswarm.policy import HPolicy


def test_stated_settings_match_section_6():
    s = paper.settings("bicycle", "h-alp")
    assert s["grid"] == [(-2.5, 2.5, 50)] and s["sigma"] == 10 and s["pca"] == 1
    s = paper.settings("bicycle", "h-ralp")
    assert s["grid"] == [(-2.5, 2.5, 200)] and s["sigma"] == 1 and s["psi"] == 0.1
    s = paper.settings("pendulum", "h-ralp")
    assert s["grid"] == [(-1.5, 1.5, 200)] and s["psi"] == 100
    s = paper.settings("double-integrator", "ralp")
    assert s["grid"] == [(-1.0, 1.0, 20)] * 2 and s["psi"] == pytest.approx(10**1.5)
    assert s["pca"] is None


def test_presets_and_overrides():
    assert paper.env_settings("bicycle")["start_spread"] == 0.002
    assert paper.env_settings("bicycle", preset="literal")["start_spread"] == 0.01
    assert paper.settings("bicycle", "h-alp", preset="literal")["nonneg"] is False
    over = {"start_spread": 0.005, "sigma": 3.0, "h-ralp.psi": 1.0}
    assert paper.env_settings("bicycle", over)["start_spread"] == 0.005
    assert paper.settings("bicycle", "h-alp", over)["sigma"] == 3.0
    assert paper.settings("bicycle", "h-ralp", over)["psi"] == 1.0
    assert paper.settings("bicycle", "ralp", over)["psi"] == 0.1  # per-method override only


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: paper.settings("moon", "h-alp"), "unknown domain"),
        (lambda: paper.settings("bicycle", "lspi"), "unknown method"),
        (lambda: paper.settings("bicycle", "h-alp", {"sgima": 1}), "unknown setting"),
        (lambda: paper.settings("bicycle", "h-alp", {"h-alp.start_spread": 1}), "domain param"),
        (lambda: paper.settings("bicycle", "h-alp", preset="exact"), "unknown preset"),
        (lambda: paper.train_policy("bicycle", episodes=0), "episodes"),
    ],
)
def test_bad_input_is_a_clear_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_data_are_method_independent_and_seeded():
    dom = paper.make_domain("pendulum")
    a, b = paper.collect(dom, 5, seed=3, run=1), paper.collect(dom, 5, seed=3, run=1)
    c = paper.collect(dom, 5, seed=3, run=2)
    assert np.array_equal(a.s, b.s) and np.array_equal(a.a, b.a)
    assert not np.array_equal(a.s[:1], c.s[:1])


def test_train_policy_balances_the_bicycle():
    pol = paper.train_policy("bicycle", "h-alp", episodes=50, seed=0)
    assert isinstance(pol, HPolicy) and pol.d == 16
    res = envs.evaluate(paper.make_domain("bicycle"), pol, 1, max_steps=3000)
    assert res.balanced.all()


def test_register_method_is_a_small_change():
    def constant(domain, samples, s, rng=None):
        fmap = paper.feature_map(s).fit(samples.s)
        return HPolicy(fmap, domain.code, np.zeros((domain.code.d, 2, fmap.k))), {}

    paper.register_method("zero-test", constant)
    try:
        assert paper.settings("pendulum", "zero-test")["sigma"] == 10.0  # H-ALP's settings
        pol = paper.train_policy("pendulum", "zero-test", episodes=3)
        assert pol.select(np.zeros(2)).sum() == 0
    finally:
        paper.METHODS.pop("zero-test")
        paper.SETTINGS_OF.pop("zero-test")


def test_lp_options_from_settings():
    """One LPOptions per method from the flat settings; the method's own choices stay out."""
    s = paper.settings("bicycle", "h-alp")
    o = paper.lp_options(s, "h-alp")
    assert isinstance(o, LPOptions)
    assert (o.nonneg, o.objective, o.orthonormal, o.svd_cutoff) == (True, "face", None, 1e-8)
    assert (o.cg_threshold, o.cg_init, o.cg_add) == (2000, 400, 200)  # cg_options, no psi
    r = paper.lp_options(paper.settings("bicycle", "h-ralp"), "h-ralp")
    assert (r.cg_threshold, r.cg_init, r.cg_add, r.objective) == (200, 100, 50, "face")
    over = {"svd_cutoff": 1e-10, "orthonormal": True, "lp_jobs": 2}
    r = paper.lp_options(paper.settings("bicycle", "h-ralp", over), "h-ralp")
    assert (r.orthonormal, r.svd_cutoff, r.jobs) == (None, 1e-8, 2)  # psi: feature basis
    v = paper.lp_options(paper.settings("bicycle", "ralp", over), "ralp")
    assert (v.objective, v.jobs, v.orthonormal) == ("all", 1, None)  # one objective, one LP
    v = paper.lp_options(paper.settings("bicycle", "ralp", dict(over, psi=None)), "ralp")
    assert (v.orthonormal, v.svd_cutoff) == (True, 1e-10)  # plain ALP: the basis settings
    assert LPOptions.from_dict(o.to_dict()) == o


def test_solver_keys_are_the_same_lp_options():
    """SOLVER_KEYS (what a resumed sweep may change) = LPOptions.SAME_LP in setting names."""
    assert paper.SOLVER_KEYS == {"constraint_generation", "cg_threshold", "cg_init", "cg_add",
                                 "lp_jobs", "presolve", "warm_start"}
    assert paper.SOLVER_KEYS <= set(paper.METHOD_KEYS)
    assert not {"backend", "nonneg", "objective", "weight_bound", "psi"} & paper.SOLVER_KEYS


@pytest.mark.parametrize("over, match", [
    ({"backend": "cplex"}, "h-alp setting backend: LPOptions backend='cplex' is invalid"),
    ({"lp_jobs": 0}, "setting lp_jobs: LPOptions jobs=0 is invalid: need an integer >= 1"),
    ({"weight_bound": -1}, "setting weight_bound: .*need a finite number > 0"),
    ({"constraint_generation": "always"}, "True, False or 'auto'"),
])
def test_bad_lp_settings_name_the_setting(over, match):
    with pytest.raises(ValueError, match=match):
        paper.lp_options(paper.settings("pendulum", "h-alp", over), "h-alp")
