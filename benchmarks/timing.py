"""The timing the benchmarks share: the best of a few runs (the least disturbed by load)."""

from __future__ import annotations

import math
import time

__all__ = ["best_of", "best_time"]


def best_of(fn, repeat: int):
    """``(seconds, result)``: the shortest of ``repeat`` calls of ``fn()`` and the last
    call's result."""
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def best_time(fn, repeat: int) -> float:
    """The shortest of ``repeat`` calls of ``fn()``, in seconds."""
    return best_of(fn, repeat)[0]
