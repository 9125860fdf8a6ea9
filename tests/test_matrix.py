"""Every pair of runtime features, run together for real (issue "Features that compose").

A pairwise covering array (``tests/combos.py``) over eleven factors -- replicas, ensemble,
gather, planes, security, swap, fault, clock, coordination, explore, record -- gives the cells;
each cell is one real ``hswarm run bicycle`` (3 agent processes, real Zenoh on loopback, its
own routers where the cell has them) and asserts: no traceback; the exit status says whether
the bicycle stayed up; agreement 1.0 with the centralised decision of the same policy (or
ensemble) wherever every dimension had a live copy in time and nothing explored; the summary
echoes every option and what it did (faults applied at their steps, the swap at exactly its
step, the recording, the routers, the authentication); a restarted agent's rejoin is counted
exactly when its new incarnation answered.  Combinations the runtime cannot honour are the
pairs no valid row holds: each is checked to be refused by the options, naming the options.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from combos import all_pairs, covering_array, pairs_of

from agents.options import OptionError, RunOptions

FACTORS: dict[str, list] = {
    "fault": ["none", "restart", "router-kill", "overlap"],
    "coordination": ["h", "sequential", "central"],
    "security": ["secret", "acl", "mtls"],
    "replicas": [1, 3],
    "ensemble": [None, 3],
    "gather": ["all", "first"],
    "planes": ["one", "two"],
    "swap": [None, 200],
    "clock": ["waiting", "realtime"],
    "explore": [0.0, 0.1],
    "record": [False, True],
}
SWAP_AT, FAULT_AT = 200, 150


def refusal(row: dict) -> str | None:
    """Why the runtime must refuse a combination (the specification, written apart from the
    options' own checks), or None; on a partial row, only rules whose factors are all there."""
    c = row.get("coordination")
    if c in ("sequential", "central"):
        if row.get("replicas") == 3:
            return "--replicas"
        if row.get("ensemble") == 3:
            return "--ensemble"
        if row.get("planes") == "two" or row.get("fault") == "router-kill":
            return "--routers"
        if row.get("security") in ("acl", "mtls"):
            return "--security"
    if c == "sequential" and row.get("swap") is not None:
        return "--swap-policy"
    if c == "sequential" and row.get("explore"):
        return "--explore"
    if (row.get("fault") == "router-kill" and row.get("planes") == "one"
            and row.get("security") == "secret"):
        return "router0"  # no router to kill: the plant listens itself
    return None


def allowed(row: dict) -> bool:
    return refusal(row) is None


ROWS, IMPOSSIBLE = covering_array(FACTORS, allowed, seed=1)


def faults_of(row: dict) -> list[str]:
    who = "central" if row["coordination"] == "central" else "agent_0"  # holds bit 0 (moves)
    other = "central" if row["coordination"] == "central" else "agent_1"
    return {
        "none": [],
        "restart": [f"kill:{who}@{FAULT_AT}", f"restart:{who}@{FAULT_AT + 20}"],
        "router-kill": [f"kill:router0@{FAULT_AT}"],
        "overlap": [f"freeze:{other}@{FAULT_AT}+300", f"kill:{who}@{FAULT_AT + 10}",
                    f"restart:{who}@{FAULT_AT + 30}"],
    }[row["fault"]]


def argv_of(row: dict, pols: dict[str, Path], work: Path, k: int) -> list[str]:
    """The ``hswarm run`` options of one cell."""
    kind = "tree" if row["coordination"] == "sequential" else \
        "ens" if row["ensemble"] else "h"
    slow = row["fault"] in ("restart", "overlap") and row["clock"] == "waiting"
    out = ["bicycle", "--policy", str(pols[kind]), "--agents", "3", "--swarm", f"cell{k}",
           "--steps", "1500" if slow else "450", "--deadline-ms", "300", "--quiet",
           "--json", str(work / "summary.json"), "--coordination", row["coordination"],
           "--gather", row["gather"], "--security", row["security"], "--seed", "3",
           "--workdir", str(work / "work")]
    if row["replicas"] != 1 and not row["ensemble"]:
        out += ["--replicas", str(row["replicas"])]
    if row["planes"] == "two":
        out += ["--routers", "2"]
    if row["swap"] is not None:
        out += ["--swap-policy", str(pols[kind + "2"]), "--swap-at", str(row["swap"])]
    if row["clock"] == "realtime":
        out += ["--realtime"]
    if row["explore"]:
        out += ["--explore", str(row["explore"])]
    if row["record"]:
        out += ["--record", str(work / "rec.npz")]
    for f in faults_of(row):
        out += ["--fault", f]
    return out


@pytest.fixture(scope="module")
def pols(tmp_path_factory) -> dict[str, Path]:
    from hswarm.lab.paper import train_policy

    d = tmp_path_factory.mktemp("matrix-policies")
    out = {}
    for name, method, seed in (("h", "h-alp", 0), ("h2", "h-alp", 1),
                               ("ens", "h-alp-ens3", 0), ("ens2", "h-alp-ens3", 1),
                               ("tree", "pl-2011", 0)):
        out[name] = Path(train_policy("bicycle", method, episodes=50, seed=seed).save(
            d / f"{name}.npz"))
    return out


def test_the_cells_cover_every_pair_of_every_two_factors() -> None:
    names = list(FACTORS)
    covered = set().union(*(pairs_of(r, names) for r in ROWS))
    assert covered | IMPOSSIBLE == all_pairs(FACTORS)
    assert all(allowed(r) for r in ROWS)
    assert len(ROWS) <= 24, len(ROWS)  # a covering array, not the 13 824 full products


@pytest.mark.parametrize("pair", sorted(IMPOSSIBLE, key=repr), ids=repr)
def test_combinations_no_run_can_honour_are_refused_before_starting(pair) -> None:
    f, a, g, b = pair
    base = {"fault": "none", "coordination": "h", "security": "secret", "replicas": 1,
            "ensemble": None, "gather": "all", "planes": "one", "swap": None,
            "clock": "waiting", "explore": 0.0, "record": False}
    row = {**base, f: a, g: b}
    why = refusal(row)
    assert why is not None
    pols = {k: Path(f"{k}.npz") for k in ("h", "h2", "ens", "ens2", "tree", "tree2")}
    argv = argv_of(row, pols, Path("/tmp"), 0)
    if row["ensemble"]:  # the options say how the ensemble arrives: trained with --ensemble 3
        i = argv.index("--policy")
        argv[i:i + 2] = ["--ensemble", "3"]
    with pytest.raises(OptionError) as exc:
        RunOptions.parse(argv)
    assert why in str(exc.value), str(exc.value)


@pytest.mark.timeout(150)
@pytest.mark.parametrize("k", range(len(ROWS)), ids=lambda k: "-".join(
    f"{v}" for v in ROWS[k].values()))
def test_every_pair_of_features_runs_together(k: int, pols, tmp_path) -> None:
    row = ROWS[k]
    argv = argv_of(row, pols, tmp_path, k)
    (tmp_path / "work").mkdir()  # the children's logs, kept for a failure's message
    try:
        r = subprocess.run([sys.executable, "-m", "hswarm.cli", "run", *argv], cwd=tmp_path,
                           capture_output=True, text=True, timeout=140)
    except subprocess.TimeoutExpired as exc:  # a hung run is a failure: show where it was
        logs = "".join(f"\n--- {p.name}\n" + p.read_text(errors="replace")[-1500:]
                       for p in sorted(tmp_path.glob("**/*.log")))
        pytest.fail(f"the run hung: {exc}\n{exc.stdout}\n{exc.stderr}{logs}")
    out = r.stdout + r.stderr
    assert "Traceback" not in out, out
    assert r.returncode in (0, 3), out
    s = json.loads((tmp_path / "summary.json").read_text())
    steps = int(argv[argv.index("--steps") + 1])
    # the exit status says whether it stayed up
    assert (r.returncode == 3) == bool(s["terminated"]), out
    assert s["terminated"] or s["steps"] == steps
    # the summary echoes every option (an ensemble implies one copy per member)
    want = RunOptions.parse(argv).as_dict()
    got = dict(s["options"])
    assert got.pop("replicas") == (3 if row["ensemble"] else row["replicas"])
    want.pop("replicas")
    assert got == want
    # ... and what each did
    assert s["coordination"] == row["coordination"] and s["gather"] == row["gather"]
    assert s["replicas"] == (3 if row["ensemble"] else row["replicas"])
    assert s["authentication"].startswith({"secret": "per-run secret", "acl": "per-process",
                                           "mtls": "mutual TLS"}[row["security"]])
    routers = 2 if row["planes"] == "two" else 1 if row["security"] != "secret" else 0
    assert (s["routers"] or {"started": 0})["started"] == routers
    given = faults_of(row)
    applied = [f["fault"] for f in s["faults"]]
    reached = [f for f in given if int(f.split("@")[1].split("+")[0]) < s["steps"]]
    assert applied == reached, (applied, given)
    assert all(f["step"] == int(f["fault"].split("@")[1].split("+")[0]) for f in s["faults"])
    if row["swap"] is not None and s["steps"] > row["swap"]:
        (sw,) = s["policy_switches"]
        assert sw["step"] == row["swap"] and s["mixed_steps"] == 0
    if row["record"]:
        with np.load(tmp_path / "rec.npz") as rec:
            assert len(rec["r"]) == s["steps"]
    if row["explore"]:
        assert sum(rep.get("explored", 0) for rep in s["agent_reports"].values()) > 0
    # a restarted agent's rejoin is counted exactly when its new incarnation answered
    for f in given:
        if f.startswith("restart:"):
            who = f.split(":")[1].split("@")[0]
            answered = sum(n for key, n in s["agent_reports"].get(who, {}).get(
                "published", {}).items() if "/bits/" in key)
            assert bool((s["rejoins"] or {}).get(who)) == (answered > 0), (s["rejoins"], who)
    # agreement with the centralised decision wherever every dimension had a live copy in time
    covered = row["fault"] == "none" or (row["fault"] == "router-kill" and row["planes"] == "two"
                                         ) or (row["fault"] in ("restart", "overlap")
                                               and (row["replicas"] == 3 or row["ensemble"]))
    if row["clock"] == "waiting" and row["fault"] == "none":
        assert s["held_bits"] == 0, out  # 300 ms is ample: no dimension waited in vain
    if not row["explore"] and covered and s["held_bits"] == 0:
        assert s["agreement"] == 1.0, out
