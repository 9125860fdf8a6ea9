"""The chain's table and figure across N from the per-N sweeps (issue 15).

Each N is one ``hswarm experiment chain --set n=N`` sweep in ``results/chain/n<N>/`` (and
``n<N>-<label>/`` for methods swept apart, e.g. ``n8-refine``; a method found in several is
read from the last in name order); this script reads their ``summary.csv``/``runs.csv`` (k from
each sweep's recorded settings) and adds, per N, the references computed here:
the discounted LQR's and the quantised LQR's 200-step total reward from the test start
(``envs.domain("chain", n=N).lqr()``), the open loop (u = 0), the LP sizes (from the runs' sample
counts and k, the sizes :mod:`hswarm.alp` builds), and the action-selection cost: one H
decision (d comparisons, measured) against enumerating the 2^d actions through the model
(measured per action on a block of 4096, times 2^d).

    .venv/bin/python results/chain/table.py     # writes table.md, table.json, figure.png
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

import numpy as np

import envs
from hswarm.features import QuadraticFeatures
from hswarm.policy import HPolicy

HERE = Path(__file__).resolve().parent
NS = (2, 4, 8, 16)
METHODS = ("h-alp", "h-ralp", "h-alp-refine", "random-weights", "uniform")


def open_loop(dom) -> float:
    """Total reward of u = 0 from the test start."""
    s, total = dom.test_start(None, 1), 0.0
    for _ in range(dom.test_max_steps):
        s, r, term = dom.step(s, np.zeros((1, dom.n)))
        total += float(r[0])
        if term[0]:
            break
    return total


def selection_cost(dom, reps: int = 2000) -> dict:
    """Seconds of one H decision (d comparisons over the quadratic features) and of one
    action's evaluation in an enumeration (model step + V, blocks of 4096 actions)."""
    rng = np.random.default_rng(0)
    S = dom.training_starts(rng, 500)
    fm = QuadraticFeatures().fit(S)
    pol = HPolicy(fm, dom.code, rng.normal(size=(dom.code.d, 2, fm.k)))
    s = dom.test_start(None, 1)[0]
    pol.decide(s)
    t0 = time.perf_counter()
    for _ in range(reps):
        pol.decide(s)
    h = (time.perf_counter() - t0) / reps
    w = rng.normal(size=fm.k)
    U = dom.code.values_of(dom.code.random_bits(rng, 4096))
    Sb = np.repeat(s[None], 4096, axis=0)
    t0 = time.perf_counter()
    for _ in range(5):
        S2, r, _ = dom.step(Sb, U)
        q = r + dom.gamma * fm.transform(S2) @ w
        int(np.argmax(q))
    per_action = (time.perf_counter() - t0) / 5 / 4096
    return {"h_decision_seconds": h, "enum_seconds_per_action": per_action,
            "enum_seconds_per_decision": per_action * float(2**dom.code.d)}


def sweep_dirs(n: int) -> list[Path]:
    """``n<N>/`` and ``n<N>-<label>/`` sweeps of one N, in name order."""
    return sorted(p for p in HERE.glob(f"n{n}*") if p.is_dir() and (p / "summary.csv").exists()
                  and p.name.split("-")[0] == f"n{n}")


def sweep_k(path: Path, n: int) -> dict[str, int]:
    """Features per method of one sweep (its meta.json's settings: full or banded quadratic)."""
    meta = json.loads((path / "meta.json").read_text()) if (path / "meta.json").exists() else {}
    out = {}
    for meth, s in (meta.get("settings") or {}).items():
        band = s.get("quad_band") if isinstance(s, dict) else None
        fm = QuadraticFeatures(band=band, blocks=2).fit(np.random.default_rng(0).normal(
            size=(4, 2 * n)))
        out[meth] = fm.k
    return out


def read_summary(n: int) -> dict:
    out = {}
    for path in sweep_dirs(n):
        rows = list(csv.DictReader(open(path / "summary.csv")))
        runs = list(csv.DictReader(open(path / "runs.csv")))
        ks = sweep_k(path, n)
        for r in rows:
            if not r["episodes"]:
                continue
            samples = [int(x["n_samples"]) for x in runs if x["method"] == r["method"]]
            out[r["method"]] = {
                "sweep": path.name,
                "episodes": int(r["episodes"]), "n": int(r["n"]), "mean": float(r["mean"]),
                "ci95": float(r["ci95"]) if r["ci95"] not in ("", "nan") else math.nan,
                "frac_limit": float(r["frac_limit"]), "lp_failures": int(r["lp_failures"]),
                "train_seconds": float(r["mean_train_seconds"]),
                "lp_seconds": float(r["mean_lp_seconds"]) if r["mean_lp_seconds"] else math.nan,
                "n_samples": float(np.mean(samples)) if samples else math.nan,
                "k": ks.get(r["method"]),
            }
    return out


def lp_sizes(n_samples: float, k: int, d: int) -> dict:
    """The LPs hswarm.alp builds (V eliminated from H-ALP's joint LP; a terminal sample has
    one row instead of two there): H-ALP 1 joint (≈2n x 2k) + 2(d-1) trivial (≈n/2 x k);
    H-RALP 1 RALP (n x k, L1-bounded) + 2d trivial (≈n/2 x k, L1-bounded)."""
    n = int(round(n_samples))
    return {"h-alp": f"1 x ({2 * n} x {2 * k}) + {2 * (d - 1)} x (~{n // 2} x {k})",
            "h-ralp": f"1 x ({n} x {k}) + {2 * d} x (~{n // 2} x {k})"}


def fmt(x: float, ci: float = math.nan) -> str:
    if not math.isfinite(x):
        return "–"
    return f"{x:.2f}" + (f" ± {ci:.2f}" if math.isfinite(ci) else "")


def years(sec: float) -> str:
    y = sec / 3.156e7
    return f"{sec:.3g} s" if y < 1 else f"{y:.3g} years"


def main() -> None:
    table = []
    for n in NS:
        dom = envs.domain("chain", n=n)
        ref = dom.lqr()
        methods = read_summary(n)
        m = methods.get("h-alp") or methods.get("h-ralp")
        k = (m or {}).get("k") or (2 * n) * (2 * n + 1) // 2 + 2 * n + 1  # the sweep's, or full
        row = {"N": n, "d": dom.code.d, "actions": f"2^{dom.code.d}", "k": k,
               "k_refine": (methods.get("h-alp-refine") or {}).get("k"),
               "lqr": ref["total_reward"], "lqr_quantised": ref["total_reward_quantised"],
               "open_loop": open_loop(dom), "fail_reward": dom.fail_reward,
               **selection_cost(dom), "methods": methods}
        row["lp_sizes"] = lp_sizes(m["n_samples"], k, dom.code.d) if m else None
        ests = sorted(HERE.glob(f"lp_time_n{n}*.json"))  # the LPs' measured sizes and times
        if ests:
            e = json.loads(ests[-1].read_text())
            row["lp_estimate"] = e
            row["lp_sizes"] = row["lp_sizes"] or lp_sizes(e["n_samples"], k, dom.code.d)
        table.append(row)
    (HERE / "table.json").write_text(json.dumps(table, indent=1) + "\n")

    lines = [
        "| N | d (actions) | k | episodes | runs | H-ALP | H-RALP | H-ALP-refine (k) | LQR | "
        "quantised LQR | open loop | uniform | random weights | H-ALP / LQR cost | "
        "H-RALP / LQR cost | refine / LQR cost |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table:
        ms = r["methods"]

        def cell(meth, ms=ms):
            m = ms.get(meth)
            if not m:
                return "not run"
            return (fmt(m["mean"], m["ci95"]) + f" ({m['frac_limit']:.0%} at 200)"
                    + (f", {m['lp_failures']} LP failures" if m["lp_failures"] else ""))

        runs = sorted({m["n"] for m in ms.values()}) or ["–"]
        eps = sorted({m["episodes"] for m in ms.values()}) or ["–"]
        ratio = {m: (f"{ms[m]['mean'] / r['lqr']:.2f}x" if m in ms else "–")
                 for m in ("h-alp", "h-ralp", "h-alp-refine")}
        refine = cell("h-alp-refine") + (f" ({r['k_refine']})" if r["k_refine"] else "")
        lines.append(
            f"| {r['N']} | {r['d']} (2^{r['d']}) | {r['k']} | {','.join(map(str, eps))} | "
            f"{','.join(map(str, runs))} | {cell('h-alp')} | {cell('h-ralp')} | {refine} | "
            f"{r['lqr']:.2f} | {r['lqr_quantised']:.2f} | {r['open_loop']:.2f} | "
            f"{cell('uniform')} | {cell('random-weights')} | {ratio['h-alp']} | "
            f"{ratio['h-ralp']} | {ratio['h-alp-refine']} |")
    lines += ["", "| N | LPs H-ALP (rows x cols) | LPs H-RALP | train s H-ALP | "
              "train s H-RALP | one H decision | enumeration of 2^d (estimate) |",
              "|---|---|---|---|---|---|---|"]
    for r in table:
        ms = r["methods"]
        sz = r["lp_sizes"] or {"h-alp": "–", "h-ralp": "–"}
        lp_est = r.get("lp_estimate")

        def secs(meth, ms=ms, est=lp_est):
            if meth in ms:
                return f"{ms[meth]['train_seconds']:.1f}"
            if est and meth in est:
                return f"~{est[meth]['estimated_run_lp_seconds']:.0f} (LPs, estimated)"
            return "–"

        lines.append(
            f"| {r['N']} | {sz['h-alp']} | {sz['h-ralp']} | {secs('h-alp')} | "
            f"{secs('h-ralp')} | {r['h_decision_seconds'] * 1e6:.0f} µs ({r['d']} comparisons) | "
            f"{years(r['enum_seconds_per_decision'])} "
            f"({r['enum_seconds_per_action'] * 1e9:.0f} ns x 2^{r['d']}) |")
    load = os.getloadavg()[0]
    lines += ["", "(one H decision and the enumeration's per-action cost measured by this script "
              f"at load average {load:.1f} on the machine's 2 cores; training times are the "
              "sweeps'.)"]
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(table)


def plot(table) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    N = np.array([r["N"] for r in table])
    for key, lab, ls, col in (("lqr", "LQR optimum", "--", "k"),
                              ("lqr_quantised", "LQR quantised", ":", "k"),
                              ("open_loop", "open loop (u = 0)", "-", "0.5")):
        ax.plot(N, [-r[key] for r in table], ls=ls, color=col, label=lab)
    for meth, lab in (("h-alp", "H-ALP"), ("h-ralp", "H-RALP"), ("h-alp-refine", "H-ALP-refine"),
                      ("uniform", "uniform"),
                      ("random-weights", "random weights")):
        pts = [(r["N"], r["methods"][meth]) for r in table if meth in r["methods"]]
        if not pts:
            continue
        x = np.array([p[0] for p in pts])
        y = -np.array([p[1]["mean"] for p in pts])
        e = np.nan_to_num(np.array([p[1]["ci95"] for p in pts]))
        ax.errorbar(x, y, yerr=e, marker="o", ms=4, capsize=3, label=lab)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(N, [f"{n}\n(2^{8 * n})" for n in N])
    ax.set_xlabel("masses N (actions)")
    ax.set_ylabel("cost from the test start (−total reward, 200 steps)")
    ax.set_title("chain: H vs the LQ optimum (mean ± 95% CI)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "figure.png")
    plt.close(fig)


if __name__ == "__main__":
    main()
