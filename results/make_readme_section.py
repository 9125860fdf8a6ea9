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


def _summary(path: Path) -> dict:
    if not (path / "summary.csv").exists():
        return {}
    return {(r["method"], r["episodes"]): r for r in csv.DictReader(open(path / "summary.csv"))}


def _points(domain: str, method: str) -> list[tuple[int, float]]:
    """(episodes, mean) of a method's complete (100-run) points, by episodes."""
    return sorted((int(e), float(r["mean"])) for (m, e), r in _summary(R / domain).items()
                  if m == method and e and r["n"] == "100")


def _claim(domain: str, methods, show) -> str:
    """'label value (best value at e); ...' at each method's largest size, ``show(mean)``."""
    parts = []
    for m, lab in methods:
        pts = _points(domain, m)
        if pts:
            (e_last, v_last), (e_best, v_best) = pts[-1], max(pts, key=lambda p: (p[1], p[0]))
            extra = f" (best {show(v_best)} at {e_best})" if e_best != e_last else ""
            parts.append(f"{lab} {show(v_last)}{extra}")
    return "; ".join(parts)


def pendulum_claim() -> str:
    methods = (("h-ralp", "H-RALP"), ("h-alp", "H-ALP"), ("ralp", "RALP"), ("pl-2011", "P&L-2011"))
    return ("mean total reward of the 3 000 maximum at 1 000 episodes: "
            + _claim("pendulum", methods, lambda v: f"{v:.0f}")
            + " — **H-RALP is not close to RALP** (see below)")


def di_claim(lqr) -> str:
    methods = (("ralp", "RALP"), ("h-alp", "H-ALP"), ("h-ralp", "H-RALP"), ("pl-2011", "P&L-2011"))
    return (f"cost above the LQR optimum ({-lqr:.3f}) for the same discretisation at 1 000 "
            "episodes: " + _claim("double_integrator", methods, lambda v: f"{lqr - v:.1f}")
            + " — modest for H-ALP, not for H-RALP")


def baselines_table() -> str:
    """P&L-2011 and the floors beside H-ALP, per domain and size: mean (fraction at the limit)."""
    lines = ["| domain | episodes | H-ALP | P&L-2011 | random weights | uniform |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for dom, label, base in (("pendulum", "pendulum", R / "pendulum"),
                             ("double_integrator", "double integrator", R / "double_integrator"),
                             ("bicycle", "bicycle γ=0.98", R / "bicycle"),
                             ("bicycle", "bicycle γ=0.9", R / "baselines" / "bicycle-gamma0.9")):
        h, b = _summary(R / dom), _summary(base)
        for e in (10, 20, 50, 100, 200, 500, 1000):
            def c(tab, m, e=e):
                r = tab.get((m, str(e)))
                if r is None or not r["n"] or int(r["n"]) == 0:
                    return "–"
                n = "" if int(r["n"]) == 100 else f", {r['n']} runs"
                return f"{float(r['mean']):.1f} ({float(r['frac_limit']):.2f}{n})"
            hcell = c(h, "h-alp") if "gamma0.9" not in base.name else "–"
            lines.append(f"| {label} | {e} | {hcell} | {c(b, 'pl-2011')} | "
                         f"{c(b, 'random-weights')} | {c(b, 'uniform')} |")
    return "\n".join(lines)


def frac_range(path: Path, method: str) -> str:
    """'a–b' over the sizes of a sweep: the fraction of runs at the step limit."""
    tab = _summary(path)
    fr = [float(r["frac_limit"]) for (m, e), r in tab.items() if m == method and e]
    return f"{min(fr):.2f}–{max(fr):.2f}" if fr else "not run"


def per_size(path: Path, method: str, key: str = "mean", spec: str = ".0f") -> str:
    """'v at e, ...' over the sizes of a sweep (the caller states the number of runs)."""
    tab = _summary(path)
    rows = sorted(((int(e), r) for (m, e), r in tab.items() if m == method and e),
                  key=lambda t: t[0])
    return ", ".join(f"{format(float(r[key]), spec)} at {e}" for e, r in rows) or "not run"


def full50() -> float | None:
    r = _summary(R / "sensitivity" / "bicycle-full").get(("h-alp", "50"))
    return None if r is None else float(r["frac_limit"])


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
        "b_ralp200": fmt(cell("bicycle", "h-ralp", 200, "frac_limit"), ".2f"),
        "pl09": "balanced " + frac_range(R / "baselines" / "bicycle-gamma0.9", "pl-2011"),
        "full50": fmt(full50(), ".2f"),
        "full_all": "balanced per size: " + per_size(R / "sensitivity" / "bicycle-full",
                                                     "h-alp", "frac_limit", ".2f"),
        "pend_psi": "ψ_faces = 10⁴ on fresh data (seed 1, 50 runs): mean total reward "
                    + per_size(R / "sensitivity" / "pendulum-hralp-psifaces1e4-seed1", "h-ralp")
                    + " episodes",
        "di_psi": "(seed 1, 30 runs) the mean total reward is "
                  + per_size(R / "sensitivity" / "di-hralp-psifaces1e3-seed1", "h-ralp", "mean",
                             ".1f") + " episodes, survivors "
                  + per_size(R / "sensitivity" / "di-hralp-psifaces1e3-seed1", "h-ralp",
                             "frac_limit", ".2f"),
        "compute": (ROOT / "results" / "compute.md").read_text().strip()
        if (ROOT / "results" / "compute.md").exists() else "",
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
