"""Batches of (s, a, r, s', done) transition samples (paper §2.3).

The action is stored as a hypercube vertex index of an :class:`~hswarm.codes.ActionCode`
(``0 <= a < 2^d``): int64, or for a wide code (``d > 62``) exact Python integers in an
``object`` array (saved as decimal strings).  ``done[i]`` marks a terminal transition: the ALPs
do not bootstrap from ``s2[i]``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SAMPLES_FORMAT = 1


@dataclass(frozen=True)
class Samples:
    """Validated arrays ``s (n, k)``, ``a (n,)``, ``r (n,)``, ``s2 (n, k)``, ``done (n,)``."""

    s: np.ndarray
    a: np.ndarray
    r: np.ndarray
    s2: np.ndarray
    done: np.ndarray
    n_actions: int | None = None

    def __post_init__(self) -> None:
        s = np.asarray(self.s, dtype=float)
        s2 = np.asarray(self.s2, dtype=float)
        if s.ndim == 1:
            s = s[:, None]
        if s2.ndim == 1:
            s2 = s2[:, None]
        a = np.asarray(self.a)
        r = np.asarray(self.r, dtype=float).ravel()
        done = np.asarray(self.done).ravel()
        n = s.shape[0]
        if s.ndim != 2:
            raise ValueError(f"s must be shaped (n, state_dim), got {s.shape}")
        if s2.shape != s.shape:
            raise ValueError(f"s2 must have the shape of s {s.shape}, got {s2.shape}")
        for name, arr in (("a", a), ("r", r), ("done", done)):
            if arr.shape != (n,):
                raise ValueError(f"{name} must be shaped ({n},) like s, got {arr.shape}")
        if a.dtype == np.uint64 and a.size and a.max() > np.iinfo(np.int64).max:
            a = a.astype(object)  # d = 64 vertices above 2^63 (np.asarray of Python ints)
        if a.dtype == object or a.dtype.kind == "U":  # a wide code's vertices: Python integers
            try:
                a = np.array([int(x) for x in a], dtype=object).reshape(a.shape)
            except (TypeError, ValueError):
                raise ValueError("a must hold integer vertex indices") from None
            if a.size and max(a) <= np.iinfo(np.int64).max:
                a = a.astype(np.int64)
        else:
            if not np.issubdtype(a.dtype, np.integer):
                if a.size and not np.all(np.asarray(a, dtype=float) == np.rint(a)):
                    raise ValueError("a must hold integer vertex indices")
            a = a.astype(np.int64)
        if done.dtype != bool:
            if done.size and not np.all((done == 0) | (done == 1)):
                raise ValueError("done must hold booleans (or 0/1)")
            done = done.astype(bool)
        for name, arr in (("s", s), ("r", r), ("s2", s2)):
            if not np.all(np.isfinite(arr)):
                bad = int(np.argmax(~np.isfinite(arr).reshape(n, -1).all(1)))
                raise ValueError(f"{name} holds NaN or infinite values (first at sample {bad})")
        if a.size and a.min() < 0:
            raise ValueError(f"a holds a negative vertex index ({int(a.min())})")
        if self.n_actions is not None and a.size and a.max() >= self.n_actions:
            raise ValueError(
                f"a holds vertex {int(a.max())} but the code has only {self.n_actions} vertices"
            )
        for name, arr in (("s", s), ("a", a), ("r", r), ("s2", s2), ("done", done)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(self.s.shape[0])

    @property
    def state_dim(self) -> int:
        return int(self.s.shape[1])

    def subset(self, idx) -> Samples:
        """The samples at ``idx`` (index array or boolean mask)."""
        return Samples(
            self.s[idx], self.a[idx], self.r[idx], self.s2[idx], self.done[idx], self.n_actions
        )

    @staticmethod
    def concatenate(parts: Iterable[Samples]) -> Samples:
        """One batch holding every sample of ``parts`` in order."""
        parts = list(parts)
        if not parts:
            raise ValueError("nothing to concatenate")
        dims = {p.state_dim for p in parts}
        if len(dims) != 1:
            raise ValueError(f"cannot concatenate samples of state dims {sorted(dims)}")
        na = {p.n_actions for p in parts} - {None}
        if len(na) > 1:
            raise ValueError(f"cannot concatenate samples of codes with {sorted(na)} actions")
        return Samples(
            np.concatenate([p.s for p in parts]),
            np.concatenate([p.a for p in parts]),
            np.concatenate([p.r for p in parts]),
            np.concatenate([p.s2 for p in parts]),
            np.concatenate([p.done for p in parts]),
            na.pop() if na else None,
        )

    def __add__(self, other: Samples) -> Samples:
        return Samples.concatenate([self, other])

    def save(self, path: str | Path) -> Path:
        """Write to ``path`` (``.npz``)."""
        path = Path(path)
        np.savez_compressed(
            path,
            format=SAMPLES_FORMAT,
            s=self.s,
            a=self.a.astype(str) if self.a.dtype == object else self.a,
            r=self.r,
            s2=self.s2,
            done=self.done,
            n_actions=(-1 if self.n_actions is None else self.n_actions
                       if self.n_actions < 2**63 else str(self.n_actions)),
        )
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path: str | Path) -> Samples:
        """Read a file written by :meth:`save`; a foreign or corrupt file is a ``ValueError``."""
        try:
            with np.load(path, allow_pickle=False) as z:
                if not hasattr(z, "files"):  # a plain .npy array, not an archive
                    raise KeyError("one array, no 'format'")
                fmt = int(z["format"])
                na = int(str(z["n_actions"]))
                arrays = [z[k] for k in ("s", "a", "r", "s2", "done")]
        except (KeyError, OSError, EOFError, ValueError) as exc:  # ValueError: pickled/garbage
            raise ValueError(f"{path}: not an hswarm samples file ({exc})") from None
        if fmt != SAMPLES_FORMAT:
            raise ValueError(
                f"{path}: samples format {fmt} is not supported (this hswarm reads "
                f"format {SAMPLES_FORMAT}); re-create the samples with this version"
            )
        return cls(*arrays, None if na < 0 else na)
