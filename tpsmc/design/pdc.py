"""Parallel distributed compensation (PDC) design by LMIs (SPEC section 3).

Theorems 2 and 3 of Zhao, Sun, Li (2013), after Tanaka and Wang and TPtool's
``lmi_asym_decay`` / ``lmi_input``.  For a polytopic model
``x' = sum_i w_i(p) (A_i x + B_i u)`` find ``X = X^T > 0`` and ``M_i`` (one per
vertex) such that, with ``L_i(X, M) = X A_i^T + A_i X - M^T B_i^T - B_i M``,

* decay rate ``alpha``, every vertex (strict)::

      L_i(X, M_i) + 2 alpha X < 0

* decay rate ``alpha``, every pair ``i < s`` whose weights overlap (non-strict)::

      L_i(X, M_s) + L_s(X, M_i) + 4 alpha X <= 0

* input constraint (Theorem 3), when ``gamma`` and ``phi`` are given::

      phi^2 I <= X,    [[X, M_i^T], [M_i, gamma^2 I]] >= 0

* damping floor ``zeta`` (optional pole region, Chilali and Gahinet 1996): the
  conic sector of half-angle ``theta = arccos(zeta)`` around the negative real
  axis, with ``E = A_i X - B_i M_i`` on every vertex (strict) and
  ``E = (A_i X - B_i M_s + A_s X - B_s M_i) / 2`` on every overlapping pair
  (non-strict)::

      [[sin(theta) (E + E^T),  cos(theta) (E - E^T)],
       [cos(theta) (E^T - E),  sin(theta) (E + E^T)]] < 0

The gains are ``K_i = M_i X^-1`` and the equivalent control is
``u_eq = -(sum_i w_i K_i) x``, so ``V = x^T X^-1 x`` decays at least as
``exp(-2 alpha t)`` and, for ``||x(0)|| <= phi``, ``||u_eq(t)|| <= gamma``.

What the damping floor guarantees
---------------------------------
The sector LMI with ``E = G X`` holds for some ``X > 0`` if and only if every
eigenvalue ``lambda`` of ``G`` lies in the open sector
``Re lambda < 0, |Im lambda| < tan(theta) |Re lambda|``, i.e. has damping
ratio ``> zeta`` (Chilali and Gahinet 1996, LMI regions).  With one common
``X`` for all vertices and pairs it is a *sufficient* condition, more
conservative than the sector alone.  It guarantees:

* every vertex closed-loop matrix ``A_i - B_i K_i`` has its eigenvalues in
  the sector;
* the LMI is affine in ``E``, and the frozen-parameter closed loop
  ``G(p) = sum_i sum_j w_i w_j (A_i - B_i K_j)`` has ``G(p) X`` equal to the
  convex combination ``sum_i w_i^2 E_ii + sum_{i<s} 2 w_i w_s E_is`` of the
  vertex and pair matrices above (non-overlapping pairs have ``w_i w_s = 0``),
  so for every *frozen* ``p`` the eigenvalues of ``G(p)`` lie in the sector
  (the open one: the vertex LMIs are strict and ``sum_i w_i^2 > 0``).  For
  the time-varying LPV system this is a frozen-parameter statement, not a
  bound on the transient: stability and the decay rate come
  from the decay LMIs (the common Lyapunov function), the damping floor only
  shapes the frozen-parameter poles.

The sector LMI is imposed at the slightly smaller half-angle
``theta_d = (1 - DAMPING_MARGIN_REL) theta``.  Because the vertex decay LMI
makes ``E + E^T <= -2 rate X``, the sector LMI at ``theta`` then holds with
margin ``2 rate lambda_min(X) sin(theta - theta_d) / cos(theta_d) > 0``
whatever the solver's accuracy (the same device as the decay margin).

Precision: the sector blocks are real 2n x 2n forms of complex Hermitian
n x n matrices, so every eigenvalue is doubled, and at the optimum the active
ones are doubled zeros.  Clarabel then usually stops at a relative gap of about
1e-7 instead of 1e-8 (status ``optimal_inaccurate``; no solver setting we tried
changes that).  The solution is verified like any other, but the damped gains
are reproducible only to about 1e-5 - 1e-4 (absolute, gains of order 1) under round-off
changes of the vertex matrices, against 1e-6 or better without ``damping``.

Objective (our decision, SPEC section 3 leaves it open)
-------------------------------------------------------
The LMIs alone do not fix a solution, and the obvious objective, the largest
common margin ``t`` with every LMI ``<= -t I``, is ill-posed here: the decay
LMIs are homogeneous in ``(X, M)`` so ``t`` is unbounded unless ``X`` is capped,
a cap on ``X`` changes which ``alpha`` are feasible (with ``X <= I`` and
``phi^2 I <= X`` the paper's Figs 3-6 setting becomes infeasible), and the
margin does not pin down ``M``, so an interior-point solver may return
needlessly large gains (the paper's plant has ``B = [0, 0, 3]^T``: ``M``
shapes the third row of every LMI freely).  We solve
instead the *minimum-effort* design::

    minimize   sum_i eta_i
    subject to X >= s I,
               [[X, M_i^T], [M_i, eta_i I]] >= 0          (every vertex)
               eta_i <= gamma^2                            (if gamma, phi given)
               the decay LMIs at the design rate alpha + delta

with ``s = phi^2`` (or ``s = 1`` without the input constraint) and
``delta = DECAY_MARGIN_REL * alpha + DECAY_MARGIN_ABS``.  ``eta_i`` bounds
``max ||K_i x||^2`` over the invariant ellipsoid ``x^T X^-1 x <= 1``, which
contains the ball of radius ``sqrt(s)``: the objective is the worst-case
control effort for initial states in that ball, so the design uses the
smallest gains that meet the decay rate.  The problem is bounded below and
scale-consistent: without the input constraint the gains do not depend on
``s``; with it, ``gamma`` and ``phi`` enter only through ``gamma / phi``.

Imposing the decay LMIs at ``alpha + delta`` makes the strict vertex LMIs at
``alpha`` hold with margin at least ``2 delta lambda_min(X)``, whatever the
solver's accuracy.  The non-strict input constraints are tightened by the
relative amount ``INPUT_MARGIN_REL`` for the same reason.  The problem is
solved on the normalized scale ``X >= I`` and rescaled by ``s`` afterwards.
A minimum-effort design is tight: its certified decay rate is about
``alpha + delta``, not more.

Verification
------------
After solving, ``K_i = M_i X^-1`` is recomputed, ``M_i`` is rebuilt as
``K_i X`` and every LMI is evaluated with numpy.  The *margin* of an LMI is
how far it is from being violated, in the LMI's own units (those of ``X``):

* ``X_posdef``: ``lambda_min(X)``; strict, needs ``> tol``;
* ``decay_vertex``: ``-lambda_max(L_i(X, M_i) + 2 alpha X)``; strict, ``> tol``;
* ``decay_pair``: ``-lambda_max(L_i(X, M_s) + L_s(X, M_i) + 4 alpha X)``;
  ``>= -tol``;
* ``damping_vertex``: ``-lambda_max(S_theta(A_i X - B_i M_i))`` (the sector
  block above); strict, ``> tol``;
* ``damping_pair``: ``-lambda_max(S_theta((A_i X - B_i M_s + A_s X - B_s M_i) / 2))``;
  ``>= -tol``;
* ``input_X``: ``lambda_min(X - phi^2 I)``; ``>= -tol``;
* ``input_M``: ``lambda_min([[X, M_i^T], [M_i, gamma^2 I]])``; ``>= -tol``;

so a margin ``>= 0`` always means "satisfied".  ``tol`` is ``VERIFY_RTOL``
times a norm bound of the LMI's terms.  A design that fails verification with
every solver tried raises :class:`~tpsmc.runtime.errors.InfeasibleDesignError`.

References
----------
G. Zhao, K. Sun, H. Li, The Scientific World Journal 2013, 726963, Theorems 2-3.
K. Tanaka, H. O. Wang, *Fuzzy Control Systems Design and Analysis*, Wiley 2001,
chapter 3 (decay rate and input constraint LMIs).
M. Chilali, P. Gahinet, H-infinity design with pole placement constraints: an
LMI approach, IEEE Trans. Automatic Control 41(3), 358-367, 1996 (LMI regions,
the conic sector).
"""

from __future__ import annotations

import itertools
import math
import numbers
import time
import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..runtime.errors import DimensionError, DomainError, InfeasibleDesignError

__all__ = [
    "PDCDesign", "DecayRateResult", "design_pdc", "max_decay_rate", "overlapping_pairs",
    "verify_pdc", "best_hull", "HullSelection", "ALPHA_MAX", "BEST_MAX_VERTICES",
    "DECAY_MARGIN_REL", "DECAY_MARGIN_ABS", "INPUT_MARGIN_REL", "DAMPING_MARGIN_REL",
    "VERIFY_RTOL",
    "OVERLAP_TOL", "DEFAULT_SOLVERS", "SCS_SETTINGS",
]

#: Relative part of the decay-rate margin: the LMIs are imposed at
#: ``alpha + DECAY_MARGIN_REL * alpha + DECAY_MARGIN_ABS``.
DECAY_MARGIN_REL = 0.01
#: Absolute part of the decay-rate margin (1/s).
DECAY_MARGIN_ABS = 1e-3
#: Relative tightening of ``phi^2 I <= X`` and ``eta_i <= gamma^2``.
INPUT_MARGIN_REL = 1e-6
#: Relative tightening of the damping sector: imposed at the half-angle
#: ``(1 - DAMPING_MARGIN_REL) arccos(damping)``.
DAMPING_MARGIN_REL = 0.01
#: Verification tolerance, relative to a norm bound of each LMI's terms.  The
#: LMIs are evaluated from the recomputed K and X, so the only error left is
#: floating-point rounding (about ``n * 1e-16`` relative): 1e-10 is generous.
VERIFY_RTOL = 1e-10
#: A weight counts as positive above this value (weights lie in [0, 1]).
OVERLAP_TOL = 1e-10
#: Solvers tried in order when ``solver`` is None.
DEFAULT_SOLVERS = ("CLARABEL", "SCS")
#: SCS settings: its default accuracy (1e-4) can return slightly infeasible points.
SCS_SETTINGS = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 50_000}

_FAMILIES = ("X_posdef", "decay_vertex", "decay_pair", "damping_vertex", "damping_pair",
             "input_X", "input_M")
_STRICT = frozenset({"X_posdef", "decay_vertex", "damping_vertex"})
_ACCEPTED_STATUS = ("optimal", "optimal_inaccurate")
_FORMAT = "tpsmc.design.pdc/1"
_OPTIONAL_FLOATS = ("design_rate", "certified_rate", "input_gain_bound", "solve_time",
                    "solver_time")


def _nan_to_none(v: float):
    return None if math.isnan(v) else float(v)


# ---------------------------------------------------------------------------
# result object


@dataclass(frozen=True, eq=False)
class PDCDesign:
    """A verified PDC design: gains, Lyapunov matrix and the checked margins.

    Attributes
    ----------
    K : 3D array, shape (r, m, n)
        Vertex gains ``K_i = M_i X^-1``; the control is ``u = -(sum_i w_i K_i) x``.
    X : 2D array, shape (n, n)
        ``X = X^T > 0``; ``V = x^T X^-1 x`` is the Lyapunov function.
    M : 3D array, shape (r, m, n)
        ``M_i = K_i X`` (recomputed from K and X, as verified).
    alpha, gamma, phi : float (gamma, phi may be None)
        The requested decay rate and input constraint.
    damping : float or None
        The requested damping floor zeta (conic-sector pole region of
        half-angle ``arccos(zeta)``), None when not imposed.
    solver : str
        The cvxpy solver whose solution was accepted.
    status : str
        Its cvxpy status.
    objective : float
        ``sum_i eta_i`` at the solution, in the units of ``X`` (see the module
        docstring); ``eta_i >= max ||K_i x||^2`` over ``x^T X^-1 x <= 1``.
    margins : dict of str to float
        Worst margin per LMI family (``"X_posdef"``, ``"decay_vertex"``,
        ``"decay_pair"``, ``"damping_vertex"``, ``"damping_pair"``,
        ``"input_X"``, ``"input_M"``; families that were not
        imposed are absent).  ``>= 0`` means satisfied; see the module docstring.
    pairs : tuple of (int, int)
        Vertex pairs ``i < s`` whose pair LMI was imposed.
    details : tuple of dict
        One record per LMI: ``{"family", "index", "margin", "tol"}``.
    design_rate : float
        The decay rate the LMIs were imposed at, ``alpha + delta``.
    certified_rate : float
        Largest decay rate for which the LMIs hold at this (X, K): the
        verified guarantee ``V(t) <= V(0) exp(-2 certified_rate t)``.
    input_gain_bound : float
        Guaranteed ``sup ||u_eq(t)|| / ||x(0)||``:
        ``max_i sqrt(lambda_max(K_i X K_i^T) / lambda_min(X))``; the input
        constraint holds for every ``gamma / phi`` at least this large.
    solve_time : float
        Wall-clock seconds of the accepted solve (cvxpy compilation included).
    solver_time : float
        The solver's own time for it, as cvxpy reports it (NaN if unknown).
    """

    K: np.ndarray
    X: np.ndarray
    M: np.ndarray
    alpha: float
    gamma: float | None
    phi: float | None
    solver: str
    status: str
    objective: float
    margins: dict
    pairs: tuple
    details: tuple = ()
    damping: float | None = None
    design_rate: float = math.nan
    certified_rate: float = math.nan
    input_gain_bound: float = math.nan
    solve_time: float = math.nan
    solver_time: float = math.nan

    def __post_init__(self):
        for name in ("K", "X", "M"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.K.ndim != 3 or self.M.shape != self.K.shape:
            raise DimensionError(
                f"K and M must both have shape (r, m, n); got K {self.K.shape}, M {self.M.shape}")
        n = self.K.shape[2]
        if self.X.shape != (n, n):
            raise DimensionError(f"X must have shape ({n}, {n}) to match K; got {self.X.shape}")
        object.__setattr__(self, "pairs", tuple((int(i), int(s)) for i, s in self.pairs))
        object.__setattr__(self, "margins", {str(k): float(v) for k, v in self.margins.items()})
        object.__setattr__(self, "details", tuple(dict(d) for d in self.details))

    @property
    def n_vertices(self) -> int:
        """Number of vertex systems r."""
        return self.K.shape[0]

    @property
    def n_lmis(self) -> int:
        """Number of LMIs of the design (X > 0 included)."""
        return len(self.details)

    def gain(self, w) -> np.ndarray:
        """Blended gain ``sum_i w_i K_i``.

        Parameters
        ----------
        w : array_like, shape (r,) or (..., r)
            Vertex weights (convex weights of the TP model at a point).

        Returns
        -------
        K : array, shape (m, n) or (..., m, n)
        """
        w = np.asarray(w, dtype=float)
        r = self.n_vertices
        if w.ndim == 0 or w.shape[-1] != r:
            raise DimensionError(
                f"weights w must have shape ({r},) or (..., {r}) for {r} vertices; got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise DomainError(f"weights w must be finite; got {w.tolist()}")
        return np.tensordot(w, self.K, axes=([-1], [0]))

    def to_dict(self) -> dict:
        """JSON-able dict: lists and floats; None for ``gamma``/``phi``/``damping`` when absent
        and for an unknown (NaN) optional figure such as ``solver_time``."""
        return {
            "format": _FORMAT,
            "K": self.K.tolist(), "X": self.X.tolist(), "M": self.M.tolist(),
            "alpha": self.alpha, "gamma": self.gamma, "phi": self.phi,
            "solver": self.solver, "status": self.status, "objective": self.objective,
            "margins": dict(self.margins),
            "pairs": [list(p) for p in self.pairs],
            "details": [{"family": d["family"], "index": list(d["index"]),
                         "margin": float(d["margin"]), "tol": float(d["tol"])}
                        for d in self.details],
            "damping": self.damping,
            **{k: _nan_to_none(getattr(self, k)) for k in _OPTIONAL_FLOATS},
        }

    @classmethod
    def from_dict(cls, data: dict) -> "PDCDesign":
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict):
            raise TypeError(f"from_dict expects a dict, got {type(data).__name__}")
        fmt = data.get("format", _FORMAT)
        if fmt != _FORMAT:
            raise DomainError(f"unknown PDC design format {fmt!r}; allowed: {_FORMAT!r}")
        required = ("K", "X", "M", "alpha", "gamma", "phi", "solver", "status",
                    "objective", "margins", "pairs")
        missing = [k for k in required if k not in data]
        if missing:
            raise DomainError(f"PDC design dict lacks the keys {missing}")
        opt = {k: math.nan if data[k] is None else data[k]
               for k in _OPTIONAL_FLOATS if k in data}
        damping = data.get("damping")
        details = tuple({"family": d["family"], "index": tuple(int(i) for i in d["index"]),
                         "margin": float(d["margin"]), "tol": float(d["tol"])}
                        for d in data.get("details", ()))
        return cls(
            K=np.asarray(data["K"], dtype=float), X=np.asarray(data["X"], dtype=float),
            M=np.asarray(data["M"], dtype=float), alpha=float(data["alpha"]),
            gamma=None if data["gamma"] is None else float(data["gamma"]),
            phi=None if data["phi"] is None else float(data["phi"]),
            solver=str(data["solver"]), status=str(data["status"]),
            objective=float(data["objective"]), margins=dict(data["margins"]),
            pairs=tuple(tuple(p) for p in data["pairs"]), details=details,
            damping=None if damping is None else float(damping),
            **{k: float(v) for k, v in opt.items()})


# ---------------------------------------------------------------------------
# input handling


def _check_matrix(name: str, a, shape: tuple | None = None) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DimensionError(f"{name} must be a numeric array; got {a!r} ({exc})") from None
    if shape is not None and arr.shape != shape:
        raise DimensionError(f"{name} has shape {arr.shape}; expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise DomainError(f"{name} must have finite entries only; got {arr.tolist()}")
    return arr


def _stacked(A, B) -> tuple[np.ndarray, np.ndarray]:
    A = _check_matrix("A", A)
    if A.ndim != 3 or A.shape[1] != A.shape[2] or A.shape[0] < 1 or A.shape[1] < 1:
        raise DimensionError(
            f"stacked vertex matrices A must have shape (r, n, n) with r, n >= 1; got {A.shape}")
    r, n, _ = A.shape
    B = _check_matrix("B", B)
    if B.shape == (r, n):
        B = B[:, :, None]
    if B.ndim != 3 or B.shape[:2] != (r, n) or B.shape[2] < 1:
        raise DimensionError(
            f"stacked vertex matrices B must have shape ({r}, {n}, m) to match A {A.shape}; "
            f"got {B.shape}")
    return A, B


def _safe_ndim(a) -> int:
    """ndim of ``a`` as an array, or -1 when it is ragged (e.g. a pair (A_i, B_i))."""
    try:
        return np.asarray(a, dtype=float).ndim
    except (TypeError, ValueError):
        return -1


def _vertices(obj) -> tuple[np.ndarray, np.ndarray, Any]:
    """(A (r,n,n), B (r,n,m), U or None) from a TP model, pairs or stacked arrays."""
    if hasattr(obj, "vertex_matrices") and callable(obj.vertex_matrices):
        A, B = obj.vertex_matrices()
        A, B = _stacked(A, B)
        return A, B, getattr(obj, "U", None)
    if isinstance(obj, np.ndarray) or not isinstance(obj, Sequence) or len(obj) == 0:
        raise DimensionError(
            "model_or_vertices must be a TP model (with vertex_matrices()), a non-empty "
            "sequence of (A_i, B_i) pairs or a tuple (A, B) of stacked arrays of shapes "
            f"(r, n, n) and (r, n, m); got {type(obj).__name__}")
    if len(obj) == 2 and _safe_ndim(obj[0]) == 3:
        A, B = _stacked(obj[0], obj[1])
        return A, B, None
    As, Bs = [], []
    for i, pair in enumerate(obj):
        if not isinstance(pair, (Sequence, np.ndarray)) or len(pair) != 2:
            raise DimensionError(
                f"vertex {i} must be a pair (A_i, B_i); got {type(pair).__name__}"
                + (f" of length {len(pair)}" if hasattr(pair, "__len__") else ""))
        a = _check_matrix(f"A_{i}", pair[0])
        b = _check_matrix(f"B_{i}", pair[1])
        if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
            raise DimensionError(f"A_{i} must be a square (n, n) matrix; got shape {a.shape}")
        if b.ndim == 1:
            b = b[:, None]
        if b.ndim != 2 or b.shape[0] != a.shape[0] or b.shape[1] < 1:
            raise DimensionError(
                f"B_{i} must have shape ({a.shape[0]}, m) to match A_{i}; got {b.shape}")
        if As and (a.shape != As[0].shape or b.shape != Bs[0].shape):
            raise DimensionError(
                f"vertex {i} has A_{i} {a.shape}, B_{i} {b.shape}; expected the sizes of "
                f"vertex 0: A_0 {As[0].shape}, B_0 {Bs[0].shape}")
        As.append(a)
        Bs.append(b)
    return np.stack(As), np.stack(Bs), None


def _check_scalar(name: str, value, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DomainError(f"{name} must be a real number; got {value!r}")
    v = float(value)
    ok = math.isfinite(v) and (v > 0 if positive else v >= 0)
    if not ok:
        allowed = "finite and > 0" if positive else "finite and >= 0"
        raise DomainError(f"{name} must be {allowed}; got {value!r}")
    return v


def _check_damping(value) -> float | None:
    if value is None:
        return None
    allowed = "a real number in the open interval (0, 1) (a damping-ratio floor zeta), or None"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DomainError(f"damping must be {allowed}; got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and 0.0 < v < 1.0):
        raise DomainError(f"damping must be {allowed}; got {value!r}")
    return v


def overlapping_pairs(U, tol: float = OVERLAP_TOL) -> list[tuple[int, int]]:
    """Vertex pairs ``i < s`` whose TP weights are both positive somewhere.

    Parameters
    ----------
    U : sequence of 2D arrays, shapes (grid_k, I_k)
        Sampled weighting functions of each parameter; vertex weights are
        ``w_i(p) = prod_k U_k(p_k)[i_k]`` with the linear vertex index in C
        order over ``(i_1, ..., i_N)``.
    tol : float
        A weight counts as positive above ``tol``.

    Returns
    -------
    list of (int, int)

    Notes
    -----
    The weights are evaluated between the grid points by linear interpolation
    (SPEC section 2), so two weighting functions overlap on a grid segment
    ``[g, g+1]`` when each is positive at one of its ends, even if they are
    never positive at the same grid point.  We count those pairs too: that is
    a superset of "``w_i w_s > 0`` at some grid point" and the right set for the
    interpolated weights.  The product over parameters separates per mode, so
    no product grid is built.
    """
    mats = []
    for k, u in enumerate(U):
        u = _check_matrix(f"U[{k}]", u)
        if u.ndim != 2 or u.shape[0] < 1 or u.shape[1] < 1:
            raise DimensionError(f"U[{k}] must have shape (grid_k, I_k); got {u.shape}")
        pos = u > tol
        if u.shape[0] > 1:
            seg = pos[:-1] | pos[1:]          # positive somewhere on segment [g, g+1]
        else:
            seg = pos
        mats.append((seg.T.astype(np.int64) @ seg.astype(np.int64)) > 0)  # (I_k, I_k)
    if not mats:
        raise DimensionError("U must hold at least one weight matrix")
    # C-order linear index: the Kronecker product of the per-mode overlap matrices
    overlap = mats[0]
    for mk in mats[1:]:
        overlap = np.kron(overlap, mk)
    return [(int(i), int(s)) for i, s in np.argwhere(np.triu(overlap, 1))]


def _resolve_pairs(pairs, r: int, U) -> tuple[tuple[int, int], ...]:
    all_pairs = tuple(itertools.combinations(range(r), 2))
    if isinstance(pairs, str):
        if pairs == "all":
            return all_pairs
        if pairs == "overlap":
            if U is None:
                return all_pairs
            sizes = [np.shape(u)[1] if np.ndim(u) == 2 else -1 for u in U]
            if math.prod(sizes) != r:
                raise DimensionError(
                    f"the TP model's weight matrices U have {sizes} columns, whose product "
                    f"must equal the number of vertices {r}")
            return tuple(overlapping_pairs(U))
        raise DomainError(
            f"pairs must be 'overlap', 'all' or a list of (i, s) vertex pairs; got {pairs!r}")
    try:
        items = list(pairs)
    except TypeError:
        raise DomainError(
            f"pairs must be 'overlap', 'all' or a list of (i, s) vertex pairs; got {pairs!r}"
        ) from None
    out = set()
    for p in items:
        ok = (isinstance(p, (Sequence, np.ndarray)) and len(p) == 2
              and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in p))
        if not ok:
            raise DomainError(f"each entry of pairs must be a pair of vertex indices; got {p!r}")
        i, s = int(p[0]), int(p[1])
        if not (0 <= i < r and 0 <= s < r) or i == s:
            raise DomainError(
                f"pair {p!r} must hold two different vertex indices in [0, {r - 1}]")
        out.add((min(i, s), max(i, s)))
    return tuple(sorted(out))


def _resolve_solvers(solver) -> tuple[str, ...]:
    import cvxpy as cp

    installed = set(cp.installed_solvers())
    if solver is None:
        names = tuple(s for s in DEFAULT_SOLVERS if s in installed)
        if not names:
            raise DomainError(
                f"none of the default solvers {DEFAULT_SOLVERS} is installed; "
                f"installed: {sorted(installed)}")
        return names
    if not isinstance(solver, str):
        raise DomainError(f"solver must be None or a cvxpy solver name; got {solver!r}")
    name = solver.upper()
    if name not in installed:
        raise DomainError(
            f"solver {solver!r} is not an installed cvxpy solver; installed: {sorted(installed)}")
    return (name,)


# ---------------------------------------------------------------------------
# the SDP


def _sym_basis(n: int) -> np.ndarray:
    """Basis of the symmetric n x n matrices: e_a e_b^T + e_b e_a^T (a < b), e_a e_a^T."""
    idx = [(a, b) for a in range(n) for b in range(a, n)]
    E = np.zeros((len(idx), n, n))
    for k, (a, b) in enumerate(idx):
        E[k, a, b] = E[k, b, a] = 1.0
    return E


def _sector(E: np.ndarray, sin_t: float, cos_t: float) -> np.ndarray:
    """Conic-sector block of Chilali and Gahinet for ``E`` of shape (..., n, n)::

        [[sin_t (E + E^T), cos_t (E - E^T)], [cos_t (E^T - E), sin_t (E + E^T)]]
    """
    Et = np.swapaxes(E, -1, -2)
    sym, skew = sin_t * (E + Et), cos_t * (E - Et)
    return np.concatenate([np.concatenate([sym, skew], axis=-1),
                           np.concatenate([-skew, sym], axis=-1)], axis=-2)


def _build(A, B, rate: float, pairs, ratio2: float | None, objective: str, sector=None):
    """The normalized SDP (X >= I); ratio2 = (gamma / phi)^2 or None; sector =
    ``(sin theta_d, cos theta_d)`` of the damping sector, or None.

    The LMIs are affine in ``z = [x, vec M_0, ..., vec M_{r-1}, eta]`` (``x``: the
    coordinates of X in :func:`_sym_basis`).  Their coefficient matrices are
    assembled here with numpy into one sparse matrix, so that cvxpy compiles one
    sparse product per LMI instead of a tree of small matrix products (about
    3x faster compilation, which dominates the solve time).
    Every block is written as ``S_k(z) >= 0`` (the negative-semidefinite decay
    LMIs with their sign flipped).  Returns the problem and ``values()`` ->
    ``(X, M)`` as numpy arrays (None without a solution).
    """
    import cvxpy as cp
    import scipy.sparse as sp

    r, n, _ = A.shape
    m = B.shape[2]
    EX = _sym_basis(n)                               # (nx, n, n)
    EM = np.eye(m * n).reshape(m * n, m, n)          # (m n, m, n), C order
    nx, nm = len(EX), m * n
    n_var = nx + r * nm + r + (1 if objective == "max" else 0)
    col_x = np.arange(nx)

    def col_m(i):
        return nx + i * nm + np.arange(nm)

    col_eta = nx + r * nm + np.arange(r)

    def vecs(mats):                                  # (k, d, d) -> (d*d, k)
        return mats.reshape(len(mats), -1).T

    # images of the basis: X -> A_i X + X A_i^T, X -> X, M -> B_i M + M^T B_i^T
    GX = [vecs(A[i] @ EX + EX @ A[i].T) for i in range(r)]
    GI = vecs(EX)
    GM = [vecs(B[i] @ EM + np.transpose(B[i] @ EM, (0, 2, 1))) for i in range(r)]

    rows, cols, vals, const, sizes = [], [], [], [], []
    offset = 0

    def add_block(d, parts, g):
        nonlocal offset
        for coef, cidx in parts:
            rr, cc = np.nonzero(coef)
            rows.append(offset + rr)
            cols.append(cidx[cc])
            vals.append(coef[rr, cc])
        const.append(g.reshape(-1))
        sizes.append(d)
        offset += d * d

    lower = 1.0 + INPUT_MARGIN_REL if ratio2 is not None else 1.0
    add_block(n, [(GI, col_x)], -lower * np.eye(n))                     # X - lower I >= 0
    zero_n = np.zeros((n, n))
    for i in range(r):                                                    # -(L_i + 2 rate X)
        add_block(n, [(-(GX[i] + 2.0 * rate * GI), col_x), (GM[i], col_m(i))], zero_n)
    for i, s in pairs:                                                    # -(pair + 4 rate X)
        add_block(n, [(-(GX[i] + GX[s] + 4.0 * rate * GI), col_x),
                      (GM[i], col_m(s)), (GM[s], col_m(i))], zero_n)
    if sector is not None:                                                # -S(A X - B M) >= 0
        SX = [vecs(_sector(A[i] @ EX, *sector)) for i in range(r)]
        SM = [vecs(_sector(B[i] @ EM, *sector)) for i in range(r)]
        zero_2n = np.zeros((2 * n, 2 * n))
        for i in range(r):
            add_block(2 * n, [(-SX[i], col_x), (SM[i], col_m(i))], zero_2n)
        for i, s in pairs:                                                # E = (E_is + E_si) / 2
            add_block(2 * n, [(-0.5 * (SX[i] + SX[s]), col_x),
                              (0.5 * SM[i], col_m(s)), (0.5 * SM[s], col_m(i))], zero_2n)
    d = n + m
    big = np.zeros((nx, d, d))
    big[:, :n, :n] = EX
    BX = vecs(big)
    big = np.zeros((nm, d, d))
    big[:, n:, :n] = EM
    big[:, :n, n:] = np.transpose(EM, (0, 2, 1))
    BM = vecs(big)
    big = np.zeros((1, d, d))
    big[0, n:, n:] = np.eye(m)
    BE = vecs(big)
    for i in range(r):                                                    # [[X, M^T], [M, eta I]]
        add_block(d, [(BX, col_x), (BM, col_m(i)), (BE, col_eta[i:i + 1])], np.zeros((d, d)))

    F = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(offset, n_var))
    g = np.concatenate(const)
    z = cp.Variable(n_var, name="z")
    cons, o = [], 0
    for d in sizes:
        expr = F[o:o + d * d] @ z + g[o:o + d * d]
        cons.append(cp.reshape(expr, (d, d), order="C") >> 0)
        o += d * d
    eta = z[col_eta[0]:col_eta[-1] + 1]
    if objective == "sum":
        if ratio2 is not None:
            cons.append(eta <= ratio2 * (1.0 - INPUT_MARGIN_REL))
        obj = cp.Minimize(cp.sum(eta))
    else:  # "max": the smallest common effort bound, for diagnosis
        cons.append(eta <= z[n_var - 1])
        obj = cp.Minimize(z[n_var - 1])

    def values():
        if z.value is None:
            return None
        zv = np.asarray(z.value, dtype=float)
        X = np.tensordot(zv[:nx], EX, axes=1)
        M = np.stack([zv[col_m(i)].reshape(m, n) for i in range(r)])
        return X, M

    return cp.Problem(obj, cons), values


def _solve(problem, name: str) -> tuple[str, float, str]:
    """Solve; returns (status, seconds, error message or '').

    cvxpy's "Solution may be inaccurate" warning is silenced: the status is
    returned ("optimal_inaccurate") and every solution is verified afterwards,
    which is what decides.  (Clarabel stops just short of its 1e-8 gap
    tolerance on some damping-sector problems, whose 2n x 2n blocks have
    doubled eigenvalues.)
    """
    import cvxpy as cp

    opts = dict(SCS_SETTINGS) if name == "SCS" else {}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate",
                                    category=UserWarning)
            problem.solve(solver=name, **opts)
    except cp.error.SolverError as exc:
        return "solver_error", time.perf_counter() - t0, str(exc)
    return str(problem.status), time.perf_counter() - t0, ""


# ---------------------------------------------------------------------------
# verification


def _lmax(S) -> float:
    return float(np.linalg.eigvalsh(0.5 * (S + S.T))[-1])


def _lmin(S) -> float:
    return float(np.linalg.eigvalsh(0.5 * (S + S.T))[0])


def verify_pdc(A, B, K, X, *, alpha: float, gamma=None, phi=None, pairs=(),
               damping=None) -> tuple:
    """Evaluate every LMI of SPEC section 3 at ``(X, M_i = K_i X)``.

    Parameters
    ----------
    A : 3D array, shape (r, n, n)
    B : 3D array, shape (r, n, m)
    K : 3D array, shape (r, m, n)
    X : 2D array, shape (n, n)
    alpha, gamma, phi : float
    pairs : sequence of (int, int)
    damping : float, optional
        Damping floor zeta in (0, 1): also evaluate the sector LMIs of
        half-angle ``arccos(zeta)`` (families ``damping_vertex``, ``damping_pair``).

    Returns
    -------
    margins : dict
        Worst margin per family (``>= 0`` satisfied; see the module docstring).
    details : list of dict
        ``{"family", "index", "margin", "tol"}`` per LMI.
    failed : list of str
        Families with an LMI outside its tolerance (strict ones need
        ``margin > tol``, the others ``margin >= -tol``).
    """
    A, B = _stacked(A, B)
    r, n, _ = A.shape
    m = B.shape[2]
    K = _check_matrix("K", K, (r, m, n))
    X = _check_matrix("X", X, (n, n))
    if (gamma is None) != (phi is None):
        raise DomainError(f"give both gamma and phi or neither; got gamma={gamma!r}, phi={phi!r}")
    X = 0.5 * (X + X.T)
    M = K @ X
    nX = np.linalg.norm(X, 2)
    nA = [np.linalg.norm(a, 2) for a in A]
    nBM = [[np.linalg.norm(B[i], 2) * np.linalg.norm(M[j], 2) for j in range(len(A))]
           for i in range(len(A))]
    details = []

    def add(family, index, margin, scale):
        details.append({"family": family, "index": tuple(index), "margin": float(margin),
                        "tol": float(VERIFY_RTOL * scale)})

    def L(i, j):
        E = A[i] @ X - B[i] @ M[j]
        return E + E.T

    def E(i, j):
        return A[i] @ X - B[i] @ M[j]

    add("X_posdef", (), _lmin(X), nX)
    for i in range(len(A)):
        add("decay_vertex", (i,), -_lmax(L(i, i) + 2 * alpha * X),
            2 * nX * (nA[i] + alpha) + 2 * nBM[i][i])
    for i, s in pairs:
        add("decay_pair", (i, s), -_lmax(L(i, s) + L(s, i) + 4 * alpha * X),
            2 * nX * (nA[i] + nA[s] + 2 * alpha) + 2 * (nBM[i][s] + nBM[s][i]))
    if damping is not None:
        theta = math.acos(damping)
        st, ct = math.sin(theta), math.cos(theta)
        for i in range(len(A)):
            add("damping_vertex", (i,), -_lmax(_sector(E(i, i), st, ct)),
                2 * (st + ct) * (nX * nA[i] + nBM[i][i]))
        for i, s in pairs:
            add("damping_pair", (i, s), -_lmax(_sector(0.5 * (E(i, s) + E(s, i)), st, ct)),
                (st + ct) * (nX * (nA[i] + nA[s]) + nBM[i][s] + nBM[s][i]))
    if gamma is not None:
        add("input_X", (), _lmin(X - phi ** 2 * np.eye(n)), max(nX, phi ** 2))
        for i in range(len(A)):
            blk = np.block([[X, M[i].T], [M[i], gamma ** 2 * np.eye(m)]])
            add("input_M", (i,), _lmin(blk), max(nX, gamma ** 2) + np.linalg.norm(M[i], 2))
    margins, failed = {}, []
    for fam in _FAMILIES:
        recs = [d for d in details if d["family"] == fam]
        if not recs:
            continue
        margins[fam] = min(d["margin"] for d in recs)
        if fam in _STRICT:
            bad = any(d["margin"] <= d["tol"] for d in recs)
        else:
            bad = any(d["margin"] < -d["tol"] for d in recs)
        if bad:
            failed.append(fam)
    return margins, details, failed


def _certified_rate(A, B, K, X, pairs) -> float:
    """Largest alpha with every decay LMI satisfied at (X, K)."""
    Xh = np.linalg.cholesky(0.5 * (X + X.T))
    Xhi = np.linalg.inv(Xh)
    M = K @ X

    def L(i, j):
        E = A[i] @ X - B[i] @ M[j]
        return E + E.T

    def rate(S, c):  # S + c alpha X <= 0  <=>  alpha <= -lmax(Xh^-1 S Xh^-T) / c
        return -_lmax(Xhi @ S @ Xhi.T) / c

    rates = [rate(L(i, i), 2.0) for i in range(len(A))]
    rates += [rate(L(i, s) + L(s, i), 4.0) for i, s in pairs]
    return float(min(rates))


def _input_gain_bound(K, X) -> float:
    lmin = _lmin(X)
    return float(max(math.sqrt(max(_lmax(k @ X @ k.T), 0.0) / lmin) for k in K))


# ---------------------------------------------------------------------------
# design


def _attempt(A, B, rate, pairs, ratio2, scale, objective, solvers, check, sector=None):
    """Try the solvers in turn; returns (accepted or None, log of attempts).

    ``check(K, X)`` -> list of failed families.  An accepted attempt is a dict
    with K, X, M, status, solver, time, value.  A clean infeasibility
    certificate stops the loop (another solver would not change it).
    """
    log = []
    for name in solvers:
        t0 = time.perf_counter()
        problem, values = _build(A, B, rate, pairs, ratio2, objective, sector)
        status, seconds, err = _solve(problem, name)
        entry = {"solver": name, "status": status, "time": time.perf_counter() - t0,
                 "error": err, "failed": []}
        log.append(entry)
        sol = values() if status in _ACCEPTED_STATUS else None
        if sol is None:
            if status == "infeasible":
                break
            continue
        Xn = 0.5 * (sol[0] + sol[0].T)
        try:
            np.linalg.cholesky(Xn)
        except np.linalg.LinAlgError:
            entry["failed"] = ["X_posdef"]
            continue
        Kn = np.stack([np.linalg.solve(Xn, mi.T).T for mi in sol[1]])  # M X^-1, X symmetric
        X = scale * Xn
        failed = check(Kn, X)
        entry["failed"] = failed
        if not failed:
            stats = problem.solver_stats
            solver_time = getattr(stats, "solve_time", None) if stats is not None else None
            return {"K": Kn, "X": X, "M": Kn @ X, "status": status, "solver": name,
                    "time": entry["time"], "value": scale * float(problem.value),
                    "solver_time": math.nan if solver_time is None else float(solver_time)}, log
    return None, log


def _log_text(log) -> str:
    parts = []
    for e in log:
        s = f"{e['solver']}: {e['status']}"
        if e["failed"]:
            s += f", verification failed for {', '.join(e['failed'])}"
        if e["error"]:
            s += f" ({e['error'].splitlines()[0][:120]})"
        parts.append(s)
    return "; ".join(parts)


def design_pdc(model_or_vertices, *, alpha, gamma=None, phi=None, solver=None,
               pairs="overlap", damping=None) -> PDCDesign:
    """Design PDC gains by the decay-rate (and input-constraint) LMIs.

    Parameters
    ----------
    model_or_vertices : TPModel, sequence of (A_i, B_i), or tuple (A, B)
        A TP model (anything with ``vertex_matrices() -> (A, B)`` and the
        sampled weights ``U``), a sequence of pairs of 2D arrays
        ``A_i (n, n)``, ``B_i (n, m)``, or stacked arrays ``A (r, n, n)``,
        ``B (r, n, m)``.
    alpha : float
        Decay rate, finite and >= 0: ``V(t) <= V(0) exp(-2 alpha t)``.
    gamma, phi : float, optional
        Input constraint of Theorem 3, ``||u_eq|| <= gamma`` whenever
        ``||x(0)|| <= phi``; give both or neither (both > 0).
    solver : str, optional
        A cvxpy solver name.  Default: Clarabel, then SCS (with tight
        tolerances, :data:`SCS_SETTINGS`) if Clarabel fails or its solution does
        not verify.
    pairs : {"overlap", "all"} or sequence of (int, int)
        Vertex pairs whose pair LMI is imposed.  ``"overlap"``: for a TP model,
        the pairs whose weights overlap (:func:`overlapping_pairs`); for plain
        vertices, all pairs.
    damping : float, optional
        Damping-ratio floor zeta in (0, 1): impose the conic-sector pole
        region of half-angle ``arccos(zeta)`` (Chilali and Gahinet 1996) on
        every vertex closed-loop matrix and every imposed pair (see the module
        docstring for what it guarantees).  None (default): no pole region.

    Returns
    -------
    PDCDesign
        Gains, X, solver status and the verified margins.

    Raises
    ------
    InfeasibleDesignError
        No verified solution; the message names the failing constraint family
        (decay rate, damping or input constraint) and what to relax.
    DimensionError, DomainError
        Invalid arguments (both are ValueError).

    Notes
    -----
    Objective and margins: see the module docstring.

    Examples
    --------
    >>> A = [[[0, 1, 0], [0, 0, 1], [a, -1.5, -1]] for a in (3, -3)]
    >>> B = [[[0], [0], [3]]] * 2
    >>> d = design_pdc((A, B), alpha=1.0, gamma=5.0, phi=0.5)
    >>> d.K.shape, d.margins["decay_vertex"] > 0
    ((2, 1, 3), True)
    """
    _vertices(model_or_vertices)           # argument errors in the documented order
    alpha = _check_scalar("alpha", alpha, positive=False)
    prob = _Problem(model_or_vertices, gamma=gamma, phi=phi, solver=solver, pairs=pairs,
                    damping=damping)
    sol, log = prob.attempt(alpha)
    if sol is None:
        prob.diagnose(alpha, log)
    return prob.design(alpha, sol)


#: Largest decay rate :func:`max_decay_rate` tries by default (1/s).
ALPHA_MAX = 1e4


@dataclass(frozen=True)
class DecayRateResult:
    """The largest decay rate for which :func:`design_pdc` finds verified gains.

    Attributes
    ----------
    rate : float or None
        The largest ``alpha`` found feasible (the lower end of ``bracket``);
        None when even ``alpha = 0`` has no verified design.
    bracket : tuple of (float or None, float or None)
        ``(feasible, infeasible)``: ``design_pdc`` succeeds at the first and fails
        at the second.  The first is None when ``alpha = 0`` fails; the second is
        None when ``alpha_max`` itself is feasible (the search stopped there).
    n_solves : int
        SDP solves, the ones that identify ``limit`` included.
    limit : str
        What stops a higher rate: ``"decay"`` (the decay-rate LMIs of Theorem 2,
        with one common X), ``"input"`` (the input constraint of Theorem 3 with
        ``gamma``, ``phi``), ``"damping"`` (the pole region), or ``"alpha_max"``
        (nothing up to ``alpha_max``).
    gamma, phi, damping : float or None
        The constraints the rate was found under.
    n_vertices, n_pairs : int
        Vertex systems and vertex pairs of the LMIs.
    tol : float
        The bisection's tolerance (see :func:`max_decay_rate`).
    state_scaling : tuple of float or None
        With ``balance=True``: the diagonal ``D`` of the coordinates
        ``x = D x'`` the LMIs were solved in; None otherwise.
    """

    rate: float | None
    bracket: tuple
    n_solves: int
    limit: str
    gamma: float | None = None
    phi: float | None = None
    damping: float | None = None
    n_vertices: int = 0
    n_pairs: int = 0
    tol: float = math.nan
    state_scaling: tuple | None = None

    @property
    def feasible(self) -> bool:
        """A design exists at ``alpha = 0`` (``rate`` is not None)."""
        return self.rate is not None

    def describe(self) -> str:
        """One line: the rate, its bracket, what limits it and the cost."""
        what = {"decay": "the decay-rate LMIs (Theorem 2)",
                "input": "the input constraint (Theorem 3)",
                "damping": "the damping region",
                "alpha_max": "nothing up to alpha_max"}.get(self.limit, self.limit)
        if self.rate is None:
            head = f"none: infeasible at alpha = 0, in {what}"
        else:
            lo, hi = self.bracket
            head = (f"{self.rate:.6g} (feasible {lo:.6g}, infeasible "
                    f"{'-' if hi is None else f'{hi:.6g}'}), limited by {what}")
        return (f"largest feasible decay rate {head}; {self.n_vertices} vertices, "
                f"{self.n_pairs} pairs, {self.n_solves} SDP solves")

    def to_dict(self) -> dict:
        """JSON-able dict (floats, None, lists)."""
        return {"rate": self.rate, "bracket": list(self.bracket), "n_solves": self.n_solves,
                "limit": self.limit, "gamma": self.gamma, "phi": self.phi,
                "damping": self.damping, "n_vertices": self.n_vertices,
                "n_pairs": self.n_pairs, "tol": self.tol,
                "state_scaling": None if self.state_scaling is None else list(self.state_scaling)}

    @classmethod
    def from_dict(cls, data: dict) -> "DecayRateResult":
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict):
            raise TypeError(f"from_dict expects a dict, got {type(data).__name__}")
        missing = [k for k in ("rate", "bracket", "n_solves", "limit") if k not in data]
        if missing:
            raise DomainError(f"decay-rate dict lacks the keys {missing}")
        sc = data.get("state_scaling")
        return cls(rate=data["rate"], bracket=tuple(data["bracket"]),
                   n_solves=int(data["n_solves"]), limit=str(data["limit"]),
                   gamma=data.get("gamma"), phi=data.get("phi"), damping=data.get("damping"),
                   n_vertices=int(data.get("n_vertices", 0)),
                   n_pairs=int(data.get("n_pairs", 0)), tol=float(data.get("tol", math.nan)),
                   state_scaling=None if sc is None else tuple(sc))


def max_decay_rate(model_or_vertices, *, gamma=None, phi=None, damping=None, pairs="overlap",
                   solver=None, tol: float = 1e-3, start: float = 1.0,
                   alpha_max: float = ALPHA_MAX, balance: bool = False) -> DecayRateResult:
    """Largest decay rate ``alpha`` for which :func:`design_pdc` finds verified gains.

    The design figure of a TP model (of its hull): how fast the PDC loop can be
    guaranteed to converge, under the same LMIs, margins, objective, solvers and
    verification as :func:`design_pdc`, so a rate reported here is one
    ``design_pdc(..., alpha=rate)`` accepts.

    Parameters
    ----------
    model_or_vertices : TPModel, sequence of (A_i, B_i), or tuple (A, B)
        As for :func:`design_pdc`: ``A_i (n, n)``, ``B_i (n, m)``, or stacked
        ``A (r, n, n)``, ``B (r, n, m)``.
    gamma, phi : float, optional
        Input constraint of Theorem 3 (both or neither).
    damping : float, optional
        Damping-ratio floor in (0, 1) (the pole region of :func:`design_pdc`).
    pairs : {"overlap", "all"} or sequence of (int, int)
        As for :func:`design_pdc`.
    solver : str, optional
        A cvxpy solver name.  Default: the first installed of
        :data:`DEFAULT_SOLVERS` (Clarabel), the one :func:`design_pdc` tries
        first, so a rate found with it is one ``design_pdc`` accepts with its
        default solvers too.  (``design_pdc``'s fallback, SCS at tight
        tolerances, can take seconds per solve near the boundary, where Clarabel
        sometimes stops with a numerical error.)
    tol : float
        Bisection tolerance, > 0: the search stops when ``hi - lo <= tol *
        max(1, lo)`` (absolute below 1, relative above).
    start : float
        First upper trial, > 0; doubled while feasible.
    alpha_max : float
        Largest rate tried (>= ``start``): a model feasible there reports
        ``limit = "alpha_max"``.
    balance : bool
        Solve in balanced state coordinates ``x = D x'`` (``D`` diagonal, powers
        of two, from ``scipy.linalg.matrix_balance`` of the vertices' largest
        entries): ``A_i' = D^-1 A_i D``, ``B_i' = D^-1 B_i``.  The decay-rate and
        damping LMIs are feasible for one set exactly when for the other
        (``X' = D^-1 X D^-1``, a congruence), so the rate is the model's; the
        solver sees entries of similar size (a model with entries ~1e3 next to 1,
        such as the wing section, makes Clarabel fail in the original
        coordinates).  Not with ``gamma``/``phi``: ``||x(0)|| <= phi`` depends on
        the coordinates.  The rate is then the one ``design_pdc`` accepts for the
        balanced vertices.

    Returns
    -------
    DecayRateResult
        ``rate``, ``bracket``, ``n_solves`` and the limiting family ``limit``.

    Notes
    -----
    Feasibility is monotone in ``alpha`` (a design at ``alpha`` satisfies the
    LMIs of every smaller rate), so bisection applies: ``alpha = 0`` first, then
    ``start, 2 start, ...`` until one fails (or ``alpha_max``), then halving the
    bracket.  At the infeasible end the subsets of :func:`design_pdc`'s
    diagnosis (decay only; decay and damping) tell which family limits.  About
    ``log2(range / tol) + 3`` solves; each is one ``design_pdc`` attempt.

    Examples
    --------
    One scalar vertex ``x' = a x + b u`` under ``||u|| <= gamma`` for ``|x(0)| <=
    phi`` reaches at most ``b gamma / phi - a`` (less the design margins):

    >>> r = max_decay_rate([([[1.0]], [[1.0]])], gamma=2.0, phi=1.0)
    >>> r.limit, round(r.rate, 2)
    ('input', 0.99)
    """
    _vertices(model_or_vertices)
    tol = _check_scalar("tol", tol, positive=True)
    start = _check_scalar("start", start, positive=True)
    alpha_max = _check_scalar("alpha_max", alpha_max, positive=True)
    if alpha_max < start:
        raise DomainError(f"alpha_max must be >= start = {start!r}; got {alpha_max!r}")
    if solver is None:
        solver = _resolve_solvers(None)[0]
    scaling = None
    if balance:
        if gamma is not None or phi is not None:
            raise DomainError(
                f"balance=True needs gamma = phi = None (the input constraint depends on the "
                f"state coordinates); got gamma={gamma!r}, phi={phi!r}")
        A, B, U = _vertices(model_or_vertices)
        pairs = _resolve_pairs(pairs, A.shape[0], U)
        from scipy.linalg import matrix_balance

        _, (d, _) = matrix_balance(np.abs(A).max(axis=0), permute=False, separate=True)
        scaling = tuple(float(v) for v in d)
        model_or_vertices = ((A / d[None, :, None]) * d[None, None, :], B / d[None, :, None])
    prob = _Problem(model_or_vertices, gamma=gamma, phi=phi, solver=solver, pairs=pairs,
                    damping=damping)
    n = 0

    def ok(alpha):
        nonlocal n
        n += 1
        return prob.attempt(alpha)[0] is not None

    def result(rate, bracket, limit):
        return DecayRateResult(rate=rate, bracket=bracket, n_solves=n, limit=limit,
                               gamma=prob.gamma, phi=prob.phi, damping=prob.damping,
                               n_vertices=int(prob.A.shape[0]), n_pairs=len(prob.pairs),
                               tol=tol, state_scaling=scaling)

    if not ok(0.0):
        fam, k = prob.limiting_family(0.0)
        n += k
        return result(None, (None, 0.0), fam)
    lo, hi = 0.0, start
    while ok(hi):
        if hi >= alpha_max:
            return result(hi, (hi, None), "alpha_max")
        lo, hi = hi, min(2.0 * hi, alpha_max)
    while hi - lo > tol * max(1.0, lo):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    fam, k = prob.limiting_family(hi)
    n += k
    return result(lo, (lo, hi), fam)


#: Largest vertex count :func:`best_hull` designs for (more are skipped).
BEST_MAX_VERTICES = 64


@dataclass(frozen=True, eq=False)
class HullSelection:
    """The hull :func:`best_hull` chose, and every candidate's design figure.

    Attributes
    ----------
    hull : str
        The chosen hull type (one of :data:`tpsmc.design.tp.HULLS`).
    keep : tuple of int or None
        The weighting functions per parameter it was built with (the ``keep`` of
        :func:`tpsmc.design.tp.tp_transform`); None: the ranks at ``sv_tol``.
    model : TPModel
        The chosen TP model.
    figure : DecayRateResult
        Its largest feasible decay rate.
    candidates : tuple of dict
        One record per candidate, in the order tried: ``hull``, ``keep`` (list or
        None), ``n_vertices``, ``rate`` (None: infeasible at alpha = 0),
        ``bracket``, ``limit``, ``n_solves``, ``same_as`` (index of an earlier
        candidate with the same weights and vertices, whose figure it shares, or
        None) and ``skipped`` (why it was not designed, or None).
    """

    hull: str
    keep: tuple | None
    model: Any
    figure: DecayRateResult
    candidates: tuple

    def to_dict(self) -> dict:
        """JSON-able dict: the choice, its figure and the candidates (no timings, so
        a design file stays reproducible)."""
        return {"rule": "largest feasible decay rate (tpsmc.design.pdc.best_hull)",
                "hull": self.hull, "keep": None if self.keep is None else list(self.keep),
                "n_vertices": int(self.model.n_vertices), "figure": self.figure.to_dict(),
                "candidates": [dict(c) for c in self.candidates]}


def best_hull(lpv, domain, grid, *, hulls=None, sv_tol: float = 1e-10, keep=None, dep=None,
              gamma=None, phi=None, damping=None, pairs="overlap", solver=None,
              tol: float = 1e-3, max_vertices: int = BEST_MAX_VERTICES,
              max_grid_points: int | None = None) -> HullSelection:
    """The TP model whose hull allows the largest feasible decay rate.

    Every candidate hull type, and every count of weighting functions that
    ``keep`` allows, is transformed (:func:`tpsmc.design.tp.tp_transform`) and judged by
    :func:`max_decay_rate` under the same constraints; the largest rate wins.

    Parameters
    ----------
    lpv : callable
        ``lpv(p) -> (n, n+m)`` for ``p`` of shape (N,), as for ``tp_transform``.
    domain : sequence of N (low, high) pairs
    grid : int or sequence of N ints
    hulls : sequence of str, optional
        Candidate hull types; default all of :data:`tpsmc.design.tp.HULLS`, the default
        ``"cno"`` first.
    sv_tol : float
        Relative singular value tolerance: the ranks ``r_k`` of the model.
    keep : int or sequence of N ints, optional
        The largest number of weighting functions per parameter: parameter ``k``
        is tried with every count from ``min(r_k, keep_k)`` to ``keep_k`` (more
        functions than the rank give more vertices, which can lie closer to the
        model).  Default: the ranks only.
    dep : array_like of bool (n, n+m, N), optional
        Dependency mask, as for ``tp_transform``.
    gamma, phi, damping, pairs, solver, tol
        The constraints and settings of :func:`max_decay_rate` (``gamma``, ``phi``:
        Theorem 3's input constraint; ``damping``: the pole region).
    max_vertices : int
        Candidates with more vertices are skipped (recorded as such).
    max_grid_points : int, optional
        Most grid points sampled (default :data:`tpsmc.design.tp.MAX_GRID_POINTS`); more is
        a DomainError before anything is sampled.

    Returns
    -------
    HullSelection
        The chosen hull, its model and figure, and every candidate's figure.

    Notes
    -----
    Ties (rates within ``tol``, as the bisection cannot tell them apart) go to
    fewer vertices, then to the earlier hull in ``hulls``.  A candidate whose
    weights and vertices equal an earlier one's to 1e-12 (every normal hull of two
    weighting functions is the same closed form) shares its figure.  When no
    candidate is feasible at ``alpha = 0`` the first one is returned (its figure
    says so; :func:`design_pdc` will then explain the failure).
    """
    from .tp import MAX_GRID_POINTS, hosvd_lpv, sample_lpv, tp_transform
    from ..runtime.tp_model import HULLS, check_hull, per_param_ints

    if max_grid_points is None:
        max_grid_points = MAX_GRID_POINTS
    if hulls is None:
        hulls = ("cno",) + tuple(h for h in HULLS if h != "cno")
    else:
        hulls = tuple(check_hull(h) for h in hulls)
    if not hulls:
        raise DomainError("hulls must name at least one hull type; allowed: " + ", ".join(HULLS))
    if isinstance(max_vertices, bool) or not isinstance(max_vertices, numbers.Integral) \
            or max_vertices < 1:
        raise DomainError(f"max_vertices must be an integer >= 1; got {max_vertices!r}")
    ranks = hosvd_lpv(sample_lpv(lpv, domain, grid, dep, max_grid_points=max_grid_points),
                      dep=dep, sv_tol=sv_tol).ranks
    if keep is None:
        counts = [None]
    else:
        keeps = per_param_ints(keep, len(ranks), "keep", 1)
        counts = list(itertools.product(*[range(min(r, k), k + 1) for r, k in zip(ranks, keeps)]))
    records, models, figures = [], [], []
    for cnt in counts:
        for hull in hulls:
            rec = {"hull": hull, "keep": None if cnt is None else list(cnt), "n_vertices": None,
                   "rate": None, "bracket": None, "limit": None, "n_solves": 0,
                   "same_as": None, "skipped": None}
            records.append(rec)
            models.append(None)
            figures.append(None)
            try:
                m = tp_transform(lpv, domain, grid, hull=hull, sv_tol=sv_tol, keep=cnt, dep=dep,
                                 max_grid_points=max_grid_points)
            except DomainError as exc:            # e.g. box on too many functions
                rec["skipped"] = str(exc)
                continue
            rec["n_vertices"] = int(m.n_vertices)
            if m.n_vertices > max_vertices:
                rec["skipped"] = f"{m.n_vertices} vertices > max_vertices = {max_vertices}"
                continue
            models[-1] = m
            same = next((i for i, o in enumerate(models[:-1]) if o is not None
                         and figures[i] is not None and _same_model(o, m)), None)
            if same is not None:
                fig = figures[same]
                rec["same_as"] = same
            else:
                fig = max_decay_rate(m, gamma=gamma, phi=phi, damping=damping, pairs=pairs,
                                     solver=solver, tol=tol)
                rec["n_solves"] = fig.n_solves
            figures[-1] = fig
            rec.update(rate=fig.rate, bracket=list(fig.bracket), limit=fig.limit)
    tried = [i for i, f in enumerate(figures) if f is not None]
    if not tried:
        raise DomainError("best_hull: every candidate was skipped: "
                          + "; ".join(f"{r['hull']} {r['keep']}: {r['skipped']}" for r in records))
    feasible = [i for i in tried if figures[i].rate is not None]
    if feasible:
        top = max(figures[i].rate for i in feasible)
        near = [i for i in feasible if figures[i].rate >= top - tol * max(1.0, top)]
        pick = min(near, key=lambda i: (models[i].n_vertices, i))
    else:
        pick = tried[0]
    cnt = counts[pick // len(hulls)]
    return HullSelection(hull=records[pick]["hull"], keep=None if cnt is None else tuple(cnt),
                         model=models[pick], figure=figures[pick], candidates=tuple(records))


def _same_model(a, b) -> bool:
    """Same weights and vertex systems, to 1e-12 (relative to the core's largest entry)."""
    if len(a.U) != len(b.U) or a.core.shape != b.core.shape:
        return False
    if any(x.shape != y.shape or not np.allclose(x, y, rtol=0.0, atol=1e-12)
           for x, y in zip(a.U, b.U)):
        return False
    scale = max(1.0, float(np.abs(a.core).max()))
    return bool(np.allclose(a.core, b.core, rtol=0.0, atol=1e-12 * scale))


class _Problem:
    """The checked inputs of one design (vertices, pairs, input constraint, damping,
    solvers): :meth:`attempt` solves the SDP of :func:`design_pdc` at one ``alpha``.

    :func:`design_pdc` and :func:`max_decay_rate` both go through it, so the decay
    rate reported by the search is the one ``design_pdc`` accepts.
    """

    def __init__(self, model_or_vertices, *, gamma, phi, solver, pairs, damping):
        A, B, U = _vertices(model_or_vertices)
        if (gamma is None) != (phi is None):
            given, missing = ("gamma", "phi") if phi is None else ("phi", "gamma")
            raise DomainError(
                f"the input constraint needs both gamma and phi; {given} was given but "
                f"{missing} is None (give both, or neither for the decay-rate design only)")
        if gamma is not None:
            gamma = _check_scalar("gamma", gamma, positive=True)
            phi = _check_scalar("phi", phi, positive=True)
        self.A, self.B = A, B
        self.gamma, self.phi = gamma, phi
        self.damping = _check_damping(damping)
        self.pairs = _resolve_pairs(pairs, A.shape[0], U)
        self.solvers = _resolve_solvers(solver)
        self.sector = None
        if self.damping is not None:
            theta_d = (1.0 - DAMPING_MARGIN_REL) * math.acos(self.damping)
            self.sector = (math.sin(theta_d), math.cos(theta_d))
        has_input = gamma is not None
        self.ratio2 = (gamma / phi) ** 2 if has_input else None
        self.scale = phi ** 2 if has_input else 1.0

    @staticmethod
    def rate(alpha: float) -> float:
        """The rate the LMIs are imposed at: ``alpha + delta``."""
        return alpha + (DECAY_MARGIN_REL * alpha + DECAY_MARGIN_ABS)

    def attempt(self, alpha: float, *, decay_only: bool = False, with_damping: bool = True):
        """Solve at ``alpha``: ``(solution or None, log)`` (see :func:`_attempt`).

        ``decay_only`` drops the input constraint, ``with_damping=False`` the
        pole region (both as :func:`_diagnose` does to find the failing family).
        """
        A, B, pairs = self.A, self.B, self.pairs
        gamma, phi = (None, None) if decay_only else (self.gamma, self.phi)
        damping = self.damping if with_damping else None
        ratio2 = None if decay_only else self.ratio2
        scale = 1.0 if decay_only else self.scale

        def check(K, X):
            return verify_pdc(A, B, K, X, alpha=alpha, gamma=gamma, phi=phi, pairs=pairs,
                              damping=damping)[2]

        return _attempt(A, B, self.rate(alpha), pairs, ratio2, scale, "sum", self.solvers,
                        check, self.sector if with_damping else None)

    def diagnose(self, alpha: float, log):
        """Raise the :class:`InfeasibleDesignError` of a failed attempt at ``alpha``."""
        _diagnose(self.A, self.B, alpha, self.gamma, self.phi, self.rate(alpha), self.pairs,
                  self.solvers, log, self.damping, self.sector)

    def limiting_family(self, alpha: float) -> tuple[str, int]:
        """The family that fails at an infeasible ``alpha`` (``"decay"``,
        ``"damping"`` or ``"input"``), and the number of SDP solves it took."""
        if self.gamma is None and self.damping is None:
            return "decay", 0
        n = 1
        if self.attempt(alpha, decay_only=True, with_damping=False)[0] is None:
            return "decay", n
        if self.damping is not None:
            if self.gamma is None:
                return "damping", n
            n += 1
            if self.attempt(alpha, decay_only=True)[0] is None:
                return "damping", n
        return "input", n

    def design(self, alpha: float, sol) -> "PDCDesign":
        """The :class:`PDCDesign` of an accepted solution at ``alpha``."""
        A, B, pairs = self.A, self.B, self.pairs
        K, X = sol["K"], sol["X"]
        margins, details, _ = verify_pdc(A, B, K, X, alpha=alpha, gamma=self.gamma,
                                         phi=self.phi, pairs=pairs, damping=self.damping)
        return PDCDesign(
            K=K, X=X, M=K @ X, alpha=alpha, gamma=self.gamma, phi=self.phi,
            solver=sol["solver"], status=sol["status"], objective=sol["value"],
            margins=margins, pairs=pairs, details=tuple(details), damping=self.damping,
            design_rate=self.rate(alpha), certified_rate=_certified_rate(A, B, K, X, pairs),
            input_gain_bound=_input_gain_bound(K, X), solve_time=sol["time"],
            solver_time=sol["solver_time"])


def _diagnose(A, B, alpha, gamma, phi, rate, pairs, solvers, log, damping=None, sector=None):
    """Find the failing family by re-solving subsets; always raises."""
    main = _log_text(log)
    pair_note = f" ({len(A)} vertex and {len(pairs)} pair LMIs were imposed)"

    def decay_check(K, X):
        return verify_pdc(A, B, K, X, alpha=alpha, pairs=pairs)[2]

    def damped_check(K, X):
        return verify_pdc(A, B, K, X, alpha=alpha, pairs=pairs, damping=damping)[2]

    def decay_error(attempts):
        return InfeasibleDesignError(
            f"PDC design failed in the decay-rate LMIs (Theorem 2) at alpha = {alpha!r} "
            f"(imposed at {rate:.6g}, the strictness margin included): no verified solution "
            f"without the input constraint ({attempts}). Relax: lower alpha; the vertex "
            f"systems must be stabilizable with one common Lyapunov matrix{pair_note}.",
            family="decay", suggestion="lower alpha")

    if gamma is None and damping is None:  # the problem solved was the decay problem itself
        raise decay_error(main)
    dec, dlog = _attempt(A, B, rate, pairs, None, 1.0, "sum", solvers, decay_check)
    if dec is None:
        raise decay_error(_log_text(dlog))
    if damping is not None:
        if gamma is None:  # the problem solved was decay + damping
            dmp, dmlog = None, log
        else:
            dmp, dmlog = _attempt(A, B, rate, pairs, None, 1.0, "sum", solvers, damped_check,
                                  sector)
        if dmp is None:
            raise InfeasibleDesignError(
                f"PDC design failed in the damping (pole-region) LMIs: the decay-rate LMIs "
                f"alone are feasible at alpha = {alpha!r}, but not together with the conic "
                f"sector of damping ratio >= {damping!r} (half-angle "
                f"{math.degrees(math.acos(damping)):.4g} deg) on the vertex and pair "
                f"closed-loop matrices with one common X{pair_note}, without the input "
                f"constraint ({_log_text(dmlog)}). Relax: lower damping (or lower alpha).",
                family="damping", suggestion="lower damping")
    # decay (and damping) feasible; phi^2 I <= X alone always is (the LMIs are
    # homogeneous), so the input constraint fails through [[X, M_i^T], [M_i, gamma^2 I]] >= 0.
    mm, _ = _attempt(A, B, rate, pairs, None, 1.0, "max", solvers, damped_check, sector)
    lmis = "decay-rate LMIs" if damping is None else "decay-rate and damping LMIs"
    at = f"alpha = {alpha!r}" + ("" if damping is None else f", damping = {damping!r}")
    relax = ("raise gamma, lower phi, or lower alpha" if damping is None
             else "raise gamma, lower phi, lower alpha, or lower damping")
    need = ""
    if mm is not None:
        ratio = math.sqrt(max(mm["value"], 0.0))  # min over X >= I of max_i ||K_i X K_i^T||
        need = (f"; at this {'alpha' if damping is None else 'alpha and damping'} it needs "
                f"gamma / phi >= {ratio:.4g} (got {gamma / phi:.4g}): "
                f"gamma >= {ratio * phi:.4g} at phi = {phi!r}, or phi <= {gamma / ratio:.4g} "
                f"at gamma = {gamma!r}")
        if ratio < gamma / phi * (1.0 - 1e-3):
            raise InfeasibleDesignError(
                f"PDC design failed: the input-constrained problem (gamma = {gamma!r}, "
                f"phi = {phi!r}, alpha = {alpha!r}) gave no verified solution ({main}), "
                f"although the {lmis} alone need only gamma / phi >= {ratio:.4g}: "
                f"a numerical failure. Relax: raise gamma or lower phi a little, lower "
                f"alpha{'' if damping is None else ' or damping'}, or try another solver.",
                family="input", suggestion=relax)
    raise InfeasibleDesignError(
        f"PDC design failed in the input constraint (Theorem 3: phi^2 I <= X and "
        f"[[X, M_i^T], [M_i, gamma^2 I]] >= 0) with gamma = {gamma!r}, phi = {phi!r}: the "
        f"{lmis} alone are feasible at {at}, the input constraint is "
        f"not ({main}){need}. Relax: {relax}.",
        family="input", suggestion=relax)
