"""Policies from learned value functions: H (d comparisons) and the exhaustive baselines.

:class:`HPolicy` holds the H-value weights ``W (len(dims), 2, k)``: ``H_ix(s) = φ(s)ᵀ W[i, x]``.
Selecting an action is §4's d comparisons, one per hypercube dimension (parallel across
dimensions, §4.3)::

    bit_i(s) = 1  if  H_i1(s) > H_i0(s)  else 0        (ties go to 0)

written once (``_rule``; :func:`face_bits` applies it to an interleaved array) on the H values
of the face matrix :attr:`HPolicy.rows` (``W`` reshaped to ``(2·len(dims), k)``, rows ``i0, i1,
i0, i1, …``).  The public ways to act:

* ``decide(s) -> (bits, margins)`` — one state, one ``transform_one`` and one matvec: the
  agents' per-step call; ``margins = H_i1 − H_i0`` (``bits == margins > 0`` exactly);
* ``decide_batch(S)`` — ``(n, len(dims))`` bits and margins, one matmul;
* ``select(s)`` / ``select_batch(S)`` / ``margins(S)`` — the same, bits or margins only;
* ``act(s)`` / ``act_batch(S)`` — the continuous action decoded through the action code.

``slice(dims)`` keeps only some dimensions' weights — what one agent of a swarm holds.

Artifact (``save``/``to_bytes``, read by ``HPolicy.load``/``from_bytes`` or, for any kind, by
:func:`hswarm.artifact.load_policy`): a zip (``.npz``) with ``W.npy`` and ``meta.npy`` (the JSON
metadata as bytes): format version, action code, feature map, gamma, method, training summary,
dims, parent id.  ``policy_id`` is the SHA-256 of the canonical JSON metadata plus the raw weight
bytes; loading recomputes it, so a corrupted file is a :class:`PolicyError` (alias
``PolicyFormatError``), not a silently different policy.  Container format and bounds:
:mod:`hswarm._container`.

Baselines (for ``hswarm bench select``): :class:`QPolicy` (one weight vector per action,
exhaustive argmax over all ``|A|``) and :class:`VModelPolicy` (V weights plus a vectorised model,
argmax over all actions of ``r + γ V(f(s, a))``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from hswarm._container import (
    ArtifactFile,
    Contents,
    PolicyError,
    build,
    content_id,
    verify,
    write_artifact,
)
from hswarm.codes import ActionCode
from hswarm.features import feature_map_from_dict
from hswarm.jsonutil import jsonable

POLICY_FORMAT = 1
PolicyFormatError = PolicyError  # the historical name: one class, caught by many callers

__all__ = [
    "POLICY_FORMAT", "HPolicy", "PolicyError", "PolicyFormatError", "QPolicy", "VModelPolicy",
    "MARGIN_LEVELS", "face_bits", "face_margins", "margin_profile", "margin_quantiles",
]


# ==================================================================== the decision rule
def _rule(h1: np.ndarray, h0: np.ndarray) -> np.ndarray:
    """§4's decision rule, the one place it is written: ``bit_i = 1 if H_i1 > H_i0 else 0``
    (ties → 0), uint8.  Every H selection path (one state, a batch, lock-step) calls it."""
    return (h1 > h0).view(np.uint8)


def face_bits(H: np.ndarray) -> np.ndarray:
    """The decision rule on H values whose last axis interleaves the faces ``i0, i1, i0, i1, …``
    (the layout of :attr:`HPolicy.rows`): ``H (..., 2m)`` → bits ``(..., m)`` uint8."""
    return _rule(H[..., 1::2], H[..., 0::2])


def face_margins(H: np.ndarray) -> np.ndarray:
    """``H_i1 − H_i0`` of H values laid out as in :func:`face_bits`; ``face_bits(H) ==
    (face_margins(H) > 0)`` exactly (IEEE subtraction of finite doubles is 0 only for equal
    operands)."""
    return H[..., 1::2] - H[..., 0::2]


#: Quantile levels of the stored margin profile (0 %, 5 %, …, 100 %): the last one, the maximum
#: of ``|H_i1 − H_i0|`` over the training states, is the scale a vote clips a copy's margin to.
MARGIN_LEVELS: tuple[float, ...] = tuple(round(i / 20, 2) for i in range(21))


def margin_profile(margins) -> dict:
    """The profile of ``|H_i1 − H_i0|`` over training states, for the artifact's summary:
    ``{"levels": MARGIN_LEVELS, "quantiles": q}`` with ``q[i]`` the quantiles of dimension
    ``i`` (``margins (n, d)``) or, for an ensemble, ``q[r][i]`` those of member ``r``
    (``margins (K, n, d)``)."""
    A = np.abs(np.asarray(margins, dtype=float))
    if A.ndim not in (2, 3) or A.shape[-2] < 1 or not np.all(np.isfinite(A)):
        raise ValueError(f"margins must be finite, shaped (n, d) or (K, n, d), got {A.shape}")
    q = np.quantile(A, MARGIN_LEVELS, axis=-2)  # (L, d) or (L, K, d)
    return {"levels": list(MARGIN_LEVELS), "quantiles": np.moveaxis(q, 0, -1).tolist()}


def margin_quantiles(policy) -> np.ndarray | None:
    """The stored profile of a policy (:func:`margin_profile`, in ``summary["margin_profile"]``)
    as ``(K, d, len(MARGIN_LEVELS))`` (K = 1 for an :class:`HPolicy`, one row per global
    dimension, a slice included), or ``None`` if the artifact has none or it is malformed
    (artifacts written before it: the caller decides the fallback)."""
    prof = (getattr(policy, "summary", None) or {}).get("margin_profile")
    if not isinstance(prof, dict) or prof.get("levels") != list(MARGIN_LEVELS):
        return None
    try:
        q = np.asarray(prof["quantiles"], dtype=float)
    except (KeyError, TypeError, ValueError):
        return None
    K, d = getattr(policy, "K", None), policy.code.d
    q = q[None] if K is None and q.ndim == 2 else q
    ok = (q.ndim == 3 and q.shape == ((K or 1), d, len(MARGIN_LEVELS))
          and np.all(np.isfinite(q)) and np.all(np.diff(q, axis=-1) >= 0) and np.all(q >= 0))
    return q if ok else None


def face_decisions(h: Sequence[float]) -> tuple[int, list[float]]:
    """:func:`face_bits` and :func:`face_margins` of *one* state's H values given as Python
    floats (``i0, i1, i0, i1, …``), in the wire's form: ``(bits, margins)`` with bit ``k``
    (LSB = 0) of the integer the decision of held dimension ``k``.

    The same IEEE comparison and subtraction of the same doubles as the numpy forms, so the
    decisions are identical (``tests/test_policy.py`` checks it, ties included); it exists
    because an agent decides one state per control step, where a handful of Python float
    operations cost less than the numpy calls of the vector form."""
    bits, margins = 0, []
    for k in range(len(h) // 2):
        h0, h1 = h[2 * k], h[2 * k + 1]
        if h1 > h0:  # §4: bit_i = 1 iff H_i1 > H_i0 (ties -> 0), as in face_bits
            bits |= 1 << k
        margins.append(h1 - h0)
    return bits, margins


class HPolicy(ArtifactFile):
    """Greedy policy of an H-value function: ``W (len(dims), 2, k)`` over ``fmap`` features."""

    ARTIFACT_KIND = "hpolicy"

    def __init__(
        self,
        fmap,
        code: ActionCode,
        W,
        *,
        dims: Sequence[int] | None = None,
        gamma: float | None = None,
        method: str | None = None,
        summary: dict | None = None,
        parent_id: str | None = None,
    ):
        W = np.array(W, dtype=float)  # own copy
        dims = list(range(code.d)) if dims is None else [int(i) for i in dims]
        if W.ndim != 3 or W.shape[1] != 2 or W.shape[0] != len(dims) or W.shape[2] != fmap.k:
            raise ValueError(
                f"W must be shaped ({len(dims)}, 2, {fmap.k}) for dims {dims[:8]}... and "
                f"k={fmap.k} features, got {W.shape}"
            )
        if len(set(dims)) != len(dims) or any(not 0 <= i < code.d for i in dims):
            raise ValueError(f"dims must be distinct dimensions in [0, {code.d}), got {dims}")
        if not np.all(np.isfinite(W)):
            raise ValueError("W holds NaN or infinite weights")
        W.setflags(write=False)
        self.fmap, self.code, self.W = fmap, code, W
        self.dims = tuple(dims)
        self.gamma = None if gamma is None else float(gamma)
        self.method = method
        self.summary = jsonable(dict(summary or {}))
        self.parent_id = parent_id
        rows = np.ascontiguousarray(W.reshape(2 * len(dims), fmap.k))  # rows i0, i1, i0, ...
        rows.setflags(write=False)
        rows_t = np.ascontiguousarray(rows.T)  # (k, 2·len(dims)), for the batch matmul
        rows_t.setflags(write=False)
        self._rows, self._rows_t = rows, rows_t
        self._id: str | None = None

    def __setattr__(self, name, value) -> None:
        if name in ("gamma", "method", "summary", "parent_id"):  # metadata: the id changes
            object.__setattr__(self, "_id", None)
            if name == "summary":
                value = jsonable(dict(value or {}))
        object.__setattr__(self, name, value)

    # ---------------------------------------------------------------- description
    @property
    def d(self) -> int:
        """Dimensions of the action code's hypercube (all of them, even for a slice)."""
        return self.code.d

    @property
    def k(self) -> int:
        return int(self.fmap.k)

    @property
    def is_full(self) -> bool:
        return self.dims == tuple(range(self.code.d))

    def __repr__(self) -> str:
        return (
            f"HPolicy(d={self.d}, dims={len(self.dims)}, k={self.k}, method={self.method!r}, "
            f"id={self.policy_id[:12]})"
        )

    @property
    def rows(self) -> np.ndarray:
        """The face weights as one read-only ``(2·len(dims), k)`` matrix, rows ``i0, i1, i0, i1,
        …`` in the order of :attr:`dims`: ``rows @ φ(s)`` is the input of :func:`face_bits`."""
        return self._rows

    # ---------------------------------------------------------------- acting
    def h_values(self, S) -> np.ndarray:
        """``H (n, len(dims), 2)``: ``H[:, i, x] = φ(s)ᵀ W[i, x]``."""
        phi = self.fmap.transform(S)
        return (phi @ self._rows_t).reshape(phi.shape[0], len(self.dims), 2)

    def decide(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Bits ``(len(dims),)`` uint8 and margins ``H_i1 − H_i0`` ``(len(dims),)`` float64 of one
        state — the single-state fast path (one ``transform_one``, one matvec) agents run on every
        control step."""
        h = self._rows @ self.fmap.transform_one(s)
        h0, h1 = h[0::2], h[1::2]
        return _rule(h1, h0), h1 - h0

    def decide_packed(self, s) -> tuple[int, list[float]]:
        """:meth:`decide` in the wire's form, ``(bits, margins)`` with bit ``k`` of the integer
        the decision for ``dims[k]`` (:func:`face_decisions`): what an agent publishes."""
        return face_decisions((self._rows @ self.fmap.transform_one(s)).tolist())

    def decide_batch(self, S) -> tuple[np.ndarray, np.ndarray]:
        """Bits ``(n, len(dims))`` uint8 and margins ``(n, len(dims))`` of states ``(n, state_dim)``
        (one feature transform, one matmul)."""
        H = self.fmap.transform(S) @ self._rows_t  # (n, 2·len(dims)): columns i0, i1, ...
        H0, H1 = H[:, 0::2], H[:, 1::2]
        return _rule(H1, H0), H1 - H0

    def margins(self, S) -> np.ndarray:
        """``H_i1(s) − H_i0(s)`` per state and held dimension, ``(n, len(dims))``."""
        return face_margins(self.fmap.transform(S) @ self._rows_t)

    def select_batch(self, S) -> np.ndarray:
        """Bits ``(n, len(dims))`` (uint8): ``bit_i = H_i1 > H_i0`` — d comparisons per state."""
        H = self.fmap.transform(S) @ self._rows_t
        return _rule(H[:, 1::2], H[:, 0::2])

    def select(self, s) -> np.ndarray:
        """Bits ``(len(dims),)`` (uint8) of one state (:meth:`decide` without the margins)."""
        h = self._rows @ self.fmap.transform_one(s)
        return _rule(h[1::2], h[0::2])

    def _require_full(self) -> None:
        if not self.is_full:
            raise ValueError(
                f"this policy holds dims {self.dims[:8]}... only; act() needs all {self.d} "
                "dimensions: use select() and let the aggregator decode the joint action"
            )

    def act(self, s) -> np.ndarray:
        """Continuous action ``(n_vars,)`` of one state, decoded through the action code."""
        self._require_full()
        return self.code.values_of(self.select(s))

    def act_batch(self, S) -> np.ndarray:
        """Continuous actions ``(n, n_vars)``."""
        self._require_full()
        return self.code.values_of(self.select_batch(S))

    def slice(self, dims: Sequence[int]) -> HPolicy:
        """A policy holding only the weights of global dimensions ``dims`` (one agent's share)."""
        dims = [int(i) for i in dims]
        missing = [i for i in dims if i not in self.dims]
        if missing:
            raise ValueError(f"dims {missing} are not held by this policy (it holds {self.dims})")
        rows = [self.dims.index(i) for i in dims]
        return HPolicy(
            self.fmap,
            self.code,
            self.W[rows],
            dims=dims,
            gamma=self.gamma,
            method=self.method,
            summary=self.summary,
            parent_id=self.parent_id or self.policy_id,
        )

    # ---------------------------------------------------------------- artifact
    def metadata(self) -> dict:
        return {
            "format": POLICY_FORMAT,
            "kind": self.ARTIFACT_KIND,
            "code": self.code.to_dict(),
            "features": self.fmap.to_dict(),
            "gamma": self.gamma,
            "method": self.method,
            "summary": self.summary,
            "dims": list(self.dims),
            "parent_id": self.parent_id,
            "W_shape": list(self.W.shape),
        }

    @property
    def policy_id(self) -> str:
        """SHA-256 (hex) of the canonical metadata and the little-endian float64 weights."""
        if self._id is None:
            self._id = content_id(self.metadata(), self.W)
        return self._id

    def to_bytes(self) -> bytes:
        """The artifact as bytes (deterministic: same policy, same bytes)."""
        return write_artifact("W", self.W, dict(self.metadata(), policy_id=self.policy_id))

    @classmethod
    def from_contents(cls, c: Contents, *, expected_id: str | None = None) -> HPolicy:
        """The H policy of an artifact read by :func:`hswarm._container.read_container`, verified
        (kind ``hpolicy``, format, content id, ``expected_id``); :class:`PolicyError` if not.
        ``HPolicy.from_bytes(data)`` / ``HPolicy.load(path)`` go through here."""
        meta = verify(c, kind=cls.ARTIFACT_KIND, formats=(POLICY_FORMAT,), array="W",
                      shape_key="W_shape", expected_id=expected_id)
        return build(c, lambda: cls(
            feature_map_from_dict(meta["features"]),
            ActionCode.from_dict(meta["code"]),
            c.weights,
            dims=meta["dims"],
            gamma=meta["gamma"],
            method=meta["method"],
            summary=meta["summary"],
            parent_id=meta["parent_id"],
        ))


# ==================================================================== baselines
class QPolicy:
    """Exhaustive Q policy: ``Q(s, a) = φ(s)ᵀ Wq[a]`` for every vertex ``a``, argmax over all."""

    def __init__(self, fmap, code: ActionCode, Wq, *, chunk: int = 1 << 16):
        Wq = np.ascontiguousarray(Wq, dtype=float)
        if Wq.shape != (code.n_actions, fmap.k):
            raise ValueError(f"Wq must be shaped ({code.n_actions}, {fmap.k}), got {Wq.shape}")
        self.fmap, self.code, self.Wq, self.chunk = fmap, code, Wq, int(chunk)

    def q_values(self, S) -> np.ndarray:
        """``Q (n, |A|)`` (materialised: small |A| only)."""
        return self.fmap.transform(S) @ self.Wq.T

    def select_vertex(self, S) -> np.ndarray:
        """Greedy vertex ``(n,)``: blockwise over actions so memory stays bounded."""
        phi = self.fmap.transform(S)
        n, A = phi.shape[0], self.code.n_actions
        step = max(1, (self.chunk * 64) // max(n, 1))
        best = np.full(n, -np.inf)
        arg = np.zeros(n, dtype=np.int64)
        for lo in range(0, A, step):  # loop over action blocks (vectorised inside)
            q = phi @ self.Wq[lo : lo + step].T
            j = q.argmax(axis=1)
            v = q[np.arange(n), j]
            better = v > best
            best[better], arg[better] = v[better], j[better] + lo
        return arg

    def select(self, s) -> np.ndarray:
        """Bits ``(d,)`` of the exhaustive argmax for one state."""
        return self.code.bits_of(int(np.argmax(self.Wq @ self.fmap.transform_one(s))))

    def select_batch(self, S) -> np.ndarray:
        return self.code.bits_of(self.select_vertex(S))


class VModelPolicy:
    """Model-based V policy: argmax over all actions of ``r + γ V(s')`` with
    ``(s', r) = model(S, U)`` vectorised over rows (S states, U continuous actions)."""

    def __init__(
        self,
        fmap,
        code: ActionCode,
        w,
        model: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
        gamma: float,
        *,
        chunk: int = 1 << 16,
    ):
        w = np.asarray(w, dtype=float)
        if w.shape != (fmap.k,):
            raise ValueError(f"w must be shaped ({fmap.k},), got {w.shape}")
        self.fmap, self.code, self.w, self.model = fmap, code, w, model
        self.gamma, self.chunk = float(gamma), int(chunk)
        self.U = code.all_values()  # (|A|, n_vars), every vertex's continuous action

    def _scores(self, S, U) -> np.ndarray:
        S2, r = self.model(S, U)
        return np.asarray(r, dtype=float) + self.gamma * (self.fmap.transform(S2) @ self.w)

    def _best_of(self, s: np.ndarray) -> int:
        """Greedy vertex of one state ``(1, state_dim)``, action blocks of ``chunk``."""
        A, best, arg = self.code.n_actions, -np.inf, 0
        for lo in range(0, A, self.chunk):  # loop over action blocks (vectorised inside)
            U = self.U[lo : lo + self.chunk]
            q = self._scores(np.broadcast_to(s, (U.shape[0], s.shape[1])), U)
            j = int(q.argmax())
            if q[j] > best:
                best, arg = q[j], lo + j
        return arg

    def select_vertex(self, S) -> np.ndarray:
        """Greedy vertex ``(n,)`` of states ``(n, state_dim)``."""
        S = np.asarray(S, dtype=float)
        S = S.reshape(-1, S.shape[-1]) if S.ndim > 1 else S.reshape(1, -1)
        A = self.code.n_actions
        out = np.empty(S.shape[0], dtype=np.int64)
        if A > self.chunk:
            for i in range(S.shape[0]):
                out[i] = self._best_of(S[i : i + 1])
            return out
        step = max(1, self.chunk // A)  # states per block, all actions of each
        for lo in range(0, S.shape[0], step):  # loop over state blocks (vectorised inside)
            blk = S[lo : lo + step]
            m = blk.shape[0]
            Srep = np.repeat(blk, A, axis=0)
            Urep = np.tile(self.U, (m, 1))
            out[lo : lo + m] = self._scores(Srep, Urep).reshape(m, A).argmax(axis=1)
        return out

    def select(self, s) -> np.ndarray:
        """Bits ``(d,)`` of the model-based argmax for one state."""
        return self.code.bits_of(self._best_of(np.asarray(s, dtype=float).reshape(1, -1)))

    def select_batch(self, S) -> np.ndarray:
        return self.code.bits_of(self.select_vertex(S))
