#!/bin/sh
# Sensitivity of bicycle H-ALP / H-RALP at 50 training episodes to the choices §6 does not state.
# Each line is one `hswarm experiment` (50 runs, seed 0); results in results/sensitivity/<name>/.
set -e
cd "$(dirname "$0")/../.."
X=".venv/bin/hswarm experiment bicycle --episodes 50 --runs 50 --quiet --chunk 50"
$X --methods h-alp --preset literal                         --out results/sensitivity/bicycle-literal
$X --methods h-alp --set start_spread=0.01                  --out results/sensitivity/bicycle-spread0.01
$X --methods h-alp --set nonneg=false                       --out results/sensitivity/bicycle-no-nonneg
$X --methods h-alp --set objective=all                      --out results/sensitivity/bicycle-objective-all
$X --methods h-alp --set h-alp.full=true --runs 100         --out results/sensitivity/bicycle-full
$X --methods h-alp --set h-alp.svd_cutoff=1e-10 --runs 100  --out results/sensitivity/bicycle-cutoff1e-10
$X --methods h-ralp --preset literal                        --out results/sensitivity/bicycle-hralp-literal
# Pendulum H-RALP: the L1 bound of the trivial LPs (the paper: the same ψ = 100 as RALP's)
P=".venv/bin/hswarm experiment pendulum --methods h-ralp --episodes 50,200,1000 --runs 20 --quiet"
$P --set h-ralp.psi=1000                                    --out results/sensitivity/pendulum-hralp-psi1000
# Session 2: what closes the gaps (seed 1 where a value was picked by looking at seed-0 runs)
$X --methods h-alp --set h-alp.svd_rank=7 --runs 100        --out results/sensitivity/bicycle-rank7
$X --methods h-alp --set h-alp.svd_rank=6 --runs 100        --out results/sensitivity/bicycle-rank6
.venv/bin/hswarm experiment bicycle --methods h-alp --set h-alp.full=true --runs 100 --jobs 2 --quiet \
    --out results/sensitivity/bicycle-full
.venv/bin/hswarm experiment pendulum --methods h-ralp --set h-ralp.psi_faces=10000 --seed 1 --episodes 10,50,200,1000 \
    --runs 50 --jobs 2 --quiet --out results/sensitivity/pendulum-hralp-psifaces1e4-seed1
.venv/bin/hswarm experiment double_integrator --methods h-ralp --set h-ralp.psi_faces=1000 --seed 1 \
    --episodes 50,200,1000 --runs 30 --jobs 2 --quiet --out results/sensitivity/di-hralp-psifaces1e3-seed1
