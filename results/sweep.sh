#!/usr/bin/env bash
# The full Figure-2 sweeps of issues 6 and 7, one after the other (each resumes where it stopped).
# Run from the repository root:  nohup results/sweep.sh > results/sweep-all.log 2>&1 &
set -u
H=.venv/bin/hswarm
run() { echo "=== $(date -u +%FT%TZ) start: $*"; /usr/bin/time -f "=== wall %e s cpu %U+%S s" "$H" experiment "$@"; echo "=== $(date -u +%FT%TZ) done: $*"; }
run bicycle --methods h-alp,h-ralp,ralp --runs 100 --jobs 2 --out results/bicycle
run bicycle --methods pl-2011,random-weights,uniform --runs 100 --jobs 2 --out results/baselines/bicycle
run double_integrator --methods h-alp,h-ralp,ralp --runs 100 --jobs 2 --out results/double_integrator
run pendulum --methods h-alp,h-ralp,ralp --runs 100 --jobs 2 --out results/pendulum
run bicycle --methods pl-2011 --set gamma=0.9 --runs 100 --jobs 2 --out results/baselines/bicycle-gamma0.9
