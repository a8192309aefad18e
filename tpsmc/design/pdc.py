"""Parallel distributed compensation (PDC) design by LMIs: gains for u_eq = -(sum w_i K_i) x.

Theorems 2 and 3 of Zhao, Sun, Li (2013) (docs/method.md): the LMIs are stated and
checked in :mod:`tpsmc.design.lmis`; this module finds a verified solution
(:func:`design_pdc`: objective, margins, solvers in turn, the diagnosis of an
infeasible design) and holds it (:class:`PDCDesign`).  The largest decay rate a
model allows is :mod:`tpsmc.design.decay`, the choice of the hull by that figure
:mod:`tpsmc.design.hull_choice`.

Objective (our decision, docs/method.md, section 3 leaves it open)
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

(with a bound per input channel: one ``eta_ij`` per vertex and channel,
``[[X, M_i[j]^T], [M_i[j], eta_ij]] >= 0`` and ``eta_ij <= gamma_j^2``)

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

References
----------
Those of :mod:`tpsmc.design.lmis`.
"""

from __future__ import annotations

import itertools
import math
import numbers
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..runtime.errors import DimensionError, DomainError, InfeasibleDesignError
from .lmis import (certified_rate, check_matrix, input_gain_bound, lmi_problem, solve_sdp,
                   stacked, verify_pdc)

__all__ = [
    "PDCDesign", "design_pdc", "overlapping_pairs", "DesignProblem", "vertices_of",
    "check_scalar", "check_gamma", "resolve_pairs", "resolve_solvers", "DECAY_MARGIN_REL", "DECAY_MARGIN_ABS",
    "DAMPING_MARGIN_REL", "OVERLAP_TOL", "DEFAULT_SOLVERS",
]

#: Relative part of the decay-rate margin: the LMIs are imposed at
#: ``alpha + DECAY_MARGIN_REL * alpha + DECAY_MARGIN_ABS``.
DECAY_MARGIN_REL = 0.01
#: Absolute part of the decay-rate margin (1/s).
DECAY_MARGIN_ABS = 1e-3
#: Relative tightening of the damping sector: imposed at the half-angle
#: ``(1 - DAMPING_MARGIN_REL) arccos(damping)``.
DAMPING_MARGIN_REL = 0.01
#: A weight counts as positive above this value (weights lie in [0, 1]).
OVERLAP_TOL = 1e-10
#: Solvers tried in order when ``solver`` is None.
DEFAULT_SOLVERS = ("CLARABEL", "SCS")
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
    alpha, phi : float (phi may be None)
        The requested decay rate and the radius of the initial states.
    gamma : float, tuple of m floats or None
        The requested input bound: the norm form ``||u_eq|| <= gamma``, or a bound per
        input channel ``|u_eq,j| <= gamma[j]``.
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
    gamma: float | tuple | None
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
            "alpha": self.alpha,
            "gamma": list(self.gamma) if isinstance(self.gamma, tuple) else self.gamma,
            "phi": self.phi,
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
            gamma=None if data["gamma"] is None else
            tuple(float(g) for g in data["gamma"]) if isinstance(data["gamma"], list)
            else float(data["gamma"]),
            phi=None if data["phi"] is None else float(data["phi"]),
            solver=str(data["solver"]), status=str(data["status"]),
            objective=float(data["objective"]), margins=dict(data["margins"]),
            pairs=tuple(tuple(p) for p in data["pairs"]), details=details,
            damping=None if damping is None else float(damping),
            **{k: float(v) for k, v in opt.items()})


# ---------------------------------------------------------------------------
# input handling


def _safe_ndim(a) -> int:
    """ndim of ``a`` as an array, or -1 when it is ragged (e.g. a pair (A_i, B_i))."""
    try:
        return np.asarray(a, dtype=float).ndim
    except (TypeError, ValueError):
        return -1


def vertices_of(obj) -> tuple[np.ndarray, np.ndarray, Any]:
    """(A (r,n,n), B (r,n,m), U or None) from a TP model, pairs or stacked arrays."""
    if hasattr(obj, "vertex_matrices") and callable(obj.vertex_matrices):
        A, B = obj.vertex_matrices()
        A, B = stacked(A, B)
        return A, B, getattr(obj, "U", None)
    if isinstance(obj, np.ndarray) or not isinstance(obj, Sequence) or len(obj) == 0:
        raise DimensionError(
            "model_or_vertices must be a TP model (with vertex_matrices()), a non-empty "
            "sequence of (A_i, B_i) pairs or a tuple (A, B) of stacked arrays of shapes "
            f"(r, n, n) and (r, n, m); got {type(obj).__name__}")
    if len(obj) == 2 and _safe_ndim(obj[0]) == 3:
        A, B = stacked(obj[0], obj[1])
        return A, B, None
    As, Bs = [], []
    for i, pair in enumerate(obj):
        if not isinstance(pair, (Sequence, np.ndarray)) or len(pair) != 2:
            raise DimensionError(
                f"vertex {i} must be a pair (A_i, B_i); got {type(pair).__name__}"
                + (f" of length {len(pair)}" if hasattr(pair, "__len__") else ""))
        a = check_matrix(f"A_{i}", pair[0])
        b = check_matrix(f"B_{i}", pair[1])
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


def check_scalar(name: str, value, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DomainError(f"{name} must be a real number; got {value!r}")
    v = float(value)
    ok = math.isfinite(v) and (v > 0 if positive else v >= 0)
    if not ok:
        allowed = "finite and > 0" if positive else "finite and >= 0"
        raise DomainError(f"{name} must be {allowed}; got {value!r}")
    return v


def check_gamma(gamma, m: int):
    """The input bound: a float > 0 (the norm form, ``||u_eq|| <= gamma``), or a tuple of
    ``m`` floats > 0 (a bound per input channel, ``|u_eq,j| <= gamma_j``)."""
    if isinstance(gamma, (Sequence, np.ndarray)) and not isinstance(gamma, str):
        vals = list(np.ravel(np.asarray(gamma, dtype=object)))
        if len(vals) != m:
            raise DimensionError(
                f"gamma must be one number (the norm form ||u_eq|| <= gamma) or m = {m} "
                f"numbers (a bound per input channel); got {len(vals)}: {gamma!r}")
        return tuple(check_scalar(f"gamma[{j + 1}]", v, positive=True)
                     for j, v in enumerate(vals))
    return check_scalar("gamma", gamma, positive=True)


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
    (docs/method.md, section 2), so two weighting functions overlap on a grid segment
    ``[g, g+1]`` when each is positive at one of its ends, even if they are
    never positive at the same grid point.  We count those pairs too: that is
    a superset of "``w_i w_s > 0`` at some grid point" and the right set for the
    interpolated weights.  The product over parameters separates per mode, so
    no product grid is built.
    """
    mats = []
    for k, u in enumerate(U):
        u = check_matrix(f"U[{k}]", u)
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


def resolve_pairs(pairs, r: int, U) -> tuple[tuple[int, int], ...]:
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


def resolve_solvers(solver) -> tuple[str, ...]:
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
        problem, values = lmi_problem(A, B, rate, pairs, ratio2, objective, sector)
        status, seconds, err = solve_sdp(problem, name)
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
        ``||x(0)|| <= phi``; give both or neither (both > 0).  For a plant with m
        inputs ``gamma`` may also be m numbers, a bound per input channel:
        ``|u_eq,j| <= gamma[j]``.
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
    vertices_of(model_or_vertices)           # argument errors in the documented order
    alpha = check_scalar("alpha", alpha, positive=False)
    prob = DesignProblem(model_or_vertices, gamma=gamma, phi=phi, solver=solver, pairs=pairs,
                    damping=damping)
    sol, log = prob.attempt(alpha)
    if sol is None:
        prob.diagnose(alpha, log)
    return prob.design(alpha, sol)


class DesignProblem:
    """The checked inputs of one design (vertices, pairs, input constraint, damping,
    solvers): :meth:`attempt` solves the SDP of :func:`design_pdc` at one ``alpha``.

    :func:`design_pdc` and :func:`max_decay_rate` both go through it, so the decay
    rate reported by the search is the one ``design_pdc`` accepts.
    """

    def __init__(self, model_or_vertices, *, gamma, phi, solver, pairs, damping):
        A, B, U = vertices_of(model_or_vertices)
        if (gamma is None) != (phi is None):
            given, missing = ("gamma", "phi") if phi is None else ("phi", "gamma")
            raise DomainError(
                f"the input constraint needs both gamma and phi; {given} was given but "
                f"{missing} is None (give both, or neither for the decay-rate design only)")
        if gamma is not None:
            gamma = check_gamma(gamma, B.shape[2])
            phi = check_scalar("phi", phi, positive=True)
        self.A, self.B = A, B
        self.gamma, self.phi = gamma, phi
        self.damping = _check_damping(damping)
        self.pairs = resolve_pairs(pairs, A.shape[0], U)
        self.solvers = resolve_solvers(solver)
        self.sector = None
        if self.damping is not None:
            theta_d = (1.0 - DAMPING_MARGIN_REL) * math.acos(self.damping)
            self.sector = (math.sin(theta_d), math.cos(theta_d))
        has_input = gamma is not None
        self.ratio2 = None if not has_input else (gamma / phi) ** 2 if np.ndim(gamma) == 0 \
            else (np.asarray(gamma) / phi) ** 2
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
            design_rate=self.rate(alpha), certified_rate=certified_rate(A, B, K, X, pairs),
            input_gain_bound=input_gain_bound(K, X), solve_time=sol["time"],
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
    lmis = "decay-rate LMIs" if damping is None else "decay-rate and damping LMIs"
    at = f"alpha = {alpha!r}" + ("" if damping is None else f", damping = {damping!r}")
    relax = ("raise gamma, lower phi, or lower alpha" if damping is None
             else "raise gamma, lower phi, lower alpha, or lower damping")
    if np.ndim(gamma) == 1:
        ratio2 = (np.asarray(gamma) / phi) ** 2
        mm, _ = _attempt(A, B, rate, pairs, ratio2, 1.0, "max", solvers, damped_check, sector)
        need = ""
        if mm is not None:  # the bounds in their proportions must grow by this factor
            factor = math.sqrt(max(mm["value"], 0.0) / float(np.max(ratio2)))
            need = (f"; at this {'alpha' if damping is None else 'alpha and damping'} every "
                    f"gamma_j must grow by a factor >= {factor:.4g} (or phi shrink by it)")
        raise InfeasibleDesignError(
            f"PDC design failed in the input constraint (Theorem 3, a bound per input "
            f"channel: phi^2 I <= X and [[X, M_i[j]^T], [M_i[j], gamma_j^2]] >= 0) with "
            f"gamma = {list(gamma)!r}, phi = {phi!r}: the {lmis} alone are feasible at {at}, "
            f"the input constraint is not ({main}){need}. Relax: {relax}.",
            family="input", suggestion=relax)
    mm, _ = _attempt(A, B, rate, pairs, None, 1.0, "max", solvers, damped_check, sector)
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
