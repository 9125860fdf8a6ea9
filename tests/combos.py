"""A pairwise covering array: every pair of values of every two factors in at least one row.

Greedy, in the manner of AETG (Cohen et al., 1997): each new row starts from an uncovered pair
and fills the other factors one at a time with the value that covers the most uncovered pairs;
rows that break a constraint are never built, and pairs no valid row can hold are returned
apart (they are the combinations the runtime must refuse).  Deterministic for a given seed.
``tests/test_matrix.py`` checks the coverage of what it runs.
"""

from __future__ import annotations

import itertools
import random
from collections.abc import Callable, Mapping, Sequence

Row = dict[str, object]


def all_pairs(factors: Mapping[str, Sequence]) -> set[tuple[str, object, str, object]]:
    """Every ``(f, a, g, b)`` with factor ``f`` before ``g`` (in the mapping's order)."""
    names = list(factors)
    return {(f, a, g, b) for i, f in enumerate(names) for g in names[i + 1:]
            for a in factors[f] for b in factors[g]}


def pairs_of(row: Row, names: Sequence[str]) -> set[tuple[str, object, str, object]]:
    return {(f, row[f], g, row[g]) for i, f in enumerate(names) for g in names[i + 1:]
            if f in row and g in row}


def covering_array(factors: Mapping[str, Sequence], allowed: Callable[[Row], bool],
                   seed: int = 0, tries: int = 30) -> tuple[list[Row], set]:
    """``(rows, impossible pairs)``: valid rows (``allowed(row)``, also called on partial rows,
    which must say False only when no completion can be valid) covering every pair that any
    valid row can hold."""
    names = list(factors)
    rng = random.Random(seed)
    uncovered = all_pairs(factors)
    impossible = set()
    for p in sorted(uncovered, key=repr):  # a pair no valid full row holds
        f, a, g, b = p
        rest = [n for n in names if n not in (f, g)]
        if not any(allowed({f: a, g: b, **dict(zip(rest, vals, strict=True))})
                   for vals in itertools.product(*(factors[n] for n in rest))):
            impossible.add(p)
    uncovered -= impossible
    rows: list[Row] = []
    while uncovered:
        best, gain = None, -1
        for _ in range(tries):
            f, a, g, b = rng.choice(sorted(uncovered, key=repr))
            row: Row = {f: a, g: b}
            order = [n for n in names if n not in row]
            rng.shuffle(order)
            ok = True
            for n in order:
                scored = []
                for v in factors[n]:
                    cand = {**row, n: v}
                    if allowed(cand):
                        scored.append((len(pairs_of(cand, names) & uncovered), rng.random(), v))
                if not scored:
                    ok = False
                    break
                row[n] = max(scored)[2]
            if ok and allowed(row):
                got = len(pairs_of(row, names) & uncovered)
                if got > gain:
                    best, gain = {n: row[n] for n in names}, got
        if best is None or gain <= 0:
            raise RuntimeError(f"no valid row covers any of {len(uncovered)} pairs")
        rows.append(best)
        uncovered -= pairs_of(best, names)
    return rows, impossible
