"""Gymnasium environments over the bare domains, registered when :mod:`envs` is imported.

Ids (all ``hswarm/`` namespace):

================================  ============================================================
``hswarm/Pendulum-v0``            Box action ``u ∈ [−50, 50]``
``hswarm/DoubleIntegrator-v0``    Box action ``a ∈ [−1, 1]``
``hswarm/Bicycle-v0``             Box action ``(T, d) ∈ [−2, 2] × [−0.02, 0.02]``
``hswarm/Chain-v0``               Box action ``u ∈ [−1, 1]^N`` (``n=N`` masses, default 4)
``hswarm/...Hypercube-v0``        ``Discrete(2^d)`` actions: a vertex of ``domain.code``
``hswarm/ChainHypercube-v0``      ``MultiBinary(d)`` actions: the bit vector itself (d = 8N;
                                  2^d does not fit a ``Discrete`` at N >= 8)
================================  ============================================================

Every id has a numpy-batched ``vector_entry_point`` (:class:`DomainVectorEnv`), used by
``gymnasium.make_vec(id, num_envs)``; it steps all sub-environments with one ``domain.step``
call and autoresets in Gymnasium's default next-step mode.

Keyword arguments (``gymnasium.make(id, **kwargs)``): ``start="test"`` (default: the domain's
test start) or ``"train"`` (its random training starts); ``max_steps`` (truncation; default the
domain's ``test_max_steps``, or ``train_max_steps`` with ``start="train"``); ``render_mode``
``"rgb_array"`` (numpy drawing) or ``"ansi"`` (one line of text); any other keyword is a domain
parameter (``noise=0.02``, ``start_spread=0.002``, ``code=[...]``).  ``reset(options=...)`` takes
``{"state": s}`` (start exactly there) or ``{"start": "test"|"train"}``.

Observations are float32 copies of the float64 physical state (``env.unwrapped.physical_state``);
the dynamics always run in float64 on the domain, so Gymnasium, PettingZoo and bare-domain
trajectories are identical for the same actions and seed.  ``info`` holds ``"u"`` (the continuous
action applied) and, for hypercube envs, ``"vertex"``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .base import BaseDomain
from .base import domain as make_domain

__all__ = ["DomainEnv", "DomainVectorEnv", "ENV_IDS", "register_envs", "parse_start"]

ENV_IDS = {
    "hswarm/Pendulum-v0": ("pendulum", False),
    "hswarm/DoubleIntegrator-v0": ("double_integrator", False),
    "hswarm/Bicycle-v0": ("bicycle", False),
    "hswarm/PendulumHypercube-v0": ("pendulum", True),
    "hswarm/DoubleIntegratorHypercube-v0": ("double_integrator", True),
    "hswarm/BicycleHypercube-v0": ("bicycle", True),
    "hswarm/Chain-v0": ("chain", False),
    "hswarm/ChainHypercube-v0": ("chain", "bits"),
}
HYPERCUBE = (False, True, "bits")  # Box; Discrete(2^d) vertex; MultiBinary(d) bit vector
STARTS = ("test", "train")


def parse_start(start) -> str:
    if start not in STARTS:
        raise ValueError(f"start={start!r} is unknown: use 'test' or 'train'")
    return start


def _obs_box(dom: BaseDomain) -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, shape=(dom.state_dim,), dtype=np.float32)


def _check_hypercube(dom: BaseDomain, hypercube) -> bool | str:
    if hypercube not in HYPERCUBE:
        raise ValueError(f"hypercube={hypercube!r} is invalid: use False, True or 'bits'")
    if hypercube is True and dom.code.wide:
        raise ValueError(
            f"{dom.name}: 2^{dom.code.d} vertices do not fit a Discrete action space: use "
            "hypercube='bits' (MultiBinary(d) bit vectors)")
    return hypercube


def _action_space(dom: BaseDomain, hypercube) -> spaces.Space:
    if hypercube == "bits":
        return spaces.MultiBinary(dom.code.d)
    if hypercube:
        return spaces.Discrete(dom.code.n_actions)
    return spaces.Box(
        dom.action_low.astype(np.float32), dom.action_high.astype(np.float32), dtype=np.float32
    )


class DomainEnv(gymnasium.Env):
    """One domain as a Gymnasium env (Box or hypercube ``Discrete(2^d)`` actions)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "ansi"], "render_fps": 10}

    def __init__(self, domain: str | BaseDomain = "pendulum", *, hypercube: bool | str = False,
                 start: str = "test", max_steps: int | None = None,
                 render_mode: str | None = None, **domain_params) -> None:
        self.domain = make_domain(domain, **domain_params)
        self.hypercube = _check_hypercube(self.domain, hypercube)
        self.start = parse_start(start)
        if max_steps is None:
            dom = self.domain
            max_steps = dom.train_max_steps if start == "train" else dom.test_max_steps
        if int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps={max_steps!r} is invalid: need a positive integer")
        self.max_steps = int(max_steps)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported: use one of "
                f"{self.metadata['render_modes']} or None"
            )
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=self.domain.render_fps)
        self.observation_space = _obs_box(self.domain)
        self.action_space = _action_space(self.domain, self.hypercube)
        self._values = (
            self.domain.code.all_values() if self.hypercube is True and self.domain.code.d <= 20
            else None
        )
        self._s = np.zeros(self.domain.state_dim)
        self._u: np.ndarray | None = None
        self._t = 0

    @property
    def physical_state(self) -> np.ndarray:
        """The float64 state the dynamics run on (a copy)."""
        return self._s.copy()

    def _start_state(self, options: dict | None) -> np.ndarray:
        options = options or {}
        if options.get("state") is not None:
            s = np.array(options["state"], dtype=float).reshape(-1)
            if s.shape != (self.domain.state_dim,):
                raise ValueError(
                    f"options['state'] must have {self.domain.state_dim} entries "
                    f"{self.domain.state_names}, got {s.shape}"
                )
            return s
        start = parse_start(options.get("start", self.start))
        if start == "train":
            return self.domain.training_starts(self.np_random, 1)[0]
        return self.domain.test_start(self.np_random, 1)[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._s = self._start_state(options)
        self._t = 0
        self._u = None
        return self._s.astype(np.float32), {}

    def _decode(self, action) -> tuple[np.ndarray, dict]:
        if self.hypercube == "bits":
            b = np.asarray(action).reshape(-1)
            if b.shape != (self.domain.code.d,) or not np.all((b == 0) | (b == 1)):
                raise ValueError(f"action must be {self.domain.code.d} bits in {{0, 1}}, got "
                                 f"shape {np.shape(action)}")
            return self.domain.code.values_of(b.astype(np.uint8)), {"bits": b.astype(np.int8)}
        if self.hypercube:
            a = int(action)
            if not 0 <= a < self.domain.code.n_actions:
                raise ValueError(f"action {a} is not a vertex in [0, {self.domain.code.n_actions})")
            if self._values is not None:
                u = self._values[a]
            else:
                u = self.domain.code.values_of(self.domain.code.bits_of(a))
            return np.asarray(u, float), {"vertex": a}
        u = np.asarray(action, dtype=float).reshape(-1)
        if u.shape != (self.domain.code.n_vars,):
            raise ValueError(
                f"action must have {self.domain.code.n_vars} entries "
                f"{self.domain.action_names}, got shape {np.shape(action)}"
            )
        return u, {}

    def step(self, action):
        u, info = self._decode(action)
        s2, r, term = self.domain.step(self._s[None], u[None], rng=self.np_random)
        self._s = s2[0]
        self._t += 1
        self._u = np.clip(u, self.domain.action_low, self.domain.action_high)
        info["u"] = self._u.copy()
        terminated = bool(term[0])
        truncated = bool(self._t >= self.max_steps and not terminated)
        return self._s.astype(np.float32), float(r[0]), terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self.domain.draw(self._s, self._u)
        if self.render_mode == "ansi":
            return f"t={self._t} " + self.domain.describe(self._s, self._u)
        return None


class DomainVectorEnv(VectorEnv):
    """``num_envs`` copies of a domain stepped by one batched ``domain.step`` call.

    Next-step autoreset (Gymnasium's default): a sub-env that terminated or truncated on the
    previous step is reset on this one (its action is ignored, reward 0, flags false).
    """

    metadata: dict[str, Any] = {
        "render_modes": ["rgb_array", "ansi"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs: int = 1, domain: str | BaseDomain = "pendulum", *,
                 hypercube: bool | str = False, start: str = "test", max_steps: int | None = None,
                 render_mode: str | None = None, max_episode_steps: int | None = None,
                 **domain_params) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is invalid: need a positive integer")
        self.num_envs = int(num_envs)
        self.domain = make_domain(domain, **domain_params)
        self.hypercube = _check_hypercube(self.domain, hypercube)
        self.start = parse_start(start)
        if max_steps is None:
            max_steps = max_episode_steps
        if max_steps is None:
            dom = self.domain
            max_steps = dom.train_max_steps if start == "train" else dom.test_max_steps
        self.max_steps = int(max_steps)
        self.render_mode = render_mode
        self.single_observation_space = _obs_box(self.domain)
        self.single_action_space = _action_space(self.domain, self.hypercube)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._values = (
            self.domain.code.all_values() if self.hypercube is True and self.domain.code.d <= 20
            else None
        )
        k = self.domain.state_dim
        self._S = np.zeros((self.num_envs, k))
        self._U = np.zeros((self.num_envs, self.domain.code.n_vars))
        self._t = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    @property
    def physical_state(self) -> np.ndarray:
        return self._S.copy()

    def _starts(self, n: int, options: dict | None) -> np.ndarray:
        options = options or {}
        if options.get("state") is not None:
            s = np.array(options["state"], dtype=float)
            return np.broadcast_to(s, (n, self.domain.state_dim)).copy()
        start = parse_start(options.get("start", self.start))
        if start == "train":
            return self.domain.training_starts(self.np_random, n)
        return self.domain.test_start(self.np_random, n)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._S = self._starts(self.num_envs, options)
        self._t[:] = 0
        self._needs_reset[:] = False
        return self._S.astype(np.float32), {}

    def step(self, actions):
        if self.hypercube == "bits":
            b = np.asarray(actions).reshape(self.num_envs, self.domain.code.d)
            U = self.domain.code.values_of(b.astype(np.uint8))
        elif self.hypercube:
            a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
            if a.min() < 0 or a.max() >= self.domain.code.n_actions:
                raise ValueError(f"actions must be vertices in [0, {self.domain.code.n_actions})")
            U = self._values[a] if self._values is not None else self.domain.code.values_of(
                self.domain.code.bits_of(a))
        else:
            U = np.asarray(actions, dtype=float).reshape(self.num_envs, self.domain.code.n_vars)
        S2, r, term = self.domain.step(self._S, U, rng=self.np_random)
        self._t += 1
        trunc = (self._t >= self.max_steps) & ~term
        m = self._needs_reset
        if m.any():
            S2[m] = self._starts(int(m.sum()), None)
            r = np.where(m, 0.0, r)
            term = term & ~m
            trunc = trunc & ~m
            self._t[m] = 0
        self._S = S2
        self._U = np.clip(U, self.domain.action_low, self.domain.action_high)
        self._needs_reset = term | trunc
        return S2.astype(np.float32), r.astype(np.float64), term, trunc, {}

    def render(self):
        if self.render_mode == "rgb_array":
            return [self.domain.draw(s, u) for s, u in zip(self._S, self._U)]
        if self.render_mode == "ansi":
            return "\n".join(self.domain.describe(s, u) for s, u in zip(self._S, self._U))
        return None


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` (idempotent)."""
    for env_id, (name, cube) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="envs.gym_envs:DomainEnv",
            vector_entry_point="envs.gym_envs:DomainVectorEnv",
            kwargs={"domain": name, "hypercube": cube},
        )


register_envs()
