"""Reference closed-loop simulation: plant + controller with the sampled-data
semantics of SPEC section 6.

At each communication point ``t_k = t0 + k h`` the controller samples the
plant state ``x(t_k)`` and the reference ``xd(t_k)``, outputs ``u_k`` (held
over the step) and advances its memory; the plant is integrated over
``[t_k, t_k + h]`` with RK4 on ``ceil(h / internal_step)`` substeps, the
disturbance sampled at each substep's midpoint.  A co-simulation of the
controller and plant FMUs (Gauss-Seidel, plant outputs first) computes the
same sequence of operations, so both agree to round-off.
"""

from __future__ import annotations

import csv
import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from .control import AdaptiveSMC, ControllerState
from .errors import TPSMCError
from .integrate import n_substeps, step_plant

__all__ = ["SimulationResult", "simulate", "result_columns", "read_csv"]


def result_columns(n: int) -> list[str]:
    """Column names of a result table of an ``n``-state loop."""
    return (["time"] + [f"x{i + 1}" for i in range(n)] + [f"xd{i + 1}" for i in range(n)]
            + ["u", "u_eq", "u_as", "sigma", "k", "w"])


@dataclass
class SimulationResult:
    """Result of :func:`simulate`.

    Attributes
    ----------
    table : structured ndarray
        One row per communication point: time, x1..xn, xd1..xdn, u, u_eq,
        u_as, sigma, k (all at ``t_k``), and w (the disturbance applied in the
        first substep after ``t_k``).  The last row is the final sample, with
        the outputs the controller would apply there.
    success : bool
        False when the run stopped early; ``table`` then holds every row up
        to the failure and ``message`` says why.
    status : int
        0 finished, -1 failed.
    message : str
    error : Exception or None
    elapsed : float
        Wall time in seconds.
    controller_state : ControllerState or None
        The controller memory at the final sample (after the last step), and
    final_x : 1-D array or None
        the plant state there: pass both (with ``t0`` = the stop time and
        ``x0`` = ``final_x``) to :func:`simulate` to continue the run.  None
        when the run failed.
    """

    table: np.ndarray
    success: bool = True
    status: int = 0
    message: str = "finished"
    error: BaseException | None = None
    elapsed: float = 0.0
    meta: dict = field(default_factory=dict)
    controller_state: ControllerState | None = None
    final_x: np.ndarray | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.table[name]

    @property
    def columns(self) -> list[str]:
        return list(self.table.dtype.names)

    def states(self) -> np.ndarray:
        """``x`` as an array of shape (rows, n)."""
        names = [c for c in self.columns if c.startswith("x") and not c.startswith("xd")]
        return np.column_stack([self.table[c] for c in names])

    def to_csv(self, path) -> None:
        """Write the table in the FMI cross-check CSV format (header of quoted names)."""
        write_csv(path, self.table)


def write_csv(path, table: np.ndarray) -> None:
    names = table.dtype.names
    with open(path, "w", newline="") as f:
        f.write(",".join(f'"{n}"' for n in names) + "\n")
        for row in table:
            f.write(",".join(repr(float(v)) for v in row) + "\n")


def read_csv(path) -> np.ndarray:
    """Read a table written by :meth:`SimulationResult.to_csv`."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        names = next(reader)
        rows = [tuple(float(v) for v in row) for row in reader if row]
    return np.array(rows, dtype=[(n, float) for n in names])


def simulate(plant, plant_params, controller: AdaptiveSMC, *, stop_time: float = 10.0,
             h: float = 1e-3, reference=None, t0: float = 0.0,
             controller_state: ControllerState | None = None) -> SimulationResult:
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

    Returns
    -------
    SimulationResult
        With ``success=False`` and every row before the failure when the plant
        diverges or the controller fails (e.g. ``p`` leaves the TP domain).
    """
    if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0.0):
        raise ValueError(f"h must be finite and > 0 s, got {h!r}")
    if not (math.isfinite(stop_time) and stop_time > t0):
        raise ValueError(f"stop_time must be finite and > t0 = {t0!r}, got {stop_time!r}")
    n_steps = round((stop_time - t0) / h)
    if abs(n_steps * h - (stop_time - t0)) > 1e-9 * max(1.0, abs(stop_time)):
        raise ValueError(
            f"stop_time - t0 = {stop_time - t0!r} s is not a whole number of steps h = {h!r} s")
    n = plant.n_states
    if controller.n_states != n:
        raise ValueError(f"controller has {controller.n_states} states, plant {plant.name!r} has {n}")
    n_substeps(h, plant_params.internal_step)  # validates
    rhs = plant.rhs
    dist = plant_params.disturbance()
    dt = h / n_substeps(h, plant_params.internal_step)
    state = controller.initial_state(t0) if controller_state is None else controller_state.copy()
    x = np.array(plant_params.x0, dtype=float)
    cols = result_columns(n)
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
                out, state = controller.step(state, x, xd if reference is not None else None, h)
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
        row[1 + 2 * n:] = (out.u, out.u_eq, out.u_as, out.sigma, out.k, w)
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
