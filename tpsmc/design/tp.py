"""TP model transformation: an LPV model S(p) = [A(p) B(p)] as a convex polytope.

The transformation (Baranyi's TP model transformation, SPEC section 2) writes a
parameter-varying system matrix as a convex combination of constant vertex
systems,

    S(p) ~= sum_{i1..iN} w_{1,i1}(p_1) ... w_{N,iN}(p_N) S_{i1..iN},

with one set of weighting functions per parameter.  It is a pipeline of pure
functions, each usable on its own:

1. :func:`sample_lpv` samples S on a rectangular grid (both ends included);
2. :func:`hosvd_lpv` does the HOSVD along the parameter modes only and keeps the
   singular values above a relative tolerance (or a given number per mode);
3. :func:`hull_transform` turns each mode's singular vectors into sum-normalized,
   non-negative weighting functions, as tight as the hull type asks;
4. :func:`core_tensor` projects the samples with the pseudo-inverses of the
   transformed weight matrices: the vertex systems;
5. :func:`tp_error` measures ``max`` and ``mean`` of ``||S(p) - S_TP(p)||_2``.

:func:`tp_transform` runs all of them and returns a :class:`~tpsmc.runtime.tp_model.TPModel`,
whose :meth:`~tpsmc.runtime.tp_model.TPModel.vertex_weights` is the cheap run-time part (pure
Python, a few microseconds for one parameter).

Modules.  This module is the transformation (the pipeline above); the model it
returns lives in :mod:`tpsmc.runtime.tp_model` (numpy only: the run-time part that the
controller FMU bundles) and is re-exported here (``from tpsmc.design.tp import TPModel``);
the linear programs of the hulls live in :mod:`tpsmc.design.lp`.  Imports go one way:
``tp -> lp``, ``tp -> tp_model``.  The CNO, IRNO and CLOSE hulls solve small
linear programs (see :mod:`tpsmc.design.lp`).

Conventions
-----------
Vertex order
    As the model defines it (:mod:`tpsmc.runtime.tp_model`, Conventions): C order of the
    vertex multi-indices ``(i1, ..., iN)``, the first N axes of :func:`core_tensor`.
Order of the weighting functions of one parameter
    By the grid index where each function reaches its maximum (first occurrence),
    ascending; ties by the function's values from the low end of the domain on,
    descending.  So for two functions of one parameter the one that is 1 at the low
    end of the domain comes first.
Hull types (:data:`HULLS`); every type gives sum-normalized (SN: each row of
``U`` sums to 1) and non-negative (NN) weights:
    ``"snnn"``
        A centred regular simplex in orthonormal coordinates of the weight points
        (the HOSVD functions centred and orthonormalized in order), shrunk just
        enough to be NN.  Fast and loose.
    ``"cno"``
        Close to normal, judged by the design it allows (the largest decay rate of
        the PDC LMIs, :func:`tpsmc.design.pdc.max_decay_rate`; figures and reasons in
        ``docs/tp.md``).  For two functions it is exact and closed form (the two
        extreme points).  For more, the domain ends are vertices: the first
        function is 1 at the low end of the domain, the last at the high end (one
        function when both ends are the same point), which is TPtool's end-point
        term made a constraint; the other vertices are placed so that the largest
        distance between a vertex and the nearest sampled point is as small as
        possible, in the units of the model (coordinates ``U * singular_values``,
        the Frobenius norm of the samples' mode-k slices; :func:`tp_transform`
        passes the singular values).  Each step is a linear program in the
        transformation (NN and SN are linear constraints, a weighting function's
        value at a fixed grid row is linear): minimize the largest weighted peak
        deficit ``(1 - W[t_j, j]) / c_j``, then the sum of the deficits; ``c_j``
        is updated from the solution so that the weighted deficits are the
        distances (a fixed-point iteration, about five LPs) and the rows ``t_j``
        follow the functions' peaks.  When the ends cannot both be vertices, or
        when pinning them leaves a vertex farther from the points than the
        sum-of-peaks hull does, the sum-of-peaks hull is kept: for fixed rows
        where function ``j`` should peak, maximize the sum of the peaks (an LP);
        the rows are moved to where the functions actually peak and the LP is
        solved again while the sum grows.  Deterministic start: the
        maximum-volume simplex of grid points (successive projection, then row
        exchange); grids over 128 points are searched on 64 rows first.  An LP
        optimum whose functions are linearly dependent (the sum can prefer to
        drop a function, seen with ``keep`` above the rank) is replaced by the
        best sum with every peak at least half the best smallest peak; the
        result always represents the model exactly.
    ``"ino"``
        Inverted normal: the SNNN simplex with each face pushed onto the point cloud
        (every function's minimum is 0); closed form.
    ``"irno"``
        All functions have the same maximum, as large as possible (an LP per
        candidate choice of peak rows: those found by the sum-of-peaks and CLOSE
        searches).
        For two functions it equals CNO.
    ``"close"``
        Balanced close to normal: the sum-of-peaks search of CNO, but each LP
        maximizes the smallest of the functions' peaks first and then their sum,
        started from that search's result, so that no peak stays low (TPtool's CLOSE, a QP with rank + 1 vertices, is
        not reproduced: with weights linear in the singular vectors an extra vertex
        does not bring the others closer).  For two functions it equals CNO.
    ``"box"``
        The bounding box of the points in those coordinates, ``2**d`` vertices
        (``d`` = rank - 1) with multilinear weights.

References
----------
P. Baranyi, "TP model transformation as a way to LMI-based controller design",
IEEE Trans. Ind. Electron. 51(2), 2004.  Sz. Nagy, Z. Petres, P. Baranyi,
"TP tool - a MATLAB toolbox for TP model transformation", 2007.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import numpy as np

from ..runtime.errors import DimensionError, DomainError, ModelError
from ..runtime.tp_model import (HULLS, TPModel, WeightTable, _check_domain, _check_grid,
                                _check_hull, _is_int, _per_param_ints, make_grid)
from .lp import _LP

__all__ = [
    "HULLS",
    "HOSVDResult",
    "TPModel",
    "WeightTable",
    "core_tensor",
    "hosvd_lpv",
    "hull_transform",
    "make_grid",
    "MAX_GRID_POINTS",
    "check_grid_points",
    "sample_lpv",
    "tp_error",
    "tp_transform",
]

# the constant function counts as lying in span(U) when the centred U has a
# singular value below this (relative to U's largest)
_SPAN_TOL = 1e-8
# singular values of a weight matrix below this (relative) count as zero in the
# pseudo-inverse (box weights can be rank-deficient)
_PINV_RCOND = 1e-10
# a weight matrix whose smallest singular value is below this (relative) does not
# represent the model (its columns are dependent)
_RANK_TOL = 1e-8
# largest box hull: 2**_BOX_MAX_DIM weighting functions for one parameter
_BOX_MAX_DIM = 10

#: Most grid points (the product of the grid sizes) the TP transformation samples: a
#: bound on its work and memory, checked before anything is sampled.  Measured on this
#: project's 2-core machine with the paper's plant (27): 1e5 points take 0.7 s and about
#: 0.3 GB, 1e6 points 6 s and 3 GB.  Raise it with ``max_grid_points`` (of
#: :func:`sample_lpv`, :func:`tp_transform`, :func:`tpsmc.design.pdc.best_hull`), ``[tp]
#: max_grid_points`` in a scenario or ``--max-grid-points`` on the command line.
MAX_GRID_POINTS = 100_000


def check_grid_points(grid, N: int, max_grid_points: int = MAX_GRID_POINTS) -> int:
    """The number of grid points of ``grid`` (N parameters), checked against the limit.

    Raises
    ------
    DomainError
        A bad ``grid`` or ``max_grid_points``, or more points than ``max_grid_points``;
        the message names the limit and how to raise it.
    """
    g = _check_grid(grid, N)
    if not _is_int(max_grid_points) or max_grid_points < 1:
        raise DomainError(f"max_grid_points must be an integer >= 1, got {max_grid_points!r}")
    total = math.prod(g)  # Python ints: no overflow
    if total > max_grid_points:
        raise DomainError(
            f"grid {list(g)} has {total} points, more than the limit max_grid_points = "
            f"{max_grid_points} (tpsmc.design.tp.MAX_GRID_POINTS = {MAX_GRID_POINTS} by default: the "
            f"work and memory of the TP transformation grow with the points, about 3 kB "
            f"each); use a coarser grid, or raise the limit: max_grid_points = {total} "
            f"(tp_transform, best_hull), `[tp] max_grid_points = {total}` in the scenario, "
            f"or --max-grid-points {total} on the command line")
    return total


def _check_sv_tol(sv_tol) -> float:
    try:
        tol = float(sv_tol)
    except (TypeError, ValueError):
        raise DomainError(f"sv_tol must be a number in [0, 1), got {sv_tol!r}") from None
    if not (0.0 <= tol < 1.0):
        raise DomainError(f"sv_tol = {sv_tol!r} is out of range; allowed [0, 1)")
    return tol


# ---------------------------------------------------------------------------
# 1. sampling
# ---------------------------------------------------------------------------
def _point_value(lpv, p: np.ndarray, shape=None) -> np.ndarray:
    val = lpv(p.copy())
    if np.iscomplexobj(val):
        raise ModelError(f"lpv(p) returned complex values at p = {p.tolist()}")
    try:
        arr = np.asarray(val, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DimensionError(
            f"lpv(p) must return a 2D array [A(p) B(p)] of shape (n, n+m); at p = "
            f"{p.tolist()} it returned {type(val).__name__} {val!r}") from exc
    if shape is None:
        if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < arr.shape[0]:
            raise DimensionError(
                f"lpv(p) must return a 2D array [A(p) B(p)] of shape (n, n+m) with "
                f"n >= 1 and m >= 0; at p = {p.tolist()} it returned shape {arr.shape}")
    elif arr.shape != shape:
        raise DimensionError(
            f"lpv(p) returned shape {arr.shape} at p = {p.tolist()}, expected {shape} "
            f"as at the first grid point")
    return arr


def _agrees(a: np.ndarray, b: np.ndarray) -> bool:
    scale = max(1.0, float(np.max(np.abs(b), initial=0.0, where=np.isfinite(b))))
    return bool(np.allclose(a, b, rtol=1e-12, atol=1e-12 * scale, equal_nan=True))


def _evaluate_lpv(lpv: Callable, P: np.ndarray) -> np.ndarray:
    """S at the rows of P (K, N): (K, n, n+m).

    Tries one vectorized call ``lpv(P)`` first; it is accepted when it returns shape
    (K, n, n+m) and agrees with per-point calls at the first, last and middle rows
    (rtol 1e-12).  Otherwise (it raised, or returned anything else) ``lpv`` is called
    once per row.
    """
    P = np.ascontiguousarray(P, dtype=float)
    K = P.shape[0]
    first = _point_value(lpv, P[0])
    shape = first.shape
    if K == 1:
        return first[None].copy()
    out = None
    try:
        with np.errstate(all="ignore"):
            V = lpv(P.copy())
        if not np.iscomplexobj(V):
            V = np.asarray(V, dtype=float)
            if V.shape == (K,) + shape and _agrees(V[0], first):
                out = V
                for q in (K - 1, K // 2):
                    if not _agrees(V[q], _point_value(lpv, P[q], shape)):
                        out = None
                        break
    except (DimensionError, ModelError):
        raise
    except Exception:  # noqa: BLE001 - any failure means: not vectorized
        out = None
    if out is None:
        out = np.empty((K,) + shape)
        out[0] = first
        for i in range(1, K):
            out[i] = _point_value(lpv, P[i], shape)
    return np.ascontiguousarray(out)


def _grid_matrix(points: Sequence[np.ndarray]) -> np.ndarray:
    """All grid points as rows (C order: last parameter fastest)."""
    mesh = np.meshgrid(*points, indexing="ij")
    return np.column_stack([m.reshape(-1) for m in mesh])


def _check_dep(dep, n: int, c: int, N: int) -> np.ndarray:
    try:
        arr = np.asarray(dep)
    except Exception as exc:  # noqa: BLE001
        raise DimensionError(f"dep must be an array of shape ({n}, {c}, {N}), got {dep!r}") from exc
    if arr.shape != (n, c, N):
        raise DimensionError(
            f"dep must have shape (n, n+m, N) = ({n}, {c}, {N}), got {arr.shape}")
    if arr.dtype != bool:
        if not np.issubdtype(arr.dtype, np.number) or not np.all((arr == 0) | (arr == 1)):
            raise DomainError("dep must be boolean (or 0/1): dep[i, j, k] says whether "
                              "entry (i, j) depends on parameter k")
        arr = arr.astype(bool)
    return arr


def _check_dep_consistent(samples: np.ndarray, dep: np.ndarray) -> None:
    N = samples.ndim - 2
    n, c = samples.shape[N:]
    for k in range(N):
        for i, j in zip(*np.nonzero(~dep[:, :, k])):
            e = samples[..., i, j]
            dev = float(np.max(np.abs(e - e.take([0], axis=k))))
            scale = max(1.0, float(np.max(np.abs(e))))
            if dev > 1e-12 * scale:
                raise ModelError(
                    f"dep[{i}, {j}, {k}] is False but entry ({i}, {j}) of S varies with "
                    f"parameter {k} (by up to {dev:.3g} over the grid)")


def sample_lpv(lpv: Callable, domain, grid, dep=None, *,
               max_grid_points: int = MAX_GRID_POINTS) -> np.ndarray:
    """Sample an LPV system matrix on a rectangular grid.

    Parameters
    ----------
    lpv : callable
        ``lpv(p) -> S(p) = [A(p) B(p)]``, a 2D array of shape (n, n+m), for a
        parameter vector ``p`` of shape (N,).  A vectorized call ``lpv(P)`` with
        ``P`` of shape (K, N) returning (K, n, n+m) is tried first (once, on all grid
        points) and used if it agrees with per-point calls at the first, middle and
        last grid points (rtol 1e-12); otherwise ``lpv`` is called once per grid
        point.
    domain : sequence of N (low, high) pairs
        Parameter box, ``low < high``.
    grid : int or sequence of N ints
        Grid points per parameter (>= 2), both ends included (:func:`make_grid`).
    dep : array_like of bool, shape (n, n+m, N), optional
        TPtool's dependency mask: ``dep[i, j, k]`` is True when entry (i, j)
        depends on ``p_k``.  Checked here against the samples (an entry marked
        independent of ``p_k`` must be constant along that grid axis, to 1e-12
        relative); :func:`hosvd_lpv` uses it to build smaller unfoldings.

    Returns
    -------
    samples : ndarray, shape (grid_1, ..., grid_N, n, n+m)
        ``samples[i1, ..., iN] = S(p1[i1], ..., pN[iN])``.

    Raises
    ------
    DimensionError
        ``lpv`` returns something that is not an (n, n+m) array, or shapes differ
        between points; ``dep`` has the wrong shape.
    ModelError
        A sample is not finite (the message names the entry and the point), or an
        entry contradicts ``dep``.
    DomainError
        Bad ``domain`` or ``grid``, or more grid points than ``max_grid_points``
        (default :data:`MAX_GRID_POINTS`), checked before anything is sampled.
    """
    check_grid_points(grid, len(_check_domain(domain)), max_grid_points)
    points = make_grid(domain, grid)
    g = tuple(len(x) for x in points)
    P = _grid_matrix(points)
    vals = _evaluate_lpv(lpv, P)
    n, c = vals.shape[1:]
    bad = ~np.isfinite(vals)
    if bad.any():
        q, i, j = (int(v) for v in np.argwhere(bad)[0])
        raise ModelError(
            f"lpv returned a non-finite value {float(vals[q, i, j])!r} for entry ({i}, {j}) at "
            f"p = {P[q].tolist()}")
    samples = vals.reshape(g + (n, c))
    if dep is not None:
        _check_dep_consistent(samples, _check_dep(dep, n, c, len(g)))
    return samples


# ---------------------------------------------------------------------------
# 2. HOSVD along the parameter modes
# ---------------------------------------------------------------------------
class HOSVDResult(NamedTuple):
    """Result of :func:`hosvd_lpv`.

    Attributes
    ----------
    U : tuple of 2D arrays
        Kept singular vectors per parameter, (grid_k, r_k), orthonormal columns;
        sign fixed: each column's first entry of at least half its largest
        magnitude is positive.
    singular_values : tuple of 1D arrays
        All singular values of each mode, divided by that mode's largest.
    raw_singular_values : tuple of 1D arrays
        The same, not normalized (their squares sum to the squared Frobenius norm of
        the samples for every mode).
    ranks : tuple of ints
        r_k, the number kept.
    """

    U: tuple
    singular_values: tuple
    raw_singular_values: tuple
    ranks: tuple


def _unfolding(samples: np.ndarray, k: int, dep: np.ndarray | None) -> np.ndarray:
    """Matrix whose Gram matrix equals that of the mode-k unfolding of the samples.

    Without ``dep`` it is the mode-k unfolding itself, (grid_k, prod others * n(n+m)).
    With ``dep`` it is TPtool's reduced one: per dependency pattern, the entries that
    depend on ``p_k`` unfolded over the parameters they depend on only, scaled by
    the square root of the product of the grid sizes they do not depend on; the
    entries that do not depend on ``p_k`` add a single constant column with the same
    energy.  The singular values and vectors are those of the full unfolding.
    """
    N = samples.ndim - 2
    g = samples.shape[:N]
    if dep is None:
        return np.moveaxis(samples, k, 0).reshape(g[k], -1)
    n, c = samples.shape[N:]
    groups: dict[tuple, list] = {}
    for i in range(n):
        for j in range(c):
            groups.setdefault(tuple(bool(v) for v in dep[i, j]), []).append((i, j))
    blocks = []
    const_energy = 0.0
    for pattern in sorted(groups):
        entries = groups[pattern]
        rows = [e[0] for e in entries]
        cols = [e[1] for e in entries]
        sub = samples[..., rows, cols]                        # (*g, E)
        sub = sub[tuple(slice(None) if pattern[l] else slice(0, 1) for l in range(N))]
        scale = math.prod(g[l] for l in range(N) if not pattern[l])
        if pattern[k]:
            blocks.append(np.moveaxis(sub, k, 0).reshape(g[k], -1) * math.sqrt(scale))
        else:
            const_energy += float(np.sum(sub * sub)) * (scale / g[k])
    if const_energy > 0.0 or not blocks:
        blocks.append(np.full((g[k], 1), math.sqrt(const_energy)))
    return np.hstack(blocks)


def _detect_dep(samples: np.ndarray) -> np.ndarray:
    """dep[i, j, k] = entry (i, j) is not exactly constant along grid axis k."""
    N = samples.ndim - 2
    out = np.empty(samples.shape[N:] + (N,), dtype=bool)
    axes = tuple(range(N))
    for k in range(N):
        out[:, :, k] = ~np.all(samples == samples.take([0], axis=k), axis=axes)
    return out


def _left_svd(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left singular vectors and singular values of a (g, W) matrix.

    Wide matrices go through a tall-skinny QR of M.T in blocks (M M^T = R^T R, so
    the SVD of R^T has M's U and singular values, backward stable), which keeps
    every LAPACK call small: on a shared machine multithreaded BLAS can make one
    big SVD 50 times slower than these.
    """
    g, W = M.shape
    if W <= 2 * g:
        U, s, _ = np.linalg.svd(M, full_matrices=False)
        return U, s
    w = max(2 * g, 64)
    Rs: list = []
    rows = 0
    for j in range(0, W, w):
        R = np.linalg.qr(M[:, j:j + w].T, mode="r")
        Rs.append(R)
        rows += R.shape[0]
        if rows > 2 * g and len(Rs) > 1:
            Rs = [np.linalg.qr(np.vstack(Rs), mode="r")]
            rows = Rs[0].shape[0]
    U, s, _ = np.linalg.svd(np.vstack(Rs).T, full_matrices=False)
    return U, s


def _fix_signs(U: np.ndarray) -> np.ndarray:
    """Flip columns so that the first entry of at least half the column's largest
    magnitude is positive (robust to round-off ties such as odd functions on a
    symmetric grid, whose largest entries come in +- pairs)."""
    if U.size == 0:
        return U
    A = np.abs(U)
    first = np.argmax(A >= 0.5 * A.max(axis=0), axis=0)
    s = np.sign(U[first, np.arange(U.shape[1])])
    s[s == 0] = 1.0
    return U * s


def hosvd_lpv(samples, *, dep=None, sv_tol: float = 1e-10, keep=None) -> HOSVDResult:
    """HOSVD of sampled LPV data along the N parameter modes (not the matrix modes).

    Parameters
    ----------
    samples : array_like, shape (grid_1, ..., grid_N, n, n+m)
        From :func:`sample_lpv`.
    dep : array_like of bool, shape (n, n+m, N), optional
        Dependency mask (see :func:`sample_lpv`).  The unfoldings are assembled the
        TPtool way: each entry over the parameters it depends on only, scaled by the
        square root of the grid sizes of the others, and the entries independent of
        ``p_k`` as one constant column of the same energy.  Their Gram matrices,
        hence singular values and vectors, are those of the full unfoldings; the
        SVDs are much smaller.  Without ``dep`` the mask is detected from the
        samples (an entry is independent of ``p_k`` when its samples are exactly
        equal along grid axis k), so the result is the full unfoldings' HOSVD either
        way.  A given mask is trusted here (:func:`sample_lpv` checks it).
    sv_tol : float
        Keep the singular values with ``sv / sv_max > sv_tol`` (at least one).
    keep : int or sequence of N ints, optional
        Number kept per parameter, overriding ``sv_tol``; ``1 <= keep_k <=`` the
        number of singular values of mode k.

    Returns
    -------
    HOSVDResult
        ``U``, ``singular_values`` (normalized), ``raw_singular_values``, ``ranks``.

    Notes
    -----
    For keep below the rank, the truncated model's Frobenius error on the grid is at
    most ``sqrt(sum_k sum_{discarded} raw_sv_k**2)`` (De Lathauwer et al., 2000).
    """
    X = np.asarray(samples, dtype=float)
    if X.ndim < 3:
        raise DimensionError(
            f"samples must have shape (grid_1, ..., grid_N, n, n+m) with N >= 1, got "
            f"{X.shape}")
    N = X.ndim - 2
    g = X.shape[:N]
    n, c = X.shape[N:]
    if min(g) < 2:
        raise DimensionError(f"samples: every grid size must be >= 2, got {g}")
    if not np.all(np.isfinite(X)):
        raise ModelError("samples contain non-finite values")
    tol = _check_sv_tol(sv_tol)
    depm = _detect_dep(X) if dep is None else _check_dep(dep, n, c, N)
    keeps = None if keep is None else _per_param_ints(keep, N, "keep", 1)
    Us, svs, raws, ranks = [], [], [], []
    for k in range(N):
        U, s = _left_svd(_unfolding(X, k, depm))
        n_sv = min(g[k], math.prod(g) // g[k] * n * c)
        if s.size < n_sv:
            s = np.concatenate([s, np.zeros(n_sv - s.size)])
        s_max = s[0] if s.size else 0.0
        norm = s / s_max if s_max > 0 else np.zeros_like(s)
        if keeps is not None:
            r = keeps[k]
            if r > n_sv:
                raise DomainError(
                    f"keep[{k}] = {r} is out of range; allowed 1..{n_sv} (the number of "
                    f"singular values of parameter {k})")
        else:
            r = max(1, int(np.count_nonzero(norm > tol)))
        if s_max == 0.0:  # identically zero model: one constant function
            Uk = np.full((g[k], 1), 1.0 / math.sqrt(g[k]))
            r = 1
        else:
            if U.shape[1] < r:  # beyond the reduced unfolding's width: zero singular
                # values; complete the basis with the orthogonal complement
                comp = np.linalg.svd(np.eye(g[k]) - U @ U.T)[0][:, :r - U.shape[1]]
                U = np.hstack([U, comp])
            Uk = _fix_signs(U[:, :r].copy())
        Us.append(Uk)
        svs.append(norm)
        raws.append(s)
        ranks.append(r)
    return HOSVDResult(tuple(Us), tuple(svs), tuple(raws), tuple(ranks))


# ---------------------------------------------------------------------------
# 3. hull manipulation
# ---------------------------------------------------------------------------
def _affine_coords(U: np.ndarray) -> np.ndarray:
    """Orthonormal coordinates Y (g, d) of the weight points (rows of U).

    The columns of U, centred (mean over the grid removed) and orthonormalized in
    their order by Gram-Schmidt (twice, for stability); a column whose remainder
    is below 1e-8 of its norm adds nothing.  So span{1, Y} contains span(U): it
    equals it when the constant function lies in span(U) (d = r - 1), else the
    part of the constant outside span(U) is included (d = r, one weighting
    function more).  The construction follows U's column order (for HOSVD output,
    decreasing singular values), so the coordinates are canonical, and signs are
    fixed as in :func:`hosvd_lpv` (flipping a column of U changes nothing).
    """
    Uc = U - U.mean(axis=0)
    cols: list = []
    for j in range(U.shape[1]):
        ref = float(np.linalg.norm(U[:, j]))
        v = Uc[:, j].copy()
        for _ in range(2):
            for q in cols:
                v -= (q @ v) * q
        nv = float(np.linalg.norm(v))
        if ref > 0.0 and nv > _SPAN_TOL * ref:
            cols.append(v / nv)
    if not cols:
        return np.zeros((U.shape[0], 0))
    return _fix_signs(np.column_stack(cols))


def _helmert(r: int) -> np.ndarray:
    """(r-1, r) orthonormal rows orthogonal to the ones vector."""
    H = np.zeros((r - 1, r))
    for k in range(1, r):
        H[k - 1, :k] = 1.0 / math.sqrt(k * (k + 1))
        H[k - 1, k] = -k / math.sqrt(k * (k + 1))
    return H


def _hull_snnn(Y: np.ndarray) -> np.ndarray:
    g, d = Y.shape
    r = d + 1
    M = Y @ _helmert(r)                 # rows sum to 0
    neg = float(-M.min())
    alpha = (1.0 / r) / neg if neg > 0 else 1.0
    return 1.0 / r + alpha * M


def _hull_ino(Y: np.ndarray) -> np.ndarray:
    W = _hull_snnn(Y)
    m = W.min(axis=0)
    return (W - m) / (1.0 - m.sum())


def _closed_form_two(Y: np.ndarray) -> np.ndarray:
    y = Y[:, 0]
    lo, hi = float(y.min()), float(y.max())
    span = hi - lo
    return np.column_stack([(hi - y) / span, (y - lo) / span])


def _spa(Z: np.ndarray, q: int) -> list[int]:
    """Successive projection: q rows of Z spanning a large simplex."""
    R = Z.copy()
    sel: list[int] = []
    for _ in range(q):
        norms = np.einsum("ij,ij->i", R, R)
        norms[sel] = -1.0
        i = int(np.argmax(norms))
        sel.append(i)
        v = R[i]
        nv = float(v @ v)
        if nv > 0:
            R = R - np.outer(R @ v, v / nv)
    return sel


def _maxvol(Z: np.ndarray, sel: list[int], passes: int = 10) -> list[int]:
    """Exchange rows to increase |det Z[sel]| (square Z[sel] only)."""
    sel = list(sel)
    for _ in range(passes):
        changed = False
        for j in range(len(sel)):
            M = Z[sel]
            try:
                Minv = np.linalg.inv(M)
            except np.linalg.LinAlgError:
                return sel
            ratio = np.abs(Z @ Minv[:, j])   # |det| after putting row i at position j
            i = int(np.argmax(ratio))
            if ratio[i] > 1.0 + 1e-9 and i not in sel:
                sel[j] = i
                changed = True
        if not changed:
            break
    return sel


def _peaks(W: np.ndarray) -> tuple:
    return tuple(sorted(int(i) for i in np.argmax(W, axis=0)))


def _score(W: np.ndarray) -> float:
    return float(W.max(axis=0).sum())


def _full_rank(W: np.ndarray | None) -> bool:
    """W's columns are independent (a representation, not just SN and NN)."""
    if W is None:
        return False
    s = np.linalg.svd(W, compute_uv=False)
    return bool(s.size == W.shape[1] and s[-1] > _RANK_TOL * s[0])


def _cno_search(Z: np.ndarray, q: int, starts_seed: tuple, max_iter: int = 50):
    """Sum-of-peaks alternation from each start: (best W, final peak rows of each
    start, the LP object)."""
    starts, seed = starts_seed
    lp = _LP(Z, q, seed_rows=[i for st in starts for i in st] + [int(i) for i in seed])
    def solve(targets):
        W = lp.sum_of_peaks(targets)
        if not _full_rank(W):   # the sum preferred to drop a function: keep it alive
            W = lp.floored_sum_of_peaks(targets, 0.5)
        return W if _full_rank(W) else None

    best, best_s, best_peaks = None, -np.inf, []
    for start in starts:
        targets = tuple(sorted(int(i) for i in start))
        W = solve(targets)
        if W is None:
            continue
        s = _score(W)
        for _ in range(max_iter):
            nxt = _peaks(W)
            if nxt == targets:
                break
            W2 = solve(nxt)
            if W2 is None or _score(W2) <= s + 1e-12:
                break
            targets, W, s = nxt, W2, _score(W2)
        best_peaks.append(targets)
        if s > best_s + 1e-12:
            best, best_s = W, s
    return best, best_peaks, lp


_COARSE_ROWS = 128


def _coarse_rows(Z: np.ndarray) -> np.ndarray:
    """64 evenly spaced rows (both ends included) and each coordinate's extreme rows."""
    g = Z.shape[0]
    return np.unique(np.concatenate([np.linspace(0, g - 1, 64).round().astype(np.intp),
                                     np.argmin(Z[:, 1:], axis=0), np.argmax(Z[:, 1:], axis=0)]))


def _cno_starts(Z: np.ndarray, q: int) -> tuple[list, np.ndarray]:
    """Deterministic starting peak rows for the CNO search.

    The maximum-volume simplex of rows (successive projection, then row exchange;
    the raw successive-projection choice if that degenerates).  For more than 128
    rows the whole search runs first on 64 evenly spaced rows plus each
    coordinate's extreme rows, and its result (mapped to the full grid) is the
    start: on a dense grid the peak rows otherwise creep one row per LP.  The
    coarse LPs' constraint rows are returned as seeds for the fine LPs' active set.
    """
    g = Z.shape[0]
    if g > _COARSE_ROWS:
        idx = _coarse_rows(Z)
        Zs = Z[idx]
        W, peaks, lp = _cno_search(Zs, q, _cno_starts(Zs, q))
        start = _peaks(W) if W is not None else peaks[0]
        # the coarse search's constraint rows seed the fine LPs
        return [tuple(sorted(int(idx[i]) for i in start))], idx[lp.active]
    spa = _spa(Z, q)
    if q == Z.shape[1]:
        mv = tuple(sorted(_maxvol(Z, spa)))
        if len(set(mv)) == q:
            return [mv], np.zeros(0, dtype=np.intp)
    return [tuple(sorted(spa))], np.zeros(0, dtype=np.intp)


# most LP pairs of the end-pinned balancing (it converges in about 5 on TORA and the wing)
_END_ITER = 30


def _vertex_distances(W: np.ndarray, Z: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Per function j: the distance from vertex j to the nearest weight point.

    The vertices in the coordinates of Z are the rows of ``V`` with ``W V = Z``
    (the weights reproduce the points); distances are ``||(v_j - z_i) M||``, i.e.
    measured in the coordinates ``Z M`` (for M = G diag(sigma) with U = Z G those
    of the samples' mode-k slices, in which HOSVD coordinates are scaled by their
    singular values: the Frobenius distance between vertex and sampled systems).
    """
    V = np.linalg.lstsq(W, Z, rcond=None)[0]
    P = Z @ M
    D = np.linalg.norm((V @ M)[:, None, :] - P[None, :, :], axis=2)
    return D.min(axis=1)


def _end_search(Z: np.ndarray, q: int, W0: np.ndarray, lp, M: np.ndarray, start=None):
    """The end-pinned, balanced CNO: ``(W, state)``, W None when the ends cannot be
    vertices.

    The first function is 1 at the first grid row, the last at the last (one
    function, when both ends are the same point); the others peak where ``W0``'s
    do.  Each LP minimizes the largest ``(1 - W[t_j, j]) / c_j`` over the free
    functions; ``c_j`` is set from the previous solution so that this ratio is the
    distance of vertex j from the nearest point (:func:`_vertex_distances`): a
    fixed-point iteration that balances those distances.  Peak rows follow the
    functions' actual peaks.  Returns the solution whose largest distance is
    smallest, and the iteration's last ``(targets, coef, scale)``: ``start`` for a
    search on a finer grid (targets as rows of that grid).
    """
    g = Z.shape[0]
    same_ends = bool(np.allclose(Z[0], Z[-1], rtol=0.0, atol=1e-12 * float(np.abs(Z).max())))
    pins = [0] if same_ends else [0, q - 1]

    def pinned(peaks):
        t = list(peaks)
        t[0] = 0
        if not same_ends:
            t[-1] = g - 1
        return tuple(t) if len(set(t)) == q and t == sorted(t) else None

    if start is None:
        targets = pinned(_peaks(W0))
        coef = np.ones(q)
        coef[pins] = 0.0
        scale = None
    else:
        targets, coef, scale = start
        targets = pinned(targets)
    best, best_d = None, np.inf
    for _ in range(_END_ITER):
        if targets is None:
            break
        W = lp.balanced_peaks(targets, coef)
        if not _full_rank(W):
            break
        d = _vertex_distances(W, Z, M)
        if d.max() < best_d * (1.0 - 1e-12):
            best, best_d = W, float(d.max())
        gap = 1.0 - W[list(targets), np.arange(q)]
        free = coef > 0.0
        new = np.zeros(q)
        new[free] = d[free] / np.maximum(gap[free], 1e-9)
        new[free] = np.maximum(new[free], 1e-9 * max(float(new.max()), 1e-300))
        scale = new if scale is None else np.sqrt(scale * new)   # damped update
        nxt_coef = np.zeros(q)
        nxt_coef[free] = 1.0 / scale[free]
        nxt_coef /= nxt_coef.max()
        nxt = pinned(_peaks(W))
        settled = np.max(np.abs(nxt_coef - coef)) <= 1e-4
        if nxt == targets and settled:
            break
        targets, coef = nxt, nxt_coef
    return best, (targets, coef, scale)


def _hull_cno(Y: np.ndarray, M: np.ndarray | None = None) -> np.ndarray:
    """CNO: the end-pinned balanced hull, unless its vertices lie farther from the
    points than those of the sum-of-peaks hull (see the module docstring)."""
    g, d = Y.shape
    if d == 1:
        return _closed_form_two(Y)
    Z = np.column_stack([np.ones(g), Y])
    q = d + 1
    W, _, lp = _cno_search(Z, q, _cno_starts(Z, q))
    if W is None:  # every LP optimum dropped a function (seen for keep > rank)
        W = _close_search(Y)[0]
    M = np.eye(Z.shape[1]) if M is None else M
    start = None
    if g > _COARSE_ROWS:    # iterate on the coarse rows first, finish on all of them
        idx = _coarse_rows(Z)
        _, (t, c, sc) = _end_search(Z[idx], q, W[idx], _LP(Z[idx], q), M)
        start = None if t is None else (tuple(int(idx[i]) for i in t), c, sc)
    W_end, _ = _end_search(Z, q, W, lp, M, start)
    if W_end is not None and (_vertex_distances(W_end, Z, M).max()
                              <= _vertex_distances(W, Z, M).max()):
        return W_end
    return W


def _lexscore(W: np.ndarray) -> tuple[float, float]:
    mx = W.max(axis=0)
    return float(mx.min()), float(mx.sum())


def _close_search(Y: np.ndarray):
    """Max-min search started from the CNO result and the CNO starts' ends.

    Returns (W_close, candidate target tuples, the LP object)."""
    g, d = Y.shape
    Z = np.column_stack([np.ones(g), Y])
    q = d + 1
    W_cno, peaks, lp = _cno_search(Z, q, _cno_starts(Z, q))
    starts = [] if W_cno is None else [_peaks(W_cno)]
    starts += [p for p in peaks if p not in starts]
    best, best_s = W_cno, (-np.inf, -np.inf) if W_cno is None else _lexscore(W_cno)
    seen = list(starts)
    for targets in starts:
        W = lp.max_min_peaks(targets)
        if not _full_rank(W):
            continue
        s = _lexscore(W)
        for _ in range(50):
            nxt = _peaks(W)
            if nxt == targets:
                break
            W2 = lp.max_min_peaks(nxt)
            if not _full_rank(W2) or not _lex_better(_lexscore(W2), s):
                break
            targets, W, s = nxt, W2, _lexscore(W2)
        if targets not in seen:
            seen.append(targets)
        if _lex_better(s, best_s):
            best, best_s = W, s
    if best is None:
        best = _hull_ino(Y)
    if _peaks(best) not in seen:
        seen.insert(0, _peaks(best))
    return best, seen, lp


def _hull_close(Y: np.ndarray) -> np.ndarray:
    """Balanced close-to-normal: maximize the smallest maximum, then the sum."""
    if Y.shape[1] == 1:
        return _closed_form_two(Y)
    return _close_search(Y)[0]


def _lex_better(a: tuple, b: tuple) -> bool:
    if a[0] > b[0] + 1e-9:
        return True
    return a[0] > b[0] - 1e-9 and a[1] > b[1] + 1e-12


def _hull_irno(Y: np.ndarray) -> np.ndarray:
    """Equal maxima, as large as possible: the equal-peak LP at the peak rows of
    the CLOSE and CNO searches; the best wins."""
    if Y.shape[1] == 1:
        return _closed_form_two(Y)
    _, cands, lp = _close_search(Y)
    best, best_mu = None, -np.inf
    for targets in cands:
        W = lp.equal_peaks(targets)
        if _full_rank(W) and float(W.max(axis=0).min()) > best_mu + 1e-12:
            best, best_mu = W, float(W.max(axis=0).min())
    return best if best is not None else _hull_ino(Y)


def _hull_box(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Multilinear weights of the bounding box, and E (2**d, d+1): rows [1, corner]
    with W @ E == [1, Y] (multilinear interpolation reproduces affine functions)."""
    g, d = Y.shape
    lo, hi = Y.min(axis=0), Y.max(axis=0)
    lam = (Y - lo) / (hi - lo)
    W = np.ones((g, 1))
    for j in range(d):
        f = np.column_stack([1.0 - lam[:, j], lam[:, j]])
        W = (W[:, :, None] * f[:, None, :]).reshape(g, -1)
    bits = np.array(np.unravel_index(np.arange(2 ** d), (2,) * d)).T      # C order
    E = np.column_stack([np.ones(2 ** d), lo + bits * (hi - lo)])
    return W, E


def _blend_full_rank(W: np.ndarray, W_safe: np.ndarray) -> np.ndarray:
    """The first of (1 - e) W + e W_safe, e = 1e-3, 1e-2, 0.1, 1, with independent
    columns (a convex combination keeps SN and NN)."""
    for e in (1e-3, 1e-2, 1e-1):
        V = (1.0 - e) * W + e * W_safe
        if _full_rank(V):
            return V
    return W_safe


def _column_order(W: np.ndarray) -> np.ndarray:
    peak = np.argmax(W, axis=0)
    keys = [np.arange(W.shape[1])] + [-W[i] for i in range(W.shape[0] - 1, -1, -1)] + [peak]
    return np.lexsort(keys)


def hull_transform(U, hull: str = "cno", *, singular_values=None) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull manipulation of one parameter's weighting functions.

    Parameters
    ----------
    U : array_like, shape (grid_k, r)
        Sampled weighting functions of one parameter (e.g. ``hosvd_lpv(...).U[k]``),
        full column rank.
    hull : str
        One of :data:`HULLS` (see the module docstring for what each does).
    singular_values : array_like, shape (r,), optional
        The singular values that belong to U's columns (``hosvd_lpv(...)
        .raw_singular_values[k][:r]``; :func:`tp_transform` passes them).  ``cno``
        measures how far its vertices lie from the sampled points in the
        coordinates ``U * singular_values``, the Frobenius norm of the samples'
        mode-k slices (the units of the model).  Default: U's own coordinates.

    Returns
    -------
    W : ndarray, shape (grid_k, r')
        The new weighting functions: SN (rows sum to 1 to round-off) and NN (exactly:
        round-off negatives are set to 0), columns in the documented order.  ``r' =
        r`` when the constant function lies in span(U) (to 1e-8), else ``r + 1``
        (the part of the constant outside span(U) is added); ``box`` has ``2**(r'-1)``
        columns.
    T : ndarray, shape (r', r)
        The back transform: ``U == W @ T`` to round-off, so any model written with U
        is written with W (vertex systems ``T x_k core``).  For every type but
        ``box`` W is a linear transform of U (and of the constant) as well.

    Raises
    ------
    DomainError
        Unknown ``hull``; ``box`` on more than 11 functions (over 1024 vertices).
    DimensionError
        ``U`` is not a 2D array with at least 2 rows and 1 column.
    """
    h = _check_hull(hull)
    U = np.asarray(U, dtype=float)
    if U.ndim != 2 or U.shape[0] < 2 or U.shape[1] < 1:
        raise DimensionError(f"U must be a 2D array (grid_k >= 2, r >= 1), got shape {U.shape}")
    if not np.all(np.isfinite(U)):
        raise ModelError("U contains non-finite values")
    sv = None
    if singular_values is not None:
        sv = np.asarray(singular_values, dtype=float)
        if sv.shape != (U.shape[1],) or not np.all(np.isfinite(sv)) or np.any(sv < 0):
            raise DomainError(
                f"singular_values must be {U.shape[1]} finite numbers >= 0 (one per column "
                f"of U), got {singular_values!r}")
    W, Z, TZ = _hull(U, h, sv)
    G = np.linalg.lstsq(Z, U, rcond=None)[0]          # U = Z G (span{1, Y} holds U)
    return W, TZ @ G


def _hull(U: np.ndarray, h: str, sv=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(W, Z, TZ): the hull, the basis Z = [1, Y] of the weight points and the
    exact back map W @ TZ = Z (for ``box`` the box corners in Y coordinates)."""
    Y = _affine_coords(U)
    g, d = Y.shape
    Z = np.column_stack([np.ones(g), Y])
    E = None
    if d == 0:
        W = np.ones((g, 1))
    elif h == "snnn":
        W = _hull_snnn(Y)
    elif h == "ino":
        W = _hull_ino(Y)
    elif h == "cno":
        G = np.linalg.lstsq(Z, U, rcond=None)[0]          # U = Z G
        W = _hull_cno(Y, G if sv is None else G * sv)
    elif h == "irno":
        W = _hull_irno(Y)
    elif h == "close":
        W = _hull_close(Y)
    else:  # box
        if d > _BOX_MAX_DIM:
            raise DomainError(
                f"hull = 'box' on {d + 1} weighting functions would need 2**{d} vertices; "
                f"allowed up to 2**{_BOX_MAX_DIM} (keep fewer singular values or use "
                f"another hull)")
        W, E = _hull_box(Y)
    if E is None and d > 0 and not _full_rank(W):
        W = _blend_full_rank(W, _hull_snnn(Y))
    W = np.where(W < 0.0, 0.0, W)
    order = _column_order(W)
    W = np.ascontiguousarray(W[:, order])
    if E is None:
        TZ = np.linalg.lstsq(W, Z, rcond=None)[0]
    else:
        TZ = E[order]
    return W, Z, TZ


# ---------------------------------------------------------------------------
# 4. core tensor
# ---------------------------------------------------------------------------
def core_tensor(samples, U_list) -> np.ndarray:
    """Vertex systems: the samples projected with the pseudo-inverses of the U_k.

    Parameters
    ----------
    samples : array_like, shape (grid_1, ..., grid_N, n, n+m)
    U_list : sequence of N arrays, U_k of shape (grid_k, I_k)

    Returns
    -------
    core : ndarray, shape (I_1, ..., I_N, n, n+m)
        ``samples x_1 pinv(U_1) ... x_N pinv(U_N)``.  When the samples lie in the
        span of the U_k (an exact model) ``samples == core x_1 U_1 ... x_N U_N``;
        otherwise it is the least-squares fit.  Singular values of a U_k below
        1e-10 of its largest count as zero: for rank-deficient U_k (``box`` can be)
        the core is the minimum-norm fit.
    """
    X = np.asarray(samples, dtype=float)
    U_list = [np.asarray(U, dtype=float) for U in U_list]
    N = len(U_list)
    if X.ndim != N + 2:
        raise DimensionError(
            f"samples must have N + 2 = {N + 2} dimensions for {N} weight matrices, got "
            f"shape {X.shape}")
    for k, U in enumerate(U_list):
        if U.ndim != 2 or U.shape[0] != X.shape[k]:
            raise DimensionError(
                f"U_list[{k}] must have shape (grid_{k} = {X.shape[k]}, I_{k}), got {U.shape}")
    for k, U in enumerate(U_list):
        X = np.moveaxis(np.tensordot(np.linalg.pinv(U, rcond=_PINV_RCOND), X, axes=(1, k)), 0, k)
    return np.ascontiguousarray(X)


# ---------------------------------------------------------------------------
# 6. error and the whole pipeline
# ---------------------------------------------------------------------------
def tp_error(lpv: Callable, model: TPModel, n_points: int = 1000, seed: int = 0, *,
             points=None, include_grid: bool = True) -> tuple[float, float]:
    """Approximation error of a TP model.

    Parameters
    ----------
    lpv : callable
        The LPV model, as for :func:`sample_lpv` (vectorized calls are tried).
    model : TPModel
    n_points : int
        Random points, uniform in the domain, drawn with
        ``numpy.random.default_rng(seed)`` (ignored when ``points`` is given).
    seed : int
    points : array_like (K, N), optional
        Evaluate at these points instead of random ones.
    include_grid : bool
        Add all grid points.

    Returns
    -------
    (max, mean) : floats
        Of the spectral norm ``||S(p) - S_TP(p)||_2``.  At grid points it is the
        representation error (round-off for an exact model); between them linear
        interpolation of non-polynomial weighting functions adds an O(step**2) term.
    """
    if points is not None:
        P = model._check_points(points, "error")
    else:
        if not _is_int(n_points) or n_points < 0:
            raise DomainError(f"n_points must be an int >= 0, got {n_points!r}")
        rng = np.random.default_rng(seed)
        lo = np.array([d[0] for d in model.domain])
        hi = np.array([d[1] for d in model.domain])
        P = lo + (hi - lo) * rng.random((int(n_points), model.n_params))
    if include_grid:
        P = np.vstack([P, _grid_matrix(model.grid_points)])
    if P.shape[0] == 0:
        raise DomainError("no points to evaluate the error at (n_points = 0 and include_grid False)")
    S = _evaluate_lpv(lpv, P)
    if S.shape[1:] != model.core.shape[-2:]:
        raise DimensionError(f"lpv returns shape {S.shape[1:]}, the model has {model.core.shape[-2:]}")
    err = np.linalg.norm(S - model.evaluate_many(P, outside="clamp"), ord=2, axis=(1, 2))
    return float(err.max()), float(err.mean())


def tp_transform(lpv: Callable, domain, grid, *, hull: str = "cno", sv_tol: float = 1e-10,
                 keep=None, dep=None, max_grid_points: int = MAX_GRID_POINTS) -> TPModel:
    """TP model transformation of an LPV model S(p) = [A(p) B(p)].

    Parameters
    ----------
    lpv : callable
        ``lpv(p) -> (n, n+m)`` array for ``p`` of shape (N,); a vectorized
        ``lpv(P)`` for ``P`` (K, N) returning (K, n, n+m) is used when available (see
        :func:`sample_lpv`).
    domain : sequence of N (low, high) pairs
    grid : int or sequence of N ints (>= 2)
    hull : str
        One of :data:`HULLS`.
    sv_tol : float
        Relative singular value tolerance (sv / sv_max) of :func:`hosvd_lpv`.
    keep : int or sequence of N ints, optional
        Singular values kept per parameter (overrides ``sv_tol``).
    dep : array_like of bool (n, n+m, N), optional
        Dependency mask, checked against the samples and used for smaller
        unfoldings (same result).
    max_grid_points : int
        Most grid points allowed (default :data:`MAX_GRID_POINTS`); more is a
        DomainError before anything is sampled.

    Returns
    -------
    TPModel
        Its core is the samples projected with the pseudo-inverses of the hull's
        weight matrices (:func:`core_tensor`).  For ``box``, whose multilinear
        weights can be rank-deficient, the vertex systems are instead the images of
        the box corners: the projection on the basis ``[1, Y]`` of the weight points,
        mapped to the corners (the same model at the grid points).

    Examples
    --------
    >>> import numpy as np
    >>> def lpv(p):
    ...     return np.array([[0.0, 1.0, 0.0], [-p[0], -1.0, 1.0]])
    >>> m = tp_transform(lpv, [(-1.0, 1.0)], 11)
    >>> m.n_vertices, round(float(m.vertices()[0][0][1, 0]), 12)   # weight 1 at p = -1 first
    (2, 1.0)
    """
    dom = _check_domain(domain)
    g = _check_grid(grid, len(dom))
    check_grid_points(g, len(dom), max_grid_points)
    h = _check_hull(hull)
    _check_sv_tol(sv_tol)
    if keep is not None:
        keeps = _per_param_ints(keep, len(dom), "keep", 1)
        for k, (kk, gk) in enumerate(zip(keeps, g)):
            if kk > gk:
                raise DomainError(f"keep[{k}] = {kk} is out of range; allowed 1..{gk} (grid[{k}])")
    samples = sample_lpv(lpv, dom, g, dep, max_grid_points=max_grid_points)
    hs = hosvd_lpv(samples, dep=dep, sv_tol=sv_tol, keep=keep)
    hulls = [_hull(U, h, raw[:U.shape[1]]) for U, raw in zip(hs.U, hs.raw_singular_values)]
    Ws = [w for w, _, _ in hulls]
    if h == "box":   # rank-deficient weights: the vertices are the box corners' images
        core = core_tensor(samples, [z for _, z, _ in hulls])
        for k, (_, _, TZ) in enumerate(hulls):
            core = np.moveaxis(np.tensordot(TZ, core, axes=(1, k)), 0, k)
        core = np.ascontiguousarray(core)
    else:
        core = core_tensor(samples, Ws)
    return TPModel(dom, g, Ws, core, hs.singular_values, h, lpv=lpv)
