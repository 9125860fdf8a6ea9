"""Can the chain's quadratic features hold its H faces?  Representation apart from estimation.

The chain is linear-quadratic, so its faces are known in closed form if the box and the
termination are ignored (the LQ relaxation): with ``Q(s, u) = Q(s, μ) − (u − μ)ᵀ H_uu (u − μ)``,
``H_uu = R + γBᵀPB`` and ``μ = −K s`` the LQR action, eliminating the other actuators
(continuous) leaves ``h_j (u_j − μ_j)²`` with ``h_j = 1 / (H_uu⁻¹)_jj`` (Schur complement), so

    H_{j,k,b}(s) = Q(s, μ(s)) − h_j · min over levels ℓ of actuator j with bit k = b of (ℓ − μ_j)²

for bit k of actuator j.  This script fits every exact face by least squares in the quadratic
span over the states of one run's training samples, and runs the greedy H policy of the fitted
faces from the test start: if it keeps the chain in its box, the span is not what stops H-ALP
(the LP's estimate from the samples is).  It also reports, per bit position, how often the
fitted faces' bit equals the exact faces' bit on those states, and the test with the top j bits
exact and the rest fitted.

    .venv/bin/python results/chain/face_span.py N EPISODES [KEY=VALUE ...]   # e.g. 8 50 quad_band=1
"""

from __future__ import annotations

import sys

import numpy as np

from envs.sampling import evaluate
from hswarm.lab import paper
from hswarm.lab.experiment import parse_set
from hswarm.policy import HPolicy

N, EPISODES = int(sys.argv[1]), int(sys.argv[2])
ov = {"n": N, **parse_set(sys.argv[3:])}
dom = paper.make_domain("chain", ov)
code, g = dom.code, dom.gamma
lq = dom.lqr()
K, P = lq["K"], lq["P"]
Huu = dom.R + g * dom.B.T @ P @ dom.B
h = 1.0 / np.diag(np.linalg.inv(Huu))  # Schur complement: curvature of actuator j alone
grid = code.variables[0].grid  # every actuator has the same 256 levels
nb = code.variables[0].dims
level_bits = code.bits_of_levels(np.tile(np.arange(grid.size)[:, None], (1, N)))[:, :nb]


def exact_faces(S: np.ndarray) -> np.ndarray:
    """``H (n, d, 2)`` of the LQ relaxation (the common ``Q(s, μ)`` as ``−sᵀPs``: it does not
    change any comparison)."""
    mu = -S @ K.T
    common = -np.einsum("ni,ij,nj->n", S, P, S)
    D = (grid[None, None, :] - mu[:, :, None]) ** 2  # (n, N, levels)
    H = np.zeros((len(S), N * nb, 2))
    for k in range(nb):
        for b in (0, 1):
            m = level_bits[:, k] == b
            H[:, np.arange(N) * nb + k, b] = common[:, None] - h[None, :] * D[:, :, m].min(axis=2)
    return H


def exact_bits(S: np.ndarray) -> np.ndarray:
    H = exact_faces(S)
    return (H[:, :, 1] > H[:, :, 0]).astype(np.uint8)


samples = paper.collect(dom, EPISODES, 0, 0)
S = samples.s
s = paper.settings("chain", "h-alp", ov)
fmap = paper.feature_map(s).fit(S)
Phi = fmap.transform(S)
W = np.linalg.lstsq(Phi, exact_faces(S).reshape(len(S), -1), rcond=None)[0]
fitted = HPolicy(fmap, code, W.T.reshape(code.d, 2, -1), gamma=g, method="fitted-exact-faces")
agree = (fitted.select_batch(S) == exact_bits(S)).reshape(len(S), N, nb).mean(axis=(0, 1))
res = evaluate(dom, fitted, 1)
print(f"N = {N}, k = {fmap.k} ({' '.join(sys.argv[3:]) or 'full quadratic'}), "
      f"{len(S)} states of run 0 at {EPISODES} episodes")
print(f"  fitted faces: total reward {res.total_reward[0]:.2f} over {res.steps[0]} steps")
print(f"  bit agreement with the exact faces by position (0 = sign): {np.round(agree, 3).tolist()}")


class TopExact:
    """The top ``j`` bits of every actuator from the exact faces, the rest from the fitted."""

    def __init__(self, j: int):
        self.j = j

    def select_batch(self, X):
        b = fitted.select_batch(X).reshape(len(X), N, nb)
        b[:, :, : self.j] = exact_bits(X).reshape(len(X), N, nb)[:, :, : self.j]
        return b.reshape(len(X), -1)


for j in (1, 2, 3, 4, nb):
    r = evaluate(dom, TopExact(j), 1)
    print(f"  top {j} bits exact, the rest fitted: {r.total_reward[0]:.2f} over {r.steps[0]} steps")
print(f"  LQR {lq['total_reward']:.2f}, quantised {lq['total_reward_quantised']:.2f}")
