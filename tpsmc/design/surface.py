"""The sliding surface ``sigma = C (...)`` of a plant with m inputs: its default choice and
the checks of Assumption 2, ``C B(p)`` invertible over the whole domain (docs/mimo.md).

The default ``C`` (:func:`default_surface`) is the pseudo-inverse of the input matrix at
the centre ``p_c`` of the scheduling domain, ``C = B(p_c)^+ = (B^T B)^-1 B^T``: then
``C B(p_c) = I``, the m sliding variables decouple at the centre (each channel's
switching gain acts on its own ``sigma_j``), and, after Castanos and Fridman (2006),
the integral sliding mode with ``C = B^+`` amplifies the unmatched part of a perturbation
least (it projects onto the input range orthogonally).  With ``B(p)`` varying the choice
is exact at ``p_c`` only; :func:`surface_report` says how far from singular ``C B(p)`` is
elsewhere:

* on the grid of the TP transformation: the smallest singular value of ``C B(p)``, also
  relative to ``||C||_2 ||B(p)||_2``, and where it is attained (the scenario refuses a
  surface whose relative value falls below :data:`SURFACE_RTOL` at a grid point, naming
  it: :func:`check_surface`);
* over the whole convex hull of the TP model's vertex systems: the vertex LMI
  ``C B_r + (C B_r)^T > 0`` for every vertex ``r``.  ``C B(p) = sum_r w_r(p) C B_r`` with
  weights ``w_r >= 0`` summing to 1, so the symmetric part of ``C B(p)`` is then positive
  definite for every ``p`` and ``C B(p)`` is nonsingular (``v^T C B(p) v > 0`` for
  ``v != 0``).  It is a certificate, sufficient but not necessary; where it does not hold
  only the grid check remains (and the controller's check at every sample).

For one input ``C B(p)`` is a number; its check is Assumption 2 of the paper, one sign
over the domain (the vertex LMI is then ``C B_r > 0`` for all r, or with ``-C``).

References
----------
F. Castanos, L. Fridman, "Analysis and design of integral sliding manifolds for systems
with unmatched perturbations", IEEE Trans. Automatic Control 51(5):853-858, 2006.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..runtime.errors import SlidingSurfaceError

__all__ = ["SURFACE_RTOL", "SurfaceReport", "default_surface", "domain_centre",
           "check_surface", "surface_report", "vertex_lmi"]

#: A surface is refused where ``sigma_min(C B(p)) <= SURFACE_RTOL ||C||_2 ||B(p)||_2`` at a
#: grid point of the scheduling domain (``C B(p)`` numerically singular there).
SURFACE_RTOL = 1e-8


def domain_centre(domain) -> np.ndarray:
    """The centre ``p_c`` of the box ``domain`` ((low, high) per scheduling variable)."""
    return np.array([0.5 * (float(lo) + float(hi)) for lo, hi in domain])


def default_surface(plant) -> np.ndarray:
    """``C = B(p_c)^+``, the pseudo-inverse of the plant's input matrix at the centre of its
    scheduling domain (m x n; one input: a row of n).

    Raises
    ------
    SlidingSurfaceError
        ``B(p_c)`` has rank below m: the inputs are not independent at the centre, and no
        ``C`` makes ``C B(p_c)`` invertible (the message says to give ``C``).
    """
    n, m = plant.n_states, plant.n_inputs
    pc = domain_centre(plant.lpv_domain)
    B = np.asarray(plant.lpv(pc), dtype=float)[:, n:n + m]
    sv = np.linalg.svd(B, compute_uv=False)
    if not sv.size or sv[-1] <= SURFACE_RTOL * max(sv[0], 1e-300):
        raise SlidingSurfaceError(
            f"plant {plant.name!r}: B(p) at the centre p = {pc.tolist()} of the domain has "
            f"rank {int(np.sum(sv > SURFACE_RTOL * max(sv[0], 1e-300)))} < m = {m} (singular "
            f"values {sv.tolist()}): no C makes C B(p) invertible there; give [controller] C")
    C = np.linalg.pinv(B)
    C[np.abs(C) <= 1e-14 * np.abs(C).max()] = 0.0  # the round-off of structural zeros
    return C[0] if m == 1 else C


def _grid_points(plant, grid) -> np.ndarray:
    from .tp import make_grid
    axes = make_grid(plant.lpv_domain, tuple(grid))
    return np.stack([a.reshape(-1) for a in np.meshgrid(*axes, indexing="ij")], axis=1)


def _input_matrices(plant, P) -> np.ndarray:
    n, m = plant.n_states, plant.n_inputs
    S = np.asarray(plant.lpv(P), dtype=float).reshape(len(P), n, n + m)
    return S[:, :, n:]


@dataclass(frozen=True)
class SurfaceReport:
    """How far from singular ``C B(p)`` is (:func:`surface_report`).

    Attributes
    ----------
    min_singular_value : float
        The smallest singular value of ``C B(p)`` over the grid points.
    relative : float
        The smallest ``sigma_min(C B(p)) / (||C||_2 ||B(p)||_2)`` over the grid points.
    at : tuple of float
        The grid point of ``relative``.
    max_condition : float
        The largest condition number of ``C B(p)`` over the grid points.
    vertex_lmi : bool or None
        ``C B_r + (C B_r)^T > 0`` at every vertex of the TP model (None: no model given).
    vertex_margin : float or None
        The smallest eigenvalue of ``C B_r + (C B_r)^T`` over the vertices.
    """

    min_singular_value: float
    relative: float
    at: tuple
    max_condition: float
    vertex_lmi: bool | None = None
    vertex_margin: float | None = None

    def to_dict(self) -> dict:
        return {"min_singular_value": self.min_singular_value, "relative": self.relative,
                "at": list(self.at), "max_condition": self.max_condition,
                "vertex_lmi": self.vertex_lmi, "vertex_margin": self.vertex_margin}

    def text(self, names=None) -> str:
        """One line for ``tpsmc info``."""
        where = ", ".join(f"{nm} = {v:.4g}" for nm, v in zip(names or (), self.at)) or \
            str([float(f"{v:.4g}") for v in self.at])
        line = (f"sigma_min(C B(p)) >= {self.min_singular_value:.4g} on the grid (relative "
                f"{self.relative:.3g} at {where}), cond(C B(p)) <= {self.max_condition:.4g}")
        if self.vertex_lmi is not None:
            line += ("; vertex LMI C B_r + (C B_r)^T > 0 holds (min eigenvalue "
                     f"{self.vertex_margin:.4g}): C B(p) is nonsingular over the whole hull"
                     if self.vertex_lmi else
                     "; vertex LMI C B_r + (C B_r)^T > 0 does not hold (min eigenvalue "
                     f"{self.vertex_margin:.4g}): nonsingular on the grid only")
        return line


def _singular_values(C: np.ndarray, Bs: np.ndarray):
    CB = np.einsum("ij,kjl->kil", np.atleast_2d(C), Bs)
    sv = np.linalg.svd(CB, compute_uv=False)          # (K, m), descending
    norms = np.linalg.norm(np.atleast_2d(C), 2) * np.linalg.norm(Bs, 2, axis=(1, 2))
    return sv, norms


def check_surface(where: str, plant, C, grid, error=SlidingSurfaceError) -> SurfaceReport:
    """``C B(p)`` on the grid of the scheduling domain (the points the TP transformation
    samples): refused (``error(message)``) where it is numerically singular (relative
    smallest singular value at most :data:`SURFACE_RTOL`), naming the grid point, or,
    with one input, where ``C B(p)`` takes both signs; else the :class:`SurfaceReport`
    (without the vertex test, which needs the TP model)."""
    C = np.asarray(C, dtype=float)
    P = _grid_points(plant, grid)
    Bs = _input_matrices(plant, P)
    names = ", ".join(plant.scheduling_names)
    if plant.n_inputs == 1:  # Assumption 2 of the paper: away from 0, of one sign
        CB = Bs[:, :, 0] @ C.reshape(-1)
        scale = np.abs(C).sum() * np.abs(Bs[:, :, 0]).sum(axis=1)
        lo, hi = int(np.argmin(CB)), int(np.argmax(CB))
        bad = ~(np.abs(CB) > 1e-12 * scale)
        if bad.any() or CB[lo] * CB[hi] <= 0.0:
            q = int(np.argmax(bad)) if bad.any() else (lo if abs(CB[lo]) < abs(CB[hi]) else hi)
            raise error(f"{where} = {C.reshape(-1).tolist()} is not allowed: C B(p) ranges over "
                        f"[{float(CB[lo])!r}, {float(CB[hi])!r}] on the domain of ({names}) "
                        f"(e.g. {float(CB[q])!r} at ({names}) = {P[q].tolist()}); Assumption 2 "
                        f"needs C B(p) != 0, of one sign, over the whole domain")
    sv, norms = _singular_values(C, Bs)
    rel = sv[:, -1] / np.where(norms > 0.0, norms, 1.0)
    q = int(np.argmin(rel))
    if plant.n_inputs > 1:
        if not rel[q] > SURFACE_RTOL:
            raise error(f"{where} = {C.tolist()} is not allowed: C B(p) is singular at "
                        f"({names}) = {P[q].tolist()} (smallest singular value "
                        f"{float(sv[q, -1])!r}, relative {float(rel[q]):.3g} <= "
                        f"{SURFACE_RTOL:g}); C B(p) must be invertible over the whole domain "
                        f"(Assumption 2)")
        det = np.linalg.det(np.einsum("ij,kjl->kil", C, Bs))
        if np.any(det > 0.0) and np.any(det < 0.0):
            a, b = int(np.argmax(det)), int(np.argmin(det))
            raise error(f"{where} = {C.tolist()} is not allowed: det C B(p) changes sign on "
                        f"the domain of ({names}) (between {P[a].tolist()} and "
                        f"{P[b].tolist()}), so C B(p) is singular between them; C B(p) must "
                        f"be invertible over the whole domain (Assumption 2)")
    cond = sv[:, 0] / sv[:, -1]
    return SurfaceReport(float(sv[:, -1].min()), float(rel[q]), tuple(map(float, P[q])),
                         float(cond.max()))


def vertex_lmi(model, C) -> tuple[bool, float]:
    """``(holds, margin)``: whether ``C B_r + (C B_r)^T > 0`` at every vertex ``r`` of the TP
    model, and the smallest eigenvalue over the vertices (one input: ``2 C B_r``; a
    surface whose ``C B(p)`` is negative has the certificate with ``-C``)."""
    A, B = model.vertex_matrices()
    C = np.atleast_2d(np.asarray(C, dtype=float))
    CB = np.einsum("ij,kjl->kil", C, B)
    if C.shape[0] == 1 and np.all(CB[:, 0, 0] < 0.0):
        CB = -CB
    S = CB + np.transpose(CB, (0, 2, 1))
    margin = float(np.linalg.eigvalsh(S).min())
    return margin > 0.0, margin


def surface_report(model, plant, C, grid) -> SurfaceReport:
    """:func:`check_surface` on the grid and :func:`vertex_lmi` on the TP model ``model``."""
    rep = check_surface("C", plant, C, grid)
    holds, margin = vertex_lmi(model, C)
    return SurfaceReport(rep.min_singular_value, rep.relative, rep.at, rep.max_condition,
                         holds, margin if math.isfinite(margin) else None)
