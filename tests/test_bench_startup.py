"""``hswarm bench startup``: real swarm start-ups per variant, counted and timed."""

from __future__ import annotations

import json

from swarm_helpers import bicycle_policy_file, hswarm


def test_startup_bench_counts_trials_per_variant(tmp_path_factory, tmp_path) -> None:
    pol = bicycle_policy_file(tmp_path_factory)
    out = tmp_path / "s.json"
    r = hswarm("bench", "startup", "--policy", str(pol), "--agents", "2", "--trials", "2",
               "--steps", "5", "--variant", "plain=", "--variant",
               "lease=transport/link/tx/lease:2000", "--json", str(out), timeout=170)
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads(out.read_text())
    assert list(d["summary"]) == ["plain", "lease"]
    assert d["summary"]["lease"]["cfg"] == ["transport/link/tx/lease:2000"]
    for name, s in d["summary"].items():
        assert s["trials"] == 2 and s["failed"] == 0, (name, d["trials"][name])
        assert 0 < s["join_s"]["p50"] <= s["join_s"]["max"] < 60
        assert all(t["rc"] == 0 and t["startup_s"] > 0 for t in d["trials"][name])


def test_startup_bench_refuses_a_malformed_variant() -> None:
    r = hswarm("bench", "startup", "--variant", "no-equals-sign", timeout=60)
    assert r.returncode == 2 and "NAME=KEY:VALUE" in r.stderr
