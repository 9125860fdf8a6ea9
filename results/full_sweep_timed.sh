#!/usr/bin/env bash
# The whole Figure-2 sweep in one uninterrupted go, timed: 3 domains x all six default methods x
# 7 sizes x 100 runs, seed 0, 2 jobs, preset PRESET (default paper) -- into OUT, then each
# runs.csv compared row by row with the committed paper sweep (results/<domain>/runs.csv).
# Run from the repository root:  nohup results/full_sweep_timed.sh [OUT [PRESET]] > LOG 2>&1 &
#   results/full_sweep_timed.sh /tmp/hswarm-full-sweep            # the paper preset
#   results/full_sweep_timed.sh results/tuned tuned                # issue 16: the tuned presets
set -u
OUT=${1:-/tmp/hswarm-full-sweep}
PRESET=${2:-paper}
H=.venv/bin/hswarm
mkdir -p "$OUT"
t0=$(date +%s)
for d in bicycle pendulum double_integrator; do
  echo "=== $(date -u +%FT%TZ) start $d, preset $PRESET (load $(cut -d' ' -f1-3 /proc/loadavg))"
  /usr/bin/time -f "=== $d wall %e s cpu %U+%S s" "$H" experiment "$d" --runs 100 --jobs 2 \
    --preset "$PRESET" --quiet --out "$OUT/$d"
done
echo "=== all three domains: wall $(( $(date +%s) - t0 )) s"
.venv/bin/python - "$OUT" <<'PY'
import csv, sys
from pathlib import Path
out = Path(sys.argv[1])
key = ("method", "episodes", "run", "seed")
for d in ("bicycle", "pendulum", "double_integrator"):
    def rows(p):
        return {tuple(r[k] for k in key): r for r in csv.DictReader(open(p))}
    new, old = rows(out / d / "runs.csv"), rows(Path("results") / d / "runs.csv")
    same = [k for k in new if k in old and all(
        new[k][c] == old[k][c] for c in ("total_reward", "steps", "balanced"))]
    diff = sorted({(k[0], k[1]) for k in new if k in old and k not in same})
    print(f"{d}: {len(new)} rows, {len(same)} identical to the committed paper sweep "
          f"(total_reward, steps, balanced); differing cells (method, episodes): {diff}")
PY
