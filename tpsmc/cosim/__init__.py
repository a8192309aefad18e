"""The co-simulation layer: running FMUs together.

The master (:mod:`~tpsmc.cosim.master`: stepping, exchange, results) over the variables
of a system (:mod:`~tpsmc.cosim.system`: connections, names, values) and per-version FMI
adapters (:mod:`~tpsmc.cosim.fmi`), the archive reader (:mod:`~tpsmc.cosim.archive`),
the closed loop of this project's controller and plant (:mod:`~tpsmc.cosim.closed_loop`),
the SSP export (:mod:`~tpsmc.cosim.ssp`), the container FMU
(:mod:`~tpsmc.cosim.container`) and the engines that run a scenario
(:mod:`~tpsmc.cosim.engines`).  It imports the layers below it (runtime, design,
scenarios, export), fmpy and numpy.

The master's public names are re-exported here: ``from tpsmc.cosim import CoSimulation``.
"""

from .fmi import (STATUS_NAMES, ConfigurationError, CoSimulationError, FMUCallError,
                  UnknownVariableError)
from .master import CoSimulation, simulate_fmus
from .system import Connection, SystemVariables, parse_connections

__all__ = [
    "CoSimulation", "CoSimulationError", "ConfigurationError", "UnknownVariableError",
    "FMUCallError", "Connection", "SystemVariables", "parse_connections", "simulate_fmus",
    "STATUS_NAMES",
]
