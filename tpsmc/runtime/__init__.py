"""The run-time layer: what the controller and plant FMUs execute.

The modules of this folder are the Python side of the units: the controllers
(:mod:`~tpsmc.runtime.control`), the TP model at run time
(:mod:`~tpsmc.runtime.tp_model`), the plant integrator
(:mod:`~tpsmc.runtime.integrate`), the reference trajectories, the online metrics,
the FMU variable tables (:mod:`~tpsmc.runtime.variables`) and the units' behaviour
(:mod:`~tpsmc.runtime.units`), over the errors (:mod:`~tpsmc.runtime.errors`).
The PythonFMU units bundle a copy of this folder (every ``*.py`` but this file), so its
modules import only the standard library, numpy and each other (relatively), and
nothing here imports FMI code: :mod:`tpsmc.export.pythonfmu` copies the folder,
``tests/test_layers.py`` checks the imports.
"""
