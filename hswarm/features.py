"""State features for the ALPs (paper §6): standardise → PCA → Gaussian RBF grid + constant.

The paper's pipeline, as used for every domain of §6::

    z   = ((s - mean) / std) @ P.T          # standardise with the sample mean/std, then keep the
                                          # first n principal components (rows of P)
    φ_j = exp(-||z - c_j||^2 / (2 sigma^2)) # one Gaussian RBF per grid centre c_j
    φ_k = 1                                 # the constant feature (last)

e.g. the bicycle's H-ALP features are 50 RBFs on [-2.5, 2.5] with sigma = 10 on the first
principal component plus the constant: ``FeatureMap(n_components=1, grid=[(-2.5, 2.5, 50)],
sigma=10)``, k = 51.  Standardisation and PCA fold into one affine map ``z = s @ A + b`` so that
``transform`` costs one small matmul, one distance computation and one ``exp``.

:class:`TabularFeatures` (one-hot on an integer state index) is the exact representation used to
check the ALPs against :mod:`hswarm.exact`.  :class:`QuadraticFeatures` (the constant, linear
and quadratic monomials of the standardised state) is the chain's map (issue 15): it contains
an LQ value function exactly.  All serialise to plain lists (``to_dict``) and are
read back with :func:`feature_map_from_dict`.

States are checked where they enter: a NaN or infinite state, or one more than
:data:`Z_MAX` standard deviations of the training states from their mean (``|z| > Z_MAX``; a
forged ``1e300`` is one, no physical state of the paper's domains comes near), raises
:class:`StateRangeError` (a ``ValueError``) instead of turning into all-zero features and a
silent all-zero action.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import product

import numpy as np

#: How far (in standard deviations of the training states, after the PCA) a state may lie from
#: the training mean before the features refuse it.
Z_MAX = 1e6


class StateRangeError(ValueError):
    """A state the features refuse: NaN, infinite or out of range (``|z| > Z_MAX``)."""


def _refuse(z: np.ndarray) -> StateRangeError:
    if not np.all(np.isfinite(z)):
        return StateRangeError("the state holds NaN or infinite values: refused")
    return StateRangeError(
        f"the state lies {float(np.abs(z).max()):.3g} standard deviations from the training "
        f"states (more than Z_MAX = {Z_MAX:g}): refused as out of range")


class FeatureMap:
    """Standardise → optional PCA to ``n_components`` → Gaussian RBFs on a grid → constant.

    ``grid`` gives one ``(lo, hi, count)`` per retained dimension (centres are the Cartesian
    product of ``np.linspace(lo, hi, count)``, first dimension slowest); ``centres`` (m, dims)
    gives them explicitly instead.  ``sigma`` is the common RBF width.  ``n_components=None``
    keeps every standardised state variable (no PCA).
    """

    def __init__(
        self,
        *,
        grid: Sequence[tuple[float, float, int]] | None = None,
        centres=None,
        sigma: float = 1.0,
        n_components: int | None = None,
        standardize: bool = True,
        constant: bool = True,
    ):
        if (grid is None) == (centres is None):
            raise ValueError("give exactly one of grid=[(lo, hi, count), ...] or centres=(m, dims)")
        if grid is not None:
            axes = []
            for g in grid:
                if len(g) != 3 or int(g[2]) != g[2] or g[2] < 1 or not g[1] >= g[0]:
                    raise ValueError(f"grid entry {g!r} is invalid: need (lo, hi, count>=1)")
                axes.append(np.linspace(float(g[0]), float(g[1]), int(g[2])))
            centres = np.array(list(product(*axes)), dtype=float).reshape(-1, len(axes))
        centres = np.asarray(centres, dtype=float)
        if centres.ndim != 2 or centres.shape[0] < 1 or not np.all(np.isfinite(centres)):
            raise ValueError(f"centres must be a finite (m, dims) array, got {centres.shape}")
        if not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"sigma={sigma!r} is invalid: need a finite width > 0")
        if n_components is not None and (int(n_components) != n_components or n_components < 1):
            raise ValueError(f"n_components={n_components!r} is invalid: need an integer >= 1")
        if n_components is not None and n_components != centres.shape[1]:
            raise ValueError(
                f"the grid has {centres.shape[1]} dimensions but n_components={n_components}: "
                "give one (lo, hi, count) per principal component kept"
            )
        self.centres = centres
        self.sigma = float(sigma)
        self.n_components = None if n_components is None else int(n_components)
        self.standardize = bool(standardize)
        self.constant = bool(constant)
        self.mean: np.ndarray | None = None
        self.std: np.ndarray | None = None
        self.components: np.ndarray | None = None  # (n_components, state_dim) PCA directions
        self._A: np.ndarray | None = None
        self._b: np.ndarray | None = None

    # ---------------------------------------------------------------- shape
    @property
    def n_rbf(self) -> int:
        return int(self.centres.shape[0])

    @property
    def k(self) -> int:
        """Number of features (RBFs plus the constant)."""
        return self.n_rbf + int(self.constant)

    @property
    def constant_index(self) -> int | None:
        """Index of the constant feature (the last one), ``None`` without it."""
        return self.n_rbf if self.constant else None

    @property
    def state_dim(self) -> int | None:
        return None if self.mean is None else int(self.mean.size)

    @property
    def fitted(self) -> bool:
        return self._A is not None

    # ---------------------------------------------------------------- fit / transform
    def fit(self, states) -> FeatureMap:
        """Fit mean, std and the PCA directions on ``states (n, state_dim)``; returns ``self``."""
        S = np.asarray(states, dtype=float)
        if S.ndim == 1:
            S = S[:, None]
        if S.ndim != 2 or S.shape[0] < 2:
            raise ValueError(f"fit needs (n >= 2, state_dim) states, got {S.shape}")
        if not np.all(np.isfinite(S)):
            raise ValueError("fit: states hold NaN or infinite values")
        dim = S.shape[1]
        mean = S.mean(axis=0) if self.standardize else np.zeros(dim)
        std = S.std(axis=0) if self.standardize else np.ones(dim)
        std = np.where(std > 1e-12 * (1 + np.abs(mean)), std, 1.0)  # constant columns: no scaling
        Z = (S - mean) / std
        if self.n_components is None:
            if self.centres.shape[1] != dim:
                raise ValueError(
                    f"centres have {self.centres.shape[1]} dimensions but states have {dim}: "
                    f"give one grid axis per state variable or set n_components"
                )
            comps = np.eye(dim)
        else:
            if self.n_components > dim:
                raise ValueError(f"n_components={self.n_components} exceeds state_dim={dim}")
            _, _, Vt = np.linalg.svd(Z - Z.mean(axis=0), full_matrices=False)
            comps = Vt[: self.n_components]
            # sign convention: the largest-magnitude loading of each component is positive
            flip = np.sign(comps[np.arange(comps.shape[0]), np.abs(comps).argmax(axis=1)])
            comps = comps * flip[:, None]
        self.mean, self.std, self.components = mean, std, comps
        self._prepare()
        return self

    def _prepare(self) -> None:
        # z = ((s - mean)/std) @ comps.T  ==  s @ A + b
        self._A = np.ascontiguousarray((self.components / self.std).T)
        self._b = -(self.mean / self.std) @ self.components.T
        self._C = np.ascontiguousarray(self.centres)
        self._C0 = np.ascontiguousarray(self.centres[:, 0])
        one = self._A.shape[1] == 1
        self._a1 = np.ascontiguousarray(self._A[:, 0]) if one else None
        self._b1 = float(self._b[0]) if one else 0.0
        self._C0k = np.concatenate([self._C0, [0.0] * int(self.constant)])
        self._c2 = (self.centres**2).sum(axis=1)
        self._g = -0.5 / self.sigma**2

    def project(self, S) -> np.ndarray:
        """The standardised (and PCA-projected) coordinates ``z (n, dims)`` of states."""
        if self._A is None:
            raise RuntimeError("FeatureMap is not fitted: call fit(states) first")
        S = np.asarray(S, dtype=float)
        if S.ndim == 1:
            S = S.reshape(-1, self._A.shape[0])
        if S.ndim != 2 or S.shape[1] != self._A.shape[0]:
            raise ValueError(f"states must be shaped (n, {self._A.shape[0]}), got {S.shape}")
        z = S @ self._A + self._b
        if not np.abs(z).max(initial=0.0) <= Z_MAX:  # also False for NaN
            raise _refuse(z)
        return z

    def transform(self, S) -> np.ndarray:
        """Features ``(n, k)`` of states ``(n, state_dim)`` (a 1-D array is reshaped to that)."""
        z = self.project(S)
        n = z.shape[0]
        out = np.empty((n, self.k))
        if z.shape[1] == 1:  # the paper's 1-D case: direct differences, no cancellation
            d2 = (z - self._C[:, 0]) ** 2
        else:  # ||z - c||^2 = |z|^2 - 2 z.c + |c|^2
            d2 = np.maximum((z**2).sum(axis=1)[:, None] - 2 * z @ self._C.T + self._c2, 0.0)
        np.exp(d2 * self._g, out=out[:, : self.n_rbf])  # exp(-||z - c||^2 / (2 sigma^2))
        if self.constant:
            out[:, -1] = 1.0
        return out

    def transform_one(self, s) -> np.ndarray:
        """Features ``(k,)`` of one state (the single-state fast path of the policies)."""
        s = np.asarray(s, dtype=float)
        if self._A is None or s.shape != (self._A.shape[0],):
            return self.transform(s)[0]
        if self._a1 is not None:  # one component: few numpy calls (this path is benchmarked)
            z1 = s @ self._a1 + self._b1
            if not abs(z1) <= Z_MAX:  # NaN, inf or out of range
                raise _refuse(np.asarray([z1]))
            out = self._C0k - z1  # (c_j - z), k entries
            np.multiply(out, out, out=out)
            out *= self._g
            np.exp(out, out=out)  # exp(-(z - c_j)^2 / (2 sigma^2))
            if self.constant:
                out[-1] = 1.0
            return out
        z = s @ self._A + self._b
        if not np.abs(z).max() <= Z_MAX:
            raise _refuse(z)
        d2 = np.maximum(z @ z - 2 * (self._C @ z) + self._c2, 0.0)
        out = np.empty(self.k)
        np.exp(d2 * self._g, out=out[: self.n_rbf])
        if self.constant:
            out[-1] = 1.0
        return out

    # ---------------------------------------------------------------- serialisation
    def to_dict(self) -> dict:
        if self.mean is None:
            raise RuntimeError("FeatureMap is not fitted: nothing to serialise")
        return {
            "kind": "rbf",
            "centres": self.centres.tolist(),
            "sigma": self.sigma,
            "n_components": self.n_components,
            "standardize": self.standardize,
            "constant": self.constant,
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "components": self.components.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> FeatureMap:
        try:
            fm = cls(
                centres=data["centres"],
                sigma=data["sigma"],
                n_components=data["n_components"],
                standardize=data["standardize"],
                constant=data["constant"],
            )
            fm.mean = np.asarray(data["mean"], dtype=float)
            fm.std = np.asarray(data["std"], dtype=float)
            fm.components = np.asarray(data["components"], dtype=float).reshape(-1, fm.mean.size)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a FeatureMap description ({exc})") from None
        fm._prepare()
        return fm

    def __repr__(self) -> str:
        return (
            f"FeatureMap(k={self.k}, rbf={self.n_rbf} x {self.centres.shape[1]}-D, "
            f"sigma={self.sigma:g}, n_components={self.n_components}, fitted={self.fitted})"
        )


class QuadraticFeatures:
    """The constant, linear and quadratic monomials of the standardised state (issue 15).

    With ``z = (s − mean) / std`` (the samples' mean and std, as :class:`FeatureMap`)::

        φ(s) = [z_i z_j for i <= j]  ++  [z_i]  ++  [1]        k = m(m+1)/2 + m + 1

    (row-major upper triangle, ``m = state_dim``; the constant last, as in :class:`FeatureMap`).
    Since z is affine in s, the span is every quadratic function of the state: it contains an
    LQ value function ``sᵀPs`` exactly, and ``Q(s, u)`` for every *fixed* action u (a quadratic
    in s), but not a maximum of several such quadratics (see docs/learning.md, "The chain").

    ``band=b`` keeps only the products of *neighbouring sites*: the state is ``blocks`` stacked
    blocks of one quantity per site (the chain: ``(x_1 … x_N, v_1 … v_N)``, ``blocks=2``),
    coordinate ``c`` sits at site ``c mod (m / blocks)``, and ``z_i z_j`` is kept when the sites of
    i and j are at most b apart — ``k`` grows linearly in the number of sites instead of
    quadratically (the chain at N = 16: 197 features at b = 2 instead of 561).  The span then
    holds a banded ``sᵀPs`` only: the chain's LQR ``P`` at N = 16 has 5.2% of its Frobenius norm
    more than 2 sites off the diagonal (1.9% beyond 3).
    """

    kind = "quadratic"

    def __init__(self, *, standardize: bool = True, constant: bool = True,
                 band: int | None = None, blocks: int = 1):
        if band is not None and (int(band) != band or band < 0):
            raise ValueError(f"band={band!r} is invalid: need None (every product) or an "
                             "integer >= 0 (sites at most band apart)")
        if int(blocks) != blocks or blocks < 1:
            raise ValueError(f"blocks={blocks!r} is invalid: need an integer >= 1")
        self.standardize = bool(standardize)
        self.constant = bool(constant)
        self.band = None if band is None else int(band)
        self.blocks = int(blocks)
        self.mean: np.ndarray | None = None
        self.std: np.ndarray | None = None
        self._iu: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def fitted(self) -> bool:
        return self.mean is not None

    @property
    def state_dim(self) -> int | None:
        return None if self.mean is None else int(self.mean.size)

    @property
    def k(self) -> int:
        if self.mean is None:
            raise RuntimeError("QuadraticFeatures is not fitted: k depends on the state size")
        return int(self._iu[0].size) + self.mean.size + int(self.constant)

    @property
    def constant_index(self) -> int | None:
        return self.k - 1 if self.constant and self.fitted else None

    def fit(self, states) -> QuadraticFeatures:
        """Mean and std of ``states (n, state_dim)`` (constant columns are not scaled)."""
        S = np.asarray(states, dtype=float)
        if S.ndim == 1:
            S = S[:, None]
        if S.ndim != 2 or S.shape[0] < 2 or not np.all(np.isfinite(S)):
            raise ValueError(f"fit needs finite (n >= 2, state_dim) states, got {S.shape}")
        dim = S.shape[1]
        if self.band is not None and dim % self.blocks:
            raise ValueError(f"band needs the state in blocks={self.blocks} equal blocks, but it "
                             f"has {dim} variables")
        mean = S.mean(axis=0) if self.standardize else np.zeros(dim)
        std = S.std(axis=0) if self.standardize else np.ones(dim)
        self.mean = mean
        self.std = np.where(std > 1e-12 * (1 + np.abs(mean)), std, 1.0)
        self._prepare()
        return self

    def _prepare(self) -> None:
        m = self.mean.size
        i, j = np.triu_indices(m)
        if self.band is not None:  # products of sites at most `band` apart
            site = np.arange(m) % (m // self.blocks)
            keep = np.abs(site[i] - site[j]) <= self.band
            i, j = i[keep], j[keep]
        self._iu = (i, j)

    def project(self, S) -> np.ndarray:
        """The standardised states ``z (n, state_dim)`` (refused beyond :data:`Z_MAX`)."""
        if self.mean is None:
            raise RuntimeError("QuadraticFeatures is not fitted: call fit(states) first")
        S = np.asarray(S, dtype=float)
        if S.ndim == 1:
            S = S.reshape(-1, self.mean.size)
        if S.ndim != 2 or S.shape[1] != self.mean.size:
            raise ValueError(f"states must be shaped (n, {self.mean.size}), got {S.shape}")
        z = (S - self.mean) / self.std
        if not np.abs(z).max(initial=0.0) <= Z_MAX:
            raise _refuse(z)
        return z

    def transform(self, S) -> np.ndarray:
        """Features ``(n, k)``: quadratic monomials, linear terms, constant."""
        z = self.project(S)
        i, j = self._iu
        parts = [z[:, i] * z[:, j], z]  # z_i z_j (i <= j), z_i
        if self.constant:
            parts.append(np.ones((z.shape[0], 1)))
        return np.concatenate(parts, axis=1)

    def transform_one(self, s) -> np.ndarray:
        return self.transform(np.asarray(s, dtype=float).reshape(1, -1))[0]

    def to_dict(self) -> dict:
        if self.mean is None:
            raise RuntimeError("QuadraticFeatures is not fitted: nothing to serialise")
        out = {"kind": "quadratic", "standardize": self.standardize, "constant": self.constant,
               "mean": self.mean.tolist(), "std": self.std.tolist()}
        if self.band is not None:  # absent in full maps: their files stay as they were
            out.update(band=self.band, blocks=self.blocks)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> QuadraticFeatures:
        try:
            fm = cls(standardize=data["standardize"], constant=data["constant"],
                     band=data.get("band"), blocks=data.get("blocks", 1))
            fm.mean = np.asarray(data["mean"], dtype=float).reshape(-1)
            fm.std = np.asarray(data["std"], dtype=float).reshape(-1)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a QuadraticFeatures description ({exc})") from None
        if (fm.mean.shape != fm.std.shape or fm.mean.size < 1 or not np.all(fm.std > 0)
                or fm.mean.size % fm.blocks):
            raise ValueError("not a QuadraticFeatures description (mean/std)")
        fm._prepare()
        return fm

    def __repr__(self) -> str:
        k = self.k if self.fitted else "?"
        return f"QuadraticFeatures(k={k}, state_dim={self.state_dim}, fitted={self.fitted})"


class TabularFeatures:
    """One-hot features of an integer state index held in ``s[:, 0]`` (exact representation)."""

    constant_index = None

    def __init__(self, n_states: int):
        if int(n_states) != n_states or n_states < 1:
            raise ValueError(f"n_states={n_states!r} is invalid: need an integer >= 1")
        self.n_states = int(n_states)
        self._eye = np.eye(self.n_states)

    @property
    def k(self) -> int:
        return self.n_states

    @property
    def state_dim(self) -> int:
        return 1

    def fit(self, states) -> TabularFeatures:
        return self

    def transform(self, S) -> np.ndarray:
        s = np.asarray(S, dtype=float).reshape(-1)
        idx = s.astype(np.int64)
        if s.size and (np.any(idx != s) or idx.min() < 0 or idx.max() >= self.n_states):
            raise ValueError(f"tabular states must be integers in [0, {self.n_states})")
        return self._eye[idx]

    def transform_one(self, s) -> np.ndarray:
        return self.transform(s)[0]

    def to_dict(self) -> dict:
        return {"kind": "tabular", "n_states": self.n_states}

    @classmethod
    def from_dict(cls, data: dict) -> TabularFeatures:
        return cls(int(data["n_states"]))


def feature_map_from_dict(data: dict):
    """Rebuild a feature map written by ``to_dict`` (dispatches on ``data["kind"]``)."""
    kind = data.get("kind") if isinstance(data, dict) else None
    if kind == "rbf":
        return FeatureMap.from_dict(data)
    if kind == "tabular":
        return TabularFeatures.from_dict(data)
    if kind == "quadratic":
        return QuadraticFeatures.from_dict(data)
    raise ValueError(f"unknown feature map kind {kind!r}: expected 'rbf', 'quadratic' or "
                     "'tabular'")
