"""Convex hull manipulation of the weighting functions of one parameter.

The third step of the TP model transformation (:mod:`tpsmc.design.tp`): the
singular vectors of one parameter's HOSVD are turned into sum-normalized,
non-negative weighting functions, as tight around the sampled points as the hull
type asks (:func:`hull_transform`).  The CNO, IRNO and CLOSE hulls solve small
linear programs (:mod:`tpsmc.design.lp`).

Conventions
-----------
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
        the PDC LMIs, :func:`tpsmc.design.decay.max_decay_rate`; figures and reasons in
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

import numpy as np

from ..runtime.errors import DimensionError, DomainError, ModelError
from ..runtime.tp_model import check_hull
from .lp import HullLP

__all__ = ["hull_transform", "hull_basis", "fix_signs"]

# the constant function counts as lying in span(U) when the centred U has a
# singular value below this (relative to U's largest)
_SPAN_TOL = 1e-8
# a weight matrix whose smallest singular value is below this (relative) does not
# represent the model (its columns are dependent)
_RANK_TOL = 1e-8
# largest box hull: 2**_BOX_MAX_DIM weighting functions for one parameter
_BOX_MAX_DIM = 10



def fix_signs(U: np.ndarray) -> np.ndarray:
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
    return fix_signs(np.column_stack(cols))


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
    lp = HullLP(Z, q, seed_rows=[i for st in starts for i in st] + [int(i) for i in seed])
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
        _, (t, c, sc) = _end_search(Z[idx], q, W[idx], HullLP(Z[idx], q), M)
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


#: Weights within this of a column's largest count as its peak (the first of them is
#: taken): the order of the columns does not hang on round-off between equal peaks (an
#: even function's weighting function peaks at both ends of its interval).
PEAK_TOL = 1e-9


def _column_order(W: np.ndarray) -> np.ndarray:
    """The canonical order of the weighting functions: by where each first comes within
    :data:`PEAK_TOL` of its largest value, then by their values from the last grid
    point back."""
    peak = np.argmax(W >= W.max(axis=0) - PEAK_TOL, axis=0)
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
    h = check_hull(hull)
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
    W, Z, TZ = hull_basis(U, h, sv)
    G = np.linalg.lstsq(Z, U, rcond=None)[0]          # U = Z G (span{1, Y} holds U)
    return W, TZ @ G


def hull_basis(U: np.ndarray, h: str, sv=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
