"""Fold the baseline sweeps (``results/baselines/<domain>``: pl-2011, random-weights, uniform,
same domain, seed, preset and samples) into ``results/<domain>`` so that one ``runs.csv``,
``summary.csv`` and ``figure.png`` hold all six methods, then rebuild the reports.

    .venv/bin/python results/merge_baselines.py          # from the repository root

Rows are keyed by (method, episodes, run); a row already present is kept, so rerunning is safe.
The baseline sessions (wall times) are appended to ``sessions.json`` with their source.
"""

import csv
import json
import subprocess
import sys
from pathlib import Path

R = Path(__file__).resolve().parent
METHODS = "h-alp,h-ralp,ralp,pl-2011,random-weights,uniform"


def merge(domain: str) -> None:
    src, dst = R / "baselines" / domain, R / domain
    if not (src / "runs.csv").exists():
        print(f"{domain}: nothing to merge")
        return
    src_meta = json.loads((src / "meta.json").read_text())
    dst_meta = json.loads((dst / "meta.json").read_text())
    if src_meta["identity"] != dst_meta["identity"]:
        sys.exit(f"{domain}: different sweeps ({src_meta['identity']} vs {dst_meta['identity']})")
    with open(dst / "runs.csv") as fh:
        have = list(csv.DictReader(fh))
    keys = {(r["method"], r["episodes"], r["run"]) for r in have}
    with open(src / "runs.csv") as fh:
        new = [r for r in csv.DictReader(fh) if (r["method"], r["episodes"], r["run"]) not in keys]
    with open(dst / "runs.csv", "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(have[0]))
        w.writerows(new)
    sessions = json.loads((dst / "sessions.json").read_text())
    tagged = {json.dumps(s, sort_keys=True) for s in sessions}
    for s in json.loads((src / "sessions.json").read_text()):
        s = dict(s, source=f"results/baselines/{domain}")
        if json.dumps(s, sort_keys=True) not in tagged:
            sessions.append(s)
    (dst / "sessions.json").write_text(json.dumps(sessions, indent=1))
    print(f"{domain}: {len(new)} rows merged")
    subprocess.run([sys.executable, "-m", "hswarm.cli", "experiment", domain, "--methods",
                    METHODS, "--out", str(dst), "--report-only", "--quiet"], check=True)


if __name__ == "__main__":
    for d in ("pendulum", "double_integrator", "bicycle"):
        merge(d)
