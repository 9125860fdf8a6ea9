"""A chain of N masses on springs and dampers, one force actuator per mass (issue 15).

Not one of the paper's domains: a linear-quadratic problem whose optimum is known exactly, with
an action set far beyond enumeration — 8 bits per actuator, so ``d = 8N`` (2^64 actions at
N = 8, 2^128 at N = 16) — where every actuator matters.

State ``(x_1 … x_N, v_1 … v_N)``: displacements [m] of the masses from rest and their velocities
[m/s].  Masses ``m`` [kg] in a row between two walls; a spring of stiffness ``k`` [N/m] and a
damper ``c`` [N·s/m] in parallel join every neighbouring pair and each end mass to its wall.
Mass i feels the force ``u_i ∈ [−u_max, u_max]`` [N] of its actuator (8 bits, 256 levels, Gray
code by default, one :class:`~hswarm.codes.Variable` per actuator)::

    m ẍ = −K x − C ẋ + u,     K = k·T,  C = c·T,   T = tridiag(−1, 2, −1)   (N × N)

The defaults (``m = 1``, ``k = 1``, ``c = 0.1``) make the open loop lightly damped: C is
proportional to K, so mode j (``ω_j = 2√(k/m)·sin(jπ / (2(N+1)))``) has damping ratio
``ζ_j = (c/k)·ω_j / 2 ≤ 0.1`` (0.05 for the slowest mode at N = 2, 0.009 at N = 16).

Discretisation: zero-order hold over the control interval ``dt = 0.1`` s, exact for the linear
system (Van Loan 1978: ``expm([[A_c, B_c], [0, 0]]·dt) = [[A, B], [0, I]]``), so
``s' = A s + B u``.

Reward: ``r = −(sᵀ Q s + uᵀ R u)`` on the state before the step (the double integrator's
convention), ``Q = diag(q_x·I, q_v·I)``, ``R = r_u·I`` (defaults q_x = 1, q_v = 0, r_u = 1:
``Σ x_i² + Σ u_i²``).  Discount γ = 0.98.

Termination: a mass leaving its box (``|x_i'| > x_max = 1`` m) ends the episode; that
transition's reward is ``fail_reward``, by default ``−2N / (1 − γ)`` (−100 N at γ = 0.98): the
discounted cost of the worst in-box state and action held forever, so failing is worse than
anything that stays in the box.

Starts: training episodes start uniformly in ``x_i ∈ [−start_x, start_x]``, ``v_i ∈ [−start_v,
start_v]`` (0.75 m, 0.5 m/s) and last up to 50 steps; the test starts at every ``x_i = 0.5``,
``v_i = 0`` and lasts 200 steps (20 s).  Noiseless.

References (:meth:`Chain.lqr`): the discounted discrete-time LQR of the same ``(A, B, Q, R, γ)``
(``scipy.linalg.solve_discrete_are``), its cost from the test start, and the same gain quantised
to the 256 levels of every actuator (:meth:`Chain.lqr_controller`).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from .base import BaseDomain, Canvas, register_domain

__all__ = ["Chain"]


class Chain(BaseDomain):
    """N masses, springs and dampers between two walls, one force per mass; LQ cost."""

    name = "chain"
    render_fps = 10

    def __init__(
        self,
        *,
        n: int = 4,
        mass: float = 1.0,
        k: float = 1.0,
        c: float = 0.1,
        dt: float = 0.1,
        u_max: float = 1.0,
        x_max: float = 1.0,
        q_x: float = 1.0,
        q_v: float = 0.0,
        r_u: float = 1.0,
        fail_reward: float | None = None,
        start_x: float = 0.75,
        start_v: float = 0.5,
        test_x: float = 0.5,
        gamma: float = 0.98,
        train_max_steps: int = 50,
        test_max_steps: int = 200,
        bits: int = 8,
        code=None,
    ) -> None:
        if not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(
                f"chain: n={n!r} is invalid: need one positive integer number of masses (a sweep "
                "over N is one `hswarm experiment chain --set n=N` per N; results/chain/table.py "
                "joins them)")
        for nm, v in (("mass", mass), ("k", k), ("dt", dt), ("u_max", u_max), ("x_max", x_max),
                      ("r_u", r_u)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"chain: {nm}={v!r} is invalid: need a finite value > 0")
        for nm, v in (("c", c), ("q_x", q_x), ("q_v", q_v), ("start_x", start_x),
                      ("start_v", start_v)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"chain: {nm}={v!r} is invalid: need a finite value >= 0")
        self.n = int(n)
        self.mass, self.k, self.c, self.dt = float(mass), float(k), float(c), float(dt)
        self.u_max, self.x_max = float(u_max), float(x_max)
        self.q_x, self.q_v, self.r_u = float(q_x), float(q_v), float(r_u)
        self.start_x, self.start_v, self.test_x = float(start_x), float(start_v), float(test_x)
        self.bits = int(bits)
        N = self.n
        self.state_names = tuple(f"x{i}" for i in range(N)) + tuple(f"v{i}" for i in range(N))
        self.action_names = tuple(f"u{i}" for i in range(N))
        self.action_low = np.full(N, -self.u_max)
        self.action_high = np.full(N, self.u_max)
        self.default_code = ((-self.u_max, self.u_max, self.bits, "gray"),) * N
        g = float(gamma)
        self.fail_reward = float(-2.0 * N / (1.0 - g)) if fail_reward is None and g < 1 else (
            float(fail_reward) if fail_reward is not None else -2.0 * N * test_max_steps)
        # continuous-time model: m ẍ = −k T x − c T ẋ + u
        T = 2 * np.eye(N) - np.eye(N, k=1) - np.eye(N, k=-1)
        Ac = np.block([[np.zeros((N, N)), np.eye(N)],
                       [-self.k / self.mass * T, -self.c / self.mass * T]])
        Bc = np.vstack([np.zeros((N, N)), np.eye(N) / self.mass])
        # exact zero-order hold (Van Loan 1978): expm([[Ac, Bc], [0, 0]] dt) = [[A, B], [0, I]]
        M = np.zeros((3 * N, 3 * N))
        M[: 2 * N, : 2 * N], M[: 2 * N, 2 * N:] = Ac, Bc
        E = expm(M * self.dt)
        self.A = np.ascontiguousarray(E[: 2 * N, : 2 * N])
        self.B = np.ascontiguousarray(E[: 2 * N, 2 * N:])
        self._At, self._Bt = self.A.T.copy(), self.B.T.copy()
        self.Q = np.diag(np.r_[np.full(N, self.q_x), np.full(N, self.q_v)])
        self.R = self.r_u * np.eye(N)
        self._q = np.diag(self.Q).copy()
        super().__init__(code=code, gamma=gamma, train_max_steps=train_max_steps,
                         test_max_steps=test_max_steps)
        self._lqr: dict | None = None

    # ------------------------------------------------------------------ dynamics
    def step(self, S, U, rng: np.random.Generator | None = None):
        S, U, single = self._prepare(S, U)
        S2 = S @ self._At + U @ self._Bt  # s' = A s + B u (exact ZOH)
        terminated = np.any(np.abs(S2[:, : self.n]) > self.x_max, axis=1)  # a mass left its box
        cost = (S * S) @ self._q + self.r_u * (U * U).sum(axis=1)  # sᵀQs + uᵀRu, state before
        r = np.where(terminated, self.fail_reward, -cost)
        if single:
            return S2[0], float(r[0]), bool(terminated[0])
        return S2, r, terminated

    def training_starts(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``x_i ~ U[−start_x, start_x]``, ``v_i ~ U[−start_v, start_v]``."""
        n = self._check_n(n)
        hi = np.r_[np.full(self.n, self.start_x), np.full(self.n, self.start_v)]
        return rng.uniform(-hi, hi, size=(n, 2 * self.n))

    def test_start(self, rng: np.random.Generator | None, n: int) -> np.ndarray:
        """Every ``x_i = test_x`` (0.5 m), every ``v_i = 0``, for every run."""
        n = self._check_n(n)
        s = np.r_[np.full(self.n, self.test_x), np.zeros(self.n)]
        return np.tile(s, (n, 1))

    # ------------------------------------------------------------------ references
    def lqr(self) -> dict:
        """The discounted discrete-time LQR of ``(A, B, Q, R, γ)`` and its costs from the test
        start: ``K`` (u = −K s), ``P`` (V*(s) = −sᵀPs, the discounted cost), ``V_star_start``,
        and the undiscounted ``test_max_steps``-step total reward (the experiments' measure) of
        the exact gain (``total_reward``, unclipped, as if the bounds never bind; ``max_abs_u``
        says whether they do) and of the gain quantised to the code's levels
        (``total_reward_quantised``, through :meth:`step`)."""
        if self._lqr is not None:
            return dict(self._lqr)
        g = self.gamma
        # Σ γ^t (sᵀQs + uᵀRu) is the undiscounted problem of (√γ A, √γ B)
        P = solve_discrete_are(np.sqrt(g) * self.A, np.sqrt(g) * self.B, self.Q, self.R)
        K = np.linalg.solve(self.R + g * self.B.T @ P @ self.B, g * self.B.T @ P @ self.A)
        x = self.test_start(None, 1)[0]
        x0 = x.copy()
        cost, umax, xmax = 0.0, 0.0, 0.0
        for _ in range(self.test_max_steps):
            u = -K @ x
            cost += x @ self.Q @ x + u @ self.R @ u
            umax, xmax = max(umax, float(np.abs(u).max())), max(xmax, float(np.abs(x).max()))
            x = self.A @ x + self.B @ u
        qres = self._rollout(self.lqr_controller(K))
        self._lqr = {
            "K": K, "P": P, "V_star_start": float(x0 @ P @ x0), "total_reward": -float(cost),
            "max_abs_u": umax, "max_abs_x": xmax, "total_reward_quantised": qres[0],
            "steps_quantised": qres[1], "steps": self.test_max_steps,
        }
        return dict(self._lqr)

    def lqr_controller(self, K: np.ndarray | None = None):
        """``S (n, 2N) -> U (n, N)``: the LQR gain quantised to the nearest of the code's levels
        of every actuator (what an H policy could at best reproduce)."""
        K = self.lqr()["K"] if K is None else K
        code = self.code
        grid = [v.grid for v in code.variables]

        def act(S):
            lv = code.levels_of_values(-np.atleast_2d(S) @ K.T)
            return np.stack([grid[j][lv[:, j]] for j in range(code.n_vars)], axis=1)

        return act

    def _rollout(self, act) -> tuple[float, int]:
        s = self.test_start(None, 1)
        total = 0.0
        for t in range(self.test_max_steps):
            s, r, term = self.step(s, act(s))
            total += float(r[0])
            if term[0]:
                return total, t + 1
        return total, self.test_max_steps

    # ------------------------------------------------------------------ drawing
    def draw(self, state, u=None, size: int = 256) -> np.ndarray:
        N = self.n
        span = N + 1.0
        c = Canvas(size, size, scale=size / (span + 0.6), origin=(size * 0.3 / (span + 0.6),
                                                                  size / 2))
        c.line(0, -0.5, 0, 0.5, (0, 0, 0), 3)
        c.line(span, -0.5, span, 0.5, (0, 0, 0), 3)
        pos = np.arange(1, N + 1) + 0.4 * np.asarray(state[:N], float)
        pts = np.r_[0.0, pos, span]
        for a, b in zip(pts[:-1], pts[1:]):
            c.line(a, 0, b, 0, (120, 120, 120), 2)
        for i, p in enumerate(pos):
            c.disc(p, 0, max(3.0, size / (4 * span)), (60, 60, 160))
            if u is not None:
                c.line(p, 0.25, p + 0.4 * float(np.ravel(u)[i]) / self.u_max, 0.25,
                       (200, 60, 60), 2)
        return c.image


register_domain("chain", Chain)
