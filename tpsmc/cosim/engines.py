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

A scenario with a plant FMU from another tool (``[plant_fmu]``) runs in the master (the
plant through Model Exchange, integrated by the master, or Co-Simulation) and in the SSP
engine where the plant FMU is an FMI 2.0 Co-Simulation FMU (FMPy's SSP simulator runs
no other); the container and library engines refuse it (:func:`plant_fmu_problem`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..runtime.errors import TPSMCError
from .fmi import ConfigurationError

__all__ = ["Engine", "ENGINES", "RunFailed", "engine", "plant_fmu_problem"]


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


def plant_fmu_problem(engine_name: str, scenario) -> str | None:
    """Why engine ``engine_name`` cannot run ``scenario`` with its plant FMU (None: it can,
    or the scenario has none)."""
    if scenario.plant_fmu is None or engine_name == "master":
        return None
    where = f"scenario {scenario.name!r} co-simulates the plant FMU {scenario.plant_fmu.path}"
    if engine_name == "ssp":
        from .plant_fmu import open_plant_fmu
        fmu = open_plant_fmu(scenario)
        if fmu.fmi_version == "2.0" and fmu.interface == "cs":
            return None
        what = f"FMI {fmu.fmi_version} " + ("Model Exchange" if fmu.interface == "me"
                                            else "Co-Simulation")
        return (f"{where} ({what}); the ssp engine runs FMPy's SSP simulator, which runs FMI "
                f"2.0 Co-Simulation FMUs only: use --engine master")
    if engine_name == "library":
        instead = ("has no plant file to simulate (its plant is designed from the FMU)"
                   if getattr(scenario, "designed_from_fmu", False) else
                   "would simulate the plant file instead")
        return (f"{where}; the library engine {instead}: use --engine master (or ssp for "
                f"an FMI 2.0 Co-Simulation plant FMU)")
    return (f"{where}; the {engine_name} engine wires tpsmc's own plant FMU: use --engine "
            f"master (or ssp for an FMI 2.0 Co-Simulation plant FMU)")


def _refuse_plant_fmu(name: str, scenario) -> None:
    problem = plant_fmu_problem(name, scenario)
    if problem is not None:
        raise ConfigurationError(problem)


def _library(scenario, fmus, out, fmu_values, log):
    _refuse_plant_fmu("library", scenario)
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
    _refuse_plant_fmu("ssp", scenario)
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
    _refuse_plant_fmu("container", scenario)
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
