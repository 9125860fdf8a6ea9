"""Action codes: the embedding of a discretised action space on the vertices of a d-cube.

Paper §4 puts the 2^d actions on the vertices of a d-dimensional hypercube; §4.4 maps finely
discretised continuous action variables onto it bit by bit, preferably with Gray codes so that a
unit change of level is a one-bit change; footnote 1 lets several vertices share one action when
the number of actions is not a power of two; §4.5 adds redundant dimensions (error-correcting
bits) so that neighbouring vertices decode to the same action.

Conventions (used everywhere in hswarm, the wire protocol included):

* An :class:`ActionCode` is a list of action *variables*, each owning ``bits * repeat``
  consecutive hypercube dimensions; the variables are concatenated in order, so ``d`` is the sum.
* Inside a variable, the first dimension holds the most significant bit of the code word.
* A *vertex* is an integer in ``[0, 2^d)`` whose binary expansion, most significant bit first,
  is the bit vector: ``vertex = sum_i bits[i] * 2^(d-1-i)``.  Vertex order is therefore the
  lexicographic order of the bit vectors, which makes the tree family of Pazis & Lagoudakis
  (2011) a family of contiguous vertex ranges.
* A variable with ``levels`` equally spaced values on ``[lo, hi]`` (both ends included; default
  ``2^bits``) maps code rank ``m`` to level ``min(m, levels - 1)``: surplus code words decode to
  the top level, so every vertex decodes to a valid action (footnote 1).
* ``repeat = k`` (odd) is the simplest redundant code of §4.5: each code bit is stored in ``k``
  dimensions and decoded by majority vote, so up to ``(k-1)/2`` wrong copies per bit are corrected.
* *Wide* codes (``d > 62``, e.g. the chain's 8 bits per actuator, 2^128 actions at 16 actuators):
  the bits and levels work as for any code (every decoding path goes bits → words → levels per
  variable and never forms a vertex), but a vertex index no longer fits an int64.  There
  :meth:`ActionCode.vertex_of` returns exact Python integers (a numpy ``object`` array) and
  :meth:`ActionCode.bits_of` takes them back; nothing tabulates or enumerates the 2^d vertices
  (:meth:`ActionCode.all_values` refuses above d = 24).  Codes with ``d <= 62`` are unchanged.

Everything is vectorised over leading batch axes.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

CODES = ("binary", "gray")
NARROW_D = 62  # the largest d whose vertex index fits an int64
MAX_D = 4096  # the largest d accepted (a wide code: vertices as Python integers)


def gray_encode(m: np.ndarray) -> np.ndarray:
    """Reflected binary Gray code of the integer ``m`` (Gray 1953): ``g = m xor (m >> 1)``."""
    m = np.asarray(m, dtype=np.int64)
    return m ^ (m >> 1)


def gray_decode(g: np.ndarray, bits: int) -> np.ndarray:
    """Inverse of :func:`gray_encode` for words of ``bits`` bits (prefix xor of the shifts)."""
    m = np.asarray(g, dtype=np.int64).copy()
    shift = 1
    while shift < bits:
        m ^= m >> shift
        shift *= 2
    return m


@dataclass(frozen=True)
class Variable:
    """One action variable: ``levels`` equally spaced values on ``[lo, hi]`` in ``bits`` bits."""

    lo: float
    hi: float
    bits: int
    code: str = "gray"
    levels: int | None = None
    repeat: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", float(self.lo))
        object.__setattr__(self, "hi", float(self.hi))
        if not (np.isfinite(self.lo) and np.isfinite(self.hi)) or not self.hi > self.lo:
            raise ValueError(
                f"action variable range [{self.lo}, {self.hi}] is invalid: need finite lo < hi"
            )
        if int(self.bits) != self.bits or not 1 <= self.bits <= 30:
            raise ValueError(f"bits={self.bits!r} is invalid: need an integer in 1..30")
        if self.code not in CODES:
            raise ValueError(f"code={self.code!r} is unknown: use one of {CODES}")
        n = self.n_levels
        if not 2 <= n <= 2**self.bits:
            raise ValueError(
                f"levels={self.levels!r} is invalid for bits={self.bits}: need 2..{2**self.bits}"
            )
        if int(self.repeat) != self.repeat or self.repeat < 1 or self.repeat % 2 == 0:
            raise ValueError(
                f"repeat={self.repeat!r} is invalid: need an odd integer >= 1 (majority vote)"
            )
        object.__setattr__(self, "levels", n)  # normalised so equal variables compare equal

    @property
    def n_levels(self) -> int:
        """Number of distinct action values of this variable."""
        return int(self.levels) if self.levels is not None else 2 ** int(self.bits)

    @property
    def dims(self) -> int:
        """Hypercube dimensions this variable occupies (``bits * repeat``)."""
        return int(self.bits) * int(self.repeat)

    @property
    def grid(self) -> np.ndarray:
        """The level values, ``lo`` to ``hi`` inclusive."""
        return np.linspace(self.lo, self.hi, self.n_levels)

    def to_dict(self) -> dict:
        """Plain-JSON description (what policy files store)."""
        return {
            "lo": float(self.lo),
            "hi": float(self.hi),
            "bits": int(self.bits),
            "code": self.code,
            "levels": self.n_levels,
            "repeat": int(self.repeat),
        }


VariableSpec = Variable | Sequence | dict


def _as_variable(spec: VariableSpec) -> Variable:
    if isinstance(spec, Variable):
        return spec
    if isinstance(spec, dict):
        return Variable(**spec)
    spec = tuple(spec)
    if not 3 <= len(spec) <= 6:
        raise ValueError(
            f"action variable {spec!r} is invalid: give (lo, hi, bits[, code[, levels[, repeat]]])"
        )
    return Variable(*spec)


class ActionCode:
    """Embedding of one or more discretised action variables on the vertices of a d-cube.

    >>> code = ActionCode([(-2, 2, 8, "gray"), (-0.02, 0.02, 8, "gray")])  # the bicycle
    >>> code.d, code.n_actions
    (16, 65536)
    """

    def __init__(self, variables: Iterable[VariableSpec]):
        self.variables: tuple[Variable, ...] = tuple(_as_variable(v) for v in variables)
        if not self.variables:
            raise ValueError("an ActionCode needs at least one action variable")
        sizes = [v.dims for v in self.variables]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.d = int(self.offsets[-1])
        if self.d > MAX_D:
            raise ValueError(f"d={self.d} dimensions: at most {MAX_D} are supported")
        # int64 vertex weights for narrow codes; wide codes (d > 62) use Python integers
        self._weights = (None if self.wide else
                         (1 << np.arange(self.d - 1, -1, -1, dtype=np.int64)).astype(np.int64))

    # ---------------------------------------------------------------- description
    @property
    def wide(self) -> bool:
        """Whether a vertex index exceeds int64 (``d > 62``): vertices are Python integers."""
        return self.d > NARROW_D

    @property
    def n_actions(self) -> int:
        """Number of hypercube vertices, ``2^d``."""
        return 1 << self.d

    @property
    def n_vars(self) -> int:
        """Number of action variables (length of a continuous action vector)."""
        return len(self.variables)

    @property
    def low(self) -> np.ndarray:
        return np.array([v.lo for v in self.variables], dtype=float)

    @property
    def high(self) -> np.ndarray:
        return np.array([v.hi for v in self.variables], dtype=float)

    def var_dims(self, j: int) -> range:
        """The hypercube dimensions owned by variable ``j``."""
        return range(int(self.offsets[j]), int(self.offsets[j + 1]))

    def to_dict(self) -> dict:
        return {"variables": [v.to_dict() for v in self.variables]}

    @classmethod
    def from_dict(cls, data: dict) -> ActionCode:
        try:
            return cls([Variable(**v) for v in data["variables"]])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not an ActionCode description ({exc}): {data!r}") from None

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ActionCode) and self.variables == other.variables

    def __hash__(self) -> int:
        return hash(self.variables)

    def __repr__(self) -> str:
        parts = ", ".join(
            f"({v.lo:g}, {v.hi:g}, {v.bits}, {v.code!r}"
            + (f", levels={v.n_levels}" if v.n_levels != 2**v.bits else "")
            + (f", repeat={v.repeat}" if v.repeat != 1 else "")
            + ")"
            for v in self.variables
        )
        return f"ActionCode([{parts}])  # d={self.d}"

    # ---------------------------------------------------------------- vertex <-> bits
    def bits_of(self, vertex) -> np.ndarray:
        """Bit vectors ``(..., d)`` (uint8) of vertex indices ``(...)``; dim 0 is the top bit."""
        if self.wide:
            return self._wide_bits_of(vertex)
        v = np.asarray(vertex, dtype=np.int64)
        if v.size and (v.min() < 0 or v.max() >= self.n_actions):
            raise ValueError(f"vertex index out of range [0, {self.n_actions}) for d={self.d}")
        shifts = np.arange(self.d - 1, -1, -1, dtype=np.int64)
        return ((v[..., None] >> shifts) & 1).astype(np.uint8)

    def vertex_of(self, bits) -> np.ndarray:
        """Vertex indices ``(...)`` of bit vectors ``(..., d)`` (wide codes: Python integers in
        an ``object`` array)."""
        b = self._check_bits(bits)
        if self.wide:
            return self._wide_vertex_of(b)
        return b.astype(np.int64) @ self._weights

    # wide codes: the vertex in 31-bit chunks (int64 arithmetic), joined as Python integers
    _CHUNK = 31

    def _wide_vertex_of(self, b: np.ndarray) -> np.ndarray:
        d, c = self.d, self._CHUNK
        out = np.zeros(b.shape[:-1], dtype=object)
        for lo in range(0, d, c):  # chunk [lo, hi) holds bits d-1-lo .. d-hi of the vertex
            hi = min(lo + c, d)
            w = 1 << np.arange(hi - lo - 1, -1, -1, dtype=np.int64)
            part = (b[..., lo:hi].astype(np.int64) @ w).astype(object)
            out = out * (1 << (hi - lo)) + part
        out = np.asarray(out, dtype=object)
        return out if out.ndim else out.item()

    def _wide_bits_of(self, vertex) -> np.ndarray:
        v = np.asarray(vertex, dtype=object)
        flat = v.reshape(-1)
        if flat.size and any(not isinstance(x, int | np.integer) or not 0 <= int(x) < (
                1 << self.d) for x in flat):
            raise ValueError(f"vertex index out of range [0, 2^{self.d}) for d={self.d}")
        d, c = self.d, self._CHUNK
        out = np.empty(v.shape + (d,), dtype=np.uint8)
        for lo in range(0, d, c):
            hi = min(lo + c, d)
            mask = (1 << (hi - lo)) - 1
            part = np.array([(int(x) >> (d - hi)) & mask for x in flat], dtype=np.int64)
            shifts = np.arange(hi - lo - 1, -1, -1, dtype=np.int64)
            out[..., lo:hi] = ((part[:, None] >> shifts) & 1).reshape(v.shape + (hi - lo,))
        return out

    def random_bits(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` uniformly random bit vectors ``(n, d)`` uint8 (uniform over the vertices)."""
        return rng.integers(0, 2, size=(int(n), self.d), dtype=np.uint8)

    def _check_bits(self, bits) -> np.ndarray:
        b = np.asarray(bits)
        if b.shape[-1:] != (self.d,):
            raise ValueError(f"bit vectors must have last axis of length d={self.d}, got {b.shape}")
        if b.size and not np.all((b == 0) | (b == 1)):
            raise ValueError("bit vectors must hold only 0 and 1")
        return b.astype(np.uint8)

    # ---------------------------------------------------------------- bits <-> levels
    def words_of(self, bits) -> np.ndarray:
        """Code words ``(..., n_vars)`` of each variable, after majority decoding of repeats."""
        b = self._check_bits(bits)
        out = np.empty(b.shape[:-1] + (self.n_vars,), dtype=np.int64)
        for j, var in enumerate(self.variables):  # loop over variables, not samples
            vb = b[..., self.offsets[j] : self.offsets[j + 1]].astype(np.int64)
            if var.repeat > 1:  # §4.5 redundancy: majority vote over the copies of each bit
                vb = vb.reshape(vb.shape[:-1] + (var.repeat, var.bits)).sum(-2)
                vb = (2 * vb > var.repeat).astype(np.int64)
            w = 1 << np.arange(var.bits - 1, -1, -1, dtype=np.int64)
            out[..., j] = vb @ w
        return out

    def levels_of(self, bits) -> np.ndarray:
        """Level indices ``(..., n_vars)`` in ``[0, levels)`` decoded from bit vectors."""
        words = self.words_of(bits)
        out = np.empty_like(words)
        for j, var in enumerate(self.variables):
            rank = gray_decode(words[..., j], var.bits) if var.code == "gray" else words[..., j]
            out[..., j] = np.minimum(rank, var.n_levels - 1)  # footnote 1: surplus -> top level
        return out

    def values_of(self, bits) -> np.ndarray:
        """Continuous action vectors ``(..., n_vars)`` decoded from bit vectors."""
        lv = self.levels_of(bits)
        lo, hi = self.low, self.high
        n = np.array([v.n_levels for v in self.variables], dtype=float)
        return lo + lv * (hi - lo) / (n - 1)

    def bits_of_levels(self, levels) -> np.ndarray:
        """Bit vectors ``(..., d)`` of level indices ``(..., n_vars)`` (canonical vertex)."""
        lv = np.asarray(levels, dtype=np.int64)
        if lv.shape[-1:] != (self.n_vars,):
            raise ValueError(f"levels must have last axis n_vars={self.n_vars}, got {lv.shape}")
        parts = []
        for j, var in enumerate(self.variables):
            m = lv[..., j]
            if m.size and (m.min() < 0 or m.max() >= var.n_levels):
                raise ValueError(f"level of variable {j} out of range [0, {var.n_levels})")
            word = gray_encode(m) if var.code == "gray" else m
            shifts = np.arange(var.bits - 1, -1, -1, dtype=np.int64)
            vb = ((word[..., None] >> shifts) & 1).astype(np.uint8)
            if var.repeat > 1:
                vb = np.concatenate([vb] * var.repeat, axis=-1)
            parts.append(vb)
        return np.concatenate(parts, axis=-1)

    def levels_of_values(self, u) -> np.ndarray:
        """Nearest level indices ``(..., n_vars)`` of continuous actions (clipped to range)."""
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (self.n_vars,):
            raise ValueError(f"actions must have last axis n_vars={self.n_vars}, got {u.shape}")
        lo, hi = self.low, self.high
        n = np.array([v.n_levels for v in self.variables])
        lv = np.rint((np.clip(u, lo, hi) - lo) / (hi - lo) * (n - 1)).astype(np.int64)
        return np.clip(lv, 0, n - 1)

    def vertex_of_values(self, u) -> np.ndarray:
        """Vertex indices of the nearest levels to continuous actions ``(..., n_vars)``."""
        return self.vertex_of(self.bits_of_levels(self.levels_of_values(u)))

    def all_values(self) -> np.ndarray:
        """Table ``(n_actions, n_vars)`` of the action decoded at every vertex."""
        if self.d > 24:
            raise ValueError(f"refusing to tabulate 2^{self.d} vertices (d > 24)")
        return self.values_of(self.bits_of(np.arange(self.n_actions)))
