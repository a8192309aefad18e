"""The nominal plant of a plant file, split as ``dx/dt = f0(x) + g(x) u``.

A plant file without ``[lpv]`` has its LPV form derived (:mod:`plant_models.embedding`)
from the nominal equations: the parameters at their nominal values, zero disturbance.
:func:`nominal_split` writes them as ``f0(x) + g(x) u`` (``f0`` the equations at
``u = 0``, ``g`` their derivative in ``u`` there) and checks, at points all over the
state region (its corners, its axes, random points; :func:`region_points`), what the
derivation needs: each equation is affine in the input, the nominal plant does not
depend on the time, ``f0`` and ``g`` are finite on the region, and the origin is the
nominal equilibrium, ``f0(0) = 0``.  Each failure is a :class:`SplitError` naming the
equation, the point and both sides.

The trees keep the parameters whose nominal value is their value (and not 0) as names
(the derived form is written with them: ``-1 - k3*p1``); the others (uncertainties such
as ``dk`` with ``nominal = 0``) are replaced by their nominal values.
"""

from __future__ import annotations

import numpy as np

from tpsmc.runtime.errors import TPSMCError

from . import expressions as ex
from .expressions import shown

__all__ = ["SplitError", "nominal_split", "region_points", "SPLIT_RTOL", "REGION_POINTS"]

#: Relative tolerance of the checks (of the sum of the magnitudes compared).
SPLIT_RTOL = 1e-9
#: Random points of the region the checks use (besides its corners and axes).
REGION_POINTS = 400
#: Most corners of the region the points include.
_CORNERS = 64


class SplitError(TPSMCError, ValueError):
    """The nominal equations cannot be written ``f0(x) + g(x) u`` with ``f0(0) = 0``
    (the message says which equation, where, and what it gives)."""


def region_points(region, rng, count: int = REGION_POINTS) -> np.ndarray:
    """Points of the box ``region`` ((low, high) per state): its corners (at most 64),
    the ends of each axis, the origin, and ``count`` random points; (K, n)."""
    box = np.asarray(region, dtype=float)
    n = len(box)
    lo, hi = box[:, 0], box[:, 1]
    if 2 ** n <= _CORNERS:
        bits = (np.arange(2 ** n)[:, None] >> np.arange(n)) & 1
    else:
        bits = rng.integers(0, 2, size=(_CORNERS, n))
    corners = np.where(bits == 1, hi, lo)
    axes = np.concatenate([np.diag(lo), np.diag(hi)])
    inside = rng.uniform(lo, hi, size=(count, n))
    return np.concatenate([np.zeros((1, n)), corners, axes, inside])


def _fmt(a) -> str:
    return "[" + ", ".join(f"{v + 0.0:.6g}" for v in np.atleast_1d(a)) + "]"


def nominal_split(equations: dict, states, input_name: str, disturbance: str, time: str,
                  parameters, region, texts: dict | None = None) -> tuple[tuple, tuple]:
    """``(f0, g)``: per state, the trees of ``f0(x)`` and ``g(x)`` of the nominal plant.

    Parameters
    ----------
    equations : dict
        State -> tree of its derivative (as parsed).
    states : sequence of str
    input_name, disturbance, time : str
    parameters : sequence of dict
        ``name``, ``value``, ``nominal`` per parameter.
    region : sequence of (low, high)
        Per state; a box holding the origin.
    texts : dict, optional
        State -> the equation as written (for messages).

    Raises
    ------
    SplitError
    """
    texts = texts or {}
    nominal = {p["name"]: p["nominal"] for p in parameters}
    uncertain = {p["name"]: p["nominal"] for p in parameters
                 if p["nominal"] != p["value"] or p["nominal"] == 0.0}
    fixed = {disturbance: 0.0, **uncertain}
    f0, g, full = [], [], []
    for s in states:
        eq = ex.simplified(ex.substitute(equations[s], fixed))
        full.append(eq)
        f0.append(ex.simplified(ex.substitute(eq, {input_name: 0.0})))
        g.append(ex.simplified(ex.substitute(ex.derivative(eq, input_name), {input_name: 0.0})))
    rng = np.random.default_rng(20130726)
    X = region_points(region, rng)
    K = len(X)
    u = rng.choice([-1.0, 1.0], size=K) * 10.0 ** rng.uniform(-2.0, 1.0, size=K) * \
        (1.0 + np.abs(X).max(axis=1))
    t = np.where(rng.uniform(size=K) < 0.1, 0.0, 10.0 ** rng.uniform(-2.0, 3.0, size=K))
    env = {nm: X[:, j] for j, nm in enumerate(states)}
    env.update(nominal)
    zero_t = {**env, time: 0.0}
    any_t = {**env, time: t}

    def values(tree, e):
        return np.broadcast_to(np.asarray(ex.evaluate(tree, e), dtype=float), (K,))

    def where(q):
        return f"x = {_fmt(X[q])}"

    for i, s in enumerate(states):
        text = shown(texts.get(s, ex.to_text(equations[s])))
        F = values(full[i], {**any_t, input_name: u})
        A0, G0 = values(f0[i], any_t), values(g[i], any_t)
        for name, V in (("f0", A0), ("g", G0)):
            bad = ~np.isfinite(V)
            if bad.any():
                q = int(np.argmax(bad))
                raise SplitError(
                    f"[equations] {s} = {text}: its {name}(x) (nominal parameters, zero "
                    f"disturbance{', u = 0' if name == 'f0' else ', the factor of u'}) is "
                    f"{float(V[q])!r} at {where(q)}, {time} = {t[q]:.6g}, a point of [region]: it "
                    f"must be finite all over the region")
        with np.errstate(all="ignore"):
            G = A0 + G0 * u
            tol = SPLIT_RTOL * (np.abs(F) + np.abs(A0) + np.abs(G0 * u)) + 1e-12
            bad = ~(np.abs(F - G) <= tol)
        if bad.any():
            q = int(np.argmax(np.where(bad, np.abs(F - G) / tol, 0.0)))
            raise SplitError(
                f"[equations] {s} = {text} is not affine in the input {input_name}: a "
                f"derived LPV form needs dx/dt = f0(x) + g(x) {input_name}, but at "
                f"{where(q)}, {input_name} = {u[q]:.6g}, {time} = {t[q]:.6g} the equation "
                f"(nominal parameters, zero disturbance) gives {F[q]:.10g} and "
                f"f0(x) + g(x) {input_name} gives {G[q]:.10g}; write the plant with an "
                f"input that enters linearly (an actuator state), or write [[scheduling]] "
                f"and [lpv] by hand")
        for name, tree in (("f0", f0[i]), ("g", g[i])):
            V0, V = values(tree, zero_t), values(tree, any_t)
            with np.errstate(all="ignore"):
                bad = ~(np.abs(V - V0) <= SPLIT_RTOL * (np.abs(V) + np.abs(V0)) + 1e-12)
            if bad.any():
                q = int(np.argmax(bad))
                raise SplitError(
                    f"[equations] {s} = {text}: the nominal plant (parameters at their "
                    f"nominal values, zero disturbance) depends on the time {time}: its "
                    f"{name}(x) at {where(q)} is {V0[q]:.10g} at {time} = 0 and {V[q]:.10g} "
                    f"at {time} = {t[q]:.6g}; a derived LPV form is of an autonomous "
                    f"nominal plant: give the time-varying terms a parameter with "
                    f"nominal = 0")
    f0 = tuple(ex.simplified(ex.substitute(tr, {time: 0.0})) for tr in f0)
    g = tuple(ex.simplified(ex.substitute(tr, {time: 0.0})) for tr in g)
    origin = {**{nm: 0.0 for nm in states}, **nominal}
    at0 = np.array([float(ex.evaluate(tr, origin)) for tr in f0])
    bad = ~(np.abs(at0) <= 1e-12)
    if bad.any():
        i = int(np.argmax(bad))
        raise SplitError(
            f"f0(0) = {_fmt(at0)} is not 0: [equations] {states[i]} is {at0[i]:.10g} at "
            f"x = 0 with {input_name} = 0 (nominal parameters, zero disturbance); a derived "
            f"LPV form dx/dt = A(x) x + B(x) {input_name} needs the origin to be the "
            f"nominal equilibrium, f0(0) = 0: shift the states (x - x_eq) or the input "
            f"({input_name} - u_eq) so that it is")
    return f0, g
