"""The fundamental-theorem-of-calculus (FTC) embedding, numerically: any vectorized
``f0(x)``, ``g(x)`` as a quasi-LPV form ``dx/dt = A(x) x + B(x) u``.

For a plant ``dx/dt = f0(x) + g(x) u`` with ``f0(0) = 0``,

    f0(x) = integral over lambda in [0, 1] of  d/dlambda f0(lambda x)
          = [integral over lambda in [0, 1] of  df0/dx(lambda x)] x  =  A(x) x,

and ``B(x) = g(x)``: an exact embedding on every region that holds the origin and is
star-shaped about it (a box around 0 is).  Where the integral has no closed form it is
computed by Gauss-Legendre quadrature (:func:`segment_mean`), to :data:`QUAD_RTOL`
relative to the integrand's magnitude.

This module is the numeric core, of callables (numpy only): :func:`ftc_form` takes
``f0`` and ``g`` of any source (a plant file's equations, a plant FMU's derivatives)
and returns the form on the states it really depends on, whose
:meth:`FTCForm.lpv` gives the samples ``S(p) = [A(p) B(p)]`` at any points (the TP
grid: ``tpsmc.design.tp.sample_lpv(form.lpv, form.domain, grid, form.dep)``).  The
plant files' derived forms (:mod:`plant_models.embedding`) write the same integrals
as ``[lpv]`` entries ``{ integral = "..." }`` and compute them with the same
:func:`segment_mean`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from tpsmc.runtime.errors import DomainError, ModelError

__all__ = ["segment_mean", "ftc_form", "FTCForm", "difference_jacobian", "QUAD_RTOL",
           "QUAD_MIN_NODES", "QUAD_MAX_NODES", "QUAD_BLOCK"]

#: Accuracy of :func:`segment_mean`: successive Gauss-Legendre rules (8, 16, 32, ...
#: nodes) agree to this, relative to the largest magnitude of the integrand on the
#: segment; the finer one is returned.
QUAD_RTOL = 1e-12
QUAD_MIN_NODES = 8
#: Most nodes :func:`segment_mean` uses; an integrand that has not converged by then
#: (a kink on the segment: ``abs(x1 - 1)``) is a ModelError.
QUAD_MAX_NODES = 512
#: Most integrand values held at once (points x nodes x entries): the points are taken
#: in blocks of this size.
QUAD_BLOCK = 1 << 22

_NODES: dict = {}


def _rule(m: int):
    """Gauss-Legendre nodes and weights of ``m`` points on [0, 1]."""
    if m not in _NODES:
        x, w = np.polynomial.legendre.leggauss(m)
        _NODES[m] = (0.5 * (x + 1.0), 0.5 * w)
    return _NODES[m]


def segment_mean(h: Callable, X, *, rtol: float = QUAD_RTOL, what: str = "the integrand"):
    """``integral over lambda in [0, 1] of h(lambda x) dlambda`` for every row ``x`` of ``X``.

    Parameters
    ----------
    h : callable
        Vectorized: ``h(Y)`` for ``Y`` of shape (M, d) returns an array of shape
        (M, ...) (a value, a row, a matrix per point).
    X : array_like (K, d)
    rtol : float
        Successive rules (8, 16, ... nodes, at most :data:`QUAD_MAX_NODES`) must agree
        to ``rtol`` times the largest magnitude of ``h`` on the segment of each point
        (an entry that is not finite there stays not finite).
    what : str
        Names the integrand in messages.

    Returns
    -------
    ndarray (K, ...)

    Raises
    ------
    ModelError
        The rules do not agree by :data:`QUAD_MAX_NODES` nodes (the worst point named).
    """
    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        raise ModelError(f"segment_mean: the points must be an array (K, d), got shape {X.shape}")
    K = X.shape[0]
    if K == 0:
        probe = np.asarray(h(np.zeros((1, X.shape[1]))), dtype=float)
        return np.zeros((0,) + probe.shape[1:])
    # the size of one value of h, to size the blocks
    probe = np.asarray(h(X[:1] * 0.5), dtype=float)
    per_point = max(1, int(np.prod(probe.shape[1:], dtype=np.int64)))
    block = max(1, QUAD_BLOCK // (QUAD_MAX_NODES * per_point))
    out = np.empty((K,) + probe.shape[1:])
    for start in range(0, K, block):
        out[start:start + block] = _segment_block(h, X[start:start + block], rtol, what)
    return out


def _segment_block(h, X, rtol, what):
    K, d = X.shape
    prev = None
    m = QUAD_MIN_NODES
    while True:
        lam, w = _rule(m)
        Y = (lam[:, None, None] * X[None, :, :]).reshape(m * K, d)
        with np.errstate(all="ignore"):
            H = np.asarray(h(Y), dtype=float)
        H = H.reshape((m, K) + H.shape[1:])
        Q = np.tensordot(w, H, axes=(0, 0))
        if prev is not None:
            with np.errstate(all="ignore"):
                scale = np.abs(H).max(axis=0)
                ok = ~np.isfinite(Q) | (np.abs(Q - prev) <= rtol * scale + 1e-300)
            if ok.all():
                return Q
            if 2 * m > QUAD_MAX_NODES:
                bad = np.argwhere(~ok)[0]
                q = int(bad[0])
                raise ModelError(
                    f"the integral of {what} over the segment from 0 to x = "
                    f"{np.round(X[q], 6).tolist()} does not converge to {rtol:g} with "
                    f"{m} Gauss-Legendre nodes (plant_models.ftc.QUAD_MAX_NODES): the "
                    f"integrand is not smooth on the segment (abs, sign, min or max of an "
                    f"expression that changes sign there); write that term differently or "
                    f"choose a region where it does not change sign")
        prev = Q
        m *= 2


def difference_jacobian(f0: Callable, widths, *, rel_step: float = 1e-3) -> Callable:
    """A vectorized Jacobian of ``f0`` by central differences, Richardson-extrapolated
    (fourth order): ``J(X)`` of shape (K, n, n) for ``X`` (K, n).  The step of state j
    is ``rel_step`` times ``widths[j]`` (the width of its region); for a smooth ``f0``
    of moderate scale the entries are accurate to about 1e-11 relative."""
    widths = np.asarray(widths, dtype=float)
    steps = rel_step * np.where(widths > 0, widths, 1.0)

    def jac(X):
        X = np.asarray(X, dtype=float)
        K, n = X.shape
        J = np.empty((K, n, n))
        for j in range(n):
            e = np.zeros(n)
            cols = []
            for hstep in (steps[j], 0.5 * steps[j]):
                e[j] = hstep
                cols.append((np.asarray(f0(X + e), dtype=float)
                             - np.asarray(f0(X - e), dtype=float)) / (2.0 * hstep))
            J[:, :, j] = (4.0 * cols[1] - cols[0]) / 3.0
        return J
    return jac


@dataclass(frozen=True, eq=False)
class FTCForm:
    """The FTC embedding of ``f0``, ``g`` on the states it depends on.

    Attributes
    ----------
    n : int
        States.
    scheduled : tuple of int
        The states (0-based) on which ``A(x)`` or ``B(x)`` really depend: the
        scheduling variables ``p = (x_j for j in scheduled)``.
    domain : tuple of (low, high)
        Their bounds (of the region).
    dep : ndarray bool (n, n+1, N)
        Which entry of ``[A B]`` depends on which scheduling variable.
    f0, g, jacobian : callable
        What the form was made of (vectorized, (K, n) -> (K, n), (K, n, n)).
    rtol : float
        The accuracy of the quadrature (:func:`segment_mean`).
    """

    n: int
    scheduled: tuple
    domain: tuple
    dep: np.ndarray
    f0: Callable
    g: Callable
    jacobian: Callable
    rtol: float = QUAD_RTOL

    def states(self, P) -> np.ndarray:
        """The states of the scheduling points ``P`` (K, N): the others 0."""
        P = np.atleast_2d(np.asarray(P, dtype=float))
        X = np.zeros((P.shape[0], self.n))
        X[:, list(self.scheduled)] = P
        return X

    def lpv(self, P) -> np.ndarray:
        """``S(p) = [A(p) B(p)]``: ``p`` (N,) -> (n, n+1), (K, N) -> (K, n, n+1)."""
        P = np.asarray(P, dtype=float)
        single = P.ndim <= 1
        S = _samples(self.jacobian, self.g, self.states(P), self.rtol)
        return S[0] if single else S


def _samples(jac, g, X, rtol: float = QUAD_RTOL) -> np.ndarray:
    A = segment_mean(jac, X, rtol=rtol, what="df0/dx")
    B = np.asarray(g(X), dtype=float).reshape(X.shape[0], X.shape[1], 1)
    return np.concatenate([A, B], axis=2)


def ftc_form(f0: Callable, g: Callable, region, *, jacobian: Callable | None = None,
             probes: int = 64, seed: int = 0, rtol: float = QUAD_RTOL,
             dep_rtol: float = 1e-12) -> FTCForm:
    """The FTC embedding of ``dx/dt = f0(x) + g(x) u`` on ``region``.

    Parameters
    ----------
    f0, g : callable
        Vectorized: ``(K, n) -> (K, n)``.  ``f0(0)`` must be 0.
    region : sequence of n (low, high)
        A box holding the origin.
    jacobian : callable, optional
        ``(K, n) -> (K, n, n)``, ``df0/dx``; default :func:`difference_jacobian`.
    probes : int
        Random points of the region at which the dependence on each state is probed
        (the state moved to another random value: an entry that changes by more than
        ``dep_rtol`` of its scale depends on it).
    rtol : float
        The accuracy of the quadrature (:func:`segment_mean`): looser for a Jacobian
        known to fewer digits (central differences).
    dep_rtol : float
        The tolerance of the dependence probe (above the Jacobian's noise).

    Returns
    -------
    FTCForm

    Raises
    ------
    DomainError
        A bad region, or ``f0(0) != 0``.
    """
    box = np.asarray(region, dtype=float)
    if box.ndim != 2 or box.shape[1] != 2 or not np.all(np.isfinite(box)) \
            or not np.all(box[:, 0] < box[:, 1]) or not np.all((box[:, 0] <= 0) & (box[:, 1] >= 0)):
        raise DomainError(f"region must be n pairs (low, high) with low <= 0 <= high, low < high; "
                          f"got {np.asarray(region).tolist()}")
    n = box.shape[0]
    zero = np.asarray(f0(np.zeros((1, n))), dtype=float).reshape(-1)
    if not np.all(np.abs(zero) <= 1e-12):
        raise DomainError(f"f0(0) = {zero.tolist()} is not 0: the origin must be the "
                          f"equilibrium of the nominal plant")
    jac = jacobian if jacobian is not None else difference_jacobian(f0, box[:, 1] - box[:, 0])
    rng = np.random.default_rng(seed)
    X = rng.uniform(box[:, 0], box[:, 1], size=(probes, n))
    S = _samples(jac, g, X, rtol)
    scale = np.abs(S).max(axis=0) + 1e-300
    depends = np.zeros((n, n + 1, n), dtype=bool)
    for j in range(n):
        Y = X.copy()
        Y[:, j] = rng.uniform(box[j, 0], box[j, 1], size=probes)
        depends[:, :, j] = (np.abs(_samples(jac, g, Y, rtol) - S) > dep_rtol * scale).any(axis=0)
    scheduled = tuple(int(j) for j in range(n) if depends[:, :, j].any())
    return FTCForm(n, scheduled, tuple((float(box[j, 0]), float(box[j, 1])) for j in scheduled),
                   depends[:, :, list(scheduled)], f0, g, jac, rtol)
