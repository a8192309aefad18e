"""Reference closed-loop simulation: plant + controller with the sampled-data
semantics of docs/method.md, section 6.

At each communication point ``t_k = t0 + k h`` the controller
(:meth:`tpsmc.runtime.control.AdaptiveSMC.step`) samples the plant state ``x(t_k)``
and the reference ``xd(t_k)`` if ``t_k`` is one of its sample instants (every
communication point with ``sample_period = 0``, else ``t0 + j sample_period``),
outputs ``u`` (held until its next sample instant) and advances its memory
over the hold; the plant is integrated over
``[t_k, t_k + h]`` with RK4 on ``ceil(h / internal_step)`` substeps, the
disturbance sampled at each substep's midpoint.  A co-simulation of the
controller and plant FMUs (Gauss-Seidel, plant outputs first) computes the
same sequence of operations, so both agree to round-off.
"""

from __future__ import annotations

import time as _time
import warnings

import numpy as np

from .result import MAX_STEPS, SimulationResult, result_columns, step_count
from .runtime.control import AdaptiveSMC, ControllerState
from .runtime.errors import TPSMCError
from .runtime.integrate import n_substeps, step_plant

__all__ = ["simulate"]


def simulate(plant, plant_params, controller: AdaptiveSMC, *, stop_time: float = 10.0,
             h: float = 1e-3, reference=None, t0: float = 0.0,
             controller_state: ControllerState | None = None,
             max_steps: int = MAX_STEPS) -> SimulationResult:
    """Simulate the sampled-data closed loop of ``plant`` and ``controller``.

    Parameters
    ----------
    plant : plant_models.PlantModel
    plant_params : plant parameter object (``plant.params_type``)
        Uncertainty, disturbance settings, ``x0`` and the internal step.
    controller : AdaptiveSMC
    stop_time : float
        End time (s); the number of steps is ``round((stop_time - t0) / h)``,
        which must be a whole number of steps.
    h : float
        Communication step (s), default 1e-3.
    reference : callable or None
        ``xd(t)``; None means ``xd = 0``.
    controller_state : ControllerState, optional
        Initial controller memory (default ``controller.initial_state(t0)``).
    max_steps : int
        Most steps allowed (default :data:`MAX_STEPS`), checked before anything is
        allocated (:func:`step_count`).

    Returns
    -------
    SimulationResult
        With ``success=False`` and every row before the failure when the plant
        diverges or the controller fails (e.g. ``p`` leaves the TP domain, or a step
        passes a sample instant of the controller: ``h`` must divide its
        ``sample_period``).

    Warns
    -----
    UserWarning
        Once, when ``h`` is longer than the controller's ``sample_period``: it then
        samples at every communication point (:meth:`AdaptiveSMC.rate_message`).
    """
    n_steps = step_count(stop_time, h, start_time=t0, max_steps=max_steps,
                         names=("stop_time", "h", "t0"),
                         how_to_raise="simulate(..., max_steps=N)")
    n, m = plant.n_states, plant.n_inputs
    if controller.n_states != n:
        raise ValueError(f"controller has {controller.n_states} states, plant {plant.name!r} has {n}")
    if controller.n_inputs != m:
        raise ValueError(f"controller has {controller.n_inputs} inputs, plant {plant.name!r} "
                         f"has {m}")
    n_substeps(h, plant_params.internal_step)  # validates
    rhs = plant.rhs
    dist = plant_params.disturbance()
    dt = h / n_substeps(h, plant_params.internal_step)
    state = controller.initial_state(t0) if controller_state is None else controller_state.copy()
    x = np.array(plant_params.x0, dtype=float)
    cols = result_columns(n, m)
    data = np.full((n_steps + 1, len(cols)), np.nan)
    zero = np.zeros(n)
    started = _time.perf_counter()
    status, message, error = 0, "finished", None
    rows = n_steps + 1
    for k in range(n_steps + 1):
        t = t0 + k * h
        xd = zero if reference is None else reference(t)
        try:
            if k < n_steps:
                before = state
                out, state = controller.step(state, x, xd if reference is not None else None, h)
                if state.every_point and not before.every_point:
                    warnings.warn(controller.rate_message(t, h), UserWarning, stacklevel=2)
            else:
                out = controller.output(state, x, xd if reference is not None else None)
        except (TPSMCError, ValueError, ArithmeticError) as exc:
            status, message, error, rows = -1, f"controller failed at t = {t!r} s: {exc}", exc, k
            break
        w = dist(t + 0.5 * dt)
        row = data[k]
        row[0] = t
        row[1:1 + n] = x
        row[1 + n:1 + 2 * n] = xd
        if m == 1:
            row[1 + 2 * n:] = (out.u, out.u_eq, out.u_as, out.sigma, out.k, w)
        else:
            row[1 + 2 * n:] = (*out.u, *out.u_eq, *out.u_as, *out.sigma, *out.k, *w)
        if k == n_steps:
            break
        try:
            x = step_plant(rhs, plant_params, dist, t, x, out.u, h, plant_params.internal_step)
        except (TPSMCError, ValueError, ArithmeticError) as exc:
            status, message, error, rows = -1, f"plant failed at t = {t!r} s: {exc}", exc, k + 1
            break
    table = np.rec.fromarrays(data[:rows].T.copy(), names=cols).view(np.ndarray)
    table = table.astype([(c, float) for c in cols])
    ok = status == 0
    return SimulationResult(table, ok, status, message, error,
                            _time.perf_counter() - started,
                            {"h": h, "stop_time": stop_time, "t0": t0, "n_steps": n_steps},
                            state.copy() if ok else None, x.copy() if ok else None)
