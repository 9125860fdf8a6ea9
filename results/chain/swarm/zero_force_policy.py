"""A constant H policy for the chain at N = 8: every actuator at the level nearest 0 N.

Faces on the constant feature only (H_i,b = 1 > H_i,1-b = 0 for the bit b of that level), over
the feature map of a trained chain policy, so the runtime can be shown on 2^64 actions with a
controller that stays in the box (about the open loop).

    .venv/bin/python results/chain/swarm/zero_force_policy.py TRAINED.npz OUT.npz
"""

from __future__ import annotations

import sys

import numpy as np

import envs
from hswarm.artifact import load_policy
from hswarm.policy import HPolicy

trained = load_policy(sys.argv[1])
dom = envs.domain("chain", n=8)
bits = dom.code.bits_of_levels(dom.code.levels_of_values(np.zeros(dom.n)))
k = trained.fmap.k
W = np.zeros((dom.code.d, 2, k))
W[np.arange(dom.code.d), bits.astype(int), k - 1] = 1.0  # the constant feature is the last
zero = HPolicy(trained.fmap, dom.code, W, gamma=dom.gamma, method="zero-force")
print("forces:", dom.code.values_of(zero.select(dom.test_start(None, 1)[0])))
print("saved", zero.save(sys.argv[2]))
