"""hswarm tune: folds, seeds disjoint from the sweep's, the choice is the recorded argmin, the
``tuned`` preset equals the committed record, per-run CV."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hswarm.lab import paper, tune

ROOT = Path(__file__).resolve().parents[1]


def _samples(episodes=12, dataset=0):
    dom = paper.make_domain("pendulum")
    return dom, tune.tuning_samples(dom, episodes, 0, dataset)


def test_episode_ids_follow_the_episodes():
    dom, smp = _samples(12)
    ep = tune.episode_ids(smp)
    assert ep[0] == 0 and ep[-1] == 11  # 12 episodes
    assert np.all(np.diff(ep) >= 0) and np.all(np.diff(ep) <= 1)
    # within an episode every next state is the following state
    same = ep[1:] == ep[:-1]
    assert np.array_equal(smp.s[1:][same], smp.s2[:-1][same])
    assert not smp.done[:-1][same].any()


@pytest.mark.parametrize("k", [2, 3, 5])
def test_folds_are_disjoint_cover_everything_and_keep_episodes_whole(k):
    _, smp = _samples(12)
    fl = tune.folds(smp, k, np.random.default_rng(1))
    assert len(fl) == k
    allidx = np.concatenate(fl)
    assert np.array_equal(np.sort(allidx), np.arange(len(smp)))  # disjoint and covering
    ep = tune.episode_ids(smp)
    for a in range(k):
        assert fl[a].size > 0
        for b in range(a + 1, k):
            assert not set(ep[fl[a]]) & set(ep[fl[b]])  # no episode split across folds


def test_folds_refuse_too_few_episodes():
    _, smp = _samples(3)
    with pytest.raises(ValueError, match="cannot fill"):
        tune.folds(smp, 5, np.random.default_rng(0))


def _state(ss: np.random.SeedSequence) -> tuple:
    return tuple(ss.generate_state(4).tolist())


def test_tuning_seeds_never_overlap_sweep_seeds():
    sweep, tuning = set(), set()
    for seed in (0, 1, 2, tune.TUNE_KEY):
        for e in (*paper.EPISODES, 12):
            for r in range(30):
                d = paper.data_seed(seed, e, r)
                sweep.add(_state(d))
                sweep.add(_state(d.spawn(1)[0]))  # train_rng's sequence
                t = tune.tuning_seed(seed, e, r)
                tuning.add(_state(t))
                tuning.add(_state(t.spawn(1)[0]))  # the folds' order
                tuning.add(_state(tune.validation_seed(seed, e, r)))
    assert len(sweep) == 4 * 8 * 30 * 2 and len(tuning) == 4 * 8 * 30 * 3
    assert not sweep & tuning
    # and the data differ: the same (seed, e, r) gives other episodes
    dom = paper.make_domain("pendulum")
    a = paper.collect(dom, 12, 0, 0)
    b = tune.tuning_samples(dom, 12, 0, 0)
    assert len(a) != len(b) or not np.array_equal(a.s, b.s)


def test_chosen_psi_is_the_argmin_of_the_recorded_scores():
    rec = tune.tune("pendulum", "h-ralp", episodes=12, datasets=1, k=2,
                    psi_grid=[10.0, 100.0], psi_faces_grid=[1000.0], quiet=True)
    assert rec["grid"]["psi_faces"] == [10.0, 100.0, 1000.0]  # the ψ grid is added
    for stage in ("psi", "psi_faces"):
        table = rec["scores"][stage]
        points = rec["points"][stage]
        for row in table:  # each table score is the mean of its recorded points
            sc = [p["score"] for p in points if p[stage] == row[stage]]
            assert row["n"] == len(sc) == 2
            assert row["score"] == pytest.approx(np.mean(sc))
        finite = [r for r in table if math.isfinite(r["score"])]
        best = min(finite, key=lambda r: r["score"])
        assert rec["chosen"][stage] == best[stage]
    assert rec["criterion"] == "heldout" and rec["uses_simulator"] is False
    json.dumps(rec, default=float)  # recordable


def test_argmin_skips_failures_and_refuses_all_failed():
    t = [{"psi": 1.0, "score": math.inf}, {"psi": 2.0, "score": 3.0}, {"psi": 3.0, "score": 1.0}]
    assert tune.argmin(t, "psi") == 3.0
    with pytest.raises(ValueError, match="every grid value failed"):
        tune.argmin([{"psi": 1.0, "score": math.inf}], "psi")


def test_rollout_criterion_scores_minus_the_test_reward():
    ov = {"test_max_steps": 300}  # a 300-step test episode: the V+model rollout is the cost
    rec = tune.tune("pendulum", "ralp", criterion="rollout", episodes=12, datasets=1,
                    psi_grid=[100.0], overrides=ov, quiet=True)
    assert rec["uses_simulator"] is True and rec["folds"] is None
    (pt,) = rec["points"]["psi"]
    dom = paper.make_domain("pendulum", ov)
    assert dom.test_max_steps == 300
    smp = tune.tuning_samples(dom, 12, 0, 0)
    pol, _ = paper.train(dom, "ralp", smp, paper.settings("pendulum", "ralp", ov))
    assert pt["score"] == pytest.approx(-tune.rollouts(dom, [pol])[0])


def test_tuned_preset_is_the_committed_record():
    for domain, entry in paper.TUNED.items():
        path = ROOT / entry["record"]
        rec = json.loads(path.read_text())
        assert rec["domain"] == domain and rec["method"] == "h-ralp"
        assert rec["chosen"] == entry["chosen"]
        s = paper.settings(domain, "h-ralp", preset="tuned")
        assert s["psi"] == rec["chosen"]["psi"]
        faces = entry.get("faces", [])
        if not faces:
            assert s["psi_faces"] == rec["chosen"]["psi_faces"]
        before = {}  # what each later stage ran with: the settings chosen before it
        for stage in faces:
            if stage["record"].endswith(".jsonl"):
                _check_width_stage(domain, stage, rec, before)
            else:
                _check_psi_faces_stage(domain, stage, rec, before)
            before.update(stage["chosen"])
        for k, v in before.items():  # the preset is the last choice of every setting
            assert s[k] == v, k
        r = paper.settings(domain, "ralp", preset="tuned")
        assert r["psi"] == rec["chosen"]["psi"]
        # RALP differs from the paper preset in ψ only; H-RALP in the tuned settings only --
        # besides the solver settings every tuned method has (same LPs: SOLVER_KEYS)
        solver = set(paper.TUNED_SOLVER)
        assert solver <= paper.SOLVER_KEYS
        rp = paper.settings(domain, "ralp", preset="paper")
        assert {k for k in r if r[k] != rp[k]} <= {"psi"} | solver
        p = paper.settings(domain, "h-ralp", preset="paper")
        allowed = {"psi", "psi_faces"}.union(*(st["chosen"] for st in faces)) | solver
        assert {k for k in s if s[k] != p[k]} <= allowed
    for domain in paper.PAPER:
        # the methods without ψ: the paper's settings and the tuned solver settings
        assert paper.settings(domain, "h-alp", preset="tuned") == dict(
            paper.settings(domain, "h-alp"), **paper.TUNED_SOLVER)


def _check_width_stage(domain, stage, rec, before):
    """A width stage (results/tuning/sigma_rollout.py's JSON lines): its last line's choice is
    the argmax of its own per-data-set rewards, it ran under the preset (the first record's ψ)
    with the stages before it, and the stage's ``chosen`` is that choice plus its fixed
    settings."""
    lines = [json.loads(x) for x in (ROOT / stage["record"]).read_text().splitlines() if x]
    head, summary = lines[:-1], lines[-1]
    assert summary["domain"] == domain and summary["preset"] == "tuned"
    rewards = {}
    for row in head:
        rewards.setdefault(float(row["sigma"]), []).append(row["total_reward"])
    assert {len(v) for v in rewards.values()} == {summary["datasets"]}
    for sg, vals in rewards.items():
        assert summary["mean_total_reward"][repr(sg)] == pytest.approx(np.mean(vals))
    assert summary["chosen_sigma"] == max(rewards, key=lambda k: np.mean(rewards[k]))
    fixed = {k.split(".", 1)[1]: float(v) for k, v in summary["set"].items()}
    assert stage["chosen"] == {"sigma": summary["chosen_sigma"], **fixed}
    assert all(fixed.get(k, v) == v for k, v in before.items())


def _check_psi_faces_stage(domain, stage, rec, before):
    """A ψ_faces stage (an ``hswarm tune`` record): ran on the first record's ψ alone, with the
    stages before it as overrides; its choice is the argmin of its recorded scores."""
    r = json.loads((ROOT / stage["record"]).read_text())
    assert r["domain"] == domain and r["method"] == "h-ralp"
    assert r["grid"]["psi"] == [rec["chosen"]["psi"]] == [r["chosen"]["psi"]]
    over = {k.split(".", 1)[1]: float(v) for k, v in r["overrides"].items()}
    assert over == {k: v for k, v in before.items() if k != "psi_faces"}
    table = r["scores"]["psi_faces"]
    for row in table:
        sc = [p["score"] for p in r["points"]["psi_faces"] if p["psi_faces"] == row["psi_faces"]]
        assert row["n"] == len(sc) == r["datasets"] and row["score"] == pytest.approx(np.mean(sc))
    assert r["chosen"]["psi_faces"] == tune.argmin(table, "psi_faces")
    assert stage["chosen"] == {"psi_faces": r["chosen"]["psi_faces"]}


def test_tuned_preset_applies_the_face_stages_to_h_ralp_only():
    s = paper.settings("pendulum", "h-ralp", preset="tuned")
    assert (s["sigma"], s["sigma_v"], s["psi"]) == (0.2, 1.0, 1000.0)
    assert s["psi_faces"] == pytest.approx(10 ** 3.5)
    r = paper.settings("pendulum", "ralp", preset="tuned")
    assert (r["sigma"], r["psi"]) == (1.0, 1000.0) and r.get("sigma_v") is None
    # an override still wins over the preset
    o = paper.settings("pendulum", "h-ralp", {"h-ralp.sigma": 1}, preset="tuned")
    assert o["sigma"] == 1


def test_per_run_cv_method_trains_and_records_its_choice():
    dom, smp = _samples(12)
    s = paper.settings("pendulum", "h-ralp-cv")
    pol, info = paper.train(dom, "h-ralp-cv", smp, s, np.random.default_rng(0))
    chosen = pol.summary["cv_psi_faces"]
    table = pol.summary["cv_scores"]
    assert chosen == tune.argmin(table, "psi_faces")
    assert info["n_lps"] == 1 + 2 * dom.code.d


def test_cli_rejects_a_method_without_psi(capsys):
    p = argparse.ArgumentParser()
    tune.configure(p)
    rc = tune.main(p.parse_args(["pendulum", "h-alp", "--quiet"]))
    assert rc == 2 and "has no ψ" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        p.parse_args(["pendulum", "h-ralp", "--psi", "0,-1"])
