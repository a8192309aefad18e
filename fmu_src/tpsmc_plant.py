"""TPSMC plant FMU (FMI 2.0 co-simulation, PythonFMU): the uncertain plant (27).

Thin glue: the variables come from ``tpsmc.fmu_variables.plant_variables``,
the behaviour from ``tpsmc.fmu_runtime.PlantUnit``, both loaded from the
private runtime package bundled in the FMU's ``resources`` folder (its name is
in ``resources/tpsmc_runtime.txt``), with the plant parameters in
``resources/tpsmc_plant.json``.  Built by ``tpsmc build`` / ``build_fmu.py``;
see docs/fmus.md.
"""

import importlib.util
import json
import os
import sys

from pythonfmu import Fmi2Slave

__all__ = ["TPSMC_Plant"]


def _runtime(resources):
    """The bundled runtime package (imported once per process under its private name)."""
    # PythonFMU puts `resources` first on sys.path for every new instance: keep one entry
    while sys.path.count(resources) > 1:
        sys.path.remove(resources)
    with open(os.path.join(resources, "tpsmc_runtime.txt"), encoding="utf-8") as f:
        name = f.read().strip()
    if name not in sys.modules:
        path = os.path.join(resources, name)
        spec = importlib.util.spec_from_file_location(
            name, os.path.join(path, "__init__.py"), submodule_search_locations=[path])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    return sys.modules[name]


class TPSMC_Plant(Fmi2Slave):
    """The plant of plant_models (rhs integrated by RK4 substeps), disturbance included."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        rt = _runtime(self.resources)
        with open(os.path.join(self.resources, "tpsmc_plant.json"), encoding="utf-8") as f:
            config = json.load(f)
        self._glue = rt.fmu_glue.Glue(self, rt.fmu_runtime.PlantUnit(rt.load_plant(), config))

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._glue.call("setup_experiment", start_time, stop_time, tolerance)

    def enter_initialization_mode(self):
        self._glue.call("enter_initialization_mode")

    def exit_initialization_mode(self):
        self._glue.call("exit_initialization_mode")

    def do_step(self, current_time, step_size):
        return self._glue.call("do_step", current_time, step_size)

    def get_real(self, vrs):
        return self._glue.get(vrs, "Real")

    def get_integer(self, vrs):
        return self._glue.get(vrs, "Integer")

    def get_boolean(self, vrs):
        return self._glue.get(vrs, "Boolean")

    def get_string(self, vrs):
        return self._glue.no_strings(vrs)

    def set_real(self, vrs, values):
        self._glue.set(vrs, values, "Real")

    def set_integer(self, vrs, values):
        self._glue.set(vrs, values, "Integer")

    def set_boolean(self, vrs, values):
        self._glue.set(vrs, values, "Boolean")

    def set_string(self, vrs, values):
        self._glue.no_strings(vrs)

    def _get_fmu_state(self):
        return self._glue.get_state()

    def _set_fmu_state(self, state):
        self._glue.set_state(state)
