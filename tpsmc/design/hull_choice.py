"""The hull of a TP model chosen by the design it allows.

:func:`best_hull` builds the candidate TP models of an LPV model (each hull type and,
within ``keep``, each number of weighting functions), judges each by the largest
decay rate its PDC design reaches (:func:`tpsmc.design.decay.max_decay_rate`, then
the vertex count) and returns the best with every candidate's figure
(:class:`HullSelection`); ``hull = "best"`` in a scenario.
"""

from __future__ import annotations

import itertools
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..runtime.errors import DomainError
from .decay import DecayRateResult, max_decay_rate

__all__ = ["best_hull", "HullSelection", "BEST_MAX_VERTICES", "pick_by_figure"]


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
        return {"rule": "largest feasible decay rate (tpsmc.design.hull_choice.best_hull)",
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
    pick = pick_by_figure(tried, figures, models, tol)
    cnt = counts[pick // len(hulls)]
    return HullSelection(hull=records[pick]["hull"], keep=None if cnt is None else tuple(cnt),
                         model=models[pick], figure=figures[pick], candidates=tuple(records))


def pick_by_figure(tried, figures, models, tol: float) -> int:
    """The index among ``tried`` (indices into ``figures`` and ``models``) with the largest
    feasible decay rate; ties (rates within ``tol``, which the bisection cannot tell
    apart) go to fewer vertices, then to the earlier index; when none is feasible at
    ``alpha = 0``, the first tried."""
    feasible = [i for i in tried if figures[i].rate is not None]
    if not feasible:
        return tried[0]
    top = max(figures[i].rate for i in feasible)
    near = [i for i in feasible if figures[i].rate >= top - tol * max(1.0, top)]
    return min(near, key=lambda i: (models[i].n_vertices, i))


def _same_model(a, b) -> bool:
    """Same weights and vertex systems, to 1e-12 (relative to the core's largest entry)."""
    if len(a.U) != len(b.U) or a.core.shape != b.core.shape:
        return False
    if any(x.shape != y.shape or not np.allclose(x, y, rtol=0.0, atol=1e-12)
           for x, y in zip(a.U, b.U)):
        return False
    scale = max(1.0, float(np.abs(a.core).max()))
    return bool(np.allclose(a.core, b.core, rtol=0.0, atol=1e-12 * scale))
