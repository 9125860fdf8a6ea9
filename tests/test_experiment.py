"""`hswarm experiment`: --quick end to end, resume after a real interruption, the bicycle claim."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hswarm import cli
from hswarm.lab import experiment, paper
from hswarm.lp import LPOptions

ROOT = Path(__file__).resolve().parents[1]


def _rows(path: Path, drop=experiment.TIMING_COLUMNS) -> list[tuple]:
    with open(path) as fh:
        return [tuple(v for k, v in r.items() if k not in drop) for r in csv.DictReader(fh)]


def test_quick_end_to_end(tmp_path, capsys):
    out = tmp_path / "di"
    assert cli.main(["experiment", "double_integrator", "--quick", "--quiet", "--jobs", "2",
                     "--out", str(out)]) == 0
    runs = list(csv.DictReader(open(out / "runs.csv")))
    q = experiment.QUICK
    methods = experiment.DEFAULT_METHODS  # the paper's three, P&L-2011 and the two floors
    assert len(methods) == 6 and len(runs) == 6 * q["runs"] * len(q["episodes"])
    assert tuple(runs[0]) == experiment.COLUMNS
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert {(s["method"], int(s["episodes"])) for s in summary} == {
        (m, e) for m in methods for e in q["episodes"]}
    for s in summary:
        assert float(s["ci_low"]) <= float(s["mean"]) <= float(s["ci_high"])
        assert 0.0 <= float(s["frac_limit"]) <= 1.0
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta = json.loads((out / "meta.json").read_text())
    assert meta["complete"] and meta["runs"] == q["runs"] and meta["seed"] == 0
    assert meta["versions"]["numpy"] and meta["wall_seconds_total"] > 0
    assert meta["lqr"]["K"] == pytest.approx([0.811109, 1.185162], abs=1e-5)
    assert meta["lqr"]["total_reward"] == pytest.approx(-14.729, abs=1e-3)
    # the V+model baseline should be at least sane: never worse than leaving the box at once
    assert all(float(r["total_reward"]) > -50 for r in runs if r["method"] == "ralp")
    assert "LQR optimum" in capsys.readouterr().out


def test_resume_after_kill_gives_the_same_runs(tmp_path):
    args = ["experiment", "double_integrator", "--methods", "h-alp", "--episodes", "10,20",
            "--runs", "5", "--seed", "7", "--quiet", "--no-figure"]
    ref = tmp_path / "ref"
    assert cli.main(args + ["--out", str(ref), "--chunk", "3"]) == 0

    out = tmp_path / "cut"
    cmd = [sys.executable, "-m", "hswarm.cli"] + args + ["--out", str(out), "--chunk", "1",
                                                        "--jobs", "2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    runs = out / "runs.csv"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if runs.exists() and len(runs.read_text().splitlines()) >= 3:  # header + 2 rows
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = len(experiment.read_runs(runs))  # drops a line cut short by the kill
    assert 2 <= partial < 10, f"{partial} rows when killed"
    assert not (out / "summary.csv").exists()  # it really stopped mid-sweep

    assert cli.main(args + ["--out", str(out), "--chunk", "4"]) == 0  # resume, other chunking
    assert _rows(runs) == _rows(ref / "runs.csv")
    assert not list((out / "cache").glob("*.pkl"))
    meta = json.loads((out / "meta.json").read_text())
    killed, resumed = meta["sessions"]  # the killed session kept its wall time
    assert "end" not in killed and killed["wall_seconds"] > 0
    assert resumed["runs_before"] == partial and resumed["end"]


def test_resume_refuses_a_different_sweep(tmp_path, capsys):
    args = ["experiment", "pendulum", "--methods", "h-alp", "--episodes", "3", "--runs", "1",
            "--quiet", "--no-figure", "--out", str(tmp_path)]
    assert cli.main(args) == 0
    assert cli.main(args + ["--set", "sigma=3"]) == 2
    assert "different sweep" in capsys.readouterr().err


def test_resume_allows_solver_changes_and_refuses_lp_changes(tmp_path, capsys):
    """A resumed sweep whose code defaults changed: how the LP is solved may differ (recorded
    in the session), which LP is solved may not."""
    args = ["experiment", "pendulum", "--methods", "h-alp", "--episodes", "3", "--runs", "1",
            "--quiet", "--no-figure", "--out", str(tmp_path)]
    assert cli.main(args) == 0
    meta_path = tmp_path / "meta.json"
    meta = json.loads(meta_path.read_text())
    want = paper.lp_options(paper.settings("pendulum", "h-alp"), "h-alp")
    assert LPOptions.from_dict(meta.pop("lp_options")["h-alp"]) == want  # recorded, readable
    # (popped: a meta.json written before LPOptions existed resumes too)
    meta["settings"]["h-alp"]["cg_threshold"] = 12345  # as if made by an older default
    meta_path.write_text(json.dumps(meta))
    assert cli.main([a if a != "1" else "2" for a in args]) == 0  # --runs 2
    sessions = json.loads(meta_path.read_text())["sessions"]
    assert sessions[-1]["solver_settings_changed"]["h-alp"]["cg_threshold"][0] == 12345
    assert len(experiment.read_runs(tmp_path / "runs.csv")) == 2
    meta = json.loads(meta_path.read_text())
    meta["settings"]["h-alp"]["sigma"] = 3.0  # a different LP: refused
    meta_path.write_text(json.dumps(meta))
    assert cli.main(args) == 2
    assert "h-alp: sigma" in capsys.readouterr().err


@pytest.mark.parametrize("bad, msg", [
    (["--episodes", "10,x"], "--episodes"),
    (["--episodes", "0"], "--episodes"),
    (["--methods", "h-alp,lspi"], "unknown method"),
])
def test_bad_arguments_are_rejected(bad, msg, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["experiment", "bicycle"] + bad)
    assert exc.value.code == 2 and msg in capsys.readouterr().err


def test_bad_settings_and_domain_are_clear_errors(tmp_path, capsys):
    assert cli.main(["experiment", "moon", "--out", str(tmp_path)]) == 2
    assert "unknown domain" in capsys.readouterr().err
    # a bad LP option value stops the sweep before any run (it would fail every run)
    assert cli.main(["experiment", "bicycle", "--set", "backend=cplex", "--out",
                     str(tmp_path)]) == 2
    assert "setting backend: LPOptions backend='cplex' is invalid" in capsys.readouterr().err
    assert not (tmp_path / "runs.csv").exists()
    assert cli.main(["experiment", "bicycle", "--set", "sgima=3", "--out", str(tmp_path)]) == 2
    assert "unknown setting" in capsys.readouterr().err


def test_ci_sized_bicycle_h_alp_balances_in_most_runs(tmp_path):
    """§6.3: H-ALP 'almost always' balances for 30 000 steps with 50 training episodes."""
    out = tmp_path / "bicycle"
    assert cli.main(["experiment", "bicycle", "--methods", "h-alp,ralp", "--episodes", "50",
                     "--runs", "16", "--jobs", "2", "--quiet", "--out", str(out)]) == 0
    runs = list(csv.DictReader(open(out / "runs.csv")))
    balanced = np.array([int(r["balanced"]) for r in runs])
    assert len(runs) == 16 and {r["method"] for r in runs} == {"h-alp"}
    # 0.92 over 100 runs; the random-weights floor is 0.50 and the literal reading 0.60
    assert balanced.mean() >= 0.8, f"only {balanced.sum()} of 16 runs balanced"
    meta = json.loads((out / "meta.json").read_text())
    ralp = meta["infeasible"]["ralp"]  # reported with its measured cost, not run
    assert ralp["n_actions"] == 65536 and ralp["seconds_per_decision"] > 0


@pytest.mark.parametrize("domain, method", [("pendulum", "h-alp"),
                                            ("double_integrator", "ralp")])
def test_lockstep_rows_do_not_depend_on_the_batch(domain, method):
    from hswarm.lab.lockstep import evaluate_many

    dom = paper.make_domain(domain)
    pols = [paper.train_policy(domain, method, episodes=10, run=r) for r in range(3)]
    together = evaluate_many(dom, pols, max_steps=100)
    alone = [evaluate_many(dom, [p], max_steps=100) for p in pols]
    assert np.array_equal(together["total_reward"],
                          np.concatenate([a["total_reward"] for a in alone]))
    if method == "ralp":  # the batched V+model argmax is VModelPolicy's
        S = np.array([[0.5, -0.2], [-0.3, 0.1]])
        from hswarm.lab.lockstep import stacked

        acts = stacked(pols[:1] * 2, dom).actions(S, np.arange(2))
        assert np.allclose(acts, dom.code.values_of(pols[0].select_batch(S)))


@pytest.mark.parametrize("domain", ["bicycle", "double_integrator"])
def test_lockstep_trees_decide_as_each_tree_policy(domain):
    """The batched P&L-2011 controller takes every run's own TreePolicy decisions."""
    from hswarm.lab.lockstep import StackedTree, evaluate_many, stacked

    dom = paper.make_domain(domain)
    pols = [paper.train_policy(domain, "pl-2011", episodes=20, run=r) for r in range(4)]
    ctrl = stacked(pols, dom)
    assert isinstance(ctrl, StackedTree)
    rng = np.random.default_rng(3)
    S = paper.collect(dom, 30, 0, 7).s[rng.integers(0, 200, 300)]
    rows = rng.integers(0, len(pols), S.shape[0])
    want = np.concatenate([pols[i].act_batch(S[j : j + 1]) for j, i in enumerate(rows)])
    assert np.array_equal(ctrl.actions(S, rows), want)
    together = evaluate_many(dom, pols, max_steps=300)
    alone = [evaluate_many(dom, [p], max_steps=300) for p in pols]
    assert np.array_equal(together["steps"], np.concatenate([a["steps"] for a in alone]))


def test_lp_options_compares_solver_paths_on_one_run():
    from hswarm.lab import lp_options

    rows = lp_options.compare("pendulum", "h-alp", 10, configs=("default", "presolve"))
    assert [r["config"] for r in rows] == ["default", "presolve"]
    assert rows[0]["max_abs_diff"] == 0.0 and rows[1]["same_weights"]  # presolve: same optimum
    opts = [LPOptions.from_dict(r["options"]) for r in rows]  # each row records its LPOptions
    assert opts[1] == opts[0].replace(presolve=True)
    assert all(r["lp_seconds"] > 0 for r in rows)
    with pytest.raises(ValueError, match="unknown configuration"):
        lp_options.compare("pendulum", "h-alp", 10, configs=("fast",))


def test_bench_lp_warm_and_cold_side_by_side(capsys, tmp_path):
    """``hswarm bench lp``: the tuned preset's H-RALP with cold and warm constraint generation on
    one run's LPs: the same LPs (the options differ only in warm_start), a ratio printed."""
    from hswarm import cli

    out = tmp_path / "lp.json"
    rc = cli.main(["bench", "lp", "--domain", "pendulum", "--method", "h-ralp", "--episodes",
                   "20", "--preset", "tuned", "--configs", "cold,warm", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "preset tuned" in text and "LP seconds cold / warm" in text
    rows = json.loads(out.read_text())["rows"]
    cold, warm = (LPOptions.from_dict(r["options"]) for r in rows)
    assert (cold.warm_start, warm.warm_start) == (False, True)
    assert warm == cold.replace(warm_start=True)
    assert cli.main(["bench", "lp", "--configs", "cold,lukewarm"]) == 2
    assert "unknown configuration 'lukewarm'" in capsys.readouterr().err


def test_noisy_bicycle_test_is_deterministic_per_run_whatever_the_batch():
    """--set noise=0.02 (and test_spread) runs: each run's starts and noise come from its own
    generator (experiment.test_seed), so a run's row does not depend on its batch."""
    import numpy as np

    from hswarm.lab import experiment, paper

    ov = {"noise": 0.02, "test_spread": 0.01, "test_max_steps": 300}
    dom = paper.make_domain("bicycle", ov)
    assert experiment.needs_test_rng(dom)
    s = paper.settings("bicycle", "h-alp", ov)
    pols = [paper.train(dom, "h-alp", paper.collect(dom, 10, 0, r), s)[0] for r in range(3)]
    gens = lambda runs: [np.random.default_rng(experiment.test_seed(0, 10, r)) for r in runs]  # noqa: E731
    both = experiment.evaluate_random(dom, pols, gens(range(3)))
    for r in range(3):
        one = experiment.evaluate_random(dom, [pols[r]], gens([r]))
        assert one["total_reward"][0] == both["total_reward"][r]
        assert one["steps"][0] == both["steps"][r]
    # the noise is real: without it the same policies score otherwise
    quiet = paper.make_domain("bicycle", dict(ov, noise=0.0))
    res0 = experiment.evaluate_random(quiet, pols, gens(range(3)))
    assert not np.array_equal(res0["total_reward"], both["total_reward"])
    assert experiment.test_seed(0, 10, 0).generate_state(4).tolist() != \
        paper.data_seed(0, 10, 0).generate_state(4).tolist()


def test_an_lp_failure_is_retried_with_the_other_backend_and_counted(monkeypatch):
    from hswarm import lp

    real = paper.train
    calls = []

    def flaky(dom, method, samples, s, rng=None):
        calls.append(s["backend"])
        if s["backend"] == "highs":
            raise lp.LPInaccurate("HiGHS status 15 (simulated)", None)
        return real(dom, method, samples, s, rng)

    monkeypatch.setattr(paper, "train", flaky)
    cfg = experiment.Config("pendulum", ("h-ralp",), (10,), 1, 0, "paper", {})
    _, info = experiment.train_one(cfg, "h-ralp", 10, 0)
    assert calls == ["highs", "clarabel"]
    assert info["status"] == "ok-clarabel" and "simulated" in info["first_error"]
    rows = [{"method": "h-ralp", "episodes": 10, "run": r, "total_reward": 1.0, "steps": 1,
             "balanced": 0, "train_seconds": 0.0, "lp_seconds": 0.0, "status": st}
            for r, st in enumerate(["ok", "ok-clarabel", "LPInaccurate"])]
    (s,) = experiment.summarise(rows, ("h-ralp",), 3000)
    assert s["lp_failures"] == 1 and s["lp_retried"] == 1
