"""The co-simulation layer: running FMUs together.

The master (:mod:`~tpsmc.cosim.master`: connections, values, stepping, results) over
per-version FMI adapters (:mod:`~tpsmc.cosim.fmi`), the archive reader
(:mod:`~tpsmc.cosim.archive`), the closed loop of this project's controller and plant
(:mod:`~tpsmc.cosim.closed_loop`), the SSP export (:mod:`~tpsmc.cosim.ssp`), the
container FMU (:mod:`~tpsmc.cosim.container`) and the engines that run a scenario
(:mod:`~tpsmc.cosim.engines`).  It imports the layers below it (runtime, design,
scenarios, export), fmpy and numpy.

The master's names are re-exported here: ``from tpsmc.cosim.master import CoSimulation``.
"""

from .master import (STATUS_NAMES, ConfigurationError, Connection, CoSimulation,
                     CoSimulationError, FMUCallError, SystemVariables, UnknownVariableError,
                     parse_connections, simulate_fmus)

__all__ = [
    "CoSimulation", "CoSimulationError", "ConfigurationError", "UnknownVariableError",
    "FMUCallError", "Connection", "SystemVariables", "parse_connections", "simulate_fmus",
    "STATUS_NAMES",
]
