"""The run-time part of a TP model: weighting functions, vertex systems, interpolation.

A :class:`TPModel` is what :func:`tpsmc.design.tp.tp_transform` returns and what the
controller uses at run time: the sampled weighting functions of every parameter,
the vertex systems (the core tensor), the weights at a point by linear
interpolation (:meth:`TPModel.vertex_weights`, pure Python, a few microseconds
for one parameter) and the JSON form (:meth:`TPModel.to_dict` /
:meth:`TPModel.from_dict`).

This module imports numpy and :mod:`tpsmc.runtime.errors` only: the controller FMU
bundles it instead of the transformation (:mod:`tpsmc.design.tp`, which needs scipy),
so an FMU runs where only numpy is installed.  Nothing here imports
:mod:`tpsmc.design.tp`; the approximation error of a model is
:func:`tpsmc.design.tp.tp_error`.

Conventions
-----------
Vertex order
    Vertex ``(i1, ..., iN)`` has linear index ``np.ravel_multi_index((i1, ..., iN),
    (I1, ..., IN))``: C order, the last parameter's index varies fastest.
    :meth:`TPModel.vertices`, :meth:`TPModel.vertex_matrices` and
    :meth:`TPModel.vertex_weights` all use it.
Weights between grid points
    Linear interpolation of the sampled functions (keeps SN and NN); outside the
    domain an error, or a clamp on request (``outside="clamp"``).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from .checks import is_int
from .errors import DimensionError, DomainError

__all__ = ["HULLS", "TPModel", "WeightTable", "make_grid"]

HULLS = ("snnn", "cno", "ino", "irno", "close", "box")
"""Hull types a model can carry (the ``hull`` argument of :func:`tpsmc.design.tp.tp_transform`)."""

_FORMAT = "tpsmc.TPModel"
_FORMAT_VERSION = 1
# clamp without complaint when p is within this many ulps of a domain end
_END_ULPS = 8


# ---------------------------------------------------------------------------
# argument checking
# ---------------------------------------------------------------------------
def check_domain(domain) -> tuple[tuple[float, float], ...]:
    try:
        arr = np.asarray(domain, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DimensionError(
            f"domain must be a sequence of N (low, high) pairs, got {domain!r}") from exc
    if arr.ndim == 1 and arr.shape == (2,):
        raise DimensionError(
            f"domain must be a sequence of N (low, high) pairs, got {domain!r}; "
            f"for one parameter write [({float(arr[0])!r}, {float(arr[1])!r})]")
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise DimensionError(
            f"domain must be a sequence of N >= 1 (low, high) pairs, got shape "
            f"{arr.shape}: {domain!r}")
    out = []
    for k, (lo, hi) in enumerate(arr.tolist()):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise DomainError(f"domain[{k}] = ({lo!r}, {hi!r}) is not finite")
        if not lo < hi:
            raise DomainError(
                f"domain[{k}] = ({lo!r}, {hi!r}) is empty or inverted; low < high is required")
        out.append((float(lo), float(hi)))
    return tuple(out)


def per_param_ints(value, N: int, name: str, low: int) -> tuple[int, ...]:
    """An int or N ints, each >= low."""
    if is_int(value):
        vals = (int(value),) * N
    else:
        try:
            vals = tuple(value)
        except TypeError:
            raise DomainError(
                f"{name} must be an int or a sequence of {N} ints, got {value!r}") from None
        if len(vals) != N:
            raise DimensionError(
                f"{name} must be an int or a sequence of N = {N} ints, got {len(vals)}: "
                f"{value!r}")
        if not all(is_int(v) for v in vals):
            raise DomainError(f"{name} must contain ints, got {value!r}")
        vals = tuple(int(v) for v in vals)
    for k, v in enumerate(vals):
        if v < low:
            raise DomainError(f"{name}[{k}] = {v} is too small; {name} must be >= {low}")
    return vals


def check_grid(grid, N: int) -> tuple[int, ...]:
    return per_param_ints(grid, N, "grid", 2)


def check_hull(hull) -> str:
    if not isinstance(hull, str) or hull.lower() not in HULLS:
        raise DomainError(f"hull = {hull!r} is unknown; allowed: {', '.join(HULLS)}")
    return hull.lower()


def make_grid(domain, grid) -> tuple[np.ndarray, ...]:
    """Grid points per parameter, both ends included.

    Parameters
    ----------
    domain : sequence of N (low, high) pairs
        The parameter box; ``low < high``.
    grid : int or sequence of N ints
        Number of grid points per parameter, each >= 2.

    Returns
    -------
    points : tuple of N 1D arrays
        ``np.linspace(low, high, grid_k)``: ``low + i * (high - low) / (grid_k - 1)``,
        the last one exactly ``high``.
    """
    dom = check_domain(domain)
    g = check_grid(grid, len(dom))
    return tuple(np.linspace(lo, hi, gk) for (lo, hi), gk in zip(dom, g))


# ---------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------
class WeightTable(NamedTuple):
    """The sampled weighting functions of one parameter, as :meth:`TPModel.vertex_weights`
    interpolates them.

    Attributes
    ----------
    lo, hi : float
        The parameter's domain.
    tol : float
        A ``p`` within ``tol`` beyond an end is clamped to it; farther is outside.
    inv : float
        ``(grid - 1) / (hi - lo)``: ``t = (p - lo) * inv`` is the fractional grid index.
    gm1 : int
        ``grid - 1``, the last grid index.
    U : 2D array, (grid, I)
        The weighting functions on the grid points (read-only).
    """

    lo: float
    hi: float
    tol: float
    inv: float
    gm1: int
    U: np.ndarray


class TPModel:
    """A TP (polytopic) model: weighting functions per parameter and vertex systems.

    Attributes
    ----------
    domain : tuple of N (low, high)
    grid : tuple of N ints
    grid_points : tuple of N 1D arrays
    U : tuple of N 2D arrays
        Sampled weighting functions, (grid_k, I_k); SN and NN.
    core : ndarray, shape (I_1, ..., I_N, n, n+m)
        Vertex systems [A_i B_i].
    singular_values : tuple of N 1D arrays
        All singular values per parameter, normalized by the largest.
    hull : str
    n_states, n_inputs, n_params, n_vertices : int
        n, m, N and r = prod I_k.
    lpv : callable or None
        The model transformed (None after :meth:`from_dict`).

    Notes
    -----
    Vertex order: C order of (i_1, ..., i_N), last parameter fastest.  Weights
    between grid points are linear interpolations of U (which keeps SN and NN).
    Arrays are read-only.
    """

    def __init__(self, domain, grid, U, core, singular_values, hull: str, *,
                 grid_points=None, lpv: Callable | None = None):
        self.domain = check_domain(domain)
        N = len(self.domain)
        self.grid = check_grid(grid, N)
        if grid_points is None:
            grid_points = make_grid(self.domain, self.grid)
        self.grid_points = tuple(_readonly(np.array(x, dtype=float)) for x in grid_points)
        if len(self.grid_points) != N or any(
                x.shape != (gk,) for x, gk in zip(self.grid_points, self.grid)):
            raise DimensionError(f"grid_points must be N = {N} arrays of sizes {self.grid}")
        self.U = tuple(_readonly(np.array(u, dtype=float)) for u in U)
        if len(self.U) != N:
            raise DimensionError(f"U must hold N = {N} arrays, got {len(self.U)}")
        for k, (u, gk) in enumerate(zip(self.U, self.grid)):
            if u.ndim != 2 or u.shape[0] != gk or u.shape[1] < 1:
                raise DimensionError(f"U[{k}] must have shape (grid_{k} = {gk}, I_{k}), got {u.shape}")
        self.core = _readonly(np.array(core, dtype=float))
        I = tuple(u.shape[1] for u in self.U)
        if self.core.ndim != N + 2 or self.core.shape[:N] != I:
            raise DimensionError(f"core must have shape {I} + (n, n+m), got {self.core.shape}")
        self.n_states = int(self.core.shape[-2])
        self.n_inputs = int(self.core.shape[-1] - self.n_states)
        if self.n_states < 1 or self.n_inputs < 0:
            raise DimensionError(f"core's last two dimensions must be (n, n+m), got {self.core.shape[-2:]}")
        self.singular_values = tuple(_readonly(np.array(s, dtype=float)) for s in singular_values)
        if len(self.singular_values) != N:
            raise DimensionError(f"singular_values must hold N = {N} arrays")
        self.hull = check_hull(hull)
        self.n_params = N
        self.n_vertices = int(math.prod(I))
        self.lpv = lpv
        self._core_flat = self.core.reshape(self.n_vertices, -1)
        self._tables = tuple(
            WeightTable(lo, hi, _END_ULPS * float(np.spacing(max(abs(lo), abs(hi)))),
                        (gk - 1) / (hi - lo), gk - 1, u)
            for (lo, hi), gk, u in zip(self.domain, self.grid, self.U))
        # fast path: (lo, hi, tol, inv, grid-1, rows as tuples of floats)
        self._fast = [(t.lo, t.hi, t.tol, t.inv, t.gm1, tuple(tuple(row) for row in t.U.tolist()))
                      for t in self._tables]

    def __repr__(self) -> str:
        I = "x".join(str(u.shape[1]) for u in self.U)
        return (f"TPModel(hull={self.hull!r}, n_states={self.n_states}, n_inputs={self.n_inputs}, "
                f"n_params={self.n_params}, vertices={self.n_vertices} ({I}), grid={self.grid})")

    # -- weights -------------------------------------------------------------
    def _weight_lists(self, p, outside: str) -> list:
        if outside == "error":
            clamp = False
        elif outside == "clamp":
            clamp = True
        else:
            raise DomainError(f"outside = {outside!r} is unknown; allowed: 'error', 'clamp'")
        if type(p) is np.ndarray:
            p = p.ravel().tolist()
        elif not isinstance(p, (list, tuple)):
            if self.n_params == 1 and isinstance(p, (int, float, np.number)):
                p = (p,)
            else:
                p = list(p)
        if len(p) != self.n_params:
            raise DimensionError(
                f"p must have N = {self.n_params} entries, got {len(p)}: {p!r}")
        out = []
        for k, (lo, hi, tol, inv, gm1, rows) in enumerate(self._fast):
            x = float(p[k])
            if not lo <= x <= hi:
                if not math.isfinite(x):
                    raise DomainError(f"p[{k}] = {x!r} is not finite")
                if not clamp and not (lo - tol <= x <= hi + tol):
                    raise DomainError(
                        f"p[{k}] = {x!r} is outside the domain of parameter {k}, "
                        f"[{lo!r}, {hi!r}] (outside='clamp' clamps)")
                x = lo if x < lo else hi
            t = (x - lo) * inv
            i = int(t)
            if i >= gm1:
                i = gm1 - 1
            f = t - i
            e = 1.0 - f
            out.append([e * a + f * b for a, b in zip(rows[i], rows[i + 1])])
        return out

    def weight_tables(self) -> tuple["WeightTable", ...]:
        """Per parameter, the numbers :meth:`vertex_weights` interpolates with.

        A native implementation of the weights (the C controller) reproduces
        them bit for bit from these tables; see :class:`WeightTable`.
        """
        return self._tables

    def weights(self, p, *, outside: str = "error") -> list[np.ndarray]:
        """Weights of every parameter at p: a list of N arrays, (I_k,).

        Linear interpolation of U between grid points.  ``p`` is a sequence or
        array of N numbers (a number for N = 1).  ``outside="error"`` raises
        :class:`DomainError` for a ``p_k`` outside its interval (more than 8 ulps
        beyond an end; closer ones are clamped); ``outside="clamp"`` clamps each
        ``p_k`` to its interval.  NaN and infinities always raise.
        """
        return [np.array(w) for w in self._weight_lists(p, outside)]

    def vertex_weights(self, p, *, outside: str = "error") -> np.ndarray:
        """Vertex weights at p, (r,): products of the parameters' weights in the
        vertex order (C order, last parameter fastest); non-negative, sum 1.

        The fast single-point path (pure Python arithmetic); see :meth:`weights`
        for ``p`` and ``outside``.  Per parameter, with ``inv = (g - 1) / (hi -
        lo)`` and ``p_k`` clamped to ``[lo, hi]``: ``t = (p_k - lo) * inv``,
        ``i = min(int(t), g - 2)``, ``f = t - i``, ``w = (1 - f) * U[i] + f *
        U[i + 1]``; then products in vertex order.  (Other implementations, e.g. a
        native controller, reproduce these numbers from :meth:`weight_tables`.)
        """
        ws = self._weight_lists(p, outside)
        v = ws[0]
        for w in ws[1:]:
            v = [a * b for a in v for b in w]
        return np.array(v)

    def weights_many(self, P, *, outside: str = "error") -> list[np.ndarray]:
        """Weights at many points: P (K, N) -> N arrays (K, I_k).  Same rules as
        :meth:`weights` (and the same numbers)."""
        P = self._check_points(P, outside)
        out = []
        for k, (lo, hi, tol, inv, gm1, _) in enumerate(self._fast):
            x = np.clip(P[:, k], lo, hi)
            t = (x - lo) * inv
            i = np.minimum(t.astype(np.intp), gm1 - 1)
            f = (t - i)[:, None]
            u = self.U[k]
            out.append((1.0 - f) * u[i] + f * u[i + 1])
        return out

    def vertex_weights_many(self, P, *, outside: str = "error") -> np.ndarray:
        """Vertex weights at many points: P (K, N) -> (K, r)."""
        ws = self.weights_many(P, outside=outside)
        V = ws[0]
        for w in ws[1:]:
            V = (V[:, :, None] * w[:, None, :]).reshape(V.shape[0], -1)
        return V

    def _check_points(self, P, outside: str) -> np.ndarray:
        if outside not in ("error", "clamp"):
            raise DomainError(f"outside = {outside!r} is unknown; allowed: 'error', 'clamp'")
        P = np.asarray(P, dtype=float)
        if P.ndim == 1 and self.n_params == 1:
            P = P[:, None]
        if P.ndim != 2 or P.shape[1] != self.n_params:
            raise DimensionError(f"P must have shape (K, N = {self.n_params}), got {P.shape}")
        if not np.all(np.isfinite(P)):
            q, k = np.argwhere(~np.isfinite(P))[0]
            raise DomainError(f"P[{q}, {k}] = {float(P[q, k])!r} is not finite")
        if outside == "error":
            for k, (lo, hi, tol, *_rest) in enumerate(self._fast):
                bad = (P[:, k] < lo - tol) | (P[:, k] > hi + tol)
                if bad.any():
                    q = int(np.argmax(bad))
                    raise DomainError(
                        f"P[{q}, {k}] = {float(P[q, k])!r} is outside the domain of parameter {k}, "
                        f"[{lo!r}, {hi!r}] (outside='clamp' clamps)")
        return P

    # -- systems -------------------------------------------------------------
    def evaluate(self, p, *, outside: str = "error") -> np.ndarray:
        """The TP approximation of S(p) = [A(p) B(p)], (n, n+m)."""
        return (self.vertex_weights(p, outside=outside) @ self._core_flat).reshape(
            self.core.shape[-2:])

    def evaluate_many(self, P, *, outside: str = "error") -> np.ndarray:
        """The TP approximation at many points: P (K, N) -> (K, n, n+m)."""
        V = self.vertex_weights_many(P, outside=outside)
        return (V @ self._core_flat).reshape((V.shape[0],) + self.core.shape[-2:])

    def vertex_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Stacked vertex systems ``(A, B)``: (r, n, n), (r, n, m), in vertex order."""
        S = self.core.reshape((self.n_vertices,) + self.core.shape[-2:])
        n = self.n_states
        return S[:, :, :n].copy(), S[:, :, n:].copy()

    def vertices(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The r vertex systems as ``(A_i, B_i)`` pairs, in vertex order."""
        A, B = self.vertex_matrices()
        return [(A[i], B[i]) for i in range(self.n_vertices)]

    def weight_maxima(self) -> tuple[np.ndarray, ...]:
        """Per parameter, each weighting function's maximum over the grid (1 is
        perfectly normal): the tightness of the hull."""
        return tuple(u.max(axis=0) for u in self.U)

    # -- serialization -------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-serializable dict (lists of floats); :meth:`from_dict` restores it
        exactly (json writes floats by repr)."""
        return {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "hull": self.hull,
            "domain": [list(d) for d in self.domain],
            "grid": list(self.grid),
            "grid_points": [x.tolist() for x in self.grid_points],
            "U": [u.tolist() for u in self.U],
            "core_shape": list(self.core.shape),
            "core": self.core.reshape(-1).tolist(),
            "singular_values": [s.tolist() for s in self.singular_values],
            "n_states": self.n_states,
            "n_inputs": self.n_inputs,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "TPModel":
        """Rebuild a model written by :meth:`to_dict` (its ``lpv`` is None)."""
        if not isinstance(d, dict):
            raise TypeError(f"from_dict expects a dict, got {type(d).__name__}")
        if d.get("format") != _FORMAT or d.get("version") != _FORMAT_VERSION:
            raise DomainError(
                f"not a TPModel dict: format {d.get('format')!r} version {d.get('version')!r}, "
                f"expected {_FORMAT!r} version {_FORMAT_VERSION}")
        missing = [k for k in ("hull", "domain", "grid", "U", "core_shape", "core",
                               "singular_values") if k not in d]
        if missing:
            raise DimensionError(f"TPModel dict lacks {', '.join(missing)}")
        shape = tuple(int(v) for v in d["core_shape"])
        core = np.array(d["core"], dtype=float)
        if core.size != math.prod(shape):
            raise DimensionError(f"core has {core.size} values, core_shape {shape} needs {math.prod(shape)}")
        model = cls(d["domain"], d["grid"], d["U"], core.reshape(shape), d["singular_values"],
                    d["hull"], grid_points=d.get("grid_points"))
        for key, val in (("n_states", model.n_states), ("n_inputs", model.n_inputs)):
            if key in d and int(d[key]) != val:
                raise DimensionError(f"{key} = {d[key]} does not match the core's {val}")
        return model


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a
