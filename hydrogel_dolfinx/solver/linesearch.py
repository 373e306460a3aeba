"""The energy's minimum along a Newton step that an item cut (pure Python).

Where the collision-free step of a barrier cuts a Newton step, the cut step ends just short of
a collision, where the barrier energy is huge: a backtracking line search then falls to its
cubic model's lower bound, 0.1 of the step, and the next iteration starts far from the
contact it is heading for (``benchmarks/newton_trace.py``). The energy along the cut step is
instead minimised here by golden-section search on ``[0, 1]``, where +∞ (a state outside the
model) is simply a high value.
"""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ["golden_minimum"]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def golden_minimum(f: Callable[[float], float], reductions: int) -> tuple[float, float]:
    """``(t, f(t))``, the lowest value of ``f`` seen on ``(0, 1]`` by ``reductions``
    golden-section reductions of ``[0, 1]`` (the bracket shrinks to 0.618^reductions) and
    ``t = 1``; ``reductions + 2`` evaluations. For ``f`` unimodal on ``[0, 1]`` the minimum
    lies within the final bracket; otherwise ``t`` is still the best point seen."""
    if reductions < 1:
        raise ValueError(f"reductions must be >= 1, got {reductions}")
    seen: dict[float, float] = {}

    def value(t: float) -> float:
        if t not in seen:
            seen[t] = f(t)
        return seen[t]

    a, b = 0.0, 1.0
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    for _ in range(reductions):
        if value(c) <= value(d):
            b, d = d, c
            c = b - _GOLDEN * (b - a)
        else:
            a, c = c, d
            d = a + _GOLDEN * (b - a)
    value(1.0)
    t = min(seen, key=seen.__getitem__)
    return t, seen[t]
