"""The result of a closed-loop run, and the one check of a horizon.

:class:`SimulationResult` is what every engine returns (the library's
:func:`tpsmc.simulate.simulate`, the co-simulation master, the SSP and container
engines): one row per communication point in the columns of :func:`result_columns`,
written and read in the FMI cross-check CSV format (:meth:`SimulationResult.to_csv`,
:func:`read_csv`).  :func:`step_count` checks a horizon and a step and bounds the
work of a run (:data:`MAX_STEPS`) before anything is allocated.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field

import numpy as np

from .runtime.control import ControllerState

__all__ = ["SimulationResult", "result_columns", "write_csv", "read_csv", "step_count",
           "MAX_STEPS"]

#: Most communication steps of one run: a bound on the work and on the result table
#: (``steps + 1`` rows), checked before anything is allocated (docs/cosimulation.md,
#: "Limits on work").  Raise it with ``max_steps`` (of
#: :func:`simulate` and :class:`tpsmc.cosim.master.CoSimulation`), ``max_steps`` in a scenario
#: or ``--max-steps`` on the command line.
MAX_STEPS = 1_000_000


def step_count(stop_time, step, *, start_time=0.0, max_steps: int = MAX_STEPS,
               names=("stop_time", "step", "start_time"), error=ValueError,
               how_to_raise: str = "") -> int:
    """The number ``N`` of communication steps ``h`` from ``start_time`` to ``stop_time``.

    The one check of a horizon and a step (library, master, SSP, scenarios): all
    finite, ``h > 0``, ``stop_time > start_time``, ``N`` whole (to 1e-9 relative)
    and at most ``max_steps``.  ``N`` is computed without overflow: a ratio that
    exceeds the limit (or is infinite, ``1e308 / 1e-3``) is refused before it is
    rounded.

    Parameters
    ----------
    names : (str, str, str)
        How the messages call the horizon, the step and the start time.
    error : exception class
        Raised on a problem (the caller's error type).
    how_to_raise : str
        Appended to the limit's message: how the caller's user raises it.
    """
    stop_name, step_name, start_name = names

    def real(v):
        return not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating)) \
            and math.isfinite(v)

    if not real(start_time):
        raise error(f"{start_name} must be a finite number, got {start_time!r}")
    if not (real(step) and step > 0.0):
        raise error(f"{step_name} must be finite and > 0 s, got {step!r}")
    h, t0 = float(step), float(start_time)
    if not (real(stop_time) and stop_time > t0):
        raise error(f"{stop_name} must be finite and > {start_name} = {t0!r}, got {stop_time!r}")
    stop = float(stop_time)
    span = stop - t0
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
            or max_steps < 1:
        raise error(f"max_steps must be an integer >= 1, got {max_steps!r}")
    ratio = span / h
    if not ratio <= max_steps + 0.5:  # also an infinite ratio (1e308 / 1e-3)
        count = "more than 1e308" if not math.isfinite(ratio) else f"{ratio:.6g}"
        raise error(
            f"{stop_name} = {stop_time!r} s with {step_name} = {step!r} s is {count} "
            f"communication steps, more than the limit max_steps = {max_steps} "
            f"(tpsmc.result.MAX_STEPS = {MAX_STEPS} by default: a run's work and its table "
            f"grow with the steps); use a larger step or a shorter horizon, or raise the "
            f"limit" + (f": {how_to_raise}" if how_to_raise else ""))
    n = round(ratio)
    if n < 1 or abs(n * h - span) > 1e-9 * max(1.0, abs(stop)):
        head = f"{stop_name} = {stop!r} s" if t0 == 0.0 else \
            f"{stop_name} - {start_name} = {span!r} s"
        raise error(f"{head} is not a whole number of steps {step_name} = {step!r} s")
    return n


def result_columns(n: int, m: int = 1) -> list[str]:
    """Column names of a result table of an ``n``-state, ``m``-input loop: ``time``,
    ``x1..xn``, ``xd1..xdn``, then ``u, u_eq, u_as, sigma, k, w`` (one input) or per
    quantity its m channels (``u1..um, u_eq1..u_eqm, ..., w1..wm``)."""
    tail = ["u", "u_eq", "u_as", "sigma", "k", "w"]
    if m > 1:
        tail = [f"{q}{j + 1}" for q in tail for j in range(m)]
    return ["time"] + [f"x{i + 1}" for i in range(n)] + [f"xd{i + 1}" for i in range(n)] + tail


@dataclass
class SimulationResult:
    """Result of :func:`simulate`.

    Attributes
    ----------
    table : structured ndarray
        One row per communication point: time, x1..xn, xd1..xdn, u, u_eq,
        u_as, sigma, k (all at ``t_k``), and w (the disturbance applied in the
        first substep after ``t_k``); with m > 1 inputs each of u .. w as its m
        channels (``u1..um``, ..., :func:`result_columns`).  The last row is the final sample, with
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

    @property
    def n_inputs(self) -> int:
        """m, the number of inputs (a column ``u``: 1, else the columns ``u1..um``)."""
        cols = set(self.columns)
        m = 1
        while "u" not in cols and f"u{m + 1}" in cols:
            m += 1
        return m

    def channel(self, quantity: str) -> np.ndarray:
        """``quantity`` (``"u"``, ``"u_eq"``, ``"u_as"``, ``"sigma"``, ``"k"``, ``"w"``) as an
        array of shape (rows, m)."""
        m = self.n_inputs
        if m == 1:
            return np.asarray(self.table[quantity], dtype=float)[:, None]
        return np.column_stack([self.table[f"{quantity}{j + 1}"] for j in range(m)])

    def to_csv(self, path) -> None:
        """Write the table in the FMI cross-check CSV format (header of quoted names)."""
        write_csv(path, self.table)


def write_csv(path, table: np.ndarray) -> None:
    """``table`` in the FMI cross-check CSV format, to the file ``path`` (written
    atomically, no link followed: :mod:`tpsmc.output`) or to an open text file."""
    if hasattr(path, "write"):
        names = table.dtype.names
        path.write(",".join(f'"{n}"' for n in names) + "\n")
        for row in table:
            path.write(",".join(repr(float(v)) for v in row) + "\n")
        return
    from .output import atomic_file

    with atomic_file(path, "w", newline="") as f:
        write_csv(f, table)


def read_csv(path) -> np.ndarray:
    """Read a table written by :meth:`SimulationResult.to_csv`."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        names = next(reader)
        rows = [tuple(float(v) for v in row) for row in reader if row]
    return np.array(rows, dtype=[(n, float) for n in names])
