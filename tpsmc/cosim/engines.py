"""The engines that run a scenario's closed loop, as a registry.

Each engine is a function ``run(scenario, fmus, out, fmu_values, log) ->
(SimulationResult, {kind: path})`` in :data:`ENGINES`, with a description and
whether it runs the FMUs.  ``tpsmc simulate`` and ``tpsmc figures`` look the
engine up here; the results have the columns of
:func:`tpsmc.simulate.simulate`.

========== =============================================================== =====
name       what runs the loop                                              FMUs
========== =============================================================== =====
master     :func:`tpsmc.cosim.closed_loop.closed_loop` (our master, Gauss-Seidel) yes
container  FMPy's container FMU of both FMUs in ``fmpy.simulate_fmu``      yes
ssp        an SSP 1.0 archive in FMPy's SSP simulator (Jacobi, zero start) yes
library    :meth:`tpsmc.scenario.Scenario.simulate` (no FMU)               no
========== =============================================================== =====
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..runtime.errors import TPSMCError

__all__ = ["Engine", "ENGINES", "RunFailed", "engine"]


class RunFailed(TPSMCError, RuntimeError):
    """A run stopped part-way; ``result`` holds the rows before the failure (or None)."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class Engine:
    """One way to run a scenario's closed loop.

    Attributes
    ----------
    name, description : str
    uses_fmus : bool
        True: ``run`` needs the controller and plant FMUs (``fmus``), and FMU
        start values (``fmu_values``) are allowed.
    run : callable
        ``run(scenario, fmus, out, fmu_values, log) -> (SimulationResult, extra)``
        with ``fmus`` a ``(controller, plant)`` pair of paths (None for an engine
        without FMUs), ``out`` the output folder for the files the engine writes
        (listed in ``extra`` as ``{kind: path}``); raises :class:`RunFailed`.
    """

    name: str
    description: str
    uses_fmus: bool
    run: Callable


def _library(scenario, fmus, out, fmu_values, log):
    res = scenario.simulate()
    if not res.success:
        raise RunFailed(f"scenario {scenario.name}: {res.message}", res)
    res.meta["engine"] = "library"
    return res, {}


def _master(scenario, fmus, out, fmu_values, log):
    from .closed_loop import closed_loop
    from .fmi import FMUCallError
    with closed_loop(fmus, scenario, parameters=fmu_values) as cl:
        try:
            res = cl.run()
        except FMUCallError as exc:
            raise RunFailed(str(exc), exc.result) from None
    return res, {}


def _ssp(scenario, fmus, out, fmu_values, log):
    from .closed_loop import check_start_values
    from .ssp import export_closed_loop_ssp, simulate_closed_loop_ssp
    fmu_values = check_start_values(fmus, fmu_values)  # bad input: before anything is written
    path = export_closed_loop_ssp(fmus, scenario, Path(out) / f"{scenario.name}.ssp")
    log(f"  wrote {path}; FMPy's SSP simulator is Jacobi and starts every connector at 0 "
        f"(no row at t = 0)")
    try:
        res = simulate_closed_loop_ssp(path, scenario, parameters=fmu_values)
    except TPSMCError:  # our own checks: bad input, not a failed run
        raise
    except Exception as exc:  # FMPy's SSP loop raises plain exceptions and keeps no rows
        raise RunFailed(f"FMPy's SSP simulator failed: {type(exc).__name__}: {exc}") from None
    return res, {"ssp": path}


def _container(scenario, fmus, out, fmu_values, log):
    from fmpy import simulate_fmu

    from .closed_loop import check_start_values, closed_loop_layout
    from .container import build_container
    from ..result import SimulationResult
    fmu_values = check_start_values(fmus, fmu_values)  # fmpy would wrap or refuse them late
    path = build_container(fmus, scenario, Path(out) / f"{scenario.name}_closed_loop.fmu")
    log(f"  wrote {path}")
    msgs = []

    def logger(env, name, status, category, message):
        msgs.append(message.decode("utf-8", "replace") if message else "")

    t = time.perf_counter()
    try:
        raw = simulate_fmu(str(path), stop_time=scenario.stop_time,
                           output_interval=scenario.step, start_values=fmu_values,
                           debug_logging=True, logger=logger)
    except Exception as exc:  # fmpy raises plain exceptions
        detail = "\n".join(f"  {m}" for m in msgs[-20:])
        raise RunFailed(f"the container FMU failed: {type(exc).__name__}: {exc}"
                        + (f"\nFMU log:\n{detail}" if detail else "")) from None
    table = closed_loop_layout(raw, scenario)
    res = SimulationResult(table, True, 0, "finished", None, time.perf_counter() - t,
                           {"engine": "container", "scenario": scenario.name,
                            "h": scenario.step, "stop_time": scenario.stop_time})
    return res, {"container": path}


#: The engines by name (the ``--engine`` choices, in this order).
ENGINES = {e.name: e for e in (
    Engine("master", "tpsmc.cosim.closed_loop over the FMUs, Gauss-Seidel (default)", True, _master),
    Engine("ssp", "an SSP archive in FMPy's SSP simulator (Jacobi, every connector from 0)",
           True, _ssp),
    Engine("container", "the closed-loop container FMU in fmpy.simulate_fmu", True, _container),
    Engine("library", "tpsmc.simulate, no FMU", False, _library),
)}


def engine(name: str) -> Engine:
    """The engine ``name``; ValueError listing the allowed names otherwise."""
    try:
        return ENGINES[name]
    except KeyError:
        raise ValueError(f"engine {name!r} is not allowed; allowed: {list(ENGINES)}") from None
