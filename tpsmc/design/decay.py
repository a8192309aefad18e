"""The largest decay rate a TP model allows: the design figure of a model and its hull.

:func:`max_decay_rate` bisects the decay rate ``alpha`` of the PDC design
(:func:`tpsmc.design.pdc.design_pdc`, the same LMIs, margins, objective, solvers and
verification), so a rate it reports is one ``design_pdc(..., alpha=rate)`` accepts,
and says which LMI family stops a higher rate (:class:`DecayRateResult`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..runtime.errors import DomainError
from .pdc import DesignProblem, check_scalar, resolve_pairs, resolve_solvers, vertices_of

__all__ = ["DecayRateResult", "max_decay_rate", "ALPHA_MAX"]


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
        The constraints the rate was found under (``gamma`` a tuple for a bound per
        input channel).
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
    gamma: float | tuple | None = None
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
                "limit": self.limit,
                "gamma": list(self.gamma) if isinstance(self.gamma, tuple) else self.gamma,
                "phi": self.phi,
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
                   gamma=tuple(data["gamma"]) if isinstance(data.get("gamma"), list)
                   else data.get("gamma"), phi=data.get("phi"), damping=data.get("damping"),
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
    vertices_of(model_or_vertices)
    tol = check_scalar("tol", tol, positive=True)
    start = check_scalar("start", start, positive=True)
    alpha_max = check_scalar("alpha_max", alpha_max, positive=True)
    if alpha_max < start:
        raise DomainError(f"alpha_max must be >= start = {start!r}; got {alpha_max!r}")
    if solver is None:
        solver = resolve_solvers(None)[0]
    scaling = None
    if balance:
        if gamma is not None or phi is not None:
            raise DomainError(
                f"balance=True needs gamma = phi = None (the input constraint depends on the "
                f"state coordinates); got gamma={gamma!r}, phi={phi!r}")
        A, B, U = vertices_of(model_or_vertices)
        pairs = resolve_pairs(pairs, A.shape[0], U)
        from scipy.linalg import matrix_balance

        _, (d, _) = matrix_balance(np.abs(A).max(axis=0), permute=False, separate=True)
        scaling = tuple(float(v) for v in d)
        model_or_vertices = ((A / d[None, :, None]) * d[None, None, :], B / d[None, :, None])
    prob = DesignProblem(model_or_vertices, gamma=gamma, phi=phi, solver=solver, pairs=pairs,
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
