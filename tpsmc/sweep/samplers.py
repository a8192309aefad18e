"""Design-of-experiments samplers of a parameter study (pure functions).

Two layers:

* unit samplers give points in the unit hypercube ``[0, 1)^d``:
  :func:`uniform_unit` (independent uniform, numpy's PCG64 seeded; any rows of it by
  :func:`uniform_unit_rows`) and :func:`latin_hypercube_unit` (the algorithm of
  ``scipy.stats.qmc.LatinHypercube``, seeded: each of the ``n`` equal strata of every
  coordinate holds exactly one point);
* :func:`grid_points` (Cartesian product, last axis fastest) and
  :func:`zip_points` (explicit lists of equal length) combine value lists.

:func:`scale_unit` maps a unit coordinate to a parameter's range (linear,
logarithmic, integer or a choice from a list) so that the strata of a Latin
hypercube map to equal-probability strata of the parameter.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = [
    "uniform_unit", "uniform_unit_rows", "latin_hypercube_unit", "grid_points", "zip_points",
    "scale_unit",
]


def _check_n_d(n, d):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n (number of samples) must be an integer >= 1, got {n!r}")
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1:
        raise ValueError(f"d (number of parameters) must be an integer >= 1, got {d!r}")


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")


def uniform_unit(n: int, d: int, seed: int) -> np.ndarray:
    """``n`` independent uniform points in ``[0, 1)^d``, reproducible from ``seed``.

    Returns
    -------
    ndarray, shape (n, d)
    """
    _check_n_d(n, d)
    _check_seed(seed)
    return np.random.default_rng(int(seed)).random((int(n), int(d)))


def uniform_unit_rows(start: int, stop: int, d: int, seed: int) -> np.ndarray:
    """Rows ``start..stop-1`` of :func:`uniform_unit` ``(n, d, seed)`` for any ``n >= stop``,
    without drawing the rows before them: the generator (PCG64) is advanced to the first
    draw of row ``start`` (each float consumes one 64-bit draw, rows in C order).

    Returns
    -------
    ndarray, shape (stop - start, d)
    """
    _check_n_d(max(1, stop - start), d)
    _check_seed(seed)
    bg = np.random.PCG64(int(seed))
    bg.advance(int(start) * int(d))
    return np.random.Generator(bg).random((int(stop) - int(start), int(d)))


def latin_hypercube_unit(n: int, d: int, seed: int) -> np.ndarray:
    """A Latin hypercube of ``n`` points in ``[0, 1)^d``, reproducible from ``seed``.

    Every coordinate has exactly one point in each stratum ``[j/n, (j+1)/n)``: the
    scrambled LHS of ``scipy.stats.qmc.LatinHypercube(d, rng=default_rng(seed))``, the same
    numbers (the tests compare), computed here so that a study does not import
    ``scipy.stats`` (about half a second) before its first run.

    Returns
    -------
    ndarray, shape (n, d)
    """
    _check_n_d(n, d)
    _check_seed(seed)
    n, d = int(n), int(d)
    # scipy's engine owns the first child of the seed's SeedSequence (_rng_spawn)
    child = np.random.SeedSequence(int(seed)).spawn(1)[0]
    rng = np.random.Generator(np.random.PCG64(child))
    jitter = rng.uniform(size=(n, d))
    perms = np.tile(np.arange(1, n + 1), (d, 1))
    for i in range(d):
        rng.shuffle(perms[i, :])
    return (perms.T - jitter) / n


def grid_points(axes) -> list[tuple]:
    """Cartesian product of the value lists ``axes`` (C order: the last axis varies fastest)."""
    axes = [list(a) for a in axes]
    for i, a in enumerate(axes):
        if not a:
            raise ValueError(f"grid axis {i} is empty")
    return list(itertools.product(*axes))


def zip_points(columns) -> list[tuple]:
    """Explicit points: the ``j``-th point takes the ``j``-th value of every list."""
    columns = [list(c) for c in columns]
    lengths = {len(c) for c in columns}
    if len(lengths) != 1:
        raise ValueError(f"the value lists of a 'list' study must have equal lengths, "
                         f"got lengths {[len(c) for c in columns]}")
    if lengths == {0}:
        raise ValueError("the value lists of a 'list' study are empty")
    return list(zip(*columns))


def typed_values(values) -> np.ndarray:
    """``values`` as an array that keeps their Python types: int64 when all are ints
    (within 64 bits), float64 when all are floats, else an object array."""
    values = list(values)
    if all(type(v) is int for v in values) and all(-2**63 <= v < 2**63 for v in values):
        return np.array(values, dtype=np.int64)
    if all(type(v) is float for v in values):
        return np.array(values, dtype=np.float64)
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out


def scale_unit_array(u, *, low=None, high=None, scale: str = "linear", integer: bool = False,
                     values=None) -> np.ndarray:
    """:func:`scale_unit` as an array (int64 for integers, float64 for reals, the
    :func:`typed_values` of ``values``): the same values."""
    u = np.asarray(u, dtype=float).reshape(-1)
    if np.any((u < 0.0) | (u >= 1.0)):
        raise ValueError("unit coordinates must lie in [0, 1)")
    if values is not None:
        values = list(values)
        if not values:
            raise ValueError("values must not be empty")
        idx = np.minimum((u * len(values)).astype(int), len(values) - 1)
        return typed_values(values)[idx]
    if low is None or high is None:
        raise ValueError("low and high are required unless values are given")
    if integer:
        if int(low) != low or int(high) != high or high < low:
            raise ValueError(f"integer range needs integers low <= high, got low = {low!r}, "
                             f"high = {high!r}")
        span = int(high) - int(low) + 1
        if max(abs(int(low)), abs(int(high))) < 2**53:
            return int(low) + np.minimum((u * span).astype(np.int64), span - 1)
        out = np.empty(len(u), dtype=object)  # beyond the exact doubles: Python integers
        out[:] = [int(low) + min(int(v * span), span - 1) for v in u]
        return out
    if not (math.isfinite(low) and math.isfinite(high) and high > low):
        raise ValueError(f"range needs finite low < high, got low = {low!r}, high = {high!r}")
    if scale == "linear":
        return low + u * (high - low)
    if scale == "log":
        if low <= 0.0:
            raise ValueError(f"scale 'log' needs low > 0, got low = {low!r}")
        a, b = math.log(low), math.log(high)
        return np.exp(a + u * (b - a))
    raise ValueError(f"scale = {scale!r} is not allowed; allowed: 'linear', 'log'")


def scale_unit(u, *, low=None, high=None, scale: str = "linear", integer: bool = False,
               values=None) -> list:
    """Map unit coordinates ``u`` in ``[0, 1)`` to parameter values.

    Parameters
    ----------
    u : 1-D array_like
        Unit coordinates.
    low, high : float
        Range; ``high > low`` (``high >= low`` for integers).
    scale : {"linear", "log"}
        ``log`` maps uniformly in ``log(value)`` (requires ``low > 0``).
    integer : bool
        Integers ``low..high`` inclusive, each with probability ``1/(high-low+1)``.
    values : sequence, optional
        Choose from these values instead (equal probability each); then
        ``low``, ``high``, ``scale``, ``integer`` must not be given.

    Returns
    -------
    list of float or int
        Equal strata of ``u`` map to equal-probability strata of the value.
    """
    return scale_unit_array(u, low=low, high=high, scale=scale, integer=integer,
                            values=values).tolist()
