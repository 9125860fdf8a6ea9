"""Assemble docs/results_readme_section.md from the results directories (tables by report.py).

    .venv/bin/python results/make_readme_section.py
"""

import csv
import json
from pathlib import Path

from hswarm.lab.report import table

ROOT = Path(__file__).resolve().parents[1]
R = ROOT / "results"


def cell(domain, method, episodes, key="mean"):
    for r in csv.DictReader(open(R / domain / "summary.csv")):
        if r["method"] == method and r["episodes"] == str(episodes):
            return float(r[key])
    return None


def fmt(x, spec=".1f"):
    return "not run" if x is None else format(x, spec)


def _last(domain, method):
    eps = [int(r["episodes"]) for r in csv.DictReader(open(R / domain / "summary.csv"))
           if r["method"] == method and r["episodes"] and int(r["n"]) == 100]
    return max(eps) if eps else None


def pendulum_claim() -> str:
    parts = []
    for m, lab in (("h-ralp", "H-RALP"), ("h-alp", "H-ALP"), ("ralp", "RALP")):
        e = _last("pendulum", m)
        if e is not None:
            parts.append(f"{lab} {cell('pendulum', m, e):.0f} at {e} episodes")
    e50 = cell("pendulum", "h-ralp", 50)
    return ("mean total reward of the 3 000 maximum: " + "; ".join(parts)
            + (f" (H-RALP at 50 episodes: {e50:.0f})" if e50 is not None else ""))


def di_claim(lqr) -> str:
    parts = []
    for m, lab in (("h-alp", "H-ALP"), ("h-ralp", "H-RALP"), ("ralp", "RALP")):
        e = _last("double_integrator", m)
        if e is not None:
            parts.append(f"{lab} {lqr - cell('double_integrator', m, e):.1f} at {e} episodes")
    return (f"cost above the LQR optimum ({-lqr:.3f}) for the same discretisation: "
            + "; ".join(parts))


def _summary(path: Path) -> dict:
    if not (path / "summary.csv").exists():
        return {}
    return {(r["method"], r["episodes"]): r for r in csv.DictReader(open(path / "summary.csv"))}


def baselines_table() -> str:
    """P&L-2011 and the floors beside H-ALP, per domain and size: mean (fraction at the limit)."""
    lines = ["| domain | episodes | H-ALP | P&L-2011 | random weights | uniform |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for dom, label, base in (("pendulum", "pendulum", "pendulum"),
                             ("double_integrator", "double integrator", "double_integrator"),
                             ("bicycle", "bicycle γ=0.98", "bicycle"),
                             ("bicycle", "bicycle γ=0.9", "bicycle-gamma0.9")):
        h, b = _summary(R / dom), _summary(R / "baselines" / base)
        for e in (10, 20, 50, 100, 200, 500, 1000):
            def c(tab, m):
                r = tab.get((m, str(e)))
                if r is None or not r["n"] or int(r["n"]) == 0:
                    return "–"
                n = "" if int(r["n"]) == 100 else f", {r['n']} runs"
                return f"{float(r['mean']):.1f} ({float(r['frac_limit']):.2f}{n})"
            hcell = c(h, "h-alp") if "gamma0.9" not in base else "–"
            lines.append(f"| {label} | {e} | {hcell} | {c(b, 'pl-2011')} | "
                         f"{c(b, 'random-weights')} | {c(b, 'uniform')} |")
    return "\n".join(lines)


def main() -> None:
    meta = {d: json.loads((R / d / "meta.json").read_text())
            for d in ("bicycle", "pendulum", "double_integrator")}
    lqr = meta["double_integrator"]["lqr"]["total_reward"]
    ralp_b = meta["bicycle"]["infeasible"]["ralp"]
    text = (ROOT / "results" / "readme_template.md").read_text()
    subs = {
        "bicycle_table": table(R / "bicycle"),
        "pendulum_table": table(R / "pendulum"),
        "di_table": table(R / "double_integrator"),
        "baselines_table": baselines_table(),
        "b_alp50": fmt(cell("bicycle", "h-alp", 50, "frac_limit"), ".2f"),
        "b_ralp50": fmt(cell("bicycle", "h-ralp", 50, "frac_limit"), ".2f"),
        "b_alp100": fmt(cell("bicycle", "h-alp", 100, "frac_limit"), ".2f"),
        "b_ralp100": fmt(cell("bicycle", "h-ralp", 100, "frac_limit"), ".2f"),
        "ralp_sec": f"{ralp_b['seconds_per_decision']:.2f}",
        "ralp_hours": f"{ralp_b['seconds_per_decision'] * 30000 * 100 * 7 / 3600:.0f}",
        "lqr": f"{lqr:.3f}",
        "pend_claim": pendulum_claim(),
        "di_claim": di_claim(lqr),
    }
    for key, val in subs.items():
        text = text.replace("{" + key + "}", val)
    (ROOT / "docs" / "results_readme_section.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
