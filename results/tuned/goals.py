"""Issue 16's goals checked on the tuned full sweep (results/tuned/<domain>/): prints goals.md.

    .venv/bin/python results/tuned/goals.py [DIR]      # DIR: default results/tuned

Each goal is a verdict that can say no: "met" only where every size it names holds, with the
run count, the LP-failure count and the retried runs (status ok-<backend>) printed beside it.
"""

from __future__ import annotations

import csv
import sys
from collections import Counter
from pathlib import Path

DIR = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent
SIZES = (200, 500, 1000)


def load(domain: str):
    summ = {(r["method"], int(r["episodes"])): r for r in csv.DictReader(
        open(DIR / domain / "summary.csv")) if r["episodes"]}  # (not run: no episodes)
    status = Counter((r["method"], int(r["episodes"]), r["status"]) for r in csv.DictReader(
        open(DIR / domain / "runs.csv")))
    return summ, status


def _shown(path: Path) -> str:
    """``path`` relative to the repository when inside it."""
    root = Path(__file__).resolve().parents[2]
    try:
        return str(path.resolve().relative_to(root))
    except ValueError:
        return str(path)


def f(r, k):
    return float(r[k])


def statuses(status, method, e) -> str:
    c = {s: n for (m, ep, s), n in status.items() if m == method and ep == e}
    return ", ".join(f"{s} {n}" for s, n in sorted(c.items()))


def _size_rows(out: list[str], s, st, judge) -> bool:
    """One table row per size of SIZES for H-RALP against RALP; ``judge(h, r)`` gives
    ``(ok, "RALP | ratio" cells, verdict suffix, decimals)``.  True when every size is ok."""
    ok_all = True
    for e in SIZES:
        h, r = s[("h-ralp", e)], s[("ralp", e)]
        ok, cells, how, k = judge(h, r)
        ok_all &= ok
        out.append(f"| {e} | {h['n']} | {f(h, 'mean'):.{k}f} ± {f(h, 'ci95'):.{k}f} | {cells} | "
                   f"{h['frac_limit']} | {statuses(st, 'h-ralp', e)} | "
                   f"{'met' if ok else 'NOT met'}{how} |")
    return ok_all


def main() -> None:
    out = ["# Issue 16's goals on the tuned full sweep", "",
           f"Source: `{_shown(DIR)}/<domain>/summary.csv` and `runs.csv` (100 runs per point, "
           "seed 0, "
           "`--preset tuned`; made by `results/full_sweep_timed.sh results/tuned tuned`).", ""]
    verdicts = []
    # pendulum: H-RALP >= 2 900 and within 3% of RALP at every size from 200 episodes
    s, st = load("pendulum")
    out += ["## Pendulum: H-RALP ≥ 2 900 and ≥ 97% of RALP at 200, 500, 1 000 episodes", "",
            "| episodes | runs | H-RALP mean ± 95% CI | RALP | H-RALP / RALP | upright | LP status "
            "| goal |", "| ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    def pendulum(h, r):
        ratio = f(h, "mean") / f(r, "mean")
        ok = f(h, "mean") >= 2900 and ratio >= 0.97
        ok_ci = f(h, "ci_low") >= 2900 and f(h, "ci_low") / f(r, "mean") >= 0.97
        how = " (also by the 95% interval)" if ok_ci else " (point estimate only)" if ok else ""
        return ok, f"{f(r, 'mean'):.1f} | {100 * ratio:.2f}%", how, 1

    ok_all = _size_rows(out, s, st, pendulum)
    verdicts.append(("pendulum", ok_all))
    # double integrator: H-RALP cost within 1.15x RALP's, survivors >= 0.99
    s, st = load("double_integrator")
    out += ["", "## Double integrator: H-RALP cost ≤ 1.15 × RALP's, survivors ≥ 0.99, from 200 "
            "episodes", "",
            "| episodes | runs | H-RALP mean ± 95% CI | RALP | cost ratio | survivors | LP status "
            "| goal |", "| ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    def integrator(h, r):
        ratio = f(h, "mean") / f(r, "mean")  # both negative: cost ratio
        return (ratio <= 1.15 and f(h, "frac_limit") >= 0.99,
                f"{f(r, 'mean'):.2f} | {ratio:.3f}×", "", 2)

    ok_all = _size_rows(out, s, st, integrator)
    verdicts.append(("double integrator", ok_all))
    # bicycle: H-ALP and H-RALP balance >= 99% at 50 episodes
    s, st = load("bicycle")
    out += ["", "## Bicycle: H-ALP and H-RALP balance 30 000 steps in ≥ 99% of runs at 50 "
            "episodes (the paper's one-LP shortcut)", "",
            "| method | runs | balanced | mean total reward | LP status | goal |",
            "| --- | ---: | ---: | ---: | --- | --- |"]
    ok_all = True
    for m in ("h-alp", "h-ralp"):
        h = s[(m, 50)]
        ok = f(h, "frac_limit") >= 0.99
        ok_all &= ok
        out.append(f"| {m} | {h['n']} | {h['frac_limit']} | {f(h, 'mean'):.1f} | "
                   f"{statuses(st, m, 50)} | {'met' if ok else 'NOT met'} |")
    verdicts.append(("bicycle", ok_all))
    failures = []
    for d in ("bicycle", "pendulum", "double_integrator"):
        _, st = load(d)
        failures += [f"{d} {m} {e}: {s} × {n}" for (m, e, s), n in sorted(st.items())
                     if s != "ok"]
    out += ["", "## Runs whose LP failed or was retried (status other than ok)", ""]
    out += [f"- {x}" for x in failures] or ["- none"]
    out += ["", "## Verdicts", ""] + [f"- {d}: {'met' if v else 'NOT met'}" for d, v in verdicts]
    text = "\n".join(out) + "\n"
    (DIR / "goals.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
