"""Fixed-step integration of a plant over one communication step (docs/method.md, section 6).

The plant is integrated with the classical 4th-order Runge-Kutta method on
``n_sub = ceil(h / internal_step)`` equal substeps of the communication step
``h``; the control input is held.  The disturbance is sampled once per substep,
at the substep's midpoint, and held over the substep.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import PlantDivergedError

__all__ = ["n_substeps", "rk4_step", "step_plant", "SUBSTEP_SLACK", "MAX_SUBSTEPS"]

#: Relative slack of :func:`n_substeps`: ``h = 10 * internal_step`` stays at 10 substeps
#: despite the rounding of ``h / internal_step``.  (The native FMUs use the same value.)
SUBSTEP_SLACK = 1e-12
#: Most substeps one communication step may take (a bound on the work of a step).
MAX_SUBSTEPS = 1e9


def n_substeps(h: float, internal_step: float) -> int:
    """Number of equal RK4 substeps of length <= ``internal_step`` covering ``h``.

    ``ceil(h / internal_step * (1 - SUBSTEP_SLACK))``, at least 1.

    Raises
    ------
    ValueError
        ``h`` or ``internal_step`` not finite and > 0, or more than
        :data:`MAX_SUBSTEPS` substeps.
    """
    if not (h > 0.0 and math.isfinite(h)):
        raise ValueError(f"communication step h must be finite and > 0 s, got {h!r}")
    if not (internal_step > 0.0 and math.isfinite(internal_step)):
        raise ValueError(f"internal_step must be finite and > 0 s, got {internal_step!r}")
    r = h / internal_step * (1.0 - SUBSTEP_SLACK)  # inf for a subnormal internal_step
    if not r < MAX_SUBSTEPS:                        # compared before ceil (no OverflowError)
        raise ValueError(
            f"communication step h = {h!r} s needs more than {MAX_SUBSTEPS:.0e} substeps of "
            f"internal_step = {internal_step!r} s")
    return max(1, math.ceil(r))


def rk4_step(f, t: float, x: np.ndarray, dt: float) -> np.ndarray:
    """One classical RK4 step of ``x' = f(t, x)``."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * dt, x + (0.5 * dt) * k1)
    k3 = f(t + 0.5 * dt, x + (0.5 * dt) * k2)
    k4 = f(t + dt, x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def step_plant(rhs, params, disturbance, t: float, x: np.ndarray, u: float, h: float,
               internal_step: float) -> np.ndarray:
    """Advance the plant ``x' = rhs(t, x, u, w, params)`` from ``t`` to ``t + h``.

    Parameters
    ----------
    rhs : callable
        ``rhs(t, x, u, w, params)``.
    disturbance : callable or None
        ``w(t)``; None means ``w = 0``.
    internal_step : float
        Largest RK4 substep.

    Raises
    ------
    PlantDivergedError
        If the state becomes non-finite.
    """
    n = n_substeps(h, internal_step)
    dt = h / n
    x = np.asarray(x, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # divergence is reported below
        for i in range(n):
            ti = t + i * dt
            w = 0.0 if disturbance is None else disturbance(ti + 0.5 * dt)
            x = rk4_step(lambda tt, xx: rhs(tt, xx, u, w, params), ti, x, dt)
    if not np.isfinite(x).all():
        raise PlantDivergedError(
            f"plant state became non-finite in the step from t = {t!r} s to {t + h!r} s "
            f"(u = {u!r}): {x.tolist()}")
    return x
