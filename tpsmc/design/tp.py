"""TP model transformation: an LPV model S(p) = [A(p) B(p)] as a convex polytope.

The transformation (Baranyi's TP model transformation, docs/method.md) writes a
parameter-varying system matrix as a convex combination of constant vertex
systems,

    S(p) ~= sum_{i1..iN} w_{1,i1}(p_1) ... w_{N,iN}(p_N) S_{i1..iN},

with one set of weighting functions per parameter.  It is a pipeline of pure
functions, each usable on its own:

1. :func:`sample_lpv` samples S on a rectangular grid (both ends included);
2. :func:`hosvd_lpv` does the HOSVD along the parameter modes only and keeps the
   singular values above a relative tolerance (or a given number per mode);
3. :func:`tpsmc.design.hulls.hull_transform` turns each mode's singular vectors into
   sum-normalized, non-negative weighting functions, as tight as the hull type asks;
4. :func:`core_tensor` projects the samples with the pseudo-inverses of the
   transformed weight matrices: the vertex systems;
5. :func:`tp_error` measures ``max`` and ``mean`` of ``||S(p) - S_TP(p)||_2``.

:func:`tp_transform` runs all of them and returns a :class:`~tpsmc.runtime.tp_model.TPModel`,
whose :meth:`~tpsmc.runtime.tp_model.TPModel.vertex_weights` is the cheap run-time part (pure
Python, a few microseconds for one parameter).

Modules.  This module is the transformation (the pipeline above); the hulls are
:mod:`tpsmc.design.hulls` (their linear programs :mod:`tpsmc.design.lp`); the model it
returns lives in :mod:`tpsmc.runtime.tp_model` (numpy only: the run-time part that the
controller FMU bundles) and is re-exported here (``from tpsmc.design.tp import
TPModel``).  Imports go one way: ``tp -> hulls -> lp``, each to ``tp_model``.

Conventions
-----------
Vertex order
    As the model defines it (:mod:`tpsmc.runtime.tp_model`, Conventions): C order of the
    vertex multi-indices ``(i1, ..., iN)``, the first N axes of :func:`core_tensor`.
Weighting functions and hull types
    See :mod:`tpsmc.design.hulls`.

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

from ..runtime.checks import is_int
from ..runtime.errors import DimensionError, DomainError, ModelError
from ..runtime.tp_model import (HULLS, TPModel, WeightTable, check_domain, check_grid,
                                check_hull, make_grid, per_param_ints)
from .hulls import fix_signs, hull_basis

__all__ = [
    "HULLS",
    "HOSVDResult",
    "TPModel",
    "WeightTable",
    "core_tensor",
    "hosvd_lpv",
    "make_grid",
    "MAX_GRID_POINTS",
    "check_grid_points",
    "sample_lpv",
    "tp_error",
    "tp_transform",
]

# singular values of a weight matrix below this (relative) count as zero in the
# pseudo-inverse (box weights can be rank-deficient)
_PINV_RCOND = 1e-10

#: Most grid points (the product of the grid sizes) the TP transformation samples: a
#: bound on its work and memory (both grow with the points; docs/cosimulation.md, "Limits
#: on work"), checked before anything is sampled.  Raise it with ``max_grid_points`` (of
#: :func:`sample_lpv`, :func:`tp_transform`, :func:`tpsmc.design.hull_choice.best_hull`), ``[tp]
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
    g = check_grid(grid, N)
    if not is_int(max_grid_points) or max_grid_points < 1:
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
    check_grid_points(grid, len(check_domain(domain)), max_grid_points)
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
    big SVD many times slower than these.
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
    keeps = None if keep is None else per_param_ints(keep, N, "keep", 1)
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
            Uk = fix_signs(U[:, :r].copy())
        Us.append(Uk)
        svs.append(norm)
        raws.append(s)
        ranks.append(r)
    return HOSVDResult(tuple(Us), tuple(svs), tuple(raws), tuple(ranks))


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
        if not is_int(n_points) or n_points < 0:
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
    dom = check_domain(domain)
    g = check_grid(grid, len(dom))
    check_grid_points(g, len(dom), max_grid_points)
    h = check_hull(hull)
    _check_sv_tol(sv_tol)
    if keep is not None:
        keeps = per_param_ints(keep, len(dom), "keep", 1)
        for k, (kk, gk) in enumerate(zip(keeps, g)):
            if kk > gk:
                raise DomainError(f"keep[{k}] = {kk} is out of range; allowed 1..{gk} (grid[{k}])")
    samples = sample_lpv(lpv, dom, g, dep, max_grid_points=max_grid_points)
    hs = hosvd_lpv(samples, dep=dep, sv_tol=sv_tol, keep=keep)
    hulls = [hull_basis(U, h, raw[:U.shape[1]]) for U, raw in zip(hs.U, hs.raw_singular_values)]
    Ws = [w for w, _, _ in hulls]
    if h == "box":   # rank-deficient weights: the vertices are the box corners' images
        core = core_tensor(samples, [z for _, z, _ in hulls])
        for k, (_, _, TZ) in enumerate(hulls):
            core = np.moveaxis(np.tensordot(TZ, core, axes=(1, k)), 0, k)
        core = np.ascontiguousarray(core)
    else:
        core = core_tensor(samples, Ws)
    return TPModel(dom, g, Ws, core, hs.singular_values, h, lpv=lpv)
